//! A battery cycler's raw export, read as it is: the Digatron layout (a
//! block of `key,value` header lines, a header row `Time Stamp, Step,
//! Status, Prog Time, Step Time, …, Voltage, Current, Temperature,
//! Capacity, …`, a units row `…,[V],[A],[C],[Ah],…`, then one row per
//! sample; current negative while discharging; `Status` DCH, CHA or PAU).
//! The layout is recognised by its content, not its file name, and
//! [`read_path`] falls back to socpilot's own CSV logs for anything else,
//! so `calibrate ocv` and `calibrate capacity` take either.
//!
//! Rows become [`Samples`] with socpilot's conventions (time from `Prog
//! Time`, current positive when discharging). The export repeats its last
//! row; an exact repeat is dropped (and counted), any other row that does
//! not move time on is an error naming its line.

use std::path::Path;

use super::log::{self, LogError, Samples};

/// How many lines the header row may sit below the top of the file.
const HEADER_SEARCH_LINES: usize = 200;

/// What the cycler was doing at a row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// `DCH`.
    Discharge,
    /// `CHA`.
    Charge,
    /// `PAU`.
    Pause,
    /// Anything else the cycler writes.
    Other,
}

impl Status {
    fn parse(s: &str) -> Self {
        match s {
            "DCH" => Self::Discharge,
            "CHA" => Self::Charge,
            "PAU" => Self::Pause,
            _ => Self::Other,
        }
    }
}

/// A cycler export: the samples and what the cycler said about each row.
#[derive(Debug, Clone, PartialEq)]
pub struct CyclerLog {
    /// Time (`Prog Time`), current (sign flipped: positive = discharge) and
    /// voltage, with the file line of each row.
    pub samples: Samples,
    pub status: Vec<Status>,
    /// The program step of each row.
    pub step: Vec<u32>,
    /// Time since the step began, s (`Step Time`).
    pub step_time_s: Vec<f64>,
    /// The cycler's own Ah counter (`Capacity`, negative while
    /// discharging), when the export has it.
    pub ah_counter: Option<Vec<f64>>,
    /// The cell's temperature (`Temperature`, °C), when the export has it.
    pub temperature_c: Option<Vec<f64>>,
    /// `Nominal Capacity` from the header block, Ah, when given.
    pub nominal_capacity_ah: Option<f64>,
    /// The line of the header row.
    pub header_line: u64,
    /// Lines of rows dropped as exact repeats of the row before.
    pub repeats: Vec<u64>,
}

impl CyclerLog {
    /// The runs of consecutive rows with `status`, as `first..=last` row
    /// indices.
    pub fn runs(&self, status: Status) -> Vec<(usize, usize)> {
        let on: Vec<bool> = self.status.iter().map(|s| *s == status).collect();
        log::runs(&on)
    }

    /// The run of `status` with the most rows (the first of equal ones), as
    /// `first..=last`: one step of a cycler's program.
    pub fn longest(&self, status: Status) -> Option<(usize, usize)> {
        self.runs(status)
            .into_iter()
            .fold(None, |best: Option<(usize, usize)>, r| match best {
                Some(b) if r.1 - r.0 <= b.1 - b.0 => Some(b),
                _ => Some(r),
            })
    }

    /// The charge the cycler's Ah counter says moved by each row of
    /// `first..=last` since the row before the run, Ah (positive either
    /// way), when the export has the counter.
    pub fn moved_ah(&self, first: usize, last: usize) -> Option<Vec<f64>> {
        let c = self.ah_counter.as_ref()?;
        let base = c[first.saturating_sub(1)];
        Some(c[first..=last].iter().map(|q| (q - base).abs()).collect())
    }

    /// The discharge of the log: the `DCH` run that draws the most charge
    /// (by the logged current), or `None`.
    pub fn main_discharge(&self) -> Option<(usize, usize)> {
        let s = &self.samples;
        let charge = |(a, b): (usize, usize)| -> f64 {
            (a.max(1)..=b)
                .map(|i| {
                    0.5 * (s.current_a[i] + s.current_a[i - 1]) * (s.time_s[i] - s.time_s[i - 1])
                })
                .sum()
        };
        self.runs(Status::Discharge)
            .into_iter()
            .max_by(|x, y| charge(*x).total_cmp(&charge(*y)))
    }

    /// What the cycler's Ah counter says the run `first..=last` moved, Ah
    /// (positive for a discharge). The counter's value when the step began
    /// is taken back from the first row by its step time at that row's
    /// current, since the export's first row of a step comes a sampling
    /// interval after the step's start.
    pub fn counter_ah(&self, first: usize, last: usize) -> Option<f64> {
        let c = self.ah_counter.as_ref()?;
        let amps_cycler = -self.samples.current_a[first];
        let at_start = c[first] - amps_cycler * self.step_time_s[first] / 3600.0;
        Some(at_start - c[last])
    }
}

/// A log of either kind.
#[derive(Debug, Clone, PartialEq)]
pub enum Log {
    /// socpilot's own CSV (time_s, current_a, voltage_v).
    Csv(Samples),
    Cycler(CyclerLog),
}

impl Log {
    pub fn samples(&self) -> &Samples {
        match self {
            Self::Csv(s) => s,
            Self::Cycler(c) => &c.samples,
        }
    }

    pub fn cycler(&self) -> Option<&CyclerLog> {
        match self {
            Self::Csv(_) => None,
            Self::Cycler(c) => Some(c),
        }
    }
}

/// Reads `path` as a cycler export when its content is one, else as a
/// socpilot CSV log.
pub fn read_path(path: &Path) -> Result<Log, LogError> {
    let (file, shown) = log::open(path)?;
    let buf = log::read_all(file, &shown)?;
    read_bytes(&buf, &shown)
}

/// As [`read_path`], from the file's bytes; `path` names it in errors.
pub fn read_bytes(buf: &[u8], path: &str) -> Result<Log, LogError> {
    match find_header(buf) {
        Some(_) => parse(buf, path).map(Log::Cycler),
        None => Samples::read(buf, path, false).map(Log::Csv),
    }
}

/// The text of a line without its line ending, NULs or surrounding blanks
/// (the Digatron export has CRLF endings and a NUL line).
fn clean(line: &[u8]) -> String {
    String::from_utf8_lossy(line)
        .trim_matches(|c: char| c == '\0' || c.is_whitespace())
        .to_string()
}

/// A header field without its unit: `Voltage [V]` → `Voltage`.
fn column_name(field: &str) -> &str {
    field.split('[').next().unwrap_or("").trim()
}

/// Index (0-based) of the header row, when the content is a cycler export:
/// a row naming `Prog Time`, `Status`, `Voltage` and `Current`.
fn find_header(buf: &[u8]) -> Option<usize> {
    buf.split(|&b| b == b'\n')
        .take(HEADER_SEARCH_LINES)
        .position(|line| {
            let text = clean(line);
            let names: Vec<&str> = text.split(',').map(column_name).collect();
            ["Prog Time", "Status", "Voltage", "Current", "Step"]
                .iter()
                .all(|want| names.contains(want))
        })
}

/// Seconds of `h:mm:ss.fff` (hours may exceed 24).
fn parse_duration(s: &str) -> Option<f64> {
    let mut parts = s.split(':');
    let (h, m, sec) = (parts.next()?, parts.next()?, parts.next()?);
    if parts.next().is_some() {
        return None;
    }
    let h: f64 = h.trim().parse().ok()?;
    let m: f64 = m.trim().parse().ok()?;
    let sec: f64 = sec.trim().parse().ok()?;
    let ok = h >= 0.0 && (0.0..60.0).contains(&m) && (0.0..61.0).contains(&sec);
    ok.then_some(h * 3600.0 + m * 60.0 + sec)
        .filter(|v| v.is_finite())
}

fn parse(buf: &[u8], path: &str) -> Result<CyclerLog, LogError> {
    let lines: Vec<String> = buf.split(|&b| b == b'\n').map(clean).collect();
    let header_idx = find_header(buf).unwrap_or(0);
    let header: Vec<String> = lines[header_idx]
        .split(',')
        .map(|f| column_name(f).to_string())
        .collect();
    let header_line = header_idx as u64 + 1;
    let col = |name: &str| header.iter().position(|h| h == name);
    let need = |name: &str| {
        col(name).ok_or_else(|| LogError::MissingColumn {
            path: path.to_string(),
            column: name.to_string(),
            found: header.join(", "),
        })
    };
    let (c_step, c_status, c_prog, c_v, c_i) = (
        need("Step")?,
        need("Status")?,
        need("Prog Time")?,
        need("Voltage")?,
        need("Current")?,
    );
    let c_step_time = col("Step Time");
    let c_cap = col("Capacity");
    let c_temp = col("Temperature");
    let nominal_capacity_ah = lines[..header_idx].iter().find_map(|l| {
        let (k, v) = l.split_once(',')?;
        (k.trim() == "Nominal Capacity")
            .then(|| v.trim().trim_end_matches(',').parse::<f64>().ok())
            .flatten()
            .filter(|v| v.is_finite() && *v > 0.0)
    });
    let mut out = CyclerLog {
        samples: Samples {
            path: path.to_string(),
            time_s: Vec::new(),
            current_a: Vec::new(),
            voltage_v: Vec::new(),
            thrust_g: None,
            throttle: None,
            lines: Vec::new(),
        },
        status: Vec::new(),
        step: Vec::new(),
        step_time_s: Vec::new(),
        ah_counter: c_cap.map(|_| Vec::new()),
        temperature_c: c_temp.map(|_| Vec::new()),
        nominal_capacity_ah,
        header_line,
        repeats: Vec::new(),
    };
    let mut previous: Option<String> = None;
    for (k, text) in lines.iter().enumerate().skip(header_idx + 1) {
        let line = k as u64 + 1;
        // The units row, and blank lines (the file ends with one).
        if text.is_empty() || (text.starts_with(',') && text.contains('[')) {
            continue;
        }
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        let widest = [
            Some(c_step),
            Some(c_status),
            Some(c_prog),
            Some(c_v),
            Some(c_i),
            c_step_time,
            c_cap,
            c_temp,
        ]
        .into_iter()
        .flatten()
        .max()
        .unwrap_or(0);
        if fields.len() <= widest {
            return Err(LogError::Malformed {
                path: path.to_string(),
                line,
                message: format!(
                    "{} fields where the cycler's header row (line {header_line}) has {}",
                    fields.len(),
                    header.len()
                ),
            });
        }
        let number = |c: usize| -> Result<f64, LogError> {
            fields[c]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| LogError::NotANumber {
                    path: path.to_string(),
                    line,
                    column: header[c].clone(),
                    column_no: c + 1,
                    value: fields[c].to_string(),
                })
        };
        let duration = |c: usize| -> Result<f64, LogError> {
            parse_duration(fields[c]).ok_or_else(|| LogError::Malformed {
                path: path.to_string(),
                line,
                message: format!(
                    "column {} ({}): {:?} is not a duration h:mm:ss.fff",
                    c + 1,
                    header[c],
                    fields[c]
                ),
            })
        };
        let t = duration(c_prog)?;
        let v = number(c_v)?;
        let i = number(c_i)?;
        let step = fields[c_step]
            .parse::<u32>()
            .map_err(|_| LogError::NotANumber {
                path: path.to_string(),
                line,
                column: header[c_step].clone(),
                column_no: c_step + 1,
                value: fields[c_step].to_string(),
            })?;
        let step_time = match c_step_time {
            Some(c) => duration(c)?,
            None => 0.0,
        };
        let cap = c_cap.map(number).transpose()?;
        let temp = c_temp.map(number).transpose()?;
        // A repeated row is the same but for the temperature, which the
        // cycler samples again (the cold set's exports).
        let key: String = fields
            .iter()
            .enumerate()
            .filter(|(k, _)| Some(*k) != c_temp)
            .map(|(_, f)| *f)
            .collect::<Vec<_>>()
            .join(",");
        if let Some(&t0) = out.samples.time_s.last() {
            if t == t0 && previous.as_deref() == Some(key.as_str()) {
                out.repeats.push(line);
                continue;
            }
            if t <= t0 {
                return Err(LogError::NonMonotoneTime {
                    path: path.to_string(),
                    line,
                    column: header[c_prog].clone(),
                    column_no: c_prog + 1,
                    value: t,
                    previous: t0,
                    previous_line: out.samples.lines.last().copied().unwrap_or(0),
                });
            }
        }
        previous = Some(key);
        out.samples.time_s.push(t);
        out.samples.voltage_v.push(v);
        out.samples.current_a.push(-i);
        out.samples.lines.push(line);
        out.status.push(Status::parse(fields[c_status]));
        out.step.push(step);
        out.step_time_s.push(step_time);
        if let (Some(col), Some(c)) = (out.ah_counter.as_mut(), cap) {
            col.push(c);
        }
        if let (Some(col), Some(c)) = (out.temperature_c.as_mut(), temp) {
            col.push(c);
        }
    }
    if out.samples.len() < 2 {
        return Err(LogError::TooFewPoints {
            path: path.to_string(),
            what: format!(
                "{} data row(s) after the cycler's header row (line {header_line}); a log needs \
                 at least 2",
                out.samples.len()
            ),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAD: &str = "Measurement ID,549\r\nBattery Type,Li-ion\r\nNominal Capacity, 3\r\n\r\n\0\r\n\
        Time Stamp,Step,Status,Prog Time,Step Time,Cycle,Cycle Level,Procedure,Voltage,Current,Temperature,Capacity,WhAccu,Cnt,\r\n\
        ,,,,,,,,[V],[A],[C],[Ah],[Wh],[Cnt],\r\n";

    fn row(t: &str, status: &str, v: f64, i: f64, cap: f64) -> String {
        format!(
            "10/26/2018 9:29:22 AM,22,{status},{t},00:01:00.000,0,0,P,{v},{i},24.0,{cap},0,13,\r\n"
        )
    }

    #[test]
    fn reads_the_digatron_layout_by_content() {
        let text = format!(
            "{HEAD}{}{}{}{}",
            row("29:20:19.688", "DCH", 4.17604, -0.15069, -0.00254),
            row("29:21:19.688", "DCH", 4.17301, -0.15325, -0.00507),
            row("29:22:19.688", "PAU", 4.18, 0.0, -0.00507),
            row("29:22:19.688", "PAU", 4.18, 0.0, -0.00507),
        );
        let Log::Cycler(c) = read_bytes(text.as_bytes(), "x.csv").unwrap() else {
            panic!("not read as a cycler export");
        };
        assert_eq!(c.header_line, 6);
        assert_eq!(c.samples.lines, vec![8, 9, 10]);
        assert_eq!(c.repeats, vec![11]);
        assert_eq!(c.samples.time_s[0], 29.0 * 3600.0 + 20.0 * 60.0 + 19.688);
        assert_eq!(c.samples.current_a[1], 0.15325);
        assert_eq!(
            c.status,
            vec![Status::Discharge, Status::Discharge, Status::Pause]
        );
        assert_eq!(c.nominal_capacity_ah, Some(3.0));
        assert_eq!(c.runs(Status::Discharge), vec![(0, 1)]);
        assert_eq!(c.main_discharge(), Some((0, 1)));
        // -0.00507 against the counter taken back to the step's start.
        let at_start = -0.00254 + 0.15069 * 60.0 / 3600.0;
        assert!((c.counter_ah(0, 1).unwrap() - (at_start + 0.00507)).abs() < 1e-12);
        // socpilot's own CSV still reads as one.
        let csv = "time_s,current_a,voltage_v\n0,1,4\n1,1,3.9\n";
        assert!(matches!(
            read_bytes(csv.as_bytes(), "y.csv").unwrap(),
            Log::Csv(_)
        ));
    }

    #[test]
    fn garbage_rows_name_their_line() {
        let good = row("29:20:19.688", "DCH", 4.17, -0.15, -0.002);
        let cases = [
            (
                row("29:21:19.688", "DCH", 4.17, -0.15, -0.003).replace("4.17,", "4.1x7,"),
                "Voltage",
            ),
            ("garbage\r\n".to_string(), "fields"),
            (row("29:2x:19.688", "DCH", 4.17, -0.15, -0.003), "Prog Time"),
            (
                row("29:19:19.688", "DCH", 4.17, -0.15, -0.003),
                "does not increase",
            ),
        ];
        for (bad, what) in cases {
            let text = format!("{HEAD}{good}{bad}");
            let e = read_bytes(text.as_bytes(), "x.csv").unwrap_err();
            let msg = e.to_string();
            assert!(msg.starts_with("x.csv: line 9"), "{msg}");
            assert!(msg.contains(what), "{msg}");
        }
        let e = read_bytes(HEAD.as_bytes(), "x.csv").unwrap_err();
        assert!(matches!(e, LogError::TooFewPoints { .. }), "{e}");
    }
}
