//! `tagloop eval`: replays a recorded sequence through a detector and the EKF, driven only
//! by the recorded IMU and altimeter (no simulator), and scores the estimate against the
//! recorded ground truth.
//!
//! ## Replay order
//! The IMU and altimeter streams are merged by timestamp (an IMU sample before an altimeter
//! sample with the same stamp, so the altimeter is never "in the future" of the filter). A
//! camera frame captured at `t` is detected and fused at its capture time `t` once the
//! streams have been replayed up to `t + latency` (delayed fusion in [`Ekf::fuse_camera`];
//! `latency = 0` by default). An IMU gap (listed by the reader in `errors`) is simply
//! propagated over with the last sample held: the filter coasts.
//!
//! ## Metrics
//! - `detection_rate` = frames with the tag detected / frames read (decoded).
//! - `pixel_rms_px`: RMS of the Euclidean distance between the detected centre and the
//!   `tags.csv` centre, over detected frames whose truth row is visible.
//! - `pos_rmse_*`, `att_rmse_rad`, `nees_mean`: at every IMU sample after the filter's first
//!   fix at which ground truth and target exist, against the relative state computed like
//!   [`crate::sim::truth_relative`] (attitude: roll and pitch, as the simulator's metrics).
//!   `est.tum` / `gt.tum` hold exactly these samples, so `evo_ape tum gt.tum est.tum`
//!   reproduces `pos_rmse_m`.
//! - `fps` = frames read / wall time of the replay (decoding, detection and filtering).

use super::format::s_from_ns;
use super::read::Problem;
use super::tum::{write_tum, RelativePose, TumPose};
use super::{for_each_frame_in_order, DatasetError, Sequence};
use crate::detect::{self, DetectError, Detection, DetectorConfig, GrayView};
use crate::estimate::{CameraMeasurement, Ekf, EstimateError, EstimatorParams, TargetFeedforward};
use crate::frames;
use crate::plot::{self, Band, Panel, Series, COLORS};
use nalgebra::{SVector, Vector3};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum EvalError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("detector: {0}")]
    Detect(#[from] DetectError),
    #[error("estimator: {0}")]
    Estimate(#[from] EstimateError),
    #[error("parameters: {0}")]
    Params(#[from] crate::params::ParamError),
    #[error("plot: {0}")]
    Plot(#[from] crate::plot::PlotError),
    #[error("eval: {0}")]
    Invalid(String),
}

/// Evaluation settings.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// `apriltag` or `opencv`.
    pub detector: String,
    /// Tag edge, m; default `dataset.yaml`'s.
    pub tag_size_m: Option<f64>,
    /// Tag plane height above ground, m; default `dataset.yaml`'s.
    pub plate_height_m: Option<f64>,
    /// Camera processing latency: a frame is fused (at its capture time) after the IMU has
    /// been replayed this far past it, s.
    pub latency_s: f64,
    /// Feed the target's recorded motion (`target0`: speed, u1, u2) to the filter as the
    /// section 7.6 feedforward, as the simulator does.
    pub feedforward: bool,
    /// Frames decoded ahead in parallel.
    pub decode_window: usize,
    /// Search the EKF's predicted region first (as the sim does), the full frame on a miss.
    pub roi: bool,
    /// Id of the tracked tag; default `dataset.yaml`'s (else 0).
    pub tag_id: Option<u32>,
}

/// Sees every decoded frame with what the detector made of it (`eval --mcap`).
pub trait EvalObserver {
    /// Called once, with the opened sequence, before the first frame.
    fn start(&mut self, _seq: &Sequence) {}
    fn frame(
        &mut self,
        _t_ns: u64,
        _image: &image::GrayImage,
        _report: &crate::sim::FrameReport<'_>,
    ) {
    }
}

/// The observer that ignores everything.
pub struct NoEvalObserver;
impl EvalObserver for NoEvalObserver {}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            detector: "apriltag".into(),
            tag_size_m: None,
            plate_height_m: None,
            latency_s: 0.0,
            feedforward: true,
            decode_window: 8,
            roi: true,
            tag_id: None,
        }
    }
}

/// The `--json` report (exactly these keys; `null` where a metric has no data).
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub frames: usize,
    pub frames_read: usize,
    pub frames_skipped: usize,
    pub detections: usize,
    pub detection_rate: Option<f64>,
    pub pixel_rms_px: Option<f64>,
    pub pos_rmse_m: Option<f64>,
    pub pos_rmse_xy_m: Option<f64>,
    pub pos_rmse_z_m: Option<f64>,
    pub att_rmse_rad: Option<f64>,
    pub nees_mean: Option<f64>,
    pub fps: f64,
    pub errors: Vec<Problem>,
}

/// One scored filter sample (at an IMU time, after the first fix).
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub t_ns: u64,
    pub est_x: [f64; 9],
    pub est_sigma: [f64; 9],
    /// Truth relative state (p v1, v v1, phi, theta, psi_rel) when ground truth and target
    /// exist at this time.
    pub truth_x: Option<[f64; 9]>,
    pub nees: Option<f64>,
}

/// NIS of one fused camera frame.
#[derive(Debug, Clone, Copy)]
pub struct Innovation {
    pub t_ns: u64,
    /// Tag-centre NIS (2 dof).
    pub center_nis: Option<f64>,
    /// Joint NIS of every part of the frame and its dimension.
    pub camera_nis: Option<(f64, usize)>,
}

/// Everything an evaluation produced.
#[derive(Debug, Clone)]
pub struct EvalResult {
    pub report: EvalReport,
    pub samples: Vec<Sample>,
    pub innovations: Vec<Innovation>,
}

/// The truth relative state at `t_ns` (as [`crate::sim::truth_relative`]).
pub fn truth_state(seq: &Sequence, t_ns: u64) -> Option<[f64; 9]> {
    let gt = seq.ground_truth_at(t_ns)?;
    let tg = seq.target_at(t_ns)?;
    let rel = RelativePose::from_truth(&gt, &tg);
    let psi = gt.euler_rad()[2];
    let (sh, ch) = tg.psi_rad.sin_cos();
    let v_robot = Vector3::new(tg.speed_mps * ch, tg.speed_mps * sh, 0.0);
    let v = frames::vehicle1_from_vehicle(psi) * (Vector3::from(gt.velocity_mps) - v_robot);
    Some([
        rel.p_m[0],
        rel.p_m[1],
        rel.p_m[2],
        v.x,
        v.y,
        v.z,
        rel.phi_rad,
        rel.theta_rad,
        rel.psi_rel_rad,
    ])
}

/// The merged IMU / altimeter replay.
struct Replay<'a> {
    seq: &'a Sequence,
    ekf: Ekf,
    imu_i: usize,
    alt_i: usize,
    feedforward: bool,
    samples: Vec<Sample>,
}

impl Replay<'_> {
    /// Replays every IMU and altimeter sample with a timestamp `<= until_ns`.
    fn advance(&mut self, until_ns: u64) {
        let alt = self.seq.altimeter.as_deref().unwrap_or(&[]);
        loop {
            let ti = self.seq.imu.get(self.imu_i).map(|r| r.t_ns);
            let ta = alt.get(self.alt_i).map(|r| r.t_ns);
            let imu_next = match (ti, ta) {
                (Some(i), Some(a)) => i <= a,
                (Some(_), None) => true,
                (None, Some(_)) => false,
                (None, None) => return,
            };
            if imu_next {
                let r = self.seq.imu[self.imu_i];
                if r.t_ns > until_ns {
                    return;
                }
                self.imu_i += 1;
                self.imu(&r);
            } else {
                let r = alt[self.alt_i];
                if r.t_ns > until_ns {
                    return;
                }
                self.alt_i += 1;
                self.ekf.fuse_altimeter(s_from_ns(r.t_ns), r.range_m);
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
        let _ = self.ekf.predict_imu(
            s_from_ns(r.t_ns),
            Vector3::from(r.gyro_radps),
            Vector3::from(r.accel_mps2),
            ff,
        );
        if !self.ekf.status().initialized {
            return;
        }
        let est = self.ekf.estimate();
        let truth_x = truth_state(self.seq, r.t_ns);
        let nees = truth_x.and_then(|t| {
            crate::estimate::ekf::nees(&SVector::<f64, 9>::from(t), &est.x, &est.p)
                .filter(|v| v.is_finite())
        });
        self.samples.push(Sample {
            t_ns: r.t_ns,
            est_x: std::array::from_fn(|i| est.x[i]),
            est_sigma: std::array::from_fn(|i| est.sigma(i)),
            truth_x,
            nees,
        });
    }
}

fn rms(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x * x;
        n += 1;
    }
    (n > 0).then(|| (s / n as f64).sqrt())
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
    if !(opts.latency_s.is_finite() && opts.latency_s >= 0.0) {
        return Err(EvalError::Invalid(format!(
            "latency must be >= 0 s, got {}",
            opts.latency_s
        )));
    }
    let latency_ns = (opts.latency_s * 1e9).round() as u64;
    let camera = seq.camera.camera();
    let params = EstimatorParams::load_default()?;
    let ekf = Ekf::new(&params, &camera, tag_size_m, plate_height_m)?;
    let mut detector = detect::create(&opts.detector, &DetectorConfig::embedded()?)?;
    let pixel_model = crate::estimate::CameraModel::new(
        &camera,
        tag_size_m,
        crate::estimate::CameraModelForm::Exact,
    );

    let mut replay = Replay {
        seq,
        ekf,
        imu_i: 0,
        alt_i: 0,
        feedforward: opts.feedforward,
        samples: Vec::with_capacity(seq.imu.len()),
    };
    let mut errors = seq.problems.clone();
    let mut innovations = Vec::new();
    let mut dets: Vec<Detection> = Vec::with_capacity(8);
    let (mut frames_read, mut decode_failures, mut detections) = (0usize, 0usize, 0usize);
    let mut pixel_err2: Vec<f64> = Vec::new();

    obs.start(seq);
    let wall = Instant::now();
    for_each_frame_in_order::<EvalError, _>(seq, opts.decode_window, |i, img| {
        let frame = &seq.frames[i];
        replay.advance(frame.t_ns.saturating_add(latency_ns));
        let img = match img {
            Ok(img) => img,
            Err(p) => {
                errors.push(p);
                decode_failures += 1;
                return Ok(());
            }
        };
        frames_read += 1;
        let roi = if opts.roi {
            crate::sim::predicted_roi(&replay.ekf, &pixel_model)
        } else {
            None
        };
        if let Err(e) = detector.detect_into(&GrayView::from_gray(&img), roi, &mut dets) {
            errors.push(Problem {
                file: frame.file.clone(),
                line: None,
                reason: format!("detector failed: {e}"),
            });
            return Ok(());
        }
        let found = dets.iter().find(|d| d.id == tag_id && d.is_finite());
        let truth_center_px = seq
            .tags_at(frame.t_ns)
            .iter()
            .find(|t| t.id == tag_id && t.visible)
            .map(|t| t.center_px)
            .unwrap_or([f64::NAN; 2]);
        obs.frame(
            frame.t_ns,
            &img,
            &crate::sim::FrameReport {
                t_s: s_from_ns(frame.t_ns),
                detection: found,
                roi,
                predicted: crate::sim::predicted_measurement(&replay.ekf, &pixel_model),
                truth_center_px,
            },
        );
        let Some(d) = found else {
            return Ok(());
        };
        detections += 1;
        if let Some(t) = seq
            .tags_at(frame.t_ns)
            .iter()
            .find(|t| t.id == tag_id && t.visible)
        {
            let e = (d.center[0] - t.center_px[0]).hypot(d.center[1] - t.center_px[1]);
            pixel_err2.push(e);
        }
        let out = replay
            .ekf
            .fuse_camera(s_from_ns(frame.t_ns), &CameraMeasurement::from_detection(d));
        if let Some(r) = out.report() {
            innovations.push(Innovation {
                t_ns: frame.t_ns,
                center_nis: r.center.map(|c| c.nis),
                camera_nis: r.camera_nis,
            });
        }
        Ok(())
    })?;
    replay.advance(u64::MAX);
    let wall_s = wall.elapsed().as_secs_f64();

    let scored: Vec<(&Sample, [f64; 9])> = replay
        .samples
        .iter()
        .filter_map(|s| s.truth_x.map(|t| (s, t)))
        .collect();
    let d = |s: &Sample, t: &[f64; 9], k: usize| s.est_x[k] - t[k];
    let nees: Vec<f64> = replay.samples.iter().filter_map(|s| s.nees).collect();
    let report = EvalReport {
        frames: seq.frames_listed(),
        frames_read,
        frames_skipped: seq.skipped_frames.len() + decode_failures,
        detections,
        detection_rate: (frames_read > 0).then(|| detections as f64 / frames_read as f64),
        pixel_rms_px: rms(pixel_err2.into_iter()),
        pos_rmse_m: rms(scored
            .iter()
            .map(|(s, t)| (0..3).map(|k| d(s, t, k).powi(2)).sum::<f64>().sqrt())),
        pos_rmse_xy_m: rms(scored.iter().map(|(s, t)| d(s, t, 0).hypot(d(s, t, 1)))),
        pos_rmse_z_m: rms(scored.iter().map(|(s, t)| d(s, t, 2))),
        att_rmse_rad: rms(scored
            .iter()
            .flat_map(|(s, t)| [d(s, t, 6), frames::wrap_angle(d(s, t, 7))])),
        nees_mean: (!nees.is_empty()).then(|| nees.iter().sum::<f64>() / nees.len() as f64),
        fps: if wall_s > 0.0 {
            frames_read as f64 / wall_s
        } else {
            0.0
        },
        errors,
    };
    Ok(EvalResult {
        report,
        samples: replay.samples,
        innovations,
    })
}

fn pose(t_ns: u64, x: &[f64; 9]) -> TumPose {
    RelativePose {
        t_ns,
        p_m: [x[0], x[1], x[2]],
        phi_rad: x[6],
        theta_rad: x[7],
        psi_rel_rad: x[8],
    }
    .to_tum()
}

/// Files written by [`write_outputs`].
#[derive(Debug, Clone, Serialize)]
pub struct OutputFiles {
    pub est_tum: PathBuf,
    /// Absent without ground truth.
    pub gt_tum: Option<PathBuf>,
    pub plots: Vec<PathBuf>,
}

/// Writes `est.tum`, `gt.tum` (the scored samples; with no ground truth, `est.tum` holds
/// every estimate and no `gt.tum` is written), `estimate.png` (estimate with 3-sigma band
/// vs truth) and `innovations.png` (camera NIS) into `dir`.
pub fn write_outputs(r: &EvalResult, dir: &Path) -> Result<OutputFiles, EvalError> {
    std::fs::create_dir_all(dir).map_err(|source| DatasetError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let with_truth: Vec<&Sample> = r.samples.iter().filter(|s| s.truth_x.is_some()).collect();
    let est_tum = dir.join("est.tum");
    let mut gt_tum = None;
    if with_truth.is_empty() {
        let est: Vec<TumPose> = r.samples.iter().map(|s| pose(s.t_ns, &s.est_x)).collect();
        write_tum(&est_tum, &est)?;
    } else {
        let est: Vec<TumPose> = with_truth.iter().map(|s| pose(s.t_ns, &s.est_x)).collect();
        let gt: Vec<TumPose> = with_truth
            .iter()
            .filter_map(|s| s.truth_x.map(|t| pose(s.t_ns, &t)))
            .collect();
        write_tum(&est_tum, &est)?;
        let p = dir.join("gt.tum");
        write_tum(&p, &gt)?;
        gt_tum = Some(p);
    }

    let t0 = r.samples.first().map(|s| s.t_ns).unwrap_or(0);
    let ts = |t_ns: u64| s_from_ns(t_ns.saturating_sub(t0));
    const LABELS: [&str; 9] = [
        "p_x [m]",
        "p_y [m]",
        "p_z [m]",
        "v_x [m/s]",
        "v_y [m/s]",
        "v_z [m/s]",
        "phi [rad]",
        "theta [rad]",
        "psi_rel [rad]",
    ];
    let panels: Vec<Panel> = [0usize, 1, 2, 6, 7, 8]
        .iter()
        .map(|&k| Panel {
            y_label: LABELS[k],
            series: vec![
                Series {
                    name: "estimate",
                    points: r.samples.iter().map(|s| (ts(s.t_ns), s.est_x[k])).collect(),
                    color: COLORS[0],
                },
                Series {
                    name: "truth",
                    points: r
                        .samples
                        .iter()
                        .filter_map(|s| s.truth_x.map(|t| (ts(s.t_ns), t[k])))
                        .collect(),
                    color: COLORS[1],
                },
            ],
            bands: vec![Band {
                points: r
                    .samples
                    .iter()
                    .map(|s| {
                        let (x, sd) = (s.est_x[k], 3.0 * s.est_sigma[k]);
                        (ts(s.t_ns), x - sd, x + sd)
                    })
                    .collect(),
                color: COLORS[0],
            }],
        })
        .collect();
    let est_png = dir.join("estimate.png");
    plot::panels(
        &est_png,
        "EKF estimate (+-3 sigma) vs truth, relative to the tag",
        "t [s]",
        &panels,
    )?;
    let nis_png = dir.join("innovations.png");
    let center: Vec<(f64, f64)> = r
        .innovations
        .iter()
        .filter_map(|i| i.center_nis.map(|n| (ts(i.t_ns), n)))
        .collect();
    let joint: Vec<(f64, f64)> = r
        .innovations
        .iter()
        .filter_map(|i| i.camera_nis.map(|(n, _)| (ts(i.t_ns), n)))
        .collect();
    let nees: Vec<(f64, f64)> = r
        .samples
        .iter()
        .filter_map(|s| s.nees.map(|n| (ts(s.t_ns), n)))
        .collect();
    plot::panels(
        &nis_png,
        "Camera innovations (NIS) and NEES",
        "t [s]",
        &[
            Panel {
                y_label: "centre NIS (2 dof)",
                series: vec![Series {
                    name: "centre NIS",
                    points: center,
                    color: COLORS[0],
                }],
                bands: vec![],
            },
            Panel {
                y_label: "camera NIS (all parts)",
                series: vec![Series {
                    name: "camera NIS",
                    points: joint,
                    color: COLORS[2],
                }],
                bands: vec![],
            },
            Panel {
                y_label: "NEES (9 dof)",
                series: vec![Series {
                    name: "NEES",
                    points: nees,
                    color: COLORS[3],
                }],
                bands: vec![],
            },
        ],
    )?;
    Ok(OutputFiles {
        est_tum,
        gt_tum,
        plots: vec![est_png, nis_png],
    })
}
