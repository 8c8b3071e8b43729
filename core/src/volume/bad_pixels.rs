//! Bad-pixel repair: camera pixels stuck across the whole stack.
//!
//! A stuck (dead, hot or frozen) camera pixel has the same position in every section, so
//! it is found from per-pixel statistics over all sections, always *relative to its
//! in-plane neighbours* — a pixel deep inside a saturated part is legitimately constant at
//! ≈ 255, and so are its neighbours.
//!
//! Per pixel and section the value v is compared with the range [lo, hi] of its (up to 8)
//! in-plane neighbours; it is *far outside* when it lies beyond the range by more than
//! `max(hi − lo, min_margin · full scale)` — i.e. farther out than the neighbours spread.
//! For Gaussian noise this needs a ≈ 4σ excursion beyond the largest of eight neighbours
//! (probability ~10⁻⁵ per section), so legitimate pixels essentially never qualify. A
//! pixel is flagged when either
//! - it is far outside in at least `outlier_fraction` of the sections, or
//! - it is *frozen* — temporal standard deviation ≤ `frozen_std · full scale` while the
//!   median temporal standard deviation of its neighbours is `vary_ratio` times larger —
//!   and far outside in at least `frozen_outlier_fraction` of the sections (a frozen pixel
//!   that always agrees with its neighbours is harmless and not distinguishable from a
//!   constant region, e.g. a corner of a saturated part).
//!
//! Flagged pixels are replaced, section by section, by the median of the unflagged pixels
//! of their 3×3 window (the bad centre excluded; for an even count, the mean of the two
//! middle values rounded half up).
//!
//! The statistics are over the stack as given: run this before section-shift correction
//! moves a stuck camera pixel to a second position — [`BadPixelDetector`] screens the raw
//! sections as they stream from disk.
use super::{Volume, Voxel};
use rayon::prelude::*;
use serde::Serialize;

/// Options of [`repair_bad_pixels`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BadPixelOptions {
    /// Flag a pixel far outside its neighbours' range in at least this fraction of the
    /// sections (default 0.5: "in most sections").
    pub outlier_fraction: f64,
    /// Temporal standard deviation at or below which a pixel counts as frozen, as a
    /// fraction of full scale (default 0.002 ≈ 0.5 gray level of 8-bit data).
    pub frozen_std: f64,
    /// A frozen pixel's neighbours must vary this many times more (median temporal
    /// standard deviation; default 4).
    pub vary_ratio: f64,
    /// A frozen pixel is flagged if far outside in at least this fraction of the sections
    /// (default 0.05).
    pub frozen_outlier_fraction: f64,
    /// Least margin beyond the neighbours' range, as a fraction of full scale (default 0.02
    /// ≈ 5 gray levels of 8-bit data), so flat, noise-free regions never produce outliers.
    pub min_margin: f64,
}

impl Default for BadPixelOptions {
    fn default() -> Self {
        BadPixelOptions { outlier_fraction: 0.5, frozen_std: 0.002, vary_ratio: 4.0, frozen_outlier_fraction: 0.05, min_margin: 0.02 }
    }
}

/// A pixel found stuck across the stack.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BadPixel {
    /// Column.
    pub i: usize,
    /// Row.
    pub j: usize,
    /// Its mean gray level over the sections before repair.
    pub level: f64,
}

/// Finds stuck pixels from their statistics over all sections and replaces them, in every
/// section, by the median of their good 3×3 neighbours. Returns the pixels repaired,
/// ordered by row then column. A stack of fewer than 3 sections, or images smaller than
/// 2×2, carry no usable statistics: nothing is flagged.
///
/// # Example
/// ```
/// use mesometry_core::volume::{Volume, bad_pixels::{repair_bad_pixels, BadPixelOptions}};
/// // 5×5 sections of a gentle ramp that varies from section to section; pixel (2, 2) is
/// // stuck at 255.
/// let (nx, ny, nz) = (5, 5, 8);
/// let mut data = Vec::new();
/// for k in 0..nz { for j in 0..ny { for i in 0..nx {
///     data.push(if (i, j) == (2, 2) { 255u8 } else { (40 + 3 * i + 2 * j + 7 * (k % 3)) as u8 });
/// } } }
/// let mut v = Volume::try_new([nx, ny, nz], [1.0; 3], data).unwrap();
/// let bad = repair_bad_pixels(&mut v, &BadPixelOptions::default());
/// assert_eq!((bad.len(), bad[0].i, bad[0].j), (1, 2, 2));
/// assert_eq!(v.get(2, 2, 0), 50); // median of the 8 neighbours 45,47,48,49 | 51,52,53,55
/// ```
pub fn repair_bad_pixels<T: Voxel>(v: &mut Volume<T>, opts: &BadPixelOptions) -> Vec<BadPixel> {
    let [nx, ny, nz] = v.dims;
    let plane = nx * ny;
    let mut det = BadPixelDetector::new(nx, ny, T::FULL_SCALE, opts);
    let mut wide = vec![0u16; plane];
    for k in 0..nz {
        for (w, g) in wide.iter_mut().zip(v.section(k)) {
            *w = g.to_u16();
        }
        det.push(&wide);
    }
    let found = det.finish();
    if !found.is_empty() {
        v.data.par_chunks_mut(plane).for_each(|sec| repair_section(sec, nx, ny, &found));
    }
    found
}

/// Raw sections buffered before the statistics are updated: the per-pixel accumulators
/// (20 bytes a pixel, ≈ 80 MB for a full camera frame) then cross memory once per batch
/// instead of once per section, which is what bounds the screening's speed otherwise.
const BATCH_SECTIONS: usize = 8;
/// Rows per parallel task: a band's accumulators stay in cache across a batch.
const BAND_ROWS: usize = 8;

/// Streaming form of [`repair_bad_pixels`]: accumulates the per-pixel statistics one
/// section at a time, so a stack can be screened on its raw sections — before section
/// shift correction moves a stuck camera pixel and before averaging — while it streams
/// from disk. Memory: 20 bytes per pixel of one section for the statistics, plus a batch
/// of 8 raw sections (16 bytes per pixel) that are screened together, rows in parallel.
#[derive(Debug, Clone)]
pub struct BadPixelDetector {
    nx: usize,
    ny: usize,
    full_scale: u16,
    opts: BadPixelOptions,
    /// Per pixel: sections in which it was far outside its neighbours' range.
    outliers: Vec<u32>,
    /// Per pixel: Σg and Σg² (exact integers).
    sum: Vec<u64>,
    sum_sq: Vec<u64>,
    /// Raw sections pushed but not yet screened (whole sections, at most a batch).
    pending: Vec<u16>,
    sections: usize,
}

impl BadPixelDetector {
    /// A detector for `nx × ny` sections of full scale `full_scale` (255 or 65 535).
    pub fn new(nx: usize, ny: usize, full_scale: u16, opts: &BadPixelOptions) -> Self {
        let n = nx * ny;
        BadPixelDetector {
            nx,
            ny,
            full_scale,
            opts: *opts,
            outliers: vec![0; n],
            sum: vec![0; n],
            sum_sq: vec![0; n],
            pending: Vec::new(),
            sections: 0,
        }
    }

    /// Adds one section (row-major `i + nx·j`, length `nx·ny`).
    pub fn push(&mut self, sec: &[u16]) {
        let (nx, ny) = (self.nx, self.ny);
        assert_eq!(sec.len(), nx * ny, "section length must be nx·ny");
        self.sections += 1;
        if nx < 2 || ny < 2 {
            return;
        }
        if self.pending.capacity() == 0 {
            self.pending.reserve_exact(BATCH_SECTIONS * nx * ny);
        }
        self.pending.extend_from_slice(sec);
        if self.pending.len() >= BATCH_SECTIONS * nx * ny {
            self.flush();
        }
    }

    /// Screens the pending sections into the statistics.
    fn flush(&mut self) {
        let (nx, ny) = (self.nx, self.ny);
        let plane = nx * ny;
        if plane == 0 || self.pending.is_empty() {
            return;
        }
        // `g` is far outside when g − hi > max(hi − lo, min_margin) (or lo − g > …). For
        // integer g, hi, lo that is g − hi > max(hi − lo, ⌊min_margin⌋); a margin beyond
        // any sample difference is capped (nothing can exceed it anyway).
        let min_margin = (self.opts.min_margin * self.full_scale as f64).max(0.0);
        let m = min_margin.floor().min(f64::from(1u32 << 20)) as i32;
        let pending = &self.pending;
        let batch = pending.len() / plane;
        let band = BAND_ROWS * nx;
        self.outliers
            .par_chunks_mut(band)
            .zip(self.sum.par_chunks_mut(band))
            .zip(self.sum_sq.par_chunks_mut(band))
            .enumerate()
            .for_each(|(b, ((out, sum), sq))| {
                let j0 = b * BAND_ROWS;
                for sec in pending.chunks_exact(plane).take(batch) {
                    let row = |j: usize| &sec[j * nx..(j + 1) * nx];
                    for (r, ((out, sum), sq)) in out.chunks_mut(nx).zip(sum.chunks_mut(nx)).zip(sq.chunks_mut(nx)).enumerate() {
                        let j = j0 + r;
                        // A missing neighbour row (image border) is replaced by the other
                        // one: duplicating a row leaves the neighbours' min and max as
                        // they are over the clipped window.
                        let up = row(if j > 0 { j - 1 } else { j + 1 });
                        let down = row(if j + 1 < ny { j + 1 } else { j - 1 });
                        screen_row(up, row(j), down, m, out, sum, sq);
                    }
                }
            });
        self.pending.clear();
    }

    /// The stuck pixels found, ordered by row then column. Fewer than 3 sections, or
    /// images smaller than 2×2, carry no usable statistics: nothing is flagged.
    pub fn finish(mut self) -> Vec<BadPixel> {
        let (nx, ny) = (self.nx, self.ny);
        if self.sections < 3 || nx < 2 || ny < 2 {
            return Vec::new();
        }
        self.flush();
        let opts = &self.opts;
        let fs = self.full_scale as f64;
        let n = self.sections as f64;
        // Sums of integers below 2⁵³: exact in f64.
        let std: Vec<f64> = self
            .sum
            .par_iter()
            .zip(&self.sum_sq)
            .map(|(&s, &s2)| {
                let (s, s2) = (s as f64, s2 as f64);
                (s2 / n - (s / n).powi(2)).max(0.0).sqrt()
            })
            .collect();
        let frozen_std = opts.frozen_std * fs;
        let mut found = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                let p = i + nx * j;
                let out_frac = self.outliers[p] as f64 / n;
                if out_frac < opts.frozen_outlier_fraction.min(opts.outlier_fraction) {
                    continue;
                }
                let mut flag = out_frac >= opts.outlier_fraction;
                if !flag && std[p] <= frozen_std && out_frac >= opts.frozen_outlier_fraction {
                    let mut nb: Vec<f64> = neighbours(i, j, nx, ny).map(|(ii, jj)| std[ii + nx * jj]).collect();
                    nb.sort_by(f64::total_cmp);
                    let med = median_sorted(&nb);
                    flag = med >= opts.vary_ratio * std[p].max(frozen_std);
                }
                if flag {
                    found.push(BadPixel { i, j, level: self.sum[p] as f64 / n });
                }
            }
        }
        found
    }
}

/// Screens one row `mid` of a section against its 8-neighbourhood (`up` and `down` are
/// the adjacent rows; at the image border a duplicate of the other one), updating the
/// row's outlier counts and sums. `m` is the least margin in gray levels. Needs ≥ 2 pixels.
fn screen_row(up: &[u16], mid: &[u16], down: &[u16], m: i32, out: &mut [u32], sum: &mut [u64], sq: &mut [u64]) {
    // The baseline x86-64 target has no unsigned 16-bit min/max (SSE4.1) and 128-bit
    // lanes only; with AVX2 the same loop runs several times faster. The check is cached.
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { screen_row_avx2(up, mid, down, m, out, sum, sq) };
    }
    screen_row_impl(up, mid, down, m, out, sum, sq)
}

/// [`screen_row_impl`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn screen_row_avx2(up: &[u16], mid: &[u16], down: &[u16], m: i32, out: &mut [u32], sum: &mut [u64], sq: &mut [u64]) {
    screen_row_impl(up, mid, down, m, out, sum, sq)
}

#[inline(always)]
fn screen_row_impl(up: &[u16], mid: &[u16], down: &[u16], m: i32, out: &mut [u32], sum: &mut [u64], sq: &mut [u64]) {
    let nx = mid.len();
    #[inline(always)]
    fn update(g: u16, lo: u16, hi: u16, m: i32, out: &mut u32, sum: &mut u64, sq: &mut u64) {
        let (g, lo, hi) = (g as i32, lo as i32, hi as i32);
        let margin = (hi - lo).max(m);
        *out += ((g > hi + margin) | (g < lo - margin)) as u32;
        *sum += g as u64;
        *sq += u64::from(g as u32 * g as u32); // < 2³² for 16-bit samples
    }
    // The border columns: a missing neighbour column is replaced by the other one, as for rows.
    for i in [0, nx - 1] {
        let (l, r) = if i == 0 { (1, 1) } else { (nx - 2, nx - 2) };
        let lo = up[l].min(up[i]).min(up[r]).min(down[l]).min(down[i]).min(down[r]).min(mid[l]).min(mid[r]);
        let hi = up[l].max(up[i]).max(up[r]).max(down[l]).max(down[i]).max(down[r]).max(mid[l]).max(mid[r]);
        update(mid[i], lo, hi, m, &mut out[i], &mut sum[i], &mut sq[i]);
    }
    // Interior: equal-length shifted slices, so the loop has no bounds checks and vectorises.
    let n = nx - 2;
    let (ul, uc, ur) = (&up[..n], &up[1..n + 1], &up[2..n + 2]);
    let (dl, dc, dr) = (&down[..n], &down[1..n + 1], &down[2..n + 2]);
    let (ml, mc, mr) = (&mid[..n], &mid[1..n + 1], &mid[2..n + 2]);
    let (out, sum, sq) = (&mut out[1..n + 1], &mut sum[1..n + 1], &mut sq[1..n + 1]);
    for t in 0..n {
        let lo = ul[t].min(uc[t]).min(ur[t]).min(dl[t]).min(dc[t]).min(dr[t]).min(ml[t]).min(mr[t]);
        let hi = ul[t].max(uc[t]).max(ur[t]).max(dl[t]).max(dc[t]).max(dr[t]).max(ml[t]).max(mr[t]);
        update(mc[t], lo, hi, m, &mut out[t], &mut sum[t], &mut sq[t]);
    }
}

/// Replaces the `bad` pixels of one section by the median of their unflagged 3×3
/// neighbours (for an even count, the mean of the two middle values rounded half up).
pub fn repair_section<T: Voxel>(sec: &mut [T], nx: usize, ny: usize, bad: &[BadPixel]) {
    if bad.is_empty() {
        return;
    }
    let is_bad = |i: usize, j: usize| bad.binary_search_by(|p| (p.j, p.i).cmp(&(j, i))).is_ok();
    let mut vals: Vec<f64> = Vec::with_capacity(8);
    for p in bad {
        vals.clear();
        vals.extend(
            neighbours(p.i, p.j, nx, ny)
                .filter(|&(ii, jj)| !is_bad(ii, jj))
                .map(|(ii, jj)| sec[ii + nx * jj].to_f32() as f64),
        );
        if !vals.is_empty() {
            vals.sort_by(f64::total_cmp);
            // Medians of integers are whole or halves; `from_f32` rounds halves up.
            sec[p.i + nx * p.j] = T::from_f32(median_sorted(&vals) as f32);
        }
    }
}

/// The in-plane 8-neighbourhood of (i, j), clipped at the image border.
fn neighbours(i: usize, j: usize, nx: usize, ny: usize) -> impl Iterator<Item = (usize, usize)> {
    let (i0, i1) = (i.saturating_sub(1), (i + 1).min(nx - 1));
    let (j0, j1) = (j.saturating_sub(1), (j + 1).min(ny - 1));
    (j0..=j1).flat_map(move |jj| (i0..=i1).map(move |ii| (ii, jj))).filter(move |&(ii, jj)| ii != i || jj != j)
}

fn median_sorted(v: &[f64]) -> f64 {
    let n = v.len();
    if n == 0 {
        return 0.0;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The screening statistics by the definition: every pixel against the range of its
    /// clipped 8-neighbourhood, in f64, one section at a time.
    fn brute_force(secs: &[Vec<u16>], nx: usize, ny: usize, min_margin: f64) -> Vec<(u32, u64, u64)> {
        let mut acc = vec![(0u32, 0u64, 0u64); nx * ny];
        for sec in secs {
            for j in 0..ny {
                for i in 0..nx {
                    let vals: Vec<f64> = neighbours(i, j, nx, ny).map(|(ii, jj)| sec[ii + nx * jj] as f64).collect();
                    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
                    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    let g = sec[i + nx * j];
                    let margin = (hi - lo).max(min_margin);
                    let a = &mut acc[i + nx * j];
                    a.0 += (g as f64 > hi + margin || (g as f64) < lo - margin) as u32;
                    a.1 += g as u64;
                    a.2 += g as u64 * g as u64;
                }
            }
        }
        acc
    }

    #[test]
    fn batched_screening_matches_the_definition() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        // Sizes with 2-pixel sides, a band remainder, and 11 sections = a batch + 3 pending.
        for &(nx, ny, fs) in &[(2usize, 2usize, 255u16), (7, 19, 255), (13, 2, 65535), (70, 9, 255)] {
            let secs: Vec<Vec<u16>> = (0..11)
                .map(|_| {
                    (0..nx * ny)
                        .map(|_| {
                            // Mostly a narrow band, sometimes a spike, so both outcomes occur.
                            let base = rng.random_range(100..110u32);
                            let v = if rng.random_bool(0.1) { rng.random_range(0..=fs as u32) } else { base * fs as u32 / 255 };
                            v as u16
                        })
                        .collect()
                })
                .collect();
            let opts = BadPixelOptions::default();
            let mut det = BadPixelDetector::new(nx, ny, fs, &opts);
            for s in &secs {
                det.push(s);
            }
            det.flush();
            let want = brute_force(&secs, nx, ny, opts.min_margin * fs as f64);
            for p in 0..nx * ny {
                assert_eq!((det.outliers[p], det.sum[p], det.sum_sq[p]), want[p], "{nx}×{ny}, pixel {p}");
            }
            assert!(want.iter().any(|a| a.0 > 0), "the data should produce outliers");
        }
    }
}
