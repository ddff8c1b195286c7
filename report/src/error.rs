//! What can go wrong while analysing a run or writing its results.

use std::path::PathBuf;

/// Why a report could not be produced, or a scenario's pass criteria are invalid.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A result file could not be written.
    #[error("cannot write {path}: {source} (check that the run directory exists and is writable)")]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A log could not be read.
    #[error("cannot read {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A node report could not be used.
    #[error(transparent)]
    NodeReport(#[from] evsil_node::report::ReportFileError),
    /// summary.json could not be serialised.
    #[error("cannot serialise the summary: {0}")]
    Json(#[from] serde_json::Error),
    /// A `[pass]` key names no summary metric.
    #[error("[pass] {key}: no such metric; valid metrics are: {valid}")]
    UnknownMetric {
        /// The key as written (dotted for nested tables).
        key: String,
        /// Every metric name a criterion may use.
        valid: String,
    },
    /// A `[pass]` entry is not `{ min = x }`, `{ max = y }`, `{ min = x, max = y }`, a boolean or a number.
    #[error("[pass] {key}: {reason}")]
    BadCriterion {
        /// The metric.
        key: String,
        /// What is wrong and what is expected.
        reason: String,
    },
}
