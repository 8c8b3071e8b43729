//! The error type of `mesometry-mask`.
use thiserror::Error;

/// Everything that can go wrong turning a mask layout into a model. Every variant names
/// the file, and where the input is at fault the record (GDSII byte offset) or entity
/// (DXF type and handle).
#[derive(Debug, Error)]
pub enum MaskError {
    /// The file could not be read at all.
    #[error("{path}: cannot read: {message}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's reason.
        message: String,
    },
    /// The file is not a well-formed layout: a truncated or unknown GDSII record, a DXF
    /// that does not parse, an open or self-intersecting loop.
    #[error("{path}: {location}: {message}")]
    Malformed {
        /// The file.
        path: String,
        /// Where: `byte 1234 (XY record)`, `LINE 2F`, `layer 1/0` …
        location: String,
        /// What is wrong.
        message: String,
    },
    /// Well-formed input that this crate refuses rather than model wrongly (an ELLIPSE,
    /// a non-uniformly scaled arc, stacked layers …).
    #[error("{path}: {location}: unsupported: {message}")]
    Unsupported {
        /// The file.
        path: String,
        /// Where.
        location: String,
        /// What is not supported and why.
        message: String,
    },
    /// The part recipe is wrong: a missing key, a zero thickness, a layer the mask does
    /// not have.
    #[error("{path}: {message}")]
    Recipe {
        /// The recipe file (or `command line` for the one-layer shorthand).
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The extruder rejected the profile built from the mask.
    #[error("{path}: {context}: {source}")]
    Model {
        /// The mask file.
        path: String,
        /// Which layer / z range was being built.
        context: String,
        /// The extruder's reason.
        source: mesometry_cad::CadError,
    },
}
