//! Torque arbitration: from the throttle pedal to the drive torque request.
//!
//! T_dem = throttle · T_drv(n), with T_drv(n) the MCU's reported
//! `MotorTorqueMaxDrive`, tapered near the vehicle speed limit and rate
//! limited. The brake pedal beats the throttle: with both pressed there is
//! no drive torque.

/// Factor on drive torque near the speed limit: 1 up to `limit - band`,
/// falling linearly to 0 at `limit`, 0 above. A taper, not a switch, so the
/// vehicle settles inside the band where road load meets the tapered torque.
pub fn speed_limit_factor(speed_kmh: f64, limit_kmh: f64, band_kmh: f64) -> f64 {
    if !speed_kmh.is_finite() {
        return 0.0;
    }
    if band_kmh <= 0.0 {
        return if speed_kmh < limit_kmh { 1.0 } else { 0.0 };
    }
    ((limit_kmh - speed_kmh) / band_kmh).clamp(0.0, 1.0)
}

/// Drive torque demand at the motor, Nm (>= 0).
pub fn drive_demand_nm(throttle: f64, brake: f64, max_drive_nm: f64, speed_factor: f64) -> f64 {
    if brake > 0.0 || !(throttle.is_finite() && max_drive_nm.is_finite()) {
        return 0.0;
    }
    throttle.clamp(0.0, 1.0) * max_drive_nm.max(0.0) * speed_factor.clamp(0.0, 1.0)
}

/// Limits how fast the torque request magnitude rises.
///
/// Rises in magnitude are limited to `max_rise_nm` per step; falls toward
/// zero are immediate (the request never exceeds what is asked for now); a
/// change of sign drops the old torque at once and ramps the new one from 0.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TorqueRateLimiter {
    last_nm: f64,
}

impl TorqueRateLimiter {
    /// A limiter at 0 Nm.
    pub fn new() -> Self {
        Self::default()
    }

    /// The next request toward `target_nm`.
    pub fn apply(&mut self, target_nm: f64, max_rise_nm: f64) -> f64 {
        let target = if target_nm.is_finite() { target_nm } else { 0.0 };
        let rise = if max_rise_nm.is_finite() { max_rise_nm.max(0.0) } else { 0.0 };
        let from = if target * self.last_nm > 0.0 { self.last_nm } else { 0.0 };
        let next = if target.abs() <= from.abs() {
            target
        } else {
            target.signum() * (from.abs() + rise).min(target.abs())
        };
        self.last_nm = next;
        next
    }

    /// Sets the request to 0 (safe state, standby).
    pub fn reset(&mut self) {
        self.last_nm = 0.0;
    }

    /// The last request, Nm.
    pub fn last_nm(&self) -> f64 {
        self.last_nm
    }
}
