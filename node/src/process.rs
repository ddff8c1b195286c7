//! The body of a node process: open the bus its URL names, run the node in
//! the chosen mode, write the exit report.

use crate::args::{Mode, ShellArgs};
use crate::protocol::Role;
use crate::report::NodeReport;
use crate::{lockstep, realtime, ShellError};
use evsil_bus::{Bus, BusUrl, IdFilter, OpenOptions};
use evsil_dbc::msg::{defs, MESSAGES};
use evsil_dbc::Node;
use std::process::ExitCode;
use std::time::Duration;

/// Receive filters for a node: every message of the DBC that it does not
/// send itself, except the recorder's flow control, which only the plant
/// reads (SocketCAN applies them in the kernel, CAN_RAW_FILTER); and the
/// diagnostic IDs (not in the DBC, see `evsil_dbc::isotp`): a tester's
/// requests for the VCU, the VCU's responses for the plant (in lockstep
/// they are frames of the VCU's tick, which the plant's gate counts).
pub fn filters_for(role: Role) -> Vec<IdFilter> {
    let own = role.side();
    let diag: &[evsil_dbc::CanId] = match role {
        Role::Follower => &[evsil_dbc::isotp::REQUEST_ID, evsil_dbc::isotp::FUNCTIONAL_ID],
        Role::Master => &[evsil_dbc::isotp::RESPONSE_ID],
    };
    MESSAGES
        .iter()
        .filter(|d| evsil_dbc::network::Side::of_message(d) != Some(own))
        .filter(|d| role == Role::Master || d.id != defs::SIL_RECORDER_ACK.id)
        .map(|d| IdFilter::exact(d.id))
        .chain(diag.iter().map(|id| IdFilter::exact(*id)))
        .collect()
}

/// Runs `node` as a process of the bench, as `args` say. On success or
/// failure the report goes to `args.report` if given.
pub fn run_process<N: Node>(node: &mut N, role: Role, args: &ShellArgs) -> Result<NodeReport, ShellError> {
    let result = run_inner(node, role, args);
    let report = match &result {
        Ok(r) => Some(r),
        Err(ShellError::Failed { report, .. }) => Some(report.as_ref()),
        Err(_) => None,
    };
    if let (Some(path), Some(r)) = (&args.report, report) {
        if let Err(e) = r.write(path) {
            tracing::error!("cannot write the report {}: {e}", path.display());
        }
    }
    result
}

fn run_inner<N: Node>(node: &mut N, role: Role, args: &ShellArgs) -> Result<NodeReport, ShellError> {
    die_with_launcher()?;
    // Resolved here (`auto`: vcan0 if there, else UDP), so that what depends
    // on the transport (the lockstep poll, `lockstep::spin_for`) sees the real one.
    let url: BusUrl = args.bus.parse::<BusUrl>().map_err(ShellError::Bus)?.resolve();
    let rt = crate::runtime()?;
    // A node's own frames looped back by UDP multicast are dropped in the
    // kernel: fewer wake-ups and copies per tick (see OpenOptions).
    let opts =
        OpenOptions { filters: filters_for(role), drop_own_echoes_in_kernel: true, ..OpenOptions::default() };
    let bus = {
        let _guard = rt.enter();
        Bus::open_with(&url, &opts).map_err(ShellError::Bus)?
    };
    let description = bus.description().to_string();
    tracing::info!(node = node.name(), bus = %description, mode = args.mode().name(), "starting");
    let (tx, mut rx) = bus.split();
    let max_time = args.max_time_limit().map_err(ShellError::Args)?;
    match args.mode() {
        // The argument parser refuses it; a caller building ShellArgs by hand gets this.
        Mode::Mem => Err(ShellError::Runtime("a node process runs in lockstep or realtime, not mem".into())),
        Mode::Lockstep => {
            let cfg = lockstep::LockstepConfig {
                role,
                peer_timeout: Duration::from_secs_f64(args.peer_timeout.clamp(0.1, 3600.0)),
                max_time,
                bus: description,
                recorder_window: if role == Role::Master { args.recorder_window } else { None },
                session: args.session,
                accept_testers: args.lockstep_tester,
                // At most a second (the waits cut it to their grace and timeout).
                spin: match args.lockstep_spin_us {
                    Some(us) => Duration::from_micros(us.min(1_000_000)),
                    None => lockstep::spin_for(&url),
                },
            };
            lockstep::run(node, &tx, &mut rx, &cfg, &rt)
        }
        Mode::Realtime => {
            let start_at_ns = if args.wait_start {
                wait_for_start()?
            } else {
                args.start_at_ns.unwrap_or_else(|| crate::clock::monotonic_ns() + 100_000_000)
            };
            let cfg = realtime::RealtimeConfig {
                role,
                start_at_ns,
                phase: args.phase(role).map_err(ShellError::Args)?,
                rt_priority: args.rt.then_some(args.rt_priority),
                max_time,
                bus: description,
                stop: None,
                session: args.session,
            };
            realtime::run(node, &tx, rx, &cfg, rt)
        }
    }
}

/// The environment variable in which `evsil run` gives the nodes it starts
/// its own pid.
pub const LAUNCHER_PID_ENV: &str = "EVSIL_LAUNCHER_PID";

/// A node started by `evsil run` (which sets [`LAUNCHER_PID_ENV`]) dies with
/// it, even when the launcher is SIGKILLed: the kernel sends this process
/// SIGTERM when its parent goes (`PR_SET_PDEATHSIG`), and the node stops as on
/// any SIGTERM, within a tick in real time and at once in lockstep. If the
/// launcher died before the request was made (the parent is no longer the pid
/// it gave), the node gives up at once. A node started by hand, without the
/// variable, is left alone.
///
/// The kernel ties the death signal to the thread that forked the child: the
/// launcher must start nodes from a thread that outlives them (it does: the
/// one that supervises and stops them).
pub fn die_with_launcher() -> Result<(), ShellError> {
    let Some(raw) = std::env::var_os(LAUNCHER_PID_ENV) else { return Ok(()) };
    let Some(launcher) = raw.to_str().and_then(|s| s.trim().parse::<u32>().ok()).filter(|p| *p > 1) else {
        tracing::warn!("{LAUNCHER_PID_ENV}={raw:?} is not a process id: not tied to a launcher");
        return Ok(());
    };
    // SAFETY: prctl(PR_SET_PDEATHSIG, sig) only sets this process's parent-death
    // signal; the trailing arguments are unused and passed as 0.
    let rc = unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong, 0, 0, 0) };
    if rc != 0 {
        tracing::warn!(
            "cannot ask to die with the launcher (PR_SET_PDEATHSIG): {}",
            std::io::Error::last_os_error()
        );
    }
    // Checked after the request: a launcher that dies from here on sends the signal.
    let parent = std::os::unix::process::parent_id();
    if parent != launcher {
        return Err(ShellError::LauncherGone { launcher, parent });
    }
    Ok(())
}

/// `--wait-start`: says `ready` on stdout once the bus is open, then reads the
/// start instant (CLOCK_MONOTONIC ns) from stdin. The launcher hands it out
/// only when every node is ready, so no node starts late however slowly the
/// machine brings processes up.
fn wait_for_start() -> Result<u64, ShellError> {
    use std::io::{BufRead, Write};
    let mut out = std::io::stdout();
    writeln!(out, "ready")
        .and_then(|_| out.flush())
        .map_err(|e| ShellError::Start(format!("stdout: {e}")))?;
    let mut line = String::new();
    std::io::stdin().lock().read_line(&mut line).map_err(|e| ShellError::Start(format!("stdin: {e}")))?;
    line.trim().parse().map_err(|_| {
        ShellError::Start(format!(
            "expected the start instant (CLOCK_MONOTONIC ns) on stdin, got {:?}",
            line.trim()
        ))
    })
}

/// Logging for a node process: `RUST_LOG` (default `warn`) to stderr through a
/// background writer, so a warning written inside a tick never delays the
/// tick's frames. Keep the guard alive until exit: dropping it flushes.
pub fn init_logging() -> Option<tracing_appender::non_blocking::WorkerGuard> {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    // Colours only for a terminal: a node launched by `evsil run` writes to
    // its log file, whose last words go into summary.json and report.md.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let (writer, guard) = tracing_appender::non_blocking(std::io::stderr());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(ansi)
        .try_init()
        .ok()
        .map(|_| guard)
}

/// Parses a node process's command line; on `--help`/`--version` or a usage
/// error, the exit code to leave with (0 and 2).
pub fn parse_args<A: clap::Parser>() -> Result<A, ExitCode> {
    A::try_parse().map_err(|e| {
        let _ = e.print();
        if e.use_stderr() {
            ExitCode::from(2)
        } else {
            ExitCode::SUCCESS
        }
    })
}

/// Prints the outcome of [`run_process`] for `exe` and gives its exit code:
/// 0 the scenario ended normally, 1 the run failed part-way, 2 set-up errors.
pub fn finish(exe: &str, result: Result<NodeReport, ShellError>) -> ExitCode {
    match result {
        Ok(r) => {
            eprintln!(
                "{exe}: {} ticks ({:.2} s), {} frames sent, {} received, {} rejected by E2E ({})",
                r.ticks, r.sim_time_s, r.frames_sent, r.frames_received, r.e2e_rejected, r.exit_reason
            );
            ExitCode::SUCCESS
        }
        Err(ShellError::Failed { error, report }) => {
            eprintln!("{exe}: {error} (after {} ticks)", report.ticks);
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("{exe}: {e}");
            ExitCode::from(2)
        }
    }
}
