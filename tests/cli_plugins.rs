//! End-to-end: dynamic plugins through the built binary — `mesometry plugins --plugin
//! LIB` lists the example plugin, a library built for another ABI major is refused (exit
//! 2, both versions named), and `compare --plugin LIB` puts the plugin's section into
//! report.json (a panicking plugin becomes an analysis error, the rest of the report is
//! still written).
mod common;
use common::*;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::PointCloud;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

/// Builds `plugins/example-dynamic` — the normal build under target/release, a variant
/// (`wrong-abi`, `panic-in-analysis`) in target/plugin-variants/build, copied to
/// target/plugin-variants/<feature>, so it does not clobber the normal one — and returns
/// the library's path (platform naming).
fn example_plugin(feature: Option<&str>) -> PathBuf {
    // One cargo build at a time within this test binary (cargo locks across processes).
    static LOCK: OnceLock<Mutex<()>> = OnceLock::new();
    let _guard = LOCK.get_or_init(Default::default).lock().unwrap_or_else(|p| p.into_inner());
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let target = std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| root.join("target"), PathBuf::from);
    let name = format!("{}mesometry_example_dynamic{}", std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX);
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = std::process::Command::new(cargo);
    cmd.current_dir(&root).args(["build", "--release", "--quiet", "-p", "mesometry-example-dynamic"]);
    // The variants share one target dir (their dependencies are built once; a switch
    // of features rebuilds only the example crate), each copied to its own folder.
    let variants = target.join("plugin-variants");
    if let Some(f) = feature {
        cmd.args(["--features", f]).arg("--target-dir").arg(variants.join("build"));
    }
    assert!(cmd.status().expect("run cargo").success(), "building the example plugin ({feature:?}) failed");
    let lib = match feature {
        None => target.join("release").join(&name),
        Some(f) => {
            let built = variants.join("build").join("release").join(&name);
            let dir = variants.join(f);
            std::fs::create_dir_all(&dir).unwrap();
            // Copy, then rename over the old copy: a new file, never rewritten in place
            // (another process may have the old one mapped).
            let tmp = dir.join(format!("{name}.{}.tmp", std::process::id()));
            std::fs::copy(&built, &tmp).unwrap();
            std::fs::rename(&tmp, dir.join(&name)).unwrap();
            dir.join(&name)
        }
    };
    assert!(lib.is_file(), "{} was not built", lib.display());
    lib
}

#[test]
fn plugins_lists_the_loaded_example() {
    let lib = example_plugin(None);
    let out = mesometry_ok(&["plugins", "--plugin", s(&lib), "--json"]);
    let items = out["plugins"].as_array().expect("plugins array");
    let find = |name: &str| items.iter().find(|p| p["name"] == name).unwrap_or_else(|| panic!("{name} missing: {out}"));
    let a = find("example-flatness");
    assert_eq!(a["kind"], "analysis");
    assert_eq!(a["origin"], s(&lib));
    let abi = format!("{}.{}", mesometry_plugin_api::ABI_MAJOR, mesometry_plugin_api::ABI_MINOR);
    assert_eq!(a["abi"], abi.as_str());
    assert!(a["description"].as_str().unwrap().contains("peak-to-valley"), "{a}");
    let i = find("washer");
    assert_eq!(i["kind"], "model importer");
    assert_eq!(i["extensions"], serde_json::json!(["washer"]));
    assert_eq!(out["libraries"][0]["name"], "mesometry-example-dynamic");
    assert_eq!(out["host_abi"], abi.as_str());
    // Every entry names its origin; built-ins say so.
    assert!(items.iter().all(|p| p["origin"] == "built-in" || p["origin"] == s(&lib)), "{out}");

    // A bare file name is the file in the current directory (not a search of the system's
    // library path).
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_mesometry"))
        .current_dir(lib.parent().unwrap())
        .args(["plugins", "--json", "--plugin", lib.file_name().unwrap().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("example-flatness"));

    // The table for people.
    let o = mesometry(&["plugins", "--plugin", s(&lib)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    let line = text.lines().find(|l| l.starts_with("example-flatness")).unwrap_or_else(|| panic!("{text}"));
    assert!(line.contains("analysis") && line.contains(&abi) && line.contains(s(&lib)), "{line}");
    assert!(text.lines().any(|l| l.starts_with("washer") && l.contains("[.washer]")), "{text}");
}

#[test]
fn wrong_abi_and_non_plugins_are_refused() {
    let lib = example_plugin(Some("wrong-abi"));
    let o = mesometry(&["plugins", "--plugin", s(&lib)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    let (maj, min) = (mesometry_plugin_api::ABI_MAJOR, mesometry_plugin_api::ABI_MINOR);
    assert!(e.contains(s(&lib)), "{e}");
    assert!(e.contains(&format!("built for plugin ABI {}.{min}", maj + 1)), "{e}");
    assert!(e.contains(&format!("supports ABI {maj}.{min}")), "{e}");
    assert!(o.stdout.is_empty());

    let d = tempfile::tempdir().unwrap();
    let junk = d.path().join("libjunk.so");
    std::fs::write(&junk, b"\x7fELF but not really").unwrap();
    let o = mesometry(&["plugins", "--plugin", s(&junk)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("cannot load plugin library"), "{}", stderr(&o));
    let o = mesometry(&["plugins", "--plugin", s(&d.path().join("missing.so"))]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no such file"), "{}", stderr(&o));
}

/// A noise-free scan of a gear 1 µm thicker than nominal: whatever z shift the
/// registration settles on, the top's and the bottom's mean deviations add up to the
/// excess thickness (each is measured along its outward normal; a small residual tilt of
/// the fit changes each mean only at second order), and without noise both faces are
/// flat to well under 0.1 µm (measured: 0.045 µm peak-to-valley, from a ~1e-4 rad tilt the
/// least-squares fit of the asymmetric part — keyway, sidewall ends beyond the nominal
/// faces — settles on). Flank samples at a cap's nominal height are as near the cap as
/// the flank; they stay the flank's points and out of the cap's flatness.
fn thick_gear_scan(dir: &Path) -> PathBuf {
    let params = mesometry_cad::GearParams { thickness: 151.0, ..Default::default() };
    let model = mesometry_cad::liga_gear(&params).unwrap();
    let cloud = sample_surface(&model, &SampleOptions { spacing: 6.0, face_ids: false }).unwrap();
    let path = dir.join("thick.ply");
    mesometry_formats::write_cloud(&path, &PointCloud::from_points(cloud.points), &Default::default()).unwrap();
    path
}

fn report_json(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("report.json")).expect("report.json written");
    serde_json::from_str(&text).unwrap()
}

#[test]
fn compare_runs_the_plugin_and_survives_broken_ones() {
    let d = tempfile::tempdir().unwrap();
    let scan = thick_gear_scan(d.path());
    let good = example_plugin(None);
    let out = d.path().join("good");
    mesometry_ok(&["compare", "--scan", s(&scan), "--model", "liga-gear", "--init", "none", "--out", s(&out), "--plugin", s(&good)]);
    let report = report_json(&out);
    let sections = report["sections"].as_array().expect("sections");
    let sec = sections.iter().find(|x| x["source"] == "example-flatness").unwrap_or_else(|| panic!("no plugin section: {report}"));
    let measured = |name: &str| {
        let rows = sec["rows"].as_array().unwrap();
        rows.iter().find(|r| r["name"] == name).unwrap_or_else(|| panic!("{name}: {sec}"))["measured"].as_f64().unwrap()
    };
    let (top, bottom) = (measured("top mean deviation"), measured("bottom mean deviation"));
    eprintln!("top {top:+.4} µm, bottom {bottom:+.4} µm, flatness {} / {}", measured("top flatness"), measured("bottom flatness"));
    // Measured: top + bottom = 0.9985 µm.
    assert!((top + bottom - 1.0).abs() < 0.02, "top {top} + bottom {bottom} ≠ 1 µm excess thickness");
    assert!(measured("top flatness") < 0.1 && measured("bottom flatness") < 0.1);

    // A panicking plugin: its analysis fails with the panic message, the report is whole.
    let bad = example_plugin(Some("panic-in-analysis"));
    let out = d.path().join("panic");
    let o = mesometry(&["compare", "--scan", s(&scan), "--model", "liga-gear", "--init", "none", "--out", s(&out), "--plugin", s(&bad)]);
    let report = report_json(&out);
    let errs = report["analysis_errors"].as_array().expect("analysis_errors");
    let e = errs.iter().find(|e| e["plugin"] == "example-flatness").unwrap_or_else(|| panic!("{report}\n{}", stderr(&o)));
    let m = e["message"].as_str().unwrap();
    assert!(m.contains("panicked") && m.contains("deliberate panic") && m.contains(s(&bad)), "{m}");
    assert!(report["sections"].as_array().unwrap().iter().all(|x| x["source"] != "example-flatness"));
    assert!(report.get("registration").is_some(), "the rest of the report is there: {report}");
    assert!(report["sections"].as_array().unwrap().iter().any(|x| x["source"] == "gear"), "built-in sections still made");
    // The analysis the user asked for failed: the command says so (exit 1) after writing the report.
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));

    // A library for another ABI is refused with a clear message; the rest of the report is
    // written, and the command exits 2 (bad input) after it.
    let wrong = example_plugin(Some("wrong-abi"));
    let out = d.path().join("wrong");
    let o = mesometry(&["compare", "--scan", s(&scan), "--model", "liga-gear", "--init", "none", "--out", s(&out), "--plugin", s(&wrong)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("built for plugin ABI"), "{}", stderr(&o));
    let report = report_json(&out);
    let e = report["analysis_errors"].as_array().unwrap().iter().find(|e| e["load_error"] == true).expect("refused library recorded");
    assert!(e["message"].as_str().unwrap().contains("built for plugin ABI"), "{e}");
    assert!(report["sections"].as_array().unwrap().iter().any(|x| x["source"] == "sidewall"), "built-in sections still made");
}

/// Points on an as-built flatted washer (the `.washer` part of the example importer),
/// sampled here by hand, independently of the importer: the annulus of the top and
/// bottom (cut at the flat x = f), the rim's cylinder outside the flat, the bore, the
/// flat — every `h` µm.
fn washer_scan(outer_r: f64, inner_r: f64, thickness: f64, flat: f64, h: f64) -> Vec<mesometry_core::Point3> {
    use mesometry_core::Point3;
    use std::f64::consts::TAU;
    let mut pts = Vec::new();
    let mut rho = inner_r + h / 2.0;
    while rho < outer_r {
        let n = (TAU * rho / h) as usize;
        for i in 0..n {
            let a = TAU * i as f64 / n as f64;
            let (x, y) = (rho * a.cos(), rho * a.sin());
            if x < flat {
                pts.push(Point3::new(x, y, 0.0));
                pts.push(Point3::new(x, y, thickness));
            }
        }
        rho += h;
    }
    let heights: Vec<f64> = (0..).map(|k| h / 2.0 + h * k as f64).take_while(|&z| z < thickness).collect();
    for (rad, cut) in [(outer_r, true), (inner_r, false)] {
        let n = (TAU * rad / h) as usize;
        for i in 0..n {
            let a = TAU * i as f64 / n as f64;
            let (x, y) = (rad * a.cos(), rad * a.sin());
            if !cut || x < flat {
                pts.extend(heights.iter().map(|&z| Point3::new(x, y, z)));
            }
        }
    }
    let s = (outer_r * outer_r - flat * flat).sqrt();
    let mut y = -s + h / 2.0;
    while y < s {
        pts.extend(heights.iter().map(|&z| Point3::new(flat, y, z)));
        y += h;
    }
    pts
}

/// The importer end to end: `compare --model part.washer --plugin LIB` reads the model
/// through the plugin, registers a scan of a washer 1 µm thicker than drawn and runs the
/// plugin's analysis on it. The scan's points lie exactly on the as-built surfaces, so
/// after registration (which settles on a 0.5 µm shift along the axis — the flat fixes
/// the rotation) every top and bottom point deviates by the same amount: the two means
/// add up to the 1 µm excess thickness and both faces are flat, to the registration's
/// convergence (≪ 1e-6 µm; measured ≈ 1e-11 µm).
#[test]
fn compare_reads_a_washer_through_the_plugin_importer() {
    let d = tempfile::tempdir().unwrap();
    let lib = example_plugin(None);
    let model = d.path().join("part.washer");
    std::fs::write(&model, "# LIGA washer, µm\nouter_diameter = 800\ninner_diameter = 300\nthickness = 150\nflat_distance = 360\n")
        .unwrap();
    let scan = d.path().join("washer.ply");
    let cloud = PointCloud::from_points(washer_scan(400.0, 150.0, 151.0, 360.0, 8.0));
    mesometry_formats::write_cloud(&scan, &cloud, &Default::default()).unwrap();
    let out = d.path().join("report");
    mesometry_ok(&["compare", "--scan", s(&scan), "--model", s(&model), "--init", "none", "--out", s(&out), "--plugin", s(&lib)]);
    let report = report_json(&out);
    let sec = report["sections"].as_array().unwrap().iter().find(|x| x["source"] == "example-flatness").unwrap_or_else(|| panic!("{report}"));
    let measured = |name: &str| {
        let rows = sec["rows"].as_array().unwrap();
        rows.iter().find(|r| r["name"] == name).unwrap_or_else(|| panic!("{name}: {sec}"))["measured"].as_f64().unwrap()
    };
    let (top, bottom) = (measured("top mean deviation"), measured("bottom mean deviation"));
    eprintln!("washer: top {top:+.6} µm, bottom {bottom:+.6} µm, flatness {:.2e} / {:.2e}", measured("top flatness"), measured("bottom flatness"));
    assert!((top + bottom - 1.0).abs() < 1e-6, "top {top} + bottom {bottom}");
    assert!(measured("top flatness") < 1e-6 && measured("bottom flatness") < 1e-6);
    assert!(measured("top points") > 5000.0);

    // A malformed washer: the importer's message with its line, exit 2, no report.
    std::fs::write(&model, "outer_diameter = 800\ninner_diameter = 300\nthickness = 15O\n").unwrap();
    let out = d.path().join("bad");
    let o = mesometry(&["compare", "--scan", s(&scan), "--model", s(&model), "--out", s(&out), "--plugin", s(&lib)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("line 3: thickness = '15O' is not a positive length"), "{}", stderr(&o));
}

