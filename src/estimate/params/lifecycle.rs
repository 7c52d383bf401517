//! How an estimate starts, ages and stays bounded: `[init]` (the initial uncertainty),
//! `[timing]` (history, admissible delays, lost timeout) and `[covariance]` (variance limits).

use crate::estimate::state::NX;
use crate::params::{self, FieldError, Validate};
use serde::{Deserialize, Serialize};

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
