//! `sim`'s --mcap frame flags: checked before the run, refused by name where they do not
//! apply, and reported in `--json`.
#![cfg(feature = "mcap")]

use std::process::Command;

fn tagloop(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tagloop"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_frame_flags_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    let file = dir.path().join("run.mcap");
    let file = file.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (
            &["sim", "--out", out, "--mcap-frames", "full"],
            "--mcap-frames",
        ),
        (
            &["sim", "--out", out, "--mcap-full-every", "2"],
            "--mcap-full-every",
        ),
        (
            &[
                "sim",
                "--out",
                out,
                "--mcap",
                file,
                "--mcap-full-every",
                "-1",
            ],
            "--mcap-full-every",
        ),
        (
            &[
                "sim",
                "--out",
                out,
                "--mcap",
                file,
                "--mcap-full-every",
                "NaN",
            ],
            "--mcap-full-every",
        ),
        (
            &[
                "sim",
                "--out",
                out,
                "--mcap",
                file,
                "--mcap-frames",
                "full",
                "--mcap-full-every",
                "1",
            ],
            "--mcap-full-every",
        ),
        (
            &["sim", "--out", out, "--mcap", file, "--mcap-frames", "roi"],
            "--mcap-frames",
        ),
        // `record` and `eval` write full frames anyway: they have no such flag.
        (
            &[
                "record",
                "--out",
                out,
                "--mcap",
                file,
                "--mcap-frames",
                "full",
            ],
            "--mcap-frames",
        ),
        (
            &["eval", out, "--mcap", file, "--mcap-frames", "detector"],
            "--mcap-frames",
        ),
    ];
    for (args, flag) in cases {
        let (ok, _, err) = tagloop(args);
        assert!(!ok, "{args:?} succeeded");
        assert!(err.contains(flag), "{args:?}: {err}");
    }
    // Nothing was written by the refused runs.
    assert!(!std::path::Path::new(file).exists());
}

#[test]
fn sim_json_names_the_frame_mode() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.mcap");
    let (ok, stdout, err) = tagloop(&[
        "sim",
        "--duration",
        "0.5",
        "--no-video",
        "--json",
        "--out",
        dir.path().join("out").to_str().unwrap(),
        "--mcap",
        file.to_str().unwrap(),
        "--mcap-full-every",
        "0.2",
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(v["mcap_frame_mode"], "detector");
    // Full frames at t = 0, 0.2, 0.4 s.
    assert_eq!(v["mcap_full_frames"], 3, "{v}");
    // Every frame's overlay; images at 10 Hz (t = 0, 0.1, ... 0.4 s), the full frames' among them.
    assert_eq!(v["mcap_overlays"], v["frames"], "{v}");
    assert_eq!(v["mcap_frames"], 5, "{v}");
}
