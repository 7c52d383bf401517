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

mod config;
mod detection;
mod detector;
mod image_file;
mod tag_detector;
mod view;

pub use config::{
    AprilTagSettings, CornerRefinement, DetectorConfig, OpenCvSettings, DEFAULT_CONFIG_TOML,
    FAMILIES,
};
pub use detection::{keep_best_per_tag, Detection};
pub use detector::{
    check_max_side, create, create_with_tables, is_available, Backend, DetectStats, Detector,
    DetectorKind, RawDetection, DETECTORS,
};
pub use image_file::{decode_gray, jpeg_is_complete, load_gray, luma601};
pub use roi::{Roi, RoiStats};
pub use tag_detector::TagDetector;
pub use track::{TagSwitch, TrackStats, Tracker, TruthDetector, WindowOutcome};
pub use view::{GrayView, WindowView};

pub use crate::pixels::{
    diagonal_intersection, heading_from_corners, quad_area, CORNER_BOTTOM_LEFT,
    CORNER_BOTTOM_RIGHT, CORNER_TOP_LEFT, CORNER_TOP_RIGHT,
};

use crate::limits;
use crate::params::ParamError;
use thiserror::Error;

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
