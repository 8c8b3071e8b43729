//! Projection onto a cone: in the meridian plane, onto the nearer of the two generator
//! half-lines (the one through the point's azimuth and the one opposite), each clamped at
//! the apex.
use crate::shape::Cone;
use crate::surface::Projection;
use crate::{Point3, Vector3};

/// Exact global foot point of `p` on `cone`. A point on the axis has a whole circle of
/// foot points (or the apex); the documented choice is u = 0 (towards `ref_direction`).
/// At the apex the normal is that of the u generator.
pub fn project_cone(cone: &Cone, p: &Point3) -> Projection {
    let pl = &cone.placement;
    let l = pl.to_local(p);
    let rho = l.x.hypot(l.y);
    let h = l.z;
    let u0 = if rho > 0.0 { l.y.atan2(l.x) } else { 0.0 };
    let (sa, ca) = cone.half_angle.sin_cos();
    let apex = cone.apex_v();
    // Candidate generators: azimuth u0 (radial coordinate +rho) and u0 + π (−rho).
    let mut best: Option<(f64, f64, f64)> = None; // (dist², u, v)
    for (rc, u) in [(rho, u0), (-rho, u0 + std::f64::consts::PI)] {
        let mut v = (rc - cone.radius) * sa + h * ca;
        if let Some(va) = apex {
            v = if sa > 0.0 { v.max(va) } else { v.min(va) };
        }
        let fr = cone.radius + v * sa;
        let fz = v * ca;
        let d2 = (rc - fr).powi(2) + (h - fz).powi(2);
        if best.is_none_or(|b| d2 < b.0) {
            best = Some((d2, u, v));
        }
        if rho == 0.0 {
            break;
        }
    }
    let (_, mut u, v) = best.expect("one candidate at least");
    if u > std::f64::consts::PI {
        u -= std::f64::consts::TAU;
    }
    let (su, cu) = u.sin_cos();
    let e = Vector3::new(cu, su, 0.0);
    let fr = cone.radius + v * sa;
    let foot_local = e * fr + Vector3::new(0.0, 0.0, v * ca);
    let n_local = e * ca - Vector3::new(0.0, 0.0, sa);
    let normal = pl.vector_to_global(&n_local);
    Projection {
        foot_point: pl.to_global(&foot_local),
        normal,
        uv: [u, v],
        signed_distance: (l - foot_local).dot(&n_local),
    }
}
