//! `evsil compare RUN_A RUN_B`: two run directories side by side.
//!
//! * the metrics of both `summary.json`s with their deltas (B - A, absolute and relative);
//! * gates (`--fail-on METRIC=+5%`, `METRIC=+0.2`): a gate fails when B moved past A by more
//!   than allowed in the gate's direction (`+` up, `-` down, `~` either);
//! * the first time the traces (`trace.csv`, matched by `time_s`) diverge beyond a tolerance
//!   per signal (speed, torque request, SOC, VCU state);
//! * overlay plots (speed, torque, SOC, states) and `compare.md`.
//!
//! Bad input (a missing run directory, an unknown metric, a malformed gate) is a
//! [`CompareError`], which the command turns into exit status 2.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why two runs could not be compared.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    /// A run directory or one of its files cannot be read.
    #[error("cannot read {path} (is it a run directory of `evsil run`?)")]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// summary.json is not JSON.
    #[error("{path} is not a summary.json of evsil run")]
    Summary {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// summary.json is JSON but not a run's summary (not an object with a scenario).
    #[error("{path} is not a summary.json of evsil run: {what} (run `evsil run` again to write it)")]
    NotASummary {
        /// The file.
        path: PathBuf,
        /// What it is instead.
        what: String,
    },
    /// A tolerance on a column of names: they are equal or not.
    #[error("--tolerance {column}={value}: {column} holds names (states), which are equal or not; give no tolerance for it")]
    TextTolerance {
        /// The column.
        column: String,
        /// The tolerance given.
        value: f64,
    },
    /// A gate that does not parse.
    #[error("--fail-on {0:?}: expected METRIC=+5% (relative) or METRIC=+0.2 (absolute); + fails on an increase, - on a decrease, ~ on either")]
    Gate(String),
    /// A gate on a metric that is null in both summaries.
    #[error("--fail-on {gate:?}: {metric} is not measured in either run (null in both summaries: an in-process run has no tick lateness, a run without a target speed no t_target_s); gate a metric both runs have")]
    NotMeasured {
        /// The gate as given.
        gate: String,
        /// Its metric.
        metric: String,
    },
    /// A tolerance for a column compare does not check.
    #[error(
        "--tolerance {column}=...: trace.csv's {column} is not a column compare checks; give one of: {known}"
    )]
    UnknownTolerance {
        /// The column as given.
        column: String,
        /// The columns compare checks.
        known: String,
    },
    /// A gate on a metric neither summary has.
    #[error("--fail-on {gate:?}: unknown metric {metric:?}; the numeric metrics are: {known}")]
    UnknownMetric {
        /// The gate as written.
        gate: String,
        /// The metric.
        metric: String,
        /// The metrics there are.
        known: String,
    },
    /// The comparison could not be written.
    #[error("cannot write {path}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Which way a metric may not move.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// B above A by more than the limit fails.
    Up,
    /// B below A by more than the limit fails.
    Down,
    /// Either.
    Either,
}

/// A limit: relative (a fraction of |A|) or absolute (the metric's unit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Limit {
    /// A fraction: 0.05 for 5 %.
    Relative(f64),
    /// In the metric's unit.
    Absolute(f64),
}

/// One `--fail-on`.
#[derive(Debug, Clone, PartialEq)]
pub struct Gate {
    /// As written.
    pub text: String,
    /// The summary.json metric.
    pub metric: String,
    /// Which way.
    pub direction: Direction,
    /// How far.
    pub limit: Limit,
}

impl std::str::FromStr for Gate {
    type Err = CompareError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || CompareError::Gate(s.to_string());
        let (metric, rest) = s.split_once('=').ok_or_else(bad)?;
        let metric = metric.trim();
        let rest = rest.trim();
        if metric.is_empty() {
            return Err(bad());
        }
        let (direction, num) = match rest.chars().next() {
            Some('+') => (Direction::Up, &rest[1..]),
            Some('-') => (Direction::Down, &rest[1..]),
            Some('~') => (Direction::Either, &rest[1..]),
            _ => return Err(bad()),
        };
        let (num, relative) = match num.strip_suffix('%') {
            Some(n) => (n, true),
            None => (num, false),
        };
        let v: f64 = num.trim().parse().map_err(|_| bad())?;
        if !(v.is_finite() && v >= 0.0) {
            return Err(bad());
        }
        let limit = if relative { Limit::Relative(v / 100.0) } else { Limit::Absolute(v) };
        Ok(Self { text: s.to_string(), metric: metric.to_string(), direction, limit })
    }
}

/// One metric of both runs.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricRow {
    /// The summary.json key.
    pub metric: String,
    /// Run A's value.
    pub a: Option<f64>,
    /// Run B's value.
    pub b: Option<f64>,
}

impl MetricRow {
    /// B - A.
    pub fn delta(&self) -> Option<f64> {
        Some(self.b? - self.a?)
    }
    /// (B - A) / |A|, when A is not 0.
    pub fn relative(&self) -> Option<f64> {
        let a = self.a?;
        let b = self.b?;
        (a != 0.0).then(|| (b - a) / a.abs())
    }
}

/// A gate's verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct GateVerdict {
    /// The gate.
    pub gate: Gate,
    /// A and B.
    pub row: MetricRow,
    /// Passed.
    pub pass: bool,
    /// Why, in words.
    pub why: String,
}

/// A traced signal compared tick by tick.
#[derive(Debug, Clone, Copy)]
pub struct Signal {
    /// trace.csv's column.
    pub column: &'static str,
    /// The largest difference that is not a divergence, in the column's unit.
    pub tolerance: f64,
}

/// The signals whose divergence is reported, with their default tolerances.
pub const SIGNALS: &[Signal] = &[
    Signal { column: "speed_kmh", tolerance: 0.5 },
    Signal { column: "torque_req_nm", tolerance: 5.0 },
    Signal { column: "soc_pct", tolerance: 0.1 },
    Signal { column: "vcu_state", tolerance: 0.0 },
];

/// Where a signal first diverged.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// The column.
    pub column: String,
    /// Scenario time, s.
    pub time_s: f64,
    /// A's and B's values there.
    pub a: f64,
    /// See `a`.
    pub b: f64,
    /// The tolerance it exceeded.
    pub tolerance: f64,
}

/// The comparison.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// The runs.
    pub a: PathBuf,
    /// See `a`.
    pub b: PathBuf,
    /// The evsil builds that made A and B (their summaries' `evsil`; None
    /// for a summary that does not say, as an older one).
    pub builds: [Option<String>; 2],
    /// Every numeric metric of either summary.
    pub metrics: Vec<MetricRow>,
    /// The gates' verdicts.
    pub gates: Vec<GateVerdict>,
    /// Per signal: the first divergence, if any (None: within tolerance throughout).
    pub divergence: Vec<(Signal, Option<Divergence>)>,
    /// Rows matched by time.
    pub rows_compared: usize,
    /// Rows of A's trace, and of B's, with no row of the other at their time
    /// (a run that ended early, another tick): not compared.
    pub rows_unmatched: [usize; 2],
    /// The scenarios A and B ran (their summaries' `scenario`).
    pub scenarios: [String; 2],
    /// What each run's own summary concluded (`pass`, `failure`).
    pub verdicts: [RunVerdict; 2],
    traces: Option<(Trace, Trace)>,
    names: Names,
}

/// A run's own verdict, from its summary: a gate on deltas says nothing when
/// a run crashed, was interrupted or stopped early (its partial energy and
/// error are small, so every "did not get worse" gate would pass).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunVerdict {
    /// The summary's `pass` (None: an older summary without it).
    pub pass: Option<bool>,
    /// The summary's `failure`: why the run cannot pass (did not complete,
    /// lost a process, was interrupted).
    pub failure: Option<String>,
    /// The summary's `duration_completed` (false: the plant ended the run
    /// before the scenario's duration, at SOC_min; None: an older summary).
    pub duration_completed: Option<bool>,
    /// The summary's `sim_time_s`, s.
    pub sim_time_s: Option<f64>,
}

impl RunVerdict {
    fn of(v: &serde_json::Value) -> Self {
        Self {
            pass: v.get("pass").and_then(serde_json::Value::as_bool),
            failure: v.get("failure").and_then(|f| f.as_str()).map(str::to_string),
            duration_completed: v.get("duration_completed").and_then(serde_json::Value::as_bool),
            sim_time_s: v.get("sim_time_s").and_then(serde_json::Value::as_f64),
        }
    }
}

/// trace.csv as columns of numbers. A text cell (the states: `DRIVE`,
/// `REGEN`) is the code of its name in [`Names`], which both traces share,
/// so the same name is the same number in A and B; an empty cell is NaN.
#[derive(Debug, Clone, Default)]
struct Trace {
    cols: BTreeMap<String, Vec<f64>>,
}

/// The names of the text cells per column, in the order first read (A's,
/// then B's new ones): a name's code is its index.
type Names = BTreeMap<String, Vec<String>>;

/// A cell as a number: in a text column ([`crate::csv::is_text_column`])
/// the code of its name, elsewhere its value (NaN when empty or not a number).
fn cell(v: &str, text: bool, column: &str, names: &mut Names) -> f64 {
    let v = v.trim();
    if v.is_empty() {
        return f64::NAN;
    }
    if !text {
        return v.parse().unwrap_or(f64::NAN);
    }
    // read_trace made the column's entry: no allocation per cell.
    let Some(seen) = names.get_mut(column) else { return f64::NAN };
    let code = seen.iter().position(|n| n == v).unwrap_or_else(|| {
        seen.push(v.to_string());
        seen.len() - 1
    });
    code as f64
}

/// A value of `column` as people read it: the name for a code of a text column.
fn shown(names: &Names, column: &str, v: f64) -> String {
    let code = (crate::csv::is_text_column(column) && v >= 0.0 && v.fract() == 0.0).then_some(v as usize);
    match code.and_then(|c| names.get(column).and_then(|n| n.get(c))) {
        Some(name) => name.clone(),
        None => format!("{v}"),
    }
}

impl Trace {
    fn col(&self, name: &str) -> &[f64] {
        self.cols.get(name).map_or(&[], Vec::as_slice)
    }
}

fn read(path: &Path) -> Result<String, CompareError> {
    std::fs::read_to_string(path).map_err(|source| CompareError::Read { path: path.to_path_buf(), source })
}

/// The summary's numbers and flags (1 / 0) by metric name: nested objects
/// (per side, percentiles, the recorder's counts) under dotted names, as the
/// criteria name them (`frames_sent.plant`, `recorder.reordered_parts`);
/// arrays (the criteria), strings and nulls are left out.
/// A summary's metrics: numbers (booleans as 0 and 1) and the names that are null.
#[derive(Debug, Default)]
struct Numbers {
    values: BTreeMap<String, f64>,
    nulls: std::collections::BTreeSet<String>,
    /// A criterion's name of a value under another name (`calibration_writes.vcu` for
    /// `diag.vcu.calibration_writes`), for gates only: the table lists each value once.
    aliases: BTreeMap<String, String>,
}

impl Numbers {
    /// `tick_jitter_us.vcu.p99` is null itself or below a null (`"tick_jitter_us": {"vcu": null}`).
    fn is_null(&self, metric: &str) -> bool {
        let mut prefix = metric;
        loop {
            if self.nulls.contains(prefix) {
                return true;
            }
            match prefix.rsplit_once('.') {
                Some((head, _)) => prefix = head,
                None => return false,
            }
        }
    }
}

/// Reads the numbers of a summary; Err names a metric of the wrong type (an
/// edited `"energy_kwh": "1.5"`, which would otherwise be "missing").
fn numbers(v: &serde_json::Value) -> Result<Numbers, String> {
    let mut out = Numbers::default();
    flatten("", v, &mut out)?;
    // The criteria's names for what summary.json nests by side (`calibration_writes.vcu` for
    // `diag.vcu.calibration_writes`): a gate takes the name a [pass] table takes.
    let aliases: Vec<(String, String)> = out
        .values
        .keys()
        .filter_map(|name| {
            let mut parts = name.split('.');
            let (Some(_), Some(side), Some(key), None) =
                (parts.next(), parts.next(), parts.next(), parts.next())
            else {
                return None;
            };
            let alias = format!("{key}.{side}");
            (crate::criteria::metric(&alias).is_some() && !out.values.contains_key(&alias))
                .then(|| (alias, name.clone()))
        })
        .collect();
    out.aliases.extend(aliases);
    Ok(out)
}

fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Numbers) -> Result<(), String> {
    let Some(o) = v.as_object() else { return Ok(()) };
    for (k, x) in o {
        let name = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        if x.is_object() {
            flatten(&name, x, out)?;
        } else if let Some(b) = x.as_bool() {
            out.values.insert(name, if b { 1.0 } else { 0.0 });
        } else if let Some(n) = x.as_f64() {
            out.values.insert(name, n);
        } else if x.is_null() {
            out.nulls.insert(name);
        } else if let (Some(a), Some(_)) = (x.as_array(), crate::criteria::metric(&name)) {
            // A list metric (`fault_memory.vcu`) counts as its length, as its criterion does.
            out.values.insert(name, a.len() as f64);
        } else if crate::criteria::metric(&name).is_some() {
            return Err(format!("`{name}` is a JSON {}, not a number", json_kind(x)));
        }
    }
    Ok(())
}

/// Reads trace.csv (empty values are NaN); a missing file is an empty trace.
fn read_trace(dir: &Path, names: &mut Names) -> Result<Option<Trace>, CompareError> {
    let path = dir.join("trace.csv");
    if !path.is_file() {
        return Ok(None);
    }
    use std::io::BufRead;
    let err = |source| CompareError::Read { path: path.clone(), source };
    let file = std::fs::File::open(&path).map_err(err)?;
    // Streamed, and only the columns compared and plotted: a 13-hour trace
    // has 4.7 million rows of 29 columns.
    let mut lines = std::io::BufReader::with_capacity(1 << 20, file).lines();
    let header = lines.next().transpose().map_err(err)?.unwrap_or_default();
    let kept = std::iter::once("time_s").chain(SIGNALS.iter().map(|s| s.column));
    let wanted: Vec<(usize, &'static str, bool)> = kept
        .filter_map(|k| {
            header.split(',').position(|h| h.trim() == k).map(|i| (i, k, crate::csv::is_text_column(k)))
        })
        .collect();
    for &(_, name, _) in wanted.iter().filter(|w| w.2) {
        names.entry(name.to_string()).or_default();
    }
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); wanted.len()];
    for line in lines {
        let line = line.map_err(err)?;
        let cells: Vec<&str> = line.split(',').collect();
        // A row cut short is NaN in its missing cells: the columns stay aligned with time_s.
        for (&(i, name, text), col) in wanted.iter().zip(cols.iter_mut()) {
            col.push(cells.get(i).map_or(f64::NAN, |v| cell(v, text, name, names)));
        }
    }
    Ok(Some(Trace { cols: wanted.iter().map(|&(_, name, _)| name.to_string()).zip(cols).collect() }))
}

/// Time in ms as an integer key (rows are 10 ms apart).
fn key(t: f64) -> i64 {
    (t * 1000.0).round() as i64
}

fn first_divergence(a: &Trace, b: &Trace, sig: Signal) -> (Option<Divergence>, usize) {
    let (ta, tb) = (a.col("time_s"), b.col("time_s"));
    let (va, vb) = (a.col(sig.column), b.col(sig.column));
    let index: BTreeMap<i64, usize> = tb.iter().enumerate().map(|(i, t)| (key(*t), i)).collect();
    let mut n = 0;
    for (i, t) in ta.iter().enumerate() {
        let Some(&j) = index.get(&key(*t)) else { continue };
        let (Some(&x), Some(&y)) = (va.get(i), vb.get(j)) else { continue };
        n += 1;
        let differ = if x.is_nan() || y.is_nan() {
            x.is_nan() != y.is_nan()
        } else {
            (x - y).abs() > sig.tolerance + 1e-9
        };
        if differ {
            return (
                Some(Divergence {
                    column: sig.column.into(),
                    time_s: *t,
                    a: x,
                    b: y,
                    tolerance: sig.tolerance,
                }),
                n,
            );
        }
    }
    (None, n)
}

/// "an array", "a string", ... for messages.
fn json_kind(v: &serde_json::Value) -> &'static str {
    match v {
        serde_json::Value::Null => "null",
        serde_json::Value::Bool(_) => "boolean",
        serde_json::Value::Number(_) => "number",
        serde_json::Value::String(_) => "string",
        serde_json::Value::Array(_) => "array",
        serde_json::Value::Object(_) => "object",
    }
}

fn judge(gate: &Gate, row: &MetricRow) -> (bool, String) {
    let (Some(a), Some(b)) = (row.a, row.b) else {
        return (false, "missing in one run".into());
    };
    let d = b - a;
    let allowed = match gate.limit {
        Limit::Absolute(x) => x,
        Limit::Relative(r) => r * a.abs(),
    };
    let over = match gate.direction {
        Direction::Up => d > allowed,
        Direction::Down => -d > allowed,
        Direction::Either => d.abs() > allowed,
    };
    let lim = match gate.limit {
        Limit::Absolute(x) => short(x),
        Limit::Relative(r) => format!("{}% of {} = {}", short(r * 100.0), short(a), short(allowed)),
    };
    let sign = if d >= 0.0 { "+" } else { "" };
    (!over, format!("delta {sign}{} (allowed {lim})", short(d)))
}

/// A number for people: at most 6 decimals, no trailing zeros (the float noise of
/// `0.00503 - 0.00664` is not part of a verdict); a tiny one in exponent form.
fn short(x: f64) -> String {
    let s = crate::criteria::trimmed(x, 6);
    match s.as_str() {
        "0" | "-0" if x != 0.0 => format!("{x:.3e}"),
        "-0" => "0".to_string(),
        _ => s,
    }
}

/// The overlay plots `compare-NAME.png`, in report order.
const PLOTS: [&str; 4] = ["speed", "torque", "soc", "states"];

/// Compares two run directories with `gates`; `tolerances` overrides the
/// signals' tolerances by column.
pub fn compare(
    a: &Path,
    b: &Path,
    gates: &[Gate],
    tolerances: &BTreeMap<String, f64>,
) -> Result<Comparison, CompareError> {
    let mut sums = Vec::new();
    let mut builds: [Option<String>; 2] = [None, None];
    let mut scenarios: [String; 2] = Default::default();
    let mut verdicts: [RunVerdict; 2] = Default::default();
    for (((dir, build), scenario), verdict) in
        [a, b].into_iter().zip(&mut builds).zip(&mut scenarios).zip(&mut verdicts)
    {
        let p = dir.join("summary.json");
        if !dir.is_dir() {
            return Err(CompareError::Read {
                path: dir.to_path_buf(),
                source: if dir.exists() {
                    std::io::Error::new(std::io::ErrorKind::NotADirectory, "not a directory")
                } else {
                    std::io::Error::new(std::io::ErrorKind::NotFound, "no such directory")
                },
            });
        }
        let v: serde_json::Value = serde_json::from_str(&read(&p)?)
            .map_err(|source| CompareError::Summary { path: p.clone(), source })?;
        let not = |what: &str| CompareError::NotASummary { path: p.clone(), what: what.to_string() };
        let Some(fields) = v.as_object() else {
            return Err(not(&format!("a JSON {}, not an object", json_kind(&v))));
        };
        *scenario = match fields.get("scenario") {
            Some(serde_json::Value::String(s)) => s.clone(),
            Some(other) => {
                return Err(not(&format!("`scenario` is a JSON {}, not a string", json_kind(other))))
            }
            None => return Err(not("no `scenario` field")),
        };
        *build = v.get("evsil").and_then(|b| b.as_str()).map(str::to_string);
        *verdict = RunVerdict::of(&v);
        sums.push(numbers(&v).map_err(|what| not(&what))?);
    }
    let keys: std::collections::BTreeSet<&String> =
        sums[0].values.keys().chain(sums[1].values.keys()).collect();
    // wall_time_s is the machine's, not the strategy's; still shown, gateable.
    let metrics: Vec<MetricRow> = keys
        .iter()
        .map(|k| MetricRow {
            metric: (*k).clone(),
            a: sums[0].values.get(*k).copied(),
            b: sums[1].values.get(*k).copied(),
        })
        .collect();
    if let Some(column) = tolerances.keys().find(|c| !SIGNALS.iter().any(|s| s.column == c.as_str())) {
        let known = SIGNALS.iter().map(|s| s.column).collect::<Vec<_>>().join(", ");
        return Err(CompareError::UnknownTolerance { column: column.clone(), known });
    }
    let mut gate_verdicts = Vec::new();
    for g in gates {
        if sums.iter().all(|n| n.is_null(&g.metric)) {
            return Err(CompareError::NotMeasured { gate: g.text.clone(), metric: g.metric.clone() });
        }
        let name = sums.iter().find_map(|n| n.aliases.get(&g.metric)).unwrap_or(&g.metric);
        let Some(row) = metrics.iter().find(|r| &r.metric == name) else {
            return Err(CompareError::UnknownMetric {
                gate: g.text.clone(),
                metric: g.metric.clone(),
                known: metrics.iter().map(|r| r.metric.as_str()).collect::<Vec<_>>().join(", "),
            });
        };
        let (pass, why) = judge(g, row);
        gate_verdicts.push(GateVerdict { gate: g.clone(), row: row.clone(), pass, why });
    }
    if let Some((column, &value)) =
        tolerances.iter().find(|(c, v)| crate::csv::is_text_column(c) && **v != 0.0)
    {
        return Err(CompareError::TextTolerance { column: column.clone(), value });
    }
    let mut names = Names::new();
    let traces = match (read_trace(a, &mut names)?, read_trace(b, &mut names)?) {
        (Some(x), Some(y)) => Some((x, y)),
        _ => None,
    };
    let mut divergence = Vec::new();
    let mut rows_compared = 0;
    let mut rows_unmatched = [0, 0];
    if let Some((x, y)) = &traces {
        let times =
            |t: &Trace| t.col("time_s").iter().map(|t| key(*t)).collect::<std::collections::BTreeSet<i64>>();
        let (ta, tb) = (times(x), times(y));
        rows_unmatched = [ta.difference(&tb).count(), tb.difference(&ta).count()];
        for s in SIGNALS {
            let sig = Signal { tolerance: tolerances.get(s.column).copied().unwrap_or(s.tolerance), ..*s };
            let (d, n) = first_divergence(x, y, sig);
            rows_compared = rows_compared.max(n);
            divergence.push((sig, d));
        }
    }
    Ok(Comparison {
        a: a.to_path_buf(),
        b: b.to_path_buf(),
        builds,
        metrics,
        gates: gate_verdicts,
        divergence,
        rows_compared,
        rows_unmatched,
        scenarios,
        verdicts,
        traces,
        names,
    })
}

impl Comparison {
    /// True when every gate passed and neither run's own summary rules the
    /// comparison out ([`Comparison::run_failures`]).
    pub fn pass(&self) -> bool {
        self.gates.iter().all(|g| g.pass) && self.run_failures().is_empty()
    }

    /// Why the runs themselves fail the comparison, whatever the gates say:
    /// a run that did not complete (either: the deltas are of a partial run),
    /// and a run B that did not pass its own scenario's criteria. A baseline
    /// that misses its criteria is only noted (see [`Comparison::markdown`]).
    pub fn run_failures(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (tag, v) in ["A", "B"].iter().zip(&self.verdicts) {
            if let Some(f) = &v.failure {
                out.push(format!("run {tag} did not complete: {f}"));
            }
        }
        let [a, b] = &self.verdicts;
        if b.failure.is_none() && b.pass == Some(false) {
            out.push("run B did not pass its own criteria (see its report.md)".to_string());
        }
        // B stopped short of what A drove (the battery at SOC_min): its deltas are of
        // part of the scenario, so every "did not get worse" gate would pass. Two runs
        // that both end early (range tests) compare as they are.
        if b.duration_completed == Some(false) && a.duration_completed != Some(false) {
            let at = b.sim_time_s.map_or_else(String::new, |t| format!(" at {t:.2} s"));
            out.push(format!(
                "run B ended before the scenario's duration{at} (the plant ended it: duration_completed \
                 false), run A did not: B's figures are of part of the drive"
            ));
        }
        out
    }

    /// The markdown report, with the overlay plots linked.
    pub fn markdown(&self) -> String {
        self.markdown_with(true)
    }

    /// The markdown report; `plots`: link the overlay plots (only when they
    /// are written).
    pub fn markdown_with(&self, plots: bool) -> String {
        let f = |v: Option<f64>| v.map_or("-".to_string(), |x| crate::criteria::trimmed(x, 6));
        let by = |b: &Option<String>| b.as_ref().map_or_else(String::new, |b| format!(", made by evsil {b}"));
        let mut s = format!(
            "# evsil compare\n\n* A: `{}`{}\n* B: `{}`{}\n\n",
            self.a.display(),
            by(&self.builds[0]),
            self.b.display(),
            by(&self.builds[1])
        );
        if self.scenarios[0] != self.scenarios[1] {
            s.push_str(&format!(
                "Note: A ran `{}` and B `{}`: the metrics and traces are of different scenarios.\n\n",
                self.scenarios[0], self.scenarios[1]
            ));
        }
        let failures = self.run_failures();
        if !failures.is_empty() {
            s.push_str("## Runs: FAIL\n\n");
            for f in &failures {
                s.push_str(&format!("* **{f}**\n"));
            }
            s.push('\n');
        }
        if self.verdicts[0].failure.is_none() && self.verdicts[0].pass == Some(false) {
            s.push_str("Note: the baseline A did not pass its own criteria.\n\n");
        }
        if self.verdicts[0].duration_completed == Some(false)
            && self.verdicts[1].duration_completed != Some(false)
        {
            s.push_str("Note: the baseline A ended before the scenario's duration (the plant ended it), B did not.\n\n");
        }
        if !self.gates.is_empty() {
            s.push_str(&format!(
                "## Gates: {}\n\n| gate | A | B | verdict |\n|---|---|---|---|\n",
                if self.gates.iter().all(|g| g.pass) { "pass" } else { "FAIL" }
            ));
            for g in &self.gates {
                s.push_str(&format!(
                    "| `{}` | {} | {} | {} ({}) |\n",
                    g.gate.text,
                    f(g.row.a),
                    f(g.row.b),
                    if g.pass { "pass" } else { "FAIL" },
                    g.why
                ));
            }
            s.push('\n');
        }
        s.push_str("## Metrics\n\n| metric | A | B | B - A | relative |\n|---|---|---|---|---|\n");
        for r in &self.metrics {
            let rel = r.relative().map_or("-".into(), |x| format!("{:+.2} %", x * 100.0));
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} |\n",
                r.metric,
                f(r.a),
                f(r.b),
                r.delta().map_or("-".into(), |d| format!("{d:+.6}")),
                rel
            ));
        }
        s.push_str("\n## Traces\n\n");
        if self.divergence.is_empty() {
            s.push_str(
                "No trace.csv in one of the runs (a run with `--keep summary` has none): traces not compared.\n",
            );
        } else if self.rows_compared == 0 {
            s.push_str("No rows of A and B matched by time (is a trace.csv empty?): traces not compared.\n");
        } else {
            let unmatched = match self.rows_unmatched {
                [0, 0] => String::new(),
                [a, b] => format!(
                    " **Not compared: {a} rows of A and {b} rows of B have no row of the other at their time** \
                     (a run that ended early or ran longer: see `sim_time_s`)."
                ),
            };
            s.push_str(&format!(
                "{} rows matched by time.{unmatched}\n\n| signal | tolerance | first divergence |\n|---|---|---|\n",
                self.rows_compared
            ));
            for (sig, d) in &self.divergence {
                let what = match d {
                    None => "none".to_string(),
                    Some(d) => format!(
                        "t = {:.2} s: A {} B {}",
                        d.time_s,
                        shown(&self.names, &d.column, d.a),
                        shown(&self.names, &d.column, d.b)
                    ),
                };
                s.push_str(&format!("| {} | {} | {} |\n", sig.column, sig.tolerance, what));
            }
            if plots {
                s.push('\n');
                for name in PLOTS {
                    s.push_str(&format!("![{name}](compare-{name}.png)\n"));
                }
            }
        }
        s
    }

    /// Writes `compare.md` and the overlay plots into `dir`; returns the files.
    pub fn write(&self, dir: &Path, plots: bool) -> Result<Vec<PathBuf>, CompareError> {
        std::fs::create_dir_all(dir)
            .map_err(|source| CompareError::Write { path: dir.to_path_buf(), source })?;
        let mut written = Vec::new();
        // An earlier comparison's plots in the same directory would be shown
        // as this one's: removed first.
        for name in PLOTS {
            let old = dir.join(format!("compare-{name}.png"));
            if old.is_file() {
                std::fs::remove_file(&old)
                    .map_err(|source| CompareError::Write { path: old.clone(), source })?;
            }
        }
        let md = dir.join("compare.md");
        std::fs::write(&md, self.markdown_with(plots && self.traces.is_some()))
            .map_err(|source| CompareError::Write { path: md.clone(), source })?;
        written.push(md);
        if let (true, Some((a, b))) = (plots, &self.traces) {
            // The states are codes (see Names): the axis says which is which.
            let states = self.names.get("vcu_state").map_or_else(String::new, |n| {
                let legend: Vec<String> =
                    n.iter().enumerate().map(|(i, name)| format!("{i} {name}")).collect();
                format!(" ({})", legend.join(", "))
            });
            let states = format!("VCU state{states}");
            // The legend names the runs: "A nedc-base", not a bare "A".
            let label = |tag: &str, dir: &Path| {
                let name = dir.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
                if name.is_empty() {
                    tag.to_string()
                } else {
                    format!("{tag} {name}")
                }
            };
            let (label_a, label_b) = (label("A", &self.a), label("B", &self.b));
            for (name, col, unit) in [
                ("speed", "speed_kmh", "km/h"),
                ("torque", "torque_req_nm", "Nm"),
                ("soc", "soc_pct", "%"),
                ("states", "vcu_state", states.as_str()),
            ] {
                let path = dir.join(format!("compare-{name}.png"));
                let series = |t: &Trace| reduce(t.col("time_s"), t.col(col));
                match crate::plot::overlay_png(
                    &path,
                    &format!("{col}: A vs B"),
                    unit,
                    (label_a.as_str(), series(a)),
                    (label_b.as_str(), series(b)),
                    None,
                ) {
                    Ok(()) => written.push(path),
                    Err(e) => tracing::warn!(plot = name, error = %e, "overlay plot not written"),
                }
            }
        }
        Ok(written)
    }
}

/// At most about 4000 points: each bucket's minimum and maximum, in time order.
fn reduce(t: &[f64], v: &[f64]) -> Vec<(f64, f64)> {
    let pts: Vec<(f64, f64)> =
        t.iter().zip(v).filter(|(_, y)| y.is_finite()).map(|(a, b)| (*a, *b)).collect();
    let per = pts.len().div_ceil(2000).max(1);
    let mut out = Vec::new();
    for c in pts.chunks(per) {
        let lo = c
            .iter()
            .copied()
            .fold(None, |m: Option<(f64, f64)>, p| Some(m.map_or(p, |m| if p.1 < m.1 { p } else { m })));
        let hi = c
            .iter()
            .copied()
            .fold(None, |m: Option<(f64, f64)>, p| Some(m.map_or(p, |m| if p.1 > m.1 { p } else { m })));
        if let (Some(lo), Some(hi)) = (lo, hi) {
            let (x, y) = if lo.0 <= hi.0 { (lo, hi) } else { (hi, lo) };
            out.push(x);
            if y != x {
                out.push(y);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_metrics_have_the_criteria_names() {
        let v = serde_json::json!({
            "energy_kwh": 1.5, "pass": true, "bus": "udp", "failure": null, "criteria": [{"metric": "x"}],
            "frames_sent": {"plant": 10, "vcu": null},
            "tick_jitter_us": {"plant": {"p50": 3.0}},
            "recorder": {"reordered_parts": 2},
        });
        let n = numbers(&v).unwrap_or_default();
        assert!(n.nulls.contains("frames_sent.vcu") && n.nulls.contains("failure"), "{:?}", n.nulls);
        let n = n.values;
        let keys: Vec<&str> = n.keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            [
                "energy_kwh",
                "frames_sent.plant",
                "pass",
                "recorder.reordered_parts",
                "tick_jitter_us.plant.p50"
            ]
        );
        assert_eq!((n["pass"], n["recorder.reordered_parts"]), (1.0, 2.0));
    }

    /// Two run directories with these summaries and trace.csv texts (None: no trace).
    fn runs(name: &str, runs: [(&str, Option<&str>); 2]) -> std::io::Result<(PathBuf, [PathBuf; 2])> {
        let base = std::env::temp_dir().join(format!("evsil-compare-{name}-{}", std::process::id()));
        let dirs = [base.join("a"), base.join("b")];
        for (dir, (summary, trace)) in dirs.iter().zip(runs) {
            std::fs::create_dir_all(dir)?;
            std::fs::write(dir.join("summary.json"), summary)?;
            if let Some(t) = trace {
                std::fs::write(dir.join("trace.csv"), t)?;
            }
        }
        Ok((base, dirs))
    }

    #[test]
    fn the_report_names_the_builds_that_made_each_run() -> Result<(), Box<dyn std::error::Error>> {
        let (base, [a, b]) = runs(
            "builds",
            [
                (r#"{"scenario": "nedc", "evsil": "0.1.0 (git 0123abcd4567)", "energy_kwh": 1.0}"#, None),
                (r#"{"scenario": "nedc", "energy_kwh": 1.1}"#, None),
            ],
        )?;
        let c = compare(&a, &b, &[], &BTreeMap::new());
        let _ = std::fs::remove_dir_all(&base);
        let c = c?;
        assert_eq!(c.builds, [Some("0.1.0 (git 0123abcd4567)".to_string()), None]);
        let md = c.markdown();
        assert!(md.contains("`, made by evsil 0.1.0 (git 0123abcd4567)\n* B: `"), "{md}");
        assert!(md.contains("/b`\n"), "a summary that does not say, says nothing: {md}");
        Ok(())
    }

    #[test]
    fn a_run_that_did_not_complete_or_pass_fails_the_comparison_whatever_the_gates(
    ) -> Result<(), Box<dyn std::error::Error>> {
        // The reviewer's case: B's VCU was killed at 284 s; its energy and error are below the
        // baseline's, so "did not get worse" gates pass.
        let base = r#"{"scenario": "nedc", "pass": true, "failure": null, "energy_kwh": 1.41}"#;
        let crash = r#"{"scenario": "nedc", "pass": false,
            "failure": "evsil-ecu was killed by signal 9 (SIGKILL)", "energy_kwh": 0.14}"#;
        let missed = r#"{"scenario": "nedc", "pass": false, "failure": null, "energy_kwh": 1.40}"#;
        let gates = ["energy_kwh=+3%".parse::<Gate>()?];
        let (d1, [a, b]) = runs("crash", [(base, None), (crash, None)])?;
        let (d2, [_, m]) = runs("missed", [(base, None), (missed, None)])?;
        let crashed = compare(&a, &b, &gates, &BTreeMap::new());
        let backwards = compare(&b, &a, &[], &BTreeMap::new());
        let failing = compare(&a, &m, &[], &BTreeMap::new());
        let baseline_failing = compare(&m, &a, &[], &BTreeMap::new());
        let same = compare(&a, &a, &gates, &BTreeMap::new());
        let _ = (std::fs::remove_dir_all(&d1), std::fs::remove_dir_all(&d2));
        let crashed = crashed?;
        assert!(crashed.gates.iter().all(|g| g.pass), "the gate itself passes: {:?}", crashed.gates);
        assert!(!crashed.pass());
        assert_eq!(
            crashed.run_failures(),
            ["run B did not complete: evsil-ecu was killed by signal 9 (SIGKILL)"]
        );
        let md = crashed.markdown();
        assert!(md.contains("## Runs: FAIL") && md.contains("## Gates: pass"), "{md}");
        assert!(!backwards?.pass(), "a baseline that did not complete says nothing either");
        let failing = failing?;
        assert_eq!(failing.run_failures(), ["run B did not pass its own criteria (see its report.md)"]);
        let baseline_failing = baseline_failing?;
        assert!(baseline_failing.pass(), "a baseline that misses its criteria is only noted");
        assert!(baseline_failing.markdown().contains("the baseline A did not pass its own criteria"));
        assert!(same?.pass());
        Ok(())
    }

    #[test]
    fn a_b_that_the_plant_ended_early_fails_unless_a_ended_early_too(
    ) -> Result<(), Box<dyn std::error::Error>> {
        // The reviewer's case: B's battery reached SOC_min at 12.94 s of 30; its energy is 79 % lower.
        let full = r#"{"scenario": "mynedc", "pass": true, "duration_completed": true, "sim_time_s": 30.0,
            "energy_kwh": 0.05}"#;
        let short = r#"{"scenario": "mynedc", "pass": true, "duration_completed": false, "sim_time_s": 12.94,
            "energy_kwh": 0.01}"#;
        let gates = ["energy_kwh=+3%".parse::<Gate>()?];
        let (d1, [a, b]) = runs("early", [(full, None), (short, None)])?;
        let (d2, [c, d]) = runs("early-both", [(short, None), (short, None)])?;
        let ab = compare(&a, &b, &gates, &BTreeMap::new());
        let ba = compare(&b, &a, &gates, &BTreeMap::new());
        let both = compare(&c, &d, &gates, &BTreeMap::new());
        let _ = (std::fs::remove_dir_all(&d1), std::fs::remove_dir_all(&d2));
        let ab = ab?;
        assert!(!ab.pass() && ab.gates.iter().all(|g| g.pass), "{:?}", ab.run_failures());
        assert!(ab.run_failures()[0].starts_with("run B ended before the scenario's duration at 12.94 s"));
        let ba = ba?;
        assert!(ba.run_failures().is_empty() && ba.markdown().contains("the baseline A ended before"));
        assert!(both?.pass(), "two range tests compare as they are");
        Ok(())
    }

    #[test]
    fn without_plots_the_report_links_none_and_old_ones_are_removed() -> Result<(), Box<dyn std::error::Error>>
    {
        let s = r#"{"scenario": "nedc"}"#;
        let t = "time_s,speed_kmh\n0.00,0.0\n0.01,1.0\n";
        let (base, [a, b]) = runs("noplots", [(s, Some(t)), (s, Some(t))])?;
        let out = base.join("out");
        std::fs::create_dir_all(&out)?;
        std::fs::write(out.join("compare-speed.png"), "an earlier comparison's")?;
        let c = compare(&a, &b, &[], &BTreeMap::new())?;
        let written = c.write(&out, false);
        let md = std::fs::read_to_string(out.join("compare.md"));
        let stale = out.join("compare-speed.png").exists();
        let _ = std::fs::remove_dir_all(&base);
        assert_eq!(written?.len(), 1);
        let md = md?;
        assert!(!md.contains(".png"), "{md}");
        assert!(!stale, "an earlier comparison's plot is not shown as this one's");
        assert!(c.markdown().contains("![speed](compare-speed.png)"));
        Ok(())
    }

    #[test]
    fn a_state_that_differs_is_a_divergence_named_as_in_the_trace() -> Result<(), Box<dyn std::error::Error>>
    {
        let s = r#"{"scenario": "nedc"}"#;
        let a = "time_s,speed_kmh,vcu_state\n0.00,0.0,READY\n0.01,1.0,DRIVE\n0.02,2.0,DRIVE\n";
        let b = "time_s,speed_kmh,vcu_state\n0.00,0.0,READY\n0.01,1.0,DRIVE\n0.02,2.0,SAFE_STOP\n";
        let (base, [x, y]) = runs("states", [(s, Some(a)), (s, Some(b))])?;
        let same = compare(&x, &x, &[], &BTreeMap::new());
        let c = compare(&x, &y, &[], &BTreeMap::new());
        let _ = std::fs::remove_dir_all(&base);
        let (same, c) = (same?, c?);
        let state = |c: &Comparison| c.divergence.iter().find(|(s, _)| s.column == "vcu_state").cloned();
        assert!(matches!(state(&same), Some((_, None))), "a run against itself: {:?}", same.divergence);
        let Some((_, Some(d))) = state(&c) else { panic!("no state divergence: {:?}", c.divergence) };
        assert!((d.time_s - 0.02).abs() < 1e-9, "{d:?}");
        let md = c.markdown();
        assert!(md.contains("| vcu_state | 0 | t = 0.02 s: A DRIVE B SAFE_STOP |"), "{md}");
        assert_eq!(c.rows_compared, 3);
        Ok(())
    }

    #[test]
    fn states_take_no_tolerance_and_junk_in_a_number_column_is_no_zero(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let s = r#"{"scenario": "nedc"}"#;
        let a = "time_s,speed_kmh,vcu_state\n0.00,0,READY\n0.01,0,DRIVE\n";
        let b = "time_s,speed_kmh,vcu_state\n0.00,0,READY\n0.01,abc,DRIVE\n";
        let (base, [x, y]) = runs("junk", [(s, Some(a)), (s, Some(b))])?;
        let tol: BTreeMap<String, f64> = [("vcu_state".to_string(), 1.0)].into();
        let refused = compare(&x, &y, &[], &tol).err().map(|e| e.to_string()).unwrap_or_default();
        let c = compare(&x, &y, &[], &BTreeMap::new());
        let _ = std::fs::remove_dir_all(&base);
        assert!(refused.contains("--tolerance vcu_state=1: vcu_state holds names"), "{refused}");
        let c = c?;
        let speed = c.divergence.iter().find(|(s, _)| s.column == "speed_kmh").and_then(|(_, d)| d.clone());
        assert!(speed.is_some_and(|d| (d.time_s - 0.01).abs() < 1e-9), "`abc` is not 0: {:?}", c.divergence);
        Ok(())
    }

    #[test]
    fn a_row_cut_short_keeps_the_columns_aligned() -> Result<(), Box<dyn std::error::Error>> {
        let s = r#"{"scenario": "nedc"}"#;
        let a = "time_s,speed_kmh\n0.00,0\n0.01,1\n0.02,2\n0.03,3\n";
        let b = "time_s,speed_kmh\n0.00,0\n0.01\n0.02,2\n0.03,3\n";
        let (base, [x, y]) = runs("short-row", [(s, Some(a)), (s, Some(b))])?;
        // A tolerance that B's values shifted by a row would stay within.
        let tol: BTreeMap<String, f64> = [("speed_kmh".to_string(), 1.5)].into();
        let c = compare(&x, &y, &[], &tol);
        let _ = std::fs::remove_dir_all(&base);
        let c = c?;
        let first = c.divergence.iter().find(|(s, _)| s.column == "speed_kmh").and_then(|(_, d)| d.clone());
        // The short row is missing its speed at 0.01 s, against A's value there.
        assert!(first.is_some_and(|d| (d.time_s - 0.01).abs() < 1e-9), "{:?}", c.divergence);
        Ok(())
    }

    #[test]
    fn traces_without_rows_are_not_compared_and_the_report_says_so() -> Result<(), Box<dyn std::error::Error>>
    {
        let header = "time_s,speed_kmh,vcu_state\n";
        let rows = "time_s,speed_kmh,vcu_state\n0.00,0.0,READY\n";
        let (base, [x, y]) = runs(
            "empty",
            [(r#"{"scenario": "nedc"}"#, Some(rows)), (r#"{"scenario": "accel-50"}"#, Some(header))],
        )?;
        let c = compare(&x, &y, &[], &BTreeMap::new());
        let _ = std::fs::remove_dir_all(&base);
        let md = c?.markdown();
        assert!(md.contains("No rows of A and B matched by time"), "{md}");
        assert!(!md.contains("| none |"), "no claim that nothing diverged: {md}");
        assert!(md.contains("A ran `nedc` and B `accel-50`"), "{md}");
        Ok(())
    }

    #[test]
    fn a_summary_that_is_not_one_is_refused() -> Result<(), Box<dyn std::error::Error>> {
        for (text, why) in [
            ("[]", "a JSON array"),
            ("null", "a JSON null"),
            ("{}", "no `scenario` field"),
            (r#"{"scenario": 5}"#, "`scenario` is a JSON number, not a string"),
            (r#"{"scenario": "nedc", "energy_kwh": "1.5"}"#, "`energy_kwh` is a JSON string, not a number"),
        ] {
            let (base, [x, y]) = runs("not-summary", [(r#"{"scenario": "nedc"}"#, None), (text, None)])?;
            let e = compare(&x, &y, &[], &BTreeMap::new()).err().map(|e| e.to_string()).unwrap_or_default();
            let _ = std::fs::remove_dir_all(&base);
            assert!(e.contains("is not a summary.json of evsil run") && e.contains(why), "{text}: {e}");
        }
        Ok(())
    }

    #[test]
    fn verdicts_print_numbers_without_float_noise() {
        assert_eq!(short(0.00503 - 0.00664), "-0.00161");
        assert_eq!(short(3.0000000000000004), "3");
        assert_eq!(short(0.0), "0");
        assert_eq!(short(-0.0), "0");
        assert_eq!(short(1.5e-9), "1.500e-9");
        assert_eq!(short(12.813911078658952), "12.813911");
    }

    #[test]
    fn a_fault_memory_counts_as_its_length() -> Result<(), String> {
        // As summary.json writes it: a list of DTCs per side (what broke compare on every real run).
        let v: serde_json::Value = serde_json::from_str(
            r#"{"scenario": "nedc", "fault_memory": {"plant": [], "vcu": [{"name": "SOC_LOW", "code": 32}, {"name": "X"}]},
                "duration_completed": true, "notes": ["a note"]}"#,
        )
        .map_err(|e| e.to_string())?;
        let n = numbers(&v)?;
        assert_eq!(n.values.get("fault_memory.vcu"), Some(&2.0));
        assert_eq!(n.values.get("fault_memory.plant"), Some(&0.0));
        assert_eq!(n.values.get("duration_completed"), Some(&1.0));
        // A criterion's name for a nested count.
        let v: serde_json::Value = serde_json::from_str(
            r#"{"scenario": "nedc", "diag": {"vcu": {"calibration_writes": 2, "ecu_resets": 1}}}"#,
        )
        .map_err(|e| e.to_string())?;
        let n = numbers(&v)?;
        assert_eq!(
            n.aliases.get("calibration_writes.vcu").map(String::as_str),
            Some("diag.vcu.calibration_writes")
        );
        assert!(!n.values.contains_key("ecu_resets.vcu"), "listed once, under its summary.json name");
        Ok(())
    }

    #[test]
    fn every_criterion_of_a_summary_is_a_gate_name_compare_finds() -> Result<(), Box<dyn std::error::Error>> {
        // A real summary's JSON: each criterion's name reads a number (or a null)
        // in it, so a gate can take any name a [pass] table takes.
        let (frames, meta) = (Vec::new(), crate::RunMeta::new("nedc", crate::Mode::Mem, "mem"));
        let reports = [
            crate::NodeReport { node: "plant".into(), ..Default::default() },
            crate::NodeReport { node: "vcu".into(), ..Default::default() },
        ];
        let s = crate::analyze(frames, &meta, &reports).summary;
        let n = numbers(&serde_json::to_value(&s)?)?;
        for m in crate::METRICS {
            let name = n.aliases.get(m.name).map_or(m.name, String::as_str);
            assert!(n.values.contains_key(name) || n.is_null(name), "{} not in summary.json", m.name);
        }
        Ok(())
    }

    #[test]
    fn a_trace_that_ends_early_is_not_called_the_same() -> Result<(), Box<dyn std::error::Error>> {
        let s = r#"{"scenario": "nedc", "tick_jitter_us": {"vcu": null}}"#;
        let a = "time_s,speed_kmh\n0.00,0\n0.01,1\n0.02,2\n0.03,3\n";
        let b = "time_s,speed_kmh\n0.00,0\n0.01,1\n";
        let (base, [x, y]) = runs("early", [(s, Some(a)), (s, Some(b))])?;
        let c = compare(&x, &y, &[], &BTreeMap::new());
        let gate: Gate = "tick_jitter_us.vcu.p99=+1".parse()?;
        let null =
            compare(&x, &y, &[gate], &BTreeMap::new()).err().map(|e| e.to_string()).unwrap_or_default();
        let tol: BTreeMap<String, f64> = [("speedkmh".to_string(), 5.0)].into();
        let typo = compare(&x, &y, &[], &tol).err().map(|e| e.to_string()).unwrap_or_default();
        let _ = std::fs::remove_dir_all(&base);
        let c = c?;
        assert_eq!((c.rows_compared, c.rows_unmatched), (2, [2, 0]));
        assert!(c.markdown().contains("Not compared: 2 rows of A and 0 rows of B"), "{}", c.markdown());
        assert!(null.contains("is not measured in either run"), "{null}");
        assert!(typo.contains("speedkmh is not a column compare checks; give one of: speed_kmh"), "{typo}");
        Ok(())
    }

    #[test]
    fn gates_parse() {
        let g: Gate = "energy_kwh=+5%".parse().expect("gate");
        assert_eq!((g.direction, g.limit), (Direction::Up, Limit::Relative(0.05)));
        let g: Gate = "speed_rms_error_kmh=+0.2".parse().expect("gate");
        assert_eq!((g.direction, g.limit), (Direction::Up, Limit::Absolute(0.2)));
        let g: Gate = "distance_km=-1%".parse().expect("gate");
        assert_eq!(g.direction, Direction::Down);
        let g: Gate = "soc_end=~0.5".parse().expect("gate");
        assert_eq!(g.direction, Direction::Either);
        for bad in ["energy_kwh", "=+5%", "energy_kwh=5%", "energy_kwh=+x", "energy_kwh=+-1", "e=+inf"] {
            assert!(bad.parse::<Gate>().is_err(), "{bad}");
        }
    }

    #[test]
    fn judging() {
        let row = MetricRow { metric: "m".into(), a: Some(10.0), b: Some(10.4) };
        let g = |s: &str| s.parse::<Gate>().expect("gate");
        assert!(judge(&g("m=+5%"), &row).0);
        assert!(!judge(&g("m=+3%"), &row).0);
        assert!(!judge(&g("m=+0.2"), &row).0);
        assert!(judge(&g("m=-0.1"), &row).0, "an increase never fails a decrease gate");
        assert!(!judge(&g("m=~0.3"), &row).0);
    }
}
