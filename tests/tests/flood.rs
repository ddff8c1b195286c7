//! A lockstep run cannot be derailed by what else is on the bus (issue 19):
//! floods of random frames on the protocol's IDs, and on every ID at once,
//! leave the run's results and its log (minus the injected frames, which the
//! recorder logs on the `foreign` channel) as they are without the flood.
//!
//! The run goes over the UDP bus on loopback (a group and port of this test's
//! own); the flooder is a second sender on the same bus.

use evsil_dbc::{CanFrame, CanId};
use evsil_tests::{evsil, is_startup_or_flow_control, udp_bus_for_test};
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

type TestResult<T = ()> = Result<T, Box<dyn std::error::Error>>;

/// Fields of summary.json that count the flood itself (besides those that
/// describe the run, `evsil_report::summary::RUN_DESCRIPTION`).
const COUNT_THE_FLOOD: &[&str] = &["frames_outside_run", "foreign_dropped"];

fn run(bus: &str, out: &Path) -> TestResult {
    let res = Command::new(evsil()?)
        .args(["run", "nedc", "--set", "duration=40", "--quiet", "--bus", bus, "--out"])
        .arg(out)
        .env_remove("EVSIL_BUS")
        .output()?;
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success(), "evsil run --bus {bus} failed ({}):\n{err}", res.status);
    Ok(())
}

/// A small xorshift generator: the flood's content does not matter, only that
/// it is junk of every shape.
struct Junk(u64);

impl Junk {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn frame(&mut self, ids: &[u16]) -> Option<CanFrame> {
        let r = self.next();
        let id = if ids.is_empty() { (r & 0x7FF) as u16 } else { ids[(r as usize >> 8) % ids.len()] };
        let len = ((r >> 20) % 9) as usize;
        let data = self.next().to_le_bytes();
        CanFrame::new(CanId::standard(id)?, &data[..len]).ok()
    }
}

/// Sends random frames with IDs from `ids` (any 11-bit ID when empty) on
/// `bus` until `stop`, about `rate` per second; returns how many it sent.
fn flood(bus: &str, ids: Vec<u16>, rate: u32, stop: Arc<AtomicBool>, sent: Arc<AtomicU64>) -> TestResult {
    let url: evsil_bus::BusUrl = bus.parse()?;
    let rt = evsil_node::runtime()?;
    let bus = {
        let _g = rt.enter();
        evsil_bus::Bus::open(&url)?
    };
    let (tx, _rx) = bus.split();
    let mut junk = Junk(0x9E37_79B9_7F4A_7C15);
    let burst = (rate / 100).max(1);
    while !stop.load(Ordering::Relaxed) {
        for _ in 0..burst {
            if let Some(f) = junk.frame(&ids) {
                if tx.send(&f).is_ok() {
                    sent.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

/// The log's frames of the run: without timestamps, without the `foreign`
/// channel and without the start-up and flow-control frames (timing-dependent).
fn run_frames(log: &Path) -> TestResult<(Vec<String>, u64)> {
    let (mut frames, mut foreign) = (Vec::new(), 0);
    for line in std::fs::read_to_string(log)?.lines() {
        let mut it = line.split_whitespace().skip(1);
        let (Some(channel), Some(frame)) = (it.next(), it.next()) else { continue };
        if channel == "foreign" {
            foreign += 1;
        } else if !is_startup_or_flow_control(frame) {
            frames.push(frame.to_string());
        }
    }
    Ok((frames, foreign))
}

fn json(path: &Path) -> TestResult<Value> {
    Ok(serde_json::from_str(&std::fs::read_to_string(path)?)?)
}

fn flooded_run_equals_quiet_run(name: &str, ids: Vec<u16>) -> TestResult {
    let dir = std::env::temp_dir().join(format!("evsil-flood-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let bus = udp_bus_for_test(name);
    run(&bus, &dir.join("quiet"))?;

    let (stop, sent) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicU64::new(0)));
    let flooder = {
        let (bus, stop, sent) = (bus.clone(), stop.clone(), sent.clone());
        std::thread::spawn(move || flood(&bus, ids, 4_000, stop, sent).map_err(|e| e.to_string()))
    };
    // The flood starts before the nodes and goes on through the whole run.
    std::thread::sleep(Duration::from_millis(200));
    let flooded = run(&bus, &dir.join("flooded"));
    stop.store(true, Ordering::Relaxed);
    let flooder = flooder.join().map_err(|_| "the flooder panicked")?;
    flooded?;
    flooder?;
    let sent = sent.load(Ordering::Relaxed);
    assert!(sent > 1_000, "the flood sent only {sent} frames");

    let (q, f) = (dir.join("quiet"), dir.join("flooded"));
    let (a, b) = (std::fs::read(q.join("trace.csv"))?, std::fs::read(f.join("trace.csv"))?);
    if a != b {
        let first = a.split(|c| *c == b'\n').zip(b.split(|c| *c == b'\n')).position(|(x, y)| x != y);
        panic!("{name}: trace.csv differs under the flood (first at line {:?})", first.map(|i| i + 1));
    }
    let (sq, sf) = (json(&q.join("summary.json"))?, json(&f.join("summary.json"))?);
    for (k, v) in sq.as_object().ok_or("summary.json is not an object")? {
        let k = k.as_str();
        if !evsil_report::summary::RUN_DESCRIPTION.contains(&k) && !COUNT_THE_FLOOD.contains(&k) {
            assert_eq!(v, &sf[k], "{name}: summary.json field {k}: quiet {v} vs flooded {}", sf[k]);
        }
    }
    let (lq, foreign_q) = run_frames(&q.join("bus.log"))?;
    let (lf, foreign_f) = run_frames(&f.join("bus.log"))?;
    assert_eq!(foreign_q, 0);
    if let Some(i) = lq.iter().zip(&lf).position(|(x, y)| x != y) {
        panic!("{name}: the log differs under the flood at run frame {i}: {} vs {}", lq[i], lf[i]);
    }
    assert_eq!(lq.len(), lf.len(), "{name}: run frames in the log");
    // Every injected frame the recorder received is in the log, on its own channel.
    assert!(foreign_f > 0 && foreign_f <= sent, "{name}: {foreign_f} foreign frames logged, {sent} sent");
    assert_eq!(sf["frames_outside_run"], foreign_f, "{name}");
    let dropped = sf["foreign_dropped"]["plant"].as_u64().unwrap_or(0)
        + sf["foreign_dropped"]["vcu"].as_u64().unwrap_or(0);
    assert!(dropped > 0, "{name}: the nodes dropped nothing as foreign: {}", sf["foreign_dropped"]);
    eprintln!("{name}: {sent} frames injected, {foreign_f} logged as foreign, nodes dropped {dropped}; results and log unchanged");
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

#[test]
fn a_flood_on_the_protocol_ids_changes_nothing() -> TestResult {
    flooded_run_equals_quiet_run("protocol", vec![0x700, 0x701, 0x702])
}

#[test]
fn a_flood_on_every_id_changes_nothing() -> TestResult {
    let mut ids: Vec<u16> =
        evsil_dbc::msg::MESSAGES.iter().filter_map(|d| u16::try_from(d.id.raw()).ok()).collect();
    ids.extend([0x000, 0x123, 0x7FF]);
    flooded_run_equals_quiet_run("every-id", ids)
}
