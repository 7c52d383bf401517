//! Every model a run needs, loaded once: the airframe, sensors, camera, target, gains,
//! estimator and detector parameters (`models/*.toml`, embedded defaults replaced by the
//! files a scenario names). Crate-level so that the sim, the pipeline, `record` and the CLI
//! build their stages from the same set without importing each other.

use crate::camera::{CameraParams, TargetParams};
use crate::control::GainsFile;
use crate::detect::DetectorConfig;
use crate::dynamics::Airframe;
use crate::estimate::EstimatorParams;
use crate::params::{self, ParamError};
use crate::scenario::Scenario;
use crate::sensors::SensorParams;
use std::path::Path;

/// Every model a run needs.
#[derive(Debug, Clone)]
pub struct Models {
    /// The quadrotor's mass, geometry and rotor constants (`airframe.toml`).
    pub airframe: Airframe,
    /// Gyro, accelerometer and altimeter models (`sensors.toml`), with the scenario's IMU bias
    /// overrides applied.
    pub sensors: SensorParams,
    /// The camera model (`camera.toml`), with the scenario's resolution and noise settings applied.
    pub camera: CameraParams,
    /// The tag plate on the ground robot (`target.toml`).
    pub target: TargetParams,
    /// Controller gains (`gains.toml`).
    pub gains: GainsFile,
    /// The estimator's parameters (`estimator.toml`).
    pub estimator: EstimatorParams,
    /// Tag detector configuration (`detector.toml`).
    pub detector: DetectorConfig,
}

impl Models {
    /// The embedded defaults, replaced by any file the scenario names.
    pub fn for_scenario(s: &Scenario) -> Result<Self, ParamError> {
        let m = &s.models;
        let airframe = match s.model_path(&m.airframe) {
            Some(p) => load_or_embedded(s, &p)?,
            None => Airframe::default_model()?,
        };
        let mut sensors: SensorParams = match s.model_path(&m.sensors) {
            Some(p) => params::load(&p)?,
            None => SensorParams::default_model()?,
        };
        if let Some(b) = s.disturbances.gyro_bias_radps {
            sensors.gyro.bias_radps = b;
        }
        if let Some(b) = s.disturbances.accel_bias_mps2 {
            sensors.accel.bias_mps2 = b;
        }
        let mut camera: CameraParams = match s.model_path(&m.camera) {
            Some(p) => params::load(&p)?,
            None => params::load_embedded("camera.toml")?,
        };
        if let Some([w, h]) = s.camera.resolution {
            camera = camera.with_resolution(w, h);
        }
        if !s.camera.noise {
            camera = camera.without_noise();
        }
        let target: TargetParams = match s.model_path(&m.target) {
            Some(p) => load_or_embedded(s, &p)?,
            None => params::load_embedded("target.toml")?,
        };
        let gains = match s.model_path(&m.gains) {
            Some(p) => params::load(&p)?,
            None => GainsFile::default_model()?,
        };
        let estimator = match s.model_path(&m.estimator) {
            Some(p) => crate::estimate::estimator_file::load(&p)?,
            None => EstimatorParams::load_default()?,
        };
        let detector = match s.model_path(&m.detector) {
            Some(p) => DetectorConfig::load(&p)?,
            None => DetectorConfig::embedded()?,
        };
        Ok(Self {
            airframe,
            sensors,
            camera,
            target,
            gains,
            estimator,
            detector,
        })
    }
}

/// A scenario's model file; an embedded scenario (no directory) names the embedded models by
/// their path relative to `models/scenarios/` (e.g. `../target-landing.toml`), so a path that
/// is not a file falls back to the embedded model of that name.
fn load_or_embedded<T: crate::params::Shipped>(
    s: &Scenario,
    p: &std::path::Path,
) -> Result<T, ParamError> {
    let name = p.file_name().and_then(|n| n.to_str());
    match name {
        Some(n) if s.base_dir.is_none() && !p.exists() && params::embedded(n).is_ok() => {
            params::parse(
                params::embedded(n)?,
                &Path::new("<embedded>/models").join(n),
            )
        }
        _ => params::load(p),
    }
}
