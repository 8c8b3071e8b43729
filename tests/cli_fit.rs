//! End-to-end `mesometry fit`: NIST reference pairs through the binary (JSON against the
//! certified `.fit` values) and one bad-input case per error kind (exit 2, file named).
mod common;
use common::{mesometry, mesometry_ok, s, stderr};
use std::path::{Path, PathBuf};

/// NIST acceptance limits (coordinates read as mm): 0.1 µm, 0.1 µrad.
const LEN_TOL: f64 = 1e-4;
const ANG_TOL: f64 = 1e-7;

fn nist(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("core/tests/data/nist-l2").join(rel)
}

fn reference(rel: &str) -> Vec<f64> {
    std::fs::read_to_string(nist(rel)).unwrap().lines().filter(|l| !l.trim().is_empty()).map(|l| l.trim().parse().unwrap()).collect()
}

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    let a = v.as_array().expect("3-vector");
    [a[0].as_f64().unwrap(), a[1].as_f64().unwrap(), a[2].as_f64().unwrap()]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
fn unit(a: [f64; 3]) -> [f64; 3] {
    let n = norm(a);
    [a[0] / n, a[1] / n, a[2] / n]
}
/// Angle between lines (sign ignored).
fn angle(a: [f64; 3], b: [f64; 3]) -> f64 {
    let (a, b) = (unit(a), unit(b));
    let c = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    norm(c).atan2(dot(a, b).abs())
}
fn centroid(rel: &str) -> [f64; 3] {
    let text = std::fs::read_to_string(nist(rel)).unwrap();
    let pts: Vec<[f64; 3]> = text
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    let n = pts.len() as f64;
    let s = pts.iter().fold([0.0; 3], |a, p| [a[0] + p[0], a[1] + p[1], a[2] + p[2]]);
    [s[0] / n, s[1] / n, s[2] / n]
}
/// Axis point nearest `c`.
fn foot(p: [f64; 3], d: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let d = unit(d);
    let t = dot(sub(c, p), d);
    [p[0] + t * d[0], p[1] + t * d[1], p[2] + t * d[2]]
}

#[test]
fn nist_sphere_cylinder_cone_through_the_binary() {
    let v = mesometry_ok(&["fit", "sphere", "--cloud", s(&nist("Sphere/sph22.ds")), "--json", "--cloud-units", "mm"]);
    let r = reference("Sphere/sph22.fit");
    assert!(norm(sub(vec3(&v["center"]), [r[0], r[1], r[2]])) < LEN_TOL, "{v}");
    assert!((v["diameter"].as_f64().unwrap() - r[3]).abs() < LEN_TOL);
    assert!((v["radius"].as_f64().unwrap() * 2.0 - r[3]).abs() < LEN_TOL);
    assert_eq!(v["n"], 396);
    assert_eq!(v["units"], "mm");
    for k in ["rms", "form_error"] {
        assert!(v[k].as_f64().unwrap() > 0.0, "{k}");
    }

    let v = mesometry_ok(&["fit", "cylinder", "--cloud", s(&nist("Cylinder/cyl21.ds")), "--json"]);
    let r = reference("Cylinder/cyl21.fit");
    let c = centroid("Cylinder/cyl21.ds");
    let d = vec3(&v["direction"]);
    let rp = foot([r[0], r[1], r[2]], [r[3], r[4], r[5]], c);
    assert!(norm(sub(vec3(&v["point"]), rp)) < LEN_TOL, "{v}");
    assert!(angle(d, [r[3], r[4], r[5]]) < ANG_TOL);
    assert!((v["diameter"].as_f64().unwrap() - r[6]).abs() < LEN_TOL);
    assert_eq!(v["units"], "um", "default unit label");
    assert!(v["form_error"].as_f64().unwrap() >= 0.0 && v["rms"].as_f64().unwrap() >= 0.0);

    let v = mesometry_ok(&["fit", "cone", "--cloud", s(&nist("Cone/con19.ds")), "--json"]);
    let r = reference("Cone/con19.fit");
    let c = centroid("Cone/con19.ds");
    let rd = unit([r[3], r[4], r[5]]);
    let rp = foot([r[0], r[1], r[2]], rd, c);
    let p = vec3(&v["point"]);
    assert!(norm(sub(p, rp)) < LEN_TOL, "{v}");
    assert!(angle(vec3(&v["direction"]), rd) < ANG_TOL);
    assert!(dot(vec3(&v["direction"]), rd) > 0.0, "direction towards increasing radius");
    assert!((v["apex_angle_deg"].as_f64().unwrap() - r[7]).to_radians().abs() < ANG_TOL);
    // Reference distance moved to the compared axis point: + t·sin(half-angle).
    let dist = r[6] + dot(sub(rp, [r[0], r[1], r[2]]), rd) * (r[7] / 2.0).to_radians().sin();
    assert!((v["distance_to_surface"].as_f64().unwrap() - dist).abs() < LEN_TOL);

    // Without --json: a human table on stdout, not JSON.
    let o = mesometry(&["fit", "plane", "--cloud", s(&nist("Plane/pla8.ds"))]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("flatness") && serde_json::from_str::<serde_json::Value>(&out).is_err());
}

#[test]
fn line_plane_circle_json_fields() {
    let v = mesometry_ok(&["fit", "line", "--cloud", s(&nist("Line3d/lin8.ds")), "--json"]);
    let r = reference("Line3d/lin8.fit");
    assert!(norm(sub(vec3(&v["point"]), [r[0], r[1], r[2]])) < LEN_TOL);
    assert!(angle(vec3(&v["direction"]), [r[3], r[4], r[5]]) < ANG_TOL);
    assert!(v["straightness"].is_number() && v["rms"].is_number() && v["n"] == 84);
    let v = mesometry_ok(&["fit", "plane", "--cloud", s(&nist("Plane/pla22.ds")), "--json"]);
    let r = reference("Plane/pla22.fit");
    assert!(angle(vec3(&v["normal"]), [r[3], r[4], r[5]]) < ANG_TOL && v["flatness"].is_number());
    let v = mesometry_ok(&["fit", "circle", "--cloud", s(&nist("Circle3d/cir22.ds")), "--json"]);
    let r = reference("Circle3d/cir22.fit");
    assert!(norm(sub(vec3(&v["center"]), [r[0], r[1], r[2]])) < LEN_TOL);
    assert!(angle(vec3(&v["normal"]), [r[3], r[4], r[5]]) < ANG_TOL);
    assert!((v["diameter"].as_f64().unwrap() - r[6]).abs() < LEN_TOL && v["roundness"].is_number());
}

/// Exit code 2 and the file named in the one error line.
fn bad(args: &[&str], file: &Path, what: &str) {
    let o = mesometry(args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{what}: {err}");
    assert!(err.contains(&file.display().to_string()), "{what}: error does not name the file: {err}");
    assert!(!err.contains("panicked"), "{what}: {err}");
    assert!(o.stdout.is_empty(), "{what}: nothing on stdout");
}

#[test]
fn bad_input_exits_2_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.xyz");
    bad(&["fit", "sphere", "--cloud", s(&missing), "--json"], &missing, "missing file");

    let malformed = dir.path().join("malformed.ds");
    std::fs::write(&malformed, "3\n1 2 3\n4 five 6\n7 8 9\n").unwrap();
    bad(&["fit", "plane", "--cloud", s(&malformed)], &malformed, "malformed");

    let few = dir.path().join("few.xyz");
    std::fs::write(&few, "0 0 0\n1 0 0\n0 1 0\n0 0 1\n").unwrap();
    bad(&["fit", "cylinder", "--cloud", s(&few), "--json"], &few, "too few points");
    assert!(stderr(&mesometry(&["fit", "cone", "--cloud", s(&few)])).contains("need at least 6"));

    let collinear = dir.path().join("collinear.xyz");
    std::fs::write(&collinear, (0..10).map(|i| format!("{i} {} 1\n", 2 * i)).collect::<String>()).unwrap();
    bad(&["fit", "plane", "--cloud", s(&collinear), "--json"], &collinear, "degenerate");
    assert!(stderr(&mesometry(&["fit", "circle", "--cloud", s(&collinear)])).contains("degenerate"));

    // A bad unit label is a usage error (no file to name; exit 2).
    let o = mesometry(&["fit", "plane", "--cloud", s(&nist("Plane/pla8.ds")), "--cloud-units", "furlong"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}
