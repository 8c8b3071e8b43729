//! Extrusion of a 2-D mask [`Profile`] between two heights into a closed solid
//! [`Model`] whose faces are exact surfaces — how a LIGA part is drawn.
//!
//! # Faces
//! * a **Line** edge becomes a [`Plane`]; with a draft α the plane is tilted: its bottom
//!   segment lies on the edge's carrier line at `z_bottom`, its top segment on the carrier
//!   offset by `(z_top − z_bottom)·tan α` away from the material at `z_top` (both lie in
//!   the one plane, so the face is exact);
//! * an **Arc** edge becomes a [`Cylinder`], or with a draft a [`Cone`] whose signed
//!   half angle widens the top outline away from the material;
//! * a **Spline** edge becomes a ruled [`NurbsSurface`] of degree (p, 1) through the
//!   bottom and top copies of the curve (exact). Spline edges cannot be drafted and
//!   their neighbours must be undrafted at the joints ([`CadError::Unsupported`]),
//!   because the offset of a B-spline is not a B-spline;
//! * the **top** and **bottom** are [`Plane`] faces at `z_top` / `z_bottom` with
//!   `(u, v) = (x, y)`, trimmed by the top / bottom outline ([`Trim::Loops`] of
//!   [`TrimCurve::Line`] and [`TrimCurve::Arc`]; a spline edge is represented in a planar
//!   trim by the polyline of its tessellation, within the chordal tolerance of the curve).
//!
//! Every face's outward normal (after [`Face::reversed`]) points out of the material:
//! loops are classified by nesting (even depth = outer boundary, odd = hole) and
//! re-oriented so that the material lies on their left, which makes every sidewall's
//! natural normal (`S_u × S_v`) point outward except on arcs traversed clockwise (bores),
//! which are reversed.
//!
//! # Sidewall parameters and trims
//! Planes: `u` along the bottom segment from its start, `v` up the (tilted) wall, so the
//! trim is `Rect [0, L] × [0, h]` for a vertical wall whose top equals its bottom and a
//! quad [`Trim::Loops`] otherwise. Cylinders and cones: `u` = angle about the axis from
//! +x, the bottom range starting in `(−π, π]` and spanning the arc (so it may run past π;
//! [`Trim::contains`] tries the `u_period` shifts), `v` = height (cylinder) or generator
//! length (cone). NURBS: the curve's knot domain × `[0, h]`.
//!
//! The side edges of a sidewall trim, where two walls meet, are straight in parameter
//! space between exact points of the true intersection curve. Between two planes the
//! edge is one straight piece (exact); where a cone or cylinder takes part it is a
//! polyline of 8 pieces through the intersections of the offset carriers at 9 equally
//! spaced heights. A single straight (u, v) piece would be off the true plane–cone edge
//! by 7.2·10⁻⁴ µm for a 0.4° draft on an r = 100 µm bore with a keyway flat 80 µm from
//! the axis over 150 µm (growing with tan²α); the 8 pieces bring that to 1.1·10⁻⁵ µm
//! (measured by `drafted_joint_edge_follows_the_true_intersection` in
//! `cad/tests/extrude.rs`). The tessellation's joint edge is one straight segment,
//! within the chordal tolerance.
//!
//! # Top vertices
//! The top vertex of a joint is the intersection of the two offset carriers
//! (line–line, line–circle, circle–circle) nearest the original vertex; a tangent joint
//! with equal drafts uses the offset point directly.
//!
//! **Stepped tangent joints.** Where two walls are tangent at the bottom (a fillet
//! meeting a line or, internally, another circle; collinear lines) but have different
//! offsets d₀ ≠ d₁ (d = thickness·tan draft), each wall's top edge ends at its own
//! offset endpoint `p_i = v + d_i·n` (n the common outward normal at the joint vertex
//! v), so every wall's side edge is an exact generator of its own surface; the top
//! face's trim bridges `p₀ → p₁` with a short [`TrimCurve::Line`]; and the sidewall
//! ring of the tessellation is closed by the sliver triangle (v at the bottom, p₀, p₁ at
//! the top), assigned to the wall standing further out. The sliver is planar and
//! vertical, so the tessellation is that of the solid bounded by the two walls and
//! that vertical step, but the sliver is not on its face's surface: its vertex from the
//! other wall is `|d₁ − d₀|·cos α` off it, i.e. up to **thickness × |tan α₁ − tan α₂|**
//! (≈ 0.26 µm for 0.3° against 0.2° over 150 µm, the LIGA gear's window fillets against
//! its web ring in the paper's Table 4), and its area is `thickness·|d₁ − d₀|/2`. Each
//! such joint is listed in [`ExtrusionInfo::tangent_steps`] with its width and sliver
//! triangle.
//!
//! Why not the carriers' intersection: for one sign of d₁ − d₀ the offset carriers are
//! nested and do not meet at all. For the other they cross, but at two points
//! symmetric about the normal through v, ±√(2ρδ) along the tangent (δ = |d₁ − d₀|,
//! 1/ρ = |κ₀ − κ₁| the difference of the signed curvatures): 2.3 µm for a 10 µm fillet
//! and δ = 0.26 µm, i.e. a 13° shift of the fillet's top corner. The joint curve then
//! runs as √z: the sheared sidewall triangles next to the joint cut through the
//! fillet's cone (0.072 µm off it against a 0.05 µm chordal tolerance, measured on the
//! filleted quarter disk of `cad/tests/extrude.rs` before this rule), the 8-piece
//! trim polylines miss a √z curve by up to 0.09·√(2ρδ) ≈ 0.2 µm near the bottom, and
//! which of the two crossings is "nearest" is decided by rounding. The step keeps both
//! walls and their trims exact and the tessellation within tolerance for either sign,
//! at the cost of the documented sliver.
//!
//! Where the offset carriers of two walls meeting at an angle do not meet (very large
//! drafts on a shallow line–arc crossing, cusps) the midpoint of the two offset
//! endpoints is used: that vertex is *approximate* (off both walls by up to half the
//! difference of the offsets) and counted in [`ExtrusionInfo::approximate_joints`].
//!
//! # Tessellation
//! Each edge is discretised once into the same number of points at bottom and top: arcs
//! by sagitta ≤ tolerance at the larger of the two radii (with the angular shift of the
//! top joints included, so every sidewall triangle spans at most the allowed angle while
//! the shift is below ¾ of it), splines adaptively; lines by their end points. Sidewalls
//! are quad strips (plus the sliver triangle of each stepped tangent joint, whose top
//! ring vertex count exceeds the bottom's by one per step), top and bottom ear-clipped
//! with exactly those boundary vertices, so the mesh is closed and consistently
//! oriented by construction (and checked).
use crate::curve2d::{
    add, cross, dist, dot, right_normal, scale, sub, unit, wrap_angle, Carrier2d, Curve2d, SplineCurve2d, P2,
};
use crate::error::CadError;
use crate::profile::Profile;
use crate::tessellate::{
    arc_max_step, find_crossing, point_in_polygon, polygon_signed_area, spline_parameters, triangulate_with_holes,
};
use mesometry_core::{
    Cone, Cylinder, Face, Feature, FeatureId, Model, NurbsSurface, Placement, Plane, Point3, SurfaceGeometry, TriMesh,
    Trim, TrimCurve, TrimLoop, Units, Vector3,
};
use std::collections::HashMap;

/// Number of straight pieces (in parameter space) of a curved edge where two drafted
/// walls meet.
const JOINT_SAMPLES: usize = 8;

/// Options of [`extrude`].
#[derive(Debug, Clone, PartialEq)]
pub struct ExtrudeOptions {
    /// Height of the bottom face (µm), default 0.
    pub z_bottom: f64,
    /// Height of the top face (µm), default 150.
    pub z_top: f64,
    /// Maximum distance between the tessellation and the exact surfaces (µm), default 0.05.
    pub chordal_tolerance: f64,
    /// Model name, default `extrusion`.
    pub name: String,
    /// Feature name of the top face, default `top`.
    pub top_feature: Option<String>,
    /// Feature name of the bottom face, default `bottom`.
    pub bottom_feature: Option<String>,
}

impl Default for ExtrudeOptions {
    fn default() -> Self {
        ExtrudeOptions {
            z_bottom: 0.0,
            z_top: 150.0,
            chordal_tolerance: 0.05,
            name: "extrusion".into(),
            top_feature: Some("top".into()),
            bottom_feature: Some("bottom".into()),
        }
    }
}

/// Where things went in an extrusion, returned by [`extrude_with_info`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ExtrusionInfo {
    /// `edge_faces[l][e]`: index in [`Model::faces`] of the sidewall of edge `e` of loop
    /// `l` of the profile as given. Sidewalls are numbered in profile order, so this is
    /// the running edge index.
    pub edge_faces: Vec<Vec<usize>>,
    /// Index of the top face (after all sidewalls).
    pub top_face: usize,
    /// Index of the bottom face (last).
    pub bottom_face: usize,
    /// Per loop: `true` when it bounds a hole (odd nesting depth).
    pub is_hole: Vec<bool>,
    /// Per loop: `true` when it was traversed clockwise-around-material as given and was
    /// reversed to put the material on its left.
    pub reversed_loops: Vec<bool>,
    /// Number of top vertices where the offset carriers of two walls meeting at an angle
    /// did not meet and the midpoint fallback was used (approximate, see the module
    /// documentation). Tangent joints never use it: see [`ExtrusionInfo::tangent_steps`].
    pub approximate_joints: usize,
    /// The stepped tangent joints, in loop and joint order: walls tangent at the bottom
    /// with different drafts (either sign of the difference). Each wall ends at its own
    /// generator and a sliver triangle closes the step in the tessellation; the sliver
    /// is off the surface of the face it is assigned to by at most its
    /// [`TangentStep::width`] = thickness × |tan d₁ − tan d₂| (≈ 0.26 µm for 0.3° against
    /// 0.2° over 150 µm). See the module documentation.
    pub tangent_steps: Vec<TangentStep>,
}

/// A stepped tangent joint of an extrusion (see [`ExtrusionInfo::tangent_steps`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TangentStep {
    /// Index of the profile loop.
    pub loop_index: usize,
    /// Sidewall faces before and after the joint, along the loop with the material on
    /// its left.
    pub faces: [usize; 2],
    /// The face the sliver triangle is assigned to: the wall whose top edge stands
    /// further out of the material.
    pub sliver_face: usize,
    /// Width of the step in the top outline (µm): thickness × |tan d₁ − tan d₂|. It is
    /// also the largest distance of the sliver from the surface of `sliver_face`
    /// (exactly `width · cos(draft of sliver_face)`, at its top vertex that belongs to
    /// the other wall).
    pub width: f64,
    /// Index of the sliver triangle in [`TriMesh::triangles`].
    pub triangle: usize,
}

/// Extrudes `profile` from `opts.z_bottom` to `opts.z_top` into a closed solid model.
///
/// Faces: one sidewall per profile edge in profile order, then the top, then the bottom
/// face. Features: one per distinct edge feature name in order of first appearance, then
/// the top and bottom features (faces without a name get `None`).
///
/// Errors: [`CadError::InvalidProfile`] for no loops, open loops (gap above 1e-9 of the
/// profile extent), degenerate or non-finite segments, loops that cross or touch each
/// other or themselves; [`CadError::InvalidParameter`] for `z_top ≤ z_bottom`, a
/// non-positive tolerance, a draft outside ±60° or one that inverts a top edge;
/// [`CadError::Unsupported`] for drafts on or next to spline edges.
///
/// # Example
/// ```
/// use mesometry_cad::{extrude, ExtrudeOptions, Profile, ProfileEdge, ProfileLoop, ProfileSegment};
/// let sq = |a: [f64; 2], b: [f64; 2]| ProfileEdge::new(ProfileSegment::Line { from: a, to: b }, Some("side"));
/// let profile = Profile { loops: vec![ProfileLoop { edges: vec![
///     sq([0.0, 0.0], [100.0, 0.0]), sq([100.0, 0.0], [100.0, 100.0]),
///     sq([100.0, 100.0], [0.0, 100.0]), sq([0.0, 100.0], [0.0, 0.0]),
/// ] }] };
/// let model = extrude(&profile, &ExtrudeOptions::default()).unwrap();
/// assert_eq!(model.faces.len(), 6);
/// assert!((model.mesh.volume() - 100.0 * 100.0 * 150.0).abs() < 1e-6);
/// assert!(model.mesh.check_closed().is_closed_and_oriented());
/// ```
pub fn extrude(profile: &Profile, opts: &ExtrudeOptions) -> Result<Model, CadError> {
    extrude_with_info(profile, opts).map(|(m, _)| m)
}

/// An oriented edge: material on its left.
#[derive(Debug, Clone)]
struct Edge {
    curve: Curve2d,
    /// Offset of the top outline away from the material, `h·tan(draft)`.
    offset: f64,
    /// Face index (running index of the edge in the profile as given).
    face: usize,
}

/// The bottom/top discretisation and top geometry of an edge.
#[derive(Debug, Clone, Default)]
struct EdgeTess {
    bottom: Vec<P2>,
    top: Vec<P2>,
    /// For arcs: top radius, top start angle, top sweep.
    top_arc: Option<(f64, f64, f64)>,
    /// The wall edge at the start / end joint, bottom to top (x, y at equal height steps).
    start_side: Vec<P2>,
    end_side: Vec<P2>,
    /// At a stepped joint after this edge: the face that takes the sliver triangle (the
    /// top ring then keeps this edge's last top point, which differs from the next
    /// edge's first).
    end_sliver: Option<usize>,
}

/// [`extrude`], also returning where each profile edge went and which tangent joints
/// were stepped.
///
/// # Example
/// ```
/// use mesometry_cad::{extrude_with_info, ExtrudeOptions, Profile, ProfileEdge, ProfileLoop, ProfileSegment};
/// let e = |a: [f64; 2], b: [f64; 2], draft: f64| {
///     ProfileEdge::new(ProfileSegment::Line { from: a, to: b }, None).with_draft(draft)
/// };
/// // A square whose bottom side is two collinear edges drafted 0.3° and 0.2°.
/// let profile = Profile { loops: vec![ProfileLoop { edges: vec![
///     e([0.0, 0.0], [50.0, 0.0], 0.3), e([50.0, 0.0], [100.0, 0.0], 0.2),
///     e([100.0, 0.0], [100.0, 100.0], 0.0), e([100.0, 100.0], [0.0, 100.0], 0.0),
///     e([0.0, 100.0], [0.0, 0.0], 0.0),
/// ] }] };
/// let (model, info) = extrude_with_info(&profile, &ExtrudeOptions::default()).unwrap();
/// assert_eq!(info.tangent_steps.len(), 1);
/// let step = &info.tangent_steps[0];
/// assert_eq!((step.faces, step.sliver_face), ([0, 1], 0));
/// let width = 150.0 * (0.3f64.to_radians().tan() - 0.2f64.to_radians().tan());
/// assert!((step.width - width).abs() < 1e-12);
/// assert!(model.mesh.check_closed().is_closed_and_oriented());
/// ```
pub fn extrude_with_info(profile: &Profile, opts: &ExtrudeOptions) -> Result<(Model, ExtrusionInfo), CadError> {
    let (zb, zt, tol) = (opts.z_bottom, opts.z_top, opts.chordal_tolerance);
    if !(zb.is_finite() && zt.is_finite()) {
        return Err(CadError::InvalidParameter("extrusion heights must be finite".into()));
    }
    if zt <= zb {
        return Err(CadError::InvalidParameter(format!("z_top {zt} must be above z_bottom {zb}")));
    }
    if !(tol.is_finite() && tol > 0.0) {
        return Err(CadError::InvalidParameter(format!("chordal tolerance {tol} must be positive")));
    }
    let h = zt - zb;
    if profile.loops.is_empty() {
        return Err(CadError::InvalidProfile("the profile has no loops".into()));
    }

    // ---- Convert and check segments.
    let mut loops: Vec<Vec<Edge>> = Vec::with_capacity(profile.loops.len());
    let mut face_counter = 0usize;
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for (li, lp) in profile.loops.iter().enumerate() {
        if lp.edges.is_empty() {
            return Err(CadError::InvalidProfile(format!("loop {li} has no edges")));
        }
        let mut edges = Vec::with_capacity(lp.edges.len());
        for (ei, e) in lp.edges.iter().enumerate() {
            let curve = Curve2d::from_segment(&e.segment)
                .map_err(|err| CadError::InvalidProfile(format!("loop {li} edge {ei}: {err}")))?;
            if !(e.draft_deg.is_finite() && e.draft_deg.abs() <= 60.0) {
                return Err(CadError::InvalidParameter(format!(
                    "loop {li} edge {ei}: draft {}° is not within ±60°",
                    e.draft_deg
                )));
            }
            for p in bbox_points(&curve) {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            let offset = if e.draft_deg == 0.0 { 0.0 } else { h * e.draft_deg.to_radians().tan() };
            edges.push(Edge { curve, offset, face: face_counter });
            face_counter += 1;
        }
        loops.push(edges);
    }
    let extent = (hi[0] - lo[0]).hypot(hi[1] - lo[1]);
    if !(extent.is_finite() && extent > 0.0) {
        return Err(CadError::InvalidProfile("the profile has no extent".into()));
    }
    let close_tol = 1e-9 * extent;
    for (li, edges) in loops.iter().enumerate() {
        let n = edges.len();
        for (ei, e) in edges.iter().enumerate() {
            if e.curve.characteristic_length() <= close_tol || dist(e.curve.start(), e.curve.end()) <= close_tol && n > 1 {
                return Err(CadError::InvalidProfile(format!("loop {li} edge {ei} is degenerate (zero length)")));
            }
            let next = &edges[(ei + 1) % n];
            let gap = dist(e.curve.end(), next.curve.start());
            if gap > close_tol {
                return Err(CadError::InvalidProfile(format!(
                    "loop {li} is open: edge {ei} ends {gap} µm from the start of edge {}",
                    (ei + 1) % n
                )));
            }
            if matches!(e.curve, Curve2d::Spline(_)) {
                let prev = &edges[(ei + n - 1) % n];
                if e.offset != 0.0 || next.offset != 0.0 || prev.offset != 0.0 {
                    return Err(CadError::Unsupported(format!(
                        "loop {li} edge {ei}: a draft on or next to a spline edge (the offset of a B-spline is not a B-spline)"
                    )));
                }
            }
        }
    }

    // ---- Orientation and nesting, on a polyline of the bottom outline.
    let polys: Vec<Vec<P2>> = loops.iter().map(|l| coarse_polyline(l, tol)).collect();
    let eps = (1e-12 * extent).powi(2);
    if let Some((ra, sa, rb, sb)) = find_crossing(&polys, eps) {
        return Err(CadError::InvalidProfile(format!(
            "the profile crosses itself: segment {sa} of loop {ra}'s outline meets segment {sb} of loop {rb}'s"
        )));
    }
    let n_loops = loops.len();
    let mut depth = vec![0usize; n_loops];
    for i in 0..n_loops {
        let area = polygon_signed_area(&polys[i]);
        if area.abs() <= 1e-18 * extent * extent || polys[i].len() < 3 {
            return Err(CadError::InvalidProfile(format!("loop {i} encloses no area")));
        }
        depth[i] = (0..n_loops).filter(|&j| j != i && point_in_polygon(polys[i][0], &polys[j])).count();
    }
    let mut reversed_loops = vec![false; n_loops];
    for i in 0..n_loops {
        let ccw = polygon_signed_area(&polys[i]) > 0.0;
        let want_ccw = depth[i].is_multiple_of(2);
        if ccw != want_ccw {
            reversed_loops[i] = true;
            let edges = std::mem::take(&mut loops[i]);
            loops[i] = edges
                .into_iter()
                .rev()
                .map(|e| Edge { curve: e.curve.reversed(), ..e })
                .collect();
        }
    }
    // Parent of each hole: the containing loop one level up.
    let parent: Vec<Option<usize>> = (0..n_loops)
        .map(|i| {
            (depth[i] % 2 == 1)
                .then(|| {
                    (0..n_loops).find(|&j| j != i && depth[j] + 1 == depth[i] && point_in_polygon(polys[i][0], &polys[j]))
                })
                .flatten()
        })
        .collect();

    // ---- Joints: bottom vertex B_k between edge k and k+1, top vertex T_k.
    let mut approximate_joints = 0usize;
    let mut steps: Vec<TangentStep> = Vec::new();
    let mut tess: Vec<Vec<EdgeTess>> = Vec::with_capacity(n_loops);
    for (li, edges) in loops.iter().enumerate() {
        let n = edges.len();
        let bj: Vec<P2> = (0..n).map(|k| edges[(k + 1) % n].curve.start()).collect();
        // The carrier of edge k's wall at height fraction f (offset f·offset).
        let carrier = |k: usize, f: f64| -> Option<Carrier2d> {
            let e = &edges[k];
            match &e.curve {
                Curve2d::Line { .. } => {
                    let (a, b) = (bj[(k + n - 1) % n], bj[k]);
                    let t = unit(sub(b, a));
                    Some(Carrier2d::Line { point: add(a, scale(right_normal(t), f * e.offset)), direction: t })
                }
                Curve2d::Arc { center, radius, sweep, .. } => {
                    Some(Carrier2d::Circle { center: *center, radius: radius + f * e.offset * sweep.signum() })
                }
                Curve2d::Spline(_) => None,
            }
        };
        for (k, e) in edges.iter().enumerate() {
            if let Curve2d::Arc { radius, sweep, .. } = e.curve {
                if radius + e.offset * sweep.signum() <= 0.0 {
                    return Err(CadError::InvalidParameter(format!(
                        "loop {li}: the draft closes an arc of radius {radius} at the top (face {})",
                        edges[k].face
                    )));
                }
            }
        }
        // side[k]: the edge between the walls of edges k and k+1, sampled from bottom
        // (bj[k]) to top (the top vertex) at JOINT_SAMPLES + 1 equally spaced heights
        // where it is curved, else its two ends.
        let mut side: Vec<Vec<P2>> = Vec::with_capacity(n);
        // step[k]: at a stepped tangent joint (see the module docs), the start side of
        // edge k + 1 (its own generator, `side[k]` being edge k's) and the face that
        // takes the sliver triangle.
        let mut step: Vec<Option<(Vec<P2>, usize)>> = vec![None; n];
        for k in 0..n {
            let (e0, e1) = (&edges[k], &edges[(k + 1) % n]);
            let v = bj[k];
            if e0.offset == 0.0 && e1.offset == 0.0 {
                side.push(vec![v, v]);
                continue;
            }
            let t0 = end_tangent(e0, &bj, k, n);
            let t1 = start_tangent(e1, &bj, (k + 1) % n, n);
            let p0 = add(v, scale(right_normal(t0), e0.offset));
            let p1 = add(v, scale(right_normal(t1), e1.offset));
            let tangent = cross(t0, t1).abs() < 1e-9 && dot(t0, t1) > 0.0;
            if tangent && (e0.offset - e1.offset).abs() <= 1e-12 * extent {
                side.push(vec![v, p0]);
                continue;
            }
            if tangent {
                // Different offsets at a tangent joint: each wall ends at its own
                // generator through the joint and a sliver triangle (v, p0, p1) closes
                // the step, given to the wall standing further out (module docs: why
                // not the carriers' intersection even where they cross).
                let sliver_face = if e1.offset > e0.offset { e1.face } else { e0.face };
                side.push(vec![v, p0]);
                step[k] = Some((vec![v, p1], sliver_face));
                steps.push(TangentStep { loop_index: li, faces: [e0.face, e1.face], sliver_face, width: dist(p0, p1), triangle: 0 });
                continue;
            }
            let at = |f: f64| -> Option<P2> {
                let (c0, c1) = (carrier(k, f)?, carrier((k + 1) % n, f)?);
                c0.intersect(&c1).into_iter().min_by(|a, b| dist(*a, v).total_cmp(&dist(*b, v)))
            };
            let Some(top) = at(1.0) else {
                approximate_joints += 1;
                side.push(vec![v, scale(add(p0, p1), 0.5)]);
                continue;
            };
            let both_lines = matches!(e0.curve, Curve2d::Line { .. }) && matches!(e1.curve, Curve2d::Line { .. });
            if both_lines {
                // Two planes meet in a straight line.
                side.push(vec![v, top]);
                continue;
            }
            let mut pts = vec![v];
            for i in 1..JOINT_SAMPLES {
                // Intermediate intersections exist when both ends do (continuity);
                // fall back to linear interpolation if rounding says otherwise.
                let f = i as f64 / JOINT_SAMPLES as f64;
                pts.push(at(f).unwrap_or_else(|| add(v, scale(sub(top, v), f))));
            }
            pts.push(top);
            side.push(pts);
        }
        // Top vertex at the end of edge k (tj) and at the start of edge k + 1 (tj_next);
        // they differ only at stepped joints.
        let tj: Vec<P2> = side.iter().map(|s| *s.last().expect("two points at least")).collect();
        let tj_next: Vec<P2> = (0..n)
            .map(|k| step[k].as_ref().map_or(tj[k], |(s, _)| *s.last().expect("two points at least")))
            .collect();
        // Discretise each edge.
        let mut lt = Vec::with_capacity(n);
        for (k, e) in edges.iter().enumerate() {
            let (bs, be) = (bj[(k + n - 1) % n], bj[k]);
            let (ts, te) = (tj_next[(k + n - 1) % n], tj[k]);
            let et = match &e.curve {
                Curve2d::Line { .. } => {
                    let t = sub(be, bs);
                    if dot(sub(te, ts), t) <= 0.0 {
                        return Err(CadError::InvalidParameter(format!(
                            "loop {li}: the drafts invert the top edge of face {} (draft too large for its length)",
                            e.face
                        )));
                    }
                    EdgeTess { bottom: vec![bs, be], top: vec![ts, te], ..Default::default() }
                }
                &Curve2d::Arc { center, radius, start_angle, sweep } => {
                    let r_top = radius + e.offset * sweep.signum();
                    let ang = |p: P2| (p[1] - center[1]).atan2(p[0] - center[0]);
                    let ds = wrap_angle(ang(ts) - start_angle);
                    let de = wrap_angle(ang(te) - (start_angle + sweep));
                    let top_sweep = sweep + de - ds;
                    if top_sweep * sweep <= 0.0 {
                        return Err(CadError::InvalidParameter(format!(
                            "loop {li}: the drafts invert the top arc of face {}",
                            e.face
                        )));
                    }
                    let step = arc_max_step(radius.max(r_top), tol);
                    // Each sidewall triangle spans the angular step plus the shift
                    // between bottom and top; keep the sum within the allowed step.
                    let shift = ds.abs().max(de.abs());
                    let avail = (step - shift).max(0.25 * step);
                    let m = ((sweep.abs().max(top_sweep.abs()) / avail).ceil() as usize).max(1);
                    let mut bottom = Vec::with_capacity(m + 1);
                    let mut top = Vec::with_capacity(m + 1);
                    for i in 0..=m {
                        if i == 0 {
                            bottom.push(bs);
                            top.push(ts);
                        } else if i == m {
                            bottom.push(be);
                            top.push(te);
                        } else {
                            let f = i as f64 / m as f64;
                            let a = start_angle + f * sweep;
                            let b = start_angle + ds + f * top_sweep;
                            bottom.push([center[0] + radius * a.cos(), center[1] + radius * a.sin()]);
                            top.push([center[0] + r_top * b.cos(), center[1] + r_top * b.sin()]);
                        }
                    }
                    EdgeTess { bottom, top, top_arc: Some((r_top, start_angle + ds, top_sweep)), ..Default::default() }
                }
                Curve2d::Spline(s) => {
                    let ts_ = spline_parameters(s, tol);
                    let m = ts_.len() - 1;
                    let pts: Vec<P2> = ts_
                        .iter()
                        .enumerate()
                        .map(|(i, &t)| if i == 0 { bs } else if i == m { be } else { s.point(t) })
                        .collect();
                    EdgeTess { bottom: pts.clone(), top: pts, ..Default::default() }
                }
            };
            let mut et = et;
            let km = (k + n - 1) % n;
            et.start_side = step[km].as_ref().map_or_else(|| side[km].clone(), |(s, _)| s.clone());
            et.end_side = side[k].clone();
            et.end_sliver = step[k].as_ref().map(|&(_, f)| f);
            lt.push(et);
        }
        tess.push(lt);
    }

    // Rings (each edge's points without its last, which is the next edge's first).
    // At a stepped joint the top ring keeps both top endpoints.
    let ring = |l: &Vec<EdgeTess>, top: bool| -> Vec<P2> {
        l.iter()
            .flat_map(|e| {
                let p = if top { &e.top } else { &e.bottom };
                let keep = if top && e.end_sliver.is_some() { p.len() } else { p.len() - 1 };
                p[..keep].iter().copied()
            })
            .collect()
    };
    let bottom_rings: Vec<Vec<P2>> = tess.iter().map(|l| ring(l, false)).collect();
    let top_rings: Vec<Vec<P2>> = tess.iter().map(|l| ring(l, true)).collect();
    for rings in [&bottom_rings, &top_rings] {
        if let Some((ra, sa, rb, sb)) = find_crossing(rings, eps) {
            return Err(CadError::InvalidProfile(format!(
                "the extruded outline crosses itself (drafts too large?): segment {sa} of loop {ra} meets segment {sb} of loop {rb}"
            )));
        }
    }

    // ---- Features.
    let mut features: Vec<Feature> = Vec::new();
    let mut feature_of: HashMap<String, FeatureId> = HashMap::new();
    let mut intern = |name: &Option<String>, features: &mut Vec<Feature>| -> Option<FeatureId> {
        let name = name.as_ref()?;
        Some(*feature_of.entry(name.clone()).or_insert_with(|| {
            features.push(Feature::new(name.clone(), None));
            FeatureId(features.len() as u32 - 1)
        }))
    };
    let mut edge_feature = Vec::with_capacity(face_counter);
    for lp in &profile.loops {
        for e in &lp.edges {
            edge_feature.push(intern(&e.feature, &mut features));
        }
    }
    let top_feature = intern(&opts.top_feature, &mut features);
    let bottom_feature = intern(&opts.bottom_feature, &mut features);

    // ---- Mesh vertices: per loop a bottom ring then a top ring.
    let mut mesh = TriMesh::default();
    let mut bottom_base = Vec::with_capacity(n_loops);
    let mut top_base = Vec::with_capacity(n_loops);
    for li in 0..n_loops {
        bottom_base.push(mesh.vertices.len() as u32);
        mesh.vertices.extend(bottom_rings[li].iter().map(|p| Point3::new(p[0], p[1], zb)));
        top_base.push(mesh.vertices.len() as u32);
        mesh.vertices.extend(top_rings[li].iter().map(|p| Point3::new(p[0], p[1], zt)));
    }

    // ---- Sidewall faces and strips.
    let top_face = face_counter;
    let bottom_face = face_counter + 1;
    let mut faces: Vec<Option<Face>> = vec![None; face_counter];
    let mut next_step = 0usize;
    for li in 0..n_loops {
        let (len_b, len_t) = (bottom_rings[li].len() as u32, top_rings[li].len() as u32);
        let (mut pos_b, mut pos_t) = (0u32, 0u32);
        for (e, et) in loops[li].iter().zip(&tess[li]) {
            let m = (et.bottom.len() - 1) as u32;
            for i in 0..m {
                let b0 = bottom_base[li] + (pos_b + i) % len_b;
                let b1 = bottom_base[li] + (pos_b + i + 1) % len_b;
                let t0 = top_base[li] + (pos_t + i) % len_t;
                let t1 = top_base[li] + (pos_t + i + 1) % len_t;
                mesh.triangles.push([b0, b1, t1]);
                mesh.triangles.push([b0, t1, t0]);
                mesh.face_ids.extend([e.face as u32; 2]);
            }
            pos_b += m;
            pos_t += m;
            if let Some(sliver_face) = et.end_sliver {
                // Sliver (joint vertex, next edge's top start, this edge's top end):
                // its top edge runs against the top ring like a strip's.
                let b = bottom_base[li] + pos_b % len_b;
                let (p0, p1) = (top_base[li] + pos_t % len_t, top_base[li] + (pos_t + 1) % len_t);
                steps[next_step].triangle = mesh.triangles.len();
                next_step += 1;
                mesh.triangles.push([b, p1, p0]);
                mesh.face_ids.push(sliver_face as u32);
                pos_t += 1;
            }
            let (surface, reversed, trim) = sidewall(e, et, zb, h)?;
            faces[e.face] = Some(Face { surface, reversed, trim, feature: edge_feature[e.face] });
        }
    }

    // ---- Top and bottom: one triangulation per outer loop with its holes.
    for li in (0..n_loops).filter(|&i| depth[i].is_multiple_of(2)) {
        let members: Vec<usize> = std::iter::once(li).chain((0..n_loops).filter(|&j| parent[j] == Some(li))).collect();
        for (top, rings, base, fid) in
            [(true, &top_rings, &top_base, top_face), (false, &bottom_rings, &bottom_base, bottom_face)]
        {
            let mut pts = Vec::new();
            let mut idx = Vec::new();
            let mut back = Vec::new();
            for &j in &members {
                let start = pts.len() as u32;
                pts.extend_from_slice(&rings[j]);
                idx.push((start..pts.len() as u32).collect::<Vec<u32>>());
                back.extend((0..rings[j].len() as u32).map(|i| base[j] + i));
            }
            let tris = triangulate_with_holes(&pts, &idx)?;
            for t in tris {
                let t = [back[t[0] as usize], back[t[1] as usize], back[t[2] as usize]];
                mesh.triangles.push(if top { t } else { [t[0], t[2], t[1]] });
                mesh.face_ids.push(fid as u32);
            }
        }
    }
    let cap_loops = |top: bool| -> Result<Vec<TrimLoop>, CadError> {
        (0..n_loops)
            .map(|li| {
                let mut curves = Vec::new();
                let n = loops[li].len();
                for (k, (e, et)) in loops[li].iter().zip(&tess[li]).enumerate() {
                    let pts = if top { &et.top } else { &et.bottom };
                    match (&e.curve, et.top_arc) {
                        (&Curve2d::Arc { center, radius, start_angle, sweep }, Some((rt, st, sw))) => {
                            curves.push(if top {
                                TrimCurve::Arc { center, radius: rt, start_angle: st, sweep: sw }
                            } else {
                                TrimCurve::Arc { center, radius, start_angle, sweep }
                            });
                        }
                        _ => curves.extend(pts.windows(2).map(|w| TrimCurve::Line { from: w[0], to: w[1] })),
                    }
                    if top && et.end_sliver.is_some() {
                        // The step between the two top endpoints of a stepped joint.
                        let to = tess[li][(k + 1) % n].top[0];
                        curves.push(TrimCurve::Line { from: *pts.last().expect("two points at least"), to });
                    }
                }
                Ok(TrimLoop::try_new(curves)?)
            })
            .collect()
    };
    let top_plane = Plane::from_placement(Placement::try_new(Point3::new(0.0, 0.0, zt), Vector3::z(), Vector3::x())?);
    let bottom_plane = Plane::from_placement(Placement::try_new(Point3::new(0.0, 0.0, zb), Vector3::z(), Vector3::x())?);
    let mut faces: Vec<Face> = faces.into_iter().map(|f| f.expect("every edge made a face")).collect();
    faces.push(Face::new(top_plane, false, Trim::Loops { loops: cap_loops(true)? }, top_feature));
    faces.push(Face::new(bottom_plane, true, Trim::Loops { loops: cap_loops(false)? }, bottom_feature));

    let report = mesh.check_closed();
    if !report.is_closed_and_oriented() {
        return Err(CadError::InvalidProfile(format!(
            "the tessellation is not closed ({report:?}); the profile is probably degenerate"
        )));
    }
    let model = Model {
        name: opts.name.clone(),
        units: Units::Micrometre,
        faces,
        features,
        mesh,
        chordal_tolerance: tol,
        analyses: Vec::new(),
    };
    model.validate()?;
    let mut edge_faces = Vec::with_capacity(profile.loops.len());
    let mut c = 0;
    for lp in &profile.loops {
        edge_faces.push((c..c + lp.edges.len()).collect());
        c += lp.edges.len();
    }
    let info = ExtrusionInfo {
        edge_faces,
        top_face,
        bottom_face,
        is_hole: depth.iter().map(|d| d % 2 == 1).collect(),
        reversed_loops,
        approximate_joints,
        tangent_steps: steps,
    };
    Ok((model, info))
}

/// Points whose bounding box bounds the curve (for the profile extent).
fn bbox_points(c: &Curve2d) -> Vec<P2> {
    match c {
        Curve2d::Line { from, to } => vec![*from, *to],
        Curve2d::Arc { center, radius, .. } => {
            vec![[center[0] - radius, center[1] - radius], [center[0] + radius, center[1] + radius]]
        }
        Curve2d::Spline(s) => s.control_points.clone(),
    }
}

/// A closed polyline of a loop within `tol` of it (arcs by sagitta, splines adaptively).
fn coarse_polyline(edges: &[Edge], tol: f64) -> Vec<P2> {
    let mut out = Vec::new();
    for e in edges {
        match &e.curve {
            Curve2d::Line { from, .. } => out.push(*from),
            &Curve2d::Arc { center, radius, start_angle, sweep } => {
                let m = crate::tessellate::arc_segment_count(radius, sweep, tol);
                out.extend((0..m).map(|i| {
                    let a = start_angle + sweep * i as f64 / m as f64;
                    [center[0] + radius * a.cos(), center[1] + radius * a.sin()]
                }));
            }
            Curve2d::Spline(s) => {
                let ts = spline_parameters(s, tol);
                out.extend(ts[..ts.len() - 1].iter().map(|&t| s.point(t)));
            }
        }
    }
    out
}

fn end_tangent(e: &Edge, bj: &[P2], k: usize, n: usize) -> P2 {
    match &e.curve {
        Curve2d::Line { .. } => unit(sub(bj[k], bj[(k + n - 1) % n])),
        c => c.unit_tangent(c.parameter_range()[1]),
    }
}

fn start_tangent(e: &Edge, bj: &[P2], k: usize, n: usize) -> P2 {
    match &e.curve {
        Curve2d::Line { .. } => unit(sub(bj[k], bj[(k + n - 1) % n])),
        c => c.unit_tangent(c.parameter_range()[0]),
    }
}

/// Exact sidewall surface, orientation and trim of an edge.
fn sidewall(e: &Edge, et: &EdgeTess, zb: f64, h: f64) -> Result<(SurfaceGeometry, bool, Trim), CadError> {
    // Trim polygon in (u, v): up the `hi` side (bottom → top), down the `lo` side; the
    // closing segment is the bottom edge. `v_of(f)` maps a height fraction to v.
    let quad = |lo: &[[f64; 2]], hi: &[[f64; 2]]| -> Result<Trim, CadError> {
        let pts: Vec<[f64; 2]> = hi.iter().chain(lo.iter().rev()).copied().collect();
        Ok(Trim::Loops { loops: vec![TrimLoop::polygon(&pts)?] })
    };
    let fractions = |s: &[P2]| -> Vec<f64> { (0..s.len()).map(|i| i as f64 / (s.len() - 1) as f64).collect() };
    let vertical = |s: &[P2]| s.iter().all(|p| *p == s[0]);
    match &e.curve {
        Curve2d::Line { .. } => {
            let (bs, be) = (et.bottom[0], et.bottom[1]);
            let l = dist(bs, be);
            let t = unit(sub(be, bs));
            let nrm = right_normal(t);
            let d = e.offset;
            let slant = d.hypot(h);
            let (sa, ca) = (d / slant, h / slant);
            // Outward normal tilted down by the draft: cos α·n − sin α·z.
            let axis = Vector3::new(ca * nrm[0], ca * nrm[1], -sa);
            let plane = Plane::from_placement(Placement::try_new(
                Point3::new(bs[0], bs[1], zb),
                axis,
                Vector3::new(t[0], t[1], 0.0),
            )?);
            let trim = if d == 0.0 && vertical(&et.start_side) && vertical(&et.end_side) {
                Trim::Rect { u: [0.0, l], v: [0.0, h] }
            } else {
                let map = |s: &[P2]| -> Vec<[f64; 2]> {
                    s.iter().zip(fractions(s)).map(|(p, f)| [dot(sub(*p, bs), t), f * slant]).collect()
                };
                quad(&map(&et.start_side), &map(&et.end_side))?
            };
            Ok((plane.into(), false, trim))
        }
        &Curve2d::Arc { center, radius, start_angle, sweep } => {
            let pl = Placement::try_new(Point3::new(center[0], center[1], zb), Vector3::z(), Vector3::x())?;
            // Bottom u range starting in (−π, π]; side points unwrapped next to it.
            let (b_lo, b_sweep) = if sweep > 0.0 { (start_angle, sweep) } else { (start_angle + sweep, -sweep) };
            let lo = wrap_angle(b_lo);
            let hi = lo + b_sweep;
            let (lo_side, hi_side) = if sweep > 0.0 { (&et.start_side, &et.end_side) } else { (&et.end_side, &et.start_side) };
            let dr = e.offset * sweep.signum();
            let slant = dr.hypot(h);
            let map = |s: &[P2], u0: f64| -> Vec<[f64; 2]> {
                s.iter()
                    .zip(fractions(s))
                    .enumerate()
                    .map(|(i, (p, f))| {
                        let a = (p[1] - center[1]).atan2(p[0] - center[0]);
                        // The bottom corner is exactly u0; the rest unwrapped next to it.
                        [if i == 0 { u0 } else { u0 + wrap_angle(a - u0) }, f * slant]
                    })
                    .collect()
            };
            let reversed = sweep < 0.0;
            if e.offset == 0.0 {
                let cyl = Cylinder::try_new(pl, radius)?;
                let trim = if vertical(lo_side) && vertical(hi_side) {
                    Trim::Rect { u: [lo, hi], v: [0.0, h] }
                } else {
                    quad(&map(lo_side, lo), &map(hi_side, hi))?
                };
                Ok((cyl.into(), reversed, trim))
            } else {
                let cone = Cone::try_new(pl, radius, dr.atan2(h))?;
                Ok((cone.into(), reversed, quad(&map(lo_side, lo), &map(hi_side, hi))?))
            }
        }
        Curve2d::Spline(s) => Ok((ruled_surface(s, zb, h)?.into(), false, {
            let [a, b] = s.domain();
            Trim::Rect { u: [a, b], v: [0.0, h] }
        })),
    }
}

/// The ruled NURBS surface of degree (p, 1) through the curve at `zb` (v = 0) and at
/// `zb + h` (v = h): S(u, v) = (C(u), zb + v).
fn ruled_surface(s: &SplineCurve2d, zb: f64, h: f64) -> Result<NurbsSurface, CadError> {
    let n = s.control_points.len();
    let mut cps = Vec::with_capacity(2 * n);
    for c in &s.control_points {
        cps.push(Point3::new(c[0], c[1], zb));
        cps.push(Point3::new(c[0], c[1], zb + h));
    }
    let weights = s.weights.as_ref().map(|w| w.iter().flat_map(|&w| [w, w]).collect());
    Ok(NurbsSurface::try_new(s.degree, 1, s.knots.clone(), vec![0.0, 0.0, h, h], n, 2, cps, weights)?)
}
