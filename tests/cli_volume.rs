//! End-to-end: the virtual DVI instrument and extraction, run as a user runs them,
//! checked against the simulator's truth.
mod common;
use common::*;
use mesometry_core::mesh_query::MeshQuery;

fn truth(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The gear as the paper imaged it — with three voids, three particles, a stuck pixel
/// and an interrupted run — comes back through `extract` with every artefact found.
#[test]
fn gear_stack_artefacts_are_found_and_undone() {
    let d = tempfile::tempdir().unwrap();
    let (stack, t, cloud, voids) =
        (d.path().join("gear"), d.path().join("truth.json"), d.path().join("edge.ply"), d.path().join("voids.json"));
    mesometry_ok(&[
        "simulate", "--part", "liga-gear", "--out", s(&stack), "--truth", s(&t), "--voids", "3", "--particles", "3",
        "--bad-pixel", "--shift", "--seed", "5",
    ]);
    let truth = truth(&t);
    let out = mesometry_ok(&[
        "extract", "--stack", s(&stack), "--threshold", "150", "--edge", "203", "--out", s(&cloud), "--voids",
        s(&voids), "--json",
    ]);
    // Pixel and slice size come from the stack's sidecar; averaging 3 sections of 0.55 µm.
    assert_eq!(out["voxel_size"][0], 1.77);
    assert!((out["voxel_size"][2].as_f64().unwrap() - 1.65).abs() < 1e-12);
    // The stuck pixel, at its true place.
    let bad = out["preprocess"]["bad_pixels"].as_array().unwrap();
    assert_eq!(bad.len(), 1, "{bad:?}");
    assert_eq!(bad[0]["i"], truth["bad_pixel"]["i"]);
    assert_eq!(bad[0]["j"], truth["bad_pixel"]["j"]);
    // The interrupted run: one shift, at the true section, undone by the true amount.
    let shifts = out["preprocess"]["shifts"].as_array().unwrap();
    assert_eq!(shifts.len(), 1, "{shifts:?}");
    assert_eq!(shifts[0]["section"], truth["shift"]["from_section"]);
    assert_eq!(shifts[0]["dx"], truth["shift"]["dx"]);
    assert_eq!(shifts[0]["dy"], truth["shift"]["dy"]);
    // Particles removed, voids found where they are, volumes within 15 %.
    assert_eq!(out["removed_components"].as_array().unwrap().len(), 3);
    let found = out["voids"].as_array().unwrap();
    assert_eq!(found.len(), 3, "{found:?}");
    for v in truth["voids"].as_array().unwrap() {
        let c: Vec<f64> = (0..3).map(|a| v["center_um"][a].as_f64().unwrap()).collect();
        let r = v["radius_um"].as_f64().unwrap();
        let m = found
            .iter()
            .find(|f| (0..3).map(|a| (f["centroid_um"][a].as_f64().unwrap() - c[a]).powi(2)).sum::<f64>().sqrt() < 1.77)
            .unwrap_or_else(|| panic!("void at {c:?} not found in {found:?}"));
        let v_true = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        let v_meas = m["volume_um3"].as_f64().unwrap();
        assert!((v_meas / v_true - 1.0).abs() <= 0.15, "void r = {r}: {v_meas} vs {v_true}");
    }
    assert!(voids.exists());
}

/// Binary-edge points of the gear lie within a voxel of its true surface, and sub-voxel
/// points within a fraction of one — measured against the exact tessellation in the
/// truth pose.
#[test]
fn gear_surface_points_lie_on_the_true_surface() {
    let d = tempfile::tempdir().unwrap();
    let (stack, t) = (d.path().join("gear.nrrd"), d.path().join("truth.json"));
    mesometry_ok(&["simulate", "--part", "liga-gear", "--pose", "random", "--seed", "11", "--out", s(&stack), "--truth", s(&t)]);
    let truth = truth(&t);
    let rt = model_to_scan(&truth);
    let model = mesometry_cad::liga_gear(&Default::default()).unwrap();
    let q = MeshQuery::new(&model.mesh).unwrap();
    let voxel = 1.77;
    for (mode, limit_max, limit_rms) in [("edge", 1.0, 0.6), ("subvoxel", 1.0, 0.2)] {
        let cloud = d.path().join(format!("{mode}.ply"));
        let mut args = vec!["extract", "--stack", s(&stack), "--threshold", "150", "--out", s(&cloud)];
        if mode == "subvoxel" {
            args.push("--subvoxel");
        } else {
            args.extend(["--edge", "150"]);
        }
        mesometry_ok(&args);
        let c = mesometry_formats::read_cloud(&cloud, &Default::default()).unwrap();
        let dist: Vec<f64> = c.points.iter().map(|p| q.distance(&scan_to_model(&rt, p))).collect();
        let rms = (dist.iter().map(|d| d * d).sum::<f64>() / dist.len() as f64).sqrt() / voxel;
        let mut sorted = dist.clone();
        sorted.sort_by(f64::total_cmp);
        let p999 = sorted[(sorted.len() as f64 * 0.999) as usize] / voxel;
        eprintln!("{mode}: {} points, RMS {rms:.3} voxel, 99.9th percentile {p999:.3} voxel", c.len());
        assert!(c.len() > 100_000, "{mode}: {} points", c.len());
        assert!(rms <= limit_rms, "{mode}: RMS {rms} voxel");
        assert!(p999 <= limit_max, "{mode}: 99.9% within {p999} voxel");
    }
}

/// A small ball: the sub-voxel cloud's fitted diameter is within 0.1 voxel of the truth,
/// and moving the edge level across the edge's gray range moves it by ≤ 0.1 voxel.
#[test]
fn ball_diameter_from_subvoxel_points() {
    let d = tempfile::tempdir().unwrap();
    let (stack, t) = (d.path().join("ball.tif"), d.path().join("truth.json"));
    mesometry_ok(&["simulate", "--part", "ball", "--param", "diameter=120", "--out", s(&stack), "--truth", s(&t)]);
    let voxel = 1.77;
    let mut diameters = Vec::new();
    for edge in [None, Some("100"), Some("150"), Some("203")] {
        let cloud = d.path().join("ball.ply");
        let mut args = vec!["extract", "--stack", s(&stack), "--threshold", "100", "--subvoxel", "--out", s(&cloud)];
        if let Some(e) = edge {
            args.extend(["--edge", e]);
        }
        mesometry_ok(&args);
        let c = mesometry_formats::read_cloud(&cloud, &Default::default()).unwrap();
        let (_, r) = fit_sphere(&c.points);
        eprintln!("edge {edge:?}: diameter {:.4} µm", 2.0 * r);
        diameters.push(2.0 * r);
    }
    assert!((diameters[0] - 120.0).abs() <= 0.1 * voxel, "{diameters:?}");
    let spread = diameters.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - diameters.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(spread <= 0.1 * voxel, "edge level moved the diameter by {spread} µm: {diameters:?}");
}

/// Bad stacks: an error naming what is wrong, exit 2, no output written.
#[test]
fn bad_stacks_exit_2_without_output() {
    let d = tempfile::tempdir().unwrap();
    let good = d.path().join("good");
    mesometry_ok(&["simulate", "--part", "ball", "--param", "diameter=40", "--out", s(&good), "--truth", s(&d.path().join("t.json"))]);
    let files = |dir: &std::path::Path| {
        let mut v: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
        v.sort();
        v
    };
    let copy = |name: &str| {
        let dst = d.path().join(name);
        std::fs::create_dir(&dst).unwrap();
        for f in files(&good) {
            std::fs::copy(&f, dst.join(f.file_name().unwrap())).unwrap();
        }
        dst
    };
    let tifs = |dir: &std::path::Path| files(dir).into_iter().filter(|p| p.extension().is_some_and(|e| e == "tif")).collect::<Vec<_>>();
    // A missing section.
    let missing = copy("missing");
    std::fs::remove_file(&tifs(&missing)[5]).unwrap();
    // A corrupt section.
    let corrupt = copy("corrupt");
    let f = tifs(&corrupt)[3].clone();
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() / 3]).unwrap();
    // A section of another size (from a different simulation).
    let other = d.path().join("other");
    mesometry_ok(&["simulate", "--part", "ball", "--param", "diameter=60", "--out", s(&other), "--truth", s(&d.path().join("t2.json"))]);
    let mixed = copy("mixed");
    std::fs::copy(&tifs(&other)[0], &tifs(&mixed)[2]).unwrap();
    // No sections at all.
    let empty = d.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    for (dir, what) in [(&missing, "section"), (&corrupt, "tif"), (&mixed, "tif"), (&empty, "empty")] {
        let out = d.path().join("out.ply");
        let o = mesometry(&["extract", "--stack", s(dir), "--pixel", "1.77", "--threshold", "150", "--out", s(&out)]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{}: {err}", dir.display());
        assert!(err.contains(s(dir)), "{}: the message names the stack: {err}", dir.display());
        assert!(err.to_lowercase().contains(what) || err.contains("no "), "{}: {err}", dir.display());
        assert!(!err.contains("panicked"));
        assert!(!out.exists(), "{}: no output written", dir.display());
    }
}
