//! How both programs end: a [`Failure`] carries the error and the exit code, and
//! [`exit_code`] prints it the same way for each (`teleop-master: …`, `teleop-slave: …`);
//! and how both refuse a configuration that is valid but not safe ([`refuse_risky`]).
//!
//! Here because the master and the slave never depend on each other, and both depend on this
//! crate; what the codes mean is each program's (see their `main.rs`).

use std::process::ExitCode;

/// A runtime failure (the code of an error that says nothing else).
pub const EXIT_RUNTIME: u8 = 1;
/// A bad command line.
pub const EXIT_USAGE: u8 = 2;

/// An error with the exit code it ends the program with.
#[derive(Debug)]
pub struct Failure {
    /// The process exit code.
    pub code: u8,
    /// What went wrong, with its context chain.
    pub error: anyhow::Error,
}

impl Failure {
    /// `error`, ending the program with `code`.
    pub fn new(code: u8, error: impl Into<anyhow::Error>) -> Failure {
        Failure {
            code,
            error: error.into(),
        }
    }
}

impl From<anyhow::Error> for Failure {
    fn from(error: anyhow::Error) -> Failure {
        Failure::new(EXIT_RUNTIME, error)
    }
}

/// The end of `main`: success, or the error on stderr as `PROGRAM: error: cause: …` and its
/// code.
pub fn exit_code(program: &str, result: Result<(), Failure>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(failure) => {
            eprintln!("{program}: {:#}", failure.error);
            ExitCode::from(failure.code)
        }
    }
}

/// A setting inside its valid range but outside the safe one. Each program lists its own
/// (`risky_settings` in its `config`); `run` and `check-config` refuse a configuration with
/// any unless told `--allow-risky-settings` (experiments that probe the limits on purpose).
#[derive(Debug, Clone, PartialEq)]
pub struct RiskySetting {
    /// The field, as in the file.
    pub field: &'static str,
    /// Its value.
    pub value: f64,
    /// The safe range, and why.
    pub why: String,
}

impl std::fmt::Display for RiskySetting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} = {} is outside the safe range: {}",
            self.field, self.value, self.why
        )
    }
}

/// An error listing `risky`, unless it is empty or allowed (then each is a warning on stderr).
pub fn refuse_risky(risky: &[RiskySetting], allow: bool) -> anyhow::Result<()> {
    if risky.is_empty() {
        return Ok(());
    }
    let list: Vec<String> = risky.iter().map(|r| r.to_string()).collect();
    if allow {
        for l in &list {
            eprintln!("warning (allowed by --allow-risky-settings): {l}");
        }
        return Ok(());
    }
    anyhow::bail!(
        "{} (--allow-risky-settings accepts them, for experiments)",
        list.join("; ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_anyhow_error_is_a_runtime_failure_and_keeps_its_context() {
        let f: Failure = anyhow::anyhow!("socket closed").context("the link").into();
        assert_eq!(f.code, EXIT_RUNTIME);
        assert_eq!(format!("{:#}", f.error), "the link: socket closed");
        assert_eq!(Failure::new(EXIT_USAGE, anyhow::anyhow!("x")).code, 2);
    }
}
