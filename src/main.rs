//! `mesometry` — measure manufactured micro-parts against their CAD models.
//!
//! The command line turns the library crates into one tool: every subcommand parses its
//! flags (clap), calls plain library functions, and turns errors into a message naming the
//! file and position, with exit code 2 for bad input and 1 for internal failures.
mod cmd;
mod dynamic;
mod error;
mod output;
mod report;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Measure manufactured micro-parts (LIGA gears, springs, calibration balls) against
/// their CAD models.
#[derive(Debug, Parser)]
#[command(name = "mesometry", version, about, long_about = None)]
struct Cli {
    /// Hide progress bars.
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The whole pipeline on the paper's gear as built: simulate its DVI scan, extract the
    /// surface, register onto the nominal gear from an unknown pose, and show the measured
    /// deviations beside the injected truth; writes the report.
    Demo(cmd::demo::DemoArgs),
    /// Build a built-in CAD model (the paper's LIGA gear, the calibration ball, a helical
    /// microspring) and write it as model JSON, or sample its surface into a point cloud.
    Model(cmd::model::ModelArgs),
    /// Read a model JSON or a point cloud and summarise it (faces, features, points,
    /// bounds); reports exactly what is wrong with a malformed file.
    Info(cmd::info::InfoArgs),
    /// The virtual DVI instrument: render a model in a pose into a stack of block-face
    /// sections (reflection mode: bright saturated part, dark embedding, partial-volume
    /// edges, blur, noise, optional voids, particles and artefacts) with its truth file.
    Simulate(cmd::simulate::SimulateArgs),
    /// A section stack to a surface point cloud in µm: stuck-pixel repair, section-shift
    /// correction, averaging to cubic voxels, seeded threshold segmentation, particle
    /// removal, binary-edge or sub-voxel surface, interior voids.
    Extract(cmd::extract::ExtractArgs),
    /// Align a point cloud to a model's exact surfaces (coarse from any pose, then least
    /// squares on the point-to-surface distance) and print the transform.
    Register(cmd::register::RegisterArgs),
    /// Register a scan (cloud or stack) onto the nominal model, map the deviations and
    /// write the report (JSON, HTML, error maps, deviations.ply, features.csv).
    Compare(cmd::compare::CompareArgs),
    /// Least-squares (Gaussian) fit of one geometric element — plane, line, circle, sphere,
    /// cylinder or cone — to a point cloud (XYZ, PLY, NIST .ds), with its form error.
    Fit(cmd::fit::FitArgs),
    /// Calibrate the instrument from a scan of a ball of known diameter: diameter overall
    /// and along x, y, z, form error, and the per-axis scale factors that correct it.
    Calibrate(cmd::calibrate::CalibrateArgs),
    /// List the analyses and model importers: built in, and loaded with --plugin PATH.
    Plugins(cmd::plugins::PluginsArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let ctx = output::Context { quiet: cli.quiet };
    let result = match cli.command {
        Command::Demo(args) => cmd::demo::run(&args, &ctx),
        Command::Model(args) => cmd::model::run(&args, &ctx),
        Command::Info(args) => cmd::info::run(&args, &ctx),
        Command::Simulate(args) => cmd::simulate::run(&args, &ctx),
        Command::Extract(args) => cmd::extract::run(&args, &ctx),
        Command::Register(args) => cmd::register::run(&args, &ctx),
        Command::Compare(args) => cmd::compare::run(&args, &ctx),
        Command::Fit(args) => cmd::fit::run(&args, &ctx),
        Command::Calibrate(args) => cmd::calibrate::run(&args, &ctx),
        Command::Plugins(args) => cmd::plugins::run(&args, &ctx),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mesometry: error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
