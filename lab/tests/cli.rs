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

/// The help's words, with the wrapping of its lines undone.
fn help_words(args: &[&str]) -> String {
    let out = lab(args);
    assert!(out.status.success(), "{args:?} failed");
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

#[test]
fn the_help_names_every_experiment_and_every_benchmark() {
    let top = help_words(&["--help"]);
    let experiment = help_words(&["experiment", "--help"]);
    for name in teleop_lab::experiments::EXPERIMENTS {
        assert!(top.contains(name), "`{name}` missing from:\n{top}");
        assert!(
            experiment.contains(name),
            "`{name}` missing from:\n{experiment}"
        );
    }
    let bench = help_words(&["bench", "--help"]);
    for sub in ["link", "wan"] {
        assert!(
            top.contains(&format!("bench {sub}")),
            "`bench {sub}` missing from:\n{top}"
        );
        assert!(bench.contains(sub), "`{sub}` missing from:\n{bench}");
    }
}
