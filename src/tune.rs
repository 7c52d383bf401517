//! `tagloop tune`: fits the noise values a user otherwise tunes by hand (the camera's floors,
//! the unmodelled acceleration, the sonar's noise) on recordings, by making the normalised
//! innovations consistent.
//!
//! Each round replays every recording through [`crate::dataset::eval`] with the current
//! values (the recording's own IMU calibration underneath, as `eval` takes it) and moves each
//! value so that its statistic reaches its expectation:
//!
//! - a camera floor `f`, added in quadrature to the detector's sigma `d` (total
//!   `t^2 = d^2 + f^2`): the part's NIS scales as `1 / t^2`, so the total that gives a NIS of
//!   its dof is `t'^2 = t^2 NIS / dof`, and `f'^2 = max(0, t'^2 - d^2)` (centre 2 dof, size
//!   and heading 1 dof; `t` at the recording's median tag size);
//! - the sonar sigma: `sigma' = sigma sqrt(NIS)` (1 dof);
//! - the unmodelled acceleration PSDs, where the recordings have truth: horizontal by the
//!   mean `nees_by_state` of `v_x, v_y`, vertical by that of `v_z` (a velocity error's
//!   variance grows with the PSD). A step is limited to a factor of 4 either way, since the
//!   velocity's consistency also depends on the camera's R.
//!
//! The statistics are averaged over the recordings, weighted by their samples.

use crate::dataset::eval::{self, noise, EvalOptions, EvalReport};
use crate::dataset::Sequence;
use crate::estimate::EstimatorParams;
use std::fmt::Write as _;
use thiserror::Error;

/// Fewest camera frames with a detection a recording must have to be fitted on: 1 s at
/// 30 Hz, below which the NIS mean of one part varies by more than 25 % (`sqrt(2 / n)` for a
/// 1-dof part).
pub const MIN_DETECTIONS: usize = 30;

/// Why tuning cannot run.
#[derive(Debug, Error)]
pub enum TuneError {
    /// A recording cannot be replayed.
    #[error("{seq}: {source}")]
    Eval {
        /// The recording.
        seq: String,
        /// What went wrong.
        source: eval::EvalError,
    },
    /// A recording has too few frames with the tag to fit on.
    #[error(
        "{seq}: {detections} frames with the tag detected (of {frames} read); tune needs at \
         least {min} per recording"
    )]
    TooFewFrames {
        /// The recording.
        seq: String,
        /// Frames with a detection.
        detections: usize,
        /// Frames read.
        frames: usize,
        /// [`MIN_DETECTIONS`].
        min: usize,
    },
    /// No recording given.
    #[error("tune needs at least one recording")]
    NoRecording,
}

/// Settings of a fit.
#[derive(Debug, Clone)]
pub struct TuneOptions {
    /// How every recording is replayed (its `estimator` and `estimator_file` are ignored:
    /// the fit starts from `start`).
    pub eval: EvalOptions,
    /// The values the fit starts from (and keeps for everything it does not fit).
    pub start: EstimatorParams,
    /// Rounds of replay-and-update.
    pub rounds: usize,
}

impl Default for TuneOptions {
    fn default() -> Self {
        Self {
            eval: EvalOptions::default(),
            start: EstimatorParams::default(),
            rounds: 3,
        }
    }
}

/// The statistics of one round over every recording.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, PartialEq)]
pub struct RoundStats {
    /// Mean centre NIS (2 dof).
    pub nis_center: Option<f64>,
    /// Mean size NIS (1 dof).
    pub nis_size: Option<f64>,
    /// Mean heading NIS (1 dof).
    pub nis_heading: Option<f64>,
    /// Mean altimeter NIS (1 dof).
    pub nis_altimeter: Option<f64>,
    /// Mean `nees_by_state` of `v_x, v_y` (recordings with truth).
    pub nees_v_xy: Option<f64>,
    /// Mean `nees_by_state` of `v_z`.
    pub nees_v_z: Option<f64>,
    /// Mean NEES and its dof (recordings with truth).
    pub nees_mean: Option<f64>,
    /// Camera frames with a detection, over every recording.
    pub detections: usize,
}

/// The fitted values.
#[derive(Debug, Clone, Copy, serde::Serialize, PartialEq)]
pub struct Fitted {
    /// `[camera.noise_by_size] center_floor_px`.
    pub center_floor_px: f64,
    /// `[camera.noise_by_size] size_floor_px`.
    pub size_floor_px: f64,
    /// `[camera.noise_by_size] heading_floor_rad`.
    pub heading_floor_rad: f64,
    /// `[imu_bias] unmodelled_accel_psd_m2_per_s3`.
    pub unmodelled_accel_psd_m2_per_s3: f64,
    /// `[imu_bias] unmodelled_accel_vz_psd_m2_per_s3`.
    pub unmodelled_accel_vz_psd_m2_per_s3: f64,
    /// `[altimeter] sigma_m`.
    pub altimeter_sigma_m: f64,
}

/// A fit's result.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TuneResult {
    /// The fitted values.
    pub fitted: Fitted,
    /// The statistics with the starting values, then after each round's update (the last
    /// is the fitted values' own).
    pub rounds: Vec<RoundStats>,
    /// The recordings fitted on.
    pub sequences: Vec<String>,
    /// Whether the recordings carry truth (the acceleration PSDs are fitted only then).
    pub truth: bool,
}

fn fitted_of(p: &EstimatorParams) -> Fitted {
    let t = p.camera.noise_by_size.as_ref();
    Fitted {
        center_floor_px: t.map_or(0.0, |t| t.center_floor_px),
        size_floor_px: t.map_or(0.0, |t| t.size_floor_px),
        heading_floor_rad: t.map_or(0.0, |t| t.heading_floor_rad),
        unmodelled_accel_psd_m2_per_s3: p.imu_bias.unmodelled_accel_psd_m2_per_s3.unwrap_or(0.0),
        unmodelled_accel_vz_psd_m2_per_s3: p
            .imu_bias
            .unmodelled_accel_vz_psd_m2_per_s3
            .or(p.imu_bias.unmodelled_accel_psd_m2_per_s3)
            .unwrap_or(0.0),
        altimeter_sigma_m: p.altimeter.sigma_m,
    }
}

fn apply(p: &mut EstimatorParams, f: &Fitted) {
    if let Some(t) = p.camera.noise_by_size.as_mut() {
        t.center_floor_px = f.center_floor_px;
        t.size_floor_px = f.size_floor_px;
        t.heading_floor_rad = f.heading_floor_rad;
    }
    p.imu_bias.unmodelled_accel_psd_m2_per_s3 = Some(f.unmodelled_accel_psd_m2_per_s3);
    p.imu_bias.unmodelled_accel_vz_psd_m2_per_s3 = Some(f.unmodelled_accel_vz_psd_m2_per_s3);
    p.altimeter.sigma_m = f.altimeter_sigma_m;
}

/// Weighted mean of `(value, weight)` pairs, `None` without any weight.
fn weighted(v: impl Iterator<Item = (Option<f64>, usize)>) -> Option<f64> {
    let (s, n) = v
        .filter_map(|(x, w)| x.filter(|x| x.is_finite()).map(|x| (x * w as f64, w)))
        .fold((0.0, 0usize), |(s, n), (x, w)| (s + x, n + w));
    (n > 0).then(|| s / n as f64)
}

/// One round: every recording replayed with `p` (over its own IMU calibration).
fn round(
    seqs: &[Sequence],
    p: &EstimatorParams,
    opts: &EvalOptions,
    progress: &mut dyn FnMut(),
) -> Result<(RoundStats, Vec<EvalReport>), TuneError> {
    let mut reports = Vec::with_capacity(seqs.len());
    for seq in seqs {
        let (with_imu, _) = noise::with_recording_imu(p, &seq.imu_sensor);
        let o = EvalOptions {
            estimator: Some(with_imu),
            estimator_file: None,
            ..opts.clone()
        };
        let r = eval::evaluate(seq, &o).map_err(|source| TuneError::Eval {
            seq: seq.root.display().to_string(),
            source,
        })?;
        reports.push(r.report);
        progress();
    }
    let by = |f: &dyn Fn(&EvalReport) -> Option<f64>| {
        weighted(reports.iter().map(|r| (f(r), r.detections)))
    };
    let state = |r: &EvalReport, ks: &[usize]| {
        r.nees_by_state
            .as_ref()
            .map(|v| ks.iter().map(|k| v[*k]).sum::<f64>() / ks.len() as f64)
    };
    let stats = RoundStats {
        nis_center: by(&|r| r.nis_camera_mean),
        nis_size: by(&|r| r.nis_size_mean),
        nis_heading: by(&|r| r.nis_heading_mean),
        nis_altimeter: by(&|r| r.nis_altimeter_mean),
        nees_v_xy: by(&|r| state(r, &[3, 4])),
        nees_v_z: by(&|r| state(r, &[5])),
        nees_mean: by(&|r| r.nees_mean),
        detections: reports.iter().map(|r| r.detections).sum(),
    };
    Ok((stats, reports))
}

/// A floor moved so that its part's NIS reaches `dof`, given the total sigma `total` it
/// makes now.
fn refit_floor(floor: f64, total: f64, nis: Option<f64>, dof: f64) -> f64 {
    let Some(nis) = nis.filter(|n| n.is_finite() && *n > 0.0) else {
        return floor;
    };
    let detector2 = (total * total - floor * floor).max(0.0);
    let want2 = total * total * nis / dof;
    (want2 - detector2).max(0.0).sqrt()
}

/// A PSD scaled by a `nees_by_state` ratio, the step limited to a factor of 4.
fn refit_psd(q: f64, nees: Option<f64>) -> f64 {
    match nees.filter(|n| n.is_finite() && *n > 0.0) {
        Some(n) => q * n.clamp(0.25, 4.0),
        None => q,
    }
}

/// Fits the noise values on `seqs` (already opened). `progress` is called after each
/// replay (`rounds + 1` replays of every recording in all).
pub fn tune(
    seqs: &[Sequence],
    opts: &TuneOptions,
    progress: &mut dyn FnMut(),
) -> Result<TuneResult, TuneError> {
    if seqs.is_empty() {
        return Err(TuneError::NoRecording);
    }
    let mut p = opts.start.clone();
    let mut rounds = Vec::new();
    let (mut stats, reports) = round(seqs, &p, &opts.eval, progress)?;
    for (seq, r) in seqs.iter().zip(&reports) {
        if r.detections < MIN_DETECTIONS {
            return Err(TuneError::TooFewFrames {
                seq: seq.root.display().to_string(),
                detections: r.detections,
                frames: r.frames_read,
                min: MIN_DETECTIONS,
            });
        }
    }
    let truth = reports.iter().any(|r| r.nees_by_state.is_some());
    let mut camera = camera_sigmas(&reports);
    rounds.push(stats);
    for _ in 0..opts.rounds {
        let mut f = fitted_of(&p);
        f.center_floor_px = refit_floor(f.center_floor_px, camera[0], stats.nis_center, 2.0);
        f.size_floor_px = refit_floor(f.size_floor_px, camera[1], stats.nis_size, 1.0);
        f.heading_floor_rad = refit_floor(f.heading_floor_rad, camera[2], stats.nis_heading, 1.0);
        if let Some(n) = stats.nis_altimeter.filter(|n| n.is_finite() && *n > 0.0) {
            f.altimeter_sigma_m *= n.sqrt();
        }
        f.unmodelled_accel_psd_m2_per_s3 =
            refit_psd(f.unmodelled_accel_psd_m2_per_s3, stats.nees_v_xy);
        f.unmodelled_accel_vz_psd_m2_per_s3 =
            refit_psd(f.unmodelled_accel_vz_psd_m2_per_s3, stats.nees_v_z);
        apply(&mut p, &f);
        let (s, r) = round(seqs, &p, &opts.eval, progress)?;
        stats = s;
        camera = camera_sigmas(&r);
        rounds.push(stats);
    }
    Ok(TuneResult {
        fitted: fitted_of(&p),
        rounds,
        sequences: seqs.iter().map(|s| s.root.display().to_string()).collect(),
        truth,
    })
}

/// The camera's total sigmas (centre px, size px, heading rad) at the recordings' tag sizes,
/// weighted by their detections.
fn camera_sigmas(reports: &[EvalReport]) -> [f64; 3] {
    let w = |f: &dyn Fn(&noise::CameraNoiseUsed) -> f64| {
        weighted(
            reports
                .iter()
                .map(|r| (Some(f(&r.noise.camera)), r.detections)),
        )
        .unwrap_or(0.0)
    };
    [
        w(&|c| c.center_sigma_px),
        w(&|c| c.size_sigma_px),
        w(&|c| c.heading_sigma_rad),
    ]
}

/// The fitted values as an estimator file (an overlay on the shipped one), with a comment per
/// value saying what it was fitted on.
pub fn estimator_file(r: &TuneResult) -> String {
    let first = r.rounds.first().copied().unwrap_or_default();
    let last = r.rounds.last().copied().unwrap_or_default();
    let f = &r.fitted;
    let num = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.3}"));
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Fitted by `tagloop tune` on {} recording(s), {} frames with the tag:",
        r.sequences.len(),
        last.detections
    );
    for q in &r.sequences {
        let _ = writeln!(s, "#   {q}");
    }
    let _ = writeln!(
        s,
        "# Each value moves its statistic to its expectation (src/tune.rs). Read over the \
         shipped\n# models/estimator.toml; the recording's own IMU calibration still applies.\n\
         base = \"shipped\"\n"
    );
    let _ = writeln!(s, "[camera.noise_by_size]");
    let _ = writeln!(
        s,
        "# centre NIS (2 dof): {} before, {} after\ncenter_floor_px = {:e}",
        num(first.nis_center),
        num(last.nis_center),
        f.center_floor_px
    );
    let _ = writeln!(
        s,
        "# size NIS (1 dof): {} before, {} after\nsize_floor_px = {:e}",
        num(first.nis_size),
        num(last.nis_size),
        f.size_floor_px
    );
    let _ = writeln!(
        s,
        "# heading NIS (1 dof): {} before, {} after\nheading_floor_rad = {:e}\n",
        num(first.nis_heading),
        num(last.nis_heading),
        f.heading_floor_rad
    );
    let _ = writeln!(s, "[altimeter]");
    let _ = writeln!(
        s,
        "# altimeter NIS (1 dof): {} before, {} after\nsigma_m = {:e}\n",
        num(first.nis_altimeter),
        num(last.nis_altimeter),
        f.altimeter_sigma_m
    );
    let _ = writeln!(s, "[imu_bias]");
    let how = |a: Option<f64>, b: Option<f64>| {
        if r.truth {
            format!("nees_by_state {} before, {} after", num(a), num(b))
        } else {
            "not fitted: the recordings have no truth (the start value)".to_string()
        }
    };
    let _ = writeln!(
        s,
        "# v_x, v_y {}\nunmodelled_accel_psd_m2_per_s3 = {:e}",
        how(first.nees_v_xy, last.nees_v_xy),
        f.unmodelled_accel_psd_m2_per_s3
    );
    let _ = writeln!(
        s,
        "# v_z {}\nunmodelled_accel_vz_psd_m2_per_s3 = {:e}",
        how(first.nees_v_z, last.nees_v_z),
        f.unmodelled_accel_vz_psd_m2_per_s3
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_floor_reaches_its_nis() {
        // Detector 0.03 px, floor 0.04 px: total 0.05. A NIS of 8 (2 dof) wants a total of
        // 0.1 px, so the floor sqrt(0.01 - 0.0009).
        let f = refit_floor(0.04, 0.05, Some(8.0), 2.0);
        assert!((f - (0.01f64 - 0.0009).sqrt()).abs() < 1e-12, "{f}");
        // Consistent already: unchanged.
        assert!((refit_floor(0.04, 0.05, Some(2.0), 2.0) - 0.04).abs() < 1e-12);
        // Below the detector's own sigma: the floor goes to zero, never negative.
        assert_eq!(refit_floor(0.04, 0.05, Some(0.1), 2.0), 0.0);
        assert_eq!(refit_floor(0.04, 0.05, None, 2.0), 0.04);
        assert_eq!(refit_psd(1e-6, Some(100.0)), 4e-6);
        assert_eq!(refit_psd(1e-6, Some(0.5)), 5e-7);
    }

    #[test]
    fn the_file_parses_over_the_shipped_one() {
        let start = EstimatorParams::default();
        let mut fitted = fitted_of(&start);
        fitted.center_floor_px = 0.031;
        fitted.altimeter_sigma_m = 0.012;
        let r = TuneResult {
            fitted,
            rounds: vec![RoundStats::default()],
            sequences: vec!["a".into()],
            truth: false,
        };
        let text = estimator_file(&r);
        let p =
            crate::estimate::estimator_file::parse(&text, std::path::Path::new("t.toml")).unwrap();
        assert_eq!(fitted_of(&p), fitted);
        assert!(text.contains("not fitted"), "{text}");
    }
}
