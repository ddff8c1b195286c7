//! The two node processes on a real bus, with the recorder: started,
//! watched (progress, deaths, stalls, signals) and stopped.

use crate::choice::{command_line, NodeChoice, Nodes, ENV_VARS};
use crate::launch::{sibling, stop_all, LaunchSpec, Proc};
use crate::record::{Progress, Recorder, RecorderConfig, WINDOW};
use crate::resolve::Resolved;
use crate::{progress_bar, Outcome, RunRequest};
use crate::{PreflightError, RunError};
use evsil_bus::BusUrl;
use evsil_node::clock::monotonic_ns;
use evsil_node::protocol::{Session, Side};
use evsil_node::signals;
use evsil_report::{Mode, NodeReport};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The two node processes on a real bus, with the recorder.
pub(crate) fn run(
    req: &RunRequest<'_>,
    nodes: &Nodes,
    scenario_path: &Path,
    session: Session,
) -> Result<Outcome, RunError> {
    let (r, out, mode, interactive) = (req.resolved, req.out.as_path(), req.mode, req.interactive);
    let url: BusUrl = req.bus.parse().map_err(RunError::BusUrl)?;
    let url = url.resolve();
    if matches!(url, BusUrl::Mem { .. }) {
        return Err(PreflightError::MemBus { bus: req.bus.clone() }.into());
    }
    // SIGINT and SIGTERM from here on stop the run: the nodes are stopped and
    // what was recorded is written, marked interrupted.
    signals::install();
    let lockstep = mode == Mode::Lockstep;
    let bus = url.to_string();
    let mut common = vec![
        "--scenario".to_string(),
        scenario_path.to_string_lossy().into_owned(),
        "--bus".into(),
        bus.clone(),
        "--session".into(),
        session.to_string(),
    ];
    common.push("--mode".into());
    common.push(if lockstep { "lockstep" } else { "realtime" }.into());
    let env = run_env(r, out, scenario_path, &bus, lockstep, session, nodes)?;
    let _ = std::fs::remove_file(out.join("vcu.json"));
    let _ = std::fs::remove_file(out.join("plant.json"));
    let vcu_spec = launch_spec(Side::Vcu, &nodes.vcu, &common, &env, out, lockstep, req.rt)?;
    let plant_spec = launch_spec(Side::Plant, &nodes.plant, &common, &env, out, lockstep, req.rt)?;
    crate::remove_previous_results(out)?;
    let recorder = Recorder::start(RecorderConfig {
        url: url.clone(),
        log: req.keep.bus_log().then(|| out.join(crate::runlog::BUS_LOG)),
        lockstep,
        t0: evsil_dbc::Timestamp::now(),
        session,
    })?;
    let mut run = Running {
        vcu: None,
        plant: None,
        progress: recorder.progress.clone(),
        bus: bus.clone(),
        session,
        timeout: nodes.appear_timeout,
        cycle_csv: out.join("cycle.csv"),
    };
    let started = start_nodes(&mut run, nodes, vcu_spec, plant_spec, lockstep);
    let (mut failure, interrupted) = match started {
        Ok(()) => {
            tracing::info!(
                plant = run.plant.as_ref().map(Proc::pid),
                vcu = run.vcu.as_ref().map(Proc::pid),
                "nodes started"
            );
            watch(&mut run, r, nodes, lockstep, interactive)
        }
        Err(Start::Failed(why)) => (Some(why), false),
        Err(Start::Interrupted(why)) => (Some(why), true),
        Err(Start::Error(e)) => {
            stop_running(&mut run);
            let _ = recorder.finish();
            return Err(e);
        }
    };
    // Stop whatever still runs, politely first.
    stop_running(&mut run);
    if failure.is_none() {
        for p in run.procs() {
            if let Some(st) = p.poll() {
                if !st.success() && (p.name == "plant" || nodes.vcu.is_builtin()) {
                    failure = Some(p.account());
                }
            }
        }
    }
    let progress = run.progress.clone();
    let first = progress.first_tick_ns.load(Ordering::Relaxed);
    let last = progress.last_tick_ns.load(Ordering::Relaxed);
    let wall_time_s = if last > first { (last - first) as f64 / 1e9 } else { 0.0 };
    let rec = recorder.finish()?;
    tracing::info!(frames = rec.counts.frames_logged, stats = %rec.bus_stats, "recorder done");
    let mut reports = Vec::new();
    for (side, choice) in [(Side::Plant, &nodes.plant), (Side::Vcu, &nodes.vcu)] {
        if matches!(choice, NodeChoice::External) {
            continue;
        }
        let path = out.join(format!("{}.json", side.name()));
        match NodeReport::load(&path) {
            Ok(mut rep) => {
                // A program's short report may leave its side out: the file says it.
                if rep.node.is_empty() {
                    rep.node = side.name().to_string();
                }
                reports.push(rep)
            }
            // Before the first tick, no report is expected: the failure says why.
            Err(e) if choice.is_builtin() && run.progress.ticks.load(Ordering::Relaxed) > 0 => {
                tracing::warn!("no report from {}: {e}", side.name())
            }
            Err(e) if choice.is_builtin() => {
                tracing::info!("no report from {} (no tick ran): {e}", side.name())
            }
            // A program that writes no report is normal (docs/byoc.md); one that
            // writes a report the analysis cannot read wants to know why.
            Err(e) if path.is_file() => tracing::warn!(
                "the {} program's node report {} is not usable, so its own counts are unknown: {} \
                 (docs/report.md, \"Node reports\", lists the fields)",
                side.name(),
                path.display(),
                crate::error_chain(&e)
            ),
            Err(e) => tracing::info!("no report from the {} program ({choice}): {e}", side.name()),
        }
    }
    let recorder = Some(rec.counts);
    let trace = rec.trace;
    Ok(Outcome { bus, wall_time_s, engine_time_s: None, reports, failure, interrupted, recorder, trace })
}

/// The launched processes of a run and what the launcher watches.
struct Running {
    vcu: Option<Proc>,
    plant: Option<Proc>,
    progress: Arc<Progress>,
    bus: String,
    session: Session,
    timeout: Duration,
    /// The drive cycle written for a VCU of the user's (`EVSIL_CYCLE`).
    cycle_csv: PathBuf,
}

impl Running {
    fn procs(&mut self) -> impl Iterator<Item = &mut Proc> {
        self.plant.iter_mut().chain(self.vcu.iter_mut())
    }
}

fn stop_running(run: &mut Running) {
    let mut procs: Vec<&mut Proc> = run.procs().collect();
    stop_all(&mut procs, Duration::from_secs(2));
}

/// Why the nodes could not be started.
enum Start {
    /// A node did not come up: the run fails with this account (what was recorded is kept).
    Failed(String),
    /// SIGINT or SIGTERM while starting.
    Interrupted(String),
    /// A set-up error (a program not found, a file not written).
    Error(RunError),
}

impl From<RunError> for Start {
    fn from(e: RunError) -> Self {
        Self::Error(e)
    }
}

/// How a side shows itself on the bus before the run: what the launcher waits for.
#[derive(Debug, Clone, Copy)]
enum Presence {
    /// Lockstep VCU: its announcement (SIL_TickAck HELLO) of the run's session.
    Hello,
    /// Lockstep plant: its first SIL_Tick of the run's session.
    FirstTick,
    /// Real time: frames with the side's DBC IDs.
    Frames(Side),
}

impl Presence {
    fn seen(self, p: &Progress) -> bool {
        match self {
            Self::Hello => p.vcu_hello.load(Ordering::Relaxed),
            Self::FirstTick => p.ticks.load(Ordering::Relaxed) > 0,
            Self::Frames(Side::Vcu) => p.vcu_frames.load(Ordering::Relaxed) > 0,
            Self::Frames(Side::Plant) => p.plant_frames.load(Ordering::Relaxed) > 0,
        }
    }

    fn describe(self, session: Session) -> String {
        match self {
            Self::Hello => format!(
                "its start-up announcement SIL_TickAck (0x701) with AckIndex 0xFFFFFFFF and AckSession {session}, \
                 every 50 ms before tick 0 (docs/protocol.md, Start)"
            ),
            Self::FirstTick => format!("its first SIL_Tick (0x700) with TickSession {session} (docs/protocol.md)"),
            Self::Frames(Side::Vcu) => {
                "its frames VCU_MotorCmd, VCU_BrakeCmd, VCU_Status (every 10 ms)".to_string()
            }
            Self::Frames(Side::Plant) => "its frames MCU_State, BMS_State, ESC_State (every 10 ms)".to_string(),
        }
    }
}

/// Waits until `side`'s node shows itself on the bus, or its process exits,
/// or the timeout passes.
fn await_presence(
    run: &mut Running,
    side: Side,
    choice: &NodeChoice,
    presence: Presence,
) -> Result<(), Start> {
    let t = Instant::now();
    let (progress, bus, session, timeout) = (run.progress.clone(), run.bus.clone(), run.session, run.timeout);
    if matches!(choice, NodeChoice::External) {
        // A VCU started by hand needs the cycle too: the file the run wrote for it.
        let cycle = match side {
            Side::Vcu if run.cycle_csv.is_file() => {
                format!(", its drive cycle {} (--cycle or EVSIL_CYCLE)", run.cycle_csv.display())
            }
            _ => String::new(),
        };
        eprintln!(
            "evsil run: waiting up to {} s for an external {} on {bus} (session {session}: give it \
             --session {session} or EVSIL_SESSION={session}){cycle}",
            timeout.as_secs_f64(),
            side_title(side)
        );
    }
    loop {
        if presence.seen(&progress) {
            tracing::info!(side = side.name(), after_ms = t.elapsed().as_millis() as u64, "node on the bus");
            return Ok(());
        }
        if let Some(sig) = signals::requested() {
            return Err(Start::Interrupted(format!(
                "interrupted by {} while waiting for the {} to appear on the bus",
                signals::name(sig),
                side.name()
            )));
        }
        let proc = match side {
            Side::Vcu => run.vcu.as_mut(),
            Side::Plant => run.plant.as_mut(),
        };
        if let Some(p) = proc {
            if p.exited() {
                let (label, how, tail) = (p.label.clone(), p.describe_exit(), p.tail_note());
                return Err(Start::Failed(format!(
                    "{label} {how} before it appeared on the bus (awaited: {}){tail}",
                    presence.describe(session)
                )));
            }
        }
        if t.elapsed() >= timeout {
            let who = match side {
                Side::Vcu => run.vcu.as_ref().map(|p| p.label.clone()),
                Side::Plant => run.plant.as_ref().map(|p| p.label.clone()),
            };
            let who = who.unwrap_or_else(|| format!("no external {}", side_title(side)));
            let hint = match presence {
                Presence::Hello | Presence::FirstTick => format!(
                    "; is it in lockstep mode, on this bus, with session {session}? (--wait-external S waits longer)"
                ),
                Presence::Frames(_) => "; is it on this bus? (--wait-external S waits longer)".to_string(),
            };
            let verb = if who.starts_with("no ") { "appeared" } else { "did not appear" };
            return Err(Start::Failed(format!(
                "{who} {verb} on {bus} within {} s: awaited {}{hint}",
                timeout.as_secs_f64(),
                presence.describe(session)
            )));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn side_title(side: Side) -> &'static str {
    match side {
        Side::Vcu => "VCU",
        Side::Plant => "plant",
    }
}

/// Starts the sides in the protocol's order and waits for each that is not
/// evsil's own to show itself on the bus.
///
/// Lockstep: the VCU first (it announces itself), then the plant (the
/// master, which waits for the announcement). Real time: the nodes that
/// speak the start handshake wait, bus open, for one start instant; a
/// program that does not is started at once and must be sending before the
/// others are released.
fn start_nodes(
    run: &mut Running,
    nodes: &Nodes,
    vcu: Option<LaunchSpec>,
    plant: Option<LaunchSpec>,
    lockstep: bool,
) -> Result<(), Start> {
    if lockstep {
        if let Some(spec) = vcu {
            run.vcu = Some(Proc::spawn(&spec)?);
        }
        if !nodes.vcu.speaks_shell_args() {
            await_presence(run, Side::Vcu, &nodes.vcu, Presence::Hello)?;
        }
        if let Some(spec) = plant {
            run.plant = Some(Proc::spawn(&spec)?);
        }
        if !nodes.plant.speaks_shell_args() {
            await_presence(run, Side::Plant, &nodes.plant, Presence::FirstTick)?;
        }
    } else {
        if let Some(spec) = vcu {
            run.vcu = Some(Proc::spawn(&spec)?);
        }
        if let Some(spec) = plant {
            run.plant = Some(Proc::spawn(&spec)?);
        }
        for p in run.procs() {
            p.wait_ready(Duration::from_secs(60)).map_err(Start::Error)?;
        }
        if !nodes.vcu.speaks_shell_args() {
            await_presence(run, Side::Vcu, &nodes.vcu, Presence::Frames(Side::Vcu))?;
        }
        let at = monotonic_ns() + 200_000_000;
        for p in run.procs() {
            p.release(at)?;
        }
        if !nodes.plant.speaks_shell_args() {
            await_presence(run, Side::Plant, &nodes.plant, Presence::Frames(Side::Plant))?;
        }
    }
    Ok(())
}

/// Watches the run until the scenario's end, a death, a stall or a signal:
/// (failure, interrupted).
fn watch(
    run: &mut Running,
    r: &Resolved,
    nodes: &Nodes,
    lockstep: bool,
    interactive: bool,
) -> (Option<String>, bool) {
    let bar = progress_bar(interactive, r.duration_s);
    let progress = run.progress.clone();
    let mut failure: Option<String> = None;
    let mut interrupted = false;
    let mut last_ticks = 0u64;
    let mut last_change = Instant::now();
    // Real time cannot be faster than the scenario; lockstep may stall only briefly.
    let stall_limit = Duration::from_secs(30);
    let mut vcu_told = false;
    let mut plant_done_at: Option<Instant> = None;
    loop {
        std::thread::sleep(Duration::from_millis(50));
        let ticks = progress.ticks.load(Ordering::Relaxed);
        // First: a Ctrl-C reaches the nodes too, and they may exit before we look.
        if let Some(sig) = signals::requested() {
            interrupted = true;
            failure = Some(crate::interrupted_by(
                sig,
                ticks,
                ticks as f64 * evsil_dbc::TICK.as_secs_f64(),
                r.duration_s,
            ));
            break;
        }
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
        // The plant is done when its process exited, or (an external plant) when
        // its last tick went by.
        let ended = progress.ended.load(Ordering::Relaxed);
        let pe = match run.plant.as_mut() {
            Some(p) => p.exited(),
            None => ended,
        };
        let ee = run.vcu.as_mut().is_none_or(Proc::exited);
        // A VCU that exits, whatever its status, while the plant is still more
        // than a second from the scenario's end: in lockstep the plant would wait
        // 10 s for it and then be blamed; in real time it would run on without one.
        let sim_s = ticks as f64 * evsil_dbc::TICK.as_secs_f64();
        // (`ended`: the plant's last tick is logged, as when a scenario stops early at SOC_min.)
        if ee && !pe && !ended && !vcu_told && failure.is_none() && sim_s < r.duration_s - 1.0 {
            if let Some(v) = run.vcu.as_mut() {
                let how = v.describe_exit();
                // A plant of the user's own may have stopped first, and the VCU given up waiting.
                let plant_too = if nodes.plant.speaks_shell_args() {
                    ""
                } else {
                    " (or it gave up on the plant, a program of yours too: see plant.log)"
                };
                failure = Some(format!(
                    "{} {how} after {ticks} ticks ({sim_s:.2} s of {} s), before the scenario's end: the VCU must \
                     answer every tick until the plant's last{plant_too}{}",
                    v.label,
                    r.duration_s,
                    v.tail_note()
                ));
                break;
            }
        }
        if pe && ee {
            break;
        }
        for p in run.procs() {
            if let Some(st) = p.poll() {
                let told = p.name == "vcu" && vcu_told && !nodes.vcu.is_builtin();
                if !st.success() && !told && failure.is_none() {
                    failure = Some(p.account());
                }
            }
        }
        if let Some(f) = failure.as_mut() {
            // Who was on the other side, when the plant gave up on a VCU that is not ours.
            if run.plant.as_mut().is_some_and(Proc::exited) && !nodes.vcu.is_builtin() {
                let vcu = match run.vcu.as_mut() {
                    Some(v) => {
                        let how = v.describe_exit();
                        format!("{} ({how})", v.label)
                    }
                    None => "the external VCU".to_string(),
                };
                // The question only where the plant says it waited for the VCU.
                let ask = if f.contains("did not answer") { ": did it stop answering?" } else { "" };
                f.push_str(&format!("\n  the VCU was {vcu}{ask}"));
            }
            break;
        }
        // The plant has finished the scenario. In real time the VCU runs until it
        // is told to stop, like an ECU; in lockstep it stops on the last tick
        // (a program that does not is told to after 2 s).
        if pe && !ee {
            let since = *plant_done_at.get_or_insert_with(Instant::now);
            let tell = !lockstep || (!nodes.vcu.is_builtin() && since.elapsed() > Duration::from_secs(2));
            if tell && !vcu_told {
                if let Some(v) = run.vcu.as_ref() {
                    if lockstep {
                        tracing::warn!(
                            "{} did not exit after the scenario's last tick: stopping it",
                            v.label
                        );
                    }
                    v.signal(libc::SIGTERM);
                }
                vcu_told = true;
            }
            if last_change.elapsed() > Duration::from_secs(5) {
                let label = run.vcu.as_ref().map_or_else(|| "the VCU".to_string(), |v| v.label.clone());
                if nodes.vcu.is_builtin() {
                    failure = Some(format!("{label} did not stop after the plant's last tick"));
                }
                break;
            }
        }
        // An external plant has no process to exit: it is done when the recorder has logged its
        // last tick. If the VCU is gone and that tick never comes (its marker lost on the way),
        // say so instead of waiting for ever.
        if run.plant.is_none() && ee && !pe && last_change.elapsed() > stall_limit {
            failure = Some(format!(
                "the VCU has exited, but the plant's last tick never reached the recorder (tick {ticks}, \
                 nothing for {} s): was its final SIL_Tick (TickEnd = 1) lost or never sent?",
                stall_limit.as_secs()
            ));
            break;
        }
        if last_change.elapsed() > stall_limit && !(pe || ee) {
            failure = Some(format!(
                "no progress for {} s (tick {ticks}): the nodes are alive but stalled",
                stall_limit.as_secs()
            ));
            break;
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    (failure, interrupted)
}

/// The environment of every launched node ([`ENV_VARS`]); writes the drive
/// cycle as `cycle.csv` when a side is not evsil's own.
fn run_env(
    r: &Resolved,
    out: &Path,
    scenario_path: &Path,
    bus: &str,
    lockstep: bool,
    session: Session,
    nodes: &Nodes,
) -> Result<Vec<(String, String)>, RunError> {
    let cycle_path = out.join("cycle.csv");
    if !nodes.all_builtin() {
        std::fs::write(&cycle_path, r.cycle.to_csv())
            .map_err(|source| RunError::Write { path: cycle_path.clone(), source })?;
    }
    let s = |p: &Path| p.to_string_lossy().into_owned();
    // The run's key file (`--secoc-keys` or `[secoc] keys`, absolute in the
    // resolved scenario): a program of the user's must authenticate with the
    // keys the nodes verify with.
    let keys = evsil_scenario::section(&r.doc.doc, "secoc")
        .get("keys")
        .and_then(toml::Value::as_str)
        .map(str::to_string);
    let vals = [
        ("EVSIL_BUS", bus.to_string()),
        ("EVSIL_MODE", if lockstep { "lockstep" } else { "realtime" }.to_string()),
        ("EVSIL_TICK_MS", evsil_dbc::TICK.as_millis().to_string()),
        ("EVSIL_SESSION", session.to_string()),
        ("EVSIL_SCENARIO", s(scenario_path)),
        ("EVSIL_CYCLE", s(&cycle_path)),
        ("EVSIL_DURATION_S", format!("{}", r.duration_s)),
        ("EVSIL_RUN_DIR", s(out)),
    ];
    let keys = keys.map(|k| ("EVSIL_SECOC_KEYS", k));
    let vals: Vec<(&str, String)> = vals.into_iter().chain(keys).collect();
    debug_assert!(vals.iter().all(|(k, _)| ENV_VARS.iter().any(|(n, _)| n == k)));
    Ok(vals.into_iter().map(|(k, v)| (k.to_string(), v)).collect())
}

/// What to start for `side`, or nothing (an external node).
fn launch_spec(
    side: Side,
    choice: &NodeChoice,
    common: &[String],
    env: &[(String, String)],
    out: &Path,
    lockstep: bool,
    rt: bool,
) -> Result<Option<LaunchSpec>, RunError> {
    let name: &'static str = side.name();
    let report = out.join(format!("{name}.json"));
    let mut args = common.to_vec();
    args.extend(["--report".into(), report.to_string_lossy().into_owned()]);
    let mut env = env.to_vec();
    env.push(("EVSIL_SIDE".into(), name.into()));
    env.push(("EVSIL_REPORT".into(), report.to_string_lossy().into_owned()));
    if choice.speaks_shell_args() {
        if !lockstep {
            // Both wait, bus open, for one start instant: their grids align and
            // neither starts late, however slowly the machine brings them up.
            args.push("--wait-start".into());
            if rt {
                args.push("--rt".into());
            }
        }
        if lockstep && side == Side::Plant {
            args.extend(["--recorder-window".into(), WINDOW.to_string()]);
        }
    }
    let log = out.join(format!("{name}.log"));
    let (label, program, args) = match choice {
        NodeChoice::External => return Ok(None),
        NodeChoice::Builtin => {
            let exe = if side == Side::Vcu { "evsil-ecu" } else { "evsil-plant" };
            (exe.to_string(), sibling(exe)?, args)
        }
        NodeChoice::Fmu { path, map } => {
            let host = sibling("evsil-fmu-host").map_err(|source| RunError::FmuHostNotFound {
                side: name,
                choice: choice.to_string(),
                source,
            })?;
            let mut a = vec![
                "--side".to_string(),
                name.to_string(),
                "--fmu".into(),
                path.to_string_lossy().into_owned(),
            ];
            if let Some(m) = map {
                a.extend(["--map".into(), m.to_string_lossy().into_owned()]);
            }
            a.extend(args);
            (format!("evsil-fmu-host ({name}, {})", path.display()), host, a)
        }
        NodeChoice::Command(words) => {
            let line = command_line(words, &args);
            let Some((program, rest)) = line.split_first() else {
                return Err(RunError::EmptyCommand { side: name });
            };
            (
                format!("the {} program `{}`", side_title(side), shell_words::join(words)),
                PathBuf::from(program),
                rest.to_vec(),
            )
        }
    };
    Ok(Some(LaunchSpec {
        name,
        label,
        program,
        args,
        env,
        log,
        report,
        handshake: choice.speaks_shell_args() && !lockstep,
    }))
}

/// Refuses a `--vcu`/`--plant` command whose program is not there, before
/// the run writes or removes anything in its directory: a typo is then a
/// clear error, not a node that never starts. Other choices pass.
pub(crate) fn check_program(side: Side, choice: &NodeChoice) -> Result<(), RunError> {
    let name = side.name();
    match choice {
        NodeChoice::Command(words) => match words.first() {
            // A leading `{}` puts the node arguments first: nothing to check here.
            Some(program) if program != "{}" => match find_program(program) {
                Found::Executable => Ok(()),
                Found::NotExecutable(path) => Err(RunError::ProgramNotExecutable { side: name, path }),
                Found::Missing => Err(RunError::ProgramNotFound { side: name, program: program.clone() }),
            },
            _ => Ok(()),
        },
        NodeChoice::Fmu { path, map } => {
            let files = std::iter::once(("the FMU", path)).chain(map.iter().map(|m| ("the map file", m)));
            for (what, p) in files {
                if !p.is_file() {
                    return Err(RunError::FmuFileMissing { side: name, what, path: p.clone() });
                }
            }
            Ok(())
        }
        _ => Ok(()),
    }
}

/// What a program name finds.
enum Found {
    Executable,
    /// A file that is there, without execute permission.
    NotExecutable(PathBuf),
    Missing,
}

/// Where `program` is: a path with a `/` (as `exec` takes it, relative to
/// the current directory), or a bare name on PATH (`/bin:/usr/bin` without
/// one, as glibc's `execvp` searches).
fn find_program(program: &str) -> Found {
    use std::os::unix::fs::PermissionsExt;
    let candidates: Vec<PathBuf> = if program.contains('/') {
        vec![PathBuf::from(program)]
    } else {
        let path = std::env::var_os("PATH").unwrap_or_else(|| "/bin:/usr/bin".into());
        std::env::split_paths(&path).map(|dir| dir.join(program)).collect()
    };
    let mut found = Found::Missing;
    for p in candidates {
        match std::fs::metadata(&p) {
            Ok(m) if m.is_file() && m.permissions().mode() & 0o111 != 0 => return Found::Executable,
            Ok(m) if m.is_file() && matches!(found, Found::Missing) => found = Found::NotExecutable(p),
            _ => {}
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_fmu_without_its_host_is_a_clear_error() {
        let choice: NodeChoice = "fmu:ctl.fmu,map=m.toml".parse().expect("choice");
        let dir = std::env::temp_dir();
        match launch_spec(Side::Vcu, &choice, &[], &[], &dir, true, false) {
            Err(e) => {
                let msg = format!("{e:#}");
                assert!(
                    msg.contains("--vcu fmu:ctl.fmu,map=m.toml") && msg.contains("evsil-fmu-host"),
                    "{msg}"
                );
            }
            // A host on PATH or next to the test binary: then it is what runs.
            Ok(Some(spec)) => {
                assert_eq!(&spec.args[..6], ["--side", "vcu", "--fmu", "ctl.fmu", "--map", "m.toml"]);
            }
            Ok(None) => panic!("an FMU is launched"),
        }
    }

    #[test]
    fn a_command_gets_the_node_arguments_and_the_environment() -> Result<(), Box<dyn std::error::Error>> {
        // `sh` stands for the user's program: it must exist (on PATH here) to be launched.
        let choice: NodeChoice = "sh --kp 2 {} --tail".parse()?;
        let dir = std::env::temp_dir();
        let common = vec!["--bus".to_string(), "udp".to_string()];
        let env = vec![("EVSIL_BUS".to_string(), "udp".to_string())];
        let spec = launch_spec(Side::Vcu, &choice, &common, &env, &dir, false, true)?.expect("a program");
        assert_eq!(spec.program, PathBuf::from("sh"));
        let report = dir.join("vcu.json").to_string_lossy().into_owned();
        assert_eq!(spec.args, ["--kp", "2", "--bus", "udp", "--report", &report, "--tail"]);
        // A program does not get the built-in nodes' start handshake.
        assert!(!spec.handshake && !spec.args.iter().any(|a| a == "--wait-start" || a == "--rt"));
        assert!(spec.env.iter().any(|(k, v)| k == "EVSIL_SIDE" && v == "vcu"));
        assert!(spec.label.contains("`sh --kp 2 {} --tail`"));
        assert!(launch_spec(Side::Plant, &NodeChoice::External, &common, &env, &dir, true, false)?.is_none());
        Ok(())
    }

    #[test]
    fn a_program_that_is_not_there_is_refused_with_its_name() -> Result<(), Box<dyn std::error::Error>> {
        // Missing, missing on PATH, and a file that is not executable.
        let plain = std::env::temp_dir().join(format!("evsil-not-a-program-{}", std::process::id()));
        std::fs::write(&plain, "not a program")?;
        let plain_text = plain.to_string_lossy().into_owned();
        for missing in ["./no-such-vcu --kp 2", "no-such-vcu-on-path"] {
            let choice: NodeChoice = missing.parse()?;
            let e = check_program(Side::Vcu, &choice).err().map(|e| e.to_string());
            let program = missing.split(' ').next().unwrap_or_default();
            assert!(
                e.as_deref().is_some_and(|e| e.contains(&format!("program {program} not found"))),
                "{e:?}"
            );
        }
        // A file that is there but may not be executed is said so, not "not found".
        let e = check_program(Side::Vcu, &plain_text.parse()?).err().map(|e| e.to_string());
        assert!(
            e.as_deref().is_some_and(|e| e.contains(&format!("{plain_text} is not executable: make it so (chmod +x"))),
            "{e:?}"
        );
        std::fs::remove_file(&plain)?;
        for there in ["sh -c true", "/bin/sh", "{} --kp 2", "builtin", "external"] {
            check_program(Side::Plant, &there.parse()?)?;
        }
        Ok(())
    }
}
