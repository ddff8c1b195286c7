//! End-to-end protection, AUTOSAR E2E Profile 1 style.
//!
//! The CRC is CRC-8-SAE-J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over the
//! 16-bit data ID (the CAN ID, high byte first) followed by the payload
//! without the CRC byte. The alive counter runs 0..=14 and wraps to 0; 15 is
//! never sent.
//!
//! The sender fills counter and CRC into an encoded frame. The checker, one
//! per received message, classifies every frame and, called once per receive
//! cycle, reports a timeout when no valid frame arrived for a number of cycles.

use crate::signal::MessageDef;
use crate::CanFrame;

/// Counter values wrap after 14.
pub const COUNTER_MODULO: u8 = 15;

/// CRC-8-SAE-J1850 one byte at a time: the register after shifting in a byte
/// (MSB first, not reflected), for every value of register ^ byte.
static J1850_TABLE: [u8; 256] = j1850_table(crc::CRC_8_SAE_J1850.poly);

const fn j1850_table(poly: u8) -> [u8; 256] {
    let mut table = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u8;
        let mut bit = 0;
        while bit < 8 {
            c = if c & 0x80 != 0 { (c << 1) ^ poly } else { c << 1 };
            bit += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
}

#[inline]
fn j1850_byte(reg: u8, byte: u8) -> u8 {
    J1850_TABLE[usize::from(reg ^ byte)]
}

/// The E2E CRC of a payload: over the data ID (high byte first), then every
/// payload byte except the one at `crc_byte`.
///
/// Table-driven over the same parameters as the `crc` crate's
/// `CRC_8_SAE_J1850` (init 0xFF, xor-out 0xFF): one lookup per byte on the
/// hot path of every protected frame sent and checked (the tests compare it
/// with the crate on random payloads).
pub fn crc(data_id: u16, data: &[u8], crc_byte: usize) -> u8 {
    let alg = &crc::CRC_8_SAE_J1850;
    let [hi, lo] = data_id.to_be_bytes();
    let mut reg = j1850_byte(j1850_byte(alg.init, hi), lo);
    for (i, b) in data.iter().enumerate() {
        if i != crc_byte {
            reg = j1850_byte(reg, *b);
        }
    }
    reg ^ alg.xorout
}

/// Why a frame could not be protected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum E2eError {
    /// The message has no E2E signals in the DBC.
    #[error("{0} is not E2E protected in the DBC")]
    NotProtected(&'static str),
    /// The frame's length differs from the DBC.
    #[error("{message}: frame has {got} bytes, the DBC defines {expected}")]
    Length {
        /// Message name.
        message: &'static str,
        /// DLC from the DBC.
        expected: usize,
        /// Frame length.
        got: usize,
    },
}

/// Writes `counter` and the matching CRC into an encoded frame.
pub fn protect_with_counter(def: &MessageDef, frame: &mut CanFrame, counter: u8) -> Result<(), E2eError> {
    let (crc_sig, ctr_sig) = match (def.crc_signal(), def.counter_signal()) {
        (Some(c), Some(k)) => (c, k),
        _ => return Err(E2eError::NotProtected(def.name)),
    };
    if frame.len() != usize::from(def.dlc) {
        return Err(E2eError::Length { message: def.name, expected: usize::from(def.dlc), got: frame.len() });
    }
    let crc_byte = usize::from(crc_sig.start_bit / 8);
    let data_id = frame.id().data_id();
    let data = frame.data_mut();
    ctr_sig.insert_raw(u64::from(counter & 0x0F), data);
    let c = crc(data_id, data, crc_byte);
    data[crc_byte] = c;
    Ok(())
}

/// Fills counter and CRC of one message stream.
#[derive(Debug, Clone, Default)]
pub struct E2eSender {
    next: u8,
}

impl E2eSender {
    /// A sender whose first frame carries counter 0.
    pub fn new() -> Self {
        Self { next: 0 }
    }

    /// A sender that continues from `counter` (its next frame carries it).
    pub fn starting_at(counter: u8) -> Self {
        Self { next: counter % COUNTER_MODULO }
    }

    /// The counter the next frame will carry.
    pub fn next_counter(&self) -> u8 {
        self.next
    }

    /// Protects a frame and advances the counter.
    pub fn protect(&mut self, def: &MessageDef, frame: &mut CanFrame) -> Result<(), E2eError> {
        protect_with_counter(def, frame, self.next)?;
        self.next = (self.next + 1) % COUNTER_MODULO;
        Ok(())
    }
}

/// What the checker concluded about one frame, or about a receive cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum E2eStatus {
    /// CRC correct, counter advanced by 1..=max_delta (or the first frame).
    Ok,
    /// CRC correct, same counter as the previous valid frame.
    Repeated,
    /// CRC correct, but the counter jumped by more than max_delta (or is 15).
    WrongSequence,
    /// CRC wrong, wrong length, or not a data frame.
    CrcError,
    /// No valid frame for the configured number of receive cycles.
    Timeout,
}

impl E2eStatus {
    /// The AUTOSAR-style name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ok => "OK",
            Self::Repeated => "REPEATED",
            Self::WrongSequence => "WRONG_SEQUENCE",
            Self::CrcError => "CRC_ERROR",
            Self::Timeout => "TIMEOUT",
        }
    }
}

impl core::fmt::Display for E2eStatus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// Receiver-side settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct E2eConfig {
    /// Largest counter step still accepted as OK (1: no frame may be lost;
    /// 2: one lost frame is tolerated).
    pub max_delta_counter: u8,
    /// Receive cycles without a valid frame before TIMEOUT.
    pub timeout_cycles: u32,
}

impl Default for E2eConfig {
    fn default() -> Self {
        Self { max_delta_counter: 2, timeout_cycles: 3 }
    }
}

/// Counts of what a checker has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct E2eCounts {
    /// Frames accepted.
    pub ok: u64,
    /// Frames lost in between accepted ones (counter gaps within max_delta).
    pub lost: u64,
    /// Frames rejected as repeated.
    pub repeated: u64,
    /// Frames rejected as out of sequence.
    pub wrong_sequence: u64,
    /// Frames rejected for CRC or length.
    pub crc_error: u64,
    /// Receive cycles that ended in TIMEOUT.
    pub timeout_cycles: u64,
}

impl E2eCounts {
    /// Frames rejected for any reason.
    pub fn rejected(&self) -> u64 {
        self.repeated + self.wrong_sequence + self.crc_error
    }
}

/// Checks one received message stream.
#[derive(Debug, Clone)]
pub struct E2eChecker {
    def: &'static MessageDef,
    cfg: E2eConfig,
    last_counter: Option<u8>,
    ok_this_cycle: bool,
    cycles_without_ok: u32,
    counts: E2eCounts,
}

impl E2eChecker {
    /// A checker for the message `def` (which must be E2E protected).
    pub fn new(def: &'static MessageDef, cfg: E2eConfig) -> Self {
        Self {
            def,
            cfg,
            last_counter: None,
            ok_this_cycle: false,
            cycles_without_ok: 0,
            counts: E2eCounts::default(),
        }
    }

    /// The message this checker guards.
    pub fn def(&self) -> &'static MessageDef {
        self.def
    }

    /// Classifies one received frame of this message.
    pub fn check(&mut self, frame: &CanFrame) -> E2eStatus {
        let status = self.classify(frame);
        match status {
            E2eStatus::Ok => {
                self.counts.ok += 1;
                self.ok_this_cycle = true;
            }
            E2eStatus::Repeated => self.counts.repeated += 1,
            E2eStatus::WrongSequence => self.counts.wrong_sequence += 1,
            E2eStatus::CrcError => self.counts.crc_error += 1,
            E2eStatus::Timeout => {}
        }
        status
    }

    fn classify(&mut self, frame: &CanFrame) -> E2eStatus {
        let (crc_sig, ctr_sig) = match (self.def.crc_signal(), self.def.counter_signal()) {
            (Some(c), Some(k)) => (c, k),
            _ => return E2eStatus::CrcError,
        };
        if !frame.is_data() || frame.id() != self.def.id || frame.len() != usize::from(self.def.dlc) {
            return E2eStatus::CrcError;
        }
        let data = frame.data();
        let crc_byte = usize::from(crc_sig.start_bit / 8);
        if crc(frame.id().data_id(), data, crc_byte) != data[crc_byte] {
            return E2eStatus::CrcError;
        }
        let counter = ctr_sig.extract_raw(data) as u8;
        if counter >= COUNTER_MODULO {
            return E2eStatus::WrongSequence;
        }
        let Some(last) = self.last_counter else {
            self.last_counter = Some(counter);
            return E2eStatus::Ok;
        };
        let delta = (counter + COUNTER_MODULO - last) % COUNTER_MODULO;
        if delta == 0 {
            E2eStatus::Repeated
        } else if delta <= self.cfg.max_delta_counter {
            self.counts.lost += u64::from(delta - 1);
            self.last_counter = Some(counter);
            E2eStatus::Ok
        } else {
            // Resynchronise on the new sequence; the jump itself is the error.
            self.last_counter = Some(counter);
            E2eStatus::WrongSequence
        }
    }

    /// Ends a receive cycle: `Timeout` when no valid frame arrived in the last
    /// `timeout_cycles` cycles, `Ok` otherwise.
    pub fn end_cycle(&mut self) -> E2eStatus {
        if self.ok_this_cycle {
            self.cycles_without_ok = 0;
        } else {
            self.cycles_without_ok = self.cycles_without_ok.saturating_add(1);
        }
        self.ok_this_cycle = false;
        if self.cycles_without_ok >= self.cfg.timeout_cycles {
            self.counts.timeout_cycles += 1;
            E2eStatus::Timeout
        } else {
            E2eStatus::Ok
        }
    }

    /// Receive cycles since the last valid frame.
    pub fn cycles_without_ok(&self) -> u32 {
        self.cycles_without_ok
    }

    /// What the checker has counted.
    pub fn counts(&self) -> E2eCounts {
        self.counts
    }

    /// Forgets the counter reference (after a deliberate restart of the peer).
    pub fn reset_sequence(&mut self) {
        self.last_counter = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{defs, VcuBrakeCmd, VcuMotorCmd};

    const J1850: crc::Crc<u8> = crc::Crc::<u8>::new(&crc::CRC_8_SAE_J1850);
    use crate::{CanId, Message};

    // Hand-computed: CRC-8-SAE-J1850 (0x1D, init 0xFF, xorout 0xFF).
    // The catalogue check value over "123456789" is 0x4B.
    #[test]
    fn crc_catalogue_check_value() {
        assert_eq!(J1850.checksum(b"123456789"), 0x4B);
        // The table-driven CRC over a data ID and payload is the crate's over the same bytes.
        assert_eq!(crc(0x3132, b"3456789", 8), 0x4B);
    }

    #[test]
    fn table_crc_matches_the_crate_on_random_payloads() {
        let mut seed = 0x2545_F491_4F6C_DD1Du64;
        for _ in 0..20_000 {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let bytes = seed.to_le_bytes();
            let len = (seed >> 56) as usize % 9;
            let data = &bytes[..len];
            let skip = (seed >> 40) as usize % 9;
            let id = (seed >> 8) as u16;
            let mut msg: Vec<u8> = id.to_be_bytes().to_vec();
            msg.extend(data.iter().enumerate().filter(|(i, _)| *i != skip).map(|(_, b)| *b));
            assert_eq!(crc(id, data, skip), J1850.checksum(&msg), "id {id:04X} data {data:02X?} skip {skip}");
        }
    }

    // Vectors worked by hand with the bit-at-a-time algorithm below (and
    // cross-checked with a Python implementation over cantools' encoding).
    #[test]
    fn crc_hand_vectors() {
        assert_eq!(bitwise(&[0x00, 0x00]), 0xBE);
        assert_eq!(crc(0x0000, &[0xAA], 0), 0xBE); // byte 0 is the CRC: skipped
        assert_eq!(crc(0x00A0, &[0x00, 0x15, 0x7B, 0, 0, 0, 0, 0], 0), 0xCE);
        assert_eq!(crc(0x00A1, &[0x00, 0x0E, 0xB9, 0x0B], 0), 0x2A);
    }

    #[test]
    fn protected_frames_are_byte_exact() -> Result<(), String> {
        use crate::msg::val::MotorMode;
        let m = VcuMotorCmd { motor_mode: MotorMode::Drive, motor_torque_req: 12.3, ..Default::default() };
        let mut f = m.encode().map_err(|e| e.to_string())?;
        E2eSender::starting_at(5).protect(&defs::VCU_MOTOR_CMD, &mut f).map_err(|e| e.to_string())?;
        assert_eq!(f.data(), &[0xCE, 0x15, 0x7B, 0, 0, 0, 0, 0]);
        let b = VcuBrakeCmd { hyd_brake_torque_req: 1500.5, ..Default::default() };
        let mut f = b.encode().map_err(|e| e.to_string())?;
        E2eSender::starting_at(14).protect(&defs::VCU_BRAKE_CMD, &mut f).map_err(|e| e.to_string())?;
        assert_eq!(f.data(), &[0x2A, 0x0E, 0xB9, 0x0B]);
        Ok(())
    }

    /// Reference bit-at-a-time implementation, independent of the `crc` crate.
    fn bitwise(bytes: &[u8]) -> u8 {
        let mut c: u8 = 0xFF;
        for &b in bytes {
            c ^= b;
            for _ in 0..8 {
                c = if c & 0x80 != 0 { (c << 1) ^ 0x1D } else { c << 1 };
            }
        }
        c ^ 0xFF
    }

    fn cmd(counter: u8) -> CanFrame {
        let mut f = match (VcuMotorCmd { motor_torque_req: 12.3, ..Default::default() }).encode() {
            Ok(f) => f,
            Err(e) => panic!("encode: {e}"),
        };
        if let Err(e) = protect_with_counter(&defs::VCU_MOTOR_CMD, &mut f, counter) {
            panic!("protect: {e}");
        }
        f
    }

    #[test]
    fn sender_counts_0_to_14_and_wraps() -> Result<(), E2eError> {
        let mut s = E2eSender::new();
        let mut seen = Vec::new();
        for _ in 0..17 {
            let mut f = cmd(0);
            s.protect(&defs::VCU_MOTOR_CMD, &mut f)?;
            seen.push(f.data()[1] & 0x0F);
        }
        let want: Vec<u8> = (0..15).chain(0..2).collect();
        assert_eq!(seen, want);
        Ok(())
    }

    #[test]
    fn checker_states() {
        let mut c =
            E2eChecker::new(&defs::VCU_MOTOR_CMD, E2eConfig { max_delta_counter: 2, timeout_cycles: 3 });
        assert_eq!(c.check(&cmd(3)), E2eStatus::Ok); // first frame
        assert_eq!(c.check(&cmd(4)), E2eStatus::Ok);
        assert_eq!(c.check(&cmd(4)), E2eStatus::Repeated);
        assert_eq!(c.check(&cmd(6)), E2eStatus::Ok); // one lost
        assert_eq!(c.counts().lost, 1);
        assert_eq!(c.check(&cmd(10)), E2eStatus::WrongSequence);
        assert_eq!(c.check(&cmd(11)), E2eStatus::Ok); // resynchronised
        assert_eq!(c.check(&cmd(14)), E2eStatus::WrongSequence);
        assert_eq!(c.check(&cmd(0)), E2eStatus::Ok); // wrap 14 -> 0
        let mut bad = cmd(1);
        bad.data_mut()[2] ^= 0x01;
        assert_eq!(c.check(&bad), E2eStatus::CrcError);
        let short = CanFrame::new(CanId::Standard(0xA0), &cmd(1).data()[..7]).unwrap_or(cmd(1));
        assert_eq!(c.check(&short), E2eStatus::CrcError);
        let mut fifteen = cmd(0);
        let _ = protect_with_counter(&defs::VCU_MOTOR_CMD, &mut fifteen, 15);
        assert_eq!(c.check(&fifteen), E2eStatus::WrongSequence);
        let counts = c.counts();
        assert_eq!((counts.ok, counts.repeated, counts.wrong_sequence, counts.crc_error), (5, 1, 3, 2));
    }

    #[test]
    fn checker_times_out_after_three_silent_cycles() {
        let mut c = E2eChecker::new(&defs::VCU_MOTOR_CMD, E2eConfig::default());
        assert_eq!(c.check(&cmd(0)), E2eStatus::Ok);
        assert_eq!(c.end_cycle(), E2eStatus::Ok);
        assert_eq!(c.end_cycle(), E2eStatus::Ok);
        assert_eq!(c.end_cycle(), E2eStatus::Ok);
        assert_eq!(c.end_cycle(), E2eStatus::Timeout);
        assert_eq!(c.check(&cmd(1)), E2eStatus::Ok);
        assert_eq!(c.end_cycle(), E2eStatus::Ok);
    }

    #[test]
    fn bad_frames_never_time_out_the_clock_backwards() {
        // A stream of CRC errors is not a valid frame: it still times out.
        let mut c = E2eChecker::new(&defs::VCU_BRAKE_CMD, E2eConfig::default());
        for _ in 0..3 {
            let f = match (VcuBrakeCmd { hyd_brake_torque_req: 100.0, ..Default::default() }).encode() {
                Ok(f) => f,
                Err(e) => panic!("encode: {e}"),
            };
            assert_eq!(c.check(&f), E2eStatus::CrcError); // CRC byte left at 0
            let _ = c.end_cycle();
        }
        assert_eq!(c.cycles_without_ok(), 3);
    }
}
