//! `evsil run SCENARIO`: the main job.
//!
//! Loads and checks the scenario, starts `evsil-ecu` and `evsil-plant` as two
//! processes on the bus (or both in this process with `--bus mem`), records
//! the bus, waits for the scenario's end (or the plant's SOC_min stop), stops
//! both, and writes the run directory: `bus.log`, `trace.csv`,
//! `summary.json`, plots and `report.md`.
//!
//! Exit status: 0 the run completed and met the scenario's pass criteria;
//! 1 the criteria failed or a process died (the run directory still holds
//! what was recorded); 2 usage or set-up errors.

use crate::launch::{sibling, Proc};
use crate::record::{Recorder, RecorderConfig, WINDOW};
use crate::report::{self, Mode, NodeReport, RunMeta};
use crate::scenario::{self, ScenarioDoc};
use crate::timefmt;
use anyhow::{bail, Context, Result};
use evsil_bus::BusUrl;
use evsil_dbc::log::candump::Writer;
use evsil_ecu::config::{CycleConfig, DriverConfig, VcuConfig};
use evsil_node::clock::monotonic_ns;
use evsil_plant::{PlantNode, PlantNodeConfig, PlantSection, RoadConfig};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use toml::Value;

/// Arguments of `evsil run`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A scenario name from `evsil scenarios` (scenarios/NAME.toml) or a path to a scenario TOML.
    pub scenario: String,
    /// Tick on the wall clock (10 ms per tick) instead of lockstep virtual time.
    #[arg(long)]
    pub realtime: bool,
    /// The bus: socketcan:IFACE, udp, udp:GROUP:PORT, mem (both nodes in this process),
    /// auto (vcan0 if it exists, else udp).
    #[arg(long, default_value = "auto", env = "EVSIL_BUS")]
    pub bus: String,
    /// The run directory (default runs/<scenario>-<UTC time>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override a scenario or parameter value, e.g. --set duration=20 --set driver.kp=0.01
    /// --set plant.SOCIni=80 (repeatable).
    #[arg(long = "set", short = 's', value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Real time: ask for SCHED_FIFO and mlockall in both nodes.
    #[arg(long)]
    pub rt: bool,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

/// A scenario checked and resolved for running.
pub struct Resolved {
    /// The scenario document with the duration and absolute paths filled in.
    pub doc: ScenarioDoc,
    /// Scenario length, s.
    pub duration_s: f64,
    /// Target speed of step scenarios, km/h.
    pub target_kmh: Option<f64>,
    /// The validated pass criteria.
    pub criteria: report::Criteria,
    /// The cycle's description for messages.
    pub cycle_name: String,
}

fn parse_section<T: serde::de::DeserializeOwned + Default>(doc: &toml::Table, name: &str) -> Result<T> {
    match doc.get(name) {
        None => Ok(T::default()),
        Some(v) => {
            v.clone().try_into().map_err(|e: toml::de::Error| anyhow::anyhow!("[{name}]: {}", e.message()))
        }
    }
}

fn absolutize(table: &mut toml::Table, key: &str, base: &Path) {
    if let Some(Value::String(p)) = table.get(key) {
        let path = Path::new(p);
        if path.is_relative() {
            let abs = base.join(path);
            table.insert(key.into(), Value::String(abs.to_string_lossy().into_owned()));
        }
    }
}

/// Loads a scenario, applies overrides and checks every section with its
/// owner's strict types, before anything starts.
pub fn resolve(spec: &str, sets: &[String]) -> Result<Resolved> {
    let mut doc = scenario::load(spec, sets)?;
    let base = doc.path.parent().map(Path::to_path_buf).unwrap_or_default();
    let base = std::fs::canonicalize(&base).unwrap_or(base);
    let ctx = |e: anyhow::Error| e.context(format!("scenario {}", doc.path.display()));
    // Paths inside the scenario are relative to its file.
    for (section, key) in [("cycle", "path"), ("plant", "params")] {
        if let Some(Value::Table(t)) = doc.doc.get_mut(section) {
            absolutize(t, key, &base);
        }
    }
    let cycle_cfg: CycleConfig = parse_section(&doc.doc, "cycle").map_err(ctx)?;
    let driver: DriverConfig = parse_section(&doc.doc, "driver").map_err(ctx)?;
    let vcu: VcuConfig = parse_section(&doc.doc, "vcu").map_err(ctx)?;
    let road: RoadConfig = parse_section(&doc.doc, "road").map_err(ctx)?;
    let plant: PlantSection = parse_section(&doc.doc, "plant").map_err(ctx)?;
    let pass = scenario::section(&doc.doc, "pass");
    let criteria = report::load_criteria(&pass).map_err(|e| anyhow::anyhow!("{e}")).map_err(ctx)?;

    let dirs = evsil_ecu::cycle::search::path_from_env();
    let cycle = cycle_cfg.load(&dirs).map_err(|e| anyhow::anyhow!("{e}")).map_err(ctx)?;
    evsil_ecu::VcuNode::new(cycle.clone(), &driver, &vcu).map_err(|e| anyhow::anyhow!("{e}")).map_err(ctx)?;
    let params = plant.load(&base).map_err(|e| anyhow::anyhow!("{e}")).map_err(ctx)?;
    let road = road.build().map_err(|e| anyhow::anyhow!("{e}")).map_err(ctx)?;
    PlantNode::new(PlantNodeConfig::new(params, road))
        .map_err(|e| anyhow::anyhow!("[plant]: {e}"))
        .map_err(ctx)?;

    let duration_s = match scenario::number(&doc.doc, "duration") {
        Some(d) if d.is_finite() && d > 0.0 => d,
        Some(d) => {
            bail!("scenario {}: duration = {d}: must be a positive number of seconds", doc.path.display())
        }
        None => cycle.end_time_s(),
    };
    doc.doc.insert("duration".into(), Value::Float(duration_s));
    Ok(Resolved {
        doc,
        duration_s,
        target_kmh: cycle_cfg.step_kmh,
        criteria,
        cycle_name: cycle.name().to_string(),
    })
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
    /// Why the run failed, if a process died or stalled.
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

/// Runs one resolved scenario and writes its run directory.
pub fn execute(req: &RunRequest<'_>) -> Result<RunResult> {
    let resolved = req.resolved;
    let out = &req.out;
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create the run directory {}", out.display()))?;
    let scenario_path = out.join("scenario.toml");
    let text = toml::to_string_pretty(&resolved.doc.doc).context("cannot write the resolved scenario")?;
    std::fs::write(&scenario_path, text)
        .with_context(|| format!("cannot write {}", scenario_path.display()))?;
    let outcome = match req.mode {
        Mode::Mem => run_in_process(resolved, out, req.interactive)?,
        _ => run_processes(req, &scenario_path)?,
    };
    let meta = RunMeta {
        scenario: resolved.doc.name.clone(),
        kind: kind_of(resolved),
        mode: req.mode,
        bus: outcome.bus.clone(),
        wall_time_s: outcome.wall_time_s,
        target_kmh: resolved.target_kmh,
        criteria: resolved.criteria.clone(),
    };
    let analysis = report::analyze_log(&out.join("bus.log"), &meta, &outcome.reports)
        .map_err(|e| anyhow::anyhow!("cannot analyse the run: {e}"))?;
    let written = analysis.write(out).map_err(|e| anyhow::anyhow!("cannot write the results: {e}"))?;
    Ok(RunResult { analysis, failure: outcome.failure, written })
}

/// Runs `evsil run`.
pub fn run(args: Args) -> Result<ExitCode> {
    let resolved = resolve(&args.scenario, &args.set)?;
    let name = resolved.doc.name.clone();
    let out = match &args.out {
        Some(o) => o.clone(),
        None => PathBuf::from("runs").join(format!("{name}-{}", timefmt::compact_utc(timefmt::now_secs()))),
    };
    let mode = mode_for(&args.bus, args.realtime)?;
    let interactive = !args.quiet && std::io::IsTerminal::is_terminal(&std::io::stderr());
    eprintln!(
        "evsil run {name}: {} s of {} ({}), {} -> {}",
        resolved.duration_s,
        resolved.cycle_name,
        mode.name(),
        if mode == Mode::Mem { "mem".to_string() } else { args.bus.clone() },
        out.display()
    );
    let req = RunRequest {
        resolved: &resolved,
        out: out.clone(),
        mode,
        bus: args.bus.clone(),
        rt: args.rt,
        interactive,
    };
    let result = execute(&req)?;
    print_summary(&result.analysis, &out, &result.written);
    if let Some(why) = &result.failure {
        eprintln!("evsil run {name}: FAILED: {why}");
        eprintln!("  partial results in {}", out.display());
        return Ok(ExitCode::from(1));
    }
    if !result.analysis.summary.pass {
        eprintln!("evsil run {name}: pass criteria not met (see {}/report.md)", out.display());
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

fn kind_of(r: &Resolved) -> String {
    let grade = matches!(r.doc.doc.get("road"), Some(Value::Table(t)) if t.contains_key("grade_pct") || t.contains_key("profile"));
    match (r.target_kmh, grade) {
        (Some(_), true) => "hill".into(),
        (Some(_), false) => "acceleration".into(),
        _ => "cycle".into(),
    }
}

fn print_summary(a: &report::Analysis, out: &Path, written: &[PathBuf]) {
    let s = &a.summary;
    let f = |v: Option<f64>, unit: &str| v.map(|x| format!("{x:.3} {unit}")).unwrap_or_else(|| "-".into());
    eprintln!(
        "  {:.1} s simulated in {:.2} s; {} km; v_max {}; speed RMS error {}",
        s.sim_time_s,
        s.wall_time_s,
        s.distance_km.map(|d| format!("{d:.3}")).unwrap_or_else(|| "-".into()),
        f(s.v_max_kmh, "km/h"),
        f(s.speed_rms_error_kmh, "km/h"),
    );
    if s.target_kmh.is_some() {
        eprintln!(
            "  0-50 {}, 0-100 {}, target reached: {}",
            f(s.t_0_50_s, "s"),
            f(s.t_0_100_s, "s"),
            s.target_reached.map(|b| b.to_string()).unwrap_or_else(|| "-".into())
        );
    }
    eprintln!(
        "  energy {} (regen {}), {}; SOC {} -> {}",
        f(s.energy_kwh, "kWh"),
        f(s.regen_kwh, "kWh"),
        f(s.consumption_kwh_per_100km, "kWh/100 km"),
        f(s.soc_start, "%"),
        f(s.soc_end, "%"),
    );
    for v in &s.criteria {
        eprintln!(
            "  [{}] {} = {} (wanted {})",
            if v.pass { "pass" } else { "FAIL" },
            v.metric,
            v.value,
            v.limit
        );
    }
    for n in &a.notes {
        eprintln!("  note: {n}");
    }
    eprintln!("  wrote {} files to {}", written.len() + 2, out.display());
}

struct Outcome {
    bus: String,
    wall_time_s: f64,
    reports: Vec<NodeReport>,
    failure: Option<String>,
}

fn to_node_report(r: &evsil_node::ShellReport) -> Option<NodeReport> {
    serde_json::to_string(r).ok().and_then(|t| NodeReport::from_json(&t).ok())
}

/// Both nodes in this process (`--bus mem`): the same frames as lockstep.
fn run_in_process(r: &Resolved, out: &Path, interactive: bool) -> Result<Outcome> {
    let doc = &r.doc.doc;
    let base = r.doc.path.parent().map(Path::to_path_buf).unwrap_or_default();
    let cycle_cfg: CycleConfig = parse_section(doc, "cycle")?;
    let driver: DriverConfig = parse_section(doc, "driver")?;
    let vcu_cfg: VcuConfig = parse_section(doc, "vcu")?;
    let road: RoadConfig = parse_section(doc, "road")?;
    let plant: PlantSection = parse_section(doc, "plant")?;
    let cycle =
        cycle_cfg.load(&evsil_ecu::cycle::search::path_from_env()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut vcu = evsil_ecu::VcuNode::new(cycle, &driver, &vcu_cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
    let params = plant.load(&base).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut cfg = PlantNodeConfig::new(params, road.build().map_err(|e| anyhow::anyhow!("{e}"))?);
    cfg.duration = Some(Duration::from_secs_f64(r.duration_s));
    let mut plant = PlantNode::new(cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
    let log_path = out.join("bus.log");
    let mut writer =
        Writer::create(&log_path).with_context(|| format!("cannot create {}", log_path.display()))?;
    let mut stamp = evsil_node::inproc::VirtualStamp::new(evsil_dbc::Timestamp::now());
    let mut write_err: Option<std::io::Error> = None;
    let bar = progress_bar(interactive, r.duration_s);
    let started = Instant::now();
    let mut n: u64 = 0;
    let rep = evsil_node::inproc::run_pair(&mut plant, &mut vcu, None, |f| {
        n += 1;
        if let Some(b) = &bar {
            if n.is_multiple_of(20_000) && f.id() == evsil_dbc::msg::defs::SIL_TICK.id {
                if let Ok(t) = <evsil_dbc::msg::SilTick as evsil_dbc::Message>::decode(f) {
                    b.set_position(u64::from(t.tick_index) / 100);
                }
            }
        }
        if write_err.is_none() {
            if let Err(e) = writer.write(stamp.stamp(f), "vcan0", f) {
                write_err = Some(e);
            }
        }
    });
    let wall = started.elapsed().as_secs_f64();
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    writer.finish().with_context(|| format!("cannot finish {}", log_path.display()))?;
    if let Some(e) = write_err {
        bail!("cannot write {}: {e}", log_path.display());
    }
    for (rep, name) in [(&rep.master, "plant.json"), (&rep.follower, "vcu.json")] {
        let _ = rep.write(&out.join(name));
    }
    let reports = [&rep.master, &rep.follower].into_iter().filter_map(to_node_report).collect();
    Ok(Outcome { bus: "mem".into(), wall_time_s: wall, reports, failure: None })
}

fn progress_bar(interactive: bool, duration_s: f64) -> Option<indicatif::ProgressBar> {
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

/// The two node processes on a real bus, with the recorder.
fn run_processes(req: &RunRequest<'_>, scenario_path: &Path) -> Result<Outcome> {
    let (r, out, mode, interactive) = (req.resolved, req.out.as_path(), req.mode, req.interactive);
    let url: BusUrl = req.bus.parse().map_err(|e| anyhow::anyhow!("--bus: {e}"))?;
    let url = url.resolve();
    if matches!(url, BusUrl::Mem { .. }) {
        bail!("--bus {}: an in-process bus cannot reach other processes; use --bus mem", req.bus);
    }
    let plant_exe = sibling("evsil-plant")?;
    let ecu_exe = sibling("evsil-ecu")?;
    let lockstep = mode == Mode::Lockstep;
    let recorder = Recorder::start(RecorderConfig {
        url: url.clone(),
        log: out.join("bus.log"),
        lockstep,
        t0: evsil_dbc::Timestamp::now(),
    })?;
    let bus = url.to_string();
    let mut common = vec![
        "--scenario".to_string(),
        scenario_path.to_string_lossy().into_owned(),
        "--bus".into(),
        bus.clone(),
    ];
    common.push("--mode".into());
    common.push(if lockstep { "lockstep" } else { "realtime" }.into());
    if !lockstep {
        // Both wait, bus open, for one start instant: their grids align and
        // neither starts late, however slowly the machine brings them up.
        common.push("--wait-start".into());
        if req.rt {
            common.push("--rt".into());
        }
    }
    let mut ecu_args = common.clone();
    ecu_args.extend(["--report".into(), out.join("vcu.json").to_string_lossy().into_owned()]);
    let mut plant_args = common;
    plant_args.extend(["--report".into(), out.join("plant.json").to_string_lossy().into_owned()]);
    if lockstep {
        plant_args.extend(["--recorder-window".into(), WINDOW.to_string()]);
    }
    let _ = std::fs::remove_file(out.join("vcu.json"));
    let _ = std::fs::remove_file(out.join("plant.json"));
    let start = if lockstep { Proc::start } else { Proc::start_waiting };
    let mut ecu = start("vcu", &ecu_exe, &ecu_args, out.join("vcu.log"), out.join("vcu.json"))?;
    let mut plant = start("plant", &plant_exe, &plant_args, out.join("plant.log"), out.join("plant.json"))?;
    if !lockstep {
        for p in [&mut ecu, &mut plant] {
            p.wait_ready(Duration::from_secs(60))?;
        }
        let at = monotonic_ns() + 200_000_000;
        for p in [&mut ecu, &mut plant] {
            p.release(at)?;
        }
    }
    tracing::info!(plant = plant.pid(), vcu = ecu.pid(), "nodes started");

    let bar = progress_bar(interactive, r.duration_s);
    let progress = recorder.progress.clone();
    let mut failure: Option<String> = None;
    let mut last_ticks = 0u64;
    let mut last_change = Instant::now();
    // Real time cannot be faster than the scenario; lockstep may stall only briefly.
    let stall_limit = Duration::from_secs(30);
    let interrupted = install_sigint();
    let mut vcu_told = false;
    loop {
        std::thread::sleep(Duration::from_millis(50));
        let ticks = progress.ticks.load(Ordering::Relaxed);
        if let Some(b) = &bar {
            b.set_position(ticks / 100);
            b.set_message(format!(
                "{:.1} km/h",
                progress.speed_centi_kmh.load(Ordering::Relaxed) as f64 / 100.0
            ));
        }
        if ticks != last_ticks {
            last_ticks = ticks;
            last_change = Instant::now();
        }
        let (pe, ee) = (plant.exited(), ecu.exited());
        if pe && ee {
            break;
        }
        if interrupted.load(Ordering::Relaxed) {
            failure = Some("interrupted (SIGINT)".into());
            break;
        }
        for p in [&mut plant, &mut ecu] {
            if let Some(st) = p.poll() {
                if !st.success() && failure.is_none() {
                    failure = Some(format!(
                        "evsil-{} {}{}",
                        if p.name == "vcu" { "ecu" } else { "plant" },
                        p.describe_exit(),
                        p.tail_note()
                    ));
                }
            }
        }
        if failure.is_some() {
            break;
        }
        // The plant has finished the scenario. In real time the VCU runs until it
        // is told to stop, like an ECU; in lockstep it stops on the last tick.
        if pe && !ee {
            if !lockstep && !vcu_told {
                ecu.signal(libc::SIGTERM);
                vcu_told = true;
            }
            if last_change.elapsed() > Duration::from_secs(5) {
                failure = Some("evsil-ecu did not stop after the plant's last tick".into());
                break;
            }
        }
        if last_change.elapsed() > stall_limit && !(pe || ee) {
            failure = Some(format!(
                "no progress for {} s (tick {ticks}): both nodes alive but stalled",
                stall_limit.as_secs()
            ));
            break;
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    // Stop whatever still runs, politely first.
    for p in [&mut plant, &mut ecu] {
        p.stop(Duration::from_secs(2));
    }
    if failure.is_none() {
        for p in [&mut plant, &mut ecu] {
            if let Some(st) = p.poll() {
                if !st.success() {
                    failure = Some(format!(
                        "evsil-{} {}{}",
                        if p.name == "vcu" { "ecu" } else { "plant" },
                        p.describe_exit(),
                        p.tail_note()
                    ));
                }
            }
        }
    }
    let first = progress.first_tick_ns.load(Ordering::Relaxed);
    let last = progress.last_tick_ns.load(Ordering::Relaxed);
    let wall_time_s = if last > first { (last - first) as f64 / 1e9 } else { 0.0 };
    let rec = recorder.finish()?;
    tracing::info!(frames = rec.frames_logged, stats = %rec.bus_stats, "recorder done");
    let mut reports = Vec::new();
    for p in [&plant, &ecu] {
        match NodeReport::load(&p.report) {
            Ok(rep) => reports.push(rep),
            Err(e) => tracing::warn!("no report from {}: {e}", p.name),
        }
    }
    Ok(Outcome { bus, wall_time_s, reports, failure })
}

/// SIGINT sets a flag (the launcher stops the nodes and still writes results).
fn install_sigint() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::AtomicBool;
    use std::sync::{Arc, OnceLock};
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    let flag = FLAG.get_or_init(|| Arc::new(AtomicBool::new(false))).clone();
    extern "C" fn on_sigint(_: libc::c_int) {
        if let Some(f) = FLAG.get() {
            f.store(true, Ordering::Relaxed);
        }
    }
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_sigint as *const () as libc::sighandler_t);
    }
    flag
}
