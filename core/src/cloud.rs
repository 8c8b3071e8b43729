//! Point clouds: surface points in micrometres, optional normals and named scalars.
use crate::error::CoreError;
use crate::{Point3, Vector3};

/// A named per-point scalar (e.g. `deviation`, `intensity`).
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarField {
    /// Name as written to / read from files.
    pub name: String,
    /// One value per point.
    pub values: Vec<f64>,
}

/// Points (µm) with optional unit normals and any number of scalar fields.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    /// Point positions.
    pub points: Vec<Point3>,
    /// Unit normals, one per point, when known.
    pub normals: Option<Vec<Vector3>>,
    /// Extra per-point scalars.
    pub scalars: Vec<ScalarField>,
}

impl PointCloud {
    /// A cloud of bare points.
    pub fn from_points(points: Vec<Point3>) -> Self {
        PointCloud { points, normals: None, scalars: Vec::new() }
    }

    /// A cloud, checked: lengths agree, coordinates finite.
    pub fn try_new(
        points: Vec<Point3>,
        normals: Option<Vec<Vector3>>,
        scalars: Vec<ScalarField>,
    ) -> Result<Self, CoreError> {
        let c = PointCloud { points, normals, scalars };
        c.validate()?;
        Ok(c)
    }

    /// Checks lengths and finiteness of points and normals.
    pub fn validate(&self) -> Result<(), CoreError> {
        let n = self.points.len();
        if let Some(i) = self.points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(CoreError::InvalidGeometry(format!("point {i} is not finite")));
        }
        if let Some(nr) = &self.normals {
            if nr.len() != n {
                return Err(CoreError::InvalidGeometry(format!("{} normals for {n} points", nr.len())));
            }
            if let Some(i) = nr.iter().position(|v| !v.iter().all(|c| c.is_finite())) {
                return Err(CoreError::InvalidGeometry(format!("normal {i} is not finite")));
            }
        }
        for s in &self.scalars {
            if s.values.len() != n {
                return Err(CoreError::InvalidGeometry(format!(
                    "scalar '{}' has {} values for {n} points",
                    s.name,
                    s.values.len()
                )));
            }
        }
        Ok(())
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The scalar field called `name`.
    pub fn scalar(&self, name: &str) -> Option<&[f64]> {
        self.scalars.iter().find(|s| s.name == name).map(|s| s.values.as_slice())
    }

    /// Axis-aligned bounds, `None` when empty.
    pub fn bounds(&self) -> Option<(Point3, Point3)> {
        crate::mesh::bounds_of(&self.points)
    }
}
