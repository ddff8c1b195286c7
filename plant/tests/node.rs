//! The plant node on the wire: frames that decode to the model's values, the
//! MCU's safe torque off, E2E rejections, clamping, the ESC's brake-timeout
//! policy, and garbage that is counted and ignored.

use evsil_dbc::e2e::{protect_with_counter, E2eConfig, E2eReceiver, E2eSender, FrameVerdict};
use evsil_dbc::msg::{self, defs, val};
use evsil_dbc::secoc::{self, KeySet, SecocSender};
use evsil_dbc::{CanFrame, CanId, Message, Node, RxFrame, Tick, Timestamp};
use evsil_plant::{PlantNode, PlantNodeConfig, PlantParams, Road};
use proptest::prelude::*;
use std::time::Duration;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn rx(frame: CanFrame) -> RxFrame {
    RxFrame::new(Timestamp(0), frame)
}

/// A VCU stand-in: E2E-protected, SecOC-authenticated commands (the
/// insecure default keys) with running counters.
struct Vcu {
    motor: E2eSender,
    brake: E2eSender,
    status: E2eSender,
    status_auth: E2eSender,
    motor_sec: SecocSender,
    brake_sec: SecocSender,
    status_sec: SecocSender,
}

fn default_keys() -> KeySet {
    KeySet::insecure_default(&[0xA0, 0xA1, 0xA2])
}

impl Vcu {
    fn new() -> Self {
        let k = default_keys();
        let sender = |p| match SecocSender::new(p, &k) {
            Ok(s) => s,
            Err(e) => panic!("SecOC sender: {e}"),
        };
        Self {
            motor: E2eSender::new(),
            brake: E2eSender::new(),
            status: E2eSender::new(),
            status_auth: E2eSender::new(),
            motor_sec: sender(&secoc::MOTOR_CMD),
            brake_sec: sender(&secoc::BRAKE_CMD),
            status_sec: sender(&secoc::STATUS),
        }
    }

    /// A motor command with valid E2E but no authenticator (a spoofer without the key).
    fn motor_cmd_unauthenticated(
        &mut self,
        mode: val::MotorMode,
        torque: f64,
    ) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let mut f =
            msg::VcuMotorCmd { motor_mode: mode, motor_torque_req: torque, ..Default::default() }.encode()?;
        self.motor.protect(&defs::VCU_MOTOR_CMD, &mut f)?;
        Ok(f)
    }

    fn status_auth(&mut self, status: &CanFrame) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let mut a = msg::VcuStatusAuth::default().encode()?;
        self.status_auth.protect(&defs::VCU_STATUS_AUTH, &mut a)?;
        self.status_sec.authenticate_into(status, &mut a)?;
        Ok(a)
    }

    fn motor_cmd(
        &mut self,
        mode: val::MotorMode,
        torque: f64,
    ) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let mut f =
            msg::VcuMotorCmd { motor_mode: mode, motor_torque_req: torque, ..Default::default() }.encode()?;
        self.motor.protect(&defs::VCU_MOTOR_CMD, &mut f)?;
        self.motor_sec.authenticate(&mut f)?;
        Ok(f)
    }

    fn brake_cmd(&mut self, torque: f64) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let mut f = msg::VcuBrakeCmd { hyd_brake_torque_req: torque, ..Default::default() }.encode()?;
        self.brake.protect(&defs::VCU_BRAKE_CMD, &mut f)?;
        self.brake_sec.authenticate(&mut f)?;
        Ok(f)
    }

    fn status(&mut self) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let mut f = msg::VcuStatus { vcu_state: val::VcuState::Drive, ..Default::default() }.encode()?;
        self.status.protect(&defs::VCU_STATUS, &mut f)?;
        Ok(f)
    }

    /// One tick's worth of commands.
    fn all(&mut self, torque: f64, brake: f64) -> Result<Vec<RxFrame>, Box<dyn std::error::Error>> {
        let status = self.status()?;
        Ok(vec![
            rx(self.motor_cmd(val::MotorMode::Drive, torque)?),
            rx(self.brake_cmd(brake)?),
            rx(status),
            rx(self.status_auth(&status)?),
        ])
    }
}

/// A node and its tick counter.
struct Bench {
    node: PlantNode,
    index: u64,
    sent: u64,
}

impl Bench {
    fn new(cfg: PlantNodeConfig) -> Result<Self, Box<dyn std::error::Error>> {
        Ok(Self { node: PlantNode::new(cfg)?, index: 0, sent: 0 })
    }

    fn default_at(speed_mps: f64) -> Result<Self, Box<dyn std::error::Error>> {
        let params = PlantParams::seed_default_with(&"SOCIni = 90".parse()?)?;
        let mut b = Self::new(PlantNodeConfig::new(params, Road::flat()))?;
        b.node.plant_mut().set_speed(speed_mps);
        Ok(b)
    }

    fn tick(&mut self, frames: &[RxFrame]) -> Vec<CanFrame> {
        let mut t = Tick::nominal(self.index);
        t.frames_sent = self.sent;
        t.frames_received = 7;
        t.deadline_misses = 3;
        let mut tx = Vec::new();
        self.node.tick(&t, frames, &mut tx);
        self.index += 1;
        self.sent += tx.len() as u64;
        tx
    }
}

fn find<M: Message>(tx: &[CanFrame]) -> Result<M, Box<dyn std::error::Error>> {
    let f = tx.iter().find(|f| f.id() == M::DEF.id).ok_or(format!("no {} sent", M::DEF.name))?;
    Ok(M::decode(f)?)
}

fn mcu(tx: &[CanFrame]) -> Result<msg::McuState, Box<dyn std::error::Error>> {
    find::<msg::McuState>(tx)
}

fn counter(node: &PlantNode, name: &str) -> u64 {
    node.stats().counters().iter().find(|(n, _)| *n == name).map_or(u64::MAX, |(_, v)| *v)
}

#[test]
fn frames_decode_to_the_model_values_within_an_lsb() -> TestResult {
    let mut b = Bench::default_at(15.0)?;
    let mut vcu = Vcu::new();
    let mut checkers = [
        E2eReceiver::new(&defs::MCU_STATE, E2eConfig::default()),
        E2eReceiver::new(&defs::BMS_STATE, E2eConfig::default()),
        E2eReceiver::new(&defs::ESC_STATE, E2eConfig::default()),
    ];
    for k in 0..150 {
        let tx = b.tick(&vcu.all(120.0, 300.0)?);
        let ids: Vec<CanId> = tx.iter().map(|f| f.id()).collect();
        let mut want = vec![
            defs::MCU_STATE.id,
            defs::BMS_STATE.id,
            defs::ESC_STATE.id,
            defs::SIL_PLANT_TRUTH.id,
            defs::SIL_PLANT_ENERGY.id,
        ];
        if k % 100 == 0 {
            want.extend([defs::SIL_PLANT_STATS.id, defs::SIL_PLANT_REJECTS.id]);
        }
        assert_eq!(ids, want, "tick {k}: frames and their order");
        for (c, f) in checkers.iter_mut().zip(&tx) {
            assert_eq!(c.check(f), FrameVerdict::Ok, "tick {k}: {} fails its E2E check", c.def().name);
        }
        let o = *b.node.outputs();
        let m = mcu(&tx)?;
        let bms = find::<msg::BmsState>(&tx)?;
        let esc = find::<msg::EscState>(&tx)?;
        let truth = find::<msg::SilPlantTruth>(&tx)?;
        let energy = find::<msg::SilPlantEnergy>(&tx)?;
        let near = |got: f64, want: f64, lsb: f64, what: &str| {
            assert!((got - want).abs() <= lsb / 2.0 + 1e-9, "tick {k}: {what}: frame {got}, model {want}");
        };
        assert_eq!(m.mcu_state, val::McuState::Run);
        near(m.motor_speed, o.motor_speed_rpm, 4.0, "MotorSpeed");
        near(m.motor_torque, o.motor_torque_nm, 0.5, "MotorTorque");
        near(m.motor_power_elec, o.motor_power_elec_kw, 0.5, "MotorPowerElec");
        // Capabilities are rounded down: never above the model, less than an LSB below.
        for (got, want) in [
            (m.motor_torque_max_drive, o.motor_torque_max_drive_nm),
            (m.motor_torque_max_regen, o.motor_torque_max_regen_nm),
        ] {
            let want = want.min(510.0);
            assert!(got <= want + 1e-9 && want - got < 2.0, "tick {k}: capability {got} for {want}");
        }
        near(bms.pack_voltage, o.pack_voltage_v, 0.25, "PackVoltage");
        near(bms.pack_current, o.pack_current_a, 0.5, "PackCurrent");
        near(bms.pack_soc, o.soc_pct, 0.1, "PackSoc");
        assert!(bms.discharge_power_limit == 255.0, "saturated at the signal's maximum");
        assert!(
            bms.charge_power_limit <= o.charge_limit_kw && o.charge_limit_kw - bms.charge_power_limit < 1.0
        );
        assert_eq!(bms.bms_state, val::BmsState::Normal);
        near(esc.vehicle_speed, o.speed_kmh, 0.01, "VehicleSpeed");
        near(esc.hyd_brake_torque, o.brake_torque_nm, 0.5, "HydBrakeTorque");
        near(truth.distance, o.distance_m, 0.01, "Distance");
        near(truth.vehicle_accel, o.accel_mps2, 0.001, "VehicleAccel");
        near(truth.road_grade, o.grade_pct, 0.01, "RoadGrade");
        near(energy.battery_energy_out, o.energy.battery_out_wh, 0.01, "BatteryEnergyOut");
        near(energy.battery_energy_in, o.energy.battery_in_wh, 0.01, "BatteryEnergyIn");
        if k == 100 {
            let stats = find::<msg::SilPlantStats>(&tx)?;
            assert_eq!(u64::from(stats.plant_frames_sent), b.sent - 2, "frames sent before the stats frame");
            assert_eq!(stats.plant_frames_received, 7);
            let rej = find::<msg::SilPlantRejects>(&tx)?;
            assert_eq!(
                (rej.plant_rejected_crc, rej.plant_rejected_sequence, rej.plant_cmd_clamped),
                (0, 0, 0)
            );
            assert_eq!(rej.plant_deadline_misses, 3);
        }
        assert!(tx.iter().all(|f| f.id() != defs::SIL_TICK.id), "SIL_Tick is the shell's");
    }
    assert!(b.node.outputs().motor_torque_nm == 120.0 && b.node.outputs().brake_torque_nm > 299.0);
    Ok(())
}

#[test]
fn tick_zero_does_not_integrate() -> TestResult {
    let mut b = Bench::default_at(10.0)?;
    let mut vcu = Vcu::new();
    b.tick(&vcu.all(100.0, 0.0)?);
    assert_eq!(b.node.outputs().distance_m, 0.0);
    b.tick(&vcu.all(100.0, 0.0)?);
    assert!((b.node.outputs().distance_m - 0.1).abs() < 1e-3, "one tick at 10 m/s");
    Ok(())
}

#[test]
fn missing_commands_give_safe_torque_off_in_the_third_tick_and_valid_ones_resume() -> TestResult {
    let mut b = Bench::default_at(10.0)?;
    let mut vcu = Vcu::new();
    for _ in 0..5 {
        let tx = b.tick(&vcu.all(100.0, 0.0)?);
        assert_eq!(mcu(&tx)?.mcu_state, val::McuState::Run);
    }
    // Missing cycles 1 and 2: the last command is held.
    for _ in 0..2 {
        let tx = b.tick(&[rx(vcu.brake_cmd(0.0)?)]);
        let m = mcu(&tx)?;
        assert_eq!((m.mcu_state, m.motor_torque), (val::McuState::Run, 100.0));
    }
    // The tick that completes the third missing cycle is already safe.
    let tx = b.tick(&[rx(vcu.brake_cmd(0.0)?)]);
    let m = mcu(&tx)?;
    assert_eq!((m.mcu_state, m.motor_torque), (val::McuState::SafeTorqueOff, 0.0));
    assert_eq!(b.node.inputs().motor_torque_cmd_nm, 0.0);
    assert_eq!(b.node.stats().reactions.safe_state_entries, 1);
    // One valid cycle is not enough ...
    let tx = b.tick(&vcu.all(100.0, 0.0)?);
    assert_eq!(mcu(&tx)?.mcu_state, val::McuState::SafeTorqueOff);
    assert_eq!(mcu(&tx)?.motor_torque, 0.0);
    // ... two consecutive ones are.
    let tx = b.tick(&vcu.all(100.0, 0.0)?);
    let m = mcu(&tx)?;
    assert_eq!((m.mcu_state, m.motor_torque), (val::McuState::Run, 100.0));
    assert_eq!(
        (b.node.stats().reactions.safe_state_entries, b.node.stats().reactions.safe_entries_timeout),
        (1, 1)
    );
    Ok(())
}

#[test]
fn silence_before_the_first_command_is_standby_not_a_fault() -> TestResult {
    let mut b = Bench::default_at(0.0)?;
    for _ in 0..10 {
        let tx = b.tick(&[]);
        assert_eq!(mcu(&tx)?.mcu_state, val::McuState::Standby);
    }
    assert_eq!(b.node.stats().reactions.safe_state_entries, 0);
    Ok(())
}

#[test]
fn corrupted_crc_is_rejected_counted_and_never_changes_the_torque() -> TestResult {
    let mut b = Bench::default_at(10.0)?;
    let mut vcu = Vcu::new();
    b.tick(&vcu.all(80.0, 0.0)?);
    let mut bad = vcu.motor_cmd(val::MotorMode::Drive, 250.0)?;
    bad.data_mut()[2] ^= 0x10; // torque bits changed after the CRC was computed
    let tx = b.tick(&[rx(bad), rx(vcu.brake_cmd(0.0)?)]);
    assert_eq!(mcu(&tx)?.motor_torque, 80.0);
    assert_eq!(b.node.inputs().motor_torque_cmd_nm, 80.0);
    assert_eq!(counter(&b.node, "e2e_crc_error"), 1);
    // The next valid frame (its counter skipped one) is accepted.
    let tx = b.tick(&vcu.all(90.0, 0.0)?);
    assert_eq!((mcu(&tx)?.mcu_state, mcu(&tx)?.motor_torque), (val::McuState::Run, 90.0));
    while b.index < 100 {
        b.tick(&vcu.all(90.0, 0.0)?);
    }
    let tx = b.tick(&vcu.all(90.0, 0.0)?);
    assert_eq!(find::<msg::SilPlantRejects>(&tx)?.plant_rejected_crc, 1);
    Ok(())
}

#[test]
fn a_replayed_command_causes_safe_torque_off() -> TestResult {
    let mut b = Bench::default_at(10.0)?;
    let mut vcu = Vcu::new();
    for _ in 0..3 {
        b.tick(&vcu.all(60.0, 0.0)?);
    }
    let cmd = vcu.motor_cmd(val::MotorMode::Drive, 60.0)?;
    let tx = b.tick(&[rx(cmd), rx(cmd)]); // the second is a replay: same counter
    assert_eq!((mcu(&tx)?.mcu_state, mcu(&tx)?.motor_torque), (val::McuState::SafeTorqueOff, 0.0));
    assert_eq!(b.node.stats().reactions.safe_entries_sequence, 1);
    assert_eq!(counter(&b.node, "e2e_repeated"), 1);
    // A second sender with its own counter sequence: wrong sequence, still safe.
    b.tick(&vcu.all(60.0, 0.0)?);
    let mut other = vcu.motor_cmd(val::MotorMode::Drive, 200.0)?;
    let ctr = (vcu.motor.next_counter() + 7) % 15;
    protect_with_counter(&defs::VCU_MOTOR_CMD, &mut other, ctr)?;
    let tx = b.tick(&[rx(other), rx(vcu.brake_cmd(0.0)?)]);
    assert_eq!(mcu(&tx)?.mcu_state, val::McuState::SafeTorqueOff);
    assert!(counter(&b.node, "e2e_wrong_sequence") >= 1);
    Ok(())
}

#[test]
fn a_spoof_with_valid_e2e_but_no_key_is_never_applied() -> TestResult {
    let mut b = Bench::default_at(0.0)?;
    let mut vcu = Vcu::new();
    for _ in 0..3 {
        b.tick(&vcu.all(0.0, 0.0)?);
    }
    // The spoofer continues the E2E counter (valid CRC), 400 Nm, no key: the
    // real VCU falls silent so that nothing but the spoof arrives.
    let mut applied = 0;
    for _ in 0..60 {
        let spoof = vcu.motor_cmd_unauthenticated(val::MotorMode::Drive, 400.0)?;
        b.tick(&[rx(spoof)]);
        if b.node.inputs().motor_torque_cmd_nm != 0.0 {
            applied += 1;
        }
    }
    assert_eq!(applied, 0, "cycles a forged command was applied");
    let s = b.node.stats();
    let e2e = s.e2e.get("VCU_MotorCmd").copied().unwrap_or_default();
    let sec = s.secoc.get("VCU_MotorCmd").copied().unwrap_or_default();
    assert_eq!(e2e.ok, 63, "the spoof passes E2E");
    assert_eq!((sec.ok, sec.missing_authenticator), (3, 60));
    assert_eq!(b.node.mcu_state(), val::McuState::SafeTorqueOff, "consecutive failures: safe torque off");
    assert_eq!((s.reactions.safe_entries_auth, s.reactions.safe_entries_timeout), (1, 0));
    assert_eq!(counter(&b.node, "secoc_missing_authenticator"), 60);
    // Authentic commands again: resumes after resume_valid_cycles.
    for _ in 0..2 {
        b.tick(&vcu.all(50.0, 0.0)?);
    }
    assert_eq!(b.node.mcu_state(), val::McuState::Run);
    assert!(b.node.inputs().motor_torque_cmd_nm > 0.0);
    Ok(())
}

#[test]
fn replayed_authentic_frames_are_rejected_and_a_keyed_forgery_is_accepted() -> TestResult {
    let mut b = Bench::default_at(10.0)?;
    let mut vcu = Vcu::new();
    let mut recorded = Vec::new();
    for _ in 0..20 {
        let f = vcu.all(60.0, 0.0)?;
        recorded.push(f[0].frame);
        b.tick(&f);
    }
    // Frame 5 carries E2E counter 5, the next one expected: E2E alone accepts
    // the replay, SecOC does not (its freshness value is behind).
    let replay = recorded[5];
    let torque = b.node.inputs().motor_torque_cmd_nm;
    b.tick(&[rx(replay)]);
    let s = b.node.stats();
    assert_eq!(s.e2e.get("VCU_MotorCmd").map(|c| c.ok), Some(21), "the replay passes E2E");
    let sec = s.secoc.get("VCU_MotorCmd").copied().unwrap_or_default();
    assert_eq!((sec.ok, sec.freshness_replay), (20, 1));
    assert_eq!(b.node.inputs().motor_torque_cmd_nm, torque, "the replay is not applied");
    // A command forged with the key (test only) is accepted: the MAC is what is checked.
    let mut forger =
        SecocSender::new(&secoc::MOTOR_CMD, &default_keys())?.starting_at(vcu.motor_sec.next_freshness());
    // E2E went on to counter 5 with the replay: the forger continues at 6.
    let mut e2e = E2eSender::starting_at(6);
    let mut f =
        msg::VcuMotorCmd { motor_mode: val::MotorMode::Drive, motor_torque_req: 77.0, ..Default::default() }
            .encode()?;
    e2e.protect(&defs::VCU_MOTOR_CMD, &mut f)?;
    forger.authenticate(&mut f)?;
    b.tick(&[rx(f)]);
    assert_eq!(b.node.stats().secoc.get("VCU_MotorCmd").map(|c| c.ok), Some(21));
    assert_eq!(b.node.inputs().motor_torque_cmd_nm, 77.0);
    // The same forgery with one bit of the MAC flipped: rejected.
    let mut g =
        msg::VcuMotorCmd { motor_mode: val::MotorMode::Drive, motor_torque_req: 88.0, ..Default::default() }
            .encode()?;
    e2e.protect(&defs::VCU_MOTOR_CMD, &mut g)?;
    forger.authenticate(&mut g)?;
    g.data_mut()[7] ^= 0x01;
    secoc::reseal_crc(&defs::VCU_MOTOR_CMD, &mut g);
    b.tick(&[rx(g)]);
    assert_eq!(b.node.stats().secoc.get("VCU_MotorCmd").map(|c| c.mac_error), Some(1));
    assert_eq!(b.node.inputs().motor_torque_cmd_nm, 77.0);
    Ok(())
}

#[test]
fn vcu_status_applies_only_with_its_authenticator() -> TestResult {
    let mut b = Bench::default_at(0.0)?;
    let mut vcu = Vcu::new();
    let status = vcu.status()?;
    b.tick(&[rx(status)]);
    assert_eq!(b.node.vcu_state(), None, "no VCU_StatusAuth yet");
    let auth = vcu.status_auth(&status)?;
    b.tick(&[rx(auth)]);
    assert_eq!(b.node.vcu_state(), Some(val::VcuState::Drive), "paired across ticks");
    // An authenticator without a status, and a status whose authenticator is for another one.
    let lone = vcu.status_auth(&status)?;
    b.tick(&[rx(lone)]);
    let s1 = vcu.status()?;
    let s2 = vcu.status()?;
    let a1 = vcu.status_auth(&s1)?;
    b.tick(&[rx(s2), rx(a1)]);
    let sec = b.node.stats().secoc.get("VCU_Status").copied().unwrap_or_default();
    assert_eq!((sec.ok, sec.missing_authenticator, sec.mac_error), (1, 1, 1));
    Ok(())
}

#[test]
fn over_capability_commands_are_clamped_and_counted() -> TestResult {
    // 100 km/h: above the base speed, the capability is 165 kW / n.
    let mut b = Bench::default_at(100.0 / 3.6)?;
    let mut vcu = Vcu::new();
    let tx = b.tick(&vcu.all(0.0, 0.0)?);
    let cap = mcu(&tx)?.motor_torque_max_drive;
    let exact = b.node.outputs().motor_torque_max_drive_nm;
    assert!(cap < 295.0 && cap <= exact);
    // Asking for what is published, or within an LSB above the exact value: applied, not counted.
    let tx = b.tick(&vcu.all(cap, 0.0)?);
    assert!((mcu(&tx)?.motor_torque - cap).abs() <= 0.25);
    let within = b.node.outputs().motor_torque_max_drive_nm + 1.5;
    b.tick(&vcu.all(within, 0.0)?);
    assert_eq!(b.node.stats().reactions.cmd_clamped, 0);
    // Far above: clamped to the capability, counted.
    let tx = b.tick(&vcu.all(400.0, 0.0)?);
    let applied = b.node.inputs().motor_torque_cmd_nm;
    assert!((applied - b.node.outputs().motor_torque_max_drive_nm).abs() < 1e-9);
    assert!(mcu(&tx)?.motor_torque < 295.0);
    assert_eq!(b.node.stats().reactions.cmd_clamped, 1);
    // Regeneration beyond the generating capability likewise.
    b.tick(&vcu.all(-450.0, 0.0)?);
    assert_eq!(b.node.stats().reactions.cmd_clamped, 2);
    assert!(b.node.inputs().motor_torque_cmd_nm >= -b.node.outputs().motor_torque_max_regen_nm - 1e-9);
    Ok(())
}

#[test]
fn standby_and_safe_off_modes_give_zero_torque() -> TestResult {
    let mut b = Bench::default_at(10.0)?;
    let mut vcu = Vcu::new();
    for mode in [val::MotorMode::Standby, val::MotorMode::SafeOff] {
        let tx = b.tick(&[rx(vcu.motor_cmd(mode, 150.0)?), rx(vcu.brake_cmd(0.0)?)]);
        let m = mcu(&tx)?;
        assert_eq!((m.mcu_state, m.motor_torque), (val::McuState::Standby, 0.0));
    }
    let tx = b.tick(&[rx(vcu.motor_cmd(val::MotorMode::Regen, -50.0)?), rx(vcu.brake_cmd(0.0)?)]);
    assert_eq!(mcu(&tx)?.motor_torque, -50.0);
    Ok(())
}

#[test]
fn brake_timeout_releases_while_moving_and_holds_at_standstill() -> TestResult {
    // Moving: released in the tick that completes the third missing cycle.
    let mut b = Bench::default_at(20.0)?;
    let mut vcu = Vcu::new();
    for _ in 0..5 {
        b.tick(&vcu.all(0.0, 500.0)?);
    }
    for k in 0..3 {
        b.tick(&[rx(vcu.motor_cmd(val::MotorMode::Drive, 0.0)?)]);
        let want = if k < 2 { 500.0 } else { 0.0 };
        assert_eq!(b.node.inputs().brake_torque_req_nm, want, "missing cycle {}", k + 1);
    }
    assert!(b.node.brake_timed_out());
    assert_eq!(b.node.stats().reactions.brake_timeout_releases, 1);
    // Valid requests apply at once.
    b.tick(&vcu.all(0.0, 200.0)?);
    assert_eq!(b.node.inputs().brake_torque_req_nm, 200.0);

    // At standstill: the last request is held.
    let mut b = Bench::default_at(0.0)?;
    let mut vcu = Vcu::new();
    for _ in 0..5 {
        b.tick(&vcu.all(0.0, 3000.0)?);
    }
    for _ in 0..50 {
        b.tick(&[rx(vcu.motor_cmd(val::MotorMode::Drive, 0.0)?)]);
    }
    assert_eq!(b.node.inputs().brake_torque_req_nm, 3000.0);
    assert_eq!(b.node.stats().reactions.brake_timeout_releases, 0);
    Ok(())
}

#[test]
fn garbage_frames_are_counted_and_ignored() -> TestResult {
    let mut b = Bench::default_at(10.0)?;
    let mut vcu = Vcu::new();
    let first = vcu.all(70.0, 0.0)?;
    b.tick(&first);
    let good = vcu.motor_cmd(val::MotorMode::Drive, 70.0)?;
    let garbage = vec![
        rx(CanFrame::new(CanId::Standard(0x555), &[1, 2, 3])?), // unknown ID
        rx(CanFrame::new(CanId::Extended(0xA0), good.data())?), // extended, same number
        rx(CanFrame::new(CanId::Standard(0xA0), &good.data()[..7])?), // wrong DLC
        rx(CanFrame::remote(CanId::Standard(0xA0), 8)),         // remote
        rx(CanFrame::error(0x4, [0; 8])),                       // error frame
        rx(CanFrame::new(defs::MCU_STATE.id, &[0; 8])?),        // our own ID
        rx(CanFrame::new(defs::SIL_VCU_STATS.id, &[0; 8])?),    // the VCU's bench frame
        rx(CanFrame::new(defs::VCU_BRAKE_CMD.id, &[0xFF, 0x01, 0xFF, 0xFF, 0, 0, 0, 0])?), // bad CRC brake
    ];
    let mut frames = garbage.clone();
    frames.push(rx(good));
    frames.push(rx(vcu.brake_cmd(0.0)?));
    let tx = b.tick(&frames);
    assert_eq!((mcu(&tx)?.mcu_state, mcu(&tx)?.motor_torque), (val::McuState::Run, 70.0));
    let s = b.node.stats();
    assert_eq!(s.rx.unknown_id, 2);
    assert_eq!(s.rx.error_frames, 1);
    assert_eq!(s.rx.own_id, 1);
    assert_eq!(s.rx.ignored, 1);
    // Wrong DLC and remote frames with the command's ID are its receiver's: MALFORMED.
    let motor = s.e2e.get("VCU_MotorCmd").copied().unwrap_or_default();
    assert_eq!((motor.ok, motor.malformed, motor.received()), (2, 2, 4));
    assert_eq!(counter(&b.node, "e2e_malformed"), 2, "wrong DLC and remote");
    assert_eq!(counter(&b.node, "e2e_crc_error"), 1, "bad-CRC brake command");
    // Every frame counted once.
    assert_eq!(s.received(), (first.len() + frames.len()) as u64);
    assert_eq!(b.node.inputs().brake_torque_req_nm, 0.0);
    Ok(())
}

#[test]
fn finishes_at_the_duration() -> TestResult {
    let mut cfg = PlantNodeConfig::seed_default();
    cfg.duration = Some(Duration::from_millis(50));
    let mut b = Bench::new(cfg)?;
    for _ in 0..5 {
        b.tick(&[]);
        assert!(!b.node.finished());
    }
    b.tick(&[]);
    assert!(b.node.finished());
    Ok(())
}

fn arb_frame() -> impl Strategy<Value = CanFrame> {
    let ids = prop_oneof![
        Just(0xA0u32),
        Just(0xA1u32),
        Just(0xA2u32),
        Just(0x120u32),
        Just(0x701u32),
        0u32..0x800u32,
    ];
    (ids, any::<bool>(), prop::collection::vec(any::<u8>(), 0..=8), 0u8..4).prop_map(
        |(id, ext, data, kind)| {
            let cid = if ext { CanId::Extended(id) } else { CanId::Standard((id & 0x7FF) as u16) };
            match kind {
                0 => CanFrame::remote(cid, data.len() as u8),
                1 => CanFrame::error(id, [0; 8]),
                _ => CanFrame::new(cid, &data).unwrap_or(CanFrame::remote(cid, 0)),
            }
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn arbitrary_frames_never_panic_and_keep_the_model_finite(
        ticks in prop::collection::vec(prop::collection::vec(arb_frame(), 0..12), 1..40),
        speed in 0.0f64..60.0,
    ) {
        let Ok(mut b) = Bench::default_at(speed) else { return Err(TestCaseError::fail("node")) };
        let mut vcu = Vcu::new();
        for (k, garbage) in ticks.iter().enumerate() {
            let mut frames: Vec<RxFrame> = garbage.iter().copied().map(rx).collect();
            if k % 3 == 0 {
                if let Ok(f) = vcu.motor_cmd(val::MotorMode::Drive, 500.0) { frames.push(rx(f)); }
            }
            let tx = b.tick(&frames);
            prop_assert!(tx.len() >= 5);
            let o = b.node.outputs();
            prop_assert!(o.speed_mps.is_finite() && o.motor_torque_nm.is_finite() && o.soc_pct.is_finite());
            prop_assert!(o.motor_torque_nm <= o.motor_torque_max_drive_nm + 1e-9);
            prop_assert!(b.node.inputs().brake_torque_req_nm >= 0.0);
        }
    }
}
