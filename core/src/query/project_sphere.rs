//! Projection onto a sphere: along the ray from the centre.
use crate::shape::Sphere;
use crate::surface::Projection;
use crate::{Point3, Vector3};

/// Exact foot point of `p` on `sphere`. The centre itself has every point as foot point;
/// the documented choice is (u, v) = (0, 0) — towards `ref_direction` — distance −r.
/// A point on the polar axis has u = 0. The result never contains NaN for finite `p`.
pub fn project_sphere(sphere: &Sphere, p: &Point3) -> Projection {
    let pl = &sphere.placement;
    let l = pl.to_local(p);
    let d = l.norm();
    let e = if d > 0.0 { l / d } else { Vector3::x() };
    let rho = e.x.hypot(e.y);
    let u = if rho == 0.0 { 0.0 } else { e.y.atan2(e.x) };
    // Latitude by atan2, not asin(e.z): asin loses half the digits near the poles, where
    // an error δ in e.z becomes δ / cos v in v (1e-8 rad instead of 1e-16).
    let v = e.z.atan2(rho);
    let normal = pl.vector_to_global(&e);
    Projection {
        foot_point: pl.origin + normal * sphere.radius,
        normal,
        uv: [u, v],
        signed_distance: d - sphere.radius,
    }
}
