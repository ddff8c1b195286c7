//! What a run keeps in its directory.

use evsil_report::WriteOptions;

/// What `evsil run` (and every sweep point) writes into its run directory.
/// `summary.json`, `report.md`, `scenario.toml` and the node reports
/// (`plant.json`, `vcu.json`) are always written; the rest is what `All`
/// adds. The results are the same either way: the trace is built from the
/// frames as they pass ([`crate::runlog::RunLog`]), not read back from
/// `bus.log`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Keep {
    /// Everything: also `bus.log`, `trace.csv` and the plots (the default).
    #[default]
    All,
    /// Only the verdicts and metrics: no `bus.log` (about 50 kB per simulated
    /// second), no `trace.csv` (15 kB), no plots. For calibration grids and
    /// regression suites, where they would fill the disk and take most of
    /// the time of an in-process run.
    Summary,
}

/// A `--keep` value that is neither `all` nor `summary`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown --keep value {0:?}: give all (bus.log, trace.csv, plots, summary) or summary (summary.json and report.md only)")]
pub struct UnknownKeep(pub String);

impl Keep {
    /// The `--keep` word.
    pub fn name(self) -> &'static str {
        match self {
            Self::All => "all",
            Self::Summary => "summary",
        }
    }

    /// Whether `bus.log` is written.
    pub fn bus_log(self) -> bool {
        self == Self::All
    }

    /// What the analysis writes besides summary.json and report.md.
    pub fn write_options(self) -> WriteOptions {
        let all = self == Self::All;
        WriteOptions { plots: all, trace_csv: all, ..WriteOptions::default() }
    }
}

impl std::str::FromStr for Keep {
    type Err = UnknownKeep;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "all" => Ok(Self::All),
            "summary" => Ok(Self::Summary),
            other => Err(UnknownKeep(other.to_string())),
        }
    }
}

impl std::fmt::Display for Keep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_round_trip_and_others_are_refused() {
        for k in [Keep::All, Keep::Summary] {
            assert_eq!(k.name().parse::<Keep>(), Ok(k));
        }
        let e = "logs".parse::<Keep>().err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("\"logs\"") && e.contains("summary"), "{e}");
        assert!(!Keep::Summary.write_options().plots && !Keep::Summary.write_options().trace_csv);
        assert!(Keep::All.write_options().plots && Keep::All.write_options().trace_csv);
    }
}
