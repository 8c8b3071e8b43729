//! Ring torus.
use crate::error::CoreError;
use crate::placement::Placement;
use crate::surface::{Projection, Surface, SurfaceDerivs, SurfaceKind};
use crate::Point3;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// Ring torus about the placement axis:
/// S(u, v) = origin + (R + r cos v)·(cos u·x + sin u·y) + r sin v·z,
/// u around the axis, v around the tube. The natural normal points out of the tube.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Torus {
    /// Frame: axis along local z, core circle in local z = 0.
    pub placement: Placement,
    /// Radius of the core circle R (µm).
    pub major_radius: f64,
    /// Radius of the tube r (µm), 0 < r < R.
    pub minor_radius: f64,
}

impl Torus {
    /// A ring torus; errors unless 0 < minor < major, both finite.
    ///
    /// # Example
    /// ```
    /// use mesometry_core::{Placement, Point3, Surface, Torus};
    /// let t = Torus::try_new(Placement::identity(), 200.0, 25.0).unwrap();
    /// assert!((t.signed_distance(&Point3::new(230.0, 0.0, 0.0)) - 5.0).abs() < 1e-12);
    /// ```
    pub fn try_new(placement: Placement, major_radius: f64, minor_radius: f64) -> Result<Self, CoreError> {
        if !(minor_radius.is_finite() && major_radius.is_finite() && minor_radius > 0.0 && minor_radius < major_radius)
        {
            return Err(CoreError::InvalidGeometry(format!(
                "torus radii R = {major_radius}, r = {minor_radius} do not satisfy 0 < r < R"
            )));
        }
        Ok(Torus { placement, major_radius, minor_radius })
    }
}

impl Surface for Torus {
    fn kind(&self) -> SurfaceKind {
        SurfaceKind::Torus
    }
    fn project(&self, p: &Point3) -> Projection {
        crate::query::project_torus(self, p)
    }
    fn eval(&self, u: f64, v: f64) -> SurfaceDerivs {
        let pl = &self.placement;
        let (su, cu) = u.sin_cos();
        let (sv, cv) = v.sin_cos();
        let (x, y, z) = (pl.ref_direction, pl.y_direction(), pl.axis);
        let (big, r) = (self.major_radius, self.minor_radius);
        let e = x * cu + y * su;
        let de = y * cu - x * su;
        let w = big + r * cv;
        SurfaceDerivs {
            point: pl.origin + e * w + z * (r * sv),
            du: de * w,
            dv: e * (-r * sv) + z * (r * cv),
            duu: -e * w,
            duv: de * (-r * sv),
            dvv: e * (-r * cv) + z * (-r * sv),
        }
    }
    fn u_period(&self) -> Option<f64> {
        Some(TAU)
    }
    fn v_period(&self) -> Option<f64> {
        Some(TAU)
    }
}
