//! A scenario resolved for running: loaded, overridden, every section checked
//! by its owner, the duration and the pass criteria settled, before anything
//! starts.

use crate::RunError;
use evsil_report::Criteria;
use evsil_scenario::{self as scenario, NodeSource, ScenarioDoc};
use std::path::Path;
use toml::Value;

/// Longest scenario, in simulated seconds: 10 days. It covers range-cltc's
/// 200 000 s; its bus.log alone would be about 43 GB
/// ([`crate::preflight::expected_bytes`]).
pub const MAX_DURATION_S: f64 = 10.0 * 86_400.0;

/// A scenario checked and resolved for running.
#[derive(Debug, Clone)]
pub struct Resolved {
    /// The scenario document with the duration and absolute paths filled in.
    pub doc: ScenarioDoc,
    /// Scenario length, s.
    pub duration_s: f64,
    /// Target speed of step scenarios, km/h.
    pub target_kmh: Option<f64>,
    /// The validated pass criteria.
    pub criteria: Criteria,
    /// The cycle's description for messages.
    pub cycle_name: String,
}

fn absolutize(table: &mut toml::Table, key: &str, base: &Path) {
    if let Some(Value::String(p)) = table.get(key) {
        let path = Path::new(p);
        if path.is_relative() {
            let abs = base.join(path);
            table.insert(key.into(), Value::String(abs.to_string_lossy().into_owned()));
        }
    }
}

/// Loads a scenario, applies overrides and checks every section with its
/// owner's strict types (by building both nodes as the processes will).
pub fn resolve(spec: &str, sets: &[String]) -> Result<Resolved, RunError> {
    let mut doc = scenario::load(spec, sets)?;
    let base = doc.path.parent().map(Path::to_path_buf).unwrap_or_default();
    let base = std::fs::canonicalize(&base).unwrap_or(base);
    // Paths inside the scenario are relative to its file; the resolved copy in
    // the run directory must still find them.
    for (section, key) in [("cycle", "path"), ("plant", "params"), ("secoc", "keys")] {
        if let Some(Value::Table(t)) = doc.doc.get_mut(section) {
            absolutize(t, key, &base);
        }
    }
    let pass = scenario::section(&doc.doc, "pass");
    let criteria = evsil_report::load_criteria(&pass)
        .map_err(|source| RunError::Criteria { path: doc.path.clone(), source })?;
    let nodes = NodeSource::from_doc(&doc)?;
    let vcu = nodes.vcu()?;
    nodes.plant(None)?;
    let cycle = vcu.vcu().cycle();
    let duration_s = match scenario::number(&doc.doc, "duration") {
        Some(d) if d.is_finite() && d > 0.0 => d,
        Some(duration) => return Err(RunError::BadDuration { path: doc.path.clone(), duration }),
        None => cycle.end_time_s(),
    };
    if duration_s > MAX_DURATION_S {
        let (log, trace) = crate::preflight::expected_bytes(duration_s);
        return Err(RunError::TooLong {
            path: doc.path.clone(),
            duration_s,
            max_s: MAX_DURATION_S,
            log,
            trace,
        });
    }
    let target_kmh = match doc.doc.get("cycle") {
        Some(Value::Table(t)) => {
            t.get("step_kmh").and_then(|v| v.as_float().or(v.as_integer().map(|i| i as f64)))
        }
        _ => None,
    };
    let cycle_name = cycle.name().to_string();
    doc.doc.insert("duration".into(), Value::Float(duration_s));
    Ok(Resolved { doc, duration_s, target_kmh, criteria, cycle_name })
}

/// The scenario's kind, for the report: "hill", "acceleration" or "cycle".
pub fn kind_of(r: &Resolved) -> String {
    let grade = matches!(r.doc.doc.get("road"), Some(Value::Table(t)) if t.contains_key("grade_pct") || t.contains_key("profile"));
    match (r.target_kmh, grade) {
        (Some(_), true) => "hill".into(),
        (Some(_), false) => "acceleration".into(),
        _ => "cycle".into(),
    }
}
