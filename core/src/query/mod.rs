//! Point queries on surfaces: exact projection (foot point, normal, parameters, signed
//! distance), one file per primitive.
mod project_cone;
mod project_cylinder;
mod project_nurbs;
mod project_plane;
mod project_sphere;
mod project_torus;

pub use project_nurbs::{NurbsProjection, NurbsProjectionOptions};

pub use project_cone::project_cone;
pub use project_cylinder::project_cylinder;
pub use project_plane::project_plane;
pub use project_sphere::project_sphere;
pub use project_torus::project_torus;
