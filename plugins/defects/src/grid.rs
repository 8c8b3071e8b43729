//! A uniform grid hash over 3-D points, a lock-free union–find, and the median
//! nearest-neighbour spacing of a cloud.
//!
//! The grid sorts the points by the key of their cubic cell, `(iz, iy, ix)` packed into
//! 21 bits each, so that the cells `ix − k ..= ix + k` of one row `(iy, iz)` are one
//! contiguous run of the sorted order: a ball query of radius r ≤ k·cell is (2k + 1)²
//! binary searches and a linear scan, no hash map. Building is a parallel sort, O(n log n);
//! for 10⁶ points it takes a few tens of milliseconds.
//!
//! The connected components of "closer than r" ([`Grid::components`]) use the forward
//! half of the neighbourhood (each unordered pair is tested once) and a concurrent
//! union–find whose links always point from a larger to a smaller index, so the result —
//! a partition — does not depend on the order the threads link in.
use crate::Point3;
use rayon::prelude::*;
use std::sync::atomic::{AtomicU32, Ordering};

/// Bits per axis of a cell key.
const AXIS_BITS: u32 = 21;
/// Largest cell coordinate per axis.
const AXIS_MAX: i64 = (1 << AXIS_BITS) - 1;

/// Points sorted by their cubic cell.
#[derive(Debug, Clone)]
pub struct Grid {
    origin: Point3,
    cell: f64,
    /// Sorted cell keys, one per point.
    keys: Vec<u64>,
    /// `order[p]`: index (into the slice the grid was built from) of the point at sorted
    /// position `p`.
    order: Vec<u32>,
    /// Points in sorted order.
    sorted: Vec<Point3>,
    /// Number of cells per axis.
    dims: [i64; 3],
}

/// Why a grid cannot be built.
#[derive(Debug, Clone, PartialEq)]
pub enum GridError {
    /// The cell size is not positive and finite.
    BadCell(f64),
    /// The points span more than 2²¹ cells along an axis.
    TooManyCells {
        /// Extent of the points (µm).
        extent: f64,
        /// Cell size (µm).
        cell: f64,
    },
    /// More than `u32::MAX` points, or a point is not finite.
    BadPoints,
}

impl std::fmt::Display for GridError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GridError::BadCell(c) => write!(f, "grid cell {c} µm is not positive"),
            GridError::TooManyCells { extent, cell } => {
                write!(
                    f,
                    "points spanning {extent:.6e} µm need more than 2^21 cells of {cell:.6e} µm"
                )
            }
            GridError::BadPoints => write!(f, "too many or non-finite points for the grid"),
        }
    }
}

impl Grid {
    /// Sorts `points` into cubic cells of side `cell` (µm).
    pub fn new(points: &[Point3], cell: f64) -> Result<Grid, GridError> {
        if !(cell.is_finite() && cell > 0.0) {
            return Err(GridError::BadCell(cell));
        }
        if points.len() > u32::MAX as usize
            || points.iter().any(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(GridError::BadPoints);
        }
        let (mut lo, mut hi) = (Point3::origin(), Point3::origin());
        if let Some(first) = points.first() {
            lo = *first;
            hi = *first;
            for p in points {
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
        }
        let mut dims = [1i64; 3];
        for a in 0..3 {
            let n = ((hi[a] - lo[a]) / cell).floor() + 1.0;
            if n > AXIS_MAX as f64 {
                return Err(GridError::TooManyCells {
                    extent: hi[a] - lo[a],
                    cell,
                });
            }
            dims[a] = n as i64;
        }
        let mut pairs: Vec<(u64, u32)> = points
            .par_iter()
            .enumerate()
            .with_min_len(4096)
            .map(|(i, p)| {
                let c = cell_of(p, &lo, cell, &dims);
                (pack(c), i as u32)
            })
            .collect();
        pairs.par_sort_unstable();
        let keys = pairs.iter().map(|k| k.0).collect();
        let order: Vec<u32> = pairs.iter().map(|k| k.1).collect();
        let sorted = order.iter().map(|&i| points[i as usize]).collect();
        Ok(Grid {
            origin: lo,
            cell,
            keys,
            order,
            sorted,
            dims,
        })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// True for a grid of no points.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Cell size (µm).
    pub fn cell(&self) -> f64 {
        self.cell
    }

    /// The sorted positions `a..b` of the cells `x0..=x1` of row `(y, z)`.
    #[inline]
    fn row_range(&self, x0: i64, x1: i64, y: i64, z: i64) -> (usize, usize) {
        let k0 = pack([x0, y, z]);
        let k1 = pack([x1, y, z]);
        let a = self.keys.partition_point(|&k| k < k0);
        let b = a + self.keys[a..].partition_point(|&k| k <= k1);
        (a, b)
    }

    /// Calls `f(index, squared distance)` for every point within distance `r` of `q`
    /// (`index` into the slice the grid was built from).
    pub fn for_each_within(&self, q: &Point3, r: f64, mut f: impl FnMut(usize, f64)) {
        if self.keys.is_empty() || !(r >= 0.0) {
            return;
        }
        let r2 = r * r;
        let k = (r / self.cell).ceil() as i64;
        let c = [0, 1, 2].map(|a| ((q[a] - self.origin[a]) / self.cell).floor() as i64);
        let (x0, x1) = ((c[0] - k).max(0), (c[0] + k).min(self.dims[0] - 1));
        if x0 > x1 {
            return;
        }
        for z in (c[2] - k).max(0)..=(c[2] + k).min(self.dims[2] - 1) {
            for y in (c[1] - k).max(0)..=(c[1] + k).min(self.dims[1] - 1) {
                let (a, b) = self.row_range(x0, x1, y, z);
                for p in a..b {
                    let d2 = (self.sorted[p] - q).norm_squared();
                    if d2 <= r2 {
                        f(self.order[p] as usize, d2);
                    }
                }
            }
        }
    }

    /// Distance from point `i` (index into the building slice, at `q`) to its nearest
    /// other point, if one lies within `r`.
    pub fn nearest_other_within(&self, i: usize, q: &Point3, r: f64) -> Option<f64> {
        let mut best = f64::INFINITY;
        self.for_each_within(q, r, |j, d2| {
            if j != i && d2 < best {
                best = d2;
            }
        });
        best.is_finite().then(|| best.sqrt())
    }

    /// The median distance from a point of the grid to its nearest other point, over at
    /// most `sample` points taken at a fixed stride of the cell order (a spatially
    /// stratified, deterministic sample); `None` unless more than half of them have a
    /// neighbour within one cell (then the median is exact for the sample).
    pub fn median_nearest_neighbour(&self, sample: usize) -> Option<f64> {
        let n = self.len();
        if n < 2 || sample == 0 {
            return None;
        }
        let stride = n.div_ceil(sample.min(n)).max(1);
        let picks: Vec<usize> = (0..n).step_by(stride).collect();
        let mut d: Vec<f64> = picks
            .par_iter()
            .filter_map(|&p| {
                self.nearest_other_within(self.order[p] as usize, &self.sorted[p], self.cell)
            })
            .collect();
        if 2 * d.len() <= picks.len() {
            return None;
        }
        // Points not found are farther than a cell, i.e. above every found distance;
        // 2·|d| > |picks| ⇒ |d| ≥ m + 1, so d[m] (and d[m − 1] for an even count) exist.
        let m = picks.len() / 2;
        d.sort_unstable_by(f64::total_cmp);
        let med = if picks.len() % 2 == 1 {
            d[m]
        } else {
            0.5 * (d[m - 1] + d[m])
        };
        (med > 0.0).then_some(med)
    }

    /// Connected components of the graph "closer than or at `r`" (r ≤ the cell size): one
    /// label per point of the building slice, the smallest index of its component.
    pub fn components(&self, r: f64) -> Vec<u32> {
        let n = self.len();
        let dsu = AtomicDsu::new(n);
        if n == 0 {
            return Vec::new();
        }
        let r2 = r * r;
        let k = (r / self.cell).ceil().max(1.0) as i64;
        (0..n).into_par_iter().with_min_len(1024).for_each(|p| {
            let key = self.keys[p];
            let c = unpack(key);
            let q = self.sorted[p];
            let i = self.order[p];
            let link = |a: usize, b: usize| {
                for s in a..b {
                    if (self.sorted[s] - q).norm_squared() <= r2 {
                        dsu.union(i, self.order[s]);
                    }
                }
            };
            // Same row: the rest of this cell and the next k cells (positions after p).
            let (_, end) = self.row_range(c[0], (c[0] + k).min(self.dims[0] - 1), c[1], c[2]);
            link(p + 1, end);
            let (x0, x1) = ((c[0] - k).max(0), (c[0] + k).min(self.dims[0] - 1));
            // Rows ahead in y at the same z, then every row of the planes ahead in z.
            for dy in 1..=k {
                let y = c[1] + dy;
                if y < self.dims[1] {
                    let (a, b) = self.row_range(x0, x1, y, c[2]);
                    link(a, b);
                }
            }
            for dz in 1..=k {
                let z = c[2] + dz;
                if z >= self.dims[2] {
                    break;
                }
                for y in (c[1] - k).max(0)..=(c[1] + k).min(self.dims[1] - 1) {
                    let (a, b) = self.row_range(x0, x1, y, z);
                    link(a, b);
                }
            }
        });
        (0..n as u32).into_par_iter().map(|i| dsu.find(i)).collect()
    }
}

#[inline]
fn cell_of(p: &Point3, lo: &Point3, cell: f64, dims: &[i64; 3]) -> [i64; 3] {
    [0, 1, 2].map(|a| (((p[a] - lo[a]) / cell).floor() as i64).clamp(0, dims[a] - 1))
}

#[inline]
fn pack(c: [i64; 3]) -> u64 {
    ((c[2] as u64) << (2 * AXIS_BITS)) | ((c[1] as u64) << AXIS_BITS) | c[0] as u64
}

#[inline]
fn unpack(k: u64) -> [i64; 3] {
    let m = AXIS_MAX as u64;
    [
        (k & m) as i64,
        ((k >> AXIS_BITS) & m) as i64,
        (k >> (2 * AXIS_BITS)) as i64,
    ]
}

/// A concurrent union–find over `0..n`: every link makes a root point at a smaller
/// index (compare-and-swap), so any interleaving of unions yields the same partition and
/// the root of a component is its smallest member.
#[derive(Debug)]
pub struct AtomicDsu {
    parent: Vec<AtomicU32>,
}

impl AtomicDsu {
    /// `n` singletons.
    pub fn new(n: usize) -> Self {
        AtomicDsu {
            parent: (0..n as u32).map(AtomicU32::new).collect(),
        }
    }

    /// The root of `x`'s set (with path halving).
    pub fn find(&self, mut x: u32) -> u32 {
        loop {
            let p = self.parent[x as usize].load(Ordering::Relaxed);
            if p == x {
                return x;
            }
            let g = self.parent[p as usize].load(Ordering::Relaxed);
            if g != p {
                // Halving: x → grandparent. Both are ancestors, g < p < x, so this keeps
                // the "parent is smaller" invariant whatever other threads do.
                let _ = self.parent[x as usize].compare_exchange_weak(
                    p,
                    g,
                    Ordering::Relaxed,
                    Ordering::Relaxed,
                );
            }
            x = g;
        }
    }

    /// Merges the sets of `a` and `b`.
    pub fn union(&self, a: u32, b: u32) {
        loop {
            let (ra, rb) = (self.find(a), self.find(b));
            if ra == rb {
                return;
            }
            let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
            // Only a root may be relinked; if `hi` stopped being one meanwhile, retry.
            if self.parent[hi as usize]
                .compare_exchange(hi, lo, Ordering::AcqRel, Ordering::Relaxed)
                .is_ok()
            {
                return;
            }
        }
    }
}

/// The median distance from a point of `points` to its nearest neighbour, estimated
/// from at most `sample` points taken at a fixed stride (deterministic). `None` for fewer
/// than two points or when all sampled points coincide with their neighbours.
///
/// The search grid's first cell is √(A/n), A the surface area of the points' bounding
/// box — the spacing of n points spread over that box's surface, which a surface scan of
/// a part inside the box does not exceed by much; the cell doubles until more than half
/// the sampled points find a neighbour within it, so the median is exact for the sample.
///
/// # Example
/// ```
/// use mesometry_plugin_defects::grid::median_spacing;
/// use nalgebra::Point3;
/// // A square lattice of pitch 2 µm.
/// let pts: Vec<Point3<f64>> = (0..50).flat_map(|i| (0..50).map(move |j| Point3::new(2.0 * i as f64, 2.0 * j as f64, 0.0))).collect();
/// let s = median_spacing(&pts, 500).unwrap();
/// assert!((s - 2.0).abs() < 1e-12);
/// ```
pub fn median_spacing(points: &[Point3], sample: usize) -> Option<f64> {
    let n = points.len();
    if n < 2 || sample == 0 {
        return None;
    }
    let (mut lo, mut hi) = (points[0], points[0]);
    for p in points {
        if !p.iter().all(|c| c.is_finite()) {
            return None;
        }
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let e = hi - lo;
    let extent = e.x.max(e.y).max(e.z);
    if !(extent > 0.0) {
        return None;
    }
    let mut cell = surface_cell(&lo, &hi, n);
    for _ in 0..64 {
        match Grid::new(points, cell) {
            Ok(g) => {
                if let Some(m) = g.median_nearest_neighbour(sample) {
                    return Some(m);
                }
            }
            Err(GridError::TooManyCells { .. }) => {}
            Err(_) => return None,
        }
        if cell > 2.0 * extent {
            return None;
        }
        cell *= 2.0;
    }
    None
}

/// √(A/n) for the surface area A of the box `lo`–`hi` (at least 10⁻⁶ of its extent): the
/// spacing of n points spread over the box's surface, a first grid cell for a surface
/// cloud inside that box.
pub fn surface_cell(lo: &Point3, hi: &Point3, n: usize) -> f64 {
    let e = hi - lo;
    let area = 2.0 * (e.x * e.y + e.y * e.z + e.z * e.x);
    (area / n.max(1) as f64)
        .sqrt()
        .max(e.x.max(e.y).max(e.z) * 1e-6)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute-force components of "within r": breadth-first search over all pairs from
    /// the lowest unvisited index, so each label is its component's smallest index.
    fn brute_components(p: &[Point3], r: f64) -> Vec<u32> {
        let n = p.len();
        let mut lab = vec![u32::MAX; n];
        for s in 0..n {
            if lab[s] != u32::MAX {
                continue;
            }
            lab[s] = s as u32;
            let mut queue = vec![s];
            while let Some(i) = queue.pop() {
                for j in 0..n {
                    if lab[j] == u32::MAX && (p[i] - p[j]).norm() <= r {
                        lab[j] = s as u32;
                        queue.push(j);
                    }
                }
            }
        }
        lab
    }

    fn lcg_points(n: usize, seed: u64, scale: f64) -> Vec<Point3> {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| Point3::new(next() * scale, next() * scale, next() * scale * 0.3))
            .collect()
    }

    #[test]
    fn components_match_brute_force() {
        // 6000 points: several parallel tasks link concurrently.
        for (seed, r, cell) in [(1u64, 1.0, 1.0), (2, 1.5, 0.8), (3, 0.7, 2.0)] {
            let p = lcg_points(6000, seed, 40.0);
            let g = Grid::new(&p, cell).unwrap();
            assert_eq!(g.components(r), brute_components(&p, r), "seed {seed}");
        }
    }

    #[test]
    fn ball_query_matches_brute_force() {
        let p = lcg_points(2000, 7, 30.0);
        let g = Grid::new(&p, 1.3).unwrap();
        for q in lcg_points(50, 9, 30.0) {
            for r in [0.5, 1.3, 3.7] {
                let mut got = Vec::new();
                g.for_each_within(&q, r, |i, _| got.push(i));
                got.sort_unstable();
                let want: Vec<usize> = (0..p.len()).filter(|&i| (p[i] - q).norm() <= r).collect();
                assert_eq!(got, want);
            }
        }
    }

    #[test]
    fn bad_grids_are_refused() {
        let p = vec![Point3::origin(), Point3::new(1e9, 0.0, 0.0)];
        assert!(matches!(
            Grid::new(&p, 1.0),
            Err(GridError::TooManyCells { .. })
        ));
        assert!(matches!(Grid::new(&p, 0.0), Err(GridError::BadCell(_))));
        assert!(matches!(
            Grid::new(&[Point3::new(f64::NAN, 0.0, 0.0)], 1.0),
            Err(GridError::BadPoints)
        ));
        assert!(median_spacing(&[Point3::origin()], 10).is_none());
    }
}
