//! SecOC at the FMI bridge: an FMU never sees an authenticator, the bridge
//! makes and checks them with the library's sender and receiver
//! ([`evsil_dbc::secoc`]), as the native nodes do.
//!
//! * [`Signer`]: the VCU's frames as the native VCU sends them: the commands
//!   authenticated in their bytes 4..7, `VCU_Status` followed by its
//!   `VCU_StatusAuth`. Used by the host when an FMU plays the VCU, and by an
//!   exported plant FMU for the command frames it builds from its inputs.
//! * [`Verifier`]: the native plant's check, for the host when an FMU plays
//!   the plant: a command is handed on only when it verifies, a `VCU_Status`
//!   only once the `VCU_StatusAuth` after it verifies against it; every
//!   frame is counted once per verdict.
//!
//! Frames of unprotected messages pass both unchanged.

use crate::signals::{build_frame, FrameBuildError};
use evsil_dbc::e2e::E2eSender;
use evsil_dbc::secoc::{
    self, KeySet, Profile, SecocConfig, SecocCounts, SecocError, SecocReceiver, SecocSender, SecocVerdict,
};
use evsil_dbc::{CanFrame, MessageDef, SignalDef};
use std::collections::BTreeMap;

/// A message that only carries another message's authenticator
/// (`VCU_StatusAuth`): no model signal; the bridge makes and checks it.
pub fn is_auth_pdu(def: &MessageDef) -> bool {
    secoc::PROFILES.iter().any(|p| p.separate() && p.carrier.id == def.id)
}

/// A SecOC authenticator signal (`<Carrier>_Freshness`, `<Carrier>_Mac`).
pub fn is_authenticator_field(def: &MessageDef, sig: &SignalDef) -> bool {
    let of_carrier = |suffix: &str| sig.name.strip_suffix(suffix) == Some(def.name);
    secoc::PROFILES.iter().any(|p| p.carrier.id == def.id) && (of_carrier("_Freshness") || of_carrier("_Mac"))
}

/// The insecure default key set of the bench (docs/secoc.md).
pub fn default_keys() -> KeySet {
    let ids: Vec<u16> = secoc::keyed_messages().into_iter().map(|(_, id)| id).collect();
    KeySet::insecure_default(&ids)
}

/// One protected message's sender, and the E2E sender of its separate PDU.
#[derive(Debug, Clone)]
struct Out {
    sender: SecocSender,
    pdu_e2e: E2eSender,
}

/// Authenticates the VCU's frames as the native VCU does.
#[derive(Debug, Clone)]
pub struct Signer {
    outs: Vec<Out>,
}

impl Signer {
    /// Senders of every protected message, with their keys from `keys`.
    pub fn new(keys: &KeySet) -> Result<Self, SecocError> {
        let outs = secoc::PROFILES
            .iter()
            .map(|p| Ok(Out { sender: SecocSender::new(p, keys)?, pdu_e2e: E2eSender::new() }))
            .collect::<Result<_, SecocError>>()?;
        Ok(Self { outs })
    }

    /// Appends `frame` (signals and E2E set) to `tx`, authenticated when its
    /// message is protected; a `VCU_Status` is followed by its `VCU_StatusAuth`.
    pub fn push(&mut self, mut frame: CanFrame, tx: &mut Vec<CanFrame>) -> Result<(), FrameBuildError> {
        let Some(out) = self.outs.iter_mut().find(|o| o.sender.profile().authentic.id == frame.id()) else {
            tx.push(frame);
            return Ok(());
        };
        let p: &'static Profile = out.sender.profile();
        let err = |source| FrameBuildError::Secoc { message: p.authentic.name, source };
        if !p.separate() {
            out.sender.authenticate(&mut frame).map_err(err)?;
            tx.push(frame);
            return Ok(());
        }
        // The PDU: E2E counter set, authenticator and CRC written by the sender.
        let mut pdu = build_frame(p.carrier, |_| None, Some(&mut out.pdu_e2e))?;
        out.sender.authenticate_into(&frame, &mut pdu).map_err(err)?;
        tx.push(frame);
        tx.push(pdu);
        Ok(())
    }
}

/// Checks the VCU's frames as the native plant does (frames reach it after
/// their E2E check passed).
#[derive(Debug, Clone)]
pub struct Verifier {
    rx: Vec<SecocReceiver>,
    /// The last `VCU_Status` that passed E2E, waiting for its `VCU_StatusAuth`.
    pending: Option<CanFrame>,
}

impl Verifier {
    /// Receivers of every protected message, with their keys from `keys`.
    pub fn new(keys: &KeySet, cfg: SecocConfig) -> Result<Self, SecocError> {
        let rx =
            secoc::PROFILES.iter().map(|p| SecocReceiver::new(p, keys, cfg)).collect::<Result<_, _>>()?;
        Ok(Self { rx, pending: None })
    }

    /// The frame whose values may be used now, if any: `frame` itself when
    /// it is not protected or verifies; for a `VCU_StatusAuth` that verifies,
    /// the `VCU_Status` it authenticates; `None` for a rejected frame and a
    /// `VCU_Status` waiting for its authenticator.
    pub fn check(&mut self, frame: &CanFrame) -> Option<CanFrame> {
        let id = frame.id();
        let r =
            self.rx.iter_mut().find(|r| r.profile().authentic.id == id || r.profile().carrier.id == id)?;
        let p = r.profile();
        if !p.separate() {
            return (r.verify_pair(frame, frame) == SecocVerdict::Ok).then_some(*frame);
        }
        if id == p.authentic.id {
            // A status replaced before its authenticator came is unpaired.
            if self.pending.replace(*frame).is_some() {
                r.unpaired();
            }
            return None;
        }
        match self.pending.take() {
            Some(authentic) => (r.verify_pair(&authentic, frame) == SecocVerdict::Ok).then_some(authentic),
            None => {
                r.unpaired();
                None
            }
        }
    }

    /// Ends every receiver's receive cycle (timeouts, re-sync).
    pub fn end_cycle(&mut self) {
        for r in &mut self.rx {
            let _ = r.end_cycle();
        }
    }

    /// The counts per protected message, under its name (as the plant's `NodeStats.secoc`).
    pub fn counts(&self) -> BTreeMap<String, SecocCounts> {
        self.rx.iter().map(|r| (r.profile().authentic.name.to_string(), r.counts())).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use evsil_dbc::msg::defs;

    fn frame(def: &'static MessageDef, e2e: &mut E2eSender) -> Result<CanFrame, FrameBuildError> {
        build_frame(def, |s| (s.name == "MotorTorqueReq").then_some(100.0), Some(e2e))
    }

    #[test]
    fn signed_frames_verify_and_forged_ones_do_not() -> Result<(), Box<dyn std::error::Error>> {
        let keys = default_keys();
        let (mut signer, mut verifier) = (Signer::new(&keys)?, Verifier::new(&keys, SecocConfig::default())?);
        let (mut m, mut s) = (E2eSender::new(), E2eSender::new());
        let mut tx = Vec::new();
        signer.push(frame(&defs::VCU_MOTOR_CMD, &mut m)?, &mut tx)?;
        signer.push(frame(&defs::VCU_STATUS, &mut s)?, &mut tx)?;
        let ids: Vec<_> = tx.iter().map(|f| f.id()).collect();
        assert_eq!(ids, [defs::VCU_MOTOR_CMD.id, defs::VCU_STATUS.id, defs::VCU_STATUS_AUTH.id]);
        assert_eq!(verifier.check(&tx[0]), Some(tx[0]));
        assert_eq!(verifier.check(&tx[1]), None, "a status waits for its authenticator");
        assert_eq!(verifier.check(&tx[2]), Some(tx[1]));
        // Unsigned: E2E valid, no authenticator.
        assert_eq!(verifier.check(&frame(&defs::VCU_MOTOR_CMD, &mut m)?), None);
        let c = verifier.counts();
        assert_eq!((c["VCU_MotorCmd"].ok, c["VCU_MotorCmd"].rejected()), (1, 1));
        assert_eq!(c["VCU_Status"].ok, 1);
        Ok(())
    }

    #[test]
    fn authenticators_are_bridge_fields() {
        let def = &defs::VCU_STATUS_AUTH;
        assert!(is_auth_pdu(def) && !is_auth_pdu(&defs::VCU_STATUS));
        let mac = defs::VCU_MOTOR_CMD.signal("VCU_MotorCmd_Mac");
        assert!(mac.is_some_and(|s| is_authenticator_field(&defs::VCU_MOTOR_CMD, s)));
        let t = defs::VCU_MOTOR_CMD.signal("MotorTorqueReq");
        assert!(t.is_some_and(|s| !is_authenticator_field(&defs::VCU_MOTOR_CMD, s)));
    }
}
