//! Coarse alignment from any pose and datum (3-2-1) alignment on simple models built in
//! code (prisms of chiral and symmetric profiles, a D-shaped disk), against a brute-force
//! nearest-face search written here from the face API alone.
mod common;

use common::{random_rotation, rng, uniform};
use mesometry_core::register::datum::{datum_align, DatumPoints, DatumSpec};
use mesometry_core::register::{coarse_align, ClosestFace, CoarseOptions, Correspondence};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{
    CoreError, Cylinder, Face, Feature, FeatureId, Model, Placement, Plane, Point3, Surface, TriMesh, Trim, TrimCurve,
    TrimLoop, Vector3,
};
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion};
use rand::Rng;
use std::f64::consts::PI;

/// Nearest face by trying every face: the exact surface's foot point when it lies inside
/// the trim, else the nearest trim-boundary point (exact for planar faces, whose
/// parameter plane is isometric to the surface).
struct BruteForce<'a> {
    model: &'a Model,
}

impl ClosestFace for BruteForce<'_> {
    fn closest(&self, p: &Point3, max_distance: f64) -> Option<Correspondence> {
        (0..self.model.faces.len() as u32)
            .map(|f| self.project_onto_face(f, p))
            .filter(|c| c.signed_distance.abs() <= max_distance)
            .min_by(|a, b| a.signed_distance.abs().total_cmp(&b.signed_distance.abs()))
    }

    fn project_onto_face(&self, face: u32, p: &Point3) -> Correspondence {
        let f = &self.model.faces[face as usize];
        let pr = f.project(p);
        if f.contains_uv(pr.uv) {
            return Correspondence {
                face,
                foot_point: pr.foot_point,
                normal: pr.normal,
                signed_distance: pr.signed_distance,
                uv: pr.uv,
                on_boundary: false,
            };
        }
        let uv = f.trim.nearest_boundary(pr.uv, f.surface.u_period());
        let foot = f.surface.point_at(uv[0], uv[1]);
        let d = p - foot;
        let sign = if d.dot(&pr.normal) >= 0.0 { 1.0 } else { -1.0 };
        Correspondence { face, foot_point: foot, normal: pr.normal, signed_distance: sign * d.norm(), uv, on_boundary: true }
    }

    fn face_count(&self) -> usize {
        self.model.faces.len()
    }
}

/// A planar face through the convex polygon `pts` (counter-clockwise seen from outside)
/// with outward normal `normal`, and its fan triangulation appended to `mesh`.
fn planar_face(pts: &[Point3], normal: Vector3, feature: u32, mesh: &mut TriMesh, face_id: u32) -> Face {
    let pl = Placement::from_axis(pts[0], normal).unwrap();
    let uv: Vec<[f64; 2]> = pts.iter().map(|p| pl.to_local(p)).map(|l| [l.x, l.y]).collect();
    let base = mesh.vertices.len() as u32;
    mesh.vertices.extend_from_slice(pts);
    for i in 1..pts.len() as u32 - 1 {
        mesh.triangles.push([base, base + i, base + i + 1]);
        mesh.face_ids.push(face_id);
    }
    Face::new(Plane::from_placement(pl), false, Trim::Loops { loops: vec![TrimLoop::polygon(&uv).unwrap()] }, Some(FeatureId(feature)))
}

/// Prism of height `h` (z from 0) over a convex, counter-clockwise profile. Features:
/// 0 "bottom", 1 "top", then "side k" for each edge.
fn prism(profile: &[[f64; 2]], h: f64) -> Model {
    let mut mesh = TriMesh::default();
    let mut faces = Vec::new();
    let n = profile.len();
    let bottom: Vec<Point3> = profile.iter().rev().map(|q| Point3::new(q[0], q[1], 0.0)).collect();
    let top: Vec<Point3> = profile.iter().map(|q| Point3::new(q[0], q[1], h)).collect();
    faces.push(planar_face(&bottom, -Vector3::z(), 0, &mut mesh, 0));
    faces.push(planar_face(&top, Vector3::z(), 1, &mut mesh, 1));
    let mut features = vec![Feature::new("bottom", None), Feature::new("top", None)];
    for k in 0..n {
        let (a, b) = (profile[k], profile[(k + 1) % n]);
        let out = Vector3::new(b[1] - a[1], a[0] - b[0], 0.0).normalize();
        let quad = [
            Point3::new(a[0], a[1], 0.0),
            Point3::new(b[0], b[1], 0.0),
            Point3::new(b[0], b[1], h),
            Point3::new(a[0], a[1], h),
        ];
        let id = faces.len() as u32;
        faces.push(planar_face(&quad, out, id, &mut mesh, id));
        features.push(Feature::new(format!("side {k}"), None));
    }
    let m = Model { name: "prism".into(), units: Default::default(), faces, features, mesh, chordal_tolerance: 0.0, analyses: Vec::new() };
    m.validate().unwrap();
    m
}

/// A convex heptagon with irregular angles and radii: no mirror or rotational symmetry, so
/// its prism has exactly one pose that fits (the prism's mirror symmetry about its
/// mid-plane is a reflection, not a rotation).
fn chiral_profile(scale: f64) -> Vec<[f64; 2]> {
    let deg = [0.0, 47.0, 101.0, 152.0, 208.0, 255.0, 306.0];
    let rad = [1.0, 0.86, 0.97, 0.83, 1.05, 0.9, 0.95];
    deg.iter().zip(rad).map(|(a, r): (&f64, f64)| {
        let t = a.to_radians();
        [scale * r * t.cos(), scale * r * t.sin()]
    }).collect()
}

fn cloud_of(model: &Model, spacing: f64) -> Vec<Point3> {
    sample_surface(model, &SampleOptions { spacing, face_ids: false }).unwrap().points
}

fn random_pose(r: &mut impl Rng, half_translation: f64) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(random_rotation(r)));
    let t = Vector3::new(
        uniform(r, -half_translation, half_translation),
        uniform(r, -half_translation, half_translation),
        uniform(r, -half_translation, half_translation),
    );
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// Rotation angle (rad) between two poses and the largest displacement (µm) of the model
/// points between them.
fn pose_error(found: &Isometry3<f64>, truth: &Isometry3<f64>, model_points: &[Point3]) -> (f64, f64) {
    let d = found * truth.inverse();
    let disp = model_points.iter().map(|p| (d * p - p).norm()).fold(0.0, f64::max);
    (d.rotation.angle(), disp)
}

fn diag(model: &Model) -> f64 {
    let (lo, hi) = model.mesh.bounds().unwrap();
    (hi - lo).norm()
}

/// Noise-free clouds of a flat chiral prism in random poses align onto the one right
/// pose. The refinement stops when a step moves the part by < 1e-9 of its diagonal;
/// Gauss-Newton on exact planar faces converges quadratically, so the remaining pose error
/// is far below the last step. 1e-7·diagonal leaves room for the Tukey window dropping
/// a few rounding-level residuals.
#[test]
fn flat_chiral_prism_aligns_from_any_pose() {
    let model = prism(&chiral_profile(100.0), 30.0);
    let index = BruteForce { model: &model };
    let nominal = cloud_of(&model, 4.0);
    let d = diag(&model);
    let mut r = rng(11);
    for trial in 0..12 {
        let truth = random_pose(&mut r, 200.0);
        let cloud: Vec<Point3> = nominal.iter().map(|p| truth.inverse() * p).collect();
        let res = coarse_align(&cloud, &model, &index, &CoarseOptions { seed: trial, ..Default::default() }).unwrap();
        let (rot, disp) = pose_error(&res.transform, &truth, &nominal);
        assert!(disp < 1e-7 * d, "trial {trial}: rotation error {rot:e} rad, displacement {disp:e} µm");
        assert!(res.score < 1e-7 * d, "trial {trial}: score {}", res.score);
        // Any other pose leaves part of the sidewalls off by about the profile's asymmetry
        // (µm, a few % of its radius), beyond the truncation: with ≥ 1 % of the points
        // there the runner-up scores ≥ 0.1·truncation, far above the truth's rounding level.
        assert!(res.runner_up_score > 0.1 * res.truncation, "trial {trial}: runner-up {} (truncation {})", res.runner_up_score, res.truncation);
        // The principal-axes search tries both directions of the axis, 128 turns each;
        // point-pair voting adds its own hypotheses on top.
        assert_eq!(res.candidates - res.point_pair_candidates, 2 * 128);
        assert!(res.point_pair_candidates > 0);
    }
}

/// An elongated chiral prism (the distinct principal axis is the largest one).
#[test]
fn rod_like_prism_aligns_about_its_long_axis() {
    let model = prism(&chiral_profile(20.0), 300.0);
    let index = BruteForce { model: &model };
    let nominal = cloud_of(&model, 2.5);
    let d = diag(&model);
    let mut r = rng(12);
    for trial in 0..6 {
        let truth = random_pose(&mut r, 300.0);
        let cloud: Vec<Point3> = nominal.iter().map(|p| truth.inverse() * p).collect();
        let res = coarse_align(&cloud, &model, &index, &CoarseOptions { seed: trial, ..Default::default() }).unwrap();
        let (rot, disp) = pose_error(&res.transform, &truth, &nominal);
        assert!(disp < 1e-7 * d, "trial {trial}: rotation error {rot:e} rad, displacement {disp:e} µm");
    }
}

/// A box with three different edges fits in four poses (its rotation group D2): the one
/// found puts the cloud on the surface, and the runner-up scores as well — the
/// alignment reports its own ambiguity.
#[test]
fn symmetric_box_reports_the_ambiguity() {
    let model = prism(&[[-60.0, -35.0], [60.0, -35.0], [60.0, 35.0], [-60.0, 35.0]], 20.0);
    let index = BruteForce { model: &model };
    let nominal = cloud_of(&model, 3.0);
    let d = diag(&model);
    let truth = random_pose(&mut rng(13), 100.0);
    let cloud: Vec<Point3> = nominal.iter().map(|p| truth.inverse() * p).collect();
    let res = coarse_align(&cloud, &model, &index, &CoarseOptions::default()).unwrap();
    // Distances of the aligned cloud to the model: every point on the surface.
    let worst = cloud.iter().map(|p| index.closest(&(res.transform * p), f64::INFINITY).unwrap().signed_distance.abs()).fold(0.0, f64::max);
    assert!(worst < 1e-7 * d, "aligned box cloud is {worst:e} µm off the surface");
    // The twin poses converge just as well (same stopping rule), so the runner-up is
    // within the same rounding-level bound.
    assert!(res.runner_up_score < 1e-7 * d, "runner-up {} should match score {}", res.runner_up_score, res.score);
    // The rotation found is one of the four symmetries composed with the truth.
    let sym = res.transform * truth.inverse();
    let m = sym.rotation.to_rotation_matrix().into_inner();
    for i in 0..3 {
        for j in 0..3 {
            let e = m[(i, j)].abs();
            assert!(e < 1e-8 || (e - 1.0).abs() < 1e-8, "residual rotation is not a box symmetry: {m}");
        }
    }
}

/// A cube's surface has an isotropic covariance: no principal axis, so the search runs
/// over seeded rotations covering SO(3). Any of the 24 symmetric poses is right; the
/// aligned cloud must lie on the surface (same stopping-rule bound as above).
#[test]
fn isotropic_cube_aligns_via_so3_candidates() {
    let model = prism(&[[-50.0, -50.0], [50.0, -50.0], [50.0, 50.0], [-50.0, 50.0]], 100.0);
    let index = BruteForce { model: &model };
    let nominal = cloud_of(&model, 4.0);
    let d = diag(&model);
    let mut r = rng(15);
    for trial in 0..3 {
        let truth = random_pose(&mut r, 100.0);
        let cloud: Vec<Point3> = nominal.iter().map(|p| truth.inverse() * p).collect();
        let opts = CoarseOptions { axis_steps: 32, seed: trial, ..Default::default() };
        let res = coarse_align(&cloud, &model, &index, &opts).unwrap();
        assert_eq!(res.candidates, 8 * 32 + 1);
        let worst = cloud
            .iter()
            .map(|p| index.closest(&(res.transform * p), f64::INFINITY).unwrap().signed_distance.abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-7 * d, "trial {trial}: aligned cube cloud is {worst:e} µm off the surface");
    }
}

/// 20 % gross outliers spread over the part's box and 0.3 µm Gaussian noise: the right
/// pose still. The polish uses 2000 points whose noise averages to ≈ 0.3/√2000·√6 ≈ 0.02
/// µm in each pose parameter (lever arms ≤ the part radius); outliers that happen to
/// fall within the Tukey window (±4.7σ ≈ 1.4 µm of the surface, < 1 % of the box volume
/// share) pull little. 0.3 µm (≈ 15 σ of the estimate) bounds the displacement.
#[test]
fn noisy_cloud_with_outliers_aligns() {
    let model = prism(&chiral_profile(100.0), 30.0);
    let index = BruteForce { model: &model };
    let nominal = cloud_of(&model, 4.0);
    let mut r = rng(14);
    for trial in 0..4 {
        let truth = random_pose(&mut r, 200.0);
        let mut model_frame: Vec<Point3> = nominal
            .iter()
            .map(|p| p + Vector3::new(gauss(&mut r), gauss(&mut r), gauss(&mut r)) * 0.3)
            .collect();
        let outliers = model_frame.len() / 4; // 20 % of the total
        for _ in 0..outliers {
            model_frame.push(Point3::new(uniform(&mut r, -130.0, 130.0), uniform(&mut r, -130.0, 130.0), uniform(&mut r, -30.0, 60.0)));
        }
        let cloud: Vec<Point3> = model_frame.iter().map(|p| truth.inverse() * p).collect();
        let res = coarse_align(&cloud, &model, &index, &CoarseOptions { seed: trial, ..Default::default() }).unwrap();
        let (rot, disp) = pose_error(&res.transform, &truth, &nominal);
        assert!(disp < 0.3, "trial {trial}: rotation error {rot:e} rad, displacement {disp} µm");
    }
}

fn gauss(r: &mut impl Rng) -> f64 {
    // Box–Muller.
    let u1: f64 = 1.0 - r.random::<f64>();
    let u2: f64 = r.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

/// Without flips only the rotations about the axis are tried; a cloud that is merely
/// turned about the part axis and tilted by less than 90° still aligns.
#[test]
fn without_flips_only_axis_rotations_are_tried() {
    let model = prism(&chiral_profile(100.0), 30.0);
    let index = BruteForce { model: &model };
    let nominal = cloud_of(&model, 4.0);
    let truth = Isometry3::from_parts(
        Translation3::new(40.0, -25.0, 10.0),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.2, -0.1, 2.5)),
    );
    let cloud: Vec<Point3> = nominal.iter().map(|p| truth.inverse() * p).collect();
    let opts = CoarseOptions { flips: false, axis_steps: 90, ..Default::default() };
    let res = coarse_align(&cloud, &model, &index, &opts).unwrap();
    assert_eq!(res.candidates - res.point_pair_candidates, 90);
    let (_, disp) = pose_error(&res.transform, &truth, &nominal);
    assert!(disp < 1e-7 * diag(&model), "displacement {disp:e}");
}

#[test]
fn bad_input_is_a_typed_error() {
    let model = prism(&chiral_profile(100.0), 30.0);
    let index = BruteForce { model: &model };
    let cloud = cloud_of(&model, 10.0);
    let o = CoarseOptions::default();
    let invalid = |r: Result<_, CoreError>| matches!(r, Err(CoreError::InvalidGeometry(_)));
    assert!(invalid(coarse_align(&cloud[..5], &model, &index, &o)));
    let mut nan = cloud.clone();
    nan[3].y = f64::NAN;
    assert!(invalid(coarse_align(&nan, &model, &index, &o)));
    assert!(invalid(coarse_align(&cloud, &model, &index, &CoarseOptions { samples: 2, ..o })));
    assert!(invalid(coarse_align(&cloud, &model, &index, &CoarseOptions { axis_steps: 0, ..o })));
    assert!(invalid(coarse_align(&cloud, &model, &index, &CoarseOptions { refine: 0, ..o })));
    let other = prism(&[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], 1.0);
    let wrong_index = BruteForce { model: &other };
    assert!(matches!(coarse_align(&cloud, &model, &wrong_index, &o), Err(CoreError::InconsistentModel(_))));
}

/// A D-shaped disk: a cylinder of radius `r` cut by the flat y = −a, height h. Features:
/// "bottom", "top", "flat", "round".
fn d_disk(r: f64, a: f64, h: f64) -> Model {
    let c = (r * r - a * a).sqrt();
    let th0 = -(a / r).asin();
    let th1 = PI - th0;
    let segs = 64;
    let ring: Vec<[f64; 2]> = (0..=segs)
        .map(|k| {
            let t = th0 + (th1 - th0) * k as f64 / segs as f64;
            [r * t.cos(), r * t.sin()]
        })
        .collect();
    let mut mesh = TriMesh::default();
    // Vertices: ring at z = 0 and z = h, centres.
    let n = ring.len() as u32;
    for z in [0.0, h] {
        mesh.vertices.extend(ring.iter().map(|q| Point3::new(q[0], q[1], z)));
    }
    let (cb, ct) = (2 * n, 2 * n + 1);
    mesh.vertices.push(Point3::new(0.0, 0.0, 0.0));
    mesh.vertices.push(Point3::new(0.0, 0.0, h));
    for k in 0..n {
        let k1 = (k + 1) % n; // k = n−1 closes the profile along the flat
        mesh.triangles.push([cb, k1, k]);
        mesh.face_ids.push(0);
        mesh.triangles.push([ct, n + k, n + k1]);
        mesh.face_ids.push(1);
        let side = if k == n - 1 { 2 } else { 3 };
        mesh.triangles.push([k, k1, n + k1]);
        mesh.face_ids.push(side);
        mesh.triangles.push([k, n + k1, n + k]);
        mesh.face_ids.push(side);
    }
    // Top: (u, v) = (x, y); bottom: axis −z, ref x → (u, v) = (x, −y).
    let profile = |flip: f64| {
        let arc = TrimCurve::Arc { center: [0.0, 0.0], radius: r, start_angle: flip * th0, sweep: flip * (th1 - th0) };
        let (e, s) = (arc.end(), arc.start());
        TrimLoop::try_new(vec![arc, TrimCurve::Line { from: e, to: s }]).unwrap()
    };
    let top_pl = Placement::try_new(Point3::new(0.0, 0.0, h), Vector3::z(), Vector3::x()).unwrap();
    let bot_pl = Placement::try_new(Point3::origin(), -Vector3::z(), Vector3::x()).unwrap();
    let flat_pl = Placement::try_new(Point3::new(0.0, -a, 0.0), -Vector3::y(), Vector3::x()).unwrap();
    let cyl = Cylinder::try_new(Placement::try_new(Point3::origin(), Vector3::z(), Vector3::x()).unwrap(), r).unwrap();
    let faces = vec![
        Face::new(Plane::from_placement(bot_pl), false, Trim::Loops { loops: vec![profile(-1.0)] }, Some(FeatureId(0))),
        Face::new(Plane::from_placement(top_pl), false, Trim::Loops { loops: vec![profile(1.0)] }, Some(FeatureId(1))),
        Face::new(Plane::from_placement(flat_pl), false, Trim::Rect { u: [-c, c], v: [0.0, h] }, Some(FeatureId(2))),
        Face::new(cyl, false, Trim::Rect { u: [th0, th1], v: [0.0, h] }, Some(FeatureId(3))),
    ];
    let features = ["bottom", "top", "flat", "round"].iter().map(|n| Feature::new(*n, None)).collect();
    let m = Model { name: "d-disk".into(), units: Default::default(), faces, features, mesh, chordal_tolerance: 0.0, analyses: Vec::new() };
    m.validate().unwrap();
    m
}

/// 3-2-1 on the D-disk: bottom plane, the flat's line, the round's circle centre. The
/// datum points lie exactly on their nominal surfaces (a plane, a line in projection, a
/// circle), so every fitted element equals the nominal one and the transform is the truth
/// up to rounding: a few hundred operations on coordinates ≲ 500 µm, 1e-9 µm allows a
/// factor 10⁴ over ε·500 µm.
#[test]
fn datum_321_on_plane_line_circle_is_exact() {
    let (r, a, h) = (120.0, 70.0, 40.0);
    let model = d_disk(r, a, h);
    let c = (r * r - a * a).sqrt();
    let mut g = rng(21);
    let nominal = cloud_of(&model, 3.0);
    for trial in 0..10 {
        let truth = random_pose(&mut g, 300.0);
        let to_cloud = |p: Point3| truth.inverse() * p;
        // Irregularly spread points on each datum, as a user would pick them.
        let primary: Vec<Point3> = (0..30)
            .map(|_| to_cloud(Point3::new(uniform(&mut g, -0.9 * c, 0.9 * c), uniform(&mut g, -0.9 * a, 0.9 * a), 0.0)))
            .collect();
        let secondary: Vec<Point3> =
            (0..12).map(|_| to_cloud(Point3::new(uniform(&mut g, -c, c), -a, uniform(&mut g, 2.0, h - 2.0)))).collect();
        let tertiary: Vec<Point3> = (0..9)
            .map(|_| {
                let t = uniform(&mut g, 0.0, PI);
                to_cloud(Point3::new(r * t.cos(), r * t.sin(), uniform(&mut g, 2.0, h - 2.0)))
            })
            .collect();
        let cloud: Vec<Point3> = nominal.iter().map(|p| to_cloud(*p)).collect();
        let datums = DatumPoints { primary: &primary, secondary: &secondary, tertiary: &tertiary };
        let spec = DatumSpec::new("bottom", "flat", "round");
        let found = datum_align(&cloud, &datums, &model, &spec).unwrap();
        let (rot, disp) = pose_error(&found, &truth, &nominal);
        assert!(disp < 1e-9 && rot < 1e-11, "trial {trial}: rotation {rot:e} rad, displacement {disp:e} µm");
        // Without the cloud, the datum points alone resolve the signs here too.
        let alone = datum_align(&[], &datums, &model, &spec).unwrap();
        assert!(pose_error(&alone, &truth, &nominal).1 < 1e-9);
    }
}

/// Classical 3-2-1 with three planes on the chiral prism: bottom, one side (its line) and
/// another side; grid points at cell centres of each rectangular side have the side's
/// centroid, so the tertiary point is exact too.
#[test]
fn datum_321_on_three_planes_is_exact() {
    let profile = chiral_profile(100.0);
    let h = 30.0;
    let model = prism(&profile, h);
    let nominal = cloud_of(&model, 4.0);
    let side_grid = |k: usize| -> Vec<Point3> {
        let (p, q) = (profile[k], profile[(k + 1) % profile.len()]);
        let mut v = Vec::new();
        for i in 0..6 {
            for j in 0..3 {
                let s = (i as f64 + 0.5) / 6.0;
                let z = (j as f64 + 0.5) / 3.0 * h;
                v.push(Point3::new(p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1]), z));
            }
        }
        v
    };
    let truth = random_pose(&mut rng(22), 200.0);
    let to_cloud = |v: Vec<Point3>| -> Vec<Point3> { v.into_iter().map(|p| truth.inverse() * p).collect() };
    let primary = to_cloud(vec![Point3::new(0.0, 0.0, 0.0), Point3::new(50.0, 10.0, 0.0), Point3::new(-20.0, 60.0, 0.0), Point3::new(-40.0, -50.0, 0.0)]);
    let secondary = to_cloud(side_grid(0));
    let tertiary = to_cloud(side_grid(2));
    let cloud = to_cloud(nominal.clone());
    let datums = DatumPoints { primary: &primary, secondary: &secondary, tertiary: &tertiary };
    let found = datum_align(&cloud, &datums, &model, &DatumSpec::new("bottom", "side 0", "side 2")).unwrap();
    let (rot, disp) = pose_error(&found, &truth, &nominal);
    assert!(disp < 1e-9 && rot < 1e-11, "rotation {rot:e} rad, displacement {disp:e} µm");
}

#[test]
fn datum_bad_input_is_a_typed_error() {
    let model = d_disk(120.0, 70.0, 40.0);
    let pts: Vec<Point3> = (0..10).map(|i| Point3::new(i as f64, (i * i) as f64 * 0.1, 0.0)).collect();
    let line: Vec<Point3> = (0..10).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
    let ok = DatumPoints { primary: &pts, secondary: &line, tertiary: &pts };
    let invalid = |r: Result<_, CoreError>| matches!(r, Err(CoreError::InvalidGeometry(_)));
    let unknown = datum_align(&[], &ok, &model, &DatumSpec::new("no such", "flat", "round"));
    assert!(
        matches!(&unknown, Err(CoreError::UnknownFeature { name, available, .. }) if name == "no such" && available.len() == 4),
        "{unknown:?}"
    );
    // A primary that is not a plane, a secondary parallel to the primary: no 3-2-1.
    assert!(invalid(datum_align(&[], &ok, &model, &DatumSpec::new("round", "flat", "bottom"))));
    assert!(invalid(datum_align(&[], &ok, &model, &DatumSpec::new("bottom", "top", "round"))));
    // Collinear primary points define no plane.
    assert!(invalid(datum_align(&[], &DatumPoints { primary: &line, ..ok }, &model, &DatumSpec::new("bottom", "flat", "round"))));
    // Secondary points on a square grid spread alike in every direction: no line.
    let grid: Vec<Point3> = (0..9).map(|i| Point3::new((i % 3) as f64, (i / 3) as f64, 0.0)).collect();
    assert!(invalid(datum_align(&[], &DatumPoints { secondary: &grid, ..ok }, &model, &DatumSpec::new("bottom", "flat", "round"))));
    assert!(invalid(datum_align(&[], &DatumPoints { primary: &pts[..2], ..ok }, &model, &DatumSpec::new("bottom", "flat", "round"))));
    let mut nan = pts.clone();
    nan[0].x = f64::NAN;
    assert!(invalid(datum_align(&[], &DatumPoints { tertiary: &nan, ..ok }, &model, &DatumSpec::new("bottom", "flat", "round"))));
}
