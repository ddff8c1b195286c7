//! The run's recorder: every frame of the bus into `bus.log` (candump format).
//!
//! It runs on its own thread with its own runtime and joins the bus before
//! the nodes start, so nothing they send is missed. In lockstep it takes part
//! in the flow control: every [`ACK_STRIDE`] ticks it confirms, with
//! `SIL_RecorderAck`, the tick it has logged, and the plant never runs more
//! than [`WINDOW`] ticks ahead of it. A recorder that falls behind slows the
//! run down instead of losing frames (UDP drops silently when a receive
//! buffer overflows). Its own acks are logged where it sent them.
//!
//! Lockstep logs are written in tick order ([`order`]: the plant's part of
//! each tick, then the VCU's), so the log of a scenario is the same on every
//! run; real-time logs in receive order.
//!
//! Lockstep logs carry virtual timestamps (start time + scenario time, see
//! [`evsil_node::protocol::stamp::VirtualStamp`]) so they replay at real-time pace;
//! real-time logs carry receive timestamps.

use crate::runlog::RunLog;
use evsil_bus::{Bus, BusError, BusUrl, OpenOptions};
use evsil_dbc::msg::{defs, EscState};
use evsil_dbc::{CanFrame, Message, Origin, RxFrame, Timestamp};
use evsil_node::clock::monotonic_ns;
use evsil_node::protocol::marker::{classify, recorder_ack_frame, Class, ProtocolFrame, Session};
use evsil_node::protocol::order::{LockstepOrder, Observer, Part, FOREIGN_CHANNEL};
use evsil_node::protocol::stamp::VirtualStamp;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// Ticks the plant may run ahead of the recorder (fits a 256 KiB socket buffer).
pub const WINDOW: u32 = 16;
/// The recorder confirms every this many ticks.
pub const ACK_STRIDE: u32 = 4;
/// Lockstep: after a wake-up the recorder lets about this many ticks' frames
/// gather in the socket before it reads them (see [`Gather`]).
pub const GATHER_TICKS: u32 = ACK_STRIDE;
/// The longest it lets them gather (a slow run is not slowed further).
pub const MAX_GATHER: Duration = Duration::from_millis(1);
// After a pause the recorder acks at most GATHER_TICKS + ACK_STRIDE ticks behind
// the plant, which may run WINDOW ahead: the pause must not make the plant wait.
const _: () = assert!(GATHER_TICKS + ACK_STRIDE < WINDOW);

/// What the launcher watches while the run goes.
#[derive(Debug, Default)]
pub struct Progress {
    /// Last plant tick seen (+1; 0 = none yet).
    pub ticks: AtomicU64,
    /// Vehicle speed from ESC_State, 0.01 km/h.
    pub speed_centi_kmh: AtomicI64,
    /// Frames logged.
    pub frames: AtomicU64,
    /// CLOCK_MONOTONIC ns when the first and the last SIL_Tick arrived.
    pub first_tick_ns: AtomicU64,
    /// See `first_tick_ns`.
    pub last_tick_ns: AtomicU64,
    /// The plant's last tick (TickEnd) was seen.
    pub ended: AtomicBool,
    /// A VCU start-up announcement (HELLO) of the run's session was seen.
    pub vcu_hello: AtomicBool,
    /// Frames with the VCU's DBC IDs seen (not protocol frames).
    pub vcu_frames: AtomicU64,
    /// Frames with the plant's DBC IDs seen (not protocol frames).
    pub plant_frames: AtomicU64,
}

/// How to record.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    /// The bus.
    pub url: BusUrl,
    /// Where the log goes (None: no bus.log, the trace only; `--keep summary`).
    pub log: Option<PathBuf>,
    /// Lockstep: virtual timestamps and flow control.
    pub lockstep: bool,
    /// Wall-clock start of the run (origin of virtual timestamps).
    pub t0: Timestamp,
    /// The run's session: protocol frames of another are foreign.
    pub session: Session,
}

/// What the recorder saw.
#[derive(Debug, Clone, Default)]
pub struct RecorderResult {
    /// What it counted, for the summary.
    pub counts: evsil_report::RecorderCounts,
    /// Transport counters and the counts, as one line for the log.
    pub bus_stats: String,
    /// The trace of the frames logged, in the order logged.
    pub trace: evsil_report::Trace,
}

/// Why the recorder could not record.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// Its thread could not be started.
    #[error("cannot start the recorder thread")]
    Thread(#[source] std::io::Error),
    /// Its runtime could not be set up.
    #[error(transparent)]
    Runtime(evsil_node::ShellError),
    /// The bus could not be opened. `BusError`'s message already carries its
    /// cause, so it is kept here as a field, not a `source` (a chain would
    /// print the cause twice).
    #[error("{0}")]
    Open(BusError),
    /// The bus failed while recording (the message carries the cause, as for
    /// [`RecorderError::Open`]).
    #[error("recorder: {0}")]
    Receive(BusError),
    /// The log could not be created.
    #[error("cannot create {path}")]
    Create {
        /// The log.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A frame could not be written to the log.
    #[error("cannot write the log")]
    Write(#[source] std::io::Error),
    /// The log could not be flushed and closed.
    #[error("cannot finish the log")]
    Finish(#[source] std::io::Error),
    /// It did not say it listens in time.
    #[error("the recorder did not start within 10 s")]
    NotStarted,
    /// Its thread panicked.
    #[error("the recorder thread panicked")]
    Panicked,
}

type Result<T, E = RecorderError> = std::result::Result<T, E>;

/// A running recorder.
pub struct Recorder {
    stop: Arc<AtomicBool>,
    /// Live progress.
    pub progress: Arc<Progress>,
    handle: Option<JoinHandle<Result<RecorderResult>>>,
}

impl Recorder {
    /// Opens the bus and starts recording; returns once the recorder listens.
    pub fn start(cfg: RecorderConfig) -> Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let progress = Arc::new(Progress::default());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<String>>();
        let (s, p) = (stop.clone(), progress.clone());
        let handle = std::thread::Builder::new()
            .name("evsil-recorder".into())
            .spawn(move || record(cfg, s, p, ready_tx))
            .map_err(RecorderError::Thread)?;
        match ready_rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(description)) => {
                tracing::info!(bus = %description, "recording");
                Ok(Self { stop, progress, handle: Some(handle) })
            }
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(e)
            }
            Err(_) => Err(RecorderError::NotStarted),
        }
    }

    /// Stops after the bus has been quiet briefly, flushes the log, and
    /// returns what was recorded.
    pub fn finish(mut self) -> Result<RecorderResult> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.take() {
            Some(h) => match h.join() {
                Ok(r) => r,
                Err(_) => Err(RecorderError::Panicked),
            },
            None => Ok(RecorderResult::default()),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Lockstep: how long the recorder waits after a wake-up before it drains
/// the socket.
///
/// Every tick brings two bursts of frames (the plant's, then the VCU's); a
/// recorder that reads each as it comes wakes twice per tick and takes CPU
/// from the two nodes on the run's critical path (on two cores the three
/// processes share them). Sleeping [`GATHER_TICKS`] tick periods (measured
/// from the tick markers' arrival, at most [`MAX_GATHER`]) before each drain
/// lets the kernel queue several ticks, so one wake-up and a few `recvmmsg`
/// take them all. The flow control stays safe: the recorder then acks at
/// most `GATHER_TICKS + ACK_STRIDE` ticks behind the plant, within
/// [`WINDOW`], and the socket never holds more than the window (the plant
/// waits for the acks). Nothing else changes: the log is written in tick
/// order from the same frames.
#[derive(Debug, Default)]
struct Gather {
    /// Arrival of the last tick marker (its receive time stamp, ns).
    last_tick_ns: Option<u64>,
    /// Smoothed tick period (ns).
    period_ns: f64,
}

impl Gather {
    /// A tick marker arrived at `now_ns`. Receive time stamps are wall-clock
    /// time: a step of the clock backwards counts as 0, one forwards (NTP, a
    /// resumed VM) at most 4 periods, so that one jump cannot hold the pause
    /// at its cap for hundreds of ticks.
    fn tick(&mut self, now_ns: u64) {
        if let Some(last) = self.last_tick_ns {
            let mut d = now_ns.saturating_sub(last) as f64;
            if self.period_ns > 0.0 {
                d = d.min(4.0 * self.period_ns);
            }
            // Exponential average over about 16 ticks; the first sample sets it.
            self.period_ns =
                if self.period_ns == 0.0 { d } else { self.period_ns + (d - self.period_ns) / 16.0 };
        }
        self.last_tick_ns = Some(now_ns);
    }

    /// How long to let frames gather before the next drain.
    fn pause(&self) -> Duration {
        let ns = self.period_ns * f64::from(GATHER_TICKS);
        Duration::from_nanos(ns as u64).min(MAX_GATHER)
    }
}

fn interface_name(url: &BusUrl) -> String {
    match url {
        BusUrl::SocketCan { iface } => iface.clone(),
        // What python-can's Logger and `evsil dump` write for non-SocketCAN buses.
        _ => "vcan0".into(),
    }
}

/// A received frame on its way into the log.
#[derive(Debug, Clone, Copy)]
struct Item {
    ts: Timestamp,
    frame: CanFrame,
    origin: Origin,
    /// Not the run's: logged on [`FOREIGN_CHANNEL`], not counted as progress.
    foreign: bool,
}

struct Sink {
    log: RunLog,
    iface: String,
    stamp: Option<VirtualStamp>,
    progress: Arc<Progress>,
    tx: evsil_bus::BusTx,
    lockstep: bool,
    session: Session,
    gather: Gather,
}

impl Sink {
    fn log(&mut self, ts: Timestamp, f: &CanFrame) -> Result<()> {
        let ts = match self.stamp.as_mut() {
            Some(v) => v.stamp(f),
            None => ts,
        };
        self.log.write(ts, &self.iface, f).map_err(RecorderError::Write)?;
        self.progress.frames.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    fn take(&mut self, item: Item) -> Result<()> {
        let (ts, f) = (item.ts, &item.frame);
        if item.foreign {
            // Where it arrived, on its own channel; the virtual clock does not move for it.
            let ts = self.stamp.as_ref().map_or(ts, VirtualStamp::now);
            self.log.write(ts, FOREIGN_CHANNEL, f).map_err(RecorderError::Write)?;
            self.progress.frames.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        }
        self.log(ts, f)?;
        let class = classify(f);
        match class {
            Class::Protocol(ProtocolFrame::Hello(s)) if s == self.session => {
                self.progress.vcu_hello.store(true, Ordering::Relaxed);
            }
            Class::NotProtocol => match evsil_dbc::network::Side::of_id(f.id()) {
                Some(evsil_dbc::network::Side::Vcu) => {
                    self.progress.vcu_frames.fetch_add(1, Ordering::Relaxed);
                }
                Some(evsil_dbc::network::Side::Plant) => {
                    self.progress.plant_frames.fetch_add(1, Ordering::Relaxed);
                }
                None => {}
            },
            _ => {}
        }
        if let Class::Protocol(ProtocolFrame::Tick(m)) = class {
            if m.session == self.session {
                let t = (m.index, m.end);
                let now = monotonic_ns();
                // When it arrived (the receive time stamp), not when a batch was read.
                self.gather.tick(ts.0);
                let _ = self.progress.first_tick_ns.compare_exchange(
                    0,
                    now,
                    Ordering::Relaxed,
                    Ordering::Relaxed,
                );
                self.progress.last_tick_ns.store(now, Ordering::Relaxed);
                self.progress.ticks.store(u64::from(t.0) + 1, Ordering::Relaxed);
                if t.1 {
                    self.progress.ended.store(true, Ordering::Relaxed);
                }
                if self.lockstep && (t.0 % ACK_STRIDE == 0 || t.1) {
                    if let Some(ack) = recorder_ack_frame(self.session, t.0) {
                        match self.tx.send(&ack) {
                            Ok(()) => self.log(ts, &ack)?,
                            Err(e) => tracing::warn!("recorder ack: {e}"),
                        }
                    }
                }
            }
        } else if f.id() == defs::ESC_STATE.id {
            if let Ok(e) = EscState::decode(f) {
                self.progress
                    .speed_centi_kmh
                    .store((e.vehicle_speed * 100.0).round() as i64, Ordering::Relaxed);
            }
        }
        Ok(())
    }
}

/// The recorder's runtime, its bus and its log, before it says it listens.
fn open(cfg: &RecorderConfig) -> Result<(tokio::runtime::Runtime, Bus, RunLog)> {
    let rt = evsil_node::runtime().map_err(RecorderError::Runtime)?;
    let bus = {
        let _g = rt.enter();
        Bus::open_with(&cfg.url, &OpenOptions::default())
    }
    .map_err(RecorderError::Open)?;
    let log = RunLog::create(cfg.log.as_deref(), cfg.session)
        .map_err(|source| RecorderError::Create { path: cfg.log.clone().unwrap_or_default(), source })?;
    Ok((rt, bus, log))
}

fn record(
    cfg: RecorderConfig,
    stop: Arc<AtomicBool>,
    progress: Arc<Progress>,
    ready: std::sync::mpsc::Sender<Result<String>>,
) -> Result<RecorderResult> {
    let (rt, bus, log) = match open(&cfg) {
        Ok(opened) => opened,
        Err(e) => {
            // `start` reports it (it waits on `ready`); this thread's result
            // is then never read.
            let _ = ready.send(Err(e));
            return Ok(RecorderResult::default());
        }
    };
    let description = bus.description().to_string();
    let (tx, mut rx) = bus.split();
    let mut sink = Sink {
        log,
        iface: interface_name(&cfg.url),
        stamp: cfg.lockstep.then(|| VirtualStamp::new(cfg.t0)),
        progress,
        tx,
        lockstep: cfg.lockstep,
        session: cfg.session,
        gather: Gather::default(),
    };
    let _ = ready.send(Ok(description));
    let mut batch = Vec::with_capacity(1024);
    let mut order = cfg.lockstep.then(LockstepOrder::<Item>::default);
    let mut observer = Observer::new(cfg.session);
    let mut ready_frames: Vec<Item> = Vec::with_capacity(1024);
    // Into the log: at once in real time (faults are injected on purpose there:
    // every frame is logged as received), in tick order and with senders
    // judged in lockstep.
    // Returns whether the frame was the run's (foreign frames do not keep the
    // recorder from noticing that the run has gone quiet).
    let mut put = |sink: &mut Sink, rx: RxFrame| -> Result<bool> {
        let mut item = Item { ts: rx.timestamp, frame: rx.frame, origin: rx.origin, foreign: false };
        match order.as_mut() {
            None => sink.take(item).map(|()| true),
            Some(o) => {
                let (part, marker) = observer.attribute(&rx);
                if let Some((fixed, origin)) = observer.take_fixed() {
                    // What other senders put into this part before its sender was known.
                    let before = ready_frames.len();
                    o.expel(
                        fixed,
                        |it| {
                            it.foreign = it.origin.is_known() && it.origin != origin;
                            it.foreign
                        },
                        &mut ready_frames,
                    );
                    observer.foreign += (ready_frames.len() - before) as u64;
                }
                item.foreign = part == Part::Foreign;
                o.push(item, part, marker, (&rx).into(), &mut ready_frames);
                for it in ready_frames.drain(..) {
                    sink.take(it)?;
                }
                Ok(!item.foreign)
            }
        }
    };
    let result: Result<()> = rt.block_on(async {
        let mut quiet_since: Option<std::time::Instant> = None;
        let mut stop_asked: Option<std::time::Instant> = None;
        // One timer for the whole recording (not one per received batch, which would put a
        // timer into tokio's wheel and take it out again for every wake-up).
        let mut poll = tokio::time::interval(Duration::from_millis(20));
        poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                f = rx.recv() => match f {
                    Ok(f) => {
                        let mut ours = put(&mut sink, f)?;
                        if sink.lockstep {
                            // On this thread's own runtime: nothing else waits on it.
                            let pause = sink.gather.pause();
                            if !pause.is_zero() {
                                std::thread::sleep(pause);
                            }
                        }
                        batch.clear();
                        // What was read before an error is logged first: nothing is lost from the log.
                        let drained = rx.drain(&mut batch);
                        for f in batch.drain(..) {
                            ours |= put(&mut sink, f)?;
                        }
                        drained.map_err(RecorderError::Receive)?;
                        if ours {
                            quiet_since = None;
                        }
                    }
                    Err(e) => return Err(RecorderError::Receive(e)),
                },
                _ = poll.tick() => {
                    if stop.load(Ordering::Relaxed) {
                        // Stop once the run's frames have been quiet for 100 ms, and at
                        // the latest 2 s after being asked (a bus that others keep busy,
                        // in real time, never goes quiet).
                        let asked = *stop_asked.get_or_insert_with(std::time::Instant::now);
                        let since = *quiet_since.get_or_insert_with(std::time::Instant::now);
                        if since.elapsed() >= Duration::from_millis(100) || asked.elapsed() >= Duration::from_secs(2) {
                            return Ok(());
                        }
                    }
                }
            }
        }
    });
    let (mut lost_markers, mut reordered) = (0, 0);
    if let Some(o) = order.as_mut() {
        o.finish(&mut ready_frames);
        for it in ready_frames.drain(..) {
            sink.take(it)?;
        }
        (lost_markers, reordered) = (o.lost_markers, o.reordered);
    }
    let frames_logged = sink.log.frames_written();
    let mut stats = rx.stats().to_string();
    if lost_markers > 0 {
        tracing::warn!(
            lost_markers,
            "lockstep markers that never reached the recorder; frames kept with the next tick"
        );
        stats.push_str(&format!(", lockstep markers lost {lost_markers}"));
    }
    if reordered > 0 {
        // The kernel delivered a sender's frames out of order; the log has them as sent.
        tracing::debug!(reordered, "tick parts put back into their senders' order");
        stats.push_str(&format!(", tick parts put back in sent order {reordered}"));
    }
    let trace = sink.log.finish().map_err(RecorderError::Finish)?;
    result?;
    let foreign = observer.foreign;
    if foreign > 0 {
        stats.push_str(&format!(", foreign frames {foreign} (logged on channel {FOREIGN_CHANNEL})"));
    }
    let bus = rx.stats();
    let counts = evsil_report::RecorderCounts {
        frames_logged,
        received: bus.received,
        malformed: bus.malformed,
        foreign,
        lost_markers,
        reordered_parts: reordered,
    };
    Ok(RecorderResult { counts, bus_stats: stats, trace })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gather_waits_for_a_few_ticks_and_never_long() {
        let mut g = Gather::default();
        // Nothing known yet: drain at once.
        assert_eq!(g.pause(), Duration::ZERO);
        g.tick(1_000_000);
        assert_eq!(g.pause(), Duration::ZERO);
        // Ticks 100 us apart: gather GATHER_TICKS of them.
        for k in 1..=40u64 {
            g.tick(1_000_000 + k * 100_000);
        }
        assert_eq!(g.pause(), Duration::from_micros(100 * u64::from(GATHER_TICKS)));
        // A forward step of the wall clock moves the period by at most 4 periods / 16.
        g.tick(1_000_000 + 40 * 100_000 + 60_000_000_000);
        assert!(g.pause() < Duration::from_micros(100 * u64::from(GATHER_TICKS) * 5 / 4), "{:?}", g.pause());
        // A slow run (20 ms ticks, e.g. a stepping debugger) is capped.
        let t = 1_000_000 + 40 * 100_000 + 60_000_000_000;
        for k in 1..=200u64 {
            g.tick(t + k * 20_000_000);
        }
        assert_eq!(g.pause(), MAX_GATHER);
    }
}
