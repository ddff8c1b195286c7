//! The sending side: one [`SecocSender`] per protected message.
//!
//! The frame handed in already carries its signals and E2E counter; the
//! sender takes the next freshness value, writes its low byte and the
//! truncated MAC into the carrier's authenticator bytes, and seals the
//! carrier's E2E CRC again (the CRC covers the authenticator).

use super::freshness::{truncate, FreshnessCounter};
use super::keys::KeySet;
use super::mac::{MacKey, MAC_BYTES};
use super::{reseal_crc, Layout, Profile, SecocError};
use crate::CanFrame;

/// Authenticates the frames of one protected message.
#[derive(Debug, Clone)]
pub struct SecocSender {
    profile: &'static Profile,
    layout: Layout,
    mac: MacKey,
    fv: FreshnessCounter,
}

fn check_shape(def: &crate::MessageDef, f: &CanFrame) -> Result<(), SecocError> {
    if !f.is_data() || f.id() != def.id || f.len() != usize::from(def.dlc) {
        return Err(SecocError::Shape { message: def.name, expected: def.dlc, id: def.id });
    }
    Ok(())
}

impl SecocSender {
    /// A sender for `profile` with its key from `keys`; the first frame carries FV 1.
    pub fn new(profile: &'static Profile, keys: &KeySet) -> Result<Self, SecocError> {
        let key = keys.key(profile.data_id()).ok_or(SecocError::NoKey(profile.authentic.name))?;
        Ok(Self { profile, layout: Layout::of(profile)?, mac: MacKey::new(key), fv: FreshnessCounter::new() })
    }

    /// A sender whose next frame carries `next` (tests, forging tools).
    pub fn starting_at(mut self, next: u64) -> Self {
        self.fv = FreshnessCounter::starting_at(next);
        self
    }

    /// The message protected.
    pub fn profile(&self) -> &'static Profile {
        self.profile
    }

    /// The freshness value the next frame will carry.
    pub fn next_freshness(&self) -> u64 {
        self.fv.peek()
    }

    /// The truncated MAC of an authentic payload under `fv` (pure).
    pub fn mac_of(&self, authentic: &[u8], fv: u64) -> [u8; MAC_BYTES] {
        let mut buf = [0u8; 8];
        let n = self.layout.authentic_bytes(authentic, !self.profile.separate(), &mut buf);
        self.mac.truncated(self.profile.data_id(), &buf[..n], fv)
    }

    fn write(&self, carrier: &mut CanFrame, fv: u64, mac: [u8; MAC_BYTES]) {
        let l = self.layout;
        let data = carrier.data_mut();
        data[l.freshness] = truncate(fv);
        data[l.mac..l.mac + MAC_BYTES].copy_from_slice(&mac);
        reseal_crc(self.profile.carrier, carrier);
    }

    /// Authenticates a frame that carries its own authenticator
    /// (`VCU_MotorCmd`, `VCU_BrakeCmd`); the freshness value used.
    pub fn authenticate(&mut self, frame: &mut CanFrame) -> Result<u64, SecocError> {
        check_shape(self.profile.authentic, frame)?;
        if self.profile.separate() {
            return Err(SecocError::NoAuthenticator(self.profile.authentic.name));
        }
        let fv = self.fv.next_value();
        let mac = self.mac_of(frame.data(), fv);
        self.write(frame, fv, mac);
        Ok(fv)
    }

    /// Authenticates `authentic` (final, sent just before) into the separate
    /// cryptographic PDU `carrier` (`VCU_StatusAuth`, its E2E counter set).
    pub fn authenticate_into(
        &mut self,
        authentic: &CanFrame,
        carrier: &mut CanFrame,
    ) -> Result<u64, SecocError> {
        check_shape(self.profile.authentic, authentic)?;
        check_shape(self.profile.carrier, carrier)?;
        let fv = self.fv.next_value();
        let mac = self.mac_of(authentic.data(), fv);
        self.write(carrier, fv, mac);
        Ok(fv)
    }
}

#[cfg(test)]
mod tests {
    use super::super::{MOTOR_CMD, STATUS};
    use super::*;

    // The worked example of docs/secoc.md, also computed with Python's
    // `cryptography` (tests/python/test_secoc.py): the insecure default keys.
    #[test]
    fn worked_examples_match_an_independent_cmac() -> Result<(), SecocError> {
        let keys = KeySet::insecure_default(&[0xA0, 0xA1, 0xA2]);
        let s = SecocSender::new(&MOTOR_CMD, &keys)?;
        assert_eq!(s.mac_of(&[0, 0x15, 0x7B, 0, 0, 0, 0, 0], 1), [0x0E, 0x60, 0xAE]);
        let st = SecocSender::new(&STATUS, &keys)?;
        assert_eq!(st.mac_of(&[0, 1, 2, 3, 4, 5, 6, 7], 300), [0x20, 0x4A, 0x09]);
        Ok(())
    }
}
