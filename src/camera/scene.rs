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
//!
//! ## Several tags on one plate
//! `extra_tags` adds further tags of the same family (id, edge, centre offset in the plate
//! frame: forward along `psi_t`, right), drawn over the main tag in list order, each with its
//! own white ring. A landing pad nests a small tag in the main tag's centre
//! (`models/target-landing.toml`): the renderer draws all of them on one cell grid whose
//! cell is the main tag's cell divided by an integer `k` ([`TargetParams::grid`]), so every
//! tag edge is still a grid line with exact-area coverage. [`TargetParams::tags`] lists the
//! plate's tags, main tag first.

use crate::params::{self, FieldError, Validate};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Number of codes in the tag36h11 family (AprilTag 3).
pub const TAG36H11_NCODES: u32 = 587;

/// Tag families the renderer can draw.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
pub enum TagFamily {
    /// The AprilTag 3 tag36h11 family.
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
    /// Family of the tag(s) on the plate.
    pub tag_family: TagFamily,
    /// Id of the main tag.
    pub tag_id: u32,
    /// Edge of the tag's black border, m.
    pub tag_size_m: f64,
    /// Height of the top plate above the ground, m.
    pub plate_height_m: f64,
    /// Edge of the square white plate (the robot's footprint), m.
    pub plate_size_m: f64,
    /// Further tags on the plate (same family), drawn over the main tag in this order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extra_tags: Vec<PlateTag>,
}

impl params::Shipped for TargetParams {
    const FILE: &'static str = "target.toml";
}

impl Default for TargetParams {
    /// The shipped `models/target.toml`.
    fn default() -> Self {
        <Self as params::Shipped>::shipped()
    }
}

/// One tag on the plate: its id, the edge of its black border and the offset of its centre
/// from the plate centre in the plate frame (`[forward, right]`, forward = the robot's heading
/// `psi_t`, the tag's top edge), m. Tags are not rotated against the plate.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PlateTag {
    /// Tag id.
    pub id: u32,
    /// Edge of the tag's black border, m.
    pub size_m: f64,
    /// Centre offset from the plate centre, `[forward, right]`, m.
    #[serde(default)]
    pub offset_m: [f64; 2],
}

impl PlateTag {
    /// `offset_m` is exactly zero (the main tag's geometry).
    pub fn is_centred(&self) -> bool {
        self.offset_m == [0.0, 0.0]
    }
}

/// The renderer's cell grid for a plate (see [`TargetParams::grid`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TagGrid {
    /// Grid cells per main-tag cell.
    pub refine: usize,
    /// Grid cells per side (the grid is centred on the plate centre).
    pub total: usize,
    /// Grid cell edge, m.
    pub cell_m: f64,
    /// Per tag (main first): its bitmap's first grid column and row, and grid cells per bitmap
    /// cell.
    pub placements: Vec<TagPlacement>,
}

/// Where a tag's bitmap lies on the [`TagGrid`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagPlacement {
    /// The tag.
    pub tag: PlateTag,
    /// First grid column of the tag's bitmap.
    pub col0: usize,
    /// First grid row of the tag's bitmap.
    pub row0: usize,
    /// Grid cells per bitmap cell.
    pub scale: usize,
}

/// Largest grid refinement tried, and the largest grid side.
const MAX_REFINE: usize = 64;
const MAX_GRID: usize = 1024;

impl TargetParams {
    /// The plate's tags, the main tag (`tag_id`, `tag_size_m`, centred) first.
    pub fn tags(&self) -> Vec<PlateTag> {
        let mut v = Vec::with_capacity(1 + self.extra_tags.len());
        v.push(PlateTag {
            id: self.tag_id,
            size_m: self.tag_size_m,
            offset_m: [0.0, 0.0],
        });
        v.extend_from_slice(&self.extra_tags);
        v
    }

    /// The tag with this id, if the plate carries it.
    pub fn tag(&self, id: u32) -> Option<PlateTag> {
        self.tags().into_iter().find(|t| t.id == id)
    }

    /// The one cell grid all tags are drawn on: the smallest refinement `k` (grid cell =
    /// main cell `tag_size_m / 8` divided by `k`) on which every extra tag's cell is a whole
    /// number of grid cells and its bitmap starts on a grid line; the grid is centred on the
    /// plate and covers every bitmap. Without extra tags it is the main bitmap itself (`k = 1`,
    /// 10 x 10), so single-tag renders do not change.
    pub fn grid(&self) -> Result<TagGrid, FieldError> {
        const CELLS: f64 = 10.0; // bitmap cells per side (tag36h11 and the black square)
        const BORDER: f64 = 8.0;
        let main_cell = self.tag_size_m / BORDER;
        let near_int = |v: f64| (v - v.round()).abs() < 1e-6 * v.abs().max(1.0);
        'k: for k in 1..=MAX_REFINE {
            let cell_m = main_cell / k as f64;
            // Half extents in grid cells from the plate centre; main bitmap first.
            let mut spans = vec![(-(5 * k as i64), -(5 * k as i64), k)];
            for t in &self.extra_tags {
                let n = t.size_m / BORDER / cell_m;
                if !near_int(n) || n.round() < 1.0 {
                    continue 'k;
                }
                let n = n.round() as usize;
                let half = 0.5 * CELLS * n as f64;
                let c0 = t.offset_m[1] / cell_m - half;
                let r0 = -t.offset_m[0] / cell_m - half;
                if !near_int(c0) || !near_int(r0) {
                    continue 'k;
                }
                spans.push((c0.round() as i64, r0.round() as i64, n));
            }
            let half = spans
                .iter()
                .map(|&(c, r, n)| {
                    let e = 10 * n as i64;
                    c.abs().max((c + e).abs()).max(r.abs()).max((r + e).abs())
                })
                .max()
                .unwrap_or(5);
            let total = 2 * half as usize;
            if total > MAX_GRID {
                break;
            }
            let tags = self.tags();
            let placements = spans
                .iter()
                .zip(tags)
                .map(|(&(c, r, n), tag)| TagPlacement {
                    tag,
                    col0: (c + half) as usize,
                    row0: (r + half) as usize,
                    scale: n,
                })
                .collect();
            return Ok(TagGrid {
                refine: k,
                total,
                cell_m,
                placements,
            });
        }
        Err(FieldError::new(
            "extra_tags",
            format!(
                "every extra tag's size_m / 8 and its bitmap corner (offset_m -+ 0.625 size_m) \
                 must lie on a common grid of tag_size_m / (8 k) = {main_cell} m / k for an \
                 integer k <= {MAX_REFINE} with at most {MAX_GRID} cells per side"
            ),
        ))
    }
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
        // The plate first: a nested tag's offset is checked against it.
        // The bitmap's white ring must fit on the plate: 10 cells of S / 8.
        let min_plate = self.tag_size_m * 10.0 / 8.0;
        if self.plate_size_m < min_plate * (1.0 - 1e-12) || self.plate_size_m > 1000.0 {
            return Err(FieldError::new(
                "plate_size_m",
                format!(
                    "must be >= 1.25 tag_size_m = {min_plate} (the white quiet-zone ring) and <= 1000, got {}",
                    crate::limits::readable(self.plate_size_m)
                ),
            ));
        }
        for (i, t) in self.extra_tags.iter().enumerate() {
            let f = |name: &str| format!("extra_tags[{i}].{name}");
            params::in_range(&f("size_m"), t.size_m, 1e-3, 100.0)?;
            params::finite(&f("offset_m[0]"), t.offset_m[0])?;
            params::finite(&f("offset_m[1]"), t.offset_m[1])?;
            if self.tag_family == TagFamily::Tag36h11 && t.id >= TAG36H11_NCODES {
                return Err(FieldError::new(
                    f("id"),
                    format!("tag36h11 has ids 0..{}, got {}", TAG36H11_NCODES - 1, t.id),
                ));
            }
            if t.id == self.tag_id || self.extra_tags[..i].iter().any(|o| o.id == t.id) {
                return Err(FieldError::new(
                    f("id"),
                    format!("id {} is already on the plate (ids must differ)", t.id),
                ));
            }
            // Its white ring must lie on the plate.
            let reach = t.offset_m[0].abs().max(t.offset_m[1].abs()) + 0.625 * t.size_m;
            if reach > 0.5 * self.plate_size_m * (1.0 + 1e-12) {
                return Err(FieldError::new(
                    f("offset_m"),
                    format!(
                        "the tag with its white ring reaches {reach} m from the plate centre, \
                         beyond the plate's half edge {}",
                        0.5 * self.plate_size_m
                    ),
                ));
            }
        }
        if !self.extra_tags.is_empty() {
            self.grid()?;
        }
        Ok(())
    }
}

/// Failure building the scene.
#[derive(Debug, Error)]
pub enum SceneError {
    /// The AprilTag library cannot create the named family.
    #[error("AprilTag family {0} could not be created")]
    FamilyUnavailable(&'static str),
    /// The tag id is beyond the family's codes.
    #[error("tag id {id} out of range for {family} ({ncodes} codes)")]
    BadId {
        /// The family.
        family: &'static str,
        /// The id asked for.
        id: u32,
        /// Number of codes in the family.
        ncodes: u32,
    },
    /// The family's code table has a layout the bitmap builder does not handle.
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
    /// Cell colours, row-major, `total_width` per row, `true` = white.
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

    /// Every tag of the plate drawn on its [`TagGrid`] (row-major, `grid.total` per row,
    /// `true` = white): the main bitmap, each cell `refine x refine` grid cells, then each
    /// extra tag (its own bitmap, white ring included) over it.
    pub fn composite(t: &TargetParams, grid: &TagGrid) -> Result<Vec<bool>, SceneError> {
        let n = grid.total;
        let mut white = vec![true; n * n];
        for p in &grid.placements {
            let b = match t.tag_family {
                TagFamily::Tag36h11 => Self::tag36h11(p.tag.id)?,
                TagFamily::BlackSquare => Self::black_square(),
            };
            for y in 0..b.total_width * p.scale {
                for x in 0..b.total_width * p.scale {
                    let (gx, gy) = (p.col0 + x, p.row0 + y);
                    if gx < n && gy < n {
                        white[gy * n + gx] = b.is_white(x / p.scale, y / p.scale);
                    }
                }
            }
        }
        Ok(white)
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

    /// Whether every value is finite.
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
    /// Plate centre north, NED, m.
    pub north_m: f64,
    /// Plate centre east, NED, m.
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

    /// Whether every value is finite.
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

#[cfg(test)]
mod tests {
    use super::*;

    /// tag36h11 ids whose 4 centre data cells (bitmap cells 4..6 x 4..6) are black.
    fn centre_black_ids() -> Vec<u32> {
        (0..TAG36H11_NCODES)
            .filter(|&id| {
                let b = TagBitmap::tag36h11(id).unwrap();
                (4..6).all(|y| (4..6).all(|x| !b.is_white(x, y)))
            })
            .collect()
    }

    /// A nested centre tag needs a main tag whose 4 centre bits are black: 31 of the 587
    /// codes (about 1/19, near the 1/16 of random bits), the landing pad's id 48 the first.
    #[test]
    fn codes_with_black_centre_cells() {
        let ids = centre_black_ids();
        assert_eq!(ids.len(), 31);
        assert_eq!(ids[0], 48);
        assert!(
            !ids.contains(&0),
            "the single-tag default id 0 has a white centre bit"
        );
    }
}
