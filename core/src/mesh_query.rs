//! Point queries against a closed triangle mesh: inside/outside (winding number by ray
//! crossing) and distance to the surface, accelerated by a uniform grid of triangle
//! buckets.
//!
//! The winding number counts the signed crossings of the ray from the query point along
//! +x with the triangles (+1 where the ray leaves the solid through an outward-facing
//! triangle, −1 where it enters). A ray through an edge or a vertex is resolved by
//! *simulation of simplicity*: the query point is treated as if displaced by the
//! infinitesimal (0, ε, ε²) in (x, y, z), and every 2-D edge test is evaluated with the
//! edge's vertices in index order, so two triangles sharing an edge always agree on which
//! side of it the ray passes. On a closed, consistently oriented mesh the count is
//! therefore exactly 1 inside and 0 outside, also for points on axis-aligned features.
use crate::error::CoreError;
use crate::mesh::TriMesh;
use crate::{Point3, Vector3};

/// Largest number of grid cells along one axis.
const MAX_CELLS_PER_AXIS: usize = 256;

/// A triangle mesh prepared for point-in-solid and point-to-surface distance queries.
///
/// # Example
/// ```
/// use mesometry_core::mesh_query::MeshQuery;
/// use mesometry_core::{Point3, TriMesh};
/// // A unit tetrahedron, outward-oriented.
/// let mesh = TriMesh {
///     vertices: vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0), Point3::new(0.0, 0.0, 1.0)],
///     triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
///     face_ids: vec![0; 4],
/// };
/// let q = MeshQuery::new(&mesh).unwrap();
/// assert!(q.contains(&Point3::new(0.1, 0.1, 0.1)));
/// assert!(!q.contains(&Point3::new(0.5, 0.5, 0.5)));
/// assert!((q.distance(&Point3::new(0.1, 0.1, -2.0)) - 2.0).abs() < 1e-12);
/// ```
#[derive(Debug, Clone)]
pub struct MeshQuery {
    vertices: Vec<Point3>,
    triangles: Vec<[u32; 3]>,
    /// Minimum corner of the grid.
    origin: Point3,
    /// Edge length of the cubic cells (µm).
    cell: f64,
    /// Cells along x, y, z.
    cells: [usize; 3],
    /// CSR offsets into `cell_triangles`, one per cell plus one.
    cell_start: Vec<u32>,
    cell_triangles: Vec<u32>,
}

/// The nearest surface point found by [`MeshQuery::closest_point`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPoint {
    /// The nearest point on the mesh.
    pub point: Point3,
    /// Its distance from the query point (µm).
    pub distance: f64,
    /// Index of the triangle it lies on.
    pub triangle: usize,
}

impl MeshQuery {
    /// Builds the grid. Errors for an empty mesh or out-of-range / non-finite vertices.
    pub fn new(mesh: &TriMesh) -> Result<MeshQuery, CoreError> {
        if mesh.triangles.is_empty() {
            return Err(CoreError::InvalidGeometry("mesh query needs at least one triangle".into()));
        }
        let nv = mesh.vertices.len();
        if let Some(t) = mesh.triangles.iter().position(|t| t.iter().any(|&i| i as usize >= nv)) {
            return Err(CoreError::InconsistentModel(format!("triangle {t} refers to a vertex beyond the {nv} vertices")));
        }
        if mesh.vertices.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(CoreError::InvalidGeometry("mesh has a non-finite vertex".into()));
        }
        let (lo, hi) = mesh.bounds().expect("non-empty mesh has bounds");
        let ext = hi - lo;
        let diag = ext.norm().max(f64::MIN_POSITIVE);
        // Pad so that points on the bounding box fall inside the grid and flat meshes get a
        // non-zero thickness.
        let pad = 1e-9 * diag + f64::MIN_POSITIVE;
        let origin = lo - Vector3::repeat(pad);
        let ext = ext + Vector3::repeat(2.0 * pad);
        // About two cells per triangle: short candidate lists without a huge grid.
        let target = (2 * mesh.triangles.len()).clamp(1, MAX_CELLS_PER_AXIS.pow(3)) as f64;
        let max_ext = ext.max();
        let vol = ext.x.max(max_ext * 1e-3) * ext.y.max(max_ext * 1e-3) * ext.z.max(max_ext * 1e-3);
        let mut cell = (vol / target).cbrt().max(max_ext / MAX_CELLS_PER_AXIS as f64);
        if !(cell.is_finite() && cell > 0.0) {
            cell = max_ext.max(f64::MIN_POSITIVE);
        }
        let cells = [0, 1, 2].map(|a| ((ext[a] / cell).ceil() as usize).clamp(1, MAX_CELLS_PER_AXIS));
        let cell = (0..3).map(|a| ext[a] / cells[a] as f64).fold(cell, f64::max);
        let mut q = MeshQuery {
            vertices: mesh.vertices.clone(),
            triangles: mesh.triangles.clone(),
            origin,
            cell,
            cells,
            cell_start: Vec::new(),
            cell_triangles: Vec::new(),
        };
        q.fill_cells();
        Ok(q)
    }

    fn cell_coord(&self, p: &Point3, a: usize) -> usize {
        let c = ((p[a] - self.origin[a]) / self.cell).floor();
        if c <= 0.0 {
            0
        } else {
            (c as usize).min(self.cells[a] - 1)
        }
    }

    #[inline]
    fn cell_index(&self, c: [usize; 3]) -> usize {
        c[0] + self.cells[0] * (c[1] + self.cells[1] * c[2])
    }

    fn triangle_cell_range(&self, t: usize) -> ([usize; 3], [usize; 3]) {
        let [a, b, c] = self.triangles[t].map(|i| self.vertices[i as usize]);
        let lo = a.inf(&b).inf(&c);
        let hi = a.sup(&b).sup(&c);
        ([0, 1, 2].map(|k| self.cell_coord(&lo, k)), [0, 1, 2].map(|k| self.cell_coord(&hi, k)))
    }

    fn fill_cells(&mut self) {
        let n_cells = self.cells.iter().product::<usize>();
        let mut count = vec![0u32; n_cells + 1];
        for t in 0..self.triangles.len() {
            let (lo, hi) = self.triangle_cell_range(t);
            for z in lo[2]..=hi[2] {
                for y in lo[1]..=hi[1] {
                    for x in lo[0]..=hi[0] {
                        count[self.cell_index([x, y, z]) + 1] += 1;
                    }
                }
            }
        }
        for i in 0..n_cells {
            count[i + 1] += count[i];
        }
        let mut fill = count.clone();
        let mut list = vec![0u32; count[n_cells] as usize];
        for t in 0..self.triangles.len() {
            let (lo, hi) = self.triangle_cell_range(t);
            for z in lo[2]..=hi[2] {
                for y in lo[1]..=hi[1] {
                    for x in lo[0]..=hi[0] {
                        let c = self.cell_index([x, y, z]);
                        list[fill[c] as usize] = t as u32;
                        fill[c] += 1;
                    }
                }
            }
        }
        self.cell_start = count;
        self.cell_triangles = list;
    }

    fn cell_triangles(&self, c: usize) -> &[u32] {
        &self.cell_triangles[self.cell_start[c] as usize..self.cell_start[c + 1] as usize]
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Winding number of the surface about `p`: 1 inside a closed outward-oriented mesh,
    /// 0 outside (n inside n nested or overlapping shells).
    pub fn winding_number(&self, p: &Point3) -> i32 {
        let hi = self.origin + Vector3::repeat(self.cell).component_mul(&Vector3::new(
            self.cells[0] as f64,
            self.cells[1] as f64,
            self.cells[2] as f64,
        ));
        if p.y < self.origin.y || p.y > hi.y || p.z < self.origin.z || p.z > hi.z || p.x > hi.x {
            return 0;
        }
        let (cy, cz) = (self.cell_coord(p, 1), self.cell_coord(p, 2));
        let mut cand: Vec<u32> = Vec::new();
        for cx in self.cell_coord(p, 0)..self.cells[0] {
            cand.extend_from_slice(self.cell_triangles(self.cell_index([cx, cy, cz])));
        }
        cand.sort_unstable();
        cand.dedup();
        cand.iter().map(|&t| self.ray_crossing(t as usize, p)).sum()
    }

    /// Signed crossing of the +x ray from `p` (perturbed by (0, ε, ε²)) with triangle `t`.
    fn ray_crossing(&self, t: usize, p: &Point3) -> i32 {
        let ids = self.triangles[t];
        let v = ids.map(|i| self.vertices[i as usize]);
        let n = (v[1] - v[0]).cross(&(v[2] - v[0]));
        if n.x == 0.0 {
            return 0; // edge-on in projection: no area for the ray to pass through
        }
        let s = n.x.signum();
        for k in 0..3 {
            let (i, j) = (k, (k + 1) % 3);
            let side = edge_side(ids[i], v[i], ids[j], v[j], p);
            if side != s {
                return 0;
            }
        }
        // The ray meets the triangle's plane at x_hit.
        let x_hit = v[0].x - (n.y * (p.y - v[0].y) + n.z * (p.z - v[0].z)) / n.x;
        if x_hit > p.x {
            s as i32
        } else {
            0
        }
    }

    /// Whether `p` is inside the solid (non-zero winding number).
    pub fn contains(&self, p: &Point3) -> bool {
        self.winding_number(p) != 0
    }

    /// The nearest point of the mesh to `p`.
    pub fn closest_point(&self, p: &Point3) -> ClosestPoint {
        let pc = Point3::new(
            p.x.clamp(self.origin.x, self.origin.x + self.cell * self.cells[0] as f64),
            p.y.clamp(self.origin.y, self.origin.y + self.cell * self.cells[1] as f64),
            p.z.clamp(self.origin.z, self.origin.z + self.cell * self.cells[2] as f64),
        );
        let d_out2 = (p - pc).norm_squared();
        let start = [0, 1, 2].map(|a| self.cell_coord(&pc, a));
        let mut best = ClosestPoint { point: *p, distance: f64::INFINITY, triangle: usize::MAX };
        let max_ring = *self.cells.iter().max().expect("three axes");
        for r in 0..=max_ring {
            let lo = start.map(|s| s.saturating_sub(r));
            let hi = [0, 1, 2].map(|a| (start[a] + r).min(self.cells[a] - 1));
            for z in lo[2]..=hi[2] {
                for y in lo[1]..=hi[1] {
                    for x in lo[0]..=hi[0] {
                        let cheb = [x.abs_diff(start[0]), y.abs_diff(start[1]), z.abs_diff(start[2])]
                            .into_iter()
                            .max()
                            .expect("three axes");
                        if cheb != r {
                            continue; // visited in an earlier ring
                        }
                        for &t in self.cell_triangles(self.cell_index([x, y, z])) {
                            let [a, b, c] = self.triangles[t as usize].map(|i| self.vertices[i as usize]);
                            let q = closest_point_on_triangle(p, &a, &b, &c);
                            let d = (q - p).norm();
                            if d < best.distance {
                                best = ClosestPoint { point: q, distance: d, triangle: t as usize };
                            }
                        }
                    }
                }
            }
            // Every cell beyond ring r is at least r·cell from the clamped point, and the
            // clamped point is the projection of p on the grid box.
            let bound = ((r as f64 * self.cell).powi(2) + d_out2).sqrt();
            if best.distance <= bound {
                break;
            }
        }
        best
    }

    /// Unsigned distance from `p` to the surface (µm).
    pub fn distance(&self, p: &Point3) -> f64 {
        self.closest_point(p).distance
    }

    /// Signed distance: negative inside the solid, positive outside (µm).
    pub fn signed_distance(&self, p: &Point3) -> f64 {
        let d = self.distance(p);
        if self.contains(p) {
            -d
        } else {
            d
        }
    }
}

/// Side (±1) of the perturbed point p + (0, ε, ε²) relative to the directed edge a → b
/// projected on the (y, z) plane: +1 left, −1 right. Evaluated with the vertices in index
/// order so that the two triangles sharing an edge get exactly opposite answers.
fn edge_side(ia: u32, a: Point3, ib: u32, b: Point3, p: &Point3) -> f64 {
    let (u, v, flip) = if ia < ib { (a, b, 1.0) } else { (b, a, -1.0) };
    let (dy, dz) = (v.y - u.y, v.z - u.z);
    let e = dy * (p.z - u.z) - dz * (p.y - u.y);
    let s = if e != 0.0 {
        e.signum()
    } else {
        // orient(u, v, p + δ) = e + dy·ε² − dz·ε: first non-zero term decides.
        if dz != 0.0 {
            -dz.signum()
        } else {
            dy.signum()
        }
    };
    s * flip
}

/// Closest point to `p` on triangle (a, b, c) (Ericson, *Real-Time Collision Detection*,
/// §5.1.5: Voronoi regions of vertices, edges, face).
pub fn closest_point_on_triangle(p: &Point3, a: &Point3, b: &Point3, c: &Point3) -> Point3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return a + ab * v;
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return a + ac * w;
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return b + (c - b) * w;
    }
    let denom = va + vb + vc;
    if denom == 0.0 {
        // Degenerate (zero-area) triangle: nearest of its three edges.
        let cands = [seg_closest(p, a, b), seg_closest(p, b, c), seg_closest(p, c, a)];
        return cands
            .into_iter()
            .min_by(|x, y| (x - p).norm_squared().total_cmp(&(y - p).norm_squared()))
            .expect("three candidates");
    }
    let v = vb / denom;
    let w = vc / denom;
    a + ab * v + ac * w
}

fn seg_closest(p: &Point3, a: &Point3, b: &Point3) -> Point3 {
    let ab = b - a;
    let l2 = ab.norm_squared();
    if l2 == 0.0 {
        return *a;
    }
    a + ab * ((p - a).dot(&ab) / l2).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_cube() -> TriMesh {
        let vertices = (0..8)
            .map(|i| Point3::new((i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64))
            .collect();
        let q = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let mut triangles = Vec::new();
        for f in q {
            triangles.push([f[0], f[1], f[2]]);
            triangles.push([f[0], f[2], f[3]]);
        }
        TriMesh { vertices, face_ids: vec![0; 12], triangles }
    }

    #[test]
    fn rays_through_edges_and_vertices_count_once() {
        let q = MeshQuery::new(&unit_cube()).unwrap();
        // The +x ray from these points passes exactly through the cube's face diagonals,
        // edges and vertices.
        for p in [[0.5, 0.5, 0.5], [-1.0, 0.5, 0.5], [0.25, 0.25, 0.25], [0.5, 0.0, 0.0], [-3.0, 1.0, 1.0], [0.5, 1.0, 0.5]] {
            let p = Point3::new(p[0], p[1], p[2]);
            let w = q.winding_number(&p);
            assert!(w == 0 || w == 1, "winding {w} at {p:?}");
        }
        assert_eq!(q.winding_number(&Point3::new(0.25, 0.25, 0.25)), 1);
        assert_eq!(q.winding_number(&Point3::new(0.5, 0.5, 0.5)), 1);
        assert_eq!(q.winding_number(&Point3::new(-1.0, 0.5, 0.5)), 0);
        assert_eq!(q.winding_number(&Point3::new(1.5, 0.5, 0.5)), 0);
    }

    #[test]
    fn empty_mesh_is_an_error() {
        assert!(MeshQuery::new(&TriMesh::default()).is_err());
    }
}
