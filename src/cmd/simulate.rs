//! `mesometry simulate`: the virtual DVI instrument — render a model in a pose into a
//! stack of block-face sections, with the truth every later measurement is checked against.
use super::part::build_or_load_in;
use crate::error::CliError;
use crate::output::{print_json, Context};
use clap::{Args, ValueEnum};
use mesometry_core::simulate::{
    place_particles, place_voids, random_pose, BadPixelSpec, ShiftSpec, SimulateOptions, Simulator, StriationSpec,
};
use mesometry_formats::volume::{format_from_path, StackFormat, StackWriter};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

/// Pose of the part in the scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Pose {
    /// Model frame = scan frame, shifted so the part sits inside the stack with a margin.
    Identity,
    /// A uniformly random rotation (any orientation), from `--seed`.
    Random,
}

/// Arguments of `mesometry simulate`.
#[derive(Debug, Args)]
#[command(after_help = "Examples:\n  \
    mesometry simulate --part liga-gear --out gear-stack --truth truth.json\n  \
    mesometry simulate --part ball --pose random --seed 7 --voids 3 --out ball.nrrd --truth ball-truth.json\n  \
    mesometry simulate --part liga-gear --param bore_radius=101 --bad-pixel --shift --out s.tif --truth t.json")]
pub struct SimulateArgs {
    /// liga-gear, ball, spring, or a model file (.json).
    #[arg(long)]
    pub part: String,
    /// Override a built-in part's parameter, KEY=VALUE (see `mesometry model --help`).
    #[arg(long = "param", value_name = "KEY=VALUE")]
    pub params: Vec<String>,
    /// Length unit of a mesh model file (STL, OBJ; default mm; glTF m). A model JSON and
    /// the built-in parts are in µm by definition: only `um` is accepted for them.
    #[arg(long, value_name = "UNIT")]
    pub model_units: Option<String>,
    /// Output stack: a folder of TIFF sections (created), a multi-page `.tif`, or `.nrrd`.
    #[arg(long)]
    pub out: PathBuf,
    /// Where to write the truth (pose, voxel size, voids, particles, as-built parameters).
    #[arg(long)]
    pub truth: PathBuf,
    /// In-plane pixel size (µm); the paper's 1.77 µm/pixel.
    #[arg(long, default_value_t = 1.77)]
    pub pixel: f64,
    /// Section thickness (µm); the paper cut 0.55 µm sections.
    #[arg(long, default_value_t = 0.55)]
    pub slice: f64,
    /// Camera noise, standard deviation in gray levels.
    #[arg(long, default_value_t = 3.0)]
    pub noise: f64,
    /// Optical blur, Gaussian σ in pixels.
    #[arg(long, default_value_t = 0.6)]
    pub blur: f64,
    /// Pose of the part.
    #[arg(long, value_enum, default_value_t = Pose::Identity)]
    pub pose: Pose,
    /// Seed of every random choice (pose, voids, particles, artefacts, noise).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of interior voids (spheres of 4–10 µm radius, fully inside the part).
    #[arg(long, default_value_t = 0)]
    pub voids: usize,
    /// Number of suspended particles (bright spheres of 2–5 µm radius in the embedding).
    #[arg(long, default_value_t = 0)]
    pub particles: usize,
    /// A pixel stuck at full scale in every section.
    #[arg(long)]
    pub bad_pixel: bool,
    /// An interrupted run: every section from the middle on displaced in x–y.
    #[arg(long)]
    pub shift: bool,
    /// Knife striations on the cut face.
    #[arg(long)]
    pub striations: bool,
    /// Least section size NX,NY in pixels: image the part in a full camera frame (the
    /// paper's CCD: 2029,2044), centred in x–y.
    #[arg(long, value_name = "NX,NY")]
    pub frame: Option<String>,
    /// Least number of sections; the part is centred in z.
    #[arg(long, value_name = "N")]
    pub sections: Option<usize>,
    /// The instrument's scale error SX,SY,SZ along the scan axes (default 1,1,1): true
    /// positions x appear at SX·x etc., so the part looks stretched — what `calibrate`
    /// measures on a ball. Each factor within 0.5–2.
    #[arg(long, value_name = "SX,SY,SZ")]
    pub scale_error: Option<String>,
    /// Print the truth as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

fn parse_frame(s: &str) -> Result<[usize; 2], CliError> {
    let v: Vec<Option<usize>> = s.split(',').map(|t| t.trim().parse().ok()).collect();
    match v.as_slice() {
        [Some(nx), Some(ny)] if *nx > 0 && *ny > 0 => Ok([*nx, *ny]),
        _ => Err(CliError::Usage(format!("--frame {s}: expected two positive pixel counts NX,NY"))),
    }
}

/// Parses `--scale-error SX,SY,SZ`: three finite factors within 0.5–2.
fn parse_scale_error(s: &str) -> Result<[f64; 3], CliError> {
    let v: Vec<Option<f64>> = s.split(',').map(|t| t.trim().parse().ok()).collect();
    match v.as_slice() {
        [Some(x), Some(y), Some(z)] if [x, y, z].iter().all(|f| f.is_finite() && (0.5..=2.0).contains(*f)) => {
            Ok([*x, *y, *z])
        }
        _ => Err(CliError::Usage(format!(
            "--scale-error {s}: expected three scale factors SX,SY,SZ, each within 0.5–2 (1 = no error)"
        ))),
    }
}

/// Runs `mesometry simulate`.
pub fn run(args: &SimulateArgs, ctx: &Context) -> Result<(), CliError> {
    let start = Instant::now();
    // The unit flag is checked before anything else (model JSON and built-in parts are µm
    // by definition: a unit other than um is refused); the model reads it again.
    super::units::model_unit_scale(&args.part, args.model_units.as_deref())?;
    for (name, v) in [("--pixel", args.pixel), ("--slice", args.slice)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(CliError::Usage(format!("{name} {v}: must be a positive number of µm")));
        }
    }
    for (name, v) in [("--noise", args.noise), ("--blur", args.blur)] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(CliError::Usage(format!("{name} {v}: must be ≥ 0")));
        }
    }
    for p in [&args.out, &args.truth] {
        if let Some(parent) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            if !parent.is_dir() {
                return Err(CliError::Usage(format!("{}: the folder {} does not exist", p.display(), parent.display())));
            }
        }
    }
    let format = match format_from_path(&args.out) {
        Ok(f) => f,
        // A new folder: TIFF sections.
        Err(_) if !args.out.exists() && args.out.extension().is_none() => StackFormat::TiffFolder,
        Err(e) => return Err(e.into()),
    };
    let frame = args.frame.as_deref().map(parse_frame).transpose()?;
    let scale_error = args.scale_error.as_deref().map(parse_scale_error).transpose()?.unwrap_or([1.0; 3]);
    if args.sections == Some(0) {
        return Err(CliError::Usage("--sections 0: expected a positive number of sections".into()));
    }
    let built = build_or_load_in(&args.part, &args.params, args.model_units.as_deref())?;
    let model = &built.model;
    let pose = match args.pose {
        Pose::Identity => nalgebra::Isometry3::identity(),
        Pose::Random => random_pose(model, args.seed),
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed ^ 0x005e_ed0f_a7e5);
    let voids = place_voids(model, &pose, args.voids, (4.0, 10.0), args.seed.wrapping_add(1))?;
    let particles = place_particles(model, &pose, args.particles, (2.0, 5.0), args.seed.wrapping_add(2))?;
    let mut opts = SimulateOptions {
        pixel_um: args.pixel,
        slice_um: args.slice,
        model_to_scan: pose,
        noise_sigma: args.noise,
        blur_sigma_px: args.blur,
        seed: args.seed,
        voids,
        particles,
        frame,
        sections: args.sections,
        scale_error,
        ..Default::default()
    };
    // The simulator fits the stack around the posed part; artefacts need its size first.
    let probe = Simulator::try_new(model, &opts).map_err(|e| CliError::Usage(format!("--part {}: {e}", args.part)))?;
    let [nx, ny, nz] = probe.dims();
    if args.bad_pixel {
        opts.bad_pixel = Some(BadPixelSpec { i: rng.random_range(0..nx), j: rng.random_range(0..ny), level: 255 });
    }
    if args.shift {
        let mag = |rng: &mut rand_chacha::ChaCha8Rng| {
            let m: i64 = rng.random_range(3..=8);
            if rng.random_bool(0.5) {
                m
            } else {
                -m
            }
        };
        opts.shift = Some(ShiftSpec { from_section: nz / 2, dx: mag(&mut rng), dy: mag(&mut rng) });
    }
    if args.striations {
        // Knife nicks: faint stripes along the cutting direction, a few pixels apart.
        opts.striations = Some(StriationSpec {
            amplitude: 6.0,
            period_px: rng.random_range(5.0..9.0),
            direction_deg: rng.random_range(0.0..180.0),
        });
    }
    let sim = Simulator::try_new(model, &opts).map_err(|e| CliError::Usage(format!("--part {}: {e}", args.part)))?;
    let truth = sim.truth();
    let mut truth_json = serde_json::to_value(&truth).map_err(|e| CliError::Internal(e.to_string()))?;
    truth_json["part"] = built.name.clone().into();
    truth_json["as_built"] = built.params.clone();
    truth_json["stack"] = args.out.display().to_string().into();

    let bar = ctx.progress(nz as u64, "rendering sections");
    let mut writer = StackWriter::create(&args.out, format, [nx, ny], 8, args.pixel, args.slice)?;
    // Render in parallel batches, write in order: memory stays at one batch of sections.
    let batch = 2 * rayon::current_num_threads().max(1);
    let mut bufs = vec![vec![0u8; nx * ny]; batch];
    let mut wide = vec![0u16; nx * ny];
    for k0 in (0..nz).step_by(batch) {
        let n = batch.min(nz - k0);
        bufs[..n].par_iter_mut().enumerate().for_each(|(d, b)| sim.render_section(k0 + d, b));
        for b in &bufs[..n] {
            for (w, &v) in wide.iter_mut().zip(b.iter()) {
                *w = v as u16;
            }
            writer.write_section(&wide)?;
        }
        bar.inc(n as u64);
    }
    bar.finish_and_clear();
    writer.finish(nz)?;
    let text = serde_json::to_string_pretty(&truth_json).map_err(|e| CliError::Internal(e.to_string()))?;
    mesometry_formats::atomic::write_atomically(&args.truth, |w| {
        w.write_all(text.as_bytes()).map_err(|e| mesometry_formats::FormatError::io(&args.truth, e))
    })?;
    if args.json {
        print_json(&truth_json);
    } else {
        eprintln!(
            "{}: {nx} × {ny} × {nz} sections at {} µm/pixel, {} µm sections → {} ({:.1} s); truth → {}",
            built.name,
            args.pixel,
            args.slice,
            args.out.display(),
            start.elapsed().as_secs_f64(),
            args.truth.display()
        );
    }
    Ok(())
}
