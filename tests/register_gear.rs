//! Fine registration onto the nominal LIGA gear (1812 planes, 32 cylinders): clouds
//! sampled on its exact faces, moved to a random pose, registered back through the model
//! index. The truth is the pose the clouds were generated with.
use mesometry_cad::{liga_gear, GearParams};
use mesometry_core::index::ModelIndex;
use mesometry_core::register::{register, ClosestFace, RegisterOptions};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Model, Point3, Vector3};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;
use std::sync::OnceLock;
use std::time::Instant;

/// The paper's voxel edge (µm).
const VOXEL: f64 = 1.77;

fn gear() -> &'static (Model, ModelIndex) {
    static GEAR: OnceLock<(Model, ModelIndex)> = OnceLock::new();
    GEAR.get_or_init(|| {
        let model = liga_gear(&Default::default()).expect("nominal gear");
        let index = ModelIndex::new(&model).expect("gear index");
        (model, index)
    })
}

/// Points and outward normals sampled on the gear's exact faces.
fn samples(spacing: f64) -> (Vec<Point3>, Vec<Vector3>) {
    let cloud = sample_surface(&gear().0, &SampleOptions { spacing, face_ids: false }).expect("sampling");
    let normals = cloud.normals.clone().expect("sample normals");
    (cloud.points, normals)
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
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

/// A uniformly random pose: any rotation, a translation of a few hundred µm.
fn random_pose(rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    let q = UnitQuaternion::from_quaternion(Quaternion::new(gauss(rng), gauss(rng), gauss(rng), gauss(rng)));
    Isometry3::from_parts(Translation3::from(unit_vector(rng) * 400.0), q)
}

/// `truth` moved on the left by `deg` about a random axis and `um` along a random direction
/// (a start coarse alignment would hand over).
fn perturb(truth: &Isometry3<f64>, deg: f64, um: f64, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(unit_vector(rng) * um),
        UnitQuaternion::from_scaled_axis(unit_vector(rng) * deg.to_radians()),
    ) * truth
}

/// The error as the left perturbation `T_est·T_true⁻¹` — the coordinates of the reported
/// covariance: (rotation vector rad, translation µm).
fn left_error(est: &Isometry3<f64>, truth: &Isometry3<f64>) -> (Vector3, Vector3) {
    let d = est * truth.inverse();
    (d.rotation.scaled_axis(), d.translation.vector)
}

#[test]
fn noise_free_gear_in_any_pose_is_recovered_exactly() {
    let (pts, _) = samples(4.0);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for trial in 0..3 {
        let truth = random_pose(&mut rng);
        let cloud: Vec<Point3> = pts.iter().map(|p| truth.inverse_transform_point(p)).collect();
        // 2° about any axis moves the rim by 12 µm: within half a tooth pitch (17 µm), so
        // the start is in the basin of the true pose, not of a neighbouring tooth.
        let init = perturb(&truth, 2.0, 20.0, &mut rng);
        let t = Instant::now();
        let reg = register(&cloud, &gear().1, &init, &RegisterOptions::default()).unwrap();
        let secs = t.elapsed().as_secs_f64();
        let er = reg.transform.rotation.angle_to(&truth.rotation);
        let et = (reg.transform.translation.vector - truth.translation.vector).norm();
        println!(
            "noise-free #{trial}: {} points, {} iterations in {secs:.2} s, rotation error {er:.2e} rad, \
             translation error {et:.2e} µm, rms {:.2e} µm",
            cloud.len(),
            reg.iterations,
            reg.rms
        );
        assert!(reg.converged);
        // Exact samples onto exact faces: only rounding remains.
        assert!(er < 1e-8 && et < 1e-6, "#{trial}: {er:e} rad, {et:e} µm");
        // A few samples lie in the slivers between a concave trim arc and its chords (the
        // sampler projects tessellation points onto the surface, not into the trim): up to
        // the 0.05 µm chordal tolerance off the face, they are rightly not inliers.
        assert!(reg.inliers as f64 >= 0.999 * cloud.len() as f64, "{} inliers", reg.inliers);
    }
}

#[test]
fn noisy_incomplete_gear_with_outliers_within_a_twentieth_voxel() {
    let (pts, normals) = samples(2.5);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let truth = random_pose(&mut rng);
    // 30 % of the surface missing: a contiguous 108° sector of the gear.
    let mut cloud = Vec::new();
    let mut outlier = Vec::new();
    for (p, n) in pts.iter().zip(&normals) {
        if p.y.atan2(p.x).rem_euclid(TAU) < 0.3 * TAU {
            continue;
        }
        let mut q = p + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.2;
        let is_out = rng.random_bool(0.2);
        if is_out {
            // Particles, burrs and voids: 5–30 µm off the surface, either side.
            let s = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            q += n * (s * rng.random_range(5.0..30.0));
        }
        cloud.push(truth.inverse_transform_point(&q));
        outlier.push(is_out);
    }
    let init = perturb(&truth, 2.0, 20.0, &mut rng);
    let t = Instant::now();
    let reg = register(&cloud, &gear().1, &init, &RegisterOptions::default()).unwrap();
    let secs = t.elapsed().as_secs_f64();
    let er = reg.transform.rotation.angle_to(&truth.rotation);
    let et = (reg.transform.translation.vector - truth.translation.vector).norm();
    let (_, d) = left_error(&reg.transform, &truth);
    let kept_out = outlier.iter().zip(&reg.inlier).filter(|(&o, &i)| o && i).count();
    println!(
        "noisy: {} points ({} outliers), {} inliers ({kept_out} outliers among them), {} iterations in {secs:.2} s; \
         rotation error {:.2} µrad, translation error {et:.4} µm (left perturbation {:.4} µm); sigma0 {:.4} µm, \
         σ_rot {:.2?} µrad, σ_t {:.4?} µm",
        cloud.len(),
        outlier.iter().filter(|&&o| o).count(),
        reg.inliers,
        reg.iterations,
        er * 1e6,
        d.norm(),
        reg.sigma0,
        reg.rotation_sigma_urad,
        reg.translation_sigma_um
    );
    assert!(reg.converged);
    // The bounds: 0.05 voxel and 20 µrad. The statistical error with ~150k inliers
    // at σ = 0.2 µm is ~1e-3 µm and ~2 µrad, so only a bias from the outliers or the
    // missing sector could break them.
    assert!(et < 0.05 * VOXEL && er < 20e-6, "{et} µm, {er} rad");
    assert!((reg.sigma0 - 0.2).abs() < 0.02, "sigma0 {}", reg.sigma0);
}

#[test]
fn reported_uncertainty_matches_the_spread_of_repeated_scans() {
    let (pts, _) = samples(8.0);
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let truth = random_pose(&mut rng);
    let runs = 20;
    let mut sum_sq = [0.0f64; 6];
    let mut reported = [0.0f64; 6];
    let t = Instant::now();
    for _ in 0..runs {
        let cloud: Vec<Point3> = pts
            .iter()
            .map(|p| {
                let q = p + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.2;
                truth.inverse_transform_point(&q)
            })
            .collect();
        let init = perturb(&truth, 1.0, 10.0, &mut rng);
        let reg = register(&cloud, &gear().1, &init, &RegisterOptions::default()).unwrap();
        assert!(reg.converged);
        let (w, d) = left_error(&reg.transform, &truth);
        let e = [w.x, w.y, w.z, d.x, d.y, d.z];
        for k in 0..6 {
            sum_sq[k] += e[k] * e[k];
            reported[k] += reg.covariance[(k, k)] / runs as f64;
        }
    }
    let names = ["rx", "ry", "rz", "tx", "ty", "tz"];
    let mut line = String::new();
    for k in 0..6 {
        // RMS about the known truth (20 degrees of freedom): relative standard error
        // 1/√40 ≈ 16 %, so a factor of 2 either way is a > 4σ event for an honest σ.
        let spread = (sum_sq[k] / runs as f64).sqrt();
        let sigma = reported[k].sqrt();
        let ratio = spread / sigma;
        line += &format!(" {}: {ratio:.2} ({spread:.2e}/{sigma:.2e})", names[k]);
        assert!((0.5..=2.0).contains(&ratio), "{}: spread {spread:e}, reported {sigma:e}", names[k]);
    }
    println!(
        "spread / reported σ over {runs} scans of {} points ({:.1} s):{line}",
        pts.len(),
        t.elapsed().as_secs_f64()
    );
}

#[test]
fn locked_tilt_stays_at_its_initial_value() {
    let (pts, _) = samples(6.0);
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let truth = random_pose(&mut rng);
    let cloud: Vec<Point3> = pts.iter().map(|p| truth.inverse_transform_point(p)).collect();
    // Off the truth only in the free parameters (rotation about z, translation):
    // R₀ = exp(−θ)·R, t₀ = t − τ with θ_x = θ_y = 0.
    let theta = Vector3::new(0.0, 0.0, 0.02);
    let init = Isometry3::from_parts(
        Translation3::from(truth.translation.vector - Vector3::new(8.0, -5.0, 3.0)),
        UnitQuaternion::from_scaled_axis(-theta) * truth.rotation,
    );
    let opts = RegisterOptions { locked: [true, true, false, false, false, false], ..Default::default() };
    let reg = register(&cloud, &gear().1, &init, &opts).unwrap();
    let er = reg.transform.rotation.angle_to(&truth.rotation);
    let et = (reg.transform.translation.vector - truth.translation.vector).norm();
    let x = (reg.transform.rotation * init.rotation.inverse()).scaled_axis();
    println!("locked rx, ry: {} iterations, errors {er:.2e} rad, {et:.2e} µm; θ = {x:?}", reg.iterations);
    assert!(reg.converged && er < 1e-8 && et < 1e-6, "{er} {et}");
    // The locked rotation components stay zero to rounding of the quaternion products.
    assert!(x.x.abs() < 1e-15 && x.y.abs() < 1e-15, "{x:?}");
}

/// The paper's as-built gear is 161 µm thick, not 150 (and its bore 101 µm, not 100): after
/// the least-squares fit the top and bottom faces each stand 5.5 µm proud while the
/// sidewalls fit to the noise. That offset is a size deviation to be measured, so the
/// robust phases, whose weights are relative to each face's own residual population, must
/// keep both faces and the final pass must split the 11 µm by least squares.
#[test]
fn thick_as_built_gear_keeps_its_offset_faces_and_splits_the_thickness() {
    let as_built = liga_gear(&GearParams { thickness: 161.0, bore_radius: 101.0, ..Default::default() }).expect("as-built gear");
    let cloud0 = sample_surface(&as_built, &SampleOptions { spacing: 4.0, face_ids: false }).expect("sampling");
    let normals = cloud0.normals.clone().expect("sample normals");
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let truth = random_pose(&mut rng);
    let cloud: Vec<Point3> = cloud0
        .points
        .iter()
        .map(|p| truth.inverse_transform_point(&(p + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.2)))
        .collect();
    // Top and bottom samples of the as-built part (its faces are the nominal ones' outline).
    let top: Vec<bool> = normals.iter().map(|n| n.z > 0.999).collect();
    let bottom: Vec<bool> = normals.iter().map(|n| n.z < -0.999).collect();
    let init = perturb(&truth, 2.0, 10.0, &mut rng);
    let t = Instant::now();
    let reg = register(&cloud, &gear().1, &init, &RegisterOptions::default()).unwrap();
    let secs = t.elapsed().as_secs_f64();
    let index = &gear().1;
    let stats = |sel: &[bool]| {
        let (mut n, mut inl, mut sum) = (0usize, 0usize, 0.0);
        for (i, p) in cloud.iter().enumerate() {
            if !sel[i] {
                continue;
            }
            n += 1;
            inl += reg.inlier[i] as usize;
            if let Some(f) = reg.faces[i] {
                sum += index.project_onto_face(f, &(reg.transform * p)).signed_distance;
            }
        }
        (n, inl, sum / n as f64)
    };
    let (n_top, in_top, mean_top) = stats(&top);
    let (n_bot, in_bot, mean_bot) = stats(&bottom);
    // The independent truth: z is fixed by the top and bottom faces alone (every other
    // face is vertical), so least squares moves the part down by δ = 11·N_top/(N_top +
    // N_bot) and leaves the top at +11·N_bot/(N_top + N_bot), the bottom at +δ.
    let expect_top = 11.0 * n_bot as f64 / (n_top + n_bot) as f64;
    let expect_bot = 11.0 - expect_top;
    println!(
        "as-built: {} points, {} inliers, {} iterations in {secs:.2} s, converged {}; top {in_top}/{n_top} inliers, \
         mean {mean_top:.4} µm (expected {expect_top:.4}); bottom {in_bot}/{n_bot}, mean {mean_bot:.4} µm \
         (expected {expect_bot:.4}); sigma0 {:.4} µm",
        cloud.len(),
        reg.inliers,
        reg.iterations,
        reg.converged,
        reg.sigma0
    );
    assert!(reg.converged);
    assert!(in_top as f64 >= 0.95 * n_top as f64, "top: {in_top} of {n_top} inliers");
    assert!(in_bot as f64 >= 0.95 * n_bot as f64, "bottom: {in_bot} of {n_bot} inliers");
    // Beyond that truth: noise, σ·√(2/N) ≈ 0.003 µm on the means, and the sidewall bands
    // just beyond the nominal edges that stay inliers (within ~1 µm of their face's
    // population, ≈ 300 points per end on a ~5 mm perimeter at 4 µm spacing, residual
    // ~0.5 µm, half their gradient along z) pulling z by ≲ 300·0.25/9456 ≈ 0.008 µm per
    // end (0.01 seen). 0.05 µm bounds both and still pins the split of 11 µm to 1 %.
    assert!((mean_top - expect_top).abs() < 0.05 && (mean_bot - expect_bot).abs() < 0.05, "top {mean_top}, bottom {mean_bot}");
}

/// The benchmark case: ≈670k points from a 5° / 20 µm perturbed start (timing
/// only; `cargo test --release --test register_gear -- --ignored --nocapture`).
#[test]
#[ignore]
fn paper_sized_cloud_timing() {
    let (pts, _) = samples(1.5);
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let truth = random_pose(&mut rng);
    let cloud: Vec<Point3> = pts
        .iter()
        .map(|p| truth.inverse_transform_point(&(p + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.2)))
        .collect();
    let init = perturb(&truth, 5.0, 20.0, &mut rng);
    let t = Instant::now();
    let reg = register(&cloud, &gear().1, &init, &RegisterOptions::default()).unwrap();
    let secs = t.elapsed().as_secs_f64();
    let er = reg.transform.rotation.angle_to(&truth.rotation);
    let et = (reg.transform.translation.vector - truth.translation.vector).norm();
    println!(
        "{} points: {} iterations, converged {}, {secs:.3} s on {} threads; errors {:.2} µrad, {et:.4} µm",
        cloud.len(),
        reg.iterations,
        reg.converged,
        rayon::current_num_threads(),
        er * 1e6
    );
}
