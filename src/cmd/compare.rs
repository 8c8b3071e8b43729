//! `mesometry compare`: the paper's Paraform half — register a scan (a cloud, or a stack
//! extracted first) onto the nominal model's exact surfaces, map the deviations, and
//! write the report.
pub use super::analyses::{builtin_registry, load_plugins, AnalysisFailure};
use super::analyses::{parse_plugin_options, print_section, run_analyses, selection};
use super::extract::{apply_scale, extract, parse_scale, ExtractArgs};
use super::part::build_or_load_with;
use super::alignment::{parse_alignment, refine_alignment, Alignment};
use super::register::{
    align, matrix_rows, read_cloud_in_units, read_cloud_with_units, report_untrusted, verification_json, warn_on_unit_mismatch, Init,
};
use crate::error::CliError;
use crate::output::{print_json, Context};
use crate::report::{
    write_report, AlignmentSummary, CompareReport, RegistrationSummary, ReportInputs, ReportSection, Timing, TransformUncertainty,
};
use clap::Args;
use mesometry_core::deviation::{point_deviations, point_deviations_on_faces, summarize, PointAccounting};
use mesometry_core::index::ModelIndex;
use mesometry_core::register::fine::Registration;
use mesometry_core::register::Correspondence;
use mesometry_core::analysis::{AnalysisContext, PluginRegistry, VolumeFindings};
use mesometry_core::volume::voids::VoidReport;
use mesometry_core::{Model, PointCloud};
use std::collections::BTreeMap;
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
    /// Length unit of a cloud scan: um, mm, m or in [default: um; E57 files: m, as their
    /// specification says]. A stack's unit comes from its pixel and slice sizes.
    #[arg(long, value_name = "UNIT")]
    pub cloud_units: Option<String>,
    /// Length unit of a mesh model file (STL, OBJ; default mm; glTF m). A model JSON and
    /// the built-in parts are in µm by definition: only `um` is accepted for them.
    #[arg(long, value_name = "UNIT")]
    pub model_units: Option<String>,
    /// Points farther than this from the model (µm) are left out of registration.
    #[arg(long, value_name = "UM")]
    pub max_distance: Option<f64>,
    /// What sets the final pose: best-fit (the whole cloud), datums:PRIMARY,SECONDARY,TERTIARY
    /// (3-2-1 onto a plane, a line or pair of flats, a point) or features:NAME[,NAME…] (best
    /// fit on those features only; every feature's deviations are then measured from them).
    #[arg(long, value_name = "METHOD", value_parser = parse_alignment, default_value = "best-fit")]
    pub align: Alignment,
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
    /// Correct the instrument's scale before registering: multiply the scan's coordinates
    /// by SX,SY,SZ (the factors `mesometry calibrate` reports), about the scan origin.
    #[arg(long, value_name = "SX,SY,SZ")]
    pub scale: Option<String>,
    /// An analysis to run besides those the model asks for: a built-in name (gear,
    /// sidewall, calibration, defects; see `mesometry plugins`) or the path of a plugin
    /// library (.so, .dylib, .dll). Repeatable.
    #[arg(long, value_name = "NAME|PATH")]
    pub plugin: Vec<String>,
    /// An option for one analysis, NAME.KEY=VALUE (e.g. defects.tolerance=2.5). Repeatable.
    #[arg(long, value_name = "NAME.KEY=VALUE")]
    pub plugin_option: Vec<String>,
    /// Run only the analyses named with --plugin, not those the model asks for.
    #[arg(long)]
    pub no_default_analyses: bool,
    /// Standard uncertainty (µm) of the surface position common to a whole surface
    /// (type B), combined into every reported dimension; default: from the extraction for
    /// a stack (see the report's notes), 0 for a cloud.
    #[arg(long, value_name = "UM")]
    pub surface_uncertainty: Option<f64>,
    /// Print the summary of report.json as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write the report even when the verification does not trust the pose (marked so,
    /// with a red banner in the HTML); the exit code is still 3.
    #[arg(long)]
    pub accept_untrusted: bool,
}

/// Which analyses a comparison runs, with what.
pub struct AnalysisSetup {
    /// The built-in and loaded analyses.
    pub registry: PluginRegistry,
    /// The analyses to run, each with whether it runs only because the model asks for it.
    pub selected: Vec<(String, bool)>,
    /// Options per analysis.
    pub options: BTreeMap<String, BTreeMap<String, String>>,
    /// The common surface uncertainty (µm) handed to the analyses.
    pub surface_uncertainty_um: f64,
    /// Plugin libraries that could not be loaded: reported with the analyses' failures.
    pub refused: Vec<AnalysisFailure>,
}

/// The interior voids of a stack scan from an extraction summary, with the voxel size.
pub fn voids_from_extraction(x: &serde_json::Value) -> Option<(VoidReport, [f64; 3])> {
    let voids: Vec<mesometry_core::volume::voids::Void> = serde_json::from_value(x.get("voids")?.clone()).ok()?;
    let voxel: [f64; 3] = serde_json::from_value(x.get("voxel_size")?.clone()).ok()?;
    let porosity = x.get("porosity")?.as_f64()?;
    let part_volume_um3 = x.get("part_volume_um3")?.as_f64()?;
    Some((VoidReport { voids, part_volume_um3, porosity }, voxel))
}

/// The default common surface uncertainty of a stack scan (µm), from its extraction:
/// a fraction of the mean voxel edge — the residual edge-position bias measured on
/// simulated scans with known surfaces (see BENCHMARKS.md, "Analyses").
pub fn surface_uncertainty_of_extraction(x: &serde_json::Value) -> f64 {
    let voxel: Option<[f64; 3]> = x.get("voxel_size").and_then(|v| serde_json::from_value(v.clone()).ok());
    let Some(v) = voxel else { return 0.0 };
    let edge = (v[0] * v[1] * v[2]).cbrt();
    let subvoxel = x.get("surface").and_then(|s| s.as_str()) == Some("subvoxel");
    edge * if subvoxel { SUBVOXEL_SURFACE_UNCERTAINTY } else { BINARY_EDGE_SURFACE_UNCERTAINTY }
}

/// Common surface uncertainty of sub-voxel points, in voxels.
pub const SUBVOXEL_SURFACE_UNCERTAINTY: f64 = 0.05;
/// Common surface uncertainty of binary-edge points (voxel centres), in voxels.
pub const BINARY_EDGE_SURFACE_UNCERTAINTY: f64 = 0.3;

impl AnalysisSetup {
    /// From the registry and the analyses `--plugin` asked for ([`load_plugins`]),
    /// `--plugin-option` and `--no-default-analyses`.
    pub fn new(
        model: &Model,
        registry: PluginRegistry,
        requested: &[String],
        options: &[String],
        no_defaults: bool,
        surface_uncertainty_um: Option<f64>,
    ) -> Result<Self, CliError> {
        let options = parse_plugin_options(options)?;
        for name in options.keys() {
            if registry.analysis(name).is_none() {
                return Err(CliError::Usage(format!("--plugin-option {name}.…: no analysis called '{name}'")));
            }
        }
        if let Some(u) = surface_uncertainty_um {
            if !(u.is_finite() && u >= 0.0) {
                return Err(CliError::Usage(format!("--surface-uncertainty {u}: expected a non-negative number of µm")));
            }
        }
        Ok(AnalysisSetup {
            selected: selection(&model.analyses, !no_defaults, requested),
            registry,
            options,
            surface_uncertainty_um: surface_uncertainty_um.unwrap_or(0.0),
            refused: Vec::new(),
        })
    }
}

/// Runs the analyses of `setup` on a comparison; the sections and failures go into its
/// report.
pub fn analyze(c: &mut Comparison, model: &Model, setup: &AnalysisSetup, volume: Option<&(VoidReport, [f64; 3])>) {
    let opts = BTreeMap::new();
    let ctx = AnalysisContext {
        model,
        points: &c.cloud_model_frame.points,
        normals: c.cloud_model_frame.normals.as_deref(),
        correspondences: &c.deviations,
        inliers: &c.registration.inlier,
        scan_to_model: c.registration.transform,
        volume: volume.map(|(voids, voxel_um)| VolumeFindings { voids, voxel_um: *voxel_um }),
        options: &opts,
        surface_uncertainty_um: setup.surface_uncertainty_um,
    };
    let out = run_analyses(&setup.registry, &setup.selected, &setup.options, &ctx);
    c.report.sections.extend(out.sections);
    c.report.analysis_errors.extend(setup.refused.iter().cloned());
    c.report.analysis_errors.extend(out.failures);
    for (name, seconds) in out.seconds {
        c.report.timings.push(Timing { stage: format!("analysis {name}"), seconds });
    }
}

/// After the report is written: the error to exit with when an analysis the user asked
/// for failed, a plugin library was refused or a `--plugin-option` was (bad input: exit
/// 2; a failed analysis: exit 1), so scripts notice; `None` when every requested analysis
/// ran and every option was taken.
pub fn requested_failures(report: &CompareReport, dir: &Path) -> Option<CliError> {
    let failed: Vec<&AnalysisFailure> =
        report.analysis_errors.iter().filter(|f| f.requested || f.invalid_option).collect();
    if failed.is_empty() {
        return None;
    }
    let list: Vec<String> = failed.iter().map(|f| format!("{}: {}", f.plugin, f.message)).collect();
    let msg = format!("the report is written to {}, but without: {}", dir.display(), list.join("; "));
    Some(if failed.iter().any(|f| f.load_error || f.invalid_option) { CliError::Usage(msg) } else { CliError::Internal(msg) })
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
    alignment: &Alignment,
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
    timings.push(Timing { stage: "pose verification".into(), seconds: a.verify_seconds });
    let t = Instant::now();
    let reg = refine_alignment(cloud, model, &index, &a.registration, alignment)?;
    if *alignment != Alignment::BestFit {
        timings.push(Timing { stage: "feature alignment".into(), seconds: t.elapsed().as_secs_f64() });
    }
    let t = Instant::now();
    let tr = reg.transform;
    let points: Vec<_> = cloud.points.iter().map(|p| tr * p).collect();
    let normals = cloud.normals.as_ref().map(|ns| ns.iter().map(|n| tr.rotation * n).collect());
    let cloud_model_frame = PointCloud { points, normals, scalars: cloud.scalars.clone() };
    // Deviations of every point; the statistics count the registration's inliers, so
    // particles and missing data do not bias them. At the best-fit pose each point is
    // measured on the face the registration judged it on, so that its inlier flag and its
    // deviation belong to one correspondence (an edge point equally near two faces would
    // otherwise be a sidewall inlier counted on the cap); a datum pose is a new pose.
    let reach = max_distance.unwrap_or(f64::INFINITY);
    let deviations = if *alignment == Alignment::BestFit {
        point_deviations_on_faces(&cloud_model_frame.points, &index, &reg.faces, reach)
    } else {
        point_deviations(&cloud_model_frame.points, &index, reach)
    };
    let deviation = summarize(model, &deviations, Some(&reg.inlier));
    let point_accounting = PointAccounting::of_deviations(&cloud_model_frame.points, &deviations, Some(&reg.exclusions));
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
            held_dofs: reg.held_dofs.clone(),
            seconds: a.coarse_seconds + a.fine_seconds,
            alignment: AlignmentSummary { method: alignment.method().into(), features: alignment.features() },
        },
        deviation,
        point_accounting,
        sections: Vec::<ReportSection>::new(),
        analysis_errors: Vec::new(),
        timings,
        verification: verification_json(&a.verification),
        warnings: a.verification.warnings.clone(),
    };
    Ok(Comparison { report, cloud_model_frame, deviations, registration: reg })
}

/// Runs `mesometry compare`.
pub fn run(args: &CompareArgs, ctx: &Context) -> Result<(), CliError> {
    // Plugins first: a library may bring the importer the model needs.
    if let Some(s) = &args.scale {
        parse_scale(s)?; // a bad --scale is refused before any work
    }
    if let Some(u) = &args.cloud_units {
        super::units::parse_units("--cloud-units", u)?; // refused before any work
    }
    // Some(µm per unit) for a mesh model file, for its importer; model JSON and built-in
    // parts are µm by definition (a unit other than um is refused here).
    let plugins = load_plugins(&args.plugin, true)?;
    let built = build_or_load_with(&args.model, &[], &plugins.registry, args.model_units.as_deref())?;
    let mut setup = AnalysisSetup::new(
        &built.model,
        plugins.registry,
        &plugins.requested,
        &args.plugin_option,
        args.no_default_analyses,
        args.surface_uncertainty,
    )?;
    setup.refused = plugins.refused;
    let created = prepare_out_dir(&args.out)?;
    let r = run_into(args, ctx, built, setup);
    if r.is_err() {
        remove_if_created_and_empty(&args.out, created);
    }
    r
}

fn run_into(args: &CompareArgs, ctx: &Context, built: super::part::BuiltPart, mut setup: AnalysisSetup) -> Result<(), CliError> {
    let start = Instant::now();
    let mut timings = Vec::new();
    let (cloud, extraction) = if is_stack(&args.scan) {
        let t = Instant::now();
        let ex = ExtractArgs {
            pixel: args.pixel,
            slice: args.slice,
            edge: args.edge,
            seed: args.seed.clone(),
            scale: args.scale.clone(),
            ..ExtractArgs::into_dir(args.scan.clone(), args.threshold, args.subvoxel, &args.out)
        };
        let summary = extract(&ex, ctx)?;
        timings.push(Timing { stage: "extraction".into(), seconds: t.elapsed().as_secs_f64() });
        (read_cloud_with_units(&ex.out, "um")?, Some(summary))
    } else {
        let mut cloud = read_cloud_in_units(&args.scan, args.cloud_units.as_deref())?;
        if let Some(s) = &args.scale {
            apply_scale(&mut cloud, parse_scale(s)?);
        }
        (cloud, None)
    };
    let spinner = ctx.spinner("registering and measuring");
    let c = compare_cloud(
        &args.scan.display().to_string(),
        &built.name,
        &cloud,
        &built.model,
        args.init,
        args.max_distance,
        &args.align,
        extraction,
        timings,
    )?;
    // A pose the verification does not trust: nothing is measured on it unless the user
    // accepts it; the diagnosis is printed either way and the exit code is 3.
    if !c.report.pose_trusted() && !args.accept_untrusted {
        spinner.finish_and_clear();
        let e = report_untrusted(&c.report.warnings, false).expect("not trusted");
        if args.json {
            print_json(&serde_json::json!({ "verification": c.report.verification, "warnings": c.report.warnings }));
        }
        eprintln!("no report written; --accept-untrusted writes it anyway, marked untrusted");
        return Err(e);
    }
    let volume = extraction_volume(&c.report.extraction);
    if args.surface_uncertainty.is_none() {
        if let Some(x) = &c.report.extraction {
            setup.surface_uncertainty_um = surface_uncertainty_of_extraction(x);
        }
    }
    spinner.set_message("running the analyses");
    let t = Instant::now();
    let mut c = c;
    analyze(&mut c, &built.model, &setup, volume.as_ref());
    c.report.timings.push(Timing { stage: "analyses".into(), seconds: t.elapsed().as_secs_f64() });
    spinner.set_message("writing the report");
    let mut report = c.report;
    report.timings.push(Timing { stage: "total".into(), seconds: start.elapsed().as_secs_f64() });
    let files = write_report(&args.out, &report, &c.cloud_model_frame, &c.deviations)?;
    spinner.finish_and_clear();
    if args.json {
        print_json(&report.summary_json());
    } else {
        print_feature_table(&report);
        print_analyses(&report);
        for f in files.all() {
            eprintln!("wrote {}", f.display());
        }
    }
    let untrusted = report_untrusted(&report.warnings, report.pose_trusted());
    match (untrusted, requested_failures(&report, &args.out)) {
        (_, Some(e @ CliError::Usage(_))) => Err(e),
        (Some(e), _) => Err(e),
        (None, Some(e)) => Err(e),
        (None, None) => Ok(()),
    }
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

fn extraction_volume(x: &Option<serde_json::Value>) -> Option<(VoidReport, [f64; 3])> {
    x.as_ref().and_then(voids_from_extraction)
}

/// The analyses' sections, and those that failed, on the terminal.
pub fn print_analyses(report: &CompareReport) {
    for s in &report.sections {
        print_section(s);
    }
    for f in &report.analysis_errors {
        let what = if f.not_applicable { "not applicable" } else { "FAILED" };
        eprintln!("mesometry: analysis {} {what}: {}", f.plugin, f.message);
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
    let a = &report.point_accounting;
    println!(
        "deviations: {} of {} points; excluded {} without a face within the correspondence distance, {} beyond a face's edge, {} outliers, {} not finite",
        a.used,
        a.total,
        a.excluded.no_face_within_max_distance,
        a.excluded.beyond_face_edge,
        a.excluded.outlier_rejected,
        a.excluded.non_finite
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
