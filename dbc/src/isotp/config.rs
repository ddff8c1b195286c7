//! What an ISO-TP channel is configured with: addressing, block size,
//! STmin, padding and the network layer timeouts.

use crate::CanId;
use std::time::Duration;

/// Separation time minimum (STmin): the gap the receiver asks for between
/// two consecutive frames, as carried in a flow-control frame (one byte).
///
/// | byte | gap |
/// |---|---|
/// | 0x00..=0x7F | 0..=127 ms |
/// | 0xF1..=0xF9 | 100..=900 µs |
/// | anything else | reserved: a sender uses 127 ms (ISO 15765-2 9.6.5.5) |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct StMin(u8);

impl StMin {
    /// No gap: back to back.
    pub const ZERO: StMin = StMin(0);

    /// From the flow-control byte (any value; reserved ones mean 127 ms).
    pub const fn from_raw(raw: u8) -> Self {
        Self(raw)
    }

    /// `ms` milliseconds (at most 127).
    pub const fn from_millis(ms: u8) -> Self {
        Self(if ms > 0x7F { 0x7F } else { ms })
    }

    /// The smallest STmin that is at least `d` (127 ms at most).
    pub fn at_least(d: Duration) -> Self {
        let us = d.as_micros();
        if us == 0 {
            Self(0)
        } else if us <= 900 {
            Self(0xF0 + us.div_ceil(100) as u8)
        } else {
            Self(us.div_ceil(1000).min(127) as u8)
        }
    }

    /// The flow-control byte.
    pub const fn raw(self) -> u8 {
        self.0
    }

    /// The gap it asks for.
    pub fn duration(self) -> Duration {
        match self.0 {
            0x00..=0x7F => Duration::from_millis(u64::from(self.0)),
            0xF1..=0xF9 => Duration::from_micros(u64::from(self.0 - 0xF0) * 100),
            _ => Duration::from_millis(127),
        }
    }
}

/// 11-bit normal addressing: the IDs a channel receives on and sends on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Addressing {
    /// Physical requests to us (and flow control for what we send).
    pub rx: CanId,
    /// Functional (broadcast) requests: single frames only.
    pub functional: Option<CanId>,
    /// What we send: our messages and the flow control for what we receive.
    pub tx: CanId,
}

impl Addressing {
    /// The VCU as the bench's diagnostic server: requests on 0x7E0 and
    /// 0x7DF, responses on 0x7E8.
    pub const SERVER: Addressing =
        Addressing { rx: super::REQUEST_ID, functional: Some(super::FUNCTIONAL_ID), tx: super::RESPONSE_ID };

    /// The tester's side of [`Addressing::SERVER`] (for tests and tools).
    pub const TESTER: Addressing =
        Addressing { rx: super::RESPONSE_ID, functional: None, tx: super::REQUEST_ID };
}

/// Network layer timeouts (ISO 15765-2 table 16; the standard's 1000 ms each).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    /// N_As: a frame we have to send must be handed to the bus within this
    /// time of becoming due (the shells hand frames over at once, so this
    /// only trips when the node itself stalled).
    pub n_as: Duration,
    /// N_Bs: after a first frame or a block, the peer's flow control must
    /// arrive within this time.
    pub n_bs: Duration,
    /// N_Cr: while receiving, the next consecutive frame must arrive within
    /// this time.
    pub n_cr: Duration,
}

impl Default for Timing {
    fn default() -> Self {
        let s = Duration::from_millis(1000);
        Self { n_as: s, n_bs: s, n_cr: s }
    }
}

/// One channel's configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IsoTpConfig {
    /// The IDs.
    pub addressing: Addressing,
    /// Block size we ask for when receiving (0: the whole message without
    /// further flow control).
    pub block_size: u8,
    /// STmin we ask for when receiving.
    pub st_min: StMin,
    /// Padding byte for frames shorter than 8 bytes (`None`: the frame is as
    /// long as its content, "CAN frame data optimisation").
    pub padding: Option<u8>,
    /// Network layer timeouts.
    pub timing: Timing,
    /// Largest message we accept (a longer first frame gets flow control
    /// "overflow"); at most [`super::MAX_MESSAGE_LEN`].
    pub max_len: usize,
    /// Flow-control "wait" frames accepted in a row before giving up (N_WFTmax).
    pub wft_max: u8,
    /// At most this many frames per [`super::Sender::poll`] (back-to-back
    /// consecutive frames are spread over polls beyond it, so one poll's
    /// work stays bounded).
    pub max_frames_per_poll: usize,
}

impl Default for IsoTpConfig {
    fn default() -> Self {
        Self {
            addressing: Addressing::SERVER,
            block_size: 0,
            st_min: StMin::ZERO,
            padding: Some(0xCC),
            timing: Timing::default(),
            max_len: super::MAX_MESSAGE_LEN,
            wft_max: 8,
            max_frames_per_poll: 64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn st_min_follows_the_table() {
        assert_eq!(StMin::from_raw(0).duration(), Duration::ZERO);
        assert_eq!(StMin::from_raw(0x7F).duration(), Duration::from_millis(127));
        assert_eq!(StMin::from_raw(0xF1).duration(), Duration::from_micros(100));
        assert_eq!(StMin::from_raw(0xF9).duration(), Duration::from_micros(900));
        // Reserved values: the longest.
        for raw in [0x80, 0xF0, 0xFA, 0xFF] {
            assert_eq!(StMin::from_raw(raw).duration(), Duration::from_millis(127));
        }
        assert_eq!(StMin::at_least(Duration::from_micros(250)).raw(), 0xF3);
        assert_eq!(StMin::at_least(Duration::from_micros(1500)).raw(), 2);
        assert_eq!(StMin::at_least(Duration::from_secs(1)).raw(), 0x7F);
    }
}
