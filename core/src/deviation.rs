//! Deviation of a registered cloud from its model: the signed normal distance of every
//! point to the exact surface of its nearest face, and its statistics overall, per face
//! and per feature.
//!
//! Sign convention (the metrology one, and the paper's error maps): a **positive**
//! deviation means the measured point lies *outside* the nominal material — the as-built
//! surface stands proud of the drawing (extra material); a negative one means material is
//! missing.
//!
//! Statistics are in micrometres. The standard deviation is the sample one (divisor
//! n − 1; 0 for a single point). Percentiles follow the *linear interpolation between
//! closest ranks* convention (Hyndman & Fan type 7, the default of R, NumPy and
//! spreadsheet `PERCENTILE`): for sorted values x₀ ≤ … ≤ x_{n−1} and p ∈ [0, 1], with
//! h = (n − 1)·p, P(p) = x_⌊h⌋ + (h − ⌊h⌋)·(x_⌊h⌋+1 − x_⌊h⌋). So P(0) is the minimum,
//! P(1) the maximum, and P(0.5) the usual median.
use crate::model::Model;
use crate::register::{ClosestFace, Correspondence};
use crate::Point3;
use rayon::prelude::*;
use serde::Serialize;

/// Summary statistics of a set of signed deviations (µm).
///
/// For an empty set `count` is 0 and every other field is NaN (written as `null` in JSON):
/// there is no honest number to report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DeviationStats {
    /// Number of deviations.
    pub count: usize,
    /// Arithmetic mean.
    pub mean: f64,
    /// Sample standard deviation (divisor n − 1; 0 when n = 1).
    pub std: f64,
    /// Smallest (most negative) deviation.
    pub min: f64,
    /// Largest deviation.
    pub max: f64,
    /// Root mean square, √(Σ dᵢ² / n) — the RMS distance from nominal, not about the mean.
    pub rms: f64,
    /// 5th percentile (type-7 interpolation, see the module documentation).
    pub p05: f64,
    /// 95th percentile.
    pub p95: f64,
}

impl DeviationStats {
    /// Statistics of `values`; non-finite values are ignored.
    ///
    /// # Example
    /// ```
    /// use mesometry_core::deviation::DeviationStats;
    /// let s = DeviationStats::from_values(&[1.0, 2.0, 3.0, 4.0, 10.0]);
    /// assert_eq!(s.count, 5);
    /// assert_eq!(s.mean, 4.0);
    /// assert!((s.std - 12.5f64.sqrt()).abs() < 1e-15);
    /// assert!((s.p05 - 1.2).abs() < 1e-15 && (s.p95 - 8.8).abs() < 1e-14);
    /// ```
    pub fn from_values(values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        sort_values(&mut v);
        Self::from_sorted(&v)
    }

    /// Statistics of finite values already sorted ascending (the caller's guarantee; the
    /// order statistics are wrong otherwise).
    pub fn from_sorted(sorted: &[f64]) -> Self {
        let n = sorted.len();
        if n == 0 {
            return DeviationStats {
                count: 0,
                mean: f64::NAN,
                std: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
                rms: f64::NAN,
                p05: f64::NAN,
                p95: f64::NAN,
            };
        }
        let nf = n as f64;
        // Two passes: the mean first, then squared residuals about it, which avoids the
        // cancellation of Σx² − n·x̄² when the spread is small against the mean.
        let mean = sorted.iter().sum::<f64>() / nf;
        let ss: f64 = sorted.iter().map(|x| (x - mean) * (x - mean)).sum();
        let std = if n > 1 { (ss / (nf - 1.0)).sqrt() } else { 0.0 };
        // Scaled sum of squares: immune to overflow for |x| up to f64::MAX.
        let scale = sorted[0].abs().max(sorted[n - 1].abs());
        let rms = if scale > 0.0 {
            scale * (sorted.iter().map(|x| (x / scale) * (x / scale)).sum::<f64>() / nf).sqrt()
        } else {
            0.0
        };
        DeviationStats {
            count: n,
            mean,
            std,
            min: sorted[0],
            max: sorted[n - 1],
            rms,
            p05: percentile(sorted, 0.05),
            p95: percentile(sorted, 0.95),
        }
    }
}

/// Sorts finite values ascending, in parallel for large sets.
pub fn sort_values(v: &mut [f64]) {
    if v.len() > 1 << 15 {
        v.par_sort_unstable_by(f64::total_cmp);
    } else {
        v.sort_unstable_by(f64::total_cmp);
    }
}

/// The `p`-quantile (p ∈ [0, 1], clamped) of ascending `sorted` values by linear
/// interpolation between closest ranks (type 7, see the module documentation); NaN for an
/// empty slice or a NaN `p`.
///
/// # Example
/// ```
/// use mesometry_core::deviation::percentile;
/// assert_eq!(percentile(&[10.0, 20.0, 30.0, 40.0], 0.5), 25.0);
/// assert_eq!(percentile(&[10.0, 20.0, 30.0, 40.0], 1.0), 40.0);
/// ```
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    if n == 0 || p.is_nan() {
        return f64::NAN;
    }
    let h = (n - 1) as f64 * p.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    let f = h - lo as f64;
    // Written as a convex combination so equal neighbours give that value exactly.
    if f == 0.0 {
        sorted[lo]
    } else {
        sorted[lo] + f * (sorted[hi] - sorted[lo])
    }
}

/// Deviation statistics of one feature's points.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FeatureDeviation {
    /// Feature name.
    pub feature: String,
    /// Feature label (the paper's Table 2 letter), if any.
    pub label: Option<String>,
    /// Number of model faces labelled with the feature (whether or not points reached them).
    pub faces: usize,
    /// Statistics of the points assigned to those faces.
    pub stats: DeviationStats,
}

/// Deviation statistics of one face's points.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaceDeviation {
    /// Model face index.
    pub face: u32,
    /// Name of the face's feature, if labelled.
    pub feature: Option<String>,
    /// Statistics of the points assigned to the face.
    pub stats: DeviationStats,
}

/// The deviation of a cloud from a model: overall, per feature and per face.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DeviationReport {
    /// All assigned (and included) points.
    pub overall: DeviationStats,
    /// One entry per model feature, in the model's feature order; a feature no point
    /// reached has `count` 0 (and NaN statistics).
    pub per_feature: Vec<FeatureDeviation>,
    /// One entry per face that received at least one point, by ascending face index.
    pub per_face: Vec<FaceDeviation>,
    /// Included points without a correspondence (farther than the correspondence
    /// distance from every face, or not finite).
    pub unassigned: usize,
}

/// Signed normal deviation of every point (already in the model frame): its
/// correspondence on the nearest face within `max_distance` µm, whose
/// [`Correspondence::signed_distance`] is the deviation — positive = material outside
/// nominal. `None` for points farther than `max_distance` from every face and for
/// non-finite points. Runs in parallel over the points.
pub fn point_deviations(points: &[Point3], index: &dyn ClosestFace, max_distance: f64) -> Vec<Option<Correspondence>> {
    points
        .par_iter()
        .with_min_len(256)
        .map(|p| {
            if !p.iter().all(|c| c.is_finite()) {
                return None;
            }
            index.closest(p, max_distance).filter(|c| c.signed_distance.is_finite())
        })
        .collect()
}

/// Signed normal deviation of every point (model frame) on the face the registration
/// assigned it to (`faces`, [`crate::register::Registration::faces`], one per point):
/// its projection onto that face — exactly the residual the registration measured it
/// with, so that the registration's inlier flags and the deviations speak of the same
/// correspondence. A point exactly on an edge (the foot of a sidewall point at the height
/// of the cap it meets) is equally near both faces; a fresh nearest-face query may pick
/// the other one, where the registration's inlier test never judged it. Points without
/// an assigned face (none within reach, beyond a face's edge) get the nearest face within
/// `max_distance` as in [`point_deviations`]. Use it only at the registration's own pose.
///
/// # Example
/// ```
/// use mesometry_core::deviation::{point_deviations, point_deviations_on_faces};
/// use mesometry_core::index::ModelIndex;
/// use mesometry_core::{Face, Model, Plane, Point3, Trim, TriMesh, Vector3};
/// // One 10 × 10 µm square face in z = 0.
/// let plane = Plane::try_new(Point3::origin(), Vector3::z()).unwrap();
/// let mesh = TriMesh {
///     vertices: vec![Point3::new(0., 0., 0.), Point3::new(10., 0., 0.), Point3::new(10., 10., 0.), Point3::new(0., 10., 0.)],
///     triangles: vec![[0, 1, 2], [0, 2, 3]],
///     face_ids: vec![0, 0],
/// };
/// let face = Face::new(plane, false, Trim::Rect { u: [0., 10.], v: [0., 10.] }, None);
/// let model = Model { name: "square".into(), units: Default::default(), faces: vec![face],
///                     features: vec![], mesh, chordal_tolerance: 0.0, analyses: vec![] };
/// let index = ModelIndex::new(&model).unwrap();
/// let pts = [Point3::new(3.0, 4.0, 0.5), Point3::new(5.0, 5.0, -2.0)];
/// let on = point_deviations_on_faces(&pts, &index, &[Some(0), None], f64::INFINITY);
/// let fresh = point_deviations(&pts, &index, f64::INFINITY);
/// assert_eq!(on, fresh); // one face: the assigned one is the nearest
/// assert!((on[0].unwrap().signed_distance - 0.5).abs() < 1e-12);
/// ```
pub fn point_deviations_on_faces(
    points: &[Point3],
    index: &dyn ClosestFace,
    faces: &[Option<u32>],
    max_distance: f64,
) -> Vec<Option<Correspondence>> {
    let nf = index.face_count();
    points
        .par_iter()
        .enumerate()
        .with_min_len(256)
        .map(|(i, p)| {
            if !p.iter().all(|c| c.is_finite()) {
                return None;
            }
            match faces.get(i).copied().flatten().filter(|&f| (f as usize) < nf) {
                Some(f) => Some(index.project_onto_face(f, p))
                    .filter(|c| c.signed_distance.is_finite() && c.signed_distance.abs() <= max_distance),
                None => index.closest(p, max_distance),
            }
            .filter(|c| c.signed_distance.is_finite())
        })
        .collect()
}

/// The deviation statistics of correspondences `corr` (from [`point_deviations`]) on
/// `model`: overall, per feature and per face.
///
/// `include`, when given, selects the points that count (for example the registration's
/// inliers, to leave particles out of the statistics); point `i` counts when
/// `include[i]` is true, and points beyond the end of a shorter mask do not count.
/// Correspondences on a face index the model does not have (a model/index mismatch)
/// still count overall and per face, without a feature.
pub fn summarize(model: &Model, corr: &[Option<Correspondence>], include: Option<&[bool]>) -> DeviationReport {
    let included = |i: usize| include.is_none_or(|m| m.get(i).copied().unwrap_or(false));
    let n_faces = model.faces.len();
    let mut overall = Vec::with_capacity(corr.len());
    let mut per_face: Vec<Vec<f64>> = vec![Vec::new(); n_faces];
    // Faces beyond the model, kept apart so a bad index cannot make a huge allocation.
    let mut stray: std::collections::BTreeMap<u32, Vec<f64>> = Default::default();
    let mut unassigned = 0;
    for (i, c) in corr.iter().enumerate() {
        if !included(i) {
            continue;
        }
        match c {
            Some(c) if c.signed_distance.is_finite() => {
                overall.push(c.signed_distance);
                match per_face.get_mut(c.face as usize) {
                    Some(v) => v.push(c.signed_distance),
                    None => stray.entry(c.face).or_default().push(c.signed_distance),
                }
            }
            _ => unassigned += 1,
        }
    }
    // Feature buckets gathered from the face buckets before those are sorted in place.
    let mut per_feat: Vec<Vec<f64>> = vec![Vec::new(); model.features.len()];
    let mut feat_faces = vec![0usize; model.features.len()];
    for (f, face) in model.faces.iter().enumerate() {
        if let Some(id) = face.feature {
            if let Some(bucket) = per_feat.get_mut(id.0 as usize) {
                bucket.extend_from_slice(&per_face[f]);
                feat_faces[id.0 as usize] += 1;
            }
        }
    }
    sort_values(&mut overall);
    let overall = DeviationStats::from_sorted(&overall);

    let face_stats: Vec<(u32, DeviationStats)> = per_face
        .par_iter_mut()
        .enumerate()
        .filter(|(_, v)| !v.is_empty())
        .map(|(f, v)| {
            v.sort_unstable_by(f64::total_cmp);
            (f as u32, DeviationStats::from_sorted(v))
        })
        .collect();
    let mut per_face: Vec<FaceDeviation> = face_stats
        .into_iter()
        .map(|(f, stats)| FaceDeviation {
            face: f,
            feature: model.feature_name_of_face(f as usize).map(str::to_owned),
            stats,
        })
        .collect();
    for (f, mut v) in stray {
        v.sort_unstable_by(f64::total_cmp);
        per_face.push(FaceDeviation { face: f, feature: None, stats: DeviationStats::from_sorted(&v) });
    }

    let feat_stats: Vec<DeviationStats> = per_feat
        .par_iter_mut()
        .map(|v| {
            sort_values(v);
            DeviationStats::from_sorted(v)
        })
        .collect();
    let per_feature = model
        .features
        .iter()
        .zip(feat_stats)
        .zip(feat_faces)
        .map(|((f, stats), faces)| FeatureDeviation { feature: f.name.clone(), label: f.label.clone(), faces, stats })
        .collect();
    DeviationReport { overall, per_feature, per_face, unassigned }
}

/// Why a point is left out of the registration or the deviation statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Exclusion {
    /// A coordinate is NaN or infinite.
    NonFinite,
    /// No face lies within the correspondence distance (`max_distance`), or no finite
    /// projection onto one exists.
    NoFaceWithinMaxDistance,
    /// The nearest point of the model is on a face's edge, off by more than rounding: no
    /// nominal surface lies under the point (a wall standing past the nominal top edge),
    /// so the registration leaves it out; the deviation map still shows its distance.
    BeyondFaceEdge,
    /// Given zero weight by the registration's final pass: beyond the robust (MAD-scale)
    /// cut-off about its face's median — a particle, a burr, missing material — or given
    /// a zero a-priori weight by the caller.
    OutlierRejected,
}

/// Points left out, by reason ([`Exclusion`]). Every reason is always present (0 when
/// none applies), so a reader can rely on the keys.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ExcludedPoints {
    /// [`Exclusion::NonFinite`].
    pub non_finite: usize,
    /// [`Exclusion::NoFaceWithinMaxDistance`].
    pub no_face_within_max_distance: usize,
    /// [`Exclusion::BeyondFaceEdge`].
    pub beyond_face_edge: usize,
    /// [`Exclusion::OutlierRejected`].
    pub outlier_rejected: usize,
}

impl ExcludedPoints {
    /// The number of excluded points over all reasons.
    pub fn total(&self) -> usize {
        self.non_finite + self.no_face_within_max_distance + self.beyond_face_edge + self.outlier_rejected
    }
}

/// Where every input point went: used, or excluded under a named reason, so that
/// `used + excluded.total() == total` always.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PointAccounting {
    /// Number of input points.
    pub total: usize,
    /// Points that count (in the statistics, or in the registration's final pass).
    pub used: usize,
    /// The others, by reason.
    pub excluded: ExcludedPoints,
}

impl PointAccounting {
    /// Counts per-point outcomes: `None` = used, `Some(reason)` = excluded.
    pub fn from_outcomes(outcomes: impl IntoIterator<Item = Option<Exclusion>>) -> PointAccounting {
        let mut a = PointAccounting::default();
        for o in outcomes {
            a.total += 1;
            let e = &mut a.excluded;
            match o {
                None => a.used += 1,
                Some(Exclusion::NonFinite) => e.non_finite += 1,
                Some(Exclusion::NoFaceWithinMaxDistance) => e.no_face_within_max_distance += 1,
                Some(Exclusion::BeyondFaceEdge) => e.beyond_face_edge += 1,
                Some(Exclusion::OutlierRejected) => e.outlier_rejected += 1,
            }
        }
        a
    }

    /// Whether every point is either used or excluded under one reason.
    pub fn is_complete(&self) -> bool {
        self.used + self.excluded.total() == self.total
    }

    /// The accounting of the deviation statistics [`summarize`] gives for `points` and
    /// `corr` with the registration's inliers as its mask (`registration[i]` is `None`
    /// exactly for the inliers, [`crate::register::Registration::exclusions`]): a point
    /// is used when it counts in `overall` (so `used == overall.count`); otherwise it is
    /// non-finite, has no correspondence (or one at a non-finite distance), or was left
    /// out by the registration, for the registration's reason. Without `registration`
    /// every point with a correspondence is used (as [`summarize`] without a mask).
    /// Points beyond the end of `corr` have no correspondence.
    ///
    /// # Example
    /// ```
    /// use mesometry_core::deviation::{Exclusion, PointAccounting};
    /// use mesometry_core::register::Correspondence;
    /// use mesometry_core::{Point3, Vector3};
    /// let c = Correspondence { face: 0, foot_point: Point3::origin(), normal: Vector3::z(),
    ///                          signed_distance: 0.5, uv: [0.0, 0.0], on_boundary: false };
    /// let pts = [Point3::new(0.0, 0.0, 0.5), Point3::new(f64::NAN, 0.0, 0.0), Point3::new(9.0, 0.0, 0.0), Point3::origin()];
    /// let reg = [None, Some(Exclusion::NonFinite), None, Some(Exclusion::OutlierRejected)];
    /// let a = PointAccounting::of_deviations(&pts, &[Some(c), None, None, Some(c)], Some(&reg));
    /// assert_eq!((a.total, a.used), (4, 1));
    /// assert_eq!((a.excluded.non_finite, a.excluded.no_face_within_max_distance, a.excluded.outlier_rejected), (1, 1, 1));
    /// assert!(a.is_complete());
    /// ```
    pub fn of_deviations(
        points: &[Point3],
        corr: &[Option<Correspondence>],
        registration: Option<&[Option<Exclusion>]>,
    ) -> PointAccounting {
        PointAccounting::from_outcomes(points.iter().enumerate().map(|(i, p)| {
            if !p.iter().all(|x| x.is_finite()) {
                Some(Exclusion::NonFinite)
            } else if !corr.get(i).copied().flatten().is_some_and(|c| c.signed_distance.is_finite()) {
                Some(Exclusion::NoFaceWithinMaxDistance)
            } else {
                // A registration with fewer entries than points did not see the rest.
                registration.and_then(|r| r.get(i).copied().unwrap_or(Some(Exclusion::OutlierRejected)))
            }
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_edges() {
        assert!(percentile(&[], 0.5).is_nan());
        assert_eq!(percentile(&[3.0], 0.05), 3.0);
        assert_eq!(percentile(&[1.0, 2.0], 0.0), 1.0);
        assert_eq!(percentile(&[1.0, 2.0], 2.0), 2.0); // clamped
        assert_eq!(percentile(&[1.0, 2.0], 0.25), 1.25);
    }

    #[test]
    fn empty_and_single() {
        let e = DeviationStats::from_values(&[f64::NAN]);
        assert_eq!(e.count, 0);
        assert!(e.mean.is_nan() && e.p95.is_nan());
        let s = DeviationStats::from_values(&[-2.5]);
        assert_eq!((s.count, s.mean, s.std, s.min, s.max, s.rms, s.p05, s.p95), (1, -2.5, 0.0, -2.5, -2.5, 2.5, -2.5, -2.5));
    }
}
