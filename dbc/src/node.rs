//! A node of the network, as the shells drive it.
//!
//! The plant and the VCU are pure state machines behind this trait: once per
//! tick the shell hands them the frames received since the previous tick and
//! collects the frames they send. No I/O, no clock reads: time comes in
//! [`Tick`]. The same node then runs unchanged in real time, in lockstep, in
//! process (benchmarks, sweeps) and in log replay.

use crate::e2e::{E2eCounts, E2eSender};
use crate::secoc::{SecocCounts, SecocSender};
use crate::{CanFrame, Message, RxFrame};
use std::collections::BTreeMap;
use std::time::Duration;

/// Nominal tick period of the bench: the DBC's `GenMsgCycleTime` of the
/// per-tick messages (a test holds the two together).
pub const TICK: Duration = Duration::from_millis(10);

/// The longest run the bench takes, in simulated seconds: 10 days (range-cltc
/// takes 200 000 s). One bound for a scenario's duration, a cycle's end and a
/// node shell's --max-time.
pub const MAX_RUN_S: f64 = 10.0 * 86_400.0;

/// What the shell tells a node at each tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tick {
    /// Tick number since the start of the scenario (0-based).
    pub index: u64,
    /// Scenario time of this tick: `index * TICK` (virtual, never the wall clock).
    pub now: Duration,
    /// Time since the previous tick this node ran (normally `TICK`; a multiple
    /// of it when the shell had to skip late ticks in real time).
    pub dt: Duration,
    /// Frames this node's shell has sent so far (before this tick).
    pub frames_sent: u64,
    /// Frames this node's shell has received from other senders so far.
    pub frames_received: u64,
    /// Ticks so far that started a whole period or more late.
    pub deadline_misses: u64,
}

impl Tick {
    /// The tick with this index at the nominal period, with empty counters.
    pub fn nominal(index: u64) -> Self {
        Self { index, now: TICK * index as u32, dt: TICK, ..Self::default() }
    }
}

/// One entry of a node's fault memory, for the exit report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Diagnostic {
    /// Fault code.
    pub code: u16,
    /// Its name (`MCU_TIMEOUT`, ...).
    pub name: &'static str,
    /// Scenario time of the first detection, s.
    pub first_s: f64,
    /// Scenario time of the latest detection, s.
    pub last_s: f64,
    /// Cycles in which it was detected.
    pub count: u64,
    /// Detected in the latest cycle.
    pub active: bool,
}

/// A node of the network: frames in, frames out, once per tick.
pub trait Node {
    /// Short name for logs and reports ("plant", "vcu").
    fn name(&self) -> &'static str;

    /// One tick. `rx` holds the frames received since the previous tick, in
    /// arrival order (any ID, possibly malformed); the node appends the frames
    /// it sends this tick to `tx`, in sending order.
    fn tick(&mut self, tick: &Tick, rx: &[RxFrame], tx: &mut Vec<CanFrame>);

    /// True once the node wants the run to end (scenario over, battery empty).
    fn finished(&self) -> bool {
        false
    }

    /// What the node has counted, for the exit report: E2E verdicts per
    /// received message, the other frames received by kind, frames sent, and
    /// the node's reactions (commands clamped, safe-state entries, ...).
    fn stats(&self) -> NodeStats {
        NodeStats::default()
    }

    /// The node's fault memory (diagnostic records), for the exit report.
    fn diagnostics(&self) -> Vec<Diagnostic> {
        Vec::new()
    }

    /// The DTCs a tester would read from the node at this moment, those whose
    /// status records a failure ([`crate::dtc::FAILURE_BITS`]), for the exit
    /// report; `None` for a node without a UDS DTC memory.
    fn dtcs(&self) -> Option<Vec<crate::DtcRecord>> {
        None
    }
}

/// What a node counted since it started: the exit report's typed statistics.
///
/// Every frame a node receives is counted once: by its E2E receiver (in
/// [`NodeStats::e2e`], one verdict per frame) or, when no receiver judges it,
/// in [`NodeStats::rx`] by kind.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct NodeStats {
    /// E2E counts per received protected message, by message name.
    pub e2e: BTreeMap<String, E2eCounts>,
    /// SecOC counts per received authenticated message, by message name
    /// (frames that passed E2E; docs/secoc.md).
    pub secoc: BTreeMap<String, SecocCounts>,
    /// Received frames no E2E receiver judged, by kind.
    pub rx: RxCounts,
    /// Frames the node built.
    pub tx: TxCounts,
    /// The node's reactions.
    pub reactions: Reactions,
    /// What the node's diagnostic server served (zero for a node without one).
    pub diag: DiagCounts,
}

/// What a node's diagnostic server (UDS over ISO-TP, docs/diagnostics.md) counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct DiagCounts {
    /// Requests served (answered or, as the standard allows, silently).
    pub requests: u64,
    /// Responses handed to ISO-TP (positive and negative; not the 0x78
    /// "response pending" replies that come before a slow one).
    pub responses: u64,
    /// Of those, negative responses (0x7F, 0x78 not included).
    pub negative_responses: u64,
    /// Receptions or transmissions ISO-TP abandoned (timeouts, bad
    /// sequence numbers, overflows, a tester that stopped mid-transfer).
    pub transport_errors: u64,
    /// ECUResets performed (each a new operation cycle: default session,
    /// security locked, the controller's state reset).
    pub ecu_resets: u64,
    /// Calibrations written (WriteDataByIdentifier accepted): the run's
    /// controller did not keep the scenario's calibration throughout.
    pub calibration_writes: u64,
}

/// Received frames no E2E receiver judged, by kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RxCounts {
    /// Frames with an ID the DBC does not define.
    pub unknown_id: u64,
    /// Frames with an ID this node's side sends (an echo, or a second node).
    pub own_id: u64,
    /// Other nodes' messages this node does not read (bench `SIL_` frames, testers).
    pub ignored: u64,
    /// Remote frames not handed to a receiver.
    pub not_data: u64,
    /// Error frames (the bus reporting errors).
    pub error_frames: u64,
}

/// Frames the node built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TxCounts {
    /// Frames handed to the shell.
    pub sent: u64,
    /// Frames that could not be encoded or protected (a bug: logged and dropped).
    pub encode_errors: u64,
}

/// What the node did about what it received (zero where a node has no such reaction).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Reactions {
    /// Commands clamped to the actuator's capability (MCU).
    pub cmd_clamped: u64,
    /// Entries into the safe state (MCU safe torque off, VCU SAFE).
    pub safe_state_entries: u64,
    /// Of those, caused by a sequence error (MCU).
    pub safe_entries_sequence: u64,
    /// Of those, caused by a timeout (MCU).
    pub safe_entries_timeout: u64,
    /// Of those, caused by commands failing SecOC verification (MCU).
    pub safe_entries_auth: u64,
    /// Brake requests released because the brake command timed out while moving (ESC).
    pub brake_timeout_releases: u64,
}

impl NodeStats {
    /// The E2E counts of every received message, summed.
    pub fn e2e_total(&self) -> E2eCounts {
        let mut sum = E2eCounts::default();
        for c in self.e2e.values() {
            sum.add(c);
        }
        sum
    }

    /// The SecOC counts of every received message, summed.
    pub fn secoc_total(&self) -> SecocCounts {
        let mut sum = SecocCounts::default();
        for c in self.secoc.values() {
            sum.add(c);
        }
        sum
    }

    /// Frames rejected by the node's E2E receivers, for any reason.
    pub fn rejected(&self) -> u64 {
        self.e2e_total().rejected()
    }

    /// Frames received: judged by a receiver or counted by kind.
    pub fn received(&self) -> u64 {
        let r = self.rx;
        self.e2e_total().received() + r.unknown_id + r.own_id + r.ignored + r.not_data + r.error_frames
    }

    /// The statistics as one flat list of named counts (the E2E counts summed
    /// over the messages, as `e2e_*`), the same names for every node.
    pub fn counters(&self) -> Vec<(&'static str, u64)> {
        let e = self.e2e_total();
        let s = self.secoc_total();
        let (r, t, a) = (self.rx, self.tx, self.reactions);
        vec![
            ("e2e_ok", e.ok),
            ("e2e_crc_error", e.crc_error),
            ("e2e_malformed", e.malformed),
            ("e2e_undecodable", e.undecodable),
            ("e2e_repeated", e.repeated),
            ("e2e_wrong_sequence", e.wrong_sequence),
            ("e2e_rejected", e.rejected()),
            ("e2e_lost", e.lost),
            ("e2e_timeout_cycles", e.timeout_cycles),
            ("secoc_ok", s.ok),
            ("secoc_mac_error", s.mac_error),
            ("secoc_freshness_replay", s.freshness_replay),
            ("secoc_freshness_out_of_window", s.freshness_out_of_window),
            ("secoc_missing_authenticator", s.missing_authenticator),
            ("secoc_rejected", s.rejected()),
            ("secoc_resyncs", s.resyncs),
            ("rx_unknown_id", r.unknown_id),
            ("rx_own_id", r.own_id),
            ("rx_ignored", r.ignored),
            ("rx_not_data", r.not_data),
            ("rx_error_frames", r.error_frames),
            ("sent", t.sent),
            ("encode_errors", t.encode_errors),
            ("cmd_clamped", a.cmd_clamped),
            ("safe_state_entries", a.safe_state_entries),
            ("safe_entries_sequence", a.safe_entries_sequence),
            ("safe_entries_timeout", a.safe_entries_timeout),
            ("safe_entries_auth", a.safe_entries_auth),
            ("brake_timeout_releases", a.brake_timeout_releases),
            ("diag_requests", self.diag.requests),
            ("diag_responses", self.diag.responses),
            ("diag_negative_responses", self.diag.negative_responses),
            ("diag_transport_errors", self.diag.transport_errors),
            ("diag_ecu_resets", self.diag.ecu_resets),
            ("diag_calibration_writes", self.diag.calibration_writes),
        ]
    }
}

/// Ticks between a side's two statistics frames (`SIL_PlantStats` and
/// `SIL_PlantRejects`, or `SIL_VcuStats` and `SIL_VcuRejects`): 1 s, their
/// `GenMsgCycleTime` in the DBC (a test holds the two together).
pub const STATS_PERIOD_TICKS: u64 = 100;

/// True on the ticks that carry a side's statistics frames (every
/// [`STATS_PERIOD_TICKS`], from tick 0).
pub fn stats_due(tick: &Tick) -> bool {
    tick.index.is_multiple_of(STATS_PERIOD_TICKS)
}

/// Appends the side's statistics frames to `tx` (call it on the ticks where
/// [`stats_due`]): frames sent before them (the shell's
/// count plus this tick's, which start at `tx[first]`), frames received, the
/// E2E rejections, `reactions` (plant: commands clamped to the motor's
/// capability; VCU: safe-state entries) and deadline misses. The counters
/// wrap at their signals' widths. One home for what a side reports, used by
/// both nodes and the FMU host.
#[allow(clippy::too_many_arguments)]
pub fn send_stats(
    node: &str,
    side: crate::network::Side,
    tick: &Tick,
    first: usize,
    e2e: &E2eCounts,
    reactions: u64,
    tx: &mut Vec<CanFrame>,
    counts: &mut TxCounts,
) {
    use crate::msg;
    let sent = tick.frames_sent.wrapping_add(tx.len().saturating_sub(first) as u64) as u32;
    let received = tick.frames_received as u32;
    let w = |n: u64| (n & 0xFFFF) as u16;
    match side {
        crate::network::Side::Plant => {
            let stats = msg::SilPlantStats { plant_frames_sent: sent, plant_frames_received: received };
            send(node, &stats, None, tx, counts);
            let rejects = msg::SilPlantRejects {
                // CRC and shape: what the DBC calls the CRC rejections (undecodable content is not).
                plant_rejected_crc: w(e2e.crc_error + e2e.malformed),
                plant_rejected_sequence: w(e2e.sequence_errors()),
                plant_cmd_clamped: w(reactions),
                plant_deadline_misses: w(tick.deadline_misses),
            };
            send(node, &rejects, None, tx, counts);
        }
        crate::network::Side::Vcu => {
            let stats = msg::SilVcuStats { vcu_frames_sent: sent, vcu_frames_received: received };
            send(node, &stats, None, tx, counts);
            let rejects = msg::SilVcuRejects {
                // CRC, length and undefined content.
                vcu_rejected_crc: w(e2e.content_errors()),
                vcu_rejected_sequence: w(e2e.sequence_errors()),
                vcu_safe_entries: w(reactions),
                vcu_deadline_misses: w(tick.deadline_misses),
            };
            send(node, &rejects, None, tx, counts);
        }
    }
}

/// Encodes `m`, protects it with `e2e` when given (counter and CRC), and
/// appends it to `tx`, counting it in `counts`. A frame that cannot be built
/// is logged, counted in `counts.encode_errors` and not sent. `node` names the
/// sender in the log.
pub fn send<M: Message>(
    node: &str,
    m: &M,
    e2e: Option<&mut E2eSender>,
    tx: &mut Vec<CanFrame>,
    counts: &mut TxCounts,
) {
    let mut frame = match m.encode() {
        Ok(f) => f,
        Err(e) => {
            counts.encode_errors += 1;
            tracing::error!(error = %e, "{node}: cannot encode {}", M::DEF.name);
            return;
        }
    };
    if let Some(s) = e2e {
        if let Err(e) = s.protect(M::DEF, &mut frame) {
            counts.encode_errors += 1;
            tracing::error!(error = %e, "{node}: cannot protect {}", M::DEF.name);
            return;
        }
    }
    tx.push(frame);
    counts.sent += 1;
}

/// Like [`send`], for an authenticated message: E2E counter, then the SecOC
/// authenticator, then the E2E CRC (docs/secoc.md). `secoc` is `None` only
/// when the node could not set SecOC up (then the frame is counted as an
/// encode error and not sent: never unauthenticated). Returns the frame sent.
pub fn send_authenticated<M: Message>(
    node: &str,
    m: &M,
    e2e: &mut E2eSender,
    secoc: Option<&mut SecocSender>,
    tx: &mut Vec<CanFrame>,
    counts: &mut TxCounts,
) -> Option<CanFrame> {
    let frame = counted(node, m, e2e, counts)?;
    let Some(sec) = secoc else {
        counts.encode_errors += 1;
        tracing::error!("{node}: no SecOC sender for {}: frame not sent", M::DEF.name);
        return None;
    };
    let mut frame = frame;
    if let Err(e) = sec.authenticate(&mut frame) {
        counts.encode_errors += 1;
        tracing::error!(error = %e, "{node}: cannot authenticate {}", M::DEF.name);
        return None;
    }
    tx.push(frame);
    counts.sent += 1;
    Some(frame)
}

/// Sends the separate cryptographic PDU `pdu` (e.g. `VCU_StatusAuth`) that
/// authenticates `authentic`, the frame sent just before it.
pub fn send_auth_pdu<M: Message>(
    node: &str,
    pdu: &M,
    authentic: &CanFrame,
    e2e: &mut E2eSender,
    secoc: Option<&mut SecocSender>,
    tx: &mut Vec<CanFrame>,
    counts: &mut TxCounts,
) {
    let Some(mut frame) = counted(node, pdu, e2e, counts) else { return };
    let Some(sec) = secoc else {
        counts.encode_errors += 1;
        tracing::error!("{node}: no SecOC sender for {}: frame not sent", M::DEF.name);
        return;
    };
    if let Err(e) = sec.authenticate_into(authentic, &mut frame) {
        counts.encode_errors += 1;
        tracing::error!(error = %e, "{node}: cannot authenticate into {}", M::DEF.name);
        return;
    }
    tx.push(frame);
    counts.sent += 1;
}

/// An authenticated message encoded with its E2E counter; its CRC is sealed
/// once the authenticator is in (by the SecOC sender, which covers the
/// counter but not the CRC).
fn counted<M: Message>(node: &str, m: &M, e2e: &mut E2eSender, counts: &mut TxCounts) -> Option<CanFrame> {
    let mut frame = match m.encode() {
        Ok(f) => f,
        Err(e) => {
            counts.encode_errors += 1;
            tracing::error!(error = %e, "{node}: cannot encode {}", M::DEF.name);
            return None;
        }
    };
    if let Err(e) = e2e.count(M::DEF, &mut frame) {
        counts.encode_errors += 1;
        tracing::error!(error = %e, "{node}: cannot protect {}", M::DEF.name);
        return None;
    }
    Some(frame)
}

#[cfg(test)]
mod tests {
    use super::{STATS_PERIOD_TICKS, TICK};
    use crate::msg::{defs, MESSAGES};

    /// The periods the shells and nodes keep are the DBC's: a cycle time
    /// changed in the DBC fails here, not silently on the bus.
    #[test]
    fn the_tick_and_the_statistics_period_are_the_dbcs_cycle_times() {
        let tick_ms = TICK.as_millis() as u32;
        let stats_ms = tick_ms * STATS_PERIOD_TICKS as u32;
        let stats =
            [&defs::SIL_PLANT_STATS, &defs::SIL_PLANT_REJECTS, &defs::SIL_VCU_STATS, &defs::SIL_VCU_REJECTS];
        for def in MESSAGES {
            let want = if stats.iter().any(|s| s.id == def.id) { stats_ms } else { tick_ms };
            if let Some(ms) = def.cycle_time_ms {
                assert_eq!(
                    ms, want,
                    "{}: GenMsgCycleTime {ms} ms, the bench sends it every {want} ms",
                    def.name
                );
            }
        }
        for d in [&defs::SIL_TICK, &defs::MCU_STATE, &defs::VCU_MOTOR_CMD] {
            assert_eq!(d.cycle_time_ms, Some(tick_ms), "{}", d.name);
        }
    }
}
