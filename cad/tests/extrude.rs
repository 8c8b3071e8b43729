//! Extrusion of mask profiles: face kinds and orientation, closed tessellations, volumes
//! and areas against closed forms, drafted walls against their analytic geometry, and
//! rejection of invalid profiles.
use mesometry_cad::curve2d::SplineCurve2d;
use mesometry_cad::{
    extrude, extrude_with_info, CadError, ExtrudeOptions, Profile, ProfileEdge, ProfileLoop, ProfileSegment,
};
use mesometry_core::{Model, Point3, Surface, SurfaceGeometry, Vector3};
use std::f64::consts::{PI, TAU};

fn line(a: [f64; 2], b: [f64; 2], f: &str) -> ProfileEdge {
    ProfileEdge::new(ProfileSegment::Line { from: a, to: b }, Some(f))
}

fn arc(c: [f64; 2], r: f64, a0: f64, sweep: f64, f: &str) -> ProfileEdge {
    ProfileEdge::new(ProfileSegment::Arc { center: c, radius: r, start_angle: a0, sweep }, Some(f))
}

/// Axis-aligned rectangle centred at the origin, counter-clockwise.
fn rect(w: f64, h: f64, f: &str) -> ProfileLoop {
    let (x, y) = (w / 2.0, h / 2.0);
    let p = [[-x, -y], [x, -y], [x, y], [-x, y]];
    ProfileLoop { edges: (0..4).map(|i| line(p[i], p[(i + 1) % 4], f)).collect() }
}

fn circle(r: f64, ccw: bool, f: &str) -> ProfileLoop {
    ProfileLoop { edges: vec![arc([0.0, 0.0], r, 0.3, if ccw { TAU } else { -TAU }, f)] }
}

/// Inscribed regular N-gon: area and perimeter.
fn ngon(r: f64, n: usize) -> (f64, f64) {
    let n = n as f64;
    (0.5 * n * r * r * (TAU / n).sin(), 2.0 * n * r * (PI / n).sin())
}

/// Vertices of triangles of `face` at height `z`.
fn ring_vertices(m: &Model, face: usize, z: f64) -> Vec<Point3> {
    let mut idx: Vec<u32> = m
        .mesh
        .triangles
        .iter()
        .zip(&m.mesh.face_ids)
        .filter(|(_, &f)| f as usize == face)
        .flat_map(|(t, _)| *t)
        .filter(|&i| (m.mesh.vertices[i as usize].z - z).abs() < 1e-9)
        .collect();
    idx.sort_unstable();
    idx.dedup();
    idx.iter().map(|&i| m.mesh.vertices[i as usize]).collect()
}

/// For every triangle: the exact outward normal at the centroid's foot point agrees in
/// sign with the triangle normal; vertices, centroid and edge midpoints are within the
/// chordal tolerance of the face surface; sidewall centroids project inside their trim.
fn check_faces(m: &Model, skip_nurbs: bool) {
    check_faces_except(m, skip_nurbs, &[]);
}

/// [`check_faces`] for every triangle except those listed (the slivers of stepped
/// tangent joints, which are checked separately).
fn check_faces_except(m: &Model, skip_nurbs: bool, skip: &[usize]) {
    let tol = m.chordal_tolerance;
    let n_side = m.faces.len() - 2;
    for t in 0..m.mesh.triangles.len() {
        let f = &m.faces[m.mesh.face_ids[t] as usize];
        if skip_nurbs && matches!(f.surface, SurfaceGeometry::Nurbs(_)) || skip.contains(&t) {
            continue;
        }
        let [a, b, c] = m.mesh.triangle(t);
        let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
        let pr = f.project(&centroid);
        let tn = m.mesh.triangle_normal(t);
        assert!(pr.normal.dot(&tn) > 0.0, "triangle {t} on face {} is oriented against its face", m.mesh.face_ids[t]);
        // Vertices lie on the surface up to rounding (coordinates ~10², so ~1e-13);
        // interior points within the chordal tolerance (plus the same rounding).
        for p in [a, b, c] {
            assert!(f.project(&p).signed_distance.abs() < 1e-9, "vertex off face: {p:?}");
        }
        for p in [centroid, Point3::from((a.coords + b.coords) / 2.0), Point3::from((b.coords + c.coords) / 2.0), Point3::from((a.coords + c.coords) / 2.0)] {
            let d = f.project(&p).signed_distance.abs();
            assert!(d <= tol * (1.0 + 1e-9) + 1e-9, "triangle {t} deviates {d} > {tol}");
        }
        if (m.mesh.face_ids[t] as usize) < n_side {
            assert!(f.contains_uv(pr.uv), "centroid of triangle {t} projects outside its face's trim: {:?} {:?}", pr.uv, f.trim);
        }
    }
}

fn square_with_bore() -> Profile {
    // The bore is given counter-clockwise: the extruder must reverse it.
    Profile { loops: vec![rect(400.0, 400.0, "outer"), circle(100.0, true, "bore")] }
}

#[test]
fn square_with_circular_hole() {
    let opts = ExtrudeOptions::default();
    let (m, info) = extrude_with_info(&square_with_bore(), &opts).unwrap();
    let kinds = m.face_kind_counts();
    assert_eq!(kinds.get("plane"), Some(&6));
    assert_eq!(kinds.get("cylinder"), Some(&1));
    assert_eq!(m.faces.len(), 7);
    assert_eq!(info.is_hole, vec![false, true]);
    assert_eq!(info.reversed_loops, vec![false, true]);
    assert!(m.faces[4].reversed, "the bore's outward normal points at the axis");
    let names: Vec<&str> = m.features.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["outer", "bore", "top", "bottom"]);
    assert_eq!(m.feature_name_of_face(4), Some("bore"));
    assert_eq!(m.feature_name_of_face(5), Some("top"));
    assert_eq!(m.feature_name_of_face(6), Some("bottom"));
    let r = m.mesh.check_closed();
    assert!(r.is_closed_and_oriented(), "{r:?}");

    let (side, rad, h, tol) = (400.0, 100.0, 150.0, opts.chordal_tolerance);
    let n = ring_vertices(&m, 4, 0.0).len();
    // The bore is an inscribed n-gon with sagitta ≤ tol.
    assert!(rad * (1.0 - (PI / n as f64).cos()) <= tol * (1.0 + 1e-12));
    let (a_n, p_n) = ngon(rad, n);
    let v = m.mesh.volume();
    // Independent closed form of the tessellated solid (rounding ~1e-16 relative).
    assert!((v - h * (side * side - a_n)).abs() < 1e-9 * v);
    // Against the exact solid: the circle–polygon gap is at most perimeter × sagitta,
    // so 0 < V_mesh − V_exact ≤ h·2πr·tol.
    let v_exact = h * (side * side - PI * rad * rad);
    assert!(v > v_exact && v - v_exact <= h * TAU * rad * tol, "{v} vs {v_exact}");
    // Area: caps gain the gap area (≤ 2πr·tol each), the bore wall loses arc − chord,
    // which sums to ≤ 2π·tol·(2/3) per unit height ≤ 2π·tol.
    let a = m.mesh.area();
    let a_exact = 2.0 * (side * side - PI * rad * rad) + 4.0 * side * h + TAU * rad * h;
    assert!((a - (2.0 * (side * side - a_n) + 4.0 * side * h + p_n * h)).abs() < 1e-9 * a);
    assert!((a - a_exact).abs() <= 2.0 * TAU * rad * tol + h * TAU * tol, "{a} vs {a_exact}");
    check_faces(&m, false);
}

#[test]
fn drafted_annulus_is_a_frustum_shell() {
    let (ro, ri, h, draft) = (300.0, 100.0, 150.0, 1.5f64);
    let mut outer = circle(ro, true, "rim");
    outer.edges[0].draft_deg = draft;
    let mut inner = circle(ri, false, "hub");
    inner.edges[0].draft_deg = draft;
    let opts = ExtrudeOptions { chordal_tolerance: 0.02, ..Default::default() };
    let m = extrude(&Profile { loops: vec![outer, inner] }, &opts).unwrap();
    assert_eq!(m.face_kind_counts().get("cone"), Some(&2));
    assert_eq!(m.face_kind_counts().get("plane"), Some(&2));
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    let d = h * draft.to_radians().tan();
    let (SurfaceGeometry::Cone(co), SurfaceGeometry::Cone(ci)) = (&m.faces[0].surface, &m.faces[1].surface) else {
        panic!("sidewalls are cones")
    };
    // Material inside the rim: it widens going up; the bore narrows (away from material).
    assert!((co.half_angle - draft.to_radians()).abs() < 1e-15);
    assert!((ci.half_angle + draft.to_radians()).abs() < 1e-15);
    assert!(!m.faces[0].reversed && m.faces[1].reversed);

    // Top outline offset = thickness·tan(draft), on every top vertex.
    let top_o = ring_vertices(&m, 0, h);
    let top_i = ring_vertices(&m, 1, h);
    for p in &top_o {
        assert!((p.coords.xy().norm() - (ro + d)).abs() < 1e-9);
    }
    for p in &top_i {
        assert!((p.coords.xy().norm() - (ri - d)).abs() < 1e-9);
    }
    // Every sidewall vertex on its exact cone (rounding of coordinates ~300: < 1e-9).
    for t in 0..m.mesh.triangles.len() {
        let f = m.mesh.face_ids[t] as usize;
        if f < 2 {
            for p in m.mesh.triangle(t) {
                assert!(m.faces[f].project(&p).signed_distance.abs() < 1e-9);
            }
        }
    }
    // Volume: each wall is a frustum of an inscribed regular n-gon (similar, aligned
    // sections, so the prismatoid formula is exact) — and close to the exact cones.
    let (no, ni) = (top_o.len(), top_i.len());
    let frustum = |a1: f64, a2: f64| h / 3.0 * (a1 + a2 + (a1 * a2).sqrt());
    let v_poly = frustum(ngon(ro, no).0, ngon(ro + d, no).0) - frustum(ngon(ri, ni).0, ngon(ri - d, ni).0);
    let v = m.mesh.volume();
    assert!((v - v_poly).abs() < 1e-9 * v, "{v} vs {v_poly}");
    let cone = |r1: f64, r2: f64| PI * h / 3.0 * (r1 * r1 + r1 * r2 + r2 * r2);
    let v_exact = cone(ro, ro + d) - cone(ri, ri - d);
    // Polygon deficit on the outer wall ≤ h·2πR·tol (R the larger radius); the bore's
    // deficit adds volume, bounded the same way.
    let tol = opts.chordal_tolerance;
    assert!((v - v_exact).abs() <= h * TAU * (ro + d) * tol + h * TAU * ri * tol);
    check_faces(&m, false);
}

#[test]
fn drafted_rectangle_has_tilted_planes_at_the_draft_angle() {
    let (w, hh, h, draft) = (300.0, 200.0, 150.0, 3.0f64);
    let mut lp = rect(w, hh, "wall");
    for e in &mut lp.edges {
        e.draft_deg = draft;
    }
    let opts = ExtrudeOptions::default();
    let (m, info) = extrude_with_info(&Profile { loops: vec![lp] }, &opts).unwrap();
    assert_eq!(info.approximate_joints, 0);
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    let a = draft.to_radians();
    let outward = [Vector3::new(0.0, -1.0, 0.0), Vector3::x(), Vector3::y(), Vector3::new(-1.0, 0.0, 0.0)];
    for (k, n_out) in outward.iter().enumerate() {
        let SurfaceGeometry::Plane(p) = &m.faces[k].surface else { panic!("plane") };
        assert!(!m.faces[k].reversed);
        // Closed form: n = cos α·n_out − sin α·z.
        let want = n_out * a.cos() - Vector3::z() * a.sin();
        assert!((p.normal() - want).norm() < 1e-15, "{:?} vs {want:?}", p.normal());
        // Angle between the wall and the vertical = the draft.
        let tilt = p.normal().z.abs().asin();
        assert!((tilt - a).abs() < 1e-14);
    }
    // Top corners by line–line intersection at (±(w/2 + d), ±(h/2 + d)).
    let d = h * a.tan();
    for p in ring_vertices(&m, 4, h) {
        assert!((p.x.abs() - (w / 2.0 + d)).abs() < 1e-12 && (p.y.abs() - (hh / 2.0 + d)).abs() < 1e-12);
    }
    // Prismatoid volume h/6·(A_b + 4 A_mid + A_t), exact for a frustum of a rectangle.
    let area = |g: f64| (w + 2.0 * g) * (hh + 2.0 * g);
    let v = h / 6.0 * (area(0.0) + 4.0 * area(d / 2.0) + area(d));
    assert!((m.mesh.volume() - v).abs() < 1e-9 * v);
    check_faces(&m, false);
}

/// Square plate with a square window holding a round island, an outer loop given
/// clockwise, a keyway bore with drafted walls: orientation from nesting everywhere.
#[test]
fn outward_normals_point_out_of_the_material() {
    let mut cw_outer = rect(600.0, 600.0, "outer");
    cw_outer.edges = cw_outer
        .edges
        .into_iter()
        .rev()
        .map(|mut e| {
            if let ProfileSegment::Line { from, to } = e.segment {
                e.segment = ProfileSegment::Line { from: to, to: from };
            }
            e
        })
        .collect();
    let window = ProfileLoop {
        edges: rect(200.0, 200.0, "window").edges.into_iter().map(|e| e.with_draft(0.7)).collect(),
    };
    let shift = |mut lp: ProfileLoop, dx: f64| {
        for e in &mut lp.edges {
            match &mut e.segment {
                ProfileSegment::Line { from, to } => {
                    from[0] += dx;
                    to[0] += dx;
                }
                ProfileSegment::Arc { center, .. } => center[0] += dx,
                _ => {}
            }
        }
        lp
    };
    let island = shift(circle(50.0, false, "island"), 150.0);
    let window = shift(window, 150.0);
    let bore = shift(keyway_bore(100.0, 80.0, 0.4), -150.0);
    let profile = Profile { loops: vec![cw_outer, window, island, bore] };
    let (m, info) = extrude_with_info(&profile, &ExtrudeOptions::default()).unwrap();
    assert_eq!(info.is_hole, vec![false, true, false, true]);
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    let kinds = m.face_kind_counts();
    assert_eq!(kinds.get("cone"), Some(&1));
    assert_eq!(kinds.get("cylinder"), Some(&1));
    check_faces(&m, false);
    // Volume against the analytic material area × thickness (exact walls except the
    // drafted window and bore: their frustum volumes are computed in closed form).
    let h = 150.0;
    let d = h * 0.4f64.to_radians().tan();
    let dw = h * 0.7f64.to_radians().tan();
    // Window: a hole, so its top is offset into it (it shrinks going up); the
    // prismatoid formula is exact for the square frustum.
    let win = |g: f64| (200.0 - 2.0 * g) * (200.0 - 2.0 * g);
    let v_window = h / 6.0 * (win(0.0) + 4.0 * win(dw / 2.0) + win(dw));
    // Keyway bore: its section area is not polynomial in z; 5-point Gauss–Legendre on
    // the smooth A(z) (relative variation 2 %) is exact far below the bound used.
    let gx = [0.0, 0.538469310105683, -0.538469310105683, 0.906179845938664, -0.906179845938664];
    let gw = [0.568888888888889, 0.478628670499366, 0.478628670499366, 0.236926885056189, 0.236926885056189];
    let v_bore: f64 = (0..5).map(|i| 0.5 * h * gw[i] * keyway_area(100.0, 80.0, d * 0.5 * (gx[i] + 1.0))).sum();
    let v_exact = h * (600.0 * 600.0 + PI * 50.0 * 50.0) - v_window - v_bore;
    // Chordal bound: island perimeter plus bore perimeter, × tol × h.
    let tol = m.chordal_tolerance;
    let bound = h * tol * (TAU * 50.0 + TAU * 100.0);
    assert!((m.mesh.volume() - v_exact).abs() <= bound, "{} vs {v_exact}", m.mesh.volume());
}

/// A bore of radius `r` cut by a flat at distance `c` from its centre (on +y), both
/// drafted, given clockwise or counter-clockwise: the material lies outside.
fn keyway_bore(r: f64, c: f64, draft: f64) -> ProfileLoop {
    // The flat's end points are where y = c: at angles π/2 ∓ φ, φ = acos(c/r).
    let phi = (c / r).acos();
    let (a_end, a_start) = (PI / 2.0 - phi, PI / 2.0 + phi);
    let p = |a: f64| [r * a.cos(), r * a.sin()];
    ProfileLoop {
        edges: vec![
            arc([0.0, 0.0], r, a_start, TAU - 2.0 * phi, "inner hub").with_draft(draft),
            line(p(a_end), p(a_start), "keyway flat").with_draft(draft),
        ],
    }
}

/// Area of the keyway bore with every wall moved by `g` into the hole (the top of a
/// drafted hole, which shrinks away from the material): circle radius r − g minus the
/// segment beyond the flat moved to c − g.
fn keyway_area(r: f64, c: f64, g: f64) -> f64 {
    let (r, c) = (r - g, c - g);
    let half = (c / r).acos();
    PI * r * r - (r * r * half - c * (r * r - c * c).sqrt())
}

/// The side edges where the drafted keyway flat meets the drafted bore cone are
/// polylines in the cone's parameter space through exact points of the plane–cone
/// intersection; measure how far they are from that curve, against a single straight
/// (u, v) segment (documented in the module docs).
#[test]
fn drafted_joint_edge_follows_the_true_intersection() {
    let (r, c, h, draft) = (100.0, 80.0, 150.0, 0.4f64);
    let profile = Profile { loops: vec![rect(400.0, 400.0, "outer"), keyway_bore(r, c, draft)] };
    let m = extrude(&profile, &ExtrudeOptions::default()).unwrap();
    let SurfaceGeometry::Cone(cone) = &m.faces[4].surface else { panic!("cone") };
    let mesometry_core::Trim::Loops { loops } = &m.faces[4].trim else { panic!("polygon trim") };
    let g = h * draft.to_radians().tan();
    // True edge at height z: on the circle of radius r − z·tanα and on the flat's line
    // y = c − z·tanα (both move into the hole), on the side (sign of x) of p.
    let truth = |p: Point3| {
        let (rz, yz) = (r - p.z * g / h, c - p.z * g / h);
        Point3::new((rz * rz - yz * yz).sqrt() * p.x.signum(), yz, p.z)
    };
    let dev = |a: [f64; 2], b: [f64; 2]| {
        (0..=50)
            .map(|k| {
                let s = k as f64 / 50.0;
                let p = cone.point_at(a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]));
                (p - truth(p)).norm()
            })
            .fold(0.0f64, f64::max)
    };
    let pts: Vec<[f64; 2]> = loops[0].curves.iter().map(|c| c.start()).collect();
    let sides: Vec<([f64; 2], [f64; 2])> = (0..pts.len())
        .map(|i| (pts[i], pts[(i + 1) % pts.len()]))
        .filter(|(a, b)| (a[1] - b[1]).abs() > 1e-9)
        .collect();
    assert_eq!(sides.len(), 16, "two sides of 8 pieces each");
    let worst = sides.iter().map(|&(a, b)| dev(a, b)).fold(0.0f64, f64::max);
    // The same corners joined by one straight (u, v) segment.
    let corners: Vec<&[f64; 2]> = pts.iter().filter(|p| p[1] == 0.0 || (p[1] - g.hypot(h)).abs() < 1e-9).collect();
    let (lo, hi) = (corners.iter().map(|p| p[0]).fold(f64::MAX, f64::min), corners.iter().map(|p| p[0]).fold(f64::MIN, f64::max));
    let top_lo = corners.iter().filter(|p| p[1] > 0.0).map(|p| p[0]).fold(f64::MAX, f64::min);
    let top_hi = corners.iter().filter(|p| p[1] > 0.0).map(|p| p[0]).fold(f64::MIN, f64::max);
    let single = dev([lo, 0.0], [top_lo, g.hypot(h)]).max(dev([hi, 0.0], [top_hi, g.hypot(h)]));
    eprintln!("joint edge vs true plane-cone edge: 1 straight piece {single:.3e} um, 8 pieces {worst:.3e} um");
    // Piecewise-linear interpolation error scales with the piece length squared:
    // ≤ single/8², with 1.5× for the variation of the curvature along the edge.
    assert!(worst <= 1.5 * single / 64.0 + 1e-12, "{worst} vs {single}");
    assert!(worst < 1e-4);
}

#[test]
fn spline_edge_becomes_a_ruled_nurbs_sidewall() {
    // D shape: a straight base and a cubic Bézier arch.
    let cps = [[100.0, 0.0], [100.0, 133.0], [-100.0, 133.0], [-100.0, 0.0]];
    let spline = ProfileEdge::new(
        ProfileSegment::Spline {
            degree: 3,
            knots: vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0],
            control_points: cps.to_vec(),
            weights: None,
        },
        Some("arch"),
    );
    let profile = Profile { loops: vec![ProfileLoop { edges: vec![line([-100.0, 0.0], [100.0, 0.0], "base"), spline] }] };
    let opts = ExtrudeOptions::default();
    let m = extrude(&profile, &opts).unwrap();
    assert_eq!(m.face_kind_counts().get("nurbs"), Some(&1));
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    // Area enclosed by the Bézier and the base by Green's theorem, ∮ x dy, with the
    // Bernstein form written out (degree-5 integrand: 3-point Gauss is exact).
    let bez = |t: f64| {
        let s = 1.0 - t;
        let b = [s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t];
        let db = [-3.0 * s * s, 3.0 * s * s - 6.0 * s * t, 6.0 * s * t - 3.0 * t * t, 3.0 * t * t];
        let x: f64 = (0..4).map(|i| b[i] * cps[i][0]).sum();
        let dy: f64 = (0..4).map(|i| db[i] * cps[i][1]).sum();
        x * dy
    };
    let (g, w) = ([-(0.6f64).sqrt(), 0.0, 0.6f64.sqrt()], [5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0]);
    let area: f64 = (0..3).map(|i| 0.5 * w[i] * bez(0.5 * (g[i] + 1.0))).sum();
    let v_exact = area * 150.0;
    // The arch is convex, its chords inside: 0 ≤ V_exact − V_mesh ≤ h·length·tol
    // (length ≤ control polygon 466 µm).
    let v = m.mesh.volume();
    assert!(v < v_exact && v_exact - v <= 150.0 * 466.0 * opts.chordal_tolerance, "{v} vs {v_exact}");
    // The ruled surface through the curve: S(u, v) = (C(u), v), checked against the
    // Bézier evaluated independently.
    let SurfaceGeometry::Nurbs(s) = &m.faces[1].surface else { panic!("nurbs") };
    for k in 0..=10 {
        let t = k as f64 / 10.0;
        let sv = 1.0 - t;
        let b = [sv * sv * sv, 3.0 * sv * sv * t, 3.0 * sv * t * t, t * t * t];
        let x: f64 = (0..4).map(|i| b[i] * cps[i][0]).sum();
        let y: f64 = (0..4).map(|i| b[i] * cps[i][1]).sum();
        let p = s.point_at(t, 75.0);
        assert!((p - Point3::new(x, y, 75.0)).norm() < 1e-12);
        // Natural normal S_u × S_v points out of the D (away from its centroid).
        let n = s.normal_at(t, 75.0).unwrap();
        assert!(n.dot(&(Vector3::new(x, y - 50.0, 0.0))) > 0.0);
    }
    check_faces(&m, false);
    // The de Boor evaluation of the profile curve agrees too.
    let c = SplineCurve2d::try_new(3, vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0], cps.to_vec(), None).unwrap();
    assert!((c.point(0.5)[1] - 99.75).abs() < 1e-12);
}

#[test]
fn features_are_ordered_by_first_appearance() {
    let mut lp = rect(100.0, 100.0, "b");
    lp.edges[1].feature = Some("a".into());
    lp.edges[2].feature = None;
    let opts = ExtrudeOptions { top_feature: None, name: "plate".into(), ..Default::default() };
    let m = extrude(&Profile { loops: vec![lp] }, &opts).unwrap();
    let names: Vec<&str> = m.features.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["b", "a", "bottom"]);
    assert_eq!(m.faces[2].feature, None);
    assert_eq!(m.faces[4].feature, None);
    assert_eq!(m.name, "plate");
    assert_eq!(m.chordal_tolerance, 0.05);
}

#[test]
fn invalid_profiles_are_rejected() {
    let o = ExtrudeOptions::default();
    let inv = |p: &Profile, o: &ExtrudeOptions| matches!(extrude(p, o), Err(CadError::InvalidProfile(_)));
    assert!(inv(&Profile::default(), &o), "no loops");
    // Open loop: last edge stops short.
    let mut open = rect(100.0, 100.0, "s");
    open.edges[3].segment = ProfileSegment::Line { from: [-50.0, 50.0], to: [-50.0, -49.0] };
    assert!(inv(&Profile { loops: vec![open] }, &o), "open loop");
    // Zero-length edge.
    let mut zero = rect(100.0, 100.0, "s");
    zero.edges.insert(1, line([50.0, -50.0], [50.0, -50.0], "z"));
    assert!(inv(&Profile { loops: vec![zero] }, &o), "zero-length edge");
    let mut zr = circle(10.0, true, "c");
    zr.edges[0].segment = ProfileSegment::Arc { center: [0.0, 0.0], radius: 0.0, start_angle: 0.0, sweep: TAU };
    assert!(inv(&Profile { loops: vec![zr] }, &o), "zero radius");
    // Two overlapping squares.
    let mut b = rect(100.0, 100.0, "s");
    for e in &mut b.edges {
        if let ProfileSegment::Line { from, to } = &mut e.segment {
            from[0] += 50.0;
            to[0] += 50.0;
        }
    }
    assert!(inv(&Profile { loops: vec![rect(100.0, 100.0, "s"), b] }, &o), "crossing loops");
    // Bow tie.
    let bow = ProfileLoop {
        edges: vec![
            line([0.0, 0.0], [10.0, 10.0], "s"),
            line([10.0, 10.0], [10.0, 0.0], "s"),
            line([10.0, 0.0], [0.0, 10.0], "s"),
            line([0.0, 10.0], [0.0, 0.0], "s"),
        ],
    };
    assert!(inv(&Profile { loops: vec![bow] }, &o), "self-intersecting loop");
    let nan = ProfileLoop { edges: vec![line([0.0, 0.0], [f64::NAN, 0.0], "s")] };
    assert!(inv(&Profile { loops: vec![nan] }, &o), "non-finite");
    // Heights and tolerance.
    let sq = Profile { loops: vec![rect(100.0, 100.0, "s")] };
    for (zb, zt, tol) in [(0.0, 0.0, 0.05), (10.0, 5.0, 0.05), (0.0, 150.0, 0.0), (0.0, f64::INFINITY, 0.05)] {
        let o = ExtrudeOptions { z_bottom: zb, z_top: zt, chordal_tolerance: tol, ..Default::default() };
        assert!(matches!(extrude(&sq, &o), Err(CadError::InvalidParameter(_))), "{zb} {zt} {tol}");
    }
    // A draft so large that the top of a hole closes.
    let mut tiny = circle(1.0, false, "c");
    tiny.edges[0].draft_deg = 45.0;
    assert!(extrude(&Profile { loops: vec![rect(100.0, 100.0, "s"), tiny] }, &o).is_err());
    // Draft on a spline.
    let spl = ProfileEdge::new(
        ProfileSegment::Spline {
            degree: 2,
            knots: vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0],
            control_points: vec![[10.0, 0.0], [0.0, 10.0], [-10.0, 0.0]],
            weights: None,
        },
        None,
    )
    .with_draft(1.0);
    let d = ProfileLoop { edges: vec![line([-10.0, 0.0], [10.0, 0.0], "s"), spl] };
    assert!(matches!(extrude(&Profile { loops: vec![d] }, &o), Err(CadError::Unsupported(_))));
}

/// A gear-sized profile: a 1860-facet toothed outline (drafted), six drafted round web
/// holes and a keyway bore. Closed, oriented, and its volume equals the analytic one
/// within the chordal bound; fast enough for the gear builder.
#[test]
fn gear_sized_profile_extrudes_closed() {
    let (teeth, facets, h) = (62usize, 30usize, 150.0);
    let n = teeth * facets;
    let pts: Vec<[f64; 2]> = (0..n)
        .map(|i| {
            let a = TAU * i as f64 / n as f64;
            // Tooth-like radial modulation between 300 and 332 µm.
            let r = 316.0 + 16.0 * (teeth as f64 * a).sin();
            [r * a.cos(), r * a.sin()]
        })
        .collect();
    let outer = ProfileLoop {
        edges: (0..n).map(|i| line(pts[i], pts[(i + 1) % n], "gear profile").with_draft(0.2)).collect(),
    };
    let mut loops = vec![outer, keyway_bore(100.0, 80.0, 0.4)];
    for k in 0..6 {
        let a = TAU * k as f64 / 6.0;
        let c = [200.0 * a.cos(), 200.0 * a.sin()];
        loops.push(ProfileLoop { edges: vec![arc(c, 40.0, 0.0, -TAU, "web hole").with_draft(0.3)] });
    }
    let t0 = std::time::Instant::now();
    let (m, info) = extrude_with_info(&Profile { loops }, &ExtrudeOptions::default()).unwrap();
    let elapsed = t0.elapsed();
    eprintln!("gear-sized extrusion: {} faces, {} triangles in {elapsed:?}", m.faces.len(), m.mesh.triangles.len());
    assert_eq!(m.faces.len(), n + 2 + 6 + 2);
    assert_eq!(info.approximate_joints, 0);
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    // Volume: the toothed wall is a frustum of a polygon grown by d = h·tan 0.2° along
    // every edge normal; its section area A(s) is quadratic in the offset s
    // (A + P·s + c·s² with c = Σ tan(θ_i/2) over turning angles), so Simpson is exact —
    // evaluated here from the mesh-independent offset polygon by the shoelace formula.
    let offset_area = |s: f64| {
        let off: Vec<[f64; 2]> = (0..n)
            .map(|i| {
                // Intersection of the offset lines of edges i−1 and i at vertex i.
                let (p, q, r) = (pts[(i + n - 1) % n], pts[i], pts[(i + 1) % n]);
                let nrm = |a: [f64; 2], b: [f64; 2]| {
                    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                    let l = dx.hypot(dy);
                    [dy / l, -dx / l]
                };
                let (n1, n2) = (nrm(p, q), nrm(q, r));
                let k = s / (1.0 + n1[0] * n2[0] + n1[1] * n2[1]);
                [q[0] + k * (n1[0] + n2[0]), q[1] + k * (n1[1] + n2[1])]
            })
            .collect();
        0.5 * (0..n).map(|i| off[i][0] * off[(i + 1) % n][1] - off[(i + 1) % n][0] * off[i][1]).sum::<f64>()
    };
    let d = h * 0.2f64.to_radians().tan();
    let v_outer = h / 6.0 * (offset_area(0.0) + 4.0 * offset_area(d / 2.0) + offset_area(d));
    let dh = h * 0.3f64.to_radians().tan();
    let v_holes = 6.0 * PI * h / 3.0 * (40.0 * 40.0 + 40.0 * (40.0 - dh) + (40.0 - dh).powi(2));
    let db = h * 0.4f64.to_radians().tan();
    let gx = [0.0, 0.538469310105683, -0.538469310105683, 0.906179845938664, -0.906179845938664];
    let gw = [0.568888888888889, 0.478628670499366, 0.478628670499366, 0.236926885056189, 0.236926885056189];
    let v_bore: f64 = (0..5).map(|i| 0.5 * h * gw[i] * keyway_area(100.0, 80.0, db * 0.5 * (gx[i] + 1.0))).sum();
    let v_exact = v_outer - v_holes - v_bore;
    // Only the holes and the bore are curved: chordal bound h·tol·(their perimeters).
    let bound = h * m.chordal_tolerance * (6.0 * TAU * 40.0 + TAU * 100.0);
    let v = m.mesh.volume();
    assert!((v - v_exact).abs() <= bound, "{v} vs {v_exact} (bound {bound})");
    check_faces(&m, false);
}

// ---- Tangent joints with different drafts.

/// A boundary piece of a section outline, for areas by Green's theorem.
enum Piece {
    Line([f64; 2], [f64; 2]),
    /// Centre, radius, start angle, counter-clockwise sweep.
    Arc([f64; 2], f64, f64, f64),
}

/// ½∮(x dy − y dx) of a closed outline; with `chords`, every arc (in order) is replaced by
/// the inscribed polyline of that many equal chords.
fn outline_area(pieces: &[Piece], chords: Option<&[usize]>) -> f64 {
    let cross = |a: [f64; 2], b: [f64; 2]| a[0] * b[1] - a[1] * b[0];
    let mut arc_index = 0;
    pieces
        .iter()
        .map(|p| match *p {
            Piece::Line(a, b) => 0.5 * cross(a, b),
            Piece::Arc(c, r, a0, sw) => {
                let q = |a: f64| [c[0] + r * a.cos(), c[1] + r * a.sin()];
                let area = match chords {
                    None => 0.5 * (r * r * sw + cross(c, [q(a0 + sw)[0] - q(a0)[0], q(a0 + sw)[1] - q(a0)[1]])),
                    Some(m) => {
                        let m = m[arc_index];
                        (0..m).map(|i| 0.5 * cross(q(a0 + sw * i as f64 / m as f64), q(a0 + sw * (i + 1) as f64 / m as f64))).sum()
                    }
                };
                arc_index += 1;
                area
            }
        })
        .sum()
}

/// A quarter disk of radius `r` (square corner at the origin) whose two round corners are
/// filleted with radius `rho`, counter-clockwise: line along +x, fillet (tangent to the
/// line), the big arc (internally tangent to both fillets), fillet, line down the y axis.
/// Drafts: `dl` on the lines, `df` on the fillets, `dr` on the big arc.
struct FilletedQuarterDisk {
    r: f64,
    rho: f64,
    /// x of the fillet's tangent point on the x axis (and y of the other on the y axis).
    cx: f64,
    /// Polar angle of the first fillet's centre (and of its tangent point on the big arc).
    phi: f64,
}

impl FilletedQuarterDisk {
    fn new(r: f64, rho: f64) -> Self {
        let cx = ((r - rho).powi(2) - rho * rho).sqrt();
        FilletedQuarterDisk { r, rho, cx, phi: rho.atan2(cx) }
    }

    fn profile(&self, dl: f64, df: f64, dr: f64) -> Profile {
        let (r, rho, cx, phi) = (self.r, self.rho, self.cx, self.phi);
        Profile {
            loops: vec![ProfileLoop {
                edges: vec![
                    line([0.0, 0.0], [cx, 0.0], "x side").with_draft(dl),
                    arc([cx, rho], rho, -PI / 2.0, phi + PI / 2.0, "fillet").with_draft(df),
                    arc([0.0, 0.0], r, phi, PI / 2.0 - 2.0 * phi, "round").with_draft(dr),
                    arc([rho, cx], rho, PI / 2.0 - phi, PI / 2.0 + phi, "fillet").with_draft(df),
                    line([0.0, cx], [0.0, 0.0], "y side").with_draft(dl),
                ],
            }],
        }
    }
}

/// Extrudes the filleted quarter disk with drafts `dl` (lines), `df` (fillets), `dr`
/// (big arc), all four tangent joints stepped (`dl`, `dr` ≠ `df`), and checks it against
/// closed forms: step widths, sliver placement, faces, top trim, volume.
fn check_stepped_quarter_disk(dl: f64, df: f64, dr: f64) {
    let q = FilletedQuarterDisk::new(100.0, 10.0);
    let h = 150.0;
    let opts = ExtrudeOptions::default();
    let (m, info) = extrude_with_info(&q.profile(dl, df, dr), &opts).unwrap();
    assert!(m.mesh.check_closed().is_closed_and_oriented(), "{:?}", m.mesh.check_closed());
    assert_eq!(info.approximate_joints, 0);
    let tan = |deg: f64| deg.to_radians().tan();
    // Joints line–fillet, fillet–round, round–fillet, fillet–line are stepped; the
    // square corner is an ordinary line–line intersection.
    let pairs: Vec<[usize; 2]> = info.tangent_steps.iter().map(|s| s.faces).collect();
    assert_eq!(pairs, [[0, 1], [1, 2], [2, 3], [3, 4]]);
    let drafts = [dl, df, dr, df, dl];
    let slivers: Vec<usize> = info.tangent_steps.iter().map(|s| s.triangle).collect();
    for s in &info.tangent_steps {
        let (d0, d1) = (drafts[s.faces[0]], drafts[s.faces[1]]);
        let width = h * (tan(d0) - tan(d1)).abs();
        assert_eq!(s.loop_index, 0);
        // Rounding of the offset points (coordinates ~10²): ~1e-14.
        assert!((s.width - width).abs() < 1e-12, "{} vs {width}", s.width);
        // The wall further out (the more drafted one) takes the sliver.
        assert_eq!(s.sliver_face, if d1 > d0 { s.faces[1] } else { s.faces[0] });
        assert_eq!(m.mesh.face_ids[s.triangle] as usize, s.sliver_face);
        let [b, t1, t0] = m.mesh.triangle(s.triangle);
        let sd = |face: usize, p: Point3| m.faces[face].project(&p).signed_distance.abs();
        // Bottom vertex on both walls, each top vertex on its own wall (rounding < 1e-9).
        assert!(b.z.abs() < 1e-12 && (t0.z - h).abs() < 1e-12 && (t1.z - h).abs() < 1e-12);
        for (p, face) in [(b, s.faces[0]), (b, s.faces[1]), (t0, s.faces[0]), (t1, s.faces[1])] {
            assert!(sd(face, p) < 1e-9, "{p:?} off face {face} by {}", sd(face, p));
        }
        // The foreign vertex is width·cos(draft) off the sliver's face (the distance
        // to the wall's generator in the meridian / normal plane): the documented
        // approximation, ≤ width.
        let foreign = if s.sliver_face == s.faces[0] { t1 } else { t0 };
        let d = sd(s.sliver_face, foreign);
        let want = width * d0.max(d1).to_radians().cos();
        assert!((d - want).abs() < 1e-9 && d <= width, "{d} vs {want}");
        // A vertical triangle of area h·width/2.
        let n = (t1 - b).cross(&(t0 - b));
        assert!(n.z.abs() < 1e-9 * n.norm());
        assert!((0.5 * n.norm() - 0.5 * h * width).abs() < 1e-9);
    }
    check_faces_except(&m, false, &slivers);
    // The top trim bridges each step with one line of the step's width.
    let mesometry_core::Trim::Loops { loops } = &m.faces[info.top_face].trim else { panic!("loops") };
    let bridges = loops[0]
        .curves
        .iter()
        .filter(|c| {
            let (a, b) = (c.start(), c.end());
            let len = (a[0] - b[0]).hypot(a[1] - b[1]);
            matches!(c, mesometry_core::TrimCurve::Line { .. }) && info.tangent_steps.iter().any(|s| (len - s.width).abs() < 1e-9)
        })
        .count();
    assert_eq!(bridges, 4);

    // Sections at height fraction f: every wall offset by its own f·h·tan α, the arcs
    // keep their angles (the steps are radial), the square corner at (−o_l, −o_l).
    let (rho, r, cx, phi) = (q.rho, q.r, q.cx, q.phi);
    let off = |deg: f64, f: f64| f * h * tan(deg);
    let section = |f: f64, chords: Option<&[usize]>| {
        let (ol, of, or) = (off(dl, f), off(df, f), off(dr, f));
        let (rf, rr) = (rho + of, r + or);
        let on = |c: [f64; 2], rad: f64, a: f64| [c[0] + rad * a.cos(), c[1] + rad * a.sin()];
        let (c1, c2) = ([cx, rho], [rho, cx]);
        let corner = [-ol, -ol];
        outline_area(
            &[
                Piece::Line(corner, [cx, -ol]),
                Piece::Line([cx, -ol], [cx, -of]),
                Piece::Arc(c1, rf, -PI / 2.0, phi + PI / 2.0),
                Piece::Line(on(c1, rf, phi), on([0.0; 2], rr, phi)),
                Piece::Arc([0.0, 0.0], rr, phi, PI / 2.0 - 2.0 * phi),
                Piece::Line(on([0.0; 2], rr, PI / 2.0 - phi), on(c2, rf, PI / 2.0 - phi)),
                Piece::Arc(c2, rf, PI / 2.0 - phi, PI / 2.0 + phi),
                Piece::Line([-of, cx], [-ol, cx]),
                Piece::Line([-ol, cx], corner),
            ],
            chords,
        )
    };
    // A(f) is quadratic in f (radii and line offsets are linear in it): Simpson is exact.
    let simpson = |a: &dyn Fn(f64) -> f64| h / 6.0 * (a(0.0) + 4.0 * a(0.5) + a(1.0));
    // The tessellated solid: each arc wall a frustum of the inscribed polyline with the
    // mesh's chord count (top angles equal bottom ones), the slivers closing the steps.
    let chords: Vec<usize> = [1, 2, 3].iter().map(|&f| ring_vertices(&m, f, 0.0).len() - 1).collect();
    let v_poly = simpson(&|f| section(f, Some(&chords)));
    let v_exact = simpson(&|f| section(f, None));
    let v = m.mesh.volume();
    eprintln!(
        "stepped quarter disk {dl}°/{df}°/{dr}°: widths {:?} µm, V_mesh − V_poly = {:.2e}, V_exact − V_mesh = {:.3} µm³",
        info.tangent_steps.iter().map(|s| s.width).collect::<Vec<_>>(),
        v - v_poly,
        v_exact - v
    );
    // Same solid: rounding only (~1e-16 relative per triangle).
    assert!((v - v_poly).abs() < 1e-9 * v, "{v} vs {v_poly}");
    // Inscribed convex arcs: 0 < deficit ≤ h·tol·(arc length at the top).
    let tol = opts.chordal_tolerance;
    let arc_top = 2.0 * (rho + off(df, 1.0)) * (PI / 2.0 + phi) + (r + off(dr, 1.0)) * (PI / 2.0 - 2.0 * phi);
    assert!(v < v_exact && v_exact - v <= h * tol * arc_top, "{v} vs {v_exact}");
}

/// Fillets drafted less than their tangent neighbours (0.2° against 0.3°): the offset
/// fillet circle lies strictly inside the offset line's half plane and the offset big
/// circle — the carriers do not meet (the case that used to leave the top trim open).
#[test]
fn tangent_joints_with_nested_offset_carriers_are_stepped() {
    let (dl, df, dr) = (0.3, 0.2, 0.3);
    // Nested: fillet circle radius ρ + o_f < distance ρ + o_l of its centre from the
    // offset line, and R + o_r − (ρ + o_f) > R − ρ, the centre distance.
    assert!(df < dl && df < dr);
    check_stepped_quarter_disk(dl, df, dr);
    let w = 150.0 * (0.3f64.to_radians().tan() - 0.2f64.to_radians().tan());
    eprintln!("0.3° against 0.2° over 150 µm: step width {w:.4} µm");
    assert!((w - 0.2618).abs() < 1e-4, "the documented ≈ 0.26 µm");
}

/// Fillets drafted more than their tangent neighbours (0.3° against 0.2°, the LIGA
/// gear's window fillets against its web ring in Table 4): the offset carriers cross,
/// 2.3 µm either side of the joint; stepped all the same (see the module docs).
#[test]
fn tangent_joints_with_crossing_offset_carriers_are_stepped() {
    let (dl, df, dr) = (0.2, 0.3, 0.2);
    assert!(df > dl && df > dr);
    check_stepped_quarter_disk(dl, df, dr);
    // Mixed signs around one fillet: line above, big arc below.
    check_stepped_quarter_disk(0.1, 0.3, 0.5);
}

/// Collinear line edges with different drafts, both signs of the difference: stepped,
/// all planar, so the tessellation is the exact solid.
#[test]
fn collinear_edges_with_different_drafts_are_stepped_exactly() {
    let (x, y, h) = (150.0, 100.0, 150.0);
    let (a, b, c) = (0.1f64, 0.3f64, 0.2f64);
    let edges = vec![
        line([-x, -y], [0.0, -y], "s").with_draft(a),
        line([0.0, -y], [x, -y], "s").with_draft(b),
        line([x, -y], [x, y], "s").with_draft(c),
        line([x, y], [0.0, y], "s").with_draft(b),
        line([0.0, y], [-x, y], "s").with_draft(a),
        line([-x, y], [-x, -y], "s").with_draft(c),
    ];
    let (m, info) = extrude_with_info(&Profile { loops: vec![ProfileLoop { edges }] }, &ExtrudeOptions::default()).unwrap();
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    assert_eq!(info.approximate_joints, 0);
    let pairs: Vec<([usize; 2], usize)> = info.tangent_steps.iter().map(|s| (s.faces, s.sliver_face)).collect();
    assert_eq!(pairs, [([0, 1], 1), ([3, 4], 3)]);
    let o = |deg: f64, f: f64| f * h * deg.to_radians().tan();
    for s in &info.tangent_steps {
        assert!((s.width - (o(b, 1.0) - o(a, 1.0))).abs() < 1e-12);
    }
    let slivers: Vec<usize> = info.tangent_steps.iter().map(|s| s.triangle).collect();
    check_faces_except(&m, false, &slivers);
    // Section at fraction f: the offset lines' corners and the two steps; quadratic in f.
    let area = |f: f64| {
        let (oa, ob, oc) = (o(a, f), o(b, f), o(c, f));
        let p = [
            [-x - oc, -y - oa],
            [0.0, -y - oa],
            [0.0, -y - ob],
            [x + oc, -y - ob],
            [x + oc, y + ob],
            [0.0, y + ob],
            [0.0, y + oa],
            [-x - oc, y + oa],
        ];
        0.5 * (0..8).map(|i| p[i][0] * p[(i + 1) % 8][1] - p[(i + 1) % 8][0] * p[i][1]).sum::<f64>()
    };
    let v_exact = h / 6.0 * (area(0.0) + 4.0 * area(0.5) + area(1.0));
    assert!((m.mesh.volume() - v_exact).abs() < 1e-9 * v_exact, "{} vs {v_exact}", m.mesh.volume());
}

/// The LIGA gear with all of the paper's Table 4 sidewall angles: the window fillets
/// (web arm, 0.3°) meet the web ring (0.2°) tangentially at the 10 stepped joints, the
/// outer hub (0.3°) and the arm lines (0.3°) with equal drafts; every other triangle is
/// on its face within the chordal tolerance.
#[test]
fn table_4_gear_steps_only_where_the_fillets_meet_the_web_ring() {
    use mesometry_cad::gear::{gear_profile, GearParams};
    let p = GearParams {
        inner_hub_draft_deg: 0.4,
        outer_hub_draft_deg: 0.3,
        web_ring_draft_deg: 0.2,
        web_arm_draft_deg: 0.3,
        keyway_flat_draft_deg: 0.1,
        ..Default::default()
    };
    let profile = gear_profile(&p).unwrap();
    let opts = ExtrudeOptions { z_top: p.thickness, chordal_tolerance: p.chordal_tolerance, ..Default::default() };
    let (m, info) = extrude_with_info(&profile, &opts).unwrap();
    assert!(m.mesh.check_closed().is_closed_and_oriented());
    assert_eq!(info.approximate_joints, 0);
    let width = p.thickness * (0.3f64.to_radians().tan() - 0.2f64.to_radians().tan());
    assert_eq!(info.tangent_steps.len(), 2 * p.web_arms);
    for s in &info.tangent_steps {
        let names: Vec<Option<&str>> = s.faces.iter().map(|&f| m.feature_name_of_face(f)).collect();
        assert!(names.contains(&Some("web arm")) && names.contains(&Some("web ring")), "{names:?}");
        // The fillet (0.3°, offset further into the window) takes the sliver.
        assert_eq!(m.feature_name_of_face(s.sliver_face), Some("web arm"));
        assert!((s.width - width).abs() < 1e-12, "{} vs {width}", s.width);
    }
    let slivers: Vec<usize> = info.tangent_steps.iter().map(|s| s.triangle).collect();
    check_faces_except(&m, false, &slivers);
}
