//! Sub-voxel surface points: each binary-edge voxel's surface point located from the gray
//! levels to a fraction of a voxel.
//!
//! # Method
//! The image model is the paper's reflection mode: a saturated bright part, a dark
//! embedding, partial-volume mixtures at the edge, an optical blur and camera noise. For a
//! planar edge under any symmetric blur, the gray level crosses the **half-way level**
//! between the part and background levels exactly at the surface (the blurred step is
//! antisymmetric about it), whatever the blur width. So, for every binary-edge voxel of the
//! mask ([`super::edge`]):
//!
//! 1. the outward direction n is −∇G of the gray field G — optionally lightly smoothed
//!    (Gaussian of [`SubvoxelOptions::smoothing_sigma`] voxels, evaluated on the fly in a
//!    small cache around the voxel: no smoothed copy of the volume) — by a Sobel-type
//!    operator at the voxel centre (a central difference averaged (1, 2, 1) across), in µm;
//! 2. the profile G(c + t·n) is sampled through the voxel centre c by trilinear
//!    interpolation, every [`SubvoxelOptions::step`] voxels, where lengths along n are
//!    measured in *voxels along n* (µm per voxel along n = 1 / |n ⊘ s|, so a ray along z
//!    in 0.55 µm sections steps in fractions of 0.55 µm and one along x in fractions of
//!    1.77 µm);
//! 3. a first crossing t₀ of the mid-range of the profile is found; the local part and
//!    background levels are the **medians** of the profile on plateaus beyond
//!    [`SubvoxelOptions::plateau_gap`] voxels on either side of t₀ (the median is
//!    unchanged by the clipping of the saturated part at full scale, and symmetric blur
//!    tails that reach the plateaus shift both levels equally, leaving the half-way level);
//! 4. the surface is placed on the profile near t₀ by [`SubvoxelMethod`]: by default at the
//!    position that preserves the partial-volume area between the local levels,
//!    t = t_lo + ∫ (G − b)/(a − b) dt over a window [t_lo, t_hi] of ± `plateau_gap` voxels
//!    centred on the result (exact for a planar edge under the partial-volume model and any
//!    symmetric blur, and the tails the window cuts off cancel by symmetry), or where the
//!    profile falls through the local half-way level (a + b)/2, refined on the continuous
//!    interpolated profile by the Illinois method. The normal is −∇G at the point (central
//!    differences of the interpolated field).
//!
//! A point is rejected (and counted in [`SubvoxelReport`]) when the gradient vanishes, the
//! profile does not fall through the level within [`SubvoxelOptions::max_offset`] voxels
//! of the voxel centre, the contrast is too low against the plateaus' noise, or the
//! profile climbs back through the level within the plateau gap (another surface or a
//! noise spike: no clean crossing). Voxels whose only background faces lie on the volume
//! border have a flat profile and are rejected that way.
//!
//! # The edge level
//! With [`SubvoxelOptions::edge_level`] `= None` (recommended) the levels are local
//! and the user's edge threshold matters only for *segmentation* — which voxels form the
//! mask and so which voxels seed a search: moving it across the edge's gray range moves
//! the points by far less than a tenth of a voxel. `Some(level)` instead places every
//! point where the gray level crosses that fixed level (a classical iso-surface, located
//! to sub-voxel precision): a level above half-way then moves the surface into the part by
//! a fraction of the blur width. The CLI's `--edge` is a segmentation threshold and should
//! not be passed here. Given [`SubvoxelOptions::part_level`] /
//! [`SubvoxelOptions::background_level`] replace the corresponding local estimate.
//!
//! Any blur — the optional smoothing and the instrument's optics alike — moves the level
//! set of a curved surface inward by about σ²·(κ₁ + κ₂)/2 (mean-curvature flow): σ²/R on a
//! ball of radius R, 0.01 voxel for the optics' σ = 0.75 pixel in-plane on R = 30 voxels.
//! It is not corrected.
use super::edge::{check_mask, for_each_edge_voxel_in_section};
use super::{Mask, Volume, Voxel};
use crate::error::CoreError;
use crate::{Point3, PointCloud, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How the surface point is placed on the gray profile across the edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SubvoxelMethod {
    /// The position that preserves the partial-volume area (default): the edge lies
    /// ∫ (G − b)/(a − b) dt past the start of a window of ± `plateau_gap` voxels centred on
    /// it. Exact for a planar edge under the partial-volume model with any symmetric blur —
    /// including the unblurred one-voxel ramp across thin sections, where interpolating
    /// the half-way crossing is off by up to 0.09 voxel.
    #[default]
    PartialVolume,
    /// Where the interpolated profile falls through the local half-way level.
    LevelCrossing,
}

/// Options of [`subvoxel_surface`]; lengths are in voxels along the ray (see the module
/// documentation), gray levels in the volume's units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SubvoxelOptions {
    /// Gray level of the surface. `None` (default): the local half-way level between the
    /// part and background levels estimated around each point. `Some`: a fixed iso-level.
    pub edge_level: Option<f64>,
    /// Part (bright) gray level; `None` (default): estimated locally from the profile.
    pub part_level: Option<f64>,
    /// Background (embedding) gray level; `None` (default): estimated locally.
    pub background_level: Option<f64>,
    /// How the point is placed; ignored (a level crossing is used) when `edge_level` is
    /// given.
    pub method: SubvoxelMethod,
    /// Standard deviation (voxels) of the light Gaussian smoothing applied before
    /// interpolation; 0 = none (default). The area integral already averages along the ray
    /// and the gradient operator across it, so smoothing buys little at the noise of the
    /// paper's images (ball RMS 0.032 → 0.025 voxel at σₙ = 4) while it biases curved
    /// surfaces inward (≈ σ²/R on a ball of radius R) and triples the run time; use it for
    /// noisier data.
    pub smoothing_sigma: f64,
    /// Largest distance (voxels along the ray) of a surface point from its edge voxel's
    /// centre. Default 2.
    pub max_offset: f64,
    /// Distance (voxels) from the crossing at which the part and background plateaus begin:
    /// beyond the transition of the partial-volume mix and the blur. Default 2.
    pub plateau_gap: f64,
    /// Length (voxels) of each plateau over which the level's median is taken. Default 1.5.
    pub plateau_length: f64,
    /// Sampling step of the profile (voxels). Default 0.25.
    pub step: f64,
    /// Smallest accepted contrast (part − background level, gray levels). Default 8.
    pub min_contrast: f64,
    /// Smallest accepted ratio of the contrast to the noise of the plateaus (robust
    /// standard deviation from the median absolute deviation). Default 5.
    pub min_contrast_to_noise: f64,
    /// Voxels outside the volume count as background when finding the edge voxels (the
    /// paper's rule, default `true`); see [`super::edge::EdgeOptions`].
    pub volume_border_is_background: bool,
}

impl Default for SubvoxelOptions {
    fn default() -> Self {
        SubvoxelOptions {
            edge_level: None,
            part_level: None,
            background_level: None,
            method: SubvoxelMethod::PartialVolume,
            smoothing_sigma: 0.0,
            max_offset: 2.0,
            plateau_gap: 2.0,
            plateau_length: 1.5,
            step: 0.25,
            min_contrast: 8.0,
            min_contrast_to_noise: 5.0,
            volume_border_is_background: true,
        }
    }
}

impl SubvoxelOptions {
    /// Checks the options: finite levels, part above background, positive lengths, a step
    /// of at most one voxel and at most the plateau gap, smoothing of at most 3 voxels.
    pub fn validate(&self) -> Result<(), CoreError> {
        let bad = |m: String| Err(CoreError::InvalidGeometry(m));
        for (name, l) in [("edge", self.edge_level), ("part", self.part_level), ("background", self.background_level)] {
            if let Some(v) = l {
                if !v.is_finite() {
                    return bad(format!("{name} level {v} is not finite"));
                }
            }
        }
        if let (Some(a), Some(b)) = (self.part_level, self.background_level) {
            if a <= b {
                return bad(format!("part level {a} is not above background level {b}"));
            }
        }
        if !(self.smoothing_sigma.is_finite() && (0.0..=3.0).contains(&self.smoothing_sigma)) {
            return bad(format!("smoothing sigma {} voxels is not in 0..=3", self.smoothing_sigma));
        }
        if !(self.step.is_finite() && self.step > 0.0 && self.step <= 1.0) {
            return bad(format!("profile step {} voxels is not in (0, 1]", self.step));
        }
        for (name, v) in [("max offset", self.max_offset), ("plateau length", self.plateau_length)] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} {v} voxels is not positive"));
            }
        }
        if !(self.plateau_gap.is_finite() && self.plateau_gap >= self.step) {
            return bad(format!("plateau gap {} voxels is shorter than the step", self.plateau_gap));
        }
        if (self.max_offset + self.plateau_gap + self.plateau_length) / self.step > 10_000.0 {
            return bad("profile longer than 10000 samples".into());
        }
        for (name, v) in [("min contrast", self.min_contrast), ("min contrast to noise", self.min_contrast_to_noise)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} {v} is negative"));
            }
        }
        Ok(())
    }
}

/// What [`subvoxel_surface`] did. Level and offset means are over the accepted points
/// (0 when there are none).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SubvoxelReport {
    /// Binary-edge voxels of the mask, each the seed of one search.
    pub edge_voxels: usize,
    /// Surface points found.
    pub points: usize,
    /// Edge voxels without a point (`edge_voxels − points`), the sum of the four below.
    pub rejected: usize,
    /// … because the gray gradient vanishes (flat profile).
    pub rejected_flat: usize,
    /// … because the profile does not fall through the level near the voxel.
    pub rejected_no_crossing: usize,
    /// … because the contrast is below the limits.
    pub rejected_low_contrast: usize,
    /// … because the profile climbs back through the level near the crossing.
    pub rejected_ambiguous: usize,
    /// Mean local part level.
    pub mean_part_level: f64,
    /// Mean local background level.
    pub mean_background_level: f64,
    /// Mean crossing level.
    pub mean_edge_level: f64,
    /// Mean distance (µm) from an edge voxel's centre to its surface point.
    pub mean_offset_um: f64,
}

#[derive(Debug, Clone, Copy)]
enum Reject {
    Flat,
    NoCrossing,
    LowContrast,
    Ambiguous,
}

struct Found {
    point: Point3,
    normal: Vector3,
    part: f64,
    background: f64,
    level: f64,
    offset_um: f64,
}

/// The lightly smoothed gray field around one voxel at a time: smoothed samples are
/// computed on demand and cached in a small region (generation-stamped, so moving it to the
/// next voxel costs nothing), trilinear interpolation on top.
struct Field<'a, T: Voxel> {
    data: &'a [T],
    n: [isize; 3],
    kernel: Vec<f32>,
    /// The 3-D kernel as (linear offset, weight), for voxels whose stencil is inside.
    taps: Vec<(isize, f32)>,
    r: isize,
    half: isize,
    /// Cached region size: the voxel's block plus a run of the row in x.
    side: [isize; 3],
    origin: [isize; 3],
    cache: Vec<f32>,
    stamp: Vec<u32>,
    generation: u32,
}

impl<'a, T: Voxel> Field<'a, T> {
    fn new(v: &'a Volume<T>, sigma: f64, half: isize) -> Self {
        let r = if sigma > 0.0 { ((2.5 * sigma).round() as isize).clamp(1, 8) } else { 0 };
        let mut kernel: Vec<f32> = (-r..=r)
            .map(|d| if r == 0 { 1.0 } else { (-(d * d) as f64 / (2.0 * sigma * sigma)).exp() as f32 })
            .collect();
        let sum: f32 = kernel.iter().sum();
        kernel.iter_mut().for_each(|w| *w /= sum);
        // Edge voxels come in runs along rows: the region reaches RUN voxels further in x so
        // that consecutive voxels of a run reuse each other's smoothed samples.
        const RUN: isize = 48;
        let side = [2 * half + 1 + RUN, 2 * half + 1, 2 * half + 1];
        let cells = (side[0] * side[1] * side[2]) as usize;
        let n = [v.dims[0] as isize, v.dims[1] as isize, v.dims[2] as isize];
        let mut taps = Vec::with_capacity(kernel.len().pow(3));
        for dz in -r..=r {
            for dy in -r..=r {
                for dx in -r..=r {
                    let w = kernel[(dx + r) as usize] * kernel[(dy + r) as usize] * kernel[(dz + r) as usize];
                    taps.push((dx + n[0] * (dy + n[1] * dz), w));
                }
            }
        }
        Field {
            data: &v.data,
            n,
            kernel,
            taps,
            r,
            half,
            side,
            origin: [0; 3],
            cache: vec![0.0; cells],
            stamp: vec![0; cells],
            generation: 0,
        }
    }

    /// Makes the cache cover voxel c's block, keeping it when it already does (the next
    /// voxel of a row run) and re-anchoring it at the block otherwise.
    fn begin(&mut self, c: [isize; 3]) {
        let covered =
            (0..3).all(|a| c[a] - self.half >= self.origin[a] && c[a] + self.half < self.origin[a] + self.side[a]);
        if covered && self.generation != 0 {
            return;
        }
        self.origin = [c[0] - self.half, c[1] - self.half, c[2] - self.half];
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.stamp.fill(0);
            self.generation = 1;
        }
    }

    #[inline]
    fn raw(&self, x: isize, y: isize, z: isize) -> f32 {
        let [nx, ny, _] = self.n;
        self.data[(x + nx * (y + ny * z)) as usize].to_f32()
    }

    /// Smoothed sample at voxel (x, y, z), coordinates clamped into the volume (the
    /// border is replicated).
    fn smoothed(&mut self, x: isize, y: isize, z: isize) -> f32 {
        let x = x.clamp(0, self.n[0] - 1);
        let y = y.clamp(0, self.n[1] - 1);
        let z = z.clamp(0, self.n[2] - 1);
        let (a, b, c) = (x - self.origin[0], y - self.origin[1], z - self.origin[2]);
        let [sx, sy, sz] = self.side;
        let inside = (0..sx).contains(&a) && (0..sy).contains(&b) && (0..sz).contains(&c);
        let slot = if inside { (a + sx * (b + sy * c)) as usize } else { usize::MAX };
        if inside && self.stamp[slot] == self.generation {
            return self.cache[slot];
        }
        let r = self.r;
        let value = if r == 0 {
            self.raw(x, y, z)
        } else if x >= r && y >= r && z >= r && x < self.n[0] - r && y < self.n[1] - r && z < self.n[2] - r {
            // Stencil inside the volume: no clamping.
            let base = x + self.n[0] * (y + self.n[1] * z);
            self.taps.iter().map(|&(o, w)| w * self.data[(base + o) as usize].to_f32()).sum()
        } else {
            let mut acc = 0.0f32;
            for dz in -r..=r {
                let zz = (z + dz).clamp(0, self.n[2] - 1);
                let wz = self.kernel[(dz + r) as usize];
                for dy in -r..=r {
                    let yy = (y + dy).clamp(0, self.n[1] - 1);
                    let wzy = wz * self.kernel[(dy + r) as usize];
                    let mut row = 0.0f32;
                    for dx in -r..=r {
                        let xx = (x + dx).clamp(0, self.n[0] - 1);
                        row += self.kernel[(dx + r) as usize] * self.raw(xx, yy, zz);
                    }
                    acc += wzy * row;
                }
            }
            acc
        };
        if inside {
            self.cache[slot] = value;
            self.stamp[slot] = self.generation;
        }
        value
    }

    /// Trilinear interpolation of the smoothed field at index coordinates `u` (voxel
    /// (i, j, k)'s centre at u = (i, j, k)), clamped into the volume.
    fn at(&mut self, u: [f64; 3]) -> f64 {
        let mut i0 = [0isize; 3];
        let mut f = [0f64; 3];
        for a in 0..3 {
            let ua = u[a].clamp(0.0, (self.n[a] - 1) as f64);
            // ua ≥ 0, so truncation is the floor (and much cheaper than a libm call).
            i0[a] = ua as isize;
            f[a] = ua - i0[a] as f64;
        }
        if self.r == 0 {
            // Unsmoothed: read the eight samples directly.
            let [nx, ny, nz] = self.n;
            let (x1, y1, z1) = ((i0[0] + 1).min(nx - 1), (i0[1] + 1).min(ny - 1), (i0[2] + 1).min(nz - 1));
            let g = |x: isize, y: isize, z: isize| self.data[(x + nx * (y + ny * z)) as usize].to_f32() as f64;
            let (x0, y0, z0) = (i0[0], i0[1], i0[2]);
            let c00 = g(x0, y0, z0) + f[0] * (g(x1, y0, z0) - g(x0, y0, z0));
            let c10 = g(x0, y1, z0) + f[0] * (g(x1, y1, z0) - g(x0, y1, z0));
            let c01 = g(x0, y0, z1) + f[0] * (g(x1, y0, z1) - g(x0, y0, z1));
            let c11 = g(x0, y1, z1) + f[0] * (g(x1, y1, z1) - g(x0, y1, z1));
            let c0 = c00 + f[1] * (c10 - c00);
            let c1 = c01 + f[1] * (c11 - c01);
            return c0 + f[2] * (c1 - c0);
        }
        let mut acc = 0.0;
        for dz in 0..2isize {
            let wz = if dz == 0 { 1.0 - f[2] } else { f[2] };
            if wz == 0.0 {
                continue;
            }
            for dy in 0..2isize {
                let wy = if dy == 0 { 1.0 - f[1] } else { f[1] };
                if wy == 0.0 {
                    continue;
                }
                for dx in 0..2isize {
                    let wx = if dx == 0 { 1.0 - f[0] } else { f[0] };
                    if wx == 0.0 {
                        continue;
                    }
                    acc += wz * wy * wx * self.smoothed(i0[0] + dx, i0[1] + dy, i0[2] + dz) as f64;
                }
            }
        }
        acc
    }

    /// Sobel-type gradient (per voxel step) of the smoothed field at voxel centre c:
    /// central difference along each axis, weighted (1, 2, 1)/4 across the other two.
    fn sobel(&mut self, c: [isize; 3]) -> [f64; 3] {
        const W: [f64; 3] = [0.25, 0.5, 0.25];
        let mut g = [0.0; 3];
        let [nx, ny, nz] = self.n;
        if self.r == 0 && c[0] >= 1 && c[1] >= 1 && c[2] >= 1 && c[0] < nx - 1 && c[1] < ny - 1 && c[2] < nz - 1 {
            // Unsmoothed, stencil inside: direct reads.
            let base = c[0] + nx * (c[1] + ny * c[2]);
            let stride = [1, nx, nx * ny];
            for (a, ga) in g.iter_mut().enumerate() {
                let (sb, sd) = (stride[(a + 1) % 3], stride[(a + 2) % 3]);
                for p in -1..=1isize {
                    for q in -1..=1isize {
                        let o = base + p * sb + q * sd;
                        let dv =
                            self.data[(o + stride[a]) as usize].to_f32() - self.data[(o - stride[a]) as usize].to_f32();
                        *ga += W[(p + 1) as usize] * W[(q + 1) as usize] * 0.5 * dv as f64;
                    }
                }
            }
            return g;
        }
        for (a, ga) in g.iter_mut().enumerate() {
            let (b, d) = ((a + 1) % 3, (a + 2) % 3);
            for p in -1..=1isize {
                for q in -1..=1isize {
                    let w = W[(p + 1) as usize] * W[(q + 1) as usize];
                    let mut hi = c;
                    let mut lo = c;
                    hi[a] += 1;
                    lo[a] -= 1;
                    hi[b] += p;
                    lo[b] += p;
                    hi[d] += q;
                    lo[d] += q;
                    let dv = self.smoothed(hi[0], hi[1], hi[2]) - self.smoothed(lo[0], lo[1], lo[2]);
                    *ga += w * 0.5 * dv as f64;
                }
            }
        }
        g
    }
}

/// Median and robust standard deviation (1.4826 × median absolute deviation) of `v`
/// (reordered; non-empty).
fn median_and_sigma(v: &mut [f64]) -> (f64, f64) {
    let med = median(v);
    for x in v.iter_mut() {
        *x = (*x - med).abs();
    }
    (med, 1.4826 * median(v))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_unstable_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

struct Locator<'a, T: Voxel> {
    field: Field<'a, T>,
    s: [f64; 3],
    opts: SubvoxelOptions,
    k_max: isize,
    profile: Vec<f64>,
    scratch: Vec<f64>,
}

impl<'a, T: Voxel> Locator<'a, T> {
    fn new(v: &'a Volume<T>, opts: &SubvoxelOptions) -> Self {
        let reach = opts.max_offset + opts.plateau_gap + opts.plateau_length;
        let k_max = (reach / opts.step).ceil() as isize;
        // Block half-size: the ray's reach plus the interpolation and difference stencils.
        let half = ((reach.ceil() as isize) + 2).min(24);
        Locator {
            field: Field::new(v, opts.smoothing_sigma, half),
            s: v.voxel_size,
            opts: *opts,
            k_max,
            profile: vec![0.0; (2 * k_max + 1) as usize],
            scratch: Vec::new(),
        }
    }

    #[inline]
    fn p(&self, k: isize) -> f64 {
        self.profile[(k + self.k_max) as usize]
    }

    /// The downward crossing of `level` (p(k) ≥ level > p(k+1)) whose linear estimate is
    /// nearest to `reference`, within `max_offset` of the voxel centre: (k, estimate).
    fn nearest_crossing(&self, level: f64, reference: f64) -> Option<(isize, f64)> {
        let h = self.opts.step;
        let mut best: Option<(isize, f64)> = None;
        for k in -self.k_max..self.k_max {
            let (a, b) = (self.p(k), self.p(k + 1));
            if a >= level && b < level {
                let t = (k as f64 + (a - level) / (a - b)) * h;
                if t.abs() <= self.opts.max_offset
                    && best.is_none_or(|(_, tb)| (t - reference).abs() < (tb - reference).abs())
                {
                    best = Some((k, t));
                }
            }
        }
        best
    }

    /// Median and robust sigma of the profile for t in [t_lo, t_hi].
    fn plateau(&mut self, t_lo: f64, t_hi: f64) -> (f64, f64) {
        let h = self.opts.step;
        let k_lo = ((t_lo / h).ceil() as isize).max(-self.k_max);
        let k_hi = ((t_hi / h).floor() as isize).min(self.k_max);
        self.scratch.clear();
        for k in k_lo..=k_hi.max(k_lo) {
            let v = self.profile[(k.min(self.k_max) + self.k_max) as usize];
            self.scratch.push(v);
        }
        let mut buf = std::mem::take(&mut self.scratch);
        let r = median_and_sigma(&mut buf);
        self.scratch = buf;
        r
    }

    /// Refines the crossing of `level` in sample interval [kc, kc + 1] on the continuous
    /// interpolated profile (Illinois variant of regula falsi).
    fn refine_crossing(&mut self, kc: isize, tc: f64, level: f64, pos: &impl Fn(f64) -> [f64; 3]) -> f64 {
        let h = self.opts.step;
        let (mut ta, mut tb) = (kc as f64 * h, (kc + 1) as f64 * h);
        let (mut fa, mut fb) = (self.p(kc) - level, self.p(kc + 1) - level);
        let mut t = tc;
        let mut side = 0i8;
        for _ in 0..40 {
            if (tb - ta).abs() < 1e-6 || fa == fb {
                break;
            }
            t = (ta * fb - tb * fa) / (fb - fa);
            let ft = self.field.at(pos(t)) - level;
            if ft == 0.0 {
                break;
            }
            if (ft > 0.0) == (fa > 0.0) {
                ta = t;
                fa = ft;
                if side == -1 {
                    fb *= 0.5;
                }
                side = -1;
            } else {
                tb = t;
                fb = ft;
                if side == 1 {
                    fa *= 0.5;
                }
                side = 1;
            }
        }
        t
    }

    /// The profile at t, linear between samples.
    fn p_at(&self, t: f64) -> f64 {
        let h = self.opts.step;
        let x = (t / h).clamp(-self.k_max as f64, self.k_max as f64);
        let k = (x.floor() as isize).min(self.k_max - 1);
        let f = x - k as f64;
        (1.0 - f) * self.p(k) + f * self.p(k + 1)
    }

    /// ∫ (p(t) − base) dt over [lo, hi], trapezoids on the samples (exact for the
    /// piecewise-linear profile).
    fn integral(&self, lo: f64, hi: f64, base: f64) -> f64 {
        let h = self.opts.step;
        let k_a = (lo / h).ceil() as isize;
        let k_b = (hi / h).floor() as isize;
        if k_a > k_b {
            return 0.5 * (self.p_at(lo) + self.p_at(hi) - 2.0 * base) * (hi - lo);
        }
        let mut sum = 0.5 * (self.p_at(lo) + self.p(k_a) - 2.0 * base) * (k_a as f64 * h - lo);
        for k in k_a..k_b {
            sum += 0.5 * (self.p(k) + self.p(k + 1) - 2.0 * base) * h;
        }
        sum + 0.5 * (self.p(k_b) + self.p_at(hi) - 2.0 * base) * (hi - k_b as f64 * h)
    }

    fn locate(&mut self, i: usize, j: usize, k: usize) -> Result<Found, Reject> {
        let c = [i as isize, j as isize, k as isize];
        let s = self.s;
        self.field.begin(c);
        let gv = self.field.sobel(c);
        let g = Vector3::new(gv[0] / s[0], gv[1] / s[1], gv[2] / s[2]);
        let gn = g.norm();
        // Gray levels are finite samples, so no NaN reaches these comparisons.
        if gn * s[0].max(s[1]).max(s[2]) <= 1e-6 {
            return Err(Reject::Flat);
        }
        let n = -g / gn;
        // Index-space direction of the ray and the µm length of one "voxel along n".
        let e = Vector3::new(n.x / s[0], n.y / s[1], n.z / s[2]);
        let um_per_voxel = 1.0 / e.norm();
        let e = e * um_per_voxel;
        let uc = [i as f64, j as f64, k as f64];
        let h = self.opts.step;
        let pos = |t: f64| [uc[0] + t * e.x, uc[1] + t * e.y, uc[2] + t * e.z];
        for kk in -self.k_max..=self.k_max {
            let v = self.field.at(pos(kk as f64 * h));
            self.profile[(kk + self.k_max) as usize] = v;
        }
        let o = self.opts;
        // First pass: crossing of the profile's mid-range (or of the given levels).
        let a0 = o.part_level.unwrap_or_else(|| (-self.k_max..=0).map(|q| self.p(q)).fold(f64::MIN, f64::max));
        let b0 = o.background_level.unwrap_or_else(|| (0..=self.k_max).map(|q| self.p(q)).fold(f64::MAX, f64::min));
        if a0 <= b0 {
            return Err(Reject::LowContrast);
        }
        let y0 = o.edge_level.unwrap_or(0.5 * (a0 + b0));
        let (_, t0) = self.nearest_crossing(y0, 0.0).ok_or(Reject::NoCrossing)?;
        // Local plateaus beyond the transition on either side of the first crossing.
        let (gap, len) = (o.plateau_gap, o.plateau_length);
        let (a, na) = match o.part_level {
            Some(v) => (v, 0.0),
            None => self.plateau(t0 - gap - len, t0 - gap),
        };
        let (b, nb) = match o.background_level {
            Some(v) => (v, 0.0),
            None => self.plateau(t0 + gap, t0 + gap + len),
        };
        let contrast = a - b;
        if !(contrast > 0.0 && contrast >= o.min_contrast && contrast >= o.min_contrast_to_noise * na.max(nb)) {
            return Err(Reject::LowContrast);
        }
        let level = o.edge_level.unwrap_or(0.5 * (a + b));
        let (kc, tc) = self.nearest_crossing(level, t0).ok_or(Reject::NoCrossing)?;
        // A clean crossing: the profile does not climb back through the level nearby.
        let k_lo = (((tc - gap) / h).floor() as isize).max(-self.k_max);
        let k_hi = (((tc + gap) / h).ceil() as isize).min(self.k_max);
        for q in k_lo..k_hi {
            if self.p(q) < level && self.p(q + 1) >= level {
                return Err(Reject::Ambiguous);
            }
        }
        let t = if o.edge_level.is_none() && o.method == SubvoxelMethod::PartialVolume {
            // Edge position preserving the partial-volume area, on a window of ± gap
            // centred on the estimate (twice: the first centre is the level crossing).
            let mut t = tc;
            for _ in 0..2 {
                if t.abs() > o.max_offset {
                    return Err(Reject::NoCrossing);
                }
                t = t - gap + self.integral(t - gap, t + gap, b) / contrast;
            }
            if t.abs() > o.max_offset || (t - tc).abs() > 1.0 {
                return Err(Reject::Ambiguous);
            }
            t
        } else {
            self.refine_crossing(kc, tc, level, &pos)
        };
        let u = pos(t);
        let point = Point3::new((u[0] + 0.5) * s[0], (u[1] + 0.5) * s[1], (u[2] + 0.5) * s[2]);
        // Normal: −∇G at the point by central differences of the interpolated field.
        let mut gp = Vector3::zeros();
        for a in 0..3 {
            let (mut hi, mut lo) = (u, u);
            hi[a] += 0.5;
            lo[a] -= 0.5;
            gp[a] = (self.field.at(hi) - self.field.at(lo)) / s[a];
        }
        let gpn = gp.norm();
        let normal = if gpn * s[0].max(s[1]).max(s[2]) > 1e-6 && -gp.dot(&n) > 0.0 { -gp / gpn } else { n };
        Ok(Found { point, normal, part: a, background: b, level, offset_um: t.abs() * um_per_voxel })
    }
}

#[derive(Default)]
struct SectionResult {
    points: Vec<Point3>,
    normals: Vec<Vector3>,
    edge_voxels: usize,
    rejects: [usize; 4],
    sums: [f64; 4],
}

/// Each surface point located from the gray levels to a fraction of a voxel, with an
/// outward unit normal (scan frame, µm). One search per binary-edge voxel of `mask` (the
/// segmented part: particles removed from it produce no points); the method, the
/// rejection rules and how [`SubvoxelOptions::edge_level`] interacts are in the module
/// documentation. Points come in section, row, column order of their edge voxels.
///
/// Inconsistent input (volume and mask on different grids, invalid options) gives an
/// empty cloud and an all-zero report; use [`try_subvoxel_surface`] to get the error.
///
/// # Example
/// ```
/// use mesometry_core::volume::{Mask, Volume, subvoxel::{subvoxel_surface, SubvoxelOptions}};
/// // A flat edge: part (250) for x < 6.3 voxels, background (50) beyond, with the
/// // partial-volume mix in the voxel that the surface cuts.
/// let (nx, ny, nz) = (12, 6, 6);
/// let edge = 6.3;
/// let mut data = vec![0u8; nx * ny * nz];
/// let mut mask = Mask::empty([nx, ny, nz], [1.0; 3]);
/// for n in 0..data.len() {
///     let i = (n % nx) as f64;
///     let cover = (edge - i).clamp(0.0, 1.0); // fraction of voxel [i, i+1) in the part
///     data[n] = (50.0 + 200.0 * cover).round() as u8;
///     mask.set_index(n, cover >= 0.5);
/// }
/// let v = Volume::try_new([nx, ny, nz], [1.0; 3], data).unwrap();
/// let (cloud, report) = subvoxel_surface(&v, &mask, &SubvoxelOptions::default());
/// assert!(report.points > 0);
/// // Interior of the face (away from the volume border): at x = 6.3 µm, normal +x.
/// let (p, n) = cloud.points.iter().zip(cloud.normals.as_ref().unwrap())
///     .find(|(p, n)| n.x > 0.99 && (p.y - 3.0).abs() < 1.0 && (p.z - 3.0).abs() < 1.0).unwrap();
/// assert!((p.x - edge).abs() < 0.02, "{}", p.x);
/// assert!(n.x > 0.999);
/// ```
pub fn subvoxel_surface<T: Voxel>(v: &Volume<T>, mask: &Mask, opts: &SubvoxelOptions) -> (PointCloud, SubvoxelReport) {
    try_subvoxel_surface(v, mask, opts).unwrap_or_default()
}

/// [`subvoxel_surface`], failing with [`CoreError::InvalidGeometry`] when the volume and
/// mask disagree (dimensions, voxel size, data length) or the options are invalid.
pub fn try_subvoxel_surface<T: Voxel>(
    v: &Volume<T>,
    mask: &Mask,
    opts: &SubvoxelOptions,
) -> Result<(PointCloud, SubvoxelReport), CoreError> {
    opts.validate()?;
    check_mask(mask)?;
    let n = v.dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    if n != Some(v.data.len()) {
        return Err(CoreError::InvalidGeometry(format!(
            "volume of dimensions {:?} holds {} samples",
            v.dims,
            v.data.len()
        )));
    }
    if v.dims != mask.dims {
        return Err(CoreError::InvalidGeometry(format!(
            "mask dimensions {:?} differ from the volume's {:?}",
            mask.dims, v.dims
        )));
    }
    let same_size = v.voxel_size.iter().zip(&mask.voxel_size).all(|(a, b)| (a - b).abs() <= 1e-9 * a.abs().max(1.0));
    if !same_size || !v.voxel_size.iter().all(|x| x.is_finite() && *x > 0.0) {
        return Err(CoreError::InvalidGeometry(format!(
            "mask voxel size {:?} µm differs from the volume's {:?}",
            mask.voxel_size, v.voxel_size
        )));
    }
    let sections: Vec<SectionResult> = (0..v.dims[2])
        .into_par_iter()
        .map(|k| {
            let mut loc = Locator::new(v, opts);
            let mut out = SectionResult::default();
            let mut seeds = Vec::new();
            for_each_edge_voxel_in_section(mask, k, opts.volume_border_is_background, |i, j, _| seeds.push((i, j)));
            out.edge_voxels = seeds.len();
            for (i, j) in seeds {
                match loc.locate(i, j, k) {
                    Ok(f) => {
                        out.points.push(f.point);
                        out.normals.push(f.normal);
                        out.sums[0] += f.part;
                        out.sums[1] += f.background;
                        out.sums[2] += f.level;
                        out.sums[3] += f.offset_um;
                    }
                    Err(r) => out.rejects[r as usize] += 1,
                }
            }
            out
        })
        .collect();
    let mut report = SubvoxelReport::default();
    let total: usize = sections.iter().map(|s| s.points.len()).sum();
    let mut points = Vec::with_capacity(total);
    let mut normals = Vec::with_capacity(total);
    let mut sums = [0.0; 4];
    for s in sections {
        report.edge_voxels += s.edge_voxels;
        report.rejected_flat += s.rejects[Reject::Flat as usize];
        report.rejected_no_crossing += s.rejects[Reject::NoCrossing as usize];
        report.rejected_low_contrast += s.rejects[Reject::LowContrast as usize];
        report.rejected_ambiguous += s.rejects[Reject::Ambiguous as usize];
        for (a, b) in sums.iter_mut().zip(s.sums) {
            *a += b;
        }
        points.extend(s.points);
        normals.extend(s.normals);
    }
    report.points = points.len();
    report.rejected = report.edge_voxels - report.points;
    if report.points > 0 {
        let m = report.points as f64;
        report.mean_part_level = sums[0] / m;
        report.mean_background_level = sums[1] / m;
        report.mean_edge_level = sums[2] / m;
        report.mean_offset_um = sums[3] / m;
    }
    Ok((PointCloud { points, normals: Some(normals), scalars: Vec::new() }, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A planar edge x = `edge` (voxels) with exact partial-volume coverage, no blur.
    fn planar(edge: f64, s: [f64; 3]) -> (Volume<u8>, Mask) {
        let d = [14, 8, 8];
        let mut data = vec![0u8; d[0] * d[1] * d[2]];
        let mut mask = Mask::empty(d, s);
        for (n, g) in data.iter_mut().enumerate() {
            let i = (n % d[0]) as f64;
            let cover = (edge - i).clamp(0.0, 1.0);
            *g = (40.0 + 215.0 * cover).round() as u8;
            mask.set_index(n, cover >= 0.5);
        }
        (Volume::try_new(d, s, data).unwrap(), mask)
    }

    #[test]
    fn planar_edge_is_found_at_its_partial_volume_position() {
        for edge in [6.05, 6.3, 6.5, 6.71, 6.95] {
            let s = [1.77, 1.77, 0.55];
            let (v, m) = planar(edge, s);
            for sigma in [0.0, 0.5] {
                let opts = SubvoxelOptions { smoothing_sigma: sigma, ..Default::default() };
                let (cloud, rep) = subvoxel_surface(&v, &m, &opts);
                assert_eq!(
                    rep.rejected,
                    rep.rejected_flat + rep.rejected_no_crossing + rep.rejected_low_contrast + rep.rejected_ambiguous
                );
                let nr = cloud.normals.as_ref().unwrap();
                let mut seen = 0;
                for (p, n) in cloud.points.iter().zip(nr) {
                    if n.x > 0.99 && p.y > 2.0 * s[1] && p.y < 6.0 * s[1] && p.z > 2.0 * s[2] && p.z < 6.0 * s[2] {
                        // The area method is exact on the partial-volume ramp, smoothed or not (the
                        // kernel preserves area); what remains is the u8 rounding of the
                        // coverage, ≤ 0.5/215 = 0.0023 voxel.
                        assert!((p.x / s[0] - edge).abs() < 0.003, "edge {edge}: {}", p.x / s[0]);
                        seen += 1;
                    }
                }
                assert!(seen >= 16, "{seen}");
                // The face at the volume's −x border has a flat profile: rejected, not placed.
                assert!(rep.rejected_flat + rep.rejected_no_crossing + rep.rejected_low_contrast > 0);
            }
        }
    }

    #[test]
    fn level_crossing_follows_the_interpolated_ramp() {
        // Closed form: the smoothed samples of the ramp …, 1, f, 0, … (kernel w₀, w₁ from
        // σ = 0.5) are S₅ = w₁ + w₀ + w₁f, S₆ = w₁ + w₀f, S₇ = w₁f; linear interpolation
        // between the centres crosses ½ at u = 5 + (S₅ − ½)/(S₅ − S₆) (or from 6 to 7 when
        // S₆ ≥ ½), i.e. at x = u + ½ voxel.
        let e2 = (-2.0f64).exp();
        let (w0, w1) = (1.0 / (1.0 + 2.0 * e2), e2 / (1.0 + 2.0 * e2));
        for edge in [6.3, 6.5, 6.7] {
            let (v, m) = planar(edge, [1.0; 3]);
            let f = (v.get(6, 4, 4) as f64 - 40.0) / 215.0;
            let (s5, s6) = (w1 + w0 + w1 * f, w1 + w0 * f);
            let u = if s6 >= 0.5 {
                let s7 = w1 * f;
                6.0 + (s6 - 0.5) / (s6 - s7)
            } else {
                5.0 + (s5 - 0.5) / (s5 - s6)
            };
            let expected = u + 0.5;
            // Unsmoothed, the samples are 1, f, 0 themselves.
            let raw = if f >= 0.5 { 6.0 + (f - 0.5) / f } else { 5.0 + 0.5 / (1.0 - f) } + 0.5;
            for (sigma, expected) in [(0.5, expected), (0.0, raw)] {
                let opts = SubvoxelOptions {
                    method: SubvoxelMethod::LevelCrossing,
                    smoothing_sigma: sigma,
                    ..Default::default()
                };
                let (cloud, _) = subvoxel_surface(&v, &m, &opts);
                let mut seen = 0;
                for (p, n) in cloud.points.iter().zip(cloud.normals.as_ref().unwrap()) {
                    if n.x > 0.99 && p.y > 2.0 && p.y < 6.0 && p.z > 2.0 && p.z < 6.0 {
                        // f32 smoothing: ~1e-6 relative.
                        assert!((p.x - expected).abs() < 1e-4, "edge {edge} σ {sigma}: {} vs {expected}", p.x);
                        seen += 1;
                    }
                }
                assert!(seen >= 16);
            }
            // … which is off the true edge except at the symmetric ramp fraction ½ (the
            // area method is exact: planar_edge_is_found_at_its_partial_volume_position).
            if edge != 6.5 {
                assert!((expected - edge).abs() > 0.04);
            } else {
                // Only the u8 rounding (0.0023 of coverage), through the smoothed ramp's
                // slope of ≈ 0.45 per voxel: ≈ 0.005 voxel.
                assert!((expected - edge).abs() < 0.008);
            }
        }
    }

    #[test]
    fn fixed_level_moves_the_surface_and_bad_input_is_an_error() {
        let (v, m) = planar(6.5, [1.0; 3]);
        let opts = SubvoxelOptions { edge_level: Some(200.0), ..Default::default() };
        let (cloud, _) = subvoxel_surface(&v, &m, &opts);
        // Level 200 on the 40 … 255 ramp of voxel 6: coverage (200−40)/215 ≈ 0.744, so the
        // crossing is inside the part, left of the half-way crossing at 6.5.
        let xs: Vec<f64> = cloud
            .points
            .iter()
            .zip(cloud.normals.as_ref().unwrap())
            .filter(|(p, n)| n.x > 0.99 && p.y > 2.0 && p.y < 6.0 && p.z > 2.0 && p.z < 6.0)
            .map(|(p, _)| p.x)
            .collect();
        assert!(!xs.is_empty());
        assert!(xs.iter().all(|x| *x < 6.45 && *x > 5.8), "{xs:?}");
        let other = Mask::empty([3, 3, 3], [1.0; 3]);
        assert!(try_subvoxel_surface(&v, &other, &SubvoxelOptions::default()).is_err());
        let bad = SubvoxelOptions { step: 0.0, ..Default::default() };
        assert!(try_subvoxel_surface(&v, &m, &bad).is_err());
        let bad = SubvoxelOptions { part_level: Some(10.0), background_level: Some(20.0), ..Default::default() };
        assert!(bad.validate().is_err());
        let (c, r) = subvoxel_surface(&v, &other, &SubvoxelOptions::default());
        assert!(c.is_empty() && r.points == 0);
    }

    #[test]
    fn median_and_robust_sigma() {
        let mut v = [3.0, 1.0, 2.0, 100.0, 2.0];
        let (m, s) = median_and_sigma(&mut v);
        assert_eq!(m, 2.0);
        assert!((s - 1.4826).abs() < 1e-12);
    }
}
