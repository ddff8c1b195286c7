//! The timestamps of a lockstep or in-process log.

use super::marker::{classify, Class, ProtocolFrame};
use evsil_dbc::{CanFrame, Timestamp, TICK};

/// Virtual timestamps for lockstep and in-process logs: the start time plus
/// the scenario time of the tick a frame belongs to, plus 10 us per frame
/// within the tick, so a lockstep log replays at the pace of a real-time run.
#[derive(Debug, Clone)]
pub struct VirtualStamp {
    t0: Timestamp,
    tick: u64,
    n: u64,
}

impl VirtualStamp {
    /// Stamps starting at `t0`.
    pub fn new(t0: Timestamp) -> Self {
        Self { t0, tick: 0, n: 0 }
    }

    /// The time the next frame would get, without counting a frame: for
    /// frames that are not the run's.
    pub fn now(&self) -> Timestamp {
        self.t0.add_nanos(self.tick * TICK.as_nanos() as u64 + self.n * 10_000)
    }

    /// The timestamp of the next frame on the bus.
    pub fn stamp(&mut self, f: &CanFrame) -> Timestamp {
        let ts = self.t0.add_nanos(self.tick * TICK.as_nanos() as u64 + self.n * 10_000);
        self.n += 1;
        if let Class::Protocol(ProtocolFrame::Ack(a)) = classify(f) {
            self.tick = u64::from(a.index) + 1;
            self.n = 0;
        }
        ts
    }
}
