//! Conversion between mesometry [`Model`]s and truck-modeling B-reps.
//!
//! * [`extrude_to_truck`]: a mask [`Profile`] with vertical walls extruded by truck's own
//!   builder (`try_attach_plane` + `tsweep`) into a truck `Solid`. Lines become truck
//!   lines, arcs truck's rational circle arcs (split at most every π), non-rational and
//!   rational splines truck B-spline / NURBS curves. Drafts are [`CadError::Unsupported`]
//!   (truck's sweep is a pure translation).
//! * [`truck_solid_to_model`] / [`truck_shell_to_model`]: every truck face becomes a
//!   [`Face`] on an exact surface where one can be recognised — truck holds planes as
//!   `Plane`, but an extruded arc as a ruled rational `NurbsSurface`; sampled points and
//!   normals of the oriented surface identify planes (all normals equal) and cylinders
//!   (all normals ⊥ one axis, all points at one distance from it, fitted by least squares
//!   and accepted at 1e-9 of the part size); anything else becomes a [`NurbsSurface`]
//!   with truck's knots, control points and weights. Plane trims are the face's
//!   boundary wires (lines exact, circle arcs recognised as [`TrimCurve::Arc`], other
//!   curves as polylines of 64 segments); cylinder and NURBS trims are the parameter
//!   rectangle covered by the boundary. The tessellation is truck-meshalgo's, per face,
//!   welded into one closed mesh.
//!
//!   Cones (e.g. from [`model_to_truck`]'s rational patches) are recognised from the
//!   circles through the first and last sample columns.
//! * [`model_to_truck`]: a general [`Model`] of planes, cylinders, cones and whole-domain
//!   NURBS faces into one truck shell with welded shared edges (see its docs).
//!
//! Not converted: truck `RevolutedCurve` surfaces that are not cylinders
//! ([`CadError::Unsupported`]); a non-rectangular trim on a cylinder or NURBS face is
//! recorded as its bounding parameter rectangle.
use crate::curve2d::Curve2d;
use crate::error::CadError;
use crate::extrude::ExtrudeOptions;
use crate::profile::Profile;
use mesometry_core::{
    Cone, Cylinder, Face, Model, NurbsSurface, Placement, Plane, Point3, Surface, SurfaceGeometry, TriMesh, Trim, TrimCurve,
    TrimLoop, Units, Vector3,
};
use std::collections::HashMap;
use std::f64::consts::{FRAC_PI_2, PI, TAU};
use truck_meshalgo::prelude::{MeshableShape, PolygonMesh};
use truck_modeling as tm;
use truck_modeling::{builder, BoundedCurve, Cut, Invertible, ParametricCurve, ParametricSurface, ParametricSurface3D};

fn tp(p: [f64; 2], z: f64) -> tm::Point3 {
    tm::Point3::new(p[0], p[1], z)
}

fn na(p: tm::Point3) -> Point3 {
    Point3::new(p.x, p.y, p.z)
}

fn nv(v: tm::Vector3) -> Vector3 {
    Vector3::new(v.x, v.y, v.z)
}

/// Samples of a 2-D segment for nesting and orientation (signed area, containment).
fn sample_loop(curves: &[Curve2d]) -> Vec<[f64; 2]> {
    let mut pts = Vec::new();
    for c in curves {
        let [a, b] = c.parameter_range();
        for i in 0..16 {
            pts.push(c.point(a + (b - a) * i as f64 / 16.0));
        }
    }
    pts
}

fn signed_area(p: &[[f64; 2]]) -> f64 {
    (0..p.len()).map(|i| {
        let (a, b) = (p[i], p[(i + 1) % p.len()]);
        a[0] * b[1] - a[1] * b[0]
    }).sum::<f64>() / 2.0
}

fn inside(poly: &[[f64; 2]], q: [f64; 2]) -> bool {
    let mut c = false;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        if (a[1] > q[1]) != (b[1] > q[1]) && q[0] < a[0] + (q[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]) {
            c = !c;
        }
    }
    c
}

/// Extrudes `profile` between `opts.z_bottom` and `opts.z_top` with truck's builder.
/// Loops are classified by nesting (even depth = outer boundary) and oriented
/// counter-clockwise (outer) / clockwise (holes) as truck's faces expect.
///
/// # Example
/// ```
/// use mesometry_cad::brep::extrude_to_truck;
/// use mesometry_cad::{ExtrudeOptions, Profile, ProfileEdge, ProfileLoop, ProfileSegment};
/// let disc = ProfileSegment::Arc { center: [0.0, 0.0], radius: 100.0, start_angle: 0.0, sweep: std::f64::consts::TAU };
/// let p = Profile { loops: vec![ProfileLoop { edges: vec![ProfileEdge::new(disc, None)] }] };
/// let solid = extrude_to_truck(&p, &ExtrudeOptions::default()).unwrap();
/// assert_eq!(solid.boundaries()[0].len(), 2 + 2); // top, bottom, two half-cylinder walls
/// ```
pub fn extrude_to_truck(profile: &Profile, opts: &ExtrudeOptions) -> Result<tm::Solid, CadError> {
    let (zb, zt) = (opts.z_bottom, opts.z_top);
    if !(zb.is_finite() && zt.is_finite() && zt > zb) {
        return Err(CadError::InvalidParameter(format!("extrusion heights {zb} → {zt} must be finite and rising")));
    }
    if profile.loops.is_empty() {
        return Err(CadError::InvalidProfile("no loops".into()));
    }
    let mut loops: Vec<Vec<Curve2d>> = Vec::new();
    for (l, lp) in profile.loops.iter().enumerate() {
        if lp.edges.is_empty() {
            return Err(CadError::InvalidProfile(format!("loop {l} is empty")));
        }
        if let Some(e) = lp.edges.iter().find(|e| e.draft_deg != 0.0) {
            return Err(CadError::Unsupported(format!(
                "truck extrusion has vertical walls only (loop {l} has a {}° draft)",
                e.draft_deg
            )));
        }
        let curves = lp.edges.iter().map(|e| Curve2d::from_segment(&e.segment)).collect::<Result<Vec<_>, _>>()?;
        loops.push(curves);
    }
    let samples: Vec<Vec<[f64; 2]>> = loops.iter().map(|l| sample_loop(l)).collect();
    let depth: Vec<usize> = (0..loops.len())
        .map(|i| (0..loops.len()).filter(|&j| j != i && inside(&samples[j], samples[i][0])).count())
        .collect();
    let mut solids_shells = Vec::new();
    for (i, _) in loops.iter().enumerate().filter(|(i, _)| depth[*i].is_multiple_of(2)) {
        // Holes of outer loop i: loops one level deeper inside it.
        let holes: Vec<usize> = (0..loops.len())
            .filter(|&j| depth[j] == depth[i] + 1 && inside(&samples[i], samples[j][0]))
            .collect();
        let mut wires = vec![truck_wire(&loops[i], signed_area(&samples[i]) < 0.0, zb)?];
        for &j in &holes {
            wires.push(truck_wire(&loops[j], signed_area(&samples[j]) > 0.0, zb)?);
        }
        let face = builder::try_attach_plane(&wires)
            .map_err(|e| CadError::Unsupported(format!("truck cannot attach a plane to loop {i}: {e}")))?;
        let face = if nv(face.oriented_surface().normal(0.0, 0.0)).z < 0.0 { face.inverse() } else { face };
        let solid: tm::Solid = builder::tsweep(&face, tm::Vector3::new(0.0, 0.0, zt - zb));
        solids_shells.extend(solid.into_boundaries());
    }
    tm::Solid::try_new(solids_shells).map_err(|e| CadError::Unsupported(format!("truck solid: {e}")))
}

/// A closed truck wire at height z through the loop's curves (reversed when asked).
fn truck_wire(curves: &[Curve2d], reverse: bool, z: f64) -> Result<tm::Wire, CadError> {
    let curves: Vec<Curve2d> = if reverse { curves.iter().rev().map(|c| c.reversed()).collect() } else { curves.to_vec() };
    // Split arcs so that none sweeps more than π (truck's three-point arc).
    let mut pieces: Vec<Curve2d> = Vec::new();
    for c in curves {
        match c {
            Curve2d::Arc { center, radius, start_angle, sweep } if sweep.abs() > PI * (1.0 + 1e-12) => {
                let n = (sweep.abs() / PI).ceil() as usize;
                for k in 0..n {
                    pieces.push(Curve2d::Arc {
                        center,
                        radius,
                        start_angle: start_angle + sweep * k as f64 / n as f64,
                        sweep: sweep / n as f64,
                    });
                }
            }
            c => pieces.push(c),
        }
    }
    let verts: Vec<tm::Vertex> = pieces.iter().map(|c| builder::vertex(tp(c.start(), z))).collect();
    let n = pieces.len();
    let mut wire = tm::Wire::new();
    for (k, c) in pieces.iter().enumerate() {
        let (v0, v1) = (&verts[k], &verts[(k + 1) % n]);
        let edge = match c {
            Curve2d::Line { .. } => builder::line(v0, v1),
            Curve2d::Arc { .. } => builder::circle_arc(v0, v1, tp(c.point(0.5), z)),
            Curve2d::Spline(s) => {
                let knots = tm::KnotVec::from(s.knots.clone());
                let curve: tm::Curve = match &s.weights {
                    None => tm::BSplineCurve::try_new(knots, s.control_points.iter().map(|p| tp(*p, z)).collect())
                        .map_err(|e| CadError::InvalidProfile(format!("spline: {e}")))?
                        .into(),
                    Some(w) => tm::NurbsCurve::new(
                        tm::BSplineCurve::try_new(
                            knots,
                            s.control_points
                                .iter()
                                .zip(w)
                                .map(|(p, w)| tm::Vector4::new(p[0] * w, p[1] * w, z * w, *w))
                                .collect(),
                        )
                        .map_err(|e| CadError::InvalidProfile(format!("spline: {e}")))?,
                    )
                    .into(),
                };
                tm::Edge::try_new(v0, v1, curve).map_err(|e| CadError::InvalidProfile(format!("spline edge: {e}")))?
            }
        };
        wire.push_back(edge);
    }
    Ok(wire)
}

/// What [`truck_shell_to_model`] recognised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BrepImportInfo {
    /// Faces recognised as exact planes.
    pub planes: usize,
    /// Faces recognised as exact cylinders.
    pub cylinders: usize,
    /// Faces recognised as exact cones.
    pub cones: usize,
    /// Faces kept as NURBS.
    pub nurbs: usize,
    /// Boundary curves that were neither lines nor circle arcs, written as polylines into
    /// a planar trim (approximate).
    pub polyline_trim_curves: usize,
}

/// Converts every boundary shell of a truck solid; see [`truck_shell_to_model`].
pub fn truck_solid_to_model(solid: &tm::Solid, name: &str, chordal_tolerance: f64) -> Result<(Model, BrepImportInfo), CadError> {
    let mut model: Option<Model> = None;
    let mut info = BrepImportInfo::default();
    for shell in solid.boundaries() {
        let (m, i) = truck_shell_to_model(shell, name, chordal_tolerance)?;
        info.planes += i.planes;
        info.cylinders += i.cylinders;
        info.cones += i.cones;
        info.nurbs += i.nurbs;
        info.polyline_trim_curves += i.polyline_trim_curves;
        match &mut model {
            None => model = Some(m),
            Some(acc) => {
                let off = acc.faces.len() as u32;
                acc.mesh.append(&m.mesh, off);
                acc.faces.extend(m.faces);
            }
        }
    }
    let model = model.ok_or_else(|| CadError::InvalidProfile("truck solid has no shells".into()))?;
    model.validate()?;
    Ok((model, info))
}

/// Converts a truck shell into a [`Model`] (unlabelled faces, micrometres), tessellated by
/// truck-meshalgo with `chordal_tolerance`.
pub fn truck_shell_to_model(shell: &tm::Shell, name: &str, chordal_tolerance: f64) -> Result<(Model, BrepImportInfo), CadError> {
    if !(chordal_tolerance.is_finite() && chordal_tolerance > 1e-6) {
        return Err(CadError::InvalidParameter(format!("chordal tolerance {chordal_tolerance} must exceed 1e-6")));
    }
    let mut info = BrepImportInfo::default();
    let mut faces = Vec::new();
    let mut scale: f64 = 0.0;
    for f in shell.face_iter() {
        for w in f.boundaries() {
            for v in w.vertex_iter() {
                scale = scale.max(nv(v.point() - tm::Point3::new(0.0, 0.0, 0.0)).norm());
            }
        }
    }
    let scale = scale.max(1.0);
    for (i, f) in shell.face_iter().enumerate() {
        faces.push(convert_face(f, i, scale, &mut info)?);
    }
    let meshed = shell.triangulation(chordal_tolerance);
    let mut mesh = TriMesh::default();
    for (i, f) in meshed.face_iter().enumerate() {
        let mut poly: PolygonMesh = f
            .surface()
            .ok_or_else(|| CadError::Unsupported(format!("truck-meshalgo could not tessellate face {i}")))?;
        if !f.orientation() {
            poly.invert();
        }
        let base = mesh.vertices.len() as u32;
        mesh.vertices.extend(poly.positions().iter().map(|p| na(*p)));
        for t in poly.faces().triangle_iter() {
            mesh.triangles.push([base + t[0].pos as u32, base + t[1].pos as u32, base + t[2].pos as u32]);
            mesh.face_ids.push(i as u32);
        }
    }
    // Faces share their boundary polylines: welding at 1e-9 of the size closes the mesh.
    mesh.weld(1e-9 * scale);
    let model = Model { name: name.into(), units: Units::Micrometre, faces, features: Vec::new(), mesh, chordal_tolerance, analyses: Vec::new() };
    model.validate()?;
    Ok((model, info))
}

fn convert_face(f: &tm::Face, i: usize, scale: f64, info: &mut BrepImportInfo) -> Result<Face, CadError> {
    let surf = f.oriented_surface();
    let boundary = boundary_samples(f);
    if let tm::Surface::Plane(_) = surf {
        let n = nv(surf.normal(0.0, 0.0));
        let o = na(surf.subs(0.0, 0.0));
        info.planes += 1;
        return plane_face(f, o, n, info);
    }
    let (ur, vr) = surf.try_range_tuple();
    let (Some(ur), Some(vr)) = (ur, vr) else {
        return Err(CadError::Unsupported(format!("face {i}: unbounded non-planar truck surface")));
    };
    const N: usize = 9;
    let mut pts = Vec::with_capacity(N * N);
    let mut nrm = Vec::with_capacity(N * N);
    for a in 0..N {
        for b in 0..N {
            let u = ur.0 + (ur.1 - ur.0) * a as f64 / (N - 1) as f64;
            let v = vr.0 + (vr.1 - vr.0) * b as f64 / (N - 1) as f64;
            pts.push(na(surf.subs(u, v)));
            nrm.push(nv(surf.normal(u, v)).normalize());
        }
    }
    let tol = 1e-9 * scale;
    // Plane: one normal, every point on it.
    if nrm.iter().all(|n| (n - nrm[0]).norm() < 1e-9) && pts.iter().all(|p| (p - pts[0]).dot(&nrm[0]).abs() < tol) {
        info.planes += 1;
        return plane_face(f, pts[0], nrm[0], info);
    }
    if let Some((cyl, reversed)) = fit_cylinder(&pts, &nrm, tol) {
        info.cylinders += 1;
        // u = angle from the reference direction, unwrapped along the boundary; v = height.
        let pl = cyl.placement;
        let mut us: Vec<f64> = Vec::new();
        let (mut vmin, mut vmax) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in boundary.iter().chain(pts.iter()) {
            let l = pl.to_local(p);
            let a = l.y.atan2(l.x);
            let a = match us.last() {
                Some(&prev) => prev + (a - prev + PI).rem_euclid(TAU) - PI,
                None => a,
            };
            us.push(a);
            vmin = vmin.min(l.z);
            vmax = vmax.max(l.z);
        }
        let umin = us.iter().copied().fold(f64::INFINITY, f64::min);
        let umax = us.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        return Ok(Face::new(cyl, reversed, Trim::Rect { u: [umin, umax], v: [vmin, vmax] }, None));
    }
    // The oriented surface of an inverted truck face swaps u and v: try both grid orders.
    let transposed: Vec<usize> = (0..N * N).map(|k| (k % N) * N + k / N).collect();
    let cone_fit = fit_cone(&pts, &nrm, N, tol).or_else(|| {
        let (tp, tn): (Vec<Point3>, Vec<Vector3>) = transposed.iter().map(|&k| (pts[k], nrm[k])).unzip();
        fit_cone(&tp, &tn, N, tol)
    });
    if let Some((cone, reversed)) = cone_fit {
        info.cones += 1;
        // u = angle from the reference direction, unwrapped along the boundary; v = generator length.
        let pl = cone.placement;
        let ca = cone.half_angle.cos();
        let mut us: Vec<f64> = Vec::new();
        let (mut vmin, mut vmax) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in boundary.iter().chain(pts.iter()) {
            let l = pl.to_local(p);
            let a = l.y.atan2(l.x);
            let a = match us.last() {
                Some(&prev) => prev + (a - prev + PI).rem_euclid(TAU) - PI,
                None => a,
            };
            us.push(a);
            vmin = vmin.min(l.z / ca);
            vmax = vmax.max(l.z / ca);
        }
        let umin = us.iter().copied().fold(f64::INFINITY, f64::min);
        let umax = us.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        return Ok(Face::new(cone, reversed, Trim::Rect { u: [umin, umax], v: [vmin, vmax] }, None));
    }
    let (nurbs, orientation) = match f.surface() {
        tm::Surface::NurbsSurface(s) => {
            let cps = s.control_points();
            let (cu, cv) = (cps.len(), cps[0].len());
            let pts: Vec<Point3> = cps.iter().flatten().map(|h| Point3::new(h.x / h.w, h.y / h.w, h.z / h.w)).collect();
            let w: Vec<f64> = cps.iter().flatten().map(|h| h.w).collect();
            let (ku, kv) = s.knot_vecs();
            (NurbsSurface::try_new(s.udegree(), s.vdegree(), ku.to_vec(), kv.to_vec(), cu, cv, pts, Some(w))?, f.orientation())
        }
        tm::Surface::BSplineSurface(s) => {
            let cps = s.control_points();
            let (cu, cv) = (cps.len(), cps[0].len());
            let pts: Vec<Point3> = cps.iter().flatten().map(|p| na(*p)).collect();
            let (ku, kv) = s.knot_vecs();
            (NurbsSurface::try_new(s.udegree(), s.vdegree(), ku.to_vec(), kv.to_vec(), cu, cv, pts, None)?, f.orientation())
        }
        _ => return Err(CadError::Unsupported(format!("face {i}: a truck surface of revolution that is not a cylinder"))),
    };
    info.nurbs += 1;
    let (du, dv) = nurbs.domain();
    Ok(Face::new(nurbs, !orientation, Trim::Rect { u: du, v: dv }, None))
}

/// Points along every boundary edge of a face, in order.
fn boundary_samples(f: &tm::Face) -> Vec<Point3> {
    let mut out = Vec::new();
    for w in f.boundaries() {
        for e in w.edge_iter() {
            let c = e.oriented_curve();
            let (a, b) = c.range_tuple();
            for k in 0..16 {
                out.push(na(c.subs(a + (b - a) * k as f64 / 16.0)));
            }
        }
    }
    out
}

/// Least-squares cylinder through sampled points whose normals are all ⊥ one axis:
/// p_i = c + r·n_i in the plane ⊥ the axis. `None` unless every residual is below `tol`.
pub(crate) fn fit_cylinder(pts: &[Point3], nrm: &[Vector3], tol: f64) -> Option<(Cylinder, bool)> {
    let mut axis = Vector3::zeros();
    for n in nrm {
        let c = nrm[0].cross(n);
        if c.norm() > axis.norm() {
            axis = c;
        }
    }
    if axis.norm() < 1e-6 {
        return None;
    }
    let mut axis = axis.normalize();
    let big = axis.iamax();
    if axis[big] < 0.0 {
        axis = -axis;
    }
    if nrm.iter().any(|n| n.dot(&axis).abs() > 1e-9) {
        return None;
    }
    let pl = Placement::from_axis(Point3::origin(), axis).ok()?;
    let (e1, e2) = (pl.ref_direction, pl.y_direction());
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for (p, n) in pts.iter().zip(nrm) {
        for (row, rhs) in [
            (nalgebra::Vector3::new(1.0, 0.0, n.dot(&e1)), p.coords.dot(&e1)),
            (nalgebra::Vector3::new(0.0, 1.0, n.dot(&e2)), p.coords.dot(&e2)),
        ] {
            ata += row * row.transpose();
            atb += row * rhs;
        }
    }
    let x = ata.lu().solve(&atb)?;
    let c = Point3::from(e1 * x[0] + e2 * x[1]);
    let r = x[2];
    for (p, n) in pts.iter().zip(nrm) {
        let d = p - c - n * r;
        if (d - axis * d.dot(&axis)).norm() > tol {
            return None;
        }
    }
    // Reference direction towards the first sample, so u starts near 0.
    let radial = pts[0] - c;
    let radial = radial - axis * radial.dot(&axis);
    let place = Placement::try_new(c, axis, radial).ok()?;
    Some((Cylinder::try_new(place, r.abs()).ok()?, r < 0.0))
}

/// Cone through an `n × n` sample grid (rows of constant first parameter): the circles
/// through three points of the first and last sample column give two axis points and
/// radii; every sample must lie on the cone they define within `tol`, and the sampled
/// normals must agree with its outward normal up to one common sign (`true` = reversed).
pub(crate) fn fit_cone(pts: &[Point3], nrm: &[Vector3], n: usize, tol: f64) -> Option<(Cone, bool)> {
    let circle = |a: Point3, b: Point3, c: Point3| -> Option<(Point3, f64)> {
        // Circumcentre of a triangle in 3-D.
        let (ab, ac) = (b - a, c - a);
        let w = ab.cross(&ac);
        let w2 = w.norm_squared();
        if w2 <= 1e-300 {
            return None;
        }
        let o = a + (w.cross(&ab) * ac.norm_squared() + ac.cross(&w) * ab.norm_squared()) / (2.0 * w2);
        Some((o, (a - o).norm()))
    };
    // Column j: samples with second parameter index j, first index 0, n/2, n−1.
    let col = |j: usize| circle(pts[j], pts[(n / 2) * n + j], pts[(n - 1) * n + j]);
    let ((c0, r0), (c1, r1)) = (col(0)?, col(n - 1)?);
    let axis_v = c1 - c0;
    let len = axis_v.norm();
    if len <= tol || (r1 - r0).abs() <= tol {
        return None;
    }
    let (axis, alpha) = (axis_v / len, (r1 - r0).atan2(len));
    let radial = pts[0] - c0;
    let place = Placement::try_new(c0, axis, radial - axis * radial.dot(&axis)).ok()?;
    let cone = Cone::try_new(place, r0, alpha).ok()?;
    let mut sign = 0.0;
    for (p, nr) in pts.iter().zip(nrm) {
        let pr = cone.project(p);
        if pr.signed_distance.abs() > tol {
            return None;
        }
        let d = pr.normal.dot(nr);
        if (d.abs() - 1.0).abs() > 1e-9 || d * sign < 0.0 {
            return None;
        }
        sign = d;
    }
    Some((cone, sign < 0.0))
}

/// A plane face whose trim is the face's boundary wires in the plane's (u, v).
fn plane_face(f: &tm::Face, o: Point3, n: Vector3, info: &mut BrepImportInfo) -> Result<Face, CadError> {
    let plane = Plane::try_new(o, n)?;
    let pl = plane.placement;
    let uv = |p: tm::Point3| {
        let l = pl.to_local(&na(p));
        [l.x, l.y]
    };
    let mut loops = Vec::new();
    for w in f.boundaries() {
        let mut curves = Vec::new();
        for e in w.edge_iter() {
            let c = e.oriented_curve();
            let (a, b) = c.range_tuple();
            let (p0, p1) = (uv(c.subs(a)), uv(c.subs(b)));
            if let tm::Curve::Line(_) = c {
                curves.push(TrimCurve::Line { from: p0, to: p1 });
                continue;
            }
            let samples: Vec<[f64; 2]> = (0..=64).map(|k| uv(c.subs(a + (b - a) * k as f64 / 64.0))).collect();
            match circle_arc(&samples) {
                Some(arc) => curves.push(arc),
                None => {
                    info.polyline_trim_curves += 1;
                    curves.extend(samples.windows(2).map(|s| TrimCurve::Line { from: s[0], to: s[1] }));
                }
            }
        }
        loops.push(TrimLoop::try_new(curves)?);
    }
    // Outer loop counter-clockwise in (u, v): flip all loops if the largest runs clockwise.
    let area = |l: &TrimLoop| {
        let pts: Vec<[f64; 2]> = l.curves.iter().flat_map(|c| (0..8).map(move |k| c.point_at(k as f64 / 8.0))).collect();
        signed_area(&pts)
    };
    let largest = loops.iter().map(area).fold(0.0f64, |m, a| if a.abs() > m.abs() { a } else { m });
    if largest < 0.0 {
        for l in &mut loops {
            l.curves.reverse();
            for c in &mut l.curves {
                *c = match *c {
                    TrimCurve::Line { from, to } => TrimCurve::Line { from: to, to: from },
                    TrimCurve::Arc { center, radius, start_angle, sweep } => {
                        TrimCurve::Arc { center, radius, start_angle: start_angle + sweep, sweep: -sweep }
                    }
                };
            }
        }
    }
    Ok(Face::new(plane, false, Trim::Loops { loops }, None))
}

/// The circle arc through `samples` (first, middle, last define it; every sample must lie
/// on it within 1e-9 of its radius), or `None`.
pub(crate) fn circle_arc(s: &[[f64; 2]]) -> Option<TrimCurve> {
    let (a, b, c) = (s[0], s[s.len() / 2], s[s.len() - 1]);
    let d = 2.0 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]));
    if d.abs() < 1e-300 {
        return None;
    }
    let sq = |p: [f64; 2]| p[0] * p[0] + p[1] * p[1];
    let ux = (sq(a) * (b[1] - c[1]) + sq(b) * (c[1] - a[1]) + sq(c) * (a[1] - b[1])) / d;
    let uy = (sq(a) * (c[0] - b[0]) + sq(b) * (a[0] - c[0]) + sq(c) * (b[0] - a[0])) / d;
    let center = [ux, uy];
    let r = (a[0] - ux).hypot(a[1] - uy);
    if !r.is_finite() || s.iter().any(|p| ((p[0] - ux).hypot(p[1] - uy) - r).abs() > 1e-9 * r.max(1.0)) {
        return None;
    }
    let ang = |p: [f64; 2]| (p[1] - uy).atan2(p[0] - ux);
    let a0 = ang(a);
    let (dm, de) = ((ang(b) - a0).rem_euclid(TAU), (ang(c) - a0).rem_euclid(TAU));
    let sweep = if dm < de { de } else { de - TAU };
    Some(TrimCurve::Arc { center, radius: r, start_angle: a0, sweep })
}

/// Converts a [`Model`] into one truck [`tm::Shell`] whose faces carry exact truck
/// geometry, edges shared between faces welded into the *same* truck edge.
///
/// * **Plane** faces with [`Trim::Loops`]: a truck `Plane` (`(u, v)` = the model plane's)
///   with one wire per trim loop — trim lines become truck lines, trim arcs truck's
///   rational circle arcs split into equal pieces of at most π/2. A [`Trim::Rect`] on a
///   plane is its four-line loop.
/// * **Cylinder** and **Cone** faces trimmed by a rectangle or a polygon in `(u, v)`: the
///   exact rational NURBS surface of degree (2, 1) over the trim's bounding rectangle
///   (quadratic circle arcs of at most π/2 around the axis, straight generators). Trim
///   lines of constant `u` become generator lines, of constant `v` circle arcs split as
///   on planes, and any other trim line the straight chord between its exact end points
///   (the polyline joints of a drafted wall; the neighbouring plane has the same chord).
/// * **NURBS** faces over their whole domain ([`Trim::Rect`] equal to the domain): the
///   same truck NURBS surface, bounded by its four iso-parameter boundary curves. A face
///   closed in a parameter direction (first and last control rows coincide, e.g. the
///   swept circle of [`crate::helical_spring`]) becomes two exact patches cut at the mid
///   parameter of that direction (so the shell has more faces than the model); their
///   boundary curves along that direction are cut at their C⁰ knots (a 9-point circle's
///   quarter points) to weld with the quarter arcs of a planar cap.
///
/// Vertices are welded within 1e-7 of the model size, edges by their two vertices and
/// their mid point, so the shell is closed where the model's faces share their edges
/// exactly. Spheres, tori, arcs in the trim of a curved face, NURBS faces trimmed
/// inside their domain, and cylinders or cones spanning a whole turn (their seam would
/// be used twice in one wire, which truck rejects as not simple) are
/// [`CadError::Unsupported`] (naming the face and its kind).
///
/// # Example
/// ```
/// use mesometry_cad::brep::model_to_truck;
/// use mesometry_cad::{extrude, ExtrudeOptions, Profile, ProfileEdge, ProfileLoop, ProfileSegment};
/// use std::f64::consts::PI;
/// let half = |a0: f64| ProfileSegment::Arc { center: [0.0, 0.0], radius: 100.0, start_angle: a0, sweep: PI };
/// let p = Profile { loops: vec![ProfileLoop { edges: vec![ProfileEdge::new(half(0.0), None), ProfileEdge::new(half(PI), None)] }] };
/// let model = extrude(&p, &ExtrudeOptions::default()).unwrap();
/// let shell = model_to_truck(&model).unwrap();
/// assert_eq!(shell.len(), model.faces.len());
/// assert_eq!(shell.shell_condition(), truck_modeling::topology::ShellCondition::Closed);
/// ```
pub fn model_to_truck(model: &Model) -> Result<tm::Shell, CadError> {
    let mut scale: f64 = 1.0;
    for v in &model.mesh.vertices {
        scale = scale.max(v.coords.abs().max());
    }
    let mut w = Welder { tol: 1e-7 * scale, cells: HashMap::new(), vertices: Vec::new(), edges: HashMap::new() };
    let mut shell = tm::Shell::new();
    for (i, f) in model.faces.iter().enumerate() {
        let unsupported = |why: &str| CadError::Unsupported(format!("face {i} ({:?}): {why}", f.surface.kind()));
        let face = match &f.surface {
            SurfaceGeometry::Plane(p) => {
                let pl = p.placement;
                let o = pl.origin;
                let surface = tm::Surface::Plane(tm::Plane::new(
                    tpt(o),
                    tpt(o + pl.ref_direction),
                    tpt(o + pl.y_direction()),
                ));
                let wires = trim_loops(&f.trim)
                    .iter()
                    .map(|l| {
                        let mut pieces = Vec::new();
                        for c in &l.curves {
                            match *c {
                                TrimCurve::Line { from, to } => {
                                    pieces.push(Piece::Line(p.point_at(from[0], from[1]), p.point_at(to[0], to[1])))
                                }
                                TrimCurve::Arc { center, radius, start_angle, sweep } => {
                                    let at = |a: f64| p.point_at(center[0] + radius * a.cos(), center[1] + radius * a.sin());
                                    let n = arc_pieces(sweep);
                                    for k in 0..n {
                                        let a0 = start_angle + sweep * k as f64 / n as f64;
                                        let a1 = start_angle + sweep * (k + 1) as f64 / n as f64;
                                        pieces.push(Piece::Arc(at(a0), at(0.5 * (a0 + a1)), at(a1)));
                                    }
                                }
                            }
                        }
                        w.wire(&pieces)
                    })
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| unsupported(&e))?;
                tm::Face::try_new(wires, surface).map_err(|e| unsupported(&format!("truck face: {e}")))?
            }
            SurfaceGeometry::Cylinder(_) | SurfaceGeometry::Cone(_) => {
                let s = f.surface.as_surface();
                let loops = trim_loops(&f.trim);
                let (mut u0, mut u1, mut v0, mut v1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
                for c in loops.iter().flat_map(|l| &l.curves) {
                    let TrimCurve::Line { from, .. } = *c else {
                        return Err(unsupported("a circle arc in the (u, v) trim of a curved face"));
                    };
                    (u0, u1, v0, v1) = (u0.min(from[0]), u1.max(from[0]), v0.min(from[1]), v1.max(from[1]));
                }
                if !(u1 - u0 > 0.0 && u1 - u0 <= TAU * (1.0 + 1e-12) && v1 > v0) {
                    return Err(unsupported(&format!("trim spans u [{u0}, {u1}], v [{v0}, {v1}]")));
                }
                let surface = revolved_patch(&f.surface, [u0, u1], [v0, v1]).map_err(|e| unsupported(&e))?;
                // Relative tolerance for "constant u / v" in the trim: exact copies in practice.
                let eps = 1e-12 * (1.0 + u1.abs().max(u0.abs()) + v1.abs().max(v0.abs()));
                let wires = loops
                    .iter()
                    .map(|l| {
                        let mut pieces = Vec::new();
                        for c in &l.curves {
                            let TrimCurve::Line { from, to } = *c else { unreachable!("checked above") };
                            let (p0, p1) = (s.point_at(from[0], from[1]), s.point_at(to[0], to[1]));
                            if (from[1] - to[1]).abs() <= eps && (from[0] - to[0]).abs() > eps {
                                let n = arc_pieces(to[0] - from[0]);
                                for k in 0..n {
                                    let a0 = from[0] + (to[0] - from[0]) * k as f64 / n as f64;
                                    let a1 = from[0] + (to[0] - from[0]) * (k + 1) as f64 / n as f64;
                                    pieces.push(Piece::Arc(
                                        s.point_at(a0, from[1]),
                                        s.point_at(0.5 * (a0 + a1), from[1]),
                                        s.point_at(a1, from[1]),
                                    ));
                                }
                            } else {
                                pieces.push(Piece::Line(p0, p1));
                            }
                        }
                        w.wire(&pieces)
                    })
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| unsupported(&e))?;
                tm::Face::try_new(wires, surface).map_err(|e| unsupported(&format!("truck face: {e}")))?
            }
            SurfaceGeometry::Nurbs(n) => {
                let (du, dv) = n.domain();
                match f.trim {
                    Trim::Rect { u, v } if u == du && v == dv => {}
                    _ => return Err(unsupported("a NURBS face trimmed inside its domain")),
                }
                let mut patches = nurbs_faces(n, &mut w).map_err(|e| unsupported(&e))?;
                let Some(last) = patches.pop() else { return Err(unsupported("no truck face")) };
                for face in patches {
                    shell.push(if f.reversed { face.inverse() } else { face });
                }
                last
            }
            SurfaceGeometry::Sphere(_) | SurfaceGeometry::Torus(_) => {
                return Err(unsupported(
                    "truck faces need boundary edges between distinct vertices; a closed sphere or torus face has none",
                ))
            }
        };
        shell.push(if f.reversed { face.inverse() } else { face });
    }
    Ok(shell)
}

/// The truck faces of a NURBS face over its whole domain, bounded by its iso-parameter
/// boundary curves. A face closed in a parameter direction (first and last rows of
/// control points coincide within the weld tolerance, like a swept circle) would use its
/// seam twice in one boundary loop, which truck rejects; it is cut at the mid parameter
/// of that direction into two exact patches (knot insertion to full multiplicity, no
/// geometry change), which share the seam and the cut line as welded edges. The boundary
/// curves running along a closed direction are further cut at their C⁰ joints (interior
/// knots of multiplicity ≥ degree: the quarter points of a 9-point circle), so they weld to
/// the circle arcs of a planar cap, which are cut the same way (at most π/2, see
/// [`arc_pieces`]). A face closed in no direction is one face with four boundary curves.
fn nurbs_faces(n: &NurbsSurface, w: &mut Welder) -> Result<Vec<tm::Face>, String> {
    let (cu, cv) = (n.count_u, n.count_v);
    let h = |i: usize, j: usize| {
        let p = n.control_points[i * cv + j];
        let wt = n.weights.as_ref().map_or(1.0, |w| w[i * cv + j]);
        tm::Vector4::new(p.x * wt, p.y * wt, p.z * wt, wt)
    };
    let net: Vec<Vec<tm::Vector4>> = (0..cu).map(|i| (0..cv).map(|j| h(i, j)).collect()).collect();
    let surface = tm::BSplineSurface::try_new(
        (tm::KnotVec::from(n.knots_u.clone()), tm::KnotVec::from(n.knots_v.clone())),
        net,
    )
    .map_err(|e| format!("truck NURBS: {e}"))?;
    let cp = |i: usize, j: usize| n.control_points[i * cv + j];
    let closed_u = (0..cv).all(|j| (cp(0, j) - cp(cu - 1, j)).norm() <= w.tol);
    let closed_v = (0..cu).all(|i| (cp(i, 0) - cp(i, cv - 1)).norm() <= w.tol);
    let (du, dv) = n.domain();
    let mut patches = vec![surface];
    if closed_u {
        patches = patches
            .into_iter()
            .flat_map(|mut s| {
                let t = s.ucut(0.5 * (du[0] + du[1]));
                [s, t]
            })
            .collect();
    }
    if closed_v {
        patches = patches
            .into_iter()
            .flat_map(|mut s| {
                let t = s.vcut(0.5 * (dv[0] + dv[1]));
                [s, t]
            })
            .collect();
    }
    let mut faces = Vec::with_capacity(patches.len());
    for s in patches {
        // Clamped knots (the cuts leave full multiplicity at the new ends): each boundary
        // iso-curve is a row or column of the net.
        let (ku, kv) = (s.uknot_vec().clone(), s.vknot_vec().clone());
        let net = s.control_points();
        let (nu, nv) = (net.len(), net[0].len());
        let curve = |knots: &tm::KnotVec, cps: Vec<tm::Vector4>| -> Result<tm::NurbsCurve<tm::Vector4>, String> {
            Ok(tm::NurbsCurve::new(tm::BSplineCurve::try_new(knots.clone(), cps).map_err(|e| e.to_string())?))
        };
        let along_u = |j: usize| curve(&ku, (0..nu).map(|i| net[i][j]).collect());
        let along_v = |i: usize| curve(&kv, (0..nv).map(|j| net[i][j]).collect());
        // Counter-clockwise in (u, v): v = v0 forward, u = u1 forward, v = v1 and u = u0 back.
        let sides = [
            (along_u(0)?, closed_u, false),
            (along_v(nu - 1)?, closed_v, false),
            (along_u(nv - 1)?, closed_u, true),
            (along_v(0)?, closed_v, true),
        ];
        let mut pieces = Vec::new();
        for (c, cut, back) in sides {
            let mut segs = if cut { cut_at_joints(c) } else { vec![c] };
            if back {
                segs.reverse();
                segs = segs
                    .into_iter()
                    .map(|c| {
                        let k = c.knot_vec().to_vec();
                        let cps: Vec<tm::Vector4> = c.control_points().iter().rev().copied().collect();
                        reverse_knots(tm::NurbsCurve::new(tm::BSplineCurve::new(c.knot_vec().clone(), cps)), &k)
                    })
                    .collect();
            }
            pieces.extend(segs.into_iter().map(Piece::Nurbs));
        }
        let wire = w.wire(&pieces)?;
        faces.push(
            tm::Face::try_new(vec![wire], tm::Surface::NurbsSurface(tm::NurbsSurface::new(s)))
                .map_err(|e| format!("truck face: {e}"))?,
        );
    }
    Ok(faces)
}

/// A clamped NURBS curve cut at its interior knots of multiplicity ≥ degree (where it
/// passes through a control point and is only C⁰), in order; exact (knot insertion).
fn cut_at_joints(c: tm::NurbsCurve<tm::Vector4>) -> Vec<tm::NurbsCurve<tm::Vector4>> {
    let degree = c.knot_vec().len() - c.control_points().len() - 1;
    let (knots, mult) = c.knot_vec().to_single_multi();
    let mut rest = c;
    let mut out = Vec::new();
    let inner = knots.len().saturating_sub(1);
    for (t, m) in knots.iter().zip(&mult).take(inner).skip(1) {
        if *m >= degree {
            let tail = rest.cut(*t);
            out.push(rest);
            rest = tail;
        }
    }
    out.push(rest);
    out
}

fn tpt(p: Point3) -> tm::Point3 {
    tm::Point3::new(p.x, p.y, p.z)
}

/// Number of equal pieces of at most π/2 an arc of `sweep` is split into; the same
/// rule on both faces of an edge gives the same split points.
fn arc_pieces(sweep: f64) -> usize {
    ((sweep.abs() / FRAC_PI_2 - 1e-9).ceil() as usize).max(1)
}

fn trim_loops(t: &Trim) -> Vec<TrimLoop> {
    match *t {
        Trim::Loops { ref loops } => loops.clone(),
        Trim::Rect { u, v } => {
            let c = [[u[0], v[0]], [u[1], v[0]], [u[1], v[1]], [u[0], v[1]]];
            vec![TrimLoop { curves: (0..4).map(|k| TrimCurve::Line { from: c[k], to: c[(k + 1) % 4] }).collect() }]
        }
    }
}

/// A NURBS curve traversed backwards, its knots mirrored back onto the original domain.
fn reverse_knots(c: tm::NurbsCurve<tm::Vector4>, knots: &[f64]) -> tm::NurbsCurve<tm::Vector4> {
    let (a, b) = (knots[0], knots[knots.len() - 1]);
    let cps = c.control_points().clone();
    let k: Vec<f64> = knots.iter().rev().map(|t| a + b - t).collect();
    tm::NurbsCurve::new(tm::BSplineCurve::new(tm::KnotVec::from(k), cps))
}

/// The exact rational (2, 1) NURBS patch of a cylinder or cone over `u × v` (u the angle,
/// v the height / generator length), natural normal preserved (u, v increasing).
fn revolved_patch(s: &SurfaceGeometry, u: [f64; 2], v: [f64; 2]) -> Result<tm::Surface, String> {
    let (pl, radius_at, height_at): (Placement, Box<dyn Fn(f64) -> f64>, Box<dyn Fn(f64) -> f64>) = match *s {
        SurfaceGeometry::Cylinder(c) => (c.placement, Box::new(move |_| c.radius), Box::new(|v| v)),
        SurfaceGeometry::Cone(c) => {
            let (sa, ca) = c.half_angle.sin_cos();
            (c.placement, Box::new(move |v| c.radius + v * sa), Box::new(move |v| v * ca))
        }
        _ => return Err("not a surface of revolution".into()),
    };
    let n = arc_pieces(u[1] - u[0]);
    let half = (u[1] - u[0]) / (2 * n) as f64;
    let wmid = half.cos();
    let (x, y, z) = (pl.ref_direction, pl.y_direction(), pl.axis);
    let at = |a: f64, v: f64, scale: f64, w: f64| {
        let p = pl.origin + (x * a.cos() + y * a.sin()) * (radius_at(v) * scale) + z * height_at(v);
        tm::Vector4::new(p.x * w, p.y * w, p.z * w, w)
    };
    let mut net = Vec::with_capacity(2 * n + 1);
    for k in 0..=2 * n {
        let a = u[0] + half * k as f64;
        let (sc, w) = if k % 2 == 1 { (1.0 / wmid, wmid) } else { (1.0, 1.0) };
        net.push(vec![at(a, v[0], sc, w), at(a, v[1], sc, w)]);
    }
    let mut ku = vec![0.0; 3];
    for k in 1..n {
        ku.extend([k as f64, k as f64]);
    }
    ku.extend([n as f64; 3]);
    let b = tm::BSplineSurface::try_new((tm::KnotVec::from(ku), tm::KnotVec::from(vec![0.0, 0.0, 1.0, 1.0])), net)
        .map_err(|e| e.to_string())?;
    Ok(tm::Surface::NurbsSurface(tm::NurbsSurface::new(b)))
}

/// One boundary curve of a face before welding.
enum Piece {
    /// Straight segment.
    Line(Point3, Point3),
    /// Circle arc start, mid point, end (at most π/2).
    Arc(Point3, Point3, Point3),
    /// A NURBS curve.
    Nurbs(tm::NurbsCurve<tm::Vector4>),
}

impl Piece {
    fn ends(&self) -> (Point3, Point3, Point3) {
        match self {
            Piece::Line(a, b) => (*a, Point3::from((a.coords + b.coords) / 2.0), *b),
            Piece::Arc(a, m, b) => (*a, *m, *b),
            Piece::Nurbs(c) => {
                let (t0, t1) = c.range_tuple();
                (na(c.subs(t0)), na(c.subs(0.5 * (t0 + t1))), na(c.subs(t1)))
            }
        }
    }
}

/// Shared truck vertices and edges, found by position.
struct Welder {
    tol: f64,
    cells: HashMap<[i64; 3], Vec<usize>>,
    vertices: Vec<(Point3, tm::Vertex)>,
    /// (front index, back index) → edges with their mid points.
    edges: HashMap<(usize, usize), Vec<(Point3, tm::Edge)>>,
}

impl Welder {
    fn cell(&self, p: &Point3) -> [i64; 3] {
        let g = 10.0 * self.tol;
        [(p.x / g).floor() as i64, (p.y / g).floor() as i64, (p.z / g).floor() as i64]
    }

    fn vertex(&mut self, p: Point3) -> usize {
        let c = self.cell(&p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(list) = self.cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        if let Some(&i) = list.iter().find(|&&i| (self.vertices[i].0 - p).norm() <= self.tol) {
                            return i;
                        }
                    }
                }
            }
        }
        self.vertices.push((p, builder::vertex(tpt(p))));
        self.cells.entry(c).or_default().push(self.vertices.len() - 1);
        self.vertices.len() - 1
    }

    fn edge(&mut self, piece: &Piece) -> Result<tm::Edge, String> {
        let (a, m, b) = piece.ends();
        let (ia, ib) = (self.vertex(a), self.vertex(b));
        if ia == ib {
            return Err(format!("a boundary curve from {a:?} to {b:?} closes on itself"));
        }
        let key = (ia.min(ib), ia.max(ib));
        if let Some(list) = self.edges.get(&key) {
            if let Some((_, e)) = list.iter().find(|(mid, _)| (mid - m).norm() <= self.tol) {
                return Ok(if e.front() == &self.vertices[ia].1 { e.clone() } else { e.inverse() });
            }
        }
        let (va, vb) = (&self.vertices[ia].1, &self.vertices[ib].1);
        let e = match piece {
            Piece::Line(..) => builder::line(va, vb),
            Piece::Arc(..) => builder::circle_arc(va, vb, tpt(m)),
            Piece::Nurbs(c) => tm::Edge::try_new(va, vb, tm::Curve::NurbsCurve(c.clone())).map_err(|e| e.to_string())?,
        };
        self.edges.entry(key).or_default().push((m, e.clone()));
        Ok(e)
    }

    fn wire(&mut self, pieces: &[Piece]) -> Result<tm::Wire, String> {
        let mut wire = tm::Wire::new();
        for p in pieces {
            // Zero-length trim curves (coincident corners) carry no edge.
            let (a, _, b) = p.ends();
            if (a - b).norm() <= self.tol && !matches!(p, Piece::Nurbs(_)) {
                continue;
            }
            wire.push_back(self.edge(p)?);
        }
        Ok(wire)
    }
}
