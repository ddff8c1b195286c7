//! Starting, watching and stopping the node processes.
//!
//! `evsil run` starts `evsil-plant` and `evsil-ecu` as separate processes. If
//! one of them dies, the other is stopped (SIGTERM, then SIGKILL) and the
//! run says which one died and why, with the tail of its log.
//!
//! Each node (evsil's own, or a program of the user's) runs in a process
//! group of its own and gets SIGTERM when the launcher dies
//! (PR_SET_PDEATHSIG): stopping a node signals its group, so a wrapper's
//! children stop with it, and whatever a node left in its group when it
//! ended is stopped with the run.

use crate::{RunError, SiblingNotFound};
use evsil_node::process::LAUNCHER_PID_ENV;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Finds a sibling executable (`evsil-plant`, `evsil-ecu`): next to this
/// executable first (the cargo target folder), then on PATH.
pub fn sibling(name: &str) -> Result<PathBuf, SiblingNotFound> {
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            let p = dir.join(name);
            if p.is_file() {
                return Ok(p);
            }
        }
    }
    if let Some(path) = std::env::var_os("PATH") {
        for dir in std::env::split_paths(&path) {
            let p = dir.join(name);
            if p.is_file() {
                return Ok(p);
            }
        }
    }
    Err(SiblingNotFound { name: name.to_string() })
}

/// "evsil-ecu" or "evsil-plant".
fn default_label(name: &str) -> String {
    if name == "vcu" {
        "evsil-ecu".into()
    } else {
        "evsil-plant".into()
    }
}

/// A running node process.
pub struct Proc {
    /// "plant" or "vcu".
    pub name: &'static str,
    /// How messages name it ("evsil-ecu", "the VCU program `./vcu`").
    pub label: String,
    child: Child,
    /// Its stderr log.
    pub log: PathBuf,
    /// Its exit report (JSON), once written.
    pub report: PathBuf,
    status: Option<ExitStatus>,
    /// `--wait-start`: the first line of its stdout arrives here.
    ready: Option<std::sync::mpsc::Receiver<String>>,
}

/// What to start for one side.
#[derive(Debug, Clone)]
pub struct LaunchSpec {
    /// "plant" or "vcu".
    pub name: &'static str,
    /// How messages name it: "evsil-ecu", "the VCU program `./vcu`".
    pub label: String,
    /// The program.
    pub program: PathBuf,
    /// Its arguments.
    pub args: Vec<String>,
    /// Environment variables added to this process's.
    pub env: Vec<(String, String)>,
    /// Its stderr (and stdout) log.
    pub log: PathBuf,
    /// Its exit report (JSON), if it writes one.
    pub report: PathBuf,
    /// `--wait-start`: it says `ready` on stdout and then reads the start
    /// instant from stdin ([`Proc::wait_ready`], [`Proc::release`]).
    pub handshake: bool,
}

impl Proc {
    /// Starts `exe args...` with stderr (and stdout) to `log`.
    pub fn start(
        name: &'static str,
        exe: &Path,
        args: &[String],
        log: PathBuf,
        report: PathBuf,
    ) -> Result<Self, RunError> {
        Self::spawn(&LaunchSpec {
            name,
            label: default_label(name),
            program: exe.to_path_buf(),
            args: args.to_vec(),
            env: Vec::new(),
            log,
            report,
            handshake: false,
        })
    }

    /// Starts a node that was given `--wait-start`: it says `ready` on stdout
    /// and then waits for the start instant on stdin ([`Proc::wait_ready`],
    /// [`Proc::release`]).
    pub fn start_waiting(
        name: &'static str,
        exe: &Path,
        args: &[String],
        log: PathBuf,
        report: PathBuf,
    ) -> Result<Self, RunError> {
        Self::spawn(&LaunchSpec {
            name,
            label: default_label(name),
            program: exe.to_path_buf(),
            args: args.to_vec(),
            env: Vec::new(),
            log,
            report,
            handshake: true,
        })
    }

    /// Starts what `spec` says.
    pub fn spawn(spec: &LaunchSpec) -> Result<Self, RunError> {
        let (name, log, report, handshake) =
            (spec.name, spec.log.clone(), spec.report.clone(), spec.handshake);
        let f =
            std::fs::File::create(&log).map_err(|source| RunError::Create { path: log.clone(), source })?;
        let f2 = f.try_clone().map_err(|source| RunError::Reopen { path: log.clone(), source })?;
        let mut cmd = Command::new(&spec.program);
        // The node dies with this process, even a SIGKILLed one (see
        // evsil_node::process::die_with_launcher).
        cmd.args(&spec.args)
            .envs(spec.env.iter().map(|(k, v)| (k, v)))
            .stderr(Stdio::from(f))
            .env(LAUNCHER_PID_ENV, std::process::id().to_string());
        // Every node in a process group of its own, tied to this process: a
        // program of the user's may be a wrapper (a shell script, `python
        // vcu.py` behind `sh -c`) whose children the group signal reaches
        // when the run stops it; and the death signal stops it when this
        // process is killed outright (SIGKILL leaves no time to stop anything).
        let launcher = std::process::id();
        // SAFETY: runs in the forked child before exec: setpgid, prctl and
        // getppid are async-signal-safe, and nothing else is touched.
        unsafe {
            cmd.pre_exec(move || {
                libc::setpgid(0, 0);
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                // The launcher may have died before the prctl: then no signal comes.
                if libc::getppid() as u32 != launcher {
                    return Err(std::io::Error::other("the launcher exited while starting the node"));
                }
                Ok(())
            });
        }
        if handshake {
            cmd.stdin(Stdio::piped()).stdout(Stdio::piped());
        } else {
            cmd.stdin(Stdio::null()).stdout(Stdio::from(f2.try_clone().map_err(RunError::ReopenLog)?));
        }
        let mut child = cmd.spawn().map_err(|source| RunError::NodeNotStarted {
            label: spec.label.clone(),
            program: spec.program.clone(),
            hint: crate::error::start_hint(&spec.program, &source),
            source,
        })?;
        let ready = match child.stdout.take() {
            Some(out) if handshake => {
                let (tx, rx) = std::sync::mpsc::channel();
                // The first line is the handshake; anything after it goes to the log,
                // so the child never blocks on a full pipe.
                std::thread::spawn(move || {
                    use std::io::{BufRead, Write};
                    let mut lines = std::io::BufReader::new(out).lines();
                    if let Some(Ok(first)) = lines.next() {
                        let _ = tx.send(first);
                    }
                    let mut log = f2;
                    for line in lines.map_while(Result::ok) {
                        let _ = writeln!(log, "{line}");
                    }
                });
                Some(rx)
            }
            _ => None,
        };
        Ok(Self { name, label: spec.label.clone(), child, log, report, status: None, ready })
    }

    /// Waits until a `--wait-start` node says it is ready (its bus is open).
    pub fn wait_ready(&mut self, timeout: Duration) -> Result<(), RunError> {
        let Some(rx) = self.ready.take() else { return Ok(()) };
        let started = Instant::now();
        loop {
            match rx.recv_timeout(Duration::from_millis(50)) {
                Ok(line) if line.trim() == "ready" => return Ok(()),
                Ok(line) => return Err(RunError::NodeNotReadyLine { label: self.label.clone(), line }),
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                    let how = self.describe_exit_now();
                    return Err(RunError::NodeDiedBeforeReady {
                        label: self.label.clone(),
                        how,
                        tail: self.tail_note(),
                    });
                }
            }
            if self.exited() {
                let how = self.describe_exit();
                return Err(RunError::NodeDiedBeforeReady {
                    label: self.label.clone(),
                    how,
                    tail: self.tail_note(),
                });
            }
            if started.elapsed() > timeout {
                return Err(RunError::NodeNotReady {
                    label: self.label.clone(),
                    timeout_s: timeout.as_secs(),
                });
            }
        }
    }

    /// Hands a waiting node its start instant (CLOCK_MONOTONIC ns).
    pub fn release(&mut self, start_at_ns: u64) -> Result<(), RunError> {
        use std::io::Write;
        if let Some(mut stdin) = self.child.stdin.take() {
            writeln!(stdin, "{start_at_ns}")
                .map_err(|source| RunError::NodeNotReleased { label: self.label.clone(), source })?;
        }
        Ok(())
    }

    /// `plant` or `ecu`, as in the executable's name.
    pub fn exe_name(&self) -> &'static str {
        if self.name == "vcu" {
            "ecu"
        } else {
            "plant"
        }
    }

    /// How it ended, after giving a closing pipe's process a moment to exit.
    fn describe_exit_now(&mut self) -> String {
        let t = Instant::now();
        while !self.exited() && t.elapsed() < Duration::from_millis(500) {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.describe_exit()
    }

    /// "; its last words (log): ..." for messages, or nothing.
    pub fn tail_note(&self) -> String {
        let tail = self.log_tail(5);
        if tail.trim().is_empty() {
            String::new()
        } else {
            format!("; its last words ({}):\n{}", self.log.display(), tail)
        }
    }

    /// "LABEL exited with status 1; its last words (...): ...", for messages.
    pub fn account(&mut self) -> String {
        let how = self.describe_exit();
        format!("{} {how}{}", self.label, self.tail_note())
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The exit status, if it has exited (non-blocking).
    pub fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            if let Ok(Some(st)) = self.child.try_wait() {
                self.status = Some(st);
            }
        }
        self.status
    }

    /// True once exited.
    pub fn exited(&mut self) -> bool {
        self.poll().is_some()
    }

    /// Sends a signal (SIGTERM to ask it to stop) to its process group: the
    /// program and whatever it started (a wrapper's children).
    pub fn signal(&self, sig: i32) {
        if self.status.is_none() {
            let pid = self.child.id() as libc::pid_t;
            // SAFETY: kill(2) on our own child's process group (it is its
            // leader, see `spawn`), else on the child alone.
            unsafe {
                if libc::kill(-pid, sig) != 0 {
                    libc::kill(pid, sig);
                }
            }
        }
    }

    /// Asks it to stop, then kills it after `grace`.
    pub fn stop(&mut self, grace: Duration) {
        if self.exited() {
            return;
        }
        self.signal(libc::SIGTERM);
        let t = Instant::now();
        while t.elapsed() < grace {
            if self.exited() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.kill();
    }

    /// Kills it (SIGKILL) and reaps it.
    fn kill(&mut self) {
        if self.exited() {
            return;
        }
        self.signal(libc::SIGKILL);
        let _ = self.child.kill();
        if let Ok(st) = self.child.wait() {
            self.status = Some(st);
        }
    }

    /// A description of how it ended, for messages.
    pub fn describe_exit(&mut self) -> String {
        match self.poll() {
            None => "still running".into(),
            Some(st) => describe_status(st),
        }
    }

    /// The last `n` lines of its log.
    pub fn log_tail(&self, n: usize) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(n)..].join("\n")
    }
}

/// Stops them all together: SIGTERM to each one still running, then SIGKILL
/// to whichever has not exited after `grace`.
pub fn stop_all(procs: &mut [&mut Proc], grace: Duration) {
    for p in procs.iter_mut() {
        if !p.exited() {
            p.signal(libc::SIGTERM);
        }
    }
    let t = Instant::now();
    while t.elapsed() < grace && !procs.iter_mut().all(|p| p.exited()) {
        std::thread::sleep(Duration::from_millis(10));
    }
    for p in procs.iter_mut() {
        if !p.exited() {
            tracing::warn!(pid = p.pid(), "{} did not stop within {grace:?}: killing it", p.label);
            p.kill();
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.stop(Duration::from_millis(500));
        // What it left behind in its group (a wrapper that exited, its
        // children still running) goes with the run. The group outlives its
        // leader while a member lives, so its id is still this one's.
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: kill(2) on the process group our child led; ESRCH when empty.
        unsafe {
            libc::kill(-pid, libc::SIGTERM);
        }
    }
}

/// "exited with status 3", "was killed by signal 9 (SIGKILL)".
pub fn describe_status(st: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    if let Some(code) = st.code() {
        format!("exited with status {code}")
    } else if let Some(sig) = st.signal() {
        format!("was killed by signal {sig} ({})", signal_name(sig))
    } else {
        "ended".into()
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGHUP => "SIGHUP",
        libc::SIGPIPE => "SIGPIPE",
        _ => "signal",
    }
}
