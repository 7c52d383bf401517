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

use nalgebra::{Matrix3, Vector3};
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

    #[test]
    fn wrap_edges() {
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
    }
}
