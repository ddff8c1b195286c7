//! `evsil-plant`: the vehicle model as a process on the bench's CAN bus,
//! playing the MCU, BMS and ESC nodes.
//!
//! It reads `duration`, `[road]` and `[plant]` from the scenario file and runs
//! [`evsil_plant::PlantNode`] in lockstep (default, as the master that paces
//! the run) or real time. `evsil run` starts it.
//!
//! Exit status: 0 the scenario ended normally, 1 the run failed (the peer
//! fell silent, the bus closed), 2 a usage or set-up error.

use clap::Parser;
use evsil_node::{run_process, Role, ShellArgs};
use evsil_plant::PlantNode;
use evsil_scenario::NodeSource;
use std::path::PathBuf;
use std::process::ExitCode;

/// The evsil plant process (MCU, BMS, ESC).
#[derive(Parser, Debug)]
#[command(name = "evsil-plant", version, about, long_about = None)]
struct Args {
    /// Scenario file (TOML); its `duration`, [road] and [plant] sections set up the
    /// vehicle (see docs/plant.md). Without one: the seed's vehicle on a flat road.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Scenario length, s (overrides the scenario's `duration`). Without either
    /// the plant runs until stopped.
    #[arg(long)]
    duration: Option<f64>,
    /// Keep running when SOC reaches SOC_min (default: the run ends there).
    #[arg(long)]
    no_stop_at_soc_min: bool,
    /// SecOC key file (docs/secoc.md); replaces the scenario's [secoc] keys. Without either:
    /// the documented insecure test keys.
    #[arg(long, value_name = "FILE", env = "EVSIL_SECOC_KEYS", hide_env_values = true)]
    secoc_keys: Option<PathBuf>,
    #[command(flatten)]
    shell: ShellArgs,
}

fn load(args: &Args) -> Result<PlantNode, String> {
    let source = NodeSource::read_or_defaults(args.scenario.as_deref())
        .map_err(|e| e.to_string())?
        .with_secoc_keys(args.secoc_keys.as_deref());
    let mut cfg = source.plant_config(args.duration).map_err(|e| e.to_string())?;
    cfg.stop_at_soc_min = !args.no_stop_at_soc_min;
    PlantNode::new(cfg).map_err(|e| format!("{}: [plant]: {e}", source.origin()))
}

fn main() -> ExitCode {
    let _log = evsil_node::process::init_logging();
    let args: Args = match evsil_node::process::parse_args() {
        Ok(a) => a,
        Err(code) => return code,
    };
    let mut node = match load(&args) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("evsil-plant: {e}");
            return ExitCode::from(2);
        }
    };
    evsil_node::process::finish("evsil-plant", run_process(&mut node, Role::Master, &args.shell))
}
