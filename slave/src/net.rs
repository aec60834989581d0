//! The network shell: the Zenoh session and everything that talks over it.
//!
//! It answers the master's `Hello` with a `Welcome` (protocol version, joint names and
//! limits, and the session the [`Sessions`] authority granted, or `Busy`), declares the
//! slave's liveliness token and watches every master's, filters every decoded command and
//! stores those that pass into the control thread's mailbox (in zenoh's callback, nothing
//! else), takes releases, publishes each new `State` from a dedicated thread woken by the
//! control thread, answers the current session's link probes, and drains the control
//! thread's event queue into the log.
//!
//! Why filter before the mailbox: the mailbox keeps only the newest value, so a peer flooding
//! the command key with old commands would overwrite the real master's between two ticks,
//! and the controller would count one rejection per tick instead of one per message. The
//! first gate is the session: a command that does not carry the current [`SessionId`] is
//! foreign, counted, and dropped; one that does but whose tag does not verify under the
//! session's master-to-slave key is unauthenticated, counted, and dropped (so is a probe or
//! a release). States and probe replies leave tagged with the slave-to-master key, on the
//! publisher thread and in the probe callback (one HMAC each, well under a microsecond). The [`CommandFilter`] then passes a command only when its
//! sequence number is above every one seen in the current session (a new session starts the
//! sequence again) and counts the others ([`Shared::offer_command`]); it is the only
//! sequence check, and its drops reach the states' `counters.reordered` through the control
//! tick (`crate::runtime::tick`).
//!
//! Why some warnings are throttled: a peer that reaches the slave decides how many hellos,
//! commands and tokens arrive, so a warning per message would let it write the log at its
//! rate (1,000 hellos a second answered `Busy` wrote nearly 1 MB in 5 s). Those warnings
//! (here the rejected commands; in `teleop_protocol::link` the busy and rejected hellos, the
//! undecodable payloads, the malformed probes and the master tokens) go through
//! [`LogThrottle`]: the first at once, then one line a second with the count. The counters
//! (the status line, the states' `counters`) still count every one.
//!
//! [`SessionId`]: teleop_protocol::SessionId
//! [`CommandFilter`]: crate::shared::CommandFilter

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{
    HandshakeServer, Link, LinkConfig, LinkError, ProbeResponder, Subscription, TokenLosses,
};
use teleop_protocol::throttle::LogThrottle;
use teleop_protocol::throttled;
use teleop_protocol::time::{monotonic_ns, unix_ns};
use teleop_protocol::{
    Command, JointInfo, Release, Role, SessionId, SessionTag, SiblingState, State, Verdict, Welcome,
};
use teleop_record::messages::CommandRecord;

use crate::control::Event;
use crate::session::Sessions;
use crate::shared::Shared;

/// What the network side needs to know about the arm.
#[derive(Debug, Clone, PartialEq)]
pub struct NetConfig {
    /// How to open the session.
    pub link: LinkConfig,
    /// Robot and arm names (the key space).
    pub keys: KeySpace,
    /// The arm's joints, announced in the `Welcome`.
    pub joints: Vec<JointInfo>,
    /// The perceptual deadband the state publisher gates the states with.
    pub deadband: teleop_protocol::deadband::DeadbandConfig,
    /// The robot's identity (`[auth] identity_key_file`; `None`: ephemeral keys only).
    pub identity: Option<teleop_protocol::auth::Identity>,
    /// The operator keys that may hold the slave, with their comments (empty: any).
    pub authorized_operators: Vec<(teleop_protocol::PublicKey, String)>,
    /// The robot's other arm, whose states the clearance stage reads (`[clearance]
    /// sibling_arm`; `None`: not subscribed).
    pub sibling_arm: Option<String>,
}

/// The running network side. Dropping it stops its tasks; call [`Network::close`] to end the
/// session cleanly.
#[derive(Debug)]
pub struct Network {
    link: Link,
    _token: teleop_protocol::link::AliveToken,
    server: Arc<HandshakeServer>,
    sessions: Arc<Sessions>,
    commands: Subscription,
    releases: Subscription,
    probes: ProbeResponder,
    _sibling: Option<Subscription>,
    master_losses: TokenLosses,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    publisher_thread: Option<std::thread::JoinHandle<()>>,
}

impl Network {
    /// Opens the session and starts everything. Must run inside a tokio runtime.
    pub async fn start(config: NetConfig, shared: Arc<Shared>) -> Result<Network, LinkError> {
        let link = Link::open(&config.link).await?;
        let keys = &config.keys;
        let welcome = Welcome {
            role: Role::Slave,
            robot: keys.robot().to_owned(),
            arm: keys.arm().to_owned(),
            software_version: env!("CARGO_PKG_VERSION").to_owned(),
            verdict: Verdict::Accepted,
            joints: config.joints.clone(),
            session: SessionId::NONE,
            session_tag: SessionTag::NONE,
            holder_software: String::new(),
            holder_zid: String::new(),
            holder_key: teleop_protocol::PublicKey::NONE,
            ephemeral_key: teleop_protocol::PublicKey::NONE,
            identity_key: teleop_protocol::PublicKey::NONE,
        };
        let sessions = Arc::clone(&shared.sessions);
        sessions.set_authorized_operators(config.authorized_operators.clone());
        match &config.identity {
            Some(id) => tracing::info!(robot_key = %id.public(), "the slave's identity"),
            None => tracing::info!(
                "the slave has no identity key ([auth] identity_key_file): masters cannot tell it from an impostor"
            ),
        }
        if config.authorized_operators.is_empty() {
            tracing::info!(
                "no [auth] authorized_operators: any master may hold the slave (the session keys still protect it from readers of the wire)"
            );
        }
        // The masters' tokens first, so that the authority knows who is there before it
        // answers any hello.
        let watcher = link.watch_masters(keys).await?;
        let master_losses = watcher.losses();
        sessions.set_presence(Box::new(watcher));
        let server = Arc::new(
            link.serve_handshake_as(
                keys,
                welcome,
                config.identity.clone(),
                Arc::clone(&sessions),
            )
            .await?,
        );
        // Only the commands of the current session that the sequence filter passes reach the
        // control thread's mailbox.
        let c_shared = Arc::clone(&shared);
        let commands = link
            .subscribe_raw_with::<Command, _>(&keys.cmd(), move |r, payload| {
                if let Some(taps) = c_shared.taps.get() {
                    taps.commands_received
                        .record(r.recv_ns, CommandRecord::from(&r.msg));
                }
                let Some(generation) =
                    c_shared
                        .sessions
                        .admit_command(&r.msg.session, payload, r.recv_ns)
                else {
                    return;
                };
                c_shared.offer_command(generation, *r);
            })
            .await?;
        let r_sessions = Arc::clone(&sessions);
        let releases = link
            .subscribe_raw_with::<Release, _>(&keys.release(), move |r, payload| {
                if r_sessions.release(&r.msg.session, payload) {
                    tracing::info!("the master released the session; holding");
                }
            })
            .await?;
        // The other arm's states, from its own slave on the robot's network: their joints go
        // to the clearance stage. Each is a `SiblingState` tagged with the robot's sibling key
        // (both slaves derive it from the robot's identity; no master holds it) and stamped
        // on the wall clock, so a forged one changes nothing and a replayed one is as old as
        // it is: it is stored with its arrival time moved back to when it was sent, and the
        // control tick ages it from there.
        let sibling_key = match (&config.sibling_arm, &config.identity) {
            (Some(_), Some(id)) => Some(id.sibling_key(keys.robot())),
            (Some(arm), None) => {
                tracing::warn!(
                    sibling = %arm,
                    "the other arm's states are not authenticated (no [auth] identity_key_file): \
                     any peer on the robot's network could tell this slave where that arm is"
                );
                None
            }
            (None, _) => None,
        };
        let sibling = match &config.sibling_arm {
            Some(arm) => {
                let sibling_keys =
                    KeySpace::new(keys.robot(), arm).map_err(|e| LinkError::Open {
                        reason: format!("sibling arm {arm:?}: {e}"),
                    })?;
                let s_shared = Arc::clone(&shared);
                let s_key = sibling_key.clone();
                Some(
                    link.subscribe_raw_with::<SiblingState, _>(
                        &sibling_keys.sibling(),
                        move |r, payload| {
                            if s_key.as_ref().is_some_and(|k| !k.verify(payload)) {
                                let refused =
                                    s_shared.sibling_refused.fetch_add(1, Ordering::Relaxed) + 1;
                                throttled!(
                                    SIBLING_LOG,
                                    warn,
                                    refused,
                                    "a sibling state's tag does not verify under the robot's \
                                     sibling key (forged, or the other slave has another \
                                     identity key): ignored"
                                );
                                return;
                            }
                            s_shared.offer_sibling(&r.msg, r.recv_ns, unix_ns());
                        },
                    )
                    .await?,
                )
            }
            None => None,
        };
        let token = link.declare_slave_alive(keys).await?;
        let state_pub = link.publisher::<State>(&keys.state()).await?;
        let sibling_pub = match &config.sibling_arm {
            Some(_) => Some(link.publisher::<SiblingState>(&keys.sibling()).await?),
            None => None,
        };

        // Probes: answered from zenoh's callback (a Drop put never blocks), so a burst of
        // probes is answered probe by probe rather than collapsed into the latest one; only
        // the current session's authentic ones, each number once (a replayed probe is not
        // answered: it is counted with the reordered ones).
        let p_sessions = Arc::clone(&sessions);
        let probe_filter = crate::shared::CommandFilter::default();
        let probes = link
            .serve_probes(keys, move |p, payload| {
                let (generation, tag, key) = p_sessions.probe_answer(&p.session, payload)?;
                probe_filter
                    .admit(generation, p.seq)
                    .then_some((tag, Some(key)))
            })
            .await?;
        let mut tasks = Vec::new();

        // The holder's presence into the shared flag; session ends and events into the log.
        let m_shared = Arc::clone(&shared);
        tasks.push(tokio::spawn(async move {
            let mut alive = false;
            // A master that released its session left as planned: its absence is news, not
            // a warning (a lost holder was warned about above).
            let mut released = false;
            let mut events_dropped_logged = 0;
            let mut tick = tokio::time::interval(Duration::from_millis(5));
            loop {
                tick.tick().await;
                let sessions = &m_shared.sessions;
                if let Some(lost) = sessions.check_holder() {
                    tracing::warn!(zid = %lost.zid, "the master holding the session is lost; holding");
                }
                if let Some(reason) = sessions.take_end_reason() {
                    tracing::info!(?reason, "session ended");
                    released = reason == crate::session::EndReason::Released;
                }
                let now_alive = sessions.holder_alive(monotonic_ns());
                if now_alive != alive {
                    alive = now_alive;
                    if alive {
                        tracing::info!("master present");
                    } else if released {
                        tracing::info!("no master present");
                    } else {
                        tracing::warn!("no master present");
                    }
                }
                m_shared.peer_alive.store(now_alive, Ordering::Release);
                while let Some((t, e)) = m_shared.events.pop() {
                    log_event(t, &e);
                }
                let dropped = m_shared.events.dropped();
                if dropped > events_dropped_logged {
                    tracing::warn!(
                        "{} control events not logged (the event queue was full), {dropped} in all",
                        dropped - events_dropped_logged
                    );
                    events_dropped_logged = dropped;
                }
            }
        }));

        // The state publisher: woken by the control thread after each store.
        let p_shared = Arc::clone(&shared);
        let deadband = config.deadband;
        let publisher_thread = std::thread::Builder::new()
            .name("state-publisher".into())
            .spawn(move || {
                let mut seen = 0;
                let mut gate = teleop_protocol::deadband::Deadband::<State>::new(deadband);
                loop {
                    let finished = p_shared.finished.load(Ordering::Acquire);
                    if let Some((v, s)) = p_shared.states.load_newer(seen) {
                        seen = v;
                        // The last state before stopping is always sent.
                        if !(finished || gate.admit(&s, monotonic_ns())) {
                            continue;
                        }
                        // Tagged with the session's key; a state of no session (or of one
                        // that just ended) goes out with a zero tag, which no master renders.
                        let sent = match p_shared.sessions.state_key(s.session_tag) {
                            Some(key) => state_pub.put_sealed(&s, &key),
                            None => state_pub.put(&s),
                        };
                        if let Err(e) = sent {
                            tracing::debug!(error = %e, "state not sent");
                        }
                        // The same state for the other arm's slave, when it watches this one.
                        if let Some(p) = &sibling_pub {
                            let msg = SiblingState {
                                sent_unix_ns: unix_ns(),
                                state: s,
                            };
                            let sent = match &sibling_key {
                                Some(key) => p.put_sealed(&msg, key),
                                None => p.put(&msg),
                            };
                            if let Err(e) = sent {
                                tracing::debug!(error = %e, "sibling state not sent");
                            }
                        }
                    }
                    if finished {
                        break;
                    }
                    std::thread::park_timeout(Duration::from_millis(50));
                }
            })
            .map_err(|e| LinkError::Open {
                reason: format!("cannot start the state publisher thread: {e}"),
            })?;

        Ok(Network {
            link,
            _token: token,
            server,
            sessions,
            commands,
            releases,
            probes,
            _sibling: sibling,
            master_losses,
            tasks,
            publisher_thread: Some(publisher_thread),
        })
    }

    /// The thread to wake after each stored state.
    pub fn publisher(&self) -> Option<std::thread::Thread> {
        self.publisher_thread.as_ref().map(|h| h.thread().clone())
    }

    /// Command payloads that failed to decode so far.
    pub fn decode_errors(&self) -> u64 {
        self.commands.counts().decode_errors
    }

    /// Commands received so far.
    pub fn commands_received(&self) -> u64 {
        self.commands.counts().decoded
    }

    /// Handshakes accepted so far.
    pub fn handshakes(&self) -> u64 {
        self.server.accepted()
    }

    /// Whether the token of the master holding the session is present.
    pub fn master_alive(&self) -> bool {
        self.sessions.holder_alive(monotonic_ns())
    }

    /// Hellos answered `Busy` so far.
    pub fn busy_hellos(&self) -> u64 {
        self.server.busy()
    }

    /// Probe payloads that did not decode so far.
    pub fn malformed_probes(&self) -> u64 {
        self.probes.invalid()
    }

    /// Master liveliness tokens that vanished so far (a master's clean exit included).
    pub fn master_tokens_lost(&self) -> u64 {
        self.master_losses.get()
    }

    /// Waits for the publisher thread (after the control loop finished), stops the tasks and
    /// closes the session.
    pub async fn close(mut self) -> Result<(), LinkError> {
        if let Some(t) = self.publisher_thread.take() {
            t.thread().unpark();
            let _ = tokio::task::spawn_blocking(move || t.join()).await;
        }
        for t in &self.tasks {
            t.abort();
        }
        // Stop the inflow first: closing with commands still arriving races zenoh's teardown.
        let _ = self.commands.undeclare().await;
        let _ = self.releases.undeclare().await;
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
        self.link.close().await
    }
}

/// The rejected-command warning, at most once a second: the sender decides how many
/// invalid commands there are (one per control tick at most reaches the controller).
static REJECTED_LOG: LogThrottle = LogThrottle::per_second();
static SIBLING_LOG: LogThrottle = LogThrottle::per_second();

/// Logs one control event (from the network side, never from the control thread).
pub fn log_event(t_ns: u64, e: &Event) {
    match e {
        Event::ModeChanged { from, to, reason } => {
            tracing::info!(t_ns, ?from, ?to, ?reason, "mode changed")
        }
        Event::WatchdogTimeout { gap_ns } => tracing::warn!(
            t_ns,
            gap_ms = *gap_ns as f64 * 1e-6,
            "watchdog: no valid command, holding"
        ),
        Event::FaultRaised { code } => tracing::error!(t_ns, ?code, "fault raised"),
        Event::CommandRejected { seq, reason } => {
            throttled!(REJECTED_LOG, warn, t_ns, seq, ?reason, "command rejected")
        }
        Event::CommandStale { seq, age_ns } => {
            tracing::debug!(
                t_ns,
                seq,
                age_ms = *age_ns as f64 * 1e-6,
                "stale command dropped"
            )
        }
        Event::CommandQueued { seq, queued_ns } => {
            tracing::debug!(
                t_ns,
                seq,
                queued_ms = *queued_ns as f64 * 1e-6,
                "queued command dropped: it waited on the way"
            )
        }
        Event::EngageRefused { joint, error_rad } => tracing::warn!(
            t_ns,
            joint,
            error_rad,
            "engage refused: master joint too far from the arm"
        ),
        Event::Captured { epoch } => tracing::info!(t_ns, epoch, "engage offsets captured"),
        Event::Clearance { status, gap_m } => tracing::warn!(
            t_ns,
            ?status,
            gap_mm = gap_m * 1e3,
            "clearance to the other arm or the body"
        ),
    }
}
