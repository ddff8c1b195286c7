//! Real time over an in-memory bus: two nodes on one tick grid, the VCU 5 ms
//! behind the plant, exchange frames tick by tick and stop together.

use evsil_dbc::msg::{SilPlantTruth, VcuBrakeCmd};
use evsil_dbc::{CanFrame, Message, Node, RxFrame, Tick};
use evsil_node::clock::monotonic_ns;
use evsil_node::protocol::Role;
use evsil_node::realtime::{run, RealtimeConfig};
use std::time::Duration;

struct Probe {
    master: bool,
    ticks: u64,
    seen: Vec<(u64, Vec<f64>)>,
}

impl Node for Probe {
    fn name(&self) -> &'static str {
        if self.master {
            "plant"
        } else {
            "vcu"
        }
    }
    fn tick(&mut self, tick: &Tick, rx: &[RxFrame], tx: &mut Vec<CanFrame>) {
        let got = rx
            .iter()
            .filter_map(|f| {
                SilPlantTruth::decode(&f.frame)
                    .map(|m| m.distance)
                    .or_else(|_| VcuBrakeCmd::decode(&f.frame).map(|m| m.hyd_brake_torque_req))
                    .ok()
            })
            .collect();
        self.seen.push((tick.index, got));
        let v = tick.index as f64;
        let f = if self.master {
            SilPlantTruth { distance: v, ..Default::default() }.encode()
        } else {
            VcuBrakeCmd { hyd_brake_torque_req: v, ..Default::default() }.encode()
        };
        if let Ok(f) = f {
            tx.push(f);
        }
    }
    fn finished(&self) -> bool {
        self.master && self.seen.len() as u64 >= self.ticks
    }
}

#[test]
fn follower_answers_the_same_tick_of_the_master() {
    let ((mtx, mrx), (ftx, frx)) = mem_pair();
    let start = monotonic_ns() + 50_000_000;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let cfg = |role, phase_ms| RealtimeConfig {
        role,
        start_at_ns: start,
        phase: Duration::from_millis(phase_ms),
        rt_priority: None,
        max_time: Some(Duration::from_secs(5)),
        bus: "mem".into(),
        stop: Some(stop.clone()),
        session: evsil_node::protocol::Session::DEFAULT,
    };
    let fcfg = cfg(Role::Follower, 5);
    let follower = std::thread::spawn(move || {
        let mut node = Probe { master: false, ticks: 0, seen: Vec::new() };
        let r = run(&mut node, &ftx, frx, &fcfg, rt());
        (node.seen, r)
    });
    let mut plant = Probe { master: true, ticks: 50, seen: Vec::new() };
    let rep = match run(&mut plant, &mtx, mrx, &cfg(Role::Master, 0), rt()) {
        Ok(r) => r,
        Err(e) => panic!("master: {e}"),
    };
    // Like `evsil run`: once the plant is done, the VCU is told to stop.
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (seen, frep) = match follower.join() {
        Ok(v) => v,
        Err(_) => panic!("follower panicked"),
    };
    let frep = match frep {
        Ok(r) => r,
        Err(e) => panic!("follower: {e}"),
    };
    assert_eq!(rep.ticks, 50);
    assert_eq!(frep.exit_reason, "signal", "the VCU runs until told to stop");
    // Frame conservation: the VCU received everything the plant sent; the plant
    // everything the VCU sent up to the plant's last tick.
    assert_eq!(rep.frames_sent, frep.frames_received);
    assert!(frep.frames_sent >= rep.frames_received);
    // With a 5 ms phase, the VCU sees the plant's frame of the same tick (allow
    // a few late ticks on a loaded machine).
    let aligned = seen.iter().filter(|(k, got)| got == &vec![*k as f64]).count();
    assert!(aligned >= 45, "only {aligned} of {} VCU ticks saw the plant's same-tick frame", seen.len());
    assert!(rep.tick_lateness_us.is_some());
}

fn rt() -> tokio::runtime::Runtime {
    match evsil_node::runtime() {
        Ok(rt) => rt,
        Err(e) => panic!("runtime: {e}"),
    }
}

/// Two endpoints of a fresh in-process bus: each sees the other's frames, never its own.
fn mem_pair() -> ((evsil_bus::BusTx, evsil_bus::BusRx), (evsil_bus::BusTx, evsil_bus::BusRx)) {
    match evsil_bus::Bus::mem_pair() {
        Ok((a, b)) => (a.split(), b.split()),
        Err(e) => panic!("mem bus: {e}"),
    }
}
