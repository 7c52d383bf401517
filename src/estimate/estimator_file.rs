//! Reading a user's estimator file (`eval --estimator FILE`, a scenario's
//! `[models] estimator`): a complete parameter set like `models/estimator.toml`, or an
//! overlay on the shipped one.
//!
//! An overlay starts with `base = "shipped"`; its tables and keys replace the shipped file's
//! (a table merges key by key, any other value replaces the shipped one), so a file that
//! switches on one option (`datasets/imperfect/estimator.toml`: the IMU scale factors) keeps
//! every other setting of the shipped filter, and follows it when the shipped tuning changes.

use std::path::Path;

use super::params::EstimatorParams;
use crate::params::{self, ParamError, Validate};

/// The only base an overlay can name.
pub const SHIPPED_BASE: &str = "shipped";

/// Loads and validates an estimator file (complete, or an overlay with `base = "shipped"`);
/// errors name the file and the field.
pub fn load(path: &Path) -> Result<EstimatorParams, ParamError> {
    let text = crate::limits::read_text(path)?;
    parse(&text, path)
}

/// [`load`] on text; `origin` names it in errors.
pub fn parse(text: &str, origin: &Path) -> Result<EstimatorParams, ParamError> {
    let parse_err = |message: String| ParamError::Parse {
        path: origin.to_path_buf(),
        message: message.trim_end().replace('\n', " | "),
    };
    let mut table: toml::Table = toml::from_str(text).map_err(|e| parse_err(e.to_string()))?;
    let Some(base) = table.remove("base") else {
        return params::parse(text, origin);
    };
    if base.as_str() != Some(SHIPPED_BASE) {
        return Err(ParamError::Field {
            path: origin.to_path_buf(),
            field: "base".into(),
            reason: format!(
                "{base} is not a known base; the only one is \"{SHIPPED_BASE}\" \
                 (models/estimator.toml)"
            ),
        });
    }
    let mut merged: toml::Table = toml::from_str(params::embedded("estimator.toml")?)
        .map_err(|e| parse_err(format!("embedded estimator.toml: {e}")))?;
    merge(&mut merged, table);
    let p: EstimatorParams = toml::Value::Table(merged)
        .try_into()
        .map_err(|e: toml::de::Error| parse_err(format!("(overlay on the shipped file) {e}")))?;
    p.validate().map_err(|e| ParamError::Field {
        path: origin.to_path_buf(),
        field: e.field,
        reason: e.reason,
    })?;
    Ok(p)
}

/// Deep merge: tables key by key, everything else replaced.
fn merge(into: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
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
        let text = "base = \"shipped\"\n[imu_scale]\nenabled = true\ngyro_z_sigma = 0.002\n\
                    accel_z_sigma = 0.003\n[camera]\npixel_sigma_px = 0.7\n";
        let p = parse(text, origin()).unwrap();
        let mut want = EstimatorParams::load_default().unwrap();
        want.imu_scale.enabled = true;
        want.imu_scale.gyro_z_sigma = 0.002;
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
            "base = \"shipped\"\n[imu_scale]\nenabled = true\n",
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
