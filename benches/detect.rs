//! Detector throughput: the AprilTag C library called directly vs through the wrapper
//! (full frame, decimate 2, one thread), ROI tracking around a 60 px tag, OpenCV aruco, and
//! 1280x960. Frames come from the detectors' own synthetic painter (`detect::synth`).
// criterion_group! defines public functions without doc comments.
#![allow(missing_docs)]

use apriltag_sys as sys;
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use tagloop::detect::{self, synth, Detector, DetectorConfig, GrayView, Roi};

fn frame(w: u32, h: u32, size: f64) -> image::GrayImage {
    let mut f = synth::SynthFrame::square(w, h, [w as f64 * 0.43, h as f64 * 0.57], size, 0.6);
    f.samples = 2;
    f.noise_sigma = 2.0;
    synth::render(&f).expect("synthetic frame")
}

fn config() -> DetectorConfig {
    let mut c = DetectorConfig::embedded().expect("embedded detector.toml");
    c.apriltag.quad_decimate = 2.0;
    c.apriltag.nthreads = 1;
    c
}

/// The C library alone, set up like the wrapper's default (decimate 2, one thread,
/// refine_edges on, tag36h11 with 2 bits corrected).
struct RawC {
    td: *mut sys::apriltag_detector_t,
    tf: *mut sys::apriltag_family_t,
}

impl RawC {
    fn new(c: &DetectorConfig) -> Self {
        unsafe {
            let td = sys::apriltag_detector_create();
            let tf = sys::tag36h11_create();
            sys::apriltag_detector_add_family_bits(td, tf, c.apriltag.bits_corrected as i32);
            (*td).quad_decimate = c.apriltag.quad_decimate;
            (*td).quad_sigma = c.apriltag.quad_sigma;
            (*td).nthreads = c.apriltag.nthreads as i32;
            (*td).refine_edges = c.apriltag.refine_edges;
            (*td).decode_sharpening = c.apriltag.decode_sharpening;
            Self { td, tf }
        }
    }

    fn detect(&mut self, img: &image::GrayImage) -> i32 {
        let (w, h) = img.dimensions();
        let mut im = sys::image_u8_t {
            width: w as i32,
            height: h as i32,
            stride: w as i32,
            buf: img.as_raw().as_ptr() as *mut u8,
        };
        unsafe {
            let z = sys::apriltag_detector_detect(self.td, &mut im);
            let n = (*z).size;
            sys::apriltag_detections_destroy(z);
            n
        }
    }
}

impl Drop for RawC {
    fn drop(&mut self) {
        unsafe {
            sys::apriltag_detector_destroy(self.td);
            sys::tag36h11_destroy(self.tf);
        }
    }
}

fn bench_detect(c: &mut Criterion) {
    let cfg = config();
    let mut out = Vec::new();
    for &(w, h) in &[(640u32, 480u32), (1280, 960)] {
        let img = frame(w, h, 60.0);
        let view = GrayView::from_gray(&img);
        let mut g = c.benchmark_group(format!("detect_{w}x{h}"));
        g.sample_size(30);

        let mut raw = RawC::new(&cfg);
        assert_eq!(raw.detect(&img), 1);
        g.bench_function("apriltag_c_direct", |b| {
            b.iter(|| black_box(raw.detect(&img)))
        });

        let mut at: Box<dyn Detector> = detect::create("apriltag", &cfg).unwrap();
        at.detect_into(&view, None, &mut out).unwrap();
        assert_eq!(out.len(), 1);
        let center = out[0].center;
        g.bench_function("apriltag_wrapper", |b| {
            b.iter(|| at.detect_into(black_box(&view), None, &mut out).unwrap())
        });
        let roi = Roi::around(center, 1.06 * 60.0 + 8.0, w, h);
        g.bench_function("apriltag_wrapper_roi", |b| {
            b.iter(|| at.detect_into(black_box(&view), roi, &mut out).unwrap())
        });

        if detect::is_available("opencv") {
            let mut cv = detect::create("opencv", &cfg).unwrap();
            g.bench_function("opencv", |b| {
                b.iter(|| cv.detect_into(black_box(&view), None, &mut out).unwrap())
            });
            g.bench_function("opencv_roi", |b| {
                b.iter(|| cv.detect_into(black_box(&view), roi, &mut out).unwrap())
            });
        }
        g.finish();
    }
}

criterion_group!(benches, bench_detect);
criterion_main!(benches);
