//! Detector conventions on the detectors' own synthetic frames (`detect::synth`, an area-sampled
//! painter independent of the camera renderer): pixel convention, corner order, heading, size,
//! ROI mapping and fallback, border flag, no false positives on bare texture.

use tagloop::detect::{self, synth, Detection, Detector, DetectorConfig, GrayView, Roi};

fn config() -> DetectorConfig {
    DetectorConfig::embedded().unwrap()
}

fn frame(
    center: [f64; 2],
    size: f64,
    heading: f64,
    seed: u64,
) -> (image::GrayImage, [[f64; 2]; 4]) {
    let mut f = synth::SynthFrame::square(640, 480, center, size, heading);
    f.seed = seed;
    // The project's plate: 0.6 m around a 0.4 m tag (OpenCV's contour search needs more than
    // the tag image's one-cell ring).
    f.plate_scale = 1.5;
    let img = synth::render(&f).unwrap();
    (img, f.corners.unwrap())
}

fn max_corner_err(d: &Detection, truth: &[[f64; 2]; 4]) -> f64 {
    d.corners
        .iter()
        .zip(truth)
        .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt())
        .fold(0.0, f64::max)
}

fn angle_err(a: f64, b: f64) -> f64 {
    tagloop::frames::wrap_angle(a - b).abs()
}

fn backends() -> Vec<&'static str> {
    detect::DETECTORS
        .iter()
        .copied()
        .filter(|n| detect::is_available(n))
        .collect()
}

#[test]
fn apriltag_corners_order_heading_and_size() {
    let mut det = detect::create("apriltag", &config()).unwrap();
    let mut seed = 0;
    for &heading_deg in &[0.0, 30.0, 90.0, 135.0, 180.0, -100.0, -45.0] {
        for &(cx, cy, size) in &[
            (319.5, 239.5, 80.0),
            (150.3, 120.7, 45.0),
            (500.2, 380.9, 120.0),
        ] {
            seed += 1;
            let heading = f64::to_radians(heading_deg);
            let (img, truth) = frame([cx, cy], size, heading, seed);
            let dets = det.detect(&GrayView::from_gray(&img), None).unwrap();
            assert_eq!(dets.len(), 1, "heading {heading_deg}, centre ({cx}, {cy})");
            let d = &dets[0];
            assert_eq!(d.id, 0);
            assert!(!d.border);
            // Area-sampled edges, no blur or noise: the library's edge fit lands within a few
            // hundredths of a pixel; 0.15 px per corner would still reveal a 0.5 px convention
            // slip or a rotated corner order (tens of px).
            let e = max_corner_err(d, &truth);
            assert!(e < 0.15, "heading {heading_deg}: corner error {e:.3} px");
            assert!(
                (d.center[0] - cx).abs() < 0.1 && (d.center[1] - cy).abs() < 0.1,
                "centre {:?} vs ({cx}, {cy})",
                d.center
            );
            assert!(
                (d.size_px / size - 1.0).abs() < 0.005,
                "size {} vs {size}",
                d.size_px
            );
            assert!(
                angle_err(d.heading_rad, heading) < 0.3f64.to_radians(),
                "heading {} vs {heading_deg}",
                d.heading_rad.to_degrees()
            );
        }
    }
}

#[test]
fn all_backends_agree_on_order_and_heading() {
    for name in backends() {
        let mut det = detect::create(name, &config()).unwrap();
        for (i, &heading_deg) in [0.0, 70.0, 160.0, -120.0].iter().enumerate() {
            let heading = f64::to_radians(heading_deg);
            let (img, truth) = frame([300.0, 250.0], 90.0, heading, 100 + i as u64);
            let dets = det.detect(&GrayView::from_gray(&img), None).unwrap();
            assert_eq!(dets.len(), 1, "{name} heading {heading_deg}");
            let d = &dets[0];
            // Every backend after its offset correction: within 0.5 px of truth per corner
            // (the cross-backend bound); a wrong corner order is off by ~90 px.
            let e = max_corner_err(d, &truth);
            assert!(
                e < 0.5,
                "{name} heading {heading_deg}: corner error {e:.3} px"
            );
            assert!(
                angle_err(d.heading_rad, heading) < 1f64.to_radians(),
                "{name}"
            );
        }
    }
}

#[test]
fn roi_maps_back_and_counts_fallbacks() {
    for name in backends() {
        let mut det = detect::create(name, &config()).unwrap();
        let (img, truth) = frame([420.3, 150.8], 60.0, 0.4, 7);
        let view = GrayView::from_gray(&img);
        let full = det.detect(&view, None).unwrap();
        assert_eq!(full.len(), 1, "{name}");
        // An ROI around the tag: same corners (same pixels seen, coordinates shifted back).
        let roi = Roi::around([421.0, 151.0], 60.0, 640, 480).unwrap();
        let in_roi = det.detect(&view, Some(roi)).unwrap();
        assert_eq!(in_roi.len(), 1, "{name}");
        let e = max_corner_err(&in_roi[0], &truth);
        assert!(e < 0.5, "{name}: ROI corner error {e}");
        assert_eq!(det.stats().roi_fallbacks, 0);
        // An ROI elsewhere misses, falls back to the full frame and is counted.
        let away = Roi::around([100.0, 400.0], 50.0, 640, 480).unwrap();
        let fb = det.detect(&view, Some(away)).unwrap();
        assert_eq!(fb.len(), 1, "{name}: fallback finds the tag");
        assert!(max_corner_err(&fb[0], &truth) < 0.5);
        let s = det.stats();
        assert_eq!(
            (s.frames, s.roi_frames, s.roi_fallbacks),
            (3, 2, 1),
            "{name}"
        );
        // An ROI that cuts the tag in half: the cut detection is not reported from the ROI.
        let cut = Roi {
            x: 300,
            y: 0,
            width: 121,
            height: 480,
        };
        let r = det.detect(&view, Some(cut)).unwrap();
        for d in &r {
            assert!(max_corner_err(d, &truth) < 0.5, "{name}: cut tag reported");
        }
    }
}

#[test]
fn border_flag_on_cut_tags() {
    let mut det = detect::create("apriltag", &config()).unwrap();
    // Tag whose left border edge lies exactly on the image edge (x = -0.5): still decodable
    // (AprilTag needs the quiet ring only partially) or missed, but never unflagged.
    for &cx in &[29.5, 31.0] {
        let (img, _) = frame([cx, 240.0], 60.0, 0.0, 11);
        let dets = det.detect(&GrayView::from_gray(&img), None).unwrap();
        for d in &dets {
            let min_x = d.corners.iter().map(|c| c[0]).fold(f64::INFINITY, f64::min);
            assert_eq!(d.border, min_x < 1.0, "corner x {min_x}");
        }
    }
    // Well inside: not flagged.
    let (img, _) = frame([100.0, 240.0], 60.0, 0.0, 12);
    let dets = det.detect(&GrayView::from_gray(&img), None).unwrap();
    assert_eq!(dets.len(), 1);
    assert!(!dets[0].border);
}

#[test]
fn no_detections_on_bare_texture() {
    for name in backends() {
        let mut det = detect::create(name, &config()).unwrap();
        for seed in 0..20 {
            let f = synth::SynthFrame {
                corners: None,
                noise_sigma: 3.0,
                seed,
                background: synth::Background::Texture {
                    mean: 120.0,
                    amp: 80.0,
                    scale_px: 6.0 + seed as f64,
                },
                ..synth::SynthFrame::square(640, 480, [0.0, 0.0], 1.0, 0.0)
            };
            let img = synth::render(&f).unwrap();
            let d = det.detect(&GrayView::from_gray(&img), None).unwrap();
            assert!(
                d.is_empty(),
                "{name}: false positive on texture seed {seed}: {d:?}"
            );
        }
    }
}

#[test]
fn detector_is_reusable_and_deterministic() {
    let mut det: Box<dyn Detector> = detect::create("apriltag", &config()).unwrap();
    let (img, _) = frame([200.0, 200.0], 50.0, 1.0, 3);
    let view = GrayView::from_gray(&img);
    let mut a = Vec::new();
    let mut b = Vec::new();
    det.detect_into(&view, None, &mut a).unwrap();
    for _ in 0..5 {
        det.detect_into(&view, None, &mut b).unwrap();
        assert_eq!(a, b);
    }
    assert!(detect::create("nope", &config()).is_err());
}
