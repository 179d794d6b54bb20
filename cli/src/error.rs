//! Exit codes and the two error kinds the CLI distinguishes (README.md "Usage").
//!
//! Any `anyhow::Error` reaching `main` maps to an exit code: a [`BadInput`] anywhere in its chain →
//! 2, an [`Interrupted`] → 130, a [`StdoutClosed`] → 141 (printed without a message), anything
//! else (a run failure such as NaN, a Python exception) → 1.
//! This module depends on nothing else of the crate: every module may use it.

/// Exit code of a successful command.
pub const EXIT_OK: u8 = 0;
/// A run failed (NaN/Inf, a Python exception, a failed sweep member).
pub const EXIT_RUN_FAILURE: u8 = 1;
/// The user's input was wrong; nothing was written or overwritten.
pub const EXIT_BAD_INPUT: u8 = 2;
/// SIGINT/SIGTERM: the iteration finished, a checkpoint was written.
pub const EXIT_INTERRUPTED: u8 = 130;

/// The reader of stdout went away (`psc info RUN | head -1`, a closed pipe): 128 + SIGPIPE, what
/// a shell reports for a program that a broken pipe killed, so `set -o pipefail` sees psc as it
/// sees `cat`. Nothing is said on stderr (the reader left on purpose), and what the command wrote
/// to files stays written.
pub const EXIT_STDOUT_CLOSED: u8 = 141;

/// Bad input: unknown config key, missing file, wrong type, corrupt checkpoint, existing run dir…
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// The run stopped on SIGINT/SIGTERM after writing a checkpoint.
#[derive(Debug, thiserror::Error)]
#[error("interrupted: {0}")]
pub struct Interrupted(pub String);

/// A file psc would read or append to is not a regular file (a FIFO, socket or device:
/// `crate::files`), carried inside the `std::io::Error` it returns: bad input wherever it is met,
/// however the caller wrapped the error.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct NotRegularFile(pub String);

/// Writing a result to stdout failed with a broken pipe ([`EXIT_STDOUT_CLOSED`]).
#[derive(Debug, thiserror::Error)]
#[error("stdout was closed before psc wrote its output")]
pub struct StdoutClosed;

/// Shorthand for returning a [`BadInput`] error.
pub fn bad_input(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInput(msg.into()))
}

/// The exit code an error maps to.
pub fn exit_code_for(err: &anyhow::Error) -> u8 {
    for cause in err.chain() {
        if cause.downcast_ref::<BadInput>().is_some() {
            return EXIT_BAD_INPUT;
        }
        if cause.downcast_ref::<Interrupted>().is_some() {
            return EXIT_INTERRUPTED;
        }
        if cause.downcast_ref::<StdoutClosed>().is_some() {
            return EXIT_STDOUT_CLOSED;
        }
        if cause
            .downcast_ref::<std::io::Error>()
            .and_then(std::io::Error::get_ref)
            .is_some_and(|e| e.is::<NotRegularFile>())
        {
            return EXIT_BAD_INPUT;
        }
    }
    EXIT_RUN_FAILURE
}

/// An error the way users see it: one message, its causes indented (`main` prints it to stderr
/// and exits with [`exit_code_for`]).
pub fn message(err: &anyhow::Error) -> String {
    let mut msg = format!("error: {err}");
    for cause in err.chain().skip(1) {
        msg.push_str(&format!("\n  caused by: {cause}"));
    }
    msg
}
