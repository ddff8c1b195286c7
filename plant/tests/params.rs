//! Parameter files: the default loads, overrides apply, and each class of bad
//! file gives its own error naming the key.

use evsil_plant::params::{DEFAULT_PARAMS_TOML, KEYS};
use evsil_plant::{EfficiencyModel, ParamError, PlantParams, PlantSection, Problem};

fn table(s: &str) -> toml::Table {
    s.parse().unwrap_or_default()
}

fn with(overrides: &str) -> Result<PlantParams, ParamError> {
    PlantParams::seed_default_with(&table(overrides))
}

fn problem_of(err: &ParamError, field: &str) -> Option<Problem> {
    err.problems().iter().find(|p| p.field == field).map(|p| p.problem.clone())
}

#[test]
fn default_file_is_the_seed_table() {
    let p = PlantParams::seed_default();
    assert_eq!((p.mass_kg, p.rolling_coeff, p.drag_coeff, p.frontal_area_m2), (1800.0, 0.015, 0.34, 2.233));
    assert_eq!((p.mass_factor, p.wheel_radius_m, p.gear_ratio, p.gear_efficiency), (1.2, 0.34, 11.886, 0.97));
    assert_eq!(p.motor_speed_max_rpm, 20000.0);
    assert_eq!((p.ocv_soc_pct.clone(), p.ocv_v.clone()), (vec![0.0, 100.0], vec![2.5, 3.2]));
    assert_eq!((p.cell_cap_ah, p.cells_series, p.cells_parallel), (70.8, 250, 1));
    assert_eq!((p.soc_initial_pct, p.soc_min_pct), (100.0, 15.0));
    // The documented decision: the seed's 0.025 ohm is the pack's resistance.
    assert_eq!(p.cell_res_ohm, 0.025 / 250.0);
    assert_eq!(p.efficiency_model, EfficiencyModel::Lossless);
    assert_eq!(p.gen_torque_nm, p.drive_torque_nm.iter().map(|t| -t).collect::<Vec<_>>());
    // Every key of the file is a known key and the list documents them all.
    let t: toml::Table = DEFAULT_PARAMS_TOML.parse().unwrap_or_default();
    assert!(t.keys().all(|k| KEYS.contains(&k.as_str())));
}

#[test]
fn overrides_replace_single_keys() -> Result<(), ParamError> {
    let p = with("SOCIni = 80\nCVW = 2000.0")?;
    assert_eq!((p.soc_initial_pct, p.mass_kg), (80.0, 2000.0));
    let p = with("MotEffModel = \"constant\"\nMotEff = 0.93\nDischgPwrMax = 150.0")?;
    assert_eq!((p.motor_efficiency, p.discharge_power_max_kw), (Some(0.93), Some(150.0)));
    Ok(())
}

#[test]
fn unknown_keys_are_named_with_a_suggestion() {
    let Err(e) = with("SOCini = 80") else { panic!("accepted an unknown key") };
    assert!(
        matches!(&e, ParamError::UnknownKey { key, hint } if key == "SOCini" && hint.contains("SOCIni")),
        "{e}"
    );
    let Err(e) =
        PlantParams::from_toml_str(&format!("{DEFAULT_PARAMS_TOML}\nBatteryColour = 3"), &toml::Table::new())
    else {
        panic!("accepted an unknown key in the file")
    };
    assert!(e.concerns("BatteryColour"), "{e}");
    let Err(e) = with("Grad = 0.1") else { panic!("accepted Grad") };
    assert!(e.to_string().contains("[road]"), "{e}");
}

#[test]
fn syntax_errors_are_reported() {
    let r = PlantParams::from_toml_str("CVW = = 3", &toml::Table::new());
    assert!(matches!(r, Err(ParamError::Syntax(_))), "{r:?}");
}

#[test]
fn wrong_types_and_missing_keys_are_reported() {
    let Err(e) = with("CVW = \"heavy\"") else { panic!("accepted a string mass") };
    println!("{e}");
    assert!(matches!(&e, ParamError::Type(m) if m.contains("CVW")), "{e}");
    let base = DEFAULT_PARAMS_TOML.replace("CellCap = 70.8", "");
    let Err(e) = PlantParams::from_toml_str(&base, &toml::Table::new()) else {
        panic!("accepted a missing key")
    };
    assert!(matches!(&e, ParamError::Type(m) if m.contains("CellCap")), "{e}");
    let Err(e) = with("BatNum_S = -3") else { panic!("accepted negative cells") };
    assert!(e.to_string().contains("BatNum_S"), "{e}");
}

#[test]
fn negative_mass_is_out_of_range() {
    let Err(e) = with("CVW = -1800.0") else { panic!("accepted a negative mass") };
    assert!(
        matches!(problem_of(&e, "CVW"), Some(Problem::OutOfRange { value, .. }) if value == -1800.0),
        "{e}"
    );
    assert!(e.to_string().contains("CVW = -1800: must be in (0, 1e6] kg"), "{e}");
}

#[test]
fn non_monotonic_axes_are_rejected() {
    let Err(e) = with("OCV_1X_Pot = [0.0, 60.0, 50.0, 100.0]\nOCV_1Y_V = [2.5, 3.0, 3.1, 3.2]") else {
        panic!("accepted a non-monotonic axis")
    };
    assert_eq!(problem_of(&e, "OCV_1X_Pot"), Some(Problem::NotIncreasing { index: 2 }), "{e}");
}

#[test]
fn tables_of_different_length_are_rejected() {
    let Err(e) = with("MDrv_1X_rpm = [0.0, 5000.0, 20000.0]\nMDrv_1Y_Trq = [295.0, 295.0]") else {
        panic!("accepted tables of different length")
    };
    assert_eq!(
        problem_of(&e, "MDrv_1Y_Trq"),
        Some(Problem::LengthMismatch { other: "MDrv_1X_rpm", len: 2, other_len: 3 }),
        "{e}"
    );
}

#[test]
fn positive_generating_torque_is_rejected() {
    let Err(e) = with("MGen_1X_rpm = [0.0, 20000.0]\nMGen_1Y_Trq = [295.0, 100.0]") else {
        panic!("accepted a positive generating torque")
    };
    assert!(matches!(problem_of(&e, "MGen_1Y_Trq"), Some(Problem::OutOfRange { .. })), "{e}");
}

#[test]
fn soc_min_at_or_above_soc_ini_is_inconsistent() {
    let Err(e) = with("SOCIni = 15.0") else { panic!("accepted SOCMin >= SOCIni") };
    assert!(matches!(problem_of(&e, "SOCMin"), Some(Problem::Inconsistent(_))), "{e}");
}

#[test]
fn soc_max_charge_at_or_below_soc_min_is_inconsistent() {
    // A fraction given for a percentage: no regeneration in the whole run.
    let Err(e) = with("SOCMaxChg = 0.95") else { panic!("accepted SOCMaxChg below SOCMin") };
    assert!(matches!(problem_of(&e, "SOCMaxChg"), Some(Problem::Inconsistent(_))), "{e}");
    assert!(e.to_string().contains("a fraction given for a percentage?"), "{e}");
    // Starting above it is physical (a full pack takes no charge until it has given some).
    assert!(with("SOCIni = 100.0\nSOCMaxChg = 90.0").is_ok());
}

#[test]
fn values_the_can_signals_cannot_carry_are_refused_naming_the_signal() {
    // Below one step: published as 0, and the VCU would never drive.
    let Err(e) = with("DischgPwrMax = 0.5") else { panic!("accepted a discharge limit that reads as 0 kW") };
    assert!(matches!(problem_of(&e, "DischgPwrMax"), Some(Problem::Inconsistent(_))), "{e}");
    let text = e.to_string();
    assert!(text.contains("DischargePowerLimit") && text.contains("the VCU would never drive"), "{text}");
    assert!(text.contains("give at least 1 kW"), "{text}");
    let Err(e) = with("ChgPwrMax = 0.4") else { panic!("accepted a charge limit that reads as 0 kW") };
    assert!(e.to_string().contains("give 0 to mean that"), "{e}");
    // No regeneration on purpose, and the smallest step, are fine.
    assert!(with("ChgPwrMax = 0.0\nDischgPwrMax = 1.0").is_ok());
    // Beyond the range: the VCU would read a clipped value.
    let cases = [
        ("DischgPwrMax = 300.0", "DischgPwrMax", "DischargePowerLimit, which carries at most 255 kW"),
        ("ChgPwrMax = 400.0", "ChgPwrMax", "ChargePowerLimit, which carries at most 255 kW"),
        (
            "MDrv_1X_rpm = [0.0, 20000.0]\nMDrv_1Y_Trq = [600.0, 100.0]",
            "MDrv_1Y_Trq",
            "MotorTorqueReq, which carries at most 500 Nm",
        ),
        (
            "MGen_1X_rpm = [0.0, 20000.0]\nMGen_1Y_Trq = [-520.0, -100.0]",
            "MGen_1Y_Trq",
            "MotorTorqueReq, which carries at most 500 Nm",
        ),
        ("MSpdMax = 30000.0\nGeatR = 20.0", "MSpdMax", "MotorSpeed, which carries at most 24764 rpm"),
        ("GeatR = 6.0", "MSpdMax", "VehicleSpeed, which carries at most 300 km/h"),
        ("BatNum_S = 400", "BatNum_S", "PackVoltage, which carries at most 1023.75 V"),
    ];
    for (text, key, said) in cases {
        let Err(e) = with(text) else { panic!("accepted {text}") };
        assert!(matches!(problem_of(&e, key), Some(Problem::Inconsistent(_))), "{text}: {e}");
        assert!(e.to_string().contains(said), "{text}: {e}");
        assert!(e.to_string().contains("widen the signal in dbc/evsil.dbc"), "{text}: {e}");
        assert_eq!(e.problems().len(), 1, "one problem, named once: {e}");
    }
}

#[test]
fn a_falling_open_circuit_voltage_is_inconsistent() {
    let Err(e) = with("OCV_1X_Pot = [0.0, 50.0, 100.0]\nOCV_1Y_V = [3.2, 3.6, 2.5]") else {
        panic!("accepted an OCV that falls with SOC")
    };
    assert!(matches!(problem_of(&e, "OCV_1Y_V"), Some(Problem::Inconsistent(_))), "{e}");
    assert!(e.to_string().contains("falls from 3.6 V to 2.5 V"), "{e}");
    // Flat stretches are fine (a table read off a plateau).
    assert!(with("OCV_1X_Pot = [0.0, 50.0, 100.0]\nOCV_1Y_V = [3.2, 3.2, 3.4]").is_ok());
}

#[test]
fn efficiencies_outside_0_1_are_rejected() {
    for (key, text) in [
        ("GeatE", "GeatE = 1.2"),
        ("GeatE", "GeatE = 0.0"),
        ("MotEff", "MotEffModel = \"constant\"\nMotEff = 1.5"),
    ] {
        let Err(e) = with(text) else { panic!("accepted {text}") };
        assert!(
            matches!(problem_of(&e, key), Some(Problem::OutOfRange { allowed: "(0, 1]", .. })),
            "{text}: {e}"
        );
    }
    let Err(e) = with("MotEffModel = \"map\"\nMotEffMap_1X_rpm = [0.0, 1.0]\nMotEffMap_1Y_Trq = [0.0]\nMotEffMap_2Z_Eff = [[0.9], [1.1]]")
    else {
        panic!("accepted a map value above 1")
    };
    assert!(matches!(problem_of(&e, "MotEffMap_2Z_Eff"), Some(Problem::OutOfRange { .. })), "{e}");
}

#[test]
fn efficiency_keys_must_match_the_model() {
    let Err(e) = with("MotEff = 0.9") else { panic!("accepted MotEff with the lossless model") };
    assert!(matches!(problem_of(&e, "MotEff"), Some(Problem::Inconsistent(_))), "{e}");
    let Err(e) = with("MotEffModel = \"constant\"") else {
        panic!("accepted a constant model without MotEff")
    };
    assert!(matches!(problem_of(&e, "MotEff"), Some(Problem::Missing(_))), "{e}");
    let Err(e) = with("MotEffModel = \"map\"") else { panic!("accepted a map model without a map") };
    assert!(e.concerns("MotEffMap_2Z_Eff"), "{e}");
    let Err(e) = with("MotEffModel = \"magic\"") else { panic!("accepted an unknown model") };
    assert!(matches!(&e, ParamError::Type(m) if m.contains("MotEffModel")), "{e}");
}

#[test]
fn every_problem_is_reported_at_once() {
    let Err(e) = with("CVW = -1.0\nCd = -0.3\nGeatE = 2.0\nSubStep = 0.0\nf = nan") else {
        panic!("accepted")
    };
    println!("{e}");
    for k in ["CVW", "Cd", "GeatE", "SubStep", "f"] {
        assert!(e.concerns(k), "{k} not reported: {e}");
    }
}

#[test]
fn plant_section_takes_a_base_file_and_overrides() -> Result<(), Box<dyn std::error::Error>> {
    let scenario: toml::Table = "[plant]\nSOCIni = 80\n".parse()?;
    let section: PlantSection = scenario.get("plant").cloned().ok_or("no [plant]")?.try_into()?;
    let p = section.load(std::path::Path::new("."))?;
    assert_eq!(p.soc_initial_pct, 80.0);
    let dir = std::env::temp_dir().join(format!("evsil-plant-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    std::fs::write(dir.join("heavy.toml"), DEFAULT_PARAMS_TOML.replace("CVW = 1800.0", "CVW = 2500.0"))?;
    let section: PlantSection = toml::from_str("params = \"heavy.toml\"\nSOCIni = 70")?;
    let p = section.load(&dir)?;
    assert_eq!((p.mass_kg, p.soc_initial_pct), (2500.0, 70.0));
    let section: PlantSection = toml::from_str("params = \"missing.toml\"")?;
    let err = section.load(&dir).err().ok_or("loaded a missing file")?;
    assert!(err.to_string().contains("missing.toml"), "{err}");
    let section: PlantSection = toml::from_str("SOCIin = 70")?;
    let err = section.load(&dir).err().ok_or("accepted a bad override")?;
    assert!(err.to_string().contains("SOCIin"), "{err}");
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}
