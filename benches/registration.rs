//! Registration benchmark (BENCHMARKS.md, "Registration"): the paper's case — ≈ 670 000
//! points sampled on the nominal LIGA gear (≈ 1850 exact faces) with σ = 0.2 µm noise along
//! the normal, moved by a known 5° / 20 µm perturbation, registered back onto the exact
//! surfaces from the identity; then the signed deviation of every registered point.
//!
//! Timed (best of `MESOMETRY_BENCH_RUNS`, default 5, on a rayon pool of
//! `MESOMETRY_BENCH_THREADS`, default 2): `ModelIndex::new`, `register` (default options)
//! and `point_deviations`. Accuracy: the largest displacement of the part caused by the
//! registration error, `|ω|·332 µm + |δt|` (ω, δt the left error `T_est·T_true⁻¹`, 332 µm
//! the addendum radius), and the exact maximum of `|T_est·p − T_true·p|` over the cloud.
//!
//! For the Open3D peer (bench/registration_peer.py) it writes into `MESOMETRY_BENCH_DIR`
//! (default /tmp/mesometry-reg-bench): `cloud.ply` (the perturbed cloud, float64),
//! `registered.ply` (our registered cloud with our signed deviations and a 0/1 `planar`
//! flag of the face of each point), `gear_mesh.ply` (the
//! tessellation), `dense.ply` (≈ 2.6 M exact samples with normals) and `truth.json`.
//! The last line of stdout is a machine-readable summary starting `REGISTRATION_BENCH `.
//!
//! Run: `cargo bench --bench registration` (or `bench/registration.sh` for the whole
//! comparison). `MESOMETRY_BENCH_POINTS` changes the cloud size, `MESOMETRY_BENCH_NOISE`
//! the noise (µm; 0 shows the model error alone), `MESOMETRY_BENCH_SEED` the perturbation.
use mesometry_cad::liga_gear;
use mesometry_core::deviation::point_deviations;
use mesometry_core::index::ModelIndex;
use mesometry_core::register::{register, RegisterOptions, Registration};
use mesometry_core::sample::{sample_surface, SampleOptions};
use mesometry_core::{Model, Point3, SurfaceGeometry, Vector3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The lever arm of the accuracy metric: the gear's addendum radius (µm).
const LEVER_UM: f64 = 332.0;
/// Perturbation of the start.
const PERTURB_DEG: f64 = 5.0;
const PERTURB_UM: f64 = 20.0;
/// Points of the dense sampling the ICP peer registers against (PEERS.md).
const DENSE_POINTS: f64 = 2.6e6;

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

fn unit_vector(rng: &mut ChaCha8Rng) -> Vector3 {
    loop {
        let v = Vector3::new(gauss(rng), gauss(rng), gauss(rng));
        if v.norm() > 1e-3 {
            return v.normalize();
        }
    }
}

/// Error of `est` against `truth` as the left perturbation `est·truth⁻¹`: rotation vector
/// (rad) and translation (µm) in the model frame.
fn left_error(est: &Isometry3<f64>, truth: &Isometry3<f64>) -> (Vector3, Vector3) {
    let d = est * truth.inverse();
    (d.rotation.scaled_axis(), d.translation.vector)
}

fn matrix_rows(t: &Isometry3<f64>) -> Vec<Vec<f64>> {
    let m = t.to_homogeneous();
    (0..4).map(|r| (0..4).map(|c| m[(r, c)]).collect()).collect()
}

/// Process CPU time (user + system, s) from /proc/self/stat, 10 ms resolution; `None` off
/// Linux. A check against time-slicing by other jobs on a shared machine.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Best wall time of `runs` calls, the mean CPU time per call, and the last result.
fn best_of<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    let cpu0 = cpu_seconds();
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(r);
    }
    let cpu = match (cpu0, cpu_seconds()) {
        (Some(a), Some(b)) => (b - a) / runs.max(1) as f64,
        _ => f64::NAN,
    };
    (best, cpu, out.expect("at least one run"))
}

/// Binary little-endian PLY of points (float64) with optional normals and float64 scalars,
/// written directly so the peer reads exactly these numbers.
fn write_points_ply(path: &Path, pts: &[Point3], normals: Option<&[Vector3]>, scalars: &[(&str, &[f64])]) -> std::io::Result<()> {
    let mut w = BufWriter::with_capacity(1 << 20, File::create(path)?);
    write!(w, "ply\nformat binary_little_endian 1.0\nelement vertex {}\n", pts.len())?;
    writeln!(w, "property double x\nproperty double y\nproperty double z")?;
    if normals.is_some() {
        writeln!(w, "property double nx\nproperty double ny\nproperty double nz")?;
    }
    for (name, _) in scalars {
        writeln!(w, "property double {name}")?;
    }
    writeln!(w, "end_header")?;
    for (i, p) in pts.iter().enumerate() {
        for c in p.iter() {
            w.write_all(&c.to_le_bytes())?;
        }
        if let Some(ns) = normals {
            for c in ns[i].iter() {
                w.write_all(&c.to_le_bytes())?;
            }
        }
        for (_, v) in scalars {
            w.write_all(&v[i].to_le_bytes())?;
        }
    }
    w.flush()
}

/// Binary little-endian PLY triangle mesh: float64 vertices, int32 indices.
fn write_mesh_ply(path: &Path, model: &Model) -> std::io::Result<()> {
    let mesh = &model.mesh;
    let mut w = BufWriter::with_capacity(1 << 20, File::create(path)?);
    write!(
        w,
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\n\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.vertices.len(),
        mesh.triangles.len()
    )?;
    for v in &mesh.vertices {
        for c in v.iter() {
            w.write_all(&c.to_le_bytes())?;
        }
    }
    for t in &mesh.triangles {
        w.write_all(&[3u8])?;
        for &i in t {
            w.write_all(&(i as i32).to_le_bytes())?;
        }
    }
    w.flush()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // `cargo bench` passes `--bench`; nothing to parse.
    let threads: usize = env_or("MESOMETRY_BENCH_THREADS", 2);
    let runs: usize = env_or("MESOMETRY_BENCH_RUNS", 5);
    let n_target: f64 = env_or("MESOMETRY_BENCH_POINTS", 670_000.0);
    let seed: u64 = env_or("MESOMETRY_BENCH_SEED", 4);
    // Normal noise of the simulated scan (µm); 0 isolates the model error of each method.
    let noise_um: f64 = env_or("MESOMETRY_BENCH_NOISE", 0.2);
    let dir = PathBuf::from(std::env::var("MESOMETRY_BENCH_DIR").unwrap_or_else(|_| "/tmp/mesometry-reg-bench".into()));
    std::fs::create_dir_all(&dir)?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;

    let model = liga_gear(&Default::default())?;
    let area = model.mesh.area();
    let closed = model.mesh.check_closed();
    eprintln!(
        "gear: {} faces, {} triangles, {} vertices, area {:.0} µm², closed: {:?}",
        model.faces.len(),
        model.mesh.triangles.len(),
        model.mesh.vertices.len(),
        area,
        closed
    );

    // The simulated scan: exact samples, noise along the normal, then moved off the model
    // by the inverse of the truth (so T_true maps the cloud onto the model).
    let spacing = (area / n_target).sqrt();
    let samples = pool.install(|| sample_surface(&model, &SampleOptions { spacing, face_ids: false }))?;
    let normals = samples.normals.clone().ok_or("sampling gave no normals")?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise: Vec<f64> = (0..normals.len()).map(|_| noise_um * gauss(&mut rng)).collect();
    let noisy: Vec<Point3> = samples.points.iter().zip(&normals).zip(&noise).map(|((p, n), e)| p + n * *e).collect();
    let truth = Isometry3::from_parts(
        Translation3::from(unit_vector(&mut rng) * PERTURB_UM),
        UnitQuaternion::from_scaled_axis(unit_vector(&mut rng) * PERTURB_DEG.to_radians()),
    );
    let cloud: Vec<Point3> = noisy.iter().map(|p| truth.inverse_transform_point(p)).collect();
    let start_disp = cloud.iter().map(|p| (truth * p - p).norm()).fold(0.0f64, f64::max);
    eprintln!(
        "cloud: {} points (spacing {spacing:.3} µm), σ = {noise_um} µm; start: {PERTURB_DEG}° about {:?}, {PERTURB_UM} µm; \
         largest start displacement {start_disp:.1} µm",
        cloud.len(),
        truth.rotation.axis().map(|a| [a.x, a.y, a.z]),
    );

    let (t_index, cpu_index, index) = best_of(runs, || pool.install(|| ModelIndex::new(&model)));
    let index = index?;
    let opts = RegisterOptions::default();
    let (t_reg, cpu_reg, reg) = best_of(runs, || pool.install(|| register(&cloud, &index, &Isometry3::identity(), &opts)));
    let reg: Registration = reg?;
    let registered: Vec<Point3> = cloud.iter().map(|p| reg.transform * p).collect();
    let (t_dev, cpu_dev, dev) = best_of(runs, || pool.install(|| point_deviations(&registered, &index, f64::INFINITY)));

    let (w, dt) = left_error(&reg.transform, &truth);
    let accuracy = w.norm() * LEVER_UM + dt.norm();
    let exact_disp = cloud.iter().map(|p| (reg.transform * p - truth * p).norm()).fold(0.0f64, f64::max);
    let deviations: Vec<f64> = dev.iter().map(|c| c.map_or(f64::NAN, |c| c.signed_distance)).collect();
    let unassigned = deviations.iter().filter(|d| !d.is_finite()).count();
    let dev_rms = (deviations.iter().filter(|d| d.is_finite()).map(|d| d * d).sum::<f64>() / (deviations.len() - unassigned).max(1) as f64).sqrt();
    // The noise added along the normal is each point's true deviation; with the exact pose
    // ours should reproduce it up to the registration error (≤ accuracy) — except where
    // the noise carries a point nearer another face, near edges.
    let truth_err: Vec<f64> = deviations.iter().zip(&noise).map(|(d, e)| (d - e).abs()).collect();
    let truth_err_max = truth_err.iter().cloned().filter(|e| e.is_finite()).fold(0.0f64, f64::max);
    let truth_err_over = truth_err.iter().filter(|e| !(**e <= 0.01)).count();

    println!("registration benchmark: {} points, {} faces, {threads} threads, best of {runs}", cloud.len(), model.faces.len());
    println!("  model index build   {:8.4} s  (CPU {cpu_index:.3} s per run)", t_index);
    println!(
        "  fine registration   {:8.4} s  (CPU {cpu_reg:.3} s per run; {} iterations, converged {}, {} inliers, rms {:.4} µm, σ₀ {:.4} µm)",
        t_reg, reg.iterations, reg.converged, reg.inliers, reg.rms, reg.sigma0
    );
    println!(
        "  signed deviations   {:8.4} s  (CPU {cpu_dev:.3} s per run; rms {dev_rms:.4} µm, {unassigned} unassigned; vs injected noise: max |Δ| {truth_err_max:.3e} µm, {truth_err_over} points > 0.01 µm)",
        t_dev
    );
    println!(
        "  accuracy: |ω|·{LEVER_UM} + |δt| = {accuracy:.3e} µm (|ω| = {:.3e} µrad, |δt| = {:.3e} µm); exact max displacement {exact_disp:.3e} µm",
        w.norm() * 1e6,
        dt.norm()
    );
    println!(
        "  reported uncertainty: rotation {:?} µrad, translation {:?} µm",
        reg.rotation_sigma_urad, reg.translation_sigma_um
    );
    println!(
        "  targets: registration ≤ 0.5 s {}; deviation ≤ 0.15 s {}",
        if t_reg <= 0.5 { "met" } else { "NOT met" },
        if t_dev <= 0.15 { "met" } else { "NOT met" }
    );

    // Files for the peer.
    let t = Instant::now();
    // Per point: whether its face is a plane — there the tessellation is the exact surface,
    // so a peer's distance to it must agree with ours to rounding.
    let planar: Vec<f64> = dev
        .iter()
        .map(|c| c.map_or(0.0, |c| f64::from(u8::from(matches!(model.faces[c.face as usize].surface, SurfaceGeometry::Plane(_))))))
        .collect();
    write_points_ply(&dir.join("cloud.ply"), &cloud, None, &[])?;
    write_points_ply(&dir.join("registered.ply"), &registered, None, &[("deviation", &deviations), ("planar", &planar)])?;
    write_mesh_ply(&dir.join("gear_mesh.ply"), &model)?;
    let dense_path = dir.join("dense.ply");
    let dense_spacing = (area / DENSE_POINTS).sqrt();
    let dense = sample_surface(&model, &SampleOptions { spacing: dense_spacing, face_ids: false })?;
    write_points_ply(&dense_path, &dense.points, dense.normals.as_deref(), &[])?;
    let summary = serde_json::json!({
        "points": cloud.len(),
        "faces": model.faces.len(),
        "triangles": model.mesh.triangles.len(),
        "threads": threads,
        "runs": runs,
        "noise_um": noise_um,
        "perturbation": {"deg": PERTURB_DEG, "um": PERTURB_UM, "seed": seed, "largest_start_displacement_um": start_disp},
        "lever_um": LEVER_UM,
        "truth_cloud_to_model": matrix_rows(&truth),
        "dense_points": dense.len(),
        "ours": {
            "index_s": t_index,
            "register_s": t_reg,
            "deviation_s": t_dev,
            "cpu_per_run_s": {"index": cpu_index, "register": cpu_reg, "deviation": cpu_dev},
            "iterations": reg.iterations,
            "converged": reg.converged,
            "inliers": reg.inliers,
            "rms_um": reg.rms,
            "sigma0_um": reg.sigma0,
            "rotation_error_urad": w.norm() * 1e6,
            "translation_error_um": dt.norm(),
            "accuracy_um": accuracy,
            "exact_max_displacement_um": exact_disp,
            "deviation_rms_um": dev_rms,
            "unassigned": unassigned,
            "deviation_vs_injected_max_um": truth_err_max,
            "deviation_vs_injected_over_0.01um": truth_err_over,
            "transform_cloud_to_model": matrix_rows(&reg.transform),
            "uncertainty": {"rotation_urad": reg.rotation_sigma_urad, "translation_um": reg.translation_sigma_um},
        },
    });
    std::fs::write(dir.join("truth.json"), serde_json::to_string_pretty(&summary)?)?;
    eprintln!("wrote peer files to {} ({:.1} s; dense sampling {} points)", dir.display(), t.elapsed().as_secs_f64(), dense.len());
    println!("REGISTRATION_BENCH {}", serde_json::to_string(&summary["ours"])?);
    Ok(())
}
