//! The closed-loop vision simulation: truth dynamics at 1 kHz, IMU and altimeter at their
//! rates, the software camera rendering real frames at its rate, the chosen detector on each
//! frame, the EKF (camera frames fused at their capture time after the configured latency),
//! the section 7 controller and the mixer, back to the dynamics.
//!
//! Consumes a [`Scenario`] and the models; produces a [`SimResult`]: per-step log rows,
//! metrics and (optionally) camera frames with the detection drawn on them. Deterministic:
//! the same scenario and seed give the same log bit for bit, whatever the thread count.

pub mod batch;
pub mod metrics;
pub mod output;
#[cfg(feature = "parquet")]
pub mod results;
pub mod scenario;
pub mod sweep;

pub use metrics::Metrics;
pub use scenario::{InputSource, Scenario, DEFAULT_SCENARIO, EMBEDDED_SCENARIOS};

use crate::camera::{CameraParams, QuadPose, Renderer, TargetParams, TargetPose};
use crate::control::{
    ControlInput, ControlOutput, Controller, Feedforward, Gains, GainsFile, Setpoint,
};
use crate::detect::{self, Detection, Detector, DetectorConfig, GrayView};
use crate::dynamics::{Airframe, MotorCommand, QuadModel, QuadState, Robot, RobotState};
use crate::estimate::fuse_camera::{ZSIZE, ZU, ZV};
use crate::estimate::{
    CameraMeasurement, CameraModel, CameraModelForm, Ekf, EstimatorParams, TargetFeedforward,
};
use crate::frames::{self, wrap_angle};
use crate::params::{self, ParamError};
use crate::sensors::{SensorParams, Sensors};
use image::{GrayImage, RgbImage};
use nalgebra::{SVector, Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::Serialize;
use std::collections::VecDeque;
use std::time::Instant;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum SimError {
    #[error(transparent)]
    Params(#[from] ParamError),
    #[error("camera: {0}")]
    Render(#[from] crate::camera::RenderError),
    #[error("detector: {0}")]
    Detect(#[from] detect::DetectError),
    #[error("estimator: {0}")]
    Estimate(#[from] crate::estimate::EstimateError),
    #[error("scenario: {0}")]
    Scenario(String),
}

/// Every model a run needs.
#[derive(Debug, Clone)]
pub struct Models {
    pub airframe: Airframe,
    pub sensors: SensorParams,
    pub camera: CameraParams,
    pub target: TargetParams,
    pub gains: GainsFile,
    pub estimator: EstimatorParams,
    pub detector: DetectorConfig,
}

impl Models {
    /// The embedded defaults, replaced by any file the scenario names.
    pub fn for_scenario(s: &Scenario) -> Result<Self, SimError> {
        let m = &s.models;
        let airframe = match s.model_path(&m.airframe) {
            Some(p) => params::load(&p)?,
            None => Airframe::default_model()?,
        };
        let mut sensors: SensorParams = match s.model_path(&m.sensors) {
            Some(p) => params::load(&p)?,
            None => SensorParams::default_model()?,
        };
        if let Some(b) = s.disturbances.gyro_bias_radps {
            sensors.gyro.bias_radps = b;
        }
        if let Some(b) = s.disturbances.accel_bias_mps2 {
            sensors.accel.bias_mps2 = b;
        }
        let mut camera: CameraParams = match s.model_path(&m.camera) {
            Some(p) => params::load(&p)?,
            None => params::load_embedded("camera.toml")?,
        };
        if let Some([w, h]) = s.camera.resolution {
            camera = camera.with_resolution(w, h);
        }
        if !s.camera.noise {
            camera = camera.without_noise();
        }
        let target: TargetParams = match s.model_path(&m.target) {
            Some(p) => params::load(&p)?,
            None => params::load_embedded("target.toml")?,
        };
        let gains = match s.model_path(&m.gains) {
            Some(p) => params::load(&p)?,
            None => GainsFile::default_model()?,
        };
        let estimator = match s.model_path(&m.estimator) {
            Some(p) => params::load(&p)?,
            None => EstimatorParams::load_default()?,
        };
        let detector = match s.model_path(&m.detector) {
            Some(p) => DetectorConfig::load(&p)?,
            None => DetectorConfig::embedded()?,
        };
        Ok(Self {
            airframe,
            sensors,
            camera,
            target,
            gains,
            estimator,
            detector,
        })
    }
}

/// Run options that are not part of the scenario.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Keep every `gif_every`-th camera frame (with overlays) for the GIF; `None` keeps none.
    pub gif_every: Option<usize>,
    /// Longest GIF, frames.
    pub gif_max_frames: usize,
    /// Show a progress bar on stderr.
    pub progress: bool,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            gif_every: None,
            gif_max_frames: 150,
            progress: false,
        }
    }
}

/// One log row, written at every control update (the IMU rate).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct LogRow {
    pub t_s: f64,
    pub quad_ned_m: [f64; 3],
    pub quad_euler_rad: [f64; 3],
    pub robot_ne_m: [f64; 2],
    pub robot_heading_rad: f64,
    /// Truth relative state (crate convention): p (v1), p_dot (v1), phi, theta, psi_rel.
    pub truth_x: [f64; 9],
    /// EKF state and 1-sigma.
    pub est_x: [f64; 9],
    pub est_sigma: [f64; 9],
    pub est_valid: bool,
    pub est_initialized: bool,
    /// NEES of the filter's whole state (9 or 15) against truth (NaN before the first fix).
    pub nees: f64,
    /// Latest camera measurement (NaN when none): centre u, v (px), size (px), heading (rad).
    pub meas: [f64; 4],
    /// Latest camera frame's truth centre, px.
    pub meas_truth_center: [f64; 2],
    /// NIS of the latest tag-centre update (2 dof), NaN if none.
    pub center_nis: f64,
    pub control: ControlOutput,
    pub pwm: [f64; 4],
    pub saturated: bool,
    pub height_setpoint_m: f64,
}

/// What a run produced.
#[derive(Debug, Clone)]
pub struct SimResult {
    pub scenario: Scenario,
    pub metrics: Metrics,
    pub log: Vec<LogRow>,
    pub gif: Vec<RgbImage>,
    pub gains: Gains,
    /// Wall time of every detector call, us.
    pub detect_us: Vec<f64>,
    /// Wall time of every render, us.
    pub render_us: Vec<f64>,
    /// Estimator rejection counters, `(source, reason, count)`.
    pub rejections: Vec<(String, String, u64)>,
    /// The estimator's consistency record (NEES over every state, NIS per measurement type,
    /// bias estimates against the true biases).
    pub consistency: Consistency,
}

/// Per-sample consistency data of a run, beside the log (one entry per IMU sample after the
/// first fix for the bias rows; one per update for the NIS lists).
#[derive(Debug, Clone, Default)]
pub struct Consistency {
    /// State dimension of the filter (9 or 15).
    pub state_dim: usize,
    /// `(t_s, bias)` rows: estimated gyro / accelerometer bias and their sigma, and the truth.
    pub bias: Vec<BiasRow>,
    /// Centre NIS (2 dof) of every camera update.
    pub nis_camera: Vec<f64>,
    /// NIS (1 dof) of every altimeter update.
    pub nis_altimeter: Vec<f64>,
    /// NIS (1 dof each) of the heading and size parts of every camera update.
    pub nis_heading: Vec<f64>,
    pub nis_size: Vec<f64>,
    /// Per-state `e_i^2 / P_ii` summed over the settled steps, and their count (the NEES's
    /// diagnosis by state, [`crate::estimate::FullState::normalized_errors_sq`]).
    pub nees_by_state_sum: Vec<f64>,
    pub nees_by_state_n: u64,
}

/// Estimated and true IMU biases at one time.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct BiasRow {
    pub t_s: f64,
    pub gyro_est_radps: [f64; 3],
    pub gyro_sigma_radps: [f64; 3],
    pub gyro_true_radps: [f64; 3],
    pub accel_est_mps2: [f64; 3],
    pub accel_sigma_mps2: [f64; 3],
    pub accel_true_mps2: [f64; 3],
}

/// Receives what the simulation produces, for recording (`tagloop record`). Every method
/// has an empty default; the observer cannot change the run (it sees shared references
/// only), so an observed run is bit-identical to an unobserved one. Errors are the
/// observer's to keep (e.g. store the first and check it after each step).
pub trait SimObserver {
    /// Called once before the first step (by [`Sim::run_observed`] and `record`).
    fn start(&mut self, _sim: &Sim) {}
    /// An IMU sample, as the EKF receives it.
    fn imu(&mut self, _sample: &crate::sensors::ImuSample) {}
    /// An altimeter sample (`range_m` is `None` without an echo).
    fn altimeter(&mut self, _sample: &crate::sensors::AltimeterSample) {}
    /// A rendered camera frame at its capture time `t_s`: the image the detector saw
    /// (after any blackout) and the renderer's truth. Not called for the `truth` detector,
    /// which renders nothing.
    fn frame(&mut self, _t_s: f64, _image: &GrayImage, _truth: &crate::camera::FrameTruth) {}
    /// The truth state at `t_s` (called at every IMU sample, before the sample's control
    /// update changes the command): quadrotor and robot.
    fn truth(&mut self, _t_s: f64, _quad: &QuadState, _robot: &Robot) {}
    /// The IMU's true biases and gains at `t_s` (called just before [`SimObserver::truth`]).
    fn imu_errors(&mut self, _t_s: f64, _errors: &crate::sensors::ImuErrors) {}
    /// Whether [`SimObserver::frame`] wants whole frames. When it does not, a frame whose
    /// tag the tracker's ROI predicts is rendered inside the ROI only (the frame callback is
    /// then skipped); the run's figures are the same either way.
    fn wants_frames(&self) -> bool {
        true
    }
    /// What the detector made of the frame captured at `t_s` (called after `frame`, and
    /// also for the `truth` detector).
    fn detection(&mut self, _report: &FrameReport<'_>) {}
    /// A log row, at every control update (the IMU rate), as it is appended to the log.
    fn log(&mut self, _row: &LogRow) {}
}

/// Stops a run whose truth has left any physical range (e.g. a gust of 1e300 N): the
/// metrics of such a run would be meaningless numbers. Limits:
/// [`crate::limits::MAX_TRUTH_POSITION_M`] and [`crate::limits::MAX_TRUTH_SPEED_MPS`].
pub fn check_truth_bounds(q: &crate::dynamics::QuadState, t_s: f64) -> Result<(), SimError> {
    let (p, v) = (q.position_ned().norm(), q.velocity_body().norm());
    let (pmax, vmax) = (
        crate::limits::MAX_TRUTH_POSITION_M,
        crate::limits::MAX_TRUTH_SPEED_MPS,
    );
    if p.is_finite() && v.is_finite() && p <= pmax && v <= vmax {
        return Ok(());
    }
    Err(SimError::Scenario(format!(
        "truth out of bounds at t = {t_s:.3} s: |position| {p:.3e} m (limit {pmax:e}), \
         |velocity| {v:.3e} m/s (limit {vmax:e}); check the scenario's disturbances and models"
    )))
}

/// One frame's detection result, for observers (viewers, `eval --mcap`).
#[derive(Debug, Clone, Copy)]
pub struct FrameReport<'a> {
    /// Capture time, s.
    pub t_s: f64,
    /// The tracked tag, if detected.
    pub detection: Option<&'a Detection>,
    /// The search window the detector was given (`None`: the full frame).
    pub roi: Option<detect::Roi>,
    /// The EKF's predicted measurement before this frame was fused (`(u, v, heading,
    /// size)`, indices [`ZU`], [`ZV`], [`crate::estimate::fuse_camera::ZHEADING`], [`ZSIZE`]);
    /// `None` while the estimate is not valid.
    pub predicted: Option<[f64; 4]>,
    /// The renderer's true tag centre, px (NaN when not visible).
    pub truth_center_px: [f64; 2],
}

/// The EKF's predicted camera measurement, while its estimate is valid.
pub fn predicted_measurement(ekf: &Ekf, model: &CameraModel) -> Option<[f64; 4]> {
    let est = ekf.estimate();
    if !est.valid {
        return None;
    }
    model.predict(&est.x).map(|z| std::array::from_fn(|i| z[i]))
}

/// The observer that ignores everything ([`Sim::step`]).
pub struct NoObserver;
impl SimObserver for NoObserver {
    fn wants_frames(&self) -> bool {
        false
    }
}

/// Forwards everything to two observers (e.g. `record --mcap`).
pub struct Tee<'a>(pub &'a mut dyn SimObserver, pub &'a mut dyn SimObserver);
impl SimObserver for Tee<'_> {
    fn start(&mut self, sim: &Sim) {
        self.0.start(sim);
        self.1.start(sim);
    }
    fn imu(&mut self, s: &crate::sensors::ImuSample) {
        self.0.imu(s);
        self.1.imu(s);
    }
    fn altimeter(&mut self, s: &crate::sensors::AltimeterSample) {
        self.0.altimeter(s);
        self.1.altimeter(s);
    }
    fn frame(&mut self, t_s: f64, image: &GrayImage, truth: &crate::camera::FrameTruth) {
        self.0.frame(t_s, image, truth);
        self.1.frame(t_s, image, truth);
    }
    fn truth(&mut self, t_s: f64, quad: &QuadState, robot: &Robot) {
        self.0.truth(t_s, quad, robot);
        self.1.truth(t_s, quad, robot);
    }
    fn detection(&mut self, r: &FrameReport<'_>) {
        self.0.detection(r);
        self.1.detection(r);
    }
    fn log(&mut self, row: &LogRow) {
        self.0.log(row);
        self.1.log(row);
    }
    fn imu_errors(&mut self, t_s: f64, e: &crate::sensors::ImuErrors) {
        self.0.imu_errors(t_s, e);
        self.1.imu_errors(t_s, e);
    }
    fn wants_frames(&self) -> bool {
        self.0.wants_frames() || self.1.wants_frames()
    }
}

/// A camera frame's result waiting for its delivery time.
#[derive(Debug, Clone)]
struct Pending {
    arrival_s: f64,
    capture_s: f64,
    detection: Option<Detection>,
}

/// The truth relative state in the EKF's layout (crate convention).
pub fn truth_relative(q: &QuadState, r: &RobotState, plate_height_m: f64) -> SVector<f64, 9> {
    let psi = q.x[crate::dynamics::PSI];
    let rz = frames::vehicle1_from_vehicle(psi);
    let tag = Vector3::new(r.north_m, r.east_m, -plate_height_m);
    let p = rz * (q.position_ned() - tag);
    let (sh, ch) = r.heading_rad.sin_cos();
    let v_robot = Vector3::new(r.speed_mps * ch, r.speed_mps * sh, 0.0);
    let v = rz * (q.velocity_ned() - v_robot);
    SVector::<f64, 9>::from_column_slice(&[
        p.x,
        p.y,
        p.z,
        v.x,
        v.y,
        v.z,
        q.x[crate::dynamics::PHI],
        q.x[crate::dynamics::THETA],
        wrap_angle(psi - r.heading_rad),
    ])
}

/// The truth of every state of a filter (the nine relative states, then the IMU's gyro and
/// accelerometer biases), in the layout of [`crate::estimate::FullState`].
pub fn truth_full(
    rel: &SVector<f64, 9>,
    e: &crate::sensors::ImuErrors,
) -> SVector<f64, { crate::estimate::NX_MAX }> {
    let mut t = SVector::<f64, { crate::estimate::NX_MAX }>::zeros();
    t.fixed_rows_mut::<9>(0).copy_from(rel);
    t.fixed_rows_mut::<3>(crate::estimate::BGX)
        .copy_from(&e.gyro_bias_radps);
    t.fixed_rows_mut::<3>(crate::estimate::BAX)
        .copy_from(&e.accel_bias_mps2);
    t
}

fn quad_pose(q: &QuadState) -> QuadPose {
    let e = q.euler();
    let w = q.rates();
    QuadPose::at(q.position_ned(), [e.x, e.y, e.z]).moving(q.velocity_ned(), [w.x, w.y, w.z])
}

fn target_pose(r: &Robot) -> TargetPose {
    let mut t = TargetPose::at(r.state.north_m, r.state.east_m, r.state.heading_rad);
    t.speed_mps = r.state.speed_mps;
    t.turn_rate_rad_s = r.input.u2;
    t
}

/// The raw-measurement path (the seed's eqs. 42, 43 and Fig. 18): relative position from the
/// latest tag centre and size through the exact camera model, rates by finite differences.
#[derive(Debug, Clone, Default)]
struct RawState {
    last: Option<(f64, Vector3<f64>, f64)>,
    pos: Option<Vector3<f64>>,
    vel: Vector3<f64>,
    eps: Option<f64>,
    eps_rate: f64,
    heading: f64,
}

/// One closed-loop simulation.
pub struct Sim {
    pub scenario: Scenario,
    pub models: Models,
    model: QuadModel,
    quad: QuadState,
    robot: Robot,
    sensors: Sensors,
    ekf: Ekf,
    controller: Controller,
    gains: Gains,
    renderer: Renderer,
    detector: Option<Box<dyn Detector>>,
    /// Exact pixel model, for the ROI prediction.
    pixel_model: CameraModel,
    roi_frames: u64,
    roi_hits: u64,
    rng: ChaCha8Rng,
    cmd: MotorCommand,
    next_cam_s: f64,
    frame_index: u64,
    pending: VecDeque<Pending>,
    image: GrayImage,
    /// The ROI's pixels when only the ROI is rendered.
    window: Vec<u8>,
    detections: Vec<Detection>,
    last_meas: [f64; 4],
    last_truth_center: [f64; 2],
    last_center_nis: f64,
    consistency: Consistency,
    raw: RawState,
    last_rates: Vector3<f64>,
    step_index: u64,
    // Statistics.
    frames: u64,
    detected: u64,
    nan_events: u64,
    detect_us: Vec<f64>,
    render_us: Vec<f64>,
    gif: Vec<RgbImage>,
    log: Vec<LogRow>,
    options: SimOptions,
}

impl Sim {
    pub fn new(scenario: Scenario, models: Models, options: SimOptions) -> Result<Self, SimError> {
        let s = &scenario;
        let model = QuadModel::new(&models.airframe);
        let hover = models.airframe.hover_pwm();
        let quad = QuadState::at_rest(
            Vector3::from(s.quad.start_ned_m),
            s.quad.yaw_deg.to_radians(),
            hover,
        );
        let robot = Robot::new(
            s.robot.trajectory.clone(),
            RobotState {
                north_m: s.robot.start_ne_m[0],
                east_m: s.robot.start_ne_m[1],
                speed_mps: 0.0,
                heading_rad: s.robot.heading_deg.to_radians(),
            },
        );
        let renderer = Renderer::new(&models.camera, &models.target, s.seed)?;
        let camera = *renderer.camera();
        let ekf = Ekf::new(
            &models.estimator,
            &camera,
            models.target.tag_size_m,
            models.target.plate_height_m,
        )?
        .with_plate(models.target.plate_size_m)?;
        let gains = Gains::design(&models.airframe, &models.gains);
        let controller = Controller::new(
            &models.airframe,
            gains,
            camera.k.fx,
            models.target.tag_size_m,
        );
        let detector = match s.detector.name.as_str() {
            "truth" => None,
            name => Some(detect::create(name, &models.detector)?),
        };
        let image = renderer.new_image();
        let pixel_model =
            CameraModel::new(&camera, models.target.tag_size_m, CameraModelForm::Exact);
        Ok(Self {
            pixel_model,
            roi_frames: 0,
            roi_hits: 0,
            model,
            quad,
            robot,
            sensors: Sensors::seeded(models.sensors.clone(), s.seed),
            consistency: Consistency {
                state_dim: ekf.state_dim(),
                ..Default::default()
            },
            ekf,
            controller,
            gains,
            detector,
            rng: ChaCha8Rng::seed_from_u64(s.seed ^ 0x0074_6167_6c6f_6f70),
            cmd: MotorCommand {
                pwm: Vector4::repeat(hover),
                saturated: [false; 4],
            },
            next_cam_s: 0.0,
            frame_index: 0,
            pending: VecDeque::new(),
            image,
            window: Vec::new(),
            renderer,
            detections: Vec::with_capacity(8),
            last_meas: [f64::NAN; 4],
            last_truth_center: [f64::NAN; 2],
            last_center_nis: f64::NAN,
            raw: RawState::default(),
            last_rates: Vector3::zeros(),
            step_index: 0,
            frames: 0,
            detected: 0,
            nan_events: 0,
            detect_us: Vec::new(),
            render_us: Vec::new(),
            gif: Vec::new(),
            log: Vec::new(),
            options,
            scenario,
            models,
        })
    }

    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// The camera the renderer images with (resolved intrinsics and mount).
    pub fn camera(&self) -> &crate::camera::Camera {
        self.renderer.camera()
    }

    /// Whether the run has reached the scenario's duration.
    pub fn finished(&self) -> bool {
        self.step_index >= self.steps_total()
    }

    /// Number of truth steps in the scenario.
    pub fn total_steps(&self) -> u64 {
        self.steps_total()
    }

    pub fn time_s(&self) -> f64 {
        self.step_index as f64 * self.scenario.dt_s
    }

    fn steps_total(&self) -> u64 {
        (self.scenario.duration_s / self.scenario.dt_s).round() as u64
    }

    /// Runs to the end of the scenario.
    pub fn run(self) -> Result<SimResult, SimError> {
        self.run_observed(&mut NoObserver)
    }

    /// [`Sim::run`], reporting everything to `obs`.
    pub fn run_observed(mut self, obs: &mut dyn SimObserver) -> Result<SimResult, SimError> {
        let total = self.steps_total();
        let bar = if self.options.progress {
            let b = indicatif::ProgressBar::new(total);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{prefix} [{bar:40}] {percent:>3}% sim {msg} eta {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            b.set_prefix(self.scenario.name.clone());
            Some(b)
        } else {
            None
        };
        obs.start(&self);
        let wall = Instant::now();
        while self.step_index < total {
            self.step_observed(obs)?;
            if let Some(b) = &bar {
                if self.step_index.is_multiple_of(500) {
                    b.set_position(self.step_index);
                    b.set_message(format!("{:.1} s", self.time_s()));
                }
            }
        }
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        let wall_s = wall.elapsed().as_secs_f64();
        let mut metrics = metrics::compute(
            &self.scenario,
            &self.log,
            self.frames,
            self.detected,
            self.nan_events,
            wall_s,
        );
        metrics.roi_hit_rate =
            (self.roi_frames > 0).then(|| self.roi_hits as f64 / self.roi_frames as f64);
        metrics::add_consistency(&mut metrics, &self.scenario, &self.log, &self.consistency);
        let status = self.ekf.status();
        let rejections = status
            .counters
            .rejection_table()
            .into_iter()
            .map(|(s, r, n)| (s.name().to_string(), r.name().to_string(), n))
            .collect();
        Ok(SimResult {
            metrics,
            log: self.log,
            gif: self.gif,
            gains: self.gains,
            detect_us: self.detect_us,
            render_us: self.render_us,
            rejections,
            consistency: self.consistency,
            scenario: self.scenario,
        })
    }

    /// One truth step: sensors due now, camera frames due now, deliveries due now, then the
    /// integration to the next step.
    pub fn step(&mut self) -> Result<(), SimError> {
        self.step_observed(&mut NoObserver)
    }

    /// [`Sim::step`], reporting the step's sensor samples, frames and truth to `obs`.
    pub fn step_observed(&mut self, obs: &mut dyn SimObserver) -> Result<(), SimError> {
        let t = self.time_s();
        let dt = self.scenario.dt_s;
        let dist = self.scenario.disturbance_at(t);

        // Camera frames whose detection has arrived are fused at their capture time.
        while self
            .pending
            .front()
            .is_some_and(|p| p.arrival_s <= t + 1e-12)
        {
            if let Some(p) = self.pending.pop_front() {
                self.deliver(p);
            }
        }
        let plate = crate::sensors::PlateGeometry {
            north_m: self.robot.state.north_m,
            east_m: self.robot.state.east_m,
            heading_rad: self.robot.state.heading_rad,
            height_m: self.models.target.plate_height_m,
            size_m: self.models.target.plate_size_m,
        };
        if let Some(a) = self
            .sensors
            .altimeter(t, &self.quad, Some(&plate), &mut self.rng)
        {
            obs.altimeter(&a);
            if let Some(r) = a.range_m {
                let out = self.ekf.fuse_altimeter(t, r);
                if let Some(p) = out.report().and_then(|r| r.altimeter) {
                    self.consistency.nis_altimeter.push(p.nis);
                }
            }
        }
        if t + 1e-12 >= self.next_cam_s {
            self.next_cam_s += 1.0 / self.scenario.camera.rate_hz;
            self.capture(t, obs)?;
        }
        if let Some(imu) = self
            .sensors
            .imu(t, &self.model, &self.quad, &dist, &mut self.rng)
        {
            obs.imu(&imu);
            obs.imu_errors(t, &self.sensors.imu_errors());
            obs.truth(t, &self.quad, &self.robot);
            let ff = self
                .scenario
                .control
                .feedforward
                .then_some(TargetFeedforward {
                    speed_mps: self.robot.state.speed_mps,
                    accel_mps2: self.robot.input.u1,
                    yaw_rate_radps: self.robot.input.u2,
                });
            if self
                .ekf
                .predict_imu(t, imu.gyro_radps, imu.accel_mps2, ff)
                .is_err()
            {
                self.nan_events += u64::from(
                    !imu.gyro_radps
                        .iter()
                        .chain(imu.accel_mps2.iter())
                        .all(|v| v.is_finite()),
                );
            }
            self.last_rates = self.ekf.filtered_rates_radps().unwrap_or(imu.gyro_radps);
            self.control(t, 1.0 / self.models.sensors.gyro.rate_hz);
            if let Some(row) = self.log.last() {
                obs.log(row);
            }
        }

        // Integrate truth to t + dt.
        self.robot.step(t, dt);
        self.quad = self.model.rk4_step(
            &self.quad,
            &crate::dynamics::StepInput {
                pwm_cmd: self.cmd.pwm,
                disturbance_ned_n: dist,
            },
            dt,
        );
        if !self.quad.is_finite() {
            self.nan_events += 1;
            return Err(SimError::Scenario(format!(
                "truth state became non-finite at t = {t:.3} s"
            )));
        }
        check_truth_bounds(&self.quad, t)?;
        self.step_index += 1;
        Ok(())
    }

    /// Renders (or, for the `truth` detector, projects) the frame captured at `t` and runs the
    /// detector; the result is delivered `latency_s` later.
    fn capture(&mut self, t: f64, obs: &mut dyn SimObserver) -> Result<(), SimError> {
        self.frames += 1;
        let qp = quad_pose(&self.quad);
        let tp = target_pose(&self.robot);
        let blackout = self.scenario.in_blackout(t);
        let tag_id = self.models.target.tag_id;
        let mut found: Option<Detection> = None;
        let gif_due = self.options.gif_every.is_some_and(|every| {
            (self.frame_index as usize).is_multiple_of(every.max(1))
                && self.gif.len() < self.options.gif_max_frames
        });
        let mut frame_roi = None;
        let truth = if self.detector.is_some() {
            let (truth, roi) = self.render_and_detect(t, &qp, &tp, blackout, gif_due, obs)?;
            frame_roi = roi;
            found = self
                .detections
                .iter()
                .find(|d| d.id == tag_id && d.is_finite())
                .cloned();
            truth
        } else {
            let truth = self.renderer.truth(&qp, &tp);
            if truth.visible && !blackout {
                let sigma = self.scenario.detector.truth_noise_px;
                let mut c = truth.corners;
                for corner in c.iter_mut() {
                    for v in corner.iter_mut() {
                        *v += sigma * self.rng.sample::<f64, _>(StandardNormal);
                    }
                }
                let k = self.renderer.camera().k;
                found = Some(Detection::from_corners(
                    tag_id,
                    c,
                    None,
                    f64::INFINITY,
                    (k.width, k.height),
                    self.models.detector.border_px,
                ));
            }
            truth
        };
        self.last_truth_center = truth.center;
        obs.detection(&FrameReport {
            t_s: t,
            detection: found.as_ref(),
            roi: frame_roi,
            predicted: predicted_measurement(&self.ekf, &self.pixel_model),
            truth_center_px: truth.center,
        });
        if found.is_some() {
            self.detected += 1;
        }
        if gif_due && self.detector.is_some() {
            self.gif
                .push(output::overlay(&self.image, found.as_ref(), &truth, t));
        }
        self.frame_index += 1;
        self.pending.push_back(Pending {
            arrival_s: t + self.scenario.camera.latency_s,
            capture_s: t,
            detection: found,
        });
        Ok(())
    }

    /// Renders the frame into `self.image`, or a black one during a blackout (the tag's
    /// truth either way).
    fn render_full(
        &mut self,
        qp: &QuadPose,
        tp: &TargetPose,
        blackout: bool,
    ) -> Result<crate::camera::FrameTruth, SimError> {
        let t0 = Instant::now();
        let truth = if blackout {
            if !qp.is_finite() || !tp.is_finite() {
                return Err(crate::camera::RenderError::NonFinitePose.into());
            }
            self.image.fill(0);
            self.renderer.truth(qp, tp)
        } else {
            self.renderer
                .render_into(qp, tp, self.frame_index, &mut self.image)?
        };
        self.render_us.push(t0.elapsed().as_secs_f64() * 1e6);
        Ok(truth)
    }

    /// The detector's view of the frame captured at `t`, into `self.detections`. With a
    /// predicted ROI and nobody asking for the whole frame (observer, GIF), only the ROI is
    /// rendered (bit-identical to the same pixels of the full frame) and searched; the full
    /// frame is rendered when that search misses, for the detector's full-frame fallback.
    fn render_and_detect(
        &mut self,
        t: f64,
        qp: &QuadPose,
        tp: &TargetPose,
        blackout: bool,
        gif_due: bool,
        obs: &mut dyn SimObserver,
    ) -> Result<(crate::camera::FrameTruth, Option<detect::Roi>), SimError> {
        let roi = if self.scenario.detector.roi {
            predicted_roi(&self.ekf, &self.pixel_model)
        } else {
            None
        };
        let full_size = (self.renderer.width(), self.renderer.height());
        let window = roi
            .and_then(|r| r.clamp(full_size.0, full_size.1))
            .filter(|_| !gif_due && !obs.wants_frames());
        let Some(win) = window else {
            let truth = self.render_full(qp, tp, blackout)?;
            obs.frame(t, &self.image, &truth);
            if let Some(det) = self.detector.as_mut() {
                let before = det.stats();
                let t0 = Instant::now();
                det.detect_into(&GrayView::from_gray(&self.image), roi, &mut self.detections)?;
                if roi.is_some() {
                    self.roi_frames += 1;
                    self.roi_hits += u64::from(det.stats().roi_fallbacks == before.roi_fallbacks);
                }
                self.detect_us.push(t0.elapsed().as_secs_f64() * 1e6);
            }
            return Ok((truth, roi));
        };
        let t0 = Instant::now();
        self.window
            .resize(win.width as usize * win.height as usize, 0);
        let truth = if blackout {
            self.window.fill(0);
            self.renderer.truth(qp, tp)
        } else {
            let w = crate::camera::Window {
                x: win.x,
                y: win.y,
                width: win.width,
                height: win.height,
            };
            self.renderer
                .render_window_into(qp, tp, self.frame_index, w, &mut self.window)?
        };
        let mut render_us = t0.elapsed().as_secs_f64() * 1e6;
        let Some(det) = self.detector.as_mut() else {
            return Ok((truth, roi));
        };
        let t0 = Instant::now();
        let view = GrayView::new(&self.window, win.width, win.height, win.width)?;
        det.detect_window(
            &detect::WindowView::new(view, win, full_size)?,
            &mut self.detections,
        )?;
        self.roi_frames += 1;
        let mut detect_us = t0.elapsed().as_secs_f64() * 1e6;
        if self.detections.is_empty() {
            self.render_full(qp, tp, blackout)?;
            render_us += self.render_us.pop().unwrap_or(0.0);
            let t1 = Instant::now();
            if let Some(det) = self.detector.as_mut() {
                det.detect_fallback(&GrayView::from_gray(&self.image), &mut self.detections)?;
            }
            detect_us += t1.elapsed().as_secs_f64() * 1e6;
        } else {
            self.roi_hits += 1;
        }
        self.render_us.push(render_us);
        self.detect_us.push(detect_us);
        Ok((truth, roi))
    }

    fn deliver(&mut self, p: Pending) {
        let Some(d) = p.detection else {
            return;
        };
        self.last_meas = [d.center[0], d.center[1], d.size_px, d.heading_rad];
        let outcome = self
            .ekf
            .fuse_camera(p.capture_s, &CameraMeasurement::from_detection(&d));
        self.last_center_nis = outcome
            .report()
            .and_then(|r| r.center)
            .map(|c| c.nis)
            .unwrap_or(f64::NAN);
        if self.last_center_nis.is_finite() {
            self.consistency.nis_camera.push(self.last_center_nis);
        }
        if let Some(r) = outcome.report() {
            let c = &mut self.consistency;
            c.nis_heading.extend(r.heading.map(|h| h.nis));
            c.nis_size.extend(r.size.map(|h| h.nis));
        }
        self.update_raw(p.capture_s, &d);
    }

    /// Raw relative position from one detection: the ray through the centre, rotated to the
    /// vehicle-1 frame with the current attitude estimate, scaled by the height `f S / eps_s`.
    fn update_raw(&mut self, t: f64, d: &Detection) {
        let cam = self.renderer.camera();
        let est = self.ekf.estimate();
        let (phi, theta) = (est.roll_rad(), est.pitch_rad());
        let ray_c = cam.ray_camera(d.center[0], d.center[1]);
        let ray_v1 = frames::body_from_vehicle1(phi, theta).transpose()
            * (cam.camera_from_body.transpose() * ray_c);
        let fs = self.controller.fs_pxm();
        let eps = d.size_px;
        if !(eps > 0.0 && ray_v1.z > 1e-3 && eps.is_finite()) {
            return;
        }
        let h = fs / eps;
        let p = -ray_v1 * (h / ray_v1.z);
        // First-order low-pass on the finite differences (20 rad/s) keeps the derivative usable.
        if let Some((t0, p0, e0)) = self.raw.last {
            let dt = (t - t0).max(1e-3);
            let a = 1.0 - (-20.0 * dt).exp();
            self.raw.vel += ((p - p0) / dt - self.raw.vel) * a;
            self.raw.eps_rate += ((eps - e0) / dt - self.raw.eps_rate) * a;
        }
        self.raw.last = Some((t, p, eps));
        self.raw.pos = Some(p);
        self.raw.eps = Some(eps);
        self.raw.heading = d.heading_rad;
    }

    fn control(&mut self, t: f64, dt: f64) {
        let s = &self.scenario;
        let plate = self.models.target.plate_height_m;
        let truth = truth_relative(&self.quad, &self.robot.state, plate);
        let est = self.ekf.estimate();
        let status = self.ekf.status();
        let fs = self.controller.fs_pxm();
        let c = &s.control;

        let (phi, theta) = match c.attitude_source {
            InputSource::Truth => (truth[6], truth[7]),
            _ => (est.roll_rad(), est.pitch_rad()),
        };
        // Relative position and velocity.
        let (mut pos, mut vel) = match c.position_source {
            InputSource::Truth => (
                truth.fixed_rows::<3>(0).into_owned(),
                truth.fixed_rows::<3>(3).into_owned(),
            ),
            InputSource::Raw => (self.raw.pos.unwrap_or_default(), self.raw.vel),
            InputSource::Ekf => (est.position_m(), est.velocity_mps()),
        };
        let have_fix = match c.position_source {
            InputSource::Truth => true,
            InputSource::Raw => self.raw.pos.is_some(),
            InputSource::Ekf => est.valid,
        };
        if !have_fix {
            // No usable fix: hold position (no horizontal error), keep damping the velocity
            // the estimator still predicts from the IMU.
            pos.x = 0.0;
            pos.y = 0.0;
            if !status.initialized && c.position_source == InputSource::Ekf {
                vel = Vector3::zeros();
            }
        }
        let (eps, eps_rate) = match c.altitude_source {
            InputSource::Truth => (fs / -truth[2], fs * truth[5] / (truth[2] * truth[2])),
            InputSource::Raw => (self.raw.eps.unwrap_or(f64::NAN), self.raw.eps_rate),
            InputSource::Ekf => {
                let pz = est.position_m().z;
                (fs / -pz, fs * est.velocity_mps().z / (pz * pz))
            }
        };
        let psi_rel = match c.heading_source {
            InputSource::Truth => truth[8],
            InputSource::Raw => -self.raw.heading,
            InputSource::Ekf => est.psi_rel_rad(),
        };
        let feedforward = c.feedforward.then(|| {
            Feedforward::from_robot(
                self.robot.state.speed_mps,
                self.robot.input.u1,
                self.robot.input.u2,
                psi_rel,
            )
        });
        // The estimated external acceleration (a gust's force, measured by the
        // accelerometer) is cancelled like a target acceleration: u = m'' - a_ext + PID.
        let external = (c.position_source == InputSource::Ekf && have_fix)
            .then(|| self.ekf.external_accel_v1_mps2())
            .flatten();
        let feedforward = match (feedforward, external) {
            (ff, Some(a)) => {
                let mut ff = ff.unwrap_or_default();
                ff.accel_v1_mps2 -= a;
                Some(ff)
            }
            (ff, None) => ff,
        };
        let inp = ControlInput {
            rel_pos_m: pos,
            rel_vel_mps: vel,
            phi_rad: phi,
            theta_rad: theta,
            psi_rel_rad: if have_fix { psi_rel } else { 0.0 },
            rates_radps: self.last_rates,
            eps_s_px: eps,
            eps_s_rate_pxps: eps_rate,
            feedforward,
        };
        let sp = Setpoint {
            height_m: s.height_setpoint(t),
            offset_m: [0.0, 0.0],
        };
        let initialized = status.initialized || c.position_source != InputSource::Ekf;
        let out = if initialized {
            self.controller
                .update(&inp, &sp, dt, self.cmd.any_saturated())
        } else {
            // Before the first fix: level, hover thrust.
            ControlOutput {
                wrench: [self.model.mass_kg * self.model.gravity_mps2, 0.0, 0.0, 0.0],
                ..Default::default()
            }
        };
        if out.held {
            self.nan_events += 1;
        }
        self.cmd = self.model.mixer.pwm_for(&Controller::wrench(&out));

        let est_x: [f64; 9] = std::array::from_fn(|i| est.x[i]);
        let est_sigma: [f64; 9] = std::array::from_fn(|i| est.sigma(i));
        let errors = self.sensors.imu_errors();
        let nees = if status.initialized {
            est.full
                .nees(&truth_full(&truth, &errors))
                .unwrap_or(f64::NAN)
        } else {
            f64::NAN
        };
        if nees.is_finite() && t >= self.scenario.settle_s {
            let by_state = est.full.normalized_errors_sq(&truth_full(&truth, &errors));
            let c = &mut self.consistency;
            c.nees_by_state_sum.resize(c.state_dim, 0.0);
            for (sum, v) in c.nees_by_state_sum.iter_mut().zip(by_state) {
                *sum += v;
            }
            c.nees_by_state_n += 1;
        }
        if let (true, Some(b)) = (status.initialized, est.imu_bias) {
            self.consistency.bias.push(BiasRow {
                t_s: t,
                gyro_est_radps: b.gyro_radps.into(),
                gyro_sigma_radps: b.gyro_sigma_radps.into(),
                gyro_true_radps: errors.gyro_bias_radps.into(),
                accel_est_mps2: b.accel_mps2.into(),
                accel_sigma_mps2: b.accel_sigma_mps2.into(),
                accel_true_mps2: errors.accel_bias_mps2.into(),
            });
        }
        if status.initialized && !est_x.iter().all(|v| v.is_finite()) {
            self.nan_events += 1;
        }
        let e = self.quad.euler();
        self.log.push(LogRow {
            t_s: t,
            quad_ned_m: self.quad.position_ned().into(),
            quad_euler_rad: [e.x, e.y, e.z],
            robot_ne_m: [self.robot.state.north_m, self.robot.state.east_m],
            robot_heading_rad: self.robot.state.heading_rad,
            truth_x: std::array::from_fn(|i| truth[i]),
            est_x,
            est_sigma,
            est_valid: est.valid,
            est_initialized: status.initialized,
            nees,
            meas: self.last_meas,
            meas_truth_center: self.last_truth_center,
            center_nis: self.last_center_nis,
            control: out,
            pwm: self.cmd.pwm.into(),
            saturated: self.cmd.any_saturated(),
            height_setpoint_m: sp.height_m,
        });
        self.last_center_nis = f64::NAN;
    }
}

/// The detector's search window for the next frame: the EKF's predicted tag centre with its
/// covariance `C P C^T` (C = the exact pixel model's Jacobian), a 3-sigma box grown by the
/// predicted tag size. `None` (search the full frame) while the estimate is not valid.
pub fn predicted_roi(ekf: &Ekf, model: &CameraModel) -> Option<detect::Roi> {
    let est = ekf.estimate();
    if !est.valid {
        return None;
    }
    let (z, c) = model.predict_with_jacobian(&est.x, 1e-4, 1e-5)?;
    let cuv = c.fixed_rows::<2>(ZU).into_owned();
    let cov = cuv * est.p * cuv.transpose();
    let k = &model.camera.k;
    const { assert!(ZV == ZU + 1) };
    crate::pipeline::roi::roi_from_prediction(
        [z[ZU], z[ZV]],
        [[cov[(0, 0)], cov[(0, 1)]], [cov[(1, 0)], cov[(1, 1)]]],
        z[ZSIZE],
        k.width,
        k.height,
    )
    .ok()
}

/// Builds and runs one simulation.
pub fn run(scenario: Scenario, options: SimOptions) -> Result<SimResult, SimError> {
    let models = Models::for_scenario(&scenario)?;
    Sim::new(scenario, models, options)?.run()
}
