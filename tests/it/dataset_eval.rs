//! `tagloop eval` on the shipped sample, a fresh record -> eval round trip, and damaged
//! copies of the sample (a deleted PNG, an IMU gap).

use crate::support::dataset::copy_dir;
use std::path::{Path, PathBuf};
use tagloop::dataset::eval::{evaluate, write_outputs, EvalOptions};
use tagloop::dataset::record::{record, RecordOptions};
use tagloop::dataset::tum::parse_tum;
use tagloop::dataset::Sequence;
use tagloop::sim::Scenario;

/// `datasets/sample` is recorded with the reference's bias-free IMU and a sonar that sees the
/// ground only: the filter that matches those sensors is the reference's (`beard9`, the golden
/// parameters). The bias-aware default keeps a turn-on accelerometer-bias prior of 20 mg,
/// which at 3 m is a 6 cm tilt/offset ambiguity in a 3.5 s sequence (docs/estimator.md).
fn sample_options() -> EvalOptions {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/estimator_beard9.toml");
    EvalOptions {
        estimator: Some(tagloop::params::load(&path).expect("golden estimator")),
        ..Default::default()
    }
}

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/sample")
}

fn fresh_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("dataset_eval")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.parent().unwrap()).unwrap();
    d
}

/// RMS of the translation differences of two TUM files with the same stamps (what
/// `evo_ape tum gt.tum est.tum` computes without alignment).
fn tum_rmse(dir: &Path) -> f64 {
    let est = parse_tum(&std::fs::read_to_string(dir.join("est.tum")).unwrap()).unwrap();
    let gt = parse_tum(&std::fs::read_to_string(dir.join("gt.tum")).unwrap()).unwrap();
    assert_eq!(est.len(), gt.len());
    assert!(!est.is_empty());
    let mut s = 0.0;
    for (e, g) in est.iter().zip(&gt) {
        assert_eq!(e.t_ns, g.t_ns);
        s += (0..3)
            .map(|k| (e.position_m[k] - g.position_m[k]).powi(2))
            .sum::<f64>();
    }
    (s / est.len() as f64).sqrt()
}

#[test]
fn sample_metrics_are_physical() {
    let seq = Sequence::open(sample()).unwrap();
    let r = evaluate(&seq, &sample_options()).unwrap();
    let m = &r.report;
    assert!(m.errors.is_empty(), "{:?}", m.errors);
    assert_eq!(m.frames, 105); // 3.5 s at 30 Hz
    assert_eq!(m.frames_read, m.frames);
    assert_eq!(m.frames_skipped, 0);
    // The tag (0.4 m, ~3 m below a 320x240 camera) is in view and ~35 px wide all along.
    assert!(m.detection_rate.unwrap() > 0.95, "{m:?}");
    // Corner localisation of a sharp 35 px tag with ~2 DN noise is a few hundredths of a
    // pixel; 0.5 px would mean a convention error (half-pixel offset, swapped axes).
    assert!(m.pixel_rms_px.unwrap() < 0.5, "{m:?}");
    // 0.03 px centre noise at f ~ 190 px and 3 m is ~0.5 mm; the position error is the
    // filter's own transient after initialisation plus attitude-induced offsets (3 m *
    // 0.01 rad = 3 cm). 5 cm bounds that; a wrong frame or sign gives decimetres.
    assert!(m.pos_rmse_m.unwrap() < 0.05, "{m:?}");
    assert!(m.pos_rmse_z_m.unwrap() < 0.05, "{m:?}");
    assert!(m.att_rmse_rad.unwrap() < 0.03, "{m:?}");
    // Mean NEES of a consistent 9-state filter is ~9; an overconfident one is in the 100s.
    let nees = m.nees_mean.unwrap();
    assert!(nees.is_finite() && nees < 50.0, "{m:?}");
    // Its diagnosis by state: one finite, positive entry per scored state.
    let by_state = m.nees_by_state.as_ref().unwrap();
    assert_eq!(by_state.len(), m.nees_dof);
    assert!(
        by_state.iter().all(|v| v.is_finite() && *v > 0.0),
        "{by_state:?}"
    );
    let dir = fresh_dir("sample_out");
    let files = write_outputs(&r, &dir).unwrap();
    assert!(files.gt_tum.is_some());
    for p in &files.plots {
        assert!(std::fs::metadata(p).unwrap().len() > 1000);
    }
    // The TUM files reproduce the reported position RMSE (evo reads the same files).
    assert!((tum_rmse(&dir) - m.pos_rmse_m.unwrap()).abs() < 1e-9);
    // The JSON report has exactly the documented keys.
    let v = serde_json::to_value(m).unwrap();
    let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    keys.sort();
    let mut want = vec![
        "frames",
        "frames_read",
        "frames_skipped",
        "detections",
        "detection_rate",
        "pixel_rms_px",
        "pos_rmse_m",
        "pos_rmse_xy_m",
        "pos_rmse_z_m",
        "att_rmse_rad",
        "nees_mean",
        "state_dim",
        "nees_dof",
        "nees_states",
        "nees_left_out",
        "noise_source",
        "noise",
        "nis_heading_mean",
        "nis_size_mean",
        "nees_bounds",
        "nees_by_state",
        "nees_fraction_inside",
        "nis_camera_mean",
        "nis_altimeter_mean",
        "altimeter_gated",
        "altimeter_gated_fraction",
        "scale_factor_est",
        "scale_factor_sigma",
        "gyro_bias_est",
        "accel_bias_est",
        "gyro_bias_true",
        "accel_bias_true",
        "gyro_bias_10pct_s",
        "fps",
        "errors",
        "why_null",
    ];
    want.sort();
    assert_eq!(keys, want);
}

#[test]
fn record_then_eval_round_trip() {
    let dir = fresh_dir("roundtrip");
    let mut s = Scenario::resolve("circle").unwrap();
    s.duration_s = 2.0;
    s.settle_s = 1.0;
    s.camera.resolution = Some([320, 240]);
    let summary = record(s, &dir, &RecordOptions::default()).unwrap();
    let w = summary.written;
    assert_eq!(w.frames, 60); // 2 s at 30 Hz
    assert_eq!(w.tags, w.frames);
    assert!(w.imu > 0 && w.ground_truth == w.imu && w.target == w.imu);
    assert!(w.altimeter > 0);
    let seq = Sequence::open(&dir).unwrap();
    assert!(seq.problems.is_empty(), "{:?}", seq.problems);
    assert_eq!(seq.frames.len(), 60);
    assert_eq!(seq.imu.len() as u64, w.imu);
    let r = evaluate(&seq, &EvalOptions::default()).unwrap();
    let m = &r.report;
    assert!(m.detection_rate.unwrap() > 0.95, "{m:?}");
    assert!(m.pixel_rms_px.unwrap() < 0.5, "{m:?}");
    // Two seconds include the initial transient only: looser than the sample's 5 cm, still
    // far below a convention error's decimetres.
    assert!(m.pos_rmse_m.unwrap() < 0.10, "{m:?}");
    // A recording into a non-empty directory is refused, never written over.
    let mut s = Scenario::resolve("circle").unwrap();
    s.duration_s = 0.1;
    assert!(record(s, &dir, &RecordOptions::default()).is_err());
}

#[test]
fn deleted_png_is_reported_and_the_rest_evaluated() {
    let dir = fresh_dir("deleted_png");
    copy_dir(&sample(), &dir);
    let seq0 = Sequence::open(&dir).unwrap();
    let victim = seq0.frames[50].file.clone();
    std::fs::remove_file(dir.join(&victim)).unwrap();
    let seq = Sequence::open(&dir).unwrap();
    let r = evaluate(&seq, &sample_options()).unwrap();
    let m = &r.report;
    assert_eq!(m.frames, 105);
    assert_eq!(m.frames_skipped, 1);
    assert_eq!(m.frames_read, 104);
    assert!(m.errors.iter().any(|e| e.file == victim), "{:?}", m.errors);
    assert!(m.pos_rmse_m.unwrap() < 0.05, "{m:?}");
}

#[test]
fn imu_gap_is_reported_and_the_filter_coasts() {
    let dir = fresh_dir("eval_imu_gap");
    copy_dir(&sample(), &dir);
    let p = dir.join("mav0/imu0/data.csv");
    let text = std::fs::read_to_string(&p).unwrap();
    // Drop 0.7 s of IMU rows (t in [2.0, 2.7) s): over the 0.5 s gap threshold.
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| {
            let t: Option<u64> = l.split(',').next().and_then(|t| t.parse().ok());
            !t.is_some_and(|t| (2_000_000_000..2_700_000_000).contains(&t))
        })
        .collect();
    std::fs::write(&p, kept.join("\n") + "\n").unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(seq.imu_gaps.len(), 1);
    let r = evaluate(&seq, &EvalOptions::default()).unwrap();
    let m = &r.report;
    assert!(
        m.errors.iter().any(|e| e.reason.contains("IMU gap")),
        "{:?}",
        m.errors
    );
    assert_eq!(m.frames_read, 105);
    // The filter coasted over the gap and kept producing finite estimates.
    assert!(m.pos_rmse_m.unwrap().is_finite());
    assert!(r
        .samples
        .iter()
        .all(|s| s.est_x.iter().all(|v| v.is_finite())));
}

/// `eval --estimator FILE`: the overlay of `datasets/imperfect/` runs the 17-state filter
/// (NEES over the 15 states a recording has truth for), and a bad file is refused before the
/// replay with an error naming the file and the field.
#[test]
fn eval_takes_an_estimator_file() {
    let bin = env!("CARGO_BIN_EXE_tagloop");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = fresh_dir("estimator_flag");
    let run = |est: &Path| {
        std::process::Command::new(bin)
            .arg("eval")
            .arg(sample())
            .arg("--json")
            .arg("--out")
            .arg(&out)
            .arg("--force")
            .arg("--estimator")
            .arg(est)
            .output()
            .unwrap()
    };
    let ok = run(&root.join("datasets/imperfect/estimator.toml"));
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&ok.stdout).unwrap();
    assert_eq!(v["state_dim"], 17);
    // The sample's truth biases are all zero (no bias truth) and no recording has scale
    // factors: the NEES covers the nine navigation states, the other eight are named.
    assert_eq!(v["nees_dof"], 9);
    assert_eq!(v["nees_left_out"].as_object().map(|o| o.len()), Some(8));
    assert_eq!(v["scale_factor_est"].as_array().map(|a| a.len()), Some(2));
    let bad = fresh_dir("estimator_flag_bad");
    std::fs::create_dir_all(&bad).unwrap();
    let file = bad.join("estimator.toml");
    std::fs::write(&file, "base = \"shipped\"\n[imu_scale]\nenabled = true\ngyro_z_sigma = 0.5\naccel_z_sigma = 0.002\n").unwrap();
    let e = run(&file);
    assert!(!e.status.success());
    let msg = String::from_utf8_lossy(&e.stderr);
    assert!(
        msg.contains("--estimator")
            && msg.contains("estimator.toml")
            && msg.contains("gyro_z_sigma"),
        "{msg}"
    );
}

/// The sample's imu0/sensor.yaml states its densities (and zero random walks): eval filters
/// with them, says so, and an estimator file wins for the keys it names only.
#[test]
fn eval_takes_the_imu_noise_from_the_recording() {
    use tagloop::dataset::eval::NoiseSource;
    let seq = Sequence::open(sample()).unwrap();
    let r = evaluate(&seq, &EvalOptions::default()).unwrap().report;
    assert_eq!(r.noise_source.imu, NoiseSource::Recording);
    assert_eq!(r.noise_source.camera, NoiseSource::Default);
    let stated = &seq.imu_sensor;
    // sqrt of the squared density: exact to an ulp or two.
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-15 * b.abs().max(1e-300);
    assert!(close(
        r.noise.imu.gyroscope_noise_density,
        stated.gyroscope_noise_density.unwrap()
    ));
    assert!(close(
        r.noise.imu.accelerometer_noise_density,
        stated.accelerometer_noise_density.unwrap()
    ));
    assert_eq!(r.noise.imu.gyroscope_random_walk, 0.0);
    // The sample's truth biases are all zero and no recording carries scale factors: the
    // six bias and two scale-factor states are left out, with a reason.
    assert_eq!(r.nees_dof, 9);
    assert_eq!(r.nees_left_out.len(), 8, "{:?}", r.nees_left_out);
    let dir = fresh_dir("noise_file");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("est.toml");
    std::fs::write(
        &file,
        "base = \"shipped\"\n[process_noise]\ngyro_psd_rad2_per_s = 1e-7\n",
    )
    .unwrap();
    let opts = EvalOptions {
        estimator_file: Some(file),
        ..Default::default()
    };
    let r = evaluate(&seq, &opts).unwrap().report;
    assert_eq!(r.noise_source.imu, NoiseSource::EstimatorFile);
    assert!(close(r.noise.imu.gyroscope_noise_density, 1e-7f64.sqrt()));
    // The accelerometer's figure the file leaves out is still the recording's.
    assert!(close(
        r.noise.imu.accelerometer_noise_density,
        stated.accelerometer_noise_density.unwrap()
    ));
}
