//! OpenCV 4.6 aruco backend (`DICT_APRILTAG_*`, the pre-4.7 API:
//! `DetectorParameters::create` + `aruco::detect_markers`).
//!
//! Per frame the caller's pixels are wrapped in a `Mat` header (no copy; a ROI keeps the full
//! stride), and the output vectors (`corners`, `ids`, `rejected`) are reused. aruco reports
//! corners clockwise as displayed starting at its marker's top-left, which for the AprilTag
//! dictionaries is the AprilTag tag's bottom-right; they are reordered into the AprilTag
//! library's order (bottom-left, bottom-right, top-right, top-left).
//!
//! Corner refinement: aruco runs with `CORNER_REFINE_NONE` (integer contour corners)
//! except for `apriltag`, and the corners are refined here per detection: `edges` (default)
//! fits lines to the border's four edges ([`super::refine`]); `subpix` runs `cornerSubPix` with
//! a half-window of `refine_win_cells` of the tag's cell size. A refinement that fails (weak
//! edge, a corner that stalls on its start or jumps) keeps the contour corners and is counted
//! ([`super::DetectStats::refine_fallbacks`]). aruco's own refinement is not used: its fixed
//! `cornerRefinementWinSize` covers a whole cell of a 30-60 px tag and puts corners 1-1.5 px off.
//!
//! Rescue: aruco decodes candidates from their integer contour corners, which on tags with
//! 2-3 px cells puts its sampling grid a third of a cell off, so it rejects most tags under
//! ~25 px on real photos. Rejected candidates (not on a found tag, with a dark border against
//! a light ring) are refined and decoded again with aruco's own dictionary and error
//! correction (`rescue_rejected`).
//!
//! aruco's contour-based candidate search needs a quiet zone wider than the tag image's
//! one-cell white ring to keep near-axis-aligned tags with the default
//! `min_marker_distance_rate` (its too-close-candidates filter keeps the plate's outline); the
//! shipped 0.01 keeps both quads, and the detector keeps one detection per tag (the better
//! margin, [`super::keep_best_per_tag`]). aruco has no decision margin; its stand-in here is
//! the border contrast: the mean grey level of the quiet ring just outside the black border
//! minus that of the black border cells, sampled at twelve points through the quad's
//! homography.

use super::refine::{self, bilinear, EdgeRefineParams};
use super::synth::{self, TAG_CORNERS};
use super::{Backend, CornerRefinement, DetectError, GrayView, OpenCvSettings, RawDetection};
use opencv::core::{self, Mat, Point2f, Ptr, Vector};
use opencv::prelude::*;
use opencv::{aruco, imgproc, Error as CvError};

/// A tag id with its corners.
type IdQuad = (u32, [[f64; 2]; 4]);

/// Least border-to-ring contrast (grey levels) of a rescued candidate.
const RESCUE_MIN_CONTRAST: f64 = 30.0;

fn cv_err(e: CvError) -> DetectError {
    DetectError::Backend {
        backend: "opencv",
        message: e.to_string(),
    }
}

/// The aruco detector with its dictionary, parameters and reused output buffers.
pub struct OpenCvAruco {
    dictionary: Ptr<aruco::Dictionary>,
    params: Ptr<aruco::DetectorParameters>,
    offset_px: f64,
    /// `minMarkerPerimeterRate` for the full frame.
    min_perimeter_rate: f64,
    /// Black border cells per side (`width_at_border` of the family).
    width_at_border: f64,
    corners: Vector<Vector<Point2f>>,
    ids: Vector<i32>,
    rejected: Vector<Vector<Point2f>>,
    /// Refinement done here per detection (aruco itself runs `CORNER_REFINE_NONE` then).
    refine: CornerRefinement,
    edge_params: EdgeRefineParams,
    /// `cornerSubPix` half-window: this fraction of the tag's cell size, at most `win_max_px`.
    win_cells: f64,
    win_max_px: f64,
    /// Detections whose refinement failed and which kept their unrefined (contour) corners.
    refine_fallbacks: u64,
    subpix_buf: Vector<Point2f>,
    /// Decode aruco's rejected candidates again from edge-refined corners.
    rescue: bool,
    rescued: u64,
    /// Offset applied to rescued (edge-refined) corners.
    offset_edges_px: f64,
    /// Rejected candidates of the current frame (reused).
    rejected_quads: Vec<[[f64; 2]; 4]>,
}

// SAFETY: the OpenCV objects are owned exclusively by this value and used only through
// `&mut self`; OpenCV's aruco objects carry no thread affinity.
unsafe impl Send for OpenCvAruco {}

impl OpenCvAruco {
    /// The aruco detector for `family` (`tag36h11`, `tag25h9` or `tag16h5`) with settings `s`.
    pub fn new(family: &str, s: &OpenCvSettings) -> Result<Self, DetectError> {
        use aruco::PREDEFINED_DICTIONARY_NAME as D;
        let (dict, wb) = match family {
            "tag36h11" => (D::DICT_APRILTAG_36h11, 8.0),
            "tag25h9" => (D::DICT_APRILTAG_25h9, 7.0),
            "tag16h5" => (D::DICT_APRILTAG_16h5, 6.0),
            other => {
                return Err(DetectError::UnknownFamily {
                    family: other.to_string(),
                    backend: "opencv",
                    known: super::FAMILIES.join(", "),
                })
            }
        };
        let dictionary = aruco::get_predefined_dictionary(dict).map_err(cv_err)?;
        let params = aruco::DetectorParameters::create().map_err(cv_err)?;
        let mut me = Self {
            dictionary,
            params,
            offset_px: 0.0,
            min_perimeter_rate: s.min_marker_perimeter_rate,
            width_at_border: wb,
            corners: Vector::new(),
            ids: Vector::new(),
            rejected: Vector::new(),
            refine: s.corner_refinement,
            edge_params: EdgeRefineParams {
                width_at_border: wb,
                ..EdgeRefineParams::default()
            },
            win_cells: s.refine_win_cells,
            win_max_px: s.refine_win_px as f64,
            refine_fallbacks: 0,
            subpix_buf: Vector::with_capacity(4),
            rescue: s.rescue_rejected,
            rescued: 0,
            offset_edges_px: s.offset_edges_px,
            rejected_quads: Vec::new(),
        };
        me.configure(s)?;
        Ok(me)
    }

    /// aruco's parameters, for settings `models/detector.toml` does not carry (experiments).
    pub fn aruco_params_mut(&mut self) -> &mut Ptr<aruco::DetectorParameters> {
        &mut self.params
    }

    /// The `edges` refinement's parameters (experiments).
    pub fn edge_params_mut(&mut self) -> &mut EdgeRefineParams {
        &mut self.edge_params
    }

    /// Applies the refinement settings.
    pub(crate) fn configure(&mut self, s: &OpenCvSettings) -> Result<(), DetectError> {
        // `subpix` and `edges` refine here, per detection, from aruco's contour corners:
        // aruco's own CORNER_REFINE_SUBPIX uses one window for every tag (too large for small
        // tags, whose corners it then drags onto the data cells or leaves on integers).
        let method = match s.corner_refinement {
            CornerRefinement::Apriltag => aruco::CornerRefineMethod::CORNER_REFINE_APRILTAG,
            _ => aruco::CornerRefineMethod::CORNER_REFINE_NONE,
        };
        self.params.set_corner_refinement_method(method as i32);
        self.refine = s.corner_refinement;
        self.rescue = s.rescue_rejected;
        self.win_cells = s.refine_win_cells;
        self.win_max_px = s.refine_win_px as f64;
        self.params
            .set_min_marker_distance_rate(s.min_marker_distance_rate);
        self.params
            .set_min_marker_perimeter_rate(s.min_marker_perimeter_rate);
        self.min_perimeter_rate = s.min_marker_perimeter_rate;
        self.offset_px = s.offset_px();
        self.offset_edges_px = s.offset_edges_px;
        let n = if s.nthreads == 0 {
            -1
        } else {
            s.nthreads as i32
        };
        core::set_num_threads(n).map_err(cv_err)?;
        Ok(())
    }

    /// `cornerSubPix` on one detection's corners with a half-window of `win_cells` of its cell
    /// size (at least 1 px, at most `win_max_px`). Returns `false`, keeping the start corners,
    /// when a corner did not move (the iteration stalled on its integer start) or moved further
    /// than half a cell (it slid onto a data cell's corner).
    fn subpix(&mut self, mat: &Mat, corners: &mut [[f64; 2]; 4]) -> Result<bool, DetectError> {
        let cell = refine::cell_px(corners, self.width_at_border);
        let half = (self.win_cells * cell)
            .round()
            .clamp(1.0, self.win_max_px.max(1.0)) as i32;
        self.subpix_buf.clear();
        for c in corners.iter() {
            self.subpix_buf.push(Point2f::new(c[0] as f32, c[1] as f32));
        }
        let criteria = core::TermCriteria::new(
            core::TermCriteria_Type::COUNT as i32 + core::TermCriteria_Type::EPS as i32,
            30,
            0.01,
        )
        .map_err(cv_err)?;
        imgproc::corner_sub_pix(
            mat,
            &mut self.subpix_buf,
            core::Size::new(half, half),
            core::Size::new(-1, -1),
            criteria,
        )
        .map_err(cv_err)?;
        let mut refined = *corners;
        for (r, q) in refined.iter_mut().zip(self.subpix_buf.iter()) {
            *r = [q.x as f64, q.y as f64];
        }
        let ok = refined.iter().zip(corners.iter()).all(|(r, s)| {
            let d = (r[0] - s[0]).hypot(r[1] - s[1]);
            d.is_finite() && d > 1e-3 && d <= 0.5 * cell.max(2.0)
        });
        if ok {
            *corners = refined;
        }
        Ok(ok)
    }

    /// Second chance for a candidate aruco rejected (`quad` in aruco's order, clockwise as
    /// displayed from its marker's top-left): aruco decodes from the integer contour corners,
    /// which on tags of 2-3 px cells put the sampling grid a third of a cell off; here the
    /// corners are refined first ([`refine::refine_quad`]), then the cells are sampled at their
    /// centres through the quad's homography and identified with aruco's own dictionary and
    /// error-correction rate. Returns the tag's id and its corners in aruco's order (rotated to
    /// the marker's top-left), or `None`.
    fn rescue_candidate(
        &mut self,
        img: &GrayView,
        quad: [[f64; 2]; 4],
    ) -> Result<Option<IdQuad>, DetectError> {
        let mut q = quad;
        // aruco's candidates are clockwise as displayed (positive shoelace area, y down);
        // mirrored bits would never decode, so make sure.
        if super::quad_area(&q) < 0.0 {
            q.swap(1, 3);
        }
        // Cheap screen before the refinement: a tag's dark border against its light ring
        // shows even through corners a pixel off (the photos' tags: 40-200 grey levels).
        if self.contrast(img, &[q[1], q[0], q[3], q[2]]) < RESCUE_MIN_CONTRAST / 2.0 {
            return Ok(None);
        }
        let Ok(q) = refine::refine_quad(img, &q, &self.edge_params) else {
            return Ok(None);
        };
        const UNIT: [[f64; 2]; 4] = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let Some(h) = synth::homography(&UNIT, &q) else {
            return Ok(None);
        };
        let n = self.width_at_border as i32;
        // Grey level at the centre of cell (row, col) of the marker with its white ring
        // (rows and columns -1 and n are the quiet zone): mean of four points +-0.2 cell.
        let cell = |r: i32, c: i32| -> Option<f64> {
            let mut v = 0.0;
            for (dy, dx) in [(-0.2, -0.2), (-0.2, 0.2), (0.2, -0.2), (0.2, 0.2)] {
                let u = (c as f64 + 0.5 + dx) / n as f64;
                let w = (r as f64 + 0.5 + dy) / n as f64;
                v += 0.25 * bilinear(img, synth::apply(&h, [u, w])?)?;
            }
            Some(v)
        };
        let (mut black, mut nb, mut white, mut nw) = (0.0, 0.0, 0.0, 0.0);
        let mut border = Vec::with_capacity(4 * n as usize);
        for r in -1..=n {
            for c in -1..=n {
                let ring = r == -1 || c == -1 || r == n || c == n;
                let edge = r == 0 || c == 0 || r == n - 1 || c == n - 1;
                if ring {
                    let Some(v) = cell(r, c) else { return Ok(None) };
                    white += v;
                    nw += 1.0;
                } else if edge {
                    let Some(v) = cell(r, c) else { return Ok(None) };
                    black += v;
                    nb += 1.0;
                    border.push(v);
                }
            }
        }
        let (black, white) = (black / nb, white / nw);
        // A printed tag's border and quiet zone differ by far more than 30 grey levels (the
        // photos: 100-200); texture that happens to form a quad rarely does.
        if white - black < RESCUE_MIN_CONTRAST {
            return Ok(None);
        }
        let thr = 0.5 * (black + white);
        // At most one border cell may read white (aruco allows 35 %: too lax for candidates
        // it already rejected).
        if border.iter().filter(|&&v| v > thr).count() > 1 {
            return Ok(None);
        }
        let inner = n - 2;
        let mut bits = [0u8; 64];
        for r in 0..inner {
            for c in 0..inner {
                let Some(v) = cell(r + 1, c + 1) else {
                    return Ok(None);
                };
                bits[(r * inner + c) as usize] = u8::from(v > thr);
            }
        }
        let mat = Mat::new_rows_cols_with_data(inner, inner, &bits[..(inner * inner) as usize])
            .map_err(cv_err)?;
        let (mut idx, mut rot) = (-1, 0);
        let rate = self.params.error_correction_rate();
        if !self
            .dictionary
            .identify(&mat, &mut idx, &mut rot, rate)
            .map_err(cv_err)?
            || idx < 0
        {
            return Ok(None);
        }
        // aruco's own correction: corner k = 4 - rotation becomes the first.
        let k = (4 - rot.rem_euclid(4)) as usize;
        let rotated = [q[k % 4], q[(k + 1) % 4], q[(k + 2) % 4], q[(k + 3) % 4]];
        Ok(Some((idx as u32, rotated)))
    }

    /// Border contrast of a quad (AprilTag order, view pixels): outside ring minus black border.
    fn contrast(&self, img: &GrayView, corners: &[[f64; 2]; 4]) -> f64 {
        let Some(h) = synth::homography(&TAG_CORNERS, corners) else {
            return 0.0;
        };
        let cell = 2.0 / self.width_at_border;
        let (inner, outer) = (1.0 - 0.5 * cell, 1.0 + 0.5 * cell);
        let (mut sum_in, mut sum_out, mut n) = (0.0, 0.0, 0.0);
        for &t in &[-0.5, 0.0, 0.5] {
            for side in 0..4 {
                let (pi, po) = match side {
                    0 => ([t, -inner], [t, -outer]),
                    1 => ([inner, t], [outer, t]),
                    2 => ([t, inner], [t, outer]),
                    _ => ([-inner, t], [-outer, t]),
                };
                let (Some(a), Some(b)) = (synth::apply(&h, pi), synth::apply(&h, po)) else {
                    continue;
                };
                let (Some(va), Some(vb)) = (bilinear(img, a), bilinear(img, b)) else {
                    continue;
                };
                sum_in += va;
                sum_out += vb;
                n += 1.0;
            }
        }
        if n > 0.0 {
            (sum_out - sum_in) / n
        } else {
            0.0
        }
    }
}

impl Backend for OpenCvAruco {
    fn name(&self) -> &'static str {
        "opencv"
    }

    /// Detections whose refinement failed: they keep aruco's contour corners, which sit on
    /// integer pixels.
    fn refine_fallbacks(&self) -> u64 {
        self.refine_fallbacks
    }

    fn detect_raw(
        &mut self,
        img: &GrayView,
        full_size: (u32, u32),
        out: &mut Vec<RawDetection>,
    ) -> Result<(), DetectError> {
        // minMarkerPerimeterRate is relative to the input's larger side: keep the full frame's
        // absolute minimum perimeter in a ROI (else every small noise contour of the ROI
        // becomes a candidate and the ROI costs more than its area).
        let scale = full_size.0.max(full_size.1) as f64 / img.width().max(img.height()) as f64;
        let rate = (self.min_perimeter_rate * scale).min(4.0);
        if rate != self.params.min_marker_perimeter_rate() {
            self.params.set_min_marker_perimeter_rate(rate);
        }
        // SAFETY: the header describes `height` rows of `stride` bytes inside the borrowed
        // buffer (checked by GrayView); aruco only reads its input image; the Mat header does
        // not outlive this call.
        let mat = unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                img.height() as i32,
                img.width() as i32,
                core::CV_8UC1,
                img.data().as_ptr() as *mut std::ffi::c_void,
                img.stride() as usize,
            )
        }
        .map_err(cv_err)?;
        aruco::detect_markers(
            &mat,
            &self.dictionary,
            &mut self.corners,
            &mut self.ids,
            &self.params,
            &mut self.rejected,
        )
        .map_err(cv_err)?;
        let off = self.offset_px;
        for i in 0..self.corners.len() {
            let (Ok(quad), Ok(id)) = (self.corners.get(i), self.ids.get(i)) else {
                continue;
            };
            if quad.len() != 4 || id < 0 {
                continue;
            }
            let p = |i: usize| -> [f64; 2] {
                let q = quad.get(i).unwrap_or_default();
                [q.x as f64, q.y as f64]
            };
            // aruco lists its corners clockwise as displayed from its marker's top-left; its
            // DICT_APRILTAG_* codes are the AprilTag library's tag turned by 180 degrees, so
            // aruco's corner 0 is the AprilTag tag's bottom-right (measured on synthetic
            // frames and on the real photos' reference corners): AprilTag order BL, BR, TR,
            // TL = aruco 1, 0, 3, 2.
            let mut corners = [p(1), p(0), p(3), p(2)];
            match self.refine {
                CornerRefinement::Edges => {
                    match refine::refine_quad(img, &corners, &self.edge_params) {
                        Ok(q) => corners = q,
                        Err(_) => self.refine_fallbacks += 1,
                    }
                }
                CornerRefinement::Subpix => {
                    if !self.subpix(&mat, &mut corners)? {
                        self.refine_fallbacks += 1;
                    }
                }
                CornerRefinement::None | CornerRefinement::Apriltag => {}
            }
            for c in &mut corners {
                c[0] += off;
                c[1] += off;
            }
            let margin = self.contrast(img, &corners);
            out.push(RawDetection {
                id: id as u32,
                corners,
                center: None,
                margin,
            });
        }
        if self.rescue {
            let mut quads = std::mem::take(&mut self.rejected_quads);
            quads.clear();
            for quad in self.rejected.iter() {
                if quad.len() == 4 {
                    let p = |i: usize| {
                        let q = quad.get(i).unwrap_or_default();
                        [q.x as f64, q.y as f64]
                    };
                    quads.push([p(0), p(1), p(2), p(3)]);
                }
            }
            let accepted = out.len();
            for quad in &quads {
                // Skip candidates on a tag already found (its outline, its inner contour):
                // the costly part of the rescue is the refinement, and most candidates are
                // those.
                let c = super::diagonal_intersection(quad).unwrap_or(quad[0]);
                let size = super::quad_area(quad).abs().sqrt();
                let on_found = out[..accepted].iter().any(|d| {
                    let m = super::diagonal_intersection(&d.corners).unwrap_or(d.corners[0]);
                    let ds = super::quad_area(&d.corners).abs().sqrt();
                    (m[0] - c[0]).hypot(m[1] - c[1]) < 0.5 * ds.max(size)
                });
                if on_found {
                    continue;
                }
                if let Some((id, q)) = self.rescue_candidate(img, *quad)? {
                    self.rescued += 1;
                    // Same reordering as above; the refined corners are kept whatever the
                    // refinement mode (they are what decoded).
                    let mut corners = [q[1], q[0], q[3], q[2]];
                    for c in &mut corners {
                        c[0] += self.offset_edges_px;
                        c[1] += self.offset_edges_px;
                    }
                    let margin = self.contrast(img, &corners);
                    out.push(RawDetection {
                        id,
                        corners,
                        center: None,
                        margin,
                    });
                }
            }
            self.rejected_quads = quads;
        }
        Ok(())
    }
}
