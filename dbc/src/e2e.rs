//! End-to-end protection, AUTOSAR E2E Profile 1 style.
//!
//! The CRC is CRC-8-SAE-J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over the
//! 16-bit data ID (the CAN ID, high byte first) followed by the payload
//! without the CRC byte. The alive counter runs 0..=14 and wraps to 0; 15 is
//! never sent.
//!
//! The sender ([`E2eSender`]) fills counter and CRC into an encoded frame.
//! The receiver ([`E2eReceiver`], one per received message, the same type in
//! every node) judges every frame ([`FrameVerdict`]) and, called once per
//! receive cycle, says whether the cycle brought a valid frame, none, or ends
//! in a timeout ([`CycleStatus`]). Its policy after a timeout is documented in
//! [`E2eReceiver`].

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
    let reg = j1850_byte(j1850_byte(alg.init, hi), lo);
    // The bytes before the CRC byte, then those after it: no test per byte.
    let (before, after) = data.split_at(crc_byte.min(data.len()));
    let after = after.get(1..).unwrap_or(&[]);
    let reg = before.iter().fold(reg, |r, b| j1850_byte(r, *b));
    after.iter().fold(reg, |r, b| j1850_byte(r, *b)) ^ alg.xorout
}

/// Why a frame could not be protected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum E2eError {
    /// The DBC puts the message's CRC signal beyond its DLC.
    #[error("{message}: the DBC puts the E2E CRC in byte {byte}, outside its {dlc} bytes: fix the DBC")]
    CrcOutside {
        /// Message name.
        message: &'static str,
        /// The CRC's byte.
        byte: usize,
        /// DLC from the DBC.
        dlc: u8,
    },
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
    let crc_byte = write_counter(def, frame, counter)?;
    let data_id = frame.id().data_id();
    let data = frame.data_mut();
    data[crc_byte] = crc(data_id, data, crc_byte);
    Ok(())
}

/// Writes `counter` into an encoded frame of `def` after checking that the
/// message is protected and the frame has its DLC; the CRC's byte.
fn write_counter(def: &MessageDef, frame: &mut CanFrame, counter: u8) -> Result<usize, E2eError> {
    let (crc_sig, ctr_sig) = match (def.crc_signal(), def.counter_signal()) {
        (Some(c), Some(k)) => (c, k),
        _ => return Err(E2eError::NotProtected(def.name)),
    };
    if frame.len() != usize::from(def.dlc) {
        return Err(E2eError::Length { message: def.name, expected: usize::from(def.dlc), got: frame.len() });
    }
    let crc_byte = usize::from(crc_sig.start_bit / 8);
    if crc_byte >= frame.len() {
        // The DBC puts the CRC outside the frame: generated code never does.
        return Err(E2eError::CrcOutside { message: def.name, byte: crc_byte, dlc: def.dlc });
    }
    ctr_sig.insert_raw(u64::from(counter & 0x0F), frame.data_mut());
    Ok(crc_byte)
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

    /// Writes the counter only and advances it, for a frame that gets more
    /// bytes before it is sent: SecOC writes its authenticator (which covers
    /// the counter) and then seals the CRC ([`crate::secoc::reseal_crc`]), so
    /// a CRC computed here would be thrown away. The frame is not valid
    /// until sealed.
    pub fn count(&mut self, def: &MessageDef, frame: &mut CanFrame) -> Result<(), E2eError> {
        write_counter(def, frame, self.next)?;
        self.next = (self.next + 1) % COUNTER_MODULO;
        Ok(())
    }
}

mod receiver;

pub use receiver::{CycleResult, CycleStatus, E2eConfig, E2eCounts, E2eReceiver, FrameVerdict};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{defs, VcuBrakeCmd, VcuMotorCmd};

    const J1850: crc::Crc<u8> = crc::Crc::<u8>::new(&crc::CRC_8_SAE_J1850);
    use crate::Message;

    // Hand-computed: CRC-8-SAE-J1850 (0x1D, init 0xFF, xorout 0xFF).
    // The catalogue check value over "123456789" is 0x4B.
    #[test]
    fn crc_catalogue_check_value() {
        assert_eq!(J1850.checksum(b"123456789"), 0x4B);
        // The table-driven CRC over a data ID and payload is the crate's over the same bytes.
        assert_eq!(crc(0x3132, b"3456789", 8), 0x4B);
    }

    #[test]
    fn a_counted_frame_sealed_later_is_the_protected_frame() -> Result<(), String> {
        let def = VcuMotorCmd::DEF;
        let f = VcuMotorCmd { motor_torque_req: 123.4, ..Default::default() }
            .encode()
            .map_err(|e| e.to_string())?;
        let (mut protected, mut counted) = (f, f);
        let (mut a, mut b) = (E2eSender::starting_at(7), E2eSender::starting_at(7));
        a.protect(def, &mut protected).map_err(|e| e.to_string())?;
        b.count(def, &mut counted).map_err(|e| e.to_string())?;
        assert_eq!(b.next_counter(), 8);
        crate::secoc::reseal_crc(def, &mut counted);
        assert_eq!(protected, counted);
        Ok(())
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
        // 8 bytes since SecOC (bytes 4..7: the authenticator, zero before SecOC writes it).
        assert_eq!(f.data(), &[0xA8, 0x0E, 0xB9, 0x0B, 0, 0, 0, 0]);
        assert_eq!(bitwise(&[0x00, 0xA1, 0x0E, 0xB9, 0x0B, 0, 0, 0, 0]), 0xA8);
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

    /// A `VCU_MotorCmd` (12.3 Nm) protected with `counter`; the receiver's
    /// tests use it too.
    pub(crate) fn cmd(counter: u8) -> CanFrame {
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
}
