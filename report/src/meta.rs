//! What the caller knows about a run besides its frames: the scenario, the
//! mode, the wall time, and the exit reports of the node processes.

use super::criteria::Criteria;

pub use evsil_node::protocol::Session;
pub use evsil_node::report::{DiagnosticEntry, DtcEntry, NodeReport, Percentiles};
pub use evsil_node::{Mode, Side};

/// The run as the caller (`evsil run`) describes it.
#[derive(Debug, Clone)]
pub struct RunMeta {
    /// Scenario name (the title of every plot and of report.md).
    pub scenario: String,
    /// Scenario kind as the bench infers it from the scenario ("acceleration", "hill" or
    /// "cycle"); informative only.
    pub kind: String,
    /// Clocking and transport.
    pub mode: Mode,
    /// The bus URL the nodes used.
    pub bus: String,
    /// Wall-clock duration of the run, s (measured by the caller).
    pub wall_time_s: f64,
    /// Time in the in-process engine's tick loop, s: both nodes' ticks and
    /// the exchange of frames, without writing the log (`--bus mem` only).
    pub engine_time_s: Option<f64>,
    /// The scenario's duration, s (`None`: not known): a plant that ends
    /// before it (at SOC_min) gets a note.
    pub duration_s: Option<f64>,
    /// Target speed of acceleration and hill scenarios, km/h (`None` for drive cycles).
    pub target_kmh: Option<f64>,
    /// The scenario's drive cycle as the bench knows it: the speed error is
    /// measured against it when the VCU's reported target does not follow it
    /// (`None`: against the reported target).
    pub cycle: Option<evsil_ecu::cycle::DriveCycle>,
    /// The scenario's `[pass]` table, already validated by [`super::load_criteria`].
    pub criteria: Criteria,
    /// The run's protocol session, when known: `SIL_Tick`s of another
    /// session in the log are not the run's and are left out of the trace.
    pub session: Option<Session>,
    /// Why the run went wrong, as the caller saw it (a process died or
    /// stalled, the run was interrupted): such a run never passes.
    pub failure: Option<String>,
    /// The run was stopped by SIGINT or SIGTERM before the scenario's end.
    pub interrupted: bool,
    /// What the recorder counted (`None`: no recorder, as in process).
    pub recorder: Option<RecorderCounts>,
    /// The evsil build that made the run, as `evsil --version` names it
    /// after "evsil " (version and commit); `None` when the caller does not say.
    pub evsil: Option<String>,
    /// The nodes under test that are not evsil's own, as given to `--vcu` /
    /// `--plant` (a program, a command line, `external`, `fmu:...`); `None`:
    /// evsil's.
    pub under_test: PerSide<Option<String>>,
}

/// What the recorder counted while it logged the run: how complete its view
/// of the bus was, and how much it had to put back in order (lockstep).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct RecorderCounts {
    /// Frames written to the log (its own `SIL_RecorderAck`s included).
    pub frames_logged: u64,
    /// Frames its transport delivered.
    pub received: u64,
    /// Datagrams or frames its transport could not read, skipped.
    pub malformed: u64,
    /// Lockstep: frames of senders outside the run, logged on the `foreign` channel.
    pub foreign: u64,
    /// Lockstep: markers (`SIL_Tick`, `SIL_TickAck`) that never reached it;
    /// their frames are logged with the next tick.
    pub lost_markers: u64,
    /// Lockstep: parts of a tick (one sender's frames) the kernel delivered
    /// out of the order sent, logged in the order their sender stamped them
    /// (UDP; docs/protocol.md).
    pub reordered_parts: u64,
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
            engine_time_s: None,
            duration_s: None,
            target_kmh: None,
            cycle: None,
            criteria: Criteria::default(),
            session: None,
            failure: None,
            interrupted: false,
            recorder: None,
            evsil: None,
            under_test: PerSide::default(),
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

impl<T> PerSide<Option<T>> {
    /// Neither side has a value (serde's `skip_serializing_if`).
    pub fn is_none(&self) -> bool {
        self.plant.is_none() && self.vcu.is_none()
    }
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
    fn reads_the_node_report_json_and_ignores_extra_fields() -> Result<(), Box<dyn std::error::Error>> {
        let text = r#"{
            "node": "vcu", "mode": "realtime", "bus": "udp://239.0.0.1:5000", "ticks": 1000,
            "sim_time_s": 9.99, "frames_sent": 3010, "frames_received": 6020, "send_errors": 0,
            "deadline_misses": 2, "lockstep_missing_frames": 0, "e2e_rejected": 5,
            "tick_lateness_us": { "p50": 41.0, "p99": 180.0, "max": 912.5, "count": 1000 },
            "tick_work_us": null, "rt": null, "bus_stats": {}, "peak_rss_kb": 0,
            "counters": { "rejected_crc": 5, "safe_entries": 1 }, "exit_reason": "scenario end",
            "a_field_from_a_later_version": 1
        }"#;
        let r = NodeReport::from_json(text)?;
        assert_eq!(r.side(), Some(Side::Vcu));
        assert_eq!(r.mode, Mode::Realtime);
        assert_eq!((r.frames_sent, r.frames_received, r.deadline_misses, r.e2e_rejected), (3010, 6020, 2, 5));
        assert_eq!(r.tick_lateness_us, Some(Percentiles { p50: 41.0, p99: 180.0, max: 912.5, count: 1000 }));
        assert_eq!(r.counters.get("safe_entries"), Some(&1));
        Ok(())
    }

    #[test]
    fn a_report_without_frame_counts_is_an_error() {
        let e = NodeReport::from_json(r#"{"node":"plant"}"#).map(|_| ()).map_err(|e| format!("{e:#}"));
        assert!(e.is_err(), "{e:?}");
        assert!(NodeReport::from_json("not json").is_err());
        assert!("rt".parse::<Mode>().is_err());
        assert_eq!("realtime".parse::<Mode>().ok(), Some(Mode::Realtime));
    }
}
