//! `mesometry fit` (under construction).
use crate::error::CliError;
use crate::output::Context;
use clap::Args;

/// Arguments of `mesometry fit`.
#[derive(Debug, Args)]
pub struct FitArgs {}

/// Runs `mesometry fit`.
pub fn run(_args: &FitArgs, _ctx: &Context) -> Result<(), CliError> {
    Err(CliError::Internal("not built yet".into()))
}
