//! Segmentation: one message out as a single frame, or a first frame and
//! consecutive frames paced by the receiver's flow control (block size,
//! STmin), with the N_As and N_Bs timeouts.
//!
//! Time is passed in. Frames become due at a poll: with STmin 0 a whole
//! block goes out in one poll (at most `max_frames_per_poll`), with STmin > 0
//! one consecutive frame per poll once STmin has passed since the previous
//! one (so a node polling every 10 ms keeps any STmin up to 10 ms, and
//! longer ones are waited for).

use super::config::IsoTpConfig;
use super::frame::{FlowStatus, Repr, CF_MAX, FF_DATA, MAX_MESSAGE_LEN, SF_MAX};
use super::StMin;
use crate::CanFrame;
use std::time::Duration;

/// Why a message cannot be sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    /// The previous message is still being sent.
    #[error("the previous message is still being sent")]
    Busy,
    /// Empty message.
    #[error("an ISO-TP message has at least one byte")]
    Empty,
    /// Longer than classic ISO-TP carries.
    #[error("a message of {0} bytes is longer than ISO-TP's 4095")]
    TooLong(usize),
}

/// Why a transfer was abandoned (the N_USData.confirm results).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TxError {
    /// No flow control within N_Bs.
    #[error("no flow control within N_Bs (N_TIMEOUT_Bs)")]
    TimeoutBs,
    /// A due frame was not sent within N_As (the node stalled).
    #[error("a frame could not be sent within N_As (N_TIMEOUT_A)")]
    TimeoutAs,
    /// The receiver answered overflow.
    #[error("the receiver has no room for the message (flow status overflow)")]
    Overflow,
    /// A reserved flow status.
    #[error("flow control with the reserved flow status {0} (N_INVALID_FS)")]
    InvalidFs(u8),
    /// More than N_WFTmax wait frames in a row.
    #[error("too many flow-control waits (N_WFT_OVRN)")]
    TooManyWaits,
}

/// What became of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TxEvent {
    /// Its last frame was handed to the bus.
    Done,
    /// Abandoned.
    Error(TxError),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    /// The single or first frame is due since `since`.
    Start {
        since: Duration,
    },
    /// Waiting for flow control until `deadline`.
    WaitFc {
        deadline: Duration,
        waits: u8,
    },
    /// Sending consecutive frames: the next one is due at `due`; `left` in
    /// this block (`None`: no more flow control).
    Sending {
        due: Duration,
        left: Option<u8>,
        gap: Duration,
    },
}

/// The sending half of a channel.
#[derive(Debug, Clone)]
pub struct Sender {
    cfg: IsoTpConfig,
    buf: Vec<u8>,
    offset: usize,
    sn: u8,
    state: State,
}

impl Sender {
    /// An idle sender (its buffer allocated once, here).
    pub fn new(cfg: IsoTpConfig) -> Self {
        Self { cfg, buf: Vec::with_capacity(MAX_MESSAGE_LEN), offset: 0, sn: 0, state: State::Idle }
    }

    /// True while a message is being sent.
    pub fn busy(&self) -> bool {
        self.state != State::Idle
    }

    /// Starts sending `payload` (its first frame goes out at the next poll).
    pub fn send(&mut self, now: Duration, payload: &[u8]) -> Result<(), SendError> {
        if self.busy() {
            return Err(SendError::Busy);
        }
        if payload.is_empty() {
            return Err(SendError::Empty);
        }
        if payload.len() > MAX_MESSAGE_LEN {
            return Err(SendError::TooLong(payload.len()));
        }
        self.buf.clear();
        self.buf.extend_from_slice(payload);
        self.offset = 0;
        self.sn = 0;
        self.state = State::Start { since: now };
        Ok(())
    }

    /// Abandons the message being sent, if any.
    pub fn abort(&mut self) {
        self.state = State::Idle;
    }

    /// A flow-control frame from the receiver. Ignored unless one is
    /// awaited (ISO 15765-2 9.8.3: an unexpected FC is ignored).
    pub fn on_flow_control(
        &mut self,
        now: Duration,
        status: FlowStatus,
        block_size: u8,
        st_min: StMin,
    ) -> Option<TxEvent> {
        let State::WaitFc { waits, .. } = self.state else { return None };
        match status {
            FlowStatus::ContinueToSend => {
                let left = (block_size > 0).then_some(block_size);
                self.state = State::Sending { due: now, left, gap: st_min.duration() };
                None
            }
            FlowStatus::Wait => {
                if waits >= self.cfg.wft_max {
                    return Some(self.fail(TxError::TooManyWaits));
                }
                self.state = State::WaitFc { deadline: now + self.cfg.timing.n_bs, waits: waits + 1 };
                None
            }
            FlowStatus::Overflow => Some(self.fail(TxError::Overflow)),
            FlowStatus::Invalid(s) => Some(self.fail(TxError::InvalidFs(s))),
        }
    }

    fn fail(&mut self, e: TxError) -> TxEvent {
        self.state = State::Idle;
        TxEvent::Error(e)
    }

    fn emit(&self, r: Repr<'_>, out: &mut Vec<CanFrame>) {
        match r.emit(self.cfg.addressing.tx, self.cfg.padding) {
            Ok(f) => out.push(f),
            // Unreachable: the sender slices the payload to fit.
            Err(e) => tracing::error!(error = %e, "ISO-TP: cannot build a frame"),
        }
    }

    /// Appends the frames due at `now` to `out`; says when the message is
    /// done or abandoned.
    pub fn poll(&mut self, now: Duration, out: &mut Vec<CanFrame>) -> Option<TxEvent> {
        let n_as = self.cfg.timing.n_as;
        match self.state {
            State::Idle => None,
            State::Start { since } => {
                if now > since + n_as {
                    return Some(self.fail(TxError::TimeoutAs));
                }
                if self.buf.len() <= SF_MAX {
                    self.emit(Repr::Single { data: &self.buf }, out);
                    self.state = State::Idle;
                    return Some(TxEvent::Done);
                }
                self.emit(Repr::First { len: self.buf.len() as u32, data: &self.buf[..FF_DATA] }, out);
                self.offset = FF_DATA;
                self.sn = 1;
                self.state = State::WaitFc { deadline: now + self.cfg.timing.n_bs, waits: 0 };
                None
            }
            State::WaitFc { deadline, .. } => (now > deadline).then(|| self.fail(TxError::TimeoutBs)),
            State::Sending { due, mut left, gap } => {
                if now > due + n_as {
                    return Some(self.fail(TxError::TimeoutAs));
                }
                if now < due {
                    return None;
                }
                // STmin 0: back to back; otherwise one frame per poll.
                let budget = if gap.is_zero() { self.cfg.max_frames_per_poll.max(1) } else { 1 };
                for _ in 0..budget {
                    let end = (self.offset + CF_MAX).min(self.buf.len());
                    self.emit(Repr::Consecutive { sn: self.sn, data: &self.buf[self.offset..end] }, out);
                    self.offset = end;
                    self.sn = (self.sn + 1) & 0x0F;
                    if self.offset >= self.buf.len() {
                        self.state = State::Idle;
                        return Some(TxEvent::Done);
                    }
                    if let Some(l) = left.as_mut() {
                        *l -= 1;
                        if *l == 0 {
                            self.state = State::WaitFc { deadline: now + self.cfg.timing.n_bs, waits: 0 };
                            return None;
                        }
                    }
                }
                // Continue at the next poll (with the gap, if any).
                self.state = State::Sending { due: now + gap, left, gap };
                None
            }
        }
    }
}
