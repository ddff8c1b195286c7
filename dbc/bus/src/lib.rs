//! # evsil-bus: CAN transports
//!
//! A bus is named by a URL ([`BusUrl`]): `socketcan:vcan0`, `udp`,
//! `udp:GROUP:PORT[@IFACE_ADDR]` (or `udp+batch...`: a send's frames in as
//! few datagrams as hold them),
//! `mem:NAME` or `auto`. Open it, split it,
//! send from any thread, receive in a tokio task:
//!
//! ```no_run
//! # async fn demo() -> Result<(), evsil_bus::BusError> {
//! use evsil_bus::{Bus, BusUrl};
//! use evsil_dbc::{CanFrame, CanId};
//! let url: BusUrl = "udp".parse()?;
//! let (tx, mut rx) = Bus::open(&url)?.split();
//! let frame = CanFrame::remote(CanId::Standard(0x120), 0);
//! tx.send(&frame)?;              // synchronous, never blocks, no runtime needed
//! let got = rx.recv().await?;    // a peer's frame, with its receive time
//! let mut queued = Vec::new();
//! rx.drain(&mut queued)?;        // whatever else is already queued, without waiting
//! eprintln!("{}", rx.stats());
//! # Ok(()) }
//! ```
//!
//! * [`Bus::open`] is synchronous but must run inside a tokio runtime context
//!   (`Runtime::block_on`, a task, or `Runtime::enter`) for `socketcan:` and
//!   `udp`: their receive socket registers with the runtime's reactor.
//!   `mem:` needs none.
//! * [`BusTx`] is `Clone + Send + Sync`. [`BusTx::send`] and
//!   [`BusTx::send_batch`] are plain non-blocking system calls, safe to call
//!   from a real-time thread outside the runtime. When the kernel cannot take a
//!   frame (socket buffer or CAN TX queue full) the frame is **dropped, not
//!   queued**, counted in [`BusStats::tx_buffer_full`], and
//!   [`BusError::TxBufferFull`] returned: a tick loop must never stall on the
//!   bus, and a late frame is worth less than a missing one the receiver's
//!   E2E checker will flag.
//! * [`BusRx::recv`] waits for the next frame from another sender;
//!   [`BusRx::try_recv`] and [`BusRx::drain`] take what is queued without
//!   waiting. Malformed input (a datagram that is not a python-can message, a
//!   CAN FD frame, our own echo) is counted in [`BusStats`] and skipped; it is
//!   never returned as an error and never ends the receiver.

mod error;
mod filter;
pub mod mem;
pub mod socketcan;
mod stats;
pub mod udp;
mod url;

pub use error::BusError;
pub use evsil_dbc::{CanFrame, RxFrame};
pub use filter::{IdFilter, OpenOptions};
pub use stats::BusStats;
pub use url::{BusUrl, Packing, UdpConfig, AUTO_SOCKETCAN_IFACE, DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT};

use stats::Counters;
use std::os::fd::AsRawFd;
use std::sync::Arc;
use tokio::io::unix::AsyncFd;

/// Registers a socket with the current runtime's reactor, or says there is
/// no runtime (tokio would panic).
pub(crate) fn register<T: AsRawFd>(inner: T, bus: &str) -> Result<AsyncFd<T>, BusError> {
    if tokio::runtime::Handle::try_current().is_err() {
        return Err(BusError::NoRuntime { bus: bus.to_string() });
    }
    // SAFETY: `inner` owns its descriptor (a std `UdpSocket` or a
    // `socketcan::CanSocket`), which stays open and unchanged until the
    // AsyncFd drops it.
    unsafe { AsyncFd::register(inner) }.map_err(|e| {
        let (_, cause) = e.into_parts();
        BusError::io(bus, "register with the tokio reactor", cause)
    })
}

#[derive(Debug)]
enum TxKind {
    Udp(udp::UdpTx),
    Can(socketcan::CanTx),
    Mem(mem::MemTx),
}

#[derive(Debug)]
enum RxKind {
    Udp(udp::UdpRx),
    Can(socketcan::CanRx),
    Mem(mem::MemRx),
}

#[derive(Debug)]
struct TxInner {
    kind: TxKind,
    url: BusUrl,
    description: Arc<str>,
    counters: Arc<Counters>,
}

/// The sending half of a bus. Cheap to clone; all clones share one socket
/// and one set of counters.
#[derive(Debug, Clone)]
pub struct BusTx {
    inner: Arc<TxInner>,
}

/// The receiving half of a bus.
#[derive(Debug)]
pub struct BusRx {
    kind: RxKind,
    url: BusUrl,
    description: Arc<str>,
    counters: Arc<Counters>,
}

/// An open bus; [`Bus::split`] it to use it.
#[derive(Debug)]
pub struct Bus {
    tx: BusTx,
    rx: BusRx,
}

impl Bus {
    /// Opens a bus with the default options (no filters, no error frames).
    /// See the crate documentation for the runtime requirement.
    pub fn open(url: &BusUrl) -> Result<Bus, BusError> {
        Self::open_with(url, &OpenOptions::default())
    }

    /// Opens a bus with receive filters, error frames or another buffer size.
    /// `auto` is resolved first ([`BusUrl::resolve`]).
    pub fn open_with(url: &BusUrl, opts: &OpenOptions) -> Result<Bus, BusError> {
        let url = url.resolve();
        let name: Arc<str> = url.to_string().into();
        let counters = Arc::new(Counters::default());
        if matches!(url, BusUrl::Udp(_) | BusUrl::SocketCan { .. })
            && tokio::runtime::Handle::try_current().is_err()
        {
            return Err(BusError::NoRuntime { bus: name.to_string() });
        }
        let (tx, rx, description) = match &url {
            BusUrl::Udp(cfg) => {
                let (t, r, d) = udp::open(cfg, opts, name.clone(), counters.clone())?;
                (TxKind::Udp(t), RxKind::Udp(r), d)
            }
            BusUrl::SocketCan { iface } => {
                let (t, r, d) = socketcan::open(iface, opts, name.clone(), counters.clone())?;
                (TxKind::Can(t), RxKind::Can(r), d)
            }
            BusUrl::Mem { name: bus } => {
                let (t, r) = mem::open(bus, opts, name.clone(), counters.clone());
                (TxKind::Mem(t), RxKind::Mem(r), format!("{name} (in-process)"))
            }
            // resolve() never returns Auto.
            BusUrl::Auto => {
                return Err(BusError::BadUrl { url: "auto".into(), reason: "could not be resolved".into() })
            }
        };
        let description: Arc<str> = description.into();
        tracing::info!(bus = %description, "bus open");
        Ok(Bus {
            tx: BusTx {
                inner: Arc::new(TxInner {
                    kind: tx,
                    url: url.clone(),
                    description: description.clone(),
                    counters: counters.clone(),
                }),
            },
            rx: BusRx { kind: rx, url, description, counters },
        })
    }

    /// Two endpoints of a fresh in-process bus ([`BusUrl::fresh_mem`]): each
    /// sees the other's frames, never its own. For tests of the shells and
    /// in-process pairs; needs no runtime.
    pub fn mem_pair() -> Result<(Bus, Bus), BusError> {
        let url = BusUrl::fresh_mem();
        Ok((Self::open(&url)?, Self::open(&url)?))
    }

    /// The two halves.
    pub fn split(self) -> (BusTx, BusRx) {
        (self.tx, self.rx)
    }

    /// One line for logs: `udp:239.74.163.2:43113 via 127.0.0.1, ttl 0`.
    pub fn description(&self) -> &str {
        &self.rx.description
    }

    /// The (resolved) URL.
    pub fn url(&self) -> &BusUrl {
        &self.rx.url
    }
}

impl BusTx {
    /// Sends one frame without blocking (see the crate documentation for a
    /// full buffer).
    pub fn send(&self, frame: &CanFrame) -> Result<(), BusError> {
        match &self.inner.kind {
            TxKind::Udp(t) => t.send(frame),
            TxKind::Can(t) => t.send(frame),
            TxKind::Mem(t) => t.send(frame),
        }
    }

    /// Sends frames in order without blocking: one `sendmmsg` on UDP and
    /// SocketCAN. On an error the remaining frames are dropped and counted.
    pub fn send_batch(&self, frames: &[CanFrame]) -> Result<(), BusError> {
        match &self.inner.kind {
            TxKind::Udp(t) => t.send_batch(frames),
            TxKind::Can(t) => t.send_batch(frames),
            TxKind::Mem(t) => t.send_batch(frames),
        }
    }

    /// The bus's counters (shared with the receiving half).
    pub fn stats(&self) -> BusStats {
        self.inner.counters.snapshot()
    }

    /// One line for logs.
    pub fn description(&self) -> &str {
        &self.inner.description
    }

    /// The (resolved) URL.
    pub fn url(&self) -> &BusUrl {
        &self.inner.url
    }
}

impl BusRx {
    /// Waits for the next frame from another sender. Cancel-safe: dropping
    /// the future loses no frame.
    pub async fn recv(&mut self) -> Result<RxFrame, BusError> {
        match &mut self.kind {
            RxKind::Udp(r) => r.recv().await,
            RxKind::Can(r) => r.recv().await,
            RxKind::Mem(r) => r.recv().await,
        }
    }

    /// The next frame already queued, if any, without waiting. Needs no runtime.
    pub fn try_recv(&mut self) -> Result<Option<RxFrame>, BusError> {
        match &mut self.kind {
            RxKind::Udp(r) => r.try_recv(),
            RxKind::Can(r) => r.try_recv(),
            RxKind::Mem(r) => r.try_recv(),
        }
    }

    /// Appends every frame already queued to `out`, without waiting; returns
    /// how many.
    pub fn drain(&mut self, out: &mut Vec<RxFrame>) -> Result<usize, BusError> {
        self.drain_up_to(out, usize::MAX)
    }

    /// Like [`BusRx::drain`], but appends at most `max` frames (the rest stays
    /// queued), so that a flood cannot keep the caller here. On an error the
    /// frames read before it are in `out`.
    pub fn drain_up_to(&mut self, out: &mut Vec<RxFrame>, max: usize) -> Result<usize, BusError> {
        let mut n = 0;
        while n < max {
            let Some(f) = self.try_recv()? else { break };
            out.push(f);
            n += 1;
        }
        Ok(n)
    }

    /// The bus's counters (shared with the sending half).
    pub fn stats(&self) -> BusStats {
        self.counters.snapshot()
    }

    /// One line for logs.
    pub fn description(&self) -> &str {
        &self.description
    }

    /// The (resolved) URL.
    pub fn url(&self) -> &BusUrl {
        &self.url
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn send_sync<T: Send + Sync>() {}
    fn send<T: Send>() {}

    #[test]
    fn halves_can_move_to_threads_and_tasks() {
        send_sync::<BusTx>();
        send::<BusRx>();
        send::<Bus>();
    }

    #[test]
    fn drain_up_to_leaves_the_rest_queued() -> Result<(), Box<dyn std::error::Error>> {
        let url: BusUrl = "mem:drain-up-to".parse()?;
        let (tx, _) = Bus::open(&url)?.split();
        let (_, mut rx) = Bus::open(&url)?.split();
        let frames: Vec<CanFrame> = (0..5u8)
            .map(|i| CanFrame::new(evsil_dbc::CanId::Standard(0x100 + u16::from(i)), &[i]))
            .collect::<Result<_, _>>()?;
        tx.send_batch(&frames)?;
        let mut got = Vec::new();
        assert_eq!(rx.drain_up_to(&mut got, 3)?, 3);
        assert_eq!(rx.drain_up_to(&mut got, 0)?, 0);
        assert_eq!(rx.drain(&mut got)?, 2);
        assert_eq!(got.iter().map(|f| f.frame).collect::<Vec<_>>(), frames);
        Ok(())
    }
}
