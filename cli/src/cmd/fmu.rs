//! `evsil fmu`: the plant or the VCU as a co-simulation FMU (glue around
//! `evsil_fmu`).

use anyhow::Context;
use evsil_dbc::network::Side;
use evsil_fmu::{ExportSpec, FmiVersion};
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `evsil fmu`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Write the plant or the VCU as an FMI 2.0 or 3.0 co-simulation FMU (see docs/fmi.md).
    Export(ExportArgs),
    /// The plant's reference trace for a torque profile, from the library (for the FMU tests).
    #[command(hide = true)]
    Reference(ReferenceArgs),
}

fn side(s: &str) -> Result<Side, String> {
    Side::from_name(s).ok_or_else(|| format!("{s:?}: plant or vcu"))
}

fn version(s: &str) -> Result<FmiVersion, String> {
    s.parse::<u32>().ok().and_then(FmiVersion::from_major).ok_or_else(|| format!("{s:?}: 2 or 3"))
}

#[derive(clap::Args, Debug)]
struct ExportArgs {
    /// plant or vcu.
    #[arg(value_parser = side)]
    side: Side,
    /// FMI version: 2 or 3.
    #[arg(long = "fmi", default_value = "2", value_parser = version)]
    version: FmiVersion,
    /// Scenario (name or file) whose values become the parameters' start values; default: the defaults (NEDC, seed vehicle).
    #[arg(long)]
    scenario: Option<String>,
    /// Override a value of the --scenario first (as `evsil run --set`); needs
    /// --scenario (`--scenario nedc --set plant.CVW=2000` for the defaults' vehicle, heavier).
    #[arg(long, requires = "scenario")]
    set: Vec<String>,
    /// The FMU to write.
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct ReferenceArgs {
    /// CSV with a header and columns time,MotorTorqueReq: one row per 10 ms tick.
    #[arg(long)]
    input: PathBuf,
    /// Scenario (name or file) for the plant.
    #[arg(long)]
    scenario: Option<String>,
    /// CSV written: time,speed_kmh,VehicleSpeed.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `evsil fmu`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        Command::Export(a) => export(a),
        Command::Reference(a) => reference(a),
    }
}

/// The scenario's name and text (none: the defaults).
fn scenario_text(spec: Option<&str>, sets: &[String]) -> anyhow::Result<(String, String)> {
    match spec {
        // clap refuses --set without --scenario (`requires`).
        None if sets.is_empty() => Ok(("defaults".into(), String::new())),
        None => anyhow::bail!("--set needs --scenario (e.g. --scenario nedc --set {})", sets.join(" --set ")),
        Some(s) => {
            // Checked as `evsil run` checks it (both nodes built, values in
            // range, key and cycle files read), so an FMU never carries a
            // scenario that would not run; its paths made absolute, so the
            // FMU reads the key file (and a cycle file) from where it names them.
            let doc = evsil_run::resolve(s, sets)?.doc;
            let text = toml::to_string(&doc.doc).context("cannot write the scenario back as TOML")?;
            Ok((doc.name, text))
        }
    }
}

fn export(a: ExportArgs) -> anyhow::Result<ExitCode> {
    let exe = std::env::current_exe().context("cannot locate the evsil executable")?;
    let library = exe.with_file_name(evsil_fmu::package::CDYLIB_NAME);
    let (scenario_name, scenario) = scenario_text(a.scenario.as_deref(), &a.set)?;
    let spec = ExportSpec { side: a.side, version: a.version, scenario_name, scenario, library };
    let done = evsil_fmu::export(&spec, &a.out)?;
    println!(
        "wrote {} (FMI {}, {}, {} variables, token {})",
        a.out.display(),
        a.version.attr(),
        done.model_name,
        done.variables,
        done.token
    );
    Ok(ExitCode::SUCCESS)
}

fn reference(a: ReferenceArgs) -> anyhow::Result<ExitCode> {
    let text =
        std::fs::read_to_string(&a.input).with_context(|| format!("cannot read {}", a.input.display()))?;
    let mut torque = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1) {
        let col = line
            .split(',')
            .nth(1)
            .with_context(|| format!("{}:{}: no second column", a.input.display(), n + 1))?;
        torque.push(
            col.trim()
                .parse::<f64>()
                .with_context(|| format!("{}:{}: not a number", a.input.display(), n + 1))?,
        );
    }
    let source = match a.scenario.as_deref() {
        None => evsil_scenario::NodeSource::defaults(),
        Some(s) => evsil_scenario::NodeSource::from_doc(&evsil_scenario::load(s, &[])?)?,
    };
    let (keys, _) = source.secoc()?;
    let rows = evsil_fmu::reference::plant_trace(source.plant(None)?, &keys, &torque)?;
    let mut out = String::from("time,speed_kmh,VehicleSpeed\n");
    for r in rows {
        out.push_str(&format!("{:?},{:?},{:?}\n", r.time_s, r.speed_kmh, r.vehicle_speed));
    }
    std::fs::write(&a.out, out).with_context(|| format!("cannot write {}", a.out.display()))?;
    Ok(ExitCode::SUCCESS)
}
