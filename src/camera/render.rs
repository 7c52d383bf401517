//! The software downward camera: renders the robot's tag plate on the textured ground from
//! the simulated pose, with the analytic ground truth of every frame.
//!
//! ## Scene
//! Ground plane `p_d = 0` with a seeded procedural texture; the robot is a box whose
//! footprint and top are the `plate_size_m` square, `plate_height_m` high, heading `psi_t`;
//! the top is white with the tag (see [`super::scene`]); the sides are dark; the ground next
//! to the box carries a soft contact shadow. Rays that miss the ground see a uniform sky.
//!
//! ## Image formation
//! A pixel's value is the box filter (mean over the pixel's area) of the scene's reflectance,
//! averaged over the exposure, then put through the sensor (exposure and gain, vignetting,
//! shot and read noise, 8-bit quantisation). For a pixel centre the renderer finds the
//! ray's intersections with the two horizontal planes (plate top and ground); for a flat plane
//! that is a homography of the pixel, so each plane costs one division per pixel.
//! * **Tag cells** (`antialias = "area"`): the pixel's footprint on the plate is, to first
//!   order, a parallelogram (the homography's Jacobian; exact up to ~1e-6 px over one pixel).
//!   If it stays inside one cell the pixel is flat; otherwise it straddles at most the four
//!   cells around the nearest grid vertex, and the covered areas of the pixel square on each
//!   side of the two grid lines are computed exactly ([`super::coverage`]). Edges are
//!   therefore placed with the precision of the float arithmetic, not of a sample grid.
//! * **Silhouette** (the plate's outline, the box's sides, the shadow's contact line):
//!   `supersample x supersample` point samples per pixel, only for pixels within 0.75 px of
//!   the box's projected outline.
//! * **Ground**: one bilinear texture sample per pixel (the texture is smooth at the texel
//!   scale, so it needs no area filter).
//! * **Motion blur**: the quadrotor and the robot move at constant velocity and rates over the
//!   exposure (a box shutter centred on the frame time); the image is the mean of `K` renders
//!   at evenly spaced instants, with `K` chosen from the image motion so that consecutive
//!   instants differ by at most `px_per_sample` pixels.
//!
//! Work is split over rows with rayon; every pixel is a pure function of the pose, the seed,
//! the frame index and its coordinates, so the image does not depend on the thread count.
//! After [`Renderer::new`], rendering allocates nothing (the per-frame state lives on the
//! stack).

use super::coverage;
use super::model::Camera;
use super::noise::{self, GaussianTable};
use super::params::{Antialias, CameraParams, MAX_MOTION_SAMPLES};
use super::scene::{QuadPose, SceneError, TagBitmap, TargetParams, TargetPose};
use super::texture::{floor_i32, floor_i32_finite, GroundTexture, CHUNK};
use crate::frames;
use crate::params::{FieldError, Validate};
use image::GrayImage;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Rows per rayon task.
const ROWS_PER_TASK: usize = 8;
/// Maximum vertices of the box's projected outline (8 corners).
const MAX_HULL: usize = 8;
/// Classification margin around the box's outline, px (> sqrt(2)/2, half a pixel diagonal).
const MARGIN_PX: f32 = 0.75;
/// Samples per axis when tag cells are smaller than a pixel (footprint > 1 cell).
const FINE_SUPERSAMPLE: u32 = 8;

/// Why a frame could not be rendered.
#[derive(Debug, Error)]
pub enum RenderError {
    #[error("camera/target parameters: field `{}`: {}", .0.field, .0.reason)]
    Params(FieldError),
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("output image is {got_w}x{got_h}, the camera renders {want_w}x{want_h}")]
    ImageSize {
        want_w: u32,
        want_h: u32,
        got_w: u32,
        got_h: u32,
    },
    #[error("pose is not finite")]
    NonFinitePose,
    #[error(
        "render window {}x{} at ({}, {}) does not lie inside the {width}x{height} image",
        .window.width, .window.height, .window.x, .window.y
    )]
    Window {
        window: Window,
        width: u32,
        height: u32,
    },
}

/// A rectangle of the image: columns `x..x + width`, rows `y..y + height` (full-frame pixels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Window {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

/// The analytic ground truth of a frame, at the frame time (the middle of the exposure), in
/// OpenCV's pixel convention (`(0, 0)` = centre of the top-left pixel), with lens distortion.
///
/// **Corner order = the AprilTag library's** (`apriltag_detection_t::p`, checked against the
/// detector in `tests/camera_apriltag.rs`): `p[0]` the tag's bottom-left corner, `p[1]`
/// bottom-right, `p[2]` top-right, `p[3]` top-left, where "top" is the edge facing the robot's
/// heading and "left" is the robot's left; counter-clockwise on screen for an unmirrored view.
/// The corners are the outer corners of the black border (size `S`).
///
/// The AprilTag library (3.4.5) reports coordinates with pixel centres at `+0.5` (its `(0, 0)`
/// is the top-left pixel's corner): on rendered frames its corners sit `(+0.50, +0.50)` px
/// from this truth (measured mean `(0.495, 0.505)`), so subtract 0.5 from its output.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// NaN when a corner is behind the camera (then `visible` is false).
    pub corners: [[f64; 2]; 4],
    /// Projection of the tag's centre.
    pub center: [f64; 2],
    /// `eps_s`: square root of the area of the projected corner quad (`f S / h` looking
    /// straight down, Fig. 18).
    pub size_px: f64,
    /// Image heading (crate convention): angle of centre -> midpoint of the top edge's image
    /// corners (`p[2]`, `p[3]`), from image -y towards image +x, in (-pi, pi]. A level
    /// quadrotor with yaw `psi` sees `psi_t - psi`.
    pub heading_rad: f64,
    /// All four corners project into the image (pixel centres span `[0, W-1]`, the image area
    /// half a pixel more) and the camera is above the plate.
    pub visible: bool,
}

/// Per-pixel rays when the lens distorts: undistorted normalised coordinates and their
/// Jacobian with respect to the pixel.
struct RayMap {
    xy: Vec<[f32; 2]>,
    jac: Vec<[f32; 4]>,
}

/// The geometry of one instant of the exposure, in `f32` for the pixel loops. "Ray
/// coordinates" are the pixel itself without distortion, the undistorted normalised image
/// coordinates with it.
#[derive(Clone, Copy)]
struct PoseGeom {
    /// Ray -> plate-top cell coordinates `(s den, t den, den)`; valid where `den > 0`.
    top: [f32; 9],
    /// Ray -> ground `(texel_x den, texel_y den, s den, t den, den)`; valid where `den > 0`.
    ground: [f32; 15],
    top_visible: bool,
    underground: bool,
    /// The camera's horizontal position in cell coordinates.
    cam_cell: [f32; 2],
    /// Outline of the projected box in ray coordinates: `n . (a, b) + c`, outward positive,
    /// unit normals.
    hull: [[f32; 3]; MAX_HULL],
    n_hull: usize,
    /// A box corner is behind the camera: no outline, every pixel near the robot is
    /// evaluated in full.
    whole: bool,
    /// Pixel box (x0, x1, y0, y1, inclusive) outside which only ground without shadow is seen.
    bbox: [i32; 4],
}

impl PoseGeom {
    const EMPTY: Self = Self {
        top: [0.0; 9],
        ground: [0.0; 15],
        top_visible: false,
        underground: false,
        cam_cell: [0.0; 2],
        hull: [[0.0; 3]; MAX_HULL],
        n_hull: 0,
        whole: false,
        bbox: [0, -1, 0, -1],
    };

    #[inline(always)]
    fn in_bbox(&self, x: i32, y: i32) -> bool {
        x >= self.bbox[0] && x <= self.bbox[1] && y >= self.bbox[2] && y <= self.bbox[3]
    }
}

/// Sensor constants of a frame.
#[derive(Clone, Copy)]
struct SensorFrame {
    /// DN per unit albedo.
    scale: f32,
    vignetting: f32,
    noise: bool,
    read_var: f32,
    /// Shot-noise variance per DN of signal.
    shot_per_dn: f32,
    key: u64,
}

struct FrameSetup {
    n: usize,
    inv_n: f32,
    geoms: [PoseGeom; MAX_MOTION_SAMPLES as usize],
    /// Union of the instants' pixel boxes.
    bbox: [i32; 4],
    sensor: SensorFrame,
}

/// The renderer: camera, scene and sensor, built once; frames are rendered with
/// [`Renderer::render_into`].
pub struct Renderer {
    params: CameraParams,
    target: TargetParams,
    cam: Camera,
    bitmap: TagBitmap,
    /// Albedo of each bitmap cell.
    cells: Vec<f32>,
    total: i32,
    cell_m: f64,
    /// The plate square in cell coordinates, `[plate_lo, plate_hi]^2`.
    plate_lo: f32,
    plate_hi: f32,
    texture: GroundTexture,
    gauss: GaussianTable,
    noise_key: u64,
    rays: Option<RayMap>,
    margin: f32,
    white: f32,
    side: f32,
    sky: f32,
    shadow_strength: f32,
    shadow_radius_cells: f32,
    /// Use the AVX2 row loop when the CPU has it.
    simd: bool,
}

#[inline(always)]
fn hom3(h: &[f32], a: f32, b: f32) -> (f32, f32, f32) {
    (
        h[0] * a + h[1] * b + h[2],
        h[3] * a + h[4] * b + h[5],
        h[6] * a + h[7] * b + h[8],
    )
}

#[inline(always)]
fn row(h: &[f32], i: usize, a: f32, b: f32) -> f32 {
    h[3 * i] * a + h[3 * i + 1] * b + h[3 * i + 2]
}

/// 2x2 product `j1 * j2`, row-major.
#[inline(always)]
fn mul2(j1: [f32; 4], j2: [f32; 4]) -> [f32; 4] {
    [
        j1[0] * j2[0] + j1[1] * j2[2],
        j1[0] * j2[1] + j1[1] * j2[3],
        j1[2] * j2[0] + j1[3] * j2[2],
        j1[2] * j2[1] + j1[3] * j2[3],
    ]
}

/// `0.0, 1.0, ..., CHUNK - 1` (pixel offsets within a chunk, without integer-to-float
/// conversions in the vector loops).
const IOTA: [f32; CHUNK] = {
    let mut a = [0.0f32; CHUNK];
    let mut i = 0;
    while i < CHUNK {
        a[i] = i as f32;
        i += 1;
    }
    a
};

/// Does the segment `p0 -> p1` meet the square `[lo, hi]^2`? Separating axes: the square's
/// two axes (bounding boxes) and the segment's normal (all four corners on one side).
#[inline]
fn segment_hits_square(p0: [f32; 2], p1: [f32; 2], lo: f32, hi: f32) -> bool {
    if p0[0].max(p1[0]) < lo
        || p0[0].min(p1[0]) > hi
        || p0[1].max(p1[1]) < lo
        || p0[1].min(p1[1]) > hi
    {
        return false;
    }
    let (dx, dy) = (p1[0] - p0[0], p1[1] - p0[1]);
    let side = |x: f32, y: f32| dx * (y - p0[1]) - dy * (x - p0[0]);
    let c = [side(lo, lo), side(hi, lo), side(hi, hi), side(lo, hi)];
    !(c.iter().all(|&v| v > 0.0) || c.iter().all(|&v| v < 0.0))
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in a y-up sense; returns the count.
fn convex_hull(pts: &mut [[f64; 2]], out: &mut [[f64; 2]; 2 * MAX_HULL]) -> usize {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut k = 0;
    for &p in pts.iter() {
        while k >= 2 && cross(out[k - 2], out[k - 1], p) <= 0.0 {
            k -= 1;
        }
        out[k] = p;
        k += 1;
    }
    let lower = k + 1;
    for &p in pts.iter().rev().skip(1) {
        while k >= lower && cross(out[k - 2], out[k - 1], p) <= 0.0 {
            k -= 1;
        }
        out[k] = p;
        k += 1;
    }
    k.saturating_sub(1)
}

impl Renderer {
    /// Builds the camera, the tag bitmap and the seeded ground texture and noise.
    pub fn new(
        params: &CameraParams,
        target: &TargetParams,
        seed: u64,
    ) -> Result<Self, RenderError> {
        params.validate().map_err(RenderError::Params)?;
        target.validate().map_err(RenderError::Params)?;
        let cam = params.camera().map_err(RenderError::Params)?;
        let bitmap = TagBitmap::for_target(target)?;
        let sc = &params.scene;
        let cells = bitmap
            .white
            .iter()
            .map(|&w| {
                if w {
                    sc.white_albedo as f32
                } else {
                    sc.black_albedo as f32
                }
            })
            .collect();
        let cell_m = target.tag_size_m / bitmap.width_at_border as f64;
        let total = bitmap.total_width as i32;
        let half_plate = 0.5 * target.plate_size_m / cell_m;
        let c0 = total as f64 / 2.0;
        let texture = GroundTexture::new(
            seed,
            sc.ground_texel_m,
            sc.ground_feature_m,
            sc.ground_albedo_min,
            sc.ground_albedo_max,
        );
        let (rays, margin) = if cam.distortion.is_zero() {
            (None, MARGIN_PX)
        } else {
            let m = Self::ray_map(&cam);
            let worst = m
                .jac
                .iter()
                .map(|j| (j[0].abs() + j[1].abs()).max(j[2].abs() + j[3].abs()))
                .fold(0.0f32, f32::max);
            (Some(m), MARGIN_PX * worst)
        };
        Ok(Self {
            params: params.clone(),
            target: target.clone(),
            cam,
            bitmap,
            cells,
            total,
            cell_m,
            plate_lo: (c0 - half_plate) as f32,
            plate_hi: (c0 + half_plate) as f32,
            texture,
            gauss: GaussianTable::new(),
            noise_key: noise::noise_key(seed),
            rays,
            margin,
            white: sc.white_albedo as f32,
            side: sc.side_albedo as f32,
            sky: sc.sky_albedo as f32,
            shadow_strength: sc.shadow_strength as f32,
            shadow_radius_cells: (sc.shadow_radius_m / cell_m) as f32,
            simd: true,
        })
    }

    fn ray_map(cam: &Camera) -> RayMap {
        let (w, h) = (cam.k.width as usize, cam.k.height as usize);
        let ray = |u: f64, v: f64| {
            cam.distortion
                .remove((u - cam.k.cx) / cam.k.fx, (v - cam.k.cy) / cam.k.fy)
        };
        let mut xy = Vec::with_capacity(w * h);
        let mut jac = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as f64, y as f64);
                let c = ray(u, v);
                let (xp, xm) = (ray(u + 0.5, v), ray(u - 0.5, v));
                let (yp, ym) = (ray(u, v + 0.5), ray(u, v - 0.5));
                xy.push([c.0 as f32, c.1 as f32]);
                jac.push([
                    (xp.0 - xm.0) as f32,
                    (yp.0 - ym.0) as f32,
                    (xp.1 - xm.1) as f32,
                    (yp.1 - ym.1) as f32,
                ]);
            }
        }
        RayMap { xy, jac }
    }

    /// Forces the portable row loop (no AVX2), for checking that both give the same image.
    #[doc(hidden)]
    pub fn portable(mut self) -> Self {
        self.simd = false;
        self
    }

    pub fn camera(&self) -> &Camera {
        &self.cam
    }

    pub fn params(&self) -> &CameraParams {
        &self.params
    }

    pub fn target(&self) -> &TargetParams {
        &self.target
    }

    pub fn bitmap(&self) -> &TagBitmap {
        &self.bitmap
    }

    pub fn width(&self) -> u32 {
        self.cam.k.width
    }

    pub fn height(&self) -> u32 {
        self.cam.k.height
    }

    /// A new image of the camera's size (allocates; reuse it with [`Renderer::render_into`]).
    pub fn new_image(&self) -> GrayImage {
        GrayImage::new(self.width(), self.height())
    }

    /// Renders frame `frame` (which selects the noise field) into `out`, which must have the
    /// camera's size, and returns the frame's ground truth.
    pub fn render_into(
        &self,
        quad: &QuadPose,
        target: &TargetPose,
        frame: u64,
        out: &mut GrayImage,
    ) -> Result<FrameTruth, RenderError> {
        if out.width() != self.width() || out.height() != self.height() {
            return Err(RenderError::ImageSize {
                want_w: self.width(),
                want_h: self.height(),
                got_w: out.width(),
                got_h: out.height(),
            });
        }
        self.render_into_slice(quad, target, frame, out.as_mut())
    }

    /// [`Renderer::render_into`] on a row-major `width * height` byte buffer.
    pub fn render_into_slice(
        &self,
        quad: &QuadPose,
        target: &TargetPose,
        frame: u64,
        out: &mut [u8],
    ) -> Result<FrameTruth, RenderError> {
        let full = Window {
            x: 0,
            y: 0,
            width: self.width(),
            height: self.height(),
        };
        self.render_window_into(quad, target, frame, full, out)
    }

    /// Renders only the pixels of `window` into `out` (row-major, `window.width` bytes per
    /// row) and returns the frame's ground truth. Every pixel is bit-identical to the same
    /// pixel of [`Renderer::render_into`]: a pixel's value depends on the frame, its own
    /// full-frame coordinates (rays, vignetting, the noise hash) and the frame-global setup
    /// (exposure instants, outline, shadow box), never on which neighbours are rendered with
    /// it; where the full render's row loop makes a decision per 64-pixel chunk (the contact
    /// shadow), the window applies the decision of the full frame's chunk that holds the
    /// pixel.
    pub fn render_window_into(
        &self,
        quad: &QuadPose,
        target: &TargetPose,
        frame: u64,
        window: Window,
        out: &mut [u8],
    ) -> Result<FrameTruth, RenderError> {
        let inside = window.width > 0
            && window.height > 0
            && window
                .x
                .checked_add(window.width)
                .is_some_and(|x1| x1 <= self.width())
            && window
                .y
                .checked_add(window.height)
                .is_some_and(|y1| y1 <= self.height());
        if !inside {
            return Err(RenderError::Window {
                window,
                width: self.width(),
                height: self.height(),
            });
        }
        let need = window.width as usize * window.height as usize;
        if out.len() != need {
            return Err(RenderError::ImageSize {
                want_w: window.width,
                want_h: window.height,
                got_w: out.len() as u32,
                got_h: 1,
            });
        }
        if !quad.is_finite() || !target.is_finite() {
            return Err(RenderError::NonFinitePose);
        }
        let setup = self.setup(quad, target, frame);
        let (x0, x1) = (window.x as usize, (window.x + window.width) as usize);
        let y0 = window.y as usize;
        out.par_chunks_mut(window.width as usize * ROWS_PER_TASK)
            .enumerate()
            .for_each(|(i, chunk)| self.render_rows(&setup, y0 + i * ROWS_PER_TASK, x0, x1, chunk));
        Ok(self.truth(quad, target))
    }

    /// Renders into a new image (allocates).
    pub fn render(
        &self,
        quad: &QuadPose,
        target: &TargetPose,
        frame: u64,
    ) -> Result<(GrayImage, FrameTruth), RenderError> {
        let mut img = self.new_image();
        let t = self.render_into(quad, target, frame, &mut img)?;
        Ok((img, t))
    }

    /// A point of the plate top at cell coordinates `(s, t)`, NED.
    fn plate_point(&self, target: &TargetPose, s: f64, t: f64, down_m: f64) -> Vector3<f64> {
        let c0 = self.total as f64 / 2.0;
        let (sn, cs) = target.heading_rad.sin_cos();
        let (right, fwd) = ([-sn, cs], [cs, sn]);
        let (ds, dt) = ((s - c0) * self.cell_m, (t - c0) * self.cell_m);
        Vector3::new(
            target.north_m + ds * right[0] - dt * fwd[0],
            target.east_m + ds * right[1] - dt * fwd[1],
            down_m,
        )
    }

    /// Pixel of a NED point seen from `quad` (with distortion).
    fn project_ned(&self, quad: &QuadPose, p: &Vector3<f64>) -> Option<[f64; 2]> {
        let [phi, theta, psi] = quad.euler_rad;
        let p_b = frames::body_from_vehicle(phi, theta, psi) * (p - quad.position_ned_m);
        self.cam.project_body(&p_b)
    }

    /// The tag's corners in AprilTag order, as NED points.
    pub fn tag_corners_ned(&self, target: &TargetPose) -> [Vector3<f64>; 4] {
        let b = self.bitmap.border_start() as f64;
        let e = b + self.bitmap.width_at_border as f64;
        let z = -self.target.plate_height_m;
        // Bottom-left, bottom-right, top-right, top-left (row 0 = top = robot forward).
        [(b, e), (e, e), (e, b), (b, b)].map(|(s, t)| self.plate_point(target, s, t, z))
    }

    /// The analytic ground truth at the frame time (no rendering).
    pub fn truth(&self, quad: &QuadPose, target: &TargetPose) -> FrameTruth {
        let c0 = self.total as f64 / 2.0;
        let z = -self.target.plate_height_m;
        let corners_ned = self.tag_corners_ned(target);
        let proj = corners_ned.map(|p| self.project_ned(quad, &p));
        let center = self.project_ned(quad, &self.plate_point(target, c0, c0, z));
        let [phi, theta, psi] = quad.euler_rad;
        let optical_centre = quad.position_ned_m
            + frames::body_from_vehicle(phi, theta, psi).transpose() * self.cam.offset_b;
        let above = -optical_centre.z > self.target.plate_height_m;
        let nan = [f64::NAN; 2];
        let corners = proj.map(|p| p.unwrap_or(nan));
        let center = center.unwrap_or(nan);
        let mut area2 = 0.0;
        for i in 0..4 {
            let (a, b) = (corners[i], corners[(i + 1) % 4]);
            area2 += a[0] * b[1] - a[1] * b[0];
        }
        let size_px = (0.5 * area2.abs()).sqrt();
        let mid = [
            0.5 * (corners[2][0] + corners[3][0]),
            0.5 * (corners[2][1] + corners[3][1]),
        ];
        let heading_rad = frames::wrap_angle((mid[0] - center[0]).atan2(-(mid[1] - center[1])));
        let visible = above && proj.iter().all(|p| p.is_some_and(|p| self.cam.in_image(p)));
        FrameTruth {
            corners,
            center,
            size_px,
            heading_rad,
            visible,
        }
    }

    /// Number of exposure instants the renderer integrates for this motion.
    pub fn exposure_samples(&self, quad: &QuadPose, target: &TargetPose) -> u32 {
        let mb = &self.params.sensor.motion_blur;
        let t_exp = self.params.sensor.exposure_time_s;
        if !mb.enabled || t_exp <= 0.0 {
            return 1;
        }
        let (q0, q1) = (quad.advanced(-0.5 * t_exp), quad.advanced(0.5 * t_exp));
        let (g0, g1) = (target.advanced(-0.5 * t_exp), target.advanced(0.5 * t_exp));
        let mut motion: f64 = 0.0;
        for (a, b) in self
            .tag_corners_ned(&g0)
            .iter()
            .zip(self.tag_corners_ned(&g1).iter())
        {
            if let (Some(p), Some(q)) = (self.project_ned(&q0, a), self.project_ned(&q1, b)) {
                motion = motion.max((p[0] - q[0]).hypot(p[1] - q[1]));
            }
        }
        // The ground under five image points, seen at the start and at the end.
        let k = &self.cam.k;
        let (w, h) = (k.width as f64 - 1.0, k.height as f64 - 1.0);
        let [phi, theta, psi] = q0.euler_rad;
        let r_cv = self.cam.camera_from_body * frames::body_from_vehicle(phi, theta, psi);
        let c = q0.position_ned_m
            + frames::body_from_vehicle(phi, theta, psi).transpose() * self.cam.offset_b;
        for (u, v) in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h), (k.cx, k.cy)] {
            let d = r_cv.transpose() * self.cam.ray_camera(u, v);
            if d.z > 1e-9 && c.z < 0.0 {
                let p = c + d * (-c.z / d.z);
                if let Some(q) = self.project_ned(&q1, &p) {
                    motion = motion.max((q[0] - u).hypot(q[1] - v));
                }
            }
        }
        let n = (motion / mb.px_per_sample).ceil();
        if n.is_finite() {
            (n as u32).clamp(1, mb.max_samples)
        } else {
            mb.max_samples
        }
    }

    fn setup(&self, quad: &QuadPose, target: &TargetPose, frame: u64) -> FrameSetup {
        let n = self.exposure_samples(quad, target) as usize;
        let t_exp = self.params.sensor.exposure_time_s;
        let mut geoms = [PoseGeom::EMPTY; MAX_MOTION_SAMPLES as usize];
        let mut bbox = [i32::MAX, i32::MIN, i32::MAX, i32::MIN];
        for (k, g) in geoms.iter_mut().enumerate().take(n) {
            let dt = if n == 1 {
                0.0
            } else {
                t_exp * ((k as f64 + 0.5) / n as f64 - 0.5)
            };
            *g = self.geometry(&quad.advanced(dt), &target.advanced(dt));
            if g.bbox[0] <= g.bbox[1] && g.bbox[2] <= g.bbox[3] {
                bbox[0] = bbox[0].min(g.bbox[0]);
                bbox[1] = bbox[1].max(g.bbox[1]);
                bbox[2] = bbox[2].min(g.bbox[2]);
                bbox[3] = bbox[3].max(g.bbox[3]);
            }
        }
        if bbox[0] > bbox[1] {
            bbox = [0, -1, 0, -1];
        }
        let s = &self.params.sensor;
        let scale = if s.exposure.enabled {
            255.0 * s.exposure.gain * s.exposure_time_s / s.exposure.full_scale_exposure_s
        } else {
            255.0
        };
        let read_var = if s.read_noise.enabled {
            s.read_noise.sigma_dn.powi(2)
        } else {
            0.0
        };
        let shot_per_dn = if s.shot_noise.enabled {
            let gain = if s.exposure.enabled {
                s.exposure.gain
            } else {
                1.0
            };
            gain * 255.0 / s.shot_noise.full_well_e
        } else {
            0.0
        };
        FrameSetup {
            n,
            inv_n: 1.0 / n as f32,
            geoms,
            bbox,
            sensor: SensorFrame {
                scale: scale as f32,
                vignetting: if s.vignetting.enabled {
                    s.vignetting.strength as f32
                } else {
                    0.0
                },
                noise: read_var > 0.0 || shot_per_dn > 0.0,
                read_var: read_var as f32,
                shot_per_dn: shot_per_dn as f32,
                key: noise::frame_key(self.noise_key, frame),
            },
        }
    }

    /// The homographies, outline and pixel box of one instant.
    fn geometry(&self, quad: &QuadPose, target: &TargetPose) -> PoseGeom {
        let mut g = PoseGeom::EMPTY;
        let [phi, theta, psi] = quad.euler_rad;
        let r_bv = frames::body_from_vehicle(phi, theta, psi);
        let r_cv = self.cam.camera_from_body * r_bv;
        let c = quad.position_ned_m + r_bv.transpose() * self.cam.offset_b;
        let (w, h) = (self.width() as i32, self.height() as i32);
        if c.z >= -1e-6 {
            g.underground = true;
            return g;
        }
        let k = &self.cam.k;
        let kinv = Matrix3::new(
            1.0 / k.fx,
            0.0,
            -k.cx / k.fx,
            0.0,
            1.0 / k.fy,
            -k.cy / k.fy,
            0.0,
            0.0,
            1.0,
        );
        // NED direction of the ray through ray coordinates (a, b): m (a, b, 1).
        let m = if self.rays.is_some() {
            r_cv.transpose()
        } else {
            r_cv.transpose() * kinv
        };
        let (m0, m1, m2) = (m.row(0), m.row(1), m.row(2));
        let c0 = self.total as f64 / 2.0;
        let (sn, cs) = target.heading_rad.sin_cos();
        let (right, fwd) = ([-sn, cs], [cs, sn]);
        // Rows of (n', e', den) for the plane `p_d = z0`, where n', e' are the intersection's
        // north/east offsets from `origin` times den; den > 0 exactly where the ray meets the
        // plane in front of the camera.
        let plane = |z0: f64, origin: [f64; 2]| {
            let kz = z0 - c.z;
            let sg = kz.signum();
            let rn = ((c.x - origin[0]) * m2 + kz * m0) * sg;
            let re = ((c.y - origin[1]) * m2 + kz * m1) * sg;
            (rn, re, m2 * sg)
        };
        let to_cells = |rn: &nalgebra::RowVector3<f64>,
                        re: &nalgebra::RowVector3<f64>,
                        rd: &nalgebra::RowVector3<f64>| {
            let s = c0 * rd + (right[0] * rn + right[1] * re) / self.cell_m;
            let t = c0 * rd - (fwd[0] * rn + fwd[1] * re) / self.cell_m;
            (s, t)
        };
        let put = |dst: &mut [f32], r: &nalgebra::RowVector3<f64>| {
            for i in 0..3 {
                dst[i] = r[i] as f32;
            }
        };
        let tgt = [target.north_m, target.east_m];
        let z_top = -self.target.plate_height_m;
        g.top_visible = c.z < z_top - 1e-9;
        if g.top_visible {
            let (rn, re, rd) = plane(z_top, tgt);
            let (s, t) = to_cells(&rn, &re, &rd);
            put(&mut g.top[0..3], &s);
            put(&mut g.top[3..6], &t);
            put(&mut g.top[6..9], &rd);
        }
        {
            let tile = self.texture.tile_m();
            let origin = [(c.x / tile).floor() * tile, (c.y / tile).floor() * tile];
            let (rn, re, rd) = plane(0.0, origin);
            let texel = self.texture.texel_m;
            put(&mut g.ground[0..3], &(rn / texel));
            put(&mut g.ground[3..6], &(re / texel));
            let (rn, re, rd2) = plane(0.0, tgt);
            let (s, t) = to_cells(&rn, &re, &rd2);
            put(&mut g.ground[6..9], &s);
            put(&mut g.ground[9..12], &t);
            put(&mut g.ground[12..15], &rd);
        }
        let (dn, de) = (c.x - tgt[0], c.y - tgt[1]);
        g.cam_cell = [
            (c0 + (right[0] * dn + right[1] * de) / self.cell_m) as f32,
            (c0 - (fwd[0] * dn + fwd[1] * de) / self.cell_m) as f32,
        ];

        // Outline of the box and pixel box of box + shadow.
        let (lo, hi) = (self.plate_lo as f64, self.plate_hi as f64);
        let sq = [(lo, lo), (hi, lo), (hi, hi), (lo, hi)];
        let r_sh = self.shadow_radius_cells as f64;
        let to_cam = |p: Vector3<f64>| r_cv * (p - c);
        let ray_coords = |p: &Vector3<f64>| -> [f64; 2] {
            if self.rays.is_some() {
                [p.x / p.z, p.y / p.z]
            } else {
                [k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy]
            }
        };
        let mut box_pts = [[0.0f64; 2]; 8];
        let mut bbox_pts = [[0.0f64; 2]; 8];
        let mut behind = false;
        let mut shadow_behind = false;
        for (i, &(s, t)) in sq.iter().enumerate() {
            let top = to_cam(self.plate_point(target, s, t, z_top));
            let bottom = to_cam(self.plate_point(target, s, t, 0.0));
            let (es, et) = (
                if s < c0 { s - r_sh } else { s + r_sh },
                if t < c0 { t - r_sh } else { t + r_sh },
            );
            let shadow = to_cam(self.plate_point(target, es, et, 0.0));
            behind |= top.z <= 1e-6 || bottom.z <= 1e-6;
            shadow_behind |= shadow.z <= 1e-6 || top.z <= 1e-6;
            if !behind {
                box_pts[i] = ray_coords(&top);
                box_pts[i + 4] = ray_coords(&bottom);
            }
            if !shadow_behind {
                bbox_pts[i] = ray_coords(&top);
                bbox_pts[i + 4] = ray_coords(&shadow);
            }
        }
        if behind {
            g.whole = true;
        } else {
            let mut hull = [[0.0f64; 2]; 2 * MAX_HULL];
            let n = convex_hull(&mut box_pts, &mut hull).min(MAX_HULL);
            let centroid = hull[..n].iter().fold([0.0, 0.0], |a, p| {
                [a[0] + p[0] / n as f64, a[1] + p[1] / n as f64]
            });
            let mut m_h = 0;
            for i in 0..n {
                let (p, q) = (hull[i], hull[(i + 1) % n]);
                let nrm = [q[1] - p[1], p[0] - q[0]];
                let len = nrm[0].hypot(nrm[1]);
                if len < 1e-12 {
                    continue;
                }
                let mut l = [nrm[0] / len, nrm[1] / len, 0.0];
                l[2] = -(l[0] * p[0] + l[1] * p[1]);
                if l[0] * centroid[0] + l[1] * centroid[1] + l[2] > 0.0 {
                    l = [-l[0], -l[1], -l[2]];
                }
                g.hull[m_h] = [l[0] as f32, l[1] as f32, l[2] as f32];
                m_h += 1;
            }
            g.n_hull = m_h;
            if m_h < 3 {
                g.whole = true;
            }
        }
        g.bbox = if behind || shadow_behind {
            [0, w - 1, 0, h - 1]
        } else {
            let mut hull = [[0.0f64; 2]; 2 * MAX_HULL];
            let n = convex_hull(&mut bbox_pts, &mut hull);
            let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            let mut extend = |p: [f64; 2]| {
                x0 = x0.min(p[0]);
                x1 = x1.max(p[0]);
                y0 = y0.min(p[1]);
                y1 = y1.max(p[1]);
            };
            if self.rays.is_some() {
                // Distortion bends the outline: sample its edges.
                const STEPS: usize = 16;
                for i in 0..n {
                    let (p, q) = (hull[i], hull[(i + 1) % n]);
                    for j in 0..STEPS {
                        let f = j as f64 / STEPS as f64;
                        let (xd, yd) = self
                            .cam
                            .distortion
                            .apply(p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1]));
                        extend([k.fx * xd + k.cx, k.fy * yd + k.cy]);
                    }
                }
            } else {
                for p in &hull[..n] {
                    extend(*p);
                }
            }
            let clamp = |v: f64, hi: i32| v.clamp(-1.0, hi as f64 + 1.0) as i32;
            let b = [
                clamp((x0 - 2.0).floor(), w).max(0),
                clamp((x1 + 2.0).ceil(), w).min(w - 1),
                clamp((y0 - 2.0).floor(), h).max(0),
                clamp((y1 + 2.0).ceil(), h).min(h - 1),
            ];
            if !(x0.is_finite() && x1.is_finite() && y0.is_finite() && y1.is_finite()) {
                [0, w - 1, 0, h - 1]
            } else {
                b
            }
        };
        g
    }

    // ----- per-pixel shading -----

    #[inline(always)]
    fn cell_albedo(&self, i: i32, j: i32) -> f32 {
        if i >= 0 && j >= 0 && i < self.total && j < self.total {
            self.cells[(j * self.total + i) as usize]
        } else {
            self.white
        }
    }

    /// Ground without the robot's shadow (pixels far from the robot).
    #[inline(always)]
    fn ground_plain(&self, g: &PoseGeom, a: f32, b: f32) -> f32 {
        let gr = &g.ground;
        let den = row(gr, 4, a, b);
        if den <= 0.0 {
            return self.sky;
        }
        let inv = 1.0 / den;
        self.texture
            .sample(row(gr, 0, a, b) * inv, row(gr, 1, a, b) * inv)
    }

    /// Ground with the contact shadow (pixels near the robot, off the box).
    #[inline]
    fn ground_shadowed(&self, g: &PoseGeom, a: f32, b: f32) -> f32 {
        let gr = &g.ground;
        let den = row(gr, 4, a, b);
        if den <= 0.0 {
            return self.sky;
        }
        let inv = 1.0 / den;
        let tex = self
            .texture
            .sample(row(gr, 0, a, b) * inv, row(gr, 1, a, b) * inv);
        let (s, t) = (row(gr, 2, a, b) * inv, row(gr, 3, a, b) * inv);
        tex * (1.0 - self.shadow(s, t))
    }

    /// Contact-shadow darkening at ground cell coordinates `(s, t)`: `strength (1 - d/R)^2`
    /// at distance `d` from the footprint, zero beyond `R` (smooth at `R`).
    #[inline(always)]
    fn shadow(&self, s: f32, t: f32) -> f32 {
        let (lo, hi) = (self.plate_lo, self.plate_hi);
        let dx = (lo - s).max(s - hi).max(0.0);
        let dy = (lo - t).max(t - hi).max(0.0);
        let d = (dx * dx + dy * dy).sqrt();
        let r = self.shadow_radius_cells;
        if d >= r {
            0.0
        } else {
            let f = 1.0 - d / r;
            self.shadow_strength * f * f
        }
    }

    /// The scene's reflectance along one ray (a point sample).
    fn eval_point(&self, g: &PoseGeom, a: f32, b: f32) -> f32 {
        let (lo, hi) = (self.plate_lo, self.plate_hi);
        let mut start = g.cam_cell;
        if g.top_visible {
            let (ns, nt, d) = hom3(&g.top, a, b);
            if d <= 0.0 {
                return self.sky;
            }
            let (s, t) = (ns / d, nt / d);
            if s >= lo && s <= hi && t >= lo && t <= hi {
                return self.cell_albedo(floor_i32(s), floor_i32(t));
            }
            start = [s, t];
        }
        let gr = &g.ground;
        let den = row(gr, 4, a, b);
        if den <= 0.0 {
            return self.sky;
        }
        let inv = 1.0 / den;
        let (s, t) = (row(gr, 2, a, b) * inv, row(gr, 3, a, b) * inv);
        if segment_hits_square(start, [s, t], lo, hi) {
            return self.side;
        }
        let tex = self
            .texture
            .sample(row(gr, 0, a, b) * inv, row(gr, 1, a, b) * inv);
        tex * (1.0 - self.shadow(s, t))
    }

    /// Mean of `n x n` point samples over the pixel footprint `(a, b) + jr [-1/2, 1/2]^2`.
    ///
    /// Across one pixel both planes' homographies are affine to ~1e-6 px, so the samples'
    /// plate and ground coordinates come from the pixel centre's values and Jacobians, and the
    /// ground's texture (smooth at the pixel scale, and point-sampled elsewhere too) is read
    /// once at the centre; the shadow and the plate/side/ground classification are per
    /// sample. Near the horizon, or from below the plate, every sample is traced in full.
    fn supersample(&self, g: &PoseGeom, a: f32, b: f32, jr: [f32; 4], n: u32) -> f32 {
        if !g.top_visible {
            return self.supersample_exact(g, a, b, jr, n);
        }
        let h = &g.top;
        let gr = &g.ground;
        let (ns, nt, d) = hom3(h, a, b);
        let dg = row(gr, 4, a, b);
        let spread =
            |p: f32, q: f32| 0.5 * ((p * jr[0] + q * jr[2]).abs() + (p * jr[1] + q * jr[3]).abs());
        if d <= 100.0 * spread(h[6], h[7]) || dg <= 100.0 * spread(gr[12], gr[13]) {
            return self.supersample_exact(g, a, b, jr, n);
        }
        let (id, idg) = (1.0 / d, 1.0 / dg);
        let (s0, t0) = (ns * id, nt * id);
        let jt = mul2(
            [
                (h[0] - s0 * h[6]) * id,
                (h[1] - s0 * h[7]) * id,
                (h[3] - t0 * h[6]) * id,
                (h[4] - t0 * h[7]) * id,
            ],
            jr,
        );
        let (sg0, tg0) = (row(gr, 2, a, b) * idg, row(gr, 3, a, b) * idg);
        let jg = mul2(
            [
                (gr[6] - sg0 * gr[12]) * idg,
                (gr[7] - sg0 * gr[13]) * idg,
                (gr[9] - tg0 * gr[12]) * idg,
                (gr[10] - tg0 * gr[13]) * idg,
            ],
            jr,
        );
        let tex = self
            .texture
            .sample(row(gr, 0, a, b) * idg, row(gr, 1, a, b) * idg);
        let (lo, hi) = (self.plate_lo, self.plate_hi);
        let mut acc = 0.0;
        let step = 1.0 / n as f32;
        for iy in 0..n {
            let oy = (iy as f32 + 0.5) * step - 0.5;
            for ix in 0..n {
                let ox = (ix as f32 + 0.5) * step - 0.5;
                let s = s0 + jt[0] * ox + jt[1] * oy;
                let t = t0 + jt[2] * ox + jt[3] * oy;
                acc += if s >= lo && s <= hi && t >= lo && t <= hi {
                    self.cell_albedo(floor_i32(s), floor_i32(t))
                } else {
                    let sg = sg0 + jg[0] * ox + jg[1] * oy;
                    let tg = tg0 + jg[2] * ox + jg[3] * oy;
                    if segment_hits_square([s, t], [sg, tg], lo, hi) {
                        self.side
                    } else {
                        tex * (1.0 - self.shadow(sg, tg))
                    }
                };
            }
        }
        acc * step * step
    }

    /// [`Renderer::supersample`] tracing every sample exactly.
    fn supersample_exact(&self, g: &PoseGeom, a: f32, b: f32, jr: [f32; 4], n: u32) -> f32 {
        let mut acc = 0.0;
        let step = 1.0 / n as f32;
        for iy in 0..n {
            let oy = (iy as f32 + 0.5) * step - 0.5;
            for ix in 0..n {
                let ox = (ix as f32 + 0.5) * step - 0.5;
                acc += self.eval_point(g, a + jr[0] * ox + jr[1] * oy, b + jr[2] * ox + jr[3] * oy);
            }
        }
        acc * step * step
    }

    /// Tag cells under a pixel whose footprint lies on the plate: `(s, t)` the centre in cell
    /// coordinates, `j` the footprint's Jacobian (cells per pixel), `hs, ht` its half extents.
    #[inline]
    fn tag_pixel(&self, s: f32, t: f32, j: [f32; 4], hs: f32, ht: f32) -> f32 {
        let vi = floor_i32(s + 0.5);
        let vj = floor_i32(t + 0.5);
        let ds = s - vi as f32;
        let dt = t - vj as f32;
        let cross_s = ds.abs() < hs;
        let cross_t = dt.abs() < ht;
        if !cross_s && !cross_t {
            return self.cell_albedo(floor_i32(s), floor_i32(t));
        }
        let mode = self.params.render.antialias;
        if mode == Antialias::None {
            return self.cell_albedo(floor_i32(s), floor_i32(t));
        }
        if mode == Antialias::Supersample || hs > 0.5 || ht > 0.5 {
            let n = if hs > 0.5 || ht > 0.5 {
                self.params.render.supersample.max(FINE_SUPERSAMPLE)
            } else {
                self.params.render.supersample
            };
            let mut acc = 0.0;
            let step = 1.0 / n as f32;
            for iy in 0..n {
                let oy = (iy as f32 + 0.5) * step - 0.5;
                for ix in 0..n {
                    let ox = (ix as f32 + 0.5) * step - 0.5;
                    let (ss, tt) = (s + j[0] * ox + j[1] * oy, t + j[2] * ox + j[3] * oy);
                    acc += self.cell_albedo(floor_i32(ss), floor_i32(tt));
                }
            }
            return acc * step * step;
        }
        // Exact areas around the vertex (vi, vj): m = below the line, p = above.
        let c_mm = self.cell_albedo(vi - 1, vj - 1);
        let c_pm = self.cell_albedo(vi, vj - 1);
        let c_mp = self.cell_albedo(vi - 1, vj);
        let c_pp = self.cell_albedo(vi, vj);
        let ls = [j[0], j[1], ds];
        let lt = [j[2], j[3], dt];
        let fs = if cross_s {
            coverage::half_plane(ls[0], ls[1], ls[2])
        } else if ds < 0.0 {
            1.0
        } else {
            0.0
        };
        let ft = if cross_t {
            coverage::half_plane(lt[0], lt[1], lt[2])
        } else if dt < 0.0 {
            1.0
        } else {
            0.0
        };
        if c_mm == c_mp && c_pm == c_pp {
            return fs * c_mm + (1.0 - fs) * c_pp;
        }
        if c_mm == c_pm && c_mp == c_pp {
            return ft * c_mm + (1.0 - ft) * c_pp;
        }
        let q = if cross_s && cross_t {
            coverage::quadrant(ls, lt)
        } else {
            fs * ft
        };
        q * c_mm + (fs - q) * c_mp + (ft - q) * c_pm + (1.0 - fs - ft + q) * c_pp
    }

    /// Reflectance of a pixel near the robot at one instant.
    #[inline]
    fn shade(&self, g: &PoseGeom, a: f32, b: f32, jr: [f32; 4]) -> f32 {
        if g.underground {
            return 0.0;
        }
        let (lo, hi) = (self.plate_lo, self.plate_hi);
        // Whether the pixel's footprint on the plate's plane misses the plate entirely.
        let mut off_top = false;
        if g.top_visible {
            let (ns, nt, d) = hom3(&g.top, a, b);
            if d > 0.0 {
                let inv = 1.0 / d;
                let (s, t) = (ns * inv, nt * inv);
                let h = &g.top;
                let jh = [
                    (h[0] - s * h[6]) * inv,
                    (h[1] - s * h[7]) * inv,
                    (h[3] - t * h[6]) * inv,
                    (h[4] - t * h[7]) * inv,
                ];
                let j = mul2(jh, jr);
                let hs = 0.5 * (j[0].abs() + j[1].abs());
                let ht = 0.5 * (j[2].abs() + j[3].abs());
                if s - hs > lo && s + hs < hi && t - ht > lo && t + ht < hi {
                    return self.tag_pixel(s, t, j, hs, ht);
                }
                off_top = s + hs < lo || s - hs > hi || t + ht < lo || t - ht > hi;
            }
        }
        if !g.whole {
            let mut dist = f32::MIN;
            for l in &g.hull[..g.n_hull] {
                dist = dist.max(l[0] * a + l[1] * b + l[2]);
            }
            if dist > self.margin {
                return self.ground_shadowed(g, a, b);
            }
        }
        if off_top {
            // Every ray of the pixel passes beside the plate and lands inside the footprint:
            // it crossed a side face (all sides share one albedo).
            let gr = &g.ground;
            let den = row(gr, 4, a, b);
            if den > 0.0 {
                let inv = 1.0 / den;
                let (s, t) = (row(gr, 2, a, b) * inv, row(gr, 3, a, b) * inv);
                let j = mul2(
                    [
                        (gr[6] - s * gr[12]) * inv,
                        (gr[7] - s * gr[13]) * inv,
                        (gr[9] - t * gr[12]) * inv,
                        (gr[10] - t * gr[13]) * inv,
                    ],
                    jr,
                );
                let hs = 0.5 * (j[0].abs() + j[1].abs());
                let ht = 0.5 * (j[2].abs() + j[3].abs());
                if s - hs > lo && s + hs < hi && t - ht > lo && t + ht < hi {
                    return self.side;
                }
            }
        }
        let n = match self.params.render.antialias {
            Antialias::None => 1,
            _ => self.params.render.supersample,
        };
        self.supersample(g, a, b, jr, n)
    }

    // ----- rows -----

    /// Rows from `y0` of the columns `xa..xb` into `rows` (`xb - xa` bytes per row).
    fn render_rows(&self, f: &FrameSetup, y0: usize, xa: usize, xb: usize, rows: &mut [u8]) {
        #[cfg(target_arch = "x86_64")]
        if self.simd && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { self.render_rows_avx2(f, y0, xa, xb, rows) };
            return;
        }
        self.render_rows_portable(f, y0, xa, xb, rows);
    }

    /// The row loop compiled for AVX2 (8 lanes). IEEE arithmetic without contraction is the
    /// same at any vector width, so the image is bit-identical to the portable path.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn render_rows_avx2(&self, f: &FrameSetup, y0: usize, xa: usize, xb: usize, rows: &mut [u8]) {
        self.render_rows_impl(f, y0, xa, xb, rows);
    }

    fn render_rows_portable(
        &self,
        f: &FrameSetup,
        y0: usize,
        xa: usize,
        xb: usize,
        rows: &mut [u8],
    ) {
        self.render_rows_impl(f, y0, xa, xb, rows);
    }

    #[inline(always)]
    fn render_rows_impl(&self, f: &FrameSetup, y0: usize, xa: usize, xb: usize, rows: &mut [u8]) {
        let w = self.width() as usize;
        for (r, out) in rows.chunks_mut(xb - xa).enumerate() {
            let y = y0 + r;
            let yi = y as i32;
            // Pixels x_lo..x_hi of this row may see the robot or its shadow.
            let (x_lo, x_hi) = if yi >= f.bbox[2] && yi <= f.bbox[3] {
                (
                    (f.bbox[0].max(0) as usize).min(w),
                    ((f.bbox[1] + 1).max(0) as usize).min(w),
                )
            } else {
                (0, 0)
            };
            // Of those, pixels s_lo..s_hi are near the box's outline (or on it) and take the
            // per-pixel path; the others are ground, with the shadow.
            let (s_lo, s_hi) = if x_lo >= x_hi {
                (0, 0)
            } else if self.rays.is_some() {
                (x_lo, x_hi)
            } else {
                let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for g in &f.geoms[..f.n] {
                    if g.in_bbox(g.bbox[0], yi) {
                        let (a, b) = self.hull_span(g, y as f32);
                        lo = lo.min(a);
                        hi = hi.max(b);
                    }
                }
                if lo > hi {
                    (0, 0)
                } else {
                    // One pixel of slack around the exact span, for rounding.
                    let lo = (floor_i32(lo.max(-1.0)) - 1).max(x_lo as i32) as usize;
                    let hi = (floor_i32(hi.min(w as f32)) + 2).min(x_hi as i32).max(0) as usize;
                    (lo.min(hi), hi)
                }
            };
            let mut x0 = xa;
            while x0 < xb {
                let n = CHUNK.min(xb - x0);
                let mut albedo = [0.0f32; CHUNK];
                let (lo, hi) = (s_lo.max(x0), s_hi.min(x0 + n));
                if lo > x0 || hi < x0 + n {
                    // Some lanes are not resolved by `robot_chunk`.
                    self.ground_chunk(f, x0, n, y, (x_lo, x_hi), &mut albedo);
                }
                if lo < hi {
                    self.robot_chunk(f, x0, y, lo - x0, hi - x0, &mut albedo);
                }
                self.sensor_chunk(&f.sensor, x0, y, &albedo, &mut out[x0 - xa..x0 - xa + n]);
                x0 += n;
            }
        }
    }

    /// Pixels `lo..hi` of the chunk at `(x0, y)`, which may see the robot: lanes whose
    /// footprint lies inside one cell of the plate top are resolved in vector loops (plain
    /// arrays, no short-circuit logic, so the compiler vectorises them), the others (cell
    /// edges, the outline, the sides) by [`Renderer::shade`].
    #[inline(always)]
    fn robot_chunk(
        &self,
        f: &FrameSetup,
        x0: usize,
        y: usize,
        lo: usize,
        hi: usize,
        albedo: &mut [f32; CHUNK],
    ) {
        let mut a = [0.0f32; CHUNK];
        let mut b = [0.0f32; CHUNK];
        // The ray Jacobian d(a, b)/d(u, v), row-major, per lane.
        let mut r = [[0.0f32; CHUNK]; 4];
        match &self.rays {
            None => {
                let (xf, yf) = (x0 as f32, y as f32);
                for i in 0..CHUNK {
                    a[i] = xf + IOTA[i];
                    b[i] = yf;
                    r[0][i] = 1.0;
                    r[3][i] = 1.0;
                }
            }
            Some(m) => {
                let base = y * self.width() as usize + x0;
                for i in lo..hi {
                    a[i] = m.xy[base + i][0];
                    b[i] = m.xy[base + i][1];
                    for (k, rk) in r.iter_mut().enumerate() {
                        rk[i] = m.jac[base + i][k];
                    }
                }
            }
        }
        let (plo, phi) = (self.plate_lo, self.plate_hi);
        let total = self.total;
        let cells = &self.cells[..(total * total) as usize];
        let mut acc = [0.0f32; CHUNK];
        for g in &f.geoms[..f.n] {
            let mut val = [0.0f32; CHUNK];
            let mut flat = [false; CHUNK];
            if g.top_visible && !g.underground {
                let h = &g.top;
                // The same arithmetic as `shade` and `tag_pixel`.
                let mut s = [0.0f32; CHUNK];
                let mut t = [0.0f32; CHUNK];
                let mut inv = [0.0f32; CHUNK];
                let mut front = [false; CHUNK];
                for i in 0..CHUNK {
                    let (ns, nt, d) = hom3(h, a[i], b[i]);
                    front[i] = d > 0.0;
                    inv[i] = 1.0 / d;
                    s[i] = ns * inv[i];
                    t[i] = nt * inv[i];
                }
                let mut hs = [0.0f32; CHUNK];
                let mut ht = [0.0f32; CHUNK];
                for i in 0..CHUNK {
                    let j0 = (h[0] - s[i] * h[6]) * inv[i];
                    let j1 = (h[1] - s[i] * h[7]) * inv[i];
                    let j2 = (h[3] - t[i] * h[6]) * inv[i];
                    let j3 = (h[4] - t[i] * h[7]) * inv[i];
                    // mul2(jh, jr)
                    let m0 = j0 * r[0][i] + j1 * r[2][i];
                    let m1 = j0 * r[1][i] + j1 * r[3][i];
                    let m2 = j2 * r[0][i] + j3 * r[2][i];
                    let m3 = j2 * r[1][i] + j3 * r[3][i];
                    hs[i] = 0.5 * (m0.abs() + m1.abs());
                    ht[i] = 0.5 * (m2.abs() + m3.abs());
                }
                let mut idx = [0u32; CHUNK];
                let mut inside = [false; CHUNK];
                for i in 0..CHUNK {
                    let interior = front[i]
                        & (s[i] - hs[i] > plo)
                        & (s[i] + hs[i] < phi)
                        & (t[i] - ht[i] > plo)
                        & (t[i] + ht[i] < phi);
                    let ds = s[i] - floor_i32_finite(s[i] + 0.5) as f32;
                    let dt = t[i] - floor_i32_finite(t[i] + 0.5) as f32;
                    flat[i] = interior & (ds.abs() >= hs[i]) & (dt.abs() >= ht[i]);
                    let (ci, cj) = (floor_i32_finite(s[i]), floor_i32_finite(t[i]));
                    inside[i] = (ci >= 0) & (cj >= 0) & (ci < total) & (cj < total);
                    idx[i] = if inside[i] {
                        (cj * total + ci) as u32
                    } else {
                        0
                    };
                }
                for i in 0..CHUNK {
                    let c = cells[idx[i] as usize % cells.len()];
                    val[i] = if inside[i] { c } else { self.white };
                }
            }
            for i in lo..hi {
                if !flat[i] {
                    let x = x0 + i;
                    val[i] = if g.in_bbox(x as i32, y as i32) {
                        let jr = [r[0][i], r[1][i], r[2][i], r[3][i]];
                        self.shade(g, a[i], b[i], jr)
                    } else if g.underground {
                        0.0
                    } else {
                        self.ground_plain(g, a[i], b[i])
                    };
                }
                acc[i] += val[i];
            }
        }
        for i in lo..hi {
            albedo[i] = acc[i] * f.inv_n;
        }
    }

    /// The pixels `x` on row `y` (pinhole ray coordinates) within the classification margin
    /// of the box's outline: the interval `[lo, hi]` (empty if `lo > hi`).
    fn hull_span(&self, g: &PoseGeom, y: f32) -> (f32, f32) {
        if g.whole {
            return (f32::NEG_INFINITY, f32::INFINITY);
        }
        let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
        for l in &g.hull[..g.n_hull] {
            // l0 x + l1 y + l2 <= margin
            let r = self.margin - l[1] * y - l[2];
            if l[0] > 1e-6 {
                hi = hi.min(r / l[0]);
            } else if l[0] < -1e-6 {
                lo = lo.max(r / l[0]);
            } else if r < 0.0 {
                return (f32::INFINITY, f32::NEG_INFINITY);
            }
        }
        (lo, hi)
    }

    /// Ground (or sky) for the `CHUNK` pixels from `(x0, y)` (past the first `n` the values
    /// are computed for made-up rays and ignored), averaged over the instants; with the
    /// robot's contact shadow on the pixels whose full-frame chunk (the `CHUNK` pixels from a
    /// multiple of `CHUNK`) overlaps the row's robot span `x_lo..x_hi`. That is the full
    /// render's decision, taken per pixel so that a window starting anywhere repeats it.
    #[inline(always)]
    fn ground_chunk(
        &self,
        f: &FrameSetup,
        x0: usize,
        n: usize,
        y: usize,
        (x_lo, x_hi): (usize, usize),
        albedo: &mut [f32; CHUNK],
    ) {
        let w = self.width() as usize;
        let mut shade = [false; CHUNK];
        for (i, sh) in shade.iter_mut().enumerate() {
            let start = (x0 + i) / CHUNK * CHUNK;
            *sh = x_lo < (start + CHUNK).min(w) && x_hi > start;
        }
        let shadow = shade[..n].iter().any(|&v| v);
        let mut a = [0.0f32; CHUNK];
        let mut b = [0.0f32; CHUNK];
        match &self.rays {
            None => {
                let (xf, yf) = (x0 as f32, y as f32);
                for i in 0..CHUNK {
                    a[i] = xf + IOTA[i];
                    b[i] = yf;
                }
            }
            Some(m) => {
                let row = &m.xy[y * w..(y + 1) * w];
                for i in 0..n {
                    a[i] = row[x0 + i][0];
                    b[i] = row[x0 + i][1];
                }
            }
        }
        let mut acc = [0.0f32; CHUNK];
        for g in &f.geoms[..f.n] {
            if g.underground {
                continue;
            }
            let h = &g.ground;
            let mut tx = [0.0f32; CHUNK];
            let mut ty = [0.0f32; CHUNK];
            let mut inv = [0.0f32; CHUNK];
            for i in 0..CHUNK {
                let den = h[12] * a[i] + h[13] * b[i] + h[14];
                // Rays that miss the ground get inv = 0 (and the sky below).
                inv[i] = if den > 0.0 { 1.0 / den } else { 0.0 };
                tx[i] = (h[0] * a[i] + h[1] * b[i] + h[2]) * inv[i];
                ty[i] = (h[3] * a[i] + h[4] * b[i] + h[5]) * inv[i];
            }
            let mut tex = [0.0f32; CHUNK];
            self.texture.sample_chunk(&tx, &ty, &mut tex);
            if shadow {
                for i in 0..CHUNK {
                    let s = (h[6] * a[i] + h[7] * b[i] + h[8]) * inv[i];
                    let t = (h[9] * a[i] + h[10] * b[i] + h[11]) * inv[i];
                    let dark = tex[i] * (1.0 - self.shadow(s, t));
                    tex[i] = if shade[i] { dark } else { tex[i] };
                }
            }
            for i in 0..CHUNK {
                acc[i] += if inv[i] > 0.0 { tex[i] } else { self.sky };
            }
        }
        for i in 0..CHUNK {
            albedo[i] = acc[i] * f.inv_n;
        }
    }

    /// Exposure, vignetting, noise and quantisation for up to `CHUNK` pixels from `(x0, y)`.
    #[inline(always)]
    fn sensor_chunk(
        &self,
        s: &SensorFrame,
        x0: usize,
        y: usize,
        albedo: &[f32; CHUNK],
        out: &mut [u8],
    ) {
        let k = &self.cam.k;
        let mut m = [0.0f32; CHUNK];
        if s.vignetting > 0.0 {
            let (ifx, cx) = (1.0 / k.fx as f32, k.cx as f32);
            let yn = (y as f32 - k.cy as f32) / k.fy as f32;
            let yn2 = yn * yn;
            // `(chunk start - cx) + offset in the chunk`, with the full frame's chunks, so that
            // a window rounds as the full render does.
            let mut xf = [0.0f32; CHUNK];
            for (i, v) in xf.iter_mut().enumerate() {
                let x = x0 + i;
                *v = (x / CHUNK * CHUNK) as f32 - cx + (x % CHUNK) as f32;
            }
            for i in 0..CHUNK {
                let xn = xf[i] * ifx;
                let c2 = 1.0 / (1.0 + xn * xn + yn2);
                m[i] = albedo[i] * s.scale * (1.0 - s.vignetting * (1.0 - c2 * c2));
            }
        } else {
            for i in 0..CHUNK {
                m[i] = albedo[i] * s.scale;
            }
        }
        if s.noise {
            let base = (y * self.width() as usize + x0) as u32;
            let mut hash = [0u32; CHUNK];
            for (i, h) in hash.iter_mut().enumerate() {
                *h = noise::pixel_hash(s.key, base.wrapping_add(i as u32));
            }
            let mut z = [0.0f32; CHUNK];
            for i in 0..CHUNK {
                z[i] = self.gauss.draw(hash[i]);
            }
            for i in 0..CHUNK {
                let var = s.read_var + s.shot_per_dn * m[i].max(0.0);
                m[i] += z[i] * var.sqrt();
            }
        }
        // Round half up, clamped to 0..=255 (NaN to 0).
        let mut q = [0u8; CHUNK];
        for i in 0..CHUNK {
            // max/min rather than clamp: clamp would keep NaN.
            #[allow(clippy::manual_clamp)]
            let c = (m[i] + 0.5).max(0.0).min(255.0);
            // SAFETY: `c` is finite and in [0, 255].
            q[i] = unsafe { c.to_int_unchecked::<i32>() } as u8;
        }
        out.copy_from_slice(&q[..out.len()]);
    }
}
