//! End-to-end: `--cloud-units` / `--model-units` on the commands that read clouds and
//! models, the unit-mismatch warning, and E57/PCD clouds written by other software going
//! through `info` and `register`.
mod common;
use common::{mesometry, mesometry_ok, s, stderr};
use mesometry_core::{Point3, PointCloud};
use mesometry_formats::{read_cloud, write_cloud, CloudReadOptions, CloudWriteOptions};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};

fn clouds() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("formats/tests/data/clouds")
}

fn transform(v: &serde_json::Value) -> [[f64; 4]; 4] {
    std::array::from_fn(|r| std::array::from_fn(|c| v["transform"][r][c].as_f64().unwrap()))
}

/// The gear's surface every 20 µm (model frame, µm), moved by a known pose.
fn posed_gear(dir: &Path) -> (PointCloud, Isometry3<f64>) {
    let p = dir.join("gear.xyz");
    mesometry_ok(&[
        "model",
        "--part",
        "liga-gear",
        "--sample",
        "20",
        "--out",
        s(&p),
    ]);
    let c = read_cloud(&p, &CloudReadOptions::default()).unwrap();
    let pose = Isometry3::from_parts(
        Translation3::new(30.0, -20.0, 10.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.35)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.02),
    );
    let pts: Vec<Point3> = c.points.iter().map(|q| pose * q).collect();
    (PointCloud::from_points(pts), pose)
}

#[test]
fn a_cloud_in_mm_with_cloud_units_mm_registers_like_the_um_cloud() {
    let dir = tempfile::tempdir().unwrap();
    let (cloud, pose) = posed_gear(dir.path());
    let um = dir.path().join("gear-um.xyz");
    let mm = dir.path().join("gear-mm.xyz");
    write_cloud(&um, &cloud, &CloudWriteOptions::default()).unwrap();
    write_cloud(
        &mm,
        &cloud,
        &CloudWriteOptions {
            unit_scale: 1000.0,
            ..Default::default()
        },
    )
    .unwrap();
    let a = mesometry_ok(&[
        "register",
        "--cloud",
        s(&um),
        "--model",
        "liga-gear",
        "--json",
    ]);
    let o = mesometry(&[
        "register",
        "--cloud",
        s(&mm),
        "--model",
        "liga-gear",
        "--cloud-units",
        "mm",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        !stderr(&o).contains("warning"),
        "no mismatch warning once the unit is given: {}",
        stderr(&o)
    );
    let b: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let (ta, tb) = (transform(&a), transform(&b));
    // The mm file holds the µm coordinates ÷ 1000, read back × 1000: each coordinate
    // within 2 ulp (~1e-13 µm) of the µm file's. Registration converges to the noise floor
    // (RMS ~1e-14 µm) from both, so the transforms agree to ~1e-13 relative; 1e-9 relative
    // (rotation entries, translation relative to the gear's 950 µm size) is a wide bound
    // that a mis-scaled read (10³ off) or a different pose would break by orders of magnitude.
    for r in 0..3 {
        for c in 0..4 {
            let scale = if c == 3 { 950.0 } else { 1.0 };
            assert!(
                (ta[r][c] - tb[r][c]).abs() <= 1e-9 * scale,
                "T[{r}][{c}]: {} vs {}",
                ta[r][c],
                tb[r][c]
            );
        }
    }
    // And both are the inverse of the pose applied (cloud → model frame).
    let inv = pose.inverse().to_homogeneous();
    for r in 0..3 {
        for c in 0..4 {
            let scale = if c == 3 { 950.0 } else { 1.0 };
            assert!(
                (ta[r][c] - inv[(r, c)]).abs() <= 1e-9 * scale,
                "T[{r}][{c}] {} vs pose⁻¹ {}",
                ta[r][c],
                inv[(r, c)]
            );
        }
    }
    assert!(a["rms_um"].as_f64().unwrap() < 1e-6 && b["rms_um"].as_f64().unwrap() < 1e-6);
}

#[test]
fn a_cloud_in_mm_without_the_flag_gets_the_warning_naming_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let (cloud, _) = posed_gear(dir.path());
    let mm = dir.path().join("gear-mm.xyz");
    write_cloud(
        &mm,
        &cloud,
        &CloudWriteOptions {
            unit_scale: 1000.0,
            ..Default::default()
        },
    )
    .unwrap();
    let o = mesometry(&[
        "register",
        "--cloud",
        s(&mm),
        "--model",
        "liga-gear",
        "--json",
    ]);
    let err = stderr(&o);
    assert!(
        err.contains("warning") && err.contains("--cloud-units mm"),
        "{err}"
    );
    // compare warns the same way (whatever the registration then makes of the cloud).
    let out = dir.path().join("report");
    let o = mesometry(&[
        "compare",
        "--scan",
        s(&mm),
        "--model",
        "liga-gear",
        "--out",
        s(&out),
        "--json",
    ]);
    assert!(stderr(&o).contains("--cloud-units mm"), "{}", stderr(&o));
    // calibrate: a ball scan in mm against its nominal diameter in µm.
    let ball = dir.path().join("ball.xyz");
    mesometry_ok(&[
        "model",
        "--part",
        "ball",
        "--sample",
        "60",
        "--out",
        s(&ball),
    ]);
    let c = read_cloud(&ball, &CloudReadOptions::default()).unwrap();
    let ball_mm = dir.path().join("ball-mm.xyz");
    write_cloud(
        &ball_mm,
        &PointCloud::from_points(c.points),
        &CloudWriteOptions {
            unit_scale: 1000.0,
            ..Default::default()
        },
    )
    .unwrap();
    let o = mesometry(&[
        "calibrate",
        "--scan",
        s(&ball_mm),
        "--nominal-diameter",
        "1587.5",
        "--json",
    ]);
    assert!(stderr(&o).contains("--cloud-units mm"), "{}", stderr(&o));
    let o = mesometry(&[
        "calibrate",
        "--scan",
        s(&ball_mm),
        "--nominal-diameter",
        "1587.5",
        "--cloud-units",
        "mm",
        "--json",
    ]);
    assert!(
        o.status.success() && !stderr(&o).contains("warning"),
        "{}",
        stderr(&o)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // Points on the exact sphere, ÷1000 ×1000: the diameter to ~1e-9 µm.
    assert!(
        (v["diameter"].as_f64().unwrap() - 1587.5).abs() < 1e-6,
        "{}",
        v["diameter"]
    );
}

#[test]
fn a_bad_unit_exits_2() {
    let e57 = clouds().join("gear-two-scans.e57");
    let gear = s(&e57);
    for args in [
        vec![
            "register",
            "--cloud",
            gear,
            "--model",
            "liga-gear",
            "--cloud-units",
            "furlong",
        ],
        vec!["info", gear, "--cloud-units", "cm"],
        vec!["fit", "plane", "--cloud", gear, "--cloud-units", "yd"],
        vec![
            "calibrate",
            "--scan",
            gear,
            "--nominal-diameter",
            "1000",
            "--cloud-units",
            "nm",
        ],
        vec![
            "compare",
            "--scan",
            gear,
            "--model",
            "liga-gear",
            "--out",
            "/nonexistent/never",
            "--cloud-units",
            "ft",
        ],
        // A unit the model cannot have: built-in parts and model JSON are µm by definition.
        vec![
            "register",
            "--cloud",
            gear,
            "--model",
            "liga-gear",
            "--model-units",
            "mm",
        ],
        vec![
            "simulate",
            "--part",
            "ball",
            "--out",
            "/nonexistent/s",
            "--truth",
            "/nonexistent/t",
            "--model-units",
            "in",
        ],
        vec![
            "register",
            "--cloud",
            gear,
            "--model",
            "liga-gear",
            "--model-units",
            "parsec",
        ],
    ] {
        let o = mesometry(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("units"), "{args:?}: {}", stderr(&o));
        assert!(o.stdout.is_empty(), "{args:?}");
    }
    // `um` for a built-in part is true, so accepted.
    let v = mesometry_ok(&[
        "register",
        "--cloud",
        gear,
        "--model",
        "liga-gear",
        "--model-units",
        "um",
        "--json",
    ]);
    assert!(v["converged"].as_bool().unwrap());
}

#[test]
fn e57_and_pcd_clouds_go_through_info_and_register() {
    let e57 = clouds().join("gear-two-scans.e57");
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(clouds().join("gear-two-scans.e57.json")).unwrap(),
    )
    .unwrap();
    let v = mesometry_ok(&["info", s(&e57), "--json"]);
    assert_eq!(v["points"], report["points"]);
    assert_eq!(v["file_units"], "m");
    // Metres → µm by default: the gear is 150 µm thick.
    let thick = v["bounds_um"][1][2].as_f64().unwrap() - v["bounds_um"][0][2].as_f64().unwrap();
    assert!((thick - 150.0).abs() < 1e-3, "{thick}");
    // The two scans, each posed, register onto the model. pye57 stores float32 local
    // coordinates of ≤ 4 mm: half an ulp is 2.3e-4 µm, so the residual RMS is at that
    // level; 1e-3 µm bounds it. A pose left unapplied would leave millimetres.
    let r = mesometry_ok(&[
        "register",
        "--cloud",
        s(&e57),
        "--model",
        "liga-gear",
        "--json",
    ]);
    assert_eq!(r["points"], report["points"]);
    assert!(r["rms_um"].as_f64().unwrap() < 1e-3, "{}", r["rms_um"]);
    // Saying m explicitly is the same; saying um treats metres as µm and warns.
    let same = mesometry_ok(&[
        "register",
        "--cloud",
        s(&e57),
        "--model",
        "liga-gear",
        "--cloud-units",
        "m",
        "--json",
    ]);
    assert_eq!(transform(&same), transform(&r));
    let o = mesometry(&[
        "register",
        "--cloud",
        s(&e57),
        "--model",
        "liga-gear",
        "--cloud-units",
        "um",
        "--json",
    ]);
    assert!(stderr(&o).contains("--cloud-units m"), "{}", stderr(&o));
    for name in ["gear-ascii.pcd", "gear-binary.pcd"] {
        let p = clouds().join(name);
        let v = mesometry_ok(&["info", s(&p), "--json"]);
        assert_eq!(v["points"], 3814, "{name}");
        assert_eq!(v["normals"], true, "{name}");
        assert_eq!(v["file_units"], "um", "{name}");
        // Open3D writes float32 (binary, ulp ≤ 3e-5 µm at 332 µm) or 10 significant
        // digits (ASCII): residuals ≤ 1e-4 µm.
        let r = mesometry_ok(&[
            "register",
            "--cloud",
            s(&p),
            "--model",
            "liga-gear",
            "--json",
        ]);
        assert!(
            r["rms_um"].as_f64().unwrap() < 1e-4,
            "{name}: {}",
            r["rms_um"]
        );
    }
    // fit does not convert: an E57 plane fit reports metres and says so.
    let f = mesometry_ok(&["fit", "plane", "--cloud", s(&e57), "--json"]);
    assert_eq!(f["units"], "m");
    assert!(
        f["point"][2].as_f64().unwrap().abs() < 1e-3,
        "metres, not µm: {}",
        f["point"]
    );
}
