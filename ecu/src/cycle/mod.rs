//! Drive cycles: speed-time tables the driver model follows.
//!
//! A [`DriveCycle`] is a list of `(time, speed)` samples in scenario time
//! (seconds from the start of the scenario, km/h). Between samples the target
//! speed is interpolated linearly; before the first sample it is the first
//! speed, after the last one the last speed. Distances are the trapezoidal
//! integral of the table, which is what the regulations quote.
//!
//! Sources: the built-in [`nedc`] generator, the bundled CLTC-P and WLTC
//! class 3b tables ([`search::BUNDLED`]), step targets for acceleration tests
//! ([`DriveCycle::step`]), and CSV tables ([`csv`]), found by name on a
//! search path ([`search`]).

pub mod csv;
pub mod nedc;
pub mod search;

use std::path::PathBuf;

/// Why a drive cycle could not be built or loaded. Every variant names the
/// source (file or generator) and, for table errors, the 1-based line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CycleError {
    /// The file could not be read.
    #[error("cannot read drive cycle {path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's message.
        reason: String,
    },
    /// Nothing but blank lines or comments.
    #[error("{source_name}:{line}: the file is empty (no header before its end); expected a header `time_s,speed_kmh` (or FASTSim's `cycSecs,cycMps`, or `time_s,speed_mps`) and one row per sample")]
    Empty {
        /// File or generator name.
        source_name: String,
        /// The last line of the file (1 for a file of zero bytes).
        line: usize,
    },
    /// A header without data rows, or a table with a single sample.
    #[error("{source_name}:{line}: the table ends after {samples} sample(s); a drive cycle needs at least two rows of data")]
    TooFewSamples {
        /// File or generator name.
        source_name: String,
        /// The last line of the file (the number of samples for generated cycles).
        line: usize,
        /// Samples found.
        samples: usize,
    },
    /// The header lacks the time or the speed column.
    #[error("{source_name}:{line}: header `{header}` has no {missing} column; expected `time_s,speed_kmh`, `time_s,speed_mps` or FASTSim's `cycSecs,cycMps`")]
    MissingColumn {
        /// File name.
        source_name: String,
        /// Line of the header.
        line: usize,
        /// The header as found.
        header: String,
        /// Which column is missing (`time` or `speed`).
        missing: &'static str,
    },
    /// A data row has fewer cells than the header needs.
    #[error("{source_name}:{line}: row has {got} cell(s), the {column} column is cell {needed}")]
    MissingCell {
        /// File name.
        source_name: String,
        /// Line of the row.
        line: usize,
        /// Column name.
        column: String,
        /// Cells in the row.
        got: usize,
        /// 1-based cell index the column needs.
        needed: usize,
    },
    /// A data row with more cells than the header has columns: most often a
    /// decimal comma (`12,5`) read as two cells, which would shift the columns.
    #[error("{source_name}:{line}: row has {got} cells, the header has {header} column(s); write decimals with a point (`12.5`), not a comma, and give every extra column a header name")]
    ExtraCells {
        /// File name.
        source_name: String,
        /// Line of the row.
        line: usize,
        /// Cells in the row.
        got: usize,
        /// Columns in the header.
        header: usize,
    },
    /// A cell with nothing in it (`1,` or `,5`).
    #[error("{source_name}:{line}: the {column} cell is empty; every row needs a number in it")]
    EmptyCell {
        /// File name.
        source_name: String,
        /// Line of the row.
        line: usize,
        /// Column name.
        column: String,
    },
    /// A cell that is not a finite decimal number.
    #[error("{source_name}:{line}: {column} `{cell}` is not a finite number")]
    NotNumeric {
        /// File name.
        source_name: String,
        /// Line of the row.
        line: usize,
        /// Column name.
        column: String,
        /// The cell as found.
        cell: String,
    },
    /// Time does not increase strictly from one sample to the next.
    #[error("{source_name}:{line}: time {time_s} s does not come after the previous sample's {previous_s} s; times must increase strictly")]
    NonMonotonicTime {
        /// File or generator name.
        source_name: String,
        /// Line of the row (the sample index + 1 for generated cycles).
        line: usize,
        /// This sample's time.
        time_s: f64,
        /// The previous sample's time.
        previous_s: f64,
    },
    /// A time before the start of the scenario.
    #[error("{source_name}:{line}: time {time_s} s is negative; scenario time starts at 0 s")]
    NegativeTime {
        /// File or generator name.
        source_name: String,
        /// Line of the row.
        line: usize,
        /// The time.
        time_s: f64,
    },
    /// A negative target speed (the driver model does not reverse).
    #[error("{source_name}:{line}: speed {speed_kmh} km/h is negative; drive cycles go forward only")]
    NegativeSpeed {
        /// File or generator name.
        source_name: String,
        /// Line of the row.
        line: usize,
        /// The speed in km/h.
        speed_kmh: f64,
    },
    /// A bad parameter of a generated cycle (step target, repeat count).
    #[error("{0}")]
    BadParameter(String),
    /// No cycle of that name on the search path.
    #[error("drive cycle `{name}` not found: searched {searched}; put `{file}` in one of these folders, set EVSIL_CYCLE_PATH, or give `path = ...` in [cycle]")]
    NotFound {
        /// The name asked for.
        name: String,
        /// The file name looked for.
        file: String,
        /// The folders searched, joined for the message.
        searched: String,
    },
}

/// One sample of a cycle table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Scenario time, s.
    pub time_s: f64,
    /// Target speed, km/h.
    pub speed_kmh: f64,
}

/// Remembers the segment of the last lookup, so that lookups at increasing
/// times cost O(1) and never allocate.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleCursor {
    segment: usize,
}

impl CycleCursor {
    /// A cursor at the start of the cycle.
    pub fn new() -> Self {
        Self::default()
    }

    /// Index of the segment (samples `i` and `i + 1`) of the last lookup.
    pub fn segment(&self) -> usize {
        self.segment
    }
}

/// A validated speed-time table.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveCycle {
    name: String,
    samples: Vec<Sample>,
}

/// Longest cycle, in simulated seconds: as long as a run may take
/// ([`evsil_dbc::MAX_RUN_S`], 10 days).
pub const MAX_END_TIME_S: f64 = evsil_dbc::MAX_RUN_S;

impl DriveCycle {
    /// A cycle from samples, checked: at least two, finite, time >= 0 and
    /// strictly increasing, speed >= 0. Errors report `line = index + 1`.
    pub fn new(name: impl Into<String>, samples: Vec<Sample>) -> Result<Self, CycleError> {
        let name = name.into();
        let mut previous = None;
        for (i, s) in samples.iter().enumerate() {
            check_sample(&name, i + 1, *s, previous)?;
            previous = Some(*s);
        }
        if samples.len() < 2 {
            return Err(CycleError::TooFewSamples {
                source_name: name,
                line: samples.len(),
                samples: samples.len(),
            });
        }
        Ok(Self { name, samples })
    }

    /// A step target for acceleration tests: `speed_kmh` from 0 s to
    /// `duration_s` (e.g. 50 km/h for 10 s, 250 km/h for 100 s).
    pub fn step(speed_kmh: f64, duration_s: f64) -> Result<Self, CycleError> {
        if !(speed_kmh.is_finite() && speed_kmh >= 0.0) {
            return Err(CycleError::BadParameter(format!(
                "step target speed {speed_kmh} km/h must be a finite number >= 0"
            )));
        }
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return Err(CycleError::BadParameter(format!(
                "step duration {duration_s} s must be a finite number > 0"
            )));
        }
        Self::new(
            format!("step {speed_kmh} km/h for {duration_s} s"),
            vec![Sample { time_s: 0.0, speed_kmh }, Sample { time_s: duration_s, speed_kmh }],
        )
    }

    /// The cycle driven `count` times back to back (range tests). Repetition
    /// `k` is shifted by `k` times the end time; its first sample, which falls
    /// on the previous repetition's last one, is dropped, so the table stays
    /// strictly increasing (the standard cycles start and end at 0 km/h).
    pub fn repeat(&self, count: u32) -> Result<Self, CycleError> {
        if count == 0 {
            return Err(CycleError::BadParameter(format!(
                "{}: repeat count must be at least 1, not 0",
                self.name
            )));
        }
        if count == 1 {
            return Ok(self.clone());
        }
        let period = self.end_time_s();
        // Checked before the table is built: 4294967295 repetitions of CLTC-P would
        // ask for 120 TB.
        let end_s = period * f64::from(count);
        if end_s > MAX_END_TIME_S {
            return Err(CycleError::BadParameter(format!(
                "{}: repeat = {count} makes {end_s:.0} s, more than a run may take ({MAX_END_TIME_S:.0} s); \
                 repeat it at most {} times",
                self.name,
                (MAX_END_TIME_S / period).floor()
            )));
        }
        let mut samples = Vec::with_capacity(self.samples.len().saturating_mul(count as usize));
        samples.extend_from_slice(&self.samples);
        for k in 1..count {
            let shift = period * f64::from(k);
            for s in &self.samples {
                let t = s.time_s + shift;
                if samples.last().is_none_or(|l: &Sample| t > l.time_s) {
                    samples.push(Sample { time_s: t, speed_kmh: s.speed_kmh });
                }
            }
        }
        Self::new(format!("{} x{count}", self.name), samples)
    }

    /// Name (generator name or file stem).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The table as evsil's CSV (`time_s,speed_kmh`), as a program of the
    /// user's reads it (`EVSIL_CYCLE`) and `csv::parse` reads it back.
    pub fn to_csv(&self) -> String {
        let mut text = String::from("time_s,speed_kmh\n");
        for s in self.samples() {
            text.push_str(&format!("{},{}\n", s.time_s, s.speed_kmh));
        }
        text
    }

    /// The samples, in time order.
    pub fn samples(&self) -> &[Sample] {
        &self.samples
    }

    /// Time of the last sample, s: the cycle runs from scenario time 0 to here.
    pub fn end_time_s(&self) -> f64 {
        self.samples.last().map_or(0.0, |s| s.time_s)
    }

    /// Duration, s (the end time: cycles run from scenario time 0).
    pub fn duration_s(&self) -> f64 {
        self.end_time_s()
    }

    /// Distance, m: trapezoidal integral of the table.
    pub fn distance_m(&self) -> f64 {
        self.samples
            .windows(2)
            .map(|w| match w {
                [a, b] => 0.5 * (a.speed_kmh + b.speed_kmh) * (b.time_s - a.time_s) / 3.6,
                _ => 0.0,
            })
            .sum()
    }

    /// Highest target speed, km/h.
    pub fn max_speed_kmh(&self) -> f64 {
        self.samples.iter().map(|s| s.speed_kmh).fold(0.0, f64::max)
    }

    /// Distance (m) and highest target speed (km/h) of the first `until_s`
    /// seconds, as a run that long drives them: cut inside a segment at the
    /// interpolated speed, and past the end at the last speed held (what
    /// [`Self::target_kmh`] gives there).
    pub fn window(&self, until_s: f64) -> (f64, f64) {
        let until = if until_s.is_nan() { 0.0 } else { until_s.max(0.0) };
        let (mut dist, mut vmax) = (0.0, 0.0_f64);
        for w in self.samples.windows(2) {
            let [a, b] = w else { continue };
            if a.time_s >= until {
                break;
            }
            let (t1, v1) =
                if b.time_s > until { (until, self.speed_at(until)) } else { (b.time_s, b.speed_kmh) };
            dist += 0.5 * (a.speed_kmh + v1) * (t1 - a.time_s) / 3.6;
            vmax = vmax.max(a.speed_kmh).max(v1);
        }
        if let Some(last) = self.samples.last() {
            if until > last.time_s {
                dist += last.speed_kmh * (until - last.time_s) / 3.6;
            }
            if until >= last.time_s || self.samples.len() == 1 {
                vmax = vmax.max(last.speed_kmh);
            }
        }
        (dist, vmax)
    }

    /// Target speed at `t_s` by binary search (for one-off lookups).
    pub fn speed_at(&self, t_s: f64) -> f64 {
        let mut c = CycleCursor::new();
        let idx = self.samples.partition_point(|s| s.time_s <= t_s);
        c.segment = idx.saturating_sub(1);
        self.target_kmh(t_s, &mut c)
    }

    /// Target speed at `t_s`, linearly interpolated, using and advancing
    /// `cursor`: O(1) when `t_s` moves forward by less than a segment per
    /// call, a short walk otherwise (also backwards). Never allocates.
    pub fn target_kmh(&self, t_s: f64, cursor: &mut CycleCursor) -> f64 {
        let (Some(first), Some(last)) = (self.samples.first(), self.samples.last()) else {
            return 0.0;
        };
        if t_s.is_nan() || t_s <= first.time_s {
            cursor.segment = 0;
            return first.speed_kmh;
        }
        if t_s >= last.time_s {
            cursor.segment = self.samples.len().saturating_sub(2);
            return last.speed_kmh;
        }
        let mut i = cursor.segment.min(self.samples.len().saturating_sub(2));
        // Walk forward while the segment ends before t, backward while it starts after t.
        while self.samples.get(i + 1).is_some_and(|b| b.time_s < t_s) {
            i += 1;
        }
        while i > 0 && self.samples.get(i).is_some_and(|a| a.time_s > t_s) {
            i -= 1;
        }
        cursor.segment = i;
        match (self.samples.get(i), self.samples.get(i + 1)) {
            (Some(a), Some(b)) => {
                let span = b.time_s - a.time_s;
                let f = if span > 0.0 { (t_s - a.time_s) / span } else { 1.0 };
                a.speed_kmh + (b.speed_kmh - a.speed_kmh) * f
            }
            _ => last.speed_kmh,
        }
    }

    /// Summary for listings.
    pub fn info(&self) -> CycleInfo {
        CycleInfo {
            name: self.name.clone(),
            source: None,
            duration_s: self.duration_s(),
            distance_m: self.distance_m(),
            max_speed_kmh: self.max_speed_kmh(),
        }
    }
}

/// One line of `evsil cycles`.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleInfo {
    /// The name to give in `[cycle] name = ...`.
    pub name: String,
    /// The file it came from (`None`: built in).
    pub source: Option<PathBuf>,
    /// Duration, s.
    pub duration_s: f64,
    /// Distance (trapezoidal integral), m.
    pub distance_m: f64,
    /// Highest target speed, km/h.
    pub max_speed_kmh: f64,
}

pub(crate) fn check_sample(
    name: &str,
    line: usize,
    s: Sample,
    previous: Option<Sample>,
) -> Result<(), CycleError> {
    if !s.time_s.is_finite() {
        return Err(CycleError::NotNumeric {
            source_name: name.to_string(),
            line,
            column: "time".into(),
            cell: s.time_s.to_string(),
        });
    }
    if !s.speed_kmh.is_finite() {
        return Err(CycleError::NotNumeric {
            source_name: name.to_string(),
            line,
            column: "speed".into(),
            cell: s.speed_kmh.to_string(),
        });
    }
    if s.time_s < 0.0 {
        return Err(CycleError::NegativeTime { source_name: name.to_string(), line, time_s: s.time_s });
    }
    if s.speed_kmh < 0.0 {
        return Err(CycleError::NegativeSpeed {
            source_name: name.to_string(),
            line,
            speed_kmh: s.speed_kmh,
        });
    }
    if let Some(p) = previous {
        if s.time_s <= p.time_s {
            return Err(CycleError::NonMonotonicTime {
                source_name: name.to_string(),
                line,
                time_s: s.time_s,
                previous_s: p.time_s,
            });
        }
    }
    Ok(())
}
