//! Edge-based corner refinement for a detected quad (used by the OpenCV backend).
//!
//! Consumes a grey image and a rough quad (corners in the AprilTag library's order, OpenCV's
//! pixel convention, e.g. aruco's integer contour corners) and produces sub-pixel corners: each
//! side of the black border is sampled along its length; at every sample the grey level is read
//! along the side's normal and the dark-to-light step's position is taken as the centroid of the
//! positive directional derivative (the point where the step has risen half-way, for any
//! symmetric blur); a line is fitted through those edge points (total least squares, weighted by
//! the step's contrast) and adjacent lines are intersected. This is the quad fit the AprilTag
//! library's `refine_edges` performs, and unlike a corner-window method (`cornerSubPix`) it
//! needs no window tuned to the tag's cell size, is not pulled by the data cells next to the
//! corner and stays accurate on oblique tags, whose corners are far from right angles.
//!
//! The search along the normal is limited to a fraction of a cell (the tag's cell size in the
//! image is `sqrt(area) / width_at_border`): the black border is one cell thick and the quiet
//! zone one cell wide, so a shorter search cannot reach another edge of the same polarity.

use super::GrayView;

/// Refinement settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeRefineParams {
    /// Black border cells per side of the family (`width_at_border`, 8 for tag36h11).
    pub width_at_border: f64,
    /// Half-length of the normal search as a fraction of the cell size, and its bounds in px:
    /// `search_first_max_px` for the first pass (the start may be a few px off on a blurred
    /// tag), `search_max_px` for the passes re-centred on fitted lines.
    pub search_cells: f64,
    /// Smallest half-length of the normal search, px.
    pub search_min_px: f64,
    /// Largest half-length of the first pass's search, px.
    pub search_first_max_px: f64,
    /// Largest half-length of the later passes' search, px.
    pub search_max_px: f64,
    /// Passes (each re-centres the search on the previous pass's lines).
    pub passes: u32,
    /// Spacing of the samples along a side, px.
    pub sample_step_px: f64,
    /// Samples closer than this to a corner are skipped, px (plus half a pixel).
    pub corner_skip_px: f64,
}

impl Default for EdgeRefineParams {
    fn default() -> Self {
        Self {
            width_at_border: 8.0,
            search_cells: 0.7,
            search_min_px: 1.0,
            search_first_max_px: 8.0,
            search_max_px: 3.0,
            passes: 2,
            sample_step_px: 1.0,
            corner_skip_px: 1.0,
        }
    }
}

/// Why a quad could not be refined (the caller keeps its start corners and counts it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RefineFailure {
    /// Too few edge samples with a dark-to-light step on one side (low contrast, occlusion,
    /// the image edge).
    WeakEdge,
    /// Adjacent side lines (near) parallel, or a result that is not finite.
    Degenerate,
    /// A refined corner moved further than half a cell plus the search range from its start:
    /// the fit locked onto something else.
    Jumped,
}

/// A fitted line: a point on it and its unit direction.
#[derive(Debug, Clone, Copy)]
struct Line {
    p: [f64; 2],
    d: [f64; 2],
}

/// Bilinear sample at `p` (OpenCV convention); `None` outside the pixel centres' hull.
pub fn bilinear(img: &GrayView, p: [f64; 2]) -> Option<f64> {
    if !(p[0].is_finite() && p[1].is_finite()) {
        return None;
    }
    let (x0, y0) = (p[0].floor(), p[1].floor());
    let (fx, fy) = (p[0] - x0, p[1] - y0);
    let (x, y) = (x0 as i64, y0 as i64);
    let g = |dx: i64, dy: i64| img.get(x + dx, y + dy).map(f64::from);
    let (a, b, c, d) = (g(0, 0)?, g(1, 0)?, g(0, 1)?, g(1, 1)?);
    Some((a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy)
}

/// Signed shoelace area (reused: [`super::quad_area`]); the cell size of a quad in px.
pub fn cell_px(quad: &[[f64; 2]; 4], width_at_border: f64) -> f64 {
    super::quad_area(quad).abs().sqrt() / width_at_border
}

/// Most samples per side.
const MAX_SAMPLES: usize = 64;

/// Step of the normal search, px: a quarter pixel, as fine as bilinear sampling resolves.
const STEP_PX: f64 = 0.25;

/// Edge points along the side `a -> b` (the quad's interior on the side `inward`), searched
/// `range` px either side of the line.
fn fit_side(
    img: &GrayView,
    (a, b): ([f64; 2], [f64; 2]),
    inward: [f64; 2],
    range: f64,
    p: &EdgeRefineParams,
) -> Option<Line> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = dx.hypot(dy);
    if len < 2.0 {
        return None;
    }
    let d = [dx / len, dy / len];
    // Outward normal: away from the interior (dark border -> light quiet zone).
    let mut n = [-d[1], d[0]];
    if n[0] * inward[0] + n[1] * inward[1] > 0.0 {
        n = [-n[0], -n[1]];
    }
    // Stay clear of the corners, where the other side's edge enters the normal profile.
    let skip = (p.corner_skip_px + 0.5).min(0.25 * len);
    let usable = len - 2.0 * skip;
    if usable <= 0.0 {
        return None;
    }
    let samples = ((usable / p.sample_step_px).ceil() as usize).clamp(3, MAX_SAMPLES);
    let k = (range / STEP_PX).ceil() as i32;
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    let mut pts = [([0.0; 2], 0.0); MAX_SAMPLES];
    let mut np = 0;
    for s in 0..samples {
        let t = skip + usable * (s as f64 + 0.5) / samples as f64;
        let c = [a[0] + d[0] * t, a[1] + d[1] * t];
        // Centroid of the positive derivative along the outward normal.
        let mut prev = None;
        let (mut w, mut wo) = (0.0, 0.0);
        for j in -k..=k {
            let o = j as f64 * STEP_PX;
            let v = bilinear(img, [c[0] + n[0] * o, c[1] + n[1] * o]);
            let Some(v) = v else {
                prev = None;
                continue;
            };
            if let Some(pv) = prev {
                let g: f64 = v - pv;
                if g > 0.0 {
                    w += g;
                    wo += g * (o - 0.5 * STEP_PX);
                }
            }
            prev = Some(v);
        }
        // A step of less than a few grey levels is noise, not the tag's border.
        if w < 4.0 {
            continue;
        }
        let off = wo / w;
        let q = [c[0] + n[0] * off, c[1] + n[1] * off];
        pts[np] = (q, w);
        np += 1;
        sw += w;
        sx += w * q[0];
        sy += w * q[1];
    }
    if np < 3 || np * 2 < samples {
        return None;
    }
    let m = [sx / sw, sy / sw];
    let (mut cxx, mut cxy, mut cyy) = (0.0, 0.0, 0.0);
    for (q, w) in &pts[..np] {
        let (ex, ey) = (q[0] - m[0], q[1] - m[1]);
        cxx += w * ex * ex;
        cxy += w * ex * ey;
        cyy += w * ey * ey;
    }
    // Principal direction of the weighted scatter.
    let theta = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    let mut dir = [theta.cos(), theta.sin()];
    if dir[0] * d[0] + dir[1] * d[1] < 0.0 {
        dir = [-dir[0], -dir[1]];
    }
    Some(Line { p: m, d: dir })
}

fn intersect(l1: &Line, l2: &Line) -> Option<[f64; 2]> {
    let den = l1.d[0] * l2.d[1] - l1.d[1] * l2.d[0];
    // Sides closer than ~6 degrees to parallel give an ill-conditioned corner.
    if den.abs() < 0.1 {
        return None;
    }
    let (qx, qy) = (l2.p[0] - l1.p[0], l2.p[1] - l1.p[1]);
    let t = (qx * l2.d[1] - qy * l2.d[0]) / den;
    let x = [l1.p[0] + t * l1.d[0], l1.p[1] + t * l1.d[1]];
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// One pass: lines through the four sides of `quad`, intersected.
fn pass(
    img: &GrayView,
    quad: &[[f64; 2]; 4],
    range: f64,
    p: &EdgeRefineParams,
) -> Result<[[f64; 2]; 4], RefineFailure> {
    let m = quad
        .iter()
        .fold([0.0; 2], |s, p| [s[0] + 0.25 * p[0], s[1] + 0.25 * p[1]]);
    let mut lines = [Line {
        p: [0.0; 2],
        d: [0.0; 2],
    }; 4];
    for (i, line) in lines.iter_mut().enumerate() {
        let (a, b) = (quad[i], quad[(i + 1) % 4]);
        let mid = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
        let inward = [m[0] - mid[0], m[1] - mid[1]];
        *line = fit_side(img, (a, b), inward, range, p).ok_or(RefineFailure::WeakEdge)?;
    }
    let mut out = [[0.0; 2]; 4];
    for (i, c) in out.iter_mut().enumerate() {
        // Corner i joins side i-1 (into it) and side i (out of it).
        *c = intersect(&lines[(i + 3) % 4], &lines[i]).ok_or(RefineFailure::Degenerate)?;
    }
    Ok(out)
}

/// Refines `quad` (see the module docs). On failure the caller must keep (and flag) the start.
pub fn refine_quad(
    img: &GrayView,
    quad: &[[f64; 2]; 4],
    p: &EdgeRefineParams,
) -> Result<[[f64; 2]; 4], RefineFailure> {
    let cell = cell_px(quad, p.width_at_border);
    if !cell.is_finite() || cell <= 0.0 {
        return Err(RefineFailure::Degenerate);
    }
    let first = (p.search_cells * cell).clamp(p.search_min_px, p.search_first_max_px);
    let mut q = pass(img, quad, first, p)?;
    let range = (p.search_cells * cell).clamp(p.search_min_px, p.search_max_px);
    for _ in 1..p.passes.max(1) {
        q = pass(img, &q, range, p)?;
    }
    let limit = 0.5 * cell + first;
    for (r, s) in q.iter().zip(quad) {
        if (r[0] - s[0]).hypot(r[1] - s[1]) > limit {
            return Err(RefineFailure::Jumped);
        }
    }
    Ok(q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::synth::{self, Background, SynthFrame};

    /// RMS corner distance, px.
    fn rms(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
        let d = a
            .iter()
            .zip(b)
            .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]));
        crate::stats::rms(d).expect("four corners")
    }

    #[test]
    fn refines_rounded_corners_of_small_oblique_tag() {
        // A 24 px tag (3 px cells) foreshortened by ~50 degrees, start corners rounded to
        // integers (what aruco's contour gives): the fit must land within 0.1 px RMS (area-
        // sampled edges: the step centroid is exact up to bilinear interpolation).
        let truth = [
            [300.3, 262.1],
            [322.9, 258.4],
            [318.2, 243.9],
            [299.1, 246.2],
        ];
        let f = SynthFrame {
            corners: Some(truth),
            background: Background::Flat(128),
            ..SynthFrame::square(640, 480, [0.0, 0.0], 1.0, 0.0)
        };
        let img = synth::render(&f).unwrap();
        let view = GrayView::from_gray(&img);
        let start = truth.map(|p| [p[0].round(), p[1].round()]);
        let q = refine_quad(&view, &start, &EdgeRefineParams::default()).unwrap();
        let e = rms(&q, &truth);
        assert!(
            e < 0.1,
            "corner RMS {e:.3} px (start {:.3})",
            rms(&start, &truth)
        );
    }

    #[test]
    fn flat_image_fails_instead_of_returning_the_start() {
        let img = image::GrayImage::from_pixel(100, 100, image::Luma([128]));
        let view = GrayView::from_gray(&img);
        let start = [[30.0, 70.0], [70.0, 70.0], [70.0, 30.0], [30.0, 30.0]];
        assert_eq!(
            refine_quad(&view, &start, &EdgeRefineParams::default()),
            Err(RefineFailure::WeakEdge)
        );
    }
}
