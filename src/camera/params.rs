//! `models/camera.toml`: the camera (intrinsics, distortion, mount), the renderer's image
//! formation settings, the scene's reflectances and the sensor effects.
//!
//! Every sensor effect has its own `enabled` switch so a test or a user can turn exactly one
//! of them on. Intensities are reflectances (albedo, 0..1); the sensor maps them to 8-bit
//! digital numbers (DN).

use super::model::{Camera, Distortion, IntrinsicsSpec, Mount};
use crate::params::{self, nested, FieldError, Validate};
use serde::{Deserialize, Serialize};

/// Upper bound on the number of time samples integrated over one exposure (motion blur).
pub const MAX_MOTION_SAMPLES: u32 = 32;

/// Everything `models/camera.toml` holds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraParams {
    /// `[intrinsics]`: image size and field of view or focal lengths.
    pub intrinsics: IntrinsicsSpec,
    /// `[distortion]`: lens distortion (default none).
    #[serde(default)]
    pub distortion: Distortion,
    /// `[mount]`: camera position and tilt on the body (default nominal).
    #[serde(default)]
    pub mount: Mount,
    /// `[render]`: anti-aliasing.
    #[serde(default)]
    pub render: RenderSettings,
    /// `[scene]`: reflectances and the procedural ground.
    #[serde(default)]
    pub scene: SceneSettings,
    /// `[sensor]`: exposure, noise, vignetting and motion blur.
    #[serde(default)]
    pub sensor: SensorSettings,
}

impl params::Shipped for CameraParams {
    const FILE: &'static str = "camera.toml";
    /// A file that states its intrinsics states them whole: a field of view or the focal
    /// lengths and principal point, never a mix with the shipped field of view.
    const WHOLE_TABLES: &'static [&'static str] = &["intrinsics"];
}

impl Default for CameraParams {
    /// The shipped `models/camera.toml`.
    fn default() -> Self {
        <Self as params::Shipped>::shipped()
    }
}

/// How edges are anti-aliased.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Antialias {
    /// Exact box-filter (pixel area) coverage of the tag's cell edges, computed analytically;
    /// the robot's silhouette is supersampled `supersample x supersample`.
    Area,
    /// `supersample x supersample` point samples per edge pixel, everywhere.
    Supersample,
    /// One point sample at each pixel centre (aliased; for comparisons only).
    None,
}

/// Image-formation settings.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RenderSettings {
    /// How edges are anti-aliased.
    pub antialias: Antialias,
    /// Samples per axis for supersampled pixels (1..=16).
    pub supersample: u32,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self {
            antialias: Antialias::Area,
            supersample: 4,
        }
    }
}

/// Reflectances and the procedural ground.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SceneSettings {
    /// Ground reflectance range of the procedural texture.
    pub ground_albedo_min: f64,
    /// Upper end of the ground reflectance range.
    pub ground_albedo_max: f64,
    /// Largest wavelength of the ground's value noise, m (rounded to a power-of-two number of
    /// texels, at most the 1024-texel tile; octaves halve it down to 4 texels).
    pub ground_feature_m: f64,
    /// Ground texel size, m.
    pub ground_texel_m: f64,
    /// White cells, quiet zone and plate.
    pub white_albedo: f64,
    /// Black cells.
    pub black_albedo: f64,
    /// The robot's vertical sides.
    pub side_albedo: f64,
    /// Rays that miss the ground (above the horizon).
    pub sky_albedo: f64,
    /// Darkening of the ground right next to the robot (contact shadow), 0..1.
    pub shadow_strength: f64,
    /// Distance over which the contact shadow fades out, m.
    pub shadow_radius_m: f64,
}

impl Default for SceneSettings {
    fn default() -> Self {
        Self {
            ground_albedo_min: 0.15,
            ground_albedo_max: 0.6,
            ground_feature_m: 3.2,
            ground_texel_m: 0.05,
            white_albedo: 0.85,
            black_albedo: 0.06,
            side_albedo: 0.15,
            sky_albedo: 0.9,
            shadow_strength: 0.5,
            shadow_radius_m: 0.25,
        }
    }
}

/// Sensor effects. Each is off by its own switch.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SensorSettings {
    /// Exposure (shutter open) time, s: the motion-blur window and, with `exposure.enabled`,
    /// the brightness.
    pub exposure_time_s: f64,
    /// Brightness from the exposure time and gain.
    pub exposure: ExposureSettings,
    /// Additive Gaussian read noise.
    pub read_noise: ReadNoiseSettings,
    /// Photon shot noise.
    pub shot_noise: ShotNoiseSettings,
    /// Natural (cos^4) vignetting.
    pub vignetting: VignettingSettings,
    /// Motion blur over the exposure.
    pub motion_blur: MotionBlurSettings,
}

impl Default for SensorSettings {
    fn default() -> Self {
        Self {
            exposure_time_s: 0.004,
            exposure: ExposureSettings::default(),
            read_noise: ReadNoiseSettings::default(),
            shot_noise: ShotNoiseSettings::default(),
            vignetting: VignettingSettings::default(),
            motion_blur: MotionBlurSettings::default(),
        }
    }
}

/// Brightness: `DN = 255 * albedo * gain * exposure_time_s / full_scale_exposure_s` (times
/// vignetting). Disabled: `DN = 255 * albedo`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ExposureSettings {
    /// Scale the brightness by gain and exposure (off: `DN = 255 * albedo`).
    pub enabled: bool,
    /// Sensor gain (1: albedo 1 reaches full scale at `full_scale_exposure_s`).
    pub gain: f64,
    /// Exposure at which albedo 1 reaches full scale (255 DN) at gain 1, s.
    pub full_scale_exposure_s: f64,
}

impl Default for ExposureSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            gain: 1.0,
            full_scale_exposure_s: 0.004,
        }
    }
}

/// Additive Gaussian read noise, DN (at the output, after gain).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ReadNoiseSettings {
    /// Add read noise.
    pub enabled: bool,
    /// Read noise standard deviation, DN.
    pub sigma_dn: f64,
}

impl Default for ReadNoiseSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            sigma_dn: 2.0,
        }
    }
}

/// Photon shot noise (Gaussian approximation of Poisson): `var_DN = DN * gain * 255 /
/// full_well_e`, i.e. a pixel at full scale at gain 1 collected `full_well_e` electrons.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ShotNoiseSettings {
    /// Add shot noise.
    pub enabled: bool,
    /// Electrons of a full-scale pixel at gain 1.
    pub full_well_e: f64,
}

impl Default for ShotNoiseSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            full_well_e: 10000.0,
        }
    }
}

/// Natural vignetting, the cos^4 law: `gain = 1 - strength (1 - cos^4 theta)`, theta the
/// pinhole angle of the pixel off the optical axis (`tan theta = |((u - cx)/fx, (v - cy)/fy)|`,
/// lens distortion ignored).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct VignettingSettings {
    /// Apply vignetting.
    pub enabled: bool,
    /// Fraction of the cos^4 fall-off applied (0: none, 1: the full law).
    pub strength: f64,
}

impl Default for VignettingSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            strength: 0.5,
        }
    }
}

/// Motion blur: the pose is integrated over the exposure (box shutter, centred on the frame
/// time) with as many time samples as the image motion needs.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct MotionBlurSettings {
    /// Integrate the pose over the exposure.
    pub enabled: bool,
    /// Image motion per time sample, px: `samples = ceil(motion_px / px_per_sample)`.
    pub px_per_sample: f64,
    /// Upper bound on the time samples per frame (1..=32).
    pub max_samples: u32,
}

impl Default for MotionBlurSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            px_per_sample: 0.5,
            max_samples: 16,
        }
    }
}

impl CameraParams {
    /// The resolved pinhole camera.
    pub fn camera(&self) -> Result<Camera, FieldError> {
        let k = self
            .intrinsics
            .resolve()
            .map_err(|e| FieldError::new(format!("intrinsics.{}", e.field), e.reason))?;
        Ok(Camera::new(k, self.distortion, &self.mount))
    }

    /// The same camera at another resolution. A field-of-view spec keeps its field of view;
    /// explicit `fx, fy, cx, cy` scale with the image (pixel centres stay at `+0.5`).
    pub fn with_resolution(&self, width: u32, height: u32) -> Self {
        let mut p = self.clone();
        let sx = width as f64 / self.intrinsics.width as f64;
        let sy = height as f64 / self.intrinsics.height as f64;
        let spec = &mut p.intrinsics;
        spec.fx = spec.fx.map(|f| f * sx);
        spec.fy = spec.fy.map(|f| f * sy);
        spec.cx = spec.cx.map(|c| (c + 0.5) * sx - 0.5);
        spec.cy = spec.cy.map(|c| (c + 0.5) * sy - 0.5);
        spec.width = width;
        spec.height = height;
        p
    }

    /// Read and shot noise switched off (everything else unchanged).
    pub fn without_noise(&self) -> Self {
        let mut p = self.clone();
        p.sensor.read_noise.enabled = false;
        p.sensor.shot_noise.enabled = false;
        p
    }

    /// Every sensor effect off: the image is `255 * albedo`, quantised, with no blur.
    pub fn ideal_sensor(&self) -> Self {
        let mut p = self.without_noise();
        p.sensor.exposure.enabled = false;
        p.sensor.vignetting.enabled = false;
        p.sensor.motion_blur.enabled = false;
        p
    }
}

impl Validate for CameraParams {
    fn validate(&self) -> Result<(), FieldError> {
        self.camera()?;
        self.distortion.validate()?;
        self.mount.validate()?;
        nested("render", self.render.validate())?;
        nested("scene", self.scene.validate())?;
        nested("sensor", self.sensor.validate())
    }
}

impl Validate for RenderSettings {
    fn validate(&self) -> Result<(), FieldError> {
        if !(1..=16).contains(&self.supersample) {
            return Err(FieldError::new(
                "supersample",
                format!("must be in [1, 16], got {}", self.supersample),
            ));
        }
        Ok(())
    }
}

impl Validate for SceneSettings {
    fn validate(&self) -> Result<(), FieldError> {
        for (name, v) in [
            ("ground_albedo_min", self.ground_albedo_min),
            ("ground_albedo_max", self.ground_albedo_max),
            ("white_albedo", self.white_albedo),
            ("black_albedo", self.black_albedo),
            ("side_albedo", self.side_albedo),
            ("sky_albedo", self.sky_albedo),
            ("shadow_strength", self.shadow_strength),
        ] {
            params::in_range(name, v, 0.0, 1.0)?;
        }
        if self.ground_albedo_min > self.ground_albedo_max {
            return Err(FieldError::new(
                "ground_albedo_min",
                "must not exceed ground_albedo_max",
            ));
        }
        if self.black_albedo >= self.white_albedo {
            return Err(FieldError::new(
                "black_albedo",
                "must be darker than white_albedo",
            ));
        }
        params::in_range("ground_texel_m", self.ground_texel_m, 1e-3, 1.0)?;
        params::in_range(
            "ground_feature_m",
            self.ground_feature_m,
            4.0 * self.ground_texel_m,
            1024.0 * self.ground_texel_m,
        )?;
        params::positive("shadow_radius_m", self.shadow_radius_m)
    }
}

impl Validate for SensorSettings {
    fn validate(&self) -> Result<(), FieldError> {
        // Zero exposure renders an all-black frame: no light reaches the sensor.
        params::positive("exposure_time_s", self.exposure_time_s)?;
        params::in_range("exposure_time_s", self.exposure_time_s, 0.0, 1.0)?;
        params::positive("exposure.gain", self.exposure.gain)?;
        params::positive(
            "exposure.full_scale_exposure_s",
            self.exposure.full_scale_exposure_s,
        )?;
        params::non_negative("read_noise.sigma_dn", self.read_noise.sigma_dn)?;
        params::in_range(
            "shot_noise.full_well_e",
            self.shot_noise.full_well_e,
            1.0,
            1e7,
        )?;
        params::in_range("vignetting.strength", self.vignetting.strength, 0.0, 1.0)?;
        params::in_range(
            "motion_blur.px_per_sample",
            self.motion_blur.px_per_sample,
            0.05,
            100.0,
        )?;
        if !(1..=MAX_MOTION_SAMPLES).contains(&self.motion_blur.max_samples) {
            return Err(FieldError::new(
                "motion_blur.max_samples",
                format!(
                    "must be in [1, {MAX_MOTION_SAMPLES}], got {}",
                    self.motion_blur.max_samples
                ),
            ));
        }
        Ok(())
    }
}
