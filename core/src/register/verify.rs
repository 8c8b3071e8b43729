//! Verification of a registered pose: is it the one pose the data single out?
//!
//! Every number a comparison reports stands on the pose, so a pose is handed over only
//! with the evidence for it. [`verify_pose`] measures
//!
//! - **inlier fraction**: the share of the cloud used by the final least-squares pass;
//! - **coverage**: the share of the model's area with registered inliers near it;
//! - **the runner-up**: every competing pose of the global search ([`super::CoarseResult::competitors`])
//!   is refined on the same subsample as the winner, and the two are compared point by
//!   point. With `A` the points that fit (within the absolute inlier distance of their
//!   face's median deviation, see below) under
//!   the winner but not under the competitor, and `B` the reverse, the evidence for the
//!   winner is `z = (A − B) / √(A + B + 1)`, in standard errors of a count: two poses that
//!   fit equally well (a fragment that fits anywhere on a face) give `z ≈ 0`, a twin one
//!   tooth off that misplaces a keyway gives `z` of tens. Unlike a ratio of RMS values,
//!   `z` does not shrink when the cloud holds outliers, which both poses fit equally badly;
//! - **model symmetries**: a competitor whose relative motion maps the model onto itself
//!   (all but [`VerifyOptions::symmetry_fraction`] of exact model samples within τ) is an
//!   equally right answer with the same deviations, not an ambiguity; it is named in
//!   [`Verification::model_symmetries`];
//! - **held motions**: a motion the fine registration held because the cloud does not
//!   determine it ([`super::Registration::held_dofs`]) is an ambiguity unless the model
//!   itself is invariant under it (a ball's rotations), which is checked by registering
//!   the model's own exact samples.
//!
//! - **closeness of fit**: the scan's own noise is measured from the scatter of its points
//!   about their local planes (flat cells of 1 % of the model's diagonal), independently
//!   of any pose. At the right pose the face-centred robust scale of the residuals is
//!   about that noise and nearly every point on the scan's surface (points in
//!   well-filled cells, not scattered outliers) lies within 4.685 noise σ of its face's
//!   population; a wrong pose that is merely the best of a bad set fits loosely. Measured
//!   on the gear with a quarter cut away and 10 % outliers (σ 0.2 µm): right poses
//!   1.03–1.06 × the noise and 98–99 % explained; the wrong poses of principal-axes
//!   alignment 1.4–3.4 × and 59–95 %.
//!
//! The as-built demo gear (sub-voxel surface, sidewalls tilted 0.1–0.4°) explains 91 % at
//! its right pose with a residual scale 8 × its very smooth local noise: the form of an
//! as-built part is not noise, so the scale ratio is reported (and named in a warning
//! when the explained fraction fails too) but is not a criterion, and the explained
//! fraction's threshold is 80 %. These absolute checks back up the comparison with the
//! competitors; they are not yet calibrated on real scans.
//!
//! The pose is **trusted** when the registration converged, the inlier fraction, the
//! explained fraction and the coverage reach their thresholds, and no competitor that
//! is not a symmetry comes within [`VerifyOptions::min_evidence`] standard errors of the
//! winner.
use super::coarse::ScoredPose;
use super::fine::{register, RegisterOptions, Registration};
use super::ClosestFace;
use crate::error::CoreError;
use crate::model::Model;
use crate::sample::{sample_surface, SampleOptions};
use crate::{Point3, Vector3};
use nalgebra::Isometry3;
use rayon::prelude::*;
use std::collections::HashMap;

/// Thresholds and sample sizes of [`verify_pose`].
///
/// # Example
/// ```
/// use mesometry_core::register::verify::VerifyOptions;
/// let o = VerifyOptions::default();
/// assert_eq!((o.min_inlier_fraction, o.min_coverage, o.min_evidence), (0.5, 0.1, 5.0));
/// assert_eq!((o.max_scale_ratio, o.min_explained_fraction), (2.0, 0.8));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VerifyOptions {
    /// Cloud points compared between the winner and each competitor (a stride subsample):
    /// the evidence grows as the square root of their number.
    pub samples: usize,
    /// Cloud points each competitor is refined on (a stride subsample).
    pub refine_samples: usize,
    /// Exact model samples for the coverage and symmetry checks.
    pub model_samples: usize,
    /// Below this share of inliers the pose is not trusted.
    pub min_inlier_fraction: f64,
    /// Below this share of the model's area covered the pose is not trusted.
    pub min_coverage: f64,
    /// A competitor within this many standard errors of the winner (`z`, see the module
    /// documentation) makes the pose ambiguous, unless it is a model symmetry.
    pub min_evidence: f64,
    /// Share of exact model samples that a motion must keep within τ of the model to be a
    /// symmetry of it.
    pub symmetry_fraction: f64,
    /// Fine iterations spent refining each competitor on the subsample.
    pub competitor_iterations: usize,
    /// Above this ratio of the residual scale to the scan's intrinsic noise the pose is
    /// not trusted: the right pose leaves residuals about as large as the scan's own
    /// roughness, a wrong one that fits loosely leaves more.
    pub max_scale_ratio: f64,
    /// Below this share of the scan's surface points explained the pose is not trusted.
    pub min_explained_fraction: f64,
}

impl Default for VerifyOptions {
    fn default() -> Self {
        VerifyOptions {
            samples: 40_000,
            refine_samples: 6000,
            model_samples: 20_000,
            min_inlier_fraction: 0.5,
            min_coverage: 0.1,
            min_evidence: 5.0,
            symmetry_fraction: 0.995,
            competitor_iterations: 12,
            max_scale_ratio: 2.0,
            min_explained_fraction: 0.8,
        }
    }
}

/// A competing pose and how it compares with the winner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Competitor {
    /// Cloud → model transform, refined on the subsample.
    pub transform: Isometry3<f64>,
    /// Truncated RMS of the face-centred residuals (µm, truncated at the absolute inlier
    /// distance) on the subsample.
    pub score: f64,
    /// Rotation from the winner (rad).
    pub rotation_rad: f64,
    /// Translation of the model origin from the winner (µm).
    pub translation_um: f64,
    /// Evidence for the winner over this pose, `z` (standard errors; see the module
    /// documentation). Negative: this pose fits more points than the winner.
    pub evidence: f64,
    /// Whether the motion from the winner to this pose maps the model onto itself.
    pub symmetric: bool,
}

/// A rigid symmetry of the model found between two equally fitting poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Symmetry {
    /// The motion in the model frame that maps the model onto itself.
    pub motion: Isometry3<f64>,
    /// Its rotation angle (rad).
    pub angle_rad: f64,
}

/// The verification of a pose (see the [module documentation](self)). The default is the
/// verdict on no pose at all: nothing measured, not trusted.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Verification {
    /// The inlier distance τ (µm): 4.685 σ₀ of the fine registration, at least 0.2 % of
    /// the model's bounding-box diagonal.
    pub inlier_distance: f64,
    /// Inliers of the final pass over all points.
    pub inlier_fraction: f64,
    /// Share of the model's area with a registered inlier within the coverage radius.
    pub coverage: f64,
    /// Radius (µm) of the coverage test: the largest of τ, the model sample spacing and
    /// 1.5 × the spacing the inliers would have if they covered the model evenly.
    pub coverage_radius: f64,
    /// Truncated RMS of the winner's face-centred residuals (µm) on the subsample.
    pub score: f64,
    /// The best competitor that is not a model symmetry (least evidence).
    pub runner_up: Option<Competitor>,
    /// The runner-up's evidence `z`; `None` when there was no distinct competitor.
    pub ambiguity_margin: Option<f64>,
    /// Distinct poses, not related by a symmetry of the model, fit about equally.
    pub ambiguous: bool,
    /// Every competitor examined, least evidence first.
    pub competitors: Vec<Competitor>,
    /// Symmetries of the model relating the winner to equally fitting poses.
    pub model_symmetries: Vec<Symmetry>,
    /// Motions the cloud does not determine although the model is not invariant under
    /// them (names as in [`Registration::held_dofs`]).
    pub undetermined_dofs: Vec<String>,
    /// The face-centred robust scale of the residuals at the pose (µm): 1.4826 ×
    /// median |r − m_f| on the subsample, m_f the median residual of the point's face.
    pub residual_scale: f64,
    /// The scan's own noise (µm): median RMS of flat 1 %-of-diagonal cells about their
    /// planes; `None` when no cell is flat.
    pub intrinsic_noise: Option<f64>,
    /// Share of the scan's surface points (those in well-filled cells) that the pose
    /// explains: within 4.685 × the intrinsic noise (at least 0.2 % of the diagonal) of
    /// their face's median deviation.
    pub explained_fraction: f64,
    /// What is wrong or unassessed, in words.
    pub warnings: Vec<String>,
    /// The pose can be relied on (see the module documentation).
    pub trusted: bool,
}

/// Verifies the pose of `registration` (fine registration of `cloud` onto `model`, whose
/// nearest-face queries `index` answers) against the `competitors` of the global search
/// (see the [module documentation](self)). An empty `competitors` list (a start given by
/// the user) leaves the ambiguity unassessed, which a warning says.
///
/// Errors: a cloud that does not match the registration, a model without surface.
pub fn verify_pose(
    cloud: &[Point3],
    model: &Model,
    index: &dyn ClosestFace,
    registration: &Registration,
    competitors: &[ScoredPose],
    opts: &VerifyOptions,
) -> Result<Verification, CoreError> {
    if cloud.len() != registration.points || registration.inlier.len() != cloud.len() {
        return Err(CoreError::InvalidInput(format!(
            "verification: the cloud has {} points, the registration {}",
            cloud.len(),
            registration.points
        )));
    }
    let (lo, hi) = model.mesh.bounds().ok_or_else(|| CoreError::InvalidGeometry("model mesh is empty".into()))?;
    let diag = (hi - lo).norm();
    let area = model.mesh.area();
    if !(area > 0.0 && diag > 0.0) {
        return Err(CoreError::InvalidGeometry("model has no surface to verify against".into()));
    }
    let winner = registration.transform;
    let sigma = if registration.sigma0.is_finite() { registration.sigma0 } else { 0.0 };
    let tau = (TUKEY_C * sigma).max(TRUNCATION_FLOOR * diag);
    let mut warnings = Vec::new();

    let inliers = registration.inlier.iter().filter(|&&b| b).count();
    let inlier_fraction = inliers as f64 / cloud.len().max(1) as f64;

    // Exact model samples, for coverage and symmetry.
    let h = (area / opts.model_samples.max(100) as f64).sqrt();
    let model_pts = sample_surface(model, &SampleOptions { spacing: h, face_ids: false })?.points;
    let coverage_radius = tau.max(h).max(1.5 * (area / inliers.max(1) as f64).sqrt());
    let coverage = coverage_of(&model_pts, cloud, &registration.inlier, &winner, coverage_radius);

    // The scan's own noise, corrected for the bias of the smallest eigenvalue of a small
    // cell's covariance (≈ 10 points: × 1.2), sets an absolute inlier distance that a
    // loose wrong fit cannot widen, unlike σ₀.
    let intrinsic_noise = super::ppf::intrinsic_noise(cloud, 0.01 * diag).map(|s| 1.2 * s);
    let tau_abs = (TUKEY_C * intrinsic_noise.unwrap_or(0.0)).max(TRUNCATION_FLOOR * diag);
    // Winner and competitors on one subsample, each point judged against its face's
    // population (so a face offset from nominal as a whole counts as fitting).
    let stride = cloud.len().div_ceil(opts.samples.max(6)).max(1);
    let sub: Vec<Point3> = cloud.iter().step_by(stride).copied().collect();
    let refine_sub: Vec<Point3> =
        cloud.iter().step_by(cloud.len().div_ceil(opts.refine_samples.max(6)).max(1)).copied().collect();
    let reach = 10.0 * tau.max(tau_abs);
    let fits = |pose: &Isometry3<f64>| -> (Vec<bool>, f64, f64) {
        let (scale, explained, score) = face_centred(&sub, index, pose, reach, tau_abs);
        (explained, score, scale)
    };
    let (win_fit, score, residual_scale) = fits(&winner);
    let dense = super::ppf::dense_points(&sub, 0.02 * diag);
    let n_dense = dense.iter().filter(|&&b| b).count();
    let explained_fraction =
        dense.iter().zip(&win_fit).filter(|(d, f)| **d && **f).count() as f64 / n_dense.max(1) as f64;
    let refine_opts = RegisterOptions {
        max_iterations: opts.competitor_iterations.max(1),
        hold_unconstrained: true,
        final_least_squares: false,
        ..Default::default()
    };
    let distinct = |p: &Isometry3<f64>| !same_pose(p, &winner, diag);
    let mut examined: Vec<Competitor> = Vec::new();
    for c in competitors.iter().filter(|c| distinct(&c.transform)) {
        // Refined like the winner was, so that a competitor is not judged on a rougher
        // fit; a competitor that refines onto the winner is the winner.
        let pose = match register(&refine_sub, index, &c.transform, &refine_opts) {
            Ok(r) => r.transform,
            Err(_) => c.transform,
        };
        if !distinct(&pose) || examined.iter().any(|e| same_pose(&e.transform, &pose, diag)) {
            continue;
        }
        let (fit, s, _) = fits(&pose);
        let (mut a, mut b) = (0usize, 0usize);
        for (w, o) in win_fit.iter().zip(&fit) {
            match (w, o) {
                (true, false) => a += 1,
                (false, true) => b += 1,
                _ => {}
            }
        }
        let evidence = (a as f64 - b as f64) / ((a + b) as f64 + 1.0).sqrt();
        let motion = pose * winner.inverse();
        let symmetric = evidence < opts.min_evidence && is_symmetry(&model_pts, index, &motion, tau_abs, opts.symmetry_fraction);
        examined.push(Competitor {
            transform: pose,
            score: s,
            rotation_rad: winner.rotation.angle_to(&pose.rotation),
            translation_um: (pose.translation.vector - winner.translation.vector).norm(),
            evidence,
            symmetric,
        });
    }
    examined.sort_by(|x, y| x.evidence.total_cmp(&y.evidence));
    let model_symmetries: Vec<Symmetry> = examined
        .iter()
        .filter(|c| c.symmetric)
        .map(|c| {
            let motion = c.transform * winner.inverse();
            Symmetry { motion, angle_rad: motion.rotation.angle() }
        })
        .collect();
    let runner_up = examined.iter().find(|c| !c.symmetric).copied();
    let ambiguity_margin = runner_up.map(|c| c.evidence);
    let mut ambiguous = runner_up.is_some_and(|c| c.evidence < opts.min_evidence);
    if competitors.is_empty() {
        warnings.push("no global search was made (a start was given): whether another pose fits as well is not assessed".into());
    }
    if let Some(c) = runner_up.filter(|c| c.evidence < opts.min_evidence) {
        // Negative evidence: the competitor fits better (a start given in the wrong basin).
        let how = if c.evidence <= -opts.min_evidence { "fits better" } else { "fits about as well" };
        warnings.push(format!(
            "ambiguous pose: another pose {:.3}° and {:.3} µm away {how} (evidence z = {:.1} < {})",
            c.rotation_rad.to_degrees(),
            c.translation_um,
            c.evidence,
            opts.min_evidence
        ));
    }

    // Held motions: ambiguous unless the model itself is invariant under them.
    let mut undetermined_dofs = Vec::new();
    if !registration.held_dofs.is_empty() {
        let own = model_pts.iter().step_by((model_pts.len() / 2000).max(1)).copied().collect::<Vec<_>>();
        let model_held = register(&own, index, &Isometry3::identity(), &RegisterOptions { hold_unconstrained: true, max_iterations: 10, ..Default::default() })
            .map(|r| r.held_dofs)
            .unwrap_or_default();
        undetermined_dofs = registration.held_dofs.iter().filter(|d| !model_held.contains(d)).cloned().collect();
        if !undetermined_dofs.is_empty() {
            ambiguous = true;
            warnings.push(format!(
                "the cloud does not determine {} although the model is not symmetric under {}: the pose slides freely",
                undetermined_dofs.join(", "),
                if undetermined_dofs.len() == 1 { "it" } else { "them" }
            ));
        }
    }
    if !registration.converged {
        warnings.push("the fine registration did not converge".into());
    }
    if inlier_fraction < opts.min_inlier_fraction {
        warnings.push(format!(
            "only {:.1} % of the points fit the model (threshold {:.0} %)",
            100.0 * inlier_fraction,
            100.0 * opts.min_inlier_fraction
        ));
    }
    if coverage < opts.min_coverage {
        warnings.push(format!(
            "the cloud covers {:.1} % of the model's area (threshold {:.0} %)",
            100.0 * coverage,
            100.0 * opts.min_coverage
        ));
    }
    // A noise-free cloud (synthetic data) has no noise to compare with: the comparison
    // is made with at least 1e-5 of the diagonal (0.01 µm on the gear).
    let noise = intrinsic_noise.unwrap_or(0.0).max(NOISE_FLOOR * diag);
    let scale_ratio = Some(residual_scale / noise);
    let scale_ok = residual_scale <= opts.max_scale_ratio * noise;
    if !scale_ok && explained_fraction < opts.min_explained_fraction {
        warnings.push(format!(
            "the residuals ({:.3} µm, face-centred robust scale) are {} the scan's own noise ({}): the model does not fit the scan closely",
            residual_scale,
            scale_ratio.map_or("large against".to_string(), |r| format!("{r:.2} ×")),
            intrinsic_noise.map_or("not measurable".to_string(), |n| format!("{n:.3} µm"))
        ));
    }
    if explained_fraction < opts.min_explained_fraction {
        warnings.push(format!(
            "the pose explains {:.1} % of the scan's surface points (threshold {:.0} %)",
            100.0 * explained_fraction,
            100.0 * opts.min_explained_fraction
        ));
    }
    let trusted = registration.converged
        && !ambiguous
        && explained_fraction >= opts.min_explained_fraction
        && inlier_fraction >= opts.min_inlier_fraction
        && coverage >= opts.min_coverage;
    Ok(Verification {
        inlier_distance: tau,
        inlier_fraction,
        coverage,
        coverage_radius,
        score,
        runner_up,
        ambiguity_margin,
        ambiguous,
        competitors: examined,
        model_symmetries,
        undetermined_dofs,
        residual_scale,
        intrinsic_noise,
        explained_fraction,
        warnings,
        trusted,
    })
}

/// The face-centred robust scale 1.4826 × median |r − m_f| of the points' signed
/// distances r at `pose`, the truncated RMS of |r − m_f| at `tau`, (points farther than `reach` left out; m_f the median signed
/// distance of each face's points), and for each point whether |r − m_f| ≤ `tau`: a face
/// offset from nominal as a whole (a part thicker than drawn) is explained, a point off its
/// face's population is not.
fn face_centred(points: &[Point3], index: &dyn ClosestFace, pose: &Isometry3<f64>, reach: f64, tau: f64) -> (f64, Vec<bool>, f64) {
    let rs: Vec<Option<(u32, f64)>> =
        points.par_iter().map(|p| index.closest(&(pose * p), reach).map(|c| (c.face, c.signed_distance))).collect();
    let mut by_face: HashMap<u32, Vec<f64>> = HashMap::new();
    for (f, r) in rs.iter().flatten() {
        by_face.entry(*f).or_default().push(*r);
    }
    let medians: HashMap<u32, f64> = by_face
        .iter_mut()
        .map(|(f, v)| {
            let mid = v.len() / 2;
            // Faces with few points are centred at 0, as in the fine registration.
            let m = if v.len() >= 8 { *v.select_nth_unstable_by(mid, f64::total_cmp).1 } else { 0.0 };
            (*f, m)
        })
        .collect();
    let dev: Vec<Option<f64>> = rs.iter().map(|o| o.map(|(f, r)| (r - medians[&f]).abs())).collect();
    let explained = dev.iter().map(|d| d.is_some_and(|d| d <= tau)).collect();
    let score = (dev.iter().map(|d| d.unwrap_or(tau).min(tau).powi(2)).sum::<f64>() / dev.len().max(1) as f64).sqrt();
    let mut v: Vec<f64> = dev.into_iter().flatten().collect();
    if v.is_empty() {
        return (f64::INFINITY, explained, score);
    }
    let mid = v.len() / 2;
    (1.4826 * *v.select_nth_unstable_by(mid, f64::total_cmp).1, explained, score)
}

/// Tukey's cut-off in robust scales, the inlier distance in units of σ₀.
const TUKEY_C: f64 = 4.685;
/// Smallest inlier distance as a fraction of the model diagonal (≈ 1.9 µm on the gear):
/// below it a noise-free fit would make the comparison depend on rounding.
const TRUNCATION_FLOOR: f64 = 0.002;

/// Smallest noise the residual scale is compared with, as a fraction of the diagonal.
const NOISE_FLOOR: f64 = 1e-5;

/// Whether two poses are the same: within 0.5° and 0.5 % of the diagonal.
fn same_pose(a: &Isometry3<f64>, b: &Isometry3<f64>, diag: f64) -> bool {
    a.rotation.angle_to(&b.rotation) < 0.5f64.to_radians() && (a.translation.vector - b.translation.vector).norm() < 0.005 * diag
}

/// Whether `motion` (model frame) keeps all but `1 − fraction` of the exact model samples
/// within `tau` of the model.
fn is_symmetry(model_pts: &[Point3], index: &dyn ClosestFace, motion: &Isometry3<f64>, tau: f64, fraction: f64) -> bool {
    let stride = (model_pts.len() / 4000).max(1);
    let pts: Vec<&Point3> = model_pts.iter().step_by(stride).collect();
    let on = pts.par_iter().filter(|p| index.closest(&(motion * **p), tau).is_some_and(|c| c.signed_distance.abs() < tau)).count();
    on as f64 >= fraction * pts.len() as f64
}

/// Share of `model_pts` with a registered inlier within `radius`.
fn coverage_of(model_pts: &[Point3], cloud: &[Point3], inlier: &[bool], pose: &Isometry3<f64>, radius: f64) -> f64 {
    if model_pts.is_empty() {
        return 0.0;
    }
    let cell = radius;
    let key = |p: &Point3| ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64, (p.z / cell).floor() as i64);
    let mut grid: HashMap<(i64, i64, i64), Vec<Vector3>> = HashMap::new();
    for (p, _) in cloud.iter().zip(inlier).filter(|(_, &k)| k) {
        let q = pose * p;
        grid.entry(key(&q)).or_default().push(q.coords);
    }
    let r2 = radius * radius;
    let covered = model_pts
        .par_iter()
        .filter(|m| {
            let (x, y, z) = key(m);
            (-1..=1).any(|dx| {
                (-1..=1).any(|dy| {
                    (-1..=1).any(|dz| {
                        grid.get(&(x + dx, y + dy, z + dz))
                            .is_some_and(|v| v.iter().any(|q| (q - m.coords).norm_squared() <= r2))
                    })
                })
            })
        })
        .count();
    covered as f64 / model_pts.len() as f64
}
