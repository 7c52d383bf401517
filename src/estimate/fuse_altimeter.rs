//! Altimeter measurement model, eq. (54) generalised to a tilted sonar over the ground.
//!
//! The ultrasonic range finder looks along body z and reports the range to the surface
//! below. The relative state is referred to the tag plate, whose top is `plate_height_m` above
//! the ground; with the sonar seeing the ground the reading is
//! `y = (-p_z + plate_height_m) / (cos(phi) cos(theta))`,
//! which reduces to eq. (54), `y = -p_z`, for a level quadrotor with the plate at ground
//! level. Pass `plate_height_m = 0` for a sonar that sees the plate itself.

use nalgebra::SMatrix;

use super::ekf::{State, NX, PHI, PZ, THETA};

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
