//! Reference frames and rotations (Beard 2008, section 1).
//!
//! Consumes Euler angles and vectors; produces rotation matrices and rate maps. All matrices
//! here are *coordinate transforms* in Beard's sense: `R_a^b` maps the coordinates of a fixed
//! vector in frame `a` to its coordinates in frame `b` (`p^b = R_a^b p^a`). Names read
//! `<to>_from_<from>` so a transform cannot be applied the wrong way round.
//!
//! Frames: inertial NED (`i`), vehicle (`v`, NED axes at the centre of mass), vehicle-1 (`v1`,
//! `v` yawed by psi), vehicle-2 (`v2`, `v1` pitched by theta), body (`b`, `v2` rolled by phi:
//! x nose, y right, z belly) and camera (`c`, section 5.3: x = body right, y = body back,
//! z = optical axis = body z).
//!
//! Quaternions are Hamilton's (`i j k = -1`, the convention of nalgebra and ROS), stored as
//! `[w, x, y, z]`. Unlike the matrices above, a quaternion here is an *attitude*: the rotation
//! taking body vectors to the vehicle (world) frame, whose matrix is `R_b^v` (eq. 16's), as the
//! dataset files and ROS messages store it.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use std::f64::consts::PI;

/// Right-handed frame rotation about x by `phi` (section 1.1, `R_v2^b(phi)`).
pub fn rot_x(phi: f64) -> Matrix3<f64> {
    let (s, c) = phi.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, s, 0.0, -s, c)
}

/// Right-handed frame rotation about y by `theta` (section 1.1, `R_v1^v2(theta)`).
pub fn rot_y(theta: f64) -> Matrix3<f64> {
    let (s, c) = theta.sin_cos();
    Matrix3::new(c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, c)
}

/// Right-handed frame rotation about z by `psi` (section 1.1, `R_v^v1(psi)`).
pub fn rot_z(psi: f64) -> Matrix3<f64> {
    let (s, c) = psi.sin_cos();
    Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0)
}

/// `R_v^b(phi, theta, psi) = R_phi R_theta R_psi` (section 1.2.5), vehicle to body.
pub fn body_from_vehicle(phi: f64, theta: f64, psi: f64) -> Matrix3<f64> {
    rot_x(phi) * rot_y(theta) * rot_z(psi)
}

/// `R_b^v = (R_v^b)^T` (property P.1), body to vehicle; the matrix of eq. (16).
pub fn vehicle_from_body(phi: f64, theta: f64, psi: f64) -> Matrix3<f64> {
    body_from_vehicle(phi, theta, psi).transpose()
}

/// `R_v1^b = R_phi R_theta`: vehicle-1 to body. The printed section 6.6 matrix includes psi;
/// errata item 4 corrects it to roll and pitch only.
pub fn body_from_vehicle1(phi: f64, theta: f64) -> Matrix3<f64> {
    rot_x(phi) * rot_y(theta)
}

/// `R_v^v1(psi)`: vehicle (NED) to vehicle-1.
pub fn vehicle1_from_vehicle(psi: f64) -> Matrix3<f64> {
    rot_z(psi)
}

/// Body to camera for the section 5.3 mounting: `p^c = (p^b_y, -p^b_x, p^b_z)`.
pub fn camera_from_body() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
}

/// Eq. (3), the rotation formula: a *left-handed* rotation of vector `p` about the unit vector
/// `n` by `mu`. `n` is normalised here so callers cannot pass a scaled axis by mistake.
pub fn rotate_vector(p: &Vector3<f64>, n: &Vector3<f64>, mu: f64) -> Vector3<f64> {
    let n = n.normalize();
    let (s, c) = mu.sin_cos();
    n * ((1.0 - c) * p.dot(&n)) + p * c - n.cross(p) * s
}

/// Eq. (7): body rates `(p, q, r)` from Euler-angle rates.
pub fn body_rates_from_euler_rates(phi: f64, theta: f64) -> Matrix3<f64> {
    let (sp, cp) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    Matrix3::new(1.0, 0.0, -st, 0.0, cp, sp * ct, 0.0, -sp, cp * ct)
}

/// Eqs. (8) / (14) / (18): Euler-angle rates from body rates. Singular at theta = +-90 deg
/// (gimbal lock), where `1/cos(theta)` diverges.
pub fn euler_rates_from_body_rates(phi: f64, theta: f64) -> Matrix3<f64> {
    let (sp, cp) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    let tt = st / ct;
    Matrix3::new(1.0, sp * tt, cp * tt, 0.0, cp, -sp, 0.0, sp / ct, cp / ct)
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let mut w = a % (2.0 * PI);
    if w <= -PI {
        w += 2.0 * PI;
    } else if w > PI {
        w -= 2.0 * PI;
    }
    w
}

/// The unit quaternion of `q_wxyz = [w, x, y, z]` (Hamilton), normalised here.
pub fn quat_from_wxyz(q_wxyz: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3]))
}

/// `[w, x, y, z]` of `q` with `w >= 0`: `q` and `-q` are the same rotation, and one sign keeps
/// files diff-friendly.
pub fn wxyz_of(q: UnitQuaternion<f64>) -> [f64; 4] {
    let q = if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    };
    [q.w, q.i, q.j, q.k]
}

/// `[w, x, y, z]` (`w >= 0`) of the rotation matrix `r` (orthonormalised by nalgebra's
/// conversion): `R_b^v` gives the body-to-world attitude.
pub fn quat_wxyz_from_matrix(r: &Matrix3<f64>) -> [f64; 4] {
    wxyz_of(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(*r),
    ))
}

/// The rotation matrix of `[w, x, y, z]` (normalised here): `R_b^v` of a body-to-world
/// attitude, `p^v = R p^b`.
pub fn matrix_from_quat_wxyz(q_wxyz: [f64; 4]) -> Matrix3<f64> {
    quat_from_wxyz(q_wxyz).to_rotation_matrix().into_inner()
}

/// Body-to-world attitude `[w, x, y, z]` (`w >= 0`) of Beard's Euler angles: the rotation
/// whose matrix is `R_b^v = R_v^b(phi, theta, psi)^T`, i.e. yaw about z, then pitch, then
/// roll, applied to body vectors.
pub fn quat_wxyz_from_euler(phi: f64, theta: f64, psi: f64) -> [f64; 4] {
    quat_wxyz_from_matrix(&vehicle_from_body(phi, theta, psi))
}

/// Beard's `[phi, theta, psi]` of a body-to-world attitude `[w, x, y, z]` (normalised here),
/// `psi` in (-pi, pi]. With `R_v^b = R^T`: `theta = -asin(R_v^b[0][2])`,
/// `phi = atan2(R_v^b[1][2], R_v^b[2][2])`, `psi = atan2(R_v^b[0][1], R_v^b[0][0])` (section
/// 1.2.5's matrix).
pub fn euler_from_quat_wxyz(q_wxyz: [f64; 4]) -> [f64; 3] {
    let r_vb = matrix_from_quat_wxyz(q_wxyz).transpose();
    let theta = -r_vb[(0, 2)].clamp(-1.0, 1.0).asin();
    let phi = r_vb[(1, 2)].atan2(r_vb[(2, 2)]);
    let psi = r_vb[(0, 1)].atan2(r_vb[(0, 0)]);
    [phi, theta, wrap_angle(psi)]
}

/// `R_b^v1 = R_v1^b(phi, theta)^T` (body to vehicle-1) from the sines and cosines of roll and
/// pitch, for a caller that has them already: every entry of `R_phi R_theta` is a single
/// product, so this equals [`body_from_vehicle1`]`(phi, theta)^T` to the bit.
pub fn vehicle1_from_body_sin_cos(sp: f64, cp: f64, st: f64, ct: f64) -> Matrix3<f64> {
    Matrix3::new(ct, sp * st, cp * st, 0.0, cp, -sp, -st, sp * ct, cp * ct)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const TOL: f64 = 1e-12;

    fn angle() -> impl Strategy<Value = f64> {
        -PI..PI
    }

    proptest! {
        /// P.1: the inverse of a rotation is its transpose.
        #[test]
        fn p1_inverse_is_transpose(phi in angle(), theta in angle(), psi in angle()) {
            let r = body_from_vehicle(phi, theta, psi);
            let e = (r * r.transpose() - Matrix3::identity()).abs().max();
            prop_assert!(e < TOL, "R R^T - I = {e}");
        }

        /// P.2: composition; R_v^b = R_v2^b R_v1^v2 R_v^v1 and v1 -> b composes with v -> v1.
        #[test]
        fn p2_composition(phi in angle(), theta in angle(), psi in angle()) {
            let direct = body_from_vehicle(phi, theta, psi);
            let composed = body_from_vehicle1(phi, theta) * vehicle1_from_vehicle(psi);
            prop_assert!((direct - composed).abs().max() < TOL);
        }

        /// P.3: proper rotations, det = +1.
        #[test]
        fn p3_det_one(phi in angle(), theta in angle(), psi in angle()) {
            let d = body_from_vehicle(phi, theta, psi).determinant();
            prop_assert!((d - 1.0).abs() < TOL);
        }

        /// Eq. (7) is the inverse of eq. (14) away from gimbal lock. cos(theta) >= cos(80 deg)
        /// keeps the condition number below ~35, so 1e-10 is far above round-off.
        #[test]
        fn rate_maps_are_inverse(phi in angle(), theta in -1.396f64..1.396) {
            let m = body_rates_from_euler_rates(phi, theta) * euler_rates_from_body_rates(phi, theta);
            prop_assert!((m - Matrix3::identity()).abs().max() < 1e-10);
        }

        /// The rotation formula (3) about the z axis reproduces R_0^1 (section 1.1 example),
        /// i.e. a left-handed rotation of the vector equals a right-handed rotation of the frame.
        #[test]
        fn rotation_formula_matches_frame_rotation(mu in angle(), x in -5.0f64..5.0, y in -5.0f64..5.0, z in -5.0f64..5.0) {
            let p = Vector3::new(x, y, z);
            let q = rotate_vector(&p, &Vector3::z(), mu);
            prop_assert!((q - rot_z(mu) * p).abs().max() < 1e-12);
            let qx = rotate_vector(&p, &Vector3::x(), mu);
            prop_assert!((qx - rot_x(mu) * p).abs().max() < 1e-12);
        }

        /// The attitude quaternion of the Euler angles has the matrix `R_b^v`, unit norm and
        /// `w >= 0`, and gives the angles back (away from gimbal lock, where `psi` and `phi`
        /// are no longer separate).
        #[test]
        fn quaternion_round_trips_the_euler_angles(phi in angle(), theta in -1.4f64..1.4, psi in angle()) {
            let q = quat_wxyz_from_euler(phi, theta, psi);
            prop_assert!(q[0] >= 0.0);
            prop_assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-12);
            let r = matrix_from_quat_wxyz(q);
            prop_assert!((r - vehicle_from_body(phi, theta, psi)).abs().max() < 1e-12);
            let e = euler_from_quat_wxyz(q);
            prop_assert!((e[0] - phi).abs() < 1e-9 && (e[1] - theta).abs() < 1e-9);
            prop_assert!(wrap_angle(e[2] - psi).abs() < 1e-9);
        }

        /// The sine-cosine form of `R_b^v1` is the transposed rotation product to the bit.
        #[test]
        fn vehicle1_from_body_sin_cos_is_the_product(phi in angle(), theta in angle()) {
            let (sp, cp) = phi.sin_cos();
            let (st, ct) = theta.sin_cos();
            prop_assert_eq!(
                vehicle1_from_body_sin_cos(sp, cp, st, ct),
                body_from_vehicle1(phi, theta).transpose()
            );
        }

        #[test]
        fn wrap_is_in_range_and_equivalent(a in -100.0f64..100.0) {
            let w = wrap_angle(a);
            prop_assert!(w > -PI && w <= PI);
            prop_assert!(((a - w) / (2.0 * PI)).fract().abs() < 1e-9 || (1.0 - ((a - w) / (2.0 * PI)).fract().abs()) < 1e-9);
        }
    }

    #[test]
    fn printed_body_from_vehicle_matrix() {
        // Section 1.2.5's expanded matrix, entry by entry.
        let (phi, theta, psi) = (0.3_f64, -0.2_f64, 1.1_f64);
        let (sp, cp) = phi.sin_cos();
        let (st, ct) = theta.sin_cos();
        let (ss, cs) = psi.sin_cos();
        let printed = Matrix3::new(
            ct * cs,
            ct * ss,
            -st,
            sp * st * cs - cp * ss,
            sp * st * ss + cp * cs,
            sp * ct,
            cp * st * cs + sp * ss,
            cp * st * ss - sp * cs,
            cp * ct,
        );
        assert!((body_from_vehicle(phi, theta, psi) - printed).abs().max() < TOL);
    }

    #[test]
    fn camera_axes() {
        // Body forward (nose) appears as image -y; body right as image +x.
        let c = camera_from_body();
        assert_eq!(c * Vector3::x(), Vector3::new(0.0, -1.0, 0.0));
        assert_eq!(c * Vector3::y(), Vector3::new(1.0, 0.0, 0.0));
        assert_eq!(c * Vector3::z(), Vector3::new(0.0, 0.0, 1.0));
        assert!((c.determinant() - 1.0).abs() < TOL);
    }

    /// The normalisation and the sign: a scaled quaternion is the same attitude, and
    /// `-q` comes back as `q`.
    #[test]
    fn quaternion_normalisation_and_sign() {
        let q = quat_wxyz_from_euler(0.3, -0.2, 2.9);
        let scaled = q.map(|v| 2.5 * v);
        assert!(
            (matrix_from_quat_wxyz(scaled) - matrix_from_quat_wxyz(q))
                .abs()
                .max()
                < 1e-15
        );
        let negated = q.map(|v| -v);
        let back = wxyz_of(quat_from_wxyz(negated));
        assert!(back.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-15));
        assert_eq!(quat_wxyz_from_euler(0.0, 0.0, 0.0), [1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn wrap_edges() {
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
    }
}
