//! Bad input: each case a clear error or a named skip, nothing else lost, no panic.

use crate::support::dataset::*;
use std::fs;
use std::path::Path;
use tagloop::dataset::format::paths;
use tagloop::dataset::*;

fn png_path(dir: &Path, t_ns: u64) -> std::path::PathBuf {
    dir.join(paths::CAM0_DATA).join(format!("{t_ns}.png"))
}

fn problems_for<'a>(seq: &'a Sequence, file: &str) -> Vec<&'a Problem> {
    seq.problems.iter().filter(|p| p.file == file).collect()
}

#[test]
fn missing_png_is_skipped_and_named() {
    let dir = fresh_dir("missing_png");
    let w = write_sequence(&dir, 6);
    fs::remove_file(png_path(&dir, w.frames[2])).unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(seq.frames.len(), 5, "the other frames are kept");
    assert_eq!(seq.frames_listed(), 6);
    assert_eq!(seq.skipped_frames.len(), 1);
    let s = &seq.skipped_frames[0];
    assert_eq!(s.t_ns, w.frames[2]);
    assert_eq!(
        s.problem.file,
        format!("mav0/cam0/data/{}.png", w.frames[2])
    );
    assert!(
        s.problem.reason.contains("missing image"),
        "{}",
        s.problem.reason
    );
    assert!(
        s.problem.reason.contains("data.csv line 4"),
        "{}",
        s.problem.reason
    );
    assert_eq!(seq.problems, vec![s.problem.clone()]);
    // The frame's tag truth stays (eval reports the frame as skipped, not the truth as bad).
    assert_eq!(seq.tags.as_ref().unwrap().len(), 6);
    // A file deleted after open is a decode problem, not a panic.
    fs::remove_file(png_path(&dir, w.frames[0])).unwrap();
    let e = seq.decode(0).unwrap_err();
    assert!(e.reason.contains("missing image") && e.file.ends_with(".png"));
}

#[test]
fn truncated_png_is_skipped_and_named() {
    let dir = fresh_dir("truncated_png");
    let w = write_sequence(&dir, 5);
    let p = png_path(&dir, w.frames[3]);
    let bytes = fs::read(&p).unwrap();
    fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    // A 10-byte stub too.
    fs::write(png_path(&dir, w.frames[1]), &bytes[..10]).unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(seq.frames.len(), 3);
    let reasons: Vec<&str> = seq
        .skipped_frames
        .iter()
        .map(|s| s.problem.reason.as_str())
        .collect();
    assert_eq!(seq.skipped_frames[0].t_ns, w.frames[1]);
    assert_eq!(seq.skipped_frames[1].t_ns, w.frames[3]);
    assert!(
        reasons.iter().all(|r| r.contains("truncated PNG")),
        "{reasons:?}"
    );
    for (k, f) in seq.frames.iter().enumerate() {
        assert!(seq.decode(k).is_ok(), "{}", f.file);
    }
}

#[test]
fn corrupt_png_body_fails_at_decode_with_a_named_problem() {
    let dir = fresh_dir("corrupt_png");
    let w = write_sequence(&dir, 3);
    let p = png_path(&dir, w.frames[1]);
    let mut bytes = fs::read(&p).unwrap();
    // Keep signature, IHDR and the IEND trailer; scramble the image data in between.
    let n = bytes.len();
    for b in &mut bytes[41..n - 12] {
        *b ^= 0x5A;
    }
    fs::write(&p, &bytes).unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(seq.frames.len(), 3, "the probe cannot see a corrupt body");
    let mut ok = 0;
    let mut bad = Vec::new();
    for_each_frame_in_order(&seq, 2, |i, r| -> Result<(), ()> {
        match r {
            Ok(_) => ok += 1,
            Err(p) => bad.push((i, p)),
        }
        Ok(())
    })
    .unwrap();
    assert_eq!(ok, 2);
    assert_eq!(bad.len(), 1);
    assert_eq!(bad[0].0, 1);
    assert!(bad[0].1.file.ends_with(&format!("{}.png", w.frames[1])));
    assert!(
        bad[0].1.reason.contains("cannot decode"),
        "{}",
        bad[0].1.reason
    );
}

#[test]
fn malformed_csv_row_names_file_and_line() {
    let dir = fresh_dir("malformed_row");
    let w = write_sequence(&dir, 4);
    let imu = dir.join(paths::IMU0_CSV);
    let victim = w.imu[5].t_ns.to_string();
    let line = line_of(&imu, &victim);
    let text = fs::read_to_string(&imu).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[line - 1] = format!("{victim},0.1,abc,0.3,0.0,0.0,-9.8");
    lines[line] = "12345,1,2".into(); // wrong field count on the next line
    fs::write(&imu, lines.join("\n") + "\n").unwrap();
    let gt = dir.join(paths::GROUND_TRUTH_CSV);
    let gt_line = line_of(&gt, &w.ground_truth[2].t_ns.to_string());
    let gtext = fs::read_to_string(&gt).unwrap();
    let mut glines: Vec<String> = gtext.lines().map(String::from).collect();
    glines[gt_line - 1] = {
        let mut f: Vec<&str> = glines[gt_line - 1].split(',').collect();
        f[2] = "nan";
        f.join(",")
    };
    fs::write(&gt, glines.join("\n") + "\n").unwrap();

    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(
        seq.imu.len(),
        w.imu.len() - 2,
        "only the two bad rows are lost"
    );
    let p = problems_for(&seq, paths::IMU0_CSV);
    assert_eq!(p.len(), 2, "{p:?}");
    assert_eq!(p[0].line, Some(line));
    assert!(
        p[0].reason
            .contains("`w_RS_S_y` = `abc` is not a finite number"),
        "{}",
        p[0].reason
    );
    assert_eq!(p[1].line, Some(line + 1));
    assert!(
        p[1].reason.contains("expected 7 fields, found 3"),
        "{}",
        p[1].reason
    );
    let g = problems_for(&seq, paths::GROUND_TRUTH_CSV);
    assert_eq!(g.len(), 1, "{g:?}");
    assert_eq!(g[0].line, Some(gt_line));
    assert!(g[0].reason.contains("p_RS_R_y"), "{}", g[0].reason);
    // The JSON shape of the `errors` list.
    let json = serde_json::to_value(p[0]).unwrap();
    assert_eq!(json["file"], "mav0/imu0/data.csv");
    assert_eq!(json["line"], line);
    assert!(json["reason"].is_string());
}

#[test]
fn non_monotonic_timestamps_are_named_and_skipped() {
    let dir = fresh_dir("non_monotonic");
    let w = write_sequence(&dir, 5);
    // Swap two cam0 rows: frame 3 now comes before frame 2.
    let cam = dir.join(paths::CAM0_CSV);
    let text = fs::read_to_string(&cam).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines.swap(3, 4);
    fs::write(&cam, lines.join("\n") + "\n").unwrap();
    // And an IMU row that goes back in time.
    let imu = dir.join(paths::IMU0_CSV);
    let l = line_of(&imu, &w.imu[8].t_ns.to_string());
    edit(
        &imu,
        &format!("{},", w.imu[8].t_ns),
        &format!("{},", w.imu[2].t_ns),
    );
    let seq = Sequence::open(&dir).unwrap();
    let t: Vec<u64> = seq.frames.iter().map(|f| f.t_ns).collect();
    assert_eq!(t, vec![w.frames[0], w.frames[1], w.frames[3], w.frames[4]]);
    let p = problems_for(&seq, paths::CAM0_CSV);
    assert_eq!(p.len(), 1, "{p:?}");
    assert_eq!(p[0].line, Some(5));
    assert!(p[0].reason.contains("goes back"), "{}", p[0].reason);
    let q = problems_for(&seq, paths::IMU0_CSV);
    assert_eq!(q.len(), 1, "{q:?}");
    assert_eq!(q[0].line, Some(l));
    assert!(seq.imu.windows(2).all(|w| w[0].t_ns < w[1].t_ns));
    assert_eq!(seq.imu.len(), w.imu.len() - 1);
    // The skipped frame's tag row is named too (its frame is no longer listed).
    let tags = problems_for(&seq, paths::CAM0_TAGS);
    assert_eq!(tags.len(), 1);
    assert!(tags[0].reason.contains("no frame at"));
}

#[test]
fn duplicate_timestamps_are_named_and_skipped() {
    let dir = fresh_dir("duplicate");
    let w = write_sequence(&dir, 4);
    let alt = dir.join(paths::ALTIMETER0_CSV);
    let mut text = fs::read_to_string(&alt).unwrap();
    let dup_line = text.lines().count() + 1;
    let last = w.altimeter.last().unwrap();
    text.push_str(&format!("{},9.99\n", last.t_ns));
    fs::write(&alt, text).unwrap();
    let tags = dir.join(paths::CAM0_TAGS);
    let mut t = fs::read_to_string(&tags).unwrap();
    let second = t.lines().nth(2).unwrap().to_string();
    t.push_str(&second);
    t.push('\n');
    fs::write(&tags, t).unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(
        seq.altimeter.as_ref().unwrap(),
        &w.altimeter,
        "first value kept"
    );
    let p = problems_for(&seq, paths::ALTIMETER0_CSV);
    assert_eq!(p.len(), 1);
    assert_eq!(p[0].line, Some(dup_line));
    assert!(
        p[0].reason
            .contains(&format!("duplicate timestamp {} ns", last.t_ns)),
        "{}",
        p[0].reason
    );
    let q = problems_for(&seq, paths::CAM0_TAGS);
    assert_eq!(q.len(), 1, "{q:?}");
    assert_eq!(seq.tags.as_ref().unwrap().len(), 4);
}

#[test]
fn image_size_differing_from_sensor_yaml() {
    let dir = fresh_dir("image_size");
    let w = write_sequence(&dir, 4);
    // One odd frame: skipped and named.
    let odd = image::GrayImage::new(W / 2, H);
    odd.save(png_path(&dir, w.frames[2])).unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(seq.frames.len(), 3);
    let r = &seq.skipped_frames[0].problem.reason;
    assert!(
        r.contains("image is 32x48 but mav0/cam0/sensor.yaml resolution is 64x48"),
        "{r}"
    );
    // Without the probe, decode catches it.
    let lazy = Sequence::open_with(
        &dir,
        &ReadOptions {
            probe_images: false,
            ..ReadOptions::default()
        },
    )
    .unwrap();
    assert_eq!(lazy.frames.len(), 4);
    assert!(lazy
        .decode(2)
        .unwrap_err()
        .reason
        .contains("image is 32x48"));
    // All frames disagree: a clear error, not an empty evaluation.
    edit(
        &dir.join(paths::CAM0_SENSOR),
        "resolution: [64, 48]",
        "resolution: [640, 480]",
    );
    let e = Sequence::open(&dir).unwrap_err();
    assert!(matches!(e, DatasetError::Empty { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("none of the 4 listed frames is readable"),
        "{msg}"
    );
    assert!(msg.contains("resolution is 640x480"), "{msg}");
}

#[test]
fn missing_sensor_yaml_fields_are_named() {
    let dir = fresh_dir("missing_field");
    write_sequence(&dir, 2);
    let cam = dir.join(paths::CAM0_SENSOR);
    let original = fs::read_to_string(&cam).unwrap();
    for field in [
        "sensor_type",
        "T_BS",
        "rate_hz",
        "resolution",
        "camera_model",
        "intrinsics",
        "distortion_model",
        "distortion_coefficients",
    ] {
        let text: String = original
            .lines()
            .filter(|l| !l.starts_with(&format!("{field}:")))
            .filter(|l| field != "T_BS" || !(l.starts_with("  ") || l.starts_with("    ")))
            .map(|l| format!("{l}\n"))
            .collect();
        fs::write(&cam, text).unwrap();
        let e = Sequence::open(&dir).unwrap_err();
        match &e {
            DatasetError::MissingField { path, field: f } => {
                assert_eq!(f, field);
                assert!(path.ends_with(paths::CAM0_SENSOR));
            }
            other => panic!("{field}: {other}"),
        }
        assert!(e.to_string().contains(&format!("missing field `{field}`")));
    }
    // A present but wrong field names the field and the line.
    fs::write(&cam, original.replace("intrinsics: [", "intrinsics: [1, ")).unwrap();
    let e = Sequence::open(&dir).unwrap_err().to_string();
    assert!(
        e.contains("field `intrinsics`") && e.contains("expected 4 numbers, got 5"),
        "{e}"
    );
    fs::write(&cam, original.replace("pinhole", "omni")).unwrap();
    let e = Sequence::open(&dir).unwrap_err().to_string();
    assert!(e.contains("`omni` is not supported"), "{e}");
    fs::write(&cam, &original).unwrap();
    // The IMU's sensor.yaml too.
    let imu = dir.join(paths::IMU0_SENSOR);
    let t = fs::read_to_string(&imu).unwrap();
    fs::write(&imu, t.replace("rate_hz:", "rate:")).unwrap();
    let e = Sequence::open(&dir).unwrap_err().to_string();
    assert!(
        e.contains("imu0/sensor.yaml") && e.contains("missing field `rate_hz`"),
        "{e}"
    );
    // Syntax errors give the line.
    fs::write(
        &imu,
        t.replace("sensor_type: imu", "sensor_type: imu\n    stray: 1"),
    )
    .unwrap();
    let e = Sequence::open(&dir).unwrap_err();
    assert!(matches!(e, DatasetError::Yaml { line: 3, .. }), "{e}");
}

#[test]
fn empty_sequence_is_a_clear_error() {
    let dir = fresh_dir("empty");
    write_sequence(&dir, 2);
    let cam = dir.join(paths::CAM0_CSV);
    fs::write(&cam, "#timestamp [ns],filename\n").unwrap();
    let e = Sequence::open(&dir).unwrap_err();
    assert!(matches!(e, DatasetError::Empty { .. }), "{e}");
    assert!(e.to_string().contains("no frames listed"), "{e}");
    // A writer that wrote nothing leaves exactly that.
    let d2 = fresh_dir("empty_writer");
    SequenceWriter::create(
        &d2,
        &meta(),
        &CameraSensor::from_camera(&camera(), 30.0, "x"),
        &imu_sensor(),
    )
    .unwrap()
    .finish()
    .unwrap();
    let e = Sequence::open(&d2).unwrap_err();
    assert!(matches!(e, DatasetError::Empty { .. }), "{e}");
    // No directory, no cam0 list, no IMU: named.
    let e = Sequence::open(dir.join("nope")).unwrap_err();
    assert!(matches!(e, DatasetError::Missing { .. }), "{e}");
    let d3 = fresh_dir("no_imu");
    write_sequence(&d3, 2);
    fs::write(d3.join(paths::IMU0_CSV), "").unwrap();
    let e = Sequence::open(&d3).unwrap_err();
    assert!(e.to_string().contains("no IMU samples"), "{e}");
    fs::remove_file(d3.join(paths::IMU0_CSV)).unwrap();
    let e = Sequence::open(&d3).unwrap_err();
    assert!(matches!(e, DatasetError::Missing { .. }) && e.to_string().contains("imu0/data.csv"));
}

#[test]
fn imu_gap_is_reported() {
    let dir = fresh_dir("imu_gap");
    let w = write_sequence(&dir, 40);
    let imu = dir.join(paths::IMU0_CSV);
    // Remove 0.6 s of samples (72 at 120 Hz) from the middle.
    let (a, b) = (w.imu[30].t_ns, w.imu[103].t_ns);
    let text = fs::read_to_string(&imu).unwrap();
    let kept: String = text
        .lines()
        .filter(|l| {
            l.split(',')
                .next()
                .and_then(|t| t.parse::<u64>().ok())
                .is_none_or(|t| t <= a || t >= b)
        })
        .map(|l| format!("{l}\n"))
        .collect();
    fs::write(&imu, kept).unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(
        seq.imu_gaps,
        vec![ImuGap {
            start_ns: a,
            end_ns: b
        }]
    );
    let p = problems_for(&seq, paths::IMU0_CSV);
    assert_eq!(p.len(), 1, "{p:?}");
    assert_eq!(
        p[0].line,
        Some(33),
        "header + 31 samples, then the sample after the gap"
    );
    assert!(
        p[0].reason.contains("IMU gap of 0.608 s"),
        "{}",
        p[0].reason
    );
    assert_eq!(
        seq.frames.len(),
        40,
        "frames in the gap are kept (the filter coasts)"
    );
    // Gaps just under the threshold are not reported.
    let tolerant = Sequence::open_with(
        &dir,
        &ReadOptions {
            max_imu_gap_s: 0.7,
            imu_gap_periods: f64::INFINITY,
            ..ReadOptions::default()
        },
    )
    .unwrap();
    assert!(tolerant.imu_gaps.is_empty() && tolerant.problems.is_empty());
}

#[test]
fn optional_files_may_be_absent() {
    let dir = fresh_dir("optional");
    write_sequence(&dir, 3);
    for rel in [
        paths::DATASET_YAML,
        paths::GROUND_TRUTH_CSV,
        paths::TARGET0_CSV,
        paths::CAM0_TAGS,
        paths::ALTIMETER0_CSV,
    ] {
        fs::remove_file(dir.join(rel)).unwrap();
    }
    let seq = Sequence::open(&dir).unwrap();
    assert!(seq.problems.is_empty(), "{:?}", seq.problems);
    assert!(seq.meta.is_none() && seq.ground_truth.is_none() && seq.target.is_none());
    assert!(seq.tags.is_none() && seq.altimeter.is_none());
    assert!(seq.ground_truth_at(seq.frames[0].t_ns).is_none());
    assert!(seq.tags_at(seq.frames[0].t_ns).is_empty());
    assert_eq!(seq.frames.len(), 3);
}

/// EuRoC's own files: sensor.yaml text as shipped with MH_01_easy (cam0, imu0), CRLF line
/// endings, the real header spellings (ground truth without `[ns]`, spaces after commas).
#[test]
fn euroc_files_and_header_variants_are_accepted() {
    let dir = fresh_dir("euroc");
    write_sequence(&dir, 3);
    fs::remove_file(dir.join(paths::DATASET_YAML)).unwrap();
    fs::write(
        dir.join(paths::CAM0_SENSOR),
        "# General sensor definitions.\r\nsensor_type: camera\r\ncomment: VI-Sensor cam0 (MT9M034)\r\n\r\n# Sensor extrinsics wrt. the body-frame.\r\nT_BS:\r\n  cols: 4\r\n  rows: 4\r\n  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,\r\n         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,\r\n        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,\r\n         0.0, 0.0, 0.0, 1.0]\r\n\r\n# Camera specific definitions.\r\nrate_hz: 20\r\nresolution: [64, 48]\r\ncamera_model: pinhole\r\nintrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv\r\ndistortion_model: radial-tangential\r\ndistortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\r\n",
    )
    .unwrap();
    fs::write(
        dir.join(paths::IMU0_SENSOR),
        "#Default imu sensor yaml file\nsensor_type: imu\ncomment: VI-Sensor IMU (ADIS16448)\n\n# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.0,\n         0.0, 1.0, 0.0, 0.0,\n         0.0, 0.0, 1.0, 0.0,\n         0.0, 0.0, 0.0, 1.0]\nrate_hz: 200\n\n# inertial sensor noise model parameters (static)\ngyroscope_noise_density: 1.6968e-04     # [ rad / s / sqrt(Hz) ]   ( gyro \"white noise\" )\ngyroscope_random_walk: 1.9393e-05       # [ rad / s^2 / sqrt(Hz) ] ( gyro bias diffusion )\naccelerometer_noise_density: 2.0000e-3  # [ m / s^2 / sqrt(Hz) ]  ( accel \"white noise\" )\naccelerometer_random_walk: 3.0000e-3    # [ m / s^3 / sqrt(Hz) ].  ( accel bias diffusion )\n",
    )
    .unwrap();
    // Real EuRoC ground-truth header (`#timestamp` without unit) and CRLF rows.
    let gt = dir.join(paths::GROUND_TRUTH_CSV);
    let text = fs::read_to_string(&gt).unwrap();
    let (_, rows) = text.split_once('\n').unwrap();
    let euroc_header = "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]";
    fs::write(
        &gt,
        format!("{euroc_header}\r\n{}", rows.replace('\n', "\r\n")),
    )
    .unwrap();
    // IMU header spelled without units, spaces after commas.
    let imu = dir.join(paths::IMU0_CSV);
    let text = fs::read_to_string(&imu).unwrap();
    let (_, rows) = text.split_once('\n').unwrap();
    fs::write(
        &imu,
        format!("#timestamp, w_RS_S_x, w_RS_S_y, w_RS_S_z, a_RS_S_x, a_RS_S_y, a_RS_S_z\n{rows}"),
    )
    .unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert!(seq.problems.is_empty(), "{:?}", seq.problems);
    assert!(seq.meta.is_none());
    assert_eq!(seq.camera.intrinsics, [458.654, 457.296, 367.215, 248.375]);
    assert_eq!(seq.camera.comment, "VI-Sensor cam0 (MT9M034)");
    assert_eq!(seq.imu_sensor.rate_hz, 200.0);
    assert_eq!(seq.imu_sensor.accelerometer_random_walk, Some(3.0e-3));
    assert_eq!(seq.ground_truth.as_ref().unwrap().len(), seq.imu.len());
    // A header whose names do not match is reported once, and the columns still read.
    fs::write(
        &imu,
        format!("#t, gx, w_RS_S_y, w_RS_S_z, a_RS_S_x, a_RS_S_y, a_RS_S_z\n{rows}"),
    )
    .unwrap();
    let seq2 = Sequence::open(&dir).unwrap();
    assert_eq!(seq2.imu, seq.imu);
    assert_eq!(seq2.problems.len(), 1);
    assert_eq!(seq2.problems[0].line, Some(1));
    assert!(seq2.problems[0].reason.contains("header column 1 is `t`"));
}

#[test]
fn opencv_style_sensor_yaml_is_accepted() {
    let dir = fresh_dir("opencv_yaml");
    write_sequence(&dir, 2);
    fs::write(
        dir.join(paths::IMU0_SENSOR),
        "%YAML:1.0\n---\nsensor_type: imu\nT_BS: !!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: d\n   data: [ 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1. ]\nrate_hz: 120.\n",
    )
    .unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(seq.imu_sensor.rate_hz, 120.0);
    assert_eq!(seq.imu_sensor.gyroscope_noise_density, None);
}

#[test]
fn problems_per_file_are_capped_with_a_count() {
    let dir = fresh_dir("capped");
    write_sequence(&dir, 2);
    let imu = dir.join(paths::IMU0_CSV);
    let mut text = fs::read_to_string(&imu).unwrap();
    for _ in 0..150 {
        text.push_str("garbage\n");
    }
    fs::write(&imu, text).unwrap();
    let seq = Sequence::open(&dir).unwrap();
    let p = problems_for(&seq, paths::IMU0_CSV);
    assert_eq!(p.len(), 101);
    assert!(
        p[100].reason.contains("50 further problems"),
        "{}",
        p[100].reason
    );
}
