//! `tagloop sim`: the closed-loop vision simulation.

use anyhow::Context;
use clap::Args;
use rayon::prelude::*;
use std::path::PathBuf;
use std::process::ExitCode;
use tagloop::sim::{self, metrics, output, Scenario, SimOptions};

#[derive(Args, Debug)]
pub struct SimArgs {
    #[command(flatten)]
    pub scenario: super::ScenarioArgs,
    /// Disable the section 7.6 feedforward (controller and estimator).
    #[arg(long)]
    pub no_feedforward: bool,
    /// Monte Carlo: run N seeds (seed, seed+1, ...) in parallel.
    #[arg(long, default_value_t = 1)]
    pub runs: usize,
    /// Output directory (default out/<scenario>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Do not write the camera GIF.
    #[arg(long)]
    pub no_video: bool,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub mcap: super::mcap::McapArgs,
}

fn scenario_from(a: &SimArgs) -> anyhow::Result<Scenario> {
    let mut s = a.scenario.resolve(&["apriltag", "opencv", "truth"])?;
    if a.no_feedforward {
        s.control.feedforward = false;
    }
    Ok(s)
}

pub fn run(a: SimArgs) -> anyhow::Result<ExitCode> {
    let scenario = scenario_from(&a)?;
    let out_dir = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&scenario.name));
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;

    if a.runs > 1 {
        anyhow::ensure!(
            a.mcap.mcap.is_none(),
            "--mcap writes one run: not with --runs"
        );
        let runs: Vec<metrics::Metrics> = (0..a.runs as u64)
            .into_par_iter()
            .map(|i| {
                let mut s = scenario.clone();
                s.seed = scenario.seed + i;
                sim::run(s, SimOptions::default()).map(|r| r.metrics)
            })
            .collect::<Result<_, _>>()?;
        let (mean, p95) = metrics::summarize(&runs);
        let mut w = csv::Writer::from_path(out_dir.join("runs.csv"))?;
        for m in &runs {
            w.serialize(m)?;
        }
        w.flush()?;
        if a.json {
            println!(
                "{}",
                serde_json::json!({"runs": runs, "mean": mean, "p95": p95})
            );
        } else {
            println!(
                "{} runs of {} (seeds {}..{}):",
                runs.len(),
                scenario.name,
                scenario.seed,
                scenario.seed + a.runs as u64 - 1
            );
            for key in [
                "tracking_rms_m",
                "altitude_rms_m",
                "est_pos_rms_m",
                "est_att_rms_rad",
                "nees_mean",
                "detection_rate",
                "saturation_fraction",
                "real_time_factor",
            ] {
                println!(
                    "  {key:<22} mean {:>10.4}   p95 {:>10.4}",
                    mean[key].as_f64().unwrap_or(f64::NAN),
                    p95[key].as_f64().unwrap_or(f64::NAN)
                );
            }
            println!("per-run metrics: {}", out_dir.join("runs.csv").display());
        }
        return Ok(ExitCode::SUCCESS);
    }

    let video = !a.no_video && scenario.detector.name != "truth";
    let gif_every = (scenario.camera.rate_hz / 10.0).round().max(1.0) as usize;
    let options = SimOptions {
        gif_every: video.then_some(gif_every),
        gif_max_frames: 200,
        progress: !a.json,
    };
    let (res, mcap) = super::mcap::run_sim(scenario, options, &a.mcap, "sim")?;
    if !a.json {
        eprintln!(
            "gains (successive loop closure, section 7.2):\n{}",
            res.gains.table()
        );
    }
    output::write_csv(&out_dir.join("log.csv"), &res.log)?;
    let plots = output::write_plots(&out_dir, &res)?;
    let gif_path = out_dir.join("camera.gif");
    if video && !res.gif.is_empty() {
        let delay = (1000.0 / (res.scenario.camera.rate_hz / gif_every as f64)).round() as u32;
        tagloop::plot::write_gif(&gif_path, &res.gif, delay)?;
    }
    if a.json {
        let mut v = serde_json::to_value(&res.metrics)?;
        v["out"] = serde_json::json!(out_dir.display().to_string());
        v["mcap"] = serde_json::json!(mcap.as_ref().map(|p| p.display().to_string()));
        v["rejections"] = serde_json::json!(res
            .rejections
            .iter()
            .map(|(s, r, n)| serde_json::json!({"source": s, "reason": r, "count": n}))
            .collect::<Vec<_>>());
        println!("{v}");
    } else {
        print!("{}", output::summary(&res));
        println!(
            "  wrote {} (log.csv, {} plots{})",
            out_dir.display(),
            plots.len(),
            if video { ", camera.gif" } else { "" }
        );
        if let Some(p) = &mcap {
            println!(
                "  wrote {} (open it in Foxglove, or `rerun {}`)",
                p.display(),
                p.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
