//! `tagloop eval`: evaluate estimation on a recorded sequence.

use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use tagloop::dataset::eval::{evaluate, write_outputs, EvalOptions};
use tagloop::dataset::Sequence;

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Sequence directory (EuRoC layout).
    pub seq: PathBuf,
    /// apriltag | opencv.
    #[arg(long, default_value = "apriltag")]
    pub detector: String,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
    /// Output directory for est.tum, gt.tum and the plots (default out/eval/<sequence name>,
    /// overwritten on each run); a given directory must be new or empty unless --force.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Tag edge, m, in [0.005, 10] (default: dataset.yaml's).
    #[arg(long)]
    pub tag_size: Option<f64>,
    /// Tag plane height above the ground, m, in [0, 10] (default: dataset.yaml's).
    #[arg(long)]
    pub plate_height: Option<f64>,
    /// Edge of the robot's top plate the sonar sees, m (default models/target.toml's).
    #[arg(long)]
    pub plate_size: Option<f64>,
    /// Camera latency: frames are fused at their capture time this long after it, s, in [0, 1].
    #[arg(long, default_value_t = 0.0)]
    pub latency: f64,
    /// Do not feed the recorded target motion to the filter as feedforward.
    #[arg(long)]
    pub no_feedforward: bool,
    /// Search the full frame every time instead of the EKF's predicted region first.
    #[arg(long)]
    pub no_roi: bool,
    /// Write into a non-empty --out directory, overwriting its files.
    #[arg(long)]
    pub force: bool,
}

fn fmt(v: Option<f64>, scale: f64, unit: &str) -> String {
    v.map(|v| format!("{:.4} {unit}", v * scale))
        .unwrap_or_else(|| "n/a".into())
}

pub fn run(a: EvalArgs) -> anyhow::Result<ExitCode> {
    // Refuse a user's non-empty directory before the (long) replay.
    if let Some(out) = &a.out {
        tagloop::limits::prepare_output_dir(out, a.force, "--out")?;
    }
    let seq = Sequence::open(&a.seq).with_context(|| format!("opening {}", a.seq.display()))?;
    let opts = EvalOptions {
        detector: a.detector.clone(),
        tag_size_m: a.tag_size,
        plate_height_m: a.plate_height,
        plate_size_m: a.plate_size,
        latency_s: a.latency,
        feedforward: !a.no_feedforward,
        roi: !a.no_roi,
        ..Default::default()
    };
    let result = evaluate(&seq, &opts)?;
    let out = a.out.clone().unwrap_or_else(|| {
        let name = a
            .seq
            .canonicalize()
            .ok()
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
            .unwrap_or_else(|| "seq".into());
        PathBuf::from("out").join("eval").join(name)
    });
    let files = write_outputs(&result, &out)?;
    let r = &result.report;
    if a.json {
        println!("{}", serde_json::to_string(r)?);
    } else {
        println!("{}:", a.seq.display());
        println!(
            "  frames {} (read {}, skipped {}), detections {} (rate {})",
            r.frames,
            r.frames_read,
            r.frames_skipped,
            r.detections,
            fmt(r.detection_rate, 1.0, "")
        );
        println!("  pixel RMS      {}", fmt(r.pixel_rms_px, 1.0, "px"));
        println!(
            "  position RMSE  {} (xy {}, z {})",
            fmt(r.pos_rmse_m, 100.0, "cm"),
            fmt(r.pos_rmse_xy_m, 100.0, "cm"),
            fmt(r.pos_rmse_z_m, 100.0, "cm")
        );
        println!("  attitude RMSE  {}", fmt(r.att_rmse_rad, 1.0, "rad"));
        println!(
            "  NEES mean      {} (95 % bounds of one sample {})",
            fmt(r.nees_mean, 1.0, &format!("({} dof)", r.state_dim)),
            r.nees_bounds
                .map(|b| format!("[{:.2}, {:.2}]", b[0], b[1]))
                .unwrap_or_else(|| "n/a".into())
        );
        if let (Some(g), Some(t)) = (r.gyro_bias_est, r.gyro_bias_true) {
            println!(
                "  gyro bias      est [{:.4}, {:.4}, {:.4}] true [{:.4}, {:.4}, {:.4}] rad/s; within 10 % after {}",
                g[0], g[1], g[2], t[0], t[1], t[2],
                r.gyro_bias_10pct_s.map(|s| format!("{s:.1} s")).unwrap_or_else(|| "never".into())
            );
        }
        println!("  {:.1} frames/s", r.fps);
        for e in &r.errors {
            println!("  problem: {e}");
        }
        for (metric, why) in &r.why_null {
            println!("  {metric} n/a: {why}");
        }
        println!(
            "  wrote {}{} and {} plots in {}",
            files.est_tum.display(),
            files
                .gt_tum
                .as_ref()
                .map(|p| format!(", {}", p.display()))
                .unwrap_or_default(),
            files.plots.len(),
            out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
