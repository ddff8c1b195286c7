//! Encode, decode and E2E check of every message, through the generated codecs.
//! A test below makes sure the list covers every message of the DBC.

use criterion::{criterion_group, criterion_main, Criterion};
use evsil_dbc::e2e::{E2eConfig, E2eReceiver, E2eSender};
use evsil_dbc::msg;
use evsil_dbc::{CanFrame, Message};
use std::hint::black_box;

fn encode_decode<M: Message + Default + Copy>(c: &mut Criterion, value: M) {
    let name = M::DEF.name;
    c.bench_function(&format!("encode {name}"), |b| b.iter(|| black_box(black_box(value).encode())));
    let frame = match value.encode() {
        Ok(f) => f,
        Err(e) => panic!("{name}: {e}"),
    };
    c.bench_function(&format!("decode {name}"), |b| b.iter(|| black_box(M::decode(black_box(&frame)))));
}

fn codecs(c: &mut Criterion) {
    encode_decode(c, msg::VcuMotorCmd { motor_torque_req: 123.4, ..Default::default() });
    encode_decode(c, msg::VcuBrakeCmd { hyd_brake_torque_req: 1500.5, ..Default::default() });
    encode_decode(c, msg::VcuStatus { target_speed: 50.0, throttle_pedal: 12.3, ..Default::default() });
    encode_decode(c, msg::VcuStatusAuth { freshness: 0x5A, mac: 0x00AB_CDEF, ..Default::default() });
    encode_decode(
        c,
        msg::McuState {
            motor_speed: 4636.0,
            motor_torque: 295.0,
            motor_torque_max_drive: 294.0,
            ..Default::default()
        },
    );
    encode_decode(
        c,
        msg::BmsState { pack_voltage: 790.25, pack_current: 180.5, pack_soc: 95.5, ..Default::default() },
    );
    encode_decode(c, msg::EscState { vehicle_speed: 49.87, hyd_brake_torque: 0.0, ..Default::default() });
    encode_decode(c, msg::SilTick { tick_index: 123_456, tick_frames: 5, ..Default::default() });
    encode_decode(c, msg::SilPlantTruth { road_grade: 30.0, distance: 1234.56, ..Default::default() });
    encode_decode(c, msg::SilTickAck { ack_index: 123_456, ack_frames: 3, ack_session: 0x1234 });
    encode_decode(c, msg::SilRecorderAck { recorder_index: 123_450, recorder_session: 0x1234 });
    encode_decode(c, msg::SilPlantEnergy { battery_energy_out: 1692.5, battery_energy_in: 945.86 });
    encode_decode(c, msg::SilPlantStats { plant_frames_sent: 1_083_608, plant_frames_received: 723_606 });
    encode_decode(
        c,
        msg::SilPlantRejects {
            plant_rejected_crc: 1,
            plant_rejected_sequence: 2,
            plant_cmd_clamped: 3,
            plant_deadline_misses: 4,
        },
    );
    encode_decode(c, msg::SilVcuStats { vcu_frames_sent: 723_606, vcu_frames_received: 1_083_608 });
    encode_decode(
        c,
        msg::SilVcuRejects {
            vcu_rejected_crc: 1,
            vcu_rejected_sequence: 2,
            vcu_safe_entries: 3,
            vcu_deadline_misses: 4,
        },
    );
}

/// The messages benchmarked above, by name: every message of the DBC must be there.
const BENCHED: &[&str] = &[
    "VCU_MotorCmd",
    "VCU_BrakeCmd",
    "VCU_Status",
    "VCU_StatusAuth",
    "MCU_State",
    "BMS_State",
    "ESC_State",
    "SIL_Tick",
    "SIL_PlantTruth",
    "SIL_TickAck",
    "SIL_RecorderAck",
    "SIL_PlantEnergy",
    "SIL_PlantStats",
    "SIL_PlantRejects",
    "SIL_VcuStats",
    "SIL_VcuRejects",
];

/// E2E protect (sender) and check (receiver) of one protected message.
fn e2e_of<M: Message + Copy>(c: &mut Criterion, value: M) {
    let def = M::DEF;
    let base = match value.encode() {
        Ok(f) => f,
        Err(e) => panic!("{}: {e}", def.name),
    };
    let mut sender = E2eSender::new();
    c.bench_function(&format!("e2e protect {}", def.name), |b| {
        b.iter(|| {
            let mut f: CanFrame = base;
            let _ = sender.protect(def, &mut f);
            black_box(f)
        })
    });
    // A stream of consecutive counters, checked in order (the receiver's steady state).
    let frames: Vec<CanFrame> = (0..15)
        .map(|_| {
            let mut f = base;
            let _ = sender.protect(def, &mut f);
            f
        })
        .collect();
    let mut checker = E2eReceiver::new(def, E2eConfig::default());
    let mut i = 0;
    c.bench_function(&format!("e2e check {}", def.name), |b| {
        b.iter(|| {
            i = (i + 1) % frames.len();
            black_box(checker.check(black_box(&frames[i])))
        })
    });
}

/// The E2E-protected messages benchmarked below, by name: every one of the DBC must be there.
const E2E_BENCHED: &[&str] =
    &["MCU_State", "BMS_State", "ESC_State", "VCU_MotorCmd", "VCU_BrakeCmd", "VCU_Status", "VCU_StatusAuth"];

fn e2e(c: &mut Criterion) {
    // Every E2E-protected message: the plant's three states, the VCU's three commands and
    // the SecOC PDU of VCU_Status.
    e2e_of(c, msg::McuState { motor_speed: 4636.0, ..Default::default() });
    e2e_of(c, msg::BmsState { pack_voltage: 790.25, pack_soc: 95.5, ..Default::default() });
    e2e_of(c, msg::EscState { vehicle_speed: 49.87, ..Default::default() });
    e2e_of(c, msg::VcuMotorCmd { motor_torque_req: 123.4, ..Default::default() });
    e2e_of(c, msg::VcuBrakeCmd { hyd_brake_torque_req: 1500.5, ..Default::default() });
    e2e_of(c, msg::VcuStatus { target_speed: 50.0, ..Default::default() });
    e2e_of(c, msg::VcuStatusAuth { freshness: 0x5A, mac: 0x00AB_CDEF, ..Default::default() });
}

/// Fails the bench run (before anything is measured) when a message is missing.
fn coverage(_: &mut Criterion) {
    let missing: Vec<&str> = msg::MESSAGES.iter().map(|d| d.name).filter(|n| !BENCHED.contains(n)).collect();
    assert!(missing.is_empty(), "messages without a codec benchmark: {missing:?}");
    let unprotected: Vec<&str> = msg::MESSAGES
        .iter()
        .filter(|d| d.e2e.is_some() && !E2E_BENCHED.contains(&d.name))
        .map(|d| d.name)
        .collect();
    assert!(unprotected.is_empty(), "E2E-protected messages without an E2E benchmark: {unprotected:?}");
}

criterion_group!(benches, coverage, codecs, e2e);
criterion_main!(benches);
