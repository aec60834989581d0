//! Both arms of one Baxter at once, as the robot runs them: two slave processes (left and
//! right, each with `[clearance] sibling_arm` naming the other) and two masters whose
//! simulated operators drive the hands toward each other. A passive peer records both
//! slaves' states; the arms' distance is computed here from their joints with the capsules
//! of `teleop_kinematics::capsules`, independently of the slaves' own guard, and must never
//! fall below the clearance minus 1 cm (issue #28).

mod arms_common;

use std::process::Command;
use std::time::{Duration, Instant};

use arms_common::{Keep, KinematicSlave, Observer};

use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
use teleop_kinematics::capsules::{arm_capsules, closest_pair, BAXTER_LINK_RADII_M};
use teleop_lab::programs::{free_tcp_port, program, ChildGuard};
use teleop_master::device::sim::script::Script;
use teleop_protocol::{ClearanceCode, SlaveMode, State};

/// The clearance both slaves keep, m.
const CLEARANCE_M: f64 = 0.05;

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

fn slave_config(dir: &std::path::Path, sibling: &str, clearance: bool) -> std::path::PathBuf {
    let path = dir.join(format!("slave-{sibling}.toml"));
    let text = if clearance {
        format!("[clearance]\nsibling_arm = \"{sibling}\"\nclearance_m = {CLEARANCE_M}\n")
    } else {
        String::new()
    };
    std::fs::write(&path, text).unwrap();
    path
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
fn drive_both_arms_at_each_other(clearance: bool) -> (f64, Vec<State>, Vec<State>) {
    let dir = tempfile::tempdir().unwrap();
    let obs = Observer::start(&ARMS, Keep::States);
    let el = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let er = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let cl = slave_config(dir.path(), "right", clearance);
    let cr = slave_config(dir.path(), "left", clearance);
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
    let mut ml = master(&el, "left", &rec_l, &master_config("left"));
    let mut mr = master(&er, "right", &rec_r, &master_config("right"));
    let sl = ml.wait_timeout(Duration::from_secs(60)).unwrap();
    let sr = mr.wait_timeout(Duration::from_secs(60)).unwrap();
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
    let (gap, left, right) = drive_both_arms_at_each_other(true);
    eprintln!("closest approach of the arms, guarded: {:.1} mm", gap * 1e3);
    let (lh, ln, lo) = reasons(&left, 1.0);
    let (rh, rn, ro) = reasons(&right, -1.0);
    eprintln!(
        "states held at the clearance: left {lh}, right {rh}; in the slow-down band: left \
         {ln} ({lo} pushing outward), right {rn} ({ro} outward)"
    );
    // The bound. Measured: 50.0 mm guarded; with both slaves' `[clearance]` removed
    // the same scripts cross the arms (−80.8 mm, overlapping).
    assert!(
        gap >= CLEARANCE_M - 0.01,
        "the arms came to {:.1} mm (clearance {:.0} mm)",
        gap * 1e3,
        CLEARANCE_M * 1e3
    );
    // And the scripts did drive them into the guard (50.0 mm measured; 2 cm above the
    // clearance is well inside its 5 cm slow-down band).
    assert!(
        gap < CLEARANCE_M + 0.02,
        "the arms stayed {:.1} mm apart: the scripts did not reach the guard",
        gap * 1e3
    );
    // The operator is told why: the held arm's states say so, and the direction they carry
    // (the master pushes the stylus along it) opens the gap sideways.
    assert!(
        lh + rh > 0,
        "no state reported the arm held at the clearance"
    );
    assert!(ln > 0 && rn > 0, "an arm never reported the slow-down band");
    assert!(
        lo == ln && ro == rn,
        "directions toward the other arm: left {}/{ln}, right {}/{rn}",
        ln - lo,
        rn - ro
    );
}
