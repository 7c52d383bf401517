//! The estimator object: prediction from the IMU, rate-independent measurement updates with
//! gating, delayed fusion through the history, initialisation, target-lost handling, and
//! counters of every rejection.
//!
//! Timing convention: an IMU sample at `t_k` is held (zero-order hold) until the next sample;
//! the filter propagates with the held input to whatever time the next event carries (an IMU
//! sample or a measurement's capture time), so a measurement between two IMU samples is fused
//! at its own time, on time or late alike.

use nalgebra::{SMatrix, SVector, Vector3};
use thiserror::Error;

use super::ekf::{
    self, Cov, Estimate, ImuBiasEstimate, ImuInput, Model, State, TargetFeedforward, NX, PHI, PSI,
    PX, PY, PZ, THETA, VX, VY, VZ,
};
use super::fuse_altimeter::{self, Plate, Surface};
use super::fuse_camera::{CameraMeasurement, CameraModel, NZ, ZHEADING, ZSIZE, ZU, ZV};
use super::fuse_heading;
use super::history::History;
use super::imu_bias::{self, BAX, BGX, NXB};
use super::lpf::Lpf3;
use super::params::{EstimatorParams, FilterModel};
use crate::camera::Camera;
use crate::params::Validate;

/// Why a sample or measurement was not (fully) used. Every occurrence is counted in
/// [`Counters`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Rejection {
    /// A NaN or infinite time or value.
    NonFinite,
    /// A finite but impossible value (non-positive pixel size).
    Invalid,
    /// Altimeter reading outside the sensor's range window.
    OutOfRange,
    /// Failed the chi-square innovation gate.
    Gate,
    /// Stamped at or before the previous sample of the same sensor.
    OutOfOrder,
    /// Older than the admissible delay / the history.
    Stale,
    /// Stamped later than the newest IMU sample by more than the tolerance.
    Future,
    /// No IMU sample yet: the filter has no time base.
    NoImu,
    /// Altimeter before the first camera fix (kept for the initial height, not fused).
    NoFix,
    /// Cannot initialise: no size, no recent altimeter reading and no previous height.
    NoRange,
    /// The predicted tag is behind the camera / the quadrotor is inverted.
    Geometry,
    /// Innovation covariance not positive definite or a non-finite update.
    Numerical,
    /// This measurement type is disabled in the parameters.
    Disabled,
}

impl Rejection {
    pub const ALL: [Rejection; 13] = [
        Rejection::NonFinite,
        Rejection::Invalid,
        Rejection::OutOfRange,
        Rejection::Gate,
        Rejection::OutOfOrder,
        Rejection::Stale,
        Rejection::Future,
        Rejection::NoImu,
        Rejection::NoFix,
        Rejection::NoRange,
        Rejection::Geometry,
        Rejection::Numerical,
        Rejection::Disabled,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Rejection::NonFinite => "non_finite",
            Rejection::Invalid => "invalid",
            Rejection::OutOfRange => "out_of_range",
            Rejection::Gate => "gate",
            Rejection::OutOfOrder => "out_of_order",
            Rejection::Stale => "stale",
            Rejection::Future => "future",
            Rejection::NoImu => "no_imu",
            Rejection::NoFix => "no_fix",
            Rejection::NoRange => "no_range",
            Rejection::Geometry => "geometry",
            Rejection::Numerical => "numerical",
            Rejection::Disabled => "disabled",
        }
    }

    fn index(self) -> usize {
        Rejection::ALL
            .iter()
            .position(|r| *r == self)
            .unwrap_or_default()
    }
}

/// What a counter refers to: the IMU, the altimeter, a camera frame as a whole (and its
/// centre pixel), or the frame's heading / size parts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Source {
    Imu,
    Altimeter,
    Camera,
    Heading,
    Size,
}

impl Source {
    pub const ALL: [Source; 5] = [
        Source::Imu,
        Source::Altimeter,
        Source::Camera,
        Source::Heading,
        Source::Size,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Source::Imu => "imu",
            Source::Altimeter => "altimeter",
            Source::Camera => "camera",
            Source::Heading => "heading",
            Source::Size => "size",
        }
    }
}

/// Counts of accepted and rejected inputs, by source and reason. Each delivered sample is
/// counted once, by the outcome of its first processing (a replay after a delayed
/// measurement can change a later decision but is not re-counted).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counters {
    accepted: [u64; 5],
    rejected: [[u64; 13]; 5],
    /// First initialisations from a camera frame.
    pub initializations: u64,
    /// Re-initialisations after the target was lost.
    pub reacquisitions: u64,
    /// Measurements re-admitted after a run of gate rejections.
    pub forced_readmissions: u64,
    /// Events inserted in the past (fused at their capture time).
    pub delayed_events: u64,
    /// Later events re-applied after a delayed insertion.
    pub replayed_events: u64,
}

impl Counters {
    pub fn accepted(&self, s: Source) -> u64 {
        self.accepted[s as usize]
    }

    pub fn rejected(&self, s: Source, r: Rejection) -> u64 {
        self.rejected[s as usize][r.index()]
    }

    /// Rejections for a reason over all sources.
    pub fn total_rejected(&self, r: Rejection) -> u64 {
        Source::ALL.iter().map(|s| self.rejected(*s, r)).sum()
    }

    /// All rejections of a source.
    pub fn rejected_from(&self, s: Source) -> u64 {
        self.rejected[s as usize].iter().sum()
    }

    fn reject(&mut self, s: Source, r: Rejection) {
        self.rejected[s as usize][r.index()] += 1;
    }

    /// `(source, reason, count)` for every non-zero rejection count.
    pub fn rejection_table(&self) -> Vec<(Source, Rejection, u64)> {
        let mut v = Vec::new();
        for s in Source::ALL {
            for r in Rejection::ALL {
                let n = self.rejected(s, r);
                if n > 0 {
                    v.push((s, r, n));
                }
            }
        }
        v
    }
}

/// The gate decision for one measurement part.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateDecision {
    /// Passed the gate and fused.
    Accepted,
    /// Failed the gate after a run of rejections: re-admitted (see [`Ekf::fuse_camera`]).
    Forced,
    /// Failed the gate: not fused.
    Gated,
}

/// Innovation statistics of one measurement part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PartReport {
    /// Normalised innovation squared with the *predicted* covariance, `nu^T S^-1 nu`.
    pub nis: f64,
    pub dof: usize,
    pub decision: GateDecision,
}

impl PartReport {
    pub fn fused(&self) -> bool {
        self.decision != GateDecision::Gated
    }
}

/// Per-part results of an update.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateReport {
    pub altimeter: Option<PartReport>,
    pub center: Option<PartReport>,
    pub heading: Option<PartReport>,
    pub size: Option<PartReport>,
    /// Joint NIS of all parts present in the frame (fused or not), and its dimension.
    pub camera_nis: Option<(f64, usize)>,
}

impl UpdateReport {
    fn parts(&self) -> [Option<PartReport>; 4] {
        [self.altimeter, self.center, self.heading, self.size]
    }

    /// At least one part was fused.
    pub fn any_fused(&self) -> bool {
        self.parts().iter().flatten().any(PartReport::fused)
    }
}

/// How the filter was (re)initialised from a camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InitKind {
    /// The first fix.
    First,
    /// The target had been lost for longer than the timeout.
    Reacquired,
    /// The centre failed the gate too many times in a row.
    Forced,
}

/// Result of a measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FuseOutcome {
    /// The frame (re)initialised the relative position (it is not fused a second time).
    Initialized(InitKind),
    /// An update ran; see the parts for gate decisions and NIS.
    Updated(UpdateReport),
    /// Nothing was used.
    Rejected(Rejection),
}

impl FuseOutcome {
    /// The reason nothing was fused: the rejection, or `Gate` if every part was gated.
    pub fn rejection(&self) -> Option<Rejection> {
        match self {
            FuseOutcome::Rejected(r) => Some(*r),
            FuseOutcome::Updated(u) if !u.any_fused() => Some(Rejection::Gate),
            _ => None,
        }
    }

    /// The measurement changed the estimate.
    pub fn fused(&self) -> bool {
        self.rejection().is_none()
    }

    pub fn report(&self) -> Option<&UpdateReport> {
        match self {
            FuseOutcome::Updated(u) => Some(u),
            _ => None,
        }
    }
}

/// Filter health.
#[derive(Debug, Clone, PartialEq)]
pub struct Status {
    /// See [`Estimate::valid`].
    pub valid: bool,
    /// A camera frame has initialised the relative position at least once.
    pub initialized: bool,
    /// Time of the estimate, s (NaN before the first IMU sample).
    pub time_s: f64,
    /// Capture time of the last fused tag centre (or initialisation), s.
    pub last_fix_s: Option<f64>,
    /// Predictions or updates that produced non-finite numbers and were undone.
    pub numerical_faults: u64,
    pub counters: Counters,
}

/// Construction errors.
#[derive(Debug, Error)]
pub enum EstimateError {
    #[error("estimator parameters: field `{field}`: {reason}")]
    Params { field: String, reason: String },
    #[error("{0} must be finite and > 0, got {1}")]
    Geometry(&'static str, f64),
}

// Indices of the gate-rejection run counters.
const RUN_ALT: usize = 0;
const RUN_CENTER: usize = 1;
const RUN_HEADING: usize = 2;
const RUN_SIZE: usize = 3;

/// The state layout of a filter: its propagation model, initial covariance and variance
/// limits. The measurement updates are written once, generic over the layout: the navigation
/// states are the first nine of every layout ([`NX`], same indices), and the measurement
/// Jacobians get zero columns for the rest.
pub trait Layout<const N: usize>: std::fmt::Debug + Clone + Copy + Send + Sync + 'static {
    /// Which filter this is.
    const MODEL: FilterModel;
    /// One Euler sub-step of the state and covariance with the held input.
    fn propagate(
        model: &Model,
        prm: &EstimatorParams,
        x: &mut SVector<f64, N>,
        p: &mut SMatrix<f64, N, N>,
        u: &ImuInput,
        h: f64,
    );
    /// Variances of the non-navigation states at start-up, and their floor and ceiling.
    fn extra_variances(prm: &EstimatorParams) -> ([f64; N], [f64; N], [f64; N]);
}

/// Beard's 9-state filter (section 6.6): [`ekf::propagate`] with `a_z` only.
#[derive(Debug, Clone, Copy)]
pub struct Beard9;

impl Layout<NX> for Beard9 {
    const MODEL: FilterModel = FilterModel::Beard9;
    fn propagate(
        model: &Model,
        prm: &EstimatorParams,
        x: &mut State,
        p: &mut Cov,
        u: &ImuInput,
        h: f64,
    ) {
        ekf::propagate(model, &prm.process_noise, x, p, &u.beard9(), h);
    }
    fn extra_variances(_: &EstimatorParams) -> ([f64; NX], [f64; NX], [f64; NX]) {
        ([0.0; NX], [0.0; NX], [0.0; NX])
    }
}

/// The bias-aware 15-state filter ([`imu_bias`]).
#[derive(Debug, Clone, Copy)]
pub struct ImuBias15;

impl Layout<NXB> for ImuBias15 {
    const MODEL: FilterModel = FilterModel::ImuBias;
    fn propagate(
        model: &Model,
        prm: &EstimatorParams,
        x: &mut imu_bias::StateB,
        p: &mut imu_bias::CovB,
        u: &ImuInput,
        h: f64,
    ) {
        imu_bias::propagate(model, &prm.process_noise, &prm.imu_bias, x, p, u, h);
    }
    fn extra_variances(prm: &EstimatorParams) -> ([f64; NXB], [f64; NXB], [f64; NXB]) {
        let b = &prm.imu_bias;
        let (mut init, mut floor, mut ceil) = ([0.0; NXB], [0.0; NXB], [0.0; NXB]);
        for k in 0..3 {
            init[BGX + k] = b.gyro_bias_sigma_radps.powi(2);
            init[BAX + k] = b.accel_bias_sigma_mps2.powi(2);
            // Floors far below any reachable variance (they only guard round-off); ceilings at
            // 10x the turn-on spread, so a long coast cannot inflate the bias beyond belief.
            floor[BGX + k] = 1e-14;
            floor[BAX + k] = 1e-12;
            ceil[BGX + k] = 100.0 * init[BGX + k];
            ceil[BAX + k] = 100.0 * init[BAX + k];
        }
        (init, floor, ceil)
    }
}

/// Everything the history snapshots: the part of the filter that events change.
#[derive(Debug, Clone)]
struct Core<const N: usize> {
    t_s: f64,
    x: SVector<f64, N>,
    p: SMatrix<f64, N, N>,
    held: ImuInput,
    initialized: bool,
    last_fix_s: f64,
    frames_since_init: u32,
    gate_runs: [u32; 4],
    last_alt: Option<(f64, f64)>,
    numerical_faults: u64,
}

#[derive(Debug, Clone, Copy)]
enum Event {
    Imu(ImuInput),
    Altimeter(f64),
    Camera(CameraMeasurement),
    /// Marks a state set by [`Ekf::reset_to`].
    Reset,
}

/// Read-only configuration shared by all event applications.
#[derive(Debug, Clone)]
struct Ctx<const N: usize, L> {
    params: EstimatorParams,
    model: Model,
    camera: CameraModel,
    plate_height_m: f64,
    /// The plate's footprint for the two-surface altimeter model (`None`: ground only).
    plate: Option<Plate>,
    floor: [f64; N],
    ceiling: [f64; N],
    layout: std::marker::PhantomData<L>,
}

/// The continuous-discrete EKF of section 6.6 with the robustness machinery described in
/// the module docs of [`crate::estimate`], for one state layout `L` of dimension `N`.
#[derive(Debug, Clone)]
pub struct Filter<const N: usize, L: Layout<N>> {
    ctx: Ctx<N, L>,
    core: Core<N>,
    history: History<Core<N>, Event>,
    counters: Counters,
    rates: Lpf3,
    last_imu_s: Option<f64>,
    last_alt_s: Option<f64>,
    last_cam_s: Option<f64>,
}

impl<const N: usize, L: Layout<N>> Filter<N, L> {
    /// A filter for `camera` and a tag of border edge `tag_size_m` on a plate
    /// `plate_height_m` above the ground (the altimeter model's offset; 0 if the sonar sees
    /// the plate). The filter starts level (`phi = theta = 0` with the configured
    /// uncertainty) and without a fix; the first camera frame initialises the relative
    /// position.
    pub fn new(
        params: &EstimatorParams,
        camera: &Camera,
        tag_size_m: f64,
        plate_height_m: f64,
    ) -> Result<Self, EstimateError> {
        params.validate().map_err(|e| EstimateError::Params {
            field: e.field,
            reason: e.reason,
        })?;
        if !(tag_size_m.is_finite() && tag_size_m > 0.0) {
            return Err(EstimateError::Geometry("tag_size_m", tag_size_m));
        }
        if !(plate_height_m.is_finite() && plate_height_m >= 0.0) {
            return Err(EstimateError::Geometry("plate_height_m", plate_height_m));
        }
        let model = Model {
            form: params.prediction.model,
            frame_rotation: params.prediction.frame_rotation,
            gravity_mps2: params.prediction.gravity_mps2,
        };
        let (_, extra_floor, extra_ceiling) = L::extra_variances(params);
        let cv = &params.covariance;
        let floor = std::array::from_fn(|i| {
            if i < NX {
                cv.variance_floor[i]
            } else {
                extra_floor[i]
            }
        });
        let ceiling = std::array::from_fn(|i| {
            if i < NX {
                cv.variance_ceiling[i]
            } else {
                extra_ceiling[i]
            }
        });
        let ctx = Ctx {
            params: params.clone(),
            model,
            camera: CameraModel::new(camera, tag_size_m, params.camera.model)
                .with_center_model(params.camera.center_model),
            plate_height_m,
            plate: None,
            floor,
            ceiling,
            layout: std::marker::PhantomData,
        };
        let core = ctx.initial_core();
        Ok(Self {
            rates: Lpf3::new(params.lpf.gyro_cutoff_hz),
            ctx,
            core,
            history: History::new(),
            counters: Counters::default(),
            last_imu_s: None,
            last_alt_s: None,
            last_cam_s: None,
        })
    }

    /// Prediction input: gyro `(p, q, r)` and accelerometer sampled at `t_s` (the 9-state
    /// layout uses only `a_z = -F/m`, as section 6.6's drag-free model; the bias-aware layout
    /// the full specific force), and the target's communicated motion if any. The filter propagates with the previous sample up to
    /// `t_s` and then holds this one. Samples must have increasing times.
    pub fn predict_imu(
        &mut self,
        t_s: f64,
        gyro_radps: Vector3<f64>,
        accel_mps2: Vector3<f64>,
        target_ff: Option<TargetFeedforward>,
    ) -> Result<(), Rejection> {
        let r = self.check_imu(t_s, &gyro_radps, &accel_mps2, &target_ff);
        if let Err(e) = r {
            self.counters.reject(Source::Imu, e);
            return Err(e);
        }
        self.rates.update(t_s, &gyro_radps);
        let input = ImuInput {
            gyro_radps,
            accel_mps2,
            target: target_ff,
        };
        if self.last_imu_s.is_none() {
            self.core.t_s = t_s;
            self.core.held = input;
            self.history.push(t_s, Event::Imu(input), self.core.clone());
        } else {
            self.insert(t_s, Event::Imu(input));
        }
        self.last_imu_s = Some(t_s);
        self.history
            .prune(t_s - self.ctx.params.timing.history_s.max(1e-9));
        self.counters.accepted[Source::Imu as usize] += 1;
        Ok(())
    }

    fn check_imu(
        &self,
        t_s: f64,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
        ff: &Option<TargetFeedforward>,
    ) -> Result<(), Rejection> {
        let finite = t_s.is_finite()
            && gyro.iter().all(|v| v.is_finite())
            && accel.iter().all(|v| v.is_finite())
            && ff.as_ref().is_none_or(TargetFeedforward::is_finite);
        if !finite {
            return Err(Rejection::NonFinite);
        }
        if self.last_imu_s.is_some_and(|t0| t_s <= t0) {
            return Err(Rejection::OutOfOrder);
        }
        Ok(())
    }

    /// Admissibility of a measurement time relative to the IMU clock and the history.
    fn check_time(&self, t_s: f64, last_same_sensor: Option<f64>) -> Result<(), Rejection> {
        let tm = &self.ctx.params.timing;
        let Some(now) = self.last_imu_s else {
            return Err(Rejection::NoImu);
        };
        if t_s > now + tm.future_tolerance_s {
            return Err(Rejection::Future);
        }
        if t_s < now - tm.max_delay_s || self.history.oldest_s().is_none_or(|t0| t_s < t0) {
            return Err(Rejection::Stale);
        }
        if last_same_sensor.is_some_and(|t0| t_s <= t0) {
            return Err(Rejection::OutOfOrder);
        }
        Ok(())
    }

    /// Altimeter range (m) sampled at `t_capture_s`: eq. (54) for a tilted sonar over the
    /// ground (see [`super::fuse_altimeter`]). Before the first camera fix the reading is
    /// only kept for the initial height (`NoFix`).
    pub fn fuse_altimeter(&mut self, t_capture_s: f64, range_m: f64) -> FuseOutcome {
        let out = self.fuse_altimeter_inner(t_capture_s, range_m);
        self.count(Source::Altimeter, &out);
        out
    }

    fn fuse_altimeter_inner(&mut self, t_s: f64, range_m: f64) -> FuseOutcome {
        let a = &self.ctx.params.altimeter;
        if !t_s.is_finite() || !range_m.is_finite() {
            return FuseOutcome::Rejected(Rejection::NonFinite);
        }
        if !a.enabled {
            return FuseOutcome::Rejected(Rejection::Disabled);
        }
        if range_m < a.min_range_m || range_m > a.max_range_m {
            return FuseOutcome::Rejected(Rejection::OutOfRange);
        }
        if let Err(r) = self.check_time(t_s, self.last_alt_s) {
            return FuseOutcome::Rejected(r);
        }
        self.last_alt_s = Some(t_s);
        self.insert(t_s, Event::Altimeter(range_m))
    }

    /// A camera frame's tag measurement, captured (exposure time) at `t_capture_s`. A frame
    /// older than the newest IMU sample is fused at its capture time and the later samples
    /// are re-propagated (delayed fusion). The centre, heading and size parts are gated
    /// separately with chi-square tests on their NIS and fused together in one Joseph-form
    /// update. Without a fix (start-up, or no fused frame for `lost_timeout_s`) the frame
    /// initialises the relative position instead. A part failing its gate
    /// `max_consecutive_rejections` times in a row is re-admitted, so the filter cannot lock
    /// itself out: the centre is fused ungated, or re-initialises the position if its NIS
    /// exceeds `forced_reinit_nis` (a persistent gross error); the heading and size are fused
    /// after resetting the variance of the state they observe.
    pub fn fuse_camera(&mut self, t_capture_s: f64, m: &CameraMeasurement) -> FuseOutcome {
        let out = self.fuse_camera_inner(t_capture_s, m);
        self.count(Source::Camera, &out);
        out
    }

    fn fuse_camera_inner(&mut self, t_s: f64, m: &CameraMeasurement) -> FuseOutcome {
        if !t_s.is_finite() || !m.is_finite() {
            return FuseOutcome::Rejected(Rejection::NonFinite);
        }
        if m.size_px.is_some_and(|s| s <= 0.0) {
            return FuseOutcome::Rejected(Rejection::Invalid);
        }
        if !self.ctx.params.camera.enabled {
            return FuseOutcome::Rejected(Rejection::Disabled);
        }
        if let Err(r) = self.check_time(t_s, self.last_cam_s) {
            return FuseOutcome::Rejected(r);
        }
        self.last_cam_s = Some(t_s);
        self.insert(t_s, Event::Camera(*m))
    }

    /// Applies an event now or, if it is older than the current estimate, at its time
    /// through the history.
    fn insert(&mut self, t_s: f64, event: Event) -> FuseOutcome {
        if t_s >= self.core.t_s {
            let out = self.ctx.apply(&mut self.core, t_s, &event);
            self.history.push(t_s, event, self.core.clone());
            return out;
        }
        let n_after = self.history.len() - self.history.count_at_or_before(t_s);
        let ctx = &self.ctx;
        match self
            .history
            .insert_and_replay(t_s, event, |c, t, e, _replay| ctx.apply(c, t, e))
        {
            Some((out, core)) => {
                self.core = core;
                self.counters.delayed_events += 1;
                self.counters.replayed_events += n_after as u64;
                out
            }
            None => FuseOutcome::Rejected(Rejection::Stale),
        }
    }

    fn count(&mut self, source: Source, out: &FuseOutcome) {
        let c = &mut self.counters;
        match out {
            FuseOutcome::Rejected(r) => c.reject(source, *r),
            FuseOutcome::Initialized(kind) => {
                c.accepted[Source::Camera as usize] += 1;
                match kind {
                    InitKind::First => c.initializations += 1,
                    InitKind::Reacquired => c.reacquisitions += 1,
                    InitKind::Forced => c.forced_readmissions += 1,
                }
            }
            FuseOutcome::Updated(u) => {
                for (s, part) in [
                    (Source::Altimeter, u.altimeter),
                    (Source::Camera, u.center),
                    (Source::Heading, u.heading),
                    (Source::Size, u.size),
                ] {
                    if let Some(pr) = part {
                        match pr.decision {
                            GateDecision::Accepted => c.accepted[s as usize] += 1,
                            GateDecision::Forced => {
                                c.accepted[s as usize] += 1;
                                c.forced_readmissions += 1;
                            }
                            GateDecision::Gated => c.reject(s, Rejection::Gate),
                        }
                    }
                }
            }
        }
    }

    /// Run a prediction step and a camera update on a scratch copy of the filter's state
    /// (with the held IMU input and the measurement the current estimate predicts, zero
    /// innovation) and throw the result away; the
    /// filter does not change. A real-time estimator calls this just before a detection is
    /// due so that the update's code and data are in the caches when it comes (on the 2-core
    /// VM here an update after 33 ms asleep took ~10x its warm time).
    pub fn warm_up(&self) {
        let Some(z) = self.ctx.camera.predict(&nav(&self.core.x)) else {
            return;
        };
        let m = CameraMeasurement {
            center_px: [z[ZU], z[ZV]],
            heading_rad: Some(z[ZHEADING]),
            size_px: Some(z[ZSIZE]),
        };
        let mut scratch = self.core.clone();
        // One IMU-rate propagation step first, so the prediction code is warm too.
        let dt_s = 1.0 / 120.0;
        let held = Event::Imu(scratch.held);
        let t_s = self.core.t_s + dt_s;
        std::hint::black_box(self.ctx.apply(&mut scratch, t_s, &held));
        std::hint::black_box(self.ctx.apply(&mut scratch, t_s, &Event::Camera(m)));
    }

    /// The current estimate (at the newest event's time).
    pub fn estimate(&self) -> Estimate {
        let (x, p) = (&self.core.x, &self.core.p);
        let mut full = ekf::FullState {
            dim: N,
            x: SVector::zeros(),
            p: SMatrix::zeros(),
        };
        full.x.fixed_rows_mut::<N>(0).copy_from(x);
        full.p.fixed_view_mut::<N, N>(0, 0).copy_from(p);
        let imu_bias = (N >= NXB).then(|| {
            let v = |i: usize| Vector3::new(x[i], x[i + 1], x[i + 2]);
            let s = |i: usize| {
                Vector3::new(
                    p[(i, i)].max(0.0).sqrt(),
                    p[(i + 1, i + 1)].max(0.0).sqrt(),
                    p[(i + 2, i + 2)].max(0.0).sqrt(),
                )
            };
            ImuBiasEstimate {
                gyro_radps: v(BGX),
                gyro_sigma_radps: s(BGX),
                accel_mps2: v(BAX),
                accel_sigma_mps2: s(BAX),
            }
        });
        Estimate {
            t_s: self.core.t_s,
            x: nav(x),
            p: p.fixed_view::<NX, NX>(0, 0).into_owned(),
            valid: self.ctx.valid(&self.core),
            imu_bias,
            full,
        }
    }

    /// Validity, counters and timing.
    pub fn status(&self) -> Status {
        Status {
            valid: self.ctx.valid(&self.core),
            initialized: self.core.initialized,
            time_s: if self.last_imu_s.is_some() {
                self.core.t_s
            } else {
                f64::NAN
            },
            last_fix_s: self.core.initialized.then_some(self.core.last_fix_s),
            numerical_faults: self.core.numerical_faults,
            counters: self.counters.clone(),
        }
    }

    /// Low-pass filtered body rates `(p_hat, q_hat, r_hat)`, eqs. (46)-(48), minus the
    /// estimated gyro bias for a filter that has one (the low-pass is linear and the bias
    /// slow, so filtering then subtracting equals subtracting then filtering).
    pub fn filtered_rates_radps(&self) -> Option<Vector3<f64>> {
        let w = self.rates.output()?;
        if N >= NXB {
            let x = &self.core.x;
            Some(w - Vector3::new(x[BGX], x[BGX + 1], x[BGX + 2]))
        } else {
            Some(w)
        }
    }

    /// The measurement model in use.
    pub fn camera_model(&self) -> &CameraModel {
        &self.ctx.camera
    }

    pub fn model(&self) -> &Model {
        &self.ctx.model
    }

    pub fn params(&self) -> &EstimatorParams {
        &self.ctx.params
    }

    /// Sets a known state and covariance at `t_s` and marks the filter as having a fix
    /// (for tests and for hand-over from another estimator). The held IMU input is kept
    /// (hover if there is none yet); the history restarts at `t_s`.
    pub fn reset_to(&mut self, t_s: f64, x: &State, p: &Cov) {
        let (init, _, _) = L::extra_variances(&self.ctx.params);
        let c = &mut self.core;
        c.t_s = t_s;
        c.x = SVector::zeros();
        c.x.fixed_rows_mut::<NX>(0).copy_from(x);
        c.p = SMatrix::from_diagonal(&SVector::from(init));
        c.p.fixed_view_mut::<NX, NX>(0, 0).copy_from(p);
        ekf::symmetrize(&mut c.p);
        c.initialized = true;
        c.last_fix_s = t_s;
        c.frames_since_init = self.ctx.params.camera.frames_to_valid;
        c.gate_runs = [0; 4];
        self.history.clear();
        self.history.push(t_s, Event::Reset, self.core.clone());
        if self.last_imu_s.is_none_or(|t| t < t_s) {
            self.last_imu_s = Some(t_s);
        }
        self.last_alt_s = None;
        self.last_cam_s = None;
    }
}

/// The estimator: Beard's 9-state filter or the bias-aware 15-state filter, as
/// `model` in the parameters selects; both are [`Filter`] over their [`Layout`].
// One filter per estimator, created once and moved rarely: the 15-state variant's inline
// size (its covariance) is not worth a heap indirection on every call.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Ekf {
    Beard9(Filter<NX, Beard9>),
    ImuBias(Filter<NXB, ImuBias15>),
}

macro_rules! each {
    ($self:expr, $f:ident => $body:expr) => {
        match $self {
            Ekf::Beard9($f) => $body,
            Ekf::ImuBias($f) => $body,
        }
    };
}

impl Ekf {
    /// A filter for `camera` and a tag of border edge `tag_size_m` on a plate
    /// `plate_height_m` above the ground (see [`Filter::new`]); `params.model` chooses the
    /// state layout.
    pub fn new(
        params: &EstimatorParams,
        camera: &Camera,
        tag_size_m: f64,
        plate_height_m: f64,
    ) -> Result<Self, EstimateError> {
        Ok(match params.model {
            FilterModel::Beard9 => {
                Ekf::Beard9(Filter::new(params, camera, tag_size_m, plate_height_m)?)
            }
            FilterModel::ImuBias => {
                Ekf::ImuBias(Filter::new(params, camera, tag_size_m, plate_height_m)?)
            }
        })
    }

    /// The robot's top plate (square, edge `plate_size_m`, centred on the tag) for the
    /// two-surface altimeter model (`altimeter.plate_echo`).
    pub fn with_plate(mut self, plate_size_m: f64) -> Result<Self, EstimateError> {
        if !(plate_size_m.is_finite() && plate_size_m > 0.0) {
            return Err(EstimateError::Geometry("plate_size_m", plate_size_m));
        }
        let plate = Plate {
            size_m: plate_size_m,
        };
        each!(&mut self, f => f.ctx.plate = Some(plate));
        Ok(self)
    }

    /// Which filter runs.
    pub fn filter_model(&self) -> FilterModel {
        match self {
            Ekf::Beard9(_) => FilterModel::Beard9,
            Ekf::ImuBias(_) => FilterModel::ImuBias,
        }
    }

    /// State dimension (9 or 15).
    pub fn state_dim(&self) -> usize {
        match self {
            Ekf::Beard9(_) => NX,
            Ekf::ImuBias(_) => NXB,
        }
    }

    /// See [`Filter::predict_imu`].
    pub fn predict_imu(
        &mut self,
        t_s: f64,
        gyro_radps: Vector3<f64>,
        accel_mps2: Vector3<f64>,
        target_ff: Option<TargetFeedforward>,
    ) -> Result<(), Rejection> {
        each!(self, f => f.predict_imu(t_s, gyro_radps, accel_mps2, target_ff))
    }

    /// See [`Filter::fuse_altimeter`].
    pub fn fuse_altimeter(&mut self, t_capture_s: f64, range_m: f64) -> FuseOutcome {
        each!(self, f => f.fuse_altimeter(t_capture_s, range_m))
    }

    /// See [`Filter::fuse_camera`].
    pub fn fuse_camera(&mut self, t_capture_s: f64, m: &CameraMeasurement) -> FuseOutcome {
        each!(self, f => f.fuse_camera(t_capture_s, m))
    }

    /// See [`Filter::warm_up`].
    pub fn warm_up(&self) {
        each!(self, f => f.warm_up())
    }

    /// See [`Filter::estimate`].
    pub fn estimate(&self) -> Estimate {
        each!(self, f => f.estimate())
    }

    /// See [`Filter::status`].
    pub fn status(&self) -> Status {
        each!(self, f => f.status())
    }

    /// See [`Filter::filtered_rates_radps`].
    pub fn filtered_rates_radps(&self) -> Option<Vector3<f64>> {
        each!(self, f => f.filtered_rates_radps())
    }

    pub fn camera_model(&self) -> &CameraModel {
        each!(self, f => f.camera_model())
    }

    pub fn model(&self) -> &Model {
        each!(self, f => f.model())
    }

    pub fn params(&self) -> &EstimatorParams {
        each!(self, f => f.params())
    }

    /// See [`Filter::reset_to`] (the bias states, if any, restart at zero with their prior).
    pub fn reset_to(&mut self, t_s: f64, x: &State, p: &Cov) {
        each!(self, f => f.reset_to(t_s, x, p))
    }
}

/// The navigation part (first nine states) of any layout's state.
fn nav<const N: usize>(x: &SVector<f64, N>) -> State {
    x.fixed_rows::<NX>(0).into_owned()
}

/// A navigation-state Jacobian with zero columns for the remaining states.
fn embed<const M: usize, const N: usize>(h: &SMatrix<f64, M, NX>) -> SMatrix<f64, M, N> {
    let mut out = SMatrix::<f64, M, N>::zeros();
    out.fixed_view_mut::<M, NX>(0, 0).copy_from(h);
    out
}

impl<const N: usize, L: Layout<N>> Ctx<N, L> {
    fn initial_core(&self) -> Core<N> {
        let prm = &self.params;
        let ceil = &prm.covariance.variance_ceiling;
        let (init, _, _) = L::extra_variances(prm);
        let mut p = SMatrix::<f64, N, N>::from_diagonal(&SVector::from(init));
        for i in [PX, PY, PZ, VX, VY, VZ] {
            p[(i, i)] = ceil[i];
        }
        p[(PHI, PHI)] = prm.init.attitude_sigma_rad.powi(2);
        p[(THETA, THETA)] = prm.init.attitude_sigma_rad.powi(2);
        p[(PSI, PSI)] = (std::f64::consts::PI.powi(2)).min(ceil[PSI]);
        Core {
            t_s: f64::NEG_INFINITY,
            x: SVector::zeros(),
            p,
            held: ImuInput::hover(prm.prediction.gravity_mps2),
            initialized: false,
            last_fix_s: f64::NEG_INFINITY,
            frames_since_init: 0,
            gate_runs: [0; 4],
            last_alt: None,
            numerical_faults: 0,
        }
    }

    fn valid(&self, c: &Core<N>) -> bool {
        c.initialized
            && c.frames_since_init >= self.params.camera.frames_to_valid
            && c.t_s - c.last_fix_s <= self.params.timing.lost_timeout_s
    }

    fn limit(&self, p: &mut SMatrix<f64, N, N>) {
        ekf::limit_variances(p, &self.floor, &self.ceiling);
    }

    /// Advances `c` to `t_s` and applies `event`.
    fn apply(&self, c: &mut Core<N>, t_s: f64, event: &Event) -> FuseOutcome {
        self.advance(c, t_s);
        match event {
            Event::Imu(u) => {
                c.held = *u;
                FuseOutcome::Updated(UpdateReport::default())
            }
            Event::Reset => FuseOutcome::Updated(UpdateReport::default()),
            Event::Altimeter(r) => self.fuse_altimeter(c, t_s, *r),
            Event::Camera(m) => self.fuse_camera(c, t_s, m),
        }
    }

    /// Propagates with the held input from `c.t_s` to `t_s` in equal Euler sub-steps no
    /// longer than `max_substep_s`; a non-finite result is undone and counted.
    fn advance(&self, c: &mut Core<N>, t_s: f64) {
        let dt = t_s - c.t_s;
        if !dt.is_finite() || dt <= 0.0 {
            if dt.is_finite() || c.t_s == f64::NEG_INFINITY {
                c.t_s = c.t_s.max(t_s);
            }
            return;
        }
        let n = (dt / self.params.prediction.max_substep_s).ceil().max(1.0) as usize;
        let h = dt / n as f64;
        let (x0, p0) = (c.x, c.p);
        for _ in 0..n {
            L::propagate(&self.model, &self.params, &mut c.x, &mut c.p, &c.held, h);
            self.limit(&mut c.p);
        }
        if !c.x.iter().all(|v| v.is_finite()) || !c.p.iter().all(|v| v.is_finite()) {
            c.x = x0;
            c.p = p0;
            c.numerical_faults += 1;
        }
        c.t_s = t_s;
    }

    /// Zeroes the rows and columns of `idx` in `P` and sets their variances.
    fn reset_block(p: &mut SMatrix<f64, N, N>, idx: &[usize], var: &[f64]) {
        for (&i, &v) in idx.iter().zip(var) {
            for j in 0..N {
                p[(i, j)] = 0.0;
                p[(j, i)] = 0.0;
            }
            p[(i, i)] = v;
        }
    }

    fn gate(&self, nis: f64, gate: f64, run: &mut u32, max_run: u32) -> GateDecision {
        if nis <= gate {
            *run = 0;
            GateDecision::Accepted
        } else if *run >= max_run {
            *run = 0;
            GateDecision::Forced
        } else {
            *run += 1;
            GateDecision::Gated
        }
    }

    /// The surfaces the sonar may see at the state `x` (see [`fuse_altimeter`]), and whether
    /// the first is certain from the geometry (the beam footprint, with its uncertainty, is
    /// wholly on or wholly off the plate). With the plate echo on, the other surface is
    /// always the second candidate: a reading that fails the expected surface's gate but fits
    /// the other one is taken as the other (a plate that does not echo, or a recording whose
    /// sonar sees only the ground).
    fn surfaces(&self, c: &Core<N>) -> ([Option<Surface>; 2], bool) {
        let a = &self.params.altimeter;
        let Some(plate) = self.plate.filter(|_| a.plate_echo) else {
            return ([Some(Surface::Ground), None], true);
        };
        let p = &c.p;
        let h = (-c.x[PZ]).max(0.0);
        // Uncertainty of the beam's hit point: position and tilt (a tilt error delta moves it
        // by h delta).
        let sigma = (p[(PX, PX)].max(p[(PY, PY)]) + h * h * p[(PHI, PHI)].max(p[(THETA, THETA)]))
            .max(0.0)
            .sqrt();
        match fuse_altimeter::coverage(
            &nav(&c.x),
            &plate,
            a.beam_half_angle_deg.to_radians(),
            a.footprint_sigmas * sigma,
        ) {
            Some(Surface::Plate) => ([Some(Surface::Plate), Some(Surface::Ground)], true),
            Some(Surface::Ground) => ([Some(Surface::Ground), Some(Surface::Plate)], true),
            None => ([Some(Surface::Plate), Some(Surface::Ground)], false),
        }
    }

    fn fuse_altimeter(&self, c: &mut Core<N>, t_s: f64, range_m: f64) -> FuseOutcome {
        c.last_alt = Some((t_s, range_m));
        if !c.initialized {
            return FuseOutcome::Rejected(Rejection::NoFix);
        }
        let a = &self.params.altimeter;
        let r = SMatrix::<f64, 1, 1>::new(a.sigma_m * a.sigma_m);
        let x9 = nav(&c.x);
        // Each candidate surface: its innovation, Jacobian and NIS. Where the geometry is
        // certain the expected surface wins unless only the other one is inside its gate;
        // where it is ambiguous the smallest NIS inside its gate wins. With no candidate in
        // its gate, the expected (certain) or smallest-NIS (ambiguous) one goes to the gate,
        // which rejects or re-admits it.
        let (candidates, certain) = self.surfaces(c);
        let mut best: Option<(f64, SVector<f64, 1>, SMatrix<f64, 1, N>)> = None;
        let mut best_in_gate = false;
        for surface in candidates.into_iter().flatten() {
            let offset = match surface {
                Surface::Ground => self.plate_height_m,
                Surface::Plate => 0.0,
            };
            let (Some(y), Some(h9)) = (
                fuse_altimeter::predict(&x9, offset),
                fuse_altimeter::jacobian(&x9, offset),
            ) else {
                return FuseOutcome::Rejected(Rejection::Geometry);
            };
            let h: SMatrix<f64, 1, N> = embed(&h9);
            let nu = SVector::<f64, 1>::new(range_m - y);
            let s = (h * c.p * h.transpose())[(0, 0)] + r[(0, 0)];
            if s.is_nan() || s <= 0.0 {
                return FuseOutcome::Rejected(Rejection::Numerical);
            }
            let nis = nu[0] * nu[0] / s;
            let in_gate = nis <= a.gate_chi2;
            let better = match &best {
                None => true,
                Some((b, _, _)) => {
                    (in_gate && !best_in_gate) || (!certain && in_gate == best_in_gate && nis < *b)
                }
            };
            if better {
                best = Some((nis, nu, h));
                best_in_gate = in_gate;
            }
        }
        let Some((nis, nu, h)) = best else {
            return FuseOutcome::Rejected(Rejection::Geometry);
        };
        let decision = self.gate(
            nis,
            a.gate_chi2,
            &mut c.gate_runs[RUN_ALT],
            a.max_consecutive_rejections,
        );
        let report = UpdateReport {
            altimeter: Some(PartReport {
                nis,
                dof: 1,
                decision,
            }),
            ..Default::default()
        };
        match decision {
            GateDecision::Gated => return FuseOutcome::Updated(report),
            GateDecision::Forced => {
                let var = (self.params.init.range_sigma_frac * (-c.x[PZ]).abs().max(0.1)).powi(2);
                Self::reset_block(&mut c.p, &[PZ], &[var]);
            }
            GateDecision::Accepted => {}
        }
        if ekf::joseph_update(&mut c.x, &mut c.p, &h, &nu, &r).is_err() {
            c.numerical_faults += 1;
            return FuseOutcome::Rejected(Rejection::Numerical);
        }
        self.limit(&mut c.p);
        FuseOutcome::Updated(report)
    }

    fn fuse_camera(&self, c: &mut Core<N>, t_s: f64, m: &CameraMeasurement) -> FuseOutcome {
        let prm = &self.params.camera;
        if !c.initialized {
            return self.initialize(c, t_s, m, InitKind::First);
        }
        if t_s - c.last_fix_s > self.params.timing.lost_timeout_s {
            return self.initialize(c, t_s, m, InitKind::Reacquired);
        }
        let Some((z, jac9)) = self.camera.predict_with_jacobian(
            &nav(&c.x),
            prm.jacobian_step_m,
            prm.jacobian_step_rad,
        ) else {
            return FuseOutcome::Rejected(Rejection::Geometry);
        };
        let jac: SMatrix<f64, NZ, N> = embed(&jac9);
        let use_heading = prm.heading_enabled && m.heading_rad.is_some();
        let use_size = prm.size_enabled && m.size_px.is_some();
        let present = [true, true, use_heading, use_size];
        let mut nu = SVector::<f64, NZ>::zeros();
        nu[ZU] = m.center_px[0] - z[ZU];
        nu[ZV] = m.center_px[1] - z[ZV];
        if let Some(h) = m.heading_rad.filter(|_| use_heading) {
            nu[ZHEADING] = fuse_heading::innovation(h, z[ZHEADING]);
        }
        if let Some(s) = m.size_px.filter(|_| use_size) {
            nu[ZSIZE] = s - z[ZSIZE];
        }
        let sig = match &prm.noise_by_size {
            Some(law) => {
                let [c, h, s] = law.sigmas(m.size_px.unwrap_or(z[ZSIZE]));
                [c, c, h, s]
            }
            None => [
                prm.pixel_sigma_px,
                prm.pixel_sigma_px,
                prm.heading_sigma_rad,
                prm.size_sigma_px,
            ],
        };
        let pht = c.p * jac.transpose();
        let s_full = jac * pht;
        // NIS of the centre (2 dof), heading and size (1 dof each), and all present parts.
        let mut s_c = s_full.fixed_view::<2, 2>(0, 0).into_owned();
        s_c[(0, 0)] += sig[0] * sig[0];
        s_c[(1, 1)] += sig[1] * sig[1];
        let nu_c = nu.fixed_rows::<2>(0).into_owned();
        let Some(nis_c) = s_c.cholesky().map(|ch| nu_c.dot(&ch.solve(&nu_c))) else {
            return FuseOutcome::Rejected(Rejection::Numerical);
        };
        let nis_1 = |i: usize| nu[i] * nu[i] / (s_full[(i, i)] + sig[i] * sig[i]);
        let mut s_all = s_full;
        for i in 0..NZ {
            s_all[(i, i)] += sig[i] * sig[i];
        }
        let (mut s_mask, mut nu_mask) = (s_all, nu);
        for i in 0..NZ {
            if !present[i] {
                for j in 0..NZ {
                    s_mask[(i, j)] = 0.0;
                    s_mask[(j, i)] = 0.0;
                }
                s_mask[(i, i)] = 1.0;
                nu_mask[i] = 0.0;
            }
        }
        let dof = present.iter().filter(|p| **p).count();
        let camera_nis = s_mask
            .cholesky()
            .map(|ch| (nu_mask.dot(&ch.solve(&nu_mask)), dof));

        let max_run = prm.max_consecutive_rejections;
        let center = PartReport {
            nis: nis_c,
            dof: 2,
            decision: self.gate(
                nis_c,
                prm.center_gate_chi2,
                &mut c.gate_runs[RUN_CENTER],
                max_run,
            ),
        };
        if center.decision == GateDecision::Forced && nis_c > prm.forced_reinit_nis {
            return self.initialize(c, t_s, m, InitKind::Forced);
        }
        let part = |i: usize, gate: f64, run: &mut u32| {
            let nis = nis_1(i);
            PartReport {
                nis,
                dof: 1,
                decision: self.gate(nis, gate, run, max_run),
            }
        };
        let heading = use_heading.then(|| {
            part(
                ZHEADING,
                prm.heading_gate_chi2,
                &mut c.gate_runs[RUN_HEADING],
            )
        });
        let size = use_size.then(|| part(ZSIZE, prm.size_gate_chi2, &mut c.gate_runs[RUN_SIZE]));
        let report = UpdateReport {
            center: Some(center),
            heading,
            size,
            camera_nis,
            ..Default::default()
        };
        let heading_forced = heading.is_some_and(|h| h.decision == GateDecision::Forced);
        let size_forced = size.is_some_and(|s| s.decision == GateDecision::Forced);
        if heading_forced {
            Self::reset_block(
                &mut c.p,
                &[PSI],
                &[self.params.init.heading_sigma_rad.powi(2)],
            );
        }
        if size_forced {
            let var = (self.params.init.range_sigma_frac * (-c.x[PZ]).abs().max(0.1)).powi(2);
            Self::reset_block(&mut c.p, &[PZ], &[var]);
        }
        let fused = [
            center.fused(),
            center.fused(),
            heading.is_some_and(|h| h.fused()),
            size.is_some_and(|s| s.fused()),
        ];
        if !fused.iter().any(|f| *f) {
            return FuseOutcome::Updated(report);
        }
        // One update with the fused rows; the others get zero rows (no effect on K or P).
        let mut h = jac;
        let (mut pht, mut s) = (pht, s_all);
        let mut r = SMatrix::<f64, NZ, NZ>::identity();
        for i in 0..NZ {
            if fused[i] {
                r[(i, i)] = sig[i] * sig[i];
            } else {
                h.row_mut(i).fill(0.0);
                pht.column_mut(i).fill(0.0);
                s.row_mut(i).fill(0.0);
                s.column_mut(i).fill(0.0);
                s[(i, i)] = 1.0;
                nu[i] = 0.0;
            }
        }
        let result = if heading_forced || size_forced {
            // P was reset above: recompute P H^T and S.
            ekf::joseph_update(&mut c.x, &mut c.p, &h, &nu, &r)
        } else {
            ekf::joseph_update_with(&mut c.x, &mut c.p, &h, &pht, &s, &nu, &r)
        };
        if result.is_err() {
            c.numerical_faults += 1;
            return FuseOutcome::Rejected(Rejection::Numerical);
        }
        self.limit(&mut c.p);
        if center.fused() {
            c.last_fix_s = t_s;
            c.frames_since_init = c.frames_since_init.saturating_add(1);
        }
        FuseOutcome::Updated(report)
    }

    /// (Re)initialises the relative position from a frame: the range along the centre ray
    /// from the pixel size, else from a recent altimeter reading, else (reacquisition) from
    /// the current height estimate; the heading from the image heading.
    fn initialize(
        &self,
        c: &mut Core<N>,
        t_s: f64,
        m: &CameraMeasurement,
        kind: InitKind,
    ) -> FuseOutcome {
        let prm = &self.params;
        let (phi, theta) = (c.x[PHI], c.x[THETA]);
        let cam = &self.camera;
        let recent_alt = c
            .last_alt
            .filter(|(ta, _)| (t_s - ta).abs() <= prm.init.altimeter_max_age_s);
        let p = if let Some(s) = m.size_px.filter(|_| prm.camera.size_enabled) {
            cam.position_from_size(phi, theta, m.center_px, s)
        } else if let Some((_, r)) = recent_alt {
            let h = r * phi.cos() * theta.cos() - self.plate_height_m;
            cam.position_from_height(phi, theta, m.center_px, h)
        } else if c.initialized {
            cam.position_from_height(phi, theta, m.center_px, -c.x[PZ])
        } else {
            return FuseOutcome::Rejected(Rejection::NoRange);
        };
        let Some(p) = p.filter(|p| p.iter().all(|v| v.is_finite())) else {
            return FuseOutcome::Rejected(Rejection::Geometry);
        };
        c.x[PX] = p.x;
        c.x[PY] = p.y;
        c.x[PZ] = p.z;
        let sp = prm.init.position_sigma_m.powi(2);
        let sz = (prm.init.range_sigma_frac * p.z.abs()).powi(2);
        Self::reset_block(&mut c.p, &[PX, PY, PZ], &[sp, sp, sz]);
        if kind == InitKind::First {
            let sv = prm.init.velocity_sigma_mps.powi(2);
            c.x[VX] = 0.0;
            c.x[VY] = 0.0;
            c.x[VZ] = 0.0;
            Self::reset_block(&mut c.p, &[VX, VY, VZ], &[sv, sv, sv]);
        }
        let sh = prm.init.heading_sigma_rad.powi(2);
        if let Some(h) = m.heading_rad.filter(|_| prm.camera.heading_enabled) {
            if kind == InitKind::First || c.p[(PSI, PSI)] > sh {
                c.x[PSI] = cam.psi_rel_from_heading(&nav(&c.x), h);
                Self::reset_block(&mut c.p, &[PSI], &[sh]);
            }
        }
        self.limit(&mut c.p);
        c.initialized = true;
        c.last_fix_s = t_s;
        c.frames_since_init = 1;
        c.gate_runs[RUN_CENTER] = 0;
        c.gate_runs[RUN_HEADING] = 0;
        c.gate_runs[RUN_SIZE] = 0;
        FuseOutcome::Initialized(kind)
    }
}
