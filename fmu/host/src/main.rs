//! `evsil-fmu-host`: a co-simulation FMU as the plant or the VCU on the bench's bus.
//!
//! `evsil run SCENARIO --vcu fmu:PATH[,map=FILE]` (or `--plant`) starts it as
//! `evsil-fmu-host --side vcu|plant --fmu PATH [--map FILE]` with the node
//! arguments `evsil-ecu` and `evsil-plant` get; it can be started by hand the
//! same way. The FMU is loaded, checked against the mapping and instantiated
//! before the bus is opened, so a bad FMU fails at once.
//!
//! Exit status: 0 the scenario ended normally, 1 the run failed (the FMU
//! failed a call, the peer fell silent), 2 a usage or set-up error (a bad FMU
//! or mapping), 3 the FMU crashed.

use clap::Parser;
use evsil_dbc::network::Side;
use evsil_fmu_host::{Fmu, FmuReport, HostConfig, HostNode, Mapping};
use evsil_node::{run_process, Role, ShellArgs};
use evsil_scenario::NodeSource;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// Hosts a co-simulation FMU (FMI 2.0 or 3.0) as a node of the evsil bench.
#[derive(Parser, Debug)]
#[command(name = "evsil-fmu-host", version, about, long_about = None)]
struct Args {
    /// The side the FMU plays: vcu or plant.
    #[arg(long, value_parser = side)]
    side: Side,
    /// The .fmu file.
    #[arg(long)]
    fmu: PathBuf,
    /// Mapping file (TOML, see docs/fmi.md); default: signals and variables by name.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Scenario file: its duration (plant side) and drive cycle (VCU side: bench.target_speed_kmh).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Scenario length, s (plant side; overrides the scenario's).
    #[arg(long)]
    duration: Option<f64>,
    /// SecOC key file (docs/secoc.md); replaces the scenario's [secoc] keys. Without either:
    /// the documented insecure test keys. The host authenticates (VCU) or verifies (plant)
    /// for the FMU.
    #[arg(long, value_name = "FILE", env = "EVSIL_SECOC_KEYS", hide_env_values = true)]
    secoc_keys: Option<PathBuf>,
    #[command(flatten)]
    shell: ShellArgs,
}

fn side(s: &str) -> Result<Side, String> {
    Side::from_name(s).ok_or_else(|| format!("{s:?}: vcu or plant"))
}

fn load(args: &Args) -> Result<HostNode, String> {
    let source = NodeSource::read_or_defaults(args.scenario.as_deref())
        .map_err(|e| e.to_string())?
        .with_secoc_keys(args.secoc_keys.as_deref());
    // The same keys and receive settings as the native nodes'.
    let (keys, secoc) = source.secoc().map_err(|e| e.to_string())?;
    let mut cfg = HostConfig { exit_on_error: true, secoc_keys: Some(keys), secoc, ..HostConfig::default() };
    match args.side {
        Side::Plant => {
            let pc = source.plant_config(args.duration).map_err(|e| e.to_string())?;
            cfg.duration = pc.duration;
            cfg.e2e = pc.e2e;
        }
        Side::Vcu => {
            let vcu = source.vcu().map_err(|e| e.to_string())?;
            cfg.cycle = Some(vcu.vcu().cycle().clone());
            // The same receive policy as the native VCU's (its calibration).
            let cal = vcu.vcu().calibration();
            cfg.e2e = evsil_dbc::e2e::E2eConfig {
                max_delta_counter: cal.max_delta_counter,
                timeout_cycles: cal.timeout_cycles,
            };
            cfg.duration = args.duration.filter(|d| d.is_finite() && *d > 0.0).map(Duration::from_secs_f64);
        }
    }
    let fmu = Fmu::load(&args.fmu, args.side.name()).map_err(|e| e.to_string())?;
    let mapping =
        Mapping::resolve(args.side, &args.fmu.display().to_string(), &fmu.description, args.map.as_deref())
            .map_err(|e| e.to_string())?;
    for v in &mapping.unfed_inputs {
        tracing::warn!(
            "FMU input {v}: nothing feeds it (not a signal the {} reads); it keeps its start value",
            args.side.name()
        );
    }
    HostNode::new(args.side, fmu, mapping, cfg).map_err(|e| e.to_string())
}

/// Adds the FMU to the report `run_process` wrote.
fn annotate_report(args: &Args, node: &HostNode) {
    let Some(path) = &args.shell.report else { return };
    let Ok(text) = std::fs::read_to_string(path) else { return };
    let Ok(mut v) = serde_json::from_str::<serde_json::Value>(&text) else { return };
    let (Some(obj), Ok(fmu)) = (v.as_object_mut(), serde_json::to_value(FmuReport::of(node))) else { return };
    obj.insert("fmu".into(), fmu);
    match serde_json::to_string_pretty(&v) {
        Ok(s) => {
            if let Err(e) = std::fs::write(path, s) {
                tracing::error!("cannot write the report {}: {e}", path.display());
            }
        }
        Err(e) => tracing::error!("cannot write the report: {e}"),
    }
}

fn main() -> ExitCode {
    let _log = evsil_node::process::init_logging();
    let args: Args = match evsil_node::process::parse_args() {
        Ok(a) => a,
        Err(code) => return code,
    };
    evsil_fmu_host::import::crash_guard();
    let mut node = match load(&args) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("evsil-fmu-host: {e}");
            return ExitCode::from(2);
        }
    };
    let role = match args.side {
        Side::Plant => Role::Master,
        Side::Vcu => Role::Follower,
    };
    tracing::info!(fmu = node.fmu().label(), "hosting");
    let result = run_process(&mut node, role, &args.shell);
    annotate_report(&args, &node);
    if let Some(e) = node.error() {
        eprintln!("evsil-fmu-host: {e}");
        return ExitCode::from(1);
    }
    evsil_node::process::finish("evsil-fmu-host", result)
}
