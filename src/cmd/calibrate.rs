//! `mesometry calibrate` (under construction).
use crate::error::CliError;
use crate::output::Context;
use clap::Args;

/// Arguments of `mesometry calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {}

/// Runs `mesometry calibrate`.
pub fn run(_args: &CalibrateArgs, _ctx: &Context) -> Result<(), CliError> {
    Err(CliError::Internal("not built yet".into()))
}
