//! The plant on the network: it plays the MCU, the BMS and the ESC.
//!
//! Each tick, in order:
//! 1. integrate the physics over `tick.dt` with the inputs held since the
//!    previous tick (nothing at tick 0 or `dt = 0`);
//! 2. read the received frames: `VCU_MotorCmd`, `VCU_BrakeCmd` and
//!    `VCU_Status`, each through its own E2E checker; anything else (unknown
//!    IDs, the plant's own IDs, other nodes' bench frames, wrong lengths,
//!    remote and error frames) is counted and ignored, and a frame the
//!    checker rejects never reaches the model; then the SecOC check
//!    ([`evsil_dbc::secoc`]): a command applies only once authenticated, a
//!    `VCU_Status` only once the `VCU_StatusAuth` after it verifies against it;
//! 3. apply the commands: the MCU's safe-torque-off policy ([`mcu`]) and the
//!    ESC's brake-timeout policy ([`esc`]);
//! 4. send `MCU_State`, `BMS_State`, `ESC_State` (E2E protected),
//!    `SIL_PlantTruth`, `SIL_PlantEnergy`, and on every 100th tick
//!    `SIL_PlantStats` and `SIL_PlantRejects`. The shell appends `SIL_Tick`.
//!
//! The three receivers are [`E2eReceiver`]s with the network's one policy
//! (after a timeout the next frame with a valid CRC re-synchronises, see
//! [`evsil_dbc::e2e`]). The capability is published rounded down to the LSB
//! of `MotorTorqueMaxDrive`, and the BMS power limits rounded down to whole
//! kW, so a VCU that asks for what it is shown is never clamped.

mod esc;
mod mcu;

use crate::config::PlantNodeConfig;
use crate::params::ParamError;
use crate::plant::{Plant, PlantInputs, PlantOutputs};
use esc::Esc;
use evsil_dbc::e2e::{E2eCounts, E2eReceiver, E2eSender};
use evsil_dbc::msg::{self, defs, val};
use evsil_dbc::network::{message_by_id, Side};
use evsil_dbc::node::{send, send_stats, stats_due, NodeStats, Reactions, RxCounts, TxCounts};
use evsil_dbc::secoc::{self, SecocConfig, SecocCounts, SecocReceiver, SecocVerdict};
use evsil_dbc::{CanFrame, FrameKind, MessageDef, Node, RxFrame, SignalDef, Tick};
use mcu::{Capability, Mcu, MotorCycle};
use std::time::Duration;

/// The MCU, BMS and ESC around a [`Plant`].
#[derive(Debug, Clone)]
pub struct PlantNode {
    plant: Plant,
    cfg: PlantNodeConfig,
    inputs: PlantInputs,
    outputs: PlantOutputs,
    motor_rx: E2eReceiver,
    brake_rx: E2eReceiver,
    status_rx: E2eReceiver,
    status_auth_rx: E2eReceiver,
    motor_sec: SecocReceiver,
    brake_sec: SecocReceiver,
    status_sec: SecocReceiver,
    /// The last `VCU_Status` that passed E2E, waiting for its `VCU_StatusAuth`.
    pending_status: Option<(CanFrame, msg::VcuStatus)>,
    mcu_tx: E2eSender,
    bms_tx: E2eSender,
    esc_tx: E2eSender,
    mcu: Mcu,
    esc: Esc,
    vcu_state: Option<val::VcuState>,
    now: Duration,
    rx_counts: RxCounts,
    tx_counts: TxCounts,
    reactions: Reactions,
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
        let sc = SecocConfig { timeout_cycles: cfg.e2e.timeout_cycles, ..cfg.secoc };
        let keys = &cfg.secoc_keys;
        let motor_sec = SecocReceiver::new(&secoc::MOTOR_CMD, keys, sc)?;
        let brake_sec = SecocReceiver::new(&secoc::BRAKE_CMD, keys, sc)?;
        let status_sec = SecocReceiver::new(&secoc::STATUS, keys, sc)?;
        Ok(Self {
            plant,
            inputs: PlantInputs::default(),
            outputs,
            motor_rx: E2eReceiver::new(&defs::VCU_MOTOR_CMD, cfg.e2e),
            brake_rx: E2eReceiver::new(&defs::VCU_BRAKE_CMD, cfg.e2e),
            status_rx: E2eReceiver::new(&defs::VCU_STATUS, cfg.e2e),
            status_auth_rx: E2eReceiver::new(&defs::VCU_STATUS_AUTH, cfg.e2e),
            motor_sec,
            brake_sec,
            status_sec,
            pending_status: None,
            mcu_tx: E2eSender::new(),
            bms_tx: E2eSender::new(),
            esc_tx: E2eSender::new(),
            mcu: Mcu::new(cfg.resume_valid_cycles),
            esc: Esc::new(cfg.standstill_mps),
            vcu_state: None,
            now: Duration::ZERO,
            rx_counts: RxCounts::default(),
            tx_counts: TxCounts::default(),
            reactions: Reactions::default(),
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
        self.mcu.state()
    }

    /// The last valid `VcuState` seen in `VCU_Status`.
    pub fn vcu_state(&self) -> Option<val::VcuState> {
        self.vcu_state
    }

    /// True while `VCU_BrakeCmd` is timed out.
    pub fn brake_timed_out(&self) -> bool {
        self.esc.timed_out()
    }

    /// The SecOC counts of the three authenticated messages, summed.
    pub fn secoc_counts(&self) -> SecocCounts {
        let mut sum = SecocCounts::default();
        for r in [&self.motor_sec, &self.brake_sec, &self.status_sec] {
            sum.add(&r.counts());
        }
        sum
    }

    /// The E2E counts of the four receive streams, summed.
    pub fn e2e_counts(&self) -> E2eCounts {
        let mut sum = E2eCounts::default();
        for r in [&self.motor_rx, &self.brake_rx, &self.status_rx, &self.status_auth_rx] {
            sum.add(&r.counts());
        }
        sum
    }

    /// The SecOC verdict of a frame (`Ok` unchecked when verification is off).
    fn verify(&mut self, s: Stream, authentic: &CanFrame, carrier: &CanFrame) -> SecocVerdict {
        if !self.cfg.secoc_verify {
            return SecocVerdict::Ok;
        }
        let rx = match s {
            Stream::Motor => &mut self.motor_sec,
            Stream::Brake => &mut self.brake_sec,
            Stream::Status => &mut self.status_sec,
        };
        rx.verify_pair(authentic, carrier)
    }

    /// Reads one frame into this cycle's `Received`.
    fn receive(&mut self, frame: &CanFrame, rx: &mut Received) {
        if frame.kind() == FrameKind::Error {
            self.rx_counts.error_frames += 1;
            return;
        }
        let id = frame.id();
        // Frames with a command ID go to their receiver whatever their kind or
        // length (a remote frame or a short one is MALFORMED there).
        // E2E first, then SecOC: only authenticated frames reach `rx`.
        if id == defs::VCU_MOTOR_CMD.id {
            match self.motor_rx.receive::<msg::VcuMotorCmd>(frame) {
                Ok(m) => match self.verify(Stream::Motor, frame, frame) {
                    SecocVerdict::Ok => rx.motor = Some(m),
                    _ => rx.motor_auth_failed = true,
                },
                Err(v) => rx.motor_sequence_error |= v.is_sequence_error(),
            }
        } else if id == defs::VCU_BRAKE_CMD.id {
            if let Ok(b) = self.brake_rx.receive::<msg::VcuBrakeCmd>(frame) {
                if self.verify(Stream::Brake, frame, frame) == SecocVerdict::Ok {
                    rx.brake = Some(b);
                }
            }
        } else if id == defs::VCU_STATUS.id {
            if let Ok(s) = self.status_rx.receive::<msg::VcuStatus>(frame) {
                // A status replaced before its authenticator came is unpaired.
                if self.pending_status.replace((*frame, s)).is_some() {
                    self.status_sec.unpaired();
                }
            }
        } else if id == defs::VCU_STATUS_AUTH.id {
            if self.status_auth_rx.receive::<msg::VcuStatusAuth>(frame).is_ok() {
                match self.pending_status.take() {
                    Some((authentic, s)) => {
                        if self.verify(Stream::Status, &authentic, frame) == SecocVerdict::Ok {
                            self.vcu_state = Some(s.vcu_state);
                        }
                    }
                    None => self.status_sec.unpaired(),
                }
            }
        } else {
            match message_by_id(id) {
                Some(d) if Side::of_message(d) == Some(Side::Plant) => self.rx_counts.own_id += 1,
                Some(_) => self.rx_counts.ignored += 1,
                None => self.rx_counts.unknown_id += 1,
            }
        }
    }

    /// The motor's capability now, and the clamp-count tolerance (one LSB of
    /// the published capability).
    fn capability(&self) -> Capability {
        let (drive_nm, regen_nm) = self.plant.torque_capability();
        let tolerance_nm = self.sigs.motor_torque_max_drive.map_or(2.0, |s| s.factor.abs());
        Capability { drive_nm, regen_nm, tolerance_nm }
    }

    fn emit(&mut self, tick: &Tick, tx: &mut Vec<CanFrame>) {
        let o = self.outputs;
        let g = self.sigs;
        let start = tx.len();
        let mcu = msg::McuState {
            mcu_state: self.mcu.reported_state(),
            motor_speed: sat(g.motor_speed, o.motor_speed_rpm),
            motor_torque: sat(g.motor_torque, o.motor_torque_nm),
            motor_torque_max_drive: floor_to(g.motor_torque_max_drive, o.motor_torque_max_drive_nm),
            motor_torque_max_regen: floor_to(g.motor_torque_max_regen, o.motor_torque_max_regen_nm),
            motor_power_elec: sat(g.motor_power_elec, o.motor_power_elec_kw),
            ..Default::default()
        };
        send("plant", &mcu, Some(&mut self.mcu_tx), tx, &mut self.tx_counts);
        let bms = msg::BmsState {
            bms_state: if o.soc_low { val::BmsState::SocLow } else { val::BmsState::Normal },
            pack_voltage: sat(g.pack_voltage, o.pack_voltage_v),
            pack_current: sat(g.pack_current, o.pack_current_a),
            pack_soc: sat(g.pack_soc, o.soc_pct),
            discharge_power_limit: floor_to(g.discharge_power_limit, o.discharge_limit_kw),
            charge_power_limit: floor_to(g.charge_power_limit, o.charge_limit_kw),
            ..Default::default()
        };
        send("plant", &bms, Some(&mut self.bms_tx), tx, &mut self.tx_counts);
        let esc = msg::EscState {
            vehicle_speed: sat(g.vehicle_speed, o.speed_kmh),
            hyd_brake_torque: sat(g.hyd_brake_torque, o.brake_torque_nm),
            ..Default::default()
        };
        send("plant", &esc, Some(&mut self.esc_tx), tx, &mut self.tx_counts);
        let truth = msg::SilPlantTruth {
            road_grade: sat(g.road_grade, o.grade_pct),
            distance: sat(g.distance, o.distance_m),
            vehicle_accel: sat(g.vehicle_accel, o.accel_mps2),
        };
        send("plant", &truth, None, tx, &mut self.tx_counts);
        let energy = msg::SilPlantEnergy {
            battery_energy_out: sat(g.battery_energy_out, o.energy.battery_out_wh),
            battery_energy_in: sat(g.battery_energy_in, o.energy.battery_in_wh),
        };
        send("plant", &energy, None, tx, &mut self.tx_counts);
        if stats_due(tick) {
            send_stats(
                "plant",
                Side::Plant,
                tick,
                start,
                &self.e2e_counts(),
                self.reactions.cmd_clamped,
                tx,
                &mut self.tx_counts,
            );
        }
    }
}

/// The three authenticated streams.
#[derive(Debug, Clone, Copy)]
enum Stream {
    Motor,
    Brake,
    Status,
}

/// What one tick's frames carried.
#[derive(Debug, Default)]
struct Received {
    motor: Option<msg::VcuMotorCmd>,
    motor_sequence_error: bool,
    motor_auth_failed: bool,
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
            self.plant.advance(start, tick.dt, &self.inputs);
        }
        self.now = tick.now;
        // 2. Frames.
        let mut received = Received::default();
        for f in rx {
            self.receive(&f.frame, &mut received);
        }
        let motor_cycle = self.motor_rx.end_cycle();
        let brake_cycle = self.brake_rx.end_cycle();
        let _ = self.status_rx.end_cycle();
        let _ = self.status_auth_rx.end_cycle();
        let motor_auth = self.motor_sec.end_cycle();
        let brake_auth = self.brake_sec.end_cycle();
        let _ = self.status_sec.end_cycle();
        // 3. Commands.
        let motor = MotorCycle {
            cmd: received.motor,
            sequence_error: received.motor_sequence_error,
            timed_out: motor_cycle.timed_out(),
            auth_failed: received.motor_auth_failed,
            auth_timed_out: motor_auth.timed_out && self.cfg.secoc_verify,
        };
        let cap = self.capability();
        let torque = self.mcu.step(&motor, cap, self.now, &mut self.reactions);
        let request = received.brake.map(|b| sat(self.sigs.hyd_brake_torque_req, b.hyd_brake_torque_req));
        let speed = self.plant.speed_mps();
        // No authenticated brake command for the timeout's cycles: a timeout.
        let brake_lost = brake_cycle.timed_out() || (brake_auth.timed_out && self.cfg.secoc_verify);
        let brake = self.esc.step(request, brake_lost, speed, self.now, &mut self.reactions);
        self.inputs = PlantInputs { motor_torque_cmd_nm: torque, brake_torque_req_nm: brake };
        self.outputs = self.plant.outputs(&self.inputs);
        // 4. Frames out.
        self.emit(tick, tx);
    }

    fn finished(&self) -> bool {
        let over = self.cfg.duration.is_some_and(|d| self.now >= d);
        over || (self.cfg.stop_at_soc_min && self.plant.soc_low())
    }

    fn stats(&self) -> NodeStats {
        let e2e = [&self.motor_rx, &self.brake_rx, &self.status_rx, &self.status_auth_rx]
            .into_iter()
            .map(|r| (r.def().name.to_string(), r.counts()))
            .collect();
        let secoc = [&self.motor_sec, &self.brake_sec, &self.status_sec]
            .into_iter()
            .map(|r| (r.profile().authentic.name.to_string(), r.counts()))
            .collect();
        NodeStats {
            e2e,
            secoc,
            rx: self.rx_counts,
            tx: self.tx_counts,
            reactions: self.reactions,
            ..NodeStats::default()
        }
    }
}
