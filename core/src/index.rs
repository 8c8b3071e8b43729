//! The model index: for any point, the nearest face of a [`Model`] on its **exact** surface,
//! within the face's trim — the correspondence search of registration and deviation.
//!
//! # Method
//! 1. A bounding-volume hierarchy (parry3d, f64 build) over the triangles of
//!    [`Model::mesh`] gives the nearest triangle, at mesh distance `d₀`.
//! 2. Every face with a triangle within `d₀ + 2τ + ε` is a candidate, where `τ` bounds the
//!    distance between the tessellation and the exact faces (below).
//! 3. Each candidate is projected exactly ([`Face::project`], outward normal). When the
//!    foot point's (u, v) lies outside the face's trim, the nearest point of the trim
//!    *boundary* is taken instead, found in 3-D: exactly for planes, whose parameter
//!    plane is isometric to the surface (the 3-D distance is `√(d_n² + d_uv²)`), and for
//!    other surfaces by a sampled search along each trim curve mapped through the
//!    surface, refined by a safeguarded Newton iteration to machine precision. Such a
//!    correspondence has `on_boundary = true` and is signed by the side of the face's
//!    outward normal the point lies on.
//! 4. The candidate with the smallest |distance| wins. Ties (within rounding, 2·10⁻¹³ of
//!    the model's extent — a point beyond an edge is equally far from both faces' common
//!    boundary) go to the face whose normal is best aligned with the point's offset: an
//!    interior foot point first, then the boundary foot with the largest |cos| between
//!    offset and normal, whose sign is right even at edges sharper than 90°.
//!
//! # Why the candidate set is complete
//! Let `τ` bound the two-sided (Hausdorff) distance between each face and its own
//! triangles: every point of a triangle lies within `τ` of its face, and every point of
//! the face within `τ` of one of its triangles. The tessellation is made to the model's
//! chordal tolerance, so `τ` is that tolerance; the index also *measures* the deviation of
//! every triangle's corners, edge midpoints and centroid from its face's surface and takes
//! `τ` as the larger of the two (this covers imported models without a recorded
//! tolerance and the vertical sliver triangles of stepped tangent joints). Let `F*` be the
//! nearest face, at exact distance `D*`, and let the nearest triangle (face `G`) be at
//! `d₀`. Its nearest point lies within `τ` of `G`, so `D* ≤ d₀ + τ`; some point of `F*`'s
//! triangles lies within `τ` of `F*`'s nearest point, so one of them is within
//! `D* + τ ≤ d₀ + 2τ`. Hence `F*` is among the candidates. While the search runs, a
//! best-so-far distance `B` shrinks the radius further to `B + τ`: a face can only beat
//! `B` if one of its triangles lies within `B + τ`. `ε` absorbs rounding. The search
//! records up to 32 candidate faces; a point with more (near the axis of a finely split
//! cylinder) is answered by a second, exhaustive traversal of the radius instead.
//!
//! The exactness of step 3 rests on the foot point being the only interior minimum of the
//! distance over the trimmed face. That holds for planes, cylinders, cones and spheres
//! (their distance functions have one interior local minimum, the global foot point) and
//! for tori (the other critical points are saddles and a maximum); a strongly curved NURBS
//! face could in principle have a second interior minimum that this misses.
//!
//! # Speed
//! A query is one best-first BVH search that returns the nearest triangle and records the
//! faces of all triangles within the candidate radius (node boxes are opened while they
//! are within `d_best + 2τ + ε`), started with an upper bound on `d₀` — the distance to
//! the triangle a coarse grid names for the point's cell — so that the far siblings of
//! the first descent are never opened; then a few exact projections and trim tests.
//! Trims with many curves — a gear's top and bottom faces carry thousands — are tested
//! through a uniform grid of curve buckets whose cells store the winding number at a
//! reference point, so containment and the nearest boundary point cost a handful of
//! curve tests. Queries allocate nothing. On the LIGA gear (1844 faces, 9088 triangles)
//! a query near the surface costs about 0.45 µs of one core.
use crate::error::CoreError;
use crate::face::{Face, Trim, TrimCurve};
use crate::model::Model;
use crate::register::{ClosestFace, Correspondence};
use crate::surface::{Surface, SurfaceKind};
use crate::{Point3, Vector3};
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::Vector as PVec;
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy, BvhNode, TraversalAction};
use rayon::prelude::*;
use std::cell::RefCell;
use std::f64::consts::{FRAC_PI_2, PI};

/// Trims with more curves than this get a bucket grid.
const GRID_MIN_CURVES: usize = 16;
/// Faces remembered per query to skip re-projecting a face met through another triangle.
const SEEN_FACES: usize = 32;

/// A spatial index of a model for nearest-face queries on the exact surfaces.
///
/// It owns a copy of the faces and its own BVH, so it is `Send + Sync` and outlives the
/// model it was built from.
///
/// # Example
/// ```
/// use mesometry_core::index::ModelIndex;
/// use mesometry_core::register::ClosestFace;
/// use mesometry_core::{Face, Model, Plane, Point3, Trim, TriMesh, Vector3};
/// // One 10 × 10 µm square face in z = 0, its outward normal +z.
/// let plane = Plane::try_new(Point3::origin(), Vector3::z()).unwrap();
/// let mesh = TriMesh {
///     vertices: vec![Point3::new(0., 0., 0.), Point3::new(10., 0., 0.), Point3::new(10., 10., 0.), Point3::new(0., 10., 0.)],
///     triangles: vec![[0, 1, 2], [0, 2, 3]],
///     face_ids: vec![0, 0],
/// };
/// let face = Face::new(plane, false, Trim::Rect { u: [0., 10.], v: [0., 10.] }, None);
/// let model = Model { name: "square".into(), units: Default::default(), faces: vec![face],
///                     features: vec![], mesh, chordal_tolerance: 0.0, analyses: vec![] };
/// let index = ModelIndex::new(&model).unwrap();
/// // Above the face: the foot point is straight below.
/// let c = index.closest(&Point3::new(3.0, 4.0, 2.0), f64::INFINITY).unwrap();
/// assert!((c.signed_distance - 2.0).abs() < 1e-12 && !c.on_boundary);
/// // Beyond the edge x = 10: the foot point moves to the edge; 3-4-5 triangle.
/// let c = index.closest(&Point3::new(13.0, 5.0, 4.0), f64::INFINITY).unwrap();
/// assert!((c.signed_distance - 5.0).abs() < 1e-12 && c.on_boundary);
/// assert!((c.foot_point - Point3::new(10.0, 5.0, 0.0)).norm() < 1e-12);
/// ```
pub struct ModelIndex {
    faces: Vec<Face>,
    trims: Vec<TrimIndex>,
    triangles: Vec<Tri>,
    bvh: Bvh,
    /// Bound τ on the distance between the tessellation and the exact faces (µm).
    tolerance: f64,
    /// Rounding allowance ε (µm).
    epsilon: f64,
    /// Distances closer than this are ties, decided by normal alignment (µm).
    tie: f64,
    /// A coarse grid naming, per cell, the triangle nearest to its centre.
    hints: HintGrid,
}

impl std::fmt::Debug for ModelIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelIndex")
            .field("faces", &self.faces.len())
            .field("bvh_leaves", &self.triangles.len())
            .field("tolerance", &self.tolerance)
            .field("epsilon", &self.epsilon)
            .finish()
    }
}

/// A triangle of the tessellation, stored for fast point distances.
#[derive(Debug, Clone, Copy)]
struct Tri {
    a: Vector3,
    ab: Vector3,
    ac: Vector3,
    face: u32,
}

impl Tri {
    /// Squared distance from `p` to the triangle (Ericson, *Real-Time Collision
    /// Detection*, §5.1.5: the Voronoi region of the nearest feature).
    #[inline]
    fn distance_squared(&self, p: &Vector3) -> f64 {
        let ap = p - self.a;
        let (ab, ac) = (&self.ab, &self.ac);
        let d1 = ab.dot(&ap);
        let d2 = ac.dot(&ap);
        if d1 <= 0.0 && d2 <= 0.0 {
            return ap.norm_squared();
        }
        let bp = ap - ab;
        let d3 = ab.dot(&bp);
        let d4 = ac.dot(&bp);
        if d3 >= 0.0 && d4 <= d3 {
            return bp.norm_squared();
        }
        let vc = d1 * d4 - d3 * d2;
        if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            let v = d1 / (d1 - d3);
            return (ap - ab * v).norm_squared();
        }
        let cp = ap - ac;
        let d5 = ab.dot(&cp);
        let d6 = ac.dot(&cp);
        if d6 >= 0.0 && d5 <= d6 {
            return cp.norm_squared();
        }
        let vb = d5 * d2 - d1 * d6;
        if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            let w = d2 / (d2 - d6);
            return (ap - ac * w).norm_squared();
        }
        let va = d3 * d6 - d5 * d4;
        if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
            let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
            return (bp - (ac - ab) * w).norm_squared();
        }
        let denom = 1.0 / (va + vb + vc);
        let v = vb * denom;
        let w = vc * denom;
        (ap - ab * v - ac * w).norm_squared()
    }
}

/// Appends triangle `v` to `out`, bisected at its longest edge until the middle extent
/// of its bounding box is at most √`max_edge_sq` (at most 2²⁰ pieces per triangle).
fn push_pieces(out: &mut Vec<Tri>, v: [Vector3; 3], face: u32, max_edge_sq: f64, depth: u32) {
    let l = [(v[1] - v[0]).norm_squared(), (v[2] - v[1]).norm_squared(), (v[0] - v[2]).norm_squared()];
    let k = if l[0] >= l[1] && l[0] >= l[2] { 0 } else if l[1] >= l[2] { 1 } else { 2 };
    // The middle extent of the box: a strip along an axis (a wall as tall as the part,
    // a facet or two wide) has a slim box and stays whole.
    let ext = v[0].sup(&v[1]).sup(&v[2]) - v[0].inf(&v[1]).inf(&v[2]);
    let mut e = [ext.x, ext.y, ext.z];
    e.sort_unstable_by(f64::total_cmp);
    let split = e[1] * e[1] > max_edge_sq && depth < 20;
    if !split {
        out.push(Tri { a: v[0], ab: v[1] - v[0], ac: v[2] - v[0], face });
        return;
    }
    // Edge k runs from v[k] to v[k + 1]; the opposite vertex is v[k + 2].
    let (p, q, o) = (v[k], v[(k + 1) % 3], v[(k + 2) % 3]);
    let m = (p + q) * 0.5;
    push_pieces(out, [p, m, o], face, max_edge_sq, depth + 1);
    push_pieces(out, [m, q, o], face, max_edge_sq, depth + 1);
}

/// Squared distance from `p` to a BVH node's box.
#[inline]
fn node_distance_squared(node: &BvhNode, p: &Vector3) -> f64 {
    let (lo, hi) = (node.mins(), node.maxs());
    let dx = (lo.x - p.x).max(p.x - hi.x).max(0.0);
    let dy = (lo.y - p.y).max(p.y - hi.y).max(0.0);
    let dz = (lo.z - p.z).max(p.z - hi.z).max(0.0);
    dx * dx + dy * dy + dz * dz
}

/// A correspondence candidate with its tie-break key.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    corr: Correspondence,
    /// |cos| between the point's offset from the foot point and the normal there; 1 for
    /// an interior foot point, whose offset is along the normal.
    alignment: f64,
}

impl Candidate {
    fn invalid(face: u32) -> Candidate {
        let nan = f64::NAN;
        Candidate {
            corr: Correspondence {
                face,
                foot_point: Point3::new(nan, nan, nan),
                normal: Vector3::new(nan, nan, nan),
                signed_distance: nan,
                uv: [nan, nan],
                on_boundary: false,
            },
            alignment: 0.0,
        }
    }

    fn distance(&self) -> f64 {
        self.corr.signed_distance.abs()
    }

    /// Whether `self` is a better correspondence than `other`; NaN distances lose.
    fn beats(&self, other: &Candidate, tie: f64) -> bool {
        let (a, b) = (self.distance(), other.distance());
        if a.is_nan() {
            return false;
        }
        if b.is_nan() {
            return true;
        }
        if (a - b).abs() <= tie && (self.alignment - other.alignment).abs() > 1e-12 {
            return self.alignment > other.alignment;
        }
        a < b
    }
}

impl ModelIndex {
    /// Builds the index of `model`: validates it, copies its faces, builds the BVH over
    /// its tessellation, prepares the trims, and measures the tessellation's deviation
    /// from the exact faces (see the module documentation).
    ///
    /// Errors when the model is inconsistent ([`Model::validate`]) or has no faces or no
    /// triangles.
    pub fn new(model: &Model) -> Result<ModelIndex, CoreError> {
        model.validate()?;
        if model.faces.is_empty() || model.mesh.triangles.is_empty() {
            return Err(CoreError::InconsistentModel(format!(
                "a model index needs faces and a tessellation; '{}' has {} faces and {} triangles",
                model.name,
                model.faces.len(),
                model.mesh.triangles.len()
            )));
        }
        let mesh = &model.mesh;
        // A triangle much larger than the typical one (a cap fan's sliver across the
        // whole part) has a box that overlaps many queries. The BVH therefore holds
        // pieces of such triangles, bisected at their longest edge until the middle
        // extent of their box is at most twice the side of a square of the mean triangle
        // area; strips along an axis (walls as tall as the part, a facet wide) stay
        // whole. Finer pieces were measured to be slower on the gear. Pieces cover their
        // triangle exactly, so distances are unchanged.
        let area = mesh.area();
        let target = mesh.triangles.len() as f64;
        let max_edge = 2.0 * (area / target).sqrt();
        let max_edge = if max_edge > 0.0 && max_edge.is_finite() { max_edge } else { f64::INFINITY };
        let mut triangles: Vec<Tri> = Vec::with_capacity(mesh.triangles.len() * 4);
        for t in 0..mesh.triangles.len() {
            let [a, b, c] = mesh.triangle(t);
            push_pieces(&mut triangles, [a.coords, b.coords, c.coords], mesh.face_ids[t], max_edge * max_edge, 0);
        }
        let aabbs: Vec<Aabb> = triangles
            .iter()
            .map(|t| {
                let (b, c) = (t.a + t.ab, t.a + t.ac);
                let lo = t.a.inf(&b).inf(&c);
                let hi = t.a.sup(&b).sup(&c);
                Aabb::new(PVec::new(lo.x, lo.y, lo.z), PVec::new(hi.x, hi.y, hi.z))
            })
            .collect();
        let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &aabbs);

        let extent = mesh
            .vertices
            .iter()
            .flat_map(|p| [p.x.abs(), p.y.abs(), p.z.abs()])
            .fold(1.0f64, f64::max);
        let epsilon = 1e-9 + 1e-12 * extent;
        // Rounding of a distance is a few ulps of the coordinates; ties are decided within
        // 10³ of that, well below the 1e-9 µm callers may rely on.
        let tie = 2e-13 * extent;
        // Measured deviation of each triangle from its face's surface at the corners, edge
        // midpoints and centroid — where chords and slivers stand furthest off.
        let measured = (0..mesh.triangles.len())
            .into_par_iter()
            .map(|t| {
                let [a, b, c] = mesh.triangle(t);
                let face = &model.faces[mesh.face_ids[t] as usize];
                let mid = |x: &Point3, y: &Point3| Point3::from((x.coords + y.coords) * 0.5);
                let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
                [a, b, c, mid(&a, &b), mid(&b, &c), mid(&c, &a), centroid]
                    .iter()
                    .map(|q| face.project(q).signed_distance.abs())
                    .fold(0.0f64, f64::max)
            })
            .reduce(|| 0.0, f64::max);
        let recorded = if model.chordal_tolerance.is_finite() { model.chordal_tolerance.max(0.0) } else { 0.0 };
        let tolerance = recorded.max(measured);

        let trims = model.faces.iter().map(TrimIndex::new).collect::<Result<Vec<_>, _>>()?;
        let hints = HintGrid::new(&bvh, &triangles, mesh);
        Ok(ModelIndex { faces: model.faces.clone(), trims, triangles, bvh, tolerance, epsilon, tie, hints })
    }

    /// The bound τ on the distance between the tessellation and the exact faces that the
    /// candidate search uses (µm): the larger of the model's chordal tolerance and the
    /// measured deviation.
    pub fn tessellation_tolerance(&self) -> f64 {
        self.tolerance
    }

    /// The faces the index answers for (a copy of the model's).
    pub fn faces(&self) -> &[Face] {
        &self.faces
    }

    /// Exact correspondence of `p` on face `f` (valid index), with the trim fallback.
    fn face_candidate(&self, f: u32, p: &Point3) -> Candidate {
        let face = &self.faces[f as usize];
        let trim = &self.trims[f as usize];
        let pr = face.project(p);
        if !(pr.signed_distance.is_finite() && pr.uv.iter().all(|x| x.is_finite())) {
            return Candidate::invalid(f);
        }
        let period = face.surface.u_period();
        if let Some(uv) = trim.locate(pr.uv, period) {
            return Candidate {
                corr: Correspondence {
                    face: f,
                    foot_point: pr.foot_point,
                    normal: pr.normal,
                    signed_distance: pr.signed_distance,
                    uv,
                    on_boundary: false,
                },
                alignment: 1.0,
            };
        }
        // The foot point is outside the trim: the nearest point is on the boundary.
        let (foot, uv, normal) = if face.surface.kind() == SurfaceKind::Plane {
            // Isometric parameter plane: the nearest boundary point in (u, v) is the
            // nearest one in 3-D, and the normal is the plane's.
            let uv = trim.nearest_boundary_isometric(pr.uv);
            (face.surface.point_at(uv[0], uv[1]), uv, pr.normal)
        } else {
            let (foot, uv) = trim.nearest_boundary_3d(face, p, period, face.surface.v_period());
            let n = match face.surface.normal_at(uv[0], uv[1]) {
                Some(n) if face.reversed => -n,
                Some(n) => n,
                None => pr.normal, // singular boundary point (a cone's apex)
            };
            (foot, uv, n)
        };
        if !foot.iter().all(|c| c.is_finite()) {
            return Candidate::invalid(f);
        }
        let offset = p - foot;
        let dist = offset.norm();
        let dot = offset.dot(&normal);
        Candidate {
            corr: Correspondence {
                face: f,
                foot_point: foot,
                normal,
                signed_distance: if dot >= 0.0 { dist } else { -dist },
                uv,
                on_boundary: true,
            },
            alignment: if dist > 0.0 { (dot.abs() / dist).min(1.0) } else { 1.0 },
        }
    }
}

impl ModelIndex {
    /// The candidate search by a second traversal, for the rare point with more than
    /// [`SEEN_FACES`] faces within d₀ + 2τ (far from a finely faceted region): every
    /// triangle within the shrinking radius min(d₀ + 2τ, B + τ) + ε has its face
    /// evaluated; a face met again after the memory of seen faces is full is simply
    /// evaluated again.
    fn closest_by_traversal(&self, p: &Point3, d0: f64) -> Candidate {
        let (tau, eps) = (self.tolerance, self.epsilon);
        let q = p.coords;
        let tris = &self.triangles;
        let mut best = Candidate::invalid(u32::MAX);
        let mut seen = [u32::MAX; SEEN_FACES];
        let mut n_seen = 0;
        let radius0 = d0 + 2.0 * tau + eps;
        let radius_of = |b: &Candidate| {
            let r = if b.distance().is_finite() { radius0.min(b.distance() + tau + eps) } else { radius0 };
            r * r
        };
        let mut r_sq = radius_of(&best);
        self.bvh.traverse(|node: &BvhNode| {
            if node_distance_squared(node, &q) > r_sq {
                return TraversalAction::Prune;
            }
            if let Some(leaf) = node.leaf_data() {
                let tri = &tris[leaf as usize];
                if seen[..n_seen].contains(&tri.face) || tri.distance_squared(&q) > r_sq {
                    return TraversalAction::Continue;
                }
                if n_seen < SEEN_FACES {
                    seen[n_seen] = tri.face;
                    n_seen += 1;
                }
                let c = self.face_candidate(tri.face, p);
                if c.beats(&best, self.tie) {
                    best = c;
                    r_sq = radius_of(&best);
                }
            }
            TraversalAction::Continue
        });
        best
    }
}

/// A uniform grid over the tessellation's bounds whose cells name the triangle nearest
/// to their centre: the distance from a query point to that triangle bounds the nearest
/// triangle distance from above, which lets the BVH search prune from its first step.
#[derive(Debug, Clone)]
struct HintGrid {
    lo: Vector3,
    cell: f64,
    n: [usize; 3],
    triangle: Vec<u32>,
}

impl HintGrid {
    /// About `HINT_CELLS` cubic cells over the bounds.
    fn new(bvh: &Bvh, tris: &[Tri], mesh: &crate::mesh::TriMesh) -> HintGrid {
        const HINT_CELLS: f64 = 32_768.0;
        let (lo, hi) = mesh.bounds().unwrap_or((Point3::origin(), Point3::origin()));
        let size = hi - lo;
        let volume = size.x.max(1e-12) * size.y.max(1e-12) * size.z.max(1e-12);
        let max_side = size.x.max(size.y).max(size.z).max(1e-12);
        // Cubic cells, but never fewer than a few along the longest side.
        let cell = (volume / HINT_CELLS).cbrt().min(max_side / 8.0).max(1e-9 * max_side.max(1.0));
        // Two cells of margin: points just outside the bounds (above a cap) get hints too.
        let lo = lo - Vector3::repeat(2.0 * cell);
        let n = [size.x, size.y, size.z].map(|s| ((s / cell).ceil() as usize + 4).clamp(1, 1024));
        let count = n[0] * n[1] * n[2];
        let triangle = (0..count)
            .into_par_iter()
            .map(|c| {
                let (i, j, k) = (c % n[0], (c / n[0]) % n[1], c / (n[0] * n[1]));
                let q = lo.coords + Vector3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * cell;
                bvh.find_best(
                    f64::INFINITY,
                    |node: &BvhNode, _| node_distance_squared(node, &q),
                    |leaf, _| Some(tris[leaf as usize].distance_squared(&q)),
                )
                .map_or(0, |(t, _)| t)
            })
            .collect();
        HintGrid { lo: lo.coords, cell, n, triangle }
    }

    /// The hint triangle of the cell holding `q`, `None` outside the grid.
    #[inline]
    fn hint(&self, q: &Vector3) -> Option<u32> {
        let r = (q - self.lo) / self.cell;
        let idx = |x: f64, n: usize| (x >= 0.0 && x < n as f64).then_some(x as usize);
        let (i, j, k) = (idx(r.x, self.n[0])?, idx(r.y, self.n[1])?, idx(r.z, self.n[2])?);
        self.triangle.get((k * self.n[1] + j) * self.n[0] + i).copied()
    }
}

/// Faces met by the nearest-triangle search, each with its nearest triangle distance.
#[derive(Debug, Clone, Copy)]
struct FoundFaces {
    faces: [(u32, f64); SEEN_FACES],
    n: usize,
    overflow: bool,
}

impl Default for FoundFaces {
    fn default() -> Self {
        FoundFaces { faces: [(0, 0.0); SEEN_FACES], n: 0, overflow: false }
    }
}

impl FoundFaces {
    #[inline]
    fn record(&mut self, face: u32, d: f64) {
        if let Some(e) = self.faces[..self.n].iter_mut().find(|e| e.0 == face) {
            e.1 = e.1.min(d);
        } else if self.n < SEEN_FACES {
            self.faces[self.n] = (face, d);
            self.n += 1;
        } else {
            self.overflow = true;
        }
    }
}

impl ClosestFace for ModelIndex {
    /// The nearest face to `p` on its exact surface within its trim, if within
    /// `max_distance` µm (`f64::INFINITY` for no limit). `None` also for a non-finite
    /// point or a NaN limit.
    fn closest(&self, p: &Point3, max_distance: f64) -> Option<Correspondence> {
        if !p.iter().all(|c| c.is_finite()) || max_distance.is_nan() {
            return None;
        }
        let max_distance = max_distance.max(0.0);
        let (tau, eps) = (self.tolerance, self.epsilon);
        let slack = 2.0 * tau + eps;
        let q = p.coords;
        let tris = &self.triangles;
        // One best-first search finds the nearest triangle (d₀) and, because node boxes
        // are scored `slack` nearer than they are, also visits every triangle within
        // d₀ + slack, whose faces it records. A face within max_distance has a triangle
        // within max_distance + τ, which bounds the search.
        let mut found = RefCell::new(FoundFaces::default());
        //
        // Costs are squared to spare a square root per node: a leaf at distance d costs
        // (d + slack)², a node box at distance b costs b², so a node is opened while
        // b < d_best + slack, and the best leaf is still the nearest triangle.
        //
        // The distance to the triangle the hint grid names for p's cell is an upper bound
        // of d₀: starting the search with it spares opening the far siblings of the first
        // descent.
        let mut limit = max_distance + tau + eps;
        if let Some(t) = self.hints.hint(&q) {
            limit = limit.min(tris[t as usize].distance_squared(&q).sqrt() + eps);
        }
        let limit = limit + slack;
        let (_, best_cost) = self.bvh.find_best(
            if limit.is_finite() { limit * limit } else { f64::INFINITY },
            |node: &BvhNode, _| node_distance_squared(node, &q),
            |leaf, best_cost| {
                let tri = &tris[leaf as usize];
                let d = tri.distance_squared(&q).sqrt();
                let cost = (d + slack) * (d + slack);
                // d < d_best + slack, with d_best as known now (it only shrinks).
                if d * d < best_cost {
                    found.borrow_mut().record(tri.face, d);
                }
                Some(cost)
            },
        )?;
        let d0 = best_cost.sqrt() - slack;
        let found = found.get_mut();
        let best = if found.overflow {
            self.closest_by_traversal(p, d0)
        } else {
            let cands = &mut found.faces[..found.n];
            cands.sort_unstable_by(|a, b| a.1.total_cmp(&b.1));
            let mut best: Option<Candidate> = None;
            for &(f, d) in cands.iter() {
                // A face can only beat the best so far if a triangle of it lies within
                // B + τ; and the nearest face has one within d₀ + 2τ.
                let r = match &best {
                    Some(b) if b.distance().is_finite() => (d0 + slack).min(b.distance() + tau + eps),
                    _ => d0 + slack,
                };
                if d > r {
                    break;
                }
                let c = self.face_candidate(f, p);
                if best.as_ref().is_none_or(|b| c.beats(b, self.tie)) {
                    best = Some(c);
                }
            }
            best?
        };
        (best.distance() <= max_distance).then_some(best.corr)
    }

    /// Projection of `p` onto face `face` — its exact surface, with the trim fallback. A
    /// face index out of range or a non-finite point gives a correspondence whose foot
    /// point, normal and distance are NaN (callers treat non-finite as missing).
    fn project_onto_face(&self, face: u32, p: &Point3) -> Correspondence {
        if face as usize >= self.faces.len() || !p.iter().all(|c| c.is_finite()) {
            return Candidate::invalid(face).corr;
        }
        self.face_candidate(face, p).corr
    }

    fn face_count(&self) -> usize {
        self.faces.len()
    }
}

/// A face's trim prepared for containment and nearest-boundary queries.
#[derive(Debug, Clone)]
pub(crate) enum TrimIndex {
    /// `u × v` rectangle; `full_u` when it spans a whole period of a periodic u (its u
    /// sides are then the seam, not boundary).
    Rect { u: [f64; 2], v: [f64; 2], full_u: bool },
    /// Loops with few curves: tested directly.
    Loops { trim: Trim, curves: Vec<TrimCurve> },
    /// Loops with many curves: tested through a bucket grid.
    Grid(Box<CurveGrid>),
}

impl TrimIndex {
    pub(crate) fn new(face: &Face) -> Result<TrimIndex, CoreError> {
        let period = face.surface.u_period();
        Ok(match &face.trim {
            Trim::Rect { u, v } => {
                if !u.iter().chain(v.iter()).all(|x| x.is_finite()) {
                    return Err(CoreError::InvalidTrim(format!("rectangular trim {u:?} × {v:?} is not finite")));
                }
                TrimIndex::Rect {
                    u: *u,
                    v: *v,
                    full_u: period.is_some_and(|per| u[1] - u[0] >= per * (1.0 - 1e-12)),
                }
            }
            Trim::Loops { loops } => {
                let curves: Vec<TrimCurve> = loops.iter().flat_map(|l| l.curves.iter().copied()).collect();
                if curves.len() > GRID_MIN_CURVES {
                    TrimIndex::Grid(Box::new(CurveGrid::new(curves)?))
                } else {
                    TrimIndex::Loops { trim: face.trim.clone(), curves }
                }
            }
        })
    }

    /// The period-shifted copy of `uv` that lies inside the trim, if any — the same
    /// shifts and the same membership rule as [`Trim::contains`].
    pub(crate) fn locate(&self, uv: [f64; 2], period: Option<f64>) -> Option<[f64; 2]> {
        let ks: &[f64] = if period.is_some() { &[0.0, -1.0, 1.0, -2.0, 2.0] } else { &[0.0] };
        let per = period.unwrap_or(0.0);
        ks.iter().map(|k| [uv[0] + k * per, uv[1]]).find(|q| match self {
            TrimIndex::Rect { u, v, .. } => q[0] >= u[0] && q[0] <= u[1] && q[1] >= v[0] && q[1] <= v[1],
            TrimIndex::Loops { trim, .. } => trim.contains(*q, None),
            TrimIndex::Grid(g) => g.winding(*q) != 0,
        })
    }

    /// Nearest boundary point in (u, v) of a non-periodic, isometric (plane) trim.
    fn nearest_boundary_isometric(&self, uv: [f64; 2]) -> [f64; 2] {
        match self {
            TrimIndex::Rect { u, v, .. } => Trim::Rect { u: *u, v: *v }.nearest_boundary(uv, None),
            TrimIndex::Loops { trim, .. } => trim.nearest_boundary(uv, None),
            TrimIndex::Grid(g) => g.nearest(uv),
        }
    }

    /// Nearest point of the trim boundary mapped through the surface, in 3-D, and its
    /// (u, v).
    fn nearest_boundary_3d(
        &self,
        face: &Face,
        p: &Point3,
        u_period: Option<f64>,
        v_period: Option<f64>,
    ) -> (Point3, [f64; 2]) {
        let mut best = (Point3::new(f64::NAN, f64::NAN, f64::NAN), [f64::NAN; 2], f64::INFINITY);
        let mut visit = |c: &TrimCurve| {
            let (x, uv, d2) = nearest_on_mapped_curve(face, c, p, u_period, v_period);
            if d2 < best.2 {
                best = (x, uv, d2);
            }
        };
        match self {
            TrimIndex::Rect { u, v, full_u } => {
                let line = |from: [f64; 2], to: [f64; 2]| TrimCurve::Line { from, to };
                visit(&line([u[0], v[0]], [u[1], v[0]]));
                visit(&line([u[1], v[1]], [u[0], v[1]]));
                if !full_u {
                    visit(&line([u[1], v[0]], [u[1], v[1]]));
                    visit(&line([u[0], v[1]], [u[0], v[0]]));
                }
            }
            TrimIndex::Loops { curves, .. } => curves.iter().for_each(&mut visit),
            TrimIndex::Grid(g) => g.curves.iter().for_each(&mut visit),
        }
        (best.0, best.1)
    }
}

/// (u, v), first and second derivative of a trim curve at fraction `t`.
#[inline]
fn curve_derivs(c: &TrimCurve, t: f64) -> ([f64; 2], [f64; 2], [f64; 2]) {
    match *c {
        TrimCurve::Line { from, to } => {
            let d = [to[0] - from[0], to[1] - from[1]];
            ([from[0] + t * d[0], from[1] + t * d[1]], d, [0.0, 0.0])
        }
        TrimCurve::Arc { center, radius, start_angle, sweep } => {
            let (s, co) = (start_angle + t * sweep).sin_cos();
            (
                [center[0] + radius * co, center[1] + radius * s],
                [-radius * sweep * s, radius * sweep * co],
                [-radius * sweep * sweep * co, -radius * sweep * sweep * s],
            )
        }
    }
}

/// Squared distance from `p` to the surface point at curve fraction `t`, with its first
/// and second derivatives in `t`, the point and its (u, v).
#[inline]
fn mapped_distance(face: &Face, c: &TrimCurve, p: &Point3, t: f64) -> (f64, f64, f64, Point3, [f64; 2]) {
    let (uv, d1, d2) = curve_derivs(c, t);
    let s = face.surface.eval(uv[0], uv[1]);
    let e = s.point - p;
    let ct = s.du * d1[0] + s.dv * d1[1];
    let ctt = s.duu * (d1[0] * d1[0]) + s.duv * (2.0 * d1[0] * d1[1]) + s.dvv * (d1[1] * d1[1]) + s.du * d2[0] + s.dv * d2[1];
    (e.norm_squared(), 2.0 * e.dot(&ct), 2.0 * (ct.norm_squared() + e.dot(&ctt)), s.point, uv)
}

/// Nearest point to `p` of a trim curve mapped through the face's surface: a sampled
/// search (dense enough in the angular parameters that the distance has one minimum per
/// sample interval) refined by Newton's method on the derivative, safeguarded by
/// bisection inside the bracketing interval. Returns the point, its (u, v) and the
/// squared distance.
fn nearest_on_mapped_curve(
    face: &Face,
    c: &TrimCurve,
    p: &Point3,
    u_period: Option<f64>,
    v_period: Option<f64>,
) -> (Point3, [f64; 2], f64) {
    // Angular span of the curve in the periodic parameters; π/8 per interval.
    let (s, e) = (c.start(), c.end());
    let mut span = 0.0;
    if u_period.is_some() {
        span += match *c {
            TrimCurve::Line { .. } => (e[0] - s[0]).abs(),
            TrimCurve::Arc { radius, sweep, .. } => radius * sweep.abs(),
        };
    }
    if v_period.is_some() {
        span += match *c {
            TrimCurve::Line { .. } => (e[1] - s[1]).abs(),
            TrimCurve::Arc { radius, sweep, .. } => radius * sweep.abs(),
        };
    }
    let base = if u_period.is_some() || v_period.is_some() { 4.0 } else { 16.0 };
    let intervals = (base + (span / (PI / 8.0)).ceil()).min(4096.0) as usize;
    let mut best_i = 0;
    let mut best_d2 = f64::INFINITY;
    for i in 0..=intervals {
        let t = i as f64 / intervals as f64;
        let (uv, _, _) = curve_derivs(c, t);
        let d2 = (face.surface.point_at(uv[0], uv[1]) - p).norm_squared();
        if d2 < best_d2 {
            (best_i, best_d2) = (i, d2);
        }
    }
    let step = 1.0 / intervals as f64;
    let mut lo = (best_i as f64 - 1.0).max(0.0) * step;
    let mut hi = ((best_i + 1) as f64 * step).min(1.0);
    let mut t = best_i as f64 * step;
    let start = mapped_distance(face, c, p, t);
    let mut best = (start.3, start.4, start.0);
    let mut last = best;
    for _ in 0..60 {
        let (d2, g1, g2, x, uv) = mapped_distance(face, c, p, t);
        last = (x, uv, d2);
        best = if d2 < best.2 { last } else { best };
        if g1 == 0.0 {
            break;
        }
        if g1 > 0.0 {
            hi = t;
        } else {
            lo = t;
        }
        let newton = if g2 > 0.0 { t - g1 / g2 } else { f64::NAN };
        let tn = if newton > lo && newton < hi { newton } else { 0.5 * (lo + hi) };
        if (tn - t).abs() <= 4.0 * f64::EPSILON * (1.0 + t.abs()) || hi - lo <= 4.0 * f64::EPSILON {
            let (d2, _, _, x, uv) = mapped_distance(face, c, p, tn);
            last = (x, uv, d2);
            best = if d2 < best.2 { last } else { best };
            break;
        }
        t = tn;
    }
    // Near the minimum d² is flat to rounding, so the smallest d² seen does not locate the
    // foot point; the converged iterate does. Keep it unless it is clearly worse.
    if last.2 <= best.2 * (1.0 + 1e-12) + f64::MIN_POSITIVE {
        last
    } else {
        best
    }
}

/// Axis-aligned bounds of a trim curve in (u, v).
fn curve_bounds(c: &TrimCurve) -> ([f64; 2], [f64; 2]) {
    let (s, e) = (c.start(), c.end());
    let mut lo = [s[0].min(e[0]), s[1].min(e[1])];
    let mut hi = [s[0].max(e[0]), s[1].max(e[1])];
    if let TrimCurve::Arc { center, radius, start_angle, sweep } = *c {
        // The axis extremes θ = kπ/2 that the arc passes.
        let (a0, a1) = if sweep >= 0.0 { (start_angle, start_angle + sweep) } else { (start_angle + sweep, start_angle) };
        let mut k = (a0 / FRAC_PI_2).ceil();
        while k * FRAC_PI_2 <= a1 && k <= (a0 / FRAC_PI_2).ceil() + 4.0 {
            let th = k * FRAC_PI_2;
            let (sn, cs) = th.sin_cos();
            let q = [center[0] + radius * cs, center[1] + radius * sn];
            lo = [lo[0].min(q[0]), lo[1].min(q[1])];
            hi = [hi[0].max(q[0]), hi[1].max(q[1])];
            k += 1.0;
        }
    }
    (lo, hi)
}

/// Calls `f(x, sign)` for each crossing of the curve with the line v = `y`: the same
/// arithmetic as [`Trim::contains`] (one implementation, `TrimCurve::crossings_at`), so a
/// winding number summed from these crossings equals its answer.
#[inline]
fn crossings_h(c: &TrimCurve, y: f64, f: impl FnMut(f64, i32)) {
    c.crossings_at(y, f)
}

/// Calls `f(y, sign)` for each crossing of the curve with the line u = `x`, half-open in
/// u: `sign` is +1 where the curve runs towards −u, so that summing the crossings above
/// a point gives its winding number (the +v ray test).
#[inline]
fn crossings_v(c: &TrimCurve, x: f64, mut f: impl FnMut(f64, i32)) {
    match *c {
        TrimCurve::Line { from: a, to: b } => {
            if (a[0] <= x) != (b[0] <= x) {
                let t = (x - a[0]) / (b[0] - a[0]);
                f(a[1] + t * (b[1] - a[1]), if b[0] < a[0] { 1 } else { -1 });
            }
        }
        TrimCurve::Arc { center, radius, start_angle, sweep } => {
            if !(x >= center[0] - radius && x < center[0] + radius) {
                return;
            }
            let end_angle = start_angle + sweep;
            let dir = sweep.signum();
            // Extremes in u at θ = kπ.
            let k0 = start_angle / PI;
            let mut k = if dir > 0.0 { k0.floor() + 1.0 } else { k0.ceil() - 1.0 };
            let mut a = (start_angle, c.start()[0]);
            for _ in 0..8 {
                let th = k * PI;
                let interior = if dir > 0.0 { th < end_angle } else { th > end_angle };
                let b = if interior {
                    let right = k.rem_euclid(2.0) == 0.0;
                    (th, if right { center[0] + radius } else { center[0] - radius })
                } else {
                    (end_angle, c.end()[0])
                };
                if (a.1 <= x) != (b.1 <= x) {
                    let side = (0.5 * (a.0 + b.0)).sin().signum();
                    let du = x - center[0];
                    f(center[1] + side * (radius * radius - du * du).max(0.0).sqrt(), if b.1 < a.1 { 1 } else { -1 });
                }
                if !interior {
                    break;
                }
                a = b;
                k += dir;
            }
        }
    }
}

/// Fractions of a cell at which its reference point sits: irrational, so that reference
/// points do not fall on the axis-aligned or symmetric geometry CAD trims are made of.
const REF_FRACTION: [f64; 2] = [0.414_213_562_373_095_1, 0.577_215_664_901_532_9];

/// A uniform grid of curve buckets over a trim in (u, v), with the winding number of
/// the trim at one reference point per cell.
///
/// Containment of q in cell c: the winding number at c's reference point r, plus the
/// signed crossings of the path r → (r.u, q.v) → q with the curves of the cell (the path
/// lies in the cell, so no other curve can cross it). The per-cell winding numbers are
/// built row by row from the right edge of the grid, where the +u ray leaves the trim,
/// stepping left with the crossings between neighbouring reference points — the same
/// +u ray test as [`Trim::contains`], evaluated incrementally.
#[derive(Debug, Clone)]
pub(crate) struct CurveGrid {
    curves: Vec<TrimCurve>,
    lo: [f64; 2],
    cell: [f64; 2],
    n: [usize; 2],
    /// CSR offsets into `items`, one per cell plus one; cell (i, j) is `j·n[0] + i`.
    start: Vec<u32>,
    items: Vec<u32>,
    winding: Vec<i32>,
}

impl CurveGrid {
    fn new(curves: Vec<TrimCurve>) -> Result<CurveGrid, CoreError> {
        let bounds: Vec<([f64; 2], [f64; 2])> = curves.iter().map(curve_bounds).collect();
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for (l, h) in &bounds {
            for k in 0..2 {
                lo[k] = lo[k].min(l[k]);
                hi[k] = hi[k].max(h[k]);
            }
        }
        if !lo.iter().chain(hi.iter()).all(|x| x.is_finite()) {
            return Err(CoreError::InvalidTrim("trim loops are not finite".into()));
        }
        let ext = lo.iter().chain(hi.iter()).map(|x| x.abs()).fold(1.0f64, f64::max);
        // Padding covers the rounding of cell indices and of arc crossing positions.
        let pad = 1e-9 * ext;
        for k in 0..2 {
            lo[k] -= pad;
            hi[k] += pad;
        }
        let size = [hi[0] - lo[0], hi[1] - lo[1]];
        // About eight cells per curve, shaped like the trim's bounding box.
        let target = (8 * curves.len()).clamp(64, 1 << 20) as f64;
        let nu = ((target * size[0] / size[1]).sqrt().ceil() as usize).clamp(1, 1024);
        let nv = ((target / nu as f64).ceil() as usize).clamp(1, 1024);
        let n = [nu, nv];
        let cell = [size[0] / nu as f64, size[1] / nv as f64];
        let cell_range = |l: [f64; 2], h: [f64; 2]| {
            let idx = |x: f64, k: usize| (((x - lo[k]) / cell[k]).floor().max(0.0) as usize).min(n[k] - 1);
            (idx(l[0] - pad, 0), idx(h[0] + pad, 0), idx(l[1] - pad, 1), idx(h[1] + pad, 1))
        };
        let mut count = vec![0u32; nu * nv + 1];
        for (l, h) in &bounds {
            let (i0, i1, j0, j1) = cell_range(*l, *h);
            for j in j0..=j1 {
                for i in i0..=i1 {
                    count[j * nu + i + 1] += 1;
                }
            }
        }
        for c in 1..count.len() {
            count[c] += count[c - 1];
        }
        let start = count;
        let mut fill = start.clone();
        let mut items = vec![0u32; start[nu * nv] as usize];
        for (ci, (l, h)) in bounds.iter().enumerate() {
            let (i0, i1, j0, j1) = cell_range(*l, *h);
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let c = j * nu + i;
                    items[fill[c] as usize] = ci as u32;
                    fill[c] += 1;
                }
            }
        }
        let mut grid = CurveGrid { curves, lo, cell, n, start, items, winding: vec![0; nu * nv] };
        for j in 0..nv {
            let y = grid.ref_point(0, j)[1];
            // Crossings to the right of the last reference point lie in the last cell.
            let last = grid.ref_point(nu - 1, j)[0];
            let mut w = 0;
            for &ci in grid.cell_items(nu - 1, j) {
                crossings_h(&grid.curves[ci as usize], y, |x, s| {
                    if x > last {
                        w += s;
                    }
                });
            }
            grid.winding[j * nu + nu - 1] = w;
            for i in (0..nu - 1).rev() {
                // W(rᵢ) − W(rᵢ₊₁) = Σ s over crossings with rᵢ.u < x ≤ rᵢ₊₁.u; those left
                // of the cell border lie in cell i, the others in cell i + 1.
                let (ra, rb) = (grid.ref_point(i, j)[0], grid.ref_point(i + 1, j)[0]);
                let border = grid.lo[0] + (i + 1) as f64 * grid.cell[0];
                for &ci in grid.cell_items(i, j) {
                    crossings_h(&grid.curves[ci as usize], y, |x, s| {
                        if x > ra && x <= border {
                            w += s;
                        }
                    });
                }
                for &ci in grid.cell_items(i + 1, j) {
                    crossings_h(&grid.curves[ci as usize], y, |x, s| {
                        if x > border && x <= rb {
                            w += s;
                        }
                    });
                }
                grid.winding[j * nu + i] = w;
            }
        }
        Ok(grid)
    }

    #[inline]
    fn ref_point(&self, i: usize, j: usize) -> [f64; 2] {
        [
            self.lo[0] + (i as f64 + REF_FRACTION[0]) * self.cell[0],
            self.lo[1] + (j as f64 + REF_FRACTION[1]) * self.cell[1],
        ]
    }

    #[inline]
    fn cell_items(&self, i: usize, j: usize) -> &[u32] {
        let c = j * self.n[0] + i;
        &self.items[self.start[c] as usize..self.start[c + 1] as usize]
    }

    #[inline]
    fn cell_of(&self, q: [f64; 2]) -> (usize, usize) {
        let idx = |k: usize| (((q[k] - self.lo[k]) / self.cell[k]).floor().max(0.0) as usize).min(self.n[k] - 1);
        (idx(0), idx(1))
    }

    /// Winding number of the trim around `q`.
    fn winding(&self, q: [f64; 2]) -> i32 {
        let hi = [self.lo[0] + self.n[0] as f64 * self.cell[0], self.lo[1] + self.n[1] as f64 * self.cell[1]];
        if !(q[0] >= self.lo[0] && q[0] <= hi[0] && q[1] >= self.lo[1] && q[1] <= hi[1]) {
            return 0; // outside the bounds of every curve (or NaN)
        }
        let (i, j) = self.cell_of(q);
        let r = self.ref_point(i, j);
        let mut w = self.winding[j * self.n[0] + i];
        for &ci in self.cell_items(i, j) {
            let c = &self.curves[ci as usize];
            // r → m = (r.u, q.v), by the +v ray: W(m) − W(r) = Σ s([y > q.v] − [y > r.v]).
            crossings_v(c, r[0], |y, s| w += s * ((y > q[1]) as i32 - (y > r[1]) as i32));
            // m → q, by the +u ray: W(q) − W(m) = Σ s([x > q.u] − [x > r.u]).
            crossings_h(c, q[1], |x, s| w += s * ((x > q[0]) as i32 - (x > r[0]) as i32));
        }
        w
    }

    /// Nearest point of the curves to `q` in (u, v): cells visited in rings of growing
    /// Chebyshev distance until the ring cannot hold anything nearer.
    fn nearest(&self, q: [f64; 2]) -> [f64; 2] {
        let (ci, cj) = self.cell_of(q);
        let min_cell = self.cell[0].min(self.cell[1]);
        let mut best = ([f64::NAN; 2], f64::INFINITY);
        let max_ring = self.n[0].max(self.n[1]);
        for ring in 0..=max_ring {
            if ring >= 1 {
                let lb = (ring - 1) as f64 * min_cell;
                if lb * lb > best.1 {
                    break;
                }
            }
            let (i0, i1) = (ci as isize - ring as isize, ci as isize + ring as isize);
            let (j0, j1) = (cj as isize - ring as isize, cj as isize + ring as isize);
            let mut visit = |i: isize, j: isize| {
                if i < 0 || j < 0 || i >= self.n[0] as isize || j >= self.n[1] as isize {
                    return;
                }
                let (i, j) = (i as usize, j as usize);
                let cl = [self.lo[0] + i as f64 * self.cell[0], self.lo[1] + j as f64 * self.cell[1]];
                let du = (cl[0] - q[0]).max(q[0] - cl[0] - self.cell[0]).max(0.0);
                let dv = (cl[1] - q[1]).max(q[1] - cl[1] - self.cell[1]).max(0.0);
                if du * du + dv * dv > best.1 {
                    return;
                }
                for &k in self.cell_items(i, j) {
                    let (pt, d2) = self.curves[k as usize].nearest(q);
                    if d2 < best.1 {
                        best = (pt, d2);
                    }
                }
            };
            if ring == 0 {
                visit(i0, j0);
                continue;
            }
            for i in i0..=i1 {
                visit(i, j0);
                visit(i, j1);
            }
            for j in j0 + 1..j1 {
                visit(i0, j);
                visit(i1, j);
            }
        }
        best.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::face::TrimLoop;
    use rand::{Rng, SeedableRng};
    use std::f64::consts::TAU;

    /// A many-curve trim: a rounded rectangle whose straight sides are split into many
    /// pieces, a clockwise polygonal hole and a clockwise circular hole of two arcs.
    fn busy_trim() -> Trim {
        let (w, h, rc) = (40.0, 20.0, 5.0);
        let mut curves = Vec::new();
        let split = |curves: &mut Vec<TrimCurve>, a: [f64; 2], b: [f64; 2], m: usize| {
            for k in 0..m {
                let (t0, t1) = (k as f64 / m as f64, (k + 1) as f64 / m as f64);
                let p = |t: f64| [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                curves.push(TrimCurve::Line { from: if k == 0 { a } else { p(t0) }, to: if k + 1 == m { b } else { p(t1) } });
            }
        };
        let arc = |c: [f64; 2], a0: f64| TrimCurve::Arc { center: c, radius: rc, start_angle: a0, sweep: FRAC_PI_2 };
        let pt = |c: TrimCurve, t: f64| c.point_at(t);
        let a1 = arc([w - rc, rc], -FRAC_PI_2);
        let a2 = arc([w - rc, h - rc], 0.0);
        let a3 = arc([rc, h - rc], FRAC_PI_2);
        let a4 = arc([rc, rc], PI);
        split(&mut curves, pt(a4, 1.0), pt(a1, 0.0), 13);
        curves.push(a1);
        split(&mut curves, pt(a1, 1.0), pt(a2, 0.0), 7);
        curves.push(a2);
        split(&mut curves, pt(a2, 1.0), pt(a3, 0.0), 11);
        curves.push(a3);
        split(&mut curves, pt(a3, 1.0), pt(a4, 0.0), 5);
        curves.push(a4);
        let outer = TrimLoop::try_new(curves).unwrap();
        let hole = TrimLoop::polygon(&[[8.0, 6.0], [10.0, 14.0], [16.0, 12.0], [14.0, 6.0]]).unwrap();
        let disc = TrimLoop::try_new(vec![
            TrimCurve::Arc { center: [28.0, 10.0], radius: 4.0, start_angle: 0.3, sweep: -PI },
            TrimCurve::Arc { center: [28.0, 10.0], radius: 4.0, start_angle: 0.3 - PI, sweep: -PI },
        ])
        .unwrap();
        Trim::Loops { loops: vec![outer, hole, disc] }
    }

    #[test]
    fn grid_winding_and_nearest_match_the_direct_trim_tests() {
        let trim = busy_trim();
        let Trim::Loops { loops } = &trim else { unreachable!() };
        let curves: Vec<TrimCurve> = loops.iter().flat_map(|l| l.curves.iter().copied()).collect();
        assert!(curves.len() > GRID_MIN_CURVES);
        let grid = CurveGrid::new(curves).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut inside = 0;
        for k in 0..20_000 {
            // Random points, and points on the rows and columns of the curve ends.
            let mut q = [rng.random_range(-5.0..45.0), rng.random_range(-5.0..25.0)];
            if k % 4 == 0 {
                q[1] = [5.0, 15.0, 6.0, 12.0, 14.0, 10.0][k % 6];
            }
            if k % 4 == 1 {
                q[0] = [5.0, 35.0, 8.0, 10.0, 16.0, 28.0][k % 6];
            }
            let truth = trim.contains(q, None);
            inside += truth as usize;
            assert_eq!(grid.winding(q) != 0, truth, "q = {q:?}");
            // Nearest boundary: the same distance as the direct search (points may differ
            // only where two curves are equally near).
            let a = grid.nearest(q);
            let b = trim.nearest_boundary(q, None);
            let (da, db) = ((a[0] - q[0]).hypot(a[1] - q[1]), (b[0] - q[0]).hypot(b[1] - q[1]));
            // Both are closed-form nearest points of the same curves: rounding only.
            assert!((da - db).abs() < 1e-12, "q = {q:?}: grid {da} vs direct {db}");
        }
        assert!(inside > 5000 && inside < 15_000, "{inside}");
    }

    #[test]
    fn crossings_of_a_full_circle_give_winding_one_inside() {
        let c = TrimCurve::Arc { center: [1.0, 2.0], radius: 3.0, start_angle: 0.7, sweep: TAU };
        for (q, w) in [([1.0, 2.0], 1), ([3.5, 2.5], 1), ([5.0, 2.0], 0), ([1.0, -1.5], 0)] {
            let mut wh = 0;
            crossings_h(&c, q[1], |x, s| wh += s * (x > q[0]) as i32);
            let mut wv = 0;
            crossings_v(&c, q[0], |y, s| wv += s * (y > q[1]) as i32);
            assert_eq!((wh, wv), (w, w), "q = {q:?}");
        }
    }
}
