//! The navigation state, the first nine states of every filter layout (Beard 2008, section
//! 6.6): `x = (p_x, p_y, p_z, v_x, v_y, v_z, phi, theta, psi_rel)`:
//! - `p = R_v^v1(psi) (p_quad - p_tag)`, the quadrotor relative to the tag centre in the
//!   vehicle-1 frame (`p_z < 0` above the tag);
//! - `v = R_v^v1(psi) (v_quad - v_tag)`, the relative velocity resolved in vehicle-1 (equal to
//!   `p_dot` when the rotation of the vehicle-1 frame is neglected, as eqs. (20) and (33) do);
//! - `phi, theta` the quadrotor's roll and pitch;
//! - `psi_rel = psi - psi_t` the relative heading (section 7.5's `psi_tilde`).
//!
//! Beard's filter ([`super::beard9`]) has these nine; the bias-aware layouts
//! ([`super::imu_bias`], [`super::imu_scale`]) append theirs after them at the same indices,
//! so a measurement model is written once for [`State`] and its Jacobian gets zero columns for
//! the other states (`embed`).

use nalgebra::{SMatrix, SVector};

/// Number of navigation states.
pub const NX: usize = 9;
/// Index of `p_x`, vehicle-1, m.
pub const PX: usize = 0;
/// Index of `p_y`, vehicle-1, m.
pub const PY: usize = 1;
/// Index of `p_z`, vehicle-1 (negative above the tag), m.
pub const PZ: usize = 2;
/// Index of `v_x`, vehicle-1, m/s.
pub const VX: usize = 3;
/// Index of `v_y`, vehicle-1, m/s.
pub const VY: usize = 4;
/// Index of `v_z`, vehicle-1, m/s.
pub const VZ: usize = 5;
/// Index of the roll `phi`, rad.
pub const PHI: usize = 6;
/// Index of the pitch `theta`, rad.
pub const THETA: usize = 7;
/// Index of the relative heading `psi_rel = psi - psi_t`, rad.
pub const PSI: usize = 8;

/// The 9-state vector `(p, v, phi, theta, psi_rel)`.
pub type State = SVector<f64, NX>;
/// Covariance of the 9-state vector.
pub type Cov = SMatrix<f64, NX, NX>;

/// The navigation part (first nine states) of any layout's state.
pub(super) fn nav<const N: usize>(x: &SVector<f64, N>) -> State {
    x.fixed_rows::<NX>(0).into_owned()
}

/// A navigation-state Jacobian with zero columns for the remaining states.
pub(super) fn embed<const M: usize, const N: usize>(h: &SMatrix<f64, M, NX>) -> SMatrix<f64, M, N> {
    let mut out = SMatrix::<f64, M, N>::zeros();
    out.fixed_view_mut::<M, NX>(0, 0).copy_from(h);
    out
}
