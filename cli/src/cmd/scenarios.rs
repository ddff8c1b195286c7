//! `evsil scenarios`: what `evsil run` can run.

use evsil_run::resolve;

use std::process::ExitCode;

/// Arguments of `evsil scenarios`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Lists the scenarios on the search path with duration, distance and top
/// target speed; ones that cannot run here (a cycle table not on the cycle
/// path) say why.
pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    let list = evsil_scenario::list();
    if list.is_empty() {
        eprintln!("no scenarios found (searched: scenarios/, EVSIL_SCENARIO_PATH)");
        return Ok(ExitCode::from(2));
    }
    println!("{:<12} {:>10} {:>10} {:>10}  description", "scenario", "duration", "distance", "max speed");
    // Listing resolves each scenario (its nodes too) but runs nothing: no key warning.
    evsil_dbc::secoc::KeySet::mute_insecure_warning();
    for (name, path) in list {
        let p = path.to_string_lossy().into_owned();
        match resolve(&p, &[]) {
            Ok(r) => {
                let desc = match r.doc.doc.get("description") {
                    Some(toml::Value::String(d)) => d.clone(),
                    _ => String::new(),
                };
                // What the scenario drives: its cycle up to its duration (a
                // shortened NEDC is its urban part, not a fraction of the whole).
                let (dist_m, vmax) = r.cycle.window(r.duration_s);
                let vmax = format!("{vmax:.1} km/h");
                let dist = if r.target_kmh.is_some() {
                    "-".to_string()
                } else {
                    format!("{:.2} km", dist_m / 1000.0)
                };
                println!("{name:<12} {:>8.0} s {dist:>10} {vmax:>10}  {desc}", r.duration_s);
            }
            Err(e) => {
                let e = anyhow::Error::from(e);
                println!("{name:<12} {:>10} {:>10} {:>10}  unavailable: {e:#}", "-", "-", "-")
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
