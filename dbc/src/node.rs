//! A node of the network, as the shells drive it.
//!
//! The plant and the VCU are pure state machines behind this trait: once per
//! tick the shell hands them the frames received since the previous tick and
//! collects the frames they send. No I/O, no clock reads: time comes in
//! [`Tick`]. The same node then runs unchanged in real time, in lockstep, in
//! process (benchmarks, sweeps) and in log replay.

use crate::{CanFrame, RxFrame};
use std::time::Duration;

/// Nominal tick period of the bench.
pub const TICK: Duration = Duration::from_millis(10);

/// What the shell tells a node at each tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tick {
    /// Tick number since the start of the scenario (0-based).
    pub index: u64,
    /// Scenario time of this tick: `index * TICK` (virtual, never the wall clock).
    pub now: Duration,
    /// Time since the previous tick this node ran (normally `TICK`; a multiple
    /// of it when the shell had to skip late ticks in real time).
    pub dt: Duration,
    /// Frames this node's shell has sent so far (before this tick).
    pub frames_sent: u64,
    /// Frames this node's shell has received from other senders so far.
    pub frames_received: u64,
    /// Ticks so far that started a whole period or more late.
    pub deadline_misses: u64,
}

impl Tick {
    /// The tick with this index at the nominal period, with empty counters.
    pub fn nominal(index: u64) -> Self {
        Self { index, now: TICK * index as u32, dt: TICK, ..Self::default() }
    }
}

/// One entry of a node's fault memory, for the exit report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Diagnostic {
    /// Fault code.
    pub code: u16,
    /// Its name (`MCU_TIMEOUT`, ...).
    pub name: &'static str,
    /// Scenario time of the first detection, s.
    pub first_s: f64,
    /// Scenario time of the latest detection, s.
    pub last_s: f64,
    /// Cycles in which it was detected.
    pub count: u64,
    /// Detected in the latest cycle.
    pub active: bool,
}

/// A node of the network: frames in, frames out, once per tick.
pub trait Node {
    /// Short name for logs and reports ("plant", "vcu").
    fn name(&self) -> &'static str;

    /// One tick. `rx` holds the frames received since the previous tick, in
    /// arrival order (any ID, possibly malformed); the node appends the frames
    /// it sends this tick to `tx`, in sending order.
    fn tick(&mut self, tick: &Tick, rx: &[RxFrame], tx: &mut Vec<CanFrame>);

    /// True once the node wants the run to end (scenario over, battery empty).
    fn finished(&self) -> bool {
        false
    }

    /// Named counters for the exit report (frames rejected per reason, commands
    /// clamped, safe-state entries, ...).
    fn counters(&self) -> Vec<(&'static str, u64)> {
        Vec::new()
    }

    /// The node's fault memory (diagnostic records), for the exit report.
    fn diagnostics(&self) -> Vec<Diagnostic> {
        Vec::new()
    }
}
