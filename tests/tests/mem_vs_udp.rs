//! `evsil run --bus mem` (both nodes in one process) gives the same results
//! as a lockstep run of the two node processes over the UDP bus: the same
//! `trace.csv`, byte for byte, and the same `summary.json`, field by field,
//! apart from the fields that describe the run (mode, bus, wall time,
//! real-time jitter, and `frames_protocol`: the frames a lockstep run has in
//! addition, the VCU's start-up announcements (`SIL_TickAck` with the HELLO
//! index) and the recorder's flow control (`SIL_RecorderAck`), which the test
//! counts in the lockstep log). The nodes' own counters must be equal too.
//!
//! The lockstep run goes over UDP multicast on loopback (the Rust transport
//! never leaves it), on a group and port of its own so that other runs on the
//! machine do not cross it; no network namespace is needed.
//!
//! Needs the binaries: `cargo build --release` (or `EVSIL_BIN=path/to/evsil`
//! with `evsil-plant` and `evsil-ecu` beside it).

use serde_json::Value;
use std::path::Path;
use std::process::Command;

use evsil_tests::evsil;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn run(bus: &str, out: &Path) -> TestResult {
    run_keeping(bus, "all", out)
}

fn run_keeping(bus: &str, keep: &str, out: &Path) -> TestResult {
    let res = Command::new(evsil()?)
        .args(["run", "nedc", "--set", "duration=30", "--quiet", "--keep", keep, "--bus", bus, "--out"])
        .arg(out)
        .env_remove("EVSIL_BUS")
        .output()?;
    assert!(
        res.status.success(),
        "evsil run --bus {bus} failed ({}):\n{}",
        res.status,
        String::from_utf8_lossy(&res.stderr)
    );
    Ok(())
}

fn json(path: &Path) -> Result<Value, Box<dyn std::error::Error>> {
    Ok(serde_json::from_str(&std::fs::read_to_string(path)?)?)
}

/// Frames of the lockstep protocol itself in a candump log: the VCU's HELLO
/// announcements (`701#FFFFFFFF..`) and the recorder's acks (`702#...`).
fn protocol_frames(log: &Path) -> Result<(u64, u64), Box<dyn std::error::Error>> {
    let (mut hello, mut acks) = (0, 0);
    for line in std::fs::read_to_string(log)?.lines() {
        let Some(frame) = line.split_whitespace().nth(2) else { continue };
        if frame.starts_with("701#FFFFFFFF") {
            hello += 1;
        } else if frame.starts_with("702#") {
            acks += 1;
        }
    }
    Ok((hello, acks))
}

fn u64_at(v: &Value, path: &[&str]) -> u64 {
    path.iter().fold(v, |v, k| &v[*k]).as_u64().unwrap_or(u64::MAX)
}

#[test]
fn in_process_and_lockstep_over_udp_give_the_same_results() -> TestResult {
    let dir = std::env::temp_dir().join(format!("evsil-mem-vs-udp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (mem, udp) = (dir.join("mem"), dir.join("udp"));
    run("mem", &mem)?;
    // A group and port of this test's own (239.74.164.x; the default bus is 239.74.163.2:43113).
    let pid = std::process::id();
    let bus = format!("udp:239.74.164.{}:{}", 1 + pid % 250, 44_000 + pid % 20_000);
    run(&bus, &udp)?;

    let (a, b) = (std::fs::read(mem.join("trace.csv"))?, std::fs::read(udp.join("trace.csv"))?);
    assert!(a.len() > 3000 * 50, "trace.csv of 30 s holds 3001 rows ({} bytes)", a.len());
    if a != b {
        let first = a.split(|c| *c == b'\n').zip(b.split(|c| *c == b'\n')).position(|(x, y)| x != y);
        panic!("trace.csv differs (first at line {:?})", first.map(|i| i + 1));
    }

    let (sm, su) = (json(&mem.join("summary.json"))?, json(&udp.join("summary.json"))?);
    let (Some(fm), Some(fu)) = (sm.as_object(), su.as_object()) else {
        panic!("summary.json is not an object")
    };
    assert_eq!((sm["mode"].as_str(), su["mode"].as_str()), (Some("mem"), Some("lockstep")));
    assert_eq!(sm["ticks"], 3001, "{sm}");
    assert_eq!(sm["pass"], true, "{sm}");
    let keys = |m: &serde_json::Map<String, Value>| m.keys().cloned().collect::<Vec<_>>();
    assert_eq!(keys(fm), keys(fu), "summary.json fields");
    // Fields that describe the run, not its results: everything else is equal, frame counts
    // included (the protocol's own frames are counted apart, in `frames_protocol`).
    for (k, v) in fm {
        if !evsil_report::summary::RUN_DESCRIPTION.contains(&k.as_str()) {
            assert_eq!(v, &fu[k], "summary.json field {k}: mem {v} vs lockstep {}", fu[k]);
        }
    }
    let (hello, acks) = protocol_frames(&udp.join("bus.log"))?;
    assert!(hello >= 1 && acks >= 3001 / 4, "hello {hello}, recorder acks {acks}");
    assert_eq!(su["frames_protocol"]["hello"], hello, "{}", su["frames_protocol"]);
    assert_eq!(su["frames_protocol"]["recorder_acks"], acks, "{}", su["frames_protocol"]);
    assert_eq!(
        (u64_at(&sm, &["frames_protocol", "hello"]), u64_at(&sm, &["frames_protocol", "recorder_acks"])),
        (0, 0)
    );
    assert_eq!(su["log_complete"], true);

    // What each node counted (frames by kind, E2E verdicts, clamps, safe-state entries).
    for node in ["plant.json", "vcu.json"] {
        let (rm, ru) = (json(&mem.join(node))?, json(&udp.join(node))?);
        assert_eq!(rm["counters"], ru["counters"], "{node} counters");
        assert_eq!(rm["ticks"], ru["ticks"], "{node} ticks");
    }

    // The same lockstep run keeping only its summary: no bus.log, the recorder's trace all the
    // same.
    let brief = dir.join("udp-summary");
    run_keeping(&bus, "summary", &brief)?;
    assert!(!brief.join("bus.log").exists() && !brief.join("trace.csv").exists());
    let sb = json(&brief.join("summary.json"))?;
    for (k, v) in fu {
        if !evsil_report::summary::RUN_DESCRIPTION.contains(&k.as_str()) {
            assert_eq!(v, &sb[k], "summary.json field {k}: --keep all {v} vs --keep summary {}", sb[k]);
        }
    }
    // The recorder counts what it logged into the trace (the protocol's frames included).
    let logged = sb["recorder"]["frames_logged"].as_u64();
    assert!(logged.is_some_and(|n| n > 3001 * 9), "{}", sb["recorder"]);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
