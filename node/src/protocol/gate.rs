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

use super::marker::{self, Marker, Session, HELLO};
use super::{sent, Role};
use evsil_dbc::msg::defs;
use evsil_dbc::{isotp, CanFrame, CanId, Origin, RxFrame, Timestamp};

/// A tick's worth of frames, released by the gate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Release {
    /// The marker that closed the peer's tick.
    pub marker: Marker,
    /// Every frame of the run received since the previous release, in
    /// arrival order (including the marker itself; foreign frames are not
    /// passed on, see [`Gate::push`]), except that the peer's frames are in
    /// the order the peer stamped them where its stamps can say it
    /// ([`super::sent`]): the tick then sees what was sent, in the order
    /// sent, however the kernel delivered it. The marker and a tester's
    /// requests stay where they arrived (nodes take no input from `SIL_`
    /// frames, so the marker's place among the peer's frames changes nothing).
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
    /// The peer's stamp on that marker, where the transport carries one.
    marker_sent: Option<Timestamp>,
    /// Releases whose peer frames had to be put back into the order sent.
    reordered: u64,
    hello_seen: bool,
    session: Session,
    /// The peer's sender address, once its first marker (or announcement)
    /// of this session has been seen, where the transport gives one.
    peer_origin: Option<Origin>,
    stray_markers: u64,
    foreign: u64,
    /// Follower: diagnostic requests from any sender pass.
    testers: bool,
}

impl Gate {
    /// A gate for a node playing `role` in the run `session`; its peer is
    /// the other side of the bench.
    pub fn new(role: Role, session: Session) -> Self {
        let marker_id = match role {
            Role::Master => defs::SIL_TICK_ACK.id,
            Role::Follower => defs::SIL_TICK.id,
        };
        let mut peer_ids: Vec<CanId> =
            role.side().peer().messages().filter(|d| d.id != marker_id).map(|d| d.id).collect();
        // The VCU's diagnostic responses are frames of its tick like its
        // messages (its ack counts them); they are not in the DBC.
        if role == Role::Master {
            peer_ids.push(isotp::RESPONSE_ID);
        }
        Self {
            role,
            peer_ids,
            marker_id,
            // The follower's first tick is tick 0; the master sets what it expects.
            expect: (role == Role::Follower).then_some(0),
            pending: Vec::with_capacity(32),
            spare: Vec::with_capacity(32),
            peer_count: 0,
            marker: None,
            marker_sent: None,
            reordered: 0,
            hello_seen: false,
            session,
            peer_origin: None,
            stray_markers: 0,
            foreign: 0,
            testers: false,
        }
    }

    /// Follower: with `yes`, a tester's diagnostic requests (0x7E0, 0x7DF)
    /// pass from any sender (see [`Gate::push`]). Off by default: then they
    /// are foreign like any third sender's frames, and a run stays a pure
    /// function of its scenario however much junk hits those IDs.
    pub fn accept_testers(mut self, yes: bool) -> Self {
        self.testers = yes && self.role == Role::Follower;
        self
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

    /// Frames that were not the run's, dropped: markers of another session
    /// or that do not decode, and, once the peer's address is known, every
    /// frame from another sender.
    pub fn foreign(&self) -> u64 {
        self.foreign
    }

    /// The peer's sender address, once known.
    pub fn peer_origin(&self) -> Option<Origin> {
        self.peer_origin
    }

    /// Takes one received frame.
    ///
    /// What is not the run's is counted ([`Gate::foreign`]) and dropped, so
    /// junk on the bus, however much, changes neither a tick's frames nor
    /// the counts the nodes see: a marker of another session (or one that
    /// does not decode), and, where the transport names senders, any frame
    /// from a sender other than the peer once the peer's first marker of
    /// this session has fixed its address. A marker of this session that
    /// does not fit the sequence (a repeat, a jump) is counted as stray and
    /// passed on (the node ignores `SIL_` frames).
    ///
    /// A tester's diagnostic requests (0x7E0, 0x7DF, see
    /// [`evsil_dbc::isotp`]) come from a third sender by nature: a follower
    /// (the VCU) that [`Gate::accept_testers`] takes them from anyone and
    /// passes them on with the tick's frames, so a tester can talk to a
    /// lockstep VCU. They are not peer frames (the plant's marker does not
    /// count them).
    pub fn push(&mut self, rx: RxFrame) {
        if self.peer_origin.is_some_and(|o| rx.origin.is_known() && rx.origin != o) && !self.tester_frame(&rx)
        {
            self.foreign += 1;
            return;
        }
        let f = &rx.frame;
        if f.id() == self.marker_id {
            let Some(m) = self.parse_marker(f).filter(|m| m.session == self.session) else {
                self.foreign += 1;
                return;
            };
            if m.index == HELLO && self.role == Role::Master {
                self.hello_seen = true;
                self.lock_peer(rx.origin);
            } else if self.marker.is_none() && self.expect.is_none_or(|e| e == m.index) {
                self.marker = Some(m);
                self.marker_sent = rx.sent;
                self.lock_peer(rx.origin);
            } else {
                self.stray_markers += 1;
            }
        } else if self.peer_ids.contains(&f.id()) {
            self.peer_count = self.peer_count.saturating_add(1);
        }
        self.pending.push(rx);
    }

    /// A diagnostic request the follower takes from any sender.
    fn tester_frame(&self, rx: &RxFrame) -> bool {
        self.testers && isotp::is_request_id(rx.frame.id())
    }

    /// Fixes the peer's address (the first time only) and drops what other
    /// senders put in the pending frames before it was known.
    fn lock_peer(&mut self, origin: Origin) {
        if self.peer_origin.is_some() || !origin.is_known() {
            return;
        }
        self.peer_origin = Some(origin);
        let before = self.pending.len();
        let testers = self.testers;
        self.pending.retain(|r| {
            !r.origin.is_known() || r.origin == origin || (testers && isotp::is_request_id(r.frame.id()))
        });
        self.foreign += (before - self.pending.len()) as u64;
        let ids = &self.peer_ids;
        self.peer_count = self.pending.iter().filter(|r| ids.contains(&r.frame.id())).count() as u32;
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
        let mut frames = std::mem::replace(&mut self.pending, next);
        let ids = &self.peer_ids;
        let moved = sent::picked_into_sent_order(
            &mut frames,
            |r| ids.contains(&r.frame.id()),
            |r| r.sent,
            self.marker_sent.take(),
        );
        self.reordered += u64::from(moved);
        Release { marker: m, frames, missing }
    }

    /// Releases whose peer frames arrived out of the order the peer stamped
    /// them and were put back into it.
    pub fn reordered(&self) -> u64 {
        self.reordered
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
        // Nothing before the start is a tick's marker (the master expects
        // none yet): the first release must come after this.
        self.marker = None;
        self.marker_sent = None;
        let next = std::mem::take(&mut self.spare);
        std::mem::replace(&mut self.pending, next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::marker::{ack_frame, hello_frame, tick_frame};
    use evsil_dbc::msg::{EscState, McuState, VcuMotorCmd};
    use evsil_dbc::Message;
    use evsil_dbc::Timestamp;

    fn rx(f: CanFrame) -> RxFrame {
        RxFrame::new(Timestamp(0), f)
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

    const S: Session = Session(0x1234);

    fn from(f: CanFrame, port: u16) -> RxFrame {
        let addr = std::net::SocketAddrV4::new(std::net::Ipv4Addr::LOCALHOST, port);
        RxFrame { origin: Origin::udp(addr), ..rx(f) }
    }

    fn stamped(f: CanFrame, sent: u64) -> RxFrame {
        RxFrame { sent: Some(Timestamp(sent)), ..from(f, 4000) }
    }

    #[test]
    fn the_tick_sees_the_peers_frames_in_the_order_stamped() {
        use evsil_dbc::msg::{VcuStatus, VcuStatusAuth};
        let mut g = Gate::new(Role::Master, S);
        g.expect(0);
        // The SecOC PDU overtook the frame it authenticates, the ack came last.
        g.push(stamped(frame(VcuMotorCmd::default()), 10));
        g.push(stamped(frame(VcuStatusAuth::default()), 30));
        g.push(stamped(frame(VcuStatus::default()), 20));
        g.push(stamped(some(ack_frame(S, 0, 3)), 40));
        let ids: Vec<CanId> = some(g.poll()).frames.iter().map(|r| r.frame.id()).collect();
        let want = [VcuMotorCmd::DEF.id, VcuStatus::DEF.id, VcuStatusAuth::DEF.id, defs::SIL_TICK_ACK.id];
        assert_eq!(ids, want);
        assert_eq!(g.reordered(), 1);

        // Without stamps (SocketCAN) the order of arrival stays.
        g.push(rx(frame(VcuStatusAuth::default())));
        g.push(rx(frame(VcuStatus::default())));
        g.push(rx(some(ack_frame(S, 1, 2))));
        let ids: Vec<CanId> = some(g.poll()).frames.iter().map(|r| r.frame.id()).collect();
        assert_eq!(ids, [VcuStatusAuth::DEF.id, VcuStatus::DEF.id, defs::SIL_TICK_ACK.id]);
        assert_eq!(g.reordered(), 1);
    }

    #[test]
    fn a_marker_stamp_belongs_to_its_tick_only() {
        use evsil_dbc::msg::{VcuStatus, VcuStatusAuth};
        let mut g = Gate::new(Role::Master, S);
        g.expect(0);
        // Tick 0 forced out with a frame missing; its marker's stamp must not
        // make tick 1's unstamped frames look stamped, nor a stray marker's
        // stamp replace the real one.
        g.push(stamped(frame(VcuMotorCmd::default()), 10));
        g.push(stamped(some(ack_frame(S, 0, 2)), 40));
        assert_eq!(some(g.force()).missing, 1);
        g.push(stamped(frame(VcuStatusAuth::default()), 130));
        g.push(stamped(frame(VcuStatus::default()), 120));
        g.push(stamped(some(ack_frame(S, 1, 2)), 140));
        g.push(stamped(some(ack_frame(S, 7, 0)), 100));
        assert_eq!(g.stray_markers(), 1);
        let ids: Vec<CanId> = some(g.poll()).frames.iter().map(|r| r.frame.id()).collect();
        assert_eq!(ids[..2], [VcuStatus::DEF.id, VcuStatusAuth::DEF.id]);
        g.push(from(frame(VcuStatusAuth::default()), 4000));
        g.push(stamped(frame(VcuStatus::default()), 220));
        g.push(stamped(some(ack_frame(S, 2, 2)), 240));
        let ids: Vec<CanId> = some(g.poll()).frames.iter().map(|r| r.frame.id()).collect();
        assert_eq!(ids[..2], [VcuStatusAuth::DEF.id, VcuStatus::DEF.id], "one frame unstamped: as it came");
        assert_eq!(g.reordered(), 1);
    }

    #[test]
    fn a_tester_request_keeps_its_place_among_reordered_frames() {
        let mut g = Gate::new(Role::Follower, S).accept_testers(true);
        let request = match CanFrame::new(isotp::REQUEST_ID, &[0x02, 0x3E, 0x00]) {
            Ok(f) => f,
            Err(e) => panic!("{e}"),
        };
        g.push(stamped(frame(EscState::default()), 20));
        g.push(from(request, 5000));
        g.push(stamped(frame(McuState::default()), 10));
        g.push(stamped(some(tick_frame(S, 0, 2, true, false)), 30));
        let ids: Vec<CanId> = some(g.poll()).frames.iter().map(|r| r.frame.id()).collect();
        assert_eq!(ids, [McuState::DEF.id, isotp::REQUEST_ID, EscState::DEF.id, defs::SIL_TICK.id]);
    }

    #[test]
    fn follower_waits_for_marker_and_announced_frames() {
        let mut g = Gate::new(Role::Follower, S);
        // Marker overtakes one of the plant's frames: the tick must not run yet.
        g.push(rx(frame(McuState::default())));
        g.push(rx(some(tick_frame(S, 0, 2, true, false))));
        assert_eq!(g.poll(), None);
        g.push(rx(frame(EscState::default())));
        let r = some(g.poll());
        assert_eq!(r.marker, Marker { index: 0, frames: 2, end: false, session: S });
        assert_eq!(r.frames.len(), 3);
        assert_eq!(r.missing, 0);
        // The next marker must carry index 1; a repeated 0 is stray.
        g.push(rx(some(tick_frame(S, 0, 0, true, false))));
        assert_eq!(g.poll(), None);
        assert_eq!(g.stray_markers(), 1);
        g.push(rx(some(tick_frame(S, 1, 0, true, true))));
        assert!(some(g.poll()).marker.end);
    }

    #[test]
    fn non_peer_frames_pass_through_but_do_not_count() {
        let mut g = Gate::new(Role::Follower, S);
        g.push(rx(frame(VcuMotorCmd::default()))); // not from the plant
        g.push(rx(some(tick_frame(S, 0, 1, true, false))));
        assert_eq!(g.poll(), None);
        let r = some(g.force());
        assert_eq!(r.missing, 1);
        assert_eq!(r.frames.len(), 2);
    }

    #[test]
    fn master_sees_hello_and_acks() {
        let mut g = Gate::new(Role::Master, S);
        g.push(rx(some(hello_frame(S))));
        assert!(g.hello_seen());
        assert_eq!(g.poll(), None);
        let _ = g.take_pending();
        g.expect(0);
        g.push(rx(frame(VcuMotorCmd::default())));
        g.push(rx(some(ack_frame(S, 0, 1))));
        let r = some(g.poll());
        assert_eq!(r.marker.index, 0);
        assert_eq!(r.frames.len(), 2);
    }

    /// The forged frames of issue 19: `701#F0FFFFFF00` (an ack of tick
    /// 0xFFFFFFF0) and `700#F0FFFFFF0001`, and markers of another session.
    #[test]
    fn forged_and_foreign_markers_are_counted_and_never_taken() -> Result<(), evsil_dbc::FrameError> {
        let mut m = Gate::new(Role::Master, S);
        m.push(rx(some(hello_frame(Session(7)))));
        assert!(!m.hello_seen(), "an announcement of another session");
        m.push(rx(some(hello_frame(S))));
        let _ = m.take_pending();
        m.expect(0);
        m.push(rx(CanFrame::new(defs::SIL_TICK_ACK.id, &[0xF0, 0xFF, 0xFF, 0xFF, 0x00])?));
        m.push(rx(some(ack_frame(Session(7), 0, 0))));
        assert_eq!((m.marker(), m.foreign()), (None, 3));
        m.push(rx(some(ack_frame(S, 0, 0))));
        assert_eq!(some(m.poll()).marker.index, 0);

        let mut f = Gate::new(Role::Follower, S);
        f.push(rx(CanFrame::new(defs::SIL_TICK.id, &[0xF0, 0xFF, 0xFF, 0xFF, 0x00, 0x01])?));
        f.push(rx(some(tick_frame(Session(7), 0, 0, true, false))));
        // Right session, wrong first index: stray, not taken.
        f.push(rx(some(tick_frame(S, 0xFFFF_FFF0, 0, true, false))));
        assert_eq!((f.marker(), f.foreign(), f.stray_markers()), (None, 2, 1));
        f.push(rx(some(tick_frame(S, 0, 0, true, false))));
        assert_eq!(some(f.poll()).marker.index, 0);
        Ok(())
    }

    /// A tester's diagnostic requests reach the VCU from a third sender; the
    /// VCU's responses are frames of its tick for the plant's gate.
    #[test]
    fn diagnostic_requests_pass_the_follower_and_responses_count_for_the_master(
    ) -> Result<(), evsil_dbc::FrameError> {
        let (plant, tester) = (40_001, 40_003);
        // By default a tester is a third sender like any other.
        let mut g = Gate::new(Role::Follower, S);
        g.push(from(some(tick_frame(S, 0, 0, true, false)), plant));
        g.push(from(CanFrame::new(isotp::REQUEST_ID, &[0x02, 0x10, 0x03])?, tester));
        assert_eq!((some(g.poll()).frames.len(), g.foreign()), (1, 1));
        let mut g = Gate::new(Role::Follower, S).accept_testers(true);
        let req = CanFrame::new(isotp::REQUEST_ID, &[0x02, 0x10, 0x03])?;
        g.push(from(req, tester)); // before the peer is known
        g.push(from(some(tick_frame(S, 0, 0, true, false)), plant));
        g.push(from(CanFrame::new(isotp::FUNCTIONAL_ID, &[0x02, 0x3E, 0x80])?, tester));
        g.push(from(CanFrame::new(CanId::Standard(0x7E1), &[0x02, 0x10, 0x03])?, tester));
        let r = some(g.poll());
        let ids: Vec<CanId> = r.frames.iter().map(|f| f.frame.id()).collect();
        assert_eq!(ids, [isotp::REQUEST_ID, defs::SIL_TICK.id, isotp::FUNCTIONAL_ID]);
        assert_eq!(g.foreign(), 1, "another ECU's request ID from the tester is foreign");

        let mut m = Gate::new(Role::Master, S).accept_testers(true);
        m.expect(0);
        m.push(rx(some(ack_frame(S, 0, 2))));
        m.push(rx(frame(VcuMotorCmd::default())));
        assert_eq!(m.poll(), None, "the ack announces 2 frames");
        m.push(rx(CanFrame::new(isotp::RESPONSE_ID, &[0x06, 0x50, 0x03, 0x00, 0x32, 0x01, 0xF4])?));
        assert_eq!(some(m.poll()).frames.len(), 3);
        // The master takes no requests from others.
        assert!(!m.tester_frame(&from(req, tester)));
        Ok(())
    }

    /// With sender addresses (UDP), the peer's is fixed by its first marker of
    /// the session; frames of other senders, before and after, are dropped.
    #[test]
    fn frames_of_other_senders_are_dropped_once_the_peer_is_known() {
        let (plant, flooder) = (40_001, 40_002);
        let mut g = Gate::new(Role::Follower, S);
        g.push(from(frame(McuState::default()), plant));
        g.push(from(frame(EscState::default()), flooder)); // before the peer is known
                                                           // The limit of the scheme: a sender that guesses the session and the first
                                                           // index (1 in 2^48 for random junk) before the plant speaks is taken for it.
        g.push(from(some(tick_frame(S, 0, 1, true, false)), flooder));
        let r = some(g.poll());
        assert_eq!(
            (r.frames.len(), g.peer_origin().map(|o| o.to_string())),
            (2, Some("udp 127.0.0.1:40002".into()))
        );
        let mut g = Gate::new(Role::Follower, S);
        g.push(from(frame(McuState::default()), plant));
        g.push(from(frame(EscState::default()), flooder));
        g.push(from(some(tick_frame(S, 0, 1, true, false)), plant));
        let r = some(g.poll());
        assert_eq!(r.frames.len(), 2, "the flooder's frame of before is dropped");
        assert_eq!(g.foreign(), 1);
        g.push(from(frame(McuState::default()), flooder));
        g.push(from(some(tick_frame(S, 1, 0, true, false)), flooder));
        assert_eq!((g.marker(), g.foreign()), (None, 3));
        g.push(from(some(tick_frame(S, 1, 0, true, false)), plant));
        assert_eq!(some(g.poll()).frames.len(), 1);
    }
}
