//! `--mcap FILE.mcap`, shared by `sim`, `record`, `eval` and `bench latency`.

use std::path::PathBuf;

#[derive(clap::Args, Debug, Clone, Default)]
pub struct McapArgs {
    /// Also write the run as one MCAP file (camera, detections, poses, estimate, truth,
    /// commands on one timeline; opens in Foxglove and Rerun).
    #[arg(long, value_name = "FILE.mcap")]
    pub mcap: Option<PathBuf>,
    /// Overwrite an existing --mcap file: set from the command's own `--force`.
    #[arg(skip)]
    pub force: bool,
}

/// What `/camera/image` shows (`--mcap-frames`).
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum FramesArg {
    /// The detector's view: the pixels the sim rendered for the detector (the ROI window, or
    /// the whole frame when it rendered one), black elsewhere. Cheap.
    Detector,
    /// The frames rendered in full for the file (at 30 Hz, about 5x the sim's own CPU time).
    Full,
}

/// `sim`'s options for the frames of --mcap (`record` and `eval` write full frames anyway).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct McapFramesArgs {
    /// What --mcap's `/camera/image` shows: `detector` (default; the pixels the detector
    /// read, black elsewhere, so the overlay lines up) or `full` (the frames rendered in
    /// full for the file: at 30 Hz about 5x the sim's own CPU time).
    #[arg(long, value_enum, value_name = "MODE")]
    pub mcap_frames: Option<FramesArg>,
    /// With `--mcap-frames detector`: also one full frame on `/camera/image_full` every
    /// SECONDS of sim time, in [0, 3600]; 0 writes none (default 1).
    #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
    pub mcap_full_every: Option<f64>,
    /// Rate of the full-size frames on --mcap's `/camera/image`, Hz of sim time, in
    /// [0.001, 1000] (default 10; at or above the camera's rate: every frame). The overlay,
    /// poses, estimate and series keep every frame and sample.
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    pub mcap_image_rate: Option<f64>,
}

/// Longest `--mcap-full-every`, s.
pub const MAX_FULL_EVERY_S: f64 = 3600.0;

/// Range of `--mcap-image-rate`, Hz.
pub const IMAGE_RATE_RANGE_HZ: (f64, f64) = (0.001, 1000.0);

/// The checked `--mcap-image-rate` (`value`; the default without one); `have_mcap`: whether
/// the command writes an MCAP file (`flag` names it in the error).
pub fn image_rate_hz(
    value: Option<f64>,
    have_mcap: bool,
    flag: &str,
) -> anyhow::Result<Option<f64>> {
    match value {
        Some(_) if !have_mcap => anyhow::bail!(
            "--mcap-image-rate sets what {flag} writes: give {flag} FILE.mcap as well"
        ),
        Some(r) => {
            let (lo, hi) = IMAGE_RATE_RANGE_HZ;
            tagloop::limits::flag_in_range("--mcap-image-rate", r, lo, hi)?;
            Ok(Some(r))
        }
        None => Ok(default_image_rate_hz()),
    }
}

impl McapFramesArgs {
    /// The checked frame options; `have_mcap`: whether the command writes an MCAP file
    /// (the flags need one; `flag` names it in the error).
    pub fn resolve(&self, have_mcap: bool, flag: &str) -> anyhow::Result<FramesChoice> {
        let given = if self.mcap_frames.is_some() {
            Some("--mcap-frames")
        } else if self.mcap_full_every.is_some() {
            Some("--mcap-full-every")
        } else if self.mcap_image_rate.is_some() {
            Some("--mcap-image-rate")
        } else {
            None
        };
        if let (Some(g), false) = (given, have_mcap) {
            anyhow::bail!("{g} sets what {flag} writes: give {flag} FILE.mcap as well");
        }
        let mode = self.mcap_frames.unwrap_or(FramesArg::Detector);
        let every = match (mode, self.mcap_full_every) {
            (FramesArg::Full, Some(_)) => anyhow::bail!(
                "--mcap-full-every is for --mcap-frames detector (`full` writes every frame in full)"
            ),
            (_, Some(s)) => {
                tagloop::limits::flag_in_range("--mcap-full-every", s, 0.0, MAX_FULL_EVERY_S)?;
                (s > 0.0).then_some(s)
            }
            (FramesArg::Full, None) => None,
            (FramesArg::Detector, None) => default_full_every_s(),
        };
        Ok(FramesChoice {
            mode,
            full_every_s: every,
            image_rate_hz: image_rate_hz(self.mcap_image_rate, have_mcap, flag)?,
        })
    }
}

/// Default `--mcap-full-every`, s (the library's, measured against the budget).
#[cfg(feature = "mcap")]
fn default_full_every_s() -> Option<f64> {
    tagloop::viz::sim::DEFAULT_FULL_EVERY_S
}
#[cfg(not(feature = "mcap"))]
fn default_full_every_s() -> Option<f64> {
    None
}

/// Default `--mcap-image-rate`, Hz (the library's, measured against the budget).
#[cfg(feature = "mcap")]
fn default_image_rate_hz() -> Option<f64> {
    tagloop::viz::sim::DEFAULT_IMAGE_RATE_HZ
}
#[cfg(not(feature = "mcap"))]
fn default_image_rate_hz() -> Option<f64> {
    None
}

/// The checked `--mcap-frames` / `--mcap-full-every`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FramesChoice {
    pub mode: FramesArg,
    pub full_every_s: Option<f64>,
    pub image_rate_hz: Option<f64>,
}

impl FramesChoice {
    #[cfg(feature = "mcap")]
    pub fn name(&self) -> &'static str {
        match self.mode {
            FramesArg::Detector => "detector",
            FramesArg::Full => "full",
        }
    }

    #[cfg(feature = "mcap")]
    pub fn options(&self) -> tagloop::viz::FrameOptions {
        use tagloop::viz::{FrameMode, FrameOptions};
        FrameOptions {
            mode: match self.mode {
                FramesArg::Detector => FrameMode::Detector,
                FramesArg::Full => FrameMode::Full,
            },
            full_every_s: self.full_every_s,
            image_rate_hz: self.image_rate_hz,
        }
    }
}

#[cfg(feature = "mcap")]
impl McapArgs {
    /// The opened file, if --mcap was given (checked before the run starts).
    pub fn open(&self) -> anyhow::Result<Option<tagloop::viz::McapRun>> {
        self.open_with(None)
    }

    /// [`McapArgs::open`] with chunks compressed by `compression`.
    pub fn open_with(
        &self,
        compression: Option<tagloop::viz::Compression>,
    ) -> anyhow::Result<Option<tagloop::viz::McapRun>> {
        self.mcap
            .as_ref()
            .map(|p| {
                tagloop::viz::McapRun::create_with(p, self.force, compression).map_err(Into::into)
            })
            .transpose()
    }
}

#[cfg(not(feature = "mcap"))]
impl McapArgs {
    pub fn open(&self) -> anyhow::Result<Option<std::convert::Infallible>> {
        anyhow::ensure!(
            self.mcap.is_none(),
            "--mcap needs tagloop built with the `mcap` feature"
        );
        Ok(None)
    }
}

/// What --mcap wrote (the file, and how long the run waited for the writer).
#[cfg(feature = "mcap")]
pub type Written = tagloop::viz::McapWritten;
#[cfg(not(feature = "mcap"))]
pub type Written = std::convert::Infallible;

/// Runs the simulation, writing it to --mcap when given (its frames as `frames` says);
/// returns what was written.
pub fn run_sim(
    scenario: tagloop::sim::Scenario,
    options: tagloop::sim::SimOptions,
    args: &McapArgs,
    frames: FramesChoice,
    command: &str,
    run_with: SimRunner<'_>,
) -> anyhow::Result<(tagloop::sim::SimResult, Option<Written>)> {
    let models = tagloop::sim::Models::for_scenario(&scenario)?;
    #[cfg(feature = "mcap")]
    if let Some(mut run) = args.open_with(frames.options().mode.compression())? {
        run.metadata(
            "command",
            std::collections::BTreeMap::from([("command".to_string(), command.to_string())]),
        );
        let mut obs = tagloop::viz::SimMcap::with_frames(run, frames.options())?;
        let res = run_with(scenario, models, options, &mut obs)?;
        return Ok((res, Some(obs.finish()?)));
    }
    #[cfg(not(feature = "mcap"))]
    {
        let _ = (args.open()?, command, frames);
    }
    let res = run_with(scenario, models, options, &mut tagloop::sim::NoObserver)?;
    Ok((res, None))
}

/// How [`run_sim`] runs the observed simulation: [`inline_sim`], or the threaded loop.
pub type SimRunner<'a> =
    &'a mut dyn FnMut(
        tagloop::sim::Scenario,
        tagloop::sim::Models,
        tagloop::sim::SimOptions,
        &mut dyn tagloop::sim::SimObserver,
    ) -> Result<tagloop::sim::SimResult, tagloop::chain::ChainError>;

/// The single-threaded [`tagloop::sim::Sim`], for [`run_sim`].
pub fn inline_sim(
    scenario: tagloop::sim::Scenario,
    models: tagloop::sim::Models,
    options: tagloop::sim::SimOptions,
    obs: &mut dyn tagloop::sim::SimObserver,
) -> Result<tagloop::sim::SimResult, tagloop::chain::ChainError> {
    tagloop::sim::Sim::new(scenario, models, options)?.run_observed(obs)
}

/// `record`, writing the run to --mcap as well when given.
pub fn run_record(
    scenario: tagloop::sim::Scenario,
    out: &std::path::Path,
    opts: &tagloop::dataset::record::RecordOptions,
    args: &McapArgs,
) -> anyhow::Result<(tagloop::dataset::record::RecordSummary, Option<Written>)> {
    use tagloop::dataset::record::{record, record_observed};
    #[cfg(feature = "mcap")]
    if let Some(mut run) = args.open()? {
        run.metadata(
            "command",
            std::collections::BTreeMap::from([("command".to_string(), "record".to_string())]),
        );
        // The recorder has the sim render every frame in full: that is the detector's view.
        let mut obs =
            tagloop::viz::SimMcap::with_frames(run, tagloop::viz::FrameOptions::detector_only())?;
        let s = record_observed(scenario, out, opts, &mut obs)?;
        return Ok((s, Some(obs.finish()?)));
    }
    #[cfg(not(feature = "mcap"))]
    {
        let _ = (args.open()?, record_observed);
    }
    Ok((record(scenario, out, opts)?, None))
}

/// The `--json` keys of what --mcap wrote: `mcap` (the file, or null), and with a file
/// `mcap_frames`, `mcap_queue_wait_s` (the run blocked on the writer's full queue) and
/// `mcap_drain_s` (the run's end waited for the file).
pub fn add_json(v: &mut serde_json::Value, written: Option<&Written>) {
    v["mcap"] = serde_json::Value::Null;
    #[cfg(feature = "mcap")]
    if let Some(w) = written {
        v["mcap"] = serde_json::json!(w.path.display().to_string());
        v["mcap_frames"] = serde_json::json!(w.frames);
        v["mcap_overlays"] = serde_json::json!(w.overlays);
        v["mcap_frame_mode"] = serde_json::json!(w.frame_mode.name());
        v["mcap_full_frames"] = serde_json::json!(w.full_frames);
        v["mcap_queue_wait_s"] = serde_json::json!(w.queue_wait_s);
        v["mcap_drain_s"] = serde_json::json!(w.drain_s);
    }
    #[cfg(not(feature = "mcap"))]
    let _ = written;
}

/// One line on what --mcap wrote and what it cost the run.
pub fn describe(written: &Written) -> String {
    #[cfg(feature = "mcap")]
    {
        let w = written;
        let full = match w.full_frames {
            0 => String::new(),
            n => format!(", {n} full on /camera/image_full"),
        };
        format!(
            "{} ({} frames, {} view{full}; waited {:.2} s on the writer's full queue, {:.2} s for the file at the end)",
            w.path.display(),
            w.frames,
            w.frame_mode.name(),
            w.queue_wait_s,
            w.drain_s
        )
    }
    #[cfg(not(feature = "mcap"))]
    match *written {}
}

/// `tagloop bench mcap`: what `--mcap` costs a sim run.
#[derive(clap::Args, Debug)]
pub struct McapBenchArgs {
    #[command(flatten)]
    pub scenario: super::ScenarioArgs,
    /// Pairs of runs (without, then with the MCAP writer), in [1, 100]; medians are reported.
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Directory for the MCAP files (each is deleted after its run; default: the system's
    /// temporary directory). A 30 s 640x480 run writes ~290 MB with `--mcap-frames full`.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// The frames to write, as `sim --mcap-frames` / `--mcap-full-every`.
    #[command(flatten)]
    pub frames: McapFramesArgs,
    /// Chunk compression to measure instead of the mode's own (`detector`: zstd level 1,
    /// `full`: none).
    #[arg(long, value_enum, value_name = "CODEC")]
    pub compression: Option<CompressionArg>,
    #[arg(long)]
    pub json: bool,
}

/// `bench mcap --compression`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompressionArg {
    None,
    Lz4,
    /// zstd level 1.
    Zstd,
}

/// The MCAP writing budget: `--mcap` may slow `sim --no-video` by at most 20 %.
#[cfg(feature = "mcap")]
pub const MCAP_BUDGET_RATIO: f64 = 1.2;

/// [`tagloop::stats::Sorted::median`] of the finite values; NaN (JSON null) without any, as
/// the CPU times are on a system without a process CPU clock.
#[cfg(feature = "mcap")]
fn median(v: &[f64]) -> f64 {
    tagloop::stats::Sorted::finite(v.iter().copied())
        .median()
        .unwrap_or(f64::NAN)
}

/// The process's CPU time (user + system, every thread, finished ones too), s; Linux
/// `/proc/self/stat` in USER_HZ ticks (100 per second on Linux).
#[cfg(feature = "mcap")]
fn cpu_s() -> Option<f64> {
    stat_cpu_s("/proc/self/stat")
}

/// The calling thread's CPU time (the sim's own thread: what the writer costs it), s.
#[cfg(feature = "mcap")]
fn thread_cpu_s() -> Option<f64> {
    stat_cpu_s("/proc/thread-self/stat")
}

/// utime + stime of a `/proc` stat file, s.
#[cfg(feature = "mcap")]
fn stat_cpu_s(path: &str) -> Option<f64> {
    let stat = std::fs::read_to_string(path).ok()?;
    // Fields after the command name (which may hold spaces) in parentheses.
    let rest = stat.get(stat.rfind(')')? + 2..)?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let (u, s): (f64, f64) = (f.get(11)?.parse().ok()?, f.get(12)?.parse().ok()?);
    Some((u + s) / 100.0)
}

/// The 1-minute load average (Linux), to read the figures against.
#[cfg(feature = "mcap")]
fn load_1m() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[cfg(not(feature = "mcap"))]
pub fn run_bench(_a: McapBenchArgs) -> anyhow::Result<std::process::ExitCode> {
    anyhow::bail!("`bench mcap` needs tagloop built with the `mcap` feature")
}

/// Runs the scenario `--runs` times without and with the MCAP writer, interleaved (so a
/// change in the machine's load hits both), in this process, and reports the median wall
/// times, their ratio against [`MCAP_BUDGET_RATIO`], the CPU times (the process's, and the
/// sim thread's own: on a machine with a free core the writer's threads cost the run only
/// what they add to the sim thread) and how long the sim waited.
#[cfg(feature = "mcap")]
pub fn run_bench(a: McapBenchArgs) -> anyhow::Result<std::process::ExitCode> {
    use std::time::Instant;
    use tagloop::sim::{Models, Sim, SimOptions};
    tagloop::limits::count_in_range("--runs", a.runs as u64, 1, 100)?;
    let scenario = a.scenario.resolve(&["apriltag", "opencv"])?;
    let choice = a.frames.resolve(true, "bench mcap")?;
    let frames_opt = choice.options();
    let compression = match a.compression {
        None => frames_opt.mode.compression(),
        Some(CompressionArg::None) => None,
        Some(CompressionArg::Lz4) => Some(tagloop::viz::Compression::Lz4),
        Some(CompressionArg::Zstd) => Some(tagloop::viz::Compression::Zstd),
    };
    let codec = match compression {
        None => "none",
        Some(tagloop::viz::Compression::Lz4) => "lz4",
        Some(tagloop::viz::Compression::Zstd) => "zstd-1",
    };
    let dir = match &a.dir {
        Some(d) => tempfile::tempdir_in(d),
        None => tempfile::tempdir(),
    }
    .map_err(|e| anyhow::anyhow!("--dir: cannot make a temporary directory: {e}"))?;
    let file = dir.path().join("bench.mcap");
    let load_start = load_1m();
    let (mut plain, mut with) = (Vec::new(), Vec::new());
    let (mut plain_cpu, mut with_cpu) = (Vec::new(), Vec::new());
    let (mut wait, mut drain) = (Vec::new(), Vec::new());
    let (mut bytes, mut frames, mut full_frames) = (0u64, 0u64, 0u64);
    let (mut plain_thread, mut with_thread) = (Vec::new(), Vec::new());
    let cpu = || cpu_s().unwrap_or(f64::NAN);
    let thread_cpu = || thread_cpu_s().unwrap_or(f64::NAN);
    for i in 0..a.runs {
        let (t0, c0, h0) = (Instant::now(), cpu(), thread_cpu());
        let res = tagloop::sim::run(scenario.clone(), SimOptions::default())?;
        plain.push(t0.elapsed().as_secs_f64());
        plain_cpu.push(cpu() - c0);
        plain_thread.push(thread_cpu() - h0);
        let (t0, c0, h0) = (Instant::now(), cpu(), thread_cpu());
        let models = Models::for_scenario(&scenario)?;
        let sim = Sim::new(scenario.clone(), models, SimOptions::default())?;
        let run = tagloop::viz::McapRun::create_with(&file, true, compression)?;
        let mut obs = tagloop::viz::SimMcap::with_frames(run, frames_opt)?;
        let res_mcap = sim.run_observed(&mut obs)?;
        let w = obs.finish()?;
        with.push(t0.elapsed().as_secs_f64());
        with_cpu.push(cpu() - c0);
        with_thread.push(thread_cpu() - h0);
        anyhow::ensure!(
            res.metrics.frames == res_mcap.metrics.frames && w.overlays == res.metrics.frames,
            "run {i}: the observed run differs from the plain one"
        );
        wait.push(w.queue_wait_s);
        drain.push(w.drain_s);
        frames = w.frames;
        full_frames = w.full_frames;
        bytes = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
        std::fs::remove_file(&file).ok();
        if !a.json {
            eprintln!(
                "run {}: {:.2} s without, {:.2} s with --mcap (CPU {:.2} s / {:.2} s; waited \
                 {:.2} s + {:.2} s)",
                i + 1,
                plain[i],
                with[i],
                plain_cpu[i],
                with_cpu[i],
                w.queue_wait_s,
                w.drain_s
            );
        }
    }
    let (p, m) = (median(&plain), median(&with));
    let (pc, mc) = (median(&plain_cpu), median(&with_cpu));
    let ratio = m / p;
    let v = serde_json::json!({
        "scenario": scenario.name, "duration_s": scenario.duration_s, "runs": a.runs,
        "frames": choice.name(), "full_every_s": choice.full_every_s,
        "image_rate_hz": choice.image_rate_hz, "compression": codec,
        "frames_written": frames, "full_frames_written": full_frames, "mcap_bytes": bytes,
        "plain_median_s": p, "mcap_median_s": m, "ratio": ratio,
        "plain_cpu_median_s": pc, "mcap_cpu_median_s": mc, "cpu_ratio": mc / pc,
        "plain_cpu_s": plain_cpu, "mcap_cpu_s": with_cpu,
        "plain_sim_thread_cpu_median_s": median(&plain_thread),
        "mcap_sim_thread_cpu_median_s": median(&with_thread),
        "budget_ratio": MCAP_BUDGET_RATIO, "met": ratio <= MCAP_BUDGET_RATIO,
        "queue_wait_median_s": median(&wait), "drain_median_s": median(&drain),
        "plain_s": plain, "mcap_s": with,
        "load_1m_start": load_start, "load_1m_end": load_1m(),
        "cores": std::thread::available_parallelism().map_or(1, |n| n.get()),
    });
    if a.json {
        println!("{v}");
    } else {
        println!(
            "{} ({} s, {} frames, {} view, {} full, {codec}, {:.1} MB): median {:.2} s without, \
             {:.2} s with --mcap: {:.2}x (budget {:.1}x: {}); CPU {:.2} s / {:.2} s ({:.2}x); \
             the sim waited {:.2} s on the queue and {:.2} s at the end (medians of {}; load {} \
             -> {})",
            scenario.name,
            scenario.duration_s,
            frames,
            choice.name(),
            full_frames,
            bytes as f64 / 1e6,
            p,
            m,
            ratio,
            MCAP_BUDGET_RATIO,
            if ratio <= MCAP_BUDGET_RATIO {
                "met"
            } else {
                "NOT met"
            },
            pc,
            mc,
            mc / pc,
            median(&wait),
            median(&drain),
            a.runs,
            load_start.map_or("?".into(), |l| format!("{l:.1}")),
            load_1m().map_or("?".into(), |l| format!("{l:.1}")),
        );
    }
    Ok(std::process::ExitCode::SUCCESS)
}
