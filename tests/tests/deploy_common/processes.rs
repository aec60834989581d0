//! The processes and sessions the tests through a real zenohd share: zenohd started on a
//! configuration, the real slave started on a zenoh file with its status line read back, a
//! session opened or refused, and plain puts at a key (what an attacker or a load does).
//! One copy, so that the deployment tests (`deploy_tls.rs`) and the policy tests
//! (`policy.rs`) judge the slave by the same counters.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use teleop_lab::programs::{program, ChildGuard};
use teleop_protocol::{encode_to_vec, Buttons};

/// A tokio runtime for the tests' zenoh sessions.
pub(crate) fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// Writes `text` to `dir/name`; returns the path.
pub(crate) fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// Whether a socket is bound to UDP `127.0.0.1:port` (`/proc/net/udp`, whose local address
/// column is `0100007F:PORT` in hex).
pub(crate) fn udp_bound(port: u16) -> bool {
    let local = format!("0100007F:{port:04X}");
    std::fs::read_to_string("/proc/net/udp")
        .unwrap_or_default()
        .lines()
        .skip(1)
        .any(|l| l.split_whitespace().nth(1) == Some(local.as_str()))
}

/// zenohd, its QUIC port on 127.0.0.1 and its log.
#[derive(Debug)]
pub(crate) struct Router {
    pub(crate) child: ChildGuard,
    pub(crate) quic_port: u16,
    log: PathBuf,
}

impl Router {
    /// zenohd with the configuration `config` (already listening on `quic/127.0.0.1:
    /// <quic_port>`), logging to `dir/<name>.log`; returns once its socket is bound.
    pub(crate) fn start(
        zenohd: &Path,
        config: &Path,
        quic_port: u16,
        dir: &Path,
        name: &str,
    ) -> Router {
        let log = dir.join(format!("{name}.log"));
        let out = std::fs::File::create(&log).unwrap();
        let mut child = ChildGuard::spawn(
            "zenohd",
            Command::new(zenohd)
                .arg("--config")
                .arg(config)
                .env("RUST_LOG", "info")
                .stdin(Stdio::null())
                .stdout(out.try_clone().unwrap())
                .stderr(out),
        )
        .unwrap();
        // QUIC is UDP: nothing to connect to before a handshake, so wait for the socket.
        let deadline = Instant::now() + Duration::from_secs(30);
        while !udp_bound(quic_port) {
            assert!(
                child.running(),
                "zenohd exited at start:\n{}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
            assert!(Instant::now() < deadline, "zenohd never listened");
            std::thread::sleep(Duration::from_millis(50));
        }
        Router {
            child,
            quic_port,
            log,
        }
    }

    /// The router's QUIC endpoint.
    pub(crate) fn endpoint(&self) -> String {
        format!("quic/127.0.0.1:{}", self.quic_port)
    }

    /// Its log so far.
    pub(crate) fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

/// The real slave (kinematic arm) and its log.
#[derive(Debug)]
pub(crate) struct Slave {
    pub(crate) child: ChildGuard,
    log: PathBuf,
}

impl Slave {
    /// The left arm of `baxter` with defaults and a status line every 0.2 s.
    pub(crate) fn start(zenoh_config: &Path, dir: &Path) -> Slave {
        let toml = write(dir, "slave.toml", "[network]\nstatus_interval_s = 0.2\n");
        Slave::start_with(zenoh_config, &toml, "left", dir, "slave")
    }

    /// The arm `side` with the slave configuration `config` (which should set a short
    /// `status_interval_s`), logging to `dir/<name>.log`.
    pub(crate) fn start_with(
        zenoh_config: &Path,
        config: &Path,
        side: &str,
        dir: &Path,
        name: &str,
    ) -> Slave {
        let log = dir.join(format!("{name}.log"));
        let out = std::fs::File::create(&log).unwrap();
        let child = ChildGuard::spawn(
            "teleop-slave",
            Command::new(program("teleop-slave").unwrap())
                .args(["run", "--arm", "kinematic", "--side", side, "--config"])
                .arg(config)
                .arg("--zenoh-config")
                .arg(zenoh_config)
                .env("RUST_LOG", "info")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(out),
        )
        .unwrap();
        Slave { child, log }
    }

    /// Its log so far.
    pub(crate) fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// The received-commands count of the slave's latest status line (`commands=N`).
    pub(crate) fn commands(&self) -> Option<u64> {
        self.log().lines().rev().find_map(|l| {
            let (_, rest) = l.split_once(" commands=")?;
            rest.split(|c: char| !c.is_ascii_digit())
                .next()?
                .parse()
                .ok()
        })
    }

    /// Waits for a status line written after now, and returns its count.
    pub(crate) fn fresh_commands(&self) -> u64 {
        let lines = self.log().lines().count();
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            std::thread::sleep(Duration::from_millis(100));
            let log = self.log();
            if log.lines().skip(lines).any(|l| l.contains(" commands=")) {
                return self.commands().unwrap();
            }
            assert!(
                Instant::now() < deadline,
                "the slave stopped reporting its status:\n{log}"
            );
        }
    }

    /// SIGINT; its exit status and its whole log.
    pub(crate) fn stop_with_log(mut self) -> (std::process::ExitStatus, String) {
        let status = self.child.stop(Duration::from_secs(10)).unwrap();
        (status, self.log())
    }

    /// SIGINT, a clean exit, and the count of its final status line.
    pub(crate) fn stop(mut self) -> u64 {
        let status = self.child.stop(Duration::from_secs(10)).unwrap();
        assert!(status.success(), "slave: {status}\n{}", self.log());
        self.commands().expect("the slave's final status line")
    }
}

/// Opens a session, or says why not (an attacker's session may well be refused).
pub(crate) fn open(
    rt: &tokio::runtime::Runtime,
    config: zenoh::Config,
) -> Result<zenoh::Session, String> {
    rt.block_on(async {
        match tokio::time::timeout(Duration::from_secs(15), zenoh::open(config)).await {
            Ok(Ok(s)) => Ok(s),
            Ok(Err(e)) => Err(e.to_string()),
            Err(_) => Err("timed out".into()),
        }
    })
}

/// A command as a master would send it, operator present, with sequence number `seq`.
pub(crate) fn command(seq: u64) -> Vec<u8> {
    encode_to_vec(&teleop_protocol::Command {
        seq,
        sent_ns: seq * 10_000_000,
        buttons: Buttons {
            operator_present: true,
            clutch: false,
        },
        ..teleop_protocol::Command::default()
    })
    .unwrap()
}

/// Puts `payload(i)` on `key` every 10 ms for `for_`. Errors are the attacker's problem.
///
/// Through `Session::put`, not a declared publisher: a publisher puts only where its
/// session has heard of a matching subscriber, which the router's egress rules already hide
/// from an unauthorised client, so its messages would never leave it. A plain put always goes
/// to the router, whose ingress rules then have to refuse it.
pub(crate) fn flood(
    rt: &tokio::runtime::Runtime,
    session: &zenoh::Session,
    key: &str,
    for_: Duration,
    payload: impl Fn(u64) -> Vec<u8>,
) -> u64 {
    rt.block_on(async {
        let start = Instant::now();
        let mut sent = 0;
        while start.elapsed() < for_ {
            if session.put(key.to_owned(), payload(sent)).await.is_ok() {
                sent += 1;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        sent
    })
}
