//! The order a lockstep log is written in: tick by tick, the plant's frames
//! of tick k (up to its `SIL_Tick` k), then the VCU's answer (up to its
//! `SIL_TickAck` k), whatever order the recorder's socket got them in.
//!
//! Why: a frame is delivered to each socket of the bus in turn, on the
//! sending CPU. A node woken by an early delivery can answer from the other
//! CPU before the recorder's socket got the question, so the recorder may
//! receive the VCU's answer to tick k before the plant's marker of tick k (or
//! the plant's tick k+1 before the VCU's ack of tick k). Each sender's own
//! frames always arrive in the order sent, and the protocol's markers close
//! each sender's part of a tick, so the two streams can be merged back into
//! the one order the protocol defines. A lockstep log is then the same, frame
//! for frame, on every run of the scenario (about one run in ten differed
//! before, measured with tests/python/test_run_e2e.py), and on UDP as on vcan.
//!
//! A marker that never reaches the recorder is noticed when its side's next
//! one comes (its tick index is past the one expected): that tick's part is
//! then taken as empty, the frames stay with the next part, nothing is lost,
//! and [`LockstepOrder::lost_markers`] counts it. Frames of other senders
//! (testers, unknown IDs, the VCU's start-up announcement) are not part of a
//! tick and are written as they come.

use super::marker::{classify, Class, ProtocolFrame, Session};
use super::Side;
use evsil_dbc::{Origin, RxFrame};
use std::collections::VecDeque;

/// The channel name a lockstep log gives the frames of senders outside the
/// run (a flooder, a second bench, forged protocol frames): they are logged
/// where they arrived, never lost, and left out of the analysis and replay.
pub const FOREIGN_CHANNEL: &str = "foreign";

/// Whose part of a tick a frame is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// Sent by the plant (MCU, BMS, ESC, `SIL_Tick`).
    Plant,
    /// Sent by the VCU (its frames, `SIL_TickAck`).
    Vcu,
    /// Not part of a tick but the run's (the VCU's announcement, testers,
    /// unknown IDs where the transport cannot name senders): written at once.
    Other,
    /// Not the run's: another session's protocol frame, a protocol frame that
    /// does not decode, or (where the transport names senders) a frame from
    /// an address that is neither the plant's nor the VCU's. Written at once,
    /// on [`FOREIGN_CHANNEL`].
    Foreign,
}

/// Tells, for an observer of the bus (the recorder), which part of the run
/// each received frame is: the protocol's markers of the run's session fix
/// the plant's and the VCU's sender addresses (where the transport gives
/// them), and frames are then judged by sender as well as by ID.
#[derive(Debug, Clone)]
pub struct Observer {
    session: Session,
    plant: Option<Origin>,
    vcu: Option<Origin>,
    /// A sender address fixed by the last frame, for [`LockstepOrder::expel`].
    fixed: Option<(Part, Origin)>,
    /// Frames judged foreign.
    pub foreign: u64,
}

impl Observer {
    /// An observer of the run `session`.
    pub fn new(session: Session) -> Self {
        Self { session, plant: None, vcu: None, fixed: None, foreign: 0 }
    }

    /// The part `rx` is, and the tick index its marker closes, if it is one.
    pub fn attribute(&mut self, rx: &RxFrame) -> (Part, Option<u32>) {
        let (part, marker) = self.judge(rx);
        if part == Part::Foreign {
            self.foreign += 1;
        }
        (part, marker)
    }

    /// The sender address the last [`Observer::attribute`] fixed, once: the
    /// frames of that part queued before it from other senders are foreign.
    pub fn take_fixed(&mut self) -> Option<(Part, Origin)> {
        self.fixed.take()
    }

    fn judge(&mut self, rx: &RxFrame) -> (Part, Option<u32>) {
        let o = rx.origin;
        match classify(&rx.frame) {
            Class::Foreign => (Part::Foreign, None),
            Class::Protocol(p) if p.session() != self.session => (Part::Foreign, None),
            Class::Protocol(ProtocolFrame::Tick(m)) => match self.sender(Side::Plant, o) {
                true => (Part::Plant, Some(m.index)),
                false => (Part::Foreign, None),
            },
            Class::Protocol(ProtocolFrame::Ack(m)) => match self.sender(Side::Vcu, o) {
                true => (Part::Vcu, Some(m.index)),
                false => (Part::Foreign, None),
            },
            Class::Protocol(ProtocolFrame::Hello(_)) => match self.sender(Side::Vcu, o) {
                true => (Part::Other, None),
                false => (Part::Foreign, None),
            },
            // The recorder's own acks are logged where it sends them; one received is another's.
            Class::Protocol(ProtocolFrame::RecorderAck(..)) => (Part::Foreign, None),
            Class::NotProtocol => {
                let known = |x: Option<Origin>| o.is_known() && x.is_some_and(|x| x == o);
                match Side::of_id(rx.frame.id()) {
                    Some(side) if self.may_be(side, o) => (part_of(side), None),
                    Some(_) => (Part::Foreign, None),
                    // Another ID: the run's only if a participant sent it.
                    None if !o.is_known() || known(self.plant) || known(self.vcu) => (Part::Other, None),
                    None => (Part::Foreign, None),
                }
            }
        }
    }

    /// True if a marker of `side` from `o` is the side's (fixing its address
    /// the first time).
    fn sender(&mut self, side: Side, o: Origin) -> bool {
        if !o.is_known() {
            return true;
        }
        let (mine, other) = match side {
            Side::Plant => (&mut self.plant, self.vcu),
            Side::Vcu => (&mut self.vcu, self.plant),
        };
        match *mine {
            Some(m) => m == o,
            None if other == Some(o) => false,
            None => {
                *mine = Some(o);
                self.fixed = Some((part_of(side), o));
                true
            }
        }
    }

    /// True if a data frame of `side` from `o` may be the side's: its address
    /// is not known yet, or it is `o`.
    fn may_be(&self, side: Side, o: Origin) -> bool {
        let (mine, other) = match side {
            Side::Plant => (self.plant, self.vcu),
            Side::Vcu => (self.vcu, self.plant),
        };
        !o.is_known() || mine.map_or(other != Some(o), |m| m == o)
    }
}

fn part_of(side: Side) -> Part {
    match side {
        Side::Plant => Part::Plant,
        Side::Vcu => Part::Vcu,
    }
}

/// Merges the plant's and the VCU's frames into tick order.
#[derive(Debug)]
pub struct LockstepOrder<T> {
    plant: VecDeque<(T, Option<u32>)>,
    vcu: VecDeque<(T, Option<u32>)>,
    /// Markers in each queue.
    plant_markers: usize,
    vcu_markers: usize,
    /// Whose part is written next, and of which tick.
    turn: Part,
    tick: u32,
    /// Markers given up for lost (see the module documentation).
    pub lost_markers: u64,
}

impl<T> Default for LockstepOrder<T> {
    fn default() -> Self {
        Self {
            plant: VecDeque::new(),
            vcu: VecDeque::new(),
            plant_markers: 0,
            vcu_markers: 0,
            turn: Part::Plant,
            tick: 0,
            lost_markers: 0,
        }
    }
}

impl<T> LockstepOrder<T> {
    /// Takes one received frame (`marker`: the tick index it closes its
    /// sender's part of) and appends to `out` whatever can now be written.
    pub fn push(&mut self, item: T, part: Part, marker: Option<u32>, out: &mut Vec<T>) {
        let n = usize::from(marker.is_some());
        match part {
            Part::Other | Part::Foreign => {
                out.push(item);
                return;
            }
            Part::Plant => {
                self.plant.push_back((item, marker));
                self.plant_markers += n;
            }
            Part::Vcu => {
                self.vcu.push_back((item, marker));
                self.vcu_markers += n;
            }
        }
        self.pump(out);
    }

    /// Moves the held frames of `part` for which `foreign` says so (it may
    /// mark them) out to `out` at once: what another sender put into a part
    /// before the part's sender was known.
    pub fn expel(&mut self, part: Part, mut foreign: impl FnMut(&mut T) -> bool, out: &mut Vec<T>) {
        let queue = match part {
            Part::Plant => &mut self.plant,
            Part::Vcu => &mut self.vcu,
            Part::Other | Part::Foreign => return,
        };
        let mut kept = VecDeque::with_capacity(queue.len());
        for (mut item, marker) in queue.drain(..) {
            if marker.is_none() && foreign(&mut item) {
                out.push(item);
            } else {
                kept.push_back((item, marker));
            }
        }
        *queue = kept;
    }

    /// Appends everything still held (the end of the run), in tick order as
    /// far as the markers go.
    pub fn finish(&mut self, out: &mut Vec<T>) {
        self.pump(out);
        let (first, second) = match self.turn {
            Part::Vcu => (&mut self.vcu, &mut self.plant),
            _ => (&mut self.plant, &mut self.vcu),
        };
        out.extend(first.drain(..).map(|(t, _)| t));
        out.extend(second.drain(..).map(|(t, _)| t));
        self.plant_markers = 0;
        self.vcu_markers = 0;
    }

    fn pump(&mut self, out: &mut Vec<T>) {
        loop {
            let (queue, markers) = match self.turn {
                Part::Vcu => (&mut self.vcu, &mut self.vcu_markers),
                _ => (&mut self.plant, &mut self.plant_markers),
            };
            if *markers == 0 {
                return;
            }
            let first = queue.iter().find_map(|(_, m)| *m).unwrap_or(self.tick);
            if first > self.tick {
                // This side's marker of `tick` never came: its part of `tick` is empty.
                self.lost_markers += 1;
            } else {
                while let Some((item, marker)) = queue.pop_front() {
                    out.push(item);
                    if marker.is_some() {
                        break;
                    }
                }
                *markers -= 1;
            }
            self.turn = match self.turn {
                Part::Vcu => {
                    self.tick = self.tick.wrapping_add(1);
                    Part::Plant
                }
                _ => Part::Vcu,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Part::{Other, Plant, Vcu};

    /// Feeds `(name, part, marker)` and returns the written names.
    fn run(input: &[(&'static str, Part, Option<u32>)]) -> (Vec<&'static str>, u64) {
        let mut o = LockstepOrder::default();
        let mut out = Vec::new();
        for &(name, part, marker) in input {
            o.push(name, part, marker, &mut out);
        }
        o.finish(&mut out);
        (out, o.lost_markers)
    }

    #[test]
    fn in_order_input_is_written_as_it_came() {
        let input = [
            ("hello", Other, None),
            ("p0", Plant, None),
            ("tick0", Plant, Some(0)),
            ("v0", Vcu, None),
            ("ack0", Vcu, Some(0)),
            ("p1", Plant, None),
            ("tick1", Plant, Some(1)),
        ];
        let (out, lost) = run(&input);
        assert_eq!(out, input.iter().map(|x| x.0).collect::<Vec<_>>());
        assert_eq!(lost, 0);
    }

    #[test]
    fn an_answer_received_before_its_question_is_written_after_it() {
        let (out, lost) = run(&[
            ("p0", Plant, None),
            ("v0", Vcu, None),
            ("ack0", Vcu, Some(0)),
            ("tick0", Plant, Some(0)),
            // And the plant's next tick before the VCU's ack.
            ("v1", Vcu, None),
            ("p1", Plant, None),
            ("tick1", Plant, Some(1)),
            ("ack1", Vcu, Some(1)),
        ]);
        assert_eq!(out, ["p0", "tick0", "v0", "ack0", "p1", "tick1", "v1", "ack1"]);
        assert_eq!(lost, 0);
    }

    #[test]
    fn other_senders_are_not_held() {
        let mut o = LockstepOrder::default();
        let mut out = Vec::new();
        o.push("v0", Vcu, None, &mut out);
        o.push("tester", Other, None, &mut out);
        assert_eq!(out, ["tester"]);
        o.finish(&mut out);
        assert_eq!(out, ["tester", "v0"]);
    }

    #[test]
    fn a_lost_marker_loses_no_frame_and_order_comes_back_at_the_next_tick() {
        let (out, lost) = run(&[
            ("p0", Plant, None),
            ("tick0", Plant, Some(0)),
            ("v0", Vcu, None), // its ack0 never reaches the recorder
            ("p1", Plant, None),
            ("tick1", Plant, Some(1)),
            ("v1", Vcu, None),
            ("ack1", Vcu, Some(1)),
            ("p2", Plant, None),
            ("tick2", Plant, Some(2)),
            ("v2", Vcu, None),
            ("ack2", Vcu, Some(2)),
        ]);
        assert_eq!(lost, 1);
        assert_eq!(out, ["p0", "tick0", "p1", "tick1", "v0", "v1", "ack1", "p2", "tick2", "v2", "ack2"]);
    }

    #[test]
    fn whatever_is_held_at_the_end_is_written() {
        let (out, _) =
            run(&[("p0", Plant, None), ("tick0", Plant, Some(0)), ("v0", Vcu, None), ("p1", Plant, None)]);
        assert_eq!(out, ["p0", "tick0", "v0", "p1"]);
    }
}
