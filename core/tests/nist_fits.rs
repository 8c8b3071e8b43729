//! The least-squares fits against NIST's certified L2 reference fits (Algorithm Testing
//! System data, see `data/nist-l2/README.md`): all 37 pairs, as given and after a
//! seeded random rigid motion of the data (reference moved the same way).
//!
//! Acceptance (README, ISO 10360-6 style, coordinates read as mm): location and size
//! within 1e-4 (0.1 µm), orientation within 1e-7 rad (0.1 µrad). Cylinders and cones are
//! compared at the axis points nearest the data centroid; direction sign is ignored
//! (but a cone's direction must point towards increasing radius, as NIST's does); cone
//! size is the apex-angle difference (radians, 1e-7) and the orthogonal distance from
//! the compared axis point to the surface (1e-4).
use mesometry_core::fit::{fit_circle, fit_cone, fit_cylinder, fit_line, fit_plane, fit_sphere};
use mesometry_core::{Point3, Vector3};
use nalgebra::{Rotation3, Unit, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Length limit (data units = mm): 0.1 µm.
const LEN_TOL: f64 = 1e-4;
/// Angle limit: 0.1 µrad.
const ANG_TOL: f64 = 1e-7;

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/nist-l2")
}

fn read_ds(path: &Path) -> Vec<Point3> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let n: usize = lines.next().expect("count line").trim().parse().expect("count");
    let pts: Vec<Point3> = lines
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().expect("number")).collect();
            assert_eq!(v.len(), 3, "{}: bad line {l:?}", path.display());
            Point3::new(v[0], v[1], v[2])
        })
        .collect();
    assert_eq!(pts.len(), n, "{}: point count", path.display());
    pts
}

fn read_fit(path: &Path) -> Vec<f64> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.trim().parse().expect("number"))
        .collect()
}

/// Angle between two lines (sign ignored).
fn line_angle(a: &Vector3, b: &Vector3) -> f64 {
    let (a, b) = (a.normalize(), b.normalize());
    a.cross(&b).norm().atan2(a.dot(&b).abs())
}

/// A reference element as read from a `.fit` file.
#[derive(Clone)]
struct Reference {
    point: Point3,
    dir: Vector3,
    size: f64,
    extra: f64,
}

impl Reference {
    fn moved(&self, m: &Motion) -> Reference {
        Reference { point: m.point(&self.point), dir: m.rot * self.dir, ..self.clone() }
    }
}

struct Motion {
    rot: Rotation3<f64>,
    t: Vector3,
}

impl Motion {
    fn point(&self, p: &Point3) -> Point3 {
        self.rot * p + self.t
    }
}

fn random_motion(rng: &mut ChaCha8Rng) -> Motion {
    let axis = Unit::new_normalize(Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    ));
    let q = UnitQuaternion::from_axis_angle(&axis, rng.random_range(0.0..std::f64::consts::TAU));
    let t =
        Vector3::new(rng.random_range(-500.0..500.0), rng.random_range(-500.0..500.0), rng.random_range(-500.0..500.0));
    Motion { rot: q.to_rotation_matrix(), t }
}

fn centroid(p: &[Point3]) -> Point3 {
    Point3::from(p.iter().fold(Vector3::zeros(), |a, q| a + q.coords) / p.len() as f64)
}

/// Axis point nearest `c`.
fn axis_foot(p: &Point3, d: &Vector3, c: &Point3) -> Point3 {
    let d = d.normalize();
    p + d * (c - p).dot(&d)
}

/// Errors (location, orientation rad, size) of a fit against its reference.
fn compare(kind: &str, pts: &[Point3], r: &Reference) -> (f64, f64, f64, f64) {
    let c = centroid(pts);
    match kind {
        "Plane" => {
            let f = fit_plane(pts).unwrap();
            ((f.point - r.point).norm(), line_angle(&f.normal, &r.dir), 0.0, 0.0)
        }
        "Line3d" | "Line2d" => {
            let f = fit_line(pts).unwrap();
            ((f.point - r.point).norm(), line_angle(&f.direction, &r.dir), 0.0, 0.0)
        }
        "Circle3d" => {
            let f = fit_circle(pts).unwrap();
            ((f.center - r.point).norm(), line_angle(&f.normal, &r.dir), (2.0 * f.radius - r.size).abs(), 0.0)
        }
        "Sphere" => {
            let f = fit_sphere(pts).unwrap();
            ((f.center - r.point).norm(), 0.0, (2.0 * f.radius - r.size).abs(), 0.0)
        }
        "Cylinder" => {
            let f = fit_cylinder(pts).unwrap();
            let rp = axis_foot(&r.point, &r.dir, &c);
            ((f.point - rp).norm(), line_angle(&f.direction, &r.dir), (2.0 * f.radius - r.size).abs(), 0.0)
        }
        "Cone" => {
            let f = fit_cone(pts).unwrap();
            let d = r.dir.normalize();
            let rp = axis_foot(&r.point, &d, &c);
            // Moving the axis point by t towards increasing radius moves its orthogonal
            // distance to the surface by t·sin(half-angle).
            let half = (r.extra / 2.0).to_radians();
            let dist_ref = r.size + (rp - r.point).dot(&d) * half.sin();
            assert!(f.direction.dot(&d) > 0.0, "cone direction must point towards increasing radius");
            let apex = 2.0 * f.half_angle - r.extra.to_radians();
            ((f.point - rp).norm(), line_angle(&f.direction, &d), apex.abs(), (f.distance_to_surface - dist_ref).abs())
        }
        _ => unreachable!("{kind}"),
    }
}

fn reference(kind: &str, v: &[f64]) -> Reference {
    let p = Point3::new(v[0], v[1], v[2]);
    match kind {
        "Sphere" => Reference { point: p, dir: Vector3::z(), size: v[3], extra: 0.0 },
        "Plane" | "Line3d" | "Line2d" => {
            Reference { point: p, dir: Vector3::new(v[3], v[4], v[5]), size: 0.0, extra: 0.0 }
        }
        "Circle3d" | "Cylinder" => Reference { point: p, dir: Vector3::new(v[3], v[4], v[5]), size: v[6], extra: 0.0 },
        "Cone" => Reference { point: p, dir: Vector3::new(v[3], v[4], v[5]), size: v[6], extra: v[7] },
        _ => unreachable!(),
    }
}

#[test]
fn nist_l2_reference_pairs() {
    let mut rng = ChaCha8Rng::seed_from_u64(20261212);
    // kind → (worst location, worst angle, worst size, worst cone distance) per pass.
    let mut worst: BTreeMap<(String, &str), [f64; 4]> = BTreeMap::new();
    let mut count = 0;
    let mut failures = Vec::new();
    for kind in ["Plane", "Line3d", "Line2d", "Circle3d", "Sphere", "Cylinder", "Cone"] {
        let dir = data_dir().join(kind);
        let mut names: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "ds"))
            .collect();
        names.sort();
        for ds in names {
            let pts = read_ds(&ds);
            let rf = reference(kind, &read_fit(&ds.with_extension("fit")));
            let m = random_motion(&mut rng);
            let moved: Vec<Point3> = pts.iter().map(|p| m.point(p)).collect();
            for (pass, p, r) in [("plain", &pts, rf.clone()), ("moved", &moved, rf.moved(&m))] {
                let e = compare(kind, p, &r);
                let name = ds.file_stem().unwrap().to_string_lossy().to_string();
                if !(e.0 <= LEN_TOL
                    && e.1 <= ANG_TOL
                    && e.2 <= if kind == "Cone" { ANG_TOL } else { LEN_TOL }
                    && e.3 <= LEN_TOL)
                {
                    failures.push(format!(
                        "{kind} {name} ({pass}): location {:.2e}, angle {:.2e}, size {:.2e}, dist {:.2e}",
                        e.0, e.1, e.2, e.3
                    ));
                }
                let w = worst.entry((kind.to_string(), pass)).or_insert([0.0; 4]);
                for (k, x) in [e.0, e.1, e.2, e.3].into_iter().enumerate() {
                    w[k] = w[k].max(x);
                }
            }
            count += 1;
        }
    }
    println!("NIST L2 worst errors (data units, rad; cone size = apex angle rad, dist = distance to surface):");
    for ((kind, pass), w) in &worst {
        println!(
            "  {kind:9} {pass}: location {:.2e}  orientation {:.2e}  size {:.2e}  dist {:.2e}",
            w[0], w[1], w[2], w[3]
        );
    }
    assert_eq!(count, 37, "all 37 NIST pairs must be present");
    assert!(failures.is_empty(), "outside the acceptance limits:\n{}", failures.join("\n"));
}
