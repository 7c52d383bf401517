//! `[camera]`: the camera update's measurement model, noise and gates, and
//! `[camera.noise_by_size]`, the detector's measured accuracy by tag size.

use crate::params::{self, FieldError, Validate};
use serde::{Deserialize, Serialize};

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
