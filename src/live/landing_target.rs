//! The `LANDING_TARGET` message (MAVLink common set, id 149) from one frame's detection
//! and the filter's estimate, in the form PX4 and ArduPilot read it.
//!
//! Fields (common.xml's definitions):
//! - `angle_x`, `angle_y` (rad): the target's angular offset from the image centre. They are
//!   given about the body axes (`MAV_FRAME_BODY_FRD` orientation): with the tag's ray in
//!   the body frame `r_b = R_c^b ray_c` (the calibration's mounting and distortion removed),
//!   `angle_x = atan2(r_b.y, r_b.z)` (towards body right) and `angle_y = atan2(-r_b.x,
//!   r_b.z)` (towards body back, image down), so that `(-tan angle_y, tan angle_x, 1)` is
//!   the line of sight in the body frame, as ArduPilot's companion backend rebuilds it.
//! - `distance` (m): the filter's range to the tag, `|p|`, when it has an estimate, else the
//!   pinhole range of the detected tag size `f S / s_px` (a tilted tag reads long).
//! - `size_x`, `size_y` (rad): the tag's angular size, `s_px / f_x` and `s_px / f_y`.
//! - `x, y, z` (m), `q` and `position_valid = 1` when the estimate is valid and not stale,
//!   in the form the autopilot reads ([`AutopilotForm`]):
//!   - **PX4** (its landing-target estimator takes an absolute position): `frame =
//!     MAV_FRAME_LOCAL_NED`, the tag at `p_tag = p_vehicle - R_v1^v(psi) p` in the
//!     autopilot's local frame (its `LOCAL_POSITION_NED` and yaw needed) and its yaw
//!     `psi - psi_rel` as `q = (cos, 0, 0, sin)` of half of it;
//!   - **ArduPilot** (its MAVLink backend refuses frames other than `MAV_FRAME_BODY_FRD` and
//!     `MAV_FRAME_LOCAL_FRD`): `frame = MAV_FRAME_BODY_FRD`, the tag relative to the vehicle
//!     in the body frame, `R_v1^b(phi, theta) (-p)`, and `q` zero.
//!
//!   Otherwise `position_valid = 0`, `frame = MAV_FRAME_BODY_FRD` and `x, y, z, q` zero (the
//!   angles stay valid).
//! - `type = LANDING_TARGET_TYPE_VISION_FIDUCIAL` (2); `target_num` the tag id (mod 256).
//! - `time_usec`: the frame's capture time in the autopilot's clock.

use crate::camera::Camera;
use crate::detect::Detection;
use nalgebra::Vector3;

/// `MAV_FRAME_LOCAL_NED`.
pub const MAV_FRAME_LOCAL_NED: u8 = 1;
/// `MAV_FRAME_BODY_FRD`.
pub const MAV_FRAME_BODY_FRD: u8 = 12;
/// `LANDING_TARGET_TYPE_VISION_FIDUCIAL`.
pub const LANDING_TARGET_TYPE_VISION_FIDUCIAL: u8 = 2;

/// The message's fields (plain numbers; the link encodes them).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LandingTarget {
    /// Capture time in the autopilot's clock, us.
    pub time_usec: u64,
    /// Target id (the tag id mod 256).
    pub target_num: u8,
    /// `MAV_FRAME` of `x, y, z, q`.
    pub frame: u8,
    /// Angular offset towards body right, rad.
    pub angle_x: f32,
    /// Angular offset towards body back (image down), rad.
    pub angle_y: f32,
    /// Range to the target, m.
    pub distance: f32,
    /// Angular size along image x, rad.
    pub size_x: f32,
    /// Angular size along image y, rad.
    pub size_y: f32,
    /// Target north in the local frame, m.
    pub x: f32,
    /// Target east in the local frame, m.
    pub y: f32,
    /// Target down in the local frame, m.
    pub z: f32,
    /// Target orientation `[w, x, y, z]` in the local frame.
    pub q: [f32; 4],
    /// `LANDING_TARGET_TYPE`.
    pub target_type: u8,
    /// Whether `x, y, z, q` hold a position.
    pub position_valid: bool,
}

/// Which autopilot's reading of `x, y, z` the message follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum AutopilotForm {
    /// Absolute position in `MAV_FRAME_LOCAL_NED`.
    Px4,
    /// Position relative to the vehicle in `MAV_FRAME_BODY_FRD`.
    Ardupilot,
}

/// What the autopilot reported that the local position needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehiclePose {
    /// Vehicle position in the local NED frame (`LOCAL_POSITION_NED`), m.
    pub position_ned_m: Vector3<f64>,
    /// Vehicle yaw (`ATTITUDE_QUATERNION`), rad.
    pub yaw_rad: f64,
}

/// The filter's relative estimate, when usable (valid and not stale).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativeEstimate {
    /// Quadrotor relative to the tag, vehicle-1 frame, m.
    pub p_v1_m: Vector3<f64>,
    /// `psi - psi_t`, rad.
    pub psi_rel_rad: f64,
    /// Roll and pitch `(phi, theta)`, rad.
    pub roll_pitch_rad: (f64, f64),
}

/// The line-of-sight angles `(angle_x, angle_y)` of pixel `(u, v)` about the body axes.
pub fn body_angles(camera: &Camera, center_px: [f64; 2]) -> (f64, f64) {
    let ray_c = camera.ray_camera(center_px[0], center_px[1]);
    let r_b = camera.camera_from_body.transpose() * ray_c;
    (r_b.y.atan2(r_b.z), (-r_b.x).atan2(r_b.z))
}

/// The message for a frame captured at `time_usec` (autopilot clock) in which `d` was
/// detected, in `form`.
#[allow(clippy::too_many_arguments)]
pub fn compose(
    form: AutopilotForm,
    time_usec: u64,
    d: &Detection,
    camera: &Camera,
    tag_size_m: f64,
    estimate: Option<RelativeEstimate>,
    vehicle: Option<VehiclePose>,
) -> LandingTarget {
    let (ax, ay) = body_angles(camera, d.center);
    let f = 0.5 * (camera.k.fx + camera.k.fy);
    let distance = match estimate {
        Some(e) => e.p_v1_m.norm(),
        None if d.size_px > 0.0 => f * tag_size_m / d.size_px,
        None => 0.0,
    };
    let mut m = LandingTarget {
        time_usec,
        target_num: (d.id % 256) as u8,
        frame: MAV_FRAME_BODY_FRD,
        angle_x: ax as f32,
        angle_y: ay as f32,
        distance: distance as f32,
        size_x: (d.size_px / camera.k.fx) as f32,
        size_y: (d.size_px / camera.k.fy) as f32,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        q: [0.0; 4],
        target_type: LANDING_TARGET_TYPE_VISION_FIDUCIAL,
        position_valid: false,
    };
    match (form, estimate, vehicle) {
        (AutopilotForm::Px4, Some(e), Some(v)) => {
            let r_v_v1 = crate::frames::vehicle1_from_vehicle(v.yaw_rad).transpose();
            let p_tag = v.position_ned_m - r_v_v1 * e.p_v1_m;
            let yaw_t = crate::frames::wrap_angle(v.yaw_rad - e.psi_rel_rad);
            let (s, c) = (yaw_t / 2.0).sin_cos();
            m.frame = MAV_FRAME_LOCAL_NED;
            m.x = p_tag.x as f32;
            m.y = p_tag.y as f32;
            m.z = p_tag.z as f32;
            m.q = [c as f32, 0.0, 0.0, s as f32];
            m.position_valid = true;
        }
        (AutopilotForm::Ardupilot, Some(e), _) => {
            let (phi, theta) = e.roll_pitch_rad;
            let p_b = crate::frames::body_from_vehicle1(phi, theta) * -e.p_v1_m;
            m.x = p_b.x as f32;
            m.y = p_b.y as f32;
            m.z = p_b.z as f32;
            m.position_valid = true;
        }
        _ => {}
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Mount};

    fn cam() -> Camera {
        Camera::ideal(Intrinsics {
            width: 640,
            height: 480,
            fx: 400.0,
            fy: 400.0,
            cx: 319.5,
            cy: 239.5,
        })
    }

    fn det(u: f64, v: f64, size_px: f64) -> Detection {
        Detection {
            id: 7,
            corners: [[0.0; 2]; 4],
            center: [u, v],
            size_px,
            heading_rad: 0.0,
            margin: 50.0,
            border: false,
            tag: None,
        }
    }

    #[test]
    fn angles_follow_the_body_axes() {
        let c = cam();
        // A point 1 m right of and 2 m below the camera projects right of centre: +angle_x.
        let px = c.project_body(&Vector3::new(0.0, 1.0, 2.0)).unwrap();
        let (ax, ay) = body_angles(&c, px);
        assert!((ax - 0.5f64.atan()).abs() < 1e-9 && ay.abs() < 1e-9);
        // A point ahead of the camera (body +x) is up in the image: angle_y = -atan(x/z).
        let px = c.project_body(&Vector3::new(1.0, 0.0, 2.0)).unwrap();
        let (ax, ay) = body_angles(&c, px);
        assert!(ax.abs() < 1e-9 && (ay + 0.5f64.atan()).abs() < 1e-9);
        // A mount tilted about camera x changes the pixel, not the body angles.
        let tilted = Camera::new(
            c.k,
            c.distortion,
            &Mount {
                offset_m: [0.0; 3],
                tilt_deg: [10.0, 0.0, 0.0],
            },
        );
        let p_b = Vector3::new(0.3, -0.2, 2.0);
        let (ax, ay) = body_angles(&tilted, tilted.project_body(&p_b).unwrap());
        assert!((ax - (-0.2f64).atan2(2.0)).abs() < 1e-9);
        assert!((ay - (-0.3f64).atan2(2.0)).abs() < 1e-9);
    }

    #[test]
    fn local_position_from_the_relative_estimate() {
        let c = cam();
        let e = RelativeEstimate {
            // 1 m behind the tag (v1 x) and 3 m above it.
            p_v1_m: Vector3::new(-1.0, 0.0, -3.0),
            psi_rel_rad: 0.25,
            roll_pitch_rad: (0.0, 0.0),
        };
        let v = VehiclePose {
            position_ned_m: Vector3::new(10.0, 5.0, -3.5),
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        let m = compose(
            AutopilotForm::Px4,
            42,
            &det(319.5, 239.5, 40.0),
            &c,
            0.2,
            Some(e),
            Some(v),
        );
        assert!(m.position_valid && m.frame == MAV_FRAME_LOCAL_NED);
        // Facing east, "behind" is west: the tag is 1 m east of the vehicle, 3 m below it.
        assert!((m.x - 10.0).abs() < 1e-5 && (m.y - 6.0).abs() < 1e-5 && (m.z + 0.5).abs() < 1e-5);
        let yaw = 2.0 * (m.q[3] as f64).atan2(m.q[0] as f64);
        assert!((yaw - (std::f64::consts::FRAC_PI_2 - 0.25)).abs() < 1e-6);
        assert!((m.distance as f64 - 10f64.sqrt()).abs() < 1e-5);
        assert_eq!((m.time_usec, m.target_num), (42, 7));
        // PX4 needs the local position: without it the angles only.
        let m = compose(
            AutopilotForm::Px4,
            42,
            &det(319.5, 239.5, 40.0),
            &c,
            0.2,
            Some(e),
            None,
        );
        assert!(!m.position_valid && m.frame == MAV_FRAME_BODY_FRD);
    }

    #[test]
    fn ardupilot_form_is_body_relative() {
        let e = RelativeEstimate {
            p_v1_m: Vector3::new(-1.0, 0.5, -3.0),
            psi_rel_rad: 0.0,
            // Pitched nose-up 0.1 rad: the tag below and ahead moves back in the body frame.
            roll_pitch_rad: (0.0, 0.1),
        };
        let m = compose(
            AutopilotForm::Ardupilot,
            1,
            &det(319.5, 239.5, 40.0),
            &cam(),
            0.2,
            Some(e),
            None,
        );
        assert!(m.position_valid && m.frame == MAV_FRAME_BODY_FRD);
        let want = crate::frames::body_from_vehicle1(0.0, 0.1) * Vector3::new(1.0, -0.5, 3.0);
        assert!(
            (m.x as f64 - want.x).abs() < 1e-5
                && (m.y as f64 - want.y).abs() < 1e-5
                && (m.z as f64 - want.z).abs() < 1e-5
        );
        assert!(want.x < 1.0, "nose-up pitch moves the tag back: {want}");
    }

    #[test]
    fn without_estimate_angles_only_and_pinhole_range() {
        let m = compose(
            AutopilotForm::Px4,
            1,
            &det(319.5, 239.5, 40.0),
            &cam(),
            0.2,
            None,
            None,
        );
        assert!(!m.position_valid && m.frame == MAV_FRAME_BODY_FRD);
        assert!((m.distance - 2.0).abs() < 1e-6); // 400 px * 0.2 m / 40 px
        assert!((m.size_x - 0.1).abs() < 1e-7);
        assert_eq!(m.q, [0.0; 4]);
    }
}
