//! The concrete pipeline stages: the software camera as a frame source, the tag detector
//! (with ROI tracking), the EKF and the section 7 controller with the mixer.
//!
//! - [`RenderSource`]: a kinematic truth trajectory ([`Trajectory`]: hover with a slow sway,
//!   or the quadrotor following a robot on a circle) rendered by [`Renderer`] into a reused
//!   image pool ([`ImagePool`]); each frame also carries the IMU samples of the frame
//!   interval, synthesised from the same trajectory and read through the sensors model's
//!   gains, biases and seeded noise (exact with `noise` off), and the robot's feedforward.
//!   Frame `k`'s truth time is `k / rate_hz` whatever the mode, so every mode sees the same
//!   images.
//! - [`DetectStage`]: the [`Tracker`] (the sim's and eval's too); with ROI tracking on, it
//!   searches the region the estimate stage last wrote into the shared [`SharedRoi`] (full
//!   frame when there is none; the detector itself falls back to the full frame on a miss)
//!   and reports the hit rate.
//! - [`EstimateStage`]: [`Ekf`] predicted with the frame's IMU samples and fused with the
//!   detection at the frame's capture time; then writes [`Ekf::predicted_roi`] for the next
//!   frame.
//! - [`ControlStage`]: the [`VisionController`] on [`ControlInput::from_estimate`] (as the
//!   closed-loop sim with the EKF as source): the PWM [`Command`] is the pipeline's output.
//!
//! The stage objects are the sim's; these are thin adapters that move them onto threads.
//!
//! The trajectory is open loop: commands are not fed back into the truth (the closed-loop
//! sim in [`crate::sim`] does that); the pipeline measures the latency of the same work.

use super::roi::RoiStats;
use super::stage::{FrameRequest, Source, Stage, StageError, StageSummary, Stamped};
use crate::camera::{FrameTruth, Renderer};
use crate::chain::{self, Chain, ChainError};
use crate::control::{ControlInput, Controller, RelativeFix, Setpoint, VisionController};
use crate::detect::{self, Detection, Detector, DetectorKind, GrayView, Tracker};
use crate::dynamics::QuadModel;
use crate::estimate::{Ekf, Estimate, TargetFeedforward};
use crate::models::Models;
use crate::scenario::Scenario;
use crate::sensors::SensorParams;
use crossbeam_channel::{unbounded, Receiver, Sender};
use image::GrayImage;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::{Arc, Mutex};

mod pool;
mod trajectory;
pub use crate::sensors::ImuSample;
pub use pool::{ImagePool, PooledImage};
pub use trajectory::{Trajectory, TruthSample};

/// The detector's next search regions (one per plate tag), written by the estimate stage,
/// read by the detector.
pub type SharedRoi = Arc<Mutex<chain::PredictedRois>>;

// ---------------------------------------------------------------------------------------
// Messages.

/// What the source hands the detector.
#[derive(Debug)]
pub struct CameraFrame {
    /// Truth (capture) time, s.
    pub t_s: f64,
    /// The grey image, in a buffer that returns to the source's pool on drop.
    pub image: PooledImage,
    /// IMU samples since the previous frame, up to and including `t_s`.
    pub imu: Vec<ImuSample>,
    /// The robot's communicated motion at `t_s` (section 7.6).
    pub feedforward: TargetFeedforward,
    /// The tag's true image geometry at `t_s` (not visible when unknown).
    pub truth: FrameTruth,
}

/// One frame's IMU samples, sent by [`ImuTap`] straight to the estimator.
#[derive(Debug, Clone)]
pub struct ImuBatch {
    /// The frame's sequence number.
    pub seq: u64,
    /// The robot's communicated motion at the frame's time (section 7.6).
    pub feedforward: TargetFeedforward,
    /// The frame's IMU samples (the same as its [`CameraFrame::imu`]).
    pub samples: Vec<ImuSample>,
}

/// Wraps a camera source so that each frame's IMU samples also go straight to the
/// estimator, the way a real IMU streams beside the camera: in paced runs the estimator
/// then predicts through them while the detector works on the frame
/// ([`EstimateStage::warm`]), not after it; and the samples of a frame dropped before the
/// estimator still reach it. The frames themselves are unchanged.
pub struct ImuTap<S> {
    inner: S,
    tx: Sender<ImuBatch>,
}

impl<S: Source<Out = CameraFrame>> ImuTap<S> {
    /// Tap `source` and connect it to `estimate`.
    pub fn new(source: S, estimate: &mut EstimateStage) -> Self {
        let (tx, rx) = unbounded();
        estimate.set_imu_feed(rx);
        Self { inner: source, tx }
    }

    /// The wrapped source.
    pub fn inner(&self) -> &S {
        &self.inner
    }
}

impl<S: Source<Out = CameraFrame>> Source for ImuTap<S> {
    type Out = CameraFrame;
    type Feedback = S::Feedback;
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn next_frame(&mut self, req: FrameRequest) -> Result<Option<CameraFrame>, StageError> {
        let f = self.inner.next_frame(req)?;
        if let Some(f) = &f {
            // The estimator may have finished (shutdown); then nobody needs the samples.
            let _ = self.tx.send(ImuBatch {
                seq: req.seq,
                feedforward: f.feedforward,
                samples: f.imu.clone(),
            });
        }
        Ok(f)
    }
    fn feedback(&mut self, cmd: Stamped<S::Feedback>) {
        self.inner.feedback(cmd);
    }
}

/// What the detector hands the estimator (the image has gone back to the pool).
#[derive(Debug, Clone)]
pub struct DetectedFrame {
    /// Truth (capture) time of the frame, s.
    pub t_s: f64,
    /// The target tag, if found.
    pub detection: Option<Detection>,
    /// The plate's other tags seen in the frame (fused with `detection` as one set).
    pub companions: Vec<Detection>,
    /// IMU samples since the previous frame, up to and including `t_s`.
    pub imu: Vec<ImuSample>,
    /// The robot's communicated motion at `t_s` (section 7.6).
    pub feedforward: TargetFeedforward,
    /// The tag's true image geometry at `t_s`.
    pub truth: FrameTruth,
    /// The search region used (`None` = full frame).
    pub roi: Option<detect::Roi>,
}

/// What the estimator hands the controller.
#[derive(Debug, Clone, Copy)]
pub struct EstimatedFrame {
    /// Capture time of the frame the estimate is for, s.
    pub t_s: f64,
    /// The filter's estimate after this frame's update.
    pub estimate: Estimate,
    /// Whether the filter has initialised (the estimate is usable).
    pub initialized: bool,
    /// Body rates for the controller, rad/s: the filter's low-pass rates (eqs. (46)-(48)),
    /// else the frame's last gyro sample (zero without one).
    pub rates_radps: Vector3<f64>,
    /// The robot's communicated motion at `t_s` (section 7.6).
    pub feedforward: TargetFeedforward,
    /// Whether this frame's detection was fused.
    pub fused: bool,
    /// The filter's estimated external acceleration (vehicle-1, m/s^2), which the control
    /// stage cancels as the sim's controller does; `None` for `beard9`.
    pub external_accel_v1_mps2: Option<nalgebra::Vector2<f64>>,
}

/// The pipeline's output: the motor command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Capture time of the frame the command answers, s.
    pub t_s: f64,
    /// PWM command of each motor, clamped to `[0, 1]`.
    pub pwm: [f64; 4],
    /// Whether any motor's command was clamped.
    pub saturated: bool,
    /// The controller held its last output (non-finite input).
    pub held: bool,
}

// ---------------------------------------------------------------------------------------
// Source.

/// The software camera on a [`Trajectory`].
pub struct RenderSource {
    renderer: Renderer,
    trajectory: Trajectory,
    pool: ImagePool,
    rate_hz: f64,
    imu_rate_hz: f64,
    gravity_mps2: f64,
    /// Index of the next IMU sample (`t = i / imu_rate_hz`).
    next_imu: i64,
    /// The IMU's error model and its noise generator (`None`: exact samples).
    imu_errors: Option<(SensorParams, ChaCha8Rng)>,
}

impl RenderSource {
    /// A source rendering `trajectory` at `rate_hz` with exact IMU samples at `imu_rate_hz`
    /// (from 0.1 s before the first frame); fails on a rate out of range.
    pub fn new(
        renderer: Renderer,
        trajectory: Trajectory,
        rate_hz: f64,
        imu_rate_hz: f64,
        gravity_mps2: f64,
    ) -> Result<Self, ChainError> {
        let (lo, hi) = crate::limits::RATE_RANGE_HZ;
        // Each frame holds imu_rate / rate IMU samples: a tiny rate would allocate terabytes.
        if !(rate_hz.is_finite()
            && (lo..=hi).contains(&rate_hz)
            && imu_rate_hz.is_finite()
            && imu_rate_hz > 0.0
            && imu_rate_hz <= 1e5)
        {
            return Err(ChainError::Config(format!(
                "camera rate {rate_hz} Hz must be in [{lo}, {hi}] Hz and IMU rate {imu_rate_hz} Hz in (0, 100000]"
            )));
        }
        let pool = ImagePool::new(renderer.width(), renderer.height());
        Ok(Self {
            renderer,
            trajectory,
            pool,
            rate_hz,
            imu_rate_hz,
            gravity_mps2,
            // 0.1 s of IMU before the first frame starts the filter.
            next_imu: -(0.1 * imu_rate_hz).ceil() as i64,
            imu_errors: None,
        })
    }

    /// Read the IMU through `sensors`' gains, biases and seeded white noise (section 5.1)
    /// instead of exactly.
    pub(crate) fn with_imu_errors(mut self, sensors: SensorParams, seed: u64) -> Self {
        self.imu_errors = Some((sensors, ChaCha8Rng::seed_from_u64(seed)));
        self
    }

    /// The pool the rendered frames' buffers come from.
    pub fn pool(&self) -> &ImagePool {
        &self.pool
    }

    /// The frame at sequence number `seq` (truth time `seq / rate_hz`).
    pub fn frame(&mut self, seq: u64) -> Result<CameraFrame, StageError> {
        let t_s = seq as f64 / self.rate_hz;
        let g = self.gravity_mps2;
        let mut imu = Vec::with_capacity((self.imu_rate_hz / self.rate_hz).ceil() as usize + 4);
        loop {
            let ti = self.next_imu as f64 / self.imu_rate_hz;
            if ti > t_s + 1e-12 {
                break;
            }
            let exact = self.trajectory.imu(ti, g);
            imu.push(match &mut self.imu_errors {
                Some((params, rng)) => crate::sensors::measure_imu(
                    params,
                    ti,
                    &exact.gyro_radps,
                    &exact.accel_mps2,
                    rng,
                ),
                None => exact,
            });
            self.next_imu += 1;
        }
        let s = self.trajectory.sample(t_s, g);
        let mut image = self.pool.take();
        let truth = self
            .renderer
            .render_into(&s.quad, &s.target, seq, &mut image)
            .map_err(StageError::new)?;
        Ok(CameraFrame {
            t_s,
            image,
            imu,
            feedforward: TargetFeedforward {
                speed_mps: s.target.speed_mps,
                accel_mps2: s.robot_u1_mps2,
                yaw_rate_radps: s.robot_u2_radps,
            },
            truth,
        })
    }
}

/// The [`Source`] impl of a camera-frame source (the renderer, a recorded sequence, an image
/// directory), written once: `camera_frame_source!(Type, "name", |source, seq| next)` with
/// `next: Result<Option<CameraFrame>, StageError>` the frame `seq`.
macro_rules! camera_frame_source {
    ($ty:ty, $name:literal, |$src:ident, $seq:ident| $next:expr) => {
        impl $crate::pipeline::Source for $ty {
            type Out = $crate::pipeline::stages::CameraFrame;
            type Feedback = $crate::pipeline::stages::Command;
            fn name(&self) -> &'static str {
                $name
            }
            fn next_frame(
                &mut self,
                req: $crate::pipeline::FrameRequest,
            ) -> Result<Option<Self::Out>, $crate::pipeline::StageError> {
                let ($src, $seq) = (self, req.seq);
                $next
            }
        }
    };
}
pub(crate) use camera_frame_source;

camera_frame_source!(RenderSource, "render", |s, seq| s.frame(seq).map(Some));

// ---------------------------------------------------------------------------------------
// Detect.

/// The tag detector with ROI tracking.
pub struct DetectStage {
    tracker: Tracker,
    roi: SharedRoi,
}

impl DetectStage {
    /// Whether the detector can search `width x height` frames (see
    /// [`Detector::check_input`]); sources check their frame size once, up front.
    pub(crate) fn check_frame_size(
        &self,
        width: u32,
        height: u32,
    ) -> Result<(), crate::detect::DetectError> {
        self.tracker.detector().check_input(width, height)
    }

    /// A tracker for the plate `tags` (the main tag `tag_id` first; see
    /// [`chain::tracker_for_target`]); with `use_roi` it searches the region last written
    /// to `roi`.
    pub fn new(
        detector: Box<dyn Detector>,
        tags: &[crate::camera::PlateTag],
        tag_id: u32,
        roi: SharedRoi,
        use_roi: bool,
    ) -> Self {
        Self {
            tracker: chain::tracker_for_target(detector, tags, tag_id, use_roi),
            roi,
        }
    }

    /// The plate's other tags seen in the last frame (see [`Tracker::companions`]).
    pub fn companions(&self) -> &[Detection] {
        self.tracker.companions()
    }

    /// Hand-overs between the plate's tags so far (see [`Tracker::tag_switches`]).
    pub fn tag_switches(&self) -> u64 {
        self.tracker.tag_switches()
    }

    /// The plate tag the tracker follows (`None`: a single-tag target).
    pub fn active_tag(&self) -> Option<crate::camera::PlateTag> {
        self.tracker.active_tag()
    }

    /// The tracker's ROI search and hit counts so far.
    pub fn roi_stats(&self) -> RoiStats {
        self.tracker.stats().roi
    }

    /// Detect in one image (the stage's work, also usable outside a pipeline).
    pub fn detect(
        &mut self,
        image: &GrayImage,
    ) -> Result<(Option<Detection>, Option<detect::Roi>), StageError> {
        let roi = match self.roi.lock() {
            Ok(r) => r.frame_roi(&self.tracker),
            Err(_) => return Err(StageError::new("ROI lock poisoned")),
        };
        let found = self
            .tracker
            .track(&GrayView::from_gray(image), roi)
            .map_err(StageError::new)?;
        Ok((found, roi))
    }
}

impl Stage for DetectStage {
    type In = CameraFrame;
    type Out = DetectedFrame;
    fn name(&self) -> &'static str {
        self.tracker.detector().name()
    }
    fn process(&mut self, f: Stamped<CameraFrame>) -> Result<Option<DetectedFrame>, StageError> {
        let CameraFrame {
            t_s,
            image,
            imu,
            feedforward,
            truth,
        } = f.payload;
        let (detection, roi) = self.detect(&image)?;
        drop(image);
        Ok(Some(DetectedFrame {
            t_s,
            detection,
            companions: self.tracker.companions().to_vec(),
            imu,
            feedforward,
            truth,
            roi,
        }))
    }
    fn summary(&self) -> StageSummary {
        StageSummary {
            roi_hit_rate: self.tracker.stats().roi.hit_rate(),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Estimate.

/// The EKF; writes the next frame's ROI.
pub struct EstimateStage {
    chain: Chain,
    /// The plate's tags, whose windows the stage predicts.
    tags: Vec<crate::camera::PlateTag>,
    roi: SharedRoi,
    use_roi: bool,
    /// IMU samples the filter rejected (out of order, non-finite).
    pub imu_rejected: u64,
    /// Time of the newest IMU sample predicted through, s.
    last_imu_s: f64,
    /// IMU batches straight from the source ([`ImuTap`]), and those received but not yet
    /// applied (oldest first).
    imu_feed: Option<Receiver<ImuBatch>>,
    pending_imu: std::collections::VecDeque<ImuBatch>,
    /// Sequence number of the last frame processed.
    last_seq: Option<u64>,
}

impl EstimateStage {
    /// The stage around `ekf` for the plate `tags`; with `use_roi` it writes the predicted
    /// windows into `roi` after each frame.
    pub fn new(ekf: Ekf, tags: &[crate::camera::PlateTag], roi: SharedRoi, use_roi: bool) -> Self {
        Self {
            // A frame reaches this stage after its detection, and is fused at its capture.
            chain: Chain::new(ekf, true),
            tags: tags.to_vec(),
            roi,
            use_roi,
            imu_rejected: 0,
            last_imu_s: f64::NEG_INFINITY,
            imu_feed: None,
            pending_imu: std::collections::VecDeque::new(),
            last_seq: None,
        }
    }

    /// The filter.
    pub fn ekf(&self) -> &Ekf {
        self.chain.ekf()
    }

    /// Predict through the frame's IMU samples, fuse its detection at the capture time,
    /// publish the next ROI.
    pub fn estimate(&mut self, f: &DetectedFrame) -> Result<EstimatedFrame, StageError> {
        self.predict(&f.imu, f.feedforward);
        self.update(f)
    }

    /// Predict through IMU samples; samples not newer than the last one predicted through
    /// are skipped, so a batch may be given twice (ahead of the frame, then with it).
    pub fn predict(&mut self, imu: &[ImuSample], feedforward: TargetFeedforward) {
        for s in imu {
            if s.t_s <= self.last_imu_s {
                continue;
            }
            self.last_imu_s = s.t_s;
            if self
                .chain
                .on_imu(s.t_s, s.gyro_radps, s.accel_mps2, Some(feedforward))
                .is_err()
            {
                self.imu_rejected += 1;
            }
        }
    }

    /// Take the batches the source has fed and predict through those of frames up to
    /// `upto_seq`, or (`None`, ahead of a frame) through the batch of the frame after the
    /// last one processed, so that a frame still in flight never sees IMU samples newer
    /// than itself.
    fn apply_fed_imu(&mut self, upto_seq: Option<u64>) {
        if let Some(rx) = &self.imu_feed {
            self.pending_imu.extend(rx.try_iter());
        }
        let limit = upto_seq.unwrap_or_else(|| self.last_seq.map_or(0, |s| s + 1));
        while self.pending_imu.front().is_some_and(|b| b.seq <= limit) {
            if let Some(b) = self.pending_imu.pop_front() {
                self.predict(&b.samples, b.feedforward);
            }
        }
    }

    /// Have the source's IMU batches delivered straight to this stage (see [`ImuTap`]).
    pub(crate) fn set_imu_feed(&mut self, rx: Receiver<ImuBatch>) {
        self.imu_feed = Some(rx);
    }

    /// Ahead of the next detection (see [`crate::pipeline::Stage::warm`]): predict through
    /// the next frame's IMU samples if the source feeds them ([`ImuTap`]), as a real-time
    /// filter does while the detector works, then evaluate an update, the camera model, its
    /// Jacobian and the ROI prediction on scratch copies, which brings their code and data
    /// back into the caches. The estimate `process` will give is unchanged: it would predict
    /// through the same samples in the same order first.
    pub fn warm(&mut self) {
        self.apply_fed_imu(None);
        self.chain.ekf().warm_up();
        std::hint::black_box(self.chain.ekf().predicted_roi());
        std::hint::black_box(self.chain.ekf().estimate());
    }

    /// Fuse the frame's detection at its capture time and publish the next ROI.
    pub fn update(&mut self, f: &DetectedFrame) -> Result<EstimatedFrame, StageError> {
        let fused = self
            .chain
            .fuse_arrived(f.t_s, f.detection.as_ref(), &f.companions)
            .is_some_and(|o| o.fused());
        let ekf = self.chain.ekf();
        if self.use_roi {
            let next = chain::PredictedRois::of(ekf, &self.tags);
            *self
                .roi
                .lock()
                .map_err(|_| StageError::new("ROI lock poisoned"))? = next;
        }
        let rates = f
            .imu
            .last()
            .map(|s| s.gyro_radps)
            .unwrap_or_else(Vector3::zeros);
        Ok(EstimatedFrame {
            t_s: f.t_s,
            estimate: ekf.estimate(),
            initialized: ekf.status().initialized,
            rates_radps: ekf.filtered_rates_radps().unwrap_or(rates),
            feedforward: f.feedforward,
            fused,
            external_accel_v1_mps2: ekf.external_accel_v1_mps2(),
        })
    }
}

impl Stage for EstimateStage {
    type In = DetectedFrame;
    type Out = EstimatedFrame;
    fn name(&self) -> &'static str {
        "ekf"
    }
    fn process(&mut self, f: Stamped<DetectedFrame>) -> Result<Option<EstimatedFrame>, StageError> {
        // Fed batches first: they include those of frames dropped upstream, whose IMU
        // samples would otherwise be lost.
        self.apply_fed_imu(Some(f.seq));
        self.last_seq = Some(f.seq);
        self.estimate(&f.payload).map(Some)
    }
    fn warm(&mut self) {
        EstimateStage::warm(self);
    }
}

// ---------------------------------------------------------------------------------------
// Control.

/// Section 7's controller and the mixer.
#[derive(Clone)]
pub struct ControlStage {
    controller: VisionController,
    height_m: f64,
    dt_s: f64,
    /// The last estimate controlled on, replayed by [`ControlStage::warm`].
    last: Option<EstimatedFrame>,
}

impl ControlStage {
    /// The vision controller and mixer holding the height setpoint `height_m` (m), stepped by
    /// `dt_s` (s).
    pub fn new(controller: Controller, model: &QuadModel, height_m: f64, dt_s: f64) -> Self {
        Self {
            controller: VisionController::new(controller, model, 0.0),
            height_m,
            dt_s,
            last: None,
        }
    }

    /// Run the control law once on a copy of this stage with the last estimate, discarding
    /// the result: brings the controller's code and data back into the caches before the
    /// next estimate arrives (see [`crate::pipeline::Stage::warm`]).
    pub fn warm(&self) {
        if let Some(e) = self.last {
            let mut scratch = self.clone();
            std::hint::black_box(scratch.control(&e));
        }
    }

    /// The command for one estimate (as the closed-loop sim does with the EKF as source).
    pub fn control(&mut self, e: &EstimatedFrame) -> Command {
        self.last = Some(*e);
        let fix = RelativeFix::from_estimate(&e.estimate, e.initialized, self.controller.fs_pxm());
        let mut inp = ControlInput::from_fix(&fix, e.rates_radps, Some(e.feedforward));
        inp.cancel_estimated_external_accel(fix.have_fix, e.external_accel_v1_mps2);
        let sp = Setpoint {
            height_m: self.height_m,
            offset_m: [0.0, 0.0],
        };
        let (out, cmd) = self
            .controller
            .update(e.initialized.then_some(&inp), &sp, self.dt_s);
        Command {
            t_s: e.t_s,
            pwm: cmd.pwm.into(),
            saturated: cmd.any_saturated(),
            held: out.held,
        }
    }
}

impl Stage for ControlStage {
    type In = EstimatedFrame;
    type Out = Command;
    fn name(&self) -> &'static str {
        "controller"
    }
    fn process(&mut self, f: Stamped<EstimatedFrame>) -> Result<Option<Command>, StageError> {
        Ok(Some(self.control(&f.payload)))
    }
    fn warm(&mut self) {
        ControlStage::warm(self);
    }
}

// ---------------------------------------------------------------------------------------
// Building.

/// What to build.
#[derive(Debug, Clone, PartialEq)]
pub struct StagesConfig {
    /// Scenario (models, seed, height, trajectory kind): `hover`, `circle`, or a file.
    pub scenario: String,
    /// A detector that reads pixels (`apriltag` or `opencv`; `truth` is refused).
    pub detector: DetectorKind,
    /// Camera resolution; `None` = the camera model's.
    pub resolution: Option<(u32, u32)>,
    /// Camera frame rate, Hz (frame `k` is at `k / rate_hz`; the controller's step is its inverse).
    pub rate_hz: f64,
    /// ROI tracking: the detector searches the region the EKF predicts for the next frame.
    pub roi: bool,
    /// Sensor noise: in the rendered images, and the IMU read through its error model.
    pub noise: bool,
}

impl Default for StagesConfig {
    fn default() -> Self {
        Self {
            scenario: "hover".into(),
            detector: DetectorKind::Apriltag,
            resolution: None,
            rate_hz: 30.0,
            roi: false,
            noise: true,
        }
    }
}

/// The four stages, built from one [`StagesConfig`].
pub struct RenderStages {
    /// The software camera source.
    pub source: RenderSource,
    /// The tag detector stage.
    pub detect: DetectStage,
    /// The EKF stage.
    pub estimate: EstimateStage,
    /// The controller and mixer stage.
    pub control: ControlStage,
    /// The ROI cell the detect and estimate stages share.
    pub roi: SharedRoi,
}

/// Build the render source and the detect, estimate and control stages.
pub fn build_render_stages(cfg: &StagesConfig) -> Result<RenderStages, ChainError> {
    let scenario = Scenario::resolve(&cfg.scenario)?;
    let mut models = Models::for_scenario(&scenario)?;
    if let Some((w, h)) = cfg.resolution {
        if w < 16 || h < 16 {
            return Err(ChainError::Config(format!(
                "resolution {w}x{h} is too small"
            )));
        }
        models.camera = models.camera.with_resolution(w, h);
    }
    if !cfg.noise {
        models.camera = models.camera.without_noise();
    }
    let renderer = Renderer::new(&models.camera, &models.target, scenario.seed)?;
    let camera = *renderer.camera();
    let tag = TagGeometry::of_target(&models.target);
    let height = scenario.quad.height_m;
    let dt_s = 1.0 / cfg.rate_hz;
    let p = processing_stages(&models, &camera, &tag, cfg.detector, cfg.roi, height, dt_s)?;
    let trajectory = Trajectory::for_scenario(&scenario, models.target.plate_height_m);
    let mut source = RenderSource::new(
        renderer,
        trajectory,
        cfg.rate_hz,
        models.sensors.gyro.rate_hz,
        models.airframe.gravity_mps2,
    )?;
    if cfg.noise {
        // A seed of its own, derived from the scenario's, so that the IMU noise does not
        // change with the image noise settings.
        source = source.with_imu_errors(models.sensors.clone(), scenario.seed ^ 0x1e0_u64);
    }
    Ok(RenderStages {
        source,
        detect: p.detect,
        estimate: p.estimate,
        control: p.control,
        roi: p.roi,
    })
}

/// The tracked tag: the id the detector keeps, the geometry the EKF and pixel model use,
/// and every tag of its plate (the main one first) for the tracker.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct TagGeometry {
    pub id: u32,
    pub size_m: f64,
    pub plate_height_m: f64,
    pub plate: Vec<crate::camera::PlateTag>,
}

impl TagGeometry {
    /// The tag of a target model (`models/target.toml`).
    pub(crate) fn of_target(t: &crate::camera::TargetParams) -> Self {
        Self {
            id: t.tag_id,
            size_m: t.tag_size_m,
            plate_height_m: t.plate_height_m,
            plate: t.tags(),
        }
    }
}

/// Detect, estimate and control stages sharing one ROI cell.
pub(super) struct ProcessingStages {
    pub detect: DetectStage,
    pub estimate: EstimateStage,
    pub control: ControlStage,
    pub roi: SharedRoi,
}

/// The detect, estimate and control stages for one camera and tag (every source's builder
/// uses this): the EKF and pixel model on `camera`, the controller's focal length from it,
/// the rest from the scenario's `models`; the controller holds `height_m` with step `dt_s`.
pub(super) fn processing_stages(
    models: &Models,
    camera: &crate::camera::Camera,
    tag: &TagGeometry,
    detector: DetectorKind,
    roi: bool,
    height_m: f64,
    dt_s: f64,
) -> Result<ProcessingStages, ChainError> {
    let ekf = Ekf::new(&models.estimator, camera, tag.size_m, tag.plate_height_m)?;
    if !detector.reads_pixels() {
        return Err(ChainError::Config(format!(
            "detector `{detector}` reads no pixels (it needs the renderer's truth, which only \
             `sim` has): the pipeline's detect stage takes apriltag or opencv"
        )));
    }
    let detector = detect::create(detector.name(), &models.detector)?;
    let model = QuadModel::new(&models.airframe);
    let gains = crate::control::Gains::design(&models.airframe, &models.gains);
    let controller = Controller::new(&models.airframe, gains, camera.k.fx, tag.size_m);
    let cell: SharedRoi = Arc::default();
    Ok(ProcessingStages {
        detect: DetectStage::new(detector, &tag.plate, tag.id, cell.clone(), roi),
        estimate: EstimateStage::new(ekf, &tag.plate, cell.clone(), roi),
        control: ControlStage::new(controller, &model, height_m, dt_s),
        roi: cell,
    })
}
