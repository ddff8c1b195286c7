//! Encode, decode and E2E check of every message, through the generated codecs.

use criterion::{criterion_group, criterion_main, Criterion};
use evsil_dbc::e2e::{E2eChecker, E2eConfig, E2eSender};
use evsil_dbc::msg::{self, defs};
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
}

fn e2e(c: &mut Criterion) {
    let base = match (msg::McuState { motor_speed: 4636.0, ..Default::default() }).encode() {
        Ok(f) => f,
        Err(e) => panic!("{e}"),
    };
    let mut sender = E2eSender::new();
    c.bench_function("e2e protect MCU_State", |b| {
        b.iter(|| {
            let mut f: CanFrame = base;
            let _ = sender.protect(&defs::MCU_STATE, &mut f);
            black_box(f)
        })
    });
    let frames: Vec<CanFrame> = (0..15)
        .map(|_| {
            let mut f = base;
            let _ = sender.protect(&defs::MCU_STATE, &mut f);
            f
        })
        .collect();
    let mut checker = E2eChecker::new(&defs::MCU_STATE, E2eConfig::default());
    let mut i = 0;
    c.bench_function("e2e check MCU_State", |b| {
        b.iter(|| {
            i = (i + 1) % frames.len();
            black_box(checker.check(black_box(&frames[i])))
        })
    });
}

criterion_group!(benches, codecs, e2e);
criterion_main!(benches);
