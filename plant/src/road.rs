//! The road: grade as a percentage (100 * tan(alpha), ERRATA 5), constant or
//! varying with distance or time, and whether the vehicle may roll backwards.
//!
//! Scenario section:
//!
//! ```toml
//! [road]
//! grade_pct = 30.0          # constant grade (%), positive uphill
//! allow_rollback = false    # default: a vehicle that cannot hold the grade is held at standstill
//!
//! # or, instead of grade_pct, a profile over distance (m) or time (s):
//! [road.profile]
//! distance_m = [0.0, 500.0, 1000.0]
//! grade_pct = [0.0, 8.0, 0.0]
//! ```

use crate::lookup::{Table1, TableError};
use serde::Deserialize;

/// Largest grade magnitude accepted (%): 100 % is 45 degrees.
pub const GRADE_MAX_PCT: f64 = 100.0;

/// How the grade varies.
#[derive(Debug, Clone, PartialEq)]
pub enum Grade {
    /// The same grade everywhere (%).
    Constant(f64),
    /// A table over the vehicle's position along the road (m; it decreases
    /// when rolling backwards), linear between points, clamped at the ends.
    OverDistance(Table1),
    /// A table over scenario time (s), linear between points, clamped.
    OverTime(Table1),
}

/// The road the plant drives on.
#[derive(Debug, Clone, PartialEq)]
pub struct Road {
    /// The grade profile.
    pub grade: Grade,
    /// True: a vehicle that cannot hold the grade rolls back. False: it is
    /// held at standstill (as by a hill-hold) and never moves backwards.
    pub allow_rollback: bool,
}

impl Default for Road {
    fn default() -> Self {
        Self::flat()
    }
}

impl Road {
    /// A level road, no rollback.
    pub fn flat() -> Self {
        Self { grade: Grade::Constant(0.0), allow_rollback: false }
    }

    /// A constant grade (%).
    pub fn constant(grade_pct: f64, allow_rollback: bool) -> Self {
        Self { grade: Grade::Constant(grade_pct), allow_rollback }
    }

    /// The grade (%) at a position (m) and time (s).
    pub fn grade_pct(&self, position_m: f64, time_s: f64) -> f64 {
        match &self.grade {
            Grade::Constant(g) => *g,
            Grade::OverDistance(t) => t.eval(position_m),
            Grade::OverTime(t) => t.eval(time_s),
        }
    }
}

/// Why a `[road]` section cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RoadError {
    /// Both a constant grade and a profile.
    #[error("[road]: give either grade_pct or [road.profile], not both")]
    Ambiguous,
    /// A profile with neither or both axes.
    #[error("[road.profile]: give exactly one axis, distance_m (m) or time_s (s)")]
    ProfileAxis,
    /// A grade beyond +/-100 % or not finite.
    #[error("[road]: grade {0} % is outside [-100, 100] % (100 % = 45 degrees)")]
    GradeRange(f64),
    /// A bad profile table.
    #[error("[road.profile]: {0}")]
    Table(#[from] TableError),
}

/// The scenario's `[road]` section.
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RoadConfig {
    /// Constant grade (%), positive uphill.
    #[serde(default)]
    pub grade_pct: Option<f64>,
    /// A grade profile instead.
    #[serde(default)]
    pub profile: Option<GradeProfileConfig>,
    /// Whether the vehicle may roll backwards (default false).
    #[serde(default)]
    pub allow_rollback: bool,
}

/// `[road.profile]`: grade over distance or over time.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GradeProfileConfig {
    /// Position axis (m), strictly increasing.
    #[serde(default)]
    pub distance_m: Option<Vec<f64>>,
    /// Time axis (s), strictly increasing.
    #[serde(default)]
    pub time_s: Option<Vec<f64>>,
    /// Grade at each axis point (%).
    pub grade_pct: Vec<f64>,
}

impl RoadConfig {
    /// The road this section describes.
    pub fn build(&self) -> Result<Road, RoadError> {
        let check = |g: f64| {
            if g.is_finite() && g.abs() <= GRADE_MAX_PCT {
                Ok(())
            } else {
                Err(RoadError::GradeRange(g))
            }
        };
        let grade = match (&self.grade_pct, &self.profile) {
            (Some(_), Some(_)) => return Err(RoadError::Ambiguous),
            (None, None) => Grade::Constant(0.0),
            (Some(g), None) => {
                check(*g)?;
                Grade::Constant(*g)
            }
            (None, Some(p)) => {
                for g in &p.grade_pct {
                    check(*g)?;
                }
                match (&p.distance_m, &p.time_s) {
                    (Some(x), None) => Grade::OverDistance(Table1::new(x.clone(), p.grade_pct.clone())?),
                    (None, Some(t)) => Grade::OverTime(Table1::new(t.clone(), p.grade_pct.clone())?),
                    _ => return Err(RoadError::ProfileAxis),
                }
            }
        };
        Ok(Road { grade, allow_rollback: self.allow_rollback })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<RoadConfig, toml::de::Error> {
        toml::from_str(s)
    }

    #[test]
    fn sections_build_roads() -> Result<(), Box<dyn std::error::Error>> {
        let r = parse("grade_pct = 30.0")?.build()?;
        assert_eq!(r.grade_pct(123.0, 4.0), 30.0);
        assert!(!r.allow_rollback);
        let r =
            parse("allow_rollback = true\n[profile]\ndistance_m = [0, 100]\ngrade_pct = [0, 10]")?.build()?;
        assert_eq!(r.grade_pct(50.0, 0.0), 5.0);
        assert!(r.allow_rollback);
        let r = parse("[profile]\ntime_s = [0, 10]\ngrade_pct = [0, -10]")?.build()?;
        assert_eq!(r.grade_pct(0.0, 20.0), -10.0);
        Ok(())
    }

    #[test]
    fn bad_sections_are_errors() -> Result<(), toml::de::Error> {
        assert!(parse("grade = 3").is_err());
        assert_eq!(parse("grade_pct = 130")?.build(), Err(RoadError::GradeRange(130.0)));
        assert_eq!(
            parse("grade_pct = 1\n[profile]\ntime_s = [0]\ngrade_pct = [0]")?.build(),
            Err(RoadError::Ambiguous)
        );
        assert_eq!(parse("[profile]\ngrade_pct = [0]")?.build(), Err(RoadError::ProfileAxis));
        assert!(matches!(
            parse("[profile]\ntime_s = [0, 0]\ngrade_pct = [0, 1]")?.build(),
            Err(RoadError::Table(TableError::NotIncreasing { .. }))
        ));
        Ok(())
    }
}
