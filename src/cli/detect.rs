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
    /// Override the worker threads (apriltag nthreads and opencv nthreads). `tagloop detect`
    /// given several files searches this many of them at once, one library thread each.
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
        self.build_with(&detect::apriltag::FamilyTables::new())
    }

    /// [`DetectorOpts::build`] with AprilTag's decoding table from `tables`.
    fn build_with(
        &self,
        tables: &detect::apriltag::FamilyTables,
    ) -> anyhow::Result<Box<dyn Detector>> {
        let c = self.config()?;
        Ok(detect::create_with_tables(&self.detector, &c, tables)?)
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

/// What `detect` found in one file: the image's size and detections with the library call's
/// time, or the reason it was skipped.
enum FileResult {
    Found {
        width: u32,
        height: u32,
        time_us: f64,
        dets: Vec<Detection>,
    },
    /// The error, and whether its message names the file already (the loader's does).
    Failed(String, bool),
}

/// Loads one file and searches it.
fn detect_file(det: &mut dyn Detector, path: &std::path::Path) -> FileResult {
    let img = match detect::load_gray(path) {
        Ok(i) => i,
        Err(e) => return FileResult::Failed(e.to_string(), true),
    };
    let view = GrayView::from_gray(&img);
    let mut dets = Vec::new();
    let t0 = Instant::now();
    let r = det.detect_into(&view, None, &mut dets);
    let time_us = t0.elapsed().as_secs_f64() * 1e6;
    match r {
        Ok(()) => FileResult::Found {
            width: img.width(),
            height: img.height(),
            time_us,
            dets,
        },
        Err(e) => FileResult::Failed(e.to_string(), false),
    }
}

/// Prints one file's result (text or a JSON line); returns whether it failed.
fn print_file(path: &std::path::Path, name: &str, r: &FileResult, json_out: bool) -> bool {
    let shown = path.display().to_string();
    match r {
        FileResult::Failed(e, named) => {
            if *named {
                eprintln!("tagloop detect: {e}");
            } else {
                eprintln!("tagloop detect: {shown}: {e}");
            }
            if json_out {
                println!("{}", json!({ "image": shown, "error": e }));
            }
            true
        }
        FileResult::Found {
            width,
            height,
            time_us,
            dets,
        } if json_out => {
            println!(
                "{}",
                json!({
                    "image": shown,
                    "width": width,
                    "height": height,
                    "detector": name,
                    "time_us": time_us.round(),
                    "detections": dets.iter().map(detection_json).collect::<Vec<_>>(),
                })
            );
            false
        }
        FileResult::Found {
            width,
            height,
            time_us,
            dets,
        } => {
            println!(
                "{shown}: {width}x{height}, {} tag(s), {name} in {time_us:.0} us",
                dets.len(),
            );
            for d in dets {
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
            false
        }
    }
}

/// How many files `detect` searches at once: with `--threads N` and several files, N files
/// (one library thread each), which keeps both decoding and the search busy on every core;
/// one file gets the library's own N threads.
fn file_workers(threads: Option<u32>, files: usize) -> usize {
    match threads {
        Some(n) if n > 1 && files > 1 => (n as usize).min(files),
        _ => 1,
    }
}

pub fn run(a: DetectArgs) -> anyhow::Result<ExitCode> {
    let workers = file_workers(a.opts.threads, a.images.len());
    let mut failed = 0usize;
    if workers == 1 {
        let mut det = a.opts.build()?;
        let name = det.name();
        for path in &a.images {
            let r = detect_file(det.as_mut(), path);
            failed += print_file(path, name, &r, a.json) as usize;
        }
    } else {
        let one_thread = DetectorOpts {
            threads: Some(1),
            ..a.opts.clone()
        };
        let tables = detect::apriltag::FamilyTables::new();
        let dets = (0..workers)
            .map(|_| one_thread.build_with(&tables))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let name = dets[0].name();
        let next = std::sync::atomic::AtomicUsize::new(0);
        let (tx, rx) = crossbeam_channel::unbounded::<(usize, FileResult)>();
        std::thread::scope(|scope| {
            for mut det in dets {
                let (tx, next, images) = (tx.clone(), &next, &a.images);
                scope.spawn(move || loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(path) = images.get(i) else { break };
                    if tx.send((i, detect_file(det.as_mut(), path))).is_err() {
                        break;
                    }
                });
            }
            drop(tx);
            // Printed in the order the files were given, whichever worker finishes first.
            let mut pending = std::collections::BTreeMap::new();
            let mut printed = 0usize;
            for (i, r) in rx {
                pending.insert(i, r);
                while let Some(r) = pending.remove(&printed) {
                    failed += print_file(&a.images[printed], name, &r, a.json) as usize;
                    printed += 1;
                }
            }
        });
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
