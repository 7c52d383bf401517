//! Where `eval`'s sensor noise comes from, in this order of precedence: a value an estimator
//! file names (`--estimator FILE`), else the recording's own calibration (`imu0/sensor.yaml`'s
//! Kalibr densities and random walks; a ROS 2 bag's `sensor_msgs/Imu` covariances, which
//! `import` converts to densities), else the shipped `models/estimator.toml`.
//!
//! A noise density `d` is a white-noise PSD `d^2` (the conversions of `models/estimator.toml`):
//! gyro density -> `[process_noise] gyro_psd_rad2_per_s`; accelerometer density ->
//! `accel_z_psd_m2_per_s3` and `[imu_bias] accel_xy_psd_m2_per_s3`; the random walks ->
//! `[imu_bias] gyro_bias_rw_psd_rad2_per_s3` and `accel_bias_rw_psd_m2_per_s5`.

use crate::dataset::ImuSensor;
use crate::estimate::EstimatorParams;
use serde::Serialize;

/// Where one sensor's noise values came from.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum NoiseSource {
    /// The recording's calibration (`imu0/sensor.yaml`, a bag's IMU covariance).
    Recording,
    /// The estimator file (`--estimator`), or parameters a library caller gave.
    EstimatorFile,
    /// The shipped `models/estimator.toml`.
    Default,
}

/// [`NoiseSource`] per sensor (`noise_source` in `eval --json`).
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
pub struct NoiseSources {
    /// Gyro and accelerometer densities and random walks.
    pub imu: NoiseSource,
    /// The detector's centre, size and heading noise.
    pub camera: NoiseSource,
    /// The sonar's range noise.
    pub altimeter: NoiseSource,
}

/// The IMU figures the filter used, in the Kalibr units of `imu0/sensor.yaml`.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct ImuNoiseUsed {
    /// Gyro white-noise density, rad s^-1 Hz^-1/2.
    pub gyroscope_noise_density: f64,
    /// Gyro bias random walk, rad s^-2 Hz^-1/2.
    pub gyroscope_random_walk: f64,
    /// Accelerometer white-noise density (z axis), m s^-2 Hz^-1/2.
    pub accelerometer_noise_density: f64,
    /// Accelerometer bias random walk, m s^-3 Hz^-1/2.
    pub accelerometer_random_walk: f64,
}

impl ImuNoiseUsed {
    /// The densities behind `p`'s PSDs.
    pub fn of(p: &EstimatorParams) -> Self {
        Self {
            gyroscope_noise_density: p.process_noise.gyro_psd_rad2_per_s.sqrt(),
            gyroscope_random_walk: p.imu_bias.gyro_bias_rw_psd_rad2_per_s3.sqrt(),
            accelerometer_noise_density: p.process_noise.accel_z_psd_m2_per_s3.sqrt(),
            accelerometer_random_walk: p.imu_bias.accel_bias_rw_psd_m2_per_s5.sqrt(),
        }
    }
}

/// The camera noise the filter used, at this recording's median detected tag size.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct CameraNoiseUsed {
    /// Median `eps_s` of the detected tag, px (`null`: no detection, the sigmas are the
    /// constant ones of `[camera]`).
    pub tag_size_px: Option<f64>,
    /// Centre standard deviation per axis, px.
    pub center_sigma_px: f64,
    /// Size standard deviation, px.
    pub size_sigma_px: f64,
    /// Image-heading standard deviation, rad.
    pub heading_sigma_rad: f64,
}

impl CameraNoiseUsed {
    /// `p`'s camera sigmas at a tag of `tag_size_px` (the noise-by-size table when `p` has
    /// one, else the constant sigmas).
    pub fn of(p: &EstimatorParams, tag_size_px: Option<f64>) -> Self {
        let [center_sigma_px, heading_sigma_rad, size_sigma_px] =
            match (&p.camera.noise_by_size, tag_size_px) {
                (Some(t), Some(s)) => t.sigmas(s),
                _ => [
                    p.camera.pixel_sigma_px,
                    p.camera.heading_sigma_rad,
                    p.camera.size_sigma_px,
                ],
            };
        Self {
            tag_size_px,
            center_sigma_px,
            size_sigma_px,
            heading_sigma_rad,
        }
    }
}

/// Every noise value `eval` used (`noise` in `eval --json`).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct NoiseUsed {
    /// IMU densities and random walks.
    pub imu: ImuNoiseUsed,
    /// Camera sigmas at the recording's tag size.
    pub camera: CameraNoiseUsed,
    /// Sonar range noise, m.
    pub altimeter_sigma_m: f64,
}

/// `base` with the IMU figures `imu` states (each optional) replacing its own; `true` when
/// any was stated.
pub fn with_recording_imu(base: &EstimatorParams, imu: &ImuSensor) -> (EstimatorParams, bool) {
    let mut p = base.clone();
    let mut stated = false;
    let mut set = |v: Option<f64>, dst: &mut [&mut f64]| {
        if let Some(d) = v.filter(|d| d.is_finite() && *d >= 0.0) {
            for x in dst.iter_mut() {
                **x = d * d;
            }
            stated = true;
        }
    };
    set(
        imu.gyroscope_noise_density,
        &mut [&mut p.process_noise.gyro_psd_rad2_per_s],
    );
    set(
        imu.accelerometer_noise_density,
        &mut [
            &mut p.process_noise.accel_z_psd_m2_per_s3,
            &mut p.imu_bias.accel_xy_psd_m2_per_s3,
        ],
    );
    set(
        imu.gyroscope_random_walk,
        &mut [&mut p.imu_bias.gyro_bias_rw_psd_rad2_per_s3],
    );
    set(
        imu.accelerometer_random_walk,
        &mut [&mut p.imu_bias.accel_bias_rw_psd_m2_per_s5],
    );
    (p, stated)
}

/// The estimator-file keys that set each sensor's noise (`table.key`; a table alone: any key in
/// it).
const IMU_KEYS: &[&str] = &[
    "process_noise.gyro_psd_rad2_per_s",
    "process_noise.accel_z_psd_m2_per_s3",
    "imu_bias.accel_xy_psd_m2_per_s3",
    "imu_bias.gyro_bias_rw_psd_rad2_per_s3",
    "imu_bias.accel_bias_rw_psd_m2_per_s5",
];
const CAMERA_KEYS: &[&str] = &[
    "camera.pixel_sigma_px",
    "camera.size_sigma_px",
    "camera.heading_sigma_rad",
    "camera.noise_by_size",
];
const ALTIMETER_KEYS: &[&str] = &["altimeter.sigma_m"];

fn names_any(named: &toml::Table, keys: &[&str]) -> bool {
    keys.iter().any(|k| {
        let mut t = named;
        let parts: Vec<&str> = k.split('.').collect();
        for (i, part) in parts.iter().enumerate() {
            match t.get(*part) {
                None => return false,
                Some(toml::Value::Table(sub)) if i + 1 < parts.len() => t = sub,
                Some(_) => return i + 1 == parts.len(),
            }
        }
        true
    })
}

/// The sources, given the keys an estimator file named (`None`: no file) and whether the
/// recording stated IMU figures.
pub fn sources(named: Option<&toml::Table>, recording_imu: bool) -> NoiseSources {
    let from = |keys: &[&str], recording: bool| match named {
        Some(n) if names_any(n, keys) => NoiseSource::EstimatorFile,
        _ if recording => NoiseSource::Recording,
        _ => NoiseSource::Default,
    };
    NoiseSources {
        imu: from(IMU_KEYS, recording_imu),
        camera: from(CAMERA_KEYS, false),
        altimeter: from(ALTIMETER_KEYS, false),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu(gd: Option<f64>, ad: Option<f64>) -> ImuSensor {
        ImuSensor {
            comment: String::new(),
            t_bs: crate::dataset::format::IDENTITY4,
            rate_hz: 200.0,
            gyroscope_noise_density: gd,
            gyroscope_random_walk: Some(2e-5),
            accelerometer_noise_density: ad,
            accelerometer_random_walk: None,
        }
    }

    #[test]
    fn recording_densities_become_psds() {
        let base = EstimatorParams::default();
        let (p, stated) = with_recording_imu(&base, &imu(Some(1.7e-4), Some(2e-3)));
        assert!(stated);
        // d * d in floating point: equal to the decimal square to an ulp.
        let close = |a: f64, b: f64| (a - b).abs() <= 4.0 * f64::EPSILON * b;
        assert!(close(p.process_noise.gyro_psd_rad2_per_s, 1.7e-4 * 1.7e-4));
        assert!(close(p.process_noise.accel_z_psd_m2_per_s3, 4e-6));
        assert!(close(p.imu_bias.accel_xy_psd_m2_per_s3, 4e-6));
        assert!(close(p.imu_bias.gyro_bias_rw_psd_rad2_per_s3, 4e-10));
        // Not stated: the shipped value stays.
        assert_eq!(
            p.imu_bias.accel_bias_rw_psd_m2_per_s5,
            base.imu_bias.accel_bias_rw_psd_m2_per_s5
        );
        let u = ImuNoiseUsed::of(&p);
        assert!((u.gyroscope_noise_density - 1.7e-4).abs() < 1e-18);
        let (q, stated) = with_recording_imu(
            &base,
            &ImuSensor {
                gyroscope_random_walk: None,
                ..imu(None, None)
            },
        );
        assert!(!stated);
        assert_eq!(q, base);
    }

    #[test]
    fn a_file_key_wins_over_the_recording() {
        let named: toml::Table =
            toml::from_str("[process_noise]\ngyro_psd_rad2_per_s = 1e-7\n").unwrap();
        let s = sources(Some(&named), true);
        assert_eq!(s.imu, NoiseSource::EstimatorFile);
        assert_eq!(s.camera, NoiseSource::Default);
        let named: toml::Table = toml::from_str(
            "[camera.noise_by_size]\nsize_floor_px = 0.03\n[imu_scale]\nenabled = true\n",
        )
        .unwrap();
        let s = sources(Some(&named), true);
        assert_eq!(s.imu, NoiseSource::Recording);
        assert_eq!(s.camera, NoiseSource::EstimatorFile);
        assert_eq!(s.altimeter, NoiseSource::Default);
        assert_eq!(sources(None, false).imu, NoiseSource::Default);
    }
}
