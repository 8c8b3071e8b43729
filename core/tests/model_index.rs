//! The model index against closed-form truth: a box of six trimmed plane faces and a
//! cylinder with caps (two half-cylinder faces, one of them trimmed across the ±π seam, a
//! top cap trimmed by 64 arcs — the bucket-grid path — and a bottom cap trimmed by one
//! full arc), for random points inside and outside, near edges and corners.
//!
//! Tolerance: coordinates are ≤ 100 µm, the projections are closed forms and the trim
//! fallback either closed form (planes) or Newton's method converged to machine precision
//! (cylinders), so every distance is exact to ~1e-13 µm; 1e-9 µm leaves four orders of
//! magnitude for rounding and still catches any real error (a wrong face or a wrong
//! boundary point is off by far more).
use mesometry_core::index::ModelIndex;
use mesometry_core::register::ClosestFace;
use mesometry_core::{Cylinder, Face, Model, Placement, Plane, Point3, Trim, TriMesh, TrimCurve, TrimLoop, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

const TOL: f64 = 1e-9;

/// Box [0, A] × [0, B] × [0, C].
const A: f64 = 40.0;
const B: f64 = 30.0;
const C: f64 = 20.0;

/// The box's faces in the order −x, +x, −y, +y, −z, +z: for each, the outward normal, a
/// corner on it and the face's four corners counter-clockwise seen from outside.
fn box_faces() -> Vec<(Vector3, [Point3; 4])> {
    let p = |x: f64, y: f64, z: f64| Point3::new(x, y, z);
    vec![
        (-Vector3::x(), [p(0., 0., 0.), p(0., 0., C), p(0., B, C), p(0., B, 0.)]),
        (Vector3::x(), [p(A, 0., 0.), p(A, B, 0.), p(A, B, C), p(A, 0., C)]),
        (-Vector3::y(), [p(0., 0., 0.), p(A, 0., 0.), p(A, 0., C), p(0., 0., C)]),
        (Vector3::y(), [p(0., B, 0.), p(0., B, C), p(A, B, C), p(A, B, 0.)]),
        (-Vector3::z(), [p(0., 0., 0.), p(0., B, 0.), p(A, B, 0.), p(A, 0., 0.)]),
        (Vector3::z(), [p(0., 0., C), p(A, 0., C), p(A, B, C), p(0., B, C)]),
    ]
}

fn box_model() -> Model {
    let mut faces = Vec::new();
    let mut mesh = TriMesh::default();
    for (k, (n, corners)) in box_faces().into_iter().enumerate() {
        // Frame at the face's centre, reference direction along its first edge.
        let centre = Point3::from(corners.iter().fold(Vector3::zeros(), |s, c| s + c.coords) / 4.0);
        let pl = Placement::try_new(centre, n, corners[1] - corners[0]).unwrap();
        let uv: Vec<[f64; 2]> = corners.iter().map(|c| {
            let l = pl.to_local(c);
            [l.x, l.y]
        }).collect();
        // Alternate the two trim kinds: rectangles and polygon loops.
        let trim = if k % 2 == 0 {
            let (u0, u1) = (uv.iter().map(|q| q[0]).fold(f64::INFINITY, f64::min), uv.iter().map(|q| q[0]).fold(f64::NEG_INFINITY, f64::max));
            let (v0, v1) = (uv.iter().map(|q| q[1]).fold(f64::INFINITY, f64::min), uv.iter().map(|q| q[1]).fold(f64::NEG_INFINITY, f64::max));
            Trim::Rect { u: [u0, u1], v: [v0, v1] }
        } else {
            Trim::Loops { loops: vec![TrimLoop::polygon(&uv).unwrap()] }
        };
        // Even faces carry the plane with the inward normal and `reversed`, to exercise it.
        let face = if k % 3 == 0 {
            let inward = Placement::try_new(centre, -n, corners[1] - corners[0]).unwrap();
            let uv: Vec<[f64; 2]> = corners.iter().map(|c| {
                let l = inward.to_local(c);
                [l.x, l.y]
            }).collect();
            Face::new(Plane::from_placement(inward), true, Trim::Loops { loops: vec![TrimLoop::polygon(&uv).unwrap()] }, None)
        } else {
            Face::new(Plane::from_placement(pl), false, trim, None)
        };
        faces.push(face);
        let base = mesh.vertices.len() as u32;
        mesh.vertices.extend_from_slice(&corners);
        mesh.triangles.push([base, base + 1, base + 2]);
        mesh.triangles.push([base, base + 2, base + 3]);
        mesh.face_ids.extend([k as u32, k as u32]);
    }
    mesh.weld(1e-9);
    assert!(mesh.check_closed().is_closed_and_oriented());
    assert!((mesh.volume() - A * B * C).abs() < 1e-9);
    Model { name: "box".into(), units: Default::default(), faces, features: vec![], mesh, chordal_tolerance: 0.0, analyses: Vec::new() }
}

fn clamp_box(p: &Point3) -> Point3 {
    Point3::new(p.x.clamp(0.0, A), p.y.clamp(0.0, B), p.z.clamp(0.0, C))
}

/// Closed-form signed distance to the box (positive outside).
fn box_signed_distance(p: &Point3) -> f64 {
    let q = clamp_box(p);
    if q != *p {
        (p - q).norm()
    } else {
        -[p.x, A - p.x, p.y, B - p.y, p.z, C - p.z].into_iter().fold(f64::INFINITY, f64::min)
    }
}

/// Nearest point of box face `k` (a rectangle) to `p`, closed form.
fn box_face_nearest(k: usize, p: &Point3) -> Point3 {
    let q = clamp_box(p);
    match k {
        0 => Point3::new(0.0, q.y, q.z),
        1 => Point3::new(A, q.y, q.z),
        2 => Point3::new(q.x, 0.0, q.z),
        3 => Point3::new(q.x, B, q.z),
        4 => Point3::new(q.x, q.y, 0.0),
        _ => Point3::new(q.x, q.y, C),
    }
}

/// Random points: uniform around the box, near its 12 edges and near its 8 corners.
fn box_points(n: usize, seed: u64) -> Vec<Point3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ext = [A, B, C];
    (0..n)
        .map(|i| match i % 3 {
            0 => Point3::new(rng.random_range(-8.0..A + 8.0), rng.random_range(-8.0..B + 8.0), rng.random_range(-8.0..C + 8.0)),
            1 => {
                // Along an edge: one coordinate free, the other two at 0 or the extent ± 1 µm.
                let free = rng.random_range(0..3);
                let mut c = [0.0; 3];
                for (k, ck) in c.iter_mut().enumerate() {
                    *ck = if k == free {
                        rng.random_range(-1.0..ext[k] + 1.0)
                    } else {
                        (if rng.random_bool(0.5) { ext[k] } else { 0.0 }) + rng.random_range(-1.0..1.0)
                    };
                }
                Point3::new(c[0], c[1], c[2])
            }
            _ => {
                let mut c = [0.0; 3];
                for (k, ck) in c.iter_mut().enumerate() {
                    *ck = (if rng.random_bool(0.5) { ext[k] } else { 0.0 }) + rng.random_range(-1.5..1.5);
                }
                Point3::new(c[0], c[1], c[2])
            }
        })
        .collect()
}

#[test]
fn box_closest_matches_closed_form_inside_outside_edges_and_corners() {
    let model = box_model();
    let index = ModelIndex::new(&model).unwrap();
    assert_eq!(index.face_count(), 6);
    let faces = box_faces();
    let (mut outside, mut boundary) = (0, 0);
    for p in box_points(10_000, 1) {
        let truth = box_signed_distance(&p);
        let c = index.closest(&p, f64::INFINITY).expect("no limit");
        assert!((c.signed_distance - truth).abs() < TOL, "{p:?}: {} vs {truth}", c.signed_distance);
        // The foot point is the nearest point of the face it names, at the same distance.
        let k = c.face as usize;
        let nearest = box_face_nearest(k, &p);
        assert!((c.foot_point - nearest).norm() < TOL, "{p:?}: face {k} foot {:?} vs {nearest:?}", c.foot_point);
        assert!(((p - nearest).norm() - truth.abs()).abs() < TOL);
        assert!((c.normal - faces[k].0).norm() < 1e-15, "outward normal of face {k}");
        // On the boundary exactly when the point projects outside the face's rectangle.
        let pr = p - faces[k].0 * faces[k].0.dot(&(p - faces[k].1[0]));
        assert_eq!(c.on_boundary, (pr - nearest).norm() > TOL, "{p:?} face {k}");
        if truth > 0.0 {
            outside += 1;
            // Outside a convex body the nearest point is unique: the clamp.
            assert!((c.foot_point - clamp_box(&p)).norm() < TOL);
        }
        boundary += c.on_boundary as usize;
    }
    assert!(outside > 2000 && boundary > 1000, "coverage: {outside} outside, {boundary} on edges");
}

#[test]
fn box_project_onto_face_matches_closed_form() {
    let model = box_model();
    let index = ModelIndex::new(&model).unwrap();
    let faces = box_faces();
    for (i, p) in box_points(3000, 2).into_iter().enumerate() {
        let k = i % 6;
        let c = index.project_onto_face(k as u32, &p);
        let nearest = box_face_nearest(k, &p);
        let (n, on) = (faces[k].0, faces[k].1[0]);
        let side = if n.dot(&(p - on)) >= 0.0 { 1.0 } else { -1.0 };
        assert_eq!(c.face, k as u32);
        assert!((c.foot_point - nearest).norm() < TOL, "{p:?} face {k}");
        assert!((c.signed_distance - side * (p - nearest).norm()).abs() < TOL, "{p:?} face {k}");
    }
}

/// Cylinder with caps: radius R, height H about the z axis from z = 0.
const R: f64 = 50.0;
const H: f64 = 30.0;
const SEGMENTS: usize = 256;

fn cylinder_model() -> Model {
    cylinder_model_with(2, H)
}

/// The cylinder of radius R and height `height` with its lateral surface split into
/// `strips` faces of equal angle from −π/2 (with two strips, the second is trimmed across
/// the ±π seam: u ∈ [π/2, 3π/2]).
fn cylinder_model_with(strips: usize, height: f64) -> Model {
    assert_eq!(SEGMENTS % strips, 0);
    let axis = Placement::identity();
    let cyl = Cylinder::try_new(axis, R).unwrap();
    let mut faces: Vec<Face> = (0..strips)
        .map(|k| {
            let u0 = -FRAC_PI_2 + TAU * k as f64 / strips as f64;
            // Written past π where it runs there: membership needs the period shift of
            // atan2's (−π, π].
            Face::new(cyl, false, Trim::Rect { u: [u0, u0 + TAU / strips as f64], v: [0.0, height] }, None)
        })
        .collect();
    let top_plane =
        Plane::from_placement(Placement::try_new(Point3::new(0.0, 0.0, height), Vector3::z(), Vector3::x()).unwrap());
    let arcs: Vec<TrimCurve> = (0..64)
        .map(|k| TrimCurve::Arc { center: [0.0, 0.0], radius: R, start_angle: 0.1 + TAU * k as f64 / 64.0, sweep: TAU / 64.0 })
        .collect();
    faces.push(Face::new(top_plane, false, Trim::Loops { loops: vec![TrimLoop::try_new(arcs).unwrap()] }, None));
    let bottom_plane = Plane::from_placement(Placement::identity());
    let disc = TrimLoop::try_new(vec![TrimCurve::Arc { center: [0.0, 0.0], radius: R, start_angle: 0.0, sweep: TAU }]).unwrap();
    faces.push(Face::new(bottom_plane, true, Trim::Loops { loops: vec![disc] }, None));
    let (top, bottom) = (strips as u32, strips as u32 + 1);

    let mut mesh = TriMesh::default();
    let n = SEGMENTS;
    for k in 0..n {
        // Start at −π/2 so that the strip seams fall on vertices.
        let th = -FRAC_PI_2 + TAU * k as f64 / n as f64;
        mesh.vertices.push(Point3::new(R * th.cos(), R * th.sin(), 0.0));
        mesh.vertices.push(Point3::new(R * th.cos(), R * th.sin(), height));
    }
    let (cb, ct) = (2 * n as u32, 2 * n as u32 + 1);
    mesh.vertices.push(Point3::origin());
    mesh.vertices.push(Point3::new(0.0, 0.0, height));
    for k in 0..n as u32 {
        let k1 = (k + 1) % n as u32;
        let (b0, t0, b1, t1) = (2 * k, 2 * k + 1, 2 * k1, 2 * k1 + 1);
        let side = k / (n / strips) as u32;
        mesh.triangles.extend([[b0, b1, t1], [b0, t1, t0], [ct, t0, t1], [cb, b1, b0]]);
        mesh.face_ids.extend([side, side, top, bottom]);
    }
    assert!(mesh.check_closed().is_closed_and_oriented());
    Model {
        name: "cylinder".into(),
        units: Default::default(),
        faces,
        features: vec![],
        mesh,
        // Sagitta of a chord spanning 2π/n.
        chordal_tolerance: R * (1.0 - (PI / n as f64).cos()),
        analyses: Vec::new(),
    }
}

/// Closed-form signed distance to the solid cylinder and its (unique, outside) nearest
/// surface point.
fn cylinder_truth(p: &Point3) -> (f64, Point3) {
    cylinder_truth_with(p, H)
}

fn cylinder_truth_with(p: &Point3, height: f64) -> (f64, Point3) {
    let rho = p.x.hypot(p.y);
    let (cx, cy) = if rho > 0.0 { (p.x / rho, p.y / rho) } else { (1.0, 0.0) };
    let dr = (rho - R).max(0.0);
    let dz = (-p.z).max(p.z - height).max(0.0);
    let r_f = rho.min(R);
    let foot = Point3::new(r_f * cx, r_f * cy, p.z.clamp(0.0, height));
    if dr > 0.0 || dz > 0.0 {
        (dr.hypot(dz), foot)
    } else {
        (-(R - rho).min(p.z).min(height - p.z), foot)
    }
}

fn cylinder_points(n: usize, seed: u64) -> Vec<Point3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let th: f64 = rng.random_range(-PI..PI);
            let (rho, z) = match i % 4 {
                0 => (rng.random_range(0.0..R + 10.0), rng.random_range(-10.0..H + 10.0)),
                // Near the rims.
                1 => (R + rng.random_range(-1.0..1.0), if rng.random_bool(0.5) { H } else { 0.0 } + rng.random_range(-1.0..1.0)),
                // Near the lateral surface.
                2 => (R + rng.random_range(-2.0..2.0), rng.random_range(-1.0..H + 1.0)),
                // Near the caps.
                _ => (rng.random_range(0.0..R + 1.0), if rng.random_bool(0.5) { H } else { 0.0 } + rng.random_range(-2.0..2.0)),
            };
            Point3::new(rho * th.cos(), rho * th.sin(), z)
        })
        .collect()
}

#[test]
fn cylinder_closest_matches_closed_form() {
    let model = cylinder_model();
    let index = ModelIndex::new(&model).unwrap();
    // The chordal tolerance bounds the measured chord deviation (the sagitta itself).
    assert!((index.tessellation_tolerance() - model.chordal_tolerance).abs() < 1e-12);
    let mut boundary = 0;
    for p in cylinder_points(10_000, 3) {
        let (truth, foot) = cylinder_truth(&p);
        let c = index.closest(&p, f64::INFINITY).unwrap();
        assert!((c.signed_distance - truth).abs() < TOL, "{p:?}: {} vs {truth} (face {})", c.signed_distance, c.face);
        if truth > 0.0 {
            assert!((c.foot_point - foot).norm() < TOL, "{p:?}: foot {:?} vs {foot:?}", c.foot_point);
        }
        // The named face holds the foot point: on the half with its angle, or a cap.
        let f = c.foot_point;
        match c.face {
            0 => assert!(f.x >= -TOL && (f.x.hypot(f.y) - R).abs() < TOL),
            1 => assert!(f.x <= TOL && (f.x.hypot(f.y) - R).abs() < TOL),
            2 => assert!((f.z - H).abs() < TOL && f.x.hypot(f.y) <= R + TOL),
            _ => assert!(f.z.abs() < TOL && f.x.hypot(f.y) <= R + TOL),
        }
        assert!((c.normal.norm() - 1.0).abs() < 1e-12);
        boundary += c.on_boundary as usize;
    }
    assert!(boundary > 500, "rim coverage {boundary}");
}

#[test]
fn cylinder_project_onto_face_matches_closed_form() {
    let model = cylinder_model();
    let index = ModelIndex::new(&model).unwrap();
    for p in cylinder_points(4000, 4) {
        // Top cap: the nearest point of the disc at z = H.
        let rho = p.x.hypot(p.y);
        let s = if rho > R { R / rho } else { 1.0 };
        let disc = Point3::new(p.x * s, p.y * s, H);
        let c = index.project_onto_face(2, &p);
        let sign = if p.z >= H { 1.0 } else { -1.0 };
        assert!((c.foot_point - disc).norm() < TOL, "{p:?}");
        assert!((c.signed_distance - sign * (p - disc).norm()).abs() < TOL, "{p:?}");
        assert_eq!(c.on_boundary, rho > R);
        // Bottom cap (one full arc), outward −z.
        let disc0 = Point3::new(disc.x, disc.y, 0.0);
        let c = index.project_onto_face(3, &p);
        let sign = if p.z <= 0.0 { 1.0 } else { -1.0 };
        assert!((c.signed_distance - sign * (p - disc0).norm()).abs() < TOL, "{p:?}");
        // Half-cylinder x ≥ 0: the radial foot when the point's angle is on it, else the
        // nearer seam generator (0, ±R, z) — its rim arcs end on the generators.
        let zc = p.z.clamp(0.0, H);
        let c = index.project_onto_face(0, &p);
        let (foot, normal) = if p.x >= 0.0 && rho > 0.0 {
            (Point3::new(R * p.x / rho, R * p.y / rho, zc), Vector3::new(p.x / rho, p.y / rho, 0.0))
        } else {
            let sy = if p.y >= 0.0 { 1.0 } else { -1.0 };
            (Point3::new(0.0, sy * R, zc), Vector3::new(0.0, sy, 0.0))
        };
        let sd = (p - foot).norm() * if (p - foot).dot(&normal) >= 0.0 { 1.0 } else { -1.0 };
        assert!((c.foot_point - foot).norm() < TOL, "{p:?}: {:?} vs {foot:?}", c.foot_point);
        assert!((c.signed_distance - sd).abs() < TOL, "{p:?}");
        // Half-cylinder x ≤ 0 (trimmed across the seam).
        let c = index.project_onto_face(1, &p);
        let foot = if p.x <= 0.0 && rho > 0.0 {
            Point3::new(R * p.x / rho, R * p.y / rho, zc)
        } else {
            Point3::new(0.0, if p.y >= 0.0 { R } else { -R }, zc)
        };
        assert!((c.foot_point - foot).norm() < TOL, "{p:?}: {:?} vs {foot:?}", c.foot_point);
        if !c.on_boundary {
            // An interior foot reports the period-shifted u inside the trim [π/2, 3π/2].
            assert!(c.uv[0] >= FRAC_PI_2 - 1e-12 && c.uv[0] <= 3.0 * FRAC_PI_2 + 1e-12, "{:?}", c.uv);
        }
    }
}

#[test]
fn limits_and_bad_input() {
    let model = box_model();
    let index = ModelIndex::new(&model).unwrap();
    let p = Point3::new(A + 10.0, B / 2.0, C / 2.0);
    assert!(index.closest(&p, 5.0).is_none());
    let c = index.closest(&p, 10.5).unwrap();
    assert!((c.signed_distance - 10.0).abs() < TOL);
    assert!(index.closest(&Point3::new(f64::NAN, 0.0, 0.0), f64::INFINITY).is_none());
    assert!(index.closest(&p, f64::NAN).is_none());
    let bad = index.project_onto_face(99, &p);
    assert!(bad.signed_distance.is_nan() && bad.face == 99);
    // A model without a tessellation, or with an inconsistent one, is refused.
    let mut empty = model.clone();
    empty.mesh = TriMesh::default();
    assert!(ModelIndex::new(&empty).is_err());
    let mut broken = model;
    broken.mesh.face_ids[0] = 17;
    assert!(ModelIndex::new(&broken).is_err());
    // Shareable across threads.
    fn send_sync<T: Send + Sync>() {}
    send_sync::<ModelIndex>();
}

#[test]
fn many_equidistant_faces_fall_back_to_the_full_traversal() {
    // A tall cylinder of 64 strips: from near the axis at mid-height every strip is
    // within the candidate radius, more faces than the search records, so the index
    // takes its second-traversal path. It must still find the exact distance R − ρ.
    let height = 3.0 * R;
    let model = cylinder_model_with(64, height);
    let index = ModelIndex::new(&model).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for _ in 0..200 {
        let (rho, th) = (rng.random_range(0.0..1e-3), rng.random_range(-PI..PI));
        let p = Point3::new(rho * f64::cos(th), rho * f64::sin(th), height / 2.0 + rng.random_range(-1.0..1.0));
        let c = index.closest(&p, f64::INFINITY).unwrap();
        assert!((c.signed_distance + (R - rho)).abs() < TOL, "{p:?}: {}", c.signed_distance);
        assert!((c.foot_point - Point3::new(R * th.cos(), R * th.sin(), p.z)).norm() < TOL);
        assert!(c.face < 64 && !c.on_boundary);
    }
    // And the same model everywhere else, against the closed form.
    for p in cylinder_points(3000, 10).into_iter().map(|p| Point3::new(p.x, p.y, p.z * height / H)) {
        let (truth, _) = cylinder_truth_with(&p, height);
        let c = index.closest(&p, f64::INFINITY).unwrap();
        assert!((c.signed_distance - truth).abs() < TOL, "{p:?}: {} vs {truth}", c.signed_distance);
    }
}
