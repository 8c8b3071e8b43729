//! L2 circle in space, NIST convention: L2 plane, projection, 2-D orthogonal-distance
//! circle in that plane.
use super::fit_plane::fit_plane;
use super::lsq::{covariance, minimise, Problem};
use super::{check_points, residual_variance, rms, spread};
use crate::error::CoreError;
use crate::{Point3, Vector3};
use nalgebra::{DMatrix, Matrix3, SVector, Vector2, Vector3 as V3};
use serde::Serialize;

/// A least-squares circle in space.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CircleFit {
    /// Centre (in the fitted plane).
    pub center: Point3,
    /// Unit normal of the circle's plane (the L2 plane normal; its sign is arbitrary).
    pub normal: Vector3,
    /// Radius.
    pub radius: f64,
    /// Root mean square of the in-plane residuals.
    pub rms: f64,
    /// Roundness: `max − min` of the in-plane signed residuals.
    pub roundness: f64,
    /// Number of points.
    pub n: usize,
    /// Standard uncertainty of the radius.
    pub radius_sigma: f64,
    /// Standard uncertainty of the centre in the plane: root-sum-square of its two
    /// in-plane components.
    pub center_sigma: f64,
    /// Signed in-plane residuals of the projected points (distance to the centre −
    /// radius; + outside), in input order.
    pub residuals: Vec<f64>,
    /// Covariance of (centre along `axes[0]`, along `axes[1]`, radius).
    pub covariance: DMatrix<f64>,
    /// The in-plane directions the covariance refers to.
    pub axes: [Vector3; 2],
    /// Flatness of the points about the circle's plane (`max − min` out-of-plane
    /// residual).
    pub flatness: f64,
}

impl CircleFit {
    /// Diameter `2·radius`.
    pub fn diameter(&self) -> f64 {
        2.0 * self.radius
    }
}

struct CircleProblem {
    xy: Vec<Vector2<f64>>,
    scale: f64,
}

impl Problem<3> for CircleProblem {
    type State = (Vector2<f64>, f64);
    fn residuals(&self, s: &Self::State, out: &mut Vec<f64>) -> bool {
        out.clear();
        out.extend(self.xy.iter().map(|q| (q - s.0).norm() - s.1));
        true
    }
    fn linearise(&self, s: &Self::State, f: &mut impl FnMut(f64, &SVector<f64, 3>)) {
        for q in &self.xy {
            let d = q - s.0;
            let l = d.norm();
            let u = if l > 0.0 { d / l } else { Vector2::zeros() };
            f(l - s.1, &V3::new(-u.x, -u.y, -1.0));
        }
    }
    fn apply(&self, s: &Self::State, d: &SVector<f64, 3>) -> Self::State {
        (s.0 + Vector2::new(d[0], d[1]), s.1 + d[2])
    }
    fn scale(&self) -> f64 {
        self.scale
    }
    fn magnitude(&self, s: &Self::State) -> f64 {
        // |q − c| ≈ radius.
        self.scale + s.1.abs()
    }
    fn len(&self) -> usize {
        self.xy.len()
    }
}

/// Fits a least-squares circle in space (needs 3 non-collinear points).
///
/// As NIST's reference software does: the L2 plane of the points, the points projected
/// onto it, then the 2-D orthogonal-distance circle of the projections (algebraic
/// Kåsa start, Levenberg–Marquardt refinement).
///
/// # Example
/// ```
/// use mesometry_core::fit::fit_circle;
/// use mesometry_core::Point3;
/// let pts: Vec<Point3> = (0..8).map(|i| {
///     let t = i as f64 * 0.7;
///     Point3::new(3.0 + 2.0 * t.cos(), 2.0 * t.sin(), 5.0)
/// }).collect();
/// let c = fit_circle(&pts).unwrap();
/// assert!((c.radius - 2.0).abs() < 1e-12 && (c.center - Point3::new(3.0, 0.0, 5.0)).norm() < 1e-12);
/// ```
pub fn fit_circle(points: &[Point3]) -> Result<CircleFit, CoreError> {
    check_points(points, 3)?;
    let plane = fit_plane(points).map_err(|e| match e {
        CoreError::Degenerate(_) => CoreError::Degenerate("circle fit: the points are collinear or coincide".into()),
        e => e,
    })?;
    let [u, v] = plane.axes;
    let c = plane.point;
    let n = points.len();
    let xy: Vec<Vector2<f64>> = points.iter().map(|p| Vector2::new((p - c).dot(&u), (p - c).dot(&v))).collect();
    let scale = (xy.iter().map(|q| q.norm_squared()).sum::<f64>() / n as f64).sqrt();
    // Kåsa: x² + y² = 2a·x + 2b·y + k, scaled.
    let mut ata = Matrix3::<f64>::zeros();
    let mut atb = V3::<f64>::zeros();
    for q in &xy {
        let w = q / scale;
        let row = V3::new(2.0 * w.x, 2.0 * w.y, 1.0);
        ata += row * row.transpose();
        atb += row * w.norm_squared();
    }
    let x = ata
        .cholesky()
        .map(|ch| ch.solve(&atb))
        .ok_or_else(|| CoreError::Degenerate("circle fit: singular algebraic system".into()))?;
    let a0 = Vector2::new(x[0], x[1]);
    let r0 = (x[2] + a0.norm_squared()).max(0.0).sqrt() * scale;
    let prob = CircleProblem { xy, scale };
    let sol = minimise(&prob, (a0 * scale, r0), "circle fit")?;
    let (ab, radius) = sol.state;
    let s2 = residual_variance(&sol.residuals, 3);
    let cov = covariance(&sol.jtj, s2, "circle fit")?;
    Ok(CircleFit {
        center: c + u * ab.x + v * ab.y,
        normal: plane.normal,
        radius,
        rms: rms(&sol.residuals),
        roundness: spread(&sol.residuals),
        n,
        radius_sigma: cov[(2, 2)].sqrt(),
        center_sigma: (cov[(0, 0)] + cov[(1, 1)]).sqrt(),
        covariance: DMatrix::from_fn(3, 3, |i, j| cov[(i, j)]),
        axes: [u, v],
        flatness: plane.flatness,
        residuals: sol.residuals,
    })
}
