//! `evsil send` (to be written).

use std::process::ExitCode;

/// Arguments of `evsil send`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `evsil send`.
pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("evsil send is not implemented yet")
}
