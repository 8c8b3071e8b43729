//! Point-pair-feature voting (Drost, Ulrich, Navab & Ilic 2010, "Model globally, match
//! locally"): pose hypotheses for a scan that covers only part of the model, from local
//! surface geometry alone — no centroid, no principal axes, no assumption of coverage.
//!
//! # Method
//! 1. **Oriented samples.** Model and scan are reduced the same way: points are binned in
//!    cubic cells of side `cell` (a fraction of the model's bounding-box diagonal); a cell
//!    with enough points whose local least-squares plane is flat (smallest eigenvalue of
//!    the covariance a small fraction of the middle one) gives one sample — the points'
//!    centroid and the plane's normal. Sparse cells (scattered outliers) and non-flat
//!    cells (edges, tooth tips finer than a cell, particles) give none. The model is
//!    sampled on its exact surfaces first ([`crate::sample::sample_surface`]), so both
//!    sides see the same local averages.
//! 2. **Sign-free pair features.** A scan rarely has trustworthy normal signs, so the
//!    feature of a pair (m₁, n₁), (m₂, n₂), d = m₂ − m₁, is invariant to the sign of either
//!    normal: `(‖d‖, ∠(n₁, d), ∠(n₂, d), ∠(n₁, n₂))` with each angle folded into [0°, 90°],
//!    plus the bit `sign((n₁·d)(n₂·d)(n₁·n₂))` that survives the folding. Distances are
//!    quantised by `cell`, angles by 90°/[`PpfOptions::angle_bins`].
//! 3. **Hash table of the model.** Every ordered model pair within the model's diagonal is
//!    stored under its feature with the reference point and the angle α_m that turns the
//!    pair, once the reference normal is put on the x-axis, into the half-plane z = 0,
//!    y > 0 (the model's outward normals fix that frame).
//! 4. **Voting.** Every k-th scan sample is a reference; paired with every scan sample
//!    within the diagonal, each stored model pair with the same feature votes for
//!    (model reference point, α = α_m − α_s) — twice, once for each sign of the scan's
//!    reference normal. Feature bins holding more than [`PpfOptions::max_bin_fraction`]
//!    of all model pairs (coplanar pairs of a large flat face) carry almost no
//!    information and are skipped, which also bounds the work.
//! 5. **Poses.** The best-voted (point, α) of each reference gives a pose; poses within
//!    [`PpfOptions::cluster_angle`] and `cluster_distance` are clustered, their votes
//!    summed, and the clusters returned best first.
//!
//! The hypotheses are only starts: [`super::coarse_align`] refines and scores them on the
//! exact surfaces, together with its principal-axes candidates.
use crate::error::CoreError;
use crate::model::Model;
use crate::sample::{sample_surface, SampleOptions};
use crate::{Point3, Vector3};
use nalgebra::{Isometry3, Matrix3, Rotation3, SymmetricEigen, Translation3, UnitQuaternion};
use rayon::prelude::*;
use std::f64::consts::{FRAC_PI_2, TAU};

/// Options of the point-pair-feature voting.
///
/// # Example
/// ```
/// use mesometry_core::register::ppf::PpfOptions;
/// let o = PpfOptions::default();
/// // Cells of 2 % of the diagonal: 19 µm on the LIGA gear, about its tooth thickness.
/// assert_eq!(o.cell_fraction, 0.02);
/// assert!(o.alpha_bins == 30 && o.reference_stride >= 1);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PpfOptions {
    /// Cell side of the oriented samples as a fraction of the model's bounding-box
    /// diagonal, in (0, 0.5].
    pub cell_fraction: f64,
    /// Bins of each folded angle over [0°, 90°] (11.25° each for 8), ≥ 2.
    pub angle_bins: usize,
    /// Bins of the rotation α about the reference normal over 360°, ≥ 4.
    pub alpha_bins: usize,
    /// Every this many scan samples is a reference point, ≥ 1.
    pub reference_stride: usize,
    /// Feature bins holding more than this fraction of all model pairs are not voted on.
    pub max_bin_fraction: f64,
    /// Largest rotation (rad) between poses of one cluster.
    pub cluster_angle: f64,
    /// Largest translation between poses of one cluster, as a fraction of the diagonal.
    pub cluster_distance: f64,
    /// Number of pose clusters returned, best first.
    pub hypotheses: usize,
    /// Largest number of model samples (the table grows with its square); the cell is
    /// enlarged until the model fits.
    pub max_model_samples: usize,
}

impl Default for PpfOptions {
    fn default() -> Self {
        PpfOptions {
            cell_fraction: 0.02,
            angle_bins: 8,
            alpha_bins: 30,
            reference_stride: 4,
            max_bin_fraction: 1e-4,
            cluster_angle: 12f64.to_radians(),
            cluster_distance: 0.05,
            hypotheses: 48,
            max_model_samples: 4000,
        }
    }
}

/// An oriented sample: a cell's centroid and the normal of its least-squares plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedSample {
    /// Centroid of the cell's points.
    pub point: Point3,
    /// Unit normal of the cell's plane (outward for the model; arbitrary sign for a scan).
    pub normal: Vector3,
}

/// Largest ratio λ₀/λ₁ of a flat cell's covariance eigenvalues: a plane patch crossing the
/// cell has λ₀ ≈ noise², λ₁ ≈ cell²/12; two faces meeting at an edge inside the cell give
/// λ₀/λ₁ of order 0.1 and more.
const FLATNESS: f64 = 0.02;

/// Oriented samples of `points`: one per cubic cell of side `cell` that holds at least
/// `min_points` points lying on a plane (see the module documentation). The normal's sign
/// is the covariance eigenvector's, i.e. arbitrary.
///
/// # Example
/// ```
/// use mesometry_core::register::ppf::oriented_samples;
/// use mesometry_core::Point3;
/// // A 40 × 40 grid on the plane z = 1, 1 µm apart: 10 µm cells give 16 samples.
/// let pts: Vec<Point3> = (0..1600).map(|i| Point3::new((i % 40) as f64 + 0.5, (i / 40) as f64 + 0.5, 1.0)).collect();
/// let s = oriented_samples(&pts, 10.0, 5);
/// assert_eq!(s.len(), 16);
/// assert!(s.iter().all(|o| o.normal.z.abs() > 0.999999 && (o.point.z - 1.0).abs() < 1e-12));
/// ```
pub fn oriented_samples(points: &[Point3], cell: f64, min_points: usize) -> Vec<OrientedSample> {
    let (keyed, runs) = cells(points, cell);
    samples_of_cells(points, None, &keyed, &runs, cell, min_points)
}

/// The oriented samples of binned points ([`cells`]); with `normals` (the points' own
/// outward normals) each sample's normal takes the sign of the sum of its members'
/// normals — a flat cell lies on one side of the material, so they agree.
fn samples_of_cells(
    points: &[Point3],
    normals: Option<&[Vector3]>,
    keyed: &[(u64, u32)],
    runs: &[std::ops::Range<usize>],
    cell: f64,
    min_points: usize,
) -> Vec<OrientedSample> {
    runs.par_iter()
        .filter(|r| r.len() >= min_points.max(3))
        .filter_map(|r| {
            let members = &keyed[r.clone()];
            let pl = cell_plane(points, members)?;
            // A patch that does not span the cell in two directions (a sliver, a line of
            // points) has no reliable normal either.
            if !(pl.flat && pl.l1 >= cell * cell / 200.0) {
                return None;
            }
            let outward = normals.map(|ns| members.iter().fold(Vector3::zeros(), |s, &(_, i)| s + ns[i as usize]));
            let normal = if outward.is_some_and(|o| o.dot(&pl.normal) < 0.0) { -pl.normal } else { pl.normal };
            Some(OrientedSample { point: pl.centroid, normal })
        })
        .collect()
}

/// Points binned in cubic cells of side `cell`: (cell key, point index) sorted by key,
/// and the index ranges of the cells' runs. Empty for no points or an unusable cell.
fn cells(points: &[Point3], cell: f64) -> (Vec<(u64, u32)>, Vec<std::ops::Range<usize>>) {
    if points.is_empty() || !(cell > 0.0 && cell.is_finite()) {
        return (Vec::new(), Vec::new());
    }
    let lo = points.iter().fold(Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY), |a, p| a.inf(p));
    let key = |p: &Point3| -> u64 {
        let c = (p - lo) / cell;
        // 21 bits a coordinate: up to 2·10⁶ cells along an axis.
        let q = |x: f64| (x.max(0.0) as u64).min((1 << 21) - 1);
        (q(c.x) << 42) | (q(c.y) << 21) | q(c.z)
    };
    let mut keyed: Vec<(u64, u32)> = points.par_iter().enumerate().map(|(i, p)| (key(p), i as u32)).collect();
    keyed.par_sort_unstable();
    let mut runs = Vec::new();
    let mut start = 0;
    for i in 1..=keyed.len() {
        if i == keyed.len() || keyed[i].0 != keyed[start].0 {
            runs.push(start..i);
            start = i;
        }
    }
    (keyed, runs)
}

/// The least-squares plane of one cell's points.
struct CellPlane {
    centroid: Point3,
    normal: Vector3,
    /// Smallest and middle eigenvalue of the covariance.
    l0: f64,
    l1: f64,
    /// λ₀ ≤ [`FLATNESS`] · λ₁.
    flat: bool,
}

/// The plane of one cell's points, robust to a few gross outliers among them: the
/// least-squares plane, refitted (twice at most) to the points within 4 robust scales
/// (1.4826 × median distance) of it. Outliers scattered through a scan's bounding box
/// put a few points into most surface cells at fine sampling (≈ 5 among ≈ 160 for half
/// the gear with 20 % outliers at 1.5 µm); in a plain fit they tilt the normal and make
/// the cell fail the flatness test, which left a fifth of the surface's cells to vote.
fn cell_plane(points: &[Point3], members: &[(u64, u32)]) -> Option<CellPlane> {
    let mut pts: Vec<Vector3> = members.iter().map(|&(_, i)| points[i as usize].coords).collect();
    let mut pl = plane_of(&pts)?;
    for _ in 0..2 {
        let mut d: Vec<f64> = pts.iter().map(|p| (p - pl.centroid.coords).dot(&pl.normal).abs()).collect();
        let mid = d.len() / 2;
        let scale = 1.482_602_218_505_602 * *d.select_nth_unstable_by(mid, f64::total_cmp).1;
        // Noise-free data: rounding-level distances stay in.
        let cut = (4.0 * scale).max(1e-9 * (1.0 + pl.centroid.coords.norm()));
        let kept: Vec<Vector3> = pts.iter().copied().filter(|p| (p - pl.centroid.coords).dot(&pl.normal).abs() <= cut).collect();
        if kept.len() == pts.len() || kept.len() < 3 {
            break;
        }
        pts = kept;
        pl = plane_of(&pts)?;
    }
    Some(pl)
}

/// The least-squares plane of `pts` (at least one; `None` when they do not span two
/// directions).
fn plane_of(pts: &[Vector3]) -> Option<CellPlane> {
    let n = pts.len() as f64;
    let c = pts.iter().fold(Vector3::zeros(), |s, p| s + p) / n;
    let cov = pts.iter().fold(Matrix3::zeros(), |s, p| {
        let d = p - c;
        s + d * d.transpose()
    }) / n;
    let e = SymmetricEigen::new(cov);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let (l0, l1) = (e.eigenvalues[idx[0]], e.eigenvalues[idx[1]]);
    if !(l1 > 0.0) {
        return None;
    }
    let normal = e.eigenvectors.column(idx[0]).normalize();
    Some(CellPlane { centroid: Point3::from(c), normal, l0, l1, flat: l0 <= FLATNESS * l1 })
}

/// Quantised, sign-free feature of an ordered pair, or `None` for a pair closer than half
/// a cell or farther than `reach`.
#[inline]
fn pair_key(p1: &Point3, n1: &Vector3, p2: &Point3, n2: &Vector3, q: &Quantiser) -> Option<u32> {
    let d = p2 - p1;
    let l = d.norm();
    if !(l >= 0.5 * q.cell && l <= q.reach) {
        return None;
    }
    let dn = d / l;
    let (c1, c2, c12) = (n1.dot(&dn), n2.dot(&dn), n1.dot(n2));
    let f1 = (l / q.cell) as u32;
    let (a1, a2, a12) = (q.angle_bin(c1), q.angle_bin(c2), q.angle_bin(c12));
    // The sign bit is kept only where all three cosines are clearly non-zero; otherwise
    // noise would flip it and split one feature over two keys.
    let eps = q.sign_floor;
    let s = (c1.abs() > eps && c2.abs() > eps && c12.abs() > eps && c1 * c2 * c12 > 0.0) as u32;
    let a = q.angle_bins;
    Some((((f1 * a + a1) * a + a2) * a + a12) * 2 + s)
}

/// Quantisation of the pair features.
struct Quantiser {
    cell: f64,
    reach: f64,
    angle_bins: u32,
    sign_floor: f64,
    /// Bin of the folded angle acos(|c|) for |c| quantised to `LUT` steps.
    lut: Vec<u8>,
}

const LUT: usize = 4096;

impl Quantiser {
    fn new(cell: f64, reach: f64, angle_bins: usize) -> Self {
        let lut = (0..=LUT)
            .map(|k| {
                let theta = (k as f64 / LUT as f64).min(1.0).acos();
                ((theta / FRAC_PI_2 * angle_bins as f64) as usize).min(angle_bins - 1) as u8
            })
            .collect();
        let sign_floor = (0.5 * FRAC_PI_2 / angle_bins as f64).sin();
        Quantiser { cell, reach, angle_bins: angle_bins as u32, sign_floor, lut }
    }

    #[inline]
    fn angle_bin(&self, c: f64) -> u32 {
        self.lut[((c.abs().min(1.0) * LUT as f64) as usize).min(LUT)] as u32
    }

    fn key_count(&self) -> usize {
        let a = self.angle_bins as usize;
        ((self.reach / self.cell) as usize + 1) * a * a * a * 2
    }
}

/// The rotation taking unit `n` onto the x-axis.
fn to_x_axis(n: &Vector3) -> Rotation3<f64> {
    Rotation3::rotation_between(n, &Vector3::x())
        .unwrap_or_else(|| Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI))
}

/// Angle of `v` (already in the reference frame) about the x-axis, measured from +y.
#[inline]
fn alpha_of(v: &Vector3) -> f64 {
    v.z.atan2(v.y)
}

/// A model prepared for voting: its oriented samples and the hash table of their pairs.
#[derive(Debug, Clone)]
pub struct PpfModel {
    samples: Vec<OrientedSample>,
    /// Rotation of each sample's frame (normal → x).
    frames: Vec<Rotation3<f64>>,
    /// CSR table: entries of key k are `entries[offsets[k]..offsets[k + 1]]`.
    offsets: Vec<u32>,
    entries: Vec<(u32, f32)>,
    cell: f64,
    reach: f64,
    opts: PpfOptions,
}

impl PpfModel {
    /// Prepares `model` for voting (see the [module documentation](self)).
    ///
    /// Errors: options out of range, or a model with no surface or too little of it flat
    /// at the cell size to give at least 8 oriented samples.
    pub fn new(model: &Model, opts: &PpfOptions) -> Result<PpfModel, CoreError> {
        validate(opts)?;
        let (lo, hi) = model.mesh.bounds().ok_or_else(|| CoreError::InvalidGeometry("model mesh is empty".into()))?;
        let diag = (hi - lo).norm();
        if !(diag > 0.0 && diag.is_finite()) {
            return Err(CoreError::InvalidGeometry("model has no extent".into()));
        }
        let mut cell = opts.cell_fraction * diag;
        let mut samples;
        loop {
            // Five exact samples a cell side: ≈ 25 a flat cell, enough for its plane.
            let cloud = sample_surface(model, &SampleOptions { spacing: cell / 5.0, face_ids: false })?;
            // Outward signs from the exact normals of each cell's samples.
            let (keyed, runs) = cells(&cloud.points, cell);
            samples = samples_of_cells(&cloud.points, cloud.normals.as_deref(), &keyed, &runs, cell, 8);
            if samples.len() <= opts.max_model_samples {
                break;
            }
            cell *= (samples.len() as f64 / opts.max_model_samples as f64).sqrt() * 1.05;
        }
        if samples.len() < 8 {
            return Err(CoreError::InvalidGeometry(format!(
                "model '{}' gives only {} flat oriented samples at a {cell:.3} µm cell: too little surface for point-pair voting",
                model.name,
                samples.len()
            )));
        }
        let reach = diag;
        let q = Quantiser::new(cell, reach, opts.angle_bins);
        let frames: Vec<Rotation3<f64>> = samples.iter().map(|s| to_x_axis(&s.normal)).collect();
        // Pairs of each reference, then a counting sort by key.
        let per_ref: Vec<Vec<(u32, f32)>> = (0..samples.len())
            .into_par_iter()
            .map(|i| {
                let (si, ri) = (&samples[i], &frames[i]);
                let mut out = Vec::with_capacity(samples.len());
                for (j, sj) in samples.iter().enumerate() {
                    if j == i {
                        continue;
                    }
                    if let Some(k) = pair_key(&si.point, &si.normal, &sj.point, &sj.normal, &q) {
                        out.push((k, alpha_of(&(ri * (sj.point - si.point))) as f32));
                    }
                }
                out
            })
            .collect();
        let keys = q.key_count();
        let mut counts = vec![0u32; keys + 1];
        for v in &per_ref {
            for &(k, _) in v {
                counts[k as usize + 1] += 1;
            }
        }
        for k in 0..keys {
            counts[k + 1] += counts[k];
        }
        let offsets = counts;
        let mut cursor = offsets.clone();
        let total = offsets[keys] as usize;
        let mut entries = vec![(0u32, 0f32); total];
        for (i, v) in per_ref.iter().enumerate() {
            for &(k, a) in v {
                let c = &mut cursor[k as usize];
                entries[*c as usize] = (i as u32, a);
                *c += 1;
            }
        }
        Ok(PpfModel { samples, frames, offsets, entries, cell, reach, opts: *opts })
    }

    /// The model's oriented samples (outward normals).
    pub fn samples(&self) -> &[OrientedSample] {
        &self.samples
    }

    /// Cell side (µm) of the oriented samples.
    pub fn cell(&self) -> f64 {
        self.cell
    }

    /// Number of stored pairs.
    pub fn pair_count(&self) -> usize {
        self.entries.len()
    }

    /// Pose hypotheses (cloud → model) for `cloud`, best voted first (see the
    /// [module documentation](self)). Empty when the scan gives fewer than 3 oriented
    /// samples at the model's cell size.
    pub fn hypotheses(&self, cloud: &[Point3]) -> Vec<PpfHypothesis> {
        self.hypotheses_with_stride(cloud, self.opts.reference_stride)
    }

    /// [`PpfModel::hypotheses`] with every `stride`-th scan sample a reference point
    /// instead of [`PpfOptions::reference_stride`] (≥ 1).
    pub fn hypotheses_with_stride(&self, cloud: &[Point3], stride: usize) -> Vec<PpfHypothesis> {
        // The scan's cells hold about as many points as its density gives a flat cell;
        // cells with much fewer are scattered outliers or grazing slivers.
        let (keyed, runs) = cells(cloud, self.cell);
        let scene = samples_of_cells(cloud, None, &keyed, &runs, self.cell, min_points_of(&runs));
        if scene.len() < 3 {
            return Vec::new();
        }
        let q = Quantiser::new(self.cell, self.reach, self.opts.angle_bins);
        let cap = ((self.opts.max_bin_fraction * self.entries.len() as f64) as usize).max(64);
        let nb = self.opts.alpha_bins;
        let m = self.samples.len();
        let bin_width = TAU / nb as f64;
        let per_bin = 1.0 / bin_width;
        let refs: Vec<usize> = (0..scene.len()).step_by(stride.max(1)).collect();
        let mut votes: Vec<(u32, Isometry3<f64>)> = refs
            .par_iter()
            .map_init(
                || vec![0u16; m * 2 * nb],
                |acc, &r| {
                    let sr = &scene[r];
                    let frames = [to_x_axis(&sr.normal), to_x_axis(&(-sr.normal))];
                    let mut touched: Vec<u32> = Vec::new();
                    for (j, sj) in scene.iter().enumerate() {
                        if j == r {
                            continue;
                        }
                        let Some(k) = pair_key(&sr.point, &sr.normal, &sj.point, &sj.normal, &q) else { continue };
                        let (a, b) = (self.offsets[k as usize] as usize, self.offsets[k as usize + 1] as usize);
                        if b == a || b - a > cap {
                            continue;
                        }
                        let d = sj.point - sr.point;
                        for (flip, fr) in frames.iter().enumerate() {
                            let alpha_s = alpha_of(&(fr * d));
                            for &(i, alpha_m) in &self.entries[a..b] {
                                // Both angles lie in (−π, π], their difference in (−2π, 2π):
                                // one conditional turn wraps it, sparing a floating-point
                                // remainder in the innermost loop (its largest cost).
                                let mut al = alpha_m as f64 - alpha_s;
                                if al < 0.0 {
                                    al += TAU;
                                }
                                let bin = ((al * per_bin) as usize).min(nb - 1);
                                let slot = (i as usize * 2 + flip) * nb + bin;
                                if acc[slot] == 0 {
                                    touched.push(slot as u32);
                                }
                                acc[slot] = acc[slot].saturating_add(1);
                            }
                        }
                    }
                    let mut best = (0u16, 0usize);
                    for &s in &touched {
                        let v = acc[s as usize];
                        if v > best.0 {
                            best = (v, s as usize);
                        }
                        acc[s as usize] = 0;
                    }
                    if best.0 == 0 {
                        return None;
                    }
                    let slot = best.1;
                    let (i, flip, bin) = (slot / (2 * nb), (slot / nb) % 2, slot % nb);
                    let alpha = (bin as f64 + 0.5) * bin_width;
                    let sm = &self.samples[i];
                    // p_model = m_r + R_mᵀ · R_x(α) · R_s · (p − s_r)
                    let rot = self.frames[i].inverse() * Rotation3::from_axis_angle(&Vector3::x_axis(), alpha) * frames[flip];
                    let rot = UnitQuaternion::from_rotation_matrix(&rot);
                    let t = sm.point.coords - rot * sr.point.coords;
                    Some((best.0 as u32, Isometry3::from_parts(Translation3::from(t), rot)))
                },
            )
            .flatten()
            .collect();
        votes.sort_by(|a, b| b.0.cmp(&a.0));
        cluster(&votes, self.opts.cluster_angle, self.opts.cluster_distance * self.reach, self.opts.hypotheses)
    }
}

/// A pose hypothesis of the voting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PpfHypothesis {
    /// Cloud → model transform.
    pub transform: Isometry3<f64>,
    /// Votes summed over the cluster.
    pub votes: u32,
}

/// Which points of `cloud` lie in well-filled cells of side `cell` (at least a fifth of
/// the count of a typical well-filled cell): the points on a densely sampled surface, as
/// opposed to scattered outliers in sparse cells.
pub fn dense_points(cloud: &[Point3], cell: f64) -> Vec<bool> {
    let (keyed, runs) = cells(cloud, cell);
    let mut dense = vec![false; cloud.len()];
    if runs.is_empty() {
        return dense;
    }
    let min_points = min_points_of(&runs);
    for r in runs.iter().filter(|r| r.len() >= min_points) {
        for &(_, i) in &keyed[r.clone()] {
            dense[i as usize] = true;
        }
    }
    dense
}

/// The scan's own noise: the median RMS distance of the points of a flat cell of side
/// `cell` from their least-squares plane (σ of a noisy plane sampled densely).
pub fn intrinsic_noise(cloud: &[Point3], cell: f64) -> Option<f64> {
    let s = cell_planes(cloud, cell);
    if s.is_empty() {
        return None;
    }
    let mut v: Vec<f64> = s.into_iter().map(|(_, l0)| l0.max(0.0).sqrt()).collect();
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// (point count, smallest covariance eigenvalue) of each flat cell with ≥ 8 points.
fn cell_planes(points: &[Point3], cell: f64) -> Vec<(usize, f64)> {
    let (keyed, runs) = cells(points, cell);
    runs.par_iter()
        .filter(|r| r.len() >= 8)
        .filter_map(|r| cell_plane(points, &keyed[r.clone()]).filter(|pl| pl.flat).map(|pl| (r.len(), pl.l0)))
        .collect()
}

/// Fewest points a scan cell needs to give a sample: a fifth of the count of a typical
/// well-filled cell, at least 4. "Typical" is weighted by points — the count of the cell
/// that holds the median point — not by cells: gross outliers spread through the
/// bounding box occupy far more cells than the surface does (half the gear with 20 %
/// outliers at 1.5 µm: ≈ 18 000 cells of ≈ 5 outliers against ≈ 1 500 surface cells of
/// ≈ 160 points), so any percentile over cells would be an outlier cell's count and admit
/// thousands of random "flat" samples, which drowned the votes of the surface.
fn min_points_of(runs: &[std::ops::Range<usize>]) -> usize {
    let mut counts: Vec<usize> = runs.iter().map(|r| r.len()).collect();
    if counts.is_empty() {
        return 4;
    }
    counts.sort_unstable();
    let total: usize = counts.iter().sum();
    let mut seen = 0;
    let typical = counts
        .iter()
        .find(|&&c| {
            seen += c;
            2 * seen >= total
        })
        .copied()
        .unwrap_or(counts[counts.len() - 1]);
    (typical / 5).max(4)
}

/// Greedy clustering of poses sorted by votes: each pose joins the first cluster whose
/// seed is within `angle` and `distance`, else seeds a new one. Returns the `k` clusters
/// with most votes, each at the vote-weighted mean of its members (quaternions aligned
/// with the seed's sign and renormalised: the chordal mean, accurate for members within
/// the cluster angle), which is finer than the α bins a single peak is quantised to.
fn cluster(sorted: &[(u32, Isometry3<f64>)], angle: f64, distance: f64, k: usize) -> Vec<PpfHypothesis> {
    struct Acc {
        seed: Isometry3<f64>,
        votes: u32,
        q: nalgebra::Vector4<f64>,
        t: Vector3,
    }
    let mut clusters: Vec<Acc> = Vec::new();
    for (v, pose) in sorted {
        let w = *v as f64;
        let qv = pose.rotation.coords;
        match clusters.iter_mut().find(|c| {
            c.seed.rotation.angle_to(&pose.rotation) < angle
                && (c.seed.translation.vector - pose.translation.vector).norm() < distance
        }) {
            Some(c) => {
                c.votes += v;
                let s = if c.seed.rotation.coords.dot(&qv) < 0.0 { -1.0 } else { 1.0 };
                c.q += qv * (s * w);
                c.t += pose.translation.vector * w;
            }
            None => clusters.push(Acc { seed: *pose, votes: *v, q: qv * w, t: pose.translation.vector * w }),
        }
    }
    clusters.sort_by(|a, b| b.votes.cmp(&a.votes));
    clusters.truncate(k);
    clusters
        .into_iter()
        .map(|c| {
            let w = c.votes.max(1) as f64;
            let rot = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(c.q));
            PpfHypothesis { transform: Isometry3::from_parts(Translation3::from(c.t / w), rot), votes: c.votes }
        })
        .collect()
}

fn validate(o: &PpfOptions) -> Result<(), CoreError> {
    let bad = |what: &str| Err(CoreError::InvalidInput(format!("point-pair options: {what}")));
    if !(o.cell_fraction > 0.0 && o.cell_fraction <= 0.5) {
        return bad(&format!("cell_fraction = {} (need 0 < f ≤ 0.5)", o.cell_fraction));
    }
    if !(2..=64).contains(&o.angle_bins) || !(4..=360).contains(&o.alpha_bins) {
        return bad(&format!("angle_bins = {}, alpha_bins = {} (need 2…64, 4…360)", o.angle_bins, o.alpha_bins));
    }
    if o.reference_stride == 0 || o.hypotheses == 0 || o.max_model_samples < 8 {
        return bad("reference_stride, hypotheses must be ≥ 1 and max_model_samples ≥ 8");
    }
    if !(o.max_bin_fraction > 0.0 && o.max_bin_fraction <= 1.0) {
        return bad(&format!("max_bin_fraction = {} (need 0 < f ≤ 1)", o.max_bin_fraction));
    }
    if !(o.cluster_angle > 0.0 && o.cluster_distance > 0.0) {
        return bad("cluster_angle and cluster_distance must be positive");
    }
    Ok(())
}
