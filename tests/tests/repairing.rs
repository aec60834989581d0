//! Re-pairing at run time (issue #28, item 4): operators move their devices between arms
//! without restarting anything. Three masters (simulated operators whose deadman goes down
//! and up every second) and three slaves (kinematic arms of three robots) over loopback
//! zenoh, and a passive peer that records every command and state of every arm. A seeded
//! random sequence of requests (`select <robot>/<arm>` and `release` on the masters'
//! standard input; the seed is printed, `TELEOP_SEED` replays one) moves the masters between
//! the arms, free ones and held ones. Checked at the arms, from what the observer saw:
//! - no arm ever had two sessions commanding it in overlap (each session's commands are one
//!   unbroken run in the order they reached the arm), and no slave counted a foreign or
//!   unauthenticated command;
//! - every session started with the master disengaged (its first command says the operator
//!   is not present): a deadman held across the switch did not engage the new arm;
//! - every switch to a free arm became ready, every switch to a held one was answered busy,
//!   and the new arm saw the new session's first command within the bound after the
//!   request; sessions long enough for a press engaged their arm.
//!
//! A second test drives the device gesture: the clutch held alone while disengaged moves
//! the master to the next target, and a clutch held while engaged does not.

mod arms_common;

use std::collections::HashSet;
use std::io::{BufRead, Write};
use std::process::{ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use arms_common::{ArmLog, Keep, KinematicSlave, Observer};
use teleop_lab::programs::{free_tcp_port, program, ChildGuard};
use teleop_master::device::sim::script::Script;
use teleop_protocol::{SessionId, SlaveMode};

/// One test at a time: each runs six or three programs with 1 kHz loops on 2 cores.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The left arms of `robots`, each a slave of the kinematic arm listening on its own port and
/// connected to an observer that keeps their commands and states: what both tests stand on.
struct Arms {
    dir: tempfile::TempDir,
    obs: Observer,
    slaves: Vec<ChildGuard>,
    /// The masters' `[[link.targets]]`, one per arm.
    targets: String,
    /// What each master connects to: every slave, and the observer.
    with_observer: Vec<String>,
}

impl Arms {
    fn start(robots: &[String]) -> Arms {
        let dir = tempfile::tempdir().unwrap();
        let arms: Vec<(&str, &str)> = robots.iter().map(|r| (r.as_str(), "left")).collect();
        let obs = Observer::start(&arms, Keep::CommandsAndStates);
        let endpoints: Vec<String> = robots
            .iter()
            .map(|_| format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap()))
            .collect();
        let slaves = robots
            .iter()
            .zip(&endpoints)
            .map(|(r, e)| slave(dir.path(), r, e, &obs.endpoint))
            .collect();
        let targets = robots
            .iter()
            .map(|r| format!("[[link.targets]]\nrobot = \"{r}\"\narm = \"left\"\n"))
            .collect();
        let with_observer = endpoints
            .iter()
            .cloned()
            .chain([obs.endpoint.clone()])
            .collect();
        Arms {
            dir,
            obs,
            slaves,
            targets,
            with_observer,
        }
    }
}

/// A slave of the kinematic arm of `robot`'s left arm, listening on `endpoint` and connected
/// to the observer, once it accepts connections.
fn slave(dir: &std::path::Path, robot: &str, endpoint: &str, observer: &str) -> ChildGuard {
    let config = dir.join(format!("slave-{robot}.toml"));
    std::fs::write(&config, format!("[network]\nrobot = \"{robot}\"\n")).unwrap();
    KinematicSlave {
        label: robot,
        side: "left",
        endpoint,
        config: &config,
        connect: &[observer],
        duration_s: 120,
        listen_timeout: Duration::from_secs(30),
    }
    .start()
}

/// A master: its process, its standard input, and the `pairing …` lines of its stdout.
struct Master {
    name: String,
    child: ChildGuard,
    stdin: ChildStdin,
    events: Receiver<String>,
}

impl Master {
    fn start(
        dir: &std::path::Path,
        name: &str,
        config_text: &str,
        buttons_csv: &str,
        slaves: &[String],
    ) -> Master {
        let config = dir.join(format!("{name}.toml"));
        // Six programs and the observer share 2 cores here, and what is measured is the
        // switch, not the loops: no spinning before each tick, and commands at 250 Hz (the
        // observer decodes every command and state of three arms).
        std::fs::write(&config, format!("[loop]\nspin_us = 0.0\n{config_text}")).unwrap();
        let recording = dir.join(format!("{name}.csv"));
        std::fs::write(&recording, buttons_csv).unwrap();
        let mut cmd = Command::new(program("teleop-master").unwrap());
        cmd.args(["run", "--recording"])
            .arg(&recording)
            .arg("--config")
            .arg(&config)
            .args(["--seconds", "100", "--quiet", "--connect-timeout", "40"])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped());
        // Each slave, and the observer (zenoh peers do not relay: it must be a direct
        // peer of the masters to see their commands).
        for s in slaves {
            cmd.args(["--connect", s]);
        }
        let mut child = ChildGuard::spawn("teleop-master", &mut cmd).unwrap();
        let stdin = child.child_mut().stdin.take().unwrap();
        let stdout = child.child_mut().stdout.take().unwrap();
        let (tx, events) = std::sync::mpsc::channel();
        let label = name.to_owned();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                eprintln!("{label} | {line}");
                if line.starts_with("pairing ") && tx.send(line).is_err() {
                    break;
                }
            }
        });
        Master {
            name: name.to_owned(),
            child,
            stdin,
            events,
        }
    }

    fn send(&mut self, line: &str) {
        writeln!(self.stdin, "{line}").unwrap();
        self.stdin.flush().unwrap();
    }

    /// The next `pairing …` line, within `timeout`.
    fn event(&self, timeout: Duration) -> String {
        match self.events.recv_timeout(timeout) {
            Ok(line) => line,
            Err(RecvTimeoutError::Timeout) => {
                panic!("{}: no pairing event within {timeout:?}", self.name)
            }
            Err(RecvTimeoutError::Disconnected) => panic!("{}: its output ended", self.name),
        }
    }
}

/// The value of `key=` in an event line.
fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
}

/// A pose recording that holds the stylus at the script centre for `seconds`, with the
/// buttons given per 50 ms slot by `buttons(t) -> (deadman, clutch)`.
fn hold_csv(seconds: f64, buttons: impl Fn(f64) -> (bool, bool)) -> String {
    let c = Script::named("hold").unwrap().center_m;
    let mut csv = String::from("t_s,x_m,y_m,z_m,button1,button2\n");
    let slots = (seconds / 0.05) as usize;
    for i in 0..=slots {
        let t = i as f64 * 0.05;
        let (b1, b2) = buttons(t);
        csv.push_str(&format!(
            "{t:.2},{},{},{},{},{}\n",
            c.x,
            c.y,
            c.z,
            u8::from(b1),
            u8::from(b2)
        ));
    }
    csv
}

/// SplitMix64: a seeded sequence with no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }

    fn chance(&mut self, p: f64) -> bool {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
}

fn quantile_ms(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The sessions of one arm as the commands reached it: (session, first arrival, last
/// arrival, its first command's operator_present), and how many times a session's commands
/// came back after another session's had begun (two commanders in overlap).
fn sessions(log: &ArmLog) -> (Vec<(SessionId, Instant, Instant, bool)>, usize) {
    let mut cmds: Vec<(Instant, SessionId, bool)> = log
        .commands
        .iter()
        .map(|(t, c)| (*t, c.session, c.buttons.operator_present))
        .collect();
    cmds.sort_by_key(|c| c.0);
    let mut runs: Vec<(SessionId, Instant, Instant, bool)> = Vec::new();
    let mut seen = HashSet::new();
    let mut overlaps = 0;
    for (t, session, present) in cmds {
        match runs.last_mut() {
            Some(run) if run.0 == session => run.2 = t,
            _ => {
                if !seen.insert(session) {
                    overlaps += 1;
                }
                runs.push((session, t, t, present));
            }
        }
    }
    (runs, overlaps)
}

/// The target for a switch to be ready (request → the new session's accepted
/// Welcome), ms, on loopback: bounded here at the median. This machine has 2 cores, and
/// this test runs six programs with 1 kHz and 250 Hz loops and an observer decoding every
/// message on them, beside whatever else runs (other builds: load average 8 to 16 in the
/// runs measured, docs/fleet.md); a switch is a dozen cross-process hops (the request, the
/// release, the hello and its answer, each a wake-up of another process's thread), and
/// under that load single switches took up to 118 ms while the median stayed at 47-60 ms
/// (12-50 ms for one master and two slaves). On the same machine quiet (load average 6):
/// p50 7.8 ms, max 19 ms, so twice the quiet figure would fail whenever anything else runs.
const READY_P50_MAX_MS: f64 = 100.0;

/// Every switch, ms: twice the target, for the loaded machine above; a switch that
/// waits for a timer of its own (the handshake's 200 ms retry, the publisher's 100 ms
/// pause limit) or for a second hello fails it.
const READY_MAX_MS: f64 = 200.0;

/// The same at the arm (the request written → the new session's first command reaching the
/// arm's peer), ms: the ready time plus the new token, the publisher's next tick (4 ms at
/// 250 Hz) and the observer's own delivery (measured p50 108 ms, max 195 ms at load 16).
const AT_ARM_P50_MAX_MS: f64 = 150.0;
const AT_ARM_MAX_MS: f64 = 300.0;

#[test]
fn many_random_handovers_between_three_masters_and_three_arms_never_give_one_arm_two_commanders() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let seed: u64 = std::env::var("TELEOP_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos() as u64
        });
    eprintln!("seed {seed} (TELEOP_SEED={seed} replays it)");
    let mut rng = Rng(seed);
    let robots: Vec<String> = (0..3).map(|i| format!("r{i}")).collect();
    let names: Vec<String> = robots.iter().map(|r| format!("{r}/left")).collect();
    let Arms {
        dir,
        obs,
        mut slaves,
        targets,
        with_observer,
    } = Arms::start(&robots);
    let mut masters: Vec<Master> = (0..3)
        .map(|m| {
            // The deadman down 0.6 s of every second, each operator at its own phase: a
            // request lands while engaged (refused) or disengaged, and after a busy arm or
            // a release the press is often held across the next switch.
            let phase = m as f64 * 0.31;
            let csv = hold_csv(100.0, |t| (((t + phase) % 1.0) < 0.6, false));
            Master::start(
                dir.path(),
                &format!("m{m}"),
                &format!(
                    "[link]\nrobot = \"r{m}\"\narm = \"left\"\ncommand_rate_hz = 250.0\n{targets}"
                ),
                &csv,
                &with_observer,
            )
        })
        .collect();
    // Each master starts on its own arm.
    let mut at: Vec<Option<usize>> = vec![None; 3];
    let mut holder: Vec<Option<usize>> = vec![None; 3];
    // When each master's script began (its first session, a few ms before its haptic loop
    // and script start): the phase of its deadman is known from it, to within the time its
    // line takes to reach here.
    let mut t0: Vec<Instant> = vec![Instant::now(); 3];
    for (m, master) in masters.iter().enumerate() {
        let e = master.event(Duration::from_secs(60));
        t0[m] = Instant::now();
        assert_eq!(field(&e, "target"), Some(names[m].as_str()), "{e}");
        at[m] = Some(m);
        holder[m] = Some(m);
    }

    // Where master m is in its deadman's cycle. Best from the arm: the first engaged command
    // of the first session on arm m (master m's own) marks the start of a press (the first
    // press after the handshake engages, or the first fresh one after a press held since the
    // start). Until that arrives, from the first session's ready line, which a loaded machine
    // delays by its handshake: a CI run put a request thought 0.2 s into a press just before
    // the next one began, so the fresh press engaged 6 ms into the new session.
    let phase_of = |m: usize, t0: &[Instant]| {
        let log = obs.logs[m].lock().unwrap();
        let first_session = log.commands.first().map(|c| c.1.session);
        let press_start = log
            .commands
            .iter()
            .take_while(|c| Some(c.1.session) == first_session)
            .find(|c| c.1.buttons.operator_present)
            .map(|c| c.0);
        match press_start {
            Some(t) => t.elapsed().as_secs_f64() % 1.0,
            None => (t0[m].elapsed().as_secs_f64() + m as f64 * 0.31) % 1.0,
        }
    };
    // (master, arm, when asked, ready_ms the master reported, the deadman held across it)
    let mut handovers: Vec<(usize, usize, Instant, f64, bool)> = Vec::new();
    let (mut refused, mut busy, mut released) = (0, 0, 0);
    let started = Instant::now();
    while handovers.len() < 60 && started.elapsed() < Duration::from_secs(30) {
        let m = rng.below(3) as usize;
        let request = match at[m] {
            Some(_) if rng.chance(0.15) => None,
            _ => {
                let others: Vec<usize> = (0..3).filter(|&a| Some(a) != at[m]).collect();
                Some(others[rng.below(others.len() as u64) as usize])
            }
        };
        let line = match request {
            Some(a) => format!("select {}", names[a]),
            None => "release".to_string(),
        };
        // An unpaired master's deadman, pressed while it drove no arm, is held across the
        // switch when the request goes 0.15-0.3 s into its 0.6 s press: the new arm must not
        // engage on it (checked at the arm below).
        let held = at[m].is_none() && request.is_some();
        if held {
            let phase = phase_of(m, &t0);
            let wait_s = (0.2 - phase).rem_euclid(1.0);
            std::thread::sleep(Duration::from_secs_f64(wait_s));
        }
        let (asked, event) = loop {
            let asked = Instant::now();
            masters[m].send(&line);
            let e = masters[m].event(Duration::from_secs(10));
            if e.starts_with("pairing refused") {
                assert_eq!(field(&e, "reason"), Some("engaged"), "{e}");
                refused += 1;
                std::thread::sleep(Duration::from_millis(60 + rng.below(200)));
                continue;
            }
            break (asked, e);
        };
        // Whatever the outcome, the old arm was given back.
        if let Some(old) = at[m].take() {
            holder[old] = None;
        }
        let kind = event.split_whitespace().nth(1).unwrap_or_default();
        match (request, kind) {
            (Some(a), "ready") => {
                assert_eq!(field(&event, "target"), Some(names[a].as_str()), "{event}");
                assert_eq!(
                    holder[a], None,
                    "m{m} was paired with {} while m{:?} held it: {event}",
                    names[a], holder[a]
                );
                let ms: f64 = field(&event, "ready_ms").unwrap().parse().unwrap();
                holder[a] = Some(m);
                at[m] = Some(a);
                handovers.push((m, a, asked, ms, held));
            }
            (Some(a), "busy") => {
                assert!(
                    holder[a].is_some_and(|h| h != m),
                    "{} is free, yet m{m} was told busy: {event}",
                    names[a]
                );
                busy += 1;
            }
            (None, "released") => released += 1,
            _ => panic!("m{m} asked `{line}` and got `{event}`"),
        }
        std::thread::sleep(Duration::from_millis(rng.below(300)));
    }
    // The last sessions run on a little, then everything stops.
    std::thread::sleep(Duration::from_millis(1500));
    for master in &mut masters {
        let status = master.child.stop(Duration::from_secs(10)).unwrap();
        assert!(status.success(), "{}: {status:?}", master.name);
    }
    std::thread::sleep(Duration::from_millis(300));
    for s in &mut slaves {
        s.stop(Duration::from_secs(10)).unwrap();
    }

    eprintln!(
        "{} handovers in {:.1} s, {refused} requests refused while engaged, {busy} busy, {released} releases",
        handovers.len(),
        started.elapsed().as_secs_f64()
    );
    // The seeded schedule decides how many requests find a free arm: 29, 31 and 34 in three
    // runs; 20 is still many handovers and leaves room for the seed.
    assert!(handovers.len() >= 20, "only {} handovers", handovers.len());
    assert!(busy > 0 && refused > 0, "busy {busy}, refused {refused}");

    // At the arms.
    let mut at_arm_ms = Vec::new();
    let mut long_sessions = 0;
    let mut held_across = 0;
    let mut soonest_engage_ms = f64::INFINITY;
    for (a, log) in obs.logs.iter().enumerate() {
        let log = log.lock().unwrap();
        let (runs, overlaps) = sessions(&log);
        assert_eq!(
            overlaps, 0,
            "{}: a session's commands came back after another's had begun: two commanders",
            names[a]
        );
        for (session, first, last, present) in &runs {
            assert!(
                !present,
                "{}: session {session:?} began with the operator engaged (a press held across the switch engaged it)",
                names[a]
            );
            // A session long enough for a release and a press engaged its arm.
            if *last - *first > Duration::from_millis(2200) {
                long_sessions += 1;
                let engaged = log
                    .states
                    .iter()
                    .any(|(t, s)| t > first && t < last && s.mode == SlaveMode::Engaged);
                assert!(
                    engaged,
                    "{}: a session of {:?} never engaged",
                    names[a],
                    *last - *first
                );
            }
        }
        let last = log.states.last().map(|(_, s)| s.counters).unwrap();
        assert_eq!(
            (last.foreign, last.unauthenticated),
            (0, 0),
            "{}: foreign or unauthenticated commands",
            names[a]
        );
        eprintln!("{}: {} sessions", names[a], runs.len());
        for (m, arm, asked, _, held) in &handovers {
            if *arm != a {
                continue;
            }
            // The first command after the request of a session not seen before it.
            let before: HashSet<SessionId> = log
                .commands
                .iter()
                .filter(|c| c.0 <= *asked)
                .map(|c| c.1.session)
                .collect();
            let first = log
                .commands
                .iter()
                .filter(|c| c.0 > *asked && !before.contains(&c.1.session))
                .map(|c| c.0)
                .min()
                .unwrap_or_else(|| panic!("m{m}'s session never reached {}", names[a]));
            at_arm_ms.push((first - *asked).as_secs_f64() * 1e3);
            if *held {
                // The new session's first command engaged: it must follow a release and a
                // fresh press, at least the rest of the held press (0.3 s and more) later;
                // a press held across the switch would engage within a few ticks.
                held_across += 1;
                let session = log
                    .commands
                    .iter()
                    .find(|c| c.0 == first && !before.contains(&c.1.session))
                    .map(|c| c.1.session)
                    .unwrap();
                if let Some(engaged) = log
                    .commands
                    .iter()
                    .filter(|c| c.1.session == session && c.1.buttons.operator_present)
                    .map(|c| c.0)
                    .min()
                {
                    let ms = (engaged - first).as_secs_f64() * 1e3;
                    soonest_engage_ms = soonest_engage_ms.min(ms);
                    assert!(
                        ms >= 150.0,
                        "m{m} on {}: engaged {ms:.0} ms after its session began, with the deadman held across the switch",
                        names[a]
                    );
                }
            }
        }
    }
    assert!(long_sessions > 0, "no session lasted long enough to engage");
    assert!(held_across > 0, "no switch with the deadman held across it");
    let mut ready_ms: Vec<f64> = handovers.iter().map(|h| h.3).collect();
    eprintln!(
        "{held_across} switches with the deadman held across them; the new arm engaged {:.0} ms after the session's first command at the soonest (a fresh press is at least the rest of the press away)",
        soonest_engage_ms
    );
    ready_ms.sort_by(f64::total_cmp);
    at_arm_ms.sort_by(f64::total_cmp);
    eprintln!(
        "ready (request → accepted welcome, the masters' figure): p50 {:.1} ms, p90 {:.1} ms, max {:.1} ms over {} handovers",
        quantile_ms(&ready_ms, 0.5),
        quantile_ms(&ready_ms, 0.9),
        quantile_ms(&ready_ms, 1.0),
        ready_ms.len()
    );
    eprintln!(
        "at the arm (request written → the new session's first command at the arm): p50 {:.1} ms, p90 {:.1} ms, max {:.1} ms",
        quantile_ms(&at_arm_ms, 0.5),
        quantile_ms(&at_arm_ms, 0.9),
        quantile_ms(&at_arm_ms, 1.0),
    );
    eprintln!("{long_sessions} sessions long enough to engage, all engaged");
    for (what, v, p50_max, max) in [
        ("ready", &ready_ms, READY_P50_MAX_MS, READY_MAX_MS),
        ("at the arm", &at_arm_ms, AT_ARM_P50_MAX_MS, AT_ARM_MAX_MS),
    ] {
        assert!(
            quantile_ms(v, 1.0) <= max,
            "{what}: max {:.1} ms",
            quantile_ms(v, 1.0)
        );
        assert!(
            quantile_ms(v, 0.5) <= p50_max,
            "{what}: p50 {:.1} ms",
            quantile_ms(v, 0.5)
        );
    }
}

#[test]
fn the_clutch_held_alone_while_disengaged_moves_the_device_to_the_next_arm() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let robots: Vec<String> = (0..2).map(|i| format!("g{i}")).collect();
    let Arms {
        dir,
        obs,
        mut slaves,
        targets,
        with_observer,
    } = Arms::start(&robots);
    // Engaged on g0 from 0.5 to 1.0 s; the clutch alone from 1.5 to 2.7 s (the gesture: the
    // next target at 2.5 s); engaged on g1 from 3.0 s, clutched from 4.0 to 5.3 s (a clutch
    // while engaged is no gesture); released at 6 s.
    let csv = hold_csv(7.0, |t| {
        let deadman = (0.5..1.0).contains(&t) || (3.0..6.0).contains(&t);
        let clutch = (1.5..2.7).contains(&t) || (4.0..5.3).contains(&t);
        (deadman, clutch)
    });
    let config = format!("[link]\ncommand_rate_hz = 250.0\n{targets}");
    let mut master = Master::start(dir.path(), "gesture", &config, &csv, &with_observer);
    let start = master.event(Duration::from_secs(60));
    assert_eq!(field(&start, "target"), Some("g0/left"), "{start}");
    assert!(field(&start, "ready_ms").is_none(), "{start}");
    let switched = master.event(Duration::from_secs(10));
    assert_eq!(field(&switched, "target"), Some("g1/left"), "{switched}");
    let ms: f64 = field(&switched, "ready_ms").unwrap().parse().unwrap();
    eprintln!("the gesture's switch was ready in {ms:.1} ms");
    assert!(ms <= READY_MAX_MS, "{switched}");
    let status = master.child.wait_timeout(Duration::from_secs(20)).unwrap();
    assert!(status.is_some_and(|s| s.success()), "{status:?}");
    // Nothing else happened: the clutch held while engaged did not switch.
    assert!(master.events.try_recv().is_err(), "a further pairing event");
    std::thread::sleep(Duration::from_millis(300));
    for s in &mut slaves {
        s.stop(Duration::from_secs(10)).unwrap();
    }
    for (a, log) in obs.logs.iter().enumerate() {
        let log = log.lock().unwrap();
        let (runs, overlaps) = sessions(&log);
        assert_eq!((runs.len(), overlaps), (1, 0), "{}", robots[a]);
        let engaged = log
            .states
            .iter()
            .filter(|(_, s)| s.mode == SlaveMode::Engaged)
            .count();
        assert!(engaged > 100, "{}: {engaged} engaged states", robots[a]);
    }
}
