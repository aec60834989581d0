//! The main job end to end: `teleop-lab demo` runs a real `teleop-slave` (physics simulator)
//! and a real `teleop-master` (simulated operator, experiment A) as two processes over
//! loopback zenoh, and reports a session that engaged, tracked and rendered force.
//!
//! Issue 26 (what a new user meets): the demo's output names a program on every line and
//! warns of nothing on a clean run; a child that dies stops it at once, named; a signal
//! stops it with a report; no child outlives it, however it ends.

use std::io::Read;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The labels the demo's lines start with.
const LABELS: [&str; 3] = ["slave  | ", "master | ", "demo   | "];

/// Whether `text` has a number with more decimals than any log line means (4 or more:
/// the finest figure printed is a millisecond with 3, a round trip `3.310 ms`).
fn overlong_float(text: &str) -> Option<&str> {
    let b = text.as_bytes();
    for i in 1..b.len() {
        if b[i] == b'.' && b[i - 1].is_ascii_digit() {
            let digits = b[i + 1..].iter().take_while(|c| c.is_ascii_digit()).count();
            if digits >= 4 {
                return Some(&text[i.saturating_sub(8)..(i + 1 + digits).min(text.len())]);
            }
        }
    }
    None
}

/// A line's text after its label and, for a log line, its timestamp.
fn message_of(line: &str) -> &str {
    let rest = LABELS
        .iter()
        .find_map(|l| line.strip_prefix(l))
        .unwrap_or(line);
    match rest.split_once("Z ") {
        Some((stamp, msg)) if stamp.len() == 26 && stamp.starts_with("20") => msg,
        _ => rest,
    }
}

#[test]
fn demo_runs_two_processes_and_reports_the_session() {
    let out = tempfile::tempdir().unwrap();
    let lab = teleop_lab::programs::program("teleop-lab").unwrap();
    let output = Command::new(lab)
        .args(["demo", "--seconds", "6", "--out"])
        .arg(out.path())
        // Issue 29: a new user gets a dataset from the first run.
        .arg("--export")
        .arg(out.path().join("dataset"))
        // The sibling binaries come from this `cargo test` build; no nested cargo build.
        .env_remove("CARGO")
        // The default filter is the one under test.
        .env_remove("RUST_LOG")
        .output()
        .expect("teleop-lab runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    let all = format!("{stdout}{stderr}");
    assert!(
        output.status.success(),
        "demo failed: {}\n{all}",
        output.status
    );
    assert_clean_log(&all);
    let summary: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.path().join("demo-summary.json")).expect("summary written"),
    )
    .unwrap();
    let f = |k: &str| summary[k].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "demo: engaged {:.1} s, max error {:.2} mm, RTT p50 {:.0} µs p99 {:.0} µs, max force {:.3} N",
        f("engaged_s"),
        f("max_error_m") * 1e3,
        f("rtt_p50_us"),
        f("rtt_p99_us"),
        f("max_force_n")
    );
    assert!(f("engaged_s") > 3.0, "engaged only {} s", f("engaged_s"));
    // The figures of this debug build (the release demo's are 5.1 mm and 0.9 ms, README):
    // max error 6.0-7.1 mm, RTT p50 11-18 ms (the debug slave's physics fills much of its
    // 2 ms tick, so a command waits for its echo), measured over ten runs on 2 cores shared
    // with other builds. Two runs of the ten, at a load of 10-13, gave 13 and 21 mm: the
    // error bound is 25 mm, above those (the slave's debug physics on a loaded machine
    // misses ticks), the RTT bound 30 ms, about twice the figure.
    assert!(
        f("max_error_m") <= 0.025,
        "max error {:.1} mm",
        f("max_error_m") * 1e3
    );
    assert!(
        f("rtt_p50_us") > 0.0 && f("rtt_p50_us") <= 30_000.0,
        "RTT p50 {:.0} µs",
        f("rtt_p50_us")
    );
    assert!(f("max_force_n") > 0.0, "no force was rendered");
    let info: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.path().join("dataset/meta/info.json")).expect("the dataset written"),
    )
    .unwrap();
    assert_eq!(info["codebase_version"], "v3.0");
    assert!(info["total_frames"].as_u64().unwrap() > 150, "{info}");
    assert!(stdout.contains("dataset "), "no dataset line\n{all}");
    for fig in summary["figures"].as_array().unwrap() {
        let p = std::path::Path::new(fig.as_str().unwrap());
        assert!(
            p.metadata().unwrap().len() > 5_000,
            "{} is empty",
            p.display()
        );
    }
    // Issue #26: the figures and the summary from the same data, the master's recording:
    // Fig. 9's longest arrow is the summary's largest force, and the force plotted over time
    // is the one rendered (not `K_f ·` the error panel).
    let fig9 = std::fs::read_to_string(out.path().join("fig9-force-arrows.svg")).unwrap();
    let longest = format!("force (longest = {:.2} N)", f("max_force_n"));
    assert!(fig9.contains(&longest), "Fig. 9 does not say {longest}");
    let error_and_force = std::fs::read_to_string(out.path().join("error-and-force.svg")).unwrap();
    assert!(
        error_and_force.contains("force on the stylus, as rendered (N)"),
        "the force panel is not the rendered force"
    );
    let rec = teleop_record::read_recording(&out.path().join("session.mcap")).unwrap();
    assert!(!rec.truncated);
    // The messages overheard, and the live view's 3-D and plot channels (so the recording
    // opens in Foxglove with the shipped layout).
    assert_eq!(
        rec.topics(),
        [
            "/arm/markers",
            "/arm/scene",
            "/arm/transforms",
            "/teleop/command",
            "/teleop/state",
            "/teleop/view/joints",
            "/teleop/view/log",
            "/teleop/view/metrics",
        ]
        .map(String::from)
        .to_vec()
    );
}

/// Every line names its program; nothing warns on a clean run; zenoh's source paths and
/// floats' full precision stay out of the log.
fn assert_clean_log(all: &str) {
    for line in all.lines() {
        assert!(
            LABELS.iter().any(|l| line.starts_with(l)),
            "a line without its program's name: {line:?}\n{all}"
        );
        assert!(
            !line.contains(" WARN ") && !line.contains(" ERROR "),
            "a warning on a clean run: {line}\n{all}"
        );
        assert!(
            !(line.contains(".rs:") && line.contains("zenoh")),
            "a zenoh source path: {line}"
        );
        if let Some(f) = overlong_float(message_of(line)) {
            panic!("a float at full precision ({f:?}): {line}");
        }
    }
    for seen in ["slave  | ", "master | ", "demo   | "] {
        assert!(all.contains(seen), "no line of {seen:?}\n{all}");
    }
}

fn lab_demo(args: &[&str], out: &std::path::Path) -> Command {
    let mut cmd = Command::new(teleop_lab::programs::program("teleop-lab").unwrap());
    cmd.arg("demo")
        .args(args)
        .arg("--out")
        .arg(out)
        .env_remove("CARGO")
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    cmd
}

/// The output of a running child, read on threads (so that its pipes never fill).
struct Output {
    stdout: std::thread::JoinHandle<String>,
    stderr: std::thread::JoinHandle<String>,
    seen: std::sync::Arc<std::sync::Mutex<String>>,
}

fn read_output(child: &mut Child) -> Output {
    let seen = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let reader = |mut r: Box<dyn Read + Send>, seen: std::sync::Arc<std::sync::Mutex<String>>| {
        std::thread::spawn(move || {
            let mut all = Vec::new();
            let mut buf = [0u8; 4096];
            while let Ok(n) = r.read(&mut buf) {
                if n == 0 {
                    break;
                }
                all.extend_from_slice(&buf[..n]);
                seen.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
            String::from_utf8_lossy(&all).into_owned()
        })
    };
    Output {
        stdout: reader(Box::new(child.stdout.take().unwrap()), seen.clone()),
        stderr: reader(Box::new(child.stderr.take().unwrap()), seen.clone()),
        seen,
    }
}

/// The processes whose parent is `pid` (from `/proc/*/stat`).
fn children_of(pid: u32) -> Vec<u32> {
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Some(p) = e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        // `pid (comm) state ppid …`: comm may hold spaces, so read after the last `)`.
        let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
        let ppid = after.split_whitespace().nth(1).and_then(|x| x.parse().ok());
        if ppid == Some(pid) {
            found.push(p);
        }
    }
    found
}

/// Whether `pid` runs (a zombie does not).
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        let state = s
            .rsplit_once(')')
            .map_or("", |(_, r)| r)
            .split_whitespace()
            .next();
        !matches!(state, Some("Z") | Some("X"))
    })
}

/// Fails if one of `pids` runs, killing the survivors first (a failing test leaves no
/// orphan behind either).
fn assert_none_alive(pids: &[u32], when: &str) {
    let survivors: Vec<u32> = pids.iter().copied().filter(|p| alive(*p)).collect();
    for p in &survivors {
        // SAFETY: kill(2) on one of the demo's children, still running.
        unsafe { libc::kill(*p as i32, libc::SIGKILL) };
    }
    assert!(
        survivors.is_empty(),
        "children {survivors:?} still running {when}"
    );
}

/// Waits until `cond` or `timeout`; whether it held.
fn wait_until(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    cond()
}

/// Starts a long demo (in a process group of its own, as a terminal's job) and returns it
/// once the operator is engaged, with its two children.
fn engaged_demo(out: &std::path::Path) -> (Child, Output, Vec<u32>) {
    use std::os::unix::process::CommandExt;
    // experiment-a: engaged from about 0.5 s to 10 s.
    let mut demo = lab_demo(&["--seconds", "60"], out)
        .process_group(0)
        .spawn()
        .unwrap();
    let output = read_output(&mut demo);
    let engaged = wait_until(Duration::from_secs(30), || {
        let seen = output.seen.lock().unwrap();
        seen.lines()
            .any(|l| l.starts_with("master | ") && l.ends_with("INFO engaged"))
    });
    assert!(engaged, "never engaged:\n{}", output.seen.lock().unwrap());
    let children = children_of(demo.id());
    assert_eq!(children.len(), 2, "the demo's children: {children:?}");
    (demo, output, children)
}

#[test]
fn a_slave_whose_port_is_taken_stops_the_demo_at_once_naming_the_slave_and_the_port() {
    let out = tempfile::tempdir().unwrap();
    // Another program holds the port (it listens: a TCP probe of the port would succeed).
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let started = Instant::now();
    let mut demo = lab_demo(&["--seconds", "6", "--port", &port.to_string()], out.path())
        .spawn()
        .unwrap();
    let output = read_output(&mut demo);
    let status = demo.wait().unwrap();
    let took = started.elapsed().as_secs_f64();
    let stderr = output.stderr.join().unwrap();
    assert!(!status.success(), "{stderr}");
    let error = stderr
        .lines()
        .find(|l| l.starts_with("teleop-lab: error:"))
        .unwrap_or_else(|| panic!("no error line\n{stderr}"));
    assert!(
        error.contains(&format!(
            "teleop-slave exited before it listened on tcp/127.0.0.1:{port}"
        )),
        "{error}"
    );
    // The slave's own words follow: the port it could not bind.
    assert!(stderr.contains("Address already in use"), "{stderr}");
    // Measured 0.03-0.06 s beside the other demo tests (the slave fails as it opens its
    // session), 0.27 s with two runs of them at once on 2 cores; it used to take 33.7 s.
    // 0.5 s is about twice the loaded figure.
    assert!(took < 0.5, "took {took:.2} s\n{stderr}");
    eprintln!("port taken: the demo failed after {took:.2} s");
    drop(taken);
}

#[test]
fn sigterm_stops_the_demo_with_a_report_and_leaves_no_child() {
    interrupted_demo_reports_and_leaves_no_child(libc::SIGTERM, false);
}

#[test]
fn ctrl_c_at_a_terminal_stops_the_demo_and_both_programs_without_a_warning() {
    // A terminal's Ctrl-C signals the whole job: the demo and its children at once.
    interrupted_demo_reports_and_leaves_no_child(libc::SIGINT, true);
}

/// `signal` to a running demo (to its process group when `group`): it says it was
/// interrupted, reports what was recorded, exits 128 + the signal, warns of nothing, and no
/// child of it runs on.
fn interrupted_demo_reports_and_leaves_no_child(signal: i32, group: bool) {
    let out = tempfile::tempdir().unwrap();
    let (demo, output, children) = engaged_demo(out.path());
    // A second of teleoperation to report on.
    std::thread::sleep(Duration::from_secs(1));
    let sent = Instant::now();
    let target = if group {
        -(demo.id() as i32)
    } else {
        demo.id() as i32
    };
    // SAFETY: kill(2) on our own child (or its process group, which it leads).
    assert_eq!(unsafe { libc::kill(target, signal) }, 0);
    let mut demo = demo;
    let status = demo.wait().unwrap();
    let took = sent.elapsed().as_secs_f64();
    let (stdout, stderr) = (output.stdout.join().unwrap(), output.stderr.join().unwrap());
    let all = format!("{stdout}{stderr}");
    assert_eq!(status.code(), Some(128 + signal), "{all}");
    // Stopping on request is not a fault of either program.
    for line in all.lines() {
        assert!(
            !line.contains(" WARN ") && !line.contains(" ERROR "),
            "a warning at an interruption: {line}\n{all}"
        );
    }
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("demo   | interrupted after ")),
        "{all}"
    );
    assert!(stdout.contains("s of teleoperation"), "no summary\n{all}");
    assert!(stdout.contains("figure"), "no figures\n{all}");
    assert!(out.path().join("demo-summary.json").is_file());
    assert_none_alive(&children, &format!("after the demo exited\n{all}"));
    // Measured 0.50-0.52 s beside the other demo tests (the master's and the slave's clean
    // stops, the observer's close, the figures), 1.15-1.69 s with two runs of them at once
    // on 2 cores. 2 s is above the loaded figure and well below a child's 5 s of grace,
    // which a child that hung at its stop would use up.
    assert!(took < 2.0, "stopping took {took:.2} s\n{all}");
    eprintln!("signal {signal}: the demo ended {took:.2} s after it");
}

#[test]
fn a_demo_killed_outright_takes_its_children_with_it() {
    let out = tempfile::tempdir().unwrap();
    let (mut demo, output, children) = engaged_demo(out.path());
    demo.kill().unwrap();
    demo.wait().unwrap();
    let killed = Instant::now();
    // Each child gets SIGTERM from the kernel (PR_SET_PDEATHSIG) and stops as on a signal
    // (the slave holds, then disables the arm): BOUND_S.
    const BOUND_S: f64 = 1.0;
    wait_until(Duration::from_secs_f64(BOUND_S), || {
        children.iter().all(|p| !alive(*p))
    });
    let took = killed.elapsed().as_secs_f64();
    drop(output);
    assert_none_alive(&children, &format!("{BOUND_S} s after the demo was killed"));
    eprintln!("SIGKILL: the children ended {took:.2} s after the demo");
}
