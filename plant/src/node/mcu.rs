//! The MCU's command policy: safe torque off, resume, capability clamp.
//!
//! **Safe torque off.** When `VCU_MotorCmd` has had no valid frame for the
//! receiver's timeout (3 cycles), or a frame arrives repeated or out of
//! sequence (a replay or a second sender), or no frame has passed SecOC
//! verification for the timeout's cycles (forged, replayed or
//! unauthenticated commands: the same reaction as a timeout), the MCU goes to
//! `SAFE_TORQUE_OFF` in that same tick: zero torque. A frame that fails
//! SecOC is never applied. It resumes only after `resume_valid_cycles`
//! (default 2) consecutive cycles each with an authenticated command and no
//! sequence or SecOC error, then follows the latest valid command.
//! Before the first valid command the MCU is in `STANDBY` (zero torque) and
//! silence there is not a fault. A commanded `MotorMode` of `STANDBY` or
//! `SAFE_OFF` also gives zero torque (reported as `STANDBY`: only the MCU's
//! own reaction is reported as `SAFE_TORQUE_OFF`); `DRIVE` and `REGEN` pass
//! the requested torque, whatever its sign.
//!
//! **Capability.** A request beyond the motor's capability at the present
//! speed and battery limits is clamped to it, never applied; it is counted
//! when it exceeds the capability by more than one LSB of
//! `MotorTorqueMaxDrive` (2 Nm), since the VCU sees the capability a tick
//! late.

use evsil_dbc::msg::{self, val};
use evsil_dbc::node::Reactions;
use std::time::Duration;

/// What one receive cycle brought of `VCU_MotorCmd`.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct MotorCycle {
    /// The latest valid command of the cycle.
    pub cmd: Option<msg::VcuMotorCmd>,
    /// A repeated or out-of-sequence frame arrived in the cycle.
    pub sequence_error: bool,
    /// The receiver timed out at the end of the cycle.
    pub timed_out: bool,
    /// A frame with intact E2E failed SecOC verification in the cycle.
    pub auth_failed: bool,
    /// No authenticated command for the timeout's cycles (SecOC failures or
    /// silence): the same reaction as a timeout.
    pub auth_timed_out: bool,
}

/// The motor's torque capability and the tolerance of the clamp count.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Capability {
    /// Largest drive torque, Nm (>= 0).
    pub drive_nm: f64,
    /// Largest regenerative torque, Nm (>= 0, applied as negative).
    pub regen_nm: f64,
    /// Excess over the capability not yet counted as clamped, Nm.
    pub tolerance_nm: f64,
}

/// Why the MCU went to safe torque off.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cause {
    Sequence,
    Timeout,
    Authentication,
}

impl Cause {
    fn name(self) -> &'static str {
        match self {
            Self::Sequence => "sequence error",
            Self::Timeout => "timeout",
            Self::Authentication => "SecOC verification failures",
        }
    }
}

/// The MCU's state machine.
#[derive(Debug, Clone)]
pub(crate) struct Mcu {
    state: val::McuState,
    valid_streak: u32,
    last_cmd: Option<msg::VcuMotorCmd>,
    resume_valid_cycles: u32,
}

impl Mcu {
    pub(crate) fn new(resume_valid_cycles: u32) -> Self {
        Self { state: val::McuState::Standby, valid_streak: 0, last_cmd: None, resume_valid_cycles }
    }

    /// The state machine's state.
    pub(crate) fn state(&self) -> val::McuState {
        self.state
    }

    fn enter_safe_torque_off(&mut self, cause: Cause, now: Duration, r: &mut Reactions) {
        if self.state != val::McuState::SafeTorqueOff {
            self.state = val::McuState::SafeTorqueOff;
            r.safe_state_entries += 1;
            match cause {
                Cause::Sequence => r.safe_entries_sequence += 1,
                Cause::Timeout => r.safe_entries_timeout += 1,
                Cause::Authentication => r.safe_entries_auth += 1,
            }
            tracing::warn!(
                time_s = now.as_secs_f64(),
                cause = cause.name(),
                "MCU: VCU_MotorCmd lost, safe torque off"
            );
        }
        self.valid_streak = 0;
    }

    /// The MCU's reaction to this cycle's motor commands; the torque to apply.
    pub(crate) fn step(&mut self, c: &MotorCycle, cap: Capability, now: Duration, r: &mut Reactions) -> f64 {
        let valid = c.cmd.is_some() && !c.sequence_error && !c.auth_failed;
        self.valid_streak = if valid { self.valid_streak.saturating_add(1) } else { 0 };
        if let Some(m) = c.cmd {
            self.last_cmd = Some(m);
        }
        match self.state {
            val::McuState::Standby | val::McuState::Run if self.last_cmd.is_none() => {}
            val::McuState::Standby | val::McuState::Run | val::McuState::Fault => {
                if c.sequence_error {
                    self.enter_safe_torque_off(Cause::Sequence, now, r);
                } else if c.timed_out {
                    self.enter_safe_torque_off(Cause::Timeout, now, r);
                } else if c.auth_timed_out {
                    self.enter_safe_torque_off(Cause::Authentication, now, r);
                } else {
                    self.state = val::McuState::Run;
                }
            }
            val::McuState::SafeTorqueOff => {
                if self.valid_streak >= self.resume_valid_cycles.max(1) {
                    self.state = val::McuState::Run;
                    tracing::info!(time_s = now.as_secs_f64(), "MCU: valid commands again, resuming");
                }
            }
        }
        let running = self.state == val::McuState::Run;
        let req = match self.last_cmd {
            Some(m) if running && matches!(m.motor_mode, val::MotorMode::Drive | val::MotorMode::Regen) => {
                m.motor_torque_req
            }
            _ => 0.0,
        };
        let req = if req.is_finite() { req } else { 0.0 };
        let tol = cap.tolerance_nm;
        if running && c.cmd.is_some() && (req > cap.drive_nm + tol || req < -(cap.regen_nm + tol)) {
            r.cmd_clamped += 1;
        }
        req.clamp(-cap.regen_nm, cap.drive_nm)
    }

    /// The state `MCU_State` reports: `RUN` only while a driving or
    /// regenerating command is followed, `STANDBY` for the other modes.
    pub(crate) fn reported_state(&self) -> val::McuState {
        match (self.state, self.last_cmd) {
            (val::McuState::Run, Some(c))
                if matches!(c.motor_mode, val::MotorMode::Drive | val::MotorMode::Regen) =>
            {
                val::McuState::Run
            }
            (val::McuState::Run, _) => val::McuState::Standby,
            (s, _) => s,
        }
    }
}
