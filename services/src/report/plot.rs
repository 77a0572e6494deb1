//! Line plots to PNG (plotters, with an embedded font so no system fonts are needed): the
//! run's metrics.png and the experiment figures.

use anyhow::{Context, Result, anyhow};
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;
use std::sync::Once;

/// DejaVu Sans Mono (see assets/DejaVu-LICENSE).
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSansMono.ttf");

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is valid; a failure would only lose the labels.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One line of a panel.
#[derive(Clone, Debug)]
pub struct Series {
    pub label: String,
    pub colour: RGBColor,
    pub points: Vec<(f64, f64)>,
}

/// One chart: a title, axis labels and its lines.
#[derive(Clone, Debug)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_y: bool,
    pub series: Vec<Series>,
    /// A horizontal reference line (e.g. the habituation threshold).
    pub hline: Option<(f64, String)>,
}

/// Colours for strategies and statistics, distinguishable in print.
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

/// Draws `panels` stacked vertically into a PNG at `path`.
pub fn plot_panels(path: &Path, panels: &[Panel]) -> Result<()> {
    plot(path, panels, false)
}

/// Draws `panels` stacked vertically into a PNG at `path`, with a logarithmic x axis (for
/// times spanning orders of magnitude; points at x <= 0 are left out).
pub fn plot_panels_log_x(path: &Path, panels: &[Panel]) -> Result<()> {
    plot(path, panels, true)
}

fn plot(path: &Path, panels: &[Panel], log_x: bool) -> Result<()> {
    register_font();
    let height = 420 * panels.len().max(1) as u32;
    let root = BitMapBackend::new(path, (1100, height)).into_drawing_area();
    let draw = || -> Result<(), Box<dyn std::error::Error + '_>> {
        root.fill(&WHITE)?;
        let areas = root.split_evenly((panels.len().max(1), 1));
        for (panel, area) in panels.iter().zip(areas.iter()) {
            draw_panel(area, panel, log_x)?;
        }
        root.present()?;
        Ok(())
    };
    draw()
        .map_err(|e| anyhow!("{e}"))
        .with_context(|| format!("plotting {}", path.display()))
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    panel: &Panel,
    log_x: bool,
) -> Result<(), Box<dyn std::error::Error>> {
    let finite = |v: f64| v.is_finite() && (!panel.log_y || v > 0.0);
    let finite_x = |v: f64| v.is_finite() && (!log_x || v > 0.0);
    let shown = |p: &(f64, f64)| finite(p.1) && finite_x(p.0);
    let pts = || {
        panel
            .series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|p| shown(p))
    };
    let (x_min, x_max) = if log_x {
        let hi = pts().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
        let lo = pts().map(|p| p.0).fold(f64::INFINITY, f64::min);
        if lo.is_finite() && hi > lo {
            (lo, hi)
        } else if lo.is_finite() {
            (lo * 0.5, lo * 2.0)
        } else {
            (1e-3, 1.0)
        }
    } else {
        let hi = pts().map(|p| p.0).fold(1.0_f64, f64::max);
        (pts().map(|p| p.0).fold(hi, f64::min).min(0.0), hi)
    };
    let mut y_min = pts().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let mut y_max = pts().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    if let Some((h, _)) = &panel.hline
        && finite(*h)
    {
        y_min = y_min.min(*h);
        y_max = y_max.max(*h);
    }
    if !y_min.is_finite() {
        (y_min, y_max) = if panel.log_y { (1e-4, 1.0) } else { (0.0, 1.0) };
    }
    if y_max <= y_min {
        y_max = if panel.log_y {
            y_min * 10.0
        } else {
            y_min + 1.0
        };
    }
    // Curves against a logarithmic time axis start at the top left and fall to the right,
    // which leaves the lower left free for the legend.
    let legend_at = if log_x {
        SeriesLabelPosition::LowerLeft
    } else {
        SeriesLabelPosition::MiddleRight
    };
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(&panel.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(72);
    macro_rules! finish {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(panel.x_label.as_str())
                .y_desc(panel.y_label.as_str())
                .label_style(("sans-serif", 14))
                .draw()?;
            for s in &panel.series {
                let colour = s.colour;
                let drawn = chart.draw_series(LineSeries::new(
                    s.points.iter().copied().filter(|p| shown(p)),
                    colour.stroke_width(2),
                ))?;
                // A series without a label shares the legend entry of the one before it.
                if !s.label.is_empty() {
                    drawn.label(s.label.as_str()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 22, y)], colour.stroke_width(2))
                    });
                }
            }
            if let Some((h, label)) = &panel.hline {
                let red = RGBColor(200, 0, 0);
                chart
                    .draw_series(LineSeries::new(
                        vec![(x_min, *h), (x_max, *h)],
                        red.stroke_width(1),
                    ))?
                    .label(label.as_str())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], red));
            }
            chart
                .configure_series_labels()
                .position(legend_at)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()?;
        }};
    }
    let pad = (y_max - y_min) * 0.05;
    match (log_x, panel.log_y) {
        (false, true) => finish!(
            builder.build_cartesian_2d(x_min..x_max, (y_min * 0.8..y_max * 1.25).log_scale())?
        ),
        (false, false) => {
            finish!(builder.build_cartesian_2d(x_min..x_max, y_min - pad..y_max + pad)?)
        }
        (true, true) => finish!(builder.build_cartesian_2d(
            (x_min..x_max).log_scale(),
            (y_min * 0.8..y_max * 1.25).log_scale()
        )?),
        (true, false) => finish!(
            builder.build_cartesian_2d((x_min..x_max).log_scale(), y_min - pad..y_max + pad)?
        ),
    }
    Ok(())
}
