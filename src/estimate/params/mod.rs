//! Estimator parameters (`models/estimator.toml`): process and measurement noise, gates,
//! timeouts, history length, initialisation and covariance limits.
//!
//! Defaults are derived from the sensor noise models of `models/sensors.toml` by
//! [`EstimatorParams::from_sensor_noise`]; the shipped `models/estimator.toml` carries the same
//! numbers (a test pins the two together). The conversions are:
//! - a white noise of standard deviation `sigma` per sample at `rate_hz` has the two-sided power
//!   spectral density `sigma^2 / rate_hz` (so the variance of its integral over `T` is
//!   `sigma^2 T / rate_hz`); gyro and accelerometer noise become the PSDs that drive `Q`;
//! - the altimeter's `noise_m` is its measurement standard deviation, and its range limits are
//!   the sensor's.

use crate::params::{self, FieldError, Validate};
use serde::{Deserialize, Serialize};

use super::state::NX;

/// Which filter runs (`model = ...` at the top of `models/estimator.toml`).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum FilterModel {
    /// Beard's 9-state filter of section 6.6, the reference's algorithm.
    Beard9,
    /// 15 states: the nine of section 6.6 plus gyro and accelerometer biases, propagated
    /// with the full specific force ([`super::imu_bias`]).
    ImuBias,
}

/// Which image point the camera model predicts as the tag centre.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum CenterModel {
    /// The projection of the tag's centre (the reference's model).
    Projected,
    /// The intersection of the diagonals of the projected corners, which is what the
    /// detectors report (the homography's image of the centre); differs from the projected
    /// centre under lens distortion.
    Diagonals,
}

/// Which image quad the camera model predicts the detector to report.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum CornerModel {
    /// The projections of the tag's four border corners (the reference's model).
    Projected,
    /// Corners where straight lines fitted to the (distorted, hence bowed) border edges
    /// meet, as AprilTag's edge refinement (and OpenCV's `edges`) reports them: under barrel
    /// distortion that quad is larger than the projected corners and its diagonals meet
    /// elsewhere (k1 = -0.28: +0.095 px size, 0.18 / 0.13 px centre RMS over
    /// `tests/it/detect_distortion_model.rs`'s poses). Identical to `Projected` for an
    /// undistorted camera, where it costs nothing.
    LineFit,
}

/// Process noise and priors of the bias states (model `imu_bias`), from the IMU's datasheet
/// figures.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ImuBiasParams {
    /// Initial gyro-bias standard deviation per axis (the turn-on bias spread), rad/s.
    pub gyro_bias_sigma_radps: f64,
    /// Initial accelerometer-bias standard deviation per axis, m/s^2.
    pub accel_bias_sigma_mps2: f64,
    /// Gyro bias random walk PSD, (rad/s)^2 / s (the random-walk density squared).
    pub gyro_bias_rw_psd_rad2_per_s3: f64,
    /// Accelerometer bias random walk PSD, (m/s^2)^2 / s.
    pub accel_bias_rw_psd_m2_per_s5: f64,
    /// White-noise PSD of the horizontal accelerometer axes, (m/s^2)^2 s (the noise density
    /// squared).
    pub accel_xy_psd_m2_per_s3: f64,
    /// Unmodelled acceleration of the quadrotor on every velocity axis, (m/s^2)^2 / s. It
    /// replaces `process_noise.accel_xy_psd_m2_per_s3` and `accel_vz_psd_m2_per_s3` (the
    /// 9-state filter's allowance for the specific force it does not read): this filter
    /// integrates the measured specific force on all three axes. `"off"`: those two are used.
    #[serde(with = "crate::params::off_or")]
    pub unmodelled_accel_psd_m2_per_s3: Option<f64>,
    /// The vertical axis' unmodelled acceleration, (m/s^2)^2 / s, where it differs from the
    /// horizontal one (the thrust changes faster than the IMU samples it in a climb).
    /// `"off"`: `unmodelled_accel_psd_m2_per_s3` on all three axes.
    #[serde(with = "crate::params::off_or")]
    pub unmodelled_accel_vz_psd_m2_per_s3: Option<f64>,
}

impl Default for ImuBiasParams {
    fn default() -> Self {
        EstimatorParams::default().imu_bias
    }
}

/// `[imu_scale]` of the estimator file: the scale-factor states' prior and random walk. The
/// prior is the user's knowledge of the IMU (its datasheet or calibration report), not the
/// simulator's truth.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct ImuScaleParams {
    /// Estimate the z scale factors (17 states). Absent: off.
    #[serde(default)]
    pub enabled: bool,
    /// Prior standard deviation of the gyro z scale factor, fraction (0.002 = 0.2 %).
    #[serde(default)]
    pub gyro_z_sigma: f64,
    /// Prior standard deviation of the accelerometer z scale factor, fraction.
    #[serde(default)]
    pub accel_z_sigma: f64,
    /// Random-walk PSD of the gyro z scale factor, 1/s (0: constant).
    #[serde(default)]
    pub gyro_z_rw_psd_per_s: f64,
    /// Random-walk PSD of the accelerometer z scale factor, 1/s (0: constant).
    #[serde(default)]
    pub accel_z_rw_psd_per_s: f64,
}

/// The largest prior accepted: 10 %. A larger error is a wrong gain, to be calibrated, and
/// beyond it the first-order covariance of `1 / (1 + s)` is no longer a good model.
pub const MAX_SCALE_SIGMA: f64 = 0.1;

impl ImuScaleParams {
    /// Checks the section for the filter `model` it would extend.
    pub fn validate_for(&self, model: FilterModel) -> Result<(), FieldError> {
        if !self.enabled {
            return Ok(());
        }
        if model != FilterModel::ImuBias {
            return Err(FieldError::new(
                "enabled",
                "the scale-factor states extend model = \"imu_bias\" (the top-level `model`)",
            ));
        }
        for (name, v) in [
            ("gyro_z_sigma", self.gyro_z_sigma),
            ("accel_z_sigma", self.accel_z_sigma),
        ] {
            params::positive(name, v)?;
            if v > MAX_SCALE_SIGMA {
                return Err(FieldError::new(
                    name,
                    format!("{v} is above {MAX_SCALE_SIGMA} (10 %): calibrate the gain instead"),
                ));
            }
        }
        params::non_negative("gyro_z_rw_psd_per_s", self.gyro_z_rw_psd_per_s)?;
        params::non_negative("accel_z_rw_psd_per_s", self.accel_z_rw_psd_per_s)
    }
}

/// Detector accuracy as a function of the tag's pixel size: a table interpolated linearly in
/// `size_px` (clamped at the ends), measured with `cargo bench --bench detect_accuracy`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NoiseBySize {
    /// Tag size `eps_s`, px (increasing).
    pub size_px: Vec<f64>,
    /// Centre standard deviation per image axis, px.
    pub center_sigma_px: Vec<f64>,
    /// `eps_s` standard deviation as a fraction of `eps_s`.
    pub size_sigma_frac: Vec<f64>,
    /// Image-heading standard deviation, rad.
    pub heading_sigma_rad: Vec<f64>,
    /// Errors that are not the detector's (capture-time jitter, motion during the exposure,
    /// model mismatch) added in quadrature to the centre, px.
    pub center_floor_px: f64,
    /// ... to the size, px.
    pub size_floor_px: f64,
    /// ... to the heading, rad.
    pub heading_floor_rad: f64,
}

impl NoiseBySize {
    fn interp(&self, col: &[f64], s: f64) -> f64 {
        let x = &self.size_px;
        let n = x.len();
        if s <= x[0] || n == 1 {
            return col[0];
        }
        if s >= x[n - 1] {
            return col[n - 1];
        }
        let k = x.partition_point(|v| *v <= s).clamp(1, n - 1);
        let t = (s - x[k - 1]) / (x[k] - x[k - 1]);
        col[k - 1] + t * (col[k] - col[k - 1])
    }

    /// `(centre px, heading rad, size px)` standard deviations for a tag of `size_px`.
    pub fn sigmas(&self, size_px: f64) -> [f64; 3] {
        let s = if size_px.is_finite() { size_px } else { 0.0 };
        [
            self.interp(&self.center_sigma_px, s)
                .hypot(self.center_floor_px),
            self.interp(&self.heading_sigma_rad, s)
                .hypot(self.heading_floor_rad),
            (self.interp(&self.size_sigma_frac, s) * s).hypot(self.size_floor_px),
        ]
    }
}

impl Validate for NoiseBySize {
    fn validate(&self) -> Result<(), FieldError> {
        let n = self.size_px.len();
        if n == 0 {
            return Err(FieldError::new("size_px", "needs at least one entry"));
        }
        for (name, col) in [
            ("center_sigma_px", &self.center_sigma_px),
            ("size_sigma_frac", &self.size_sigma_frac),
            ("heading_sigma_rad", &self.heading_sigma_rad),
        ] {
            if col.len() != n {
                return Err(FieldError::new(
                    name,
                    format!("has {} entries, size_px has {n}", col.len()),
                ));
            }
            for (i, v) in col.iter().enumerate() {
                params::positive(&format!("{name}[{i}]"), *v)?;
            }
        }
        for i in 0..n {
            params::positive(&format!("size_px[{i}]"), self.size_px[i])?;
            if i > 0 && self.size_px[i] <= self.size_px[i - 1] {
                return Err(FieldError::new(format!("size_px[{i}]"), "must increase"));
            }
        }
        params::non_negative("center_floor_px", self.center_floor_px)?;
        params::non_negative("size_floor_px", self.size_floor_px)?;
        params::non_negative("heading_floor_rad", self.heading_floor_rad)
    }
}

/// Which form of `f(x, u)` (section 6.6) the prediction uses.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ModelForm {
    /// The full propagation model from eqs. (35)-(37) and (18).
    Full,
    /// The small-angle model printed after it (`theta a_z`, `-phi a_z`, `p`, `q`, `r`).
    SmallAngle,
}

/// Which camera measurement model the update uses.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum CameraModelForm {
    /// Exact projection through [`crate::camera::Camera`] (mounting, distortion, no
    /// small-angle approximation), numerical Jacobians.
    Exact,
    /// The small-angle pixel model of section 6.6, `eps_s = f S / (-p_z)`, heading `-psi_rel`
    /// (for comparison; ignores mounting offset, tilt and distortion).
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
    /// ([`super::beard9::step_second_moment`]). Off in the reference's filter.
    pub input_steps: bool,
}

/// Initial uncertainty and (re)initialisation from a camera frame.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct InitParams {
    /// Roll/pitch standard deviation at start-up (the quadrotor starts level), rad.
    pub attitude_sigma_rad: f64,
    /// Relative velocity standard deviation when the filter is first initialised, m/s.
    pub velocity_sigma_mps: f64,
    /// Lateral (x, y) position standard deviation after (re)initialisation, m.
    pub position_sigma_m: f64,
    /// Relative range standard deviation of the initial height (from the tag size or the
    /// altimeter), as a fraction of the height.
    pub range_sigma_frac: f64,
    /// Relative heading standard deviation when initialised from an image heading, rad.
    pub heading_sigma_rad: f64,
    /// Oldest altimeter reading usable for the initial height, s.
    pub altimeter_max_age_s: f64,
}

/// Altimeter update (eq. 54).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AltimeterFusion {
    /// Fuse the altimeter.
    pub enabled: bool,
    /// Range noise standard deviation, m.
    pub sigma_m: f64,
    /// Chi-square gate on the 1-dof NIS.
    pub gate_chi2: f64,
    /// After this many consecutive gate rejections the next reading is fused ungated.
    pub max_consecutive_rejections: u32,
    /// Valid range window of the sensor, m.
    pub min_range_m: f64,
    /// Upper end of the valid range window, m.
    pub max_range_m: f64,
    /// The sonar also returns the robot's top plate: predict the range to the plate while
    /// the beam is on it, to the ground otherwise (needs the plate size, see
    /// [`super::Ekf::with_plate`]); off = range to the ground only (the reference's model).
    pub plate_echo: bool,
    /// Sonar beam half-angle, deg (the footprint's radius is `range tan(half_angle)`).
    pub beam_half_angle_deg: f64,
    /// The surface is ambiguous while the beam edge is within this many standard deviations
    /// of the plate edge; then the hypothesis with the smaller NIS inside its gate wins.
    pub footprint_sigmas: f64,
}

/// The horizontal specific force as an observation of the accelerometer bias (model
/// `imu_bias`, [`super::fuse_accel`]). The rotors' thrust acts along body z (section 5.2: the
/// accelerometer of this drag-free airframe reads `(0, 0, -F/m)` at any attitude), so the
/// x/y axes read their bias plus whatever external force acts (a gust, wind, rotor drag).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SpecificForceFusion {
    /// Fuse the horizontal specific force.
    pub enabled: bool,
    /// The x/y samples are averaged over this window and fused once per window, s.
    pub window_s: f64,
    /// Standard deviation of the unmodelled horizontal specific force in one window's mean
    /// (rotor drag, vibration, thrust misalignment), m/s^2, added in quadrature to the
    /// accelerometer's own white noise over the window.
    pub external_sigma_mps2: f64,
    /// Chi-square gate on the 2-dof NIS. A larger external force (a gust, steady wind) fails
    /// it and is never re-admitted: it is a real force, which the propagation already takes
    /// from the accelerometer, not a bias.
    pub gate_chi2: f64,
}

impl SpecificForceFusion {
    /// Off: parameter files written before the observation existed keep their meaning.
    pub fn off() -> Self {
        Self {
            enabled: false,
            window_s: 0.1,
            external_sigma_mps2: 0.005,
            gate_chi2: CHI2_999_DOF2,
        }
    }
}

impl Validate for SpecificForceFusion {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("window_s", self.window_s, 1e-3, 10.0)?;
        params::non_negative("external_sigma_mps2", self.external_sigma_mps2)?;
        params::in_range("gate_chi2", self.gate_chi2, 0.1, 1e6)
    }
}

/// Camera update (eqs. 55-57 and the pixel size).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraFusion {
    /// Fuse camera frames.
    pub enabled: bool,
    /// Exact or small-angle camera measurement model.
    pub model: CameraModelForm,
    /// Tag-centre pixel noise per axis, px.
    pub pixel_sigma_px: f64,
    /// Chi-square gate on the 2-dof centre NIS.
    pub center_gate_chi2: f64,
    /// Fuse the image heading.
    pub heading_enabled: bool,
    /// Image heading noise, rad.
    pub heading_sigma_rad: f64,
    /// Chi-square gate on the 1-dof heading NIS.
    pub heading_gate_chi2: f64,
    /// Fuse the pixel size `eps_s`.
    pub size_enabled: bool,
    /// Pixel size (`eps_s`) noise, px.
    pub size_sigma_px: f64,
    /// Chi-square gate on the 1-dof size NIS.
    pub size_gate_chi2: f64,
    /// After this many consecutive gate rejections of a part the next one is re-admitted.
    pub max_consecutive_rejections: u32,
    /// A re-admitted centre with a NIS above this re-initialises the position instead of
    /// being fused (a persistent gross error rather than a run of large but plausible
    /// innovations).
    pub forced_reinit_nis: f64,
    /// Central-difference steps of the numerical Jacobian: position states, m ...
    pub jacobian_step_m: f64,
    /// ... and angle states, rad.
    pub jacobian_step_rad: f64,
    /// Camera frames fused since (re)initialisation before the estimate is flagged valid.
    pub frames_to_valid: u32,
    /// The image point predicted as the centre.
    pub center_model: CenterModel,
    /// The quad predicted as the detector's corners (centre, size and heading follow it).
    pub corner_model: CornerModel,
    /// Noise from the detector's measured accuracy by tag size; `"off"`: the constant
    /// `pixel_sigma_px`, `heading_sigma_rad` and `size_sigma_px`.
    #[serde(with = "crate::params::off_or")]
    pub noise_by_size: Option<NoiseBySize>,
}

/// Time handling: history for delayed fusion, admissible delays, target-lost timeout.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TimingParams {
    /// Length of the state/input history kept for delayed fusion, s.
    pub history_s: f64,
    /// Oldest admissible measurement, relative to the newest IMU sample, s (<= history_s).
    pub max_delay_s: f64,
    /// A measurement stamped later than the newest IMU sample by more than this is rejected.
    pub future_tolerance_s: f64,
    /// Without a fused camera frame for this long the estimate is flagged invalid and the
    /// next frame re-initialises the relative position.
    pub lost_timeout_s: f64,
}

/// Covariance limits applied after every prediction and update.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CovarianceLimits {
    /// Per-state variance floor (state order `p, v, phi, theta, psi`).
    pub variance_floor: [f64; NX],
    /// Per-state variance ceiling: a larger variance is scaled down with its row and column
    /// (which keeps `P` positive semi-definite) so a long coast cannot overflow.
    pub variance_ceiling: [f64; NX],
}

/// Low-pass filter for the body rates, eqs. (45)-(48).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LpfParams {
    /// Cut-off frequency `a / (2 pi)`, Hz.
    pub gyro_cutoff_hz: f64,
    /// Cut-off of the accelerometer low-pass behind the external-acceleration estimate
    /// ([`super::Ekf::external_accel_v1_mps2`]), Hz.
    pub accel_cutoff_hz: f64,
}

/// Everything the estimator reads from `models/estimator.toml`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EstimatorParams {
    /// Which filter: `beard9` (section 6.6) or `imu_bias` (15 states).
    pub model: FilterModel,
    /// `[prediction]`: the propagation model, its sub-steps and inputs.
    pub prediction: PredictionParams,
    /// `[process_noise]`: the noise densities of the prediction model.
    pub process_noise: ProcessNoise,
    /// `[init]`: (re)initialisation from a camera frame.
    pub init: InitParams,
    /// `[altimeter]`: altimeter update (eq. 54).
    pub altimeter: AltimeterFusion,
    /// `[camera]`: camera update (eqs. 55-57).
    pub camera: CameraFusion,
    /// `[timing]`: history, admissible delays, lost timeout.
    pub timing: TimingParams,
    /// `[covariance]`: variance floors and ceilings.
    pub covariance: CovarianceLimits,
    /// `[lpf]`: gyro and accelerometer low-pass filters.
    pub lpf: LpfParams,
    /// Bias-state noise and priors (used by `imu_bias`).
    pub imu_bias: ImuBiasParams,
    /// The horizontal specific force as an accelerometer-bias observation (`imu_bias`).
    pub specific_force: SpecificForceFusion,
    /// IMU scale-factor states (`[imu_scale]`, [`super::imu_scale`]); off when absent.
    #[serde(default)]
    pub imu_scale: ImuScaleParams,
}

/// The sensor noise figures the defaults derive from (the numbers of `models/sensors.toml`,
/// in datasheet units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    /// Gyro white-noise density, rad/s/sqrt(Hz).
    pub gyro_noise_density: f64,
    /// Gyro bias random-walk density, rad/s^2/sqrt(Hz).
    pub gyro_bias_random_walk: f64,
    /// Gyro turn-on bias standard deviation, rad/s.
    pub gyro_turn_on_bias_sigma: f64,
    /// Accelerometer white-noise density, m/s^2/sqrt(Hz).
    pub accel_noise_density: f64,
    /// Accelerometer bias random-walk density, m/s^3/sqrt(Hz).
    pub accel_bias_random_walk: f64,
    /// Accelerometer turn-on bias standard deviation, m/s^2.
    pub accel_turn_on_bias_sigma: f64,
    /// Altimeter noise standard deviation, m.
    pub altimeter_noise_m: f64,
    /// Altimeter dead zone (nearest valid range), m.
    pub altimeter_min_range_m: f64,
    /// Altimeter's farthest valid range, m.
    pub altimeter_max_range_m: f64,
}

impl SensorNoise {
    /// The figures of the shipped `models/sensors.toml` (ADIS16448 as modelled by RotorS and
    /// PX4's SITL, see that file).
    pub const SHIPPED: SensorNoise = SensorNoise {
        gyro_noise_density: 3.3936957677667e-4,
        gyro_bias_random_walk: 3.878509448876288e-5,
        gyro_turn_on_bias_sigma: 8.726646259971648e-3,
        accel_noise_density: 4.0e-3,
        accel_bias_random_walk: 6.0e-3,
        accel_turn_on_bias_sigma: 0.196,
        altimeter_noise_m: 0.01,
        altimeter_min_range_m: 0.2,
        altimeter_max_range_m: 7.0,
    };
}

/// The bias-aware filter's unmodelled acceleration PSD, (m/s^2)^2 / s (see
/// `models/estimator.toml`).
pub const UNMODELLED_ACCEL_PSD: f64 = 1e-6;
/// Its vertical counterpart (see `models/estimator.toml`).
pub const UNMODELLED_ACCEL_VZ_PSD: f64 = 5e-6;

/// Chi-square 99.9% quantiles used as the default gates.
pub const CHI2_999_DOF1: f64 = 10.828;
/// Chi-square 99.9% quantile with 2 degrees of freedom.
pub const CHI2_999_DOF2: f64 = 13.816;

impl EstimatorParams {
    /// Defaults with the noise-derived entries computed from `s` (see the module docs); the
    /// remaining entries are engineering choices documented in `models/estimator.toml`.
    pub fn from_sensor_noise(s: &SensorNoise) -> Self {
        Self {
            model: FilterModel::ImuBias,
            prediction: PredictionParams {
                model: ModelForm::Full,
                frame_rotation: true,
                max_substep_s: 0.01,
                gravity_mps2: 9.81,
                imu_input: ImuInputForm::Linear,
                integration: MeanIntegration::Midpoint,
                accel_z_input: AccelZInput::NextSample,
                target_accel_input: TargetAccelInput::SpeedDifference,
                measurement_lookahead: true,
            },
            process_noise: ProcessNoise {
                gyro_psd_rad2_per_s: s.gyro_noise_density.powi(2),
                accel_z_psd_m2_per_s3: s.accel_noise_density.powi(2),
                accel_xy_psd_m2_per_s3: 0.01,
                accel_vz_psd_m2_per_s3: 0.01,
                target_accel_psd_m2_per_s3: 0.25,
                target_yaw_rate_psd_rad2_per_s: 0.05,
                target_accel_psd_ff_m2_per_s3: 1e-7,
                target_yaw_rate_psd_ff_rad2_per_s: 1e-8,
                input_steps: true,
            },
            init: InitParams {
                attitude_sigma_rad: 0.035,
                velocity_sigma_mps: 1.0,
                position_sigma_m: 0.1,
                range_sigma_frac: 0.1,
                heading_sigma_rad: 0.1,
                altimeter_max_age_s: 0.5,
            },
            altimeter: AltimeterFusion {
                enabled: true,
                sigma_m: s.altimeter_noise_m,
                gate_chi2: CHI2_999_DOF1,
                max_consecutive_rejections: 10,
                min_range_m: s.altimeter_min_range_m,
                max_range_m: s.altimeter_max_range_m,
                plate_echo: true,
                beam_half_angle_deg: 10.0,
                footprint_sigmas: 3.0,
            },
            camera: CameraFusion {
                enabled: true,
                model: CameraModelForm::Exact,
                pixel_sigma_px: 0.5,
                center_gate_chi2: CHI2_999_DOF2,
                heading_enabled: true,
                heading_sigma_rad: 0.02,
                heading_gate_chi2: CHI2_999_DOF1,
                size_enabled: true,
                size_sigma_px: 0.4,
                size_gate_chi2: CHI2_999_DOF1,
                max_consecutive_rejections: 5,
                forced_reinit_nis: 400.0,
                jacobian_step_m: 1e-4,
                jacobian_step_rad: 1e-5,
                frames_to_valid: 2,
                center_model: CenterModel::Diagonals,
                corner_model: CornerModel::LineFit,
                noise_by_size: Some(NoiseBySize::measured()),
            },
            timing: TimingParams {
                history_s: 0.3,
                max_delay_s: 0.25,
                future_tolerance_s: 0.02,
                lost_timeout_s: 1.0,
            },
            covariance: CovarianceLimits {
                variance_floor: [1e-8, 1e-8, 1e-8, 1e-8, 1e-8, 1e-8, 1e-10, 1e-10, 1e-10],
                variance_ceiling: [1e4, 1e4, 1e4, 1e2, 1e2, 1e2, 1.0, 1.0, 25.0],
            },
            lpf: LpfParams {
                gyro_cutoff_hz: 20.0,
                accel_cutoff_hz: 5.0,
            },
            imu_bias: ImuBiasParams {
                gyro_bias_sigma_radps: s.gyro_turn_on_bias_sigma,
                accel_bias_sigma_mps2: s.accel_turn_on_bias_sigma,
                gyro_bias_rw_psd_rad2_per_s3: s.gyro_bias_random_walk.powi(2),
                accel_bias_rw_psd_m2_per_s5: s.accel_bias_random_walk.powi(2),
                accel_xy_psd_m2_per_s3: s.accel_noise_density.powi(2),
                unmodelled_accel_psd_m2_per_s3: Some(UNMODELLED_ACCEL_PSD),
                unmodelled_accel_vz_psd_m2_per_s3: Some(UNMODELLED_ACCEL_VZ_PSD),
            },
            specific_force: SpecificForceFusion {
                enabled: true,
                ..SpecificForceFusion::off()
            },
            imu_scale: Default::default(),
        }
    }

    /// The shipped `models/estimator.toml`.
    pub fn load_default() -> Result<Self, params::ParamError> {
        params::load_embedded("estimator.toml")
    }
}

impl NoiseBySize {
    /// The shipped table (see `models/estimator.toml` for the measurement).
    pub fn measured() -> Self {
        Self {
            size_px: vec![37.5, 60.0, 112.5],
            center_sigma_px: vec![0.0175, 0.0161, 0.0116],
            size_sigma_frac: vec![0.0004, 0.00014, 0.00014],
            heading_sigma_rad: vec![0.00037, 0.00043, 0.00023],
            center_floor_px: 0.022,
            size_floor_px: 0.02,
            heading_floor_rad: 0.001,
        }
    }
}

impl Default for EstimatorParams {
    /// The shipped `models/estimator.toml` (equal to [`EstimatorParams::from_sensor_noise`] of
    /// [`SensorNoise::SHIPPED`], which a test pins).
    fn default() -> Self {
        <Self as params::Shipped>::shipped()
    }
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

impl Validate for InitParams {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("attitude_sigma_rad", self.attitude_sigma_rad, 1e-6, 1.0)?;
        params::positive("velocity_sigma_mps", self.velocity_sigma_mps)?;
        params::positive("position_sigma_m", self.position_sigma_m)?;
        params::in_range("range_sigma_frac", self.range_sigma_frac, 1e-4, 1.0)?;
        params::in_range("heading_sigma_rad", self.heading_sigma_rad, 1e-6, 4.0)?;
        params::non_negative("altimeter_max_age_s", self.altimeter_max_age_s)
    }
}

impl Validate for AltimeterFusion {
    fn validate(&self) -> Result<(), FieldError> {
        params::positive("sigma_m", self.sigma_m)?;
        params::positive("gate_chi2", self.gate_chi2)?;
        params::non_negative("min_range_m", self.min_range_m)?;
        params::positive("max_range_m", self.max_range_m)?;
        params::in_range("beam_half_angle_deg", self.beam_half_angle_deg, 0.0, 60.0)?;
        params::in_range("footprint_sigmas", self.footprint_sigmas, 0.0, 10.0)?;
        if self.max_range_m <= self.min_range_m {
            return Err(FieldError::new(
                "max_range_m",
                format!(
                    "must exceed min_range_m ({} <= {})",
                    self.max_range_m, self.min_range_m
                ),
            ));
        }
        Ok(())
    }
}

impl Validate for CameraFusion {
    fn validate(&self) -> Result<(), FieldError> {
        params::positive("pixel_sigma_px", self.pixel_sigma_px)?;
        params::positive("center_gate_chi2", self.center_gate_chi2)?;
        params::positive("heading_sigma_rad", self.heading_sigma_rad)?;
        params::positive("heading_gate_chi2", self.heading_gate_chi2)?;
        params::positive("size_sigma_px", self.size_sigma_px)?;
        params::positive("size_gate_chi2", self.size_gate_chi2)?;
        params::positive("forced_reinit_nis", self.forced_reinit_nis)?;
        params::in_range("jacobian_step_m", self.jacobian_step_m, 1e-9, 1e-1)?;
        params::in_range("jacobian_step_rad", self.jacobian_step_rad, 1e-10, 1e-2)?;
        if self.frames_to_valid == 0 {
            return Err(FieldError::new("frames_to_valid", "must be >= 1"));
        }
        if let Some(n) = &self.noise_by_size {
            params::nested("noise_by_size", n.validate())?;
        }
        Ok(())
    }
}

impl Validate for TimingParams {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("history_s", self.history_s, 0.0, 10.0)?;
        params::non_negative("max_delay_s", self.max_delay_s)?;
        if self.max_delay_s > self.history_s {
            return Err(FieldError::new(
                "max_delay_s",
                format!(
                    "must not exceed history_s ({} > {})",
                    self.max_delay_s, self.history_s
                ),
            ));
        }
        params::non_negative("future_tolerance_s", self.future_tolerance_s)?;
        params::positive("lost_timeout_s", self.lost_timeout_s)
    }
}

impl Validate for CovarianceLimits {
    fn validate(&self) -> Result<(), FieldError> {
        for i in 0..NX {
            params::positive(&format!("variance_floor[{i}]"), self.variance_floor[i])?;
            params::positive(&format!("variance_ceiling[{i}]"), self.variance_ceiling[i])?;
            if self.variance_ceiling[i] <= self.variance_floor[i] {
                return Err(FieldError::new(
                    format!("variance_ceiling[{i}]"),
                    "must exceed the floor",
                ));
            }
        }
        Ok(())
    }
}

impl Validate for ImuBiasParams {
    fn validate(&self) -> Result<(), FieldError> {
        params::positive("gyro_bias_sigma_radps", self.gyro_bias_sigma_radps)?;
        params::positive("accel_bias_sigma_mps2", self.accel_bias_sigma_mps2)?;
        params::non_negative(
            "gyro_bias_rw_psd_rad2_per_s3",
            self.gyro_bias_rw_psd_rad2_per_s3,
        )?;
        params::non_negative(
            "accel_bias_rw_psd_m2_per_s5",
            self.accel_bias_rw_psd_m2_per_s5,
        )?;
        if let Some(q) = self.unmodelled_accel_psd_m2_per_s3 {
            params::non_negative("unmodelled_accel_psd_m2_per_s3", q)?;
        }
        if let Some(q) = self.unmodelled_accel_vz_psd_m2_per_s3 {
            params::non_negative("unmodelled_accel_vz_psd_m2_per_s3", q)?;
        }
        params::non_negative("accel_xy_psd_m2_per_s3", self.accel_xy_psd_m2_per_s3)
    }
}

impl Validate for LpfParams {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("gyro_cutoff_hz", self.gyro_cutoff_hz, 1e-3, 1e4)?;
        params::in_range("accel_cutoff_hz", self.accel_cutoff_hz, 1e-3, 1e4)
    }
}

impl Validate for EstimatorParams {
    fn validate(&self) -> Result<(), FieldError> {
        params::nested("prediction", self.prediction.validate())?;
        params::nested("process_noise", self.process_noise.validate())?;
        params::nested("init", self.init.validate())?;
        params::nested("altimeter", self.altimeter.validate())?;
        params::nested("camera", self.camera.validate())?;
        params::nested("timing", self.timing.validate())?;
        params::nested("covariance", self.covariance.validate())?;
        params::nested("lpf", self.lpf.validate())?;
        params::nested("imu_bias", self.imu_bias.validate())?;
        params::nested("specific_force", self.specific_force.validate())?;
        params::nested("imu_scale", self.imu_scale.validate_for(self.model))?;
        if self.model == FilterModel::ImuBias && self.prediction.model != ModelForm::Full {
            return Err(FieldError::new(
                "prediction.model",
                "model = \"imu_bias\" needs the full propagation model (\"full\")",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imu_scale_validation_names_the_field() {
        let mut s = ImuScaleParams {
            enabled: true,
            gyro_z_sigma: 0.002,
            accel_z_sigma: 0.002,
            gyro_z_rw_psd_per_s: 1e-9,
            accel_z_rw_psd_per_s: 2e-9,
        };
        assert!(s.validate_for(FilterModel::ImuBias).is_ok());
        let e = s.validate_for(FilterModel::Beard9).unwrap_err();
        assert_eq!(e.field, "enabled");
        s.accel_z_sigma = 0.5;
        let e = s.validate_for(FilterModel::ImuBias).unwrap_err();
        assert_eq!(e.field, "accel_z_sigma");
        s.accel_z_sigma = 0.0;
        let e = s.validate_for(FilterModel::ImuBias).unwrap_err();
        assert_eq!(e.field, "accel_z_sigma");
        s.accel_z_sigma = 0.002;
        s.gyro_z_rw_psd_per_s = f64::NAN;
        let e = s.validate_for(FilterModel::ImuBias).unwrap_err();
        assert_eq!(e.field, "gyro_z_rw_psd_per_s");
        // Off, nothing else is read.
        let off = ImuScaleParams::default();
        assert!(off.validate_for(FilterModel::Beard9).is_ok());
    }
}
