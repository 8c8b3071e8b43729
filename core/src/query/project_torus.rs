//! Projection onto a ring torus: nearest point of the core circle, then along that
//! direction onto the tube.
use crate::shape::Torus;
use crate::surface::Projection;
use crate::{Point3, Vector3};

/// Exact foot point of `p` on `torus`. Points on the axis are equidistant from the whole
/// core circle: the documented choice is u = 0. Points on the core circle are equidistant
/// from their whole tube circle: the documented choice is v = 0 (outermost), distance −r.
pub fn project_torus(torus: &Torus, p: &Point3) -> Projection {
    let pl = &torus.placement;
    let l = pl.to_local(p);
    let rho = l.x.hypot(l.y);
    let u = if rho > 0.0 { l.y.atan2(l.x) } else { 0.0 };
    let (su, cu) = u.sin_cos();
    let e = Vector3::new(cu, su, 0.0);
    let (wr, wz) = (rho - torus.major_radius, l.z);
    let wn = wr.hypot(wz);
    let (cv, sv) = if wn > 0.0 { (wr / wn, wz / wn) } else { (1.0, 0.0) };
    let n_local = e * cv + Vector3::new(0.0, 0.0, sv);
    let foot_local = e * torus.major_radius + n_local * torus.minor_radius;
    Projection {
        foot_point: pl.to_global(&foot_local),
        normal: pl.vector_to_global(&n_local),
        uv: [u, sv.atan2(cv)],
        signed_distance: wn - torus.minor_radius,
    }
}
