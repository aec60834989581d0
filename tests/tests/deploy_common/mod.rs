//! What the deployment tests share: the repository's `deploy/` folder, the external tools
//! they need (`openssl`, `zenohd`, `systemd-analyze`) and the rule for a missing one, and the
//! certificates of `deploy/certs/make-certs.sh`.
//!
//! A missing tool fails the test that needs it, naming the tool and `.ci/setup`, which
//! installs it; on a machine where that is not wanted, the environment variable
//! `TELEOP_SKIP` (a comma-separated list of tools, e.g. `TELEOP_SKIP=zenohd,chromium`, or
//! `all`) turns that failure into a loud skip (on stderr, and listed at the end of
//! `.ci/test`'s output: [`note_skip`]).

// Each test file uses a part of this module.
#![allow(dead_code)]

pub(crate) mod processes;

use std::path::{Path, PathBuf};
use std::process::Command;

/// The zenohd version the deployment is built and tested with: the project's zenoh.
pub(crate) const ZENOHD_VERSION: &str = "1.10.2";

/// The repository's root.
pub(crate) fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// `deploy/<rel>`.
pub(crate) fn deploy(rel: &str) -> PathBuf {
    repo().join("deploy").join(rel)
}

/// Whether a missing `tool` must fail its test: unless `TELEOP_SKIP` names it or `all`
/// (`systemd` also stands for `systemd-analyze`).
pub(crate) fn required(tool: &str) -> bool {
    !std::env::var("TELEOP_SKIP").is_ok_and(|list| {
        list.split(',')
            .map(str::trim)
            .any(|t| t == "all" || t == tool || (tool == "systemd-analyze" && t == "systemd"))
    })
}

/// `found`, or: a failure naming `tool` and `.ci/setup`, else (`TELEOP_SKIP` names it) a loud
/// skip (`None`).
pub(crate) fn tool_or_skip(
    tool: &str,
    found: Result<PathBuf, String>,
    test: &str,
) -> Option<PathBuf> {
    match found {
        Ok(path) => Some(path),
        Err(why) if required(tool) => {
            panic!(
                "{test}: {tool} {why}; `bash .ci/setup` installs it (or set TELEOP_SKIP={tool} \
                 to skip the tests that need it)"
            )
        }
        Err(why) => {
            note_skip(&format!(
                "{test}: {tool} {why} (TELEOP_SKIP names it; `bash .ci/setup` installs it)"
            ));
            None
        }
    }
}

/// Says loudly that the running test skips, and why: on stderr (which libtest shows only
/// with `--nocapture`) and, when `TELEOP_SKIP_LOG` names a file, as a line appended to it,
/// which `.ci/test` lists at the end of its output. The line starts with the test's name
/// (libtest names each test's thread after it).
pub(crate) fn note_skip(why: &str) {
    let thread = std::thread::current();
    let name = thread.name().unwrap_or("?");
    let line = format!("SKIPPED {name} — {why}");
    eprintln!("{line}");
    if let Some(path) = std::env::var_os("TELEOP_SKIP_LOG") {
        use std::io::Write as _;
        // One short write to a file opened for appending: whole lines, whichever test
        // binaries write at once.
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
        {
            let _ = f.write_all(format!("{line}\n").as_bytes());
        }
    }
}

/// The first executable `name` on `PATH`, then in `extra` folders.
pub(crate) fn which(name: &str, extra: &[PathBuf]) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(extra.iter().cloned())
        .map(|dir| dir.join(name))
        .find(|p| {
            use std::os::unix::fs::PermissionsExt;
            p.metadata()
                .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        })
}

/// `openssl`, or a skip/failure per [`tool_or_skip`].
pub(crate) fn openssl(test: &str) -> Option<PathBuf> {
    tool_or_skip(
        "openssl",
        which("openssl", &[]).ok_or_else(|| "is not on PATH".to_owned()),
        test,
    )
}

/// `systemd-analyze`, or a skip/failure per [`tool_or_skip`].
pub(crate) fn systemd_analyze(test: &str) -> Option<PathBuf> {
    tool_or_skip(
        "systemd-analyze",
        which("systemd-analyze", &[]).ok_or_else(|| "is not on PATH".to_owned()),
        test,
    )
}

/// `zenohd` of [`ZENOHD_VERSION`] (`TELEOP_ZENOHD`, else `PATH`, else cargo's bin folder), or
/// a skip/failure per [`tool_or_skip`].
pub(crate) fn zenohd(test: &str) -> Option<PathBuf> {
    tool_or_skip("zenohd", find_zenohd(), test)
}

fn find_zenohd() -> Result<PathBuf, String> {
    let path = match std::env::var_os("TELEOP_ZENOHD") {
        Some(p) => PathBuf::from(p),
        None => {
            let mut extra = Vec::new();
            if let Some(home) = std::env::var_os("CARGO_HOME") {
                extra.push(PathBuf::from(home).join("bin"));
            }
            if let Some(home) = std::env::var_os("HOME") {
                extra.push(PathBuf::from(home).join(".cargo/bin"));
            }
            which("zenohd", &extra).ok_or("is not on PATH nor in cargo's bin folder")?
        }
    };
    let out = Command::new(&path)
        .arg("--version")
        .output()
        .map_err(|e| format!("at {} does not run ({e})", path.display()))?;
    let version = String::from_utf8_lossy(&out.stdout).into_owned();
    if !version
        .split_whitespace()
        .any(|w| w.trim_start_matches('v') == ZENOHD_VERSION)
    {
        return Err(format!(
            "at {} is not version {ZENOHD_VERSION} (it says {:?}); cargo install zenohd \
             --version {ZENOHD_VERSION} --locked",
            path.display(),
            version.trim()
        ));
    }
    Ok(path)
}

/// Runs `deploy/certs/make-certs.sh` with `args`; returns (exit code, stdout, stderr).
pub(crate) fn run_make_certs(args: &[&str]) -> (i32, String, String) {
    let out = Command::new("bash")
        .arg(deploy("certs/make-certs.sh"))
        .args(args)
        .output()
        .expect("bash runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs `deploy/certs/make-certs.sh --out DIR args…`, which must succeed.
pub(crate) fn make_certs(dir: &Path, args: &[&str]) {
    let dir = dir.to_str().expect("a UTF-8 temporary path");
    let mut all = vec!["--out", dir];
    all.extend_from_slice(args);
    let (code, stdout, stderr) = run_make_certs(&all);
    assert_eq!(code, 0, "make-certs.sh {all:?} failed:\n{stdout}\n{stderr}");
}

/// `text` with every `from` replaced by `to`; `from` must occur.
pub(crate) fn replace(text: &str, from: &str, to: &str) -> String {
    assert!(
        text.contains(from),
        "`{from}` is not in the shipped file any more; update the test's rewriting"
    );
    text.replace(from, to)
}
