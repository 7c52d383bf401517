//! Real photos (NASA Swarmathon rovers with tag36h11 tags) against the reference corners that
//! AprilTag 3.4 gives on them (`../shared/data/apriltag-nasa/`, the upstream regression data).
//!
//! The references are the library's raw output (its pixel convention: top-left pixel centre at
//! (0.5, 0.5)); the backend reports OpenCV's convention, so references are compared after
//! subtracting 0.5. Tolerance 0.1 px per coordinate: the upstream test's own, i.e. the same
//! library fed the same pixels must reproduce its output to float rounding; 0.1 px leaves room
//! for compiler/FMA differences only.

use std::path::{Path, PathBuf};
use tagloop::detect::{self, apriltag, Detection, DetectorConfig, GrayView};

/// `../shared/data/apriltag-nasa` beside the crate (CI's layout), or under
/// `$TAGLOOP_SHARED_DATA` when set (a git worktree elsewhere).
fn data_dir() -> Option<PathBuf> {
    let base = std::env::var_os("TAGLOOP_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    let dir = base.join("apriltag-nasa");
    if dir.is_dir() {
        Some(dir)
    } else {
        println!(
            "SKIPPED: {} not found (the real-photo test reads ../shared/data/apriltag-nasa \
             or $TAGLOOP_SHARED_DATA/apriltag-nasa)",
            dir.display()
        );
        None
    }
}

const PHOTOS: &[&str] = &[
    "33369213973_9d9bb4cc96_c",
    "34085369442_304b6bafd9_c",
    "34139872896_defdb2f8d9_c",
];

/// `id, (x y), (x y), (x y), (x y)` per line.
fn parse_reference(text: &str) -> Vec<(u32, [[f64; 2]; 4])> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let nums: Vec<f64> = l
                .split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-'))
                .filter(|s| !s.is_empty())
                .map(|s| s.parse().expect("reference number"))
                .collect();
            assert_eq!(nums.len(), 9, "reference line `{l}`");
            let mut c = [[0.0; 2]; 4];
            for (i, p) in c.iter_mut().enumerate() {
                *p = [nums[1 + 2 * i], nums[2 + 2 * i]];
            }
            (nums[0] as u32, c)
        })
        .collect()
}

/// The upstream test's settings: quad_decimate 1, refine_edges false, the rest the library's
/// defaults (sigma 0, one thread, decode_sharpening 0.25, 2 bits corrected), no filtering.
fn upstream_config() -> DetectorConfig {
    let mut c = DetectorConfig::embedded().unwrap();
    c.apriltag.quad_decimate = 1.0;
    c.apriltag.refine_edges = false;
    c.apriltag.quad_sigma = 0.0;
    c.apriltag.nthreads = 1;
    c.apriltag.decode_sharpening = 0.25;
    c.apriltag.bits_corrected = 2;
    c.apriltag.max_hamming = 2;
    c.apriltag.min_margin = f64::NEG_INFINITY;
    c
}

fn max_err(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// A detection further than this (max coordinate error) from a reference is another tag: the
/// photos' tags are at least ~13 px wide and apart.
const SAME_TAG_PX: f64 = 3.0;

/// For each reference (already in OpenCV's convention) the smallest max-coordinate error over
/// unused detections of the same id within [`SAME_TAG_PX`] (greedy, references in file order),
/// with the index of the detection.
fn match_refs(refs: &[(u32, [[f64; 2]; 4])], dets: &[Detection]) -> Vec<Option<(usize, f64)>> {
    let mut used = vec![false; dets.len()];
    refs.iter()
        .map(|(id, rc)| {
            let best = dets
                .iter()
                .enumerate()
                .filter(|(i, d)| !used[*i] && d.id == *id)
                .map(|(i, d)| (i, max_err(&d.corners, rc)))
                .filter(|(_, e)| *e < SAME_TAG_PX)
                .min_by(|a, b| a.1.total_cmp(&b.1))?;
            used[best.0] = true;
            Some(best)
        })
        .collect()
}

fn match_errors(refs: &[(u32, [[f64; 2]; 4])], dets: &[Detection]) -> Vec<Option<f64>> {
    match_refs(refs, dets)
        .into_iter()
        .map(|m| m.map(|(_, e)| e))
        .collect()
}

/// A photo decoded by the AprilTag library's own JPEG decoder (its Y channel), the pixels
/// the upstream regression test feeds the detector.
fn library_luma(path: &Path) -> image::GrayImage {
    apriltag::decode_jpeg_luma(&std::fs::read(path).unwrap()).unwrap()
}

fn references(dir: &Path, name: &str) -> Vec<(u32, [[f64; 2]; 4])> {
    let text = std::fs::read_to_string(dir.join(format!("{name}.txt"))).unwrap();
    parse_reference(&text)
        .into_iter()
        .map(|(id, c)| (id, c.map(|p| [p[0] - 0.5, p[1] - 0.5])))
        .collect()
}

#[test]
fn apriltag_matches_reference_corners_on_real_photos() {
    let Some(dir) = data_dir() else { return };
    let mut det = detect::create("apriltag", &upstream_config()).unwrap();
    for name in PHOTOS {
        let refs = references(&dir, name);
        // The library's own JPEG decoder, to luma (Y), as the
        // upstream test does.
        let img = library_luma(&dir.join(format!("{name}.jpg")));
        assert_eq!(img.dimensions(), (799, 533));
        let dets = det.detect(&GrayView::from_gray(&img), None).unwrap();
        assert_eq!(dets.len(), refs.len(), "{name}: detection count");
        let errs = match_errors(&refs, &dets);
        for (i, e) in errs.iter().enumerate() {
            let e =
                e.unwrap_or_else(|| panic!("{name}: reference {i} (id {}) unmatched", refs[i].0));
            assert!(e <= 0.1, "{name}: reference {i} off by {e:.4} px");
        }
        let worst = errs.iter().flatten().fold(0.0f64, |a, &b| a.max(b));
        println!(
            "{name}: {} tags, worst coordinate error {worst:.2e} px",
            refs.len()
        );
    }
}

#[test]
fn raw_library_output_is_in_its_own_convention() {
    // The raw corners (no 0.5 shift) match the reference files as written.
    let Some(dir) = data_dir() else { return };
    let s = upstream_config().apriltag;
    let mut at = apriltag::AprilTag::new("tag36h11", &s).unwrap();
    let name = PHOTOS[0];
    let text = std::fs::read_to_string(dir.join(format!("{name}.txt"))).unwrap();
    let refs = parse_reference(&text);
    let bytes = std::fs::read(dir.join(format!("{name}.jpg"))).unwrap();
    let img = apriltag::decode_jpeg_luma(&bytes).unwrap();
    let raw = at.detect_library_raw(&GrayView::from_gray(&img)).unwrap();
    assert_eq!(raw.len(), refs.len());
    for (id, rc) in &refs {
        let best = raw
            .iter()
            .filter(|(i, _)| i == id)
            .map(|(_, c)| max_err(c, rc))
            .fold(f64::INFINITY, f64::min);
        assert!(best <= 0.1, "raw corners off by {best}");
    }
}

#[test]
fn rgb_to_luma_conversion_moves_corners_little() {
    // The `image` crate's decoder + Rec. 601 luma is not the library's decoder: report how far
    // that moves corners (informative; asserted only loosely: same tags found within 0.5 px).
    let Some(dir) = data_dir() else { return };
    let mut det = detect::create("apriltag", &upstream_config()).unwrap();
    for name in PHOTOS {
        let refs = references(&dir, name);
        let rgb = image::open(dir.join(format!("{name}.jpg")))
            .unwrap()
            .to_rgb8();
        for (label, img) in [
            ("rec601", detect::luma601(&rgb)),
            (
                "image-crate luma (rec709)",
                image::DynamicImage::ImageRgb8(rgb.clone()).to_luma8(),
            ),
        ] {
            let dets = det.detect(&GrayView::from_gray(&img), None).unwrap();
            let errs = match_errors(&refs, &dets);
            let found = errs.iter().flatten().count();
            let worst = errs.iter().flatten().fold(0.0f64, |a, &b| a.max(b));
            let within = errs.iter().flatten().filter(|&&e| e <= 0.1).count();
            println!(
                "{name} {label}: {} detections, {found}/{} refs matched, {within} within 0.1 px, worst {worst:.3} px",
                dets.len(),
                refs.len()
            );
            if label == "rec601" {
                assert!(found + 1 >= refs.len() && worst < 0.5, "{name}: {label}");
            }
        }
    }
}

#[cfg(feature = "opencv")]
#[test]
fn opencv_recall_and_corner_error_on_real_photos() {
    // Informative for the closing note: OpenCV aruco (DICT_APRILTAG_36h11) on the same photos,
    // corners compared with the AprilTag references (both in OpenCV's convention).
    let Some(dir) = data_dir() else { return };
    let mut results = Vec::new();
    for refine in ["none", "subpix", "apriltag"] {
        let mut c = upstream_config();
        c.opencv.corner_refinement = refine.parse().unwrap();
        c.opencv.min_margin = f64::NEG_INFINITY;
        // The references are AprilTag's unrefined quad fit (refine_edges false), which OpenCV's
        // CORNER_REFINE_APRILTAG reproduces: compare both in the library's own +0.5 convention
        // (the shipped -0.43 is the correction measured against true corners).
        c.opencv.offset_apriltag_px = -0.5;
        let mut det = detect::create("opencv", &c).unwrap();
        let (mut total, mut found, mut extra, mut bad_corners) = (0, 0, 0, 0);
        let (mut sq, mut n, mut worst) = (0.0, 0.0, 0.0f64);
        for name in PHOTOS {
            let refs = references(&dir, name);
            let img = library_luma(&dir.join(format!("{name}.jpg")));
            let dets = det.detect(&GrayView::from_gray(&img), None).unwrap();
            let matches = match_refs(&refs, &dets);
            total += refs.len();
            for (i, d) in dets.iter().enumerate() {
                if matches.iter().flatten().any(|(j, _)| *j == i) {
                    continue;
                }
                // Unmatched: a reference tag with corners off by > SAME_TAG_PX, or a false
                // positive (no reference tag centre within the detection's size).
                let near = refs.iter().any(|(_, rc)| {
                    let c = detect::diagonal_intersection(rc).unwrap();
                    (c[0] - d.center[0]).hypot(c[1] - d.center[1]) < d.size_px
                });
                if near {
                    bad_corners += 1;
                } else {
                    extra += 1;
                }
            }
            for ((_, rc), m) in refs.iter().zip(&matches) {
                if let Some((i, e)) = *m {
                    found += 1;
                    worst = worst.max(e);
                    for (p, q) in dets[i].corners.iter().zip(rc) {
                        sq += (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                        n += 1.0;
                    }
                }
            }
        }
        let rms = (sq / n).sqrt();
        println!(
            "opencv refine={refine}: recall {found}/{total}, corner RMS {rms:.3} px, worst coordinate {worst:.3} px; {bad_corners} reference tags found with corners off by > {SAME_TAG_PX} px, {extra} false positives"
        );
        results.push((refine, found, total, rms, extra));
    }
    for (refine, found, total, rms, extra) in results {
        // Floors only a broken wrapper falls below (wrong corner order or convention matches
        // nothing; a wrong dictionary finds nothing). aruco's own limits on these ~15 px tags
        // (cells of 2 px) keep its recall near half.
        assert!(
            found * 4 >= total,
            "opencv {refine}: recall {found}/{total}"
        );
        assert!(extra <= 5, "opencv {refine}: {extra} false positives");
        if refine == "apriltag" {
            // CORNER_REFINE_APRILTAG runs AprilTag's quad fit: after the same -0.5 px shift its
            // corners are the library's to float precision.
            assert!(rms < 0.01, "opencv apriltag refinement: corner RMS {rms}");
        } else {
            // Contour corners sit inside the black square by about a pixel on these tags.
            assert!(rms < 2.0, "opencv {refine}: corner RMS {rms}");
        }
    }
}
