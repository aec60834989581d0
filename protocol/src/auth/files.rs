//! The key files: an identity's secret, public key lines, and the master's known robots.
//!
//! Why text files of one line each: an operator copies a public key from one machine's
//! terminal into the other's configuration (as with `authorized_keys` and `known_hosts`),
//! and a mistake should be an error naming the file, the line and what is wrong with it.
//!
//! - A secret key file holds `teleop-x25519-secret <64 hex digits>` (lines starting with `#`
//!   are comments). It is written with mode 0600 and never overwritten; a file others may
//!   read is loaded with a warning.
//! - A public key is `teleop-x25519 <64 hex digits> [comment]`, the line `keygen` prints.
//! - The known-robots file has one `<robot>/<arm> teleop-x25519 <hex>` line per robot arm a
//!   master has trusted on first use.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::{Identity, PublicKey, KEY_LEN};

/// The first word of a public key line.
pub const PUBLIC_PREFIX: &str = "teleop-x25519";

/// The first word of a secret key file's line.
pub const SECRET_PREFIX: &str = "teleop-x25519-secret";

/// What is wrong with a key file or a key line.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum KeyFileError {
    /// The file could not be read or written.
    #[error("{}: {reason}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        reason: String,
    },
    /// The file exists and would be overwritten.
    #[error("{} exists: a key file is never overwritten (remove it first if you mean to replace the key)", .path.display())]
    Exists {
        /// The file.
        path: PathBuf,
    },
    /// A key line is not in the expected form.
    #[error("{where_}: {problem}")]
    Malformed {
        /// The file and line, or `the key` for a line from a configuration.
        where_: String,
        /// What is wrong.
        problem: String,
    },
    /// A robot arm's key is not the one recorded.
    #[error(
        "{}: robot {robot_arm} now answers with key {found}, but {recorded} was recorded on first use: \
         another machine answers for it, or its key was replaced (if you know it was, remove its line from the file)",
        .path.display()
    )]
    Changed {
        /// The known-robots file.
        path: PathBuf,
        /// `robot/arm`.
        robot_arm: String,
        /// The recorded key (hex).
        recorded: String,
        /// The key it answers with now (hex).
        found: String,
    },
}

fn io(path: &Path, e: std::io::Error) -> KeyFileError {
    KeyFileError::Io {
        path: path.to_owned(),
        reason: e.to_string(),
    }
}

fn parse_hex_key(word: &str, where_: &str) -> Result<[u8; KEY_LEN], KeyFileError> {
    let malformed = |problem: String| KeyFileError::Malformed {
        where_: where_.to_owned(),
        problem,
    };
    if word.len() != 2 * KEY_LEN {
        return Err(malformed(format!(
            "a key is {} hex digits, this one has {}",
            2 * KEY_LEN,
            word.len()
        )));
    }
    let mut key = [0u8; KEY_LEN];
    for (i, byte) in key.iter_mut().enumerate() {
        let pair = &word[2 * i..2 * i + 2];
        *byte = u8::from_str_radix(pair, 16)
            .map_err(|_| malformed(format!("`{pair}` at digit {} is not hex", 2 * i + 1)))?;
    }
    Ok(key)
}

/// Parses a public key line (`teleop-x25519 <hex> [comment]`); `where_` names it in errors.
/// Returns the key and the comment (empty if none).
pub fn parse_public_key(line: &str, where_: &str) -> Result<(PublicKey, String), KeyFileError> {
    let mut words = line.split_whitespace();
    match words.next() {
        Some(PUBLIC_PREFIX) => {}
        Some(SECRET_PREFIX) => {
            return Err(KeyFileError::Malformed {
                where_: where_.to_owned(),
                problem: "this is a secret key: give the public key line that `keygen` printed, and keep the secret on its machine".to_owned(),
            })
        }
        other => {
            return Err(KeyFileError::Malformed {
                where_: where_.to_owned(),
                problem: format!(
                    "a public key line starts with `{PUBLIC_PREFIX}`, this one with {}",
                    other.map_or("nothing".to_owned(), |w| format!("`{w}`"))
                ),
            })
        }
    }
    let hex = words.next().ok_or_else(|| KeyFileError::Malformed {
        where_: where_.to_owned(),
        problem: format!("`{PUBLIC_PREFIX}` is not followed by the key's hex digits"),
    })?;
    let key = PublicKey(parse_hex_key(hex, where_)?);
    if key.is_none() {
        return Err(KeyFileError::Malformed {
            where_: where_.to_owned(),
            problem: "the all-zero key is not a key".to_owned(),
        });
    }
    Ok((key, words.collect::<Vec<_>>().join(" ")))
}

/// The line `keygen` prints for a public key.
pub fn public_key_line(key: &PublicKey, comment: &str) -> String {
    if comment.is_empty() {
        format!("{PUBLIC_PREFIX} {}", key.to_hex())
    } else {
        format!("{PUBLIC_PREFIX} {} {comment}", key.to_hex())
    }
}

fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// Loads an identity from its secret key file.
pub fn load_identity(path: &Path) -> Result<Identity, KeyFileError> {
    let text = std::fs::read_to_string(path).map_err(|e| io(path, e))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        if let Ok(meta) = std::fs::metadata(path) {
            if meta.permissions().mode() & 0o077 != 0 {
                tracing::warn!(
                    path = %path.display(),
                    mode = format_args!("{:o}", meta.permissions().mode() & 0o777),
                    "the secret key file is readable by others than its owner: chmod 600 it"
                );
            }
        }
    }
    let mut lines = content_lines(&text);
    let Some((n, line)) = lines.next() else {
        return Err(KeyFileError::Malformed {
            where_: path.display().to_string(),
            problem: format!("the file is empty: expected `{SECRET_PREFIX} <hex>`"),
        });
    };
    let where_ = format!("{} line {n}", path.display());
    let mut words = line.split_whitespace();
    match words.next() {
        Some(SECRET_PREFIX) => {}
        Some(PUBLIC_PREFIX) => return Err(KeyFileError::Malformed {
            where_,
            problem:
                "this is a public key: an identity needs its secret key file (written by `keygen`)"
                    .to_owned(),
        }),
        _ => {
            return Err(KeyFileError::Malformed {
                where_,
                problem: format!("a secret key file starts with `{SECRET_PREFIX}`"),
            })
        }
    }
    let hex = words.next().ok_or_else(|| KeyFileError::Malformed {
        where_: where_.clone(),
        problem: format!("`{SECRET_PREFIX}` is not followed by the key's hex digits"),
    })?;
    let secret = parse_hex_key(hex, &where_)?;
    if let Some((n, _)) = lines.next() {
        return Err(KeyFileError::Malformed {
            where_: format!("{} line {n}", path.display()),
            problem: "a secret key file holds one key".to_owned(),
        });
    }
    Ok(Identity::from_secret(secret))
}

/// Writes `identity`'s secret to a new file (mode 0600); refuses to overwrite one.
pub fn write_identity(path: &Path, identity: &Identity, comment: &str) -> Result<(), KeyFileError> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut file = options.open(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            KeyFileError::Exists {
                path: path.to_owned(),
            }
        } else {
            io(path, e)
        }
    })?;
    let hex: String = identity
        .secret_bytes()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let text = format!(
        "# teleop identity key{}{comment}: keep it on this machine only.\n# public: {}\n{SECRET_PREFIX} {hex}\n",
        if comment.is_empty() { "" } else { " of " },
        public_key_line(&identity.public(), comment),
    );
    file.write_all(text.as_bytes()).map_err(|e| io(path, e))
}

/// The programs' `keygen` subcommand: writes a new identity to `out` (never overwriting),
/// or reads the one in `show`; returns the public key line to print (and to copy into the
/// other program's configuration).
pub fn keygen(
    out: Option<&Path>,
    show: Option<&Path>,
    comment: &str,
) -> Result<String, KeyFileError> {
    match (out, show) {
        (Some(path), None) => {
            let identity = Identity::generate();
            write_identity(path, &identity, comment)?;
            Ok(public_key_line(&identity.public(), comment))
        }
        (None, Some(path)) => Ok(public_key_line(&load_identity(path)?.public(), comment)),
        _ => Err(KeyFileError::Malformed {
            where_: "keygen".to_owned(),
            problem: "give exactly one of --out FILE (a new key) and --show FILE (an existing one)"
                .to_owned(),
        }),
    }
}

/// What the known-robots file said about a robot's key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trust {
    /// The key is the one recorded.
    Known,
    /// The robot was not in the file; its key is recorded now (trust on first use).
    Recorded,
}

/// The master's known-robots file (trust on first use).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KnownRobots {
    path: PathBuf,
}

impl KnownRobots {
    /// The file at `path` (it need not exist yet).
    pub fn new(path: impl Into<PathBuf>) -> KnownRobots {
        KnownRobots { path: path.into() }
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The key recorded for `robot_arm` (`robot/arm`), if any.
    pub fn lookup(&self, robot_arm: &str) -> Result<Option<PublicKey>, KeyFileError> {
        let text = match std::fs::read_to_string(&self.path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io(&self.path, e)),
        };
        for (n, line) in content_lines(&text) {
            let where_ = format!("{} line {n}", self.path.display());
            let (name, key) =
                line.split_once(char::is_whitespace)
                    .ok_or_else(|| KeyFileError::Malformed {
                        where_: where_.clone(),
                        problem: format!("expected `<robot>/<arm> {PUBLIC_PREFIX} <hex>`"),
                    })?;
            if name == robot_arm {
                return Ok(Some(parse_public_key(key.trim(), &where_)?.0));
            }
        }
        Ok(None)
    }

    /// Checks `key` against the record of `robot_arm`, recording it if there is none.
    pub fn check_or_record(&self, robot_arm: &str, key: &PublicKey) -> Result<Trust, KeyFileError> {
        match self.lookup(robot_arm)? {
            Some(recorded) if recorded == *key => Ok(Trust::Known),
            Some(recorded) => Err(KeyFileError::Changed {
                path: self.path.clone(),
                robot_arm: robot_arm.to_owned(),
                recorded: recorded.to_hex(),
                found: key.to_hex(),
            }),
            None => {
                let mut file = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&self.path)
                    .map_err(|e| io(&self.path, e))?;
                writeln!(file, "{robot_arm} {}", public_key_line(key, ""))
                    .map_err(|e| io(&self.path, e))?;
                Ok(Trust::Recorded)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_through_their_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("op.key");
        let id = Identity::generate();
        write_identity(&path, &id, "alice").unwrap();
        assert_eq!(load_identity(&path).unwrap().public(), id.public());
        assert!(matches!(
            write_identity(&path, &id, ""),
            Err(KeyFileError::Exists { .. })
        ));
        let line = public_key_line(&id.public(), "alice at console");
        let (key, comment) = parse_public_key(&line, "the key").unwrap();
        assert_eq!((key, comment.as_str()), (id.public(), "alice at console"));
    }

    #[test]
    fn bad_lines_are_named() {
        let e = parse_public_key("teleop-x25519 abc", "the key").unwrap_err();
        assert!(
            e.to_string().contains("64 hex digits, this one has 3"),
            "{e}"
        );
        let e = parse_public_key(&format!("ssh-ed25519 {}", "0".repeat(64)), "k").unwrap_err();
        assert!(e.to_string().contains("`ssh-ed25519`"), "{e}");
        let e = parse_public_key(&format!("teleop-x25519 {}zz", "0".repeat(62)), "k").unwrap_err();
        assert!(e.to_string().contains("`zz` at digit 63"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pub.key");
        std::fs::write(&path, format!("teleop-x25519 {}\n", "1".repeat(64))).unwrap();
        let e = load_identity(&path).unwrap_err();
        assert!(e.to_string().contains("this is a public key"), "{e}");
    }

    #[test]
    fn known_robots_trust_on_first_use_then_refuse_a_change() {
        let dir = tempfile::tempdir().unwrap();
        let known = KnownRobots::new(dir.path().join("known_robots"));
        let (a, b) = (Identity::generate().public(), Identity::generate().public());
        assert_eq!(
            known.check_or_record("baxter/left", &a).unwrap(),
            Trust::Recorded
        );
        assert_eq!(
            known.check_or_record("baxter/left", &a).unwrap(),
            Trust::Known
        );
        assert_eq!(
            known.check_or_record("baxter/right", &b).unwrap(),
            Trust::Recorded
        );
        let e = known.check_or_record("baxter/left", &b).unwrap_err();
        assert!(matches!(e, KeyFileError::Changed { .. }), "{e}");
        assert!(e.to_string().contains("baxter/left"), "{e}");
    }
}
