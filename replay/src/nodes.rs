//! The nodes a regression replay runs, built from a scenario as the node
//! processes build them (`evsil-ecu`, `evsil-plant`): the VCU reads
//! `[cycle]`, `[driver]` and `[vcu]`, the plant `duration`, `[road]` and
//! `[plant]`; paths inside are relative to the scenario file.
//!
//! Which scenario: `--scenario FILE`, else `scenario.toml` next to the log
//! (what `evsil run` writes into the run directory: the resolved scenario
//! with its overrides), else the defaults (the VCU: NEDC with the seed's
//! calibration; the plant: the seed's vehicle on a flat road).

use evsil_ecu::VcuNode;
use evsil_plant::PlantNode;
use evsil_scenario::NodeSource;
use evsil_scenario::ScenarioError;
use std::path::{Path, PathBuf};

/// Where the calibration of a replay came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ScenarioSource {
    /// `--scenario FILE`.
    Given(PathBuf),
    /// `scenario.toml` next to the log.
    NextToLog(PathBuf),
    /// None found: the defaults.
    Default,
}

impl ScenarioSource {
    /// Picks the scenario for a log.
    pub fn pick(given: Option<&Path>, log: &Path) -> Self {
        if let Some(p) = given {
            return Self::Given(p.to_path_buf());
        }
        let next = log.parent().unwrap_or(Path::new(".")).join("scenario.toml");
        if next.is_file() {
            Self::NextToLog(next)
        } else {
            Self::Default
        }
    }

    /// The file, if any.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Self::Given(p) | Self::NextToLog(p) => Some(p),
            Self::Default => None,
        }
    }

    /// For the summary.
    pub fn describe(&self, defaults: &str) -> String {
        match self {
            Self::Given(p) => p.display().to_string(),
            Self::NextToLog(p) => format!("{} (next to the log)", p.display()),
            Self::Default => format!("none (no scenario.toml next to the log): {defaults}"),
        }
    }
}

/// The scenario's nodes source; `secoc_keys` (`--secoc-keys`) replaces its `[secoc] keys`.
pub fn source(source: &ScenarioSource, secoc_keys: Option<&Path>) -> Result<NodeSource, ScenarioError> {
    let src = match source.path() {
        // Loaded as `evsil run` loads it: a name of `evsil scenarios` works,
        // and a file with unknown keys or nothing in it is refused.
        Some(p) => NodeSource::from_doc(&evsil_scenario::load(&p.to_string_lossy(), &[])?)?,
        None => NodeSource::defaults(),
    };
    Ok(src.with_secoc_keys(secoc_keys))
}

/// The VCU as `evsil-ecu` would build it from this scenario.
pub fn vcu(source: &ScenarioSource, secoc_keys: Option<&Path>) -> Result<VcuNode, ScenarioError> {
    self::source(source, secoc_keys)?.vcu()
}

/// The plant as `evsil-plant` would build it from this scenario; `verify_secoc`
/// false applies the log's commands without checking their authenticators
/// (`--no-secoc`: logs recorded before SecOC or without the keys).
pub fn plant(
    source: &ScenarioSource,
    secoc_keys: Option<&Path>,
    verify_secoc: bool,
) -> Result<PlantNode, ScenarioError> {
    let src = self::source(source, secoc_keys)?;
    let mut cfg = src.plant_config(None)?;
    cfg.secoc_verify = verify_secoc;
    PlantNode::new(cfg).map_err(|e| ScenarioError::Invalid {
        origin: src.origin().to_string(),
        why: format!("[plant]: {e}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenario_next_to_the_log_wins_over_defaults() -> Result<(), Box<dyn std::error::Error>> {
        let dir = std::env::temp_dir().join(format!("evsil-replay-nodes-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let log = dir.join("bus.log");
        assert_eq!(ScenarioSource::pick(None, &log), ScenarioSource::Default);
        std::fs::write(
            dir.join("scenario.toml"),
            "[cycle]\nstep_kmh = 30.0\nduration_s = 2.0\n[plant]\nSOCIni = 50\n",
        )?;
        let src = ScenarioSource::pick(None, &log);
        assert_eq!(src, ScenarioSource::NextToLog(dir.join("scenario.toml")));
        let v = vcu(&src, None)?;
        assert_eq!(v.vcu().cycle().end_time_s(), 2.0);
        let p = plant(&src, None, true)?;
        assert!((p.outputs().soc_pct - 50.0).abs() < 1e-9, "{}", p.outputs().soc_pct);
        let given = ScenarioSource::pick(Some(Path::new("/x/y.toml")), &log);
        assert_eq!(given.path(), Some(Path::new("/x/y.toml")));
        let e = vcu(&given, None).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("/x/y.toml: does not exist"), "{e}");
        std::fs::write(dir.join("bad.toml"), "[driver]\nkpp = 1\n")?;
        let e = vcu(&ScenarioSource::Given(dir.join("bad.toml")), None)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("bad.toml") && e.contains("kpp"), "{e}");
        std::fs::remove_dir_all(&dir)?;
        Ok(())
    }
}
