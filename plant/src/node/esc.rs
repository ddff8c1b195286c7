//! The ESC's brake-command policy.
//!
//! **Brake timeout.** When `VCU_BrakeCmd` times out, the ESC holds the last
//! valid request while the vehicle is at standstill (so a parked or
//! hill-held vehicle does not roll away) and releases it to zero while the
//! vehicle moves (a stale request must not keep braking a moving car). Once
//! released it stays released until valid requests return; valid requests
//! apply at once.

use evsil_dbc::node::Reactions;
use std::time::Duration;

/// The ESC's brake request state.
#[derive(Debug, Clone)]
pub(crate) struct Esc {
    request_nm: f64,
    timed_out: bool,
    standstill_mps: f64,
}

impl Esc {
    pub(crate) fn new(standstill_mps: f64) -> Self {
        Self { request_nm: 0.0, timed_out: false, standstill_mps }
    }

    /// True while `VCU_BrakeCmd` is timed out.
    pub(crate) fn timed_out(&self) -> bool {
        self.timed_out
    }

    /// The reaction to this cycle's brake commands: `request_nm` is the latest
    /// valid request of the cycle (already within its DBC range), `timed_out`
    /// the receiver's verdict on the cycle, `speed_mps` the vehicle's speed.
    /// Returns the request to apply, Nm.
    pub(crate) fn step(
        &mut self,
        request_nm: Option<f64>,
        timed_out: bool,
        speed_mps: f64,
        now: Duration,
        r: &mut Reactions,
    ) -> f64 {
        if let Some(req) = request_nm {
            self.request_nm = req;
            self.timed_out = false;
        } else if timed_out {
            self.timed_out = true;
            let standstill = speed_mps.abs() < self.standstill_mps;
            if !standstill && self.request_nm != 0.0 {
                self.request_nm = 0.0;
                r.brake_timeout_releases += 1;
                tracing::warn!(
                    time_s = now.as_secs_f64(),
                    "ESC: VCU_BrakeCmd lost while moving, brake released"
                );
            }
        }
        self.request_nm
    }
}
