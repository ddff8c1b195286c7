//! The protocol's frames: the master's `SIL_Tick`, the follower's
//! `SIL_TickAck` (and its start-up announcement, [`HELLO`]), the recorder's
//! `SIL_RecorderAck`; how they are encoded, and the one classifier every
//! observer uses ([`classify`]).

use evsil_dbc::msg::{defs, SilRecorderAck, SilTick, SilTickAck};
use evsil_dbc::{CanFrame, Message};
use std::time::Duration;

/// `AckIndex` of the follower's announcement before the first tick.
pub const HELLO: u32 = u32::MAX;
/// How often the follower repeats its announcement.
pub const HELLO_PERIOD: Duration = Duration::from_millis(50);

/// A tick marker as received.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Marker {
    /// Tick index the marker closes.
    pub index: u32,
    /// Frames the peer sent in that tick before the marker.
    pub frames: u32,
    /// The master's last tick (follower side only).
    pub end: bool,
}

/// A protocol frame, decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProtocolFrame {
    /// The master closed its part of a tick (`SIL_Tick`).
    Tick(Marker),
    /// The follower closed its part of a tick (`SIL_TickAck`).
    Ack(Marker),
    /// The follower's start-up announcement (`SIL_TickAck` with [`HELLO`]).
    Hello,
    /// The recorder has logged every tick up to this one (`SIL_RecorderAck`).
    RecorderAck(u32),
}

impl ProtocolFrame {
    /// True for the frames whose number depends on start-up and recorder
    /// timing (announcements and recorder acks), not on the scenario.
    pub fn is_timing_dependent(self) -> bool {
        matches!(self, Self::Hello | Self::RecorderAck(_))
    }
}

/// What a frame is to the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Class {
    /// Not on a protocol ID.
    NotProtocol,
    /// A protocol frame.
    Protocol(ProtocolFrame),
    /// On a protocol ID, but not one of the run's (does not decode).
    Foreign,
}

/// Classifies a frame: the one place that decodes the protocol's frames.
pub fn classify(f: &CanFrame) -> Class {
    if !f.is_data() {
        return if is_protocol_id(f) { Class::Foreign } else { Class::NotProtocol };
    }
    let id = f.id();
    if id == defs::SIL_TICK.id {
        decode_tick(f).map_or(Class::Foreign, |m| Class::Protocol(ProtocolFrame::Tick(m)))
    } else if id == defs::SIL_TICK_ACK.id {
        match SilTickAck::decode(f) {
            Ok(a) if a.ack_index == HELLO => Class::Protocol(ProtocolFrame::Hello),
            Ok(a) => Class::Protocol(ProtocolFrame::Ack(Marker {
                index: a.ack_index,
                frames: u32::from(a.ack_frames),
                end: false,
            })),
            Err(_) => Class::Foreign,
        }
    } else if id == defs::SIL_RECORDER_ACK.id {
        SilRecorderAck::decode(f)
            .map_or(Class::Foreign, |a| Class::Protocol(ProtocolFrame::RecorderAck(a.recorder_index)))
    } else {
        Class::NotProtocol
    }
}

/// True for the IDs of the protocol's frames.
pub fn is_protocol_id(f: &CanFrame) -> bool {
    let id = f.id();
    id == defs::SIL_TICK.id || id == defs::SIL_TICK_ACK.id || id == defs::SIL_RECORDER_ACK.id
}

/// The master's marker, if `f` is one.
pub fn decode_tick(f: &CanFrame) -> Option<Marker> {
    (f.id() == defs::SIL_TICK.id && f.is_data()).then(|| SilTick::decode(f).ok()).flatten().map(|t| Marker {
        index: t.tick_index,
        frames: u32::from(t.tick_frames),
        end: t.tick_end,
    })
}

/// The follower's marker (or announcement, index [`HELLO`]), if `f` is one.
pub fn decode_ack(f: &CanFrame) -> Option<Marker> {
    (f.id() == defs::SIL_TICK_ACK.id && f.is_data())
        .then(|| SilTickAck::decode(f).ok())
        .flatten()
        .map(|a| Marker { index: a.ack_index, frames: u32::from(a.ack_frames), end: false })
}

/// True for the follower's announcement (`SIL_TickAck` with index [`HELLO`]).
pub fn is_hello(f: &CanFrame) -> bool {
    matches!(classify(f), Class::Protocol(ProtocolFrame::Hello))
}

/// Encodes the master's marker.
pub fn tick_frame(index: u32, frames: usize, lockstep: bool, end: bool) -> Option<CanFrame> {
    SilTick { tick_index: index, tick_frames: frames.min(255) as u8, tick_lockstep: lockstep, tick_end: end }
        .encode()
        .ok()
}

/// Encodes the follower's marker.
pub fn ack_frame(index: u32, frames: usize) -> Option<CanFrame> {
    SilTickAck { ack_index: index, ack_frames: frames.min(255) as u8 }.encode().ok()
}

/// Encodes the follower's announcement.
pub fn hello_frame() -> Option<CanFrame> {
    ack_frame(HELLO, 0)
}

/// Encodes the recorder's acknowledgement of every tick up to `index`.
pub fn recorder_ack_frame(index: u32) -> Option<CanFrame> {
    SilRecorderAck { recorder_index: index }.encode().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_protocol_frame_classifies_as_what_it_encodes() {
        let t = tick_frame(7, 3, true, true);
        assert_eq!(
            t.map(|f| classify(&f)),
            Some(Class::Protocol(ProtocolFrame::Tick(Marker { index: 7, frames: 3, end: true })))
        );
        let a = ack_frame(7, 2);
        assert_eq!(
            a.map(|f| classify(&f)),
            Some(Class::Protocol(ProtocolFrame::Ack(Marker { index: 7, frames: 2, end: false })))
        );
        assert_eq!(hello_frame().map(|f| classify(&f)), Some(Class::Protocol(ProtocolFrame::Hello)));
        assert_eq!(
            recorder_ack_frame(9).map(|f| classify(&f)),
            Some(Class::Protocol(ProtocolFrame::RecorderAck(9)))
        );
        // Too short for its DLC: foreign, never a marker.
        let short = CanFrame::new(defs::SIL_TICK.id, &[0, 0]).ok();
        assert_eq!(short.map(|f| classify(&f)), Some(Class::Foreign));
    }
}
