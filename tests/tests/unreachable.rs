//! A master that cannot reach its slave says why, and exits within a second of its
//! `--connect-timeout` (issue 26, part 3): nothing listening (TCP and QUIC), a host name that
//! does not resolve, a certificate file that is not there, and a slave of another arm.
//!
//! Each case runs the real `teleop-master` and asserts its exit code, the cause in its error
//! and how long it took. The timeout is 2 s; the master exits 0.25–0.35 s after it (process
//! start, the diagnosis's probes, the session's close), so the bound of timeout + 1 s is the
//! issue's promise and about twice what it takes beyond the timeout.

use std::process::Command;
use std::time::Instant;

use teleop_lab::programs::{free_tcp_port, free_udp_port, program, spawn_slave};

const TIMEOUT_S: f64 = 2.0;

/// Runs `teleop-master run --quiet --connect-timeout 2 ARGS…`: exit code, stderr, seconds.
fn master(args: &[&str]) -> (Option<i32>, String, f64) {
    master_with_log(args, None)
}

/// [`master`] with `RUST_LOG` set to `rust_log` (unset: the programs' default filter).
fn master_with_log(args: &[&str], rust_log: Option<&str>) -> (Option<i32>, String, f64) {
    let started = Instant::now();
    let mut cmd = Command::new(program("teleop-master").unwrap());
    match rust_log {
        Some(filter) => cmd.env("RUST_LOG", filter),
        None => cmd.env_remove("RUST_LOG"),
    };
    let out = cmd
        .args(["run", "--quiet", "--connect-timeout"])
        .arg(TIMEOUT_S.to_string())
        .args(args)
        .output()
        .expect("teleop-master runs");
    let took = started.elapsed().as_secs_f64();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        took,
    )
}

/// The master's last line (its error).
fn last_line(stderr: &str) -> &str {
    stderr.lines().last().unwrap_or("")
}

fn assert_gave_up_in_time(code: Option<i32>, stderr: &str, took_s: f64, cause: &str) {
    let error = last_line(stderr);
    eprintln!("{cause}: exited after {took_s:.2} s");
    assert_eq!(code, Some(5), "exit code\n{stderr}");
    assert!(
        error.contains(&format!(
            "no slave answered the handshake within {TIMEOUT_S} s"
        )),
        "{error}"
    );
    assert!(error.contains(cause), "{cause:?} not in: {error}");
    assert!(
        took_s < TIMEOUT_S + 1.0,
        "exited {took_s:.2} s after its start, timeout {TIMEOUT_S} s\n{stderr}"
    );
}

#[test]
fn nothing_listening_on_a_tcp_port_is_a_refused_connection() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let (code, stderr, took) = master(&["--connect", &endpoint]);
    assert_gave_up_in_time(
        code,
        &stderr,
        took,
        &format!("{endpoint}: connection refused"),
    );
    // The cause is also logged at info while the master waits (the slave may be starting).
    assert!(
        stderr
            .lines()
            .any(|l| l.contains(" INFO ") && l.contains("connection refused")),
        "{stderr}"
    );
    // zenoh warned here that its scouting delay had elapsed (a peer whose slave is not up
    // yet): noise by default, since the master says what is wrong itself.
    assert!(
        !stderr.contains(" WARN "),
        "a warning from the default filter:\n{stderr}"
    );
}

#[test]
fn rust_log_still_shows_zenohs_own_view() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let (_, stderr, _) = master_with_log(&["--connect", &endpoint], Some("info,zenoh=warn"));
    assert!(
        stderr.contains("WARN Scouting delay elapsed"),
        "RUST_LOG did not replace the default filter:\n{stderr}"
    );
}

#[test]
fn nothing_listening_on_a_quic_port_is_refused_and_the_exit_does_not_wait_for_quic() {
    // zenoh's QUIC connection attempt lasts 10 s and its close waits for it: the master
    // must not (it exited 10 s after its start before).
    let endpoint = format!("quic/127.0.0.1:{}", free_udp_port().unwrap());
    let (code, stderr, took) = master(&["--connect", &endpoint]);
    assert_gave_up_in_time(
        code,
        &stderr,
        took,
        &format!("{endpoint}: connection refused"),
    );
}

#[test]
fn a_host_name_that_does_not_resolve_is_named() {
    // `.invalid` never resolves (RFC 2606).
    let endpoint = "tcp/no-such-host.invalid:7447";
    let (code, stderr, took) = master(&["--connect", endpoint]);
    assert_gave_up_in_time(
        code,
        &stderr,
        took,
        &format!("{endpoint}: name not resolved"),
    );
}

#[test]
fn a_missing_certificate_file_is_an_error_at_once_naming_the_key_and_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let ca = dir.path().join("ca.pem");
    std::fs::write(&ca, "a CA").unwrap();
    let key = dir.path().join("master-key.pem");
    let config = dir.path().join("master.json5");
    std::fs::write(
        &config,
        format!(
            r#"{{ mode: "peer",
                 connect: {{ endpoints: ["quic/127.0.0.1:{}"] }},
                 scouting: {{ multicast: {{ enabled: false }} }},
                 transport: {{ link: {{ tls: {{ root_ca_certificate: "{}", enable_mtls: true,
                   connect_private_key: "{}", connect_certificate: "{}" }} }} }} }}"#,
            free_udp_port().unwrap(),
            ca.display(),
            key.display(),
            ca.display(),
        ),
    )
    .unwrap();
    let (code, stderr, took) = master(&["--zenoh-config", config.to_str().unwrap()]);
    let error = last_line(&stderr);
    assert_eq!(code, Some(3), "{stderr}");
    assert!(
        error.contains(&format!(
            "transport/link/tls/connect_private_key names {}",
            key.display()
        )) && error.contains("No such file or directory"),
        "{error}"
    );
    // Measured 0.04 s: nothing is waited for.
    assert!(took < 1.0, "took {took:.2} s\n{stderr}");
}

#[test]
fn a_slave_of_another_arm_or_robot_is_listed() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port().unwrap());
    let _slave = spawn_slave(&endpoint, "sim", &["--side", "right"]).unwrap();
    let (code, stderr, took) = master(&["--connect", &endpoint]);
    assert_gave_up_in_time(
        code,
        &stderr,
        took,
        "no slave for baxter/left (protocol v6) on the network; slaves seen: baxter/right (protocol v6)",
    );
    // The right arm, of a robot named otherwise in the master's configuration.
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("master.toml");
    std::fs::write(&config, "[link]\nrobot = \"rethink\"\narm = \"right\"\n").unwrap();
    let (code, stderr, took) =
        master(&["--connect", &endpoint, "--config", config.to_str().unwrap()]);
    assert_gave_up_in_time(
        code,
        &stderr,
        took,
        "no slave for rethink/right (protocol v6) on the network; slaves seen: baxter/right (protocol v6)",
    );
}
