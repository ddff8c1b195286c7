//! Monitors: fault codes, the fault flags of `VCU_Status`, and the latched
//! diagnostic records (a small fault memory).

/// A fault the VCU detects. The discriminant is the diagnostic code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum FaultCode {
    /// `MCU_State` missing for `timeout_cycles` cycles.
    McuTimeout = 0x01,
    /// `BMS_State` missing for `timeout_cycles` cycles.
    BmsTimeout = 0x02,
    /// `ESC_State` missing for `timeout_cycles` cycles.
    EscTimeout = 0x03,
    /// A plant frame failed its E2E CRC or length check (or carried an
    /// undefined value).
    E2eCrc = 0x10,
    /// A plant frame was repeated or out of sequence (replay, second sender).
    E2eSequence = 0x11,
    /// The BMS reports SOC_LOW.
    SocLow = 0x20,
    /// The BMS allows no discharge power.
    DischargeLimit = 0x21,
    /// The BMS reports FAULT.
    BmsFault = 0x22,
    /// The MCU reports safe torque off (or FAULT) while torque is requested.
    McuSafeOff = 0x30,
}

/// How the VCU reacts to a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reaction {
    /// SAFE: torque off, hydraulic brake per policy, recovery after
    /// `recovery_cycles` valid cycles.
    Safe,
    /// DEGRADED: torque limited while the condition lasts.
    Degrade,
    /// Recorded and flagged, no change of state. A corrupted frame (CRC or
    /// length) is dropped like a lost one; the stream is judged by the valid
    /// frames that do arrive, and goes to SAFE through its timeout when none
    /// arrive for `timeout_cycles`. So a burst of junk on the bus costs
    /// frames, not the drive, while a replay or a second sender (a sequence
    /// error with a valid CRC) still goes to SAFE at once.
    Record,
}

impl FaultCode {
    /// Every code, in code order.
    pub const ALL: [FaultCode; 9] = [
        Self::McuTimeout,
        Self::BmsTimeout,
        Self::EscTimeout,
        Self::E2eCrc,
        Self::E2eSequence,
        Self::SocLow,
        Self::DischargeLimit,
        Self::BmsFault,
        Self::McuSafeOff,
    ];

    /// The diagnostic code.
    pub fn code(self) -> u16 {
        self as u16
    }

    /// Short name, as in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::McuTimeout => "MCU_TIMEOUT",
            Self::BmsTimeout => "BMS_TIMEOUT",
            Self::EscTimeout => "ESC_TIMEOUT",
            Self::E2eCrc => "E2E_CRC",
            Self::E2eSequence => "E2E_SEQUENCE",
            Self::SocLow => "SOC_LOW",
            Self::DischargeLimit => "DISCHARGE_LIMIT",
            Self::BmsFault => "BMS_FAULT",
            Self::McuSafeOff => "MCU_SAFE_OFF",
        }
    }

    /// The reaction this fault triggers.
    pub fn reaction(self) -> Reaction {
        match self {
            Self::SocLow | Self::McuSafeOff => Reaction::Degrade,
            Self::E2eCrc => Reaction::Record,
            _ => Reaction::Safe,
        }
    }

    fn index(self) -> usize {
        match self {
            Self::McuTimeout => 0,
            Self::BmsTimeout => 1,
            Self::EscTimeout => 2,
            Self::E2eCrc => 3,
            Self::E2eSequence => 4,
            Self::SocLow => 5,
            Self::DischargeLimit => 6,
            Self::BmsFault => 7,
            Self::McuSafeOff => 8,
        }
    }
}

impl core::fmt::Display for FaultCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "0x{:02X} {}", self.code(), self.name())
    }
}

/// A set of fault codes (bit per code).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct FaultSet(u16);

impl FaultSet {
    /// No fault.
    pub const EMPTY: Self = Self(0);

    /// Adds a code.
    pub fn insert(&mut self, c: FaultCode) {
        self.0 |= 1 << c.index();
    }

    /// True if `c` is in the set.
    pub fn contains(self, c: FaultCode) -> bool {
        self.0 & (1 << c.index()) != 0
    }

    /// True if no code is in the set.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// True if any code triggers `reaction`.
    pub fn any(self, reaction: Reaction) -> bool {
        !self.only(reaction).is_empty()
    }

    /// Every code with this reaction (a bit mask; the VCU asks each tick,
    /// almost always of an empty set, so no iteration over the codes).
    fn with_reaction(reaction: Reaction) -> Self {
        let mut out = Self::EMPTY;
        for c in FaultCode::ALL {
            if c.reaction() == reaction {
                out.insert(c);
            }
        }
        out
    }

    /// The union.
    pub fn union(self, other: Self) -> Self {
        Self(self.0 | other.0)
    }

    /// The codes, in code order.
    pub fn iter(self) -> impl Iterator<Item = FaultCode> {
        FaultCode::ALL.into_iter().filter(move |c| self.contains(*c))
    }

    /// Keeps only codes with this reaction.
    pub fn only(self, reaction: Reaction) -> Self {
        if self.is_empty() {
            return Self::EMPTY;
        }
        Self(self.0 & Self::with_reaction(reaction).0)
    }
}

/// The fault flags of `VCU_Status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FaultFlags {
    /// FaultMcuTimeout.
    pub mcu_timeout: bool,
    /// FaultBmsTimeout.
    pub bms_timeout: bool,
    /// FaultEscTimeout.
    pub esc_timeout: bool,
    /// FaultE2eCrc.
    pub e2e_crc: bool,
    /// FaultE2eSequence.
    pub e2e_sequence: bool,
    /// FaultSocLow.
    pub soc_low: bool,
    /// FaultDischargeLimit (also set for a BMS FAULT, which has no flag of its own).
    pub discharge_limit: bool,
    /// FaultMcuSafeOff.
    pub mcu_safe_off: bool,
}

impl FaultFlags {
    /// The flags of a fault set.
    pub fn from_set(s: FaultSet) -> Self {
        Self {
            mcu_timeout: s.contains(FaultCode::McuTimeout),
            bms_timeout: s.contains(FaultCode::BmsTimeout),
            esc_timeout: s.contains(FaultCode::EscTimeout),
            e2e_crc: s.contains(FaultCode::E2eCrc),
            e2e_sequence: s.contains(FaultCode::E2eSequence),
            soc_low: s.contains(FaultCode::SocLow),
            discharge_limit: s.contains(FaultCode::DischargeLimit) || s.contains(FaultCode::BmsFault),
            mcu_safe_off: s.contains(FaultCode::McuSafeOff),
        }
    }

    /// True if any flag is set.
    pub fn any(&self) -> bool {
        self.mcu_timeout
            || self.bms_timeout
            || self.esc_timeout
            || self.e2e_crc
            || self.e2e_sequence
            || self.soc_low
            || self.discharge_limit
            || self.mcu_safe_off
    }
}

/// One entry of the fault memory. Records are never erased while the VCU
/// runs: `active` follows the fault, the times and the count stay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiagnosticRecord {
    /// The fault.
    pub code: FaultCode,
    /// Scenario time of the first detection, s.
    pub first_s: f64,
    /// Scenario time of the latest detection, s.
    pub last_s: f64,
    /// Cycles (ticks) in which the fault was detected.
    pub count: u64,
    /// Detected in the latest cycle.
    pub active: bool,
}

/// The fault memory: at most one record per code, fixed size, no allocation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DiagnosticLog {
    records: [Option<DiagnosticRecord>; 9],
    /// The codes whose record is active (detected at the last update).
    active: FaultSet,
}

impl DiagnosticLog {
    /// An empty memory.
    pub fn new() -> Self {
        Self::default()
    }

    /// Updates the memory with the faults detected at `now_s`.
    pub fn update(&mut self, now_s: f64, detected: FaultSet) {
        // Almost every tick: nothing detected, nothing active. Nothing to do.
        if detected.is_empty() && self.active.is_empty() {
            return;
        }
        self.active = detected;
        for c in FaultCode::ALL {
            let slot = self.records.get_mut(c.index());
            let Some(slot) = slot else { continue };
            if detected.contains(c) {
                match slot {
                    Some(r) => {
                        r.last_s = now_s;
                        r.count = r.count.saturating_add(1);
                        r.active = true;
                    }
                    None => {
                        *slot = Some(DiagnosticRecord {
                            code: c,
                            first_s: now_s,
                            last_s: now_s,
                            count: 1,
                            active: true,
                        })
                    }
                }
            } else if let Some(r) = slot {
                r.active = false;
            }
        }
    }

    /// The record of a code, if it was ever detected.
    pub fn get(&self, code: FaultCode) -> Option<&DiagnosticRecord> {
        self.records.get(code.index()).and_then(Option::as_ref)
    }

    /// Every record, in code order.
    pub fn iter(&self) -> impl Iterator<Item = &DiagnosticRecord> {
        self.records.iter().filter_map(Option::as_ref)
    }

    /// True if nothing was ever detected.
    pub fn is_empty(&self) -> bool {
        self.records.iter().all(Option::is_none)
    }
}

/// What the receiver saw of one plant message in this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStatus {
    /// Frames accepted this cycle (E2E OK and decoded).
    pub valid_frames: u32,
    /// Frames rejected for CRC, length or undefined content this cycle.
    pub crc_errors: u32,
    /// Frames rejected as repeated or out of sequence this cycle.
    pub sequence_errors: u32,
    /// No valid frame for `timeout_cycles` cycles (E2E TIMEOUT).
    pub timed_out: bool,
}

impl LinkStatus {
    /// One good frame this cycle.
    pub const OK: Self = Self { valid_frames: 1, crc_errors: 0, sequence_errors: 0, timed_out: false };

    /// Nothing received this cycle, not (yet) timed out.
    pub const SILENT: Self = Self { valid_frames: 0, crc_errors: 0, sequence_errors: 0, timed_out: false };

    /// A valid frame and no rejected one this cycle.
    pub fn clean(&self) -> bool {
        self.valid_frames > 0 && self.crc_errors == 0 && self.sequence_errors == 0 && !self.timed_out
    }
}
