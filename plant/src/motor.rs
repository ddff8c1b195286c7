//! The traction motor: external characteristics, the battery's power limits,
//! and electrical power.
//!
//! Sign conventions: torque positive drives the vehicle forward, speed
//! positive when the vehicle moves forward. The characteristics are looked up
//! with |n|, so rolling backwards has the same limits. Electrical power
//! `P_e > 0` is drawn from the battery, `P_e < 0` fed back (ERRATA 2: the
//! seed's `P_e = T n / 9550`, kW from Nm and rpm).

use crate::lookup::{Table1, Table2};
use crate::params::{EfficiencyModel, PlantParams};

/// `P [kW] = T [Nm] * n [rpm] / 9550` (ERRATA 2).
pub const KW_PER_NM_RPM: f64 = 1.0 / 9550.0;

/// Loss model between shaft and terminals.
#[derive(Debug, Clone, PartialEq)]
pub enum Efficiency {
    /// Electrical power equals shaft power (the seed).
    Lossless,
    /// One efficiency in both directions.
    Constant(f64),
    /// Efficiency over (|n| rpm, |T| Nm).
    Map(Table2),
}

impl Efficiency {
    /// Efficiency at an operating point, in (0, 1].
    pub fn at(&self, speed_rpm: f64, torque_nm: f64) -> f64 {
        let e = match self {
            Self::Lossless => 1.0,
            Self::Constant(e) => *e,
            Self::Map(m) => m.eval(speed_rpm.abs(), torque_nm.abs()),
        };
        // Validation keeps this in (0, 1]; the clamp guards the division below.
        e.clamp(1e-3, 1.0)
    }
}

/// The motor.
#[derive(Debug, Clone, PartialEq)]
pub struct Motor {
    drive: Table1,
    generate: Table1,
    speed_max_rpm: f64,
    efficiency: Efficiency,
}

/// A motor operating point.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorPoint {
    /// Shaft torque (Nm).
    pub torque_nm: f64,
    /// Electrical power at the terminals (kW, positive drawn from the battery).
    pub power_elec_kw: f64,
    /// Shaft (mechanical) power (kW).
    pub power_mech_kw: f64,
}

impl Motor {
    /// The motor of a validated parameter set.
    pub fn from_params(p: &PlantParams) -> Result<Self, crate::lookup::TableError> {
        let efficiency = match p.efficiency_model {
            EfficiencyModel::Lossless => Efficiency::Lossless,
            EfficiencyModel::Constant => Efficiency::Constant(p.motor_efficiency.unwrap_or(1.0)),
            EfficiencyModel::Map => Efficiency::Map(Table2::new(
                p.eff_map_speed_rpm.clone().unwrap_or_default(),
                p.eff_map_torque_nm.clone().unwrap_or_default(),
                p.eff_map.as_deref().unwrap_or_default(),
            )?),
        };
        Ok(Self {
            drive: Table1::new(p.drive_speed_rpm.clone(), p.drive_torque_nm.clone())?,
            generate: Table1::new(p.gen_speed_rpm.clone(), p.gen_torque_nm.clone())?,
            speed_max_rpm: p.motor_speed_max_rpm,
            efficiency,
        })
    }

    /// Drive torque limit `T_drv(n)` (Nm, >= 0); zero above `MSpdMax`.
    pub fn drive_limit(&self, speed_rpm: f64) -> f64 {
        let n = speed_rpm.abs();
        if n > self.speed_max_rpm {
            0.0
        } else {
            self.drive.eval(n).max(0.0)
        }
    }

    /// Generating torque limit `T_gen(n)` (Nm, <= 0, ERRATA 6); zero above `MSpdMax`.
    pub fn generate_limit(&self, speed_rpm: f64) -> f64 {
        let n = speed_rpm.abs();
        if n > self.speed_max_rpm {
            0.0
        } else {
            self.generate.eval(n).min(0.0)
        }
    }

    /// The loss model.
    pub fn efficiency(&self) -> &Efficiency {
        &self.efficiency
    }

    /// Electrical power (kW) at a torque and speed: shaft power / eta when
    /// motoring, shaft power * eta when generating.
    pub fn power_elec_kw(&self, torque_nm: f64, speed_rpm: f64) -> f64 {
        let mech = torque_nm * speed_rpm * KW_PER_NM_RPM;
        let eta = self.efficiency.at(speed_rpm, torque_nm);
        if mech >= 0.0 {
            mech / eta
        } else {
            mech * eta
        }
    }

    /// The largest torque magnitude, in the direction of `torque_nm`, whose
    /// electrical power stays within the battery's limits (kW, both >= 0).
    fn power_limited(&self, torque_nm: f64, speed_rpm: f64, discharge_kw: f64, charge_kw: f64) -> f64 {
        if speed_rpm == 0.0 && torque_nm != 0.0 && discharge_kw <= 0.0 {
            // At standstill the torque costs no power yet, but any motion it
            // causes would draw power the pack does not have: none.
            return 0.0;
        }
        let p = self.power_elec_kw(torque_nm, speed_rpm);
        let limit = if p > discharge_kw {
            discharge_kw
        } else if -p > charge_kw {
            -charge_kw
        } else {
            return torque_nm;
        };
        match self.efficiency {
            Efficiency::Lossless | Efficiency::Constant(_) => {
                // P_e is linear in T for a fixed direction of power flow.
                let per_nm = p / torque_nm;
                if per_nm.is_finite() && per_nm != 0.0 {
                    limit / per_nm
                } else {
                    0.0
                }
            }
            Efficiency::Map(_) => {
                // |P_e| grows with |T| for any sensible map: bisect the scale.
                let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
                for _ in 0..50 {
                    let mid = 0.5 * (lo + hi);
                    let pm = self.power_elec_kw(torque_nm * mid, speed_rpm);
                    if pm.abs() <= limit.abs() {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                torque_nm * lo
            }
        }
    }

    /// Largest drive torque (Nm, >= 0) at this speed within the external
    /// characteristic and the battery's limits.
    pub fn drive_capability(&self, speed_rpm: f64, discharge_kw: f64, charge_kw: f64) -> f64 {
        let t = self.drive_limit(speed_rpm);
        self.power_limited(t, speed_rpm, discharge_kw, charge_kw).max(0.0)
    }

    /// Largest regenerative torque magnitude (Nm, >= 0) at this speed within
    /// the generating characteristic and the battery's limits.
    pub fn regen_capability(&self, speed_rpm: f64, discharge_kw: f64, charge_kw: f64) -> f64 {
        let t = self.generate_limit(speed_rpm);
        -self.power_limited(t, speed_rpm, discharge_kw, charge_kw).min(0.0)
    }

    /// The torque the motor delivers for a command: `min(T_cmd, T_drv(n))`
    /// when driving, `max(T_cmd, T_gen(n))` when generating, then within the
    /// battery's power limits; with its electrical power.
    pub fn operate(
        &self,
        torque_cmd_nm: f64,
        speed_rpm: f64,
        discharge_kw: f64,
        charge_kw: f64,
    ) -> MotorPoint {
        let cmd = if torque_cmd_nm.is_finite() { torque_cmd_nm } else { 0.0 };
        let t = if cmd >= 0.0 {
            cmd.min(self.drive_limit(speed_rpm))
        } else {
            cmd.max(self.generate_limit(speed_rpm))
        };
        let t = self.power_limited(t, speed_rpm, discharge_kw.max(0.0), charge_kw.max(0.0));
        MotorPoint {
            torque_nm: t,
            power_elec_kw: self.power_elec_kw(t, speed_rpm),
            power_mech_kw: t * speed_rpm * KW_PER_NM_RPM,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn motor() -> Result<Motor, crate::lookup::TableError> {
        Motor::from_params(&PlantParams::seed_default())
    }

    #[test]
    fn default_motor_is_295_nm_then_165_kw_within_0_01_percent() -> Result<(), crate::lookup::TableError> {
        let m = motor()?;
        let base = 165.0 * 9550.0 / 295.0;
        for k in 0..=2000 {
            let n = f64::from(k) * 10.0;
            let t = m.drive_limit(n);
            if n <= base {
                assert!((t - 295.0).abs() < 1e-9, "n = {n}: {t}");
            } else {
                let p = t * n / 9550.0;
                assert!((p / 165.0 - 1.0).abs() < 1e-4, "n = {n}: {p} kW");
            }
            assert_eq!(m.generate_limit(n), -t);
        }
        assert_eq!(m.drive_limit(20000.5), 0.0);
        assert_eq!(m.drive_limit(-3000.0), 295.0);
        Ok(())
    }

    #[test]
    fn torque_follows_the_characteristic_and_battery_limits() -> Result<(), crate::lookup::TableError> {
        let m = motor()?;
        let big = 1e9;
        assert_eq!(m.operate(400.0, 1000.0, big, big).torque_nm, 295.0);
        assert_eq!(m.operate(-400.0, 1000.0, big, big).torque_nm, -295.0);
        assert_eq!(m.operate(100.0, 1000.0, big, big).torque_nm, 100.0);
        assert_eq!(m.operate(100.0, 25000.0, big, big).torque_nm, 0.0);
        // 50 kW discharge limit at 4000 rpm: T = 50 * 9550 / 4000.
        let p = m.operate(295.0, 4000.0, 50.0, big);
        assert!((p.torque_nm - 119.375).abs() < 1e-9);
        assert!((p.power_elec_kw - 50.0).abs() < 1e-9);
        // 20 kW charge limit.
        let p = m.operate(-295.0, 4000.0, big, 20.0);
        assert!((p.power_elec_kw + 20.0).abs() < 1e-9);
        assert!((m.regen_capability(4000.0, big, 20.0) - 47.75).abs() < 1e-9);
        assert_eq!(m.operate(f64::NAN, 4000.0, big, big).torque_nm, 0.0);
        Ok(())
    }

    #[test]
    fn efficiency_applies_in_the_direction_of_power_flow() {
        let mut p = PlantParams::seed_default();
        p.efficiency_model = EfficiencyModel::Constant;
        p.motor_efficiency = Some(0.9);
        let Ok(m) = Motor::from_params(&p) else { panic!("motor") };
        let drive = m.operate(100.0, 3000.0, 1e9, 1e9);
        assert!((drive.power_elec_kw - drive.power_mech_kw / 0.9).abs() < 1e-12);
        let regen = m.operate(-100.0, 3000.0, 1e9, 1e9);
        assert!((regen.power_elec_kw - regen.power_mech_kw * 0.9).abs() < 1e-12);
        // The discharge limit holds at the terminals, losses included.
        let lim = m.operate(295.0, 3000.0, 30.0, 1e9);
        assert!((lim.power_elec_kw - 30.0).abs() < 1e-9);
    }

    #[test]
    fn map_efficiency_limits_by_bisection() {
        let mut p = PlantParams::seed_default();
        p.efficiency_model = EfficiencyModel::Map;
        p.eff_map_speed_rpm = Some(vec![0.0, 20000.0]);
        p.eff_map_torque_nm = Some(vec![0.0, 300.0]);
        p.eff_map = Some(vec![vec![0.8, 0.9], vec![0.9, 0.95]]);
        let Ok(m) = Motor::from_params(&p) else { panic!("motor") };
        let lim = m.operate(295.0, 3000.0, 30.0, 1e9);
        assert!((lim.power_elec_kw - 30.0).abs() < 1e-6, "{}", lim.power_elec_kw);
        assert!(lim.torque_nm > 0.0 && lim.torque_nm < 295.0);
    }
}
