//! # evsil-node: the shell around the pure cores
//!
//! The plant and the VCU are [`evsil_dbc::Node`]s: frames in, frames out, once
//! per tick, no I/O. This crate runs such a node on a bus:
//!
//! * in **real time** ([`realtime`]): one thread sleeps to absolute 10 ms
//!   deadlines on CLOCK_MONOTONIC (not tokio's millisecond timer), reads the
//!   frames waiting in the socket itself (no receive task: at most
//!   [`link::RX_BATCH`] a tick, the rest stays in the socket for the next),
//!   ticks the node and sends its frames;
//! * in **lockstep** ([`lockstep`]): virtual time, as fast as the two processes
//!   can exchange frames, using the `SIL_Tick`/`SIL_TickAck` protocol of
//!   [`protocol`] on the bus itself.
//!
//! Both write a [`report::NodeReport`] at exit.

pub mod args;
pub mod clock;
pub mod inproc;
pub mod link;
pub mod lockstep;
pub mod mode;
pub mod process;
pub mod protocol;
pub mod realtime;
pub mod report;
pub mod signals;

pub use args::ShellArgs;
pub use mode::Mode;
pub use process::run_process;
pub use protocol::{Role, Side};
pub use report::NodeReport;

/// What else the gate saw while it waited: a peer that answers wrongly is
/// not a silent one.
fn peer_timeout_hint(stray_markers: u64, foreign_frames: u64) -> String {
    let mut h = String::new();
    if stray_markers > 0 {
        h.push_str(&format!(
            "; {stray_markers} of its markers had a tick index other than the one awaited (SIL_TickAck.AckIndex \
             must be the SIL_Tick's TickIndex, docs/protocol.md)"
        ));
    }
    if foreign_frames > 0 {
        h.push_str(&format!(
            "; {foreign_frames} frames were foreign: of another session (the peer's --session or SIL_ session \
             field is not the run's?) or of another sender"
        ));
    }
    h
}

/// Why a shell stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    /// The lockstep peer stopped answering.
    #[error(
        "the lockstep peer did not answer for {waited_s} s: did it stop or crash? (see its log){}",
        peer_timeout_hint(*stray_markers, *foreign_frames)
    )]
    PeerTimeout {
        /// How long we waited.
        waited_s: f64,
        /// Markers of the run's session that were not the expected ones (a
        /// wrong `AckIndex`), so far.
        stray_markers: u64,
        /// Frames judged foreign (another session, a sender not the peer's), so far.
        foreign_frames: u64,
    },
    /// The peer announced frames that never came, tick after tick.
    #[error(
        "the lockstep peer announced frames that never arrived in {ticks} of the last {window} ticks ({missing} \
         frames in all; each such tick waits {grace_ms} ms): it sends them with IDs the DBC does not give \
         it (a wrong or extended ID, another node's message), or on another bus. Its frames must be the \
         DBC's messages of its node, and its count in the marker (SIL_TickAck.AckFrames) only those \
         (docs/protocol.md)"
    )]
    PeerFramesMissing {
        /// Ticks run without announced frames, of the last `window`.
        ticks: u32,
        /// The ticks counted over.
        window: u32,
        /// Announced frames that never arrived in the run so far.
        missing: u64,
        /// The grace each tick waited, ms.
        grace_ms: u64,
    },
    /// No lockstep peer appeared.
    #[error("no lockstep peer announced itself within {waited_s} s: start the other node on the same bus")]
    NoPeer {
        /// How long we waited.
        waited_s: f64,
    },
    /// The launcher's recorder stopped confirming ticks.
    #[error("the recorder has not confirmed tick {tick} for {waited_s} s: is `evsil run` still alive?")]
    RecorderStalled {
        /// The tick waiting to run.
        tick: u64,
        /// How long we waited.
        waited_s: f64,
    },
    /// The start instant lies further ahead than a start of this run can:
    /// an instant on another clock (CLOCK_REALTIME's ns since 1970), which
    /// would make the node sleep for decades.
    #[error(
        "the start instant {start_at_ns} ns (--start-at-ns, or read by --wait-start) is {ahead_s:.0} s \
         ahead of CLOCK_MONOTONIC's now ({now_ns} ns); more than {max_ahead_s} s ahead is refused. Give \
         a CLOCK_MONOTONIC instant in ns, as `evsil run` computes (Python: \
         time.clock_gettime_ns(time.CLOCK_MONOTONIC) + a few hundred ms); `date +%s%N` is CLOCK_REALTIME, \
         another clock"
    )]
    StartTooFarAhead {
        /// The start instant given, CLOCK_MONOTONIC ns.
        start_at_ns: u64,
        /// CLOCK_MONOTONIC when it was checked, ns.
        now_ns: u64,
        /// How far ahead it is, s.
        ahead_s: f64,
        /// The furthest ahead a start may be, s.
        max_ahead_s: u64,
    },
    /// The start instant lies so far back that the whole `--max-time` is
    /// already over: the node would run one tick, at a scenario time past
    /// its end, and exit as if it had run the scenario.
    #[error(
        "the start instant {start_at_ns} ns (--start-at-ns, or read by --wait-start) is {behind_s:.3} s \
         before CLOCK_MONOTONIC's now ({now_ns} ns): the whole --max-time of {max_time_s} s is over \
         already. Give the start instant of a run still going (CLOCK_MONOTONIC ns, as `evsil run` \
         computes), or none (tick 0 then comes 100 ms after start)"
    )]
    StartOver {
        /// The start instant given, CLOCK_MONOTONIC ns.
        start_at_ns: u64,
        /// CLOCK_MONOTONIC when it was checked, ns.
        now_ns: u64,
        /// How far back it is, s.
        behind_s: f64,
        /// The `--max-time`, s.
        max_time_s: f64,
    },
    /// Options the argument parser would have refused, in `ShellArgs` built
    /// by hand.
    #[error("{0}")]
    Args(String),
    /// `--wait-start` got no start instant.
    #[error("--wait-start: {0}")]
    Start(String),
    /// The transport closed.
    #[error("the bus was closed")]
    BusClosed,
    /// The bus could not be opened.
    #[error("{0}")]
    Bus(#[from] evsil_bus::BusError),
    /// The `evsil run` that started this node is gone (it died before the
    /// node could tie itself to it).
    #[error("the launcher (pid {launcher}) is gone (parent now pid {parent}): stopping")]
    LauncherGone {
        /// The pid the launcher gave.
        launcher: u32,
        /// The parent now.
        parent: u32,
    },
    /// The async runtime or signal handling could not be set up.
    #[error("cannot set up the runtime: {0}")]
    Runtime(String),
    /// A run that failed part-way, with what it had counted.
    #[error("{error}")]
    Failed {
        /// The cause.
        error: Box<ShellError>,
        /// The report up to the failure.
        report: Box<NodeReport>,
    },
}

/// SIGINT or SIGTERM, as an awaitable: [`signals::StopSignal`] with the
/// shell's error type.
pub(crate) struct Stop(signals::StopSignal);

impl Stop {
    pub(crate) fn new() -> Result<Self, ShellError> {
        signals::StopSignal::new().map(Self).map_err(|e| ShellError::Runtime(format!("stop signals: {e}")))
    }

    pub(crate) async fn recv(&mut self) {
        self.0.recv().await;
    }
}

/// The single-threaded tokio runtime a node process opens its bus in and
/// receives with.
pub fn runtime() -> Result<tokio::runtime::Runtime, ShellError> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| ShellError::Runtime(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::ShellError;

    #[test]
    fn a_peer_that_answers_wrongly_is_told_from_a_silent_one() {
        let silent = ShellError::PeerTimeout { waited_s: 10.0, stray_markers: 0, foreign_frames: 0 };
        assert!(silent.to_string().ends_with("did it stop or crash? (see its log)"), "{silent}");
        let wrong = ShellError::PeerTimeout { waited_s: 10.0, stray_markers: 3, foreign_frames: 182 };
        let t = wrong.to_string();
        assert!(t.contains("3 of its markers had a tick index other than the one awaited"), "{t}");
        assert!(t.contains("182 frames were foreign: of another session"), "{t}");
    }
}
