//! Detector names on the command line are an enum (`DetectorKind`): an unknown name is a
//! usage error naming the flag and the choices, and `truth` (which perturbs a renderer's
//! projected corners and reads no pixels) is refused by the commands that detect in images,
//! with an error naming the flag. Every case fails before any frame is read.

use std::process::Command;

fn tagloop(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tagloop"))
        .args(args)
        .output()
        .expect("run tagloop");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn sample() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/datasets/sample").to_string()
}

#[test]
fn unknown_detector_names_the_flag_and_the_choices() {
    let seq = sample();
    for args in [
        vec!["eval", seq.as_str(), "--detector", "sift"],
        vec!["bench", "latency", "--detector", "sift"],
    ] {
        let (ok, err) = tagloop(&args);
        assert!(!ok, "{args:?} succeeded");
        assert!(
            err.contains("--detector") && err.contains("sift"),
            "{args:?}: {err}"
        );
        assert!(
            err.contains("apriltag") && err.contains("opencv"),
            "{args:?}: {err}"
        );
    }
}

#[test]
fn truth_detector_is_refused_where_images_are_detected() {
    let seq = sample();
    let out = concat!(env!("CARGO_TARGET_TMPDIR"), "/cli_detector_names");
    for args in [
        vec![
            "eval",
            seq.as_str(),
            "--detector",
            "truth",
            "--out",
            out,
            "--force",
        ],
        vec![
            "bench",
            "latency",
            "--detector",
            "truth",
            "--frames",
            "40",
            "--out",
            out,
            "--force",
        ],
    ] {
        let (ok, err) = tagloop(&args);
        assert!(!ok, "{args:?} succeeded");
        assert!(err.contains("--detector truth"), "{args:?}: {err}");
        assert!(err.contains("apriltag or opencv"), "{args:?}: {err}");
    }
}
