//! Global registration of partial and cluttered scans of the LIGA gear, and the pose
//! verification: a quarter cut away with 10 % outliers, a single optical view, suspended
//! particles — each from uniformly random poses — land on the one right pose and are
//! trusted; half the part cut away with 20 % outliers is right or flagged, never wrong
//! and trusted; a fragment of the top face is not trusted.
//!
//! The sweep over many poses that BENCHMARKS.md reports is the ignored test
//! `partial_scan_sweep` (`TRIALS=100 CASE=cut25 cargo test --release --test
//! register_partial_gear -- --ignored --nocapture`; CASE one of complete, cut25, cut50,
//! view, particles, fragment, or mixed — each trial's case drawn at random; SPACING in
//! µm, default 1.5; SEED).
mod common;

use common::{gauss, random_rotation};
use mesometry_cad::liga_gear;
use mesometry_core::index::ModelIndex;
use mesometry_core::register::{register_from_any_pose, CoarseOptions, GlobalOptions, Verification};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Model, Point3, Vector3};
use nalgebra::{Isometry3, Translation3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};
use std::time::Instant;


/// What is done to the nominal samples before the pose is applied.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Case {
    /// The whole part, no outliers.
    Complete,
    /// A quarter of the part cut away by a plane along the axis, 10 % outliers.
    Cut25,
    /// Half cut away, 20 % outliers.
    Cut50,
    /// Only the points whose outward normal faces one random viewing direction.
    SingleView,
    /// Five suspended particles of 10–30 µm diameter in the bore and around the part.
    Particles,
    /// One 120 µm square patch of the top face.
    Fragment,
}

struct Scan {
    cloud: Vec<Point3>,
    truth: Isometry3<f64>,
}

struct Gear {
    model: Model,
    index: ModelIndex,
    points: Vec<Point3>,
    normals: Vec<Vector3>,
}

fn gear(spacing: f64) -> Gear {
    let model = liga_gear(&Default::default()).unwrap();
    let index = ModelIndex::new(&model).unwrap();
    let c = sample_surface(&model, &SampleOptions { spacing, face_ids: false }).unwrap();
    Gear { normals: c.normals.clone().unwrap(), points: c.points, model, index }
}

/// A scan of `case` at a uniformly random rotation and a translation up to 500 µm,
/// σ 0.2 µm noise.
fn scan(g: &Gear, case: Case, r: &mut ChaCha8Rng) -> Scan {
    let (lo, hi) = g.model.mesh.bounds().unwrap();
    let centre = Point3::from((lo.coords + hi.coords) / 2.0);
    let truth = Isometry3::from_parts(
        Translation3::new(r.random_range(-500.0..500.0), r.random_range(-500.0..500.0), r.random_range(-500.0..500.0)),
        random_rotation(r),
    );
    let cut = |fraction: f64, r: &mut ChaCha8Rng| -> Vec<Point3> {
        let phi: f64 = r.random_range(0.0..TAU);
        let dir = Vector3::new(phi.cos(), phi.sin(), 0.0);
        let mut proj: Vec<f64> = g.points.iter().map(|p| (p - centre).dot(&dir)).collect();
        proj.sort_by(f64::total_cmp);
        let limit = proj[((1.0 - fraction) * proj.len() as f64) as usize];
        g.points.iter().filter(|p| (*p - centre).dot(&dir) < limit).copied().collect()
    };
    let (mut pts, outliers) = match case {
        Case::Complete => (g.points.clone(), 0.0),
        Case::Cut25 => (cut(0.25, r), 0.10),
        Case::Cut50 => (cut(0.5, r), 0.20),
        Case::SingleView => {
            let v = random_rotation(r) * Vector3::z();
            (g.points.iter().zip(&g.normals).filter(|(_, n)| n.dot(&v) > 0.0).map(|(p, _)| *p).collect(), 0.0)
        }
        Case::Particles => {
            let mut pts = g.points.clone();
            for k in 0..5 {
                let radius = r.random_range(5.0..15.0);
                // In the bore, and beside the part's rim.
                let at = if k < 2 {
                    Point3::new(r.random_range(-40.0..40.0), r.random_range(-40.0..40.0), r.random_range(30.0..120.0))
                } else {
                    let a: f64 = r.random_range(0.0..TAU);
                    Point3::new(360.0 * a.cos(), 360.0 * a.sin(), r.random_range(0.0..150.0))
                };
                let n = (4.0 * PI * radius * radius / 2.25) as usize;
                for _ in 0..n {
                    let d = Vector3::new(gauss(r), gauss(r), gauss(r)).normalize();
                    pts.push(at + d * radius);
                }
            }
            (pts, 0.0)
        }
        Case::Fragment => {
            // The top-face samples within 60 µm of the one nearest (290, 0) on the top:
            // a 120 µm patch of the web ring and tooth roots.
            let top: Vec<Point3> = g.points.iter().filter(|p| (p.z - hi.z).abs() < 1e-6).copied().collect();
            let aim = Point3::new(290.0, 0.0, hi.z);
            let c = *top.iter().min_by(|a, b| (*a - aim).norm().total_cmp(&(*b - aim).norm())).unwrap();
            (top.into_iter().filter(|p| (p - c).norm() < 60.0).collect(), 0.0)
        }
    };
    for p in &mut pts {
        *p += Vector3::new(gauss(r), gauss(r), gauss(r)) * 0.2;
    }
    let n_out = (pts.len() as f64 * outliers / (1.0 - outliers)) as usize;
    let pad = 0.1 * (hi - lo);
    for _ in 0..n_out {
        pts.push(Point3::new(
            r.random_range(lo.x - pad.x..hi.x + pad.x),
            r.random_range(lo.y - pad.y..hi.y + pad.y),
            r.random_range(lo.z - pad.z..hi.z + pad.z),
        ));
    }
    Scan { cloud: pts.iter().map(|p| truth.inverse() * p).collect(), truth }
}

struct Outcome {
    transform: Isometry3<f64>,
    /// The registration's standard uncertainty of the rotation, √(σx² + σy² + σz²) (µrad).
    rotation_sigma_urad: f64,
    rotation_urad: f64,
    translation_um: f64,
    /// The pose error's squared Mahalanobis distance under the reported covariance,
    /// `eᵀC⁻¹e` over the determined parameters: χ² with as many degrees of freedom if
    /// the uncertainty is honest (6 for a fully determined pose; median 5.35, 99.9 % below
    /// 22.5).
    mahalanobis2: f64,
    verification: Verification,
    seconds: f64,
}

/// Coarse + fine + verification, as `register` runs them (`register_from_any_pose`).
fn align(g: &Gear, s: &Scan, seed: u64) -> Outcome {
    let t = Instant::now();
    let opts = GlobalOptions { coarse: CoarseOptions { seed, ..Default::default() }, ..Default::default() };
    let (fine, verification, seconds) = match register_from_any_pose(&s.cloud, &g.model, &g.index, &opts) {
        // Coarse + fine, every start; the verification is timed apart.
        Ok(r) => {
            if std::env::var("TIMES").is_ok() {
                println!("  coarse {:.3} s, fine {:.3} s, verify {:.3} s, switches {}", r.coarse_seconds, r.fine_seconds, r.verify_seconds, r.switches);
            }
            (r.registration, r.verification, r.coarse_seconds + r.fine_seconds)
        }
        // No pose at all (a fragment the search lost): flagged, as the command line does
        // with exit code 3.
        Err(e) => {
            let verification = Verification { warnings: vec![format!("no pose: {e}")], ..Default::default() };
            let inf = f64::INFINITY;
            return Outcome { transform: Isometry3::identity(), rotation_sigma_urad: inf, rotation_urad: inf, translation_um: inf, mahalanobis2: inf, verification, seconds: t.elapsed().as_secs_f64() };
        }
    };
    Outcome {
        transform: fine.transform,
        rotation_sigma_urad: fine.rotation_sigma_urad.iter().map(|x| x * x).sum::<f64>().sqrt(),
        rotation_urad: fine.transform.rotation.angle_to(&s.truth.rotation) * 1e6,
        translation_um: (fine.transform.translation.vector - s.truth.translation.vector).norm(),
        mahalanobis2: mahalanobis2(&fine, &s.truth),
        verification,
        seconds,
    }
}

/// `eᵀC⁻¹e` for the error of `fine` against `truth`, in the covariance's coordinates (a
/// left perturbation about the model origin, `q → exp([ω]ₓ)·q + δt`): `ω` from
/// `R·R_true⁻¹`, `δt = t − exp([ω]ₓ)·t_true`. Held motions (σ NaN) are left out.
fn mahalanobis2(fine: &mesometry_core::register::Registration, truth: &Isometry3<f64>) -> f64 {
    let dr = fine.transform.rotation * truth.rotation.inverse();
    let w = dr.scaled_axis();
    let dt = fine.transform.translation.vector - dr * truth.translation.vector;
    let e = [w.x, w.y, w.z, dt.x, dt.y, dt.z];
    let keep: Vec<usize> = (0..6).filter(|&j| fine.covariance[(j, j)] > 0.0 && !fine.held_dofs.contains(&mesometry_core::register::DOF_NAMES[j].to_string())).collect();
    let c = nalgebra::DMatrix::from_fn(keep.len(), keep.len(), |a, b| fine.covariance[(keep[a], keep[b])]);
    let e = nalgebra::DVector::from_iterator(keep.len(), keep.iter().map(|&j| e[j]));
    match c.cholesky() {
        Some(ch) => e.dot(&ch.solve(&e)),
        None => f64::INFINITY,
    }
}

/// The bound for a right pose: 50 µrad and 0.1 µm. With σ 0.2 µm on ≳ 10⁴ points
/// the statistical errors are ~1 µrad and ~0.005 µm; a twin one tooth away is 0.1 rad
/// off, a flip 3.1 rad.
fn right(o: &Outcome) -> bool {
    o.rotation_urad < 50.0 && o.translation_um < 0.1
}

fn describe(o: &Outcome) -> String {
    let v = &o.verification;
    format!(
        "error {:.1} µrad (u {:.1}), {:.4} µm, eᵀC⁻¹e {:.1}; trusted {}, ambiguous {}, explained {:.3}, coverage {:.3}, margin {:?}, warnings {:?}",
        o.rotation_urad, o.rotation_sigma_urad, o.translation_um, o.mahalanobis2, v.trusted, v.ambiguous, v.explained_fraction, v.coverage, v.ambiguity_margin, v.warnings
    )
}

#[test]
fn partial_scans_land_on_the_right_pose_and_are_trusted() {
    // 4 µm spacing keeps the test quick (≈ 10⁵ points); the pose search works on cells of
    // 19 µm and the verification on ≤ 4·10⁴ points, so density beyond this changes little.
    let g = gear(4.0);
    let mut r = ChaCha8Rng::seed_from_u64(1111);
    for case in [Case::Complete, Case::Cut25, Case::SingleView, Case::Particles] {
        for trial in 0..4 {
            let s = scan(&g, case, &mut r);
            let o = align(&g, &s, trial);
            println!("{case:?} {trial}: {} points, {:.2} s; {}", s.cloud.len(), o.seconds, describe(&o));
            assert!(right(&o), "{case:?} trial {trial}: {}", describe(&o));
            assert!(o.verification.trusted && !o.verification.ambiguous, "{case:?} trial {trial}: {}", describe(&o));
        }
    }
}

#[test]
fn half_scans_are_right_or_flagged_never_silently_wrong() {
    let g = gear(4.0);
    let mut r = ChaCha8Rng::seed_from_u64(5050);
    for trial in 0..4 {
        let s = scan(&g, Case::Cut50, &mut r);
        let o = align(&g, &s, trial);
        println!("Cut50 {trial}: {}", describe(&o));
        assert!(right(&o) || !o.verification.trusted, "trial {trial}: a wrong pose is trusted: {}", describe(&o));
    }
}

/// A search that misses the right pose but finds its twin must not hand the twin over as
/// trusted. Half the gear with 20 % outliers, the search crippled to score its candidates
/// on 64 points: it ranks a wrong pose first, the verification finds the flipped twin
/// (3.14 rad off) decisively better among the search's poses, and without the twins of
/// the model's near-symmetries as competitors (`max_near_symmetries: 0`) that twin is
/// trusted — it beats the other wrong candidates by z > 5. With them it is right or
/// flagged.
#[test]
fn a_twin_found_instead_of_the_pose_is_not_trusted() {
    let g = gear(4.0);
    let mut r = ChaCha8Rng::seed_from_u64(77);
    let _ = scan(&g, Case::Cut50, &mut r);
    let s = scan(&g, Case::Cut50, &mut r);
    let coarse = CoarseOptions { seed: 1, samples: 64, ..Default::default() };
    let bare = GlobalOptions { coarse, max_near_symmetries: 0, ..Default::default() };
    let o = register_from_any_pose(&s.cloud, &g.model, &g.index, &bare).unwrap();
    let err = o.registration.transform.rotation.angle_to(&s.truth.rotation);
    println!("bare: {err:.3} rad off, trusted {}", o.verification.trusted);
    assert!(err > 3.0 && o.verification.trusted, "the crippled search no longer trusts the twin: pick another scan for this test");
    let o = register_from_any_pose(&s.cloud, &g.model, &g.index, &GlobalOptions { coarse, ..Default::default() }).unwrap();
    let err = o.registration.transform.rotation.angle_to(&s.truth.rotation);
    let tr = (o.registration.transform.translation.vector - s.truth.translation.vector).norm();
    println!("guarded: {err:.2e} rad, {tr:.4} µm off, trusted {}, switches {}, warnings {:?}", o.verification.trusted, o.switches, o.verification.warnings);
    assert!((err < 50e-6 && tr < 0.1) || !o.verification.trusted, "a wrong pose is trusted");
}

#[test]
fn a_fragment_of_the_top_face_is_not_trusted() {
    let g = gear(2.0);
    let mut r = ChaCha8Rng::seed_from_u64(120);
    let s = scan(&g, Case::Fragment, &mut r);
    assert!(s.cloud.len() > 500, "{} points", s.cloud.len());
    let o = align(&g, &s, 0);
    println!("fragment: {}", describe(&o));
    // A flat patch leaves its slide and turn in the plane free: whatever pose comes out,
    // it is not one the data single out.
    assert!(!o.verification.trusted, "{}", describe(&o));
    assert!(o.verification.ambiguous || o.verification.coverage < 0.1, "{}", describe(&o));
}

#[test]
#[ignore]
fn partial_scan_sweep() {
    let env = |k: &str, d: f64| std::env::var(k).ok().and_then(|s| s.parse().ok()).unwrap_or(d);
    let case = match std::env::var("CASE").as_deref() {
        Ok("cut50") => Case::Cut50,
        Ok("view") => Case::SingleView,
        Ok("particles") => Case::Particles,
        Ok("fragment") => Case::Fragment,
        Ok("complete") => Case::Complete,
        Ok("mixed") => Case::Cut25, // drawn per trial below
        _ => Case::Cut25,
    };
    let mixed = std::env::var("CASE").as_deref() == Ok("mixed");
    let all = [Case::Complete, Case::Cut25, Case::Cut50, Case::SingleView, Case::Particles, Case::Fragment];
    let mut per_case: std::collections::BTreeMap<String, [[usize; 2]; 2]> = Default::default();
    let g = gear(env("SPACING", 1.5));
    let mut r = ChaCha8Rng::seed_from_u64(env("SEED", 11.0) as u64);
    let (mut table, mut secs, mut m2) = ([[0usize; 2]; 2], Vec::new(), Vec::new());
    let (mut flagged_wrong, mut truth_among) = (0usize, 0usize);
    let trials = env("TRIALS", 10.0) as usize;
    for trial in 0..trials {
        let case = if mixed { all[r.random_range(0..all.len())] } else { case };
        let s = scan(&g, case, &mut r);
        let o = align(&g, &s, trial as u64);
        secs.push(o.seconds);
        if o.verification.trusted {
            m2.push(o.mahalanobis2);
        } else if !right(&o) && o.verification.ambiguous {
            flagged_wrong += 1;
            // Competitors are refined on a subsample: "the right pose" within 2 mrad, 2 µm.
            let near = |c: &mesometry_core::register::Competitor| {
                c.transform.rotation.angle_to(&s.truth.rotation) < 2e-3
                    && (c.transform.translation.vector - s.truth.translation.vector).norm() < 2.0
            };
            truth_among += o.verification.competitors.iter().any(near) as usize;
        }
        table[right(&o) as usize][o.verification.trusted as usize] += 1;
        per_case.entry(format!("{case:?}")).or_default()[right(&o) as usize][o.verification.trusted as usize] += 1;
        println!("{case:?} {trial}: {} points, {:.2} s; {}", s.cloud.len(), o.seconds, describe(&o));
    }
    secs.sort_by(f64::total_cmp);
    m2.sort_by(f64::total_cmp);
    if !m2.is_empty() {
        // Honest uncertainties: eᵀC⁻¹e ~ χ²₆, median 5.35, 1 in 1000 above 22.5.
        println!(
            "trusted poses' eᵀC⁻¹e: median {:.2}, 90 % {:.2}, max {:.2}; {} of {} above 22.5",
            m2[m2.len() / 2],
            m2[m2.len() * 9 / 10],
            m2[m2.len() - 1],
            m2.iter().filter(|&&x| x > 22.5).count(),
            m2.len()
        );
    }
    println!("wrong poses flagged ambiguous: {flagged_wrong}, the right pose among their competitors in {truth_among}");
    for (c, t) in &per_case {
        println!("  {c}: right+trusted {}, right+flagged {}, wrong+flagged {}, wrong+trusted {}", t[1][1], t[1][0], t[0][0], t[0][1]);
    }
    println!(
        "{case:?}: right+trusted {}, right+flagged {}, wrong+flagged {}, wrong+trusted {}; median {:.2} s, max {:.2} s",
        table[1][1], table[1][0], table[0][0], table[0][1], secs[secs.len() / 2], secs[secs.len() - 1]
    );
}

/// The tooth ring alone (keyway, hubs and web arms cut away): 62 teeth fit any of 62
/// turns and both sides equally, and the model — which has a keyway — is not symmetric
/// under them, so the pose is ambiguous.
#[test]
fn the_tooth_ring_alone_is_ambiguous() {
    let g = gear(3.0);
    let mut r = ChaCha8Rng::seed_from_u64(62);
    let truth = Isometry3::from_parts(Translation3::new(120.0, -80.0, 40.0), random_rotation(&mut r));
    let ring: Vec<Point3> = g
        .points
        .iter()
        .filter(|p| p.x.hypot(p.y) > 290.0)
        .map(|p| truth.inverse() * (p + Vector3::new(gauss(&mut r), gauss(&mut r), gauss(&mut r)) * 0.2))
        .collect();
    let o = align(&g, &Scan { cloud: ring, truth }, 0);
    println!("tooth ring: {}", describe(&o));
    assert!(o.verification.ambiguous && !o.verification.trusted, "{}", describe(&o));
}

/// A gear that maps onto itself: 62 teeth, two web arms on the keyway's axis — a half
/// turn about its axis and the two flips about the in-plane axes are symmetries. Every
/// twin is a right answer with the same deviations: the result names the symmetry and is
/// not ambiguous.
#[test]
fn a_symmetric_gear_is_not_ambiguous() {
    let params = mesometry_cad::GearParams { web_arms: 2, web_arm_phase_deg: 0.0, ..Default::default() };
    let model = mesometry_cad::liga_gear(&params).unwrap();
    let index = ModelIndex::new(&model).unwrap();
    let c = sample_surface(&model, &SampleOptions { spacing: 4.0, face_ids: false }).unwrap();
    let g = Gear { normals: c.normals.clone().unwrap(), points: c.points, model, index };
    let t = g.model.mesh.bounds().unwrap().1.z;
    let twins = [
        Isometry3::identity(),
        Isometry3::rotation(Vector3::z() * PI),
        Isometry3::translation(0.0, 0.0, t) * Isometry3::rotation(Vector3::x() * PI),
        Isometry3::translation(0.0, 0.0, t) * Isometry3::rotation(Vector3::y() * PI),
    ];
    let mut r = ChaCha8Rng::seed_from_u64(2);
    for trial in 0..3 {
        let s = scan(&g, Case::Cut25, &mut r);
        let o = align(&g, &s, trial);
        // Right up to a symmetry: the found pose is one of the truth's twins.
        let best = twins
            .iter()
            .map(|tw| {
                let tt = tw * s.truth;
                (o.transform.rotation.angle_to(&tt.rotation) * 1e6, (o.transform.translation.vector - tt.translation.vector).norm())
            })
            .fold((f64::INFINITY, f64::INFINITY), |a, b| if b.0 < a.0 { b } else { a });
        println!(
            "symmetric gear {trial}: twin error {:.1} µrad, {:.4} µm; symmetries {:?}°; {}",
            best.0,
            best.1,
            o.verification.model_symmetries.iter().map(|m| m.angle_rad.to_degrees().round()).collect::<Vec<_>>(),
            describe(&o)
        );
        assert!(best.0 < 50.0 && best.1 < 0.1, "trial {trial}: not a twin of the truth ({best:?})");
        assert!(!o.verification.ambiguous && o.verification.trusted, "trial {trial}: {}", describe(&o));
        assert!(!o.verification.model_symmetries.is_empty(), "trial {trial}: no symmetry named; {}", describe(&o));
    }
}

/// Writes partial scans for the peer benchmark (`bench/global_registration.sh`): for each
/// case `TRIALS` scans `scan_CASE_K.ply`, `truth.json` (cloud → model, row-major 4×4), our
/// own outcome in `ours.json`, and `model.ply`, the model's exact samples with normals.
#[test]
#[ignore]
fn partial_scan_export() {
    let env = |k: &str, d: f64| std::env::var(k).ok().and_then(|s| s.parse().ok()).unwrap_or(d);
    let dir = std::path::PathBuf::from(std::env::var("BENCH_DIR").unwrap_or_else(|_| "/tmp/mesometry-global-bench".into()));
    std::fs::create_dir_all(&dir).unwrap();
    let g = gear(env("SPACING", 3.0));
    let dense = sample_surface(&g.model, &SampleOptions { spacing: 1.0, face_ids: false }).unwrap();
    mesometry_formats::write_cloud(dir.join("model.ply"), &dense, &Default::default()).unwrap();
    let mut r = ChaCha8Rng::seed_from_u64(env("SEED", 7.0) as u64);
    let (mut truths, mut ours) = (serde_json::Map::new(), serde_json::Map::new());
    let rows = |t: &Isometry3<f64>| {
        let m = t.to_homogeneous();
        (0..4).map(|i| (0..4).map(|j| m[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>()
    };
    for (name, case) in [("cut25", Case::Cut25), ("view", Case::SingleView), ("particles", Case::Particles), ("cut50", Case::Cut50)] {
        for k in 0..env("TRIALS", 5.0) as usize {
            let s = scan(&g, case, &mut r);
            let file = format!("scan_{name}_{k}.ply");
            mesometry_formats::write_cloud(dir.join(&file), &mesometry_core::PointCloud::from_points(s.cloud.clone()), &Default::default()).unwrap();
            let o = align(&g, &s, k as u64);
            truths.insert(file.clone(), serde_json::json!(rows(&s.truth)));
            ours.insert(
                file,
                serde_json::json!({
                    "seconds": o.seconds, "rotation_urad": o.rotation_urad, "translation_um": o.translation_um,
                    "right": right(&o), "trusted": o.verification.trusted, "points": s.cloud.len(),
                }),
            );
            println!("{name} {k}: {}", describe(&o));
        }
    }
    std::fs::write(dir.join("truth.json"), serde_json::to_string_pretty(&truths).unwrap()).unwrap();
    std::fs::write(dir.join("ours.json"), serde_json::to_string_pretty(&ours).unwrap()).unwrap();
}





