//! Pass criteria: a scenario's `[pass]` table, checked against the summary.
//!
//! ```toml
//! [pass]
//! speed_rms_error_kmh = { max = 1.0 }
//! t_0_50_s = { min = 2.9, max = 3.3 }
//! target_reached = true
//! log_complete = true
//! deadline_misses.vcu = { max = 0 }        # per-side metrics: dotted keys
//! "tick_jitter_us.plant.p99" = { max = 500 }
//! ```
//!
//! Each key names a summary metric ([`METRICS`]). A table with `min` and/or
//! `max` is an inclusive range; a boolean or a number is an equality (numbers
//! equal within 1e-9 relative). A metric that is null (never measured) fails
//! every criterion. Unknown names are an error when the scenario is loaded,
//! before anything runs.

use super::error::ReportError;
use super::meta::Percentiles;
use super::summary::Summary;

/// A metric's value: a number, a boolean, or null (not measured in this run).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(untagged)]
pub enum MetricValue {
    /// A number.
    Number(f64),
    /// A boolean.
    Bool(bool),
    /// Not measured (e.g. a speed never reached, a node that wrote no report).
    Null,
}

impl MetricValue {
    fn num(v: Option<f64>) -> Self {
        v.filter(|x| x.is_finite()).map_or(Self::Null, Self::Number)
    }
    fn count(v: Option<u64>) -> Self {
        v.map_or(Self::Null, |n| Self::Number(n as f64))
    }
    fn flag(v: Option<bool>) -> Self {
        v.map_or(Self::Null, Self::Bool)
    }
}

/// `x` with `decimals` decimals, trailing zeros (and a trailing point) dropped:
/// `12.5`, `3`, `-0` (callers that print a sign decide about that one).
pub(crate) fn trimmed(x: f64, decimals: usize) -> String {
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

impl std::fmt::Display for MetricValue {
    /// Up to 3 decimals, trailing zeros dropped; "null" when not measured.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Number(v) => {
                let s = trimmed(*v, 3);
                f.write_str(if s == "-0" { "0" } else { &s })
            }
            Self::Bool(b) => write!(f, "{b}"),
            Self::Null => f.write_str("null"),
        }
    }
}

/// Whether a metric is a number or a boolean.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MetricKind {
    /// Compared with min/max or a number.
    Number,
    /// Compared with a boolean.
    Bool,
}

/// A summary metric a criterion may name.
pub struct Metric {
    /// Name (dotted for per-side values).
    pub name: &'static str,
    /// Number or boolean.
    pub kind: MetricKind,
    /// Unit ("" for counts and booleans).
    pub unit: &'static str,
    /// Reads it from a summary.
    pub get: fn(&Summary) -> MetricValue,
}

macro_rules! metric {
    ($name:literal, $kind:ident, $unit:literal, |$s:ident| $body:expr) => {
        Metric { name: $name, kind: MetricKind::$kind, unit: $unit, get: |$s: &Summary| $body }
    };
}

fn p(v: Option<Percentiles>, f: fn(&Percentiles) -> f64) -> MetricValue {
    MetricValue::num(v.as_ref().map(f))
}

/// Every metric, in summary order.
pub static METRICS: &[Metric] = &[
    metric!("sim_time_s", Number, "s", |s| MetricValue::num(Some(s.sim_time_s))),
    metric!("wall_time_s", Number, "s", |s| MetricValue::num(Some(s.wall_time_s))),
    metric!("ticks", Number, "", |s| MetricValue::count(Some(s.ticks))),
    metric!("ticks_missing", Number, "", |s| MetricValue::count(Some(s.ticks_missing))),
    metric!("ticks_unanswered", Number, "", |s| MetricValue::count(Some(s.ticks_unanswered))),
    metric!("scenario_completed", Bool, "", |s| MetricValue::flag(Some(s.scenario_completed))),
    metric!("duration_completed", Bool, "", |s| MetricValue::flag(s.duration_completed)),
    metric!("distance_km", Number, "km", |s| MetricValue::num(s.distance_km)),
    metric!("t_0_50_s", Number, "s", |s| MetricValue::num(s.t_0_50_s)),
    metric!("t_0_100_s", Number, "s", |s| MetricValue::num(s.t_0_100_s)),
    metric!("v_max_kmh", Number, "km/h", |s| MetricValue::num(s.v_max_kmh)),
    metric!("speed_rms_error_kmh", Number, "km/h", |s| MetricValue::num(s.speed_rms_error_kmh)),
    metric!("energy_kwh", Number, "kWh", |s| MetricValue::num(s.energy_kwh)),
    metric!("consumption_kwh_per_100km", Number, "kWh/100 km", |s| MetricValue::num(
        s.consumption_kwh_per_100km
    )),
    metric!("regen_kwh", Number, "kWh", |s| MetricValue::num(s.regen_kwh)),
    metric!("soc_start", Number, "%", |s| MetricValue::num(s.soc_start)),
    metric!("soc_end", Number, "%", |s| MetricValue::num(s.soc_end)),
    metric!("target_kmh", Number, "km/h", |s| MetricValue::num(s.target_kmh)),
    metric!("target_reached", Bool, "", |s| MetricValue::flag(s.target_reached)),
    metric!("t_target_s", Number, "s", |s| MetricValue::num(s.t_target_s)),
    metric!("throttle_at_target_pct", Number, "%", |s| MetricValue::num(s.throttle_at_target_pct)),
    metric!("frames_total", Number, "", |s| MetricValue::count(Some(s.frames_total))),
    metric!("frames_sent.plant", Number, "", |s| MetricValue::count(s.frames_sent.plant)),
    metric!("frames_sent.vcu", Number, "", |s| MetricValue::count(s.frames_sent.vcu)),
    metric!("frames_logged.plant", Number, "", |s| MetricValue::count(Some(s.frames_logged.plant))),
    metric!("frames_logged.vcu", Number, "", |s| MetricValue::count(Some(s.frames_logged.vcu))),
    metric!("frames_logged.other", Number, "", |s| MetricValue::count(Some(s.frames_logged.other))),
    metric!("recorder.lost_markers", Number, "", |s| MetricValue::count(s.recorder.map(|r| r.lost_markers))),
    metric!("recorder.reordered_parts", Number, "", |s| MetricValue::count(
        s.recorder.map(|r| r.reordered_parts)
    )),
    metric!("peer_reordered.plant", Number, "", |s| MetricValue::count(s.peer_reordered.plant)),
    metric!("peer_reordered.vcu", Number, "", |s| MetricValue::count(s.peer_reordered.vcu)),
    metric!("frames_undecodable", Number, "", |s| MetricValue::count(Some(s.frames_undecodable))),
    metric!("frames_e2e_invalid", Number, "", |s| MetricValue::count(Some(s.frames_e2e_invalid))),
    metric!("e2e_rejected.plant", Number, "", |s| MetricValue::count(s.e2e_rejected.plant)),
    metric!("e2e_rejected.vcu", Number, "", |s| MetricValue::count(s.e2e_rejected.vcu)),
    metric!("secoc_rejected.plant", Number, "", |s| MetricValue::count(s.secoc_rejected.plant)),
    metric!("secoc_rejected.vcu", Number, "", |s| MetricValue::count(s.secoc_rejected.vcu)),
    metric!("safe_state_entries.plant", Number, "", |s| MetricValue::count(s.safe_state_entries.plant)),
    metric!("safe_state_entries.vcu", Number, "", |s| MetricValue::count(s.safe_state_entries.vcu)),
    metric!("fault_memory.plant", Number, "", |s| MetricValue::count(
        s.fault_memory.plant.as_ref().map(|d| d.len() as u64)
    )),
    metric!("fault_memory.vcu", Number, "", |s| MetricValue::count(
        s.fault_memory.vcu.as_ref().map(|d| d.len() as u64)
    )),
    metric!("dtcs.plant", Number, "", |s| MetricValue::count(s.dtcs.plant.as_ref().map(|d| d.len() as u64))),
    metric!("dtcs.vcu", Number, "", |s| MetricValue::count(s.dtcs.vcu.as_ref().map(|d| d.len() as u64))),
    metric!("calibration_writes.vcu", Number, "", |s| MetricValue::count(
        s.diag.vcu.map(|d| d.calibration_writes)
    )),
    metric!("ecu_resets.vcu", Number, "", |s| MetricValue::count(s.diag.vcu.map(|d| d.ecu_resets))),
    metric!("deadline_misses.plant", Number, "", |s| MetricValue::count(s.deadline_misses.plant)),
    metric!("deadline_misses.vcu", Number, "", |s| MetricValue::count(s.deadline_misses.vcu)),
    metric!("tick_jitter_us.plant.p50", Number, "us", |s| p(s.tick_jitter_us.plant, |x| x.p50)),
    metric!("tick_jitter_us.plant.p99", Number, "us", |s| p(s.tick_jitter_us.plant, |x| x.p99)),
    metric!("tick_jitter_us.plant.max", Number, "us", |s| p(s.tick_jitter_us.plant, |x| x.max)),
    metric!("tick_jitter_us.vcu.p50", Number, "us", |s| p(s.tick_jitter_us.vcu, |x| x.p50)),
    metric!("tick_jitter_us.vcu.p99", Number, "us", |s| p(s.tick_jitter_us.vcu, |x| x.p99)),
    metric!("tick_jitter_us.vcu.max", Number, "us", |s| p(s.tick_jitter_us.vcu, |x| x.max)),
    metric!("log_complete", Bool, "", |s| MetricValue::flag(Some(s.log_complete))),
];

/// The failed verdicts of `all` in one line (`1 of 3 criteria failed:
/// speed_rms_error_kmh = 2.073 (wanted <= 1)`), `None` when none failed.
pub fn failed_line(all: &[Verdict]) -> Option<String> {
    let failed: Vec<String> = all.iter().filter(|v| !v.pass).map(ToString::to_string).collect();
    (!failed.is_empty())
        .then(|| format!("{} of {} criteria failed: {}", failed.len(), all.len(), failed.join("; ")))
}

/// A metric by name.
pub fn metric(name: &str) -> Option<&'static Metric> {
    METRICS.iter().find(|m| m.name == name)
}

/// What a criterion demands.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(untagged)]
pub enum Expect {
    /// An inclusive range; at least one bound is given.
    Range {
        /// Smallest value that passes.
        #[serde(skip_serializing_if = "Option::is_none")]
        min: Option<f64>,
        /// Largest value that passes.
        #[serde(skip_serializing_if = "Option::is_none")]
        max: Option<f64>,
    },
    /// Equality with a number or a boolean.
    Equals {
        /// The required value.
        equals: MetricValue,
    },
}

impl Expect {
    /// Whether a value passes.
    pub fn accepts(&self, v: MetricValue) -> bool {
        match (*self, v) {
            (Self::Range { min, max }, MetricValue::Number(x)) => {
                min.is_none_or(|lo| x >= lo) && max.is_none_or(|hi| x <= hi)
            }
            (Self::Equals { equals: MetricValue::Number(want) }, MetricValue::Number(x)) => {
                (x - want).abs() <= 1e-9 * want.abs().max(1.0)
            }
            (Self::Equals { equals: MetricValue::Bool(want) }, MetricValue::Bool(b)) => b == want,
            _ => false,
        }
    }
}

impl std::fmt::Display for Expect {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // As the user wrote it, not rounded: "<= 3.1662", "<= 0.0001".
        let n = |x: f64| if x == 0.0 { "0".to_string() } else { x.to_string() };
        match *self {
            Self::Range { min: Some(lo), max: Some(hi) } => write!(f, "{} .. {}", n(lo), n(hi)),
            Self::Range { min: Some(lo), max: None } => write!(f, ">= {}", n(lo)),
            Self::Range { min: None, max: Some(hi) } => write!(f, "<= {}", n(hi)),
            Self::Range { min: None, max: None } => f.write_str("any"),
            Self::Equals { equals } => write!(f, "= {equals}"),
        }
    }
}

/// One criterion: a metric and what it must satisfy.
#[derive(Debug, Clone, PartialEq)]
pub struct Criterion {
    /// Metric name, as in [`METRICS`].
    pub metric: &'static str,
    /// The demand.
    pub expect: Expect,
}

/// A scenario's pass criteria, sorted by metric name.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Criteria {
    /// The criteria.
    pub items: Vec<Criterion>,
}

impl Criteria {
    /// True when the scenario sets no criteria.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

/// The result of one criterion.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Verdict {
    /// Metric name.
    pub metric: &'static str,
    /// Its value in this run.
    pub value: MetricValue,
    /// What was demanded.
    pub limit: Expect,
    /// Whether the value satisfies the limit.
    pub pass: bool,
}

impl std::fmt::Display for Verdict {
    /// `speed_rms_error_kmh = 1.3 (wanted <= 1)`, as `evsil run` prints it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} = {} (wanted {})", self.metric, self.shown_value(), self.limit)
    }
}

impl Verdict {
    /// The value as people read it: up to 3 decimals, but in full when that
    /// would round it onto a bound it is not ("3.16625 (wanted <= 3.1662)",
    /// not "3.166 (wanted <= 3.166)" for a failure).
    pub fn shown_value(&self) -> String {
        let shown = self.value.to_string();
        let bounds = match self.limit {
            Expect::Range { min, max } => [min, max],
            Expect::Equals { .. } => [None, None],
        };
        match self.value {
            MetricValue::Number(x)
                if bounds
                    .iter()
                    .flatten()
                    .any(|&b| b != x && MetricValue::Number(b).to_string() == shown) =>
            {
                x.to_string()
            }
            _ => shown,
        }
    }

    /// A verdict as `summary.json` holds it (`{"metric", "value", "limit",
    /// "pass"}`), from this run or from a Ray worker's; None for a metric or
    /// a limit this build does not know.
    pub fn from_json(v: &serde_json::Value) -> Option<Self> {
        let metric = metric(v.get("metric")?.as_str()?)?.name;
        let value = metric_value(v.get("value")?)?;
        let limit = v.get("limit")?;
        let limit = match limit.get("equals") {
            Some(e) => Expect::Equals { equals: metric_value(e)? },
            None => Expect::Range {
                min: limit.get("min").and_then(serde_json::Value::as_f64),
                max: limit.get("max").and_then(serde_json::Value::as_f64),
            },
        };
        Some(Self { metric, value, limit, pass: v.get("pass")?.as_bool()? })
    }
}

fn metric_value(v: &serde_json::Value) -> Option<MetricValue> {
    match v {
        serde_json::Value::Null => Some(MetricValue::Null),
        serde_json::Value::Bool(b) => Some(MetricValue::Bool(*b)),
        n => n.as_f64().map(MetricValue::Number),
    }
}

fn valid_names() -> String {
    METRICS.iter().map(|m| m.name).collect::<Vec<_>>().join(", ")
}

fn bad(key: &str, reason: impl Into<String>) -> ReportError {
    ReportError::BadCriterion { key: key.to_string(), reason: reason.into() }
}

fn number(key: &str, bound: &str, v: &toml::Value) -> Result<f64, ReportError> {
    match v {
        toml::Value::Integer(i) => Ok(*i as f64),
        toml::Value::Float(x) if x.is_finite() => Ok(*x),
        other => Err(bad(key, format!("{bound} must be a finite number, not {other}"))),
    }
}

fn parse_one(key: &str, m: &'static Metric, v: &toml::Value) -> Result<Expect, ReportError> {
    match (v, m.kind) {
        (toml::Value::Table(t), MetricKind::Number) => {
            if let Some(k) = t.keys().find(|k| *k != "min" && *k != "max") {
                return Err(bad(
                    key,
                    format!("unknown bound `{k}`: write {{ min = x }}, {{ max = y }} or both"),
                ));
            }
            let min = t.get("min").map(|v| number(key, "min", v)).transpose()?;
            let max = t.get("max").map(|v| number(key, "max", v)).transpose()?;
            match (min, max) {
                (None, None) => Err(bad(key, "empty table: give min, max or both")),
                (Some(lo), Some(hi)) if lo > hi => Err(bad(key, format!("min {lo} is above max {hi}"))),
                _ => Ok(Expect::Range { min, max }),
            }
        }
        (toml::Value::Integer(_) | toml::Value::Float(_), MetricKind::Number) => {
            Ok(Expect::Equals { equals: MetricValue::Number(number(key, "the value", v)?) })
        }
        (toml::Value::Boolean(b), MetricKind::Bool) => Ok(Expect::Equals { equals: MetricValue::Bool(*b) }),
        (_, MetricKind::Bool) => {
            Err(bad(key, format!("{key} is true or false; write `{key} = true` or `= false`")))
        }
        (other, MetricKind::Number) => Err(bad(
            key,
            format!("expected {{ min = x }}, {{ max = y }}, {{ min = x, max = y }} or a number, not {other}"),
        )),
    }
}

fn load_into(key: String, v: &toml::Value, out: &mut Vec<Criterion>) -> Result<(), ReportError> {
    if let Some(m) = metric(&key) {
        // `"deadline_misses.vcu" = ...` and `deadline_misses.vcu = ...` are two TOML keys
        // for one metric: which limit was meant?
        if out.iter().any(|c| c.metric == m.name) {
            return Err(bad(&key, "given twice (as a quoted and as a dotted key); give it once"));
        }
        out.push(Criterion { metric: m.name, expect: parse_one(&key, m, v)? });
        return Ok(());
    }
    // `deadline_misses.vcu = {...}` arrives as a nested table: descend if some
    // metric lives below this key.
    let prefix = format!("{key}.");
    if let toml::Value::Table(t) = v {
        if METRICS.iter().any(|m| m.name.starts_with(&prefix)) {
            for (k, sub) in t {
                load_into(format!("{prefix}{k}"), sub, out)?;
            }
            return Ok(());
        }
    }
    Err(ReportError::UnknownMetric { key, valid: valid_names() })
}

/// Reads a scenario's `[pass]` table.
pub fn load_criteria(table: &toml::Table) -> Result<Criteria, ReportError> {
    let mut items = Vec::new();
    for (k, v) in table {
        load_into(k.clone(), v, &mut items)?;
    }
    // By name, whatever map order the toml build has (summary.json must not depend on it).
    items.sort_by(|a, b| a.metric.cmp(b.metric));
    Ok(Criteria { items })
}

/// Checks every criterion against a summary.
pub fn check(criteria: &Criteria, summary: &Summary) -> Vec<Verdict> {
    criteria
        .items
        .iter()
        .map(|c| {
            let value = metric(c.metric).map_or(MetricValue::Null, |m| (m.get)(summary));
            Verdict { metric: c.metric, value, limit: c.expect, pass: c.expect.accepts(value) }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn verdict(value: f64, min: Option<f64>, max: Option<f64>) -> Verdict {
        let limit = Expect::Range { min, max };
        Verdict {
            metric: "t_0_50_s",
            value: MetricValue::Number(value),
            limit,
            pass: limit.accepts(MetricValue::Number(value)),
        }
    }

    #[test]
    fn a_failure_never_reads_like_a_pass() {
        let v = verdict(3.16625, None, Some(3.1662));
        assert!(!v.pass);
        assert_eq!(v.to_string(), "t_0_50_s = 3.16625 (wanted <= 3.1662)");
        assert_eq!(verdict(0.00042, None, Some(0.0001)).to_string(), "t_0_50_s = 0.00042 (wanted <= 0.0001)");
        // Away from its bounds a value keeps its 3 decimals.
        assert_eq!(verdict(3.0, None, Some(3.5)).to_string(), "t_0_50_s = 3 (wanted <= 3.5)");
        assert_eq!(verdict(1.23456, Some(0.0), Some(2.0)).to_string(), "t_0_50_s = 1.235 (wanted 0 .. 2)");
    }

    #[test]
    fn one_metric_under_two_keys_is_refused() {
        let table: toml::Table = "\"deadline_misses.vcu\" = { max = 0 }\ndeadline_misses.vcu = { max = 5 }\n"
            .parse()
            .unwrap_or_default();
        assert_eq!(table.len(), 2, "{table:?}");
        let e = load_criteria(&table).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("deadline_misses.vcu: given twice"), "{e}");
    }
}
