//! The plant node on the wire: frames that decode to the model's values, the
//! MCU's safe torque off, E2E rejections, clamping, the ESC's brake-timeout
//! policy, and garbage that is counted and ignored.

use evsil_dbc::e2e::{protect_with_counter, E2eConfig, E2eReceiver, E2eSender, FrameVerdict};
use evsil_dbc::msg::{self, defs, val};
use evsil_dbc::{CanFrame, CanId, Message, Node, RxFrame, Tick, Timestamp};
use evsil_plant::{PlantNode, PlantNodeConfig, PlantParams, Road};
use proptest::prelude::*;
use std::time::Duration;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn rx(frame: CanFrame) -> RxFrame {
    RxFrame::new(Timestamp(0), frame)
}

/// A VCU stand-in: E2E-protected commands with running counters.
struct Vcu {
    motor: E2eSender,
    brake: E2eSender,
    status: E2eSender,
}

impl Vcu {
    fn new() -> Self {
        Self { motor: E2eSender::new(), brake: E2eSender::new(), status: E2eSender::new() }
    }

    fn motor_cmd(
        &mut self,
        mode: val::MotorMode,
        torque: f64,
    ) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let mut f =
            msg::VcuMotorCmd { motor_mode: mode, motor_torque_req: torque, ..Default::default() }.encode()?;
        self.motor.protect(&defs::VCU_MOTOR_CMD, &mut f)?;
        Ok(f)
    }

    fn brake_cmd(&mut self, torque: f64) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let mut f = msg::VcuBrakeCmd { hyd_brake_torque_req: torque, ..Default::default() }.encode()?;
        self.brake.protect(&defs::VCU_BRAKE_CMD, &mut f)?;
        Ok(f)
    }

    fn status(&mut self) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let mut f = msg::VcuStatus { vcu_state: val::VcuState::Drive, ..Default::default() }.encode()?;
        self.status.protect(&defs::VCU_STATUS, &mut f)?;
        Ok(f)
    }

    /// One tick's worth of commands.
    fn all(&mut self, torque: f64, brake: f64) -> Result<Vec<RxFrame>, Box<dyn std::error::Error>> {
        Ok(vec![
            rx(self.motor_cmd(val::MotorMode::Drive, torque)?),
            rx(self.brake_cmd(brake)?),
            rx(self.status()?),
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
        rx(CanFrame::new(defs::VCU_BRAKE_CMD.id, &[0xFF, 0x01, 0xFF, 0xFF])?), // bad CRC brake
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
