//! Gray-level segmentation with the paper's continuity requirement, and object isolation.
//!
//! The paper (Chinn 2004) segments by a gray-level threshold — voxels at or above it are
//! part — and adds a *continuity requirement*: only voxels connected to a starting point
//! are kept, which allows a lower threshold without picking up noise, and doubles as the
//! "object isolation" that removed the polymer chips suspended inside the gear hub.
//!
//! Connected components are found on a run-length encoding: every row (j, k) of the
//! volume is reduced to its runs of consecutive above-threshold voxels, and a union–find
//! joins runs of neighbouring rows (j − 1 and k − 1) whose x intervals overlap — exactly
//! 6-connectivity, since voxels within a run are x-neighbours and two rows touch only
//! through voxels with equal i. Memory is one label per *run*, never per voxel, and the
//! result is a bit mask.
use super::{Mask, Volume, Voxel};
use crate::error::CoreError;
use rayon::prelude::*;
use serde::Serialize;

/// Where the part's seed (the paper's user-chosen starting point) comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Seed {
    /// The largest 6-connected component at or above the threshold (ties: the one met
    /// first in scan order).
    Auto,
    /// A voxel (i, j, k) inside the part; it must be at or above the threshold.
    Voxel([usize; 3]),
}

/// Options of [`segment`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SegmentOptions {
    /// Gray level: voxels `>= threshold` are candidates for the part (the paper used 150
    /// on 8-bit gear data).
    pub threshold: u16,
    /// The part's seed.
    pub seed: Seed,
    /// Object isolation: keep only the component connected to the seed and report the
    /// others as removed. With `false` the mask is the plain threshold mask.
    pub isolate: bool,
}

impl Default for SegmentOptions {
    /// Threshold 128 (mid-scale of 8-bit data), automatic seed, isolation on.
    fn default() -> Self {
        SegmentOptions { threshold: 128, seed: Seed::Auto, isolate: true }
    }
}

/// A component at or above the threshold that is not connected to the part (for example
/// one of the paper's suspended particles), dropped by object isolation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RemovedComponent {
    /// Number of voxels.
    pub voxels: usize,
    /// Mean of the voxel centres, scan frame (µm).
    pub centroid_um: [f64; 3],
    /// Bounding box of the voxel cubes, `[min corner, max corner]` (µm).
    pub bbox_um: [[f64; 3]; 2],
}

/// Result of [`segment`]. Serialises as a report (the mask itself is skipped).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Segmentation {
    /// The part (bit set on the volume's grid).
    #[serde(skip)]
    pub mask: Mask,
    /// The seed voxel actually used (for [`Seed::Auto`], the first voxel of the largest
    /// component in scan order).
    pub seed: [usize; 3],
    /// Threshold used.
    pub threshold: u16,
    /// Number of voxels in `mask`.
    pub segmented_voxels: usize,
    /// Components dropped by isolation, largest first (empty without isolation).
    pub removed: Vec<RemovedComponent>,
}

/// The paper's threshold rule: voxel → 1 where its gray level is `>= threshold`.
///
/// # Example
/// ```
/// use mesometry_core::volume::{Volume, segment::threshold_mask};
/// let v = Volume::<u8>::try_new([3, 1, 1], [1.0; 3], vec![10, 150, 200]).unwrap();
/// let m = threshold_mask(&v, 150);
/// assert_eq!((m.get(0, 0, 0), m.get(1, 0, 0), m.get(2, 0, 0)), (false, true, true));
/// ```
pub fn threshold_mask<T: Voxel>(v: &Volume<T>, threshold: u16) -> Mask {
    let mut mask = Mask::empty(v.dims, v.voxel_size);
    let data = &v.data;
    // One 64-voxel word per task chunk: words never straddle tasks, so no synchronisation.
    mask.bits.par_chunks_mut(4096).enumerate().for_each(|(c, words)| {
        for (w, word) in words.iter_mut().enumerate() {
            let start = (c * 4096 + w) * 64;
            let end = (start + 64).min(data.len());
            let mut bits = 0u64;
            for (b, s) in data[start..end].iter().enumerate() {
                bits |= ((s.to_u16() >= threshold) as u64) << b;
            }
            *word = bits;
        }
    });
    mask
}

/// Segments the part: threshold, then (with `isolate`) the continuity requirement — only
/// the 6-connected component of above-threshold voxels that contains the seed is kept.
///
/// Errors: an empty volume; no voxel at or above the threshold; a seed voxel outside the
/// volume or below the threshold.
///
/// # Example
/// ```
/// use mesometry_core::volume::{Volume, segment::{segment, SegmentOptions}};
/// // A 3-voxel part and a separate 1-voxel particle along x.
/// let v = Volume::<u8>::try_new([6, 1, 1], [2.0; 3], vec![255, 255, 255, 0, 255, 0]).unwrap();
/// let s = segment(&v, &SegmentOptions { threshold: 150, ..Default::default() }).unwrap();
/// assert_eq!(s.segmented_voxels, 3);
/// assert_eq!(s.removed.len(), 1);
/// assert_eq!(s.removed[0].centroid_um, [9.0, 1.0, 1.0]);
/// ```
pub fn segment<T: Voxel>(v: &Volume<T>, opts: &SegmentOptions) -> Result<Segmentation, CoreError> {
    let [nx, ny, nz] = v.dims;
    if nx == 0 || ny == 0 || nz == 0 {
        return Err(CoreError::InvalidGeometry(format!("cannot segment an empty volume {:?}", v.dims)));
    }
    let t = opts.threshold;
    let runs = RunSet::build(v.dims, |j, k, out| {
        let row = &v.data[nx * (j + ny * k)..][..nx];
        push_runs(row.iter().map(|s| s.to_u16() >= t), out);
    })?;
    let comps = Components::label(&runs)?;
    if comps.count == 0 {
        return Err(CoreError::InvalidGeometry(format!(
            "no voxel at or above threshold {t} (maximum gray level in the volume is {})",
            v.data.iter().map(|s| s.to_u16()).max().unwrap_or(0)
        )));
    }
    let stats = comps.stats(&runs);
    let (seed_comp, seed) = match opts.seed {
        Seed::Auto => {
            // Largest component; `max_by_key` keeps the last maximum, so scan in reverse
            // to prefer the first one in scan order on ties.
            let c = (0..comps.count).rev().max_by_key(|&c| stats[c].voxels).unwrap_or(0);
            (c, stats[c].first)
        }
        Seed::Voxel([i, j, k]) => {
            if i >= nx || j >= ny || k >= nz {
                return Err(CoreError::InvalidGeometry(format!(
                    "seed voxel ({i}, {j}, {k}) is outside the {nx}×{ny}×{nz} volume"
                )));
            }
            let g = v.get(i, j, k).to_u16();
            if g < t {
                return Err(CoreError::InvalidGeometry(format!(
                    "seed voxel ({i}, {j}, {k}) has gray level {g}, below the threshold {t}: \
                     choose a seed inside the part or lower the threshold"
                )));
            }
            let r = runs.run_at(i, j, k).ok_or_else(|| {
                CoreError::InvalidGeometry(format!("seed voxel ({i}, {j}, {k}) is in no run"))
            })?;
            (comps.label[r] as usize, [i, j, k])
        }
    };
    let mut mask = Mask::empty(v.dims, v.voxel_size);
    for (r, run) in runs.runs.iter().enumerate() {
        if !opts.isolate || comps.label[r] as usize == seed_comp {
            let (j, k) = runs.row_of(r);
            let base = nx * (j + ny * k);
            set_bit_range(&mut mask.bits, base + run.start as usize, base + run.end as usize);
        }
    }
    let mut removed: Vec<RemovedComponent> = if opts.isolate {
        (0..comps.count)
            .filter(|&c| c != seed_comp)
            .map(|c| {
                let s = &stats[c];
                RemovedComponent { voxels: s.voxels, centroid_um: s.centroid_um(v.voxel_size), bbox_um: s.bbox_um(v.voxel_size) }
            })
            .collect()
    } else {
        Vec::new()
    };
    removed.sort_by(|a, b| b.voxels.cmp(&a.voxels).then(a.centroid_um.partial_cmp(&b.centroid_um).unwrap_or(std::cmp::Ordering::Equal)));
    let segmented_voxels = mask.count();
    Ok(Segmentation { mask, seed, threshold: t, segmented_voxels, removed })
}

/// One run of consecutive voxels along x in a row: `[start, end)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Run {
    pub start: u32,
    pub end: u32,
}

/// Run-length encoding of a binary volume, row by row (row index `j + ny·k`).
#[derive(Debug, Clone)]
pub(crate) struct RunSet {
    pub dims: [usize; 3],
    pub runs: Vec<Run>,
    /// Runs of row r are `runs[row_start[r]..row_start[r + 1]]`.
    pub row_start: Vec<usize>,
}

impl RunSet {
    /// Builds the runs, sections in parallel; `row(j, k, out)` appends row (j, k)'s runs in
    /// increasing x order.
    pub fn build<F>(dims: [usize; 3], row: F) -> Result<RunSet, CoreError>
    where
        F: Fn(usize, usize, &mut Vec<Run>) + Sync,
    {
        let [nx, ny, nz] = dims;
        if nx > u32::MAX as usize {
            return Err(CoreError::InvalidGeometry(format!("rows of {nx} voxels are too long")));
        }
        let per_section: Vec<(Vec<Run>, Vec<u32>)> = (0..nz)
            .into_par_iter()
            .map(|k| {
                let mut runs = Vec::new();
                let mut counts = Vec::with_capacity(ny);
                for j in 0..ny {
                    let before = runs.len();
                    row(j, k, &mut runs);
                    counts.push((runs.len() - before) as u32);
                }
                (runs, counts)
            })
            .collect();
        let total: usize = per_section.iter().map(|(r, _)| r.len()).sum();
        let mut runs = Vec::new();
        runs.try_reserve_exact(total).map_err(|_| {
            CoreError::InvalidGeometry(format!("cannot allocate {total} runs"))
        })?;
        let mut row_start = Vec::with_capacity(ny * nz + 1);
        row_start.push(0);
        for (r, counts) in per_section {
            runs.extend_from_slice(&r);
            for c in counts {
                let last = *row_start.last().unwrap_or(&0);
                row_start.push(last + c as usize);
            }
        }
        Ok(RunSet { dims, runs, row_start })
    }

    /// Runs of row (j, k), and the index of its first run.
    #[inline]
    pub fn row(&self, j: usize, k: usize) -> (usize, &[Run]) {
        let r = j + self.dims[1] * k;
        let (a, b) = (self.row_start[r], self.row_start[r + 1]);
        (a, &self.runs[a..b])
    }

    /// Row (j, k) of run index `r` (binary search over row starts).
    pub fn row_of(&self, r: usize) -> (usize, usize) {
        // The last row whose start is <= r and which is non-empty.
        let row = self.row_start.partition_point(|&s| s <= r) - 1;
        (row % self.dims[1], row / self.dims[1])
    }

    /// Index of the run containing voxel (i, j, k), if any.
    pub fn run_at(&self, i: usize, j: usize, k: usize) -> Option<usize> {
        let (first, row) = self.row(j, k);
        let p = row.partition_point(|run| (run.end as usize) <= i);
        (p < row.len() && (row[p].start as usize) <= i).then_some(first + p)
    }
}

/// Appends the runs of `true` in `cells` (one row) to `out`.
pub(crate) fn push_runs<I: Iterator<Item = bool>>(cells: I, out: &mut Vec<Run>) {
    let mut start: Option<u32> = None;
    let mut n = 0u32;
    for (i, on) in cells.enumerate() {
        let i = i as u32;
        match (on, start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push(Run { start: s, end: i });
                start = None;
            }
            _ => {}
        }
        n = i + 1;
    }
    if let Some(s) = start {
        out.push(Run { start: s, end: n });
    }
}

/// Connected components of a run set (6-connectivity), labels `0..count` per run in order
/// of first appearance.
#[derive(Debug, Clone)]
pub(crate) struct Components {
    pub label: Vec<u32>,
    pub count: usize,
}

/// Per-component voxel statistics.
#[derive(Debug, Clone)]
pub(crate) struct ComponentStats {
    pub voxels: usize,
    pub sum: [f64; 3],
    pub min: [usize; 3],
    pub max: [usize; 3],
    /// First voxel in scan order.
    pub first: [usize; 3],
    /// Touches the volume's border.
    pub border: bool,
}

impl ComponentStats {
    /// Mean voxel centre (µm).
    pub fn centroid_um(&self, s: [f64; 3]) -> [f64; 3] {
        let n = self.voxels.max(1) as f64;
        [0, 1, 2].map(|a| (self.sum[a] / n + 0.5) * s[a])
    }
    /// Bounding box of the voxel cubes (µm).
    pub fn bbox_um(&self, s: [f64; 3]) -> [[f64; 3]; 2] {
        [[0, 1, 2].map(|a| self.min[a] as f64 * s[a]), [0, 1, 2].map(|a| (self.max[a] + 1) as f64 * s[a])]
    }
}

impl Components {
    /// Union–find over runs: each run is joined to the overlapping runs of rows (j − 1, k)
    /// and (j, k − 1).
    pub fn label(rs: &RunSet) -> Result<Components, CoreError> {
        let n = rs.runs.len();
        if n >= u32::MAX as usize {
            return Err(CoreError::InvalidGeometry(format!("{n} runs are too many to label")));
        }
        let mut parent: Vec<u32> = (0..n as u32).collect();
        let [_, ny, nz] = rs.dims;
        for k in 0..nz {
            for j in 0..ny {
                let (a0, a) = rs.row(j, k);
                if a.is_empty() {
                    continue;
                }
                if j > 0 {
                    let (b0, b) = rs.row(j - 1, k);
                    union_overlaps(&mut parent, a0, a, b0, b);
                }
                if k > 0 {
                    let (b0, b) = rs.row(j, k - 1);
                    union_overlaps(&mut parent, a0, a, b0, b);
                }
            }
        }
        // Compact roots to 0..count in order of first appearance.
        let mut label = vec![u32::MAX; n];
        let mut count = 0u32;
        for r in 0..n {
            let root = find(&mut parent, r as u32) as usize;
            if label[root] == u32::MAX {
                label[root] = count;
                count += 1;
            }
            label[r] = label[root];
        }
        Ok(Components { label, count: count as usize })
    }

    /// Voxel count, centre sum, bounding box and border contact of every component.
    pub fn stats(&self, rs: &RunSet) -> Vec<ComponentStats> {
        let [nx, ny, nz] = rs.dims;
        let mut st = vec![
            ComponentStats { voxels: 0, sum: [0.0; 3], min: [usize::MAX; 3], max: [0; 3], first: [0; 3], border: false };
            self.count
        ];
        for k in 0..nz {
            for j in 0..ny {
                let (r0, row) = rs.row(j, k);
                for (q, run) in row.iter().enumerate() {
                    let s = &mut st[self.label[r0 + q] as usize];
                    let (a, b) = (run.start as usize, run.end as usize);
                    let len = b - a;
                    if s.voxels == 0 {
                        s.first = [a, j, k];
                    }
                    s.voxels += len;
                    s.sum[0] += len as f64 * (a + b - 1) as f64 * 0.5;
                    s.sum[1] += (len * j) as f64;
                    s.sum[2] += (len * k) as f64;
                    s.min = [s.min[0].min(a), s.min[1].min(j), s.min[2].min(k)];
                    s.max = [s.max[0].max(b - 1), s.max[1].max(j), s.max[2].max(k)];
                    s.border |= a == 0 || b == nx || j == 0 || j + 1 == ny || k == 0 || k + 1 == nz;
                }
            }
        }
        st
    }
}

/// Joins every run of `a` with the runs of `b` whose x intervals overlap (two pointers).
fn union_overlaps(parent: &mut [u32], a0: usize, a: &[Run], b0: usize, b: &[Run]) {
    let (mut p, mut q) = (0, 0);
    while p < a.len() && q < b.len() {
        if a[p].start < b[q].end && b[q].start < a[p].end {
            union(parent, (a0 + p) as u32, (b0 + q) as u32);
        }
        // Advance the run that ends first; the other may still overlap the next one.
        if a[p].end <= b[q].end {
            p += 1;
        } else {
            q += 1;
        }
    }
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let g = parent[parent[x as usize] as usize];
        parent[x as usize] = g; // path halving
        x = g;
    }
    x
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        // The smaller index becomes the root: keeps trees shallow enough with halving and
        // makes the labelling deterministic.
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

/// Sets bits `[start, end)`.
pub(crate) fn set_bit_range(bits: &mut [u64], start: usize, end: usize) {
    if start >= end {
        return;
    }
    let (w0, w1) = (start >> 6, (end - 1) >> 6);
    let lo = !0u64 << (start & 63);
    let hi = !0u64 >> (63 - ((end - 1) & 63));
    if w0 == w1 {
        bits[w0] |= lo & hi;
    } else {
        bits[w0] |= lo;
        for w in &mut bits[w0 + 1..w1] {
            *w = !0;
        }
        bits[w1] |= hi;
    }
}

/// Runs of voxels equal to `value` in row (j, k) of `mask`, read 64 bits at a time.
pub(crate) fn mask_row_runs(mask: &Mask, j: usize, k: usize, value: bool, out: &mut Vec<Run>) {
    let nx = mask.dims[0];
    let base = nx * (j + mask.dims[1] * k);
    let word_at = |p: usize| -> u64 {
        // 64 bits starting at bit `base + p`, inverted when looking for background; bits
        // past the row end are irrelevant (the caller clips at nx).
        let n = base + p;
        let (w, b) = (n >> 6, n & 63);
        let lo = mask.bits[w] >> b;
        let hi = if b == 0 { 0 } else { mask.bits.get(w + 1).map_or(0, |x| x << (64 - b)) };
        let word = lo | hi;
        if value { word } else { !word }
    };
    let mut p = 0usize;
    while p < nx {
        // Skip cells not equal to `value`.
        let w = word_at(p);
        let skip = w.trailing_zeros() as usize;
        if skip == 64 {
            p += 64;
            continue;
        }
        p += skip;
        if p >= nx {
            break;
        }
        let start = p;
        loop {
            let w = word_at(p);
            let ones = w.trailing_ones() as usize;
            p += ones;
            if ones < 64 || p >= nx {
                break;
            }
        }
        out.push(Run { start: start as u32, end: p.min(nx) as u32 });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bit_ranges_and_row_runs_agree_with_bitwise_loops() {
        let dims = [150, 3, 2];
        let mut m = Mask::empty(dims, [1.0; 3]);
        let ranges = [(0usize, 1usize), (5, 70), (130, 300), (301, 302), (400, 900)];
        for &(a, b) in &ranges {
            set_bit_range(&mut m.bits, a, b);
        }
        for n in 0..m.len() {
            let want = ranges.iter().any(|&(a, b)| n >= a && n < b);
            assert_eq!(m.get_index(n), want, "bit {n}");
        }
        for k in 0..2 {
            for j in 0..3 {
                for value in [true, false] {
                    let mut got = Vec::new();
                    mask_row_runs(&m, j, k, value, &mut got);
                    let mut want = Vec::new();
                    push_runs((0..150).map(|i| m.get(i, j, k) == value), &mut want);
                    assert_eq!(got, want, "row ({j}, {k}) value {value}");
                }
            }
        }
    }

    #[test]
    fn seed_below_threshold_is_a_clear_error() {
        let v = Volume::<u8>::try_new([3, 1, 1], [1.0; 3], vec![0, 200, 0]).unwrap();
        let e = segment(&v, &SegmentOptions { threshold: 100, seed: Seed::Voxel([0, 0, 0]), isolate: true }).unwrap_err();
        assert!(e.to_string().contains("below the threshold 100"), "{e}");
        assert!(segment(&v, &SegmentOptions { threshold: 100, seed: Seed::Voxel([3, 0, 0]), isolate: true }).is_err());
        assert!(segment(&v, &SegmentOptions { threshold: 201, ..Default::default() }).is_err());
    }
}
