//! PNG line charts (plotters): stacked panels sharing one x axis.

use std::path::Path;

use anyhow::{Context, anyhow};
use plotters::prelude::*;

const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Registers the DejaVu font with plotters once (the Debian package fonts-dejavu-core,
/// installed by deploy/setup.sh).
fn ensure_font() -> anyhow::Result<()> {
    static ONCE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    ONCE.get_or_init(|| {
        let bytes = std::fs::read(FONT)
            .map_err(|e| format!("reading the plot font {FONT} ({e}); install fonts-dejavu-core (deploy/setup.sh does)"))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{FONT} is not a usable font"))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

/// One panel: a y label and named series of (x, y) points.
pub struct Panel<'a> {
    pub y_label: &'a str,
    pub series: Vec<(&'a str, Vec<(f64, f64)>)>,
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

/// Draws `panels` stacked vertically into a PNG at `path`.
pub fn panels(path: &Path, title: &str, x_label: &str, panels: &[Panel]) -> anyhow::Result<()> {
    ensure_font()?;
    let h = 260 * panels.len() as u32 + 40;
    let root = BitMapBackend::new(path, (900, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e:?}"))?;
    let root = root
        .titled(title, ("sans-serif", 15))
        .map_err(|e| anyhow!("{e:?}"))?;
    let areas = root.split_evenly((panels.len(), 1));
    for (panel, area) in panels.iter().zip(areas) {
        let pts = panel.series.iter().flat_map(|(_, v)| v.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in pts {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
        if x0 > x1 {
            continue;
        }
        let pad = ((y1 - y0) * 0.08).max(1e-3);
        let mut chart = ChartBuilder::on(&area)
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1.max(x0 + 1e-9), (y0 - pad)..(y1 + pad))
            .map_err(|e| anyhow!("{e:?}"))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(panel.y_label)
            .draw()
            .map_err(|e| anyhow!("{e:?}"))?;
        for (i, (name, pts)) in panel.series.iter().enumerate() {
            let c = COLOURS[i % COLOURS.len()];
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
                .map_err(|e| anyhow!("{e:?}"))?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| anyhow!("{e:?}"))?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// A pipeline stage's colour (the tags of `dualcam_runtime::latency::STAGES`), the same in
/// the latency plot and in `dualcam top`.
pub fn stage_colour(stage: &str) -> (u8, u8, u8) {
    match stage {
        "capture-publish" => (31, 119, 180),
        "publish-tracked" => (255, 127, 14),
        "tracked-estimated" => (44, 160, 44),
        "estimated-controlled" => (148, 103, 189),
        "controlled-transmitted" => (23, 190, 207),
        "end-to-end" => (214, 39, 40),
        _ => (127, 127, 127),
    }
}

/// The percentiles the latency plot's x axis is labelled with, and where they sit on it
/// (x = −log10(1 − q), so that each further nine takes the same width).
pub const PERCENTILE_TICKS: [(f64, &str); 5] = [
    (0.5, "50%"),
    (0.9, "90%"),
    (0.99, "99%"),
    (0.999, "99.9%"),
    (0.9999, "99.99%"),
];

/// The x position of percentile `q`.
pub fn percentile_x(q: f64) -> f64 {
    -(1.0 - q).max(1e-12).log10()
}

/// A percentile plot the way HdrHistogram users read it: latency (µs, log scale) against
/// the percentile, the x axis labelled 50% … 99.99%, each stage in its colour, the legend
/// in a column of its own beside the chart (never over a line).
pub fn percentile_plot(
    path: &Path,
    title: &str,
    series: &[(&str, Vec<(f64, f64)>)],
) -> anyhow::Result<()> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (980, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e:?}"))?;
    let root = root
        .titled(title, ("sans-serif", 16))
        .map_err(|e| anyhow!("{e:?}"))?;
    let (chart_area, legend_area) = root.split_horizontally(780);
    let x1 = percentile_x(PERCENTILE_TICKS[PERCENTILE_TICKS.len() - 1].0);
    let ys = series.iter().flat_map(|(_, v)| v.iter().map(|p| p.1));
    let (y0, y1) = ys
        .filter(|y| y.is_finite() && *y > 0.0)
        .fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
    if y0 > y1 {
        anyhow::bail!("nothing to plot in {}", path.display());
    }
    let mut chart = ChartBuilder::on(&chart_area)
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x1 * 1.02, ((y0 * 0.8)..(y1 * 1.25)).log_scale())
        .map_err(|e| anyhow!("{e:?}"))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .y_labels(8)
        .max_light_lines(0)
        .y_label_formatter(&|v| format!("{v:.0}"))
        .y_desc("latency, µs (log)")
        .x_desc("percentile")
        .draw()
        .map_err(|e| anyhow!("{e:?}"))?;
    // the percentile grid and its labels, where the percentiles are
    let (lo, hi) = (y0 * 0.8, y1 * 1.25);
    for (q, label) in PERCENTILE_TICKS {
        let x = percentile_x(q);
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x, lo), (x, hi)],
                BLACK.mix(0.15),
            )))
            .map_err(|e| anyhow!("{e:?}"))?;
        chart
            .draw_series(std::iter::once(Text::new(
                label,
                (x, lo),
                ("sans-serif", 13).into_font().color(&BLACK),
            )))
            .map_err(|e| anyhow!("{e:?}"))?;
    }
    for (name, pts) in series {
        let (r, g, b) = stage_colour(name);
        let c = RGBColor(r, g, b);
        chart
            .draw_series(LineSeries::new(
                pts.iter().copied().filter(|p| p.1 > 0.0),
                c.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e:?}"))?;
    }
    for (i, (name, _)) in series.iter().enumerate() {
        let (r, g, b) = stage_colour(name);
        let y = 40 + 24 * i as i32;
        legend_area
            .draw(&PathElement::new(
                vec![(8, y), (32, y)],
                RGBColor(r, g, b).stroke_width(3),
            ))
            .map_err(|e| anyhow!("{e:?}"))?;
        legend_area
            .draw(&Text::new(
                name.to_string(),
                (38, y - 7),
                ("sans-serif", 13).into_font().color(&BLACK),
            ))
            .map_err(|e| anyhow!("{e:?}"))?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
