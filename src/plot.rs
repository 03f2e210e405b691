//! What every figure shares, the simulator's and the calibration's alike:
//! the font, the palette, the white titled backdrop and the legend box.

use plotters::chart::{ChartContext, SeriesAnno};
use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;

/// The palette's first colours (matplotlib's), in the order series use them.
pub const BLUE: RGBColor = RGBColor(31, 119, 180);
pub const ORANGE: RGBColor = RGBColor(255, 127, 14);
pub const GREEN: RGBColor = RGBColor(44, 160, 44);
pub const RED: RGBColor = RGBColor(214, 39, 40);

/// Fonts tried for text, first match wins (SOCPILOT_FONT before these).
const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation/LiberationSans-Regular.ttf",
];

/// Registers a system font for plotters' text, once per process (the
/// simulator's and the calibration plots share it). Returns the paths
/// tried when none loads.
pub fn register_font() -> Result<(), String> {
    use std::sync::OnceLock;
    static RESULT: OnceLock<Result<(), String>> = OnceLock::new();
    RESULT
        .get_or_init(|| {
            let env = std::env::var("SOCPILOT_FONT").ok();
            let candidates: Vec<String> = env
                .into_iter()
                .chain(FONT_PATHS.iter().map(|s| s.to_string()))
                .collect();
            for path in &candidates {
                if let Ok(bytes) = std::fs::read(path) {
                    // plotters keeps fonts for the life of the process.
                    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                    if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                        .is_ok()
                    {
                        return Ok(());
                    }
                }
            }
            Err(candidates.join(", "))
        })
        .clone()
}

/// Fills `root` white and, when text can be drawn, puts `title` on top;
/// returns the area left for the panels.
pub fn backdrop<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    text: bool,
) -> Result<DrawingArea<DB, Shift>, String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    if text {
        root.titled(title, ("sans-serif", 22))
            .map_err(|e| e.to_string())
    } else {
        Ok(root.clone())
    }
}

/// Names a drawn series in the legend, with a short line of its colour.
pub fn label_series<DB: DrawingBackend>(
    drawn: &mut SeriesAnno<'_, DB>,
    name: &str,
    color: RGBColor,
) {
    drawn
        .label(name)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
}

/// Draws the legend box of `chart`'s labelled series.
pub fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())
}
