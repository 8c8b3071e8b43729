//! Global registration of STEP parts from real CAD systems with 30 % cut away: the sweep
//! BENCHMARKS.md reports (ignored: the imports take seconds to a minute each).
//!
//! `TRIALS=10 cargo test --release --test register_partial_step -- --ignored --nocapture`
mod common;

use common::{gauss, random_rotation};
use mesometry_cad::read_step;
use mesometry_core::index::ModelIndex;
use mesometry_core::register::{register_from_any_pose, ClosestFace, CoarseOptions, GlobalOptions};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Point3, Vector3};
use nalgebra::{Isometry3, Translation3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;


const PARTS: [&str; 14] = [
    "step-opencascade/filletbox.step",
    "step-opencascade/gear.step",
    "step-opencascade/splinex.step",
    "step-opencascade/washer.step",
    "step-real/tr8_bv1_ug.stp",
    "step-real/screw.step",
    "step-real/occ23010.step",
    "step-real/bug3883_xr2-ct-214_l-bracket.stp",
    "step-real/bug3883_xr2-ct-214_bolt.stp",
    "step-real/bug30149_comb_bug.step",
    "step-real/trj9_io1-id-214.stp",
    "step-real/trj2_io1-in-203.stp",
    "step-real/bug25415_part_of_hdrv8w64p254_4x2_1016x502h838p.stp",
    "step-real/tr9_3dt-td.stp",
];

#[test]
#[ignore]
fn step_parts_with_30_percent_cut_away() {
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    let trials: usize = std::env::var("TRIALS").ok().and_then(|s| s.parse().ok()).unwrap_or(5);
    let mut r = ChaCha8Rng::seed_from_u64(30);
    let (mut all_right, mut all_flagged, mut wrong_trusted, mut total) = (0, 0, 0, 0);
    for part in PARTS {
        let path = data.join(part);
        let model = match read_step(&path) {
            Ok((m, _)) => m,
            Err(e) => {
                println!("{part}: not imported: {e}");
                continue;
            }
        };
        let index = ModelIndex::new(&model).unwrap();
        let (lo, hi) = model.mesh.bounds().unwrap();
        let diag = (hi - lo).norm();
        let spacing = (model.mesh.area() / 150_000.0).sqrt();
        let nominal = sample_surface(&model, &SampleOptions { spacing, face_ids: false }).unwrap().points;
        let check = sample_surface(&model, &SampleOptions { spacing: (model.mesh.area() / 4000.0).sqrt(), face_ids: false }).unwrap().points;
        let centre = Point3::from((lo.coords + hi.coords) / 2.0);
        let sigma = 1e-4 * diag;
        let (mut right_n, mut flagged_n, mut wrong_trusted_n) = (0, 0, 0);
        for trial in 0..trials {
            let dir = random_rotation(&mut r) * Vector3::z();
            let mut proj: Vec<f64> = nominal.iter().map(|p| (p - centre).dot(&dir)).collect();
            proj.sort_by(f64::total_cmp);
            let limit = proj[proj.len() * 7 / 10];
            let truth = Isometry3::from_parts(
                Translation3::new(r.random_range(-0.5..0.5) * diag, r.random_range(-0.5..0.5) * diag, r.random_range(-0.5..0.5) * diag),
                random_rotation(&mut r),
            );
            let cloud: Vec<Point3> = nominal
                .iter()
                .filter(|p| (*p - centre).dot(&dir) < limit)
                .map(|p| truth.inverse() * (p + Vector3::new(gauss(&mut r), gauss(&mut r), gauss(&mut r)) * sigma))
                .collect();
            let t = std::time::Instant::now();
            let opts = GlobalOptions { coarse: CoarseOptions { seed: trial as u64, ..Default::default() }, ..Default::default() };
            let g = register_from_any_pose(&cloud, &model, &index, &opts).unwrap();
            let secs = t.elapsed().as_secs_f64();
            let (fine, v) = (g.registration, g.verification);
            // The error motion in the model frame; right when it moves no model point by
            // more than 1e-4 of the diagonal, or when it maps the whole model onto itself
            // (a symmetric twin, whose deviations are the same).
            let e = fine.transform * truth.inverse();
            let disp = check.iter().map(|p| (e * p - p).norm()).fold(0.0, f64::max);
            let twin = check.iter().filter(|p| index.closest(&(e * **p), 1e-3 * diag).is_some_and(|c| c.signed_distance.abs() < 5e-4 * diag)).count()
                >= check.len() * 995 / 1000;
            let right = disp < 1e-4 * diag || twin;
            right_n += right as usize;
            flagged_n += (!v.trusted) as usize;
            wrong_trusted_n += (!right && v.trusted) as usize;
            println!(
                "  {part} {trial}: {} pts, {secs:.2} s, right {right} (disp {:.2e} diag, twin {twin}), trusted {}, ambiguous {}, warnings {:?}",
                cloud.len(),
                disp / diag,
                v.trusted,
                v.ambiguous,
                v.warnings
            );
        }
        println!("{part}: {} faces, right {right_n}/{trials}, flagged {flagged_n}, wrong and trusted {wrong_trusted_n}", model.faces.len());
        all_right += right_n;
        all_flagged += flagged_n;
        wrong_trusted += wrong_trusted_n;
        total += trials;
    }
    println!("all: right {all_right}/{total}, flagged {all_flagged}, wrong and trusted {wrong_trusted}");
}
