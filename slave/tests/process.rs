//! The `teleop-slave` binary as a process, over loopback zenoh: a test master handshakes,
//! engages, sends commands, then goes silent; the slave must hold within `cmd_timeout` plus
//! one tick and come to rest, and stop cleanly (exit 0) on SIGTERM. Also the config
//! subcommands' exit codes.

use std::io::Write;
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};

use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{Link, LinkConfig};
use teleop_protocol::time::monotonic_ns;
use teleop_protocol::{Buttons, Command, ControlMode, Hello, Role, SlaveMode, State, Verdict};

const BIN: &str = env!("CARGO_BIN_EXE_teleop-slave");

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Slave(Child);

impl Drop for Slave {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// An unoptimised build of the physics engine runs slower than real time, so the test runs the loop at
/// 100 Hz with one physics step per tick: the control timing under test stays real.
const CONFIG: &str = "\
[control]
rate_hz = 100.0
cmd_timeout_ms = 100.0

[network]
status_interval_s = 1.0

[sim]
max_catch_up_steps = 1
";
const TICK_NS: u64 = 10_000_000;
const TIMEOUT_NS: u64 = 100_000_000;

#[test]
fn silent_master_makes_the_slave_hold_and_sigterm_stops_it_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("slave.toml");
    std::fs::File::create(&cfg_path)
        .unwrap()
        .write_all(CONFIG.as_bytes())
        .unwrap();
    let log_path = dir.path().join("slave.log");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut child = Slave(
        Process::new(BIN)
            .args([
                "run", "--arm", "sim", "--side", "left", "--listen", &endpoint, "--config",
            ])
            .arg(&cfg_path)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log_path).unwrap())
            .spawn()
            .unwrap(),
    );

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let keys = KeySpace::new("baxter", "left").unwrap();
        let link = Link::open(&LinkConfig {
            connect: vec![endpoint.clone()],
            ..LinkConfig::default()
        })
        .await
        .unwrap();
        let states = link.subscribe::<State>(&keys.state()).await.unwrap();
        let commands = link.publisher::<Command>(&keys.cmd()).await.unwrap();

        // Handshake (retried until the slave is up).
        let hello = Hello {
            role: Role::Master,
            robot: "baxter".into(),
            arm: "left".into(),
            software_version: "test".into(),
            software_name: "process-test".into(),
            zid: link.zid(),
            ephemeral_key: teleop_protocol::PublicKey::NONE,
            identity_key: teleop_protocol::PublicKey::NONE,
        };
        let deadline = Instant::now() + Duration::from_secs(60);
        let (welcome, session_keys) = loop {
            let initiator =
                teleop_protocol::auth::Initiator::new(hello.clone(), None, None).unwrap();
            match link
                .handshake_as(&keys, &initiator, Duration::from_millis(500))
                .await
            {
                Ok(w) => break w,
                Err(e) if Instant::now() < deadline => {
                    let _ = e;
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                Err(e) => panic!("no handshake: {e}"),
            }
        };
        let _alive = link
            .declare_holder_alive(&keys, &welcome.session, &session_keys)
            .await
            .unwrap();
        assert_eq!(welcome.verdict, Verdict::Accepted);
        assert_eq!(welcome.joints.len(), 7);
        assert_eq!(welcome.joints[0].name, "left_s0");
        assert_eq!(welcome.joints[6].max_velocity_rad_s, 4.0);
        assert!(commands.wait_for_subscribers(Duration::from_secs(10)).await);

        // The first state gives the slave's pose; command small motions around it.
        let deadline = Instant::now() + Duration::from_secs(20);
        let first = loop {
            if let Some(s) = states.latest() {
                if s.msg.mode == SlaveMode::Holding {
                    break s.msg;
                }
            }
            assert!(Instant::now() < deadline, "no Holding state from the slave");
            tokio::time::sleep(Duration::from_millis(10)).await;
        };
        let mut engaged = false;
        let mut seq = 0;
        let mut last_sent_seq = 0;
        let start = Instant::now();
        while start.elapsed() < Duration::from_millis(1500) {
            seq += 1;
            let t = start.elapsed().as_secs_f64();
            let mut pose = first.ee_pose;
            pose.position_m[0] += 0.02 * (t * 3.0).sin();
            commands
                .put_sealed(
                    &Command {
                        session: welcome.session,
                        seq,
                        sent_ns: monotonic_ns(),
                        mode: ControlMode::TaskSpace,
                        pose,
                        omni_angles_rad: [0.0; 6],
                        buttons: Buttons {
                            // Released first, then pressed: a slave engages only on a press
                            // it saw after a release in the session.
                            operator_present: seq > 5,
                            clutch: false,
                        },
                        engage_epoch: 1,
                        energy: teleop_protocol::EnergyReport::ZERO,
                        coupling_n_per_m: 0.0,
                    },
                    &session_keys.master_to_slave,
                )
                .unwrap();
            last_sent_seq = seq;
            if let Some(s) = states.latest() {
                engaged |= s.msg.mode == SlaveMode::Engaged;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert!(engaged, "the slave never engaged");

        // Silence. The first Holding state must come within the timeout plus one tick of
        // the last command's arrival (both on the slave's clock).
        let deadline = Instant::now() + Duration::from_secs(10);
        let holding = loop {
            if let Some(s) = states.latest() {
                if s.msg.mode == SlaveMode::Holding && s.msg.echo_seq == last_sent_seq {
                    break s.msg;
                }
                assert_ne!(
                    s.msg.mode,
                    SlaveMode::Fault,
                    "unexpected fault: {:?}",
                    s.msg.fault
                );
            }
            assert!(Instant::now() < deadline, "the slave never held");
            tokio::time::sleep(Duration::from_millis(1)).await;
        };
        let gap_ns = holding.slave_sent_ns - holding.slave_recv_ns;
        // One tick of slack for the loop's own jitter on a loaded machine.
        assert!(
            gap_ns <= TIMEOUT_NS + 2 * TICK_NS,
            "held {} ms after the last command",
            gap_ns as f64 * 1e-6
        );
        assert!(gap_ns > TIMEOUT_NS, "held before the timeout: {gap_ns}");

        // The arm comes to rest.
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let s = states.latest().unwrap().msg;
            assert_eq!(s.mode, SlaveMode::Holding);
            if s.qd_rad_s.iter().all(|v| v.abs() < 0.01) {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "joint velocities did not fall: {:?}",
                s.qd_rad_s
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }

        // SIGTERM: hold, disable, exit 0; the last state says Disabled.
        unsafe {
            libc::kill(child.0.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(20);
        let status = loop {
            if let Some(status) = child.0.try_wait().unwrap() {
                break status;
            }
            assert!(
                Instant::now() < deadline,
                "the slave did not exit on SIGTERM"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        assert!(status.success(), "exit status {status:?}");
        assert_eq!(states.latest().unwrap().msg.mode, SlaveMode::Disabled);
        link.close().await.unwrap();
    });
    let log = std::fs::read_to_string(&log_path).unwrap_or_default();
    assert!(
        log.contains("watchdog"),
        "the watchdog event was not logged:\n{log}"
    );
}

#[test]
fn config_subcommands_exit_codes() {
    let out = Process::new(BIN)
        .arg("--show-default-config")
        .output()
        .unwrap();
    assert!(out.status.success());
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("default.toml");
    std::fs::write(&good, &out.stdout).unwrap();
    let out = Process::new(BIN)
        .arg("check-config")
        .arg(&good)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[control]\nspeed_ratio = 3.0\n").unwrap();
    let out = Process::new(BIN)
        .arg("check-config")
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("control.speed_ratio"));

    let out = Process::new(BIN)
        .args(["run", "--arm", "sim", "--config"])
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));

    // Valid but not safe: a 2 s watchdog, a 1 m error limit, a CLIK gain of 2000 /s at 500 Hz
    // (K·dt = 4). Refused by check-config and run, each named; accepted when allowed.
    let risky = dir.path().join("risky.toml");
    std::fs::write(
        &risky,
        "[control]\ncmd_timeout_ms = 2000.0\nmax_position_error_m = 1.0\n\
         [clik]\ngain_position_per_s = 2000.0\n",
    )
    .unwrap();
    for args in [
        vec!["check-config"],
        vec!["run", "--arm", "kinematic", "--config"],
    ] {
        let out = Process::new(BIN).args(&args).arg(&risky).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        for field in [
            "control.cmd_timeout_ms",
            "control.max_position_error_m",
            "clik.gain_position_per_s",
        ] {
            assert!(
                stderr.contains(field),
                "{args:?} does not name {field}: {stderr}"
            );
        }
    }
    let out = Process::new(BIN)
        .arg("check-config")
        .arg(&risky)
        .arg("--allow-risky-settings")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("warning (allowed"));

    // A real robot's flags on a simulated arm are refused, naming the flag.
    for flag in [
        "--enable-robot",
        "--raw-position-mode",
        "--disable-robot-on-exit",
    ] {
        let out = Process::new(BIN)
            .args(["run", "--arm", "kinematic", flag])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag}: {stderr}");
        assert!(
            stderr.contains(flag) && stderr.contains("--arm ros1"),
            "{flag}: {stderr}"
        );
    }
}
