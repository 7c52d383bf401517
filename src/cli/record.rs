//! `tagloop record`: record a closed-loop simulation as an image sequence (EuRoC layout).

use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use tagloop::dataset::record::RecordOptions;

#[derive(Args, Debug)]
pub struct RecordArgs {
    #[command(flatten)]
    pub scenario: super::ScenarioArgs,
    /// Camera resolution WxH (e.g. 320x240); default: the camera model's.
    #[arg(long)]
    pub resolution: Option<String>,
    /// Render without sensor noise (read and shot noise): much smaller PNGs.
    #[arg(long)]
    pub no_noise: bool,
    /// Output sequence directory (must not exist or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub mcap: super::mcap::McapArgs,
    /// Overwrite an existing --mcap file (the sequence directory must still be new or empty).
    #[arg(long)]
    pub force: bool,
}

pub fn run(mut a: RecordArgs) -> anyhow::Result<ExitCode> {
    a.mcap.force = a.force;
    // `record` needs rendered frames, so not the `truth` detector.
    let mut s = a.scenario.resolve(&["apriltag", "opencv"])?;
    if let Some(r) = &a.resolution {
        let (w, h) = super::parse_resolution(r).map_err(anyhow::Error::msg)?;
        s.camera.resolution = Some([w, h]);
    }
    if a.no_noise {
        s.camera.noise = false;
    }
    let interrupt = super::Interrupt::install()?;
    let opts = RecordOptions {
        progress: !a.json,
        stop: interrupt.stop.clone(),
    };
    let (summary, mcap) = super::mcap::run_record(s, &a.out, &opts, &a.mcap)
        .with_context(|| format!("recording {}", a.out.display()))?;
    if summary.interrupted {
        // The sequence is a readable prefix by construction; say how much of it there is.
        let mut what = format!(
            "stopped at t = {:.3} s: {} holds the {} frames recorded so far (a complete, shorter sequence)",
            summary.duration_s,
            a.out.display(),
            summary.written.frames
        );
        if let Some(w) = &mcap {
            what.push_str(&format!(
                "; finalised up to that time (complete, with its index): {}",
                super::mcap::describe(w)
            ));
        }
        return Ok(interrupt.exit(&what));
    }
    if a.json {
        let mut v = serde_json::to_value(&summary)?;
        super::mcap::add_json(&mut v, mcap.as_ref());
        println!("{v}");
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
        if let Some(w) = &mcap {
            println!("wrote {}", super::mcap::describe(w));
        }
    }
    Ok(ExitCode::SUCCESS)
}
