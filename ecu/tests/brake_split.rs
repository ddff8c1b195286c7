//! The regenerative / hydraulic brake split: worked values and invariants.

mod common;

use evsil_ecu::brake::{self, RegenLimits};
use evsil_ecu::{Vcu, VcuConfig, VcuState};
use proptest::prelude::*;
use std::time::Duration;

#[test]
fn fade_out_at_low_speed() {
    let cal = VcuConfig::default();
    let f = |v| brake::regen_fade(v, cal.regen_fade_start_kmh, cal.regen_fade_end_kmh);
    assert_eq!((f(0.0), f(4.9), f(5.0), f(10.0), f(15.0), f(120.0)), (0.0, 0.0, 0.0, 0.5, 1.0, 1.0));
}

#[test]
fn capability_is_the_smallest_limit_referred_to_the_wheels() {
    let cal = VcuConfig::default();
    // 100 km/h: n = 100/3.6/0.34 rad/s at the wheel x 11.886 = 971.0 rad/s = 9273.1 rpm.
    let rpm = common::motor_rpm(100.0);
    assert!((rpm - 9273.1).abs() < 0.1, "{rpm}");
    let lim = |mcu: f64, kw: f64| {
        brake::regen_capability_nm(
            &RegenLimits {
                motor_max_regen_nm: mcu,
                charge_power_limit_kw: kw,
                motor_speed_rpm: rpm,
                vehicle_speed_kmh: 100.0,
            },
            &cal,
        )
    };
    // MCU-limited: 150 Nm at the motor = 150 x 11.886 / 0.97 = 1838.0 Nm at the wheels (ERRATA 7).
    assert!((lim(150.0, 255.0) - 150.0 * 11.886 / 0.97).abs() < 1e-9);
    // Power-limited: 20 kW at 9273.1 rpm = 20.597 Nm -> 252.39 Nm at the wheels.
    let t = 20.0 * 9550.0 / rpm;
    assert!((lim(150.0, 20.0) - t * 11.886 / 0.97).abs() < 1e-9);
    assert!((lim(150.0, 20.0) - 252.39).abs() < 0.01, "{}", lim(150.0, 20.0));
    assert_eq!(lim(150.0, 0.0), 0.0);
    // Regen switched off by calibration.
    let off = VcuConfig { regen_enabled: false, ..VcuConfig::default() };
    let r = RegenLimits {
        motor_max_regen_nm: 300.0,
        charge_power_limit_kw: 100.0,
        motor_speed_rpm: rpm,
        vehicle_speed_kmh: 100.0,
    };
    assert_eq!(brake::regen_capability_nm(&r, &off), 0.0);
}

#[test]
fn full_pedal_brake_torque_is_m_a_r() {
    let cal = VcuConfig::default();
    // 1800 kg x 5 m/s^2 x 0.34 m = 3060 Nm at the wheels.
    assert!((brake::brake_demand_nm(1.0, &cal) - 3060.0).abs() < 1e-9);
    assert!((brake::brake_demand_nm(0.25, &cal) - 765.0).abs() < 1e-9);
    assert_eq!(brake::brake_demand_nm(-1.0, &cal), 0.0);
    assert_eq!(brake::brake_demand_nm(2.0, &cal), 3060.0);
}

fn limits() -> impl Strategy<Value = (f64, f64, f64, f64)> {
    (0.0..=1.0f64, 0.0..200.0f64, 0.0..=510.0f64, 0.0..=255.0f64)
}

proptest! {
    #[test]
    fn split_invariants_hold((pedal, v, mcu_regen, charge_kw) in limits()) {
        let cal = VcuConfig::default();
        let rpm = common::motor_rpm(v);
        let total = brake::brake_demand_nm(pedal, &cal);
        let r = RegenLimits { motor_max_regen_nm: mcu_regen, charge_power_limit_kw: charge_kw, motor_speed_rpm: rpm, vehicle_speed_kmh: v };
        let cap = brake::regen_capability_nm(&r, &cal);
        let s = brake::split(total, cap);
        let eps = 1e-9 * (1.0 + total);
        prop_assert!(s.regen_nm >= 0.0 && s.hydraulic_nm >= 0.0);
        prop_assert!((s.regen_nm + s.hydraulic_nm - total).abs() <= eps);
        prop_assert!(s.regen_nm <= total + eps);
        prop_assert!(s.regen_nm <= mcu_regen * cal.reducer_ratio / cal.reducer_efficiency + eps);
        prop_assert!(s.regen_nm <= brake::power_limited_torque_nm(charge_kw, rpm) * cal.reducer_ratio / cal.reducer_efficiency + eps);
        if v <= cal.regen_fade_start_kmh {
            prop_assert_eq!(s.regen_nm, 0.0);
        }
        // Regeneration is used before the hydraulic brake.
        if s.hydraulic_nm > eps {
            prop_assert!((s.regen_nm - cap).abs() <= eps);
        }
    }

    /// The same invariants on the VCU's outputs, whatever it did the tick
    /// before (the rate limiter holds regeneration back; the hydraulic
    /// brake must cover the rest).
    #[test]
    fn vcu_outputs_keep_the_split(steps in prop::collection::vec((0.0..150.0f64, 0.0..150.0f64, 0.0..=510.0f64, 0.0..=255.0f64), 1..40)) {
        let cal = VcuConfig::default();
        let cycle = evsil_ecu::cycle::nedc::nedc();
        let mut vcu = Vcu::new(cycle, &evsil_ecu::DriverConfig::default(), &cal).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let dt = Duration::from_millis(10);
        for k in 0..3u32 {
            vcu.step(dt * k, dt, &common::healthy(0.0));
        }
        prop_assert_eq!(vcu.state(), VcuState::Drive);
        for (k, (v, target_offset, mcu_regen, charge_kw)) in steps.into_iter().enumerate() {
            let mut inp = common::healthy(v);
            if let Some(m) = inp.mcu.as_mut() { m.max_regen_nm = mcu_regen; }
            if let Some(b) = inp.bms.as_mut() { b.charge_limit_kw = charge_kw; }
            // Jump around the cycle so that the driver both drives and brakes.
            let now = Duration::from_secs_f64((target_offset * 7.0) % 1180.0);
            let out = vcu.step(now, dt, &inp);
            let s = out.brake;
            let eps = 1e-9 * (1.0 + s.total_nm);
            prop_assert!(s.regen_nm >= 0.0 && s.hydraulic_nm >= 0.0, "step {}", k);
            prop_assert!((s.regen_nm + s.hydraulic_nm - s.total_nm).abs() <= eps);
            prop_assert!((out.hyd_brake_req_nm - s.hydraulic_nm).abs() <= eps);
            prop_assert!(s.regen_nm <= mcu_regen * cal.reducer_ratio / cal.reducer_efficiency + eps);
            prop_assert!(s.regen_nm <= brake::power_limited_torque_nm(charge_kw, common::motor_rpm(v)) * cal.reducer_ratio / cal.reducer_efficiency + eps);
            // The motor request is the regen share referred to the motor.
            if out.motor_torque_req_nm < 0.0 {
                prop_assert!((-out.motor_torque_req_nm * cal.reducer_ratio / cal.reducer_efficiency - s.regen_nm).abs() <= 1e-6);
                prop_assert!(out.pedals.throttle == 0.0);
            }
            if out.pedals.brake > 0.0 {
                prop_assert!(out.motor_torque_req_nm <= 0.0, "brake beats throttle");
            }
        }
    }
}
