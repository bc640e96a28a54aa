//! The exit codes of every subcommand, in one place (the README's table is this list).
//!
//! A script driving the rig tells from the code alone what happened: 2 is clap's usage
//! error and nothing else, a gain refusal has its own code, a drive that failed or differs
//! is not the same as a file that was refused.

use std::process::ExitCode;

/// Everything asked was done.
pub const OK: u8 = 0;
/// An error (the bus, a drive that does not answer, an I/O failure): the message says
/// what; nothing else applies.
pub const FAILED: u8 = 1;
/// clap's usage error (an unknown option, a value clap refuses). Only clap uses it.
pub const USAGE: u8 = 2;
/// A drive failed its commissioning, differs from the plan or could not be read; the
/// report says which and why.
pub const DRIVES: u8 = 3;
/// Interrupted by SIGINT/SIGTERM/SIGHUP during commissioning: the transfer under way
/// ended, nothing more was written.
pub const INTERRUPTED: u8 = 4;
/// A gain does not fit its object, or the gain check refuses the set: nothing was
/// written to a drive.
pub const GAINS_REFUSED: u8 = 5;
/// An input file is refused (configuration, EDS/DCF, flight-case table, recording), with
/// what, where and what would be accepted.
pub const INPUT_REFUSED: u8 = 6;

/// An error that ends the process with a code of its own rather than [`FAILED`]. It is
/// its error's message and chain, as if it were not there (the code is not text).
#[derive(Debug)]
pub struct Coded {
    pub code: u8,
    pub error: anyhow::Error,
}

impl std::fmt::Display for Coded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Display::fmt(&self.error, f)
    }
}

impl std::error::Error for Coded {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.error.source()
    }
}

/// Marks `e` as ending with `code`.
pub fn coded(code: u8, e: impl Into<anyhow::Error>) -> anyhow::Error {
    anyhow::Error::new(Coded { code, error: e.into() })
}

/// The exit code an error ends the process with: a [`Coded`] anywhere in its chain, a
/// refused configuration or EDS file, else [`FAILED`].
pub fn code_of(e: &anyhow::Error) -> u8 {
    for cause in e.chain() {
        if let Some(c) = cause.downcast_ref::<Coded>() {
            return c.code;
        }
        if let Some(e) = cause.downcast_ref::<crate::daemon::plan::PlanError>()
            && gains_refused(e)
        {
            return GAINS_REFUSED;
        }
        if let Some(e) = cause.downcast_ref::<crate::daemon::supervisor::StartError>() {
            use crate::daemon::supervisor::StartError;
            // Plan and Table are transparent: their inner error is not in the chain.
            match e {
                StartError::GainsRefused(_) => return GAINS_REFUSED,
                StartError::Plan(p) if gains_refused(p) => return GAINS_REFUSED,
                StartError::Commission(_) => return DRIVES,
                StartError::Interrupted(_) => return INTERRUPTED,
                StartError::Table(_) => return INPUT_REFUSED,
                _ => {}
            }
        }
        if cause.is::<crate::config::ConfigError>()
            || cause.is::<crate::od::eds::EdsError>()
            || cause.is::<crate::daemon::flight_cases::TableError>()
        {
            return INPUT_REFUSED;
        }
    }
    FAILED
}

fn gains_refused(e: &crate::daemon::plan::PlanError) -> bool {
    use crate::daemon::plan::PlanError;
    matches!(e, PlanError::Gains(_) | PlanError::OutOfRange(_))
}

pub fn exit(code: u8) -> ExitCode {
    ExitCode::from(code)
}
