//! A fault outlives the process: the slave writes the fault it stopped in to its state
//! directory, and a slave started on that directory starts in `Fault` until the operator's
//! explicit reset (SIGUSR1) clears it.
//!
//! Why: a restart must not be a way around a fault that needed a person to look at the
//! robot (a sustained tracking error, an e-stop). The file is written by the program's
//! supervision loop (every 10 ms, never the control thread) with a write-then-rename, so a
//! crash leaves either the old file or the new one, never half of one.

use std::path::{Path, PathBuf};

use teleop_protocol::FaultCode;

/// The name of the file in the state directory.
pub const FAULT_FILE: &str = "fault";

/// The fault file of one state directory.
#[derive(Debug, Clone)]
pub struct FaultStore {
    path: PathBuf,
}

/// What the state directory says at start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Persisted {
    /// No fault recorded.
    Clear,
    /// The slave stopped in this fault.
    Fault(FaultCode),
}

fn code_name(code: FaultCode) -> String {
    format!("{code:?}")
}

fn parse_code(name: &str) -> Option<FaultCode> {
    FaultCode::ALL
        .into_iter()
        .filter(|c| *c != FaultCode::None)
        .find(|c| code_name(*c) == name)
}

impl FaultStore {
    /// Opens (creating it when missing, mode 0700) the state directory `dir`.
    pub fn open(dir: &Path) -> std::io::Result<FaultStore> {
        std::fs::create_dir_all(dir)?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))?;
        }
        // Fail now, not at the first fault, when the directory cannot be written.
        let probe = dir.join(".write-test");
        std::fs::write(&probe, b"")?;
        std::fs::remove_file(&probe)?;
        Ok(FaultStore {
            path: dir.join(FAULT_FILE),
        })
    }

    /// The fault file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the directory holds. A file that cannot be read or names no known fault is a
    /// fault too (`Internal`): an unreadable record must not read as "no fault".
    pub fn load(&self) -> Persisted {
        match std::fs::read_to_string(&self.path) {
            Ok(text) => match parse_code(text.trim()) {
                Some(code) => Persisted::Fault(code),
                None => {
                    tracing::error!(
                        path = %self.path.display(),
                        content = %text.trim(),
                        "the fault file names no known fault; starting in Fault (Internal)"
                    );
                    Persisted::Fault(FaultCode::Internal)
                }
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Persisted::Clear,
            Err(e) => {
                tracing::error!(
                    path = %self.path.display(),
                    error = %e,
                    "cannot read the fault file; starting in Fault (Internal)"
                );
                Persisted::Fault(FaultCode::Internal)
            }
        }
    }

    /// Records `code` (write to a temporary file, sync, rename).
    pub fn save(&self, code: FaultCode) -> std::io::Result<()> {
        let tmp = self.path.with_extension("tmp");
        {
            use std::io::Write;
            let mut f = std::fs::File::create(&tmp)?;
            writeln!(f, "{}", code_name(code))?;
            f.sync_all()?;
        }
        std::fs::rename(&tmp, &self.path)
    }

    /// Removes the record (after a reset).
    pub fn clear(&self) -> std::io::Result<()> {
        match std::fs::remove_file(&self.path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fault_survives_and_a_clear_removes_it() {
        let dir = tempfile::tempdir().unwrap();
        let store = FaultStore::open(&dir.path().join("state")).unwrap();
        assert_eq!(store.load(), Persisted::Clear);
        store.save(FaultCode::TrackingErrorLimit).unwrap();
        let again = FaultStore::open(&dir.path().join("state")).unwrap();
        assert_eq!(
            again.load(),
            Persisted::Fault(FaultCode::TrackingErrorLimit)
        );
        again.clear().unwrap();
        assert_eq!(store.load(), Persisted::Clear);
        again.clear().unwrap();
    }

    #[test]
    fn a_garbled_record_is_a_fault() {
        let dir = tempfile::tempdir().unwrap();
        let store = FaultStore::open(dir.path()).unwrap();
        std::fs::write(store.path(), "no such fault\n").unwrap();
        assert_eq!(store.load(), Persisted::Fault(FaultCode::Internal));
    }

    #[test]
    fn every_code_round_trips() {
        for c in FaultCode::ALL.into_iter().skip(1) {
            assert_eq!(parse_code(&code_name(c)), Some(c));
        }
    }
}
