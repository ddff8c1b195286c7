//! The driver's PI controller: proportional part, integral, saturation and
//! anti-windup.

use evsil_ecu::driver::{Pedals, PiController};
use evsil_ecu::{AntiWindup, DriverConfig};

fn pi(kp: f64, ki: f64, anti_windup: AntiWindup) -> PiController {
    PiController::new(&DriverConfig { kp, ki, anti_windup })
}

#[test]
fn proportional_part_is_exact() {
    // The seed's NEDC setting: Kp = 5 per km/h, Ki = 0.
    let mut c = PiController::new(&DriverConfig::default());
    assert_eq!(c.update(0.1, 0.01), 0.5);
    assert_eq!(c.update(-0.1, 0.01), -0.5);
    assert_eq!(c.update(0.0, 0.01), 0.0);
    assert_eq!(c.update(0.125, 0.01), 0.625);
    assert_eq!(c.integral(), 0.0);
    let p = Pedals::from_command(0.5);
    assert_eq!((p.throttle, p.brake), (0.5, 0.0));
    let p = Pedals::from_command(-0.25);
    assert_eq!((p.throttle, p.brake), (0.0, 0.25));
}

#[test]
fn step_response_is_proportional_plus_integral() {
    // e = 10 km/h held: u(t) = Kp·e + Ki·e·t = 0.2 + 0.1·t until saturation.
    let mut c = pi(0.02, 0.01, AntiWindup::ConditionalIntegration);
    let mut u = 0.0;
    for k in 1..=500 {
        u = c.update(10.0, 0.01);
        let t = f64::from(k) * 0.01;
        assert!((u - (0.2 + 0.1 * t)).abs() < 1e-9, "t = {t}: {u}");
    }
    assert!((u - 0.7).abs() < 1e-9);
}

#[test]
fn output_saturates_and_pedals_never_overlap() {
    let mut c = pi(5.0, 0.5, AntiWindup::ConditionalIntegration);
    for e in [-1e9, -300.0, -0.21, -0.2, 0.0, 0.2, 0.21, 300.0, 1e9] {
        let u = c.update(e, 0.01);
        assert!((-1.0..=1.0).contains(&u), "{e}: {u}");
        let p = Pedals::from_command(u);
        assert!(p.throttle == 0.0 || p.brake == 0.0);
        assert!((0.0..=1.0).contains(&p.throttle) && (0.0..=1.0).contains(&p.brake));
    }
    assert_eq!(pi(5.0, 0.0, AntiWindup::None).update(1000.0, 0.01), 1.0);
    assert_eq!(pi(5.0, 0.0, AntiWindup::None).update(-1000.0, 0.01), -1.0);
    // Bad numbers do not poison the state.
    let mut c = pi(5.0, 0.5, AntiWindup::ConditionalIntegration);
    assert_eq!(c.update(f64::NAN, 0.01), 0.0);
    assert_eq!(c.update(1.0, f64::INFINITY), 0.0);
    assert_eq!(c.integral(), 0.0);
}

/// Saturates the controller with +10 km/h for 60 s, then reverses the
/// error to -2 km/h and returns the time until the output turns negative.
fn recovery_time_s(anti_windup: AntiWindup) -> f64 {
    let dt = 0.01;
    let mut c = pi(0.02, 0.05, anti_windup);
    let mut u = 0.0;
    for _ in 0..6000 {
        u = c.update(10.0, dt);
    }
    assert_eq!(u, 1.0);
    let mut t = 0.0;
    while c.update(-2.0, dt) >= 0.0 {
        t += dt;
        if t > 1000.0 {
            break;
        }
    }
    t
}

#[test]
fn anti_windup_bounds_the_recovery_time() {
    // Conditional integration freezes the integral where the output
    // saturated: Kp·e + I = 1 with Kp·e = 0.2, so I = 0.8. With e = -2 km/h
    // the output -0.04 + I turns negative after (0.8 - 0.04) / (0.05·2) = 7.6 s.
    let with = recovery_time_s(AntiWindup::ConditionalIntegration);
    assert!((with - 7.6).abs() <= 0.02, "recovery with anti-windup {with} s");
    // Plain integration winds up to 0.05·10·60 = 30: (30 - 0.04) / 0.1 = 299.6 s.
    let without = recovery_time_s(AntiWindup::None);
    assert!((without - 299.6).abs() <= 0.05, "recovery without anti-windup {without} s");
    assert!(without > 30.0 * with);
}
