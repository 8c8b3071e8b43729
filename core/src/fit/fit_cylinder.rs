//! L2 cylinder: axis-direction search, then Levenberg–Marquardt in Forbes' local
//! parametrisation. The axis search is shared with the cone fit.
use super::lsq::{covariance, minimise, Problem, Solution};
use super::{
    check_points, complete_basis, hemisphere_directions, principal, residual_variance, rms, spread, subsample,
    Principal, DEGENERATE_REL,
};
use crate::error::CoreError;
use crate::{Point3, Vector3};
use nalgebra::{DMatrix, SMatrix, SVector, Vector5};
use serde::Serialize;

/// A least-squares cylinder.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CylinderFit {
    /// The axis point nearest the centroid of the data.
    pub point: Point3,
    /// Unit axis direction (its sign is arbitrary).
    pub direction: Vector3,
    /// Radius.
    pub radius: f64,
    /// Root mean square of the residuals.
    pub rms: f64,
    /// Cylindricity: `max − min` signed residual.
    pub form_error: f64,
    /// Number of points.
    pub n: usize,
    /// Standard uncertainty of the radius.
    pub radius_sigma: f64,
    /// Standard uncertainty of the axis direction (rad): root-sum-square of the two
    /// tilt uncertainties.
    pub direction_sigma_rad: f64,
    /// Signed residuals (distance to the axis − radius; + outside), in input order.
    pub residuals: Vec<f64>,
    /// Covariance of (axis shift along `axes[0]`, along `axes[1]` at `point`, tilt
    /// towards `axes[0]`, towards `axes[1]`, radius), lengths and radians.
    pub covariance: DMatrix<f64>,
    /// The two directions ⟂ the axis the covariance refers to.
    pub axes: [Vector3; 2],
    /// Levenberg–Marquardt iterations of the final refinement (on all points).
    pub iterations: usize,
}

impl CylinderFit {
    /// Diameter `2·radius`.
    pub fn diameter(&self) -> f64 {
        2.0 * self.radius
    }
}

/// An axis-symmetric element's start: axis point, unit direction, radius at the point,
/// tangent of the half-angle (0 for a cylinder), and the sum of squared orthogonal
/// residuals of that element on the scored points.
#[derive(Debug, Clone, Copy)]
pub(crate) struct AxialStart {
    pub point: Point3,
    pub direction: Vector3,
    pub radius: f64,
    pub tan: f64,
    pub score: f64,
}

/// Algebraic fit of a circle (`cone = false`) or of a cone (`cone = true`) about an axis
/// of direction `d` through the neighbourhood of `origin`: the projected points satisfy
/// `x² + y² = 2a·x + 2b·y + c (+ e·z + f·z²)`, linear in the unknowns. `scale` makes
/// the coordinates O(1). Scored by the orthogonal residuals of the resulting element.
pub(crate) fn axial_algebraic(
    points: &[Point3],
    origin: &Point3,
    scale: f64,
    d: &Vector3,
    cone: bool,
) -> Option<AxialStart> {
    let (u, v) = complete_basis(d);
    let m = if cone { 5 } else { 3 };
    let mut ata = SMatrix::<f64, 5, 5>::zeros();
    let mut atb = Vector5::<f64>::zeros();
    let inv = 1.0 / scale;
    for p in points {
        let w = (p - origin) * inv;
        let (x, y, z) = (w.dot(&u), w.dot(&v), w.dot(d));
        let row = [x, y, 1.0, z, z * z];
        let rhs = x * x + y * y;
        // Upper triangle only (mirrored below).
        for i in 0..m {
            let ri = row[i];
            for j in i..m {
                ata[(i, j)] += ri * row[j];
            }
            atb[i] += ri * rhs;
        }
    }
    for i in 0..5 {
        for j in 0..i {
            ata[(i, j)] = ata[(j, i)];
        }
    }
    if !cone {
        for k in 3..5 {
            ata[(k, k)] = 1.0;
        }
    }
    let sol = ata.cholesky()?.solve(&atb);
    let (a, b) = (sol[0] / 2.0, sol[1] / 2.0);
    let r2 = sol[2] + a * a + b * b;
    if r2.is_nan() || r2 <= 0.0 {
        return None;
    }
    let r0 = r2.sqrt();
    let mut t = if cone { sol[3] / (2.0 * r0) } else { 0.0 };
    let mut dir = *d;
    if t < 0.0 {
        t = -t;
        dir = -dir;
    }
    let point = origin + (u * a + v * b) * scale;
    let cos = 1.0 / (1.0 + t * t).sqrt();
    let mut score = 0.0;
    for p in points {
        let w = (p - point) * inv;
        let z = w.dot(&dir);
        let rho = (w - dir * z).norm();
        let e = (rho - r0 - t * z) * cos;
        score += e * e;
    }
    let score = score * scale * scale;
    score.is_finite().then_some(AxialStart { point, direction: dir, radius: r0 * scale, tan: t, score })
}

/// Points the direction search scores on: the algebraic score is a smooth function of
/// the direction whose minima a few hundred points already place within the basin of
/// the full problem's minimum (the refinement on all points then fixes the rest).
const SEARCH_POINTS: usize = 500;
/// Directions of the coarse hemisphere grid (≈ 11° spacing), besides the principal axes.
const GRID_DIRECTIONS: usize = 160;
/// Grid minima refined locally (mutually more than [`GRID_SEPARATION`] apart).
const REFINED_MINIMA: usize = 4;
/// Minimum angle between grid directions refined locally: a little more than the grid
/// spacing, so two neighbouring grid points of one valley are refined once.
const GRID_SEPARATION_DEG: f64 = 12.0;
/// Refined directions closer than this are one minimum.
const MINIMUM_SEPARATION_DEG: f64 = 3.0;

/// Pattern search of the axis direction from `start`: tilts by `±h` towards the two
/// directions ⟂ the axis, moving to the best tilt that lowers the algebraic score and
/// halving `h` when none does, from ≈ half the grid spacing down to 0.06°. The
/// Levenberg–Marquardt refinement takes it from there; the search only has to land in
/// the right valley, at the valley's floor.
fn refine_direction(points: &[Point3], origin: &Point3, scale: f64, start: AxialStart, cone: bool) -> AxialStart {
    let mut best = start;
    let mut h = 0.1;
    while h > 1e-3 {
        let (u, v) = complete_basis(&best.direction);
        let mut step: Option<AxialStart> = None;
        for (a, b) in [(h, 0.0), (-h, 0.0), (0.0, h), (0.0, -h)] {
            let d = (best.direction + u * a + v * b).normalize();
            if let Some(c) = axial_algebraic(points, origin, scale, &d, cone) {
                if c.score < step.as_ref().map_or(best.score, |s| s.score) {
                    step = Some(c);
                }
            }
        }
        match step {
            Some(c) => best = c,
            None => h *= 0.5,
        }
    }
    best
}

/// The best few mutually distinct axis directions: the principal axes and a coarse
/// hemisphere grid in the principal frame, each scored by [`axial_algebraic`] on at most
/// [`SEARCH_POINTS`] points; the best [`REFINED_MINIMA`] distinct grid directions are
/// refined by [`refine_direction`]. Returns at most `keep` starts whose directions
/// differ by more than 3°, best first, and the number of points scored.
pub(crate) fn axis_candidates(
    points: &[Point3],
    pr: &Principal,
    scale: f64,
    cone: bool,
    keep: usize,
) -> (Vec<AxialStart>, usize) {
    let sub = subsample(points, SEARCH_POINTS);
    let mut dirs: Vec<Vector3> = pr.vectors.to_vec();
    dirs.extend(hemisphere_directions(GRID_DIRECTIONS, &pr.vectors));
    let mut cands: Vec<AxialStart> =
        dirs.iter().filter_map(|d| axial_algebraic(&sub, &pr.centroid, scale, d, cone)).collect();
    cands.sort_by(|a, b| a.score.total_cmp(&b.score));
    let distinct = |out: &[AxialStart], c: &AxialStart, deg: f64| {
        let cos_sep = deg.to_radians().cos();
        out.iter().all(|o| o.direction.dot(&c.direction).abs() < cos_sep)
    };
    let mut seeds: Vec<AxialStart> = Vec::new();
    for c in cands {
        if distinct(&seeds, &c, GRID_SEPARATION_DEG) {
            seeds.push(c);
            if seeds.len() == REFINED_MINIMA {
                break;
            }
        }
    }
    let mut refined: Vec<AxialStart> =
        seeds.into_iter().map(|c| refine_direction(&sub, &pr.centroid, scale, c, cone)).collect();
    refined.sort_by(|a, b| a.score.total_cmp(&b.score));
    let mut out: Vec<AxialStart> = Vec::new();
    for c in refined {
        if distinct(&out, &c, MINIMUM_SEPARATION_DEG) {
            out.push(c);
            if out.len() == keep {
                break;
            }
        }
    }
    (out, sub.len())
}

/// Points the starts are refined on before the winner is refined on all points.
pub(crate) const START_POINTS: usize = 1000;

/// A start whose sum of squares per point exceeds the best refined one's by this factor
/// is not refined: Levenberg–Marquardt only descends, and from a direction already at
/// the floor of its valley of the (near-geometric) algebraic score it lowers the cost by
/// far less than this — a start this much worse ends in a worse minimum.
pub(crate) const SKIP_FACTOR: f64 = 10.0;

/// State of a cylinder: axis point, unit direction, radius.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CylState {
    pub point: Point3,
    pub dir: Vector3,
    pub radius: f64,
}

struct CylinderProblem<'a> {
    points: &'a [Point3],
    centroid: Point3,
    scale: f64,
}

impl Problem<5> for CylinderProblem<'_> {
    type State = CylState;
    fn residuals(&self, s: &CylState, out: &mut Vec<f64>) -> bool {
        out.clear();
        out.extend(self.points.iter().map(|p| {
            let w = p - s.point;
            (w - s.dir * w.dot(&s.dir)).norm() - s.radius
        }));
        true
    }
    fn linearise(&self, s: &CylState, f: &mut impl FnMut(f64, &SVector<f64, 5>)) {
        // Local frame: axis along z through `point`; parameters (a0, b0, α, β, r) of
        // the axis through (a0, b0, 0) with direction ∝ (α, β, 1) (Forbes 1989).
        let (u, v) = complete_basis(&s.dir);
        for p in self.points {
            let w = p - s.point;
            let (x, y, z) = (w.dot(&u), w.dot(&v), w.dot(&s.dir));
            let rho = (x * x + y * y).sqrt();
            let (cx, cy) = if rho > 0.0 { (x / rho, y / rho) } else { (0.0, 0.0) };
            f(rho - s.radius, &SVector::<f64, 5>::from([-cx, -cy, -cx * z, -cy * z, -1.0]));
        }
    }
    fn apply(&self, s: &CylState, d: &SVector<f64, 5>) -> CylState {
        let (u, v) = complete_basis(&s.dir);
        let dir = (s.dir + u * d[2] + v * d[3]).normalize();
        let p = s.point + u * d[0] + v * d[1];
        let point = p + dir * (self.centroid - p).dot(&dir);
        CylState { point, dir, radius: s.radius + d[4] }
    }
    fn scale(&self) -> f64 {
        self.scale
    }
    fn magnitude(&self, s: &CylState) -> f64 {
        // ρ ≈ radius from the axis point near the centroid.
        self.scale + s.radius.abs()
    }
    fn len(&self) -> usize {
        self.points.len()
    }
}

/// Refines a cylinder start on `points` by Levenberg–Marquardt. The iteration runs on
/// coordinates relative to `centroid`, so the rounding of the residuals is `ε·size`,
/// not `ε·|distance from the origin|` (which would set the convergence floor for a
/// small feature far from the origin).
pub(crate) fn refine(points: &[Point3], centroid: Point3, scale: f64, s: CylState) -> Result<Solution<CylState, 5>, CoreError> {
    let q: Vec<Point3> = points.iter().map(|p| Point3::from(p - centroid)).collect();
    let prob = CylinderProblem { points: &q, centroid: Point3::origin(), scale };
    let start = prob.apply(&CylState { point: Point3::from(s.point - centroid), ..s }, &SVector::zeros());
    let mut sol = minimise(&prob, start, "cylinder fit")?;
    sol.state.point += centroid.coords;
    Ok(sol)
}

/// Best cylinder over the search's starts (state in absolute coordinates).
fn best_cylinder(points: &[Point3], pr: &Principal, scale: f64) -> Result<Solution<CylState, 5>, CoreError> {
    let (cands, scored) = axis_candidates(points, pr, scale, false, 3);
    if cands.is_empty() {
        return Err(CoreError::Degenerate("cylinder fit: no axis direction gives a circle section".into()));
    }
    // Refine the starts on a subsample (cheap), best score first, the winner on all points.
    let large = points.len() > 3 * START_POINTS;
    let sub = if large { subsample(points, START_POINTS) } else { Vec::new() };
    let work: &[Point3] = if large { &sub } else { points };
    let mut best: Option<Solution<CylState, 5>> = None;
    let mut last_err = None;
    for c in &cands {
        if let Some(b) = &best {
            if c.score / scored as f64 > SKIP_FACTOR * b.cost / work.len() as f64 {
                break; // sorted by score: the rest are worse still
            }
        }
        let s = CylState { point: c.point, dir: c.direction, radius: c.radius };
        match refine(work, pr.centroid, scale, s) {
            Ok(sol) if sol.state.radius > 0.0 => {
                if best.as_ref().is_none_or(|b| sol.cost < b.cost) {
                    best = Some(sol);
                }
            }
            Ok(_) => {}
            Err(e) => last_err = Some(e),
        }
    }
    let best = best.ok_or_else(|| {
        last_err.unwrap_or_else(|| CoreError::NoConvergence("cylinder fit: no start converged".into()))
    })?;
    if large {
        refine(points, pr.centroid, scale, best.state)
    } else {
        Ok(best)
    }
}

/// Principal frame and length scale of a cylinder's points, or a typed error for
/// collinear data.
fn cylinder_frame(points: &[Point3]) -> Result<(Principal, f64), CoreError> {
    check_points(points, 5)?;
    let pr = principal(points);
    if pr.values[1] <= DEGENERATE_REL * pr.values[2] {
        return Err(CoreError::Degenerate("cylinder fit: the points are collinear or coincide".into()));
    }
    let scale = (pr.values.iter().sum::<f64>() / points.len() as f64).sqrt();
    Ok((pr, scale))
}

/// The reported cylinder of a converged solution: residual statistics and covariance.
fn cylinder_output(n: usize, sol: Solution<CylState, 5>) -> Result<CylinderFit, CoreError> {
    let s2 = residual_variance(&sol.residuals, 5);
    let cov = covariance(&sol.jtj, s2, "cylinder fit")?;
    let (u, v) = complete_basis(&sol.state.dir);
    Ok(CylinderFit {
        point: sol.state.point,
        direction: sol.state.dir,
        radius: sol.state.radius,
        rms: rms(&sol.residuals),
        form_error: spread(&sol.residuals),
        n,
        radius_sigma: cov[(4, 4)].sqrt(),
        direction_sigma_rad: (cov[(2, 2)] + cov[(3, 3)]).sqrt(),
        covariance: DMatrix::from_fn(5, 5, |i, j| cov[(i, j)]),
        axes: [u, v],
        iterations: sol.iterations,
        residuals: sol.residuals,
    })
}

/// Fits a least-squares cylinder (needs 5 points, not all collinear or coincident).
///
/// No starting values: the axis direction is searched over a coarse hemisphere grid in
/// the data's principal frame (plus the principal axes), each direction scored by an
/// algebraic circle fit of (a subsample of) the points projected along it; the best few
/// distinct grid directions are refined by a local search of that score, and the
/// resulting starts are refined by Levenberg–Marquardt on the full 5-parameter problem
/// (on a subsample first for large sets, skipping starts whose score is far above the
/// best refined cost), keeping the lowest sum of squares. Works for short, partial-arc
/// cylinders as well as long ones. When the nominal cylinder is known (a registered
/// part), [`fit_cylinder_from`] refines from it directly.
///
/// # Example
/// ```
/// use mesometry_core::fit::fit_cylinder;
/// use mesometry_core::Point3;
/// // A half-circle bore section of radius 100, 20 high, axis along z through (5, 0, 0).
/// let pts: Vec<Point3> = (0..60).map(|i| {
///     let t = std::f64::consts::PI * (i % 20) as f64 / 19.0;
///     Point3::new(5.0 + 100.0 * t.cos(), 100.0 * t.sin(), 10.0 * (i / 20) as f64)
/// }).collect();
/// let c = fit_cylinder(&pts).unwrap();
/// assert!((c.radius - 100.0).abs() < 1e-9);
/// assert!(c.direction.z.abs() > 1.0 - 1e-12);
/// assert!((c.point - Point3::new(5.0, 0.0, 10.0)).norm() < 1e-9);
/// ```
pub fn fit_cylinder(points: &[Point3]) -> Result<CylinderFit, CoreError> {
    let (pr, scale) = cylinder_frame(points)?;
    let sol = best_cylinder(points, &pr, scale)?;
    cylinder_output(points.len(), sol)
}

/// A start for [`fit_cylinder_from`]: typically the nominal cylinder of a feature in
/// the measured points' frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CylinderStart {
    /// A point of the axis (any; the fit reports the one nearest the data centroid).
    pub point: Point3,
    /// Axis direction (need not be unit; its sign is irrelevant).
    pub direction: Vector3,
    /// Radius (> 0).
    pub radius: f64,
}

impl From<&CylinderFit> for CylinderStart {
    fn from(f: &CylinderFit) -> Self {
        CylinderStart { point: f.point, direction: f.direction, radius: f.radius }
    }
}

/// Least-squares cylinder refined from a given start (needs 5 points, not collinear):
/// Levenberg–Marquardt on the same orthogonal residuals, with the same outputs,
/// residuals and covariance as [`fit_cylinder`], but no axis search.
///
/// For callers who know the nominal surface — analyses of a registered part, where the
/// nominal cylinder is within a fraction of its radius of the measured one. It converges
/// to the least-squares minimum whose basin contains the start; far from the data it may
/// find a worse local minimum or none. Without a nominal, [`fit_cylinder`] is the choice:
/// it needs no start and finds the global minimum of the partial arcs met in practice.
///
/// Errors: too few or non-finite points, a non-finite or zero-length direction or a
/// non-positive radius ([`CoreError::InvalidInput`]), collinear data or a solution with
/// a non-positive radius ([`CoreError::Degenerate`]), no convergence.
///
/// # Example
/// ```
/// use mesometry_core::fit::{fit_cylinder_from, CylinderStart};
/// use mesometry_core::{Point3, Vector3};
/// // A 60° arc of radius 150 about z through (5, 0, 0), 40 high; nominal 2 µm off.
/// let pts: Vec<Point3> = (0..120).map(|i| {
///     let t = (60.0 * (i % 30) as f64 / 29.0f64).to_radians();
///     Point3::new(5.0 + 150.0 * t.cos(), 150.0 * t.sin(), 10.0 * (i / 30) as f64)
/// }).collect();
/// let nominal = CylinderStart { point: Point3::new(6.0, 1.0, 0.0), direction: Vector3::z(), radius: 152.0 };
/// let c = fit_cylinder_from(&pts, &nominal).unwrap();
/// assert!((c.radius - 150.0).abs() < 1e-9);
/// assert!(c.direction.z.abs() > 1.0 - 1e-12);
/// assert!((c.point - Point3::new(5.0, 0.0, 15.0)).norm() < 1e-9);
/// ```
pub fn fit_cylinder_from(points: &[Point3], start: &CylinderStart) -> Result<CylinderFit, CoreError> {
    let (pr, scale) = cylinder_frame(points)?;
    let finite = start.point.iter().chain(start.direction.iter()).all(|c| c.is_finite());
    let norm = start.direction.norm();
    if !finite || norm == 0.0 || !start.radius.is_finite() || start.radius <= 0.0 {
        return Err(CoreError::InvalidInput(format!(
            "cylinder fit: invalid start (point {:?}, direction {:?}, radius {})",
            start.point, start.direction, start.radius
        )));
    }
    let s = CylState { point: start.point, dir: start.direction / norm, radius: start.radius };
    let sol = refine(points, pr.centroid, scale, s)?;
    if sol.state.radius.is_nan() || sol.state.radius <= 0.0 {
        return Err(CoreError::Degenerate("cylinder fit: the refinement ran to a non-positive radius".into()));
    }
    cylinder_output(points.len(), sol)
}
