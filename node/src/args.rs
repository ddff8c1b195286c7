//! Command-line options every node process shares.

use crate::protocol::Role;
use std::path::PathBuf;
use std::time::Duration;

pub use crate::mode::Mode;

/// The longest `--max-time`, s: the longest run there is, 10 days of
/// simulated time (the same bound as a scenario's duration and a drive
/// cycle's end). Beyond it `Duration::from_secs_f64` would overflow anyway.
pub const MAX_TIME_S: f64 = evsil_dbc::MAX_RUN_S;

/// `--phase-us` must stay below this: one tick period, us (a larger phase
/// would be the next tick's slot).
pub const PHASE_US_END: u64 = 10_000;

/// `--max-time`'s parser: a number of seconds, checked by [`check_max_time`].
fn max_time_arg(s: &str) -> Result<f64, String> {
    let t: f64 = s.trim().parse().map_err(|_| format!("expected a number of seconds, got {s:?}"))?;
    check_max_time(t)
}

/// A `--max-time` in seconds: positive, finite and at most [`MAX_TIME_S`]
/// (0, a negative number or NaN once meant "no limit" without a word; leave
/// the option out for that).
pub fn check_max_time(t: f64) -> Result<f64, String> {
    if t.is_finite() && t > 0.0 && t <= MAX_TIME_S {
        Ok(t)
    } else {
        Err(format!(
            "must be a number of seconds above 0 and at most {MAX_TIME_S:.0} (10 days, the longest run), \
             got {t}; leave --max-time out for no limit"
        ))
    }
}

/// A node process runs in lockstep or real time (in process is `evsil run --bus mem`).
fn process_mode(s: &str) -> Result<Mode, String> {
    match s.parse::<Mode>() {
        Ok(Mode::Mem) => {
            Err("a node process runs in lockstep or realtime (mem is `evsil run --bus mem`)".into())
        }
        Ok(m) => Ok(m),
        Err(e) => Err(e.to_string()),
    }
}

/// Options of the shell (bus, mode, timing, report).
#[derive(Debug, Clone, clap::Args)]
pub struct ShellArgs {
    /// Bus URL: socketcan:IFACE, udp, udp:GROUP:PORT, udp+batch:GROUP:PORT, auto (vcan0 if it
    /// exists, else udp).
    #[arg(long, default_value = "auto", env = "EVSIL_BUS")]
    pub bus: String,
    /// Lockstep (virtual time, as fast as possible) or real time (10 ms of wall-clock time per tick).
    #[arg(long, default_value = "lockstep", value_parser = process_mode)]
    pub mode: Mode,
    /// Shorthand for --mode realtime.
    #[arg(long)]
    pub realtime: bool,
    /// Real time: CLOCK_MONOTONIC instant of tick 0, in ns (the launcher gives both
    /// processes the same one so their tick grids align). At most 60 s ahead; a node started
    /// after it joins the grid at the current tick (a restart), unless --max-time is over by
    /// then. Default: 100 ms after start.
    #[arg(long)]
    pub start_at_ns: Option<u64>,
    /// Real time: once the bus is open, print `ready` on stdout and read the start
    /// instant (CLOCK_MONOTONIC ns) from stdin (how `evsil run` starts both nodes together).
    #[arg(long, conflicts_with = "start_at_ns")]
    pub wait_start: bool,
    /// Real time: this node ticks this many microseconds after the grid (default: plant 0, VCU 5000,
    /// so the VCU answers the plant's frames of the same tick, as in lockstep).
    /// 0 to 9999.
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..PHASE_US_END))]
    pub phase_us: Option<u64>,
    /// Real time: ask for SCHED_FIFO and mlockall (reported, not fatal, when refused).
    #[arg(long)]
    pub rt: bool,
    /// SCHED_FIFO priority with --rt, 1..=99.
    #[arg(long, default_value_t = 50, requires = "rt", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: i32,
    /// Write the exit report (JSON) to this file.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Stop after this much scenario time, s, above 0 and at most 864000 (10 days) (a safety net;
    /// the scenario normally ends the run). Without it: no limit.
    #[arg(long, value_parser = max_time_arg)]
    pub max_time: Option<f64>,
    /// Lockstep, plant: run at most this many ticks ahead of the launcher's recorder
    /// (SIL_RecorderAck); `evsil run` sets it. Without it no recorder takes part.
    #[arg(long)]
    pub recorder_window: Option<u32>,
    /// The run's session (hex): protocol frames of another session are foreign and ignored.
    /// `evsil run` gives both nodes the same one; nodes started by hand agree on the default.
    #[arg(long, default_value = "0", value_parser = str::parse::<crate::protocol::Session>)]
    pub session: crate::protocol::Session,
    /// Lockstep: give up when the peer has not answered for this long, s.
    #[arg(long, default_value_t = 10.0)]
    pub peer_timeout: f64,
    /// Lockstep, VCU: take diagnostic requests (0x7E0, 0x7DF) from a tester,
    /// a sender outside the run (by default they are foreign, so a lockstep
    /// run stays a pure function of its scenario). `EVSIL_LOCKSTEP_TESTER=1`
    /// sets it through `evsil run`.
    #[arg(long, env = "EVSIL_LOCKSTEP_TESTER", value_parser = clap::builder::FalseyValueParser::new())]
    pub lockstep_tester: bool,
    /// Lockstep: poll the bus this long, us, for the peer's frames before sleeping on it (the
    /// CPU is yielded between polls); 0 sleeps at once. Polling saves each tick two wake-ups
    /// and context switches. Default: 200 on a UDP bus, 0 on SocketCAN (see
    /// `lockstep::spin_for`). `EVSIL_LOCKSTEP_SPIN_US` sets it through `evsil run`.
    #[arg(long, env = "EVSIL_LOCKSTEP_SPIN_US")]
    pub lockstep_spin_us: Option<u64>,
}

impl ShellArgs {
    /// The effective mode (--realtime wins).
    pub fn mode(&self) -> Mode {
        if self.realtime {
            Mode::Realtime
        } else {
            self.mode
        }
    }

    /// `--max-time` as a duration (`None`: no limit). The parser checked it;
    /// checked again for `ShellArgs` built by hand, so a bad value is an
    /// error, never a panic or a silent "no limit".
    pub fn max_time_limit(&self) -> Result<Option<Duration>, String> {
        self.max_time
            .map(|t| check_max_time(t).map(Duration::from_secs_f64).map_err(|e| format!("--max-time {e}")))
            .transpose()
    }

    /// This node's offset from the real-time tick grid: `--phase-us`, else
    /// 0 for the plant and 5 ms for the VCU (it then answers the plant's frames
    /// of the same tick). Checked again for `ShellArgs` built by hand.
    pub fn phase(&self, role: Role) -> Result<Duration, String> {
        let us = self.phase_us.unwrap_or(match role {
            Role::Master => 0,
            Role::Follower => 5_000,
        });
        if us >= PHASE_US_END {
            return Err(format!("--phase-us must be 0 to {}, got {us}", PHASE_US_END - 1));
        }
        Ok(Duration::from_micros(us))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    /// A node's command line: the shell's options only.
    #[derive(clap::Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        shell: ShellArgs,
    }

    /// The usage error `args` give, as clap prints it (panics if they parse).
    fn refused(args: &[&str]) -> String {
        match Cli::try_parse_from(std::iter::once("node").chain(args.iter().copied())) {
            Ok(c) => panic!("{args:?} were taken: {c:?}"),
            Err(e) => {
                assert_eq!(e.exit_code(), 2, "{args:?}: not a usage error: {e}");
                e.to_string()
            }
        }
    }

    fn parsed(args: &[&str]) -> ShellArgs {
        match Cli::try_parse_from(std::iter::once("node").chain(args.iter().copied())) {
            Ok(c) => c.shell,
            Err(e) => panic!("{args:?} were refused: {e}"),
        }
    }

    #[test]
    fn a_max_time_that_is_no_duration_is_a_usage_error_naming_the_flag() {
        // 0, negative and NaN once meant "no limit"; 1e20 panicked in Duration::from_secs_f64.
        for bad in ["0", "-1", "NaN", "inf", "1e20", "864000.5", "ten"] {
            let e = refused(&[&format!("--max-time={bad}")]);
            assert!(e.contains("--max-time"), "{bad}: {e}");
        }
        let e = refused(&["--max-time=1e20"]);
        assert!(e.contains("at most 864000 (10 days"), "{e}");
        assert_eq!(parsed(&["--max-time", "864000"]).max_time, Some(864_000.0));
        assert_eq!(parsed(&["--max-time", "0.5"]).max_time_limit(), Ok(Some(Duration::from_millis(500))));
        assert_eq!(parsed(&[]).max_time_limit(), Ok(None));
    }

    #[test]
    fn a_max_time_set_by_hand_is_checked_too() {
        let mut a = parsed(&[]);
        a.max_time = Some(1e20);
        assert!(a.max_time_limit().is_err_and(|e| e.starts_with("--max-time must be")));
        a.max_time = Some(0.0);
        assert!(a.max_time_limit().is_err());
    }

    #[test]
    fn a_phase_of_a_period_or_more_is_a_usage_error_not_clamped() {
        let e = refused(&["--phase-us", "10000"]);
        assert!(e.contains("--phase-us"), "{e}");
        assert_eq!(parsed(&["--phase-us", "9999"]).phase(Role::Master), Ok(Duration::from_micros(9_999)));
        assert_eq!(parsed(&[]).phase(Role::Follower), Ok(Duration::from_millis(5)));
        assert_eq!(parsed(&[]).phase(Role::Master), Ok(Duration::ZERO));
        let mut a = parsed(&[]);
        a.phase_us = Some(20_000);
        assert!(a.phase(Role::Master).is_err());
    }

    #[test]
    fn a_priority_sched_fifo_refuses_or_one_without_rt_is_a_usage_error() {
        for bad in [&["--rt", "--rt-priority", "0"][..], &["--rt", "--rt-priority", "100"]] {
            let e = refused(bad);
            assert!(e.contains("--rt-priority"), "{bad:?}: {e}");
        }
        let e = refused(&["--rt-priority", "10"]);
        assert!(e.contains("--rt"), "{e}");
        assert_eq!(parsed(&["--rt", "--rt-priority", "99"]).rt_priority, 99);
        assert_eq!(parsed(&[]).rt_priority, 50);
    }
}
