//! The high-voltage battery: OCV over SOC, one internal resistance, the exact
//! solution of the power/voltage loop, power limits and SOC.
//!
//! Per cell: `V_cell = V_oc(SOC) - r_0 I`, and the pack (N_s in series, N_p in
//! parallel) delivers `P = N_s N_p (V_oc I - r_0 I^2)`. The seed breaks this
//! algebraic loop with a one-step Memory block; here the quadratic is solved
//! exactly (ERRATA 4). When the demanded power exceeds the pack's
//! matched-load maximum `N_s N_p V_oc^2 / (4 r_0)` the discriminant is
//! negative and the power is limited to that maximum.

use crate::lookup::Table1;
use crate::params::PlantParams;

/// The pack.
#[derive(Debug, Clone, PartialEq)]
pub struct Battery {
    ocv: Table1,
    /// Cell resistance (ohm).
    pub cell_res_ohm: f64,
    /// Cell capacity (Ah).
    pub cell_cap_ah: f64,
    /// Cells in series.
    pub series: f64,
    /// Cells in parallel.
    pub parallel: f64,
    /// Minimum SOC (%).
    pub soc_min_pct: f64,
    /// Charge power limit away from full (kW).
    pub charge_power_max_kw: f64,
    /// SOC where charging stops (%).
    pub soc_max_charge_pct: f64,
    /// Taper band below `soc_max_charge_pct` (%-points).
    pub charge_taper_pct: f64,
    /// Optional cap on the discharge limit (kW).
    pub discharge_power_max_kw: Option<f64>,
}

/// The pack's operating point for a power demand.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BatteryPoint {
    /// Terminal power actually delivered (W, positive discharging).
    pub power_w: f64,
    /// Pack terminal voltage (V).
    pub voltage_v: f64,
    /// Pack current (A, positive discharging).
    pub current_a: f64,
    /// Cell current (A).
    pub cell_current_a: f64,
    /// Pack open-circuit voltage (V).
    pub ocv_v: f64,
    /// True when the demand exceeded what the pack can deliver.
    pub limited: bool,
}

impl Battery {
    /// The battery of a validated parameter set.
    pub fn from_params(p: &PlantParams) -> Result<Self, crate::lookup::TableError> {
        Ok(Self {
            ocv: Table1::new(p.ocv_soc_pct.clone(), p.ocv_v.clone())?,
            cell_res_ohm: p.cell_res_ohm,
            cell_cap_ah: p.cell_cap_ah,
            series: f64::from(p.cells_series),
            parallel: f64::from(p.cells_parallel),
            soc_min_pct: p.soc_min_pct,
            charge_power_max_kw: p.charge_power_max_kw,
            soc_max_charge_pct: p.soc_max_charge_pct,
            charge_taper_pct: p.charge_taper_pct,
            discharge_power_max_kw: p.discharge_power_max_kw,
        })
    }

    /// Cell open-circuit voltage (V) at a SOC (%).
    pub fn cell_ocv(&self, soc_pct: f64) -> f64 {
        self.ocv.eval(soc_pct)
    }

    fn cells(&self) -> f64 {
        self.series * self.parallel
    }

    /// The matched-load maximum `N_s N_p V_oc^2 / (4 r_0)` (W).
    pub fn max_power_w(&self, soc_pct: f64) -> f64 {
        self.max_power_at_ocv_w(self.cell_ocv(soc_pct))
    }

    /// [`Self::max_power_w`] at a cell OCV already looked up (V).
    fn max_power_at_ocv_w(&self, cell_ocv_v: f64) -> f64 {
        let v = cell_ocv_v;
        self.cells() * v * v / (4.0 * self.cell_res_ohm)
    }

    /// The discharge power limit published to the VCU (kW): the pack maximum,
    /// capped by `DischgPwrMax`, zero at or below `SOCMin`.
    pub fn discharge_limit_kw(&self, soc_pct: f64) -> f64 {
        if soc_pct <= self.soc_min_pct {
            return 0.0;
        }
        self.discharge_limit_at_ocv_kw(soc_pct, self.cell_ocv(soc_pct))
    }

    /// [`Self::discharge_limit_kw`] with the cell OCV at `soc_pct` already
    /// looked up (the integrator needs it twice per evaluation: one lookup).
    pub fn discharge_limit_at_ocv_kw(&self, soc_pct: f64, cell_ocv_v: f64) -> f64 {
        if soc_pct <= self.soc_min_pct {
            return 0.0;
        }
        let p = self.max_power_at_ocv_w(cell_ocv_v) / 1000.0;
        match self.discharge_power_max_kw {
            Some(cap) => p.min(cap),
            None => p,
        }
    }

    /// The charge power limit published to the VCU (kW, >= 0): `ChgPwrMax`,
    /// falling linearly to zero over the last `ChgTaper` below `SOCMaxChg`.
    pub fn charge_limit_kw(&self, soc_pct: f64) -> f64 {
        let headroom = self.soc_max_charge_pct - soc_pct;
        if headroom <= 0.0 {
            0.0
        } else if headroom >= self.charge_taper_pct {
            self.charge_power_max_kw
        } else {
            self.charge_power_max_kw * headroom / self.charge_taper_pct
        }
    }

    /// The operating point for a terminal power demand (W, positive discharging).
    ///
    /// Per cell, `r_0 I^2 - V_oc I + P_cell = 0`; the root that goes through
    /// zero with the power is `I = 2 P_cell / (V_oc + sqrt(V_oc^2 - 4 r_0 P_cell))`
    /// (the stable form of the quadratic formula, exact also for charging).
    pub fn solve(&self, power_w: f64, soc_pct: f64) -> BatteryPoint {
        self.solve_at_ocv(power_w, self.cell_ocv(soc_pct))
    }

    /// [`Self::solve`] with the cell OCV (V) already looked up.
    pub fn solve_at_ocv(&self, power_w: f64, cell_ocv_v: f64) -> BatteryPoint {
        let voc = cell_ocv_v;
        let r = self.cell_res_ohm;
        let demand = if power_w.is_finite() { power_w } else { 0.0 };
        let p_cell = demand / self.cells();
        let disc = voc * voc - 4.0 * r * p_cell;
        let (i_cell, limited) = if disc >= 0.0 {
            let den = voc + disc.sqrt();
            (if den > 0.0 { 2.0 * p_cell / den } else { 0.0 }, false)
        } else {
            // Beyond the maximum: the pack delivers its matched-load power.
            (voc / (2.0 * r), true)
        };
        let v_cell = voc - r * i_cell;
        let voltage_v = self.series * v_cell;
        let current_a = self.parallel * i_cell;
        BatteryPoint {
            power_w: if limited { voltage_v * current_a } else { demand },
            voltage_v,
            current_a,
            cell_current_a: i_cell,
            ocv_v: self.series * voc,
            limited,
        }
    }

    /// dSOC/dt (%/s) for a pack current (A): `-100 I / (3600 C N_p)` (ERRATA 3).
    pub fn soc_rate(&self, pack_current_a: f64) -> f64 {
        -100.0 * pack_current_a / (3600.0 * self.cell_cap_ah * self.parallel)
    }

    /// Pack capacity (Ah).
    pub fn capacity_ah(&self) -> f64 {
        self.cell_cap_ah * self.parallel
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn charge_limit_tapers_below_full() -> Result<(), crate::lookup::TableError> {
        let b = Battery::from_params(&PlantParams::seed_default())?;
        assert_eq!(b.charge_limit_kw(100.0), 0.0);
        assert_eq!(b.charge_limit_kw(99.0), 165.0);
        assert!((b.charge_limit_kw(99.75) - 82.5).abs() < 1e-9);
        assert_eq!(b.discharge_limit_kw(15.0), 0.0);
        assert!(b.discharge_limit_kw(15.1) > 1000.0);
        Ok(())
    }
}
