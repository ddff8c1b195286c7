//! `VcuNode` end to end through frames: E2E-protected plant frames in,
//! decoded VCU commands out; faults injected at the frame level.

use evsil_dbc::e2e::{E2eConfig, E2eCounts, E2eReceiver, E2eSender, FrameVerdict};
use evsil_dbc::msg::val::{BmsState, McuState, MotorMode, VcuState};
use evsil_dbc::msg::{self, defs};
use evsil_dbc::{CanFrame, CanId, Message, Node, RxFrame, Tick, Timestamp};
use evsil_ecu::cycle::DriveCycle;
use evsil_ecu::{DriverConfig, VcuConfig, VcuNode};
use proptest::prelude::*;

type R = Result<(), Box<dyn std::error::Error>>;

/// The plant's side of the bus: three protected message streams.
struct Plant {
    mcu: E2eSender,
    bms: E2eSender,
    esc: E2eSender,
    speed_kmh: f64,
    max_drive_nm: f64,
}

impl Plant {
    fn new() -> Self {
        Self {
            mcu: E2eSender::new(),
            bms: E2eSender::new(),
            esc: E2eSender::new(),
            speed_kmh: 49.9,
            max_drive_nm: 200.0,
        }
    }

    fn mcu_frame(&mut self) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let m = msg::McuState {
            mcu_state: McuState::Run,
            motor_speed: 4000.0,
            motor_torque_max_drive: self.max_drive_nm,
            motor_torque_max_regen: 200.0,
            ..Default::default()
        };
        let mut f = m.encode()?;
        self.mcu.protect(&defs::MCU_STATE, &mut f)?;
        Ok(f)
    }

    fn bms_frame(&mut self) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let m = msg::BmsState {
            bms_state: BmsState::Normal,
            pack_voltage: 780.0,
            pack_soc: 90.0,
            discharge_power_limit: 200.0,
            charge_power_limit: 100.0,
            ..Default::default()
        };
        let mut f = m.encode()?;
        self.bms.protect(&defs::BMS_STATE, &mut f)?;
        Ok(f)
    }

    fn esc_frame(&mut self) -> Result<CanFrame, Box<dyn std::error::Error>> {
        let mut f = msg::EscState { vehicle_speed: self.speed_kmh, ..Default::default() }.encode()?;
        self.esc.protect(&defs::ESC_STATE, &mut f)?;
        Ok(f)
    }

    fn all(&mut self) -> Result<Vec<CanFrame>, Box<dyn std::error::Error>> {
        Ok(vec![self.mcu_frame()?, self.bms_frame()?, self.esc_frame()?])
    }
}

fn rx(frames: &[CanFrame]) -> Vec<RxFrame> {
    frames.iter().map(|f| RxFrame::new(Timestamp(0), *f)).collect()
}

/// The VCU's frames of one tick, decoded.
struct Sent {
    frames: Vec<CanFrame>,
    motor: msg::VcuMotorCmd,
    brake: msg::VcuBrakeCmd,
    status: msg::VcuStatus,
}

struct Bench {
    node: VcuNode,
    plant: Plant,
    index: u64,
}

impl Bench {
    fn new() -> Result<Self, Box<dyn std::error::Error>> {
        let node =
            VcuNode::new(DriveCycle::step(50.0, 100.0)?, &DriverConfig::default(), &VcuConfig::default())?;
        Ok(Self { node, plant: Plant::new(), index: 0 })
    }

    fn tick(&mut self, frames: &[CanFrame]) -> Result<Sent, Box<dyn std::error::Error>> {
        let mut tx = Vec::new();
        self.node.tick(&Tick::nominal(self.index), &rx(frames), &mut tx);
        self.index += 1;
        let get = |i: usize| tx.get(i).copied().ok_or("missing frame");
        Ok(Sent {
            motor: msg::VcuMotorCmd::decode(&get(0)?)?,
            brake: msg::VcuBrakeCmd::decode(&get(1)?)?,
            status: msg::VcuStatus::decode(&get(2)?)?,
            frames: tx,
        })
    }

    fn healthy(&mut self, n: usize) -> Result<Sent, Box<dyn std::error::Error>> {
        let mut last = None;
        for _ in 0..n {
            let f = self.plant.all()?;
            last = Some(self.tick(&f)?);
        }
        last.ok_or_else(|| "no tick".into())
    }
}

/// The VCU's E2E counts over the three plant messages.
fn e2e(node: &VcuNode) -> E2eCounts {
    node.stats().e2e_total()
}

#[test]
fn plant_frames_in_motor_command_out() -> R {
    let mut b = Bench::new()?;
    let mut checker = E2eReceiver::new(&defs::VCU_MOTOR_CMD, E2eConfig::default());
    let mut last = None;
    for k in 0..20 {
        let f = b.plant.all()?;
        let s = b.tick(&f)?;
        assert_eq!(checker.check(&s.frames[0]), FrameVerdict::Ok, "tick {k}: VCU_MotorCmd E2E");
        last = Some(s);
    }
    let s = last.ok_or("no tick")?;
    assert_eq!(s.status.vcu_state, VcuState::Drive);
    // Target 50 km/h at 49.9 km/h, Kp = 5: throttle 50 % of 200 Nm.
    assert_eq!(s.motor.motor_mode, MotorMode::Drive);
    assert_eq!(s.motor.motor_torque_req, 100.0);
    assert_eq!(s.status.throttle_pedal, 50.0);
    assert_eq!((s.status.brake_pedal, s.brake.hyd_brake_torque_req), (0.0, 0.0));
    assert_eq!(s.status.target_speed, 50.0);
    assert!(!s.status.fault_e2e_crc && !s.status.fault_esc_timeout);
    Ok(())
}

#[test]
fn frames_come_in_order_with_stats_once_a_second() -> R {
    let mut b = Bench::new()?;
    let ids = |s: &Sent| s.frames.iter().map(|f| f.id()).collect::<Vec<_>>();
    let cmds =
        vec![defs::VCU_MOTOR_CMD.id, defs::VCU_BRAKE_CMD.id, defs::VCU_STATUS.id, defs::VCU_STATUS_AUTH.id];
    let mut with_stats = cmds.clone();
    with_stats.extend([defs::SIL_VCU_STATS.id, defs::SIL_VCU_REJECTS.id]);
    assert_eq!(ids(&b.healthy(1)?), with_stats, "tick 0");
    for _ in 1..100 {
        assert_eq!(ids(&b.healthy(1)?), cmds);
    }
    // Tick 100, with the shell's counters.
    let mut tx = Vec::new();
    let tick = Tick { frames_sent: 302, frames_received: 300, deadline_misses: 7, ..Tick::nominal(100) };
    let f = b.plant.all()?;
    b.node.tick(&tick, &rx(&f), &mut tx);
    let stats = msg::SilVcuStats::decode(tx.get(4).ok_or("no stats")?)?;
    assert_eq!((stats.vcu_frames_sent, stats.vcu_frames_received), (306, 300));
    let rej = msg::SilVcuRejects::decode(tx.get(5).ok_or("no rejects")?)?;
    assert_eq!(
        (rej.vcu_rejected_crc, rej.vcu_rejected_sequence, rej.vcu_safe_entries, rej.vcu_deadline_misses),
        (0, 0, 0, 7)
    );
    assert!(!tx.iter().any(|f| f.id() == defs::SIL_TICK_ACK.id), "the shell sends SIL_TickAck");
    Ok(())
}

#[test]
fn missing_esc_frames_go_safe_in_the_tick_of_the_third_miss() -> R {
    let mut b = Bench::new()?;
    assert_eq!(b.healthy(20)?.status.vcu_state, VcuState::Drive);
    for miss in 1..=3 {
        let f = vec![b.plant.mcu_frame()?, b.plant.bms_frame()?];
        let s = b.tick(&f)?;
        if miss < 3 {
            assert_eq!(s.status.vcu_state, VcuState::Drive, "miss {miss}");
            assert_eq!(s.motor.motor_torque_req, 100.0);
        } else {
            assert_eq!(s.status.vcu_state, VcuState::Safe);
            assert!(s.status.fault_esc_timeout && !s.status.fault_mcu_timeout);
            assert_eq!((s.motor.motor_mode, s.motor.motor_torque_req), (MotorMode::SafeOff, 0.0));
            assert!(s.brake.hyd_brake_torque_req >= 1224.0, "controlled stop");
        }
    }
    // The ESC comes back with its counter far ahead: a restart, not a sequence error.
    for _ in 0..5 {
        b.plant.esc_frame()?;
    }
    for n in 1..=10 {
        let s = b.healthy(1)?;
        assert!(!s.status.fault_e2e_sequence);
        let want = if n < 10 { VcuState::Safe } else { VcuState::Degraded };
        assert_eq!(s.status.vcu_state, want, "clean cycle {n}");
    }
    assert_eq!(b.node.vcu().safe_entries(), 1);
    Ok(())
}

#[test]
fn corrupted_frames_are_rejected_and_persistent_corruption_goes_safe_then_recovers() -> R {
    let mut b = Bench::new()?;
    b.healthy(20)?;
    // One corrupted MCU_State: dropped like a lost frame, flagged, control continues.
    let mut f = b.plant.all()?;
    f[0].data_mut()[3] ^= 0x10;
    let s = b.tick(&f)?;
    assert_eq!(s.status.vcu_state, VcuState::Drive);
    assert!(s.status.fault_e2e_crc && !s.status.fault_e2e_sequence);
    assert_eq!(e2e(&b.node).crc_error, 1);
    b.healthy(5)?;
    // Every MCU_State corrupted for 3 cycles: no valid frame, so the timeout takes it to SAFE.
    let mut s = b.healthy(1)?;
    for _ in 0..3 {
        let mut f = b.plant.all()?;
        f[0].data_mut()[3] ^= 0x10;
        s = b.tick(&f)?;
    }
    assert_eq!(s.status.vcu_state, VcuState::Safe);
    assert!(s.status.fault_mcu_timeout && s.status.fault_e2e_crc);
    assert_eq!(s.motor.motor_torque_req, 0.0);
    assert_eq!(e2e(&b.node).crc_error, 4);
    for _ in 0..9 {
        assert_eq!(b.healthy(1)?.status.vcu_state, VcuState::Safe);
    }
    let s = b.healthy(1)?;
    assert_eq!(s.status.vcu_state, VcuState::Degraded);
    assert!(!s.status.fault_mcu_timeout);
    // The torque ramps back in; DRIVE after the ramp.
    let s = b.healthy(110)?;
    assert_eq!((s.status.vcu_state, s.motor.motor_torque_req), (VcuState::Drive, 100.0));
    Ok(())
}

#[test]
fn replayed_frame_goes_safe() -> R {
    let mut b = Bench::new()?;
    b.healthy(20)?;
    let mut f = b.plant.all()?;
    let replay = f[1];
    f.push(replay);
    let s = b.tick(&f)?;
    assert_eq!(s.status.vcu_state, VcuState::Safe);
    assert!(s.status.fault_e2e_sequence && !s.status.fault_e2e_crc);
    assert_eq!(e2e(&b.node).repeated, 1);
    Ok(())
}

#[test]
fn second_sender_goes_safe() -> R {
    let mut b = Bench::new()?;
    b.healthy(20)?;
    // A second MCU with its own counter, 7 ahead.
    let mut rogue = E2eSender::starting_at(b.plant.mcu.next_counter() + 7);
    let mut f = b.plant.all()?;
    let mut spoof =
        msg::McuState { mcu_state: McuState::Run, motor_torque_max_drive: 500.0, ..Default::default() }
            .encode()?;
    rogue.protect(&defs::MCU_STATE, &mut spoof)?;
    f.push(spoof);
    let s = b.tick(&f)?;
    assert_eq!(s.status.vcu_state, VcuState::Safe);
    assert!(s.status.fault_e2e_sequence);
    assert_eq!(e2e(&b.node).wrong_sequence, 1);
    Ok(())
}

#[test]
fn wrong_length_plant_frame_fails_the_length_check() -> R {
    let mut b = Bench::new()?;
    b.healthy(20)?;
    let mut f = b.plant.all()?;
    let short = CanFrame::new(defs::ESC_STATE.id, f[2].data().get(..5).ok_or("short")?)?;
    f[2] = short;
    let s = b.tick(&f)?;
    assert_eq!(s.status.vcu_state, VcuState::Drive, "a malformed frame is dropped, not a reason for SAFE");
    assert!(s.status.fault_e2e_crc);
    let n = e2e(&b.node);
    assert_eq!((n.crc_error, n.malformed, n.rejected()), (0, 1, 1));
    Ok(())
}

#[test]
fn foreign_frames_are_counted_and_ignored() -> R {
    let mut b = Bench::new()?;
    b.healthy(20)?;
    let mut f = b.plant.all()?;
    f.push(CanFrame::new(CanId::Standard(0x7FF), &[1, 2, 3])?); // unknown
    f.push(CanFrame::new(CanId::Extended(0x120), &[0; 8])?); // unknown: extended, not 0x120
    f.push(CanFrame::remote(defs::MCU_STATE.id, 8)); // non-data
    f.push(CanFrame::error(0x4, [0; 8])); // non-data
    f.push(msg::VcuMotorCmd { motor_torque_req: 400.0, ..Default::default() }.encode()?); // own ID
    f.push(msg::SilTick { tick_index: 20, ..Default::default() }.encode()?); // bench-only
    f.push(msg::SilPlantTruth { distance: 1.0, ..Default::default() }.encode()?); // ground truth
    let s = b.tick(&f)?;
    assert_eq!(s.status.vcu_state, VcuState::Drive);
    assert_eq!(s.motor.motor_torque_req, 100.0);
    let st = b.node.stats();
    let r = st.rx;
    assert_eq!((r.unknown_id, r.not_data, r.error_frames, r.own_id, r.ignored), (2, 1, 1, 1, 2));
    let received = |m: &str| st.e2e.get(m).map(E2eCounts::received);
    assert_eq!(
        (received("MCU_State"), received("BMS_State"), received("ESC_State"), st.e2e_total().ok),
        (Some(21), Some(21), Some(21), 63)
    );
    assert_eq!(st.rejected(), 0);
    assert_eq!(st.received(), 21 * 3 + 7, "every frame counted once");
    let named: std::collections::HashMap<_, _> = st.counters().into_iter().collect();
    assert_eq!(
        (named.get("rx_unknown_id"), named.get("safe_state_entries"), named.get("e2e_ok")),
        (Some(&2), Some(&0), Some(&63))
    );
    Ok(())
}

#[test]
fn finishes_at_the_end_of_the_cycle() -> R {
    let mut node =
        VcuNode::new(DriveCycle::step(50.0, 0.05)?, &DriverConfig::default(), &VcuConfig::default())?;
    let mut tx = Vec::new();
    for k in 0..5 {
        node.tick(&Tick::nominal(k), &[], &mut tx);
        assert!(!node.finished(), "tick {k}");
    }
    node.tick(&Tick::nominal(5), &[], &mut tx);
    assert!(node.finished());
    Ok(())
}

fn any_frame() -> impl Strategy<Value = CanFrame> {
    let ids = prop_oneof![
        Just(0x120u16),
        Just(0x130u16),
        Just(0x140u16),
        Just(0xA0u16),
        Just(0x700u16),
        0u16..=0x7FF,
    ];
    (ids, prop::collection::vec(any::<u8>(), 0..=8), 0u8..10, any::<u32>()).prop_map(
        |(id, data, kind, ext)| match kind {
            0 => CanFrame::remote(CanId::Standard(id), data.len() as u8),
            1 => CanFrame::error(ext, [0; 8]),
            2 => CanFrame::new(CanId::Extended(ext & 0x1FFF_FFFF), &data)
                .unwrap_or(CanFrame::remote(CanId::Standard(id), 0)),
            _ => {
                CanFrame::new(CanId::Standard(id), &data).unwrap_or(CanFrame::remote(CanId::Standard(id), 0))
            }
        },
    )
}

proptest! {
    #[test]
    fn garbage_never_panics_and_outputs_stay_valid(
        ticks in prop::collection::vec((prop::collection::vec(any_frame(), 0..6), any::<bool>(), 0.0..300.0f64), 1..60)
    ) {
        let mut b = Bench::new().map_err(|e| TestCaseError::fail(e.to_string()))?;
        for (garbage, with_plant, speed) in ticks {
            b.plant.speed_kmh = speed;
            let mut f = if with_plant { b.plant.all().map_err(|e| TestCaseError::fail(e.to_string()))? } else { Vec::new() };
            f.extend(garbage);
            let s = b.tick(&f).map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert!(s.motor.motor_torque_req.abs() <= 500.0);
            prop_assert!(s.motor.motor_torque_req <= 200.0, "never more than the MCU offers");
            prop_assert!((0.0..=20000.0).contains(&s.brake.hyd_brake_torque_req));
            if s.status.vcu_state == VcuState::Safe {
                prop_assert_eq!(s.motor.motor_torque_req, 0.0);
                prop_assert_eq!(s.motor.motor_mode, MotorMode::SafeOff);
            }
        }
        prop_assert_eq!(b.node.stats().tx.encode_errors, 0);
    }
}

#[test]
fn rejects_frame_reports_the_counts() -> R {
    let mut b = Bench::new()?;
    b.healthy(20)?;
    let mut f = b.plant.all()?;
    f[1].data_mut()[0] ^= 0xFF;
    let replay = f[2];
    f.push(replay);
    b.tick(&f)?;
    // Run to tick 100, where the once-a-second frames go out.
    while b.index < 100 {
        b.healthy(1)?;
    }
    let f = b.plant.all()?;
    let s = b.tick(&f)?;
    let rej = msg::SilVcuRejects::decode(s.frames.get(5).ok_or("no rejects frame")?)?;
    assert_eq!((rej.vcu_rejected_crc, rej.vcu_rejected_sequence, rej.vcu_safe_entries), (1, 1, 1));
    assert_eq!(s.status.vcu_state, VcuState::Degraded, "recovered, ramping in");
    Ok(())
}
