//! Both arms of one Baxter at once, as the robot runs them: two slave processes (left and
//! right, each with `[clearance] sibling_arm` naming the other) and two masters whose
//! simulated operators drive the hands toward each other. A passive peer records both
//! slaves' states; the arms' distance is computed here from their joints with the capsules
//! of `teleop_kinematics::capsules`, independently of the slaves' own guard, and must never
//! fall below the clearance minus 1 cm (issue #28).

mod arms_common;

use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use arms_common::{Keep, KinematicSlave, Observer};

use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
use teleop_kinematics::capsules::{arm_capsules, closest_pair, BAXTER_LINK_RADII_M};
use teleop_lab::programs::{free_tcp_port, program, ChildGuard};
use teleop_master::device::sim::script::Script;
use teleop_protocol::auth::Identity;
use teleop_protocol::codec::WireMessage;
use teleop_protocol::keys::KeySpace;
use teleop_protocol::time::unix_ns;
use teleop_protocol::{encode, ClearanceCode, SiblingState, SlaveMode, State};
use teleop_slave::arm::model::NEUTRAL_Q_RAD;

/// The clearance both slaves keep, m.
const CLEARANCE_M: f64 = 0.05;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The observer's arms: the left is log 0, the right log 1.
const ARMS: [(&str, &str); 2] = [("baxter", "left"), ("baxter", "right")];
const LEFT: usize = 0;
const RIGHT: usize = 1;

/// The surface-to-surface distance of the two arms at these joints, m.
fn arms_gap_m(q_left: &[f64; 7], q_right: &[f64; 7]) -> f64 {
    let l = arm_capsules(
        &baxter_arm(Side::Left, BaxterLengths::Urdf),
        q_left,
        &BAXTER_LINK_RADII_M,
    );
    let r = arm_capsules(
        &baxter_arm(Side::Right, BaxterLengths::Urdf),
        q_right,
        &BAXTER_LINK_RADII_M,
    );
    closest_pair(&l, &r).map_or(f64::INFINITY, |s| s.gap_m)
}

/// The closest the arms came: each state of either arm against the other's latest before it
/// (arrival order at the observer), and whether both were engaged at some point.
fn closest_approach_m(obs: &Observer) -> (f64, usize) {
    let left = obs.states(LEFT);
    let right = obs.states(RIGHT);
    let mut events: Vec<(Instant, bool, [f64; 7])> = left
        .iter()
        .map(|(t, s)| (*t, true, s.q_rad_f64()))
        .chain(right.iter().map(|(t, s)| (*t, false, s.q_rad_f64())))
        .collect();
    events.sort_by_key(|e| e.0);
    let (mut ql, mut qr) = (None, None);
    let mut min_gap = f64::INFINITY;
    let mut pairs = 0;
    for (_, is_left, q) in events {
        if is_left {
            ql = Some(q);
        } else {
            qr = Some(q);
        }
        if let (Some(a), Some(b)) = (ql, qr) {
            min_gap = min_gap.min(arms_gap_m(&a, &b));
            pairs += 1;
        }
    }
    (min_gap, pairs)
}

/// A pose recording (device axes) that holds the hand at the script centre for 2 s, then
/// moves it by `dx_m` along the device's x and `dz_m` along its z over 6 s and holds 3 s
/// there. Through eq. 3 and 5 and the arm's mount, −x −z moves the left hand straight
/// toward the robot's midline and +x +z the right hand (measured from the states: the hands
/// start at y = ±0.83 m). The left operator goes further (0.09 m against 0.055 m, with
/// `motion_scale` 2) and across the midline: the right arm's commands leave its
/// workspace beyond about 0.06 m, and the left must reach into the right arm's side for the
/// arms to meet.
fn toward_the_midline_csv(dx_m: f64, dz_m: f64) -> String {
    let c = Script::named("hold").unwrap().center_m;
    let mut csv = String::from("t_s,x_m,y_m,z_m\n");
    for i in 0..=110 {
        let t = i as f64 * 0.1;
        let s = ((t - 2.0) / 6.0).clamp(0.0, 1.0);
        let s = s * s * (3.0 - 2.0 * s);
        csv.push_str(&format!(
            "{t:.2},{},{},{}\n",
            c.x + s * dx_m,
            c.y,
            c.z + s * dz_m
        ));
    }
    csv
}

/// How a run is set up.
#[derive(Debug, Clone, Copy)]
struct Setup {
    /// Both slaves keep clear of each other (`[clearance]`).
    clearance: bool,
    /// Both slaves hold the robot's identity key (their sibling states are tagged).
    identity: bool,
    /// A peer floods the left slave with forged states of the right arm, far away.
    forger: bool,
}

fn slave_config(
    dir: &std::path::Path,
    sibling: &str,
    setup: Setup,
    identity: &std::path::Path,
) -> std::path::PathBuf {
    let path = dir.join(format!("slave-{sibling}.toml"));
    let mut text = String::new();
    if setup.clearance {
        text += &format!("[clearance]\nsibling_arm = \"{sibling}\"\nclearance_m = {CLEARANCE_M}\n");
    }
    if setup.identity {
        text += &format!(
            "[auth]\nidentity_key_file = {:?}\n",
            identity.display().to_string()
        );
    }
    std::fs::write(&path, text).unwrap();
    path
}

/// The robot's identity key file, as `teleop-slave keygen` writes it.
fn robot_identity(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("baxter.key");
    let out = Command::new(program("teleop-slave").unwrap())
        .args(["keygen", "--out"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success(), "keygen: {out:?}");
    path
}

/// Of the right arm's neutral pose with the shoulder swung fully one way or the other, the
/// one farther from the left arm at its neutral pose.
fn right_arm_far_q() -> [f64; 7] {
    let swung = |s0: f64| {
        let mut q = NEUTRAL_Q_RAD;
        q[0] = s0;
        q
    };
    let (a, b) = (swung(-1.5), swung(1.5));
    if arms_gap_m(&NEUTRAL_Q_RAD, &a) > arms_gap_m(&NEUTRAL_Q_RAD, &b) {
        a
    } else {
        b
    }
}

/// Floods the slave listening on `endpoint` with forged states of the right arm at 2 kHz
/// (four times the real arm's rate), each fresh on the wall clock and saying the right arm
/// stands at `q_far`, away from the left one: every other one with a zero tag, the rest
/// tagged with a key derived from an identity that is not the robot's. A peer of its own,
/// as an intruder on the robot's network would be. Returns how many were sent once `stop`
/// is set.
fn forge_the_right_arm_far(
    endpoint: &str,
    q_far: [f64; 7],
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<u64> {
    let endpoint = endpoint.to_owned();
    std::thread::spawn(move || {
        // Zenoh refuses tokio's current-thread scheduler.
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let session = runtime.block_on(async {
            let config = zenoh::Config::from_json5(&format!(
                r#"{{ mode: "peer", connect: {{ endpoints: ["{endpoint}"] }},
                     scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}"#
            ))
            .unwrap();
            zenoh::open(config).await.unwrap()
        });
        let key = KeySpace::new("baxter", "right").unwrap().sibling();
        let wrong = Identity::generate().sibling_key("baxter");
        let mut msg = SiblingState::default();
        msg.state.mode = SlaveMode::Holding;
        msg.state.q_rad = q_far.map(|q| q as f32);
        let mut buf = [0u8; SiblingState::MAX_ENCODED_LEN];
        let mut sent = 0u64;
        let start = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            // Paced by the clock, not by sleeps (which a loaded machine stretches): each
            // wake catches up with 2 kHz since the start.
            let due = (start.elapsed().as_secs_f64() * 2000.0) as u64;
            runtime.block_on(async {
                while sent < due {
                    msg.sent_unix_ns = unix_ns();
                    msg.state.seq = 1_000_000 + sent;
                    let len = encode(&msg, &mut buf).unwrap().len();
                    if sent % 2 == 1 {
                        wrong.seal(&mut buf[..len]);
                    }
                    session.put(&key, buf[..len].to_vec()).await.unwrap();
                    sent += 1;
                }
            });
            std::thread::sleep(Duration::from_micros(500));
        }
        sent
    })
}

/// A slave of the kinematic arm on `side`, listening on `endpoint` and connected to
/// `connect`, once it accepts connections. The kinematic arm: two physics worlds besides
/// four 1 kHz/500 Hz loops are more than two cores carry; the guard works on the joints
/// either way.
fn slave(endpoint: &str, side: &str, config: &std::path::Path, connect: &[&str]) -> ChildGuard {
    KinematicSlave {
        label: &format!("slave {side}"),
        side,
        endpoint,
        config,
        connect,
        duration_s: 40,
        listen_timeout: Duration::from_secs(20),
    }
    .start()
}

fn master(
    endpoint: &str,
    side: &str,
    recording: &std::path::Path,
    config: &std::path::Path,
) -> ChildGuard {
    ChildGuard::spawn_labelled(
        "teleop-master",
        side,
        Command::new(program("teleop-master").unwrap())
            .args(["run", "--recording"])
            .arg(recording)
            .arg("--config")
            .arg(config)
            .args(["--seconds", "12", "--quiet", "--connect", endpoint])
            .args(["--connect-timeout", "30"])
            .env("RUST_LOG", "warn")
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null()),
    )
    .unwrap()
}

/// Runs both arms driven at each other; returns the closest approach, m, and every state of
/// the left and the right arm.
fn drive_both_arms_at_each_other(setup: Setup) -> (f64, Vec<State>, Vec<State>) {
    // One run at a time: four 1 kHz/500 Hz programs are what two cores carry, and both runs
    // name the same robot.
    let _one_at_a_time = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let obs = Observer::start(&ARMS, Keep::States);
    let el = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let er = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let identity = if setup.identity {
        robot_identity(dir.path())
    } else {
        dir.path().join("no-identity")
    };
    let cl = slave_config(dir.path(), "right", setup, &identity);
    let cr = slave_config(dir.path(), "left", setup, &identity);
    // The kinematic arm: two physics worlds besides four 1 kHz/500 Hz loops are more than
    // two cores carry; the guard works on the joints either way.
    let mut left = slave(&el, "left", &cl, &[&obs.endpoint]);
    let mut right = slave(&er, "right", &cr, &[&obs.endpoint, &el]);
    // The operators' motion is doubled (motion_scale 2) so that a few centimetres of
    // stylus bring the hands from the neutral pose into each other.
    let master_config = |side: &str| {
        let path = dir.path().join(format!("master-{side}.toml"));
        std::fs::write(
            &path,
            format!("[control]\nmotion_scale = 2.0\n[link]\narm = \"{side}\"\n"),
        )
        .unwrap();
        path
    };
    let rec_l = dir.path().join("left.csv");
    let rec_r = dir.path().join("right.csv");
    std::fs::write(&rec_l, toward_the_midline_csv(-0.09, -0.09)).unwrap();
    std::fs::write(&rec_r, toward_the_midline_csv(0.055, 0.055)).unwrap();
    let stop_forging = Arc::new(AtomicBool::new(false));
    let forger = setup
        .forger
        .then(|| forge_the_right_arm_far(&el, right_arm_far_q(), Arc::clone(&stop_forging)));
    let mut ml = master(&el, "left", &rec_l, &master_config("left"));
    let mut mr = master(&er, "right", &rec_r, &master_config("right"));
    let sl = ml.wait_timeout(Duration::from_secs(60)).unwrap();
    let sr = mr.wait_timeout(Duration::from_secs(60)).unwrap();
    stop_forging.store(true, Ordering::Relaxed);
    if let Some(f) = forger {
        let forged = f.join().unwrap();
        eprintln!("forged sibling states sent: {forged}");
        // About 2 kHz for the masters' 12 s or more; a few thousand is plenty to win the
        // mailbox against the real arm's 500 Hz.
        assert!(forged > 5_000, "only {forged} forged states were sent");
    }
    left.stop(Duration::from_secs(5)).unwrap();
    right.stop(Duration::from_secs(5)).unwrap();
    assert!(sl.is_some_and(|s| s.success()), "left master: {sl:?}");
    assert!(sr.is_some_and(|s| s.success()), "right master: {sr:?}");
    let engaged = |arm: usize| {
        obs.states(arm)
            .iter()
            .filter(|(_, s)| s.mode == SlaveMode::Engaged)
            .count()
    };
    let (el_n, er_n) = (engaged(LEFT), engaged(RIGHT));
    assert!(
        el_n > 1000 && er_n > 1000,
        "engaged states: left {el_n}, right {er_n}"
    );
    for (arm, i) in [("left", LEFT), ("right", RIGHT)] {
        let v = obs.states(i);
        let p = |s: &State| s.ee_pose.position_m;
        eprintln!(
            "{arm}: hand from {:?} to {:?}",
            v.first().map(|(_, s)| p(s)),
            v.last().map(|(_, s)| p(s))
        );
    }
    let (gap, pairs) = closest_approach_m(&obs);
    assert!(pairs > 2000, "{pairs} state pairs");
    let states = |arm: usize| obs.states(arm).iter().map(|(_, s)| *s).collect();
    (gap, states(LEFT), states(RIGHT))
}

/// What the slave's states told the operator: how many states were held at the clearance,
/// how many inside the slow-down band, and of those how many carried a direction that opens
/// the gap sideways, away from the other arm (`toward_left` +1 for the left arm, whose side
/// is the robot's +y, −1 for the right).
fn reasons(states: &[State], toward_left: f64) -> (usize, usize, usize) {
    let held = states
        .iter()
        .filter(|s| s.clearance.code == ClearanceCode::Held)
        .count();
    let near: Vec<_> = states
        .iter()
        .filter(|s| s.clearance.closeness > 0.0)
        .collect();
    let outward = near
        .iter()
        .filter(|s| f64::from(s.clearance.away[1]) * toward_left > 0.0)
        .count();
    (held, near.len(), outward)
}

#[test]
fn two_arms_driven_at_each_other_keep_the_clearance() {
    let (gap, left, right) = drive_both_arms_at_each_other(Setup {
        clearance: true,
        identity: false,
        forger: false,
    });
    eprintln!("closest approach of the arms, guarded: {:.1} mm", gap * 1e3);
    let (lh, ln, lo) = reasons(&left, 1.0);
    let (rh, rn, ro) = reasons(&right, -1.0);
    eprintln!(
        "states held at the clearance: left {lh}, right {rh}; in the slow-down band: left \
         {ln} ({lo} pushing outward), right {rn} ({ro} outward)"
    );
    // The issue's bound. Measured: 50.5 mm guarded; with both slaves' `[clearance]` removed
    // the same scripts cross the arms (−80.8 mm, overlapping).
    assert!(
        gap >= CLEARANCE_M - 0.01,
        "the arms came to {:.1} mm (clearance {:.0} mm)",
        gap * 1e3,
        CLEARANCE_M * 1e3
    );
    // And the scripts did drive them into the guard (50.5 mm measured; 2 cm above the
    // clearance is well inside its 5 cm slow-down band).
    assert!(
        gap < CLEARANCE_M + 0.02,
        "the arms stayed {:.1} mm apart: the scripts did not reach the guard",
        gap * 1e3
    );
    // The operator is told why: each held arm's states say so. Measured 2,317-2,331 states
    // of each arm over the ~4.7 s the scripts push them together; the bound is half that.
    // Without the hold within 0.5 mm of the clearance the arms crept on "slowed", and the
    // arm with fewer said held in 0 to 4 states (three runs; this assertion failed).
    assert!(
        lh >= 1_000 && rh >= 1_000,
        "states held at the clearance: left {lh}, right {rh}"
    );
    assert!(ln > 0 && rn > 0, "an arm never reported the slow-down band");
    assert!(
        lo == ln && ro == rn,
        "directions toward the other arm: left {}/{ln}, right {}/{rn}",
        ln - lo,
        rn - ro
    );
}

/// The two slaves hold the robot's identity, so their sibling states are tagged, and a peer
/// on the robot's network floods the left slave with states of the right arm standing far
/// away (untagged, or tagged with another identity's key). The left slave must keep clear of
/// where the right arm really is: the arms' distance, computed from both arms' own states,
/// stays at the clearance.
#[test]
fn forged_states_of_the_other_arm_do_not_move_an_arm_into_it() {
    let (gap, left, _right) = drive_both_arms_at_each_other(Setup {
        clearance: true,
        identity: true,
        forger: true,
    });
    eprintln!(
        "closest approach of the arms, guarded, forger on: {:.1} mm",
        gap * 1e3
    );
    // The same bound as the unforged run. Measured: 50.5 mm, with about 24,400 forged states
    // sent and every one refused; with the slave's tag check removed the forged far states win
    // the left slave's mailbox and the arms overlap (−43.8 and −13.8 mm in two runs).
    assert!(
        gap >= CLEARANCE_M - 0.01,
        "the arms came to {:.1} mm (clearance {:.0} mm): a forged sibling state moved the left arm",
        gap * 1e3,
        CLEARANCE_M * 1e3
    );
    // The tagged sibling states did reach the left slave: while engaged it saw the right
    // arm (a slave refusing every sibling state would hold the arm blind, code
    // SiblingUnknown, and also pass the bound above).
    let engaged: Vec<_> = left
        .iter()
        .filter(|s| s.mode == SlaveMode::Engaged)
        .collect();
    let blind = engaged
        .iter()
        .filter(|s| {
            matches!(
                s.clearance.code,
                ClearanceCode::SiblingUnknown | ClearanceCode::SiblingStale
            )
        })
        .count();
    eprintln!(
        "left engaged states: {}, blind to the right arm: {blind}",
        engaged.len()
    );
    assert!(
        !engaged.is_empty() && blind * 20 < engaged.len(),
        "the left slave was blind to the right arm in {blind} of {} engaged states",
        engaged.len()
    );
}
