//! Transport statistics: what a bus received, skipped and sent.

use crate::BusError;
use core::fmt;
use std::io;
use std::sync::atomic::{AtomicU64, Ordering};

/// Counters shared by the two halves of a bus (relaxed atomics: they are
/// statistics, never used for synchronisation).
#[derive(Debug, Default)]
pub(crate) struct Counters {
    pub received: AtomicU64,
    pub own_echoes: AtomicU64,
    pub malformed: AtomicU64,
    pub unsupported: AtomicU64,
    pub filtered: AtomicU64,
    pub overruns: AtomicU64,
    pub sent: AtomicU64,
    pub send_errors: AtomicU64,
    pub tx_buffer_full: AtomicU64,
}

impl Counters {
    pub fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }

    pub fn inc(counter: &AtomicU64) {
        Self::add(counter, 1);
    }

    /// Counts `frames` as not sent on `bus` because of `e`, and says why: a
    /// full socket buffer or CAN TX queue (`EAGAIN`, `ENOBUFS`) is
    /// [`BusError::TxBufferFull`], the frames dropped rather than queued.
    pub fn send_failed(&self, bus: &str, e: io::Error, frames: u64) -> BusError {
        Self::add(&self.send_errors, frames);
        if e.kind() == io::ErrorKind::WouldBlock || e.raw_os_error() == Some(libc::ENOBUFS) {
            Self::add(&self.tx_buffer_full, frames);
            BusError::TxBufferFull { bus: bus.to_string() }
        } else {
            BusError::io(bus, "send", e)
        }
    }

    pub fn snapshot(&self) -> BusStats {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        BusStats {
            received: g(&self.received),
            own_echoes: g(&self.own_echoes),
            malformed: g(&self.malformed),
            unsupported: g(&self.unsupported),
            filtered: g(&self.filtered),
            overruns: g(&self.overruns),
            sent: g(&self.sent),
            send_errors: g(&self.send_errors),
            tx_buffer_full: g(&self.tx_buffer_full),
        }
    }
}

/// A snapshot of a bus's counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusStats {
    /// Frames delivered to the receiver.
    pub received: u64,
    /// This process's own frames seen again (multicast loop) and skipped
    /// (on a `udp+batch` bus: its own datagrams, each holding one send).
    pub own_echoes: u64,
    /// Datagrams or frames that could not be parsed, skipped (on a
    /// `udp+batch` bus a datagram counts once, however many messages of it
    /// are lost: where the next starts after a broken one is unknown).
    pub malformed: u64,
    /// Well-formed frames this bus does not carry (CAN FD), skipped.
    pub unsupported: u64,
    /// Frames that did not pass the receive filters (ID filters, error frames
    /// not asked for), skipped.
    pub filtered: u64,
    /// Frames lost because the receiver fell behind (in-process bus only; the
    /// kernel drops silently on full socket buffers).
    pub overruns: u64,
    /// Frames handed to the kernel (or the in-process bus).
    pub sent: u64,
    /// Sends that failed for any reason, including a full buffer.
    pub send_errors: u64,
    /// Of `send_errors`: frames dropped because the send buffer was full.
    pub tx_buffer_full: u64,
}

impl fmt::Display for BusStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "received {}, own echoes skipped {}, malformed {}, unsupported (CAN FD) {}, filtered {}, overruns {}, \
             sent {}, send errors {} (buffer full {})",
            self.received,
            self.own_echoes,
            self.malformed,
            self.unsupported,
            self.filtered,
            self.overruns,
            self.sent,
            self.send_errors,
            self.tx_buffer_full
        )
    }
}
