//! # mesometry-cad
//!
//! CAD sources for mesometry: 2-D mask profiles extruded into LIGA parts (exact planes,
//! cylinders, cones and ruled B-spline sidewalls), the parametric LIGA gear of the
//! reference paper, the calibration ball and a helical microspring.
#![warn(missing_docs)]

pub mod error;
pub mod profile;

pub use error::CadError;
pub use profile::{Profile, ProfileEdge, ProfileLoop, ProfileSegment};
