//! The candump log on the hot path of every recorded run: `evsil run` writes
//! every frame of the bus to `bus.log` (about 1000 frames per simulated
//! second), and the report reads them back. One tick's frames as the plant
//! and the VCU send them, written and read.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use evsil_dbc::log::candump::{parse_line, Reader, Writer};
use evsil_dbc::{CanFrame, CanId, Timestamp};
use std::hint::black_box;

/// Ten frames like one tick of a run: 8-, 6-, 5- and 4-byte data frames.
fn tick() -> Vec<CanFrame> {
    let ids = [0x120, 0x130, 0x140, 0x710, 0x711, 0x700, 0x0A0, 0x0A1, 0x0A2, 0x701];
    let lens = [8, 8, 6, 8, 8, 6, 8, 4, 8, 5];
    ids.iter()
        .zip(lens)
        .enumerate()
        .filter_map(|(i, (&id, n))| {
            let data: Vec<u8> = (0..n).map(|b| (i * 31 + b * 7) as u8).collect();
            CanFrame::new(CanId::Standard(id), &data).ok()
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let frames = tick();
    let mut g = c.benchmark_group("candump");
    g.throughput(Throughput::Elements(frames.len() as u64));
    let mut w = Writer::new(std::io::sink());
    let mut t = 1_797_062_696_000_000_000u64;
    g.bench_function("write one tick (10 frames)", |b| {
        b.iter(|| {
            for f in &frames {
                t += 10_000;
                let _ = w.write(Timestamp(t), "vcan0", black_box(f));
            }
        })
    });
    // The same bytes through std's formatting machinery (the writer before
    // it formatted lines itself), for comparison.
    let mut sink: Vec<u8> = Vec::with_capacity(1 << 20);
    g.bench_function("write one tick with writeln! (reference)", |b| {
        b.iter(|| {
            use std::io::Write;
            sink.clear();
            for f in &frames {
                t += 10_000;
                let (s, us) = Timestamp(t).secs_micros();
                let iface = black_box("vcan0");
                let _ = writeln!(sink, "({s:010}.{us:06}) {iface} {}", black_box(f));
            }
        })
    });
    let mut text = Vec::new();
    {
        let mut w = Writer::new(&mut text);
        for (k, f) in frames.iter().enumerate() {
            let _ = w.write(Timestamp(1_797_062_696_000_000_000 + k as u64 * 10_000), "vcan0", f);
        }
    }
    let lines: Vec<String> = String::from_utf8_lossy(&text).lines().map(str::to_string).collect();
    g.bench_function("parse_line one tick (10 lines)", |b| {
        b.iter(|| {
            for l in &lines {
                let _ = black_box(parse_line(black_box(l)));
            }
        })
    });
    g.bench_function("Reader one tick (10 lines)", |b| {
        b.iter(|| Reader::new(black_box(&text[..])).filter(Result::is_ok).count())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
