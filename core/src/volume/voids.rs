//! Interior voids: background components enclosed by the part.
//!
//! Background voxels (mask 0) are split into 6-connected components with the same
//! run-length union–find as the segmentation ([`super::segment`]). Components that touch
//! the volume's border are the *exterior* (embedding around the part); every other one is
//! enclosed by the part — a void (pore, inclusion) of the as-built part.
//!
//! Depth below the outer surface is found per void on a local box only: an exact
//! separable Euclidean distance transform (Felzenszwalb–Huttenlocher lower envelopes,
//! anisotropic voxel size) of the exterior voxels in the void's bounding box grown by a
//! margin r, which is doubled until the nearest exterior voxel lies within r — then no
//! voxel outside the box can be nearer, so the result is exact without a distance
//! transform of the whole volume. The cost is the sum of those boxes' volumes: small for
//! pores a few voxels below the surface; [`VoidOptions::min_voxels`] skips noise speckles.
use super::segment::{mask_row_runs, Components, RunSet};
use super::Mask;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// One interior void.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Void {
    /// Number of voxels.
    pub voxels: usize,
    /// Volume: voxels × voxel volume (µm³).
    pub volume_um3: f64,
    /// Diameter of the sphere of the same volume, (6V/π)^⅓ (µm).
    pub equivalent_diameter_um: f64,
    /// Mean of the voxel centres, scan frame (µm).
    pub centroid_um: [f64; 3],
    /// Bounding box of the voxel cubes, `[min corner, max corner]` (µm).
    pub bbox_um: [[f64; 3]; 2],
    /// Least distance from a void voxel centre to the nearest exterior-background voxel
    /// centre (µm). Both centres lie half a voxel inside their regions, so this exceeds
    /// the wall between void and outside by about one voxel; see `wall_um`.
    pub depth_um: f64,
    /// Estimated wall thickness between the void and the outer surface (µm): `depth_um`
    /// minus the extent of one voxel along the connecting direction (Σ|uₐ|·sₐ), at least 0.
    pub wall_um: f64,
}

/// Result of [`find_voids`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VoidReport {
    /// Voids, largest first.
    pub voids: Vec<Void>,
    /// Part volume including its voids: (part voxels + void voxels) × voxel volume (µm³).
    pub part_volume_um3: f64,
    /// Void volume / `part_volume_um3` (0 for an empty part).
    pub porosity: f64,
}

/// Finds the interior voids of a part mask (part = 1).
///
/// If no background touches the volume's border (the part fills the whole frame), the
/// space beyond the volume is taken as the exterior for the depth.
///
/// # Example
/// ```
/// use mesometry_core::volume::{Mask, voids::find_voids};
/// // A 5×5×5 block of part with one empty voxel in the middle.
/// let mut m = Mask::empty([7, 7, 7], [1.0; 3]);
/// for k in 1..6 { for j in 1..6 { for i in 1..6 { m.set(i, j, k, true); } } }
/// m.set(3, 3, 3, false);
/// let r = find_voids(&m);
/// assert_eq!(r.voids.len(), 1);
/// assert_eq!(r.voids[0].centroid_um, [3.5, 3.5, 3.5]);
/// assert_eq!(r.voids[0].depth_um, 3.0); // centre (3,3,3) to exterior centre (0,3,3)
/// assert!((r.porosity - 1.0 / 125.0).abs() < 1e-12);
/// ```
pub fn find_voids(mask: &Mask) -> VoidReport {
    find_voids_with(mask, &VoidOptions::default())
}

/// Options of [`find_voids_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct VoidOptions {
    /// Enclosed components of fewer voxels are ignored — neither reported nor counted in
    /// the porosity — and cost nothing (default 1: every enclosed voxel counts). Useful
    /// against single dark noise voxels inside a bright part.
    pub min_voxels: usize,
}

impl Default for VoidOptions {
    fn default() -> Self {
        VoidOptions { min_voxels: 1 }
    }
}

/// [`find_voids`] with options.
///
/// # Example
/// ```
/// use mesometry_core::volume::{Mask, voids::{find_voids_with, VoidOptions}};
/// let mut m = Mask::empty([7, 7, 7], [1.0; 3]);
/// for k in 1..6 { for j in 1..6 { for i in 1..6 { m.set(i, j, k, true); } } }
/// m.set(3, 3, 3, false);
/// assert!(find_voids_with(&m, &VoidOptions { min_voxels: 2 }).voids.is_empty());
/// ```
pub fn find_voids_with(mask: &Mask, opts: &VoidOptions) -> VoidReport {
    let [nx, ny, nz] = mask.dims;
    let s = mask.voxel_size;
    let voxel_um3 = s[0] * s[1] * s[2];
    let part = mask.count();
    let empty = VoidReport { voids: Vec::new(), part_volume_um3: part as f64 * voxel_um3, porosity: 0.0 };
    if nx == 0 || ny == 0 || nz == 0 {
        return empty;
    }
    // Both failures below are allocation/size limits of pathological masks (more than
    // u32::MAX background runs); report no voids rather than panic.
    let Ok(runs) = RunSet::build(mask.dims, |j, k, out| mask_row_runs(mask, j, k, false, out)) else {
        return empty;
    };
    let Ok(comps) = Components::label(&runs) else {
        return empty;
    };
    let stats = comps.stats(&runs);
    let exterior: Vec<bool> = stats.iter().map(|c| c.border).collect();
    let void_ids: Vec<usize> = (0..comps.count).filter(|&c| !exterior[c] && stats[c].voxels >= opts.min_voxels).collect();
    let ctx = Ctx { runs: &runs, label: &comps.label, exterior: &exterior, any_exterior: exterior.iter().any(|&e| e), s };
    let mut voids: Vec<Void> = void_ids
        .par_iter()
        .map(|&c| {
            let st = &stats[c];
            let volume_um3 = st.voxels as f64 * voxel_um3;
            let (depth_um, wall_um) = ctx.depth(c as u32, st.min, st.max);
            Void {
                voxels: st.voxels,
                volume_um3,
                equivalent_diameter_um: (6.0 * volume_um3 / std::f64::consts::PI).cbrt(),
                centroid_um: st.centroid_um(s),
                bbox_um: st.bbox_um(s),
                depth_um,
                wall_um,
            }
        })
        .collect();
    voids.sort_by(|a, b| {
        b.voxels.cmp(&a.voxels).then(a.centroid_um.partial_cmp(&b.centroid_um).unwrap_or(std::cmp::Ordering::Equal))
    });
    let void_voxels: usize = voids.iter().map(|v| v.voxels).sum();
    let total = part + void_voxels;
    VoidReport {
        voids,
        part_volume_um3: total as f64 * voxel_um3,
        porosity: if total == 0 { 0.0 } else { void_voxels as f64 / total as f64 },
    }
}

struct Ctx<'a> {
    runs: &'a RunSet,
    label: &'a [u32],
    exterior: &'a [bool],
    any_exterior: bool,
    s: [f64; 3],
}

impl Ctx<'_> {
    /// (depth, wall) of void `c` with voxel bounding box `lo..=hi`.
    fn depth(&self, c: u32, lo: [usize; 3], hi: [usize; 3]) -> (f64, f64) {
        let dims = self.runs.dims;
        let s = self.s;
        if !self.any_exterior {
            return self.depth_to_frame(c, lo, hi);
        }
        let mut r = 4.0 * s[0].max(s[1]).max(s[2]);
        loop {
            let m = [0, 1, 2].map(|a| (r / s[a]).ceil() as usize);
            let b0 = [0, 1, 2].map(|a| lo[a].saturating_sub(m[a]));
            let b1 = [0, 1, 2].map(|a| (hi[a] + m[a] + 1).min(dims[a]));
            let whole = (0..3).all(|a| b0[a] == 0 && b1[a] == dims[a]);
            let bd = [0, 1, 2].map(|a| b1[a] - b0[a]);
            let mut f = vec![f64::INFINITY; bd[0] * bd[1] * bd[2]];
            let at = |i: usize, j: usize, k: usize| (i - b0[0]) + bd[0] * ((j - b0[1]) + bd[1] * (k - b0[2]));
            for k in b0[2]..b1[2] {
                for j in b0[1]..b1[1] {
                    let (r0, row) = self.runs.row(j, k);
                    for (q, run) in row.iter().enumerate() {
                        if !self.exterior[self.label[r0 + q] as usize] {
                            continue;
                        }
                        let (a, b) = ((run.start as usize).max(b0[0]), (run.end as usize).min(b1[0]));
                        for i in a..b {
                            f[at(i, j, k)] = 0.0;
                        }
                    }
                }
            }
            edt_3d(&mut f, bd, s);
            // Nearest exterior centre over the void's voxels.
            let mut best = (f64::INFINITY, [0usize; 3]);
            for k in lo[2]..=hi[2] {
                for j in lo[1]..=hi[1] {
                    let (r0, row) = self.runs.row(j, k);
                    for (q, run) in row.iter().enumerate() {
                        if self.label[r0 + q] != c {
                            continue;
                        }
                        for i in run.start as usize..run.end as usize {
                            let d2 = f[at(i, j, k)];
                            if d2 < best.0 {
                                best = (d2, [i, j, k]);
                            }
                        }
                    }
                }
            }
            let d = best.0.sqrt();
            if d <= r || whole {
                if !d.is_finite() {
                    return self.depth_to_frame(c, lo, hi);
                }
                // The exterior voxel realising d: search the sub-box around the void voxel.
                let v = best.1;
                let w = [0, 1, 2].map(|a| (d / s[a]).ceil() as usize + 1);
                let mut ext = None;
                'search: for k in v[2].saturating_sub(w[2]).max(b0[2])..(v[2] + w[2] + 1).min(b1[2]) {
                    for j in v[1].saturating_sub(w[1]).max(b0[1])..(v[1] + w[1] + 1).min(b1[1]) {
                        for i in v[0].saturating_sub(w[0]).max(b0[0])..(v[0] + w[0] + 1).min(b1[0]) {
                            if f[at(i, j, k)] == 0.0 {
                                let e = [i, j, k];
                                let d2: f64 = (0..3).map(|a| ((e[a] as f64 - v[a] as f64) * s[a]).powi(2)).sum();
                                if (d2 - best.0).abs() <= 1e-9 * best.0.max(1.0) {
                                    ext = Some(e);
                                    break 'search;
                                }
                            }
                        }
                    }
                }
                let wall = match ext {
                    Some(e) => wall_from(d, v, e, s),
                    None => (d - s[0].min(s[1]).min(s[2])).max(0.0),
                };
                return (d, wall);
            }
            r *= 2.0;
        }
    }

    /// Depth to ghost voxel centres just outside the volume (no exterior background).
    fn depth_to_frame(&self, c: u32, lo: [usize; 3], hi: [usize; 3]) -> (f64, f64) {
        let dims = self.runs.dims;
        let s = self.s;
        let mut best = (f64::INFINITY, 0.0);
        for k in lo[2]..=hi[2] {
            for j in lo[1]..=hi[1] {
                let (r0, row) = self.runs.row(j, k);
                for (q, run) in row.iter().enumerate() {
                    if self.label[r0 + q] != c {
                        continue;
                    }
                    for i in run.start as usize..run.end as usize {
                        let p = [i, j, k];
                        for a in 0..3 {
                            let d = (p[a] + 1).min(dims[a] - p[a]) as f64 * s[a];
                            if d < best.0 {
                                best = (d, (d - s[a]).max(0.0));
                            }
                        }
                    }
                }
            }
        }
        best
    }
}

/// Wall estimate: centre distance `d` minus the voxel's extent along the direction v → e.
fn wall_from(d: f64, v: [usize; 3], e: [usize; 3], s: [f64; 3]) -> f64 {
    if d <= 0.0 {
        return 0.0;
    }
    let extent: f64 = (0..3).map(|a| ((e[a] as f64 - v[a] as f64) * s[a]).abs() / d * s[a]).sum();
    (d - extent).max(0.0)
}

/// In-place exact squared Euclidean distance transform of `f` (0 on features, ∞ elsewhere)
/// on a grid of spacing `s`: three 1-D lower-envelope passes.
fn edt_3d(f: &mut [f64], d: [usize; 3], s: [f64; 3]) {
    let [bx, by, bz] = d;
    let n = bx.max(by).max(bz);
    let mut line = vec![0.0; n];
    let mut out = vec![0.0; n];
    let mut v = vec![0usize; n];
    let mut z = vec![0.0; n + 1];
    // x lines are contiguous.
    for row in f.chunks_mut(bx) {
        line[..bx].copy_from_slice(row);
        edt_1d(&line[..bx], s[0], &mut out[..bx], &mut v, &mut z);
        row.copy_from_slice(&out[..bx]);
    }
    for k in 0..bz {
        for i in 0..bx {
            for j in 0..by {
                line[j] = f[i + bx * (j + by * k)];
            }
            edt_1d(&line[..by], s[1], &mut out[..by], &mut v, &mut z);
            for j in 0..by {
                f[i + bx * (j + by * k)] = out[j];
            }
        }
    }
    for j in 0..by {
        for i in 0..bx {
            for k in 0..bz {
                line[k] = f[i + bx * (j + by * k)];
            }
            edt_1d(&line[..bz], s[2], &mut out[..bz], &mut v, &mut z);
            for k in 0..bz {
                f[i + bx * (j + by * k)] = out[k];
            }
        }
    }
}

/// 1-D squared distance transform: out[q] = min_p f[p] + ((q − p)·h)², skipping infinite
/// samples (Felzenszwalb & Huttenlocher 2012).
fn edt_1d(f: &[f64], h: f64, out: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k: isize = -1;
    for q in 0..n {
        if !f[q].is_finite() {
            continue;
        }
        let pq = q as f64 * h;
        loop {
            if k < 0 {
                k = 0;
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            let p = v[k as usize];
            let pp = p as f64 * h;
            let sx = ((f[q] + pq * pq) - (f[p] + pp * pp)) / (2.0 * (pq - pp));
            if sx <= z[k as usize] {
                k -= 1;
            } else {
                k += 1;
                v[k as usize] = q;
                z[k as usize] = sx;
                z[k as usize + 1] = f64::INFINITY;
                break;
            }
        }
    }
    if k < 0 {
        out.fill(f64::INFINITY);
        return;
    }
    let mut j = 0usize;
    for (q, o) in out.iter_mut().enumerate() {
        let x = q as f64 * h;
        while z[j + 1] < x {
            j += 1;
        }
        let p = v[j];
        let dx = x - p as f64 * h;
        *o = f[p] + dx * dx;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edt_matches_brute_force_on_an_anisotropic_grid() {
        let d = [7, 5, 6];
        let s = [1.0, 1.5, 0.7];
        let feats = [[0usize, 0usize, 0usize], [6, 4, 5], [3, 2, 1]];
        let mut f = vec![f64::INFINITY; 7 * 5 * 6];
        for p in feats {
            f[p[0] + 7 * (p[1] + 5 * p[2])] = 0.0;
        }
        edt_3d(&mut f, d, s);
        for k in 0..6 {
            for j in 0..5 {
                for i in 0..7 {
                    let want = feats
                        .iter()
                        .map(|p| {
                            let q = [i, j, k];
                            (0..3).map(|a| ((q[a] as f64 - p[a] as f64) * s[a]).powi(2)).sum::<f64>()
                        })
                        .fold(f64::INFINITY, f64::min);
                    assert!((f[i + 7 * (j + 5 * k)] - want).abs() < 1e-9, "({i},{j},{k})");
                }
            }
        }
    }
}
