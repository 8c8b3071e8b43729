//! Circular cone (one nappe).
use crate::error::CoreError;
use crate::placement::Placement;
use crate::surface::{Projection, Surface, SurfaceDerivs, SurfaceKind};
use crate::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, TAU};

/// Cone about the placement axis with radius `radius` in the plane z = 0 and signed
/// `half_angle` α between a generator and the axis:
/// S(u, v) = origin + (r + v sin α)·(cos u·x + sin u·y) + v cos α·z,
/// v the distance along the generator. α > 0 widens towards +z, α < 0 narrows; the apex
/// is at v = −r / sin α and the surface is the nappe on which r + v sin α ≥ 0. The
/// natural normal points away from the axis (undefined at the apex; see
/// [`crate::query::project_cone`] for the choice made there). α = 0 is a cylinder.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cone {
    /// Frame: axis along local z, reference circle in local z = 0.
    pub placement: Placement,
    /// Radius of the reference circle (µm), ≥ 0.
    pub radius: f64,
    /// Signed half apex angle, radians, |α| < π/2.
    pub half_angle: f64,
}

impl Cone {
    /// A cone; errors unless `radius ≥ 0`, `|half_angle| < π/2`, and not both zero.
    ///
    /// # Example
    /// ```
    /// use mesometry_core::{Cone, Placement, Point3, Surface};
    /// let c = Cone::try_new(Placement::identity(), 100.0, 0.01).unwrap();
    /// // On the reference circle the distance is zero.
    /// assert!(c.signed_distance(&Point3::new(100.0, 0.0, 0.0)).abs() < 1e-12);
    /// ```
    pub fn try_new(placement: Placement, radius: f64, half_angle: f64) -> Result<Self, CoreError> {
        if !(radius.is_finite() && radius >= 0.0) {
            return Err(CoreError::InvalidGeometry(format!("cone radius {radius} is not a finite non-negative number")));
        }
        if !(half_angle.is_finite() && half_angle.abs() < FRAC_PI_2) {
            return Err(CoreError::InvalidGeometry(format!(
                "cone half angle {half_angle} rad is not within (−π/2, π/2)"
            )));
        }
        if radius == 0.0 && half_angle == 0.0 {
            return Err(CoreError::InvalidGeometry("cone with zero radius and zero angle".into()));
        }
        Ok(Cone { placement, radius, half_angle })
    }

    /// Generator parameter of the apex, `None` for α = 0.
    pub fn apex_v(&self) -> Option<f64> {
        let s = self.half_angle.sin();
        (s != 0.0).then(|| -self.radius / s)
    }

    /// Apex point, `None` for α = 0.
    pub fn apex(&self) -> Option<Point3> {
        self.apex_v().map(|v| self.placement.origin + self.placement.axis * (v * self.half_angle.cos()))
    }

    /// Radius at generator parameter v.
    pub fn radius_at(&self, v: f64) -> f64 {
        self.radius + v * self.half_angle.sin()
    }
}

impl Surface for Cone {
    fn kind(&self) -> SurfaceKind {
        SurfaceKind::Cone
    }
    fn project(&self, p: &Point3) -> Projection {
        crate::query::project_cone(self, p)
    }
    fn eval(&self, u: f64, v: f64) -> SurfaceDerivs {
        let pl = &self.placement;
        let (su, cu) = u.sin_cos();
        let (sa, ca) = self.half_angle.sin_cos();
        let (x, y, z) = (pl.ref_direction, pl.y_direction(), pl.axis);
        let e = x * cu + y * su;
        let de = y * cu - x * su;
        let rv = self.radius + v * sa;
        SurfaceDerivs {
            point: pl.origin + e * rv + z * (v * ca),
            du: de * rv,
            dv: e * sa + z * ca,
            duu: -e * rv,
            duv: de * sa,
            dvv: Vector3::zeros(),
        }
    }
    fn u_period(&self) -> Option<f64> {
        Some(TAU)
    }
}
