//! The tracking stage: a detector, the tracked tag's id, the ROI policy and the statistics,
//! one implementation that the closed-loop sim, the pipeline's detect stage and `eval` all
//! run.
//!
//! Consumes a frame (a whole image, or only the ROI's pixels with a full-frame fallback) and
//! the search window the filter predicts ([`crate::estimate::Ekf::predicted_roi`]); produces
//! the tracked tag's [`Detection`] (`None` when it is not found) and keeps the counters:
//! frames, detections, ROI searches and hits, every tag id seen.
//!
//! A tracker that knows the plate's tags ([`Tracker::with_plate`], e.g. a small tag nested
//! in the centre of the big one for the last metre of a landing) follows one of them, chosen
//! by apparent size with hysteresis ([`TagSwitch`]), and reports the other plate tags it saw
//! in the same frame ([`Tracker::companions`]) so that the filter fuses them as one set.
//!
//! The `truth` detector ([`TruthDetector`]) is a [`Detector`] too: it reports the renderer's
//! projected corners with Gaussian pixel noise instead of searching pixels, so a run without
//! rendering goes through the same stage.

use super::{DetectError, DetectStats, Detection, Detector, GrayView, Roi, RoiStats, WindowView};
use crate::camera::PlateTag;
use crate::pixels::Quad;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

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

/// When a plate-aware tracker changes tag. Sizes are *main-tag-equivalent* `eps_s`: a tag's
/// pixel size times `main size / its size`, i.e. the pixel size the plate's largest tag has
/// (or would have) at the same height, so one pair of numbers serves any set of tags.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TagSwitch {
    /// Hand over to the next smaller tag (when it is detected) once the active tag's
    /// equivalent `eps_s` exceeds this, px, or the active tag touches the border or is lost.
    pub down_above_px: f64,
    /// Hand back to the next larger tag (when it is detected clear of the border and below
    /// `down_above_px`) once the active tag's equivalent `eps_s` falls below this, px, or the
    /// active tag is lost.
    pub up_below_px: f64,
}

impl TagSwitch {
    /// For the 640 x 480, f ~ 378 px camera and `models/target-landing.toml` (0.4 m tag with
    /// a 0.4/7 m one nested): the big tag is left at 200 px (0.76 m above the plate, where it
    /// spans 42 % of the image height, so a 0.2 m offset already reaches the border; the
    /// small tag is 29 px there, ~3.6 px per cell), and taken back below 140 px (1.08 m; the
    /// small tag 20 px). The 60 px band is ~30 % of the height: a descent at 0.3 m/s takes
    /// ~1 s to cross it, far beyond the pixel noise of `eps_s` (< 1 px).
    pub const LANDING: Self = Self {
        down_above_px: 200.0,
        up_below_px: 140.0,
    };

    /// Checks both thresholds are positive and `up_below_px < down_above_px`.
    pub fn validate(&self) -> Result<(), crate::params::FieldError> {
        crate::params::positive("up_below_px", self.up_below_px)?;
        crate::params::positive("down_above_px", self.down_above_px)?;
        if self.up_below_px >= self.down_above_px {
            return Err(crate::params::FieldError::new(
                "up_below_px",
                format!(
                    "must be < down_above_px = {} (the hysteresis band), got {}",
                    self.down_above_px, self.up_below_px
                ),
            ));
        }
        Ok(())
    }
}

/// The plate's tags as a [`Tracker`] follows them: largest first, the active one's index.
#[derive(Debug, Clone)]
struct Plate {
    tags: Vec<PlateTag>,
    switch: TagSwitch,
    active: usize,
    /// Equivalent size of the active tag in the last frame it was seen, px.
    last_equiv_px: f64,
    companions: Vec<Detection>,
    switches: u64,
}

impl Plate {
    fn equiv_px(&self, d: &Detection, i: usize) -> f64 {
        d.size_px * self.tags[0].size_m / self.tags[i].size_m
    }

    fn find<'a>(&self, dets: &'a [Detection], i: usize) -> Option<&'a Detection> {
        select(dets, self.tags[i].id)
    }

    /// The hysteresis: returns the new active index.
    fn choose(&self, dets: &[Detection]) -> usize {
        let sw = &self.switch;
        let n = self.tags.len();
        let mut a = self.active;
        // Too big (or cut by the border, or lost): down to a smaller tag that is seen.
        while a + 1 < n {
            let leave = self
                .find(dets, a)
                .is_none_or(|d| d.border || self.equiv_px(d, a) > sw.down_above_px);
            if leave && self.find(dets, a + 1).is_some() {
                a += 1;
            } else {
                break;
            }
        }
        if a != self.active {
            return a;
        }
        // Small enough (or lost): back up to a larger tag seen whole and not too big.
        while a > 0 {
            let leave = self
                .find(dets, a)
                .is_none_or(|d| self.equiv_px(d, a) < sw.up_below_px);
            let larger_ok = self
                .find(dets, a - 1)
                .is_some_and(|d| !d.border && self.equiv_px(d, a - 1) <= sw.down_above_px);
            if leave && larger_ok {
                a -= 1;
            } else {
                break;
            }
        }
        a
    }
}

/// A detector following one tag (or, with [`Tracker::with_plate`], one of the plate's tags
/// at a time).
pub struct Tracker {
    detector: Box<dyn Detector>,
    tag_id: u32,
    use_roi: bool,
    detections: Vec<Detection>,
    stats: TrackStats,
    plate: Option<Plate>,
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
            plate: None,
        }
    }

    /// Follows the plate's `tags` (any order; at least one), switching between them by
    /// apparent size as `switch` says; starts on the largest. Each returned detection
    /// carries its [`PlateTag`].
    pub fn with_plate(mut self, tags: &[PlateTag], switch: TagSwitch) -> Self {
        let mut tags = tags.to_vec();
        // Stable: equal sizes keep the plate's order.
        tags.sort_by(|a, b| b.size_m.total_cmp(&a.size_m));
        if let Some(t) = tags.first() {
            self.tag_id = t.id;
            self.plate = Some(Plate {
                tags,
                switch,
                active: 0,
                last_equiv_px: f64::NAN,
                companions: Vec::with_capacity(4),
                switches: 0,
            });
        }
        self
    }

    /// The tag followed now (`None` without [`Tracker::with_plate`]).
    pub fn active_tag(&self) -> Option<PlateTag> {
        self.plate.as_ref().map(|p| p.tags[p.active])
    }

    /// The other plate tags found in the last frame (with their [`PlateTag`]), to fuse with
    /// the tracked one as one measurement set; empty without [`Tracker::with_plate`].
    pub fn companions(&self) -> &[Detection] {
        self.plate.as_ref().map_or(&[], |p| &p.companions[..])
    }

    /// How many times the followed tag changed.
    pub fn tag_switches(&self) -> u64 {
        self.plate.as_ref().map_or(0, |p| p.switches)
    }

    /// The search window: `predicted(tag)` is the window around one tag (`None`: the
    /// filter's main tag). Without a plate it is [`Tracker::roi`] of the main tag's window;
    /// with one, the active tag's window, joined, while the active tag is small enough to
    /// hand back (equivalent size below `down_above_px`), with the next larger tag's, so that
    /// the switch back can see it.
    pub fn plate_roi(&self, predicted: impl Fn(Option<&PlateTag>) -> Option<Roi>) -> Option<Roi> {
        let Some(p) = &self.plate else {
            return self.roi(|| predicted(None));
        };
        self.roi(|| {
            let own = predicted(Some(&p.tags[p.active]))?;
            // Not seen yet (NaN) counts as small enough.
            let back = p.active > 0
                && (p.last_equiv_px.is_nan() || p.last_equiv_px <= p.switch.down_above_px);
            if !back {
                return Some(own);
            }
            // The larger tag not predictable inside the image: search everything (`None`).
            predicted(Some(&p.tags[p.active - 1])).map(|r| union(own, r))
        })
    }

    /// The `truth` detector's corners of every visible plate tag for the next frame;
    /// ignored by a pixel detector.
    pub fn observe_truth_tags(&mut self, tags: &[(u32, Quad)], rng: &mut dyn rand::RngCore) {
        self.detector.observe_truth_tags(tags, rng);
    }

    /// The detector in use.
    pub fn detector(&self) -> &dyn Detector {
        self.detector.as_ref()
    }

    /// The detector in use, mutably.
    pub fn detector_mut(&mut self) -> &mut dyn Detector {
        self.detector.as_mut()
    }

    /// Id of the tag being followed (with a plate, the active tag's).
    pub fn tag_id(&self) -> u32 {
        self.tag_id
    }

    /// The tracker's counters.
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
        let found = match &mut self.plate {
            None => select(&self.detections, self.tag_id).cloned(),
            Some(p) => {
                let a = p.choose(&self.detections);
                if a != p.active {
                    p.switches += 1;
                    p.active = a;
                }
                self.tag_id = p.tags[a].id;
                p.companions.clear();
                for (i, t) in p.tags.iter().enumerate() {
                    if let Some(d) = select(&self.detections, t.id).filter(|_| i != a) {
                        p.companions.push(Detection {
                            tag: Some(*t),
                            ..d.clone()
                        });
                    }
                }
                let found = select(&self.detections, p.tags[a].id).map(|d| Detection {
                    tag: Some(p.tags[a]),
                    ..d.clone()
                });
                if let Some(d) = &found {
                    p.last_equiv_px = p.equiv_px(d, a);
                }
                found
            }
        };
        self.stats.detected += u64::from(found.is_some());
        found
    }
}

/// The smallest window holding both.
fn union(a: Roi, b: Roi) -> Roi {
    let (x0, y0) = (a.x.min(b.x), a.y.min(b.y));
    let x1 = (a.x + a.width).max(b.x + b.width);
    let y1 = (a.y + a.height).max(b.y + b.height);
    Roi {
        x: x0,
        y: y0,
        width: x1 - x0,
        height: y1 - y0,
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
    next: Vec<(u32, Quad)>,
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
            next: Vec::with_capacity(4),
            stats: DetectStats::default(),
        }
    }

    fn emit(&mut self, out: &mut Vec<Detection>) {
        out.clear();
        self.stats.frames += 1;
        for (id, c) in self.next.drain(..) {
            out.push(Detection::from_corners(
                id,
                c,
                None,
                f64::INFINITY,
                self.image_size,
                self.border_px,
            ));
        }
    }

    fn noisy(&self, c: &Quad, rng: &mut dyn rand::RngCore) -> Quad {
        let mut c = *c;
        for corner in c.iter_mut() {
            for v in corner.iter_mut() {
                *v += self.sigma_px * rng.sample::<f64, _>(StandardNormal);
            }
        }
        c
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
        self.next.clear();
        if let Some(c) = corners {
            let c = self.noisy(c, rng);
            self.next.push((self.tag_id, c));
        }
    }

    fn observe_truth_tags(&mut self, tags: &[(u32, Quad)], rng: &mut dyn rand::RngCore) {
        self.next.clear();
        for (id, c) in tags {
            let c = self.noisy(c, rng);
            self.next.push((*id, c));
        }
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

    fn square_at(c: [f64; 2], side: f64) -> Quad {
        let h = 0.5 * side;
        [
            [c[0] - h, c[1] + h],
            [c[0] + h, c[1] + h],
            [c[0] + h, c[1] - h],
            [c[0] - h, c[1] - h],
        ]
    }

    /// The landing pad's two tags seen concentrically with the big one at `big_px` (the small
    /// one 1/7 of it); tags larger than the 480 px image are cut off (not shown).
    fn show(t: &mut Tracker, big_px: f64, rng: &mut rand_chacha::ChaCha8Rng) -> Option<Detection> {
        let c = [320.0, 240.0];
        let mut tags = Vec::new();
        if big_px < 470.0 {
            tags.push((48, square_at(c, big_px)));
        }
        tags.push((1, square_at(c, big_px / 7.0)));
        t.observe_truth_tags(&tags, rng);
        let img = image::GrayImage::new(1, 1);
        t.track(&GrayView::from_gray(&img), None).unwrap()
    }

    fn pad() -> [PlateTag; 2] {
        [
            PlateTag {
                id: 1,
                size_m: 0.4 / 7.0,
                offset_m: [0.0, 0.0],
            },
            PlateTag {
                id: 48,
                size_m: 0.4,
                offset_m: [0.0, 0.0],
            },
        ]
    }

    #[test]
    fn plate_tracker_switches_by_size_with_hysteresis() {
        let mut t = Tracker::new(
            Box::new(TruthDetector::new(48, 0.0, (640, 480), 1.5)),
            48,
            true,
        )
        .with_plate(&pad(), TagSwitch::LANDING);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        // Starts on the largest tag whatever the order given.
        assert_eq!(t.active_tag().unwrap().id, 48);
        let d = show(&mut t, 150.0, &mut rng).unwrap();
        assert_eq!((d.id, d.tag.unwrap().id), (48, 48));
        assert_eq!(t.companions().len(), 1);
        assert_eq!(t.companions()[0].tag.unwrap().id, 1);
        // Descending: stays on the big tag up to 200 px, then hands over once.
        for px in [180.0, 199.0, 201.0, 230.0, 300.0, 600.0] {
            let d = show(&mut t, px, &mut rng).unwrap();
            assert_eq!(d.id, if px <= 200.0 { 48 } else { 1 }, "{px} px");
        }
        assert_eq!(t.tag_switches(), 1);
        // Climbing back: the band 140..200 keeps the small tag; below 140 back to the big.
        for px in [300.0, 199.0, 160.0, 141.0] {
            assert_eq!(show(&mut t, px, &mut rng).unwrap().id, 1, "{px} px");
        }
        assert_eq!(show(&mut t, 139.0, &mut rng).unwrap().id, 48);
        assert_eq!(t.tag_switches(), 2);
        // Losing the active tag with the other in view switches at once.
        t.observe_truth_tags(&[(1, square_at([320.0, 240.0], 20.0))], &mut rng);
        let img = image::GrayImage::new(1, 1);
        let d = t.track(&GrayView::from_gray(&img), None).unwrap().unwrap();
        assert_eq!(d.id, 1);
        assert!(t.companions().is_empty());
    }

    #[test]
    fn plate_roi_joins_the_larger_tag_while_a_switch_back_is_possible() {
        let mut t = Tracker::new(
            Box::new(TruthDetector::new(48, 0.0, (640, 480), 1.5)),
            48,
            true,
        )
        .with_plate(&pad(), TagSwitch::LANDING);
        let small = Roi {
            x: 300,
            y: 220,
            width: 40,
            height: 40,
        };
        let big = Roi {
            x: 100,
            y: 50,
            width: 300,
            height: 300,
        };
        let pred = |tag: Option<&PlateTag>| {
            let tag = tag.expect("a plate tracker asks for plate tags only");
            Some(if tag.id == 1 { small } else { big })
        };
        // The truth detector reads no pixels: no ROI at all.
        assert_eq!(t.plate_roi(pred), None);
        // A pixel detector: exercise the policy with the plate state directly.
        let p = t.plate.as_mut().unwrap();
        p.active = 1;
        p.last_equiv_px = 250.0;
        t.use_roi = true;
        struct Pixels;
        impl Detector for Pixels {
            fn name(&self) -> &'static str {
                "pixels"
            }
            fn detect_into(
                &mut self,
                _: &GrayView,
                _: Option<Roi>,
                _: &mut Vec<Detection>,
            ) -> Result<(), DetectError> {
                Ok(())
            }
            fn detect_window(
                &mut self,
                _: &WindowView,
                _: &mut Vec<Detection>,
            ) -> Result<(), DetectError> {
                Ok(())
            }
            fn detect_fallback(
                &mut self,
                _: &GrayView,
                _: &mut Vec<Detection>,
            ) -> Result<(), DetectError> {
                Ok(())
            }
            fn stats(&self) -> DetectStats {
                DetectStats::default()
            }
            fn check_input(&self, _: u32, _: u32) -> Result<(), DetectError> {
                Ok(())
            }
        }
        t.detector = Box::new(Pixels);
        // Too big to hand back: the small tag's window only.
        assert_eq!(t.plate_roi(pred), Some(small));
        // Inside the band: joined with the big tag's window.
        t.plate.as_mut().unwrap().last_equiv_px = 180.0;
        assert_eq!(t.plate_roi(pred), Some(big));
        let off = Roi {
            x: 500,
            y: 400,
            width: 20,
            height: 30,
        };
        assert_eq!(
            t.plate_roi(|tag: Option<&PlateTag>| {
                let tag = tag.expect("a plate tracker asks for plate tags only");
                Some(if tag.id == 1 { off } else { big })
            }),
            Some(Roi {
                x: 100,
                y: 50,
                width: 420,
                height: 380
            })
        );
    }
}
