//! [`TagDetector`], the front end every backend runs behind: ROI search with its full-frame
//! fallback, the margin threshold, conversion to full-frame pixels and border flags.

use super::{
    keep_best_per_tag, Backend, DetectError, DetectStats, Detection, Detector, GrayView,
    RawDetection, Roi, WindowView,
};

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
