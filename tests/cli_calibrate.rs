//! End-to-end: calibrating the virtual instrument's scale from a ball, as a user does it —
//! `simulate` a ball with an injected scale error, `extract` its sub-voxel surface,
//! `calibrate` against the nominal diameter, then `extract --scale` with the reported
//! factors and `calibrate` again.
mod common;
use common::*;

/// Nominal diameter of the test ball (µm): 600 µm at 1.77 µm cubic voxels is a
/// 352 × 351 × 351 stack (43 M voxels), R ≈ 170 voxels, ≈ 3·10⁵ surface points.
const D: f64 = 600.0;

/// The tolerance of every scale factor and diameter: 0.02 % (0.12 µm on the diameter,
/// 0.06 µm = 0.034 voxel on each side of the ball).
///
/// Why it holds, term by term (each a bias common to opposite sides, so it enters a
/// diameter twice; the statistical part is negligible):
/// * fit statistics: u(dᵢ) = 2σ·√(6/n) ≈ 4·10⁻⁴ µm for σ ≈ 0.05 µm and n ≈ 3·10⁵;
/// * tessellation: the model's triangles lie up to its chordal tolerance, 0.05 µm,
///   inside the exact sphere — ≤ 0.1 µm on a diameter, ≈ 0.05 µm on average;
/// * sub-voxel edge: the partial-volume placement is exact for a planar edge; on a ball
///   of R = 170 voxels the curvature of the edge within the ±plateau window and the
///   in-plane blur's mean-curvature shift (σ²/R = 0.004 µm at σ = 0.6 px) stay below
///   0.01 voxel = 0.02 µm;
/// * the stretched tessellation is rendered exactly (the simulator scales the vertices).
///
/// The measured errors are ≤ 0.03 µm (0.005 %) per axis; 0.02 % keeps a factor ≥ 2 over
/// the worst-case sum of the biases and is 15× smaller than the 0.3 % error injected, so
/// a calibration that ignored an axis, swapped axes or inverted the factor would fail.
const REL_TOL: f64 = 2e-4;

fn f3(v: &serde_json::Value) -> [f64; 3] {
    std::array::from_fn(|i| v[i].as_f64().expect("three numbers"))
}

#[test]
fn ball_recovers_an_injected_scale_error_and_the_correction_removes_it() {
    let d = tempfile::tempdir().unwrap();
    let (stack, t, raw, corrected) =
        (d.path().join("ball.nrrd"), d.path().join("truth.json"), d.path().join("raw.ply"), d.path().join("corr.ply"));
    let diameter = format!("diameter={D}");
    // A random pose: the sphere turns with it, the scale error stays along the scan axes.
    mesometry_ok(&[
        "simulate", "--part", "ball", "--param", &diameter, "--pixel", "1.77", "--slice", "1.77", "--pose", "random",
        "--seed", "3", "--scale-error", "1.003,1,1", "--out", s(&stack), "--truth", s(&t),
    ]);
    let truth: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&t).unwrap()).unwrap();
    let s_true = f3(&truth["scale_error"]);
    assert_eq!(s_true, [1.003, 1.0, 1.0]);
    mesometry_ok(&["extract", "--stack", s(&stack), "--threshold", "150", "--subvoxel", "--out", s(&raw)]);
    let nominal = format!("{D}");
    let m = mesometry_ok(&["calibrate", "--scan", s(&raw), "--nominal-diameter", &nominal, "--json"]);
    let (scale, dxyz) = (f3(&m["scale_xyz"]), f3(&m["diameter_xyz"]));
    eprintln!("measured: diameters {dxyz:?}, scale {scale:?}, form error {}", m["form_error"]);
    for a in 0..3 {
        let want = 1.0 / s_true[a];
        assert!((scale[a] - want).abs() < REL_TOL, "axis {a}: scale {} vs {want}", scale[a]);
        // The apparent diameter along the axis is the stretched one.
        let d_app = s_true[a] * D;
        assert!((dxyz[a] / d_app - 1.0).abs() < REL_TOL, "axis {a}: diameter {} vs {d_app}", dxyz[a]);
    }
    // The sphere sees the mean of the axes; the stretch shows as form error
    // ≈ (1.003 − 1)·D/2 = 0.9 µm plus the sub-voxel scatter.
    let form = m["form_error"].as_f64().unwrap();
    assert!(form > 0.6, "form error {form}");
    for k in ["diameter", "n", "center", "uncertainty"] {
        assert!(!m[k].is_null(), "{k} missing in {m}");
    }

    // The same through `compare`: a ball leaves the rotations undetermined, so they are
    // held (and reported as held, their σ null) instead of refusing the scan; the
    // calibration analysis rotates the registered points back to the scan frame and must
    // give calibrate's factors — the same least-squares ellipsoid of the same points, up
    // to the rounding of a rigid motion of coordinates ~10³ µm (≪ 1e-9 relative).
    let model = d.path().join("ball.json");
    mesometry_ok(&["model", "--part", "ball", "--param", &diameter, "--out", s(&model)]);
    let rep = d.path().join("rep");
    mesometry_ok(&["compare", "--scan", s(&raw), "--model", s(&model), "--plugin", "calibration", "--out", s(&rep), "--quiet"]);
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(rep.join("report.json")).unwrap()).unwrap();
    assert_eq!(r["registration"]["held_dofs"], serde_json::json!(["rx", "ry", "rz"]), "{}", r["registration"]);
    assert!(r["registration"]["uncertainty"]["rotation_urad"].as_array().unwrap().iter().all(|v| v.is_null()));
    // The residuals onto the nominal sphere are the stretch (at most half its form error
    // either way of the fitted sphere) plus the radius change, plus noise (≈ 0.05 µm).
    let bound = 0.5 * form + 0.5 * (m["diameter"].as_f64().unwrap() - D).abs() + 0.1;
    assert!(r["registration"]["rms_um"].as_f64().unwrap() < bound, "{} (bound {bound})", r["registration"]);
    let sec = r["sections"].as_array().unwrap().iter().find(|x| x["source"] == "calibration").expect("calibration section");
    let row = |name: &str| {
        sec["rows"].as_array().unwrap().iter().find(|x| x["name"] == name).unwrap_or_else(|| panic!("{name} in {sec}"))
            ["measured"]
            .as_f64()
            .unwrap()
    };
    for (a, axis) in ["X", "Y", "Z"].iter().enumerate() {
        let f = row(&format!("scale factor {axis}"));
        assert!((f - scale[a]).abs() < 1e-9, "axis {axis}: compare {f} vs calibrate {}", scale[a]);
    }

    // Corrected extraction: every per-axis diameter back to the nominal. (The factors
    // were derived against the nominal, so this checks that --scale applies them along the
    // right axes and about the origin, and that the fit is consistent under scaling.)
    let arg = format!("{},{},{}", scale[0], scale[1], scale[2]);
    let ex = mesometry_ok(&[
        "extract", "--stack", s(&stack), "--threshold", "150", "--subvoxel", "--scale", &arg, "--out", s(&corrected),
        "--json",
    ]);
    assert_eq!(f3(&ex["scale"]), scale);
    let c = mesometry_ok(&["calibrate", "--scan", s(&corrected), "--nominal-diameter", &nominal, "--json"]);
    let dc = f3(&c["diameter_xyz"]);
    eprintln!("corrected: diameters {dc:?}, form error {}", c["form_error"]);
    for (a, v) in dc.iter().enumerate() {
        assert!((v / D - 1.0).abs() < REL_TOL, "axis {a}: corrected diameter {v}");
    }
    assert!((c["diameter"].as_f64().unwrap() / D - 1.0).abs() < REL_TOL);
    // The stretch is gone from the form error too (sub-voxel scatter remains).
    assert!(c["form_error"].as_f64().unwrap() < form - 0.4, "{} vs {form}", c["form_error"]);
}

#[test]
fn bad_scale_factors_and_inputs_exit_2_with_a_clear_message() {
    let d = tempfile::tempdir().unwrap();
    let (stack, t) = (d.path().join("ball.nrrd"), d.path().join("t.json"));
    mesometry_ok(&["simulate", "--part", "ball", "--param", "diameter=40", "--out", s(&stack), "--truth", s(&t)]);
    let out = d.path().join("out.ply");
    for (bad, why) in [("a,1,1", "not a number"), ("1,1", "2 values"), ("0,1,1", "positive"), ("1,-1,1", "positive")] {
        let flag = format!("--scale={bad}");
        let o = mesometry(&["extract", "--stack", s(&stack), "--threshold", "150", "--out", s(&out), &flag]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{bad}: {err}");
        assert!(err.contains("--scale") && err.contains(why), "{bad}: {err}");
        assert!(!err.contains("panicked"));
        assert!(!out.exists(), "{bad}: no output written");
    }
    for bad in ["1,1", "x,1,1", "0,1,1", "1,1,3"] {
        let flag = format!("--scale-error={bad}");
        let o = mesometry(&["simulate", "--part", "ball", "--out", s(&d.path().join("x.nrrd")), "--truth", s(&t), &flag]);
        assert_eq!(o.status.code(), Some(2), "{bad}: {}", stderr(&o));
        assert!(stderr(&o).contains("--scale-error"), "{}", stderr(&o));
    }
    // calibrate: a missing file, a flat cloud (no ball), a bad nominal.
    let flat = d.path().join("flat.xyz");
    let text: String = (0..400).map(|i| format!("{} {} 0\n", i % 20, i / 20)).collect();
    std::fs::write(&flat, text).unwrap();
    let missing = d.path().join("missing.ply");
    for (scan, nominal) in [(&missing, "600"), (&flat, "600"), (&flat, "-3"), (&flat, "nan")] {
        let flag = format!("--nominal-diameter={nominal}");
        let o = mesometry(&["calibrate", "--scan", s(scan), &flag]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{}: {err}", scan.display());
        assert!(err.contains(s(scan)) || err.contains("--nominal-diameter"), "{err}");
        assert!(!err.contains("panicked"));
    }
}
