//! Per-frame CSV and the latency-histogram PNG.

use super::stage::{Role, NUM_STAGES};
use super::stats::{Fate, FrameRecord, LatencyHistograms, Percentiles};
use hdrhistogram::Histogram;
use plotters::prelude::*;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Errors writing CSV or PNG files; they name the file.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// Writing the per-frame CSV to `path` fails.
    #[error("writing CSV {path}: {source}")]
    Csv {
        /// The CSV file being written.
        path: PathBuf,
        /// The CSV writer's error.
        source: csv::Error,
    },
    /// Writing CSV to a stream (no file path) fails.
    #[error("writing CSV: {0}")]
    CsvStream(#[from] csv::Error),
    /// Drawing or saving the PNG plot at `path` fails.
    #[error("drawing plot {path}: {message}")]
    Plot {
        /// The PNG file being drawn.
        path: PathBuf,
        /// The plotting backend's error message.
        message: String,
    },
}

impl FrameRecord {
    /// How many of detect, estimate, control handled this frame (their stamps are valid).
    pub fn stages_reached(&self) -> usize {
        let idx = |r: Role| r.stage_index().unwrap_or(NUM_STAGES);
        match self.fate {
            Fate::Completed => NUM_STAGES,
            Fate::Dropped(Role::Sink) => NUM_STAGES,
            Fate::Dropped(r) => idx(r),
            Fate::Skipped(r) | Fate::Filtered(r) => idx(r) + 1,
        }
        .min(NUM_STAGES)
    }
}

#[derive(Serialize)]
struct CsvRow {
    seq: u64,
    fate: String,
    capture_ns: u64,
    detect_enter_ns: Option<u64>,
    detect_leave_ns: Option<u64>,
    estimate_enter_ns: Option<u64>,
    estimate_leave_ns: Option<u64>,
    control_enter_ns: Option<u64>,
    control_leave_ns: Option<u64>,
    sink_ns: Option<u64>,
    detect_us: Option<f64>,
    estimate_us: Option<f64>,
    control_us: Option<f64>,
    queue_us: Option<f64>,
    e2e_us: Option<f64>,
}

fn row(r: &FrameRecord) -> CsvRow {
    let n = r.stages_reached();
    let s = &r.meta.stages;
    let at = |i: usize| (i < n).then_some(s[i]);
    let us = |ns: u64| ns as f64 / 1e3;
    CsvRow {
        seq: r.meta.seq,
        fate: r.fate.label(),
        capture_ns: r.meta.capture_ns,
        detect_enter_ns: at(0).map(|x| x.enter_ns),
        detect_leave_ns: at(0).map(|x| x.leave_ns),
        estimate_enter_ns: at(1).map(|x| x.enter_ns),
        estimate_leave_ns: at(1).map(|x| x.leave_ns),
        control_enter_ns: at(2).map(|x| x.enter_ns),
        control_leave_ns: at(2).map(|x| x.leave_ns),
        sink_ns: r.sink_ns,
        detect_us: at(0).map(|x| us(x.busy_ns())),
        estimate_us: at(1).map(|x| us(x.busy_ns())),
        control_us: at(2).map(|x| us(x.busy_ns())),
        queue_us: r.queue_ns().map(us),
        e2e_us: r.e2e_ns().map(us),
    }
}

/// Write one CSV row per frame (all fates; stage columns empty where the frame never got).
pub fn write_frames_csv_to<W: Write>(w: W, records: &[FrameRecord]) -> Result<(), OutputError> {
    let mut wr = csv::Writer::from_writer(w);
    for r in records {
        wr.serialize(row(r))?;
    }
    wr.flush().map_err(csv::Error::from)?;
    Ok(())
}

/// [`write_frames_csv_to`] a file.
pub fn write_frames_csv(path: &Path, records: &[FrameRecord]) -> Result<(), OutputError> {
    let err = |source| OutputError::Csv {
        path: path.to_path_buf(),
        source,
    };
    let mut wr = csv::Writer::from_path(path).map_err(err)?;
    for r in records {
        wr.serialize(row(r)).map_err(err)?;
    }
    wr.flush().map_err(|e| err(csv::Error::from(e)))?;
    Ok(())
}

/// Name of the font [`plot_font`] registers: DejaVu Sans, embedded from the `dejavu` crate.
pub const PLOT_FONT: &str = "DejaVu Sans (embedded)";

/// Register the embedded plot font with plotters (once per process, via
/// [`crate::plot::ensure_font`]) and return its name. Always `Some`: the font ships with
/// tagloop, so labels never depend on the system's fonts.
pub fn plot_font() -> Option<&'static str> {
    crate::plot::ensure_font();
    Some(PLOT_FONT)
}

/// What [`plot_latency_histograms`] drew.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlotInfo {
    /// The font used for titles and tick labels; `None` = drawn without text.
    pub font: Option<&'static str>,
}

/// Number of histogram bins per panel.
const BINS: usize = 60;

/// Draw the e2e, detect, estimate, control and queue latency histograms (one panel each,
/// microseconds on x, frame counts on y) to a PNG, labelled in the embedded font
/// ([`plot_font`]).
pub fn plot_latency_histograms(
    path: &Path,
    hist: &LatencyHistograms,
    size_px: (u32, u32),
) -> Result<PlotInfo, OutputError> {
    let font = plot_font();
    draw(path, hist, size_px, font.is_some())?;
    Ok(PlotInfo { font })
}

/// As [`plot_latency_histograms`] but never draws text (no font needed).
pub fn plot_latency_histograms_unlabelled(
    path: &Path,
    hist: &LatencyHistograms,
    size_px: (u32, u32),
) -> Result<(), OutputError> {
    draw(path, hist, size_px, false)
}

/// Bin a histogram of nanoseconds into `BINS` bins over `[lo_us, hi_us]`; returns the bins
/// and the count of values above `hi_us` (not drawn, noted in the caption).
fn bins_us(h: &Histogram<u64>, lo_us: f64, hi_us: f64) -> (Vec<u64>, u64) {
    let mut bins = vec![0u64; BINS];
    let mut beyond = 0u64;
    let width = (hi_us - lo_us) / BINS as f64;
    for v in h.iter_recorded() {
        let us = h.median_equivalent(v.value_iterated_to()) as f64 / 1e3;
        if us > hi_us {
            beyond += v.count_at_value();
            continue;
        }
        let i = (((us - lo_us) / width).floor().max(0.0) as usize).min(BINS - 1);
        bins[i] += v.count_at_value();
    }
    (bins, beyond)
}

/// Microseconds with 3 significant digits for sub-10 us values, 1 decimal otherwise.
fn fmt_us(us: f64) -> String {
    if us < 10.0 {
        format!("{us:.3}")
    } else {
        format!("{us:.1}")
    }
}

fn draw(
    path: &Path,
    hist: &LatencyHistograms,
    size_px: (u32, u32),
    labels: bool,
) -> Result<(), OutputError> {
    let perr = |e: &dyn std::fmt::Display| OutputError::Plot {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let root = BitMapBackend::new(path, size_px).into_drawing_area();
    root.fill(&WHITE).map_err(|e| perr(&e))?;
    let named = hist.named();
    let panels = root.split_evenly((named.len(), 1));
    let colors = [RED, BLUE, GREEN, MAGENTA, BLACK];
    for ((area, (name, h)), color) in panels.iter().zip(named.iter()).zip(colors) {
        let p = Percentiles::from_ns_histogram(h);
        // x range: the body of the distribution, up to 1.5 x p99 (at least 3 x p50); the
        // tail beyond is counted in the caption and its extent is the max.
        let lo_us = 0.0;
        let hi_us = (p.p99 * 1.5)
            .max(p.p50 * 3.0)
            .min(p.max * 1.02)
            .max(p.min + 1e-3)
            .max(1e-3);
        let (bins, beyond) = bins_us(h, lo_us, hi_us);
        let ymax = bins.iter().copied().max().unwrap_or(0).max(1);
        let mut builder = ChartBuilder::on(area);
        builder.margin(6);
        if labels {
            builder
                .caption(
                    format!(
                        "{name}: p50 {} us, p99 {} us, max {} us ({} frames{})",
                        fmt_us(p.p50),
                        fmt_us(p.p99),
                        fmt_us(p.max),
                        h.len(),
                        if beyond > 0 {
                            format!(", {beyond} beyond {} us not shown", fmt_us(hi_us))
                        } else {
                            String::new()
                        }
                    ),
                    ("sans-serif", 14),
                )
                .x_label_area_size(34)
                .y_label_area_size(48);
        }
        let mut chart = builder
            .build_cartesian_2d(lo_us..hi_us, 0.0..(ymax as f64) * 1.1)
            .map_err(|e| perr(&e))?;
        let mut mesh = chart.configure_mesh();
        if labels {
            mesh.x_desc("latency, us")
                .y_desc("frames")
                .label_style(("sans-serif", 11))
                .y_label_formatter(&|v| format!("{v:.0}"));
        } else {
            mesh.x_labels(0).y_labels(0);
        }
        mesh.draw().map_err(|e| perr(&e))?;
        let width = (hi_us - lo_us) / BINS as f64;
        chart
            .draw_series(
                bins.iter()
                    .enumerate()
                    .filter(|(_, &c)| c > 0)
                    .map(|(i, &c)| {
                        let x0 = lo_us + i as f64 * width;
                        Rectangle::new([(x0, 0.0), (x0 + width, c as f64)], color.mix(0.7).filled())
                    }),
            )
            .map_err(|e| perr(&e))?;
    }
    root.present().map_err(|e| perr(&e))?;
    Ok(())
}
