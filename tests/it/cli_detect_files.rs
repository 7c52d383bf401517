//! `tagloop detect` over several files: with `--threads 2` two files are searched at once, and
//! the output is what one thread prints, line for line, in the order the files were given
//! (only the timings differ). A damaged file is reported in its place and the rest go on.

use std::path::PathBuf;
use std::process::Command;

fn photos() -> Vec<PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir("tests/data/apriltag-nasa")
        .expect("the photos")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "jpg"))
        .collect();
    v.sort();
    assert_eq!(v.len(), 3);
    v
}

/// Runs `detect --json --threads N FILES`: the exit code, the JSON lines without their
/// timings, and stderr.
fn detect(threads: u32, files: &[PathBuf]) -> (Option<i32>, Vec<serde_json::Value>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tagloop"))
        .args(["detect", "--json", "--threads", &threads.to_string()])
        .args(files)
        .output()
        .expect("run tagloop detect");
    let lines = String::from_utf8(out.stdout)
        .expect("UTF-8")
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).expect("a JSON line");
            if let Some(o) = v.as_object_mut() {
                // The one field that depends on the machine's load.
                o.remove("time_us");
            }
            v
        })
        .collect();
    (
        out.status.code(),
        lines,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn two_threads_print_what_one_thread_prints_in_file_order() {
    let dir = super::support::dataset::fresh_dir("cli_detect_files");
    std::fs::create_dir_all(&dir).unwrap();
    let damaged = dir.join("damaged.jpg");
    // A JPEG start-of-image marker and then nothing a decoder can use.
    std::fs::write(&damaged, [0xff, 0xd8, 0xff, 0xe0, 0x00]).unwrap();
    let p = photos();
    let files: Vec<PathBuf> = [&p[..], std::slice::from_ref(&damaged), &p[..], &p[..1]].concat();

    let (code1, one, err1) = detect(1, &files);
    let (code2, two, err2) = detect(2, &files);
    // The damaged file fails the command in both, after every other file was searched.
    assert_eq!(code1, Some(1), "stderr: {err1}");
    assert_eq!(code2, Some(1), "stderr: {err2}");
    assert_eq!(one.len(), files.len());
    assert_eq!(one, two, "the same lines in the same order");

    for (line, file) in two.iter().zip(&files) {
        assert_eq!(line["image"], file.display().to_string());
        if *file == damaged {
            assert!(line["error"].is_string(), "{line}");
        } else {
            // Some of the photo's tags, and no more than its reference lists (one line per tag).
            let refs = std::fs::read_to_string(file.with_extension("txt")).expect("reference");
            let n = line["detections"].as_array().expect("detections").len();
            assert!(
                (1..=refs.lines().count()).contains(&n),
                "{}: {n} tags",
                file.display()
            );
        }
    }
    for err in [&err1, &err2] {
        assert!(err.contains("damaged.jpg"), "stderr: {err}");
        assert!(
            err.contains(&format!("1 of {} file(s) failed", files.len())),
            "stderr: {err}"
        );
    }
}
