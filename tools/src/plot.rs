//! PNG plots (plotters, with the DejaVu font embedded so no system font is needed).

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use plotters::prelude::*;

static FONT: Once = Once::new();

pub(crate) fn register_font() {
    FONT.call_once(|| {
        // The embedded font always parses; if it did not, text would simply be missing.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plot: {e:?}")
}

/// One named curve.
pub struct Series {
    /// Legend label.
    pub label: String,
    /// (x, y) points; non-finite and (on a log axis) non-positive values are skipped.
    pub points: Vec<(f64, f64)>,
}

/// Curves against one x axis, y linear or log10.
pub fn lines(
    out: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    log_y: bool,
) -> Result<()> {
    register_font();
    let keep = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite() && (!log_y || p.1 > 0.0);
    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().filter(keep).copied())
        .collect();
    if pts.is_empty() {
        return Err(anyhow!("plot {}: nothing to draw", out.display()));
    }
    let (x0, x1) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.0), b.max(p.0))
        });
    let (y0, y1) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
    let root = BitMapBackend::new(out, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let colors = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80);
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc(y_label)
                .y_label_formatter(&|v: &f64| format!("{v:.1e}"))
                .label_style(("sans-serif", 15))
                .draw()
                .map_err(err)?;
            for (i, s) in series.iter().enumerate() {
                let c = colors[i % colors.len()];
                let p: Vec<(f64, f64)> = s.points.iter().filter(keep).copied().collect();
                chart
                    .draw_series(LineSeries::new(p.clone(), c.stroke_width(2)))
                    .map_err(err)?
                    .label(s.label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
                if p.len() <= 100 {
                    chart
                        .draw_series(p.iter().map(|&q| Circle::new(q, 3, c.filled())))
                        .map_err(err)?;
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 15))
                .draw()
                .map_err(err)?;
        }};
    }
    let xr = x0..(if x1 > x0 { x1 } else { x0 + 1.0 });
    if log_y {
        draw!(
            builder
                .build_cartesian_2d(xr, (y0 * 0.8..y1 * 1.25).log_scale())
                .map_err(err)?
        );
    } else {
        let pad = 0.05 * (y1 - y0).max(1e-12);
        draw!(
            builder
                .build_cartesian_2d(xr, (y0 - pad)..(y1 + pad))
                .map_err(err)?
        );
    }
    root.present().map_err(err)?;
    Ok(())
}

/// A path in two of the domain's axes, coloured from start (blue) to end (red).
pub fn path2d(
    out: &Path,
    title: &str,
    axes: (&str, &str),
    bounds: [(f64, f64); 2],
    path: &[(f64, f64)],
) -> Result<()> {
    register_font();
    // Keep the domain's aspect ratio (within 1:3) so distances look like distances.
    let aspect = ((bounds[1].1 - bounds[1].0) / (bounds[0].1 - bounds[0].0)).clamp(1.0 / 3.0, 3.0);
    let (w, h) = if aspect <= 1.0 {
        (900, (900.0 * aspect) as u32 + 60)
    } else {
        ((900.0 / aspect) as u32 + 60, 900)
    };
    let root = BitMapBackend::new(out, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(bounds[0].0..bounds[0].1, bounds[1].0..bounds[1].1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(axes.0)
        .y_desc(axes.1)
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    let n = path.len().max(2) as f64;
    chart
        .draw_series(path.windows(2).enumerate().map(|(i, w)| {
            let f = i as f64 / n;
            let c = RGBColor((255.0 * f) as u8, 40, (255.0 * (1.0 - f)) as u8);
            PathElement::new(vec![w[0], w[1]], c.stroke_width(1))
        }))
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}
