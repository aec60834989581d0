//! How both programs end: a [`Failure`] carries the error and the exit code, and
//! [`exit_code`] prints it the same way for each (`teleop-master: …`, `teleop-slave: …`).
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
