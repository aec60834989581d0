//! The network side: zenoh through the protocol crate's link, on tokio.
//!
//! It never touches the haptic loop's timing: the loop writes the newest `Command` into a
//! mailbox and reads the newest `State` from another; this side publishes the former from a
//! thread the servo wakes after each tick, at most at the configured rate (default 1 kHz;
//! lower for thin links — always the newest command, never a queue), and the subscriber
//! callback stores the latter. Before any command goes out, the
//! handshake must succeed: same protocol version, the expected robot and arm, and the
//! slave's joint list must be the arm the master was configured for. A version or arm
//! mismatch ends the program with a message naming both sides; a slave that does not answer
//! yet, or that another master holds (`Busy`), is retried. When the slave's liveliness token
//! is lost, commands stop, the loop is told the peer is not ready (it disengages), and the
//! handshake starts again.
//!
//! Sessions: the accepted `Welcome` carries the session the slave granted, and the handshake
//! agreed on the session's keys ([`teleop_protocol::auth`]; the robot's key checked against
//! the pin, [`crate::auth`]). The publisher stamps the session into every command and tags
//! it with the master-to-slave key, on its own thread (one HMAC, well under a microsecond:
//! nothing on the haptic loop). States are rendered from only when they carry the session's
//! public tag (others are counted in [`NetStats::states_foreign`]), their tag verifies under
//! the slave-to-master key (others: [`NetStats::states_unauthenticated`]) and their `seq` is
//! above every one seen in the session (a replayed state is never stored); none of the
//! others reaches the loop, so a forged state cannot push the operator's hand. When the
//! slave keeps sending states of another session while none of ours arrive, the session was
//! taken over or ended: the master says so, stops commanding, and handshakes again (the
//! slave then needs a fresh release → press to engage). At exit the master sends a
//! `Release`, so another master can take over at once.
//!
//! Targets ([`crate::pairing`], whose module docs say why each choice): the command and
//! release publishers of every target are declared at the start; only the current target's
//! states and slave liveliness are subscribed to (before its hello, so its first states are
//! not missed). A switch runs on this task, in this order: the servo is told the link is not
//! ready, the publisher pauses and acknowledges it, the old session's `Release` goes, the
//! token is withdrawn and the old subscriptions dropped, then the hello on the new arm's
//! keys; the accepted Welcome installs the new grant and a new `Shared::peer_session`, and
//! the publisher resumes with the new session. Requests come from [`Requests`] (the servo's
//! gesture counter, the lines of standard input) and are read while paired, between
//! handshake attempts and while unpaired; nothing of it runs on the haptic loop.
//!
//! The master's liveliness token names its session, not its zenoh id
//! ([`teleop_protocol::SessionKeys::presence_name`]): it is declared after each accepted
//! handshake and withdrawn when the session ends, so that a peer that read the zenoh id (in
//! the hello, or in a `Busy`) cannot make the slave think the holder came or went.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use teleop_kinematics::baxter::{joint_names, Side};
use teleop_protocol::common::{Role, SlaveMode};
use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{
    HandshakeError, Link, LinkConfig, LinkError, Received, TypedPublisher,
};
use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::master_to_slave::{Command, Hello, Release};
use teleop_protocol::slave_to_master::{State, Welcome};
use teleop_protocol::stats::SessionSequenceFilter;
use teleop_protocol::throttle::LogThrottle;
use teleop_protocol::time::monotonic_ns;
use teleop_protocol::{throttled, SessionId, SessionKeys, SessionTag};

use crate::command_step::{CommandStep, Publish, SessionStamp};
use crate::diagnosis::Diagnosis;
use crate::pairing::{
    Decision, OnBusy, Pairing, PairingEvent, Phase, Request, Target, TimedRequest,
};
use crate::shared::Shared;
use teleop_protocol::stats::atomic::AtomicHistogram;
use teleop_protocol::stats::clock_offset::ClockOffset;
use teleop_protocol::stats::{Exchange, SequenceCounter};

/// Configuration of the network side.
#[derive(Debug, Clone, PartialEq)]
pub struct NetConfig {
    /// How to open the zenoh session.
    pub link: LinkConfig,
    /// The arms the master may drive ([`crate::pairing`]); never empty.
    pub targets: Vec<Target>,
    /// The one it starts on.
    pub start_target: usize,
    /// Commands per second.
    pub command_rate_hz: f64,
    /// The perceptual deadband the publisher gates the commands with.
    pub deadband: teleop_protocol::deadband::DeadbandConfig,
    /// Wait for a welcome this long per attempt.
    pub handshake_timeout: Duration,
    /// Give up the first handshake after this long, with a [`Diagnosis`] of why no slave
    /// answered ([`NetError::NoSlave`]); `None` waits until stopped.
    pub connect_timeout: Option<Duration>,
    /// The operator's identity and the robot key's trust.
    pub auth: crate::auth::MasterAuth,
}

/// Counters of the network side, readable from any thread.
#[derive(Debug)]
pub struct NetStats {
    /// Commands published.
    pub commands_sent: AtomicU64,
    /// Commands the perceptual deadband kept off the wire.
    pub commands_held: AtomicU64,
    /// The sequence numbers of our session's states: `arrivals` is every state decoded
    /// (the recorded and printed `states_received`), `lost` the numbers skipped and not
    /// arrived late since (`states_lost`), `reordered` those older than one already seen
    /// (`states_reordered`).
    pub states: SequenceCounter,
    /// Round trip of the command echoed by each state (master clock), 10 µs buckets to 1 s.
    pub rtt: AtomicHistogram,
    /// Round trip minus the slave's hold time (network only).
    pub network_rtt: AtomicHistogram,
    /// Age of the command an engaged slave acted on when it sent each state (one-way delay
    /// plus its hold), on the master's clock through the clock-offset estimate, 10 µs buckets
    /// to 1 s.
    pub command_age: AtomicHistogram,
    /// When the network side last published a command (master clock), ns.
    pub last_publish_ns: AtomicU64,
    /// The command period, ns (set by [`run`]; 1 ms until then).
    pub command_period_ns: AtomicU64,
    /// Accepted handshakes.
    pub handshakes: AtomicU64,
    /// States of another session than ours (or of none): counted, never rendered from.
    pub states_foreign: AtomicU64,
    /// States of our session whose tag did not verify (forged or altered): counted, never
    /// rendered from.
    pub states_unauthenticated: AtomicU64,
    /// Authentic states of our session not above the highest `seq` seen in it (reordered or
    /// replayed): counted, never rendered from.
    pub states_stale: AtomicU64,
    /// Receive time of the newest authentic state of our session (master clock), ns.
    pub last_state_ns: AtomicU64,
    /// Sessions that ended under us (taken over or released by the slave) and were
    /// handshaken again.
    pub sessions_lost: AtomicU64,
    /// Answers to our hellos beyond the first (another peer on `hello`): ignored.
    pub welcomes_ignored: AtomicU64,
    /// Handshake done and peer alive.
    pub ready: AtomicBool,
    /// Switches to another target the operator asked for and the master began
    /// ([`crate::pairing`]).
    pub switches: AtomicU64,
    /// Of those, the ones whose new session was accepted.
    pub switches_ready: AtomicU64,
    /// Requests refused because the operator was engaged.
    pub switches_refused: AtomicU64,
    /// Switches that found the new arm held by another master (the master is then unpaired).
    pub switches_busy: AtomicU64,
    /// Switches whose handshake failed for good (unpaired).
    pub switches_failed: AtomicU64,
    /// Ready time of each switch: the request to the new session's accepted Welcome, 10 µs
    /// buckets to 1 s.
    pub ready_time: AtomicHistogram,
    /// The latest switch's ready time, ns.
    pub last_ready_ns: AtomicU64,
    /// The target driven, as an index into [`NetConfig::targets`] plus one (0: none).
    pub paired_target: AtomicU64,
}

impl Default for NetStats {
    fn default() -> Self {
        NetStats {
            commands_sent: AtomicU64::new(0),
            commands_held: AtomicU64::new(0),
            states: SequenceCounter::default(),
            rtt: AtomicHistogram::new(10_000, 100_000),
            network_rtt: AtomicHistogram::new(10_000, 100_000),
            command_age: AtomicHistogram::new(10_000, 100_000),
            last_publish_ns: AtomicU64::new(0),
            command_period_ns: AtomicU64::new(1_000_000),
            handshakes: AtomicU64::new(0),
            states_foreign: AtomicU64::new(0),
            states_unauthenticated: AtomicU64::new(0),
            states_stale: AtomicU64::new(0),
            last_state_ns: AtomicU64::new(0),
            sessions_lost: AtomicU64::new(0),
            welcomes_ignored: AtomicU64::new(0),
            ready: AtomicBool::new(false),
            switches: AtomicU64::new(0),
            switches_ready: AtomicU64::new(0),
            switches_refused: AtomicU64::new(0),
            switches_busy: AtomicU64::new(0),
            switches_failed: AtomicU64::new(0),
            ready_time: AtomicHistogram::new(10_000, 100_000),
            last_ready_ns: AtomicU64::new(0),
            paired_target: AtomicU64::new(0),
        }
    }
}

impl NetStats {
    /// Counts a received state and feeds the clock-offset estimate (called from zenoh's
    /// callback: atomics only).
    pub fn on_state(&self, r: &Received<State>, clock: &ClockOffset) {
        self.states.observe(r.msg.seq);
        let echo = r.msg.echo_sent_ns;
        if echo > 0 && echo <= r.recv_ns {
            let rtt = r.recv_ns - echo;
            self.rtt.record(rtt);
            let hold = r.msg.slave_sent_ns.saturating_sub(r.msg.slave_recv_ns);
            self.network_rtt.record(rtt.saturating_sub(hold));
            let exchange = Exchange {
                sent_ns: echo,
                peer_recv_ns: r.msg.slave_recv_ns,
                peer_sent_ns: r.msg.slave_sent_ns,
                recv_ns: r.recv_ns,
            };
            // The age says something about the link only while the slave is engaged (a
            // holding one echoes the last command it saw on purpose) and the master is still
            // publishing (when its loop has ended, the last command ages at the slave until
            // the slave's watchdog holds: that is the master stopping, not a queue).
            if clock.observe(&exchange) && r.msg.mode == SlaveMode::Engaged {
                let acted_ns = clock.to_master_ns(r.msg.slave_sent_ns);
                let flowing_until = self.last_publish_ns.load(Ordering::Relaxed)
                    + 2 * self.command_period_ns.load(Ordering::Relaxed);
                if acted_ns <= flowing_until {
                    self.command_age.record(acted_ns.saturating_sub(echo));
                }
            }
        }
    }

    /// Share of states lost, 0..1.
    pub fn loss_ratio(&self) -> f64 {
        self.states.loss_ratio()
    }
}

/// Why the network side stopped.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NetError {
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The key space could not be built.
    #[error("invalid key space: {0}")]
    Keys(String),
    /// The command publisher thread could not be started.
    #[error("cannot start the command publisher thread: {0}")]
    Thread(String),
    /// The handshake failed for a reason that retrying will not fix.
    #[error("handshake refused: {0}")]
    Handshake(#[from] HandshakeError),
    /// The robot's key is not the trusted one, or the known-robots file is unusable.
    #[error("the robot is not trusted: {0}")]
    Trust(#[from] crate::auth::TrustError),
    /// No slave answered the first handshake within the connect timeout.
    #[error("no slave answered the handshake within {waited_s} s: {diagnosis}")]
    NoSlave {
        /// The connect timeout, s.
        waited_s: f64,
        /// What the master found about why.
        diagnosis: Box<Diagnosis>,
    },
    /// The slave drives another arm than configured.
    #[error("the slave drives joints [{theirs}], the master is configured for [{ours}]")]
    ArmMismatch {
        /// Joint names expected.
        ours: String,
        /// Joint names the slave reported.
        theirs: String,
    },
}

/// Checks the slave's welcome against the arm the master is configured for.
pub fn check_welcome(welcome: &Welcome, side: Side) -> Result<(), NetError> {
    let ours = joint_names(side);
    let theirs: Vec<&str> = welcome.joints.iter().map(|j| j.name.as_str()).collect();
    if theirs != ours {
        return Err(NetError::ArmMismatch {
            ours: ours.join(", "),
            theirs: theirs.join(", "),
        });
    }
    for j in &welcome.joints {
        let sane = j.lower_rad.is_finite()
            && j.upper_rad.is_finite()
            && j.lower_rad < j.upper_rad
            && j.max_velocity_rad_s > 0.0;
        if !sane {
            return Err(NetError::ArmMismatch {
                ours: ours.join(", "),
                theirs: format!(
                    "{} with limits [{}, {}] rad, {} rad/s",
                    j.name, j.lower_rad, j.upper_rad, j.max_velocity_rad_s
                ),
            });
        }
    }
    Ok(())
}

/// The program name a master's hello carries (named to other masters told `Busy`).
pub const SOFTWARE_NAME: &str = "teleop-master";

/// The master's hello, from the session whose zenoh id it carries.
pub fn hello(keys: &KeySpace, zid: &str) -> Hello {
    Hello {
        role: Role::Master,
        robot: keys.robot().to_owned(),
        arm: keys.arm().to_owned(),
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
        software_name: SOFTWARE_NAME.to_owned(),
        zid: zid.to_owned(),
        ephemeral_key: teleop_protocol::PublicKey::NONE,
        identity_key: teleop_protocol::PublicKey::NONE,
    }
}

/// The session the slave granted, as the publisher and the state callback read it (a clone
/// each: its keys are wiped when the clone is dropped).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Grant {
    /// Stamped into every command.
    pub session: SessionId,
    /// The tag our session's states carry.
    pub tag: SessionTag,
    /// The session's keys: commands are tagged with one, states checked with the other.
    pub keys: SessionKeys,
    /// Which handshake of this master it is (1, 2, ...): the state filter restarts with it.
    pub generation: u64,
    /// Which target ([`NetConfig::targets`]) the session is with.
    pub target: usize,
}

/// The longest one handshake call may wait for its welcome (the first waits
/// `handshake_timeout`; each unanswered one doubles it up to this).
const HANDSHAKE_TIMEOUT_MAX: Duration = Duration::from_secs(8);

/// How a handshake ended.
#[derive(Debug)]
pub enum Handshake {
    /// An accepted, authentic Welcome and the session's keys.
    Accepted(Box<Welcome>, SessionKeys),
    /// The slave is held by another master (returned only when the caller does not wait).
    Busy {
        /// The holder's program.
        software: String,
        /// The holder's zenoh id.
        zid: String,
    },
    /// The operator asked for something else meanwhile (between two attempts).
    Interrupted(TimedRequest),
    /// `stop` was set.
    Stopped,
}

/// Handshakes with the arm of `keys` (`side`'s joints) until accepted (retrying while the
/// slave does not answer, and while it is busy with another master when `on_busy` says
/// [`OnBusy::Wait`]), a request arrives (checked between attempts, and during an attempt once
/// one went unanswered) or `stop`. Each unanswered call waits twice as long as the one
/// before, up to [`HANDSHAKE_TIMEOUT_MAX`]: a LAN answers within the first, and a path of a
/// second or more of round trip is still answered. A call in flight is abandoned as soon as
/// `stop` is set or `deadline` passes, so neither waits for the longest call. (A first call
/// is not abandoned for a request: its answer may be a grant on its way, which the slave
/// would keep for its grace period, refusing other masters meanwhile.)
///
/// The first unanswered call logs a [`Diagnosis`] (at `info`: the slave may simply not be
/// started yet); at `deadline` a fresh one is the error ([`NetError::NoSlave`]).
#[allow(clippy::too_many_arguments)]
pub async fn handshake_until_accepted(
    link: &Link,
    keys: &KeySpace,
    side: Side,
    cfg: &NetConfig,
    stop: &AtomicBool,
    deadline: Option<tokio::time::Instant>,
    on_busy: OnBusy,
    requests: &mut Requests,
) -> Result<Handshake, NetError> {
    let hello = hello(keys, &link.zid());
    let robot_arm = format!("{}/{}", keys.robot(), keys.arm());
    let mut logged = false;
    let mut busy_logged = false;
    let mut timeout = cfg.handshake_timeout;
    // One ephemeral key for the whole wait, so every repeat is the same hello: on a path of
    // a second's round trip the slave has granted the first before its answer arrives, and
    // answers the repeats with that grant's Welcome (a new key would be a new hello, answered
    // `Busy` by our own session until its grace ran out). The key serves one session only:
    // the wait ends at the first Welcome.
    let initiator = cfg.auth.initiator(hello.clone(), &robot_arm)?;
    let gave_up = || async {
        let diagnosis = Diagnosis::run(link, &cfg.link, keys).await;
        Err(NetError::NoSlave {
            waited_s: cfg.connect_timeout.unwrap_or_default().as_secs_f64(),
            diagnosis: Box::new(diagnosis),
        })
    };
    while !stop.load(Ordering::Relaxed) {
        if let Some(r) = requests.try_next() {
            return Ok(Handshake::Interrupted(r));
        }
        let until_deadline =
            deadline.map(|d| d.saturating_duration_since(tokio::time::Instant::now()));
        if until_deadline == Some(Duration::ZERO) {
            return gave_up().await;
        }
        let attempt = timeout.min(until_deadline.unwrap_or(timeout));
        let answer = if logged {
            tokio::select! {
                a = link.handshake_as(keys, &initiator, attempt) => a,
                () = stopped(stop) => return Ok(Handshake::Stopped),
                r = requests.next() => return Ok(Handshake::Interrupted(r)),
            }
        } else {
            tokio::select! {
                a = link.handshake_as(keys, &initiator, attempt) => a,
                () = stopped(stop) => return Ok(Handshake::Stopped),
            }
        };
        match answer {
            Ok((w, session_keys)) => {
                check_welcome(&w, side)?;
                cfg.auth.accepted(&w, &robot_arm)?;
                tracing::info!(
                    robot = %w.robot,
                    arm = %w.arm,
                    slave_version = %w.software_version,
                    robot_key = %w.identity_key.fingerprint(),
                    "handshake accepted: session keys agreed"
                );
                return Ok(Handshake::Accepted(Box::new(w), session_keys));
            }
            Err(HandshakeError::Auth(teleop_protocol::auth::AuthError::BadWelcomeTag {
                robot_key,
            })) => {
                // Someone else's answer on `hello` (an impostor, or bytes altered on the
                // way): ignored, and the hello is sent again.
                tracing::warn!(
                    robot_key,
                    "a Welcome that is not authentic was ignored; asking again"
                );
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(HandshakeError::Busy { software, zid, key }) => {
                if on_busy == OnBusy::Unpair {
                    return Ok(Handshake::Busy { software, zid });
                }
                if !busy_logged {
                    tracing::warn!(
                        holder = %software,
                        holder_zid = %zid,
                        holder_operator = %key.fingerprint(),
                        "the slave is held by another master; waiting until it releases or leaves"
                    );
                    busy_logged = true;
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(HandshakeError::NoAnswer { .. }) | Err(HandshakeError::Query { .. }) => {
                if !logged {
                    let diagnosis = Diagnosis::run(link, &cfg.link, keys).await;
                    tracing::info!(key = %keys.hello(), "waiting for the slave to answer the handshake: {diagnosis}");
                    logged = true;
                }
                timeout = (timeout * 2).min(HANDSHAKE_TIMEOUT_MAX.max(cfg.handshake_timeout));
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(Handshake::Stopped)
}

/// Where the network side's requests come from: the operator's gesture (counted by the
/// servo in [`Shared::next_target_asks`]) and the lines of standard input (a channel the
/// program's reader thread sends into; a closed one is never read again).
#[derive(Debug)]
pub struct Requests {
    shared: Arc<Shared>,
    lines: Option<tokio::sync::mpsc::UnboundedReceiver<TimedRequest>>,
    gestures_seen: u64,
}

impl Requests {
    /// Requests from the servo's gesture and from `lines` (`None`: the gesture only).
    pub fn new(
        shared: Arc<Shared>,
        lines: Option<tokio::sync::mpsc::UnboundedReceiver<TimedRequest>>,
    ) -> Requests {
        let gestures_seen = shared.next_target_asks.load(Ordering::Acquire);
        Requests {
            shared,
            lines,
            gestures_seen,
        }
    }

    /// A pending request, if any (the gesture first).
    pub fn try_next(&mut self) -> Option<TimedRequest> {
        let asks = self.shared.next_target_asks.load(Ordering::Acquire);
        if asks != self.gestures_seen {
            self.gestures_seen = asks;
            return Some(TimedRequest {
                request: Request::Next,
                at_ns: self.shared.next_target_at_ns.load(Ordering::Acquire),
            });
        }
        let lines = self.lines.as_mut()?;
        match lines.try_recv() {
            Ok(r) => Some(r),
            Err(tokio::sync::mpsc::error::TryRecvError::Empty) => None,
            Err(tokio::sync::mpsc::error::TryRecvError::Disconnected) => {
                self.lines = None;
                None
            }
        }
    }

    /// The next request: a line at once, the gesture within [`SESSION_POLL`].
    pub async fn next(&mut self) -> TimedRequest {
        loop {
            if let Some(r) = self.try_next() {
                return r;
            }
            match self.lines.as_mut() {
                Some(lines) => tokio::select! {
                    r = lines.recv() => match r {
                        Some(r) => return r,
                        None => self.lines = None,
                    },
                    () = tokio::time::sleep(SESSION_POLL) => {}
                },
                None => tokio::time::sleep(SESSION_POLL).await,
            }
        }
    }
}

/// Returns once `stop` is set (polled every 10 ms).
async fn stopped(stop: &AtomicBool) {
    while !stop.load(Ordering::Relaxed) {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// How often the session task checks for a stop and for the slave's liveliness.
const SESSION_POLL: Duration = Duration::from_millis(5);

/// How long without an authentic state of our session, while states of another arrive, the
/// session counts as ended under us: a slave at 500 Hz sends 150 states in this time, so a
/// loss burst does not trigger it, and a blackout (no states at all) never does.
pub const SESSION_LOST_AFTER: Duration = Duration::from_millis(300);

/// States of another session (or of none) that must arrive in that time.
const FOREIGN_STATES_FOR_LOSS: u64 = 10;

/// Tells when the slave talks of another session than ours: no authentic state of ours for
/// [`SESSION_LOST_AFTER`] (counted from the grant before the first) while at least
/// [`FOREIGN_STATES_FOR_LOSS`] foreign ones arrived. Forged states of another session alone
/// cannot trigger it: ours must stop too, which only the slave (or a cut link) can cause.
struct SessionLoss {
    since_ns: u64,
    last_state_ns: u64,
    foreign_at: u64,
}

impl SessionLoss {
    fn new(stats: &NetStats) -> SessionLoss {
        SessionLoss {
            since_ns: monotonic_ns(),
            last_state_ns: stats.last_state_ns.load(Ordering::Acquire),
            foreign_at: stats.states_foreign.load(Ordering::Relaxed),
        }
    }

    fn check(&mut self, stats: &NetStats, now_ns: u64) -> bool {
        let last = stats.last_state_ns.load(Ordering::Acquire);
        let foreign = stats.states_foreign.load(Ordering::Relaxed);
        if last != self.last_state_ns {
            // One of ours arrived: start counting again from it.
            self.last_state_ns = last;
            self.since_ns = last.max(self.since_ns);
            self.foreign_at = foreign;
            return false;
        }
        now_ns.saturating_sub(self.since_ns) >= SESSION_LOST_AFTER.as_nanos() as u64
            && foreign >= self.foreign_at + FOREIGN_STATES_FOR_LOSS
    }
}

/// The thread that publishes commands: woken by the servo after each command it stores
/// ([`Shared::command_waker`]), it sends the newest one at once, at most once per
/// command period (a lower command rate skips ticks, it never delays a command). A tokio
/// interval would add its own phase to the servo's (half a period on average) and the timer
/// wheel's millisecond granularity on top. It publishes only while a session is up; when the
/// servo is not running (or runs on a device whose thread cannot wake it) it still sends
/// the newest command every two periods.
///
/// It publishes on the command key of the target the grant names; [`CommandPublisher::pause`]
/// returns only once the thread has seen the pause, so no command of a session follows its
/// `Release` (the thread acknowledges the pause it saw with the count of pauses asked).
struct CommandPublisher {
    enabled: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    pauses_asked: Arc<AtomicU64>,
    pauses_seen: Arc<AtomicU64>,
    thread: std::thread::JoinHandle<()>,
}

impl CommandPublisher {
    fn start(
        commands: Arc<Vec<TypedPublisher<Command>>>,
        shared: &Arc<Shared>,
        stats: Arc<NetStats>,
        period: Duration,
        grant: Arc<Mailbox<Option<Grant>>>,
        deadband: teleop_protocol::deadband::DeadbandConfig,
    ) -> Result<CommandPublisher, NetError> {
        let enabled = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let t_shared = Arc::clone(shared);
        let (t_enabled, t_stop) = (Arc::clone(&enabled), Arc::clone(&stop));
        let pauses_asked = Arc::new(AtomicU64::new(0));
        let pauses_seen = Arc::new(AtomicU64::new(0));
        let (t_asked, t_seen) = (Arc::clone(&pauses_asked), Arc::clone(&pauses_seen));
        let period_ns = period.as_nanos() as u64;
        let thread = std::thread::Builder::new()
            .name("command-publisher".into())
            .spawn(move || {
                let mut step = CommandStep::new(period_ns, deadband);
                let mut failing = false;
                while !t_stop.load(Ordering::Acquire) {
                    std::thread::park_timeout(2 * period);
                    let asked = t_asked.load(Ordering::Acquire);
                    if !t_enabled.load(Ordering::Acquire) {
                        t_seen.store(asked, Ordering::Release);
                        continue;
                    }
                    let g = grant.load().flatten();
                    let stamp = g.as_ref().map(|g| SessionStamp {
                        session: g.session,
                        generation: g.generation,
                    });
                    let cmd = match step.next(&t_shared.command, stamp, monotonic_ns()) {
                        Publish::Nothing => continue,
                        Publish::Held => {
                            stats.commands_held.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                        Publish::Send(cmd) => cmd,
                    };
                    let Some(g) = g else { continue };
                    match commands[g.target].put_sealed(&cmd, &g.keys.master_to_slave) {
                        Ok(()) => {
                            let t = monotonic_ns();
                            step.sent(t);
                            stats.commands_sent.fetch_add(1, Ordering::Relaxed);
                            stats.last_publish_ns.store(t, Ordering::Relaxed);
                            failing = false;
                        }
                        Err(e) => {
                            if !failing {
                                tracing::warn!(error = %e, "command not sent");
                            }
                            failing = true;
                        }
                    }
                }
            })
            .map_err(|e| NetError::Thread(e.to_string()))?;
        if shared.command_waker.set(thread.thread().clone()).is_err() {
            tracing::debug!(
                "the servo already wakes an earlier publisher; this one polls every two periods"
            );
        }
        Ok(CommandPublisher {
            enabled,
            stop,
            pauses_asked,
            pauses_seen,
            thread,
        })
    }

    /// Starts or stops publishing (while a session is up).
    fn enable(&self, on: bool) {
        self.enabled.store(on, Ordering::Release);
    }

    /// Stops publishing and returns once the thread has seen it (a command being put has
    /// left; none follows). Within microseconds: the thread is woken for it; a thread that
    /// does not answer within 100 ms (it cannot: it never blocks) is reported and not waited
    /// for longer.
    async fn pause(&self) {
        self.enabled.store(false, Ordering::Release);
        let asked = self.pauses_asked.fetch_add(1, Ordering::AcqRel) + 1;
        self.thread.thread().unpark();
        let since = std::time::Instant::now();
        let mut spins = 0u32;
        while self.pauses_seen.load(Ordering::Acquire) < asked {
            if since.elapsed() > Duration::from_millis(100) {
                tracing::warn!("the command publisher did not acknowledge its pause");
                return;
            }
            spins += 1;
            if spins < 1000 {
                tokio::task::yield_now().await;
            } else {
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
    }

    /// Stops the thread and waits for it (within two command periods).
    fn stop(self) {
        self.enabled.store(false, Ordering::Release);
        self.stop.store(true, Ordering::Release);
        self.thread.thread().unpark();
        let _ = self.thread.join();
    }
}

/// How the network side hears the operator's pairing requests and reports their outcomes.
pub struct PairingIo {
    /// Requests (the gesture, and the lines of standard input).
    pub requests: Requests,
    /// Called with each outcome (the program prints it as one `pairing …` line on stdout).
    pub report: Box<dyn Fn(&PairingEvent) + Send + Sync>,
}

impl std::fmt::Debug for PairingIo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PairingIo")
            .field("requests", &self.requests)
            .finish_non_exhaustive()
    }
}

/// The current target's state subscription.
struct Attached {
    target: usize,
    states: teleop_protocol::link::Subscription,
}

/// Everything the session task works with.
struct NetSide<'a> {
    cfg: &'a NetConfig,
    link: &'a Link,
    keys: &'a [KeySpace],
    shared: &'a Arc<Shared>,
    stats: &'a Arc<NetStats>,
    grant: &'a Arc<Mailbox<Option<Grant>>>,
    state_filter: &'a Arc<SessionSequenceFilter>,
    publisher: &'a CommandPublisher,
    releases: &'a [TypedPublisher<Release>],
    attached: Option<Attached>,
    /// The previous target's subscription, dropped once the new session is up (off the
    /// switch's path).
    retired: Option<Attached>,
    session_token: Option<teleop_protocol::link::AliveToken>,
}

impl NetSide<'_> {
    fn name(&self, target: usize) -> String {
        self.cfg.targets[target].to_string()
    }

    /// Subscribes to `target`'s states before its handshake, so that its first states are
    /// not missed; another target's subscription is retired (dropped after the handshake).
    async fn attach(&mut self, target: usize) -> Result<(), NetError> {
        if self.attached.as_ref().is_some_and(|a| a.target == target) {
            return Ok(());
        }
        if let Some(old) = self.attached.take() {
            let older = self.retired.replace(old);
            self.drop_subscription(older).await;
        }
        let keys = &self.keys[target];
        let (cb_grant, cb_shared, cb_stats) = (
            Arc::clone(self.grant),
            Arc::clone(self.shared),
            Arc::clone(self.stats),
        );
        let state_filter = Arc::clone(self.state_filter);
        let forged_log = LogThrottle::per_second();
        let states = self
            .link
            .subscribe_raw_with::<State, _>(&keys.state(), move |r, payload| {
                // Only our session's authentic, newer states reach the loop (and the link
                // statistics).
                let Some(g) = cb_grant.load().flatten().filter(|g| {
                    g.target == target && g.tag != SessionTag::NONE && r.msg.session_tag == g.tag
                }) else {
                    cb_stats.states_foreign.fetch_add(1, Ordering::Relaxed);
                    return;
                };
                if !g.keys.slave_to_master.verify(payload) {
                    cb_stats
                        .states_unauthenticated
                        .fetch_add(1, Ordering::Relaxed);
                    throttled!(
                        forged_log,
                        warn,
                        seq = r.msg.seq,
                        "a state of our session failed its tag (forged or altered): dropped"
                    );
                    return;
                }
                cb_stats.on_state(r, &cb_shared.clock_offset);
                if state_filter.admit(g.generation, r.msg.seq) {
                    cb_shared.state.store(*r);
                    cb_stats.last_state_ns.store(r.recv_ns, Ordering::Release);
                } else {
                    cb_stats.states_stale.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await?;
        self.attached = Some(Attached { target, states });
        Ok(())
    }

    async fn drop_subscription(&self, a: Option<Attached>) {
        if let Some(a) = a {
            if let Err(e) = a.states.undeclare().await {
                tracing::debug!(error = %e, "state subscriber");
            }
        }
    }

    /// Drops the current and the retired target's subscriptions, and the token of a session
    /// given back before.
    async fn detach(&mut self) {
        self.session_token = None;
        // Stop the states first: closing with them still arriving races zenoh's teardown.
        let (current, retired) = (self.attached.take(), self.retired.take());
        self.drop_subscription(current).await;
        self.drop_subscription(retired).await;
    }

    /// Stops commanding (the publisher has acknowledged it when this returns), so that no
    /// command of the session can follow what comes next. The token stays until after the
    /// `Release` (the slave would otherwise end the session on the token's loss first, and
    /// count the release that follows as foreign).
    async fn stop_commanding(&mut self) {
        self.shared.peer_ready.store(false, Ordering::Release);
        self.stats.ready.store(false, Ordering::Release);
        self.publisher.pause().await;
    }

    /// Gives the current session back (commands stopped before): the `Release`, after which
    /// the slave holds and grants the next hello at once. The token is withdrawn later (at
    /// the next session, or when the master is left with none): a release and a token's loss
    /// travel on different zenoh paths, and the release should be the one that ends it.
    /// Returns the target released.
    fn release_session(&mut self) -> Option<usize> {
        let g = self.grant.load().flatten()?;
        self.grant.store(None);
        match self.releases[g.target]
            .put_sealed(&Release { session: g.session }, &g.keys.master_to_slave)
        {
            Ok(()) => tracing::info!(target = %self.name(g.target), "session released"),
            Err(e) => tracing::warn!(error = %e, "the release was not sent"),
        }
        Some(g.target)
    }

    /// Installs an accepted session with `target`: its token before the first command, the
    /// grant, then the servo is told (a new `peer_session`: a fresh press is needed).
    async fn install(
        &mut self,
        target: usize,
        welcome: &Welcome,
        session_keys: SessionKeys,
    ) -> Result<(), NetError> {
        let generation = self.stats.handshakes.fetch_add(1, Ordering::Relaxed) + 1;
        // The previous session's token goes (its release left before this hello).
        drop(self.session_token.take());
        self.session_token = Some(
            self.link
                .declare_holder_alive(&self.keys[target], &welcome.session, &session_keys)
                .await?,
        );
        // A new session numbers its states from 1; another slave has its own clock.
        self.stats.states.restart();
        self.grant.store(Some(Grant {
            session: welcome.session,
            tag: welcome.session_tag,
            keys: session_keys,
            generation,
            target,
        }));
        self.stats
            .paired_target
            .store(target as u64 + 1, Ordering::Release);
        self.shared
            .peer_session
            .store(generation, Ordering::Release);
        self.shared.peer_ready.store(true, Ordering::Release);
        self.stats.ready.store(true, Ordering::Release);
        self.publisher.enable(true);
        let retired = self.retired.take();
        self.drop_subscription(retired).await;
        Ok(())
    }
}

/// Whether the operator is engaged (or clutched) as the servo's latest tick says.
fn operator_engaged(shared: &Shared) -> bool {
    shared
        .telemetry
        .load()
        .is_some_and(|r| r.telemetry.engagement != crate::control::Engagement::Disengaged)
}

/// Runs the network side until `stop`: opens the link, handshakes with the start target,
/// then publishes commands and receives states, switching targets on the operator's
/// requests ([`crate::pairing`]). `signalled` is set when the program was asked to stop
/// (before it sets `stop`, after its goodbye): a slave lost in between left for the same
/// reason (a terminal's Ctrl-C reaches both programs of a demo) and is no warning.
pub async fn run(
    cfg: NetConfig,
    shared: Arc<Shared>,
    stats: Arc<NetStats>,
    stop: Arc<AtomicBool>,
    signalled: Arc<AtomicBool>,
    io: PairingIo,
) -> Result<(), NetError> {
    let PairingIo {
        mut requests,
        report,
    } = io;
    let keys: Vec<KeySpace> = cfg
        .targets
        .iter()
        .map(|t| KeySpace::new(&t.robot, t.arm.as_str()))
        .collect::<Result<_, _>>()
        .map_err(|e| NetError::Keys(e.to_string()))?;
    if keys.is_empty() || cfg.start_target >= keys.len() {
        return Err(NetError::Keys("no target to start on".into()));
    }
    cfg.auth.log_setup();
    let deadline = cfg.connect_timeout.map(|t| tokio::time::Instant::now() + t);
    let link = Link::open(&cfg.link).await?;
    let grant: Arc<Mailbox<Option<Grant>>> = Arc::new(Mailbox::new());
    let state_filter = Arc::new(SessionSequenceFilter::default());
    // Publishers of every target, declared once: a publisher costs nothing until it puts.
    let mut commands = Vec::with_capacity(keys.len());
    let mut releases = Vec::with_capacity(keys.len());
    for k in &keys {
        commands.push(link.publisher::<Command>(&k.cmd()).await?);
        releases.push(link.publisher::<Release>(&k.release()).await?);
    }
    // Every target's slave liveliness, watched from the start (token events are rare), so
    // that a switch does not wait for a subscription with history.
    let mut watchers = Vec::with_capacity(keys.len());
    for k in &keys {
        watchers.push(link.watch_peer(k, Role::Slave).await?);
    }
    let period = Duration::from_secs_f64(1.0 / cfg.command_rate_hz);
    stats
        .command_period_ns
        .store(period.as_nanos() as u64, Ordering::Relaxed);
    let publisher = CommandPublisher::start(
        Arc::new(commands),
        &shared,
        Arc::clone(&stats),
        period,
        Arc::clone(&grant),
        cfg.deadband,
    )?;
    let mut net = NetSide {
        cfg: &cfg,
        link: &link,
        keys: &keys,
        shared: &shared,
        stats: &stats,
        grant: &grant,
        state_filter: &state_filter,
        publisher: &publisher,
        releases: &releases,
        attached: None,
        retired: None,
        session_token: None,
    };
    let mut pairing = Pairing::new(keys.len(), cfg.start_target);

    let result = async {
        // A request taken by a wait below, to be decided at the top of the loop.
        let mut pending: Option<TimedRequest> = None;
        while !stop.load(Ordering::Relaxed) {
            if let Some(r) = pending.take().or_else(|| requests.try_next()) {
                decide(&mut net, &mut pairing, r, &report).await;
                continue;
            }
            let target = match pairing.phase() {
                Phase::Unpaired => {
                    tokio::select! {
                        r = requests.next() => pending = Some(r),
                        () = stopped(&stop) => {}
                    }
                    continue;
                }
                Phase::Paired { .. } => unreachable!("a session loop ends in another phase"),
                Phase::Connecting { target, .. } => target,
            };
            net.attach(target).await?;
            // Only the first handshake has a deadline: a slave lost later is waited for.
            let first = stats.handshakes.load(Ordering::Relaxed) == 0;
            let switching = matches!(
                pairing.phase(),
                Phase::Connecting {
                    requested_at_ns: Some(_),
                    ..
                }
            );
            let on_busy = if switching {
                OnBusy::Unpair
            } else {
                OnBusy::Wait
            };
            let answer = handshake_until_accepted(
                &link,
                &keys[target],
                cfg.targets[target].arm,
                &cfg,
                &stop,
                deadline.filter(|_| first && !switching),
                on_busy,
                &mut requests,
            )
            .await;
            let (welcome, session_keys) = match answer {
                Ok(Handshake::Accepted(w, k)) => (w, k),
                Ok(Handshake::Stopped) => break,
                Ok(Handshake::Interrupted(r)) => {
                    pending = Some(r);
                    continue;
                }
                Ok(Handshake::Busy { software, zid }) => {
                    pairing.on_busy();
                    stats.switches_busy.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(
                        target = %net.name(target),
                        holder = %software,
                        holder_zid = %zid,
                        "the arm asked for is held by another master: this master drives no arm now; select it again when it is free, or another one"
                    );
                    report(&PairingEvent::Busy {
                        target: net.name(target),
                        holder_zid: zid,
                    });
                    net.detach().await;
                    continue;
                }
                // A switch that cannot succeed leaves the master unpaired; the start's (and
                // a lost session's) end the program, as they always did.
                Err(e) if switching && !matches!(e, NetError::Link(_)) => {
                    pairing.on_failed();
                    stats.switches_failed.fetch_add(1, Ordering::Relaxed);
                    tracing::error!(target = %net.name(target), error = %e, "the switch failed: this master drives no arm now");
                    report(&PairingEvent::Failed {
                        target: net.name(target),
                        reason: e.to_string(),
                    });
                    net.detach().await;
                    continue;
                }
                Err(e) => return Err(e),
            };
            let now = monotonic_ns();
            let ready_ns = pairing.on_accepted(now);
            net.install(target, &welcome, session_keys).await?;
            if let Some(ns) = ready_ns {
                stats.ready_time.record(ns);
                stats.switches_ready.fetch_add(1, Ordering::Relaxed);
                stats.last_ready_ns.store(ns, Ordering::Relaxed);
                tracing::info!(
                    target = %net.name(target),
                    ready_ms = ns as f64 * 1e-6,
                    "paired: the new arm engages on a fresh press of the deadman"
                );
            } else if cfg.targets.len() > 1 {
                tracing::info!(target = %net.name(target), "paired");
            }
            report(&PairingEvent::Ready {
                target: net.name(target),
                ready_ms: ready_ns.map(|ns| ns as f64 * 1e-6),
            });
            let watcher_losses = watchers[target].losses();
            let mut lost = SessionLoss::new(&stats);
            loop {
                let mut moved = false;
                tokio::select! {
                    () = tokio::time::sleep(SESSION_POLL) => {}
                    r = requests.next() => {
                        let before = pairing.phase();
                        decide(&mut net, &mut pairing, r, &report).await;
                        moved = pairing.phase() != before;
                    }
                }
                if moved {
                    break;
                }
                stats
                    .welcomes_ignored
                    .store(link.extra_welcomes(), Ordering::Relaxed);
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                if lost.check(&stats, monotonic_ns()) {
                    tracing::warn!(
                        "the session ended under this master (another master took over, or the slave released it): commands stop, handshaking again; engaging needs a fresh release → press of the deadman"
                    );
                    stats.sessions_lost.fetch_add(1, Ordering::Relaxed);
                    net.stop_commanding().await;
                    net.session_token = None;
                    grant.store(None);
                    pairing.on_lost();
                    break;
                }
                if watchers[target].losses() != watcher_losses {
                    if signalled.load(Ordering::Relaxed) {
                        tracing::info!("slave gone as the master stops");
                    } else {
                        tracing::warn!(
                            "slave lost; commands stop until it is back and answers the handshake"
                        );
                    }
                    net.stop_commanding().await;
                    net.session_token = None;
                    grant.store(None);
                    pairing.on_lost();
                    break;
                }
            }
        }
        Ok::<(), NetError>(())
    }
    .await;
    net.stop_commanding().await;
    // Give the session back, so that another master need not wait for the command timeout.
    let released = net.release_session().is_some();
    if released {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    net.detach().await;
    drop(net);
    publisher.stop();
    // Let the release leave, and the states sent before the undeclaration arrive, before the
    // session closes.
    tokio::time::sleep(Duration::from_millis(20)).await;
    // zenoh's close waits for a connection attempt in flight (a QUIC one times out after
    // 10 s): a master that gave up has no session to close cleanly and must not wait for it.
    let close_within = match &result {
        Err(NetError::NoSlave { .. }) => Duration::from_millis(100),
        _ => Duration::from_secs(2),
    };
    if tokio::time::timeout(close_within, link.close())
        .await
        .is_err()
    {
        tracing::debug!(?close_within, "the zenoh session did not close in time");
    }
    result
}

/// Carries out the operator's request `r` ([`Pairing::request`]): refused while engaged;
/// otherwise the current session is given back (commands stopped first) and the phase says
/// what comes next.
async fn decide(
    net: &mut NetSide<'_>,
    pairing: &mut Pairing,
    r: TimedRequest,
    report: &(dyn Fn(&PairingEvent) + Send + Sync),
) {
    let wanted = match r.request {
        Request::Select(i) => net.name(i.min(net.cfg.targets.len() - 1)),
        Request::Next => "next".into(),
        Request::Release => "release".into(),
    };
    match pairing.request(r, operator_engaged(net.shared)) {
        Decision::Stay => {
            tracing::info!(wanted = %wanted, "already on that target (or none to release): nothing to do");
            if let Some(t) = pairing
                .target()
                .filter(|_| matches!(pairing.phase(), Phase::Paired { .. }))
            {
                report(&PairingEvent::Ready {
                    target: net.name(t),
                    ready_ms: None,
                });
            }
        }
        Decision::RefusedEngaged => {
            net.stats.switches_refused.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(
                wanted = %wanted,
                "switch refused: the operator is engaged; release the deadman first (the arm is not given up under a moving hand)"
            );
            report(&PairingEvent::RefusedEngaged { wanted });
        }
        Decision::Switch { to, .. } => {
            net.stats.switches.fetch_add(1, Ordering::Relaxed);
            net.stop_commanding().await;
            net.release_session();
            net.stats.paired_target.store(0, Ordering::Release);
            tracing::info!(target = %net.name(to), "switching: handshaking with the new arm");
        }
        Decision::Unpair { .. } => {
            net.stop_commanding().await;
            let released = net.release_session();
            net.stats.paired_target.store(0, Ordering::Release);
            if released.is_some() {
                // Let the release end the session before the token's loss does.
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            net.detach().await;
            if let Some(t) = released {
                tracing::info!(target = %net.name(t), "released: this master drives no arm now");
                report(&PairingEvent::Released {
                    target: net.name(t),
                });
            }
        }
    }
}

/// The process's monotonic clock (the one every `_ns` field is stamped with).
pub fn clock() -> u64 {
    monotonic_ns()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A state answering a command sent at `t1` (master clock): `forward` ns to the slave,
    /// `hold` ns there, `backward` ns back; the slave's clock is `offset` ns ahead.
    fn answer(
        seq: u64,
        t1: u64,
        timing: [u64; 3],
        offset: u64,
        mode: SlaveMode,
    ) -> Received<State> {
        let [forward, hold, backward] = timing;
        Received {
            msg: State {
                seq,
                echo_seq: seq,
                echo_sent_ns: t1,
                slave_recv_ns: t1 + forward + offset,
                slave_sent_ns: t1 + forward + hold + offset,
                mode,
                ..State::default()
            },
            recv_ns: t1 + forward + hold + backward,
        }
    }

    #[test]
    fn command_age_is_one_way_delay_plus_hold_whatever_the_clock_offset() {
        let stats = NetStats::default();
        let clock = ClockOffset::default();
        let offset = 3_600_000_000_000; // the slave started an hour earlier
        for i in 1..=100 {
            let t1 = i * 1_000_000;
            // Commands keep flowing: one was published just before this state arrived.
            stats
                .last_publish_ns
                .store(t1 + 40_000_000, Ordering::Relaxed);
            stats.on_state(
                &answer(
                    i,
                    t1,
                    [20_000_000, 500_000, 20_000_000],
                    offset,
                    SlaveMode::Engaged,
                ),
                &clock,
            );
        }
        assert_eq!(clock.offset_ns(), Some(offset as i64));
        let age = stats.command_age.summary();
        assert_eq!(age.count, 100);
        // 20.5 ms, read at the upper edge of its 10 µs bucket.
        assert!((age.us().p50_us - 20_500.0).abs() <= 10.0, "{age:?}");
        assert!((stats.rtt.summary().us().p50_us - 40_500.0).abs() <= 10.0);
    }

    #[test]
    fn a_command_that_ages_because_the_master_stopped_is_not_counted() {
        let stats = NetStats::default();
        let clock = ClockOffset::default();
        stats.last_publish_ns.store(1_000_000, Ordering::Relaxed);
        // Acted on 1 ms after the last publish: counted; 30 ms after: the master had stopped.
        for (seq, hold) in [(1, 500_000), (2, 30_000_000)] {
            stats.on_state(
                &answer(
                    seq,
                    1_000_000,
                    [500_000, hold, 500_000],
                    0,
                    SlaveMode::Engaged,
                ),
                &clock,
            );
        }
        assert_eq!(stats.command_age.summary().count, 1);
    }

    #[test]
    fn a_holding_slave_adds_no_command_age() {
        let stats = NetStats::default();
        let clock = ClockOffset::default();
        stats.on_state(
            &answer(
                1,
                1_000_000,
                [1_000, 2_000_000_000, 1_000],
                0,
                SlaveMode::Holding,
            ),
            &clock,
        );
        assert_eq!(stats.command_age.summary().count, 0);
        assert_eq!(stats.states.arrivals(), 1);
    }
}
