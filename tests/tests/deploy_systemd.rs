//! The systemd units of `deploy/systemd/` are valid and hardened:
//!
//! - `systemd-analyze verify` reports nothing about them. The units start binaries under
//!   /usr/local/bin, which a test machine does not have and which verify checks; the test
//!   verifies a copy in which only those paths point at binaries that exist (the workspace's
//!   own build when there is one), and fails on any line verify prints about a unit. That the
//!   check notices a mistake is itself checked, on a copy with an unknown directive;
//! - `systemd-analyze security --offline` rates each unit's exposure at most 2.0 ("OK");
//! - each unit names the hardening directives the deployment guide promises, a state
//!   directory that is also its working directory, absolute paths only, and the slave gets
//!   `--state-dir` pointing at its state directory; every option the slave's unit passes is
//!   one `teleop-slave run --help` lists (when the binary is built).
//!
//! Needs `systemd-analyze` (Debian's `systemd` package; see `deploy_common`).

mod deploy_common;

use std::path::{Path, PathBuf};
use std::process::Command;

use deploy_common::{deploy, systemd_analyze, which};

fn units() -> Vec<PathBuf> {
    let mut units: Vec<PathBuf> = std::fs::read_dir(deploy("systemd"))
        .expect("deploy/systemd exists")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "service"))
        .collect();
    units.sort();
    assert!(
        units.len() >= 2,
        "the slave's and the router's units: {units:?}"
    );
    units
}

/// The built workspace binary `name`, if any (next to this test's folder).
fn built(name: &str) -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let dir = exe.parent()?.parent()?;
    let p = dir.join(name);
    p.is_file().then_some(p)
}

/// An existing executable to stand in for `/usr/local/bin/<name>`.
fn stand_in(name: &str) -> PathBuf {
    built(name)
        .or_else(|| which(name, &[]))
        .or_else(|| which("true", &[]))
        .expect("some executable")
}

/// A copy of `unit` in `dir` in which `/usr/local/bin/X` is an existing executable.
fn copy_for_verify(unit: &Path, dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(unit).unwrap();
    let mut out = String::new();
    for line in text.lines() {
        let mut line = line.to_owned();
        if line.starts_with("Exec") {
            while let Some(start) = line.find("/usr/local/bin/") {
                let rest = &line[start + "/usr/local/bin/".len()..];
                let name: String = rest.chars().take_while(|c| !c.is_whitespace()).collect();
                let path = stand_in(&name);
                line.replace_range(
                    start..start + "/usr/local/bin/".len() + name.len(),
                    path.to_str().unwrap(),
                );
            }
        }
        out.push_str(&line);
        out.push('\n');
    }
    let copy = dir.join(unit.file_name().unwrap());
    std::fs::write(&copy, out).unwrap();
    copy
}

/// What `systemd-analyze verify` says about `unit`: its exit status and every line it
/// printed that names the unit.
fn verify(tool: &Path, unit: &Path) -> (bool, Vec<String>) {
    let out = Command::new(tool)
        .arg("verify")
        .arg(unit)
        .env("SYSTEMD_LOG_LEVEL", "info")
        .output()
        .unwrap();
    let name = unit.file_name().unwrap().to_string_lossy().into_owned();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let about: Vec<String> = text
        .lines()
        .filter(|l| l.contains(&name) || l.contains(&*unit.to_string_lossy()))
        .map(str::to_owned)
        .collect();
    if !text.trim().is_empty() {
        eprintln!("systemd-analyze verify {}:\n{text}", unit.display());
    }
    (out.status.success(), about)
}

#[test]
fn systemd_analyze_verify_reports_nothing_about_the_units() {
    let Some(tool) = systemd_analyze("systemd_analyze_verify_reports_nothing") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    for unit in units() {
        let copy = copy_for_verify(&unit, tmp.path());
        let (ok, about) = verify(&tool, &copy);
        assert!(ok, "systemd-analyze verify failed on {}", unit.display());
        assert!(
            about.is_empty(),
            "systemd-analyze verify warns about {}:\n{}",
            unit.display(),
            about.join("\n")
        );
    }

    // The check notices a mistake: verify only warns (exit 0) about an unknown directive.
    let bad = tmp.path().join("bad");
    std::fs::create_dir(&bad).unwrap();
    let copy = copy_for_verify(&units()[0], &bad);
    let text = std::fs::read_to_string(&copy)
        .unwrap()
        .replace("[Service]\n", "[Service]\nProtectKernelTunabels=true\n");
    std::fs::write(&copy, text).unwrap();
    let (_, about) = verify(&tool, &copy);
    assert!(
        about.iter().any(|l| l.contains("ProtectKernelTunabels")),
        "a misspelt directive went unnoticed: {about:?}"
    );
}

#[test]
fn systemd_analyze_security_rates_the_units_ok() {
    let Some(tool) = systemd_analyze("systemd_analyze_security_rates_the_units_ok") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    for unit in units() {
        let copy = copy_for_verify(&unit, tmp.path());
        let out = Command::new(&tool)
            .args(["security", "--offline=true", "--no-pager"])
            .arg(&copy)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        let line = text
            .lines()
            .find(|l| l.contains("Overall exposure level"))
            .unwrap_or_else(|| {
                panic!(
                    "no exposure level for {}: {text}{}",
                    unit.display(),
                    String::from_utf8_lossy(&out.stderr)
                )
            });
        let level: f64 = line
            .rsplit(':')
            .next()
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("cannot read {line:?}"));
        eprintln!("{}: {line}", unit.display());
        assert!(
            level <= 2.0,
            "{} is exposed at {level} (at most 2.0):\n{text}",
            unit.display()
        );
    }
}

/// The values of `key=` in the unit (every occurrence).
fn values<'t>(text: &'t str, key: &str) -> Vec<&'t str> {
    text.lines()
        .filter_map(|l| l.strip_prefix(key)?.strip_prefix('='))
        .collect()
}

#[test]
fn the_units_are_hardened_and_use_absolute_paths_and_a_state_directory() {
    for unit in units() {
        let file = unit.display().to_string();
        let text = std::fs::read_to_string(&unit).unwrap();
        for (key, want) in [
            ("CapabilityBoundingSet", ""),
            ("NoNewPrivileges", "true"),
            ("PrivateTmp", "true"),
            ("ProtectSystem", "strict"),
            ("ProtectHome", "true"),
            ("ProtectKernelTunables", "true"),
            ("ProtectKernelModules", "true"),
            ("ProtectKernelLogs", "true"),
            ("SystemCallFilter", "@system-service"),
        ] {
            assert!(
                values(&text, key).contains(&want),
                "{file}: needs {key}={want}"
            );
        }
        let families = values(&text, "RestrictAddressFamilies");
        assert_eq!(families.len(), 1, "{file}: RestrictAddressFamilies once");
        for f in families[0].split_whitespace() {
            assert!(
                ["AF_INET", "AF_INET6", "AF_UNIX", "AF_NETLINK"].contains(&f),
                "{file}: address family {f} is not needed"
            );
        }
        let user = values(&text, "User");
        assert!(
            user.len() == 1 && user[0] != "root",
            "{file}: runs as its own user"
        );
        let state = values(&text, "StateDirectory");
        assert_eq!(state.len(), 1, "{file}: one StateDirectory");
        let state_path = format!("/var/lib/{}", state[0]);
        assert_eq!(
            values(&text, "WorkingDirectory"),
            [state_path.as_str()],
            "{file}: works in its state directory"
        );
        for exec in ["ExecStartPre", "ExecStart"] {
            for line in values(&text, exec) {
                for arg in line.split_whitespace() {
                    if arg.contains('/') {
                        assert!(
                            arg.starts_with('/'),
                            "{file}: {exec} uses a relative path {arg}"
                        );
                    }
                }
            }
        }
        if unit.file_name().unwrap() == "teleop-slave.service" {
            let start = values(&text, "ExecStart");
            assert_eq!(start.len(), 1);
            assert!(
                start[0].contains(&format!("--state-dir {state_path}")),
                "{file}: the slave keeps its state in its StateDirectory: {}",
                start[0]
            );
            assert!(
                values(&text, "RestrictRealtime") == ["false"],
                "{file}: --realtime needs SCHED_FIFO"
            );
            check_options_exist(&file, start[0]);
        }
    }
}

/// Every `--option` of the slave's ExecStart is one `teleop-slave run --help` lists.
fn check_options_exist(file: &str, exec: &str) {
    // The real program, built and fresh (`cargo test --workspace` builds it): a unit whose
    // options were never compared with the program is not checked.
    let bin = teleop_lab::programs::program("teleop-slave")
        .unwrap_or_else(|e| panic!("cannot compare the options in {file}: {e}"));
    let out = Command::new(&bin).args(["run", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    for opt in exec.split_whitespace().filter(|a| a.starts_with("--")) {
        let listed = help
            .split(|c: char| c.is_whitespace() || c == ',' || c == '=')
            .any(|w| w == opt);
        assert!(
            listed,
            "{file}: teleop-slave run has no option {opt}:\n{help}"
        );
    }
}
