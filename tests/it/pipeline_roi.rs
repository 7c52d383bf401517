//! ROI from a predicted tag centre, its pixel covariance and the tag size.

use proptest::prelude::*;
use tagloop::pipeline::roi::{ROI_N_SIGMA, ROI_SIZE_MARGIN};
use tagloop::pipeline::{roi_from_prediction, Roi, RoiError, RoiStats};

const W: u32 = 640;
const H: u32 = 480;

#[test]
fn centred_prediction_gives_symmetric_box() {
    // sigma = 2 px each way, tag 20 px: half-size = 3 * 2 + 1 * 20 = 26 px around (320, 240).
    let roi =
        roi_from_prediction([320.0, 240.0], [[4.0, 0.0], [0.0, 4.0]], 20.0, W, H).expect("inside");
    assert_eq!(
        roi,
        Roi {
            x: 294,
            y: 214,
            width: 53,
            height: 53
        }
    );
    assert!(roi.contains(320.0 - 26.0, 240.0 + 26.0));
    assert!(!roi.contains(320.0 - 27.0, 240.0));
}

#[test]
fn anisotropic_covariance_stretches_the_box() {
    let roi =
        roi_from_prediction([320.0, 240.0], [[100.0, 0.0], [0.0, 1.0]], 0.0, W, H).expect("inside");
    // 3 * 10 = 30 px in x, 3 * 1 = 3 px in y.
    assert_eq!((roi.x, roi.width), (290, 61));
    assert_eq!((roi.y, roi.height), (237, 7));
}

#[test]
fn box_is_clamped_to_the_image() {
    let roi = roi_from_prediction([2.0, 470.0], [[25.0, 0.0], [0.0, 25.0]], 10.0, W, H)
        .expect("partly inside");
    assert_eq!(roi.x, 0);
    assert_eq!(roi.y + roi.height, H);
    assert_eq!(roi.width, 28); // pixels 0 ..= round(2 + 15 + 10) = 27
                               // A prediction so uncertain that the box covers everything is the full frame.
    let full =
        roi_from_prediction([320.0, 240.0], [[1e8, 0.0], [0.0, 1e8]], 10.0, W, H).expect("inside");
    assert_eq!(full, Roi::full(W, H));
}

#[test]
fn bad_inputs_are_errors_not_boxes() {
    let id = [[1.0, 0.0], [0.0, 1.0]];
    assert_eq!(
        roi_from_prediction([f64::NAN, 0.0], id, 10.0, W, H),
        Err(RoiError::NotFinite)
    );
    assert_eq!(
        roi_from_prediction([0.0, 0.0], [[f64::INFINITY, 0.0], [0.0, 1.0]], 10.0, W, H),
        Err(RoiError::NotFinite)
    );
    assert_eq!(
        roi_from_prediction([0.0, 0.0], [[-1.0, 0.0], [0.0, 1.0]], 10.0, W, H),
        Err(RoiError::BadCovariance)
    );
    // |correlation| > 1.
    assert_eq!(
        roi_from_prediction([0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]], 10.0, W, H),
        Err(RoiError::BadCovariance)
    );
    assert_eq!(
        roi_from_prediction([0.0, 0.0], id, -1.0, W, H),
        Err(RoiError::NegativeSize)
    );
    assert_eq!(
        roi_from_prediction([0.0, 0.0], id, 1.0, 0, H),
        Err(RoiError::EmptyImage)
    );
    assert_eq!(
        roi_from_prediction([-100.0, 240.0], id, 10.0, W, H),
        Err(RoiError::OutsideImage)
    );
    assert_eq!(
        roi_from_prediction([320.0, 900.0], id, 10.0, W, H),
        Err(RoiError::OutsideImage)
    );
}

#[test]
fn hit_rate_counts_roi_searches_only() {
    let mut s = RoiStats::default();
    assert_eq!(s.hit_rate(), None);
    s.record_full();
    s.record_roi(true);
    s.record_roi(true);
    s.record_roi(false);
    s.record_full();
    assert_eq!(s.full_searches, 2);
    assert_eq!(s.hit_rate(), Some(2.0 / 3.0));
}

proptest! {
    /// Every point of the 3-sigma ellipse, with the tag's extent around it, is inside the
    /// ROI (where inside the image), and the box is tight: its edges are within one pixel of
    /// the ellipse's extreme points plus margin.
    #[test]
    fn roi_covers_the_ellipse_and_is_tight(
        cx in 0.0f64..640.0, cy in 0.0f64..480.0,
        l11 in 0.1f64..20.0, l22 in 0.1f64..20.0, l21 in -20.0f64..20.0,
        size in 0.0f64..60.0,
    ) {
        // P = L L^T is positive definite for any lower-triangular L with positive diagonal.
        let p = [[l11 * l11, l11 * l21], [l11 * l21, l21 * l21 + l22 * l22]];
        let roi = roi_from_prediction([cx, cy], p, size, W, H).expect("centre inside image");
        let margin = ROI_SIZE_MARGIN * size;
        for k in 0..64 {
            let a = k as f64 / 64.0 * std::f64::consts::TAU;
            // Ellipse boundary: c + n L [cos a, sin a].
            let ex = ROI_N_SIGMA * (l11 * a.cos());
            let ey = ROI_N_SIGMA * (l21 * a.cos() + l22 * a.sin());
            for (mx, my) in [(margin, 0.0), (-margin, 0.0), (0.0, margin), (0.0, -margin)] {
                let (u, v) = (cx + ex + mx, cy + ey + my);
                let inside_image = u >= -0.5 && u <= W as f64 - 0.5 && v >= -0.5 && v <= H as f64 - 0.5;
                if inside_image {
                    prop_assert!(roi.contains(u, v), "({u}, {v}) not in {roi:?}");
                }
            }
        }
        let half_w = ROI_N_SIGMA * p[0][0].sqrt() + margin;
        let right_edge = f64::from(roi.x + roi.width) - 0.5;
        if cx + half_w < W as f64 - 1.0 {
            prop_assert!(right_edge <= cx + half_w + 1.0, "box too wide: {roi:?}");
        }
    }
}
