//! The paper's binary edge: the 1-voxel-thick surface of a segmented part.
//!
//! Chinn et al. (2004) define the edge as every "1-valued" voxel with at least one *face*
//! in contact with a "0-valued" voxel (6-neighbourhood). Each edge voxel gives one point at
//! its centre in the scan frame (µm, [`voxel_center`](super::voxel_center)), so the cloud
//! is exactly as accurate as the voxel grid (± ½ … 1 voxel); [`super::subvoxel`] refines it.
//!
//! The search is a scanline over bit rows: a row of the mask is loaded into 64-bit words
//! together with its four in-section and out-of-section neighbour rows, and
//! `edge = part & !(left & right & up & down & below & above)` is evaluated 64 voxels at a
//! time. Rayon works over sections; no per-voxel heap structure is made.
use super::Mask;
use crate::error::CoreError;
use crate::{Point3, PointCloud, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Options of [`binary_edge`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EdgeOptions {
    /// Attach an outward normal to every point (see [`binary_edge`] for how it is formed).
    pub normals: bool,
    /// Voxels outside the volume count as background (the paper's rule, default `true`):
    /// a part cut by the field of view then gets edge points on the volume's border. With
    /// `false` they count as part, and only the surface inside the field of view is edge.
    pub volume_border_is_background: bool,
}

impl Default for EdgeOptions {
    fn default() -> Self {
        EdgeOptions { normals: true, volume_border_is_background: true }
    }
}

/// Face directions of the 6-neighbourhood, in the order of the bits of a face set:
/// bit 0 = −x, 1 = +x, 2 = −y, 3 = +y, 4 = −z, 5 = +z.
pub(crate) const FACE_DIRECTIONS: [[f64; 3]; 6] =
    [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0]];

/// Outward normal of a binary-edge voxel from the set of its background faces: the
/// normalised sum of the directions to them. When they cancel (a feature one voxel thin,
/// background on opposite faces) the first background face in the order −x, +x, −y, +y,
/// −z, +z is taken — the normal of such a voxel is ambiguous anyway.
pub fn face_set_normal(faces: u8) -> Vector3 {
    let mut n = Vector3::zeros();
    for (b, d) in FACE_DIRECTIONS.iter().enumerate() {
        if faces & (1 << b) != 0 {
            n += Vector3::new(d[0], d[1], d[2]);
        }
    }
    let len = n.norm();
    if len > 0.5 {
        return n / len;
    }
    let b = (0..6).find(|b| faces & (1 << b) != 0).unwrap_or(5);
    let d = FACE_DIRECTIONS[b];
    Vector3::new(d[0], d[1], d[2])
}

/// Checks that a mask's bit vector matches its dimensions.
pub(crate) fn check_mask(mask: &Mask) -> Result<(), CoreError> {
    let n = mask
        .dims
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| CoreError::InvalidGeometry(format!("mask dimensions {:?} overflow", mask.dims)))?;
    if mask.bits.len() != n.div_ceil(64) {
        return Err(CoreError::InvalidGeometry(format!(
            "mask of {n} voxels needs {} words, has {}",
            n.div_ceil(64),
            mask.bits.len()
        )));
    }
    if !mask.voxel_size.iter().all(|s| s.is_finite() && *s > 0.0) {
        return Err(CoreError::InvalidGeometry(format!("mask voxel size {:?} µm is not positive", mask.voxel_size)));
    }
    Ok(())
}

/// Loads the `nx` bits of row (j, k) into `out` (bit i of the row at bit `i % 64` of word
/// `i / 64`), bits past `nx` cleared. Rows outside the volume are filled with `outside`.
fn load_row(mask: &Mask, j: isize, k: isize, outside: bool, out: &mut [u64]) {
    let [nx, ny, nz] = mask.dims;
    if j < 0 || k < 0 || j as usize >= ny || k as usize >= nz {
        out.fill(if outside { !0 } else { 0 });
        clear_tail(nx, out);
        return;
    }
    let start = nx * (j as usize + ny * k as usize);
    let (w0, s) = (start >> 6, (start & 63) as u32);
    let words = &mask.bits;
    for (t, o) in out.iter_mut().enumerate() {
        let lo = words.get(w0 + t).copied().unwrap_or(0);
        *o = if s == 0 {
            lo
        } else {
            let hi = words.get(w0 + t + 1).copied().unwrap_or(0);
            (lo >> s) | (hi << (64 - s))
        };
    }
    clear_tail(nx, out);
}

fn clear_tail(nx: usize, row: &mut [u64]) {
    let r = nx & 63;
    if r != 0 {
        if let Some(last) = row.last_mut() {
            *last &= (1u64 << r) - 1;
        }
    }
}

/// Visits every binary-edge voxel of section `k` in row-major order, calling
/// `f(i, j, faces)` with the set of background faces (bits as in [`FACE_DIRECTIONS`]).
/// The mask must have passed [`check_mask`].
pub(crate) fn for_each_edge_voxel_in_section(
    mask: &Mask,
    k: usize,
    volume_border_is_background: bool,
    mut f: impl FnMut(usize, usize, u8),
) {
    let [nx, ny, _] = mask.dims;
    if nx == 0 || ny == 0 {
        return;
    }
    let outside = !volume_border_is_background;
    let w = nx.div_ceil(64);
    let ki = k as isize;
    // Rolling rows of the section (previous, current, next) plus the rows above/below.
    let mut prev = vec![0u64; w];
    let mut cur = vec![0u64; w];
    let mut next = vec![0u64; w];
    let mut below = vec![0u64; w];
    let mut above = vec![0u64; w];
    let mut left = vec![0u64; w];
    let mut right = vec![0u64; w];
    load_row(mask, -1, ki, outside, &mut prev);
    load_row(mask, 0, ki, outside, &mut cur);
    let last_bit = (nx - 1) & 63;
    for j in 0..ny {
        let ji = j as isize;
        load_row(mask, ji + 1, ki, outside, &mut next);
        if cur.iter().all(|&x| x == 0) {
            std::mem::swap(&mut prev, &mut cur);
            std::mem::swap(&mut cur, &mut next);
            continue;
        }
        load_row(mask, ji, ki - 1, outside, &mut below);
        load_row(mask, ji, ki + 1, outside, &mut above);
        // left[i] = cur[i − 1], right[i] = cur[i + 1], with the outside value past the ends.
        for t in 0..w {
            let carry_in = if t == 0 { outside as u64 } else { cur[t - 1] >> 63 };
            left[t] = (cur[t] << 1) | carry_in;
            let carry_hi = if t + 1 < w { cur[t + 1] & 1 } else { 0 };
            right[t] = (cur[t] >> 1) | (carry_hi << 63);
        }
        if outside {
            right[w - 1] |= 1u64 << last_bit;
        }
        for t in 0..w {
            let interior = left[t] & right[t] & prev[t] & next[t] & below[t] & above[t];
            let mut edge = cur[t] & !interior;
            while edge != 0 {
                let b = edge.trailing_zeros() as usize;
                edge &= edge - 1;
                let bit = 1u64 << b;
                let mut faces = 0u8;
                for (f_bit, row) in [&left, &right, &prev, &next, &below, &above].iter().enumerate() {
                    if row[t] & bit == 0 {
                        faces |= 1 << f_bit;
                    }
                }
                f(t * 64 + b, j, faces);
            }
        }
        std::mem::swap(&mut prev, &mut cur);
        std::mem::swap(&mut cur, &mut next);
    }
}

/// Number of binary-edge voxels of `mask` (the size of [`binary_edge`]'s cloud); 0 for an
/// inconsistent mask.
pub fn edge_voxel_count(mask: &Mask, volume_border_is_background: bool) -> usize {
    if check_mask(mask).is_err() {
        return 0;
    }
    (0..mask.dims[2])
        .into_par_iter()
        .map(|k| {
            let mut n = 0usize;
            for_each_edge_voxel_in_section(mask, k, volume_border_is_background, |_, _, _| n += 1);
            n
        })
        .sum()
}

/// The paper's edge: every part voxel with at least one face (6-neighbour) touching a
/// background voxel, at its centre (scan frame, µm), one voxel thick. Points come in
/// section, row, column order.
///
/// Normal (when [`EdgeOptions::normals`]): the normalised sum of the unit directions to
/// the voxel's background face-neighbours ([`face_set_normal`]) — axis-aligned on flat
/// faces, (±1, ±1, 0)/√2 or (±1, ±1, ±1)/√3 on steps and corners; it always points out of
/// the part but is only a coarse estimate of the surface normal: for cubic voxels on a
/// locally flat surface within 54.7° of it (the largest normal component always has a
/// background face); for anisotropic voxels that bound holds in voxel-scaled coordinates.
///
/// An inconsistent mask (bit vector not matching its dimensions) gives an empty cloud; use
/// [`try_binary_edge`] to get the error.
///
/// # Example
/// ```
/// use mesometry_core::volume::{Mask, edge::{binary_edge, EdgeOptions}};
/// // A 3 × 3 × 3 cube of part voxels: all but the centre voxel are edge voxels.
/// let mut m = Mask::empty([5, 5, 5], [1.77, 1.77, 0.55]);
/// for k in 1..4 { for j in 1..4 { for i in 1..4 { m.set(i, j, k, true); } } }
/// let cloud = binary_edge(&m, &EdgeOptions::default());
/// assert_eq!(cloud.len(), 26);
/// // The voxel (1, 2, 2) only touches background through its −x face.
/// let p = m.voxel_center(1, 2, 2);
/// let at = cloud.points.iter().position(|q| (q - p).norm() < 1e-12).unwrap();
/// assert_eq!(cloud.normals.as_ref().unwrap()[at], mesometry_core::Vector3::new(-1.0, 0.0, 0.0));
/// ```
pub fn binary_edge(mask: &Mask, opts: &EdgeOptions) -> PointCloud {
    try_binary_edge(mask, opts).unwrap_or_default()
}

/// [`binary_edge`], failing with [`CoreError::InvalidGeometry`] on an inconsistent mask.
pub fn try_binary_edge(mask: &Mask, opts: &EdgeOptions) -> Result<PointCloud, CoreError> {
    check_mask(mask)?;
    let s = mask.voxel_size;
    let with_normals = opts.normals;
    let border = opts.volume_border_is_background;
    let sections: Vec<(Vec<Point3>, Vec<Vector3>)> = (0..mask.dims[2])
        .into_par_iter()
        .map(|k| {
            let mut pts = Vec::new();
            let mut nrm = Vec::new();
            for_each_edge_voxel_in_section(mask, k, border, |i, j, faces| {
                pts.push(super::voxel_center(s, i, j, k));
                if with_normals {
                    nrm.push(face_set_normal(faces));
                }
            });
            (pts, nrm)
        })
        .collect();
    // One allocation of the final size; each section is freed once copied, so the peak is
    // about one cloud plus one section (untouched capacity is not resident).
    let total: usize = sections.iter().map(|(p, _)| p.len()).sum();
    let mut points = Vec::with_capacity(total);
    let mut normals = if with_normals { Vec::with_capacity(total) } else { Vec::new() };
    for (p, n) in sections {
        points.extend(p);
        normals.extend(n);
    }
    Ok(PointCloud { points, normals: with_normals.then_some(normals), scalars: Vec::new() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Independent truth: the definition applied voxel by voxel.
    fn brute_force(mask: &Mask, border_bg: bool) -> Vec<(usize, usize, usize, u8)> {
        let [nx, ny, nz] = mask.dims;
        let part = |i: isize, j: isize, k: isize| -> bool {
            if i < 0 || j < 0 || k < 0 || i >= nx as isize || j >= ny as isize || k >= nz as isize {
                !border_bg
            } else {
                mask.get(i as usize, j as usize, k as usize)
            }
        };
        let mut out = Vec::new();
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    if !mask.get(i, j, k) {
                        continue;
                    }
                    let (a, b, c) = (i as isize, j as isize, k as isize);
                    let nb = [
                        part(a - 1, b, c),
                        part(a + 1, b, c),
                        part(a, b - 1, c),
                        part(a, b + 1, c),
                        part(a, b, c - 1),
                        part(a, b, c + 1),
                    ];
                    let faces = nb.iter().enumerate().fold(0u8, |f, (n, &p)| if p { f } else { f | 1 << n });
                    if faces != 0 {
                        out.push((i, j, k, faces));
                    }
                }
            }
        }
        out
    }

    fn scan(mask: &Mask, border_bg: bool) -> Vec<(usize, usize, usize, u8)> {
        let mut out = Vec::new();
        for k in 0..mask.dims[2] {
            for_each_edge_voxel_in_section(mask, k, border_bg, |i, j, f| out.push((i, j, k, f)));
        }
        out
    }

    #[test]
    fn scanline_matches_the_definition_on_random_masks() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        // Row lengths around the 64-bit word size exercise unaligned rows and carries.
        for dims in [[1, 1, 1], [3, 4, 5], [63, 3, 2], [64, 2, 3], [65, 3, 3], [130, 2, 2], [7, 1, 9]] {
            for density in [0.2, 0.5, 0.9] {
                let mut m = Mask::empty(dims, [1.0; 3]);
                for n in 0..m.len() {
                    m.set_index(n, rng.random::<f64>() < density);
                }
                for border in [true, false] {
                    assert_eq!(scan(&m, border), brute_force(&m, border), "{dims:?} {density} {border}");
                }
            }
        }
    }

    #[test]
    fn box_edge_count_and_normals_follow_closed_forms() {
        // A solid a × b × c box: edge voxels = abc − (a−2)(b−2)(c−2).
        let (a, b, c) = (7usize, 5usize, 4usize);
        let mut m = Mask::empty([a + 4, b + 4, c + 4], [1.77, 1.77, 0.55]);
        for k in 2..2 + c {
            for j in 2..2 + b {
                for i in 2..2 + a {
                    m.set(i, j, k, true);
                }
            }
        }
        let cloud = binary_edge(&m, &EdgeOptions::default());
        assert_eq!(cloud.len(), a * b * c - (a - 2) * (b - 2) * (c - 2));
        assert_eq!(edge_voxel_count(&m, true), cloud.len());
        cloud.validate().unwrap();
        let normals = cloud.normals.as_ref().unwrap();
        let corner = m.voxel_center(2, 2, 2);
        for (p, n) in cloud.points.iter().zip(normals) {
            assert!((n.norm() - 1.0).abs() < 1e-12);
            // Outward: the normal points away from the box centre.
            let centre = Point3::new(
                (2.0 + a as f64 / 2.0) * 1.77,
                (2.0 + b as f64 / 2.0) * 1.77,
                (2.0 + c as f64 / 2.0) * 0.55,
            );
            assert!(n.dot(&(p - centre)) > 0.0);
            if (p - corner).norm() < 1e-12 {
                let d = Vector3::new(-1.0, -1.0, -1.0) / 3f64.sqrt();
                assert!((n - d).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn volume_border_rule() {
        // The whole volume is part: with the paper's rule the border shell is edge, else nothing.
        let mut m = Mask::empty([4, 4, 4], [1.0; 3]);
        for n in 0..m.len() {
            m.set_index(n, true);
        }
        assert_eq!(binary_edge(&m, &EdgeOptions::default()).len(), 64 - 8);
        let opts = EdgeOptions { volume_border_is_background: false, normals: false };
        let c = binary_edge(&m, &opts);
        assert!(c.is_empty() && c.normals.is_none());
    }

    #[test]
    fn thin_plate_normal_falls_back_to_a_face_and_bad_masks_are_errors() {
        assert_eq!(face_set_normal(0b110000), Vector3::new(0.0, 0.0, -1.0));
        assert_eq!(face_set_normal(0b001010), Vector3::new(1.0, 1.0, 0.0) / 2f64.sqrt());
        let mut m = Mask::empty([4, 4, 4], [1.0; 3]);
        m.bits.pop();
        assert!(try_binary_edge(&m, &EdgeOptions::default()).is_err());
        assert!(binary_edge(&m, &EdgeOptions::default()).is_empty());
        assert_eq!(edge_voxel_count(&m, true), 0);
        let empty = Mask::empty([0, 3, 3], [1.0; 3]);
        assert!(binary_edge(&empty, &EdgeOptions::default()).is_empty());
    }
}
