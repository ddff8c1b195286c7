//! `trace.csv`: one line per trace row, numbers in fixed decimals matching
//! each signal's DBC resolution (so the same rows always give the same bytes),
//! unknown values (message never received) empty.

use super::fixed::Fixed;
use super::trace::{msg_bit, scale, TraceRow};
use std::io::Write;

type Cell = fn(&TraceRow, &mut Vec<u8>);

/// A trace column: header name (with its unit) and how a row prints it.
pub struct Column {
    /// Header name.
    pub name: &'static str,
    /// Its cells are names (states, lists of names), not numbers.
    pub text: bool,
    cell: Cell,
}

fn num(row: &TraceRow, bit: u8, f: Fixed, counts: i64, out: &mut Vec<u8>) {
    if row.known & bit != 0 {
        f.write(counts, out);
    }
}

fn text(v: Option<&str>, out: &mut Vec<u8>) {
    if let Some(s) = v {
        out.extend_from_slice(s.as_bytes());
    }
}

fn joined<'a>(names: impl Iterator<Item = &'a str>, out: &mut Vec<u8>) {
    for (i, n) in names.enumerate() {
        if i > 0 {
            out.push(b'|');
        }
        out.extend_from_slice(n.as_bytes());
    }
}

macro_rules! col {
    ($name:literal, |$r:ident, $o:ident| $body:expr) => {
        Column { name: $name, text: false, cell: |$r: &TraceRow, $o: &mut Vec<u8>| $body }
    };
    (text $name:literal, |$r:ident, $o:ident| $body:expr) => {
        Column { name: $name, text: true, cell: |$r: &TraceRow, $o: &mut Vec<u8>| $body }
    };
}

/// True for a column whose cells are names ([`Column::text`]).
pub fn is_text_column(name: &str) -> bool {
    COLUMNS.iter().any(|c| c.text && c.name == name)
}

/// Every column, in file order.
pub static COLUMNS: &[Column] = &[
    col!("time_s", |r, o| scale::TIME_S.write(i64::from(r.tick), o)),
    col!("target_speed_kmh", |r, o| num(
        r,
        msg_bit::STATUS,
        scale::TARGET_SPEED_KMH,
        i64::from(r.vcu.target_speed),
        o
    )),
    col!("speed_kmh", |r, o| num(
        r,
        msg_bit::ESC,
        scale::VEHICLE_SPEED_KMH,
        i64::from(r.plant.vehicle_speed),
        o
    )),
    col!("throttle_pct", |r, o| num(r, msg_bit::STATUS, scale::PEDAL_PCT, i64::from(r.vcu.throttle), o)),
    col!("brake_pct", |r, o| num(r, msg_bit::STATUS, scale::PEDAL_PCT, i64::from(r.vcu.brake), o)),
    col!("torque_req_nm", |r, o| num(
        r,
        msg_bit::MOTOR_CMD,
        scale::TORQUE_REQ_NM,
        i64::from(r.vcu.torque_req),
        o
    )),
    col!("torque_nm", |r, o| num(
        r,
        msg_bit::MCU,
        scale::MOTOR_TORQUE_NM,
        i64::from(r.plant.motor_torque),
        o
    )),
    col!("torque_drive_nm", |r, o| num(
        r,
        msg_bit::MCU,
        scale::MOTOR_TORQUE_NM,
        i64::from(r.plant.motor_torque).max(0),
        o
    )),
    col!("torque_regen_nm", |r, o| num(
        r,
        msg_bit::MCU,
        scale::MOTOR_TORQUE_NM,
        (-i64::from(r.plant.motor_torque)).max(0),
        o
    )),
    col!("hyd_brake_req_nm", |r, o| num(
        r,
        msg_bit::BRAKE_CMD,
        scale::HYD_BRAKE_NM,
        i64::from(r.vcu.hyd_brake_req),
        o
    )),
    col!("hyd_brake_nm", |r, o| num(r, msg_bit::ESC, scale::HYD_BRAKE_NM, i64::from(r.plant.hyd_brake), o)),
    col!("motor_speed_rpm", |r, o| num(
        r,
        msg_bit::MCU,
        scale::MOTOR_SPEED_RPM,
        i64::from(r.plant.motor_speed),
        o
    )),
    col!("motor_power_kw", |r, o| num(
        r,
        msg_bit::MCU,
        scale::MOTOR_POWER_KW,
        i64::from(r.plant.motor_power),
        o
    )),
    col!("pack_voltage_v", |r, o| num(
        r,
        msg_bit::BMS,
        scale::PACK_VOLTAGE_V,
        i64::from(r.plant.pack_voltage),
        o
    )),
    col!("pack_current_a", |r, o| num(
        r,
        msg_bit::BMS,
        scale::PACK_CURRENT_A,
        i64::from(r.plant.pack_current),
        o
    )),
    col!("soc_pct", |r, o| num(r, msg_bit::BMS, scale::SOC_PCT, i64::from(r.plant.soc), o)),
    col!("discharge_limit_kw", |r, o| num(
        r,
        msg_bit::BMS,
        scale::POWER_LIMIT_KW,
        i64::from(r.plant.discharge_limit),
        o
    )),
    col!("charge_limit_kw", |r, o| num(
        r,
        msg_bit::BMS,
        scale::POWER_LIMIT_KW,
        i64::from(r.plant.charge_limit),
        o
    )),
    col!("grade_pct", |r, o| num(r, msg_bit::TRUTH, scale::GRADE_PCT, i64::from(r.plant.grade), o)),
    col!("distance_m", |r, o| num(r, msg_bit::TRUTH, scale::DISTANCE_M, i64::from(r.plant.distance), o)),
    col!("accel_mps2", |r, o| num(r, msg_bit::TRUTH, scale::ACCEL_MPS2, i64::from(r.plant.accel), o)),
    col!("energy_out_wh", |r, o| num(r, msg_bit::ENERGY, scale::ENERGY_WH, i64::from(r.plant.energy_out), o)),
    col!("energy_in_wh", |r, o| num(r, msg_bit::ENERGY, scale::ENERGY_WH, i64::from(r.plant.energy_in), o)),
    col!(text "vcu_state", |r, o| text(r.vcu_state(), o)),
    col!(text "mcu_state", |r, o| text(r.mcu_state(), o)),
    col!(text "bms_state", |r, o| text(r.bms_state(), o)),
    col!(text "motor_mode", |r, o| text(r.motor_mode(), o)),
    col!(text "faults", |r, o| joined(r.faults(), o)),
    col!(text "missing", |r, o| joined(r.missing(), o)),
];

/// The header line (without the newline).
pub fn header() -> String {
    COLUMNS.iter().map(|c| c.name).collect::<Vec<_>>().join(",")
}

/// Appends one row's line, newline included.
pub fn write_row(row: &TraceRow, line: &mut Vec<u8>) {
    for (i, c) in COLUMNS.iter().enumerate() {
        if i > 0 {
            line.push(b',');
        }
        (c.cell)(row, line);
    }
    line.push(b'\n');
}

/// Writes the whole trace (header, then one line per row).
pub fn write_trace<W: Write>(rows: &[TraceRow], out: W) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::with_capacity(1 << 16, out);
    out.write_all(header().as_bytes())?;
    out.write_all(b"\n")?;
    let mut line = Vec::with_capacity(256);
    for row in rows {
        line.clear();
        write_row(row, &mut line);
        out.write_all(&line)?;
    }
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_values_are_empty_and_names_are_joined() {
        let mut row = TraceRow { tick: 123, ..Default::default() };
        let mut line = Vec::new();
        write_row(&row, &mut line);
        let text = String::from_utf8_lossy(&line).into_owned();
        let cells: Vec<&str> = text.trim_end().split(',').collect();
        assert_eq!(cells.len(), COLUMNS.len());
        assert_eq!(cells[0], "1.23");
        assert!(cells[1..cells.len() - 1].iter().all(|c| c.is_empty()), "{text}");
        assert_eq!(cells[cells.len() - 1].split('|').count(), 8, "every message missing");

        row.known = msg_bit::MCU | msg_bit::STATUS;
        row.received = msg_bit::PLANT | msg_bit::VCU;
        row.plant.motor_torque = -241; // -120.5 Nm
        row.vcu.faults = 0b1000_1001;
        line.clear();
        write_row(&row, &mut line);
        let text = String::from_utf8_lossy(&line).into_owned();
        let get = |name: &str| -> String {
            let i = COLUMNS.iter().position(|c| c.name == name).unwrap_or(usize::MAX);
            text.trim_end().split(',').nth(i).unwrap_or("?").to_string()
        };
        assert_eq!(get("torque_nm"), "-120.5");
        assert_eq!(get("torque_drive_nm"), "0.0");
        assert_eq!(get("torque_regen_nm"), "120.5");
        assert_eq!(get("faults"), "FaultMcuTimeout|FaultE2eCrc|FaultMcuSafeOff");
        assert_eq!(get("vcu_state"), "INIT");
        assert_eq!(get("missing"), "");
    }
}
