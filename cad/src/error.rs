//! The error type of `mesometry-cad`.
use thiserror::Error;

/// Everything that can go wrong building a CAD model.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CadError {
    /// A profile is malformed: an open loop, a zero-length segment, self-intersection,
    /// no loops at all.
    #[error("invalid profile: {0}")]
    InvalidProfile(String),
    /// A parameter of a part builder is out of range (negative thickness, more web arms
    /// than fit, a keyway wider than the bore …).
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// The request cannot be expressed exactly (e.g. a draft on a spline sidewall, a face
    /// type truck cannot hold).
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// A file could not be read or parsed (STEP): the path, the 1-based line and column
    /// where the reader stopped if known, and what went wrong.
    #[error("{path}{}{}: {message}", line.map(|l| format!(":{l}")).unwrap_or_default(), column.map(|c| format!(":{c}")).unwrap_or_default())]
    File {
        /// The file.
        path: String,
        /// 1-based line of the error, if known.
        line: Option<usize>,
        /// 1-based column (characters) of the error, if known.
        column: Option<usize>,
        /// What went wrong.
        message: String,
    },
    /// The core rejected the geometry that was built.
    #[error(transparent)]
    Core(#[from] mesometry_core::CoreError),
}
