//! The trace: one row per plant tick, pairing the plant state published at
//! tick k with the VCU's answer to it.
//!
//! The plant sends its frames of tick k, then `SIL_Tick(k)`; the VCU answers
//! with its frames of tick k before the plant's frames of tick k+1 (lockstep
//! guarantees it, real time nearly always). So on `SIL_Tick(k)` the latest
//! plant values are row k's plant part, and the VCU values current when
//! `SIL_Tick(k+1)` arrives (or the log ends) are row k's VCU part.
//!
//! Missing frames do not shift the pairing: a value that did not arrive for a
//! row is held from the last one that did (and the row says which messages
//! it missed). When a `SIL_Tick` itself is lost (its index jumps), the VCU
//! part of the open row is taken as it was when the plant's next tick began
//! (its first frame after the open `SIL_Tick`), i.e. before the VCU answered
//! the lost tick; the lost ticks get no row and are counted. If the next
//! `SIL_Tick` after a jump continues from before it, the jump was a stray or
//! forged frame: its row is dropped (counted as out of order) and the pairing
//! goes on as if it had never been there.
//!
//! Rows hold every value as an integer number of its signal's LSB (see
//! [`super::fixed`]): about 60 bytes a row, exact and reproducible.

use super::fixed::Fixed;
use super::frames::{classify, Classified, Decoded, FrameCounts};
use evsil_dbc::msg::{val, SilPlantRejects, SilPlantStats, SilVcuRejects, SilVcuStats};
use evsil_dbc::CanFrame;
use evsil_node::protocol::order::FOREIGN_CHANNEL;

/// LSB of each traced signal, as in `dbc/evsil.dbc` (a test checks them against the DBC).
pub mod scale {
    use super::Fixed;
    /// `SIL_Tick.TickIndex` to seconds: 10 ms per tick.
    pub const TIME_S: Fixed = Fixed::new(1, 2);
    /// `MCU_State.MotorSpeed`, rpm (offset -8000 = -2000 LSB).
    pub const MOTOR_SPEED_RPM: Fixed = Fixed::new(4, 0);
    /// `MCU_State.MotorTorque`, Nm at the motor shaft.
    pub const MOTOR_TORQUE_NM: Fixed = Fixed::new(5, 1);
    /// `MCU_State.MotorPowerElec`, kW.
    pub const MOTOR_POWER_KW: Fixed = Fixed::new(5, 1);
    /// `BMS_State.PackVoltage`, V.
    pub const PACK_VOLTAGE_V: Fixed = Fixed::new(25, 2);
    /// `BMS_State.PackCurrent`, A.
    pub const PACK_CURRENT_A: Fixed = Fixed::new(5, 1);
    /// `BMS_State.PackSoc`, %.
    pub const SOC_PCT: Fixed = Fixed::new(1, 1);
    /// `BMS_State.DischargePowerLimit` and `ChargePowerLimit`, kW.
    pub const POWER_LIMIT_KW: Fixed = Fixed::new(1, 0);
    /// `ESC_State.VehicleSpeed`, km/h.
    pub const VEHICLE_SPEED_KMH: Fixed = Fixed::new(1, 2);
    /// `ESC_State.HydBrakeTorque` and `VCU_BrakeCmd.HydBrakeTorqueReq`, Nm at the wheels.
    pub const HYD_BRAKE_NM: Fixed = Fixed::new(5, 1);
    /// `SIL_PlantTruth.RoadGrade`, %.
    pub const GRADE_PCT: Fixed = Fixed::new(1, 2);
    /// `SIL_PlantTruth.Distance`, m.
    pub const DISTANCE_M: Fixed = Fixed::new(1, 2);
    /// `SIL_PlantTruth.VehicleAccel`, m/s^2.
    pub const ACCEL_MPS2: Fixed = Fixed::new(1, 3);
    /// `SIL_PlantEnergy.BatteryEnergyOut` and `BatteryEnergyIn`, Wh.
    pub const ENERGY_WH: Fixed = Fixed::new(1, 2);
    /// `VCU_MotorCmd.MotorTorqueReq`, Nm at the motor shaft.
    pub const TORQUE_REQ_NM: Fixed = Fixed::new(1, 1);
    /// `VCU_Status.ThrottlePedal` and `BrakePedal`, %.
    pub const PEDAL_PCT: Fixed = Fixed::new(1, 1);
    /// `VCU_Status.TargetSpeed`, km/h.
    pub const TARGET_SPEED_KMH: Fixed = Fixed::new(1, 2);
}

/// The messages a row is built from, one bit each.
pub mod msg_bit {
    /// `MCU_State`.
    pub const MCU: u8 = 1 << 0;
    /// `BMS_State`.
    pub const BMS: u8 = 1 << 1;
    /// `ESC_State`.
    pub const ESC: u8 = 1 << 2;
    /// `SIL_PlantTruth`.
    pub const TRUTH: u8 = 1 << 3;
    /// `SIL_PlantEnergy`.
    pub const ENERGY: u8 = 1 << 4;
    /// `VCU_MotorCmd`.
    pub const MOTOR_CMD: u8 = 1 << 5;
    /// `VCU_BrakeCmd`.
    pub const BRAKE_CMD: u8 = 1 << 6;
    /// `VCU_Status`.
    pub const STATUS: u8 = 1 << 7;
    /// The plant's per-tick messages.
    pub const PLANT: u8 = MCU | BMS | ESC | TRUTH | ENERGY;
    /// The VCU's per-tick messages.
    pub const VCU: u8 = MOTOR_CMD | BRAKE_CMD | STATUS;
    /// Bit and DBC name, in trace order.
    pub const NAMES: [(u8, &str); 8] = [
        (MCU, "MCU_State"),
        (BMS, "BMS_State"),
        (ESC, "ESC_State"),
        (TRUTH, "SIL_PlantTruth"),
        (ENERGY, "SIL_PlantEnergy"),
        (MOTOR_CMD, "VCU_MotorCmd"),
        (BRAKE_CMD, "VCU_BrakeCmd"),
        (STATUS, "VCU_Status"),
    ];
}

/// The `VCU_Status` fault flags, in DBC order (bit i of [`VcuSample::faults`]).
pub const FAULT_NAMES: [&str; 8] = [
    "FaultMcuTimeout",
    "FaultBmsTimeout",
    "FaultEscTimeout",
    "FaultE2eCrc",
    "FaultE2eSequence",
    "FaultSocLow",
    "FaultDischargeLimit",
    "FaultMcuSafeOff",
];

fn fit<T: TryFrom<i64> + Default>(counts: i64) -> T {
    // Decoded values always fit their field (sized to the signal's bits).
    T::try_from(counts).unwrap_or_default()
}

/// The plant's values of one tick, in LSB counts (see [`scale`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PlantSample {
    /// `McuState` raw value.
    pub mcu_state: u8,
    /// `BmsState` raw value.
    pub bms_state: u8,
    /// Discharge power limit, LSB.
    pub discharge_limit: u8,
    /// Charge power limit, LSB.
    pub charge_limit: u8,
    /// Motor speed, LSB.
    pub motor_speed: i16,
    /// Actual motor torque, LSB.
    pub motor_torque: i16,
    /// Electrical motor power, LSB.
    pub motor_power: i16,
    /// Pack current, LSB.
    pub pack_current: i16,
    /// Pack voltage, LSB.
    pub pack_voltage: u16,
    /// State of charge, LSB.
    pub soc: u16,
    /// Vehicle speed, LSB.
    pub vehicle_speed: i16,
    /// Actual hydraulic brake torque, LSB.
    pub hyd_brake: u16,
    /// Road grade, LSB.
    pub grade: i16,
    /// Acceleration, LSB.
    pub accel: i16,
    /// Distance, LSB.
    pub distance: u32,
    /// Battery energy out, LSB.
    pub energy_out: u32,
    /// Battery energy in, LSB.
    pub energy_in: u32,
}

/// The VCU's answer to one tick, in LSB counts (see [`scale`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct VcuSample {
    /// `VcuState` raw value.
    pub vcu_state: u8,
    /// `MotorMode` raw value.
    pub motor_mode: u8,
    /// Active fault flags, bit i = [`FAULT_NAMES`]\[i\].
    pub faults: u8,
    /// Motor torque request, LSB.
    pub torque_req: i16,
    /// Hydraulic brake request, LSB.
    pub hyd_brake_req: u16,
    /// Throttle pedal, LSB.
    pub throttle: u16,
    /// Brake pedal, LSB.
    pub brake: u16,
    /// Target speed, LSB.
    pub target_speed: u16,
}

/// One row of the trace.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TraceRow {
    /// `SIL_Tick.TickIndex`.
    pub tick: u32,
    /// Messages received for this row ([`msg_bit`]): plant ones since the previous
    /// `SIL_Tick`, VCU ones between this row's `SIL_Tick` and the next.
    pub received: u8,
    /// Messages received at least once by the time the row closed; the others'
    /// values are unknown (empty in the CSV).
    pub known: u8,
    /// Plant part.
    pub plant: PlantSample,
    /// VCU part.
    pub vcu: VcuSample,
}

impl TraceRow {
    fn known(&self, bit: u8, f: Fixed, counts: i64) -> Option<f64> {
        (self.known & bit != 0).then(|| f.phys(counts))
    }

    /// Scenario time of the tick, s.
    pub fn time_s(&self) -> f64 {
        scale::TIME_S.phys(i64::from(self.tick))
    }
    /// Vehicle speed, km/h.
    pub fn speed_kmh(&self) -> Option<f64> {
        self.known(msg_bit::ESC, scale::VEHICLE_SPEED_KMH, i64::from(self.plant.vehicle_speed))
    }
    /// Drive-cycle target speed the VCU reports, km/h.
    pub fn target_speed_kmh(&self) -> Option<f64> {
        self.known(msg_bit::STATUS, scale::TARGET_SPEED_KMH, i64::from(self.vcu.target_speed))
    }
    /// Throttle pedal, %.
    pub fn throttle_pct(&self) -> Option<f64> {
        self.known(msg_bit::STATUS, scale::PEDAL_PCT, i64::from(self.vcu.throttle))
    }
    /// Brake pedal, %.
    pub fn brake_pct(&self) -> Option<f64> {
        self.known(msg_bit::STATUS, scale::PEDAL_PCT, i64::from(self.vcu.brake))
    }
    /// Motor torque request, Nm at the shaft.
    pub fn torque_req_nm(&self) -> Option<f64> {
        self.known(msg_bit::MOTOR_CMD, scale::TORQUE_REQ_NM, i64::from(self.vcu.torque_req))
    }
    /// Actual motor torque, Nm at the shaft.
    pub fn torque_nm(&self) -> Option<f64> {
        self.known(msg_bit::MCU, scale::MOTOR_TORQUE_NM, i64::from(self.plant.motor_torque))
    }
    /// Driving part of the actual motor torque, Nm at the shaft (>= 0).
    pub fn torque_drive_nm(&self) -> Option<f64> {
        self.known(msg_bit::MCU, scale::MOTOR_TORQUE_NM, i64::from(self.plant.motor_torque).max(0))
    }
    /// Regenerating part of the actual motor torque, as a magnitude, Nm at the shaft (>= 0).
    pub fn torque_regen_nm(&self) -> Option<f64> {
        self.known(msg_bit::MCU, scale::MOTOR_TORQUE_NM, (-i64::from(self.plant.motor_torque)).max(0))
    }
    /// Hydraulic brake request, Nm summed over the wheels.
    pub fn hyd_brake_req_nm(&self) -> Option<f64> {
        self.known(msg_bit::BRAKE_CMD, scale::HYD_BRAKE_NM, i64::from(self.vcu.hyd_brake_req))
    }
    /// Actual hydraulic brake torque, Nm summed over the wheels.
    pub fn hyd_brake_nm(&self) -> Option<f64> {
        self.known(msg_bit::ESC, scale::HYD_BRAKE_NM, i64::from(self.plant.hyd_brake))
    }
    /// Pack voltage, V.
    pub fn pack_voltage_v(&self) -> Option<f64> {
        self.known(msg_bit::BMS, scale::PACK_VOLTAGE_V, i64::from(self.plant.pack_voltage))
    }
    /// Pack current, A (positive discharges).
    pub fn pack_current_a(&self) -> Option<f64> {
        self.known(msg_bit::BMS, scale::PACK_CURRENT_A, i64::from(self.plant.pack_current))
    }
    /// State of charge, %.
    pub fn soc_pct(&self) -> Option<f64> {
        self.known(msg_bit::BMS, scale::SOC_PCT, i64::from(self.plant.soc))
    }
    /// Distance since the start, m.
    pub fn distance_m(&self) -> Option<f64> {
        self.known(msg_bit::TRUTH, scale::DISTANCE_M, i64::from(self.plant.distance))
    }
    /// Battery energy delivered since the start, Wh.
    pub fn energy_out_wh(&self) -> Option<f64> {
        self.known(msg_bit::ENERGY, scale::ENERGY_WH, i64::from(self.plant.energy_out))
    }
    /// Battery energy taken up since the start, Wh.
    pub fn energy_in_wh(&self) -> Option<f64> {
        self.known(msg_bit::ENERGY, scale::ENERGY_WH, i64::from(self.plant.energy_in))
    }
    /// Names of the active VCU fault flags.
    pub fn faults(&self) -> impl Iterator<Item = &'static str> + '_ {
        FAULT_NAMES.iter().enumerate().filter(|(i, _)| self.vcu.faults & (1 << i) != 0).map(|(_, n)| *n)
    }
    /// `VcuState` name.
    pub fn vcu_state(&self) -> Option<&'static str> {
        (self.known & msg_bit::STATUS != 0)
            .then(|| val::VcuState::from_raw(u64::from(self.vcu.vcu_state)).map(|v| v.name()))
            .flatten()
    }
    /// `McuState` name.
    pub fn mcu_state(&self) -> Option<&'static str> {
        (self.known & msg_bit::MCU != 0)
            .then(|| val::McuState::from_raw(u64::from(self.plant.mcu_state)).map(|v| v.name()))
            .flatten()
    }
    /// `BmsState` name.
    pub fn bms_state(&self) -> Option<&'static str> {
        (self.known & msg_bit::BMS != 0)
            .then(|| val::BmsState::from_raw(u64::from(self.plant.bms_state)).map(|v| v.name()))
            .flatten()
    }
    /// `MotorMode` name.
    pub fn motor_mode(&self) -> Option<&'static str> {
        (self.known & msg_bit::MOTOR_CMD != 0)
            .then(|| val::MotorMode::from_raw(u64::from(self.vcu.motor_mode)).map(|v| v.name()))
            .flatten()
    }
    /// Names of the messages that did not arrive for this row.
    pub fn missing(&self) -> impl Iterator<Item = &'static str> + '_ {
        msg_bit::NAMES.iter().filter(|(b, _)| self.received & b == 0).map(|(_, n)| *n)
    }
}

/// `SIL_Tick` bookkeeping.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TickStats {
    /// Tick indices skipped between consecutive `SIL_Tick` frames (lost tick markers).
    pub missing: u64,
    /// `SIL_Tick` frames out of sequence (repeated, replayed or forged); ignored. An index that
    /// did not advance, or a jump ahead that the next `SIL_Tick` did not continue.
    pub out_of_order: u64,
    /// A `SIL_Tick` with `TickEnd = 1` was logged: the scenario ran to its end.
    pub end_seen: bool,
    /// Rows whose VCU part is entirely held from an earlier tick (no VCU frame answered the tick).
    pub unanswered: u64,
}

/// The nodes' own counters as last seen on the bus (1 Hz SIL_ frames), for
/// runs where a node wrote no report.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct InLogStats {
    /// Last `SIL_PlantStats`.
    pub plant_stats: Option<SilPlantStats>,
    /// Last `SIL_PlantRejects`.
    pub plant_rejects: Option<SilPlantRejects>,
    /// Last `SIL_VcuStats`.
    pub vcu_stats: Option<SilVcuStats>,
    /// Last `SIL_VcuRejects`.
    pub vcu_rejects: Option<SilVcuRejects>,
}

/// The built trace and what was counted on the way.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    /// One row per plant tick, in tick order.
    pub rows: Vec<TraceRow>,
    /// How the frames sorted out.
    pub frames: FrameCounts,
    /// Tick marker bookkeeping.
    pub ticks: TickStats,
    /// Node counters seen on the bus.
    pub in_log: InLogStats,
}

/// VCU values and their bookkeeping at one moment.
#[derive(Debug, Clone, Copy, Default)]
struct VcuSnapshot {
    sample: VcuSample,
    received: u8,
    known: u8,
}

/// Builds the trace one frame at a time, in recording order. Memory: one
/// [`TraceRow`] per tick, nothing per frame.
#[derive(Debug, Default)]
pub struct TraceBuilder {
    plant: PlantSample,
    vcu: VcuSample,
    known: u8,
    plant_received: u8,
    vcu_received: u8,
    /// The row of the last `SIL_Tick`, waiting for the VCU's answer.
    open: Option<TraceRow>,
    /// VCU values when the plant began its next tick after `open`.
    vcu_at_next_tick: Option<VcuSnapshot>,
    last_tick: Option<u32>,
    /// Set while the open row's tick jumped ahead: the jump to confirm.
    jump: Option<Jump>,
    /// The run's session: `SIL_Tick`s of another are not the run's.
    session: Option<evsil_node::protocol::Session>,
    out: Trace,
}

/// A forward jump of the tick index, kept until the next `SIL_Tick` confirms it.
#[derive(Debug, Clone, Copy)]
struct Jump {
    /// The tick before the jump.
    from: u32,
    /// Ticks the jump skipped.
    skipped: u64,
    /// `end_seen` before the jump.
    end_seen: bool,
}

impl TraceBuilder {
    /// An empty builder.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty builder with room for `ticks` rows.
    pub fn with_capacity(ticks: usize) -> Self {
        let mut b = Self::default();
        b.out.rows.reserve(ticks);
        b
    }

    /// Only `SIL_Tick`s of this session cut the trace into ticks (others are
    /// counted as outside the run).
    pub fn session(mut self, session: Option<evsil_node::protocol::Session>) -> Self {
        self.session = session;
        self
    }

    /// Counts a frame of a sender outside the run (the lockstep log's
    /// `foreign` channel), which is not analysed.
    pub fn outside_run(&mut self) {
        self.out.frames.outside_run += 1;
    }

    /// Takes the next frame of a log as it was logged: on the lockstep log's
    /// `foreign` channel ([`FOREIGN_CHANNEL`]) it is counted as outside the
    /// run, on any other it is the run's ([`TraceBuilder::push`]). The one
    /// rule for a log read back ([`crate::read_log`]) and one being written
    /// (`evsil run`'s log, which builds the trace as it writes).
    pub fn push_logged(&mut self, interface: &str, frame: &CanFrame) {
        if interface == FOREIGN_CHANNEL {
            self.outside_run();
        } else {
            self.push(frame);
        }
    }

    /// Takes the next recorded frame.
    pub fn push(&mut self, frame: &CanFrame) {
        let c = classify(frame);
        if let (Classified::Message(_, Decoded::Tick(t)), Some(s)) = (&c, self.session) {
            if t.tick_session != s.0 {
                self.outside_run();
                return;
            }
        }
        self.out.frames.count(&c);
        if let Classified::Message(_, m) = c {
            self.take(m);
        }
    }

    fn vcu_snapshot(&self) -> VcuSnapshot {
        VcuSnapshot { sample: self.vcu, received: self.vcu_received, known: self.known & msg_bit::VCU }
    }

    fn plant_frame(&mut self, bit: u8) {
        if self.open.is_some() && self.vcu_at_next_tick.is_none() {
            self.vcu_at_next_tick = Some(self.vcu_snapshot());
        }
        self.plant_received |= bit;
        self.known |= bit;
    }

    fn vcu_frame(&mut self, bit: u8) {
        self.vcu_received |= bit;
        self.known |= bit;
    }

    fn take(&mut self, m: Decoded) {
        use scale::*;
        match m {
            Decoded::Mcu(m) => {
                self.plant_frame(msg_bit::MCU);
                let p = &mut self.plant;
                p.mcu_state = fit(m.mcu_state.raw() as i64);
                p.motor_speed = fit(MOTOR_SPEED_RPM.counts(m.motor_speed));
                p.motor_torque = fit(MOTOR_TORQUE_NM.counts(m.motor_torque));
                p.motor_power = fit(MOTOR_POWER_KW.counts(m.motor_power_elec));
            }
            Decoded::Bms(m) => {
                self.plant_frame(msg_bit::BMS);
                let p = &mut self.plant;
                p.bms_state = fit(m.bms_state.raw() as i64);
                p.pack_voltage = fit(PACK_VOLTAGE_V.counts(m.pack_voltage));
                p.pack_current = fit(PACK_CURRENT_A.counts(m.pack_current));
                p.soc = fit(SOC_PCT.counts(m.pack_soc));
                p.discharge_limit = fit(POWER_LIMIT_KW.counts(m.discharge_power_limit));
                p.charge_limit = fit(POWER_LIMIT_KW.counts(m.charge_power_limit));
            }
            Decoded::Esc(m) => {
                self.plant_frame(msg_bit::ESC);
                self.plant.vehicle_speed = fit(VEHICLE_SPEED_KMH.counts(m.vehicle_speed));
                self.plant.hyd_brake = fit(HYD_BRAKE_NM.counts(m.hyd_brake_torque));
            }
            Decoded::Truth(m) => {
                self.plant_frame(msg_bit::TRUTH);
                self.plant.grade = fit(GRADE_PCT.counts(m.road_grade));
                self.plant.distance = fit(DISTANCE_M.counts(m.distance));
                self.plant.accel = fit(ACCEL_MPS2.counts(m.vehicle_accel));
            }
            Decoded::Energy(m) => {
                self.plant_frame(msg_bit::ENERGY);
                self.plant.energy_out = fit(ENERGY_WH.counts(m.battery_energy_out));
                self.plant.energy_in = fit(ENERGY_WH.counts(m.battery_energy_in));
            }
            Decoded::PlantStats(m) => {
                self.plant_frame(0);
                self.out.in_log.plant_stats = Some(m);
            }
            Decoded::PlantRejects(m) => {
                self.plant_frame(0);
                self.out.in_log.plant_rejects = Some(m);
            }
            Decoded::Tick(t) => self.tick(t.tick_index, t.tick_end),
            Decoded::MotorCmd(m) => {
                self.vcu_frame(msg_bit::MOTOR_CMD);
                self.vcu.motor_mode = fit(m.motor_mode.raw() as i64);
                self.vcu.torque_req = fit(TORQUE_REQ_NM.counts(m.motor_torque_req));
            }
            Decoded::BrakeCmd(m) => {
                self.vcu_frame(msg_bit::BRAKE_CMD);
                self.vcu.hyd_brake_req = fit(HYD_BRAKE_NM.counts(m.hyd_brake_torque_req));
            }
            Decoded::Status(m) => {
                self.vcu_frame(msg_bit::STATUS);
                let v = &mut self.vcu;
                v.vcu_state = fit(m.vcu_state.raw() as i64);
                v.throttle = fit(PEDAL_PCT.counts(m.throttle_pedal));
                v.brake = fit(PEDAL_PCT.counts(m.brake_pedal));
                v.target_speed = fit(TARGET_SPEED_KMH.counts(m.target_speed));
                let flags = [
                    m.fault_mcu_timeout,
                    m.fault_bms_timeout,
                    m.fault_esc_timeout,
                    m.fault_e2e_crc,
                    m.fault_e2e_sequence,
                    m.fault_soc_low,
                    m.fault_discharge_limit,
                    m.fault_mcu_safe_off,
                ];
                v.faults = flags.iter().enumerate().fold(0u8, |acc, (i, &on)| acc | (u8::from(on) << i));
            }
            Decoded::VcuStats(m) => self.out.in_log.vcu_stats = Some(m),
            Decoded::VcuRejects(m) => self.out.in_log.vcu_rejects = Some(m),
            // The SecOC authenticator of the VCU_Status before it: no signal of the trace.
            Decoded::TickAck(_) | Decoded::StatusAuth(_) => {}
        }
    }

    fn close_open_row(&mut self, answer: VcuSnapshot) {
        if let Some(mut row) = self.open.take() {
            row.vcu = answer.sample;
            row.received |= answer.received;
            row.known |= answer.known;
            if answer.received == 0 {
                self.out.ticks.unanswered += 1;
            }
            self.out.rows.push(row);
        }
    }

    /// The open row came from a `SIL_Tick` that jumped ahead, and the plant's
    /// next tick continues from before the jump: the jump was a stray or
    /// forged frame. Drop its row and reopen the row it closed, whose VCU
    /// answer may have come after it.
    fn retract_jump(&mut self, jump: Jump) {
        if let Some(forged) = self.open.take() {
            self.plant_received |= forged.received & msg_bit::PLANT;
        }
        self.out.ticks.missing = self.out.ticks.missing.saturating_sub(jump.skipped);
        self.out.ticks.out_of_order += 1;
        self.out.ticks.end_seen = jump.end_seen;
        self.last_tick = Some(jump.from);
        if self.out.rows.last().is_some_and(|r| r.tick == jump.from) {
            if let Some(mut row) = self.out.rows.pop() {
                if row.received & msg_bit::VCU == 0 {
                    self.out.ticks.unanswered = self.out.ticks.unanswered.saturating_sub(1);
                }
                self.vcu_received |= row.received & msg_bit::VCU;
                row.received &= !msg_bit::VCU;
                row.known &= !msg_bit::VCU;
                self.open = Some(row);
            }
        }
    }

    fn tick(&mut self, index: u32, end: bool) {
        if let Some(jump) = self.jump.take() {
            if jump.from.checked_add(1) == Some(index) {
                self.retract_jump(jump);
            }
        }
        let lost = match self.last_tick {
            Some(last) if index <= last => {
                self.out.ticks.out_of_order += 1;
                return;
            }
            Some(last) => u64::from(index - last - 1),
            None => 0,
        };
        self.out.ticks.missing += lost;
        if let (Some(from), true) = (self.last_tick, lost > 0) {
            self.jump = Some(Jump { from, skipped: lost, end_seen: self.out.ticks.end_seen });
        }
        let answer = match (lost, self.vcu_at_next_tick) {
            (0, _) | (_, None) => self.vcu_snapshot(),
            (_, Some(at_next)) => at_next,
        };
        self.close_open_row(answer);
        self.open = Some(TraceRow {
            tick: index,
            received: self.plant_received,
            known: self.known & msg_bit::PLANT,
            plant: self.plant,
            vcu: VcuSample::default(),
        });
        self.last_tick = Some(index);
        self.out.ticks.end_seen |= end;
        self.plant_received = 0;
        self.vcu_received = 0;
        self.vcu_at_next_tick = None;
    }

    /// Ends the log: closes the open row with the VCU values current now.
    pub fn finish(mut self) -> Trace {
        let answer = self.vcu_snapshot();
        self.close_open_row(answer);
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use evsil_dbc::msg::defs;
    use evsil_dbc::MessageDef;

    #[test]
    fn scales_match_the_dbc() {
        let cases: [(&MessageDef, &str, Fixed); 19] = [
            (&defs::MCU_STATE, "MotorSpeed", scale::MOTOR_SPEED_RPM),
            (&defs::MCU_STATE, "MotorTorque", scale::MOTOR_TORQUE_NM),
            (&defs::MCU_STATE, "MotorPowerElec", scale::MOTOR_POWER_KW),
            (&defs::BMS_STATE, "PackVoltage", scale::PACK_VOLTAGE_V),
            (&defs::BMS_STATE, "PackCurrent", scale::PACK_CURRENT_A),
            (&defs::BMS_STATE, "PackSoc", scale::SOC_PCT),
            (&defs::BMS_STATE, "DischargePowerLimit", scale::POWER_LIMIT_KW),
            (&defs::BMS_STATE, "ChargePowerLimit", scale::POWER_LIMIT_KW),
            (&defs::ESC_STATE, "VehicleSpeed", scale::VEHICLE_SPEED_KMH),
            (&defs::ESC_STATE, "HydBrakeTorque", scale::HYD_BRAKE_NM),
            (&defs::SIL_PLANT_TRUTH, "RoadGrade", scale::GRADE_PCT),
            (&defs::SIL_PLANT_TRUTH, "Distance", scale::DISTANCE_M),
            (&defs::SIL_PLANT_TRUTH, "VehicleAccel", scale::ACCEL_MPS2),
            (&defs::SIL_PLANT_ENERGY, "BatteryEnergyOut", scale::ENERGY_WH),
            (&defs::SIL_PLANT_ENERGY, "BatteryEnergyIn", scale::ENERGY_WH),
            (&defs::VCU_MOTOR_CMD, "MotorTorqueReq", scale::TORQUE_REQ_NM),
            (&defs::VCU_BRAKE_CMD, "HydBrakeTorqueReq", scale::HYD_BRAKE_NM),
            (&defs::VCU_STATUS, "ThrottlePedal", scale::PEDAL_PCT),
            (&defs::VCU_STATUS, "TargetSpeed", scale::TARGET_SPEED_KMH),
        ];
        for (def, name, f) in cases {
            let Some(sig) = def.signal(name) else { panic!("{}.{name} is not in the DBC", def.name) };
            assert!(
                (f.lsb() - sig.factor).abs() < 1e-12,
                "{name}: LSB {} vs DBC factor {}",
                f.lsb(),
                sig.factor
            );
            let offset_lsb = sig.offset / sig.factor;
            assert_eq!(offset_lsb, offset_lsb.round(), "{name}: offset is not a whole number of LSB");
        }
        let Some(brake) = defs::VCU_STATUS.signal("BrakePedal") else { panic!("BrakePedal") };
        assert_eq!(brake.factor, scale::PEDAL_PCT.lsb());
        let flags: Vec<&str> =
            defs::VCU_STATUS.signals.iter().filter(|s| s.name.starts_with("Fault")).map(|s| s.name).collect();
        assert_eq!(flags, FAULT_NAMES, "fault flags and their order follow the DBC");
        assert!(std::mem::size_of::<TraceRow>() <= 64, "{} bytes a row", std::mem::size_of::<TraceRow>());
    }
}
