//! `tagloop tune`: fit the estimator's hand-tuned noise values on recordings.

use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use tagloop::dataset::eval::EvalOptions;
use tagloop::dataset::Sequence;
use tagloop::tune::{estimator_file, tune, TuneOptions};

#[derive(Args, Debug)]
pub struct TuneArgs {
    /// Recordings (EuRoC layout) to fit on.
    #[arg(required = true)]
    pub seqs: Vec<PathBuf>,
    /// The estimator file to write (an overlay on the shipped models/estimator.toml).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Start from this estimator file instead of the shipped one.
    #[arg(long, value_name = "FILE")]
    pub estimator: Option<PathBuf>,
    /// Rounds of replay and update, in [1, 10].
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Overwrite an existing --out file.
    #[arg(long)]
    pub force: bool,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: TuneArgs) -> anyhow::Result<ExitCode> {
    tagloop::limits::prepare_output_file(&a.out, a.force, "--out")?;
    tagloop::limits::flag_in_range("--rounds", a.rounds as f64, 1.0, 10.0)?;
    let start = match &a.estimator {
        Some(p) => tagloop::estimate::estimator_file::load(p).context("--estimator")?,
        None => tagloop::estimate::EstimatorParams::load_default()?,
    };
    let seqs = a
        .seqs
        .iter()
        .map(|p| Sequence::open(p).with_context(|| format!("{}", p.display())))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let opts = TuneOptions {
        eval: EvalOptions::default(),
        start,
        rounds: a.rounds,
    };
    let bar = indicatif::ProgressBar::new(((a.rounds + 1) * seqs.len()) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("replays [{bar:40}] {pos}/{len} eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let result = tune(&seqs, &opts, &mut || bar.inc(1));
    bar.finish_and_clear();
    let result = result?;
    let text = estimator_file(&result);
    // Write, then rename: a killed run never leaves a file that looks complete.
    let name = a
        .out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "estimator.toml".into());
    let tmp = a.out.with_file_name(format!(".{name}.tmp"));
    std::fs::write(&tmp, &text).with_context(|| format!("--out {}", tmp.display()))?;
    std::fs::rename(&tmp, &a.out).with_context(|| format!("--out {}", a.out.display()))?;
    if a.json {
        let mut v = serde_json::to_value(&result)?;
        v["out"] = serde_json::json!(a.out.display().to_string());
        println!("{v}");
    } else {
        let f = &result.fitted;
        println!("{} (fitted on {} recordings):", a.out.display(), seqs.len());
        println!(
            "  center_floor_px {:.4}, size_floor_px {:.4}, heading_floor_rad {:.5}",
            f.center_floor_px, f.size_floor_px, f.heading_floor_rad
        );
        println!(
            "  altimeter sigma_m {:.4}, unmodelled accel {:.2e} / vz {:.2e} (m/s^2)^2/s",
            f.altimeter_sigma_m,
            f.unmodelled_accel_psd_m2_per_s3,
            f.unmodelled_accel_vz_psd_m2_per_s3
        );
        if let (Some(b), Some(e)) = (result.rounds.first(), result.rounds.last()) {
            let n = |v: Option<f64>| v.map_or("n/a".into(), |v| format!("{v:.2}"));
            println!(
                "  NIS centre {} -> {} (2 dof), size {} -> {}, heading {} -> {}, altimeter {} -> {}",
                n(b.nis_center),
                n(e.nis_center),
                n(b.nis_size),
                n(e.nis_size),
                n(b.nis_heading),
                n(e.nis_heading),
                n(b.nis_altimeter),
                n(e.nis_altimeter)
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
