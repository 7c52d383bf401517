//! Pixel size measurement `eps_s` (section 7.1, Fig. 18).
//!
//! The crate's `eps_s` is the square root of the area of the tag's projected quad (its black
//! border), AprilTag's size convention. The exact model projects the four border corners and
//! takes the square root of the shoelace area, so it accounts for tilt, perspective and the
//! camera mounting; looking straight down it equals `f S / h` with `h = -p_z` the height
//! above the tag, the small-angle model.

use super::beard9::{State, PZ};

/// Square root of the area of a quad given by its corners in cyclic order, px (the crate's
/// `eps_s`, written once in [`crate::pixels`]).
pub fn size_from_corners(c: &[[f64; 2]; 4]) -> f64 {
    crate::pixels::size_px(c)
}

/// Small-angle model `eps_s = f S / (-p_z)`; `None` unless the quadrotor is above the tag.
pub fn predict_small_angle(x: &State, focal_px: f64, tag_size_m: f64) -> Option<f64> {
    let h = -x[PZ];
    if h <= 1e-6 {
        return None;
    }
    Some(focal_px * tag_size_m / h)
}
