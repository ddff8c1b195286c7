//! # evsil-run: a scenario end to end
//!
//! Resolves a scenario ([`resolve`]), runs it ([`execute`]) in one of three
//! ways, and writes its run directory (`bus.log`, `trace.csv`,
//! `summary.json`, plots, `report.md`):
//!
//! * **in process** ([`inproc`], `--bus mem`): both nodes in this process on
//!   the in-memory bus, virtual time;
//! * **two processes** ([`supervise`]): `evsil-plant` and `evsil-ecu` on a
//!   real bus, lockstep or real time, started, watched and stopped by
//!   [`launch`], the bus recorded by [`record`].
//!
//! The analysis of the recorded frames is `evsil_report`'s.

pub mod inproc;
pub mod launch;
pub mod preflight;
pub mod record;
pub mod resolve;
pub mod supervise;
pub mod timefmt;

pub use preflight::{check_out_dir, PreflightError};
pub use resolve::{kind_of, resolve, Resolved, MAX_DURATION_S};

use anyhow::{bail, Context, Result};
use evsil_node::protocol::Session;
use evsil_report::{self as report, Mode, NodeReport, RunMeta};
use std::path::PathBuf;

/// What a run's two sides reported and how it went, before the analysis.
pub(crate) struct Outcome {
    pub(crate) bus: String,
    pub(crate) wall_time_s: f64,
    /// Time in the in-process engine's tick loop, s (`--bus mem` only).
    pub(crate) engine_time_s: Option<f64>,
    pub(crate) reports: Vec<NodeReport>,
    pub(crate) failure: Option<String>,
    /// Stopped by SIGINT or SIGTERM before the scenario's end.
    pub(crate) interrupted: bool,
}

/// Clocking and transport of one run.
pub struct RunRequest<'a> {
    /// The scenario.
    pub resolved: &'a Resolved,
    /// The run directory.
    pub out: PathBuf,
    /// Lockstep, real time, or in process.
    pub mode: Mode,
    /// The bus URL (ignored for `Mode::Mem`).
    pub bus: String,
    /// SCHED_FIFO + mlockall in real time.
    pub rt: bool,
    /// Show a progress bar.
    pub interactive: bool,
}

/// What one run produced.
pub struct RunResult {
    /// The analysis (already written to the run directory).
    pub analysis: report::Analysis,
    /// Why the run failed, if a process died or stalled or the run was
    /// interrupted (also in the summary, which then does not pass).
    pub failure: Option<String>,
    /// Files written.
    pub written: Vec<PathBuf>,
}

/// The mode a `--bus` and `--realtime` pair asks for.
pub fn mode_for(bus: &str, realtime: bool) -> Result<Mode> {
    if bus == "mem" {
        if realtime {
            bail!("--bus mem runs both nodes in this process in virtual time: drop --realtime, or pick a real bus");
        }
        Ok(Mode::Mem)
    } else if realtime {
        Ok(Mode::Realtime)
    } else {
        Ok(Mode::Lockstep)
    }
}

/// Runs one resolved scenario and writes its run directory. The bus and the
/// free space (against the run's expected size) are checked first, before
/// the directory is created; whether `out` may be written over is the
/// caller's to check ([`check_out_dir`]: sweeps and validations write fresh
/// sub-directories of their own).
pub fn execute(req: &RunRequest<'_>) -> Result<RunResult> {
    let resolved = req.resolved;
    let out = &req.out;
    // Before the run directory exists: a refused run leaves nothing behind.
    preflight::check_bus(&req.bus, req.mode)?;
    preflight::check_disk_space(out, resolved.duration_s)?;
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create the run directory {}", out.display()))?;
    let scenario_path = out.join("scenario.toml");
    let text = toml::to_string_pretty(&resolved.doc.doc).context("cannot write the resolved scenario")?;
    std::fs::write(&scenario_path, &text)
        .with_context(|| format!("cannot write {}", scenario_path.display()))?;
    // The run's protocol session: a function of the scenario, so that a
    // lockstep run stays a pure function of it.
    let session = Session::of_scenario(&text);
    let outcome = match req.mode {
        Mode::Mem => inproc::run(resolved, out, session, req.interactive)?,
        _ => supervise::run(req, &scenario_path, session)?,
    };
    let meta = RunMeta {
        scenario: resolved.doc.name.clone(),
        kind: kind_of(resolved),
        mode: req.mode,
        bus: outcome.bus.clone(),
        wall_time_s: outcome.wall_time_s,
        engine_time_s: outcome.engine_time_s,
        target_kmh: resolved.target_kmh,
        criteria: resolved.criteria.clone(),
        session: Some(session),
        failure: outcome.failure.clone(),
        interrupted: outcome.interrupted,
    };
    let analysis = report::analyze_log(&out.join("bus.log"), &meta, &outcome.reports)
        .context("cannot analyse the run")?;
    let written = analysis.write(out).context("cannot write the results")?;
    Ok(RunResult { analysis, failure: outcome.failure, written })
}

/// A progress bar over the scenario's simulated seconds, when interactive.
pub(crate) fn progress_bar(interactive: bool, duration_s: f64) -> Option<indicatif::ProgressBar> {
    if !interactive {
        return None;
    }
    let bar = indicatif::ProgressBar::new(duration_s.max(1.0) as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} s simulated {msg}",
    ) {
        bar.set_style(style);
    }
    Some(bar)
}
