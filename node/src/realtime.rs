//! Real time: a tick every 10 ms of wall-clock time.
//!
//! One thread does everything, as an ECU task would: it sleeps to an absolute
//! deadline on CLOCK_MONOTONIC (`start + phase + k * 10 ms`), drains the
//! socket of every frame received since the previous tick (kernel receive
//! timestamps), ticks the node and sends its frames with one batched call.
//! Reading the socket at the tick, rather than from a second thread, means a
//! tick never runs before the frames that arrived ahead of it are seen, even
//! after the process was descheduled. Two processes given the same start
//! instant share one tick grid; the VCU's phase offset (5 ms by default)
//! makes it answer the plant's frames of the same tick, as in lockstep.
//!
//! A tick that wakes a whole period or more late is a deadline miss: the shell
//! skips to the current grid slot (the missed ticks count as misses too) and
//! passes the elapsed time as `dt`, capped at [`MAX_DT`] so a process that was
//! frozen (SIGSTOP) does not integrate the freeze in one step.
//!
//! The plant (master) ends the run when its node is finished and marks its
//! last tick with TickEnd. The VCU (follower) runs until it is told to stop
//! (SIGTERM, SIGINT, or `max_time`), like an ECU: a bench-only frame on the
//! bus cannot switch it off.

use crate::clock::{monotonic_ns, request_realtime, sleep_until_ns};
use crate::link::{RxLink, TxLink};
use crate::protocol::Role;
use crate::report::{peak_rss_kb, LateWakeup, NodeReport, UsHistogram, WorstWakeups};
use crate::{signals, ShellError};
use evsil_dbc::{CanFrame, Node, RxFrame, Tick, TICK};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Largest `dt` handed to a node after a stall.
pub const MAX_DT: Duration = Duration::from_millis(50);

/// Options of a real-time run.
#[derive(Debug, Clone)]
pub struct RealtimeConfig {
    /// Master (plant: sends `SIL_Tick`, ends the scenario) or follower (VCU).
    pub role: Role,
    /// CLOCK_MONOTONIC ns of tick 0.
    pub start_at_ns: u64,
    /// This node's offset from the grid.
    pub phase: Duration,
    /// Ask for SCHED_FIFO + mlockall.
    pub rt_priority: Option<i32>,
    /// Stop after this much scenario time (safety net).
    pub max_time: Option<Duration>,
    /// Bus description for the report.
    pub bus: String,
    /// Set from outside to stop the run (besides SIGTERM/SIGINT).
    pub stop: Option<Arc<AtomicBool>>,
    /// The run's session, carried by the master's `SIL_Tick`.
    pub session: crate::protocol::Session,
}

/// Runs `node` in real time on the calling thread. `rt` is the runtime the bus
/// was opened in (see [`crate::runtime`]); it is kept alive, not driven.
pub fn run<N: Node, T: TxLink, R: RxLink>(
    node: &mut N,
    tx: &T,
    mut rx: R,
    cfg: &RealtimeConfig,
    rt: tokio::runtime::Runtime,
) -> Result<NodeReport, ShellError> {
    let _keep = rt;
    signals::install();
    // Wake-ups on the grid, not up to 50 us after it (SCHED_OTHER's default slack).
    if !crate::clock::tighten_timer_slack() {
        tracing::debug!("timer slack could not be tightened");
    }
    let mut report = NodeReport {
        node: node.name().to_string(),
        mode: crate::Mode::Realtime,
        bus: cfg.bus.clone(),
        ..Default::default()
    };
    // Real-time scheduling for the tick loop only (given back below, see SchedulingGuard).
    let realtime = cfg.rt_priority.map(|p| {
        let (st, guard) = request_realtime(p);
        if !st.note.is_empty() {
            tracing::warn!("--rt: {}", st.note);
        }
        report.rt = Some(st);
        guard
    });
    let period = TICK.as_nanos() as u64;
    let origin = cfg.start_at_ns.saturating_add(cfg.phase.as_nanos() as u64);
    let mut k: u64 = {
        let now = monotonic_ns();
        if now > origin {
            (now - origin).div_ceil(period)
        } else {
            0
        }
    };
    let max_ticks = cfg.max_time.map(|t| (t.as_nanos() as u64) / period);
    let stopped =
        || signals::stop_requested() || cfg.stop.as_ref().is_some_and(|s| s.load(Ordering::Relaxed));
    let mut lateness = UsHistogram::new();
    let mut worst = WorstWakeups::<5>::default();
    let mut work = UsHistogram::new();
    let mut frames: Vec<RxFrame> = Vec::with_capacity(256);
    let mut out: Vec<CanFrame> = Vec::with_capacity(16);
    let mut last: Option<u64> = None;
    let reason = loop {
        let deadline = origin + k * period;
        sleep_until_ns(deadline);
        let woke = monotonic_ns();
        let late = woke.saturating_sub(deadline);
        worst.record(LateWakeup { tick: k, deadline_ns: deadline, late_us: late as f64 / 1000.0 });
        // Against the tick's own deadline: a stall shows in the max as it was
        // (the ticks it skipped are counted as misses, and the node runs the
        // tick of the slot it woke in).
        lateness.record_ns(late);
        if late >= period {
            let behind = late / period;
            report.deadline_misses += behind;
            k += behind;
        }
        frames.clear();
        if !rx.drain(&mut frames) {
            break "the bus closed".to_string();
        }
        report.frames_received += frames.len() as u64;
        let dt = match last {
            None => Duration::ZERO,
            Some(p) => Duration::from_nanos((k - p) * period).min(MAX_DT),
        };
        let tick = Tick {
            index: k,
            now: Duration::from_nanos(k * period),
            dt,
            frames_sent: report.frames_sent,
            frames_received: report.frames_received,
            deadline_misses: report.deadline_misses,
        };
        out.clear();
        node.tick(&tick, &frames, &mut out);
        let stopping = stopped();
        // TickEnd means the scenario's end: a stop by signal is not one.
        let end = node.finished() || max_ticks.is_some_and(|m| k + 1 >= m);
        if cfg.role == Role::Master {
            let n = out.len();
            if let Some(f) = crate::protocol::marker::tick_frame(cfg.session, k as u32, n, false, end) {
                out.push(f);
            }
        }
        let sent = tx.send_batch(&out);
        report.frames_sent += sent as u64;
        report.send_errors += out.len().saturating_sub(sent) as u64;
        work.record_ns(monotonic_ns().saturating_sub(woke));
        report.ticks += 1;
        report.sim_time_s = tick.now.as_secs_f64();
        last = Some(k);
        k += 1;
        if stopping {
            break "signal".to_string();
        }
        if cfg.role == Role::Master && node.finished() {
            break "scenario end".to_string();
        }
        if max_ticks.is_some_and(|m| k >= m) {
            break "max time".to_string();
        }
    };
    drop(realtime);
    // Count what the peer sent up to our last tick (one period's grace).
    sleep_until_ns(monotonic_ns() + period);
    frames.clear();
    let _ = rx.drain(&mut frames);
    report.frames_received += frames.len() as u64;
    report.tick_lateness_us = lateness.percentiles();
    report.tick_lateness_worst = worst.to_vec();
    report.tick_work_us = work.percentiles();
    report.set_node_state(&*node);
    report.bus_stats = rx.stats().into_iter().collect();
    report.peak_rss_kb = peak_rss_kb();
    report.exit_reason = reason;
    Ok(report)
}
