//! Pinhole camera geometry shared by the renderer, the detectors' geometry helpers and the
//! EKF's exact pixel model (section 5.3, errata "Camera axes").
//!
//! Convention (written once, here): the camera is rigid on the body; with zero mounting tilt
//! its optical axis is body z (down), image x is body y (right) and image y is body -x (back):
//! `p^c = (p^b_y, -p^b_x, p^b_z)`. Pixels follow OpenCV: `(0, 0)` is the *centre* of the
//! top-left pixel, x grows right, y grows down; a centred camera has `cx = (W - 1) / 2`,
//! `cy = (H - 1) / 2`. Beard's `eps_x, eps_y` are pixel offsets from the principal point:
//! `eps_x = u - cx`, `eps_y = v - cy`.

use crate::frames;
use crate::params::{self, FieldError, Validate};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Image size and intrinsics as written in `models/camera.toml`: either a horizontal field of
/// view (square pixels, centred principal point) or explicit `fx, fy, cx, cy`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsSpec {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Horizontal field of view, degrees; used when `fx` is absent.
    #[serde(default)]
    pub hfov_deg: Option<f64>,
    /// Horizontal focal length, px; overrides `hfov_deg`.
    #[serde(default)]
    pub fx: Option<f64>,
    /// Vertical focal length, px (default `fx`).
    #[serde(default)]
    pub fy: Option<f64>,
    /// Principal point x, px (default `(W - 1) / 2`).
    #[serde(default)]
    pub cx: Option<f64>,
    /// Principal point y, px (default `(H - 1) / 2`).
    #[serde(default)]
    pub cy: Option<f64>,
}

/// Resolved pinhole intrinsics, pixels.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Intrinsics {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Horizontal focal length, px.
    pub fx: f64,
    /// Vertical focal length, px.
    pub fy: f64,
    /// Principal point x (OpenCV pixel convention), px.
    pub cx: f64,
    /// Principal point y (OpenCV pixel convention), px.
    pub cy: f64,
}

impl IntrinsicsSpec {
    /// Resolves the focal lengths and principal point, checking the size (8 to 16384 px a side)
    /// and the values.
    pub fn resolve(&self) -> Result<Intrinsics, FieldError> {
        if self.width < 8 || self.height < 8 || self.width > 16384 || self.height > 16384 {
            return Err(FieldError::new(
                "width",
                format!(
                    "image size {}x{} out of [8, 16384]",
                    self.width, self.height
                ),
            ));
        }
        let (w, h) = (self.width as f64, self.height as f64);
        let fx = match (self.fx, self.hfov_deg) {
            (Some(fx), _) => {
                params::positive("fx", fx)?;
                fx
            }
            (None, Some(fov)) => {
                params::in_range("hfov_deg", fov, 1.0, 170.0)?;
                (w / 2.0) / (fov.to_radians() / 2.0).tan()
            }
            (None, None) => return Err(FieldError::new("hfov_deg", "give hfov_deg or fx")),
        };
        let fy = self.fy.unwrap_or(fx);
        params::positive("fy", fy)?;
        let cx = self.cx.unwrap_or((w - 1.0) / 2.0);
        let cy = self.cy.unwrap_or((h - 1.0) / 2.0);
        params::finite("cx", cx)?;
        params::finite("cy", cy)?;
        Ok(Intrinsics {
            width: self.width,
            height: self.height,
            fx,
            fy,
            cx,
            cy,
        })
    }
}

/// Radial-tangential (Brown-Conrady, OpenCV's first four) distortion coefficients.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Distortion {
    /// First radial coefficient.
    #[serde(default)]
    pub k1: f64,
    /// Second radial coefficient.
    #[serde(default)]
    pub k2: f64,
    /// First tangential coefficient.
    #[serde(default)]
    pub p1: f64,
    /// Second tangential coefficient.
    #[serde(default)]
    pub p2: f64,
}

impl Distortion {
    /// Whether every coefficient is zero (no distortion).
    pub fn is_zero(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0 && self.p1 == 0.0 && self.p2 == 0.0
    }

    /// Distorts normalised image coordinates `(x, y) = (X/Z, Y/Z)`.
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Inverts [`Distortion::apply`] by fixed-point iteration (converges for the mild
    /// distortion of real lenses; 20 iterations reach ~1e-12 for |k1| < 0.3 at the corners).
    pub fn remove(&self, xd: f64, yd: f64) -> (f64, f64) {
        if self.is_zero() {
            return (xd, yd);
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (dx, dy) = self.apply(x, y);
            x += xd - dx;
            y += yd - dy;
        }
        (x, y)
    }
}

/// Camera mounting on the body: position of the optical centre in body coordinates and a
/// small tilt (roll, pitch, yaw of the camera relative to the nominal section 5.3 mounting).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Mount {
    /// Optical centre in body coordinates, m.
    #[serde(default)]
    pub offset_m: [f64; 3],
    /// Extra rotation of the camera about its own x, y, z axes, degrees.
    #[serde(default)]
    pub tilt_deg: [f64; 3],
}

/// A resolved camera: intrinsics, distortion and the body-to-camera transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Pinhole intrinsics.
    pub k: Intrinsics,
    /// Lens distortion.
    pub distortion: Distortion,
    /// `R_b^c` including the mounting tilt.
    pub camera_from_body: Matrix3<f64>,
    /// Optical centre in body coordinates, metres.
    pub offset_b: Vector3<f64>,
}

impl Camera {
    /// The camera with intrinsics `k`, `distortion` and mounting `mount` (tilt applied after the
    /// nominal section 5.3 rotation).
    pub fn new(k: Intrinsics, distortion: Distortion, mount: &Mount) -> Self {
        let t = mount.tilt_deg.map(f64::to_radians);
        let tilt = frames::rot_x(t[0]) * frames::rot_y(t[1]) * frames::rot_z(t[2]);
        Self {
            k,
            distortion,
            camera_from_body: tilt * frames::camera_from_body(),
            offset_b: Vector3::from(mount.offset_m),
        }
    }

    /// An ideal camera: no distortion, nominal mounting.
    pub fn ideal(k: Intrinsics) -> Self {
        Self::new(k, Distortion::default(), &Mount::default())
    }

    /// Camera-frame coordinates of a point given in body coordinates.
    pub fn point_in_camera(&self, p_b: &Vector3<f64>) -> Vector3<f64> {
        self.camera_from_body * (p_b - self.offset_b)
    }

    /// Pixel of a camera-frame point, or `None` behind the camera (`Z <= 1e-9 m`).
    pub fn project_camera(&self, p_c: &Vector3<f64>) -> Option<[f64; 2]> {
        if p_c.z <= 1e-9 || !p_c.iter().all(|v| v.is_finite()) {
            return None;
        }
        let (x, y) = self.distortion.apply(p_c.x / p_c.z, p_c.y / p_c.z);
        Some([self.k.fx * x + self.k.cx, self.k.fy * y + self.k.cy])
    }

    /// Pixel of a body-frame point.
    pub fn project_body(&self, p_b: &Vector3<f64>) -> Option<[f64; 2]> {
        self.project_camera(&self.point_in_camera(p_b))
    }

    /// Unit ray in camera coordinates through pixel `(u, v)`.
    pub fn ray_camera(&self, u: f64, v: f64) -> Vector3<f64> {
        let (x, y) = self
            .distortion
            .remove((u - self.k.cx) / self.k.fx, (v - self.k.cy) / self.k.fy);
        Vector3::new(x, y, 1.0).normalize()
    }

    /// Whether a pixel lies inside the image (pixel centres span `[0, W-1] x [0, H-1]`; the
    /// image area spans half a pixel beyond).
    pub fn in_image(&self, px: [f64; 2]) -> bool {
        crate::pixels::in_image(px, (self.k.width, self.k.height), 0.0)
    }
}

impl Validate for Distortion {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("distortion.k1", self.k1, -1.0, 1.0)?;
        params::in_range("distortion.k2", self.k2, -1.0, 1.0)?;
        params::in_range("distortion.p1", self.p1, -0.1, 0.1)?;
        params::in_range("distortion.p2", self.p2, -0.1, 0.1)
    }
}

impl Validate for Mount {
    fn validate(&self) -> Result<(), FieldError> {
        params::all_finite("mount.offset_m", &self.offset_m)?;
        for (i, t) in self.tilt_deg.iter().enumerate() {
            params::in_range(&format!("mount.tilt_deg[{i}]"), *t, -45.0, 45.0)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k640() -> Intrinsics {
        IntrinsicsSpec {
            width: 640,
            height: 480,
            hfov_deg: Some(90.0),
            fx: None,
            fy: None,
            cx: None,
            cy: None,
        }
        .resolve()
        .unwrap()
    }

    #[test]
    fn fov_resolves_to_focal_length() {
        let k = k640();
        assert!((k.fx - 320.0).abs() < 1e-9);
        assert_eq!(k.cx, 319.5);
        assert_eq!(k.cy, 239.5);
    }

    #[test]
    fn axes_follow_section_5_3() {
        let cam = Camera::ideal(k640());
        // A point 1 m ahead of the nose and 10 m below projects above the centre (image -y).
        let ahead = cam.project_body(&Vector3::new(1.0, 0.0, 10.0)).unwrap();
        assert!((ahead[0] - 319.5).abs() < 1e-12 && ahead[1] < 239.5);
        // A point to the right projects right of centre.
        let right = cam.project_body(&Vector3::new(0.0, 1.0, 10.0)).unwrap();
        assert!(right[0] > 319.5 && (right[1] - 239.5).abs() < 1e-12);
        assert!(cam.project_body(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn distortion_round_trip() {
        let d = Distortion {
            k1: -0.2,
            k2: 0.05,
            p1: 0.001,
            p2: -0.0005,
        };
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.6, 0.45)] {
            let (xd, yd) = d.apply(x, y);
            let (xu, yu) = d.remove(xd, yd);
            assert!((xu - x).abs() < 1e-9 && (yu - y).abs() < 1e-9);
        }
    }

    #[test]
    fn ray_inverts_projection() {
        let cam = Camera::ideal(k640());
        let p = Vector3::new(0.4, -0.7, 3.0);
        let px = cam.project_camera(&p).unwrap();
        let ray = cam.ray_camera(px[0], px[1]);
        assert!((ray - p.normalize()).norm() < 1e-12);
    }
}
