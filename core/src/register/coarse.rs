//! Coarse alignment from any pose: a start for fine registration when nothing is known
//! about how the part lay in the scanner.
//!
//! # Method
//! 1. **Principal axes.** The covariance of the cloud and the area-weighted covariance of
//!    the model's surface (exact second moments of its tessellation — the continuum limit
//!    of sampling it uniformly) give each a centroid and three principal axes.
//! 2. **Symmetric candidates.** The principal axis whose eigenvalue stands furthest from
//!    the other two (the thin axis of a flat part such as a gear, the long axis of a rod)
//!    is mapped onto the model's, in both directions when [`CoarseOptions::flips`] is set
//!    (a part lying upside down, and PCA's sign ambiguity). The other two axes of a part
//!    with rotational symmetry are degenerate, so the rotation about the axis is searched
//!    in [`CoarseOptions::axis_steps`] equal steps. A part with no distinct axis (nearly
//!    isotropic: ball, cube) is searched over a seeded set of rotations covering SO(3).
//!    Each candidate's translation maps the cloud centroid onto the model's.
//! 3. **Robust scoring.** Every candidate is scored on a random subsample of the cloud by
//!    the truncated RMS distance to the model, `sqrt(mean(min(d², τ²)))` with `d` from
//!    [`ClosestFace::closest`] and τ = 5 % of the model's bounding-box diagonal: outliers,
//!    particles and missing surface cost at most τ² each, so they cannot outvote the points
//!    that fit. The raw candidates are ranked with 0.4·τ (cheaper queries) by successive
//!    halving: all on 64 points, the better half on 64 more, the best quarter on 128 more.
//!    The refined candidates are compared with a tighter truncation, the noise
//!    level of the best of them ([`CoarseResult::truncation`]), so that a near-twin (the
//!    gear one tooth on, or upside down) cannot hide its misfit of a few µm under τ.
//! 4. **Refinement.** The best candidates (pairwise distinct poses) get two trimmed
//!    point-to-plane iterations, the best [`CoarseOptions::refine`] of those a few more on
//!    a larger subsample, and the winner is polished until its step stalls (at most
//!    10 iterations). Each
//!    iteration is a Gauss-Newton step on the signed distances with Tukey weights on a MAD
//!    scale, so it works with outliers present. The final scores of all refined candidates
//!    are taken on the same subsample with the same truncation, so they compare.
//!
//! The search does not depend on fine registration ([`super::fine`]); its result is meant
//! to be handed to it.
use super::ppf::{PpfModel, PpfOptions};
use super::{ClosestFace, Correspondence};
use crate::error::CoreError;
use crate::mesh::TriMesh;
use crate::model::Model;
use crate::{Point3, Vector3};
use nalgebra::{Isometry3, Matrix3, Matrix6, Rotation3, SymmetricEigen, Translation3, UnitQuaternion, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::f64::consts::TAU;

/// Options of [`coarse_align`].
///
/// # Example
/// ```
/// use mesometry_core::register::CoarseOptions;
/// let o = CoarseOptions::default();
/// // The rotation step about the axis is finer than half a tooth pitch of the 62-tooth gear.
/// assert!(360.0 / o.axis_steps as f64 <= 0.5 * 360.0 / 62.0);
/// assert!(o.flips && o.samples == 2000 && o.point_pairs.is_some());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoarseOptions {
    /// Size of the random cloud subsample used for scoring and refinement (the whole cloud
    /// when it is smaller). ≥ 6.
    pub samples: usize,
    /// Rotations tried about the principal axis (equal steps over 360°), ≥ 1. The default
    /// 128 (2.81°) is finer than half a tooth pitch of the 62-tooth LIGA gear (2.90°), so
    /// one candidate always lies in the basin of the right tooth.
    pub axis_steps: usize,
    /// Also try the principal axis reversed (the part upside down). Without flips the
    /// cloud's axis is assumed to point within 90° of the model's in the common frame.
    pub flips: bool,
    /// Number of best candidates refined by robust point-to-plane iterations, ≥ 1.
    pub refine: usize,
    /// Seed of the subsample (and of the SO(3) candidates of an isotropic part).
    pub seed: u64,
    /// Point-pair-feature voting ([`super::ppf`]) for candidates that do not assume the
    /// scan covers the whole part; `None` = principal-axes candidates only.
    pub point_pairs: Option<PpfOptions>,
}

impl Default for CoarseOptions {
    fn default() -> Self {
        CoarseOptions { samples: 2000, axis_steps: 128, flips: true, refine: 6, seed: 0, point_pairs: Some(PpfOptions::default()) }
    }
}

/// A refined candidate pose of the coarse search with its score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredPose {
    /// Cloud → model transform.
    pub transform: Isometry3<f64>,
    /// Truncated RMS distance (µm) at the final truncation, on the scoring subsample.
    pub score: f64,
}

/// Result of [`coarse_align`].
#[derive(Debug, Clone, PartialEq)]
pub struct CoarseResult {
    /// The transform mapping cloud points into the model frame (p' = R·p + t).
    pub transform: Isometry3<f64>,
    /// Truncated RMS distance (µm) of the scoring subsample at `transform`,
    /// `sqrt(mean(min(d², τ_f²)))` with τ_f = [`CoarseResult::truncation`]. Lower is
    /// better; a noise-free cloud of the model scores ≈ 0, a noisy one about its noise
    /// level, and a fraction f of outliers adds about f·τ_f² under the root.
    pub score: f64,
    /// The same score of the best refined candidate whose pose differs from `transform`
    /// (by more than 1° or 1 % of the diagonal). Close to `score` means the alignment is
    /// ambiguous (a symmetric part); larger means it is unique.
    pub runner_up_score: f64,
    /// The truncation τ_f (µm) of both scores: Tukey's cut-off 4.685·σ on the robust
    /// scale σ of the best refined candidate, at least 0.2 % and at most 5 % of the
    /// model's bounding-box diagonal.
    pub truncation: f64,
    /// Number of candidate poses scored.
    pub candidates: usize,
    /// Of those, the ones from point-pair voting (0 when it was off or the model or scan
    /// gave too few oriented samples).
    pub point_pair_candidates: usize,
    /// The refined, pairwise distinct candidates, best first (the winner first): the
    /// competing poses a verification compares the winner with.
    pub competitors: Vec<ScoredPose>,
}

/// Aligns `cloud` to `model` from any initial pose (see the [module documentation](self)).
///
/// `index` answers nearest-face queries on `model` (usually a
/// [`crate::index::ModelIndex`] built on it).
///
/// Errors: fewer than 6 cloud points or a non-finite one, options out of range, a model
/// without surface area, or an index over a different number of faces than the model.
pub fn coarse_align(
    cloud: &[Point3],
    model: &Model,
    index: &dyn ClosestFace,
    opts: &CoarseOptions,
) -> Result<CoarseResult, CoreError> {
    let ppf = match &opts.point_pairs {
        Some(po) => PpfModel::new(model, po).ok(),
        None => None,
    };
    coarse_align_with(cloud, model, index, ppf.as_ref(), opts)
}

/// [`coarse_align`] with the model's point-pair table built by the caller (`None`: no
/// point-pair candidates; [`CoarseOptions::point_pairs`] is then not consulted), so
/// that one table serves several searches of the same model.
pub fn coarse_align_with(
    cloud: &[Point3],
    model: &Model,
    index: &dyn ClosestFace,
    ppf: Option<&PpfModel>,
    opts: &CoarseOptions,
) -> Result<CoarseResult, CoreError> {
    validate(cloud, model, index, opts)?;
    let (area, model_centroid, model_cov) = area_moments(&model.mesh, |_| true);
    if !(area > 0.0) {
        return Err(CoreError::InvalidGeometry("model has no surface area to align to".into()));
    }
    let (lo, hi) = model.mesh.bounds().ok_or_else(|| CoreError::InvalidGeometry("model mesh is empty".into()))?;
    let diag = (hi - lo).norm();
    let tau = 0.05 * diag;
    let (cloud_centroid, cloud_cov) = point_moments(cloud);

    // Random subsample; its prefixes are random subsamples too, used by the cheap stages.
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut order: Vec<usize> = (0..cloud.len()).collect();
    let m = opts.samples.min(cloud.len());
    for i in 0..m {
        let j = rng.random_range(i..cloud.len());
        order.swap(i, j);
    }
    let subsample: Vec<Point3> = order[..m].iter().map(|&i| cloud[i]).collect();
    let small = &subsample[..m.min(STAGE1_POINTS)];
    let medium = &subsample[..m.min(STAGE3_POINTS)];

    let rotations = candidate_rotations(&model_cov, &cloud_cov, opts, &mut rng);
    let mut candidates: Vec<Isometry3<f64>> = rotations
        .iter()
        .map(|r| {
            let t = model_centroid.coords - r * cloud_centroid.coords;
            Isometry3::from_parts(Translation3::from(t), *r)
        })
        .collect();
    // Point-pair hypotheses: starts that do not rest on the scan sharing the model's
    // centroid and axes (a partial or cluttered scan). A model too small or too curved
    // for oriented samples leaves the principal-axes candidates alone.
    let mut point_pair_candidates = 0;
    {
        if let Some(ppf) = ppf {
            let hyps = ppf.hypotheses(cloud);
            let before = candidates.len();
            candidates.extend(hyps.iter().map(|h| h.transform));
            // The votes fix a pose to within about one α bin (12°); a part with an axis of
            // near-symmetry (a gear's teeth) has twins closer than that, so the best
            // hypotheses are also tried turned about the model's distinct axis through its
            // centroid in steps of the axis search, one of which lies in the right basin.
            if let Some(axis) = distinct_axis(&model_cov) {
                for h in hyps.iter().take(SPUN_HYPOTHESES) {
                    for k in 1..=SPIN_STEPS {
                        for sign in [1.0, -1.0] {
                            let angle = sign * TAU * k as f64 / opts.axis_steps as f64;
                            let spin = Isometry3::rotation_wrt_point(UnitQuaternion::from_scaled_axis(axis * angle), model_centroid);
                            candidates.push(spin * h.transform);
                        }
                    }
                }
            }
            point_pair_candidates = candidates.len() - before;
        }
    }
    let n_candidates = candidates.len();

    // Stage 1: raw scores by successive halving — every candidate on the first points,
    // the better half on more — keeping the sum of squared truncated distances.
    let keep = (8 * opts.refine).max(32);
    // A tighter truncation for the raw poses: cheaper nearest-face queries, and the
    // candidates near the truth are within it over most of the part.
    let tau_raw = 0.4 * tau;
    let mut scored: Vec<(f64, Isometry3<f64>)> = candidates.into_iter().map(|p| (0.0, p)).collect();
    let mut done = 0;
    for (round, end) in STAGE1_ROUNDS.iter().enumerate() {
        let block = &small[done.min(small.len())..(*end).min(small.len())];
        scored.par_iter_mut().for_each(|(s, pose)| *s += truncated_sum(pose, block, index, tau_raw));
        done = *end;
        sort_by_score(&mut scored);
        if round + 1 < STAGE1_ROUNDS.len() {
            scored.truncate((scored.len() / 2).max(2 * keep));
        }
    }
    let stage2 = distinct_best(&scored, keep, diag);

    // Stage 2: two cheap refinement iterations each.
    let ctx = Refine { index, center: model_centroid, tau, diag };
    let mut refined: Vec<(f64, Isometry3<f64>)> = stage2
        .par_iter()
        .map(|pose| {
            let p = ctx.iterate(*pose, small, 2);
            (truncated_rms(&p, small, index, tau), p)
        })
        .collect();
    sort_by_score(&mut refined);
    let stage3 = distinct_best(&refined, opts.refine, diag);

    // Stage 3: more iterations on a larger subsample, then distances of the whole
    // subsample for the final comparison.
    let finals: Vec<(Isometry3<f64>, Vec<f64>)> = stage3
        .par_iter()
        .map(|pose| {
            let p = ctx.iterate(*pose, medium, STAGE3_ITERATIONS);
            let d = distances(&p, &subsample, index, tau);
            (p, d)
        })
        .collect();
    // The final truncation: the noise level of the best fit (its MAD scale, Tukey's
    // cut-off), so that the points a wrong pose leaves a few µm off count fully against
    // it, while outliers cost every candidate the same.
    let sigma = finals.iter().map(|(_, d)| mad_sigma(d)).fold(f64::INFINITY, f64::min);
    let tau_final = (TUKEY_C * sigma).max(FINAL_TRUNCATION_FLOOR * diag).min(tau);
    let rms = |d: &[f64]| (d.iter().map(|x| x.min(tau_final).powi(2)).sum::<f64>() / d.len().max(1) as f64).sqrt();
    let mut ranked: Vec<(f64, Isometry3<f64>)> = finals.iter().map(|(p, d)| (rms(d), *p)).collect();
    sort_by_score(&mut ranked);
    let best_pose = ctx.iterate(ranked[0].1, &subsample, POLISH_ITERATIONS);
    let score = rms(&distances(&best_pose, &subsample, index, tau));

    let differs = |p: &Isometry3<f64>| !same_pose(p, &best_pose, diag);
    let runner_up_score = match ranked.iter().find(|(_, p)| differs(p)) {
        Some((s, _)) => *s,
        // Every refined candidate reached the winner: the best distinct stage-2 pose,
        // scored like the others, bounds the runner-up from above.
        None => refined
            .iter()
            .find(|(_, p)| differs(p))
            .map(|(_, p)| rms(&distances(p, &subsample, index, tau)))
            .unwrap_or(tau_final),
    };
    let mut competitors = vec![ScoredPose { transform: best_pose, score }];
    for (s, p) in &ranked {
        if !competitors.iter().any(|c| same_pose(&c.transform, p, diag)) {
            competitors.push(ScoredPose { transform: *p, score: *s });
        }
    }
    Ok(CoarseResult {
        transform: best_pose,
        score,
        runner_up_score: runner_up_score.max(score),
        truncation: tau_final,
        candidates: n_candidates,
        point_pair_candidates,
        competitors,
    })
}

/// Point-pair hypotheses also tried spun about the model's distinct axis.
const SPUN_HYPOTHESES: usize = 8;
/// Spin steps (of the axis search's step) tried each way about that axis.
const SPIN_STEPS: usize = 4;

/// The model's distinct principal axis (see [`candidate_rotations`]), if it has one.
fn distinct_axis(model_cov: &Matrix3<f64>) -> Option<Vector3> {
    let (mv, me) = sorted_eigen(model_cov);
    let tiny = 1e-300;
    let r_lo = mv[1] / mv[0].max(tiny);
    let r_hi = mv[2] / mv[1].max(tiny);
    if r_lo.max(r_hi) < DISTINCT_RATIO {
        return None;
    }
    Some(me.column(if r_lo >= r_hi { 0 } else { 2 }).into_owned())
}

/// Smallest final truncation, as a fraction of the model diagonal (≈ 1.9 µm on the gear):
/// below it a noise-free fit would make the score depend on rounding.
const FINAL_TRUNCATION_FLOOR: f64 = 0.002;

/// Unsigned distances of the points mapped by `pose` to the model, `tau` where no face is
/// within `tau`.
fn distances(pose: &Isometry3<f64>, points: &[Point3], index: &dyn ClosestFace, tau: f64) -> Vec<f64> {
    points.par_iter().map(|p| index.closest(&(pose * p), tau).map_or(tau, |c| c.signed_distance.abs().min(tau))).collect()
}

/// Robust standard deviation 1.4826·median(|d|).
fn mad_sigma(d: &[f64]) -> f64 {
    if d.is_empty() {
        return f64::INFINITY;
    }
    let mut v = d.to_vec();
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    1.4826 * *m
}

/// Points scored per candidate in the first stage, at most.
const STAGE1_POINTS: usize = 256;
/// Cumulative point counts of the successive-halving rounds of the first stage.
const STAGE1_ROUNDS: [usize; 3] = [64, 128, STAGE1_POINTS];
/// Points used by the stage-3 refinement.
const STAGE3_POINTS: usize = 400;
/// Refinement iterations of each stage-3 candidate.
const STAGE3_ITERATIONS: usize = 5;
/// Iteration cap of the winner's polish.
const POLISH_ITERATIONS: usize = 10;

fn validate(cloud: &[Point3], model: &Model, index: &dyn ClosestFace, opts: &CoarseOptions) -> Result<(), CoreError> {
    if cloud.len() < 6 {
        return Err(CoreError::InvalidGeometry(format!(
            "coarse alignment needs at least 6 cloud points, got {}",
            cloud.len()
        )));
    }
    if let Some(i) = cloud.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(CoreError::InvalidGeometry(format!("cloud point {i} is not finite")));
    }
    if opts.samples < 6 {
        return Err(CoreError::InvalidGeometry(format!("samples = {} (need ≥ 6)", opts.samples)));
    }
    if opts.axis_steps == 0 || opts.axis_steps > 100_000 {
        return Err(CoreError::InvalidGeometry(format!("axis_steps = {} (need 1 … 100000)", opts.axis_steps)));
    }
    if opts.refine == 0 || opts.refine > 1000 {
        return Err(CoreError::InvalidGeometry(format!("refine = {} (need 1 … 1000)", opts.refine)));
    }
    model.validate()?;
    if model.faces.is_empty() || model.mesh.triangles.is_empty() {
        return Err(CoreError::InvalidGeometry("model has no faces to align to".into()));
    }
    if index.face_count() != model.faces.len() {
        return Err(CoreError::InconsistentModel(format!(
            "the index has {} faces but the model {}",
            index.face_count(),
            model.faces.len()
        )));
    }
    Ok(())
}

/// Area, area-weighted centroid and covariance of the triangles `keep` selects: the exact
/// moments of a uniform density on the surface. A uniform triangle (a, b, c) has centroid
/// g = (a + b + c)/3 and covariance (1/12)·Σ (vᵢ − g)(vᵢ − g)ᵀ.
pub(crate) fn area_moments(mesh: &TriMesh, keep: impl Fn(usize) -> bool) -> (f64, Point3, Matrix3<f64>) {
    let mut area = 0.0;
    let mut first = Vector3::zeros();
    let mut tris = Vec::new();
    for t in 0..mesh.triangles.len() {
        if !keep(t) {
            continue;
        }
        let [a, b, c] = mesh.triangle(t);
        let w = 0.5 * (b - a).cross(&(c - a)).norm();
        if !(w > 0.0) {
            continue;
        }
        let g = (a.coords + b.coords + c.coords) / 3.0;
        area += w;
        first += w * g;
        tris.push((w, g, [a, b, c]));
    }
    if !(area > 0.0) {
        return (0.0, Point3::origin(), Matrix3::zeros());
    }
    let centroid = first / area;
    let mut cov = Matrix3::zeros();
    for (w, g, vs) in tris {
        let dg = g - centroid;
        let mut local = Matrix3::zeros();
        for v in vs {
            let d = v.coords - g;
            local += d * d.transpose();
        }
        // Parallel-axis theorem: triangle covariance about its own centroid plus the offset.
        cov += w * (local / 12.0 + dg * dg.transpose());
    }
    (area, Point3::from(centroid), cov / area)
}

/// Centroid and covariance of points (not empty).
pub(crate) fn point_moments(points: &[Point3]) -> (Point3, Matrix3<f64>) {
    let n = points.len().max(1) as f64;
    let c = points.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let cov = points.iter().fold(Matrix3::zeros(), |s, p| {
        let d = p.coords - c;
        s + d * d.transpose()
    }) / n;
    (Point3::from(c), cov)
}

/// Eigenvalues ascending with their unit eigenvectors as columns.
pub(crate) fn sorted_eigen(cov: &Matrix3<f64>) -> ([f64; 3], Matrix3<f64>) {
    let e = SymmetricEigen::new(*cov);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let vals = idx.map(|i| e.eigenvalues[i]);
    let vecs = Matrix3::from_columns(&idx.map(|i| e.eigenvectors.column(i).normalize()));
    (vals, vecs)
}

/// Ratio of neighbouring eigenvalues below which two principal axes count as degenerate.
const DISTINCT_RATIO: f64 = 1.25;

fn candidate_rotations(
    model_cov: &Matrix3<f64>,
    cloud_cov: &Matrix3<f64>,
    opts: &CoarseOptions,
    rng: &mut ChaCha8Rng,
) -> Vec<UnitQuaternion<f64>> {
    let (mv, me) = sorted_eigen(model_cov);
    let (_, ce) = sorted_eigen(cloud_cov);
    let tiny = 1e-300;
    let r_lo = mv[1] / mv[0].max(tiny);
    let r_hi = mv[2] / mv[1].max(tiny);
    if r_lo.max(r_hi) < DISTINCT_RATIO {
        // No distinct axis: cover SO(3) with seeded uniform rotations (Shoemake), as many
        // per axis direction as the axis search would try.
        let n = 8 * opts.axis_steps;
        let mut out = vec![UnitQuaternion::identity()];
        for _ in 0..n {
            let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
            let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
            let q = nalgebra::Quaternion::new(b * (TAU * u3).cos(), a * (TAU * u2).sin(), a * (TAU * u2).cos(), b * (TAU * u3).sin());
            out.push(UnitQuaternion::from_quaternion(q));
        }
        return out;
    }
    // The distinct axis: the smallest for a flat part, the largest for an elongated one.
    let (axis, other) = if r_lo >= r_hi { (0, 1) } else { (2, 1) };
    let a_m: Vector3 = me.column(axis).into_owned();
    let u_m: Vector3 = me.column(other).into_owned();
    let a_c: Vector3 = ce.column(axis).into_owned();
    let u_c: Vector3 = ce.column(other).into_owned();
    let signs: Vec<f64> = if opts.flips { vec![1.0, -1.0] } else { vec![if a_c.dot(&a_m) >= 0.0 { 1.0 } else { -1.0 }] };
    let frame = |a: Vector3, u: Vector3| Matrix3::from_columns(&[a, u, a.cross(&u)]);
    let f_m = frame(a_m, u_m);
    let mut out = Vec::with_capacity(signs.len() * opts.axis_steps);
    for s in signs {
        let f_c = frame(s * a_c, u_c);
        let r0 = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&(f_m * f_c.transpose())));
        for k in 0..opts.axis_steps {
            let spin = UnitQuaternion::from_scaled_axis(a_m * (TAU * k as f64 / opts.axis_steps as f64));
            out.push(spin * r0);
        }
    }
    out
}

fn sort_by_score(v: &mut [(f64, Isometry3<f64>)]) {
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
}

/// Whether two poses are the same for the purpose of telling candidates apart: within 1°
/// and 1 % of the model diagonal.
fn same_pose(a: &Isometry3<f64>, b: &Isometry3<f64>, diag: f64) -> bool {
    let d = a.inverse() * b;
    d.rotation.angle() < 1f64.to_radians() && (a.translation.vector - b.translation.vector).norm() < 0.01 * diag
}

/// Up to `k` poses of a list sorted by score, skipping any that repeats a better one.
fn distinct_best(sorted: &[(f64, Isometry3<f64>)], k: usize, diag: f64) -> Vec<Isometry3<f64>> {
    let mut out: Vec<Isometry3<f64>> = Vec::with_capacity(k);
    for (_, p) in sorted {
        if out.len() == k {
            break;
        }
        if !out.iter().any(|q| same_pose(p, q, diag)) {
            out.push(*p);
        }
    }
    out
}

/// `Σ min(d², τ²)` of the points mapped by `pose`.
fn truncated_sum(pose: &Isometry3<f64>, points: &[Point3], index: &dyn ClosestFace, tau: f64) -> f64 {
    points
        .iter()
        .map(|p| match index.closest(&(pose * p), tau) {
            Some(c) => c.signed_distance.abs().min(tau).powi(2),
            None => tau * tau,
        })
        .sum()
}

/// `sqrt(mean(min(d², τ²)))` of the points mapped by `pose`.
fn truncated_rms(pose: &Isometry3<f64>, points: &[Point3], index: &dyn ClosestFace, tau: f64) -> f64 {
    (truncated_sum(pose, points, index, tau) / points.len().max(1) as f64).sqrt()
}

/// Robust point-to-plane refinement.
struct Refine<'a> {
    index: &'a dyn ClosestFace,
    /// Centre of the incremental rotations (the model centroid), for conditioning.
    center: Point3,
    tau: f64,
    diag: f64,
}

/// Tukey biweight constant in units of the MAD-based standard deviation (95 % efficiency).
const TUKEY_C: f64 = 4.685;

impl Refine<'_> {
    /// Up to `iterations` trimmed Gauss-Newton steps; stops when a step moves no point of
    /// the part by more than 1e-9 of the diagonal.
    fn iterate(&self, mut pose: Isometry3<f64>, points: &[Point3], iterations: usize) -> Isometry3<f64> {
        // The Tukey window may not close faster than the pose settles: where most points
        // already fit (the top and bottom of a flat part) their MAD is ≈ 0 while the few
        // points that still carry the error (the sidewalls) are off by about the last step.
        let mut window = self.tau;
        for _ in 0..iterations {
            let Some((next, moved)) = self.step(&pose, points, window) else { break };
            pose = next;
            if moved < 1e-9 * self.diag {
                break;
            }
            window = (4.0 * moved).min(self.tau);
        }
        pose
    }

    /// One step: the new pose and how far it moves the part (µm, at the diagonal).
    fn step(&self, pose: &Isometry3<f64>, points: &[Point3], window: f64) -> Option<(Isometry3<f64>, f64)> {
        let rows: Vec<(Vector3, Vector3, f64)> = points
            .par_iter()
            .filter_map(|p| {
                let q = pose * p;
                let c: Correspondence = self.index.closest(&q, self.tau)?;
                let (n, r) = if c.on_boundary {
                    // Beyond the face edge: point-to-point towards the boundary foot.
                    let d = q - c.foot_point;
                    let l = d.norm();
                    if !(l > 0.0) {
                        return None;
                    }
                    (d / l, l)
                } else {
                    (c.normal, c.signed_distance)
                };
                Some(((q - self.center).cross(&n), n, r))
            })
            .collect();
        if rows.len() < 6 {
            return None;
        }
        let mut abs: Vec<f64> = rows.iter().map(|r| r.2.abs()).collect();
        let mid = abs.len() / 2;
        let (_, med, _) = abs.select_nth_unstable_by(mid, f64::total_cmp);
        let sigma = 1.4826 * *med;
        // Floor: a noise-free cloud near convergence has σ → 0; keep the rounding-level
        // residuals in.
        let c = (TUKEY_C * sigma).max(window).max(1e-9 * self.diag).min(self.tau);
        let mut h = Matrix6::zeros();
        let mut g = Vector6::zeros();
        for (m, n, r) in &rows {
            let u = r / c;
            if u.abs() >= 1.0 {
                continue;
            }
            let w = (1.0 - u * u).powi(2);
            let j = Vector6::new(m.x, m.y, m.z, n.x, n.y, n.z);
            h += w * j * j.transpose();
            g += w * r * j;
        }
        // Levenberg-Marquardt-style floor on the diagonal: directions the surfaces do not
        // constrain (rotation about a cylinder's axis) get no step instead of a huge one.
        let scale = h.diagonal().max();
        if !(scale > 0.0) {
            return None;
        }
        for i in 0..6 {
            h[(i, i)] += 1e-12 * scale;
        }
        let delta = h.cholesky()?.solve(&(-g));
        let dw = Vector3::new(delta[0], delta[1], delta[2]);
        let dt = Vector3::new(delta[3], delta[4], delta[5]);
        if !(dw.iter().chain(dt.iter()).all(|x| x.is_finite())) {
            return None;
        }
        let rot = UnitQuaternion::from_scaled_axis(dw);
        // q' = c + ΔR (q − c) + Δt.
        let inc = Isometry3::from_parts(Translation3::from(self.center.coords + dt), rot)
            * Isometry3::from_parts(Translation3::from(-self.center.coords), UnitQuaternion::identity());
        // Largest displacement of a part point: rotation about the centre (lever arm ≤ the
        // diagonal) plus the translation.
        let moved = dw.norm() * self.diag + dt.norm();
        Some((inc * pose, moved))
    }
}
