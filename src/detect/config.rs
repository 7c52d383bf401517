//! The detector settings of `models/detector.toml`: [`DetectorConfig`] with each backend's
//! table, their validation and the shipped file embedded as the defaults.

use crate::params::{self, FieldError, ParamError, Validate};
use serde::{Deserialize, Serialize};
use std::path::Path;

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
