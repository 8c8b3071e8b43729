//! Circular cylinder.
use crate::error::CoreError;
use crate::placement::Placement;
use crate::surface::{Projection, Surface, SurfaceDerivs, SurfaceKind};
use crate::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// Cylinder of `radius` about the placement axis;
/// S(u, v) = origin + r·(cos u·x + sin u·y) + v·z, u the angle from `ref_direction`,
/// v the height along the axis. The natural normal points away from the axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cylinder {
    /// Frame: axis through the origin along local z.
    pub placement: Placement,
    /// Radius (µm), > 0.
    pub radius: f64,
}

impl Cylinder {
    /// A cylinder; errors unless `radius` is finite and positive.
    ///
    /// # Example
    /// ```
    /// use mesometry_core::{Cylinder, Placement, Point3, Surface};
    /// let c = Cylinder::try_new(Placement::identity(), 100.0).unwrap();
    /// assert!((c.signed_distance(&Point3::new(0.0, 101.0, 7.0)) - 1.0).abs() < 1e-12);
    /// ```
    pub fn try_new(placement: Placement, radius: f64) -> Result<Self, CoreError> {
        if !(radius.is_finite() && radius > 0.0) {
            return Err(CoreError::InvalidGeometry(format!("cylinder radius {radius} is not positive")));
        }
        Ok(Cylinder { placement, radius })
    }
}

impl Surface for Cylinder {
    fn kind(&self) -> SurfaceKind {
        SurfaceKind::Cylinder
    }
    fn project(&self, p: &Point3) -> Projection {
        crate::query::project_cylinder(self, p)
    }
    fn eval(&self, u: f64, v: f64) -> SurfaceDerivs {
        let pl = &self.placement;
        let (s, c) = u.sin_cos();
        let r = self.radius;
        let (x, y, z) = (pl.ref_direction, pl.y_direction(), pl.axis);
        SurfaceDerivs {
            point: pl.origin + (x * c + y * s) * r + z * v,
            du: (y * c - x * s) * r,
            dv: z,
            duu: -(x * c + y * s) * r,
            duv: Vector3::zeros(),
            dvv: Vector3::zeros(),
        }
    }
    fn u_period(&self) -> Option<f64> {
        Some(TAU)
    }
}
