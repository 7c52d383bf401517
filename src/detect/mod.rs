//! Tag detectors (AprilTag C library, OpenCV aruco): image in, tag measurements out.
//!
//! Two backends sit behind one [`Detector`] trait, chosen by name ([`create`]):
//! - `apriltag`: the AprilRobotics AprilTag 3.4.5 C library bundled by `apriltag-sys` 0.4,
//!   through the safe wrapper in [`apriltag`];
//! - `opencv` (cargo feature `opencv`): OpenCV 4.6 aruco with the AprilTag dictionaries and the
//!   pre-4.7 API (`DetectorParameters::create` + `detect_markers`), see `opencv.rs`.
//!
//! Both report corners in OpenCV's pixel convention ((0, 0) = centre of the top-left pixel)
//! and in the AprilTag library's corner order, which for a tag seen upright (its top row of
//! bits towards image -y) is: bottom-left, bottom-right, top-right, top-left (counter-clockwise
//! as displayed). The tag's *top edge* is therefore `corners[2]`-`corners[3]`, and the image
//! heading (crate convention) is the direction from the centre to that edge's midpoint.
//!
//! The AprilTag library puts the centre of the top-left pixel at (0.5, 0.5) (its quad fit adds
//! 0.5 "for pixel center bias"): the backend adds the configured `offset_px` (-0.5; measured
//! +0.50 px on rendered frames). OpenCV's aruco corners are already in OpenCV's convention
//! (mean shift +0.01 px measured) except with `CORNER_REFINE_APRILTAG`, which inherits the
//! shift of AprilTag's unrefined quad fit (+0.43 px measured; on the real photos its corners
//! equal AprilTag's raw ones). The corrections live in `models/detector.toml`; the measurement
//! is `examples/detect_accuracy.rs` (module [`accuracy`]).
//!
//! Region of interest: [`Detector::detect_into`] takes an optional [`Roi`]; the backend runs on
//! the sub-image (no copy), coordinates come back in full-frame pixels, detections cut by the
//! ROI edge are dropped, and a miss falls back to the full frame (counted in [`DetectStats`]).

pub mod accuracy;
pub mod apriltag;
pub mod geometry;
#[cfg(feature = "opencv")]
pub mod opencv;
pub mod refine;
pub mod roi;
pub mod synth;
pub mod track;

pub use roi::{Roi, RoiStats};
pub use track::{TagSwitch, TrackStats, Tracker, TruthDetector, WindowOutcome};

use crate::limits;
use crate::params::{self, FieldError, ParamError, Validate};
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

/// One detected tag, in OpenCV's pixel convention (see [`crate::camera::model`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Tag id.
    pub id: u32,
    /// Corners in the AprilTag library's order.
    pub corners: [[f64; 2]; 4],
    /// Tag centre in pixels: the diagonals' intersection unless the backend gives its own.
    pub center: [f64; 2],
    /// `eps_s`: square root of the corner quad's area, pixels.
    pub size_px: f64,
    /// Image heading (crate-level convention), radians in (-pi, pi].
    pub heading_rad: f64,
    /// Decision margin (AprilTag) or equivalent.
    pub margin: f64,
    /// The tag touches the image border: corners and size are unreliable.
    pub border: bool,
    /// Which of the plate's tags this is (id, size, offset), set by a [`Tracker`] that knows
    /// the plate ([`Tracker::with_plate`]); `None`: the plate's only (main) tag.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tag: Option<crate::camera::PlateTag>,
}

use crate::pixels::{self as px, quad_mean};
pub use crate::pixels::{
    diagonal_intersection, heading_from_corners, quad_area, CORNER_BOTTOM_LEFT,
    CORNER_BOTTOM_RIGHT, CORNER_TOP_LEFT, CORNER_TOP_RIGHT,
};

impl Detection {
    /// Builds a detection from corners (AprilTag order, OpenCV convention, full-frame pixels),
    /// deriving size, heading and the border flag. `center` is the projective centre (the
    /// diagonals' intersection) unless the backend gives one.
    pub fn from_corners(
        id: u32,
        corners: [[f64; 2]; 4],
        center: Option<[f64; 2]>,
        margin: f64,
        image_size: (u32, u32),
        border_px: f64,
    ) -> Self {
        let center = center
            .or_else(|| diagonal_intersection(&corners))
            .unwrap_or_else(|| quad_mean(&corners));
        Self {
            id,
            corners,
            center,
            size_px: px::size_px(&corners),
            heading_rad: heading_from_corners(&corners, center),
            margin,
            border: near_edge(&corners, image_size, border_px),
            tag: None,
        }
    }

    /// All coordinates finite.
    pub fn is_finite(&self) -> bool {
        self.corners.iter().flatten().all(|v| v.is_finite())
            && self.center.iter().all(|v| v.is_finite())
            && self.size_px.is_finite()
            && self.heading_rad.is_finite()
    }
}

/// Whether a corner lies within `border_px` of the image area's edge (see
/// [`crate::pixels::in_image`]).
fn near_edge(c: &[[f64; 2]; 4], size: (u32, u32), border_px: f64) -> bool {
    c.iter().any(|p| !px::in_image(*p, size, border_px))
}

/// Errors of the detectors.
#[derive(Debug, Error)]
pub enum DetectError {
    /// No detector of that name; the second field lists the known names.
    #[error("unknown detector `{0}` (known: {1})")]
    UnknownDetector(String, String),
    /// The named detector exists but its cargo feature is off in this build.
    #[error("detector `{0}` is not built in (rebuild with the `{0}` cargo feature)")]
    NotBuiltIn(String),
    /// The backend does not know the requested tag family.
    #[error("unsupported tag family `{family}` for {backend} (known: {known})")]
    UnknownFamily {
        /// The family asked for.
        family: String,
        /// The backend's name.
        backend: &'static str,
        /// The families the backend knows, comma-separated.
        known: String,
    },
    /// The image buffer is empty, too large or shorter than its size and stride need, or a
    /// window does not fit its frame.
    #[error("image buffer: {0}")]
    BadImage(String),
    /// The backend's library reported an error.
    #[error("{backend}: {message}")]
    Backend {
        /// The backend's name.
        backend: &'static str,
        /// The library's message.
        message: String,
    },
    #[error("{path}: {message}")]
    /// An image file cannot be decoded (not an image, truncated JPEG, over the pixel limit).
    Image {
        /// The file.
        path: String,
        /// Why it cannot be decoded.
        message: String,
    },
    /// A detector settings file is unreadable or invalid.
    #[error(transparent)]
    Params(#[from] ParamError),
    /// An image file is missing, not a regular file, over the size limit or unreadable.
    #[error(transparent)]
    Input(#[from] limits::InputError),
    /// The image is smaller than the backend can search (the AprilTag C library crashes on
    /// images only a few pixels tall after decimation).
    #[error("{backend}: image {width}x{height} is too small: needs at least {min_width}x{min_height} px ({why}); image skipped")]
    ImageTooSmall {
        /// The backend's name.
        backend: &'static str,
        /// Image width, px.
        width: u32,
        /// Image height, px.
        height: u32,
        /// Smallest width the backend accepts, px.
        min_width: u32,
        /// Smallest height the backend accepts, px.
        min_height: u32,
        /// Why the backend needs that size.
        why: String,
    },
    /// The image is larger than the backend accepts.
    #[error("{backend}: image {width}x{height} is too large: each side must be at most {max_side} px; image skipped")]
    ImageTooLarge {
        /// The backend's name.
        backend: &'static str,
        /// Image width, px.
        width: u32,
        /// Image height, px.
        height: u32,
        /// Largest side the backend accepts, px.
        max_side: u32,
    },
}

/// Reads an image file as 8-bit grey with the `image` crate (PNG, JPEG, GIF; colour converted
/// to luma with the JPEG (Rec. 601) weights `Y = 0.299 R + 0.587 G + 0.114 B`, rounded).
///
/// Only regular files of at most [`limits::MAX_IMAGE_FILE_BYTES`] are read, images of at
/// most [`limits::MAX_IMAGE_PIXELS`] decoded, and a JPEG must be complete (end with its EOI
/// marker): a truncated one is an error rather than an image padded with guessed pixels. No C
/// decoder sees a user's file (the AprilTag library's JPEG decoder prints to stdout on damaged
/// input; [`apriltag::decode_jpeg_luma`] stays for reproducing the library's own tests).
pub fn load_gray(path: &Path) -> Result<image::GrayImage, DetectError> {
    let bytes = limits::read_capped(path, limits::MAX_IMAGE_FILE_BYTES, "image")?;
    decode_gray(&bytes).map_err(|message| DetectError::Image {
        path: path.display().to_string(),
        message,
    })
}

/// Decodes image bytes to 8-bit grey (see [`load_gray`]); the error says why.
pub fn decode_gray(bytes: &[u8]) -> Result<image::GrayImage, String> {
    if bytes.starts_with(&[0xFF, 0xD8]) {
        jpeg_is_complete(bytes)?;
    }
    let reader = || {
        let mut r = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| format!("not an image: {e}"))?;
        // The pixel count is checked below; sides are the detector's business (it names its
        // own limit). Decoding may hold an RGBA copy besides the grey result.
        let mut lim = image::Limits::default();
        lim.max_alloc = Some(5 * limits::MAX_IMAGE_PIXELS);
        r.limits(lim);
        Ok::<_, String>(r)
    };
    let (w, h) = reader()?
        .into_dimensions()
        .map_err(|e| format!("not an image: {e}"))?;
    if w as u64 * h as u64 > limits::MAX_IMAGE_PIXELS {
        return Err(format!(
            "image {w}x{h} has {} pixels, over the limit of {} ({})",
            w as u64 * h as u64,
            limits::MAX_IMAGE_PIXELS,
            "8192 x 8192"
        ));
    }
    let img = reader()?
        .decode()
        .map_err(|e| format!("not an image: {e}"))?;
    Ok(match img {
        image::DynamicImage::ImageLuma8(g) => g,
        other => luma601(&other.to_rgb8()),
    })
}

/// Checks that a JPEG's segments and scans are all present and it ends with the EOI marker
/// (`FF D9`); a file cut short fails with the reason.
pub fn jpeg_is_complete(bytes: &[u8]) -> Result<(), String> {
    let short = |what: &str| {
        Err(format!(
            "truncated JPEG ({} bytes): {what} (file cut short?)",
            bytes.len()
        ))
    };
    let mut i = 2;
    loop {
        // Markers: 0xFF, optional fill bytes 0xFF, the code.
        while i < bytes.len() && bytes[i] == 0xFF && bytes.get(i + 1) == Some(&0xFF) {
            i += 1;
        }
        if i + 1 >= bytes.len() {
            return short("no end-of-image marker");
        }
        if bytes[i] != 0xFF {
            return Err(format!("damaged JPEG: no marker at byte {i}"));
        }
        let code = bytes[i + 1];
        i += 2;
        match code {
            0xD9 => return Ok(()),
            0x01 | 0xD0..=0xD7 => continue,
            _ => {}
        }
        if i + 2 > bytes.len() {
            return short("segment header cut");
        }
        let len = u16::from_be_bytes([bytes[i], bytes[i + 1]]) as usize;
        if len < 2 || i + len > bytes.len() {
            return short("segment cut");
        }
        i += len;
        if code == 0xDA {
            // Entropy-coded data up to the next marker that is neither stuffing nor RSTn.
            loop {
                if i + 1 >= bytes.len() {
                    return short("scan data cut before the end-of-image marker");
                }
                if bytes[i] == 0xFF && !matches!(bytes[i + 1], 0x00 | 0xD0..=0xD7 | 0xFF) {
                    break;
                }
                i += 1;
            }
        }
    }
}

/// Rec. 601 luma of an RGB image, `Y = round(0.299 R + 0.587 G + 0.114 B)`.
pub fn luma601(rgb: &image::RgbImage) -> image::GrayImage {
    let (w, h) = rgb.dimensions();
    let mut out = image::GrayImage::new(w, h);
    for (o, p) in out.pixels_mut().zip(rgb.pixels()) {
        let [r, g, b] = p.0.map(u32::from);
        o[0] = ((299 * r + 587 * g + 114 * b + 500) / 1000) as u8;
    }
    out
}

/// A borrowed 8-bit grey image: row `y` starts at `data[y * stride]`.
#[derive(Debug, Clone, Copy)]
pub struct GrayView<'a> {
    data: &'a [u8],
    width: u32,
    height: u32,
    stride: u32,
}

impl<'a> GrayView<'a> {
    /// Checks that `data` holds `height` rows of `stride >= width` bytes (the last row needs
    /// only `width`).
    pub fn new(data: &'a [u8], width: u32, height: u32, stride: u32) -> Result<Self, DetectError> {
        if width == 0 || height == 0 {
            return Err(DetectError::BadImage(format!(
                "empty image {width}x{height}"
            )));
        }
        if stride < width {
            return Err(DetectError::BadImage(format!(
                "stride {stride} < width {width}"
            )));
        }
        if width > i32::MAX as u32 / 2 || height > i32::MAX as u32 / 2 || stride > i32::MAX as u32 {
            return Err(DetectError::BadImage(format!(
                "image {width}x{height} too large"
            )));
        }
        let need = (height as usize - 1) * stride as usize + width as usize;
        if data.len() < need {
            return Err(DetectError::BadImage(format!(
                "{} bytes for {width}x{height} stride {stride} (need {need})",
                data.len()
            )));
        }
        Ok(Self {
            data,
            width,
            height,
            stride,
        })
    }

    /// A view of a packed `image` grey buffer.
    pub fn from_gray(img: &'a image::GrayImage) -> Self {
        let (w, h) = img.dimensions();
        Self {
            data: img.as_raw(),
            width: w,
            height: h,
            stride: w,
        }
    }

    /// Width, px.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height, px.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Bytes from the start of one row to the start of the next.
    pub fn stride(&self) -> u32 {
        self.stride
    }
    /// The bytes from the first pixel on (rows `stride` apart).
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// Pixel value, `None` outside the image.
    pub fn get(&self, x: i64, y: i64) -> Option<u8> {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return None;
        }
        self.data
            .get(y as usize * self.stride as usize + x as usize)
            .copied()
    }

    /// The sub-image `roi` (clamped to the image) without copying; `None` when empty.
    pub fn crop(&self, roi: Roi) -> Option<GrayView<'a>> {
        let roi = roi.clamp(self.width, self.height)?;
        let start = roi.y as usize * self.stride as usize + roi.x as usize;
        Some(GrayView {
            data: &self.data[start..],
            width: roi.width,
            height: roi.height,
            stride: self.stride,
        })
    }
}

/// The pixels of one region of a frame held alone (e.g. rendered alone): `view` is exactly
/// the region `roi` of a `full_size` frame, so detections come back in full-frame pixels
/// without the rest of the frame existing.
#[derive(Debug, Clone, Copy)]
pub struct WindowView<'a> {
    view: GrayView<'a>,
    roi: Roi,
    full_size: (u32, u32),
}

impl<'a> WindowView<'a> {
    /// `view` holds the pixels of `roi`, which must lie inside a `full_size` frame and have
    /// the view's size.
    pub fn new(view: GrayView<'a>, roi: Roi, full_size: (u32, u32)) -> Result<Self, DetectError> {
        if (view.width, view.height) != (roi.width, roi.height)
            || roi.clamp(full_size.0, full_size.1) != Some(roi)
        {
            return Err(DetectError::BadImage(format!(
                "window {}x{} at ({}, {}) with {}x{} pixels does not fit a {}x{} frame",
                roi.width,
                roi.height,
                roi.x,
                roi.y,
                view.width,
                view.height,
                full_size.0,
                full_size.1
            )));
        }
        Ok(Self {
            view,
            roi,
            full_size,
        })
    }

    /// The region of the full frame this view holds.
    pub fn roi(&self) -> Roi {
        self.roi
    }
}

/// A detection as a backend reports it, before the common post-processing: coordinates in
/// OpenCV's convention relative to the view the backend was given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawDetection {
    /// Tag id.
    pub id: u32,
    /// Corners in the AprilTag library's order, pixels of the view given to the backend.
    pub corners: [[f64; 2]; 4],
    /// The backend's own centre, if it computes one.
    pub center: Option<[f64; 2]>,
    /// Decision margin (AprilTag) or border contrast in grey levels (OpenCV).
    pub margin: f64,
}

/// What one backend does: detect tags in a (sub-)image into a reused buffer.
pub trait Backend: Send {
    /// The backend's name: `apriltag` or `opencv`.
    fn name(&self) -> &'static str;
    /// Appends the tags found in `img` to `out` (which the caller clears). `img` may be a
    /// region of a `full_size` frame (backends whose thresholds scale with the image size
    /// keep them at the full frame's absolute values).
    fn detect_raw(
        &mut self,
        img: &GrayView,
        full_size: (u32, u32),
        out: &mut Vec<RawDetection>,
    ) -> Result<(), DetectError>;

    /// Whether a `width x height` image may be given to [`Backend::detect_raw`]; checked
    /// before every call, so no image the backend cannot take reaches its library. The
    /// default allows any size up to [`limits::MAX_IMAGE_SIDE_PX`] per side.
    fn check_input(&self, width: u32, height: u32) -> Result<(), DetectError> {
        check_max_side(self.name(), width, height)
    }

    /// Detections so far whose sub-pixel corner refinement failed (they kept unrefined
    /// corners).
    fn refine_fallbacks(&self) -> u64 {
        0
    }
}

/// Each side at most [`limits::MAX_IMAGE_SIDE_PX`] (the AprilTag library asserts `< 32768`).
pub fn check_max_side(backend: &'static str, width: u32, height: u32) -> Result<(), DetectError> {
    if width > limits::MAX_IMAGE_SIDE_PX || height > limits::MAX_IMAGE_SIDE_PX {
        return Err(DetectError::ImageTooLarge {
            backend,
            width,
            height,
            max_side: limits::MAX_IMAGE_SIDE_PX,
        });
    }
    Ok(())
}

/// Counters a detector keeps over its lifetime.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DetectStats {
    /// Frames searched (with or without an ROI).
    pub frames: u64,
    /// Frames that came with an ROI.
    pub roi_frames: u64,
    /// ROI frames where the ROI held no usable tag and the full frame was searched.
    pub roi_fallbacks: u64,
    /// Detections whose corner refinement failed and that kept unrefined corners.
    pub refine_fallbacks: u64,
    /// Detections dropped because a better one of the same id was in the same image.
    pub duplicates_dropped: u64,
}

/// A tag detector.
pub trait Detector: Send {
    /// `apriltag` or `opencv`.
    fn name(&self) -> &'static str;

    /// Detects tags in `img` (in `roi` first when given, falling back to the full frame on a
    /// miss), clearing `out` and filling it in full-frame pixels.
    fn detect_into(
        &mut self,
        img: &GrayView,
        roi: Option<Roi>,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError>;

    /// [`Detector::detect_into`] into a new vector.
    fn detect(&mut self, img: &GrayView, roi: Option<Roi>) -> Result<Vec<Detection>, DetectError> {
        let mut out = Vec::new();
        self.detect_into(img, roi, &mut out)?;
        Ok(out)
    }

    /// The ROI search of [`Detector::detect_into`] on a window that holds only the ROI's
    /// pixels (counted as a frame with an ROI). When it leaves `out` empty the caller owes the
    /// full-frame search, [`Detector::detect_fallback`]; together they give what
    /// `detect_into(full_frame, Some(window.roi()))` gives, counters included.
    fn detect_window(
        &mut self,
        win: &WindowView,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError>;

    /// The full-frame search after an ROI search that found nothing (counted as a fallback).
    fn detect_fallback(
        &mut self,
        img: &GrayView,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError>;

    /// The counters so far, refinement fallbacks included.
    fn stats(&self) -> DetectStats;

    /// Whether a `width x height` frame can be searched (see [`Backend::check_input`]);
    /// lets a caller refuse a whole sequence up front instead of skipping every frame.
    fn check_input(&self, width: u32, height: u32) -> Result<(), DetectError>;

    /// Whether the detector reads the image's pixels (the `truth` detector,
    /// [`track::TruthDetector`], does not: a caller need not render for it).
    fn needs_image(&self) -> bool {
        true
    }

    /// The true corners of every visible tag of the plate in the next frame (`(id,
    /// corners)`), for a detector that reports the truth; pixel detectors ignore it. The
    /// default passes the first on to [`Detector::observe_truth`].
    fn observe_truth_tags(
        &mut self,
        tags: &[(u32, crate::pixels::Quad)],
        rng: &mut dyn rand::RngCore,
    ) {
        self.observe_truth(tags.first().map(|t| &t.1), rng);
    }

    /// The true corners of the tracked tag in the next frame (`None`: not visible), for a
    /// detector that reports the truth; pixel detectors ignore it.
    fn observe_truth(
        &mut self,
        _corners: Option<&crate::pixels::Quad>,
        _rng: &mut dyn rand::RngCore,
    ) {
    }
}

/// The common front end over a [`Backend`]: ROI handling, convention checks, border flags.
pub struct TagDetector<B: Backend> {
    backend: B,
    border_px: f64,
    min_margin: f64,
    raw: Vec<RawDetection>,
    stats: DetectStats,
}

impl<B: Backend> TagDetector<B> {
    /// Wraps `backend`: detections with a corner within `border_px` of the image edge are flagged
    /// `border`, those with a margin below `min_margin` dropped.
    pub fn new(backend: B, border_px: f64, min_margin: f64) -> Self {
        Self {
            backend,
            border_px,
            min_margin,
            raw: Vec::with_capacity(16),
            stats: DetectStats::default(),
        }
    }

    /// The wrapped backend, for backend-specific settings.
    pub fn backend_mut(&mut self) -> &mut B {
        &mut self.backend
    }

    /// Runs the backend on `img` cropped to `roi` (or whole) and appends accepted detections.
    fn run(
        &mut self,
        img: &GrayView,
        roi: Option<Roi>,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        let (view, r) = match roi.and_then(|r| r.clamp(img.width, img.height)) {
            Some(r) => match img.crop(r) {
                Some(v) => (v, Some(r)),
                None => (*img, None),
            },
            None => (*img, None),
        };
        // A region too small for the backend is searched as the whole frame instead.
        let (view, r) = if r.is_some() && self.backend.check_input(view.width, view.height).is_err()
        {
            (*img, None)
        } else {
            (view, r)
        };
        self.run_view(&view, r, (img.width, img.height), out)
    }

    /// Runs the backend on `view`, which holds the region `r` of a `full_size` frame (the
    /// whole frame when `None`), and appends accepted detections in full-frame pixels.
    fn run_view(
        &mut self,
        view: &GrayView,
        r: Option<Roi>,
        full_size: (u32, u32),
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        self.backend.check_input(view.width, view.height)?;
        let (ox, oy) = r.map_or((0.0, 0.0), |r| (r.x as f64, r.y as f64));
        self.raw.clear();
        self.backend.detect_raw(view, full_size, &mut self.raw)?;
        for d in &self.raw {
            // Written so that a NaN margin is dropped too.
            #[allow(clippy::neg_cmp_op_on_partial_ord)]
            let weak = !(d.margin >= self.min_margin);
            if weak {
                continue;
            }
            let mut corners = d.corners;
            for c in &mut corners {
                c[0] += ox;
                c[1] += oy;
            }
            let center = d.center.map(|c| [c[0] + ox, c[1] + oy]);
            let det =
                Detection::from_corners(d.id, corners, center, d.margin, full_size, self.border_px);
            if !det.is_finite() {
                continue;
            }
            // Cut by an ROI edge that is not the image edge: corners unreliable, drop it (the
            // full-frame fallback then finds it whole).
            if let Some(r) = r {
                let inner = Detection::from_corners(
                    d.id,
                    d.corners,
                    d.center,
                    d.margin,
                    (r.width, r.height),
                    self.border_px,
                );
                if inner.border && !det.border {
                    continue;
                }
            }
            out.push(det);
        }
        self.stats.duplicates_dropped += keep_best_per_tag(out) as u64;
        Ok(())
    }
}

/// Keeps one detection per tag: of detections with the same id whose centres are closer than
/// half the larger one's size (the same physical tag: a tag and a second quad on its outline
/// or quiet ring can both decode), the one with the largest margin stays. Distinct tags with
/// the same id cannot overlap so closely and are all kept (the NASA photos show 47 tags, all
/// id 0). Returns how many were dropped; order is kept.
pub fn keep_best_per_tag(dets: &mut Vec<Detection>) -> usize {
    let n = dets.len();
    let mut i = 0;
    while i < dets.len() {
        let d = &dets[i];
        // Ties go to the earlier one.
        let better = dets.iter().enumerate().any(|(j, o)| {
            let same_tag = o.id == d.id
                && (o.center[0] - d.center[0]).hypot(o.center[1] - d.center[1])
                    < 0.5 * o.size_px.max(d.size_px);
            j != i && same_tag && (o.margin > d.margin || (o.margin == d.margin && j < i))
        });
        if better {
            dets.remove(i);
        } else {
            i += 1;
        }
    }
    n - dets.len()
}

impl<B: Backend> Detector for TagDetector<B> {
    fn name(&self) -> &'static str {
        self.backend.name()
    }

    fn detect_into(
        &mut self,
        img: &GrayView,
        roi: Option<Roi>,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        out.clear();
        self.stats.frames += 1;
        match roi {
            Some(r) => {
                self.stats.roi_frames += 1;
                self.run(img, Some(r), out)?;
                if out.is_empty() {
                    self.detect_fallback(img, out)?;
                }
            }
            None => self.run(img, None, out)?,
        }
        Ok(())
    }

    fn detect_window(
        &mut self,
        win: &WindowView,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        out.clear();
        self.stats.frames += 1;
        self.stats.roi_frames += 1;
        if self
            .backend
            .check_input(win.view.width, win.view.height)
            .is_err()
        {
            // Too small a window for the backend: nothing found here, the caller's
            // full-frame fallback searches instead.
            return Ok(());
        }
        self.run_view(&win.view, Some(win.roi), win.full_size, out)
    }

    fn detect_fallback(
        &mut self,
        img: &GrayView,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        out.clear();
        self.stats.roi_fallbacks += 1;
        self.run(img, None, out)
    }

    fn stats(&self) -> DetectStats {
        DetectStats {
            refine_fallbacks: self.backend.refine_fallbacks(),
            ..self.stats
        }
    }

    fn check_input(&self, width: u32, height: u32) -> Result<(), DetectError> {
        self.backend.check_input(width, height)
    }
}

// ----- settings (models/detector.toml) -----

/// AprilTag C library settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AprilTagSettings {
    /// Quad detection on an image decimated by this factor (1 = full resolution).
    pub quad_decimate: f32,
    /// Gaussian blur sigma applied before quad detection (negative sharpens, 0 = off).
    pub quad_sigma: f32,
    /// Worker threads of the library's detector.
    pub nthreads: u32,
    /// Refine the decimated quad edges on the full-resolution image.
    pub refine_edges: bool,
    /// Sharpening of the decoded tag images (AprilTag's `decode_sharpening`, default 0.25).
    pub decode_sharpening: f64,
    /// Bit errors the decoder may correct (AprilTag's `bits_corrected`, default 2).
    pub bits_corrected: u32,
    /// Detections with more bit errors than this are dropped.
    pub max_hamming: u32,
    /// Detections with a smaller decision margin are dropped.
    pub min_margin: f64,
    /// Added to every coordinate the library returns to reach OpenCV's convention.
    pub offset_px: f64,
}

impl Default for AprilTagSettings {
    /// The shipped `models/detector.toml`'s `[apriltag]` table (see [`DetectorConfig`]'s
    /// `Default`).
    fn default() -> Self {
        DetectorConfig::default().apriltag
    }
}

/// OpenCV aruco corner refinement (the same spellings in `models/detector.toml` and on the
/// command line).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum CornerRefinement {
    /// aruco's contour corners, unrefined.
    None,
    /// `cornerSubPix` per detection, window from the tag's cell size.
    Subpix,
    /// aruco's `CORNER_REFINE_APRILTAG` (AprilTag's quad fit).
    Apriltag,
    /// Lines fitted to the border's edges and intersected (`detect::refine`).
    Edges,
}

impl std::str::FromStr for CornerRefinement {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Self::None),
            "subpix" => Ok(Self::Subpix),
            "apriltag" => Ok(Self::Apriltag),
            "edges" => Ok(Self::Edges),
            other => Err(format!(
                "unknown corner refinement `{other}` (none|subpix|apriltag|edges)"
            )),
        }
    }
}

/// OpenCV aruco settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpenCvSettings {
    /// Corner refinement mode.
    pub corner_refinement: CornerRefinement,
    /// Largest `cornerSubPix` half-window (subpix), px.
    pub refine_win_px: u32,
    /// `cornerSubPix` half-window per detection as a fraction of the tag's cell size in the
    /// image (subpix).
    pub refine_win_cells: f64,
    /// OpenCV's worker threads (`cv::setNumThreads`; process-wide, set when the detector is
    /// created; 0 = OpenCV's default).
    pub nthreads: u32,
    /// `minMarkerDistanceRate` (OpenCV default 0.05): candidates whose corners are closer than
    /// this times the perimeter count as one. The default merges a tag with the outline of a
    /// one-cell quiet ring (1/32 of the perimeter away) and keeps the wrong one.
    pub min_marker_distance_rate: f64,
    /// `minMarkerPerimeterRate` (OpenCV default 0.03): smallest perimeter relative to the
    /// image's larger dimension.
    pub min_marker_perimeter_rate: f64,
    /// Detections whose border contrast (grey levels) is below this are dropped.
    pub min_margin: f64,
    /// Added to the corners for each refinement mode to reach OpenCV's convention (measured
    /// against the apriltag backend on rendered frames).
    pub offset_none_px: f64,
    /// Corner offset with `subpix` refinement, px.
    pub offset_subpix_px: f64,
    /// Corner offset with `apriltag` refinement, px.
    pub offset_apriltag_px: f64,
    /// Corner offset with `edges` refinement, px.
    pub offset_edges_px: f64,
    /// Decode aruco's rejected candidates a second time from edge-refined corners (small
    /// tags whose contour corners put aruco's sampling grid off the cells).
    pub rescue_rejected: bool,
}

impl Default for OpenCvSettings {
    /// The shipped `models/detector.toml`'s `[opencv]` table.
    fn default() -> Self {
        DetectorConfig::default().opencv
    }
}

impl OpenCvSettings {
    /// The offset for the configured refinement.
    pub fn offset_px(&self) -> f64 {
        match self.corner_refinement {
            CornerRefinement::None => self.offset_none_px,
            CornerRefinement::Subpix => self.offset_subpix_px,
            CornerRefinement::Apriltag => self.offset_apriltag_px,
            CornerRefinement::Edges => self.offset_edges_px,
        }
    }
}

/// Everything in `models/detector.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// Tag family: `tag36h11`, `tag25h9` or `tag16h5`.
    pub family: String,
    /// Detections with a corner within this distance of the image edge are flagged `border`.
    pub border_px: f64,
    /// Settings of the `apriltag` backend.
    pub apriltag: AprilTagSettings,
    /// Settings of the `opencv` backend.
    pub opencv: OpenCvSettings,
}

impl Default for DetectorConfig {
    /// The shipped `models/detector.toml`: the one source of the detector defaults, so a
    /// library user gets exactly what the CLI runs (the `min_margin` 20 that rejects the
    /// margin-1.9 false positive, OpenCV's `min_marker_distance_rate` 0.01). The embedded
    /// text is part of the binary and a unit test pins that it parses and validates.
    fn default() -> Self {
        match Self::embedded() {
            Ok(c) => c,
            Err(e) => unreachable!("the embedded models/detector.toml is invalid: {e}"),
        }
    }
}

impl params::Shipped for DetectorConfig {
    const FILE: &'static str = "detector.toml";
}

/// Tag families both backends know.
pub const FAMILIES: &[&str] = &["tag36h11", "tag25h9", "tag16h5"];

impl Validate for DetectorConfig {
    fn validate(&self) -> Result<(), FieldError> {
        if !FAMILIES.contains(&self.family.as_str()) {
            return Err(FieldError::new(
                "family",
                format!("`{}` not one of {}", self.family, FAMILIES.join(", ")),
            ));
        }
        params::in_range("border_px", self.border_px, 0.0, 50.0)?;
        let a = &self.apriltag;
        params::in_range("apriltag.quad_decimate", a.quad_decimate as f64, 1.0, 8.0)?;
        params::in_range("apriltag.quad_sigma", a.quad_sigma as f64, -5.0, 5.0)?;
        if a.nthreads == 0 || a.nthreads > 64 {
            return Err(FieldError::new("apriltag.nthreads", "must be in [1, 64]"));
        }
        params::in_range("apriltag.decode_sharpening", a.decode_sharpening, 0.0, 5.0)?;
        if a.bits_corrected > 3 {
            return Err(FieldError::new(
                "apriltag.bits_corrected",
                "must be in [0, 3] (the library's tables grow quickly)",
            ));
        }
        params::finite("apriltag.min_margin", a.min_margin)?;
        params::in_range("apriltag.offset_px", a.offset_px, -2.0, 2.0)?;
        let o = &self.opencv;
        if o.nthreads > 64 {
            return Err(FieldError::new("opencv.nthreads", "must be in [0, 64]"));
        }
        if o.refine_win_px == 0 || o.refine_win_px > 50 {
            return Err(FieldError::new(
                "opencv.refine_win_px",
                "must be in [1, 50]",
            ));
        }
        params::in_range(
            "opencv.min_marker_distance_rate",
            o.min_marker_distance_rate,
            0.0,
            1.0,
        )?;
        params::in_range(
            "opencv.min_marker_perimeter_rate",
            o.min_marker_perimeter_rate,
            0.0,
            4.0,
        )?;
        params::finite("opencv.min_margin", o.min_margin)?;
        params::in_range("opencv.offset_none_px", o.offset_none_px, -2.0, 2.0)?;
        params::in_range("opencv.offset_subpix_px", o.offset_subpix_px, -2.0, 2.0)?;
        params::in_range("opencv.refine_win_cells", o.refine_win_cells, 0.05, 2.0)?;
        params::in_range("opencv.offset_apriltag_px", o.offset_apriltag_px, -2.0, 2.0)?;
        params::in_range("opencv.offset_edges_px", o.offset_edges_px, -2.0, 2.0)
    }
}

/// The shipped `models/detector.toml` text.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../models/detector.toml");

impl DetectorConfig {
    /// The shipped defaults (`models/detector.toml`, embedded).
    pub fn embedded() -> Result<Self, ParamError> {
        params::parse(
            DEFAULT_CONFIG_TOML,
            &Path::new("<embedded>/models").join("detector.toml"),
        )
    }

    /// Reads a detector settings file (keys it leaves out take the shipped values).
    pub fn load(path: &Path) -> Result<Self, ParamError> {
        params::load(path)
    }
}

/// Detector names [`create`] knows (whether or not built in).
pub const DETECTORS: &[&str] = &["apriltag", "opencv"];

/// The detectors by name, with the spellings scenario files (`detector.name`), the command
/// line (`--detector`) and JSON output use: `apriltag`, `opencv`, `truth`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum DetectorKind {
    /// The AprilTag 3.4.5 C library.
    Apriltag,
    /// OpenCV aruco (cargo feature `opencv`).
    Opencv,
    /// The renderer's projected corners plus Gaussian noise ([`track::TruthDetector`]); no
    /// rendering. Only where a renderer's truth exists (`sim`, `mc`).
    Truth,
}

impl DetectorKind {
    /// Every kind, in the order messages list them.
    pub const ALL: [DetectorKind; 3] = [Self::Apriltag, Self::Opencv, Self::Truth];

    /// The kind's spelling in scenario files, on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::Apriltag => "apriltag",
            Self::Opencv => "opencv",
            Self::Truth => "truth",
        }
    }

    /// Whether the detector reads pixels (every kind but `truth`).
    pub fn reads_pixels(self) -> bool {
        self != Self::Truth
    }
}

impl std::fmt::Display for DetectorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for DetectorKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown detector `{s}` (apriltag|opencv|truth)"))
    }
}

/// Whether the named backend is compiled into this build.
pub fn is_available(name: &str) -> bool {
    name == "apriltag" || (name == "opencv" && cfg!(feature = "opencv"))
}

/// A detector by name (`apriltag` or `opencv`).
pub fn create(name: &str, config: &DetectorConfig) -> Result<Box<dyn Detector>, DetectError> {
    match name {
        "apriltag" => {
            let backend = apriltag::AprilTag::new(&config.family, &config.apriltag)?;
            Ok(Box::new(TagDetector::new(
                backend,
                config.border_px,
                config.apriltag.min_margin,
            )))
        }
        "opencv" => create_opencv(config),
        other => Err(DetectError::UnknownDetector(
            other.to_string(),
            DETECTORS.join(", "),
        )),
    }
}

#[cfg(feature = "opencv")]
fn create_opencv(config: &DetectorConfig) -> Result<Box<dyn Detector>, DetectError> {
    let backend = opencv::OpenCvAruco::new(&config.family, &config.opencv)?;
    Ok(Box::new(TagDetector::new(
        backend,
        config.border_px,
        config.opencv.min_margin,
    )))
}

#[cfg(not(feature = "opencv"))]
fn create_opencv(_config: &DetectorConfig) -> Result<Box<dyn Detector>, DetectError> {
    Err(DetectError::NotBuiltIn("opencv".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An upright square: BL, BR, TR, TL as displayed (y down).
    fn square(cx: f64, cy: f64, half: f64) -> [[f64; 2]; 4] {
        [
            [cx - half, cy + half],
            [cx + half, cy + half],
            [cx + half, cy - half],
            [cx - half, cy - half],
        ]
    }

    #[test]
    fn upright_square_geometry() {
        let d = Detection::from_corners(3, square(100.0, 80.0, 10.0), None, 50.0, (640, 480), 1.5);
        assert!((d.size_px - 20.0).abs() < 1e-12);
        assert!((d.center[0] - 100.0).abs() < 1e-12 && (d.center[1] - 80.0).abs() < 1e-12);
        assert!(d.heading_rad.abs() < 1e-12);
        assert!(!d.border);
    }

    #[test]
    fn heading_follows_rotation() {
        // Rotating the tag clockwise as displayed (top edge towards +x) by a gives heading +a.
        for &a in &[0.3f64, 1.2, -2.0, 3.0] {
            let (s, c) = a.sin_cos();
            let rot = |p: [f64; 2]| {
                let (x, y) = (p[0] - 50.0, p[1] - 50.0);
                // y-down image: clockwise as displayed = (x c - y s, x s + y c).
                [50.0 + x * c - y * s, 50.0 + x * s + y * c]
            };
            let sq = square(50.0, 50.0, 10.0).map(rot);
            let d = Detection::from_corners(0, sq, None, 1.0, (100, 100), 1.0);
            assert!((crate::frames::wrap_angle(d.heading_rad - a)).abs() < 1e-12);
        }
    }

    #[test]
    fn border_flag() {
        let d = Detection::from_corners(0, square(10.0, 50.0, 10.0), None, 1.0, (100, 100), 1.5);
        assert!(d.border, "left edge at x = 0 is within 1.5 px of -0.5");
        let d = Detection::from_corners(0, square(12.0, 50.0, 10.0), None, 1.0, (100, 100), 1.5);
        assert!(
            !d.border,
            "left edge at x = 2 is 2.5 px from the image edge"
        );
    }

    #[test]
    fn roi_clamps() {
        let r = Roi::around([5.0, 470.0], 20.0, 640, 480).unwrap();
        assert_eq!((r.x, r.y), (0, 450));
        assert_eq!(r.y + r.height, 480);
        assert!(Roi::around([f64::NAN, 1.0], 5.0, 640, 480).is_none());
        assert!(Roi::around([-100.0, 1.0], 5.0, 640, 480).is_none());
    }

    #[test]
    fn one_detection_per_tag_keeps_the_best_margin() {
        let det = |id, cx, half, margin| {
            Detection::from_corners(id, square(cx, 50.0, half), None, margin, (640, 480), 1.5)
        };
        let mut d = vec![
            det(3, 100.0, 10.0, 40.0),
            // The same tag's quiet-ring outline: same centre, larger, weaker.
            det(3, 100.4, 12.5, 25.0),
            // Another tag with the same id far away: kept.
            det(3, 300.0, 10.0, 10.0),
            // A different id at the same place: kept.
            det(4, 100.0, 10.0, 5.0),
            // The same tag again, stronger: wins over the first.
            det(3, 99.8, 10.0, 60.0),
        ];
        assert_eq!(keep_best_per_tag(&mut d), 2);
        let kept: Vec<(u32, f64)> = d.iter().map(|x| (x.id, x.margin)).collect();
        assert_eq!(kept, vec![(3, 10.0), (4, 5.0), (3, 60.0)]);
        // Equal margins: the first stays.
        let mut d = vec![det(1, 50.0, 10.0, 7.0), det(1, 50.5, 10.0, 7.0)];
        assert_eq!(keep_best_per_tag(&mut d), 1);
        assert_eq!(d[0].center[0], 50.0);
    }

    #[test]
    fn embedded_config_loads() {
        let c = DetectorConfig::embedded().unwrap();
        assert_eq!(c.family, "tag36h11");
    }

    #[test]
    fn defaults_are_the_shipped_toml() {
        let c = DetectorConfig::embedded().unwrap();
        assert_eq!(DetectorConfig::default(), c);
        assert_eq!(AprilTagSettings::default(), c.apriltag);
        assert_eq!(OpenCvSettings::default(), c.opencv);
        assert_eq!(AprilTagSettings::default().min_margin, 20.0);
    }

    #[test]
    fn jpeg_completeness() {
        // SOI, a DQT-like segment, SOS header, entropy data with stuffing, EOI.
        let mut j = vec![0xFF, 0xD8, 0xFF, 0xDB, 0x00, 0x04, 1, 2];
        j.extend_from_slice(&[
            0xFF, 0xDA, 0x00, 0x03, 0, 0x12, 0xFF, 0x00, 0x34, 0xFF, 0xD0, 7,
        ]);
        let complete = [j.clone(), vec![0xFF, 0xD9]].concat();
        assert_eq!(jpeg_is_complete(&complete), Ok(()));
        for cut in 3..complete.len() - 1 {
            let e = jpeg_is_complete(&complete[..cut]).unwrap_err();
            assert!(e.contains("truncated JPEG"), "cut at {cut}: {e}");
        }
    }

    #[test]
    fn apriltag_refuses_images_it_would_crash_on() {
        use super::apriltag::{check_size, decimated_size};
        assert_eq!(decimated_size(640, 480, 2.0), (320, 240));
        assert_eq!(decimated_size(15, 15, 2.0), (8, 8));
        assert_eq!(decimated_size(12, 12, 1.5), (8, 8));
        assert!(check_size(15, 15, 2.0).is_ok());
        let e = check_size(100, 1, 2.0).unwrap_err().to_string();
        assert!(e.contains("too small") && e.contains("100x1"), "{e}");
        assert!(check_size(14, 100, 2.0).is_err());
        let e = check_size(32_768, 40, 1.0).unwrap_err().to_string();
        assert!(e.contains("too large") && e.contains("32767"), "{e}");
    }
}
