//! `evsil-ecu`: the VCU under test as a process on the bench's CAN bus.
//!
//! It reads `[cycle]`, `[driver]` and `[vcu]` from the scenario file and runs
//! [`evsil_ecu::VcuNode`] in lockstep (default) or real time. `evsil run`
//! starts it; it can also be started by hand next to `evsil-plant`.
//!
//! Exit status: 0 the scenario ended normally, 1 the run failed (the peer
//! fell silent, the bus closed), 2 a usage or set-up error.

use clap::Parser;
use evsil_ecu::VcuNode;
use evsil_node::{run_process, Role, ShellArgs};
use evsil_scenario::NodeSource;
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
    /// SecOC key file (docs/secoc.md); replaces the scenario's [secoc] keys. Without either:
    /// the documented insecure test keys.
    #[arg(long, value_name = "FILE", env = "EVSIL_SECOC_KEYS", hide_env_values = true)]
    secoc_keys: Option<PathBuf>,
    #[command(flatten)]
    shell: ShellArgs,
}

fn load(path: Option<&Path>, keys: Option<&Path>) -> Result<VcuNode, String> {
    NodeSource::read_or_defaults(path).and_then(|s| s.with_secoc_keys(keys).vcu()).map_err(|e| e.to_string())
}

fn main() -> ExitCode {
    let _log = evsil_node::process::init_logging();
    let args: Args = match evsil_node::process::parse_args() {
        Ok(a) => a,
        Err(code) => return code,
    };
    let mut node = match load(args.scenario.as_deref(), args.secoc_keys.as_deref()) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("evsil-ecu: {e}");
            return ExitCode::from(2);
        }
    };
    evsil_node::process::finish("evsil-ecu", run_process(&mut node, Role::Follower, &args.shell))
}
