//! ROS frame conventions (REP-103 / REP-105) and tagloop's (NED world, FRD body), converted
//! in one place. Everything that reads or writes ROS messages goes through these functions.
//!
//! - **World**: ROS `map` / `odom` is ENU (x east, y north, z up); tagloop's is NED.
//! - **Body**: ROS `base_link` is FLU (x forward, y left, z up); tagloop's (Beard's) is FRD.
//! - **Camera**: ROS's optical frame (`*_optical_frame`: z forward along the optical axis,
//!   x right, y down in the image) is tagloop's camera frame as it stands (see
//!   [`crate::frames::camera_from_body`]), so only the body side of the mount changes.
//! - **Yaw**: ENU yaw is measured from east towards north, NED yaw from north towards east:
//!   `psi_NED = pi/2 - psi_ENU`.
//!
//! The two axis changes are signed permutations (their own inverses), so a round trip of a
//! vector is exact in floating point; rotations go through matrices and come back to within
//! rounding (~1e-16).

use crate::frames::{self, matrix_from_quat_wxyz, quat_wxyz_from_matrix};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use std::f64::consts::FRAC_PI_2;

/// `p_ENU = R p_NED` (and `p_NED = R p_ENU`: the matrix is its own inverse).
pub fn enu_from_ned() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
}

/// `p_FLU = R p_FRD` (its own inverse).
pub fn flu_from_frd() -> Matrix3<f64> {
    Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0)
}

/// A world vector (position, velocity) from NED to ENU.
pub fn enu_from_ned_vec(v: [f64; 3]) -> [f64; 3] {
    [v[1], v[0], -v[2]]
}

/// A world vector from ENU to NED.
pub fn ned_from_enu_vec(v: [f64; 3]) -> [f64; 3] {
    [v[1], v[0], -v[2]]
}

/// A body vector (rates, specific force) from FRD to FLU.
pub fn flu_from_frd_vec(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// A body vector from FLU to FRD.
pub fn frd_from_flu_vec(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// Body-to-world attitude: tagloop's `q` (FRD body to NED world, `[w, x, y, z]`) as the ROS
/// `base_link` (FLU) to ENU world quaternion, `[w, x, y, z]`.
pub fn q_enu_flu_from_q_ned_frd(q_ned_frd: [f64; 4]) -> [f64; 4] {
    let r = matrix_from_quat_wxyz(q_ned_frd);
    quat_wxyz_from_matrix(&(enu_from_ned() * r * flu_from_frd()))
}

/// The inverse of [`q_enu_flu_from_q_ned_frd`].
pub fn q_ned_frd_from_q_enu_flu(q_enu_flu: [f64; 4]) -> [f64; 4] {
    let r = matrix_from_quat_wxyz(q_enu_flu);
    quat_wxyz_from_matrix(&(enu_from_ned() * r * flu_from_frd()))
}

/// `psi_NED = pi/2 - psi_ENU`, wrapped to `(-pi, pi]`.
pub fn yaw_ned_from_enu(psi_enu_rad: f64) -> f64 {
    frames::wrap_angle(FRAC_PI_2 - psi_enu_rad)
}

/// `psi_ENU = pi/2 - psi_NED`, wrapped to `(-pi, pi]`.
pub fn yaw_enu_from_ned(psi_ned_rad: f64) -> f64 {
    frames::wrap_angle(FRAC_PI_2 - psi_ned_rad)
}

/// ENU-world quaternion `[w, x, y, z]` of a level body with NED heading `psi_ned_rad` (a
/// ground robot): a rotation about ENU z by `psi_ENU`.
pub fn q_enu_level_from_yaw_ned(psi_ned_rad: f64) -> [f64; 4] {
    let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_enu_from_ned(psi_ned_rad));
    frames::wxyz_of(q)
}

/// NED heading of an ENU-world quaternion `[w, x, y, z]` (the yaw of its 3-2-1 angles after
/// conversion to NED / FRD).
pub fn yaw_ned_from_q_enu(q_enu_wxyz: [f64; 4]) -> f64 {
    let q = q_ned_frd_from_q_enu_flu(q_enu_wxyz);
    frames::euler_from_quat_wxyz(q)[2]
}

/// Camera mount, ROS side: `R_FLU_C` (camera optical frame to `base_link`) from tagloop's
/// `R_b^c` (FRD body to camera): `R_FLU_C = R_FLU_FRD (R_b^c)^T`.
pub fn flu_from_camera(camera_from_body_frd: &Matrix3<f64>) -> Matrix3<f64> {
    flu_from_frd() * camera_from_body_frd.transpose()
}

/// The inverse of [`flu_from_camera`]: tagloop's `R_b^c` from `R_FLU_C`.
pub fn camera_from_body_frd(flu_from_camera: &Matrix3<f64>) -> Matrix3<f64> {
    (flu_from_frd() * flu_from_camera).transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::{euler_from_quat_wxyz, quat_wxyz_from_euler};
    use proptest::prelude::*;

    const G: f64 = 9.81;

    #[test]
    fn level_quad_at_rest_reads_plus_g_on_flu_z() {
        // tagloop's accelerometer at rest (NED body, drag-free): specific force (0, 0, -g).
        let a_frd = [0.0, 0.0, -G];
        assert_eq!(flu_from_frd_vec(a_frd), [0.0, 0.0, G]);
        assert_eq!(frd_from_flu_vec([0.0, 0.0, G]), a_frd);
    }

    #[test]
    fn yaw_conventions() {
        // Facing north: NED yaw 0, ENU yaw pi/2. Facing east: NED pi/2, ENU 0.
        assert!((yaw_enu_from_ned(0.0) - FRAC_PI_2).abs() < 1e-15);
        assert!((yaw_ned_from_enu(0.0) - FRAC_PI_2).abs() < 1e-15);
        // The level quaternion's NED yaw is the one it was built from.
        for psi in [-3.0, -1.0, 0.0, 0.4, 2.5, 3.1] {
            let q = q_enu_level_from_yaw_ned(psi);
            assert!((yaw_ned_from_q_enu(q) - psi).abs() < 1e-12, "psi {psi}");
        }
    }

    #[test]
    fn north_in_ned_is_y_in_enu() {
        assert_eq!(enu_from_ned_vec([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]);
        assert_eq!(enu_from_ned_vec([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0]);
        let m = enu_from_ned() * Vector3::new(1.0, 2.0, 3.0);
        assert_eq!([m.x, m.y, m.z], enu_from_ned_vec([1.0, 2.0, 3.0]));
    }

    #[test]
    fn nominal_mount_camera_z_is_flu_down() {
        // tagloop's nominal mount: optical axis = body z (down).
        let r = flu_from_camera(&crate::frames::camera_from_body());
        let z = r * Vector3::z();
        assert_eq!([z.x, z.y, z.z], [0.0, 0.0, -1.0]);
        // Image x (right) is body right = FLU -y; image y (down the image) is body back.
        let x = r * Vector3::x();
        assert_eq!([x.x, x.y, x.z], [0.0, -1.0, 0.0]);
        let y = r * Vector3::y();
        assert_eq!([y.x, y.y, y.z], [-1.0, 0.0, 0.0]);
    }

    #[test]
    fn level_quad_attitude_maps_to_enu_yaw() {
        // A level quadrotor with NED yaw psi is, in ROS, a rotation about up by pi/2 - psi.
        let psi = 0.7;
        let q = q_enu_flu_from_q_ned_frd(quat_wxyz_from_euler(0.0, 0.0, psi));
        let expect = q_enu_level_from_yaw_ned(psi);
        for k in 0..4 {
            assert!((q[k] - expect[k]).abs() < 1e-12, "{q:?} vs {expect:?}");
        }
    }

    proptest! {
        #[test]
        fn attitude_round_trip(phi in -1.4f64..1.4, theta in -1.4f64..1.4, psi in -3.1f64..3.1) {
            let q = quat_wxyz_from_euler(phi, theta, psi);
            let back = q_ned_frd_from_q_enu_flu(q_enu_flu_from_q_ned_frd(q));
            let e = euler_from_quat_wxyz(back);
            prop_assert!((e[0] - phi).abs() < 1e-9);
            prop_assert!((e[1] - theta).abs() < 1e-9);
            prop_assert!(crate::frames::wrap_angle(e[2] - psi).abs() < 1e-9);
        }

        #[test]
        fn rotated_vectors_agree(phi in -1.4f64..1.4, theta in -1.4f64..1.4, psi in -3.1f64..3.1,
                                 v in prop::array::uniform3(-5.0f64..5.0)) {
            // A body vector taken to the world is the same vector whichever convention does it.
            let q = quat_wxyz_from_euler(phi, theta, psi);
            let w_ned = matrix_from_quat_wxyz(q) * Vector3::from(v);
            let w_enu = matrix_from_quat_wxyz(q_enu_flu_from_q_ned_frd(q)) * Vector3::from(flu_from_frd_vec(v));
            let back = ned_from_enu_vec([w_enu.x, w_enu.y, w_enu.z]);
            for k in 0..3 {
                prop_assert!((back[k] - w_ned[k]).abs() < 1e-9);
            }
        }

        #[test]
        fn yaw_formula_matches_quaternion(phi in -1.0f64..1.0, theta in -1.0f64..1.0, psi in -3.1f64..3.1) {
            // The ENU yaw of the converted attitude (3-2-1 about z up) is pi/2 - psi_NED.
            let q = q_enu_flu_from_q_ned_frd(quat_wxyz_from_euler(phi, theta, psi));
            let r = matrix_from_quat_wxyz(q);
            // Heading of the body x axis projected on the ENU ground plane.
            let x = r * Vector3::x();
            let psi_enu = x.y.atan2(x.x);
            prop_assert!(crate::frames::wrap_angle(psi_enu - yaw_enu_from_ned(psi)).abs() < 1e-9);
        }

        #[test]
        fn mount_round_trip(a in -0.5f64..0.5, b in -0.5f64..0.5, c in -0.5f64..0.5) {
            let r_cb = crate::frames::camera_from_body()
                * crate::frames::rot_x(a) * crate::frames::rot_y(b) * crate::frames::rot_z(c);
            let back = camera_from_body_frd(&flu_from_camera(&r_cb));
            prop_assert!((back - r_cb).abs().max() < 1e-12);
        }
    }
}
