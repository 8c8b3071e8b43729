//! # mesometry-mask
//!
//! LIGA parts from their mask layouts: a DXF or GDSII layout plus a part recipe (which
//! layers, which z range, which sidewall draft, which feature names) → the exact nominal
//! model, built by the same extruder as the built-in gear (planes for lines, cylinders
//! for arcs, cones when drafted, ruled B-spline walls for DXF splines).
//!
//! * [`dxf`]: LWPOLYLINE / POLYLINE with bulges (exact arcs), LINE / ARC chained into
//!   loops within a stated tolerance, CIRCLE, clamped SPLINE, INSERT blocks, `$INSUNITS`.
//! * [`gds`]: an in-house GDSII stream reader (byte offsets in every error), BOUNDARY and
//!   PATH, SREF / AREF flattened, overlapping polygons of a layer united with `i_overlay`
//!   (keyholes become holes), and arc recovery: vertex runs on a circle within the
//!   database grid become exact arcs.
//! * [`recipe`]: the TOML part recipe (see `docs/masks.md`) and [`recipe::build_recipe`].
//!
//! # Example
//! ```
//! use mesometry_mask::recipe::Recipe;
//! let r: Recipe = toml::from_str(r#"
//!     mask = "gear.dxf"
//!     [[layers]]
//!     layer = "GEAR"
//!     bottom = 0.0
//!     top = 150.0
//! "#).unwrap();
//! assert_eq!(r.layers[0].top, 150.0);
//! ```
#![warn(missing_docs)]

mod build;
pub mod dxf;
pub mod error;
pub mod gds;
mod geom;
mod layout;
pub mod recipe;

pub use build::{build_model, BuildOptions, FeatureNaming, LayerSpec};
pub use error::MaskError;
pub use layout::{MaskLayout, MaskLoop, ReadReport};
