//! CAN over UDP multicast, byte-compatible with python-can's `udp_multicast`.
//!
//! Two sockets per bus:
//!
//! * the receiver binds the group's port (shared with every python-can peer
//!   through `SO_REUSEADDR`/`SO_REUSEPORT`, bound to the group address so
//!   other groups on the same port stay out), joins the group on one interface
//!   only, and asks for a large receive buffer and kernel receive times;
//! * the sender is bound to the interface address with an ephemeral port of
//!   its own and never joins. Multicast loop brings its datagrams back to the
//!   receiver; they are recognised by that source address and dropped (python-can
//!   peers all send from the group port, so they are never mistaken for us).
//!
//! Multicast safety: without an interface in the URL, both sockets use
//! 127.0.0.1 (multicast interface, membership) and TTL 0, so no datagram can
//! leave the host whatever the routing table says.

pub mod sys;
pub mod wire;

use crate::stats::Counters;
use crate::{BusError, OpenOptions, Packing, UdpConfig};
use evsil_dbc::{CanFrame, Origin, RxFrame, Timestamp};
use socket2::{Domain, Protocol, Socket, Type};
use std::cell::RefCell;
use std::io;
use std::net::{SocketAddr, SocketAddrV4, UdpSocket};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use tokio::io::unix::AsyncFd;

/// python-can reads at most this many bytes per datagram (`max_buffer`).
const MAX_DATAGRAM: usize = 4096;

/// A send's datagrams, encoded one after the other in `bytes`.
struct Scratch {
    bytes: Vec<u8>,
    /// Each datagram's end in `bytes` and the frames in it.
    datagrams: Vec<(usize, u64)>,
}

thread_local! {
    // Encoding scratch for the sending thread: no allocation per frame once warm.
    static SCRATCH: RefCell<Scratch> = const { RefCell::new(Scratch { bytes: Vec::new(), datagrams: Vec::new() }) };
}

/// The least step between two send stamps of one socket, in nanoseconds:
/// above the resolution of python-can's float64 seconds (about 240 ns now),
/// so the stamps stay distinct and in order through the wire.
const STAMP_STEP_NS: u64 = 1_000;

/// The `timestamp` each sent message carries: the wall-clock time of the
/// send, but always at least [`STAMP_STEP_NS`] after the socket's previous
/// one (frames of one send, a clock step back). A receiver can then put one
/// sender's frames back into the order sent when the kernel delivered them
/// out of order (`evsil_node::protocol::order`). python-can's receivers
/// replace it with their receive time, so they see no difference. A frame is
/// stamped when it is encoded, just before its `sendmmsg`: threads sending on
/// clones of one sender at the same time may put stamps and wire in
/// different orders (a node sends each tick from one thread).
#[derive(Debug, Default)]
struct SendStamps {
    /// The last stamp, nanoseconds since the epoch.
    last: AtomicU64,
}

impl SendStamps {
    /// The next stamp, in python-can's seconds, for a frame sent at `now`.
    fn next(&self, now: Timestamp) -> f64 {
        let mut prev = self.last.load(Ordering::Relaxed);
        loop {
            let t = now.0.max(prev.saturating_add(STAMP_STEP_NS));
            match self.last.compare_exchange_weak(prev, t, Ordering::Relaxed, Ordering::Relaxed) {
                Ok(_) => return Timestamp(t).as_secs_f64(),
                Err(p) => prev = p,
            }
        }
    }
}

/// The sending half.
#[derive(Debug)]
pub(crate) struct UdpTx {
    sock: UdpSocket,
    dest: SocketAddrV4,
    packing: Packing,
    stamps: SendStamps,
    name: Arc<str>,
    counters: Arc<Counters>,
}

/// The receiving half. Datagrams are taken from the kernel up to
/// [`sys::RECV_BATCH`] at a time (one `recvmmsg`), and handed out one by one
/// from `pending`.
#[derive(Debug)]
pub(crate) struct UdpRx {
    sock: AsyncFd<UdpSocket>,
    /// The sender's own address: datagrams from it are our echoes.
    own: SocketAddrV4,
    /// Batched datagrams may hold several messages; python-can's hold one.
    packing: Packing,
    opts: OpenOptions,
    name: Arc<str>,
    counters: Arc<Counters>,
    /// [`sys::RECV_BATCH`] slots of [`MAX_DATAGRAM`] bytes.
    buf: Box<[u8]>,
    /// What the last `recvmmsg` put in the slots.
    pending: Box<[sys::Received; sys::RECV_BATCH]>,
    /// Slots received, and the next one to hand out.
    filled: usize,
    next: usize,
    /// Where the next message starts in slot `next` (batched datagrams).
    at: usize,
    /// Said once: datagrams that look batched reach a per-frame receiver.
    hinted_batch: std::cell::Cell<bool>,
}

const NO_DATAGRAM: sys::Received =
    sys::Received { len: 0, truncated: false, source: None, kernel_time_ns: None };

/// Opens both sockets. Needs a tokio runtime (the receiver registers with its reactor).
pub(crate) fn open(
    cfg: &UdpConfig,
    opts: &OpenOptions,
    name: Arc<str>,
    counters: Arc<Counters>,
) -> Result<(UdpTx, UdpRx, String), BusError> {
    let bus = name.to_string();
    let io = |what: &'static str| {
        let bus = bus.clone();
        move |e: io::Error| BusError::io(&bus, what, e)
    };
    let iface = cfg.iface_addr();

    // Receiver.
    let rx = Socket::new(Domain::IPV4, Type::DGRAM.nonblocking().cloexec(), Some(Protocol::UDP))
        .map_err(io("create receive socket"))?;
    rx.set_reuse_address(true).map_err(io("SO_REUSEADDR"))?;
    rx.set_reuse_port(true).map_err(io("SO_REUSEPORT"))?;
    // Only the groups this socket joined, not every group any socket on the host joined.
    rx.set_multicast_all_v4(false).map_err(io("IP_MULTICAST_ALL"))?;
    let rcvbuf = sys::grow_recv_buffer(rx.as_raw_fd(), opts.recv_buffer_bytes).map_err(io("SO_RCVBUF"))?;
    sys::enable_timestamps(rx.as_raw_fd()).map_err(io("SO_TIMESTAMPNS"))?;
    rx.bind(&SocketAddr::V4(SocketAddrV4::new(cfg.group, cfg.port)).into())
        .map_err(io("bind the group port"))?;
    rx.join_multicast_v4(&cfg.group, &iface).map_err(|e| {
        BusError::io(&bus, if cfg.is_loopback() { "join the group on loopback" } else { "join the group" }, e)
    })?;

    // Sender.
    let tx = Socket::new(Domain::IPV4, Type::DGRAM.nonblocking().cloexec(), Some(Protocol::UDP))
        .map_err(io("create send socket"))?;
    tx.set_multicast_if_v4(&iface).map_err(io("IP_MULTICAST_IF"))?;
    tx.set_multicast_ttl_v4(cfg.ttl()).map_err(io("IP_MULTICAST_TTL"))?;
    tx.set_multicast_loop_v4(true).map_err(io("IP_MULTICAST_LOOP"))?;
    tx.bind(&SocketAddr::V4(SocketAddrV4::new(iface, 0)).into()).map_err(io("bind the send socket"))?;
    let own = match tx.local_addr().map_err(io("local address of the send socket"))?.as_socket() {
        Some(SocketAddr::V4(a)) => a,
        _ => return Err(BusError::io(&bus, "local address of the send socket", io::ErrorKind::Other.into())),
    };
    // The sender never reads: keep its (unused) receive queue small.
    let _ = tx.set_recv_buffer_size(4096);

    // Our own datagrams come back by multicast loop: drop them in the kernel
    // if asked (the check in `classify` stays for a kernel that refuses).
    if opts.drop_own_echoes_in_kernel {
        if let Err(e) = sys::drop_own_datagrams(rx.as_raw_fd(), own) {
            tracing::debug!(bus = %bus, error = %e, "no kernel filter for own echoes; dropped in user space");
        }
    }
    let rx_std: UdpSocket = rx.into();
    let rx_async = crate::register(rx_std, &bus)?;
    let desc = format!("{bus} via {iface}, ttl {}", cfg.ttl());
    tracing::debug!(bus = %bus, own = %own, rcvbuf, "UDP bus open");
    let dest = SocketAddrV4::new(cfg.group, cfg.port);
    Ok((
        UdpTx {
            sock: tx.into(),
            dest,
            packing: cfg.packing,
            stamps: SendStamps::default(),
            name: name.clone(),
            counters: counters.clone(),
        },
        UdpRx {
            sock: rx_async,
            own,
            packing: cfg.packing,
            opts: opts.clone(),
            name,
            counters,
            buf: vec![0u8; MAX_DATAGRAM * sys::RECV_BATCH].into(),
            pending: Box::new([NO_DATAGRAM; sys::RECV_BATCH]),
            filled: 0,
            next: 0,
            at: 0,
            hinted_batch: std::cell::Cell::new(false),
        },
        desc,
    ))
}

impl UdpTx {
    fn fail(&self, e: io::Error, frames: u64) -> BusError {
        self.counters.send_failed(&self.name, e, frames)
    }

    /// Sends one frame; never blocks.
    pub(crate) fn send(&self, frame: &CanFrame) -> Result<(), BusError> {
        let ts = self.stamps.next(Timestamp::now());
        let r = SCRATCH.with(|s| {
            let buf = &mut s.borrow_mut().bytes;
            buf.clear();
            wire::encode(frame, ts, None, buf);
            self.sock.send_to(buf, self.dest)
        });
        match r {
            Ok(_) => {
                Counters::inc(&self.counters.sent);
                Ok(())
            }
            Err(e) => Err(self.fail(e, 1)),
        }
    }

    /// Sends frames in order with `sendmmsg`; never blocks: one datagram
    /// per frame, or as few as hold them when batched ([`Packing::Batch`]).
    /// On an error the frames not yet sent are dropped (and counted).
    pub(crate) fn send_batch(&self, frames: &[CanFrame]) -> Result<(), BusError> {
        if frames.is_empty() {
            return Ok(());
        }
        let now = Timestamp::now();
        SCRATCH.with(|s| {
            let mut s = s.borrow_mut();
            let Scratch { bytes, datagrams } = &mut *s;
            bytes.clear();
            datagrams.clear();
            // Where the last datagram starts in `bytes`.
            let mut last_start = 0usize;
            for f in frames {
                let before = bytes.len();
                wire::encode(f, self.stamps.next(now), None, bytes);
                let joins = self.packing == Packing::Batch
                    && before > last_start
                    && bytes.len() - last_start <= MAX_DATAGRAM;
                match datagrams.last_mut() {
                    Some((end, n)) if joins => {
                        *end = bytes.len();
                        *n += 1;
                    }
                    _ => {
                        last_start = before;
                        datagrams.push((bytes.len(), 1));
                    }
                }
            }
            let total: u64 = datagrams.iter().map(|d| d.1).sum();
            let (mut done, mut sent) = (0usize, 0u64);
            while done < datagrams.len() {
                let from = done.checked_sub(1).and_then(|i| datagrams.get(i)).map_or(0, |d| d.0);
                let rest = datagrams.get(done..).unwrap_or(&[]);
                let slices = rest.iter().scan(from, |start, &(end, _)| {
                    let d = bytes.get(*start..end).unwrap_or(&[]);
                    *start = end;
                    Some(d)
                });
                match sys::send_many(self.sock.as_raw_fd(), Some(self.dest), slices) {
                    Ok(0) => return Err(self.fail(io::ErrorKind::WouldBlock.into(), total - sent)),
                    Ok(n) => {
                        let frames: u64 = rest.iter().take(n).map(|d| d.1).sum();
                        done += n;
                        sent += frames;
                        Counters::add(&self.counters.sent, frames);
                    }
                    Err(e) => return Err(self.fail(e, total - sent)),
                }
            }
            Ok(())
        })
    }
}

impl UdpRx {
    /// Turns the message at `at` in slot `i` into a frame, or counts why not.
    /// Also says where the slot's next message starts, if it has one (a
    /// batched datagram); `None` when the slot is done.
    fn classify(&self, i: usize, at: usize) -> (Option<RxFrame>, Option<usize>) {
        let Some(r) = self.pending.get(i).copied() else { return (None, None) };
        if r.source == Some(self.own) {
            Counters::inc(&self.counters.own_echoes);
            return (None, None);
        }
        if r.truncated {
            Counters::inc(&self.counters.malformed);
            return (None, None);
        }
        let start = i * MAX_DATAGRAM;
        let bytes = self.buf.get(start..start + r.len).unwrap_or(&[]);
        let (decoded, more) = match self.packing {
            Packing::Frame => (wire::decode(bytes), None),
            Packing::Batch => {
                let rest = bytes.get(at..).unwrap_or(&[]);
                let (decoded, used) = wire::decode_next(rest);
                (decoded, Some(at + used).filter(|&next| next < bytes.len()))
            }
        };
        let frame = match decoded {
            Ok(w) => {
                if !self.opts.accepts(&w.frame) {
                    Counters::inc(&self.counters.filtered);
                    return (None, more);
                }
                Counters::inc(&self.counters.received);
                let timestamp = r.kernel_time_ns.map(Timestamp).unwrap_or_else(Timestamp::now);
                let origin = r.source.map_or(Origin::UNKNOWN, Origin::udp);
                // python-can's default 0.0 (and junk) is no stamp at all.
                let sent = w.timestamp.filter(|t| t.is_finite() && *t > 0.0).map(Timestamp::from_secs_f64);
                Some(RxFrame { origin, sent, ..RxFrame::new(timestamp, w.frame) })
            }
            Err(wire::WireError::CanFd) => {
                Counters::inc(&self.counters.unsupported);
                None
            }
            Err(e) => {
                Counters::inc(&self.counters.malformed);
                tracing::trace!(bus = %self.name, error = %e, "datagram skipped");
                if self.packing == Packing::Frame && !self.hinted_batch.get() && wire::is_batch(bytes) {
                    self.hinted_batch.set(true);
                    tracing::warn!(
                        bus = %self.name,
                        "datagrams with several python-can messages are counted as malformed: a batched \
                         sender is on this group; read it as udp+batch:GROUP:PORT"
                    );
                }
                None
            }
        };
        (frame, more)
    }

    /// The next frame of the datagrams already taken from the kernel.
    fn next_pending(&mut self) -> Option<RxFrame> {
        while self.next < self.filled {
            let (frame, more) = self.classify(self.next, self.at);
            match more {
                Some(at) => self.at = at,
                None => {
                    self.next += 1;
                    self.at = 0;
                }
            }
            if frame.is_some() {
                return frame;
            }
        }
        None
    }

    fn refill(
        fd: std::os::fd::RawFd,
        buf: &mut [u8],
        pending: &mut [sys::Received; sys::RECV_BATCH],
    ) -> io::Result<usize> {
        sys::recv_many(fd, buf, MAX_DATAGRAM, pending)
    }

    /// Waits for the next frame from a peer. Cancel-safe: the only await is
    /// the readiness wait; datagrams taken from the kernel stay in `pending`.
    pub(crate) async fn recv(&mut self) -> Result<RxFrame, BusError> {
        loop {
            if let Some(f) = self.next_pending() {
                return Ok(f);
            }
            let mut guard = self.sock.readable().await.map_err(|e| BusError::io(&self.name, "wait", e))?;
            let (buf, pending) = (&mut self.buf, &mut self.pending);
            let got = guard.try_io(|s| Self::refill(s.get_ref().as_raw_fd(), buf, pending));
            match got {
                Ok(Ok(n)) => {
                    // Fewer than asked for: the queue is empty now, so the next
                    // wait goes to the reactor instead of ending in EAGAIN (tokio
                    // keeps a readiness that arrived in the meantime).
                    if n < sys::RECV_BATCH {
                        guard.clear_ready();
                    }
                    self.filled = n;
                    self.next = 0;
                    self.at = 0;
                }
                Ok(Err(e)) if e.kind() == io::ErrorKind::Interrupted => {}
                Ok(Err(e)) => return Err(BusError::io(&self.name, "receive", e)),
                Err(_would_block) => {}
            }
        }
    }

    /// The next frame already queued, without waiting (and without the runtime).
    pub(crate) fn try_recv(&mut self) -> Result<Option<RxFrame>, BusError> {
        loop {
            if let Some(f) = self.next_pending() {
                return Ok(Some(f));
            }
            match Self::refill(self.sock.get_ref().as_raw_fd(), &mut self.buf, &mut self.pending) {
                Ok(n) => {
                    self.filled = n;
                    self.next = 0;
                    self.at = 0;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(BusError::io(&self.name, "receive", e)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::{Bus, BusUrl, OpenOptions, Packing, UdpConfig};
    use evsil_dbc::{CanFrame, CanId};
    use std::net::Ipv4Addr;
    use std::time::Duration;

    /// Up to `n` frames, each within 5 s (fewer if the bus falls silent).
    async fn take(rx: &mut crate::BusRx, n: usize) -> Result<Vec<evsil_dbc::RxFrame>, crate::BusError> {
        let mut got = Vec::new();
        while got.len() < n {
            match tokio::time::timeout(Duration::from_secs(5), rx.recv()).await {
                Ok(f) => got.push(f?),
                Err(_) => break,
            }
        }
        Ok(got)
    }

    /// [`take`]'s frames without their receive data.
    async fn frames_of(rx: &mut crate::BusRx, n: usize) -> Result<Vec<CanFrame>, crate::BusError> {
        Ok(take(rx, n).await?.into_iter().map(|f| f.frame).collect())
    }

    /// A group and port of this test process alone.
    fn private_url(test: u8) -> BusUrl {
        let pid = std::process::id();
        BusUrl::Udp(UdpConfig {
            group: Ipv4Addr::new(239, 254, (pid >> 8) as u8, (pid as u8).wrapping_add(test)),
            port: 30_000 + (pid % 10_000) as u16 + u16::from(test),
            ..UdpConfig::default()
        })
    }

    #[test]
    fn kernel_echo_filter_drops_own_datagrams_only_and_batches_arrive_whole(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        rt.block_on(async {
            let url = private_url(1);
            let filtered = OpenOptions { drop_own_echoes_in_kernel: true, ..OpenOptions::default() };
            let (a_tx, mut a_rx) = Bus::open_with(&url, &filtered)?.split();
            let (b_tx, mut b_rx) = Bus::open_with(&url, &OpenOptions::default())?.split();
            // More than one recvmmsg batch, in one sendmmsg.
            let frames: Vec<CanFrame> = (0..100u16)
                .map(|i| CanFrame::new(CanId::Standard(0x100 + i), &i.to_le_bytes()))
                .collect::<Result<_, _>>()?;
            a_tx.send_batch(&frames)?;
            let got = frames_of(&mut b_rx, frames.len()).await?;
            assert_eq!(got, frames, "B receives A's batch complete and in order");
            // A's own datagrams never reached its receiver: nothing queued, nothing counted.
            tokio::time::sleep(Duration::from_millis(50)).await;
            assert_eq!(a_rx.try_recv()?, None);
            assert_eq!((a_rx.stats().own_echoes, a_rx.stats().received), (0, 0));
            // B's echoes are dropped (and counted) in user space as before.
            assert_eq!(b_rx.try_recv()?, None);
            // And B's frames still reach A through the filter.
            b_tx.send_batch(&frames[..3])?;
            let back = frames_of(&mut a_rx, 3).await?;
            assert_eq!(back, frames[..3]);
            assert_eq!(b_rx.try_recv()?, None);
            assert_eq!(b_rx.stats().own_echoes, 3);
            Ok(())
        })
    }

    #[test]
    fn batched_sends_arrive_whole_in_as_few_datagrams_as_hold_them() -> Result<(), Box<dyn std::error::Error>>
    {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        rt.block_on(async {
            let BusUrl::Udp(plain) = private_url(2) else { return Err("not a UDP URL".into()) };
            let batched = BusUrl::Udp(UdpConfig { packing: Packing::Batch, ..plain });
            let (a_tx, _a_rx) = Bus::open(&batched)?.split();
            let (_, mut b_rx) = Bus::open(&batched)?.split();
            // A receiver of python-can's packing on the same group (as python-can itself).
            let (c_tx, mut c_rx) = Bus::open(&BusUrl::Udp(plain))?.split();
            let frames: Vec<CanFrame> = (0..100u16)
                .map(|i| CanFrame::new(CanId::Standard(0x100 + i), &[i as u8; 8]))
                .collect::<Result<_, _>>()?;
            // The datagrams the batch needs: messages while they fit python-can's 4096 bytes.
            let mut datagrams = 0u64;
            let mut room = 0usize;
            for f in &frames {
                let mut one = Vec::new();
                super::wire::encode(f, 0.0, None, &mut one);
                if one.len() > room {
                    datagrams += 1;
                    room = super::MAX_DATAGRAM;
                }
                room -= one.len();
            }
            assert!((2..10).contains(&datagrams), "{datagrams} datagrams");
            a_tx.send_batch(&frames)?;
            let got = take(&mut b_rx, frames.len()).await?;
            assert_eq!(got.iter().map(|f| f.frame).collect::<Vec<_>>(), frames, "whole and in order");
            // Each frame carries its own send stamp, later than the one before, though sent in
            // one call and received with one time per datagram.
            let sent: Vec<_> = got.iter().map(|f| f.sent).collect();
            assert!(sent.iter().all(Option::is_some), "{sent:?}");
            assert!(sent.windows(2).all(|w| w[0] < w[1]), "{sent:?}");
            assert_eq!((a_tx.stats().sent, b_rx.stats().received, b_rx.stats().malformed), (100, 100, 0));
            // The frames of one datagram share its receive time: as many times as datagrams.
            let mut times: Vec<_> = got.iter().map(|f| f.timestamp).collect();
            times.dedup();
            assert!(times.len() as u64 <= datagrams, "{} receive times", times.len());
            // python-can's packing cannot read a batch: each datagram is counted once as malformed.
            tokio::time::sleep(Duration::from_millis(50)).await;
            assert_eq!(c_rx.try_recv()?, None);
            assert_eq!(c_rx.stats().malformed, datagrams);
            // One frame per datagram (as python-can sends) reaches a batched receiver.
            c_tx.send_batch(&frames[..3])?;
            let back = frames_of(&mut b_rx, 3).await?;
            assert_eq!(back, frames[..3]);
            Ok(())
        })
    }

    #[test]
    fn a_batched_receiver_keeps_its_place_across_refills_and_broken_messages(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        rt.block_on(async {
            let BusUrl::Udp(plain) = private_url(3) else { return Err("not a UDP URL".into()) };
            let cfg = UdpConfig { packing: Packing::Batch, ..plain };
            let batched = BusUrl::Udp(cfg);
            let (a_tx, _a_rx) = Bus::open(&batched)?.split();
            let (_, mut b_rx) = Bus::open(&batched)?.split();
            // More datagrams than one recvmmsg takes (RECV_BATCH), three frames in each.
            let sends = super::sys::RECV_BATCH + 8;
            let mut want = Vec::new();
            for k in 0..sends {
                let tick: Vec<CanFrame> = (0..3u16)
                    .map(|i| CanFrame::new(CanId::Standard(0x100 + i), &(k as u32).to_le_bytes()))
                    .collect::<Result<_, _>>()?;
                a_tx.send_batch(&tick)?;
                want.extend(tick);
            }
            // A datagram with a broken message between two good ones: the first is read, the
            // rest of that datagram is lost (counted once), the next datagram is read again.
            let good = |id: u16| -> Result<Vec<u8>, Box<dyn std::error::Error>> {
                let mut v = Vec::new();
                super::wire::encode(&CanFrame::new(CanId::Standard(id), &[id as u8])?, 0.0, None, &mut v);
                Ok(v)
            };
            let raw = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::DGRAM, None)?;
            raw.set_multicast_if_v4(&cfg.iface_addr())?;
            raw.set_multicast_ttl_v4(0)?;
            raw.bind(&std::net::SocketAddr::from((cfg.iface_addr(), 0)).into())?;
            let dest: socket2::SockAddr = std::net::SocketAddr::from((cfg.group, cfg.port)).into();
            let mut broken = good(0x301)?;
            broken.extend_from_slice(&[0xC1, 0xC1]);
            broken.extend(good(0x302)?);
            raw.send_to(&broken, &dest)?;
            raw.send_to(&good(0x303)?, &dest)?;
            want.push(CanFrame::new(CanId::Standard(0x301), &[0x01])?);
            want.push(CanFrame::new(CanId::Standard(0x303), &[0x03])?);
            // Take them alternately without waiting and waiting, in the middle of datagrams.
            let mut got = Vec::new();
            while got.len() < want.len() {
                if got.len() % 2 == 0 {
                    if let Some(f) = b_rx.try_recv()? {
                        got.push(f.frame);
                        continue;
                    }
                }
                match tokio::time::timeout(Duration::from_secs(5), b_rx.recv()).await {
                    Ok(f) => got.push(f?.frame),
                    Err(_) => break,
                }
            }
            assert_eq!(got, want);
            assert_eq!(b_rx.stats().malformed, 1);
            assert_eq!(b_rx.try_recv()?, None);
            Ok(())
        })
    }

    #[test]
    fn send_stamps_rise_through_the_wire_whatever_the_clock_does() -> Result<(), super::wire::WireError> {
        use evsil_dbc::Timestamp;
        let stamps = super::SendStamps::default();
        let frame = CanFrame::remote(CanId::Standard(0x120), 0);
        // A burst at one instant, a clock that steps back by a second, then forward again.
        let now = Timestamp::from_secs_f64(1_790_000_000.0);
        let clock = (0..500).map(|_| now).chain((0..500).map(|_| Timestamp(now.0 - 1_000_000_000)));
        let mut last = Timestamp(0);
        for (i, t) in clock.chain([Timestamp(now.0 + 60_000_000_000)]).enumerate() {
            let mut bytes = Vec::new();
            super::wire::encode(&frame, stamps.next(t), None, &mut bytes);
            let Some(back) = super::wire::decode(&bytes)?.timestamp.map(Timestamp::from_secs_f64) else {
                panic!("stamp {i} lost")
            };
            assert!(back > last, "stamp {i}: {back:?} after {last:?}");
            assert!(back >= t || i < 1000, "the clock's time when it is ahead");
            last = back;
        }
        Ok(())
    }
}
