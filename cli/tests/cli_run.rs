//! `evsil run`, `evsil validate`, `evsil scenarios` as a user calls them
//! (in process, `--bus mem`: no sockets needed).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn evsil(args: &[&str]) -> Output {
    evsil_in(&Path::new(env!("CARGO_MANIFEST_DIR")).join(".."), args)
}

/// evsil run in `dir`, with no cycle path from the environment (a fresh clone).
fn evsil_in(dir: &Path, args: &[&str]) -> Output {
    match Command::new(env!("CARGO_BIN_EXE_evsil"))
        .args(args)
        .current_dir(dir)
        .env_remove("EVSIL_CYCLE_PATH")
        .output()
    {
        Ok(o) => o,
        Err(e) => panic!("cannot run evsil: {e}"),
    }
}

fn scratch(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("evsil-cli-{}-{name}", std::process::id()))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn a_run_writes_its_results_and_meets_its_criteria() {
    let out = scratch("accel");
    let o = evsil(&["run", "accel-50", "--bus", "mem", "--out", &out.to_string_lossy(), "--quiet"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    for f in [
        "bus.log",
        "trace.csv",
        "summary.json",
        "report.md",
        "speed.png",
        "pedals.png",
        "torque.png",
        "battery.png",
        "accel.png",
        "scenario.toml",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap_or_default();
    assert!(summary.contains("\"pass\": true"), "{summary}");
    // The summary and the report name the build that made the run, as --version does.
    let version = String::from_utf8_lossy(&evsil(&["--version"]).stdout).trim().to_string();
    let build = version.strip_prefix("evsil ").unwrap_or_default().to_string();
    assert!(!build.is_empty(), "--version: {version}");
    let json: serde_json::Value = serde_json::from_str(&summary).unwrap_or_default();
    assert_eq!(json["evsil"], serde_json::Value::String(build.clone()), "{summary}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap_or_default();
    assert!(md.contains(&format!(", evsil {build}.")), "{md}");
    // The plots have text from the embedded font, whatever fonts the machine has.
    let report = std::fs::read_to_string(out.join("report.md")).unwrap_or_default();
    assert!(!report.contains("the plots have no text"), "{report}");
    let _ = std::fs::remove_dir_all(&out);
}

/// The summary without what varies between two identical runs (the wall times).
fn results_of(summary: &str) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_str(summary).unwrap_or_default();
    if let Some(o) = v.as_object_mut() {
        o.remove("wall_time_s");
        o.remove("engine_time_s");
    }
    v
}

#[test]
fn keep_summary_gives_the_same_results_without_the_big_files() {
    let (all, summary) = (scratch("keep-all"), scratch("keep-summary"));
    for (out, keep) in [(&all, "all"), (&summary, "summary")] {
        let o = evsil(&[
            "run",
            "accel-50",
            "--bus",
            "mem",
            "--keep",
            keep,
            "--out",
            &out.to_string_lossy(),
            "--quiet",
        ]);
        assert_eq!(o.status.code(), Some(0), "--keep {keep}: {}", stderr(&o));
    }
    let mut names: Vec<String> = std::fs::read_dir(&summary)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect())
        .unwrap_or_default();
    names.sort();
    assert_eq!(names, ["plant.json", "report.md", "scenario.toml", "summary.json", "vcu.json"]);
    let read = |dir: &Path| std::fs::read_to_string(dir.join("summary.json")).unwrap_or_default();
    let (a, b) = (results_of(&read(&all)), results_of(&read(&summary)));
    assert!(a.get("frames_logged").is_some(), "{a}");
    assert_eq!(a, b, "the summaries differ in more than the wall times");
    let report = std::fs::read_to_string(summary.join("report.md")).unwrap_or_default();
    assert!(report.contains("accel") && !report.contains(".png"), "{report}");
    let o = evsil(&["run", "accel-50", "--bus", "mem", "--keep", "logs"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--keep"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&all);
    let _ = std::fs::remove_dir_all(&summary);
}

#[test]
fn failed_criteria_exit_1() {
    let out = scratch("strict");
    // 0-50 km/h takes about 3.2 s: a 1 s requirement fails.
    let o = evsil(&[
        "run",
        "accel-50",
        "--bus",
        "mem",
        "--set",
        "pass.t_0_50_s={max=1.0}",
        "--out",
        &out.to_string_lossy(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("[FAIL] t_0_50_s"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bad_overrides_are_usage_errors_that_name_the_key() {
    for (set, says) in [
        ("plant.CVX=1", "unknown key `CVX`"),
        ("driver.kpp=1", "unknown field `kpp`"),
        ("drivr.kp=1", "unknown key 'drivr'"),
        ("duration=-3", "must be a positive, finite number"),
        ("road.grade_pct=200", "grade 200 %"),
        ("pass.nonsense=1", "nonsense: no such metric"),
        ("plant.SOCMin=150", "SOCMin"),
        ("nonsense", "expected KEY=VALUE"),
    ] {
        let o = evsil(&["run", "accel-50", "--bus", "mem", "--set", set, "--out", "/nonexistent/never"]);
        assert_eq!(o.status.code(), Some(2), "--set {set}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "--set {set}: {}", stderr(&o));
    }
}

#[test]
fn a_zero_bit_rate_is_a_usage_error() {
    let o = evsil(&["network", "--bitrate", "0"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--bitrate"), "{}", stderr(&o));
}

#[test]
fn unknown_scenarios_and_buses_are_usage_errors() {
    let o = evsil(&["run", "nosuch", "--bus", "mem"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no scenario named 'nosuch'"), "{}", stderr(&o));
    let o = evsil(&["run", "accel-50", "--bus", "bogus:x", "--out", &scratch("bus").to_string_lossy()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = evsil(&["run", "accel-50", "--bus", "mem", "--realtime"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn scenarios_lists_every_required_scenario() {
    let o = evsil(&["scenarios"]);
    assert_eq!(o.status.code(), Some(0));
    let text = String::from_utf8_lossy(&o.stdout);
    for name in
        ["nedc", "nedc-kp001", "cltc", "wltc", "accel-50", "accel-250", "hill-30", "hill-31", "range-cltc"]
    {
        assert!(text.lines().any(|l| l.starts_with(&format!("{name} "))), "{name} not listed:\n{text}");
    }
    // No EVSIL_CYCLE_PATH: the standard cycles are built in, so everything can run.
    assert!(!text.contains("unavailable"), "{text}");
    // Listing runs nothing: no SecOC key warning in the middle of the table.
    assert!(
        !String::from_utf8_lossy(&o.stderr).contains("INSECURE"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // range-cltc stops inside its last lap at 200 000 s: the distance up to there.
    for (name, km) in [("cltc ", "14.48 km"), ("wltc ", "23.27 km"), ("range-cltc ", "1608.11 km")] {
        assert!(text.lines().any(|l| l.starts_with(name) && l.contains(km)), "{name}without {km}:\n{text}");
    }
}

#[test]
fn scenarios_lists_what_a_shortened_scenario_drives() {
    // NEDC cut at 780 s is its urban part: 4.06 km at up to 50 km/h (not 780/1180 of
    // the whole cycle's 11 km, at its 120 km/h).
    let dir = scratch("scenarios-short");
    let _ = std::fs::create_dir_all(&dir);
    let file = "name = \"nedc-urban\"\nduration = 780\n[cycle]\nname = \"nedc\"\n";
    assert!(std::fs::write(dir.join("nedc-urban.toml"), file).is_ok());
    let o = match Command::new(env!("CARGO_BIN_EXE_evsil"))
        .arg("scenarios")
        .env("EVSIL_SCENARIO_PATH", &dir)
        .output()
    {
        Ok(o) => o,
        Err(e) => panic!("cannot run evsil: {e}"),
    };
    let text = String::from_utf8_lossy(&o.stdout);
    let line = text.lines().find(|l| l.starts_with("nedc-urban ")).unwrap_or_default();
    assert!(line.contains("780 s") && line.contains("4.06 km") && line.contains("50.0 km/h"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn standard_cycles_run_from_any_directory_without_a_cycle_path() {
    let dir = scratch("elsewhere");
    let out = dir.join("out");
    if let Err(e) = std::fs::create_dir_all(&dir) {
        panic!("{}: {e}", dir.display());
    }
    for name in ["cltc", "wltc"] {
        // A fresh run directory each (evsil run refuses to write over a run).
        let out = out.join(name);
        let o = evsil_in(
            &dir,
            &[
                "run",
                name,
                "--bus",
                "mem",
                "--set",
                "duration=200",
                "--out",
                &out.to_string_lossy(),
                "--quiet",
            ],
        );
        assert_eq!(o.status.code(), Some(0), "{name}: {}", stderr(&o));
        let summary = std::fs::read_to_string(out.join("summary.json")).unwrap_or_default();
        assert!(summary.contains("\"pass\": true"), "{name}: {summary}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn validate_meets_every_seed_target_in_process() {
    let out = scratch("validate");
    // A user's variant of a bundled scenario earlier on the path is not what is validated.
    let shadow = scratch("validate-shadow");
    let _ = std::fs::create_dir_all(&shadow);
    let variant = "[cycle]\nstep_kmh = 50.0\nduration_s = 10.0\n[driver]\nkp = 0.05\n";
    assert!(std::fs::write(shadow.join("accel-50.toml"), variant).is_ok());
    let o = match Command::new(env!("CARGO_BIN_EXE_evsil"))
        .args(["validate", "--bus", "mem", "--out", &out.to_string_lossy(), "--quiet"])
        .env("EVSIL_SCENARIO_PATH", &shadow)
        .output()
    {
        Ok(o) => o,
        Err(e) => panic!("cannot run evsil: {e}"),
    };
    let table = String::from_utf8_lossy(&o.stdout).into_owned();
    assert_eq!(o.status.code(), Some(0), "{table}\n{}", stderr(&o));
    assert!(table.contains("Every target holds."), "{table}");
    assert_eq!(table.matches("| ok |").count(), 6, "{table}");
    assert!(stderr(&o).contains("scenarios/accel-50.toml"), "names the file it ran: {}", stderr(&o));
    assert!(out.join("validation.md").is_file());
    // An earlier validation is not overwritten without --force.
    let again = evsil(&["validate", "--bus", "mem", "--out", &out.to_string_lossy(), "--quiet"]);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(stderr(&again).contains("--force"), "{}", stderr(&again));
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&shadow);
}

#[test]
fn validate_stopped_by_an_experiment_that_cannot_run_still_writes_its_table() {
    let out = scratch("validate-abort");
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::create_dir_all(&out);
    // A file where hill-30's run directory goes: that experiment cannot run.
    assert!(std::fs::write(out.join("hill-30"), "").is_ok());
    let o = evsil(&["validate", "--bus", "mem", "--force", "--out", &out.to_string_lossy(), "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "an error, not a verdict: {}", stderr(&o));
    assert!(stderr(&o).contains("hill-30 could not run"), "{}", stderr(&o));
    let table = std::fs::read_to_string(out.join("validation.md")).unwrap_or_default();
    assert!(table.contains("hill-30: could not run: cannot create the run directory"), "{table}");
    assert!(table.contains("(not run: hill-30, hill-31, nedc, nedc-kp001)"), "{table}");
    assert!(table.contains("| 0-50 km/h (s) |"), "the experiments that ran keep their rows: {table}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn validate_refuses_a_bad_bus_before_creating_its_directory() {
    let out = scratch("validate-bad-bus");
    let _ = std::fs::remove_dir_all(&out);
    let o = evsil(&["validate", "--bus", "bogus:x", "--out", &out.to_string_lossy(), "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("bogus:x"), "{}", stderr(&o));
    assert!(!out.exists(), "nothing created for a run that cannot start");
}

#[test]
fn rt_without_realtime_is_refused_not_ignored() {
    let o = evsil(&["run", "accel-50", "--bus", "mem", "--rt", "--out", &scratch("rt").to_string_lossy()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--realtime"), "{}", stderr(&o));
}

#[test]
fn tickprobe_measures_every_wakeup_of_its_grid() {
    // 0.3 s at 10 ms: 30 wake-ups (a stall only moves them into deadline misses).
    let o = evsil(&["tickprobe", "--seconds", "0.3", "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = match serde_json::from_slice(&o.stdout) {
        Ok(v) => v,
        Err(e) => panic!("tickprobe --json printed no JSON ({e}): {}", String::from_utf8_lossy(&o.stdout)),
    };
    let woken = v["wakeups"].as_u64().unwrap_or(0);
    let misses = v["deadline_misses"].as_u64().unwrap_or(0);
    assert_eq!(woken + misses, 30, "{v}");
    assert_eq!(v["lateness_us"]["count"].as_u64(), Some(woken), "{v}");
    let worst = v["worst"].as_array().map(Vec::len).unwrap_or(0);
    assert_eq!(worst, 5, "the five most late wake-ups: {v}");
    assert!(v["lateness_us"]["max"].as_f64().unwrap_or(-1.0) >= 0.0, "{v}");

    assert_eq!(v["interrupted"].as_bool(), Some(false), "{v}");
    // The max is the worst wake-up itself (it once was taken modulo the period).
    let worst_late = v["worst"][0]["late_us"].as_f64().unwrap_or(-1.0);
    assert!((v["lateness_us"]["max"].as_f64().unwrap_or(0.0) - worst_late).abs() < 1.0, "{v}");

    let o = evsil(&["tickprobe", "--seconds=-1"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--seconds must be"), "{}", stderr(&o));
    // A priority SCHED_FIFO refuses, or one without --rt: usage errors, not a silent fallback.
    for args in [&["tickprobe", "--rt", "--rt-priority", "0"][..], &["tickprobe", "--rt-priority", "10"]] {
        let o = evsil(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
    }
}
