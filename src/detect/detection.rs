//! The [`Detection`] type a detector reports and the geometry it derives from the corners
//! (size, heading, border flag), and the one-detection-per-tag filter over a frame's detections.

use crate::pixels::{self as px, diagonal_intersection, heading_from_corners, quad_mean};
use serde::{Deserialize, Serialize};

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
    /// Which of the plate's tags this is (id, size, offset), set by a
    /// [`Tracker`](super::Tracker) that knows the plate
    /// ([`Tracker::with_plate`](super::Tracker::with_plate)); `None`: the plate's only (main)
    /// tag.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tag: Option<crate::camera::PlateTag>,
}

impl Detection {
    /// Builds a detection from corners (AprilTag order, OpenCV convention, full-frame pixels),
    /// deriving size, heading and the border flag. `center` is the projective centre (the
    /// diagonals' intersection) unless the backend gives one.
    pub(crate) fn from_corners(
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
}
