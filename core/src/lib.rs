//! # mesometry-core
//!
//! Geometry and measurement core of mesometry: exact surfaces (plane, cylinder, cone,
//! sphere, torus, NURBS), bounded faces and labelled models, triangle meshes and point
//! clouds. Everything is in micrometres and `f64`; public math types are nalgebra's.
//!
//! Surfaces answer *local* queries — projection of a point onto the unbounded surface and
//! parametric evaluation — in the frame the model is drawn in. A pose (for example the
//! registration transform) is applied to the points once by the caller, never inside a
//! surface.
#![warn(missing_docs)]

pub mod analysis;
pub mod cloud;
pub mod deviation;
pub mod error;
pub mod exact;
pub mod face;
pub mod fit;
pub mod index;
pub mod mesh;
pub mod model;
pub mod placement;
pub mod query;
pub mod register;
pub mod mesh_query;
pub mod sample;
pub mod shape;
pub mod simulate;
pub mod surface;
pub mod volume;

pub use cloud::PointCloud;
pub use error::CoreError;
pub use face::{Face, Trim, TrimCurve, TrimLoop};
pub use mesh::TriMesh;
pub use model::{Feature, FeatureId, Model, Nominal, Units};
pub use placement::Placement;
pub use shape::{Cone, Cylinder, NurbsSurface, Plane, Sphere, Torus};
pub use surface::{Projection, Surface, SurfaceDerivs, SurfaceGeometry, SurfaceKind};

/// nalgebra point type used throughout (micrometres).
pub type Point3 = nalgebra::Point3<f64>;
/// nalgebra vector type used throughout.
pub type Vector3 = nalgebra::Vector3<f64>;
