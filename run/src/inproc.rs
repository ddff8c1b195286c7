//! Both nodes in this process (`--bus mem`): the same frames as lockstep,
//! without processes or sockets.

use crate::runlog::RunLog;
use crate::{progress_bar, Keep, Outcome, Resolved, RunError};
use evsil_node::protocol::Session;
use evsil_node::signals;
use evsil_scenario::NodeSource;
use std::path::Path;
use std::time::Instant;

/// Both nodes in this process (`--bus mem`): the same frames as lockstep.
pub(crate) fn run(
    r: &Resolved,
    out: &Path,
    session: Session,
    keep: Keep,
    interactive: bool,
) -> Result<Outcome, RunError> {
    let nodes = NodeSource::from_doc(&r.doc)?;
    let mut vcu = nodes.vcu()?;
    let mut plant = nodes.plant(Some(r.duration_s))?;
    crate::remove_previous_results(out)?;
    let log_path = out.join(crate::runlog::BUS_LOG);
    let mut log = RunLog::create(keep.bus_log().then_some(log_path.as_path()), session)
        .map_err(|source| RunError::Create { path: log_path.clone(), source })?;
    let mut stamp = evsil_node::protocol::stamp::VirtualStamp::new(evsil_dbc::Timestamp::now());
    let mut write_err: Option<std::io::Error> = None;
    let bar = progress_bar(interactive, r.duration_s);
    // SIGINT and SIGTERM from here on end the run after the tick in hand:
    // what was run is written, marked interrupted, as in lockstep.
    signals::install();
    let started = Instant::now();
    let mut n: u64 = 0;
    let mut rep = evsil_node::inproc::run_pair_until(
        &mut plant,
        &mut vcu,
        None,
        session,
        signals::stop_requested,
        |f| {
            n += 1;
            if let Some(b) = &bar {
                if n.is_multiple_of(20_000) && f.id() == evsil_dbc::msg::defs::SIL_TICK.id {
                    if let Ok(t) = <evsil_dbc::msg::SilTick as evsil_dbc::Message>::decode(f) {
                        b.set_position(u64::from(t.tick_index) / 100);
                    }
                }
            }
            if write_err.is_none() {
                if let Err(e) = log.write(stamp.stamp(f), "vcan0", f) {
                    write_err = Some(e);
                }
            }
        },
    );
    let wall = started.elapsed().as_secs_f64();
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let trace = log.finish().map_err(|source| RunError::Finish { path: log_path.clone(), source })?;
    if let Some(source) = write_err {
        return Err(RunError::Write { path: log_path, source });
    }
    let signal = signals::requested().filter(|_| rep.stopped);
    let failure =
        signal.map(|sig| crate::interrupted_by(sig, rep.master.ticks, rep.master.sim_time_s, r.duration_s));
    if let Some(sig) = signal {
        // As a node process says it (its exit report's reason).
        for node in [&mut rep.master, &mut rep.follower] {
            node.exit_reason = signals::name(sig).into();
        }
    }
    let interrupted = failure.is_some();
    for (rep, name) in [(&rep.master, "plant.json"), (&rep.follower, "vcu.json")] {
        let _ = rep.write(&out.join(name));
    }
    let engine_time_s = Some(rep.engine_time.as_secs_f64());
    let reports = vec![rep.master, rep.follower];
    Ok(Outcome {
        bus: "mem".into(),
        wall_time_s: wall,
        engine_time_s,
        reports,
        failure,
        interrupted,
        recorder: None,
        trace,
    })
}
