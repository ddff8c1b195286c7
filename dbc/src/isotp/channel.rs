//! A channel: one receiver and one sender on a pair of IDs, as a node
//! drives it once per tick.

use super::config::IsoTpConfig;
use super::frame::Repr;
use super::receiver::{Receiver, RxCounters, RxEvent};
use super::sender::{SendError, Sender, TxEvent};
use crate::CanFrame;
use std::time::Duration;

/// Both halves of ISO-TP on [`IsoTpConfig::addressing`].
#[derive(Debug, Clone)]
pub struct Channel {
    cfg: IsoTpConfig,
    /// Reassembly of what the peer sends.
    pub receiver: Receiver,
    /// Segmentation of what we send.
    pub sender: Sender,
}

impl Channel {
    /// An idle channel.
    pub fn new(cfg: IsoTpConfig) -> Self {
        Self { cfg, receiver: Receiver::new(cfg), sender: Sender::new(cfg) }
    }

    /// The configuration.
    pub fn config(&self) -> &IsoTpConfig {
        &self.cfg
    }

    /// True if `frame` is on one of the IDs this channel receives on.
    pub fn accepts(&self, frame: &CanFrame) -> bool {
        let a = self.cfg.addressing;
        frame.is_data() && (frame.id() == a.rx || a.functional == Some(frame.id()))
    }

    /// One received frame at `now`: flow control goes to the sender, the
    /// rest to the receiver; our flow control answers go to `out`. Frames on
    /// other IDs, remote frames and frames that do not parse are ignored
    /// (counted in [`Channel::counters`]).
    pub fn on_frame(
        &mut self,
        now: Duration,
        frame: &CanFrame,
        out: &mut Vec<CanFrame>,
    ) -> Option<ChannelEvent> {
        if !self.accepts(frame) {
            return None;
        }
        let functional = frame.id() != self.cfg.addressing.rx;
        let repr = match Repr::parse(frame.data()) {
            Ok(r) => r,
            Err(_) => {
                self.receiver.on_invalid();
                return None;
            }
        };
        match repr {
            Repr::FlowControl { status, block_size, st_min } => {
                if functional {
                    self.receiver.on_invalid();
                    return None;
                }
                self.sender.on_flow_control(now, status, block_size, st_min).map(ChannelEvent::Tx)
            }
            r => self.receiver.on_frame(now, r, functional, out).map(ChannelEvent::Rx),
        }
    }

    /// Starts sending a message.
    pub fn send(&mut self, now: Duration, payload: &[u8]) -> Result<(), SendError> {
        self.sender.send(now, payload)
    }

    /// Timeouts and the frames due at `now` (into `out`). The receiver's
    /// timeout is reported first when both happen.
    pub fn poll(&mut self, now: Duration, out: &mut Vec<CanFrame>) -> Option<ChannelEvent> {
        let rx = self.receiver.poll(now).map(ChannelEvent::Rx);
        let tx = self.sender.poll(now, out).map(ChannelEvent::Tx);
        rx.or(tx)
    }

    /// The receiver's counts.
    pub fn counters(&self) -> RxCounters {
        self.receiver.counters()
    }

    /// The message of the latest [`RxEvent::Message`].
    pub fn message(&self) -> &[u8] {
        self.receiver.message()
    }
}

/// What happened on a channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChannelEvent {
    /// From the receiver.
    Rx(RxEvent),
    /// From the sender.
    Tx(TxEvent),
}
