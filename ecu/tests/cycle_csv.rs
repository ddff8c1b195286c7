//! CSV drive cycles, the search path and the listing.

use evsil_ecu::cycle::search::{self, CycleSource};
use evsil_ecu::cycle::{csv, CycleError, DriveCycle};
use evsil_ecu::CycleConfig;
use std::path::{Path, PathBuf};

mod common;
use common::bundled_cycles;

/// A scratch folder for this test binary and test name.
fn scratch(name: &str) -> Result<PathBuf, std::io::Error> {
    let d = std::env::temp_dir().join(format!("evsil-ecu-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

#[test]
fn bundled_cltc_p_matches_its_reference_figures() -> Result<(), CycleError> {
    // GB/T 38146.1-2019: 1800 s, 14.48 km (14.480 km by the trapezoidal integral).
    let file = csv::load(&bundled_cycles().join("cltc_p.csv"))?;
    let built_in = search::load_named("cltc", &[])?;
    for c in [&file, &built_in] {
        assert!((c.distance_m() - 14480.0).abs() <= 1.0, "{}", c.distance_m());
        assert_eq!(c.duration_s(), 1800.0);
        assert_eq!(c.samples().len(), 1801);
        assert!((c.max_speed_kmh() - 114.0).abs() < 1e-9);
    }
    assert_eq!(built_in.name(), "cltc");
    assert_eq!(built_in.samples(), file.samples(), "the binary embeds ecu/cycles/cltc_p.csv");
    Ok(())
}

#[test]
fn bundled_wltc_3b_matches_its_reference_figures() -> Result<(), CycleError> {
    // UN GTR 15: 1800 s, 23.27 km (23.266 km by the trapezoidal integral).
    let file = csv::load(&bundled_cycles().join("wltc_class3b.csv"))?;
    let built_in = search::load_named("wltc", &[])?;
    for c in [&file, &built_in] {
        assert!((c.distance_m() - 23266.0).abs() <= 1.0, "{}", c.distance_m());
        assert_eq!(c.duration_s(), 1800.0);
        assert_eq!(c.samples().len(), 1801);
        assert!((c.max_speed_kmh() - 131.3).abs() < 1e-9);
    }
    assert_eq!(built_in.name(), "wltc");
    assert_eq!(built_in.samples(), file.samples(), "the binary embeds ecu/cycles/wltc_class3b.csv");
    Ok(())
}

#[test]
fn standard_cycles_are_built_in_without_any_folder() -> Result<(), Box<dyn std::error::Error>> {
    // No folder at all (a fresh clone, an installed binary, any working directory).
    for name in ["nedc", "cltc", "wltc", " CLTC "] {
        let key = name.trim().to_ascii_lowercase();
        assert!(matches!(search::resolve(name, &[])?, CycleSource::BuiltIn(b) if b == key));
    }
    let listing = search::list(&[]);
    let names: Vec<&str> = listing.cycles.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["nedc", "ece15", "eudc", "cltc", "wltc"]);
    assert!(listing.cycles.iter().all(|c| c.source.is_none()), "{listing:?}");
    assert!(listing.errors.is_empty(), "{:?}", listing.errors);
    // A `cltc.csv` on the path does not replace the standard table.
    let d = scratch("builtin-first")?;
    std::fs::write(d.join("cltc.csv"), "time_s,speed_kmh\n0,0\n10,36\n")?;
    let c = search::load_named("cltc", std::slice::from_ref(&d))?;
    assert_eq!(c.duration_s(), 1800.0);
    // It is named as hidden (`evsil cycles` and a run warn about it).
    assert_eq!(search::hidden_by_built_in(" CLTC ", std::slice::from_ref(&d)), Some(d.join("cltc.csv")));
    assert_eq!(search::hidden_by_built_in("wltc", std::slice::from_ref(&d)), None);
    assert_eq!(search::list(std::slice::from_ref(&d)).hidden, [d.join("cltc.csv")]);
    std::fs::remove_dir_all(&d)?;
    // In another letter case too: `name = "CLTC"` runs the built-in table, so a
    // `WLTC.csv` is hidden just the same, and not listed as a cycle of its own.
    let d = scratch("builtin-first-case")?;
    std::fs::write(d.join("WLTC.csv"), "time_s,speed_kmh\n0,0\n10,36\n")?;
    assert_eq!(search::hidden_by_built_in("wltc", std::slice::from_ref(&d)), Some(d.join("WLTC.csv")));
    let listing = search::list(std::slice::from_ref(&d));
    assert_eq!(listing.hidden, [d.join("WLTC.csv")]);
    assert!(listing.cycles.iter().all(|c| c.source.is_none()), "{listing:?}");
    std::fs::remove_dir_all(&d)?;
    Ok(())
}

#[test]
fn fastsim_layout_loads_in_mps_with_extra_columns() -> Result<(), CycleError> {
    let text = "cycSecs,cycMps,cycGrade,cycRoadType\n0,0,0,0\n1,2.5,0,0\n2,5,0.01,0\n3,0,0,0\n";
    let c = csv::parse("fastsim.csv", text)?;
    assert_eq!(c.samples().len(), 4);
    assert!((c.max_speed_kmh() - 18.0).abs() < 1e-12);
    // 0 -> 2.5 -> 5 -> 0 m/s, 1 s apart: 1.25 + 3.75 + 2.5 = 7.5 m.
    assert!((c.distance_m() - 7.5).abs() < 1e-12);
    Ok(())
}

#[test]
fn columns_in_any_order_comments_blank_lines_and_crlf() -> Result<(), CycleError> {
    let text = "\u{feff}# exported by hand\r\nspeed_kmh, time_s\r\n\r\n0,0\r\n36,10\r\n";
    let c = csv::parse("x.csv", text)?;
    assert_eq!(c.speed_at(5.0), 18.0);
    assert!((c.distance_m() - 50.0).abs() < 1e-12);
    Ok(())
}

fn err(text: &str) -> CycleError {
    match csv::parse("bad.csv", text) {
        Ok(c) => panic!("expected an error, got a cycle of {} samples", c.samples().len()),
        Err(e) => e,
    }
}

#[test]
fn non_monotonic_time_names_the_line() {
    let e = err("time_s,speed_kmh\n0,0\n1,5\n1,6\n");
    assert!(matches!(e, CycleError::NonMonotonicTime { line: 4, .. }), "{e:?}");
    assert!(e.to_string().contains("bad.csv:4"), "{e}");
    let e = err("time_s,speed_kmh\n0,0\n2,5\n1,6\n");
    assert!(matches!(e, CycleError::NonMonotonicTime { line: 4, .. }), "{e:?}");
}

#[test]
fn negative_speed_names_the_line() {
    let e = err("time_s,speed_kmh\n0,0\n1,-0.5\n");
    assert!(matches!(e, CycleError::NegativeSpeed { line: 3, .. }), "{e:?}");
    assert!(e.to_string().contains("bad.csv:3"), "{e}");
}

#[test]
fn missing_columns_name_the_header_line() {
    let e = err("# comment\ntime_s,velocity\n0,0\n");
    assert!(
        matches!(e, CycleError::MissingColumn { line: 2, missing, .. } if missing.starts_with("speed")),
        "{e:?}"
    );
    let e = err("t,speed_kmh\n0,0\n");
    assert!(
        matches!(e, CycleError::MissingColumn { line: 1, missing, .. } if missing.starts_with("time")),
        "{e:?}"
    );
    // A headerless file is a missing header, not data.
    let e = err("0,0\n1,5\n");
    assert!(matches!(e, CycleError::MissingColumn { line: 1, .. }), "{e:?}");
    // A short row.
    let e = err("time_s,speed_kmh\n0,0\n1\n");
    assert!(matches!(e, CycleError::MissingCell { line: 3, .. }), "{e:?}");
}

#[test]
fn a_row_longer_than_the_header_is_refused_as_a_likely_decimal_comma() {
    // `12,5` meant 12.5 km/h: read as two cells it would silently give 12.
    let e = err("time_s,speed_kmh\n0,0\n1,12,5\n");
    assert!(matches!(e, CycleError::ExtraCells { line: 3, got: 3, header: 2, .. }), "{e:?}");
    assert!(e.to_string().contains("decimal"), "{e}");
    // Empty cells past the header, as spreadsheets write them, are nothing.
    let c = csv::parse("t.csv", "time_s,speed_kmh\n0,0,\n1,5,,\n").expect("trailing empty cells");
    assert_eq!(c.samples().len(), 2);
}

#[test]
fn non_numeric_cells_name_the_line_and_the_cell() {
    let e = err("time_s,speed_kmh\n0,0\n1,fast\n");
    assert!(matches!(&e, CycleError::NotNumeric { line: 3, cell, .. } if cell == "fast"), "{e:?}");
    // Rust parses "NaN" and "inf" as floats; a cycle table must not.
    let e = err("time_s,speed_kmh\n0,0\n1,NaN\n");
    assert!(matches!(e, CycleError::NotNumeric { line: 3, .. }), "{e:?}");
    let e = err("time_s,speed_kmh\ninf,0\n1,0\n");
    assert!(matches!(e, CycleError::NotNumeric { line: 2, .. }), "{e:?}");
}

#[test]
fn empty_files_and_single_samples_are_refused() {
    assert!(matches!(err(""), CycleError::Empty { line: 1, .. }));
    assert!(matches!(err("\n  \n# only a comment\n"), CycleError::Empty { line: 3, .. }));
    assert!(matches!(err("time_s,speed_kmh\n"), CycleError::TooFewSamples { samples: 0, line: 1, .. }));
    assert!(matches!(err("time_s,speed_kmh\n0,0\n"), CycleError::TooFewSamples { samples: 1, line: 2, .. }));
}

/// Every kind of bad table, read from a file as a user's would be: the message
/// starts with `FILE:LINE:` and says what is wrong.
#[test]
fn every_bad_input_names_the_file_the_line_and_the_problem() -> Result<(), Box<dyn std::error::Error>> {
    let d = scratch("bad-input")?;
    let cases: &[(&str, &str, usize, &str)] = &[
        (
            "time_repeated",
            "time_s,speed_kmh\n0,0\n1,5\n1,6\n",
            4,
            "does not come after the previous sample's 1 s",
        ),
        ("time_backwards", "time_s,speed_kmh\n0,0\n2,5\n1.5,6\n", 4, "time 1.5 s does not come after"),
        ("time_negative", "time_s,speed_kmh\n-1,0\n1,5\n", 2, "time -1 s is negative"),
        ("speed_negative", "time_s,speed_kmh\n0,0\n1,5\n2,-0.5\n", 4, "speed -0.5 km/h is negative"),
        ("speed_negative_mps", "cycSecs,cycMps\n0,0\n1,-1\n", 3, "speed -3.6 km/h is negative"),
        (
            "no_speed_column",
            "# by hand\ntime_s,velocity\n0,0\n1,1\n",
            2,
            "has no speed (`speed_kmh`, `cycMps` or `speed_mps`) column",
        ),
        ("no_time_column", "t,speed_kmh\n0,0\n1,1\n", 1, "has no time (`time_s` or `cycSecs`) column"),
        ("no_header", "0,0\n1,5\n", 1, "header `0,0` has no time"),
        ("short_row", "time_s,speed_kmh\n0,0\n1\n", 3, "row has 1 cell(s), the speed_kmh column is cell 2"),
        ("empty_cell", "time_s,speed_kmh\n0,0\n1,\n", 3, "the speed_kmh cell is empty"),
        ("not_a_number", "time_s,speed_kmh\n0,0\n1,fast\n", 3, "speed_kmh `fast` is not a finite number"),
        ("decimal_comma", "time_s,speed_kmh\n0,0\n1;5,0\n", 3, "time_s `1;5` is not a finite number"),
        ("nan", "time_s,speed_kmh\n0,0\n1,NaN\n", 3, "speed_kmh `NaN` is not a finite number"),
        ("infinite_time", "time_s,speed_kmh\n0,0\ninf,0\n", 3, "time_s `inf` is not a finite number"),
        ("empty", "", 1, "the file is empty"),
        ("only_comments", "# nothing\n\n", 2, "the file is empty"),
        ("header_only", "time_s,speed_kmh\n", 1, "ends after 0 sample(s)"),
        ("one_sample", "time_s,speed_kmh\n0,0\n", 2, "ends after 1 sample(s)"),
    ];
    for (name, text, line, problem) in cases {
        let path = d.join(format!("{name}.csv"));
        std::fs::write(&path, text)?;
        let m = match csv::load(&path) {
            Ok(c) => panic!("{name}: loaded {} samples", c.samples().len()),
            Err(e) => e.to_string(),
        };
        let at = format!("{}:{line}: ", path.display());
        assert!(m.starts_with(&at), "{name}: `{m}` does not start with `{at}`");
        assert!(m.contains(problem), "{name}: `{m}` does not say `{problem}`");
        // The same message when the file is found by name on the cycle path.
        match search::load_named(name, std::slice::from_ref(&d)) {
            Ok(_) => panic!("{name}: loaded by name"),
            Err(e) => assert_eq!(e.to_string(), m, "{name}"),
        }
    }
    std::fs::remove_dir_all(&d)?;
    Ok(())
}

#[test]
fn unreadable_file_names_the_path() {
    let p = Path::new("/nonexistent/evsil/none.csv");
    match csv::load(p) {
        Err(CycleError::Io { path, .. }) => assert_eq!(path, p),
        other => panic!("{other:?}"),
    }
}

#[test]
fn names_resolve_on_the_search_path() -> Result<(), Box<dyn std::error::Error>> {
    let dirs = vec![PathBuf::from("/nonexistent/first"), bundled_cycles()];
    assert_eq!(search::resolve("nedc", &dirs)?, CycleSource::BuiltIn("nedc"));
    assert_eq!(search::resolve("cltc", &dirs)?, CycleSource::BuiltIn("cltc"));
    assert_eq!(search::resolve("wltc", &dirs)?, CycleSource::BuiltIn("wltc"));
    // Other names are files on the path, named after their stem.
    assert_eq!(search::resolve("cltc_p", &dirs)?, CycleSource::File(bundled_cycles().join("cltc_p.csv")));
    let c = search::load_named("wltc_class3b", &dirs)?;
    assert_eq!(c.name(), "wltc_class3b");
    assert!((c.distance_m() - 23266.0).abs() <= 1.0);
    // Not found: the message lists the folders.
    match search::resolve("ftp75", &dirs) {
        Err(e @ CycleError::NotFound { .. }) => {
            let m = e.to_string();
            assert!(m.contains("ftp75.csv") && m.contains("/nonexistent/first"), "{m}");
        }
        other => panic!("{other:?}"),
    }
    // Path-like names are not looked up.
    assert!(search::resolve("../cycles/cltc_p", &dirs).is_err());
    Ok(())
}

#[test]
fn earlier_folders_shadow_later_ones() -> Result<(), Box<dyn std::error::Error>> {
    let d = scratch("shadow")?;
    std::fs::write(d.join("cltc_p.csv"), "time_s,speed_kmh\n0,0\n10,36\n")?;
    std::fs::write(d.join("broken.csv"), "time_s,speed_kmh\n0,0\n0,1\n")?;
    let dirs = vec![d.clone(), bundled_cycles()];
    let c = search::load_named("cltc_p", &dirs)?;
    assert!((c.distance_m() - 50.0).abs() < 1e-12);
    let listing = search::list(&dirs);
    let names: Vec<&str> = listing.cycles.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["nedc", "ece15", "eudc", "cltc", "wltc", "cltc_p", "wltc_class3b"]);
    let cltc_p = listing.cycles.iter().find(|c| c.name == "cltc_p").ok_or("no cltc_p")?;
    assert_eq!(cltc_p.source.as_deref(), Some(d.join("cltc_p.csv").as_path()));
    assert_eq!(listing.errors.len(), 1, "{:?}", listing.errors);
    // The bundled folder's cltc_p.csv, behind the earlier folder's: hidden.
    assert_eq!(listing.hidden, [bundled_cycles().join("cltc_p.csv")]);
    std::fs::remove_dir_all(&d)?;
    Ok(())
}

#[test]
fn listing_reports_duration_distance_and_max_speed() {
    let listing = search::list(&[]);
    let find = |n: &str| listing.cycles.iter().find(|c| c.name == n).cloned();
    let (Some(nedc), Some(cltc), Some(wltc)) = (find("nedc"), find("cltc"), find("wltc")) else {
        panic!("{listing:?}");
    };
    assert_eq!((nedc.duration_s, nedc.max_speed_kmh), (1180.0, 120.0));
    assert!((cltc.distance_m - 14480.0).abs() <= 1.0 && cltc.duration_s == 1800.0);
    assert!((wltc.distance_m - 23266.0).abs() <= 1.0 && wltc.max_speed_kmh == 131.3);
    assert!(listing.errors.is_empty());
}

#[test]
fn search_path_is_env_entries_then_cycles() {
    assert_eq!(search::search_path(None), vec![PathBuf::from("cycles")]);
    assert_eq!(
        search::search_path(Some("/a::/b/c:")),
        vec![PathBuf::from("/a"), PathBuf::from("/b/c"), PathBuf::from("cycles")]
    );
}

#[test]
fn step_targets_and_repeats() -> Result<(), CycleError> {
    let s = DriveCycle::step(50.0, 10.0)?;
    assert_eq!((s.speed_at(0.0), s.speed_at(7.3), s.duration_s()), (50.0, 50.0, 10.0));
    assert!(DriveCycle::step(-1.0, 10.0).is_err());
    assert!(DriveCycle::step(50.0, 0.0).is_err());
    let n = evsil_ecu::cycle::nedc::nedc();
    let r = n.repeat(3)?;
    assert_eq!(r.duration_s(), 3540.0);
    assert!((r.distance_m() - 3.0 * n.distance_m()).abs() < 1e-6);
    // The second repetition is the first, shifted.
    for t in [0.0, 13.0, 150.0, 1116.0] {
        assert_eq!(r.speed_at(1180.0 + t), n.speed_at(t));
    }
    assert!(n.repeat(0).is_err());
    // Refused before the table is built, not an allocation failure.
    let e = n.repeat(u32::MAX).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("more than a run may take") && e.contains("repeat it at most"), "{e}");
    Ok(())
}

#[test]
fn cycle_config_picks_one_source() -> Result<(), Box<dyn std::error::Error>> {
    let dirs: Vec<PathBuf> = vec![];
    let parse = |s: &str| toml::from_str::<CycleConfig>(s);
    assert_eq!(parse("")?.load(&dirs)?.duration_s(), 1180.0);
    assert_eq!(parse("name = \"cltc\"\nrepeat = 2")?.load(&dirs)?.duration_s(), 3600.0);
    let step = parse("step_kmh = 250.0\nduration_s = 100.0")?.load(&dirs)?;
    assert_eq!((step.max_speed_kmh(), step.duration_s()), (250.0, 100.0));
    let path = format!("path = \"{}\"", bundled_cycles().join("wltc_class3b.csv").display());
    assert!((parse(&path)?.load(&dirs)?.distance_m() - 23266.0).abs() <= 1.0);
    assert!(parse("step_kmh = 50.0")?.load(&dirs).is_err());
    assert!(parse("name = \"nedc\"\nstep_kmh = 50.0\nduration_s = 1.0")?.load(&dirs).is_err());
    assert!(parse("nmae = \"nedc\"").is_err(), "unknown fields are refused");
    Ok(())
}

#[test]
fn a_window_of_a_cycle_is_what_a_run_that_long_drives() -> Result<(), CycleError> {
    // NEDC's first 780 s are its four ECE-15 (urban) parts: 4 km at up to 50 km/h,
    // not 780/1180 of the whole cycle's 11 km at 120 km/h.
    let nedc = evsil_ecu::cycle::nedc::nedc();
    let (d, v) = nedc.window(780.0);
    let ece = evsil_ecu::cycle::nedc::ece15().distance_m();
    assert!((d - 4.0 * ece).abs() < 1e-6, "{d} m against 4 x {ece} m");
    assert_eq!(v, 50.0);
    let (d, v) = nedc.window(nedc.end_time_s());
    assert!((d - nedc.distance_m()).abs() < 1e-9 && v == nedc.max_speed_kmh());
    // Cut inside a segment at the interpolated speed; past the end, the last speed held.
    let c = csv::parse("ramp.csv", "time_s,speed_kmh\n0,0\n10,36\n")?;
    assert_eq!(c.window(5.0), (12.5, 18.0));
    assert_eq!(c.window(20.0), (150.0, 36.0));
    assert_eq!(c.window(0.0), (0.0, 0.0));
    Ok(())
}
