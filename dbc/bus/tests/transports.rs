//! The transports end to end, on loopback: what one endpoint sends another
//! receives exactly, in order, with nothing lost; its own frames never come
//! back; garbage is counted and skipped without ending the receiver.

use evsil_bus::{Bus, BusError, BusRx, BusUrl, IdFilter, OpenOptions, UdpConfig};
use evsil_dbc::{CanFrame, CanId, RxFrame};
use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::time::Duration;

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// A group and port of this test process alone (tests run in parallel, and
/// other processes may use python-can's default group).
fn private_udp(test: u16) -> BusUrl {
    let pid = std::process::id();
    let port = 20_000 + ((pid as u16).wrapping_mul(7).wrapping_add(test * 131)) % 20_000;
    BusUrl::Udp(UdpConfig {
        group: Ipv4Addr::new(239, 255, (pid >> 8) as u8, (pid as u8).wrapping_add(test as u8)),
        port,
        ..UdpConfig::default()
    })
}

fn rt() -> Result<tokio::runtime::Runtime, std::io::Error> {
    tokio::runtime::Builder::new_current_thread().enable_all().build()
}

fn frames(n: usize) -> Result<Vec<CanFrame>, evsil_dbc::FrameError> {
    (0..n)
        .map(|i| {
            let b = (i as u32).to_le_bytes();
            match i % 5 {
                0 => CanFrame::new(CanId::Standard((i % 0x800) as u16), &b),
                1 => CanFrame::new(CanId::Extended(i as u32 * 977 % 0x2000_0000), &[b[0]; 8]),
                2 => Ok(CanFrame::remote(CanId::Standard(0x123), (i % 9) as u8)),
                3 => Ok(CanFrame::error(0x40, [b[0], b[1], 0, 0, 0, 0, 0, 0])),
                _ => CanFrame::new(CanId::Standard(0x7FF), &[]),
            }
        })
        .collect()
}

async fn recv_n(rx: &mut BusRx, n: usize) -> Result<Vec<RxFrame>, BusError> {
    let mut got = Vec::with_capacity(n);
    while got.len() < n {
        match tokio::time::timeout(Duration::from_secs(5), rx.recv()).await {
            Ok(f) => got.push(f?),
            Err(_) => break,
        }
    }
    Ok(got)
}

fn all_frames() -> OpenOptions {
    OpenOptions { error_frames: true, ..OpenOptions::default() }
}

#[test]
fn udp_peers_exchange_exact_frames_and_skip_own_echoes() -> TestResult {
    let url = private_udp(1);
    rt()?.block_on(async {
        let (a_tx, mut a_rx) = Bus::open_with(&url, &all_frames())?.split();
        let (b_tx, mut b_rx) = Bus::open_with(&url, &all_frames())?.split();
        assert!(a_tx.description().contains("via 127.0.0.1, ttl 0"), "{}", a_tx.description());
        let sent = frames(50)?;
        for f in &sent {
            a_tx.send(f)?;
        }
        let got = recv_n(&mut b_rx, sent.len()).await?;
        assert_eq!(got.iter().map(|r| r.frame).collect::<Vec<_>>(), sent);
        // Receive times are wall-clock kernel times, now-ish.
        let now = evsil_dbc::Timestamp::now().0;
        assert!(got.iter().all(|r| r.timestamp.0 <= now && now - r.timestamp.0 < 60_000_000_000));
        // A heard nothing: its own frames came back and were skipped.
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert_eq!(a_rx.try_recv()?, None);
        assert_eq!(a_rx.stats().own_echoes, 50);
        assert_eq!(a_rx.stats().received, 0);
        // And B's frame reaches A.
        b_tx.send(&sent[0])?;
        assert_eq!(recv_n(&mut a_rx, 1).await?.first().map(|r| r.frame), Some(sent[0]));
        assert_eq!(b_rx.stats().received, 50);
        assert_eq!(a_tx.stats().sent, 50);
        Ok(())
    })
}

#[test]
fn udp_batch_of_2000_arrives_complete_and_in_order() -> TestResult {
    let url = private_udp(2);
    rt()?.block_on(async {
        let (tx, _own_rx) = Bus::open_with(&url, &all_frames())?.split();
        let (_, mut rx) = Bus::open_with(&url, &all_frames())?.split();
        let sent = frames(2000)?;
        // One second of a busy bench in 10 batches, received only afterwards:
        // the receive buffer must hold all of it.
        for chunk in sent.chunks(200) {
            tx.send_batch(chunk)?;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
        let mut got = Vec::new();
        rx.drain(&mut got)?;
        assert_eq!(got.len(), 2000, "{}", rx.stats());
        assert!(got.iter().map(|r| r.frame).eq(sent.iter().copied()));
        assert_eq!(tx.stats().sent, 2000);
        assert_eq!(tx.stats().send_errors, 0);
        Ok(())
    })
}

#[test]
fn udp_garbage_is_counted_and_skipped() -> TestResult {
    let url = private_udp(3);
    let BusUrl::Udp(cfg) = url.clone() else { return Ok(()) };
    rt()?.block_on(async {
        let (_, mut rx) = Bus::open_with(&url, &all_frames())?.split();
        let raw = UdpSocket::bind("127.0.0.1:0")?;
        socket2::SockRef::from(&raw).set_multicast_if_v4(&Ipv4Addr::LOCALHOST)?;
        socket2::SockRef::from(&raw).set_multicast_ttl_v4(0)?;
        let dest = SocketAddrV4::new(cfg.group, cfg.port);
        let mut good = Vec::new();
        let frame = CanFrame::new(CanId::Standard(0x120), &[1, 2, 3])?;
        evsil_bus::udp::wire::encode(&frame, 0.0, None, &mut good);
        let mut fd = good.clone();
        if let Some(i) = fd.windows(6).position(|w| w == b"\xa5is_fd") {
            fd[i + 6] = 0xC3;
        }
        for junk in [&b""[..], b"\xc1", b"hello", &good[..good.len() - 1], &[0x91; 5000][..], &fd] {
            raw.send_to(junk, dest)?;
        }
        raw.send_to(&good, dest)?;
        let got = recv_n(&mut rx, 1).await?;
        assert_eq!(got.first().map(|r| r.frame), Some(frame));
        let s = rx.stats();
        assert_eq!((s.malformed, s.unsupported, s.received), (5, 1, 1), "{s}");
        Ok(())
    })
}

#[test]
fn udp_filters_apply_in_user_space() -> TestResult {
    let url = private_udp(4);
    rt()?.block_on(async {
        let (tx, _) = Bus::open(&url)?.split();
        let opts =
            OpenOptions { filters: vec![IdFilter::exact(CanId::Standard(0x120))], ..OpenOptions::default() };
        let (_, mut rx) = Bus::open_with(&url, &opts)?.split();
        tx.send(&CanFrame::new(CanId::Standard(0x121), &[1])?)?;
        tx.send(&CanFrame::error(0x40, [0; 8]))?;
        tx.send(&CanFrame::new(CanId::Standard(0x120), &[2])?)?;
        let got = recv_n(&mut rx, 1).await?;
        assert_eq!(got.first().map(|r| r.frame.data().to_vec()), Some(vec![2]));
        assert_eq!(rx.stats().filtered, 2);
        Ok(())
    })
}

#[test]
fn mem_bus_reaches_every_other_endpoint() -> TestResult {
    let url: BusUrl = format!("mem:test-{}", std::process::id()).parse()?;
    rt()?.block_on(async {
        let (a_tx, mut a_rx) = Bus::open(&url)?.split();
        let (_, mut b_rx) = Bus::open(&url)?.split();
        let (_, mut c_rx) = Bus::open(&url)?.split();
        let sent = frames(10)?.into_iter().filter(|f| f.is_data()).collect::<Vec<_>>();
        a_tx.send_batch(&sent)?;
        for rx in [&mut b_rx, &mut c_rx] {
            let got = recv_n(rx, sent.len()).await?;
            assert_eq!(got.iter().map(|r| r.frame).collect::<Vec<_>>(), sent);
        }
        assert_eq!(a_rx.try_recv()?, None);
        assert_eq!(a_rx.stats().own_echoes, sent.len() as u64);
        Ok(())
    })
}

#[test]
fn opening_udp_outside_a_runtime_says_so() {
    match Bus::open(&private_udp(5)) {
        Err(e @ BusError::NoRuntime { .. }) => assert!(e.to_string().contains("tokio runtime")),
        other => panic!("expected NoRuntime, got {other:?}"),
    }
}

#[test]
fn socketcan_without_kernel_support_or_interface_explains_what_to_do() {
    let Ok(rt) = rt() else { return };
    let _g = rt.enter();
    match Bus::open(&BusUrl::SocketCan { iface: "vcan0".into() }) {
        Err(e @ BusError::NoCanSupport) => {
            let m = e.to_string();
            assert!(m.contains("no CAN support (AF_CAN refused)") && m.contains("--bus udp"), "{m}");
        }
        Err(e @ BusError::NoSuchInterface { .. }) => {
            assert!(e.to_string().contains("scripts/vcan-up.sh vcan0"), "{e}");
        }
        // A host with vcan0 up: the bus opens.
        Ok(bus) => assert_eq!(bus.url().to_string(), "socketcan:vcan0"),
        Err(e) => panic!("unexpected error: {e}"),
    }
}
