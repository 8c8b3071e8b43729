//! Throughput of the global NURBS point projection: 10⁶ random points onto a bicubic
//! 16 × 16 B-spline on all cores (rayon). Two surfaces — the wavy one of the tests (radii of
//! curvature down to ~15 µm) and a gentle one (radii ≳ 100 µm, like an involute flank or a
//! free-form LIGA sidewall) — and three point sets each: scan-like (within ±2 µm of the
//! surface, about one voxel, what a measured point cloud looks like), within ±5 % of the
//! surface size along the normal, and uniform in the control bounding box. Prints points
//! per second, the mean Newton iterations and local solves, and the single-thread rate of
//! the surface evaluator (point and second derivatives).
//!
//! Run: `cargo bench -p mesometry-core --bench nurbs_projection`
use mesometry_core::query::NurbsProjectionOptions;
use mesometry_core::{NurbsSurface, Point3, Surface, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::f64::consts::TAU;
use std::time::Instant;

/// A bicubic over 1000 × 1000 µm, 16 × 16 control points (13 × 13 knot spans) on the
/// height field `z(x, y)`.
fn surface(z: impl Fn(f64, f64) -> f64) -> NurbsSurface {
    let n = 16;
    let mut k = vec![0.0; 4];
    k.extend((1..13).map(|i| i as f64 / 13.0));
    k.extend(vec![1.0; 4]);
    let mut cps = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let (x, y) = (1000.0 * i as f64 / 15.0, 1000.0 * j as f64 / 15.0);
            cps.push(Point3::new(x, y, z(x, y)));
        }
    }
    NurbsSurface::try_new(3, 3, k.clone(), k, n, n, cps, None).expect("valid surface")
}

/// The wavy bicubic of the tests: waves of 60 and 25 µm amplitude.
fn wavy() -> NurbsSurface {
    surface(|x, y| 60.0 * (TAU * x / 400.0).sin() * (TAU * y / 550.0).cos() + 25.0 * (TAU * (x + 0.6 * y) / 300.0).sin())
}

/// A gentle bicubic: waves of 50 and 20 µm amplitude and longer wavelengths (least
/// radius of curvature ≈ 150 µm).
fn gentle() -> NurbsSurface {
    surface(|x, y| 50.0 * (TAU * x / 700.0).sin() * (TAU * y / 900.0).cos() + 20.0 * (TAU * (x + 0.6 * y) / 600.0).sin())
}

/// Least radius of curvature, from the principal curvatures on a dense parameter grid.
fn min_curvature_radius(s: &NurbsSurface) -> f64 {
    let mut kmax: f64 = 0.0;
    let g = 400;
    for a in 0..=g {
        for b in 0..=g {
            let d = s.eval(a as f64 / g as f64, b as f64 / g as f64);
            let n = d.normal().expect("regular surface");
            let (e, f, gg) = (d.du.norm_squared(), d.du.dot(&d.dv), d.dv.norm_squared());
            let (l, m, nn) = (n.dot(&d.duu), n.dot(&d.duv), n.dot(&d.dvv));
            let det = e * gg - f * f;
            let (h, k) = ((e * nn - 2.0 * f * m + gg * l) / (2.0 * det), (l * nn - m * m) / det);
            let disc = (h * h - k).max(0.0).sqrt();
            kmax = kmax.max(h.abs() + disc);
        }
    }
    1.0 / kmax
}

/// CPU time (user + system) of this process so far, from /proc/self/stat (Linux; clock
/// ticks of 10 ms), `None` elsewhere.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// The 1-minute load average (Linux), `None` elsewhere.
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

fn run(name: &str, s: &NurbsSurface, pts: &[Point3]) {
    // Optional filter: `cargo bench … -- scan` runs the cases whose name contains "scan".
    if let Some(f) = std::env::args().skip(1).find(|a| !a.starts_with('-')) {
        if !name.contains(&f) {
            return;
        }
    }
    let opts = NurbsProjectionOptions::default();
    let (mut best, mut best_cpu) = (f64::INFINITY, f64::INFINITY);
    let mut stats = (0usize, 0usize, 0usize);
    let load0 = load_average();
    for _ in 0..5 {
        let (t, c0) = (Instant::now(), cpu_seconds());
        let res: Vec<(f64, usize, usize)> = pts
            .par_iter()
            .map(|p| {
                let r = s.project_with(p, &opts);
                (r.projection.signed_distance, r.iterations, r.local_solves)
            })
            .collect();
        best = best.min(t.elapsed().as_secs_f64());
        if let (Some(a), Some(b)) = (c0, cpu_seconds()) {
            best_cpu = best_cpu.min(b - a);
        }
        stats = res.iter().fold((0, 0, 0), |a, r| (a.0 + r.1, a.1 + r.2, a.2 + usize::from(r.0.is_finite())));
    }
    let n = pts.len() as f64;
    let threads = rayon::current_num_threads() as f64;
    let fmt = |x: Option<f64>| x.map_or("?".to_string(), |x| format!("{x:.2}"));
    println!(
        "  {name:<26} {:>5.2} M points/s ({:.3} s wall, best of 5) | CPU-time basis {:>5.2} M points/s ({:.3} CPU-s / {threads} threads) | iterations {:.2}, local solves {:.2}, finite {}/{} | load {} → {}",
        n / best / 1e6,
        best,
        if best_cpu.is_finite() { n / (best_cpu / threads) / 1e6 } else { f64::NAN },
        best_cpu,
        stats.0 as f64 / n,
        stats.1 as f64 / n,
        stats.2,
        pts.len(),
        fmt(load0),
        fmt(load_average()),
    );
}

/// Points within ±`band` µm of the surface along its normal.
fn near(s: &NurbsSurface, n: usize, band: f64, rng: &mut ChaCha8Rng) -> Vec<Point3> {
    (0..n)
        .map(|_| {
            let d = s.eval(rng.random_range(0.0..1.0), rng.random_range(0.0..1.0));
            d.point + d.normal().expect("regular surface") * (band * rng.random_range(-1.0..1.0))
        })
        .collect()
}

fn bench_surface(label: &str, s: &NurbsSurface, n: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    println!(
        "{label}: bicubic 16 × 16 B-spline, size {:.0} µm, least radius of curvature {:.1} µm, {} rayon threads",
        s.size(),
        min_curvature_radius(s),
        rayon::current_num_threads()
    );
    let scan = near(s, n, 2.0, &mut rng);
    let band = near(s, n, 0.05 * s.size(), &mut rng);
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for c in &s.control_points {
        lo = lo.inf(&c.coords);
        hi = hi.sup(&c.coords);
    }
    let boxed: Vec<Point3> =
        (0..n).map(|_| Point3::from(Vector3::from_fn(|k, _| rng.random_range(lo[k]..hi[k])))).collect();
    run("scan-like (±2 µm)", s, &scan);
    run(&format!("near (±5 % = ±{:.0} µm)", 0.05 * s.size()), s, &band);
    run("uniform in bounding box", s, &boxed);
}

fn main() {
    // MESOMETRY_BENCH_POINTS overrides the 10⁶ points (quick runs, profilers).
    let n = std::env::var("MESOMETRY_BENCH_POINTS").ok().and_then(|s| s.parse().ok()).unwrap_or(1_000_000);
    let w = wavy();
    // Evaluator rate, one thread: S with first and second derivatives.
    let uv: Vec<[f64; 2]> = {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        (0..n).map(|_| [rng.random_range(0.0..1.0), rng.random_range(0.0..1.0)]).collect()
    };
    let t = Instant::now();
    let acc = uv.iter().fold(0.0, |a, &[u, v]| a + w.eval(u, v).duv.x);
    let dt = t.elapsed().as_secs_f64();
    println!("evaluator (1 thread): {:.1} M evaluations/s with second derivatives (checksum {acc:.3e})", n as f64 / dt / 1e6);
    bench_surface("wavy", &w, n);
    bench_surface("gentle", &gentle(), n);
}
