//! Shared helpers of the integration tests: plant values and a small
//! longitudinal vehicle model (the seed's parameters, ERRATA 1, 7 and 8).
#![allow(dead_code)]

use evsil_dbc::msg::val::{BmsState, McuState};
use evsil_ecu::{BmsValues, EscValues, McuValues, VcuInputs, VcuOutputs};

/// Vehicle mass, kg (CVW).
pub const MASS: f64 = 1800.0;
/// Rotating-mass factor (MTC).
pub const DELTA: f64 = 1.2;
/// Wheel radius, m.
pub const R: f64 = 0.34;
/// Reducer ratio and efficiency.
pub const I: f64 = 11.886;
pub const ETA: f64 = 0.97;
/// Road load: rolling resistance, drag coefficient, frontal area.
pub const F_ROLL: f64 = 0.015;
pub const CD: f64 = 0.34;
pub const AREA: f64 = 2.233;
/// The default motor: 295 Nm up to base speed, then 165 kW, to 20000 rpm.
pub const T_MAX: f64 = 295.0;
pub const P_MAX_W: f64 = 165_000.0;

/// Motor speed for a vehicle speed, rpm.
pub fn motor_rpm(v_kmh: f64) -> f64 {
    v_kmh / 3.6 / R * I * 60.0 / (2.0 * std::f64::consts::PI)
}

/// The motor's torque capability at a speed, Nm.
pub fn motor_max_torque(rpm: f64) -> f64 {
    let w = rpm.abs() * 2.0 * std::f64::consts::PI / 60.0;
    if rpm.abs() >= 20000.0 {
        0.0
    } else if w * T_MAX <= P_MAX_W {
        T_MAX
    } else {
        P_MAX_W / w
    }
}

pub fn mcu(v_kmh: f64) -> McuValues {
    let rpm = motor_rpm(v_kmh);
    let max = motor_max_torque(rpm);
    McuValues {
        state: McuState::Run,
        speed_rpm: rpm,
        torque_nm: 0.0,
        max_drive_nm: max,
        max_regen_nm: max,
        power_elec_kw: 0.0,
    }
}

pub fn bms() -> BmsValues {
    BmsValues {
        state: BmsState::Normal,
        voltage_v: 780.0,
        current_a: 0.0,
        soc_pct: 90.0,
        discharge_limit_kw: 200.0,
        charge_limit_kw: 100.0,
    }
}

pub fn esc(v_kmh: f64) -> EscValues {
    EscValues { vehicle_speed_kmh: v_kmh, hyd_brake_torque_nm: 0.0 }
}

/// Healthy inputs for a vehicle at `v_kmh`.
pub fn healthy(v_kmh: f64) -> VcuInputs {
    VcuInputs::healthy(mcu(v_kmh), bms(), esc(v_kmh))
}

/// A point mass on a flat road: delta·m·dv/dt = F_t - F_roll - F_aero - F_brake.
#[derive(Debug, Clone, Copy, Default)]
pub struct ToyVehicle {
    /// Speed, m/s.
    pub v: f64,
    /// Distance, m.
    pub x: f64,
}

impl ToyVehicle {
    pub fn speed_kmh(&self) -> f64 {
        self.v * 3.6
    }

    pub fn inputs(&self) -> VcuInputs {
        healthy(self.speed_kmh())
    }

    /// Applies the VCU's requests for `dt` seconds.
    pub fn step(&mut self, out: &VcuOutputs, dt: f64) {
        let max = motor_max_torque(motor_rpm(self.speed_kmh()));
        let t_m = out.motor_torque_req_nm.clamp(-max, max);
        // ERRATA 7: losses reduce the wheel torque when driving and when regenerating.
        let t_wheel = if t_m >= 0.0 { t_m * I * ETA } else { t_m * I / ETA };
        let f_road = MASS * 9.81 * F_ROLL + CD * AREA * self.speed_kmh().powi(2) / 21.15;
        let f_brake = out.hyd_brake_req_nm.max(0.0) / R;
        let f = t_wheel / R - f_road - f_brake;
        let v_next = self.v + f / (DELTA * MASS) * dt;
        // Resistances and brakes stop the car; they do not reverse it.
        let v_next = if self.v >= 0.0 && v_next < 0.0 { 0.0 } else { v_next };
        self.x += 0.5 * (self.v + v_next) * dt;
        self.v = v_next;
    }
}

/// The folder of the standard cycle tables bundled with the crate
/// (`ecu/cycles/`: CLTC-P, WLTC class 3b), the files behind the built-in
/// `cltc` and `wltc`.
#[allow(dead_code)]
pub fn bundled_cycles() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("cycles")
}
