//! Streaming assembly of a volume from raw block-face sections: section-shift correction
//! and averaging of thin sections into (near-)cubic voxels.
//!
//! The caller pushes raw sections (u16 samples, `nx·ny`, row-major `i + nx·j`) one at a
//! time; only the previous raw section, one accumulator and the growing output volume are
//! held, so a 2 GB stack never exists decoded in memory at once.
//!
//! # Section-shift correction
//! After an interrupted microtome run the block face comes back displaced by an integer
//! (dx, dy) pixels — every later section is shifted (the paper: "registration shifts that
//! occur if the imaging process is interrupted can be corrected"). Each raw section is
//! compared with the previous one: content at (i, j) now that was at (i − dx, j − dy).
//!
//! Detection is a normalised cross-correlation, for speed on the section's two
//! *projections* (column sums p_x(i) = Σ_j I(i, j) and row sums p_y(j)): an in-plane
//! translation by (dx, dy) translates p_x by exactly dx and p_y by exactly dy, each
//! projection averages the camera noise of a whole column/row, and the search over
//! ±`max_shift_px` costs O(n·max_shift) instead of O(n²·max_shift²). With ρ(s) the NCC of
//! the mean-removed profiles over their overlap and s* its maximiser, an axis is accepted
//! as shifted only when
//!
//! 1. `1 − ρ(s*) ≤ 0.1 · (1 − ρ(0))` — the translation explains at least 90% of the
//!    section-to-section change of that profile, and
//! 2. `|s*| ≤ max_shift_px` (a maximum on the border of the search range may lie beyond it
//!    and is rejected);
//!
//! and the resulting (dx, dy) is finally confirmed on the full images: its 2-D NCC must
//! exceed that of (0, 0). Once one axis is accepted, the other axis's best profile shift
//! is added if the 2-D NCC prefers it (a 1-px component of a diagonal jump in a noisy
//! section may explain less than 90% of its profile's change).
//!
//! Why a slowly changing cross-section is never "corrected": for a part whose section
//! grows or shrinks about a centre (cone, sphere, a gear's chamfer) both profiles change
//! symmetrically, and the correlation of two symmetric unimodal profiles is largest at
//! zero shift — s* = 0. A part whose section *translates* smoothly (an inclined prism) by
//! v < ½ px per section also has s* = 0, and for ½ ≤ v < ¾ px the remaining mismatch at
//! s = 1, ∝ (1 − v)², is more than a ninth of that at 0, ∝ v², so criterion 1 rejects it;
//! only a surface moving ≥ ¾ px per section (inclined more than ≈ 67° to the cutting axis
//! for 1.77 µm pixels and 0.55 µm sections) could be mistaken for a jump. Sections without
//! structure (plain embedding) have ρ ≈ 0 everywhere and never pass criterion 1.
//!
//! The cumulative displacement C (sum of accepted shifts) is undone on every later
//! section: corrected(i, j) = raw(i + Cx, j + Cy), pixels shifted in from outside the
//! frame replicate the nearest edge pixel. A single displaced section is thus found twice
//! (displacement and return) and C returns to zero.
//!
//! # Averaging
//! n consecutive corrected sections are averaged into one voxel section (rounded mean).
//! [`Averaging::Cubic`] uses n = round(pixel / slice), at least 1: 1.77 / 0.55 = 3.22 →
//! n = 3, voxels 1.77 × 1.77 × 1.65 µm. The voxel size along z is always n·slice exactly —
//! the remainder of the division is not hidden by pretending the voxels are cubic — and
//! trailing sections that do not fill a whole group of n are dropped (counted in
//! [`AssembleReport::sections_dropped`]) so that every voxel has the same thickness.
use super::{Volume, Voxel};
use crate::error::CoreError;
use rayon::prelude::*;
use serde::Serialize;

/// How many raw sections are averaged into one voxel section.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Averaging {
    /// No averaging: one voxel per section.
    None,
    /// A fixed number n ≥ 1 of sections per voxel.
    Fixed(usize),
    /// n = round(pixel / slice), at least 1 (near-cubic voxels).
    Cubic,
}

impl Averaging {
    /// Sections per voxel for pixel size `pixel_um` and section thickness `slice_um`.
    ///
    /// # Example
    /// ```
    /// use mesometry_core::volume::assemble::Averaging;
    /// assert_eq!(Averaging::Cubic.sections_per_voxel(1.77, 0.55).unwrap(), 3);
    /// assert_eq!(Averaging::None.sections_per_voxel(1.77, 0.55).unwrap(), 1);
    /// assert!(Averaging::Fixed(0).sections_per_voxel(1.77, 0.55).is_err());
    /// ```
    pub fn sections_per_voxel(&self, pixel_um: f64, slice_um: f64) -> Result<usize, CoreError> {
        match *self {
            Averaging::None => Ok(1),
            Averaging::Fixed(0) => Err(CoreError::InvalidGeometry("averaging of 0 sections per voxel".into())),
            Averaging::Fixed(n) => Ok(n),
            Averaging::Cubic => {
                let r = (pixel_um / slice_um).round();
                if !r.is_finite() || r > 1e6 {
                    return Err(CoreError::InvalidGeometry(format!(
                        "pixel {pixel_um} µm / slice {slice_um} µm gives no usable section count"
                    )));
                }
                Ok((r as usize).max(1))
            }
        }
    }
}

/// Options of [`SectionAssembler`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AssembleOptions {
    /// In-plane pixel size (µm).
    pub pixel_um: f64,
    /// Raw section thickness (µm).
    pub slice_um: f64,
    /// Section averaging.
    pub averaging: Averaging,
    /// Detect and undo section shifts.
    pub correct_shifts: bool,
    /// Largest shift searched, pixels per axis.
    pub max_shift_px: usize,
}

impl Default for AssembleOptions {
    /// The paper's DVI settings: 1.77 µm pixels, 0.55 µm sections, cubic averaging, shift
    /// correction within ±16 px.
    fn default() -> Self {
        AssembleOptions { pixel_um: 1.77, slice_um: 0.55, averaging: Averaging::Cubic, correct_shifts: true, max_shift_px: 16 }
    }
}

/// A detected section shift.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SectionShift {
    /// Raw section index (0-based, push order) at which the displacement appeared.
    pub section: usize,
    /// Displacement in x relative to the previous section (pixels): content at i came from
    /// i − dx.
    pub dx: i32,
    /// Displacement in y relative to the previous section (pixels).
    pub dy: i32,
    /// Fraction of the profiles' section-to-section change the shift explains
    /// (`1 − (1 − ρ(s))/(1 − ρ(0))`, ≥ 0.9 by the acceptance rule; the worst accepted axis).
    pub score: f64,
}

/// What [`SectionAssembler::finish`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AssembleReport {
    /// Raw sections pushed.
    pub sections_in: usize,
    /// Raw sections averaged per voxel section.
    pub sections_per_voxel: usize,
    /// Trailing raw sections that did not fill a voxel section.
    pub sections_dropped: usize,
    /// Voxel size (sx, sy, sz) µm: (pixel, pixel, n·slice).
    pub voxel_size: [f64; 3],
    /// Every shift detected, in section order.
    pub shifts: Vec<SectionShift>,
}

/// Builds a [`Volume`] from raw sections pushed one at a time.
///
/// # Example
/// ```
/// use mesometry_core::volume::assemble::{AssembleOptions, Averaging, SectionAssembler};
/// let opts = AssembleOptions { averaging: Averaging::Fixed(2), ..Default::default() };
/// let mut a = SectionAssembler::<u8>::try_new(2, 1, 5, &opts).unwrap();
/// for s in [[10u16, 20], [12, 22], [30, 40], [31, 41], [99, 99]] {
///     a.push(&s).unwrap();
/// }
/// let (v, report) = a.finish().unwrap();
/// assert_eq!(v.dims, [2, 1, 2]);
/// assert_eq!(v.data, vec![11, 21, 31, 41]); // rounded means (30.5 → 31)
/// assert_eq!((report.sections_dropped, report.voxel_size[2]), (1, 1.1));
/// ```
#[derive(Debug)]
pub struct SectionAssembler<T: Voxel> {
    nx: usize,
    ny: usize,
    opts: AssembleOptions,
    n_avg: usize,
    data: Vec<T>,
    acc: Vec<u32>,
    acc_count: usize,
    /// Rounded mean of every possible accumulator value, when that table is small.
    mean_table: Option<Vec<T>>,
    prev: Option<(Vec<u16>, Vec<f64>, Vec<f64>)>,
    cum: [i64; 2],
    shifts: Vec<SectionShift>,
    sections_in: usize,
}

/// Minimum share of the profile change a shift must explain (criterion 1).
const SHIFT_EXPLAINED: f64 = 0.9;

impl<T: Voxel> SectionAssembler<T> {
    /// An assembler for sections of `nx × ny` pixels; `sections_hint` (raw sections
    /// expected, 0 if unknown) reserves the output up front.
    pub fn try_new(nx: usize, ny: usize, sections_hint: usize, opts: &AssembleOptions) -> Result<Self, CoreError> {
        if nx == 0 || ny == 0 {
            return Err(CoreError::InvalidGeometry(format!("sections of {nx}×{ny} pixels")));
        }
        for (name, v) in [("pixel size", opts.pixel_um), ("section thickness", opts.slice_um)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CoreError::InvalidGeometry(format!("{name} {v} µm is not positive")));
            }
        }
        let plane = nx
            .checked_mul(ny)
            .ok_or_else(|| CoreError::InvalidGeometry(format!("sections of {nx}×{ny} pixels overflow")))?;
        let n_avg = opts.averaging.sections_per_voxel(opts.pixel_um, opts.slice_um)?;
        let mut data = Vec::new();
        let want = (sections_hint / n_avg).saturating_mul(plane);
        data.try_reserve_exact(want).map_err(|_| {
            CoreError::InvalidGeometry(format!("cannot allocate a volume of {want} voxels"))
        })?;
        Ok(SectionAssembler {
            nx,
            ny,
            opts: *opts,
            n_avg,
            data,
            acc: vec![0; plane],
            acc_count: 0,
            mean_table: mean_table(n_avg, T::FULL_SCALE),
            prev: None,
            cum: [0, 0],
            shifts: Vec::new(),
            sections_in: 0,
        })
    }

    /// Adds the next raw section (`nx·ny` samples, row-major).
    pub fn push(&mut self, section: &[u16]) -> Result<(), CoreError> {
        let (nx, ny) = (self.nx, self.ny);
        if section.len() != nx * ny {
            return Err(CoreError::InvalidGeometry(format!(
                "section {} has {} samples, expected {nx}×{ny} = {}",
                self.sections_in,
                section.len(),
                nx * ny
            )));
        }
        let index = self.sections_in;
        self.sections_in += 1;
        if self.opts.correct_shifts {
            let (px, py) = profiles(section, nx, ny);
            if let Some((prev, ppx, ppy)) = &self.prev {
                if let Some(sh) = detect_shift(section, prev, (&px, &py), (ppx, ppy), nx, ny, self.opts.max_shift_px) {
                    self.cum[0] += sh.0 as i64;
                    self.cum[1] += sh.1 as i64;
                    self.shifts.push(SectionShift { section: index, dx: sh.0, dy: sh.1, score: sh.2 });
                }
            }
            match &mut self.prev {
                Some((p, ppx, ppy)) => {
                    p.copy_from_slice(section);
                    *ppx = px;
                    *ppy = py;
                }
                None => self.prev = Some((section.to_vec(), px, py)),
            }
        }
        // Accumulate the corrected section, rows in parallel; the first section of a group
        // overwrites the accumulator instead of adding to a cleared one.
        let [cx, cy] = self.cum;
        let first = self.acc_count == 0;
        self.acc.par_chunks_mut(nx).enumerate().with_min_len(16).for_each(|(j, dst)| {
            let sj = (j as i64 + cy).clamp(0, ny as i64 - 1) as usize;
            let src = &section[sj * nx..(sj + 1) * nx];
            match (cx == 0, first) {
                (true, true) => dst.iter_mut().zip(src).for_each(|(a, &s)| *a = s as u32),
                (true, false) => dst.iter_mut().zip(src).for_each(|(a, &s)| *a += s as u32),
                _ => {
                    for (i, a) in dst.iter_mut().enumerate() {
                        let si = (i as i64 + cx).clamp(0, nx as i64 - 1) as usize;
                        *a = if first { 0 } else { *a } + src[si] as u32;
                    }
                }
            }
        });
        self.acc_count += 1;
        if self.acc_count == self.n_avg {
            let n = self.n_avg as u32;
            let plane = nx * ny;
            self.data.try_reserve(plane).map_err(|_| {
                CoreError::InvalidGeometry(format!("out of memory storing voxel section {}", self.data.len() / plane))
            })?;
            // Rounded mean, halves up; u32 cannot overflow: n ≤ 65537 sections of u16 would
            // be needed.
            let mean = |a: u32| T::from_u16_saturating(((a + n / 2) / n).min(u16::MAX as u32) as u16);
            match &self.mean_table {
                // An integer division per voxel costs more than the rest of the averaging;
                // a table of every possible sum (n·full scale + 1 entries) replaces it.
                Some(table) => {
                    // Samples above full scale (possible in a u16 push) fall back to dividing.
                    self.data.par_extend(self.acc.par_iter().map(|&a| table.get(a as usize).copied().unwrap_or_else(|| mean(a))))
                }
                None => self.data.par_extend(self.acc.par_iter().map(|&a| mean(a))),
            }
            self.acc_count = 0;
        }
        Ok(())
    }

    /// Sections per voxel in use.
    pub fn sections_per_voxel(&self) -> usize {
        self.n_avg
    }

    /// The assembled volume and what was done. Error if not one voxel section was completed.
    pub fn finish(self) -> Result<(Volume<T>, AssembleReport), CoreError> {
        let plane = self.nx * self.ny;
        let nz = self.data.len() / plane;
        if nz == 0 {
            return Err(CoreError::InvalidGeometry(format!(
                "no voxel section: {} raw section(s) pushed, {} needed per voxel",
                self.sections_in, self.n_avg
            )));
        }
        let voxel_size = [self.opts.pixel_um, self.opts.pixel_um, self.n_avg as f64 * self.opts.slice_um];
        let report = AssembleReport {
            sections_in: self.sections_in,
            sections_per_voxel: self.n_avg,
            sections_dropped: self.acc_count,
            voxel_size,
            shifts: self.shifts,
        };
        let v = Volume::try_new([self.nx, self.ny, nz], voxel_size, self.data)?;
        Ok((v, report))
    }
}

/// The rounded mean (a + ⌊n/2⌋) / n of every sum a of n samples up to `full_scale`, when
/// the table has at most 2²⁰ entries (8-bit data: n·255 + 1).
fn mean_table<T: Voxel>(n: usize, full_scale: u16) -> Option<Vec<T>> {
    let len = n.checked_mul(full_scale as usize)?.checked_add(1)?;
    (len <= 1 << 20).then(|| {
        let n = n as u32;
        (0..len as u32).map(|a| T::from_u16_saturating(((a + n / 2) / n).min(u16::MAX as u32) as u16)).collect()
    })
}

/// Column sums p_x and row sums p_y of a section (bands of rows in parallel; integer
/// sums, so the result does not depend on the split).
fn profiles(sec: &[u16], nx: usize, ny: usize) -> (Vec<f64>, Vec<f64>) {
    const BAND: usize = 64;
    let bands: Vec<(Vec<u32>, Vec<u64>)> = sec[..nx * ny]
        .par_chunks(nx * BAND)
        .map(|band| {
            // 64 rows of 16-bit samples sum below 2³²: u32 partials, which vectorise better.
            let mut px = vec![0u32; nx];
            let py = band
                .chunks_exact(nx)
                .map(|row| {
                    for (p, &g) in px.iter_mut().zip(row) {
                        *p += g as u32;
                    }
                    row.iter().map(|&g| g as u64).sum::<u64>()
                })
                .collect();
            (px, py)
        })
        .collect();
    let mut px = vec![0u64; nx];
    let mut py = Vec::with_capacity(ny);
    for (bx, by) in bands {
        px.iter_mut().zip(bx).for_each(|(p, b)| *p += b as u64);
        py.extend(by.into_iter().map(|v| v as f64));
    }
    (px.into_iter().map(|v| v as f64).collect(), py)
}

/// NCC of `cur[i]` with `prev[i − s]` over their overlap (mean removed); `None` when the
/// overlap is under half the profile or either side is flat.
fn profile_ncc(cur: &[f64], prev: &[f64], s: isize) -> Option<f64> {
    let n = cur.len() as isize;
    let (a, b) = (s.max(0), n + s.min(0));
    let len = b - a;
    if len < 2 || 2 * len < n {
        return None;
    }
    let xs = &cur[a as usize..b as usize];
    let ys = &prev[(a - s) as usize..(b - s) as usize];
    ncc(xs.iter().copied().zip(ys.iter().copied()))
}

/// Normalised cross-correlation of paired samples.
fn ncc<I: Iterator<Item = (f64, f64)> + Clone>(pairs: I) -> Option<f64> {
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for (x, y) in pairs.clone() {
        n += 1.0;
        sx += x;
        sy += y;
    }
    if n < 2.0 {
        return None;
    }
    let (mx, my) = (sx / n, sy / n);
    let (mut cxy, mut cxx, mut cyy) = (0.0, 0.0, 0.0);
    for (x, y) in pairs {
        let (dx, dy) = (x - mx, y - my);
        cxy += dx * dy;
        cxx += dx * dx;
        cyy += dy * dy;
    }
    let d = (cxx * cyy).sqrt();
    // Flat within rounding: no structure to correlate.
    if d.is_nan() || d <= 1e-12 * (mx * mx + my * my + 1.0) * n {
        return None;
    }
    Some(cxy / d)
}

/// Profile search result of one axis.
#[derive(Debug, Clone, Copy)]
struct AxisShift {
    /// Maximiser of ρ within ±max_shift (0 if none or on the border of the search).
    best: i32,
    /// Criterion 1 holds for `best ≠ 0`.
    accepted: bool,
    /// 1 − (1 − ρ(best))/(1 − ρ(0)).
    score: f64,
}

/// Best shift of one profile axis.
fn axis_shift(cur: &[f64], prev: &[f64], max_shift: usize) -> AxisShift {
    let none = AxisShift { best: 0, accepted: false, score: 0.0 };
    let n = cur.len();
    let m = max_shift.min(n / 2) as isize;
    let Some(rho0) = profile_ncc(cur, prev, 0) else {
        return none;
    };
    let mut best = (0isize, rho0);
    for s in -(m + 1)..=(m + 1) {
        if s == 0 {
            continue;
        }
        if let Some(r) = profile_ncc(cur, prev, s) {
            if r > best.1 {
                best = (s, r);
            }
        }
    }
    let (s, r) = best;
    if s == 0 || s.abs() > m {
        return none;
    }
    let (d0, ds) = (1.0 - rho0, 1.0 - r);
    let score = if d0 > 0.0 { 1.0 - ds / d0 } else { 1.0 };
    AxisShift { best: s as i32, accepted: ds <= (1.0 - SHIFT_EXPLAINED) * d0, score }
}

/// Shift (dx, dy, score) of `cur` relative to `prev`, if one is accepted.
fn detect_shift(
    cur: &[u16],
    prev: &[u16],
    (px, py): (&[f64], &[f64]),
    (ppx, ppy): (&[f64], &[f64]),
    nx: usize,
    ny: usize,
    max_shift: usize,
) -> Option<(i32, i32, f64)> {
    if max_shift == 0 {
        return None;
    }
    let (ax, ay) = (axis_shift(px, ppx, max_shift), axis_shift(py, ppy, max_shift));
    if !ax.accepted && !ay.accepted {
        return None;
    }
    let at = |dx: i32, dy: i32| image_ncc(cur, prev, nx, ny, dx as isize, dy as isize).unwrap_or(f64::NEG_INFINITY);
    // One axis has established a jump; the other axis's best profile shift, even if it
    // explains less than 90% of its profile change (a 1-px component in a noisy section),
    // is taken if the full images prefer it.
    let (mut dx, mut dy) = (if ax.accepted { ax.best } else { 0 }, if ay.accepted { ay.best } else { 0 });
    if !ax.accepted && ax.best != 0 && at(ax.best, dy) > at(0, dy) {
        dx = ax.best;
    }
    if !ay.accepted && ay.best != 0 && at(dx, ay.best) > at(dx, 0) {
        dy = ay.best;
    }
    let score = match (ax.accepted, ay.accepted) {
        (true, true) => ax.score.min(ay.score),
        (true, false) => ax.score,
        _ => ay.score,
    };
    // Confirm on the full images.
    (at(dx, dy) > at(0, 0)).then_some((dx, dy, score))
}

/// 2-D NCC of `cur(i, j)` with `prev(i − dx, j − dy)` over the overlap.
fn image_ncc(cur: &[u16], prev: &[u16], nx: usize, ny: usize, dx: isize, dy: isize) -> Option<f64> {
    let (i0, i1) = (dx.max(0) as usize, (nx as isize + dx.min(0)).max(0) as usize);
    let (j0, j1) = (dy.max(0) as usize, (ny as isize + dy.min(0)).max(0) as usize);
    if i0 >= i1 || j0 >= j1 {
        return None;
    }
    let pairs = (j0..j1).flat_map(move |j| {
        let pj = (j as isize - dy) as usize;
        (i0..i1).map(move |i| (cur[i + nx * j] as f64, prev[(i as isize - dx) as usize + nx * pj] as f64))
    });
    ncc(pairs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_sections_and_options_are_errors() {
        let o = AssembleOptions::default();
        assert!(SectionAssembler::<u8>::try_new(0, 4, 0, &o).is_err());
        assert!(SectionAssembler::<u8>::try_new(4, 4, 0, &AssembleOptions { slice_um: 0.0, ..o }).is_err());
        let mut a = SectionAssembler::<u8>::try_new(2, 2, 0, &o).unwrap();
        assert!(a.push(&[1, 2, 3]).is_err());
        a.push(&[1, 2, 3, 4]).unwrap();
        let e = a.finish().unwrap_err();
        assert!(e.to_string().contains("1 raw section(s) pushed, 3 needed"), "{e}");
    }

    #[test]
    fn profile_ncc_finds_a_translation() {
        let prev: Vec<f64> = (0..40).map(|i| ((i as f64 - 17.0) / 4.0).powi(2).min(9.0)).collect();
        let cur: Vec<f64> = (0..40).map(|i| prev[(i as isize - 3).clamp(0, 39) as usize]).collect();
        let a = axis_shift(&cur, &prev, 8);
        assert_eq!((a.best, a.accepted), (3, true));
        assert_eq!(axis_shift(&prev, &prev, 8).best, 0);
    }
}
