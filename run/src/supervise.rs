//! The two node processes on a real bus, with the recorder: started,
//! watched (progress, deaths, stalls, signals) and stopped.

use crate::launch::{sibling, stop_all, Proc};
use crate::record::{Recorder, RecorderConfig, WINDOW};
use crate::{progress_bar, Outcome, RunRequest};
use anyhow::{bail, Context, Result};
use evsil_bus::BusUrl;
use evsil_node::clock::monotonic_ns;
use evsil_node::protocol::Session;
use evsil_node::signals;
use evsil_report::{Mode, NodeReport};
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// The two node processes on a real bus, with the recorder.
pub(crate) fn run(req: &RunRequest<'_>, scenario_path: &Path, session: Session) -> Result<Outcome> {
    let (r, out, mode, interactive) = (req.resolved, req.out.as_path(), req.mode, req.interactive);
    let url: BusUrl = req.bus.parse().context("--bus")?;
    let url = url.resolve();
    if matches!(url, BusUrl::Mem { .. }) {
        bail!("--bus {}: an in-process bus cannot reach other processes; use --bus mem", req.bus);
    }
    // SIGINT and SIGTERM from here on stop the run: the nodes are stopped and
    // what was recorded is written, marked interrupted.
    signals::install();
    let plant_exe = sibling("evsil-plant")?;
    let ecu_exe = sibling("evsil-ecu")?;
    let lockstep = mode == Mode::Lockstep;
    let recorder = Recorder::start(RecorderConfig {
        url: url.clone(),
        log: out.join("bus.log"),
        lockstep,
        t0: evsil_dbc::Timestamp::now(),
        session,
    })?;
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
    let mut interrupted = false;
    let mut last_ticks = 0u64;
    let mut last_change = Instant::now();
    // Real time cannot be faster than the scenario; lockstep may stall only briefly.
    let stall_limit = Duration::from_secs(30);
    let mut vcu_told = false;
    loop {
        std::thread::sleep(Duration::from_millis(50));
        let ticks = progress.ticks.load(Ordering::Relaxed);
        // First: a Ctrl-C reaches the nodes too, and they may exit before we look.
        if let Some(sig) = signals::requested() {
            interrupted = true;
            failure = Some(format!(
                "interrupted by {} at tick {ticks} ({:.2} s of {} s): stopped before the scenario's end",
                signals::name(sig),
                ticks as f64 * evsil_dbc::TICK.as_secs_f64(),
                r.duration_s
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
        let (pe, ee) = (plant.exited(), ecu.exited());
        if pe && ee {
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
    stop_all(&mut [&mut plant, &mut ecu], Duration::from_secs(2));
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
    Ok(Outcome { bus, wall_time_s, engine_time_s: None, reports, failure, interrupted })
}
