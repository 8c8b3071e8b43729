//! L2 line in space: centroid and the principal direction of largest scatter.
use super::{check_points, principal, rms};
use crate::error::CoreError;
use crate::{Point3, Vector3};
use nalgebra::DMatrix;
use serde::Serialize;

/// A least-squares line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LineFit {
    /// A point of the line: the centroid of the data.
    pub point: Point3,
    /// Unit direction (its sign is arbitrary).
    pub direction: Vector3,
    /// Root mean square of the distances.
    pub rms: f64,
    /// Straightness: diameter of the smallest cylinder about the fitted line holding
    /// all points, `2·max distance`.
    pub straightness: f64,
    /// Number of points.
    pub n: usize,
    /// Standard uncertainty of the direction (rad): root-sum-square of the two
    /// transverse tilt uncertainties.
    pub direction_sigma_rad: f64,
    /// Distances of the points to the line (≥ 0), in input order.
    pub residuals: Vec<f64>,
    /// Covariance of (offset along `axes[0]`, offset along `axes[1]` at `point`, tilt
    /// towards `axes[0]`, tilt towards `axes[1]`), lengths and radians.
    pub covariance: DMatrix<f64>,
    /// The transverse principal directions the covariance refers to.
    pub axes: [Vector3; 2],
}

/// Fits a least-squares 3-D line (needs 2 distinct points).
///
/// The L2 line passes through the centroid along the eigenvector of the largest
/// eigenvalue of the scatter matrix (exact solution).
///
/// # Example
/// ```
/// use mesometry_core::fit::fit_line;
/// use mesometry_core::Point3;
/// let pts: Vec<Point3> = (0..5).map(|i| Point3::new(i as f64, 2.0 * i as f64, 1.0)).collect();
/// let f = fit_line(&pts).unwrap();
/// assert!((f.direction.y / f.direction.x - 2.0).abs() < 1e-12);
/// assert!(f.straightness < 1e-12);
/// ```
pub fn fit_line(points: &[Point3]) -> Result<LineFit, CoreError> {
    check_points(points, 2)?;
    let pr = principal(points);
    // Coincident points still scatter by rounding, (ε·|centroid|)² per point; 1e-24 of
    // |centroid|²·n is far above that and far below any real extent.
    let floor = 1e-24 * pr.centroid.coords.norm_squared() * points.len() as f64;
    if pr.values[2] <= floor {
        return Err(CoreError::Degenerate("line fit: all points coincide".into()));
    }
    let direction = pr.vectors[2];
    let residuals: Vec<f64> = points
        .iter()
        .map(|p| {
            let d = p - pr.centroid;
            (d - direction * d.dot(&direction)).norm()
        })
        .collect();
    let n = points.len();
    // Each point gives two transverse residual components; 4 free parameters.
    let ss: f64 = residuals.iter().map(|r| r * r).sum();
    let s2 = if 2 * n > 4 { ss / (2 * n - 4) as f64 } else { 0.0 };
    // Per transverse axis: offset variance s2/n, tilt variance s2/Σt² (centred: no
    // correlation between offset and tilt).
    let vo = s2 / n as f64;
    let vt = s2 / pr.values[2];
    let max = residuals.iter().fold(0.0f64, |m, &r| m.max(r));
    Ok(LineFit {
        point: pr.centroid,
        direction,
        rms: rms(&residuals),
        straightness: 2.0 * max,
        n,
        direction_sigma_rad: (2.0 * vt).sqrt(),
        covariance: DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&[vo, vo, vt, vt])),
        axes: [pr.vectors[0], pr.vectors[1]],
        residuals,
    })
}
