//! PNG figures (plotters, bitmap backend) and the animated camera GIF.
//!
//! Text uses DejaVu Sans embedded from the `dejavu` crate, so figures render the same on a
//! machine with no fonts installed.

use image::{GrayImage, Rgb, RgbImage};
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;
use thiserror::Error;

/// Errors drawing or writing a figure; they name the file.
#[derive(Debug, Error)]
pub enum PlotError {
    /// Drawing or saving a plot fails.
    #[error("{path}: {message}")]
    Draw {
        /// The PNG file.
        path: String,
        /// The plotting backend's error message.
        message: String,
    },
    /// Creating the GIF file fails.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Encoding the GIF fails.
    #[error("{path}: {source}")]
    Image {
        /// The file.
        path: String,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
}

static FONT: Once = Once::new();

/// Registers the embedded font once per process.
pub fn ensure_font() {
    FONT.call_once(|| {
        // The bytes are a valid TTF shipped by the crate; failure would only lose the labels.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// One line on a panel.
pub struct Series<'a> {
    /// Legend label.
    pub name: &'a str,
    /// `(x, y)` points in order (non-finite ones are skipped).
    pub points: Vec<(f64, f64)>,
    /// Line colour.
    pub color: RGBColor,
}

/// A shaded band (e.g. estimate +- 3 sigma): `(x, lo, hi)` triples.
pub struct Band {
    /// `(x, lo, hi)` triples in x order.
    pub points: Vec<(f64, f64, f64)>,
    /// Fill colour (drawn at 20 % opacity).
    pub color: RGBColor,
}

/// One stacked panel of a figure.
pub struct Panel<'a> {
    /// The panel's y-axis label.
    pub y_label: &'a str,
    /// Lines drawn on the panel.
    pub series: Vec<Series<'a>>,
    /// Shaded bands drawn beneath the lines.
    pub bands: Vec<Band>,
}

/// How [`styled_panels`] draws a panel beyond its series and bands.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PanelStyle {
    /// Fixed x-axis range `(lo, hi)`, so panels with points missing at either end still share
    /// the figure's x axis; else the data's own range.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y-axis range `(lo, hi)` (e.g. a fraction's 0..1), else the data's own range.
    pub y_range: Option<(f64, f64)>,
    /// Logarithmic y axis, for errors that span decades (non-positive values are not drawn).
    pub log_y: bool,
    /// Marks each finite point with a dot, so a point between missing neighbours still shows;
    /// the x axis is padded so a dot at either end is drawn whole.
    pub markers: bool,
}

/// Series colours, in order of use (from matplotlib's "tab10" palette).
pub const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
];

fn range_of(panel: &Panel) -> Option<(f64, f64, f64, f64)> {
    let mut r: Option<(f64, f64, f64, f64)> = None;
    let mut add = |x: f64, y: f64| {
        if !(x.is_finite() && y.is_finite()) {
            return;
        }
        r = Some(match r {
            None => (x, x, y, y),
            Some((a, b, c, d)) => (a.min(x), b.max(x), c.min(y), d.max(y)),
        });
    };
    for s in &panel.series {
        for &(x, y) in &s.points {
            add(x, y);
        }
    }
    for b in &panel.bands {
        for &(x, lo, hi) in &b.points {
            add(x, lo);
            add(x, hi);
        }
    }
    r.map(|(a, b, c, d)| {
        let pad = ((d - c) * 0.05).max(1e-6);
        (a, if b > a { b } else { a + 1.0 }, c - pad, d + pad)
    })
}

fn draw_err(path: &Path, e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Stacked time-series panels sharing the x axis.
pub fn panels(path: &Path, title: &str, x_label: &str, panels: &[Panel]) -> Result<(), PlotError> {
    styled_panels(path, title, x_label, panels, &[])
}

/// [`panels`] with a [`PanelStyle`] per panel, in the same order (panels past the end of
/// `styles` take the default).
pub fn styled_panels(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    styles: &[PanelStyle],
) -> Result<(), PlotError> {
    ensure_font();
    let h = 260 * panels.len().max(1) as u32 + 40;
    let root = BitMapBackend::new(path, (1000, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| draw_err(path, e))?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (i, (area, panel)) in areas.iter().zip(panels).enumerate() {
        let style = styles.get(i).copied().unwrap_or_default();
        let Some((mut x0, mut x1, mut y0, mut y1)) = range_of(panel) else {
            continue;
        };
        if let Some((lo, hi)) = style.x_range.filter(|(lo, hi)| lo < hi) {
            (x0, x1) = (lo, hi);
        }
        if style.markers {
            let pad = (x1 - x0) * 0.02;
            (x0, x1) = (x0 - pad, x1 + pad);
        }
        if style.log_y {
            let Some((lo, hi)) = positive_y_range_of(panel) else {
                continue;
            };
            (y0, y1) = (lo, hi);
        }
        if let Some((lo, hi)) = style
            .y_range
            .filter(|(lo, hi)| lo < hi && (!style.log_y || *lo > 0.0))
        {
            (y0, y1) = (lo, hi);
        }
        let builder = |area| {
            let mut b = ChartBuilder::on(area);
            b.margin(8).x_label_area_size(30).y_label_area_size(70);
            b
        };
        if style.log_y {
            let chart = builder(area)
                .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                .map_err(|e| draw_err(path, e))?;
            draw_panel(chart, panel, style, x_label, path)?;
        } else {
            let chart = builder(area)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|e| draw_err(path, e))?;
            draw_panel(chart, panel, style, x_label, path)?;
        }
    }
    root.present().map_err(|e| draw_err(path, e))?;
    Ok(())
}

/// The y range of a panel's positive finite values, widened to whole decades, so a
/// logarithmic axis has labelled powers of ten at both ends.
fn positive_y_range_of(panel: &Panel) -> Option<(f64, f64)> {
    let ys = panel
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .chain(
            panel
                .bands
                .iter()
                .flat_map(|b| b.points.iter().flat_map(|p| [p.1, p.2])),
        );
    let (lo, hi) = ys
        .filter(|y| y.is_finite() && *y > 0.0)
        .fold(None, |r: Option<(f64, f64)>, y| {
            Some(r.map_or((y, y), |(lo, hi)| (lo.min(y), hi.max(y))))
        })?;
    let lo_exp = (lo / 1.1).log10().floor();
    let hi_exp = (hi * 1.1).log10().ceil().max(lo_exp + 1.0);
    // A little beyond the decades, so their labels sit inside the axis.
    Some((10f64.powf(lo_exp) / 1.15, 10f64.powf(hi_exp) * 1.15))
}

/// The mesh, bands, dots, lines and legend of one panel, on a linear or logarithmic y axis.
fn draw_panel<'a, 'b: 'a, Y>(
    mut chart: Chart<'a, 'b, Y>,
    panel: &Panel,
    style: PanelStyle,
    x_label: &str,
    path: &Path,
) -> Result<(), PlotError>
where
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(x_label)
        .y_desc(panel.y_label)
        .label_style(("sans-serif", 13));
    if style.log_y {
        // Few enough labels that plotters puts them on the powers of ten only (more would
        // crowd labels between two of them).
        mesh.y_labels(4);
    }
    mesh.draw().map_err(|e| draw_err(path, e))?;
    for b in &panel.bands {
        let mut poly: Vec<(f64, f64)> = b.points.iter().map(|p| (p.0, p.2)).collect();
        poly.extend(b.points.iter().rev().map(|p| (p.0, p.1)));
        chart
            .draw_series(std::iter::once(Polygon::new(
                poly,
                b.color.mix(0.2).filled(),
            )))
            .map_err(|e| draw_err(path, e))?;
    }
    let drawable =
        |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite() && (!style.log_y || p.1 > 0.0);
    if style.markers {
        // The first series draws larger dots, so where another meets it its dot rings the
        // other's.
        for (i, s) in panel.series.iter().enumerate() {
            let size = if i == 0 { 6 } else { 4 };
            let color = s.color;
            chart
                .draw_series(
                    s.points
                        .iter()
                        .filter(|p| drawable(p))
                        .map(|&p| Circle::new(p, size, color.filled())),
                )
                .map_err(|e| draw_err(path, e))?;
        }
    }
    draw_series_with_legend(&mut chart, &panel.series, &drawable, path)
}

type Chart<'a, 'b, Y = RangedCoordf64> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, Y>>;

/// Draws each series as a line through the points `keep` accepts, and the legend box.
fn draw_series_with_legend<'a, 'b: 'a, Y>(
    chart: &mut Chart<'a, 'b, Y>,
    series: &[Series],
    keep: &dyn Fn(&(f64, f64)) -> bool,
    path: &Path,
) -> Result<(), PlotError>
where
    Y: Ranged<ValueType = f64>,
{
    for s in series {
        let color = s.color;
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied().filter(|p| keep(p)),
                color.stroke_width(2),
            ))
            .map_err(|e| draw_err(path, e))?
            .label(s.name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(|e| draw_err(path, e))
}

/// An x-y figure with equal axis scales (a top view of tracks).
pub fn xy(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), PlotError> {
    xy_points(path, title, x_label, y_label, series, &[])
}

/// [`xy`] with scattered points besides the lines (e.g. touchdown points on a plate).
pub(crate) fn xy_points(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    points: &[Series],
) -> Result<(), PlotError> {
    ensure_font();
    let mut r: Option<(f64, f64, f64, f64)> = None;
    for s in series.iter().chain(points) {
        for &(x, y) in &s.points {
            if x.is_finite() && y.is_finite() {
                r = Some(match r {
                    None => (x, x, y, y),
                    Some((a, b, c, d)) => (a.min(x), b.max(x), c.min(y), d.max(y)),
                });
            }
        }
    }
    let (x0, x1, y0, y1) = r.unwrap_or((-1.0, 1.0, -1.0, 1.0));
    let half = ((x1 - x0).max(y1 - y0) / 2.0 * 1.1).max(if points.is_empty() { 0.5 } else { 1e-3 });
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let root = BitMapBackend::new(path, (800, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((cx - half)..(cx + half), (cy - half)..(cy + half))
        .map_err(|e| draw_err(path, e))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| draw_err(path, e))?;
    for s in points {
        let color = s.color;
        chart
            .draw_series(
                s.points
                    .iter()
                    .filter(|p| p.0.is_finite() && p.1.is_finite())
                    .map(|&p| Circle::new(p, 3, color.filled())),
            )
            .map_err(|e| draw_err(path, e))?
            .label(s.name)
            .legend(move |(x, y)| Circle::new((x + 9, y), 3, color.filled()));
    }
    draw_series_with_legend(
        &mut chart,
        series,
        &|p| p.0.is_finite() && p.1.is_finite(),
        path,
    )?;
    root.present().map_err(|e| draw_err(path, e))?;
    Ok(())
}

/// Draws a line into an RGB image (Bresenham; pixels outside the image are skipped).
pub(crate) fn draw_line(img: &mut RgbImage, a: [f64; 2], b: [f64; 2], color: Rgb<u8>) {
    if !(a
        .iter()
        .chain(b.iter())
        .all(|v| v.is_finite() && v.abs() < 1e6))
    {
        return;
    }
    let (mut x0, mut y0) = (a[0].round() as i64, a[1].round() as i64);
    let (x1, y1) = (b[0].round() as i64, b[1].round() as i64);
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let mut err = dx + dy;
    let (w, h) = (img.width() as i64, img.height() as i64);
    loop {
        if (0..w).contains(&x0) && (0..h).contains(&y0) {
            img.put_pixel(x0 as u32, y0 as u32, color);
        }
        if x0 == x1 && y0 == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x0 += sx;
        }
        if e2 <= dx {
            err += dx;
            y0 += sy;
        }
    }
}

/// A grayscale frame as RGB, ready for overlays.
pub(crate) fn to_rgb(gray: &GrayImage) -> RgbImage {
    RgbImage::from_fn(gray.width(), gray.height(), |x, y| {
        let v = gray.get_pixel(x, y).0[0];
        Rgb([v, v, v])
    })
}

/// Writes an animated GIF, `delay_ms` per frame, looping forever.
pub fn write_gif(path: &Path, frames: &[RgbImage], delay_ms: u32) -> Result<(), PlotError> {
    use image::codecs::gif::{GifEncoder, Repeat};
    use image::{Delay, Frame};
    let file = std::fs::File::create(path).map_err(|source| PlotError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    let err = |source| PlotError::Image {
        path: path.display().to_string(),
        source,
    };
    enc.set_repeat(Repeat::Infinite).map_err(err)?;
    for f in frames {
        let rgba = image::DynamicImage::ImageRgb8(f.clone()).to_rgba8();
        enc.encode_frame(Frame::from_parts(
            rgba,
            0,
            0,
            Delay::from_numer_denom_ms(delay_ms, 1),
        ))
        .map_err(err)?;
    }
    Ok(())
}

/// One cell of [`heat_maps`]: its value on each map (NaN: no data, drawn grey) and a label
/// written in it on every map.
pub struct HeatCell {
    /// Value on the first and second map.
    pub values: [f64; 2],
    /// Text in the cell (failure marks).
    pub label: String,
}

/// Colour of `v` on a white-to-blue scale over `[lo, hi]` (`invert`: blue at `lo`).
fn heat_color(v: f64, lo: f64, hi: f64, invert: bool) -> RGBColor {
    if !v.is_finite() {
        return RGBColor(200, 200, 200);
    }
    let mut t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
    if invert {
        t = 1.0 - t;
    }
    let mix = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    RGBColor(mix(255.0, 8.0), mix(255.0, 81.0), mix(255.0, 156.0))
}

/// Two heat maps side by side over the grid `xs` x `ys` (cells in `(y, x)` row-major order),
/// each with its `(name, lo, hi)` colour range; the first map is blue at `hi` (a rate: more
/// is better), the second blue at `lo` (an error). Every cell shows its value and label.
pub fn heat_maps(
    path: &Path,
    title: &str,
    x: (&str, &[f64]),
    y: (&str, &[f64]),
    cells: &[HeatCell],
    maps: [(&str, f64, f64); 2],
) -> Result<(), PlotError> {
    ensure_font();
    let (nx, ny) = (x.1.len(), y.1.len());
    if nx == 0 || ny == 0 || cells.len() != nx * ny {
        return Err(draw_err(path, "heat map: empty grid or cells not nx x ny"));
    }
    let root = BitMapBackend::new(path, (1400, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
    let root = root
        .titled(title, ("sans-serif", 18))
        .map_err(|e| draw_err(path, e))?;
    let areas = root.split_evenly((1, 2));
    let fmt = |v: f64| {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    };
    for (m, area) in areas.iter().enumerate() {
        let (name, lo, hi) = maps[m];
        let mut chart = ChartBuilder::on(area)
            .caption(name, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5..nx as f64 - 0.5, -0.5..ny as f64 - 0.5)
            .map_err(|e| draw_err(path, e))?;
        let xl = |v: &f64| {
            let i = v.round();
            if (v - i).abs() < 1e-9 && i >= 0.0 && (i as usize) < nx {
                fmt(x.1[i as usize])
            } else {
                String::new()
            }
        };
        let yl = |v: &f64| {
            let i = v.round();
            if (v - i).abs() < 1e-9 && i >= 0.0 && (i as usize) < ny {
                fmt(y.1[i as usize])
            } else {
                String::new()
            }
        };
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(nx.min(20))
            .y_labels(ny.min(20))
            .x_label_formatter(&xl)
            .y_label_formatter(&yl)
            .x_desc(x.0)
            .y_desc(y.0)
            .draw()
            .map_err(|e| draw_err(path, e))?;
        for (k, c) in cells.iter().enumerate() {
            let (ix, iy) = ((k % nx) as f64, (k / nx) as f64);
            let v = c.values[m];
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(ix - 0.5, iy - 0.5), (ix + 0.5, iy + 0.5)],
                    heat_color(v, lo, hi, m == 1).filled(),
                )))
                .map_err(|e| draw_err(path, e))?;
            let text = if v.is_finite() {
                format!("{v:.2}")
            } else {
                "-".into()
            };
            let dark = heat_color(v, lo, hi, m == 1).0 < 110;
            let color = if dark { WHITE } else { BLACK };
            for (j, line) in [text, c.label.clone()].iter().enumerate() {
                chart
                    .draw_series(std::iter::once(Text::new(
                        line.clone(),
                        (ix - 0.35, iy + 0.2 - 0.3 * j as f64),
                        ("sans-serif", 14).into_font().color(&color),
                    )))
                    .map_err(|e| draw_err(path, e))?;
            }
        }
    }
    root.present().map_err(|e| draw_err(path, e))?;
    Ok(())
}
