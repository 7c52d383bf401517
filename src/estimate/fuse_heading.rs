//! Image heading measurement, eq. (57) in the crate convention.
//!
//! The heading is the angle of the tag's forward direction (centre to the middle of its top
//! edge) measured in the image from `-y` (body forward) towards `+x` (body right), wrapped to
//! (-pi, pi]. In vehicle-1 the tag's forward axis is `R_v^v1(psi) (cos psi_t, sin psi_t, 0) =
//! (cos(-psi_rel), sin(-psi_rel), 0)` and its right axis `(sin psi_rel, cos psi_rel, 0)`. The
//! exact model projects the tag centre and its top-edge corners and measures the angle
//! between them in the image; a level quadrotor sees `-psi_rel` (Beard's `pi/2 + psi` with
//! the `pi/2` removed by measuring from the image `-y` axis, and the sign fixed by
//! `psi_rel = psi - psi_t`).

use crate::frames::wrap_angle;

use super::beard9::{State, PSI};

/// Heading of the image vector from `center` to `top_mid`, rad in (-pi, pi] (the crate's
/// convention, written once in [`crate::pixels`]).
pub use crate::pixels::heading_from_points;

/// Small-angle model (level camera): `-psi_rel`.
pub fn predict_small_angle(x: &State) -> f64 {
    wrap_angle(-x[PSI])
}

/// Heading innovation `y - h`, wrapped to (-pi, pi].
pub fn innovation(measured_rad: f64, predicted_rad: f64) -> f64 {
    wrap_angle(measured_rad - predicted_rad)
}
