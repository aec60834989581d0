//! Tests of `teleop-lab kin`, through the same argument parser as the command line.

use super::*;
use clap::Parser;
use teleop_kinematics::baxter::{self, BaxterLengths, Side};

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    kin: KinArgs,
}

fn parse(args: &[&str]) -> Result<KinArgs, clap::Error> {
    Cli::try_parse_from(std::iter::once("kin").chain(args.iter().copied())).map(|c| c.kin)
}

fn fk_of(args: &[&str]) -> anyhow::Result<FkReport> {
    match parse(args)?.command {
        KinCommand::Fk(a) => fk(&a),
        other => panic!("{other:?}"),
    }
}

#[test]
fn fk_of_the_neutral_pose() {
    let r = fk_of(&["fk", "--q", "0,-0.55,0,0.75,0,1.26,0"]).unwrap();
    assert_eq!(r.joints[0], "left_s0");
    let expected =
        baxter::baxter_arm(Side::Left, BaxterLengths::Paper).fk(&baxter::NEUTRAL_POSE_RAD);
    assert!((r.pose.position_m[0] - expected.translation.x).abs() < 1e-12);
    let json = serde_json::to_value(&r).unwrap();
    assert!(json["pose"]["orientation_wxyz"].as_array().unwrap().len() == 4);
    let omni = fk_of(&["fk", "--model", "omni", "--q", "0,0,0,0,0,0"]).unwrap();
    let a = omni.aligned_position_mm.unwrap();
    assert!((a[0] - 133.35).abs() < 1e-9 && (a[2] + 133.35).abs() < 1e-9);
}

#[test]
fn bad_input_names_the_problem() {
    let e = fk_of(&["fk", "--q", "0,0,0"]).unwrap_err();
    assert!(
        format!("{e:#}").contains("the model has 7 joints, got 3"),
        "{e:#}"
    );
    let e = fk_of(&["fk", "--q", "0,nan,0,0.75,0,1.26,0"]).unwrap_err();
    assert!(format!("{e:#}").contains("left_s1 is not finite"), "{e:#}");
    let e = parse(&["fk", "--model", "puma", "--q", "0"]).unwrap_err();
    assert!(e.to_string().contains("puma"), "{e}");
    let e = fk_of(&["fk", "--q", "0,0,0,-1,0,0,0"]).unwrap_err();
    assert!(format!("{e:#}").contains("outside its limits"), "{e:#}");
}

#[test]
fn ik_round_trips_fk() {
    let chain = baxter::baxter_arm(Side::Left, BaxterLengths::Paper);
    let pose = chain.fk(&[0.2, -0.3, 0.1, 1.0, 0.2, 0.6, -0.1]);
    let p = PoseOut::from(&pose);
    let args = parse(&[
        "ik",
        "--position",
        &format!(
            "{},{},{}",
            p.position_m[0], p.position_m[1], p.position_m[2]
        ),
        "--quat",
        &p.orientation_wxyz.map(|v| v.to_string()).join(","),
        "--timeout-ms",
        "2000",
    ])
    .unwrap();
    let KinCommand::Ik(a) = args.command else {
        panic!()
    };
    let r = ik(&a).unwrap();
    assert!(
        r.position_error_m <= 1e-5 && r.orientation_error_rad <= 1e-5,
        "{r:?}"
    );
    assert!(text_ik(&r).contains("left_w2"));
    let far = parse(&["ik", "--position", "5,0,0", "--timeout-ms", "20"]).unwrap();
    let KinCommand::Ik(a) = far.command else {
        panic!()
    };
    let e = ik(&a).unwrap_err();
    assert!(format!("{e:#}").contains("no IK solution"), "{e:#}");
    let bad = parse(&["ik", "--position", "1,0"]).unwrap();
    let KinCommand::Ik(a) = bad.command else {
        panic!()
    };
    assert!(format!("{:#}", ik(&a).unwrap_err()).contains("expected 3 values"));
}

#[test]
fn workspace_clouds_render_as_csv_and_ply() {
    let args = parse(&[
        "workspace",
        "--model",
        "omni",
        "--samples",
        "50",
        "--out",
        "x.ply",
    ])
    .unwrap();
    let KinCommand::Workspace(a) = args.command else {
        panic!()
    };
    assert_eq!(cloud_format(&a).unwrap(), CloudFormat::Ply);
    let (cloud, unit) = workspace_cloud(&a).unwrap();
    assert_eq!((cloud.len(), unit), (50, "mm"));
    let ply = render_cloud(&cloud, CloudFormat::Ply, unit);
    assert!(ply.starts_with("ply\n") && ply.contains("element vertex 50\n"));
    assert_eq!(ply.lines().count(), 8 + 50);
    let csv = render_cloud(&cloud, CloudFormat::Csv, "m");
    assert_eq!(csv.lines().next(), Some("x_m,y_m,z_m"));
    let args = parse(&["workspace", "--out", "cloud.txt"]).unwrap();
    let KinCommand::Workspace(a) = args.command else {
        panic!()
    };
    assert!(cloud_format(&a).is_err());
}

#[test]
fn ik_bench_reports_its_protocol() {
    let args = parse(&[
        "--json",
        "ik-bench",
        "--samples",
        "20",
        "--timeout-ms",
        "300",
    ])
    .unwrap();
    assert!(args.json);
    let KinCommand::IkBench(a) = args.command else {
        panic!()
    };
    let r = ik_bench(&a).unwrap();
    assert_eq!((r.samples, r.tolerance, r.timeout_ms), (20, 1e-5, 300.0));
    // The benchmark solves 30,000 poses of this protocol without a failure (docs/results.md,
    // "Benchmarks"); twenty of them must all succeed, the debug build's speed with the
    // 300 ms timeout included.
    assert_eq!(r.success_rate, 1.0, "{r:?}");
    let json = serde_json::to_value(&r).unwrap();
    for key in [
        "success_rate",
        "mean_ms",
        "median_ms",
        "p99_ms",
        "samples",
        "tolerance",
        "timeout_ms",
    ] {
        assert!(json.get(key).is_some(), "{key}");
    }
}
