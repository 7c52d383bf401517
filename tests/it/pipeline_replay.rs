//! Recorded frames through the real stages: the shipped `datasets/sample` (320x240, 3.5 s,
//! 105 frames, tag 0 in view throughout) as a sequence source and as a plain image directory;
//! damaged inputs; source classification and the errors that name the path.

use std::fs;
use std::path::{Path, PathBuf};
use tagloop::pipeline::replay::{
    build_image_dir_stages, build_sequence_stages, classify_source, ImageDirSource, ReplayConfig,
    ReplayError, ReplayStages, SequenceSource, SourceKind,
};
use tagloop::pipeline::stages::{CameraFrame, Command, DetectedFrame};
use tagloop::pipeline::{CollectSink, Mode, Pipeline, PipelineConfig, Source};

const SAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/datasets/sample");
/// Frames listed in the sample's `cam0/data.csv` (all good).
const SAMPLE_FRAMES: usize = 105;

fn cfg(roi: bool) -> ReplayConfig {
    ReplayConfig {
        scenario: "circle".into(),
        detector: tagloop::detect::DetectorKind::Apriltag,
        roi,
        rate_hz: 30.0,
        max_frames: None,
        synthetic_imu: true,
    }
}

/// A fresh, empty directory for one test (under cargo's per-target temp dir).
fn fresh_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("pipeline_replay")
        .join(name);
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).expect("create temp dir");
    d
}

fn copy_tree(from: &Path, to: &Path) {
    fs::create_dir_all(to).expect("mkdir");
    for e in fs::read_dir(from).expect("read_dir") {
        let e = e.expect("entry");
        let target = to.join(e.file_name());
        if e.file_type().expect("file type").is_dir() {
            copy_tree(&e.path(), &target);
        } else {
            fs::copy(e.path(), &target).expect("copy");
        }
    }
}

fn sample_png(name: &str) -> PathBuf {
    Path::new(SAMPLE).join("mav0/cam0/data").join(name)
}

fn lockstep(frames: u64) -> PipelineConfig {
    PipelineConfig::new(Mode::Lockstep {
        period_ns: 33_333_333,
    })
    .with_max_frames(frames)
}

/// Lockstep run of every frame (asks for more than there are: the source ends the run).
fn lockstep_commands<S: Source<Out = CameraFrame, Feedback = Command>>(
    s: ReplayStages<S>,
) -> Vec<Command> {
    let out = Pipeline::new(
        s.source,
        s.detect,
        s.estimate,
        s.control,
        CollectSink::default(),
        lockstep(10_000),
    )
    .run()
    .expect("lockstep run");
    assert!(
        out.summary.counters.is_conserved(),
        "{:?}",
        out.summary.counters
    );
    out.sink.items.into_iter().map(|c| c.payload).collect()
}

/// Counts of (frames, detections, fused, initialised at the end) running the stages by hand.
fn detect_by_hand<S>(
    mut s: ReplayStages<S>,
    frame: impl Fn(&S, u64) -> Option<CameraFrame>,
) -> (usize, usize, usize, bool) {
    let (mut n, mut det, mut fused, mut init) = (0, 0, 0, false);
    while let Some(f) = frame(&s.source, n as u64) {
        let (detection, roi) = s.detect.detect(&f.image).expect("detect");
        det += usize::from(detection.is_some());
        let d = DetectedFrame {
            t_s: f.t_s,
            detection,
            companions: Vec::new(),
            imu: f.imu,
            feedforward: f.feedforward,
            truth: f.truth,
            roi,
        };
        let e = s.estimate.estimate(&d).expect("estimate");
        fused += usize::from(e.fused);
        init = e.initialized;
        let cmd = s.control.control(&e);
        assert!(cmd.pwm.iter().all(|p| p.is_finite()), "frame {n}: {cmd:?}");
        n += 1;
    }
    (n, det, fused, init)
}

#[test]
fn sample_sequence_frames_imu_and_truth() {
    let s = build_sequence_stages(SAMPLE, &cfg(true)).expect("sample builds");
    let src = &s.source;
    assert_eq!(src.len(), SAMPLE_FRAMES);
    assert!(src.skipped().is_empty(), "{:?}", src.skipped());
    assert_eq!((s.camera.k.width, s.camera.k.height), (320, 240));
    // sensor.yaml's intrinsics, not the scenario camera's.
    assert!((s.camera.k.fx - 190.6805748150736).abs() < 1e-12);
    assert_eq!(s.tag_id, 0);
    assert!(s.notes.is_empty(), "{:?}", s.notes);
    let f0 = src.frame(0).expect("frame 0");
    assert_eq!(f0.t_s, 0.0, "times are relative to the first frame");
    assert_eq!((f0.image.width(), f0.image.height()), (320, 240));
    let mut last_t = f64::NEG_INFINITY;
    let mut n_imu = 0;
    for k in 0..src.len() as u64 {
        let f = src.frame(k).expect("frame");
        // Each frame's IMU lies in (previous frame, this frame], in order.
        for i in &f.imu {
            assert!(
                i.t_s > last_t && i.t_s <= f.t_s + 1e-12,
                "frame {k}: {}",
                i.t_s
            );
            last_t = i.t_s;
        }
        last_t = last_t.max(f.t_s);
        n_imu += f.imu.len();
        // The sample has tags.csv and target0: truth and a moving robot's feedforward.
        assert!(f.truth.visible, "frame {k}: tag truth");
        assert!(
            f.feedforward.speed_mps > 0.1,
            "frame {k}: {:?}",
            f.feedforward
        );
    }
    // 120 Hz IMU over 3.47 s: every sample up to the last frame is handed out once.
    assert!((400..=430).contains(&n_imu), "{n_imu} IMU samples");
    assert!(src.frame(src.len() as u64).is_none(), "end of sequence");
}

#[test]
fn sample_sequence_detects_and_initialises() {
    let s = build_sequence_stages(SAMPLE, &cfg(true)).expect("sample builds");
    let (n, det, fused, init) = detect_by_hand(s, |s: &SequenceSource, k| s.frame(k));
    assert_eq!(n, SAMPLE_FRAMES);
    // `tagloop eval` finds the tag in every frame of the sample (detection rate 1.0); allow a
    // few misses for the ROI path.
    assert!(det >= n * 9 / 10, "tag detected in {det} of {n} frames");
    assert!(fused >= n * 8 / 10, "{fused} of {n} detections fused");
    assert!(init, "EKF initialised");
}

#[test]
fn sample_sequence_flat_out_accounts_for_every_frame() {
    let s = build_sequence_stages(SAMPLE, &cfg(true)).expect("sample builds");
    let n = s.source.len() as u64;
    let out = Pipeline::new(
        s.source,
        s.detect,
        s.estimate,
        s.control,
        CollectSink::default(),
        PipelineConfig::new(Mode::FlatOut).with_max_frames(10_000),
    )
    .run()
    .expect("flat-out run");
    let c = out.summary.counters;
    assert_eq!(
        c.produced, n,
        "the source ends the run at the sequence's end"
    );
    assert!(c.is_conserved(), "{c:?}");
    assert_eq!(out.sink.items.len() as u64, c.completed);
    assert!(c.completed > 0);
}

#[test]
fn sample_sequence_lockstep_is_deterministic() {
    let a = lockstep_commands(build_sequence_stages(SAMPLE, &cfg(true)).expect("build"));
    let b = lockstep_commands(build_sequence_stages(SAMPLE, &cfg(true)).expect("build"));
    assert_eq!(a.len(), SAMPLE_FRAMES, "one command per good frame");
    assert_eq!(a, b, "same sequence, same commands");
    // The controller ran on the estimate, not only the pre-initialisation hover command.
    let first = a[0].pwm;
    assert!(a.iter().any(|c| c.pwm != first), "commands never change");
}

#[test]
fn max_frames_bounds_the_preload() {
    let mut c = cfg(false);
    c.max_frames = Some(20);
    let s = build_sequence_stages(SAMPLE, &c).expect("build");
    assert_eq!(s.source.len(), 20);
    assert!(s.source.truncated());
}

#[test]
fn truncated_and_corrupt_pngs_are_skipped_and_named() {
    let dir = fresh_dir("damaged_sequence");
    copy_tree(Path::new(SAMPLE), &dir);
    let data = dir.join("mav0/cam0/data");
    let mut names: Vec<String> = fs::read_dir(&data)
        .expect("data dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort_by_key(|n| {
        n.trim_end_matches(".png")
            .parse::<u64>()
            .unwrap_or(u64::MAX)
    });
    // Frame 10: cut in half (no IEND: skipped at open). Frame 20: garbage inside with the
    // header and the trailing IEND kept (passes the probe, fails to decode).
    let cut = data.join(&names[10]);
    let bytes = fs::read(&cut).expect("png");
    fs::write(&cut, &bytes[..bytes.len() / 2]).expect("truncate");
    let bad = data.join(&names[20]);
    let mut bytes = fs::read(&bad).expect("png");
    let n = bytes.len();
    for b in &mut bytes[64..n - 64] {
        *b = 0x5a;
    }
    fs::write(&bad, &bytes).expect("corrupt");

    let full = build_sequence_stages(SAMPLE, &cfg(false)).expect("sample");
    let s = build_sequence_stages(&dir, &cfg(false)).expect("damaged sequence still opens");
    assert_eq!(s.source.len(), SAMPLE_FRAMES - 2);
    let skipped: Vec<String> = s.source.skipped().iter().map(|p| p.to_string()).collect();
    assert_eq!(skipped.len(), 2, "{skipped:?}");
    assert!(
        skipped[0].contains(&names[10]) && skipped[0].contains("truncated PNG"),
        "{skipped:?}"
    );
    assert!(
        skipped[1].contains(&names[20]) && skipped[1].contains("decode"),
        "{skipped:?}"
    );
    // A skipped frame's IMU samples go to the next good frame: none is lost.
    let imu = |src: &SequenceSource| -> usize {
        (0..src.len() as u64)
            .map(|k| src.frame(k).map_or(0, |f| f.imu.len()))
            .sum()
    };
    assert_eq!(imu(&s.source), imu(&full.source));
    let cmds = lockstep_commands(s);
    assert_eq!(
        cmds.len(),
        SAMPLE_FRAMES - 2,
        "the run completes without them"
    );
}

/// The sample's first `n` PNGs copied into a plain directory as `img_NNN.png`.
fn image_dir(name: &str, n: usize) -> PathBuf {
    let dir = fresh_dir(name);
    let mut frames: Vec<u64> = fs::read_dir(Path::new(SAMPLE).join("mav0/cam0/data"))
        .expect("data dir")
        .filter_map(|e| {
            let e = e.ok()?;
            e.file_name().to_str()?.strip_suffix(".png")?.parse().ok()
        })
        .collect();
    frames.sort_unstable();
    for (k, t) in frames.iter().take(n).enumerate() {
        fs::copy(
            sample_png(&format!("{t}.png")),
            dir.join(format!("img_{k:03}.png")),
        )
        .expect("copy png");
    }
    dir
}

#[test]
fn image_directory_runs_and_detects() {
    let dir = image_dir("images", 30);
    // Not images, a broken PNG, and one of another size: ignored or skipped, never fatal.
    fs::write(dir.join("notes.txt"), "not an image").expect("write");
    fs::write(dir.join("img_015b.png"), b"\x89PNG\r\n\x1a\nbroken").expect("write");
    image::GrayImage::new(64, 48)
        .save(dir.join("img_016b.PNG"))
        .expect("small png");
    let s = build_image_dir_stages(&dir, &cfg(true)).expect("image dir builds");
    assert_eq!(s.source.files(), 32);
    assert_eq!(s.source.len(), 30);
    assert_eq!(s.source.resolution(), (320, 240));
    let skipped: Vec<String> = s.source.skipped().iter().map(|p| p.to_string()).collect();
    assert_eq!(skipped.len(), 2, "{skipped:?}");
    assert!(skipped[0].contains("img_015b.png"), "{skipped:?}");
    assert!(
        skipped[1].contains("img_016b.PNG") && skipped[1].contains("64x48"),
        "{skipped:?}"
    );
    let f3 = s.source.frame(3).expect("frame 3");
    assert!((f3.t_s - 0.1).abs() < 1e-12, "t = k / rate");
    assert!(!f3.truth.visible);
    // One synthetic level-at-rest IMU sample at the frame time.
    assert_eq!(f3.imu.len(), 1);
    assert_eq!(f3.imu[0].t_s, f3.t_s);
    assert_eq!(f3.imu[0].gyro_radps, nalgebra::Vector3::zeros());
    assert!(f3.imu[0].accel_mps2.z < -9.0);
    assert_eq!(s.camera.k.width, 320);
    assert!(s.notes[0].contains("synthetic"), "{:?}", s.notes);

    let (n, det, fused, init) = detect_by_hand(s, |s: &ImageDirSource, k| s.frame(k));
    assert_eq!(n, 30);
    assert!(det >= 27, "tag detected in {det} of {n} images");
    // Vision only: the level-at-rest input is wrong by the recorded motion (0.5 m/s on a
    // 2 m circle), which the process noise absorbs; most detections must still pass the gate.
    assert!(init, "EKF initialised");
    assert!(fused >= 20, "{fused} of {det} detections fused");

    let s = build_image_dir_stages(&dir, &cfg(true)).expect("image dir builds");
    let cmds = lockstep_commands(s);
    assert_eq!(cmds.len(), 30);
    assert!(cmds.iter().all(|c| c.pwm.iter().all(|p| p.is_finite())));
}

#[test]
fn image_directory_without_imu_never_starts_the_ekf() {
    // The EKF has no time base before its first IMU sample: every detection is rejected.
    let dir = image_dir("images_no_imu", 10);
    let mut c = cfg(true);
    c.synthetic_imu = false;
    let s = build_image_dir_stages(&dir, &c).expect("image dir builds");
    assert!(s.source.frame(0).expect("frame").imu.is_empty());
    let (n, det, fused, init) = detect_by_hand(s, |s: &ImageDirSource, k| s.frame(k));
    assert_eq!((n, det), (10, 10));
    assert_eq!((fused, init), (0, false));
}

#[test]
fn sources_are_classified_and_bad_paths_named() {
    assert_eq!(
        classify_source("render").expect("render"),
        SourceKind::Render
    );
    assert_eq!(
        classify_source(SAMPLE).expect("sample"),
        SourceKind::Sequence(PathBuf::from(SAMPLE))
    );
    let imgs = image_dir("classify", 2);
    let arg = imgs.to_str().expect("utf-8 path");
    assert_eq!(
        classify_source(arg).expect("dir"),
        SourceKind::ImageDir(imgs.clone())
    );

    let missing = fresh_dir("classify_missing").join("nope");
    let m = missing.to_str().expect("utf-8 path");
    let e = classify_source(m).expect_err("missing path");
    assert!(matches!(e, ReplayError::NotFound { .. }), "{e}");
    assert!(e.to_string().contains(m), "{e}");
    let e = build_image_dir_stages(&missing, &cfg(false))
        .err()
        .expect("missing dir");
    assert!(e.to_string().contains(m), "{e}");
    let e = build_sequence_stages(&missing, &cfg(false))
        .err()
        .expect("missing sequence");
    assert!(e.to_string().contains(m), "{e}");

    // A file that is no bag is a video file, for OpenCV to decode.
    let file = imgs.join("img_000.png");
    let f = file.to_str().expect("utf-8");
    assert_eq!(
        classify_source(f).expect("a file"),
        SourceKind::Camera(f.to_string())
    );
    assert_eq!(
        classify_source("/dev/video9").expect("a device"),
        SourceKind::Camera("/dev/video9".into())
    );

    let empty = fresh_dir("no_pngs");
    fs::write(empty.join("readme.txt"), "no images here").expect("write");
    let e = build_image_dir_stages(&empty, &cfg(false))
        .err()
        .expect("no pngs");
    assert!(matches!(e, ReplayError::NoImages { .. }), "{e}");
    assert!(
        e.to_string().contains(empty.to_str().expect("utf-8")),
        "{e}"
    );

    // Only broken PNGs: an error naming the directory and the first problem.
    fs::write(empty.join("a.png"), b"nope").expect("write");
    let e = build_image_dir_stages(&empty, &cfg(false))
        .err()
        .expect("no usable pngs");
    assert!(matches!(e, ReplayError::NoUsableImages { .. }), "{e}");
    assert!(e.to_string().contains("a.png"), "{e}");
}
