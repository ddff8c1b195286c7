//! `evsil codec` (to be written).

use std::process::ExitCode;

/// Arguments of `evsil codec`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `evsil codec`.
pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("evsil codec is not implemented yet")
}
