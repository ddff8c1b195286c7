//! Reassembly: single frames, or a first frame and consecutive frames
//! paced by the flow control we send (our block size and STmin), with the
//! N_Cr timeout, sequence-number checks and overflow.
//!
//! What the standard asks (ISO 15765-2 9.6, 9.8.3) and this receiver does:
//!
//! | received | while idle | while receiving |
//! |---|---|---|
//! | single frame (physical ID) | a message | the reception is abandoned (N_UNEXP_PDU), the single frame is a message |
//! | single frame (functional ID) | a message | a message; the physical reception goes on (another address: a tester's functional TesterPresent must not cut its own segmented request) |
//! | first frame | a reception starts, flow control CTS (or overflow when too long) | the reception is abandoned, a new one starts |
//! | consecutive frame | ignored | appended; a wrong sequence number abandons the reception (N_WRONG_SN) |
//! | flow control | for the sender ([`super::Sender`]) | for the sender |
//! | invalid PCI or length | ignored | ignored |
//!
//! Functional (broadcast) requests are single frames only; a first or
//! consecutive frame on the functional ID is ignored.

use super::config::IsoTpConfig;
use super::frame::{FlowStatus, Repr, CF_MAX, MAX_MESSAGE_LEN, SF_MAX};
use crate::CanFrame;
use std::time::Duration;

/// Why a reception was abandoned (the N_USData.indication results).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RxError {
    /// No consecutive frame within N_Cr.
    #[error("no consecutive frame within N_Cr (N_TIMEOUT_Cr)")]
    TimeoutCr,
    /// A consecutive frame with the wrong sequence number.
    #[error("consecutive frame {got} where {expected} was due (N_WRONG_SN)")]
    WrongSn {
        /// The number due.
        expected: u8,
        /// The number received.
        got: u8,
    },
    /// A single or first frame arrived during a reception.
    #[error("a new message started before the last one was complete (N_UNEXP_PDU)")]
    Unexpected,
    /// A first frame longer than we accept (flow control "overflow" sent).
    #[error("a message of {0} bytes does not fit the receive buffer (N_BUFFER_OVFLW)")]
    Overflow(u32),
    /// A consecutive frame shorter than 7 bytes that was not the last.
    #[error("a consecutive frame other than the last carries fewer than 7 bytes")]
    ShortFrame,
}

/// What a received frame (or a poll) gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RxEvent {
    /// A whole message: [`Receiver::message`] until the next frame.
    Message {
        /// It came on the functional (broadcast) ID.
        functional: bool,
        /// A segmented reception in progress was abandoned for it (a
        /// physical single frame during one: N_UNEXP_PDU, counted in
        /// [`RxCounters::aborted`]).
        abandoned: bool,
    },
    /// A reception was abandoned.
    Error(RxError),
}

/// What the receiver counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RxCounters {
    /// Complete messages.
    pub messages: u64,
    /// Frames that were no valid ISO-TP frame, or not allowed where they came
    /// (ignored).
    pub invalid: u64,
    /// Consecutive frames while no reception was open (ignored).
    pub unexpected_cf: u64,
    /// Receptions abandoned, for any reason.
    pub aborted: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    Receiving { len: usize, next_sn: u8, block: u8, deadline: Duration },
}

/// The receiving half of a channel.
#[derive(Debug, Clone)]
pub struct Receiver {
    cfg: IsoTpConfig,
    /// The physical message (or the one being reassembled).
    buf: Vec<u8>,
    /// The latest functional single frame's data, apart: it must not
    /// overwrite a physical reception in progress.
    functional: Vec<u8>,
    /// Whether the latest message came on the functional ID.
    latest_functional: bool,
    state: State,
    counters: RxCounters,
}

impl Receiver {
    /// An idle receiver (its buffer allocated once, here).
    pub fn new(cfg: IsoTpConfig) -> Self {
        let cap = cfg.max_len.min(MAX_MESSAGE_LEN);
        Self {
            cfg: IsoTpConfig { max_len: cap, ..cfg },
            buf: Vec::with_capacity(cap),
            functional: Vec::with_capacity(SF_MAX),
            latest_functional: false,
            state: State::Idle,
            counters: RxCounters::default(),
        }
    }

    /// True while a segmented message is being received.
    pub fn receiving(&self) -> bool {
        self.state != State::Idle
    }

    /// What it counted.
    pub fn counters(&self) -> RxCounters {
        self.counters
    }

    /// The message of the latest [`RxEvent::Message`].
    pub fn message(&self) -> &[u8] {
        if self.latest_functional {
            &self.functional
        } else {
            &self.buf
        }
    }

    fn flow_control(&self, status: FlowStatus, out: &mut Vec<CanFrame>) {
        let r = Repr::FlowControl { status, block_size: self.cfg.block_size, st_min: self.cfg.st_min };
        match r.emit(self.cfg.addressing.tx, self.cfg.padding) {
            Ok(f) => out.push(f),
            Err(e) => tracing::error!(error = %e, "ISO-TP: cannot build flow control"),
        }
    }

    fn abort(&mut self, e: RxError) -> RxEvent {
        self.state = State::Idle;
        self.buf.clear();
        self.counters.aborted += 1;
        RxEvent::Error(e)
    }

    /// One received frame of this channel (`functional`: it came on the
    /// functional ID) at `now`; flow control we answer goes to `out`. Flow
    /// control frames are not the receiver's: the caller hands them to the
    /// sender (see [`super::Channel`]).
    pub fn on_frame(
        &mut self,
        now: Duration,
        repr: Repr<'_>,
        functional: bool,
        out: &mut Vec<CanFrame>,
    ) -> Option<RxEvent> {
        match repr {
            Repr::Single { data } if functional => {
                // Another address than the physical reception's: that one goes on.
                self.functional.clear();
                self.functional.extend_from_slice(data);
                self.latest_functional = true;
                self.counters.messages += 1;
                Some(RxEvent::Message { functional: true, abandoned: false })
            }
            Repr::Single { data } => {
                // An open reception is abandoned; the new message counts
                // (ISO 15765-2 table 18), and the event says it was.
                let abandoned = self.receiving();
                if abandoned {
                    self.counters.aborted += 1;
                }
                self.state = State::Idle;
                self.buf.clear();
                self.buf.extend_from_slice(data);
                self.latest_functional = false;
                self.counters.messages += 1;
                Some(RxEvent::Message { functional: false, abandoned })
            }
            Repr::First { len, data } => {
                if functional {
                    self.counters.invalid += 1;
                    return None;
                }
                let was_receiving = self.receiving();
                if len as usize > self.cfg.max_len {
                    self.flow_control(FlowStatus::Overflow, out);
                    return Some(self.abort(RxError::Overflow(len)));
                }
                if was_receiving {
                    self.counters.aborted += 1;
                }
                self.buf.clear();
                self.buf.extend_from_slice(data);
                self.state = State::Receiving {
                    len: len as usize,
                    next_sn: 1,
                    block: 0,
                    deadline: now + self.cfg.timing.n_cr,
                };
                self.flow_control(FlowStatus::ContinueToSend, out);
                was_receiving.then_some(RxEvent::Error(RxError::Unexpected))
            }
            Repr::Consecutive { sn, data } => {
                if functional {
                    self.counters.invalid += 1;
                    return None;
                }
                let State::Receiving { len, next_sn, block, .. } = self.state else {
                    self.counters.unexpected_cf += 1;
                    return None;
                };
                if sn != next_sn {
                    return Some(self.abort(RxError::WrongSn { expected: next_sn, got: sn }));
                }
                let missing = len - self.buf.len();
                if data.len() < missing.min(CF_MAX) {
                    return Some(self.abort(RxError::ShortFrame));
                }
                self.buf.extend_from_slice(&data[..missing.min(data.len())]);
                if self.buf.len() >= len {
                    self.state = State::Idle;
                    self.latest_functional = false;
                    self.counters.messages += 1;
                    return Some(RxEvent::Message { functional: false, abandoned: false });
                }
                let mut block = block.saturating_add(1);
                if self.cfg.block_size > 0 && block >= self.cfg.block_size {
                    self.flow_control(FlowStatus::ContinueToSend, out);
                    block = 0;
                }
                self.state = State::Receiving {
                    len,
                    next_sn: (next_sn + 1) & 0x0F,
                    block,
                    deadline: now + self.cfg.timing.n_cr,
                };
                None
            }
            Repr::FlowControl { .. } => None,
        }
    }

    /// Counts a frame of this channel that did not parse (ignored).
    pub fn on_invalid(&mut self) {
        self.counters.invalid += 1;
    }

    /// The N_Cr timeout at `now`.
    pub fn poll(&mut self, now: Duration) -> Option<RxEvent> {
        match self.state {
            State::Receiving { deadline, .. } if now > deadline => Some(self.abort(RxError::TimeoutCr)),
            _ => None,
        }
    }
}
