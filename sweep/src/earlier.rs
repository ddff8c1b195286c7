//! The files of a sweep directory, and what an earlier sweep left in it.
//!
//! Why: `--out` may name the directory of an earlier sweep (a job that
//! sweeps into the same place every night). Its tables, its plot when this
//! sweep draws none (a suite, several axes), its point directories (of
//! values this grid does not have, or of the same names, whose runs this
//! sweep may not rewrite whole: a Ray worker sends back only its summary, a
//! point refused at set-up writes nothing) would stay beside this sweep's and
//! be taken for this sweep's. So, as `evsil run` does with a previous run, a
//! sweep refuses such a directory unless `--force`, and with `--force` starts
//! by removing all of it.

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

/// What an earlier sweep left in `out`: its files, and the directories
/// under `points/` named like a point's (`NNN-...`; real directories, not
/// links). Anything else is not a sweep's and is never touched.
pub(crate) fn found(out: &Path) -> Result<Vec<PathBuf>, SweepError> {
    let unreadable = |path: &Path| {
        let path = path.to_path_buf();
        move |source| SweepError::ReadEarlier { path, source }
    };
    let mut found: Vec<PathBuf> =
        [CSV, MARKDOWN, PLOT, RAY_JOB].iter().map(|n| out.join(n)).filter(|p| p.is_file()).collect();
    let points = out.join(POINTS);
    let entries = match std::fs::read_dir(&points) {
        Ok(e) => e,
        Err(e)
            if e.kind() == std::io::ErrorKind::NotFound || e.kind() == std::io::ErrorKind::NotADirectory =>
        {
            return Ok(found)
        }
        Err(e) => return Err(unreadable(&points)(e)),
    };
    for entry in entries {
        let entry = entry.map_err(unreadable(&points))?;
        let is_dir = entry.file_type().map_err(unreadable(&entry.path()))?.is_dir();
        if is_dir && point_name(&entry.file_name().to_string_lossy()) {
            found.push(entry.path());
        }
    }
    found.sort();
    Ok(found)
}

/// Removes what [`found`] found.
pub(crate) fn remove(found: &[PathBuf]) -> Result<(), SweepError> {
    for path in found {
        let removed = if path.is_dir() { std::fs::remove_dir_all(path) } else { std::fs::remove_file(path) };
        match removed {
            Ok(()) => tracing::debug!(path = %path.display(), "removed what an earlier sweep left"),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(source) => return Err(SweepError::RemoveEarlier { path: path.clone(), source }),
        }
    }
    Ok(())
}

/// A few of the names `found` holds, relative to `out`, for an error message.
pub(crate) fn describe(out: &Path, found: &[PathBuf]) -> String {
    let names: Vec<String> =
        found.iter().take(3).map(|p| p.strip_prefix(out).unwrap_or(p).display().to_string()).collect();
    let more =
        if found.len() > names.len() { format!(", ... {} entries", found.len()) } else { String::new() };
    format!("{}{more}", names.join(", "))
}

/// `NNN-...`: the name [`crate::plan`] gives a point's directory.
fn point_name(n: &str) -> bool {
    let b = n.as_bytes();
    b.len() > 4 && b.iter().take(3).all(u8::is_ascii_digit) && b.get(3) == Some(&b'-')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_earlier_sweeps_files_and_points_are_found_and_nothing_else(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let out = std::env::temp_dir().join(format!("evsil-sweep-earlier-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let p = out.join(POINTS);
        for dir in ["000-driver.kp=1", "001-driver.kp=2", "notes", "12-short"] {
            std::fs::create_dir_all(p.join(dir))?;
        }
        std::fs::write(p.join("003-a-file"), "x")?;
        for f in [CSV, MARKDOWN, PLOT, RAY_JOB, "notes.txt"] {
            std::fs::write(out.join(f), "x")?;
        }
        #[cfg(unix)]
        std::os::unix::fs::symlink(out.join("points/notes"), p.join("004-a-link"))?;
        let f = found(&out)?;
        let names: Vec<String> = f.iter().map(|x| describe(&out, std::slice::from_ref(x))).collect();
        assert_eq!(
            names,
            [
                "points/000-driver.kp=1",
                "points/001-driver.kp=2",
                "ray-job.json",
                "sweep.csv",
                "sweep.md",
                "sweep.png"
            ]
        );
        assert_eq!(
            describe(&out, &f),
            "points/000-driver.kp=1, points/001-driver.kp=2, ray-job.json, ... 6 entries"
        );
        remove(&f)?;
        assert!(found(&out)?.is_empty());
        let mut left: Vec<String> =
            std::fs::read_dir(&p)?.filter_map(|e| e.ok()?.file_name().into_string().ok()).collect();
        left.sort();
        assert_eq!(left, ["003-a-file", "004-a-link", "12-short", "notes"]);
        assert!(out.join("notes.txt").is_file());
        std::fs::remove_dir_all(&out)?;
        Ok(())
    }
}
