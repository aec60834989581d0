//! The lightweight sessions beyond the real programs: a master side that publishes commands
//! and a slave side that answers with states, each its own zenoh session through the router,
//! speaking the protocol's codec with the programs' QoS (`teleop_protocol::link`'s
//! publishers: express, RealTime, Drop) at the programs' rates.
//!
//! Why not more real programs: each real pair runs a physics-free arm, a 1 kHz haptic loop,
//! a simulated operator and two tokio runtimes, so on 2 cores 25 of them would measure the
//! machine, not the router. The generator keeps the router's load (message rates, sizes,
//! one subscriber per key) and drops the rest. Both of its sides live in this process and
//! read one monotonic clock, so a command's age at the slave side is exact (`recv − sent`),
//! with no clock-offset estimate in between.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{Link, LinkConfig, Subscription, TypedPublisher};
use teleop_protocol::stats::atomic::AtomicHistogram;
use teleop_protocol::time::{monotonic_ns, sleep_until};
use teleop_protocol::{Buttons, Command, State};

/// One generated session: its keys, its two sides and what they counted.
struct GenSession {
    keys: KeySpace,
    _master: Link,
    _slave: Link,
    commands: TypedPublisher<Command>,
    states: TypedPublisher<State>,
    _subs: Vec<Subscription>,
    age: Arc<AtomicHistogram>,
    commands_received: Arc<AtomicU64>,
    states_received: Arc<AtomicU64>,
}

/// What one generated session measured.
#[derive(Debug, Clone)]
pub(super) struct GenResult {
    pub(super) robot: String,
    pub(super) arm: String,
    pub(super) command_age_p50_ms: f64,
    pub(super) command_age_p99_ms: f64,
    pub(super) commands_sent: u64,
    pub(super) commands_received: u64,
    pub(super) states_sent: u64,
    pub(super) states_received: u64,
}

/// The generated sessions, connected.
pub(super) struct Generator {
    rt: tokio::runtime::Runtime,
    sessions: Vec<GenSession>,
}

/// How a generated session's two sides reach each other.
pub(super) enum GenWiring {
    /// Both clients of the router at this endpoint.
    Router(String),
    /// Peer to peer: the slave side listens on a free loopback port, the master side connects
    /// (the generator's own reference, as the direct pair is the programs').
    Direct,
}

impl Generator {
    /// One session per key space, wired by `wiring`.
    pub(super) fn start(wiring: &GenWiring, keys: Vec<KeySpace>) -> anyhow::Result<Generator> {
        use teleop_protocol::link::SessionMode;
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()?;
        let mut sessions = Vec::new();
        for k in keys {
            let (master_cfg, slave_cfg) = match wiring {
                GenWiring::Router(endpoint) => {
                    let c = LinkConfig {
                        mode: Some(SessionMode::Client),
                        connect: vec![endpoint.clone()],
                        multicast_scouting: Some(false),
                        ..LinkConfig::default()
                    };
                    (c.clone(), c)
                }
                GenWiring::Direct => {
                    let endpoint = format!("tcp/127.0.0.1:{}", crate::programs::free_tcp_port()?);
                    let peer = LinkConfig {
                        mode: Some(SessionMode::Peer),
                        multicast_scouting: Some(false),
                        ..LinkConfig::default()
                    };
                    (
                        LinkConfig {
                            connect: vec![endpoint.clone()],
                            ..peer.clone()
                        },
                        LinkConfig {
                            listen: vec![endpoint],
                            ..peer
                        },
                    )
                }
            };
            let s = rt.block_on(async {
                let slave = Link::open(&slave_cfg).await?;
                let master = Link::open(&master_cfg).await?;
                let age = Arc::new(AtomicHistogram::for_loop_periods());
                let commands_received = Arc::new(AtomicU64::new(0));
                let states_received = Arc::new(AtomicU64::new(0));
                let (a, c) = (Arc::clone(&age), Arc::clone(&commands_received));
                let on_cmd = slave
                    .subscribe_with(
                        &k.cmd(),
                        move |r: &teleop_protocol::link::Received<Command>| {
                            a.record(r.recv_ns.saturating_sub(r.msg.sent_ns));
                            c.fetch_add(1, Ordering::Relaxed);
                        },
                    )
                    .await?;
                let s = Arc::clone(&states_received);
                let on_state = master
                    .subscribe_with(
                        &k.state(),
                        move |_: &teleop_protocol::link::Received<State>| {
                            s.fetch_add(1, Ordering::Relaxed);
                        },
                    )
                    .await?;
                let commands = master.publisher::<Command>(&k.cmd()).await?;
                let states = slave.publisher::<State>(&k.state()).await?;
                anyhow::Ok(GenSession {
                    keys: k,
                    _master: master,
                    _slave: slave,
                    commands,
                    states,
                    _subs: vec![on_cmd, on_state],
                    age,
                    commands_received,
                    states_received,
                })
            })?;
            sessions.push(s);
        }
        Ok(Generator { rt, sessions })
    }

    /// Publishes for `seconds` (commands at `command_rate_hz`, states at `state_rate_hz`)
    /// after `warmup_s` unmeasured, then reads each session's counts.
    pub(super) fn run(
        &self,
        seconds: f64,
        warmup_s: f64,
        command_rate_hz: f64,
        state_rate_hz: f64,
    ) -> Vec<GenResult> {
        let _guard = self.rt.enter();
        let period_ns = (1e9 / command_rate_hz) as u64;
        let state_every = (command_rate_hz / state_rate_hz).round().max(1.0) as u64;
        let start = monotonic_ns();
        let warm_end = start + (warmup_s * 1e9) as u64;
        let end = warm_end + (seconds * 1e9) as u64;
        let mut tick: u64 = 0;
        let (mut sent_cmd, mut sent_state) = (0u64, 0u64);
        let mut counts_at_warm: Option<Vec<(u64, u64)>> = None;
        loop {
            let now = monotonic_ns();
            if now >= end {
                break;
            }
            if counts_at_warm.is_none() && now >= warm_end {
                for s in &self.sessions {
                    s.age.reset();
                }
                counts_at_warm = Some(
                    self.sessions
                        .iter()
                        .map(|s| {
                            (
                                s.commands_received.load(Ordering::Relaxed),
                                s.states_received.load(Ordering::Relaxed),
                            )
                        })
                        .collect(),
                );
                (sent_cmd, sent_state) = (0, 0);
            }
            tick += 1;
            let with_state = tick.is_multiple_of(state_every);
            for s in &self.sessions {
                let cmd = Command {
                    seq: tick,
                    sent_ns: monotonic_ns(),
                    buttons: Buttons {
                        operator_present: true,
                        clutch: false,
                    },
                    ..Command::default()
                };
                let _ = s.commands.put(&cmd);
                if with_state {
                    let st = State {
                        seq: tick / state_every,
                        slave_sent_ns: monotonic_ns(),
                        echo_seq: tick,
                        echo_sent_ns: cmd.sent_ns,
                        ..State::default()
                    };
                    let _ = s.states.put(&st);
                }
            }
            if counts_at_warm.is_some() {
                sent_cmd += 1;
                sent_state += u64::from(with_state);
            }
            sleep_until(start + tick * period_ns, 200_000, monotonic_ns);
        }
        // What is in flight lands (loopback: well under this).
        std::thread::sleep(std::time::Duration::from_millis(200));
        let warm = counts_at_warm.unwrap_or_else(|| vec![(0, 0); self.sessions.len()]);
        self.sessions
            .iter()
            .zip(warm)
            .map(|(s, (c0, s0))| {
                let h = s.age.summary();
                GenResult {
                    robot: s.keys.robot().to_owned(),
                    arm: s.keys.arm().to_owned(),
                    command_age_p50_ms: h.p50_ns as f64 * 1e-6,
                    command_age_p99_ms: h.p99_ns as f64 * 1e-6,
                    commands_sent: sent_cmd,
                    commands_received: s.commands_received.load(Ordering::Relaxed) - c0,
                    states_sent: sent_state,
                    states_received: s.states_received.load(Ordering::Relaxed) - s0,
                }
            })
            .collect()
    }
}
