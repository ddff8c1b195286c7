//! Command-line options every node process shares.

use std::path::PathBuf;

pub use crate::mode::Mode;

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
    #[arg(long)]
    pub phase_us: Option<u64>,
    /// Real time: ask for SCHED_FIFO and mlockall (reported, not fatal, when refused).
    #[arg(long)]
    pub rt: bool,
    /// SCHED_FIFO priority with --rt.
    #[arg(long, default_value_t = 50)]
    pub rt_priority: i32,
    /// Write the exit report (JSON) to this file.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Stop after this much scenario time, s (a safety net; the scenario normally ends the run).
    #[arg(long)]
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
}
