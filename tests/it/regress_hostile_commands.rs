//! Hostile inputs to the file, batch and landing features, one regression test per case:
//! FIFOs and devices as inputs, flags that would be ignored, unbounded scenario values,
//! frame names out of time order, duplicate Monte Carlo parts, values hidden inside good
//! verdicts and unreadable numbers in messages. (Signals and concurrent runs:
//! `regress_signals`.)

use crate::support::dataset::copy_dir;
use crate::support::hostile::{png, sample, scenario_text, scratch, tagloop, Run};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tagloop::params::Validate;

/// Every refusal below happens before any real work; the batch runs are a few short runs.
const T: Duration = Duration::from_secs(120);

fn dir(name: &str) -> PathBuf {
    scratch("regress_hostile_commands", name)
}

fn run(args: &[&str], cwd: &Path) -> Run {
    let r = tagloop(args, cwd, T);
    assert!(r.exited(), "died or hung: {r:#?}");
    r
}

fn mkfifo(path: &Path) {
    let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: mkfifo(3) on a NUL-terminated path this test owns.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
}

#[test]
fn fifo_and_device_inputs_are_refused_by_kind() {
    let d = dir("fifo");
    mkfifo(&d.join("fifo.mcap"));
    mkfifo(&d.join("seqfifo"));
    // A FIFO blocks on open and /dev/zero never ends: both refused before opening.
    run(&["import", "fifo.mcap", "--out", "o1"], &d).assert_error("a FIFO");
    run(&["import", "/dev/zero", "--out", "o2"], &d).assert_error("a character device");
    let r = run(&["eval", "seqfifo"], &d);
    r.assert_error("a FIFO");
    assert!(!r.stderr.contains("missing"), "{r:#?}");
    assert!(!d.join("o1").join("mav0").exists() && !d.join("o2").join("mav0").exists());
}

#[test]
fn sweep_runs_without_latency_sweep_is_refused() {
    let d = dir("sweep_runs");
    let r = run(&["sim", "--sweep-runs", "3", "--out", "o"], &d);
    assert_eq!(r.code, Some(2), "a usage error: {r:#?}");
    assert!(r.stderr.contains("--latency-sweep"), "{r:#?}");
}

#[test]
fn scripted_robot_acceleration_is_bounded_by_name() {
    let d = dir("robot_accel");
    let text = scenario_text("land-moving").replace(
        "table = [[0.0, 0.5, 0.0], [2.0, 0.0, 0.0]]",
        "table = [[0.0, 1e6, 0.0], [2.0, 0.0, 0.0]]",
    );
    assert!(text.contains("1e6"), "the shipped scenario changed");
    std::fs::write(d.join("s.toml"), text).unwrap();
    let r = run(&["sim", "--scenario", "s.toml", "--out", "o"], &d);
    r.assert_error("table[0][1]");
    let limit = tagloop::limits::MAX_ROBOT_ACCEL_MPS2;
    assert!(
        r.stderr.contains(&format!("{limit}")) && r.stderr.contains("1e6"),
        "{r:#?}"
    );
}

#[test]
fn recorded_frame_names_sort_in_time_order() {
    use tagloop::dataset::SequenceWriter;
    let d = dir("names").join("seq");
    let cam = crate::support::dataset::camera();
    let sensor = tagloop::dataset::CameraSensor::from_camera(&cam, 30.0, "test");
    let mut w = SequenceWriter::create(
        &d,
        &crate::support::dataset::meta(),
        &sensor,
        &crate::support::dataset::imu_sensor(),
    )
    .unwrap();
    let (width, height) = (sensor.resolution[0], sensor.resolution[1]);
    let px = vec![0u8; (width * height) as usize];
    let times = [0u64, 34_000_000, 10_034_000_000];
    for t in times {
        w.write_frame(t, width, height, &px).unwrap();
    }
    // The reader needs an IMU stream; level at rest.
    for k in 0..=105u64 {
        w.write_imu(&tagloop::dataset::ImuRecord {
            t_ns: k * 100_000_000,
            gyro_radps: [0.0; 3],
            accel_mps2: [0.0, 0.0, -9.81],
        })
        .unwrap();
    }
    w.finish().unwrap();
    let mut names: Vec<String> = std::fs::read_dir(d.join("mav0/cam0/data"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect();
    names.sort();
    let expected: Vec<String> = times.iter().map(|t| format!("{t:019}.png")).collect();
    assert_eq!(
        names, expected,
        "19-digit names, as EuRoC: name order is time order"
    );
    // And the sequence reads them back.
    let seq = tagloop::dataset::Sequence::open(&d).unwrap();
    assert_eq!(seq.frames_listed(), 3, "{:?}", seq.problems);
}

#[test]
fn image_directories_replay_numeric_names_in_numeric_order() {
    use tagloop::pipeline::replay::{DirImu, ImageDirSource};
    let d = dir("numeric");
    // Unpadded timestamps (a recording made before the names were padded): text order
    // would put 10034000000 before 34000000. Sizes tell the files apart.
    png(40, 30, &d.join("0.png"));
    png(40, 30, &d.join("34000000.png"));
    png(40, 31, &d.join("10034000000.png"));
    let src = ImageDirSource::open(&d, 30.0, None, DirImu::Empty).unwrap();
    // The first image sets the size; the last in time order is the odd one out.
    assert_eq!(src.resolution(), (40, 30));
    let skipped = src.skipped();
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert_eq!(skipped[0].file, "10034000000.png", "{skipped:?}");
    // The camera reader (`live --camera`, `bench latency --source`) lists them the same way.
    let (names, skipped) = camera_frames(&d);
    assert_eq!(names, ["0.png", "34000000.png"]);
    assert!(skipped[0].starts_with("10034000000.png"), "{skipped:?}");
}

/// Every frame an image-directory camera delivers (released at 1 kHz), and what it skipped.
fn camera_frames(d: &std::path::Path) -> (Vec<String>, Vec<String>) {
    use tagloop::live::camera::{FrameSource, ImageDirCamera};
    let mut cam = ImageDirCamera::open(d, 1000.0).unwrap();
    let stop = tagloop::interrupt::StopFlag::never();
    let mut names = Vec::new();
    while let Some(g) = cam.next_frame(&stop).unwrap() {
        names.push(g.name.unwrap_or_default());
    }
    (names, cam.skipped().to_vec())
}

#[test]
fn bench_latency_source_refuses_images_over_the_pixel_limit() {
    use tagloop::pipeline::replay::{DirImu, ImageDirSource};
    let d = dir("huge");
    // 9000 x 9000 = 81 Mpx, over the 8192 x 8192 limit `detect` enforces.
    png(9000, 9000, &d.join("0.png"));
    png(64, 48, &d.join("1.png"));
    let src = ImageDirSource::open(&d, 30.0, None, DirImu::Empty).unwrap();
    assert_eq!(src.resolution(), (64, 48));
    let s = src.skipped();
    assert_eq!(s.len(), 1, "{s:?}");
    let limit = tagloop::limits::MAX_IMAGE_PIXELS.to_string();
    assert!(s[0].reason.contains(&limit), "{}", s[0].reason);
    // The camera reader holds the same limit.
    let (names, skipped) = camera_frames(&d);
    assert_eq!(names, ["1.png"]);
    assert!(skipped[0].contains(&limit), "{skipped:?}");
}

#[test]
fn mc_merge_with_a_duplicate_part_names_the_files_and_writes_nothing() {
    let d = dir("merge_dup");
    let r = run(
        &[
            "mc",
            "hover",
            "--runs",
            "2",
            "--detector",
            "truth",
            "--duration",
            "0.5",
            "--out",
            "parts",
        ],
        &d,
    );
    assert_eq!(r.code, Some(0), "{r:#?}");
    let part = d.join("parts/part-00000-of-00001.parquet");
    std::fs::copy(&part, d.join("parts/part-00000-of-00001-copy.parquet")).unwrap();
    let r = run(&["mc", "merge", "parts"], &d);
    r.assert_error("parts/part-00000-of-00001-copy.parquet and parts/part-00000-of-00001.parquet");
    assert!(!d.join("parts/merged.parquet").exists(), "nothing written");
}

#[test]
fn batch_progress_goes_to_stderr_under_json() {
    let d = dir("progress");
    let r = run(
        &[
            "sim",
            "--runs",
            "3",
            "--detector",
            "truth",
            "--duration",
            "0.5",
            "--json",
            "--out",
            "o",
        ],
        &d,
    );
    assert_eq!(r.code, Some(0), "{r:#?}");
    assert_eq!(r.json_lines().len(), 1, "stdout stays one JSON object");
    assert!(r.stderr.contains("runs 3/3"), "{r:#?}");
}

#[test]
fn plate_and_exposure_errors_name_their_field() {
    let mut t: tagloop::camera::scene::TargetParams =
        tagloop::params::load_embedded("target-landing.toml").unwrap();
    assert!(
        !t.extra_tags.is_empty(),
        "the landing plate has nested tags"
    );
    t.plate_size_m = -1.0;
    let e = t.validate().unwrap_err();
    assert_eq!(e.field, "plate_size_m", "{e:?}");
    // An exposure of 0 s renders black frames: refused, not summarised as "in view".
    let mut c = tagloop::camera::CameraParams::default();
    c.sensor.exposure_time_s = 0.0;
    let e = c.validate().unwrap_err();
    assert!(e.field.contains("exposure_time_s"), "{e:?}");
}

#[test]
fn absurd_altimeter_readings_are_reported_in_errors() {
    let d = dir("altimeter").join("seq");
    copy_dir(&sample(), &d);
    let p = d.join("mav0/altimeter0/data.csv");
    let mut lines: Vec<String> = std::fs::read_to_string(&p)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    let t = lines[5].split(',').next().unwrap().to_string();
    lines[5] = format!("{t},1e300");
    std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    let seq = tagloop::dataset::Sequence::open(&d).unwrap();
    let r = tagloop::dataset::eval::evaluate(&seq, &Default::default())
        .unwrap()
        .report;
    let max = tagloop::limits::MAX_ALTIMETER_RANGE_M;
    let e = r
        .errors
        .iter()
        .find(|e| e.reason.contains("1e300"))
        .unwrap_or_else(|| panic!("{:?}", r.errors));
    assert!(e.reason.contains(&format!("{max}")), "{e}");
    assert_eq!(e.line, Some(6), "{e}");
}

#[test]
fn huge_values_print_in_scientific_notation() {
    let d = dir("readable");
    let r = run(&["sim", "--duration", "1e300", "--out", "o"], &d);
    r.assert_error("--duration");
    assert!(r.stderr.contains("1e300"), "{r:#?}");
    assert!(!r.stderr.contains("00000000000000000000"), "{r:#?}");
    assert_eq!(tagloop::limits::readable(1e300), "1e300");
    assert_eq!(tagloop::limits::readable(-2.5), "-2.5");
}

#[test]
fn a_swept_value_out_of_range_names_the_file_run_and_parameter() {
    let d = dir("sweep_range");
    std::fs::write(
        d.join("sweep.toml"),
        "sampling = \"grid\"\n[params.wind_north_n]\nvalues = [1.0, 1e6]\n",
    )
    .unwrap();
    let r = run(
        &[
            "mc",
            "hover",
            "--runs",
            "2",
            "--sweep",
            "sweep.toml",
            "--detector",
            "truth",
            "--duration",
            "0.3",
            "--out",
            "parts",
        ],
        &d,
    );
    r.assert_error("sweep.toml: run 1: `wind_north_n` = 1e6");
    let limit = tagloop::limits::MAX_GUST_FORCE_N;
    assert!(r.stderr.contains(&format!("{limit}")), "{r:#?}");
}
