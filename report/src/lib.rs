//! # evsil-report: from the recorded CAN frames of a run to its results
//!
//! `evsil run` feeds every frame it logs to a [`TraceBuilder`] and, at the
//! end, hands the trace to [`analyze_trace`] with the run's metadata
//! ([`RunMeta`]) and the nodes' exit reports ([`NodeReport`]); [`analyze`]
//! and [`analyze_log`] do the same from frames in memory or a recorded log.
//! [`Analysis::write`] then writes, into the run directory:
//!
//! * `trace.csv`: one row per plant tick (the plant state of tick k and the
//!   VCU's answer to it), see [`trace`] and [`csv`];
//! * `summary.json`: the metrics ([`Summary`]) and pass-criteria verdicts;
//! * `speed.png`, `pedals.png`, `torque.png`, `battery.png` and, for
//!   scenarios with a target speed, `accel.png`;
//! * `report.md`: all of it for people.
//!
//! Nothing here touches a process, a socket or a clock: the same frames give
//! the same trace.csv and summary.json, byte for byte. Frames that are
//! missing, corrupted or foreign are counted, never fatal. Field definitions:
//! `docs/report.md`.

pub mod compare;
pub mod criteria;
pub mod csv;
pub mod error;
pub mod fixed;
pub mod frames;
pub mod junit;
pub mod markdown;
pub mod meta;
pub mod plot;
pub mod summary;
pub mod trace;

// The API as `evsil run` and the tests see it.
pub use criteria::{check, load_criteria, Criteria, Criterion, Expect, MetricValue, Verdict, METRICS};
pub use error::ReportError;
pub use meta::{Mode, NodeReport, PerSide, Percentiles, RecorderCounts, RunMeta, Side};
pub use summary::Summary;
pub use trace::{Trace, TraceBuilder, TraceRow};

use evsil_dbc::{CanFrame, Timestamp};
use evsil_node::protocol::Session;
use std::path::{Path, PathBuf};

/// A run, analysed: the trace, its summary and the notes for the report.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// The trace and the frame counts.
    pub trace: Trace,
    /// Metrics and verdicts.
    pub summary: Summary,
    /// Observations about the run (incomplete log, bad frames, missing reports, ...).
    pub notes: Vec<String>,
}

/// Analyses a run's recorded frames, in recording order.
pub fn analyze(
    frames: impl IntoIterator<Item = (Timestamp, CanFrame)>,
    meta: &RunMeta,
    reports: &[NodeReport],
) -> Analysis {
    let frames = frames.into_iter();
    // The plant sends about 6 frames a tick and the VCU 3-4: reserve the rows once.
    let mut builder = TraceBuilder::with_capacity(frames.size_hint().0 / 9).session(meta.session);
    for (_, frame) in frames {
        builder.push(&frame);
    }
    analyze_trace(builder.finish(), meta, reports)
}

/// Analyses a recorded candump log (`bus.log`): [`read_log`], then
/// [`analyze_trace`], with what reading the log noticed among the notes.
/// Fails only if the file cannot be opened.
pub fn analyze_log(path: &Path, meta: &RunMeta, reports: &[NodeReport]) -> Result<Analysis, ReportError> {
    let read = read_log(path, meta.session)?;
    let mut a = analyze_trace(read.trace, meta, reports);
    a.notes.extend(read.notes);
    Ok(a)
}

/// A candump log read back into its trace.
#[derive(Debug, Clone)]
pub struct LogTrace {
    /// The trace of the frames read.
    pub trace: Trace,
    /// What was wrong with the log, for the report's notes (none for a
    /// complete log as evsil writes it).
    pub notes: Vec<String>,
}

/// Reads a candump log into its trace, frame by frame as
/// [`TraceBuilder::push_logged`] takes them. Lines that are not classic CAN
/// frames are skipped and noted; an incomplete last line (a node or the
/// recorder crashed mid-line) is dropped and noted with its number; a read
/// error or a line too long to be a candump line ends the log early (noted
/// too), so whatever was recorded is still read. Fails only if the file
/// cannot be opened.
pub fn read_log(path: &Path, session: Option<Session>) -> Result<LogTrace, ReportError> {
    use evsil_dbc::log::LogError;
    let reader = evsil_dbc::log::candump::Reader::open(path)
        .map_err(|source| ReportError::Read { path: path.to_path_buf(), source })?;
    let mut builder = TraceBuilder::new().session(session);
    let (mut skipped, mut first_bad, mut stopped, mut truncated) = (0u64, None, None, None);
    for record in reader {
        match record {
            Ok(r) => builder.push_logged(&r.interface, &r.frame),
            Err(e) if e.is_truncated() => truncated = Some(e.to_string()),
            Err(e @ (LogError::Io(_) | LogError::TooLong { .. })) => stopped = Some(e.to_string()),
            Err(e) => {
                skipped += 1;
                first_bad.get_or_insert_with(|| e.to_string());
            }
        }
    }
    let mut notes = Vec::new();
    if let Some(first) = first_bad {
        notes.push(format!("{}: {skipped} lines skipped (first: {first})", path.display()));
    }
    if let Some(t) = truncated {
        notes.push(format!("{}: {t}; that line was dropped, the frames before it analysed", path.display()));
    }
    if let Some(e) = stopped {
        notes.push(format!("{}: reading stopped early: {e}", path.display()));
    }
    Ok(LogTrace { trace: builder.finish(), notes })
}

/// Completes the analysis of a trace built frame by frame (e.g. while recording).
pub fn analyze_trace(trace: Trace, meta: &RunMeta, reports: &[NodeReport]) -> Analysis {
    let mut summary = summary::summarize(&trace, meta, reports);
    summary.criteria = check(&meta.criteria, &summary);
    summary.failure = meta.failure.clone().or_else(|| incomplete(&trace, &summary));
    summary.pass = summary.failure.is_none() && summary.criteria.iter().all(|v| v.pass);
    let notes = notes(&trace, &summary, meta, reports);
    Analysis { trace, summary, notes }
}

/// Why a log whose run went well by its caller's account still shows an
/// incomplete run: no tick at all, or no `TickEnd`.
fn incomplete(trace: &Trace, s: &Summary) -> Option<String> {
    if trace.rows.is_empty() {
        Some("the run did not complete: no plant tick (SIL_Tick) in the log".to_string())
    } else if !s.scenario_completed {
        Some(format!(
            "the run did not complete: the log ends at {} s (tick {}) without the plant's last tick (TickEnd)",
            MetricValue::Number(s.sim_time_s),
            s.ticks
        ))
    } else {
        None
    }
}

/// Backwards speed worth a note, km/h (a few LSBs of VehicleSpeed are noise at standstill).
const ROLLBACK_NOTE_KMH: f64 = 0.5;
/// Backwards distance worth a note however slow, m.
const ROLLBACK_NOTE_M: f64 = 1.0;

fn notes(trace: &Trace, s: &Summary, meta: &RunMeta, reports: &[NodeReport]) -> Vec<String> {
    let mut n = Vec::new();
    if trace.rows.is_empty() {
        n.push("no plant tick (SIL_Tick) in the log: the trace is empty and no plot was drawn".to_string());
    }
    let by = summary::reports_by_side(reports);
    for side in Side::ALL {
        let name = side.name();
        // Both without the protocol's frames (see Summary::frames_protocol).
        let logged = *s.frames_logged.per_side().get(side);
        match (by.get(side), s.frames_sent.get(side)) {
            (Some(_), Some(sent)) if *sent > logged => {
                n.push(format!("log incomplete: {name} sent {sent} frames, {logged} logged"));
            }
            (Some(_), Some(sent)) if *sent < logged => n.push(format!(
                "{name}: {logged} frames logged with its IDs but it sent only {sent}: another sender used them"
            )),
            (None, _) => {
                let in_log = match side {
                    Side::Plant => trace.in_log.plant_stats.map(|x| x.plant_frames_sent),
                    Side::Vcu => trace.in_log.vcu_stats.map(|x| x.vcu_frames_sent),
                };
                let last = in_log.map_or(String::new(), |c| format!("; its last SIL_ stats frame counted {c} sent"));
                n.push(format!(
                    "{name} wrote no node report (did it crash?): its frames sent, E2E rejections and deadline \
                     misses are unknown{last}"
                ));
            }
            _ => {}
        }
    }
    for (r, side) in reports.iter().filter_map(|r| r.side().map(|s| (r, s))) {
        if r.lockstep_missing_frames > 0 {
            let peer = Side::ALL.iter().find(|s| **s != side).map_or("its peer", |s| s.name());
            n.push(format!(
                "{}: {} frames {peer} announced never arrived (lockstep: each such tick waited {} ms for them): \
                 frames on IDs the DBC does not give the {peer}, or lost",
                side.name(),
                r.lockstep_missing_frames,
                evsil_node::lockstep::MISSING_GRACE.as_millis()
            ));
        }
    }
    for r in reports {
        if r.side().is_none() {
            n.push(format!("ignored a node report from unknown node {:?}", r.node));
        }
    }
    for side in Side::ALL {
        let count = reports.iter().filter(|r| r.side() == Some(side)).count();
        if count > 1 {
            n.push(format!("{count} reports from {}: used the first", side.name()));
        }
    }
    let f = &trace.frames;
    if f.foreign > 0 {
        n.push(format!(
            "{} frames with IDs outside the DBC (another sender on the bus, or a node sending an ID the DBC \
             does not give it)",
            f.foreign
        ));
    }
    if f.tester_requests > 0 {
        n.push(format!("{} frames of a diagnostic tester's requests (0x7E0, 0x7DF)", f.tester_requests));
    }
    if s.frames_undecodable > 0 {
        n.push(format!(
            "{} frames with DBC IDs did not decode (plant {}, vcu {}): wrong length, not data, or a value \
             outside its value table; skipped",
            s.frames_undecodable, f.undecodable.plant, f.undecodable.vcu
        ));
    }
    if s.frames_e2e_invalid > 0 {
        n.push(format!(
            "{} frames failed their E2E CRC (plant {}, vcu {}): corrupted or forged; skipped",
            s.frames_e2e_invalid, f.e2e_invalid.plant, f.e2e_invalid.vcu
        ));
    }
    if trace.ticks.missing > 0 {
        // In real time a late plant skips ticks (its deadline misses): those
        // indices were never sent, not lost on the way.
        let skipped = if s.mode == Mode::Realtime { s.deadline_misses.plant.unwrap_or(0) } else { 0 };
        let skipped = skipped.min(trace.ticks.missing);
        let why = match (skipped, trace.ticks.missing - skipped) {
            (0, _) => String::new(),
            (k, 0) => {
                format!(" (all {k} skipped by the plant's late wake-ups, its deadline misses, not lost)")
            }
            (k, lost) => {
                format!(" ({k} skipped by the plant's late wake-ups, its deadline misses; {lost} lost)")
            }
        };
        n.push(format!(
            "{} tick markers (SIL_Tick) missing: those ticks have no row{why}",
            trace.ticks.missing
        ));
    }
    if trace.ticks.out_of_order > 0 {
        n.push(format!(
            "{} SIL_Tick frames out of sequence (repeated, replayed or forged) were ignored",
            trace.ticks.out_of_order
        ));
    }
    if trace.ticks.unanswered > 0 {
        n.push(format!(
            "{} ticks got no VCU frame in answer: their VCU columns hold earlier values (see the missing column)",
            trace.ticks.unanswered
        ));
    }
    // A real-time run that did not keep real time can still pass its criteria:
    // say so (a gate is deadline_misses.* = { max = 0 }).
    if s.mode == Mode::Realtime {
        let misses: Vec<String> = Side::ALL
            .iter()
            .filter_map(|&side| s.deadline_misses.get(side).filter(|m| *m > 0).map(|m| (side, m)))
            .map(|(side, m)| format!("{} {m} deadline misses", side.name()))
            .collect();
        if !misses.is_empty() {
            n.push(format!(
                "real time was not kept: {} (ticks a late wake-up skipped; worst wake-up in the nodes table; \
                 the plant integrates a stall as one step of at most 50 ms, so a longer one leaves the \
                 vehicle behind the scenario's clock); a criterion deadline_misses.plant = {{ max = 0 }} gates it",
                misses.join(", ")
            ));
        }
    }
    // --rt asked for real-time scheduling and did not get it: the run looks
    // like a SCHED_FIFO one in every other field.
    let refused: Vec<String> = Side::ALL
        .iter()
        .filter_map(|&side| s.rt.get(side).as_ref().map(|st| (side, st)))
        .filter(|(_, st)| !st.sched_fifo || !st.mlockall)
        .map(|(side, st)| format!("{}: {}", side.name(), st.note))
        .collect();
    if !refused.is_empty() {
        n.push(format!(
            "--rt was refused ({}): those ticks ran under the normal scheduler. Run as root, or give the \
             binaries CAP_SYS_NICE and CAP_IPC_LOCK (setcap cap_sys_nice,cap_ipc_lock+ep), or raise the \
             limits (ulimit -r 99 for SCHED_FIFO, ulimit -l unlimited for mlockall)",
            refused.join("; ")
        ));
    }
    // A VCU that answers but leaves out one of its messages (a command stream
    // stopped while VCU_Status goes on). A few such ticks are a real-time tick
    // whose frames straddle the plant's next marker; a stopped stream is many.
    const MISSING_NOTE_TICKS: usize = 10;
    for (bit, name) in trace::msg_bit::NAMES.iter().filter(|(b, _)| b & trace::msg_bit::VCU != 0) {
        let answered = |r: &&trace::TraceRow| r.received & trace::msg_bit::VCU != 0;
        let mut without = trace.rows.iter().filter(answered).filter(|r| r.received & bit == 0);
        let first = without.next();
        let count = first.map_or(0, |_| 1 + without.count());
        if let Some(first) = first.filter(|_| count >= MISSING_NOTE_TICKS) {
            n.push(format!(
                "{name} missing in {count} ticks the VCU answered with other frames (first at {} s): the \
                 plant holds or drops a command it stops receiving (docs/plant.md); see trace.csv's missing \
                 column",
                MetricValue::Number(first.time_s())
            ));
        }
    }
    if !trace.rows.is_empty() && !s.scenario_completed {
        n.push(
            "the log ends before the scenario's last tick (no TickEnd): the run was cut short".to_string(),
        );
    }
    // Backwards (a rollback): worth saying, a drive cycle never asks for it.
    let backwards = trace.rows.iter().filter_map(|r| r.speed_kmh().map(|v| (v, r.time_s()))).fold(
        None,
        |low: Option<(f64, f64)>, (v, t)| match low {
            Some((l, _)) if l <= v => low,
            _ => Some((v, t)),
        },
    );
    // A slow creep shows in the distance, not in the speed: -0.06 km/h for 10 minutes is 10 m downhill.
    // From the plant's odometer (it counts backwards as driven) over the ticks it moved backwards,
    // else from the speed: the speed signal saturates at its DBC minimum, -100 km/h, and alone
    // would under-count a fast rollback.
    let tick_s = evsil_dbc::TICK.as_secs_f64();
    let backwards_m: f64 = trace
        .rows
        .windows(2)
        .filter_map(|w| {
            let v = w[1].speed_kmh().filter(|v| *v < 0.0)?;
            let odometer = w[1].distance_m().zip(w[0].distance_m()).map(|(b, a)| (b - a).max(0.0));
            Some(odometer.unwrap_or(-v / 3.6 * tick_s))
        })
        .sum();
    let saturated = evsil_dbc::msg::defs::ESC_STATE
        .signal("VehicleSpeed")
        .map(|sig| sig.min)
        .filter(|min| backwards.is_some_and(|(v, _)| v <= *min));
    if let Some((v, t)) = backwards.filter(|(v, _)| *v < -ROLLBACK_NOTE_KMH || backwards_m >= ROLLBACK_NOTE_M)
    {
        let limit =
            saturated.map_or(String::new(), |_| " (the speed signal's limit: it went faster)".to_string());
        n.push(format!(
            "the vehicle moved backwards, {} m in all, down to {} km/h{limit} at {} s (a rollback; see \
             docs/plant.md on allow_rollback; distance_km counts it as distance driven)",
            MetricValue::Number(backwards_m),
            MetricValue::Number(v),
            MetricValue::Number(t)
        ));
    }
    // A VCU that never drives (never DRIVE or DEGRADED) while the cycle asks for speed: the criteria
    // then fail with a large speed error and nothing else says why.
    let states: Vec<&str> = trace.rows.iter().filter_map(TraceRow::vcu_state).collect();
    let asked = trace.rows.iter().filter_map(TraceRow::target_speed_kmh).any(|v| v > 0.0);
    if asked && !states.is_empty() && !states.iter().any(|st| matches!(*st, "DRIVE" | "DEGRADED")) {
        let last = states.last().copied().unwrap_or("INIT");
        n.push(format!(
            "the VCU never drove: it stayed in {last} (never DRIVE) although the cycle asked for speed; evsil's \
             VCU leaves READY when every plant message arrives clean and the battery allows discharge \
             (BMS_State.DischargePowerLimit above 0 kW, BMS and MCU not in FAULT): see the VCU's fault memory and the \
             trace's bms and mcu state columns"
        ));
    }
    if let Some(d) = meta.duration_s.filter(|_| s.scenario_completed && s.duration_completed == Some(false)) {
        let soc = s.soc_end.map_or(String::new(), |v| format!(", SOC {} %", MetricValue::Number(v)));
        n.push(format!(
            "the plant ended the run at {} s of the scenario's {} s{soc} (evsil's plant ends a run when \
             the battery reaches SOC_min): the metrics and criteria are of the part driven; the criterion \
             duration_completed = true gates it",
            MetricValue::Number(s.sim_time_s),
            MetricValue::Number(d)
        ));
    }
    if let summary::SpeedReference::Cycle { first: (t, reported), cycle_kmh, rows } = s.speed_reference {
        let said = reported.map_or("no target".to_string(), |v| format!("{} km/h", MetricValue::Number(v)));
        n.push(format!(
            "the VCU's reported target speed (VCU_Status.TargetSpeed) does not follow the scenario's cycle in {rows} ticks (first at {} s: {said}, the cycle {} km/h): the speed error is measured against the cycle",
            MetricValue::Number(t),
            MetricValue::Number(cycle_kmh)
        ));
    }
    if let (Some(target), Some(false)) = (s.target_kmh, s.target_reached) {
        let v = s.v_max_kmh.map_or("no speed".to_string(), |v| format!("{} km/h", MetricValue::Number(v)));
        n.push(format!("target speed {target} km/h not reached (highest: {v})"));
    }
    for v in s.criteria.iter().filter(|v| !v.pass) {
        n.push(format!("criterion failed: {} = {} (limit {})", v.metric, v.value, v.limit));
    }
    n
}

/// The files of a run directory that [`Analysis::write_with`] writes besides the plots.
const TRACE_CSV: &str = "trace.csv";
const SUMMARY_JSON: &str = "summary.json";
const REPORT_MD: &str = "report.md";

/// The names of every file [`Analysis::write_with`] may write into a run
/// directory (trace.csv, summary.json, report.md, the plots): what a new run
/// into the same directory removes first, so that none of a previous run's
/// stays beside its results.
pub fn result_file_names() -> Vec<String> {
    let mut v: Vec<String> = [TRACE_CSV, SUMMARY_JSON, REPORT_MD].map(String::from).to_vec();
    v.extend(plot::file_names());
    v
}

/// What [`Analysis::write_with`] writes.
#[derive(Debug, Clone, Copy)]
pub struct WriteOptions {
    /// Draw the PNG plots.
    pub plots: bool,
    /// Write trace.csv.
    pub trace_csv: bool,
    /// `None`: text in plots if a font is found; `Some(false)`: never.
    pub plot_text: Option<bool>,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self { plots: true, trace_csv: true, plot_text: None }
    }
}

/// The summary with the analysis notes, as written to summary.json.
#[derive(serde::Serialize)]
struct SummaryFile<'a> {
    #[serde(flatten)]
    summary: &'a Summary,
    notes: &'a [String],
}

fn write_file(
    path: &Path,
    f: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>,
) -> Result<(), ReportError> {
    let io = |source| ReportError::Write { path: path.to_path_buf(), source };
    let mut file = std::fs::File::create(path).map_err(io)?;
    f(&mut file).map_err(io)
}

impl Analysis {
    /// The trace rows.
    pub fn rows(&self) -> &[TraceRow] {
        &self.trace.rows
    }

    /// summary.json's text (pretty JSON, newline-terminated).
    pub fn summary_json(&self) -> Result<String, ReportError> {
        let file = SummaryFile { summary: &self.summary, notes: &self.notes };
        Ok(serde_json::to_string_pretty(&file)? + "\n")
    }

    /// Writes trace.csv to any writer.
    pub fn write_trace_csv<W: std::io::Write>(&self, out: W) -> std::io::Result<()> {
        csv::write_trace(&self.trace.rows, out)
    }

    /// Writes trace.csv, summary.json, the plots and report.md into `dir`
    /// (which must exist). Returns the files written. A plot that cannot be
    /// drawn is left out (and noted in report.md); any other failure is an error.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
        self.write_with(dir, WriteOptions::default())
    }

    /// [`Analysis::write`] with options.
    pub fn write_with(&self, dir: &Path, opts: WriteOptions) -> Result<Vec<PathBuf>, ReportError> {
        let mut written = Vec::new();

        if opts.trace_csv {
            let trace_path = dir.join(TRACE_CSV);
            write_file(&trace_path, |f| self.write_trace_csv(f))?;
            written.push(trace_path);
        }

        let summary_path = dir.join(SUMMARY_JSON);
        let json = self.summary_json()?;
        write_file(&summary_path, |f| std::io::Write::write_all(f, json.as_bytes()))?;
        written.push(summary_path);

        let mut notes = self.notes.clone();
        let mut plot_files = Vec::new();
        if opts.plots {
            let plots = plot::write_plots(dir, &self.trace.rows, &self.summary, opts.plot_text);
            if !plots.text && !plots.written.is_empty() && opts.plot_text != Some(false) {
                notes.push(
                    "the plots have no text: no TrueType font could be registered (see the log)".to_string(),
                );
            }
            for (name, e) in &plots.failed {
                notes.push(format!("{name}.png could not be drawn: {e}"));
            }
            for (name, path) in plots.written {
                plot_files.push((name, format!("{name}.png")));
                written.push(path);
            }
        }

        let md_path = dir.join(REPORT_MD);
        let md = markdown::render(&self.summary, &plot_files, &notes);
        write_file(&md_path, |f| std::io::Write::write_all(f, md.as_bytes()))?;
        written.push(md_path);
        Ok(written)
    }
}
