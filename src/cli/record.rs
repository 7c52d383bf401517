//! `tagloop record`: record a closed-loop simulation as an image sequence (EuRoC layout).

use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use tagloop::dataset::record::{record, RecordOptions};
use tagloop::sim::{self, Scenario};

#[derive(Args, Debug)]
pub struct RecordArgs {
    /// Embedded scenario name or a scenario file.
    #[arg(long, default_value = sim::DEFAULT_SCENARIO)]
    pub scenario: String,
    /// Override the scenario's duration, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Camera resolution WxH (e.g. 320x240); default: the camera model's.
    #[arg(long)]
    pub resolution: Option<String>,
    /// apriltag | opencv (the detector the closed loop flies on).
    #[arg(long)]
    pub detector: Option<String>,
    /// Render without sensor noise (read and shot noise): much smaller PNGs.
    #[arg(long)]
    pub no_noise: bool,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output sequence directory (must not exist or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: RecordArgs) -> anyhow::Result<ExitCode> {
    let mut s = Scenario::resolve(&a.scenario)?;
    if let Some(d) = a.duration {
        anyhow::ensure!(
            d.is_finite() && d > 0.0,
            "--duration must be a positive number of seconds"
        );
        s.duration_s = d;
        s.settle_s = s.settle_s.min(d / 2.0);
    }
    if let Some(r) = &a.resolution {
        let (w, h) = super::parse_resolution(r).map_err(anyhow::Error::msg)?;
        s.camera.resolution = Some([w, h]);
    }
    if let Some(det) = &a.detector {
        anyhow::ensure!(
            ["apriltag", "opencv"].contains(&det.as_str()),
            "--detector must be apriltag or opencv, not `{det}`"
        );
        s.detector.name = det.clone();
    }
    if a.no_noise {
        s.camera.noise = false;
    }
    if let Some(seed) = a.seed {
        s.seed = seed;
    }
    let opts = RecordOptions { progress: !a.json };
    let summary =
        record(s, &a.out, &opts).with_context(|| format!("recording {}", a.out.display()))?;
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        let w = &summary.written;
        println!(
            "recorded {} ({} s, seed {}, {}x{}) into {}: {} frames, {} IMU, {} altimeter, {} ground truth, {} target, {} tag rows",
            summary.scenario,
            summary.duration_s,
            summary.seed,
            summary.resolution[0],
            summary.resolution[1],
            a.out.display(),
            w.frames,
            w.imu,
            w.altimeter,
            w.ground_truth,
            w.target,
            w.tags
        );
    }
    Ok(ExitCode::SUCCESS)
}
