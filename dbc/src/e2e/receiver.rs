//! The receiving side of the E2E protection: one [`E2eReceiver`] per received
//! message, the same type in every node.
//!
//! Two kinds of result, kept apart:
//!
//! * per frame, a [`FrameVerdict`]: `Ok`, or why the frame was rejected
//!   (`CrcError`, `Malformed`, `Undecodable`, `Repeated`, `WrongSequence`).
//!   Every frame handed to the receiver gets exactly one verdict and is
//!   counted once, so the counts add up to the frames received
//!   ([`E2eCounts::received`]);
//! * per receive cycle (once per tick, after the tick's frames), a
//!   [`CycleStatus`]: `Fresh` (a valid frame arrived), `NoNewFrame` (none, not
//!   yet a timeout) or `TimedOut` (no valid frame for `timeout_cycles` cycles).
//!
//! **Sequence.** The first valid frame sets the counter reference. A counter
//! that advanced by 1..=`max_delta_counter` is `Ok` (the frames skipped are
//! counted as `lost`); the same counter is `Repeated` (the reference stays);
//! a larger jump, or the never-sent value 15, is `WrongSequence`, and the
//! receiver re-synchronises on the new counter (the jump is the error, the
//! frames after it are in sequence again).
//!
//! **After a timeout** the receiver forgets its counter reference: the next
//! frame with a valid CRC is accepted whatever its counter and
//! re-synchronises the sequence. A peer that comes back after a silence (a
//! restarted process, a frozen machine, a cable put back) continues from a
//! counter the receiver cannot predict; judging its first frame against the
//! reference from before the silence would reject it as `WrongSequence` 12
//! times out of 15 for no fault of the frame, and the receiver would
//! re-synchronise on it anyway. The silence itself has already been reported
//! (`TimedOut`) and acted on (the MCU in safe torque off, the VCU in its safe
//! state); what a node demands before it trusts the peer again (the MCU's
//! `resume_valid_cycles`, the VCU's monitors) is the node's policy, not the
//! receiver's. The reference stays forgotten for as long as the cycles keep
//! timing out.
//!
//! A frame whose protection is intact but whose content the codec cannot
//! decode (a value outside its value table) is `Undecodable`: rejected, but it
//! proves the sender alive and in sequence, so it advances the counter
//! reference and keeps the message from timing out.

use crate::e2e::{crc, COUNTER_MODULO};
use crate::signal::{Message, MessageDef};
use crate::CanFrame;

/// What the receiver concluded about one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FrameVerdict {
    /// CRC correct, counter advanced by 1..=max_delta (or the first frame, or
    /// the first after a timeout), and (through [`E2eReceiver::receive`]) decoded.
    Ok,
    /// The CRC does not match the payload.
    CrcError,
    /// Not a data frame, or its length differs from the DBC.
    Malformed,
    /// Protection intact, but the content does not decode (undefined value).
    Undecodable,
    /// CRC correct, same counter as the previous valid frame.
    Repeated,
    /// CRC correct, but the counter jumped by more than max_delta (or is 15).
    WrongSequence,
}

impl FrameVerdict {
    /// The AUTOSAR-style name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ok => "OK",
            Self::CrcError => "CRC_ERROR",
            Self::Malformed => "MALFORMED",
            Self::Undecodable => "UNDECODABLE",
            Self::Repeated => "REPEATED",
            Self::WrongSequence => "WRONG_SEQUENCE",
        }
    }

    /// A repeated or out-of-sequence frame (a replay, a second sender).
    pub fn is_sequence_error(self) -> bool {
        matches!(self, Self::Repeated | Self::WrongSequence)
    }

    /// The frame's protection was intact (its sender is alive): `Ok` or `Undecodable`.
    fn proves_sender_alive(self) -> bool {
        matches!(self, Self::Ok | Self::Undecodable)
    }
}

impl core::fmt::Display for FrameVerdict {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// What one receive cycle amounted to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CycleStatus {
    /// A frame with intact protection arrived in this cycle.
    Fresh,
    /// No such frame in this cycle, but not (yet) for `timeout_cycles` cycles.
    NoNewFrame,
    /// No frame with intact protection for `timeout_cycles` cycles.
    TimedOut,
}

/// Receiver-side settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct E2eConfig {
    /// Largest counter step still accepted as OK (1: no frame may be lost;
    /// 2: one lost frame is tolerated).
    pub max_delta_counter: u8,
    /// Receive cycles without a valid frame before a timeout.
    pub timeout_cycles: u32,
}

impl Default for E2eConfig {
    fn default() -> Self {
        Self { max_delta_counter: 2, timeout_cycles: 3 }
    }
}

/// What a receiver has seen: one count per verdict (they add up to the frames
/// received), the frames lost in between and the cycles that timed out.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct E2eCounts {
    /// Frames accepted.
    pub ok: u64,
    /// Frames rejected for a wrong CRC.
    pub crc_error: u64,
    /// Frames rejected as not a data frame or of the wrong length.
    pub malformed: u64,
    /// Frames with intact protection but undecodable content.
    pub undecodable: u64,
    /// Frames rejected as repeated.
    pub repeated: u64,
    /// Frames rejected as out of sequence.
    pub wrong_sequence: u64,
    /// Frames lost in between accepted ones (counter gaps within max_delta).
    pub lost: u64,
    /// Receive cycles that ended timed out.
    pub timeout_cycles: u64,
}

impl E2eCounts {
    /// Frames rejected for any reason.
    pub fn rejected(&self) -> u64 {
        self.crc_error + self.malformed + self.undecodable + self.repeated + self.wrong_sequence
    }

    /// Frames judged: accepted plus rejected.
    pub fn received(&self) -> u64 {
        self.ok + self.rejected()
    }

    /// Frames rejected as repeated or out of sequence.
    pub fn sequence_errors(&self) -> u64 {
        self.repeated + self.wrong_sequence
    }

    /// Frames rejected for their content: CRC, shape, or undecodable value.
    pub fn content_errors(&self) -> u64 {
        self.crc_error + self.malformed + self.undecodable
    }

    /// Counts one frame.
    pub fn count(&mut self, v: FrameVerdict) {
        let n = match v {
            FrameVerdict::Ok => &mut self.ok,
            FrameVerdict::CrcError => &mut self.crc_error,
            FrameVerdict::Malformed => &mut self.malformed,
            FrameVerdict::Undecodable => &mut self.undecodable,
            FrameVerdict::Repeated => &mut self.repeated,
            FrameVerdict::WrongSequence => &mut self.wrong_sequence,
        };
        *n += 1;
    }

    /// Adds another receiver's counts.
    pub fn add(&mut self, o: &Self) {
        self.ok += o.ok;
        self.crc_error += o.crc_error;
        self.malformed += o.malformed;
        self.undecodable += o.undecodable;
        self.repeated += o.repeated;
        self.wrong_sequence += o.wrong_sequence;
        self.lost += o.lost;
        self.timeout_cycles += o.timeout_cycles;
    }
}

/// The end of one receive cycle: its status and the verdicts of its frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleResult {
    /// Fresh, no new frame, or timed out.
    pub status: CycleStatus,
    /// The frames judged in this cycle (`timeout_cycles` is 1 when it timed out).
    pub frames: E2eCounts,
}

impl CycleResult {
    /// The cycle ended timed out.
    pub fn timed_out(&self) -> bool {
        self.status == CycleStatus::TimedOut
    }
}

/// Receives one E2E-protected message stream (see the module for the policy).
#[derive(Debug, Clone)]
pub struct E2eReceiver {
    def: &'static MessageDef,
    cfg: E2eConfig,
    last_counter: Option<u8>,
    alive_this_cycle: bool,
    cycles_without_valid: u32,
    counts: E2eCounts,
    cycle: E2eCounts,
}

impl E2eReceiver {
    /// A receiver for the message `def` (which must be E2E protected: frames
    /// of a message without E2E signals are all `Malformed`).
    pub fn new(def: &'static MessageDef, cfg: E2eConfig) -> Self {
        Self {
            def,
            cfg,
            last_counter: None,
            alive_this_cycle: false,
            cycles_without_valid: 0,
            counts: E2eCounts::default(),
            cycle: E2eCounts::default(),
        }
    }

    /// The message this receiver guards.
    pub fn def(&self) -> &'static MessageDef {
        self.def
    }

    /// Judges one frame's protection (CRC, shape, sequence) and counts it.
    pub fn check(&mut self, frame: &CanFrame) -> FrameVerdict {
        let v = self.judge(frame);
        self.record(v);
        v
    }

    /// Judges one frame and decodes it as `M` (this receiver's message): the
    /// value when the verdict is `Ok`, the verdict otherwise. Counted once.
    pub fn receive<M: Message>(&mut self, frame: &CanFrame) -> Result<M, FrameVerdict> {
        debug_assert_eq!(M::DEF.id, self.def.id, "receiver of {} fed as {}", self.def.name, M::DEF.name);
        let v = self.judge(frame);
        let out = match v {
            FrameVerdict::Ok => M::decode(frame).map_err(|e| {
                tracing::debug!(error = %e, message = self.def.name, "valid protection, undecodable content");
                FrameVerdict::Undecodable
            }),
            other => Err(other),
        };
        self.record(match &out {
            Ok(_) => FrameVerdict::Ok,
            Err(v) => *v,
        });
        out
    }

    fn record(&mut self, v: FrameVerdict) {
        self.counts.count(v);
        self.cycle.count(v);
        self.alive_this_cycle |= v.proves_sender_alive();
    }

    /// The verdict on the protection; moves the counter reference.
    fn judge(&mut self, frame: &CanFrame) -> FrameVerdict {
        let (crc_sig, ctr_sig) = match (self.def.crc_signal(), self.def.counter_signal()) {
            (Some(c), Some(k)) => (c, k),
            _ => return FrameVerdict::Malformed,
        };
        if !frame.is_data() || frame.id() != self.def.id || frame.len() != usize::from(self.def.dlc) {
            return FrameVerdict::Malformed;
        }
        let data = frame.data();
        let crc_byte = usize::from(crc_sig.start_bit / 8);
        if crc(frame.id().data_id(), data, crc_byte) != data[crc_byte] {
            return FrameVerdict::CrcError;
        }
        let counter = ctr_sig.extract_raw(data) as u8;
        if counter >= COUNTER_MODULO {
            return FrameVerdict::WrongSequence;
        }
        let Some(last) = self.last_counter else {
            self.last_counter = Some(counter);
            return FrameVerdict::Ok;
        };
        let delta = (counter + COUNTER_MODULO - last) % COUNTER_MODULO;
        if delta == 0 {
            FrameVerdict::Repeated
        } else if delta <= self.cfg.max_delta_counter {
            let lost = u64::from(delta - 1);
            self.counts.lost += lost;
            self.cycle.lost += lost;
            self.last_counter = Some(counter);
            FrameVerdict::Ok
        } else {
            // Re-synchronise on the new sequence; the jump itself is the error.
            self.last_counter = Some(counter);
            FrameVerdict::WrongSequence
        }
    }

    /// Ends a receive cycle. `TimedOut` when no frame with intact protection
    /// arrived in the last `timeout_cycles` cycles; the counter reference is
    /// then forgotten (see the module).
    pub fn end_cycle(&mut self) -> CycleResult {
        if self.alive_this_cycle {
            self.cycles_without_valid = 0;
        } else {
            self.cycles_without_valid = self.cycles_without_valid.saturating_add(1);
        }
        let mut frames = core::mem::take(&mut self.cycle);
        let status = if self.cycles_without_valid >= self.cfg.timeout_cycles {
            self.counts.timeout_cycles += 1;
            frames.timeout_cycles = 1;
            self.last_counter = None;
            CycleStatus::TimedOut
        } else if self.alive_this_cycle {
            CycleStatus::Fresh
        } else {
            CycleStatus::NoNewFrame
        };
        self.alive_this_cycle = false;
        CycleResult { status, frames }
    }

    /// Receive cycles since the last frame with intact protection.
    pub fn cycles_without_valid(&self) -> u32 {
        self.cycles_without_valid
    }

    /// What the receiver has counted.
    pub fn counts(&self) -> E2eCounts {
        self.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::e2e::protect_with_counter;
    use crate::e2e::tests::cmd;
    use crate::msg::{defs, VcuBrakeCmd};
    use crate::CanId;

    #[test]
    fn verdicts_and_counts_that_add_up() {
        let mut c =
            E2eReceiver::new(&defs::VCU_MOTOR_CMD, E2eConfig { max_delta_counter: 2, timeout_cycles: 3 });
        assert_eq!(c.check(&cmd(3)), FrameVerdict::Ok); // first frame
        assert_eq!(c.check(&cmd(4)), FrameVerdict::Ok);
        assert_eq!(c.check(&cmd(4)), FrameVerdict::Repeated);
        assert_eq!(c.check(&cmd(6)), FrameVerdict::Ok); // one lost
        assert_eq!(c.counts().lost, 1);
        assert_eq!(c.check(&cmd(10)), FrameVerdict::WrongSequence);
        assert_eq!(c.check(&cmd(11)), FrameVerdict::Ok); // resynchronised
        assert_eq!(c.check(&cmd(14)), FrameVerdict::WrongSequence);
        assert_eq!(c.check(&cmd(0)), FrameVerdict::Ok); // wrap 14 -> 0
        let mut bad = cmd(1);
        bad.data_mut()[2] ^= 0x01;
        assert_eq!(c.check(&bad), FrameVerdict::CrcError);
        let short = CanFrame::new(CanId::Standard(0xA0), &cmd(1).data()[..7]).unwrap_or(cmd(1));
        assert_eq!(c.check(&short), FrameVerdict::Malformed);
        assert_eq!(c.check(&CanFrame::remote(CanId::Standard(0xA0), 8)), FrameVerdict::Malformed);
        let mut fifteen = cmd(0);
        let _ = protect_with_counter(&defs::VCU_MOTOR_CMD, &mut fifteen, 15);
        assert_eq!(c.check(&fifteen), FrameVerdict::WrongSequence);
        let n = c.counts();
        assert_eq!((n.ok, n.repeated, n.wrong_sequence, n.crc_error, n.malformed), (5, 1, 3, 1, 2));
        assert_eq!((n.rejected(), n.received()), (7, 12));
        let cycle = c.end_cycle();
        assert_eq!(cycle.status, CycleStatus::Fresh);
        assert_eq!(cycle.frames, E2eCounts { timeout_cycles: 0, ..n });
        assert_eq!(c.end_cycle().frames, E2eCounts::default());
    }

    #[test]
    fn times_out_after_three_silent_cycles() {
        let mut c = E2eReceiver::new(&defs::VCU_MOTOR_CMD, E2eConfig::default());
        assert_eq!(c.check(&cmd(0)), FrameVerdict::Ok);
        assert_eq!(c.end_cycle().status, CycleStatus::Fresh);
        assert_eq!(c.end_cycle().status, CycleStatus::NoNewFrame);
        assert_eq!(c.end_cycle().status, CycleStatus::NoNewFrame);
        assert_eq!(c.end_cycle().status, CycleStatus::TimedOut);
        assert_eq!(c.check(&cmd(1)), FrameVerdict::Ok);
        assert_eq!(c.end_cycle().status, CycleStatus::Fresh);
        assert_eq!(c.counts().timeout_cycles, 1);
    }

    #[test]
    fn after_a_timeout_the_next_valid_frame_resynchronises() {
        let mut c = E2eReceiver::new(&defs::VCU_MOTOR_CMD, E2eConfig::default());
        assert_eq!(c.check(&cmd(2)), FrameVerdict::Ok);
        // The cycle with the frame, then three silent ones: timed out.
        let ends: Vec<CycleStatus> = (0..4).map(|_| c.end_cycle().status).collect();
        assert_eq!(ends.last(), Some(&CycleStatus::TimedOut));
        // Before the timeout a jump from 2 to 9 would be WRONG_SEQUENCE; after it, 9 is accepted
        // and is the new reference.
        assert_eq!(c.check(&cmd(9)), FrameVerdict::Ok);
        assert_eq!(c.check(&cmd(10)), FrameVerdict::Ok);
        assert_eq!(c.check(&cmd(10)), FrameVerdict::Repeated);
        assert_eq!(c.counts().lost, 0);
        // Without the timeout the same jump is an error.
        let mut d = E2eReceiver::new(&defs::VCU_MOTOR_CMD, E2eConfig::default());
        assert_eq!(d.check(&cmd(2)), FrameVerdict::Ok);
        for _ in 0..3 {
            assert_ne!(d.end_cycle().status, CycleStatus::TimedOut);
        }
        assert_eq!(d.check(&cmd(9)), FrameVerdict::WrongSequence);
    }

    #[test]
    fn bad_frames_do_not_keep_a_message_alive() {
        // A stream of CRC errors is not a valid frame: it still times out.
        let mut c = E2eReceiver::new(&defs::VCU_BRAKE_CMD, E2eConfig::default());
        let mut last = None;
        for _ in 0..3 {
            let f = match (VcuBrakeCmd { hyd_brake_torque_req: 100.0, ..Default::default() }).encode() {
                Ok(f) => f,
                Err(e) => panic!("encode: {e}"),
            };
            assert_eq!(c.check(&f), FrameVerdict::CrcError); // CRC byte left at 0
            last = Some(c.end_cycle());
        }
        assert_eq!(c.cycles_without_valid(), 3);
        assert_eq!(
            last.map(|r| (r.status, r.frames.crc_error, r.frames.timeout_cycles)),
            Some((CycleStatus::TimedOut, 1, 1))
        );
    }

    #[test]
    fn receive_decodes_and_counts_undecodable_content_once() {
        use crate::msg::{val::VcuState, VcuStatus};
        let def = &defs::VCU_STATUS;
        let mut c = E2eReceiver::new(def, E2eConfig::default());
        let frame = |counter: u8, state_raw: Option<u64>| {
            let mut f = match (VcuStatus { vcu_state: VcuState::Drive, ..Default::default() }).encode() {
                Ok(f) => f,
                Err(e) => panic!("encode: {e}"),
            };
            if let (Some(raw), Some(sig)) = (state_raw, def.signal("VcuState")) {
                sig.insert_raw(raw, f.data_mut());
            }
            if let Err(e) = protect_with_counter(def, &mut f, counter) {
                panic!("protect: {e}");
            }
            f
        };
        assert_eq!(c.receive::<VcuStatus>(&frame(0, None)).map(|m| m.vcu_state), Ok(VcuState::Drive));
        // VcuState 7 is outside its value table: intact protection, undefined content.
        assert_eq!(
            c.receive::<VcuStatus>(&frame(1, Some(7))).map(|m| m.vcu_state),
            Err(FrameVerdict::Undecodable)
        );
        let n = c.counts();
        assert_eq!((n.ok, n.undecodable, n.rejected(), n.received()), (1, 1, 1, 2));
        // The sender is alive and the reference moved on to 1.
        assert_eq!(c.end_cycle().status, CycleStatus::Fresh);
        assert_eq!(c.receive::<VcuStatus>(&frame(1, None)).err(), Some(FrameVerdict::Repeated));
        assert!(c.receive::<VcuStatus>(&frame(2, None)).is_ok());
    }
}
