//! `[altimeter]`: the altimeter update's noise, gate, range window and plate echo.

use crate::params::{self, FieldError, Validate};
use serde::{Deserialize, Serialize};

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
    /// [`crate::estimate::Ekf::with_plate`]); off = range to the ground only (the reference's
    /// model).
    pub plate_echo: bool,
    /// Sonar beam half-angle, deg (the footprint's radius is `range tan(half_angle)`).
    pub beam_half_angle_deg: f64,
    /// The surface is ambiguous while the beam edge is within this many standard deviations
    /// of the plate edge; then the hypothesis with the smaller NIS inside its gate wins.
    pub footprint_sigmas: f64,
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
