//! The pose verification on the command line: a trusted pose has `"trusted": true` and
//! exit 0; a fragment (one patch of the gear's top face) exits 3 from `register` and
//! `compare`, which writes no report unless `--accept-untrusted`, and then marks it.
mod common;

use common::{mesometry, mesometry_ok, s, stderr};
use mesometry_cad::liga_gear;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Point3, PointCloud};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// The gear's exact samples at `spacing`, moved by a known pose; `keep` selects them.
fn gear_cloud(dir: &std::path::Path, name: &str, spacing: f64, keep: impl Fn(&Point3) -> bool) -> std::path::PathBuf {
    let model = liga_gear(&Default::default()).unwrap();
    let c = sample_surface(&model, &SampleOptions { spacing, face_ids: false }).unwrap();
    let pose = Isometry3::from_parts(Translation3::new(30.0, -20.0, 10.0), UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 1.1)));
    let pts: Vec<Point3> = c.points.iter().filter(|p| keep(p)).map(|p| pose * p).collect();
    let path = dir.join(name);
    mesometry_formats::write_cloud(&path, &PointCloud::from_points(pts), &Default::default()).unwrap();
    path
}

#[test]
fn a_complete_scan_is_trusted() {
    let d = tempfile::tempdir().unwrap();
    let cloud = gear_cloud(d.path(), "gear.xyz", 8.0, |_| true);
    let out = mesometry_ok(&["register", "--cloud", s(&cloud), "--model", "liga-gear", "--json"]);
    let v = &out["verification"];
    assert_eq!(v["trusted"], true, "{v}");
    assert_eq!(v["ambiguous"], false, "{v}");
    assert!(v["ambiguity_margin"].as_f64().unwrap() > 5.0, "{v}");
    assert!(v["coverage"].as_f64().unwrap() > 0.95, "{v}");
    assert_eq!(out["warnings"], serde_json::json!([]));
    // The existing keys stay.
    for k in ["transform", "rms_um", "converged", "inliers", "uncertainty", "seconds"] {
        assert!(out.get(k).is_some(), "key {k} missing");
    }
}

#[test]
fn a_fragment_exits_3_and_compare_writes_nothing_unless_accepted() {
    let d = tempfile::tempdir().unwrap();
    // A 120 µm patch of the top face (z = 150) on the web ring.
    let cloud = gear_cloud(d.path(), "patch.xyz", 2.0, |p| (p.z - 150.0).abs() < 1e-6 && (p - Point3::new(290.0, 0.0, 150.0)).norm() < 60.0);
    let o = mesometry(&["register", "--cloud", s(&cloud), "--model", "liga-gear", "--json"]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let diag: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(diag["verification"]["trusted"], false);
    assert!(diag.get("transform").is_none(), "an untrusted pose is not printed without --accept-untrusted");
    assert!(!diag["warnings"].as_array().unwrap().is_empty());
    assert!(stderr(&o).contains("not trusted"), "{}", stderr(&o));

    let accepted = mesometry(&["register", "--cloud", s(&cloud), "--model", "liga-gear", "--json", "--accept-untrusted"]);
    assert_eq!(accepted.status.code(), Some(3));
    let full: serde_json::Value = serde_json::from_slice(&accepted.stdout).unwrap();
    assert!(full.get("transform").is_some() && full["verification"]["trusted"] == false);

    let out = d.path().join("report");
    let c = mesometry(&["compare", "--scan", s(&cloud), "--model", "liga-gear", "--out", s(&out)]);
    assert_eq!(c.status.code(), Some(3), "{}", stderr(&c));
    assert!(!out.join("report.json").exists() && !out.join("report.html").exists(), "no report for an untrusted pose");

    let c = mesometry(&["compare", "--scan", s(&cloud), "--model", "liga-gear", "--out", s(&out), "--accept-untrusted"]);
    assert_eq!(c.status.code(), Some(3), "{}", stderr(&c));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["verification"]["trusted"], false);
    assert!(!report["warnings"].as_array().unwrap().is_empty());
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("class=\"banner\"") && html.contains("The pose is not trusted"));
}

/// `--init none` from the wrong basin — the cloud turned by one tooth pitch about the
/// gear's axis, so that registration settles on the neighbouring tooth — is caught: the
/// global search's poses are its competitors and the right one fits better.
#[test]
fn a_start_in_the_wrong_basin_is_not_trusted() {
    let d = tempfile::tempdir().unwrap();
    let model = liga_gear(&Default::default()).unwrap();
    let c = sample_surface(&model, &SampleOptions { spacing: 6.0, face_ids: false }).unwrap();
    let pitch = std::f64::consts::TAU / 62.0;
    let turn = UnitQuaternion::from_scaled_axis(Vector3::z() * pitch);
    let pts: Vec<Point3> = c.points.iter().map(|p| turn * p).collect();
    let path = d.path().join("turned.xyz");
    mesometry_formats::write_cloud(&path, &PointCloud::from_points(pts), &Default::default()).unwrap();
    let o = mesometry(&["register", "--cloud", s(&path), "--model", "liga-gear", "--init", "none", "--json", "--accept-untrusted"]);
    let out: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let t = &out["transform"];
    // Registration from the identity settles a tooth off (the keyway and arms disagree).
    let angle = t[1][0].as_f64().unwrap().atan2(t[0][0].as_f64().unwrap()).abs();
    assert!(angle < 0.5 * pitch, "settled {angle} rad from the start, not a tooth off");
    assert_eq!(o.status.code(), Some(3), "{}\n{}", stderr(&o), out["verification"]);
    assert_eq!(out["verification"]["ambiguous"], true);
    assert!(out["verification"]["ambiguity_margin"].as_f64().unwrap() < 0.0, "{}", out["verification"]);
}
