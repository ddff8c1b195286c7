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
    let dirs = evsil_ecu::cycle::search::path_from_env();
    for (name, path) in list {
        let p = path.to_string_lossy().into_owned();
        match resolve(&p, &[]) {
            Ok(r) => {
                let desc = match r.doc.doc.get("description") {
                    Some(toml::Value::String(d)) => d.clone(),
                    _ => String::new(),
                };
                let cycle: evsil_ecu::config::CycleConfig =
                    r.doc.doc.get("cycle").and_then(|v| v.clone().try_into().ok()).unwrap_or_default();
                let (dist, vmax) = match cycle.load(&dirs) {
                    Ok(c) => {
                        // Distance of the part of the cycle the scenario drives.
                        let frac = (r.duration_s / c.end_time_s().max(1e-9)).min(1.0);
                        (
                            format!("{:.2} km", c.distance_m() * frac / 1000.0),
                            format!("{:.1} km/h", c.max_speed_kmh()),
                        )
                    }
                    Err(_) => ("-".into(), "-".into()),
                };
                let dist = if cycle.step_kmh.is_some() { "-".to_string() } else { dist };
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
