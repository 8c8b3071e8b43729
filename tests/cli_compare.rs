//! End-to-end: `register`, `compare` and `demo`, run as a user runs them.
mod common;
use common::*;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::PointCloud;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn pose_from_json(m: &serde_json::Value) -> Isometry3<f64> {
    let e = |r: usize, c: usize| m[r][c].as_f64().unwrap();
    let rot = nalgebra::Matrix3::from_fn(|r, c| e(r, c));
    Isometry3::from_parts(
        Translation3::new(e(0, 3), e(1, 3), e(2, 3)),
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(rot)),
    )
}

/// A noise-free cloud sampled on the gear, moved by an arbitrary rigid motion, comes back
/// through `register --init auto` to within 1e-6 µm and 1e-8 rad.
#[test]
fn register_recovers_an_arbitrary_pose_exactly() {
    let d = tempfile::tempdir().unwrap();
    let model = mesometry_cad::liga_gear(&Default::default()).unwrap();
    let cloud = sample_surface(&model, &SampleOptions { spacing: 4.0, face_ids: false }).unwrap();
    let truth = Isometry3::from_parts(
        Translation3::new(812.5, -233.0, 1405.25),
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::new(0.3, -1.0, 0.7)), 2.4),
    );
    let moved = PointCloud::from_points(cloud.points.iter().map(|p| truth * p).collect());
    let path = d.path().join("moved.ply");
    mesometry_formats::write_cloud(&path, &moved, &Default::default()).unwrap();
    let out = mesometry_ok(&["register", "--cloud", s(&path), "--model", "liga-gear", "--json"]);
    assert_eq!(out["converged"], true, "{out}");
    let t = pose_from_json(&out["transform"]);
    let err = t * truth; // should be the identity
    let angle = err.rotation.angle();
    let shift = err.translation.vector.norm();
    eprintln!("pose error: {angle:.3e} rad, {shift:.3e} µm; RMS {} µm", out["rms_um"]);
    assert!(angle < 1e-8, "rotation error {angle} rad");
    // Translation of points across the part (r ≤ 332 µm): rotation error times radius plus shift.
    assert!(shift + angle * 332.0 < 1e-6, "translation error {shift} µm");
    for key in ["rms_um", "iterations", "points", "inliers", "seconds"] {
        assert!(out.get(key).is_some(), "register --json lacks {key}");
    }
    assert_eq!(out["uncertainty"]["rotation_urad"].as_array().unwrap().len(), 3);
    assert_eq!(out["uncertainty"]["translation_um"].as_array().unwrap().len(), 3);
}

/// The demo: the paper's gear as built through the whole pipeline; the measured mean
/// deviation of every sidewall feature is within 0.2 µm of the truth, the void is found,
/// the particles are removed, and the report's files are all there.
#[test]
fn demo_reproduces_the_injected_deviations() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("demo");
    let o = mesometry(&["demo", "--out", s(&dir), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // --json: one JSON object on stdout and nothing else.
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).expect("stdout is one JSON object");
    assert_eq!(summary["registration"]["converged"], true, "{}", summary["registration"]);
    for f in ["report.json", "report.html", "errormap-top.png", "errormap-side.png", "errormap-iso.png", "deviations.ply", "features.csv", "truth.json", "scan.ply", "voids.json"] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let section = report["sections"].as_array().unwrap().iter().find(|s| s["source"] == "demo").expect("truth section");
    let mut checked = 0;
    for row in section["rows"].as_array().unwrap() {
        let name = row["name"].as_str().unwrap();
        let (m, r) = (row["measured"].as_f64().unwrap(), row["reference"].as_f64().unwrap());
        eprintln!("{name}: measured {m:+.3} truth {r:+.3}");
        // Sub-voxel points are within ~0.06 voxel of the surface (tests/cli_volume.rs); the
        // mean over thousands of points per feature is within 0.2 µm (0.11 voxel).
        assert!((m - r).abs() < 0.2, "{name}: measured {m} vs truth {r}");
        checked += 1;
    }
    assert!(checked >= 8, "{checked} features compared");
    check_tables_3_and_4(&report);
    let extraction = &report["extraction"];
    assert_eq!(extraction["voids"].as_array().unwrap().len(), 1);
    assert_eq!(extraction["removed_components"].as_array().unwrap().len(), 3);
    // deviations.ply reopens with one deviation per point.
    let ply = mesometry_formats::read_cloud(dir.join("deviations.ply"), &Default::default()).unwrap();
    assert_eq!(ply.scalar("deviation").unwrap().len(), ply.len());
}

/// The paper's Tables 3 and 4 from the gear and sidewall analyses, against the injected
/// truth: radii within 0.2 µm, thickness within 0.3 µm, sidewall angles within 0.05°, the
/// shifted tooth found with its pitch deviation, and every truth within ±3 reported
/// standard uncertainties.
fn check_tables_3_and_4(report: &serde_json::Value) {
    let sections = report["sections"].as_array().unwrap();
    let section = |source: &str| {
        sections.iter().find(|s| s["source"] == source).unwrap_or_else(|| {
            panic!("no {source} section; analysis errors: {}", report["analysis_errors"])
        })
    };
    let row = |s: &serde_json::Value, name: &str| -> (f64, f64, f64) {
        let r = s["rows"].as_array().unwrap().iter().find(|r| r["name"] == name).unwrap_or_else(|| panic!("no row {name}"));
        let m = r["measured"].as_f64().unwrap();
        let t = r["reference"].as_f64().unwrap_or_else(|| panic!("{name}: no truth attached"));
        let u = r["uncertainty"].as_f64().unwrap_or_else(|| panic!("{name}: no uncertainty"));
        eprintln!("{name}: measured {m:.4} truth {t:.4} error {:+.4} u {u:.4}", m - t);
        assert!((m - t).abs() <= 3.0 * u, "{name}: truth {t} outside measured {m} ± 3·{u}");
        (m, t, u)
    };
    let gear = section("gear");
    for name in ["inner hub radius", "outer hub radius", "web circle radius", "addendum circle radius"] {
        let (m, t, _) = row(gear, name);
        assert!((m - t).abs() < 0.2, "{name}: {m} vs truth {t}");
    }
    let (m, t, _) = row(gear, "gear thickness");
    assert!((m - t).abs() < 0.3, "thickness {m} vs truth {t}");
    // The shifted tooth: found where it was injected; its pitch deviation is the shift
    // (2 µm) to within the flank-position noise of a sub-voxel scan (~0.1 voxel per flank
    // position, two flanks per pitch: 0.3 µm is generous for a mean over a flank's points).
    let tooth_row = gear["rows"].as_array().unwrap().iter().find(|r| r["name"] == "worst pitch deviation tooth").expect("tooth row");
    let (tooth, t_tooth) = (tooth_row["measured"].as_f64().unwrap(), tooth_row["reference"].as_f64().unwrap());
    assert_eq!(tooth, t_tooth, "shifted tooth");
    let (fpt, t_fpt, _) = row(gear, "single pitch deviation fpt");
    assert!((fpt.abs() - t_fpt.abs()).abs() < 0.3, "f_pt {fpt} vs injected shift {t_fpt}");
    let sidewall = section("sidewall");
    for name in [
        "inner hub sidewall angle",
        "outer hub sidewall angle",
        "web ring sidewall angle",
        "web arm sidewall angle",
        "keyway flat sidewall angle",
    ] {
        let (m, t, _) = row(sidewall, name);
        assert!((m - t).abs() < 0.05, "{name}: {m}° vs truth {t}°");
    }
}

/// compare on a cloud that is not there, a model that is not there, an output that is a
/// file: exit 2, a message, nothing written.
#[test]
fn compare_refuses_bad_input() {
    let d = tempfile::tempdir().unwrap();
    let file = d.path().join("not-a-dir");
    std::fs::write(&file, "x").unwrap();
    let cloud = d.path().join("c.xyz");
    std::fs::write(&cloud, "0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 1 0\n1 0 1\n0 1 1\n").unwrap();
    let cases: Vec<Vec<&str>> = vec![
        vec!["compare", "--scan", "/no/such.ply", "--model", "liga-gear", "--out", s(d.path())],
        vec!["compare", "--scan", s(&cloud), "--model", "/no/such.json", "--out", s(d.path())],
        vec!["compare", "--scan", s(&cloud), "--model", "liga-gear", "--out", s(&file)],
        vec!["register", "--cloud", s(&cloud), "--model", "teapot"],
    ];
    for a in cases {
        let o = mesometry(&a);
        assert_eq!(o.status.code(), Some(2), "{a:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"), "{a:?}");
    }
    // A scan with a NaN: exit 2, and the output folder this run would have created is not left behind.
    let nan = d.path().join("nan.xyz");
    std::fs::write(&nan, "1 2 nan\n").unwrap();
    let out = d.path().join("new-report");
    let o = mesometry(&["compare", "--scan", s(&nan), "--model", "liga-gear", "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("line 1"), "{}", stderr(&o));
    assert!(!out.exists(), "no output folder left behind");
    // A --plugin-option value the analysis refuses is bad input (exit 2), whether the
    // analysis was asked for (--plugin) or the model runs it by default (a ball model
    // JSON whose analyses list defects): named in the message, after the rest of the
    // report is written.
    let (ball, ball_model) = (d.path().join("ball.ply"), d.path().join("ball.json"));
    mesometry_ok(&["model", "--part", "ball", "--sample", "40", "--out", s(&ball)]);
    mesometry_ok(&["model", "--part", "ball", "--out", s(&ball_model)]);
    let mut m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&ball_model).unwrap()).unwrap();
    m["analyses"] = serde_json::json!(["calibration", "defects"]);
    std::fs::write(&ball_model, m.to_string()).unwrap();
    for (model, plugin) in [("ball", Some("defects")), (s(&ball_model), None)] {
        let option = "defects.reference=sideways";
        let out = d.path().join(format!("opt-{}", plugin.unwrap_or("default")));
        let mut a = vec!["compare", "--scan", s(&ball), "--model", model, "--out", s(&out), "--quiet", "--plugin-option", option];
        if let Some(p) = plugin {
            a.extend(["--plugin", p]);
        }
        let o = mesometry(&a);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{option}: {err}");
        let (key, value) = option.split_once('.').unwrap().1.split_once('=').unwrap();
        assert!(err.contains(key) && err.contains(value) && !err.contains("internal"), "{option}: {err}");
        assert!(out.join("report.json").is_file(), "{option}: the rest of the report is written");
    }
}

/// A simulated DVI scan of the nominal gear in a random pose (default noise), extracted
/// to sub-voxel points, registers to the truth within 0.05 voxel and 20 µrad — and still
/// does with 20 % outliers added and 30 % of the surface missing.
#[test]
fn simulated_scan_registers_to_the_truth_pose() {
    let d = tempfile::tempdir().unwrap();
    let (stack, t, cloud) = (d.path().join("gear.nrrd"), d.path().join("truth.json"), d.path().join("scan.ply"));
    mesometry_ok(&["simulate", "--part", "liga-gear", "--pose", "random", "--seed", "21", "--out", s(&stack), "--truth", s(&t)]);
    mesometry_ok(&["extract", "--stack", s(&stack), "--threshold", "150", "--subvoxel", "--out", s(&cloud)]);
    let truth: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&t).unwrap()).unwrap();
    let model_to_scan = pose_from_json(&truth["model_to_scan"]);
    let voxel = 1.77;
    // `pre` is what was applied to the scan points before registration: the result should
    // undo `pre` and the truth pose together.
    let check = |path: &std::path::Path, init: &str, pre: Isometry3<f64>, what: &str| {
        let out = mesometry_ok(&["register", "--cloud", s(path), "--model", "liga-gear", "--init", init, "--json"]);
        let err = pose_from_json(&out["transform"]) * pre * model_to_scan;
        let angle = err.rotation.angle();
        // Largest displacement of a point of the part (radius ≤ 332 µm, centred at the origin).
        let disp = err.translation.vector.norm() + angle * 332.0;
        eprintln!("{what}: {:.3} µrad, largest displacement {:.4} µm ({:.4} voxel), converged {}", angle * 1e6, disp, disp / voxel, out["converged"]);
        assert_eq!(out["converged"], true, "{what}");
        assert!(angle <= 20e-6, "{what}: rotation error {angle} rad");
        assert!(disp <= 0.05 * voxel, "{what}: displacement {disp} µm");
    };
    check(&cloud, "auto", Isometry3::identity(), "clean scan, from any pose");
    // 30 % of the surface missing (a contiguous slab of the scan) and 20 % outliers
    // (points 5–30 µm off the surface, scattered around the part).
    let c = mesometry_formats::read_cloud(&cloud, &Default::default()).unwrap();
    let (lo, hi) = c.bounds().unwrap();
    let axis = (0..3).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap();
    let mut xs: Vec<f64> = c.points.iter().map(|p| p[axis]).collect();
    xs.sort_by(f64::total_cmp);
    let cut = xs[(xs.len() as f64 * 0.3) as usize];
    let normals = c.normals.as_ref().unwrap();
    let kept: Vec<usize> = (0..c.len()).filter(|&i| c.points[i][axis] > cut).collect();
    let mut pts: Vec<_> = kept.iter().map(|&i| c.points[i]).collect();
    let n_out = pts.len() / 4; // 20 % of the final cloud
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut rnd = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..n_out {
        let i = kept[(rnd() * kept.len() as f64) as usize % kept.len()];
        let off = 5.0 + 25.0 * rnd();
        let sign = if rnd() < 0.5 { -1.0 } else { 1.0 };
        pts.push(c.points[i] + normals[i] * (sign * off));
    }
    // Fine registration's robustness is under test here, so the damaged scan starts near
    // the truth: 2° and 10 µm off (coarse alignment of heavily damaged scans is a
    // separate matter).
    let near = Isometry3::from_parts(
        Translation3::new(6.0, -8.0, 0.0),
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::new(1.0, 2.0, -0.5)), 2f64.to_radians()),
    ) * model_to_scan.inverse();
    let damaged = d.path().join("damaged.ply");
    let moved = PointCloud::from_points(pts.iter().map(|p| near * p).collect());
    mesometry_formats::write_cloud(&damaged, &moved, &Default::default()).unwrap();
    check(&damaged, "none", near, "30 % missing, 20 % outliers, 2° / 10 µm start");
}

/// `compare` on a section stack extracts it first (the extract options apply) and writes
/// the whole report; `--json` prints its summary.
#[test]
fn compare_extracts_a_stack_first() {
    let d = tempfile::tempdir().unwrap();
    let (stack, t, out) = (d.path().join("gear"), d.path().join("truth.json"), d.path().join("report"));
    mesometry_ok(&["simulate", "--part", "liga-gear", "--seed", "8", "--out", s(&stack), "--truth", s(&t)]);
    let summary = mesometry_ok(&["compare", "--scan", s(&stack), "--threshold", "150", "--subvoxel", "--model", "liga-gear", "--out", s(&out), "--json"]);
    assert_eq!(summary["registration"]["converged"], true, "{summary}");
    assert!(summary["registration"]["rms_um"].as_f64().unwrap() < 0.2, "{}", summary["registration"]);
    for f in ["scan.ply", "voids.json", "report.json", "report.html", "deviations.ply", "features.csv"] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["extraction"]["surface"], "subvoxel");
}
