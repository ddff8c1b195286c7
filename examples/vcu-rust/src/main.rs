//! Your own VCU in Rust: a PI speed controller as an [`evsil_dbc::Node`], run by the same
//! shells as evsil's VCU (lockstep and real time, [`evsil_node::run_process`]).
//!
//! ```text
//! cargo build --release -p evsil-example-vcu-rust
//! evsil run nedc --vcu target/release/vcu-rust
//! ```
//!
//! It takes the node arguments `evsil run` passes (`--bus --mode --session --report`, and
//! `--scenario`, not needed here) and follows the drive cycle of `EVSIL_CYCLE` (or `--cycle`).
//! The same control law as examples/vcu-c and examples/vcu-python.

use clap::Parser;
use evsil_dbc::e2e::E2eSender;
use evsil_dbc::msg::{self, defs, val};
use evsil_dbc::node::{send, send_auth_pdu, send_authenticated, NodeStats, TxCounts};
use evsil_dbc::secoc::{self, KeySet, SecocSender};
use evsil_dbc::{CanFrame, Message, Node, RxFrame, Tick};
use evsil_node::{run_process, Mode, Role, ShellArgs};
use std::path::PathBuf;
use std::process::ExitCode;

/// A PI speed controller as the VCU under test.
#[derive(Parser, Debug)]
#[command(name = "vcu-rust")]
struct Args {
    /// The drive cycle, CSV time_s,speed_kmh (default: $EVSIL_CYCLE, which evsil run sets).
    #[arg(long, env = "EVSIL_CYCLE")]
    cycle: PathBuf,
    /// The scenario (given by evsil run; not used: the cycle is enough).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Proportional gain, Nm per km/h.
    #[arg(long, default_value_t = 150.0)]
    kp: f64,
    /// Integral gain, Nm per km/h s.
    #[arg(long, default_value_t = 50.0)]
    ki: f64,
    /// SecOC key file (docs/secoc.md; default: $EVSIL_SECOC_KEYS, which evsil run passes on,
    /// else the documented insecure test keys).
    #[arg(long, env = secoc::KEYS_ENV, hide_env_values = true)]
    secoc_keys: Option<PathBuf>,
    #[command(flatten)]
    shell: ShellArgs,
}

/// Motor torque per m/s^2 of the default vehicle: the feed-forward.
const NM_PER_MPS2: f64 = 45.0;
/// Motor torque -> wheel torque, for the hydraulic brake's share.
const GEAR_RATIO: f64 = 11.886;

struct PiVcu {
    cycle: Vec<(f64, f64)>,
    /// Where the last look-up of t, t + 0.5 s and t - 0.5 s stopped in `cycle` (see [`speed_at`]).
    cursor: [usize; 3],
    kp: f64,
    ki: f64,
    integral: f64,
    esc: Option<msg::EscState>,
    mcu: Option<msg::McuState>,
    bms_seen: bool,
    motor_tx: E2eSender,
    brake_tx: E2eSender,
    status_tx: E2eSender,
    status_auth_tx: E2eSender,
    /// SecOC senders of VCU_MotorCmd, VCU_BrakeCmd and VCU_Status: the plant
    /// applies only authenticated commands.
    secoc: [SecocSender; 3],
    tx: TxCounts,
}

/// The cycle's speed at `t`: linear between rows, the first row's before it, the last one's after.
/// `at` is where the last look-up stopped: each tick moves it a row or two (either way) instead of a
/// scan from the start per look-up (range-cltc's cycle has some 359 000 rows). The row found is the
/// first `i >= 1` with `cycle[i].0 >= t`, as a scan from the start finds it.
fn speed_at(cycle: &[(f64, f64)], t: f64, at: &mut usize) -> f64 {
    let Some(&(t_first, v_first)) = cycle.first() else { return 0.0 };
    if t <= t_first {
        return v_first;
    }
    let n = cycle.len();
    let mut i = (*at).clamp(1, n);
    while i > 1 && cycle[i - 1].0 >= t {
        i -= 1;
    }
    while i < n && cycle[i].0 < t {
        i += 1;
    }
    *at = i;
    match (cycle.get(i - 1), cycle.get(i)) {
        (Some(&(t0, v0)), Some(&(t1, v1))) if t1 > t0 => v0 + (t - t0) / (t1 - t0) * (v1 - v0),
        (_, Some(&(_, v1))) => v1,
        _ => cycle.last().map_or(0.0, |p| p.1),
    }
}

/// A frame with an intact E2E CRC, decoded.
fn valid<M: Message>(f: &CanFrame) -> Option<M> {
    let d = f.data();
    (d.len() >= 2 && evsil_dbc::e2e::crc(f.id().raw() as u16, d, 0) == d[0])
        .then(|| M::decode(f).ok())
        .flatten()
}

impl Node for PiVcu {
    fn name(&self) -> &'static str {
        "vcu"
    }

    fn tick(&mut self, tick: &Tick, rx: &[RxFrame], tx: &mut Vec<CanFrame>) {
        for r in rx {
            let id = r.frame.id();
            if id == defs::ESC_STATE.id {
                self.esc = valid(&r.frame).or(self.esc);
            } else if id == defs::MCU_STATE.id {
                self.mcu = valid(&r.frame).or(self.mcu);
            } else if id == defs::BMS_STATE.id && valid::<msg::BmsState>(&r.frame).is_some() {
                self.bms_seen = true;
            }
        }
        let t = tick.now.as_secs_f64();
        let [now, ahead, behind] = &mut self.cursor;
        let target = speed_at(&self.cycle, t, now);
        let accel = (speed_at(&self.cycle, t + 0.5, ahead) - speed_at(&self.cycle, t - 0.5, behind)) / 3.6;
        let (mut torque, mut hyd) = (0.0, 0.0);
        let ready = self.bms_seen && self.esc.is_some() && self.mcu.is_some();
        if let (true, Some(esc), Some(mcu)) = (ready, self.esc, self.mcu) {
            let e = target - esc.vehicle_speed;
            if target < 0.1 && esc.vehicle_speed < 0.5 {
                self.integral = 0.0;
                hyd = 400.0; // standstill: hold with the brake
            } else {
                self.integral = (self.integral + self.ki * e * 0.01).clamp(-100.0, 100.0);
                let u = self.kp * e + self.integral + NM_PER_MPS2 * accel;
                if u >= 0.0 {
                    torque = u.min(mcu.motor_torque_max_drive);
                } else {
                    torque = u.max(-mcu.motor_torque_max_regen);
                    hyd = (torque - u) * GEAR_RATIO;
                }
            }
        }
        let mode = match (ready, torque < 0.0) {
            (false, _) => val::MotorMode::Standby,
            (true, true) => val::MotorMode::Regen,
            (true, false) => val::MotorMode::Drive,
        };
        let max_drive = self.mcu.map_or(0.0, |m| m.motor_torque_max_drive);
        let motor = msg::VcuMotorCmd { motor_mode: mode, motor_torque_req: torque, ..Default::default() };
        let brake = msg::VcuBrakeCmd { hyd_brake_torque_req: hyd, ..Default::default() };
        let status = msg::VcuStatus {
            vcu_state: if ready { val::VcuState::Drive } else { val::VcuState::Init },
            throttle_pedal: if torque > 0.0 && max_drive > 0.0 {
                (100.0 * torque / max_drive).min(100.0)
            } else {
                0.0
            },
            brake_pedal: if hyd > 0.0 || torque < 0.0 {
                ((hyd / GEAR_RATIO - torque.min(0.0)) / 3.0).min(100.0)
            } else {
                0.0
            },
            target_speed: target.max(0.0),
            ..Default::default()
        };
        let [m, b, s] = &mut self.secoc;
        send_authenticated("vcu", &motor, &mut self.motor_tx, Some(m), tx, &mut self.tx);
        send_authenticated("vcu", &brake, &mut self.brake_tx, Some(b), tx, &mut self.tx);
        let before = tx.len();
        send("vcu", &status, Some(&mut self.status_tx), tx, &mut self.tx);
        // VCU_Status is full: its authenticator follows in VCU_StatusAuth.
        if let Some(sent) = tx.get(before).copied() {
            let auth = msg::VcuStatusAuth::default();
            send_auth_pdu("vcu", &auth, &sent, &mut self.status_auth_tx, Some(s), tx, &mut self.tx);
        }
    }

    fn finished(&self) -> bool {
        false // the plant ends the run (lockstep: its last SIL_Tick)
    }

    fn stats(&self) -> NodeStats {
        NodeStats { tx: self.tx, ..NodeStats::default() }
    }
}

fn read_cycle(path: &std::path::Path) -> Result<Vec<(f64, f64)>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read the cycle {}: {e}", path.display()))?;
    let rows: Vec<(f64, f64)> = text
        .lines()
        .filter_map(|l| {
            let (a, b) = l.split_once(',')?;
            Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
        })
        .collect();
    if rows.len() < 2 {
        return Err(format!("{}: a drive cycle needs at least two rows time_s,speed_kmh", path.display()));
    }
    // Finite numbers, times in order: the look-ups (speed_at) walk the rows from where they last stopped.
    if let Some(bad) = rows.iter().position(|r| !r.0.is_finite() || !r.1.is_finite()) {
        return Err(format!("{}: row {} of the table is not two finite numbers", path.display(), bad + 1));
    }
    if let Some(back) = rows.windows(2).position(|w| w[1].0 < w[0].0) {
        return Err(format!(
            "{}: row {} of the table goes back in time: a drive cycle's times must not decrease",
            path.display(),
            back + 2
        ));
    }
    Ok(rows)
}

/// The SecOC senders of the three protected messages, with the keys of
/// `file`, else the documented insecure test keys.
fn secoc_senders(file: Option<&std::path::Path>) -> Result<[SecocSender; 3], Box<dyn std::error::Error>> {
    let keyed = secoc::keyed_messages();
    let keys = match file {
        Some(path) => KeySet::load(path, &keyed)?,
        None => KeySet::insecure_default(&keyed.iter().map(|(_, id)| *id).collect::<Vec<_>>()),
    };
    keys.warn_if_insecure();
    Ok([
        SecocSender::new(&secoc::MOTOR_CMD, &keys)?,
        SecocSender::new(&secoc::BRAKE_CMD, &keys)?,
        SecocSender::new(&secoc::STATUS, &keys)?,
    ])
}

fn main() -> ExitCode {
    let _log = evsil_node::process::init_logging();
    let args: Args = match evsil_node::process::parse_args() {
        Ok(a) => a,
        Err(code) => return code,
    };
    let cycle = match read_cycle(&args.cycle) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("vcu-rust: {e}");
            return ExitCode::from(2);
        }
    };
    let senders = secoc_senders(args.secoc_keys.as_deref());
    let secoc = match senders {
        Ok(s) => s,
        Err(e) => {
            eprintln!("vcu-rust: SecOC keys: {e}");
            return ExitCode::from(2);
        }
    };
    let mut node = PiVcu {
        cycle,
        cursor: [1; 3],
        kp: args.kp,
        ki: args.ki,
        integral: 0.0,
        esc: None,
        mcu: None,
        bms_seen: false,
        motor_tx: E2eSender::new(),
        brake_tx: E2eSender::new(),
        status_tx: E2eSender::new(),
        status_auth_tx: E2eSender::new(),
        secoc,
        tx: TxCounts::default(),
    };
    let result = run_process(&mut node, Role::Follower, &args.shell);
    if let Ok(r) = &result {
        // The shells count every frame handed to the bus (vcu.json's `frames_sent`), the lockstep
        // start-up announcements (SIL_TickAck 0xFFFFFFFF, their number a matter of start-up timing)
        // included; summary.json's `frames_sent.vcu` and report.md leave those out. Both are said
        // here: the node's own frames, plus one SIL_TickAck per lockstep tick, are the run's.
        let acks = if args.shell.mode() == Mode::Lockstep { r.ticks } else { 0 };
        let hello = (r.frames_sent + r.send_errors).saturating_sub(node.tx.sent + acks);
        eprintln!(
            "vcu-rust: {} ticks ({:.2} s), {} frames sent (summary.json's frames_sent.vcu) and {hello} start-up \
             announcements ({} in all: vcu.json's frames_sent), {} received, {} rejected by E2E ({})",
            r.ticks,
            r.sim_time_s,
            r.frames_sent.saturating_sub(hello),
            r.frames_sent,
            r.frames_received,
            r.e2e_rejected,
            r.exit_reason
        );
        return ExitCode::SUCCESS;
    }
    evsil_node::process::finish("vcu-rust", result)
}
