//! The trace built from synthetic logs: one row per tick, the VCU values of
//! row k are its answer to tick k, values equal the encoded ones within an
//! LSB, bad frames are counted and do not shift the pairing, and the same
//! input gives the same bytes.

#[allow(unused_imports)]
use evsil_report as report;
mod support;

use evsil_dbc::msg::{BmsState, EscState, McuState, SilTick, VcuStatus};
use evsil_dbc::{CanFrame, CanId, Message, Timestamp};
use report::{analyze, Mode, NodeReport, RunMeta, TraceRow};
use support::*;

fn meta() -> RunMeta {
    RunMeta::new("synthetic", Mode::Lockstep, "mem://test")
}

fn report(node: &str, sent: u64) -> NodeReport {
    NodeReport { node: node.into(), frames_sent: sent, ..Default::default() }
}

/// Asserts that row `row` carries the plant values of tick `plant_k` and the VCU answer to tick `vcu_k`.
fn assert_row(row: &TraceRow, plant_k: u32, vcu_k: u32, p: &Profile) {
    let close = |what: &str, got: Option<f64>, want: f64, lsb: f64| {
        let got = got.unwrap_or(f64::NAN);
        assert!((got - want).abs() <= lsb * 0.5 + 1e-9, "tick {}: {what} = {got}, want {want}", row.tick);
    };
    close("speed", row.speed_kmh(), (p.speed_kmh)(plant_k), 0.01);
    close("torque", row.torque_nm(), motor_torque_nm(plant_k), 0.5);
    close("soc", row.soc_pct(), soc_pct(plant_k), 0.1);
    close("current", row.pack_current_a(), pack_current_a(plant_k), 0.5);
    close("distance", row.distance_m(), (p.distance_m)(plant_k), 0.01);
    close("energy out", row.energy_out_wh(), (p.energy_out_wh)(plant_k), 0.01);
    close("throttle", row.throttle_pct(), (p.throttle_pct)(vcu_k), 0.1);
    close("brake", row.brake_pct(), brake_pct(vcu_k), 0.1);
    close("target", row.target_speed_kmh(), (p.target_kmh)(vcu_k), 0.01);
    close("torque request", row.torque_req_nm(), torque_req_nm(vcu_k), 0.1);
    close("hydraulic request", row.hyd_brake_req_nm(), hyd_req_nm(vcu_k), 0.5);
}

#[test]
fn one_row_per_tick_paired_with_the_vcu_answer() {
    let p = Profile::default();
    for lockstep in [true, false] {
        let (frames, plant_sent, vcu_sent) = clean_run(p, 1234, lockstep);
        let a = analyze(frames, &meta(), &[report("plant", plant_sent), report("vcu", vcu_sent)]);
        let rows = a.rows();
        assert_eq!(rows.len(), 1234);
        for (k, row) in rows.iter().enumerate() {
            let k = k as u32;
            assert_eq!(row.tick, k);
            assert_row(row, k, k, &p);
            assert_eq!(row.missing().count(), 0, "tick {k}");
            let faults: Vec<&str> = row.faults().collect();
            let want: Vec<&str> =
                [(k.is_multiple_of(7), "FaultE2eCrc"), (k.is_multiple_of(11), "FaultSocLow")]
                    .iter()
                    .filter(|(on, _)| *on)
                    .map(|(_, n)| *n)
                    .collect();
            assert_eq!(faults, want, "tick {k}");
        }
        let s = &a.summary;
        assert!(s.log_complete, "{:?}", s.frames_logged);
        assert_eq!(s.frames_logged.plant, plant_sent);
        assert_eq!(s.frames_logged.vcu, vcu_sent);
        assert_eq!(s.frames_total, plant_sent + vcu_sent);
        assert!(s.scenario_completed);
        assert_eq!((s.ticks_missing, s.ticks_unanswered, s.frames_undecodable), (0, 0, 0));
        assert!(a.notes.is_empty(), "{:?}", a.notes);
    }
}

#[test]
fn csv_cells_are_the_encoded_values() -> Result<(), String> {
    let p = Profile::default();
    let (frames, _, _) = clean_run(p, 300, true);
    let a = analyze(frames, &meta(), &[]);
    let mut out = Vec::new();
    a.write_trace_csv(&mut out).map_err(|e| e.to_string())?;
    let text = String::from_utf8(out).map_err(|e| e.to_string())?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    assert_eq!(header.first(), Some(&"time_s"));
    for col in ["speed_kmh", "torque_regen_nm", "hyd_brake_req_nm", "faults", "motor_mode", "vcu_state"] {
        assert!(header.contains(&col), "{col} missing from {header:?}");
    }
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap_or(usize::MAX);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 300);
    let cell = |k: usize, name: &str| rows.get(k).and_then(|r| r.get(col(name))).copied().unwrap_or("?");
    // Tick 123: speed 1.23 km/h, torque (123-500)*0.5 = -188.5 Nm, throttle 12.3 %, VCU regen request.
    assert_eq!(cell(123, "time_s"), "1.23");
    assert_eq!(cell(123, "speed_kmh"), "1.23");
    assert_eq!(cell(123, "torque_nm"), "-188.5");
    assert_eq!(cell(123, "torque_drive_nm"), "0.0");
    assert_eq!(cell(123, "torque_regen_nm"), "188.5");
    assert_eq!(cell(123, "throttle_pct"), "12.3");
    assert_eq!(cell(123, "torque_req_nm"), "-437.7");
    assert_eq!(cell(123, "motor_mode"), "REGEN");
    assert_eq!(cell(123, "vcu_state"), "DRIVE");
    assert_eq!(cell(123, "mcu_state"), "RUN");
    assert_eq!(cell(123, "bms_state"), "NORMAL");
    assert_eq!(cell(123, "motor_speed_rpm"), "-7508");
    assert_eq!(cell(123, "pack_voltage_v"), "330.75");
    assert_eq!(cell(123, "accel_mps2"), "-0.877");
    assert_eq!(cell(123, "faults"), "");
    assert_eq!(cell(154, "faults"), "FaultE2eCrc|FaultSocLow");
    assert_eq!(cell(123, "missing"), "");
    Ok(())
}

fn summary_and_trace(
    frames: Vec<(Timestamp, CanFrame)>,
    meta: &RunMeta,
) -> Result<(Vec<u8>, String), String> {
    let a = analyze(frames, meta, &[report("plant", 10), report("vcu", 20)]);
    let mut csv = Vec::new();
    a.write_trace_csv(&mut csv).map_err(|e| e.to_string())?;
    Ok((csv, a.summary_json().map_err(|e| e.to_string())?))
}

#[test]
fn identical_input_gives_identical_bytes() -> Result<(), String> {
    let (frames, _, _) = clean_run(Profile::default(), 2000, true);
    let (csv1, json1) = summary_and_trace(frames.clone(), &meta())?;
    let (csv2, json2) = summary_and_trace(frames.clone(), &meta())?;
    assert_eq!(csv1, csv2);
    assert_eq!(json1, json2);
    // Another mode over the same frames (an in-process run): the same trace.
    let mem = RunMeta::new("synthetic", Mode::Mem, "mem://");
    let (csv3, json3) = summary_and_trace(frames, &mem)?;
    assert_eq!(csv1, csv3);
    assert_ne!(json1, json3, "mode and bus are in the summary");
    Ok(())
}

/// Within half an LSB of the encoded value.
fn near(got: Option<f64>, want: f64, lsb: f64) {
    let got = got.unwrap_or(f64::NAN);
    assert!((got - want).abs() <= lsb * 0.5 + 1e-9, "{got} vs {want}");
}

fn tick(t: &mut [TickFrames], k: usize) -> &mut TickFrames {
    match t.get_mut(k) {
        Some(x) => x,
        None => panic!("no tick {k}"),
    }
}

fn corrupt(f: &mut CanFrame) {
    if let Some(b) = f.data_mut().get_mut(3) {
        *b ^= 0x40;
    }
}

#[test]
fn bad_frames_are_counted_and_do_not_shift_the_pairing() -> Result<(), String> {
    let p = Profile::default();
    let mut bench = FakeBench::new(p, true);
    let mut t = ticks(&mut bench, 400);
    let (plant_sent, vcu_sent) = (bench.plant_sent(), bench.vcu_sent());
    // Tick 30: BMS_State corrupted on the way (CRC fails).
    if let Some(i) = position(&tick(&mut t, 30).plant, BmsState::ID) {
        corrupt(&mut tick(&mut t, 30).plant[i]);
    }
    // Tick 50: the VCU's VCU_Status lost.
    tick(&mut t, 50).vcu.retain(|f| f.id() != VcuStatus::ID);
    // Tick 70: MCU_State lost, and a short ESC_State (wrong length) injected before the real one.
    tick(&mut t, 70).plant.retain(|f| f.id() != McuState::ID);
    let short = CanFrame::new(EscState::ID, &[1, 2, 3]).map_err(|e| e.to_string())?;
    tick(&mut t, 70).plant.insert(0, short);
    // Tick 90: foreign frames between plant and VCU, and an error frame.
    let foreign = CanFrame::new(CanId::Standard(0x555), &[0xAA; 8]).map_err(|e| e.to_string())?;
    let ext = CanFrame::new(CanId::Extended(0x18DA_F110), &[2, 0x10, 3]).map_err(|e| e.to_string())?;
    tick(&mut t, 90).vcu.splice(0..0, [foreign, ext, CanFrame::error(0x4, [0; 8])]);
    // Tick 110: a corrupted VCU_MotorCmd (the VCU's answer to 110 holds the request of 109).
    if let Some(i) = position(&tick(&mut t, 110).vcu, evsil_dbc::msg::VcuMotorCmd::ID) {
        corrupt(&mut tick(&mut t, 110).vcu[i]);
    }
    // Tick 150: the VCU answers late, after the plant's first frame of tick 151 (real time).
    let late: Vec<CanFrame> = std::mem::take(&mut tick(&mut t, 150).vcu);
    tick(&mut t, 151).plant.splice(1..1, late);
    // Tick 200: the SIL_Tick marker is lost. Row 199 must still carry the answer to 199.
    tick(&mut t, 200).plant.retain(|f| f.id() != SilTick::ID);
    // Tick 250: a replayed SIL_Tick of tick 100 before the real one (ignored).
    let replay =
        SilTick { tick_index: 100, tick_frames: 5, tick_lockstep: true, tick_end: false, tick_session: 0 }
            .encode()
            .map_err(|e| e.to_string())?;
    tick(&mut t, 250).plant.insert(2, replay);
    // Tick 300: the VCU does not answer at all.
    tick(&mut t, 300).vcu.clear();
    // Forged future SIL_Ticks: after the VCU's answer to 350, and before the VCU's answer to 360
    // (with TickEnd set). The plant's next tick continues from before each: both are dropped.
    let forged = |index: u32, end: bool| {
        SilTick { tick_index: index, tick_frames: 5, tick_lockstep: true, tick_end: end, tick_session: 0 }
            .encode()
    };
    tick(&mut t, 350).vcu.push(forged(4_000_000_000, false).map_err(|e| e.to_string())?);
    tick(&mut t, 360).vcu.insert(0, forged(1_000_000, true).map_err(|e| e.to_string())?);

    let a = analyze(log(&t), &meta(), &[report("plant", plant_sent), report("vcu", vcu_sent)]);
    let rows = a.rows();
    assert_eq!(rows.len(), 399, "one row per tick marker");
    assert_eq!(a.trace.ticks.missing, 1);
    assert_eq!(a.trace.ticks.out_of_order, 3, "one replayed, two forged");
    assert_eq!(a.trace.ticks.unanswered, 1);
    let row = |k: u32| -> &TraceRow {
        match rows.iter().find(|r| r.tick == k) {
            Some(r) => r,
            None => panic!("no row for tick {k}"),
        }
    };
    assert!(rows.iter().all(|r| r.tick != 200), "the lost tick has no row");
    for r in rows {
        let k = r.tick;
        match k {
            30 => {
                // BMS values held from tick 29; everything else from 30.
                assert_eq!(r.soc_pct(), row(29).soc_pct());
                assert_eq!(r.missing().collect::<Vec<_>>(), ["BMS_State"]);
                near(r.speed_kmh(), (p.speed_kmh)(30), 0.01);
            }
            50 => {
                assert_eq!(r.throttle_pct(), row(49).throttle_pct(), "VCU_Status held");
                near(r.torque_req_nm(), torque_req_nm(50), 0.1);
                assert_eq!(r.missing().collect::<Vec<_>>(), ["VCU_Status"]);
            }
            70 => {
                assert_eq!(r.torque_nm(), row(69).torque_nm(), "MCU_State held");
                near(r.speed_kmh(), (p.speed_kmh)(70), 0.01); // the real ESC_State after the short one
            }
            110 => {
                near(r.torque_req_nm(), torque_req_nm(109), 0.1);
                near(r.throttle_pct(), (p.throttle_pct)(110), 0.1);
            }
            300 => {
                near(r.throttle_pct(), (p.throttle_pct)(299), 0.1); // unanswered: held
                assert_eq!(r.missing().count(), 3);
            }
            _ => assert_row(r, k, k, &p),
        }
    }
    let s = &a.summary;
    assert_eq!(s.frames_e2e_invalid, 2);
    assert_eq!(s.frames_undecodable, 1);
    assert_eq!(s.frames_logged.other, 3);
    // The plant lost MCU_State(70) and SIL_Tick(200), plus the corrupted BMS_State; the replayed
    // and the two forged SIL_Ticks are logged with a plant ID: logged = sent - 3 + 3.
    assert_eq!(s.frames_logged.plant, plant_sent);
    assert!(!s.scenario_completed || rows.last().map(|r| r.tick) == Some(399));
    assert!(!s.log_complete);
    // The VCU lost VCU_Status(50), its corrupted VCU_MotorCmd(110) and all 6 frames of tick 300.
    assert_eq!(s.frames_logged.vcu, vcu_sent - 8);
    let note = format!("log incomplete: vcu sent {vcu_sent} frames, {} logged", vcu_sent - 8);
    assert!(a.notes.contains(&note), "{:?}", a.notes);
    assert!(a.notes.iter().any(|n| n.contains("E2E CRC")), "{:?}", a.notes);
    Ok(())
}

#[test]
fn truncated_and_empty_logs_never_panic() {
    let (frames, _, _) = clean_run(Profile::default(), 50, false);
    // Cut in the middle of tick 20's plant frames: the last row is tick 19.
    let tick_19 = frames.iter().position(|(_, f)| SilTick::decode(f).is_ok_and(|t| t.tick_index == 19));
    let cut = tick_19.map_or(0, |i| i + 1 + 3 + 2); // SIL_Tick(19), the VCU's 3 frames, 2 plant frames
    let a = analyze(frames.iter().copied().take(cut), &meta(), &[]);
    assert_eq!(a.rows().last().map(|r| r.tick), Some(19));
    assert!(!a.summary.scenario_completed);
    assert!(a.notes.iter().any(|n| n.contains("cut short")));
    assert!(a.notes.iter().any(|n| n.starts_with("plant wrote no node report")));

    let empty = analyze(std::iter::empty(), &meta(), &[]);
    assert!(empty.rows().is_empty());
    assert_eq!(empty.summary.sim_time_s, 0.0);
    assert_eq!(empty.summary.v_max_kmh, None);

    // Garbage only: every frame counted, no row.
    let junk: Vec<(Timestamp, CanFrame)> = (0..100u16)
        .filter_map(|i| CanFrame::new(CanId::Standard(i * 20), &[i as u8; 3]).ok())
        .map(|f| (Timestamp(0), f))
        .collect();
    let a = analyze(junk, &meta(), &[]);
    let s = &a.summary;
    assert_eq!(s.frames_total, 100);
    assert_eq!(
        s.frames_total,
        s.frames_logged.plant
            + s.frames_logged.vcu
            + s.frames_logged.other
            + s.frames_undecodable
            + s.frames_e2e_invalid
    );
}

#[test]
fn a_recorded_log_file_gives_the_same_trace_as_its_frames() -> Result<(), Box<dyn std::error::Error>> {
    let (frames, plant_sent, vcu_sent) = clean_run(Profile::default(), 500, false);
    let path = std::env::temp_dir().join(format!("evsil-report-bus-{}.log", std::process::id()));
    let mut w = evsil_dbc::log::candump::Writer::create(&path)?;
    for (i, (ts, f)) in frames.iter().enumerate() {
        w.write(*ts, "vcan0", f)?;
        if i == 100 {
            w.flush()?;
            drop(w);
            // A line a fault script might leave in the middle of a log.
            let mut file = std::fs::OpenOptions::new().append(true).open(&path)?;
            std::io::Write::write_all(&mut file, b"(1700000000.000000) vcan0 not-a-frame\n")?;
            w = evsil_dbc::log::candump::Writer::new(std::io::BufWriter::new(file).into_inner()?);
        }
    }
    w.finish()?;
    let reports = [report("plant", plant_sent), report("vcu", vcu_sent)];
    let from_file = report::analyze_log(&path, &meta(), &reports);
    let _ = std::fs::remove_file(&path);
    let from_file = from_file?;
    let direct = analyze(frames, &meta(), &reports);
    assert_eq!(from_file.rows(), direct.rows());
    assert_eq!(from_file.summary, direct.summary);
    assert!(from_file.notes.iter().any(|n| n.contains("1 lines skipped")), "{:?}", from_file.notes);
    assert!(matches!(
        report::analyze_log(std::path::Path::new("/nonexistent/bus.log"), &meta(), &[]),
        Err(report::ReportError::Read { .. })
    ));
    Ok(())
}

#[test]
fn random_frames_never_panic_and_rows_stay_in_tick_order() {
    // A deterministic generator (64-bit LCG): IDs of the DBC and around it, any length, any bytes,
    // mixed into a clean run so that valid and invalid frames interleave.
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        (state >> 33) as u32
    };
    let ids = [
        0xA0u16, 0xA1, 0xA2, 0x120, 0x130, 0x140, 0x700, 0x701, 0x710, 0x711, 0x720, 0x721, 0x730, 0x731,
        0x7FF,
    ];
    let (clean, _, _) = clean_run(Profile::default(), 3000, true);
    let mut frames = Vec::new();
    for (ts, f) in clean {
        frames.push((ts, f));
        if next() % 3 == 0 {
            let id = ids.get(next() as usize % ids.len()).copied().unwrap_or(0);
            let len = (next() % 9) as usize;
            let data: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            let f = match next() % 10 {
                0 => CanFrame::remote(CanId::Standard(id), len as u8),
                1 => CanFrame::error(next() & 0x1FFF_FFFF, [next() as u8; 8]),
                2 => CanFrame::new(CanId::Extended(u32::from(id)), &data).unwrap_or(f),
                _ => CanFrame::new(CanId::Standard(id), &data).unwrap_or(f),
            };
            frames.push((ts, f));
        }
    }
    let a = analyze(frames, &meta(), &[]);
    let s = &a.summary;
    assert_eq!(
        s.frames_total,
        s.frames_logged.plant
            + s.frames_logged.vcu
            + s.frames_logged.other
            + s.frames_undecodable
            + s.frames_e2e_invalid
    );
    assert!(a.rows().windows(2).all(|w| w[0].tick < w[1].tick), "rows out of tick order");
    // The random SIL_Tick frames (stale or future indices) cost no genuine tick its row.
    assert_eq!(a.rows().len(), 3000, "{:?}", a.trace.ticks);
    assert_eq!(a.trace.ticks.missing, 0);
    assert!(a.trace.ticks.out_of_order > 10, "{:?}", a.trace.ticks);
    let mut csv = Vec::new();
    assert!(a.write_trace_csv(&mut csv).is_ok());
}
