//! `mesometry calibrate`: the instrument's scale from a scan of a ball of certified
//! diameter (the reference paper's 1/16 in brass balls) — diameter overall and along the
//! scan's x, y, z, sphericity, and the per-axis factors that correct the scale
//! (`mesometry extract --scale`).
use super::register::read_cloud_in_units;
use super::units::unit_mismatch_warning;
use crate::error::CliError;
use crate::output::{print_json, Context};
use clap::Args;
use mesometry_plugin_calibration::measure_ball;
use std::path::PathBuf;

/// Arguments of `mesometry calibrate`.
#[derive(Debug, Args)]
#[command(after_help = "Example (a 1/16 in ball; the cloud in the scan frame, as extract writes it):\n  \
    mesometry calibrate --scan ball.ply --nominal-diameter 1587.5 --json\n  \
    mesometry extract --stack ball-stack --threshold 150 --subvoxel --scale SX,SY,SZ --out ball-corrected.ply")]
pub struct CalibrateArgs {
    /// The ball's surface point cloud (.ply, .xyz), in the scan frame: the per-axis
    /// diameters are along its x, y and z axes.
    #[arg(long)]
    pub scan: PathBuf,
    /// The ball's certified (nominal) diameter (µm).
    #[arg(long, value_name = "UM")]
    pub nominal_diameter: f64,
    /// Length unit of the cloud's coordinates: um, mm, m or in [default: um; E57 files: m,
    /// as their specification says].
    #[arg(long, value_name = "UNIT")]
    pub cloud_units: Option<String>,
    /// Print the result as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `mesometry calibrate`.
pub fn run(args: &CalibrateArgs, ctx: &Context) -> Result<(), CliError> {
    let d = args.nominal_diameter;
    if !(d.is_finite() && d > 0.0) {
        return Err(CliError::Usage(format!("--nominal-diameter {d}: must be a positive number of µm")));
    }
    let cloud = read_cloud_in_units(&args.scan, args.cloud_units.as_deref())?;
    // A ball's scan spans about its diameter (√3 of it corner to corner for a whole
    // sphere, less for a cap): a size 10³ off is a unit mistake.
    let across = cloud.bounds().map_or(0.0, |(lo, hi)| (hi - lo).norm());
    if let Some(w) = unit_mismatch_warning(across, d, "the nominal diameter") {
        eprintln!("{w}");
    }
    let spinner = ctx.spinner("fitting the ball");
    let m = measure_ball(&cloud.points, Some(d))
        .map_err(|e| CliError::Usage(format!("{}: no ball measured: {e}", args.scan.display())))?;
    spinner.finish_and_clear();
    if args.json {
        print_json(&serde_json::json!({
            "scan": args.scan.display().to_string(),
            "n": m.n,
            "nominal_diameter": d,
            "center": [m.center.x, m.center.y, m.center.z],
            "diameter": m.diameter,
            "diameter_xyz": m.diameter_xyz,
            "form_error": m.form_error,
            "rms": m.rms,
            "scale_xyz": m.scale_xyz,
            "uncertainty": {
                "diameter": m.diameter_sigma,
                "diameter_xyz": m.diameter_xyz_sigma,
                "scale_xyz": m.scale_xyz_sigma,
            },
        }));
    } else {
        println!("{}: {} points, nominal diameter {d} µm", args.scan.display(), m.n);
        println!("{:<24} {:>14} {:>12} {:>10}", "", "measured", "deviation", "u (1σ)");
        println!(
            "{:<24} {:>14.4} {:>12.4} {:>10.4}",
            "diameter (sphere) µm",
            m.diameter,
            m.diameter - d,
            m.diameter_sigma
        );
        for (i, a) in ["x", "y", "z"].iter().enumerate() {
            println!(
                "{:<24} {:>14.4} {:>12.4} {:>10.4}",
                format!("diameter {a} µm"),
                m.diameter_xyz[i],
                m.diameter_xyz[i] - d,
                m.diameter_xyz_sigma[i]
            );
        }
        println!("{:<24} {:>14.4}", "sphericity µm", m.form_error);
        for (i, a) in ["x", "y", "z"].iter().enumerate() {
            println!(
                "{:<24} {:>14.7} {:>12.7} {:>10.7}",
                format!("scale factor {a}"),
                m.scale_xyz[i],
                m.scale_xyz[i] - 1.0,
                m.scale_xyz_sigma[i]
            );
        }
        println!("correct with: --scale {},{},{}", m.scale_xyz[0], m.scale_xyz[1], m.scale_xyz[2]);
    }
    Ok(())
}
