//! The error type of `mesometry-core`.
use thiserror::Error;

/// Everything that can go wrong in the core: invalid geometry given to a constructor,
/// inconsistent models, numerical failure.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CoreError {
    /// A geometric parameter is out of its valid range (zero radius, NaN coordinate, …).
    #[error("invalid geometry: {0}")]
    InvalidGeometry(String),
    /// A NURBS definition is inconsistent (knot vector length, non-clamped knots,
    /// non-positive weights, too few control points for the degree).
    #[error("invalid NURBS: {0}")]
    InvalidNurbs(String),
    /// A trim loop is not closed or has fewer than one segment.
    #[error("invalid trim: {0}")]
    InvalidTrim(String),
    /// A model refers to something that does not exist (a face's feature id out of range,
    /// a triangle's face id out of range, a vertex index out of range).
    #[error("inconsistent model: {0}")]
    InconsistentModel(String),
    /// An iterative method did not reach its tolerance.
    #[error("no convergence: {0}")]
    NoConvergence(String),
    /// Input a computation cannot use: an empty point set, too few usable points, options
    /// out of range.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A least-squares problem leaves degrees of freedom undetermined by the data — a
    /// registration onto a single plane cannot fix the in-plane translations and the
    /// rotation about the normal. `dofs` names them (`rx`, `ry`, `rz`, `tx`, `ty`, `tz`).
    #[error("degrees of freedom not constrained by the data: {}", dofs.join(", "))]
    Unconstrained {
        /// The undetermined degrees of freedom.
        dofs: Vec<String>,
    },
    /// A feature named by the caller (a datum, a feature to align on) does not exist in
    /// the model; `available` lists the model's feature names, for the message.
    #[error("model '{model}' has no feature named '{name}'; its features: {}", available.join(", "))]
    UnknownFeature {
        /// The name asked for.
        name: String,
        /// The model's name.
        model: String,
        /// The model's feature names, in its order.
        available: Vec<String>,
    },
    /// A fit or computation needs more points than it was given (a sphere needs 4, …).
    #[error("too few points: need at least {need}, got {got}")]
    TooFewPoints {
        /// The minimum number of points.
        need: usize,
        /// The number given.
        got: usize,
    },
    /// The point set cannot determine the element: all points coincide, are collinear
    /// (plane, circle) or coplanar (sphere), or the normal matrix is singular.
    #[error("degenerate point set: {0}")]
    Degenerate(String),
}
