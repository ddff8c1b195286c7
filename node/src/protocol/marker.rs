//! The protocol's frames: the master's `SIL_Tick`, the follower's
//! `SIL_TickAck` (and its start-up announcement, [`HELLO`]), the recorder's
//! `SIL_RecorderAck`; how they are encoded, and the one classifier every
//! observer uses ([`classify`]).
//!
//! Every protocol frame carries the run's [`Session`]: a frame of another
//! session (a second bench on the same bus, a forged or random frame) is not
//! the run's and is counted as foreign by whoever receives it.

use evsil_dbc::msg::{defs, SilRecorderAck, SilTick, SilTickAck};
use evsil_dbc::{CanFrame, Message};
use std::time::Duration;

/// `AckIndex` of the follower's announcement before the first tick.
pub const HELLO: u32 = u32::MAX;
/// How often the follower repeats its announcement.
pub const HELLO_PERIOD: Duration = Duration::from_millis(50);

/// A run's session identifier, carried by every protocol frame.
///
/// `evsil run` derives it from the resolved scenario ([`Session::of_scenario`]),
/// so a lockstep run stays a pure function of its scenario (identical logs),
/// and passes it to both nodes (`--session`); nodes started by hand default
/// to [`Session::DEFAULT`] and agree without being told.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, PartialOrd, Ord)]
pub struct Session(pub u16);

impl Session {
    /// The session of nodes started without `--session`.
    pub const DEFAULT: Session = Session(0);

    /// The session of a run of this (resolved) scenario text: FNV-1a folded
    /// to 16 bits, never [`Session::DEFAULT`] (so a hand-started node of
    /// another run is not taken for this run's).
    pub fn of_scenario(text: &str) -> Self {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in text.bytes() {
            h = (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
        let folded = (h ^ (h >> 16) ^ (h >> 32) ^ (h >> 48)) as u16;
        Self(folded.max(1))
    }
}

impl std::fmt::Display for Session {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:04x}", self.0)
    }
}

impl std::str::FromStr for Session {
    type Err = String;
    /// Hex, as displayed (`1a2b`, or with `0x`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().trim_start_matches("0x");
        u16::from_str_radix(t, 16)
            .map(Session)
            .map_err(|_| format!("session '{s}': expected 1 to 4 hex digits"))
    }
}

/// A tick marker as received.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Marker {
    /// Tick index the marker closes.
    pub index: u32,
    /// Frames the peer sent in that tick before the marker.
    pub frames: u32,
    /// The master's last tick (follower side only).
    pub end: bool,
    /// The session of the run that sent it.
    pub session: Session,
}

/// A protocol frame, decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProtocolFrame {
    /// The master closed its part of a tick (`SIL_Tick`).
    Tick(Marker),
    /// The follower closed its part of a tick (`SIL_TickAck`).
    Ack(Marker),
    /// The follower's start-up announcement (`SIL_TickAck` with [`HELLO`]).
    Hello(Session),
    /// The recorder has logged every tick up to this one (`SIL_RecorderAck`).
    RecorderAck(u32, Session),
}

impl ProtocolFrame {
    /// True for the frames whose number depends on start-up and recorder
    /// timing (announcements and recorder acks), not on the scenario.
    pub fn is_timing_dependent(self) -> bool {
        matches!(self, Self::Hello(_) | Self::RecorderAck(..))
    }

    /// The session it carries.
    pub fn session(self) -> Session {
        match self {
            Self::Tick(m) | Self::Ack(m) => m.session,
            Self::Hello(s) | Self::RecorderAck(_, s) => s,
        }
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
            Ok(a) if a.ack_index == HELLO => Class::Protocol(ProtocolFrame::Hello(Session(a.ack_session))),
            Ok(a) => Class::Protocol(ProtocolFrame::Ack(Marker {
                index: a.ack_index,
                frames: u32::from(a.ack_frames),
                end: false,
                session: Session(a.ack_session),
            })),
            Err(_) => Class::Foreign,
        }
    } else if id == defs::SIL_RECORDER_ACK.id {
        SilRecorderAck::decode(f).map_or(Class::Foreign, |a| {
            Class::Protocol(ProtocolFrame::RecorderAck(a.recorder_index, Session(a.recorder_session)))
        })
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
        session: Session(t.tick_session),
    })
}

/// The follower's marker (or announcement, index [`HELLO`]), if `f` is one.
pub fn decode_ack(f: &CanFrame) -> Option<Marker> {
    (f.id() == defs::SIL_TICK_ACK.id && f.is_data()).then(|| SilTickAck::decode(f).ok()).flatten().map(|a| {
        Marker {
            index: a.ack_index,
            frames: u32::from(a.ack_frames),
            end: false,
            session: Session(a.ack_session),
        }
    })
}

/// True for the follower's announcement (`SIL_TickAck` with index [`HELLO`]).
pub fn is_hello(f: &CanFrame) -> bool {
    matches!(classify(f), Class::Protocol(ProtocolFrame::Hello(_)))
}

/// Encodes the master's marker.
pub fn tick_frame(
    session: Session,
    index: u32,
    frames: usize,
    lockstep: bool,
    end: bool,
) -> Option<CanFrame> {
    SilTick {
        tick_index: index,
        tick_frames: frames.min(255) as u8,
        tick_lockstep: lockstep,
        tick_end: end,
        tick_session: session.0,
    }
    .encode()
    .ok()
}

/// Encodes the follower's marker.
pub fn ack_frame(session: Session, index: u32, frames: usize) -> Option<CanFrame> {
    SilTickAck { ack_index: index, ack_frames: frames.min(255) as u8, ack_session: session.0 }.encode().ok()
}

/// Encodes the follower's announcement.
pub fn hello_frame(session: Session) -> Option<CanFrame> {
    ack_frame(session, HELLO, 0)
}

/// Encodes the recorder's acknowledgement of every tick up to `index`.
pub fn recorder_ack_frame(session: Session, index: u32) -> Option<CanFrame> {
    SilRecorderAck { recorder_index: index, recorder_session: session.0 }.encode().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: Session = Session(0x5e55);

    #[test]
    fn every_protocol_frame_classifies_as_what_it_encodes() {
        let t = tick_frame(S, 7, 3, true, true);
        assert_eq!(
            t.map(|f| classify(&f)),
            Some(Class::Protocol(ProtocolFrame::Tick(Marker { index: 7, frames: 3, end: true, session: S })))
        );
        let a = ack_frame(S, 7, 2);
        assert_eq!(
            a.map(|f| classify(&f)),
            Some(Class::Protocol(ProtocolFrame::Ack(Marker { index: 7, frames: 2, end: false, session: S })))
        );
        assert_eq!(hello_frame(S).map(|f| classify(&f)), Some(Class::Protocol(ProtocolFrame::Hello(S))));
        assert_eq!(
            recorder_ack_frame(S, 9).map(|f| classify(&f)),
            Some(Class::Protocol(ProtocolFrame::RecorderAck(9, S)))
        );
        // Too short for its DLC: foreign, never a marker.
        let short = CanFrame::new(defs::SIL_TICK.id, &[0, 0]).ok();
        assert_eq!(short.map(|f| classify(&f)), Some(Class::Foreign));
    }

    #[test]
    fn the_session_of_a_scenario_is_stable_and_never_the_default() {
        let a = Session::of_scenario("duration = 30.0\n");
        assert_eq!(a, Session::of_scenario("duration = 30.0\n"));
        assert_ne!(a, Session::of_scenario("duration = 31.0\n"));
        assert_ne!(Session::of_scenario(""), Session::DEFAULT);
        assert_eq!(a.to_string().parse::<Session>(), Ok(a));
        assert!("xyz".parse::<Session>().is_err());
    }
}
