//! # mesometry-cad
//!
//! CAD sources for mesometry: 2-D mask profiles extruded into LIGA parts (exact planes,
//! cylinders, cones and ruled B-spline sidewalls), the parametric LIGA gear of the
//! reference paper, the calibration ball and a helical microspring.
#![warn(missing_docs)]

pub mod ball;
pub mod brep;
pub mod curve2d;
pub mod error;
pub mod extrude;
pub mod gear;
pub mod profile;
pub mod spring;
#[cfg(feature = "step")]
pub mod step;
#[cfg(feature = "step")]
mod step_assembly;
#[cfg(feature = "step")]
mod step_graph;
#[cfg(feature = "step")]
mod step_p21;
pub mod tessellate;

pub use error::CadError;
pub use ball::{calibration_ball, BallParams};
pub use extrude::{extrude, extrude_with_info, ExtrudeOptions, ExtrusionInfo};
pub use gear::{liga_gear, FlankKind, GearParams};
pub use profile::{Profile, ProfileEdge, ProfileLoop, ProfileSegment};
pub use spring::{helical_spring, SpringParams};
#[cfg(feature = "step")]
pub use step::{parse_step, read_step, write_step, StepImportReport};
