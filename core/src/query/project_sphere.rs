//! Projection onto a sphere: along the ray from the centre.
use crate::shape::Sphere;
use crate::surface::Projection;
use crate::{Point3, Vector3};

/// Exact foot point of `p` on `sphere`. The centre itself has every point as foot point;
/// the documented choice is (u, v) = (0, 0) — towards `ref_direction` — distance −r.
pub fn project_sphere(sphere: &Sphere, p: &Point3) -> Projection {
    let pl = &sphere.placement;
    let l = pl.to_local(p);
    let d = l.norm();
    let e = if d > 0.0 { l / d } else { Vector3::x() };
    let u = if e.x == 0.0 && e.y == 0.0 { 0.0 } else { e.y.atan2(e.x) };
    let v = e.z.clamp(-1.0, 1.0).asin();
    let normal = pl.vector_to_global(&e);
    Projection {
        foot_point: pl.origin + normal * sphere.radius,
        normal,
        uv: [u, v],
        signed_distance: d - sphere.radius,
    }
}
