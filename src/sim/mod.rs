//! The closed-loop vision simulation: truth dynamics at 1 kHz, IMU and altimeter at their
//! rates, the software camera rendering real frames at its rate, the chosen detector on each
//! frame, the EKF (camera frames fused at their capture time after the configured latency),
//! the section 7 controller and the mixer, back to the dynamics.
//!
//! Consumes a [`Scenario`] and the models; produces a [`SimResult`]: per-step log rows,
//! metrics and (optionally) camera frames with the detection drawn on them. Deterministic:
//! the same scenario and seed give the same log bit for bit, whatever the thread count.

pub mod batch;
mod command;
#[cfg(feature = "parquet")]
pub mod envelope;
use command::RawState;
mod frame;
pub mod landing;
pub mod latency_sweep;
mod log;
pub mod metrics;
mod observe;
pub mod output;
#[cfg(feature = "parquet")]
pub mod results;
pub mod sweep;
pub mod threaded;

pub use crate::models::Models;
/// Scenarios are crate-level configuration ([`crate::scenario`]); re-exported here.
pub use crate::scenario;
pub use log::{BiasRow, Consistency, LogRow};
pub use metrics::Metrics;
pub use observe::{DetectorView, FrameScene, NoObserver, SimObserver, Tee};
pub use scenario::{InputSource, Scenario, DEFAULT_SCENARIO, EMBEDDED_SCENARIOS};
pub use threaded::{StageExec, StageJob};

pub use crate::chain::{sim_truth as truth_relative, truth_full, FrameReport};

use crate::camera::{QuadPose, Renderer, TargetPose};
use crate::chain::{self, Chain, FrameResult, SAME_TIME_S};
use crate::control::{
    AltitudeCommand, ControlInput, ControlOutput, Controller, Gains, RelativeFix, Setpoint,
    VisionController,
};
use crate::detect::{self, Detection, Detector, DetectorKind, Tracker, TruthDetector};
use crate::dynamics::{MotorCommand, QuadModel, QuadState, Robot, RobotState};
use crate::estimate::{self as est_idx, Ekf, TargetFeedforward};
use crate::pixels;
use crate::sensors::Sensors;
use frame::{FrameWorker, Vision};
use image::RgbImage;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use std::time::Instant;

use crate::chain::ChainError;

/// Run options that are not part of the scenario.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Keep every `gif_every`-th camera frame (with overlays) for the GIF; `None` keeps none.
    pub gif_every: Option<usize>,
    /// Longest GIF, frames.
    pub gif_max_frames: usize,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Ends the run early, at the next step, once set (SIGINT, SIGTERM); the result then
    /// covers the simulated time so far.
    pub stop: crate::interrupt::StopFlag,
    /// Where the run's AprilTag detector takes its family's decoding table: a batch hands
    /// every run clones of one value, so the table is built once (results do not depend on
    /// it).
    pub detector_tables: crate::detect::apriltag::FamilyTables,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            gif_every: None,
            gif_max_frames: 150,
            progress: false,
            stop: crate::interrupt::StopFlag::never(),
            detector_tables: crate::detect::apriltag::FamilyTables::new(),
        }
    }
}

/// What a run produced.
#[derive(Debug, Clone)]
pub struct SimResult {
    /// The scenario that was run.
    pub scenario: Scenario,
    /// The run's summary metrics.
    pub metrics: Metrics,
    /// One row per control update.
    pub log: Vec<LogRow>,
    /// Camera frames with overlays kept for the GIF ([`SimOptions::gif_every`]).
    pub gif: Vec<RgbImage>,
    /// The controller gains designed for the airframe.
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
    /// A landing run's record: touchdown, supervisor phases, plate.
    pub landing: Option<landing::LandingRun>,
}

/// Stops a run whose truth has left any physical range (e.g. a gust of 1e300 N): the
/// metrics of such a run would be meaningless numbers. Limits:
/// [`crate::limits::MAX_TRUTH_POSITION_M`] and [`crate::limits::MAX_TRUTH_SPEED_MPS`].
pub fn check_truth_bounds(q: &crate::dynamics::QuadState, t_s: f64) -> Result<(), ChainError> {
    let (p, v) = (q.position_ned().norm(), q.velocity_body().norm());
    let (pmax, vmax) = (
        crate::limits::MAX_TRUTH_POSITION_M,
        crate::limits::MAX_TRUTH_SPEED_MPS,
    );
    if p.is_finite() && v.is_finite() && p <= pmax && v <= vmax {
        return Ok(());
    }
    Err(ChainError::Scenario(format!(
        "truth out of bounds at t = {t_s:.3} s: |position| {p:.3e} m (limit {pmax:e}), \
         |velocity| {v:.3e} m/s (limit {vmax:e}); check the scenario's disturbances and models"
    )))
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

/// The truth: quadrotor and robot dynamics, the IMU and altimeter, and the run's random
/// source (sensors, truth-detector noise).
struct Plant {
    model: QuadModel,
    quad: QuadState,
    robot: Robot,
    sensors: Sensors,
    rng: ChaCha8Rng,
    step_index: u64,
    /// The mean wind and its turbulence (their own random stream).
    wind: crate::dynamics::wind::Wind,
}

/// The software camera: the renderer, the frame clock and the frames in flight to the
/// estimator (its frame buffers travel with the tracker, [`Vision`]).
struct CameraStage {
    /// Shared: observers render whole frames with it ([`FrameScene`]).
    renderer: std::sync::Arc<Renderer>,
    next_cam_s: f64,
    frame_index: u64,
    frames: u64,
    last_truth_center: [f64; 2],
    render_us: Vec<f64>,
    gif: Vec<RgbImage>,
}

/// Where the tracker and its frame buffers are.
enum VisionSlot {
    /// On the sim thread.
    Home(Box<Vision>),
    /// On the [`FrameWorker`], tracking the frame captured at `capture_s`, whose result is
    /// due at `arrival_s`.
    Away { capture_s: f64, arrival_s: f64 },
}

/// The estimator and what the log records of its updates.
struct Fusion {
    /// The filter and the frames in flight to it.
    chain: Chain,
    consistency: Consistency,
    last_meas: [f64; 4],
    last_center_nis: f64,
    raw: RawState,
    last_rates: Vector3<f64>,
    /// Re-initialisations from a camera frame after the first (reacquired or forced).
    reinits: u64,
}

/// One closed-loop simulation, its fields grouped by stage: plant (truth and sensors) ->
/// camera (render) -> tracker (track) -> fusion (fuse) -> command -> plant.
pub struct Sim {
    /// The scenario being run.
    pub scenario: Scenario,
    /// The models the run was built from.
    pub models: Models,
    plant: Plant,
    camera: CameraStage,
    /// The tracker (track) and the frame buffers it reads.
    vision: VisionSlot,
    detect_us: Vec<f64>,
    fusion: Fusion,
    command: VisionController,
    gains: Gains,
    nan: metrics::NanCauses,
    log: Vec<LogRow>,
    options: SimOptions,
    /// Where the detect / estimate / control work runs and what sim time it takes
    /// ([`threaded`]); `None`: inline, in zero sim time.
    exec: Option<Box<dyn StageExec>>,
    /// Sim time the current frame's detection is ready, s.
    detect_done_s: f64,
    /// Sim time the current IMU sample's latest stage (prediction, then control) finished, s.
    imu_path_done_s: f64,
    /// The command the plant flies (the latest one whose computation has finished).
    plant_cmd: MotorCommand,
    /// Commands still being computed, with the sim time each reaches the plant.
    cmd_queue: VecDeque<(f64, MotorCommand)>,
    /// A landing scenario's touchdown check and record ([`landing`]).
    landing: Option<landing::LandingRun>,
}

impl Sim {
    /// A simulation of `scenario` with `models`, the quadrotor at rest at the scenario's start;
    /// fails when the camera, estimator or detector cannot be built from them.
    pub fn new(
        scenario: Scenario,
        models: Models,
        options: SimOptions,
    ) -> Result<Self, ChainError> {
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
        let renderer = std::sync::Arc::new(Renderer::new(&models.camera, &models.target, s.seed)?);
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
        let tag_id = models.target.tag_id;
        let detector: Box<dyn Detector> = match s.detector.name {
            DetectorKind::Truth => Box::new(TruthDetector::new(
                tag_id,
                s.detector.truth_noise_px,
                (camera.k.width, camera.k.height),
                models.detector.border_px,
            )),
            kind => {
                detect::create_with_tables(kind.name(), &models.detector, &options.detector_tables)?
            }
        };
        let image = renderer.new_image();
        Ok(Self {
            plant: Plant {
                sensors: Sensors::seeded(models.sensors.clone(), s.seed),
                rng: ChaCha8Rng::seed_from_u64(s.seed ^ 0x0074_6167_6c6f_6f70),
                wind: crate::dynamics::wind::Wind::new(
                    s.wind,
                    s.seed ^ 0x0077_696e_6421,
                    -s.quad.start_ned_m[2],
                ),
                model,
                quad,
                robot,
                step_index: 0,
            },
            camera: CameraStage {
                renderer,
                next_cam_s: 0.0,
                frame_index: 0,
                frames: 0,
                last_truth_center: [f64::NAN; 2],
                render_us: Vec::new(),
                gif: Vec::new(),
            },
            vision: VisionSlot::Home(Box::new(Vision {
                tracker: chain::tracker_for_target(
                    detector,
                    &models.target.tags(),
                    tag_id,
                    s.detector.roi,
                ),
                image,
                window: Vec::new(),
            })),
            detect_us: Vec::new(),
            fusion: Fusion {
                consistency: Consistency {
                    state_dim: ekf.state_dim(),
                    ..Default::default()
                },
                chain: Chain::new(ekf, s.camera.delayed_fusion),
                last_meas: [f64::NAN; 4],
                last_center_nis: f64::NAN,
                raw: RawState::default(),
                last_rates: Vector3::zeros(),
                reinits: 0,
            },
            plant_cmd: *VisionController::new(controller.clone(), &model, hover).command(),
            command: match &s.landing {
                Some(l) => VisionController::new(controller, &model, hover).with_landing(
                    crate::control::landing::Landing::new(l.supervisor, s.quad.height_m),
                ),
                None => VisionController::new(controller, &model, hover),
            },
            landing: s.landing.map(|l| {
                landing::LandingRun::new(
                    l,
                    crate::dynamics::contact::Plate {
                        height_m: models.target.plate_height_m,
                        size_m: models.target.plate_size_m,
                    },
                )
            }),
            gains,
            nan: metrics::NanCauses::default(),
            log: Vec::new(),
            options,
            exec: None,
            detect_done_s: 0.0,
            imu_path_done_s: 0.0,
            cmd_queue: VecDeque::new(),
            scenario,
            models,
        })
    }

    /// Runs the detect / estimate / control work through `exec` (e.g. on their own threads,
    /// [`threaded::ThreadedExec`]) instead of inline.
    pub fn with_stage_exec(mut self, exec: Box<dyn StageExec>) -> Self {
        self.exec = Some(exec);
        self
    }

    /// The controller gains designed for the airframe.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// The camera the renderer images with (resolved intrinsics and mount).
    pub fn camera(&self) -> &crate::camera::Camera {
        self.camera.renderer.camera()
    }

    /// The tracking stage (its active plate tag, switches and counters).
    pub fn tracker(&self) -> &Tracker {
        &self.vision().tracker
    }

    /// The tracker and its buffers. Only [`Sim::run_observed`] sends them to the frame
    /// worker, and it takes them back before anything reads them ([`Sim::join_frame`]).
    fn vision(&self) -> &Vision {
        match &self.vision {
            VisionSlot::Home(v) => v,
            VisionSlot::Away { .. } => unreachable!("the tracker is read while on the worker"),
        }
    }

    /// The filter.
    pub fn ekf(&self) -> &Ekf {
        self.fusion.chain.ekf()
    }

    /// The renderer (shared: observers render whole frames with it, [`FrameScene`]).
    pub fn renderer(&self) -> &std::sync::Arc<Renderer> {
        &self.camera.renderer
    }

    /// Whether the run has reached the scenario's duration, or a landing has touched down.
    pub fn finished(&self) -> bool {
        self.plant.step_index >= self.steps_total() || self.touched_down()
    }

    /// A landing run's feet have touched the plate or the ground (the run ends there).
    pub fn touched_down(&self) -> bool {
        self.landing
            .as_ref()
            .is_some_and(|l| l.touchdown().is_some())
    }

    /// A landing run's record (touchdown, phases), if the scenario lands.
    pub fn landing(&self) -> Option<&landing::LandingRun> {
        self.landing.as_ref()
    }

    /// Number of truth steps in the scenario.
    pub fn total_steps(&self) -> u64 {
        self.steps_total()
    }

    /// Sim time reached (truth steps taken times the step), s.
    pub fn time_s(&self) -> f64 {
        self.plant.step_index as f64 * self.scenario.dt_s
    }

    fn steps_total(&self) -> u64 {
        (self.scenario.duration_s / self.scenario.dt_s).round() as u64
    }

    /// Runs to the end of the scenario.
    pub fn run(self) -> Result<SimResult, ChainError> {
        self.run_observed(&mut NoObserver)
    }

    /// [`Sim::run`], reporting everything to `obs`.
    pub fn run_observed(mut self, obs: &mut dyn SimObserver) -> Result<SimResult, ChainError> {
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
        let mut worker = self.frame_worker(obs);
        while self.plant.step_index < total && !self.touched_down() && !self.options.stop.is_set() {
            if let Err(e) = self.step_with(obs, worker.as_mut()) {
                // The frame in flight was captured before the step that failed: a serial
                // run would have stopped at its error first.
                if let Some(w) = worker.as_mut() {
                    self.join_frame(w)?;
                }
                return Err(e);
            }
            if let Some(b) = &bar {
                if self.plant.step_index.is_multiple_of(500) {
                    b.set_position(self.plant.step_index);
                    b.set_message(format!("{:.1} s", self.time_s()));
                }
            }
        }
        if let Some(w) = worker.as_mut() {
            self.join_frame(w)?;
        }
        drop(worker);
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        let wall_s = wall.elapsed().as_secs_f64();
        let track = self.vision().tracker.stats();
        // A landing ends at touchdown: its figures cover the simulated time.
        let stopped = self.plant.step_index < total && self.options.stop.is_set();
        let ran = match self.landing {
            _ if stopped => Scenario {
                duration_s: self.time_s(),
                ..self.scenario.clone()
            },
            Some(_) => Scenario {
                duration_s: self.time_s(),
                ..self.scenario.clone()
            },
            None => self.scenario.clone(),
        };
        let mut metrics = metrics::compute(
            &ran,
            &self.log,
            self.camera.frames,
            track.detected,
            self.nan.total(),
            wall_s,
        );
        metrics.roi_hit_rate = track.roi.hit_rate();
        metrics.nan_causes = self.nan.clone();
        if let Some(l) = &self.landing {
            let attempts = self.command.landing().map_or(0, |s| s.attempts());
            metrics.landing = Some(l.report(attempts, self.fusion.reinits, self.time_s()));
        }
        metrics::add_consistency(
            &mut metrics,
            &self.scenario,
            &self.log,
            &self.fusion.consistency,
        );
        let status = self.fusion.chain.ekf().status();
        let rejections = status
            .counters
            .rejection_table()
            .into_iter()
            .map(|(s, r, n)| (s.name().to_string(), r.name().to_string(), n))
            .collect();
        Ok(SimResult {
            metrics,
            log: self.log,
            gif: self.camera.gif,
            gains: self.gains,
            detect_us: self.detect_us,
            render_us: self.camera.render_us,
            rejections,
            consistency: self.fusion.consistency,
            landing: self.landing,
            scenario: self.scenario,
        })
    }

    /// One truth step: sensors due now, camera frames due now, deliveries due now, then the
    /// integration to the next step.
    pub fn step(&mut self) -> Result<(), ChainError> {
        self.step_observed(&mut NoObserver)
    }

    /// [`Sim::step`], reporting the step's sensor samples, frames and truth to `obs`. One
    /// step reads as the chain: fuse what has arrived (camera results whose latency has
    /// passed, the altimeter), render and track a frame when one is due, predict with the
    /// IMU and command, integrate the truth.
    pub fn step_observed(&mut self, obs: &mut dyn SimObserver) -> Result<(), ChainError> {
        self.step_with(obs, None)
    }

    /// The frame worker of [`Sim::run_observed`], when the overlap is possible and worth it:
    /// the observer does not observe frames, no GIF or stage executor needs them, the frame
    /// is rendered and detected (not the `truth` detector, which draws the plant's random
    /// numbers), the latency leaves a window to overlap, and the run is not already one of
    /// many sharing the cores on rayon's pool (`mc`, sweeps).
    fn frame_worker(&self, obs: &dyn SimObserver) -> Option<FrameWorker> {
        let latency_s = self.scenario.camera.latency_s;
        let eligible = !obs.observes_frames()
            && !obs.wants_frames()
            && self.exec.is_none()
            && self.options.gif_every.is_none()
            && latency_s > 0.0
            && latency_s.is_finite()
            && self.vision().tracker.needs_image()
            && rayon::current_thread_index().is_none()
            && std::thread::available_parallelism().is_ok_and(|n| n.get() > 1);
        eligible
            .then(|| FrameWorker::start(std::sync::Arc::clone(&self.camera.renderer)))
            .flatten()
    }

    /// [`Sim::step_observed`], with the frame's render and track on `worker` when there is
    /// one: handed over at capture, joined when its result is due or before the next
    /// capture (the first reader of the tracker).
    fn step_with(
        &mut self,
        obs: &mut dyn SimObserver,
        mut worker: Option<&mut FrameWorker>,
    ) -> Result<(), ChainError> {
        let t = self.time_s();
        self.join_due_frame(t, worker.as_deref_mut())?;
        self.apply_finished_commands(t);
        self.fuse_arrived(t, obs);
        self.capture_due_frame(t, obs, worker)?;
        let air = self.air_at(t);
        self.imu_and_command(t, &air, obs);
        self.integrate(t, air)
    }

    /// The step's disturbance force, wind and the surfaces under the rotors (motor command
    /// filled in by [`Sim::integrate`]).
    fn air_at(&mut self, t: f64) -> crate::dynamics::StepInput {
        let mut input = crate::dynamics::StepInput {
            disturbance_ned_n: self.scenario.disturbance_at(t),
            ..Default::default()
        };
        let p = &mut self.plant;
        if !p.model.aero.is_full() {
            return input;
        }
        let q = &p.quad;
        input.wind_ned_mps = p.wind.step(self.scenario.dt_s, -q.x[crate::dynamics::PD]);
        let plate = crate::dynamics::contact::Plate {
            height_m: self.models.target.plate_height_m,
            size_m: self.models.target.plate_size_m,
        };
        let e = q.euler();
        let r = crate::frames::vehicle_from_body(e.x, e.y, e.z);
        let hubs = crate::dynamics::quad::rotor_hubs_body_m(p.model.arm_length_m);
        for (i, h) in hubs.iter().enumerate() {
            let hub = q.position_ned() + r * h;
            input.surface_pd_m[i] =
                crate::dynamics::contact::surface_below(hub.x, hub.y, &p.robot.state, &plate).1;
        }
        input
    }

    /// The frame on the worker comes back when its result is due, or before the next
    /// capture (which reads the tracker); otherwise the step waits only for its render (the
    /// renderer's pool is the sim's too).
    fn join_due_frame(
        &mut self,
        t: f64,
        worker: Option<&mut FrameWorker>,
    ) -> Result<(), ChainError> {
        let (Some(w), VisionSlot::Away { arrival_s, .. }) = (worker, &self.vision) else {
            return Ok(());
        };
        if *arrival_s <= t + SAME_TIME_S || t + SAME_TIME_S >= self.camera.next_cam_s {
            self.join_frame(w)
        } else {
            w.wait_rendered();
            Ok(())
        }
    }

    /// The plant flies each command whose computation has finished by `t`.
    fn apply_finished_commands(&mut self, t: f64) {
        while self
            .cmd_queue
            .front()
            .is_some_and(|c| c.0 <= t + SAME_TIME_S)
        {
            if let Some((_, c)) = self.cmd_queue.pop_front() {
                self.plant_cmd = c;
            }
        }
    }

    /// A frame due at `t` is rendered and tracked (on the worker when there is one) and starts
    /// its way to the filter, which it reaches after the camera's latency.
    fn capture_due_frame(
        &mut self,
        t: f64,
        obs: &mut dyn SimObserver,
        worker: Option<&mut FrameWorker>,
    ) -> Result<(), ChainError> {
        if t + SAME_TIME_S < self.camera.next_cam_s {
            return Ok(());
        }
        self.camera.next_cam_s += 1.0 / self.scenario.camera.rate_hz;
        // The frame reaches the detector after exposure and transfer.
        self.detect_done_s = t + self.scenario.camera.latency_s;
        let f = self.frame_input(t, obs);
        match worker {
            // A non-finite pose stays on this thread, which reports it.
            Some(w) if f.quad.is_finite() && f.target.is_finite() => self.launch_frame(w, f),
            _ => {
                let detection = self.render_and_track(f, obs)?;
                let r = FrameResult::of_tracker(
                    &self.vision().tracker,
                    t,
                    self.detect_done_s,
                    detection,
                );
                self.fusion.chain.on_frame(r);
            }
        }
        Ok(())
    }

    /// The IMU sample due at `t`: the filter's prediction, the controller and the log row.
    fn imu_and_command(
        &mut self,
        t: f64,
        air: &crate::dynamics::StepInput,
        obs: &mut dyn SimObserver,
    ) {
        // What the accelerometer feels beyond the nominal thrust: gusts, drag, ground effect.
        let dist = self.plant.model.external_force_ned(&self.plant.quad, air);
        let Some(imu) = self.plant.sensors.imu(
            t,
            &self.plant.model,
            &self.plant.quad,
            &dist,
            &mut self.plant.rng,
        ) else {
            return;
        };
        obs.imu(&imu);
        obs.imu_errors(t, &self.plant.sensors.imu_errors());
        obs.truth(t, &self.plant.quad, &self.plant.robot);
        self.fuse_imu(t, &imu);
        self.command(t, 1.0 / self.models.sensors.gyro.rate_hz);
        if let Some(row) = self.log.last() {
            obs.log(row);
        }
    }

    /// The robot's communicated motion (section 7.6), when the scenario feeds it forward.
    fn target_feedforward(&self) -> Option<TargetFeedforward> {
        let r = &self.plant.robot;
        self.scenario
            .control
            .feedforward
            .then_some(TargetFeedforward {
                speed_mps: r.state.speed_mps,
                accel_mps2: r.input.u1,
                yaw_rate_radps: r.input.u2,
            })
    }

    /// Camera frames whose detection has arrived are fused at their capture time; then the
    /// altimeter's sample, if one is due.
    fn fuse_arrived(&mut self, t: f64, obs: &mut dyn SimObserver) {
        while let Some(p) = self.fusion.chain.next_arrived(t) {
            self.deliver(t, p);
        }
        let robot = &self.plant.robot.state;
        let plate = crate::sensors::PlateGeometry {
            north_m: robot.north_m,
            east_m: robot.east_m,
            heading_rad: robot.heading_rad,
            height_m: self.models.target.plate_height_m,
            size_m: self.models.target.plate_size_m,
        };
        if let Some(a) =
            self.plant
                .sensors
                .altimeter(t, &self.plant.quad, Some(&plate), &mut self.plant.rng)
        {
            obs.altimeter(&a);
            if let Some(r) = a.range_m {
                let chain = &mut self.fusion.chain;
                let (out, _) =
                    threaded::exec_stage(&mut self.exec, StageJob::FuseAltimeter, t, || {
                        chain.on_altimeter(t, r)
                    });
                if let Some(p) = out.report().and_then(|r| r.altimeter) {
                    self.fusion.consistency.altimeter.record(&p);
                }
            }
        }
    }

    /// The IMU sample: the filter's prediction and the filtered rates for the controller.
    fn fuse_imu(&mut self, t: f64, imu: &crate::sensors::ImuSample) {
        let ff = self.target_feedforward();
        let chain = &mut self.fusion.chain;
        let (predicted, done_s) =
            threaded::exec_stage(&mut self.exec, StageJob::Predict, t, || {
                chain.on_imu(t, imu.gyro_radps, imu.accel_mps2, ff)
            });
        self.imu_path_done_s = done_s;
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        if predicted.is_err() && !(finite(&imu.gyro_radps) && finite(&imu.accel_mps2)) {
            let what = || format!("gyro {:?} accel {:?}", imu.gyro_radps, imu.accel_mps2);
            self.nan.record(metrics::NanCause::Imu, t, what);
        }
        self.fusion.last_rates = self
            .fusion
            .chain
            .ekf()
            .filtered_rates_radps()
            .unwrap_or(imu.gyro_radps);
    }

    /// Integrates the truth to `t + dt` under the last command.
    fn integrate(&mut self, t: f64, air: crate::dynamics::StepInput) -> Result<(), ChainError> {
        let dt = self.scenario.dt_s;
        let p = &mut self.plant;
        p.robot.step(t, dt);
        p.quad = p.model.rk4_step(
            &p.quad,
            &crate::dynamics::StepInput {
                pwm_cmd: self.plant_cmd.pwm,
                ..air
            },
            dt,
        );
        if !p.quad.is_finite() {
            self.nan.record(metrics::NanCause::Truth, t, String::new);
            return Err(ChainError::Scenario(format!(
                "truth state became non-finite at t = {t:.3} s"
            )));
        }
        check_truth_bounds(&p.quad, t)?;
        p.step_index += 1;
        if let Some(l) = &mut self.landing {
            l.check(t + dt, &p.quad, &p.robot.state);
        }
        Ok(())
    }

    /// Fuses an arrived frame's detection (at step `t`) at its capture time, or at its
    /// arrival without delayed fusion.
    fn deliver(&mut self, t: f64, p: FrameResult) {
        let stamp_s = self.fusion.chain.fusion_stamp_s(&p);
        let Some(d) = &p.detection else {
            return;
        };
        let f = &mut self.fusion;
        f.last_meas = [d.center[0], d.center[1], d.size_px, d.heading_rad];
        let chain = &mut f.chain;
        let (outcome, _) = threaded::exec_stage(
            &mut self.exec,
            StageJob::FuseCamera {
                capture_s: p.capture_s,
            },
            t,
            || chain.fuse_frame(&p),
        );
        let Some(outcome) = outcome else {
            return;
        };
        if let crate::estimate::FuseOutcome::Initialized(k) = outcome {
            f.reinits += u64::from(k != crate::estimate::InitKind::First);
        }
        f.last_center_nis = outcome
            .report()
            .and_then(|r| r.center)
            .map(|c| c.nis)
            .unwrap_or(f64::NAN);
        if f.last_center_nis.is_finite() {
            f.consistency.nis_camera.push(f.last_center_nis);
        }
        if let Some(r) = outcome.report() {
            let c = &mut f.consistency;
            c.nis_heading.extend(r.heading.map(|h| h.nis));
            c.nis_size.extend(r.size.map(|h| h.nis));
        }
        self.update_raw(stamp_s, d);
    }
}

/// Builds and runs one simulation.
pub fn run(scenario: Scenario, options: SimOptions) -> Result<SimResult, ChainError> {
    let models = Models::for_scenario(&scenario)?;
    Sim::new(scenario, models, options)?.run()
}
