//! Projection onto NURBS surfaces. (Being written.)

/// Options of the NURBS point projection.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NurbsProjectionOptions {}

/// A NURBS projection with its convergence record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NurbsProjection {}
