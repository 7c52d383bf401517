//! The [`Detector`] trait and the [`Backend`] trait under it, the counters a detector keeps,
//! and the registry of detectors by name with [`create`].

#[cfg(feature = "opencv")]
use super::opencv;
use super::{
    apriltag, DetectError, Detection, DetectorConfig, GrayView, Roi, TagDetector, WindowView,
};
use crate::limits;
use serde::{Deserialize, Serialize};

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
    /// [`track::TruthDetector`](super::track::TruthDetector), does not: a caller need not
    /// render for it).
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
    /// The renderer's projected corners plus Gaussian noise
    /// ([`track::TruthDetector`](super::track::TruthDetector)); no rendering. Only where a
    /// renderer's truth exists (`sim`, `mc`).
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
    create_with_tables(name, config, &apriltag::FamilyTables::new())
}

/// [`create`] with AprilTag's decoding tables from `tables`, shared with the other detectors
/// made from them (a batch's runs build the table once instead of once per run).
pub fn create_with_tables(
    name: &str,
    config: &DetectorConfig,
    tables: &apriltag::FamilyTables,
) -> Result<Box<dyn Detector>, DetectError> {
    match name {
        "apriltag" => {
            let backend =
                apriltag::AprilTag::with_tables(&config.family, &config.apriltag, tables)?;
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
