//! The vehicle as one pure state machine: `Plant::step(now, dt, inputs)`.
//!
//! State, integrated together by classic RK4 with fixed sub-steps of at most
//! `SubStep`: the dynamic state (position, speed, SOC and the hydraulic brake
//! torque, a first-order lag: the four quantities the right-hand side reads)
//! and twelve integrals that nothing reads back (the odometer, the energy
//! integrals and the charge drawn). The integrals ride along with the same
//! RK4 weights, so they are exactly what a 16-element RK4 state gives (bit
//! for bit), but the stage states are formed for the four dynamic elements
//! only. No I/O, no clock: time comes in through `now`.
//!
//! Equation of motion (ERRATA 1): `delta m dv/dt = F_t - F_i - F_w - s (F_f + F_b)`
//! where `s = sign(v)`: rolling resistance and the brake act against the
//! motion and never reverse it. At standstill they hold the vehicle like
//! static friction up to their magnitude: it moves off only when the other
//! forces exceed them, and backwards only when the road allows rollback.
//! A sub-step in which the speed would change sign is cut at the stop
//! (found by bisection on the step length), so standstill is exact (v = 0,
//! no jitter) and the right-hand side stays smooth inside every RK4 step.

use crate::battery::{Battery, BatteryPoint};
use crate::drivetrain::{Reducer, Wheel};
use crate::motor::{Motor, MotorPoint};
use crate::params::{ParamError, PlantParams, Problem};
use crate::road::Road;
use crate::vehicle::{Body, GradeForces, RoadLoads, KMH_PER_MPS};
use nalgebra::SVector;
use std::cell::Cell;
use std::time::Duration;

/// Joules per watt-hour.
const J_PER_WH: f64 = 3600.0;

// Indices into the dynamic state vector (what the right-hand side reads).
const POS: usize = 0;
const SPEED: usize = 1;
const SOC: usize = 2;
const BRAKE: usize = 3;
const N: usize = 4;

// Indices into the integrals (rates of the right-hand side, never read by it).
const ODO: usize = 0;
const E_OUT: usize = 1;
const E_IN: usize = 2;
const E_OCV: usize = 3;
const E_RES: usize = 4;
const E_WHEEL: usize = 5;
const E_RED: usize = 6;
const E_MOT: usize = 7;
const E_BRAKE: usize = 8;
const E_ROAD: usize = 9;
const E_GRADE: usize = 10;
const CHARGE: usize = 11;
const NI: usize = 12;

type State = SVector<f64, N>;
/// The integrals (m, J, C: SI units; converted in [`Plant::outputs`]).
type Integrals = [f64; NI];

/// The dynamic state and the integrals at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Point {
    y: State,
    acc: Integrals,
}

/// What the plant is told, held constant over a step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantInputs {
    /// Motor torque command at the shaft (Nm; positive drives, negative regenerates).
    pub motor_torque_cmd_nm: f64,
    /// Hydraulic brake torque request, summed over the wheels (Nm, >= 0).
    pub brake_torque_req_nm: f64,
}

/// Energy integrals since the start (Wh, except `charge_ah`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EnergyCounters {
    /// Energy delivered at the pack terminals (discharge).
    pub battery_out_wh: f64,
    /// Energy taken up at the pack terminals (charge, regeneration).
    pub battery_in_wh: f64,
    /// Net energy at the open-circuit voltage source (`N_s N_p V_oc I`).
    pub ocv_wh: f64,
    /// Heat in the internal resistance (`N_s N_p r_0 I^2`).
    pub resistive_wh: f64,
    /// Net energy at the wheels (`F_t v`).
    pub wheel_wh: f64,
    /// Reducer losses.
    pub reducer_loss_wh: f64,
    /// Motor losses (zero for the seed's lossless motor).
    pub motor_loss_wh: f64,
    /// Heat in the hydraulic brake.
    pub brake_wh: f64,
    /// Rolling resistance and drag.
    pub road_loss_wh: f64,
    /// Potential energy gained on the grade.
    pub grade_wh: f64,
    /// Net charge drawn from the pack (Ah, positive discharging).
    pub charge_ah: f64,
}

impl EnergyCounters {
    /// Net terminal energy (out - in).
    pub fn battery_net_wh(&self) -> f64 {
        self.battery_out_wh - self.battery_in_wh
    }
}

/// Everything the plant shows at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantOutputs {
    /// Scenario time (s).
    pub time_s: f64,
    /// Vehicle speed (m/s, negative rolling backwards).
    pub speed_mps: f64,
    /// Vehicle speed (km/h).
    pub speed_kmh: f64,
    /// Longitudinal acceleration (m/s^2) with the present inputs.
    pub accel_mps2: f64,
    /// Position along the road (m; decreases rolling backwards).
    pub position_m: f64,
    /// Distance travelled (m, odometer: never decreases).
    pub distance_m: f64,
    /// Road grade here and now (%).
    pub grade_pct: f64,
    /// Motor speed (rpm).
    pub motor_speed_rpm: f64,
    /// Actual motor shaft torque (Nm).
    pub motor_torque_nm: f64,
    /// Drive torque available now (Nm, >= 0): characteristic and discharge limit.
    pub motor_torque_max_drive_nm: f64,
    /// Regenerative torque magnitude available now (Nm, >= 0): characteristic and charge limit.
    pub motor_torque_max_regen_nm: f64,
    /// Motor electrical power (kW, negative regenerating).
    pub motor_power_elec_kw: f64,
    /// Total wheel torque from the motor (Nm).
    pub wheel_torque_nm: f64,
    /// Tractive force (N).
    pub tractive_force_n: f64,
    /// Road loads (N).
    pub loads: RoadLoads,
    /// Actual hydraulic brake torque, summed over the wheels (Nm).
    pub brake_torque_nm: f64,
    /// Pack terminal voltage (V).
    pub pack_voltage_v: f64,
    /// Pack current (A, positive discharging).
    pub pack_current_a: f64,
    /// Pack open-circuit voltage (V).
    pub pack_ocv_v: f64,
    /// State of charge (%).
    pub soc_pct: f64,
    /// Discharge power limit (kW).
    pub discharge_limit_kw: f64,
    /// Charge power limit (kW).
    pub charge_limit_kw: f64,
    /// The battery could not deliver the demanded power.
    pub battery_limited: bool,
    /// SOC at or below `SOCMin`: the terminal condition.
    pub soc_low: bool,
    /// Energy integrals.
    pub energy: EnergyCounters,
}

/// Everything one evaluation of the right-hand side computes.
#[derive(Debug, Clone, Copy)]
struct Eval {
    dy: State,
    /// Rates of the integrals.
    rates: Integrals,
    accel: f64,
    grade_pct: f64,
    loads: RoadLoads,
    motor_speed_rpm: f64,
    motor: MotorPoint,
    wheel_torque: f64,
    tractive: f64,
    brake_force: f64,
    battery: BatteryPoint,
    discharge_kw: f64,
    charge_kw: f64,
}

/// The vehicle model.
#[derive(Debug, Clone)]
pub struct Plant {
    motor: Motor,
    reducer: Reducer,
    wheel: Wheel,
    body: Body,
    battery: Battery,
    road: Road,
    brake_tau_s: f64,
    sub_step_s: f64,
    /// Dynamic state.
    y: State,
    /// Integrals (odometer, energies, charge).
    acc: Integrals,
    time_s: f64,
    /// Grade forces of the last grade evaluated (most roads are constant, and
    /// profiles change slowly against 40 evaluations per tick).
    grade_memo: Cell<GradeForces>,
    /// Torque capability at the (speed, SOC) bits of its last evaluation.
    capability_memo: Cell<Option<CapabilityMemo>>,
}

/// (speed bits, SOC bits) and the (drive, regen) capability there (Nm).
type CapabilityMemo = ((u64, u64), (f64, f64));

fn table_problem(field: &'static str, e: crate::lookup::TableError) -> ParamError {
    ParamError::Invalid(vec![crate::params::FieldProblem {
        field,
        problem: Problem::Inconsistent(e.to_string()),
    }])
}

impl Plant {
    /// A plant at standstill at position 0, SOC = `SOCIni`, time 0.
    pub fn new(params: &PlantParams, road: Road) -> Result<Self, ParamError> {
        params.validate()?;
        let motor = Motor::from_params(params).map_err(|e| table_problem("MDrv_1X_rpm", e))?;
        let battery = Battery::from_params(params).map_err(|e| table_problem("OCV_1X_Pot", e))?;
        let mut y = State::zeros();
        y[SOC] = params.soc_initial_pct;
        let body = Body::from_params(params);
        let grade_memo = Cell::new(body.grade_forces(road.grade_pct(0.0, 0.0)));
        Ok(Self {
            motor,
            reducer: Reducer { ratio: params.gear_ratio, efficiency: params.gear_efficiency },
            wheel: Wheel { radius_m: params.wheel_radius_m },
            body,
            battery,
            road,
            brake_tau_s: params.brake_tau_s,
            sub_step_s: params.sub_step_s,
            y,
            acc: [0.0; NI],
            time_s: 0.0,
            grade_memo,
            capability_memo: Cell::new(None),
        })
    }

    /// Rolling resistance and grade force at a grade (%), from the memo when
    /// the grade is the last one seen (compared bit for bit: -0 is not +0).
    fn grade_forces(&self, grade_pct: f64) -> GradeForces {
        let memo = self.grade_memo.get();
        if memo.grade_pct.to_bits() == grade_pct.to_bits() {
            return memo;
        }
        let g = self.body.grade_forces(grade_pct);
        self.grade_memo.set(g);
        g
    }

    /// Sets the vehicle speed (m/s), e.g. for a coast-down or a flying start.
    /// Backwards speeds become 0 when the road does not allow rollback.
    pub fn set_speed(&mut self, speed_mps: f64) {
        let v = if speed_mps.is_finite() { speed_mps } else { 0.0 };
        self.y[SPEED] = if self.road.allow_rollback { v } else { v.max(0.0) };
    }

    /// Sets the SOC (%), clamped to [0, 100].
    pub fn set_soc(&mut self, soc_pct: f64) {
        if soc_pct.is_finite() {
            self.y[SOC] = soc_pct.clamp(0.0, 100.0);
        }
    }

    /// The road.
    pub fn road(&self) -> &Road {
        &self.road
    }

    /// The motor model.
    pub fn motor(&self) -> &Motor {
        &self.motor
    }

    /// The battery model.
    pub fn battery(&self) -> &Battery {
        &self.battery
    }

    /// The reducer.
    pub fn reducer(&self) -> &Reducer {
        &self.reducer
    }

    /// The wheel.
    pub fn wheel(&self) -> &Wheel {
        &self.wheel
    }

    /// Body and road-load parameters.
    pub fn body(&self) -> &Body {
        &self.body
    }

    /// Scenario time of the state (s).
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Speed (m/s).
    pub fn speed_mps(&self) -> f64 {
        self.y[SPEED]
    }

    /// SOC (%).
    pub fn soc_pct(&self) -> f64 {
        self.y[SOC]
    }

    /// True once SOC is at or below `SOCMin`.
    pub fn soc_low(&self) -> bool {
        self.y[SOC] <= self.battery.soc_min_pct
    }

    /// Motor speed (rpm) at a vehicle speed (m/s).
    pub fn motor_speed_rpm(&self, speed_mps: f64) -> f64 {
        self.reducer.motor_speed(self.wheel.speed_rpm(speed_mps))
    }

    /// Drive and regenerative torque capability (Nm, both >= 0) at the present state.
    pub fn torque_capability(&self) -> (f64, f64) {
        // It depends on speed and SOC only; the plant node asks for it, then
        // for the outputs, which include it, at the same state.
        let key = (self.y[SPEED].to_bits(), self.y[SOC].to_bits());
        if let Some((k, cap)) = self.capability_memo.get() {
            if k == key {
                return cap;
            }
        }
        let n = self.motor_speed_rpm(self.y[SPEED]);
        let soc = self.y[SOC];
        let (dis, chg) = (self.battery.discharge_limit_kw(soc), self.battery.charge_limit_kw(soc));
        let cap = (self.motor.drive_capability(n, dis, chg), self.motor.regen_capability(n, dis, chg));
        self.capability_memo.set(Some((key, cap)));
        cap
    }

    /// The right-hand side. `dir` is the direction of motion the resistive
    /// forces oppose (+1, -1), or 0 at rest (speed and position frozen).
    fn eval(&self, t: f64, y: &State, u: &PlantInputs, dir: f64) -> Eval {
        // Inside a step of fixed direction an RK4 stage may overshoot the
        // stop; the step is cut there anyway, and the forces are evaluated as
        // at the stop so that nothing beyond it (a forward torque that looks
        // like regeneration when rolling backwards) can push the stage back.
        let v = if dir * y[SPEED] < 0.0 { 0.0 } else { y[SPEED] };
        let soc = y[SOC];
        let grade_pct = self.road.grade_pct(y[POS], t);
        let loads = self.body.loads_on(v, &self.grade_forces(grade_pct));
        let n_m = self.motor_speed_rpm(v);
        let cell_ocv = self.battery.cell_ocv(soc);
        let discharge_kw = self.battery.discharge_limit_at_ocv_kw(soc, cell_ocv);
        let charge_kw = self.battery.charge_limit_kw(soc);
        let motor = self.motor.operate(u.motor_torque_cmd_nm, n_m, discharge_kw, charge_kw);
        let wheel_torque = self.reducer.wheel_torque(motor.torque_nm, n_m);
        let tractive = self.wheel.force(wheel_torque);
        let brake_torque = y[BRAKE].max(0.0);
        let brake_force = self.wheel.force(brake_torque);
        let accel = if dir == 0.0 {
            0.0
        } else {
            (tractive - loads.grade_n - loads.aero_n - dir * (loads.rolling_n + brake_force))
                / self.body.effective_mass()
        };
        let battery = self.battery.solve_at_ocv(motor.power_elec_kw * 1000.0, cell_ocv);
        let p_term = battery.power_w;
        let mut dy = State::zeros();
        let mut rates: Integrals = [0.0; NI];
        if dir != 0.0 {
            dy[POS] = v;
            dy[SPEED] = accel;
            rates[ODO] = v.abs();
        }
        dy[SOC] = self.battery.soc_rate(battery.current_a);
        rates[E_OUT] = p_term.max(0.0);
        rates[E_IN] = (-p_term).max(0.0);
        rates[E_OCV] = battery.ocv_v * battery.current_a;
        rates[E_RES] = (battery.ocv_v - battery.voltage_v) * battery.current_a;
        rates[E_WHEEL] = tractive * v;
        rates[E_RED] = motor.power_mech_kw * 1000.0 - tractive * v;
        rates[E_MOT] = (motor.power_elec_kw - motor.power_mech_kw) * 1000.0;
        rates[E_BRAKE] = brake_force * v.abs();
        rates[E_ROAD] = loads.rolling_n * v.abs() + loads.aero_n * v;
        rates[E_GRADE] = loads.grade_n * v;
        rates[CHARGE] = battery.current_a;
        if self.brake_tau_s > 0.0 {
            let req = clean_brake(u.brake_torque_req_nm);
            dy[BRAKE] = (req - y[BRAKE]) / self.brake_tau_s;
        }
        Eval {
            dy,
            rates,
            accel,
            grade_pct,
            loads,
            motor_speed_rpm: n_m,
            motor,
            wheel_torque,
            tractive,
            brake_force,
            battery,
            discharge_kw,
            charge_kw,
        }
    }

    /// One classic RK4 step of length `h` from `p` at time `t`. The stage
    /// states are formed for the dynamic state only; the integrals get the
    /// same weights, in the same order of operations as a 16-element
    /// nalgebra RK4 state (`y + (k1 + 2 k2 + 2 k3 + k4) (h / 6)` element by
    /// element), so they are bit for bit what that gives.
    fn rk4(&self, t: f64, p: &Point, h: f64, u: &PlantInputs, dir: f64) -> Point {
        let y = &p.y;
        let e1 = self.eval(t, y, u, dir);
        let e2 = self.eval(t + 0.5 * h, &(y + e1.dy * (0.5 * h)), u, dir);
        let e3 = self.eval(t + 0.5 * h, &(y + e2.dy * (0.5 * h)), u, dir);
        let e4 = self.eval(t + h, &(y + e3.dy * h), u, dir);
        let w = h / 6.0;
        let y1 = y + (e1.dy + e2.dy * 2.0 + e3.dy * 2.0 + e4.dy) * w;
        let mut acc = p.acc;
        for (i, a) in acc.iter_mut().enumerate() {
            let k = e1.rates[i] + e2.rates[i] * 2.0 + e3.rates[i] * 2.0 + e4.rates[i];
            *a += k * w;
        }
        Point { y: y1, acc }
    }

    /// The present state and integrals.
    fn point(&self) -> Point {
        Point { y: self.y, acc: self.acc }
    }

    fn set_point(&mut self, p: Point) {
        self.y = p.y;
        self.acc = p.acc;
    }

    /// At standstill: the direction the vehicle starts moving in, or 0 when
    /// rolling resistance and brake hold it (or rollback is not allowed).
    fn breakaway(&self, t: f64, y: &State, u: &PlantInputs) -> f64 {
        self.breakaway_of(&self.eval(t, y, u, 0.0))
    }

    /// [`Plant::breakaway`] from the evaluation at rest (`dir` 0).
    fn breakaway_of(&self, e: &Eval) -> f64 {
        let active = e.tractive - e.loads.grade_n;
        let holding = e.loads.rolling_n + e.brake_force;
        if active > holding {
            1.0
        } else if active < -holding && self.road.allow_rollback {
            -1.0
        } else {
            0.0
        }
    }

    fn direction(&self, t: f64, y: &State, u: &PlantInputs) -> f64 {
        let v = y[SPEED];
        if v > 0.0 {
            1.0
        } else if v < 0.0 {
            -1.0
        } else {
            self.breakaway(t, y, u)
        }
    }

    /// The evaluation at the present state in its direction of motion. At
    /// standstill the breakaway test evaluates at rest first; when the
    /// vehicle stays at rest that is the evaluation wanted, not done twice.
    fn eval_here(&self, t: f64, u: &PlantInputs) -> Eval {
        let y = &self.y;
        let v = y[SPEED];
        if v > 0.0 {
            self.eval(t, y, u, 1.0)
        } else if v < 0.0 {
            self.eval(t, y, u, -1.0)
        } else {
            let rest = self.eval(t, y, u, 0.0);
            let dir = self.breakaway_of(&rest);
            if dir == 0.0 {
                rest
            } else {
                self.eval(t, y, u, dir)
            }
        }
    }

    /// One sub-step of length `h` from time `t`, cut where the vehicle stops.
    fn sub_step(&mut self, t: f64, h: f64, u: &PlantInputs) {
        let mut t = t;
        let mut rem = h;
        // A sub-step holds at most a stop and a restart in the other direction.
        for _ in 0..4 {
            if rem <= 0.0 {
                return;
            }
            let dir = self.direction(t, &self.y, u);
            if dir == 0.0 {
                let mut p = self.rk4(t, &self.point(), rem, u, 0.0);
                p.y[SPEED] = 0.0;
                self.set_point(p);
                return;
            }
            let p0 = self.point();
            let p1 = self.rk4(t, &p0, rem, u, dir);
            if dir * p1.y[SPEED] > 0.0 {
                self.set_point(p1);
                return;
            }
            if self.y[SPEED] == 0.0 {
                // Breakaway said move, the step says reverse: the forces balance. Stay.
                let mut p = self.rk4(t, &p0, rem, u, 0.0);
                p.y[SPEED] = 0.0;
                self.set_point(p);
                return;
            }
            // The speed reaches zero inside the step: find when, stop there.
            let (mut lo, mut hi) = (0.0, rem);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if dir * self.rk4(t, &p0, mid, u, dir).y[SPEED] > 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
                if hi - lo <= 1e-12 * rem.max(1e-9) {
                    break;
                }
            }
            let mut ps = self.rk4(t, &p0, hi, u, dir);
            ps.y[SPEED] = 0.0;
            self.set_point(ps);
            t += hi;
            rem -= hi;
        }
    }

    /// Advances the state from scenario time `now` over `dt` with the inputs
    /// held constant, and returns the outputs at `now + dt`.
    pub fn step(&mut self, now: Duration, dt: Duration, inputs: &PlantInputs) -> PlantOutputs {
        self.advance(now, dt, inputs);
        self.outputs(inputs)
    }

    /// [`Plant::step`] without the outputs: for a caller that asks for them
    /// with other inputs afterwards (the plant node sets the next inputs from
    /// the frames of the tick first), which saves an evaluation per tick.
    pub fn advance(&mut self, now: Duration, dt: Duration, inputs: &PlantInputs) {
        let t0 = now.as_secs_f64();
        let span = dt.as_secs_f64();
        if span > 0.0 {
            if self.brake_tau_s <= 0.0 {
                self.y[BRAKE] = clean_brake(inputs.brake_torque_req_nm);
            }
            // At least one sub-step; at most a million (a 1000 s gap at 1 ms).
            let n = (span / self.sub_step_s).ceil().clamp(1.0, 1e6);
            let h = span / n;
            let steps = n as u64;
            for k in 0..steps {
                self.sub_step(t0 + k as f64 * h, h, inputs);
            }
        }
        self.time_s = t0 + span;
    }

    /// The outputs at the present state with these inputs (no time passes).
    pub fn outputs(&self, inputs: &PlantInputs) -> PlantOutputs {
        let t = self.time_s;
        let e = self.eval_here(t, inputs);
        let (max_drive, max_regen) = self.torque_capability();
        let (y, a) = (&self.y, &self.acc);
        PlantOutputs {
            time_s: t,
            speed_mps: y[SPEED],
            speed_kmh: y[SPEED] * KMH_PER_MPS,
            accel_mps2: e.accel,
            position_m: y[POS],
            distance_m: a[ODO],
            grade_pct: e.grade_pct,
            motor_speed_rpm: e.motor_speed_rpm,
            motor_torque_nm: e.motor.torque_nm,
            motor_torque_max_drive_nm: max_drive,
            motor_torque_max_regen_nm: max_regen,
            motor_power_elec_kw: e.motor.power_elec_kw,
            wheel_torque_nm: e.wheel_torque,
            tractive_force_n: e.tractive,
            loads: e.loads,
            brake_torque_nm: e.brake_force * self.wheel.radius_m,
            pack_voltage_v: e.battery.voltage_v,
            pack_current_a: e.battery.current_a,
            pack_ocv_v: e.battery.ocv_v,
            soc_pct: y[SOC],
            discharge_limit_kw: e.discharge_kw,
            charge_limit_kw: e.charge_kw,
            battery_limited: e.battery.limited,
            soc_low: self.soc_low(),
            energy: EnergyCounters {
                battery_out_wh: a[E_OUT] / J_PER_WH,
                battery_in_wh: a[E_IN] / J_PER_WH,
                ocv_wh: a[E_OCV] / J_PER_WH,
                resistive_wh: a[E_RES] / J_PER_WH,
                wheel_wh: a[E_WHEEL] / J_PER_WH,
                reducer_loss_wh: a[E_RED] / J_PER_WH,
                motor_loss_wh: a[E_MOT] / J_PER_WH,
                brake_wh: a[E_BRAKE] / J_PER_WH,
                road_loss_wh: a[E_ROAD] / J_PER_WH,
                grade_wh: a[E_GRADE] / J_PER_WH,
                charge_ah: a[CHARGE] / 3600.0,
            },
        }
    }
}

/// A brake request as the hydraulics can apply it: finite, never negative.
fn clean_brake(req: f64) -> f64 {
    if req.is_finite() {
        req.max(0.0)
    } else {
        0.0
    }
}
