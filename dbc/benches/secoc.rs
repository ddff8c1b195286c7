//! The cost of SecOC per tick, side by side with E2E alone: what the VCU does
//! to send its three protected messages (`VCU_MotorCmd`, `VCU_BrakeCmd`,
//! `VCU_Status` + `VCU_StatusAuth`) and what the plant does to receive them.
//! One iteration = one tick of one node. `secoc/mac` is one truncated
//! AES-128-CMAC (the unit of both).

use criterion::{criterion_group, criterion_main, Criterion};
use evsil_dbc::e2e::{E2eConfig, E2eReceiver, E2eSender};
use evsil_dbc::msg::{defs, val, VcuBrakeCmd, VcuMotorCmd, VcuStatus, VcuStatusAuth};
use evsil_dbc::secoc::{self, KeySet, MacKey, SecocConfig, SecocReceiver, SecocSender};
use evsil_dbc::{CanFrame, Message};
use std::hint::black_box;

struct Vcu {
    e2e: [E2eSender; 4],
    sec: Option<[SecocSender; 3]>,
}

impl Vcu {
    fn new(secured: bool, keys: &KeySet) -> Self {
        let sec = secured.then(|| {
            [&secoc::MOTOR_CMD, &secoc::BRAKE_CMD, &secoc::STATUS].map(|p| match SecocSender::new(p, keys) {
                Ok(s) => s,
                Err(e) => panic!("{e}"),
            })
        });
        Self { e2e: Default::default(), sec }
    }

    /// One tick's protected frames.
    fn tick(&mut self, torque: f64, out: &mut Vec<CanFrame>) {
        out.clear();
        let m =
            VcuMotorCmd { motor_mode: val::MotorMode::Drive, motor_torque_req: torque, ..Default::default() };
        let b = VcuBrakeCmd { hyd_brake_torque_req: 10.0, ..Default::default() };
        let s = VcuStatus { vcu_state: val::VcuState::Drive, target_speed: torque, ..Default::default() };
        let (Ok(mut fm), Ok(mut fb), Ok(mut fs)) = (m.encode(), b.encode(), s.encode()) else { return };
        let _ = self.e2e[0].protect(&defs::VCU_MOTOR_CMD, &mut fm);
        let _ = self.e2e[1].protect(&defs::VCU_BRAKE_CMD, &mut fb);
        let _ = self.e2e[2].protect(&defs::VCU_STATUS, &mut fs);
        if let Some([sm, sb, ss]) = self.sec.as_mut() {
            let _ = sm.authenticate(&mut fm);
            let _ = sb.authenticate(&mut fb);
            if let Ok(mut fa) = VcuStatusAuth::default().encode() {
                let _ = self.e2e[3].protect(&defs::VCU_STATUS_AUTH, &mut fa);
                let _ = ss.authenticate_into(&fs, &mut fa);
                out.extend([fm, fb, fs, fa]);
                return;
            }
        }
        out.extend([fm, fb, fs]);
    }
}

struct Plant {
    e2e: [E2eReceiver; 4],
    sec: Option<[SecocReceiver; 3]>,
}

impl Plant {
    fn new(secured: bool, keys: &KeySet) -> Self {
        let c = E2eConfig::default();
        let sec = secured.then(|| {
            [&secoc::MOTOR_CMD, &secoc::BRAKE_CMD, &secoc::STATUS].map(|p| {
                match SecocReceiver::new(p, keys, SecocConfig::default()) {
                    Ok(r) => r,
                    Err(e) => panic!("{e}"),
                }
            })
        });
        Self {
            e2e: [
                E2eReceiver::new(&defs::VCU_MOTOR_CMD, c),
                E2eReceiver::new(&defs::VCU_BRAKE_CMD, c),
                E2eReceiver::new(&defs::VCU_STATUS, c),
                E2eReceiver::new(&defs::VCU_STATUS_AUTH, c),
            ],
            sec,
        }
    }

    /// Receives one tick's frames; the number applied.
    fn tick(&mut self, frames: &[CanFrame]) -> usize {
        let mut applied = 0;
        let ok = |v: secoc::SecocVerdict| usize::from(v == secoc::SecocVerdict::Ok);
        if let Some(f) = frames.first() {
            if self.e2e[0].receive::<VcuMotorCmd>(f).is_ok() {
                applied += self.sec.as_mut().map_or(1, |s| ok(s[0].verify(f)));
            }
        }
        if let Some(f) = frames.get(1) {
            if self.e2e[1].receive::<VcuBrakeCmd>(f).is_ok() {
                applied += self.sec.as_mut().map_or(1, |s| ok(s[1].verify(f)));
            }
        }
        if let Some(f) = frames.get(2) {
            if self.e2e[2].receive::<VcuStatus>(f).is_ok() {
                match (self.sec.as_mut(), frames.get(3)) {
                    (Some(s), Some(a)) if self.e2e[3].receive::<VcuStatusAuth>(a).is_ok() => {
                        applied += ok(s[2].verify_pair(f, a));
                    }
                    (None, _) => applied += 1,
                    _ => {}
                }
            }
        }
        for r in &mut self.e2e {
            r.end_cycle();
        }
        if let Some(s) = self.sec.as_mut() {
            for r in s {
                r.end_cycle();
            }
        }
        applied
    }
}

fn bench(c: &mut Criterion) {
    let keys = KeySet::insecure_default(&[0xA0, 0xA1, 0xA2]);
    let mut g = c.benchmark_group("secoc");
    let mk = MacKey::new(&secoc::Key::insecure_default(0xA0));
    g.bench_function("mac", |b| b.iter(|| mk.truncated(0xA0, black_box(&[1, 2, 3]), black_box(42))));
    for (name, secured) in [("vcu_tick_e2e_only", false), ("vcu_tick_e2e_secoc", true)] {
        let mut v = Vcu::new(secured, &keys);
        let mut out = Vec::with_capacity(4);
        let mut t = 0.0;
        g.bench_function(name, |b| {
            b.iter(|| {
                t = (t + 0.1) % 100.0;
                v.tick(t, &mut out);
                black_box(out.len())
            })
        });
    }
    for (name, secured) in [("plant_tick_e2e_only", false), ("plant_tick_e2e_secoc", true)] {
        // Pre-built ticks of an authenticated stream (the plant's work only).
        let mut v = Vcu::new(true, &keys);
        let ticks: Vec<Vec<CanFrame>> = (0..4096)
            .map(|i| {
                let mut out = Vec::new();
                v.tick(f64::from(i % 100), &mut out);
                out
            })
            .collect();
        let mut p = Plant::new(secured, &keys);
        let mut i = 0usize;
        g.bench_function(name, |b| {
            b.iter(|| {
                // A fresh receiver per pass of the 4096 ticks (the stream restarts).
                if i.is_multiple_of(ticks.len()) {
                    p = Plant::new(secured, &keys);
                }
                let n = p.tick(&ticks[i % ticks.len()]);
                i += 1;
                black_box(n)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
