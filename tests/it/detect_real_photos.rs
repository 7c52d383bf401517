//! Real photos (NASA Swarmathon rovers with tag36h11 tags) against the reference corners that
//! AprilTag 3.4 gives on them (`tests/data/apriltag-nasa/`, the AprilTag project's regression
//! data; its README gives origin and licences).
//!
//! The references are the library's raw output (its pixel convention: top-left pixel centre at
//! (0.5, 0.5)); the backend reports OpenCV's convention, so references are compared after
//! subtracting 0.5. Tolerance 0.1 px per coordinate: the upstream test's own, i.e. the same
//! library fed the same pixels must reproduce its output to float rounding; 0.1 px leaves room
//! for compiler/FMA differences only.

use std::path::{Path, PathBuf};
use tagloop::detect::{self, apriltag, Detection, DetectorConfig, GrayView};

/// `tests/data/apriltag-nasa` in the repository: part of the suite, so a missing directory is a
/// failure, never a skip.
fn data_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/apriltag-nasa");
    assert!(
        dir.is_dir(),
        "{} not found: the real-photo test data ships in the repository",
        dir.display()
    );
    dir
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
    let dir = data_dir();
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
    let dir = data_dir();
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
    let dir = data_dir();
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

/// Recall and corner agreement of one detector over the three photos.
struct PhotoScore {
    found: usize,
    total: usize,
    /// References matched with every coordinate within 0.5 px.
    within_half_px: usize,
    rms_px: f64,
    worst_px: f64,
    /// Detections near a reference tag whose corners are off by more than SAME_TAG_PX.
    bad_corners: usize,
    /// Detections near no reference tag. Not errors by themselves: the photos show more tag
    /// faces (oblique sides of the cubes) than AprilTag 3.4 reports; every one inspected is
    /// a tag.
    extra: usize,
    /// Detections with an id no reference has (every tag in these photos is id 0): misreads.
    wrong_ids: usize,
    /// Pairs of detections of one id closer than half a tag (the same tag twice).
    duplicates: usize,
}

fn score_photos(dir: &Path, det: &mut dyn detect::Detector) -> PhotoScore {
    let mut s = PhotoScore {
        found: 0,
        total: 0,
        within_half_px: 0,
        rms_px: 0.0,
        worst_px: 0.0,
        bad_corners: 0,
        extra: 0,
        wrong_ids: 0,
        duplicates: 0,
    };
    let (mut sq, mut n) = (0.0, 0.0);
    for name in PHOTOS {
        let refs = references(dir, name);
        let img = library_luma(&dir.join(format!("{name}.jpg")));
        let dets = det.detect(&GrayView::from_gray(&img), None).unwrap();
        let matches = match_refs(&refs, &dets);
        s.total += refs.len();
        for (i, d) in dets.iter().enumerate() {
            s.wrong_ids += usize::from(!refs.iter().any(|(id, _)| *id == d.id));
            for o in &dets[i + 1..] {
                let close = (o.center[0] - d.center[0]).hypot(o.center[1] - d.center[1])
                    < 0.5 * o.size_px.max(d.size_px);
                s.duplicates += usize::from(o.id == d.id && close);
            }
            if matches.iter().flatten().any(|(j, _)| *j == i) {
                continue;
            }
            // Unmatched: a reference tag with corners off by > SAME_TAG_PX, or a tag the
            // references lack (no reference tag centre within the detection's size).
            let near = refs.iter().any(|(_, rc)| {
                let c = detect::diagonal_intersection(rc).unwrap();
                (c[0] - d.center[0]).hypot(c[1] - d.center[1]) < d.size_px
            });
            if std::env::var_os("TAGLOOP_PHOTO_DEBUG").is_some() {
                println!(
                    "  {name}: unmatched id {} centre ({:.1}, {:.1}) size {:.1} margin {:.0} near {near}",
                    d.id, d.center[0], d.center[1], d.size_px, d.margin
                );
            }
            if near {
                s.bad_corners += 1;
            } else {
                s.extra += 1;
            }
        }
        for ((_, rc), m) in refs.iter().zip(&matches) {
            if let Some((i, e)) = *m {
                s.found += 1;
                s.within_half_px += usize::from(e <= 0.5);
                s.worst_px = s.worst_px.max(e);
                for (p, q) in dets[i].corners.iter().zip(rc) {
                    sq += (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                    n += 1.0;
                }
            }
        }
    }
    s.rms_px = (sq / n).sqrt();
    s
}

fn print_score(label: &str, s: &PhotoScore) {
    println!(
        "{label}: recall {}/{}, {} with every coordinate within 0.5 px, corner RMS {:.3} px, worst coordinate {:.3} px; {} reference tags found with corners off by > {SAME_TAG_PX} px, {} tags beyond the references, {} wrong ids, {} duplicates",
        s.found, s.total, s.within_half_px, s.rms_px, s.worst_px, s.bad_corners, s.extra, s.wrong_ids, s.duplicates
    );
}

#[cfg(feature = "opencv")]
#[test]
fn opencv_recall_and_corner_error_on_real_photos() {
    // OpenCV aruco (DICT_APRILTAG_36h11) on the same photos, corners compared with the
    // AprilTag references (both in OpenCV's convention). The references are AprilTag's
    // *unrefined* quad fit on 12-45 px JPEG tags, not true corners: AprilTag's own edge
    // refinement (refine_edges, quad_decimate 1) moves them by ~0.4 px RMS. That is the floor
    // of this comparison for any sub-pixel refinement, and the tolerance below is built on it.
    let dir = data_dir();
    let mut floor_cfg = upstream_config();
    floor_cfg.apriltag.refine_edges = true;
    let floor = score_photos(&dir, &mut *detect::create("apriltag", &floor_cfg).unwrap());
    print_score("apriltag refine_edges (the floor)", &floor);
    let mut results = Vec::new();
    for refine in ["edges", "none", "subpix", "apriltag"] {
        let mut c = upstream_config();
        c.opencv.corner_refinement = refine.parse().unwrap();
        c.opencv.min_margin = f64::NEG_INFINITY;
        // The references are AprilTag's unrefined quad fit (refine_edges false), which OpenCV's
        // CORNER_REFINE_APRILTAG reproduces: compare both in the library's own +0.5 convention
        // (the shipped -0.43 is the correction measured against true corners).
        c.opencv.offset_apriltag_px = -0.5;
        let s = score_photos(&dir, &mut *detect::create("opencv", &c).unwrap());
        print_score(&format!("opencv refine={refine}"), &s);
        results.push((refine, s));
    }
    for (refine, s) in &results {
        // No mode may report a tag twice or misread one.
        assert_eq!(s.duplicates, 0, "opencv {refine}: duplicates");
        assert_eq!(s.wrong_ids, 0, "opencv {refine}: wrong ids");
        // Floors only a broken wrapper falls below (wrong corner order or convention matches
        // nothing; a wrong dictionary finds nothing); the rejected-candidate rescue brings
        // every mode's recall near the default's.
        assert!(
            s.found * 4 >= s.total * 3,
            "opencv {refine}: recall {}/{}",
            s.found,
            s.total
        );
    }
    let (_, s) = &results[0];
    // The shipped refinement (edges): recall 43/47 measured (the four misses are 13-18 px
    // tags aruco's contour search does not find); one tag of slack for another OpenCV build.
    assert!(
        s.found >= 42,
        "opencv edges: recall {}/{}",
        s.found,
        s.total
    );
    // One reference tag (a 19 px oblique cube face) comes out > 3 px from the reference with
    // every refinement, AprilTag's own refined fit included: allow that one.
    assert!(
        s.bad_corners <= 1,
        "opencv edges: {} tags with corners > {SAME_TAG_PX} px off",
        s.bad_corners
    );
    // Corner RMS 0.46 px measured against the references, 0.38 px for AprilTag's own refined
    // corners: within 0.15 px of that floor (a corner left on integer pixels adds ~0.3 px).
    assert!(
        s.rms_px <= floor.rms_px + 0.15,
        "opencv edges: corner RMS {:.3} px vs floor {:.3} px",
        s.rms_px,
        floor.rms_px
    );
}

/// Detectors made from one `FamilyTables` share one decoding table: built once, it outlives
/// the detector that built it, serves detectors on other threads at the same time, and they
/// find exactly what a detector with a table of its own finds.
#[test]
fn detectors_sharing_a_decoding_table_find_what_a_lone_one_finds() {
    let dir = data_dir();
    let cfg = upstream_config();
    let photos: Vec<_> = PHOTOS
        .iter()
        .map(|name| library_luma(&dir.join(format!("{name}.jpg"))))
        .collect();
    let mut lone = detect::create("apriltag", &cfg).unwrap();
    let want: Vec<_> = photos
        .iter()
        .map(|img| lone.detect(&GrayView::from_gray(img), None).unwrap())
        .collect();

    let tables = apriltag::FamilyTables::new();
    let first = tables
        .get(&cfg.family, cfg.apriltag.bits_corrected)
        .unwrap();
    let again = tables
        .get(&cfg.family, cfg.apriltag.bits_corrected)
        .unwrap();
    assert!(std::sync::Arc::ptr_eq(&first, &again), "built once");
    drop((first, again));
    // A detector made from the tables goes first; dropping it leaves the table to the others.
    drop(detect::create_with_tables("apriltag", &cfg, &tables).unwrap());
    let got: Vec<Vec<_>> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|_| {
                let (tables, cfg, photos) = (tables.clone(), &cfg, &photos);
                s.spawn(move || {
                    let mut det = detect::create_with_tables("apriltag", cfg, &tables).unwrap();
                    photos
                        .iter()
                        .map(|img| det.detect(&GrayView::from_gray(img), None).unwrap())
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        workers.into_iter().map(|w| w.join().unwrap()).collect()
    });
    for dets in got {
        assert_eq!(dets.len(), want.len());
        for (g, w) in dets.iter().zip(&want) {
            assert!(!w.is_empty());
            assert_eq!(g.len(), w.len());
            for (a, b) in g.iter().zip(w) {
                assert_eq!((a.id, a.corners, a.margin), (b.id, b.corners, b.margin));
            }
        }
    }
}
