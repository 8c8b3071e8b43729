//! Sphere.
use crate::error::CoreError;
use crate::placement::Placement;
use crate::surface::{Projection, Surface, SurfaceDerivs, SurfaceKind};
use crate::Point3;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// Sphere of `radius` about the placement origin;
/// S(u, v) = origin + r·(cos v cos u·x + cos v sin u·y + sin v·z), u the longitude,
/// v ∈ [−π/2, π/2] the latitude. The natural normal points away from the centre
/// (the parametrisation is arranged so that S_u × S_v is outward).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sphere {
    /// Frame: centre at the origin; poles on the local z axis.
    pub placement: Placement,
    /// Radius (µm), > 0.
    pub radius: f64,
}

impl Sphere {
    /// A sphere; errors unless `radius` is finite and positive.
    ///
    /// # Example
    /// ```
    /// use mesometry_core::{Placement, Point3, Sphere, Surface};
    /// let s = Sphere::try_new(Placement::identity(), 793.75).unwrap();
    /// assert!((s.signed_distance(&Point3::new(0.0, 0.0, 800.0)) - 6.25).abs() < 1e-12);
    /// ```
    pub fn try_new(placement: Placement, radius: f64) -> Result<Self, CoreError> {
        if !(radius.is_finite() && radius > 0.0) {
            return Err(CoreError::InvalidGeometry(format!("sphere radius {radius} is not positive")));
        }
        Ok(Sphere { placement, radius })
    }

    /// Centre.
    pub fn center(&self) -> Point3 {
        self.placement.origin
    }
}

impl Surface for Sphere {
    fn kind(&self) -> SurfaceKind {
        SurfaceKind::Sphere
    }
    fn project(&self, p: &Point3) -> Projection {
        crate::query::project_sphere(self, p)
    }
    fn eval(&self, u: f64, v: f64) -> SurfaceDerivs {
        let pl = &self.placement;
        let (su, cu) = u.sin_cos();
        let (sv, cv) = v.sin_cos();
        let r = self.radius;
        let (x, y, z) = (pl.ref_direction, pl.y_direction(), pl.axis);
        let radial = x * (cv * cu) + y * (cv * su) + z * sv;
        SurfaceDerivs {
            point: pl.origin + radial * r,
            du: (y * cu - x * su) * (r * cv),
            dv: (x * (-sv * cu) + y * (-sv * su) + z * cv) * r,
            duu: -(x * cu + y * su) * (r * cv),
            duv: (x * su - y * cu) * (r * sv),
            dvv: -radial * r,
        }
    }
    fn u_period(&self) -> Option<f64> {
        Some(TAU)
    }
}
