//! Shared by the `dataset_*` tests: a small synthetic sequence with known contents.

use image::{GrayImage, Luma};
use std::path::{Path, PathBuf};
use tagloop::camera::{Camera, Distortion, IntrinsicsSpec, Mount};
use tagloop::dataset::*;

pub const W: u32 = 64;
pub const H: u32 = 48;
/// Sequence start: an EuRoC-like epoch, so timestamps have 19 digits as in real files.
pub const T0_NS: u64 = 1_403_636_579_763_555_584;
pub const FRAME_DT_NS: u64 = 33_333_333;
pub const IMU_DT_NS: u64 = 8_333_333;

/// A fresh, empty directory for one test (under cargo's per-target temp dir).
pub fn fresh_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("dataset_tests")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.parent().unwrap()).unwrap();
    d
}

pub fn meta() -> DatasetMeta {
    DatasetMeta {
        format_version: FORMAT_VERSION,
        world_frame: "NED".into(),
        tag_family: "tag36h11".into(),
        tag_id: 0,
        tag_size_m: 0.4,
        plate_height_m: 0.3,
        gravity_mps2: 9.81,
        extra_tags: Vec::new(),
        comment: "synthetic test sequence".into(),
    }
}

pub fn camera() -> Camera {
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
    .unwrap();
    Camera::new(
        k,
        Distortion {
            k1: -0.01,
            k2: 0.001,
            p1: 0.0,
            p2: 0.0,
        },
        &Mount {
            offset_m: [0.02, 0.0, 0.05],
            tilt_deg: [1.0, 0.0, 0.0],
        },
    )
}

pub fn imu_sensor() -> ImuSensor {
    ImuSensor::from_params(
        &tagloop::sensors::SensorParams::default_model().unwrap(),
        "simulated MEMS IMU",
    )
}

/// A gradient that differs per frame, so a frame mix-up is visible.
pub fn image(k: usize) -> GrayImage {
    GrayImage::from_fn(W, H, |x, y| {
        Luma([((x * 3 + y * 2 + k as u32 * 7) % 256) as u8])
    })
}

/// Everything written, for comparison.
pub struct Written {
    pub frames: Vec<u64>,
    pub imu: Vec<ImuRecord>,
    pub altimeter: Vec<AltimeterRecord>,
    pub ground_truth: Vec<GroundTruthRecord>,
    pub target: Vec<TargetRecord>,
    pub tags: Vec<TagTruthRecord>,
}

/// Writes `n_frames` frames at 30 Hz with IMU / ground truth / target at 120 Hz, the
/// altimeter at 20 Hz and one tag row per frame (every third frame invisible, with NaN
/// geometry).
pub fn write_sequence(dir: &Path, n_frames: usize) -> Written {
    let cam = camera();
    let mut w = SequenceWriter::create(
        dir,
        &meta(),
        &CameraSensor::from_camera(&cam, 30.0, "synthetic downward camera"),
        &imu_sensor(),
    )
    .unwrap();
    let mut out = Written {
        frames: vec![],
        imu: vec![],
        altimeter: vec![],
        ground_truth: vec![],
        target: vec![],
        tags: vec![],
    };
    let end_ns = T0_NS + n_frames as u64 * FRAME_DT_NS;
    let mut t = T0_NS;
    let mut next_frame = T0_NS;
    let mut next_alt = T0_NS;
    let mut k_frame = 0;
    while t < end_ns {
        let s = (t - T0_NS) as f64 * 1e-9;
        let imu = ImuRecord {
            t_ns: t,
            gyro_radps: [0.1 * s.sin(), -0.02, 1.0 / 3.0],
            accel_mps2: [0.01, -0.3 * s, -9.81 + 1e-7],
        };
        w.write_imu(&imu).unwrap();
        out.imu.push(imu);
        let gt = GroundTruthRecord::from_euler(
            t,
            [s, 0.5 * s, -3.0 - 0.1 * s],
            [0.05 * s.sin(), -0.03, 0.4 * s - 1.0],
            [1.0, 0.5, -0.1],
        );
        w.write_ground_truth(&gt).unwrap();
        out.ground_truth.push(gt);
        let tg = TargetRecord {
            t_ns: t,
            position_ned_m: [0.9 * s, 0.5 * s, -0.3],
            psi_rad: 0.2 * s,
            speed_mps: 1.0,
            u1_mps2: 0.0,
            u2_radps: 0.2,
        };
        w.write_target(&tg).unwrap();
        out.target.push(tg);
        if t >= next_alt {
            let r = AltimeterRecord {
                t_ns: t,
                range_m: 3.0 + 0.1 * s,
            };
            w.write_altimeter(r.t_ns, Some(r.range_m)).unwrap();
            w.write_altimeter(r.t_ns + 1, None).unwrap(); // no echo: nothing written
            out.altimeter.push(r);
            next_alt += 50_000_000;
        }
        if t >= next_frame && k_frame < n_frames {
            let visible = k_frame % 3 != 2;
            let g = |v: f64| if visible { v } else { f64::NAN };
            let tag = TagTruthRecord {
                t_ns: t,
                id: 0,
                corners_px: [
                    [g(20.0), g(30.5)],
                    [g(40.25), g(30.0)],
                    [g(40.0), g(10.0)],
                    [g(20.0), g(10.0)],
                ],
                center_px: [g(30.0), g(20.0)],
                size_px: g(20.1),
                heading_rad: g(-0.5 + k_frame as f64 * 0.01),
                visible,
            };
            w.write_tag_truth(&tag).unwrap();
            out.tags.push(tag);
            let img = image(k_frame);
            w.write_frame(t, W, H, img.as_raw()).unwrap();
            out.frames.push(t);
            k_frame += 1;
            next_frame += FRAME_DT_NS;
        }
        t += IMU_DT_NS;
    }
    let summary = w.finish().unwrap();
    assert_eq!(summary.frames as usize, n_frames);
    out
}

/// Replaces the first occurrence of `from` in a file.
pub fn edit(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{} lacks `{from}`", path.display());
    std::fs::write(path, text.replacen(from, to, 1)).unwrap();
}

/// The 1-based line number of the first line containing `needle`.
pub fn line_of(path: &Path, needle: &str) -> usize {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .position(|l| l.contains(needle))
        .unwrap()
        + 1
}

/// Copies a directory tree.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

/// Eval options with the shipped estimator stated as a file, so two recordings of the same
/// data (a EuRoC folder and a bag) filter with one set of noise values whatever each of them
/// states: a bag carries IMU noise as covariances (or none) and no bias random walks.
pub fn same_filter() -> tagloop::dataset::eval::EvalOptions {
    tagloop::dataset::eval::EvalOptions {
        estimator: Some(tagloop::estimate::EstimatorParams::default()),
        ..Default::default()
    }
}
