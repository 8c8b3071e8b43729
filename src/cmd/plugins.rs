//! `mesometry plugins` (under construction).
use crate::error::CliError;
use crate::output::Context;
use clap::Args;

/// Arguments of `mesometry plugins`.
#[derive(Debug, Args)]
pub struct PluginsArgs {}

/// Runs `mesometry plugins`.
pub fn run(_args: &PluginsArgs, _ctx: &Context) -> Result<(), CliError> {
    Err(CliError::Internal("not built yet".into()))
}
