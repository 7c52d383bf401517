//! Hostile inputs, one regression test per case (`caseNN_*`, numbered case by case). The
//! crash and hang cases run the built binary with a timeout, since a segfault or an abort in
//! a C library would kill the test process itself.

use crate::support::dataset::copy_dir;

use crate::support::hostile::{
    jpeg_bytes, png, sample, scenario_text, scratch, set_line, tagloop, Run,
};
use std::path::Path;
use std::time::Duration;
use tagloop::dataset::eval::{evaluate, EvalOptions};
use tagloop::dataset::Sequence;

/// Every refusal below happens before any real work: seconds are plenty.
const T: Duration = Duration::from_secs(60);

fn dir(name: &str) -> std::path::PathBuf {
    scratch("regress_hostile_input", name)
}

fn run(args: &[&str], cwd: &Path) -> Run {
    let r = tagloop(args, cwd, T);
    assert!(r.exited(), "died or hung: {r:#?}");
    r
}

#[test]
fn case01_tiny_images_are_named_skips_and_later_images_still_run() {
    let d = dir("case01");
    png(64, 64, &d.join("a.png"));
    let tiny = [(1, 1), (4, 4), (100, 1), (4, 100), (14, 14)];
    for (w, h) in tiny {
        png(w, h, &d.join(format!("t{w}x{h}.png")));
    }
    png(64, 48, &d.join("b.png"));
    let mut args = vec!["detect".to_string(), "a.png".into()];
    args.extend(tiny.iter().map(|(w, h)| format!("t{w}x{h}.png")));
    args.extend(["b.png".into(), "--json".into()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    for detector in ["apriltag", "opencv"] {
        if !tagloop::detect::is_available(detector) {
            continue;
        }
        let mut a = args.clone();
        a.extend(["--detector", detector]);
        let r = run(&a, &d);
        // OpenCV searches tiny images (and finds nothing); AprilTag refuses them.
        let expected = if detector == "apriltag" { 1 } else { 0 };
        assert_eq!(r.code, Some(expected), "{r:#?}");
        let lines = r.json_lines();
        assert_eq!(lines.len(), tiny.len() + 2, "one line per image: {r:#?}");
        assert_eq!(lines[0]["width"], 64);
        assert_eq!(
            lines.last().unwrap()["height"],
            48,
            "the image after them ran"
        );
        if detector == "apriltag" {
            for l in &lines[1..=tiny.len()] {
                let e = l["error"].as_str().unwrap_or_else(|| panic!("{l}"));
                assert!(
                    e.contains("too small") && e.contains("image skipped"),
                    "{e}"
                );
            }
        }
    }
    // The smallest image the guard lets through at quad_decimate 2 (8 px after decimation).
    png(15, 15, &d.join("edge.png"));
    let r = run(&["detect", "edge.png", "--json"], &d);
    assert_eq!(r.code, Some(0), "{r:#?}");
}

#[test]
fn case01_tiny_sequence_frames_are_refused_by_eval_and_latency() {
    let d = dir("case01_seq");
    let seq = d.join("seq");
    copy_dir(&sample(), &seq);
    // Rewrite the sequence to 4x4 images (the cam0 resolution and every frame).
    let cam = seq.join("mav0/cam0/sensor.yaml");
    set_line(&cam, "resolution:", "resolution: [4, 4]");
    set_line(&cam, "intrinsics:", "intrinsics: [4, 4, 1.5, 1.5]");
    for e in std::fs::read_dir(seq.join("mav0/cam0/data")).unwrap() {
        png(4, 4, &e.unwrap().path());
    }
    let r = run(&["eval", "seq", "--json", "--out", "ev"], &d);
    r.assert_error("too small");
    let r = run(
        &[
            "bench", "latency", "--source", "seq", "--frames", "40", "--json",
        ],
        &d,
    );
    r.assert_error("too small");
}

#[test]
fn case02_images_wider_than_the_library_takes_are_refused() {
    let d = dir("case02");
    png(100_000, 1, &d.join("wide.png"));
    png(70_000, 40, &d.join("wide40.png"));
    png(32, 32, &d.join("ok.png"));
    let r = run(
        &["detect", "wide.png", "wide40.png", "ok.png", "--json"],
        &d,
    );
    let lines = r.json_lines();
    assert_eq!(lines.len(), 3);
    for l in &lines[..2] {
        let e = l["error"].as_str().unwrap();
        assert!(e.contains("too large") && e.contains("32767"), "{e}");
    }
    assert!(lines[2]["detections"].is_array());
}

#[test]
fn case03_absurd_latency_rate_is_refused_before_allocating() {
    let d = dir("case03");
    for rate in ["1e-9", "0", "nan", "1e9"] {
        let r = run(
            &["bench", "latency", &format!("--rate={rate}"), "--json"],
            &d,
        );
        r.assert_error("--rate must be in [0.1, 1000]");
        assert!(r.stdout.is_empty());
    }
}

#[test]
fn case04_fifo_device_and_directory_are_not_read() {
    let d = dir("case04");
    let st = std::process::Command::new("mkfifo")
        .arg(d.join("fifo.png"))
        .status()
        .unwrap();
    assert!(st.success());
    std::fs::create_dir(d.join("adir")).unwrap();
    let r = run(&["detect", "fifo.png", "/dev/zero", "adir", "--json"], &d);
    let lines = r.json_lines();
    assert_eq!(lines.len(), 3);
    for (l, kind) in lines
        .iter()
        .zip(["a FIFO", "a character device", "a directory"])
    {
        let e = l["error"].as_str().unwrap();
        assert!(e.contains(kind) && e.contains("only regular files"), "{e}");
    }
    // The same guard behind every reader: a detector settings file and a scenario.
    let r = run(&["detect", "adir", "--config", "/dev/zero"], &d);
    r.assert_error("character device");
    let r = run(&["sim", "--scenario", "fifo.png"], &d);
    r.assert_error("a FIFO");
}

#[test]
fn case05_flags_and_scenario_values_beyond_their_limits() {
    let d = dir("case05");
    run(&["sim", "--duration", "1e9"], &d).assert_error("--duration must be in [0.01, 86400]");
    run(&["record", "--duration", "1e9", "--out", "r"], &d)
        .assert_error("--duration must be in [0.01, 86400]");
    assert!(!d.join("r").exists(), "nothing written");
    run(&["sim", "--runs", "18446744073709551615"], &d)
        .assert_error("--runs must be in [1, 100000]");
    run(
        &[
            "bench",
            "detect",
            "--frames",
            "5",
            "--distinct",
            "1000000000",
        ],
        &d,
    )
    .assert_error("--distinct must be in [1, 10000]");
    run(&["bench", "detect", "--frames", "0"], &d).assert_error("--frames must be in");
    let base = scenario_text("hover");
    let far = base.replace(
        "start_ned_m = [0.3, -0.2, -3.3]",
        "start_ned_m = [1e307, 0, -3]",
    );
    std::fs::write(d.join("far.toml"), far).unwrap();
    let r = run(&["sim", "--scenario", "far.toml", "--json"], &d);
    r.assert_error("far.toml: field `quad.start_ned_m[0]`: must be in [-10000, 10000]");
    let big = base.replace(
        "latency_s = 0.030",
        "latency_s = 0.030\nresolution = [16384, 16384]",
    );
    std::fs::write(d.join("big.toml"), big).unwrap();
    let r = run(&["sim", "--scenario", "big.toml", "--json"], &d);
    r.assert_error("big.toml: field `camera.resolution[0]`: must be in [16, 8192]");
}

#[test]
fn case06_truncated_jpeg_is_an_error_and_stdout_stays_json() {
    let d = dir("case06");
    let j = jpeg_bytes(160, 120);
    std::fs::write(d.join("full.jpg"), &j).unwrap();
    std::fs::write(d.join("cut.jpg"), &j[..j.len() / 2]).unwrap();
    std::fs::write(d.join("cut_end.jpg"), &j[..j.len() - 2]).unwrap();
    let r = run(
        &["detect", "full.jpg", "cut.jpg", "cut_end.jpg", "--json"],
        &d,
    );
    let lines = r.json_lines();
    assert_eq!(lines.len(), 3, "only JSON on stdout: {r:#?}");
    assert_eq!(lines[0]["width"], 160);
    for l in &lines[1..] {
        let e = l["error"].as_str().unwrap();
        assert!(e.contains("truncated JPEG"), "{e}");
    }
    // A real photo (tests/data/apriltag-nasa) cut short.
    let photo = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/apriltag-nasa/33369213973_9d9bb4cc96_c.jpg");
    let bytes = std::fs::read(&photo).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (the photo ships in the repository)",
            photo.display()
        )
    });
    std::fs::write(d.join("photo_cut.jpg"), &bytes[..40_000]).unwrap();
    let r = run(&["detect", "photo_cut.jpg", "--json"], &d);
    let lines = r.json_lines();
    assert!(lines[0]["error"]
        .as_str()
        .unwrap()
        .contains("truncated JPEG"));
    assert!(!r.stdout.contains("hallucinating") && !r.stdout.contains("pjepg"));
}

/// The sample sequence copied to `name`, with `edit` applied to the IMU CSV's lines.
fn sample_with_imu(name: &str, edit: impl Fn(Vec<String>) -> Vec<String>) -> std::path::PathBuf {
    let d = dir(name).join("seq");
    copy_dir(&sample(), &d);
    let p = d.join("mav0/imu0/data.csv");
    let lines: Vec<String> = std::fs::read_to_string(&p)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    std::fs::write(&p, edit(lines).join("\n") + "\n").unwrap();
    d
}

#[test]
fn case07_short_imu_gap_and_absurd_imu_values_are_reported() {
    // Lines 50-60 of imu0 (11 samples at 120 Hz, ~0.1 s): far over 5 nominal periods.
    let d = sample_with_imu("case07_gap", |mut l| {
        l.drain(49..60);
        l
    });
    let seq = Sequence::open(&d).unwrap();
    assert_eq!(seq.imu_gaps.len(), 1, "{:?}", seq.problems);
    let r = evaluate(&seq, &EvalOptions::default()).unwrap().report;
    let gap = r
        .errors
        .iter()
        .find(|e| e.reason.contains("IMU gap"))
        .unwrap_or_else(|| panic!("{:?}", r.errors));
    assert!(gap.reason.contains("median IMU period"), "{gap}");
    assert_eq!(gap.line, Some(50), "the first sample after the gap");

    // 1e308 in one sample: named, skipped, metrics stay finite.
    let d = sample_with_imu("case07_huge", |mut l| {
        let f: Vec<&str> = l[40].split(',').collect();
        l[40] = format!("{},1e308,{}", f[0], f[2..].join(","));
        l
    });
    let seq = Sequence::open(&d).unwrap();
    let r = evaluate(&seq, &EvalOptions::default()).unwrap().report;
    let bad = r
        .errors
        .iter()
        .find(|e| e.line == Some(41))
        .unwrap_or_else(|| panic!("{:?}", r.errors));
    assert!(
        bad.reason.contains("w_RS_S_x") && bad.reason.contains("row skipped"),
        "{bad}"
    );
    assert!(r.att_rmse_rad.is_some_and(f64::is_finite), "{r:?}");
    assert!(r.why_null.is_empty(), "{:?}", r.why_null);
}

#[test]
fn case08_imu_t_bs_rotation_is_applied() {
    let base = evaluate(&Sequence::open(sample()).unwrap(), &EvalOptions::default())
        .unwrap()
        .report;
    // The IMU mounted turned 90 deg in yaw: R_BS maps sensor x to body y. Write the sensor
    // readings w_S = R_BS^T w_B and say so in T_BS: the replay must undo it exactly.
    let d = sample_with_imu("case08", |l| {
        l.into_iter()
            .map(|line| {
                if line.starts_with('#') {
                    return line;
                }
                let v: Vec<f64> = line
                    .split(',')
                    .skip(1)
                    .map(|x| x.parse().unwrap())
                    .collect();
                let t = line.split(',').next().unwrap();
                // R_BS = [[0,-1,0],[1,0,0],[0,0,1]]; R_BS^T v = (v_y, -v_x, v_z).
                format!(
                    "{t},{},{},{},{},{},{}",
                    v[1], -v[0], v[2], v[4], -v[3], v[5]
                )
            })
            .collect()
    });
    let yaml = d.join("mav0/imu0/sensor.yaml");
    let text = std::fs::read_to_string(&yaml).unwrap();
    let rotated = text.replace(
        "data: [1, 0, 0, 0,\n         0, 1, 0, 0,",
        "data: [0, -1, 0, 0,\n         1, 0, 0, 0,",
    );
    assert_ne!(rotated, text, "the sample's T_BS layout changed");
    std::fs::write(&yaml, &rotated).unwrap();
    let r = evaluate(&Sequence::open(&d).unwrap(), &EvalOptions::default())
        .unwrap()
        .report;
    // R (R^T v) equals v to rounding (1e-16 relative): the metrics agree far below their
    // own size (cm).
    let (a, b) = (base.pos_rmse_m.unwrap(), r.pos_rmse_m.unwrap());
    assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    // Without applying T_BS the rotated data would fly: check it made a difference.
    let ignored = {
        std::fs::write(&yaml, &text).unwrap();
        evaluate(&Sequence::open(&d).unwrap(), &EvalOptions::default())
            .unwrap()
            .report
    };
    assert!(
        ignored.pos_rmse_m.is_none_or(|p| (p - a).abs() > 1e-3),
        "{ignored:?}"
    );
    // A lever arm is refused, naming the field.
    let lever = rotated.replace("data: [0, -1, 0, 0,", "data: [0, -1, 0, 0.1,");
    std::fs::write(&yaml, lever).unwrap();
    let e = Sequence::open(&d).unwrap_err().to_string();
    assert!(e.contains("T_BS") && e.contains("lever arm"), "{e}");
}

fn sample_with_meta(name: &str, from: &str, to: &str) -> std::path::PathBuf {
    let d = dir(name).join("seq");
    copy_dir(&sample(), &d);
    let p = d.join("dataset.yaml");
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.contains(from));
    std::fs::write(&p, text.replace(from, to)).unwrap();
    d
}

#[test]
fn case09_unknown_family_refused_and_unseen_tag_explained() {
    let d = sample_with_meta(
        "case09_family",
        "tag_family: tag36h11",
        "tag_family: tag99h99",
    );
    let e = evaluate(&Sequence::open(&d).unwrap(), &EvalOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("tag99h99") && e.contains("tag36h11"), "{e}");

    let d = sample_with_meta("case09_id", "tag_id: 0", "tag_id: 7");
    let r = evaluate(&Sequence::open(&d).unwrap(), &EvalOptions::default())
        .unwrap()
        .report;
    assert_eq!(r.detections, 0);
    assert!(r.pos_rmse_m.is_none());
    let why = &r.why_null["pos_rmse_m"];
    assert!(why.contains("tag 7 never detected; ids seen: 0"), "{why}");
    for k in ["pixel_rms_px", "att_rmse_rad", "nees_mean"] {
        assert!(r.why_null.contains_key(k), "{k}: {:?}", r.why_null);
    }
}

#[test]
fn case10_implausible_intrinsics_tag_size_and_latency_are_refused() {
    let d = dir("case10").join("seq");
    copy_dir(&sample(), &d);
    let cam = d.join("mav0/cam0/sensor.yaml");
    set_line(&cam, "intrinsics:", "intrinsics: [1e300, 1e300, 160, 120]");
    let e = Sequence::open(&d).unwrap_err().to_string();
    assert!(
        e.contains("intrinsics") && e.contains("fu, fv must be in"),
        "{e}"
    );

    let seq = Sequence::open(sample()).unwrap();
    let opts = |f: &dyn Fn(&mut EvalOptions)| {
        let mut o = EvalOptions::default();
        f(&mut o);
        evaluate(&seq, &o).map(|_| ()).unwrap_err().to_string()
    };
    let e = opts(&|o| o.tag_size_m = Some(1e308));
    assert!(e.contains("--tag-size") && e.contains("[0.005, 10]"), "{e}");
    let e = opts(&|o| o.latency_s = 5.0);
    assert!(e.contains("--latency") && e.contains("[0, 1]"), "{e}");
    let e = opts(&|o| o.plate_height_m = Some(-1.0));
    assert!(e.contains("--plate-height") && e.contains("[0, 10]"), "{e}");
    // 0 is a valid plate height (the tag on the ground).
    let o = EvalOptions {
        plate_height_m: Some(0.0),
        ..Default::default()
    };
    assert!(evaluate(&seq, &o).is_ok());
}

#[test]
fn case11_record_too_short_is_an_error() {
    let d = dir("case11");
    run(&["record", "--duration", "1e-9", "--out", "a"], &d).assert_error("--duration must be in");
    run(&["record", "--duration", "0.1", "--out", "b"], &d)
        .assert_error("a sequence needs at least 10 frames");
    assert!(!d.join("a").exists() && !d.join("b").exists());
}

#[test]
fn case12_runs_seed_repeats_and_absurd_truth() {
    let d = dir("case12");
    run(&["sim", "--runs", "0"], &d).assert_error("--runs must be in [1, 100000], got 0");
    run(
        &["sim", "--seed", "18446744073709551615", "--runs", "2"],
        &d,
    )
    .assert_error("overflow");
    run(&["bench", "dynamics", "--repeats", "0"], &d)
        .assert_error("--repeats must be in [1, 1000]");

    // A 1e300 N gust: the run stops with a named error instead of reporting 2e300 m.
    let mut s = tagloop::sim::Scenario::resolve("hover").unwrap();
    s.duration_s = 2.0;
    s.detector.name = tagloop::detect::DetectorKind::Truth;
    s.disturbances.gusts.push(tagloop::sim::scenario::Gust {
        start_s: 0.5,
        duration_s: 0.5,
        force_ned_n: [1e300, 0.0, 0.0],
    });
    let e = match tagloop::sim::run(s, tagloop::sim::SimOptions::default()) {
        Ok(_) => panic!("a 1e300 N gust finished"),
        Err(e) => e.to_string(),
    };
    assert!(
        e.contains("truth out of bounds") || e.contains("non-finite"),
        "{e}"
    );
}

#[test]
fn case13_writers_refuse_non_empty_directories_without_force() {
    let d = dir("case13");
    let out = d.join("mine");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.txt"), b"keep me").unwrap();
    let seq = sample();
    let seq = seq.to_str().unwrap();
    for args in [
        vec!["eval", seq, "--out", "mine"],
        vec![
            "sim",
            "--detector",
            "truth",
            "--duration",
            "1",
            "--out",
            "mine",
        ],
        vec!["bench", "latency", "--frames", "40", "--out", "mine"],
    ] {
        let r = run(&args, &d);
        r.assert_error("--out");
        assert!(
            r.stderr.contains("not empty") && r.stderr.contains("--force"),
            "{r:#?}"
        );
        assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"keep me");
        assert_eq!(
            std::fs::read_dir(&out).unwrap().count(),
            1,
            "nothing written"
        );
    }
    // With --force the command runs and writes there.
    let r = run(&["eval", seq, "--out", "mine", "--force", "--json"], &d);
    assert_eq!(r.code, Some(0), "{r:#?}");
    assert!(out.join("est.tum").exists());
    // A single output file (render --out) is not overwritten without --force either.
    std::fs::write(d.join("keep.png"), b"not a render").unwrap();
    let r = run(&["render", "--quad", "0,0,3", "--out", "keep.png"], &d);
    r.assert_error("--out keep.png: file exists");
    assert_eq!(std::fs::read(d.join("keep.png")).unwrap(), b"not a render");
    let r = run(
        &["render", "--quad", "0,0,3", "--out", "keep.png", "--force"],
        &d,
    );
    assert_eq!(r.code, Some(0), "{r:#?}");
    assert_ne!(std::fs::read(d.join("keep.png")).unwrap(), b"not a render");
}

#[test]
fn case14_errors_name_the_input_and_print_once() {
    let d = dir("case14");
    let seq = sample();
    let seq = seq.to_str().unwrap();
    let r = run(&["eval", seq, "--plate-height=-1", "--out", "o1"], &d);
    r.assert_error("--plate-height");
    assert!(r.stderr.contains("[0, 10]"), "{r:#?}");
    let zero = base_scenario_with(&d, "zero.toml", "resolution = [0, 0]");
    let r = run(&["sim", "--scenario", &zero], &d);
    r.assert_error("zero.toml: field `camera.resolution[0]`");
    run(&["sim", "--scenario", "nope.toml"], &d).assert_error("nope.toml: not found");
    std::fs::create_dir(d.join("adir")).unwrap();
    run(&["render", "--quad", "0,0,3", "--out", "adir"], &d)
        .assert_error("--out adir: expected a file name ending in .png");
    run(&["bench", "render", "--altitude", "nan"], &d).assert_error("--altitude must be in");
    run(&["bench", "detect", "--tag-px", "0"], &d).assert_error("--tag-px must be in");
    // Each message once.
    std::fs::write(d.join("afile"), b"x").unwrap();
    for args in [
        vec!["eval", seq, "--out", "afile"],
        vec!["eval", seq, "--tag-size", "0", "--out", "o2"],
    ] {
        let r = run(&args, &d);
        assert_eq!(r.code, Some(1));
        let msg = r.stderr.trim();
        let words: Vec<&str> = msg.split(": ").collect();
        for w in &words {
            if w.len() > 12 {
                assert_eq!(msg.matches(w).count(), 1, "`{w}` twice in {msg}");
            }
        }
    }
    // sensor.yaml resolution beyond u32: the limit is named.
    let s = dir("case14_seq").join("seq");
    copy_dir(&sample(), &s);
    set_line(
        &s.join("mav0/cam0/sensor.yaml"),
        "resolution:",
        "resolution: [4294967295, 240]",
    );
    let e = Sequence::open(&s).unwrap_err().to_string();
    assert!(e.contains("resolution") && e.contains("[1, 32767]"), "{e}");
}

/// A copy of the hover scenario with `line` added to its `[camera]` table; returns the name.
fn base_scenario_with(d: &Path, name: &str, line: &str) -> String {
    let text =
        scenario_text("hover").replace("latency_s = 0.030", &format!("latency_s = 0.030\n{line}"));
    std::fs::write(d.join(name), text).unwrap();
    name.to_string()
}

#[test]
fn case15_defaults_equal_the_shipped_model_files() {
    use tagloop::detect::{AprilTagSettings, DetectorConfig, OpenCvSettings};
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let det = DetectorConfig::load(&root.join("detector.toml")).unwrap();
    assert_eq!(DetectorConfig::default(), det);
    assert_eq!(AprilTagSettings::default(), det.apriltag);
    assert_eq!(OpenCvSettings::default(), det.opencv);
    let cam: tagloop::camera::CameraParams =
        tagloop::params::load(&root.join("camera.toml")).unwrap();
    assert_eq!(cam.render, Default::default(), "[render]");
    assert_eq!(cam.scene, Default::default(), "[scene]");
    assert_eq!(cam.sensor, Default::default(), "[sensor]");
    let est = tagloop::estimate::EstimatorParams::load_default().unwrap();
    assert_eq!(
        tagloop::estimate::EstimatorParams::default(),
        est,
        "estimator.toml"
    );
}
