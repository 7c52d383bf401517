//! The analytic ground truth of a frame (tag corners, centre, size, heading), no rendering.

use super::Renderer;
use crate::camera::scene::{QuadPose, TargetPose};
use crate::frames;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The analytic ground truth of a frame, at the frame time (the middle of the exposure), in
/// OpenCV's pixel convention (`(0, 0)` = centre of the top-left pixel), with lens distortion.
///
/// **Corner order = the AprilTag library's** (`apriltag_detection_t::p`, checked against the
/// detector in `tests/camera_apriltag.rs`): `p[0]` the tag's bottom-left corner, `p[1]`
/// bottom-right, `p[2]` top-right, `p[3]` top-left, where "top" is the edge facing the robot's
/// heading and "left" is the robot's left; counter-clockwise on screen for an unmirrored view.
/// The corners are the outer corners of the black border (size `S`).
///
/// The AprilTag library (3.4.5) reports coordinates with pixel centres at `+0.5` (its `(0, 0)`
/// is the top-left pixel's corner): on rendered frames its corners sit `(+0.50, +0.50)` px
/// from this truth (measured mean `(0.495, 0.505)`), so subtract 0.5 from its output.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// NaN when a corner is behind the camera (then `visible` is false).
    pub corners: [[f64; 2]; 4],
    /// Projection of the tag's centre.
    pub center: [f64; 2],
    /// `eps_s`: square root of the area of the projected corner quad (`f S / h` looking
    /// straight down, Fig. 18).
    pub size_px: f64,
    /// Image heading (crate convention): angle of centre -> midpoint of the top edge's image
    /// corners (`p[2]`, `p[3]`), from image -y towards image +x, in (-pi, pi]. A level
    /// quadrotor with yaw `psi` sees `psi_t - psi`.
    pub heading_rad: f64,
    /// All four corners project into the image (pixel centres span `[0, W-1]`, the image area
    /// half a pixel more) and the camera is above the plate.
    pub visible: bool,
}

impl Renderer {
    /// The tag's corners in AprilTag order, as NED points.
    pub fn tag_corners_ned(&self, target: &TargetPose) -> [Vector3<f64>; 4] {
        let b = self.bitmap.border_start() as f64;
        let e = b + self.bitmap.width_at_border as f64;
        let z = -self.target.plate_height_m;
        // Bottom-left, bottom-right, top-right, top-left (row 0 = top = robot forward).
        [(b, e), (e, e), (e, b), (b, b)].map(|(s, t)| self.plate_point(target, s, t, z))
    }

    /// The analytic ground truth at the frame time (no rendering).
    pub fn truth(&self, quad: &QuadPose, target: &TargetPose) -> FrameTruth {
        let c0 = self.total as f64 / 2.0;
        let z = -self.target.plate_height_m;
        let corners_ned = self.tag_corners_ned(target);
        let proj = corners_ned.map(|p| self.project_ned(quad, &p));
        let center = self.project_ned(quad, &self.plate_point(target, c0, c0, z));
        let [phi, theta, psi] = quad.euler_rad;
        let optical_centre = quad.position_ned_m
            + frames::body_from_vehicle(phi, theta, psi).transpose() * self.cam.offset_b;
        let above = -optical_centre.z > self.target.plate_height_m;
        let nan = [f64::NAN; 2];
        let corners = proj.map(|p| p.unwrap_or(nan));
        let center = center.unwrap_or(nan);
        let mut area2 = 0.0;
        for i in 0..4 {
            let (a, b) = (corners[i], corners[(i + 1) % 4]);
            area2 += a[0] * b[1] - a[1] * b[0];
        }
        let size_px = (0.5 * area2.abs()).sqrt();
        let mid = [
            0.5 * (corners[2][0] + corners[3][0]),
            0.5 * (corners[2][1] + corners[3][1]),
        ];
        let heading_rad = frames::wrap_angle((mid[0] - center[0]).atan2(-(mid[1] - center[1])));
        let visible = above && proj.iter().all(|p| p.is_some_and(|p| self.cam.in_image(p)));
        FrameTruth {
            corners,
            center,
            size_px,
            heading_rad,
            visible,
        }
    }
}
