//! One module per subcommand: each has `Args` (clap) and `run(Args)`.

pub mod codec;
pub mod compare;
pub mod cycles;
pub mod dump;
pub mod fmu;
pub mod network;
pub mod replay;
pub mod run;
pub mod scenarios;
pub mod send;
pub mod sweep;
pub mod tickprobe;
pub mod validate;

/// `--keep`, as `evsil run` and `evsil sweep` take it.
#[derive(clap::Args, Debug)]
pub struct KeepArg {
    /// What the run directory keeps: all (bus.log, trace.csv, plots, summary.json, report.md) or
    /// summary (summary.json and report.md, besides scenario.toml and the nodes' reports and
    /// logs: the same results, without the files that take most of an in-process run's time and
    /// about 65 kB of disk per simulated second).
    #[arg(long, default_value = "all", value_name = "all|summary")]
    pub keep: evsil_run::Keep,
}
