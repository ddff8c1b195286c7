//! What the shells need from a transport: a synchronous sender and a
//! synchronous drain the real-time tick thread can call, and an async
//! receiver for lockstep.

use evsil_dbc::{CanFrame, RxFrame};
use std::future::Future;

/// The most frames a shell takes from the bus at once, with
/// [`RxLink::drain_up_to`] (a lockstep poll, a real-time tick), so that a
/// flood cannot keep it there. Nothing is lost: the rest stays queued in the
/// transport (a socket's receive buffer, of 8 MB where the kernel grants it)
/// for the next take. A tick's own traffic is about a dozen frames.
pub const RX_BATCH: usize = 64;

/// Sending side of a bus.
pub trait TxLink: Send + Sync {
    /// Sends frames in order; returns how many were sent (the rest failed).
    fn send_batch(&self, frames: &[CanFrame]) -> usize;
}

/// Receiving side of a bus (frames from other senders only).
pub trait RxLink: Send {
    /// The next frame; `None` when the bus is closed.
    fn recv(&mut self) -> impl Future<Output = Option<RxFrame>> + Send;
    /// Appends every frame already queued to `out` without waiting; `false`
    /// when the bus is closed or broken.
    fn drain(&mut self, out: &mut Vec<RxFrame>) -> bool;
    /// Like [`RxLink::drain`], but appends at most `max` frames (the rest
    /// stays queued), so that a flood cannot keep the caller here.
    fn drain_up_to(&mut self, out: &mut Vec<RxFrame>, max: usize) -> bool {
        let _ = max;
        self.drain(out)
    }
    /// Transport counters for the report.
    fn stats(&self) -> Vec<(String, u64)> {
        Vec::new()
    }
}

/// The shells over a real transport (`evsil-bus`).
mod bus {
    use super::*;
    use evsil_bus::{BusRx, BusTx};

    impl TxLink for BusTx {
        fn send_batch(&self, frames: &[CanFrame]) -> usize {
            let before = self.stats().sent;
            if let Err(e) = BusTx::send_batch(self, frames) {
                tracing::warn!("send: {e}");
            }
            (self.stats().sent - before) as usize
        }
    }

    impl RxLink for BusRx {
        async fn recv(&mut self) -> Option<RxFrame> {
            match BusRx::recv(self).await {
                Ok(f) => Some(f),
                Err(e) => {
                    tracing::error!("receive: {e}");
                    None
                }
            }
        }

        fn drain(&mut self, out: &mut Vec<RxFrame>) -> bool {
            RxLink::drain_up_to(self, out, usize::MAX)
        }

        fn drain_up_to(&mut self, out: &mut Vec<RxFrame>, max: usize) -> bool {
            match BusRx::drain_up_to(self, out, max) {
                Ok(_) => true,
                Err(e) => {
                    tracing::error!("receive: {e}");
                    false
                }
            }
        }

        fn stats(&self) -> Vec<(String, u64)> {
            let s = BusRx::stats(self);
            vec![
                ("received".into(), s.received),
                ("own_echoes".into(), s.own_echoes),
                ("malformed".into(), s.malformed),
                ("unsupported".into(), s.unsupported),
                ("filtered".into(), s.filtered),
                ("overruns".into(), s.overruns),
                ("sent".into(), s.sent),
                ("send_errors".into(), s.send_errors),
                ("tx_buffer_full".into(), s.tx_buffer_full),
            ]
        }
    }
}
