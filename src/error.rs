//! Errors of the command line and their exit codes.
use thiserror::Error;

/// What can stop a command. Bad input (files, flags, parameters) exits with 2, a pose
/// the verification does not trust with 3, everything else with 1.
#[derive(Debug, Error)]
pub enum CliError {
    /// A file could not be read or parsed, or could not be written.
    #[error(transparent)]
    Format(#[from] mesometry_formats::FormatError),
    /// A CAD model could not be built from the given parameters.
    #[error(transparent)]
    Cad(#[from] mesometry_cad::CadError),
    /// The core rejected the request (invalid geometry from the given parameters) or a
    /// numerical method failed.
    #[error(transparent)]
    Core(#[from] mesometry_core::CoreError),
    /// A flag's value is unusable (wrong extension, out of range …).
    #[error("{0}")]
    Usage(String),
    /// The registered pose is not trusted: ambiguous, or the data do not fit it closely
    /// enough (see the verification). Exit code 3.
    #[error("{0}")]
    Untrusted(String),
    /// A failure inside the library that the input did not cause.
    #[error("internal error: {0}")]
    Internal(String),
}

impl CliError {
    /// Process exit code: 2 for bad input, 3 for a pose not trusted, 1 for internal
    /// failures.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Untrusted(_) => 3,
            CliError::Internal(_) => 1,
            CliError::Core(mesometry_core::CoreError::NoConvergence(_)) => 1,
            _ => 2,
        }
    }
}
