//! Triangle meshes with per-triangle face ids: the tessellation of a model.
use crate::error::CoreError;
use crate::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// An indexed triangle mesh. Triangles are counter-clockwise seen from outside the
/// material (right-hand normal points out); `face_ids[t]` is the model face triangle `t`
/// approximates.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TriMesh {
    /// Vertex positions (µm).
    pub vertices: Vec<Point3>,
    /// Vertex indices of each triangle.
    pub triangles: Vec<[u32; 3]>,
    /// Model face index of each triangle.
    pub face_ids: Vec<u32>,
}

/// Result of [`TriMesh::check_closed`]: how far a mesh is from a closed, consistently
/// oriented 2-manifold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClosednessReport {
    /// Undirected edges used by exactly one triangle.
    pub boundary_edges: usize,
    /// Undirected edges used by more than two triangles.
    pub non_manifold_edges: usize,
    /// Edges used twice in the same direction (inconsistent orientation).
    pub misoriented_edges: usize,
    /// Triangles with a repeated vertex index.
    pub degenerate_triangles: usize,
}

impl ClosednessReport {
    /// True when the mesh is closed and consistently oriented.
    pub fn is_closed_and_oriented(&self) -> bool {
        *self == ClosednessReport::default()
    }
}

impl TriMesh {
    /// Checks index ranges and finiteness; `n_faces` bounds the face ids.
    pub fn validate(&self, n_faces: usize) -> Result<(), CoreError> {
        if self.face_ids.len() != self.triangles.len() {
            return Err(CoreError::InconsistentModel(format!(
                "{} triangles but {} face ids",
                self.triangles.len(),
                self.face_ids.len()
            )));
        }
        let nv = self.vertices.len();
        if let Some(i) = self.vertices.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(CoreError::InconsistentModel(format!("vertex {i} is not finite")));
        }
        for (t, tri) in self.triangles.iter().enumerate() {
            if tri.iter().any(|&i| i as usize >= nv) {
                return Err(CoreError::InconsistentModel(format!(
                    "triangle {t} refers to a vertex beyond the {nv} vertices"
                )));
            }
            if self.face_ids[t] as usize >= n_faces {
                return Err(CoreError::InconsistentModel(format!(
                    "triangle {t} refers to face {} but there are {n_faces} faces",
                    self.face_ids[t]
                )));
            }
        }
        Ok(())
    }

    /// Corner positions of triangle `t`.
    #[inline]
    pub fn triangle(&self, t: usize) -> [Point3; 3] {
        let [a, b, c] = self.triangles[t];
        [self.vertices[a as usize], self.vertices[b as usize], self.vertices[c as usize]]
    }

    /// Un-normalised normal (twice the area, outward for a well-oriented mesh).
    #[inline]
    pub fn triangle_normal(&self, t: usize) -> Vector3 {
        let [a, b, c] = self.triangle(t);
        (b - a).cross(&(c - a))
    }

    /// Total area (µm²).
    pub fn area(&self) -> f64 {
        (0..self.triangles.len()).map(|t| 0.5 * self.triangle_normal(t).norm()).sum()
    }

    /// Enclosed volume by the divergence theorem (µm³); positive for a closed mesh
    /// oriented outward. Accumulated about the mesh centroid to limit cancellation.
    pub fn volume(&self) -> f64 {
        let c = self.centroid_of_vertices();
        self.triangles
            .iter()
            .map(|&[a, b, cc]| {
                let (a, b, cc) =
                    (self.vertices[a as usize] - c, self.vertices[b as usize] - c, self.vertices[cc as usize] - c);
                a.dot(&b.cross(&cc)) / 6.0
            })
            .sum()
    }

    fn centroid_of_vertices(&self) -> Point3 {
        if self.vertices.is_empty() {
            return Point3::origin();
        }
        let s = self.vertices.iter().fold(Vector3::zeros(), |s, p| s + p.coords);
        Point3::from(s / self.vertices.len() as f64)
    }

    /// Axis-aligned bounds `(min, max)`, `None` for an empty mesh.
    pub fn bounds(&self) -> Option<(Point3, Point3)> {
        bounds_of(&self.vertices)
    }

    /// Edge-use statistics; a closed, consistently oriented mesh has every undirected edge
    /// used exactly twice, once in each direction.
    pub fn check_closed(&self) -> ClosednessReport {
        // Sort the edge uses by undirected edge instead of hashing them: a STEP sphere's
        // 156k-triangle tessellation took 0.2 s through a SipHash map, 20 ms sorted.
        let mut r = ClosednessReport::default();
        let mut uses: Vec<(u64, bool)> = Vec::with_capacity(self.triangles.len() * 3);
        for tri in &self.triangles {
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
                r.degenerate_triangles += 1;
                continue;
            }
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let (lo, hi) = (a.min(b) as u64, a.max(b) as u64);
                uses.push(((lo << 32) | hi, a < b));
            }
        }
        uses.sort_unstable();
        let mut i = 0;
        while i < uses.len() {
            let key = uses[i].0;
            let (mut forward, mut backward) = (0u32, 0u32);
            while i < uses.len() && uses[i].0 == key {
                if uses[i].1 {
                    forward += 1;
                } else {
                    backward += 1;
                }
                i += 1;
            }
            match forward + backward {
                1 => r.boundary_edges += 1,
                2 if forward == 2 || backward == 2 => r.misoriented_edges += 1,
                2 => {}
                _ => r.non_manifold_edges += 1,
            }
        }
        r
    }

    /// Appends `other`, offsetting its face ids by `face_offset`.
    pub fn append(&mut self, other: &TriMesh, face_offset: u32) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles.extend(other.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
        self.face_ids.extend(other.face_ids.iter().map(|f| f + face_offset));
    }

    /// Merges vertices closer than `tolerance` (µm) and drops triangles that collapse.
    /// Builders that compute a shared vertex twice, from two faces' sides, call this to
    /// make the tessellation watertight.
    pub fn weld(&mut self, tolerance: f64) {
        let (kept, remap) = weld_points(&self.vertices, tolerance);
        self.vertices = kept;
        let mut tris = Vec::with_capacity(self.triangles.len());
        let mut fids = Vec::with_capacity(self.triangles.len());
        for (t, f) in self.triangles.iter().zip(&self.face_ids) {
            let t = [remap[t[0] as usize], remap[t[1] as usize], remap[t[2] as usize]];
            if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                tris.push(t);
                fids.push(*f);
            }
        }
        self.triangles = tris;
        self.face_ids = fids;
    }
}

/// Axis-aligned bounds of a point set, `None` when empty.
pub fn bounds_of(points: &[Point3]) -> Option<(Point3, Point3)> {
    let first = *points.first()?;
    Some(points.iter().fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))))
}

/// Grid weld of a point set: every point's representative index into the kept points,
/// the first point of each cluster of points closer than `tolerance` (µm) to it, in input
/// order. A uniform hash grid of cell `tolerance` makes it O(n).
pub fn weld_points(points: &[Point3], tolerance: f64) -> (Vec<Point3>, Vec<u32>) {
    let cell = tolerance.max(f64::MIN_POSITIVE);
    let key = |p: &Point3| [(p.x / cell).floor() as i64, (p.y / cell).floor() as i64, (p.z / cell).floor() as i64];
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    let mut remap = Vec::with_capacity(points.len());
    let mut kept: Vec<Point3> = Vec::with_capacity(points.len());
    for p in points {
        let k = key(p);
        let mut found = None;
        'search: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(list) = grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        for &j in list {
                            if (kept[j as usize] - p).norm() <= tolerance {
                                found = Some(j);
                                break 'search;
                            }
                        }
                    }
                }
            }
        }
        remap.push(match found {
            Some(j) => j,
            None => {
                let j = kept.len() as u32;
                kept.push(*p);
                grid.entry(k).or_default().push(j);
                j
            }
        });
    }
    (kept, remap)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube() -> TriMesh {
        let v = (0..8)
            .map(|i| Point3::new((i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64))
            .collect();
        // Outward-oriented cube, 12 triangles.
        let q = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let mut triangles = Vec::new();
        for f in q {
            triangles.push([f[0], f[1], f[2]]);
            triangles.push([f[0], f[2], f[3]]);
        }
        TriMesh { vertices: v, face_ids: vec![0; 12], triangles }
    }

    #[test]
    fn cube_is_closed_with_unit_volume() {
        let m = cube();
        assert!(m.check_closed().is_closed_and_oriented(), "{:?}", m.check_closed());
        assert!((m.volume() - 1.0).abs() < 1e-15);
        assert!((m.area() - 6.0).abs() < 1e-15);
    }

    #[test]
    fn flipped_triangle_is_detected() {
        let mut m = cube();
        m.triangles[0].swap(1, 2);
        let r = m.check_closed();
        assert_eq!(r.misoriented_edges, 3);
        let mut m = cube();
        m.triangles.pop();
        m.face_ids.pop();
        assert_eq!(m.check_closed().boundary_edges, 3);
    }

    #[test]
    fn weld_merges_duplicated_vertices() {
        let mut m = cube();
        // Duplicate every vertex per triangle, perturbed below the tolerance.
        let mut split = TriMesh::default();
        for (t, tri) in m.triangles.iter().enumerate() {
            let base = split.vertices.len() as u32;
            for (k, &i) in tri.iter().enumerate() {
                split.vertices.push(m.vertices[i as usize] + Vector3::repeat(1e-12 * k as f64));
            }
            split.triangles.push([base, base + 1, base + 2]);
            split.face_ids.push(m.face_ids[t]);
        }
        assert!(!split.check_closed().is_closed_and_oriented());
        split.weld(1e-9);
        assert_eq!(split.vertices.len(), 8);
        assert!(split.check_closed().is_closed_and_oriented());
        m.weld(1e-9);
        assert_eq!(m.triangles.len(), 12);
    }
}
