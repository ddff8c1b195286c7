//! DTCs: the VCU's monitors as SAE J2012 trouble codes with ISO 14229-1
//! status bits, snapshot and extended data, through operation cycles.
//!
//! A DTC is 3 bytes: the 2-byte J2012 code (`U0110` = 0xC110: letter in the
//! top two bits, P 00, C 01, B 10, U 11, then four digits) and a failure
//! type byte (FTB, J2012-DA category 8, bus signal and message failures:
//! 0x81 invalid serial data, 0x82 alive/sequence counter incorrect, 0x83
//! signal protection calculation incorrect, 0x87 missing message; 0x00 no
//! subtype). The table (also in docs/diagnostics.md):
//!
//! | DTC | bytes | monitor |
//! |---|---|---|
//! | U0110-87 | C1 10 87 | lost communication with the MCU (MCU_State timeout) |
//! | U0111-87 | C1 11 87 | lost communication with the BMS (BMS_State timeout) |
//! | U0121-87 | C1 21 87 | lost communication with the ESC (ESC_State timeout) |
//! | U0110-82 / U0111-82 / U0121-82 | .. .. 82 | E2E sequence error (repeated or out-of-sequence frame) per message |
//! | U0110-83 / U0111-83 / U0121-83 | .. .. 83 | E2E CRC, length or content error per message |
//! | U0110-81 / U0111-81 / U0121-81 | .. .. 81 | SecOC verification failure per message (reserved: the plant's messages carry no authenticator, docs/secoc.md) |
//! | P0A7D-00 | 0A 7D 00 | BMS reports SOC low |
//! | P1A00-00 | 1A 00 00 | BMS allows no discharge power |
//! | P1A01-00 | 1A 01 00 | BMS reports FAULT |
//! | P1A02-00 | 1A 02 00 | MCU in safe torque off while torque is requested |
//! | P1A10-00 | 1A 10 00 | a VCU command out of its DBC range (clamped before sending) |
//!
//! Status bits (ISO 14229-1 D.2) as this memory keeps them:
//!
//! * each tick every monitor reports failed, passed or not completed (a
//!   lost-communication test is not completed until the message was first
//!   seen; the plant-content tests until the VCU drives);
//! * failed: testFailed, testFailedThisOperationCycle, pendingDTC,
//!   confirmedDTC (confirmation threshold 1: the first failure confirms),
//!   testFailedSinceLastClear set; the test-not-completed bits cleared; a
//!   new occurrence (testFailed 0 -> 1) counts in the occurrence counter;
//!   the first failure after a clear stores the snapshot;
//! * passed: testFailed cleared, the test-not-completed bits cleared;
//! * warningIndicatorRequested follows testFailed for DTCs whose fault
//!   puts the VCU into SAFE;
//! * a new operation cycle (power on, ECUReset): pendingDTC cleared where
//!   the test ran and never failed in the last cycle; the aging counter
//!   counts such cycles while confirmed, and at [`AGING_CYCLES`] confirmedDTC
//!   is cleared (the DTC aged out); testFailedThisOperationCycle cleared,
//!   testNotCompletedThisOperationCycle set;
//! * ClearDiagnosticInformation: status 0x50 (the two test-not-completed
//!   bits), counters and snapshot erased.

use super::did::{self, LiveValues};
use crate::monitor::{FaultCode, FaultSet, LinkStatus};
use crate::state::VcuState;

pub use evsil_dbc::dtc::{Dtc, CDTC, PDTC, TF, TFSLC, TFTOC, TNCSLC, TNCTOC, WIR};

/// The status bits this memory supports (all eight).
pub const AVAILABILITY_MASK: u8 = 0xFF;
/// Status after a clear.
pub const CLEARED: u8 = TNCSLC | TNCTOC;
/// Operation cycles without failure before a confirmed DTC ages out.
pub const AGING_CYCLES: u8 = 40;
/// The snapshot record's number.
pub const SNAPSHOT_RECORD: u8 = 0x01;
/// Extended data record: occurrence counter (1 byte, saturating).
pub const OCCURRENCE_RECORD: u8 = 0x01;
/// Extended data record: aging counter (1 byte).
pub const AGING_RECORD: u8 = 0x02;
/// The DIDs of the snapshot, in order.
pub const SNAPSHOT_DIDS: [u16; 4] =
    [did::VEHICLE_SPEED_DID, did::SOC_DID, did::VCU_STATE_DID, did::TORQUE_REQUEST_DID];
/// Bytes of the snapshot data (2 + 2 + 1 + 2).
const SNAPSHOT_LEN: usize = 7;

/// The monitors, one per DTC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Monitor {
    Lost(usize),
    Sequence(usize),
    Content(usize),
    SecOc(usize),
    Fault(FaultCode),
    CommandRange,
}

/// J2012 codes of the three plant modules: MCU, BMS, ESC.
const MODULE: [[u8; 2]; 3] = [[0xC1, 0x10], [0xC1, 0x11], [0xC1, 0x21]];

struct Entry {
    dtc: Dtc,
    monitor: Monitor,
    safe: bool,
    name: &'static str,
}

const fn entry(m: usize, ftb: u8, monitor: Monitor, safe: bool, name: &'static str) -> Entry {
    Entry { dtc: Dtc([MODULE[m][0], MODULE[m][1], ftb]), monitor, safe, name }
}

/// Number of DTCs.
pub const COUNT: usize = 17;

const TABLE: [Entry; COUNT] = [
    entry(0, 0x87, Monitor::Lost(0), true, "lost communication with the MCU"),
    entry(1, 0x87, Monitor::Lost(1), true, "lost communication with the BMS"),
    entry(2, 0x87, Monitor::Lost(2), true, "lost communication with the ESC"),
    entry(0, 0x82, Monitor::Sequence(0), true, "MCU_State E2E sequence error"),
    entry(1, 0x82, Monitor::Sequence(1), true, "BMS_State E2E sequence error"),
    entry(2, 0x82, Monitor::Sequence(2), true, "ESC_State E2E sequence error"),
    entry(0, 0x83, Monitor::Content(0), false, "MCU_State E2E CRC error"),
    entry(1, 0x83, Monitor::Content(1), false, "BMS_State E2E CRC error"),
    entry(2, 0x83, Monitor::Content(2), false, "ESC_State E2E CRC error"),
    entry(0, 0x81, Monitor::SecOc(0), true, "MCU_State SecOC failure"),
    entry(1, 0x81, Monitor::SecOc(1), true, "BMS_State SecOC failure"),
    entry(2, 0x81, Monitor::SecOc(2), true, "ESC_State SecOC failure"),
    Entry {
        dtc: Dtc([0x0A, 0x7D, 0x00]),
        monitor: Monitor::Fault(FaultCode::SocLow),
        safe: false,
        name: "SOC low",
    },
    Entry {
        dtc: Dtc([0x1A, 0x00, 0x00]),
        monitor: Monitor::Fault(FaultCode::DischargeLimit),
        safe: true,
        name: "no discharge power",
    },
    Entry {
        dtc: Dtc([0x1A, 0x01, 0x00]),
        monitor: Monitor::Fault(FaultCode::BmsFault),
        safe: true,
        name: "BMS fault",
    },
    Entry {
        dtc: Dtc([0x1A, 0x02, 0x00]),
        monitor: Monitor::Fault(FaultCode::McuSafeOff),
        safe: false,
        name: "MCU safe torque off",
    },
    Entry {
        dtc: Dtc([0x1A, 0x10, 0x00]),
        monitor: Monitor::CommandRange,
        safe: false,
        name: "command out of range",
    },
];

/// What the monitors saw in one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Observation {
    /// The VCU's faults detected this tick.
    pub detected: FaultSet,
    /// MCU_State, BMS_State, ESC_State this tick.
    pub links: [LinkStatus; 3],
    /// Each message seen (valid) at least once.
    pub seen: [bool; 3],
    /// SecOC verification failures this tick per message (reserved: the
    /// plant's messages carry no authenticator, so this stays zero).
    pub secoc_failures: [u32; 3],
    /// A command was clamped into its DBC range this tick.
    pub command_out_of_range: bool,
    /// The live values (for the snapshot).
    pub live: LiveValues,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    Failed,
    Passed,
    NotCompleted,
}

fn verdict(e: &Entry, o: &Observation) -> Verdict {
    let judging = !matches!(o.live.state, VcuState::Init | VcuState::Ready);
    let v = |failed: bool, completed: bool| match (failed, completed) {
        (true, _) => Verdict::Failed,
        (false, true) => Verdict::Passed,
        (false, false) => Verdict::NotCompleted,
    };
    match e.monitor {
        Monitor::Lost(m) => v(o.links[m].timed_out && o.seen[m], o.seen[m]),
        Monitor::Sequence(m) => v(o.links[m].sequence_errors > 0, o.links[m].valid_frames > 0),
        Monitor::Content(m) => v(o.links[m].crc_errors > 0, o.links[m].valid_frames > 0),
        // Reserved (docs/diagnostics.md): no SecOC check runs on these messages, so
        // the test never completes; a test that does not run is never "passed".
        Monitor::SecOc(m) => v(o.secoc_failures[m] > 0, false),
        Monitor::Fault(c) => v(o.detected.contains(c), judging),
        Monitor::CommandRange => v(o.command_out_of_range, true),
    }
}

/// One DTC's memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Record {
    status: u8,
    occurrences: u8,
    aging: u8,
    snapshot: Option<[u8; SNAPSHOT_LEN]>,
}

const EMPTY: Record = Record { status: CLEARED, occurrences: 0, aging: 0, snapshot: None };

/// The DTC memory (fixed size, no allocation).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DtcMemory {
    records: [Record; COUNT],
}

impl Default for DtcMemory {
    fn default() -> Self {
        Self { records: [EMPTY; COUNT] }
    }
}

/// A DTC with its status, as reports list them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DtcStatus {
    /// The DTC.
    pub dtc: Dtc,
    /// Its status byte.
    pub status: u8,
    /// What it means.
    pub name: &'static str,
}

impl DtcMemory {
    /// Every supported DTC with its status, in table order.
    pub fn iter(&self) -> impl Iterator<Item = DtcStatus> + '_ {
        TABLE.iter().zip(&self.records).map(|(e, r)| DtcStatus { dtc: e.dtc, status: r.status, name: e.name })
    }

    /// The DTCs whose status records a failure ([`evsil_dbc::dtc::FAILURE_BITS`]),
    /// in table order: what `ReadDTCInformation` reports for a mask of those
    /// bits, and what the exit report lists.
    pub fn recorded(&self) -> impl Iterator<Item = evsil_dbc::DtcRecord> + '_ {
        TABLE.iter().zip(&self.records).filter(|(_, r)| r.status & evsil_dbc::dtc::FAILURE_BITS != 0).map(
            |(e, r)| evsil_dbc::DtcRecord {
                dtc: e.dtc,
                status: r.status,
                occurrences: r.occurrences,
                description: e.name,
            },
        )
    }

    fn index(dtc: Dtc) -> Option<usize> {
        TABLE.iter().position(|e| e.dtc == dtc)
    }

    /// True for a DTC of the table.
    pub fn supports(dtc: Dtc) -> bool {
        Self::index(dtc).is_some()
    }

    /// The status of `dtc`.
    pub fn status(&self, dtc: Dtc) -> Option<u8> {
        Self::index(dtc).map(|i| self.records[i].status)
    }

    /// Updates every DTC with one tick's observation.
    pub fn update(&mut self, o: &Observation) {
        for (e, r) in TABLE.iter().zip(self.records.iter_mut()) {
            match verdict(e, o) {
                Verdict::Failed => {
                    if r.status & TF == 0 {
                        r.occurrences = r.occurrences.saturating_add(1);
                    }
                    if r.snapshot.is_none() {
                        r.snapshot = Some(snapshot(&o.live));
                    }
                    r.status |= TF | TFTOC | PDTC | CDTC | TFSLC;
                    r.status &= !(TNCSLC | TNCTOC);
                    if e.safe {
                        r.status |= WIR;
                    }
                    r.aging = 0;
                }
                Verdict::Passed => {
                    r.status &= !(TF | TNCSLC | TNCTOC | WIR);
                }
                Verdict::NotCompleted => {}
            }
        }
    }

    /// A new operation cycle begins (power on, ECUReset).
    pub fn new_operation_cycle(&mut self) {
        for r in &mut self.records {
            let tested_and_passed = r.status & (TFTOC | TNCTOC) == 0;
            if tested_and_passed {
                r.status &= !PDTC;
                if r.status & CDTC != 0 {
                    r.aging = r.aging.saturating_add(1);
                    if r.aging >= AGING_CYCLES {
                        r.status &= !CDTC;
                        r.aging = 0;
                    }
                }
            }
            r.status &= !TFTOC;
            r.status |= TNCTOC;
        }
    }

    /// Clears one DTC, or all with `None`.
    pub fn clear(&mut self, dtc: Option<Dtc>) {
        for (e, r) in TABLE.iter().zip(self.records.iter_mut()) {
            if dtc.is_none_or(|d| d == e.dtc) {
                *r = EMPTY;
            }
        }
    }

    /// The snapshot record of `dtc` (DID-tagged, as 0x19 0x04 sends it),
    /// appended to `out`: record number, number of DIDs, (DID, data)*.
    /// Nothing when none is stored.
    pub fn write_snapshot(&self, dtc: Dtc, out: &mut Vec<u8>) {
        let Some(i) = Self::index(dtc) else { return };
        let Some(s) = self.records[i].snapshot else { return };
        out.push(SNAPSHOT_RECORD);
        out.push(SNAPSHOT_DIDS.len() as u8);
        let mut at = 0;
        for (d, n) in SNAPSHOT_DIDS.iter().zip([2usize, 2, 1, 2]) {
            out.extend_from_slice(&d.to_be_bytes());
            out.extend_from_slice(&s[at..at + n]);
            at += n;
        }
    }

    /// An extended data record of `dtc` (record number then data); false
    /// for an unknown record number.
    pub fn write_extended(&self, dtc: Dtc, record: u8, out: &mut Vec<u8>) -> bool {
        let Some(i) = Self::index(dtc) else { return false };
        let r = &self.records[i];
        match record {
            OCCURRENCE_RECORD => out.extend_from_slice(&[OCCURRENCE_RECORD, r.occurrences]),
            AGING_RECORD => out.extend_from_slice(&[AGING_RECORD, r.aging]),
            0xFF => out.extend_from_slice(&[OCCURRENCE_RECORD, r.occurrences, AGING_RECORD, r.aging]),
            _ => return false,
        }
        true
    }

    /// The occurrence counter of `dtc`.
    pub fn occurrences(&self, dtc: Dtc) -> Option<u8> {
        Self::index(dtc).map(|i| self.records[i].occurrences)
    }
}

/// The snapshot DIDs' data, in their DID encodings (a fixed buffer: no
/// allocation per tick).
fn snapshot(live: &LiveValues) -> [u8; SNAPSHOT_LEN] {
    let speed = did::scaled_i16(live.vehicle_speed_kmh, 0.01);
    let soc = did::scaled_u16(live.soc_pct, 0.01);
    let torque = did::scaled_i16(live.torque_req_nm, 0.1);
    [speed[0], speed[1], soc[0], soc[1], did::state_byte(live.state), torque[0], torque[1]]
}
