//! `mesometry compare`: the paper's Paraform half — register a scan (a cloud, or a stack
//! extracted first) onto the nominal model's exact surfaces, map the deviations, and
//! write the report.
use super::extract::{extract, ExtractArgs};
use super::part::build_or_load;
use super::register::{align, matrix_rows, read_cloud_with_units, warn_on_unit_mismatch, Init};
use crate::error::CliError;
use crate::output::{print_json, Context};
use crate::report::{
    write_report, CompareReport, RegistrationSummary, ReportInputs, ReportSection, Timing, TransformUncertainty,
};
use clap::Args;
use mesometry_core::deviation::{point_deviations, summarize};
use mesometry_core::index::ModelIndex;
use mesometry_core::register::fine::Registration;
use mesometry_core::register::Correspondence;
use mesometry_core::{Model, PointCloud};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `mesometry compare`.
#[derive(Debug, Args)]
#[command(after_help = "Examples:\n  \
    mesometry compare --scan gear-subvoxel.ply --model liga-gear --out report/\n  \
    mesometry compare --scan gear-stack --threshold 150 --edge 203 --subvoxel --model gear.json --out report/ --json")]
pub struct CompareArgs {
    /// The scan: a point cloud (.ply, .xyz …) or a section stack (folder, .tif, .nrrd),
    /// which is extracted first with the extraction options below.
    #[arg(long)]
    pub scan: PathBuf,
    /// The nominal model: a model JSON, or a built-in part (liga-gear, ball, spring).
    #[arg(long)]
    pub model: String,
    /// Output folder (created): report.json, report.html, error maps, deviations.ply, features.csv.
    #[arg(long)]
    pub out: PathBuf,
    /// Initial alignment: `auto` (from any pose) or `none` (the scan is roughly aligned).
    #[arg(long, value_enum, default_value_t = Init::Auto)]
    pub init: Init,
    /// Length unit of a cloud scan: um, mm, m or in.
    #[arg(long, default_value = "um", value_name = "UNIT")]
    pub cloud_units: String,
    /// Points farther than this from the model (µm) are left out of registration.
    #[arg(long, value_name = "UM")]
    pub max_distance: Option<f64>,
    /// Stack scans: in-plane pixel size (µm), else from the stack.
    #[arg(long)]
    pub pixel: Option<f64>,
    /// Stack scans: section thickness (µm), else from the stack.
    #[arg(long)]
    pub slice: Option<f64>,
    /// Stack scans: segmentation threshold (gray level).
    #[arg(long, default_value_t = 150)]
    pub threshold: u16,
    /// Stack scans: edge threshold (see `mesometry extract --help`).
    #[arg(long)]
    pub edge: Option<u16>,
    /// Stack scans: seed voxel I,J,K.
    #[arg(long, value_name = "I,J,K")]
    pub seed: Option<String>,
    /// Stack scans: sub-voxel surface points (else the paper's binary edge).
    #[arg(long)]
    pub subvoxel: bool,
    /// Print the summary of report.json as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// A registered, measured scan.
pub struct Comparison {
    /// The report (without analyses beyond the deviation map).
    pub report: CompareReport,
    /// The scan in the model frame.
    pub cloud_model_frame: PointCloud,
    /// One correspondence per point.
    pub deviations: Vec<Option<Correspondence>>,
    /// The registration.
    pub registration: Registration,
}

fn is_stack(p: &Path) -> bool {
    p.is_dir()
        || p.extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| ["tif", "tiff", "nrrd", "nhdr"].contains(&e.to_ascii_lowercase().as_str()))
}

/// Registers `cloud` onto `model` and measures every point's deviation.
pub fn compare_cloud(
    scan_name: &str,
    model_name: &str,
    cloud: &PointCloud,
    model: &Model,
    init: Init,
    max_distance: Option<f64>,
    extraction: Option<serde_json::Value>,
    mut timings: Vec<Timing>,
) -> Result<Comparison, CliError> {
    warn_on_unit_mismatch(cloud, model);
    let t = Instant::now();
    let index = ModelIndex::new(model)?;
    timings.push(Timing { stage: "model index".into(), seconds: t.elapsed().as_secs_f64() });
    let a = align(cloud, model, &index, init, max_distance)?;
    if init == Init::Auto {
        timings.push(Timing { stage: "coarse alignment".into(), seconds: a.coarse_seconds });
    }
    timings.push(Timing { stage: "fine registration".into(), seconds: a.fine_seconds });
    let reg = a.registration;
    let t = Instant::now();
    let tr = reg.transform;
    let points: Vec<_> = cloud.points.iter().map(|p| tr * p).collect();
    let normals = cloud.normals.as_ref().map(|ns| ns.iter().map(|n| tr.rotation * n).collect());
    let cloud_model_frame = PointCloud { points, normals, scalars: cloud.scalars.clone() };
    // Deviations of every point; the statistics count the registration's inliers, so
    // particles and missing data do not bias them.
    let reach = max_distance.unwrap_or(f64::INFINITY);
    let deviations = point_deviations(&cloud_model_frame.points, &index, reach);
    let deviation = summarize(model, &deviations, Some(&reg.inlier));
    timings.push(Timing { stage: "deviations".into(), seconds: t.elapsed().as_secs_f64() });
    let report = CompareReport {
        inputs: ReportInputs { scan: scan_name.into(), model: model_name.into(), units: "um".into() },
        extraction,
        registration: RegistrationSummary {
            transform: matrix_rows(&reg.transform),
            rms_um: reg.rms,
            iterations: reg.iterations,
            converged: reg.converged,
            points: reg.points,
            inliers: reg.inliers,
            uncertainty: TransformUncertainty {
                rotation_urad: reg.rotation_sigma_urad,
                translation_um: reg.translation_sigma_um,
            },
            seconds: a.coarse_seconds + a.fine_seconds,
        },
        deviation,
        sections: Vec::<ReportSection>::new(),
        timings,
    };
    Ok(Comparison { report, cloud_model_frame, deviations, registration: reg })
}

/// Runs `mesometry compare`.
pub fn run(args: &CompareArgs, ctx: &Context) -> Result<(), CliError> {
    let built = build_or_load(&args.model, &[])?;
    let created = prepare_out_dir(&args.out)?;
    let r = run_into(args, ctx, built);
    if r.is_err() {
        remove_if_created_and_empty(&args.out, created);
    }
    r
}

fn run_into(args: &CompareArgs, ctx: &Context, built: super::part::BuiltPart) -> Result<(), CliError> {
    let start = Instant::now();
    let mut timings = Vec::new();
    let (cloud, extraction) = if is_stack(&args.scan) {
        let t = Instant::now();
        let ex = ExtractArgs {
            pixel: args.pixel,
            slice: args.slice,
            edge: args.edge,
            seed: args.seed.clone(),
            ..ExtractArgs::into_dir(args.scan.clone(), args.threshold, args.subvoxel, &args.out)
        };
        let summary = extract(&ex, ctx)?;
        timings.push(Timing { stage: "extraction".into(), seconds: t.elapsed().as_secs_f64() });
        (read_cloud_with_units(&ex.out, "um")?, Some(summary))
    } else {
        (read_cloud_with_units(&args.scan, &args.cloud_units)?, None)
    };
    let spinner = ctx.spinner("registering and measuring");
    let c = compare_cloud(
        &args.scan.display().to_string(),
        &built.name,
        &cloud,
        &built.model,
        args.init,
        args.max_distance,
        extraction,
        timings,
    )?;
    spinner.set_message("writing the report");
    let mut report = c.report;
    report.timings.push(Timing { stage: "total".into(), seconds: start.elapsed().as_secs_f64() });
    let files = write_report(&args.out, &report, &c.cloud_model_frame, &c.deviations)?;
    spinner.finish_and_clear();
    if args.json {
        print_json(&report.summary_json());
    } else {
        print_feature_table(&report);
        for f in files.all() {
            eprintln!("wrote {}", f.display());
        }
    }
    Ok(())
}

/// Creates the output folder (and refuses a path that is a file); true when it did not
/// exist before.
pub fn prepare_out_dir(dir: &Path) -> Result<bool, CliError> {
    if dir.exists() && !dir.is_dir() {
        return Err(CliError::Usage(format!("--out {}: exists and is not a folder", dir.display())));
    }
    let created = !dir.exists();
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::Usage(format!("--out {}: cannot create the folder: {e}", dir.display())))?;
    Ok(created)
}

/// After a failed run, removes the output folder if this run created it and nothing was
/// written into it (every file is written atomically, so a failure leaves none behind).
pub fn remove_if_created_and_empty(dir: &Path, created: bool) {
    if created {
        let _ = std::fs::remove_dir(dir); // fails, harmlessly, when not empty
    }
}

/// The per-feature deviation table on the terminal.
pub fn print_feature_table(report: &CompareReport) {
    let r = &report.registration;
    println!(
        "registration: RMS {:.3} µm, {} of {} points, {} iterations{}",
        r.rms_um,
        r.inliers,
        r.points,
        r.iterations,
        if r.converged { "" } else { " (NOT converged)" }
    );
    println!("{:<18} {:>8} {:>9} {:>8} {:>9} {:>9}", "feature", "points", "mean µm", "std µm", "p05 µm", "p95 µm");
    for f in &report.deviation.per_feature {
        let s = &f.stats;
        if s.count == 0 {
            continue;
        }
        println!(
            "{:<18} {:>8} {:>+9.3} {:>8.3} {:>+9.3} {:>+9.3}",
            f.feature, s.count, s.mean, s.std, s.p05, s.p95
        );
    }
}
