//! Lockstep over an in-memory bus: each node sees exactly its peer's frames of
//! the right tick, and the run is deterministic.

use evsil_dbc::msg::{SilPlantTruth, VcuBrakeCmd};
use evsil_dbc::{CanFrame, Message, Node, RxFrame, Tick};
use evsil_node::lockstep::{run, LockstepConfig};
use evsil_node::protocol::Role;
use std::time::Duration;

/// Sends one frame carrying its tick index per tick; records what it saw.
struct Probe {
    name: &'static str,
    master: bool,
    ticks: u64,
    seen: Vec<(u64, Vec<f64>)>,
    counts: Vec<(u64, u64)>,
}

impl Node for Probe {
    fn name(&self) -> &'static str {
        self.name
    }
    fn tick(&mut self, tick: &Tick, rx: &[RxFrame], tx: &mut Vec<CanFrame>) {
        let mut got = Vec::new();
        for f in rx {
            if let Ok(m) = SilPlantTruth::decode(&f.frame) {
                got.push(m.distance);
            }
            if let Ok(m) = VcuBrakeCmd::decode(&f.frame) {
                got.push(m.hyd_brake_torque_req);
            }
        }
        self.seen.push((tick.index, got));
        self.counts.push((tick.frames_sent, tick.frames_received));
        let v = tick.index as f64;
        let frame = if self.master {
            SilPlantTruth { distance: v, ..Default::default() }.encode()
        } else {
            VcuBrakeCmd { hyd_brake_torque_req: v, ..Default::default() }.encode()
        };
        if let Ok(f) = frame {
            tx.push(f);
            tx.push(f); // two frames per tick
        }
    }
    fn finished(&self) -> bool {
        self.master && self.seen.len() as u64 >= self.ticks
    }
}

/// What a node saw: per tick, the values of its peer's frames.
type Seen = Vec<(u64, Vec<f64>)>;

fn one_run() -> (Seen, Seen) {
    let (m, f, _) = one_run_counts();
    (m, f)
}

/// Per tick: (frames sent, frames received) as the shell told the node.
type Counts = (Vec<(u64, u64)>, Vec<(u64, u64)>);

fn one_run_counts() -> (Seen, Seen, Counts) {
    let ((mtx, mut mrx), (ftx, mut frx)) = mem_pair();
    let cfg = |role| LockstepConfig {
        role,
        peer_timeout: Duration::from_secs(5),
        max_time: None,
        bus: "mem".into(),
        recorder_window: None,
        session: evsil_node::protocol::Session(0x77),
        accept_testers: false,
        spin: evsil_node::lockstep::DEFAULT_SPIN,
    };
    let follower = std::thread::spawn(move || {
        let mut node = Probe { name: "vcu", master: false, ticks: 0, seen: Vec::new(), counts: Vec::new() };
        let r = run(&mut node, &ftx, &mut frx, &cfg(Role::Follower), &rt());
        (node.seen, node.counts, r.map(|r| r.frames_sent))
    });
    let mut node = Probe { name: "plant", master: true, ticks: 200, seen: Vec::new(), counts: Vec::new() };
    let rep = match run(&mut node, &mtx, &mut mrx, &cfg(Role::Master), &rt()) {
        Ok(r) => r,
        Err(e) => panic!("master: {e}"),
    };
    let (fseen, fcounts, fsent) = match follower.join() {
        Ok(v) => v,
        Err(_) => panic!("follower thread panicked"),
    };
    assert_eq!(rep.ticks, 200);
    assert_eq!(rep.exit_reason, "scenario end");
    // 2 frames + SIL_Tick per tick.
    assert_eq!(rep.frames_sent, 600);
    assert!(fsent.is_ok());
    (node.seen, fseen, (node.counts, fcounts))
}

#[test]
fn each_node_sees_its_peers_frames_of_the_right_tick() {
    let (master, follower) = one_run();
    assert_eq!(follower.len(), 200);
    for (k, got) in &follower {
        // The VCU at tick k sees the plant's two frames of tick k.
        assert_eq!(got, &vec![*k as f64, *k as f64], "follower tick {k}");
    }
    for (k, got) in &master {
        if *k == 0 {
            assert!(got.is_empty());
        } else {
            // The plant at tick k sees the VCU's answer to tick k-1.
            assert_eq!(got, &vec![(*k - 1) as f64, (*k - 1) as f64], "master tick {k}");
        }
    }
}

#[test]
fn lockstep_is_deterministic() {
    assert_eq!(one_run(), one_run());
}

#[test]
fn in_process_engine_gives_the_same_ticks_as_lockstep_over_a_bus() {
    let (master_bus, follower_bus, counts) = one_run_counts();
    let mut m = Probe { name: "plant", master: true, ticks: 200, seen: Vec::new(), counts: Vec::new() };
    let mut f = Probe { name: "vcu", master: false, ticks: 0, seen: Vec::new(), counts: Vec::new() };
    let mut frames = 0u64;
    let rep = evsil_node::inproc::run_pair(&mut m, &mut f, None, evsil_node::protocol::Session(0x77), |_| {
        frames += 1
    });
    assert_eq!(m.seen, master_bus);
    assert_eq!(f.seen, follower_bus);
    assert_eq!((m.counts, f.counts), counts, "in-band frame counters differ");
    assert_eq!(rep.master.frames_sent, 600);
    assert_eq!(frames, rep.master.frames_sent + rep.follower.frames_sent);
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
