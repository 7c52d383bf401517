//! `tagloop eval`: replays a recorded sequence through a detector and the EKF, driven only
//! by the recorded IMU and altimeter (no simulator), and scores the estimate against the
//! recorded ground truth.
//!
//! ## Replay order
//! The recording is replayed as the chain's events ([`crate::chain::Chain`]), in the order
//! the simulator applies them at one instant: the frames whose detections have arrived
//! (captured at `t`, arriving at `t + latency`, fused at `t`), the altimeter, a frame
//! captured now (its search window predicted from the filter as it stands, every plate tag
//! of `dataset.yaml` tracked), and last the IMU sample. Times are seconds from the
//! sequence's earliest sensor stamp ([`Sequence::clock`]), so a recording's epoch does not
//! change the result. An IMU gap (listed by the reader in `errors`) is propagated over with
//! the last sample held: the filter coasts.
//!
//! ## Metrics
//! - `detection_rate` = frames with the tag detected / frames read (decoded).
//! - `pixel_rms_px`: RMS of the Euclidean distance between the detected centre and the
//!   `tags.csv` centre, over detected frames whose truth row is visible.
//! - `pos_rmse_*`, `att_rmse_rad`, `nees_mean`: at every IMU sample after the filter's first
//!   fix at which ground truth and target exist, against the relative state computed like
//!   [`crate::chain::relative_truth`] (attitude: roll and pitch, as the simulator's metrics).
//!   `est.tum` / `gt.tum` hold exactly these samples, so `evo_ape tum gt.tum est.tum`
//!   reproduces `pos_rmse_m`.
//! - `fps` = frames read / wall time of the replay (decoding, detection and filtering).

use super::format::s_from_ns;
use super::read::Problem;
use super::{for_each_frame_in_order, DatasetError, Sequence};
use crate::chain::{self, Chain, FrameReport, FrameResult};
use crate::clock::RunClock;
use crate::detect::{self, DetectError, DetectorConfig, DetectorKind, GrayView};
use crate::estimate::{
    Ekf, EstimateError, EstimatorParams, TargetFeedforward, PHI, PX, PY, PZ, THETA,
};
use crate::frames;
use crate::stats::rms;
use nalgebra::{SVector, Vector3};
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;
use thiserror::Error;

pub mod noise;
mod output;
pub use noise::{NoiseSource, NoiseSources, NoiseUsed};
pub use output::{write_outputs, OutputFiles};

/// Why an evaluation cannot run or finish.
#[derive(Debug, Error)]
pub enum EvalError {
    /// The sequence cannot be opened or read, or an output file cannot be written.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The detector cannot be created or fails on a frame.
    #[error("detector: {0}")]
    Detect(#[from] DetectError),
    /// The estimator cannot be built from its parameters or the sequence's camera.
    #[error("estimator: {0}")]
    Estimate(#[from] EstimateError),
    /// The shipped detector settings do not parse.
    #[error("parameters: {0}")]
    Params(#[from] crate::params::ParamError),
    /// A plot cannot be drawn or written.
    #[error("plot: {0}")]
    Plot(#[from] crate::plot::PlotError),
    /// An option is out of range or missing for this sequence (the message says which).
    #[error("eval: {0}")]
    Invalid(String),
}

/// Smallest and largest tag edge `eval` accepts, m (a 5 mm tag to a 10 m sign).
pub const MIN_TAG_SIZE_M: f64 = 0.005;
/// Largest tag edge `eval` accepts, m.
pub const MAX_TAG_SIZE_M: f64 = 10.0;
/// Highest tag plane above the ground, m.
pub const MAX_PLATE_HEIGHT_M: f64 = 10.0;
/// Largest camera latency, s (the scenario files' `camera.latency_s` range).
pub const MAX_LATENCY_S: f64 = 1.0;

/// Evaluation settings.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// A detector that reads pixels (`apriltag` or `opencv`; `truth` is refused: a recording
    /// has no renderer truth to perturb).
    pub detector: DetectorKind,
    /// Tag edge, m; default `dataset.yaml`'s.
    pub tag_size_m: Option<f64>,
    /// Tag plane height above ground, m; default `dataset.yaml`'s.
    pub plate_height_m: Option<f64>,
    /// Camera processing latency: a frame's detections reach the filter this long after its
    /// capture (and are fused at the capture time, as the sim does), s.
    pub latency_s: f64,
    /// Feed the target's recorded motion (`target0`: speed, u1, u2) to the filter as the
    /// section 7.6 feedforward, as the simulator does.
    pub feedforward: bool,
    /// Frames decoded ahead in parallel.
    pub decode_window: usize,
    /// Search the EKF's predicted region first (as the sim does), the full frame on a miss.
    pub roi: bool,
    /// Edge of the robot's top plate (the sonar's second surface), m; default
    /// `models/target.toml`'s.
    pub plate_size_m: Option<f64>,
    /// Estimator parameters used exactly as given (the recording's calibration is not read;
    /// `noise_source` says `estimator_file` for every sensor). Default: the shipped
    /// `models/estimator.toml` with the recording's IMU figures ([`noise`]).
    pub estimator: Option<EstimatorParams>,
    /// An estimator file read over the recording's values (`eval --estimator FILE`): every
    /// key it names wins over the recording, which wins over the shipped file ([`noise`]).
    pub estimator_file: Option<std::path::PathBuf>,
    /// Id of the tracked tag; default `dataset.yaml`'s (else 0).
    pub tag_id: Option<u32>,
}

/// Sees every decoded frame with what the detector made of it (`eval --mcap`).
pub trait EvalObserver {
    /// Called once, with the opened sequence, before the first frame.
    fn start(&mut self, _seq: &Sequence) {}
    /// Called once per decoded frame, with its timestamp (ns), the image and the detection and
    /// fusion report.
    fn frame(&mut self, _t_ns: u64, _image: &image::GrayImage, _report: &FrameReport<'_>) {}
}

/// The observer that ignores everything.
pub struct NoEvalObserver;
impl EvalObserver for NoEvalObserver {}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            detector: DetectorKind::Apriltag,
            tag_size_m: None,
            plate_height_m: None,
            latency_s: 0.0,
            feedforward: true,
            decode_window: 8,
            roi: true,
            plate_size_m: None,
            estimator: None,
            estimator_file: None,
            tag_id: None,
        }
    }
}

/// The `--json` report (exactly these keys; `null` where a metric has no data).
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Frames the sequence lists in `cam0/data.csv`.
    pub frames: usize,
    /// Frames decoded and replayed.
    pub frames_read: usize,
    /// Frames skipped: listed but unusable on reading, plus those that failed to decode.
    pub frames_skipped: usize,
    /// Frames in which the tracked tag is detected.
    pub detections: usize,
    /// `detections / frames_read`.
    pub detection_rate: Option<f64>,
    /// RMS distance of the detected tag centre from the `tags.csv` centre, px.
    pub pixel_rms_px: Option<f64>,
    /// RMS of the 3-D relative-position error (vehicle-1 frame), m.
    pub pos_rmse_m: Option<f64>,
    /// RMS of the horizontal relative-position error, m.
    pub pos_rmse_xy_m: Option<f64>,
    /// RMS of the vertical relative-position error, m.
    pub pos_rmse_z_m: Option<f64>,
    /// RMS of the roll and pitch errors, rad.
    pub att_rmse_rad: Option<f64>,
    /// Mean NEES over the states of the filter that have a truth (`nees_states`), with
    /// their marginal covariance: the nine navigation states, and the six bias states when
    /// the ground truth's `b_w` / `b_a` columns carry a bias (not all exactly zero, which is
    /// what a bag's Odometry gives). A recording carries no scale factors: a 17-state
    /// filter's are always left out.
    pub nees_mean: Option<f64>,
    /// Number of states of the filter (9, 15 or 17).
    pub state_dim: usize,
    /// Number of states the NEES covers (those with a truth): the chi-square dof of
    /// `nees_bounds`.
    pub nees_dof: usize,
    /// Names of the states the NEES covers, in state order.
    pub nees_states: Vec<&'static str>,
    /// States of the filter left out of the NEES, and why (state name -> reason).
    pub nees_left_out: BTreeMap<String, String>,
    /// Where each sensor's noise came from (estimator file > recording > shipped default).
    pub noise_source: NoiseSources,
    /// The noise values the filter used.
    pub noise: NoiseUsed,
    /// Two-sided 95 % chi-square bounds of one NEES sample, and the fraction inside.
    pub nees_bounds: Option<[f64; 2]>,
    /// The NEES's diagnosis by state (`nees_dof` entries, mean of `e_i^2 / P_ii` over the
    /// scored samples; ~1 each for a consistent filter): which state claims too much.
    pub nees_by_state: Option<Vec<f64>>,
    /// Fraction of the NEES samples inside `nees_bounds`.
    pub nees_fraction_inside: Option<f64>,
    /// Mean centre NIS (2 dof) and altimeter NIS (1 dof). The altimeter's is over the readings
    /// the filter fused (accepted or re-admitted by its gate): a gated-out outlier is not a
    /// sample of the noise model the NIS checks; those are counted below.
    pub nis_camera_mean: Option<f64>,
    /// Mean altimeter NIS (1 dof) over the fused readings.
    pub nis_altimeter_mean: Option<f64>,
    /// Mean image-heading NIS (1 dof) over the frames whose heading was fused.
    pub nis_heading_mean: Option<f64>,
    /// Mean tag-size NIS (1 dof) over the frames whose size was fused.
    pub nis_size_mean: Option<f64>,
    /// Altimeter readings that reached the gate, and those it rejected (and their fraction).
    pub altimeter_gated: usize,
    /// `altimeter_gated` as a fraction of the readings that reached the gate.
    pub altimeter_gated_fraction: Option<f64>,
    /// Final z scale-factor estimates `[s_gz, s_az]` and their standard deviations
    /// (`[imu_scale] enabled = true`; null otherwise).
    pub scale_factor_est: Option<[f64; 2]>,
    /// Standard deviations of `scale_factor_est`.
    pub scale_factor_sigma: Option<[f64; 2]>,
    /// Final gyro / accelerometer bias estimate (None for `beard9`), and the truth then.
    pub gyro_bias_est: Option<[f64; 3]>,
    /// Final accelerometer bias estimate, body frame, m/s^2 (None for `beard9`).
    pub accel_bias_est: Option<[f64; 3]>,
    /// Ground-truth gyro bias at the last sample with a bias estimate, body frame, rad/s.
    pub gyro_bias_true: Option<[f64; 3]>,
    /// Ground-truth accelerometer bias at the last sample with a bias estimate, body frame, m/s^2.
    pub accel_bias_true: Option<[f64; 3]>,
    /// Time from the first fix until the gyro-bias estimate is within 10 % of the truth's
    /// magnitude (and stays there), s.
    pub gyro_bias_10pct_s: Option<f64>,
    /// Frames read per second of replay wall time (decoding, detection and filtering).
    pub fps: f64,
    /// Non-fatal problems found reading and replaying the sequence (`{file, line, reason}`).
    pub errors: Vec<Problem>,
    /// Why each `null` metric above has no value (metric name -> reason); empty when every
    /// metric was computed.
    pub why_null: BTreeMap<String, String>,
}

/// One scored filter sample (at an IMU time, after the first fix).
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// IMU timestamp of the sample, ns.
    pub t_ns: u64,
    /// Estimated relative state (p v1, v v1, phi, theta, psi_rel): the filter's first 9 states.
    pub est_x: [f64; 9],
    /// Standard deviations of `est_x`.
    pub est_sigma: [f64; 9],
    /// Truth relative state (p v1, v v1, phi, theta, psi_rel) when ground truth and target
    /// exist at this time.
    pub truth_x: Option<[f64; 9]>,
    /// NEES over the first `nees_dof` states; `None` without truth or with a singular covariance.
    pub nees: Option<f64>,
    /// Estimated and true gyro bias (bias-aware filter with ground truth), rad/s.
    pub gyro_bias: Option<([f64; 3], [f64; 3])>,
    /// Estimated and true accelerometer bias (bias-aware filter with ground truth), m/s^2.
    pub accel_bias: Option<([f64; 3], [f64; 3])>,
}

/// NIS of one fused camera frame.
#[derive(Debug, Clone, Copy)]
pub struct Innovation {
    /// Capture timestamp of the frame, ns.
    pub t_ns: u64,
    /// Tag-centre NIS (2 dof).
    pub center_nis: Option<f64>,
    /// Image-heading NIS (1 dof), when the heading was fused.
    pub heading_nis: Option<f64>,
    /// Tag-size NIS (1 dof), when the size was fused.
    pub size_nis: Option<f64>,
    /// Joint NIS of every part of the frame and its dimension.
    pub camera_nis: Option<(f64, usize)>,
}

/// Everything an evaluation produced.
#[derive(Debug, Clone)]
pub struct EvalResult {
    /// The `--json` report.
    pub report: EvalReport,
    /// Every scored filter sample, in time order.
    pub samples: Vec<Sample>,
    /// The NIS of every fused camera frame, in time order.
    pub innovations: Vec<Innovation>,
}

/// The z scale-factor estimates and standard deviations of a 17-state filter.
fn scale_factors(full: &crate::estimate::FullState) -> Option<([f64; 2], [f64; 2])> {
    use crate::estimate::imu_scale::{NXS, SAZ, SGZ};
    (full.dim == NXS).then(|| {
        let sd = |i: usize| full.p[(i, i)].max(0.0).sqrt();
        ([full.x[SGZ], full.x[SAZ]], [sd(SGZ), sd(SAZ)])
    })
}

/// The truth relative state at `t_ns` (as [`crate::chain::sim_truth`]).
pub(crate) fn truth_state(seq: &Sequence, t_ns: u64) -> Option<[f64; 9]> {
    let gt = seq.ground_truth_at(t_ns)?;
    let tg = seq.target_at(t_ns)?;
    Some(super::tum::relative_truth(&gt, &tg).into())
}

/// The recording as the chain's events: IMU, altimeter and frames in time order, at one
/// instant in the chain's order (arrived frames, the altimeter, a frame captured then, the
/// IMU sample; see [`Chain`]).
struct Replay<'a> {
    seq: &'a Sequence,
    clock: RunClock,
    chain: Chain,
    imu_i: usize,
    alt_i: usize,
    /// The instant whose arrived frames and altimeter have been applied (its IMU not yet).
    opened_ns: Option<u64>,
    feedforward: bool,
    samples: Vec<Sample>,
    altimeter: crate::estimate::consistency::AltimeterNis,
    innovations: Vec<Innovation>,
    /// Capture stamps of the frames in flight in the chain, oldest first.
    in_flight_ns: std::collections::VecDeque<u64>,
    /// States with a truth (see [`EvalReport::nees_dof`]).
    nees_dof: usize,
    /// Sums of `e_i^2 / P_ii` over the samples with a finite NEES, and their count.
    nees_by_state_sum: [f64; crate::estimate::NX_MAX],
    nees_by_state_n: usize,
}

impl Replay<'_> {
    /// The next IMU or altimeter stamp.
    fn next_sensor_ns(&self) -> Option<u64> {
        let alt = self.seq.altimeter.as_deref().unwrap_or(&[]);
        let ti = self.seq.imu.get(self.imu_i).map(|r| r.t_ns);
        let ta = alt.get(self.alt_i).map(|r| r.t_ns);
        ti.into_iter().chain(ta).min()
    }

    /// Runs every instant before `t_ns` whole, then opens the instant `t_ns` (its arrived
    /// frames and altimeter), which is what precedes a frame captured at `t_ns`.
    fn open(&mut self, t_ns: u64) {
        while let Some(t) = self.next_sensor_ns().filter(|&t| t < t_ns) {
            self.instant(t);
        }
        self.open_instant(t_ns);
    }

    /// Runs every remaining instant.
    fn finish(&mut self) {
        while let Some(t) = self.next_sensor_ns() {
            self.instant(t);
        }
    }

    /// One instant whole: arrived frames, altimeter, IMU.
    fn instant(&mut self, t_ns: u64) {
        self.open_instant(t_ns);
        while let Some(r) = self
            .seq
            .imu
            .get(self.imu_i)
            .copied()
            .filter(|r| r.t_ns == t_ns)
        {
            self.imu_i += 1;
            self.imu(&r);
        }
    }

    fn open_instant(&mut self, t_ns: u64) {
        if self.opened_ns == Some(t_ns) {
            return;
        }
        self.opened_ns = Some(t_ns);
        let t_s = self.clock.s(t_ns);
        while let Some(f) = self.chain.next_arrived(t_s) {
            let capture_ns = self.in_flight_ns.pop_front().unwrap_or(t_ns);
            if let Some(out) = self.chain.fuse_frame(&f) {
                if let Some(r) = out.report() {
                    self.innovations.push(Innovation {
                        t_ns: capture_ns,
                        center_nis: r.center.map(|c| c.nis),
                        heading_nis: r.heading.filter(|p| p.fused()).map(|p| p.nis),
                        size_nis: r.size.filter(|p| p.fused()).map(|p| p.nis),
                        camera_nis: r.camera_nis,
                    });
                }
            }
        }
        let alt = self.seq.altimeter.as_deref().unwrap_or(&[]);
        while let Some(r) = alt.get(self.alt_i).copied().filter(|r| r.t_ns == t_ns) {
            self.alt_i += 1;
            let out = self.chain.on_altimeter(t_s, r.range_m);
            if let Some(p) = out.report().and_then(|r| r.altimeter) {
                self.altimeter.record(&p);
            }
        }
    }

    fn imu(&mut self, r: &super::ImuRecord) {
        let ff = if self.feedforward {
            self.seq.target_at(r.t_ns).map(|t| TargetFeedforward {
                speed_mps: t.speed_mps,
                accel_mps2: t.u1_mps2,
                yaw_rate_radps: t.u2_radps,
            })
        } else {
            None
        };
        // A rejected sample (non-finite, out of order) is counted by the filter and skipped.
        let _ = self.chain.on_imu(
            self.clock.s(r.t_ns),
            Vector3::from(r.gyro_radps),
            Vector3::from(r.accel_mps2),
            ff,
        );
        let ekf = self.chain.ekf();
        if !ekf.status().initialized {
            return;
        }
        let est = ekf.estimate();
        let truth_x = truth_state(self.seq, r.t_ns);
        let gt = self.seq.ground_truth_at(r.t_ns);
        let errors = gt.as_ref().map(|g| crate::sensors::ImuErrors {
            gyro_bias_radps: Vector3::from(g.gyro_bias_radps),
            accel_bias_mps2: Vector3::from(g.accel_bias_mps2),
            gyro_gain: Vector3::repeat(1.0),
            accel_gain: Vector3::repeat(1.0),
        });
        let nees = truth_x.zip(errors).and_then(|(t, e)| {
            let truth = chain::truth_full(&SVector::<f64, 9>::from(t), &e);
            let nees = est
                .full
                .nees_of(&truth, self.nees_dof)
                .filter(|v| v.is_finite())?;
            let by_state = est.full.normalized_errors_sq(&truth);
            for (sum, v) in self.nees_by_state_sum.iter_mut().zip(by_state) {
                *sum += v;
            }
            self.nees_by_state_n += 1;
            Some(nees)
        });
        let (gyro_bias, accel_bias) = match (est.imu_bias, gt) {
            (Some(b), Some(g)) => (
                Some((b.gyro_radps.into(), g.gyro_bias_radps)),
                Some((b.accel_mps2.into(), g.accel_bias_mps2)),
            ),
            _ => (None, None),
        };
        self.samples.push(Sample {
            t_ns: r.t_ns,
            est_x: std::array::from_fn(|i| est.x[i]),
            est_sigma: std::array::from_fn(|i| est.sigma(i)),
            truth_x,
            nees,
            gyro_bias,
            accel_bias,
        });
    }
}

/// Seconds from the first sample (the first fix) until the gyro-bias error is within `frac` of
/// the true bias's magnitude for good; `None` if it never settles or there is no bias truth.
pub(crate) fn gyro_bias_settling_s(samples: &[Sample], frac: f64) -> Option<f64> {
    let with: Vec<(u64, f64, f64)> = samples
        .iter()
        .filter_map(|s| {
            s.gyro_bias.map(|(e, t)| {
                let err = (0..3).map(|i| (e[i] - t[i]).powi(2)).sum::<f64>().sqrt();
                let mag = (0..3).map(|i| t[i] * t[i]).sum::<f64>().sqrt();
                (s.t_ns, err, mag)
            })
        })
        .collect();
    let t0 = with.first()?.0;
    if with.iter().all(|w| w.2 == 0.0) {
        return None;
    }
    let last_bad = with.iter().rposition(|w| w.1 > frac * w.2);
    match last_bad {
        None => Some(0.0),
        Some(i) if i + 1 < with.len() => Some(s_from_ns(with[i + 1].0 - t0)),
        Some(_) => None,
    }
}

/// The estimator parameters for `seq` and where each sensor's noise comes from: `opts`'
/// parameters as given, else its estimator file read over the recording's IMU figures, else
/// the shipped file with those figures.
fn resolve_params(
    seq: &Sequence,
    opts: &EvalOptions,
) -> Result<(EstimatorParams, NoiseSources), EvalError> {
    if let Some(p) = &opts.estimator {
        let f = NoiseSource::EstimatorFile;
        return Ok((
            p.clone(),
            NoiseSources {
                imu: f,
                camera: f,
                altimeter: f,
            },
        ));
    }
    let (recording, stated) =
        noise::with_recording_imu(&EstimatorParams::load_default()?, &seq.imu_sensor);
    match &opts.estimator_file {
        None => Ok((recording, noise::sources(None, stated))),
        Some(path) => {
            let text = crate::limits::read_text(path).map_err(crate::params::ParamError::from)?;
            let (p, named) = crate::params::parse_over(&text, path, &recording)?;
            Ok((p, noise::sources(Some(&named), stated)))
        }
    }
}

/// The NEES's dof for a filter of `state_dim` states on `seq`, and the states left out with
/// the reason: biases without a bias truth, scale factors always (no recording has them).
fn nees_coverage(seq: &Sequence, state_dim: usize) -> (usize, BTreeMap<String, String>) {
    use crate::estimate::{imu_scale::STATE_NAMES, NXB};
    let mut left = BTreeMap::new();
    let bias_truth = seq.ground_truth.as_ref().is_some_and(|g| {
        g.iter()
            .any(|r| r.gyro_bias_radps != [0.0; 3] || r.accel_bias_mps2 != [0.0; 3])
    });
    let dof = if state_dim >= NXB && !bias_truth {
        for name in &STATE_NAMES[9..NXB] {
            left.insert(
                name.to_string(),
                "no bias truth: the ground truth's b_w / b_a columns are all zero or absent \
                 (a ROS 2 bag's Odometry carries none)"
                    .to_string(),
            );
        }
        9
    } else {
        state_dim.min(NXB)
    };
    for name in STATE_NAMES.iter().take(state_dim).skip(NXB) {
        left.insert(
            name.to_string(),
            "no scale-factor truth: a recording does not carry the IMU's scale factors".into(),
        );
    }
    (dof, left)
}

/// Replays `seq` (already opened) and scores it.
pub fn evaluate(seq: &Sequence, opts: &EvalOptions) -> Result<EvalResult, EvalError> {
    evaluate_observed(seq, opts, &mut NoEvalObserver)
}

/// [`evaluate`], showing every decoded frame and its detection to `obs`.
pub fn evaluate_observed(
    seq: &Sequence,
    opts: &EvalOptions,
    obs: &mut dyn EvalObserver,
) -> Result<EvalResult, EvalError> {
    let meta = seq.meta.as_ref();
    let tag_size_m = opts
        .tag_size_m
        .or(meta.map(|m| m.tag_size_m))
        .ok_or_else(|| EvalError::Invalid("no dataset.yaml: give --tag-size".into()))?;
    let plate_height_m = opts
        .plate_height_m
        .or(meta.map(|m| m.plate_height_m))
        .ok_or_else(|| EvalError::Invalid("no dataset.yaml: give --plate-height".into()))?;
    let tag_id = opts.tag_id.or(meta.map(|m| m.tag_id)).unwrap_or(0);
    let range = |what: &str, v: f64, lo: f64, hi: f64| {
        crate::limits::flag_in_range(what, v, lo, hi).map_err(|e| EvalError::Invalid(e.to_string()))
    };
    range(
        "tag size (--tag-size, or dataset.yaml tag_size_m), m,",
        tag_size_m,
        MIN_TAG_SIZE_M,
        MAX_TAG_SIZE_M,
    )?;
    range(
        "plate height (--plate-height, or dataset.yaml plate_height_m), m,",
        plate_height_m,
        0.0,
        MAX_PLATE_HEIGHT_M,
    )?;
    range(
        "latency (--latency), s,",
        opts.latency_s,
        0.0,
        MAX_LATENCY_S,
    )?;
    let mut config = DetectorConfig::embedded()?;
    if let Some(m) = meta {
        if !detect::FAMILIES.contains(&m.tag_family.as_str()) {
            return Err(EvalError::Invalid(format!(
                "{}: tag_family `{}` is not one the detectors know ({})",
                seq.root.join(super::format::paths::DATASET_YAML).display(),
                m.tag_family,
                detect::FAMILIES.join(", ")
            )));
        }
        config.family = m.tag_family.clone();
    }
    let camera = seq.camera.camera();
    let (params, noise_source) = resolve_params(seq, opts)?;
    let plate_size_m = match opts.plate_size_m {
        Some(s) => s,
        None => {
            crate::params::load_embedded::<crate::camera::TargetParams>("target.toml")?.plate_size_m
        }
    };
    let ekf = Ekf::new(&params, &camera, tag_size_m, plate_height_m)?.with_plate(plate_size_m)?;
    let state_dim = ekf.state_dim();
    let (nees_dof, nees_left_out) = nees_coverage(seq, state_dim);
    if !opts.detector.reads_pixels() {
        return Err(EvalError::Invalid(format!(
            "--detector {}: eval replays recorded images, which the `truth` detector cannot \
             read (it perturbs a renderer's projected corners); use apriltag or opencv",
            opts.detector
        )));
    }
    let detector = detect::create(opts.detector.name(), &config)?;
    let [rw, rh] = seq.camera.resolution;
    detector.check_input(rw, rh).map_err(|e| {
        EvalError::Invalid(format!(
            "{}: resolution {rw}x{rh}: {e}",
            seq.root.join(super::format::paths::CAM0_SENSOR).display()
        ))
    })?;
    // The main tag as this evaluation takes it (flags over dataset.yaml), then the plate's
    // other tags as recorded.
    let plate_tags: Vec<_> = std::iter::once(crate::camera::PlateTag {
        id: tag_id,
        size_m: tag_size_m,
        offset_m: [0.0, 0.0],
    })
    .chain(meta.iter().flat_map(|m| m.extra_tags.iter().copied()))
    .collect();
    let mut tracker = chain::tracker_for_target(detector, &plate_tags, tag_id, opts.roi);

    let clock = seq.clock();
    let mut replay = Replay {
        seq,
        clock,
        chain: Chain::new(ekf, true),
        imu_i: 0,
        alt_i: 0,
        opened_ns: None,
        feedforward: opts.feedforward,
        samples: Vec::with_capacity(seq.imu.len()),
        altimeter: Default::default(),
        innovations: Vec::new(),
        in_flight_ns: Default::default(),
        nees_dof,
        nees_by_state_sum: [0.0; crate::estimate::NX_MAX],
        nees_by_state_n: 0,
    };
    let mut errors = seq.problems.clone();
    let (mut frames_read, mut decode_failures, mut detections) = (0usize, 0usize, 0usize);
    let mut pixel_err2: Vec<f64> = Vec::new();
    let mut tag_sizes_px: Vec<f64> = Vec::new();

    obs.start(seq);
    let wall = Instant::now();
    for_each_frame_in_order::<EvalError, _>(seq, opts.decode_window, |i, img| {
        let frame = &seq.frames[i];
        replay.open(frame.t_ns);
        let img = match img {
            Ok(img) => img,
            Err(p) => {
                errors.push(p);
                decode_failures += 1;
                return Ok(());
            }
        };
        frames_read += 1;
        let roi = chain::frame_roi(&tracker, replay.chain.ekf());
        let found = match tracker.track(&GrayView::from_gray(&img), roi) {
            Ok(found) => found,
            Err(e) => {
                errors.push(Problem {
                    file: frame.file.clone(),
                    line: None,
                    reason: format!("detector failed: {e}"),
                });
                return Ok(());
            }
        };
        let tracked_id = found.as_ref().map_or(tag_id, |d| d.id);
        let truth = seq
            .tags_at(frame.t_ns)
            .iter()
            .find(|t| t.id == tracked_id && t.visible)
            .map(|t| t.center_px);
        let capture_s = clock.s(frame.t_ns);
        obs.frame(
            frame.t_ns,
            &img,
            &FrameReport {
                t_s: capture_s,
                detection: found.as_ref(),
                roi,
                predicted: replay.chain.ekf().predicted_measurement(),
                truth_center_px: truth.unwrap_or([f64::NAN; 2]),
            },
        );
        if let Some(d) = &found {
            detections += 1;
            tag_sizes_px.push(d.size_px);
            if let Some(t) = truth {
                pixel_err2.push((d.center[0] - t[0]).hypot(d.center[1] - t[1]));
            }
        }
        replay.in_flight_ns.push_back(frame.t_ns);
        replay.chain.on_frame(FrameResult::of_tracker(
            &tracker,
            capture_s,
            capture_s + opts.latency_s,
            found,
        ));
        Ok(())
    })?;
    replay.finish();
    let innovations = std::mem::take(&mut replay.innovations);
    let wall_s = wall.elapsed().as_secs_f64();

    let scored: Vec<(&Sample, [f64; 9])> = replay
        .samples
        .iter()
        .filter_map(|s| s.truth_x.map(|t| (s, t)))
        .collect();
    let d = |s: &Sample, t: &[f64; 9], k: usize| s.est_x[k] - t[k];
    let nees: Vec<f64> = replay.samples.iter().filter_map(|s| s.nees).collect();
    let nees_check = crate::estimate::consistency::BoundCheck::of(&nees, nees_dof, 1);
    let scale = scale_factors(&replay.chain.ekf().estimate().full);
    let nis_c: Vec<f64> = innovations.iter().filter_map(|i| i.center_nis).collect();
    let nis_h: Vec<f64> = innovations.iter().filter_map(|i| i.heading_nis).collect();
    let nis_s: Vec<f64> = innovations.iter().filter_map(|i| i.size_nis).collect();
    let last_bias = replay
        .samples
        .iter()
        .rev()
        .find_map(|s| s.gyro_bias.zip(s.accel_bias));
    let nonempty_mean =
        |v: &[f64]| (!v.is_empty()).then(|| crate::estimate::consistency::finite_mean(v));
    let mut why_null = BTreeMap::new();
    let never = if detections > 0 {
        None
    } else if tracker.stats().ids_seen.is_empty() {
        Some(format!("tag {tag_id} never detected; no tag ids seen"))
    } else {
        let ids: Vec<String> = tracker
            .stats()
            .ids_seen
            .iter()
            .map(u32::to_string)
            .collect();
        Some(format!(
            "tag {tag_id} never detected; ids seen: {}",
            ids.join(", ")
        ))
    };
    let no_state = if replay.samples.is_empty() {
        Some(never.clone().map_or_else(
            || "the filter never initialised (no camera fix was accepted)".to_string(),
            |n| format!("the filter never initialised: {n}"),
        ))
    } else if scored.is_empty() {
        Some(
            "no ground truth and target at the filter's samples (state_groundtruth_estimate0 \
             or target0 missing or not overlapping)"
                .to_string(),
        )
    } else {
        None
    };
    let no_pixels = never.clone().or_else(|| {
        Some(if seq.tags.is_none() {
            "no cam0/tags.csv truth".to_string()
        } else {
            "no detected frame has a visible truth row in cam0/tags.csv".to_string()
        })
    });
    let mut metric = |name: &str, v: Option<f64>, why: Option<String>| {
        match v {
            Some(x) if x.is_finite() => return Some(x),
            Some(x) => why_null.insert(
                name.to_string(),
                format!("not finite ({x}): the estimate diverged"),
            ),
            None => why_null.insert(
                name.to_string(),
                why.unwrap_or_else(|| "no data".to_string()),
            ),
        };
        None
    };
    let report = EvalReport {
        frames: seq.frames_listed(),
        frames_read,
        frames_skipped: seq.skipped_frames.len() + decode_failures,
        detections,
        detection_rate: metric(
            "detection_rate",
            (frames_read > 0).then(|| detections as f64 / frames_read as f64),
            Some("no frame could be read".into()),
        ),
        pixel_rms_px: metric("pixel_rms_px", rms(pixel_err2), no_pixels),
        pos_rmse_m: metric(
            "pos_rmse_m",
            rms(scored
                .iter()
                .map(|(s, t)| (PX..=PZ).map(|k| d(s, t, k).powi(2)).sum::<f64>().sqrt())),
            no_state.clone(),
        ),
        pos_rmse_xy_m: metric(
            "pos_rmse_xy_m",
            rms(scored.iter().map(|(s, t)| d(s, t, PX).hypot(d(s, t, PY)))),
            no_state.clone(),
        ),
        pos_rmse_z_m: metric(
            "pos_rmse_z_m",
            rms(scored.iter().map(|(s, t)| d(s, t, PZ))),
            no_state.clone(),
        ),
        att_rmse_rad: metric(
            "att_rmse_rad",
            rms(scored
                .iter()
                .flat_map(|(s, t)| [d(s, t, PHI), frames::wrap_angle(d(s, t, THETA))])),
            no_state.clone(),
        ),
        state_dim,
        nees_dof,
        nees_states: crate::estimate::imu_scale::STATE_NAMES[..nees_dof].to_vec(),
        nees_left_out,
        noise_source,
        noise: NoiseUsed {
            imu: noise::ImuNoiseUsed::of(&params),
            camera: noise::CameraNoiseUsed::of(
                &params,
                crate::stats::Sorted::finite(tag_sizes_px).median(),
            ),
            altimeter_sigma_m: params.altimeter.sigma_m,
        },
        nees_bounds: nees_check.map(|c| c.bounds),
        nees_by_state: (replay.nees_by_state_n > 0).then(|| {
            let n = replay.nees_by_state_n as f64;
            replay.nees_by_state_sum[..nees_dof]
                .iter()
                .map(|s| s / n)
                .collect()
        }),
        nees_fraction_inside: nees_check.map(|c| c.fraction_inside),
        nis_camera_mean: metric("nis_camera_mean", nonempty_mean(&nis_c), no_state.clone()),
        nis_altimeter_mean: metric(
            "nis_altimeter_mean",
            nonempty_mean(&replay.altimeter.nis),
            Some("no altimeter reading was fused".into()),
        ),
        nis_heading_mean: metric(
            "nis_heading_mean",
            nonempty_mean(&nis_h),
            Some("no image heading was fused".into()),
        ),
        nis_size_mean: metric(
            "nis_size_mean",
            nonempty_mean(&nis_s),
            Some("no tag size was fused".into()),
        ),
        altimeter_gated: replay.altimeter.gated,
        altimeter_gated_fraction: replay.altimeter.gated_fraction(),
        scale_factor_est: scale.map(|(x, _)| x),
        scale_factor_sigma: scale.map(|(_, s)| s),
        gyro_bias_est: last_bias.map(|(g, _)| g.0),
        accel_bias_est: last_bias.map(|(_, a)| a.0),
        gyro_bias_true: last_bias.map(|(g, _)| g.1),
        accel_bias_true: last_bias.map(|(_, a)| a.1),
        gyro_bias_10pct_s: gyro_bias_settling_s(&replay.samples, 0.1),
        nees_mean: metric(
            "nees_mean",
            (!nees.is_empty()).then(|| nees.iter().sum::<f64>() / nees.len() as f64),
            no_state.or_else(|| Some("the covariance was singular at every sample".into())),
        ),
        fps: if wall_s > 0.0 {
            frames_read as f64 / wall_s
        } else {
            0.0
        },
        errors,
        why_null,
    };
    Ok(EvalResult {
        report,
        samples: replay.samples,
        innovations,
    })
}
