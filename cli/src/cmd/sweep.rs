//! `evsil sweep SCENARIO --set KEY=V1,V2,... [--set ...]`: a calibration grid.
//!
//! Every `--set` with more than one value is an axis; the grid is their
//! cartesian product (a `--set` with one value applies to every point). Each
//! point is a whole `evsil run SCENARIO --bus mem` (the in-process engine:
//! the same frames and results as a lockstep run over the bus), with its run
//! directory under `OUT/points/`. Points run in parallel on `--jobs` threads
//! (default: every core); each run is deterministic, so the table does not
//! depend on the order they finish in.
//!
//! Written to `OUT` (default `runs/sweep-<scenario>-<UTC time>/`):
//! `sweep.csv` and `sweep.md` (one row per point: the swept values and the
//! summary metrics), and for a one-dimensional sweep over numbers
//! `sweep.png` (speed RMS error and consumption against the swept value).
//!
//! Several scenarios make a suite: the grid runs for each (a `scenario`
//! column in the tables, no plot); without `--set` one point per scenario.
//!
//! With `--ray ADDRESS` the points run as Ray tasks instead (`ray.rs`, the
//! harness package's driver; docs/sweep.md): same table, same plot.
//!
//! Every value is checked before anything runs; an error names the key and
//! the value. Exit status: 0 every point ran and met the scenario's pass
//! criteria, 1 some point failed its criteria or could not run (the table
//! says which), 2 usage or set-up errors.

use anyhow::{bail, Context, Result};
use evsil_report::{self as report, Mode, Summary};
use evsil_run::timefmt;
use evsil_run::{execute, resolve, Resolved, RunRequest};
use rayon::prelude::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

mod ray;

/// Largest grid a sweep accepts (a typo like `--set x=1,...` with a huge
/// list should not start a day of work).
pub const MAX_POINTS: usize = 10_000;

/// Arguments of `evsil sweep`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A scenario name from `evsil scenarios` or a path to a scenario TOML. Several: a suite,
    /// the grid runs for each of them (the table gets a `scenario` column).
    #[arg(required = true, num_args = 1..)]
    pub scenario: Vec<String>,
    /// A swept key and its values, e.g. --set driver.kp=0.5,1,2,5 (repeatable: the grid is the
    /// cartesian product). One value applies to every point, as in `evsil run --set`.
    #[arg(long = "set", short = 's', value_name = "KEY=V1,V2,...")]
    pub set: Vec<String>,
    /// The sweep directory (default runs/sweep-<scenario>-<UTC time>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Points run at the same time (default: the number of cores).
    #[arg(long, short = 'j')]
    pub jobs: Option<usize>,
    /// No per-point progress lines.
    #[arg(long, short)]
    pub quiet: bool,
    /// Run the points as Ray tasks: `local` (a private Ray on this machine, --jobs CPUs) or a
    /// cluster's address (HOST:PORT of its head, ray://HOST:PORT, auto). Needs Python with `ray`
    /// (--ray-python) and the evsil binary and the scenario files on every worker (docs/sweep.md).
    #[arg(long, value_name = "ADDRESS|local")]
    pub ray: Option<String>,
    /// The evsil binary's path on the Ray workers (default: this binary's path).
    #[arg(long, value_name = "PATH", requires = "ray")]
    pub ray_evsil: Option<PathBuf>,
    /// The Python that runs the Ray driver (default: $EVSIL_PYTHON, else the checkout's
    /// .venv/bin/python, else python3).
    #[arg(long, value_name = "PATH", requires = "ray")]
    pub ray_python: Option<PathBuf>,
    /// Retries of a point whose Ray worker died mid-run.
    #[arg(long, value_name = "N", default_value_t = 3, requires = "ray")]
    pub ray_retries: u32,
}

/// One `--set`: a key and the values it takes.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Dotted key (`driver.kp`).
    pub key: String,
    /// Values as given (TOML or plain strings, as `evsil run --set` reads them).
    pub values: Vec<String>,
}

/// Splits `KEY=V1,V2,...` at the top-level commas (commas inside `[...]`,
/// `{...}` or quotes belong to the value: `--set road.profile.grade_pct=[0,5],[0,8]`).
pub fn parse_axis(set: &str) -> Result<Axis> {
    let Some((key, raw)) = set.split_once('=') else {
        bail!("--set {set}: expected KEY=V1,V2,..., for example --set driver.kp=0.5,1,2");
    };
    let key = key.trim();
    if key.is_empty() {
        bail!("--set {set}: empty key");
    }
    let mut values = Vec::new();
    let mut depth = 0i32;
    let mut quote: Option<char> = None;
    let mut cur = String::new();
    for c in raw.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), _) => {}
            (None, '"' | '\'') => quote = Some(c),
            (None, '[' | '{') => depth += 1,
            (None, ']' | '}') => depth -= 1,
            (None, ',') if depth == 0 => {
                values.push(std::mem::take(&mut cur));
                continue;
            }
            _ => {}
        }
        cur.push(c);
    }
    if quote.is_some() || depth != 0 {
        bail!("--set {set}: unbalanced quotes or brackets in the values");
    }
    values.push(cur);
    let values: Vec<String> = values.into_iter().map(|v| v.trim().to_string()).collect();
    if let Some(i) = values.iter().position(String::is_empty) {
        bail!("--set {set}: value {} is empty (values are separated by single commas)", i + 1);
    }
    Ok(Axis { key: key.to_string(), values })
}

/// One point of the grid: its `KEY=VALUE` overrides, in axis order.
pub type Point = Vec<(String, String)>;

/// The grid: every combination of the axes' values, the first axis varying
/// slowest. Each point is a list of `KEY=VALUE` overrides.
pub fn grid(axes: &[Axis]) -> Vec<Point> {
    let mut points: Vec<Point> = vec![Vec::new()];
    for a in axes {
        points = points
            .into_iter()
            .flat_map(|p| {
                a.values.iter().map(move |v| {
                    let mut q = p.clone();
                    q.push((a.key.clone(), v.clone()));
                    q
                })
            })
            .collect();
    }
    points
}

fn sets_of(point: &[(String, String)]) -> Vec<String> {
    point.iter().map(|(k, v)| format!("{k}={v}")).collect()
}

fn label_of(point: &[(String, String)], fixed: &[&Axis]) -> String {
    let swept: Vec<String> = point
        .iter()
        .filter(|(k, _)| !fixed.iter().any(|a| &a.key == k))
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    if swept.is_empty() {
        "base".into()
    } else {
        swept.join(" ")
    }
}

/// A directory-name-safe form of a point's label.
fn dir_name(index: usize, label: &str) -> String {
    let safe: String = label
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_' | '=') { c } else { '_' })
        .take(80)
        .collect();
    format!("{index:03}-{safe}")
}

/// What one point gave.
#[derive(Debug, Clone)]
pub struct PointResult {
    /// Position in the grid.
    pub index: usize,
    /// The point's scenario (its name), shown when the sweep runs a suite.
    pub scenario: String,
    /// The point's `KEY=VALUE` overrides (swept and fixed).
    pub assignments: Vec<(String, String)>,
    /// Its run directory.
    pub dir: PathBuf,
    /// The metrics of the run's summary, if it ran.
    pub metrics: Option<Metrics>,
    /// Why it did not run or did not finish.
    pub failure: Option<String>,
    /// Wall time of the whole point (run, analysis, files), s.
    pub wall_s: f64,
}

impl PointResult {
    /// Ran and met the scenario's pass criteria.
    pub fn pass(&self) -> bool {
        self.failure.is_none() && self.metrics.as_ref().is_some_and(|m| m.pass)
    }
}

/// What the table takes from a point's `summary.json`: the [`COLUMNS`] and
/// the verdict. Read from the summary's JSON form, so a point run here and a
/// point run on a Ray worker (which sends its summary.json back) give the
/// same row, bit for bit.
#[derive(Debug, Clone, PartialEq)]
pub struct Metrics {
    /// One value per [`COLUMNS`] entry (None: null in the summary).
    pub values: Vec<Option<f64>>,
    /// The summary's `pass`.
    pub pass: bool,
}

impl Metrics {
    /// From a summary's JSON object (`summary.json`); missing fields are None.
    pub fn from_json(summary: &serde_json::Value) -> Self {
        Self {
            values: COLUMNS
                .iter()
                .map(|(name, _)| summary.get(name).and_then(serde_json::Value::as_f64))
                .collect(),
            pass: summary.get("pass").and_then(serde_json::Value::as_bool).unwrap_or(false),
        }
    }

    /// From a run's summary.
    pub fn of(summary: &Summary) -> Self {
        match serde_json::to_value(summary) {
            Ok(v) => Self::from_json(&v),
            Err(_) => Self { values: vec![None; COLUMNS.len()], pass: false },
        }
    }

    /// A column's value by name.
    pub fn get(&self, column: &str) -> Option<f64> {
        COLUMNS.iter().position(|(n, _)| *n == column).and_then(|i| self.values.get(i).copied().flatten())
    }

    /// The simulated time (`sim_time_s`), 0 when missing.
    pub fn sim_time_s(&self) -> f64 {
        self.get("sim_time_s").unwrap_or(0.0)
    }
}

/// Checks every value on its own (so an error names one key and one value),
/// then returns the grid's points, each resolved.
fn check(spec: &str, axes: &[Axis]) -> Result<Vec<(Point, Resolved)>> {
    for (i, a) in axes.iter().enumerate() {
        if axes[..i].iter().any(|b| b.key == a.key) {
            bail!("--set {}: the key is given twice; list all its values in one --set", a.key);
        }
    }
    let fixed: Vec<String> = axes
        .iter()
        .filter(|a| a.values.len() == 1)
        .filter_map(|a| a.values.first().map(|v| format!("{}={v}", a.key)))
        .collect();
    for a in axes.iter().filter(|a| a.values.len() > 1) {
        for v in &a.values {
            let mut sets = fixed.clone();
            sets.push(format!("{}={v}", a.key));
            resolve(spec, &sets).with_context(|| format!("--set {}={v}", a.key))?;
        }
    }
    let points = grid(axes);
    if points.len() > MAX_POINTS {
        bail!("the grid has {} points, more than {MAX_POINTS}: sweep fewer values at a time", points.len());
    }
    points
        .into_iter()
        .map(|p| {
            let r =
                resolve(spec, &sets_of(&p)).with_context(|| format!("point {}", sets_of(&p).join(" ")))?;
            Ok((p, r))
        })
        .collect()
}

/// Runs `evsil sweep`.
pub fn run(args: Args) -> Result<ExitCode> {
    let axes = args.set.iter().map(|s| parse_axis(s)).collect::<Result<Vec<_>>>()?;
    if axes.is_empty() && args.scenario.len() < 2 {
        bail!("nothing to sweep: give --set KEY=V1,V2,... or several scenarios (a suite)");
    }
    let mut points = Vec::new();
    let mut specs: Vec<&str> = Vec::new();
    for spec in &args.scenario {
        let these = check(spec, &axes)?;
        specs.extend(std::iter::repeat_n(spec.as_str(), these.len()));
        points.extend(these);
    }
    if points.len() > MAX_POINTS {
        bail!(
            "the suite's grid has {} points, more than {MAX_POINTS}: sweep fewer values at a time",
            points.len()
        );
    }
    let Some((_, first)) = points.first() else { bail!("the grid is empty") };
    let suite = args.scenario.len() > 1;
    let name = if suite {
        let names: Vec<&str> = points.iter().map(|(_, r)| r.doc.name.as_str()).collect();
        let mut uniq: Vec<&str> = Vec::new();
        for n in names {
            if !uniq.contains(&n) {
                uniq.push(n);
            }
        }
        uniq.join(", ")
    } else {
        first.doc.name.clone()
    };
    let dir_stem = if suite { "suite".to_string() } else { name.clone() };
    let out = match &args.out {
        Some(o) => o.clone(),
        None => PathBuf::from("runs")
            .join(format!("sweep-{dir_stem}-{}", timefmt::compact_utc(timefmt::now_secs()))),
    };
    let jobs = match args.jobs {
        Some(0) => bail!("--jobs 0: give at least 1 (or leave it out for one per core)"),
        Some(j) => j,
        None => std::thread::available_parallelism().map_or(1, std::num::NonZero::get),
    };
    std::fs::create_dir_all(out.join("points"))
        .with_context(|| format!("cannot create the sweep directory {}", out.display()))?;
    let swept: Vec<&Axis> = axes.iter().filter(|a| a.values.len() > 1).collect();
    let fixed: Vec<&Axis> = axes.iter().filter(|a| a.values.len() == 1).collect();
    let on = match &args.ray {
        None => format!("on {jobs} thread(s) (in process)"),
        Some(a) if a == "local" => format!("on a local Ray with {jobs} CPU(s)"),
        Some(a) => format!("on the Ray cluster at {a}"),
    };
    eprintln!(
        "evsil sweep {name}: {} point(s) over {} {on} -> {}",
        points.len(),
        if swept.is_empty() {
            "no axis".to_string()
        } else {
            swept.iter().map(|a| a.key.as_str()).collect::<Vec<_>>().join(" x ")
        },
        out.display()
    );
    let started = Instant::now();
    let total = points.len();
    let labels: Vec<String> = points
        .iter()
        .map(|(a, r)| {
            let l = label_of(a, &fixed);
            if suite {
                format!("{} {l}", r.doc.name)
            } else {
                l
            }
        })
        .collect();
    let dirs: Vec<PathBuf> =
        labels.iter().enumerate().map(|(i, l)| out.join("points").join(dir_name(i, l))).collect();
    let mut results: Vec<PointResult> = if let Some(address) = &args.ray {
        let opts = ray::RayOptions {
            address: address.clone(),
            evsil: match &args.ray_evsil {
                Some(p) => p.clone(),
                None => std::env::current_exe()
                    .context("cannot find this evsil binary's path; give --ray-evsil")?,
            },
            python: args.ray_python.clone().unwrap_or_else(ray::RayOptions::python_default),
            max_retries: args.ray_retries,
            jobs,
        };
        ray::run_points(&opts, &specs, &points, &dirs, &labels, &out, args.quiet)?
    } else {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(jobs)
            .thread_name(|i| format!("evsil-sweep-{i}"))
            .build()
            .context("cannot start the sweep's threads")?;
        let done = std::sync::atomic::AtomicUsize::new(0);
        pool.install(|| {
            points
                .par_iter()
                .enumerate()
                .map(|(index, (assignments, resolved))| {
                    let label = labels.get(index).map_or("", String::as_str);
                    let dir = dirs.get(index).cloned().unwrap_or_default();
                    let r = run_point(index, assignments, resolved, dir);
                    let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                    if !args.quiet {
                        eprintln!("  [{n}/{total}] {label}: {}", one_line(&r));
                    }
                    r
                })
                .collect()
        })
    };
    results.sort_by_key(|r| r.index);
    let wall = started.elapsed().as_secs_f64();
    let written = write_results(&out, &name, suite, &swept, &results)?;
    let passed = results.iter().filter(|r| r.pass()).count();
    let failed: Vec<&PointResult> = results.iter().filter(|r| r.failure.is_some()).collect();
    let sim: f64 = results.iter().filter_map(|r| r.metrics.as_ref()).map(Metrics::sim_time_s).sum();
    eprintln!(
        "  {total} point(s) in {wall:.2} s ({:.0} s simulated, {:.0}x real time); {passed} met the pass criteria",
        sim,
        if wall > 0.0 { sim / wall } else { 0.0 }
    );
    for f in &failed {
        eprintln!("  point {} did not run: {}", f.index, f.failure.as_deref().unwrap_or(""));
    }
    for w in &written {
        eprintln!("  wrote {}", w.display());
    }
    Ok(if passed == total { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn run_point(
    index: usize,
    assignments: &[(String, String)],
    resolved: &Resolved,
    dir: PathBuf,
) -> PointResult {
    let t0 = Instant::now();
    let req = RunRequest {
        resolved,
        out: dir.clone(),
        mode: Mode::Mem,
        bus: "mem".into(),
        rt: false,
        interactive: false,
    };
    let (metrics, failure) = match execute(&req) {
        Ok(r) => (Some(Metrics::of(&r.analysis.summary)), r.failure),
        // As anyhow: `{:#}` then prints the cause chain.
        Err(e) => (None, Some(format!("{:#}", anyhow::Error::from(e)))),
    };
    PointResult {
        index,
        scenario: resolved.doc.name.clone(),
        assignments: assignments.to_vec(),
        dir,
        metrics,
        failure,
        wall_s: t0.elapsed().as_secs_f64(),
    }
}

pub(crate) fn one_line(r: &PointResult) -> String {
    match (&r.metrics, &r.failure) {
        (_, Some(f)) => format!("FAILED: {f}"),
        (Some(s), None) => format!(
            "RMS error {} km/h, {} kWh/100 km{} ({:.2} s)",
            fmt_opt(s.get("speed_rms_error_kmh"), 3),
            fmt_opt(s.get("consumption_kwh_per_100km"), 2),
            if s.pass { "" } else { ", pass criteria NOT met" },
            r.wall_s
        ),
        (None, None) => "no result".into(),
    }
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.digits$}"))
}

/// The metric columns of the table: the summary field (`summary.json` key,
/// see docs/report.md) and its unit.
type Column = (&'static str, &'static str);

pub const COLUMNS: &[Column] = &[
    ("speed_rms_error_kmh", "km/h"),
    ("consumption_kwh_per_100km", "kWh/100 km"),
    ("energy_kwh", "kWh"),
    ("regen_kwh", "kWh"),
    ("t_0_50_s", "s"),
    ("t_0_100_s", "s"),
    ("v_max_kmh", "km/h"),
    ("distance_km", "km"),
    ("soc_end", "%"),
    ("sim_time_s", "s"),
];

/// A CSV cell: quoted when it holds a comma, quote or newline.
fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn value_of<'a>(r: &'a PointResult, key: &str) -> &'a str {
    r.assignments.iter().find(|(k, _)| k == key).map_or("", |(_, v)| v.as_str())
}

/// `sweep.csv`: full precision, one row per point.
pub fn csv_table(suite: bool, swept: &[&Axis], results: &[PointResult]) -> String {
    let mut out = String::from(if suite { "point,scenario" } else { "point" });
    for a in swept {
        let _ = write!(out, ",{}", csv_cell(&a.key));
    }
    for (name, _) in COLUMNS {
        let _ = write!(out, ",{name}");
    }
    out.push_str(",pass,failure,wall_time_s,dir\n");
    for r in results {
        let _ = write!(out, "{}", r.index);
        if suite {
            let _ = write!(out, ",{}", csv_cell(&r.scenario));
        }
        for a in swept {
            let _ = write!(out, ",{}", csv_cell(value_of(r, &a.key)));
        }
        for i in 0..COLUMNS.len() {
            let v = r.metrics.as_ref().and_then(|m| m.values.get(i).copied().flatten());
            let _ = write!(out, ",{}", v.map(|x| format!("{x}")).unwrap_or_default());
        }
        let _ = writeln!(
            out,
            ",{},{},{:.3},{}",
            r.pass(),
            csv_cell(r.failure.as_deref().unwrap_or("")),
            r.wall_s,
            csv_cell(&r.dir.display().to_string())
        );
    }
    out
}

/// `sweep.md`: the table for people.
pub fn markdown_table(
    name: &str,
    suite: bool,
    swept: &[&Axis],
    fixed: &[String],
    results: &[PointResult],
) -> String {
    let mut out = format!("# Sweep of {name}\n\n");
    if !fixed.is_empty() {
        let _ = writeln!(out, "Fixed: `{}`.\n", fixed.join("`, `"));
    }
    let _ = writeln!(
        out,
        "{} point(s), each `evsil run {} --bus mem`; run directories under `points/`.\n",
        results.len(),
        if suite { "SCENARIO" } else { name }
    );
    let shown: [(&str, &str, usize); 7] = [
        ("speed RMS error", "km/h", 0),
        ("consumption", "kWh/100 km", 1),
        ("energy", "kWh", 2),
        ("regen", "kWh", 3),
        ("0-50", "s", 4),
        ("v_max", "km/h", 6),
        ("SOC end", "%", 8),
    ];
    out.push('|');
    out.push_str(" # |");
    if suite {
        out.push_str(" scenario |");
    }
    for a in swept {
        let _ = write!(out, " `{}` |", a.key);
    }
    for (h, unit, _) in &shown {
        let _ = write!(out, " {h} ({unit}) |");
    }
    out.push_str(" pass |\n|");
    for _ in 0..1 + usize::from(suite) + swept.len() + shown.len() + 1 {
        out.push_str("---|");
    }
    out.push('\n');
    for r in results {
        let _ = write!(out, "| {} |", r.index);
        if suite {
            let _ = write!(out, " {} |", r.scenario.replace('|', "\\|"));
        }
        for a in swept {
            let _ = write!(out, " {} |", value_of(r, &a.key).replace('|', "\\|"));
        }
        for (_, _, col) in &shown {
            let v = r.metrics.as_ref().and_then(|m| m.values.get(*col).copied().flatten());
            let digits = if *col == 0 { 3 } else { 2 };
            let _ = write!(out, " {} |", fmt_opt(v, digits));
        }
        let verdict = match (&r.failure, r.pass()) {
            (Some(_), _) => "did not run",
            (None, true) => "yes",
            (None, false) => "**no**",
        };
        let _ = writeln!(out, " {verdict} |");
    }
    for r in results.iter().filter(|r| r.failure.is_some()) {
        let _ = writeln!(out, "\nPoint {}: {}", r.index, r.failure.as_deref().unwrap_or(""));
    }
    out
}

fn write_results(
    out: &Path,
    name: &str,
    suite: bool,
    swept: &[&Axis],
    results: &[PointResult],
) -> Result<Vec<PathBuf>> {
    let fixed: Vec<String> = results
        .first()
        .map(|r| {
            r.assignments
                .iter()
                .filter(|(k, _)| !swept.iter().any(|a| &a.key == k))
                .map(|(k, v)| format!("{k}={v}"))
                .collect()
        })
        .unwrap_or_default();
    let mut written = Vec::new();
    let csv = out.join("sweep.csv");
    std::fs::write(&csv, csv_table(suite, swept, results))
        .with_context(|| format!("cannot write {}", csv.display()))?;
    written.push(csv);
    let md = out.join("sweep.md");
    let mut text = markdown_table(name, suite, swept, &fixed, results);
    if let ([axis], false) = (swept, suite) {
        let png = out.join("sweep.png");
        match plot_1d(&png, name, axis, results) {
            Ok(true) => {
                text.push_str("\n![speed RMS error and consumption against the swept value](sweep.png)\n");
                written.push(png);
            }
            Ok(false) => {}
            Err(e) => {
                tracing::warn!("sweep.png not drawn: {e}");
                let _ = writeln!(text, "\nsweep.png could not be drawn: {e}");
            }
        }
    }
    std::fs::write(&md, text).with_context(|| format!("cannot write {}", md.display()))?;
    written.push(md);
    Ok(written)
}

/// `sweep.png` for a one-dimensional sweep over numbers (drawn by
/// [`report::plot::sweep_1d`]). Ok(false): the values are not all numbers.
fn plot_1d(path: &Path, name: &str, axis: &Axis, results: &[PointResult]) -> Result<bool, String> {
    let points: Option<Vec<report::plot::SweepPoint>> = results
        .iter()
        .map(|r| {
            let x = value_of(r, &axis.key).parse::<f64>().ok()?;
            let m = r.metrics.as_ref();
            Some(report::plot::SweepPoint {
                x,
                speed_rms_error_kmh: m.and_then(|m| m.get("speed_rms_error_kmh")),
                consumption_kwh_per_100km: m.and_then(|m| m.get("consumption_kwh_per_100km")),
            })
        })
        .collect();
    let Some(points) = points else { return Ok(false) };
    report::plot::sweep_1d(path, name, &axis.key, &points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_split_at_top_level_commas_only() -> Result<()> {
        let a = parse_axis("driver.kp=0.5, 1,2,5")?;
        assert_eq!(a.key, "driver.kp");
        assert_eq!(a.values, ["0.5", "1", "2", "5"]);
        let a = parse_axis("road.profile.grade_pct=[0,5],[0, 8]")?;
        assert_eq!(a.values, ["[0,5]", "[0, 8]"]);
        let a = parse_axis("cycle.name=\"a,b\",nedc")?;
        assert_eq!(a.values, ["\"a,b\"", "nedc"]);
        Ok(())
    }

    #[test]
    fn bad_axes_name_the_problem() {
        let msg = |s: &str| parse_axis(s).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(msg("driver.kp").contains("KEY=V1,V2"));
        assert!(msg("=1,2").contains("empty key"));
        assert!(msg("driver.kp=1,,2").contains("value 2 is empty"));
        assert!(msg("driver.kp=[1,2").contains("unbalanced"));
    }

    #[test]
    fn grid_is_the_cartesian_product_first_axis_slowest() {
        let axes = [
            Axis { key: "a".into(), values: vec!["1".into(), "2".into()] },
            Axis { key: "b".into(), values: vec!["x".into(), "y".into(), "z".into()] },
        ];
        let g = grid(&axes);
        assert_eq!(g.len(), 6);
        let flat: Vec<String> = g.iter().map(|p| sets_of(p).join(" ")).collect();
        assert_eq!(flat[0], "a=1 b=x");
        assert_eq!(flat[2], "a=1 b=z");
        assert_eq!(flat[3], "a=2 b=x");
        assert_eq!(grid(&[]).len(), 1);
    }

    #[test]
    fn tables_hold_every_point_and_quote_csv_cells() {
        let axis = Axis { key: "driver.kp".into(), values: vec!["0.5".into(), "1".into()] };
        let results = vec![
            PointResult {
                index: 0,
                scenario: "nedc".into(),
                assignments: vec![("driver.kp".into(), "0.5".into())],
                dir: PathBuf::from("p/000"),
                metrics: None,
                failure: Some("bad, value".into()),
                wall_s: 0.5,
            },
            PointResult {
                index: 1,
                scenario: "accel-50".into(),
                assignments: vec![("driver.kp".into(), "1".into())],
                dir: PathBuf::from("p/001"),
                metrics: None,
                failure: None,
                wall_s: 0.25,
            },
        ];
        let csv = csv_table(false, &[&axis], &results);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3);
        assert!(lines[0].starts_with("point,driver.kp,speed_rms_error_kmh,consumption_kwh_per_100km"));
        assert!(lines[1].contains(",false,\"bad, value\",0.500,p/000"), "{}", lines[1]);
        let md = markdown_table("nedc", false, &[&axis], &[], &results);
        assert!(md.contains("| 0 | 0.5 |"), "{md}");
        assert!(md.contains("did not run"), "{md}");
        // A suite: a scenario column after the point number.
        let csv = csv_table(true, &[&axis], &results);
        assert!(csv.starts_with("point,scenario,driver.kp,"), "{csv}");
        assert!(csv.lines().nth(2).is_some_and(|l| l.starts_with("1,accel-50,1,")), "{csv}");
        let md = markdown_table("nedc, accel-50", true, &[&axis], &[], &results);
        assert!(md.contains("| 1 | accel-50 | 1 |"), "{md}");
    }
}
