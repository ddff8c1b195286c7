//! What the caller knows about a run besides its frames: the scenario, the
//! mode, the wall time, and the exit reports of the node processes.

use super::criteria::Criteria;
use super::error::ReportError;
use std::collections::BTreeMap;
use std::path::Path;

/// How the run was clocked and connected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Two processes, virtual time: the plant waits for the VCU's `SIL_TickAck`.
    Lockstep,
    /// Two processes on the wall clock, 10 ms ticks.
    Realtime,
    /// Both nodes in one process on an in-memory bus.
    Mem,
}

impl Mode {
    /// The name used on the command line and in summary.json.
    pub fn name(self) -> &'static str {
        match self {
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
            Self::Mem => "mem",
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Mode {
    type Err = ReportError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "lockstep" => Ok(Self::Lockstep),
            "realtime" => Ok(Self::Realtime),
            "mem" => Ok(Self::Mem),
            other => Err(ReportError::BadMode(other.to_string())),
        }
    }
}

/// The run as the caller (`evsil run`) describes it.
#[derive(Debug, Clone)]
pub struct RunMeta {
    /// Scenario name (the title of every plot and of report.md).
    pub scenario: String,
    /// Scenario kind as the scenario file names it ("acceleration", "hill", "cycle", "range", ...);
    /// informative only.
    pub kind: String,
    /// Clocking and transport.
    pub mode: Mode,
    /// The bus URL the nodes used.
    pub bus: String,
    /// Wall-clock duration of the run, s (measured by the caller).
    pub wall_time_s: f64,
    /// Target speed of acceleration and hill scenarios, km/h (`None` for drive cycles).
    pub target_kmh: Option<f64>,
    /// The scenario's `[pass]` table, already validated by [`super::load_criteria`].
    pub criteria: Criteria,
}

impl RunMeta {
    /// A run description without target speed or pass criteria.
    pub fn new(scenario: impl Into<String>, mode: Mode, bus: impl Into<String>) -> Self {
        Self {
            scenario: scenario.into(),
            kind: String::new(),
            mode,
            bus: bus.into(),
            wall_time_s: 0.0,
            target_kmh: None,
            criteria: Criteria::default(),
        }
    }
}

/// p50 / p99 / max of a timing distribution, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Percentiles {
    /// Median, us.
    pub p50: f64,
    /// 99th percentile, us.
    pub p99: f64,
    /// Largest value, us.
    pub max: f64,
}

/// The exit report a node process writes (`--report FILE`). Only the fields
/// the analysis uses are read; others are ignored, so the shells may add more.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct NodeReport {
    /// "plant" or "vcu".
    pub node: String,
    /// Frames the node handed to its transport (SIL_ frames included).
    pub frames_sent: u64,
    /// Frames the node received from other senders.
    pub frames_received: u64,
    /// Ticks that started a whole period or more late.
    pub deadline_misses: u64,
    /// Frames the node rejected in its E2E checks (sum over reasons).
    pub e2e_rejected: u64,
    /// The node's own counters, by name.
    #[serde(default)]
    pub counters: BTreeMap<String, u64>,
    /// Wake-up lateness against the ideal tick grid (real time only).
    #[serde(default)]
    pub tick_lateness_us: Option<Percentiles>,
}

impl NodeReport {
    /// Parses a report from its JSON text.
    pub fn from_json(text: &str) -> Result<Self, ReportError> {
        serde_json::from_str(text)
            .map_err(|source| ReportError::NodeReport { origin: "<text>".into(), source })
    }

    /// Reads a report file.
    pub fn load(path: &Path) -> Result<Self, ReportError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ReportError::Read { path: path.to_path_buf(), source })?;
        serde_json::from_str(&text)
            .map_err(|source| ReportError::NodeReport { origin: path.display().to_string(), source })
    }

    /// Which side of the bench wrote this report, if it is one the analysis knows.
    pub fn side(&self) -> Option<Side> {
        match self.node.as_str() {
            "plant" => Some(Side::Plant),
            "vcu" => Some(Side::Vcu),
            _ => None,
        }
    }
}

/// The two sides of the bench. The plant plays MCU, BMS and ESC; the VCU is the software under test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    /// The plant process (DBC transmitters MCU, BMS, ESC).
    Plant,
    /// The VCU process (DBC transmitter VCU).
    Vcu,
}

impl Side {
    /// Both sides, plant first.
    pub const ALL: [Side; 2] = [Side::Plant, Side::Vcu];

    /// "plant" or "vcu".
    pub fn name(self) -> &'static str {
        match self {
            Self::Plant => "plant",
            Self::Vcu => "vcu",
        }
    }

    /// The side a DBC transmitter belongs to.
    pub fn of_transmitter(node: &str) -> Option<Self> {
        match node {
            "MCU" | "BMS" | "ESC" => Some(Self::Plant),
            "VCU" => Some(Self::Vcu),
            _ => None,
        }
    }
}

/// One value per side, serialised as `{ "plant": ..., "vcu": ... }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct PerSide<T> {
    /// The plant's value.
    pub plant: T,
    /// The VCU's value.
    pub vcu: T,
}

impl<T> PerSide<T> {
    /// The value of one side.
    pub fn get(&self, side: Side) -> &T {
        match side {
            Side::Plant => &self.plant,
            Side::Vcu => &self.vcu,
        }
    }

    /// The value of one side, mutably.
    pub fn get_mut(&mut self, side: Side) -> &mut T {
        match side {
            Side::Plant => &mut self.plant,
            Side::Vcu => &mut self.vcu,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_shell_report_json_and_ignores_extra_fields() -> Result<(), ReportError> {
        let text = r#"{
            "node": "vcu", "mode": "realtime", "bus": "udp://239.0.0.1:5000", "ticks": 1000,
            "frames_sent": 3010, "frames_received": 6020, "deadline_misses": 2, "e2e_rejected": 5,
            "tick_lateness_us": { "p50": 41.0, "p99": 180.0, "max": 912.5, "count": 1000 },
            "counters": { "rejected_crc": 5, "safe_entries": 1 }, "exit_reason": "scenario end"
        }"#;
        let r = NodeReport::from_json(text)?;
        assert_eq!(r.side(), Some(Side::Vcu));
        assert_eq!((r.frames_sent, r.frames_received, r.deadline_misses, r.e2e_rejected), (3010, 6020, 2, 5));
        assert_eq!(r.tick_lateness_us, Some(Percentiles { p50: 41.0, p99: 180.0, max: 912.5 }));
        assert_eq!(r.counters.get("safe_entries"), Some(&1));
        let lockstep = NodeReport::from_json(
            r#"{"node":"plant","frames_sent":1,"frames_received":0,"deadline_misses":0,"e2e_rejected":0,"tick_lateness_us":null}"#,
        )?;
        assert_eq!((lockstep.side(), lockstep.tick_lateness_us), (Some(Side::Plant), None));
        Ok(())
    }

    #[test]
    fn a_report_without_frame_counts_is_an_error() {
        let e = NodeReport::from_json(r#"{"node":"plant"}"#).map(|_| ()).map_err(|e| e.to_string());
        assert!(e.as_ref().is_err_and(|m| m.contains("frames_sent")), "{e:?}");
        assert!(NodeReport::from_json("not json").is_err());
        assert!(matches!("rt".parse::<Mode>(), Err(ReportError::BadMode(_))));
        assert_eq!("realtime".parse::<Mode>().ok(), Some(Mode::Realtime));
    }
}
