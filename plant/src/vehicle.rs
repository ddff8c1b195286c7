//! Longitudinal road loads (the seed's resistance model without the inertia
//! term, which is the left-hand side of the equation of motion: ERRATA 1).

use crate::params::PlantParams;

/// m/s to km/h.
pub const KMH_PER_MPS: f64 = 3.6;

/// Body and road-load parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    /// Mass m (kg).
    pub mass_kg: f64,
    /// Rotating-mass factor delta (-).
    pub mass_factor: f64,
    /// Rolling resistance coefficient f (-).
    pub rolling_coeff: f64,
    /// Drag coefficient Cd (-).
    pub drag_coeff: f64,
    /// Frontal area A (m^2).
    pub frontal_area_m2: f64,
    /// Gravitational acceleration g (m/s^2).
    pub gravity: f64,
}

/// The road loads at one instant (N).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RoadLoads {
    /// Rolling resistance magnitude `m g f cos(alpha)` (acts against motion).
    pub rolling_n: f64,
    /// Aerodynamic drag `Cd A u |u| / 21.15` (u in km/h), signed with the speed.
    pub aero_n: f64,
    /// Grade force `m g sin(alpha)`, positive pulling backwards (uphill).
    pub grade_n: f64,
}

/// Rolling resistance and grade force on one grade (N), see [`Body::grade_forces`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GradeForces {
    /// The grade they were computed for (%).
    pub grade_pct: f64,
    /// `m g f cos(alpha)`.
    pub rolling_n: f64,
    /// `m g sin(alpha)`.
    pub grade_n: f64,
}

impl Body {
    /// From the parameters.
    pub fn from_params(p: &PlantParams) -> Self {
        Self {
            mass_kg: p.mass_kg,
            mass_factor: p.mass_factor,
            rolling_coeff: p.rolling_coeff,
            drag_coeff: p.drag_coeff,
            frontal_area_m2: p.frontal_area_m2,
            gravity: p.gravity,
        }
    }

    /// Effective (inertial) mass `delta * m` (kg).
    pub fn effective_mass(&self) -> f64 {
        self.mass_factor * self.mass_kg
    }

    /// Road loads at a speed (m/s) and grade (%, tan(alpha) * 100).
    pub fn loads(&self, speed_mps: f64, grade_pct: f64) -> RoadLoads {
        self.loads_on(speed_mps, &self.grade_forces(grade_pct))
    }

    /// The speed-independent part of the loads on a grade (%): rolling
    /// resistance and grade force. They cost an atan, a cos and a sin, so the
    /// integrator keeps them while the grade does not change.
    pub fn grade_forces(&self, grade_pct: f64) -> GradeForces {
        let alpha = (grade_pct / 100.0).atan();
        let weight = self.mass_kg * self.gravity;
        GradeForces {
            grade_pct,
            rolling_n: weight * self.rolling_coeff * alpha.cos(),
            grade_n: weight * alpha.sin(),
        }
    }

    /// Road loads at a speed (m/s) on a grade whose forces are known.
    pub fn loads_on(&self, speed_mps: f64, g: &GradeForces) -> RoadLoads {
        let u = speed_mps * KMH_PER_MPS;
        RoadLoads {
            rolling_n: g.rolling_n,
            aero_n: self.drag_coeff * self.frontal_area_m2 * u * u.abs() / 21.15,
            grade_n: g.grade_n,
        }
    }
}
