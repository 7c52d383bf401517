//! `tagloop detect` and `tagloop bench detect`.

use anyhow::Context;
use clap::Args;
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use tagloop::detect::{
    self, synth, CornerRefinement, Detection, Detector, DetectorConfig, GrayView, Roi,
};
use tagloop::stats::Sorted;

/// Detector selection and overrides shared by both subcommands.
#[derive(Args, Debug, Clone)]
pub struct DetectorOpts {
    /// Backend: apriltag | opencv.
    #[arg(long, default_value = "apriltag")]
    pub detector: String,
    /// Detector settings file (default: the embedded models/detector.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override apriltag quad_decimate.
    #[arg(long)]
    pub decimate: Option<f32>,
    /// Override the worker threads (apriltag nthreads and opencv nthreads).
    #[arg(long)]
    pub threads: Option<u32>,
    /// Override apriltag refine_edges (true|false).
    #[arg(long)]
    pub refine_edges: Option<bool>,
    /// Override opencv corner refinement: none | subpix | apriltag | edges.
    #[arg(long)]
    pub refine: Option<CornerRefinement>,
}

impl DetectorOpts {
    fn config(&self) -> anyhow::Result<DetectorConfig> {
        let mut c = match &self.config {
            Some(p) => DetectorConfig::load(p)?,
            None => DetectorConfig::embedded()?,
        };
        if let Some(d) = self.decimate {
            c.apriltag.quad_decimate = d;
        }
        if let Some(t) = self.threads {
            c.apriltag.nthreads = t.max(1);
            c.opencv.nthreads = t;
        }
        if let Some(r) = self.refine_edges {
            c.apriltag.refine_edges = r;
        }
        if let Some(r) = self.refine {
            c.opencv.corner_refinement = r;
        }
        tagloop::params::Validate::validate(&c)
            .map_err(|e| anyhow::anyhow!("detector settings: `{}`: {}", e.field, e.reason))?;
        Ok(c)
    }

    fn build(&self) -> anyhow::Result<Box<dyn Detector>> {
        let c = self.config()?;
        Ok(detect::create(&self.detector, &c)?)
    }
}

#[derive(Args, Debug)]
pub struct DetectArgs {
    /// Image files (PNG, JPEG, GIF).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    #[command(flatten)]
    pub opts: DetectorOpts,
    /// One JSON object per image, one per line.
    #[arg(long)]
    pub json: bool,
}

fn detection_json(d: &Detection) -> serde_json::Value {
    json!({
        "id": d.id,
        "corners": d.corners,
        "center": d.center,
        "size_px": d.size_px,
        "heading_rad": d.heading_rad,
        "margin": d.margin,
        "border": d.border,
    })
}

pub fn run(a: DetectArgs) -> anyhow::Result<ExitCode> {
    let mut det = a.opts.build()?;
    let mut failed = 0usize;
    let mut dets = Vec::new();
    for path in &a.images {
        let shown = path.display().to_string();
        let img = match detect::load_gray(path) {
            Ok(i) => i,
            Err(e) => {
                failed += 1;
                eprintln!("tagloop detect: {e}");
                if a.json {
                    println!("{}", json!({ "image": shown, "error": e.to_string() }));
                }
                continue;
            }
        };
        let view = GrayView::from_gray(&img);
        let t0 = Instant::now();
        let r = det.detect_into(&view, None, &mut dets);
        let time_us = t0.elapsed().as_secs_f64() * 1e6;
        if let Err(e) = r {
            failed += 1;
            eprintln!("tagloop detect: {shown}: {e}");
            if a.json {
                println!("{}", json!({ "image": shown, "error": e.to_string() }));
            }
            continue;
        }
        if a.json {
            println!(
                "{}",
                json!({
                    "image": shown,
                    "width": img.width(),
                    "height": img.height(),
                    "detector": det.name(),
                    "time_us": time_us.round(),
                    "detections": dets.iter().map(detection_json).collect::<Vec<_>>(),
                })
            );
        } else {
            println!(
                "{shown}: {}x{}, {} tag(s), {} in {:.0} us",
                img.width(),
                img.height(),
                dets.len(),
                det.name(),
                time_us
            );
            for d in &dets {
                println!(
                    "  id {:>4}  centre ({:8.2}, {:8.2})  size {:7.2} px  heading {:7.2} deg  margin {:6.1}{}",
                    d.id,
                    d.center[0],
                    d.center[1],
                    d.size_px,
                    d.heading_rad.to_degrees(),
                    d.margin,
                    if d.border { "  BORDER" } else { "" }
                );
            }
        }
    }
    if failed > 0 {
        eprintln!(
            "tagloop detect: {failed} of {} file(s) failed",
            a.images.len()
        );
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct DetectBenchArgs {
    #[command(flatten)]
    pub opts: DetectorOpts,
    /// Frame size, WxH.
    #[arg(long, default_value = "640x480", value_parser = super::parse_resolution)]
    pub resolution: (u32, u32),
    /// Frames to time.
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    /// Track the tag with a region of interest around the last detection.
    #[arg(long)]
    pub roi: bool,
    /// Tag border edge in pixels, in [8, 0.2 x the smaller image side].
    #[arg(long, default_value_t = 60.0)]
    pub tag_px: f64,
    /// Distinct frames rendered (one lap of the tag's circle, cycled through), in [1, 10000].
    #[arg(long, default_value_t = 60)]
    pub distinct: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
}

/// A moving-tag sequence for timing: the tag circles the image centre (radius a quarter of the
/// smaller image side) in `n` steps and rocks its heading, so consecutive frames differ by a
/// few pixels (what ROI tracking sees at a camera's frame rate) and the loop closes smoothly.
pub fn bench_frames(
    (w, h): (u32, u32),
    tag_px: f64,
    n: usize,
    seed: u64,
) -> anyhow::Result<Vec<image::GrayImage>> {
    let radius = 0.25 * w.min(h) as f64;
    (0..n.max(1))
        .map(|i| {
            let t = i as f64 / n.max(1) as f64 * 2.0 * std::f64::consts::PI;
            let cx = w as f64 / 2.0 + radius * t.cos();
            let cy = h as f64 / 2.0 + radius * t.sin();
            let mut f = synth::SynthFrame::square(w, h, [cx, cy], tag_px, 0.5 * t.sin());
            f.plate_scale = 1.5;
            f.samples = 2;
            f.noise_sigma = 2.0;
            f.seed = seed + i as u64;
            synth::render(&f).with_context(|| {
                format!("rendering synthetic frame {i} ({w}x{h}, --tag-px {tag_px})")
            })
        })
        .collect()
}

pub fn run_bench(a: DetectBenchArgs) -> anyhow::Result<ExitCode> {
    use tagloop::limits::{count_in_range, flag_in_range, MAX_BENCH_FRAMES, MAX_DISTINCT_FRAMES};
    count_in_range("--frames", a.frames as u64, 1, MAX_BENCH_FRAMES)?;
    count_in_range("--distinct", a.distinct as u64, 1, MAX_DISTINCT_FRAMES)?;
    // The tag (with its 1.5x plate) circles at a quarter of the smaller side: it must fit.
    let max_tag_px = (0.2 * a.resolution.0.min(a.resolution.1) as f64).floor();
    flag_in_range("--tag-px", a.tag_px, 8.0, max_tag_px.max(8.0))?;
    let mut det = a.opts.build()?;
    let frames = bench_frames(a.resolution, a.tag_px, a.distinct, a.seed)?;
    let (w, h) = a.resolution;
    let mut dets = Vec::new();
    let mut times_us = Vec::with_capacity(a.frames);
    let mut detected = 0usize;
    // Tracking state: the last two detections' centres (constant-velocity prediction).
    let mut last: Option<(f64, [f64; 2])> = None;
    let mut prev: Option<[f64; 2]> = None;
    // One untimed warm-up frame (thread pool, first allocations).
    det.detect_into(&GrayView::from_gray(&frames[0]), None, &mut dets)?;
    for i in 0..a.frames {
        let img = &frames[i % frames.len()];
        let view = GrayView::from_gray(img);
        let roi = if a.roi {
            // Predicted centre: constant velocity from the last two detections. Half-width: the
            // rotated tag with its plate (0.75 sqrt 2 = 1.06 tag sizes) plus a prediction margin.
            last.and_then(|(size, c)| {
                let p = prev.map_or(c, |q| [2.0 * c[0] - q[0], 2.0 * c[1] - q[1]]);
                Roi::around(p, 1.06 * size + 8.0, w, h)
            })
        } else {
            None
        };
        let t0 = Instant::now();
        det.detect_into(&view, roi, &mut dets)?;
        times_us.push(t0.elapsed().as_secs_f64() * 1e6);
        let found = dets
            .iter()
            .find(|d| !d.border)
            .map(|d| (d.size_px, d.center));
        prev = found.and(last.map(|l| l.1));
        last = found;
        detected += usize::from(!dets.is_empty());
    }
    let total_s: f64 = times_us.iter().sum::<f64>() * 1e-6;
    // Nearest rank, as the sim's reports.
    let times_us = Sorted::finite(times_us);
    let (Some(p50), Some(p99)) = (times_us.percentile(0.5), times_us.percentile(0.99)) else {
        anyhow::bail!("no detector call was timed");
    };
    let fps = a.frames as f64 / total_s;
    let stats = det.stats();
    if a.json {
        println!(
            "{}",
            json!({
                "detector": det.name(),
                "resolution": format!("{w}x{h}"),
                "roi": a.roi,
                "frames": a.frames,
                "fps": fps,
                "us": { "p50": p50, "p99": p99 },
                "detected": detected,
                "roi_fallbacks": stats.roi_fallbacks,
            })
        );
    } else {
        println!(
            "{} {w}x{h}{}: {} frames, {fps:.1} fps, p50 {p50:.0} us, p99 {p99:.0} us, detected {detected}, ROI fallbacks {}",
            det.name(),
            if a.roi { " ROI" } else { "" },
            a.frames,
            stats.roi_fallbacks
        );
    }
    Ok(ExitCode::SUCCESS)
}
