//! The plant's E2E rejections reach the summary: the real plant and VCU in one
//! process (`evsil_node::inproc`), 40 `VCU_MotorCmd` frames with a wrong CRC
//! handed to the plant next to the real ones, the nodes' exit reports through
//! their JSON form into the analysis. Before `NodeStats`, the plant counted
//! them (`e2e_crc_error: 40`) and `e2e_rejected.plant` said 0.

#[allow(unused_imports)]
use evsil_report as report;

use evsil_dbc::e2e::protect_with_counter;
use evsil_dbc::msg::{self, defs, val};
use evsil_dbc::{CanFrame, Diagnostic, Message, Node, NodeStats, RxFrame, Tick, Timestamp};
use evsil_ecu::{DriveCycle, DriverConfig, VcuConfig, VcuNode};
use evsil_plant::{PlantNode, PlantNodeConfig};
use report::{analyze, Mode, NodeReport, RunMeta};
use std::time::Duration;

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Ticks in which the plant gets one extra command with a wrong CRC.
const BAD_TICKS: std::ops::Range<u64> = 200..240;

/// The plant with a corrupting bus in front of it.
struct Corrupted {
    plant: PlantNode,
    bad: CanFrame,
    rx: Vec<RxFrame>,
    /// Frames handed to the plant.
    given: u64,
}

impl Node for Corrupted {
    fn name(&self) -> &'static str {
        self.plant.name()
    }

    fn tick(&mut self, tick: &Tick, rx: &[RxFrame], tx: &mut Vec<CanFrame>) {
        if BAD_TICKS.contains(&tick.index) {
            self.rx.clear();
            self.rx.extend_from_slice(rx);
            self.rx.push(RxFrame::new(Timestamp(tick.now.as_nanos() as u64), self.bad));
            self.given += self.rx.len() as u64;
            self.plant.tick(tick, &self.rx, tx);
        } else {
            self.given += rx.len() as u64;
            self.plant.tick(tick, rx, tx);
        }
    }

    fn finished(&self) -> bool {
        self.plant.finished()
    }

    fn stats(&self) -> NodeStats {
        self.plant.stats()
    }

    fn diagnostics(&self) -> Vec<Diagnostic> {
        self.plant.diagnostics()
    }
}

/// A full-torque command with a valid counter and a CRC that is certainly wrong.
fn bad_command() -> Result<CanFrame, Box<dyn std::error::Error>> {
    let m =
        msg::VcuMotorCmd { motor_mode: val::MotorMode::Drive, motor_torque_req: 250.0, ..Default::default() };
    let mut f = m.encode()?;
    protect_with_counter(&defs::VCU_MOTOR_CMD, &mut f, 3)?;
    f.data_mut()[0] ^= 0xFF;
    Ok(f)
}

#[test]
fn plant_crc_rejections_reach_summary_and_report() -> TestResult {
    let mut cfg = PlantNodeConfig::seed_default();
    cfg.duration = Some(Duration::from_secs(5));
    let mut plant = Corrupted { plant: PlantNode::new(cfg)?, bad: bad_command()?, rx: Vec::new(), given: 0 };
    let mut vcu =
        VcuNode::new(DriveCycle::step(50.0, 5.0)?, &DriverConfig::default(), &VcuConfig::default())?;
    let mut stamps = evsil_node::protocol::stamp::VirtualStamp::new(Timestamp(0));
    let mut frames = Vec::new();
    let pair = evsil_node::inproc::run_pair(
        &mut plant,
        &mut vcu,
        None,
        evsil_node::protocol::Session::DEFAULT,
        |f| frames.push((stamps.stamp(f), *f)),
    );

    // The node: every bad frame rejected for its CRC, and nothing else rejected.
    let n = BAD_TICKS.end - BAD_TICKS.start;
    let stats = plant.stats();
    let motor = stats.e2e.get("VCU_MotorCmd").copied().unwrap_or_default();
    assert_eq!((motor.crc_error, motor.rejected()), (n, n), "{motor:?}");
    assert_eq!(stats.rejected(), n, "{stats:?}");
    // The counts add up: every frame the plant got is counted once.
    assert_eq!(stats.received(), plant.given);
    // No bad value reached the model: the MCU never left RUN for a safe state.
    assert_eq!(stats.reactions.safe_state_entries, 0);

    // The exit report, through JSON as the processes write it.
    let reports = [&pair.master, &pair.follower]
        .into_iter()
        .map(|r| Ok(NodeReport::from_json(&serde_json::to_string_pretty(r)?)?))
        .collect::<Result<Vec<_>, Box<dyn std::error::Error>>>()?;
    let p = &reports[0];
    assert_eq!(p.node, "plant");
    assert_eq!(p.e2e_rejected, n);
    assert_eq!(p.counters.get("e2e_crc_error"), Some(&n));
    assert_eq!(p.stats, stats);

    // The analysis: summary.json, the criteria metric and report.md.
    let mut meta = RunMeta::new("step_50", Mode::Mem, "mem");
    meta.kind = "acceleration".into();
    let a = analyze(frames.iter().copied(), &meta, &reports);
    assert_eq!((a.summary.e2e_rejected.plant, a.summary.e2e_rejected.vcu), (Some(n), Some(0)));
    let json: serde_json::Value = serde_json::from_str(&a.summary_json()?)?;
    assert_eq!(json["e2e_rejected"]["plant"], serde_json::json!(n), "{}", json["e2e_rejected"]);
    let table: toml::Table = format!("\"e2e_rejected.plant\" = {n}\n").parse()?;
    let verdicts = report::check(&report::load_criteria(&table)?, &a.summary);
    assert!(verdicts.iter().all(|v| v.pass), "{verdicts:?}");
    let dir = std::env::temp_dir().join(format!("evsil-report-rejections-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    a.write_with(&dir, report::WriteOptions { plots: false, trace_csv: true, plot_text: Some(false) })?;
    let md = std::fs::read_to_string(dir.join("report.md"))?;
    std::fs::remove_dir_all(&dir)?;
    let row = md.lines().find(|l| l.starts_with("| plant |")).ok_or("no plant row in report.md")?;
    let cells: Vec<&str> = row.split('|').map(str::trim).collect();
    // | node | frames sent | frames logged | E2E rejected | ...
    assert_eq!(cells.get(4).copied(), Some(n.to_string().as_str()), "{row}");
    Ok(())
}
