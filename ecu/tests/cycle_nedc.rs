//! The NEDC generator against the regulation's definition.

use evsil_ecu::cycle::nedc::{self, Operation, OperationKind, ECE15, EUDC};
use evsil_ecu::cycle::CycleCursor;

/// Trapezoidal distance of an operation table, m, computed from the table
/// alone (independently of the generator and of `DriveCycle::distance_m`).
fn table_distance_m(ops: &[Operation]) -> f64 {
    let mut v0 = 0.0;
    let mut kmh_s = 0.0;
    for o in ops {
        kmh_s += 0.5 * (v0 + o.speed_to_kmh) * o.duration_s;
        v0 = o.speed_to_kmh;
    }
    kmh_s / 3.6
}

#[test]
fn nedc_lasts_1180_s_and_peaks_at_120_kmh() {
    let c = nedc::nedc();
    assert_eq!(c.duration_s(), 1180.0);
    assert_eq!(c.max_speed_kmh(), 120.0);
    assert_eq!(ECE15.iter().map(|o| o.duration_s).sum::<f64>(), 195.0);
    assert_eq!(EUDC.iter().map(|o| o.duration_s).sum::<f64>(), 400.0);
    assert_eq!(nedc::ece15().max_speed_kmh(), 50.0);
}

#[test]
fn nedc_distance_is_the_trapezoidal_integral_of_the_official_table() {
    let c = nedc::nedc();
    let expected = 4.0 * table_distance_m(ECE15) + table_distance_m(EUDC);
    assert!((c.distance_m() - expected).abs() < 1e-6, "{} vs {}", c.distance_m(), expected);
    // Worked by hand: ECE-15 3652.5 km/h*s = 1014.58 m, EUDC 25037.5 km/h*s = 6954.86 m.
    assert!((table_distance_m(ECE15) - 1014.583).abs() < 0.001);
    assert!((table_distance_m(EUDC) - 6954.861).abs() < 0.001);
    assert!((c.distance_m() - 11013.19).abs() < 0.01, "{}", c.distance_m());
    // The regulation quotes 4 x 1.013 km + 6.955 km = 11.007 km ("about 11.0 km").
    assert!((c.distance_m() - 11007.0).abs() < 0.001 * 11007.0);
}

#[test]
fn ece15_segments_hold_their_speeds_at_the_boundaries() {
    let c = nedc::nedc();
    // (start, end, speed) of constant-speed segments of the first ECE-15.
    let plateaus = [
        (0.0, 11.0, 0.0),
        (15.0, 23.0, 15.0),
        (61.0, 85.0, 32.0),
        (143.0, 155.0, 50.0),
        (163.0, 176.0, 35.0),
    ];
    for rep in 0..4 {
        let off = 195.0 * f64::from(rep);
        for (a, b, v) in plateaus {
            for t in [a, (a + b) / 2.0, b] {
                assert!(
                    (c.speed_at(off + t) - v).abs() < 1e-9,
                    "ECE #{rep} at {t} s: {}",
                    c.speed_at(off + t)
                );
            }
        }
        // Ramps: mid-acceleration 11-15 s (0 -> 15 km/h at 1.04 m/s^2).
        assert!((c.speed_at(off + 13.0) - 7.5).abs() < 1e-9);
        // Idle at the end of each ECE.
        assert_eq!(c.speed_at(off + 190.0), 0.0);
    }
}

#[test]
fn eudc_segments_hold_their_speeds_at_the_boundaries() {
    let c = nedc::nedc();
    let e = 780.0;
    let plateaus = [
        (61.0, 111.0, 70.0),
        (119.0, 188.0, 50.0),
        (201.0, 251.0, 70.0),
        (286.0, 316.0, 100.0),
        (336.0, 346.0, 120.0),
    ];
    for (a, b, v) in plateaus {
        for t in [a, (a + b) / 2.0, b] {
            assert!((c.speed_at(e + t) - v).abs() < 1e-9, "EUDC at {t} s: {}", c.speed_at(e + t));
        }
    }
    assert_eq!(c.speed_at(e + 362.0), 80.0);
    assert_eq!(c.speed_at(e + 370.0), 50.0);
    assert_eq!(c.speed_at(e + 380.0), 0.0);
    assert_eq!(c.speed_at(1180.0), 0.0);
}

/// Accelerations of the table's ramps, m/s^2 (gear changes excluded).
fn ramps(ops: &[Operation]) -> Vec<f64> {
    let mut v0 = 0.0;
    let mut out = Vec::new();
    for o in ops {
        if o.kind != OperationKind::GearChange && o.speed_to_kmh != v0 {
            out.push((o.speed_to_kmh - v0) / 3.6 / o.duration_s);
        }
        v0 = o.speed_to_kmh;
    }
    out
}

#[test]
fn accelerations_match_the_regulation() {
    // The regulation's acceleration column (it rounds to two decimals, and
    // to 0.75 / 0.86 where the speeds give 0.76 / 0.87).
    let ece = [1.04, -0.69, -0.92, 0.83, 0.94, -0.75, -0.92, 0.83, 0.62, 0.52, -0.52, -0.86, -0.92];
    let eudc = [0.83, 0.62, 0.52, 0.43, -0.69, 0.43, 0.24, 0.28, -0.69, -1.04, -1.39];
    for (table, want) in [(ECE15, &ece[..]), (EUDC, &eudc[..])] {
        let got = ramps(table);
        assert_eq!(got.len(), want.len(), "{got:?}");
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 0.015, "{g} vs {w}");
        }
    }
}

#[test]
fn sequential_lookups_follow_the_table_and_match_binary_search() {
    let c = nedc::nedc();
    let mut cur = CycleCursor::new();
    let mut t = 0.0;
    while t <= 1190.0 {
        let a = c.target_kmh(t, &mut cur);
        let b = c.speed_at(t);
        assert!((a - b).abs() < 1e-12, "t = {t}: {a} vs {b}");
        t += 0.01;
    }
    // Backwards jumps are allowed too.
    assert_eq!(c.target_kmh(150.0, &mut cur), 50.0);
    assert_eq!(c.target_kmh(1116.0, &mut cur), 120.0);
}
