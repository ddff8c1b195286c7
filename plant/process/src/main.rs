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
use evsil_plant::{PlantNode, PlantNodeConfig, PlantSection, RoadConfig};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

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
    #[command(flatten)]
    shell: ShellArgs,
}

/// The parts of a scenario the plant reads (other sections belong to others).
#[derive(Debug, Default, serde::Deserialize)]
struct PlantView {
    duration: Option<f64>,
    #[serde(default)]
    road: RoadConfig,
    #[serde(default)]
    plant: PlantSection,
}

fn load(args: &Args) -> Result<PlantNode, String> {
    let (view, dir) = match &args.scenario {
        None => (PlantView::default(), PathBuf::from(".")),
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?;
            let view: PlantView = toml::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
            (view, p.parent().map(Path::to_path_buf).unwrap_or_default())
        }
    };
    let params = view.plant.load(&dir).map_err(|e| e.to_string())?;
    let road = view.road.build().map_err(|e| e.to_string())?;
    let mut cfg = PlantNodeConfig::new(params, road);
    let duration = args.duration.or(view.duration);
    if let Some(d) = duration {
        if !(d.is_finite() && d > 0.0) {
            return Err(format!("duration = {d}: must be a positive number of seconds"));
        }
        cfg.duration = Some(Duration::from_secs_f64(d));
    }
    cfg.stop_at_soc_min = !args.no_stop_at_soc_min;
    PlantNode::new(cfg).map_err(|e| e.to_string())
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
