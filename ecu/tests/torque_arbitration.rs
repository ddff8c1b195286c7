//! Torque arbitration: speed-limit taper, rate limit, brake beats throttle,
//! and the closed-loop figures they must allow (0-50 km/h, top speed).

mod common;

use common::ToyVehicle;
use evsil_ecu::cycle::DriveCycle;
use evsil_ecu::torque::{self, TorqueRateLimiter};
use evsil_ecu::{DriverConfig, Vcu, VcuConfig, VcuState};
use std::time::Duration;

const DT: Duration = Duration::from_millis(10);

#[test]
fn speed_limit_tapers_over_the_band() {
    let f = |v| torque::speed_limit_factor(v, 180.0, 2.0);
    assert_eq!((f(0.0), f(178.0), f(179.0), f(179.5), f(180.0), f(200.0)), (1.0, 1.0, 0.5, 0.25, 0.0, 0.0));
    assert_eq!(f(f64::NAN), 0.0);
}

#[test]
fn demand_is_throttle_times_available_torque_and_brake_wins() {
    assert_eq!(torque::drive_demand_nm(0.5, 0.0, 295.0, 1.0), 147.5);
    assert_eq!(torque::drive_demand_nm(1.0, 0.0, 94.0, 0.5), 47.0);
    assert_eq!(torque::drive_demand_nm(1.0, 0.01, 295.0, 1.0), 0.0, "both pedals: no drive torque");
    assert_eq!(torque::drive_demand_nm(2.0, 0.0, 295.0, 1.0), 295.0);
    assert_eq!(torque::drive_demand_nm(f64::NAN, 0.0, 295.0, 1.0), 0.0);
}

#[test]
fn rate_limiter_limits_rises_only() {
    let mut l = TorqueRateLimiter::new();
    assert_eq!(l.apply(295.0, 30.0), 30.0);
    assert_eq!(l.apply(295.0, 30.0), 60.0);
    assert_eq!(l.apply(40.0, 30.0), 40.0, "falls are immediate");
    assert_eq!(l.apply(-100.0, 30.0), -30.0, "a sign change drops the old torque and ramps from 0");
    assert_eq!(l.apply(-100.0, 30.0), -60.0);
    assert_eq!(l.apply(10.0, 30.0), 10.0);
    assert_eq!(l.apply(f64::NAN, 30.0), 0.0);
}

/// In DRIVE, T_req = throttle x MotorTorqueMaxDrive once the rate limit has passed.
#[test]
fn vcu_requests_throttle_times_max_drive() -> Result<(), Box<dyn std::error::Error>> {
    let cycle = DriveCycle::step(50.0, 10.0)?;
    let mut vcu = Vcu::new(cycle, &DriverConfig::default(), &VcuConfig::default())?;
    let mut inp = common::healthy(49.9);
    if let Some(m) = inp.mcu.as_mut() {
        m.max_drive_nm = 200.0;
    }
    let mut out = vcu.step(Duration::ZERO, DT, &inp);
    for k in 1..20u32 {
        out = vcu.step(DT * k, DT, &inp);
    }
    assert_eq!(out.state, VcuState::Drive);
    // e = 0.1 km/h, Kp = 5: throttle 0.5 -> 100 Nm.
    assert!((out.pedals.throttle - 0.5).abs() < 1e-9);
    assert!((out.motor_torque_req_nm - 100.0).abs() < 1e-9, "{}", out.motor_torque_req_nm);
    Ok(())
}

/// Drives the toy vehicle after `cycle` for `seconds`; returns the trace of
/// (time s, speed km/h, torque request Nm).
/// (time s, speed km/h, motor torque request Nm) per tick.
type Trace = Vec<(f64, f64, f64)>;

fn drive(cycle: DriveCycle, seconds: f64) -> Result<Trace, Box<dyn std::error::Error>> {
    let mut vcu = Vcu::new(cycle, &DriverConfig::default(), &VcuConfig::default())?;
    let mut car = ToyVehicle::default();
    let mut trace = Vec::new();
    let n = (seconds / DT.as_secs_f64()).round() as u32;
    for k in 0..n {
        // The VCU sees the plant as it was at the end of the previous tick.
        let out = vcu.step(DT * k, DT, &car.inputs());
        car.step(&out, DT.as_secs_f64());
        trace.push((f64::from(k + 1) * DT.as_secs_f64(), car.speed_kmh(), out.motor_torque_req_nm));
    }
    Ok(trace)
}

#[test]
fn full_throttle_0_to_50_kmh_takes_3_1_s() -> Result<(), Box<dyn std::error::Error>> {
    // Full throttle: a target far above 50 km/h. Instant 295 Nm gives 3.09 s
    // (ERRATA 8); start-up (INIT, READY) and the rate limit may cost a little.
    let trace = drive(DriveCycle::step(250.0, 10.0)?, 10.0)?;
    let t50 = trace.iter().find(|(_, v, _)| *v >= 50.0).map(|(t, _, _)| *t).ok_or("never reached 50 km/h")?;
    eprintln!("0-50 km/h at full throttle: {t50:.2} s");
    assert!((t50 - 3.1).abs() <= 0.2, "0-50 km/h in {t50} s");
    Ok(())
}

#[test]
fn step_to_50_kmh_holds_it_on_about_4_percent_throttle() -> Result<(), Box<dyn std::error::Error>> {
    let trace = drive(DriveCycle::step(50.0, 10.0)?, 10.0)?;
    // Kp = 5: the throttle leaves saturation 0.2 km/h below the target.
    let t = trace.iter().find(|(_, v, _)| *v >= 49.8).map(|(t, _, _)| *t).ok_or("never reached 49.8 km/h")?;
    assert!((t - 3.1).abs() <= 0.2, "0-49.8 km/h in {t} s");
    let (_, v_end, t_end) = trace.last().copied().ok_or("empty")?;
    assert!((v_end - 50.0).abs() < 0.05, "{v_end}");
    // Road load at 50 km/h: 264.9 N + 89.7 N = 354.6 N -> 10.46 Nm at the motor, 3.5 % of 295 Nm.
    assert!((t_end - 10.46).abs() < 0.1, "{t_end} Nm");
    Ok(())
}

#[test]
fn vehicle_settles_at_the_speed_limit() -> Result<(), Box<dyn std::error::Error>> {
    // Target 250 km/h for 100 s; road load at 180 km/h needs about 42 Nm at
    // the motor of 94 Nm available: the taper settles inside its band.
    let trace = drive(DriveCycle::step(250.0, 100.0)?, 100.0)?;
    let vmax = trace.iter().map(|(_, v, _)| *v).fold(0.0, f64::max);
    let settled = trace.last().map_or(0.0, |(_, v, _)| *v);
    eprintln!("top speed: max {vmax:.2} km/h, {settled:.2} km/h at 100 s");
    assert!(vmax <= 182.0, "overshoot to {vmax} km/h");
    for (t, v, _) in trace.iter().filter(|(t, _, _)| *t >= 80.0) {
        assert!((v - 180.0).abs() <= 2.0, "{v} km/h at {t} s");
    }
    Ok(())
}
