//! `mesometry demo`: the whole pipeline on the paper's gear as built — simulate the DVI
//! scan of a gear with the deviations of the paper's Tables 3 and 4, extract its surface,
//! register it onto the nominal gear, and show the measured deviations beside the truth.
use super::compare::{
    analyze, builtin_registry, compare_cloud, prepare_out_dir, print_feature_table, remove_if_created_and_empty,
    surface_uncertainty_of_extraction, voids_from_extraction, AnalysisSetup,
};
use super::extract::{extract, ExtractArgs};
use super::alignment::Alignment;
use super::register::{read_cloud_with_units, Init};
use super::simulate::{Pose, SimulateArgs};
use crate::error::CliError;
use crate::output::{print_json, Context};
use crate::report::{write_report, CompareReport, ReportRow, ReportSection, Timing};
use clap::Args;
use mesometry_cad::{liga_gear, GearParams};
use mesometry_core::deviation::{point_deviations, summarize};
use mesometry_core::index::ModelIndex;
use mesometry_core::sample::{sample_surface, SampleOptions};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `mesometry demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output folder: the simulated stack, its truth, the extracted cloud and the report.
    #[arg(long, default_value = "mesometry-demo")]
    pub out: PathBuf,
    /// Seed of the simulation (pose, voids, particles, noise).
    #[arg(long, default_value_t = 2004)]
    pub seed: u64,
    /// Print the summary of report.json as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The tooth the demo shifts along the pitch circle, and by how much (µm): a pitch error
/// for the gear analysis to find — the paper wished for "pitch, and other critical data".
pub const SHIFTED_TOOTH: usize = 17;
/// See [`SHIFTED_TOOTH`].
pub const TOOTH_SHIFT_UM: f64 = 2.0;

/// The gear as the paper measured it (Tables 3 and 4): hubs +1 µm, addendum diameter
/// −5 µm, thickness +11 µm, sidewalls tilted 0.1–0.4° — and one tooth shifted 2 µm.
pub fn as_built_gear() -> (GearParams, Vec<(&'static str, String)>) {
    let n = GearParams::default();
    let p = GearParams {
        shifted_tooth: SHIFTED_TOOTH,
        tooth_shift_um: TOOTH_SHIFT_UM,
        bore_radius: n.bore_radius + 1.0,
        outer_hub_radius: n.outer_hub_radius + 1.0,
        addendum_radius: n.addendum_radius - 2.5,
        thickness: n.thickness + 11.0,
        inner_hub_draft_deg: 0.4,
        outer_hub_draft_deg: 0.3,
        web_ring_draft_deg: 0.2,
        web_arm_draft_deg: 0.3,
        keyway_flat_draft_deg: 0.1,
        ..n
    };
    let injected = vec![
        ("inner hub", format!("radius {} → {} µm, tilt 0.4°", n.bore_radius, p.bore_radius)),
        ("outer hub", format!("radius {} → {} µm, tilt 0.3°", n.outer_hub_radius, p.outer_hub_radius)),
        ("web ring", format!("radius {} µm, tilt 0.2°", p.web_ring_radius)),
        ("addendum circle", format!("diameter {:.1} → {:.1} µm", 2.0 * n.addendum_radius, 2.0 * p.addendum_radius)),
        ("keyway flat", "tilt 0.1°".to_owned()),
        ("web arm", "tilt 0.3°".to_owned()),
        ("gear profile", format!("tooth {SHIFTED_TOOTH} shifted {TOOTH_SHIFT_UM} µm along the pitch circle")),
        ("top", format!("thickness {} → {} µm", n.thickness, p.thickness)),
        ("bottom", "as drawn".to_owned()),
    ];
    (p, injected)
}

/// Radius at mid-height of a wall drawn at `r_bottom` on the bottom face and drafted
/// `draft_deg` (positive: away from the material going up). `material_outside` for a hole
/// (bore, the web ring's inner wall): the wall then moves towards the axis going up.
fn mid_height_radius(r_bottom: f64, draft_deg: f64, thickness: f64, material_outside: bool) -> f64 {
    let offset = 0.5 * thickness * draft_deg.to_radians().tan();
    if material_outside { r_bottom - offset } else { r_bottom + offset }
}

/// The as-built truth of the gear analysis's rows (Table 3 and the pitch rows), by row
/// name, computed from the as-built parameters alone.
pub fn table3_truth(p: &GearParams) -> Vec<(&'static str, f64)> {
    let h = p.thickness;
    // One tooth moved by s along the pitch circle: the pitch into it grows by s, the one
    // out of it shrinks by s (f_pt = ±s: which of the two is "largest" is a coin toss of
    // the noise, so the truth is given the measured sign — see `attach_truth`); the
    // cumulative deviation steps up by s and back (F_p = |s|). The two tooth spaces beside
    // it change width by ±s, and a ball resting on both flanks of each moves radially:
    // F_r from the exact involute ball position (`GearParams::shifted_tooth_runout`).
    let s = p.tooth_shift_um;
    vec![
        ("inner hub radius", mid_height_radius(p.bore_radius, p.inner_hub_draft_deg, h, true)),
        ("outer hub radius", mid_height_radius(p.outer_hub_radius, p.outer_hub_draft_deg, h, false)),
        ("web circle radius", mid_height_radius(p.web_ring_radius, p.web_ring_draft_deg, h, true)),
        ("addendum circle radius", mid_height_radius(p.addendum_radius, p.addendum_draft_deg, h, false)),
        ("gear thickness", h),
        ("tooth thickness at pitch circle", p.pitch_tooth_thickness()),
        ("single pitch deviation fpt", s.abs()),
        ("cumulative pitch deviation Fp", s.abs()),
        ("radial runout Fr", p.shifted_tooth_runout()),
        ("worst pitch deviation tooth", p.shifted_tooth as f64),
    ]
}

/// The injected sidewall angles (Table 4), by row name of the sidewall analysis.
pub fn table4_truth(p: &GearParams) -> Vec<(&'static str, f64)> {
    vec![
        ("inner hub sidewall angle", p.inner_hub_draft_deg),
        ("outer hub sidewall angle", p.outer_hub_draft_deg),
        ("web ring sidewall angle", p.web_ring_draft_deg),
        ("web arm sidewall angle", p.web_arm_draft_deg),
        ("keyway flat sidewall angle", p.keyway_flat_draft_deg),
        ("gear profile sidewall angle", p.gear_profile_draft_deg),
        ("addendum circle sidewall angle", p.addendum_draft_deg),
    ]
}

/// Attaches truth values to the rows of the section made by `source`, by row name.
fn attach_truth(sections: &mut [ReportSection], source: &str, truth: &[(&str, f64)]) {
    for s in sections.iter_mut().filter(|s| s.source.as_deref() == Some(source)) {
        for r in &mut s.rows {
            if let Some((_, t)) = truth.iter().find(|(n, _)| *n == r.name) {
                // A single shifted tooth makes two pitch deviations, +s and −s, equally
                // large: the truth of "the largest" takes the measured one's sign.
                let signed = r.name == "single pitch deviation fpt" && r.measured.is_some_and(|m| m < 0.0);
                r.reference = Some(if signed { -*t } else { *t });
            }
        }
    }
}

/// Prints the rows of `source`'s section that have a truth value, as the paper's table.
fn print_table(report: &CompareReport, source: &str, title: &str) {
    let Some(s) = report.sections.iter().find(|s| s.source.as_deref() == Some(source)) else {
        let why = report.analysis_errors.iter().find(|f| f.plugin == source).map_or("not run", |f| f.message.as_str());
        println!("\n{title}: no result ({why})");
        return;
    };
    println!("\n{title}");
    println!(
        "  {:<40} {:>10} {:>11} {:>11} {:>9} {:>9}  unit",
        "quantity", "nominal", "truth", "measured", "u (1σ)", "error"
    );
    let f = |v: Option<f64>| v.map_or("—".to_owned(), |v| format!("{v:.3}"));
    for r in s.rows.iter().filter(|r| r.reference.is_some()) {
        let err = r.measured.zip(r.reference).map(|(m, t)| m - t);
        println!(
            "  {:<40} {:>10} {:>11} {:>11} {:>9} {:>9}  {}",
            r.name,
            f(r.nominal),
            f(r.reference),
            f(r.measured),
            f(r.uncertainty),
            err.map_or("—".to_owned(), |e| format!("{e:+.3}")),
            r.unit
        );
    }
}

fn overrides(p: &GearParams) -> Vec<String> {
    let v = serde_json::to_value(p).expect("gear parameters serialise");
    v.as_object().expect("a struct").iter().map(|(k, v)| format!("{k}={v}")).collect()
}

/// Runs `mesometry demo`.
pub fn run(args: &DemoArgs, ctx: &Context) -> Result<(), CliError> {
    let created = prepare_out_dir(&args.out)?;
    let r = run_into(args, ctx);
    if r.is_err() {
        remove_if_created_and_empty(&args.out, created);
    }
    r
}

fn run_into(args: &DemoArgs, ctx: &Context) -> Result<(), CliError> {
    let start = Instant::now();
    let (as_built, injected) = as_built_gear();
    let stack = args.out.join("stack");
    if stack.exists() {
        std::fs::remove_dir_all(&stack)
            .map_err(|e| CliError::Usage(format!("{}: cannot replace the old stack: {e}", stack.display())))?;
    }
    let truth_path = args.out.join("truth.json");
    let mut timings = Vec::new();

    // 1. The instrument: the as-built gear, in a random pose, with a void and particles.
    let t = Instant::now();
    eprintln!("1/4 simulating the DVI scan of the as-built gear (0.55 µm sections, 1.77 µm pixels)…");
    super::simulate::run(
        &SimulateArgs {
            part: "liga-gear".into(),
            params: overrides(&as_built),
            model_units: None,
            out: stack.clone(),
            truth: truth_path.clone(),
            pixel: 1.77,
            slice: 0.55,
            noise: 3.0,
            blur: 0.6,
            pose: Pose::Random,
            seed: args.seed,
            voids: 1,
            particles: 3,
            bad_pixel: false,
            shift: false,
            striations: false,
            frame: None,
            sections: None,
            scale_error: None,
            json: false,
        },
        ctx,
    )?;
    timings.push(Timing { stage: "simulation".into(), seconds: t.elapsed().as_secs_f64() });
    let truth: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&truth_path).map_err(|e| CliError::Internal(format!("{}: {e}", truth_path.display())))?,
    )
    .map_err(|e| CliError::Internal(format!("{}: {e}", truth_path.display())))?;

    // 2. RESView: threshold 150 with the continuity requirement, sub-voxel surface.
    let t = Instant::now();
    eprintln!("2/4 extracting the surface (threshold 150, seeded, particles removed, sub-voxel)…");
    let ex = ExtractArgs::into_dir(stack.clone(), 150, true, &args.out);
    let extraction = extract(&ex, ctx)?;
    timings.push(Timing { stage: "extraction".into(), seconds: t.elapsed().as_secs_f64() });
    let cloud = read_cloud_with_units(&ex.out, "um")?;

    // 3. Paraform: register onto the nominal gear from an unknown pose, measure.
    eprintln!("3/4 registering {} points onto the nominal gear from an unknown pose…", cloud.len());
    let nominal = liga_gear(&GearParams::default())?;
    let mut c = compare_cloud(
        &stack.display().to_string(),
        "liga-gear (nominal)",
        &cloud,
        &nominal,
        Init::Auto,
        None,
        &Alignment::BestFit,
        Some(extraction.clone()),
        timings,
    )?;

    // The analyses the nominal gear asks for: gear dimensions, sidewall angles, defects.
    let t = Instant::now();
    let mut setup = AnalysisSetup::new(&nominal, builtin_registry(), &[], &[], false, None)?;
    setup.surface_uncertainty_um = surface_uncertainty_of_extraction(&extraction);
    let volume = voids_from_extraction(&extraction);
    analyze(&mut c, &nominal, &setup, volume.as_ref());
    attach_truth(&mut c.report.sections, "gear", &table3_truth(&as_built));
    attach_truth(&mut c.report.sections, "sidewall", &table4_truth(&as_built));
    c.report.timings.push(Timing { stage: "analyses".into(), seconds: t.elapsed().as_secs_f64() });

    // 4. The truth under the same alignment: the as-built surface, carried into the model
    // frame by the truth pose and the measured registration, against the nominal gear.
    eprintln!("4/4 comparing with the injected truth and writing the report…");
    let t = Instant::now();
    let built = liga_gear(&as_built)?;
    let samples = sample_surface(&built, &SampleOptions { spacing: 2.0, face_ids: true })?;
    let pose = truth_pose(&truth)?;
    let carry = c.registration.transform * pose;
    let pts: Vec<_> = samples.points.iter().map(|p| carry * p).collect();
    let index = ModelIndex::new(&nominal)?;
    let true_corr = point_deviations(&pts, &index, f64::INFINITY);
    // Like with like: a point of an as-built feature counts for the nominal feature of
    // the same name only — not, say, the as-built bore wall standing above the nominal top
    // plane (the part is 11 µm thicker), which the registration's robust rule also leaves
    // out of the top face — and, as in registration, not beyond the edge of every face.
    let built_face = samples.scalar("face_id").unwrap_or(&[]);
    let same_feature: Vec<bool> = true_corr
        .iter()
        .zip(built_face)
        .map(|(c, &bf)| {
            c.is_some_and(|c| {
                !(c.on_boundary && c.signed_distance.abs() > 1e-6)
                    && built.feature_name_of_face(bf as usize) == nominal.feature_name_of_face(c.face as usize)
            })
        })
        .collect();
    let true_dev = summarize(&nominal, &true_corr, Some(&same_feature));
    let mut report = c.report;
    let mut rows = Vec::new();
    let mut lines = vec![format!(
        "{:<16} {:<34} {:>11} {:>12} {:>9}",
        "feature", "injected (as built)", "truth µm", "measured µm", "error µm"
    )];
    for f in &report.deviation.per_feature {
        let Some(tf) = true_dev.per_feature.iter().find(|t| t.feature == f.feature) else { continue };
        if f.stats.count == 0 || tf.stats.count == 0 {
            continue;
        }
        let what = injected.iter().find(|(n, _)| *n == f.feature).map_or("", |(_, w)| w.as_str());
        lines.push(format!(
            "{:<16} {:<34} {:>+11.3} {:>+12.3} {:>+9.3}",
            f.feature,
            what,
            tf.stats.mean,
            f.stats.mean,
            f.stats.mean - tf.stats.mean
        ));
        rows.push(ReportRow {
            name: format!("{} — mean deviation ({what})", f.feature),
            nominal: Some(0.0),
            measured: Some(f.stats.mean),
            deviation: Some(f.stats.mean),
            uncertainty: None,
            unit: "µm".into(),
            reference: Some(tf.stats.mean),
        });
    }
    let void_true = truth["voids"].as_array().map_or(0, |v| v.len());
    let void_found = extraction["voids"].as_array().map_or(0, |v| v.len());
    let removed = extraction["removed_components"].as_array().map_or(0, |v| v.len());
    let particles = truth["particles"].as_array().map_or(0, |v| v.len());
    lines.push(String::new());
    lines.push(format!(
        "interior voids: {void_found} found, {void_true} injected; particles removed: {removed}, injected: {particles}"
    ));
    let notes = vec![
        "Truth = the as-built gear's exact surface carried into the model frame by the simulation's pose and \
         the measured registration, measured against the nominal gear: what a perfect instrument would report."
            .to_owned(),
        format!("Interior voids: {void_found} found, {void_true} injected. Particles removed: {removed} of {particles}."),
    ];
    report.sections.push(ReportSection {
        title: "As built (injected) vs measured: mean deviation per feature".into(),
        source: Some("demo".into()),
        rows,
        notes,
        figures: Vec::new(),
    });
    report.timings.push(Timing { stage: "truth comparison".into(), seconds: t.elapsed().as_secs_f64() });
    report.timings.push(Timing { stage: "total".into(), seconds: start.elapsed().as_secs_f64() });
    let files = write_report(&args.out, &report, &c.cloud_model_frame, &c.deviations)?;
    for f in &report.analysis_errors {
        eprintln!("mesometry: analysis {} did not run: {}", f.plugin, f.message);
    }
    if args.json {
        print_json(&report.summary_json());
    } else {
        print_table(&report, "gear", "Table 3 — gear dimensions (truth: the injected as-built values)");
        print_table(&report, "sidewall", "Table 4 — sidewall angles, degrees (+ = tilted away from the material going up)");
        println!("\nMean deviation per feature, beside the truth under the same alignment");
        for l in &lines {
            println!("{l}");
        }
        println!();
        print_feature_table(&report);
    }
    eprintln!("report: {} ({:.1} s in all)", files.html.display(), start.elapsed().as_secs_f64());
    // The demo's own scan must give a trusted pose; if it ever does not, say so loudly.
    match super::register::report_untrusted(&report.warnings, report.pose_trusted()) {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

fn truth_pose(truth: &serde_json::Value) -> Result<nalgebra::Isometry3<f64>, CliError> {
    let m = &truth["model_to_scan"];
    let e = |r: usize, c: usize| m[r][c].as_f64().ok_or_else(|| CliError::Internal("truth has no model_to_scan".into()));
    let mut h = nalgebra::Matrix4::identity();
    for r in 0..3 {
        for c in 0..4 {
            h[(r, c)] = e(r, c)?;
        }
    }
    let rot = nalgebra::Rotation3::from_matrix_unchecked(h.fixed_view::<3, 3>(0, 0).into_owned());
    Ok(nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(h[(0, 3)], h[(1, 3)], h[(2, 3)]),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
    ))
}
