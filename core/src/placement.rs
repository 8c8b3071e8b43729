//! A right-handed orthonormal frame placing a surface in model space.
use crate::error::CoreError;
use crate::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// A right-handed orthonormal frame: an origin, the `axis` (local z) and the
/// `ref_direction` (local x); local y is `axis × ref_direction`. The STEP
/// `AXIS2_PLACEMENT_3D` convention.
///
/// # Example
/// ```
/// use mesometry_core::{Placement, Point3, Vector3};
/// let p = Placement::try_new(Point3::new(1.0, 2.0, 3.0), Vector3::z(), Vector3::x()).unwrap();
/// let local = p.to_local(&Point3::new(2.0, 2.0, 3.0));
/// assert!((local - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Placement {
    /// Origin of the local frame, model coordinates (µm).
    pub origin: Point3,
    /// Local z axis, unit length.
    pub axis: Vector3,
    /// Local x axis, unit length, orthogonal to `axis`.
    pub ref_direction: Vector3,
}

impl Default for Placement {
    fn default() -> Self {
        Self::identity()
    }
}

impl Placement {
    /// The model frame itself.
    pub fn identity() -> Self {
        Placement { origin: Point3::origin(), axis: Vector3::z(), ref_direction: Vector3::x() }
    }

    /// A frame from an origin, an axis and a reference direction. The reference direction
    /// is made orthogonal to the axis (Gram–Schmidt); both are normalised.
    ///
    /// Errors when a value is not finite, the axis is zero, or the reference direction is
    /// parallel to the axis.
    pub fn try_new(origin: Point3, axis: Vector3, ref_direction: Vector3) -> Result<Self, CoreError> {
        if !origin.iter().chain(axis.iter()).chain(ref_direction.iter()).all(|c| c.is_finite()) {
            return Err(CoreError::InvalidGeometry("placement has a non-finite component".into()));
        }
        let an = axis.norm();
        if an == 0.0 {
            return Err(CoreError::InvalidGeometry("placement axis is zero".into()));
        }
        let z = axis / an;
        let x = ref_direction - z * z.dot(&ref_direction);
        let xn = x.norm();
        if xn <= 1e-12 * ref_direction.norm().max(f64::MIN_POSITIVE) || xn == 0.0 {
            return Err(CoreError::InvalidGeometry(
                "placement reference direction is parallel to its axis".into(),
            ));
        }
        Ok(Placement { origin, axis: z, ref_direction: x / xn })
    }

    /// A frame at `origin` with the given axis and an arbitrary, deterministic reference
    /// direction (the coordinate axis least aligned with `axis`, orthogonalised).
    pub fn from_axis(origin: Point3, axis: Vector3) -> Result<Self, CoreError> {
        let a = axis.map(f64::abs);
        let r = if a.x <= a.y && a.x <= a.z {
            Vector3::x()
        } else if a.y <= a.z {
            Vector3::y()
        } else {
            Vector3::z()
        };
        Self::try_new(origin, axis, r)
    }

    /// Local y axis, `axis × ref_direction`.
    #[inline]
    pub fn y_direction(&self) -> Vector3 {
        self.axis.cross(&self.ref_direction)
    }

    /// Model-frame point → local coordinates.
    #[inline]
    pub fn to_local(&self, p: &Point3) -> Vector3 {
        let d = p - self.origin;
        Vector3::new(d.dot(&self.ref_direction), d.dot(&self.y_direction()), d.dot(&self.axis))
    }

    /// Local coordinates → model-frame point.
    #[inline]
    pub fn to_global(&self, l: &Vector3) -> Point3 {
        self.origin + self.ref_direction * l.x + self.y_direction() * l.y + self.axis * l.z
    }

    /// Local vector → model-frame vector.
    #[inline]
    pub fn vector_to_global(&self, v: &Vector3) -> Vector3 {
        self.ref_direction * v.x + self.y_direction() * v.y + self.axis * v.z
    }
}
