//! Reducer and wheel: the kinematic and torque links between the motor shaft
//! and the road.

use std::f64::consts::PI;

/// Fixed-ratio reducer with losses in the direction of power flow (ERRATA 7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reducer {
    /// Ratio i = motor speed / wheel speed (-).
    pub ratio: f64,
    /// Efficiency eta (-), in (0, 1].
    pub efficiency: f64,
}

impl Reducer {
    /// Wheel torque (Nm, summed over the driven wheels) for a motor torque
    /// (Nm) at a motor speed (rpm, signed).
    ///
    /// Power flows motor to wheel when `T_m * n_m > 0`, or at standstill
    /// (`n_m = 0`): `T_w = T_m * i * eta`. It flows wheel to motor when
    /// `T_m * n_m < 0` (regeneration): `T_m = T_w * eta / i`, so
    /// `T_w = T_m * i / eta`: the losses reduce what is recovered.
    pub fn wheel_torque(&self, motor_torque_nm: f64, motor_speed_rpm: f64) -> f64 {
        if motor_torque_nm * motor_speed_rpm >= 0.0 {
            motor_torque_nm * self.ratio * self.efficiency
        } else {
            motor_torque_nm * self.ratio / self.efficiency
        }
    }

    /// Motor speed (rpm) for a wheel speed (rpm): `n_m = n_w * i`.
    pub fn motor_speed(&self, wheel_speed_rpm: f64) -> f64 {
        wheel_speed_rpm * self.ratio
    }
}

/// The wheel: rolling radius only (no slip).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wheel {
    /// Rolling radius r (m).
    pub radius_m: f64,
}

impl Wheel {
    /// Force at the contact patch (N) for a wheel torque (Nm): `F = T_w / r`.
    pub fn force(&self, wheel_torque_nm: f64) -> f64 {
        wheel_torque_nm / self.radius_m
    }

    /// Wheel speed (rpm) for a vehicle speed (m/s): `n_w = u / (2 pi r) * 60`.
    pub fn speed_rpm(&self, vehicle_speed_mps: f64) -> f64 {
        vehicle_speed_mps / (2.0 * PI * self.radius_m) * 60.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn losses_reduce_drive_and_regen_alike() {
        let r = Reducer { ratio: 10.0, efficiency: 0.9 };
        // Driving: wheel power = 0.9 * shaft power.
        let tw = r.wheel_torque(100.0, 1000.0);
        assert!((tw - 900.0).abs() < 1e-12);
        // Regenerating: shaft power = 0.9 * wheel power.
        let tw = r.wheel_torque(-100.0, 1000.0);
        let p_wheel = tw * 1000.0 / 10.0;
        let p_shaft = -100.0 * 1000.0;
        assert!((p_shaft / p_wheel - 0.9).abs() < 1e-12);
        let w = Wheel { radius_m: 0.34 };
        assert!((w.speed_rpm(2.0 * PI * 0.34) - 60.0).abs() < 1e-12);
        assert!((w.force(34.0) - 100.0).abs() < 1e-12);
    }
}
