//! `mesometry register`: align a cloud to a model's exact surfaces.
use super::part::build_or_load_in;
use crate::error::CliError;
use crate::output::{print_json, Context};
use clap::{Args, ValueEnum};
use mesometry_core::index::ModelIndex;
use mesometry_core::register::fine::{RegisterOptions, Registration};
use mesometry_core::register::{register_from_any_pose, GlobalOptions, Start, Verification, VerifyOptions};
use super::alignment::{parse_alignment, refine_alignment, Alignment};
use super::units::{cloud_read_options, unit_mismatch_warning};
use mesometry_core::{Model, PointCloud};
use mesometry_formats::read_cloud;
use nalgebra::Isometry3;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How registration starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Init {
    /// Coarse alignment from any pose: principal axes plus a search over the symmetric
    /// candidates (rotations about the axis, flips), scored by robust residual.
    Auto,
    /// Start from the cloud as it is (already roughly aligned).
    None,
}

/// Arguments of `mesometry register`.
#[derive(Debug, Args)]
pub struct RegisterArgs {
    /// The measured point cloud (.ply, .xyz, .ds …).
    #[arg(long)]
    pub cloud: PathBuf,
    /// The nominal model: a model JSON, or a built-in part (liga-gear, ball, spring).
    #[arg(long)]
    pub model: String,
    /// Length unit of the cloud's coordinates: um, mm, m or in [default: um; E57 files: m,
    /// as their specification says].
    #[arg(long, value_name = "UNIT")]
    pub cloud_units: Option<String>,
    /// Length unit of a mesh model file (STL, OBJ; default mm; glTF m). A model JSON and
    /// the built-in parts are in µm by definition: only `um` is accepted for them.
    #[arg(long, value_name = "UNIT")]
    pub model_units: Option<String>,
    /// Initial alignment.
    #[arg(long, value_enum, default_value_t = Init::Auto)]
    pub init: Init,
    /// Points farther than this from the model (µm) are ignored.
    #[arg(long, value_name = "UM")]
    pub max_distance: Option<f64>,
    /// What sets the final pose: best-fit (the whole cloud), datums:PRIMARY,SECONDARY,TERTIARY
    /// (3-2-1 onto a plane, a line or pair of flats, a point) or features:NAME[,NAME…] (best
    /// fit on those features only); names are the model's feature names.
    #[arg(long, value_name = "METHOD", value_parser = parse_alignment, default_value = "best-fit")]
    pub align: Alignment,
    /// Print the result as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Exit code 3 still marks a pose the verification does not trust; with this flag the
    /// results are written anyway, each carrying the warnings.
    #[arg(long)]
    pub accept_untrusted: bool,
}

/// The outcome of aligning a cloud, shared by `register`, `compare` and `demo`.
pub struct Aligned {
    /// The fine registration.
    pub registration: Registration,
    /// Seconds spent in coarse alignment (0 without it).
    pub coarse_seconds: f64,
    /// Seconds spent in fine registration.
    pub fine_seconds: f64,
    /// Whether the data single out this pose, with the evidence.
    pub verification: Verification,
    /// Seconds spent verifying the pose.
    pub verify_seconds: f64,
}

/// Coarse (optional) then fine registration of `cloud` onto `model`, verified; a search
/// start that the verification finds beaten decisively by a competitor is replaced by it
/// (`register_from_any_pose`).
pub fn align(
    cloud: &PointCloud,
    model: &Model,
    index: &ModelIndex,
    init: Init,
    max_distance: Option<f64>,
) -> Result<Aligned, CliError> {
    // A symmetric model (a ball, a lone cylinder) leaves motions undetermined: hold them
    // at the start and say so, rather than refuse a scan that is measurable. A start given
    // by the user is checked too: the global search's poses are its competitors, so a
    // start in the wrong basin (a tooth off, upside down) is caught.
    let opts = GlobalOptions {
        start: match init {
            Init::Auto => Start::Search,
            Init::None => Start::Given(Isometry3::identity()),
        },
        fine: RegisterOptions { max_correspondence_distance: max_distance, hold_unconstrained: true, ..Default::default() },
        ..Default::default()
    };
    let g = register_from_any_pose(&cloud.points, model, index, &opts).map_err(|e| match e {
        // The cloud was read and checked: too few usable points at the pose found means
        // the data single out no pose (a fragment the search lost), not bad input.
        mesometry_core::CoreError::InvalidInput(m) => CliError::Untrusted(format!("no pose found: {m}")),
        mesometry_core::CoreError::TooFewPoints { need, got } => {
            CliError::Untrusted(format!("no pose found: {got} usable points, registration needs {need}"))
        }
        e => e.into(),
    })?;
    if !g.registration.held_dofs.is_empty() {
        eprintln!(
            "note: {} not determined by '{}' (its shape is symmetric): held at the initial pose; they move no point off the surfaces",
            g.registration.held_dofs.join(", "),
            model.name
        );
    }
    Ok(Aligned {
        registration: g.registration,
        // The search made for a given start only supplies competitors: verification time.
        coarse_seconds: if init == Init::Auto { g.coarse_seconds } else { 0.0 },
        fine_seconds: g.fine_seconds,
        verification: g.verification,
        verify_seconds: g.verify_seconds + if init == Init::Auto { 0.0 } else { g.coarse_seconds },
    })
}

/// The `"verification"` object of the command-line contract (register, compare).
pub fn verification_json(v: &Verification) -> serde_json::Value {
    let competitor = |c: &mesometry_core::register::Competitor| {
        serde_json::json!({
            "transform": matrix_rows(&c.transform),
            "score_um": c.score,
            "rotation_deg": c.rotation_rad.to_degrees(),
            "translation_um": c.translation_um,
            "evidence": c.evidence,
            "symmetric": c.symmetric,
        })
    };
    // The poses that compete (within the evidence threshold `align` verifies with), and
    // always the runner-up.
    let within = v.ambiguity_margin.map(|m| m.max(VerifyOptions::default().min_evidence));
    let competing: Vec<_> = v.competitors.iter().filter(|c| !c.symmetric && Some(c.evidence) <= within).map(competitor).collect();
    serde_json::json!({
        "trusted": v.trusted,
        "inlier_fraction": v.inlier_fraction,
        "coverage": v.coverage,
        "coverage_radius_um": v.coverage_radius,
        "explained_fraction": v.explained_fraction,
        "residual_scale_um": v.residual_scale,
        "intrinsic_noise_um": v.intrinsic_noise,
        "inlier_distance_um": v.inlier_distance,
        "score_um": v.score,
        "runner_up": v.runner_up.as_ref().map(competitor),
        "ambiguity_margin": v.ambiguity_margin,
        "ambiguous": v.ambiguous,
        "competing_poses": competing,
        "model_symmetries": v.model_symmetries.iter().map(|s| serde_json::json!({
            "angle_deg": s.angle_rad.to_degrees(),
            "motion": matrix_rows(&s.motion),
        })).collect::<Vec<_>>(),
        "undetermined_dofs": v.undetermined_dofs,
    })
}

/// Prints a verification's warnings on stderr and returns, for a pose it does not trust,
/// the error that makes `register`, `compare` and `demo` exit with code 3 (after their
/// outputs are written, when the user accepts the pose).
pub fn report_untrusted(warnings: &[String], trusted: bool) -> Option<CliError> {
    for w in warnings {
        eprintln!("warning: {w}");
    }
    (!trusted).then(|| {
        CliError::Untrusted(format!(
            "the pose is not trusted: {}",
            if warnings.is_empty() { "see the verification".to_string() } else { warnings.join("; ") }
        ))
    })
}

/// The registration JSON of the command-line contract.
pub fn registration_json(r: &Registration, seconds: f64) -> serde_json::Value {
    serde_json::json!({
        "transform": matrix_rows(&r.transform),
        "rms_um": r.rms,
        "iterations": r.iterations,
        "converged": r.converged,
        "points": r.points,
        "inliers": r.inliers,
        "sigma0_um": r.sigma0,
        "uncertainty": {
            "rotation_urad": r.rotation_sigma_urad,
            "translation_um": r.translation_sigma_um,
        },
        "held_dofs": r.held_dofs,
        "seconds": seconds,
        "point_accounting": r.accounting,
    })
}

/// A rigid transform as a 4×4 row-major matrix.
pub fn matrix_rows(t: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = t.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// Reads a cloud with a unit given on the command line.
pub fn read_cloud_with_units(path: &PathBuf, units: &str) -> Result<PointCloud, CliError> {
    read_cloud_in_units(path, Some(units))
}

/// Reads a cloud for registration in the unit `--cloud-units` gives (`None`: the
/// format's default — µm, E57 metres), with at least 6 points.
pub fn read_cloud_in_units(path: &Path, cloud_units: Option<&str>) -> Result<PointCloud, CliError> {
    let c = read_cloud(path, &cloud_read_options(cloud_units)?)?;
    if c.len() < 6 {
        return Err(CliError::Usage(format!("{}: {} points; registration needs at least 6", path.display(), c.len())));
    }
    Ok(c)
}

/// Warns when cloud and model differ in size by about 10³ — a unit mistake — naming the
/// `--cloud-units` value that would fix it ([`unit_mismatch_warning`]).
pub fn warn_on_unit_mismatch(cloud: &PointCloud, model: &Model) {
    let size = |b: Option<(mesometry_core::Point3, mesometry_core::Point3)>| b.map_or(0.0, |(lo, hi)| (hi - lo).norm());
    if let Some(w) = unit_mismatch_warning(size(cloud.bounds()), size(model.mesh.bounds()), "the model") {
        eprintln!("{w}");
    }
}

/// Runs `mesometry register`.
pub fn run(args: &RegisterArgs, ctx: &Context) -> Result<(), CliError> {
    let start = Instant::now();
    // Some(µm per unit) for a mesh model file, for its importer; model JSON and built-in
    // parts are µm by definition (a unit other than um is refused here).
    let cloud = read_cloud_in_units(&args.cloud, args.cloud_units.as_deref())?;
    let model = build_or_load_in(&args.model, &[], args.model_units.as_deref())?.model;
    warn_on_unit_mismatch(&cloud, &model);
    let spinner = ctx.spinner("registering");
    let index = ModelIndex::new(&model)?;
    let a = align(&cloud, &model, &index, args.init, args.max_distance)?;
    let refined = refine_alignment(&cloud, &model, &index, &a.registration, &args.align)?;
    spinner.finish_and_clear();
    let r = &refined;
    let mut out = registration_json(r, start.elapsed().as_secs_f64());
    out["alignment"] = args.align.json();
    out["coarse_seconds"] = a.coarse_seconds.into();
    out["fine_seconds"] = a.fine_seconds.into();
    out["verify_seconds"] = a.verify_seconds.into();
    out["verification"] = verification_json(&a.verification);
    out["warnings"] = serde_json::json!(a.verification.warnings);
    let untrusted = report_untrusted(&a.verification.warnings, a.verification.trusted);
    if untrusted.is_some() && !args.accept_untrusted {
        // The diagnosis (competing poses, thresholds) is still printed; the pose is not.
        if args.json {
            let diagnosis = serde_json::json!({ "verification": out["verification"], "warnings": out["warnings"] });
            print_json(&diagnosis);
        }
        return Err(untrusted.expect("checked"));
    }
    if args.json {
        print_json(&out);
    } else {
        let s = r.translation_sigma_um;
        let w = r.rotation_sigma_urad;
        eprintln!(
            "{} → {}: RMS {:.4} µm over {} of {} points, {} iterations{}; u(t) = ({:.4}, {:.4}, {:.4}) µm, u(θ) = ({:.2}, {:.2}, {:.2}) µrad",
            args.cloud.display(),
            args.model,
            r.rms,
            r.inliers,
            r.points,
            r.iterations,
            if r.converged { "" } else { " (NOT converged)" },
            s[0], s[1], s[2], w[0], w[1], w[2]
        );
        println!("{}", serde_json::to_string_pretty(&out["transform"]).expect("json"));
    }
    untrusted.map_or(Ok(()), Err)
}
