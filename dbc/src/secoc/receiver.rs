//! The receiving side: one [`SecocReceiver`] per protected message. Frames
//! reach it only after their E2E check passed.
//!
//! **Verdicts** ([`SecocVerdict`]), one per frame, each counted once:
//!
//! * `Ok`: the MAC verifies with a freshness value in the window
//!   (`last < FV <= last + window`); `last` moves to FV;
//! * `FreshnessReplay`: the MAC verifies with an older FV that has the same
//!   low bits (at or up to 1023 below `last`): an authentic frame played again;
//! * `FreshnessOutOfWindow`: the MAC verifies with a newer FV beyond the
//!   window (within 256 of `last`): authentic, but too many frames missed;
//! * `MissingAuthenticator`: the authenticator bytes are all zero (a sender
//!   without SecOC), or a `VCU_Status` / `VCU_StatusAuth` without its pair;
//! * `MacError`: the MAC verifies with none of these (a forgery, a wrong key,
//!   a replay older than 1024 frames).
//!
//! Only `Ok` frames may be applied.
//!
//! **Resynchronisation** (docs/secoc.md). Once the stream has gone
//! `timeout_cycles` receive cycles without an `Ok` frame (a long loss, a
//! sender restart), the receiver also accepts, counted as a `resync`:
//!
//! 1. a newer FV beyond the window, up to the frames the sender can have sent
//!    since the last `Ok` one (`window` + 2 per silent cycle, at most
//!    `max_resync_epochs` × 256): the sender kept counting while frames were
//!    lost; every accepted FV is still above `last`, so no replay gets in;
//! 2. when `accept_sender_restart`, FV = the truncated value itself if it is
//!    within 1..=`window`: a sender that restarted counts from 1 again. This
//!    lets the first `window` frames of an earlier session of the same key be
//!    replayed once the stream has timed out: the residual risk the bench
//!    accepts (production ECUs keep a trip counter in non-volatile memory,
//!    see docs/secoc.md), and what `accept_sender_restart = false` forbids.
//!
//! A receiver that restarts while its sender keeps running cannot learn the
//! sender's upper FV bits: it rejects (fail-safe, counted out of window or
//! MAC) until the sender restarts too.

use super::freshness::Freshness;
use super::keys::KeySet;
use super::mac::{mac_eq, MacKey, MAC_BYTES};
use super::{Layout, Profile, SecocError};
use crate::CanFrame;

/// How far back (in multiples of 256 frames) a rejected frame is checked for
/// being an authentic old one, to tell a replay from a forgery.
const REPLAY_EPOCHS: u64 = 4;

/// What the receiver concluded about one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SecocVerdict {
    /// Authentic and fresh: may be applied.
    Ok,
    /// The MAC does not verify.
    MacError,
    /// Authentic, but an old freshness value: a replay.
    FreshnessReplay,
    /// Authentic, but a freshness value beyond the acceptance window.
    FreshnessOutOfWindow,
    /// No authenticator (zero bytes), or an authentic frame and its
    /// cryptographic PDU that do not pair up.
    MissingAuthenticator,
}

impl SecocVerdict {
    /// The name used in logs and reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ok => "OK",
            Self::MacError => "MAC_ERROR",
            Self::FreshnessReplay => "FRESHNESS_REPLAY",
            Self::FreshnessOutOfWindow => "FRESHNESS_OUT_OF_WINDOW",
            Self::MissingAuthenticator => "MISSING_AUTHENTICATOR",
        }
    }
}

impl core::fmt::Display for SecocVerdict {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// Receiver-side settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SecocConfig {
    /// Largest accepted step of the freshness value (1..=255).
    pub window: u64,
    /// Receive cycles without an `Ok` frame before the stream counts as
    /// timed out (the node's safe reaction, and the re-sync rules).
    pub timeout_cycles: u32,
    /// Bound of the search after a silence, in multiples of 256 frames.
    pub max_resync_epochs: u64,
    /// Accept a restarted sender's FV 1..=window after a timeout.
    pub accept_sender_restart: bool,
}

impl Default for SecocConfig {
    fn default() -> Self {
        Self {
            window: super::DEFAULT_WINDOW,
            timeout_cycles: 3,
            max_resync_epochs: 64,
            accept_sender_restart: true,
        }
    }
}

/// What a receiver has seen: one count per verdict, and the re-syncs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SecocCounts {
    /// Frames authenticated and fresh.
    pub ok: u64,
    /// Frames whose MAC did not verify.
    pub mac_error: u64,
    /// Authentic frames with an old freshness value.
    pub freshness_replay: u64,
    /// Authentic frames beyond the acceptance window.
    pub freshness_out_of_window: u64,
    /// Frames without an authenticator, or unpaired.
    pub missing_authenticator: u64,
    /// Of the `ok` frames, those accepted by a re-sync rule.
    pub resyncs: u64,
    /// Receive cycles that ended without an `Ok` frame for `timeout_cycles`.
    pub timeout_cycles: u64,
}

impl SecocCounts {
    /// Frames rejected for any reason.
    pub fn rejected(&self) -> u64 {
        self.mac_error + self.freshness_replay + self.freshness_out_of_window + self.missing_authenticator
    }

    /// Counts one verdict.
    pub fn count(&mut self, v: SecocVerdict) {
        let n = match v {
            SecocVerdict::Ok => &mut self.ok,
            SecocVerdict::MacError => &mut self.mac_error,
            SecocVerdict::FreshnessReplay => &mut self.freshness_replay,
            SecocVerdict::FreshnessOutOfWindow => &mut self.freshness_out_of_window,
            SecocVerdict::MissingAuthenticator => &mut self.missing_authenticator,
        };
        *n += 1;
    }

    /// Adds another receiver's counts.
    pub fn add(&mut self, o: &Self) {
        self.ok += o.ok;
        self.mac_error += o.mac_error;
        self.freshness_replay += o.freshness_replay;
        self.freshness_out_of_window += o.freshness_out_of_window;
        self.missing_authenticator += o.missing_authenticator;
        self.resyncs += o.resyncs;
        self.timeout_cycles += o.timeout_cycles;
    }
}

/// The end of one receive cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SecocCycle {
    /// Frames accepted in the cycle.
    pub ok: u64,
    /// Frames rejected in the cycle.
    pub rejected: u64,
    /// No `Ok` frame for `timeout_cycles` cycles (including this one).
    pub timed_out: bool,
}

/// Verifies one protected message stream (see the module for the policy).
#[derive(Debug, Clone)]
pub struct SecocReceiver {
    profile: &'static Profile,
    layout: Layout,
    mac: MacKey,
    cfg: SecocConfig,
    freshness: Freshness,
    cycles_without_ok: u64,
    cycle: SecocCycle,
    counts: SecocCounts,
}

impl SecocReceiver {
    /// A receiver for `profile` with its key from `keys`.
    pub fn new(profile: &'static Profile, keys: &KeySet, cfg: SecocConfig) -> Result<Self, SecocError> {
        let key = keys.key(profile.data_id()).ok_or(SecocError::NoKey(profile.authentic.name))?;
        Ok(Self {
            profile,
            layout: Layout::of(profile)?,
            mac: MacKey::new(key),
            cfg,
            freshness: Freshness::new(cfg.window),
            cycles_without_ok: 0,
            cycle: SecocCycle::default(),
            counts: SecocCounts::default(),
        })
    }

    /// The message verified.
    pub fn profile(&self) -> &'static Profile {
        self.profile
    }

    /// The last accepted freshness value (0 before the first).
    pub fn last_freshness(&self) -> u64 {
        self.freshness.last()
    }

    /// What the receiver has counted.
    pub fn counts(&self) -> SecocCounts {
        self.counts
    }

    /// Verifies a frame that carries its own authenticator.
    pub fn verify(&mut self, frame: &CanFrame) -> SecocVerdict {
        self.verify_pair(frame, frame)
    }

    /// Verifies `authentic` against the authenticator in `carrier` (the same
    /// frame, or its separate cryptographic PDU). Counted once.
    pub fn verify_pair(&mut self, authentic: &CanFrame, carrier: &CanFrame) -> SecocVerdict {
        let v = self.judge(authentic, carrier);
        self.record(v);
        v
    }

    /// Counts a frame whose pair never came (an unpaired `VCU_Status` or `VCU_StatusAuth`).
    pub fn unpaired(&mut self) {
        self.record(SecocVerdict::MissingAuthenticator);
    }

    fn record(&mut self, v: SecocVerdict) {
        self.counts.count(v);
        if v == SecocVerdict::Ok {
            self.cycle.ok += 1;
            // In sync again from this frame on (the re-sync rules close at once).
            self.cycles_without_ok = 0;
        } else {
            self.cycle.rejected += 1;
            tracing::debug!(
                message = self.profile.authentic.name,
                verdict = v.name(),
                "SecOC: frame rejected"
            );
        }
    }

    fn judge(&mut self, authentic: &CanFrame, carrier: &CanFrame) -> SecocVerdict {
        let (p, l) = (self.profile, self.layout);
        let shape_ok = |f: &CanFrame, d: &crate::MessageDef| {
            f.is_data() && f.id() == d.id && f.len() == usize::from(d.dlc)
        };
        if !shape_ok(authentic, p.authentic) || !shape_ok(carrier, p.carrier) {
            return SecocVerdict::MissingAuthenticator;
        }
        let cd = carrier.data();
        let truncated = cd[l.freshness];
        let mut rx = [0u8; MAC_BYTES];
        rx.copy_from_slice(&cd[l.mac..l.mac + MAC_BYTES]);
        let mut buf = [0u8; 8];
        let n = l.authentic_bytes(authentic.data(), !p.separate(), &mut buf);
        let (mac, id) = (&self.mac, p.data_id());
        let verifies = |fv: u64| mac_eq(&mac.truncated(id, &buf[..n], fv), &rx);
        let c = self.freshness.judge(truncated);
        if let Some(fv) = c.fresh.filter(|&fv| verifies(fv)) {
            self.freshness.accept(fv);
            return SecocVerdict::Ok;
        }
        if self.timed_out() {
            if let Some(fv) = self.resync_candidate(truncated, &verifies) {
                self.freshness.accept(fv);
                self.counts.resyncs += 1;
                tracing::info!(
                    message = p.authentic.name,
                    "SecOC: freshness re-synchronised after a silence"
                );
                return SecocVerdict::Ok;
            }
        }
        // An authentic old frame: the older FVs with these low bits, up to
        // REPLAY_EPOCHS x 256 frames back (10 s of 10 ms frames).
        let older = (0..REPLAY_EPOCHS)
            .filter_map(|k| c.older.and_then(|fv| fv.checked_sub(k * 256)))
            .filter(|&fv| fv > 0);
        if older.into_iter().any(&verifies) {
            SecocVerdict::FreshnessReplay
        } else if c.newer.is_some_and(&verifies) {
            SecocVerdict::FreshnessOutOfWindow
        } else if truncated == 0 && rx == [0; MAC_BYTES] {
            SecocVerdict::MissingAuthenticator
        } else {
            SecocVerdict::MacError
        }
    }

    /// The re-sync rules of a timed-out stream (see the module).
    fn resync_candidate(&self, truncated: u8, verifies: &impl Fn(u64) -> bool) -> Option<u64> {
        let last = self.freshness.last();
        let reach = self.cfg.window.saturating_add(self.cycles_without_ok.saturating_mul(2));
        let reach = reach.min(self.cfg.max_resync_epochs.saturating_mul(256));
        let mut fv = super::freshness::reconstruct(last, truncated)?;
        while fv - last <= reach {
            if verifies(fv) {
                return Some(fv);
            }
            fv = fv.checked_add(256)?;
        }
        let t = u64::from(truncated);
        if self.cfg.accept_sender_restart && (1..=self.cfg.window).contains(&t) && t <= last && verifies(t) {
            return Some(t);
        }
        None
    }

    /// True when the stream has had no `Ok` frame for `timeout_cycles` cycles.
    fn timed_out(&self) -> bool {
        self.cycles_without_ok >= u64::from(self.cfg.timeout_cycles.max(1))
    }

    /// Ends a receive cycle (once per tick, after its frames).
    pub fn end_cycle(&mut self) -> SecocCycle {
        let mut c = core::mem::take(&mut self.cycle);
        if c.ok > 0 {
            self.cycles_without_ok = 0;
        } else {
            self.cycles_without_ok = self.cycles_without_ok.saturating_add(1);
        }
        c.timed_out = self.timed_out();
        if c.timed_out {
            self.counts.timeout_cycles += 1;
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::super::{SecocSender, MOTOR_CMD, STATUS};
    use super::*;
    use crate::e2e::E2eSender;
    use crate::msg::{defs, VcuMotorCmd, VcuStatus, VcuStatusAuth};
    use crate::Message;

    fn keys() -> KeySet {
        KeySet::insecure_default(&[0xA0, 0xA1, 0xA2])
    }

    struct Tx {
        e2e: E2eSender,
        sec: SecocSender,
    }

    impl Tx {
        fn new() -> Self {
            match SecocSender::new(&MOTOR_CMD, &keys()) {
                Ok(sec) => Self { e2e: E2eSender::new(), sec },
                Err(e) => panic!("{e}"),
            }
        }
        fn frame(&mut self, nm: f64) -> CanFrame {
            let mut f = match (VcuMotorCmd { motor_torque_req: nm, ..Default::default() }).encode() {
                Ok(f) => f,
                Err(e) => panic!("{e}"),
            };
            let _ = self.e2e.protect(&defs::VCU_MOTOR_CMD, &mut f);
            let _ = self.sec.authenticate(&mut f);
            f
        }
    }

    fn rx() -> SecocReceiver {
        match SecocReceiver::new(&MOTOR_CMD, &keys(), SecocConfig::default()) {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn authentic_stream_is_accepted_and_the_crc_still_holds() {
        let (mut tx, mut r) = (Tx::new(), rx());
        let mut e2e = crate::e2e::E2eReceiver::new(&defs::VCU_MOTOR_CMD, Default::default());
        for i in 0..600 {
            let f = tx.frame(f64::from(i % 50));
            assert_eq!(e2e.check(&f), crate::e2e::FrameVerdict::Ok);
            assert_eq!(r.verify(&f), SecocVerdict::Ok, "frame {i}");
        }
        assert_eq!(r.last_freshness(), 600);
    }

    #[test]
    fn replay_forgery_and_missing_authenticator() {
        let (mut tx, mut r) = (Tx::new(), rx());
        let recorded: Vec<CanFrame> = (0..5).map(|_| tx.frame(10.0)).collect();
        for f in &recorded {
            assert_eq!(r.verify(f), SecocVerdict::Ok);
        }
        assert_eq!(r.verify(&recorded[1]), SecocVerdict::FreshnessReplay);
        assert_eq!(r.verify(&recorded[4]), SecocVerdict::FreshnessReplay); // the very same frame again
        let mut forged = tx.frame(400.0);
        forged.data_mut()[2] ^= 0x40; // change the torque, keep the authenticator
        assert_eq!(r.verify(&forged), SecocVerdict::MacError);
        let mut bare = tx.frame(400.0);
        bare.data_mut()[4..8].fill(0);
        assert_eq!(r.verify(&bare), SecocVerdict::MissingAuthenticator);
        // 20 frames lost: authentic, but beyond the window of 16.
        for _ in 0..20 {
            tx.frame(1.0);
        }
        assert_eq!(r.verify(&tx.frame(1.0)), SecocVerdict::FreshnessOutOfWindow);
        let c = r.counts();
        assert_eq!(
            (c.ok, c.freshness_replay, c.mac_error, c.missing_authenticator, c.freshness_out_of_window),
            (5, 2, 1, 1, 1)
        );
    }

    #[test]
    fn old_replays_are_told_from_forgeries() {
        let (mut tx, mut r) = (Tx::new(), rx());
        let old = tx.frame(5.0);
        assert_eq!(r.verify(&old), SecocVerdict::Ok);
        for _ in 0..600 {
            assert_eq!(r.verify(&tx.frame(5.0)), SecocVerdict::Ok);
        }
        assert_eq!(r.verify(&old), SecocVerdict::FreshnessReplay, "600 frames old");
        for _ in 0..1100 {
            assert_eq!(r.verify(&tx.frame(5.0)), SecocVerdict::Ok);
        }
        assert_eq!(r.verify(&old), SecocVerdict::MacError, "beyond 1024 frames: no longer recognised");
    }

    #[test]
    fn a_wrong_key_fails_the_mac() {
        let mut tx = Tx::new();
        let other = KeySet::from_keys(
            vec![(0xA0, super::super::Key::from_bytes([7; 16]))],
            super::super::KeySource::InsecureDefault,
        );
        let mut r = match SecocReceiver::new(&MOTOR_CMD, &other, SecocConfig::default()) {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(r.verify(&tx.frame(1.0)), SecocVerdict::MacError);
    }

    #[test]
    fn resync_after_a_long_loss_and_after_a_sender_restart() {
        let (mut tx, mut r) = (Tx::new(), rx());
        for _ in 0..10 {
            assert_eq!(r.verify(&tx.frame(1.0)), SecocVerdict::Ok);
            r.end_cycle();
        }
        // 1 s of lost frames (100 cycles): beyond the window, but the stream timed out.
        for _ in 0..100 {
            tx.frame(1.0);
            r.end_cycle();
        }
        assert_eq!(r.verify(&tx.frame(1.0)), SecocVerdict::Ok);
        assert_eq!(r.counts().resyncs, 1);
        assert_eq!(r.last_freshness(), 111);
        r.end_cycle();
        // Without a timeout the same gap is rejected.
        for _ in 0..30 {
            tx.frame(1.0);
        }
        assert_eq!(r.verify(&tx.frame(1.0)), SecocVerdict::FreshnessOutOfWindow);
        // The sender restarts (FV 1 again): rejected as a replay until the stream times out.
        let mut restarted = Tx::new();
        let first = restarted.frame(1.0);
        assert_eq!(r.verify(&first), SecocVerdict::FreshnessReplay);
        for _ in 0..3 {
            r.end_cycle();
        }
        assert_eq!(r.verify(&restarted.frame(1.0)), SecocVerdict::Ok);
        assert_eq!(r.last_freshness(), 2);
        // The frames of the restarted sender from before are replays now.
        assert_eq!(r.verify(&first), SecocVerdict::FreshnessReplay);
        assert_eq!(r.verify(&restarted.frame(1.0)), SecocVerdict::Ok);
    }

    #[test]
    fn status_is_authenticated_in_its_separate_pdu() -> Result<(), Box<dyn std::error::Error>> {
        let k = keys();
        let mut sec = SecocSender::new(&STATUS, &k)?;
        let mut r = SecocReceiver::new(&STATUS, &k, SecocConfig::default())?;
        let (mut s_e2e, mut a_e2e) = (E2eSender::new(), E2eSender::new());
        let mut status = VcuStatus::default().encode()?;
        s_e2e.protect(&defs::VCU_STATUS, &mut status)?;
        let mut auth = VcuStatusAuth::default().encode()?;
        a_e2e.protect(&defs::VCU_STATUS_AUTH, &mut auth)?;
        sec.authenticate_into(&status, &mut auth)?;
        let mut e2e = crate::e2e::E2eReceiver::new(&defs::VCU_STATUS_AUTH, Default::default());
        assert_eq!(e2e.check(&auth), crate::e2e::FrameVerdict::Ok);
        assert_eq!(r.verify_pair(&status, &auth), SecocVerdict::Ok);
        let mut other = status;
        other.data_mut()[3] ^= 1;
        assert_eq!(r.verify_pair(&other, &auth), SecocVerdict::MacError);
        Ok(())
    }
}
