//! Macro benchmark of the in-process engine on a whole drive cycle, per
//! simulated second: what `evsil run SCENARIO --bus mem` spends outside its
//! log and report, and the plant model alone over the same inputs.
//!
//! Not a criterion bench (one sample is a whole cycle, 180 000 ticks for
//! CLTC-P): it runs one warm-up and `--repeat N` timed runs of each part and
//! reports min / median / mean / max, like `bench/fastsim/fastsim_cltc.py`
//! does for FASTSim, so the two can be compared side by side.
//!
//! ```sh
//! cargo bench -p evsil-tests --bench engine -- \
//!     [--scenario scenarios/cltc.toml] [--repeat 20] [--json bench/out/evsil_engine.json]
//! ```
//!
//! Parts timed:
//! * `engine`: [`evsil_node::inproc::run_pair`] with the scenario's plant and
//!   VCU: every frame encoded, E2E protected, passed through the in-memory
//!   bus, checked and decoded, 10 ms ticks (the plant integrates each with
//!   its RK4 sub-steps); the frames go to a counting sink instead of a log.
//! * `plant_only`: [`evsil_plant::Plant::step`] over the torque and brake
//!   inputs the engine run applied, tick by tick: the vehicle model alone,
//!   which is what FASTSim's `walk()` is.
//! * `setup`: building both nodes from the parsed scenario.

use evsil_dbc::{Node, RxFrame, Tick, Timestamp, TICK};
use evsil_ecu::{CycleConfig, DriverConfig, VcuConfig, VcuNode};
use evsil_plant::{Plant, PlantInputs, PlantNode, PlantNodeConfig, PlantOutputs, PlantSection, RoadConfig};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

type BoxError = Box<dyn std::error::Error>;

struct Args {
    scenario: PathBuf,
    repeat: usize,
    json: Option<PathBuf>,
    /// Time only the engine (for profiling it alone).
    engine_only: bool,
}

fn parse_args() -> Result<Args, BoxError> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut args =
        Args { scenario: root.join("scenarios/cltc.toml"), repeat: 20, json: None, engine_only: false };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            // cargo bench passes --bench to every harness = false target.
            "--bench" => {}
            "--scenario" => args.scenario = it.next().ok_or("--scenario needs a path")?.into(),
            "--repeat" => {
                let v = it.next().ok_or("--repeat needs a number")?;
                args.repeat = v.parse().map_err(|_| format!("--repeat {v}: not a whole number"))?;
                if args.repeat == 0 {
                    return Err("--repeat must be at least 1".into());
                }
            }
            "--json" => args.json = Some(it.next().ok_or("--json needs a path")?.into()),
            "--engine-only" => args.engine_only = true,
            other => {
                return Err(format!(
                    "unknown argument {other:?} (--scenario, --repeat, --json, --engine-only)"
                )
                .into())
            }
        }
    }
    Ok(args)
}

/// The scenario's sections, parsed once; nodes are built from them per run.
struct Setup {
    name: String,
    cycle: evsil_ecu::DriveCycle,
    driver: DriverConfig,
    vcu: VcuConfig,
    plant: PlantNodeConfig,
}

fn section<T: serde::de::DeserializeOwned + Default>(doc: &toml::Table, key: &str) -> Result<T, BoxError> {
    match doc.get(key) {
        None => Ok(T::default()),
        Some(v) => Ok(v.clone().try_into().map_err(|e: toml::de::Error| format!("[{key}]: {e}"))?),
    }
}

fn load(path: &Path) -> Result<Setup, BoxError> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let doc: toml::Table = text.parse().map_err(|e| format!("{}: {e}", path.display()))?;
    let cycle_cfg: CycleConfig = section(&doc, "cycle")?;
    // cargo runs benches in the package folder: relative cycle folders are
    // also tried from the workspace root, where the user typed them.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut dirs = evsil_ecu::cycle::search::path_from_env();
    let from_root: Vec<PathBuf> = dirs.iter().filter(|d| d.is_relative()).map(|d| root.join(d)).collect();
    dirs.extend(from_root);
    let cycle = cycle_cfg.load(&dirs).map_err(|e| format!("{}: {e}", path.display()))?;
    let road: RoadConfig = section(&doc, "road")?;
    let plant: PlantSection = section(&doc, "plant")?;
    let base = path.parent().unwrap_or(Path::new("."));
    let mut cfg = PlantNodeConfig::new(plant.load(base)?, road.build()?);
    let duration = match doc.get("duration").and_then(|v| v.as_float().or(v.as_integer().map(|i| i as f64))) {
        Some(d) => d,
        None => cycle.end_time_s(),
    };
    cfg.duration = Some(Duration::from_secs_f64(duration));
    let name = doc.get("name").and_then(|v| v.as_str()).unwrap_or("scenario").to_string();
    Ok(Setup { name, cycle, driver: section(&doc, "driver")?, vcu: section(&doc, "vcu")?, plant: cfg })
}

fn nodes(s: &Setup) -> Result<(PlantNode, VcuNode), BoxError> {
    Ok((PlantNode::new(s.plant.clone())?, VcuNode::new(s.cycle.clone(), &s.driver, &s.vcu)?))
}

/// A hash to tell whether an optimisation changed anything, bit for bit:
/// FNV-1a's multiply, taken a 64-bit word at a time with a rotation so the
/// high bits reach the low ones. Not FNV-1a byte by byte: the engine's frames
/// are hashed inside the timed run (the sink of `run_pair`), and thirteen
/// dependent multiplies per frame were 7 % of it (perf); a frame is now three
/// steps.
#[derive(Clone, Copy)]
struct FrameHash(u64);

impl FrameHash {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }

    fn word(&mut self, w: u64) {
        self.0 = (self.0 ^ w).wrapping_mul(0x0100_0000_01b3).rotate_left(29);
    }

    /// One frame: its ID, length and payload (zero-padded to 8 bytes).
    fn frame(&mut self, f: &evsil_dbc::CanFrame) {
        let mut data = [0u8; 8];
        let n = f.data().len().min(8);
        data[..n].copy_from_slice(&f.data()[..n]);
        self.word(u64::from(f.id().raw()));
        self.word(n as u64);
        self.word(u64::from_le_bytes(data));
    }

    fn bytes(&mut self, b: &[u8]) {
        for x in b {
            self.word(u64::from(*x));
        }
    }
}

/// One engine run: ticks, frames, simulated seconds and a hash of every
/// frame (ID and payload) in bus order.
fn engine_run(s: &Setup) -> Result<(u64, u64, f64, u64), BoxError> {
    let (mut plant, mut vcu) = nodes(s)?;
    let mut frames = 0u64;
    let mut hash = FrameHash::new();
    let rep = evsil_node::inproc::run_pair(
        &mut plant,
        &mut vcu,
        None,
        evsil_node::protocol::Session::DEFAULT,
        |f| {
            frames += 1;
            hash.frame(f);
        },
    );
    Ok((rep.master.ticks, frames, rep.master.sim_time_s, hash.0))
}

/// The inputs the plant applied in each tick of an engine run (the same
/// loop as `run_pair`, keeping the plant's inputs after every tick).
fn applied_inputs(s: &Setup) -> Result<Vec<PlantInputs>, BoxError> {
    let (mut plant, mut vcu) = nodes(s)?;
    let (mut m_out, mut f_out, mut m_rx, mut f_rx) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut inputs = Vec::new();
    for k in 0u64.. {
        let dt = if k == 0 { Duration::ZERO } else { TICK };
        let tick = Tick { index: k, now: TICK * k as u32, dt, ..Default::default() };
        m_out.clear();
        plant.tick(&tick, &m_rx, &mut m_out);
        inputs.push(*plant.inputs());
        f_rx.clear();
        f_rx.extend(m_out.iter().map(|f| RxFrame::new(Timestamp(0), *f)));
        f_out.clear();
        vcu.tick(&tick, &f_rx, &mut f_out);
        m_rx.clear();
        m_rx.extend(f_out.iter().map(|f| RxFrame::new(Timestamp(0), *f)));
        if plant.finished() {
            break;
        }
    }
    Ok(inputs)
}

/// The plant alone over recorded inputs: the step of tick k+1 integrates
/// with the inputs of tick k, as in `PlantNode::tick`.
/// Returns a hash of the plant's outputs after every step (their `Debug`
/// form prints every f64 exactly), computed after the timed loop.
fn plant_run(s: &Setup, inputs: &[PlantInputs], outputs: &mut Vec<PlantOutputs>) -> Result<u64, BoxError> {
    let mut plant = Plant::new(&s.plant.params, s.plant.road.clone())?;
    outputs.clear();
    for (k, u) in inputs.iter().enumerate().take(inputs.len().saturating_sub(1)) {
        outputs.push(plant.step(TICK * k as u32, TICK, std::hint::black_box(u)));
    }
    Ok(outputs.len() as u64)
}

fn outputs_hash(outputs: &[PlantOutputs]) -> u64 {
    let mut h = FrameHash::new();
    for o in outputs {
        h.bytes(format!("{o:?}").as_bytes());
    }
    h.0
}

#[derive(serde::Serialize)]
struct Stats {
    min: f64,
    median: f64,
    mean: f64,
    max: f64,
}

fn stats_ms(samples: &[Duration]) -> Stats {
    let mut ms: Vec<f64> = samples.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    ms.sort_by(f64::total_cmp);
    let n = ms.len();
    let median = if n == 0 {
        0.0
    } else if n % 2 == 1 {
        ms[n / 2]
    } else {
        0.5 * (ms[n / 2 - 1] + ms[n / 2])
    };
    Stats {
        min: ms.first().copied().unwrap_or(0.0),
        median,
        mean: ms.iter().sum::<f64>() / n.max(1) as f64,
        max: ms.last().copied().unwrap_or(0.0),
    }
}

/// CPU time of the calling thread: on a machine shared with other work it
/// moves less than the wall clock when the scheduler takes the core away.
fn thread_cpu_time() -> Duration {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; the clock exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts);
    }
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

/// Wall-clock and CPU-time samples of `repeat` runs after one warm-up run.
struct Samples {
    wall: Vec<Duration>,
    cpu: Vec<Duration>,
}

fn time<T>(repeat: usize, mut f: impl FnMut() -> Result<T, BoxError>) -> Result<(Samples, T), BoxError> {
    let mut out = f()?; // warm-up: page faults, caches, branch predictors
    let mut s = Samples { wall: Vec::with_capacity(repeat), cpu: Vec::with_capacity(repeat) };
    for _ in 0..repeat {
        let (c0, t0) = (thread_cpu_time(), Instant::now());
        out = f()?;
        s.wall.push(t0.elapsed());
        s.cpu.push(thread_cpu_time().saturating_sub(c0));
    }
    Ok((s, out))
}

fn main() -> Result<(), BoxError> {
    let args = parse_args()?;
    let setup = load(&args.scenario)?;
    let (setup_t, _) = time(args.repeat, || nodes(&setup))?;
    let setup_t = setup_t.wall;
    let (engine_t, (ticks, frames, sim_s, frames_hash)) = time(args.repeat, || engine_run(&setup))?;
    if args.engine_only {
        let (engine, cpu) = (stats_ms(&engine_t.wall), stats_ms(&engine_t.cpu));
        eprintln!(
            "evsil {}: engine median {:.1} ms (CPU {:.1} ms), frames {frames_hash:016x}",
            setup.name, engine.median, cpu.median
        );
        return Ok(());
    }
    let inputs = applied_inputs(&setup)?;
    let mut outputs = Vec::with_capacity(inputs.len());
    let (plant_t, steps) = time(args.repeat, || plant_run(&setup, &inputs, &mut outputs))?;
    let distance_m = outputs.last().map_or(0.0, |o| o.distance_m);
    let engine = stats_ms(&engine_t.wall);
    let plant = stats_ms(&plant_t.wall);
    let (engine_cpu, plant_cpu) = (stats_ms(&engine_t.cpu), stats_ms(&plant_t.cpu));
    let per_sim_s = |median_ms: f64| median_ms * 1e3 / sim_s.max(1e-9);
    let report = serde_json::json!({
        "scenario": setup.name,
        "scenario_file": args.scenario.display().to_string(),
        "cycle": setup.cycle.name(),
        "sim_seconds": sim_s,
        "tick_s": TICK.as_secs_f64(),
        "ticks": ticks,
        "frames": frames,
        "frames_hash": format!("{frames_hash:016x}"),
        "repeat": args.repeat,
        "sub_step_s": setup.plant.params.sub_step_s,
        "rust_backtrace_env": {
            "RUST_BACKTRACE": std::env::var("RUST_BACKTRACE").ok(),
            "RUST_LIB_BACKTRACE": std::env::var("RUST_LIB_BACKTRACE").ok(),
        },
        "setup_ms": stats_ms(&setup_t),
        "engine_ms": engine,
        "engine_cpu_ms": engine_cpu,
        "engine_us_per_sim_second_median": per_sim_s(engine.median),
        "engine_ns_per_tick_median": engine.median * 1e6 / ticks.max(1) as f64,
        "engine_realtime_factor_median": sim_s / (engine.median / 1e3),
        "plant_only_ms": plant,
        "plant_only_cpu_ms": plant_cpu,
        "plant_only_steps": steps,
        "plant_only_distance_m": distance_m,
        "plant_only_outputs_hash": format!("{:016x}", outputs_hash(&outputs)),
        "plant_only_us_per_sim_second_median": per_sim_s(plant.median),
        "plant_only_ns_per_step_median": plant.median * 1e6 / steps.max(1) as f64,
    });
    let text = serde_json::to_string_pretty(&report)?;
    println!("{text}");
    if let Some(p) = &args.json {
        if let Some(dir) = p.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(p, text + "\n").map_err(|e| format!("{}: {e}", p.display()))?;
    }
    eprintln!(
        "evsil {}: engine median {:.1} ms (CPU {:.1}) = {:.2} us/sim-s ({} ticks, {} frames); \
         plant only {:.1} ms (CPU {:.1}) = {:.2} us/sim-s",
        setup.name,
        engine.median,
        engine_cpu.median,
        per_sim_s(engine.median),
        ticks,
        frames,
        plant.median,
        plant_cpu.median,
        per_sim_s(plant.median)
    );
    Ok(())
}
