//! Behaviour does not change: every bundled scenario, run in lockstep, gives
//! the recorded results.
//!
//! For each scenario in `scenarios/` the test runs `evsil run` and compares
//! with `tests/golden/<scenario>.json`:
//!
//! * the frames of `bus.log` in order, without timestamps and without the
//!   lockstep protocol's start-up and flow-control frames (whose number
//!   depends on process start-up timing): their count and FNV-1a hash;
//! * `trace.csv`, byte for byte (row count and hash);
//! * `summary.json`, field by field, apart from the fields that describe the
//!   run rather than its results (mode, bus, wall time, jitter, protocol frames);
//!   real numbers within [`REAL_RTOL`] (their last bits are the platform's).
//!
//! The scenarios run in lockstep over the UDP bus (two processes and the
//! recorder), except `range-cltc` (13 simulated hours), which runs with
//! `--bus mem`: `mem_vs_udp.rs` shows that both give the same results.
//!
//! A deliberate change of results is recorded with
//! `EVSIL_GOLDEN_UPDATE=1 cargo test --release -p evsil-tests --test golden`,
//! and the commit says why the files changed. `EVSIL_GOLDEN_ONLY=nedc,hill-30`
//! limits the run to some scenarios.

use evsil_tests::{evsil, fnv1a, udp_bus_for_test};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

type TestResult<T = ()> = Result<T, Box<dyn std::error::Error + Send + Sync>>;

/// Summary fields that describe the run, not its results.
const DESCRIBE_RUN: &[&str] = evsil_report::summary::RUN_DESCRIPTION;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The frames of a candump log that do not depend on start-up timing, as `ID#DATA` lines.
fn canonical_frames(log: &Path) -> TestResult<(u64, String)> {
    use std::io::BufRead;
    // Streamed: range-cltc's log is about 2 GB.
    let reader = std::io::BufReader::with_capacity(1 << 20, std::fs::File::open(log)?);
    let (mut n, mut h) = (0u64, fnv1a::Hasher::new());
    for line in reader.lines() {
        let line = line?;
        let Some(frame) = line.split_whitespace().nth(2) else { continue };
        if evsil_tests::is_startup_or_flow_control(frame) {
            continue;
        }
        n += 1;
        h.write(frame.as_bytes());
        h.write(b"\n");
    }
    Ok((n, h.hex()))
}

fn golden_of(dir: &Path) -> TestResult<Value> {
    let (frames, frames_hash) = canonical_frames(&dir.join("bus.log"))?;
    let trace = std::fs::read(dir.join("trace.csv"))?;
    let rows = trace.iter().filter(|c| **c == b'\n').count();
    let mut summary: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json"))?)?;
    if let Some(m) = summary.as_object_mut() {
        m.retain(|k, _| !DESCRIBE_RUN.contains(&k.as_str()));
    }
    Ok(serde_json::json!({
        "log_frames": frames,
        "log_hash": frames_hash,
        "trace_rows": rows,
        "trace_hash": fnv1a::hash_hex(&trace),
        "summary": summary,
    }))
}

fn run(name: &str, out: &Path) -> TestResult {
    let bus = if name == "range-cltc" { "mem".to_string() } else { udp_bus_for_test(name) };
    let res = Command::new(evsil()?)
        .args(["run", name, "--quiet", "--bus", &bus, "--out"])
        .arg(out)
        .current_dir(repo())
        .env_remove("EVSIL_BUS")
        .output()?;
    // Exit 1 is a run whose criteria failed: its results are still what is compared.
    if !matches!(res.status.code(), Some(0 | 1)) || !out.join("summary.json").is_file() {
        return Err(format!(
            "evsil run {name} --bus {bus} failed ({}):\n{}",
            res.status,
            String::from_utf8_lossy(&res.stderr)
        )
        .into());
    }
    Ok(())
}

fn scenarios() -> TestResult<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(repo().join("scenarios"))?
        .filter_map(Result::ok)
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_suffix(".toml")).map(str::to_string))
        .collect();
    names.sort();
    if let Ok(only) = std::env::var("EVSIL_GOLDEN_ONLY") {
        let only: Vec<&str> = only.split(',').map(str::trim).collect();
        names.retain(|n| only.contains(&n.as_str()));
    }
    Ok(names)
}

/// Relative tolerance for the summary's real numbers. Derived figures
/// (consumption = energy / distance, interpolated times) end in the last bits
/// of an f64 that depend on the platform's libm (`exp`, `powf`: glibc's, or
/// Rust's own where a dependency's features choose it), so a fresh build on
/// another machine may differ there by an ulp: seen in CI as
/// `11.684034421448612` against `11.684034421448613`. The trace and the log
/// are still compared bit for bit, and the model's tolerance is 1e-9.
const REAL_RTOL: f64 = 1e-12;

/// The first difference between two JSON values, as a path and both values.
fn first_difference(path: &str, want: &Value, got: &Value) -> Option<String> {
    match (want, got) {
        (Value::Number(a), Value::Number(b)) if a.is_f64() || b.is_f64() => {
            let (x, y) = (a.as_f64().unwrap_or(f64::NAN), b.as_f64().unwrap_or(f64::NAN));
            let close = (x - y).abs() <= REAL_RTOL * x.abs().max(y.abs());
            (!close).then(|| format!("{path}: recorded {want}, now {got}"))
        }
        (Value::Object(a), Value::Object(b)) => {
            for k in a.keys().chain(b.keys().filter(|k| !a.contains_key(*k))) {
                let (x, y) = (a.get(k).unwrap_or(&Value::Null), b.get(k).unwrap_or(&Value::Null));
                if let Some(d) = first_difference(&format!("{path}.{k}"), x, y) {
                    return Some(d);
                }
            }
            None
        }
        _ if want == got => None,
        _ => Some(format!("{path}: recorded {want}, now {got}")),
    }
}

#[test]
fn every_bundled_scenario_gives_its_recorded_results() -> TestResult {
    let update = std::env::var_os("EVSIL_GOLDEN_UPDATE").is_some();
    let base = std::env::temp_dir().join(format!("evsil-golden-{}", std::process::id()));
    let golden_dir = repo().join("tests").join("golden");
    let names = scenarios()?;
    assert!(!names.is_empty(), "no scenarios in {}", repo().join("scenarios").display());
    // Two at a time: the machine has two cores, and a lockstep run is two processes
    // that mostly wait for each other.
    let results: Vec<(String, TestResult<Value>)> = std::thread::scope(|s| {
        let mut out = Vec::new();
        for pair in names.chunks(2) {
            let handles: Vec<_> = pair
                .iter()
                .map(|name| {
                    let dir = base.join(name);
                    s.spawn(move || {
                        let _ = std::fs::remove_dir_all(&dir);
                        let r = run(name, &dir).and_then(|()| golden_of(&dir));
                        let _ = std::fs::remove_dir_all(&dir);
                        r
                    })
                })
                .collect();
            for (name, h) in pair.iter().zip(handles) {
                let r = h.join().unwrap_or_else(|_| Err("the run's thread panicked".into()));
                out.push((name.clone(), r));
            }
        }
        out
    });
    let mut failures = Vec::new();
    for (name, got) in results {
        let got = match got {
            Ok(g) => g,
            Err(e) => {
                failures.push(format!("{name}: {e}"));
                continue;
            }
        };
        let file = golden_dir.join(format!("{name}.json"));
        if update {
            std::fs::create_dir_all(&golden_dir)?;
            std::fs::write(&file, serde_json::to_string_pretty(&got)? + "\n")?;
            eprintln!("golden: wrote {}", file.display());
            continue;
        }
        let want: Value = match std::fs::read_to_string(&file) {
            Ok(t) => serde_json::from_str(&t)?,
            Err(e) => {
                failures.push(format!("{name}: no recorded results in {} ({e})", file.display()));
                continue;
            }
        };
        if let Some(d) = first_difference(&name, &want, &got) {
            failures.push(d);
        }
    }
    let _ = std::fs::remove_dir_all(&base);
    assert!(
        failures.is_empty(),
        "results changed (record a deliberate change with EVSIL_GOLDEN_UPDATE=1):\n  {}",
        failures.join("\n  ")
    );
    Ok(())
}
