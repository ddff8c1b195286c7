//! The in-process engine: the master and the follower nodes in one thread,
//! exchanging the same encoded, E2E-protected frames they would exchange over
//! a bus in lockstep, tick for tick and with the same counters. For sweeps,
//! benchmarks and `evsil run --bus mem`: a run gives the same frames as a
//! lockstep run over UDP or SocketCAN.

use crate::protocol::marker::{ack_frame, tick_frame};
use crate::report::{peak_rss_kb, NodeReport, UsHistogram};
use evsil_dbc::{CanFrame, Node, RxFrame, Tick, Timestamp, TICK};
use std::time::{Duration, Instant};

/// Reports of both nodes.
#[derive(Debug, Clone)]
pub struct PairReport {
    /// The master's (plant's) report.
    pub master: NodeReport,
    /// The follower's (VCU's) report.
    pub follower: NodeReport,
    /// Time spent in the tick loop: both nodes' ticks and the exchange of
    /// their frames, without the `record` callback (the caller's log writing).
    pub engine_time: Duration,
    /// The run ended because `stop` said so ([`run_pair_until`]), before
    /// the scenario's end.
    pub stopped: bool,
}

/// Runs both nodes until the master is finished (or `max_time`). Every frame
/// goes to `record` in bus order.
pub fn run_pair<M: Node, F: Node>(
    master: &mut M,
    follower: &mut F,
    max_time: Option<Duration>,
    session: crate::protocol::Session,
    record: impl FnMut(&CanFrame),
) -> PairReport {
    run_pair_until(master, follower, max_time, session, || false, record)
}

/// [`run_pair`] that asks `stop` after every tick whether to end the run
/// there (a stop signal, say): the run then ends before the scenario's,
/// its last marker does not say `TickEnd`, and both reports' exit reason is
/// "stopped". No clock or signal is read here: the caller decides.
pub fn run_pair_until<M: Node, F: Node>(
    master: &mut M,
    follower: &mut F,
    max_time: Option<Duration>,
    session: crate::protocol::Session,
    mut stop: impl FnMut() -> bool,
    mut record: impl FnMut(&CanFrame),
) -> PairReport {
    let mut mrep = NodeReport {
        node: master.name().into(),
        mode: crate::Mode::Mem,
        bus: "mem".into(),
        ..Default::default()
    };
    let mut frep = NodeReport {
        node: follower.name().into(),
        mode: crate::Mode::Mem,
        bus: "mem".into(),
        ..Default::default()
    };
    let max_ticks = max_time.map(|t| (t.as_nanos() / TICK.as_nanos()) as u64);
    let mut m_out: Vec<CanFrame> = Vec::with_capacity(16);
    let mut f_out: Vec<CanFrame> = Vec::with_capacity(16);
    let mut m_rx: Vec<RxFrame> = Vec::with_capacity(16);
    let mut f_rx: Vec<RxFrame> = Vec::with_capacity(16);
    let mut work_m = UsHistogram::new();
    let mut work_f = UsHistogram::new();
    let mut engine_time = Duration::ZERO;
    let mut k: u64 = 0;
    let mut stopped = false;
    loop {
        let now = TICK * k as u32;
        let dt = if k == 0 { Duration::ZERO } else { TICK };
        let stamp = Timestamp(now.as_nanos() as u64);
        let t0 = Instant::now();
        let tick = Tick {
            index: k,
            now,
            dt,
            frames_sent: mrep.frames_sent,
            frames_received: mrep.frames_received,
            deadline_misses: 0,
        };
        m_out.clear();
        master.tick(&tick, &m_rx, &mut m_out);
        let end = master.finished() || max_ticks.is_some_and(|m| k + 1 >= m);
        let n = m_out.len();
        if let Some(f) = tick_frame(session, k as u32, n, true, end) {
            m_out.push(f);
        }
        mrep.frames_sent += m_out.len() as u64;
        frep.frames_received += m_out.len() as u64;
        f_rx.clear();
        f_rx.extend(m_out.iter().map(|f| RxFrame::new(stamp, *f)));
        let t1 = Instant::now();
        let tick = Tick {
            index: k,
            now,
            dt,
            frames_sent: frep.frames_sent,
            frames_received: frep.frames_received,
            deadline_misses: 0,
        };
        f_out.clear();
        follower.tick(&tick, &f_rx, &mut f_out);
        let n = f_out.len();
        if let Some(f) = ack_frame(session, k as u32, n) {
            f_out.push(f);
        }
        frep.frames_sent += f_out.len() as u64;
        mrep.frames_received += f_out.len() as u64;
        m_rx.clear();
        m_rx.extend(f_out.iter().map(|f| RxFrame::new(stamp, *f)));
        let t2 = Instant::now();
        work_m.record_ns((t1 - t0).as_nanos() as u64);
        work_f.record_ns((t2 - t1).as_nanos() as u64);
        engine_time += t2 - t0;
        // Recorded in bus order (the master's frames, then the follower's),
        // outside the timed part: the log is the caller's work, not the engine's.
        for f in m_out.iter().chain(f_out.iter()) {
            record(f);
        }
        for r in [&mut mrep, &mut frep] {
            r.ticks = k + 1;
            r.sim_time_s = now.as_secs_f64();
        }
        if end {
            break;
        }
        if stop() {
            stopped = true;
            break;
        }
        k += 1;
    }
    mrep.tick_work_us = work_m.percentiles();
    frep.tick_work_us = work_f.percentiles();
    mrep.set_node_state(&*master);
    frep.set_node_state(&*follower);
    let rss = peak_rss_kb();
    mrep.peak_rss_kb = rss;
    frep.peak_rss_kb = rss;
    let reason = if stopped { "stopped" } else { "scenario end" };
    mrep.exit_reason = reason.into();
    frep.exit_reason = reason.into();
    PairReport { master: mrep, follower: frep, engine_time, stopped }
}
