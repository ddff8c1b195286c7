//! What the shells need from a transport: a synchronous sender and a
//! synchronous drain the real-time tick thread can call, and an async
//! receiver for lockstep.

use evsil_dbc::{CanFrame, RxFrame};
use std::future::Future;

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
    /// Transport counters for the report.
    fn stats(&self) -> Vec<(String, u64)> {
        Vec::new()
    }
}

/// An in-process link for tests of the shells: every endpoint sees every
/// other endpoint's frames, never its own.
pub mod mem {
    use super::*;
    use std::sync::{Arc, Mutex};
    use tokio::sync::mpsc;

    type Peers = Arc<Mutex<Vec<(usize, mpsc::UnboundedSender<RxFrame>)>>>;

    /// A broadcast medium.
    #[derive(Clone, Default)]
    pub struct Medium {
        peers: Peers,
    }

    /// One endpoint's sender.
    pub struct MemTx {
        me: usize,
        peers: Peers,
    }

    /// One endpoint's receiver.
    pub struct MemRx {
        rx: mpsc::UnboundedReceiver<RxFrame>,
    }

    impl Medium {
        /// A new, empty medium.
        pub fn new() -> Self {
            Self::default()
        }

        /// Attaches an endpoint.
        pub fn attach(&self) -> (MemTx, MemRx) {
            let (s, r) = mpsc::unbounded_channel();
            let mut peers = match self.peers.lock() {
                Ok(p) => p,
                Err(p) => p.into_inner(),
            };
            let me = peers.len();
            peers.push((me, s));
            (MemTx { me, peers: self.peers.clone() }, MemRx { rx: r })
        }
    }

    impl TxLink for MemTx {
        fn send_batch(&self, frames: &[CanFrame]) -> usize {
            let peers = match self.peers.lock() {
                Ok(p) => p,
                Err(p) => p.into_inner(),
            };
            for f in frames {
                let rx = RxFrame::new(evsil_dbc::Timestamp::now(), *f);
                for (id, s) in peers.iter() {
                    if *id != self.me {
                        let _ = s.send(rx);
                    }
                }
            }
            frames.len()
        }
    }

    impl RxLink for MemRx {
        async fn recv(&mut self) -> Option<RxFrame> {
            self.rx.recv().await
        }

        fn drain(&mut self, out: &mut Vec<RxFrame>) -> bool {
            loop {
                match self.rx.try_recv() {
                    Ok(f) => out.push(f),
                    Err(mpsc::error::TryRecvError::Empty) => return true,
                    Err(mpsc::error::TryRecvError::Disconnected) => return false,
                }
            }
        }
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
            match BusRx::drain(self, out) {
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
