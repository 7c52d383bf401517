//! `tagloop eval`: evaluate estimation on a recorded sequence.

use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use tagloop::dataset::eval::{write_outputs, EvalOptions, EvalResult};
use tagloop::dataset::Sequence;

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Sequence directory (EuRoC layout), or a ROS 2 bag: a rosbag2 folder, a bare MCAP or
    /// sqlite3 file (told by content; see the topic flags).
    pub seq: PathBuf,
    /// apriltag | opencv (`truth` needs a renderer and is refused).
    #[arg(long, value_enum, default_value_t = tagloop::detect::DetectorKind::Apriltag)]
    pub detector: tagloop::detect::DetectorKind,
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
    /// Write into a non-empty --out directory and over an existing --mcap file.
    #[arg(long)]
    pub force: bool,
    /// Id of the tracked tag (default: dataset.yaml's, or the bag's tagloop metadata).
    #[arg(long)]
    pub tag_id: Option<u32>,
    /// Estimator parameters: a complete file, or an overlay starting with `base = "shipped"`
    /// (e.g. datasets/imperfect/estimator.toml). Every value it names wins over the
    /// recording's calibration (imu0/sensor.yaml, a bag's IMU covariance), which wins over
    /// the shipped models/estimator.toml.
    #[arg(long, value_name = "FILE")]
    pub estimator: Option<PathBuf>,
    #[command(flatten)]
    pub topics: super::bag::TopicArgs,
    #[command(flatten)]
    pub mcap: super::mcap::McapArgs,
}

/// A ROS 2 bag rather than a EuRoC directory (by content; anything else is refused naming
/// what was looked for).
fn is_bag(p: &std::path::Path) -> anyhow::Result<bool> {
    Ok(tagloop::dataset::detect_input(p)?.is_bag())
}

fn fmt(v: Option<f64>, scale: f64, unit: &str) -> String {
    v.map(|v| format!("{:.4} {unit}", v * scale))
        .unwrap_or_else(|| "n/a".into())
}

pub fn run(mut a: EvalArgs) -> anyhow::Result<ExitCode> {
    a.mcap.force = a.force;
    // Refuse a user's non-empty directory before the (long) replay.
    if let Some(out) = &a.out {
        tagloop::limits::prepare_output_dir(out, a.force, "--out")?;
    }
    // Validate the file before the (long) replay; the replay reads it over the recording's
    // calibration (estimator file > recording > shipped default).
    if let Some(p) = &a.estimator {
        tagloop::estimate::estimator_file::load(p).context("--estimator")?;
    }
    let opts = EvalOptions {
        estimator_file: a.estimator.clone(),
        detector: a.detector,
        tag_size_m: a.tag_size,
        plate_height_m: a.plate_height,
        plate_size_m: a.plate_size,
        latency_s: a.latency,
        feedforward: !a.no_feedforward,
        roi: !a.no_roi,
        tag_id: a.tag_id,
        ..Default::default()
    };
    let (result, bag_notes, mcap) = evaluate_any(&a, &opts)?;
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
        let mut v = serde_json::to_value(r)?;
        if let Some(n) = &bag_notes {
            v["bag"] = n.clone();
        }
        v["mcap"] = serde_json::json!(mcap.as_ref().map(|p| p.display().to_string()));
        println!("{v}");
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
        if let Some(n) = &bag_notes {
            println!("  bag: camera mount {}", n["camera_mount"]);
            if let Some(u) = n["unknown_topics"].as_array() {
                for t in u {
                    println!(
                        "  ignored topic {} ({}, {} messages)",
                        t["topic"].as_str().unwrap_or("?"),
                        t["schema"].as_str().unwrap_or("?"),
                        t["messages"]
                    );
                }
            }
        }
        for e in &r.errors {
            println!("  problem: {e}");
        }
        for (metric, why) in &r.why_null {
            println!("  {metric} n/a: {why}");
        }
        if let Some(p) = &mcap {
            println!("  wrote {}", p.display());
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

/// Evaluates a EuRoC directory or a ROS 2 bag, writing --mcap when asked; returns the result,
/// the bag's import notes (JSON) and the MCAP written.
#[cfg(feature = "mcap")]
fn evaluate_any(
    a: &EvalArgs,
    opts: &EvalOptions,
) -> anyhow::Result<(EvalResult, Option<serde_json::Value>, Option<PathBuf>)> {
    use tagloop::dataset::eval::evaluate_observed;
    let mut obs = tagloop::viz::EvalMcap::new(a.mcap.open()?);
    if let Some(r) = obs.run.as_mut() {
        let mut meta = std::collections::BTreeMap::new();
        meta.insert("command".to_string(), "eval".to_string());
        meta.insert("source".to_string(), a.seq.display().to_string());
        meta.insert("detector".to_string(), opts.detector.to_string());
        meta.insert("latency_s".to_string(), format!("{}", opts.latency_s));
        meta.insert("feedforward".to_string(), opts.feedforward.to_string());
        meta.insert("roi".to_string(), opts.roi.to_string());
        r.metadata("tagloop", meta);
    }
    let (result, notes) = if is_bag(&a.seq)? {
        let iopts = super::bag::import_options(
            &a.topics,
            &super::bag::TagArgs {
                tag_id: a.tag_id,
                tag_size: a.tag_size,
                plate_height: a.plate_height,
            },
        );
        let (res, summary) = tagloop::rosbag::import::evaluate_bag(&a.seq, &iopts, opts, &mut obs)?;
        (res, Some(serde_json::to_value(&summary)?))
    } else {
        let seq = Sequence::open(&a.seq).with_context(|| format!("opening {}", a.seq.display()))?;
        (evaluate_observed(&seq, opts, &mut obs)?, None)
    };
    let path = obs.finish(&result)?;
    Ok((result, notes, path))
}

#[cfg(not(feature = "mcap"))]
fn evaluate_any(
    a: &EvalArgs,
    opts: &EvalOptions,
) -> anyhow::Result<(EvalResult, Option<serde_json::Value>, Option<PathBuf>)> {
    a.mcap.open()?;
    anyhow::ensure!(
        !is_bag(&a.seq)?,
        "{}: reading ROS 2 bags needs tagloop built with the `mcap` feature",
        a.seq.display()
    );
    let seq = Sequence::open(&a.seq).with_context(|| format!("opening {}", a.seq.display()))?;
    Ok((tagloop::dataset::eval::evaluate(&seq, opts)?, None, None))
}
