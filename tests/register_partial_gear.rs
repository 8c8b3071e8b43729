//! Global registration of partial, cluttered scans of the LIGA gear.
use mesometry_cad::liga_gear;
use mesometry_core::index::ModelIndex;
use mesometry_core::register::ppf::{PpfModel, PpfOptions};
use mesometry_core::register::{coarse_align, register, verify_pose, CoarseOptions, RegisterOptions, VerifyOptions};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Point3, Vector3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};
use std::time::Instant;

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

#[test]
#[ignore]
fn ppf_experiment() {
    let model = liga_gear(&Default::default()).unwrap();
    let index = ModelIndex::new(&model).unwrap();
    let t0 = Instant::now();
    let env = |k: &str, d: f64| std::env::var(k).ok().and_then(|s| s.parse().ok()).unwrap_or(d);
    let d = PpfOptions::default();
    let popts = PpfOptions { cell_fraction: env("CELL", d.cell_fraction), reference_stride: env("STRIDE", d.reference_stride as f64) as usize, max_bin_fraction: env("BINFRAC", d.max_bin_fraction), angle_bins: env("ABINS", d.angle_bins as f64) as usize, ..d };
    let ppf = PpfModel::new(&model, &popts).unwrap();
    println!("ppf model: {} samples, cell {:.2} µm, {} pairs, {:.3} s", ppf.samples().len(), ppf.cell(), ppf.pair_count(), t0.elapsed().as_secs_f64());
    let spacing: f64 = std::env::var("SPACING").ok().and_then(|s| s.parse().ok()).unwrap_or(3.0);
    let nominal = sample_surface(&model, &SampleOptions { spacing, face_ids: false }).unwrap().points;
    let (lo, hi) = model.mesh.bounds().unwrap();
    let centre = Point3::from((lo.coords + hi.coords) / 2.0);
    let mut r = ChaCha8Rng::seed_from_u64(11);
    for trial in 0..env("TRIALS", 10.0) as usize {
        let truth = Isometry3::from_parts(
            Translation3::new(r.random_range(-500.0..500.0), r.random_range(-500.0..500.0), r.random_range(-500.0..500.0)),
            random_rotation(&mut r),
        );
        // Cut 25 % away by a plane of random in-plane direction.
        let phi: f64 = r.random_range(0.0..TAU);
        let dir = Vector3::new(phi.cos(), phi.sin(), 0.0);
        let mut proj: Vec<f64> = nominal.iter().map(|p| (p - centre).dot(&dir)).collect();
        proj.sort_by(f64::total_cmp);
        let cut = proj[proj.len() * 3 / 4];
        let mut pts: Vec<Point3> = nominal
            .iter()
            .filter(|p| (*p - centre).dot(&dir) < cut)
            .map(|p| p + Vector3::new(gauss(&mut r), gauss(&mut r), gauss(&mut r)) * 0.2)
            .collect();
        let n_out = pts.len() / 9;
        let pad = 0.1 * (hi - lo);
        for _ in 0..n_out {
            pts.push(Point3::new(
                r.random_range(lo.x - pad.x..hi.x + pad.x),
                r.random_range(lo.y - pad.y..hi.y + pad.y),
                r.random_range(lo.z - pad.z..hi.z + pad.z),
            ));
        }
        let cloud: Vec<Point3> = pts.iter().map(|p| truth.inverse() * p).collect();
        let t1 = Instant::now();
        let hyp = ppf.hypotheses(&cloud);
        let dt = t1.elapsed().as_secs_f64();
        let rank = hyp.iter().position(|h| {
            h.transform.rotation.angle_to(&truth.rotation) < 15f64.to_radians()
                && (h.transform.translation.vector - truth.translation.vector).norm() < 60.0
        });
        let best = &hyp[0];
        let t2 = Instant::now();
        let co = CoarseOptions { point_pairs: if env("NOPPF", 0.0) > 0.0 { None } else { Some(popts) }, ..Default::default() };
        let coarse = coarse_align(&cloud, &model, &index, &co).unwrap();
        let t3 = Instant::now();
        let fine = register(&cloud, &index, &coarse.transform, &RegisterOptions { hold_unconstrained: true, ..Default::default() }).unwrap();
        let t4 = Instant::now();
        let t5 = Instant::now();
        let v = verify_pose(&cloud, &model, &index, &fine, &coarse.competitors, &VerifyOptions::default()).unwrap();
        println!("   scale {:.3} noise {:?} explained {:.3}", v.residual_scale, v.intrinsic_noise, v.explained_fraction);
        println!("   verify {:.3} s: trusted {} ambiguous {} inliers {:.3} coverage {:.3} margin {:?} score {:.3} sym {} warnings {:?}; comps {:?}",
            t5.elapsed().as_secs_f64(), v.trusted, v.ambiguous, v.inlier_fraction, v.coverage, v.ambiguity_margin.map(|z| (z * 10.0).round() / 10.0), v.score, v.model_symmetries.len(), v.warnings,
            v.competitors.iter().map(|c| format!("z{:.1}@{:.1}°", c.evidence, c.rotation_rad.to_degrees())).collect::<Vec<_>>());
        let rot = fine.transform.rotation.angle_to(&truth.rotation) * 1e6;
        let tr = (fine.transform.translation.vector - truth.translation.vector).norm();
        println!("   coarse {:.3} s ({} cands, {} ppf), fine {:.3} s: error {rot:.1} µrad, {tr:.3} µm; score {:.3} runner-up {:.3}; competitors {:?}",
            (t3 - t2).as_secs_f64(), coarse.candidates, coarse.point_pair_candidates, (t4 - t3).as_secs_f64(), coarse.score, coarse.runner_up_score,
            coarse.competitors.iter().map(|c| format!("{:.3}@{:.1}°", c.score, c.transform.rotation.angle_to(&truth.rotation).to_degrees())).collect::<Vec<_>>());
        println!(
            "trial {trial}: {} pts, {} hyps in {dt:.3} s; right at rank {rank:?}; best votes {} ({:.1}°, {:.1} µm); votes {:?}",
            cloud.len(),
            hyp.len(),
            best.votes,
            best.transform.rotation.angle_to(&truth.rotation).to_degrees(),
            (best.transform.translation.vector - truth.translation.vector).norm(),
            hyp.iter().take(6).map(|h| h.votes).collect::<Vec<_>>()
        );
    }
}
