//! The whole VCU following standard cycles on the toy vehicle: tracking,
//! distance and the use of regeneration.

mod common;

use common::ToyVehicle;
use evsil_ecu::cycle::{nedc, DriveCycle};
use evsil_ecu::{DriverConfig, Vcu, VcuConfig, VcuState};
use std::time::Duration;

const DT: Duration = Duration::from_millis(10);

struct Run {
    max_error_kmh: f64,
    distance_m: f64,
    regen_share: f64,
}

fn follow(cycle: DriveCycle) -> Result<Run, Box<dyn std::error::Error>> {
    let n = (cycle.duration_s() / DT.as_secs_f64()).round() as u32;
    let mut vcu = Vcu::new(cycle, &DriverConfig::default(), &VcuConfig::default())?;
    let mut car = ToyVehicle::default();
    let (mut max_err, mut regen, mut total) = (0.0f64, 0.0, 0.0);
    for k in 0..n {
        let out = vcu.step(DT * k, DT, &car.inputs());
        assert_ne!(out.state, VcuState::Safe, "tick {k}");
        car.step(&out, DT.as_secs_f64());
        if k > 10 {
            max_err = max_err.max((out.target_speed_kmh - car.speed_kmh()).abs());
        }
        regen += out.brake.regen_nm;
        total += out.brake.total_nm;
    }
    Ok(Run {
        max_error_kmh: max_err,
        distance_m: car.x,
        regen_share: if total > 0.0 { regen / total } else { 0.0 },
    })
}

#[test]
fn nedc_is_tracked_closely() -> Result<(), Box<dyn std::error::Error>> {
    let c = nedc::nedc();
    let want = c.distance_m();
    let r = follow(c)?;
    eprintln!(
        "NEDC: max tracking error {:.3} km/h, distance {:.1} m of {:.1} m, regen share {:.3}",
        r.max_error_kmh, r.distance_m, want, r.regen_share
    );
    assert!(r.max_error_kmh < 0.2, "max error {} km/h", r.max_error_kmh);
    assert!((r.distance_m - want).abs() < 0.001 * want, "{} m vs {} m", r.distance_m, want);
    // The gentle NEDC decelerations are nearly all regenerative (fade-out below 15 km/h aside).
    assert!(r.regen_share > 0.7, "regen share {}", r.regen_share);
    Ok(())
}

#[test]
fn wltc_is_tracked_closely() -> Result<(), Box<dyn std::error::Error>> {
    let c = evsil_ecu::cycle::search::load_named("wltc", &[])?;
    let want = c.distance_m();
    let r = follow(c)?;
    eprintln!(
        "WLTC 3b: max tracking error {:.3} km/h, distance {:.1} m of {:.1} m",
        r.max_error_kmh, r.distance_m, want
    );
    assert!(r.max_error_kmh < 0.2, "max error {} km/h", r.max_error_kmh);
    assert!((r.distance_m - want).abs() < 0.001 * want);
    Ok(())
}
