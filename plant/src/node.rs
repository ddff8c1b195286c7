//! The plant on the network: it plays the MCU, the BMS and the ESC.
//!
//! Each tick, in order:
//! 1. integrate the physics over `tick.dt` with the inputs held since the
//!    previous tick (nothing at tick 0 or `dt = 0`);
//! 2. read the received frames: `VCU_MotorCmd`, `VCU_BrakeCmd` and
//!    `VCU_Status`, each through its own E2E checker; anything else (unknown
//!    IDs, the plant's own IDs, other nodes' bench frames, wrong lengths,
//!    remote and error frames) is counted and ignored, and a frame the
//!    checker rejects never reaches the model;
//! 3. apply the commands (MCU safe-state and ESC timeout policies below);
//! 4. send `MCU_State`, `BMS_State`, `ESC_State` (E2E protected),
//!    `SIL_PlantTruth`, `SIL_PlantEnergy`, and on every 100th tick
//!    `SIL_PlantStats` and `SIL_PlantRejects`. The shell appends `SIL_Tick`.
//!
//! **MCU safe torque off.** When `VCU_MotorCmd` has had no valid frame for
//! the checker's timeout (3 cycles), or a frame arrives repeated or out of
//! sequence (a replay or a second sender), the MCU goes to
//! `SAFE_TORQUE_OFF` in that same tick: zero torque. It resumes only after
//! `resume_valid_cycles` (default 2) consecutive cycles each with a valid
//! command and no sequence error, then follows the latest valid command.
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
//! late. The capability is published rounded down to that LSB, and the BMS
//! power limits rounded down to whole kW, so a VCU that asks for what it is
//! shown is never clamped.
//!
//! **ESC brake timeout.** When `VCU_BrakeCmd` times out, the ESC holds the
//! last valid request while the vehicle is at standstill (so a parked or
//! hill-held vehicle does not roll away) and releases it to zero while the
//! vehicle moves (a stale request must not keep braking a moving car). Once
//! released it stays released until valid requests return; valid requests
//! apply at once.

use crate::config::PlantNodeConfig;
use crate::params::ParamError;
use crate::plant::{Plant, PlantInputs, PlantOutputs};
use evsil_dbc::e2e::{E2eChecker, E2eCounts, E2eSender, E2eStatus};
use evsil_dbc::msg::{self, defs, val};
use evsil_dbc::{CanFrame, FrameKind, Message, MessageDef, Node, RxFrame, SignalDef, Tick};
use std::time::Duration;

/// Plant nodes on the network: frames with these transmitters are the plant's own.
const OWN_NODES: &[&str] = &["MCU", "BMS", "ESC"];

/// Ticks between two `SIL_PlantStats` / `SIL_PlantRejects` frames (1 s).
const STATS_EVERY: u64 = 100;

/// What the node has counted since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlantNodeCounters {
    /// `VCU_MotorCmd` frames received (valid or not).
    pub rx_motor_cmd: u64,
    /// `VCU_BrakeCmd` frames received.
    pub rx_brake_cmd: u64,
    /// `VCU_Status` frames received.
    pub rx_vcu_status: u64,
    /// Frames with an ID the DBC does not define.
    pub rx_unknown_id: u64,
    /// Frames with an ID the plant itself sends (echo, or a second plant).
    pub rx_own_id: u64,
    /// Other nodes' frames the plant does not read (the VCU's SIL_ frames).
    pub rx_ignored: u64,
    /// Remote frames with a command ID.
    pub rx_not_data: u64,
    /// Error frames (the bus reporting errors; their ID is the error class).
    pub rx_error_frames: u64,
    /// Command frames whose length differs from the DBC.
    pub rx_wrong_length: u64,
    /// E2E-valid frames that still could not be decoded (undefined enum value).
    pub decode_errors: u64,
    /// Motor commands clamped to the capability by more than one LSB.
    pub cmd_clamped: u64,
    /// Transitions into safe torque off.
    pub safe_state_entries: u64,
    /// Of those, caused by a sequence error (replay, second sender).
    pub safe_entries_sequence: u64,
    /// Of those, caused by a command timeout.
    pub safe_entries_timeout: u64,
    /// Brake requests released because `VCU_BrakeCmd` timed out while moving.
    pub brake_timeout_releases: u64,
    /// Frames the plant could not encode (never expected: values are saturated).
    pub encode_errors: u64,
}

/// The MCU, BMS and ESC around a [`Plant`].
#[derive(Debug, Clone)]
pub struct PlantNode {
    plant: Plant,
    cfg: PlantNodeConfig,
    inputs: PlantInputs,
    outputs: PlantOutputs,
    motor_chk: E2eChecker,
    brake_chk: E2eChecker,
    status_chk: E2eChecker,
    mcu_tx: E2eSender,
    bms_tx: E2eSender,
    esc_tx: E2eSender,
    mcu_state: val::McuState,
    valid_streak: u32,
    last_cmd: Option<msg::VcuMotorCmd>,
    brake_req_nm: f64,
    brake_timed_out: bool,
    vcu_state: Option<val::VcuState>,
    now: Duration,
    counters: PlantNodeCounters,
    sigs: Signals,
}

/// Rounds a non-negative value down to a signal's LSB, within its range.
fn floor_to_lsb(sig: &SignalDef, v: f64) -> f64 {
    let s = sig.saturate(v);
    let lsb = sig.factor.abs();
    if lsb > 0.0 {
        // The small tolerance keeps exact multiples (294.0) from dropping an LSB.
        ((s - sig.offset) / lsb + 1e-9).floor() * lsb + sig.offset
    } else {
        s
    }
}

fn signal(def: &'static MessageDef, name: &str) -> Option<&'static SignalDef> {
    def.signal(name)
}

/// Clamps into a signal's DBC range (falls back to the value when the DBC lacks the signal).
fn sat(sig: Option<&'static SignalDef>, v: f64) -> f64 {
    match sig {
        Some(s) => s.saturate(v),
        None => v,
    }
}

/// Rounds down to a signal's LSB (0 when the DBC lacks the signal).
fn floor_to(sig: Option<&'static SignalDef>, v: f64) -> f64 {
    sig.map_or(0.0, |s| floor_to_lsb(s, v))
}

/// The DBC signals the node clamps its values into, looked up by name once
/// (not twenty times per tick).
#[derive(Debug, Clone, Copy)]
struct Signals {
    motor_speed: Option<&'static SignalDef>,
    motor_torque: Option<&'static SignalDef>,
    motor_torque_max_drive: Option<&'static SignalDef>,
    motor_torque_max_regen: Option<&'static SignalDef>,
    motor_power_elec: Option<&'static SignalDef>,
    pack_voltage: Option<&'static SignalDef>,
    pack_current: Option<&'static SignalDef>,
    pack_soc: Option<&'static SignalDef>,
    discharge_power_limit: Option<&'static SignalDef>,
    charge_power_limit: Option<&'static SignalDef>,
    vehicle_speed: Option<&'static SignalDef>,
    hyd_brake_torque: Option<&'static SignalDef>,
    road_grade: Option<&'static SignalDef>,
    distance: Option<&'static SignalDef>,
    vehicle_accel: Option<&'static SignalDef>,
    battery_energy_out: Option<&'static SignalDef>,
    battery_energy_in: Option<&'static SignalDef>,
    hyd_brake_torque_req: Option<&'static SignalDef>,
}

impl Signals {
    fn lookup() -> Self {
        let (mcu, bms, esc) = (&defs::MCU_STATE, &defs::BMS_STATE, &defs::ESC_STATE);
        let (truth, energy) = (&defs::SIL_PLANT_TRUTH, &defs::SIL_PLANT_ENERGY);
        Self {
            motor_speed: signal(mcu, "MotorSpeed"),
            motor_torque: signal(mcu, "MotorTorque"),
            motor_torque_max_drive: signal(mcu, "MotorTorqueMaxDrive"),
            motor_torque_max_regen: signal(mcu, "MotorTorqueMaxRegen"),
            motor_power_elec: signal(mcu, "MotorPowerElec"),
            pack_voltage: signal(bms, "PackVoltage"),
            pack_current: signal(bms, "PackCurrent"),
            pack_soc: signal(bms, "PackSoc"),
            discharge_power_limit: signal(bms, "DischargePowerLimit"),
            charge_power_limit: signal(bms, "ChargePowerLimit"),
            vehicle_speed: signal(esc, "VehicleSpeed"),
            hyd_brake_torque: signal(esc, "HydBrakeTorque"),
            road_grade: signal(truth, "RoadGrade"),
            distance: signal(truth, "Distance"),
            vehicle_accel: signal(truth, "VehicleAccel"),
            battery_energy_out: signal(energy, "BatteryEnergyOut"),
            battery_energy_in: signal(energy, "BatteryEnergyIn"),
            hyd_brake_torque_req: signal(&defs::VCU_BRAKE_CMD, "HydBrakeTorqueReq"),
        }
    }
}

impl PlantNode {
    /// A node around a fresh plant.
    pub fn new(cfg: PlantNodeConfig) -> Result<Self, ParamError> {
        let plant = Plant::new(&cfg.params, cfg.road.clone())?;
        let outputs = plant.outputs(&PlantInputs::default());
        Ok(Self {
            plant,
            inputs: PlantInputs::default(),
            outputs,
            motor_chk: E2eChecker::new(&defs::VCU_MOTOR_CMD, cfg.e2e),
            brake_chk: E2eChecker::new(&defs::VCU_BRAKE_CMD, cfg.e2e),
            status_chk: E2eChecker::new(&defs::VCU_STATUS, cfg.e2e),
            mcu_tx: E2eSender::new(),
            bms_tx: E2eSender::new(),
            esc_tx: E2eSender::new(),
            mcu_state: val::McuState::Standby,
            valid_streak: 0,
            last_cmd: None,
            brake_req_nm: 0.0,
            brake_timed_out: false,
            vcu_state: None,
            now: Duration::ZERO,
            counters: PlantNodeCounters::default(),
            sigs: Signals::lookup(),
            cfg,
        })
    }

    /// The model.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The model, for test set-ups (initial speed, SOC).
    pub fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }

    /// The outputs published in the last tick.
    pub fn outputs(&self) -> &PlantOutputs {
        &self.outputs
    }

    /// The inputs the model holds until the next tick.
    pub fn inputs(&self) -> &PlantInputs {
        &self.inputs
    }

    /// The MCU's state.
    pub fn mcu_state(&self) -> val::McuState {
        self.mcu_state
    }

    /// The last valid `VcuState` seen in `VCU_Status`.
    pub fn vcu_state(&self) -> Option<val::VcuState> {
        self.vcu_state
    }

    /// True while `VCU_BrakeCmd` is timed out.
    pub fn brake_timed_out(&self) -> bool {
        self.brake_timed_out
    }

    /// What the node has counted.
    pub fn stats(&self) -> PlantNodeCounters {
        self.counters
    }

    /// The E2E counts of the three receive streams, summed.
    pub fn e2e_counts(&self) -> E2eCounts {
        let mut sum = E2eCounts::default();
        for c in [self.motor_chk.counts(), self.brake_chk.counts(), self.status_chk.counts()] {
            sum.ok += c.ok;
            sum.lost += c.lost;
            sum.repeated += c.repeated;
            sum.wrong_sequence += c.wrong_sequence;
            sum.crc_error += c.crc_error;
            sum.timeout_cycles += c.timeout_cycles;
        }
        sum
    }

    fn count_shape(&mut self, def: &MessageDef, frame: &CanFrame) {
        if !frame.is_data() {
            self.counters.rx_not_data += 1;
        } else if frame.len() != usize::from(def.dlc) {
            self.counters.rx_wrong_length += 1;
        }
    }

    /// Reads one frame. Returns what it carried, if valid.
    fn receive(&mut self, frame: &CanFrame, rx: &mut Received) {
        if frame.kind() == FrameKind::Error {
            self.counters.rx_error_frames += 1;
            return;
        }
        let id = frame.id();
        if id == defs::VCU_MOTOR_CMD.id {
            self.counters.rx_motor_cmd += 1;
            self.count_shape(&defs::VCU_MOTOR_CMD, frame);
            match self.motor_chk.check(frame) {
                E2eStatus::Ok => match msg::VcuMotorCmd::decode(frame) {
                    Ok(m) => rx.motor = Some(m),
                    Err(_) => self.counters.decode_errors += 1,
                },
                E2eStatus::Repeated | E2eStatus::WrongSequence => rx.motor_sequence_error = true,
                E2eStatus::CrcError | E2eStatus::Timeout => {}
            }
        } else if id == defs::VCU_BRAKE_CMD.id {
            self.counters.rx_brake_cmd += 1;
            self.count_shape(&defs::VCU_BRAKE_CMD, frame);
            if self.brake_chk.check(frame) == E2eStatus::Ok {
                match msg::VcuBrakeCmd::decode(frame) {
                    Ok(b) => rx.brake = Some(b),
                    Err(_) => self.counters.decode_errors += 1,
                }
            }
        } else if id == defs::VCU_STATUS.id {
            self.counters.rx_vcu_status += 1;
            self.count_shape(&defs::VCU_STATUS, frame);
            if self.status_chk.check(frame) == E2eStatus::Ok {
                match msg::VcuStatus::decode(frame) {
                    Ok(s) => self.vcu_state = Some(s.vcu_state),
                    Err(_) => self.counters.decode_errors += 1,
                }
            }
        } else {
            match msg::MESSAGES.iter().find(|d| d.id == id) {
                Some(d) if OWN_NODES.contains(&d.transmitter) => self.counters.rx_own_id += 1,
                Some(_) => self.counters.rx_ignored += 1,
                None => self.counters.rx_unknown_id += 1,
            }
        }
    }

    fn enter_safe_torque_off(&mut self, sequence: bool) {
        if self.mcu_state != val::McuState::SafeTorqueOff {
            self.mcu_state = val::McuState::SafeTorqueOff;
            self.counters.safe_state_entries += 1;
            if sequence {
                self.counters.safe_entries_sequence += 1;
            } else {
                self.counters.safe_entries_timeout += 1;
            }
            tracing::warn!(
                time_s = self.now.as_secs_f64(),
                cause = if sequence { "sequence error" } else { "timeout" },
                "MCU: VCU_MotorCmd lost, safe torque off"
            );
        }
        self.valid_streak = 0;
    }

    /// The MCU's reaction to this cycle's motor commands; the torque to apply.
    fn apply_motor(&mut self, rx: &Received, cycle: E2eStatus) -> f64 {
        let valid = rx.motor.is_some() && !rx.motor_sequence_error;
        self.valid_streak = if valid { self.valid_streak.saturating_add(1) } else { 0 };
        if let Some(m) = rx.motor {
            self.last_cmd = Some(m);
        }
        match self.mcu_state {
            val::McuState::Standby | val::McuState::Run if self.last_cmd.is_none() => {}
            val::McuState::Standby | val::McuState::Run | val::McuState::Fault => {
                if rx.motor_sequence_error {
                    self.enter_safe_torque_off(true);
                } else if cycle == E2eStatus::Timeout {
                    self.enter_safe_torque_off(false);
                } else {
                    self.mcu_state = val::McuState::Run;
                }
            }
            val::McuState::SafeTorqueOff => {
                if self.valid_streak >= self.cfg.resume_valid_cycles.max(1) {
                    self.mcu_state = val::McuState::Run;
                    tracing::info!(time_s = self.now.as_secs_f64(), "MCU: valid commands again, resuming");
                }
            }
        }
        let running = self.mcu_state == val::McuState::Run;
        let req = match self.last_cmd {
            Some(c) if running && matches!(c.motor_mode, val::MotorMode::Drive | val::MotorMode::Regen) => {
                c.motor_torque_req
            }
            _ => 0.0,
        };
        let req = if req.is_finite() { req } else { 0.0 };
        let (cap_drive, cap_regen) = self.plant.torque_capability();
        let lsb = self.sigs.motor_torque_max_drive.map_or(2.0, |s| s.factor.abs());
        if running && rx.motor.is_some() && (req > cap_drive + lsb || req < -(cap_regen + lsb)) {
            self.counters.cmd_clamped += 1;
        }
        req.clamp(-cap_regen, cap_drive)
    }

    /// The ESC's reaction to this cycle's brake commands; the request to apply (Nm).
    fn apply_brake(&mut self, rx: &Received, cycle: E2eStatus) -> f64 {
        if let Some(b) = rx.brake {
            self.brake_req_nm = sat(self.sigs.hyd_brake_torque_req, b.hyd_brake_torque_req);
            self.brake_timed_out = false;
        } else if cycle == E2eStatus::Timeout {
            self.brake_timed_out = true;
            let standstill = self.plant.speed_mps().abs() < self.cfg.standstill_mps;
            if !standstill && self.brake_req_nm != 0.0 {
                self.brake_req_nm = 0.0;
                self.counters.brake_timeout_releases += 1;
                tracing::warn!(
                    time_s = self.now.as_secs_f64(),
                    "ESC: VCU_BrakeCmd lost while moving, brake released"
                );
            }
        }
        self.brake_req_nm
    }

    fn send<M: Message>(&mut self, m: &M, sender: Option<Sender>, tx: &mut Vec<CanFrame>) {
        let mut frame = match m.encode() {
            Ok(f) => f,
            Err(e) => {
                self.counters.encode_errors += 1;
                tracing::error!("plant: cannot encode {}: {e}", M::DEF.name);
                return;
            }
        };
        if let Some(s) = sender {
            let tx_e2e = match s {
                Sender::Mcu => &mut self.mcu_tx,
                Sender::Bms => &mut self.bms_tx,
                Sender::Esc => &mut self.esc_tx,
            };
            if let Err(e) = tx_e2e.protect(M::DEF, &mut frame) {
                self.counters.encode_errors += 1;
                tracing::error!("plant: cannot protect {}: {e}", M::DEF.name);
                return;
            }
        }
        tx.push(frame);
    }

    fn emit(&mut self, tick: &Tick, tx: &mut Vec<CanFrame>) {
        let o = self.outputs;
        let g = self.sigs;
        let start = tx.len();
        let mcu = msg::McuState {
            mcu_state: self.mcu_state_reported(),
            motor_speed: sat(g.motor_speed, o.motor_speed_rpm),
            motor_torque: sat(g.motor_torque, o.motor_torque_nm),
            motor_torque_max_drive: floor_to(g.motor_torque_max_drive, o.motor_torque_max_drive_nm),
            motor_torque_max_regen: floor_to(g.motor_torque_max_regen, o.motor_torque_max_regen_nm),
            motor_power_elec: sat(g.motor_power_elec, o.motor_power_elec_kw),
            ..Default::default()
        };
        self.send(&mcu, Some(Sender::Mcu), tx);
        let bms = msg::BmsState {
            bms_state: if o.soc_low { val::BmsState::SocLow } else { val::BmsState::Normal },
            pack_voltage: sat(g.pack_voltage, o.pack_voltage_v),
            pack_current: sat(g.pack_current, o.pack_current_a),
            pack_soc: sat(g.pack_soc, o.soc_pct),
            discharge_power_limit: floor_to(g.discharge_power_limit, o.discharge_limit_kw),
            charge_power_limit: floor_to(g.charge_power_limit, o.charge_limit_kw),
            ..Default::default()
        };
        self.send(&bms, Some(Sender::Bms), tx);
        let esc = msg::EscState {
            vehicle_speed: sat(g.vehicle_speed, o.speed_kmh),
            hyd_brake_torque: sat(g.hyd_brake_torque, o.brake_torque_nm),
            ..Default::default()
        };
        self.send(&esc, Some(Sender::Esc), tx);
        let truth = msg::SilPlantTruth {
            road_grade: sat(g.road_grade, o.grade_pct),
            distance: sat(g.distance, o.distance_m),
            vehicle_accel: sat(g.vehicle_accel, o.accel_mps2),
        };
        self.send(&truth, None, tx);
        let energy = msg::SilPlantEnergy {
            battery_energy_out: sat(g.battery_energy_out, o.energy.battery_out_wh),
            battery_energy_in: sat(g.battery_energy_in, o.energy.battery_in_wh),
        };
        self.send(&energy, None, tx);
        if tick.index.is_multiple_of(STATS_EVERY) {
            let sent_so_far = tick.frames_sent.wrapping_add((tx.len() - start) as u64);
            let stats = msg::SilPlantStats {
                plant_frames_sent: sent_so_far as u32,
                plant_frames_received: tick.frames_received as u32,
            };
            self.send(&stats, None, tx);
            let e2e = self.e2e_counts();
            let wrap = |n: u64| (n & 0xFFFF) as u16;
            let rejects = msg::SilPlantRejects {
                plant_rejected_crc: wrap(e2e.crc_error),
                plant_rejected_sequence: wrap(e2e.repeated + e2e.wrong_sequence),
                plant_cmd_clamped: wrap(self.counters.cmd_clamped),
                plant_deadline_misses: wrap(tick.deadline_misses),
            };
            self.send(&rejects, None, tx);
        }
    }

    fn mcu_state_reported(&self) -> val::McuState {
        match (self.mcu_state, self.last_cmd) {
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

/// Which E2E stream a frame belongs to.
#[derive(Debug, Clone, Copy)]
enum Sender {
    Mcu,
    Bms,
    Esc,
}

/// What one tick's frames carried.
#[derive(Debug, Default)]
struct Received {
    motor: Option<msg::VcuMotorCmd>,
    motor_sequence_error: bool,
    brake: Option<msg::VcuBrakeCmd>,
}

impl Node for PlantNode {
    fn name(&self) -> &'static str {
        "plant"
    }

    fn tick(&mut self, tick: &Tick, rx: &[RxFrame], tx: &mut Vec<CanFrame>) {
        // 1. Physics over the elapsed interval, with the inputs held since the last tick.
        if tick.index > 0 && !tick.dt.is_zero() {
            let start = tick.now.saturating_sub(tick.dt);
            self.plant.step(start, tick.dt, &self.inputs);
        }
        self.now = tick.now;
        // 2. Frames.
        let mut received = Received::default();
        for f in rx {
            self.receive(&f.frame, &mut received);
        }
        let motor_cycle = self.motor_chk.end_cycle();
        let brake_cycle = self.brake_chk.end_cycle();
        let _ = self.status_chk.end_cycle();
        // 3. Commands.
        let torque = self.apply_motor(&received, motor_cycle);
        let brake = self.apply_brake(&received, brake_cycle);
        self.inputs = PlantInputs { motor_torque_cmd_nm: torque, brake_torque_req_nm: brake };
        self.outputs = self.plant.outputs(&self.inputs);
        // 4. Frames out.
        self.emit(tick, tx);
    }

    fn finished(&self) -> bool {
        let over = self.cfg.duration.is_some_and(|d| self.now >= d);
        over || (self.cfg.stop_at_soc_min && self.plant.soc_low())
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        let c = self.counters;
        let m = self.motor_chk.counts();
        let b = self.brake_chk.counts();
        let s = self.status_chk.counts();
        vec![
            ("rx_motor_cmd", c.rx_motor_cmd),
            ("rx_brake_cmd", c.rx_brake_cmd),
            ("rx_vcu_status", c.rx_vcu_status),
            ("rx_unknown_id", c.rx_unknown_id),
            ("rx_own_id", c.rx_own_id),
            ("rx_ignored", c.rx_ignored),
            ("rx_not_data", c.rx_not_data),
            ("rx_error_frames", c.rx_error_frames),
            ("rx_wrong_length", c.rx_wrong_length),
            ("decode_errors", c.decode_errors),
            ("e2e_ok", m.ok + b.ok + s.ok),
            ("e2e_lost", m.lost + b.lost + s.lost),
            ("e2e_crc_error", m.crc_error + b.crc_error + s.crc_error),
            ("e2e_repeated", m.repeated + b.repeated + s.repeated),
            ("e2e_wrong_sequence", m.wrong_sequence + b.wrong_sequence + s.wrong_sequence),
            ("motor_cmd_timeout_cycles", m.timeout_cycles),
            ("brake_cmd_timeout_cycles", b.timeout_cycles),
            ("vcu_status_timeout_cycles", s.timeout_cycles),
            ("cmd_clamped", c.cmd_clamped),
            ("safe_state_entries", c.safe_state_entries),
            ("safe_entries_sequence", c.safe_entries_sequence),
            ("safe_entries_timeout", c.safe_entries_timeout),
            ("brake_timeout_releases", c.brake_timeout_releases),
            ("encode_errors", c.encode_errors),
        ]
    }
}
