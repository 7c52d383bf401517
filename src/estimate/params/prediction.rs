//! `[prediction]` and `[process_noise]`: the propagation model's form, its inputs between
//! IMU samples, its sub-steps and the noise densities that drive `Q`.

use crate::params::{self, FieldError, Validate};
use serde::{Deserialize, Serialize};

/// Which form of `f(x, u)` (section 6.6) the prediction uses.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ModelForm {
    /// The full propagation model from eqs. (35)-(37) and (18).
    Full,
    /// The small-angle model printed after it (`theta a_z`, `-phi a_z`, `p`, `q`, `r`).
    SmallAngle,
}

/// Prediction (Algorithm 2, lines 4-8).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PredictionParams {
    /// Full or small-angle form of `f(x, u)`.
    pub model: ModelForm,
    /// Include the rotation of the vehicle-1 frame with the quadrotor's yaw (`psi_dot x p` and
    /// `psi_dot x v` transport terms) that eqs. (20) and (33) neglect.
    pub frame_rotation: bool,
    /// Longest Euler sub-step, s: an interval `dt` is split into `ceil(dt / max_substep_s)`
    /// equal sub-steps (the `N` of Algorithm 2).
    pub max_substep_s: f64,
    /// Gravity, m/s^2.
    pub gravity_mps2: f64,
    /// How the IMU samples drive the propagation between them (`hold` is the reference's).
    pub imu_input: ImuInputForm,
    /// How a sub-step advances the state's mean (`euler` is the reference's).
    pub integration: MeanIntegration,
    /// What drives the body-z specific force (the thrust) between two samples with the
    /// `linear` input (`interpolated`: as the other axes).
    pub accel_z_input: AccelZInput,
    /// What drives the communicated target's acceleration `u1` between two samples with the
    /// `linear` input.
    pub target_accel_input: TargetAccelInput,
    /// With the `linear` input: a measurement inside an IMU interval is propagated to with
    /// the interval's interpolated input once the sample closing the interval has arrived
    /// (the events since the last sample are re-applied then; `false`: the last sample is
    /// held up to the measurement and that segment is never redone). A sonar
    /// sample due at the same instant as an IMU sample but delivered before it otherwise
    /// has the whole interval held: the attitude lags by `omega_dot h^2 / 2` (0.5 mrad in
    /// stop-and-go's pitch-up), once every 50 ms at 20 Hz, and that error stays.
    pub measurement_lookahead: bool,
}

/// The target's `u1` between two samples `a` and `b` (`h` apart) with
/// [`ImuInputForm::Linear`], when both carry the communicated motion.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum TargetAccelInput {
    /// Interpolated between `a`'s and `b`'s `u1`.
    Interpolated,
    /// `(V_t,b - V_t,a) / h`: the communicated speed's change is the integral of `u1` over the
    /// interval, so its mean is exact wherever inside the interval `u1` steps (a robot's
    /// command changes on its own clock). The interpolated `u1` leaves `D (h/2 - tau)` of
    /// velocity error for a step `D` at `tau`; stop-and-go's 1.5 m/s^2 steps fall on the
    /// sample instants, where that is `D h / 2` (6 mm/s) every time, not zero-mean.
    SpeedDifference,
}

/// The body-z specific force between two IMU samples `a` (at the interval's start) and `b`
/// (at its end), with [`ImuInputForm::Linear`].
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum AccelZInput {
    /// Interpolated between `a` and `b` like the other axes.
    Interpolated,
    /// `b`'s: the thrust is set by the command computed at `a` (a controller at the IMU rate)
    /// and, with motors much faster than a sample period, constant over the interval, and `a`
    /// was read before that command acted. So the thrust over the interval is exactly what
    /// `b` reads (body z carries the thrust alone on a drag-free airframe: `-F/m`, section
    /// 5.2). The interpolation instead lags each change of thrust by half a sample, a
    /// velocity error `Delta a_z h / 2` (6 mm/s for a 1.5 m/s^2 change at 120 Hz).
    NextSample,
}

/// The mean's integration rule over one sub-step (the covariance is `Phi P Phi^T + Q h` with
/// `Phi = I + A h` either way).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum MeanIntegration {
    /// `x += h f(x, u)`: Algorithm 2, line 6. Its error is first order in `h` and systematic
    /// while the quadrotor rotates: the velocity step uses the attitude at the start of the
    /// sub-step with the input at its midpoint, `a_z theta_dot h^2 / 2` per step, i.e.
    /// `a_z Delta_theta h / 2` over a manoeuvre (1 cm/s for stop-and-go's 0.24 rad pitch-up).
    Euler,
    /// The explicit midpoint rule (second-order Runge-Kutta): `x += h f(x + (h/2) f(x, u), u)`;
    /// its error is second order in `h`.
    Midpoint,
}

impl MeanIntegration {
    /// The rate the mean is advanced with over a sub-step of `h` (`x += h rate`), from the
    /// rate at its start `k1 = f(x, u)`: `k1` itself (Euler) or `f(x + (h/2) k1, u)`
    /// (midpoint). Written once for every state layout, which must all predict alike.
    pub fn rate<const N: usize>(
        self,
        x: &nalgebra::SVector<f64, N>,
        k1: nalgebra::SVector<f64, N>,
        h: f64,
        f: impl FnOnce(&nalgebra::SVector<f64, N>) -> nalgebra::SVector<f64, N>,
    ) -> nalgebra::SVector<f64, N> {
        match self {
            Self::Euler => k1,
            Self::Midpoint => f(&(*x + k1 * (0.5 * h))),
        }
    }
}

/// The IMU input between two samples.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ImuInputForm {
    /// Zero-order hold: a sample drives the interval after it (Algorithm 2 as printed). The
    /// attitude then lags the truth by half a sample period (`omega_dot h / 2` per unit
    /// time): 4 ms at 120 Hz, which a camera with sub-0.1 px accuracy sees.
    Hold,
    /// Linear interpolation: once the next sample has arrived, the interval between two
    /// samples is propagated with the interpolated input at each sub-interval's midpoint
    /// (the trapezoidal rule); up to a measurement inside the newest interval the last
    /// sample is held (an error quadratic in that fraction, not accumulated).
    Linear,
}

/// Continuous-time process noise: power spectral densities of the white noises driving the
/// model (units of `variance * s`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ProcessNoise {
    /// Gyro noise PSD per axis, rad^2/s (`noise_radps^2 / rate_hz`).
    pub gyro_psd_rad2_per_s: f64,
    /// Accelerometer z noise PSD, (m/s^2)^2 s (`noise_mps2^2 / rate_hz`).
    pub accel_z_psd_m2_per_s3: f64,
    /// Unmodelled horizontal specific force (drag, the neglected terms of eq. (33)) acting on
    /// the relative velocity, (m/s^2)^2 s.
    pub accel_xy_psd_m2_per_s3: f64,
    /// Unmodelled vertical acceleration, (m/s^2)^2 s.
    pub accel_vz_psd_m2_per_s3: f64,
    /// Target acceleration modelled as white noise (random-walk velocity) when no
    /// feedforward is communicated, (m/s^2)^2 s.
    pub target_accel_psd_m2_per_s3: f64,
    /// Target yaw rate as white noise (random-walk heading) without feedforward, rad^2/s.
    pub target_yaw_rate_psd_rad2_per_s: f64,
    /// Residual target acceleration noise when `V_t, u1, u2` are communicated.
    pub target_accel_psd_ff_m2_per_s3: f64,
    /// Residual target yaw-rate noise when `u2` is communicated.
    pub target_yaw_rate_psd_ff_rad2_per_s: f64,
    /// Input-step model: a change of the measured specific force or of the communicated
    /// `u1`, `V_t u2`, `u2` between two IMU samples is a step at an unknown instant inside the
    /// interval; its second moment is added to the velocity and heading covariance
    /// ([`crate::estimate::beard9::step_second_moment`]). Off in the reference's filter.
    pub input_steps: bool,
}

impl Validate for PredictionParams {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("max_substep_s", self.max_substep_s, 1e-5, 0.1)?;
        params::in_range("gravity_mps2", self.gravity_mps2, 1.0, 30.0)
    }
}

impl Validate for ProcessNoise {
    fn validate(&self) -> Result<(), FieldError> {
        params::non_negative("gyro_psd_rad2_per_s", self.gyro_psd_rad2_per_s)?;
        params::non_negative("accel_z_psd_m2_per_s3", self.accel_z_psd_m2_per_s3)?;
        params::non_negative("accel_xy_psd_m2_per_s3", self.accel_xy_psd_m2_per_s3)?;
        params::non_negative("accel_vz_psd_m2_per_s3", self.accel_vz_psd_m2_per_s3)?;
        params::non_negative(
            "target_accel_psd_m2_per_s3",
            self.target_accel_psd_m2_per_s3,
        )?;
        params::non_negative(
            "target_yaw_rate_psd_rad2_per_s",
            self.target_yaw_rate_psd_rad2_per_s,
        )?;
        params::non_negative(
            "target_accel_psd_ff_m2_per_s3",
            self.target_accel_psd_ff_m2_per_s3,
        )?;
        params::non_negative(
            "target_yaw_rate_psd_ff_rad2_per_s",
            self.target_yaw_rate_psd_ff_rad2_per_s,
        )
    }
}
