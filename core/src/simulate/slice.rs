//! Plane ∩ mesh: the cross-section of a closed triangle mesh with a plane z = const, as
//! oriented segments and as closed polygon loops.
//!
//! A vertex counts as *above* the plane when z_v ≥ z and *below* when z_v < z (a half-open
//! rule). An edge crosses the plane exactly when its two ends are on different sides, and a
//! triangle is cut exactly when its three vertices are not all on one side; it then has a
//! lone vertex and the cut runs between the points on the lone vertex's two edges. Because
//! the classification is per vertex and each crossing point is computed from its edge
//! alone (vertices in index order, so both triangles sharing the edge get the same bits),
//! the segments of a closed mesh join into closed loops even when vertices lie exactly on
//! the plane. Segments are oriented so that the material is on their left seen from +z:
//! outer boundaries run counter-clockwise, holes clockwise.
use crate::error::CoreError;
use crate::mesh::TriMesh;
use std::collections::HashMap;

/// One oriented piece of a cross-section: from `a` to `b` in the plane, material on the left.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SliceSegment {
    /// Start point (x, y).
    pub a: [f64; 2],
    /// End point (x, y).
    pub b: [f64; 2],
    /// Mesh edge (lower vertex index, higher) the start point lies on.
    pub a_edge: (u32, u32),
    /// Mesh edge the end point lies on.
    pub b_edge: (u32, u32),
}

/// Point where edge (i, j) crosses z, computed with the vertices in index order.
#[inline]
pub(crate) fn edge_point(xy: &[[f64; 2]], z: &[f64], i: u32, j: u32, z0: f64) -> [f64; 2] {
    let (i, j) = if i < j { (i as usize, j as usize) } else { (j as usize, i as usize) };
    let t = (z0 - z[i]) / (z[j] - z[i]);
    [xy[i][0] + t * (xy[j][0] - xy[i][0]), xy[i][1] + t * (xy[j][1] - xy[i][1])]
}

#[inline]
fn key(i: u32, j: u32) -> (u32, u32) {
    if i < j {
        (i, j)
    } else {
        (j, i)
    }
}

/// Cuts triangle `tri` with the plane z = `z0`; `None` when it is not cut.
/// `xy` and `z` hold the vertex coordinates (the in-plane ones possibly pre-scaled).
#[inline]
pub(crate) fn cut_triangle(xy: &[[f64; 2]], z: &[f64], tri: [u32; 3], z0: f64) -> Option<SliceSegment> {
    let below = tri.map(|v| z[v as usize] < z0);
    let n_below = below.iter().filter(|&&b| b).count();
    if n_below == 0 || n_below == 3 {
        return None;
    }
    // The lone vertex is the one whose side differs from the other two.
    let lone_below = n_below == 1;
    let l = (0..3).find(|&k| below[k] == lone_below).expect("one vertex is alone");
    let (prev, cur, next) = (tri[(l + 2) % 3], tri[l], tri[(l + 1) % 3]);
    // Lone vertex above: the cut runs from edge (cur, next) to edge (prev, cur); below: reversed.
    let (e0, e1) = if lone_below { ((prev, cur), (cur, next)) } else { ((cur, next), (prev, cur)) };
    Some(SliceSegment {
        a: edge_point(xy, z, e0.0, e0.1, z0),
        b: edge_point(xy, z, e1.0, e1.1, z0),
        a_edge: key(e0.0, e0.1),
        b_edge: key(e1.0, e1.1),
    })
}

/// All oriented segments of the cross-section of `mesh` with the plane z = `z0` (µm).
///
/// # Example
/// ```
/// use mesometry_core::simulate::slice::{slice_mesh, loops_from_segments, loop_signed_area};
/// use mesometry_core::{Point3, TriMesh};
/// let mesh = TriMesh {
///     vertices: vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0), Point3::new(0.0, 0.0, 1.0)],
///     triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
///     face_ids: vec![0; 4],
/// };
/// let loops = loops_from_segments(&slice_mesh(&mesh, 0.5)).unwrap();
/// assert_eq!(loops.len(), 1);
/// // The section at z = ½ is the right triangle with legs ½: area ⅛, counter-clockwise.
/// assert!((loop_signed_area(&loops[0]) - 0.125).abs() < 1e-15);
/// ```
pub fn slice_mesh(mesh: &TriMesh, z0: f64) -> Vec<SliceSegment> {
    let xy: Vec<[f64; 2]> = mesh.vertices.iter().map(|p| [p.x, p.y]).collect();
    let z: Vec<f64> = mesh.vertices.iter().map(|p| p.z).collect();
    mesh.triangles.iter().filter_map(|&t| cut_triangle(&xy, &z, t, z0)).collect()
}

/// Joins segments into closed loops by the mesh edges their ends lie on. Errors when a
/// segment's end meets no other segment's start (the mesh is not closed).
pub fn loops_from_segments(segments: &[SliceSegment]) -> Result<Vec<Vec<[f64; 2]>>, CoreError> {
    let mut by_start: HashMap<(u32, u32), usize> = HashMap::with_capacity(segments.len());
    for (i, s) in segments.iter().enumerate() {
        if by_start.insert(s.a_edge, i).is_some() {
            return Err(CoreError::InconsistentModel(format!(
                "mesh edge {:?} starts two cross-section segments (non-manifold or misoriented mesh)",
                s.a_edge
            )));
        }
    }
    let mut used = vec![false; segments.len()];
    let mut loops = Vec::new();
    for first in 0..segments.len() {
        if used[first] {
            continue;
        }
        let mut ring = Vec::new();
        let mut cur = first;
        loop {
            used[cur] = true;
            ring.push(segments[cur].a);
            let next = *by_start.get(&segments[cur].b_edge).ok_or_else(|| {
                CoreError::InconsistentModel(format!(
                    "cross-section is open at mesh edge {:?} (mesh not closed)",
                    segments[cur].b_edge
                ))
            })?;
            if next == first {
                break;
            }
            if used[next] {
                return Err(CoreError::InconsistentModel("cross-section segments do not form simple loops".into()));
            }
            cur = next;
        }
        loops.push(ring);
    }
    Ok(loops)
}

/// Signed area of a closed polygon (shoelace; positive counter-clockwise).
pub fn loop_signed_area(ring: &[[f64; 2]]) -> f64 {
    let n = ring.len();
    if n < 3 {
        return 0.0;
    }
    // About the first vertex, to limit cancellation far from the origin.
    let o = ring[0];
    let mut s = 0.0;
    for k in 1..n - 1 {
        let (p, q) = (ring[k], ring[k + 1]);
        s += (p[0] - o[0]) * (q[1] - o[1]) - (q[0] - o[0]) * (p[1] - o[1]);
    }
    0.5 * s
}
