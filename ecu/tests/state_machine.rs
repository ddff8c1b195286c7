//! States, transitions, fault reactions, recovery and the fault memory, on
//! `Vcu::step` with hand-made monitor results.

mod common;

use evsil_dbc::msg::val::{BmsState, McuState, MotorMode};
use evsil_ecu::cycle::DriveCycle;
use evsil_ecu::{
    DriverConfig, FaultCode, LinkStatus, SafeBrakePolicy, Vcu, VcuConfig, VcuInputs, VcuOutputs, VcuState,
};
use std::time::Duration;

const DT: Duration = Duration::from_millis(10);
type R = Result<(), Box<dyn std::error::Error>>;

/// A VCU following a constant 60 km/h target, with its tick counter.
struct Bench {
    vcu: Vcu,
    k: u32,
}

impl Bench {
    fn new(cal: VcuConfig) -> Result<Self, Box<dyn std::error::Error>> {
        Ok(Self { vcu: Vcu::new(DriveCycle::step(60.0, 1000.0)?, &DriverConfig::default(), &cal)?, k: 0 })
    }

    fn step(&mut self, inp: &VcuInputs) -> VcuOutputs {
        let out = self.vcu.step(DT * self.k, DT, inp);
        self.k += 1;
        out
    }

    fn now_s(&self) -> f64 {
        f64::from(self.k.saturating_sub(1)) * 0.01
    }

    /// Healthy ticks at 50 km/h (the driver wants full throttle).
    fn healthy(&mut self, n: u32) -> VcuOutputs {
        let mut out = self.step(&common::healthy(50.0));
        for _ in 1..n {
            out = self.step(&common::healthy(50.0));
        }
        out
    }

    fn to_drive(cal: VcuConfig) -> Result<Self, Box<dyn std::error::Error>> {
        let mut b = Self::new(cal)?;
        let out = b.healthy(50);
        assert_eq!(out.state, VcuState::Drive);
        Ok(b)
    }
}

fn with_esc_link(link: LinkStatus) -> VcuInputs {
    let mut i = common::healthy(50.0);
    i.esc_link = link;
    i
}

#[test]
fn init_ready_drive() -> R {
    let mut b = Bench::new(VcuConfig::default())?;
    // Nothing received yet: INIT, no torque, no fault, even once the links time out.
    for k in 0..10 {
        let link = LinkStatus { timed_out: k >= 2, ..LinkStatus::SILENT };
        let inp = VcuInputs { mcu_link: link, bms_link: link, esc_link: link, ..VcuInputs::default() };
        let out = b.step(&inp);
        assert_eq!(
            (out.state, out.motor_mode, out.motor_torque_req_nm),
            (VcuState::Init, MotorMode::Standby, 0.0)
        );
        assert!(!out.faults.any(), "{:?}", out.faults);
    }
    // Two of three: still INIT.
    let mut inp = common::healthy(0.0);
    inp.esc = None;
    inp.esc_link = LinkStatus { timed_out: true, ..LinkStatus::SILENT };
    assert_eq!(b.step(&inp).state, VcuState::Init);
    // First valid frame of each: READY; the next clean cycle: DRIVE.
    let out = b.step(&common::healthy(0.0));
    assert_eq!((out.state, out.motor_mode), (VcuState::Ready, MotorMode::Standby));
    let out = b.step(&common::healthy(0.0));
    assert_eq!((out.state, out.motor_mode), (VcuState::Drive, MotorMode::Drive));
    assert!(out.motor_torque_req_nm > 0.0, "target 60 km/h, standing: drives");
    Ok(())
}

#[test]
fn ready_waits_for_a_plant_that_can_drive() -> R {
    let mut b = Bench::new(VcuConfig::default())?;
    let mut inp = common::healthy(0.0);
    if let Some(x) = inp.bms.as_mut() {
        x.discharge_limit_kw = 0.0;
    }
    for _ in 0..20 {
        let out = b.step(&inp);
        assert_eq!(out.state, VcuState::Ready);
        assert!(!out.faults.any(), "plant content is judged from DRIVE on");
    }
    assert_eq!(b.step(&common::healthy(0.0)).state, VcuState::Drive);
    Ok(())
}

#[test]
fn timeout_goes_safe_in_the_same_cycle() -> R {
    let mut b = Bench::to_drive(VcuConfig::default())?;
    // Two silent cycles: not a timeout yet, DRIVE on the last values.
    for _ in 0..2 {
        let out = b.step(&with_esc_link(LinkStatus::SILENT));
        assert_eq!(out.state, VcuState::Drive);
        assert_ne!(out.motor_mode, MotorMode::SafeOff);
    }
    // The checker reports TIMEOUT: SAFE now, torque off, brakes on.
    let out = b.step(&with_esc_link(LinkStatus { timed_out: true, ..LinkStatus::SILENT }));
    assert_eq!(
        (out.state, out.motor_mode, out.motor_torque_req_nm),
        (VcuState::Safe, MotorMode::SafeOff, 0.0)
    );
    assert!(out.faults.esc_timeout && !out.faults.mcu_timeout && !out.faults.bms_timeout);
    // Controlled stop: 1800 kg x 2 m/s^2 x 0.34 m = 1224 Nm at least.
    assert!(out.hyd_brake_req_nm >= 1224.0 - 1e-9, "{}", out.hyd_brake_req_nm);
    assert_eq!(b.vcu.safe_entries(), 1);
    Ok(())
}

#[test]
fn each_link_timeout_sets_its_own_flag() -> R {
    for which in 0..3 {
        let mut b = Bench::to_drive(VcuConfig::default())?;
        let mut inp = common::healthy(50.0);
        let lost = LinkStatus { timed_out: true, ..LinkStatus::SILENT };
        match which {
            0 => inp.mcu_link = lost,
            1 => inp.bms_link = lost,
            _ => inp.esc_link = lost,
        }
        let out = b.step(&inp);
        assert_eq!(out.state, VcuState::Safe);
        assert_eq!(
            [out.faults.mcu_timeout, out.faults.bms_timeout, out.faults.esc_timeout],
            [which == 0, which == 1, which == 2]
        );
    }
    Ok(())
}

#[test]
fn sequence_errors_go_safe() -> R {
    let mut b = Bench::to_drive(VcuConfig::default())?;
    let mut inp = common::healthy(50.0);
    inp.mcu_link = LinkStatus { sequence_errors: 1, ..LinkStatus::OK };
    let out = b.step(&inp);
    assert_eq!((out.state, out.motor_torque_req_nm), (VcuState::Safe, 0.0));
    assert!(out.detected.contains(FaultCode::E2eSequence));
    assert!(out.faults.e2e_sequence && !out.faults.e2e_crc);
    Ok(())
}

#[test]
fn crc_errors_are_recorded_and_flagged_but_control_continues() -> R {
    let cal = VcuConfig::default();
    let mut b = Bench::to_drive(cal.clone())?;
    let mut inp = common::healthy(60.0);
    // A corrupted frame next to a valid one, every cycle (junk on the bus).
    inp.mcu_link = LinkStatus { crc_errors: 3, ..LinkStatus::OK };
    for _ in 0..50 {
        let out = b.step(&inp);
        assert_eq!(out.state, VcuState::Drive, "a corrupted frame costs a frame, not the drive");
        assert_ne!(out.motor_mode, MotorMode::SafeOff);
        assert!(out.detected.contains(FaultCode::E2eCrc) && out.faults.e2e_crc);
    }
    // The flag is held for record_flag_hold_cycles after the last one, then clears.
    for n in 1..=cal.record_flag_hold_cycles {
        assert!(b.healthy(1).faults.e2e_crc, "flag held {n} cycles after the last corrupted frame");
    }
    assert!(!b.healthy(1).faults.e2e_crc);
    assert_eq!(b.vcu.safe_entries(), 0);
    Ok(())
}

#[test]
fn zero_discharge_limit_and_bms_fault_go_safe() -> R {
    for bms_fault in [false, true] {
        let mut b = Bench::to_drive(VcuConfig::default())?;
        let mut inp = common::healthy(50.0);
        if let Some(x) = inp.bms.as_mut() {
            if bms_fault {
                x.state = BmsState::Fault;
            } else {
                x.discharge_limit_kw = 0.0;
            }
        }
        let out = b.step(&inp);
        assert_eq!((out.state, out.motor_mode), (VcuState::Safe, MotorMode::SafeOff));
        assert!(out.faults.discharge_limit);
        // While it lasts there is no recovery.
        for _ in 0..50 {
            assert_eq!(b.step(&inp).state, VcuState::Safe);
        }
    }
    Ok(())
}

#[test]
fn recovery_after_exactly_ten_clean_cycles_then_ramp_without_step() -> R {
    let cal = VcuConfig::default();
    let mut b = Bench::to_drive(cal.clone())?;
    let mut inp = common::healthy(50.0);
    inp.bms_link = LinkStatus { sequence_errors: 2, ..LinkStatus::OK };
    assert_eq!(b.step(&inp).state, VcuState::Safe);
    // A dirty cycle in between restarts the count.
    for _ in 0..5 {
        assert_eq!(b.healthy(1).state, VcuState::Safe);
    }
    assert_eq!(b.step(&with_esc_link(LinkStatus::SILENT)).state, VcuState::Safe);
    for n in 1..=9 {
        let out = b.healthy(1);
        assert_eq!(out.state, VcuState::Safe, "after {n} clean cycles");
        assert!(out.faults.e2e_sequence, "latched until recovery");
    }
    let out = b.healthy(1);
    assert_eq!(out.state, VcuState::Degraded, "the 10th clean cycle recovers");
    assert!(!out.faults.any(), "flags clear at recovery: {:?}", out.faults);
    assert_eq!(out.motor_torque_req_nm, 0.0);
    // Ramp-in: full throttle asked, torque limit grows by dt / ramp per tick.
    let max_step = common::T_MAX * DT.as_secs_f64() / cal.recovery_ramp_s + 1e-9;
    let mut last = out.motor_torque_req_nm;
    let mut ticks = 0;
    loop {
        let out = b.healthy(1);
        ticks += 1;
        assert!(out.motor_torque_req_nm - last <= max_step, "step of {} Nm", out.motor_torque_req_nm - last);
        assert!(out.pedals.throttle == 1.0);
        last = out.motor_torque_req_nm;
        if out.state == VcuState::Drive {
            break;
        }
        assert_eq!(out.state, VcuState::Degraded);
        assert!(ticks < 200, "never back to DRIVE");
    }
    // 1 s ramp at 10 ms: DRIVE on the 100th tick, at full torque.
    assert_eq!(ticks, 100);
    assert!((last - common::T_MAX).abs() < 1e-6);
    Ok(())
}

#[test]
fn soc_low_degrades_and_mcu_safe_off_removes_torque() -> R {
    let cal = VcuConfig::default();
    let mut b = Bench::to_drive(cal.clone())?;
    let mut inp = common::healthy(50.0);
    if let Some(x) = inp.bms.as_mut() {
        x.state = BmsState::SocLow;
    }
    let mut out = b.step(&inp);
    for _ in 0..20 {
        out = b.step(&inp);
    }
    assert_eq!(out.state, VcuState::Degraded);
    assert!(out.faults.soc_low);
    assert!((out.motor_torque_req_nm - cal.soc_low_torque_limit * common::T_MAX).abs() < 1e-9);
    // SOC back to normal: ramps back in, then DRIVE.
    let out = b.healthy(60);
    assert_eq!(out.state, VcuState::Drive);
    assert!(!out.faults.soc_low);

    // The MCU cuts torque on its own: after mcu_safe_off_cycles it is a fault.
    let mut inp = common::healthy(50.0);
    if let Some(m) = inp.mcu.as_mut() {
        m.state = McuState::SafeTorqueOff;
    }
    for _ in 1..cal.mcu_safe_off_cycles {
        assert_eq!(b.step(&inp).state, VcuState::Drive);
    }
    let out = b.step(&inp);
    assert_eq!((out.state, out.motor_torque_req_nm), (VcuState::Degraded, 0.0));
    assert!(out.faults.mcu_safe_off);
    let out = b.healthy(1);
    assert!(!out.faults.mcu_safe_off && out.motor_torque_req_nm <= common::T_MAX * 0.01 + 1e-9);
    Ok(())
}

#[test]
fn diagnostic_records_latch_first_last_and_count() -> R {
    let mut b = Bench::to_drive(VcuConfig::default())?;
    let mut crc = common::healthy(50.0);
    crc.esc_link = LinkStatus { crc_errors: 1, ..LinkStatus::OK };
    b.step(&crc);
    let first = b.now_s();
    b.healthy(3);
    b.step(&crc);
    b.step(&crc);
    let last = b.now_s();
    b.healthy(30);
    let r = b.vcu.diagnostics().get(FaultCode::E2eCrc).copied().ok_or("no record")?;
    assert_eq!(r.code, FaultCode::E2eCrc);
    assert!((r.first_s - first).abs() < 1e-9 && (r.last_s - last).abs() < 1e-9, "{r:?}");
    assert_eq!(r.count, 3);
    assert!(!r.active, "the fault is gone, the record stays");
    assert!(b.vcu.diagnostics().get(FaultCode::McuTimeout).is_none());
    assert_eq!(b.vcu.safe_entries(), 0, "corrupted frames are recorded, not a reason for SAFE");
    Ok(())
}

#[test]
fn safe_brake_policies() -> R {
    for (policy, check) in [
        (SafeBrakePolicy::ControlledStop, 0usize),
        (SafeBrakePolicy::DriverBrake, 1),
        (SafeBrakePolicy::Release, 2),
    ] {
        let cal = VcuConfig { safe_brake: policy, ..VcuConfig::default() };
        let mut b = Bench::to_drive(cal.clone())?;
        // The driver wants 60 km/h at 50 km/h: no brake pedal.
        let out = b.step(&with_esc_link(LinkStatus { timed_out: true, ..LinkStatus::SILENT }));
        assert_eq!(out.state, VcuState::Safe);
        let hold = cal.vehicle_mass_kg * cal.safe_decel_mps2 * cal.wheel_radius_m;
        match check {
            0 => assert!((out.hyd_brake_req_nm - hold).abs() < 1e-9),
            _ => assert_eq!(out.hyd_brake_req_nm, 0.0),
        }
        // At 70 km/h the driver brakes fully (error -10 km/h).
        let mut inp = common::healthy(70.0);
        inp.esc_link = LinkStatus { timed_out: true, ..LinkStatus::SILENT };
        let out = b.step(&inp);
        let full = cal.max_brake_torque_nm();
        match check {
            2 => assert_eq!(out.hyd_brake_req_nm, 0.0),
            _ => assert!((out.hyd_brake_req_nm - full).abs() < 1e-9, "{}", out.hyd_brake_req_nm),
        }
        assert_eq!(out.brake.regen_nm, 0.0);
    }
    Ok(())
}

#[test]
fn same_inputs_same_outputs() -> R {
    let run = || -> Result<Vec<VcuOutputs>, Box<dyn std::error::Error>> {
        let mut b = Bench::new(VcuConfig::default())?;
        Ok((0..300).map(|k| b.step(&common::healthy(f64::from(k % 70)))).collect())
    };
    let (a, c) = (run()?, run()?);
    assert!(a
        .iter()
        .zip(&c)
        .all(|(x, y)| x.motor_torque_req_nm.to_bits() == y.motor_torque_req_nm.to_bits()
            && x.hyd_brake_req_nm.to_bits() == y.hyd_brake_req_nm.to_bits()
            && x.state == y.state));
    Ok(())
}
