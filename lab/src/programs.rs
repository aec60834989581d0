//! Running the real programs as child processes: finding their executables, choosing free
//! loopback ports, and making sure no child outlives the test or the demo that started it.
//!
//! A program that shows its children's output (the demo) starts them labelled
//! ([`ChildGuard::spawn_labelled`]): every line they write carries their name, since the
//! slave's and the master's logs interleave and read alike, and their last lines of stderr
//! are kept so that a child that dies is named with its own words. Such a child also gets
//! SIGTERM when the process that started it dies, even by SIGKILL (Linux's
//! `PR_SET_PDEATHSIG`): a demo killed any way leaves no slave running.

use anyhow::{bail, Context};
use std::collections::VecDeque;
use std::io::{BufRead, Write};
use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Where the workspace's executables are: next to the running one (a binary in
/// `target/<profile>/`, a test in `target/<profile>/deps/`).
pub fn target_dir() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate the running executable")?;
    let mut dir = exe
        .parent()
        .context("the running executable has no folder")?
        .to_path_buf();
    if dir.file_name().is_some_and(|n| n == "deps") {
        dir.pop();
    }
    Ok(dir)
}

/// The path of the workspace executable `name` (e.g. `teleop-slave`), which must exist and
/// be newer than every source file it is built from (see [`check_fresh`]): a test run on its
/// own (`cargo test -p teleop-tests --test faults`) does not rebuild the programs it starts,
/// and must not test old ones.
pub fn program(name: &str) -> anyhow::Result<PathBuf> {
    let path = target_dir()?.join(name);
    if !path.is_file() {
        bail!(
            "{} not found; build it first (cargo build -p {name}, or --release for the demo)",
            path.display()
        );
    }
    check_fresh(name, &path)?;
    Ok(path)
}

/// A `teleop-slave run --arm ARM --listen ENDPOINT EXTRA…` with its output discarded, once it
/// accepts connections (within 20 s) on the TCP `endpoint` (`tcp/127.0.0.1:PORT`).
pub fn spawn_slave(endpoint: &str, arm: &str, extra: &[&str]) -> anyhow::Result<ChildGuard> {
    spawn_slave_with_env(endpoint, arm, extra, &[])
}

/// [`spawn_slave`] with `env` added to the slave's environment (e.g. the allocator's
/// settings for a test that reads the slave's memory).
pub fn spawn_slave_with_env(
    endpoint: &str,
    arm: &str,
    extra: &[&str],
    env: &[(&str, &str)],
) -> anyhow::Result<ChildGuard> {
    let slave = ChildGuard::spawn(
        "teleop-slave",
        Command::new(program("teleop-slave")?)
            .args(["run", "--arm", arm, "--listen", endpoint])
            .args(extra)
            .envs(env.iter().copied())
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null()),
    )?;
    let port: u16 = endpoint
        .rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .with_context(|| format!("no port in the endpoint {endpoint:?}"))?;
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        if Instant::now() > deadline {
            bail!("the slave never listened on {endpoint}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(slave)
}

/// The workspace folders a program is built from.
fn sources_of(name: &str) -> &'static [&'static str] {
    match name {
        "teleop-slave" => &["slave", "protocol", "kinematics", "record"],
        "teleop-master" => &["master", "protocol", "kinematics", "record"],
        "teleop-lab" => &["lab", "master", "slave", "protocol", "kinematics", "record"],
        _ => &[],
    }
}

fn newest_source(dir: &Path, newest: &mut Option<(std::time::SystemTime, PathBuf)>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        // Unit-test modules in their own files are not part of the program: a change there
        // does not rebuild it, so it must not count either.
        if p.file_name()
            .is_some_and(|n| n == "tests" || n == "tests.rs")
        {
            continue;
        }
        if p.is_dir() {
            newest_source(&p, newest);
        } else if p.extension().is_some_and(|x| x == "rs")
            || p.file_name().is_some_and(|n| n == "Cargo.toml")
        {
            if let Ok(t) = e.metadata().and_then(|m| m.modified()) {
                if newest.as_ref().is_none_or(|(n, _)| t > *n) {
                    *newest = Some((t, p));
                }
            }
        }
    }
}

/// Fails when a source file of `name` (in this workspace, when it is there) is newer than
/// the executable at `path`, naming the file and the command that rebuilds it.
pub fn check_fresh(name: &str, path: &Path) -> anyhow::Result<()> {
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut newest = None;
    for crate_dir in sources_of(name) {
        let dir = workspace.join(crate_dir);
        newest_source(&dir.join("src"), &mut newest);
        newest_source(&dir.join("Cargo.toml"), &mut newest);
        if let Ok(t) = std::fs::metadata(dir.join("Cargo.toml")).and_then(|m| m.modified()) {
            if newest.as_ref().is_none_or(|(n, _)| t > *n) {
                newest = Some((t, dir.join("Cargo.toml")));
            }
        }
    }
    let built = std::fs::metadata(path)
        .and_then(|m| m.modified())
        .with_context(|| format!("cannot read the time of {}", path.display()))?;
    if let Some((t, source)) = newest {
        if t > built {
            bail!(
                "{} is older than {} (changed since it was built): rebuild it first \
                 (cargo build -p {name}; `cargo test --workspace` builds every program)",
                path.display(),
                source.display()
            );
        }
    }
    Ok(())
}

/// The variables `cargo run` sets for the program it runs, besides `CARGO_PKG_*` and `CARGO`.
const RUN_VARIABLES: [&str; 5] = [
    "CARGO_MANIFEST_DIR",
    "CARGO_MANIFEST_PATH",
    "CARGO_CRATE_NAME",
    "CARGO_BIN_NAME",
    "CARGO_PRIMARY_PACKAGE",
];

/// When run through `cargo run`, builds `packages` in the same profile so that their binaries
/// sit next to this one and are up to date; outside cargo, does nothing.
pub fn build_siblings(packages: &[&str], release: bool) -> anyhow::Result<()> {
    let Some(cargo) = std::env::var_os("CARGO") else {
        return Ok(());
    };
    let mut cmd = Command::new(cargo);
    cmd.arg("build");
    // `cargo run` gives this process its package's variables (CARGO_MANIFEST_DIR,
    // CARGO_PKG_NAME, ...). Build scripts that read them (ring's reads CARGO_MANIFEST_DIR,
    // and cargo tracks it) would see a change and rebuild ring, rustls, quinn and zenoh, and
    // the next `cargo run` would rebuild them back: the nested build gets the environment
    // the user's shell had.
    for (key, _) in std::env::vars_os() {
        if let Some(k) = key.to_str() {
            if RUN_VARIABLES.contains(&k) || k.starts_with("CARGO_PKG_") {
                cmd.env_remove(k);
            }
        }
    }
    if release {
        cmd.arg("--release");
    }
    // Always with this package: cargo resolves features over the packages it is asked to
    // build, so building the siblings alone would pick other feature sets, rebuild half the
    // dependency tree, and make the next `cargo run` of this binary rebuild it back.
    cmd.args(["-p", env!("CARGO_PKG_NAME")]);
    for p in packages {
        cmd.args(["-p", p]);
    }
    eprintln!(
        "building {} ({})",
        packages.join(", "),
        if release { "release" } else { "debug" }
    );
    let status = cmd.status().context("cannot run cargo build")?;
    if !status.success() {
        bail!("cargo build of {packages:?} failed ({status})");
    }
    Ok(())
}

/// A free TCP port on 127.0.0.1 (the OS picks it; it is released before returning, so a
/// program started right after can bind it).
pub fn free_tcp_port() -> anyhow::Result<u16> {
    let l = TcpListener::bind("127.0.0.1:0").context("cannot bind a loopback TCP port")?;
    Ok(l.local_addr()?.port())
}

/// A free UDP port on 127.0.0.1.
pub fn free_udp_port() -> anyhow::Result<u16> {
    let s = UdpSocket::bind("127.0.0.1:0").context("cannot bind a loopback UDP port")?;
    Ok(s.local_addr()?.port())
}

/// A child process that is killed (SIGKILL) if still running when dropped.
#[derive(Debug)]
pub struct ChildGuard {
    name: String,
    child: Option<Child>,
    /// The last lines of a labelled child's stderr.
    tail: Arc<Mutex<VecDeque<String>>>,
    /// The threads copying a labelled child's output.
    pumps: Vec<std::thread::JoinHandle<()>>,
}

/// How many lines of a labelled child's stderr are kept for its error.
pub const TAIL_LINES: usize = 8;

/// Copies `from` line by line to `to`, each line after `label | `; keeps the last
/// [`TAIL_LINES`] in `tail` when given.
fn pump(
    from: impl std::io::Read + Send + 'static,
    label: String,
    to_stderr: bool,
    tail: Option<Arc<Mutex<VecDeque<String>>>>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name(format!("{}-output", label.trim()))
        .spawn(move || {
            let reader = std::io::BufReader::new(from);
            for line in reader.split(b'\n') {
                let Ok(line) = line else { break };
                let line = String::from_utf8_lossy(&line);
                let line = line.trim_end_matches('\r');
                let text = format!("{label} | {line}\n");
                // One write per line, so that the children's lines never interleave.
                let _ = if to_stderr {
                    std::io::stderr().lock().write_all(text.as_bytes())
                } else {
                    std::io::stdout().lock().write_all(text.as_bytes())
                };
                if let Some(tail) = &tail {
                    let mut t = tail.lock().unwrap_or_else(|p| p.into_inner());
                    if t.len() == TAIL_LINES {
                        t.pop_front();
                    }
                    t.push_back(line.to_owned());
                }
            }
        })
}

/// Makes the child get SIGTERM when this process's spawning thread dies (Linux); a child
/// whose parent died before the request took effect stops at once.
#[cfg(target_os = "linux")]
fn die_with_parent(cmd: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: getpid is async-signal-safe, and so are prctl, getppid and raise, which are
    // all the closure calls between fork and exec.
    let parent = unsafe { libc::getpid() };
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != parent {
                libc::raise(libc::SIGTERM);
            }
            Ok(())
        });
    }
}

#[cfg(not(target_os = "linux"))]
fn die_with_parent(_cmd: &mut Command) {}

impl ChildGuard {
    /// Spawns `cmd`, naming it `name` in errors.
    pub fn spawn(name: &str, cmd: &mut Command) -> anyhow::Result<Self> {
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start {name} ({cmd:?})"))?;
        Ok(Self {
            name: name.to_owned(),
            child: Some(child),
            tail: Arc::default(),
            pumps: Vec::new(),
        })
    }

    /// Spawns `cmd` labelled: its stdout and stderr go to this process's, each line after
    /// `label | `, its last stderr lines are kept ([`ChildGuard::last_stderr`]), and it gets
    /// SIGTERM if this thread dies first (Linux). Spawn from a thread that lives as long as
    /// the child should.
    pub fn spawn_labelled(name: &str, label: &str, cmd: &mut Command) -> anyhow::Result<Self> {
        die_with_parent(cmd);
        cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
        let mut guard = Self::spawn(name, cmd)?;
        let child = guard.child_mut();
        let (stdout, stderr) = (child.stdout.take(), child.stderr.take());
        if let Some(out) = stdout {
            guard.pumps.push(pump(out, label.to_owned(), false, None)?);
        }
        if let Some(err) = stderr {
            let tail = Some(Arc::clone(&guard.tail));
            guard.pumps.push(pump(err, label.to_owned(), true, tail)?);
        }
        Ok(guard)
    }

    /// The name it was started under (`teleop-slave`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The last lines a labelled child wrote to stderr, once its output is copied (at most
    /// a second after it exited).
    pub fn last_stderr(&mut self) -> Vec<String> {
        let deadline = Instant::now() + Duration::from_secs(1);
        while self.pumps.iter().any(|p| !p.is_finished()) && Instant::now() < deadline {
            if self.running() {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let tail = self.tail.lock().unwrap_or_else(|p| p.into_inner());
        tail.iter().cloned().collect()
    }

    /// The process id.
    pub fn id(&self) -> u32 {
        self.child.as_ref().map_or(0, |c| c.id())
    }

    /// The child, for its pipes.
    pub fn child_mut(&mut self) -> &mut Child {
        self.child.as_mut().expect("child present until waited")
    }

    /// Sends a signal (e.g. `libc::SIGINT`, `libc::SIGKILL`).
    pub fn signal(&self, signal: i32) -> anyhow::Result<()> {
        let pid = i32::try_from(self.id()).context("pid out of range")?;
        // SAFETY: kill(2) has no memory effects; the pid is our own child's.
        let rc = unsafe { libc::kill(pid, signal) };
        if rc != 0 {
            bail!(
                "cannot signal {} (pid {pid}): {}",
                self.name,
                std::io::Error::last_os_error()
            );
        }
        Ok(())
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.as_mut().map(|c| c.try_wait()), Some(Ok(None)))
    }

    /// Waits up to `timeout` for it to exit by itself.
    pub fn wait_timeout(&mut self, timeout: Duration) -> anyhow::Result<Option<ExitStatus>> {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut().context("already waited")?;
        loop {
            if let Some(status) = child.try_wait()? {
                return Ok(Some(status));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGINT, then waits up to `grace` for a clean exit, then SIGKILL. Returns the status of
    /// the clean exit, or an error naming the process if it had to be killed.
    pub fn stop(&mut self, grace: Duration) -> anyhow::Result<ExitStatus> {
        if let Some(status) = self.wait_timeout(Duration::ZERO)? {
            return Ok(status);
        }
        self.signal(libc::SIGINT)?;
        match self.wait_timeout(grace)? {
            Some(status) => Ok(status),
            None => {
                let _ = self.signal(libc::SIGKILL);
                let _ = self.child.as_mut().map(|c| c.wait());
                bail!("{} did not exit within {grace:?} of SIGINT", self.name)
            }
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(child) = self.child.as_mut() {
            if matches!(child.try_wait(), Ok(None)) {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        // Its last lines reach the terminal before whatever the owner prints next.
        let deadline = Instant::now() + Duration::from_millis(500);
        for p in std::mem::take(&mut self.pumps) {
            while !p.is_finished() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(2));
            }
            if p.is_finished() {
                let _ = p.join();
            }
        }
    }
}

/// Whether process `pid` has a TCP socket listening on `port` (Linux: its descriptors
/// against `/proc/net/tcp{,6}`), so that a port some other program holds is not taken for
/// the child's. Elsewhere: whether anything accepts a connection there.
pub fn listens_on(pid: u32, port: u16) -> bool {
    if !cfg!(target_os = "linux") {
        return std::net::TcpStream::connect(("127.0.0.1", port)).is_ok();
    }
    let mut inodes = Vec::new();
    for table in ["/proc/net/tcp", "/proc/net/tcp6"] {
        let Ok(text) = std::fs::read_to_string(table) else {
            continue;
        };
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            // local_address is `ADDR:PORT` in hex, st `0A` is LISTEN, inode the 10th field.
            let (Some(local), Some(state), Some(inode)) = (f.get(1), f.get(3), f.get(9)) else {
                continue;
            };
            let listening_port = local
                .rsplit(':')
                .next()
                .and_then(|p| u16::from_str_radix(p, 16).ok());
            if *state == "0A" && listening_port == Some(port) {
                inodes.push(format!("socket:[{inode}]"));
            }
        }
    }
    if inodes.is_empty() {
        return false;
    }
    let Ok(fds) = std::fs::read_dir(format!("/proc/{pid}/fd")) else {
        return false;
    };
    fds.flatten().any(|fd| {
        std::fs::read_link(fd.path())
            .is_ok_and(|target| inodes.iter().any(|i| target.as_os_str() == i.as_str()))
    })
}

/// Makes `dir` (and parents) and returns it.
pub fn ensure_dir(dir: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir.to_path_buf())
}

#[cfg(test)]
mod freshness_tests {
    use super::*;

    #[test]
    fn a_program_older_than_its_sources_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let fake = dir.path().join("teleop-slave");
        let f = std::fs::File::create(&fake).unwrap();
        // Built "in 1970": every source file of the slave is newer.
        f.set_modified(std::time::UNIX_EPOCH + Duration::from_secs(1))
            .unwrap();
        let err = check_fresh("teleop-slave", &fake).unwrap_err().to_string();
        assert!(err.contains("is older than"), "{err}");
        assert!(err.contains("cargo build -p teleop-slave"), "{err}");
        // Built just now: fresh.
        f.set_modified(std::time::SystemTime::now() + Duration::from_secs(60))
            .unwrap();
        check_fresh("teleop-slave", &fake).unwrap();
    }
}
