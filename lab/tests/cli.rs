//! The `teleop-lab` binary as a user meets it: its help names every subcommand, and a bad
//! argument gets an error that names the problem and the choices. (This test also makes
//! `cargo test --workspace` build the binary that the integration tests in `tests/` run.)

use std::process::Command;

fn lab(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_teleop-lab"))
        .args(args)
        .env_remove("CARGO")
        .output()
        .expect("teleop-lab runs")
}

#[test]
fn the_help_names_every_subcommand() {
    let out = lab(&["--help"]);
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    for sub in [
        "demo",
        "experiment",
        "kin",
        "bench",
        "netem",
        "figures",
        "replay",
    ] {
        assert!(help.contains(sub), "`{sub}` missing from:\n{help}");
    }
}

#[test]
fn an_unknown_experiment_is_named_with_the_known_ones() {
    let out = lab(&[
        "experiment",
        "no-such-thing",
        "--out",
        "/nonexistent/never-written",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown experiment `no-such-thing`"), "{err}");
    assert!(err.contains("a-no-feedforward"), "{err}");
}
