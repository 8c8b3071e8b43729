//! Projection onto a plane: drop the local z coordinate.
use crate::shape::Plane;
use crate::surface::Projection;
use crate::Point3;

/// Exact foot point of `p` on `plane`.
pub fn project_plane(plane: &Plane, p: &Point3) -> Projection {
    let l = plane.placement.to_local(p);
    Projection {
        foot_point: p - plane.placement.axis * l.z,
        normal: plane.placement.axis,
        uv: [l.x, l.y],
        signed_distance: l.z,
    }
}
