//! `tune` by cross-validation: fitted on some seeds of the imperfect recording (its EuRoC-like
//! lens, which the shipped floors were not measured on), scored on a held-back seed. Short,
//! small recordings keep it to a few seconds.

use std::path::Path;
use tagloop::dataset::eval::{evaluate, EvalOptions, EvalReport};
use tagloop::dataset::record::record;
use tagloop::dataset::Sequence;
use tagloop::sim::Scenario;
use tagloop::tune::{estimator_file, tune, TuneError, TuneOptions};

fn imperfect(dir: &Path, seed: u64, duration_s: f64) -> Sequence {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/imperfect/scenario.toml");
    let mut s = Scenario::resolve(path.to_str().unwrap()).unwrap();
    s.duration_s = duration_s;
    s.seed = seed;
    s.camera.resolution = Some([320, 240]);
    let out = dir.join(format!("seed{seed}"));
    record(s, &out, &Default::default()).unwrap();
    Sequence::open(&out).unwrap()
}

/// How far a run's normalised statistics are from their expectations: the sum of
/// `|ln(NIS / dof)|` over the camera parts and the altimeter.
fn inconsistency(r: &EvalReport) -> f64 {
    [
        (r.nis_camera_mean, 2.0),
        (r.nis_size_mean, 1.0),
        (r.nis_heading_mean, 1.0),
        (r.nis_altimeter_mean, 1.0),
    ]
    .iter()
    .filter_map(|(v, dof)| v.map(|v| (v / dof).ln().abs()))
    .sum()
}

#[test]
fn tuned_on_some_seeds_is_consistent_on_another() {
    let dir = tempfile::tempdir().unwrap();
    let fit: Vec<Sequence> = [31, 32]
        .iter()
        .map(|s| imperfect(dir.path(), *s, 3.0))
        .collect();
    let held = imperfect(dir.path(), 33, 3.0);
    let mut replays = 0;
    let opts = TuneOptions {
        rounds: 2,
        ..Default::default()
    };
    let r = tune(&fit, &opts, &mut || replays += 1).unwrap();
    assert_eq!(replays, 3 * fit.len());
    let text = estimator_file(&r);
    let file = dir.path().join("tuned.toml");
    std::fs::write(&file, &text).unwrap();
    let tuned = evaluate(
        &held,
        &EvalOptions {
            estimator_file: Some(file),
            ..Default::default()
        },
    )
    .unwrap()
    .report;
    let default = evaluate(&held, &EvalOptions::default()).unwrap().report;
    // Held back: the NEES lies inside its 95 % bounds with the tuned file.
    let [lo, hi] = tuned.nees_bounds.unwrap();
    let m = tuned.nees_mean.unwrap();
    assert!(
        m >= lo && m <= hi,
        "tuned NEES {m} outside [{lo}, {hi}]\n{text}"
    );
    // This lens is not the one the shipped floors were measured on: the tuned file's
    // innovations are closer to their expectations than the default's.
    assert!(
        inconsistency(&tuned) < inconsistency(&default),
        "tuned {} vs default {}\n{text}\ntuned {tuned:?}\ndefault {default:?}",
        inconsistency(&tuned),
        inconsistency(&default)
    );
    // Each fitted value says what it was fitted on.
    assert!(text.contains("centre NIS (2 dof)") && text.contains("nees_by_state"));
}

#[test]
fn a_recording_too_short_to_fit_on_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let short = imperfect(dir.path(), 34, 0.5);
    let e = tune(&[short], &TuneOptions::default(), &mut || {}).unwrap_err();
    assert!(matches!(e, TuneError::TooFewFrames { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("seed34") && msg.contains("at least 30"),
        "{msg}"
    );
}
