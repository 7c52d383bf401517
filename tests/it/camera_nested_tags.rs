//! The landing pad (`models/target-landing.toml`): a 0.4 m tag36h11 tag (id 48) with a
//! 0.4/7 m tag (id 1) nested in its centre. The layout keeps the big tag decodable with zero
//! bit errors, both tags decode over the descent (3 m .. 0.15 m above the plate) with the
//! project's detectors, the renderer's per-tag truth matches what they find, windows are
//! still bit-identical to crops of full frames, and a single-tag target is unchanged.

use tagloop::camera::{
    CameraParams, QuadPose, Renderer, TagBitmap, TargetParams, TargetPose, Window,
};
use tagloop::detect::{self, Detection, DetectorConfig, GrayView};
use tagloop::params;

const PLATE_M: f64 = 0.3;

fn landing() -> TargetParams {
    params::load_embedded("target-landing.toml").unwrap()
}

#[test]
fn layout_nests_the_small_tag_in_black_centre_cells() {
    let t = landing();
    let g = t.grid().unwrap();
    // The small tag's cell is exactly 1/7 of the big one's: one grid of 70 x 70 cells.
    assert_eq!((g.refine, g.total), (7, 70));
    let small = g.placements[1];
    assert_eq!((small.col0, small.row0, small.scale), (30, 30, 1));
    // The big tag's 4 centre data cells (bitmap cells 4, 5) are black in its code.
    let big = TagBitmap::tag36h11(t.tag_id).unwrap();
    for y in 4..6 {
        for x in 4..6 {
            assert!(!big.is_white(x, y), "cell ({x}, {y}) of id {}", t.tag_id);
        }
    }
    // The small tag with its ring (grid cells 30..40) lies inside them (grid cells 28..42).
    assert!(small.col0 >= 28 && small.col0 + 10 * small.scale <= 42);
    // The big decoder samples cell centres, +-0.025 m = grid coordinate 35 -+ 3.5: inside the
    // small tag's black border (grid cells 31 and 38), i.e. black on the composite.
    let cells = TagBitmap::composite(&t, &g).unwrap();
    for (x, y) in [(31, 31), (38, 31), (31, 38), (38, 38)] {
        assert!(!cells[y * 70 + x], "sample ({x}, {y})");
    }
    // Every other cell of the big tag is as in its own bitmap.
    for y in 0..70 {
        for x in 0..70 {
            let inside_small = (30..40).contains(&x) && (30..40).contains(&y);
            if !inside_small {
                assert_eq!(cells[y * 70 + x], big.is_white(x / 7, y / 7), "({x}, {y})");
            }
        }
    }
}

#[test]
fn single_tag_target_keeps_its_grid_and_bad_layouts_are_named() {
    let t: TargetParams = TargetParams::default();
    let g = t.grid().unwrap();
    assert_eq!((g.refine, g.total, g.cell_m), (1, 10, 0.05));
    assert_eq!(t.tags().len(), 1);
    // Off the grid, on an existing id, off the plate: each names its field.
    let mut bad = landing();
    bad.extra_tags[0].size_m = 0.05 * 0.37;
    let e = params::Validate::validate(&bad).unwrap_err();
    assert_eq!(e.field, "extra_tags");
    let mut bad = landing();
    bad.extra_tags[0].id = 48;
    assert_eq!(
        params::Validate::validate(&bad).unwrap_err().field,
        "extra_tags[0].id"
    );
    let mut bad = landing();
    bad.extra_tags[0].offset_m = [0.28, 0.0];
    assert_eq!(
        params::Validate::validate(&bad).unwrap_err().field,
        "extra_tags[0].offset_m"
    );
}

/// Heights above the plate of the decode sweep, m.
const HEIGHTS_M: [f64; 11] = [3.0, 2.0, 1.5, 1.2, 1.0, 0.8, 0.6, 0.4, 0.3, 0.2, 0.15];

/// A level camera above the pad at `h` above the plate, yaw 0.3 rad (no axis alignment).
fn pose(h: f64) -> (QuadPose, TargetPose) {
    (
        QuadPose::level(0.01, -0.02, PLATE_M + h, 0.3),
        TargetPose::at(0.0, 0.0, 0.0),
    )
}

/// Per height: (height, big found, small found) with the shipped detector settings and at
/// most `max_hamming` corrected bits (AprilTag); asserts each found tag's centre and size match
/// the renderer's truth and that the tags it finds are the plate's.
fn sweep(backend: &str, max_hamming: u32) -> Vec<(f64, bool, bool)> {
    let t = landing();
    let r = Renderer::new(&CameraParams::default(), &t, 5).unwrap();
    let mut cfg = DetectorConfig::embedded().unwrap();
    cfg.apriltag.max_hamming = max_hamming;
    let mut det = detect::create(backend, &cfg).unwrap();
    let mut out = Vec::new();
    let mut dets: Vec<Detection> = Vec::new();
    for (k, &h) in HEIGHTS_M.iter().enumerate() {
        let (q, p) = pose(h);
        let (img, _) = r.render(&q, &p, k as u64).unwrap();
        det.detect_into(&GrayView::from_gray(&img), None, &mut dets)
            .unwrap();
        let truths = r.tag_truths(&q, &p);
        let mut found = [false; 2];
        for d in &dets {
            let i = truths
                .iter()
                .position(|tt| tt.tag.id == d.id)
                .unwrap_or_else(|| panic!("{backend} h {h}: id {} is not on the plate", d.id));
            let tr = &truths[i].truth;
            // Sub-pixel agreement (the detectors' centre error on rendered tags is ~0.1 px;
            // 1 px leaves room for a tag cut by the border).
            let e = (d.center[0] - tr.center[0]).hypot(d.center[1] - tr.center[1]);
            if !d.border {
                assert!(e < 1.0, "{backend} h {h} id {}: centre off by {e} px", d.id);
                assert!(
                    (d.size_px / tr.size_px - 1.0).abs() < 0.05,
                    "{backend} h {h} id {}: size {} vs truth {}",
                    d.id,
                    d.size_px,
                    tr.size_px
                );
                found[i] = true;
            }
        }
        println!(
            "{backend} (max_hamming {max_hamming}): h {h:.2} m  big {:>6.1} px {}  small {:>6.1} px {}",
            truths[0].truth.size_px,
            if found[0] { "decoded" } else { "-" },
            truths[1].truth.size_px,
            if found[1] { "decoded" } else { "-" },
        );
        out.push((h, found[0], found[1]));
    }
    out
}

/// Both tags over the descent with the AprilTag backend (shipped settings: up to 2 corrected
/// bits): the big one from 3 m down to where it fills the image, the small one from where it
/// has ~3 px cells (>= 24 px) down to 0.15 m, and at least one at every height. With zero
/// corrected bits the big tag still decodes from 2 m down (>= 76 px, cells of >= 9.5 px);
/// above that (6 px cells) the nested tag's sub-pixel rings blur the 4 centre cells towards
/// grey and the decoder needs its error correction (tag36h11's codes are >= 11 bits apart).
#[test]
fn both_tags_decode_from_3m_to_015m_apriltag() {
    for (h, big, _) in sweep("apriltag", 0) {
        if (0.6..=2.0).contains(&h) {
            assert!(big, "h {h}: big tag needs corrected bits");
        }
    }
    let t = landing();
    let r = Renderer::new(&CameraParams::default(), &t, 5).unwrap();
    for (h, big, small) in sweep("apriltag", 2) {
        let (q, p) = pose(h);
        let tt = r.tag_truths(&q, &p);
        assert!(big || small, "h {h}: no tag");
        // The big tag whole in the image with a 10 % margin of the height.
        let fits = tt[0].truth.visible && tt[0].truth.size_px < 0.6 * 480.0;
        if fits {
            assert!(
                big,
                "h {h}: big tag ({} px) not decoded",
                tt[0].truth.size_px
            );
        }
        if tt[1].truth.size_px >= 24.0 {
            assert!(
                small,
                "h {h}: small tag ({} px) not decoded",
                tt[1].truth.size_px
            );
        }
    }
}

/// The same sweep with OpenCV's aruco (DICT_APRILTAG_36h11): every height has a tag, the big
/// one decodes wherever it fits (aruco thresholds each cell's mean over its inner area, and
/// the small tag's white ring and bits make the centre cells only ~1/3 white, still black),
/// and the small one from 24 px down to 0.15 m (measured: from 14.5 px).
#[cfg(feature = "opencv")]
#[test]
fn both_tags_decode_from_3m_to_015m_opencv() {
    let t = landing();
    let r = Renderer::new(&CameraParams::default(), &t, 5).unwrap();
    for (h, big, small) in sweep("opencv", 2) {
        let (q, p) = pose(h);
        let tt = r.tag_truths(&q, &p);
        assert!(big || small, "h {h}: no tag");
        if tt[0].truth.visible && tt[0].truth.size_px < 0.6 * 480.0 {
            assert!(
                big,
                "h {h}: big tag ({} px) not decoded",
                tt[0].truth.size_px
            );
        }
        if tt[1].truth.size_px >= 24.0 && tt[1].truth.visible {
            assert!(
                small,
                "h {h}: small tag ({} px) not decoded",
                tt[1].truth.size_px
            );
        }
    }
}

/// Per-tag truth: the nested tag shares the centre, is 1/7 the size and has the heading.
#[test]
fn nested_truth_is_concentric_and_one_seventh() {
    let t = landing();
    let r = Renderer::new(&CameraParams::default(), &t, 5).unwrap();
    let (q, p) = pose(1.0);
    let tt = r.tag_truths(&q, &p);
    assert_eq!(tt.len(), 2);
    assert_eq!(tt[0].truth, r.truth(&q, &p));
    let (a, b) = (tt[0].truth, tt[1].truth);
    for k in 0..2 {
        assert!((a.center[k] - b.center[k]).abs() < 1e-9);
    }
    assert!((b.size_px * 7.0 / a.size_px - 1.0).abs() < 1e-3);
    assert!((a.heading_rad - b.heading_rad).abs() < 1e-9);
}

/// ROI windows of the landing pad are bit-identical to crops of the full frame (the refined
/// grid goes through the same row loops), for the AVX2 and the portable paths.
#[test]
fn landing_windows_are_crops_of_full_frames() {
    let t = landing();
    for portable in [false, true] {
        let mut r = Renderer::new(&CameraParams::default(), &t, 9).unwrap();
        if portable {
            r = r.portable();
        }
        for (k, h) in [2.5, 0.7, 0.2].into_iter().enumerate() {
            let (q, p) = pose(h);
            let q = q.moving(nalgebra::Vector3::new(0.3, -0.2, 0.1), [0.2, -0.1, 0.3]);
            let (full, _) = r.render(&q, &p, k as u64).unwrap();
            let c = r.truth(&q, &p).center;
            let w = Window {
                x: (c[0] as u32).saturating_sub(37).min(640 - 101),
                y: (c[1] as u32).saturating_sub(41).min(480 - 93),
                width: 101,
                height: 93,
            };
            let mut win = vec![0u8; (w.width * w.height) as usize];
            r.render_window_into(&q, &p, k as u64, w, &mut win).unwrap();
            for y in 0..w.height {
                for x in 0..w.width {
                    assert_eq!(
                        win[(y * w.width + x) as usize],
                        full.get_pixel(w.x + x, w.y + y)[0],
                        "portable {portable} h {h} pixel ({x}, {y})"
                    );
                }
            }
        }
    }
}
