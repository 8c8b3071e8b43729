//! Speed and agreement of the least-squares element fits (`mesometry_core::fit`) against
//! a scipy peer on the same points (BENCHMARKS.md, "Element fits").
//!
//! Generates seeded, deterministic data sets — a sphere cap, a short partial-arc bore, a
//! long cylinder, a 0.4° cone wall, a plane, a circle and a line, each with Gaussian noise
//! of σ = 0.2 µm along the surface normal and put in a random rigid pose — writes them as
//! plain-text XYZ (shortest round-trip decimal, so a reader gets the same doubles) with
//! `truth.json` into the bench folder, reads them back, times every fit (median of
//! several runs after one warm-up) and prints a last line `FITS_BENCH {json}` with the
//! times and fitted parameters. `bench/fits_peer.py` then fits the same files with
//! `scipy.optimize.least_squares`; `bench/fits.sh` runs both and prints the table.
//!
//! Run: `MESOMETRY_BENCH_DIR=/tmp/mesometry-fits-bench cargo bench -p mesometry-core --bench fits`
//! (or `bench/fits.sh`). Generated data never goes into the repository.
use mesometry_core::fit::{fit_circle, fit_cone, fit_cylinder, fit_line, fit_plane, fit_sphere};
use mesometry_core::{Point3, Vector3};
use nalgebra::{Rotation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use std::f64::consts::{PI, TAU};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

/// Measurement noise (µm, 1σ along the surface normal): the scanner's, as in the
/// registration benchmark.
const NOISE: f64 = 0.2;

/// A standard normal deviate (Box–Muller; `rand_distr` is not a dependency).
fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = 1.0 - rng.random_range(0.0..1.0); // (0, 1]
    let v: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u.ln()).sqrt() * (TAU * v).cos()
}

/// A random rigid pose: uniform rotation, translation within ±1000 µm per axis.
fn random_pose(rng: &mut ChaCha8Rng) -> (Rotation3<f64>, Vector3) {
    let q = nalgebra::Quaternion::new(gauss(rng), gauss(rng), gauss(rng), gauss(rng));
    let r = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    let t = Vector3::new(
        rng.random_range(-1e3..1e3),
        rng.random_range(-1e3..1e3),
        rng.random_range(-1e3..1e3),
    );
    (r, t)
}

/// One data set: its points (in the posed frame) and the true element (posed).
struct DataSet {
    name: &'static str,
    points: Vec<Point3>,
    truth: Value,
}

/// Generates all data sets from one seed. Each element is built in its own frame (axis
/// or normal along z, through the origin), the noise added along the normal, then the
/// whole set is posed.
fn generate(seed: u64) -> Vec<DataSet> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    let v = |p: &Vector3| json!([p.x, p.y, p.z]);

    // Sphere cap: R 800, polar angle ≤ 40° (uniform in area), 10⁵ points.
    {
        let (r, n, cap) = (800.0, 100_000, 40f64.to_radians());
        let (rot, t) = random_pose(&mut rng);
        let pts = (0..n)
            .map(|_| {
                let cz = rng.random_range(cap.cos()..1.0);
                let phi = rng.random_range(0.0..TAU);
                let s = (1.0 - cz * cz).sqrt();
                let u = Vector3::new(s * phi.cos(), s * phi.sin(), cz);
                Point3::from(rot * (u * (r + NOISE * gauss(&mut rng))) + t)
            })
            .collect();
        out.push(DataSet {
            name: "sphere_cap",
            points: pts,
            truth: json!({"center": v(&t), "radius": r}),
        });
    }
    // Cylinders: the short partial-arc bore (R 100, H 161, two 150° arcs, 2·10⁴ points)
    // and a long full cylinder (R 150, L 3000, 10⁵ points).
    for (name, r, h, n, arcs) in [
        ("bore_short_arcs", 100.0, 161.0, 20_000, true),
        ("cylinder_long", 150.0, 3000.0, 100_000, false),
    ] {
        let (rot, t) = random_pose(&mut rng);
        let pts = (0..n)
            .map(|_| {
                let phi = if arcs {
                    // Arcs centred on 0° and 180°, ±75° each.
                    let a = rng.random_range(-75f64..75.0).to_radians();
                    if rng.random_range(0..2) == 0 {
                        a
                    } else {
                        a + PI
                    }
                } else {
                    rng.random_range(0.0..TAU)
                };
                let z = rng.random_range(0.0..h);
                let rr = r + NOISE * gauss(&mut rng);
                Point3::from(rot * Vector3::new(rr * phi.cos(), rr * phi.sin(), z) + t)
            })
            .collect();
        let axis = rot * Vector3::z();
        out.push(DataSet {
            name,
            points: pts,
            truth: json!({"point": v(&t), "direction": v(&axis), "radius": r}),
        });
    }
    // Cone wall: half-angle 0.4° (a drafted LIGA bore), radius 100 at z = 0, height 161,
    // full circle, 2·10⁴ points; noise along the wall normal.
    {
        let (psi, r0, h, n): (f64, f64, f64, usize) = (0.4f64.to_radians(), 100.0, 161.0, 20_000);
        let (rot, t) = random_pose(&mut rng);
        let pts = (0..n)
            .map(|_| {
                let phi = rng.random_range(0.0..TAU);
                let z = rng.random_range(0.0..h);
                let radial = Vector3::new(phi.cos(), phi.sin(), 0.0);
                let normal = radial * psi.cos() - Vector3::z() * psi.sin();
                let p = radial * (r0 + z * psi.tan()) + Vector3::z() * z + normal * (NOISE * gauss(&mut rng));
                Point3::from(rot * p + t)
            })
            .collect();
        let axis = rot * Vector3::z();
        out.push(DataSet {
            name: "cone_0.4deg",
            points: pts,
            truth: json!({"point": v(&t), "direction": v(&axis), "radius_at_point": r0, "half_angle": psi}),
        });
    }
    // Plane: 2000 × 2000 µm, 10⁵ points.
    {
        let (rot, t) = random_pose(&mut rng);
        let pts = (0..100_000)
            .map(|_| {
                let p = Vector3::new(
                    rng.random_range(-1e3..1e3),
                    rng.random_range(-1e3..1e3),
                    NOISE * gauss(&mut rng),
                );
                Point3::from(rot * p + t)
            })
            .collect();
        out.push(DataSet {
            name: "plane",
            points: pts,
            truth: json!({"point": v(&t), "normal": v(&(rot * Vector3::z()))}),
        });
    }
    // Circle: R 275 (the web ring), full turn, 10⁴ points; radial and out-of-plane noise.
    {
        let (rot, t) = random_pose(&mut rng);
        let r = 275.0;
        let pts = (0..10_000)
            .map(|_| {
                let phi = rng.random_range(0.0..TAU);
                let rr = r + NOISE * gauss(&mut rng);
                Point3::from(rot * Vector3::new(rr * phi.cos(), rr * phi.sin(), NOISE * gauss(&mut rng)) + t)
            })
            .collect();
        out.push(DataSet {
            name: "circle",
            points: pts,
            truth: json!({"center": v(&t), "normal": v(&(rot * Vector3::z())), "radius": r}),
        });
    }
    // Line: 3000 µm long, 10⁴ points, isotropic noise ⟂ the line.
    {
        let (rot, t) = random_pose(&mut rng);
        let pts = (0..10_000)
            .map(|_| {
                let p = Vector3::new(
                    NOISE * gauss(&mut rng),
                    NOISE * gauss(&mut rng),
                    rng.random_range(0.0..3e3),
                );
                Point3::from(rot * p + t)
            })
            .collect();
        out.push(DataSet {
            name: "line",
            points: pts,
            truth: json!({"point": v(&t), "direction": v(&(rot * Vector3::z()))}),
        });
    }
    out
}

/// Writes `x y z` lines with Rust's shortest round-trip formatting of `f64`.
fn write_xyz(path: &Path, points: &[Point3]) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    for p in points {
        writeln!(w, "{} {} {}", p.x, p.y, p.z)?;
    }
    w.flush()
}

/// Reads back an XYZ file (the points both sides fit).
fn read_xyz(path: &Path) -> Vec<Point3> {
    let text = std::fs::read_to_string(path).expect("read xyz");
    text.lines()
        .map(|l| {
            let c: Vec<f64> = l.split_whitespace().map(|s| s.parse().expect("number")).collect();
            Point3::new(c[0], c[1], c[2])
        })
        .collect()
}

/// Median wall time (s) of `f`: one warm-up, then enough runs for ≈ 1 s (at least 5,
/// at most 21, odd). Returns the median, all timed runs and the last result.
fn time_median<T>(mut f: impl FnMut() -> T) -> (f64, Vec<f64>, T) {
    let t0 = Instant::now();
    let mut last = f();
    let warm = t0.elapsed().as_secs_f64();
    let mut runs = ((1.0 / warm.max(1e-6)).ceil() as usize).clamp(5, 21);
    if runs % 2 == 0 {
        runs += 1;
    }
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t = Instant::now();
        last = std::hint::black_box(f());
        times.push(t.elapsed().as_secs_f64());
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    (sorted[runs / 2], times, last)
}

/// The 1-minute load average (Linux), `None` elsewhere.
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn sum_sq(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum()
}

fn main() {
    let dir = std::env::var("MESOMETRY_BENCH_DIR").unwrap_or_else(|_| "/tmp/mesometry-fits-bench".into());
    let dir = Path::new(&dir);
    std::fs::create_dir_all(dir).expect("create bench dir");
    let seed = std::env::var("MESOMETRY_BENCH_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_261_212);
    let sets = generate(seed);
    let mut truth = serde_json::Map::new();
    for s in &sets {
        write_xyz(&dir.join(format!("{}.xyz", s.name)), &s.points).expect("write xyz");
        truth.insert(s.name.into(), json!({"n": s.points.len(), "truth": s.truth}));
    }
    std::fs::write(
        dir.join("truth.json"),
        serde_json::to_string_pretty(&json!({"seed": seed, "noise_um": NOISE, "sets": truth})).unwrap(),
    )
    .expect("write truth.json");

    let v = |p: &Vector3| json!([p.x, p.y, p.z]);
    let load_before = load_average();
    let mut results = serde_json::Map::new();
    for s in &sets {
        let pts = read_xyz(&dir.join(format!("{}.xyz", s.name)));
        assert_eq!(pts, s.points, "the XYZ round trip must give the same doubles");
        let (median, times, fit) = match s.name {
            "sphere_cap" => {
                let (m, t, f) = time_median(|| fit_sphere(&pts).expect("sphere fit"));
                (
                    m,
                    t,
                    json!({"center": v(&f.center.coords), "radius": f.radius, "rms": f.rms,
                    "sum_sq": sum_sq(&f.residuals), "radius_sigma": f.radius_sigma}),
                )
            }
            "bore_short_arcs" | "cylinder_long" => {
                let (m, t, f) = time_median(|| fit_cylinder(&pts).expect("cylinder fit"));
                (
                    m,
                    t,
                    json!({"point": v(&f.point.coords), "direction": v(&f.direction), "radius": f.radius,
                    "rms": f.rms, "sum_sq": sum_sq(&f.residuals), "radius_sigma": f.radius_sigma,
                    "direction_sigma_rad": f.direction_sigma_rad}),
                )
            }
            "cone_0.4deg" => {
                let (m, t, f) = time_median(|| fit_cone(&pts).expect("cone fit"));
                (
                    m,
                    t,
                    json!({"point": v(&f.point.coords), "direction": v(&f.direction),
                    "radius_at_point": f.radius_at_point, "half_angle": f.half_angle, "rms": f.rms,
                    "sum_sq": sum_sq(&f.residuals), "radius_sigma": f.radius_sigma,
                    "half_angle_sigma": f.half_angle_sigma}),
                )
            }
            "plane" => {
                let (m, t, f) = time_median(|| fit_plane(&pts).expect("plane fit"));
                (
                    m,
                    t,
                    json!({"point": v(&f.point.coords), "normal": v(&f.normal), "rms": f.rms,
                    "sum_sq": sum_sq(&f.residuals)}),
                )
            }
            "circle" => {
                let (m, t, f) = time_median(|| fit_circle(&pts).expect("circle fit"));
                (
                    m,
                    t,
                    json!({"center": v(&f.center.coords), "normal": v(&f.normal), "radius": f.radius,
                    "rms": f.rms, "sum_sq": sum_sq(&f.residuals), "radius_sigma": f.radius_sigma}),
                )
            }
            "line" => {
                let (m, t, f) = time_median(|| fit_line(&pts).expect("line fit"));
                (
                    m,
                    t,
                    json!({"point": v(&f.point.coords), "direction": v(&f.direction), "rms": f.rms,
                    "sum_sq": sum_sq(&f.residuals)}),
                )
            }
            other => unreachable!("unknown data set {other}"),
        };
        println!(
            "{:<16} n {:>6}  median {:>9.3} ms over {:>2} runs",
            s.name,
            pts.len(),
            median * 1e3,
            times.len()
        );
        results.insert(
            s.name.into(),
            json!({"n": pts.len(), "median_s": median, "times_s": times, "fit": fit}),
        );
    }
    let out = json!({"seed": seed, "load_before": load_before, "load_after": load_average(), "results": results});
    std::fs::write(dir.join("ours.json"), serde_json::to_string_pretty(&out).unwrap()).expect("write ours.json");
    println!("FITS_BENCH {out}");
}
