//! `summary.json`: the run's metrics, computed from the trace rows, the frame
//! counts and the node reports.
//!
//! Field order is the struct's. Between two identical lockstep runs only
//! `wall_time_s`, `engine_time_s`, `mode`, `bus` and `tick_jitter_us` may differ (and the
//! `criteria` verdicts that use them); everything else is a function of the
//! recorded frames and the node reports' frame counts.

use super::criteria::Verdict;
use super::meta::{Mode, NodeReport, PerSide, Percentiles, RunMeta, Side};
use super::trace::{Trace, TraceRow};
use evsil_ecu::cycle::{CycleCursor, DriveCycle};

/// Speed a target counts as reached at: this far below it, km/h.
pub const TARGET_TOLERANCE_KMH: f64 = 0.5;
/// The part of the time after reaching the target over which the cruise throttle is averaged.
pub const CRUISE_WINDOW_FRACTION: f64 = 0.2;

/// Frames in the log by the side the DBC names as transmitter, plus IDs outside the DBC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct FramesLogged {
    /// Decoded frames of MCU, BMS and ESC messages (the plant).
    pub plant: u64,
    /// Decoded frames of VCU messages.
    pub vcu: u64,
    /// Frames with IDs the DBC does not define.
    pub other: u64,
}

impl FramesLogged {
    /// The plant's and the VCU's counts.
    pub fn per_side(&self) -> PerSide<u64> {
        PerSide { plant: self.plant, vcu: self.vcu }
    }
}

/// The bus protocol's own frames in the log: how the nodes and the recorder
/// kept lockstep, not what the scenario did (none in real time or in process).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FramesProtocol {
    /// The VCU's start-up announcements (`SIL_TickAck` with the HELLO index).
    pub hello: u64,
    /// The recorder's flow control (`SIL_RecorderAck`).
    pub recorder_acks: u64,
}

/// The fields of `summary.json` that describe how the run was made (its
/// clocking and transport, the protocol's own frames, the recorder's view of
/// the bus, the build of evsil), not what the scenario did: runs of one
/// scenario in process, in lockstep over any bus, or from a golden file agree
/// on every other field. tests/python/test_soak_flood.py keeps a copy
/// (`NOT_RESULTS`): change both.
pub const RUN_DESCRIPTION: &[&str] = &[
    "evsil",
    "mode",
    "bus",
    "wall_time_s",
    "engine_time_s",
    "tick_jitter_us",
    "frames_protocol",
    "recorder",
    "peer_reordered",
];

/// The run's metrics. See `docs/report.md` for each field.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    /// What `speed_rms_error_kmh` was measured against (a note says when it
    /// was the cycle; not in summary.json).
    #[serde(skip)]
    pub speed_reference: SpeedReference,
    /// The evsil build that made the run (version and commit, as `evsil
    /// --version` prints them); null when not known.
    pub evsil: Option<String>,
    /// The nodes under test that are not evsil's own (`--vcu`, `--plant` as
    /// given); left out of summary.json when both are evsil's.
    #[serde(skip_serializing_if = "PerSide::is_none")]
    pub under_test: PerSide<Option<String>>,
    /// Scenario name.
    pub scenario: String,
    /// Scenario kind.
    pub kind: String,
    /// Run mode.
    pub mode: Mode,
    /// Bus URL.
    pub bus: String,
    /// Scenario time of the last row, s.
    pub sim_time_s: f64,
    /// Wall-clock duration of the run, s.
    pub wall_time_s: f64,
    /// Time in the in-process engine's tick loop (`--bus mem`), s; null otherwise.
    pub engine_time_s: Option<f64>,
    /// Rows in the trace.
    pub ticks: u64,
    /// Tick indices lost between `SIL_Tick` frames.
    pub ticks_missing: u64,
    /// Rows without any VCU frame answering them.
    pub ticks_unanswered: u64,
    /// The log holds the plant's last tick (`TickEnd = 1`).
    pub scenario_completed: bool,
    /// The run lasted the scenario's whole duration (within a tick and a
    /// half): false for one the plant ended early (the battery at SOC_min),
    /// whose metrics are of the part driven; null when the duration is not
    /// known (an analysis without the scenario).
    pub duration_completed: Option<bool>,
    /// Distance at the last row, km.
    pub distance_km: Option<f64>,
    /// First time the speed reaches 50 km/h, s.
    pub t_0_50_s: Option<f64>,
    /// First time the speed reaches 100 km/h, s.
    pub t_0_100_s: Option<f64>,
    /// Highest speed, km/h.
    pub v_max_kmh: Option<f64>,
    /// RMS of target minus actual speed over all rows, km/h.
    pub speed_rms_error_kmh: Option<f64>,
    /// Net battery energy (out - in), kWh.
    pub energy_kwh: Option<f64>,
    /// Net battery energy per distance, kWh/100 km.
    pub consumption_kwh_per_100km: Option<f64>,
    /// Energy taken up by the battery, kWh.
    pub regen_kwh: Option<f64>,
    /// SOC of the first row, %.
    pub soc_start: Option<f64>,
    /// SOC of the last row, %.
    pub soc_end: Option<f64>,
    /// The scenario's target speed, km/h.
    pub target_kmh: Option<f64>,
    /// Speed reached target - 0.5 km/h.
    pub target_reached: Option<bool>,
    /// First time the speed reaches target - 0.5 km/h, s.
    pub t_target_s: Option<f64>,
    /// Mean throttle over the last 20 % of the time after the target was reached, %.
    pub throttle_at_target_pct: Option<f64>,
    /// Frames in the log.
    pub frames_total: u64,
    /// Frames each node sent (its report), null without a report.
    pub frames_sent: PerSide<Option<u64>>,
    /// Frames in the log per transmitting side.
    pub frames_logged: FramesLogged,
    /// The protocol's own frames, not counted in `frames_total`, `frames_sent` or `frames_logged`.
    pub frames_protocol: FramesProtocol,
    /// Frames of senders outside the run in the log (the lockstep log's
    /// `foreign` channel, `SIL_Tick`s of another session): not analysed.
    pub frames_outside_run: u64,
    /// Frames each node dropped as not the run's (lockstep: protocol frames
    /// of another session or that do not decode, frames from other senders).
    pub foreign_dropped: PerSide<Option<u64>>,
    /// Ticks each node put its peer's frames back into the order the peer
    /// stamped them before running the tick (lockstep over UDP, where the
    /// kernel may deliver one sender's frames out of order; its report).
    pub peer_reordered: PerSide<Option<u64>>,
    /// Datagrams or frames each node's transport could not read (malformed,
    /// truncated), from its bus counters.
    pub bus_malformed: PerSide<Option<u64>>,
    /// What the recorder counted (null without one, as in process).
    pub recorder: Option<crate::RecorderCounts>,
    /// Frames with a DBC ID that do not decode.
    pub frames_undecodable: u64,
    /// E2E-protected frames with a wrong CRC.
    pub frames_e2e_invalid: u64,
    /// Frames each node rejected in its E2E checks (its report).
    pub e2e_rejected: PerSide<Option<u64>>,
    /// SecOC verdicts per node, summed over its authenticated messages (its
    /// report; docs/secoc.md): frames that passed E2E, by reason.
    pub secoc: PerSide<Option<evsil_dbc::secoc::SecocCounts>>,
    /// Frames each node's SecOC checks rejected, for any reason (the sum of
    /// `secoc`'s rejections; as `e2e_rejected` is of E2E's).
    pub secoc_rejected: PerSide<Option<u64>>,
    /// What each node's diagnostic server served (its report; docs/diagnostics.md).
    pub diag: PerSide<Option<evsil_dbc::DiagCounts>>,
    /// Each node's own fault memory at its exit (the VCU's: its monitors'
    /// fault codes and records, docs/vcu.md; not the UDS DTC memory a tester
    /// reads, docs/diagnostics.md); null for a node whose report does not say.
    pub fault_memory: PerSide<Option<Vec<crate::meta::DiagnosticEntry>>>,
    /// The DTCs a tester would read from each node at its exit, those whose
    /// status records a failure, with their ISO 14229-1 status
    /// (docs/diagnostics.md); null for a node without a UDS DTC memory (the
    /// plant) or whose report does not say.
    pub dtcs: PerSide<Option<Vec<crate::meta::DtcEntry>>>,
    /// Times each node entered its safe state (its report's
    /// `stats.reactions.safe_state_entries`: the plant's MCU safe torque off,
    /// the VCU's SAFE).
    pub safe_state_entries: PerSide<Option<u64>>,
    /// Late ticks per node (its report).
    pub deadline_misses: PerSide<Option<u64>>,
    /// Tick wake-up lateness per node (its report, real time), us.
    pub tick_jitter_us: PerSide<Option<Percentiles>>,
    /// What `--rt` obtained per node (its report's `rt`: SCHED_FIFO, locked
    /// memory, why either was refused); null for a node that did not ask.
    pub rt: PerSide<Option<evsil_node::clock::RtStatus>>,
    /// Every node that reported: frames logged == frames sent.
    pub log_complete: bool,
    /// The run was stopped by SIGINT or SIGTERM before the scenario's end.
    pub interrupted: bool,
    /// Why the run cannot pass whatever its criteria say: it was interrupted,
    /// lost a process or stalled (as the launcher saw it), or the scenario did
    /// not finish (no `TickEnd` in the log). Null for a run that completed.
    pub failure: Option<String>,
    /// The run completed (no `failure`) and every criterion passed.
    pub pass: bool,
    /// The criteria with their values and verdicts.
    pub criteria: Vec<Verdict>,
}

impl Summary {
    /// Why the run did not pass, in one line: its `failure`, else the criteria
    /// that failed (`speed_rms_error_kmh = 1.25 (wanted <= 1)`); `None` for a
    /// run that passed.
    pub fn why_not_passed(&self) -> Option<String> {
        if let Some(f) = &self.failure {
            return Some(f.clone());
        }
        if self.pass {
            return None;
        }
        Some(
            super::criteria::failed_line(&self.criteria)
                .unwrap_or_else(|| "the run did not pass".to_string()),
        )
    }
}

/// The first report of each side (later duplicates are ignored).
pub fn reports_by_side(reports: &[NodeReport]) -> PerSide<Option<&NodeReport>> {
    let mut by: PerSide<Option<&NodeReport>> = PerSide::default();
    for r in reports {
        if let Some(side) = r.side() {
            let slot = by.get_mut(side);
            if slot.is_none() {
                *slot = Some(r);
            }
        }
    }
    by
}

/// Time the speed first reaches `threshold` km/h: linear interpolation between
/// the last row below it and the first row at or above it (the first row's
/// time if it already is).
pub fn first_reach(rows: &[TraceRow], threshold: f64) -> Option<f64> {
    let mut prev: Option<(f64, f64)> = None;
    for r in rows {
        let Some(v) = r.speed_kmh() else { continue };
        let t = r.time_s();
        if v >= threshold {
            return Some(match prev {
                // prev is below the threshold, so v > vp.
                Some((tp, vp)) => tp + (threshold - vp) / (v - vp) * (t - tp),
                None => t,
            });
        }
        prev = Some((t, v));
    }
    None
}

fn kwh(wh: Option<f64>) -> Option<f64> {
    wh.map(|x| x / 1000.0)
}

/// Mean throttle over the rows in the last `CRUISE_WINDOW_FRACTION` of [t_target, t_end].
fn cruise_throttle(rows: &[TraceRow], t_target: f64) -> Option<f64> {
    let t_end = rows.last()?.time_s();
    let from = t_end - CRUISE_WINDOW_FRACTION * (t_end - t_target).max(0.0);
    let start = rows.partition_point(|r| r.time_s() < from);
    let (sum, n) = rows
        .get(start..)?
        .iter()
        .filter_map(TraceRow::throttle_pct)
        .fold((0.0, 0u64), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// How far a VCU's reported target (`VCU_Status.TargetSpeed`, 0.01 km/h)
/// may be from the scenario's cycle before the cycle becomes the reference,
/// km/h, beyond two ticks of timing either way (a VCU that computes its
/// target a tick early or late is still following the cycle).
pub const TARGET_SLACK_KMH: f64 = 0.05;

/// What the speed error was measured against.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum SpeedReference {
    /// The target the VCU reported, which follows the scenario's cycle (or
    /// no cycle was given to compare with).
    #[default]
    Reported,
    /// The scenario's cycle, because the reported target is not it: a VCU
    /// under test must not grade itself.
    Cycle {
        /// The first row where it is not: time, s, and the reported target
        /// (None: missing), km/h.
        first: (f64, Option<f64>),
        /// The cycle's target there, km/h.
        cycle_kmh: f64,
        /// Rows whose reported target is missing or off the cycle.
        rows: u64,
    },
}

/// The reference for the speed error: the reported target while it follows
/// `cycle`, else the cycle.
fn speed_reference(rows: &[TraceRow], cycle: Option<&DriveCycle>) -> SpeedReference {
    let Some(cycle) = cycle else { return SpeedReference::Reported };
    // The signal carries the cycle only within its range (0..300 km/h): a VCU
    // reporting 300 for a 320 km/h target follows the cycle as far as it can say.
    let (lo_kmh, hi_kmh) = evsil_dbc::msg::defs::VCU_STATUS
        .signal("TargetSpeed")
        .filter(|s| s.max > s.min)
        .map_or((f64::NEG_INFINITY, f64::INFINITY), |s| (s.min, s.max));
    let tick_s = evsil_dbc::TICK.as_secs_f64();
    // One cursor for every lookup: the times move forward by a tick per row
    // (and a few ticks back and forth within one), so each is O(1), not a
    // binary search over the cycle (range-cltc: 4.7 million rows).
    let mut cursor = CycleCursor::new();
    let mut off = SpeedReference::Reported;
    for r in rows.iter().filter(|r| r.speed_kmh().is_some()) {
        let t = r.time_s();
        let reported = r.target_speed_kmh();
        let follows = reported.is_some_and(|v| {
            let (lo, hi) = SLACK_TICKS
                .iter()
                .map(|k| cycle.target_kmh(t + k * tick_s, &mut cursor).clamp(lo_kmh, hi_kmh))
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), c| (lo.min(c), hi.max(c)));
            v >= lo - TARGET_SLACK_KMH && v <= hi + TARGET_SLACK_KMH
        });
        if follows {
            continue;
        }
        match &mut off {
            SpeedReference::Reported => {
                let cycle_kmh = cycle.target_kmh(t, &mut cursor);
                off = SpeedReference::Cycle { first: (t, reported), cycle_kmh, rows: 1 };
            }
            SpeedReference::Cycle { rows, .. } => *rows += 1,
        }
    }
    off
}

/// The ticks either side of a row over which the cycle's target is taken.
const SLACK_TICKS: [f64; 5] = [-2.0, -1.0, 0.0, 1.0, 2.0];

/// Computes the summary (criteria verdicts empty, `failure` null, `pass` true:
/// see [`super::analyze`]).
pub fn summarize(trace: &Trace, meta: &RunMeta, reports: &[NodeReport]) -> Summary {
    let rows = &trace.rows;
    let speed_reference = speed_reference(rows, meta.cycle.as_ref());
    let mut cursor = CycleCursor::new();
    let mut target_at = |r: &TraceRow| match (speed_reference, meta.cycle.as_ref()) {
        (SpeedReference::Cycle { .. }, Some(cycle)) => Some(cycle.target_kmh(r.time_s(), &mut cursor)),
        _ => r.target_speed_kmh(),
    };
    let mut v_max: Option<f64> = None;
    let (mut sq, mut n_err) = (0.0f64, 0u64);
    for r in rows {
        if let Some(v) = r.speed_kmh() {
            v_max = Some(v_max.map_or(v, |m| m.max(v)));
            if let Some(target) = target_at(r) {
                sq += (target - v) * (target - v);
                n_err += 1;
            }
        }
    }
    let last = rows.last();
    let distance_km = last.and_then(TraceRow::distance_m).map(|m| m / 1000.0);
    let e_out = kwh(last.and_then(TraceRow::energy_out_wh));
    let e_in = kwh(last.and_then(TraceRow::energy_in_wh));
    let energy_kwh = e_out.zip(e_in).map(|(o, i)| o - i);
    let consumption = match (energy_kwh, distance_km) {
        (Some(e), Some(d)) if d > 0.0 => Some(e / d * 100.0),
        _ => None,
    };
    let target = meta.target_kmh.filter(|t| t.is_finite());
    let t_target = target.and_then(|t| first_reach(rows, t - TARGET_TOLERANCE_KMH));

    let by = reports_by_side(reports);
    let from_report = |f: fn(&NodeReport) -> u64| PerSide { plant: by.plant.map(f), vcu: by.vcu.map(f) };
    let f = &trace.frames;
    let sent_raw = from_report(|r| r.frames_sent);
    let logged_raw = f.logged;
    let log_complete =
        Side::ALL.iter().all(|&s| sent_raw.get(s).is_none_or(|sent| sent == *logged_raw.get(s)));
    // Without the protocol's frames, the counts are what the scenario made: the same in
    // lockstep, real time and in process (the VCU counts its announcements as sent).
    let frames_sent = PerSide { plant: sent_raw.plant, vcu: sent_raw.vcu.map(|n| n.saturating_sub(f.hello)) };
    let logged = PerSide { plant: logged_raw.plant, vcu: logged_raw.vcu.saturating_sub(f.hello) };

    Summary {
        evsil: meta.evsil.clone(),
        under_test: meta.under_test.clone(),
        scenario: meta.scenario.clone(),
        kind: meta.kind.clone(),
        mode: meta.mode,
        bus: meta.bus.clone(),
        sim_time_s: last.map_or(0.0, TraceRow::time_s),
        wall_time_s: meta.wall_time_s,
        engine_time_s: meta.engine_time_s,
        ticks: rows.len() as u64,
        ticks_missing: trace.ticks.missing,
        ticks_unanswered: trace.ticks.unanswered,
        scenario_completed: trace.ticks.end_seen,
        duration_completed: meta.duration_s.map(|d| {
            trace.ticks.end_seen
                && last.map_or(0.0, TraceRow::time_s) + 1.5 * evsil_dbc::TICK.as_secs_f64() >= d
        }),
        distance_km,
        t_0_50_s: first_reach(rows, 50.0),
        t_0_100_s: first_reach(rows, 100.0),
        v_max_kmh: v_max,
        speed_rms_error_kmh: (n_err > 0).then(|| (sq / n_err as f64).sqrt()),
        energy_kwh,
        consumption_kwh_per_100km: consumption,
        regen_kwh: e_in,
        soc_start: rows.iter().find_map(TraceRow::soc_pct),
        soc_end: last.and_then(TraceRow::soc_pct),
        target_kmh: target,
        target_reached: target.map(|_| t_target.is_some()),
        t_target_s: t_target,
        throttle_at_target_pct: t_target.and_then(|t| cruise_throttle(rows, t)),
        frames_total: f.total.saturating_sub(f.hello + f.tester),
        frames_sent,
        frames_logged: FramesLogged {
            plant: logged.plant,
            vcu: logged.vcu,
            other: f.foreign + f.tester_requests,
        },
        frames_protocol: FramesProtocol { hello: f.hello, recorder_acks: f.tester },
        frames_outside_run: f.outside_run,
        foreign_dropped: from_report(|r| r.foreign_frames),
        peer_reordered: from_report(|r| r.peer_reordered),
        bus_malformed: from_report(|r| r.bus_stats.get("malformed").copied().unwrap_or(0)),
        recorder: meta.recorder,
        frames_undecodable: f.undecodable.plant + f.undecodable.vcu,
        frames_e2e_invalid: f.e2e_invalid.plant + f.e2e_invalid.vcu,
        e2e_rejected: from_report(|r| r.e2e_rejected),
        secoc: PerSide {
            plant: by.plant.map(|r| r.stats.secoc_total()),
            vcu: by.vcu.map(|r| r.stats.secoc_total()),
        },
        secoc_rejected: from_report(|r| r.stats.secoc_total().rejected()),
        diag: PerSide { plant: by.plant.map(|r| r.stats.diag), vcu: by.vcu.map(|r| r.stats.diag) },
        fault_memory: PerSide {
            plant: by.plant.and_then(|r| r.diagnostics.clone()),
            vcu: by.vcu.and_then(|r| r.diagnostics.clone()),
        },
        dtcs: PerSide {
            plant: by.plant.and_then(|r| r.dtcs.clone()),
            vcu: by.vcu.and_then(|r| r.dtcs.clone()),
        },
        // From the flat counters: a report without them (a client of the user's
        // that does not count reactions) gives null, not a 0 that passes a gate.
        safe_state_entries: PerSide {
            plant: by.plant.and_then(|r| r.counters.get("safe_state_entries").copied()),
            vcu: by.vcu.and_then(|r| r.counters.get("safe_state_entries").copied()),
        },
        deadline_misses: from_report(|r| r.deadline_misses),
        tick_jitter_us: PerSide {
            plant: by.plant.and_then(|r| r.tick_lateness_us),
            vcu: by.vcu.and_then(|r| r.tick_lateness_us),
        },
        rt: PerSide { plant: by.plant.and_then(|r| r.rt.clone()), vcu: by.vcu.and_then(|r| r.rt.clone()) },
        log_complete,
        interrupted: meta.interrupted,
        failure: None,
        pass: true,
        criteria: Vec::new(),
        speed_reference,
    }
}
