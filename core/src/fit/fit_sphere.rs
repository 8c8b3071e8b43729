//! L2 sphere: algebraic start, Levenberg–Marquardt on the orthogonal distances.
use super::lsq::{covariance, minimise, Problem};
use super::{check_points, principal, residual_variance, rms, spread, DEGENERATE_REL};
use crate::error::CoreError;
use crate::{Point3, Vector3};
use nalgebra::{DMatrix, Matrix4, SVector, Vector4};
use serde::Serialize;

/// A least-squares sphere.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SphereFit {
    /// Centre.
    pub center: Point3,
    /// Radius.
    pub radius: f64,
    /// Root mean square of the residuals.
    pub rms: f64,
    /// Sphericity: `max − min` signed residual.
    pub form_error: f64,
    /// Number of points.
    pub n: usize,
    /// Standard uncertainty of the radius.
    pub radius_sigma: f64,
    /// Standard uncertainties of the centre coordinates (x, y, z).
    pub center_sigma: [f64; 3],
    /// Signed residuals `|p − center| − radius` (+ outside), in input order.
    pub residuals: Vec<f64>,
    /// Covariance of (centre x, y, z, radius).
    pub covariance: DMatrix<f64>,
}

impl SphereFit {
    /// Diameter `2·radius`.
    pub fn diameter(&self) -> f64 {
        2.0 * self.radius
    }
}

struct SphereProblem<'a> {
    points: &'a [Point3],
    scale: f64,
}

impl Problem<4> for SphereProblem<'_> {
    type State = (Point3, f64);
    fn residuals(&self, s: &Self::State, out: &mut Vec<f64>) -> bool {
        out.clear();
        out.extend(self.points.iter().map(|p| (p - s.0).norm() - s.1));
        true
    }
    fn linearise(&self, s: &Self::State, f: &mut impl FnMut(f64, &SVector<f64, 4>)) {
        for p in self.points {
            let d = p - s.0;
            let l = d.norm();
            let u = if l > 0.0 { d / l } else { Vector3::zeros() };
            f(l - s.1, &Vector4::new(-u.x, -u.y, -u.z, -1.0));
        }
    }
    fn apply(&self, s: &Self::State, d: &SVector<f64, 4>) -> Self::State {
        (s.0 + Vector3::new(d[0], d[1], d[2]), s.1 + d[3])
    }
    fn scale(&self) -> f64 {
        self.scale
    }
    fn magnitude(&self, s: &Self::State) -> f64 {
        // |p − c| ≈ radius.
        self.scale + s.1.abs()
    }
    fn len(&self) -> usize {
        self.points.len()
    }
}

/// Fits a least-squares sphere (needs 4 non-coplanar points).
///
/// Start: the algebraic fit `|q|² = 2c·q + k` (linear, centred coordinates); then
/// Levenberg–Marquardt on the orthogonal distances `|p − c| − r`.
///
/// # Example
/// ```
/// use mesometry_core::fit::fit_sphere;
/// use mesometry_core::Point3;
/// let pts = [Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0),
///            Point3::new(0.0, 0.0, 1.0), Point3::new(-1.0, 0.0, 0.0), Point3::new(0.0, 0.0, -1.0)];
/// let s = fit_sphere(&pts).unwrap();
/// assert!((s.radius - 1.0).abs() < 1e-12 && s.center.coords.norm() < 1e-12);
/// ```
pub fn fit_sphere(points: &[Point3]) -> Result<SphereFit, CoreError> {
    check_points(points, 4)?;
    let pr = principal(points);
    if pr.values[0] <= DEGENERATE_REL * pr.values[2] {
        return Err(CoreError::Degenerate("sphere fit: the points are coplanar (or collinear)".into()));
    }
    let n = points.len();
    let scale = (pr.values.iter().sum::<f64>() / n as f64).sqrt();
    // Algebraic start in centred, scaled coordinates.
    let mut ata = Matrix4::<f64>::zeros();
    let mut atb = Vector4::<f64>::zeros();
    for p in points {
        let q = (p - pr.centroid) / scale;
        let row = Vector4::new(2.0 * q.x, 2.0 * q.y, 2.0 * q.z, 1.0);
        ata += row * row.transpose();
        atb += row * q.norm_squared();
    }
    let x = ata
        .cholesky()
        .map(|c| c.solve(&atb))
        .ok_or_else(|| CoreError::Degenerate("sphere fit: singular algebraic system".into()))?;
    let c0 = Vector3::new(x[0], x[1], x[2]);
    let r0 = (x[3] + c0.norm_squared()).max(0.0).sqrt() * scale;
    // Iterate on centred coordinates: residual rounding ε·size, not ε·|p|.
    let q: Vec<Point3> = points.iter().map(|p| Point3::from(p - pr.centroid)).collect();
    let prob = SphereProblem { points: &q, scale };
    let sol = minimise(&prob, (Point3::from(c0 * scale), r0), "sphere fit")?;
    let (center, radius) = (sol.state.0 + pr.centroid.coords, sol.state.1);
    let s2 = residual_variance(&sol.residuals, 4);
    let cov = covariance(&sol.jtj, s2, "sphere fit")?;
    Ok(SphereFit {
        center,
        radius,
        rms: rms(&sol.residuals),
        form_error: spread(&sol.residuals),
        n,
        radius_sigma: cov[(3, 3)].sqrt(),
        center_sigma: [cov[(0, 0)].sqrt(), cov[(1, 1)].sqrt(), cov[(2, 2)].sqrt()],
        covariance: DMatrix::from_fn(4, 4, |i, j| cov[(i, j)]),
        residuals: sol.residuals,
    })
}
