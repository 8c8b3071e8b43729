//! Plane.
use crate::error::CoreError;
use crate::placement::Placement;
use crate::surface::{Projection, Surface, SurfaceDerivs, SurfaceKind};
use crate::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// The plane through `placement.origin` with normal `placement.axis`;
/// S(u, v) = origin + u·ref_direction + v·(axis × ref_direction).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    /// Frame: the plane is its local z = 0, its natural normal the local z axis.
    pub placement: Placement,
}

impl Plane {
    /// The plane through `point` with (not necessarily unit) normal `normal`.
    ///
    /// # Example
    /// ```
    /// use mesometry_core::{Plane, Point3, Surface, Vector3};
    /// let p = Plane::try_new(Point3::new(0.0, 0.0, 5.0), Vector3::z()).unwrap();
    /// assert_eq!(p.signed_distance(&Point3::new(3.0, 4.0, 7.0)), 2.0);
    /// ```
    pub fn try_new(point: Point3, normal: Vector3) -> Result<Self, CoreError> {
        Ok(Plane { placement: Placement::from_axis(point, normal)? })
    }

    /// A plane with a given frame.
    pub fn from_placement(placement: Placement) -> Self {
        Plane { placement }
    }

    /// Unit normal.
    pub fn normal(&self) -> Vector3 {
        self.placement.axis
    }
}

impl Surface for Plane {
    fn kind(&self) -> SurfaceKind {
        SurfaceKind::Plane
    }
    fn project(&self, p: &Point3) -> Projection {
        crate::query::project_plane(self, p)
    }
    fn eval(&self, u: f64, v: f64) -> SurfaceDerivs {
        let pl = &self.placement;
        SurfaceDerivs {
            point: pl.origin + pl.ref_direction * u + pl.y_direction() * v,
            du: pl.ref_direction,
            dv: pl.y_direction(),
            duu: Vector3::zeros(),
            duv: Vector3::zeros(),
            dvv: Vector3::zeros(),
        }
    }
}
