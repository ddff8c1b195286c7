//! The UDP transport's costs: the python-can datagram codec, and one tick's
//! frames through `send_batch` (sendmmsg) or one `send` each, on loopback.

use criterion::{criterion_group, criterion_main, Criterion};
use evsil_bus::udp::wire;
use evsil_bus::{Bus, BusUrl, UdpConfig};
use evsil_dbc::{CanFrame, CanId};
use std::hint::black_box;
use std::net::Ipv4Addr;

fn frames(n: usize) -> Vec<CanFrame> {
    (0..n)
        .map(|i| {
            CanFrame::new(CanId::Standard(0x100 + i as u16), &[i as u8; 8])
                .unwrap_or(CanFrame::remote(CanId::Standard(1), 0))
        })
        .collect()
}

fn codec(c: &mut Criterion) {
    let f = frames(1)[0];
    let mut buf = Vec::with_capacity(256);
    c.bench_function("wire encode (8-byte frame)", |b| {
        b.iter(|| {
            buf.clear();
            wire::encode(black_box(&f), 1.7e9, None, &mut buf);
        })
    });
    wire::encode(&f, 1.7e9, None, &mut buf);
    c.bench_function("wire decode (8-byte frame)", |b| b.iter(|| black_box(wire::decode(black_box(&buf)))));
}

fn send(c: &mut Criterion) {
    let Ok(rt) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
    let _g = rt.enter();
    let url =
        BusUrl::Udp(UdpConfig { group: Ipv4Addr::new(239, 255, 77, 1), port: 47701, ..UdpConfig::default() });
    let Ok(bus) = Bus::open(&url) else { return };
    let (tx, mut rx) = bus.split();
    let tick = frames(20);
    let mut sink = Vec::new();
    c.bench_function("send_batch 20 frames (one tick)", |b| {
        b.iter(|| {
            let _ = tx.send_batch(black_box(&tick));
            sink.clear();
            let _ = rx.drain(&mut sink); // keep the receive queue from filling
        })
    });
    c.bench_function("send 20 frames one by one", |b| {
        b.iter(|| {
            for f in &tick {
                let _ = tx.send(black_box(f));
            }
            sink.clear();
            let _ = rx.drain(&mut sink);
        })
    });
}

criterion_group!(benches, codec, send);
criterion_main!(benches);
