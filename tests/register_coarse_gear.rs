//! Coarse alignment of the LIGA gear from any pose (`--init auto`): 100 uniformly random
//! rotations with random translations up to the part size, for a noise-free cloud and a
//! noisy one with 20 % outliers, every one landing on the one right pose after coarse
//! alignment and a few fine iterations — never on a twin one tooth pitch (5.8°) away, nor
//! upside down. Also the datum (3-2-1) alignment of the gear on bottom / keyway flats /
//! inner hub.
use mesometry_cad::liga_gear;
use mesometry_core::index::ModelIndex;
use mesometry_core::register::datum::{datum_align, DatumPoints, DatumSpec};
use mesometry_core::register::{coarse_align, register, ClosestFace, CoarseOptions, Correspondence, RegisterOptions};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Model, Point3, Vector3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// The model index, counting its queries: a load-independent measure of the work of an
/// alignment (the machine's 2 cores are shared, so wall times vary).
struct Counting<'a> {
    inner: &'a ModelIndex,
    queries: AtomicUsize,
}

impl ClosestFace for Counting<'_> {
    fn closest(&self, p: &Point3, max_distance: f64) -> Option<Correspondence> {
        self.queries.fetch_add(1, Ordering::Relaxed);
        self.inner.closest(p, max_distance)
    }
    fn project_onto_face(&self, face: u32, p: &Point3) -> Correspondence {
        self.queries.fetch_add(1, Ordering::Relaxed);
        self.inner.project_onto_face(face, p)
    }
    fn face_count(&self) -> usize {
        self.inner.face_count()
    }
}

/// Uniformly random rotation (Shoemake's three-uniform construction of a unit quaternion).
fn random_rotation(r: &mut impl Rng) -> UnitQuaternion<f64> {
    let (u1, u2, u3): (f64, f64, f64) = (r.random(), r.random(), r.random());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        b * (TAU * u3).cos(),
        a * (TAU * u2).sin(),
        a * (TAU * u2).cos(),
        b * (TAU * u3).sin(),
    ))
}

fn gauss(r: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - r.random::<f64>();
    let u2: f64 = r.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

/// The nominal gear, its index and a surface sampling (12 µm spacing: a modest cloud
/// keeps the 200 alignments quick; the coarse search uses a 2000-point subsample anyway).
fn gear() -> (Model, ModelIndex, Vec<Point3>) {
    let model = liga_gear(&Default::default()).unwrap();
    let index = ModelIndex::new(&model).unwrap();
    let cloud = sample_surface(&model, &SampleOptions { spacing: 12.0, face_ids: false }).unwrap();
    (model, index, cloud.points)
}

/// Rotation error (degrees) and translation error (µm) of `found` against `truth`; the
/// gear's origin is on its axis at the bottom face, so the translation error is that of
/// the part's centre region.
fn errors(found: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    let rot = found.rotation.angle_to(&truth.rotation).to_degrees();
    let tr = (found.translation.vector - truth.translation.vector).norm();
    (rot, tr)
}

/// A few fine iterations: enough to go from the coarse result (already near the optimum)
/// to the least-squares pose.
fn fine_options() -> RegisterOptions {
    RegisterOptions { max_iterations: 12, ..Default::default() }
}

#[test]
fn hundred_random_poses_land_on_the_right_pose() {
    let (model, index, nominal) = gear();
    let (lo, hi) = model.mesh.bounds().unwrap();
    let size = (hi - lo).max(); // 664 µm, the addendum diameter
    let mut r = ChaCha8Rng::seed_from_u64(2004);
    let opts = CoarseOptions::default();
    let counting = Counting { inner: &index, queries: AtomicUsize::new(0) };
    println!("gear cloud: {} points, coarse subsample {}, {} candidates per alignment", nominal.len(), opts.samples, 2 * opts.axis_steps);
    for noisy in [false, true] {
        let (mut t_coarse, mut t_fine) = (0.0, 0.0);
        counting.queries.store(0, Ordering::Relaxed);
        let (mut worst_rot, mut worst_tr, mut worst_ratio) = (0.0f64, 0.0f64, f64::INFINITY);
        for trial in 0..100u64 {
            let truth = Isometry3::from_parts(
                Translation3::new(r.random_range(-size..size), r.random_range(-size..size), r.random_range(-size..size)),
                random_rotation(&mut r),
            );
            let mut pts: Vec<Point3> = nominal.clone();
            if noisy {
                // 0.5 µm Gaussian noise on every point, then 20 % of the final cloud gross
                // outliers spread over the part's bounding box (grown by 10 %).
                for p in &mut pts {
                    *p += Vector3::new(gauss(&mut r), gauss(&mut r), gauss(&mut r)) * 0.5;
                }
                let pad = 0.1 * (hi - lo);
                for _ in 0..nominal.len() / 4 {
                    pts.push(Point3::new(
                        r.random_range(lo.x - pad.x..hi.x + pad.x),
                        r.random_range(lo.y - pad.y..hi.y + pad.y),
                        r.random_range(lo.z - pad.z..hi.z + pad.z),
                    ));
                }
            }
            let cloud: Vec<Point3> = pts.iter().map(|p| truth.inverse() * p).collect();
            let t0 = Instant::now();
            let coarse = coarse_align(&cloud, &model, &counting, &CoarseOptions { seed: trial, ..opts }).unwrap();
            let t1 = Instant::now();
            let fine = register(&cloud, &index, &coarse.transform, &fine_options()).unwrap();
            let t2 = Instant::now();
            t_coarse += (t1 - t0).as_secs_f64();
            t_fine += (t2 - t1).as_secs_f64();
            let (rc, tc) = errors(&coarse.transform, &truth);
            let (rot, tr) = errors(&fine.transform, &truth);
            // The right pose, not a symmetric twin (the nearest twin, one tooth pitch
            // away, is 5.8° off; upside down is 180°). Noise-free, fine registration
            // recovers the pose to rounding; with 0.5 µm noise on ~10⁴ points the
            // statistical error is ~0.01 µm, and 12 robust iterations leave ≲ 0.2 µm of
            // outlier pull: 1 µm and 0.1° fail only for a wrong pose.
            assert!(
                rot < 0.1 && tr < 1.0,
                "{} trial {trial}: rotation error {rot:.4}°, translation error {tr:.4} µm \
                 (coarse: {rc:.4}°, {tc:.3} µm, score {:.3}, runner-up {:.3})",
                if noisy { "noisy" } else { "clean" },
                coarse.score,
                coarse.runner_up_score
            );
            worst_rot = worst_rot.max(rot);
            worst_tr = worst_tr.max(tr);
            worst_ratio = worst_ratio.min(coarse.runner_up_score / coarse.score.max(1e-12));
        }
        println!(
            "{}: 100/100 right pose; worst rotation error {worst_rot:.2e}°, translation {worst_tr:.2e} µm; \
             smallest runner-up/score {worst_ratio:.2}; coarse {:.3} s ({} nearest-face queries), fine {:.3} s per alignment",
            if noisy { "noisy + 20 % outliers" } else { "noise-free" },
            t_coarse / 100.0,
            counting.queries.load(Ordering::Relaxed) / 100,
            t_fine / 100.0
        );
    }
}

/// 3-2-1 on the gear as a CMM user sets it up: level to the bottom, rotate to the keyway
/// flats, origin at the inner hub. The keyway pair and the bore are symmetric under a
/// half turn, so the datums alone allow two poses; the whole cloud tells them apart (the
/// web arms are 100° out of phase with the flats). Datum points are exact samples of the
/// faces and the keyway pair's element comes from the flats' fitted normals, so the pose
/// is exact up to rounding whatever the balance of the two flats' samples (see
/// `register_datums_gear.rs`); fine registration then keeps it.
#[test]
fn datum_alignment_of_the_gear() {
    let (model, index, nominal) = gear();
    // Datum points from a denser sampling (3 µm) of the same surfaces, as a user probes
    // a datum more densely than the scan covers it.
    let dense = sample_surface(&model, &SampleOptions { spacing: 3.0, face_ids: true }).unwrap();
    let dense_faces: Vec<usize> = dense.scalar("face_id").unwrap().iter().map(|&f| f as usize).collect();
    let feature_points = |name: &str| -> Vec<Point3> {
        let id = model.feature_id(name).unwrap();
        (0..dense.len()).filter(|&i| model.faces[dense_faces[i]].feature == Some(id)).map(|i| dense.points[i]).collect()
    };
    let (bottom, keyway, hub) = (feature_points("bottom"), feature_points("keyway flat"), feature_points("inner hub"));
    let mut r = ChaCha8Rng::seed_from_u64(321);
    let spec = DatumSpec::new("bottom", "keyway flat", "inner hub");
    let mut worst = (0.0f64, 0.0f64);
    for trial in 0..10 {
        let truth = Isometry3::from_parts(
            Translation3::new(r.random_range(-500.0..500.0), r.random_range(-500.0..500.0), r.random_range(-500.0..500.0)),
            random_rotation(&mut r),
        );
        let cloud: Vec<Point3> = nominal.iter().map(|p| truth.inverse() * p).collect();
        let pick = |pts: &[Point3]| -> Vec<Point3> { pts.iter().map(|p| truth.inverse() * p).collect() };
        let (p, s, t) = (pick(&bottom), pick(&keyway), pick(&hub));
        let datums = DatumPoints { primary: &p, secondary: &s, tertiary: &t };
        let found = datum_align(&cloud, &datums, &model, &spec).unwrap();
        let (rot, tr) = errors(&found, &truth);
        // Lands in the basin of the right pose (not the half-turn twin): well inside half
        // a tooth pitch (2.9°) and the tooth height (23 µm).
        assert!(rot < 0.5 && tr < 5.0, "trial {trial}: datum alignment off by {rot:.4}°, {tr:.4} µm");
        let fine = register(&cloud, &index, &found, &fine_options()).unwrap();
        let (rf, tf) = errors(&fine.transform, &truth);
        // Noise-free cloud: the fine registration recovers the pose to well below 1e-6.
        assert!(rf < 1e-6 && tf < 1e-6, "trial {trial}: after fine registration {rf:e}°, {tf:e} µm");
        worst = (worst.0.max(rot), worst.1.max(tr));
    }
    println!("datum 3-2-1 on the gear: worst {:.2e}° / {:.2e} µm before fine registration", worst.0, worst.1);
}
