//! `evsil dump` (to be written).

use std::process::ExitCode;

/// Arguments of `evsil dump`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `evsil dump`.
pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("evsil dump is not implemented yet")
}
