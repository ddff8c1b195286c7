//! Physics of the plant against independent calculations: coast-down against
//! a fine reference integration, cruise against the road-load equation,
//! energy balances, the prototype's acceleration and gradability, standstill.

use evsil_plant::{EfficiencyModel, Plant, PlantInputs, PlantOutputs, PlantParams, Road};
use proptest::prelude::*;
use std::time::Duration;

type TestResult = Result<(), Box<dyn std::error::Error>>;

const TICK: Duration = Duration::from_millis(10);
const DT: f64 = 0.01;

fn params(overrides: &str) -> Result<PlantParams, Box<dyn std::error::Error>> {
    let t: toml::Table = overrides.parse()?;
    Ok(PlantParams::seed_default_with(&t)?)
}

/// Runs `ticks` ticks of 10 ms; `control` chooses the inputs from the outputs
/// of the previous tick (as a VCU would). Returns the last outputs.
fn run(
    plant: &mut Plant,
    ticks: u64,
    mut control: impl FnMut(&PlantOutputs) -> PlantInputs,
    mut observe: impl FnMut(&PlantOutputs, &PlantOutputs, &PlantInputs),
) -> PlantOutputs {
    let mut out = plant.outputs(&PlantInputs::default());
    for _ in 0..ticks {
        let u = control(&out);
        let before = plant.outputs(&u);
        let now = Duration::from_secs_f64(plant.time_s());
        out = plant.step(now, TICK, &u);
        observe(&before, &out, &u);
    }
    out
}

/// Road load (N) of the seed's equations at a speed (m/s) and grade (%).
fn road_load(p: &PlantParams, v: f64, grade_pct: f64) -> f64 {
    let a = (grade_pct / 100.0).atan();
    let u = v * 3.6;
    p.mass_kg * p.gravity * p.rolling_coeff * a.cos()
        + p.drag_coeff * p.frontal_area_m2 * u * u / 21.15
        + p.mass_kg * p.gravity * a.sin()
}

#[test]
fn coast_down_matches_a_fine_reference_integration() -> TestResult {
    for grade in [0.0, 2.0] {
        let p = PlantParams::seed_default();
        let mut plant = Plant::new(&p, Road::constant(grade, false))?;
        let v0 = 100.0 / 3.6;
        plant.set_speed(v0);
        let out = run(&mut plant, 6000, |_| PlantInputs::default(), |_, _, _| {});

        // Reference: RK4 at 0.1 ms on delta m dv/dt = -(F_f + F_w + F_i).
        let m_eff = p.mass_factor * p.mass_kg;
        let f = |v: f64| -road_load(&p, v, grade) / m_eff;
        let h = 1e-4;
        let mut v = v0;
        for _ in 0..600_000 {
            let k1 = f(v);
            let k2 = f(v + 0.5 * h * k1);
            let k3 = f(v + 0.5 * h * k2);
            let k4 = f(v + h * k3);
            v += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        }
        let err = (out.speed_mps / v - 1.0).abs();
        println!("coast-down at {grade} %: plant {:.6} km/h, reference {:.6} km/h after 60 s (rel. error {err:.2e})",
            out.speed_kmh, v * 3.6);
        assert!(v > 1.0, "the reference must still be moving after 60 s");
        assert!(err < 1e-3, "coast-down speed off by {err:e}");
    }
    Ok(())
}

#[test]
fn cruise_torque_equals_road_load_through_the_reducer() -> TestResult {
    for (kmh, grade) in [(50.0, 0.0), (120.0, 0.0), (80.0, 4.0)] {
        let p = PlantParams::seed_default();
        let mut plant = Plant::new(&p, Road::constant(grade, false))?;
        let target = kmh / 3.6;
        plant.set_speed(target);
        // A PI speed controller in the test finds the holding torque.
        let mut integral = 0.0;
        let mut torques = Vec::new();
        run(
            &mut plant,
            6000,
            |o| {
                let e = target - o.speed_mps;
                integral += e * DT;
                PlantInputs { motor_torque_cmd_nm: 400.0 * e + 200.0 * integral, brake_torque_req_nm: 0.0 }
            },
            |_, o, _| torques.push(o.motor_torque_nm),
        );
        let tail = &torques[torques.len() - 100..];
        let held = tail.iter().sum::<f64>() / tail.len() as f64;
        let expected = road_load(&p, target, grade) * p.wheel_radius_m / (p.gear_ratio * p.gear_efficiency);
        let err = (held / expected - 1.0).abs();
        println!("cruise {kmh} km/h at {grade} %: holding torque {held:.4} Nm, road load through the reducer {expected:.4} Nm");
        assert!(err < 1e-3, "holding torque off by {:.3} %", err * 100.0);
    }
    Ok(())
}

#[test]
fn energy_balances_over_accelerate_cruise_regen() -> TestResult {
    let mut p = params("SOCIni = 90.0\nCellRes = 0.0004")?;
    p.efficiency_model = EfficiencyModel::Constant;
    p.motor_efficiency = Some(0.92);
    p.validate()?;
    let mut plant = Plant::new(&p, Road::flat())?;
    let start = plant.outputs(&PlantInputs::default());
    // Independent trapezoid integrals from the outputs at both ends of each tick.
    let (mut e_term, mut e_wheel, mut ah) = (0.0, 0.0, 0.0);
    let mut tick = 0u64;
    let mut saw_regen = false;
    let end = run(
        &mut plant,
        6000,
        |o| {
            tick += 1;
            let t = match tick {
                0..=1500 => 200.0,                                            // accelerate 15 s
                1501..=3500 => 30.0,                                          // cruise-ish 20 s
                _ if o.speed_mps > 1.0 => -0.9 * o.motor_torque_max_regen_nm, // regenerate to a stop
                _ => 0.0,
            };
            PlantInputs { motor_torque_cmd_nm: t, brake_torque_req_nm: 0.0 }
        },
        |a, b, _| {
            e_term += 0.5 * (a.pack_voltage_v * a.pack_current_a + b.pack_voltage_v * b.pack_current_a) * DT;
            e_wheel += 0.5 * (a.tractive_force_n * a.speed_mps + b.tractive_force_n * b.speed_mps) * DT;
            ah += 0.5 * (a.pack_current_a + b.pack_current_a) * DT / 3600.0;
            saw_regen |= b.motor_power_elec_kw < -10.0;
        },
    );
    assert!(saw_regen, "the drive must include real regeneration");
    let e = end.energy;
    let term = e.battery_net_wh();
    let sum = e.wheel_wh + e.reducer_loss_wh + e.motor_loss_wh;
    println!(
        "terminal {term:.3} Wh (out {:.3}, in {:.3}) = wheel {:.3} + reducer {:.3} + motor {:.3} = {sum:.3} Wh",
        e.battery_out_wh, e.battery_in_wh, e.wheel_wh, e.reducer_loss_wh, e.motor_loss_wh
    );
    assert!(e.battery_in_wh > 0.05 * e.battery_out_wh, "regen must recover energy");
    assert!(e.reducer_loss_wh > 0.0 && e.motor_loss_wh > 0.0);
    assert!((term / sum - 1.0).abs() < 5e-3);
    // The model's integrals against the test's own integration of its outputs.
    assert!((e_term / 3600.0 / term - 1.0).abs() < 5e-3, "terminal: {} vs {term}", e_term / 3600.0);
    assert!(
        (e_wheel / 3600.0 / e.wheel_wh - 1.0).abs() < 5e-3,
        "wheel: {} vs {}",
        e_wheel / 3600.0,
        e.wheel_wh
    );
    // Internal resistive loss = OCV energy - terminal energy.
    println!("OCV {:.3} Wh - terminal {term:.3} Wh = resistive {:.3} Wh", e.ocv_wh, e.resistive_wh);
    assert!(e.resistive_wh > 0.0);
    assert!(((e.ocv_wh - term) / e.resistive_wh - 1.0).abs() < 5e-3);
    // Vehicle side: wheel energy = kinetic + road losses + brake + potential.
    let kinetic =
        0.5 * p.mass_factor * p.mass_kg * (end.speed_mps.powi(2) - start.speed_mps.powi(2)) / 3600.0;
    let vehicle = kinetic + e.road_loss_wh + e.brake_wh + e.grade_wh;
    assert!((e.wheel_wh / vehicle - 1.0).abs() < 5e-3, "wheel {} vs vehicle {vehicle}", e.wheel_wh);
    // SOC drop matches the Ah drawn (test's own integration of the current).
    let d_soc = start.soc_pct - end.soc_pct;
    let expected = 100.0 * ah / (p.cell_cap_ah * f64::from(p.cells_parallel));
    println!("SOC drop {d_soc:.5} %, from {ah:.4} Ah drawn: {expected:.5} %");
    assert!((d_soc / expected - 1.0).abs() < 5e-3);
    Ok(())
}

/// The time (s) at which the speed first reaches `kmh`, interpolated between ticks.
fn time_to(plant: &mut Plant, kmh: f64, max_s: f64) -> Option<f64> {
    let mut prev = (0.0, plant.outputs(&PlantInputs::default()).speed_kmh);
    let mut out = plant.outputs(&PlantInputs::default());
    for _ in 0..(max_s / DT) as u64 {
        // Full throttle: the drive capability the MCU publishes, every tick.
        let u = PlantInputs { motor_torque_cmd_nm: out.motor_torque_max_drive_nm, brake_torque_req_nm: 0.0 };
        let now = Duration::from_secs_f64(plant.time_s());
        out = plant.step(now, TICK, &u);
        if out.speed_kmh >= kmh {
            let (t0, v0) = prev;
            return Some(t0 + (out.time_s - t0) * (kmh - v0) / (out.speed_kmh - v0));
        }
        prev = (out.time_s, out.speed_kmh);
    }
    None
}

#[test]
fn full_throttle_0_50_kmh_takes_3_1_s() -> TestResult {
    let mut plant = Plant::new(&PlantParams::seed_default(), Road::flat())?;
    let t = time_to(&mut plant, 50.0, 20.0).ok_or("never reached 50 km/h")?;
    println!("0-50 km/h at full throttle: {t:.3} s (prototype: 3.1 s)");
    assert!((t - 3.1).abs() <= 0.2, "0-50 km/h in {t:.3} s");
    Ok(())
}

/// Speed (km/h) where full power (165 kW through the reducer) equals the road load.
fn equilibrium_kmh(p: &PlantParams, grade_pct: f64) -> f64 {
    let p_wheel = 165_000.0 * p.gear_efficiency;
    let (mut lo, mut hi) = (1.0, 100.0);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if road_load(p, mid, grade_pct) * mid < p_wheel {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo * 3.6
}

#[test]
fn holds_100_kmh_on_30_percent_but_not_on_31() -> TestResult {
    let p = PlantParams::seed_default();
    let mut results = Vec::new();
    for grade in [30.0, 31.0] {
        let mut plant = Plant::new(&p, Road::constant(grade, false))?;
        let reached = time_to(&mut plant, 100.0, 600.0);
        // Keep full throttle to settle at the equilibrium.
        let out = run(
            &mut plant,
            30_000,
            |o| PlantInputs { motor_torque_cmd_nm: o.motor_torque_max_drive_nm, brake_torque_req_nm: 0.0 },
            |_, _, _| {},
        );
        let eq = equilibrium_kmh(&p, grade);
        println!(
            "{grade} % grade: 0-100 km/h {}, equilibrium speed simulated {:.2} km/h, analytic {eq:.2} km/h",
            reached.map_or("never".to_string(), |t| format!("in {t:.1} s")),
            out.speed_kmh
        );
        assert!((out.speed_kmh - eq).abs() < 0.3, "settled at {} km/h, expected {eq}", out.speed_kmh);
        results.push((reached, out.speed_kmh));
    }
    assert!(results[0].0.is_some() && results[0].1 > 100.0, "30 %: must reach and hold 100 km/h");
    assert!(results[1].0.is_none() && results[1].1 < 100.0, "31 %: must not reach 100 km/h");
    Ok(())
}

#[test]
fn the_capability_as_published_still_climbs_30_percent_at_100_kmh() -> TestResult {
    // The VCU sees MotorTorqueMaxDrive rounded down to 2 Nm, one tick late.
    for (grade, reachable) in [(30.0, true), (31.0, false)] {
        let mut plant = Plant::new(&PlantParams::seed_default(), Road::constant(grade, false))?;
        let mut t100 = None;
        let out = run(
            &mut plant,
            30_000,
            |o| PlantInputs {
                motor_torque_cmd_nm: (o.motor_torque_max_drive_nm / 2.0).floor() * 2.0,
                brake_torque_req_nm: 0.0,
            },
            |_, o, _| {
                if t100.is_none() && o.speed_kmh >= 100.0 {
                    t100 = Some(o.time_s);
                }
            },
        );
        println!("{grade} % with the published (rounded-down) capability: 0-100 km/h {t100:?} s, {:.2} km/h after 300 s", out.speed_kmh);
        assert_eq!(t100.is_some(), reachable);
        assert_eq!(out.speed_kmh > 100.0, reachable);
    }
    Ok(())
}

#[test]
fn standstill_on_a_grade_holds_without_rollback_and_rolls_back_with_it() -> TestResult {
    let p = PlantParams::seed_default();
    // Not allowed: held at exactly zero, nothing drifts, nothing is NaN.
    let mut plant = Plant::new(&p, Road::constant(20.0, false))?;
    let mut speeds = Vec::new();
    let out =
        run(&mut plant, 1000, |_| PlantInputs::default(), |_, o, _| speeds.push((o.speed_mps, o.accel_mps2)));
    assert!(speeds.iter().all(|&(v, a)| v == 0.0 && a == 0.0), "held vehicle moved");
    assert_eq!(out.position_m, 0.0);
    assert!(out.energy.wheel_wh == 0.0 && out.soc_pct.is_finite());
    // A little forward torque that cannot climb the grade: still held.
    let out = run(
        &mut plant,
        300,
        |_| PlantInputs { motor_torque_cmd_nm: 100.0, ..Default::default() },
        |_, _, _| {},
    );
    assert_eq!(out.speed_mps, 0.0);

    // Allowed: it rolls back; a strong brake holds it again.
    let mut plant = Plant::new(&p, Road::constant(20.0, true))?;
    let out = run(&mut plant, 200, |_| PlantInputs::default(), |_, _, _| {});
    println!("rollback on 20 %: {:.3} km/h, {:.3} m after 2 s", out.speed_kmh, out.position_m);
    assert!(out.speed_mps < -1.0 && out.position_m < 0.0);
    assert!(out.distance_m > 0.0, "the odometer counts backwards travel too");
    let out = run(
        &mut plant,
        500,
        |_| PlantInputs { motor_torque_cmd_nm: 0.0, brake_torque_req_nm: 6000.0 },
        |_, _, _| {},
    );
    assert_eq!(out.speed_mps, 0.0, "brake must stop and hold the vehicle");
    let pos = out.position_m;
    let out = run(
        &mut plant,
        300,
        |_| PlantInputs { brake_torque_req_nm: 6000.0, ..Default::default() },
        |_, _, _| {},
    );
    assert_eq!((out.speed_mps, out.position_m), (0.0, pos), "held vehicle must not creep");
    Ok(())
}

#[test]
fn braking_never_reverses_the_vehicle() -> TestResult {
    let mut plant = Plant::new(&PlantParams::seed_default(), Road::flat())?;
    plant.set_speed(10.0);
    let mut min_v = f64::INFINITY;
    let mut stopped_at = None;
    let mut k = 0;
    let out = run(
        &mut plant,
        500,
        |_| PlantInputs { motor_torque_cmd_nm: 20.0, brake_torque_req_nm: 8000.0 },
        |_, o, _| {
            k += 1;
            min_v = min_v.min(o.speed_mps);
            if o.speed_mps == 0.0 && stopped_at.is_none() {
                stopped_at = Some(k);
            }
            // Once stopped, it stays stopped: no bounce, no creep.
            assert!(stopped_at.is_none() || o.speed_mps == 0.0, "moved again at tick {k}: {}", o.speed_mps);
        },
    );
    assert_eq!(out.speed_mps, 0.0);
    assert!(stopped_at.is_some_and(|k| k < 200), "stopped at tick {stopped_at:?}");
    assert!(min_v >= 0.0);
    assert!(out.brake_torque_nm > 7999.0, "lagged brake settles at the request: {}", out.brake_torque_nm);
    Ok(())
}

#[test]
fn hydraulic_brake_is_a_first_order_lag() -> TestResult {
    let p = PlantParams::seed_default();
    let mut plant = Plant::new(&p, Road::flat())?;
    plant.set_speed(20.0);
    let u = PlantInputs { motor_torque_cmd_nm: 0.0, brake_torque_req_nm: 1000.0 };
    let out = run(&mut plant, 10, |_| u, |_, _, _| {});
    let expected = 1000.0 * (1.0 - (-0.1 / p.brake_tau_s).exp());
    assert!((out.brake_torque_nm - expected).abs() < 1e-3, "{} vs {expected}", out.brake_torque_nm);
    Ok(())
}

#[test]
fn battery_solution_is_exact_and_limited_at_the_pack_maximum() -> TestResult {
    let p = PlantParams::seed_default();
    let plant = Plant::new(&p, Road::flat())?;
    let b = plant.battery();
    for soc in [20.0, 50.0, 100.0] {
        let pmax = b.max_power_w(soc);
        for frac in [-0.5, -0.01, 0.0, 0.01, 0.3, 0.999] {
            let demand = frac * pmax;
            let op = b.solve(demand, soc);
            assert!(!op.limited);
            assert!((op.voltage_v * op.current_a - demand).abs() <= 1e-9 * pmax, "P = V I at {demand} W");
            let v_expected = p.cells_series as f64 * (b.cell_ocv(soc) - op.cell_current_a * p.cell_res_ohm);
            assert!((op.voltage_v - v_expected).abs() < 1e-9);
        }
        let op = b.solve(2.0 * pmax, soc);
        assert!(op.limited);
        assert!((op.power_w / pmax - 1.0).abs() < 1e-12, "over-demand gives the pack maximum");
        assert!((op.voltage_v - 0.5 * op.ocv_v).abs() < 1e-9, "matched load: half the OCV");
    }
    Ok(())
}

#[test]
fn literal_seed_cell_resistance_limits_the_pack_to_25_6_kw() -> TestResult {
    let p = params("CellRes = 0.025")?;
    let plant = Plant::new(&p, Road::flat())?;
    let pmax = plant.battery().max_power_w(100.0);
    println!("literal seed CellRes 0.025 ohm per cell: pack maximum {:.2} kW", pmax / 1000.0);
    assert!((pmax - 25_600.0).abs() < 1e-6);
    // Far below the 143 kW the prototype's 0-50 km/h needs: the car is much slower.
    let mut plant = Plant::new(&p, Road::flat())?;
    let t = time_to(&mut plant, 50.0, 30.0).ok_or("never reached 50 km/h")?;
    println!("0-50 km/h with the literal value: {t:.2} s");
    assert!(t > 5.0);
    Ok(())
}

#[test]
fn discharge_stops_at_soc_min_and_charging_near_full() -> TestResult {
    let p = params("SOCIni = 15.05")?;
    let mut plant = Plant::new(&p, Road::flat())?;
    let out = run(
        &mut plant,
        3000,
        |o| PlantInputs { motor_torque_cmd_nm: o.motor_torque_max_drive_nm, brake_torque_req_nm: 0.0 },
        |_, _, _| {},
    );
    assert!(out.soc_low, "SOC {} must reach SOCMin", out.soc_pct);
    assert_eq!(out.discharge_limit_kw, 0.0);
    assert_eq!(out.motor_torque_max_drive_nm, 0.0);
    assert!(out.soc_pct > 14.99, "SOC stops at SOCMin: {}", out.soc_pct);
    // The empty pack cannot move the car off either: no creeping from standstill.
    let out = run(
        &mut plant,
        6000,
        |o| PlantInputs {
            motor_torque_cmd_nm: 295.0_f64.min(o.motor_torque_max_drive_nm + 295.0),
            brake_torque_req_nm: 0.0,
        },
        |_, _, _| {},
    );
    assert_eq!((out.speed_mps, out.motor_torque_nm, out.motor_torque_max_drive_nm), (0.0, 0.0, 0.0));
    let pos = out.position_m;
    let out = run(
        &mut plant,
        100,
        |_| PlantInputs { motor_torque_cmd_nm: 295.0, ..Default::default() },
        |_, _, _| {},
    );
    assert_eq!((out.speed_mps, out.position_m), (0.0, pos));
    // Full battery: no regeneration at all.
    let mut plant = Plant::new(&PlantParams::seed_default(), Road::flat())?;
    plant.set_speed(20.0);
    let out =
        plant.step(Duration::ZERO, TICK, &PlantInputs { motor_torque_cmd_nm: -200.0, ..Default::default() });
    assert_eq!(out.charge_limit_kw, 0.0);
    assert_eq!(out.motor_torque_nm, 0.0);
    Ok(())
}

#[test]
fn time_and_distance_profiles_change_the_grade() -> TestResult {
    let road: evsil_plant::RoadConfig =
        toml::from_str("[profile]\ndistance_m = [0.0, 10.0, 20.0]\ngrade_pct = [0.0, 0.0, 10.0]")?;
    let mut plant = Plant::new(&PlantParams::seed_default(), road.build()?)?;
    plant.set_speed(10.0);
    let out = run(&mut plant, 150, |_| PlantInputs::default(), |_, _, _| {});
    assert!(out.position_m > 14.0 && out.position_m < 16.0);
    assert!((out.grade_pct - (out.position_m - 10.0)).abs() < 1e-9);
    let road: evsil_plant::RoadConfig =
        toml::from_str("[profile]\ntime_s = [0.0, 10.0]\ngrade_pct = [0.0, 10.0]")?;
    let mut plant = Plant::new(&PlantParams::seed_default(), road.build()?)?;
    let out = run(&mut plant, 500, |_| PlantInputs::default(), |_, _, _| {});
    assert!((out.grade_pct - 5.0).abs() < 1e-9);
    Ok(())
}

#[test]
fn same_inputs_same_outputs_bit_for_bit() -> TestResult {
    let go = || -> Result<PlantOutputs, Box<dyn std::error::Error>> {
        let mut plant = Plant::new(&PlantParams::seed_default(), Road::constant(3.0, true))?;
        let mut k = 0u32;
        Ok(run(
            &mut plant,
            2000,
            |_| {
                k += 1;
                PlantInputs {
                    motor_torque_cmd_nm: f64::from(k % 300) - 50.0,
                    brake_torque_req_nm: f64::from(k % 7) * 10.0,
                }
            },
            |_, _, _| {},
        ))
    };
    assert_eq!(go()?, go()?);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    /// Any command sequence on any grade: finite state, no backwards motion
    /// unless allowed, the energy balance holds, the brake never pushes.
    #[test]
    fn random_drives_keep_the_invariants(
        cmds in prop::collection::vec((-600.0f64..600.0, 0.0f64..20000.0, 1u64..60), 1..12),
        grade in -30.0f64..30.0,
        rollback in any::<bool>(),
        v0 in 0.0f64..40.0,
        soc in 16.0f64..100.0,
    ) {
        let Ok(mut plant) = Plant::new(&PlantParams::seed_default(), Road::constant(grade, rollback)) else {
            return Err(TestCaseError::fail("plant"));
        };
        plant.set_speed(v0);
        plant.set_soc(soc);
        let mut last_pos = 0.0;
        for (torque, brake, ticks) in cmds {
            let u = PlantInputs { motor_torque_cmd_nm: torque, brake_torque_req_nm: brake };
            for _ in 0..ticks {
                let o = plant.step(Duration::from_secs_f64(plant.time_s()), TICK, &u);
                prop_assert!(o.speed_mps.is_finite() && o.position_m.is_finite() && o.soc_pct.is_finite());
                prop_assert!(o.accel_mps2.is_finite() && o.pack_voltage_v > 0.0);
                if !rollback {
                    prop_assert!(o.speed_mps >= 0.0 && o.position_m >= last_pos);
                }
                last_pos = o.position_m;
                prop_assert!(o.motor_torque_nm <= o.motor_torque_max_drive_nm + 1e-9);
                prop_assert!(-o.motor_torque_nm <= o.motor_torque_max_regen_nm + 1e-9);
                prop_assert!(o.motor_power_elec_kw <= o.discharge_limit_kw + 1e-9);
                prop_assert!(-o.motor_power_elec_kw <= o.charge_limit_kw + 1e-9);
                prop_assert!(o.brake_torque_nm >= 0.0);
            }
        }
        let e = plant.outputs(&PlantInputs::default()).energy;
        let sum = e.wheel_wh + e.reducer_loss_wh + e.motor_loss_wh;
        prop_assert!((e.battery_net_wh() - sum).abs() <= 1e-6 * (1.0 + e.battery_out_wh + e.battery_in_wh));
        prop_assert!(e.reducer_loss_wh >= -1e-9 && e.brake_wh >= 0.0 && e.road_loss_wh >= -1e-9);
    }
}
