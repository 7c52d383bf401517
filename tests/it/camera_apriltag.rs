//! The rendered tag against the AprilTag library (3.4.5, bundled in apriltag-sys): the bitmap
//! generated from the code table decodes to its id, and the renderer's truth corners come in
//! the library's corner order.

use apriltag_sys as at;
use image::GrayImage;
use tagloop::camera::{CameraParams, QuadPose, Renderer, TagBitmap, TargetParams, TargetPose};

/// A minimal owner of an AprilTag detector for tag36h11 (the real wrapper is in src/detect/).
struct Detector {
    td: *mut at::apriltag_detector_t,
    fam: *mut at::apriltag_family_t,
}

#[derive(Debug, Clone, Copy)]
struct Det {
    id: i32,
    hamming: i32,
    center: [f64; 2],
    corners: [[f64; 2]; 4],
}

impl Detector {
    fn new() -> Self {
        // SAFETY: plain constructor calls; both pointers are checked and freed in Drop.
        unsafe {
            let td = at::apriltag_detector_create();
            let fam = at::tag36h11_create();
            assert!(!td.is_null() && !fam.is_null());
            at::apriltag_detector_add_family_bits(td, fam, 1);
            (*td).quad_decimate = 1.0;
            (*td).nthreads = 1;
            Self { td, fam }
        }
    }

    fn detect(&self, img: &GrayImage) -> Vec<Det> {
        let mut buf = img.as_raw().clone();
        let mut im = at::image_u8_t {
            width: img.width() as i32,
            height: img.height() as i32,
            stride: img.width() as i32,
            buf: buf.as_mut_ptr(),
        };
        // SAFETY: `im` points into `buf`, alive for the call; the zarray holds
        // `apriltag_detection_t*` elements, read before it is destroyed.
        unsafe {
            let za = at::apriltag_detector_detect(self.td, &mut im);
            assert!(!za.is_null());
            let n = (*za).size as usize;
            assert_eq!(
                (*za).el_sz,
                std::mem::size_of::<*mut at::apriltag_detection_t>()
            );
            let ptrs = (*za).data as *const *const at::apriltag_detection_t;
            let out = (0..n)
                .map(|i| {
                    let d = &**ptrs.add(i);
                    Det {
                        id: d.id,
                        hamming: d.hamming,
                        center: d.c,
                        corners: d.p,
                    }
                })
                .collect();
            at::apriltag_detections_destroy(za);
            out
        }
    }
}

impl Drop for Detector {
    fn drop(&mut self) {
        // SAFETY: created in `new`, destroyed once here (detector before its family).
        unsafe {
            at::apriltag_detector_destroy(self.td);
            at::tag36h11_destroy(self.fam);
        }
    }
}

fn target(id: u32) -> TargetParams {
    TargetParams {
        tag_id: id,
        ..TargetParams::default()
    }
}

/// The generated bitmap matches, cell for cell, the library's own drawing of the code
/// (`apriltag_to_image`), which the bitmap code does not call.
#[test]
fn bitmap_matches_library_drawing() {
    // SAFETY: family and image created and destroyed here; the image is total_width^2 bytes
    // with the given stride.
    unsafe {
        let fam = at::tag36h11_create();
        for id in [0u32, 1, 17, 300, 586] {
            let bm = TagBitmap::tag36h11(id).unwrap();
            let im = at::apriltag_to_image(fam, id);
            let im_ref = &*im;
            assert_eq!(im_ref.width as usize, bm.total_width);
            for y in 0..bm.total_width {
                for x in 0..bm.total_width {
                    let v = *im_ref.buf.add(y * im_ref.stride as usize + x);
                    assert_eq!(bm.is_white(x, y), v == 255, "id {id} cell ({x}, {y})");
                }
            }
            at::image_u8_destroy(im);
        }
        at::tag36h11_destroy(fam);
    }
    assert!(TagBitmap::tag36h11(587).is_err());
}

/// The bitmap, blown up to 12 px cells on a white page, decodes to its id with no bit errors.
#[test]
fn bitmap_decodes_to_its_id() {
    let det = Detector::new();
    for id in [0u32, 5, 123, 586] {
        let bm = TagBitmap::tag36h11(id).unwrap();
        let (cell, margin) = (12u32, 24u32);
        let side = bm.total_width as u32 * cell + 2 * margin;
        let img = GrayImage::from_fn(side, side, |x, y| {
            let (x, y) = (x as i64 - margin as i64, y as i64 - margin as i64);
            let n = bm.total_width as i64 * cell as i64;
            let white = if x < 0 || y < 0 || x >= n || y >= n {
                true
            } else {
                bm.is_white((x / cell as i64) as usize, (y / cell as i64) as usize)
            };
            image::Luma([if white { 255 } else { 0 }])
        });
        let d = det.detect(&img);
        assert_eq!(d.len(), 1, "id {id}: {d:?}");
        assert_eq!(d[0].id, id as i32);
        assert_eq!(d[0].hamming, 0);
    }
}

/// Rendered frames (full sensor model: noise, vignetting, exposure) decode to the configured
/// id, and the detected corners match the truth corners index by index: this pins the truth's
/// corner order to the library's (`p[0]` bottom-left, then counter-clockwise on screen).
#[test]
fn rendered_frames_decode_in_truth_corner_order() {
    let cam: CameraParams = CameraParams::default();
    let det = Detector::new();
    let mut offsets = Vec::new();
    let cases = [
        // (id, quad n, e, alt, roll, pitch, yaw deg, target heading deg)
        (0u32, 0.1, -0.2, 2.5, 0.0, 0.0, 0.0, 0.0f64),
        (7, -0.3, 0.4, 3.0, 3.0, -2.0, 40.0, 100.0),
        (42, 0.5, 0.2, 4.0, -5.0, 4.0, -120.0, 30.0),
        (586, 0.0, 0.0, 1.6, 0.0, 0.0, 170.0, -75.0),
    ];
    for (i, &(id, n, e, alt, r, p, y, h)) in cases.iter().enumerate() {
        let renderer = Renderer::new(&cam, &target(id), 11).unwrap();
        let quad = QuadPose::at(
            nalgebra::Vector3::new(n, e, -alt),
            [r, p, y].map(f64::to_radians),
        );
        let tp = TargetPose::at(0.0, 0.0, h.to_radians());
        let (img, truth) = renderer.render(&quad, &tp, i as u64).unwrap();
        assert!(truth.visible);
        let d = det.detect(&img);
        assert_eq!(d.len(), 1, "case {i}: {d:?}");
        assert_eq!(d[0].id, id as i32, "case {i}");
        for k in 0..4 {
            let dx = d[0].corners[k][0] - truth.corners[k][0];
            let dy = d[0].corners[k][1] - truth.corners[k][1];
            offsets.push((dx, dy));
            // Same index = same physical corner: other corners are >= one tag side (>= 40 px
            // here) away, so 2 px cannot be a mismatched order.
            assert!(dx.hypot(dy) < 2.0, "case {i} corner {k}: {dx}, {dy}");
        }
        // The image heading from the detected corners (crate convention: centre -> midpoint
        // of p[2], p[3], from image -y towards +x) agrees with the truth; corner noise of
        // ~0.05 px over a >= 20 px lever arm is ~0.003 rad.
        let c = d[0].center;
        let mid = [
            0.5 * (d[0].corners[2][0] + d[0].corners[3][0]),
            0.5 * (d[0].corners[2][1] + d[0].corners[3][1]),
        ];
        let heading = (mid[0] - c[0]).atan2(-(mid[1] - c[1]));
        let err = tagloop::frames::wrap_angle(heading - truth.heading_rad);
        assert!(
            err.abs() < 0.01,
            "case {i}: heading {heading} vs {}",
            truth.heading_rad
        );
        eprintln!(
            "case {i}: truth centre {:?}, detected {:?}",
            truth.center, d[0].center
        );
    }
    let n = offsets.len() as f64;
    let mx = offsets.iter().map(|o| o.0).sum::<f64>() / n;
    let my = offsets.iter().map(|o| o.1).sum::<f64>() / n;
    eprintln!("mean corner offset AprilTag - truth: ({mx:.3}, {my:.3}) px");
    // AprilTag puts pixel centres at +0.5 (its (0, 0) is the top-left pixel's corner), so its
    // corners sit half a pixel right of and below OpenCV-convention truth. Measured mean
    // (0.495, 0.505) over 16 corners; 0.05 px allows for the noise on 16 edge fits.
    assert!(
        (mx - 0.5).abs() < 0.05 && (my - 0.5).abs() < 0.05,
        "({mx}, {my})"
    );
    for (dx, dy) in &offsets {
        // Per corner, after the half-pixel shift: measured <= 0.06 px; 0.15 px is 2.5 times
        // that, still far below anything a real geometric error would produce.
        assert!((dx - 0.5).hypot(dy - 0.5) < 0.15, "{dx}, {dy}");
    }
}
