//! The files of a sweep directory, and what an earlier sweep left in it.
//!
//! Why: `--out` may name the directory of an earlier sweep (a CI job that
//! sweeps into the same place every night). Its point directories of values
//! this grid does not have, and its plot when this sweep draws none (a
//! suite, or more than one axis), would stay beside this sweep's tables and
//! be taken for this sweep's. A point directory of the same name is this
//! sweep's again: the point's run clears its own previous results
//! (`evsil run`'s rule), so it is not removed here.

use crate::SweepError;
use std::path::{Path, PathBuf};

/// The sweep's table, one row per point.
pub(crate) const CSV: &str = "sweep.csv";
/// The same table for people.
pub(crate) const MARKDOWN: &str = "sweep.md";
/// The plot of a one-axis sweep over numbers.
pub(crate) const PLOT: &str = "sweep.png";
/// The job a Ray driver reads.
pub(crate) const RAY_JOB: &str = "ray-job.json";
/// The directory of the points' runs.
pub(crate) const POINTS: &str = "points";

/// Removes the sweep's own files and the point directories not in `keep`
/// (the directories of this sweep's points) from the sweep directory `out`.
/// Only directories named like a point's (`NNN-...`) holding what a run
/// writes (`scenario.toml` or `summary.json`), or nothing, are removed:
/// anything else under `points/` stays. Returns how many were removed.
pub(crate) fn remove(out: &Path, keep: &[PathBuf]) -> Result<usize, SweepError> {
    let failed = |path: PathBuf| move |source| SweepError::RemoveEarlier { path, source };
    for name in [CSV, MARKDOWN, PLOT, RAY_JOB] {
        let path = out.join(name);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(failed(path)(e)),
        }
    }
    let points = out.join(POINTS);
    let entries = match std::fs::read_dir(&points) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(failed(points)(e)),
    };
    let mut removed = 0;
    for entry in entries {
        let path = entry.map_err(failed(points.clone()))?.path();
        if keep.contains(&path) || !looks_like_a_point(&path) {
            continue;
        }
        std::fs::remove_dir_all(&path).map_err(failed(path.clone()))?;
        tracing::debug!(path = %path.display(), "removed a point directory of an earlier sweep");
        removed += 1;
    }
    Ok(removed)
}

/// A directory named `NNN-...` that holds a run's files, or nothing.
fn looks_like_a_point(path: &Path) -> bool {
    let named = path.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
        let b = n.as_bytes();
        b.len() > 4 && b[..3].iter().all(u8::is_ascii_digit) && b[3] == b'-'
    });
    let run_files = path.join("scenario.toml").is_file() || path.join("summary.json").is_file();
    let empty = std::fs::read_dir(path).is_ok_and(|mut d| d.next().is_none());
    named && path.is_dir() && (run_files || empty)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_earlier_sweeps_files_and_other_points_go_and_the_rest_stays(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let out = std::env::temp_dir().join(format!("evsil-sweep-earlier-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let p = out.join(POINTS);
        for (dir, file) in [
            ("000-driver.kp=1", Some("scenario.toml")),
            ("001-driver.kp=2", Some("summary.json")),
            ("002-driver.kp=5", None),
            ("notes", Some("scenario.toml")),
            ("003-mine", Some("README")),
        ] {
            std::fs::create_dir_all(p.join(dir))?;
            if let Some(f) = file {
                std::fs::write(p.join(dir).join(f), "x")?;
            }
        }
        for f in [CSV, MARKDOWN, PLOT, RAY_JOB, "notes.txt"] {
            std::fs::write(out.join(f), "x")?;
        }
        let removed = remove(&out, &[p.join("000-driver.kp=1")])?;
        assert_eq!(removed, 2);
        let mut left: Vec<String> =
            std::fs::read_dir(&p)?.filter_map(|e| e.ok()?.file_name().into_string().ok()).collect();
        left.sort();
        assert_eq!(left, ["000-driver.kp=1", "003-mine", "notes"]);
        let mut top: Vec<String> =
            std::fs::read_dir(&out)?.filter_map(|e| e.ok()?.file_name().into_string().ok()).collect();
        top.sort();
        assert_eq!(top, ["notes.txt", "points"]);
        std::fs::remove_dir_all(&out)?;
        Ok(())
    }
}
