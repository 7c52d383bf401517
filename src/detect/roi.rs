//! ROI tracking: the estimator's predicted tag centre and its pixel covariance choose the
//! detector's region of interest for the next frame; a miss falls back to the full frame.
//!
//! The search box is the axis-aligned bounding box of the `n_sigma` ellipse of the predicted
//! centre, grown by a margin proportional to the tag's expected size (the whole tag, not
//! just its centre, must fall inside, plus its white quiet zone).

use serde::{Deserialize, Serialize};

/// Default ellipse size: 3 sigma holds the true centre with probability 1 - exp(-9/2) =
/// 98.9 % for a 2-D Gaussian.
pub const ROI_N_SIGMA: f64 = 3.0;
/// Default margin in tag sizes added on every side of the ellipse's bounding box. A square
/// tag of pixel size `s` (`eps_s`, the square root of its area) reaches at most `s / sqrt(2)`
/// from its centre at any rotation; one full `s` covers that plus the quiet zone (one cell of
/// eight, `s / 8`, for tag36h11) with about 17 % to spare for size error.
pub const ROI_SIZE_MARGIN: f64 = 1.0;

/// A rectangle of pixels: columns `x..x + width`, rows `y..y + height`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Roi {
    /// First column, px.
    pub x: u32,
    /// First row, px.
    pub y: u32,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
}

impl Roi {
    /// The square of half-side `half_px` around a predicted centre (OpenCV convention),
    /// clamped to a `width x height` image; `None` when nothing is left or the input is NaN.
    pub fn around(center: [f64; 2], half_px: f64, width: u32, height: u32) -> Option<Roi> {
        if !(center[0].is_finite() && center[1].is_finite() && half_px.is_finite()) {
            return None;
        }
        let x0 = (center[0] - half_px).floor().max(0.0);
        let y0 = (center[1] - half_px).floor().max(0.0);
        let x1 = (center[0] + half_px).ceil().min(width as f64 - 1.0);
        let y1 = (center[1] + half_px).ceil().min(height as f64 - 1.0);
        if x1 < x0 || y1 < y0 {
            return None;
        }
        Some(Roi {
            x: x0 as u32,
            y: y0 as u32,
            width: (x1 - x0) as u32 + 1,
            height: (y1 - y0) as u32 + 1,
        })
    }

    /// Intersection with a `width x height` image; `None` when empty.
    pub fn clamp(&self, width: u32, height: u32) -> Option<Roi> {
        let x1 = self.x.saturating_add(self.width).min(width);
        let y1 = self.y.saturating_add(self.height).min(height);
        (x1 > self.x && y1 > self.y).then(|| Roi {
            x: self.x,
            y: self.y,
            width: x1 - self.x,
            height: y1 - self.y,
        })
    }

    /// The whole image.
    pub fn full(width: u32, height: u32) -> Self {
        Self {
            x: 0,
            y: 0,
            width,
            height,
        }
    }

    /// Number of pixels.
    pub fn area(&self) -> u64 {
        u64::from(self.width) * u64::from(self.height)
    }

    /// Whether the point `(u, v)` (pixels) lies in the rectangle's area.
    pub fn contains(&self, u: f64, v: f64) -> bool {
        let (x0, y0) = (f64::from(self.x) - 0.5, f64::from(self.y) - 0.5);
        u >= x0 && u <= x0 + f64::from(self.width) && v >= y0 && v <= y0 + f64::from(self.height)
    }
}

/// Why no ROI could be formed (the caller then searches the full frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RoiError {
    /// A centre, covariance, size or parameter is NaN or infinite.
    #[error("ROI input is not finite")]
    NotFinite,
    /// The pixel covariance is not positive semi-definite.
    #[error("pixel covariance is not positive semi-definite")]
    BadCovariance,
    /// The tag size, margin or sigma multiple is negative.
    #[error("tag size or margin is negative")]
    NegativeSize,
    /// The image has no pixels.
    #[error("image is empty")]
    EmptyImage,
    /// The predicted region lies wholly outside the image.
    #[error("predicted region lies outside the image")]
    OutsideImage,
}

/// ROI with the default [`ROI_N_SIGMA`] and [`ROI_SIZE_MARGIN`].
pub fn roi_from_prediction(
    center_px: [f64; 2],
    cov_px2: [[f64; 2]; 2],
    tag_size_px: f64,
    image_width: u32,
    image_height: u32,
) -> Result<Roi, RoiError> {
    roi_from_prediction_with(
        center_px,
        cov_px2,
        tag_size_px,
        image_width,
        image_height,
        ROI_N_SIGMA,
        ROI_SIZE_MARGIN,
    )
}

/// The search rectangle for a tag predicted at `center_px` with covariance `cov_px2`
/// (px^2) and expected size `tag_size_px`.
///
/// The ellipse `x^T P^-1 x <= n^2` has axis-aligned half-extents `n sqrt(P_xx)` and
/// `n sqrt(P_yy)` (maximise `e_x^T x` on the ellipse: `x* = n P e_x / sqrt(e_x^T P e_x)`);
/// each side then grows by `size_margin * tag_size_px`. The box is clamped to the image;
/// a box that misses the image entirely is an error.
pub fn roi_from_prediction_with(
    center_px: [f64; 2],
    cov_px2: [[f64; 2]; 2],
    tag_size_px: f64,
    image_width: u32,
    image_height: u32,
    n_sigma: f64,
    size_margin: f64,
) -> Result<Roi, RoiError> {
    let all = [
        center_px[0],
        center_px[1],
        cov_px2[0][0],
        cov_px2[0][1],
        cov_px2[1][0],
        cov_px2[1][1],
        tag_size_px,
        n_sigma,
        size_margin,
    ];
    if all.iter().any(|x| !x.is_finite()) {
        return Err(RoiError::NotFinite);
    }
    if tag_size_px < 0.0 || size_margin < 0.0 || n_sigma < 0.0 {
        return Err(RoiError::NegativeSize);
    }
    let (pxx, pyy) = (cov_px2[0][0], cov_px2[1][1]);
    let pxy = 0.5 * (cov_px2[0][1] + cov_px2[1][0]);
    // PSD: non-negative diagonal and determinant (relative tolerance for round-off).
    let tol = 1e-9 * (pxx.abs() * pyy.abs()).max(f64::MIN_POSITIVE);
    if pxx < 0.0 || pyy < 0.0 || pxx * pyy - pxy * pxy < -tol {
        return Err(RoiError::BadCovariance);
    }
    if image_width == 0 || image_height == 0 {
        return Err(RoiError::EmptyImage);
    }
    let margin = size_margin * tag_size_px;
    let half_w = n_sigma * pxx.sqrt() + margin;
    let half_h = n_sigma * pyy.sqrt() + margin;
    let span = |c: f64, half: f64, n: u32| -> Option<(u32, u32)> {
        // Pixel index i covers [i - 0.5, i + 0.5]: the box [c - half, c + half] touches
        // pixels round(c - half) ..= round(c + half).
        let lo = (c - half + 0.5).floor();
        let hi = (c + half + 0.5).floor();
        let max = f64::from(n - 1);
        if hi < 0.0 || lo > max {
            return None;
        }
        let lo = lo.max(0.0) as u32;
        let hi = hi.min(max) as u32;
        Some((lo, hi - lo + 1))
    };
    let (x0, width) = span(center_px[0], half_w, image_width).ok_or(RoiError::OutsideImage)?;
    let (y0, height) = span(center_px[1], half_h, image_height).ok_or(RoiError::OutsideImage)?;
    Ok(Roi {
        x: x0,
        y: y0,
        width,
        height,
    })
}

/// ROI hit-rate bookkeeping for a detector: a search in an ROI either finds the tag (hit)
/// or misses (then the detector falls back to the full frame).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RoiStats {
    /// Frames searched in an ROI.
    pub roi_searches: u64,
    /// ... of which found the tag.
    pub roi_hits: u64,
    /// Frames searched in full (no prediction, or fallback after a miss).
    pub full_searches: u64,
}

impl RoiStats {
    /// Counts a frame searched in an ROI, and whether it found the tag.
    pub fn record_roi(&mut self, hit: bool) {
        self.roi_searches += 1;
        if hit {
            self.roi_hits += 1;
        }
    }

    /// Counts a frame searched in full.
    pub fn record_full(&mut self) {
        self.full_searches += 1;
    }

    /// `roi_hits / roi_searches`, `None` before any ROI search.
    pub fn hit_rate(&self) -> Option<f64> {
        (self.roi_searches > 0).then(|| self.roi_hits as f64 / self.roi_searches as f64)
    }
}
