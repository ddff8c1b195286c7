//! `evsil validate`: the seed document's experiments, against the
//! prototype's measured figures.

use anyhow::{Context, Result};
use evsil_report::Summary;
use evsil_run::timefmt;
use evsil_run::{execute, mode_for, resolve, RunRequest};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `evsil validate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The bus (as for `evsil run`; `mem` runs everything in this process).
    #[arg(long, default_value = "auto", env = "EVSIL_BUS")]
    pub bus: String,
    /// Where the runs and validation.md go (default runs/validate-<UTC time>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// No progress bars.
    #[arg(long, short)]
    pub quiet: bool,
    /// Write into an --out that holds files (an earlier validation): its runs are replaced.
    #[arg(long)]
    pub force: bool,
}

/// The bundled scenario file of an experiment: the checkout's own, never a
/// copy of the same name earlier on `EVSIL_SCENARIO_PATH` or in `./scenarios`
/// (a user's variant would be validated against the prototype's figures).
fn bundled(name: &str) -> String {
    let file = evsil_scenario::repo_root().map(|r| r.join("scenarios").join(format!("{name}.toml")));
    match file.filter(|f| f.is_file()) {
        Some(f) => f.to_string_lossy().into_owned(),
        None => {
            tracing::warn!("{name}: this evsil runs outside its checkout; validating {name} as the scenario path finds it");
            name.to_string()
        }
    }
}

/// The experiments: scenario and why.
const RUNS: &[&str] = &["accel-50", "accel-250", "hill-30", "hill-31", "nedc", "nedc-kp001"];

struct Row {
    /// The experiment it is measured in: a row of a run that did not pass fails.
    run: &'static str,
    metric: &'static str,
    seed: &'static str,
    prototype: &'static str,
    target: &'static str,
    value: String,
    /// None: reported only.
    pass: Option<bool>,
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}")).unwrap_or_else(|| "-".into())
}

/// Runs the experiments and prints the table; exit 0 only when every target holds.
pub fn run(args: Args) -> Result<ExitCode> {
    let mode = mode_for(&args.bus, false)?;
    let out = args.out.clone().unwrap_or_else(|| evsil_run::default_dir("validate"));
    evsil_run::preflight::check_out_dir(&out, args.force)?;
    // A bad --bus is refused before anything is created.
    evsil_run::preflight::check_bus(&args.bus, mode)?;
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    // An earlier validation's table must not stand beside runs this one replaces.
    let table_path = out.join("validation.md");
    if table_path.is_file() {
        std::fs::remove_file(&table_path)
            .with_context(|| format!("cannot remove the earlier {}", table_path.display()))?;
    }
    let interactive = !args.quiet && std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut results: Vec<(&str, Summary, Option<String>)> = Vec::new();
    let mut aborted: Option<(&str, evsil_run::RunError)> = None;
    for name in RUNS {
        if let Some(sig) = evsil_run::stop_signal() {
            // The experiment in hand was written as interrupted; no more start.
            eprintln!(
                "evsil validate: INTERRUPTED by {sig} before {name}: {} of {} experiments ran, in {}",
                results.len(),
                RUNS.len(),
                out.display()
            );
            return Ok(ExitCode::from(1));
        }
        let resolved = resolve(&bundled(name), &[])?;
        eprintln!(
            "evsil validate: {name} ({}, {} s, {})",
            resolved.doc.path.display(),
            resolved.duration_s,
            mode.name()
        );
        let req = RunRequest {
            resolved: &resolved,
            out: out.join(name),
            mode,
            bus: args.bus.clone(),
            rt: false,
            interactive,
            keep: evsil_run::Keep::All,
            build: Some(crate::VERSION),
        };
        // An experiment that cannot run (no space left, a node program
        // missing) ends the validation, with the table of what ran and the
        // error named in it.
        let r = match execute(&req) {
            Ok(r) => r,
            Err(e) => {
                aborted = Some((name, e));
                break;
            }
        };
        // Not only the launcher's account: a run whose log ends early or that
        // failed its own `[pass]` (log_complete, duration_completed) measured
        // nothing a target can rest on.
        let why = r.analysis.summary.why_not_passed();
        results.push((name, r.analysis.summary, why));
    }
    let (rows, mut failures) = table(&results);
    if let Some((name, e)) = &aborted {
        let not_run = RUNS.iter().skip_while(|r| *r != name).copied().collect::<Vec<_>>().join(", ");
        failures.push(format!("{name}: could not run: {} (not run: {not_run})", evsil_run::error_chain(e)));
    }
    let all_pass = failures.is_empty() && rows.iter().all(|r| r.pass != Some(false));
    let mut md = String::new();
    let _ = writeln!(md, "# evsil validation against the seed\n");
    let _ = writeln!(
        md,
        "Runs: {} ({}; bus {}), {}. Each run's report is in its folder.\n",
        RUNS.join(", "),
        mode.name(),
        args.bus,
        timefmt::iso_utc(timefmt::now_secs())
    );
    let _ =
        writeln!(md, "| metric | seed simulation | prototype test | target for evsil | evsil | verdict |");
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for r in &rows {
        let verdict = match r.pass {
            Some(true) => "ok",
            Some(false) => "**FAIL**",
            None => "reported",
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {verdict} |",
            r.metric, r.seed, r.prototype, r.target, r.value
        );
    }
    if !failures.is_empty() {
        let _ = writeln!(md, "\nRuns that did not pass (their targets cannot hold):\n");
        for f in &failures {
            let _ = writeln!(md, "- {f}");
        }
    }
    let _ =
        writeln!(md, "\n{}", if all_pass { "Every target holds." } else { "**Some targets do not hold.**" });
    print!("{md}");
    std::fs::write(&table_path, &md).with_context(|| format!("cannot write {}", table_path.display()))?;
    eprintln!("evsil validate: wrote {}", table_path.display());
    if let Some((name, e)) = aborted {
        return Err(anyhow::Error::from(e).context(format!("evsil validate: {name} could not run")));
    }
    Ok(if all_pass { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// The targets' rows and the runs that did not pass (`experiment: why`). A
/// row measured in a run that did not pass fails, whatever its value: an
/// incomplete log or a run ended early can look like a target met (hill-31's
/// "not reached").
fn table(results: &[(&str, Summary, Option<String>)]) -> (Vec<Row>, Vec<String>) {
    let get = |n: &str| results.iter().find(|(name, _, _)| *name == n).map(|(_, s, f)| (s, f.clone()));
    let mut rows = Vec::new();
    let mut failures = Vec::new();
    for (name, _, f) in results {
        if let Some(f) = f {
            failures.push(format!("{name}: {f}"));
        }
    }
    if let Some((s, _)) = get("accel-50") {
        let t = s.t_0_50_s;
        rows.push(Row {
            run: "accel-50",
            metric: "0-50 km/h (s)",
            seed: "3.5",
            prototype: "3.1",
            target: "3.1 +/- 0.2",
            value: num(t, 2),
            pass: Some(t.is_some_and(|t| (t - 3.1).abs() <= 0.2)),
        });
    }
    if let Some((s, _)) = get("accel-250") {
        let v = s.v_max_kmh;
        rows.push(Row {
            run: "accel-250",
            metric: "maximum speed (km/h)",
            seed: "190",
            prototype: "180",
            target: "180 +/- 2",
            value: num(v, 1),
            pass: Some(v.is_some_and(|v| (v - 180.0).abs() <= 2.0)),
        });
    }
    if let Some((s, _)) = get("hill-30") {
        let reached = s.target_reached == Some(true);
        rows.push(Row {
            run: "hill-30",
            metric: "100 km/h on 30 % grade",
            seed: "achievable (about 45 s)",
            prototype: "achievable",
            target: "reached (within 0.5 km/h)",
            value: if reached {
                // "Reached" is within 0.5 km/h (TARGET_TOLERANCE_KMH): a P-only driver
                // settles just below its target.
                format!("reached in {} s (v_max {} km/h)", num(s.t_target_s, 1), num(s.v_max_kmh, 1))
            } else {
                format!("not reached (v_max {} km/h)", num(s.v_max_kmh, 2))
            },
            pass: Some(reached),
        });
    }
    if let Some((s, _)) = get("hill-31") {
        let reached = s.target_reached == Some(true);
        rows.push(Row {
            run: "hill-31",
            metric: "100 km/h on 31 % grade",
            seed: "not held",
            prototype: "-",
            target: "not reached",
            value: if reached {
                format!("reached in {} s", num(s.t_target_s, 1))
            } else {
                format!("not reached (v_max {} km/h)", num(s.v_max_kmh, 2))
            },
            pass: Some(!reached && s.target_reached.is_some()),
        });
    }
    let rms5 = get("nedc").and_then(|(s, _)| s.speed_rms_error_kmh);
    if get("nedc").is_some() {
        rows.push(Row {
            run: "nedc",
            metric: "NEDC speed tracking, Kp 5 Ki 0 (RMS error, km/h)",
            seed: "good",
            prototype: "-",
            target: "RMS error <= 1 km/h",
            value: num(rms5, 3),
            pass: Some(rms5.is_some_and(|r| r <= 1.0)),
        });
    }
    if let Some((s, _)) = get("nedc-kp001") {
        let rms = s.speed_rms_error_kmh;
        let ratio = match (rms, rms5) {
            (Some(a), Some(b)) if b > 0.0 => Some(a / b),
            _ => None,
        };
        rows.push(Row {
            run: "nedc-kp001",
            metric: "NEDC speed tracking, Kp 0.01 (RMS error, km/h)",
            seed: "poor",
            prototype: "-",
            target: "RMS error >= 3 x the Kp 5 value",
            value: format!("{} ({} x)", num(rms, 3), num(ratio, 0)),
            pass: Some(ratio.is_some_and(|r| r >= 3.0)),
        });
    }
    if let Some((s, _)) = get("accel-50") {
        rows.push(Row {
            run: "accel-50",
            metric: "throttle at 50 km/h cruise (%)",
            seed: "about 4",
            prototype: "-",
            target: "reported",
            value: num(s.throttle_at_target_pct, 1),
            pass: None,
        });
    }
    if let Some((s, _)) = get("accel-250") {
        rows.push(Row {
            run: "accel-250",
            metric: "0-100 km/h (s)",
            seed: "about 12",
            prototype: "-",
            target: "reported",
            value: num(s.t_0_100_s, 2),
            pass: None,
        });
    }
    for r in &mut rows {
        if results.iter().any(|(name, _, why)| *name == r.run && why.is_some()) {
            r.pass = Some(false);
            r.value.push_str(" (run did not pass)");
        }
    }
    (rows, failures)
}

#[cfg(test)]
mod tests {
    use super::*;
    use evsil_report::{Mode, RunMeta};

    /// The summary of a run whose log ends early (no tick at all).
    fn incomplete(name: &str) -> Summary {
        evsil_report::analyze(Vec::new(), &RunMeta::new(name, Mode::Mem, "mem"), &[]).summary
    }

    #[test]
    fn a_hill_31_that_did_not_complete_fails_its_row_not_passes_it_as_not_reached() {
        let mut s = incomplete("hill-31");
        // What an incomplete run can look like: the target not reached.
        s.target_reached = Some(false);
        let why = s.why_not_passed();
        assert!(why.as_deref().is_some_and(|w| w.contains("did not complete")), "{why:?}");
        let (rows, failures) = table(&[("hill-31", s, why)]);
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].pass, Some(false));
        assert!(rows[0].value.ends_with("(run did not pass)"), "{}", rows[0].value);
        assert_eq!(failures.len(), 1);
        assert!(failures[0].starts_with("hill-31: the run did not complete"), "{failures:?}");
    }

    #[test]
    fn a_run_that_failed_its_own_criteria_is_named_with_them() {
        let mut s = incomplete("hill-31");
        s.failure = None;
        s.target_reached = Some(false);
        s.pass = false;
        s.criteria = vec![evsil_report::Verdict {
            metric: "duration_completed",
            value: evsil_report::MetricValue::Bool(false),
            limit: evsil_report::Expect::Equals { equals: evsil_report::MetricValue::Bool(true) },
            pass: false,
        }];
        let why = s.why_not_passed();
        let (rows, failures) = table(&[("hill-31", s, why)]);
        assert_eq!(rows[0].pass, Some(false));
        assert_eq!(failures, ["hill-31: 1 of 1 criteria failed: duration_completed = false (wanted = true)"]);
    }
}
