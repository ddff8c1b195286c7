//! `evsil-ecu`: the VCU under test as a process on the bench's CAN bus.
//!
//! It reads `[cycle]`, `[driver]` and `[vcu]` from the scenario file and runs
//! [`evsil_ecu::VcuNode`] in lockstep (default) or real time. `evsil run`
//! starts it; it can also be started by hand next to `evsil-plant`.
//!
//! Exit status: 0 the scenario ended normally, 1 the run failed (the peer
//! fell silent, the bus closed), 2 a usage or set-up error.

use clap::Parser;
use evsil_ecu::config::{CycleConfig, DriverConfig, VcuConfig};
use evsil_ecu::cycle::search;
use evsil_ecu::VcuNode;
use evsil_node::{run_process, Role, ShellArgs, ShellError};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The evsil VCU (vehicle control unit) process.
#[derive(Parser, Debug)]
#[command(name = "evsil-ecu", version, about, long_about = None)]
struct Args {
    /// Scenario file (TOML); its [cycle], [driver] and [vcu] sections calibrate the VCU
    /// (see docs/vcu.md). Without one: NEDC with the seed's calibration (Kp 5, Ki 0).
    #[arg(long)]
    scenario: Option<PathBuf>,
    #[command(flatten)]
    shell: ShellArgs,
}

/// The parts of a scenario the VCU reads (other sections belong to others).
#[derive(Debug, Default, serde::Deserialize)]
struct VcuView {
    #[serde(default)]
    cycle: CycleConfig,
    #[serde(default)]
    driver: DriverConfig,
    #[serde(default)]
    vcu: VcuConfig,
}

fn load(path: Option<&Path>) -> Result<VcuNode, String> {
    let (mut view, dir) = match path {
        None => (VcuView::default(), PathBuf::from(".")),
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?;
            let view: VcuView = toml::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
            (view, p.parent().map(Path::to_path_buf).unwrap_or_default())
        }
    };
    if let Some(cp) = view.cycle.path.as_mut() {
        if cp.is_relative() {
            *cp = dir.join(&*cp);
        }
    }
    let cycle = view.cycle.load(&search::path_from_env()).map_err(|e| e.to_string())?;
    VcuNode::new(cycle, &view.driver, &view.vcu).map_err(|e| e.to_string())
}

fn main() -> ExitCode {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { ExitCode::from(2) } else { ExitCode::SUCCESS };
        }
    };
    let mut node = match load(args.scenario.as_deref()) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("evsil-ecu: {e}");
            return ExitCode::from(2);
        }
    };
    match run_process(&mut node, Role::Follower, &args.shell) {
        Ok(r) => {
            eprintln!(
                "evsil-ecu: {} ticks, {} frames sent, {} received, {} rejected by E2E ({})",
                r.ticks, r.frames_sent, r.frames_received, r.e2e_rejected, r.exit_reason
            );
            ExitCode::SUCCESS
        }
        Err(ShellError::Failed { error, report }) => {
            eprintln!("evsil-ecu: {error} (after {} ticks)", report.ticks);
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("evsil-ecu: {e}");
            ExitCode::from(2)
        }
    }
}
