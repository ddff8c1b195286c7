//! Real time: a tick every 10 ms of wall-clock time.
//!
//! One thread does everything, as an ECU task would: it sleeps to an absolute
//! deadline on CLOCK_MONOTONIC (`start + phase + k * 10 ms`), reads the
//! frames the socket received since the previous tick (kernel receive
//! timestamps; at most [`RX_BATCH`], so a flood, or the backlog of a freeze,
//! cannot hold one tick: the rest stays in the socket for the next tick),
//! ticks the node and sends its frames with one batched call.
//! Reading the socket at the tick, rather than from a second thread, means a
//! tick never runs before the frames that arrived ahead of it are seen, even
//! after the process was descheduled. Two processes given the same start
//! instant share one tick grid; the VCU's phase offset (5 ms by default)
//! makes it answer the plant's frames of the same tick, as in lockstep.
//!
//! A node started after its start instant (a restart joining a run) joins
//! the grid at its current slot: the ticks before it are skipped, said in a
//! warning and counted in [`NodeReport::first_tick`]. A start instant more
//! than [`MAX_START_AHEAD`] ahead (another clock's: CLOCK_REALTIME) is
//! refused, and so is one so far back that the whole `max_time` is over.
//! Until the first tick the shell sleeps in slices, so a stop request ends
//! the wait at once.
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

use crate::clock::{monotonic_ns, request_realtime, sleep_until_ns, sleep_until_ns_or};
use crate::link::{RxLink, TxLink, RX_BATCH};
use crate::protocol::Role;
use crate::report::{peak_rss_kb, LateWakeup, NodeReport, UsHistogram, WorstWakeups};
use crate::{signals, ShellError};
use evsil_dbc::{CanFrame, Node, RxFrame, Tick, TICK};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Largest `dt` handed to a node after a stall.
pub const MAX_DT: Duration = Duration::from_millis(50);

/// The furthest ahead of now a start instant may be. `evsil run` and the
/// harness give a few hundred ms; a start further ahead is an instant on
/// another clock (`date +%s%N`, CLOCK_REALTIME, is about 1.8e18 ns, decades
/// after any CLOCK_MONOTONIC instant since boot).
pub const MAX_START_AHEAD: Duration = Duration::from_secs(60);

/// Longest sleep of the wait for the first tick before it asks again
/// whether to stop: a stop request ends the wait within this.
const START_WAIT_SLICE: Duration = Duration::from_millis(100);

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
    let period = TICK.as_nanos() as u64;
    let origin = cfg.start_at_ns.saturating_add(cfg.phase.as_nanos() as u64);
    let mut k = first_tick(cfg, monotonic_ns())?;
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
    if k > 0 {
        warn_late_start(k);
    }
    report.first_tick = k;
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
        // Before the first tick, in slices: a stop request (SIGINT, SIGTERM)
        // ends the wait at once however far ahead the start instant is.
        if last.is_none() && sleep_until_ns_or(deadline, START_WAIT_SLICE, stopped) {
            break "signal before the first tick".to_string();
        }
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
        if !rx.drain_up_to(&mut frames, RX_BATCH) {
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
    // Count what the peer sent up to our last tick (one period's grace): all
    // of it, backlog included, and no tick waits on this read any more.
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

/// The grid index of this node's first tick, with `now_ns` on CLOCK_MONOTONIC:
/// 0 when the start instant is still ahead, else the first slot at or after
/// now (a node started late joins the grid). Refuses a start more than
/// [`MAX_START_AHEAD`] ahead and one so far back that `max_time` is over.
fn first_tick(cfg: &RealtimeConfig, now_ns: u64) -> Result<u64, ShellError> {
    let period = TICK.as_nanos() as u64;
    let origin = cfg.start_at_ns.saturating_add(cfg.phase.as_nanos() as u64);
    let max_ahead = MAX_START_AHEAD.as_nanos() as u64;
    if cfg.start_at_ns > now_ns.saturating_add(max_ahead) {
        return Err(ShellError::StartTooFarAhead {
            start_at_ns: cfg.start_at_ns,
            now_ns,
            ahead_s: (cfg.start_at_ns - now_ns) as f64 / 1e9,
            max_ahead_s: MAX_START_AHEAD.as_secs(),
        });
    }
    if now_ns <= origin {
        return Ok(0);
    }
    let k = (now_ns - origin).div_ceil(period);
    // The loop runs ticks below max_ticks (and always its first one, which
    // for k = 0 is the scenario's start): a later first slot is past the end.
    let over = cfg.max_time.filter(|t| k >= (t.as_nanos() as u64) / period);
    if let Some(t) = over {
        return Err(ShellError::StartOver {
            start_at_ns: cfg.start_at_ns,
            now_ns,
            behind_s: (now_ns - cfg.start_at_ns) as f64 / 1e9,
            max_time_s: t.as_secs_f64(),
        });
    }
    Ok(k)
}

/// Says that this node joins the grid late, at tick `k`: a restart joining a
/// run does this on purpose, a stale start instant by mistake.
fn warn_late_start(k: u64) {
    let skipped_s = k as f64 * TICK.as_secs_f64();
    tracing::warn!(
        "started {skipped_s:.2} s after the start instant: joining the tick grid at tick {k}, scenario \
         time {skipped_s:.2} s ({k} ticks skipped; right for a node restarted into a running bench, \
         else check --start-at-ns)"
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A node that does nothing, for the shell's own behaviour.
    struct Idle;

    impl Node for Idle {
        fn name(&self) -> &'static str {
            "plant"
        }
        fn tick(&mut self, _: &Tick, _: &[RxFrame], _: &mut Vec<CanFrame>) {}
    }

    fn config(start_at_ns: u64, max_time: Option<Duration>, stop: Option<Arc<AtomicBool>>) -> RealtimeConfig {
        RealtimeConfig {
            role: Role::Master,
            start_at_ns,
            phase: Duration::ZERO,
            rt_priority: None,
            max_time,
            bus: "mem".into(),
            stop,
            session: crate::protocol::Session::DEFAULT,
        }
    }

    /// Runs [`Idle`] on a fresh in-memory bus.
    fn run_idle(cfg: &RealtimeConfig) -> Result<NodeReport, ShellError> {
        let (a, _b) = evsil_bus::Bus::mem_pair()?;
        let (tx, rx) = a.split();
        run(&mut Idle, &tx, rx, cfg, crate::runtime()?)
    }

    #[test]
    fn a_start_on_the_realtime_clock_is_refused_naming_the_value() {
        // What `date +%s%N` gives: ns since 1970, decades ahead of CLOCK_MONOTONIC.
        let realtime_clock = 1_800_000_000_000_000_000;
        let stop = Some(Arc::new(AtomicBool::new(true)));
        let e = match run_idle(&config(realtime_clock, None, stop)) {
            Err(e @ ShellError::StartTooFarAhead { .. }) => e.to_string(),
            other => panic!("a start decades ahead was not refused: {other:?}"),
        };
        assert!(e.contains("1800000000000000000 ns"), "{e}");
        assert!(e.contains("CLOCK_MONOTONIC instant in ns, as `evsil run` computes"), "{e}");
        assert!(e.contains("more than 60 s ahead is refused"), "{e}");
    }

    #[test]
    fn a_start_within_a_minute_is_taken() -> Result<(), ShellError> {
        let now = monotonic_ns();
        assert_eq!(first_tick(&config(now + 59_000_000_000, None, None), now)?, 0);
        assert!(first_tick(&config(now + 61_000_000_000, None, None), now).is_err());
        Ok(())
    }

    #[test]
    fn a_stop_ends_the_wait_for_a_start_far_ahead() -> Result<(), ShellError> {
        let stop = Arc::new(AtomicBool::new(false));
        let setter = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(200));
                stop.store(true, Ordering::Relaxed);
            })
        };
        // 50 s ahead: the stop comes long before, and must end the wait.
        let r = run_idle(&config(monotonic_ns() + 50_000_000_000, None, Some(stop)))?;
        let _ = setter.join();
        assert_eq!(r.ticks, 0, "{r:?}");
        assert_eq!(r.exit_reason, "signal before the first tick");
        Ok(())
    }

    #[test]
    fn a_start_so_far_back_that_max_time_is_over_is_refused() {
        let now = monotonic_ns();
        let start = now.saturating_sub(10_000_000_000);
        let cfg = config(start, Some(Duration::from_secs(5)), None);
        let e = match run_idle(&cfg) {
            Err(e @ ShellError::StartOver { .. }) => e.to_string(),
            other => panic!("a start 10 s back with --max-time 5 ran: {other:?}"),
        };
        assert!(e.contains(&format!("{start} ns")) && e.contains("--max-time of 5 s is over"), "{e}");
        // Without --max-time the node joins the grid, 10 s in.
        match first_tick(&config(start, None, None), now) {
            Ok(k) => assert!(k >= 1000, "{k}"),
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn a_late_start_joins_the_grid_and_reports_the_ticks_it_skipped() -> Result<(), ShellError> {
        // 1 s late: it joins at tick 100 or later and runs to --max-time's
        // tick 150, not one tick at a scenario time of the machine's uptime.
        let start = monotonic_ns().saturating_sub(1_000_000_000);
        let r = run_idle(&config(start, Some(Duration::from_millis(1500)), None))?;
        assert!((100..150).contains(&r.first_tick), "{r:?}");
        assert_eq!(r.exit_reason, "max time");
        // Every slot up to the end is accounted for (a stall at the very end
        // can skip past it).
        assert!(r.first_tick + r.ticks + r.deadline_misses >= 150, "{r:?}");
        let json = serde_json::to_value(&r).unwrap_or_default();
        assert_eq!(json["first_tick"].as_u64(), Some(r.first_tick), "{json}");
        Ok(())
    }

    /// Counts what each tick was handed; asks to stop once it has `want` frames.
    struct Counter {
        per_tick: Vec<usize>,
        data: Vec<u8>,
        want: usize,
        stop: Arc<AtomicBool>,
    }

    impl Node for Counter {
        fn name(&self) -> &'static str {
            "vcu"
        }
        fn tick(&mut self, _: &Tick, rx: &[RxFrame], _: &mut Vec<CanFrame>) {
            self.per_tick.push(rx.len());
            self.data.extend(rx.iter().map(|f| f.frame.data()[0]));
            if self.data.len() >= self.want {
                self.stop.store(true, Ordering::Relaxed);
            }
        }
    }

    #[test]
    fn a_backlog_is_read_over_ticks_at_most_a_batch_each_and_none_is_lost() -> Result<(), ShellError> {
        // 200 frames queued before tick 0, as after a freeze or in a flood.
        let (a, b) = evsil_bus::Bus::mem_pair()?;
        let (tx, rx) = a.split();
        let (peer, _) = b.split();
        let frames: Vec<CanFrame> = (0..200u16)
            .filter_map(|i| CanFrame::new(evsil_dbc::CanId::Standard(0x100 + i % 16), &[i as u8]).ok())
            .collect();
        assert_eq!(frames.len(), 200);
        peer.send_batch(&frames)?;
        let stop = Arc::new(AtomicBool::new(false));
        let mut node = Counter { per_tick: Vec::new(), data: Vec::new(), want: 200, stop: stop.clone() };
        let cfg = RealtimeConfig {
            role: Role::Follower,
            ..config(monotonic_ns() + 20_000_000, Some(Duration::from_secs(10)), Some(stop))
        };
        let r = run(&mut node, &tx, rx, &cfg, crate::runtime()?)?;
        assert!(
            node.per_tick.iter().all(|n| *n <= RX_BATCH),
            "a tick took more than a batch: {:?}",
            node.per_tick
        );
        assert_eq!(node.per_tick.first(), Some(&RX_BATCH), "{:?}", node.per_tick);
        assert_eq!(r.exit_reason, "signal", "the node saw all 200 frames: {:?}", node.per_tick);
        // Every frame reached the node, once and in order.
        let sent: Vec<u8> = frames.iter().map(|f| f.data()[0]).collect();
        assert_eq!(node.data, sent, "{:?}", node.per_tick);
        assert_eq!(r.frames_received, 200);
        Ok(())
    }

    #[test]
    fn a_start_ahead_begins_at_tick_zero() -> Result<(), ShellError> {
        let r = run_idle(&config(monotonic_ns() + 20_000_000, Some(Duration::from_millis(30)), None))?;
        assert_eq!(r.first_tick, 0, "{r:?}");
        Ok(())
    }
}
