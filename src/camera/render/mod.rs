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
//!   side of the two grid lines are computed exactly (`coverage.rs`). Edges are
//!   therefore placed with the precision of the float arithmetic, not of a sample grid.
//!   A footprint wider than a cell is supersampled, unless every cell it can reach has one
//!   albedo: then the samples' mean is that albedo's precomputed `n^2`-sample mean, the
//!   same bits the sampling loop gives.
//! * **Silhouette** (the plate's outline, the box's sides, the shadow's contact line):
//!   `supersample x supersample` point samples per pixel, only for pixels within 0.75 px of
//!   the box's projected outline; a block of samples looks up cells, tests the sides and
//!   shades the ground only if one of its samples takes that kind.
//! * **Ground**: one bilinear texture sample per pixel (the texture is smooth at the texel
//!   scale, so it needs no area filter).
//! * **Motion blur**: the quadrotor and the robot move at constant velocity and rates over the
//!   exposure (a box shutter centred on the frame time); the image is the mean of `K` renders
//!   at evenly spaced instants, with `K` chosen from the image motion so that consecutive
//!   instants differ by at most `px_per_sample` pixels.
//!
//! Work is split over blocks of rows shared by the calling thread and rayon's; every pixel is a pure function of the pose, the seed,
//! the frame index and its coordinates, so the image does not depend on the thread count.
//! After [`Renderer::new`], rendering allocates nothing (the per-frame state lives on the
//! stack).

//!
//! ## Files
//! - `geometry.rs`: the exposure instants and each instant's homographies, outline and pixel box.
//! - `shading.rs`: the reflectance of one pixel near the robot (cell coverage, supersampled outline).
//! - `rows.rs`: the vectorised row loops (ground, plate interior) that call the shading; a
//!   chunk whose lanes all lie inside one cell each skips the per-lane fallback entirely.
//!   Near the robot the lanes off the plate interior (shadowed ground, the box's sides)
//!   are resolved for the whole chunk in vector loops, cell-edge lanes a vector at a time
//!   (exact areas; supersampled footprints one pixel per vector lane), and only the
//!   outline's supersampled pixels go through the scalar per-pixel shading.
//!   [`Renderer::reference`] sends every pixel near the robot through the scalar per-pixel
//!   shading instead, and tests pin the two together bit for bit.
//! - `sensor.rs`: exposure, vignetting, noise and quantisation.
//! - `truth.rs`: the analytic ground truth of a frame.

mod geometry;
mod rows;
mod sensor;
mod shading;
mod truth;

pub use truth::{FrameTruth, TagTruth};

use super::model::Camera;
use super::noise::{self, GaussianTable};
use super::params::CameraParams;
use super::scene::{QuadPose, SceneError, TagBitmap, TagPlacement, TargetParams, TargetPose};
use super::texture::GroundTexture;
use crate::params::{FieldError, Validate};
use geometry::FrameSetup;
use geometry::RayMap;
use image::GrayImage;
use serde::{Deserialize, Serialize};
use shading::CellTable;
use std::sync::atomic::{AtomicUsize, Ordering};
use thiserror::Error;

/// Rows each thread claims at a time.
const ROWS_PER_TASK: usize = 4;
/// Windows with fewer pixels are rendered on the calling thread alone (waking a helper costs
/// more than it saves).
const MIN_SHARED_PIXELS: usize = 4096;
/// Classification margin around the box's outline, px (> sqrt(2)/2, half a pixel diagonal).
const MARGIN_PX: f32 = 0.75;
/// Samples per axis when tag cells are smaller than a pixel (footprint > 1 cell).
const FINE_SUPERSAMPLE: u32 = 8;

/// Why a frame could not be rendered.
#[derive(Debug, Error)]
pub enum RenderError {
    /// The camera or target parameters fail validation.
    #[error("camera/target parameters: field `{}`: {}", .0.field, .0.reason)]
    Params(FieldError),
    /// The tag bitmap cannot be built (family, id or layout).
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// The output buffer's size differs from the image (or window) to render.
    #[error("output image is {got_w}x{got_h}, the camera renders {want_w}x{want_h}")]
    ImageSize {
        /// Width to render, px.
        want_w: u32,
        /// Height to render, px.
        want_h: u32,
        /// Width of the buffer given, px (its length for a window buffer).
        got_w: u32,
        /// Height of the buffer given, px (1 for a window buffer).
        got_h: u32,
    },
    /// The quadrotor or target pose has a non-finite value.
    #[error("pose is not finite")]
    NonFinitePose,
    #[error(
        "render window {}x{} at ({}, {}) does not lie inside the {width}x{height} image",
        .window.width, .window.height, .window.x, .window.y
    )]
    /// The render window is empty or reaches outside the image.
    Window {
        /// The window asked for.
        window: Window,
        /// Image width, px.
        width: u32,
        /// Image height, px.
        height: u32,
    },
}

/// Runs `work` on `k` of rayon's threads through nested `rayon::join` (stack jobs: nothing
/// is allocated). On a pool thread the caller runs the first `work` itself and the rest is
/// stolen by idle threads, or run by the caller afterwards (then finding nothing left);
/// from outside the pool the whole call is injected and the caller waits.
fn spread<F: Fn() + Sync>(k: usize, work: &F) {
    if k <= 1 {
        work();
    } else {
        rayon::join(work, || spread(k - 1, work));
    }
}

/// The output buffer shared by the threads of [`Renderer::render_shared`], each writing
/// the rows it claimed.
struct SharedRows {
    ptr: *mut u8,
    len: usize,
}

// SAFETY: the threads write disjoint row blocks (see `render_shared`).
unsafe impl Sync for SharedRows {}

/// A rectangle of the image: columns `x..x + width`, rows `y..y + height` (full-frame pixels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Window {
    /// First column, px.
    pub x: u32,
    /// First row, px.
    pub y: u32,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
}

/// The renderer: camera, scene and sensor, built once; frames are rendered with
/// [`Renderer::render_into`].
pub struct Renderer {
    params: CameraParams,
    target: TargetParams,
    cam: Camera,
    bitmap: TagBitmap,
    /// Where each of the plate's tags (main first) lies on the cell grid.
    placements: Vec<TagPlacement>,
    /// Albedo of each grid cell, with a white margin around the grid that covers the plate
    /// top and two cells beyond it ([`CellTable`]). The grid is the main bitmap, refined
    /// when the plate carries extra tags ([`TargetParams::grid`]).
    cells: CellTable,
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
    side: f32,
    sky: f32,
    shadow_strength: f32,
    shadow_radius_cells: f32,
    /// The outline's supersampling grid ([`Renderer::supersample`]).
    outline: shading::SampleGrid,
    /// `1 + xn^2` per image column for the vignetting ([`Renderer::vignetting_columns`]).
    vignette_cols: Vec<f32>,
    /// Use the AVX2 row loop when the CPU has it.
    simd: bool,
    /// Resolve the lanes near the robot in the row loops' vector paths; when false, every
    /// such pixel takes the scalar per-pixel shading ([`Renderer::reference`]).
    fast: bool,
    /// `(albedo, n, mean)`: [`shading::uniform_mean`] of each cell albedo for the sample
    /// counts `n` of [`Renderer::tag_pixel`]'s supersampling.
    uniform: Vec<(f32, u32, f32)>,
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
        let grid = target.grid().map_err(RenderError::Params)?;
        let composite;
        let (white, total, cell_m) = if target.extra_tags.is_empty() {
            (
                &bitmap.white,
                bitmap.total_width as i32,
                target.tag_size_m / bitmap.width_at_border as f64,
            )
        } else {
            composite = TagBitmap::composite(target, &grid)?;
            (&composite, grid.total as i32, grid.cell_m)
        };
        let sc = &params.scene;
        let half_plate = 0.5 * target.plate_size_m / cell_m;
        let c0 = total as f64 / 2.0;
        let (plate_lo, plate_hi) = ((c0 - half_plate) as f32, (c0 + half_plate) as f32);
        let cells = CellTable::new(
            white,
            total,
            (plate_lo, plate_hi),
            (sc.white_albedo as f32, sc.black_albedo as f32),
        );
        let mut uniform = Vec::new();
        let ss = params.render.supersample;
        for c in [sc.white_albedo as f32, sc.black_albedo as f32] {
            for n in [ss, ss.max(FINE_SUPERSAMPLE)] {
                uniform.push((c, n, shading::uniform_mean(c, n)));
            }
        }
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
            placements: grid.placements,
            cells,
            total,
            cell_m,
            plate_lo,
            plate_hi,
            texture,
            gauss: GaussianTable::new(),
            noise_key: noise::noise_key(seed),
            rays,
            margin,
            side: sc.side_albedo as f32,
            sky: sc.sky_albedo as f32,
            shadow_strength: sc.shadow_strength as f32,
            shadow_radius_cells: (sc.shadow_radius_m / cell_m) as f32,
            outline: shading::SampleGrid::new(match params.render.antialias {
                super::params::Antialias::None => 1,
                _ => params.render.supersample,
            }),
            vignette_cols: Self::vignetting_columns(&cam),
            simd: true,
            fast: true,
            uniform,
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

    /// Resolves every pixel near the robot with the scalar per-pixel shading instead of the
    /// row loops' vector paths (plate interior, cell edges): the reference that pins the fast
    /// paths bit for bit.
    #[doc(hidden)]
    pub fn reference(mut self) -> Self {
        self.fast = false;
        self
    }

    /// The camera model (intrinsics, distortion, mounting).
    pub fn camera(&self) -> &Camera {
        &self.cam
    }

    /// The camera parameters the renderer is built from.
    pub fn params(&self) -> &CameraParams {
        &self.params
    }

    /// The target (robot plate and tags) the renderer draws.
    pub fn target(&self) -> &TargetParams {
        &self.target
    }

    /// Cell bitmap of the main tag.
    pub fn bitmap(&self) -> &TagBitmap {
        &self.bitmap
    }

    /// Image width, px.
    pub fn width(&self) -> u32 {
        self.cam.k.width
    }

    /// Image height, px.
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
        self.render_shared(&setup, window, out);
        Ok(self.truth(quad, target))
    }

    /// Renders `window` into `out` (its size checked by the caller) on up to
    /// `rayon::current_num_threads()` threads ([`spread`]), which claim blocks of
    /// [`ROWS_PER_TASK`] rows from a shared counter until none are left: one task per
    /// thread rather than one per block, so a small window (the sim's ROI) costs few
    /// wake-ups and steals, and a thread that starts late finds less or nothing left. Small
    /// windows stay on the calling thread. Every pixel is a pure function of the frame, so
    /// the split does not change the image.
    fn render_shared(&self, setup: &FrameSetup, window: Window, out: &mut [u8]) {
        let (x0, x1) = (window.x as usize, (window.x + window.width) as usize);
        let (y0, width) = (window.y as usize, window.width as usize);
        let height = window.height as usize;
        let blocks = height.div_ceil(ROWS_PER_TASK);
        let next = AtomicUsize::new(0);
        let rows = SharedRows {
            ptr: out.as_mut_ptr(),
            len: out.len(),
        };
        // Captured whole (a closure would otherwise capture the bare pointer field).
        let rows = &rows;
        let work = || loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= blocks {
                break;
            }
            let r0 = i * ROWS_PER_TASK;
            let r1 = (r0 + ROWS_PER_TASK).min(height);
            debug_assert!(r1 * width <= rows.len);
            // SAFETY: block `i` is claimed by exactly one thread (`fetch_add`), so the row
            // ranges handed out are disjoint; they lie inside `out` (r1 <= height and
            // out.len() == width * height, checked by the caller), which is borrowed
            // mutably for the whole call and outlives the scope below.
            let block = unsafe {
                std::slice::from_raw_parts_mut(rows.ptr.add(r0 * width), (r1 - r0) * width)
            };
            self.render_rows(setup, y0 + r0, x0, x1, block);
        };
        let threads = rayon::current_num_threads().min(blocks);
        if threads <= 1 || width * height < MIN_SHARED_PIXELS {
            work();
            return;
        }
        spread(threads, &work);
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
}
