//! SocketCAN through the `socketcan` crate: one raw CAN socket shared by the
//! two halves (the kernel does not loop a socket's own frames back to it, so
//! there are no echoes to skip), kernel receive times (`SO_TIMESTAMPNS`),
//! kernel ID filters (`CAN_RAW_FILTER`) and, when asked, error frames
//! (`CAN_RAW_ERR_FILTER`).

use crate::filter::{CAN_EFF_FLAG, CAN_ERR_FLAG, CAN_ERR_MASK, CAN_RTR_FLAG};
use crate::stats::Counters;
use crate::{BusError, OpenOptions};
use evsil_dbc::{CanFrame, CanId, FrameKind, RxFrame, Timestamp};
use socketcan::frame::AsPtr;
use socketcan::{CanFilter, EmbeddedFrame, Frame, Socket, SocketOptions};
use std::io;
use std::os::fd::AsRawFd;
use std::sync::Arc;
use std::time::UNIX_EPOCH;
use tokio::io::unix::AsyncFd;

/// The shared socket.
type Shared = Arc<AsyncFd<socketcan::CanSocket>>;

/// The sending half.
#[derive(Debug)]
pub(crate) struct CanTx {
    sock: Shared,
    name: Arc<str>,
    counters: Arc<Counters>,
}

/// The receiving half.
#[derive(Debug)]
pub(crate) struct CanRx {
    sock: Shared,
    opts: OpenOptions,
    name: Arc<str>,
    counters: Arc<Counters>,
}

/// `socket(AF_CAN, SOCK_RAW, CAN_RAW)` as a probe: distinguishes "the kernel
/// has no CAN" from "the interface is missing", which `socketcan` reports in
/// the other order (it looks the interface up first).
fn probe_af_can() -> Result<(), BusError> {
    // SAFETY: plain socket(2) call; the descriptor is closed right away.
    let fd = unsafe { libc::socket(libc::AF_CAN, libc::SOCK_RAW | libc::SOCK_CLOEXEC, libc::CAN_RAW) };
    if fd < 0 {
        let e = io::Error::last_os_error();
        return match e.raw_os_error() {
            Some(libc::EAFNOSUPPORT) | Some(libc::EPROTONOSUPPORT) => Err(BusError::NoCanSupport),
            _ => Err(BusError::io("socketcan", "create a CAN socket", e)),
        };
    }
    // SAFETY: fd is ours and open.
    unsafe { libc::close(fd) };
    Ok(())
}

/// Maps an error from opening or binding to the messages users can act on.
fn open_error(iface: &str, e: io::Error) -> BusError {
    match e.raw_os_error() {
        Some(libc::EAFNOSUPPORT) | Some(libc::EPROTONOSUPPORT) => BusError::NoCanSupport,
        Some(libc::ENODEV) | Some(libc::ENXIO) => BusError::NoSuchInterface { iface: iface.to_string() },
        Some(libc::EINVAL) | Some(libc::ENETDOWN) => BusError::NotCan {
            iface: iface.to_string(),
            reason: format!("{e} (is it a CAN interface, and up? ip link set {iface} up)"),
        },
        _ => BusError::io(&format!("socketcan:{iface}"), "open", e),
    }
}

/// Opens the interface. Needs a tokio runtime.
pub(crate) fn open(
    iface: &str,
    opts: &OpenOptions,
    name: Arc<str>,
    counters: Arc<Counters>,
) -> Result<(CanTx, CanRx, String), BusError> {
    probe_af_can()?;
    if !crate::url::interface_exists(iface) {
        return Err(BusError::NoSuchInterface { iface: iface.to_string() });
    }
    let sock = socketcan::CanSocket::open(iface).map_err(|e| open_error(iface, e))?;
    let bus = name.to_string();
    let io = |what: &'static str| {
        let bus = bus.clone();
        move |e: io::Error| BusError::io(&bus, what, e)
    };
    sock.set_nonblocking(true).map_err(io("set non-blocking"))?;
    sock.set_recv_timestamp(true).map_err(io("SO_TIMESTAMPNS"))?;
    if !opts.filters.is_empty() {
        let filters: Vec<CanFilter> = opts
            .filters
            .iter()
            .map(|f| {
                let (id, mask) = f.to_kernel();
                CanFilter::new(id, mask)
            })
            .collect();
        sock.set_filters(&filters).map_err(io("CAN_RAW_FILTER"))?;
    }
    if opts.error_frames {
        sock.set_error_filter_accept_all().map_err(io("CAN_RAW_ERR_FILTER"))?;
    }
    let rcvbuf = crate::udp::sys::grow_recv_buffer(sock.as_raw_fd(), opts.recv_buffer_bytes)
        .map_err(io("SO_RCVBUF"))?;
    let sock = crate::register(sock, &bus)?;
    tracing::debug!(bus = %bus, rcvbuf, "SocketCAN bus open");
    let sock = Arc::new(sock);
    let desc = format!(
        "{bus} (kernel timestamps{}{})",
        if opts.filters.is_empty() { String::new() } else { format!(", {} ID filters", opts.filters.len()) },
        if opts.error_frames { ", error frames" } else { "" }
    );
    Ok((
        CanTx { sock: sock.clone(), name: name.clone(), counters: counters.clone() },
        CanRx { sock, opts: opts.clone(), name, counters },
        desc,
    ))
}

thread_local! {
    // The sending thread's frames in the kernel's layout: no allocation per send once warm.
    static RAW: std::cell::RefCell<Vec<socketcan::CanFrame>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// The error for a frame SocketCAN cannot carry.
fn unsupported_frame(bus: &str, frame: &CanFrame) -> BusError {
    BusError::Unsupported {
        bus: bus.to_string(),
        frame: frame.to_string(),
        reason: "not representable as a SocketCAN frame",
    }
}

/// The kernel's `can_frame` for one of ours.
pub(crate) fn to_socketcan(frame: &CanFrame) -> Option<socketcan::CanFrame> {
    let id: socketcan::Id = match frame.id() {
        CanId::Standard(s) => socketcan::StandardId::new(s)?.into(),
        CanId::Extended(e) => socketcan::ExtendedId::new(e)?.into(),
    };
    match frame.kind() {
        FrameKind::Data => socketcan::CanFrame::new(id, frame.data()),
        FrameKind::Remote => socketcan::CanFrame::new_remote(id, frame.len()),
        FrameKind::Error => socketcan::CanErrorFrame::new_error(frame.id().raw(), frame.data())
            .ok()
            .map(socketcan::CanFrame::Error),
    }
}

/// Ours for a `can_id` word (with its EFF/RTR/ERR flags), DLC and payload.
pub(crate) fn from_id_word(word: u32, dlc: usize, data: &[u8]) -> Option<CanFrame> {
    if word & CAN_ERR_FLAG != 0 {
        let mut d = [0u8; 8];
        let n = data.len().min(8);
        d.get_mut(..n)?.copy_from_slice(data.get(..n)?);
        return Some(CanFrame::error(word & CAN_ERR_MASK, d));
    }
    let id = if word & CAN_EFF_FLAG != 0 {
        CanId::extended(word & 0x1FFF_FFFF)?
    } else {
        CanId::standard((word & 0x7FF) as u16)?
    };
    if word & CAN_RTR_FLAG != 0 {
        return Some(CanFrame::remote(id, dlc.min(8) as u8));
    }
    CanFrame::new(id, data.get(..dlc.min(data.len()))?).ok()
}

fn from_socketcan(f: &socketcan::CanFrame) -> Option<CanFrame> {
    from_id_word(f.id_word(), f.dlc(), f.data())
}

impl CanTx {
    /// Writes one frame; never blocks. A full TX queue (`ENOBUFS`, `EAGAIN`)
    /// drops the frame.
    pub(crate) fn send(&self, frame: &CanFrame) -> Result<(), BusError> {
        let Some(f) = to_socketcan(frame) else {
            Counters::inc(&self.counters.send_errors);
            return Err(unsupported_frame(&self.name, frame));
        };
        match self.sock.get_ref().write_frame(&f) {
            Ok(()) => {
                Counters::inc(&self.counters.sent);
                Ok(())
            }
            Err(e) => Err(self.fail(e, 1)),
        }
    }

    /// Writes frames in order with `sendmmsg`, never blocking: one system
    /// call for a tick's frames instead of one `write` each, and the frames
    /// enter the kernel's receive path together, on one CPU, which leaves
    /// less room for the kernel to reorder them on their way to the other
    /// sockets (see `evsil_node::protocol::order`). Stops at the first error
    /// and counts the rest as dropped.
    pub(crate) fn send_batch(&self, frames: &[CanFrame]) -> Result<(), BusError> {
        RAW.with(|raw| {
            let mut raw = raw.borrow_mut();
            raw.clear();
            // Up to the first frame SocketCAN cannot carry: those before it are sent.
            let unsupported = frames.iter().position(|f| match to_socketcan(f) {
                Some(r) => {
                    raw.push(r);
                    false
                }
                None => true,
            });
            let mut done = 0usize;
            while done < raw.len() {
                let rest = raw.get(done..).unwrap_or(&[]);
                // SAFETY: the crate builds its frames from a zeroed `can_frame` (its
                // `as_bytes` contract): every byte of each is initialised.
                let bytes = rest.iter().map(|f| unsafe { f.as_bytes() });
                let dropped = (frames.len() - done) as u64;
                match crate::udp::sys::send_many(self.sock.get_ref().as_raw_fd(), None, bytes) {
                    Ok(0) => return Err(self.fail(io::ErrorKind::WouldBlock.into(), dropped)),
                    Ok(n) => {
                        done += n;
                        Counters::add(&self.counters.sent, n as u64);
                    }
                    Err(e) => return Err(self.fail(e, dropped)),
                }
            }
            match unsupported.and_then(|i| frames.get(i).map(|f| (i, f))) {
                Some((i, f)) => {
                    Counters::add(&self.counters.send_errors, (frames.len() - i) as u64);
                    Err(unsupported_frame(&self.name, f))
                }
                None => Ok(()),
            }
        })
    }

    fn fail(&self, e: io::Error, frames: u64) -> BusError {
        self.counters.send_failed(&self.name, e, frames)
    }
}

impl CanRx {
    fn classify(
        &self,
        r: io::Result<(socketcan::CanFrame, socketcan::CanTimestamps)>,
    ) -> io::Result<Option<RxFrame>> {
        match r {
            Ok((f, ts)) => {
                let Some(frame) = from_socketcan(&f) else {
                    Counters::inc(&self.counters.malformed);
                    return Ok(None);
                };
                if !self.opts.accepts(&frame) {
                    Counters::inc(&self.counters.filtered);
                    return Ok(None);
                }
                let timestamp = ts
                    .socket
                    .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
                    .map(|d| Timestamp(d.as_nanos() as u64))
                    .unwrap_or_else(Timestamp::now);
                Counters::inc(&self.counters.received);
                Ok(Some(RxFrame::new(timestamp, frame)))
            }
            // A read of another size than a classic frame (the crate's check).
            Err(e) if e.kind() == io::ErrorKind::InvalidData => {
                Counters::inc(&self.counters.malformed);
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    /// Waits for the next frame.
    pub(crate) async fn recv(&mut self) -> Result<RxFrame, BusError> {
        loop {
            let mut guard = self.sock.readable().await.map_err(|e| BusError::io(&self.name, "wait", e))?;
            match guard.try_io(|s| s.get_ref().read_frame_with_timestamps()) {
                Ok(r) => match self.classify(r) {
                    Ok(Some(f)) => return Ok(f),
                    Ok(None) => {}
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(BusError::io(&self.name, "receive", e)),
                },
                Err(_would_block) => {}
            }
        }
    }

    /// The next frame already queued, without waiting.
    pub(crate) fn try_recv(&mut self) -> Result<Option<RxFrame>, BusError> {
        loop {
            match self.classify(self.sock.get_ref().read_frame_with_timestamps()) {
                Ok(Some(f)) => return Ok(Some(f)),
                Ok(None) => {}
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(BusError::io(&self.name, "receive", e)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use evsil_dbc::FrameError;

    #[test]
    fn frames_convert_both_ways() -> Result<(), FrameError> {
        let frames = [
            CanFrame::new(CanId::Standard(0x120), &[1, 2, 3])?,
            CanFrame::new(CanId::Extended(0x1ABC_DEF0), &[0xFF; 8])?,
            CanFrame::new(CanId::Standard(0), &[])?,
            CanFrame::remote(CanId::Standard(0x7FF), 4),
            CanFrame::remote(CanId::Extended(0x100), 0),
            CanFrame::error(0x04, [0, 4, 0, 0, 0, 0, 0, 0]),
        ];
        for f in frames {
            let s = to_socketcan(&f);
            assert!(s.is_some(), "{f} not convertible");
            if let Some(s) = s {
                assert_eq!(from_socketcan(&s), Some(f));
            }
        }
        // Kernel error frames: CAN_ERR_FLAG | class, no EFF flag.
        assert_eq!(from_id_word(0x2000_0040, 8, &[0; 8]), Some(CanFrame::error(0x40, [0; 8])));
        assert_eq!(from_id_word(0x4000_0123, 2, &[]), Some(CanFrame::remote(CanId::Standard(0x123), 2)));
        Ok(())
    }

    #[test]
    fn missing_can_support_or_interface_is_explained() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build();
        let Ok(rt) = rt else { return };
        let _g = rt.enter();
        let r =
            open("evsilnope0", &OpenOptions::default(), "socketcan:evsilnope0".into(), Default::default());
        match r {
            Err(BusError::NoCanSupport) => {
                // Inside the VM the kernel has CAN: there the interface must be what is missing.
                assert!(std::env::var_os("EVSIL_VM").is_none(), "EVSIL_VM is set but AF_CAN was refused");
                let msg = BusError::NoCanSupport.to_string();
                assert!(msg.contains("no CAN support") && msg.contains("--bus udp"), "{msg}");
            }
            Err(e @ BusError::NoSuchInterface { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.contains("evsilnope0 does not exist") && msg.contains("scripts/vcan-up.sh"),
                    "{msg}"
                );
            }
            other => panic!("expected a no-CAN or no-interface error, got {other:?}"),
        }
    }
}

/// Tests on a real vcan0 (inside `scripts/vm-test.sh`, or a host with
/// `scripts/vcan-up.sh vcan0`). Where vcan0 does not exist they are skipped,
/// except in the VM (`EVSIL_VM=1`), where vcan0 always exists and its absence
/// is a failure. Tests run in parallel on one interface, so each receiver
/// filters on IDs of its own test (and only one test sends error frames); a
/// host's other vcan0 traffic cannot disturb them either.
#[cfg(test)]
mod vcan_tests {
    use crate::{Bus, BusRx, BusStats, BusTx, BusUrl, CanFrame, IdFilter, OpenOptions, RxFrame};
    use evsil_dbc::{CanId, FrameKind, Timestamp};
    use std::time::Duration;

    type TestResult = Result<(), Box<dyn std::error::Error>>;

    const IFACE: &str = "vcan0";
    /// How long a receiver waits for a frame that must come.
    const RECV_TIMEOUT: Duration = Duration::from_secs(5);

    fn vcan0() -> Option<BusUrl> {
        if crate::url::interface_exists(IFACE) {
            return Some(BusUrl::SocketCan { iface: IFACE.into() });
        }
        assert!(
            std::env::var_os("EVSIL_VM").is_none(),
            "EVSIL_VM is set (inside scripts/vm-test.sh) but {IFACE} does not exist"
        );
        eprintln!("skipped: no {IFACE} here (scripts/vcan-up.sh {IFACE}, or run in scripts/vm-test.sh)");
        None
    }

    fn rt() -> Result<tokio::runtime::Runtime, std::io::Error> {
        tokio::runtime::Builder::new_current_thread().enable_all().build()
    }

    fn open(url: &BusUrl, opts: &OpenOptions) -> Result<(BusTx, BusRx), crate::BusError> {
        Ok(Bus::open_with(url, opts)?.split())
    }

    fn only(ids: &[CanId]) -> OpenOptions {
        OpenOptions { filters: ids.iter().map(|&id| IdFilter::exact(id)).collect(), ..OpenOptions::default() }
    }

    async fn recv_n(rx: &mut BusRx, n: usize) -> Result<Vec<RxFrame>, crate::BusError> {
        let mut got = Vec::with_capacity(n);
        while got.len() < n {
            match tokio::time::timeout(RECV_TIMEOUT, rx.recv()).await {
                Ok(f) => got.push(f?),
                Err(_) => break,
            }
        }
        Ok(got)
    }

    /// Whatever is still queued a moment later (nothing, when a test is right).
    async fn stragglers(rx: &mut BusRx) -> Result<Vec<RxFrame>, crate::BusError> {
        tokio::time::sleep(Duration::from_millis(100)).await;
        let mut rest = Vec::new();
        rx.drain(&mut rest)?;
        Ok(rest)
    }

    #[test]
    fn vcan_round_trip_is_exact_for_every_frame_kind() -> TestResult {
        let Some(url) = vcan0() else { return Ok(()) };
        let rt = rt()?;
        rt.block_on(async {
            let (s, e) = (CanId::Standard(0x5A1), CanId::Extended(0x15A1_0001));
            let sent = vec![
                CanFrame::new(s, &[0xDE, 0xAD, 0xBE, 0xEF])?,
                CanFrame::new(e, &[1, 2, 3, 4, 5, 6, 7, 8])?,
                CanFrame::new(s, &[])?,
                CanFrame::remote(s, 3),
                CanFrame::remote(e, 0),
                CanFrame::new(e, &[0xFF])?,
            ];
            let (tx, mut tx_rx) = open(&url, &only(&[s, e]))?;
            let (_rx_tx, mut rx) = open(&url, &only(&[s, e]))?;
            tx.send_batch(&sent)?;
            let got: Vec<CanFrame> =
                recv_n(&mut rx, sent.len()).await?.into_iter().map(|f| f.frame).collect();
            assert_eq!(got, sent, "another socket on {IFACE} receives every kind of frame byte for byte");
            assert_eq!(stragglers(&mut rx).await?, vec![], "nothing more than was sent");
            // The kernel does not loop a socket's own frames back to it: no echo to skip.
            assert_eq!(stragglers(&mut tx_rx).await?, vec![], "the sender hears its own frames");
            let want_tx = BusStats { sent: sent.len() as u64, ..BusStats::default() };
            assert_eq!(tx.stats(), want_tx);
            let want_rx = BusStats { received: sent.len() as u64, ..BusStats::default() };
            assert_eq!(rx.stats(), want_rx);
            Ok(())
        })
    }

    #[test]
    fn vcan_batches_larger_than_one_sendmmsg_arrive_whole_and_in_order() -> TestResult {
        let Some(url) = vcan0() else { return Ok(()) };
        let rt = rt()?;
        rt.block_on(async {
            let id = CanId::Standard(0x5A2);
            // More than one sendmmsg takes (64), a data and a remote frame in turn.
            let sent: Vec<CanFrame> = (0..150u16)
                .map(|i| {
                    if i % 2 == 0 {
                        CanFrame::new(id, &i.to_le_bytes())
                    } else {
                        Ok(CanFrame::remote(id, 2))
                    }
                })
                .collect::<Result<_, _>>()?;
            let (tx, _) = open(&url, &only(&[id]))?;
            let (_, mut rx) = open(&url, &only(&[id]))?;
            tx.send_batch(&sent)?;
            let got: Vec<CanFrame> =
                recv_n(&mut rx, sent.len()).await?.into_iter().map(|f| f.frame).collect();
            assert_eq!(got, sent);
            assert_eq!(tx.stats(), BusStats { sent: 150, ..BusStats::default() });
            tx.send_batch(&[])?;
            assert_eq!(stragglers(&mut rx).await?, vec![]);
            Ok(())
        })
    }

    #[test]
    fn vcan_batch_stops_at_a_frame_socketcan_cannot_carry() -> TestResult {
        let Some(url) = vcan0() else { return Ok(()) };
        let rt = rt()?;
        rt.block_on(async {
            let id = CanId::Standard(0x5A3);
            let good = [CanFrame::new(id, &[1])?, CanFrame::new(id, &[2])?];
            // An 11-bit ID above 0x7FF: no `can_frame` holds it.
            let bad = CanFrame::new(CanId::Standard(0x800), &[3])?;
            let (tx, _) = open(&url, &only(&[id]))?;
            let (_, mut rx) = open(&url, &only(&[id]))?;
            let r = tx.send_batch(&[good[0], good[1], bad, good[0]]);
            assert!(matches!(r, Err(crate::BusError::Unsupported { .. })), "{r:?}");
            let got: Vec<CanFrame> = recv_n(&mut rx, 2).await?.into_iter().map(|f| f.frame).collect();
            assert_eq!(got, good, "the frames before it are sent");
            assert_eq!(stragglers(&mut rx).await?, vec![], "none after it");
            assert_eq!((tx.stats().sent, tx.stats().send_errors), (2, 2));
            Ok(())
        })
    }

    #[test]
    fn vcan_receive_times_are_the_kernels() -> TestResult {
        let Some(url) = vcan0() else { return Ok(()) };
        let rt = rt()?;
        rt.block_on(async {
            let id = CanId::Standard(0x5A2);
            let (tx, _) = open(&url, &OpenOptions::default())?;
            let (_, mut rx) = open(&url, &only(&[id]))?;
            let mut stamps: Vec<Timestamp> = Vec::new();
            // Frames stamped inside their send call. vcan delivers there unless the kernel
            // defers the delivery to ksoftirqd (seen once in the emulated CI VM: 32 ms late),
            // so most, not all, must be; a stamp taken on reading would make none.
            let mut in_send = 0;
            for i in 0..5u8 {
                let before = Timestamp::now();
                tx.send(&CanFrame::new(id, &[i])?)?;
                let after_send = Timestamp::now();
                // The frame waits in the socket: a time taken on reading would be 30 ms later.
                tokio::time::sleep(Duration::from_millis(30)).await;
                let got = tokio::time::timeout(RECV_TIMEOUT, rx.recv()).await??;
                let read = Timestamp::now();
                assert_eq!(got.frame.data(), [i]);
                let t = got.timestamp;
                // The kernel stamps the frame where it delivers it (CLOCK_REALTIME).
                assert!(before <= t && t <= read, "frame {i}: receive time {} outside [{}, {}]", t.0, before.0, read.0);
                if t <= after_send && read.0 - t.0 >= 25_000_000 {
                    in_send += 1;
                } else {
                    eprintln!(
                        "frame {i}: stamped {} us after its send call, {} us before the read (a deferred delivery?)",
                        t.0.saturating_sub(after_send.0) / 1000,
                        read.0.saturating_sub(t.0) / 1000
                    );
                }
                stamps.push(t);
            }
            assert!(in_send >= 3, "only {in_send} of 5 frames stamped in their send call: not the kernel's receive time");
            assert!(stamps.windows(2).all(|w| w[0] < w[1]), "receive times not increasing: {stamps:?}");
            Ok(())
        })
    }

    #[test]
    fn vcan_kernel_filters_deliver_only_the_filtered_ids() -> TestResult {
        let Some(url) = vcan0() else { return Ok(()) };
        let rt = rt()?;
        rt.block_on(async {
            let (std_id, ext_id) = (CanId::Standard(0x5A3), CanId::Extended(0x15A3_0003));
            let (tx, _) = open(&url, &OpenOptions::default())?;
            let (_, mut rx) = open(&url, &only(&[std_id, ext_id]))?;
            let traffic = [
                CanFrame::new(CanId::Standard(0x5A4), &[1])?,
                CanFrame::new(std_id, &[2])?,
                // The same number as an extended ID is another ID.
                CanFrame::new(CanId::Extended(0x5A3), &[3])?,
                CanFrame::new(CanId::Extended(0x15A3_0004), &[4])?,
                CanFrame::new(ext_id, &[5])?,
                CanFrame::remote(std_id, 1),
                CanFrame::new(CanId::Standard(0x7FF), &[7])?,
                CanFrame::new(std_id, &[8])?,
            ];
            tx.send_batch(&traffic)?;
            let want: Vec<CanFrame> =
                traffic.iter().filter(|f| f.id() == std_id || f.id() == ext_id).copied().collect();
            let got: Vec<CanFrame> =
                recv_n(&mut rx, want.len()).await?.into_iter().map(|f| f.frame).collect();
            assert_eq!(got, want, "only the filtered IDs, in order");
            assert_eq!(stragglers(&mut rx).await?, vec![]);
            // The kernel dropped the others (CAN_RAW_FILTER): user space never saw them, so the
            // user-space filter counted nothing (UDP counts them as `filtered`).
            let st = rx.stats();
            assert_eq!((st.received, st.filtered, st.malformed), (want.len() as u64, 0, 0), "{st}");
            Ok(())
        })
    }

    #[test]
    fn vcan_error_frames_only_when_asked() -> TestResult {
        let Some(url) = vcan0() else { return Ok(()) };
        let rt = rt()?;
        rt.block_on(async {
            let id = CanId::Standard(0x5A5);
            // CAN_ERR_CRTL with "RX buffer overflow" in data[1], as a driver reports it.
            let error = CanFrame::error(0x04, [0, 0x01, 0, 0, 0, 0, 0, 0]);
            let data = CanFrame::new(id, &[0x42])?;
            let (tx, _) = open(&url, &OpenOptions::default())?;
            let asked = OpenOptions { error_frames: true, ..only(&[id]) };
            let (_, mut with_errors) = open(&url, &asked)?;
            let (_, mut without) = open(&url, &only(&[id]))?;
            tx.send(&error)?;
            tx.send(&data)?;
            let got = recv_n(&mut with_errors, 2).await?;
            let kinds: Vec<FrameKind> = got.iter().map(|f| f.frame.kind()).collect();
            assert_eq!(kinds, vec![FrameKind::Error, FrameKind::Data], "{got:?}");
            assert_eq!(got.first().map(|f| f.frame), Some(error), "the error class and data are kept");
            let plain = recv_n(&mut without, 1).await?;
            assert_eq!(plain.iter().map(|f| f.frame).collect::<Vec<_>>(), vec![data]);
            assert_eq!(stragglers(&mut without).await?, vec![], "an error frame nobody asked for");
            // Not asked for: the kernel's error filter (CAN_RAW_ERR_FILTER 0) kept it out.
            assert_eq!(without.stats().filtered, 0, "{}", without.stats());
            Ok(())
        })
    }
}
