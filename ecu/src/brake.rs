//! Brake split: the driver's brake demand shared between regeneration and
//! the hydraulic brake, all at the wheels (ERRATA 6 and 7).
//!
//! T_brake = brake · T_b,max; T_regen = min(T_brake, capability);
//! T_hyd = T_brake - T_regen. The capability is the smallest of the MCU's
//! `MotorTorqueMaxRegen` and the BMS's `ChargePowerLimit` (P·9550/n), both
//! referred to the wheels through the reducer in the regenerating direction
//! (T_wheel = T_motor·i/eta), times a fade-out at low speed.

use crate::config::VcuConfig;

/// What limits regeneration at this instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RegenLimits {
    /// The MCU's regenerative torque magnitude available, Nm at the motor.
    pub motor_max_regen_nm: f64,
    /// The BMS's charge power limit, kW.
    pub charge_power_limit_kw: f64,
    /// Motor speed, rpm (sign ignored).
    pub motor_speed_rpm: f64,
    /// Vehicle speed, km/h.
    pub vehicle_speed_kmh: f64,
}

/// Brake torques at the wheels, Nm, all >= 0.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BrakeSplit {
    /// The driver's brake demand.
    pub total_nm: f64,
    /// Share of the motor (regeneration).
    pub regen_nm: f64,
    /// Share of the hydraulic brake.
    pub hydraulic_nm: f64,
}

/// Factor on regeneration: 0 below `start_kmh`, 1 above `end_kmh`, linear in
/// between (regeneration fades out as the vehicle stops, where the motor can
/// neither hold it nor recover energy).
pub fn regen_fade(speed_kmh: f64, start_kmh: f64, end_kmh: f64) -> f64 {
    let v = speed_kmh.abs();
    if !v.is_finite() || v <= start_kmh {
        0.0
    } else if v >= end_kmh || end_kmh <= start_kmh {
        1.0
    } else {
        (v - start_kmh) / (end_kmh - start_kmh)
    }
}

/// Motor torque magnitude a charge power allows, Nm: T = P·9550/n
/// (P in kW, n in rpm; below 1 rpm n is taken as 1 rpm).
pub fn power_limited_torque_nm(power_kw: f64, speed_rpm: f64) -> f64 {
    if !(power_kw.is_finite() && speed_rpm.is_finite()) {
        return 0.0;
    }
    power_kw.max(0.0) * 9550.0 / speed_rpm.abs().max(1.0)
}

/// Regeneration capability at the wheels, Nm (>= 0).
pub fn regen_capability_nm(limits: &RegenLimits, cal: &VcuConfig) -> f64 {
    if !cal.regen_enabled {
        return 0.0;
    }
    let motor = limits
        .motor_max_regen_nm
        .max(0.0)
        .min(power_limited_torque_nm(limits.charge_power_limit_kw, limits.motor_speed_rpm));
    let fade = regen_fade(limits.vehicle_speed_kmh, cal.regen_fade_start_kmh, cal.regen_fade_end_kmh);
    let wheel = cal.regen_motor_to_wheel(motor) * fade;
    if wheel.is_finite() {
        wheel.max(0.0)
    } else {
        0.0
    }
}

/// Brake demand at the wheels for a brake pedal fraction, Nm.
pub fn brake_demand_nm(brake: f64, cal: &VcuConfig) -> f64 {
    let b = if brake.is_finite() { brake.clamp(0.0, 1.0) } else { 0.0 };
    b * cal.max_brake_torque_nm()
}

/// Splits `total_nm` given a regeneration capability (both at the wheels).
pub fn split(total_nm: f64, capability_nm: f64) -> BrakeSplit {
    let total = if total_nm.is_finite() { total_nm.max(0.0) } else { 0.0 };
    let cap = if capability_nm.is_finite() { capability_nm.max(0.0) } else { 0.0 };
    let regen = total.min(cap);
    BrakeSplit { total_nm: total, regen_nm: regen, hydraulic_nm: (total - regen).max(0.0) }
}
