//! `evsil run` and signals, as a user (or a CI job's timeout) sends them,
//! over evsil's own UDP bus (loopback only, a group and port per test):
//!
//! * SIGTERM, and Ctrl-C (SIGINT to the whole process group), stop both nodes,
//!   write the run directory marked interrupted and exit 1, in lockstep, in
//!   real time and in process (`--bus mem`, no bus at all);
//! * SIGKILL of the launcher takes its nodes with it within a few seconds
//!   (PR_SET_PDEATHSIG), in both modes; a node started by hand is not tied to
//!   its parent, and one whose launcher is already gone stops at once;
//! * a node killed with SIGKILL fails the run, and the files say so.
//!
//! Needs `evsil-plant` and `evsil-ecu` next to `evsil` (`cargo build --release`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn evsil() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_evsil"))
}

/// `evsil-plant` or `evsil-ecu` beside `evsil`.
fn node_exe(name: &str) -> Result<PathBuf, String> {
    let p = evsil().with_file_name(name);
    if p.is_file() {
        Ok(p)
    } else {
        Err(format!("{} not found: build the workspace first (cargo build --release)", p.display()))
    }
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A UDP bus of this test's own.
fn bus(n: u32) -> String {
    let pid = std::process::id();
    format!("udp:239.74.165.{}:{}", 1 + (pid + n) % 250, 40_000 + (pid * 13 + n * 101) % 20_000)
}

fn scratch(name: &str) -> Result<PathBuf, std::io::Error> {
    let d = std::env::temp_dir().join(format!("evsil-signals-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

/// One line of /proc/PID/stat: (command name, state, parent pid).
fn stat(pid: u32) -> Option<(String, char, u32)> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let open = text.find('(')?;
    let close = text.rfind(')')?;
    let comm = text.get(open + 1..close)?.to_string();
    let mut rest = text.get(close + 1..)?.split_whitespace();
    let state = rest.next()?.chars().next()?;
    let ppid = rest.next()?.parse().ok()?;
    Some((comm, state, ppid))
}

/// Alive: exists and is not a zombie.
fn alive(pid: u32) -> bool {
    stat(pid).is_some_and(|(_, state, _)| state != 'Z' && state != 'X')
}

fn all_pids() -> Vec<u32> {
    std::fs::read_dir("/proc")
        .map(|d| d.filter_map(Result::ok).filter_map(|e| e.file_name().to_str()?.parse().ok()).collect())
        .unwrap_or_default()
}

/// The live evsil-plant / evsil-ecu processes whose command line names `dir`
/// (their scenario and report are in the run directory).
fn nodes_of_run(dir: &Path) -> Vec<u32> {
    let needle = dir.to_string_lossy().into_owned();
    all_pids()
        .into_iter()
        .filter(|pid| {
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            (cmd.contains("evsil-plant") || cmd.contains("evsil-ecu")) && cmd.contains(&needle) && alive(*pid)
        })
        .collect()
}

/// The node processes `launcher` started.
fn children(launcher: u32) -> Vec<(u32, String)> {
    all_pids()
        .into_iter()
        .filter_map(|pid| {
            let (comm, state, ppid) = stat(pid)?;
            (ppid == launcher && state != 'Z' && comm.starts_with("evsil-")).then_some((pid, comm))
        })
        .collect()
}

fn send(pid: i32, sig: i32) {
    // SAFETY: kill(2) to a process (or, negative, a process group) this test started.
    unsafe {
        libc::kill(pid, sig);
    }
}

/// A running `evsil run`, in a process group of its own (as a shell job).
struct Run {
    child: Child,
    out: PathBuf,
    stderr: PathBuf,
}

impl Run {
    fn start(name: &str, scenario: &str, realtime: bool, n: u32) -> Result<Self, Box<dyn std::error::Error>> {
        node_exe("evsil-plant")?;
        node_exe("evsil-ecu")?;
        Self::start_on(name, scenario, &bus(n), realtime)
    }

    fn start_on(
        name: &str,
        scenario: &str,
        bus: &str,
        realtime: bool,
    ) -> Result<Self, Box<dyn std::error::Error>> {
        let dir = scratch(name)?;
        let out = dir.join("run");
        let stderr = dir.join("stderr.txt");
        let mut cmd = Command::new(evsil());
        cmd.args(["run", scenario, "--quiet", "--bus", bus, "--out"]).arg(&out);
        if realtime {
            cmd.arg("--realtime");
        }
        let child = std::os::unix::process::CommandExt::process_group(&mut cmd, 0)
            .current_dir(repo())
            .env_remove("EVSIL_BUS")
            .env_remove("EVSIL_LAUNCHER_PID")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&stderr)?)
            .spawn()?;
        Ok(Self { child, out, stderr })
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits until both nodes run and the bus log has grown for `settle`.
    fn wait_running(&mut self, settle: Duration) -> Result<Vec<u32>, Box<dyn std::error::Error>> {
        let t = Instant::now();
        loop {
            let kids = children(self.pid());
            let logged = std::fs::metadata(self.out.join("bus.log")).map(|m| m.len()).unwrap_or(0);
            if kids.len() == 2 && logged > 10_000 {
                std::thread::sleep(settle);
                let kids = children(self.pid());
                if kids.len() == 2 {
                    return Ok(kids.into_iter().map(|(p, _)| p).collect());
                }
            }
            if let Some(st) = self.child.try_wait()? {
                return Err(format!("evsil run ended early ({st}): {}", self.stderr_text()).into());
            }
            if t.elapsed() > Duration::from_secs(60) {
                return Err(format!("the run did not get going: {:?}, {}", kids, self.stderr_text()).into());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits until the run's bus.log holds `bytes` (an in-process run, which has no nodes to wait for).
    fn wait_logged(&mut self, bytes: u64) -> TestResult {
        let t = Instant::now();
        while std::fs::metadata(self.out.join("bus.log")).map(|m| m.len()).unwrap_or(0) < bytes {
            if let Some(st) = self.child.try_wait()? {
                return Err(format!("evsil run ended early ({st}): {}", self.stderr_text()).into());
            }
            if t.elapsed() > Duration::from_secs(60) {
                return Err(format!("the run did not get going: {}", self.stderr_text()).into());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(())
    }

    fn wait_exit(&mut self, limit: Duration) -> Result<ExitStatus, Box<dyn std::error::Error>> {
        let t = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait()? {
                return Ok(st);
            }
            if t.elapsed() > limit {
                return Err(format!("evsil run still running after {limit:?}: {}", self.stderr_text()).into());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn stderr_text(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    fn summary(&self) -> Result<serde_json::Value, Box<dyn std::error::Error>> {
        Ok(serde_json::from_str(&std::fs::read_to_string(self.out.join("summary.json"))?)?)
    }

    fn report_md(&self) -> Result<String, std::io::Error> {
        std::fs::read_to_string(self.out.join("report.md"))
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            send(-(self.child.id() as i32), libc::SIGKILL);
            let _ = self.child.wait();
        }
        for pid in nodes_of_run(&self.out) {
            send(pid as i32, libc::SIGKILL);
        }
        if let Some(dir) = self.out.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// Waits up to `limit` for every pid to be gone; the ones left.
fn left_after(pids: &[u32], limit: Duration) -> Vec<u32> {
    let t = Instant::now();
    loop {
        let left: Vec<u32> = pids.iter().copied().filter(|p| alive(*p)).collect();
        if left.is_empty() || t.elapsed() > limit {
            return left;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Interrupts a run with `sig` (to the launcher alone, or to its whole process
/// group as Ctrl-C does) and checks what it leaves.
fn interrupt(name: &str, scenario: &str, realtime: bool, sig: i32, group: bool, n: u32) -> TestResult {
    let mut run = Run::start(name, scenario, realtime, n)?;
    let nodes = run.wait_running(Duration::from_millis(1500))?;
    send(if group { -(run.pid() as i32) } else { run.pid() as i32 }, sig);
    let st = run.wait_exit(Duration::from_secs(20))?;
    assert!(left_after(&nodes, Duration::from_secs(1)).is_empty(), "nodes left after the launcher exited");
    assert!(nodes_of_run(&run.out).is_empty());
    written_as_interrupted(&run, st, sig)
}

/// The run exited 1 and its directory holds what was run, marked interrupted by `sig`.
fn written_as_interrupted(run: &Run, st: ExitStatus, sig: i32) -> TestResult {
    let err = run.stderr_text();
    assert_eq!(st.code(), Some(1), "{err}");
    let signame = if sig == libc::SIGTERM { "SIGTERM" } else { "SIGINT" };
    assert!(err.contains(&format!("INTERRUPTED: interrupted by {signame}")), "{err}");
    for f in ["bus.log", "trace.csv", "summary.json", "report.md", "plant.json", "vcu.json"] {
        assert!(run.out.join(f).is_file(), "{f} missing: {err}");
    }
    let s = run.summary()?;
    assert_eq!(s["interrupted"], true, "{s}");
    assert_eq!(s["pass"], false, "{s}");
    assert_eq!(s["scenario_completed"], false, "{s}");
    let why = s["failure"].as_str().unwrap_or_default();
    assert!(why.starts_with(&format!("interrupted by {signame}")), "{s}");
    assert!(s["sim_time_s"].as_f64().unwrap_or(0.0) > 0.5, "{s}");
    let md = run.report_md()?;
    assert!(md.contains("Result: **INTERRUPTED**"), "{md}");
    assert!(md.contains(&format!("Why: interrupted by {signame}")), "{md}");
    assert!(!md.contains("PASS"), "{md}");
    Ok(())
}

/// In process (`--bus mem`, as sweeps and CI suites run): no nodes to stop,
/// the tick loop ends after the tick in hand. range-cltc runs 13 simulated
/// hours, far longer than the signal takes to come.
#[test]
fn ctrl_c_and_sigterm_stop_an_in_process_run_and_write_it_as_interrupted() -> TestResult {
    for (name, sig, group) in [("int-mem", libc::SIGINT, true), ("term-mem", libc::SIGTERM, false)] {
        let mut run = Run::start_on(name, "range-cltc", "mem", false)?;
        run.wait_logged(1_000_000)?;
        send(if group { -(run.pid() as i32) } else { run.pid() as i32 }, sig);
        let st = run.wait_exit(Duration::from_secs(60))?;
        written_as_interrupted(&run, st, sig)?;
        let plant: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.out.join("plant.json"))?)?;
        let signame = if sig == libc::SIGTERM { "SIGTERM" } else { "SIGINT" };
        assert_eq!(plant["exit_reason"], signame, "{plant}");
    }
    Ok(())
}

/// Ctrl-C twice: the second ends evsil at once (by SIGINT's default action),
/// however much of the first's clean stop is left to do.
#[test]
fn a_second_ctrl_c_ends_an_in_process_run_at_once() -> TestResult {
    let mut run = Run::start_on("int-twice", "range-cltc", "mem", false)?;
    // 30 MB of log: writing the partial run's trace and plots takes a while.
    run.wait_logged(30_000_000)?;
    send(-(run.pid() as i32), libc::SIGINT);
    // The tick loop has stopped (the first signal was taken) once the node
    // reports are written; the trace and plots of 30 MB of log follow.
    let t = Instant::now();
    while !run.out.join("plant.json").is_file() && t.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(1));
    }
    send(-(run.pid() as i32), libc::SIGINT);
    let st = run.wait_exit(Duration::from_secs(60))?;
    assert_eq!(std::os::unix::process::ExitStatusExt::signal(&st), Some(libc::SIGINT), "{st}");
    Ok(())
}

/// Ctrl-C during a sweep: the point in hand is written as interrupted, the
/// rest do not start, and the table is still written (exit 1).
#[test]
fn ctrl_c_ends_a_sweep_and_its_table_says_which_points_did_not_run() -> TestResult {
    let dir = scratch("int-sweep")?;
    let out = dir.join("sweep");
    let mut cmd = Command::new(evsil());
    cmd.args([
        "sweep",
        "range-cltc",
        "--set",
        "driver.kp=0.5,1,2",
        "--jobs",
        "1",
        "--keep",
        "summary",
        "--quiet",
    ])
    .arg("--out")
    .arg(&out);
    let mut child = std::os::unix::process::CommandExt::process_group(&mut cmd, 0)
        .current_dir(repo())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    // The first point is running once its directory has its scenario.
    let t = Instant::now();
    let started = || {
        std::fs::read_dir(out.join("points"))
            .map(|d| d.filter_map(Result::ok).any(|e| e.path().join("scenario.toml").is_file()))
            .unwrap_or(false)
    };
    while !started() && t.elapsed() < Duration::from_secs(60) && child.try_wait()?.is_none() {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    send(-(child.id() as i32), libc::SIGINT);
    let o = child.wait_with_output()?;
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    let _cleanup = Cleanup(dir.clone());
    assert_eq!(o.status.code(), Some(1), "{err}");
    let table = std::fs::read_to_string(out.join("sweep.csv"))?;
    let rows: Vec<&str> = table.lines().skip(1).collect();
    assert_eq!(rows.len(), 3, "{table}");
    assert!(rows[0].contains("interrupted by SIGINT at tick"), "the point in hand: {table}");
    for row in &rows[1..] {
        assert!(row.contains("not run: the sweep was interrupted by SIGINT"), "{table}");
    }
    Ok(())
}

/// Removes a test's directory when dropped.
struct Cleanup(PathBuf);

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn sigterm_stops_a_lockstep_run_and_writes_it_as_interrupted() -> TestResult {
    interrupt("term-lockstep", "nedc", false, libc::SIGTERM, false, 1)
}

#[test]
fn ctrl_c_stops_a_lockstep_run_and_writes_it_as_interrupted() -> TestResult {
    interrupt("int-lockstep", "nedc", false, libc::SIGINT, true, 2)
}

#[test]
fn sigterm_stops_a_realtime_run_and_writes_it_as_interrupted() -> TestResult {
    interrupt("term-realtime", "hill-30", true, libc::SIGTERM, false, 3)
}

#[test]
fn sigint_stops_a_realtime_run_and_writes_it_as_interrupted() -> TestResult {
    interrupt("int-realtime", "hill-30", true, libc::SIGINT, false, 4)
}

/// SIGKILL of the launcher: its nodes must not outlive it by more than a few seconds.
fn launcher_killed(name: &str, scenario: &str, realtime: bool, n: u32) -> TestResult {
    let mut run = Run::start(name, scenario, realtime, n)?;
    let nodes = run.wait_running(Duration::from_millis(500))?;
    send(run.pid() as i32, libc::SIGKILL);
    let _ = run.wait_exit(Duration::from_secs(5))?;
    let left = left_after(&nodes, Duration::from_secs(3));
    assert!(left.is_empty(), "nodes {left:?} of {nodes:?} still running 3 s after the launcher was killed");
    assert!(nodes_of_run(&run.out).is_empty(), "{:?}", nodes_of_run(&run.out));
    Ok(())
}

#[test]
fn nodes_die_with_a_killed_launcher_in_lockstep() -> TestResult {
    launcher_killed("kill-launcher-lockstep", "nedc", false, 5)
}

#[test]
fn nodes_die_with_a_killed_launcher_in_real_time() -> TestResult {
    launcher_killed("kill-launcher-realtime", "hill-30", true, 6)
}

#[test]
fn a_killed_node_fails_the_run_and_the_files_say_why() -> TestResult {
    let mut run = Run::start("kill-ecu", "nedc", false, 7)?;
    let nodes = run.wait_running(Duration::from_millis(1000))?;
    let ecu = children(run.pid()).into_iter().find(|(_, c)| c == "evsil-ecu").map(|(p, _)| p);
    let Some(ecu) = ecu else { return Err(format!("no evsil-ecu among {nodes:?}").into()) };
    send(ecu as i32, libc::SIGKILL);
    let st = run.wait_exit(Duration::from_secs(30))?;
    let err = run.stderr_text();
    assert_eq!(st.code(), Some(1), "{err}");
    assert!(err.contains("evsil-ecu was killed by signal 9 (SIGKILL)"), "{err}");
    assert!(left_after(&nodes, Duration::from_secs(1)).is_empty());
    let s = run.summary()?;
    assert_eq!(s["pass"], false, "{s}");
    assert_eq!(s["interrupted"], false, "{s}");
    assert!(s["failure"].as_str().unwrap_or_default().starts_with("evsil-ecu was killed by signal 9"), "{s}");
    let md = run.report_md()?;
    assert!(md.contains("Result: **FAIL**, the run did not complete"), "{md}");
    assert!(md.contains("Why: evsil-ecu was killed by signal 9 (SIGKILL)"), "{md}");
    assert!(!md.contains("PASS"), "{md}");
    Ok(())
}

/// `evsil-plant` in lockstep on a bus of its own, waiting for a peer that never comes.
fn lone_plant(n: u32) -> Result<Command, String> {
    let mut cmd = Command::new(node_exe("evsil-plant")?);
    cmd.args(["--mode", "lockstep", "--bus", &bus(n), "--peer-timeout", "60"])
        .env_remove("EVSIL_LAUNCHER_PID")
        .stdin(Stdio::null())
        .stdout(Stdio::null());
    Ok(cmd)
}

#[test]
fn a_node_whose_launcher_is_already_gone_stops_at_once() -> TestResult {
    // The launcher's pid is not this node's parent: it died before the node
    // could tie itself to it.
    let t = Instant::now();
    let out = lone_plant(8)?.env("EVSIL_LAUNCHER_PID", "999999999").stderr(Stdio::piped()).output()?;
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("the launcher (pid 999999999) is gone"), "{err}");
    assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
    Ok(())
}

#[test]
fn a_node_started_by_hand_is_not_tied_to_its_parent() -> TestResult {
    // A shell starts the plant in the background and exits at once, as
    // `evsil-plant ... &` in a script does: the plant carries on.
    let plant = node_exe("evsil-plant")?;
    let script = format!(
        "'{}' --mode lockstep --bus {} --peer-timeout 60 >/dev/null 2>&1 </dev/null & echo $!",
        plant.display(),
        bus(9)
    );
    let out = Command::new("sh").args(["-c", &script]).env_remove("EVSIL_LAUNCHER_PID").output()?;
    let pid: u32 = String::from_utf8_lossy(&out.stdout).trim().parse()?;
    std::thread::sleep(Duration::from_millis(1500));
    let was_alive = alive(pid);
    send(pid as i32, libc::SIGKILL);
    assert!(was_alive, "the plant started by hand stopped when its parent shell exited");
    // And the same through a parent that names itself as launcher: it goes with it.
    let script = format!(
        "EVSIL_LAUNCHER_PID=$$ '{}' --mode lockstep --bus {} --peer-timeout 60 >/dev/null 2>&1 </dev/null & \
         echo $!; sleep 0.5",
        plant.display(),
        bus(10)
    );
    let out = Command::new("sh").args(["-c", &script]).output()?;
    let pid: u32 = String::from_utf8_lossy(&out.stdout).trim().parse()?;
    let left = left_after(&[pid], Duration::from_secs(3));
    for p in &left {
        send(*p as i32, libc::SIGKILL);
    }
    assert!(left.is_empty(), "a node outlived the parent that named itself its launcher");
    Ok(())
}

/// A second run on a bus another run is ticking on is refused before it
/// writes anything (both would be ruined: the same IDs, and for one scenario
/// the same session); the first runs on untouched.
#[test]
fn a_second_run_on_a_busy_bus_is_refused() -> TestResult {
    let mut first = Run::start("busy-first", "accel-50", true, 40)?;
    first.wait_running(Duration::from_millis(200))?;
    let second = Run::start_on("busy-second", "accel-50", &bus(40), true);
    let mut second = second?;
    let st = second.wait_exit(Duration::from_secs(30))?;
    assert_eq!(st.code(), Some(2), "{}", second.stderr_text());
    assert!(second.stderr_text().contains("another run is on it"), "{}", second.stderr_text());
    assert!(!second.out.exists(), "a refused run leaves nothing behind");
    let st = first.wait_exit(Duration::from_secs(60))?;
    assert!(st.code() == Some(0) || st.code() == Some(1), "{st}: {}", first.stderr_text());
    assert!(first.summary()?["failure"].is_null(), "{}", first.stderr_text());
    Ok(())
}

/// A VCU program that is a wrapper (a shell script starting a helper of its
/// own, then the controller): what it started stops with the run, whether
/// the run ends at the scenario's end or is stopped, as the nodes do.
#[test]
fn what_a_wrapper_program_started_stops_with_the_run() -> TestResult {
    let python = repo().join(".venv/bin/python");
    if !python.is_file() {
        eprintln!("skipped: no .venv (scripts/setup.sh) for the Python example VCU");
        return Ok(());
    }
    node_exe("evsil-plant")?;
    for (n, stop) in [(40, false), (41, true)] {
        let dir = scratch(&format!("wrapper-{n}"))?;
        let pidfile = dir.join("helper.pid");
        let script = dir.join("vcu.sh");
        std::fs::write(
            &script,
            format!(
                "#!/bin/sh\nsleep 300 &\necho $! > '{}'\nexec '{}' '{}'\n",
                pidfile.display(),
                python.display(),
                repo().join("examples/vcu-python/vcu.py").display()
            ),
        )?;
        std::fs::set_permissions(&script, std::os::unix::fs::PermissionsExt::from_mode(0o755))?;
        let mut cmd = Command::new(evsil());
        cmd.args(["run", "accel-50", "--set", "duration=3", "--quiet", "--bus", &bus(n), "--vcu"])
            .arg(&script)
            .arg("--out")
            .arg(dir.join("run"));
        let mut child = std::os::unix::process::CommandExt::process_group(&mut cmd, 0)
            .current_dir(repo())
            .env_remove("EVSIL_BUS")
            .env_remove("EVSIL_LAUNCHER_PID")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?;
        let t = Instant::now();
        while !pidfile.is_file() && t.elapsed() < Duration::from_secs(30) {
            std::thread::sleep(Duration::from_millis(20));
        }
        let helper: u32 = std::fs::read_to_string(&pidfile)?.trim().parse()?;
        if stop {
            send(child.id() as i32, libc::SIGTERM);
        }
        let st = child.wait()?;
        assert!(st.code().is_some(), "evsil run ended by itself: {st:?}");
        let left = left_after(&[helper], Duration::from_secs(5));
        if !left.is_empty() {
            send(helper as i32, libc::SIGKILL);
        }
        assert!(left.is_empty(), "the wrapper's helper {helper} outlived the run (stopped: {stop})");
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}
