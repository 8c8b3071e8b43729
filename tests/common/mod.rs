//! Helpers shared by the end-to-end tests: run the binary, read its truth files.
#![allow(dead_code)]
use mesometry_core::{Point3, Vector3};
use std::path::Path;
use std::process::{Command, Output};

/// Runs `mesometry` with `args`.
pub fn mesometry(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mesometry"))
        .args(args)
        .output()
        .expect("run mesometry")
}

/// Runs `mesometry`, asserts success, returns stdout parsed as JSON when `--json` was given.
pub fn mesometry_ok(args: &[&str]) -> serde_json::Value {
    let o = mesometry(args);
    assert!(
        o.status.success(),
        "mesometry {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap_or(serde_json::Value::Null)
}

/// Standard error as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A path as &str.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// The rigid model→scan transform of a truth file, as (R, t).
pub fn model_to_scan(truth: &serde_json::Value) -> (nalgebra::Matrix3<f64>, Vector3) {
    let m = &truth["model_to_scan"];
    let e = |r: usize, c: usize| m[r][c].as_f64().expect("4×4 matrix");
    let r = nalgebra::Matrix3::from_fn(e);
    (r, Vector3::new(e(0, 3), e(1, 3), e(2, 3)))
}

/// Scan point → model frame for a rigid (R, t).
pub fn scan_to_model(rt: &(nalgebra::Matrix3<f64>, Vector3), p: &Point3) -> Point3 {
    Point3::from(rt.0.transpose() * (p.coords - rt.1))
}

/// Least-squares sphere (algebraic fit refined by Gauss–Newton on the geometric
/// distance): centre and radius.
pub fn fit_sphere(points: &[Point3]) -> (Point3, f64) {
    // Algebraic: |p|² = 2c·p + (r² − |c|²), linear in (c, k).
    let mut ata = nalgebra::Matrix4::<f64>::zeros();
    let mut atb = nalgebra::Vector4::<f64>::zeros();
    let mean = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len() as f64;
    for p in points {
        let q = p.coords - mean;
        let row = nalgebra::Vector4::new(2.0 * q.x, 2.0 * q.y, 2.0 * q.z, 1.0);
        ata += row * row.transpose();
        atb += row * q.norm_squared();
    }
    let x = ata.lu().solve(&atb).expect("sphere fit");
    let mut c = Vector3::new(x[0], x[1], x[2]);
    let mut r = (x[3] + c.norm_squared()).sqrt();
    for _ in 0..20 {
        let mut jtj = nalgebra::Matrix4::<f64>::zeros();
        let mut jtr = nalgebra::Vector4::<f64>::zeros();
        for p in points {
            let d = p.coords - mean - c;
            let n = d.norm();
            let res = n - r;
            let j = nalgebra::Vector4::new(-d.x / n, -d.y / n, -d.z / n, -1.0);
            jtj += j * j.transpose();
            jtr += j * res;
        }
        let step = jtj.lu().solve(&(-jtr)).expect("Gauss–Newton step");
        c += Vector3::new(step[0], step[1], step[2]);
        r += step[3];
        if step.norm() < 1e-12 {
            break;
        }
    }
    (Point3::from(c + mean), r)
}

/// Uniformly random rotation (Shoemake's three-uniform construction of a unit quaternion).
pub fn random_rotation(r: &mut impl rand::Rng) -> nalgebra::UnitQuaternion<f64> {
    use std::f64::consts::TAU;
    let (u1, u2, u3): (f64, f64, f64) = (r.random(), r.random(), r.random());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        b * (TAU * u3).cos(),
        a * (TAU * u2).sin(),
        a * (TAU * u2).cos(),
        b * (TAU * u3).sin(),
    ))
}

/// A standard normal draw (Box–Muller).
pub fn gauss(r: &mut impl rand::Rng) -> f64 {
    let u1: f64 = 1.0 - r.random::<f64>();
    let u2: f64 = r.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}
