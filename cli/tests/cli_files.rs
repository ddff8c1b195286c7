//! Issue 19, files and commands: what `evsil` does with files that are not
//! what they should be (`/dev/zero`, a log cut off by a crash, a junk log, a
//! directory or an empty file for a scenario) and with run directories and
//! buses that cannot be used. In process (`--bus mem`) or without running
//! anything: no sockets needed.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs evsil; kills it and fails the test if it takes longer than `limit`.
fn evsil_within(args: &[&str], limit: Duration) -> Output {
    let mut child = match Command::new(env!("CARGO_BIN_EXE_evsil"))
        .args(args)
        .current_dir(repo())
        .env_remove("EVSIL_BUS")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
    {
        Ok(c) => c,
        Err(e) => panic!("cannot run evsil: {e}"),
    };
    // Drain both pipes on threads: a chatty child must not block on a full pipe.
    let out = drain(child.stdout.take());
    let err = drain(child.stderr.take());
    let start = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) if start.elapsed() > limit => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("evsil {args:?} still running after {limit:?}: killed");
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => panic!("waiting for evsil: {e}"),
        }
    };
    Output { status, stdout: out.join().unwrap_or_default(), stderr: err.join().unwrap_or_default() }
}

fn drain<R: Read + Send + 'static>(r: Option<R>) -> std::thread::JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let mut buf = Vec::new();
        if let Some(mut r) = r {
            let _ = r.read_to_end(&mut buf);
        }
        buf
    })
}

fn evsil(args: &[&str]) -> Output {
    evsil_within(args, Duration::from_secs(120))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("evsil-files-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// A short in-process run's directory (bus.log, scenario.toml, ...).
fn recorded_run(name: &str) -> PathBuf {
    let out = scratch(name);
    let o = evsil(&["run", "accel-50", "--bus", "mem", "--set", "duration=3", "--out", &s(&out), "--quiet"]);
    assert!(matches!(o.status.code(), Some(0 | 1)), "{}", stderr(&o));
    assert!(out.join("bus.log").is_file());
    out
}

#[test]
fn dev_zero_is_refused_at_once_by_replay_and_dump() {
    if !Path::new("/dev/zero").exists() {
        return;
    }
    for args in [
        &["replay", "ecu", "/dev/zero"][..],
        &["replay", "plant", "/dev/zero"],
        &["replay", "bus", "/dev/zero", "--bus", "udp"],
    ] {
        let o = evsil_within(args, Duration::from_secs(30));
        // Its zeros read as a crash's unwritten end: dropped with a warning, and no frames.
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("/dev/zero: line 1 dropped") && stderr(&o).contains("NUL bytes"),
            "{args:?}: {}",
            stderr(&o)
        );
        assert!(
            stderr(&o).contains("no ") && stderr(&o).contains("frames in /dev/zero"),
            "{args:?}: {}",
            stderr(&o)
        );
    }
    let o = evsil_within(&["dump", "--from", "/dev/zero"], Duration::from_secs(30));
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("0 frames read from /dev/zero"), "{}", stderr(&o));
    // The same with a scenario or a tolerance file that is /dev/zero.
    let run = recorded_run("zero-scenario");
    let log = s(&run.join("bus.log"));
    for (args, why) in [
        // Scenarios are loaded as `evsil run` loads them: regular files only.
        (&["replay", "ecu", &log, "--scenario", "/dev/zero"][..], "/dev/zero: is not a regular file"),
        (&["replay", "ecu", &log, "--tol-file", "/dev/zero"], "larger than 1048576 bytes"),
    ] {
        let o = evsil_within(args, Duration::from_secs(60));
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(why), "{args:?}: {}", stderr(&o));
    }
    let _ = std::fs::remove_dir_all(&run);
}

#[test]
fn a_10_mb_line_ends_the_reading_with_its_number() -> std::io::Result<()> {
    let dir = scratch("huge");
    std::fs::create_dir_all(&dir)?;
    let log = dir.join("huge.log");
    let mut text = b"(1.000000) vcan0 120#01\n".to_vec();
    text.extend(std::iter::repeat_n(b'A', 10_000_000));
    text.extend_from_slice(b"\n(1.010000) vcan0 120#02\n");
    std::fs::write(&log, text)?;
    let o = evsil_within(&["replay", "ecu", &s(&log)], Duration::from_secs(30));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&format!("{}: line 2: longer than 1024 bytes", log.display())),
        "{}",
        stderr(&o)
    );
    let o = evsil_within(&["dump", "--from", &s(&log)], Duration::from_secs(30));
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("line 2: longer than 1024 bytes"), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir)
}

#[test]
fn a_log_cut_off_mid_line_is_replayed_and_dumped_with_a_warning() -> std::io::Result<()> {
    let run = recorded_run("cut");
    let full = std::fs::read(run.join("bus.log"))?;
    let lines = full.iter().filter(|&&b| b == b'\n').count();
    // What a crash leaves: the last line half written, no newline.
    let cut = run.join("cut.log");
    let mut text = full.clone();
    text.extend_from_slice(b"(1797062696.123456) vcan0 12");
    std::fs::write(&cut, &text)?;
    let scenario = s(&run.join("scenario.toml"));
    let want = format!("{}: line {} dropped", cut.display(), lines + 1);
    let o = evsil(&["replay", "ecu", &s(&cut), "--scenario", &scenario]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // Said once, though the log is read twice (authenticators, then replay).
    assert_eq!(stderr(&o).matches(&want).count(), 1, "{want}: {}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains(&format!("line {} dropped", lines + 1)));
    let o = evsil(&["dump", "--from", &s(&cut), "--quiet"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&format!("{}: line {}: the last line is incomplete", cut.display(), lines + 1)),
        "{}",
        stderr(&o)
    );
    assert!(stderr(&o).contains(&format!("{lines} frames read")), "{}", stderr(&o));
    // The same bad line in the middle: replay refuses the log, dump counts it (exit 1).
    let mut mid = b"(1797062696.123456) vcan0 12\n".to_vec();
    mid.extend_from_slice(&full);
    let mid_log = run.join("mid.log");
    std::fs::write(&mid_log, mid)?;
    let o = evsil(&["replay", "ecu", &s(&mid_log), "--scenario", &scenario]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(&format!("{}: line 1: ", mid_log.display())), "{}", stderr(&o));
    let o = evsil(&["dump", "--from", &s(&mid_log), "--quiet"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    std::fs::remove_dir_all(&run)
}

#[test]
fn dump_of_a_junk_log_exits_1_and_counts_the_bad_lines() -> std::io::Result<()> {
    let dir = scratch("junk");
    std::fs::create_dir_all(&dir)?;
    let log = dir.join("junk.log");
    std::fs::write(
        &log,
        "(1.0) vcan0 120#01\nhello\n(1.1) vcan0 120#0\n(1.2) vcan0 123##1\n(1.3) vcan0 120#02\n",
    )?;
    let o = evsil(&["dump", "--from", &s(&log)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert_eq!(String::from_utf8_lossy(&o.stdout).lines().count(), 2);
    let e = stderr(&o);
    assert!(e.contains(&format!("{}: line 2: ", log.display())) && e.contains("line 3: "), "{e}");
    assert!(e.contains("3 lines skipped: 2 bad, 1 CAN FD"), "{e}");
    assert!(e.contains("2 lines are not candump frames (first: line 2); exit status 1"), "{e}");
    // A clean log (CAN FD lines are skipped, not bad) still exits 0.
    std::fs::write(&log, "(1.0) vcan0 120#01\n(1.2) vcan0 123##1\n")?;
    let o = evsil(&["dump", "--from", &s(&log)]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir)
}

#[test]
fn a_directory_as_scenario_says_it_is_one() {
    for dir in ["scenarios/", "/tmp"] {
        let o = evsil(&["run", dir, "--bus", "mem", "--out", "/nonexistent/never"]);
        assert_eq!(o.status.code(), Some(2), "{dir}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains("is a directory") && !e.contains("does not exist"), "{dir}: {e}");
    }
}

#[test]
fn a_run_directory_named_like_a_scenario_does_not_hide_it() -> std::io::Result<()> {
    // `evsil run accel-50 --out accel-50`, then the same again from the same place.
    let dir = scratch("shadow");
    std::fs::create_dir_all(dir.join("accel-50"))?;
    std::fs::write(dir.join("accel-50").join("scenario.toml"), "")?;
    let o = Command::new(env!("CARGO_BIN_EXE_evsil"))
        .args(["cycles", "--csv", "accel-50"])
        .current_dir(&dir)
        .output()?;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).starts_with("time_s,"), "the bundled scenario's cycle");
    // Only the cycle is read: no SecOC key is used, so none is warned about.
    assert!(!stderr(&o).contains("INSECURE"), "{}", stderr(&o));
    // A directory that is not a scenario's name still says what it is, and points at a run's scenario.
    std::fs::create_dir_all(dir.join("mine"))?;
    std::fs::write(dir.join("mine").join("scenario.toml"), "")?;
    let o = Command::new(env!("CARGO_BIN_EXE_evsil"))
        .args(["cycles", "--csv", "mine"])
        .current_dir(&dir)
        .output()?;
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("is a directory") && e.contains("mine/scenario.toml"), "{e}");
    std::fs::remove_dir_all(&dir)
}

#[test]
fn an_empty_scenario_file_is_refused_and_the_listing_still_works() -> std::io::Result<()> {
    let dir = scratch("empty-scenario");
    std::fs::create_dir_all(&dir)?;
    let empty = dir.join("blank.toml");
    std::fs::write(&empty, "# just a comment\n\n")?;
    let out = dir.join("run");
    let o = evsil(&["run", &s(&empty), "--bus", "mem", "--out", &s(&out)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("is empty") && e.contains("[cycle] section") && e.contains("scenarios/"), "{e}");
    assert!(!out.exists(), "a refused run leaves no directory");
    let o = Command::new(env!("CARGO_BIN_EXE_evsil"))
        .arg("scenarios")
        .current_dir(repo())
        .env("EVSIL_SCENARIO_PATH", &dir)
        .output()?;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.lines().any(|l| l.starts_with("blank ") && l.contains("is empty")), "{text}");
    assert!(text.lines().any(|l| l.starts_with("accel-50 ") && l.contains(" s ")), "{text}");
    std::fs::remove_dir_all(&dir)
}

#[test]
fn an_existing_run_directory_is_not_overwritten_without_force() -> std::io::Result<()> {
    let out = recorded_run("again");
    let before = std::fs::read(out.join("summary.json"))?;
    std::fs::write(out.join("summary.json"), b"{\"marker\": 1}")?;
    let args = ["run", "accel-50", "--bus", "mem", "--set", "duration=2", "--quiet", "--out"];
    let o = evsil(&[&args[..], &[&s(&out)]].concat());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("already exists") && e.contains("--force") && e.contains("another --out"), "{e}");
    assert_eq!(std::fs::read(out.join("summary.json"))?, b"{\"marker\": 1}", "untouched");
    let o = evsil(&[&args[..], &[&s(&out), "--force"]].concat());
    assert!(matches!(o.status.code(), Some(0 | 1)), "{}", stderr(&o));
    let after = std::fs::read(out.join("summary.json"))?;
    assert!(after != b"{\"marker\": 1}" && after != before, "rewritten with --force");
    // --force --keep summary: none of the previous run's log, trace or plots stays beside the new
    // summary (evsil compare and replay would take them for this run's).
    std::fs::write(out.join("notes.txt"), b"mine")?;
    for there in ["bus.log", "trace.csv", "speed.png", "accel.png"] {
        assert!(out.join(there).is_file(), "{there} of the previous run missing: nothing to remove");
    }
    // A run refused at set-up (a VCU program that does not exist, on a two-process bus: UDP on
    // loopback) removes nothing.
    let bus =
        format!("udp:239.74.175.{}:{}", 1 + std::process::id() % 250, 46_000 + std::process::id() % 9_000);
    let refused = ["run", "accel-50", "--bus", &bus, "--quiet", "--force", "--keep", "summary", "--vcu"];
    let scenario = std::fs::read(out.join("scenario.toml"))?;
    let o = evsil(&[&refused[..], &["/nonexistent/vcu", "--out", &s(&out)]].concat());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("/nonexistent/vcu not found"), "{}", stderr(&o));
    assert!(out.join("bus.log").is_file() && out.join("trace.csv").is_file(), "{}", stderr(&o));
    assert_eq!(std::fs::read(out.join("scenario.toml"))?, scenario, "the previous run's scenario.toml");
    let o = evsil(&[&args[..], &[&s(&out), "--force", "--keep", "summary"]].concat());
    assert!(matches!(o.status.code(), Some(0 | 1)), "{}", stderr(&o));
    for gone in ["bus.log", "trace.csv", "speed.png", "accel.png"] {
        assert!(!out.join(gone).exists(), "{gone} of the previous run is still there");
    }
    assert!(out.join("summary.json").is_file() && out.join("notes.txt").is_file(), "the user's file stays");
    std::fs::remove_dir_all(&out)?;
    // An existing empty directory is fine.
    std::fs::create_dir_all(&out)?;
    let o = evsil(&[&args[..], &[&s(&out)]].concat());
    assert!(matches!(o.status.code(), Some(0 | 1)), "{}", stderr(&o));
    assert!(out.join("summary.json").is_file());
    std::fs::remove_dir_all(&out)
}

#[test]
fn a_run_into_the_folder_of_its_own_scenario_file_does_not_replace_it() -> std::io::Result<()> {
    let dir = scratch("own-scenario");
    std::fs::create_dir_all(&dir)?;
    let mine = format!("# my notes\n{}", std::fs::read_to_string(repo().join("scenarios/accel-50.toml"))?);
    let file = dir.join("scenario.toml");
    std::fs::write(&file, &mine)?;
    let o = evsil(&["run", &s(&file), "--bus", "mem", "--out", &s(&dir), "--force", "--set", "duration=2"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("is the scenario this run runs") && e.contains("another --out"), "{e}");
    assert_eq!(std::fs::read_to_string(&file)?, mine, "the user's file is untouched");
    assert_eq!(std::fs::read_dir(&dir)?.count(), 1, "nothing else written");
    std::fs::remove_dir_all(&dir)
}

#[test]
fn an_fmu_is_not_exported_with_a_scenario_that_would_not_run() -> std::io::Result<()> {
    let dir = scratch("fmu-bad-scenario");
    std::fs::create_dir_all(&dir)?;
    let fmu = dir.join("plant.fmu");
    for (set, why) in [
        ("plant.SOCIni=150", "must be in [0, 100] %"),
        ("duration=nan", "duration = NaN: must be"),
        ("driver.kp=abc", "driver.kp"),
    ] {
        let o = evsil(&["fmu", "export", "plant", "--scenario", "nedc", "--set", set, "--out", &s(&fmu)]);
        assert_eq!(o.status.code(), Some(2), "--set {set}: {}", stderr(&o));
        assert!(stderr(&o).contains(why), "--set {set}: {}", stderr(&o));
        assert!(!fmu.exists(), "--set {set}: nothing written");
    }
    // --set changes a scenario's value: without --scenario it is a usage error naming it.
    let o = evsil(&["fmu", "export", "plant", "--set", "plant.CVW=2000", "--out", &s(&fmu)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--scenario <SCENARIO>"), "{}", stderr(&o));
    assert!(!fmu.exists(), "nothing written");
    std::fs::remove_dir_all(&dir)
}

/// Runs `evsil ARGS` with a stdout whose reading end is already closed
/// (`| head` that has exited): every write to it fails.
fn into_a_closed_pipe(args: &[&str]) -> std::io::Result<Output> {
    let (reader, writer) = std::io::pipe()?;
    drop(reader);
    Command::new(env!("CARGO_BIN_EXE_evsil")).args(args).current_dir(repo()).stdout(writer).output()
}

#[test]
fn a_listing_into_a_closed_pipe_ends_quietly() -> std::io::Result<()> {
    for args in [&["scenarios"][..], &["cycles"], &["network", "--signals"]] {
        let o = into_a_closed_pipe(args)?;
        let err = stderr(&o);
        assert!(!err.contains("panicked") && !err.contains("Broken pipe"), "{args:?}: {err}");
        let sig = std::os::unix::process::ExitStatusExt::signal(&o.status);
        assert!(o.status.success() || sig == Some(libc::SIGPIPE), "{args:?}: {}", o.status);
    }
    Ok(())
}

#[test]
fn dump_into_a_closed_pipe_stops_and_says_so() -> std::io::Result<()> {
    let dir = scratch("closed-pipe");
    std::fs::create_dir_all(&dir)?;
    let log = dir.join("big.log");
    let lines: String = (0..50_000).map(|i| format!("({i}.000000) vcan0 123#{i:016X}\n")).collect();
    std::fs::write(&log, &lines)?;
    // dump handles a closed stdout itself (it finishes a --log first, when it records one).
    let o = into_a_closed_pipe(&["dump", "--from", &s(&log)])?;
    std::fs::remove_dir_all(&dir)?;
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "{err}");
    assert!(o.status.code().is_some(), "ends by itself, not by SIGPIPE: {}", o.status);
    Ok(())
}

#[test]
fn a_bad_bus_leaves_no_run_directory() {
    for (bus, says) in [
        ("bogus:x", "unknown bus"),
        ("socketcan:nosuch0", "nosuch0 does not exist"),
        ("mem:x", "use --bus mem"),
    ] {
        let out = scratch("badbus");
        let o = evsil(&["run", "accel-50", "--bus", bus, "--out", &s(&out), "--quiet"]);
        assert_eq!(o.status.code(), Some(2), "{bus}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{bus}: {}", stderr(&o));
        assert_eq!(stderr(&o).matches(says).count(), 1, "said once: {}", stderr(&o));
        assert!(!out.exists(), "{bus}: {} was created", out.display());
    }
}

#[test]
fn an_endless_duration_is_refused_before_anything_is_written() {
    let out = scratch("forever");
    let o = evsil(&["run", "nedc", "--bus", "mem", "--set", "duration=1e12", "--out", &s(&out), "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("longer than the maximum, 864000 s") && e.contains("TB of bus.log"), "{e}");
    assert!(!out.exists());
}

#[test]
fn a_huge_repeat_or_a_cycle_shorter_than_a_tick_is_refused_before_anything_is_written() {
    let dir = scratch("repeat");
    let _ = std::fs::create_dir_all(&dir);
    let scn = dir.join("forever.toml");
    let tiny = dir.join("tiny.csv");
    let ok = std::fs::write(&scn, "[cycle]\nname = \"cltc\"\nrepeat = 4294967295\n").is_ok()
        && std::fs::write(&tiny, "time_s,speed_kmh\n0,0\n0.001,1\n0.002,0\n").is_ok();
    assert!(ok);
    let out = dir.join("out");
    // Used to abort on a 120 TB allocation with a backtrace (exit 134).
    let o = evsil(&["run", &s(&scn), "--bus", "mem", "--out", &s(&out), "--quiet"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("more than a run may take"), "{}", stderr(&o));
    let o = evsil(&[
        "run",
        "nedc",
        "--bus",
        "mem",
        "--set",
        &format!("cycle.path={}", s(&tiny)),
        "--out",
        &s(&out),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("before the first 10 ms tick ends"), "{}", stderr(&o));
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_larger_than_the_free_space_is_refused() {
    // /dev/shm is a tmpfs, usually smaller than a 10-day run (about 40 GB).
    let shm = Path::new("/dev/shm");
    let free = evsil_run::preflight::free_bytes(shm).unwrap_or(u64::MAX);
    let duration = 860_000.0;
    let (log, trace) = evsil_run::preflight::expected_bytes(duration);
    if free > log + trace {
        eprintln!("skipped: /dev/shm has room for a 10-day run");
        return;
    }
    let out = shm.join(format!("evsil-files-{}-full", std::process::id()));
    let o =
        evsil(&["run", "nedc", "--bus", "mem", "--set", &format!("duration={duration}"), "--out", &s(&out)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("not enough free space") && e.contains("/dev/shm has") && e.contains("shorter duration"),
        "{e}"
    );
    assert!(!out.exists());
}

#[test]
fn dump_from_a_file_ignores_evsil_bus_and_refuses_what_it_cannot_read_up_front() {
    let dir = scratch("dump-from");
    let _ = std::fs::create_dir_all(&dir);
    let log = dir.join("one.log");
    let asc = dir.join("one.asc");
    assert!(std::fs::write(&log, "(1.0) vcan0 123#01\n").is_ok() && std::fs::write(&asc, "date x\n").is_ok());
    // $EVSIL_BUS is every tool's default bus, not a --bus given with --from.
    let o = match Command::new(env!("CARGO_BIN_EXE_evsil"))
        .args(["dump", "--from", &s(&log)])
        .env("EVSIL_BUS", "udp:239.74.163.77:43177")
        .output()
    {
        Ok(o) => o,
        Err(e) => panic!("cannot run evsil: {e}"),
    };
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("123#01"));
    let o = evsil(&["dump", "--from", &s(&log), "--bus", "udp"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    // Another format: the conversion to run, not a line per frame.
    let o = evsil(&["dump", "--from", &s(&asc)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("looks like a Vector ASC log") && stderr(&o).contains("logconv.py"),
        "{}",
        stderr(&o)
    );
    // A file that is not there is not there, whatever its extension.
    let o = evsil(&["replay", "ecu", &s(&dir.join("none.mf4"))]);
    assert!(
        stderr(&o).contains("cannot open the log") && !stderr(&o).contains("looks like"),
        "{}",
        stderr(&o)
    );
    // A bad --interface is refused before anything is recorded.
    let o = evsil(&["dump", "--interface", "my can", "--bus", "udp:239.74.163.77:43177", "--duration", "5"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("must be one word") && !stderr(&o).contains("listening"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_secoc_key_file_is_blamed_on_the_option_given() {
    let dir = scratch("keys");
    let out = dir.join("run");
    let o = evsil(&[
        "run",
        "accel-50",
        "--bus",
        "mem",
        "--secoc-keys",
        "/nonexistent/keys.txt",
        "--out",
        &s(&out),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("error: --secoc-keys /nonexistent/keys.txt: SecOC key file"), "{e}");
    assert!(e.contains("cannot read it"), "{e}");
    // Neither a --set the user never typed, nor a warning about keys that were never used.
    assert!(!e.contains("--set") && !e.contains("INSECURE"), "{e}");
    assert!(!out.exists(), "nothing run");
    // With other --sets too: still the option is blamed, not every --set joined.
    let o = evsil(&[
        "run",
        "accel-50",
        "--bus",
        "mem",
        "--set",
        "driver.kp=2",
        "--secoc-keys",
        "/nonexistent/keys.txt",
        "--out",
        &s(&out),
    ]);
    let e = stderr(&o);
    assert!(e.contains("error: --secoc-keys /nonexistent/keys.txt: SecOC key file"), "{e}");
    assert!(!e.contains("driver.kp"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_key_file_others_can_read_is_used_with_a_warning() -> std::io::Result<()> {
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("key-mode");
    std::fs::create_dir_all(&dir)?;
    let keys = dir.join("keys.txt");
    std::fs::write(
        &keys,
        "VCU_MotorCmd = 000102030405060708090a0b0c0d0e0f\nVCU_BrakeCmd = 101112131415161718191a1b1c1d1e1f\n\
         VCU_Status = 202122232425262728292a2b2c2d2e2f\n",
    )?;
    for (mode, warned) in [(0o644, true), (0o600, false)] {
        std::fs::set_permissions(&keys, std::fs::Permissions::from_mode(mode))?;
        let out = dir.join(format!("run-{mode:o}"));
        let o = evsil(&[
            "run",
            "accel-50",
            "--bus",
            "mem",
            "--set",
            "duration=0.2",
            "--secoc-keys",
            &s(&keys),
            "--out",
            &s(&out),
        ]);
        assert!(o.status.code().is_some_and(|c| c <= 1), "{}", stderr(&o));
        let e = stderr(&o);
        assert_eq!(
            e.contains("other users can read it (mode 0644); keep it private: chmod 600"),
            warned,
            "{mode:o}: {e}"
        );
        assert_eq!(e.matches("other users can read it").count(), usize::from(warned), "once: {e}");
        assert!(!e.contains("000102030405"), "no key material: {e}");
    }
    std::fs::remove_dir_all(&dir)
}

#[test]
fn a_run_into_the_directory_of_its_own_scenario_is_refused_before_the_start_line() {
    let dir = scratch("in-out");
    let o = evsil(&["run", "accel-50", "--bus", "mem", "-q", "--set", "duration=0.2", "--out", &s(&dir)]);
    assert!(o.status.code().is_some_and(|c| c <= 1), "{}", stderr(&o));
    let scenario = dir.join("scenario.toml");
    let o = evsil(&["run", &s(&scenario), "--bus", "mem", "--out", &s(&dir), "--force"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("is the scenario this run runs"), "{e}");
    assert!(!e.contains("evsil run accel-50:"), "no start line for a run that never starts: {e}");
    let _ = std::fs::remove_dir_all(&dir);
}
