//! The lockstep protocol, on the bus itself.
//!
//! The plant is the master: at tick k it sends its frames and then `SIL_Tick`
//! (TickIndex = k, TickFrames = how many frames it sent before it). The VCU,
//! the follower, waits for that marker *and* that many plant frames, runs its
//! tick on exactly those frames, sends its own frames and then `SIL_TickAck`
//! (AckIndex = k, AckFrames = its frame count). The plant waits for the ack and
//! the VCU's frames before tick k+1. So each node sees, in each tick, exactly
//! the frames it would see in real time with the VCU ticking just after the
//! plant, and the partition of frames into ticks does not depend on how the
//! transport interleaves two senders: a lockstep run is a pure function of
//! its scenario.
//!
//! Before the first tick the follower announces itself with `SIL_TickAck`
//! carrying [`HELLO`] as its index, every [`HELLO_PERIOD`], until the first
//! `SIL_Tick` arrives.
//!
//! [`Gate`] is the pure part: it takes frames in arrival order and says when a
//! tick may run and with which frames.

use super::marker::{self, Marker, HELLO};
use super::Role;
use evsil_dbc::msg::defs;
use evsil_dbc::{CanFrame, CanId, RxFrame};

/// A tick's worth of frames, released by the gate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Release {
    /// The marker that closed the peer's tick.
    pub marker: Marker,
    /// Every frame received since the previous release, in arrival order
    /// (including the marker itself and any foreign frames).
    pub frames: Vec<RxFrame>,
    /// Peer frames the marker announced that never arrived (only when
    /// released by [`Gate::force`]).
    pub missing: u32,
}

/// Collects frames until the peer's tick is complete.
#[derive(Debug, Clone)]
pub struct Gate {
    role: Role,
    peer_ids: Vec<CanId>,
    marker_id: CanId,
    expect: Option<u32>,
    pending: Vec<RxFrame>,
    /// A released tick's buffer, given back (cleared) for the next tick:
    /// no allocation per tick once warm.
    spare: Vec<RxFrame>,
    peer_count: u32,
    marker: Option<Marker>,
    hello_seen: bool,
    stray_markers: u64,
}

impl Gate {
    /// A gate for a node playing `role`; its peer is the other side of the bench.
    pub fn new(role: Role) -> Self {
        let marker_id = match role {
            Role::Master => defs::SIL_TICK_ACK.id,
            Role::Follower => defs::SIL_TICK.id,
        };
        let peer_ids = role.side().peer().messages().filter(|d| d.id != marker_id).map(|d| d.id).collect();
        Self {
            role,
            peer_ids,
            marker_id,
            expect: None,
            pending: Vec::with_capacity(32),
            spare: Vec::with_capacity(32),
            peer_count: 0,
            marker: None,
            hello_seen: false,
            stray_markers: 0,
        }
    }

    /// The role this gate plays.
    pub fn role(&self) -> Role {
        self.role
    }

    /// Sets the marker index expected next (the master expects the ack of
    /// the tick it just ran).
    pub fn expect(&mut self, index: u32) {
        self.expect = Some(index);
    }

    /// True once the follower's announcement has been seen (master side).
    pub fn hello_seen(&self) -> bool {
        self.hello_seen
    }

    /// Markers that did not fit the expected sequence (ignored).
    pub fn stray_markers(&self) -> u64 {
        self.stray_markers
    }

    /// Takes one received frame.
    pub fn push(&mut self, rx: RxFrame) {
        let f = &rx.frame;
        if f.id() == self.marker_id && f.is_data() {
            if let Some(m) = self.parse_marker(f) {
                if m.index == HELLO && self.role == Role::Master {
                    self.hello_seen = true;
                } else if self.marker.is_none() && self.expect.is_none_or(|e| e == m.index) {
                    self.marker = Some(m);
                } else {
                    self.stray_markers += 1;
                }
            } else {
                self.stray_markers += 1;
            }
        } else if self.peer_ids.contains(&f.id()) {
            self.peer_count = self.peer_count.saturating_add(1);
        }
        self.pending.push(rx);
    }

    fn parse_marker(&self, f: &CanFrame) -> Option<Marker> {
        match self.role {
            Role::Follower => marker::decode_tick(f),
            Role::Master => marker::decode_ack(f),
        }
    }

    /// The marker received for the current tick, if any.
    pub fn marker(&self) -> Option<Marker> {
        self.marker
    }

    /// Releases the tick's frames once the marker and all the frames it
    /// announces have arrived.
    pub fn poll(&mut self) -> Option<Release> {
        let m = self.marker?;
        if self.peer_count < m.frames {
            return None;
        }
        Some(self.release(m, 0))
    }

    /// Releases whatever has arrived although announced frames are missing
    /// (after a grace period: a lost datagram must not hang the run).
    pub fn force(&mut self) -> Option<Release> {
        let m = self.marker?;
        let missing = m.frames.saturating_sub(self.peer_count);
        Some(self.release(m, missing))
    }

    fn release(&mut self, m: Marker, missing: u32) -> Release {
        self.marker = None;
        self.peer_count = 0;
        self.expect = m.index.checked_add(1);
        let next = std::mem::take(&mut self.spare);
        Release { marker: m, frames: std::mem::replace(&mut self.pending, next), missing }
    }

    /// Gives a released tick's frame buffer back for reuse (its contents are
    /// dropped).
    pub fn recycle(&mut self, mut frames: Vec<RxFrame>) {
        frames.clear();
        if frames.capacity() > self.spare.capacity() {
            self.spare = frames;
        }
    }

    /// Frames held since the last release (the master's tick 0 takes these).
    pub fn take_pending(&mut self) -> Vec<RxFrame> {
        self.peer_count = 0;
        let next = std::mem::take(&mut self.spare);
        std::mem::replace(&mut self.pending, next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::marker::{ack_frame, tick_frame};
    use evsil_dbc::msg::{EscState, McuState, VcuMotorCmd};
    use evsil_dbc::Message;
    use evsil_dbc::Timestamp;

    fn rx(f: CanFrame) -> RxFrame {
        RxFrame { timestamp: Timestamp(0), frame: f }
    }

    fn frame<M: Message>(m: M) -> CanFrame {
        match m.encode() {
            Ok(f) => f,
            Err(e) => panic!("{e}"),
        }
    }

    fn some<T>(o: Option<T>) -> T {
        match o {
            Some(v) => v,
            None => panic!("expected a value"),
        }
    }

    #[test]
    fn follower_waits_for_marker_and_announced_frames() {
        let mut g = Gate::new(Role::Follower);
        // Marker overtakes one of the plant's frames: the tick must not run yet.
        g.push(rx(frame(McuState::default())));
        g.push(rx(some(tick_frame(0, 2, true, false))));
        assert_eq!(g.poll(), None);
        g.push(rx(frame(EscState::default())));
        let r = some(g.poll());
        assert_eq!(r.marker, Marker { index: 0, frames: 2, end: false });
        assert_eq!(r.frames.len(), 3);
        assert_eq!(r.missing, 0);
        // The next marker must carry index 1; a repeated 0 is stray.
        g.push(rx(some(tick_frame(0, 0, true, false))));
        assert_eq!(g.poll(), None);
        assert_eq!(g.stray_markers(), 1);
        g.push(rx(some(tick_frame(1, 0, true, true))));
        assert!(some(g.poll()).marker.end);
    }

    #[test]
    fn foreign_frames_pass_through_but_do_not_count() {
        let mut g = Gate::new(Role::Follower);
        g.push(rx(frame(VcuMotorCmd::default()))); // not from the plant
        g.push(rx(some(tick_frame(0, 1, true, false))));
        assert_eq!(g.poll(), None);
        let r = some(g.force());
        assert_eq!(r.missing, 1);
        assert_eq!(r.frames.len(), 2);
    }

    #[test]
    fn master_sees_hello_and_acks() {
        let mut g = Gate::new(Role::Master);
        g.push(rx(some(ack_frame(HELLO, 0))));
        assert!(g.hello_seen());
        assert_eq!(g.poll(), None);
        let _ = g.take_pending();
        g.expect(0);
        g.push(rx(frame(VcuMotorCmd::default())));
        g.push(rx(some(ack_frame(0, 1))));
        let r = some(g.poll());
        assert_eq!(r.marker.index, 0);
        assert_eq!(r.frames.len(), 2);
    }
}
