//! Projection onto a cone: in the meridian half-plane through the point, onto the
//! generator half-line, clamped at the apex.
//!
//! Why the meridian half-plane suffices: for a surface point at height z, radius r ≥ 0 and
//! azimuth u, the squared distance to p = (ρ, u₀, h) is ρ² + r² − 2ρr·cos(u − u₀) + (h − z)²,
//! smallest at u = u₀ for every generator point. So the 3-D problem is the 2-D nearest
//! point of (ρ, h) on the half-line {(r₀ + v sin α, v cos α) : r₀ + v sin α ≥ 0}, which is
//! the orthogonal projection onto the line, clamped to the half-line's end (the apex).
use crate::shape::Cone;
use crate::surface::Projection;
use crate::{Point3, Vector3};

/// Exact global foot point of `p` on `cone`.
///
/// Documented choices where the foot point is not unique or the surface is singular:
/// - a point on the axis inside the cone has a whole circle of foot points; the choice is
///   u = 0 (the generator towards `ref_direction`);
/// - when the foot point is the apex (points in the region beyond the apex, whose
///   distance is to the apex itself), the surface has no normal there; the reported
///   normal is the unit vector from the apex to `p`, i.e. the gradient of the distance
///   (so `signed_distance = |p − apex| > 0`, these points being outside), and u is the
///   point's azimuth (0 on the axis). For `p` exactly at the apex the normal is that of
///   the u generator and the distance 0.
///
/// The result never contains NaN for finite `p`.
///
/// # Example
/// ```
/// use mesometry_core::{Cone, Placement, Point3, Surface};
/// // Apex at the origin, opening upwards at 45°.
/// let cone = Cone::try_new(Placement::identity(), 0.0, std::f64::consts::FRAC_PI_4).unwrap();
/// // Below the apex the nearest surface point is the apex itself.
/// let pr = cone.project(&Point3::new(0.0, 0.0, -3.0));
/// assert!(pr.foot_point.coords.norm() < 1e-12);
/// assert!((pr.signed_distance - 3.0).abs() < 1e-12);
/// assert!((pr.normal.z + 1.0).abs() < 1e-12);
/// // On the axis inside, the u = 0 generator is chosen: distance 5·sin 45°, inside.
/// let pr = cone.project(&Point3::new(0.0, 0.0, 5.0));
/// assert!((pr.signed_distance + 5.0 * std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
/// assert_eq!(pr.uv[0], 0.0);
/// ```
pub fn project_cone(cone: &Cone, p: &Point3) -> Projection {
    let pl = &cone.placement;
    let l = pl.to_local(p);
    let rho = l.x.hypot(l.y);
    let h = l.z;
    let (u, e) = if rho > 0.0 {
        (l.y.atan2(l.x), Vector3::new(l.x / rho, l.y / rho, 0.0))
    } else {
        (0.0, Vector3::x())
    };
    let (sa, ca) = cone.half_angle.sin_cos();
    // Generator normal in the meridian plane: S_u × S_v / |…| = e cos α − z sin α.
    let n_gen = e * ca - Vector3::new(0.0, 0.0, sa);
    // Orthogonal projection onto the full generator line.
    let v_line = (rho - cone.radius) * sa + h * ca;
    let apex_v = cone.apex_v().filter(|&va| if sa > 0.0 { v_line <= va } else { v_line >= va });
    if let Some(va) = apex_v {
        let apex_local = Vector3::new(0.0, 0.0, va * ca);
        let d = l - apex_local;
        let dist = d.norm();
        let n_local = if dist > 0.0 { d / dist } else { n_gen };
        return Projection {
            foot_point: pl.to_global(&apex_local),
            normal: pl.vector_to_global(&n_local),
            uv: [u, va],
            signed_distance: dist,
        };
    }
    // Clamp the radius against rounding just above the apex; it is ≥ 0 in exact arithmetic.
    let fr = (cone.radius + v_line * sa).max(0.0);
    let foot_local = e * fr + Vector3::new(0.0, 0.0, v_line * ca);
    Projection {
        foot_point: pl.to_global(&foot_local),
        normal: pl.vector_to_global(&n_gen),
        uv: [u, v_line],
        // Signed distance of (ρ, h) from the generator line, along its normal (cos α, −sin α).
        signed_distance: (rho - cone.radius) * ca - h * sa,
    }
}
