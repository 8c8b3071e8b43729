//! End-to-end: `--align best-fit|datums:A,B,C|features:NAME[,NAME…]` on `register` and
//! `compare`, on exact samples of the LIGA gear in a known pose; and the refusals (exit 2,
//! naming the problem).
mod common;
use common::*;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Point3, PointCloud};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};

fn pose_from_json(m: &serde_json::Value) -> Isometry3<f64> {
    let e = |r: usize, c: usize| m[r][c].as_f64().unwrap();
    let rot = nalgebra::Matrix3::from_fn(|r, c| e(r, c));
    Isometry3::from_parts(
        Translation3::new(e(0, 3), e(1, 3), e(2, 3)),
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(rot)),
    )
}

/// The model → scan pose of the clouds.
fn truth() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(-412.5, 733.0, 205.25),
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::new(-0.4, 0.2, 1.0)), 1.9),
    )
}

/// Exact samples of the gear (spacing µm) in the pose [`truth`], written as PLY; with
/// `top_offset`, the top face's samples stand that far proud (a part thicker than drawn).
fn write_gear_cloud(dir: &Path, name: &str, spacing: f64, top_offset: f64) -> PathBuf {
    let model = mesometry_cad::liga_gear(&Default::default()).unwrap();
    let c = sample_surface(&model, &SampleOptions { spacing, face_ids: true }).unwrap();
    let top = model.feature_id("top").unwrap();
    let faces = c.scalar("face_id").unwrap();
    let t = truth();
    let points: Vec<Point3> = c
        .points
        .iter()
        .zip(faces)
        .map(|(p, &f)| {
            let lift = if model.faces[f as usize].feature == Some(top) { top_offset } else { 0.0 };
            t * (p + Vector3::z() * lift)
        })
        .collect();
    let path = dir.join(name);
    mesometry_formats::write_cloud(&path, &PointCloud::from_points(points), &Default::default()).unwrap();
    path
}

/// The registration's transform (scan → model) against the truth: rotation error (rad)
/// and the displacement error at the part's rim (r ≤ 332 µm).
fn error(out: &serde_json::Value) -> (f64, f64) {
    let e = pose_from_json(&out["transform"]) * truth(); // identity when right
    let angle = e.rotation.angle();
    (angle, e.translation.vector.norm() + angle * 332.0)
}

/// On an exact cloud every method recovers the pose to the level of the best fit's own
/// end-to-end check (1e-8 rad, 1e-6 µm: `cli_compare.rs`), and says which it used.
#[test]
fn register_recovers_the_pose_with_every_method() {
    let d = tempfile::tempdir().unwrap();
    let cloud = write_gear_cloud(d.path(), "gear.ply", 6.0, 0.0);
    for (align, method, features) in [
        (None, "best-fit", vec![]),
        (Some("datums:bottom,keyway flat,inner hub"), "datums", vec!["bottom", "keyway flat", "inner hub"]),
        (Some("features:bottom, keyway flat, inner hub"), "features", vec!["bottom", "keyway flat", "inner hub"]),
    ] {
        let mut args = vec!["register", "--cloud", s(&cloud), "--model", "liga-gear", "--json"];
        if let Some(a) = align {
            args.extend(["--align", a]);
        }
        let out = mesometry_ok(&args);
        let (angle, shift) = error(&out);
        eprintln!("{method}: {angle:.2e} rad, {shift:.2e} µm");
        assert!(angle < 1e-8 && shift < 1e-6, "{method}: {angle:e} rad, {shift:e} µm");
        assert_eq!(out["alignment"]["method"], method);
        assert_eq!(out["alignment"]["features"], serde_json::json!(features));
        assert_eq!(out["converged"], true, "{method}: {out}");
    }
}

/// `compare --align features:…` on a gear whose top stands 5 µm proud: the pose is set by
/// bottom, keyway flats and inner hub, so the report measures the top at +5 µm and the
/// bottom at 0 (the best fit would split it, ±2.5 µm). Same exact-data tolerance on the
/// pose; the feature means to 1e-6 µm.
#[test]
fn compare_on_datum_features_measures_the_others_from_them() {
    let d = tempfile::tempdir().unwrap();
    let cloud = write_gear_cloud(d.path(), "thick.ply", 6.0, 5.0);
    let out_dir = d.path().join("report");
    let out = mesometry_ok(&[
        "compare", "--scan", s(&cloud), "--model", "liga-gear", "--out", s(&out_dir), "--json",
        "--align", "features:bottom,keyway flat,inner hub",
    ]);
    let reg = &out["registration"];
    let (angle, shift) = error(reg);
    assert!(angle < 1e-8 && shift < 1e-6, "{angle:e} rad, {shift:e} µm");
    assert_eq!(reg["alignment"]["method"], "features");
    let mean = |name: &str| -> f64 {
        let f = out["deviation"]["per_feature"].as_array().unwrap().iter().find(|f| f["feature"] == name).unwrap();
        f["stats"]["mean"].as_f64().unwrap()
    };
    assert!((mean("top") - 5.0).abs() < 1e-6, "top {}", mean("top"));
    assert!(mean("bottom").abs() < 1e-6, "bottom {}", mean("bottom"));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out_dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["registration"]["alignment"]["features"][1], "keyway flat");
    // The HTML report says what set the pose.
    let html = std::fs::read_to_string(out_dir.join("report.html")).unwrap();
    assert!(html.contains("Alignment: <b>features</b> on bottom, keyway flat, inner hub"), "report.html lacks the alignment");
}

/// Bad `--align` values exit 2 with a message naming the problem: a syntax error (clap,
/// before any work), an unknown feature (the message lists the model's), a lone plane as
/// the features, a plane parallel to the primary as the secondary datum.
#[test]
fn bad_alignments_exit_2_naming_the_problem() {
    let d = tempfile::tempdir().unwrap();
    let cloud = write_gear_cloud(d.path(), "sparse.ply", 10.0, 0.0);
    let run = |align: &str| {
        let o = mesometry(&["register", "--cloud", s(&cloud), "--model", "liga-gear", "--align", align]);
        (o.status.code(), stderr(&o))
    };
    for (align, needles) in [
        ("datums:bottom,keyway flat", vec!["datums:bottom,keyway flat", "exactly three"]),
        ("bestfit", vec!["bestfit", "expected best-fit"]),
        ("features:", vec!["empty feature name"]),
        ("features:bottom,keyway", vec!["'keyway'", "keyway flat", "inner hub", "top"]),
        ("features:bottom", vec!["features:bottom", "rz, tx, ty", "six degrees of freedom"]),
        ("datums:bottom,top,inner hub", vec!["'top'", "parallel to the primary"]),
    ] {
        let (code, err) = run(align);
        assert_eq!(code, Some(2), "--align {align}: {err}");
        for n in needles {
            assert!(err.contains(n), "--align {align}: message lacks '{n}': {err}");
        }
    }
    // compare refuses the same way, before writing a report.
    let out_dir = d.path().join("report");
    let o = mesometry(&["compare", "--scan", s(&cloud), "--model", "liga-gear", "--out", s(&out_dir), "--align", "features:hub"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("'hub'"), "{}", stderr(&o));
    assert!(!out_dir.join("report.json").exists());
}
