//! L2 cone: starts from the axis search and from the cylinder fit, then
//! Levenberg–Marquardt in a parametrisation regular at half-angle 0.
use super::fit_cylinder::{axis_candidates, SKIP_FACTOR, START_POINTS};
use super::lsq::{covariance, minimise, Problem, Solution};
use super::{
    check_points, complete_basis, principal, residual_variance, rms, spread, subsample, Principal, DEGENERATE_REL,
};
use crate::error::CoreError;
use crate::{Point3, Vector3};
use nalgebra::{DMatrix, SVector};
use serde::Serialize;

/// A least-squares cone.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConeFit {
    /// The axis point nearest the centroid of the data.
    pub point: Point3,
    /// Unit axis direction, pointing towards increasing radius.
    pub direction: Vector3,
    /// Half-angle (rad), between the axis and the generatrix; ≥ 0.
    pub half_angle: f64,
    /// Radius of the cone in the plane through `point` ⟂ the axis.
    pub radius_at_point: f64,
    /// Orthogonal distance from `point` to the cone surface, `radius_at_point·cos(half_angle)`
    /// (NIST's size parameter).
    pub distance_to_surface: f64,
    /// Root mean square of the residuals.
    pub rms: f64,
    /// Form error (conicity): `max − min` signed residual.
    pub form_error: f64,
    /// Number of points.
    pub n: usize,
    /// Standard uncertainty of the half-angle (rad).
    pub half_angle_sigma: f64,
    /// Standard uncertainty of `radius_at_point`.
    pub radius_sigma: f64,
    /// Standard uncertainty of the axis direction (rad): root-sum-square of the two
    /// tilt uncertainties.
    pub direction_sigma_rad: f64,
    /// Signed orthogonal residuals (+ outside), in input order.
    pub residuals: Vec<f64>,
    /// Covariance of (axis shift along `axes[0]`, along `axes[1]` at `point`, tilt
    /// towards `axes[0]`, towards `axes[1]`, radius at point, half-angle).
    pub covariance: DMatrix<f64>,
    /// The two directions ⟂ the axis the covariance refers to.
    pub axes: [Vector3; 2],
    /// Levenberg–Marquardt iterations of the final refinement (on all points).
    pub iterations: usize,
}

impl ConeFit {
    /// Full apex angle in degrees, `2·half_angle`.
    pub fn apex_angle_deg(&self) -> f64 {
        2.0 * self.half_angle.to_degrees()
    }
    /// The apex (`None` for a cylinder-like cone with half-angle 0).
    pub fn apex(&self) -> Option<Point3> {
        (self.half_angle > 0.0).then(|| self.point - self.direction * (self.radius_at_point / self.half_angle.tan()))
    }
}

/// Cone state: axis point, unit direction (towards increasing radius when ψ ≥ 0),
/// radius at the point, half-angle ψ.
#[derive(Debug, Clone, Copy)]
struct ConeState {
    point: Point3,
    dir: Vector3,
    r0: f64,
    psi: f64,
}

/// Largest half-angle accepted during iteration (a cone flatter than 89.9° is a plane).
const MAX_PSI: f64 = 89.9 * std::f64::consts::PI / 180.0;

struct ConeProblem<'a> {
    points: &'a [Point3],
    centroid: Point3,
    scale: f64,
}

impl Problem<6> for ConeProblem<'_> {
    type State = ConeState;
    fn residuals(&self, s: &ConeState, out: &mut Vec<f64>) -> bool {
        out.clear();
        if s.psi.is_nan() || s.psi.abs() >= MAX_PSI {
            return false;
        }
        let (sn, cs) = s.psi.sin_cos();
        out.extend(self.points.iter().map(|p| {
            let w = p - s.point;
            let z = w.dot(&s.dir);
            let rho = (w - s.dir * z).norm();
            (rho - s.r0) * cs - z * sn
        }));
        true
    }
    fn linearise(&self, s: &ConeState, f: &mut impl FnMut(f64, &SVector<f64, 6>)) {
        // Local frame: axis along z through `point`; parameters (a0, b0, α, β, r0, ψ):
        // axis through (a0, b0, 0) with direction ∝ (α, β, 1); residual
        // (ρ − r0)·cos ψ − z·sin ψ, regular at ψ = 0.
        let (u, v) = complete_basis(&s.dir);
        let (sn, cs) = s.psi.sin_cos();
        for p in self.points {
            let w = p - s.point;
            let (x, y, z) = (w.dot(&u), w.dot(&v), w.dot(&s.dir));
            let rho = (x * x + y * y).sqrt();
            let (cx, cy) = if rho > 0.0 { (x / rho, y / rho) } else { (0.0, 0.0) };
            let row = SVector::<f64, 6>::from([
                -cx * cs,
                -cy * cs,
                -cx * z * cs - x * sn,
                -cy * z * cs - y * sn,
                -cs,
                -(rho - s.r0) * sn - z * cs,
            ]);
            f((rho - s.r0) * cs - z * sn, &row);
        }
    }
    fn apply(&self, s: &ConeState, d: &SVector<f64, 6>) -> ConeState {
        let (u, v) = complete_basis(&s.dir);
        let mut dir = (s.dir + u * d[2] + v * d[3]).normalize();
        let p = s.point + u * d[0] + v * d[1];
        let mut psi = s.psi + d[5];
        let t = (self.centroid - p).dot(&dir);
        let r0 = s.r0 + d[4] + t * psi.tan();
        if psi < 0.0 {
            psi = -psi;
            dir = -dir;
        }
        ConeState { point: p + dir * (self.centroid - p).dot(&dir), dir, r0, psi }
    }
    fn scale(&self) -> f64 {
        self.scale
    }
    fn magnitude(&self, s: &ConeState) -> f64 {
        // ρ and r0 (≈ the radius) and z (≤ the data's extent, ~scale).
        self.scale + s.r0.abs()
    }
    fn len(&self) -> usize {
        self.points.len()
    }
}

/// Refines a cone start by Levenberg–Marquardt, on coordinates relative to `centroid`
/// (residual rounding `ε·size`, see the cylinder fit).
fn refine(points: &[Point3], centroid: Point3, scale: f64, s: ConeState) -> Result<Solution<ConeState, 6>, CoreError> {
    let q: Vec<Point3> = points.iter().map(|p| Point3::from(p - centroid)).collect();
    let prob = ConeProblem { points: &q, centroid: Point3::origin(), scale };
    let start = prob.apply(&ConeState { point: Point3::from(s.point - centroid), ..s }, &SVector::zeros());
    let mut sol = minimise(&prob, start, "cone fit")?;
    sol.state.point += centroid.coords;
    Ok(sol)
}

/// Cone start from an axis: least-squares line `ρ = r0 + t·z` of the distances to the
/// axis against the axial position.
fn start_from_axis(points: &[Point3], point: &Point3, dir: &Vector3) -> Option<ConeState> {
    let n = points.len() as f64;
    let (mut sz, mut szz, mut sr, mut szr) = (0.0, 0.0, 0.0, 0.0);
    for p in points {
        let w = p - point;
        let z = w.dot(dir);
        let rho = (w - dir * z).norm();
        sz += z;
        szz += z * z;
        sr += rho;
        szr += z * rho;
    }
    let det = n * szz - sz * sz;
    if det.is_nan() || det <= 0.0 {
        return None;
    }
    let t = (n * szr - sz * sr) / det;
    let r0 = (sr - t * sz) / n;
    let (dir, t) = if t < 0.0 { (-dir, -t) } else { (*dir, t) };
    Some(ConeState { point: *point, dir, r0, psi: t.atan() })
}

/// Sum of squared orthogonal residuals of a cone state (∞ outside the valid domain).
fn cone_cost(points: &[Point3], s: &ConeState) -> f64 {
    if s.psi.is_nan() || s.psi.abs() >= MAX_PSI {
        return f64::INFINITY;
    }
    let (sn, cs) = s.psi.sin_cos();
    points
        .iter()
        .map(|p| {
            let w = p - s.point;
            let z = w.dot(&s.dir);
            let e = ((w - s.dir * z).norm() - s.r0) * cs - z * sn;
            e * e
        })
        .sum()
}

/// Principal frame and length scale of a cone's points, or a typed error for coplanar
/// data.
fn cone_frame(points: &[Point3]) -> Result<(Principal, f64), CoreError> {
    check_points(points, 6)?;
    let pr = principal(points);
    if pr.values[0] <= DEGENERATE_REL * pr.values[2] {
        return Err(CoreError::Degenerate("cone fit: the points are coplanar (or collinear)".into()));
    }
    let scale = (pr.values.iter().sum::<f64>() / points.len() as f64).sqrt();
    Ok((pr, scale))
}

/// The reported cone of a converged solution: residual statistics and covariance.
fn cone_output(n: usize, sol: Solution<ConeState, 6>) -> Result<ConeFit, CoreError> {
    let s = sol.state;
    let s2 = residual_variance(&sol.residuals, 6);
    let cov = covariance(&sol.jtj, s2, "cone fit")?;
    let (u, v) = complete_basis(&s.dir);
    Ok(ConeFit {
        point: s.point,
        direction: s.dir,
        half_angle: s.psi,
        radius_at_point: s.r0,
        distance_to_surface: s.r0 * s.psi.cos(),
        rms: rms(&sol.residuals),
        form_error: spread(&sol.residuals),
        n,
        half_angle_sigma: cov[(5, 5)].sqrt(),
        radius_sigma: cov[(4, 4)].sqrt(),
        direction_sigma_rad: (cov[(2, 2)] + cov[(3, 3)]).sqrt(),
        covariance: DMatrix::from_fn(6, 6, |i, j| cov[(i, j)]),
        axes: [u, v],
        iterations: sol.iterations,
        residuals: sol.residuals,
    })
}

/// Fits a least-squares cone (needs 6 points, not all coplanar).
///
/// No starting values: one search of axis directions (a coarse hemisphere grid in the
/// principal frame, the best few grid directions refined locally, on a subsample)
/// supplies two kinds of start: directions scored by an algebraic cone fit (good for
/// wide cones), and directions scored by an algebraic circle fit — the cylinder
/// search's axes — with a linear fit of radius against axial position (good for nearly
/// cylindrical walls, e.g. a 0.3° draft). The starts are refined by Levenberg–Marquardt
/// in the parametrisation (axis point, direction, radius at the point, half-angle),
/// regular at half-angle 0, best start first, skipping starts whose sum of squares is
/// far above the best refined one; the lowest sum of squares is kept (refined on all
/// points for large sets). When the nominal cone is known (a registered part),
/// [`fit_cone_from`] refines from it directly.
///
/// # Example
/// ```
/// use mesometry_core::fit::fit_cone;
/// use mesometry_core::Point3;
/// // Cone about z with radius 10 + z·tan 30° for z in [0, 10].
/// let t = 30f64.to_radians().tan();
/// let pts: Vec<Point3> = (0..80).map(|i| {
///     let (a, z) = (i as f64 * 0.45, (i % 11) as f64);
///     Point3::new((10.0 + z * t) * a.cos(), (10.0 + z * t) * a.sin(), z)
/// }).collect();
/// let c = fit_cone(&pts).unwrap();
/// assert!((c.apex_angle_deg() - 60.0).abs() < 1e-9);
/// assert!(c.direction.z > 0.999_999);
/// ```
pub fn fit_cone(points: &[Point3]) -> Result<ConeFit, CoreError> {
    let (pr, scale) = cone_frame(points)?;
    let n = points.len();
    let large = n > 3 * START_POINTS;
    let sub = if large { subsample(points, START_POINTS) } else { Vec::new() };
    let work: &[Point3] = if large { &sub } else { points };

    // Starts with their sums of squares on `work`.
    let mut starts: Vec<(f64, ConeState)> = Vec::new();
    let (cones, _) = axis_candidates(points, &pr, scale, true, 3);
    for c in cones {
        let s = ConeState { point: c.point, dir: c.direction, r0: c.radius, psi: c.tan.atan() };
        starts.push((cone_cost(work, &s), s));
    }
    let (axes, _) = axis_candidates(points, &pr, scale, false, 2);
    for c in axes {
        if let Some(s) = start_from_axis(work, &c.point, &c.direction) {
            starts.push((cone_cost(work, &s), s));
        }
    }
    starts.retain(|(c, _)| c.is_finite());
    starts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut best: Option<Solution<ConeState, 6>> = None;
    let mut last_err = None;
    for (cost, s) in starts {
        if best.as_ref().is_some_and(|b| cost > SKIP_FACTOR * b.cost) {
            break; // sorted by cost: the rest are worse still
        }
        match refine(work, pr.centroid, scale, s) {
            Ok(sol) => {
                if best.as_ref().is_none_or(|b| sol.cost < b.cost) {
                    best = Some(sol);
                }
            }
            Err(e) => last_err = Some(e),
        }
    }
    let best = best
        .ok_or_else(|| last_err.unwrap_or_else(|| CoreError::NoConvergence("cone fit: no start converged".into())))?;
    let sol = if large { refine(points, pr.centroid, scale, best.state)? } else { best };
    cone_output(n, sol)
}

/// A start for [`fit_cone_from`]: typically the nominal cone (or cylinder, half-angle 0)
/// of a feature in the measured points' frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConeStart {
    /// A point of the axis (any; the fit reports the one nearest the data centroid).
    pub point: Point3,
    /// Axis direction (need not be unit).
    pub direction: Vector3,
    /// Radius of the cone in the plane through `point` ⟂ the axis.
    pub radius_at_point: f64,
    /// Signed half-angle (rad): the radius grows along `direction` when positive,
    /// shrinks when negative; `|half_angle| < 89.9°`.
    pub half_angle: f64,
}

impl From<&ConeFit> for ConeStart {
    fn from(f: &ConeFit) -> Self {
        ConeStart {
            point: f.point,
            direction: f.direction,
            radius_at_point: f.radius_at_point,
            half_angle: f.half_angle,
        }
    }
}

/// Least-squares cone refined from a given start (needs 6 points, not coplanar):
/// Levenberg–Marquardt on the same orthogonal residuals, in the same parametrisation
/// (regular at half-angle 0, so a nominal cylinder is a valid start), with the same
/// outputs, residuals and covariance as [`fit_cone`], but no axis search. The reported
/// direction points towards increasing radius, the half-angle is ≥ 0, as for
/// [`fit_cone`].
///
/// For callers who know the nominal surface — analyses of a registered part, whose
/// nominal drafted wall is within a fraction of its radius and a few degrees of the
/// measured one. It converges to the least-squares minimum whose basin contains the
/// start; far from the data it may find a worse local minimum or none. Without a
/// nominal, [`fit_cone`] is the choice: it needs no start and finds the global minimum of
/// the partial arcs met in practice.
///
/// Errors: too few or non-finite points, a non-finite start, a zero-length direction or
/// `|half_angle| ≥ 89.9°` ([`CoreError::InvalidInput`]), coplanar data
/// ([`CoreError::Degenerate`]), no convergence.
///
/// # Example
/// ```
/// use mesometry_core::fit::{fit_cone_from, ConeStart};
/// use mesometry_core::{Point3, Vector3};
/// // A 60° arc of the wall r = 150 + z·tan 0.3° about z, from a nominal cylinder 1 µm off.
/// let t = 0.3_f64.to_radians().tan();
/// let pts: Vec<Point3> = (0..400).map(|i| {
///     let (a, z) = (i as f64 * 0.0026, (i * 37 % 150) as f64);
///     Point3::new((150.0 + z * t) * a.cos(), (150.0 + z * t) * a.sin(), z)
/// }).collect();
/// let nominal = ConeStart { point: Point3::origin(), direction: Vector3::z(), radius_at_point: 151.0, half_angle: 0.0 };
/// let c = fit_cone_from(&pts, &nominal).unwrap();
/// assert!((c.half_angle.to_degrees() - 0.3).abs() < 1e-9);
/// assert!(c.direction.z > 0.0);
/// assert!(c.form_error < 1e-9);
/// ```
pub fn fit_cone_from(points: &[Point3], start: &ConeStart) -> Result<ConeFit, CoreError> {
    let (pr, scale) = cone_frame(points)?;
    let finite = start.point.iter().chain(start.direction.iter()).all(|c| c.is_finite())
        && start.radius_at_point.is_finite()
        && start.half_angle.is_finite();
    let norm = start.direction.norm();
    if !finite || norm == 0.0 || start.half_angle.abs() >= MAX_PSI {
        return Err(CoreError::InvalidInput(format!(
            "cone fit: invalid start (point {:?}, direction {:?}, radius {}, half-angle {} rad)",
            start.point, start.direction, start.radius_at_point, start.half_angle
        )));
    }
    let (dir, psi) = if start.half_angle < 0.0 {
        (-start.direction / norm, -start.half_angle)
    } else {
        (start.direction / norm, start.half_angle)
    };
    let s = ConeState { point: start.point, dir, r0: start.radius_at_point, psi };
    let sol = refine(points, pr.centroid, scale, s)?;
    cone_output(points.len(), sol)
}
