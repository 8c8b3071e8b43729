//! L2 plane: centroid and the least-scatter principal direction.
use super::{check_points, principal, residual_variance, rms, spread, DEGENERATE_REL};
use crate::error::CoreError;
use crate::{Point3, Vector3};
use nalgebra::DMatrix;
use serde::Serialize;

/// A least-squares plane.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlaneFit {
    /// A point of the plane: the centroid of the data.
    pub point: Point3,
    /// Unit normal (the direction of least scatter; its sign is arbitrary).
    pub normal: Vector3,
    /// Root mean square of the residuals.
    pub rms: f64,
    /// Flatness: `max − min` signed residual.
    pub flatness: f64,
    /// Number of points.
    pub n: usize,
    /// Standard uncertainty of the normal direction (rad): root-sum-square of the two
    /// tilt uncertainties.
    pub normal_sigma_rad: f64,
    /// Standard uncertainty of the plane's position along its normal at `point`.
    pub offset_sigma: f64,
    /// Signed residuals `(p − point)·normal`, in input order.
    pub residuals: Vec<f64>,
    /// Covariance of (offset along the normal, tilt towards `axes[0]`, tilt towards
    /// `axes[1]`), lengths and radians.
    pub covariance: DMatrix<f64>,
    /// The in-plane principal directions the tilts refer to (largest extent last).
    pub axes: [Vector3; 2],
}

/// Fits a least-squares plane (needs 3 non-collinear points).
///
/// The L2 plane passes through the centroid with normal the eigenvector of the least
/// eigenvalue of the scatter matrix; this is the exact solution, not an iteration.
///
/// # Example
/// ```
/// use mesometry_core::fit::fit_plane;
/// use mesometry_core::Point3;
/// let pts = [Point3::new(0.0, 0.0, 1.0), Point3::new(1.0, 0.0, 1.0),
///            Point3::new(0.0, 1.0, 1.0), Point3::new(1.0, 1.0, 1.0)];
/// let f = fit_plane(&pts).unwrap();
/// assert!((f.normal.z.abs() - 1.0).abs() < 1e-12);
/// assert!((f.point.z - 1.0).abs() < 1e-12 && f.flatness < 1e-12);
/// ```
pub fn fit_plane(points: &[Point3]) -> Result<PlaneFit, CoreError> {
    check_points(points, 3)?;
    let pr = principal(points);
    if pr.values[1] <= DEGENERATE_REL * pr.values[2] {
        return Err(CoreError::Degenerate("plane fit: the points are collinear or coincide".into()));
    }
    let normal = pr.vectors[0];
    let residuals: Vec<f64> = points.iter().map(|p| (p - pr.centroid).dot(&normal)).collect();
    let n = points.len();
    let s2 = residual_variance(&residuals, 3);
    // Centred principal frame: JᵀJ = diag(n, λ1, λ2) exactly (no correlations).
    let v = [s2 / n as f64, s2 / pr.values[1], s2 / pr.values[2]];
    Ok(PlaneFit {
        point: pr.centroid,
        normal,
        rms: rms(&residuals),
        flatness: spread(&residuals),
        n,
        normal_sigma_rad: (v[1] + v[2]).sqrt(),
        offset_sigma: v[0].sqrt(),
        covariance: DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&v)),
        axes: [pr.vectors[1], pr.vectors[2]],
        residuals,
    })
}
