//! `tagloop bench latency`: the threaded pipeline (render -> detect -> EKF -> controller)
//! with per-stage and end-to-end latency percentiles, a histogram PNG and a per-frame CSV;
//! `--sweep` prints a markdown table over detector x resolution x ROI.

use anyhow::{bail, Context};
use std::path::PathBuf;
use std::process::ExitCode;
use tagloop::dataset::Problem;
use tagloop::detect::DetectorKind;
use tagloop::pipeline::replay::{
    build_camera_stages, build_sequence_stages, classify_source, ReplayConfig, SourceKind,
};
use tagloop::pipeline::stages::{
    build_render_stages, CameraFrame, Command, ControlStage, DetectStage, EstimateStage, ImuTap,
    StagesConfig,
};
use tagloop::pipeline::{
    plot_latency_histograms, write_frames_csv, LatencyReport, Mode, NullSink, Pipeline,
    PipelineConfig, RunSummary, Source,
};

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeArg {
    /// Frames released at --rate in wall-clock time (a camera).
    Paced,
    /// Frames as fast as the pipeline takes them (throughput).
    FlatOut,
    /// One frame in flight, simulated clock (deterministic commands).
    Lockstep,
}

#[derive(clap::Args, Debug, Clone)]
pub struct LatencyArgs {
    /// Detector: apriltag or opencv (`truth` reads no pixels and is refused).
    #[arg(long, value_enum, default_value_t = DetectorKind::Apriltag)]
    pub detector: DetectorKind,
    /// Camera resolution WxH (`--source render` only: recorded frames keep their size).
    #[arg(long, default_value = "640x480", value_parser = super::parse_resolution)]
    pub resolution: (u32, u32),
    /// Camera rate, Hz, in [0.1, 1000] (paced release rate; lockstep period; the release
    /// rate of a camera source: default 30 for image directories, a video file's own frame
    /// times).
    #[arg(long, value_name = "HZ")]
    pub rate: Option<f64>,
    /// Frames to run.
    #[arg(long, default_value_t = 300)]
    pub frames: u64,
    /// ROI tracking: the estimator's prediction chooses the detector's search region.
    #[arg(long)]
    pub roi: bool,
    /// paced | flat-out | lockstep. A camera source paces itself (its device, its file's
    /// frame times, --rate): paced and flat-out then both release each frame as it arrives.
    #[arg(long, value_enum, default_value = "paced")]
    pub mode: ModeArg,
    /// `render` (the software camera on the scenario's trajectory), a ROS 2 bag (rosbag2
    /// folder, MCAP or sqlite3 file, imported first), a recorded EuRoC sequence directory
    /// (one holding `mav0/cam0/data.csv`: its camera, tag, IMU and timestamps), or a camera
    /// as `tagloop live --camera` takes it: a directory of images (.png, .jpg, .pgm; in
    /// timestamp order when every name is a number, else by name; released at --rate), a
    /// video file (at its frame times, or --rate), `/dev/videoN` (V4L2) or `gst:PIPELINE`.
    /// A bag or sequence is decoded into memory before the run (up to --frames); a camera
    /// decodes as it delivers. The run ends at the last frame. A camera has no IMU (see
    /// --no-synthetic-imu) and takes --calib, else the scenario's camera at its frame size.
    #[arg(long, default_value = "render")]
    pub source: String,
    /// Camera sources: the calibration (the formats `tagloop live --calib` reads); its size
    /// must match the frames.
    #[arg(long, value_name = "FILE")]
    pub calib: Option<PathBuf>,
    /// Scenario for models and trajectory: hover or circle (or a scenario file).
    #[arg(long, default_value = "hover")]
    pub scenario: String,
    /// Camera sources: give the frames no IMU at all. By default each frame gets
    /// one synthetic level-at-rest sample (gyro 0, accel (0, 0, -g)), without which the EKF
    /// has no time base, rejects every detection and never predicts an ROI.
    #[arg(long)]
    pub no_synthetic_imu: bool,
    /// Exact sensors: no image noise, and IMU samples without bias or noise.
    #[arg(long)]
    pub no_noise: bool,
    /// Run this many times and report the field-by-field median (each run's report is
    /// printed too, and with --json carries `"run": k`; the median line has
    /// `"run": "median"`). The plot and CSV are of the last run.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub repeat: u32,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Directory for latency_hist.png and latency_frames.csv (default out/latency,
    /// overwritten on each run); a given directory must be new or empty unless --force.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into a non-empty --out directory, overwriting its files.
    #[arg(long)]
    pub force: bool,
    /// Paced mode: block on the queues instead of waking the stages ahead of each frame.
    #[arg(long)]
    pub no_wake_ahead: bool,
    /// Paced mode: leave the threads unpinned (by default they are pinned to CPUs so that
    /// spinning stages never share one).
    #[arg(long)]
    pub no_pin: bool,
    /// Leading frames left out of the percentiles and the throughput (start-up: full-frame
    /// search before the tracker locks on, cold caches); still counted in frames/dropped.
    #[arg(long, default_value_t = 30)]
    pub warmup: u64,
    /// Sweep detector x resolution (320x240, 640x480, 1280x960) x ROI off/on at --rate and
    /// print a markdown table (no files written).
    #[arg(long)]
    pub sweep: bool,
    /// Per-frame stage latencies as `/latency` (last run).
    #[command(flatten)]
    pub mcap: super::mcap::McapArgs,
}

impl LatencyArgs {
    /// `--rate`, default 30 Hz.
    pub fn rate_hz(&self) -> f64 {
        self.rate.unwrap_or(DEFAULT_RATE_HZ)
    }
}

/// `--rate`'s default, Hz.
pub const DEFAULT_RATE_HZ: f64 = 30.0;

/// What the source was and what it left out, for the human output (the JSON report keeps
/// its keys; these go to stderr there).
#[derive(Debug, Clone, Default)]
pub struct SourceInfo {
    /// `render`, `sequence DIR` or `images DIR`.
    pub label: String,
    /// Frame size actually run, px.
    pub resolution: (u32, u32),
    /// Frames the recording holds (preloaded, up to --frames); `None` for `render`.
    pub available: Option<u64>,
    /// Recorded frames skipped (missing, truncated, undecodable, wrong size), named.
    pub skipped: Vec<Problem>,
    /// Other notes (e.g. where the tag geometry came from).
    pub notes: Vec<String>,
    /// A live camera (it paces itself and ends where it ends).
    pub camera: bool,
}

/// One pipeline run with the real stages, on the `--source` the arguments name.
pub fn run_once(
    a: &LatencyArgs,
    detector: DetectorKind,
    resolution: (u32, u32),
    roi: bool,
) -> anyhow::Result<(RunSummary, SourceInfo)> {
    if !detector.reads_pixels() {
        bail!(
            "--detector {detector}: the pipeline's detect stage reads pixels (apriltag or \
             opencv); `truth` needs the renderer's truth, which only `sim` runs with"
        );
    }
    let (lo, hi) = tagloop::limits::RATE_RANGE_HZ;
    if let Some(r) = a.rate {
        tagloop::limits::flag_in_range("--rate", r, lo, hi)?;
    }
    tagloop::limits::count_in_range("--frames", a.frames, 1, tagloop::limits::MAX_BENCH_FRAMES)?;
    if a.warmup >= a.frames {
        bail!(
            "--warmup {} must be less than --frames {}",
            a.warmup,
            a.frames
        );
    }
    let kind = classify_source(&a.source).with_context(|| format!("--source {}", a.source))?;
    let replay_cfg = ReplayConfig {
        scenario: a.scenario.clone(),
        detector,
        roi,
        rate_hz: a.rate_hz(),
        max_frames: Some(usize::try_from(a.frames).unwrap_or(usize::MAX)),
        synthetic_imu: !a.no_synthetic_imu,
    };
    match kind {
        SourceKind::Render => {
            let cfg = StagesConfig {
                scenario: a.scenario.clone(),
                detector,
                resolution: Some(resolution),
                rate_hz: a.rate_hz(),
                roi,
                noise: !a.no_noise,
            };
            let s = build_render_stages(&cfg).context("building the pipeline stages")?;
            let summary = run_stages(a, s.source, s.detect, s.estimate, s.control, false)?;
            let info = SourceInfo {
                label: "render".into(),
                resolution,
                ..Default::default()
            };
            Ok((summary, info))
        }
        SourceKind::Bag(_) | SourceKind::Sequence(_) => {
            // A bag replays as the sequence it imports to (kept until the run ends).
            let (_imported, dir, label, context) = match &kind {
                SourceKind::Bag(bag) => {
                    let (tmp, dir) = import_bag_source(bag)?;
                    let label = format!("bag {}", bag.display());
                    let context = format!("--source {}: opening the imported bag", bag.display());
                    (Some(tmp), dir, label, context)
                }
                SourceKind::Sequence(dir) => {
                    let label = format!("sequence {}", dir.display());
                    let context = format!("--source {}: opening the sequence", dir.display());
                    (None, dir.clone(), label, context)
                }
                _ => unreachable!("the outer arm matches only bags and sequences"),
            };
            let s = build_sequence_stages(&dir, &replay_cfg).with_context(|| context)?;
            let info = SourceInfo {
                label,
                resolution: (s.camera.k.width, s.camera.k.height),
                available: Some(s.source.len() as u64),
                skipped: s.source.skipped().to_vec(),
                notes: s.notes.clone(),
                camera: false,
            };
            check_warmup(a, &info)?;
            let summary = run_stages(a, s.source, s.detect, s.estimate, s.control, false)?;
            Ok((summary, info))
        }
        SourceKind::ImageDir(_) | SourceKind::Camera(_) => {
            let s = build_camera_stages(&a.source, a.rate, a.calib.as_deref(), &replay_cfg)
                .with_context(|| format!("--source {}: opening the camera", a.source))?;
            let info = SourceInfo {
                label: format!("camera {}", a.source),
                resolution: s.source.resolution(),
                available: None,
                skipped: Vec::new(),
                notes: s.notes.clone(),
                camera: true,
            };
            let summary = run_stages(a, s.source, s.detect, s.estimate, s.control, true)?;
            Ok((summary, info))
        }
    }
}

/// A recording shorter than the warm-up would leave nothing to measure.
fn check_warmup(a: &LatencyArgs, info: &SourceInfo) -> anyhow::Result<()> {
    if let Some(n) = info.available {
        if n <= a.warmup {
            bail!(
                "--source {}: {} usable frames, not more than --warmup {}; lower --warmup",
                a.source,
                n,
                a.warmup
            );
        }
    }
    Ok(())
}

/// A bag `--source` imported (default topics, tagloop's metadata for the tag) into a
/// temporary sequence; the directory lives as long as the returned guard.
#[cfg(feature = "mcap")]
fn import_bag_source(bag: &std::path::Path) -> anyhow::Result<(tempfile::TempDir, PathBuf)> {
    let tmp = tempfile::Builder::new()
        .prefix("tagloop-bag-")
        .tempdir()
        .context("creating a temporary directory for the bag")?;
    let seq = tmp.path().join("seq");
    tagloop::rosbag::import::import(bag, &seq, &Default::default()).with_context(|| {
        format!(
            "--source {}: importing the bag (a bag without tagloop's metadata needs \
             `tagloop import BAG --out SEQ --tag-id .. --tag-size .. --plate-height ..` \
             first, then --source SEQ)",
            bag.display()
        )
    })?;
    Ok((tmp, seq))
}

#[cfg(not(feature = "mcap"))]
fn import_bag_source(bag: &std::path::Path) -> anyhow::Result<((), PathBuf)> {
    bail!(
        "--source {}: reading ROS 2 bags needs tagloop built with the `mcap` feature",
        bag.display()
    )
}

/// Runs the pipeline on any camera-frame source with the mode options of `a`;
/// `self_paced`: the source paces itself (a camera), so a paced run releases each frame as
/// it arrives.
fn run_stages<S: Source<Out = CameraFrame, Feedback = Command>>(
    a: &LatencyArgs,
    source: S,
    detect: DetectStage,
    estimate: EstimateStage,
    control: ControlStage,
    self_paced: bool,
) -> anyhow::Result<RunSummary> {
    let mode = match a.mode {
        ModeArg::Paced if self_paced => Mode::FlatOut,
        ModeArg::Paced => Mode::Paced {
            rate_hz: a.rate_hz(),
        },
        ModeArg::FlatOut => Mode::FlatOut,
        ModeArg::Lockstep => Mode::Lockstep {
            period_ns: (1e9 / a.rate_hz()).round().max(1.0) as u64,
        },
    };
    let mut config = PipelineConfig::new(mode).with_max_frames(a.frames);
    if a.no_wake_ahead {
        config.wake_ahead = None;
    }
    config.pin_threads = !a.no_pin;
    config.warmup_frames = a.warmup;
    let mut estimate = estimate;
    let source = ImuTap::new(source, &mut estimate);
    let out = Pipeline::new(
        source,
        detect,
        estimate,
        control,
        NullSink::default(),
        config,
    )
    .run()?;
    Ok(out.summary)
}

/// `e2e p50 - detect p50`, us: what the pipeline adds on top of the detector (queues,
/// wake-ups, the estimator and the controller).
pub fn overhead_vs_detect_us(r: &LatencyReport) -> f64 {
    r.e2e_us.p50 - r.stages.detect_us.p50
}

fn print_human(a: &LatencyArgs, r: &LatencyReport, info: &SourceInfo, what: &str) {
    println!(
        "bench latency{what}: {}, {} {}x{} at {} Hz, {:?}, ROI {}, {} frames ({} warm-up frames \
         not in the percentiles)",
        info.label,
        a.detector,
        info.resolution.0,
        info.resolution.1,
        a.rate_hz(),
        a.mode,
        if a.roi { "on" } else { "off" },
        r.frames,
        r.warmup_frames
    );
    println!(
        "{:<10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "us", "min", "p50", "p90", "p99", "p99.9", "max"
    );
    let rows = [
        ("e2e", r.e2e_us),
        ("detect", r.stages.detect_us),
        ("estimate", r.stages.estimate_us),
        ("control", r.stages.control_us),
        ("queue", r.stages.queue_us),
    ];
    for (name, p) in rows {
        println!(
            "{name:<10} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            p.min, p.p50, p.p90, p.p99, p.p999, p.max
        );
    }
    println!(
        "frames {}  dropped {}  throughput {:.1} fps  roi hit rate {}",
        r.frames,
        r.dropped,
        r.throughput_fps,
        r.roi_hit_rate
            .map(|h| format!("{:.1} %", 100.0 * h))
            .unwrap_or_else(|| "-".into())
    );
    println!(
        "overhead: e2e p50 - detect p50 = {:.1} us; e2e p50 - all stages p50 = {:.1} us; \
         e2e p99/p50 = {:.2}",
        overhead_vs_detect_us(r),
        r.overhead_p50_us(),
        if r.e2e_us.p50 > 0.0 {
            r.e2e_us.p99 / r.e2e_us.p50
        } else {
            f64::NAN
        }
    );
}

fn sweep(a: &LatencyArgs) -> anyhow::Result<ExitCode> {
    if a.source != "render" {
        bail!(
            "--sweep varies the rendered resolution and needs --source render (got --source {})",
            a.source
        );
    }
    let detectors: Vec<DetectorKind> = [DetectorKind::Apriltag, DetectorKind::Opencv]
        .into_iter()
        .filter(|d| tagloop::detect::is_available(d.name()))
        .collect();
    println!(
        "| detector | resolution | ROI | rate Hz | frames | dropped | detect p50 us | e2e p50 us \
         | e2e p99 us | overhead us | ROI hit rate |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for d in detectors {
        for res in [(320, 240), (640, 480), (1280, 960)] {
            for roi in [false, true] {
                let (s, _) = run_once(a, d, res, roi)?;
                let r = &s.report;
                println!(
                    "| {d} | {}x{} | {} | {} | {} | {} | {:.0} | {:.0} | {:.0} | {:.0} | {} |",
                    res.0,
                    res.1,
                    if roi { "on" } else { "off" },
                    a.rate_hz(),
                    r.frames,
                    r.dropped,
                    r.stages.detect_us.p50,
                    r.e2e_us.p50,
                    r.e2e_us.p99,
                    overhead_vs_detect_us(r),
                    r.roi_hit_rate
                        .map(|h| format!("{:.1} %", 100.0 * h))
                        .unwrap_or_else(|| "-".into())
                );
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// What a recorded source left out: skipped frames (named), setup notes, and an early end
/// (the recording had fewer frames than --frames; there is no looping).
fn source_notes(a: &LatencyArgs, s: &RunSummary, info: &SourceInfo) -> Vec<String> {
    let mut out = info.notes.clone();
    if !info.skipped.is_empty() {
        out.push(format!(
            "{} recorded frames skipped (not in the run):",
            info.skipped.len()
        ));
        out.extend(info.skipped.iter().map(|p| format!("  skipped: {p}")));
    }
    if info.camera && s.report.frames < a.frames {
        out.push(format!(
            "camera {}: ended after {} frames, before the --frames {} requested (the end of \
             the file or directory, or a device lost after its reconnects)",
            a.source, s.report.frames, a.frames
        ));
    }
    if let Some(n) = info.available {
        if s.report.frames < a.frames {
            out.push(format!(
                "the recording ended after {} of the --frames {} requested ({} usable frames; \
                 a recording is not looped)",
                s.report.frames, a.frames, n
            ));
        }
    }
    out
}

pub fn run(mut a: LatencyArgs) -> anyhow::Result<ExitCode> {
    if a.sweep {
        anyhow::ensure!(a.mcap.mcap.is_none(), "--mcap is not written by --sweep");
        return sweep(&a);
    }
    // Checked before the run, so a long run never ends in a refusal.
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/latency"));
    let _claim = tagloop::limits::claim_output_dir(&out, a.force || a.out.is_none(), "--out")?;
    tagloop::limits::count_in_range("--repeat", a.repeat as u64, 1, 1000)?;
    a.mcap.force = a.force;
    // Opened (and an existing file refused) before the runs.
    let mut mcap = a.mcap.open()?;
    let repeat = a.repeat.max(1);
    let mut reports = Vec::with_capacity(repeat as usize);
    let mut last = None;
    for k in 0..repeat {
        let (s, info) = run_once(&a, a.detector, a.resolution, a.roi)?;
        if !s.counters.is_conserved() {
            bail!(
                "run {k}: frame accounting is not conserved: {:?}",
                s.counters
            );
        }
        if repeat > 1 {
            let r = &s.report;
            if a.json {
                let mut v = serde_json::to_value(r)?;
                v["run"] = k.into();
                println!("{v}");
            } else {
                println!(
                    "run {}/{repeat}: e2e p50 {:.1} us, p99 {:.1} us; detect p50 {:.1} us; \
                     e2e p50 - detect p50 {:.1} us; dropped {}",
                    k + 1,
                    r.e2e_us.p50,
                    r.e2e_us.p99,
                    r.stages.detect_us.p50,
                    overhead_vs_detect_us(r),
                    r.dropped
                );
            }
        }
        reports.push(s.report);
        last = Some((s, info));
    }
    let Some((s, info)) = last else {
        bail!("--repeat must be at least 1");
    };
    let report = if repeat > 1 {
        LatencyReport::median_of(&reports).unwrap_or(s.report)
    } else {
        s.report
    };
    let csv = out.join("latency_frames.csv");
    write_frames_csv(&csv, &s.records)?;
    #[cfg(feature = "mcap")]
    let mcap_path = match mcap.take() {
        Some(mut run) => {
            let mut meta = tagloop::viz::config_entries(&report);
            meta.insert("command".into(), "bench latency".into());
            meta.insert("detector".into(), a.detector.to_string());
            meta.insert("source".into(), a.source.clone());
            run.metadata("tagloop", meta);
            tagloop::viz::write_latency(&mut run, &s.records);
            Some(run.finish()?)
        }
        None => None,
    };
    #[cfg(not(feature = "mcap"))]
    let mcap_path: Option<PathBuf> = mcap.take().map(|n| match n {});
    let png = out.join("latency_hist.png");
    plot_latency_histograms(&png, &s.histograms, (900, 1000))?;
    let notes = source_notes(&a, &s, &info);
    if a.json {
        if repeat > 1 {
            let mut v = serde_json::to_value(report)?;
            v["run"] = "median".into();
            println!("{v}");
        } else {
            println!("{}", serde_json::to_string(&report)?);
        }
        for n in &notes {
            eprintln!("{n}");
        }
    } else {
        let what = if repeat > 1 {
            format!(" (median of {repeat} runs)")
        } else {
            String::new()
        };
        print_human(&a, &report, &info, &what);
        for n in &notes {
            println!("{n}");
        }
        let of = if repeat > 1 { " (last run)" } else { "" };
        println!("wrote {} and {}{of}", png.display(), csv.display());
        if let Some(p) = &mcap_path {
            println!("wrote {}{of}", p.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
