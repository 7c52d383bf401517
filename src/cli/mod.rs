//! Subcommands. Each lives in its own file and only parses arguments, calls the library and
//! prints; `--json` prints one JSON object per result line.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod bag;
mod bench;
mod detect;
mod eval;
mod latency;
mod live;
mod mc;
mod mcap;
mod record;
mod render;
mod sim;
mod tune;

#[derive(Parser, Debug)]
#[command(
    name = "tagloop",
    version,
    about = "Vision-in-the-loop quadrotor perception pipeline (Beard 2008)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Closed-loop vision simulation (default scenario: circle).
    Sim(sim::SimArgs),
    /// Render one camera frame from a pose.
    Render(render::RenderArgs),
    /// Detect tags in image files.
    Detect(detect::DetectArgs),
    /// Record an image sequence (EuRoC layout).
    Record(record::RecordArgs),
    /// Evaluate estimation on a recorded sequence (EuRoC directory or ROS 2 bag).
    Eval(eval::EvalArgs),
    /// Fit the camera floors, unmodelled acceleration and sonar noise on recordings.
    Tune(tune::TuneArgs),
    /// Sharded Monte Carlo batch with Parquet results (`mc merge DIR` to combine shards).
    Mc(mc::McArgs),
    /// Export a sequence as a ROS 2 bag (rosbag2 folder or MCAP file, CDR).
    Export(bag::ExportArgs),
    /// Import a ROS 2 bag (rosbag2 folder, MCAP or sqlite3; CDR) as a EuRoC sequence.
    Import(bag::ImportArgs),
    /// A live camera in, MAVLink LANDING_TARGET out to PX4 / ArduPilot, latency per stage.
    Live(live::LiveArgs),
    /// Benchmarks: dynamics, render, detect, latency, mcap.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// RK4 steps of the 12-state truth model with mixer.
    Dynamics(bench::DynamicsBenchArgs),
    /// Rendering throughput.
    Render(render::RenderBenchArgs),
    /// Detector throughput.
    Detect(detect::DetectBenchArgs),
    /// Detector-to-controller latency through the threaded pipeline.
    Latency(latency::LatencyArgs),
    /// What `--mcap` costs a sim run (with and without, interleaved).
    Mcap(mcap::McapBenchArgs),
}

/// The scenario selection and overrides shared by `sim` and `record`.
#[derive(clap::Args, Debug)]
pub struct ScenarioArgs {
    /// Embedded scenario name (circle, hover, line, figure8, stop-and-go, altitude-step, lost,
    /// gust, gyro-bias) or a scenario file.
    #[arg(long, default_value = tagloop::sim::DEFAULT_SCENARIO)]
    pub scenario: String,
    #[command(flatten)]
    pub overrides: ScenarioOverrides,
}

impl ScenarioArgs {
    /// The scenario with the overrides applied; `detectors` lists the names this command takes.
    pub fn resolve(&self, detectors: &[&str]) -> anyhow::Result<tagloop::sim::Scenario> {
        self.overrides.apply(&self.scenario, detectors)
    }
}

/// Per-run overrides of a scenario's duration, detector and seed (`sim`, `record`, `mc`).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ScenarioOverrides {
    /// Override the scenario's duration, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Override the scenario's detector: apriltag | opencv (| truth for `sim` and `mc`:
    /// analytic corners + noise, no rendering).
    #[arg(long)]
    pub detector: Option<tagloop::detect::DetectorKind>,
    /// Override the scenario's seed (for `mc`, the base seed of the batch).
    #[arg(long)]
    pub seed: Option<u64>,
}

impl ScenarioOverrides {
    /// Scenario `name` (embedded or a file) with the overrides applied; `detectors` lists the
    /// names the command takes.
    pub fn apply(&self, name: &str, detectors: &[&str]) -> anyhow::Result<tagloop::sim::Scenario> {
        let mut s = tagloop::sim::Scenario::resolve(name)?;
        if let Some(d) = self.duration {
            // The scenario files' `duration_s` range.
            s.duration_s = tagloop::limits::flag_in_range(
                "--duration",
                d,
                0.01,
                tagloop::limits::MAX_DURATION_S,
            )?;
            s.settle_s = s.settle_s.min(d / 2.0);
        }
        if let Some(det) = self.detector {
            anyhow::ensure!(
                detectors.contains(&det.name()),
                "--detector must be one of {}, not `{det}`",
                detectors.join(", ")
            );
            s.detector.name = det;
        }
        if let Some(seed) = self.seed {
            s.seed = seed;
        }
        Ok(s)
    }
}

/// Parses `WxH` (e.g. `640x480`), each side in `[16, 8192]`; shared by every `--resolution`.
pub fn parse_resolution(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("resolution `{s}`: expected WxH, e.g. 640x480"))?;
    let side = |v: &str, what: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|e| format!("resolution `{s}`: {what}: {e}"))
    };
    let (w, h) = (side(w, "width")?, side(h, "height")?);
    if !(16..=8192).contains(&w) || !(16..=8192).contains(&h) {
        return Err(format!("resolution `{s}`: each side must be in [16, 8192]"));
    }
    Ok((w, h))
}

/// SIGINT / SIGTERM handling of the commands that stop cleanly (`sim`, `record`, `mc`):
/// the run polls [`Interrupt::stop`], finishes or discards its outputs, and exits with
/// 128 + the signal's number.
pub struct Interrupt {
    /// Set by either signal.
    pub stop: tagloop::interrupt::StopFlag,
    /// Set by SIGTERM only (which exit status to use).
    term: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Interrupt {
    /// Installs the handlers (from here on, the first signal only sets the flag).
    pub fn install() -> anyhow::Result<Self> {
        let stop = tagloop::interrupt::StopFlag::on_signals()
            .map_err(|e| anyhow::anyhow!("installing the SIGINT/SIGTERM handler: {e}"))?;
        let term = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        signal_hook::flag::register(signal_hook::consts::SIGTERM, std::sync::Arc::clone(&term))
            .map_err(|e| anyhow::anyhow!("installing the SIGTERM handler: {e}"))?;
        Ok(Self { stop, term })
    }

    /// Whether a signal arrived.
    pub fn is_set(&self) -> bool {
        self.stop.is_set()
    }

    /// Prints `what` happened to the outputs and returns the exit status (130 SIGINT, 143
    /// SIGTERM).
    pub fn exit(&self, what: &str) -> ExitCode {
        let term = self.term.load(std::sync::atomic::Ordering::Relaxed);
        let (name, code) = if term {
            ("SIGTERM", 143)
        } else {
            ("SIGINT", 130)
        };
        eprintln!("interrupted by {name}: {what}");
        ExitCode::from(code)
    }
}

/// An error and its causes on one line, each cause once: library errors often embed their
/// source in their own message, which `{:#}` would then print a second time.
pub fn error_message(e: &anyhow::Error) -> String {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !msg.contains(&c) {
            msg.push_str(": ");
            msg.push_str(&c);
        }
    }
    msg
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Sim(a) => sim::run(a),
        Command::Render(a) => render::run(a),
        Command::Detect(a) => detect::run(a),
        Command::Record(a) => record::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Tune(a) => tune::run(a),
        Command::Mc(a) => mc::run(a),
        Command::Export(a) => bag::run_export(a),
        Command::Import(a) => bag::run_import(a),
        Command::Live(a) => live::run(a),
        Command::Bench(BenchCommand::Dynamics(a)) => bench::run_dynamics(a),
        Command::Bench(BenchCommand::Render(a)) => render::run_bench(a),
        Command::Bench(BenchCommand::Detect(a)) => detect::run_bench(a),
        Command::Bench(BenchCommand::Latency(a)) => latency::run(a),
        Command::Bench(BenchCommand::Mcap(a)) => mcap::run_bench(a),
    }
}
