//! Cost of one VCU cycle: `Vcu::step` alone, and `VcuNode::tick` with three
//! E2E-protected plant frames in and three protected frames out.

use criterion::{criterion_group, criterion_main, Criterion};
use evsil_dbc::e2e::E2eSender;
use evsil_dbc::msg::val::{BmsState, McuState};
use evsil_dbc::msg::{self, defs};
use evsil_dbc::{CanFrame, Message, Node, RxFrame, Tick, Timestamp};
use evsil_ecu::cycle::nedc;
use evsil_ecu::{BmsValues, DriverConfig, EscValues, McuValues, Vcu, VcuConfig, VcuInputs, VcuNode};
use std::hint::black_box;
use std::time::Duration;

fn inputs(v_kmh: f64) -> VcuInputs {
    VcuInputs::healthy(
        McuValues {
            state: McuState::Run,
            speed_rpm: v_kmh * 92.7,
            max_drive_nm: 294.0,
            max_regen_nm: 294.0,
            ..Default::default()
        },
        BmsValues {
            state: BmsState::Normal,
            discharge_limit_kw: 200.0,
            charge_limit_kw: 100.0,
            ..Default::default()
        },
        EscValues { vehicle_speed_kmh: v_kmh, hyd_brake_torque_nm: 0.0 },
    )
}

fn plant_frames(s: &mut [E2eSender; 3], v_kmh: f64) -> Vec<RxFrame> {
    let mut out = Vec::with_capacity(3);
    let frames: [(Result<CanFrame, _>, &'static evsil_dbc::MessageDef); 3] = [
        (
            msg::McuState {
                mcu_state: McuState::Run,
                motor_torque_max_drive: 294.0,
                motor_torque_max_regen: 294.0,
                ..Default::default()
            }
            .encode(),
            &defs::MCU_STATE,
        ),
        (
            msg::BmsState {
                bms_state: BmsState::Normal,
                discharge_power_limit: 200.0,
                charge_power_limit: 100.0,
                ..Default::default()
            }
            .encode(),
            &defs::BMS_STATE,
        ),
        (msg::EscState { vehicle_speed: v_kmh, ..Default::default() }.encode(), &defs::ESC_STATE),
    ];
    for ((f, def), sender) in frames.into_iter().zip(s.iter_mut()) {
        if let Ok(mut f) = f {
            if sender.protect(def, &mut f).is_ok() {
                out.push(RxFrame::new(Timestamp(0), f));
            }
        }
    }
    out
}

fn bench(c: &mut Criterion) {
    let dt = Duration::from_millis(10);
    let Ok(mut vcu) = Vcu::new(nedc::nedc(), &DriverConfig::default(), &VcuConfig::default()) else { return };
    let inp = inputs(40.0);
    let mut k = 0u32;
    c.bench_function("Vcu::step", |b| {
        b.iter(|| {
            k = (k + 1) % 118_000;
            black_box(vcu.step(dt * k, dt, black_box(&inp)))
        })
    });

    let Ok(mut node) = VcuNode::new(nedc::nedc(), &DriverConfig::default(), &VcuConfig::default()) else {
        return;
    };
    let mut senders = [E2eSender::new(), E2eSender::new(), E2eSender::new()];
    let mut index = 0u64;
    let mut tx = Vec::with_capacity(8);
    c.bench_function("VcuNode::tick", |b| {
        b.iter_batched_ref(
            || plant_frames(&mut senders, 40.0),
            |rx| {
                tx.clear();
                index += 1;
                node.tick(&Tick::nominal(index % 118_000), rx, &mut tx);
                black_box(tx.len())
            },
            criterion::BatchSize::SmallInput,
        )
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
