//! The analysis on frames from the real nodes: the plant and the VCU run in
//! one process (`evsil_node::inproc`, the engine of `evsil run --bus mem`),
//! every frame goes to the analysis, the nodes' exit reports go through
//! their JSON form into [`report::NodeReport`]. `EVSIL_REPORT_KEEP=DIR` keeps
//! the run directory for a look at the plots.

#[allow(unused_imports)]
use evsil_report as report;

use evsil_dbc::{CanFrame, Timestamp};
use evsil_ecu::{DriveCycle, DriverConfig, VcuConfig, VcuNode};
use evsil_plant::{PlantNode, PlantNodeConfig};
use report::{analyze, Mode, NodeReport, RunMeta};
use std::time::Duration;

type TestResult = Result<(), Box<dyn std::error::Error>>;
type Run = (Vec<(Timestamp, CanFrame)>, Vec<NodeReport>);

fn run(cycle: DriveCycle, seconds: u64) -> Result<Run, Box<dyn std::error::Error>> {
    let mut cfg = PlantNodeConfig::seed_default();
    cfg.duration = Some(Duration::from_secs(seconds));
    let mut plant = PlantNode::new(cfg)?;
    let mut vcu = VcuNode::new(cycle, &DriverConfig::default(), &VcuConfig::default())?;
    let mut stamps = evsil_node::protocol::stamp::VirtualStamp::new(Timestamp(0));
    let mut frames = Vec::new();
    let pair = evsil_node::inproc::run_pair(
        &mut plant,
        &mut vcu,
        None,
        evsil_node::protocol::Session::DEFAULT,
        |f| frames.push((stamps.stamp(f), *f)),
    );
    // Through JSON, as the processes hand their reports to `evsil run`.
    let reports = [pair.master, pair.follower]
        .iter()
        .map(|r| Ok(NodeReport::from_json(&serde_json::to_string(r)?)?))
        .collect::<Result<Vec<_>, Box<dyn std::error::Error>>>()?;
    Ok((frames, reports))
}

#[test]
fn full_throttle_step_through_the_real_nodes() -> TestResult {
    let (frames, reports) = run(DriveCycle::step(100.0, 15.0)?, 15)?;
    let mut meta = RunMeta::new("step_100", Mode::Mem, "mem");
    meta.kind = "acceleration".into();
    meta.target_kmh = Some(100.0);
    let a = analyze(frames.iter().copied(), &meta, &reports);
    let s = &a.summary;
    // Every frame the shells counted as sent is in the log, and nothing else.
    assert!(s.log_complete, "{:?} vs {:?}", s.frames_logged, s.frames_sent);
    assert_eq!(s.frames_sent.plant, Some(s.frames_logged.plant));
    assert_eq!((s.frames_undecodable, s.frames_e2e_invalid, s.frames_logged.other), (0, 0, 0));
    // Ticks 0..=1500, each answered by the VCU, the last one flagged.
    assert_eq!((s.ticks, s.ticks_missing, s.ticks_unanswered), (1501, 0, 0));
    assert_eq!(s.sim_time_s, 15.0);
    assert!(s.scenario_completed);
    // The prototype's full-throttle 0-50 km/h time (the plant's and the VCU's requirement).
    let t50 = s.t_0_50_s.unwrap_or(f64::NAN);
    assert!((t50 - 3.1).abs() <= 0.2, "t_0_50 = {t50} s");
    assert_eq!(s.target_reached, Some(true));
    assert!(a.notes.is_empty(), "{:?}", a.notes);

    // The whole chain is deterministic: a second run gives the same trace, byte for byte.
    let (again, _) = run(DriveCycle::step(100.0, 15.0)?, 15)?;
    let b = analyze(again, &meta, &reports);
    let (mut csv_a, mut csv_b) = (Vec::new(), Vec::new());
    a.write_trace_csv(&mut csv_a)?;
    b.write_trace_csv(&mut csv_b)?;
    assert!(csv_a == csv_b, "two in-process runs gave different traces");

    if let Ok(dir) = std::env::var("EVSIL_REPORT_KEEP") {
        std::fs::create_dir_all(&dir)?;
        a.write(std::path::Path::new(&dir))?;
    }
    Ok(())
}
