//! End-to-end: every scan point is accounted for — used, or excluded under a named reason —
//! in `register --json` and in `compare`'s report.json, and the counts add up to the
//! cloud's size and to deviations.ply's vertex count.
mod common;
use common::*;
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Point3, PointCloud};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Particles 8 µm off the top face (outliers: the noise is ±0.3 µm) and 50 µm above it
/// (farther than `--max-distance 20` from every face).
const NEAR_PARTICLES: usize = 40;
const FAR_PARTICLES: usize = 25;

/// The reasons of a `point_accounting` object, and a check that they add up to `total`.
fn accounting(v: &serde_json::Value) -> (u64, u64, u64, u64, u64) {
    // (total, used, non-finite, no face within max distance, outliers + beyond an edge)
    let n = |x: &serde_json::Value| x.as_u64().unwrap_or_else(|| panic!("not a count: {x} in {v}"));
    let e = &v["excluded"];
    let (total, used) = (n(&v["total"]), n(&v["used"]));
    let (nf, far, out) = (n(&e["non_finite"]), n(&e["no_face_within_max_distance"]), n(&e["outlier_rejected"]) + n(&e["beyond_face_edge"]));
    assert_eq!(e.as_object().unwrap().len(), 4, "unexpected reasons in {v}");
    assert_eq!(used + nf + far + out, total, "counts do not add up: {v}");
    (total, used, nf, far, out)
}

#[test]
fn every_point_is_counted_in_register_and_compare() {
    let d = tempfile::tempdir().unwrap();
    let model = mesometry_cad::liga_gear(&Default::default()).unwrap();
    let nominal = sample_surface(&model, &SampleOptions { spacing: 4.0, face_ids: false }).unwrap();
    let normals = nominal.normals.as_ref().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut points: Vec<Point3> =
        nominal.points.iter().zip(normals).map(|(p, n)| p + n * rng.random_range(-0.3..0.3)).collect();
    let thickness = model.mesh.bounds().unwrap().1.z;
    for k in 0..NEAR_PARTICLES + FAR_PARTICLES {
        // Above the hub's top face (r = 125 µm, solid all round), spread over the circumference.
        let a = k as f64 * 0.15;
        let h = if k < NEAR_PARTICLES { 8.0 } else { 50.0 };
        points.push(Point3::new(125.0 * a.cos(), 125.0 * a.sin(), thickness + h));
    }
    let n = points.len() as u64;
    let path = d.path().join("scan.ply");
    mesometry_formats::write_cloud(&path, &PointCloud::from_points(points), &Default::default()).unwrap();

    let reg = mesometry_ok(&["register", "--cloud", s(&path), "--model", "liga-gear", "--init", "none", "--max-distance", "20", "--json"]);
    let (total, used, nf, far, out) = accounting(&reg["point_accounting"]);
    assert_eq!(total, n);
    assert_eq!(used, reg["inliers"].as_u64().unwrap(), "{reg}");
    assert_eq!(nf, 0);
    assert_eq!(far, FAR_PARTICLES as u64, "{reg}");
    assert!(out >= NEAR_PARTICLES as u64, "{reg}");

    let dir = d.path().join("report");
    let o = mesometry(&["compare", "--scan", s(&path), "--model", "liga-gear", "--init", "none", "--max-distance", "20", "--out", s(&dir), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(summary["point_accounting"], report["point_accounting"]);
    let (total, used, nf, far, out) = accounting(&report["point_accounting"]);
    assert_eq!(total, n);
    // The statistics count exactly the used points; the existing keys are still there.
    assert_eq!(used, report["deviation"]["overall"]["count"].as_u64().unwrap());
    assert_eq!(report["registration"]["points"].as_u64().unwrap(), n);
    assert!(report["deviation"]["unassigned"].is_u64());
    assert_eq!((nf, far), (0, FAR_PARTICLES as u64));
    assert!(out >= NEAR_PARTICLES as u64, "{}", report["point_accounting"]);
    // Noise of ±0.3 µm about an exact registration: the robust cut-off rejects few of the
    // surface points (far fewer than 1 %).
    assert!(out < NEAR_PARTICLES as u64 + n / 100, "{}", report["point_accounting"]);
    // deviations.ply has one vertex per scan point, a deviation for each point with a face.
    let ply = mesometry_formats::ply::read_ply(dir.join("deviations.ply")).unwrap();
    assert_eq!(ply.len() as u64, total);
    let dev = &ply.scalars.iter().find(|f| f.name == "deviation").expect("deviation field").values;
    assert_eq!(dev.iter().filter(|x| x.is_nan()).count() as u64, far + nf);
    // The HTML summary states the same counts.
    let html = std::fs::read_to_string(dir.join("report.html")).unwrap();
    let line = format!("{used} of {total} points in the statistics; excluded: {far} without a face");
    assert!(html.contains(&line), "report.html lacks '{line}'");
}

/// A noise-free cloud on the exact faces: every point is accounted for, and every one
/// is used — each sample lies on its own trimmed face (samples whose projection fell
/// beyond a concave trim arc, where the tessellation's chord cuts into a bore, are moved
/// onto the trim boundary by the sampler) and fits the model to rounding.
#[test]
fn noise_free_gear_cloud_counts_every_point() {
    let d = tempfile::tempdir().unwrap();
    let model = mesometry_cad::liga_gear(&Default::default()).unwrap();
    let cloud = sample_surface(&model, &SampleOptions { spacing: 3.0, face_ids: false }).unwrap();
    let path = d.path().join("nominal.ply");
    mesometry_formats::write_cloud(&path, &PointCloud::from_points(cloud.points.clone()), &Default::default()).unwrap();
    let reg = mesometry_ok(&["register", "--cloud", s(&path), "--model", "liga-gear", "--init", "none", "--json"]);
    let a = &reg["point_accounting"];
    let (total, used, ..) = accounting(a);
    assert_eq!(total, cloud.len() as u64, "{a}");
    let excluded: u64 = a["excluded"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(used + excluded, total, "{a}");
    assert_eq!(used, total, "noise-free points left out: {a}");
}
