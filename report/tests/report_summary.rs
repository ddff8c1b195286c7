//! Summary metrics on known signals, pass criteria, and the files a run
//! directory gets (every plot report.md references exists; docs cover every
//! column and field).

#[allow(unused_imports)]
use evsil_report as report;
mod support;

use report::analyze;
use report::{check, load_criteria, Expect, MetricValue, Mode, NodeReport, ReportError, RunMeta, Summary};
use std::path::PathBuf;
use support::*;

fn meta(target: Option<f64>) -> RunMeta {
    let mut m = RunMeta::new("accel_0_100", Mode::Lockstep, "udp://239.0.0.1:51234");
    m.kind = "acceleration".into();
    m.target_kmh = target;
    m
}

/// Speed 0.37 km/h per tick (37 km/h/s) up to 120 km/h, then held: reaches 50 km/h at exactly 50/37 s.
fn ramp() -> Profile {
    Profile {
        speed_kmh: |k| (f64::from(k) * 0.37).min(120.0),
        target_kmh: |_| 120.0,
        throttle_pct: |k| if k < 400 { 100.0 } else { 20.0 + f64::from(k % 2) * 10.0 },
        ..Profile::default()
    }
}

#[test]
fn t_0_50_and_t_0_100_are_interpolated_between_ticks() {
    let (frames, _, _) = clean_run(ramp(), 1000, true);
    let s = analyze(frames, &meta(Some(120.0)), &[]).summary;
    // Encoded speeds are exact multiples of the 0.01 km/h LSB here: 49.95 at tick 135, 50.32 at 136.
    let t50 = s.t_0_50_s.unwrap_or(f64::NAN);
    assert!((t50 - 50.0 / 37.0).abs() < 1e-9, "t_0_50 = {t50}");
    let t100 = s.t_0_100_s.unwrap_or(f64::NAN);
    assert!((t100 - 100.0 / 37.0).abs() < 1e-9, "t_0_100 = {t100}");
    assert_eq!(s.v_max_kmh, Some(120.0));
    // Target 120 counts as reached at 119.5 km/h.
    assert_eq!(s.target_reached, Some(true));
    let tt = s.t_target_s.unwrap_or(f64::NAN);
    assert!((tt - 119.5 / 37.0).abs() < 1e-9, "t_target = {tt}");
    // Last 20 % of [t_target, 9.99 s]: ticks 864..=999, throttle alternating 20 / 30 %.
    let thr = s.throttle_at_target_pct.unwrap_or(f64::NAN);
    assert!((thr - 25.0).abs() < 0.1, "throttle at target = {thr}");
    assert_eq!(s.sim_time_s, 9.99);
    assert_eq!(s.ticks, 1000);

    // A target never reached, and a run that never gets to 100 km/h.
    let slow = Profile { speed_kmh: |k| (f64::from(k) * 0.05).min(60.0), ..ramp() };
    let (frames, _, _) = clean_run(slow, 1000, true);
    let a = analyze(frames, &meta(Some(120.0)), &[]);
    assert_eq!(a.summary.t_0_100_s, None);
    assert_eq!(a.summary.target_reached, Some(false));
    assert_eq!(a.summary.t_target_s, None);
    assert_eq!(a.summary.throttle_at_target_pct, None);
    assert!(a.notes.iter().any(|n| n.contains("not reached")), "{:?}", a.notes);
    // No target: the target fields are null.
    let (frames, _, _) = clean_run(ramp(), 100, true);
    let s = analyze(frames, &meta(None), &[]).summary;
    assert_eq!((s.target_kmh, s.target_reached, s.t_target_s), (None, None, None));
}

#[test]
fn a_vcu_that_reports_its_own_speed_as_target_is_graded_against_the_cycle() {
    use evsil_ecu::cycle::{DriveCycle, Sample};
    // The cycle asks for 30 km/h; the VCU stands still and claims its target is its speed.
    let cycle = DriveCycle::new(
        "flat30",
        vec![Sample { time_s: 0.0, speed_kmh: 30.0 }, Sample { time_s: 100.0, speed_kmh: 30.0 }],
    )
    .map_err(|e| e.to_string());
    let Ok(cycle) = cycle else { panic!("{cycle:?}") };
    let liar = Profile { speed_kmh: |_| 0.0, target_kmh: |_| 0.0, ..Profile::default() };
    let (frames, _, _) = clean_run(liar, 500, true);
    let mut m = meta(None);
    m.cycle = Some(cycle.clone());
    let a = analyze(frames, &m, &[]);
    let rms = a.summary.speed_rms_error_kmh.unwrap_or(f64::NAN);
    assert!((rms - 30.0).abs() < 1e-9, "rms = {rms}: against the cycle, not the claim");
    assert!(
        a.notes
            .iter()
            .any(|n| n.contains("does not follow the scenario's cycle in 500 ticks (first at 0 s: 0 km/h")),
        "{:?}",
        a.notes
    );
    // A VCU that follows the cycle (within its 0.01 km/h and a tick) keeps its own target: no note.
    let honest = Profile { speed_kmh: |_| 29.0, target_kmh: |_| 30.004, ..Profile::default() };
    let (frames, _, _) = clean_run(honest, 500, true);
    let a = analyze(frames, &m, &[]);
    assert!(!a.notes.iter().any(|n| n.contains("does not follow")), "{:?}", a.notes);
    assert!((a.summary.speed_rms_error_kmh.unwrap_or(f64::NAN) - 1.0).abs() < 0.01);
    // A target above what TargetSpeed carries (0..300 km/h): 300 follows a 320 km/h cycle.
    let fast = DriveCycle::new(
        "flat320",
        vec![Sample { time_s: 0.0, speed_kmh: 320.0 }, Sample { time_s: 100.0, speed_kmh: 320.0 }],
    )
    .map_err(|e| e.to_string());
    let Ok(fast) = fast else { panic!("{fast:?}") };
    m.cycle = Some(fast);
    let capped = Profile { speed_kmh: |_| 200.0, target_kmh: |_| 300.0, ..Profile::default() };
    let (frames, _, _) = clean_run(capped, 500, true);
    let a = analyze(frames, &m, &[]);
    assert!(!a.notes.iter().any(|n| n.contains("does not follow")), "{:?}", a.notes);
}

#[test]
fn rms_speed_error_of_a_known_signal() {
    // target - speed = 3 sin(2 pi k / 100) over 20 whole periods: RMS = 3 / sqrt(2).
    let p = Profile {
        speed_kmh: |_| 60.0,
        target_kmh: |k| 60.0 + 3.0 * (2.0 * std::f64::consts::PI * f64::from(k) / 100.0).sin(),
        ..Profile::default()
    };
    let (frames, _, _) = clean_run(p, 2000, true);
    let s = analyze(frames, &meta(None), &[]).summary;
    let rms = s.speed_rms_error_kmh.unwrap_or(f64::NAN);
    // The 0.01 km/h quantisation of TargetSpeed moves it by well under 0.005.
    assert!((rms - 3.0 / 2f64.sqrt()).abs() < 0.005, "rms = {rms}");
}

#[test]
fn energy_comes_from_the_energy_counters() {
    // 2.5 Wh out and 0.5 Wh in per tick, 0.5 m per tick; last tick 999.
    let (frames, _, _) = clean_run(Profile::default(), 1000, true);
    let s = analyze(frames, &meta(None), &[]).summary;
    let close = |name: &str, got: Option<f64>, want: f64| {
        let got = got.unwrap_or(f64::NAN);
        assert!((got - want).abs() < 1e-9, "{name} = {got}, want {want}");
    };
    close("energy_kwh", s.energy_kwh, (2497.5 - 499.5) / 1000.0);
    close("regen_kwh", s.regen_kwh, 0.4995);
    close("distance_km", s.distance_km, 0.4995);
    close("consumption", s.consumption_kwh_per_100km, 1.998 / 0.4995 * 100.0);
    close("soc_start", s.soc_start, 100.0);
    close("soc_end", s.soc_end, 0.1);

    // Standing still: consumption is null, not infinite.
    let still = Profile { distance_m: |_| 0.0, ..Profile::default() };
    let (frames, _, _) = clean_run(still, 50, true);
    let s = analyze(frames, &meta(None), &[]).summary;
    assert_eq!(s.distance_km, Some(0.0));
    assert_eq!(s.consumption_kwh_per_100km, None);
}

fn criteria(text: &str) -> Result<report::Criteria, ReportError> {
    let table: toml::Table = match text.parse() {
        Ok(t) => t,
        Err(e) => panic!("test TOML: {e}"),
    };
    load_criteria(&table)
}

fn run_summary() -> Summary {
    let (frames, plant, vcu) = clean_run(ramp(), 1000, true);
    let reports = [
        NodeReport { node: "plant".into(), frames_sent: plant, deadline_misses: 0, ..Default::default() },
        NodeReport {
            node: "vcu".into(),
            frames_sent: vcu,
            deadline_misses: 3,
            e2e_rejected: 1,
            ..Default::default()
        },
    ];
    analyze(frames, &meta(Some(120.0)), &reports).summary
}

#[test]
fn criteria_verdicts_for_min_max_and_equality() -> Result<(), ReportError> {
    let s = run_summary();
    let c = criteria(
        r#"
        t_0_50_s = { min = 1.3, max = 1.4 }      # 1.351: pass
        v_max_kmh = { min = 121.0 }              # 120: fail
        speed_rms_error_kmh = { max = 1000 }     # pass (integer bound)
        target_reached = true                    # pass
        log_complete = false                     # fail: it is complete
        ticks = 1000                             # pass (number equality)
        deadline_misses.vcu = { max = 0 }        # 3: fail (nested dotted key)
        "e2e_rejected.vcu" = 1                   # pass (quoted dotted key)
        "tick_jitter_us.plant.p99" = { max = 1 } # null (lockstep): fail
        "#,
    )?;
    let verdicts = check(&c, &s);
    let got: Vec<(&str, bool)> = verdicts.iter().map(|v| (v.metric, v.pass)).collect();
    // Sorted by metric name.
    assert_eq!(
        got,
        [
            ("deadline_misses.vcu", false),
            ("e2e_rejected.vcu", true),
            ("log_complete", false),
            ("speed_rms_error_kmh", true),
            ("t_0_50_s", true),
            ("target_reached", true),
            ("tick_jitter_us.plant.p99", false),
            ("ticks", true),
            ("v_max_kmh", false),
        ]
    );
    let jitter = verdicts.iter().find(|v| v.metric == "tick_jitter_us.plant.p99");
    assert_eq!(jitter.map(|v| v.value), Some(MetricValue::Null));
    let t50 = verdicts.iter().find(|v| v.metric == "t_0_50_s");
    assert_eq!(t50.map(|v| v.limit), Some(Expect::Range { min: Some(1.3), max: Some(1.4) }));

    // Through analyze: the summary carries the verdicts and the overall result.
    let mut m = meta(Some(120.0));
    m.criteria = criteria("t_0_50_s = { max = 1.4 }\ntarget_reached = true")?;
    let (frames, _, _) = clean_run(ramp(), 1000, true);
    let a = analyze(frames.clone(), &m, &[]);
    assert!(a.summary.pass);
    assert_eq!(a.summary.criteria.len(), 2);
    m.criteria = criteria("t_0_50_s = { max = 1.3 }")?;
    let a = analyze(frames, &m, &[]);
    assert!(!a.summary.pass);
    let json: serde_json::Value = serde_json::from_str(&a.summary_json()?)?;
    assert_eq!(json["pass"], serde_json::Value::Bool(false));
    assert_eq!(json["criteria"][0]["limit"]["max"], serde_json::json!(1.3));
    assert_eq!(json["criteria"][0]["pass"], serde_json::Value::Bool(false));
    Ok(())
}

#[test]
fn unknown_or_malformed_criteria_are_errors_that_say_why() {
    let err = |text: &str| match criteria(text) {
        Ok(c) => panic!("{text:?} was accepted: {c:?}"),
        Err(e) => e.to_string(),
    };
    let e = err("t_0_60_s = { max = 5.0 }");
    assert!(e.contains("t_0_60_s") && e.contains("t_0_50_s") && e.contains("log_complete"), "{e}");
    assert!(
        matches!(criteria("bogus = 1"), Err(ReportError::UnknownMetric { ref key, .. }) if key == "bogus")
    );
    let e = err("deadline_misses.ecu = { max = 0 }");
    assert!(e.contains("deadline_misses.ecu") && e.contains("deadline_misses.vcu"), "{e}");
    assert!(err("t_0_50_s = { min = 4, max = 3 }").contains("above max"));
    assert!(err("t_0_50_s = { mn = 4 }").contains("unknown bound `mn`"));
    assert!(err("t_0_50_s = {}").contains("empty"));
    assert!(err("t_0_50_s = \"fast\"").contains("expected"));
    assert!(err("target_reached = { min = 1 }").contains("true or false"));
    assert!(err("t_0_50_s = { max = nan }").contains("finite"));
    assert!(criteria("").is_ok_and(|c| c.is_empty()));
}

struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> std::io::Result<Self> {
        let p = std::env::temp_dir().join(format!("evsil-report-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p)?;
        Ok(Self(p))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn referenced_images(md: &str) -> Vec<String> {
    md.match_indices("](")
        .filter_map(|(i, _)| md.get(i + 2..)?.split(')').next().map(str::to_string))
        .collect()
}

fn check_run_dir(dir: &std::path::Path, want_plots: &[&str]) -> Result<(), Box<dyn std::error::Error>> {
    let md = std::fs::read_to_string(dir.join("report.md"))?;
    let images = referenced_images(&md);
    assert_eq!(images, want_plots.iter().map(|p| format!("{p}.png")).collect::<Vec<_>>(), "{md}");
    for img in &images {
        let bytes = std::fs::read(dir.join(img))?;
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{img} is not a PNG");
        assert!(bytes.len() > 2000, "{img}: {} bytes", bytes.len());
    }
    assert!(md.contains("| t_0_50_s | 1.351 | s |"), "{md}");
    assert!(md.contains("## Pass criteria"));
    assert!(md.contains("| plant |"));
    Ok(())
}

#[test]
fn write_produces_every_file_report_md_references() -> Result<(), Box<dyn std::error::Error>> {
    let dir = TempDir::new("write")?;
    let mut m = meta(Some(120.0));
    m.criteria = criteria("t_0_50_s = { max = 1.4 }")?;
    let (frames, plant, vcu) = clean_run(ramp(), 1500, false);
    let reports = [
        NodeReport { node: "plant".into(), frames_sent: plant + 2, ..Default::default() },
        NodeReport { node: "vcu".into(), frames_sent: vcu, ..Default::default() },
    ];
    let a = analyze(frames, &m, &reports);
    let files = a.write(&dir.0)?;
    let names: Vec<String> =
        files.iter().filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned())).collect();
    assert_eq!(
        names,
        [
            "trace.csv",
            "summary.json",
            "speed.png",
            "pedals.png",
            "torque.png",
            "battery.png",
            "accel.png",
            "report.md"
        ]
    );
    check_run_dir(&dir.0, &["speed", "pedals", "torque", "battery", "accel"])?;
    let md = std::fs::read_to_string(dir.0.join("report.md"))?;
    assert!(md.contains(&format!("log incomplete: plant sent {} frames, {plant} logged", plant + 2)), "{md}");
    let csv = std::fs::read_to_string(dir.0.join("trace.csv"))?;
    assert_eq!(csv.lines().count(), 1501);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.0.join("summary.json"))?)?;
    assert_eq!(json["scenario"], "accel_0_100");
    assert_eq!(json["log_complete"], false);
    assert_eq!(json["frames_sent"]["plant"], serde_json::json!(plant + 2));
    assert!(json["notes"].as_array().is_some_and(|n| !n.is_empty()));

    // Without text (as when no font exists) the plots are still written; no target: no accel.png.
    let dir2 = TempDir::new("notext")?;
    let (frames, _, _) = clean_run(ramp(), 300, true);
    let mut m = meta(None);
    m.criteria = criteria("t_0_50_s = { max = 1.4 }")?;
    let a = analyze(frames, &m, &[]);
    a.write_with(&dir2.0, report::WriteOptions { plots: true, trace_csv: true, plot_text: Some(false) })?;
    check_run_dir(&dir2.0, &["speed", "pedals", "torque", "battery"])?;
    assert!(!dir2.0.join("accel.png").exists());
    Ok(())
}

#[test]
fn docs_define_every_column_and_field() -> Result<(), Box<dyn std::error::Error>> {
    let docs = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/report.md"))?;
    let documented = |name: &str| docs.contains(&format!("`{name}`"));
    for c in report::csv::COLUMNS {
        assert!(documented(c.name), "trace column {} is not in docs/report.md", c.name);
    }
    let (frames, _, _) = clean_run(ramp(), 10, true);
    let json: serde_json::Value =
        serde_json::from_str(&analyze(frames, &meta(Some(50.0)), &[]).summary_json()?)?;
    for key in json.as_object().map(|o| o.keys().cloned().collect::<Vec<_>>()).unwrap_or_default() {
        assert!(documented(&key), "summary field {key} is not in docs/report.md");
    }
    // The table lists the fields in the order summary.json has them (the docs say so).
    let (frames, _, _) = clean_run(ramp(), 10, true);
    let text = analyze(frames, &meta(Some(50.0)), &[]).summary_json()?;
    let order: Vec<&str> = text
        .lines()
        .filter_map(|l| l.strip_prefix("  \"").and_then(|l| l.split_once("\":")).map(|(k, _)| k))
        .collect();
    let table = docs.split("## `summary.json`").nth(1).unwrap_or_default();
    let rows: Vec<&str> = table
        .lines()
        .filter_map(|l| l.strip_prefix("| `").and_then(|l| l.split_once('`')).map(|(k, _)| k))
        .filter(|k| order.contains(k))
        .collect();
    assert_eq!(rows, order, "docs/report.md's summary.json table is not in summary.json's order");
    for m in report::METRICS {
        assert!(documented(m.name), "metric {} is not in docs/report.md", m.name);
    }
    Ok(())
}

/// Figures for the report, not a pass/fail check (speed belongs in benchmarks):
/// `EVSIL_REPORT_TICKS=4000000 EVSIL_REPORT_KEEP=/tmp/run cargo test --release -p evsil
/// --test report_summary -- --ignored --nocapture large_run_figures`
#[test]
#[ignore]
fn large_run_figures() -> Result<(), Box<dyn std::error::Error>> {
    let n: u32 = std::env::var("EVSIL_REPORT_TICKS").ok().and_then(|s| s.parse().ok()).unwrap_or(1_000_000);
    // Frames are generated while the analysis consumes them: memory is the trace's alone.
    let mut bench = FakeBench::new(ramp(), false);
    let t = std::time::Instant::now();
    let frames = (0..n).flat_map(|k| {
        let mut v = bench.plant_tick(k, k + 1 == n);
        v.extend(bench.vcu_tick(k));
        v.into_iter().map(|f| (evsil_dbc::Timestamp(0), f))
    });
    let a = analyze(frames, &meta(Some(120.0)), &[]);
    eprintln!(
        "generate + analyze: {:.2} s ({} rows of {} bytes, {} frames)",
        t.elapsed().as_secs_f64(),
        a.rows().len(),
        std::mem::size_of::<report::TraceRow>(),
        a.summary.frames_total
    );
    let keep = std::env::var("EVSIL_REPORT_KEEP").ok().map(PathBuf::from);
    let tmp = TempDir::new("large")?;
    let dir = keep.unwrap_or_else(|| tmp.0.clone());
    std::fs::create_dir_all(&dir)?;
    let t = std::time::Instant::now();
    let mut csv = std::io::BufWriter::new(std::fs::File::create(dir.join("trace.csv"))?);
    a.write_trace_csv(&mut csv)?;
    drop(csv);
    eprintln!("trace.csv: {:.2} s", t.elapsed().as_secs_f64());
    let t = std::time::Instant::now();
    let plots = report::plot::write_plots(&dir, a.rows(), &a.summary, None);
    eprintln!(
        "plots: {:.2} s ({} written, text: {})",
        t.elapsed().as_secs_f64(),
        plots.written.len(),
        plots.text
    );
    let t = std::time::Instant::now();
    a.write(&dir)?;
    eprintln!("write (all files): {:.2} s", t.elapsed().as_secs_f64());
    Ok(())
}

#[test]
fn the_recorders_counts_are_in_the_summary_and_in_the_report_when_they_matter(
) -> Result<(), Box<dyn std::error::Error>> {
    let (frames, _, _) = clean_run(ramp(), 100, true);
    let mut m = meta(Some(120.0));
    // In process: no recorder.
    let a = analyze(frames.clone(), &m, &[]);
    let json: serde_json::Value = serde_json::from_str(&a.summary_json()?)?;
    assert_eq!(json["recorder"], serde_json::Value::Null);
    let md = |a: &report::Analysis| report::markdown::render(&a.summary, &[], &a.notes);
    assert!(!md(&a).contains("The recorder:"));
    // A recorder that saw everything in order: counted, not mentioned.
    let clean = report::RecorderCounts { frames_logged: 1100, received: 1000, ..Default::default() };
    m.recorder = Some(clean);
    let a = analyze(frames.clone(), &m, &[]);
    let json: serde_json::Value = serde_json::from_str(&a.summary_json()?)?;
    assert_eq!(json["recorder"]["frames_logged"], 1100);
    assert_eq!(json["recorder"]["reordered_parts"], 0);
    assert!(!md(&a).contains("The recorder:"));
    // One that put parts back in order and lost a marker: said in the report, and a metric.
    m.recorder = Some(report::RecorderCounts { lost_markers: 1, reordered_parts: 7, ..clean });
    m.criteria = criteria("\"recorder.reordered_parts\" = { max = 0 }")?;
    let a = analyze(frames, &m, &[]);
    let text = md(&a);
    assert!(text.contains("The recorder: 1 tick markers never reached it"), "{text}");
    assert!(text.contains("; 7 parts of a tick arrived out of the order sent"), "{text}");
    assert!(!text.contains("datagrams it could not read"), "only what happened: {text}");
    assert!(!a.summary.pass, "a criterion on recorder.reordered_parts gates the run");
    Ok(())
}

#[test]
fn each_nodes_reordered_ticks_are_in_the_summary_and_in_the_report_when_they_happened(
) -> Result<(), Box<dyn std::error::Error>> {
    let (frames, plant, vcu) = clean_run(ramp(), 100, true);
    let reports = |plant_reordered, vcu_reordered| {
        vec![
            NodeReport {
                node: "plant".into(),
                frames_sent: plant,
                peer_reordered: plant_reordered,
                ..Default::default()
            },
            NodeReport {
                node: "vcu".into(),
                frames_sent: vcu,
                peer_reordered: vcu_reordered,
                ..Default::default()
            },
        ]
    };
    let md = |a: &report::Analysis| report::markdown::render(&a.summary, &[], &a.notes);
    let mut m = meta(Some(120.0));
    // The build that made the run, when the caller says it.
    m.evsil = Some("9.9.9 (git 0123abcd4567)".into());
    let a = analyze(frames.clone(), &m, &reports(0, 0));
    assert_eq!(a.summary.evsil.as_deref(), Some("9.9.9 (git 0123abcd4567)"));
    assert!(md(&a).contains("bus `udp://239.0.0.1:51234`, evsil 9.9.9 (git 0123abcd4567)."), "{}", md(&a));
    m.evsil = None;
    // Nothing put back: counted as 0, not mentioned.
    let a = analyze(frames.clone(), &m, &reports(0, 0));
    let json: serde_json::Value = serde_json::from_str(&a.summary_json()?)?;
    assert_eq!(json["peer_reordered"], serde_json::json!({"plant": 0, "vcu": 0}));
    assert!(!md(&a).contains("out of the order sent"));
    // Without reports: null, not 0.
    let a = analyze(frames.clone(), &m, &[]);
    let json: serde_json::Value = serde_json::from_str(&a.summary_json()?)?;
    assert_eq!(json["peer_reordered"], serde_json::json!({"plant": null, "vcu": null}));
    // The plant put 3 ticks back: said, and a criterion can gate on it.
    m.criteria = criteria("\"peer_reordered.plant\" = { max = 0 }")?;
    let a = analyze(frames, &m, &reports(3, 0));
    let text = md(&a);
    assert!(text.contains("put back in it before the tick ran: plant 3, VCU 0."), "{text}");
    assert!(!a.summary.pass, "a criterion on peer_reordered.plant gates the run");
    Ok(())
}

#[test]
fn a_run_that_did_not_complete_never_passes_and_says_why() -> Result<(), Box<dyn std::error::Error>> {
    let summary_json = |a: &report::Analysis| -> Result<serde_json::Value, Box<dyn std::error::Error>> {
        Ok(serde_json::from_str(&a.summary_json()?)?)
    };
    let md = |a: &report::Analysis| report::markdown::render(&a.summary, &[], &a.notes);
    let mut m = meta(Some(120.0));
    m.criteria = criteria("t_0_50_s = { max = 1.4 }")?;
    let (frames, _, _) = clean_run(ramp(), 1000, true);

    // The run as it should be: it completed and met its criterion.
    let a = analyze(frames.clone(), &m, &[]);
    assert!(a.summary.pass && a.summary.failure.is_none() && !a.summary.interrupted);
    let json = summary_json(&a)?;
    assert_eq!((json["pass"].clone(), json["failure"].clone()), (true.into(), serde_json::Value::Null));
    assert_eq!(json["interrupted"], false);
    assert!(md(&a).contains("Result: **PASS**"), "{}", md(&a));

    // The same frames, but the launcher lost a process: never a pass.
    m.failure = Some(
        "evsil-ecu was killed by signal 9 (SIGKILL); its last words (vcu.log):\nline one\nline two".into(),
    );
    let a = analyze(frames.clone(), &m, &[]);
    assert!(!a.summary.pass);
    let json = summary_json(&a)?;
    assert_eq!(json["pass"], false);
    assert_eq!(json["interrupted"], false);
    assert!(json["failure"].as_str().is_some_and(|f| f.starts_with("evsil-ecu was killed by signal 9")));
    let text = md(&a);
    assert!(
        text.contains(
            "Result: **FAIL**, the run did not complete (1 of 1 criteria met by what was recorded)"
        ),
        "{text}"
    );
    assert!(text.contains("Why: evsil-ecu was killed by signal 9 (SIGKILL)"), "{text}");
    assert!(text.contains("\n    line two\n"), "{text}");
    assert!(!text.contains("PASS"), "{text}");
    // The verdict comes before everything else.
    let result_at = text.find("Result:").unwrap_or(usize::MAX);
    assert!(result_at < text.find("## Summary").unwrap_or(0), "{text}");

    // Interrupted.
    m.failure = Some("interrupted by SIGINT at tick 500 (5.00 s of 10 s)".into());
    m.interrupted = true;
    let a = analyze(frames.clone(), &m, &[]);
    let json = summary_json(&a)?;
    assert_eq!((json["pass"].clone(), json["interrupted"].clone()), (false.into(), true.into()));
    let text = md(&a);
    assert!(text.contains("Result: **INTERRUPTED**, the run did not complete"), "{text}");
    assert!(text.contains("Why: interrupted by SIGINT at tick 500"), "{text}");
    assert!(!text.contains("PASS"), "{text}");

    // Nothing wrong as far as the caller knows, but the log ends before the
    // scenario's last tick: not a pass either, and the files say so.
    let mut m = meta(Some(120.0));
    m.criteria = criteria("t_0_50_s = { max = 1.4 }")?;
    let cut: Vec<_> = frames.iter().copied().take(frames.len() / 2).collect();
    let a = analyze(cut, &m, &[]);
    assert!(!a.summary.scenario_completed && !a.summary.pass);
    let why = a.summary.failure.clone().unwrap_or_default();
    assert!(why.contains("did not complete") && why.contains("TickEnd"), "{why}");
    assert!(md(&a).contains("Result: **FAIL**"), "{}", md(&a));
    // Without criteria as well.
    let a = analyze(frames.iter().copied().take(frames.len() / 2), &meta(None), &[]);
    assert!(!a.summary.pass && a.summary.failure.is_some());
    // And a log without a single tick.
    let a = analyze(std::iter::empty(), &meta(None), &[]);
    assert!(!a.summary.pass);
    assert!(a.summary.failure.as_deref().is_some_and(|f| f.contains("no plant tick")));
    Ok(())
}

#[test]
fn the_report_says_which_nodes_log_completeness_was_not_checked() {
    let (frames, plant, _) = clean_run(ramp(), 100, true);
    let md = |reports: &[NodeReport]| {
        let a = analyze(frames.clone(), &meta(Some(120.0)), reports);
        report::markdown::render(&a.summary, &[], &a.notes)
    };
    let plant_only = [NodeReport { node: "plant".into(), frames_sent: plant, ..Default::default() }];
    let text = md(&plant_only);
    assert!(
        text.contains("Log complete: **yes** (the vcu's frames not checked: it wrote no report)."),
        "{text}"
    );
    let text = md(&[]);
    assert!(text.contains("Log complete: **not checked** (no node wrote a report)."), "{text}");
    let s = run_summary();
    let text = report::markdown::render(&s, &[], &[]);
    assert!(text.contains("Log complete: **yes**."), "{text}");
}

#[test]
fn a_plant_that_ends_the_run_before_the_scenarios_duration_gets_a_note() {
    let (frames, _, _) = clean_run(ramp(), 100, true);
    let mut m = meta(Some(120.0));
    m.duration_s = Some(1180.0);
    let a = analyze(frames.clone(), &m, &[]);
    assert!(a.summary.scenario_completed);
    let note = a.notes.iter().find(|n| n.contains("ended the run at"));
    assert!(note.is_some_and(|n| n.contains("of the scenario's 1180 s")), "{:?}", a.notes);
    // Its full duration: no note.
    m.duration_s = Some(a.summary.sim_time_s + 0.01);
    let a = analyze(frames, &m, &[]);
    assert!(!a.notes.iter().any(|n| n.contains("ended the run at")), "{:?}", a.notes);
}

#[test]
fn a_vehicle_that_rolls_backwards_gets_a_note() {
    let rolls = Profile { speed_kmh: |k| -f64::from(k) * 0.1, ..Profile::default() };
    let (frames, _, _) = clean_run(rolls, 100, true);
    let a = analyze(frames, &meta(Some(30.0)), &[]);
    let note = a.notes.iter().find(|n| n.contains("moved backwards"));
    assert!(note.is_some_and(|n| n.contains("down to -9.9 km/h")), "{:?}", a.notes);
    let (frames, _, _) = clean_run(ramp(), 100, true);
    assert!(!analyze(frames, &meta(Some(30.0)), &[]).notes.iter().any(|n| n.contains("backwards")));
}

#[test]
fn a_vcu_that_stops_one_of_its_messages_gets_a_note() {
    let (frames, _, _) = clean_run(ramp(), 300, true);
    let motor = evsil_dbc::msg::defs::VCU_MOTOR_CMD.id;
    let mut seen = 0;
    // VCU_MotorCmd stops after its 100th frame; VCU_Status and the acks go on.
    let cut: Vec<_> = frames
        .iter()
        .filter(|(_, f)| {
            seen += u32::from(f.id() == motor);
            f.id() != motor || seen <= 100
        })
        .copied()
        .collect();
    let a = analyze(cut, &meta(Some(120.0)), &[]);
    let note = a.notes.iter().find(|n| n.starts_with("VCU_MotorCmd missing in "));
    assert!(
        note.is_some_and(|n| n.contains("in 200 ticks the VCU answered") && n.contains("first at 1 s")),
        "{:?}",
        a.notes
    );
    // The clean run: no such note.
    let a = analyze(frames, &meta(Some(120.0)), &[]);
    assert!(!a.notes.iter().any(|n| n.contains(" missing in ")), "{:?}", a.notes);
}

#[test]
fn ticks_a_late_real_time_plant_skipped_are_not_called_lost() {
    let mut bench = support::FakeBench::new(ramp(), false);
    let mut t = support::ticks(&mut bench, 200);
    // The plant woke 30 ms late at tick 50: ticks 50, 51 and 52 were never run.
    t.drain(50..53);
    let frames = support::log(&t);
    let reports = |misses: u64| {
        vec![
            NodeReport {
                node: "plant".into(),
                frames_sent: bench.plant_sent(),
                deadline_misses: misses,
                ..Default::default()
            },
            NodeReport { node: "vcu".into(), frames_sent: bench.vcu_sent(), ..Default::default() },
        ]
    };
    let mut m = meta(Some(120.0));
    m.mode = Mode::Realtime;
    let note = |misses: u64, m: &RunMeta| {
        analyze(frames.clone(), m, &reports(misses))
            .notes
            .into_iter()
            .find(|n| n.contains("tick markers (SIL_Tick) missing"))
    };
    let all = note(3, &m).unwrap_or_default();
    assert!(
        all.starts_with("3 tick markers") && all.contains("all 3 skipped by the plant's late wake-ups"),
        "{all}"
    );
    let some = note(1, &m).unwrap_or_default();
    assert!(some.contains("1 skipped by the plant's late wake-ups, its deadline misses; 2 lost"), "{some}");
    // In lockstep nothing is skipped: missing markers were lost.
    m.mode = Mode::Lockstep;
    let lost = note(3, &m).unwrap_or_default();
    assert!(lost.ends_with("those ticks have no row"), "{lost}");
}

#[test]
fn a_real_time_run_that_missed_deadlines_says_so() {
    let (frames, plant, vcu) = clean_run(ramp(), 200, false);
    let reports = |misses: u64| {
        vec![
            NodeReport {
                node: "plant".into(),
                frames_sent: plant,
                deadline_misses: misses,
                ..Default::default()
            },
            NodeReport { node: "vcu".into(), frames_sent: vcu, ..Default::default() },
        ]
    };
    let mut m = meta(Some(120.0));
    m.mode = Mode::Realtime;
    let a = analyze(frames.clone(), &m, &reports(49));
    let note = a.notes.iter().find(|n| n.starts_with("real time was not kept: "));
    assert!(
        note.is_some_and(|n| n.contains("plant 49 deadline misses") && !n.contains("vcu")),
        "{:?}",
        a.notes
    );
    // None missed, or not a real-time run: no note.
    assert!(!analyze(frames.clone(), &m, &reports(0)).notes.iter().any(|n| n.starts_with("real time")));
    m.mode = Mode::Lockstep;
    assert!(!analyze(frames, &m, &reports(49)).notes.iter().any(|n| n.starts_with("real time")));
}

#[test]
fn the_fault_memory_and_a_testers_writes_reach_summary_report_and_criteria(
) -> Result<(), Box<dyn std::error::Error>> {
    use report::meta::DiagnosticEntry;
    let (frames, plant, vcu) = clean_run(ramp(), 100, true);
    let dtc = DiagnosticEntry {
        name: "FaultMcuTimeout".into(),
        code: 0xC110,
        first_s: 0.25,
        last_s: 0.31,
        count: 7,
        active: false,
    };
    let mut v = NodeReport {
        node: "vcu".into(),
        frames_sent: vcu,
        diagnostics: Some(vec![dtc]),
        ..Default::default()
    };
    v.stats.diag.requests = 9;
    v.stats.diag.calibration_writes = 2;
    v.stats.diag.ecu_resets = 1;
    let p = NodeReport {
        node: "plant".into(),
        frames_sent: plant,
        diagnostics: Some(vec![]),
        ..Default::default()
    };
    let mut m = meta(Some(120.0));
    m.criteria =
        criteria("fault_memory.vcu = { max = 0 }\nfault_memory.plant = 0\ncalibration_writes.vcu = 0\necu_resets.vcu = 1")?;
    let a = analyze(frames.clone(), &m, &[p.clone(), v]);
    let s = &a.summary;
    assert_eq!(s.fault_memory.vcu.as_ref().map(Vec::len), Some(1));
    let got: Vec<(&str, bool)> = s.criteria.iter().map(|c| (c.metric, c.pass)).collect();
    assert_eq!(
        got,
        [
            ("calibration_writes.vcu", false),
            ("ecu_resets.vcu", true),
            ("fault_memory.plant", true),
            ("fault_memory.vcu", false)
        ]
    );
    assert!(!s.pass);
    let json = serde_json::to_value(s)?;
    assert_eq!(json["fault_memory"]["vcu"][0]["code"], 0xC110);
    assert_eq!(json["diag"]["vcu"]["calibration_writes"], 2);
    let md = report::markdown::render(s, &[], &a.notes);
    assert!(md.contains("| 0xC110 | FaultMcuTimeout | 0.25 | 0.31 | 7 | no |"), "{md}");
    assert!(md.contains("1 ECU resets, 2 calibration writes."), "{md}");
    // A VCU whose report says nothing of its fault memory (a client of the user's): null, and a gate on
    // it fails rather than passing on a 0 nobody measured.
    let quiet = NodeReport { node: "vcu".into(), frames_sent: vcu, ..Default::default() };
    let a = analyze(frames, &m, &[p, quiet]);
    assert_eq!(a.summary.fault_memory.vcu, None);
    let dv = a.summary.criteria.iter().find(|c| c.metric == "fault_memory.vcu").map(|c| (c.value, c.pass));
    assert_eq!(dv, Some((MetricValue::Null, false)));
    Ok(())
}

#[test]
fn a_refused_rt_is_said_not_hidden_behind_a_normal_looking_run() -> Result<(), Box<dyn std::error::Error>> {
    use evsil_node::clock::RtStatus;
    let (frames, plant, vcu) = clean_run(ramp(), 100, true);
    let mut m = meta(Some(120.0));
    m.mode = Mode::Realtime;
    let refused = RtStatus {
        sched_fifo: false,
        mlockall: true,
        note: "SCHED_FIFO refused (Operation not permitted)".into(),
    };
    let granted = RtStatus { sched_fifo: true, mlockall: true, note: String::new() };
    let p = NodeReport { node: "plant".into(), frames_sent: plant, rt: Some(refused), ..Default::default() };
    let v =
        NodeReport { node: "vcu".into(), frames_sent: vcu, rt: Some(granted.clone()), ..Default::default() };
    let a = analyze(frames.clone(), &m, &[p, v.clone()]);
    let note = a.notes.iter().find(|n| n.starts_with("--rt was refused")).ok_or(format!("{:?}", a.notes))?;
    assert!(note.contains("plant: SCHED_FIFO refused (Operation not permitted)"), "{note}");
    assert!(note.contains("CAP_SYS_NICE") && !note.contains("vcu:"), "{note}");
    let json = serde_json::to_value(&a.summary)?;
    assert_eq!(json["rt"]["plant"]["sched_fifo"], false);
    assert_eq!(json["rt"]["vcu"]["sched_fifo"], true);
    // Granted on both sides, or not asked for: no note.
    let p = NodeReport { node: "plant".into(), frames_sent: plant, rt: Some(granted), ..Default::default() };
    assert!(!analyze(frames.clone(), &m, &[p, v]).notes.iter().any(|n| n.starts_with("--rt")));
    let p = NodeReport { node: "plant".into(), frames_sent: plant, ..Default::default() };
    let v = NodeReport { node: "vcu".into(), frames_sent: vcu, ..Default::default() };
    let a = analyze(frames, &m, &[p, v]);
    assert!(!a.notes.iter().any(|n| n.starts_with("--rt")));
    assert_eq!(serde_json::to_value(&a.summary)?["rt"]["plant"], serde_json::Value::Null);
    Ok(())
}

#[test]
fn the_dtcs_a_tester_would_read_reach_summary_report_and_criteria() -> Result<(), Box<dyn std::error::Error>>
{
    use report::meta::DtcEntry;
    let (frames, plant, vcu) = clean_run(ramp(), 100, true);
    let soc_low: DtcEntry = evsil_dbc::DtcRecord {
        dtc: evsil_dbc::Dtc([0x0A, 0x7D, 0x00]),
        status: 0x2F,
        occurrences: 2,
        description: "SOC low",
    }
    .into();
    assert!(soc_low.test_failed && soc_low.pending && soc_low.confirmed && !soc_low.warning_indicator);
    let v =
        NodeReport { node: "vcu".into(), frames_sent: vcu, dtcs: Some(vec![soc_low]), ..Default::default() };
    let p = NodeReport { node: "plant".into(), frames_sent: plant, ..Default::default() };
    let mut m = meta(Some(120.0));
    m.criteria = criteria("dtcs.vcu = 0\ndtcs.plant = { max = 0 }")?;
    let a = analyze(frames.clone(), &m, &[p.clone(), v]);
    let s = &a.summary;
    let got: Vec<(&str, MetricValue, bool)> =
        s.criteria.iter().map(|c| (c.metric, c.value, c.pass)).collect();
    // The plant keeps no DTC memory: null, and a gate on it fails rather than passing on a 0
    // nobody measured.
    assert_eq!(
        got,
        [("dtcs.plant", MetricValue::Null, false), ("dtcs.vcu", MetricValue::Number(1.0), false)]
    );
    let json = serde_json::to_value(s)?;
    assert_eq!(json["dtcs"]["vcu"][0]["dtc"], "P0A7D-00");
    assert_eq!(json["dtcs"]["vcu"][0]["status"], 0x2F);
    assert_eq!(json["dtcs"]["vcu"][0]["confirmed"], true);
    assert_eq!(json["dtcs"]["plant"], serde_json::Value::Null);
    let md = report::markdown::render(s, &[], &a.notes);
    assert!(md.contains("| P0A7D-00 | SOC low | 0x2F | yes | yes | no | 2 |"), "{md}");
    // An empty memory passes the gate, and report.md says nothing of it.
    let clean = NodeReport { node: "vcu".into(), frames_sent: vcu, dtcs: Some(vec![]), ..Default::default() };
    m.criteria = criteria("dtcs.vcu = 0")?;
    let a = analyze(frames, &m, &[p, clean]);
    assert!(a.summary.pass, "{:?}", a.summary.criteria);
    assert!(!report::markdown::render(&a.summary, &[], &a.notes).contains("DTCs (vcu)"));
    Ok(())
}

#[test]
fn a_rollback_faster_than_the_speed_signal_is_measured_by_the_odometer() {
    // Down a steep hill at 216 km/h backwards for 10 s: VehicleSpeed says -100 km/h (its DBC
    // minimum), the odometer 600 m.
    let fast = Profile {
        speed_kmh: |_| -100.0,
        target_kmh: |_| 0.0,
        distance_m: |k| f64::from(k) * 0.6,
        ..Profile::default()
    };
    let (frames, _, _) = clean_run(fast, 1001, true);
    let a = analyze(frames, &meta(None), &[]);
    let note = a.notes.iter().find(|n| n.contains("moved backwards"));
    assert!(
        note.is_some_and(|n| n.contains("600 m in all") && n.contains("the speed signal's limit")),
        "{:?}",
        a.notes
    );
}

#[test]
fn a_slow_creep_backwards_and_a_vcu_that_never_drives_get_notes() {
    // -0.06 km/h for 1000 ticks is 0.17 m: no note; for 60 000 ticks (10 min) 10 m: a note, though the
    // speed never goes below the 0.5 km/h of a fast rollback.
    // The plant's odometer counts the creep as driven: 0.06 km/h is 0.167 mm a tick.
    let creep = Profile {
        speed_kmh: |_| -0.06,
        target_kmh: |_| 0.0,
        distance_m: |k| f64::from(k) * 0.06 / 3.6 * 0.01,
        ..Profile::default()
    };
    let (frames, _, _) = clean_run(creep, 1000, true);
    let a = analyze(frames, &meta(None), &[]);
    assert!(!a.notes.iter().any(|n| n.contains("backwards")), "{:?}", a.notes);
    let (frames, _, _) = clean_run(creep, 60_000, true);
    let a = analyze(frames, &meta(None), &[]);
    let note = a.notes.iter().find(|n| n.contains("moved backwards"));
    assert!(note.is_some_and(|n| n.contains("10 m in all")), "{:?}", a.notes);
    // Stuck in READY while the cycle asks for 30 km/h.
    let stuck = Profile {
        speed_kmh: |_| 0.0,
        target_kmh: |_| 30.0,
        vcu_state: |_| evsil_dbc::msg::val::VcuState::Ready,
        ..Profile::default()
    };
    let (frames, _, _) = clean_run(stuck, 500, true);
    let a = analyze(frames, &meta(None), &[]);
    assert!(a.notes.iter().any(|n| n.contains("the VCU never drove: it stayed in READY")), "{:?}", a.notes);
    let (frames, _, _) = clean_run(ramp(), 500, true);
    assert!(!analyze(frames, &meta(None), &[]).notes.iter().any(|n| n.contains("never drove")));
}

#[test]
fn a_run_the_plant_ended_early_does_not_complete_its_duration() -> Result<(), ReportError> {
    let (frames, _, _) = clean_run(ramp(), 500, true);
    let mut m = meta(Some(120.0));
    m.criteria = criteria("duration_completed = true")?;
    m.duration_s = Some(1180.0);
    let a = analyze(frames.clone(), &m, &[]);
    assert!(a.summary.scenario_completed);
    assert_eq!(a.summary.duration_completed, Some(false));
    assert!(!a.summary.pass, "{:?}", a.summary.criteria);
    m.duration_s = Some(5.0);
    let a = analyze(frames.clone(), &m, &[]);
    assert_eq!(a.summary.duration_completed, Some(true));
    assert!(a.summary.pass, "{:?}", a.summary.criteria);
    m.duration_s = None;
    assert_eq!(analyze(frames, &m, &[]).summary.duration_completed, None);
    Ok(())
}
