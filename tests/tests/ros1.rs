//! Baxter over ROS 1, end to end on a real rosmaster (Debian's ROS 1 packages, installed by
//! `.ci/setup`):
//!
//! - `teleop-lab baxter-emulator` (the robot's SDK topics over the physics simulator) and
//!   `teleop-slave run --arm ros1 --enable-robot` join a `rosmaster` on a free port; the real
//!   `teleop-master` with its simulated operator drives a short task-space session. The arm
//!   moves as commanded (its joint states, read back through the slave's states, follow the
//!   operator), the emulator received the command timeout and speed ratio of the slave's
//!   configuration and a joint command per control tick.
//! - Independently of our code: a `rospy` subscriber decodes the JointCommand stream by hand
//!   and checks its type, md5sum, mode and fields; `rostopic echo -n 1 /robot/joint_states`
//!   decodes what the emulator publishes.
//! - Killing the slave mid-motion cuts the command stream: the emulator leaves the mode after
//!   the configured timeout and holds the arm where it was.
//! - A stop asserted with `rostopic pub /robot/set_super_stop` faults the slave (e-stop); the
//!   emulator's death leaves the slave with stale joint states: it stops following and logs
//!   it.
//!
//! When the ROS packages are missing the tests fail, naming `.ci/setup` (which installs them,
//! so CI always runs them), unless `TELEOP_SKIP` names `ros1`: then they skip, and `.ci/test`
//! lists them at the end of its output. Each test bounds itself in time.

mod deploy_common;

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use teleop_lab::programs::{free_tcp_port, program, ChildGuard};
use teleop_lab::state_watcher::StateWatcher;
use teleop_protocol::{FaultCode, SlaveMode, State};

/// The tests start several processes each: one at a time on a small machine.
static SERIAL: Mutex<()> = Mutex::new(());

/// Debian's ROS 1 Python modules belong to this interpreter.
const PYTHON: &str = "/usr/bin/python3";
/// The command timeout the slave's configuration sets on the robot.
const COMMAND_TIMEOUT_S: f64 = 0.15;
/// The robot speed ratio the slave's configuration sets.
const SPEED_RATIO: f64 = 0.8;

/// Why the ROS tests cannot run here, if they cannot.
fn ros_missing() -> Option<String> {
    for tool in ["rosmaster", "rostopic"] {
        let found = std::env::var_os("PATH")
            .map(|p| std::env::split_paths(&p).any(|d| d.join(tool).is_file()))
            .unwrap_or(false);
        if !found {
            return Some(format!("`{tool}` is not on PATH"));
        }
    }
    let ok = Command::new(PYTHON)
        .args(["-c", "import rospy, rostopic, sensor_msgs.msg"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        return Some(format!(
            "{PYTHON} cannot import rospy, rostopic and sensor_msgs"
        ));
    }
    None
}

macro_rules! require_ros {
    () => {
        if let Some(reason) = ros_missing() {
            // A missing ROS 1 fails, unless TELEOP_SKIP names it (a developer's choice).
            if !std::env::var("TELEOP_SKIP")
                .is_ok_and(|list| list.split(',').any(|t| matches!(t.trim(), "ros1" | "all")))
            {
                panic!(
                    "ROS 1 {reason}; `bash .ci/setup` installs it (or set TELEOP_SKIP=ros1 to \
                     skip the tests that need it)"
                );
            }
            deploy_common::note_skip(&format!(
                "the ROS 1 packages are not installed ({reason}); TELEOP_SKIP names ros1 \
                 (`bash .ci/setup` installs them)"
            ));
            return;
        }
    };
}

/// A private rosmaster on a free port, and the environment that points programs at it.
struct Ros {
    uri: String,
    home: tempfile::TempDir,
    master: ChildGuard,
}

impl Ros {
    fn start() -> Ros {
        let port = free_tcp_port().unwrap();
        let uri = format!("http://127.0.0.1:{port}");
        let home = tempfile::tempdir().unwrap();
        let mut cmd = Command::new("rosmaster");
        cmd.args(["--core", "-p", &port.to_string()]);
        let master =
            ChildGuard::spawn("rosmaster", quiet(env(&mut cmd, &uri, home.path()))).unwrap();
        let ros = Ros { uri, home, master };
        // Ready when `rostopic list` gets an answer from it.
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let ok = ros
                .cmd("rostopic")
                .arg("list")
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success());
            if ok {
                break;
            }
            assert!(Instant::now() < deadline, "the rosmaster did not come up");
            std::thread::sleep(Duration::from_millis(100));
        }
        ros
    }

    fn cmd(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new(program);
        env(&mut c, &self.uri, self.home.path());
        c
    }
}

fn env<'a>(cmd: &'a mut Command, uri: &str, home: &Path) -> &'a mut Command {
    cmd.env("ROS_MASTER_URI", uri)
        .env("ROS_IP", "127.0.0.1")
        .env_remove("ROS_HOSTNAME")
        .env("ROS_HOME", home)
        .env("ROS_LOG_DIR", home.join("log"))
        .stdin(Stdio::null())
}

fn quiet(cmd: &mut Command) -> &mut Command {
    cmd.stdout(Stdio::null()).stderr(Stdio::null())
}

fn lab() -> PathBuf {
    program("teleop-lab").expect("the lab binary (cargo test --workspace builds it)")
}

fn emulator(ros: &Ros, summary: &Path) -> ChildGuard {
    let mut cmd = ros.cmd(lab());
    cmd.args(["baxter-emulator", "--master-uri", &ros.uri])
        .args(["--joint-state-rate-hz", "200"])
        .arg("--summary-json")
        .arg(summary)
        .env("RUST_LOG", "warn");
    ChildGuard::spawn("baxter-emulator", quiet(&mut cmd)).unwrap()
}

/// The slave with its stderr in a file (the tests read its error messages).
struct Slave {
    child: ChildGuard,
    endpoint: String,
    log: PathBuf,
}

impl Slave {
    fn start(ros: &Ros, dir: &Path) -> Slave {
        Self::start_with(ros, dir, &[])
    }

    fn start_with(ros: &Ros, dir: &Path, extra: &[&str]) -> Slave {
        let config = dir.join("slave.toml");
        std::fs::write(
            &config,
            format!(
                "[ros1]\njoint_command_timeout_s = {COMMAND_TIMEOUT_S}\nspeed_ratio = \
                 {SPEED_RATIO}\njoint_state_rate_hz = 250\nstartup_timeout_s = 20.0\n[network]\nstatus_interval_s = 0\n"
            ),
        )
        .unwrap();
        let port = free_tcp_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let log = dir.join("slave.log");
        let mut cmd = ros.cmd(program("teleop-slave").unwrap());
        cmd.args([
            "run",
            "--arm",
            "ros1",
            "--enable-robot",
            "--listen",
            &endpoint,
        ])
        .arg("--config")
        .arg(&config)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap());
        let child = ChildGuard::spawn("teleop-slave", &mut cmd).unwrap();
        Slave {
            child,
            endpoint,
            log,
        }
    }

    fn log(&self) -> String {
        let mut s = String::new();
        if let Ok(mut f) = std::fs::File::open(&self.log) {
            let _ = f.read_to_string(&mut s);
        }
        s
    }
}

fn master(slave: &Slave, watcher: &StateWatcher, seconds: f64) -> ChildGuard {
    let mut cmd = Command::new(program("teleop-master").unwrap());
    cmd.args(["run", "--device", "sim", "--quiet", "--script", "circle"])
        .args(["--mode", "task-space", "--connect", &slave.endpoint])
        .args(["--connect", &watcher.endpoint])
        .args(["--seconds", &seconds.to_string()])
        .stdin(Stdio::null());
    ChildGuard::spawn("teleop-master", quiet(&mut cmd)).unwrap()
}

/// Runs the independent rospy check of the JointCommand stream.
fn check_joint_commands(ros: &Ros, count: usize) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("ros/check_joint_command.py");
    let out = ros
        .cmd(PYTHON)
        .arg(&script)
        .args([
            "--side",
            "left",
            "--count",
            &count.to_string(),
            "--timeout",
            "20",
        ])
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report: serde_json::Value = stdout
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| {
            panic!(
                "the rospy check printed no report: {stdout}\n{}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
    assert!(
        out.status.success(),
        "the rospy check failed: {report:#}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    report
}

/// `rostopic echo -n 1 /robot/joint_states`, parsed: the names and positions.
fn echo_joint_states(ros: &Ros) -> (Vec<String>, Vec<f64>) {
    let out = ros
        .cmd("rostopic")
        .args(["echo", "-n", "1", "/robot/joint_states"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "rostopic echo failed: {text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut names = Vec::new();
    let mut positions = Vec::new();
    let mut in_names = false;
    for line in text.lines() {
        if line.starts_with("name:") {
            in_names = true;
            continue;
        }
        if in_names {
            if let Some(n) = line.trim_start().strip_prefix("- ") {
                names.push(n.trim().trim_matches('"').to_owned());
                continue;
            }
            in_names = false;
        }
        if let Some(list) = line.strip_prefix("position: [") {
            positions = list
                .trim_end_matches(']')
                .split(',')
                .map(|v| v.trim().parse::<f64>().expect("a number"))
                .collect();
        }
    }
    (names, positions)
}

fn read_summary(path: &Path) -> serde_json::Value {
    let bytes = std::fs::read(path)
        .unwrap_or_else(|e| panic!("the emulator wrote no summary at {}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap()
}

fn left_limb(summary: &serde_json::Value) -> &serde_json::Value {
    summary["limbs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|l| l["side"] == "left")
        .expect("a left limb in the summary")
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{v} is not a number"))
}

#[test]
fn a_teleop_session_moves_the_emulated_baxter_and_it_holds_when_commands_stop() {
    require_ros!();
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let ros = Ros::start();
    let summary_path = dir.path().join("emulator.json");
    let mut emu = emulator(&ros, &summary_path);
    let mut slave = Slave::start(&ros, dir.path());
    let watcher = StateWatcher::start(&slave.endpoint).unwrap();
    let log = || slave_log_tail(&slave);
    let t_holding = watcher.wait_for(
        "the slave holding the enabled robot",
        Duration::from_secs(60),
        |s| s.mode == SlaveMode::Holding,
        log,
    );

    // Independently of our code: the command stream as rospy sees it, and the joint states
    // as rostopic decodes them.
    let report = check_joint_commands(&ros, 300);
    assert_eq!(
        report["headers"][0]["type"],
        "baxter_core_msgs/JointCommand"
    );
    assert_eq!(
        report["headers"][0]["md5sum"],
        "19bfec8434dd568ab3c633d187c36f2e"
    );
    assert_eq!(report["modes"], serde_json::json!([1]), "POSITION_MODE");
    let rate = f(&report["rate_hz"]);
    assert!(
        rate > 250.0,
        "commands at {rate:.0} Hz, the control rate is 500 Hz"
    );
    let p99_gap_ms = f(&report["p99_gap_ms"]);
    assert!(
        p99_gap_ms < 20.0,
        "commands arrive in bursts (p99 gap {p99_gap_ms:.1} ms, one tick is 2 ms)"
    );
    let (names, positions) = echo_joint_states(&ros);
    assert_eq!(names.len(), 17, "head, torso and both arms: {names:?}");
    assert_eq!(positions.len(), names.len());
    for j in [
        "left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2",
    ] {
        assert!(names.iter().any(|n| n == j), "{j} missing from {names:?}");
    }
    assert!(positions.iter().all(|p| p.is_finite()));

    // A short session with the real master and its simulated operator (a 4 cm circle).
    let master = master(&slave, &watcher, 12.0);
    let t_engaged = watcher.wait_for(
        "the slave engaged by the master",
        Duration::from_secs(60),
        |s| s.mode == SlaveMode::Engaged,
        log,
    );
    std::thread::sleep(Duration::from_secs(5));
    let states = watcher.states();
    let last_engaged = *states
        .iter()
        .rev()
        .find(|(_, s)| s.mode == SlaveMode::Engaged)
        .expect("engaged states");
    assert_eq!(
        states.last().unwrap().1.mode,
        SlaveMode::Engaged,
        "still engaged\n{}",
        log()
    );
    // Kill the command stream mid-motion.
    slave.child.signal(libc::SIGKILL).unwrap();
    let t_kill = Instant::now();
    let _ = slave.child.wait_timeout(Duration::from_secs(5));
    let _ = master.signal(libc::SIGKILL);

    let engaged: Vec<&State> = states
        .iter()
        .filter(|(t, s)| *t >= t_engaged && s.mode == SlaveMode::Engaged)
        .map(|(_, s)| s)
        .collect();
    assert!(engaged.len() > 500, "{} engaged states", engaged.len());
    let span = |k: usize| {
        let v: Vec<f64> = engaged.iter().map(|s| s.ee_pose.position_m[k]).collect();
        v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
    };
    let moved_m = (0..3).map(span).fold(0.0, f64::max);
    assert!(
        moved_m > 0.02,
        "the arm's hand moved only {:.1} mm while engaged",
        moved_m * 1e3
    );
    let max_err = engaged
        .iter()
        .map(|s| f64::from(s.tracking_error_m))
        .fold(0.0, f64::max);
    assert!(
        max_err < 0.05,
        "tracking error up to {:.1} mm: the arm did not follow the operator",
        max_err * 1e3
    );
    let q_at_kill = last_engaged.1.q_rad;

    // After its timeout the emulator holds: two joint states a while apart agree.
    std::thread::sleep(Duration::from_millis(500));
    let left_joints = |(names, positions): (Vec<String>, Vec<f64>)| -> Vec<f64> {
        [
            "left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2",
        ]
        .iter()
        .map(|j| positions[names.iter().position(|n| n == j).unwrap()])
        .collect()
    };
    let first = left_joints(echo_joint_states(&ros));
    std::thread::sleep(Duration::from_millis(500));
    let second = left_joints(echo_joint_states(&ros));
    for j in 0..7 {
        assert!(
            (first[j] - second[j]).abs() < 2e-3,
            "joint {j} still moving after the commands stopped: {:.4} then {:.4} rad",
            first[j],
            second[j]
        );
    }
    emu.stop(Duration::from_secs(10)).unwrap();
    let summary = read_summary(&summary_path);
    let left = left_limb(&summary);
    assert_eq!(summary["enables"], 1, "enabled once, by --enable-robot");
    assert_eq!(
        summary["joint_state_rate_hz"], 250,
        "the configured joint state rate reached the robot"
    );
    assert_eq!(
        summary["enabled_at_end"], true,
        "a slave that dies leaves the motors on, holding"
    );
    assert!(
        (f(&left["command_timeout_s"]) - COMMAND_TIMEOUT_S).abs() < 1e-9,
        "the configured joint_command_timeout reached the robot: {left}"
    );
    assert!(
        (f(&left["speed_ratio"]) - SPEED_RATIO).abs() < 1e-9,
        "the configured speed ratio reached the robot: {left}"
    );
    let stats = &left["stats"];
    assert_eq!(stats["rejected"], 0, "{stats}");
    assert_eq!(stats["raw_position_mode_commands"], 0);
    let commanding_s = t_kill.duration_since(t_holding).as_secs_f64();
    let commands = f(&stats["commands"]);
    assert!(
        commands > 250.0 * commanding_s,
        "{commands} commands in {commanding_s:.1} s: not one per control tick"
    );
    assert!(
        f(&stats["timeouts"]) >= 1.0,
        "the emulator never timed out: {stats}"
    );
    let gap_ms = f(&stats["last_timeout_gap_ms"]);
    assert!(
        (COMMAND_TIMEOUT_S * 1e3..COMMAND_TIMEOUT_S * 1e3 + 20.0).contains(&gap_ms),
        "left the mode {gap_ms:.1} ms after the last command, the timeout is {COMMAND_TIMEOUT_S} s"
    );
    eprintln!(
        "ros1 session: rospy saw commands at {rate:.0} Hz (p99 gap {p99_gap_ms:.1} ms); the emulator got {:.0} commands/s; \
         hand moved {:.1} mm with tracking error up to {:.1} mm; hold {gap_ms:.1} ms after \
         the last command",
        commands / commanding_s,
        moved_m * 1e3,
        max_err * 1e3
    );
    // Held near where it was: after the last command it moves only for the timeout (toward
    // that command's target, which leads the measured angles), then holds.
    let final_q: Vec<f64> = left["final_q_rad"]
        .as_array()
        .unwrap()
        .iter()
        .map(f)
        .collect();
    for j in 0..7 {
        assert!(
            (final_q[j] - f64::from(q_at_kill[j])).abs() < 0.1,
            "joint {j} moved from {:.4} to {:.4} rad after the commands stopped",
            q_at_kill[j],
            final_q[j]
        );
    }
}

fn slave_log_tail(slave: &Slave) -> String {
    let log = slave.log();
    let lines: Vec<&str> = log.lines().collect();
    let from = lines.len().saturating_sub(30);
    format!("slave log (tail):\n{}", lines[from..].join("\n"))
}

/// Waits until the slave's log contains `needle`.
fn wait_for_log(slave: &Slave, needle: &str, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while !slave.log().contains(needle) {
        assert!(
            Instant::now() < deadline,
            "the slave never logged {needle:?}\n{}",
            slave_log_tail(slave)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn stale_joint_states_stop_the_slave_an_estop_faults_it_a_lost_rosmaster_is_reported() {
    require_ros!();
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let ros = Ros::start();
    let summary_path = dir.path().join("emulator.json");
    let emu = emulator(&ros, &summary_path);
    let mut slave = Slave::start(&ros, dir.path());
    let watcher = StateWatcher::start(&slave.endpoint).unwrap();
    let log = || slave_log_tail(&slave);
    watcher.wait_for(
        "the slave holding the enabled robot",
        Duration::from_secs(60),
        |s| s.mode == SlaveMode::Holding,
        log,
    );

    // The robot's state feed freezes (the emulator paused): within the 100 ms stale limit
    // the slave stops commanding, holds (the robot holds by itself) and says why; when the
    // feed comes back it still holds, and nothing moves until an operator engages.
    emu.signal(libc::SIGSTOP).unwrap();
    let t_pause = Instant::now();
    wait_for_log(&slave, "are stale", Duration::from_secs(5));
    let reaction = t_pause.elapsed();
    assert!(
        reaction < Duration::from_millis(400),
        "noticed the stale joint states {reaction:?} after they stopped"
    );
    watcher.wait_for(
        "the slave holding a stale robot",
        Duration::from_secs(1),
        |s| s.mode == SlaveMode::Holding,
        log,
    );
    emu.signal(libc::SIGCONT).unwrap();
    wait_for_log(&slave, "healthy again", Duration::from_secs(5));
    watcher.wait_for(
        "the slave holding again",
        Duration::from_secs(10),
        |s| s.mode == SlaveMode::Holding,
        log,
    );

    // A stop asserted on the robot, with the ROS tools: the slave faults with an e-stop.
    let status = ros
        .cmd("rostopic")
        .args(["pub", "-1", "/robot/set_super_stop", "std_msgs/Empty", "{}"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "rostopic pub failed");
    watcher.wait_for(
        "the slave in Fault with an e-stop",
        Duration::from_secs(10),
        |s| s.mode == SlaveMode::Fault && s.fault == FaultCode::EmergencyStop,
        log,
    );
    wait_for_log(&slave, "the robot is stopped", Duration::from_secs(5));

    // The rosmaster dies: reported, the slave keeps running (and holding) until stopped.
    ros.master.signal(libc::SIGKILL).unwrap();
    wait_for_log(&slave, "lost the rosmaster", Duration::from_secs(5));
    assert!(slave.child.running(), "the slave keeps running");
    let status = slave.child.stop(Duration::from_secs(10)).unwrap();
    assert!(
        status.success(),
        "clean exit after SIGINT: {status}\n{}",
        slave_log_tail(&slave)
    );
    drop(emu);
}

#[test]
fn raw_position_mode_and_disable_on_exit_only_when_asked_for() {
    require_ros!();
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let ros = Ros::start();
    let summary_path = dir.path().join("emulator.json");
    let mut emu = emulator(&ros, &summary_path);
    let mut slave = Slave::start_with(
        &ros,
        dir.path(),
        &["--raw-position-mode", "--disable-robot-on-exit"],
    );
    let watcher = StateWatcher::start(&slave.endpoint).unwrap();
    watcher.wait_for(
        "the slave holding the enabled robot",
        Duration::from_secs(60),
        |s| s.mode == SlaveMode::Holding,
        || slave_log_tail(&slave),
    );
    wait_for_log(&slave, "RAW_POSITION_MODE", Duration::from_secs(1));

    // rospy sees RAW_POSITION_MODE (4) on the wire.
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("ros/check_joint_command.py");
    let out = ros
        .cmd(PYTHON)
        .arg(&script)
        .args(["--count", "100", "--timeout", "20", "--mode", "4"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rospy check in raw mode: {}",
        String::from_utf8_lossy(&out.stdout)
    );

    // A clean stop holds, then disables the motors.
    let status = slave.child.stop(Duration::from_secs(10)).unwrap();
    assert!(status.success(), "{}", slave_log_tail(&slave));
    std::thread::sleep(Duration::from_millis(300));
    emu.stop(Duration::from_secs(10)).unwrap();
    let summary = read_summary(&summary_path);
    let stats = &left_limb(&summary)["stats"];
    assert!(f(&stats["raw_position_mode_commands"]) > 100.0, "{stats}");
    assert_eq!(stats["position_mode_commands"], 0, "{stats}");
    assert_eq!(summary["disables"], 1, "{summary}");
    assert_eq!(summary["enabled_at_end"], false, "{summary}");
}
