//! Sequence decoding throughput at 640x480 (target: eval >= 150 frames/s on a 2-core
//! machine). Criterion reports frames/s as "elements/s": ordered parallel decode
//! (`for_each_frame_in_order`) against one-by-one `Sequence::decode`, for a clean rendered-
//! like image and for the same image with per-pixel sensor noise (PNG's worst realistic case).
// criterion_group! defines public functions without doc comments.
#![allow(missing_docs)]

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use image::{GrayImage, Luma};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tagloop::camera::{Camera, IntrinsicsSpec};
use tagloop::dataset::*;

const W: u32 = 640;
const H: u32 = 480;
const FRAMES: usize = 48;

/// Shaded ground with a tag-like 8x8 block pattern that moves per frame, plus optional
/// uniform noise of +-`noise` gray levels.
fn frame(k: usize, noise: u8, rng: &mut ChaCha8Rng) -> GrayImage {
    GrayImage::from_fn(W, H, |x, y| {
        let base = 90 + (x / 8 + y / 6) as i32 % 40;
        let (cx, cy) = (200 + 3 * k as u32, 150 + 2 * k as u32);
        let v = if x >= cx && x < cx + 160 && y >= cy && y < cy + 160 {
            let (i, j) = ((x - cx) / 20, (y - cy) / 20);
            if i == 0 || j == 0 || i == 7 || j == 7 || (i * 3 + j * 5) % 7 < 3 {
                20
            } else {
                235
            }
        } else {
            base
        };
        let n = if noise > 0 {
            rng.gen_range(-(noise as i32)..=noise as i32)
        } else {
            0
        };
        Luma([(v + n).clamp(0, 255) as u8])
    })
}

fn make_sequence(name: &str, noise: u8) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("tagloop_bench_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let k = IntrinsicsSpec {
        width: W,
        height: H,
        hfov_deg: Some(80.0),
        fx: None,
        fy: None,
        cx: None,
        cy: None,
    }
    .resolve()
    .expect("intrinsics");
    let meta = DatasetMeta {
        format_version: FORMAT_VERSION,
        world_frame: "NED".into(),
        tag_family: "tag36h11".into(),
        tag_id: 0,
        tag_size_m: 0.4,
        plate_height_m: 0.3,
        gravity_mps2: 9.81,
        extra_tags: Vec::new(),
        comment: "bench".into(),
    };
    let imu = ImuSensor::from_params(
        &tagloop::sensors::SensorParams::default_model().expect("sensors"),
        "bench",
    );
    let mut w = SequenceWriter::create(
        &dir,
        &meta,
        &CameraSensor::from_camera(&Camera::ideal(k), 30.0, "bench"),
        &imu,
    )
    .expect("create");
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for i in 0..FRAMES {
        let t = 1_000_000_000 + i as u64 * 33_333_333;
        w.write_imu(&ImuRecord {
            t_ns: t,
            gyro_radps: [0.0; 3],
            accel_mps2: [0.0, 0.0, -9.81],
        })
        .expect("imu");
        w.write_frame(t, W, H, frame(i, noise, &mut rng).as_raw())
            .expect("frame");
    }
    w.finish().expect("finish");
    dir
}

/// Stand-in for the detector's per-frame work: a 3x3 gradient-magnitude pass (the first
/// stage of a quad detector), a few hundred microseconds at 640x480.
fn work(img: &GrayImage) -> u64 {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let p = img.as_raw();
    let mut acc = 0u64;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let gx = p[y * w + x + 1] as i32 - p[y * w + x - 1] as i32;
            let gy = p[(y + 1) * w + x] as i32 - p[(y - 1) * w + x] as i32;
            acc += (gx.abs() + gy.abs()) as u64;
        }
    }
    acc
}

fn decode(c: &mut Criterion) {
    for (name, noise) in [("clean", 0u8), ("noisy", 4u8)] {
        let dir = make_sequence(name, noise);
        let seq = Sequence::open(&dir).expect("open");
        assert!(seq.problems.is_empty());
        let mut g = c.benchmark_group(format!("decode_640x480_{name}"));
        g.throughput(Throughput::Elements(FRAMES as u64));
        g.sample_size(10);
        g.bench_function("parallel_in_order_window8", |b| {
            b.iter(|| {
                for_each_frame_in_order(&seq, 8, |_, r| {
                    black_box(r.expect("decode").as_raw()[0]);
                    Ok::<(), ()>(())
                })
                .expect("consume")
            })
        });
        g.bench_function("sequential", |b| {
            b.iter(|| {
                for i in 0..seq.frames.len() {
                    black_box(seq.decode(i).expect("decode").as_raw()[0]);
                }
            })
        });
        g.bench_function("parallel_in_order_window8_with_work", |b| {
            b.iter(|| {
                for_each_frame_in_order(&seq, 8, |_, r| {
                    black_box(work(&r.expect("decode")));
                    Ok::<(), ()>(())
                })
                .expect("consume")
            })
        });
        g.bench_function("sequential_with_work", |b| {
            b.iter(|| {
                for i in 0..seq.frames.len() {
                    black_box(work(&seq.decode(i).expect("decode")));
                }
            })
        });
        g.finish();
        let _ = std::fs::remove_dir_all(&dir);
    }
}

criterion_group!(benches, decode);
criterion_main!(benches);
