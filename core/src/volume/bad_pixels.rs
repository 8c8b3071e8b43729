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

/// Streaming form of [`repair_bad_pixels`]: accumulates the per-pixel statistics one
/// section at a time, so a stack can be screened on its raw sections — before section
/// shift correction moves a stuck camera pixel and before averaging — while it streams
/// from disk. Memory: 24 bytes per pixel of one section.
#[derive(Debug, Clone)]
pub struct BadPixelDetector {
    nx: usize,
    ny: usize,
    full_scale: u16,
    opts: BadPixelOptions,
    /// Per pixel: sections far outside its neighbours' range, Σg, Σg².
    acc: Vec<(u32, f64, f64)>,
    sections: usize,
}

impl BadPixelDetector {
    /// A detector for `nx × ny` sections of full scale `full_scale` (255 or 65 535).
    pub fn new(nx: usize, ny: usize, full_scale: u16, opts: &BadPixelOptions) -> Self {
        BadPixelDetector { nx, ny, full_scale, opts: *opts, acc: vec![(0, 0.0, 0.0); nx * ny], sections: 0 }
    }

    /// Adds one section (row-major `i + nx·j`, length `nx·ny`).
    pub fn push(&mut self, sec: &[u16]) {
        let (nx, ny) = (self.nx, self.ny);
        assert_eq!(sec.len(), nx * ny, "section length must be nx·ny");
        self.sections += 1;
        if nx < 2 || ny < 2 {
            return;
        }
        let min_margin = (self.opts.min_margin * self.full_scale as f64).max(0.0);
        // Rows in parallel: each row reads 3 rows of the section.
        self.acc.par_chunks_mut(nx).enumerate().for_each(|(j, acc)| {
            let (j0, j1) = (j.saturating_sub(1), (j + 1).min(ny - 1));
            for (i, a) in acc.iter_mut().enumerate() {
                let (i0, i1) = (i.saturating_sub(1), (i + 1).min(nx - 1));
                let mut lo = f64::INFINITY;
                let mut hi = f64::NEG_INFINITY;
                for jj in j0..=j1 {
                    for ii in i0..=i1 {
                        if ii != i || jj != j {
                            let g = sec[ii + nx * jj] as f64;
                            lo = lo.min(g);
                            hi = hi.max(g);
                        }
                    }
                }
                let g = sec[i + nx * j] as f64;
                let margin = (hi - lo).max(min_margin);
                if g > hi + margin || g < lo - margin {
                    a.0 += 1;
                }
                a.1 += g;
                a.2 += g * g;
            }
        });
    }

    /// The stuck pixels found, ordered by row then column. Fewer than 3 sections, or
    /// images smaller than 2×2, carry no usable statistics: nothing is flagged.
    pub fn finish(&self) -> Vec<BadPixel> {
        let (nx, ny) = (self.nx, self.ny);
        if self.sections < 3 || nx < 2 || ny < 2 {
            return Vec::new();
        }
        let opts = &self.opts;
        let fs = self.full_scale as f64;
        let n = self.sections as f64;
        let std: Vec<f64> =
            self.acc.iter().map(|&(_, s, s2)| (s2 / n - (s / n).powi(2)).max(0.0).sqrt()).collect();
        let frozen_std = opts.frozen_std * fs;
        let mut found = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                let (out, sum, _) = self.acc[i + nx * j];
                let out_frac = out as f64 / n;
                let mut flag = out_frac >= opts.outlier_fraction;
                if !flag && std[i + nx * j] <= frozen_std && out_frac >= opts.frozen_outlier_fraction {
                    let mut nb: Vec<f64> = neighbours(i, j, nx, ny).map(|(ii, jj)| std[ii + nx * jj]).collect();
                    nb.sort_by(f64::total_cmp);
                    let med = median_sorted(&nb);
                    flag = med >= opts.vary_ratio * std[i + nx * j].max(frozen_std);
                }
                if flag {
                    found.push(BadPixel { i, j, level: sum / n });
                }
            }
        }
        found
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
