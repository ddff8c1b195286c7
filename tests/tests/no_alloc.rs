//! No heap allocation per tick on the hot path: the plant's step, the VCU's
//! step, both nodes' ticks (decode, E2E, model, encode) and the in-process
//! engine loop. An allocation per tick costs time in sweeps and, in real
//! time, a trip into the allocator (and possibly the kernel) inside the
//! 10 ms deadline.
//!
//! A counting global allocator (this test binary only) counts the
//! allocations made on the calling thread while a test's measured section
//! runs (the test harness's own threads are not counted). Each section runs
//! 1000 ticks after a warm-up that fills the buffers, table hints and
//! memos, and must allocate nothing.

use evsil_dbc::{CanFrame, Node, RxFrame, Tick, Timestamp, TICK};
use evsil_ecu::{
    BmsValues, DriveCycle, DriverConfig, EscValues, McuValues, Vcu, VcuConfig, VcuInputs, VcuNode,
};
use evsil_plant::{Plant, PlantInputs, PlantNode, PlantNodeConfig, PlantParams, Road};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

struct Counting;

thread_local! {
    /// Allocations on this thread while counting is on (None: off).
    static COUNT: Cell<Option<u64>> = const { Cell::new(None) };
}

fn note_alloc() {
    // `try_with`: the slot may be gone while the thread shuts down.
    let _ = COUNT.try_with(|c| {
        if let Some(n) = c.get() {
            c.set(Some(n + 1));
        }
    });
}

// SAFETY: every call is forwarded unchanged to the system allocator; the
// counter is a const-initialised thread-local Cell, which never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_alloc();
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_alloc();
        // SAFETY: same contract as ours.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_alloc();
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations `f` makes on this thread.
fn allocations<T>(f: impl FnOnce() -> T) -> (u64, T) {
    COUNT.with(|c| c.set(Some(0)));
    let out = f();
    let n = COUNT.with(|c| c.replace(None)).unwrap_or(0);
    (n, out)
}

type TestResult = Result<(), Box<dyn std::error::Error>>;

const TICKS: u64 = 1000;

#[test]
fn the_counter_sees_allocations() {
    let (n, v) = allocations(|| vec![1u8; 100]);
    assert_eq!((n, v.len()), (1, 100));
}

/// Full torque, cruise, full brake to a stop (the integrator's stop
/// bisection), standstill, pulling away: every branch of the step.
fn drive_inputs(k: u64) -> PlantInputs {
    match k % 1000 {
        0..=299 => PlantInputs { motor_torque_cmd_nm: 295.0, brake_torque_req_nm: 0.0 },
        300..=499 => PlantInputs { motor_torque_cmd_nm: 40.0, brake_torque_req_nm: 0.0 },
        500..=599 => PlantInputs { motor_torque_cmd_nm: -150.0, brake_torque_req_nm: 0.0 },
        600..=899 => PlantInputs { motor_torque_cmd_nm: 0.0, brake_torque_req_nm: 6000.0 },
        _ => PlantInputs { motor_torque_cmd_nm: 0.0, brake_torque_req_nm: 0.0 },
    }
}

#[test]
fn plant_step_does_not_allocate() -> TestResult {
    // A grade profile: the grade memo and the profile's table hint work too.
    let road = evsil_plant::RoadConfig {
        profile: Some(evsil_plant::GradeProfileConfig {
            distance_m: Some(vec![0.0, 200.0, 400.0, 10_000.0]),
            time_s: None,
            grade_pct: vec![0.0, 5.0, -3.0, 0.0],
        }),
        ..Default::default()
    }
    .build()?;
    let mut plant = Plant::new(&PlantParams::seed_default(), road)?;
    for k in 0..TICKS {
        plant.step(TICK * k as u32, TICK, &drive_inputs(k));
    }
    let (n, stopped) = allocations(|| {
        let mut stopped = 0;
        for k in TICKS..2 * TICKS {
            let out = plant.step(TICK * k as u32, TICK, &drive_inputs(k));
            stopped += u32::from(out.speed_mps == 0.0);
        }
        stopped
    });
    assert!(stopped > 0, "the drive must include a stop");
    assert_eq!(n, 0, "Plant::step allocated {n} times in {TICKS} ticks");
    Ok(())
}

fn vcu_inputs(k: u64) -> VcuInputs {
    let v = (k % 400) as f64 * 0.25;
    VcuInputs::healthy(
        McuValues {
            state: evsil_dbc::msg::val::McuState::Run,
            speed_rpm: v * 92.7,
            max_drive_nm: 294.0,
            max_regen_nm: 294.0,
            ..Default::default()
        },
        BmsValues {
            state: evsil_dbc::msg::val::BmsState::Normal,
            discharge_limit_kw: 200.0,
            charge_limit_kw: 100.0,
            soc_pct: 90.0,
            ..Default::default()
        },
        EscValues { vehicle_speed_kmh: v, hyd_brake_torque_nm: 0.0 },
    )
}

#[test]
fn vcu_step_does_not_allocate() -> TestResult {
    let cycle = evsil_ecu::cycle::nedc::nedc();
    let mut vcu = Vcu::new(cycle, &DriverConfig::default(), &VcuConfig::default())?;
    let dt = TICK;
    for k in 0..TICKS {
        vcu.step(TICK * k as u32, dt, &vcu_inputs(k));
    }
    let (n, drive) = allocations(|| {
        let mut drive = 0;
        for k in TICKS..2 * TICKS {
            let out = vcu.step(TICK * k as u32, dt, &vcu_inputs(k));
            drive += u32::from(out.motor_torque_req_nm != 0.0);
        }
        drive
    });
    assert!(drive > 0, "the VCU must be driving");
    assert_eq!(n, 0, "Vcu::step allocated {n} times in {TICKS} ticks");
    Ok(())
}

/// The two nodes wired back to back with buffers the caller owns, as the
/// shells do: plant tick k, its frames to the VCU, the VCU's tick k, its
/// frames back for the plant's tick k+1.
struct Pair {
    plant: PlantNode,
    vcu: VcuNode,
    p_out: Vec<CanFrame>,
    v_out: Vec<CanFrame>,
    p_rx: Vec<RxFrame>,
    v_rx: Vec<RxFrame>,
}

impl Pair {
    fn new(cycle: DriveCycle) -> Result<Self, Box<dyn std::error::Error>> {
        Ok(Self {
            plant: PlantNode::new(PlantNodeConfig::new(PlantParams::seed_default(), Road::flat()))?,
            vcu: VcuNode::new(cycle, &DriverConfig::default(), &VcuConfig::default())?,
            p_out: Vec::with_capacity(16),
            v_out: Vec::with_capacity(16),
            p_rx: Vec::with_capacity(16),
            v_rx: Vec::with_capacity(16),
        })
    }

    fn tick(&mut self, k: u64) -> usize {
        let tick = Tick { dt: if k == 0 { Duration::ZERO } else { TICK }, ..Tick::nominal(k) };
        self.p_out.clear();
        self.plant.tick(&tick, &self.p_rx, &mut self.p_out);
        self.v_rx.clear();
        self.v_rx.extend(self.p_out.iter().map(|f| RxFrame::new(Timestamp(0), *f)));
        self.v_out.clear();
        self.vcu.tick(&tick, &self.v_rx, &mut self.v_out);
        self.p_rx.clear();
        self.p_rx.extend(self.v_out.iter().map(|f| RxFrame::new(Timestamp(0), *f)));
        self.p_out.len() + self.v_out.len()
    }
}

#[test]
fn node_ticks_do_not_allocate() -> TestResult {
    // The NEDC from its start: standstill, pull-away, cruise, braking to a
    // stop; 1000 ticks include every 100th tick's statistics frames.
    let mut pair = Pair::new(evsil_ecu::cycle::nedc::nedc())?;
    for k in 0..TICKS {
        pair.tick(k);
    }
    let (n, frames) = allocations(|| (TICKS..2 * TICKS).map(|k| pair.tick(k)).sum::<usize>());
    assert!(frames >= 8 * TICKS as usize, "{frames} frames in {TICKS} ticks");
    let (vcu, plant) = (pair.vcu.stats().e2e_total(), pair.plant.stats().e2e_total());
    assert!(vcu.ok > 0 && plant.ok > 0 && vcu.rejected() + plant.rejected() == 0, "{vcu:?} {plant:?}");
    assert_eq!(n, 0, "PlantNode::tick + VcuNode::tick allocated {n} times in {TICKS} ticks");
    Ok(())
}

/// Allocations of one whole `run_pair` over `seconds` of the NEDC.
fn engine_allocations(seconds: u64) -> Result<(u64, u64), Box<dyn std::error::Error>> {
    let mut cfg = PlantNodeConfig::new(PlantParams::seed_default(), Road::flat());
    cfg.duration = Some(Duration::from_secs(seconds));
    let mut plant = PlantNode::new(cfg)?;
    let mut vcu =
        VcuNode::new(evsil_ecu::cycle::nedc::nedc(), &DriverConfig::default(), &VcuConfig::default())?;
    let mut frames = 0u64;
    let (n, report) = allocations(|| {
        evsil_node::inproc::run_pair(
            &mut plant,
            &mut vcu,
            None,
            evsil_node::protocol::Session::DEFAULT,
            |_| frames += 1,
        )
    });
    assert!(frames > 0);
    Ok((n, report.master.ticks))
}

#[test]
fn the_in_process_engine_loop_does_not_allocate_per_tick() -> TestResult {
    // Set-up and teardown (buffers, histograms, reports) allocate the same
    // in a short and a long run; 1000 more ticks must add nothing.
    let (short, short_ticks) = engine_allocations(20)?;
    let (long, long_ticks) = engine_allocations(30)?;
    assert_eq!(long_ticks - short_ticks, TICKS);
    assert!(short > 0, "the counter must see the run's set-up");
    assert_eq!(long, short, "1000 more ticks made {} more allocations", long as i64 - short as i64);
    Ok(())
}

#[test]
fn the_lockstep_gate_reuses_its_buffers() -> TestResult {
    use evsil_node::protocol::marker::tick_frame;
    use evsil_node::protocol::{Gate, Role};
    // The VCU's gate, fed one tick of the plant's frames at a time, as over the bus.
    let mut pair = Pair::new(evsil_ecu::cycle::nedc::nedc())?;
    let mut gate = Gate::new(Role::Follower, evsil_node::protocol::Session::DEFAULT);
    let mut run = |gate: &mut Gate, k: u64| -> usize {
        pair.tick(k);
        let marker =
            tick_frame(evsil_node::protocol::Session::DEFAULT, k as u32, pair.p_out.len(), true, false);
        for f in pair.p_out.iter().chain(marker.iter()) {
            gate.push(RxFrame::new(Timestamp(0), *f));
        }
        match gate.poll() {
            Some(r) => {
                let n = r.frames.len();
                gate.recycle(r.frames);
                n
            }
            None => 0,
        }
    };
    for k in 0..TICKS {
        run(&mut gate, k);
    }
    let (n, released) = allocations(|| (TICKS..2 * TICKS).map(|k| run(&mut gate, k)).sum::<usize>());
    assert!(released >= 6 * TICKS as usize, "{released} frames released in {TICKS} ticks");
    assert_eq!(n, 0, "the gate allocated {n} times in {TICKS} ticks");
    Ok(())
}
