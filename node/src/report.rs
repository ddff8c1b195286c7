//! What a node process reports at exit (`--report FILE`, JSON), and the
//! tick-timing statistics behind it.

use crate::clock::RtStatus;
use crate::mode::Mode;
use crate::protocol::Side;
use evsil_dbc::NodeStats;
use hdrhistogram::Histogram;
use std::collections::BTreeMap;

/// p50 / p99 / max of a distribution, in microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest value.
    pub max: f64,
    /// Number of samples.
    #[serde(default)]
    pub count: u64,
}

/// A histogram of durations in microseconds (1 us to 60 s, 3 significant digits).
#[derive(Debug, Clone)]
pub struct UsHistogram {
    h: Option<Histogram<u64>>,
    max_ns: u64,
}

impl Default for UsHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl UsHistogram {
    /// An empty histogram.
    pub fn new() -> Self {
        Self { h: Histogram::new_with_bounds(1, 60_000_000, 3).ok(), max_ns: 0 }
    }

    /// Records one duration in nanoseconds (saturating at the upper bound).
    pub fn record_ns(&mut self, ns: u64) {
        self.max_ns = self.max_ns.max(ns);
        if let Some(h) = self.h.as_mut() {
            let us = (ns / 1000).clamp(1, 60_000_000);
            let _ = h.record(us);
        }
    }

    /// The summary, or `None` without samples.
    pub fn percentiles(&self) -> Option<Percentiles> {
        let h = self.h.as_ref()?;
        if h.is_empty() {
            return None;
        }
        let max = self.max_ns as f64 / 1000.0;
        // A quantile is the highest value of its bucket (2 us wide above
        // 2048 us, 4 us above 4096 us, ...), the max the exact sample: without
        // the clamp a few samples give a p99 above the max.
        Some(Percentiles {
            p50: (h.value_at_quantile(0.50) as f64).min(max),
            p99: (h.value_at_quantile(0.99) as f64).min(max),
            max,
            count: h.len(),
        })
    }
}

/// One of the most late wake-ups of a real-time loop: when, and how late.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LateWakeup {
    /// Tick index on the grid.
    pub tick: u64,
    /// The deadline, CLOCK_MONOTONIC ns (to line up with other processes' wake-ups).
    pub deadline_ns: u64,
    /// How late the thread woke, us.
    pub late_us: f64,
}

/// The `N` most late wake-ups seen, worst first (by lateness, not by time);
/// fixed size, so recording one never allocates on the tick path.
#[derive(Debug, Clone)]
pub struct WorstWakeups<const N: usize> {
    worst: [LateWakeup; N],
    len: usize,
}

impl<const N: usize> Default for WorstWakeups<N> {
    fn default() -> Self {
        Self { worst: [LateWakeup::default(); N], len: 0 }
    }
}

impl<const N: usize> WorstWakeups<N> {
    /// Keeps `w` if it is among the `N` most late so far.
    pub fn record(&mut self, w: LateWakeup) {
        if N == 0 || (self.len == N && w.late_us <= self.worst[N - 1].late_us) {
            return;
        }
        let mut i = self.len.min(N - 1);
        self.len = (self.len + 1).min(N);
        while i > 0 && self.worst[i - 1].late_us < w.late_us {
            self.worst[i] = self.worst[i - 1];
            i -= 1;
        }
        self.worst[i] = w;
    }

    /// The kept wake-ups, worst (most late) first.
    pub fn to_vec(&self) -> Vec<LateWakeup> {
        self.worst[..self.len].to_vec()
    }
}

/// One diagnostic record as reported.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DiagnosticEntry {
    /// Fault name.
    pub name: String,
    /// Fault code.
    pub code: u16,
    /// First detection, scenario time, s.
    pub first_s: f64,
    /// Latest detection, s.
    pub last_s: f64,
    /// Cycles detected.
    pub count: u64,
    /// Detected in the node's last cycle.
    pub active: bool,
}

impl From<evsil_dbc::Diagnostic> for DiagnosticEntry {
    fn from(d: evsil_dbc::Diagnostic) -> Self {
        Self {
            name: d.name.to_string(),
            code: d.code,
            first_s: d.first_s,
            last_s: d.last_s,
            count: d.count,
            active: d.active,
        }
    }
}

/// One DTC of a node's memory at exit, as a tester would read it.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DtcEntry {
    /// The DTC, J2012 code and failure type byte ("P0A7D-00").
    pub dtc: String,
    /// The ISO 14229-1 status byte.
    pub status: u8,
    /// Status bit 0, testFailed: failing at exit.
    pub test_failed: bool,
    /// Status bit 2, pendingDTC.
    pub pending: bool,
    /// Status bit 3, confirmedDTC.
    pub confirmed: bool,
    /// Status bit 7, warningIndicatorRequested.
    pub warning_indicator: bool,
    /// Occurrence counter: times the test went from passed to failed.
    pub occurrences: u8,
    /// What it means.
    pub description: String,
}

impl From<evsil_dbc::DtcRecord> for DtcEntry {
    fn from(d: evsil_dbc::DtcRecord) -> Self {
        use evsil_dbc::dtc::{CDTC, PDTC, TF, WIR};
        Self {
            dtc: d.dtc.to_string(),
            status: d.status,
            test_failed: d.status & TF != 0,
            pending: d.status & PDTC != 0,
            confirmed: d.status & CDTC != 0,
            warning_indicator: d.status & WIR != 0,
            occurrences: d.occurrences,
            description: d.description.to_string(),
        }
    }
}

/// The exit report of one node: what a node process writes (`--report
/// FILE`, JSON) and what the run's analysis reads. Only the counts a gate
/// rests on are required (`frames_sent`, `frames_received`,
/// `deadline_misses`, `e2e_rejected`: a 0 for a count nobody gave would pass
/// one); the other fields may be left out, so older reports and a program's
/// own short one (docs/report.md, "Node reports") still load.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NodeReport {
    /// "plant" or "vcu" (see [`NodeReport::side`]).
    #[serde(default)]
    pub node: String,
    /// How the node ran.
    #[serde(default = "unknown_mode")]
    pub mode: Mode,
    /// The bus, as opened.
    #[serde(default)]
    pub bus: String,
    /// Ticks run.
    #[serde(default)]
    pub ticks: u64,
    /// Real time: the grid index of the first tick run. 0, or more for a node
    /// started after its start instant (a restarted node joining a run), which
    /// skipped the ticks before it: they were never this node's, so they are
    /// not deadline misses. Always 0 in lockstep and in process.
    #[serde(default)]
    pub first_tick: u64,
    /// Scenario time of the last tick, s.
    #[serde(default)]
    pub sim_time_s: f64,
    /// Frames handed to the transport (every frame, SIL_ ones included).
    pub frames_sent: u64,
    /// Frames received from other senders.
    pub frames_received: u64,
    /// Frames the transport refused to send.
    #[serde(default)]
    pub send_errors: u64,
    /// Ticks that started a whole period or more late (real time), including skipped ones.
    pub deadline_misses: u64,
    /// Frames a lockstep peer announced that never arrived.
    #[serde(default)]
    pub lockstep_missing_frames: u64,
    /// Lockstep: frames that were not the run's, counted and dropped (protocol
    /// frames of another session or that do not decode, frames from senders
    /// other than the peer where the transport names senders).
    #[serde(default)]
    pub foreign_frames: u64,
    /// Lockstep: the peer's markers of this session that did not fit the
    /// sequence (repeats, jumps), ignored.
    #[serde(default)]
    pub stray_markers: u64,
    /// Lockstep: ticks whose peer frames arrived out of the order the peer
    /// stamped them (UDP) and were put back into it before the tick ran.
    #[serde(default)]
    pub peer_reordered: u64,
    /// Frames the node's E2E receivers rejected, for any reason
    /// ([`evsil_dbc::NodeStats::rejected`]).
    pub e2e_rejected: u64,
    /// Wake-up lateness against the ideal 10 ms grid (real time).
    pub tick_lateness_us: Option<Percentiles>,
    /// The five most late wake-ups (real time), worst first (by lateness,
    /// not by time): to line up with other processes' (`evsil tickprobe`)
    /// and tell a stall of the machine from one of the node.
    #[serde(default)]
    pub tick_lateness_worst: Vec<LateWakeup>,
    /// Time from wake-up to the last frame sent, per tick.
    pub tick_work_us: Option<Percentiles>,
    /// What `--rt` obtained.
    pub rt: Option<RtStatus>,
    /// The node's own counters, flat: [`NodeStats::counters`] of
    /// [`NodeReport::stats`] (the same names for every node; for scripts).
    #[serde(default)]
    pub counters: BTreeMap<String, u64>,
    /// The node's statistics: E2E counts per received message, frames by
    /// kind, frames sent, reactions.
    #[serde(default)]
    pub stats: NodeStats,
    /// Transport counters (malformed datagrams, own echoes, ...).
    #[serde(default)]
    pub bus_stats: BTreeMap<String, u64>,
    /// The node's fault memory at exit (its DTCs); absent from the report
    /// of a node that keeps none or does not say (a client of the user's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnostics: Option<Vec<DiagnosticEntry>>,
    /// The DTCs a tester would read from the node at exit, those whose status
    /// records a failure (docs/diagnostics.md); absent for a node without a
    /// UDS DTC memory (the plant) or whose report does not say.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dtcs: Option<Vec<DtcEntry>>,
    /// Peak resident set size, kB (VmHWM).
    #[serde(default)]
    pub peak_rss_kb: u64,
    /// Why the node stopped ("scenario end", "SIGTERM", an error message).
    #[serde(default)]
    pub exit_reason: String,
}

/// The mode of a report that does not say (the analysis takes the run's own).
fn unknown_mode() -> Mode {
    Mode::Lockstep
}

impl Default for NodeReport {
    fn default() -> Self {
        Self {
            node: String::new(),
            mode: unknown_mode(),
            bus: String::new(),
            ticks: 0,
            first_tick: 0,
            sim_time_s: 0.0,
            frames_sent: 0,
            frames_received: 0,
            send_errors: 0,
            deadline_misses: 0,
            lockstep_missing_frames: 0,
            foreign_frames: 0,
            stray_markers: 0,
            peer_reordered: 0,
            e2e_rejected: 0,
            tick_lateness_us: None,
            tick_lateness_worst: Vec::new(),
            tick_work_us: None,
            rt: None,
            counters: BTreeMap::new(),
            stats: NodeStats::default(),
            bus_stats: BTreeMap::new(),
            diagnostics: None,
            dtcs: None,
            peak_rss_kb: 0,
            exit_reason: String::new(),
        }
    }
}

/// A node report file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ReportFileError {
    /// The file could not be read.
    #[error("cannot read the node report {path}")]
    Read {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Not a node report.
    #[error("{origin} is not a node report")]
    Parse {
        /// The file, or `<text>`.
        origin: String,
        /// The parser's message.
        #[source]
        source: serde_json::Error,
    },
}

impl NodeReport {
    /// Parses a report from its JSON text.
    pub fn from_json(text: &str) -> Result<Self, ReportFileError> {
        serde_json::from_str(text)
            .map_err(|source| ReportFileError::Parse { origin: "<text>".into(), source })
    }

    /// Reads a report file.
    pub fn load(path: &std::path::Path) -> Result<Self, ReportFileError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ReportFileError::Read { path: path.to_path_buf(), source })?;
        serde_json::from_str(&text)
            .map_err(|source| ReportFileError::Parse { origin: path.display().to_string(), source })
    }

    /// Which side of the bench wrote this report, if it is one the bench knows.
    pub fn side(&self) -> Option<Side> {
        Side::from_name(&self.node)
    }

    /// Takes the node's statistics: `e2e_rejected` and the flat `counters` follow from them.
    pub fn set_stats(&mut self, stats: NodeStats) {
        self.e2e_rejected = stats.rejected();
        self.counters = stats.counters().into_iter().map(|(k, v)| (k.to_string(), v)).collect();
        self.stats = stats;
    }

    /// Takes what the node says of itself at exit: its statistics, its fault
    /// memory and its DTCs (one place for every shell).
    pub fn set_node_state<N: evsil_dbc::Node + ?Sized>(&mut self, node: &N) {
        self.set_stats(node.stats());
        self.diagnostics = Some(node.diagnostics().into_iter().map(Into::into).collect());
        self.dtcs = node.dtcs().map(|d| d.into_iter().map(Into::into).collect());
    }

    /// Writes the report as pretty JSON.
    pub fn write(&self, path: &std::path::Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(path, text + "\n")
    }
}

/// Peak resident set size of this process in kB, from /proc (0 if unknown).
pub fn peak_rss_kb() -> u64 {
    let Ok(status) = std::fs::read_to_string("/proc/self/status") else { return 0 };
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_known_samples() {
        let mut h = UsHistogram::new();
        for us in 1..=100u64 {
            h.record_ns(us * 1000);
        }
        let p = h.percentiles().unwrap_or_default();
        assert_eq!(p.count, 100);
        assert!((p.p50 - 50.0).abs() <= 1.0, "{p:?}");
        assert!((p.p99 - 99.0).abs() <= 1.0, "{p:?}");
        assert_eq!(p.max, 100.0);
    }

    #[test]
    fn percentiles_never_exceed_the_max() {
        // Above 2048 us a bucket of the histogram (3 digits) is 2 us wide or
        // more, and a quantile is the bucket's highest value: 2501 for 2500.
        let mut one = UsHistogram::new();
        one.record_ns(2_500_000);
        let p = one.percentiles().unwrap_or_default();
        assert_eq!((p.p50, p.p99, p.max, p.count), (2500.0, 2500.0, 2500.0, 1), "{p:?}");
        let mut few = UsHistogram::new();
        for ns in [40_000, 55_000, 61_000, 3_000_300] {
            few.record_ns(ns);
        }
        let p = few.percentiles().unwrap_or_default();
        assert!(p.p50 <= p.max && p.p99 <= p.max, "{p:?}");
        assert_eq!(p.max, 3000.3, "{p:?}");
        assert_eq!(p.p99, p.max, "the worst of 4 samples is the p99: {p:?}");
    }

    #[test]
    fn rejections_are_summed_from_the_stats_of_every_message() -> Result<(), ReportFileError> {
        use evsil_dbc::e2e::E2eCounts;
        let mut stats = NodeStats::default();
        let a = E2eCounts {
            ok: 100,
            crc_error: 2,
            malformed: 1,
            lost: 4,
            timeout_cycles: 9,
            ..E2eCounts::default()
        };
        let b = E2eCounts { ok: 50, repeated: 3, wrong_sequence: 1, undecodable: 1, ..E2eCounts::default() };
        stats.e2e.insert("VCU_MotorCmd".into(), a);
        stats.e2e.insert("VCU_BrakeCmd".into(), b);
        stats.reactions.cmd_clamped = 7;
        let mut r = NodeReport { node: "plant".into(), ..NodeReport::default() };
        r.set_stats(stats.clone());
        // Lost frames and timeout cycles are not rejections; clamps are not E2E.
        assert_eq!(r.e2e_rejected, 2 + 1 + 3 + 1 + 1);
        assert_eq!(r.counters.get("e2e_rejected"), Some(&r.e2e_rejected));
        assert_eq!(r.counters.get("e2e_crc_error"), Some(&2));
        assert_eq!(r.counters.get("cmd_clamped"), Some(&7));
        // The JSON carries the typed stats, and reads back the same.
        let text = serde_json::to_string_pretty(&r)
            .map_err(|source| ReportFileError::Parse { origin: "t".into(), source })?;
        assert!(text.contains("\"VCU_MotorCmd\": {"), "{text}");
        let back = NodeReport::from_json(&text)?;
        assert_eq!(back.stats, stats);
        assert_eq!(back, r);
        Ok(())
    }

    #[test]
    fn a_short_report_of_the_documented_fields_loads_and_a_missing_count_is_named() {
        // What docs/report.md says a program's report needs: the four counts.
        let short = r#"{"frames_sent": 10, "frames_received": 12, "deadline_misses": 0, "e2e_rejected": 1}"#;
        let r = NodeReport::from_json(short);
        assert!(r.as_ref().is_ok_and(|r| r.frames_sent == 10 && r.node.is_empty()), "{r:?}");
        // A gate rests on these: left out, the report is refused, naming the field.
        let without = r#"{"node": "vcu", "frames_sent": 10, "frames_received": 12, "e2e_rejected": 1}"#;
        let e = NodeReport::from_json(without).err().map(|e| evsil_dbc::error_chain(&e)).unwrap_or_default();
        assert!(e.contains("deadline_misses"), "{e}");
    }

    #[test]
    fn worst_wakeups_keep_the_most_late_worst_first() {
        let mut w = WorstWakeups::<3>::default();
        for (tick, late) in [(0, 5.0), (1, 50.0), (2, 1.0), (3, 20.0), (4, 70.0), (5, 20.0)] {
            w.record(LateWakeup { tick, deadline_ns: tick * 10_000_000, late_us: late });
        }
        let kept: Vec<(u64, f64)> = w.to_vec().iter().map(|x| (x.tick, x.late_us)).collect();
        assert_eq!(kept, vec![(4, 70.0), (1, 50.0), (3, 20.0)]);
        assert!(WorstWakeups::<3>::default().to_vec().is_empty());
    }
}
