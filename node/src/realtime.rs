//! Real time: a tick every 10 ms of wall-clock time.
//!
//! The calling thread is the tick thread: it sleeps to absolute deadlines on
//! CLOCK_MONOTONIC (`start + phase + k * 10 ms`), takes the frames a receive
//! thread queued since the previous tick, ticks the node and sends its frames
//! with one batched call. Two processes given the same start instant share one
//! tick grid; the VCU's phase offset (5 ms by default) makes it answer the
//! plant's frames of the same tick, as in lockstep.
//!
//! A tick that wakes a whole period or more late is a deadline miss: the shell
//! skips to the current grid slot (the missed ticks count as misses too) and
//! passes the elapsed time as `dt`, capped at [`MAX_DT`] so a process that was
//! frozen (SIGSTOP) does not integrate the freeze in one step.

use crate::clock::{monotonic_ns, request_realtime, sleep_until_ns};
use crate::gate::Role;
use crate::link::{RxLink, TxLink};
use crate::report::{peak_rss_kb, ShellReport, UsHistogram};
use crate::{ShellError, Stop};
use evsil_dbc::msg::{defs, SilTick};
use evsil_dbc::{CanFrame, Message, Node, RxFrame, Tick, TICK};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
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
}

struct Shared {
    queue: Mutex<Vec<RxFrame>>,
    received: AtomicU64,
    stop: AtomicBool,
    done: AtomicBool,
}

fn lock(m: &Mutex<Vec<RxFrame>>) -> std::sync::MutexGuard<'_, Vec<RxFrame>> {
    match m.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    }
}

/// Runs `node` in real time. The receiver and `rt` (the runtime the bus was
/// opened in, see [`crate::runtime`]) move to a receive thread; the calling
/// thread ticks.
pub fn run<N: Node, T: TxLink, R: RxLink + 'static>(
    node: &mut N,
    tx: &T,
    rx: R,
    cfg: &RealtimeConfig,
    rt: tokio::runtime::Runtime,
) -> Result<ShellReport, ShellError> {
    let shared = Arc::new(Shared {
        queue: Mutex::new(Vec::with_capacity(256)),
        received: AtomicU64::new(0),
        stop: AtomicBool::new(false),
        done: AtomicBool::new(false),
    });
    let (stats_tx, stats_rx) = std::sync::mpsc::channel::<Vec<(String, u64)>>();
    let rx_shared = shared.clone();
    let rx_thread = std::thread::Builder::new()
        .name("evsil-rx".into())
        .spawn(move || receive(rx, rx_shared, stats_tx, rt))
        .map_err(|e| ShellError::Runtime(e.to_string()))?;

    let mut report = ShellReport {
        node: node.name().to_string(),
        mode: "realtime".into(),
        bus: cfg.bus.clone(),
        ..Default::default()
    };
    if let Some(p) = cfg.rt_priority {
        let st = request_realtime(p);
        if !st.note.is_empty() {
            tracing::warn!("--rt: {}", st.note);
        }
        report.rt = Some(st);
    }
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
    let mut lateness = UsHistogram::new();
    let mut work = UsHistogram::new();
    let mut frames: Vec<RxFrame> = Vec::with_capacity(256);
    let mut out: Vec<CanFrame> = Vec::with_capacity(16);
    let mut last: Option<u64> = None;
    let reason = loop {
        let deadline = origin + k * period;
        sleep_until_ns(deadline);
        let woke = monotonic_ns();
        let mut late = woke.saturating_sub(deadline);
        if late >= period {
            let behind = late / period;
            report.deadline_misses += behind;
            k += behind;
            late = woke.saturating_sub(origin + k * period);
        }
        lateness.record_ns(late);
        frames.clear();
        std::mem::swap(&mut frames, &mut *lock(&shared.queue));
        let master_ended = role_follower_sees_end(cfg.role, &frames);
        let dt = match last {
            None => Duration::ZERO,
            Some(p) => Duration::from_nanos((k - p) * period).min(MAX_DT),
        };
        let tick = Tick {
            index: k,
            now: Duration::from_nanos(k * period),
            dt,
            frames_sent: report.frames_sent,
            frames_received: shared.received.load(Ordering::Relaxed),
            deadline_misses: report.deadline_misses,
        };
        out.clear();
        node.tick(&tick, &frames, &mut out);
        let stopping = shared.stop.load(Ordering::Relaxed);
        // TickEnd means the scenario's end: a stop by signal is not one.
        let end = node.finished() || max_ticks.is_some_and(|m| k + 1 >= m);
        if cfg.role == Role::Master {
            let n = out.len();
            if let Some(f) = crate::gate::tick_frame(k as u32, n, false, end) {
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
        if master_ended {
            break "scenario end".to_string();
        }
        if max_ticks.is_some_and(|m| k >= m) {
            break "max time".to_string();
        }
    };
    // Let the last frames of the peer arrive before counting (one period).
    sleep_until_ns(monotonic_ns() + period);
    shared.done.store(true, Ordering::Relaxed);
    report.frames_received = shared.received.load(Ordering::Relaxed);
    report.tick_lateness_us = lateness.percentiles();
    report.tick_work_us = work.percentiles();
    report.set_counters(node.counters());
    if let Ok(stats) = stats_rx.recv_timeout(Duration::from_millis(500)) {
        report.bus_stats = stats.into_iter().collect();
    }
    drop(rx_thread);
    report.peak_rss_kb = peak_rss_kb();
    report.exit_reason = reason;
    Ok(report)
}

/// The follower ends after the master's last tick.
fn role_follower_sees_end(role: Role, frames: &[RxFrame]) -> bool {
    role == Role::Follower
        && frames
            .iter()
            .any(|f| f.frame.id() == defs::SIL_TICK.id && SilTick::decode(&f.frame).is_ok_and(|t| t.tick_end))
}

fn receive<R: RxLink>(
    mut rx: R,
    shared: Arc<Shared>,
    stats: std::sync::mpsc::Sender<Vec<(String, u64)>>,
    rt: tokio::runtime::Runtime,
) {
    rt.block_on(async {
        let mut stop = match Stop::new() {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::warn!("no signal handling: {e}");
                None
            }
        };
        let mut poll_done = tokio::time::interval(Duration::from_millis(20));
        loop {
            tokio::select! {
                f = rx.recv() => match f {
                    Some(f) => {
                        shared.received.fetch_add(1, Ordering::Relaxed);
                        lock(&shared.queue).push(f);
                    }
                    None => {
                        tracing::error!("the bus closed");
                        shared.stop.store(true, Ordering::Relaxed);
                        break;
                    }
                },
                _ = async { match stop.as_mut() { Some(s) => s.recv().await, None => std::future::pending().await } } => {
                    shared.stop.store(true, Ordering::Relaxed);
                }
                _ = poll_done.tick() => {
                    if shared.done.load(Ordering::Relaxed) {
                        break;
                    }
                }
            }
        }
    });
    let _ = stats.send(rx.stats());
}
