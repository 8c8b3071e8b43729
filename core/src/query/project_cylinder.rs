//! Projection onto a cylinder: radially in the plane normal to the axis.
use crate::shape::Cylinder;
use crate::surface::Projection;
use crate::{Point3, Vector3};

/// Exact foot point of `p` on `cyl`. A point on the axis has every point of its circle as
/// foot point; the documented choice is u = 0 (towards `ref_direction`), distance −r.
pub fn project_cylinder(cyl: &Cylinder, p: &Point3) -> Projection {
    let pl = &cyl.placement;
    let l = pl.to_local(p);
    let rho = l.x.hypot(l.y);
    let (u, e) = if rho > 0.0 {
        (l.y.atan2(l.x), Vector3::new(l.x / rho, l.y / rho, 0.0))
    } else {
        (0.0, Vector3::x())
    };
    let normal = pl.vector_to_global(&e);
    Projection {
        foot_point: pl.to_global(&Vector3::new(e.x * cyl.radius, e.y * cyl.radius, l.z)),
        normal,
        uv: [u, l.z],
        signed_distance: rho - cyl.radius,
    }
}
