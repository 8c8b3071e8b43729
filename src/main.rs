//! `mesometry` — measure manufactured micro-parts against their CAD models.
//!
//! The command line turns the library crates into one tool: every subcommand parses its
//! flags (clap), calls plain library functions, and turns errors into a message naming the
//! file and position, with exit code 2 for bad input and 1 for internal failures.
mod cmd;
mod error;
mod output;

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
    /// Build a built-in CAD model (the paper's LIGA gear, the calibration ball, a helical
    /// microspring) and write it as model JSON, or sample its surface into a point cloud.
    Model(cmd::model::ModelArgs),
    /// Read a model JSON or a point cloud and summarise it (faces, features, points,
    /// bounds); reports exactly what is wrong with a malformed file.
    Info(cmd::info::InfoArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let ctx = output::Context { quiet: cli.quiet };
    let result = match cli.command {
        Command::Model(args) => cmd::model::run(&args, &ctx),
        Command::Info(args) => cmd::info::run(&args, &ctx),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mesometry: error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
