//! The OpenHaptics backend against a stub `libHD.so` (`tests/stub_hd/stub_hd.c`).
//!
//! The stub is compiled here with the system C compiler (`$CC`, else `cc`) into the test
//! target directory, so ordinary builds of the program compile no C and need no SDK. It runs
//! its own 1 kHz scheduler thread, plays a scripted Omni (angles, buttons, calibration, limits,
//! a communication error) and records every call and every frame's force.
//!
//! * in process, the servo with its mailboxes (a fake slave feeding the state mailbox): the
//!   callback engages, renders in the device axes, allocates nothing on the scheduler thread,
//!   and shuts down in the documented order;
//! * the `teleop-master` binary against a small zenoh slave: engages, sends commands that
//!   follow the scripted stylus, writes forces in newtons in the device axes, never above the
//!   device's peak and settling at its continuous rating; stops forces and exits cleanly at an
//!   injected `HD_COMM_ERROR`; refuses to run uncalibrated; and gives a clear error when the
//!   library is missing, lacks a symbol, or the device does not initialise.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3, Quaternion, UnitQuaternion, Vector3};
use teleop_kinematics::frames::baxter_to_omni_vector;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::omni::{omni_chain, raw_to_dh, OmniCalibration, OmniRawAngles};
use teleop_master::control::{map_dh, ControlConfig, Controller, Engagement};
use teleop_master::device::openhaptics::{OpenHapticsConfig, OpenHapticsDevice};
use teleop_master::device::{DeviceSample, ForceCommand, HapticDevice, ServoCallback};
use teleop_master::servo::HapticServo;
use teleop_master::shared::Shared;
use teleop_protocol::common::SlaveMode;
use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{Link, LinkConfig, Received};
use teleop_protocol::master_to_slave;
use teleop_protocol::slave_to_master::State;
use teleop_protocol::time::monotonic_ns;

use common::peer::{free_port, welcome, FixedGrant, TAG};

const MASTER: &str = env!("CARGO_BIN_EXE_teleop-master");

// ------------------------------------------------------------------ allocation watch

/// Counts allocations made on threads that have run the servo (the stub's scheduler thread).
struct WatchingAllocator;

thread_local! {
    static ON_SERVO_THREAD: Cell<bool> = const { Cell::new(false) };
}
static SERVO_THREAD_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

fn watched() -> bool {
    ON_SERVO_THREAD.try_with(Cell::get).unwrap_or(false)
}

// SAFETY: forwards to the system allocator; the counter is an atomic.
unsafe impl GlobalAlloc for WatchingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if watched() {
            SERVO_THREAD_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: the caller's layout contract is passed on.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if watched() {
            SERVO_THREAD_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: WatchingAllocator = WatchingAllocator;

// ------------------------------------------------------------------ the stub

/// Builds a variant of the stub once per test process.
fn build_stub(file: &str, defines: &[&str]) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/stub_hd/stub_hd.c");
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("stub_hd");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join(file);
    let tmp = dir.join(format!("{file}.{}.tmp", std::process::id()));
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".to_string());
    let result = Command::new(&cc)
        .args(["-shared", "-fPIC", "-O2", "-Wall", "-pthread"])
        .args(defines.iter().map(|d| format!("-D{d}")))
        .arg(&src)
        .arg("-o")
        .arg(&tmp)
        .arg("-lm")
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "the stub libHD needs a C compiler: cannot run `{cc}` ({e}); install gcc or set CC"
            )
        });
    assert!(
        result.status.success(),
        "compiling {} failed:\n{}",
        src.display(),
        String::from_utf8_lossy(&result.stderr)
    );
    std::fs::rename(&tmp, &out).unwrap();
    out
}

fn stub() -> &'static Path {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| build_stub("libHD.so", &[]))
}

fn stub_without_calibration() -> &'static Path {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| build_stub("libHD-nocal.so", &["STUB_HD_OMIT_CHECK_CALIBRATION"]))
}

/// A copy with its own inode, for loading into this process (the dynamic linker would hand
/// back an already loaded copy of the same file, with its state).
fn stub_for_this_process() -> PathBuf {
    let p = stub().with_file_name(format!("libHD-inproc-{}.so", std::process::id()));
    std::fs::copy(stub(), &p).unwrap();
    p
}

#[derive(Debug, Clone, Copy)]
struct FrameRec {
    k: u64,
    t_s: f64,
    calibration: u32,
    force_output: bool,
    force_n: Vector3<f64>,
    error: bool,
}

#[derive(Debug, Default)]
struct StubRecord {
    calls: Vec<String>,
    frames: Vec<FrameRec>,
    violations: Vec<String>,
    ended: bool,
}

impl StubRecord {
    fn load(path: &Path) -> StubRecord {
        let text = std::fs::read_to_string(path)
            .unwrap_or_else(|e| panic!("no stub record at {}: {e}", path.display()));
        let mut r = StubRecord::default();
        for line in text.lines() {
            let (kind, rest) = line.split_once(' ').unwrap_or((line, ""));
            match kind {
                "call" => r.calls.push(rest.to_string()),
                "violation" => r.violations.push(rest.to_string()),
                "end" => r.ended = true,
                "frame" => {
                    let f: Vec<&str> = rest.split(' ').collect();
                    let num = |i: usize| f[i].parse::<f64>().unwrap();
                    r.frames.push(FrameRec {
                        k: f[0].parse().unwrap(),
                        t_s: num(1),
                        calibration: u32::from_str_radix(f[2].trim_start_matches("0x"), 16)
                            .unwrap(),
                        force_output: f[3] == "1",
                        force_n: Vector3::new(num(4), num(5), num(6)),
                        error: f[7] == "1",
                    });
                }
                other => panic!("unknown record line {other:?}"),
            }
        }
        r
    }

    /// Index of the first call whose text starts with `prefix`.
    fn call_index(&self, prefix: &str) -> usize {
        self.calls
            .iter()
            .position(|c| c.starts_with(prefix))
            .unwrap_or_else(|| panic!("no call {prefix:?} in {:?}", self.calls))
    }

    fn assert_calls_in_order(&self, expected: &[&str]) {
        let idx: Vec<usize> = expected.iter().map(|c| self.call_index(c)).collect();
        assert!(
            idx.windows(2).all(|w| w[0] < w[1]),
            "calls out of order: expected {expected:?}, got {:?}",
            self.calls
        );
    }
}

const STARTUP: [&str; 6] = [
    "hdInitDevice",
    "hdEnable 0x4000",
    "hdEnable 0x4001",
    "hdScheduleAsynchronous 0xffff",
    "hdSetSchedulerRate 0x3e8",
    "hdStartScheduler",
];

// ------------------------------------------------------------------ geometry

/// Raw angles of the two scripted stylus poses (j1, j2, j3, g1, g2, g3), rad.
const POSE_A: [f64; 6] = [0.0, 0.6, 0.3, 0.0, 0.0, 0.0];
const POSE_B: [f64; 6] = [0.25, 0.75, 0.45, 0.3, -0.2, 0.4];

fn raw(p: &[f64; 6]) -> OmniRawAngles {
    OmniRawAngles {
        joints_rad: [p[0], p[1], p[2]],
        gimbal_rad: [p[3], p[4], p[5]],
    }
}

/// Where the master maps a raw pose (default calibration, paper mapping).
fn mapped(p: &[f64; 6]) -> Isometry3<f64> {
    let q = raw_to_dh(&raw(p), &OmniCalibration::default());
    map_dh(&omni_chain(), &WorkspaceMapping::paper_left(), q).mapped_slave
}

fn lerp(a: &[f64; 6], b: &[f64; 6], s: f64) -> [f64; 6] {
    std::array::from_fn(|i| a[i] + s * (b[i] - a[i]))
}

/// The force a slave error renders, direction in the device axes.
fn device_direction(error_slave_m: [f64; 3]) -> Vector3<f64> {
    let e = Vector3::from(error_slave_m);
    baxter_to_omni_vector(&WorkspaceMapping::paper_left().rotate_slave_to_master(&e)).normalize()
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (a.dot(b) / (a.norm() * b.norm()))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

fn pose_line(t: f64, p: &[f64; 6]) -> String {
    format!(
        "pose {t} {} {} {} {} {} {}\n",
        p[0], p[1], p[2], p[3], p[4], p[5]
    )
}

// ------------------------------------------------------------------ in process

/// Marks the thread that runs the servo, so the allocator counts what happens on it.
struct Watched<'a>(&'a mut HapticServo, Arc<AtomicU64>);

impl ServoCallback for Watched<'_> {
    fn servo(&mut self, sample: &DeviceSample, now_ns: u64) -> ForceCommand {
        ON_SERVO_THREAD.with(|w| w.set(true));
        self.1.fetch_add(1, Ordering::Relaxed);
        self.0.servo(sample, now_ns)
    }
}

#[test]
fn in_process_the_callback_runs_the_servo_without_allocating_and_shuts_down_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let script = dir.path().join("script.txt");
    let record = dir.path().join("record.txt");
    std::fs::write(
        &script,
        format!(
            "max_force 2.0\nmax_continuous_force 0.8\ncalibration 0 needs_update\n\
             calibration 0.1 ok\ncalibration 1.6 needs_manual\nbuttons 0 0\nbuttons 0.3 1\n{}",
            pose_line(0.0, &POSE_A)
        ),
    )
    .unwrap();
    // The stub reads these when it is loaded, just below.
    std::env::set_var("STUB_HD_SCRIPT", &script);
    std::env::set_var("STUB_HD_RECORD", &record);
    let lib = stub_for_this_process();
    let cfg = OpenHapticsConfig {
        library: Some(lib.clone()),
        ..OpenHapticsConfig::default()
    };
    let mut dev = OpenHapticsDevice::open(&cfg, monotonic_ns).unwrap();
    assert_eq!(dev.limits().peak_n, 2.0);
    assert_eq!(dev.limits().continuous_n, 0.8);
    assert_eq!(dev.info().max_force_n, Some(2.0));
    // 0.002 N s/mm, the stub's default, is 2 N s/m.
    assert!((dev.info().max_damping_n_s_per_m.unwrap() - 2.0).abs() < 1e-12);

    // Eq. 10 as the paper renders it: the fixed error of the scripted slave is the force.
    let mut control = ControlConfig::eq10_one_port();
    control.force.k_f_n_per_m = 20.0;
    control.force.ramp_s = 0.1;
    let controller = Controller::new(control, dev.info().max_force_n).unwrap();
    let shared = Arc::new(Shared::new(1_000_000));
    shared.peer_ready.store(true, Ordering::Release);
    let mut servo = HapticServo::new(controller, Arc::clone(&shared), monotonic_ns);

    // A slave that answers every engaged command with a constant error.
    let error_m = [0.01, -0.005, 0.012];
    let stop = Arc::new(AtomicBool::new(false));
    let slave = {
        let (shared, stop) = (Arc::clone(&shared), Arc::clone(&stop));
        std::thread::spawn(move || {
            let start = Instant::now();
            while start.elapsed() < Duration::from_millis(2000) {
                if let Some(cmd) = shared.command.load() {
                    let engaged = cmd.buttons.operator_present && !cmd.buttons.clutch;
                    let mut s = State {
                        seq: cmd.seq,
                        echo_seq: cmd.seq,
                        echo_sent_ns: cmd.sent_ns,
                        mode: if engaged {
                            SlaveMode::Engaged
                        } else {
                            SlaveMode::Holding
                        },
                        ..State::default()
                    };
                    s.set_position_error_m(if engaged { error_m } else { [0.0; 3] });
                    shared.state.store(Received {
                        msg: s,
                        recv_ns: monotonic_ns(),
                    });
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            stop.store(true, Ordering::Relaxed);
        })
    };
    let calls = Arc::new(AtomicU64::new(0));
    dev.run_scheduler(&mut Watched(&mut servo, Arc::clone(&calls)), &stop)
        .unwrap();
    slave.join().unwrap();
    std::env::remove_var("STUB_HD_SCRIPT");
    std::env::remove_var("STUB_HD_RECORD");

    let servo_calls = calls.load(Ordering::Relaxed);
    assert!(servo_calls > 800, "servo ran {servo_calls} times");
    assert_eq!(
        SERVO_THREAD_ALLOCATIONS.load(Ordering::Relaxed),
        0,
        "the scheduler thread allocated"
    );
    assert_eq!(servo.controller().engage_epoch(), 1);
    // Calibration lost at 1.6 s: the controller disengaged (and the frames below have no
    // force).
    assert_eq!(servo.controller().engagement(), Engagement::Disengaged);
    let summary = dev.last_summary().unwrap();
    assert!(summary.frames > 1000, "{summary:?}");

    let rec = StubRecord::load(&record);
    assert!(rec.violations.is_empty(), "{:?}", rec.violations);
    rec.assert_calls_in_order(&STARTUP);
    rec.assert_calls_in_order(&[
        "hdStartScheduler",
        "hdStopScheduler",
        "hdUnschedule",
        "hdDisable 0x4000",
        "hdDisableDevice",
    ]);
    // Nothing before calibration; the servo starts with it; every frame ran with force
    // output enabled.
    assert!(rec.frames.iter().all(|f| f.force_output));
    for f in rec.frames.iter().filter(|f| f.calibration != 0x5000) {
        assert_eq!(f.force_n, Vector3::zeros(), "uncalibrated frame {f:?}");
    }
    assert!(rec.frames.iter().filter(|f| f.t_s > 1.6).count() > 100);
    let expected = device_direction(error_m);
    let k_e = 20.0 * Vector3::from(error_m).norm();
    let steady: Vec<&FrameRec> = rec
        .frames
        .iter()
        .filter(|f| f.t_s > 0.6 && f.t_s < 1.3)
        .collect();
    assert!(steady.len() > 500);
    for f in steady {
        assert!(
            angle_deg(&f.force_n, &expected) < 0.5,
            "{f:?} vs {expected}"
        );
        assert!(
            (f.force_n.norm() - k_e).abs() < 0.02 * k_e,
            "{f:?}: |F| should be {k_e} N"
        );
    }
    // The last frame, after stop, was a zero-force frame.
    assert_eq!(rec.frames.last().unwrap().force_n, Vector3::zeros());
    drop(dev);
    let _ = std::fs::remove_file(lib);
}

// ------------------------------------------------------------------ the program

/// A slave on real zenoh that reports a constant tracking error while engaged: `small` while
/// the commanded position stays within 1 mm of where it engaged, `large` once it has moved.
/// Records every new command.
async fn error_slave(
    listen: String,
    small_m: [f64; 3],
    large_m: [f64; 3],
    stop: Arc<AtomicBool>,
    log: Arc<Mutex<Vec<master_to_slave::Command>>>,
) {
    let keys = KeySpace::new("baxter", "left").unwrap();
    let link = Link::open(&LinkConfig {
        listen: vec![listen],
        ..LinkConfig::default()
    })
    .await
    .unwrap();
    let grant = Arc::new(FixedGrant::default());
    let _hs = link
        .serve_handshake(
            &keys,
            welcome(teleop_kinematics::baxter::Side::Left),
            Arc::clone(&grant),
        )
        .await
        .unwrap();
    let _alive = link.declare_slave_alive(&keys).await.unwrap();
    let commands = link
        .subscribe::<master_to_slave::Command>(&keys.cmd())
        .await
        .unwrap();
    let states = link.publisher::<State>(&keys.state()).await.unwrap();
    let mut interval = tokio::time::interval(Duration::from_millis(2));
    let mut last_seq = 0;
    let mut engaged_at: Option<(u32, Point3<f64>)> = None;
    let mut seq = 0;
    while !stop.load(Ordering::Relaxed) {
        interval.tick().await;
        let Some(Received { msg: cmd, recv_ns }) = commands.latest() else {
            continue;
        };
        if cmd.seq != last_seq {
            last_seq = cmd.seq;
            log.lock().unwrap().push(cmd);
        }
        let fresh = monotonic_ns().saturating_sub(recv_ns) < 100_000_000;
        let engaged = fresh && cmd.buttons.operator_present && !cmd.buttons.clutch;
        let p = Point3::from(cmd.pose.position_m);
        if engaged && engaged_at.is_none_or(|(e, _)| e != cmd.engage_epoch) {
            engaged_at = Some((cmd.engage_epoch, p));
        }
        let error = match engaged_at {
            Some((_, p0)) if engaged => {
                if (p - p0).norm() < 1e-3 {
                    small_m
                } else {
                    large_m
                }
            }
            _ => [0.0; 3],
        };
        seq += 1;
        let mut s = State {
            session_tag: TAG,
            seq,
            echo_seq: cmd.seq,
            echo_sent_ns: cmd.sent_ns,
            slave_recv_ns: recv_ns,
            slave_sent_ns: monotonic_ns(),
            mode: if engaged {
                SlaveMode::Engaged
            } else {
                SlaveMode::Holding
            },
            ..State::default()
        };
        s.set_position_error_m(error);
        // Tagged with the session's key, as a slave of protocol version 5 does.
        if let Some(k) = grant.keys() {
            let _ = states.put_sealed(&s, &k.slave_to_master);
        }
    }
    let _ = link.close().await;
}

const SMALL_ERROR_M: [f64; 3] = [0.01, -0.005, 0.012];
const LARGE_ERROR_M: [f64; 3] = [0.1, -0.05, 0.12];
const K_F: f64 = 20.0;

struct Session {
    output: Output,
    record: StubRecord,
    commands: Vec<master_to_slave::Command>,
}

/// Runs the master on the stub with `script`, against the error slave.
fn run_session(script: &str, extra_args: &[&str], config_extra: &str) -> Session {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let script_path = dir.path().join("script.txt");
    let record_path = dir.path().join("record.txt");
    let config_path = dir.path().join("master.toml");
    std::fs::write(&script_path, script).unwrap();
    std::fs::write(
        &config_path,
        format!(
            "[force]\nk_f_n_per_m = {K_F}\nramp_s = 0.1\ndesired = \"current\"\n\n\
             [force.damping]\nenabled = true\n\n[force.passivity]\nscheme = \"one-port\"\n\n\
             [device.openhaptics]\ncontinuous_window_s = 0.5\n{config_extra}"
        ),
    )
    .unwrap();
    let port = free_port();
    let stop = Arc::new(AtomicBool::new(false));
    let log = Arc::new(Mutex::new(Vec::new()));
    let slave = rt.spawn(error_slave(
        format!("tcp/127.0.0.1:{port}"),
        SMALL_ERROR_M,
        LARGE_ERROR_M,
        Arc::clone(&stop),
        Arc::clone(&log),
    ));
    std::thread::sleep(Duration::from_millis(300));
    let mut child = Command::new(MASTER)
        .args(["run", "--device", "openhaptics", "--quiet"])
        .arg("--hd-library")
        .arg(stub())
        .arg("--config")
        .arg(&config_path)
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(extra_args)
        .env("STUB_HD_SCRIPT", &script_path)
        .env("STUB_HD_RECORD", &record_path)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("teleop-master did not finish within 60 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let output = child.wait_with_output().unwrap();
    std::thread::sleep(Duration::from_millis(100));
    stop.store(true, Ordering::Relaxed);
    rt.block_on(slave).unwrap();
    let commands = log.lock().unwrap().clone();
    Session {
        record: StubRecord::load(&record_path),
        output,
        commands,
    }
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Stylus at A, in the inkwell at 0.3 s (the device then needs the master to update its
/// calibration), deadman pressed at 0.6 s, moves to B over 1.8–3.0 s.
fn session_script(extra: &str) -> String {
    format!(
        "max_force 1.5\nmax_continuous_force 0.6\ncalibration 0 needs_manual\n\
         calibration 0.3 needs_update\nbuttons 0 0\nbuttons 0.6 1\n{}{}{}{extra}",
        pose_line(0.0, &POSE_A),
        pose_line(1.8, &POSE_A),
        pose_line(3.0, &POSE_B),
    )
}

#[test]
fn the_master_engages_follows_the_stylus_and_renders_within_the_device_limits() {
    let s = run_session(&session_script(""), &["--seconds", "6"], "");
    assert!(
        s.output.status.success(),
        "exit {:?}\n{}",
        s.output.status,
        stderr(&s.output)
    );
    let rec = &s.record;
    assert!(
        rec.ended && rec.violations.is_empty(),
        "{:?}",
        rec.violations
    );
    rec.assert_calls_in_order(&STARTUP);
    rec.assert_calls_in_order(&[
        "hdStartScheduler",
        "hdUpdateCalibration 0x4",
        "hdStopScheduler",
        "hdUnschedule",
        "hdDisable 0x4000",
        "hdDisableDevice",
    ]);

    let updates = rec
        .calls
        .iter()
        .filter(|c| c.starts_with("hdUpdateCalibration"))
        .count();
    assert_eq!(updates, 1, "{:?}", rec.calls);
    let calibrated_t = rec
        .frames
        .iter()
        .find(|f| f.calibration == 0x5000)
        .unwrap()
        .t_s;
    assert!(
        (0.3..0.35).contains(&calibrated_t),
        "calibrated at {calibrated_t} s"
    );

    // Commands: none before calibration; one engagement; they follow the scripted stylus.
    let engaged: Vec<_> = s
        .commands
        .iter()
        .filter(|c| c.buttons.operator_present && !c.buttons.clutch)
        .collect();
    assert!(engaged.len() > 1000, "{} engaged commands", engaged.len());
    assert!(engaged.iter().all(|c| c.engage_epoch == 1));
    let first = engaged.first().unwrap();
    let last = engaged.last().unwrap();
    let (ma, mb) = (mapped(&POSE_A), mapped(&POSE_B));
    let p_first = Vector3::from(first.pose.position_m);
    let p_last = Vector3::from(last.pose.position_m);
    let moved = p_last - p_first;
    let expected = mb.translation.vector - ma.translation.vector;
    assert!(expected.norm() > 0.1, "the script moves {expected}");
    assert!(
        (moved - expected).norm() < 1e-6,
        "moved {moved}, expected {expected}"
    );
    let rot = |c: &master_to_slave::Command| {
        let [w, x, y, z] = c.pose.orientation_wxyz;
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
    };
    let turned = rot(first).inverse() * rot(last);
    let expected_turn = ma.rotation.inverse() * mb.rotation;
    assert!(turned.angle_to(&expected_turn) < 1e-6);
    let q_b = raw_to_dh(&raw(&POSE_B), &OmniCalibration::default());
    assert!(last
        .omni_angles_rad
        .iter()
        .zip(&q_b)
        .all(|(a, b)| (a - b).abs() < 1e-9));
    // Every command on the way lies on the scripted path.
    let path: Vec<Vector3<f64>> = (0..=2000)
        .map(|i| {
            mapped(&lerp(&POSE_A, &POSE_B, f64::from(i) / 2000.0))
                .translation
                .vector
        })
        .collect();
    for c in &engaged {
        let p = Vector3::from(c.pose.position_m) - p_first + ma.translation.vector;
        let d = path
            .iter()
            .map(|q| (q - p).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(d < 5e-4, "command {} is {d} m off the path", c.seq);
    }
    // The operator's departure was sent at the end.
    assert!(!s.commands.last().unwrap().buttons.operator_present);

    // Forces: zero until engaged; in newtons, in the device axes, toward the slave.
    let frames = &rec.frames;
    assert!(frames.len() > 4000);
    let engage_t = frames
        .iter()
        .find(|f| f.force_n.norm() > 0.0)
        .expect("some force")
        .t_s;
    assert!((0.6..0.8).contains(&engage_t), "force from {engage_t} s");
    let small = device_direction(SMALL_ERROR_M);
    let small_n = K_F * Vector3::from(SMALL_ERROR_M).norm();
    let hold_a: Vec<_> = frames
        .iter()
        .filter(|f| f.t_s > engage_t + 0.3 && f.t_s < 1.75)
        .collect();
    assert!(hold_a.len() > 500);
    for f in hold_a {
        assert!(angle_deg(&f.force_n, &small) < 0.5, "{f:?}");
        assert!((f.force_n.norm() - small_n).abs() < 0.02 * small_n, "{f:?}");
    }
    // The large error asks for 3.3 N: the peak is used at first, never exceeded, and a
    // sustained push settles at the continuous rating; the direction is kept.
    let max = frames.iter().map(|f| f.force_n.norm()).fold(0.0, f64::max);
    assert!(max <= 1.5 + 1e-9, "max {max} N");
    assert!(max > 1.4, "the peak was never used: {max} N");
    let large = device_direction(LARGE_ERROR_M);
    let end_t = frames.last().unwrap().t_s;
    let hold_b: Vec<_> = frames
        .iter()
        .filter(|f| f.t_s > 4.0 && f.t_s < end_t - 0.1)
        .collect();
    assert!(hold_b.len() > 300, "{} frames in B", hold_b.len());
    for f in hold_b {
        assert!(angle_deg(&f.force_n, &large) < 0.5, "{f:?}");
        assert!((f.force_n.norm() - 0.6).abs() < 0.01, "{f:?}");
    }
    // Stopping ends on a zero-force frame.
    assert_eq!(frames.last().unwrap().force_n, Vector3::zeros());
}

#[test]
fn an_injected_comm_error_stops_the_forces_disengages_and_ends_the_run() {
    let s = run_session(
        &session_script("comm_error 2.5\n"),
        &["--seconds", "20"],
        "",
    );
    let err = stderr(&s.output);
    assert_eq!(s.output.status.code(), Some(1), "{err}");
    assert!(
        err.contains("HD_COMM_ERROR") && err.contains("forces stopped"),
        "{err}"
    );
    let rec = &s.record;
    assert!(
        rec.ended && rec.violations.is_empty(),
        "{:?}",
        rec.violations
    );
    let first_error = rec
        .frames
        .iter()
        .position(|f| f.error)
        .expect("the error frame");
    let error_frame = rec.frames[first_error];
    assert!((error_frame.t_s - 2.5).abs() < 0.002, "{error_frame:?}");
    // The frame that met the error is the last with force; after it, one zero-force frame
    // in the same scheduler tick, then the callback is gone.
    let after = &rec.frames[first_error + 1..];
    assert_eq!(after.len(), 1, "{after:?}");
    assert_eq!(after[0].k, error_frame.k);
    assert_eq!(after[0].force_n, Vector3::zeros());
    assert!(rec
        .frames
        .iter()
        .filter(|f| f.t_s > 1.0 && f.t_s < 2.4)
        .all(|f| f.force_n.norm() > 0.1));
    // Shut down in order; the scheduler had dropped the finished callback already.
    rec.assert_calls_in_order(&["hdStopScheduler", "hdDisable 0x4000", "hdDisableDevice"]);
    assert!(!rec.calls.iter().any(|c| c.starts_with("hdUnschedule")));
    // The slave was engaged, then told the operator had gone.
    assert!(s
        .commands
        .iter()
        .any(|c| c.buttons.operator_present && c.engage_epoch == 1));
    assert!(!s.commands.last().unwrap().buttons.operator_present);
}

#[test]
fn an_uncalibrated_device_gets_no_force_and_no_command_and_the_run_is_refused() {
    // Stylus never put in the inkwell; and a device that needs an encoder reset (the
    // operator's job: the master must not update its calibration).
    for (script, state) in [
        (
            "calibration 0 needs_manual\n",
            "HD_CALIBRATION_NEEDS_MANUAL_INPUT",
        ),
        (
            "calibration_style 1\ncalibration 0 needs_update\n",
            "HD_CALIBRATION_NEEDS_UPDATE",
        ),
    ] {
        let script = format!("{script}buttons 0 1\n{}", pose_line(0.0, &POSE_A));
        let s = run_session(&script, &[], "calibration_timeout_s = 1.0\n");
        let err = stderr(&s.output);
        assert_eq!(s.output.status.code(), Some(1), "{err}");
        assert!(
            err.contains("not calibrated") && err.contains("inkwell") && err.contains(state),
            "{err}"
        );
        let rec = &s.record;
        assert!(
            rec.ended && rec.violations.is_empty(),
            "{:?}",
            rec.violations
        );
        assert!(rec.frames.len() > 500);
        assert!(rec.frames.iter().all(|f| f.force_n == Vector3::zeros()));
        assert!(!rec
            .calls
            .iter()
            .any(|c| c.starts_with("hdUpdateCalibration")));
        // The servo never ran: not even a command with the operator absent.
        assert!(s.commands.is_empty(), "{} commands", s.commands.len());
        rec.assert_calls_in_order(&[
            "hdStartScheduler",
            "hdStopScheduler",
            "hdUnschedule",
            "hdDisable 0x4000",
            "hdDisableDevice",
        ]);
    }
}

/// Runs the master where it must fail before the network starts.
fn run_failing(args: &[&str], script: Option<&str>) -> (Option<i32>, String) {
    let dir = tempfile::tempdir().unwrap();
    let script_path = dir.path().join("script.txt");
    std::fs::write(&script_path, script.unwrap_or("")).unwrap();
    let out = Command::new(MASTER)
        .args(["run", "--device", "openhaptics", "--quiet"])
        .args(args)
        .args(["--connect", "tcp/127.0.0.1:9", "--connect-timeout", "2"])
        .env("STUB_HD_SCRIPT", &script_path)
        .env_remove("STUB_HD_RECORD")
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    (out.status.code(), stderr(&out))
}

#[test]
fn a_missing_library_or_symbol_or_device_gives_a_clear_error() {
    let (code, err) = run_failing(&["--hd-library", "/nonexistent/dir/libHD.so"], None);
    assert_eq!(code, Some(3), "{err}");
    assert!(
        err.contains("/nonexistent/dir/libHD.so")
            && err.contains("OpenHaptics")
            && err.contains("install"),
        "{err}"
    );

    let nocal = stub_without_calibration().to_str().unwrap();
    let (code, err) = run_failing(&["--hd-library", nocal], None);
    assert_eq!(code, Some(3), "{err}");
    assert!(
        err.contains("hdCheckCalibration") && err.contains(nocal),
        "{err}"
    );

    let lib = stub().to_str().unwrap();
    let (code, err) = run_failing(&["--hd-library", lib], Some("init_error 0x0302\n"));
    assert_eq!(code, Some(3), "{err}");
    assert!(
        err.contains("hdInitDevice") && err.contains("HD_COMM_ERROR") && err.contains("0x0302"),
        "{err}"
    );

    // --hd-library belongs to the openhaptics backend.
    let out = Command::new(MASTER)
        .args(["run", "--device", "sim", "--hd-library", lib])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--hd-library"));
}

#[test]
fn the_config_section_is_validated() {
    use teleop_master::config::MasterConfig;
    let c = MasterConfig::from_toml(
        "[device.openhaptics]\nlibrary = \"/opt/hd/libHD.so\"\ndevice_name = \"Left Omni\"\n\
         calibration_timeout_s = 5\n",
    )
    .unwrap();
    assert_eq!(c.openhaptics.library_path(), Path::new("/opt/hd/libHD.so"));
    assert_eq!(c.openhaptics.device_name.as_deref(), Some("Left Omni"));
    assert_eq!(c.openhaptics.calibration_timeout_s, 5.0);
    assert_eq!(
        MasterConfig::default().openhaptics.library_path(),
        Path::new("libHD.so")
    );
    for (text, field) in [
        (
            "[device.openhaptics]\ncontinuous_window_s = 0\n",
            "continuous_window_s",
        ),
        (
            "[device.openhaptics]\ncalibration_timeout_s = -1\n",
            "calibration_timeout_s",
        ),
        ("[device.openhaptics]\ndevice_name = \"\"\n", "device_name"),
        ("[device.openhaptics]\nlibary = \"x\"\n", "libary"),
    ] {
        let err = MasterConfig::from_toml(text).unwrap_err();
        let mut msg = err.to_string();
        let mut src = std::error::Error::source(&err);
        while let Some(s) = src {
            msg.push_str(&format!(": {s}"));
            src = s.source();
        }
        assert!(msg.contains(field), "{text:?}: {msg}");
    }
}
