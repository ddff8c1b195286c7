//! Plant parameters: the seed's parameter table (same key names as its
//! MATLAB script) plus this project's additions, read from TOML with serde.
//!
//! Loading never panics: a file that is not TOML, has unknown keys or wrong
//! types, or whose values are out of range, gives a [`ParamError`] that names
//! every offending key and what it must be. The default file
//! (`plant/params/default.toml`) is embedded in the binary.

use crate::lookup::{check_axis, check_finite, TableError};
use evsil_dbc::SignalDef;
use serde::Deserialize;
use std::fmt;

/// The default parameter file (the seed's table, with the decisions documented in it).
pub const DEFAULT_PARAMS_TOML: &str = include_str!("../params/default.toml");

/// How the motor's electrical power relates to its shaft power.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum EfficiencyModel {
    /// The seed's motor: P_e = T * n / 9550 exactly.
    #[default]
    Lossless,
    /// One efficiency `MotEff` in both directions.
    Constant,
    /// A map `MotEffMap_2Z_Eff` over speed (`MotEffMap_1X_rpm`) and torque
    /// magnitude (`MotEffMap_1Y_Trq`).
    Map,
}

/// All plant parameters. TOML keys are the seed's script names; units are in
/// the field documentation and in the default file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantParams {
    /// `CVW`: vehicle mass (kg).
    #[serde(rename = "CVW")]
    pub mass_kg: f64,
    /// `f`: rolling resistance coefficient (-).
    #[serde(rename = "f")]
    pub rolling_coeff: f64,
    /// `Cd`: aerodynamic drag coefficient (-).
    #[serde(rename = "Cd")]
    pub drag_coeff: f64,
    /// `WindAS`: frontal area (m^2).
    #[serde(rename = "WindAS")]
    pub frontal_area_m2: f64,
    /// `MTC`: rotating-mass factor delta (-); the effective mass is delta * m.
    #[serde(rename = "MTC")]
    pub mass_factor: f64,
    /// `RollRad`: tyre rolling radius (m).
    #[serde(rename = "RollRad")]
    pub wheel_radius_m: f64,
    /// `GeatR`: reducer ratio, motor speed / wheel speed (-).
    #[serde(rename = "GeatR")]
    pub gear_ratio: f64,
    /// `GeatE`: reducer efficiency (-), in (0, 1].
    #[serde(rename = "GeatE")]
    pub gear_efficiency: f64,
    /// `MSpdMax`: motor maximum speed (rpm); no torque above it.
    #[serde(rename = "MSpdMax")]
    pub motor_speed_max_rpm: f64,
    /// `MDrv_1X_rpm`: speed axis of the drive characteristic (rpm).
    #[serde(rename = "MDrv_1X_rpm")]
    pub drive_speed_rpm: Vec<f64>,
    /// `MDrv_1Y_Trq`: drive torque limit (Nm, >= 0).
    #[serde(rename = "MDrv_1Y_Trq")]
    pub drive_torque_nm: Vec<f64>,
    /// `MGen_1X_rpm`: speed axis of the generating characteristic (rpm).
    #[serde(rename = "MGen_1X_rpm")]
    pub gen_speed_rpm: Vec<f64>,
    /// `MGen_1Y_Trq`: generating torque limit (Nm, <= 0: ERRATA 6).
    #[serde(rename = "MGen_1Y_Trq")]
    pub gen_torque_nm: Vec<f64>,
    /// `OCV_1X_Pot`: SOC axis of the cell open-circuit voltage (%).
    #[serde(rename = "OCV_1X_Pot")]
    pub ocv_soc_pct: Vec<f64>,
    /// `OCV_1Y_V`: cell open-circuit voltage (V).
    #[serde(rename = "OCV_1Y_V")]
    pub ocv_v: Vec<f64>,
    /// `CellRes`: cell internal resistance (ohm).
    #[serde(rename = "CellRes")]
    pub cell_res_ohm: f64,
    /// `CellCap`: cell capacity (Ah).
    #[serde(rename = "CellCap")]
    pub cell_cap_ah: f64,
    /// `BatNum_S`: cells in series (-).
    #[serde(rename = "BatNum_S")]
    pub cells_series: u32,
    /// `BatNum_P`: cells in parallel (-).
    #[serde(rename = "BatNum_P")]
    pub cells_parallel: u32,
    /// `SOCIni`: initial state of charge (%).
    #[serde(rename = "SOCIni")]
    pub soc_initial_pct: f64,
    /// `SOCMin`: minimum state of charge (%): no discharge at or below it.
    #[serde(rename = "SOCMin")]
    pub soc_min_pct: f64,

    // ---- additions of this project ----
    /// `g`: gravitational acceleration (m/s^2).
    #[serde(rename = "g")]
    pub gravity: f64,
    /// `ChgPwrMax`: largest charging (regenerative) power the pack accepts (kW).
    #[serde(rename = "ChgPwrMax")]
    pub charge_power_max_kw: f64,
    /// `SOCMaxChg`: SOC at which charging stops (%).
    #[serde(rename = "SOCMaxChg")]
    pub soc_max_charge_pct: f64,
    /// `ChgTaper`: SOC band below `SOCMaxChg` over which the charge limit
    /// falls linearly to zero (%-points).
    #[serde(rename = "ChgTaper")]
    pub charge_taper_pct: f64,
    /// `DischgPwrMax`: optional cap on the discharge power limit (kW); absent:
    /// the pack's matched-load maximum alone.
    #[serde(rename = "DischgPwrMax", default)]
    pub discharge_power_max_kw: Option<f64>,
    /// `BrkTau`: time constant of the hydraulic brake's first-order lag (s); 0: no lag.
    #[serde(rename = "BrkTau")]
    pub brake_tau_s: f64,
    /// `MotEffModel`: `"lossless"` (the seed), `"constant"` or `"map"`.
    #[serde(rename = "MotEffModel", default)]
    pub efficiency_model: EfficiencyModel,
    /// `MotEff`: constant motor efficiency (-), in (0, 1]; with `MotEffModel = "constant"`.
    #[serde(rename = "MotEff", default)]
    pub motor_efficiency: Option<f64>,
    /// `MotEffMap_1X_rpm`: speed axis of the efficiency map (rpm).
    #[serde(rename = "MotEffMap_1X_rpm", default)]
    pub eff_map_speed_rpm: Option<Vec<f64>>,
    /// `MotEffMap_1Y_Trq`: torque-magnitude axis of the efficiency map (Nm).
    #[serde(rename = "MotEffMap_1Y_Trq", default)]
    pub eff_map_torque_nm: Option<Vec<f64>>,
    /// `MotEffMap_2Z_Eff`: efficiency (-), one row per speed point, one value per torque point.
    #[serde(rename = "MotEffMap_2Z_Eff", default)]
    pub eff_map: Option<Vec<Vec<f64>>>,
    /// `SubStep`: largest integration step inside a tick (s).
    #[serde(rename = "SubStep")]
    pub sub_step_s: f64,
}

/// Every TOML key [`PlantParams`] knows, in file order.
pub const KEYS: &[&str] = &[
    "CVW",
    "f",
    "Cd",
    "WindAS",
    "MTC",
    "RollRad",
    "GeatR",
    "GeatE",
    "MSpdMax",
    "MDrv_1X_rpm",
    "MDrv_1Y_Trq",
    "MGen_1X_rpm",
    "MGen_1Y_Trq",
    "OCV_1X_Pot",
    "OCV_1Y_V",
    "CellRes",
    "CellCap",
    "BatNum_S",
    "BatNum_P",
    "SOCIni",
    "SOCMin",
    "g",
    "ChgPwrMax",
    "SOCMaxChg",
    "ChgTaper",
    "DischgPwrMax",
    "BrkTau",
    "MotEffModel",
    "MotEff",
    "MotEffMap_1X_rpm",
    "MotEffMap_1Y_Trq",
    "MotEffMap_2Z_Eff",
    "SubStep",
];

/// What is wrong with one parameter.
#[derive(Debug, Clone, PartialEq)]
pub enum Problem {
    /// The value lies outside its allowed range.
    OutOfRange {
        /// The value found.
        value: f64,
        /// The allowed range, in interval notation with the unit.
        allowed: &'static str,
    },
    /// A lookup axis does not strictly increase.
    NotIncreasing {
        /// Index of the first offending point.
        index: usize,
    },
    /// Two tables that belong together differ in length.
    LengthMismatch {
        /// The key the length is compared with.
        other: &'static str,
        /// Length of this key's table.
        len: usize,
        /// Length of the other table.
        other_len: usize,
    },
    /// A table has too few points.
    TooShort {
        /// Points given.
        len: usize,
        /// Points needed.
        min: usize,
    },
    /// A NaN or infinite entry.
    NotFinite {
        /// Index of the entry (0 for scalars).
        index: usize,
    },
    /// The value contradicts another parameter.
    Inconsistent(String),
    /// A key the chosen model needs is missing.
    Missing(String),
}

/// One parameter and what is wrong with it.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldProblem {
    /// The TOML key.
    pub field: &'static str,
    /// What is wrong.
    pub problem: Problem,
}

impl fmt::Display for FieldProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let k = self.field;
        match &self.problem {
            Problem::OutOfRange { value, allowed } => write!(f, "{k} = {value}: must be in {allowed}"),
            Problem::NotIncreasing { index } => {
                write!(
                    f,
                    "{k}: the axis must strictly increase, but entry {index} does not exceed entry {}",
                    index.saturating_sub(1)
                )
            }
            Problem::LengthMismatch { other, len, other_len } => {
                write!(f, "{k} has {len} entries but {other} has {other_len}: they must be the same length")
            }
            Problem::TooShort { len, min } => write!(f, "{k} has {len} entries, needs at least {min}"),
            Problem::NotFinite { index } => write!(f, "{k}: entry {index} is not a finite number"),
            Problem::Inconsistent(why) => write!(f, "{k}: {why}"),
            Problem::Missing(why) => write!(f, "{k} is missing: {why}"),
        }
    }
}

/// Why a parameter file could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// Not valid TOML.
    #[error("plant parameters: not valid TOML: {0}")]
    Syntax(String),
    /// A key no parameter has.
    #[error("plant parameters: unknown key `{key}`{hint}")]
    UnknownKey {
        /// The key.
        key: String,
        /// A suggestion (", did you mean `X`?") or an explanation.
        hint: String,
    },
    /// A key with a value of the wrong type, or a required key missing.
    #[error("plant parameters: {0}")]
    Type(String),
    /// Values outside their ranges or inconsistent with each other.
    #[error("plant parameters: {} problem(s): {}", .0.len(), join(.0))]
    Invalid(Vec<FieldProblem>),
    /// SecOC could not be set up (a key missing, a DBC without authenticator signals).
    #[error("SecOC set-up: {0}")]
    Secoc(#[from] evsil_dbc::secoc::SecocError),
}

fn join(problems: &[FieldProblem]) -> String {
    problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")
}

impl ParamError {
    /// The problems of an [`ParamError::Invalid`], empty otherwise.
    pub fn problems(&self) -> &[FieldProblem] {
        match self {
            Self::Invalid(p) => p,
            _ => &[],
        }
    }

    /// True when some problem concerns `field`.
    pub fn concerns(&self, field: &str) -> bool {
        match self {
            Self::Invalid(p) => p.iter().any(|p| p.field == field),
            Self::UnknownKey { key, .. } => key == field,
            _ => false,
        }
    }
}

/// Number of single-character edits from `a` to `b` (for key suggestions).
fn edit_distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.to_lowercase().chars().collect();
    let b: Vec<char> = b.to_lowercase().chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.iter().enumerate() {
        let mut cur = vec![i + 1];
        for (j, cb) in b.iter().enumerate() {
            let sub = prev.get(j).copied().unwrap_or(0) + usize::from(ca != cb);
            let del = prev.get(j + 1).copied().unwrap_or(0) + 1;
            let ins = cur.get(j).copied().unwrap_or(0) + 1;
            cur.push(sub.min(del).min(ins));
        }
        prev = cur;
    }
    prev.last().copied().unwrap_or(0)
}

fn unknown_key(key: &str) -> ParamError {
    let hint = if key == "Grad" {
        ": the road grade is not a plant parameter, set `grade_pct` (percent, tan(alpha) * 100) in the \
         scenario's [road] section"
            .to_string()
    } else {
        let best = KEYS.iter().map(|k| (edit_distance(key, k), *k)).min();
        match best {
            Some((d, k)) if d <= 2 => format!(", did you mean `{k}`?"),
            _ => format!("; known keys: {}", KEYS.join(", ")),
        }
    };
    ParamError::UnknownKey { key: key.to_string(), hint }
}

fn check_keys(table: &toml::Table) -> Result<(), ParamError> {
    match table.keys().find(|k| !KEYS.contains(&k.as_str())) {
        Some(k) => Err(unknown_key(k)),
        None => Ok(()),
    }
}

impl PlantParams {
    /// The default parameters (`plant/params/default.toml`).
    pub fn seed_default() -> Self {
        match Self::from_toml_str(DEFAULT_PARAMS_TOML, &toml::Table::new()) {
            Ok(p) => p,
            // The embedded file is checked by the test suite; this branch is unreachable in a
            // tested build, and a plant without parameters cannot run at all.
            Err(e) => unreachable!("the embedded default parameter file is invalid: {e}"),
        }
    }

    /// Parses a parameter file and applies `overrides` (single keys replacing
    /// the file's), then validates everything.
    pub fn from_toml_str(base: &str, overrides: &toml::Table) -> Result<Self, ParamError> {
        let mut table: toml::Table =
            base.parse().map_err(|e: toml::de::Error| ParamError::Syntax(e.to_string()))?;
        check_keys(&table)?;
        check_keys(overrides)?;
        for (k, v) in overrides {
            table.insert(k.clone(), v.clone());
        }
        Self::from_table(table)
    }

    /// The default parameters with `overrides` applied.
    pub fn seed_default_with(overrides: &toml::Table) -> Result<Self, ParamError> {
        Self::from_toml_str(DEFAULT_PARAMS_TOML, overrides)
    }

    /// Parameters from an already parsed table.
    pub fn from_table(table: toml::Table) -> Result<Self, ParamError> {
        check_keys(&table)?;
        let p: Self = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| ParamError::Type(e.to_string().trim().replace('\n', " ")))?;
        p.validate()?;
        Ok(p)
    }

    /// Every range and consistency check; all problems at once.
    pub fn validate(&self) -> Result<(), ParamError> {
        let mut v = Validator::default();
        v.range("CVW", self.mass_kg, 0.0, 1e6, false, "(0, 1e6] kg");
        v.range("f", self.rolling_coeff, 0.0, 1.0, true, "[0, 1]");
        v.range("Cd", self.drag_coeff, 0.0, 5.0, true, "[0, 5]");
        v.range("WindAS", self.frontal_area_m2, 0.0, 100.0, true, "[0, 100] m^2");
        v.range("MTC", self.mass_factor, 1.0, 5.0, true, "[1, 5] (effective mass delta*m, ERRATA 1)");
        v.range("RollRad", self.wheel_radius_m, 0.0, 5.0, false, "(0, 5] m");
        v.range("GeatR", self.gear_ratio, 0.0, 100.0, false, "(0, 100]");
        v.efficiency("GeatE", self.gear_efficiency);
        v.range("MSpdMax", self.motor_speed_max_rpm, 0.0, 1e5, false, "(0, 100000] rpm");
        v.table("MDrv_1X_rpm", &self.drive_speed_rpm, "MDrv_1Y_Trq", &self.drive_torque_nm, 2);
        v.table("MGen_1X_rpm", &self.gen_speed_rpm, "MGen_1Y_Trq", &self.gen_torque_nm, 2);
        v.axis_from_zero("MDrv_1X_rpm", &self.drive_speed_rpm);
        v.axis_from_zero("MGen_1X_rpm", &self.gen_speed_rpm);
        v.each("MDrv_1Y_Trq", &self.drive_torque_nm, 0.0, 1e4, "[0, 10000] Nm (drive torque is positive)");
        v.each(
            "MGen_1Y_Trq",
            &self.gen_torque_nm,
            -1e4,
            0.0,
            "[-10000, 0] Nm (generating torque is negative, ERRATA 6)",
        );
        v.table("OCV_1X_Pot", &self.ocv_soc_pct, "OCV_1Y_V", &self.ocv_v, 2);
        v.each("OCV_1X_Pot", &self.ocv_soc_pct, 0.0, 100.0, "[0, 100] %");
        v.each_open("OCV_1Y_V", &self.ocv_v, 0.0, 10.0, "(0, 10] V");
        // A cell's open-circuit voltage rises with its charge: a falling table is
        // a typo (or the axis reversed), and would make charging lower the voltage.
        if let Some(i) = self.ocv_v.windows(2).position(|w| w[1] < w[0]) {
            v.push(
                "OCV_1Y_V",
                Problem::Inconsistent(format!(
                    "falls from {} V to {} V at point {}: a cell's open-circuit voltage rises with \
                     its SOC (OCV_1X_Pot ascending, OCV_1Y_V non-decreasing)",
                    self.ocv_v[i],
                    self.ocv_v[i + 1],
                    i + 1
                )),
            );
        }
        v.range("CellRes", self.cell_res_ohm, 0.0, 10.0, false, "(0, 10] ohm");
        v.range("CellCap", self.cell_cap_ah, 0.0, 1e4, false, "(0, 10000] Ah");
        v.count("BatNum_S", self.cells_series, 1, 10_000);
        v.count("BatNum_P", self.cells_parallel, 1, 10_000);
        v.range("SOCIni", self.soc_initial_pct, 0.0, 100.0, true, "[0, 100] %");
        v.range("SOCMin", self.soc_min_pct, 0.0, 100.0, true, "[0, 100] %");
        if self.soc_min_pct >= self.soc_initial_pct {
            v.push(
                "SOCMin",
                Problem::Inconsistent(format!(
                    "SOCMin ({}) must be below SOCIni ({}): the run would end before it starts",
                    self.soc_min_pct, self.soc_initial_pct
                )),
            );
        }
        v.range("g", self.gravity, 0.0, 30.0, false, "(0, 30] m/s^2");
        v.range("ChgPwrMax", self.charge_power_max_kw, 0.0, 1e4, true, "[0, 10000] kW");
        v.range("SOCMaxChg", self.soc_max_charge_pct, 0.0, 100.0, true, "[0, 100] %");
        v.range("ChgTaper", self.charge_taper_pct, 0.0, 100.0, true, "[0, 100] %-points");
        if let Some(p) = self.discharge_power_max_kw {
            v.range("DischgPwrMax", p, 0.0, 1e5, false, "(0, 100000] kW (leave it out for no cap)");
        }
        if self.soc_max_charge_pct <= self.soc_min_pct {
            v.push(
                "SOCMaxChg",
                Problem::Inconsistent(format!(
                    "SOCMaxChg ({}) must be above SOCMin ({}): the pack would accept no charge (no \
                     regeneration) anywhere it is allowed to run (a fraction given for a percentage?)",
                    self.soc_max_charge_pct, self.soc_min_pct
                )),
            );
        }
        v.range("BrkTau", self.brake_tau_s, 0.0, 10.0, true, "[0, 10] s");
        v.range("SubStep", self.sub_step_s, 0.0, 0.1, false, "(0, 0.1] s");
        self.validate_efficiency(&mut v);
        self.validate_network_fit(&mut v);
        v.finish()
    }

    /// The values the plant's nodes publish must fit the DBC signals that
    /// carry them: beyond a signal's range the VCU would read a clipped value,
    /// below its resolution a zero (a 0.5 kW discharge limit reads as 0 kW,
    /// and the VCU never drives), with nothing in the run to say so. The
    /// limits come from `dbc/evsil.dbc`, so widening a signal there widens
    /// what is accepted here.
    fn validate_network_fit(&self, v: &mut Validator) {
        use evsil_dbc::msg::defs::{BMS_STATE, ESC_STATE, MCU_STATE, VCU_MOTOR_CMD};
        let most = |xs: &[f64]| xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let least = |xs: &[f64]| xs.iter().copied().fold(f64::INFINITY, f64::min);
        // km/h at MSpdMax: rpm / gear ratio -> wheel rad/s -> m/s -> km/h.
        let top_kmh = self.motor_speed_max_rpm / self.gear_ratio * std::f64::consts::TAU / 60.0
            * self.wheel_radius_m
            * 3.6;
        let pack_v = f64::from(self.cells_series) * most(&self.ocv_v);
        let (drive, regen) = (most(&self.drive_torque_nm), -least(&self.gen_torque_nm));
        let cmd = |n| VCU_MOTOR_CMD.signal(n);
        let mcu = |n| MCU_STATE.signal(n);
        let bms = |n| BMS_STATE.signal(n);
        // Key, value, what it is, the signals that carry it (the first too small one is named).
        type Carried<'a> = (&'static str, Option<f64>, &'a str, [Option<&'static SignalDef>; 2]);
        let carried: [Carried; 7] = [
            (
                "MDrv_1Y_Trq",
                Some(drive),
                "the peak drive torque",
                [cmd("MotorTorqueReq"), mcu("MotorTorqueMaxDrive")],
            ),
            (
                "MGen_1Y_Trq",
                Some(regen),
                "the peak generating torque (magnitude)",
                [cmd("MotorTorqueReq"), mcu("MotorTorqueMaxRegen")],
            ),
            ("MSpdMax", Some(self.motor_speed_max_rpm), "the motor's top speed", [mcu("MotorSpeed"), None]),
            (
                "MSpdMax",
                Some((top_kmh * 10.0).round() / 10.0),
                "the vehicle speed at MSpdMax",
                [ESC_STATE.signal("VehicleSpeed"), None],
            ),
            ("BatNum_S", Some(pack_v), "the full pack's open-circuit voltage", [bms("PackVoltage"), None]),
            (
                "ChgPwrMax",
                Some(self.charge_power_max_kw),
                "the charge limit",
                [bms("ChargePowerLimit"), None],
            ),
            (
                "DischgPwrMax",
                self.discharge_power_max_kw,
                "the discharge limit",
                [bms("DischargePowerLimit"), None],
            ),
        ];
        for (key, value, what, sigs) in carried {
            let Some(value) = value else { continue };
            let too_small =
                sigs.into_iter().flatten().map(|s| (s, s.phys_range().1)).find(|(_, m)| value > *m);
            if let Some((sig, max)) = too_small {
                v.push(
                    key,
                    Problem::Inconsistent(format!(
                        "{what} {value} {unit} does not fit the CAN signal {name}, which carries at most \
                         {max} {unit} (the VCU would read {max}); give at most {max}, or widen the signal \
                         in dbc/evsil.dbc",
                        unit = sig.unit,
                        name = sig.name
                    )),
                );
            }
        }
        // Below one step of the signal: published as 0 (the BMS and MCU round
        // their limits down, docs/plant.md), which the VCU reads as "not allowed".
        let floored: [(&'static str, Option<f64>, &str, Option<&'static SignalDef>); 3] = [
            (
                "DischgPwrMax",
                self.discharge_power_max_kw,
                "the VCU would never drive",
                bms("DischargePowerLimit"),
            ),
            (
                "ChgPwrMax",
                Some(self.charge_power_max_kw),
                "no regeneration (give 0 to mean that)",
                bms("ChargePowerLimit"),
            ),
            ("MDrv_1Y_Trq", Some(drive), "the VCU would never drive", mcu("MotorTorqueMaxDrive")),
        ];
        for (key, value, means, sig) in floored {
            let (Some(value), Some(sig)) = (value, sig) else { continue };
            if value > 0.0 && value < sig.factor {
                v.push(
                    key,
                    Problem::Inconsistent(format!(
                        "{value} {unit} is below one step of the CAN signal {name} ({step} {unit}) and is \
                         published as 0: {means}; give at least {step} {unit} (a value in the wrong unit?)",
                        unit = sig.unit,
                        name = sig.name,
                        step = sig.factor
                    )),
                );
            }
        }
    }

    fn validate_efficiency(&self, v: &mut Validator) {
        let unused = |key: &'static str, v: &mut Validator| {
            v.push(
                key,
                Problem::Inconsistent(format!(
                    "is set but MotEffModel = \"{}\" ignores it; set MotEffModel or remove the key",
                    match self.efficiency_model {
                        EfficiencyModel::Lossless => "lossless",
                        EfficiencyModel::Constant => "constant",
                        EfficiencyModel::Map => "map",
                    }
                )),
            )
        };
        let map_keys = [
            ("MotEffMap_1X_rpm", self.eff_map_speed_rpm.is_some()),
            ("MotEffMap_1Y_Trq", self.eff_map_torque_nm.is_some()),
            ("MotEffMap_2Z_Eff", self.eff_map.is_some()),
        ];
        match self.efficiency_model {
            EfficiencyModel::Lossless => {
                if self.motor_efficiency.is_some() {
                    unused("MotEff", v);
                }
                for (k, set) in map_keys {
                    if set {
                        unused(k, v);
                    }
                }
            }
            EfficiencyModel::Constant => {
                match self.motor_efficiency {
                    Some(e) => v.efficiency("MotEff", e),
                    None => v.push("MotEff", Problem::Missing("MotEffModel = \"constant\" needs it".into())),
                }
                for (k, set) in map_keys {
                    if set {
                        unused(k, v);
                    }
                }
            }
            EfficiencyModel::Map => {
                if self.motor_efficiency.is_some() {
                    unused("MotEff", v);
                }
                let need = |k: &'static str, v: &mut Validator| {
                    v.push(k, Problem::Missing("MotEffModel = \"map\" needs it".into()))
                };
                match (&self.eff_map_speed_rpm, &self.eff_map_torque_nm, &self.eff_map) {
                    (Some(xs), Some(ys), Some(rows)) => {
                        v.axis("MotEffMap_1X_rpm", xs, 1);
                        v.axis("MotEffMap_1Y_Trq", ys, 1);
                        v.axis_from_zero("MotEffMap_1X_rpm", xs);
                        v.axis_from_zero("MotEffMap_1Y_Trq", ys);
                        if rows.len() != xs.len() {
                            v.push(
                                "MotEffMap_2Z_Eff",
                                Problem::LengthMismatch {
                                    other: "MotEffMap_1X_rpm",
                                    len: rows.len(),
                                    other_len: xs.len(),
                                },
                            );
                        }
                        for row in rows {
                            if row.len() != ys.len() {
                                v.push(
                                    "MotEffMap_2Z_Eff",
                                    Problem::LengthMismatch {
                                        other: "MotEffMap_1Y_Trq",
                                        len: row.len(),
                                        other_len: ys.len(),
                                    },
                                );
                                break;
                            }
                        }
                        for &e in rows.iter().flatten() {
                            if !(e > 0.0 && e <= 1.0) {
                                v.push(
                                    "MotEffMap_2Z_Eff",
                                    Problem::OutOfRange { value: e, allowed: "(0, 1]" },
                                );
                                break;
                            }
                        }
                    }
                    (xs, ys, rows) => {
                        if xs.is_none() {
                            need("MotEffMap_1X_rpm", v);
                        }
                        if ys.is_none() {
                            need("MotEffMap_1Y_Trq", v);
                        }
                        if rows.is_none() {
                            need("MotEffMap_2Z_Eff", v);
                        }
                    }
                }
            }
        }
    }

    /// Cells in the pack, `N_s * N_p`.
    pub fn pack_cells(&self) -> f64 {
        f64::from(self.cells_series) * f64::from(self.cells_parallel)
    }
}

/// Collects problems.
#[derive(Default)]
struct Validator {
    problems: Vec<FieldProblem>,
}

impl Validator {
    fn push(&mut self, field: &'static str, problem: Problem) {
        self.problems.push(FieldProblem { field, problem });
    }

    /// `lo < x <= hi` (or `lo <= x` when `closed_low`).
    fn range(
        &mut self,
        field: &'static str,
        x: f64,
        lo: f64,
        hi: f64,
        closed_low: bool,
        allowed: &'static str,
    ) {
        let low_ok = if closed_low { x >= lo } else { x > lo };
        if !x.is_finite() || !low_ok || x > hi {
            self.push(field, Problem::OutOfRange { value: x, allowed });
        }
    }

    fn efficiency(&mut self, field: &'static str, x: f64) {
        self.range(field, x, 0.0, 1.0, false, "(0, 1]");
    }

    fn count(&mut self, field: &'static str, n: u32, lo: u32, hi: u32) {
        if n < lo || n > hi {
            self.push(field, Problem::OutOfRange { value: f64::from(n), allowed: "[1, 10000] cells" });
        }
    }

    fn each(&mut self, field: &'static str, xs: &[f64], lo: f64, hi: f64, allowed: &'static str) {
        if let Some(&x) = xs.iter().find(|x| x.is_finite() && (**x < lo || **x > hi)) {
            self.push(field, Problem::OutOfRange { value: x, allowed });
        }
    }

    fn each_open(&mut self, field: &'static str, xs: &[f64], lo: f64, hi: f64, allowed: &'static str) {
        if let Some(&x) = xs.iter().find(|x| x.is_finite() && (**x <= lo || **x > hi)) {
            self.push(field, Problem::OutOfRange { value: x, allowed });
        }
    }

    fn table_error(&mut self, field: &'static str, e: TableError) {
        let problem = match e {
            TableError::TooShort { len, min } => Problem::TooShort { len, min },
            TableError::NotIncreasing { index, .. } => Problem::NotIncreasing { index },
            TableError::NotFinite { index } => Problem::NotFinite { index },
            TableError::LengthMismatch { axis, values } => {
                Problem::LengthMismatch { other: "its axis", len: values, other_len: axis }
            }
        };
        self.push(field, problem);
    }

    fn axis(&mut self, field: &'static str, xs: &[f64], min: usize) {
        if let Err(e) = check_axis(xs, min) {
            self.table_error(field, e);
        }
    }

    fn axis_from_zero(&mut self, field: &'static str, xs: &[f64]) {
        if let Some(&x0) = xs.first() {
            if x0.is_finite() && x0 < 0.0 {
                self.push(
                    field,
                    Problem::OutOfRange {
                        value: x0,
                        allowed: "[0, inf): the table is looked up with the magnitude of the speed",
                    },
                );
            }
        }
    }

    fn table(&mut self, xk: &'static str, xs: &[f64], yk: &'static str, ys: &[f64], min: usize) {
        self.axis(xk, xs, min);
        if xs.len() != ys.len() {
            self.push(yk, Problem::LengthMismatch { other: xk, len: ys.len(), other_len: xs.len() });
        }
        if let Err(e) = check_finite(ys) {
            self.table_error(yk, e);
        }
    }

    fn finish(self) -> Result<(), ParamError> {
        if self.problems.is_empty() {
            Ok(())
        } else {
            Err(ParamError::Invalid(self.problems))
        }
    }
}
