//! The analytic ground truth of a frame (tag corners, centre, size, heading), no rendering.

use super::Renderer;
use crate::camera::scene::{PlateTag, QuadPose, TagPlacement, TargetPose};
use crate::frames;
use crate::pixels;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The analytic ground truth of a frame, at the frame time (the middle of the exposure), in
/// OpenCV's pixel convention (`(0, 0)` = centre of the top-left pixel), with lens distortion.
///
/// **Corner order = the AprilTag library's** (`apriltag_detection_t::p`, checked against the
/// detector in `tests/it/camera_apriltag.rs`): `p[0]` the tag's bottom-left corner, `p[1]`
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

/// One of the plate's tags and its ground truth in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TagTruth {
    /// The tag.
    pub tag: PlateTag,
    /// Its ground truth in the frame.
    pub truth: FrameTruth,
}

impl Renderer {
    /// The main tag's corners in AprilTag order, as NED points.
    pub(crate) fn tag_corners_ned(&self, target: &TargetPose) -> [Vector3<f64>; 4] {
        self.corners_ned_of(target, &self.placements[0])
    }

    /// The border's first and last grid lines (columns, rows) of a placed tag.
    fn border_lines(&self, p: &TagPlacement) -> ([f64; 2], [f64; 2]) {
        let b = (p.scale * self.bitmap.border_start()) as f64;
        let w = (p.scale * self.bitmap.width_at_border) as f64;
        let (s0, t0) = (p.col0 as f64 + b, p.row0 as f64 + b);
        ([s0, s0 + w], [t0, t0 + w])
    }

    fn corners_ned_of(&self, target: &TargetPose, p: &TagPlacement) -> [Vector3<f64>; 4] {
        let ([b, e], [bt, et]) = self.border_lines(p);
        let z = -self.target.plate_height_m;
        // Bottom-left, bottom-right, top-right, top-left (row 0 = top = robot forward).
        [(b, et), (e, et), (e, bt), (b, bt)].map(|(s, t)| self.plate_point(target, s, t, z))
    }

    /// The analytic ground truth of the main tag at the frame time (no rendering).
    pub fn truth(&self, quad: &QuadPose, target: &TargetPose) -> FrameTruth {
        self.truth_of(quad, target, &self.placements[0])
    }

    /// The ground truth of every tag on the plate (main first), at the frame time.
    pub fn tag_truths(&self, quad: &QuadPose, target: &TargetPose) -> Vec<TagTruth> {
        self.placements
            .iter()
            .map(|p| TagTruth {
                tag: p.tag,
                truth: self.truth_of(quad, target, p),
            })
            .collect()
    }

    fn truth_of(&self, quad: &QuadPose, target: &TargetPose, tag: &TagPlacement) -> FrameTruth {
        let ([b, e], [bt, et]) = self.border_lines(tag);
        let (cs, ct) = (0.5 * (b + e), 0.5 * (bt + et));
        let z = -self.target.plate_height_m;
        let corners_ned = self.corners_ned_of(target, tag);
        let proj = corners_ned.map(|p| self.project_ned(quad, &p));
        let center = self.project_ned(quad, &self.plate_point(target, cs, ct, z));
        let [phi, theta, psi] = quad.euler_rad;
        let optical_centre = quad.position_ned_m
            + frames::body_from_vehicle(phi, theta, psi).transpose() * self.cam.offset_b;
        let above = -optical_centre.z > self.target.plate_height_m;
        let nan = [f64::NAN; 2];
        let corners = proj.map(|p| p.unwrap_or(nan));
        let center = center.unwrap_or(nan);
        let size_px = pixels::size_px(&corners);
        let heading_rad = pixels::heading_from_corners(&corners, center);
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
