//! Lockstep: virtual time, as fast as the plant and the VCU can exchange
//! frames (protocol in [`crate::protocol`]); paced to real time only while a
//! diagnostic tester talks to a node that accepts one ([`pace`]).

pub mod pace;

use crate::link::{RxLink, TxLink, RX_BATCH};
use crate::protocol::marker::{
    ack_frame, classify, hello_frame, tick_frame, Class, ProtocolFrame, HELLO_PERIOD,
};
use crate::protocol::{Gate, Release, Role, Session};
use crate::report::{peak_rss_kb, NodeReport, UsHistogram};
use crate::{ShellError, Stop};
use evsil_dbc::{CanFrame, Node, RxFrame, Tick, TICK};
use pace::TesterPace;
use std::time::{Duration, Instant};

/// How long the master waits for the follower to announce itself.
pub const STARTUP_TIMEOUT: Duration = Duration::from_secs(30);
/// How long announced frames may be late before the tick runs without them.
pub const MISSING_GRACE: Duration = Duration::from_millis(250);
/// Ticks among the last [`MISSING_WINDOW`] run without announced frames
/// after which the run stops ([`ShellError::PeerFramesMissing`]): a peer that
/// counts frames the gate never takes for its own (wrong IDs), on every tick
/// or every other one, would otherwise make those ticks wait
/// [`MISSING_GRACE`], a NEDC 4 to 8 hours, with nothing said. A lost frame
/// now and then costs one tick's grace and is counted.
pub const MISSING_TICKS_MAX: u32 = 20;
/// The ticks [`MISSING_TICKS_MAX`] counts over (the bits of a `u64`).
pub const MISSING_WINDOW: u32 = 64;
/// How long a node polls the bus for its peer's frames before it sleeps on
/// it, by default on a UDP bus ([`spin_for`], [`LockstepConfig::spin`]). The peer's answer usually
/// comes within tens of microseconds, and a sleep costs each side a wake-up
/// and a context switch, which on a virtual machine cost more than the wait
/// itself. Measured on a 2-core virtual machine, CLTC-P over `udp+batch`
/// with the recorder, runs interleaved: sleeping at once 9.6 / 9.9 / 11.3 s,
/// polling up to 200 us 8.8 / 8.4 / 8.4 s (100 us and 500 us alike, 1 ms no
/// better), for about 18 % more CPU; the two nodes alone 8.4 / 9.1 s against
/// 4.8 / 5.2 s; over `udp` 19.6 / 19.3 s against 16.5 / 15.1 s, the same log
/// (docs/protocol.md). Short enough that a slow peer (an FMU, a controller of
/// the user's) costs little CPU.
pub const DEFAULT_SPIN: Duration = Duration::from_micros(200);
/// How long a node polls by default on `url` ([`LockstepConfig::spin`]):
/// [`DEFAULT_SPIN`] on UDP, zero on SocketCAN. A busy poller makes the kernel
/// defer more loopback deliveries to the other CPU's backlog, and there a
/// sender's frames of one tick overtake each other (over `udp` in the
/// emulated CI VM the recorder saw a tick's frames out of order in 2 of 3
/// runs with polling, 0 of 2 without). UDP frames carry their sender's
/// stamps, and both the recorder and each node's gate put a tick's frames
/// back into the order sent ([`crate::protocol::sent`]), so the run and its
/// log stay the same; SocketCAN frames carry no stamp, so there a node does
/// not poll. `--lockstep-spin-us` decides otherwise.
pub fn spin_for(url: &evsil_bus::BusUrl) -> Duration {
    match url {
        evsil_bus::BusUrl::Udp(_) => DEFAULT_SPIN,
        _ => Duration::ZERO,
    }
}

/// Options of a lockstep run.
#[derive(Debug, Clone)]
pub struct LockstepConfig {
    /// Master (plant) or follower (VCU).
    pub role: Role,
    /// Give up when the peer is silent this long.
    pub peer_timeout: Duration,
    /// Stop after this much scenario time (safety net).
    pub max_time: Option<Duration>,
    /// Bus description for the report.
    pub bus: String,
    /// Master only: run at most this many ticks ahead of the launcher's
    /// recorder (`SIL_RecorderAck`), so it never has to drop frames. None: no
    /// recorder takes part.
    pub recorder_window: Option<u32>,
    /// The run's session: protocol frames of another are foreign.
    pub session: Session,
    /// Follower: take diagnostic requests from senders outside the run
    /// (see [`Gate::accept_testers`]).
    pub accept_testers: bool,
    /// Before sleeping on the bus, poll it this long, yielding the CPU
    /// between polls (so a recorder or a peer on the same core runs);
    /// zero sleeps at once. [`DEFAULT_SPIN`] by default.
    pub spin: Duration,
}

/// Runs `node` in lockstep until the scenario ends (the master's node is
/// finished, or the follower sees the master's last tick), the peer falls
/// silent, or SIGINT/SIGTERM. `rt` is the runtime the bus was opened in
/// (see [`crate::runtime`]); this blocks on it.
pub fn run<N: Node, T: TxLink, R: RxLink>(
    node: &mut N,
    tx: &T,
    rx: &mut R,
    cfg: &LockstepConfig,
    rt: &tokio::runtime::Runtime,
) -> Result<NodeReport, ShellError> {
    rt.block_on(run_async(node, tx, rx, cfg))
}

struct Loop<'a, T: TxLink, R: RxLink> {
    tx: &'a T,
    rx: &'a mut R,
    gate: Gate,
    report: NodeReport,
    out: Vec<CanFrame>,
    work: UsHistogram,
    /// Handshake and recorder frames (sent, received): outside the
    /// deterministic counts.
    handshake: (u64, u64),
    /// Last tick the recorder confirmed.
    recorder: Option<u32>,
    /// The recorder's sender address, once known (where the transport gives one).
    recorder_origin: Option<evsil_dbc::Origin>,
    /// The last tick this node sent (the master: acks beyond it are forged).
    sent_tick: Option<u32>,
    session: Session,
    /// Protocol frames that were not the run's, seen before the gate.
    foreign: u64,
    /// Some when the node accepts testers: real-time pacing during their exchanges.
    pace: Option<TesterPace>,
    /// How long [`Loop::poll_for_frames`] polls before the loop sleeps.
    spin: Duration,
    /// Frames taken by polling, before [`Loop::take`] sorts them.
    polled: Vec<RxFrame>,
    /// The last [`MISSING_WINDOW`] ticks, one bit each (bit 0 the latest):
    /// released without all their announced frames.
    missing_recent: u64,
}

enum Wait {
    Released(Release),
    Stop(String),
}

impl<T: TxLink, R: RxLink> Loop<'_, T, R> {
    /// Waits, before tick `k`'s frames go out, as long as [`TesterPace`]
    /// says (only in a run that accepts testers, only during an exchange).
    /// Returns the time waited (not the tick's work).
    async fn pace(&mut self, k: u64, rx: &[RxFrame]) -> Duration {
        let Some(p) = self.pace.as_mut() else { return Duration::ZERO };
        let now = Instant::now();
        match p.after_tick(k, now, rx, &self.out) {
            Some(due) => {
                tokio::time::sleep_until(tokio::time::Instant::from_std(due)).await;
                now.elapsed()
            }
            None => Duration::ZERO,
        }
    }

    fn send(&mut self) {
        let n = self.tx.send_batch(&self.out);
        self.report.frames_sent += n as u64;
        self.report.send_errors += (self.out.len() - n.min(self.out.len())) as u64;
    }

    fn take(&mut self, f: RxFrame) {
        self.report.frames_received += 1;
        match classify(&f.frame) {
            Class::Protocol(ProtocolFrame::RecorderAck(index, session)) => {
                // The recorder's: this session, from its address once known, and
                // never ahead of the last tick sent (a forged ack would let the
                // master outrun the recorder).
                let origin_ok = !f.origin.is_known() || self.recorder_origin.is_none_or(|o| o == f.origin);
                let in_window = self.sent_tick.is_some_and(|k| index <= k);
                if session == self.session && origin_ok && in_window && self.gate.role() == Role::Master {
                    if f.origin.is_known() {
                        self.recorder_origin.get_or_insert(f.origin);
                    }
                    self.recorder = Some(self.recorder.map_or(index, |r| r.max(index)));
                    self.handshake.1 += 1;
                } else {
                    self.foreign += 1;
                }
            }
            Class::Protocol(ProtocolFrame::Hello(session))
                if self.gate.role() == Role::Follower || self.gate.hello_seen() =>
            {
                // A late announcement (or one the follower hears from itself or
                // another bench): never part of a tick.
                if session == self.session {
                    self.handshake.1 += 1;
                } else {
                    self.foreign += 1;
                }
            }
            _ => self.gate.push(f),
        }
    }

    /// Polls the bus (no waiting in the kernel) until a frame comes or the
    /// spin time (at most `limit`: the grace or timeout the caller keeps) is
    /// over, yielding the CPU between polls. True when frames came (they are
    /// taken).
    fn poll_for_frames(&mut self, limit: Duration) -> Result<bool, ShellError> {
        let spin = self.spin.min(limit);
        if spin.is_zero() {
            return Ok(false);
        }
        let until = Instant::now() + spin;
        loop {
            if !self.rx.drain_up_to(&mut self.polled, RX_BATCH) {
                return Err(ShellError::BusClosed);
            }
            if !self.polled.is_empty() {
                let mut polled = std::mem::take(&mut self.polled);
                for f in polled.drain(..) {
                    self.take(f);
                }
                self.polled = polled;
                return Ok(true);
            }
            if Instant::now() >= until {
                return Ok(false);
            }
            std::thread::yield_now();
        }
    }

    /// Frames received that were not the run's (here and in the gate).
    fn foreign(&self) -> u64 {
        self.foreign + self.gate.foreign()
    }

    /// The tick context: counts exclude the handshake, whose length depends
    /// on start-up timing, so in-band counters stay deterministic.
    fn tick_ctx(&self, index: u64) -> Tick {
        Tick {
            index,
            now: TICK * index as u32,
            dt: if index == 0 { Duration::ZERO } else { TICK },
            frames_sent: self.report.frames_sent - self.handshake.0,
            frames_received: self.report.frames_received - self.handshake.1 - self.foreign(),
            deadline_misses: 0,
        }
    }

    /// Waits until the recorder is at most `window` ticks behind tick `k`.
    async fn wait_recorder(
        &mut self,
        k: u64,
        window: u64,
        timeout: Duration,
        stop: &mut Stop,
    ) -> Result<(), ShellError> {
        let started = Instant::now();
        while k > window && self.recorder.is_none_or(|r| u64::from(r) + window < k) {
            let left = timeout.saturating_sub(started.elapsed());
            if left.is_zero() {
                return Err(ShellError::RecorderStalled { tick: k, waited_s: timeout.as_secs_f64() });
            }
            tokio::select! {
                f = self.rx.recv() => match f {
                    Some(f) => self.take(f),
                    None => return Err(ShellError::BusClosed),
                },
                _ = tokio::time::sleep(left) => {}
                _ = stop.recv() => return Ok(()),
            }
        }
        Ok(())
    }

    /// Waits for the peer's marker and announced frames.
    async fn wait(&mut self, timeout: Duration, stop: &mut Stop) -> Result<Wait, ShellError> {
        let started = Instant::now();
        let mut marker_since: Option<Instant> = None;
        loop {
            if let Some(r) = self.gate.poll() {
                self.missing_recent <<= 1;
                return Ok(Wait::Released(r));
            }
            if self.gate.marker().is_some() {
                let since = *marker_since.get_or_insert_with(Instant::now);
                if since.elapsed() >= MISSING_GRACE {
                    if let Some(r) = self.gate.force() {
                        tracing::warn!(
                            missing = r.missing,
                            tick = r.marker.index,
                            "lockstep: announced frames never arrived; running the tick without them"
                        );
                        self.report.lockstep_missing_frames += u64::from(r.missing);
                        self.missing_recent = (self.missing_recent << 1) | 1;
                        let ticks = self.missing_recent.count_ones();
                        if ticks >= MISSING_TICKS_MAX {
                            return Err(ShellError::PeerFramesMissing {
                                ticks,
                                window: MISSING_WINDOW,
                                missing: self.report.lockstep_missing_frames,
                                grace_ms: MISSING_GRACE.as_millis() as u64,
                            });
                        }
                        return Ok(Wait::Released(r));
                    }
                }
            }
            let left = timeout.saturating_sub(started.elapsed());
            if left.is_zero() {
                return Err(ShellError::PeerTimeout {
                    waited_s: timeout.as_secs_f64(),
                    stray_markers: self.gate.stray_markers(),
                    foreign_frames: self.foreign(),
                });
            }
            let nap = if marker_since.is_some() { MISSING_GRACE.min(left) } else { left };
            // While frames keep coming the loop never reaches the select
            // below, so the stop signal is looked at here too.
            if crate::signals::stop_requested() {
                return Ok(Wait::Stop("signal".into()));
            }
            if self.poll_for_frames(nap)? {
                continue;
            }
            tokio::select! {
                f = self.rx.recv() => match f {
                    Some(f) => self.take(f),
                    None => return Err(ShellError::BusClosed),
                },
                _ = tokio::time::sleep(nap) => {}
                _ = stop.recv() => return Ok(Wait::Stop("signal".into())),
            }
        }
    }
}

async fn run_async<N: Node, T: TxLink, R: RxLink>(
    node: &mut N,
    tx: &T,
    rx: &mut R,
    cfg: &LockstepConfig,
) -> Result<NodeReport, ShellError> {
    let mut sigterm = Stop::new()?;
    let mut lp = Loop {
        tx,
        rx,
        gate: Gate::new(cfg.role, cfg.session).accept_testers(cfg.accept_testers),
        report: NodeReport {
            node: node.name().to_string(),
            mode: crate::Mode::Lockstep,
            bus: cfg.bus.clone(),
            ..NodeReport::default()
        },
        out: Vec::with_capacity(16),
        work: UsHistogram::new(),
        handshake: (0, 0),
        recorder: None,
        recorder_origin: None,
        sent_tick: None,
        session: cfg.session,
        foreign: 0,
        pace: cfg.accept_testers.then(TesterPace::default),
        spin: cfg.spin,
        polled: Vec::with_capacity(16),
        missing_recent: 0,
    };
    let max_ticks = cfg.max_time.map(|t| (t.as_nanos() / TICK.as_nanos()) as u64);
    let result = match cfg.role {
        Role::Master => master(node, &mut lp, cfg, &mut sigterm, max_ticks).await,
        Role::Follower => follower(node, &mut lp, cfg, &mut sigterm, max_ticks).await,
    };
    lp.report.tick_work_us = lp.work.percentiles();
    lp.report.foreign_frames = lp.foreign();
    lp.report.stray_markers = lp.gate.stray_markers();
    lp.report.peer_reordered = lp.gate.reordered();
    lp.report.set_node_state(&*node);
    lp.report.bus_stats = lp.rx.stats().into_iter().collect();
    lp.report.peak_rss_kb = peak_rss_kb();
    match result {
        Ok(reason) => {
            lp.report.exit_reason = reason;
            Ok(lp.report)
        }
        Err(e) => {
            lp.report.exit_reason = e.to_string();
            Err(ShellError::Failed { error: Box::new(e), report: Box::new(lp.report) })
        }
    }
}

async fn master<N: Node, T: TxLink, R: RxLink>(
    node: &mut N,
    lp: &mut Loop<'_, T, R>,
    cfg: &LockstepConfig,
    stop: &mut Stop,
    max_ticks: Option<u64>,
) -> Result<String, ShellError> {
    // Wait for the follower's announcement.
    let started = Instant::now();
    while !lp.gate.hello_seen() {
        let left = STARTUP_TIMEOUT.saturating_sub(started.elapsed());
        if left.is_zero() {
            return Err(ShellError::NoPeer { waited_s: STARTUP_TIMEOUT.as_secs_f64() });
        }
        tokio::select! {
            f = lp.rx.recv() => match f {
                Some(f) => lp.take(f),
                None => return Err(ShellError::BusClosed),
            },
            _ = tokio::time::sleep(left) => {}
            _ = stop.recv() => return Ok("signal before the first tick".into()),
        }
    }
    // Whatever came before the start is not part of any tick: the run's
    // frames of before count as handshake, the rest is foreign.
    let _ = lp.gate.take_pending();
    lp.handshake.1 = lp.report.frames_received - lp.foreign();
    let mut frames = Vec::new();
    let mut k: u64 = 0;
    loop {
        if let Some(w) = cfg.recorder_window {
            lp.wait_recorder(k, u64::from(w.max(1)), cfg.peer_timeout, stop).await?;
        }
        let t0 = Instant::now();
        let tick = lp.tick_ctx(k);
        lp.out.clear();
        node.tick(&tick, &frames, &mut lp.out);
        let paced = lp.pace(k, &frames).await;
        let end = node.finished() || max_ticks.is_some_and(|m| k + 1 >= m);
        let n = lp.out.len();
        if let Some(f) = tick_frame(cfg.session, k as u32, n, true, end) {
            lp.out.push(f);
        }
        lp.send();
        lp.sent_tick = Some(k as u32);
        lp.work.record_ns(t0.elapsed().saturating_sub(paced).as_nanos() as u64);
        lp.report.ticks = k + 1;
        lp.report.sim_time_s = tick.now.as_secs_f64();
        lp.gate.expect(k as u32);
        match lp.wait(cfg.peer_timeout, stop).await? {
            Wait::Released(r) => lp.gate.recycle(std::mem::replace(&mut frames, r.frames)),
            Wait::Stop(why) => return Ok(why),
        }
        if end {
            return Ok("scenario end".into());
        }
        k += 1;
    }
}

async fn follower<N: Node, T: TxLink, R: RxLink>(
    node: &mut N,
    lp: &mut Loop<'_, T, R>,
    cfg: &LockstepConfig,
    stop: &mut Stop,
    max_ticks: Option<u64>,
) -> Result<String, ShellError> {
    // Announce ourselves until the first tick marker arrives.
    let started = Instant::now();
    while lp.gate.marker().is_none() {
        if started.elapsed() >= STARTUP_TIMEOUT {
            return Err(ShellError::NoPeer { waited_s: STARTUP_TIMEOUT.as_secs_f64() });
        }
        lp.out.clear();
        if let Some(f) = hello_frame(cfg.session) {
            lp.out.push(f);
        }
        let before = lp.report.frames_sent;
        lp.send();
        lp.handshake.0 += lp.report.frames_sent - before;
        let until = tokio::time::Instant::now() + HELLO_PERIOD;
        loop {
            tokio::select! {
                f = lp.rx.recv() => match f {
                    Some(f) => lp.take(f),
                    None => return Err(ShellError::BusClosed),
                },
                _ = tokio::time::sleep_until(until) => break,
                _ = stop.recv() => return Ok("signal before the first tick".into()),
            }
            if lp.gate.marker().is_some() {
                break;
            }
        }
    }
    loop {
        let r = match lp.wait(cfg.peer_timeout, stop).await? {
            Wait::Released(r) => r,
            Wait::Stop(why) => return Ok(why),
        };
        let t0 = Instant::now();
        let k = u64::from(r.marker.index);
        let tick = lp.tick_ctx(k);
        lp.out.clear();
        node.tick(&tick, &r.frames, &mut lp.out);
        let paced = lp.pace(k, &r.frames).await;
        let n = lp.out.len();
        if let Some(f) = ack_frame(cfg.session, r.marker.index, n) {
            lp.out.push(f);
        }
        lp.gate.recycle(r.frames);
        lp.send();
        lp.work.record_ns(t0.elapsed().saturating_sub(paced).as_nanos() as u64);
        lp.report.ticks += 1;
        lp.report.sim_time_s = tick.now.as_secs_f64();
        if r.marker.end {
            return Ok("scenario end".into());
        }
        if max_ticks.is_some_and(|m| k + 1 >= m) {
            return Ok("max time".into());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn url(s: &str) -> evsil_bus::BusUrl {
        match s.parse() {
            Ok(u) => u,
            Err(e) => panic!("{s}: {e}"),
        }
    }

    #[test]
    fn nodes_poll_on_udp_and_sleep_at_once_on_socketcan() {
        assert_eq!(spin_for(&url("udp")), DEFAULT_SPIN);
        assert_eq!(spin_for(&url("udp+batch")), DEFAULT_SPIN);
        assert_eq!(spin_for(&url("udp:239.74.170.9:45000")), DEFAULT_SPIN);
        assert_eq!(spin_for(&url("socketcan:vcan0")), Duration::ZERO);
    }
}
