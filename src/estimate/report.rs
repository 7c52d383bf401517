//! What the estimator reports: its estimate (the navigation states with their covariance,
//! the IMU biases, every state for the NEES), the outcome of every sample and measurement
//! (accepted, gated, rejected and why), per-part innovation statistics, the counters of every
//! decision, the filter's health and its construction errors. The types are shared by every
//! state layout.

use nalgebra::{SMatrix, SVector, Vector3};
use thiserror::Error;

use super::imu_bias::NXB;
use super::kalman::nees;
use super::state::{Cov, State, NX, PHI, PSI, PX, PY, PZ, THETA, VX, VY, VZ};
use crate::frames::wrap_angle;

/// Largest state dimension of the filters ([`crate::estimate::imu_scale::NXS`]).
pub const NX_MAX: usize = 17;

/// A filter's whole state and covariance (dimension `dim`, 9, 15 or 17; entries beyond `dim`
/// are zero), for the NEES over every state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FullState {
    /// State dimension: 9, 15 or 17.
    pub dim: usize,
    /// State vector; entries beyond `dim` are zero.
    pub x: SVector<f64, NX_MAX>,
    /// Covariance; entries beyond `dim` are zero.
    pub p: SMatrix<f64, NX_MAX, NX_MAX>,
}

impl FullState {
    /// NEES of the whole state against `truth` (the first `dim` entries are used: navigation
    /// states, then gyro and accelerometer biases).
    pub fn nees(&self, truth: &SVector<f64, NX_MAX>) -> Option<f64> {
        self.nees_of(truth, self.dim)
    }

    /// NEES of the first `dim` states (9, 15 or 17, at most the filter's) with their marginal
    /// covariance, for a truth that has only those (a recording carries no scale factors).
    pub fn nees_of(&self, truth: &SVector<f64, NX_MAX>, dim: usize) -> Option<f64> {
        fn head<const D: usize>(s: &FullState, truth: &SVector<f64, NX_MAX>) -> Option<f64> {
            nees::<D>(
                &truth.fixed_rows::<D>(0).into_owned(),
                &s.x.fixed_rows::<D>(0).into_owned(),
                &s.p.fixed_view::<D, D>(0, 0).into_owned(),
            )
        }
        match dim.min(self.dim) {
            NX => head::<NX>(self, truth),
            NXB => head::<NXB>(self, truth),
            NX_MAX => nees(truth, &self.x, &self.p),
            _ => None,
        }
    }

    /// The NEES's diagnosis by state: `e_i^2 / P_ii` for each of the first `dim` states (the
    /// rest zero), with the heading error wrapped. A consistent filter averages 1 in every
    /// entry; an entry far above 1 names the state whose covariance claims too much, one far
    /// below the state it is too pessimistic about. (The full NEES also weighs the
    /// correlations, so it is not the sum of these.)
    pub fn normalized_errors_sq(&self, truth: &SVector<f64, NX_MAX>) -> [f64; NX_MAX] {
        let mut e = truth - self.x;
        e[PSI] = wrap_angle(e[PSI]);
        std::array::from_fn(|i| {
            if i < self.dim {
                e[i] * e[i] / self.p[(i, i)]
            } else {
                0.0
            }
        })
    }
}

/// Estimated IMU biases with their standard deviations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuBiasEstimate {
    /// Gyro bias, body frame, rad/s.
    pub gyro_radps: Vector3<f64>,
    /// Standard deviation of each gyro bias, rad/s.
    pub gyro_sigma_radps: Vector3<f64>,
    /// Accelerometer bias, body frame, m/s^2.
    pub accel_mps2: Vector3<f64>,
    /// Standard deviation of each accelerometer bias, m/s^2.
    pub accel_sigma_mps2: Vector3<f64>,
}

/// The filter's output: state, covariance, time and validity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Time of the estimate (the newest event fused or predicted to), s.
    pub t_s: f64,
    /// The nine navigation states and their covariance (every filter has them).
    pub x: State,
    /// Covariance of the nine navigation states.
    pub p: Cov,
    /// The filter has a fix on the tag and it is not older than the lost timeout.
    pub valid: bool,
    /// The IMU biases, for a filter that estimates them.
    pub imu_bias: Option<ImuBiasEstimate>,
    /// Every state, for consistency checks.
    pub full: FullState,
}

impl Estimate {
    /// Relative position `p` (quadrotor relative to the tag, vehicle-1), m.
    pub fn position_m(&self) -> Vector3<f64> {
        Vector3::new(self.x[PX], self.x[PY], self.x[PZ])
    }
    /// Relative velocity resolved in vehicle-1, m/s.
    pub fn velocity_mps(&self) -> Vector3<f64> {
        Vector3::new(self.x[VX], self.x[VY], self.x[VZ])
    }
    /// Roll `phi`, rad.
    pub fn roll_rad(&self) -> f64 {
        self.x[PHI]
    }
    /// Pitch `theta`, rad.
    pub fn pitch_rad(&self) -> f64 {
        self.x[THETA]
    }
    /// `psi_rel = psi - psi_t`, rad.
    pub fn psi_rel_rad(&self) -> f64 {
        self.x[PSI]
    }
    /// Standard deviation of state `i`.
    pub fn sigma(&self, i: usize) -> f64 {
        self.p[(i, i)].max(0.0).sqrt()
    }
    /// Height above the tag plate, `-p_z`, m.
    pub fn height_above_tag_m(&self) -> f64 {
        -self.x[PZ]
    }
}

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
    /// Every reason, in counter order.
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

    /// The reason's snake_case name in reports and JSON output.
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
    /// An IMU sample (propagation).
    Imu,
    /// An altimeter reading.
    Altimeter,
    /// A camera frame as a whole, and its tag-centre part.
    Camera,
    /// The heading part of a camera frame.
    Heading,
    /// The size (`eps_s`) part of a camera frame.
    Size,
    /// The horizontal specific force as an accelerometer-bias observation.
    SpecificForce,
}

impl Source {
    /// Every source, in counter order.
    pub const ALL: [Source; 6] = [
        Source::Imu,
        Source::Altimeter,
        Source::Camera,
        Source::Heading,
        Source::Size,
        Source::SpecificForce,
    ];

    /// The source's snake_case name in reports and JSON output.
    pub fn name(self) -> &'static str {
        match self {
            Source::Imu => "imu",
            Source::Altimeter => "altimeter",
            Source::Camera => "camera",
            Source::Heading => "heading",
            Source::Size => "size",
            Source::SpecificForce => "specific_force",
        }
    }
}

/// Counts of accepted and rejected inputs, by source and reason. Each delivered sample is
/// counted once, by the outcome of its first processing (a replay after a delayed
/// measurement can change a later decision but is not re-counted).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counters {
    pub(super) accepted: [u64; 6],
    rejected: [[u64; 13]; 6],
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
    /// Inputs of source `s` accepted.
    pub fn accepted(&self, s: Source) -> u64 {
        self.accepted[s as usize]
    }

    /// Inputs of source `s` rejected for reason `r`.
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

    pub(super) fn reject(&mut self, s: Source, r: Rejection) {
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
    /// Failed the gate after a run of rejections: re-admitted (see `Ekf::fuse_camera`).
    Forced,
    /// Failed the gate: not fused.
    Gated,
}

/// Innovation statistics of one measurement part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PartReport {
    /// Normalised innovation squared with the *predicted* covariance, `nu^T S^-1 nu`.
    pub nis: f64,
    /// Degrees of freedom of the innovation (the chi-square gate's dimension).
    pub dof: usize,
    /// What the gate decided.
    pub decision: GateDecision,
}

impl PartReport {
    /// Whether the part is fused (accepted or re-admitted).
    pub fn fused(&self) -> bool {
        self.decision != GateDecision::Gated
    }
}

/// Per-part results of an update.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateReport {
    /// The altimeter reading.
    pub altimeter: Option<PartReport>,
    /// The tag-centre pixel part of a camera frame.
    pub center: Option<PartReport>,
    /// The image-heading part of a camera frame.
    pub heading: Option<PartReport>,
    /// The size (`eps_s`) part of a camera frame.
    pub size: Option<PartReport>,
    /// The specific-force window fused with an IMU sample ([`super::fuse_accel`]).
    pub specific_force: Option<PartReport>,
    /// Joint NIS of all parts present in the frame (fused or not), and its dimension.
    pub camera_nis: Option<(f64, usize)>,
}

impl UpdateReport {
    fn parts(&self) -> [Option<PartReport>; 5] {
        [
            self.altimeter,
            self.center,
            self.heading,
            self.size,
            self.specific_force,
        ]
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

    /// The per-part report of an update that ran, `None` otherwise.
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
    /// See `Estimate::valid`.
    pub valid: bool,
    /// A camera frame has initialised the relative position at least once.
    pub initialized: bool,
    /// Time of the estimate, s (NaN before the first IMU sample).
    pub time_s: f64,
    /// Capture time of the last fused tag centre (or initialisation), s.
    pub last_fix_s: Option<f64>,
    /// Predictions or updates that produced non-finite numbers and were undone.
    pub numerical_faults: u64,
    /// Counts of every accept and reject decision.
    pub counters: Counters,
}

/// Construction errors.
#[derive(Debug, Error)]
pub enum EstimateError {
    /// The estimator parameters fail validation.
    #[error("estimator parameters: field `{field}`: {reason}")]
    Params {
        /// The offending field.
        field: String,
        /// Why it is invalid.
        reason: String,
    },
    /// A geometry argument is not finite or out of range (tag and plate size > 0, plate height
    /// >= 0): its name and value.
    #[error("{0} must be finite and > 0, got {1}")]
    Geometry(&'static str, f64),
}
