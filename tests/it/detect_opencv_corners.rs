//! OpenCV backend on small and oblique tags: sub-pixel corners, one detection per tag,
//! refinement failures reported. Frames come from the detectors' own area-sampled painter
//! (`detect::synth`), so the truth is exact; a handful of frames pins what the full sweep
//! (`cargo bench --bench detect_accuracy`, docs/detectors.md) measures.
#![cfg(feature = "opencv")]

use tagloop::detect::{self, synth, Detection, DetectorConfig, GrayView};

/// Corners of a square tag of border edge `size_px` centred on the optical axis' image point
/// `center`, turned by `heading_rad` in its plane and tilted by `tilt_rad` about the image x
/// axis, seen by a pinhole of focal length `f_px` (the tag centre at depth `f_px`, so its
/// size at the centre stays `size_px`). AprilTag order.
fn oblique_quad(
    center: [f64; 2],
    size_px: f64,
    heading_rad: f64,
    tilt_rad: f64,
    f_px: f64,
) -> [[f64; 2]; 4] {
    let (sh, ch) = heading_rad.sin_cos();
    let (st, ct) = tilt_rad.sin_cos();
    synth::TAG_CORNERS.map(|[x, y]| {
        let (x, y) = (0.5 * size_px * x, 0.5 * size_px * y);
        let (x, y) = (x * ch - y * sh, x * sh + y * ch);
        // Tilt about x: y goes into depth.
        let (yc, zc) = (y * ct, f_px + y * st);
        [center[0] + f_px * x / zc, center[1] + f_px * yc / zc]
    })
}

fn render(
    quad: [[f64; 2]; 4],
    plate_scale: f64,
    noise: f64,
    blur: f32,
    seed: u64,
) -> image::GrayImage {
    let mut f = synth::SynthFrame::square(640, 480, [0.0, 0.0], 1.0, 0.0);
    f.corners = Some(quad);
    f.plate_scale = plate_scale;
    f.samples = 8;
    f.seed = seed;
    let mut img = synth::render(&f).unwrap();
    if blur > 0.0 {
        img = image::imageops::blur(&img, blur);
    }
    if noise > 0.0 {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xB10B);
        synth::add_noise(&mut img, noise, &mut rng);
    }
    img
}

fn corner_rms(d: &Detection, truth: &[[f64; 2]; 4]) -> f64 {
    let s: f64 = d
        .corners
        .iter()
        .zip(truth)
        .map(|(p, q)| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2))
        .sum();
    (0.25 * s).sqrt()
}

#[test]
fn small_oblique_tags_get_subpixel_corners() {
    // Tags of 20-60 px, tilted 0-60 degrees, clean / noisy (sigma 3 grey levels) / blurred
    // (Gaussian sigma 0.8 px): 12 frames. The shipped settings (edges refinement) on the full
    // camera-renderer sweep give for tags >= 20 px centre RMS ~0.05 px, corner RMS ~0.1 px
    // (docs/detectors.md). Bounds here: the accuracy targets (centre RMS 0.15 px, corner RMS
    // 0.3 px, eps_s 0.5 %), which a refinement that leaves corners on integer pixels (RMS
    // ~0.4 px per corner for a uniform rounding error) or drags them onto the data cells
    // (aruco's own fixed 5 px window: ~1.2 px) cannot meet.
    let cfg = DetectorConfig::embedded().unwrap();
    let mut det = detect::create("opencv", &cfg).unwrap();
    let cases = [
        // (size, heading deg, tilt deg, noise, blur)
        (20.0, 10.0, 0.0, 0.0, 0.0),
        (22.0, 37.0, 45.0, 0.0, 0.0),
        (25.0, -60.0, 60.0, 3.0, 0.0),
        (28.0, 100.0, 30.0, 0.0, 0.8),
        (30.0, 3.0, 55.0, 3.0, 0.8),
        (35.0, 170.0, 60.0, 0.0, 0.0),
        (40.0, -120.0, 20.0, 3.0, 0.0),
        (45.0, 80.0, 50.0, 0.0, 0.8),
        (50.0, 0.0, 40.0, 3.0, 0.0),
        (55.0, -30.0, 60.0, 3.0, 0.8),
        (60.0, 135.0, 10.0, 0.0, 0.0),
        (60.0, 45.0, 58.0, 3.0, 0.8),
    ];
    let (mut c2, mut k2, mut e2, mut n) = (0.0, 0.0, 0.0, 0.0);
    for (i, &(size, hdg, tilt, noise, blur)) in cases.iter().enumerate() {
        let center = [180.3 + 37.1 * i as f64, 140.6 + 17.3 * i as f64];
        let truth = oblique_quad(
            center,
            size,
            f64::to_radians(hdg),
            f64::to_radians(tilt),
            400.0,
        );
        let img = render(truth, 1.5, noise, blur, 100 + i as u64);
        let dets = det.detect(&GrayView::from_gray(&img), None).unwrap();
        assert_eq!(dets.len(), 1, "case {i}: {} detections", dets.len());
        let d = &dets[0];
        let tc = detect::diagonal_intersection(&truth).unwrap();
        let ts = detect::quad_area(&truth).abs().sqrt();
        let ce = (d.center[0] - tc[0]).hypot(d.center[1] - tc[1]);
        let ke = corner_rms(d, &truth);
        let ee = d.size_px / ts - 1.0;
        println!(
            "case {i}: size {size} tilt {tilt} noise {noise} blur {blur}: centre {ce:.3} px, corners RMS {ke:.3} px, eps_s {:+.3} %",
            100.0 * ee
        );
        // Per frame: a corner RMS of 0.5 px would already be a failed refinement.
        assert!(ke < 0.5, "case {i}: corner RMS {ke:.3} px");
        c2 += ce * ce;
        k2 += ke * ke;
        e2 += ee * ee;
        n += 1.0;
    }
    let (c, k, e) = ((c2 / n).sqrt(), (k2 / n).sqrt(), (e2 / n).sqrt());
    println!(
        "12 frames: centre RMS {c:.3} px, corner RMS {k:.3} px, eps_s RMS {:.3} %",
        100.0 * e
    );
    assert!(c <= 0.15, "centre RMS {c:.3} px");
    assert!(k <= 0.3, "corner RMS {k:.3} px");
    assert!(e <= 0.005, "eps_s RMS {:.3} %", 100.0 * e);
    assert_eq!(det.stats().refine_fallbacks, 0, "a refinement fell back");
}

#[test]
fn one_detection_per_tag_with_a_one_cell_quiet_zone() {
    // The tag image's own one-cell white ring and nothing more (plate_scale = 10/8): aruco's
    // contour search finds the black square and the ring's outline, and both can decode; the
    // detector must report the tag once, with the black border's corners. Near-axis-aligned
    // headings are the hard case (the tag lost, or reported twice).
    let cfg = DetectorConfig::embedded().unwrap();
    let mut det = detect::create("opencv", &cfg).unwrap();
    for (i, &(size, hdg)) in [
        (30.0, 0.0),
        (45.0, 1.5),
        (60.0, -2.0),
        (90.0, 45.0),
        (120.0, 91.0),
    ]
    .iter()
    .enumerate()
    {
        let truth = oblique_quad([320.2, 240.7], size, f64::to_radians(hdg), 0.0, 400.0);
        let img = render(truth, 1.25, 0.0, 0.0, 7 + i as u64);
        let dets = det.detect(&GrayView::from_gray(&img), None).unwrap();
        assert_eq!(dets.len(), 1, "size {size} heading {hdg}: {dets:?}");
        let e = corner_rms(&dets[0], &truth);
        // The ring's outline is a cell (size/8 >= 3.75 px) outside: 0.3 px separates them.
        assert!(e < 0.3, "size {size} heading {hdg}: corner RMS {e:.3} px");
    }
}

#[test]
fn refinement_failure_is_counted_not_silent() {
    // `subpix` with a 1 px window on a blurred tag: cornerSubPix cannot see the corner and
    // stalls; the detection keeps its contour corners and the stall is counted.
    let mut cfg = DetectorConfig::embedded().unwrap();
    cfg.opencv.corner_refinement = detect::CornerRefinement::Subpix;
    cfg.opencv.refine_win_px = 1;
    cfg.opencv.rescue_rejected = false;
    let mut det = detect::create("opencv", &cfg).unwrap();
    let mut found = 0;
    for i in 0..4 {
        let truth = oblique_quad(
            [300.0 + 0.25 * i as f64, 200.0],
            80.0,
            0.3 * i as f64,
            0.0,
            400.0,
        );
        let img = render(truth, 1.5, 0.0, 2.5, 40 + i);
        found += det.detect(&GrayView::from_gray(&img), None).unwrap().len();
    }
    assert!(found > 0);
    println!(
        "{found} detections, {} refinement fallbacks",
        det.stats().refine_fallbacks
    );
    assert!(det.stats().refine_fallbacks > 0);
}
