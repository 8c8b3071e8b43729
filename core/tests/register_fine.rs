//! Fine registration (`core::register::fine`) on small models built in code — a box of six
//! trimmed planes and a stepped block with a cylindrical boss — with a brute-force
//! `ClosestFace` (every face projected exactly, trim containment, boundary fallback).
//! The truth is the pose the clouds were generated with.
use mesometry_core::register::{
    distance_jacobian, register, ClosestFace, Correspondence, RegisterOptions, Robust,
};
use mesometry_core::{CoreError, Cylinder, Face, Placement, Plane, Point3, Surface, Trim, TrimCurve, TrimLoop, Vector3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};

/// Faces with the (u, v) box that contains each trim (for sampling).
struct TestModel {
    faces: Vec<Face>,
    uv_box: Vec<[f64; 4]>,
}

impl ClosestFace for TestModel {
    fn closest(&self, p: &Point3, max_distance: f64) -> Option<Correspondence> {
        (0..self.faces.len() as u32)
            .map(|f| self.project_onto_face(f, p))
            .filter(|c| c.signed_distance.abs() <= max_distance)
            .min_by(|a, b| a.signed_distance.abs().total_cmp(&b.signed_distance.abs()))
    }
    fn project_onto_face(&self, f: u32, p: &Point3) -> Correspondence {
        let face = &self.faces[f as usize];
        let pr = face.project(p);
        if face.contains_uv(pr.uv) {
            return Correspondence {
                face: f,
                foot_point: pr.foot_point,
                normal: pr.normal,
                signed_distance: pr.signed_distance,
                uv: pr.uv,
                on_boundary: false,
            };
        }
        // Nearest boundary point in (u, v): exact in 3-D for the plane trims here (the
        // parameter plane is isometric) and for the cylinder's v edges (circles at fixed v).
        let uv = face.trim.nearest_boundary(pr.uv, face.surface.u_period());
        let d = face.surface.eval(uv[0], uv[1]);
        let n = d.normal().expect("regular surface") * if face.reversed { -1.0 } else { 1.0 };
        let v = p - d.point;
        let sign = if v.dot(&n) >= 0.0 { 1.0 } else { -1.0 };
        Correspondence { face: f, foot_point: d.point, normal: n, signed_distance: sign * v.norm(), uv, on_boundary: true }
    }
    fn face_count(&self) -> usize {
        self.faces.len()
    }
}

impl TestModel {
    fn plane(&mut self, origin: [f64; 3], normal: Vector3, reference: Vector3, trim: Trim, uv_box: [f64; 4]) {
        let pl = Placement::try_new(Point3::from(origin), normal, reference).unwrap();
        self.faces.push(Face::new(Plane::from_placement(pl), false, trim, None));
        self.uv_box.push(uv_box);
    }
    fn rect(&mut self, origin: [f64; 3], normal: Vector3, reference: Vector3, hu: f64, hv: f64) {
        self.plane(origin, normal, reference, Trim::Rect { u: [-hu, hu], v: [-hv, hv] }, [-hu, hu, -hv, hv]);
    }

    /// Samples about one point per `spacing²` of each face, uniformly, on the exact face.
    fn sample(&self, spacing: f64, rng: &mut ChaCha8Rng) -> Vec<(Point3, Vector3)> {
        let mut out = Vec::new();
        for (face, b) in self.faces.iter().zip(&self.uv_box) {
            let scale_u = match &face.surface {
                mesometry_core::SurfaceGeometry::Cylinder(c) => c.radius,
                _ => 1.0,
            };
            let area = (b[1] - b[0]) * scale_u * (b[3] - b[2]);
            let tries = (area / (spacing * spacing)).round() as usize;
            for _ in 0..tries {
                let uv = [rng.random_range(b[0]..b[1]), rng.random_range(b[2]..b[3])];
                if face.contains_uv(uv) {
                    let d = face.surface.eval(uv[0], uv[1]);
                    let n = d.normal().unwrap() * if face.reversed { -1.0 } else { 1.0 };
                    out.push((d.point, n));
                }
            }
        }
        out
    }
}

/// The box [−100, 100] × [−75, 75] × [0, 100] µm, outward normals.
fn box_model() -> TestModel {
    let mut m = TestModel { faces: vec![], uv_box: vec![] };
    let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
    m.rect([100.0, 0.0, 50.0], x, y, 75.0, 50.0);
    m.rect([-100.0, 0.0, 50.0], -x, y, 75.0, 50.0);
    m.rect([0.0, 75.0, 50.0], y, x, 100.0, 50.0);
    m.rect([0.0, -75.0, 50.0], -y, x, 100.0, 50.0);
    m.rect([0.0, 0.0, 100.0], z, x, 100.0, 75.0);
    m.rect([0.0, 0.0, 0.0], -z, x, 100.0, 75.0);
    m
}

/// A stepped block — [−100, 100] × [−80, 80] × [0, 40] with a step [−100, 0] × [−80, 80] ×
/// [40, 80] — carrying a cylindrical boss of radius 30 about (50, 0), z from 40 to 90.
fn stepped_model() -> TestModel {
    let mut m = TestModel { faces: vec![], uv_box: vec![] };
    let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
    m.rect([0.0, 0.0, 0.0], -z, x, 100.0, 80.0); // bottom
    // Lower top z = 40, x ∈ [0, 100], with the boss's circle cut out (clockwise hole).
    let outer = TrimLoop::polygon(&[[-50.0, -80.0], [50.0, -80.0], [50.0, 80.0], [-50.0, 80.0]]).unwrap();
    let hole = TrimLoop::try_new(vec![TrimCurve::Arc { center: [0.0, 0.0], radius: 30.0, start_angle: 0.0, sweep: -TAU }])
        .unwrap();
    m.plane([50.0, 0.0, 40.0], z, x, Trim::Loops { loops: vec![outer, hole] }, [-50.0, 50.0, -80.0, 80.0]);
    m.rect([-50.0, 0.0, 80.0], z, x, 50.0, 80.0); // upper top
    m.rect([0.0, 0.0, 60.0], x, y, 80.0, 20.0); // step riser: u = y, v = z − 60 (x × y = z)
    m.rect([-100.0, 0.0, 40.0], -x, y, 80.0, 40.0);
    m.rect([100.0, 0.0, 20.0], x, y, 80.0, 20.0);
    // The L-shaped sides: u = x, v = z on y = −80 (axis −y, ref x: (−y) × x = z).
    let l_shape = [[-100.0, 0.0], [100.0, 0.0], [100.0, 40.0], [0.0, 40.0], [0.0, 80.0], [-100.0, 80.0]];
    let side = Trim::Loops { loops: vec![TrimLoop::polygon(&l_shape).unwrap()] };
    m.plane([0.0, -80.0, 0.0], -y, x, side, [-100.0, 100.0, 0.0, 80.0]);
    // On y = +80, v = −z (y × x = −z); the polygon's orientation is irrelevant to containment.
    let l_neg: Vec<[f64; 2]> = l_shape.iter().map(|p| [p[0], -p[1]]).collect();
    let side = Trim::Loops { loops: vec![TrimLoop::polygon(&l_neg).unwrap()] };
    m.plane([0.0, 80.0, 0.0], y, x, side, [-100.0, 100.0, -80.0, 0.0]);
    // The boss wall and its top disc.
    let axis = Placement::try_new(Point3::new(50.0, 0.0, 0.0), z, x).unwrap();
    m.faces.push(Face::new(Cylinder::try_new(axis, 30.0).unwrap(), false, Trim::Rect { u: [-PI, PI], v: [40.0, 90.0] }, None));
    m.uv_box.push([-PI, PI, 40.0, 90.0]);
    let disc = TrimLoop::try_new(vec![TrimCurve::Arc { center: [0.0, 0.0], radius: 30.0, start_angle: 0.0, sweep: TAU }])
        .unwrap();
    m.plane([50.0, 0.0, 90.0], z, x, Trim::Loops { loops: vec![disc] }, [-30.0, 30.0, -30.0, 30.0]);
    m
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    // Box–Muller.
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

fn unit_vector(rng: &mut ChaCha8Rng) -> Vector3 {
    loop {
        let v = Vector3::new(gauss(rng), gauss(rng), gauss(rng));
        if v.norm() > 1e-3 {
            return v.normalize();
        }
    }
}

fn random_rotation(rng: &mut ChaCha8Rng) -> UnitQuaternion<f64> {
    let q = nalgebra::Quaternion::new(gauss(rng), gauss(rng), gauss(rng), gauss(rng));
    UnitQuaternion::from_quaternion(q)
}

/// `truth` moved on the left by `deg` about a random axis and `um` along a random direction.
fn perturb(truth: &Isometry3<f64>, deg: f64, um: f64, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    let d = Isometry3::from_parts(
        Translation3::from(unit_vector(rng) * um),
        UnitQuaternion::from_scaled_axis(unit_vector(rng) * deg.to_radians()),
    );
    d * truth
}

/// Pose error: (rotation angle rad, translation µm).
fn pose_error(est: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    (est.rotation.angle_to(&truth.rotation), (est.translation.vector - truth.translation.vector).norm())
}

/// Model-frame points → cloud frame, for a cloud → model truth transform.
fn to_cloud(pts: &[Point3], truth: &Isometry3<f64>) -> Vec<Point3> {
    pts.iter().map(|p| truth.inverse_transform_point(p)).collect()
}

#[test]
fn jacobian_matches_finite_differences() {
    let m = stepped_model();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let samples = m.sample(6.0, &mut rng);
    let (mut checked, mut boundary) = (0, 0);
    let mut worst = 0.0f64;
    for (i, (p, n)) in samples.iter().enumerate() {
        // Off the surface along the normal and sideways. Every other point goes outward
        // and up to 30 µm along the face: beyond a convex edge it is then outside every
        // trim and measured to the trim boundary.
        let q = if i % 2 == 0 {
            let tangent = n.cross(&unit_vector(&mut rng)).normalize();
            p + n * rng.random_range(0.5..5.0) + tangent * rng.random_range(0.0..30.0)
        } else {
            p + n * rng.random_range(-3.0..3.0) + unit_vector(&mut rng) * rng.random_range(0.0..3.0)
        };
        let c = m.closest(&q, f64::INFINITY).unwrap();
        let row = distance_jacobian(&q, &c);
        // Central differences with h = 1e-6 rad (≤ 1.5e-4 µm of motion) and 1e-4 µm: the
        // truncation error h²·d'''/6 is < 1e-9 for curvatures ≥ 1/30 µm⁻¹ at these lever
        // arms, the rounding error ε·|d|/h ≈ 1e-16·30/1e-6 ≈ 3e-9 (1.7e-8 seen).
        let (hr, ht) = (1e-6, 1e-4);
        let mut fd = [0.0; 6];
        let mut same_branch = true;
        for k in 0..6 {
            let (qp, qm, h) = if k < 3 {
                let e = Vector3::ith(k, hr);
                (UnitQuaternion::from_scaled_axis(e) * q, UnitQuaternion::from_scaled_axis(-e) * q, hr)
            } else {
                let e = Vector3::ith(k - 3, ht);
                (q + e, q - e, ht)
            };
            let (cp, cm) = (m.project_onto_face(c.face, &qp), m.project_onto_face(c.face, &qm));
            // A step that crosses the trim edge changes the distance function's branch.
            same_branch &= cp.on_boundary == c.on_boundary && cm.on_boundary == c.on_boundary;
            fd[k] = (cp.signed_distance - cm.signed_distance) / (2.0 * h);
        }
        if !same_branch || c.signed_distance.abs() < 1e-3 {
            continue;
        }
        for k in 0..6 {
            let err = (fd[k] - row[k]).abs() / (1.0 + row[k].abs());
            worst = worst.max(err);
            assert!(err < 1e-6, "q {q:?} face {} boundary {} k {k}: fd {} vs {}", c.face, c.on_boundary, fd[k], row[k]);
        }
        checked += 1;
        boundary += c.on_boundary as usize;
    }
    println!("jacobian rows checked: {checked} ({boundary} on trim boundaries), worst relative error {worst:.2e}");
    assert!(checked > 400 && boundary > 50, "{checked} checked, {boundary} on boundaries");
}

#[test]
fn noise_free_cloud_recovers_the_pose_exactly() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for (name, m) in [("box", box_model()), ("stepped", stepped_model())] {
        let pts: Vec<Point3> = m.sample(3.0, &mut rng).into_iter().map(|(p, _)| p).collect();
        for trial in 0..3 {
            // Any orientation of the cloud; the start a few degrees / tens of µm off.
            let truth = Isometry3::from_parts(Translation3::from(unit_vector(&mut rng) * 500.0), random_rotation(&mut rng));
            let cloud = to_cloud(&pts, &truth);
            let init = perturb(&truth, 3.0, 20.0, &mut rng);
            let reg = register(&cloud, &m, &init, &RegisterOptions::default()).unwrap();
            let (er, et) = pose_error(&reg.transform, &truth);
            println!(
                "{name} #{trial}: {} points, {} iterations, rotation error {er:.2e} rad, translation error {et:.2e} µm, rms {:.2e}",
                cloud.len(),
                reg.iterations,
                reg.rms
            );
            assert!(reg.converged);
            // Exact data, exact projections: only rounding remains (≈1e-13 µm on 100 µm).
            assert!(er < 1e-8 && et < 1e-6, "{name} #{trial}: {er:e} rad, {et:e} µm");
            assert_eq!(reg.inliers, cloud.len());
        }
    }
}

/// A noisy, incomplete, outlier-ridden scan of `m` in the cloud frame of `truth`; returns
/// the cloud and which points are outliers.
fn bad_scan(m: &TestModel, spacing: f64, truth: &Isometry3<f64>, sigma: f64, rng: &mut ChaCha8Rng) -> (Vec<Point3>, Vec<bool>) {
    let samples = m.sample(spacing, rng);
    // 30 % missing: a contiguous half-space cut off along a fixed oblique direction.
    let dir = Vector3::new(1.0, 0.7, 0.4).normalize();
    let mut proj: Vec<f64> = samples.iter().map(|(p, _)| p.coords.dot(&dir)).collect();
    proj.sort_by(f64::total_cmp);
    let cut = proj[(0.7 * proj.len() as f64) as usize];
    let mut cloud = Vec::new();
    let mut outlier = Vec::new();
    for (p, n) in samples.iter().filter(|(p, _)| p.coords.dot(&dir) < cut) {
        let mut q = p + Vector3::new(gauss(rng), gauss(rng), gauss(rng)) * sigma;
        let is_out = rng.random_bool(0.2);
        if is_out {
            // Particles (outside) and burrs / voids (inside), 5–30 µm off the surface.
            let s = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            q += n * (s * rng.random_range(5.0..30.0));
        }
        cloud.push(truth.inverse_transform_point(&q));
        outlier.push(is_out);
    }
    (cloud, outlier)
}

#[test]
fn robust_fit_sheds_outliers_and_missing_data() {
    let m = stepped_model();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let truth = Isometry3::from_parts(Translation3::new(-300.0, 120.0, 40.0), random_rotation(&mut rng));
    let (cloud, outlier) = bad_scan(&m, 1.5, &truth, 0.2, &mut rng);
    let init = perturb(&truth, 3.0, 20.0, &mut rng);
    let reg = register(&cloud, &m, &init, &RegisterOptions::default()).unwrap();
    let (er, et) = pose_error(&reg.transform, &truth);
    let n_out = outlier.iter().filter(|&&o| o).count();
    // An outlier that landed within ~1 µm of another face is indistinguishable from a good
    // point there; count only those more than 2 µm from every face at the true pose.
    let detectable: Vec<bool> = cloud
        .iter()
        .zip(&outlier)
        .map(|(p, &o)| o && m.closest(&(truth * p), 2.0).is_none())
        .collect();
    let out_in = detectable.iter().zip(&reg.inlier).filter(|(&o, &i)| o && i).count();
    let good_out = outlier.iter().zip(&reg.inlier).filter(|(&o, &i)| !o && !i).count();
    println!(
        "robust: {} points ({n_out} outliers), {} inliers, {} iterations, rotation error {:.2} µrad, translation error {:.4} µm, \
         sigma0 {:.4} µm, σ_rot {:?} µrad, σ_t {:?} µm; outliers kept {out_in}, good points rejected {good_out}",
        cloud.len(),
        reg.inliers,
        reg.iterations,
        er * 1e6,
        et,
        reg.sigma0,
        reg.rotation_sigma_urad,
        reg.translation_sigma_um
    );
    assert!(reg.converged);
    // 0.05 voxel of 1.77 µm in translation. The rotation of this 200 µm part is only known
    // to ~35 µrad (σ₀/√n over a ~100 µm lever), so it is held to 5 reported σ (the gear
    // test holds its 340 µm radius to 20 µrad).
    let sigma_rot = reg.rotation_sigma_urad.iter().map(|s| s * s).sum::<f64>().sqrt() * 1e-6;
    assert!(et < 0.0885 && er < 5.0 * sigma_rot, "{et} µm, {er} rad (σ {sigma_rot})");
    // Tukey's cut-off at 4.685 robust scales (≈ 1.3 µm here) rejects every outlier more
    // than 2 µm from every face; good points beyond ~6σ do not occur.
    assert_eq!(out_in, 0, "{out_in} detectable outliers kept");
    assert!(good_out as f64 <= 0.01 * (cloud.len() - n_out) as f64, "{good_out} good points rejected");
    assert!((reg.sigma0 - 0.2).abs() < 0.02, "sigma0 {}", reg.sigma0);
}

#[test]
fn reported_uncertainty_is_honest() {
    let m = stepped_model();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let pts: Vec<(Point3, Vector3)> = m.sample(6.0, &mut rng);
    let truth = Isometry3::from_parts(Translation3::new(20.0, -10.0, 5.0), UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3));
    let runs = 30;
    let sigma = 0.5;
    let mut errs: Vec<[f64; 6]> = Vec::new();
    let mut reported = [0.0f64; 6];
    for _ in 0..runs {
        let cloud: Vec<Point3> = pts
            .iter()
            .map(|(p, _)| truth.inverse_transform_point(&(p + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * sigma)))
            .collect();
        let init = perturb(&truth, 1.0, 5.0, &mut rng);
        let reg = register(&cloud, &m, &init, &RegisterOptions::default()).unwrap();
        assert!(reg.converged);
        // The error as the left perturbation of the truth, in the covariance's coordinates.
        let d = reg.transform * truth.inverse();
        let w = d.rotation.scaled_axis();
        let t = d.translation.vector;
        errs.push([w.x, w.y, w.z, t.x, t.y, t.z]);
        for k in 0..6 {
            reported[k] += reg.covariance[(k, k)] / runs as f64;
        }
    }
    let names = ["rx", "ry", "rz", "tx", "ty", "tz"];
    let mut line = String::new();
    for k in 0..6 {
        // The truth is known, so the spread is the RMS about it (n degrees of freedom).
        let spread = (errs.iter().map(|e| e[k] * e[k]).sum::<f64>() / runs as f64).sqrt();
        let ratio = spread / reported[k].sqrt();
        line += &format!(" {}: {ratio:.2}", names[k]);
        // With 30 runs the RMS of a Gaussian has a relative standard error of 1/√60 ≈ 13 %:
        // a ratio outside [0.5, 2] is a > 5σ event for an honest σ.
        assert!((0.5..=2.0).contains(&ratio), "{}: spread {spread:e} vs reported {:e}", names[k], reported[k].sqrt());
    }
    println!("spread / reported σ over {runs} runs:{line}");
}

#[test]
fn locked_dof_stay_at_their_initial_value() {
    let m = stepped_model();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let pts: Vec<Point3> = m.sample(3.0, &mut rng).into_iter().map(|(p, _)| p).collect();
    let truth = Isometry3::from_parts(Translation3::new(30.0, 40.0, -20.0), random_rotation(&mut rng));
    let cloud = to_cloud(&pts, &truth);
    // Lock rx and tz; start away from the truth in the free parameters only:
    // R₀ = exp(−θ)·R, t₀ = t − τ with θ_x = 0, τ_z = 0.
    let locked = [true, false, false, false, false, true];
    let theta = Vector3::new(0.0, 0.03, -0.04);
    let tau = Vector3::new(15.0, -12.0, 0.0);
    let init = Isometry3::from_parts(
        Translation3::from(truth.translation.vector - tau),
        UnitQuaternion::from_scaled_axis(-theta) * truth.rotation,
    );
    let opts = RegisterOptions { locked, ..Default::default() };
    let reg = register(&cloud, &m, &init, &opts).unwrap();
    let (er, et) = pose_error(&reg.transform, &truth);
    let x = (reg.transform.rotation * init.rotation.inverse()).scaled_axis();
    println!("locked rx, tz: rotation error {er:.2e}, translation error {et:.2e}, θ_x {:e}", x.x);
    assert!(reg.converged && er < 1e-8 && et < 1e-6, "{er} {et}");
    assert_eq!(reg.transform.translation.vector.z, init.translation.vector.z);
    assert!(x.x.abs() < 1e-15, "θ_x = {}", x.x);
    // Locked rotations and a locked translation: no variance there (with free rotations
    // a locked translation may still show variance, as a rotation about the model origin
    // moves the registered cloud's origin).
    let opts = RegisterOptions { locked: [true, true, true, false, false, true], ..Default::default() };
    let noisy: Vec<Point3> = cloud.iter().map(|p| p + unit_vector(&mut rng) * 0.1).collect();
    let reg = register(&noisy, &m, &truth, &opts).unwrap();
    assert_eq!(reg.transform.rotation, truth.rotation);
    assert_eq!(reg.transform.translation.vector.z, truth.translation.vector.z);
    assert_eq!(reg.translation_sigma_um[2], 0.0);
    assert_eq!(reg.rotation_sigma_urad, [0.0; 3]);
    assert!(reg.translation_sigma_um[0] > 0.0 && reg.translation_sigma_um[1] > 0.0);

    // Everything locked: the initial pose comes back unchanged.
    let opts = RegisterOptions { locked: [true; 6], ..Default::default() };
    let reg = register(&cloud, &m, &init, &opts).unwrap();
    assert_eq!(reg.transform, init);
    assert_eq!(reg.covariance, nalgebra::Matrix6::zeros());
}

#[test]
fn degenerate_geometry_names_the_unconstrained_dof() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    // A single plane z = 0: rotation about z and in-plane translation are free.
    let mut plane = TestModel { faces: vec![], uv_box: vec![] };
    plane.rect([0.0, 0.0, 0.0], Vector3::z(), Vector3::x(), 100.0, 100.0);
    let pts: Vec<Point3> = plane.sample(5.0, &mut rng).into_iter().map(|(p, _)| p).collect();
    let r = register(&pts, &plane, &Isometry3::identity(), &RegisterOptions::default());
    assert_eq!(r, Err(CoreError::Unconstrained { dofs: vec!["rz".into(), "tx".into(), "ty".into()] }));
    // Its tilt and height are fixed: locking the free three makes it solvable.
    let opts = RegisterOptions { locked: [false, false, true, true, true, false], ..Default::default() };
    let lifted: Vec<Point3> = pts.iter().map(|p| p + Vector3::new(0.0, 0.0, 1.5)).collect();
    let reg = register(&lifted, &plane, &Isometry3::identity(), &opts).unwrap();
    assert!((reg.transform.translation.vector.z + 1.5).abs() < 1e-9);

    // A cylinder about the z axis: rotation about and translation along the axis are free.
    let mut cyl = TestModel { faces: vec![], uv_box: vec![] };
    cyl.faces.push(Face::new(
        Cylinder::try_new(Placement::identity(), 50.0).unwrap(),
        false,
        Trim::Rect { u: [-PI, PI], v: [0.0, 100.0] },
        None,
    ));
    cyl.uv_box.push([-PI, PI, 0.0, 100.0]);
    let pts: Vec<Point3> = cyl.sample(5.0, &mut rng).into_iter().map(|(p, _)| p).collect();
    let r = register(&pts, &cyl, &Isometry3::identity(), &RegisterOptions::default());
    assert_eq!(r, Err(CoreError::Unconstrained { dofs: vec!["rz".into(), "tz".into()] }));
}

#[test]
fn bad_input_is_a_typed_error() {
    let m = box_model();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let pts: Vec<Point3> = m.sample(10.0, &mut rng).into_iter().map(|(p, _)| p).collect();
    let id = Isometry3::identity();
    let d = RegisterOptions::default();
    assert!(matches!(register(&[], &m, &id, &d), Err(CoreError::InvalidInput(_))));
    let mut nan = pts.clone();
    nan[3].y = f64::NAN;
    assert!(matches!(register(&nan, &m, &id, &d), Err(CoreError::InvalidGeometry(_))));
    // Five points only.
    assert!(matches!(register(&pts[..5], &m, &id, &d), Err(CoreError::InvalidInput(_))));
    // No point within the correspondence distance.
    let far: Vec<Point3> = pts.iter().map(|p| p + Vector3::new(1000.0, 0.0, 0.0)).collect();
    let o = RegisterOptions { max_correspondence_distance: Some(1e-3), ..Default::default() };
    assert!(matches!(register(&far, &m, &id, &o), Err(CoreError::InvalidInput(_))));
    let o = RegisterOptions { weights: Some(vec![1.0; 3]), ..Default::default() };
    assert!(matches!(register(&pts, &m, &id, &o), Err(CoreError::InvalidInput(_))));
    let o = RegisterOptions { weights: Some(vec![-1.0; pts.len()]), ..Default::default() };
    assert!(matches!(register(&pts, &m, &id, &o), Err(CoreError::InvalidInput(_))));
    let o = RegisterOptions { reassign_every: 0, ..Default::default() };
    assert!(matches!(register(&pts, &m, &id, &o), Err(CoreError::InvalidInput(_))));
    let o = RegisterOptions { robust: Robust::Tukey { c: 0.0 }, ..Default::default() };
    assert!(matches!(register(&pts, &m, &id, &o), Err(CoreError::InvalidInput(_))));
    let o = RegisterOptions { step_tolerance: f64::NAN, ..Default::default() };
    assert!(matches!(register(&pts, &m, &id, &o), Err(CoreError::InvalidInput(_))));

    // Running out of iterations is a result, not an error.
    let truth = Isometry3::translation(5.0, -3.0, 2.0);
    let cloud = to_cloud(&pts, &truth);
    let o = RegisterOptions { max_iterations: 1, ..Default::default() };
    let reg = register(&cloud, &m, &perturb(&truth, 3.0, 10.0, &mut rng), &o).unwrap();
    assert!(!reg.converged);
    assert_eq!(reg.iterations, 1);
    assert!(reg.rms.is_finite() && reg.covariance.iter().all(|c| c.is_finite()));
}

#[test]
fn apriori_weights_act_as_point_multiplicities() {
    let m = stepped_model();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let truth = Isometry3::from_parts(Translation3::new(10.0, 0.0, -5.0), UnitQuaternion::from_euler_angles(0.2, 0.1, -0.4));
    let (cloud, outlier) = bad_scan(&m, 4.0, &truth, 0.3, &mut rng);
    let init = perturb(&truth, 1.0, 5.0, &mut rng);
    let ls = RegisterOptions { robust: Robust::None, ..Default::default() };

    // Zero weight on the outliers = plain least squares on the good points alone.
    let w: Vec<f64> = outlier.iter().map(|&o| if o { 0.0 } else { 1.0 }).collect();
    let a = register(&cloud, &m, &init, &RegisterOptions { weights: Some(w), ..ls.clone() }).unwrap();
    let good: Vec<Point3> = cloud.iter().zip(&outlier).filter(|(_, &o)| !o).map(|(p, _)| *p).collect();
    let b = register(&good, &m, &init, &ls).unwrap();
    let (er, et) = pose_error(&a.transform, &b.transform);
    // Same normal equations up to summation order: agreement to rounding of the solve.
    assert!(er < 1e-12 && et < 1e-10, "{er} {et}");
    assert!((a.sigma0 - b.sigma0).abs() < 1e-12 && a.inliers == b.inliers);

    // Doubling every weight leaves the pose and the covariance unchanged and scales σ₀ by √2.
    let c = register(&good, &m, &init, &RegisterOptions { weights: Some(vec![2.0; good.len()]), ..ls.clone() }).unwrap();
    let (er, et) = pose_error(&c.transform, &b.transform);
    assert!(er < 1e-12 && et < 1e-10, "{er} {et}");
    assert!((c.sigma0 / b.sigma0 - 2f64.sqrt()).abs() < 1e-9);
    for k in 0..6 {
        assert!((c.covariance[(k, k)] / b.covariance[(k, k)] - 1.0).abs() < 1e-8);
    }

    // Plain least squares on the polluted cloud is visibly worse than the robust default.
    let plain = register(&cloud, &m, &init, &ls).unwrap();
    let robust = register(&cloud, &m, &init, &RegisterOptions::default()).unwrap();
    let (_, e_plain) = pose_error(&plain.transform, &truth);
    let (_, e_robust) = pose_error(&robust.transform, &truth);
    println!("translation error: plain LS {e_plain:.4} µm, robust {e_robust:.4} µm");
    assert!(e_robust < e_plain);

    // A particle 60 µm above the top face: beyond a 10 µm correspondence distance it is
    // ignored — the same fit as without it, and its points have no face.
    let blob_centre = truth.inverse_transform_point(&Point3::new(-50.0, 0.0, 140.0));
    let mut with_blob = good.clone();
    with_blob.extend((0..500).map(|_| blob_centre + unit_vector(&mut rng) * rng.random_range(0.0..5.0)));
    let o = RegisterOptions { max_correspondence_distance: Some(10.0), ..ls.clone() };
    let d = register(&with_blob, &m, &init, &o).unwrap();
    let e = register(&good, &m, &init, &o).unwrap();
    let (er, et) = pose_error(&d.transform, &e.transform);
    assert!(er < 1e-12 && et < 1e-10, "{er} {et}");
    assert!(d.faces[good.len()..].iter().all(|f| f.is_none()));
    assert!(d.inlier[good.len()..].iter().all(|&i| !i));
    assert_eq!(d.inliers, e.inliers);
}

/// The box [−hx, hx] × [−hy, hy] × [0, h] µm, outward normals (the faces of [`box_model`]
/// for any size).
fn cuboid(hx: f64, hy: f64, h: f64) -> TestModel {
    let mut m = TestModel { faces: vec![], uv_box: vec![] };
    let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
    let hz = h / 2.0;
    m.rect([hx, 0.0, hz], x, y, hy, hz);
    m.rect([-hx, 0.0, hz], -x, y, hy, hz);
    m.rect([0.0, hy, hz], y, x, hx, hz);
    m.rect([0.0, -hy, hz], -y, x, hx, hz);
    m.rect([0.0, 0.0, h], z, x, hx, hy);
    m.rect([0.0, 0.0, 0.0], -z, x, hx, hy);
    m
}

/// A part whose top face is 8 µm proud of nominal (a size deviation to be measured) and a
/// fifth of whose points are scattered outliers: the robust weights are relative to each
/// face's own residual population, so the offset face stays in, the outliers go, and the
/// pose is the least-squares pose of the clean part — the compromise that splits the
/// 8 µm between top and bottom.
#[test]
fn offset_face_is_measured_not_rejected() {
    let nominal = box_model();
    let as_built = cuboid(100.0, 75.0, 108.0);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    // Points at least 6 µm from every edge of the as-built box: the least-squares pose
    // lowers it by ~4 µm, and a sidewall band above the nominal edge would be measured to
    // that edge, neither on its face's population nor an outlier of the kind tested here.
    let (lo, hi) = ([-100.0, -75.0, 0.0], [100.0, 75.0, 108.0]);
    let samples: Vec<(Point3, Vector3)> = as_built
        .sample(1.5, &mut rng)
        .into_iter()
        .filter(|(p, _)| (0..3).filter(|&k| (p[k] - lo[k]).abs().min((p[k] - hi[k]).abs()) < 6.0).count() <= 1)
        .collect();
    let truth = Isometry3::from_parts(Translation3::new(150.0, -80.0, 60.0), random_rotation(&mut rng));
    let noisy = |p: &Point3, rng: &mut ChaCha8Rng| p + Vector3::new(gauss(rng), gauss(rng), gauss(rng)) * 0.2;
    let clean_model: Vec<Point3> = samples.iter().map(|(p, _)| noisy(p, &mut rng)).collect();
    let top: Vec<bool> = samples.iter().map(|(_, n)| n.z > 0.5).collect();
    // Outliers: copies of random samples 5–30 µm off their surface, either side, added so
    // that they are 20 % of the cloud.
    let n_out = clean_model.len() / 4;
    let outliers_model: Vec<Point3> = (0..n_out)
        .map(|_| {
            let (p, n) = samples[rng.random_range(0..samples.len())];
            let s = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            noisy(&(p + n * (s * rng.random_range(5.0..30.0))), &mut rng)
        })
        .collect();
    let clean = to_cloud(&clean_model, &truth);
    let mut cloud = clean.clone();
    cloud.extend(to_cloud(&outliers_model, &truth));
    let init = perturb(&truth, 3.0, 20.0, &mut rng);

    // The independent reference: plain least squares on the clean cloud.
    let ls = register(&clean, &nominal, &init, &RegisterOptions { robust: Robust::None, ..Default::default() }).unwrap();
    assert!(ls.converged);
    let reg = register(&cloud, &nominal, &init, &RegisterOptions::default()).unwrap();
    let (er, et) = pose_error(&reg.transform, &ls.transform);

    // Each face's population at the reference pose: the median residual of its clean
    // points (brute-force nearest faces).
    let residual = |p: &Point3| nominal.closest(&(ls.transform * p), f64::INFINITY).unwrap();
    let mut by_face: Vec<Vec<f64>> = vec![Vec::new(); nominal.faces.len()];
    for p in &clean {
        let c = residual(p);
        by_face[c.face as usize].push(c.signed_distance);
    }
    let centre: Vec<f64> = by_face
        .iter_mut()
        .map(|v| {
            v.sort_by(f64::total_cmp);
            if v.is_empty() { 0.0 } else { v[v.len() / 2] }
        })
        .collect();
    let n_clean = clean.len();
    let detectable: Vec<bool> = cloud[n_clean..]
        .iter()
        .map(|p| {
            let c = residual(p);
            (c.signed_distance - centre[c.face as usize]).abs() > 2.0
        })
        .collect();
    let kept = detectable.iter().zip(&reg.inlier[n_clean..]).filter(|(&d, &i)| d && i).count();
    let n_top = top.iter().filter(|&&t| t).count();
    let top_in = top.iter().zip(&reg.inlier[..n_clean]).filter(|(&t, &i)| t && i).count();
    let clean_out = reg.inlier[..n_clean].iter().filter(|&&i| !i).count();
    println!(
        "offset top: {} points ({n_out} outliers, {} detectable), {} inliers, {} iterations; top {top_in}/{n_top} inliers, \
         top centre {:.3} µm, bottom {:.3} µm; detectable outliers kept {kept}, clean points rejected {clean_out}; \
         pose vs clean least squares {:.3} µrad, {:.2e} µm",
        cloud.len(),
        detectable.iter().filter(|&&d| d).count(),
        reg.inliers,
        reg.iterations,
        centre[4],
        centre[5],
        er * 1e6,
        et
    );
    assert!(reg.converged);
    // Least squares splits the 8 µm between the two equal faces (independent of the fit
    // under test: these are the reference pose's medians).
    assert!((centre[4] - 4.0).abs() < 0.1 && (centre[5] - 4.0).abs() < 0.1, "{} {}", centre[4], centre[5]);
    assert!(top_in as f64 >= 0.95 * n_top as f64, "top: {top_in} of {n_top} inliers");
    assert_eq!(kept, 0, "{kept} detectable outliers kept");
    // With every outlier rejected and no clean point beyond the cut-off (> 6σ), the final
    // pass solves the reference's normal equations: equal to the step tolerance (1e-4 µm)
    // and its rotation over the 100 µm lever (1e-6 rad); the bounds leave room for a few
    // undetectable outliers (≤ 2 µm each among ~50k points: < 1e-3 µm).
    assert!(et < 0.01 && er < 5e-6, "{et} µm, {er} rad");
}
