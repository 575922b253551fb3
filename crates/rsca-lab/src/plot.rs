//! PNG figures of the paper's kind, drawn with plotters' bitmap backend:
//! the hysteresis loop of Fig. 1 ([`hysteresis_loop_png`]), curves of several baselines against
//! difficulty with ± SEM bands like Fig. 6 ([`lines_png`]) and α traces like Fig. 5's bottom
//! panels ([`trace_png`]).
//!
//! Text is set in DejaVu Sans compiled into the binary (`assets/DejaVuSans.ttf`, license beside
//! it), so a plot looks the same on a machine without fonts and no system font lookup happens.
//! The same input gives the same PNG bytes.
//!
//! Input rules, the same for every function: an empty series list, an empty series, or vectors
//! of one series with different lengths are errors; a point with a non-finite coordinate is
//! left out and the curve is broken there (a gap in the data stays visible as a gap); a series
//! with no finite point at all is an error.

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::ranged1d::Ranged;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Width of every figure in pixels.
pub const WIDTH: u32 = 900;
/// Height of every figure in pixels.
pub const HEIGHT: u32 = 600;

const FONT: &str = "sans-serif";

/// The legend panel's widest extent: two fifths of the figure (labels wrap to fit it).
const LEGEND_MAX: u32 = WIDTH * 2 / 5;
/// The panel's width besides the text: swatch 40 px, gap 8, right margin 24 (the text
/// estimate runs a little short).
const LEGEND_CHROME: u32 = 72;

/// Polylines with more points than this are stroked 1 px wide: plotters strokes wider lines
/// as polygons with unbounded miter joins, which on a dense zig-zag (a per-decision trace)
/// throw spikes far outside the chart.
const DENSE_POINTS: usize = 600;

/// Width of the legend panel for its wrapped `lines`.
fn legend_width(area: &DrawingArea<BitMapBackend<'_>, Shift>, lines: &[Vec<String>]) -> u32 {
    let style = (FONT, 16).into_font().into_text_style(area);
    let widest = lines
        .iter()
        .flatten()
        .filter_map(|l| area.estimate_text_size(l, &style).ok())
        .map(|(w, _)| w)
        .max()
        .unwrap_or(0);
    (widest + LEGEND_CHROME).clamp(130, LEGEND_MAX)
}
/// Most labelled ticks per axis.
const TICKS: usize = 10;
const FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Why a figure was not written.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlotError {
    /// Nothing to draw: no series, or a series with no points.
    #[error("{what} is empty")]
    Empty {
        /// which input
        what: String,
    },
    /// Vectors of one series that pair up point by point had different lengths.
    #[error("{what} has length {got}, expected {expected}")]
    LengthMismatch {
        /// which vector
        what: String,
        /// its length
        got: usize,
        /// the length of the series' x
        expected: usize,
    },
    /// Every point of a series had a non-finite coordinate.
    #[error("{what} has no finite point")]
    NoFinitePoints {
        /// which series
        what: String,
    },
    /// A requested axis range was not finite and increasing.
    #[error("axis range ({low}, {high}) must be finite with low < high")]
    BadRange {
        /// lower end
        low: f64,
        /// upper end
        high: f64,
    },
    /// The embedded font could not be registered.
    #[error("font: {0}")]
    Font(String),
    /// plotters or the PNG encoder failed (e.g. the directory does not exist).
    #[error("drawing: {0}")]
    Draw(String),
}

fn draw_err<E: std::fmt::Display>(e: E) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// Registers the embedded font once per process; plotters keeps fonts in a global table.
fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
                .map_err(|_| "embedded DejaVuSans.ttf is not a valid font".to_string())
        })
        .clone()
        .map_err(PlotError::Font)
}

/// One curve with its standard-error band: `mean[i] ± sem[i]` at `x[i]`, e.g. an activation
/// rate over seeds at each difficulty level (Fig. 1's error bars, "± SEM, n = 10 seeds").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Band {
    /// Legend text.
    pub label: String,
    /// Abscissae, in the order the curve is drawn (a sweep's order is fine).
    pub x: Vec<f64>,
    /// Ordinates.
    pub mean: Vec<f64>,
    /// Standard error at each point, as long as `x`; empty for a curve without a band.
    pub sem: Vec<f64>,
}

/// A drawable run of consecutive finite points `(x, mean, sem)`.
type Run = Vec<(f64, f64, f64)>;

/// Checks a band and cuts it into runs of finite points.
fn band_runs(band: &Band) -> Result<Vec<Run>, PlotError> {
    let what = format!("series '{}'", band.label);
    let n = band.x.len();
    if n == 0 {
        return Err(PlotError::Empty { what });
    }
    let check = |name: &str, v: &[f64]| {
        if v.len() == n {
            Ok(())
        } else {
            Err(PlotError::LengthMismatch {
                what: format!("{name} of {what}"),
                got: v.len(),
                expected: n,
            })
        }
    };
    check("mean", &band.mean)?;
    if !band.sem.is_empty() {
        check("sem", &band.sem)?;
    }
    let mut runs = Vec::new();
    let mut run = Run::new();
    for i in 0..n {
        let sem = band.sem.get(i).copied().unwrap_or(0.0);
        let (x, m) = (band.x[i], band.mean[i]);
        if x.is_finite() && m.is_finite() && sem.is_finite() {
            run.push((x, m, sem.abs()));
        } else if !run.is_empty() {
            runs.push(std::mem::take(&mut run));
        }
    }
    if !run.is_empty() {
        runs.push(run);
    }
    if runs.is_empty() {
        return Err(PlotError::NoFinitePoints { what });
    }
    Ok(runs)
}

/// Ten distinguishable colours (matplotlib's tab10, which the paper's figures use): blue, red,
/// green, orange, purple, brown, pink, grey, olive, cyan.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// What a legend entry shows beside its text.
#[derive(Clone, Copy)]
enum Swatch {
    Line { colour: RGBColor, dashed: bool },
    Patch(RGBAColor),
}

struct LegendEntry {
    label: String,
    swatch: Swatch,
}

/// A range that always has width: pads a degenerate one, adds a margin of 5% otherwise.
fn padded(low: f64, high: f64) -> (f64, f64) {
    if high > low {
        let pad = 0.05 * (high - low);
        (low - pad, high + pad)
    } else {
        let pad = if low == 0.0 { 1.0 } else { 0.1 * low.abs() };
        (low - pad, high + pad)
    }
}

/// Widens a range by `frac` of its width at both ends, so that a curve lying on an axis end
/// (an activation rate of exactly 0 or 1) is not hidden under the axis line.
fn widened(r: (f64, f64), frac: f64) -> (f64, f64) {
    let pad = frac * (r.1 - r.0);
    (r.0 - pad, r.1 + pad)
}

/// Decimals needed by the tick labels plotters will put on an axis over `range` (it asks for
/// the same [`TICKS`] bold key points), so that every label of an axis has the same number of
/// them ("0.0 … 1.0", "10 … 15") and none shows float noise (0.6000000000000001).
/// `None` when the ticks need more than 4 decimals: scientific notation reads better there.
fn tick_decimals(range: (f64, f64)) -> Option<usize> {
    let ticks = RangedCoordf64::from(range.0..range.1).key_points(TICKS);
    let decimals = ticks
        .iter()
        .map(|v| {
            let s = format!("{v:.8}");
            let s = s.trim_end_matches('0');
            s.len() - s.find('.').map_or(s.len(), |dot| dot + 1)
        })
        .max()
        .unwrap_or(0);
    (decimals <= 4).then_some(decimals)
}

fn tick_label(v: f64, decimals: Option<usize>) -> String {
    match decimals {
        Some(d) => {
            let s = format!("{v:.d$}");
            // "-0.0" for a tick that is zero up to rounding
            if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
                s[1..].to_string()
            } else {
                s
            }
        }
        None => format!("{v:.2e}"),
    }
}

fn check_range(r: (f64, f64)) -> Result<(f64, f64), PlotError> {
    if r.0.is_finite() && r.1.is_finite() && r.0 < r.1 {
        Ok(r)
    } else {
        Err(PlotError::BadRange {
            low: r.0,
            high: r.1,
        })
    }
}

/// Extent of `mean ± sem` (or of x) over every run.
fn extent(runs: &[Vec<Run>], f: impl Fn(&(f64, f64, f64)) -> (f64, f64)) -> (f64, f64) {
    runs.iter()
        .flatten()
        .flatten()
        .map(f)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (a, b)| {
            (lo.min(a), hi.max(b))
        })
}

/// The figure's skeleton: title, legend panel on the right (outside the data, so it never
/// hides a curve), and the chart area with its axes.
struct Frame<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    x_range: (f64, f64),
    y_range: (f64, f64),
    legend: Vec<LegendEntry>,
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

impl Frame<'_> {
    /// Draws title, axes and legend, lets `body` draw the data, then writes the PNG to `path`.
    fn render(
        &self,
        path: &Path,
        body: impl FnOnce(&mut Chart<'_, '_>) -> Result<(), PlotError>,
    ) -> Result<(), PlotError> {
        ensure_font()?;
        let root = BitMapBackend::new(path, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let body_area = root
            .titled(self.title, (FONT, 24).into_font().color(&BLACK))
            .map_err(draw_err)?;

        let legend = self.legend_lines(&body_area);
        let legend_width = legend_width(&body_area, &legend);
        let (plot_area, legend_area) = body_area.split_horizontally(WIDTH - legend_width);

        let x_decimals = tick_decimals(self.x_range);
        let y_decimals = tick_decimals(self.y_range);
        let x_fmt = |v: &f64| tick_label(*v, x_decimals);
        let y_fmt = |v: &f64| tick_label(*v, y_decimals);
        let mut chart = ChartBuilder::on(&plot_area)
            .margin_top(10)
            .margin_left(10)
            .margin_right(20)
            .margin_bottom(10)
            .x_label_area_size(55)
            .y_label_area_size(75)
            .build_cartesian_2d(
                self.x_range.0..self.x_range.1,
                self.y_range.0..self.y_range.1,
            )
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(self.x_label)
            .y_desc(self.y_label)
            .x_labels(TICKS)
            .y_labels(TICKS)
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 18))
            .bold_line_style(BLACK.mix(0.12))
            .light_line_style(BLACK.mix(0.04))
            .draw()
            .map_err(draw_err)?;

        body(&mut chart)?;
        self.draw_legend(&legend_area, &legend)?;
        root.present().map_err(draw_err)
    }

    /// Each legend label as the lines it is drawn in: wrapped at spaces so that no line is
    /// wider than the panel's text column (a long variant name would otherwise run off the
    /// figure's right edge).
    fn legend_lines(&self, area: &DrawingArea<BitMapBackend<'_>, Shift>) -> Vec<Vec<String>> {
        let style = (FONT, 16).into_font().into_text_style(area);
        let width = |t: &str| area.estimate_text_size(t, &style).map_or(0, |(w, _)| w);
        let column = LEGEND_MAX - LEGEND_CHROME;
        self.legend
            .iter()
            .map(|e| {
                let mut lines: Vec<String> = Vec::new();
                for word in e.label.split(' ') {
                    match lines.last_mut() {
                        Some(line) if width(&format!("{line} {word}")) <= column => {
                            line.push(' ');
                            line.push_str(word);
                        }
                        _ => lines.push(word.to_string()),
                    }
                }
                lines
            })
            .collect()
    }

    fn draw_legend(
        &self,
        area: &DrawingArea<BitMapBackend<'_>, Shift>,
        lines: &[Vec<String>],
    ) -> Result<(), PlotError> {
        let text = (FONT, 16).into_font().color(&BLACK);
        let row = 28;
        let continued = 19;
        let mut y = 22;
        for (entry, label) in self.legend.iter().zip(lines) {
            match entry.swatch {
                Swatch::Line { colour, dashed } => {
                    let style = colour.stroke_width(3);
                    if dashed {
                        for x0 in [4, 18, 32] {
                            area.draw(&PathElement::new([(x0, y), (x0 + 9, y)], style))
                                .map_err(draw_err)?;
                        }
                    } else {
                        area.draw(&PathElement::new([(4, y), (40, y)], style))
                            .map_err(draw_err)?;
                    }
                }
                Swatch::Patch(fill) => {
                    area.draw(&Rectangle::new([(4, y - 8), (40, y + 8)], fill.filled()))
                        .map_err(draw_err)?;
                }
            }
            for (k, line) in label.iter().enumerate() {
                area.draw(&Text::new(
                    line.clone(),
                    (48, y + continued * k as i32),
                    text.pos(Pos::new(HPos::Left, VPos::Center)),
                ))
                .map_err(draw_err)?;
            }
            y += row + continued * (label.len().max(1) as i32 - 1);
        }
        Ok(())
    }
}

/// Clamps into the y range so that a band reaching past an axis end is drawn to the edge
/// instead of over the axis labels.
fn clamp_y(y: f64, range: (f64, f64)) -> f64 {
    y.clamp(range.0, range.1)
}

/// Draws one band's shaded ± SEM region and its line, run by run.
fn draw_band(
    chart: &mut Chart<'_, '_>,
    runs: &[Run],
    colour: RGBColor,
    dashed: bool,
    y_range: (f64, f64),
) -> Result<(), PlotError> {
    for run in runs {
        if run.iter().any(|p| p.2 > 0.0) {
            let upper = run.iter().map(|&(x, m, s)| (x, clamp_y(m + s, y_range)));
            let lower = run
                .iter()
                .rev()
                .map(|&(x, m, s)| (x, clamp_y(m - s, y_range)));
            let outline: Vec<(f64, f64)> = upper.chain(lower).collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    colour.mix(0.18).filled(),
                )))
                .map_err(draw_err)?;
        }
        let pts = run.iter().map(|&(x, m, _)| (x, clamp_y(m, y_range)));
        let style = colour.stroke_width(3);
        if dashed {
            chart
                .draw_series(DashedLineSeries::new(pts, 12, 7, style))
                .map_err(draw_err)?;
        } else {
            chart
                .draw_series(LineSeries::new(pts, style))
                .map_err(draw_err)?;
        }
        if let [(x, m, s)] = run[..] {
            // A lone point has neither line nor band: a dot with an error bar instead.
            let bar = [(x, clamp_y(m - s, y_range)), (x, clamp_y(m + s, y_range))];
            chart
                .draw_series(std::iter::once(PathElement::new(
                    bar,
                    colour.stroke_width(2),
                )))
                .map_err(draw_err)?;
            chart
                .draw_series(std::iter::once(Circle::new(
                    (x, clamp_y(m, y_range)),
                    4,
                    colour.filled(),
                )))
                .map_err(draw_err)?;
        }
    }
    Ok(())
}

/// Fig. 1 of the paper: the hysteresis loop. Loading (difficulty rising, blue solid) and
/// unloading (falling, red dashed) Slow Mode activation rates against difficulty, each with its
/// ± SEM band, the region between the two curves shaded grey — the integrand of Eq. 7 — and the
/// area (from `rsca_core::metrics::hysteresis_area`) in the title. The y axis is the activation
/// rate in [0, 1].
pub fn hysteresis_loop_png(
    path: &Path,
    title: &str,
    x_label: &str,
    load: &Band,
    unload: &Band,
    area: Option<f64>,
) -> Result<(), PlotError> {
    let load_runs = band_runs(load)?;
    let unload_runs = band_runs(unload)?;
    let x_range = check_range(padded_x(&[load_runs.clone(), unload_runs.clone()]))?;
    // Rates live in [0, 1]; the axis shows a little more so that 0 and 1 stay visible.
    let y_range = (0.0, 1.0);

    // The loop outline: loading from easy to hard, then unloading from hard back to easy.
    // Filled as one polygon, crossing curves give two lobes, both shaded, as |σ_load − σ_unload|.
    let mut forward: Vec<(f64, f64)> = load_runs.iter().flatten().map(|p| (p.0, p.1)).collect();
    let mut back: Vec<(f64, f64)> = unload_runs.iter().flatten().map(|p| (p.0, p.1)).collect();
    forward.sort_by(|a, b| a.0.total_cmp(&b.0));
    back.sort_by(|a, b| b.0.total_cmp(&a.0));
    let outline: Vec<(f64, f64)> = forward
        .into_iter()
        .chain(back)
        .map(|(x, y)| (x, clamp_y(y, y_range)))
        .collect();

    let grey = RGBColor(110, 110, 110).mix(0.22);
    let load_colour = PALETTE[0];
    let unload_colour = PALETTE[1];
    let title = match area {
        Some(a) => format!("{title}   (hysteresis area = {a:.3})"),
        None => title.to_string(),
    };
    let frame = Frame {
        title: &title,
        x_label,
        y_label: "H-layer activation rate",
        x_range,
        y_range: widened(y_range, 0.02),
        legend: vec![
            LegendEntry {
                label: load.label.clone(),
                swatch: Swatch::Line {
                    colour: load_colour,
                    dashed: false,
                },
            },
            LegendEntry {
                label: unload.label.clone(),
                swatch: Swatch::Line {
                    colour: unload_colour,
                    dashed: true,
                },
            },
            LegendEntry {
                label: "hysteresis area".to_string(),
                swatch: Swatch::Patch(grey),
            },
            LegendEntry {
                label: "± SEM".to_string(),
                swatch: Swatch::Patch(load_colour.mix(0.18)),
            },
        ],
    };
    frame.render(path, |chart| {
        chart
            .draw_series(std::iter::once(Polygon::new(outline, grey.filled())))
            .map_err(draw_err)?;
        draw_band(chart, &load_runs, load_colour, false, y_range)?;
        draw_band(chart, &unload_runs, unload_colour, true, y_range)
    })
}

fn padded_x(runs: &[Vec<Run>]) -> (f64, f64) {
    let (lo, hi) = extent(runs, |p| (p.0, p.0));
    if hi > lo { (lo, hi) } else { padded(lo, hi) }
}

/// Several curves with ± SEM bands against one abscissa, each in its own colour with a legend:
/// returns or activation rates of the baselines against difficulty (Fig. 6), failure rates
/// (§5.5). `y_range` fixes the y axis (e.g. `(0.0, 1.0)` for rates); `None` fits the data.
pub fn lines_png(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Band],
    y_range: Option<(f64, f64)>,
) -> Result<(), PlotError> {
    if series.is_empty() {
        return Err(PlotError::Empty {
            what: "series".to_string(),
        });
    }
    let runs = series
        .iter()
        .map(band_runs)
        .collect::<Result<Vec<_>, _>>()?;
    let x_range = check_range(padded_x(&runs))?;
    // `y_range` clips the data; the axis shows 2% more so that curves on its ends stay visible.
    let (y_range, axis_range) = match y_range {
        Some(r) => {
            let r = check_range(r)?;
            (r, widened(r, 0.02))
        }
        None => {
            let (lo, hi) = extent(&runs, |p| (p.1 - p.2, p.1 + p.2));
            let r = check_range(padded(lo, hi))?;
            (r, r)
        }
    };
    let legend = series
        .iter()
        .enumerate()
        .map(|(i, s)| LegendEntry {
            label: s.label.clone(),
            swatch: Swatch::Line {
                colour: colour(i),
                dashed: false,
            },
        })
        .collect();
    let frame = Frame {
        title,
        x_label,
        y_label,
        x_range,
        y_range: axis_range,
        legend,
    };
    frame.render(path, |chart| {
        for (i, r) in runs.iter().enumerate() {
            draw_band(chart, r, colour(i), false, y_range)?;
        }
        Ok(())
    })
}

/// Time series against the step index, like the α traces of Fig. 5 (bottom): e.g. α for β = 0
/// and β = 0.9 over one episode, with `hlines` drawn as dashed horizontal lines (e.g. the
/// Slow Mode threshold α = 0.5). Series may differ in length.
pub fn trace_png(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<f64>)],
    hlines: &[(String, f64)],
) -> Result<(), PlotError> {
    trace_png_with_markers(path, title, x_label, y_label, series, hlines, &[])
}

/// [`trace_png`] with thin dotted vertical lines at the step indices in `markers`, e.g. where
/// the difficulty level changed during a sweep. Non-finite markers and hlines are skipped.
pub fn trace_png_with_markers(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<f64>)],
    hlines: &[(String, f64)],
    markers: &[f64],
) -> Result<(), PlotError> {
    if series.is_empty() {
        return Err(PlotError::Empty {
            what: "series".to_string(),
        });
    }
    let bands: Vec<Band> = series
        .iter()
        .map(|(label, ys)| Band {
            label: label.clone(),
            x: (0..ys.len()).map(|i| i as f64).collect(),
            mean: ys.clone(),
            sem: Vec::new(),
        })
        .collect();
    let runs = bands.iter().map(band_runs).collect::<Result<Vec<_>, _>>()?;
    let hlines: Vec<&(String, f64)> = hlines.iter().filter(|h| h.1.is_finite()).collect();
    let x_range = check_range(padded_x(&runs))?;
    let (mut lo, mut hi) = extent(&runs, |p| (p.1, p.1));
    for h in &hlines {
        lo = lo.min(h.1);
        hi = hi.max(h.1);
    }
    let y_range = check_range(padded(lo, hi))?;

    let mut legend: Vec<LegendEntry> = series
        .iter()
        .enumerate()
        .map(|(i, (label, _))| LegendEntry {
            label: label.clone(),
            swatch: Swatch::Line {
                colour: colour(i),
                dashed: false,
            },
        })
        .collect();
    // Reference lines in distinct greys, so that two of them can be told apart.
    let hline_colour = |k: usize| [RGBColor(40, 40, 40), RGBColor(150, 150, 150)][k % 2];
    legend.extend(
        hlines
            .iter()
            .enumerate()
            .map(|(k, (label, _))| LegendEntry {
                label: label.clone(),
                swatch: Swatch::Line {
                    colour: hline_colour(k),
                    dashed: true,
                },
            }),
    );
    let frame = Frame {
        title,
        x_label,
        y_label,
        x_range,
        y_range,
        legend,
    };
    frame.render(path, |chart| {
        let marker_style = BLACK.mix(0.35).stroke_width(1);
        for &m in markers.iter().filter(|m| m.is_finite()) {
            chart
                .draw_series(DashedLineSeries::new(
                    [(m, y_range.0), (m, y_range.1)],
                    2,
                    4,
                    marker_style,
                ))
                .map_err(draw_err)?;
        }
        for (k, (_, y)) in hlines.iter().enumerate() {
            chart
                .draw_series(DashedLineSeries::new(
                    [(x_range.0, *y), (x_range.1, *y)],
                    10,
                    6,
                    hline_colour(k).stroke_width(2),
                ))
                .map_err(draw_err)?;
        }
        for (i, r) in runs.iter().enumerate() {
            for run in r {
                let pts = run.iter().map(|&(x, y, _)| (x, y));
                let width = if run.len() > DENSE_POINTS { 1 } else { 2 };
                chart
                    .draw_series(LineSeries::new(pts, colour(i).stroke_width(width)))
                    .map_err(draw_err)?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    /// A fresh directory per test under the system temp dir (tests run in parallel), removed
    /// when the test passes unless `RSCA_KEEP_PLOTS` is set (to look at the figures).
    struct TempDir(PathBuf);

    impl TempDir {
        fn join(&self, name: &str) -> PathBuf {
            self.0.join(name)
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            if !std::thread::panicking() && std::env::var_os("RSCA_KEEP_PLOTS").is_none() {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
    }

    fn temp_dir(test: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("rsca-plot-{}-{test}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    #[test]
    fn tick_labels_share_decimals_per_axis() {
        assert_eq!(tick_decimals((-0.02, 1.02)), Some(1));
        assert_eq!(tick_label(0.6000000000000001, Some(1)), "0.6");
        assert_eq!(tick_label(1.0, Some(1)), "1.0");
        assert_eq!(tick_decimals((9.8, 15.0)), Some(0));
        assert_eq!(tick_label(-0.00001, Some(1)), "0.0");
        assert_eq!(tick_decimals((0.0, 3e-6)), None);
        assert_eq!(tick_label(1.5e-6, None), "1.50e-6");
    }

    fn assert_png(path: &Path) -> Vec<u8> {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{path:?} is not a PNG");
        // IHDR: width and height as big-endian u32 at bytes 16..24.
        assert_eq!(&bytes[16..20], &WIDTH.to_be_bytes());
        assert_eq!(&bytes[20..24], &HEIGHT.to_be_bytes());
        // A blank white 900×600 PNG compresses to a few kB; text, lines and bands do not.
        assert!(
            bytes.len() > 15_000,
            "{path:?} is only {} bytes",
            bytes.len()
        );
        bytes
    }

    fn sigmoid(x: f64) -> f64 {
        1.0 / (1.0 + (-x).exp())
    }

    /// A Fig. 1-like loop: unloading stays high longer than loading rose.
    fn loop_bands() -> (Band, Band) {
        let g: Vec<f64> = (0..27).map(|i| 9.8 + 0.2 * f64::from(i)).collect();
        let load: Vec<f64> = g.iter().map(|&x| sigmoid(3.0 * (x - 13.0))).collect();
        let unload: Vec<f64> = g.iter().map(|&x| sigmoid(3.0 * (x - 11.2))).collect();
        let sem = |m: &[f64]| m.iter().map(|v| 0.02 + 0.25 * v * (1.0 - v)).collect();
        (
            Band {
                label: "loading (g ↑)".into(),
                sem: sem(&load),
                x: g.clone(),
                mean: load,
            },
            Band {
                label: "unloading (g ↓)".into(),
                sem: sem(&unload),
                x: g.iter().rev().copied().collect(),
                mean: unload.into_iter().rev().collect(),
            },
        )
    }

    #[test]
    fn hysteresis_loop_writes_png_deterministically() {
        let dir = temp_dir("loop");
        let (load, unload) = loop_bands();
        let a = dir.join("loop_a.png");
        let b = dir.join("loop_b.png");
        let args = (
            "CartPole hysteresis loop (β = 0.9, τ = 0.5, K = 5)",
            "gravity g (m/s²)",
        );
        hysteresis_loop_png(&a, args.0, args.1, &load, &unload, Some(0.346)).unwrap();
        hysteresis_loop_png(&b, args.0, args.1, &load, &unload, Some(0.346)).unwrap();
        assert_eq!(
            assert_png(&a),
            assert_png(&b),
            "same input, different bytes"
        );
    }

    #[test]
    fn lines_and_gaps_write_png() {
        let dir = temp_dir("lines");
        let x: Vec<f64> = (0..21).map(|i| 1.0 + 0.1 * f64::from(i)).collect();
        let curve = |label: &str, f: &dyn Fn(f64) -> f64| Band {
            label: label.into(),
            x: x.clone(),
            mean: x.iter().map(|&d| f(d)).collect(),
            sem: x.iter().map(|&d| 3.0 + 4.0 * (d - 1.0)).collect(),
        };
        let mut single = curve("Single Policy", &|d| -110.0 - 120.0 * (d - 1.0).powi(2));
        single.mean[10] = f64::NAN; // a missing level: the curve breaks there
        let series = [
            curve("RSCA (β = 0.9)", &|d| -105.0 - 10.0 * (d - 1.0)),
            single,
            curve("Full Ensemble (Oracle)", &|d| -102.0 - 8.0 * (d - 1.0)),
            curve("Entropy gating", &|d| -108.0 - 40.0 * (d - 1.0)),
            curve("Random gating", &|d| -112.0 - 60.0 * (d - 1.0)),
        ];
        let p = dir.join("returns.png");
        lines_png(
            &p,
            "MountainCar: return vs difficulty",
            "difficulty δ",
            "return",
            &series,
            None,
        )
        .unwrap();
        assert_png(&p);
        let rate = |label: &str, f: &dyn Fn(f64) -> f64| Band {
            label: label.into(),
            x: x.clone(),
            mean: x.iter().map(|&d| f(d)).collect(),
            sem: x.iter().map(|&d| 0.03 + 0.05 * (d - 1.0)).collect(),
        };
        let rates = [
            rate("RSCA", &|d| sigmoid(4.0 * (d - 1.8))),
            rate("Full Ensemble", &|_| 1.0),
            rate("Single Policy", &|_| 0.0),
            rate("Random gating", &|_| 0.5),
        ];
        let p = dir.join("rates.png");
        lines_png(
            &p,
            "MountainCar: H-layer activation vs difficulty",
            "difficulty δ",
            "H-layer active rate",
            &rates,
            Some((0.0, 1.0)),
        )
        .unwrap();
        assert_png(&p);
    }

    #[test]
    fn long_legend_labels_wrap_inside_the_panel() {
        ensure_font().unwrap();
        let mut pixels = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
        let area = BitMapBackend::with_buffer(&mut pixels, (WIDTH, HEIGHT)).into_drawing_area();
        let long = "α, default (surprise-nominal-q0.999-threshold) beside the paper's gate, seed 0";
        let entry = |label: &str| LegendEntry {
            label: label.into(),
            swatch: Swatch::Patch(BLACK.to_rgba()),
        };
        let frame = Frame {
            title: "",
            x_label: "",
            y_label: "",
            x_range: (0.0, 1.0),
            y_range: (0.0, 1.0),
            legend: vec![entry(long), entry("α = 0.5")],
        };
        let lines = frame.legend_lines(&area);
        assert!(lines[0].len() >= 2, "{lines:?}");
        assert_eq!(lines[0].join(" "), long, "wrapping keeps every word");
        assert_eq!(lines[1], vec!["α = 0.5".to_string()]);
        let style = (FONT, 16).into_font().into_text_style(&area);
        for line in &lines[0] {
            let (w, _) = area.estimate_text_size(line, &style).unwrap();
            assert!(w <= LEGEND_MAX - LEGEND_CHROME, "{line:?} is {w} px");
        }
        assert!(legend_width(&area, &lines) <= LEGEND_MAX);
    }

    #[test]
    fn trace_writes_png() {
        let dir = temp_dir("trace");
        // α of Eq. 2 under a noisy α_raw: β = 0 follows the noise, β = 0.9 smooths it.
        let raw: Vec<f64> = (0..200)
            .map(|t| {
                let base = if (60..140).contains(&t) { 0.8 } else { 0.2 };
                let noise = ((t * 7919) % 100) as f64 / 100.0 - 0.5;
                (base + 0.8 * noise).clamp(0.0, 1.0)
            })
            .collect();
        let smooth: Vec<f64> = raw
            .iter()
            .scan(0.0, |a, &r| {
                *a = 0.9 * *a + 0.1 * r;
                Some(*a)
            })
            .collect();
        let p = dir.join("alpha.png");
        trace_png_with_markers(
            &p,
            "Gating signal α over one episode (σ = 0.3)",
            "step",
            "α",
            &[("β = 0".into(), raw), ("β = 0.9".into(), smooth)],
            &[("Slow Mode threshold 0.5".into(), 0.5)],
            &[60.0, 140.0],
        )
        .unwrap();
        assert_png(&p);
    }

    #[test]
    fn bad_input_is_an_error() {
        let dir = temp_dir("bad");
        let p = dir.join("never.png");
        let (load, mut unload) = loop_bands();
        unload.mean.pop();
        assert!(matches!(
            hysteresis_loop_png(&p, "t", "x", &load, &unload, None),
            Err(PlotError::LengthMismatch { .. })
        ));
        let mut short_sem = load.clone();
        short_sem.sem.truncate(3);
        assert!(matches!(
            lines_png(&p, "t", "x", "y", &[short_sem], None),
            Err(PlotError::LengthMismatch { .. })
        ));
        assert!(matches!(
            lines_png(&p, "t", "x", "y", &[], None),
            Err(PlotError::Empty { .. })
        ));
        let empty = Band {
            label: "e".into(),
            x: vec![],
            mean: vec![],
            sem: vec![],
        };
        assert!(matches!(
            lines_png(&p, "t", "x", "y", &[empty], None),
            Err(PlotError::Empty { .. })
        ));
        let nan = Band {
            label: "nan".into(),
            x: vec![1.0, 2.0],
            mean: vec![f64::NAN, f64::INFINITY],
            sem: vec![],
        };
        assert!(matches!(
            lines_png(&p, "t", "x", "y", &[nan], None),
            Err(PlotError::NoFinitePoints { .. })
        ));
        assert!(matches!(
            lines_png(
                &p,
                "t",
                "x",
                "y",
                std::slice::from_ref(&load),
                Some((1.0, 0.0))
            ),
            Err(PlotError::BadRange { .. })
        ));
        assert!(matches!(
            trace_png(&p, "t", "x", "y", &[], &[]),
            Err(PlotError::Empty { .. })
        ));
        assert!(matches!(
            trace_png(&p, "t", "x", "y", &[("a".into(), vec![])], &[]),
            Err(PlotError::Empty { .. })
        ));
        assert!(!p.exists(), "a rejected plot must not leave a file");
        // A directory that does not exist: a drawing error, not a panic.
        let missing = dir.join("no/such/dir/x.png");
        assert!(matches!(
            lines_png(&missing, "t", "x", "y", &[load], None),
            Err(PlotError::Draw(_))
        ));
    }

    #[test]
    fn single_points_and_constant_series_still_plot() {
        let dir = temp_dir("degenerate");
        let p = dir.join("one.png");
        let one = Band {
            label: "one level".into(),
            x: vec![9.8],
            mean: vec![0.4],
            sem: vec![0.1],
        };
        lines_png(&p, "one point", "g", "rate", &[one], None).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let p = dir.join("flat.png");
        trace_png(
            &p,
            "flat",
            "step",
            "α",
            &[("flat".into(), vec![0.0; 50])],
            &[],
        )
        .unwrap();
        assert_eq!(&std::fs::read(&p).unwrap()[..8], b"\x89PNG\r\n\x1a\n");
    }
}
