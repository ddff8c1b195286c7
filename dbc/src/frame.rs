//! Classic CAN frames as every layer of evsil sees them: the transports, the
//! log formats, the codecs and the nodes.

use core::fmt;

/// Largest standard (11-bit) identifier.
pub const STANDARD_ID_MAX: u16 = 0x7FF;
/// Largest extended (29-bit) identifier.
pub const EXTENDED_ID_MAX: u32 = 0x1FFF_FFFF;

/// A CAN identifier: 11-bit standard or 29-bit extended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CanId {
    /// 11-bit identifier.
    Standard(u16),
    /// 29-bit identifier.
    Extended(u32),
}

impl CanId {
    /// A standard ID, or `None` above 0x7FF.
    pub fn standard(id: u16) -> Option<Self> {
        (id <= STANDARD_ID_MAX).then_some(Self::Standard(id))
    }

    /// An extended ID, or `None` above 0x1FFFFFFF.
    pub fn extended(id: u32) -> Option<Self> {
        (id <= EXTENDED_ID_MAX).then_some(Self::Extended(id))
    }

    /// For generated tables: the DBC generator has already checked the range.
    pub const fn standard_const(id: u16) -> Self {
        Self::Standard(id & STANDARD_ID_MAX)
    }

    /// For generated tables: the DBC generator has already checked the range.
    pub const fn extended_const(id: u32) -> Self {
        Self::Extended(id & EXTENDED_ID_MAX)
    }

    /// The identifier's numeric value (without any flag bits).
    #[inline]
    pub const fn raw(self) -> u32 {
        match self {
            Self::Standard(id) => id as u32,
            Self::Extended(id) => id,
        }
    }

    /// True for 29-bit identifiers.
    #[inline]
    pub const fn is_extended(self) -> bool {
        matches!(self, Self::Extended(_))
    }

    /// The 16-bit E2E data ID: the CAN ID, truncated to 16 bits.
    #[inline]
    pub const fn data_id(self) -> u16 {
        (self.raw() & 0xFFFF) as u16
    }
}

impl fmt::Display for CanId {
    /// candump style: 3 hex digits for standard IDs, 8 for extended ones.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Standard(id) => write!(f, "{id:03X}"),
            Self::Extended(id) => write!(f, "{id:08X}"),
        }
    }
}

/// What a frame is: data, a remote request, or an error frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum FrameKind {
    /// A data frame.
    #[default]
    Data,
    /// A remote transmission request; `len` is the requested DLC, no data.
    Remote,
    /// An error frame as SocketCAN reports it: the ID carries the error class
    /// (without `CAN_ERR_FLAG`) and the 8 data bytes the details.
    Error,
}

/// One classic CAN frame (0..=8 data bytes).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: CanId,
    kind: FrameKind,
    len: u8,
    data: [u8; 8],
}

/// Why a frame could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// More than 8 data bytes.
    #[error("a classic CAN frame carries at most 8 data bytes, not {0}")]
    TooLong(usize),
    /// Identifier beyond its range.
    #[error("CAN ID 0x{0:X} is out of range (standard IDs go to 0x7FF, extended ones to 0x1FFFFFFF)")]
    BadId(u32),
}

impl CanFrame {
    /// A data frame; fails above 8 bytes.
    #[inline]
    pub fn new(id: CanId, data: &[u8]) -> Result<Self, FrameError> {
        if data.len() > 8 {
            return Err(FrameError::TooLong(data.len()));
        }
        // Most frames are 8 bytes: one 8-byte move, not a memcpy call of a variable length.
        let buf = match <[u8; 8]>::try_from(data) {
            Ok(all) => all,
            Err(_) => {
                let mut buf = [0u8; 8];
                for (d, s) in buf.iter_mut().zip(data) {
                    *d = *s;
                }
                buf
            }
        };
        Ok(Self { id, kind: FrameKind::Data, len: data.len() as u8, data: buf })
    }

    /// A remote request for `len` bytes (clamped to 8).
    pub fn remote(id: CanId, len: u8) -> Self {
        Self { id, kind: FrameKind::Remote, len: len.min(8), data: [0; 8] }
    }

    /// An error frame: `class` is the error class bits (SocketCAN `CAN_ERR_*`),
    /// `data` its 8 detail bytes.
    pub fn error(class: u32, data: [u8; 8]) -> Self {
        Self { id: CanId::Extended(class & EXTENDED_ID_MAX), kind: FrameKind::Error, len: 8, data }
    }

    /// The identifier.
    #[inline]
    pub fn id(&self) -> CanId {
        self.id
    }

    /// Data, remote or error.
    #[inline]
    pub fn kind(&self) -> FrameKind {
        self.kind
    }

    /// True for a data frame.
    #[inline]
    pub fn is_data(&self) -> bool {
        self.kind == FrameKind::Data
    }

    /// The data length code (the payload length for data frames).
    #[inline]
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// True when the frame carries no data bytes.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The payload (empty for remote frames).
    #[inline]
    pub fn data(&self) -> &[u8] {
        match self.kind {
            FrameKind::Remote => &[],
            _ => &self.data[..usize::from(self.len)],
        }
    }

    /// Mutable payload, for the E2E layer.
    #[inline]
    pub fn data_mut(&mut self) -> &mut [u8] {
        let n = usize::from(self.len);
        &mut self.data[..n]
    }
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "CanFrame({self})")
    }
}

impl fmt::Display for CanFrame {
    /// The `ID#DATA` form of can-utils (`123#DEADBEEF`, `123#R`, error frames
    /// with the `CAN_ERR_FLAG` bit in the ID).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.kind {
            FrameKind::Data => {
                write!(f, "{}#", self.id)?;
                for b in self.data() {
                    write!(f, "{b:02X}")?;
                }
                Ok(())
            }
            FrameKind::Remote => {
                write!(f, "{}#R", self.id)?;
                if self.len > 0 {
                    write!(f, "{}", self.len)?;
                }
                Ok(())
            }
            FrameKind::Error => {
                write!(f, "{:08X}#", self.id.raw() | 0x2000_0000)?;
                for b in self.data() {
                    write!(f, "{b:02X}")?;
                }
                Ok(())
            }
        }
    }
}

/// Wall-clock time of a frame: nanoseconds since the UNIX epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Timestamp(pub u64);

impl Timestamp {
    /// From seconds since the epoch (as python-can keeps them).
    pub fn from_secs_f64(secs: f64) -> Self {
        if secs.is_finite() && secs > 0.0 {
            Self((secs * 1e9).round() as u64)
        } else {
            Self(0)
        }
    }

    /// Seconds since the epoch.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 / 1e9
    }

    /// Whole seconds and microseconds, as candump prints them: truncated, like
    /// the kernel's nanosecond-to-`timeval` conversion, so a log written here
    /// and `candump -L` of the same bus agree to the microsecond.
    pub fn secs_micros(self) -> (u64, u32) {
        let micros = self.0 / 1000;
        (micros / 1_000_000, (micros % 1_000_000) as u32)
    }

    /// The time `ns` nanoseconds later.
    pub fn add_nanos(self, ns: u64) -> Self {
        Self(self.0.saturating_add(ns))
    }

    /// The current wall-clock time (for shells and recorders, never for cores).
    pub fn now() -> Self {
        match std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH) {
            Ok(d) => Self(d.as_nanos() as u64),
            Err(_) => Self(0),
        }
    }
}

/// Who sent a received frame, where the transport can tell: the sending
/// socket's address on the UDP bus (IPv4 address and port), a handle number
/// on the in-memory bus. CAN itself has no sender address, so SocketCAN
/// frames are [`Origin::UNKNOWN`]. Used to accept the lockstep protocol's
/// frames only from the run's own participants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Origin(u64);

impl Origin {
    /// The transport does not say.
    pub const UNKNOWN: Origin = Origin(0);

    /// A UDP sender.
    pub fn udp(addr: std::net::SocketAddrV4) -> Self {
        Self((1 << 48) | (u64::from(u32::from(*addr.ip())) << 16) | u64::from(addr.port()))
    }

    /// Handle `n` of an in-memory bus.
    pub fn handle(n: u32) -> Self {
        Self((2 << 48) | u64::from(n))
    }

    /// True when the transport said who sent the frame.
    pub fn is_known(self) -> bool {
        self != Self::UNKNOWN
    }
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 >> 48 {
            1 => {
                let ip = std::net::Ipv4Addr::from(((self.0 >> 16) & 0xFFFF_FFFF) as u32);
                write!(f, "udp {ip}:{}", self.0 & 0xFFFF)
            }
            2 => write!(f, "mem handle {}", self.0 & 0xFFFF_FFFF),
            _ => f.write_str("unknown"),
        }
    }
}

/// A received frame with its receive time and, where the transport gives
/// one, its sender.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RxFrame {
    /// When the frame was received (kernel timestamp where the transport has one).
    pub timestamp: Timestamp,
    /// The frame.
    pub frame: CanFrame,
    /// Who sent it ([`Origin::UNKNOWN`] where the transport cannot tell).
    pub origin: Origin,
    /// The time its sender stamped on it, where the transport carries one
    /// (UDP: python-can's `timestamp`; evsil stamps each frame a socket sends
    /// later than the one before, so the stamps tell the order sent even when
    /// the kernel delivers out of order). Untrusted: a peer may stamp anything.
    pub sent: Option<Timestamp>,
}

impl RxFrame {
    /// A frame from an unknown sender.
    #[inline]
    pub fn new(timestamp: Timestamp, frame: CanFrame) -> Self {
        Self { timestamp, frame, origin: Origin::UNKNOWN, sent: None }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_matches_can_utils() -> Result<(), FrameError> {
        let f = CanFrame::new(CanId::Standard(0x44), &[0x2A, 0x36, 0x6C, 0x2B, 0xBA])?;
        assert_eq!(f.to_string(), "044#2A366C2BBA");
        let f = CanFrame::new(CanId::Extended(0x1234), &[])?;
        assert_eq!(f.to_string(), "00001234#");
        assert_eq!(CanFrame::remote(CanId::Standard(0x123), 0).to_string(), "123#R");
        assert_eq!(CanFrame::remote(CanId::Standard(0x123), 3).to_string(), "123#R3");
        let e = CanFrame::error(0x4, [0, 4, 0, 0, 0, 0, 0, 0]);
        assert_eq!(e.to_string(), "20000004#0004000000000000");
        Ok(())
    }

    #[test]
    fn rejects_long_payloads_and_bad_ids() {
        assert_eq!(CanFrame::new(CanId::Standard(1), &[0; 9]), Err(FrameError::TooLong(9)));
        assert_eq!(CanId::standard(0x800), None);
        assert_eq!(CanId::extended(0x2000_0000), None);
    }

    #[test]
    fn candump_time_truncates_to_micros_like_the_kernel() {
        assert_eq!(Timestamp(1_436_509_052_249_713_400).secs_micros(), (1_436_509_052, 249_713));
        assert_eq!(Timestamp(1_436_509_052_249_713_999).secs_micros(), (1_436_509_052, 249_713));
        assert_eq!(Timestamp(999_999_600).secs_micros(), (0, 999_999));
    }
}
