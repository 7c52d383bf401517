//! The IMU's tables: `[imu_bias]` (the bias states' noise and priors), `[specific_force]`
//! (the horizontal specific force as a bias observation), `[imu_scale]` (the scale-factor
//! states) and `[lpf]` (the gyro and accelerometer low-pass filters).

use super::{EstimatorParams, FilterModel};
use crate::params::{self, FieldError, Validate};
use serde::{Deserialize, Serialize};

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
/// simulator's truth. Read by `model = "imu_bias"` only (`beard9` estimates no IMU error).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ImuScaleParams {
    /// Estimate the z scale factors (17 states); `false`: the 15-state filter.
    pub enabled: bool,
    /// Prior standard deviation of the gyro z scale factor, fraction (0.002 = 0.2 %).
    pub gyro_z_sigma: f64,
    /// Prior standard deviation of the accelerometer z scale factor, fraction.
    pub accel_z_sigma: f64,
    /// Random-walk PSD of the gyro z scale factor, 1/s (0: constant).
    pub gyro_z_rw_psd_per_s: f64,
    /// Random-walk PSD of the accelerometer z scale factor, 1/s (0: constant).
    pub accel_z_rw_psd_per_s: f64,
}

impl Default for ImuScaleParams {
    fn default() -> Self {
        EstimatorParams::default().imu_scale
    }
}

/// The largest prior accepted: 10 %. A larger error is a wrong gain, to be calibrated, and
/// beyond it the first-order covariance of `1 / (1 + s)` is no longer a good model.
pub const MAX_SCALE_SIGMA: f64 = 0.1;

impl ImuScaleParams {
    /// Checks the section for the filter `model` it would extend.
    pub(crate) fn validate_for(&self, model: FilterModel) -> Result<(), FieldError> {
        // The scale-factor states extend `imu_bias`; `beard9` reads none of the section.
        if !self.enabled || model != FilterModel::ImuBias {
            return Ok(());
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

/// The horizontal specific force as an observation of the accelerometer bias (model
/// `imu_bias`, [`crate::estimate::fuse_accel`]). The rotors' thrust acts along body z
/// (section 5.2: the accelerometer of this drag-free airframe reads `(0, 0, -F/m)` at any
/// attitude), so the x/y axes read their bias plus whatever external force acts (a gust,
/// wind, rotor drag).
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
    /// The airframe's linear (rotor) drag per unit mass along body x and y, 1/s: the
    /// accelerometer's x/y axes read `-(D_i + c_i |v_i|) v_i` of the body velocity `v`
    /// (no wind known), which the update predicts instead of taking as bias. `[0, 0]`: a
    /// drag-free airframe (the reference's, section 3).
    pub drag_linear_per_s: [f64; 2],
    /// The quadratic (frame) drag per unit mass along body x and y, `c_i`, 1/m.
    pub drag_quadratic_per_m: [f64; 2],
}

impl SpecificForceFusion {
    /// Whether the update predicts a drag force.
    pub fn models_drag(&self) -> bool {
        self.drag_linear_per_s
            .iter()
            .chain(&self.drag_quadratic_per_m)
            .any(|&d| d != 0.0)
    }
}

impl Validate for SpecificForceFusion {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("window_s", self.window_s, 1e-3, 10.0)?;
        params::non_negative("external_sigma_mps2", self.external_sigma_mps2)?;
        params::in_range("gate_chi2", self.gate_chi2, 0.1, 1e6)?;
        for (name, v) in [
            ("drag_linear_per_s", &self.drag_linear_per_s),
            ("drag_quadratic_per_m", &self.drag_quadratic_per_m),
        ] {
            for (i, &d) in v.iter().enumerate() {
                // 10 1/s would stop a 1 kg airframe from 10 m/s in 0.1 s: no rotorcraft.
                params::in_range(&format!("{name}[{i}]"), d, 0.0, 10.0)?;
            }
        }
        Ok(())
    }
}

/// Low-pass filter for the body rates, eqs. (45)-(48).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LpfParams {
    /// Cut-off frequency `a / (2 pi)`, Hz.
    pub gyro_cutoff_hz: f64,
    /// Cut-off of the accelerometer low-pass behind the external-acceleration estimate
    /// ([`crate::estimate::Ekf::external_accel_v1_mps2`]), Hz.
    pub accel_cutoff_hz: f64,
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
        // Off, or under `beard9` (no IMU-error states), nothing else is read.
        assert!(s.validate_for(FilterModel::Beard9).is_ok());
        s.enabled = false;
        assert!(s.validate_for(FilterModel::ImuBias).is_ok());
    }
}
