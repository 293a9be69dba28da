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
    log_y: bool,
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
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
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
        draw(
            &root,
            (title, x_label, y_label),
            series,
            x_range,
            y.log_scale(),
            true,
        )
    } else {
        let y = linear_range(finite().map(|p| p.1));
        draw(&root, (title, x_label, y_label), series, x_range, y, false)
    }
    .with_context(|| format!("writing plot {}", path.display()))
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
