//! PNG line/marker plots for run reports and validation figures (plotters,
//! bitmap backend). One entry point: [`plot`].

use anyhow::{Context, anyhow};
use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use std::ops::Range;
use std::path::Path;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    Line,
    Markers,
    DashedLine,
}

/// One labelled data series.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub style: Style,
}

/// Fixed, colour-blind-friendly-ish palette (matplotlib "tab10"); cycles after 10.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

const WIDTH: u32 = 800;
const HEIGHT: u32 = 600;

/// Padded linear range covering `values`; 5% padding each side, widened
/// sensibly when all values are equal (single point / zero range).
fn linear_range(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() || !hi.is_finite() {
        return 0.0..1.0;
    }
    let span = hi - lo;
    if span <= f64::EPSILON * lo.abs().max(hi.abs()) || span == 0.0 {
        let half = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        return (lo - half)..(hi + half);
    }
    (lo - 0.05 * span)..(hi + 0.05 * span)
}

/// Padded range for a log axis over the strictly positive `values`
/// (5% of the span in decades each side; one decade each side for a zero range).
fn log_range(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (lo, hi) = values
        .filter(|v| *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() || !hi.is_finite() {
        return 0.1..10.0;
    }
    let (l, h) = (lo.log10(), hi.log10());
    let pad = if h - l > 1e-12 { 0.05 * (h - l) } else { 1.0 };
    10f64.powf(l - pad)..10f64.powf(h + pad)
}

/// Compact tick labels (up to 6 significant digits, trailing zeros trimmed):
/// plain decimals for magnitudes in [1e-3, 1e5), scientific otherwise.
fn tick_label(v: &f64) -> String {
    fn trim(m: &str) -> &str {
        if m.contains('.') {
            m.trim_end_matches('0').trim_end_matches('.')
        } else {
            m
        }
    }
    let a = v.abs();
    if a == 0.0 {
        return "0".to_owned();
    }
    if (1e-3..1e5).contains(&a) {
        let decimals = (5 - a.log10().floor() as i32).max(0) as usize;
        let s = format!("{v:.decimals$}");
        let s = trim(&s);
        return if s == "-0" {
            "0".to_owned()
        } else {
            s.to_owned()
        };
    }
    let s = format!("{v:.5e}");
    match s.split_once('e') {
        Some((m, e)) => format!("{}e{e}", trim(m)),
        None => s,
    }
}

fn draw<DB, Y>(
    root: &DrawingArea<DB, Shift>,
    (title, x_label, y_label): (&str, &str, &str),
    series: &[Series],
    x_range: Range<f64>,
    y_range: Y,
    (log_y, legend): (bool, SeriesLabelPosition),
) -> anyhow::Result<()>
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("plot drawing failed: {e}");
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 26))
        .margin(15)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(x_range, y_range)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .axis_desc_style(("sans-serif", 18))
        .label_style(("sans-serif", 14))
        .x_label_formatter(&tick_label)
        .y_label_formatter(&tick_label)
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(200, 200, 200))
        .draw()
        .map_err(err)?;

    for (i, s) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let line = colour.stroke_width(2);
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite() && (!log_y || *y > 0.0))
            .collect();
        let anno = match s.style {
            Style::Line => chart.draw_series(LineSeries::new(pts, line)).map_err(err)?,
            Style::DashedLine => chart
                .draw_series(DashedLineSeries::new(pts, 10, 6, line))
                .map_err(err)?,
            Style::Markers => chart
                .draw_series(PointSeries::of_element(
                    pts,
                    4,
                    colour.filled(),
                    &|c, s, st| Circle::new(c, s, st),
                ))
                .map_err(err)?,
        };
        let anno = anno.label(s.label.as_str());
        match s.style {
            Style::Line => {
                anno.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], line));
            }
            Style::DashedLine => {
                anno.legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (9, 0)], line)
                        + PathElement::new(vec![(15, 0), (24, 0)], line)
                });
            }
            Style::Markers => {
                anno.legend(move |(x, y)| {
                    EmptyElement::at((x + 12, y)) + Circle::new((0, 0), 4, colour.filled())
                });
            }
        }
    }
    if series.iter().any(|s| !s.label.is_empty()) {
        chart
            .configure_series_labels()
            .position(legend)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The corner of the plot where the legend hides the fewest points: the legend box's size
/// is estimated from the labels (about 20 px per line, 8 px per character, on a plot area
/// of about 690 x 480 px), each corner's box is counted, and the upper right wins ties,
/// then the upper left, lower right, lower left. Line series count by their vertices.
fn legend_corner(
    series: &[Series],
    x: &Range<f64>,
    y: &Range<f64>,
    log_y: bool,
) -> SeriesLabelPosition {
    let labels: Vec<&str> = series
        .iter()
        .map(|s| s.label.as_str())
        .filter(|l| !l.is_empty())
        .collect();
    let longest = labels.iter().map(|l| l.chars().count()).max().unwrap_or(0);
    let width = ((longest as f64 * 8.0 + 50.0) / 690.0).min(1.0);
    let height = ((labels.len() as f64 * 20.0 + 16.0) / 480.0).min(1.0);
    let unit = |v: f64, r: &Range<f64>, log: bool| {
        if log {
            (v.ln() - r.start.ln()) / (r.end.ln() - r.start.ln())
        } else {
            (v - r.start) / (r.end - r.start)
        }
    };
    let points: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .filter(|(px, py)| px.is_finite() && py.is_finite() && (!log_y || *py > 0.0))
        .map(|(px, py)| (unit(px, x, false), unit(py, y, log_y)))
        .collect();
    let hidden = |right: bool, upper: bool| {
        points
            .iter()
            .filter(|(u, v)| {
                let in_x = if right {
                    *u >= 1.0 - width
                } else {
                    *u <= width
                };
                let in_y = if upper {
                    *v >= 1.0 - height
                } else {
                    *v <= height
                };
                in_x && in_y
            })
            .count()
    };
    [
        (SeriesLabelPosition::UpperRight, hidden(true, true)),
        (SeriesLabelPosition::UpperLeft, hidden(false, true)),
        (SeriesLabelPosition::LowerRight, hidden(true, false)),
        (SeriesLabelPosition::LowerLeft, hidden(false, false)),
    ]
    .into_iter()
    .min_by_key(|&(_, n)| n)
    .map(|(corner, _)| corner)
    .expect("four corners")
}

/// 800x600 PNG: title, axis labels, legend, auto ranges with 5% padding (handle a single point / zero range / NaN-free assumption); log_y optional.
///
/// Non-finite points are skipped; with `log_y`, points with `y <= 0` are skipped too.
/// An empty `series` (or one with no points) still produces a framed, empty chart.
pub fn plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    log_y: bool,
) -> anyhow::Result<()> {
    let finite = || {
        series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .filter(|(x, y)| x.is_finite() && y.is_finite() && (!log_y || *y > 0.0))
    };
    let x_range = linear_range(finite().map(|p| p.0));
    let root = BitMapBackend::new(path, (WIDTH, HEIGHT)).into_drawing_area();
    if log_y {
        let y = log_range(finite().map(|p| p.1));
        let legend = legend_corner(series, &x_range, &y, true);
        draw(
            &root,
            (title, x_label, y_label),
            series,
            x_range,
            y.log_scale(),
            (true, legend),
        )
    } else {
        let y = linear_range(finite().map(|p| p.1));
        let legend = legend_corner(series, &x_range, &y, false);
        draw(
            &root,
            (title, x_label, y_label),
            series,
            x_range,
            y,
            (false, legend),
        )
    }
    .with_context(|| format!("writing plot {}", path.display()))
}

/// A heat map of `values` (`cells[0]` x `cells[1]`, x fastest) over `extent`
/// ([x_lo, x_hi, y_lo, y_hi]) with colours from `range[0]` (white) to `range[1]` (dark blue),
/// and a colour bar labelled `value_label`; the picture keeps the field's aspect ratio.
#[allow(clippy::too_many_arguments)]
pub fn heatmap(
    path: &Path,
    title: &str,
    (x_label, y_label, value_label): (&str, &str, &str),
    cells: [usize; 2],
    extent: [f64; 4],
    values: &[f64],
    range: [f64; 2],
) -> anyhow::Result<()> {
    let (w, h) = (extent[1] - extent[0], extent[3] - extent[2]);
    let plot_h = 640u32;
    let plot_w = ((plot_h as f64 * w / h).round() as u32).clamp(160, 900);
    let bar_w = 150u32;
    let root = BitMapBackend::new(path, (plot_w + 100 + bar_w, plot_h + 130)).into_drawing_area();
    fn err<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> anyhow::Error {
        anyhow!("heat map drawing failed: {e}")
    }
    let colour = |v: f64| -> RGBColor {
        let t = ((v - range[0]) / (range[1] - range[0])).clamp(0.0, 1.0);
        let mix = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
        RGBColor(mix(255.0, 8.0), mix(255.0, 48.0), mix(255.0, 107.0))
    };
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, ("sans-serif", 18)).map_err(err)?;
    let (main, bar) = root.split_horizontally(plot_w + 100);
    let mut chart = ChartBuilder::on(&main)
        .margin(10)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(extent[0]..extent[1], extent[2]..extent[3])
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .axis_desc_style(("sans-serif", 16))
        .label_style(("sans-serif", 13))
        .x_label_formatter(&tick_label)
        .y_label_formatter(&tick_label)
        .draw()
        .map_err(err)?;
    let (dx, dy) = (w / cells[0] as f64, h / cells[1] as f64);
    chart
        .draw_series((0..cells[1]).flat_map(|j| {
            (0..cells[0]).map(move |i| {
                let v = values.get(i + cells[0] * j).copied().unwrap_or(f64::NAN);
                let (x0, y0) = (extent[0] + i as f64 * dx, extent[2] + j as f64 * dy);
                Rectangle::new([(x0, y0), (x0 + dx, y0 + dy)], colour(v).filled())
            })
        }))
        .map_err(err)?;
    let mut scale = ChartBuilder::on(&bar)
        .margin_top(10)
        .margin_bottom(55)
        .margin_left(10)
        .margin_right(40)
        .y_label_area_size(50)
        .caption(value_label, ("sans-serif", 14))
        .build_cartesian_2d(0.0..1.0, range[0]..range[1])
        .map_err(err)?;
    scale
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .label_style(("sans-serif", 13))
        .y_label_formatter(&tick_label)
        .draw()
        .map_err(err)?;
    let steps = 100;
    scale
        .draw_series((0..steps).map(|k| {
            let (a, b) = (
                range[0] + (range[1] - range[0]) * k as f64 / steps as f64,
                range[0] + (range[1] - range[0]) * (k + 1) as f64 / steps as f64,
            );
            Rectangle::new([(0.0, a), (1.0, b)], colour(0.5 * (a + b)).filled())
        }))
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png_ok(path: &Path) {
        let bytes = std::fs::read(path).expect("png written");
        assert!(bytes.len() > 8);
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    }

    #[test]
    fn writes_heatmap() {
        let path = std::env::temp_dir().join(format!("granflow_heat_{}.png", std::process::id()));
        let keep = std::env::var_os("GRANFLOW_KEEP_PNG").is_some();
        let values: Vec<f64> = (0..30 * 90).map(|k| (k % 30) as f64 / 30.0).collect();
        heatmap(
            &path,
            "field",
            ("y (m)", "z (m)", "solid fraction"),
            [30, 90],
            [0.0, 0.15, 0.0, 0.45],
            &values,
            [0.0, 0.6],
        )
        .unwrap();
        png_ok(&path);
        if keep {
            std::fs::copy(&path, std::env::temp_dir().join("granflow_heat.png")).ok();
        }
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn writes_png() {
        let dir = std::env::temp_dir();
        let path = dir.join(format!("granflow_report_{}.png", std::process::id()));
        let xs: Vec<f64> = (0..50).map(|i| i as f64 * 0.1).collect();
        let series = [
            Series {
                label: "sin".into(),
                points: xs.iter().map(|&x| (x, x.sin())).collect(),
                style: Style::Line,
            },
            Series {
                label: "cos (dashed)".into(),
                points: xs.iter().map(|&x| (x, x.cos())).collect(),
                style: Style::DashedLine,
            },
            Series {
                label: "samples".into(),
                points: xs.iter().step_by(5).map(|&x| (x, 0.5 * x.sin())).collect(),
                style: Style::Markers,
            },
        ];
        plot(
            &path,
            "Test plot",
            "time t [s]",
            "value [-]",
            &series,
            false,
        )
        .unwrap();
        png_ok(&path);
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn log_and_degenerate_ranges() {
        let dir = std::env::temp_dir();
        let path = dir.join(format!("granflow_report_log_{}.png", std::process::id()));
        let series = [Series {
            label: "decay".into(),
            points: (0..20)
                .map(|i| (i as f64, 10f64.powi(-i)))
                .chain([(3.0, 0.0)])
                .collect(),
            style: Style::Markers,
        }];
        plot(&path, "log", "step", "error", &series, true).unwrap();
        png_ok(&path);
        // Single point, zero range, and no data at all.
        let single = [Series {
            label: "one".into(),
            points: vec![(2.0, 3.0)],
            style: Style::Markers,
        }];
        plot(&path, "single", "x", "y", &single, false).unwrap();
        png_ok(&path);
        plot(&path, "single log", "x", "y", &single, true).unwrap();
        png_ok(&path);
        plot(&path, "empty", "x", "y", &[], false).unwrap();
        png_ok(&path);
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn the_legend_goes_to_the_emptiest_corner() {
        let series = |points: Vec<(f64, f64)>| {
            vec![Series {
                label: "computed".into(),
                points,
                style: Style::Markers,
            }]
        };
        let corner = |points: Vec<(f64, f64)>| {
            let s = series(points);
            let x = linear_range(s[0].points.iter().map(|p| p.0));
            let y = linear_range(s[0].points.iter().map(|p| p.1));
            legend_corner(&s, &x, &y, false)
        };
        // rising data (a drag law against solid fraction): the upper right is taken
        let rising: Vec<(f64, f64)> = (0..20).map(|i| (i as f64, (i * i) as f64)).collect();
        assert!(matches!(corner(rising), SeriesLabelPosition::UpperLeft));
        // falling data: the upper right is free, and wins the tie
        let falling: Vec<(f64, f64)> = (0..20).map(|i| (i as f64, -(i as f64))).collect();
        assert!(matches!(corner(falling), SeriesLabelPosition::UpperRight));
    }

    #[test]
    fn ranges() {
        let r = linear_range([1.0, 3.0].into_iter());
        assert!((r.start - 0.9).abs() < 1e-12 && (r.end - 3.1).abs() < 1e-12);
        let r = linear_range([0.0].into_iter());
        assert_eq!(r, -1.0..1.0);
        let r = linear_range([5.0, 5.0].into_iter());
        assert!(r.start < 5.0 && r.end > 5.0);
        let r = log_range([1e-3, 1e1].into_iter());
        assert!(r.start < 1e-3 && r.end > 1e1);
        assert_eq!(tick_label(&0.5), "0.5");
        assert_eq!(tick_label(&1e-5), "1e-5");
        assert_eq!(tick_label(&2.5e7), "2.5e7");
        assert_eq!(tick_label(&100.0), "100");
        assert_eq!(tick_label(&0.00125), "0.00125");
        assert_eq!(tick_label(&-0.75), "-0.75");
    }
}
