//! Surface primitives: definitions, constructors and parametric evaluation.
//! Projection of points onto them lives in [`crate::query`], one file per primitive.
mod cone;
mod cylinder;
mod nurbs;
mod plane;
mod sphere;
mod torus;

pub use cone::Cone;
pub use cylinder::Cylinder;
pub use nurbs::NurbsSurface;
pub use plane::Plane;
pub use sphere::Sphere;
pub use torus::Torus;
