//! The tracking stage: a detector, the tracked tag's id, the ROI policy and the statistics,
//! one implementation that the closed-loop sim, the pipeline's detect stage and `eval` all
//! run.
//!
//! Consumes a frame (a whole image, or only the ROI's pixels with a full-frame fallback) and
//! the search window the filter predicts ([`crate::estimate::Ekf::predicted_roi`]); produces
//! the tracked tag's [`Detection`] (`None` when it is not found) and keeps the counters:
//! frames, detections, ROI searches and hits, every tag id seen.
//!
//! The `truth` detector ([`TruthDetector`]) is a [`Detector`] too: it reports the renderer's
//! projected corners with Gaussian pixel noise instead of searching pixels, so a run without
//! rendering goes through the same stage.

use super::{DetectError, DetectStats, Detection, Detector, GrayView, Roi, RoiStats, WindowView};
use crate::pixels::Quad;
use rand::Rng;
use rand_distr::StandardNormal;

/// Counters of a [`Tracker`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackStats {
    /// Frames given to the tracker.
    pub frames: u64,
    /// Frames in which the tracked tag was found.
    pub detected: u64,
    /// ROI searches and how many found the tracked tag inside the ROI (no fallback).
    pub roi: RoiStats,
    /// Every tag id any search returned, ascending.
    pub ids_seen: Vec<u32>,
}

/// What an ROI-only search left to do.
#[derive(Debug, Clone, PartialEq)]
pub enum WindowOutcome {
    /// The window held a tag: this is the frame's result (the tracked tag, or `None` when
    /// only other tags were there).
    Done(Option<Detection>),
    /// Nothing in the window: the caller owes the full frame to [`Tracker::track_fallback`].
    NeedFullFrame,
}

/// A detector following one tag.
pub struct Tracker {
    detector: Box<dyn Detector>,
    tag_id: u32,
    use_roi: bool,
    detections: Vec<Detection>,
    stats: TrackStats,
}

impl Tracker {
    /// Follows tag `tag_id` with `detector`; with `use_roi`, searches the window the caller
    /// predicts first.
    pub fn new(detector: Box<dyn Detector>, tag_id: u32, use_roi: bool) -> Self {
        Self {
            detector,
            tag_id,
            use_roi,
            detections: Vec::with_capacity(8),
            stats: TrackStats::default(),
        }
    }

    pub fn detector(&self) -> &dyn Detector {
        self.detector.as_ref()
    }

    pub fn detector_mut(&mut self) -> &mut dyn Detector {
        self.detector.as_mut()
    }

    pub fn tag_id(&self) -> u32 {
        self.tag_id
    }

    pub fn stats(&self) -> &TrackStats {
        &self.stats
    }

    /// The detector's own counters.
    pub fn detector_stats(&self) -> DetectStats {
        self.detector.stats()
    }

    /// Whether the detector reads pixels (the `truth` detector does not).
    pub fn needs_image(&self) -> bool {
        self.detector.needs_image()
    }

    /// Every detection of the last search (all ids).
    pub fn detections(&self) -> &[Detection] {
        &self.detections
    }

    /// The search window for a frame: the prediction when ROI tracking is on and the
    /// detector reads pixels, else `None` (the full frame).
    pub fn roi(&self, predicted: impl FnOnce() -> Option<Roi>) -> Option<Roi> {
        if self.use_roi && self.needs_image() {
            predicted()
        } else {
            None
        }
    }

    /// The `truth` detector's corners for the next frame (`None`: the tag is not visible);
    /// ignored by a pixel detector.
    pub fn observe_truth(&mut self, corners: Option<&Quad>, rng: &mut dyn rand::RngCore) {
        self.detector.observe_truth(corners, rng);
    }

    /// Searches a whole frame (in `roi` first when given, the full frame on a miss).
    pub fn track(
        &mut self,
        img: &GrayView,
        roi: Option<Roi>,
    ) -> Result<Option<Detection>, DetectError> {
        let before = self.detector.stats().roi_fallbacks;
        self.detector.detect_into(img, roi, &mut self.detections)?;
        let found = self.finish();
        if roi.is_some() {
            let fell_back = self.detector.stats().roi_fallbacks != before;
            self.stats.roi.record_roi(!fell_back && found.is_some());
        } else {
            self.stats.roi.record_full();
        }
        Ok(found)
    }

    /// Searches a window that holds only the ROI's pixels. When it finds nothing the caller
    /// renders the whole frame and calls [`Tracker::track_fallback`].
    pub fn track_window(&mut self, win: &WindowView) -> Result<WindowOutcome, DetectError> {
        self.detector.detect_window(win, &mut self.detections)?;
        if self.detections.is_empty() {
            return Ok(WindowOutcome::NeedFullFrame);
        }
        let found = self.finish();
        self.stats.roi.record_roi(found.is_some());
        Ok(WindowOutcome::Done(found))
    }

    /// The full-frame search after [`WindowOutcome::NeedFullFrame`].
    pub fn track_fallback(&mut self, img: &GrayView) -> Result<Option<Detection>, DetectError> {
        self.detector.detect_fallback(img, &mut self.detections)?;
        let found = self.finish();
        self.stats.roi.record_roi(false);
        Ok(found)
    }

    /// Counts the frame, records the ids and picks the tracked tag.
    fn finish(&mut self) -> Option<Detection> {
        self.stats.frames += 1;
        for d in &self.detections {
            if let Err(i) = self.stats.ids_seen.binary_search(&d.id) {
                self.stats.ids_seen.insert(i, d.id);
            }
        }
        let found = select(&self.detections, self.tag_id).cloned();
        self.stats.detected += u64::from(found.is_some());
        found
    }
}

/// The tracked tag among a frame's detections: the first with id `tag_id` and finite numbers.
pub fn select(detections: &[Detection], tag_id: u32) -> Option<&Detection> {
    detections.iter().find(|d| d.id == tag_id && d.is_finite())
}

/// The `truth` detector: the renderer's projected corners of the tag plus white Gaussian
/// noise of `sigma_px` per coordinate, as a [`Detector`] that reads no pixels.
pub struct TruthDetector {
    tag_id: u32,
    sigma_px: f64,
    image_size: (u32, u32),
    border_px: f64,
    next: Option<Quad>,
    stats: DetectStats,
}

impl TruthDetector {
    /// For tag `tag_id` in a `image_size` image; `border_px` as the pixel detectors'.
    pub fn new(tag_id: u32, sigma_px: f64, image_size: (u32, u32), border_px: f64) -> Self {
        Self {
            tag_id,
            sigma_px,
            image_size,
            border_px,
            next: None,
            stats: DetectStats::default(),
        }
    }

    fn emit(&mut self, out: &mut Vec<Detection>) {
        out.clear();
        self.stats.frames += 1;
        if let Some(c) = self.next.take() {
            out.push(Detection::from_corners(
                self.tag_id,
                c,
                None,
                f64::INFINITY,
                self.image_size,
                self.border_px,
            ));
        }
    }
}

impl Detector for TruthDetector {
    fn name(&self) -> &'static str {
        "truth"
    }

    fn needs_image(&self) -> bool {
        false
    }

    fn observe_truth(&mut self, corners: Option<&Quad>, rng: &mut dyn rand::RngCore) {
        self.next = corners.map(|c| {
            let mut c = *c;
            for corner in c.iter_mut() {
                for v in corner.iter_mut() {
                    *v += self.sigma_px * rng.sample::<f64, _>(StandardNormal);
                }
            }
            c
        });
    }

    fn detect_into(
        &mut self,
        _img: &GrayView,
        _roi: Option<Roi>,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        self.emit(out);
        Ok(())
    }

    fn detect_window(
        &mut self,
        _win: &WindowView,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        self.emit(out);
        Ok(())
    }

    fn detect_fallback(
        &mut self,
        _img: &GrayView,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        self.emit(out);
        Ok(())
    }

    fn stats(&self) -> DetectStats {
        self.stats
    }

    fn check_input(&self, _width: u32, _height: u32) -> Result<(), DetectError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn square() -> Quad {
        [[90.0, 110.0], [110.0, 110.0], [110.0, 90.0], [90.0, 90.0]]
    }

    #[test]
    fn truth_detector_reports_the_corners_it_is_shown() {
        let mut t = Tracker::new(
            Box::new(TruthDetector::new(7, 0.0, (200, 200), 2.0)),
            7,
            true,
        );
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let img = image::GrayImage::new(1, 1);
        // No pixels read, so no ROI either.
        assert_eq!(
            t.roi(|| Some(Roi::full(10, 10))),
            None,
            "truth reads no pixels"
        );
        t.observe_truth(Some(&square()), &mut rng);
        let d = t
            .track(&GrayView::from_gray(&img), None)
            .unwrap()
            .expect("shown");
        assert_eq!(d.center, [100.0, 100.0]);
        assert_eq!(d.size_px, 20.0);
        // Nothing shown: nothing found, and the last frame's corners are not reused.
        t.observe_truth(None, &mut rng);
        assert!(t.track(&GrayView::from_gray(&img), None).unwrap().is_none());
        assert!(t.track(&GrayView::from_gray(&img), None).unwrap().is_none());
        assert_eq!((t.stats().frames, t.stats().detected), (3, 1));
        assert_eq!(t.stats().ids_seen, vec![7]);
    }

    #[test]
    fn other_ids_are_seen_but_not_tracked() {
        let mut t = Tracker::new(
            Box::new(TruthDetector::new(3, 0.0, (200, 200), 2.0)),
            4,
            false,
        );
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let img = image::GrayImage::new(1, 1);
        t.observe_truth(Some(&square()), &mut rng);
        assert!(t.track(&GrayView::from_gray(&img), None).unwrap().is_none());
        assert_eq!(t.stats().ids_seen, vec![3]);
        assert_eq!(t.stats().detected, 0);
    }
}
