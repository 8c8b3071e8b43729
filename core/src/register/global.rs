//! Registration from any pose, as one call: global search, fine registration,
//! verification — and a second look when the verification finds a better pose.
//!
//! The global search ([`coarse_align`]) ranks its candidates after a few cheap
//! refinement steps on a few hundred points; a candidate in the right basin that is not
//! yet converged there (a gear turned 0.9° from its right tooth) can score below a
//! converged wrong twin. The verification refines every competitor on thousands of points
//! and compares it with the winner point by point, so it sees such a pose for what it
//! is. [`register_from_any_pose`] then registers again from the competitor that beats the
//! winner decisively (evidence below −[`VerifyOptions::min_evidence`]) and verifies that
//! pose against the others, the old winner among them — at most
//! [`GlobalOptions::max_switches`] times. A start the user gives is never replaced: it is
//! verified against the search's poses, and a better one makes it untrusted.
use super::coarse::{coarse_align_with, CoarseOptions, CoarseResult, ScoredPose};
use super::ppf::{PpfModel, PpfOptions};
use crate::sample::{sample_surface, SampleOptions};
use super::fine::{register, RegisterOptions, Registration};
use super::verify::{verify_pose, Verification, VerifyOptions};
use super::ClosestFace;
use crate::error::CoreError;
use crate::model::Model;
use crate::Point3;
use nalgebra::Isometry3;
use std::time::Instant;

/// Where [`register_from_any_pose`] starts.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Start {
    /// The global search's best pose (the part may lie any way in the scanner).
    #[default]
    Search,
    /// A pose given by the user (cloud → model), kept as the start; the global search
    /// only supplies the poses it is verified against.
    Given(Isometry3<f64>),
}

/// Options of [`register_from_any_pose`].
#[derive(Debug, Clone, PartialEq)]
pub struct GlobalOptions {
    /// Where to start.
    pub start: Start,
    /// The global search.
    pub coarse: CoarseOptions,
    /// The fine registration.
    pub fine: RegisterOptions,
    /// The verification.
    pub verify: VerifyOptions,
    /// How many times a decisively better competitor may replace the winner (default 2).
    pub max_switches: usize,
    /// How many of the model's near-symmetries (see [`near_symmetries`]) give the winner
    /// twins to compete with (default 6; 0 = none).
    pub max_near_symmetries: usize,
}

impl Default for GlobalOptions {
    /// A search start, the default search and verification, and a fine registration that
    /// holds the motions a symmetric model leaves undetermined (as `register` and
    /// `compare` do) rather than refusing them.
    fn default() -> Self {
        GlobalOptions {
            start: Start::Search,
            coarse: CoarseOptions::default(),
            fine: RegisterOptions { hold_unconstrained: true, ..Default::default() },
            verify: VerifyOptions::default(),
            max_switches: 2,
            max_near_symmetries: 6,
        }
    }
}

/// Result of [`register_from_any_pose`].
#[derive(Debug, Clone)]
pub struct GlobalRegistration {
    /// The global search; `None` when it failed for a given start (the ambiguity is then
    /// not assessed, which the verification's warnings say).
    pub coarse: Option<CoarseResult>,
    /// The fine registration of the final pose.
    pub registration: Registration,
    /// Its verification.
    pub verification: Verification,
    /// How many times a better competitor replaced the winner.
    pub switches: usize,
    /// Seconds in the global search (for a given start too: it supplies the competitors).
    pub coarse_seconds: f64,
    /// Seconds in fine registration, every start together.
    pub fine_seconds: f64,
    /// Seconds in verification, every pose together.
    pub verify_seconds: f64,
}

/// Registers `cloud` onto `model` (nearest-face queries by `index`) from any pose, with
/// the verification of the result (see the [module documentation](self)).
///
/// Errors: those of [`coarse_align`] for a search start, of [`register`] for the first
/// fine registration (too few usable points at the pose found: [`CoreError::InvalidInput`]),
/// and of [`verify_pose`].
///
/// # Example
/// ```
/// use mesometry_core::exact::{exact_model_from_mesh, ExactOptions};
/// use mesometry_core::register::{register_from_any_pose, GlobalOptions};
/// use mesometry_core::{index::ModelIndex, sample::{sample_surface, SampleOptions}, Point3, TriMesh};
/// use nalgebra::{Isometry3, Vector3};
/// // A 100 × 60 × 20 µm block, its six faces made exact planes.
/// let (a, b, c) = (100.0, 60.0, 20.0);
/// let v = |x: f64, y: f64, z: f64| Point3::new(x, y, z);
/// let mesh = TriMesh {
///     vertices: vec![v(0., 0., 0.), v(a, 0., 0.), v(a, b, 0.), v(0., b, 0.), v(0., 0., c), v(a, 0., c), v(a, b, c), v(0., b, c)],
///     triangles: vec![[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
///                     [3, 7, 6], [3, 6, 2], [0, 4, 7], [0, 7, 3], [1, 2, 6], [1, 6, 5]],
///     face_ids: vec![],
/// };
/// let (model, _) = exact_model_from_mesh(&mesh, &[], &[], "block", &ExactOptions::default()).unwrap();
/// let index = ModelIndex::new(&model).unwrap();
/// // Sampled on its exact faces, a quarter of it cut away, turned about a tilted axis.
/// let truth = Isometry3::new(Vector3::new(30.0, -10.0, 5.0), Vector3::new(0.3, 1.2, 1.5));
/// let cloud: Vec<Point3> = sample_surface(&model, &SampleOptions { spacing: 1.0, face_ids: false })
///     .unwrap().points.into_iter().filter(|p| p.x < 75.0).map(|p| truth.inverse() * p).collect();
/// let g = register_from_any_pose(&cloud, &model, &index, &GlobalOptions::default()).unwrap();
/// let v = &g.verification;
/// // The block maps onto itself under half turns: the truth or one of its twins, with
/// // identical deviations, and the symmetries named — not an ambiguity.
/// assert!(v.trusted && !v.ambiguous && g.registration.rms < 1e-6);
/// let twin = g.registration.transform * truth.inverse();
/// assert!([0.0, std::f64::consts::PI].iter().any(|a| (twin.rotation.angle() - a).abs() < 1e-9));
/// assert!(!v.model_symmetries.is_empty());
/// ```
pub fn register_from_any_pose(
    cloud: &[Point3],
    model: &Model,
    index: &dyn ClosestFace,
    opts: &GlobalOptions,
) -> Result<GlobalRegistration, CoreError> {
    let t0 = Instant::now();
    // One point-pair table for the search and the model's near-symmetries.
    let ppf = opts.coarse.point_pairs.as_ref().and_then(|po| PpfModel::new(model, po).ok());
    let (coarse, initial) = match opts.start {
        Start::Search => {
            let c = coarse_align_with(cloud, model, index, ppf.as_ref(), &opts.coarse)?;
            let t = c.transform;
            (Some(c), t)
        }
        // The search only supplies competitors here; a model it cannot handle leaves
        // the ambiguity unassessed rather than failing a registration that can be made.
        Start::Given(t) => (coarse_align_with(cloud, model, index, ppf.as_ref(), &opts.coarse).ok(), t),
    };
    let coarse_seconds = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let mut registration = register(cloud, index, &initial, &opts.fine)?;
    let mut fine_seconds = t1.elapsed().as_secs_f64();
    let no_competitors: Vec<ScoredPose> = Vec::new();
    let mut competitors: Vec<ScoredPose> = coarse.as_ref().map_or(no_competitors, |c| c.competitors.clone());
    let t2 = Instant::now();
    // The winner's twins under the model's near-symmetries compete too: a search that
    // missed the right pose but found its twin (the gear upside down, one web arm on)
    // would otherwise see the twin win against poses that are merely worse.
    let near = match &ppf {
        Some(p) => near_symmetries_with(model, index, p, opts.max_near_symmetries),
        None => Vec::new(),
    };
    let twins = |w: &Isometry3<f64>| -> Vec<ScoredPose> {
        near.iter()
            .flat_map(|s| [s * w, s.inverse() * w])
            .map(|transform| ScoredPose { transform, score: f64::INFINITY })
            .collect()
    };
    competitors.extend(twins(&registration.transform));
    let mut verification = verify_pose(cloud, model, index, &registration, &competitors, &opts.verify)?;
    let mut verify_seconds = t2.elapsed().as_secs_f64();
    let mut switches = 0;
    while opts.start == Start::Search && switches < opts.max_switches {
        let Some(better) = verification
            .competitors
            .iter()
            .filter(|c| !c.symmetric && c.evidence <= -opts.verify.min_evidence)
            .min_by(|a, b| a.evidence.total_cmp(&b.evidence))
        else {
            break;
        };
        let t = Instant::now();
        let Ok(candidate) = register(cloud, index, &better.transform, &opts.fine) else { break };
        fine_seconds += t.elapsed().as_secs_f64();
        // The old winner becomes a competitor of the new one, and so do the new one's
        // twins.
        competitors.insert(0, ScoredPose { transform: registration.transform, score: verification.score });
        competitors.extend(twins(&candidate.transform));
        let t = Instant::now();
        let checked = verify_pose(cloud, model, index, &candidate, &competitors, &opts.verify)?;
        verify_seconds += t.elapsed().as_secs_f64();
        registration = candidate;
        verification = checked;
        switches += 1;
    }
    Ok(GlobalRegistration { coarse, registration, verification, switches, coarse_seconds, fine_seconds, verify_seconds })
}

/// Motions of the model frame that map most of the model's surface — but not
/// necessarily all — onto itself: the gear turned by one web arm, or upside down, fits
/// itself but for its keyway. A scan that covers the parts where such a twin differs
/// only partly (half the gear cut away) leaves the global search two near-equal poses;
/// these motions name where to look. Found by registering the model onto itself: the
/// point-pair votes of its own exact samples, each refined on them; kept are the
/// distinct motions (not the identity) under which at least 60 % of the samples stay
/// within 0.2 % of the diagonal of the surface, best first, at most `max`. Exact
/// symmetries are among them (the verification names those as such). Empty for a
/// model point-pair voting cannot handle.
pub fn near_symmetries(model: &Model, index: &dyn ClosestFace, max: usize) -> Vec<Isometry3<f64>> {
    match PpfModel::new(model, &PpfOptions::default()) {
        Ok(ppf) => near_symmetries_with(model, index, &ppf, max),
        Err(_) => Vec::new(),
    }
}

/// [`near_symmetries`] with the model's point-pair table built by the caller.
pub fn near_symmetries_with(model: &Model, index: &dyn ClosestFace, ppf: &PpfModel, max: usize) -> Vec<Isometry3<f64>> {
    if max == 0 {
        return Vec::new();
    }
    let Some((lo, hi)) = model.mesh.bounds() else { return Vec::new() };
    let diag = (hi - lo).norm();
    let area = model.mesh.area();
    if !(diag > 0.0 && area > 0.0) {
        return Vec::new();
    }
    let Ok(own) = sample_surface(model, &SampleOptions { spacing: (area / 20_000.0).sqrt(), face_ids: false }) else {
        return Vec::new();
    };
    let sub: Vec<Point3> = own.points.iter().step_by((own.points.len() / 800).max(1)).copied().collect();
    let tau = 0.002 * diag;
    let same = |a: &Isometry3<f64>, b: &Isometry3<f64>| {
        a.rotation.angle_to(&b.rotation) < 2f64.to_radians() && (a.translation.vector - b.translation.vector).norm() < 0.01 * diag
    };
    let refine = RegisterOptions { max_iterations: 8, hold_unconstrained: true, final_least_squares: false, ..Default::default() };
    let mut found: Vec<(f64, Isometry3<f64>)> = Vec::new();
    // The model's own samples are exact: a few references and a dozen hypotheses,
    // each briefly refined, find its near-symmetries.
    let hyps = ppf.hypotheses_with_stride(&own.points, 16);
    for h in hyps.iter().take(12) {
        if same(&h.transform, &Isometry3::identity()) {
            continue;
        }
        let Ok(r) = register(&sub, index, &h.transform, &refine) else { continue };
        let s = r.transform;
        if same(&s, &Isometry3::identity()) || found.iter().any(|(_, f)| same(f, &s)) {
            continue;
        }
        let on = sub.iter().filter(|p| index.closest(&(s * **p), tau).is_some_and(|c| c.signed_distance.abs() <= tau)).count();
        let fraction = on as f64 / sub.len().max(1) as f64;
        if fraction >= 0.6 {
            found.push((fraction, s));
        }
    }
    found.sort_by(|a, b| b.0.total_cmp(&a.0));
    found.into_iter().take(max).map(|(_, s)| s).collect()
}
