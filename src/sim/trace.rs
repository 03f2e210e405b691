//! The time series of a simulated run: one row per logging interval, for
//! `--csv` and `--plot`, and for the calibration tool's input.

use std::path::Path;

use serde::{Deserialize, Serialize};

/// One logged instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TraceRow {
    pub time_s: f64,
    pub soc_true_pct: f64,
    /// socpilot's estimate (NaN while unknown).
    pub soc_est_pct: f64,
    pub kb: f64,
    pub voltage_v: f64,
    pub current_a: f64,
    /// Throttle the ESCs were commanded, 0..1.
    pub thrust_command: f64,
    /// Thrust of all actuators, grams.
    pub thrust_g: f64,
    pub altitude_m: f64,
    /// Altitude set-point, or the thrust reference on the bench (NaN when
    /// there is none).
    pub setpoint: f64,
}

/// Why a trace could not be written.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    #[error("cannot write {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Csv { path: String, source: csv::Error },
}

/// Writes `rows` as CSV with a header, through a temporary file renamed
/// into place, so a failed run never leaves half a log.
pub fn write_csv(path: &Path, rows: &[TraceRow]) -> Result<(), TraceError> {
    let shown = path.display().to_string();
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = tempfile::NamedTempFile::new_in(dir).map_err(|source| TraceError::Io {
        path: shown.clone(),
        source,
    })?;
    {
        let mut w = csv::Writer::from_writer(tmp.as_file());
        for row in rows {
            w.serialize(row).map_err(|source| TraceError::Csv {
                path: shown.clone(),
                source,
            })?;
        }
        w.flush().map_err(|source| TraceError::Io {
            path: shown.clone(),
            source,
        })?;
    }
    tmp.persist(path).map_err(|e| TraceError::Io {
        path: shown,
        source: e.error,
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_has_a_header_and_every_row() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.csv");
        let row = TraceRow {
            time_s: 1.0,
            soc_true_pct: 99.0,
            soc_est_pct: 98.5,
            kb: 1.01,
            voltage_v: 16.5,
            current_a: 60.0,
            thrust_command: 0.5,
            thrust_g: 5200.0,
            altitude_m: 5.0,
            setpoint: 5.0,
        };
        write_csv(&path, &[row, row]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<_> = text.lines().collect();
        assert_eq!(lines.len(), 3);
        assert!(lines[0].starts_with("time_s,soc_true_pct,soc_est_pct,kb,voltage_v"));
        let back: Vec<TraceRow> = csv::Reader::from_path(&path)
            .unwrap()
            .deserialize()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(back, vec![row, row]);
        // A directory that does not exist: a clear error, nothing written.
        let bad = dir.path().join("nope/run.csv");
        let e = write_csv(&bad, &[row]).unwrap_err().to_string();
        assert!(e.contains("nope/run.csv"), "{e}");
    }
}
