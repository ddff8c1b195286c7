//! Reference traces from the libraries themselves, to check an FMU against:
//! the plant node driven with typed `VCU_*` frames as the bench's VCU sends
//! them, SecOC authenticated with the VCU's helpers (not through the FMU's
//! generic signal bridge or [`crate::auth`]).

use evsil_dbc::e2e::E2eSender;
use evsil_dbc::msg::{self, val};
use evsil_dbc::node::{send, send_auth_pdu, send_authenticated, TxCounts};
use evsil_dbc::secoc::{self, KeySet, SecocError, SecocSender};
use evsil_dbc::{CanFrame, Node, RxFrame, Tick, Timestamp, TICK};
use evsil_plant::PlantNode;
use std::time::Duration;

/// One row of a plant reference trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantRow {
    /// Time, s.
    pub time_s: f64,
    /// Unquantised speed, km/h.
    pub speed_kmh: f64,
    /// Speed as published in `ESC_State` (quantised), km/h.
    pub vehicle_speed: f64,
}

/// The plant's trace when the torque `torque_nm[k]` is requested (mode
/// DRIVE) at time `k * 10 ms`: as on the bench, the plant's tick `k + 1`
/// reads the request of tick `k`. One row per tick, `torque_nm.len()` ticks
/// after tick 0. The frames are authenticated with `keys` (the plant's).
pub fn plant_trace(
    mut node: PlantNode,
    keys: &KeySet,
    torque_nm: &[f64],
) -> Result<Vec<PlantRow>, SecocError> {
    let mut rows = Vec::with_capacity(torque_nm.len() + 1);
    let (mut motor_tx, mut brake_tx, mut status_tx) = (E2eSender::new(), E2eSender::new(), E2eSender::new());
    let mut status_auth_tx = E2eSender::new();
    let mut motor_sec = SecocSender::new(&secoc::MOTOR_CMD, keys)?;
    let mut brake_sec = SecocSender::new(&secoc::BRAKE_CMD, keys)?;
    let mut status_sec = SecocSender::new(&secoc::STATUS, keys)?;
    let mut counts = TxCounts::default();
    let mut rx: Vec<RxFrame> = Vec::new();
    let mut tx: Vec<CanFrame> = Vec::new();
    let mut frames: Vec<CanFrame> = Vec::new();
    for k in 0..=torque_nm.len() as u64 {
        let now = TICK * k as u32;
        let tick = Tick { index: k, now, dt: if k == 0 { Duration::ZERO } else { TICK }, ..Tick::default() };
        tx.clear();
        node.tick(&tick, &rx, &mut tx);
        rows.push(PlantRow {
            time_s: now.as_secs_f64(),
            speed_kmh: node.outputs().speed_kmh,
            vehicle_speed: tx
                .iter()
                .find(|f| f.id() == msg::defs::ESC_STATE.id)
                .and_then(|f| <msg::EscState as evsil_dbc::Message>::decode(f).ok())
                .map_or(f64::NAN, |m| m.vehicle_speed),
        });
        let Some(t) = torque_nm.get(k as usize) else { break };
        frames.clear();
        let motor = msg::VcuMotorCmd {
            motor_mode: val::MotorMode::Drive,
            motor_torque_req: *t,
            ..Default::default()
        };
        let (n, c, f) = ("reference", &mut counts, &mut frames);
        send_authenticated(n, &motor, &mut motor_tx, Some(&mut motor_sec), f, c);
        send_authenticated(n, &msg::VcuBrakeCmd::default(), &mut brake_tx, Some(&mut brake_sec), f, c);
        send(n, &msg::VcuStatus::default(), Some(&mut status_tx), f, c);
        if let Some(st) = f.last().copied() {
            let auth = msg::VcuStatusAuth::default();
            send_auth_pdu(n, &auth, &st, &mut status_auth_tx, Some(&mut status_sec), f, c);
        }
        rx = frames.iter().map(|f| RxFrame::new(Timestamp(now.as_nanos() as u64), *f)).collect();
    }
    Ok(rows)
}
