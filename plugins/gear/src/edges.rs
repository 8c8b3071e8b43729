//! Which scan points of a planar face (top, bottom) lie near the face's edges.
//!
//! An as-built part taller than drawn puts the upper end of every sidewall above the
//! nominal top; those wall points project onto the nominal top face just inside its edge
//! and are assigned to it (a 161 µm gear's walls give a third as many such points as the
//! top itself). A plane fit of the top would tilt and sink towards them, so points whose
//! lateral position lies within a margin of the face's boundary are left out of the plane
//! fits. The boundary is the face's tessellation boundary (within the chordal tolerance of
//! the trim), hashed on a grid so that the test is a few segment distances per point.
use mesometry_core::{Model, Point3, Vector3};
use std::collections::HashMap;

pub(crate) struct EdgeMask {
    origin: Point3,
    e1: Vector3,
    e2: Vector3,
    cell: f64,
    margin: f64,
    segments: Vec<[[f64; 2]; 2]>,
    grid: HashMap<(i64, i64), Vec<u32>>,
}

fn seg_dist2(p: [f64; 2], s: &[[f64; 2]; 2]) -> f64 {
    let (a, b) = (s[0], s[1]);
    let d = [b[0] - a[0], b[1] - a[1]];
    let l2 = d[0] * d[0] + d[1] * d[1];
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [a[0] + t * d[0] - p[0], a[1] + t * d[1] - p[1]];
    q[0] * q[0] + q[1] * q[1]
}

impl EdgeMask {
    /// The boundary of faces `faces` (their boundary edges from [`face_boundaries`]) seen
    /// along the axis through `origin` with in-plane basis e1, e2, with `margin` µm.
    pub fn new(
        model: &Model,
        boundaries: &[Vec<[u32; 2]>],
        faces: &[usize],
        origin: Point3,
        e1: Vector3,
        e2: Vector3,
        margin: f64,
    ) -> Self {
        let xy = |p: &Point3| {
            let d = p - origin;
            [d.dot(&e1), d.dot(&e2)]
        };
        let segments: Vec<[[f64; 2]; 2]> = faces
            .iter()
            .flat_map(|&f| boundaries[f].iter())
            .map(|&[a, b]| {
                [
                    xy(&model.mesh.vertices[a as usize]),
                    xy(&model.mesh.vertices[b as usize]),
                ]
            })
            .collect();
        let cell = margin.max(1.0);
        let mut grid: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        for (i, s) in segments.iter().enumerate() {
            let lo = [s[0][0].min(s[1][0]) - margin, s[0][1].min(s[1][1]) - margin];
            let hi = [s[0][0].max(s[1][0]) + margin, s[0][1].max(s[1][1]) + margin];
            let (i0, j0) = ((lo[0] / cell).floor() as i64, (lo[1] / cell).floor() as i64);
            let (i1, j1) = ((hi[0] / cell).floor() as i64, (hi[1] / cell).floor() as i64);
            for ci in i0..=i1 {
                for cj in j0..=j1 {
                    grid.entry((ci, cj)).or_default().push(i as u32);
                }
            }
        }
        EdgeMask {
            origin,
            e1,
            e2,
            cell,
            margin,
            segments,
            grid,
        }
    }

    /// Whether the point lies laterally within the margin of the boundary.
    pub fn near_edge(&self, p: &Point3) -> bool {
        let d = p - self.origin;
        let q = [d.dot(&self.e1), d.dot(&self.e2)];
        let key = (
            (q[0] / self.cell).floor() as i64,
            (q[1] / self.cell).floor() as i64,
        );
        let m2 = self.margin * self.margin;
        self.grid.get(&key).is_some_and(|v| {
            v.iter()
                .any(|&i| seg_dist2(q, &self.segments[i as usize]) < m2)
        })
    }
}

/// The boundary edges (vertex index pairs) of every face's tessellation: the mesh edges
/// whose two triangles belong to different faces (or that have one triangle only).
pub(crate) fn face_boundaries(model: &Model) -> Vec<Vec<[u32; 2]>> {
    let mesh = &model.mesh;
    let mut edges: Vec<(u64, u32)> = Vec::with_capacity(mesh.triangles.len() * 3);
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            edges.push((
                (u64::from(a.min(b)) << 32) | u64::from(a.max(b)),
                mesh.face_ids[t],
            ));
        }
    }
    edges.sort_unstable();
    let mut out = vec![Vec::new(); model.faces.len()];
    let mut i = 0;
    while i < edges.len() {
        let mut j = i + 1;
        while j < edges.len() && edges[j].0 == edges[i].0 {
            j += 1;
        }
        let group = &edges[i..j];
        let all_same = group.iter().all(|e| e.1 == group[0].1);
        if group.len() == 1 || !all_same {
            let key = group[0].0;
            let pair = [(key >> 32) as u32, (key & 0xffff_ffff) as u32];
            let mut faces: Vec<u32> = group.iter().map(|e| e.1).collect();
            faces.dedup();
            for f in faces {
                if let Some(v) = out.get_mut(f as usize) {
                    v.push(pair);
                }
            }
        }
        i = j;
    }
    out
}

/// Distance from a point to a segment in 3-D.
pub(crate) fn segment_distance(p: &Point3, a: &Point3, b: &Point3) -> f64 {
    let d = b - a;
    let l2 = d.norm_squared();
    let t = if l2 > 0.0 {
        ((p - a).dot(&d) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + d * t - p).norm()
}

/// The joint edges of a sidewall face: its boundary edges running more along `axis`
/// than across it (the vertical sides where it meets the neighbouring walls).
pub(crate) fn joint_edges(
    model: &Model,
    boundary: &[[u32; 2]],
    axis: &Vector3,
) -> Vec<[Point3; 2]> {
    boundary
        .iter()
        .map(|&[a, b]| {
            [
                model.mesh.vertices[a as usize],
                model.mesh.vertices[b as usize],
            ]
        })
        .filter(|[a, b]| {
            let d = b - a;
            d.dot(axis).abs() > 0.5 * d.norm()
        })
        .collect()
}
