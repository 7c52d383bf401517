//! The scene the camera looks at: the ground robot's top plate with its tag
//! (`models/target.toml`), the tag bitmap generated from the AprilTag code table, and the
//! poses of the quadrotor and the robot.
//!
//! ## Tag geometry
//! The bitmap is `total_width x total_width` cells (tag36h11: 10 x 10): an outer ring of white
//! cells (part of the quiet zone), the black border (`width_at_border` = 8 cells, whose outer
//! edge is the tag size `S`, AprilTag's convention) and the 6 x 6 data cells. Row 0 is the
//! tag's top edge, which faces the robot's heading `psi_t`; column 0 is the robot's left. The
//! tag is printed face up, so a camera looking down sees it unmirrored. The white plate
//! (`plate_size_m`) extends the quiet zone beyond the bitmap.

use crate::params::{self, FieldError, Validate};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Number of codes in the tag36h11 family (AprilTag 3).
pub const TAG36H11_NCODES: u32 = 587;

/// Tag families the renderer can draw.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
pub enum TagFamily {
    #[serde(rename = "tag36h11")]
    Tag36h11,
    /// A plain black square of size `S` in a white quiet zone (tag36h11 layout with every data
    /// cell black): a calibration target for centroid and edge tests.
    #[serde(rename = "black_square")]
    BlackSquare,
}

/// `models/target.toml`: the tag on the robot's top plate.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TargetParams {
    pub tag_family: TagFamily,
    pub tag_id: u32,
    /// Edge of the tag's black border, m.
    pub tag_size_m: f64,
    /// Height of the top plate above the ground, m.
    pub plate_height_m: f64,
    /// Edge of the square white plate (the robot's footprint), m.
    pub plate_size_m: f64,
}

impl Validate for TargetParams {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("tag_size_m", self.tag_size_m, 1e-3, 100.0)?;
        params::in_range("plate_height_m", self.plate_height_m, 0.0, 100.0)?;
        params::finite("plate_size_m", self.plate_size_m)?;
        if self.tag_family == TagFamily::Tag36h11 && self.tag_id >= TAG36H11_NCODES {
            return Err(FieldError::new(
                "tag_id",
                format!(
                    "tag36h11 has ids 0..{}, got {}",
                    TAG36H11_NCODES - 1,
                    self.tag_id
                ),
            ));
        }
        // The bitmap's white ring must fit on the plate: 10 cells of S / 8.
        let min_plate = self.tag_size_m * 10.0 / 8.0;
        if self.plate_size_m < min_plate * (1.0 - 1e-12) || self.plate_size_m > 1000.0 {
            return Err(FieldError::new(
                "plate_size_m",
                format!(
                    "must be >= 1.25 tag_size_m = {min_plate} (the white quiet-zone ring) and <= 1000, got {}",
                    self.plate_size_m
                ),
            ));
        }
        Ok(())
    }
}

/// Failure building the scene.
#[derive(Debug, Error)]
pub enum SceneError {
    #[error("AprilTag family {0} could not be created")]
    FamilyUnavailable(&'static str),
    #[error("tag id {id} out of range for {family} ({ncodes} codes)")]
    BadId {
        family: &'static str,
        id: u32,
        ncodes: u32,
    },
    #[error("AprilTag family layout not supported: {0}")]
    Layout(String),
}

/// A tag as a grid of cells, row-major, row 0 = the tag's top edge; `true` = white.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TagBitmap {
    /// Cells per side of the whole bitmap (including the outer white ring).
    pub total_width: usize,
    /// Cells per side of the black border (its outer edge is the tag size `S`).
    pub width_at_border: usize,
    pub white: Vec<bool>,
}

impl TagBitmap {
    /// The bitmap for a target: tag36h11 from the AprilTag code table, or the black square.
    pub fn for_target(t: &TargetParams) -> Result<Self, SceneError> {
        match t.tag_family {
            TagFamily::Tag36h11 => Self::tag36h11(t.tag_id),
            TagFamily::BlackSquare => Ok(Self::black_square()),
        }
    }

    /// Cell at column `x`, row `y`.
    pub fn is_white(&self, x: usize, y: usize) -> bool {
        self.white[y * self.total_width + x]
    }

    /// First cell of the black border (the border spans `border_start..border_start +
    /// width_at_border`).
    pub fn border_start(&self) -> usize {
        (self.total_width - self.width_at_border) / 2
    }

    /// tag36h11 code `id`, read from the AprilTag library's family table
    /// (`apriltag_sys::tag36h11_create`).
    pub fn tag36h11(id: u32) -> Result<Self, SceneError> {
        // SAFETY: tag36h11_create returns a freshly allocated family (or NULL); we only read
        // it through `FamilyView::read` and free it exactly once with tag36h11_destroy.
        unsafe {
            let fam = apriltag_sys::tag36h11_create();
            if fam.is_null() {
                return Err(SceneError::FamilyUnavailable("tag36h11"));
            }
            let view = FamilyView::read(&*fam);
            apriltag_sys::tag36h11_destroy(fam);
            view?.bitmap("tag36h11", id)
        }
    }

    /// A black square of size `S` (8 x 8 black cells) in a one-cell white ring.
    pub fn black_square() -> Self {
        let (total, border) = (10usize, 8usize);
        let start = (total - border) / 2;
        let inside = |c: usize| (start..start + border).contains(&c);
        let white = (0..total * total)
            .map(|i| !(inside(i % total) && inside(i / total)))
            .collect();
        Self {
            total_width: total,
            width_at_border: border,
            white,
        }
    }
}

/// The parts of an `apriltag_family_t` the bitmap needs, copied out of C memory.
struct FamilyView {
    codes: Vec<u64>,
    width_at_border: usize,
    total_width: usize,
    reversed_border: bool,
    bit_x: Vec<u32>,
    bit_y: Vec<u32>,
}

impl FamilyView {
    /// # Safety
    /// `f` must be a valid family: `codes` holds `ncodes` entries, `bit_x`/`bit_y` `nbits`.
    unsafe fn read(f: &apriltag_sys::apriltag_family) -> Result<Self, SceneError> {
        if f.codes.is_null() || f.bit_x.is_null() || f.bit_y.is_null() || f.nbits > 64 {
            return Err(SceneError::Layout("null table or more than 64 bits".into()));
        }
        let n = f.nbits as usize;
        Ok(Self {
            codes: std::slice::from_raw_parts(f.codes, f.ncodes as usize).to_vec(),
            width_at_border: usize::try_from(f.width_at_border)
                .map_err(|_| SceneError::Layout("negative width_at_border".into()))?,
            total_width: usize::try_from(f.total_width)
                .map_err(|_| SceneError::Layout("negative total_width".into()))?,
            reversed_border: f.reversed_border,
            bit_x: std::slice::from_raw_parts(f.bit_x, n).to_vec(),
            bit_y: std::slice::from_raw_parts(f.bit_y, n).to_vec(),
        })
    }

    /// Lays the code out the way the AprilTag library draws it: everything black, a one-cell
    /// white ring just outside the black border (classic layout), then each set bit of the
    /// code (most significant first, bit `i` at cell `(bit_x[i], bit_y[i])` counted from the
    /// border's first cell) turned white.
    fn bitmap(&self, name: &'static str, id: u32) -> Result<TagBitmap, SceneError> {
        let code = *self.codes.get(id as usize).ok_or(SceneError::BadId {
            family: name,
            id,
            ncodes: self.codes.len() as u32,
        })?;
        let (total, border) = (self.total_width, self.width_at_border);
        if self.reversed_border || border + 2 > total || total > 64 {
            return Err(SceneError::Layout(format!(
                "{name}: only classic layouts (white ring outside the black border) are supported"
            )));
        }
        let mut white = vec![false; total * total];
        let ring = border + 2;
        let ring_start = (total - ring) / 2;
        let ring_end = ring_start + ring - 1;
        for i in ring_start..=ring_end {
            for &(x, y) in &[
                (i, ring_start),
                (i, ring_end),
                (ring_start, i),
                (ring_end, i),
            ] {
                white[y * total + x] = true;
            }
        }
        let start = (total - border) / 2;
        let nbits = self.bit_x.len();
        for i in 0..nbits {
            if code & (1u64 << (nbits - 1 - i)) != 0 {
                let (x, y) = (
                    self.bit_x[i] as usize + start,
                    self.bit_y[i] as usize + start,
                );
                if x >= total || y >= total {
                    return Err(SceneError::Layout(format!("{name}: bit {i} off the grid")));
                }
                white[y * total + x] = true;
            }
        }
        Ok(TagBitmap {
            total_width: total,
            width_at_border: border,
            white,
        })
    }
}

/// The quadrotor's pose at the frame time (the middle of the exposure), plus the motion the
/// renderer integrates over the exposure for motion blur.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadPose {
    /// Centre of mass, NED, m (altitude = `-position_ned_m.z`).
    pub position_ned_m: Vector3<f64>,
    /// `[phi, theta, psi]`, rad.
    pub euler_rad: [f64; 3],
    /// Velocity, NED, m/s (`R_b^v (u, v, w)`).
    pub velocity_ned_mps: Vector3<f64>,
    /// Body rates `[p, q, r]`, rad/s.
    pub body_rates_rad_s: [f64; 3],
}

impl QuadPose {
    /// A pose at rest.
    pub fn at(position_ned_m: Vector3<f64>, euler_rad: [f64; 3]) -> Self {
        Self {
            position_ned_m,
            euler_rad,
            velocity_ned_mps: Vector3::zeros(),
            body_rates_rad_s: [0.0; 3],
        }
    }

    /// A level pose at rest, `altitude_m` above the ground, heading `psi_rad`.
    pub fn level(north_m: f64, east_m: f64, altitude_m: f64, psi_rad: f64) -> Self {
        Self::at(
            Vector3::new(north_m, east_m, -altitude_m),
            [0.0, 0.0, psi_rad],
        )
    }

    /// The same pose moving with these NED velocity and body rates.
    pub fn moving(mut self, velocity_ned_mps: Vector3<f64>, body_rates_rad_s: [f64; 3]) -> Self {
        self.velocity_ned_mps = velocity_ned_mps;
        self.body_rates_rad_s = body_rates_rad_s;
        self
    }

    /// The pose `dt_s` later at constant velocity and body rates (first order in `dt_s`;
    /// Euler rates from eq. (14)). Exposures are a few ms, so the error is second order in
    /// the rotation over the exposure.
    pub fn advanced(&self, dt_s: f64) -> Self {
        let [phi, theta, psi] = self.euler_rad;
        let rates = crate::frames::euler_rates_from_body_rates(phi, theta)
            * Vector3::from(self.body_rates_rad_s);
        Self {
            position_ned_m: self.position_ned_m + self.velocity_ned_mps * dt_s,
            euler_rad: [
                phi + rates.x * dt_s,
                theta + rates.y * dt_s,
                psi + rates.z * dt_s,
            ],
            ..*self
        }
    }

    pub fn is_finite(&self) -> bool {
        self.position_ned_m.iter().all(|v| v.is_finite())
            && self.euler_rad.iter().all(|v| v.is_finite())
            && self.velocity_ned_mps.iter().all(|v| v.is_finite())
            && self.body_rates_rad_s.iter().all(|v| v.is_finite())
    }
}

/// The ground robot's pose (section 7.6 unicycle) at the frame time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetPose {
    pub north_m: f64,
    pub east_m: f64,
    /// `psi_t`, rad: the direction the tag's top edge faces.
    pub heading_rad: f64,
    /// `V_t`, m/s, along the heading (motion blur only).
    pub speed_mps: f64,
    /// `psi_t` rate, rad/s (motion blur only).
    pub turn_rate_rad_s: f64,
}

impl TargetPose {
    /// A robot at rest.
    pub fn at(north_m: f64, east_m: f64, heading_rad: f64) -> Self {
        Self {
            north_m,
            east_m,
            heading_rad,
            speed_mps: 0.0,
            turn_rate_rad_s: 0.0,
        }
    }

    /// The pose `dt_s` later (first order).
    pub fn advanced(&self, dt_s: f64) -> Self {
        let (s, c) = self.heading_rad.sin_cos();
        Self {
            north_m: self.north_m + self.speed_mps * c * dt_s,
            east_m: self.east_m + self.speed_mps * s * dt_s,
            heading_rad: self.heading_rad + self.turn_rate_rad_s * dt_s,
            ..*self
        }
    }

    pub fn is_finite(&self) -> bool {
        [
            self.north_m,
            self.east_m,
            self.heading_rad,
            self.speed_mps,
            self.turn_rate_rad_s,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}
