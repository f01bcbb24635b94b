//! SVG plots of a simulation run (plotters, SVG backend).
//!
//! Each plot is a set of named series over one x axis; the trajectory plot
//! is drawn with equal metres per pixel on both axes so shapes are true.

use std::path::Path;

use plotters::prelude::*;

use super::CliError;

/// One named curve of a plot.
pub struct Series {
    /// Legend label.
    pub label: String,
    /// (x, y) points in plot units.
    pub points: Vec<(f64, f64)>,
    /// Draw dashed (references) instead of solid.
    pub dashed: bool,
    /// Palette index.
    pub color: usize,
}

impl Series {
    /// A solid series.
    pub fn solid(label: impl Into<String>, points: Vec<(f64, f64)>, color: usize) -> Self {
        Self {
            label: label.into(),
            points,
            dashed: false,
            color,
        }
    }

    /// A dashed series.
    pub fn dashed(label: impl Into<String>, points: Vec<(f64, f64)>, color: usize) -> Self {
        Self {
            label: label.into(),
            points,
            dashed: true,
            color,
        }
    }
}

/// Axis labels and title of a plot.
pub struct Layout<'a> {
    /// Plot title.
    pub title: &'a str,
    /// X axis label with unit.
    pub x_label: &'a str,
    /// Y axis label with unit.
    pub y_label: &'a str,
    /// Keep one unit per pixel on both axes (maps).
    pub equal_axes: bool,
}

/// Closed polygons drawn as grey outlines (shore, obstacles), same units as the series.
pub type Outline = Vec<(f64, f64)>;

fn color(i: usize) -> RGBColor {
    const P: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    P[i % P.len()]
}

fn bounds(series: &[Series], outlines: &[Outline]) -> (f64, f64, f64, f64) {
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .chain(outlines.iter().flatten());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in pts.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let pad = |a: f64, b: f64| {
        let p = ((b - a) * 0.05).max(1e-9);
        (a - p, b + p)
    };
    let (x0, x1) = pad(x0, x1);
    let (y0, y1) = pad(y0, y1);
    (x0, x1, y0, y1)
}

/// Writes one SVG plot of `series` (and grey `outlines`) to `path`.
pub fn write_svg(
    path: &Path,
    layout: &Layout,
    series: &[Series],
    outlines: &[Outline],
) -> Result<(), CliError> {
    let (w, h) = (900u32, 600u32);
    let (mut x0, mut x1, mut y0, mut y1) = bounds(series, outlines);
    if layout.equal_axes {
        // Plot area is roughly (w - 90) x (h - 90) pixels: widen the short side.
        let (pw, ph) = (f64::from(w - 90), f64::from(h - 90));
        let scale = ((x1 - x0) / pw).max((y1 - y0) / ph);
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        x0 = cx - scale * pw / 2.0;
        x1 = cx + scale * pw / 2.0;
        y0 = cy - scale * ph / 2.0;
        y1 = cy + scale * ph / 2.0;
    }
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = SVGBackend::new(path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(layout.title, ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(layout.x_label)
            .y_desc(layout.y_label)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        for outline in outlines {
            let mut pts = outline.clone();
            if let Some(&first) = pts.first() {
                pts.push(first);
            }
            chart.draw_series(LineSeries::new(
                pts,
                RGBColor(120, 120, 120).stroke_width(2),
            ))?;
        }
        for s in series {
            let c = color(s.color);
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect();
            let anno = if s.dashed {
                chart.draw_series(DashedLineSeries::new(pts, 6, 4, c.stroke_width(2)))?
            } else {
                chart.draw_series(LineSeries::new(pts, c.stroke_width(2)))?
            };
            anno.label(s.label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
            });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| CliError::Io(format!("cannot draw {}: {e}", path.display())))
}
