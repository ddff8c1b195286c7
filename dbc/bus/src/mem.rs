//! The in-process bus: every endpoint opened with the same `mem:NAME` in one
//! process sees every other endpoint's frames (not its own), in send order.
//! For tests of the shells without sockets. A receiver that falls more than
//! [`MEM_CAPACITY`] frames behind loses the oldest ones (counted as overruns).

use crate::stats::Counters;
use crate::{BusError, OpenOptions};
use evsil_dbc::{CanFrame, Origin, RxFrame, Timestamp};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use tokio::sync::broadcast;

/// Frames a receiver may fall behind before it loses some.
pub const MEM_CAPACITY: usize = 65_536;

#[derive(Debug, Clone, Copy)]
struct Envelope {
    from: u64,
    rx: RxFrame,
}

fn registry() -> &'static Mutex<HashMap<String, broadcast::Sender<Envelope>>> {
    static REG: OnceLock<Mutex<HashMap<String, broadcast::Sender<Envelope>>>> = OnceLock::new();
    REG.get_or_init(|| Mutex::new(HashMap::new()))
}

static NEXT_ENDPOINT: AtomicU64 = AtomicU64::new(1);

/// The sending half.
#[derive(Debug)]
pub(crate) struct MemTx {
    tx: broadcast::Sender<Envelope>,
    me: u64,
    counters: Arc<Counters>,
}

/// The receiving half.
#[derive(Debug)]
pub(crate) struct MemRx {
    rx: broadcast::Receiver<Envelope>,
    me: u64,
    opts: OpenOptions,
    name: Arc<str>,
    counters: Arc<Counters>,
}

/// Joins (or creates) the bus `name`. Needs no runtime.
pub(crate) fn open(bus: &str, opts: &OpenOptions, name: Arc<str>, counters: Arc<Counters>) -> (MemTx, MemRx) {
    let tx = {
        let mut reg = match registry().lock() {
            Ok(g) => g,
            // A panic elsewhere while holding the lock leaves the map intact.
            Err(poisoned) => poisoned.into_inner(),
        };
        reg.entry(bus.to_string()).or_insert_with(|| broadcast::channel(MEM_CAPACITY).0).clone()
    };
    let me = NEXT_ENDPOINT.fetch_add(1, Ordering::Relaxed);
    let rx = tx.subscribe();
    (MemTx { tx, me, counters: counters.clone() }, MemRx { rx, me, opts: opts.clone(), name, counters })
}

impl MemTx {
    pub(crate) fn send(&self, frame: &CanFrame) -> Result<(), BusError> {
        let rx = RxFrame { origin: Origin::handle(self.me as u32), ..RxFrame::new(Timestamp::now(), *frame) };
        let env = Envelope { from: self.me, rx };
        // Err only when no receiver exists at all: nobody to hear it, like an
        // empty bus; not an error for the sender.
        let _ = self.tx.send(env);
        Counters::inc(&self.counters.sent);
        Ok(())
    }

    pub(crate) fn send_batch(&self, frames: &[CanFrame]) -> Result<(), BusError> {
        frames.iter().try_for_each(|f| self.send(f))
    }
}

impl MemRx {
    fn accept(&self, env: Envelope) -> Option<RxFrame> {
        if env.from == self.me {
            Counters::inc(&self.counters.own_echoes);
            return None;
        }
        if !self.opts.accepts(&env.rx.frame) {
            Counters::inc(&self.counters.filtered);
            return None;
        }
        Counters::inc(&self.counters.received);
        Some(env.rx)
    }

    pub(crate) async fn recv(&mut self) -> Result<RxFrame, BusError> {
        loop {
            match self.rx.recv().await {
                Ok(env) => {
                    if let Some(f) = self.accept(env) {
                        return Ok(f);
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => Counters::add(&self.counters.overruns, n),
                Err(broadcast::error::RecvError::Closed) => {
                    return Err(BusError::Closed { bus: self.name.to_string() })
                }
            }
        }
    }

    pub(crate) fn try_recv(&mut self) -> Result<Option<RxFrame>, BusError> {
        loop {
            match self.rx.try_recv() {
                Ok(env) => {
                    if let Some(f) = self.accept(env) {
                        return Ok(Some(f));
                    }
                }
                Err(broadcast::error::TryRecvError::Empty) => return Ok(None),
                Err(broadcast::error::TryRecvError::Lagged(n)) => Counters::add(&self.counters.overruns, n),
                Err(broadcast::error::TryRecvError::Closed) => {
                    return Err(BusError::Closed { bus: self.name.to_string() })
                }
            }
        }
    }
}
