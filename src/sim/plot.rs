//! Figures of a simulated run like the paper's Figs. 20, 21 and 27: the
//! controlled quantity against its set-point, SOC (true and estimated), kb,
//! and the pack's voltage and current over time. SVG or PNG by extension.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::plot::{BLUE, GREEN, ORANGE, RED, backdrop, draw_legend, label_series, register_font};
use crate::sim::trace::TraceRow;

/// What the top panel shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopPanel {
    /// Altitude against the set-point (flight).
    Altitude,
    /// Thrust against the reference (bench).
    Thrust,
}

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: the plot file must end in .svg or .png")]
    Extension { path: String },
    #[error("{path}: nothing to plot (the run logged no samples)")]
    Empty { path: String },
    #[error(
        "{path}: a PNG needs a TrueType font and none was found (tried {tried}); set SOCPILOT_FONT to a .ttf file or write an .svg"
    )]
    NoFont { path: String, tried: String },
    #[error("{path}: {message}")]
    Draw { path: String, message: String },
}

/// Draws `rows` to `path` (.svg or .png) with `title` on top.
pub fn plot(path: &Path, rows: &[TraceRow], top: TopPanel, title: &str) -> Result<(), PlotError> {
    let shown = path.display().to_string();
    if rows.is_empty() {
        return Err(PlotError::Empty { path: shown });
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let font = register_font();
    let size = (1000, 1400);
    let draw_err = |message: String| PlotError::Draw {
        path: shown.clone(),
        message,
    };
    match ext.as_deref() {
        Some("svg") => {
            let root = SVGBackend::new(path, size).into_drawing_area();
            draw(&root, rows, top, title, font.is_ok()).map_err(draw_err)?;
            root.present().map_err(|e| draw_err(e.to_string()))
        }
        Some("png") => {
            if let Err(tried) = font {
                return Err(PlotError::NoFont { path: shown, tried });
            }
            let root = BitMapBackend::new(path, size).into_drawing_area();
            draw(&root, rows, top, title, true).map_err(draw_err)?;
            root.present().map_err(|e| draw_err(e.to_string()))
        }
        _ => Err(PlotError::Extension { path: shown }),
    }
}

fn finite_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-3);
    (lo - pad, hi + pad)
}

type Series<'a> = (&'a str, RGBColor, Box<dyn Fn(&TraceRow) -> f64 + 'a>);

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    rows: &[TraceRow],
    y_label: &str,
    series: Vec<Series<'_>>,
    text: bool,
) -> Result<(), String> {
    let t_max = rows.last().map_or(1.0, |r| r.time_s / 60.0).max(1e-3);
    let (lo, hi) = finite_range(series.iter().flat_map(|(_, _, f)| rows.iter().map(f)));
    let mut builder = ChartBuilder::on(area);
    builder.margin(10);
    if text {
        builder.x_label_area_size(35).y_label_area_size(60);
    }
    let mut chart = builder
        .build_cartesian_2d(0.0..t_max, lo..hi)
        .map_err(|e| e.to_string())?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("time [min]").y_desc(y_label);
    } else {
        mesh.disable_x_mesh().disable_y_mesh();
    }
    mesh.draw().map_err(|e| e.to_string())?;
    // At most a few thousand points per line: enough for a 1000 px figure.
    let stride = (rows.len() / 4000).max(1);
    for (name, color, f) in &series {
        let points = rows
            .iter()
            .step_by(stride)
            .map(|r| (r.time_s / 60.0, f(r)))
            .filter(|(_, y)| y.is_finite());
        let drawn = chart
            .draw_series(LineSeries::new(points, color))
            .map_err(|e| e.to_string())?;
        if text {
            label_series(drawn, name, *color);
        }
    }
    if text {
        draw_legend(&mut chart)?;
    }
    Ok(())
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rows: &[TraceRow],
    top: TopPanel,
    title: &str,
    text: bool,
) -> Result<(), String> {
    let root = backdrop(root, title, text)?;
    let areas = root.split_evenly((5, 1));
    let (blue, orange, green, red) = (BLUE, ORANGE, GREEN, RED);
    let top_series: Vec<Series<'_>> = match top {
        TopPanel::Altitude => vec![
            ("altitude [m]", blue, Box::new(|r: &TraceRow| r.altitude_m)),
            ("set-point [m]", red, Box::new(|r: &TraceRow| r.setpoint)),
        ],
        TopPanel::Thrust => vec![
            ("thrust [g]", blue, Box::new(|r: &TraceRow| r.thrust_g)),
            ("reference [g]", red, Box::new(|r: &TraceRow| r.setpoint)),
        ],
    };
    let y = match top {
        TopPanel::Altitude => "altitude [m]",
        TopPanel::Thrust => "thrust [g]",
    };
    panel(&areas[0], rows, y, top_series, text)?;
    panel(
        &areas[1],
        rows,
        "SOC [%]",
        vec![
            ("true SOC", blue, Box::new(|r: &TraceRow| r.soc_true_pct)),
            (
                "estimated SOC",
                orange,
                Box::new(|r: &TraceRow| r.soc_est_pct),
            ),
        ],
        text,
    )?;
    panel(
        &areas[2],
        rows,
        "kb",
        vec![("kb", green, Box::new(|r: &TraceRow| r.kb))],
        text,
    )?;
    panel(
        &areas[3],
        rows,
        "voltage [V]",
        vec![("pack voltage", blue, Box::new(|r: &TraceRow| r.voltage_v))],
        text,
    )?;
    panel(
        &areas[4],
        rows,
        "current [A]",
        vec![("pack current", red, Box::new(|r: &TraceRow| r.current_a))],
        text,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows() -> Vec<TraceRow> {
        (0..600)
            .map(|k| {
                let t = f64::from(k);
                TraceRow {
                    time_s: t,
                    soc_true_pct: 100.0 - t / 10.0,
                    soc_est_pct: if k < 5 { f64::NAN } else { 100.2 - t / 10.0 },
                    kb: 1.0 + t / 3000.0,
                    voltage_v: 16.6 - t / 600.0,
                    current_a: 60.0,
                    thrust_command: 0.5,
                    thrust_g: 5200.0,
                    altitude_m: 5.0 + (t / 30.0).sin() * 0.1,
                    setpoint: 5.0,
                }
            })
            .collect()
    }

    #[test]
    fn draws_svg_and_png() {
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("run.svg");
        plot(&svg, &rows(), TopPanel::Altitude, "hover").unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(
            text.starts_with("<svg") && text.contains("<polyline"),
            "{}",
            &text[..200]
        );
        let png = dir.path().join("run.png");
        match plot(&png, &rows(), TopPanel::Thrust, "bench") {
            Ok(()) => {
                let bytes = std::fs::read(&png).unwrap();
                assert_eq!(&bytes[1..4], b"PNG");
            }
            // A machine without any TrueType font: the error says so.
            Err(PlotError::NoFont { .. }) => {}
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn refuses_unknown_extensions_and_empty_runs() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            plot(&dir.path().join("a.pdf"), &rows(), TopPanel::Altitude, "x"),
            Err(PlotError::Extension { .. })
        ));
        assert!(matches!(
            plot(&dir.path().join("a.svg"), &[], TopPanel::Altitude, "x"),
            Err(PlotError::Empty { .. })
        ));
    }
}
