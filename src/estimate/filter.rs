//! The filter over one state layout, [`Filter`]: prediction from the IMU and the event
//! machinery (delayed fusion through the history, time checks, counting), written once for
//! every [`Layout`]. The measurement updates live beside their models, one file per
//! measurement as in PX4's ekf2 ([`super::fuse_altimeter`], [`super::fuse_camera`],
//! [`super::fuse_accel`]); the machinery applies them through the traits below
//! (`AltimeterUpdate`, `CameraUpdate`, `SpecificForceUpdate`), so it depends on none of
//! them. The initialisation is in `init.rs`, the report types in [`super::report`].
//!
//! Timing convention: an IMU sample at `t_k` is held (zero-order hold) until the next sample;
//! the filter propagates with the held input to whatever time the next event carries (an IMU
//! sample or a measurement's capture time), so a measurement between two IMU samples is fused
//! at its own time, on time or late alike.

use nalgebra::{SMatrix, SVector, Vector3};

use super::beard9::{self, ImuInput, Model, TargetFeedforward};
use super::camera_model::{CameraMeasurement, CameraModel, CameraSet, ZHEADING, ZSIZE, ZU, ZV};
use super::history::History;
use super::imu_bias::{BAX, BGX, NXB};
use super::kalman;
use super::layout::Layout;
use super::lpf::Lpf3;
use super::params::{AccelZInput, EstimatorParams, FilterModel, ImuInputForm, TargetAccelInput};
use super::report::{
    Counters, Estimate, EstimateError, FullState, FuseOutcome, GateDecision, ImuBiasEstimate,
    InitKind, PartReport, Rejection, Source, Status, UpdateReport,
};
use super::state::{nav, Cov, State, NX, PHI, PSI, THETA, VX, VY, VZ};
use crate::camera::Camera;
use crate::params::Validate;

// Indices of the gate-rejection run counters.
pub(super) const RUN_ALT: usize = 0;
pub(super) const RUN_CENTER: usize = 1;
pub(super) const RUN_HEADING: usize = 2;
pub(super) const RUN_SIZE: usize = 3;

/// The robot's top plate: a square of edge `size_m` centred on the tag, aligned with it (the
/// second surface of the altimeter model, [`super::fuse_altimeter`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plate {
    /// Edge of the square plate, m.
    pub size_m: f64,
}

/// The altimeter update ([`super::fuse_altimeter`]), as the event machinery applies it.
pub(super) trait AltimeterUpdate<const N: usize> {
    /// Fuses the range `range_m` sampled at `t_s` into `c`, which is at `t_s`.
    fn fuse_altimeter(&self, c: &mut Core<N>, t_s: f64, range_m: f64) -> FuseOutcome;
}

/// The camera update ([`super::fuse_camera`]), as the event machinery applies it.
pub(super) trait CameraUpdate<const N: usize> {
    /// Fuses (or initialises from) one tag measurement captured at `t_s` into `c`.
    fn fuse_camera(&self, c: &mut Core<N>, t_s: f64, m: &CameraMeasurement) -> FuseOutcome;
    /// Fuses one frame's measurements of several tags captured at `t_s` into `c`.
    fn fuse_camera_set(&self, c: &mut Core<N>, t_s: f64, set: &CameraSet) -> FuseOutcome;
}

/// The specific-force observation of the accelerometer bias ([`super::fuse_accel`]), as the
/// event machinery applies it with every IMU sample.
pub(super) trait SpecificForceUpdate<const N: usize> {
    /// Whether this filter fuses the specific force.
    fn fuses_specific_force(&self) -> bool;
    /// Adds the held sample's horizontal specific force over `dt_s` to the window.
    fn accumulate_specific_force(&self, c: &mut Core<N>, held: &ImuInput, dt_s: f64);
    /// Fuses the window's mean once it is complete.
    fn fuse_specific_force(&self, c: &mut Core<N>) -> Option<PartReport>;
}

/// Everything the history snapshots: the part of the filter that events change.
#[derive(Debug, Clone)]
pub(super) struct Core<const N: usize> {
    pub(super) t_s: f64,
    pub(super) x: SVector<f64, N>,
    pub(super) p: SMatrix<f64, N, N>,
    pub(super) held: ImuInput,
    /// Time of the held sample.
    pub(super) held_t_s: f64,
    pub(super) initialized: bool,
    pub(super) last_fix_s: f64,
    pub(super) frames_since_init: u32,
    pub(super) gate_runs: [u32; 4],
    pub(super) last_alt: Option<(f64, f64)>,
    pub(super) numerical_faults: u64,
    /// The specific-force window ([`super::fuse_accel`]): time integral of the held
    /// `(a_x, a_y)` and the time it spans.
    pub(super) sf_sum: [f64; 2],
    pub(super) sf_window_s: f64,
    /// The window's time integral of the predicted drag `(d_x, d_y)` and whether every
    /// sample of it had one (the target's motion known).
    pub(super) sf_drag_sum: [f64; 2],
    pub(super) sf_drag_known: bool,
    /// The window's time integral of the drag's variance from the velocity's, `J P_vv J^T`.
    pub(super) sf_drag_var_sum: nalgebra::Matrix2<f64>,
    /// Whether a sample of the window came before the first fix (with a drag model).
    pub(super) sf_pre_fix: bool,
}

#[derive(Debug, Clone, Copy)]
pub(super) enum Event {
    Imu(ImuInput),
    Altimeter(f64),
    Camera(CameraMeasurement),
    /// Several tags of one frame.
    CameraSet(CameraSet),
    /// Marks a state set by [`Filter::reset_to`].
    Reset,
}

/// Read-only configuration shared by all event applications.
#[derive(Debug, Clone)]
pub(super) struct Ctx<const N: usize, L> {
    pub(super) params: EstimatorParams,
    pub(super) model: Model,
    pub(super) camera: CameraModel,
    pub(super) plate_height_m: f64,
    /// The plate's footprint for the two-surface altimeter model (`None`: ground only).
    pub(super) plate: Option<Plate>,
    pub(super) floor: [f64; N],
    pub(super) ceiling: [f64; N],
    pub(super) layout: std::marker::PhantomData<L>,
}

/// The continuous-discrete EKF of section 6.6 with the robustness machinery described in
/// the module docs of [`crate::estimate`], for one state layout `L` of dimension `N`.
#[derive(Debug, Clone)]
pub struct Filter<const N: usize, L: Layout<N>> {
    pub(super) ctx: Ctx<N, L>,
    core: Core<N>,
    history: History<Core<N>, Event>,
    counters: Counters,
    rates: Lpf3,
    /// Low-passed accelerometer, for [`Filter::external_accel_v1_mps2`].
    accel: Lpf3,
    last_imu_s: Option<f64>,
    pub(super) last_alt_s: Option<f64>,
    pub(super) last_cam_s: Option<f64>,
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
                .with_center_model(params.camera.center_model)
                .with_corner_model(params.camera.corner_model),
            plate_height_m,
            plate: None,
            floor,
            ceiling,
            layout: std::marker::PhantomData,
        };
        let core = ctx.initial_core();
        Ok(Self {
            rates: Lpf3::new(params.lpf.gyro_cutoff_hz),
            accel: Lpf3::new(params.lpf.accel_cutoff_hz),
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
        self.accel.update(t_s, &accel_mps2);
        let input = ImuInput {
            gyro_radps,
            accel_mps2,
            target: target_ff,
        };
        if self.last_imu_s.is_none() {
            self.core.t_s = t_s;
            self.core.held = input;
            self.core.held_t_s = t_s;
            self.history.push(t_s, Event::Imu(input), self.core.clone());
        } else {
            let out = self.insert(t_s, Event::Imu(input));
            if out.report().is_some_and(|r| r.specific_force.is_some()) {
                self.count(Source::SpecificForce, &out);
            }
            self.reapply_interval();
        }
        self.last_imu_s = Some(t_s);
        self.history
            .prune(t_s - self.ctx.params.timing.history_s.max(1e-9));
        self.counters.accepted[Source::Imu as usize] += 1;
        Ok(())
    }

    /// With `measurement_lookahead`: the measurements applied since the previous IMU sample
    /// were propagated to with that sample held; now that the sample closing their interval
    /// has arrived, they and it are re-applied from the previous sample's snapshot with the
    /// interval's input (their outcomes were reported when they were applied; the re-applied
    /// updates differ only by the hold's error).
    fn reapply_interval(&mut self) {
        let prm = &self.ctx.params.prediction;
        if !(prm.measurement_lookahead && prm.imu_input == ImuInputForm::Linear) {
            return;
        }
        let is_imu = |e: &Event| matches!(e, Event::Imu(_));
        let newest = self.history.len().saturating_sub(1);
        let Some(prev) = self
            .history
            .last_index_where(|e| is_imu(e))
            .filter(|&i| i == newest)
            .and_then(|_| {
                (0..newest)
                    .rev()
                    .find(|&i| self.history.event_holds_at(i, is_imu))
            })
        else {
            return;
        };
        if prev + 1 >= newest {
            return;
        }
        let ctx = &self.ctx;
        if let Some(core) = self.history.replay_from(prev + 1, is_imu, |c, t, e, next| {
            ctx.apply_next(c, t, e, next);
        }) {
            self.core = core;
        }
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
    pub(super) fn check_time(
        &self,
        t_s: f64,
        last_same_sensor: Option<f64>,
    ) -> Result<(), Rejection> {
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

    /// Applies an event now or, if it is older than the current estimate, at its time
    /// through the history.
    pub(super) fn insert(&mut self, t_s: f64, event: Event) -> FuseOutcome {
        if t_s >= self.core.t_s {
            let out = self.ctx.apply(&mut self.core, t_s, &event);
            self.history.push(t_s, event, self.core.clone());
            return out;
        }
        let n_after = self.history.len() - self.history.count_at_or_before(t_s);
        let ctx = &self.ctx;
        match self.history.insert_and_replay_next(
            t_s,
            event,
            |e| matches!(e, Event::Imu(_)),
            |c, t, e, _replay, next| ctx.apply_next(c, t, e, next),
        ) {
            Some((out, core)) => {
                self.core = core;
                self.counters.delayed_events += 1;
                self.counters.replayed_events += n_after as u64;
                out
            }
            None => FuseOutcome::Rejected(Rejection::Stale),
        }
    }

    pub(super) fn count(&mut self, source: Source, out: &FuseOutcome) {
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
                    (Source::SpecificForce, u.specific_force),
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
        let mut full = FullState {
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

    /// The external (non-thrust) acceleration acting on the quadrotor, resolved in the
    /// vehicle-1 frame, m/s^2: the low-passed horizontal specific force minus the estimated
    /// accelerometer bias, rotated by the estimated roll and pitch, `R_b^v1 (a_x - b_a,x,
    /// a_y - b_a,y, 0)` (the thrust acts along body z, see [`super::fuse_accel`]). A gust's
    /// force per unit mass, which a controller can cancel. `None` for a filter without an
    /// accelerometer bias (`beard9`) or before the first IMU sample.
    pub fn external_accel_v1_mps2(&self) -> Option<nalgebra::Vector2<f64>> {
        if N < NXB {
            return None;
        }
        let a = self.accel.output()?;
        let x = &self.core.x;
        let (ax, ay) = (a.x - x[BAX], a.y - x[BAX + 1]);
        let r = crate::frames::body_from_vehicle1(x[PHI], x[THETA]).transpose();
        Some(nalgebra::Vector2::new(
            r[(0, 0)] * ax + r[(0, 1)] * ay,
            r[(1, 0)] * ax + r[(1, 1)] * ay,
        ))
    }

    /// The measurement model in use.
    pub fn camera_model(&self) -> &CameraModel {
        &self.ctx.camera
    }

    /// The propagation model in use.
    pub fn model(&self) -> &Model {
        &self.ctx.model
    }

    /// The parameters the filter is built with.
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
        kalman::symmetrize(&mut c.p);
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
/// The gyro, accelerometer and target feedforward linearly interpolated at `t_s` between the
/// sample `a` (at `ta_s`) and `b` (at `tb_s`); the feedforward is `a`'s unless both have one.
/// Falls back to `a` when the interval is degenerate (the first sample, or equal times).
fn interpolate(a: &ImuInput, ta_s: f64, b: &ImuInput, tb_s: f64, t_s: f64) -> ImuInput {
    let span = tb_s - ta_s;
    if !(span.is_finite() && span > 0.0) {
        return *a;
    }
    let w = ((t_s - ta_s) / span).clamp(0.0, 1.0);
    ImuInput {
        gyro_radps: a.gyro_radps + (b.gyro_radps - a.gyro_radps) * w,
        accel_mps2: a.accel_mps2 + (b.accel_mps2 - a.accel_mps2) * w,
        target: match (a.target, b.target) {
            (Some(fa), Some(fb)) => Some(TargetFeedforward {
                speed_mps: fa.speed_mps + (fb.speed_mps - fa.speed_mps) * w,
                accel_mps2: fa.accel_mps2 + (fb.accel_mps2 - fa.accel_mps2) * w,
                yaw_rate_radps: fa.yaw_rate_radps + (fb.yaw_rate_radps - fa.yaw_rate_radps) * w,
            }),
            _ => a.target,
        },
    }
}

/// The mean of the target's `u1` over the interval from the sample `a` (at `ta_s`) to `b`
/// (at `tb_s`): the change of the communicated speed over the interval's length
/// ([`TargetAccelInput::SpeedDifference`]); `None` without both speeds or a positive interval.
fn mean_target_accel(a: &ImuInput, ta_s: f64, b: &ImuInput, tb_s: f64) -> Option<f64> {
    let span = tb_s - ta_s;
    let (fa, fb) = (a.target?, b.target?);
    (span.is_finite() && span > 0.0).then(|| (fb.speed_mps - fa.speed_mps) / span)
}
impl<const N: usize, L: Layout<N>> Ctx<N, L> {
    pub(super) fn valid(&self, c: &Core<N>) -> bool {
        c.initialized
            && c.frames_since_init >= self.params.camera.frames_to_valid
            && c.t_s - c.last_fix_s <= self.params.timing.lost_timeout_s
    }

    pub(super) fn limit(&self, p: &mut SMatrix<f64, N, N>) {
        kalman::limit_variances(p, &self.floor, &self.ceiling);
    }

    /// Advances `c` to `t_s` and applies `event`.
    pub(super) fn apply(&self, c: &mut Core<N>, t_s: f64, event: &Event) -> FuseOutcome {
        self.apply_next(c, t_s, event, None)
    }

    /// [`Ctx::apply`] knowing `next`, the IMU sample after `event` (and its time) if it has
    /// arrived: with `measurement_lookahead` a measurement inside the interval is then
    /// propagated to with the interval's input instead of the held sample.
    pub(super) fn apply_next(
        &self,
        c: &mut Core<N>,
        t_s: f64,
        event: &Event,
        next: Option<(&Event, f64)>,
    ) -> FuseOutcome {
        let t0 = c.t_s;
        let prm = &self.params.prediction;
        let linear = prm.imu_input == ImuInputForm::Linear;
        // The input from the last event to this one: the held sample, or with `linear` and
        // the sample closing the interval (this event or, with the lookahead, the next one)
        // the interval's input at the segment's midpoint.
        let input = match (event, next) {
            (Event::Imu(u), _) if linear => self.interval_input(c, u, t_s, 0.5 * (t0 + t_s)),
            (_, Some((Event::Imu(u), tb))) if linear && prm.measurement_lookahead => {
                self.interval_input(c, u, tb, 0.5 * (t0 + t_s))
            }
            _ => c.held,
        };
        self.advance(c, t_s, &input);
        let sf = self.fuses_specific_force();
        if sf {
            self.accumulate_specific_force(c, &input, c.t_s - t0);
        }
        match event {
            Event::Imu(u) => {
                self.add_input_steps(c, t_s, u);
                c.held = *u;
                c.held_t_s = t_s;
                FuseOutcome::Updated(UpdateReport {
                    specific_force: if sf {
                        self.fuse_specific_force(c)
                    } else {
                        None
                    },
                    ..Default::default()
                })
            }
            Event::Reset => FuseOutcome::Updated(UpdateReport::default()),
            Event::Altimeter(r) => self.fuse_altimeter(c, t_s, *r),
            Event::Camera(m) => self.fuse_camera(c, t_s, m),
            Event::CameraSet(set) => self.fuse_camera_set(c, t_s, set),
        }
    }

    /// The input between the held sample and `b` (at `tb_s`) at time `t_s` with the `linear`
    /// IMU input: interpolated, the thrust from `b` ([`AccelZInput::NextSample`]) and the
    /// target's `u1` from its speed change ([`TargetAccelInput::SpeedDifference`]) if so
    /// configured.
    fn interval_input(&self, c: &Core<N>, b: &ImuInput, tb_s: f64, t_s: f64) -> ImuInput {
        let prm = &self.params.prediction;
        let mut i = interpolate(&c.held, c.held_t_s, b, tb_s, t_s);
        if prm.accel_z_input == AccelZInput::NextSample {
            i.accel_mps2.z = b.accel_mps2.z;
        }
        if prm.target_accel_input == TargetAccelInput::SpeedDifference {
            if let (Some(u1), Some(ff)) = (
                mean_target_accel(&c.held, c.held_t_s, b, tb_s),
                i.target.as_mut(),
            ) {
                ff.accel_mps2 = u1;
            }
        }
        i
    }

    /// The input-step model ([`beard9::step_second_moment`]): the change of the communicated
    /// target input and of the measured specific force from the held sample to `u` (at
    /// `t_s`), each taken as a step at an unknown instant inside the interval.
    fn add_input_steps(&self, c: &mut Core<N>, t_s: f64, u: &ImuInput) {
        if !self.params.process_noise.input_steps {
            return;
        }
        let h = t_s - c.held_t_s;
        if !(h.is_finite() && h > 0.0) {
            return;
        }
        let linear = self.params.prediction.imu_input == ImuInputForm::Linear;
        let k2 = beard9::step_second_moment(h, linear);
        // The relative acceleration's step in vehicle-1: the quadrotor's specific force
        // (the 9-state model reads a_z only) minus the target's.
        // With the thrust taken from the next sample its changes fall at the sample
        // instants: only the other axes' changes (external forces) are steps at unknown
        // instants.
        let mut d_body = u.accel_mps2 - c.held.accel_mps2;
        if self.params.prediction.accel_z_input == AccelZInput::NextSample {
            d_body.z = 0.0;
        }
        let mut da = self.specific_force_v1(c, &d_body);
        let mut dpsi = 0.0;
        if let (Some(a), Some(mut b)) = (c.held.target, u.target) {
            // With the speed difference, a step of u1 is integrated exactly: only the turn
            // (V_t u2) can step at an unknown instant.
            if self.params.prediction.target_accel_input == TargetAccelInput::SpeedDifference {
                b.accel_mps2 = a.accel_mps2;
            }
            let (acc_a, _) = a.accel_v1(c.x[PSI]);
            let (acc_b, _) = b.accel_v1(c.x[PSI]);
            da.x -= acc_b[0] - acc_a[0];
            da.y -= acc_b[1] - acc_a[1];
            dpsi = -(b.yaw_rate_radps - a.yaw_rate_radps);
        }
        let e = [da.x, da.y, da.z, dpsi];
        let idx = [VX, VY, VZ, PSI];
        for i in 0..4 {
            for j in 0..4 {
                c.p[(idx[i], idx[j])] += k2 * e[i] * e[j];
            }
        }
    }

    /// A body-axes specific-force change resolved in vehicle-1 at the current attitude (for
    /// the 9-state model, its z component only: that model does not read a_x, a_y).
    fn specific_force_v1(&self, c: &Core<N>, d_body: &Vector3<f64>) -> Vector3<f64> {
        let d = match L::MODEL {
            FilterModel::Beard9 => Vector3::new(0.0, 0.0, d_body.z),
            FilterModel::ImuBias => *d_body,
        };
        crate::frames::body_from_vehicle1(c.x[PHI], c.x[THETA]).transpose() * d
    }

    /// Propagates with `input` from `c.t_s` to `t_s` in equal Euler sub-steps no longer
    /// than `max_substep_s`; a non-finite result is undone and counted.
    fn advance(&self, c: &mut Core<N>, t_s: f64, input: &ImuInput) {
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
            L::propagate(&self.model, &self.params, &mut c.x, &mut c.p, input, h);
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
    pub(super) fn reset_block(p: &mut SMatrix<f64, N, N>, idx: &[usize], var: &[f64]) {
        for (&i, &v) in idx.iter().zip(var) {
            for j in 0..N {
                p[(i, j)] = 0.0;
                p[(j, i)] = 0.0;
            }
            p[(i, i)] = v;
        }
    }

    pub(super) fn gate(&self, nis: f64, gate: f64, run: &mut u32, max_run: u32) -> GateDecision {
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
}
