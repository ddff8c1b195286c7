//! The ISO-TP frame codec: the protocol control information (PCI) of
//! classic CAN frames with 11-bit normal addressing.
//!
//! | PCI (first bytes) | frame | payload |
//! |---|---|---|
//! | `0L` | single frame, L = 1..=7 bytes | bytes 1..=L |
//! | `1L LL` | first frame, 12-bit length 8..=4095 | bytes 2..8 (6) |
//! | `10 00 LL LL LL LL` | first frame, 32-bit length (escape) | bytes 6..8 (2) |
//! | `2N` | consecutive frame, N = sequence number mod 16 | bytes 1.. (up to 7) |
//! | `3S BS ST` | flow control: status, block size, STmin | none |
//!
//! [`Repr::parse`] reads a frame's bytes, [`Repr::emit`] builds one.

use super::config::StMin;
use crate::{CanFrame, CanId, FrameError};

/// Largest message of classic ISO-TP with a 12-bit first-frame length.
pub const MAX_MESSAGE_LEN: usize = 4095;
/// Payload of a single frame, at most.
pub const SF_MAX: usize = 7;
/// Payload of a first frame (12-bit length).
pub const FF_DATA: usize = 6;
/// Payload of a consecutive frame, at most.
pub const CF_MAX: usize = 7;

/// Flow status of a flow-control frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlowStatus {
    /// 0: continue to send.
    ContinueToSend,
    /// 1: wait for the next flow control.
    Wait,
    /// 2: overflow: the message is too long for the receiver.
    Overflow,
    /// 3..=15: reserved (the sender aborts, N_INVALID_FS).
    Invalid(u8),
}

impl FlowStatus {
    fn from_nibble(n: u8) -> Self {
        match n {
            0 => Self::ContinueToSend,
            1 => Self::Wait,
            2 => Self::Overflow,
            n => Self::Invalid(n),
        }
    }

    fn nibble(self) -> u8 {
        match self {
            Self::ContinueToSend => 0,
            Self::Wait => 1,
            Self::Overflow => 2,
            Self::Invalid(n) => n & 0x0F,
        }
    }
}

/// One ISO-TP frame, parsed (borrowing the payload from the CAN frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Repr<'a> {
    /// A whole message of 1..=7 bytes.
    Single {
        /// The message.
        data: &'a [u8],
    },
    /// The start of a segmented message.
    First {
        /// Length of the whole message (may exceed what we accept: the
        /// receiver answers overflow).
        len: u32,
        /// Its first bytes.
        data: &'a [u8],
    },
    /// The next piece.
    Consecutive {
        /// Sequence number, 0..=15 (the first consecutive frame is 1).
        sn: u8,
        /// Up to 7 bytes (the last frame may be shorter, or padded).
        data: &'a [u8],
    },
    /// The receiver's answer to a first frame or a block.
    FlowControl {
        /// Go on, wait or overflow.
        status: FlowStatus,
        /// Consecutive frames before the next flow control (0: no more).
        block_size: u8,
        /// Minimum gap between consecutive frames.
        st_min: StMin,
    },
}

/// Why a frame is no valid ISO-TP frame (the receiver ignores it, as
/// ISO 15765-2 9.8 asks for frames with an invalid PCI or length).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    /// No data byte at all.
    #[error("empty frame: an ISO-TP frame has at least its PCI byte")]
    Empty,
    /// PCI type 4..=15.
    #[error("reserved PCI type {0:#x}")]
    ReservedType(u8),
    /// A single frame's length of 0 (the CAN FD escape) or above 7.
    #[error("single frame length {0} is invalid on classic CAN (1..=7)")]
    SingleLength(u8),
    /// The frame is shorter than its PCI says.
    #[error("frame of {have} bytes is shorter than its PCI needs ({need})")]
    Short {
        /// Bytes needed.
        need: usize,
        /// Bytes in the frame.
        have: usize,
    },
    /// A first frame with the 32-bit length escape for a length the 12-bit
    /// form holds (at most 4095).
    #[error("first frame with the 32-bit length escape for {0} bytes, which the 12-bit length holds (escape only above 4095)")]
    EscapeLength(u32),
    /// A first frame whose length fits a single frame.
    #[error("first frame length {0} fits a single frame (first frames carry 8 bytes or more)")]
    FirstLength(u32),
}

impl<'a> Repr<'a> {
    /// Parses a frame's payload.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, ParseError> {
        let Some(&pci) = bytes.first() else { return Err(ParseError::Empty) };
        let short = |need: usize| ParseError::Short { need, have: bytes.len() };
        match pci >> 4 {
            0 => {
                let len = pci & 0x0F;
                if len == 0 || usize::from(len) > SF_MAX {
                    return Err(ParseError::SingleLength(len));
                }
                let end = 1 + usize::from(len);
                let data = bytes.get(1..end).ok_or_else(|| short(end))?;
                Ok(Repr::Single { data })
            }
            1 => {
                // A first frame always fills the CAN frame.
                if bytes.len() < 8 {
                    return Err(short(8));
                }
                let len12 = (u32::from(pci & 0x0F) << 8) | u32::from(bytes[1]);
                let (len, data) = if len12 == 0 {
                    let len = u32::from_be_bytes([bytes[2], bytes[3], bytes[4], bytes[5]]);
                    // ISO 15765-2 9.6.3: an escape whose length the 12-bit form holds is ignored.
                    if len as usize <= MAX_MESSAGE_LEN {
                        return Err(ParseError::EscapeLength(len));
                    }
                    (len, &bytes[6..8])
                } else {
                    (len12, &bytes[2..8])
                };
                if len as usize <= SF_MAX {
                    return Err(ParseError::FirstLength(len));
                }
                Ok(Repr::First { len, data })
            }
            2 => Ok(Repr::Consecutive { sn: pci & 0x0F, data: &bytes[1..bytes.len().min(1 + CF_MAX)] }),
            3 => {
                if bytes.len() < 3 {
                    return Err(short(3));
                }
                Ok(Repr::FlowControl {
                    status: FlowStatus::from_nibble(pci & 0x0F),
                    block_size: bytes[1],
                    st_min: StMin::from_raw(bytes[2]),
                })
            }
            t => Err(ParseError::ReservedType(t)),
        }
    }

    /// The frame on `id`, padded to 8 bytes with `padding` when given.
    /// Fails when the payload does not fit the frame type (a caller's bug).
    pub fn emit(&self, id: CanId, padding: Option<u8>) -> Result<CanFrame, FrameError> {
        let mut buf = [0u8; 8];
        let n = match *self {
            Repr::Single { data } => {
                if data.is_empty() || data.len() > SF_MAX {
                    return Err(FrameError::TooLong(data.len() + 1));
                }
                buf[0] = data.len() as u8;
                buf[1..=data.len()].copy_from_slice(data);
                1 + data.len()
            }
            Repr::First { len, data } => {
                if len as usize > MAX_MESSAGE_LEN {
                    // The 32-bit escape: 6 PCI bytes, 2 data bytes.
                    if data.len() != 2 {
                        return Err(FrameError::TooLong(6 + data.len()));
                    }
                    buf[2..6].copy_from_slice(&len.to_be_bytes());
                    buf[6..8].copy_from_slice(data);
                } else {
                    if data.len() != FF_DATA {
                        return Err(FrameError::TooLong(2 + data.len()));
                    }
                    buf[0] = 0x10 | ((len >> 8) as u8 & 0x0F);
                    buf[1] = len as u8;
                    buf[2..8].copy_from_slice(data);
                }
                if len as usize > MAX_MESSAGE_LEN {
                    buf[0] = 0x10;
                    buf[1] = 0;
                }
                8
            }
            Repr::Consecutive { sn, data } => {
                if data.len() > CF_MAX {
                    return Err(FrameError::TooLong(data.len() + 1));
                }
                buf[0] = 0x20 | (sn & 0x0F);
                buf[1..=data.len()].copy_from_slice(data);
                1 + data.len()
            }
            Repr::FlowControl { status, block_size, st_min } => {
                buf[0] = 0x30 | status.nibble();
                buf[1] = block_size;
                buf[2] = st_min.raw();
                3
            }
        };
        match padding {
            Some(p) => {
                buf[n..].fill(p);
                CanFrame::new(id, &buf)
            }
            None => CanFrame::new(id, &buf[..n]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ID: CanId = CanId::standard_const(0x7E8);

    #[test]
    fn single_frame_round_trips_padded_and_optimised() -> Result<(), FrameError> {
        let r = Repr::Single { data: &[0x62, 0xF1, 0x90] };
        let f = r.emit(ID, Some(0xCC))?;
        assert_eq!(f.data(), &[0x03, 0x62, 0xF1, 0x90, 0xCC, 0xCC, 0xCC, 0xCC]);
        assert_eq!(Repr::parse(f.data()), Ok(r));
        let f = r.emit(ID, None)?;
        assert_eq!(f.data(), &[0x03, 0x62, 0xF1, 0x90]);
        assert_eq!(Repr::parse(f.data()), Ok(r));
        Ok(())
    }

    #[test]
    fn first_consecutive_and_flow_control_frames() -> Result<(), FrameError> {
        let ff = Repr::First { len: 0x123, data: &[1, 2, 3, 4, 5, 6] };
        let f = ff.emit(ID, Some(0xCC))?;
        assert_eq!(f.data(), &[0x11, 0x23, 1, 2, 3, 4, 5, 6]);
        assert_eq!(Repr::parse(f.data()), Ok(ff));
        let cf = Repr::Consecutive { sn: 0xF, data: &[9, 8] };
        let f = cf.emit(ID, None)?;
        assert_eq!(f.data(), &[0x2F, 9, 8]);
        assert_eq!(Repr::parse(f.data()), Ok(cf));
        let fc = Repr::FlowControl { status: FlowStatus::Wait, block_size: 8, st_min: StMin::from_raw(0xF3) };
        let f = fc.emit(ID, Some(0x55))?;
        assert_eq!(f.data(), &[0x31, 8, 0xF3, 0x55, 0x55, 0x55, 0x55, 0x55]);
        assert_eq!(Repr::parse(f.data()), Ok(fc));
        Ok(())
    }

    #[test]
    fn the_32_bit_escape_is_read() {
        let bytes = [0x10, 0x00, 0x00, 0x01, 0x00, 0x00, 0xAA, 0xBB];
        assert_eq!(Repr::parse(&bytes), Ok(Repr::First { len: 0x10000, data: &[0xAA, 0xBB] }));
        // Only for lengths the 12-bit form cannot hold (ISO 15765-2 9.6.3).
        let bytes = [0x10, 0x00, 0x00, 0x00, 0x0F, 0xFF, 0xAA, 0xBB];
        assert_eq!(Repr::parse(&bytes), Err(ParseError::EscapeLength(4095)));
        let bytes = [0x10, 0x00, 0x00, 0x00, 0x00, 0x09, 0x22, 0xF1];
        assert_eq!(Repr::parse(&bytes), Err(ParseError::EscapeLength(9)));
    }

    #[test]
    fn invalid_frames_are_errors() {
        assert_eq!(Repr::parse(&[]), Err(ParseError::Empty));
        assert_eq!(Repr::parse(&[0x00, 1, 2]), Err(ParseError::SingleLength(0)));
        assert_eq!(Repr::parse(&[0x08, 1, 2, 3, 4, 5, 6, 7]), Err(ParseError::SingleLength(8)));
        assert_eq!(Repr::parse(&[0x05, 1, 2]), Err(ParseError::Short { need: 6, have: 3 }));
        assert_eq!(Repr::parse(&[0x10, 0x20, 1, 2]), Err(ParseError::Short { need: 8, have: 4 }));
        assert_eq!(Repr::parse(&[0x10, 0x07, 1, 2, 3, 4, 5, 6]), Err(ParseError::FirstLength(7)));
        assert_eq!(Repr::parse(&[0x30, 0]), Err(ParseError::Short { need: 3, have: 2 }));
        assert_eq!(Repr::parse(&[0x40]), Err(ParseError::ReservedType(4)));
        assert_eq!(
            Repr::parse(&[0x37, 0, 0]),
            Ok(Repr::FlowControl { status: FlowStatus::Invalid(7), block_size: 0, st_min: StMin::ZERO })
        );
    }
}
