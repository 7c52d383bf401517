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

mod altimeter;
mod camera;
mod imu;
mod lifecycle;
mod prediction;

pub use altimeter::AltimeterFusion;
pub use camera::{CameraFusion, CameraModelForm, CenterModel, CornerModel, NoiseBySize};
pub use imu::{ImuBiasParams, ImuScaleParams, LpfParams, SpecificForceFusion, MAX_SCALE_SIGMA};
pub use lifecycle::{CovarianceLimits, InitParams, TimingParams};
pub use prediction::{
    AccelZInput, ImuInputForm, MeanIntegration, ModelForm, PredictionParams, ProcessNoise,
    TargetAccelInput,
};

use crate::params::{self, FieldError, Validate};
use serde::{Deserialize, Serialize};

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
    /// IMU scale-factor states (`[imu_scale]`, [`super::imu_scale`], `imu_bias` only).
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
/// The prior of the IMU's z scale-factor errors, fraction, 1 sigma (see
/// `models/estimator.toml` `[imu_scale]`).
pub const SCALE_FACTOR_SIGMA: f64 = 0.002;

/// The shipped airframe's rotor drag per unit mass, body x and y, 1/s
/// (`models/airframe.toml` `rotor_drag_n_per_mps / mass_kg`, which a test pins).
pub const SHIPPED_DRAG_LINEAR_PER_S: [f64; 2] = [0.173, 0.173];
/// The shipped airframe's frame drag per unit mass, body x and y, 1/m
/// (`frame_drag_n_per_mps2 / mass_kg`).
pub const SHIPPED_DRAG_QUADRATIC_PER_M: [f64; 2] = [0.012, 0.012];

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
                window_s: 0.1,
                external_sigma_mps2: 0.005,
                gate_chi2: CHI2_999_DOF2,
                drag_linear_per_s: SHIPPED_DRAG_LINEAR_PER_S,
                drag_quadratic_per_m: SHIPPED_DRAG_QUADRATIC_PER_M,
            },
            imu_scale: ImuScaleParams {
                enabled: true,
                gyro_z_sigma: SCALE_FACTOR_SIGMA,
                accel_z_sigma: SCALE_FACTOR_SIGMA,
                gyro_z_rw_psd_per_s: 0.0,
                accel_z_rw_psd_per_s: 0.0,
            },
        }
    }

    /// The shipped `models/estimator.toml`.
    pub fn load_default() -> Result<Self, params::ParamError> {
        params::load_embedded("estimator.toml")
    }
}

impl Default for EstimatorParams {
    /// The shipped `models/estimator.toml` (equal to [`EstimatorParams::from_sensor_noise`] of
    /// [`SensorNoise::SHIPPED`], which a test pins).
    fn default() -> Self {
        <Self as params::Shipped>::shipped()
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
