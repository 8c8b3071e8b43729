//! End-to-end: the model files users bring — STEP, STL, OBJ, glTF — written by `model`,
//! read back by `info`, and used by `register` like the native model.
mod common;
use common::*;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::PointCloud;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn info(path: &std::path::Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["info", s(path), "--json"];
    args.extend_from_slice(extra);
    mesometry_ok(&args)
}

/// The gear written as STEP, STL, OBJ and GLB comes back with the native face structure:
/// STEP with its exact surfaces, the meshes made exact again (their vertices lie on the
/// exact surfaces up to f32 / printed rounding), the OBJ with its feature groups, and the
/// volume within the tessellation's reach of the native mesh's.
#[test]
fn gear_round_trips_through_every_model_format() {
    let d = tempfile::tempdir().unwrap();
    let native = mesometry_cad::liga_gear(&Default::default()).unwrap();
    let v0 = native.mesh.volume();
    for ext in ["step", "stl", "obj", "glb"] {
        let path = d.path().join(format!("gear.{ext}"));
        mesometry_ok(&["model", "--part", "liga-gear", "--out", s(&path)]);
        let i = info(&path, &[]);
        let kinds = &i["surface_kinds"];
        eprintln!("{ext}: {kinds} volume {}", i["volume_um3"]);
        assert_eq!(kinds["cylinder"], 32, "{ext}: {kinds}");
        // STEP keeps the faces as they are; a mesh made exact again (unlabelled STL, OBJ
        // and glTF with the feature groups as labels) gets the native faces back: every
        // facet a plane of its own, every cylinder whole — including the window fillets,
        // whose end strips once stayed 2-triangle planes when they happened to seed
        // (mesometry_core::exact: growth looks ahead, adjacent regions are merged).
        assert_eq!(kinds["plane"], 1812, "{ext}: {kinds}");
        assert_eq!(i["closed"], true, "{ext}");
        // Same tessellation (mesh formats, f32 rounding ≈ 2e-5 µm × area) or a new one
        // within the chordal tolerance (STEP: |ΔV| ≤ area × 2ε, ε = 0.05 µm).
        let v = i["volume_um3"].as_f64().unwrap();
        let bound = native.mesh.area() * 0.1;
        assert!((v - v0).abs() < bound, "{ext}: volume {v} vs {v0} (bound {bound})");
    }
    // OBJ and glTF groups carry the features.
    let i = info(&d.path().join("gear.obj"), &[]);
    let names: Vec<&str> = i["features"].as_array().unwrap().iter().map(|f| f["name"].as_str().unwrap()).collect();
    for f in ["inner hub", "outer hub", "web ring", "gear profile", "top", "bottom"] {
        assert!(names.contains(&f), "{f} missing from {names:?}");
    }
    // A mesh in another unit: the same STL read as if it were µm is 1000× smaller.
    let stl = d.path().join("gear.stl");
    let um = info(&stl, &["--model-units", "um"]);
    let ratio = i["volume_um3"].as_f64().unwrap() / um["volume_um3"].as_f64().unwrap();
    assert!((ratio / 1e9 - 1.0).abs() < 1e-6, "volume ratio {ratio}");
    // STEP states its own unit: --model-units is refused.
    let o = mesometry(&["info", s(&d.path().join("gear.step")), "--model-units", "mm"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

/// A cloud on the native gear, moved by a known motion, registers onto the STEP and STL
/// copies of the gear as it does onto the native model.
#[test]
fn register_onto_step_and_stl_models_like_the_native_one() {
    let d = tempfile::tempdir().unwrap();
    let native = mesometry_cad::liga_gear(&Default::default()).unwrap();
    let cloud = sample_surface(&native, &SampleOptions { spacing: 6.0, face_ids: false }).unwrap();
    let truth = Isometry3::from_parts(
        Translation3::new(3.5, -2.25, 1.0),
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::new(0.2, -0.4, 1.0)), 0.01),
    );
    let moved = PointCloud::from_points(cloud.points.iter().map(|p| truth * p).collect());
    let cpath = d.path().join("moved.ply");
    mesometry_formats::write_cloud(&cpath, &moved, &Default::default()).unwrap();
    let reg = |model: &str| mesometry_ok(&["register", "--cloud", s(&cpath), "--model", model, "--init", "none", "--json"]);
    let native_t = reg("liga-gear");
    for ext in ["step", "stl"] {
        let path = d.path().join(format!("gear.{ext}"));
        mesometry_ok(&["model", "--part", "liga-gear", "--out", s(&path)]);
        let t = reg(s(&path));
        let mut worst: f64 = 0.0;
        for r in 0..3 {
            for c in 0..4 {
                let a = t["transform"][r][c].as_f64().unwrap();
                let b = native_t["transform"][r][c].as_f64().unwrap();
                // Rotation entries ×(part radius 332 µm) and translations in µm.
                let w = if c < 3 { 332.0 } else { 1.0 };
                worst = worst.max((a - b).abs() * w);
            }
        }
        eprintln!("{ext}: transform differs from the native registration by ≤ {worst:.2e} µm; RMS {}", t["rms_um"]);
        // STEP: exact surfaces (same as native, up to the 1e-6 µm trim polylines); STL:
        // made exact from f32 vertices (2e-5 µm). The registration's own step tolerance is
        // 1e-4 µm.
        assert!(worst < 1e-3, "{ext}: {worst} µm");
        assert!(t["rms_um"].as_f64().unwrap() < 1e-3, "{ext}: RMS {}", t["rms_um"]);
    }
}
