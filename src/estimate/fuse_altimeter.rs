//! Altimeter measurement model, eq. (54) generalised to a tilted sonar over the ground.
//!
//! The ultrasonic range finder looks along body z and reports the range to the surface
//! below. The relative state is referred to the tag plate, whose top is `plate_height_m` above
//! the ground; with the sonar seeing the ground the reading is
//! `y = (-p_z + plate_height_m) / (cos(phi) cos(theta))`,
//! which reduces to eq. (54), `y = -p_z`, for a level quadrotor with the plate at ground
//! level. Pass `plate_height_m = 0` for a sonar that sees the plate itself.

//!
//! **Two surfaces.** A sonar over a ground robot also sees the robot: its beam returns the
//! nearest surface inside its cone, the plate (top at the tag, offset 0) while the plate is
//! under the beam, the ground (offset `plate_height_m`) otherwise. [`coverage`] decides from
//! the predicted beam footprint and its uncertainty; where it cannot, the filter tries both
//! and keeps the one with the smaller NIS inside its gate.

use nalgebra::SMatrix;

use super::ekf::{State, NX, PHI, PSI, PX, PY, PZ, THETA};

/// The robot's top plate: a square of edge `size_m` centred on the tag, aligned with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plate {
    pub size_m: f64,
}

/// The surface a sonar reading comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    Ground,
    Plate,
}

/// Which surface the beam sees at state `x`: `Some(Plate)` if the plate is under the beam even
/// with the footprint's edge moved out by `margin_m` (its uncertainty), `Some(Ground)` if it is
/// clear of the plate by more than `margin_m`, `None` if ambiguous. The beam axis meets the
/// plate plane at `p + t r` (`r = R_b^v1 e_3` the body z axis in vehicle-1, `t = -p_z / r_z`);
/// the plate is under the beam when the cone's footprint (radius `t tan(half_angle)`) touches
/// the square ([`crate::sensors::beam_margin_m`], shared with the simulated sonar).
pub fn coverage(x: &State, plate: &Plate, half_angle_rad: f64, margin_m: f64) -> Option<Surface> {
    let (sp, cp) = x[PHI].sin_cos();
    let (st, ct) = x[THETA].sin_cos();
    let r = [st * cp, -sp, ct * cp];
    if r[2] < 0.1 || x[PZ] >= 0.0 {
        return Some(Surface::Ground);
    }
    let t = -x[PZ] / r[2];
    let hit = [x[PX] + t * r[0], x[PY] + t * r[1]];
    // Hit point in the tag's axes: fwd = (cos psi_rel, -sin psi_rel), right = (sin, cos).
    let (s, c) = x[PSI].sin_cos();
    let local = [hit[0] * c - hit[1] * s, hit[0] * s + hit[1] * c];
    let m = crate::sensors::beam_margin_m(local, plate.size_m, t * half_angle_rad.tan());
    if m + margin_m < 0.0 {
        Some(Surface::Plate)
    } else if m - margin_m > 0.0 {
        Some(Surface::Ground)
    } else {
        None
    }
}

/// Predicted range, m; `None` if the quadrotor is inverted or on edge (`c_phi c_theta` below
/// 0.1, beyond ~84 deg of tilt, where a sonar return is meaningless).
pub fn predict(x: &State, plate_height_m: f64) -> Option<f64> {
    let c = x[PHI].cos() * x[THETA].cos();
    if c < 0.1 {
        return None;
    }
    Some((-x[PZ] + plate_height_m) / c)
}

/// Analytic `C_alt = dy/dx` (the corrected eq. (58) for the tilted model): `dy/dp_z =
/// -1/(c_phi c_theta)`, `dy/dphi = y tan(phi)`, `dy/dtheta = y tan(theta)`.
pub fn jacobian(x: &State, plate_height_m: f64) -> Option<SMatrix<f64, 1, NX>> {
    let y = predict(x, plate_height_m)?;
    let c = x[PHI].cos() * x[THETA].cos();
    let mut h = SMatrix::<f64, 1, NX>::zeros();
    h[PZ] = -1.0 / c;
    h[PHI] = y * x[PHI].tan();
    h[THETA] = y * x[THETA].tan();
    Some(h)
}
