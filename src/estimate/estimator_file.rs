//! Reading a user's estimator file (`eval --estimator FILE`, a scenario's
//! `[models] estimator`): read over the shipped `models/estimator.toml`
//! ([`crate::params::parse`]), so a file that switches on one option
//! (`datasets/imperfect/estimator.toml`: the IMU scale factors) keeps every other setting of
//! the shipped filter and follows it when the shipped tuning changes. `base = "shipped"` may
//! open such a file; it says what every file gets anyway.

use std::path::Path;

use super::params::EstimatorParams;
use crate::params::{self, ParamError, Shipped};

pub use crate::params::SHIPPED_BASE;

impl Shipped for EstimatorParams {
    const FILE: &'static str = "estimator.toml";
}

/// Loads and validates an estimator file (complete, or partial: every key it leaves out takes
/// the shipped value); errors name the file and the field.
pub fn load(path: &Path) -> Result<EstimatorParams, ParamError> {
    params::load(path)
}

/// [`load`] on text; `origin` names it in errors.
pub fn parse(text: &str, origin: &Path) -> Result<EstimatorParams, ParamError> {
    params::parse(text, origin)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn origin() -> &'static Path {
        Path::new("user/estimator.toml")
    }

    #[test]
    fn a_complete_file_is_read_as_before() {
        let p = parse(params::embedded("estimator.toml").unwrap(), origin()).unwrap();
        assert_eq!(p, EstimatorParams::load_default().unwrap());
    }

    #[test]
    fn an_overlay_changes_only_what_it_names() {
        let text = "base = \"shipped\"\n[imu_scale]\nenabled = false\ngyro_z_sigma = 0.004\n\
                    accel_z_sigma = 0.003\n[camera]\npixel_sigma_px = 0.7\n";
        let p = parse(text, origin()).unwrap();
        let mut want = EstimatorParams::load_default().unwrap();
        want.imu_scale.enabled = false;
        want.imu_scale.gyro_z_sigma = 0.004;
        want.imu_scale.accel_z_sigma = 0.003;
        want.camera.pixel_sigma_px = 0.7;
        assert_eq!(p, want);
    }

    #[test]
    fn bad_overlays_name_the_file_and_field() {
        let e = parse("base = \"mine\"\n", origin())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("user/estimator.toml") && e.contains("`base`"),
            "{e}"
        );
        let e = parse(
            "base = \"shipped\"\n[imu_scale]\ngyro_z_sigma = 0.0\n",
            origin(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("user/estimator.toml") && e.contains("gyro_z_sigma"),
            "{e}"
        );
        let e = parse("base = \"shipped\"\n[imu_scale]\nenable = true\n", origin())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("user/estimator.toml") && e.contains("enable"),
            "{e}"
        );
        let e = parse(
            "base = \"shipped\"\n[camera]\npixel_sigma_px = \"x\"\n",
            origin(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("pixel_sigma_px"), "{e}");
    }
}
