//! A passive zenoh peer that records every `State` a slave publishes, for the process tests:
//! they start real programs and judge them by what the slave says on the wire, as a second
//! master-side observer would see it.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use teleop_protocol::keys::KeySpace;
use teleop_protocol::{decode, State};

use crate::programs::free_tcp_port;

/// States as they arrived, with their arrival instant.
pub type Seen = Arc<Mutex<Vec<(Instant, State)>>>;

/// The watcher: a zenoh peer connected to the slave, listening on a port of its own (which
/// a master may connect to as well, so that the three form one mesh without scouting).
#[derive(Debug)]
pub struct StateWatcher {
    /// Where the watcher listens, e.g. `tcp/127.0.0.1:40000`.
    pub endpoint: String,
    seen: Seen,
    session: zenoh::Session,
    _sub: zenoh::pubsub::Subscriber<()>,
    runtime: tokio::runtime::Runtime,
}

impl StateWatcher {
    /// Connects to the slave at `slave_endpoint` and records the states of `baxter/left`.
    pub fn start(slave_endpoint: &str) -> anyhow::Result<StateWatcher> {
        let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()?;
        let seen: Seen = Arc::default();
        let (session, sub) = runtime.block_on(async {
            let config = zenoh::Config::from_json5(&format!(
                r#"{{ mode: "peer", connect: {{ endpoints: ["{slave_endpoint}"] }},
                     listen: {{ endpoints: ["{endpoint}"] }},
                     scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}"#
            ))
            .map_err(|e| anyhow::anyhow!("watcher config: {e}"))?;
            let session = zenoh::open(config)
                .await
                .map_err(|e| anyhow::anyhow!("watcher session: {e}"))?;
            let keys = KeySpace::new("baxter", "left")?;
            let sink = seen.clone();
            let sub = session
                .declare_subscriber(keys.state())
                .callback(move |s| {
                    if let Ok(st) = decode::<State>(&s.payload().to_bytes()) {
                        if let Ok(mut v) = sink.lock() {
                            v.push((Instant::now(), st));
                        }
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("watcher subscriber: {e}"))?;
            Ok::<_, anyhow::Error>((session, sub))
        })?;
        Ok(StateWatcher {
            endpoint,
            seen,
            session,
            _sub: sub,
            runtime,
        })
    }

    /// The watcher's zenoh session (for tests that also publish).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The runtime the session runs on.
    pub fn runtime(&self) -> &tokio::runtime::Runtime {
        &self.runtime
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<(Instant, State)>> {
        self.seen.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Waits until `pred` holds for the latest state and returns when that state arrived;
    /// panics naming `what`, the last mode and fault, and `context()` after `timeout`.
    pub fn wait_for(
        &self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&State) -> bool,
        context: impl Fn() -> String,
    ) -> Instant {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some((t, s)) = self.lock().last() {
                if pred(s) {
                    return *t;
                }
            }
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {what}; last state {:?}\n{}",
                self.lock().last().map(|(_, s)| (s.mode, s.fault)),
                context()
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Waits until a state seen after `since` satisfies `pred` and returns when the first
    /// such state arrived (not when this poll noticed it), or panics after `timeout`.
    pub fn first_since(
        &self,
        since: Instant,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&State) -> bool,
    ) -> Instant {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some((t, _)) = self.states_since(since).iter().find(|(_, s)| pred(s)) {
                return *t;
            }
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Every state seen so far.
    pub fn states(&self) -> Vec<(Instant, State)> {
        self.lock().clone()
    }

    /// The states that arrived at or after `t`.
    pub fn states_since(&self, t: Instant) -> Vec<(Instant, State)> {
        self.lock()
            .iter()
            .filter(|(ts, _)| *ts >= t)
            .copied()
            .collect()
    }

    /// The latest state; panics if none arrived yet.
    pub fn latest(&self) -> State {
        self.lock().last().expect("a state from the slave").1
    }
}
