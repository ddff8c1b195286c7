//! Cost of one 10 ms tick: the bare model (`Plant::step`) and the network
//! adapter around it (`PlantNode::tick`: decode, E2E, physics, encode).

use criterion::{criterion_group, criterion_main, Criterion};
use evsil_dbc::e2e::E2eSender;
use evsil_dbc::msg::{self, defs, val};
use evsil_dbc::{CanFrame, Message, Node, RxFrame, Tick, Timestamp};
use evsil_plant::{Plant, PlantInputs, PlantNode, PlantNodeConfig, PlantParams, Road};
use std::hint::black_box;
use std::time::Duration;

const TICK: Duration = Duration::from_millis(10);

fn plant_step(c: &mut Criterion) {
    let Ok(mut plant) = Plant::new(&PlantParams::seed_default(), Road::constant(2.0, false)) else {
        return;
    };
    plant.set_speed(20.0);
    let u = PlantInputs { motor_torque_cmd_nm: 60.0, brake_torque_req_nm: 0.0 };
    let mut now = Duration::ZERO;
    c.bench_function("Plant::step (10 ms tick, default SubStep)", |b| {
        b.iter(|| {
            let out = plant.step(now, TICK, black_box(&u));
            now += TICK;
            // Keep cruising: don't let the state run away over millions of iterations.
            if out.speed_mps > 40.0 || out.soc_pct < 50.0 {
                plant.set_speed(20.0);
                plant.set_soc(90.0);
            }
            black_box(out)
        })
    });
}

fn node_tick(c: &mut Criterion) {
    let Ok(mut node) = PlantNode::new(PlantNodeConfig::new(PlantParams::seed_default(), Road::flat())) else {
        return;
    };
    node.plant_mut().set_speed(20.0);
    let (mut ms, mut bs) = (E2eSender::new(), E2eSender::new());
    let mut index = 1u64;
    let mut tx = Vec::with_capacity(16);
    c.bench_function("PlantNode::tick (2 commands in, 5-7 frames out)", |b| {
        b.iter(|| {
            let mut rx = Vec::with_capacity(2);
            let m = msg::VcuMotorCmd {
                motor_mode: val::MotorMode::Drive,
                motor_torque_req: 40.0,
                ..Default::default()
            };
            if let Ok(mut f) = m.encode() {
                let _ = ms.protect(&defs::VCU_MOTOR_CMD, &mut f);
                rx.push(RxFrame::new(Timestamp(0), f));
            }
            if let Ok(mut f) = (msg::VcuBrakeCmd { hyd_brake_torque_req: 0.0, ..Default::default() }).encode()
            {
                let _ = bs.protect(&defs::VCU_BRAKE_CMD, &mut f);
                rx.push(RxFrame::new(Timestamp(0), f));
            }
            tx.clear();
            node.tick(&Tick::nominal(index), black_box(&rx), &mut tx);
            index += 1;
            // Millions of iterations would drain the pack: stay in the driving regime.
            if index.is_multiple_of(10_000) {
                node.plant_mut().set_soc(90.0);
                node.plant_mut().set_speed(20.0);
            }
            black_box(tx.len());
            let _: &[CanFrame] = &tx;
        })
    });
}

criterion_group!(benches, plant_step, node_tick);
criterion_main!(benches);
