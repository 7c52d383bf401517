//! `tagloop render` and `tagloop bench render` end to end.

use std::process::Command;

fn tagloop(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tagloop"))
        .args(args)
        .output()
        .expect("run tagloop");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn render_writes_png_and_json_truth() {
    let dir = std::env::temp_dir().join(format!("tagloop-cli-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("frame.png");
    let (ok, stdout, stderr) = tagloop(&[
        "render",
        "--quad",
        "-0.2,0.1,3",
        "--attitude",
        "2,-1,30",
        "--target",
        "0,0,-60",
        "--resolution",
        "320x240",
        "--out",
        png.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    for key in [
        "width",
        "height",
        "fx",
        "fy",
        "cx",
        "cy",
        "tag_id",
        "tag_size_m",
        "tag_height_m",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert_eq!(v["width"], 320);
    assert_eq!(v["cx"], 159.5);
    let truth = &v["truth"];
    assert_eq!(truth["corners"].as_array().unwrap().len(), 4);
    assert_eq!(truth["visible"], true);
    // Level-ish quad, yaw 30 deg, robot heading -60 deg: image heading ~ -90 deg.
    let h = truth["heading_rad"].as_f64().unwrap().to_degrees();
    assert!((h + 90.0).abs() < 3.0, "{h}");
    let img = image::open(&png).unwrap().to_luma8();
    assert_eq!(img.dimensions(), (320, 240));
    // The tag's black cells and white plate are both there.
    let (lo, hi) = img
        .as_raw()
        .iter()
        .fold((255u8, 0u8), |(a, b), &p| (a.min(p), b.max(p)));
    assert!(lo < 40 && hi > 180, "{lo} {hi}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn render_rejects_bad_arguments() {
    let (ok, _, stderr) = tagloop(&["render", "--quad", "0,0", "--out", "/dev/null"]);
    assert!(!ok && stderr.contains("three"), "{stderr}");
    let (ok, _, stderr) = tagloop(&[
        "render",
        "--quad",
        "0,0,3",
        "--scenario",
        "no-such-scenario",
        "--out",
        "/dev/null",
    ]);
    assert!(!ok && stderr.contains("no-such-scenario"), "{stderr}");
}

#[test]
fn bench_render_json_has_frames_fps_percentiles_and_threads() {
    let (ok, stdout, stderr) = tagloop(&[
        "bench",
        "render",
        "--resolution",
        "160x120",
        "--frames",
        "20",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(v["frames"], 20);
    assert!(v["fps"].as_f64().unwrap() > 0.0);
    assert!(v["ms_per_frame"]["p50"].as_f64().unwrap() > 0.0);
    assert!(
        v["ms_per_frame"]["p99"].as_f64().unwrap() >= v["ms_per_frame"]["p50"].as_f64().unwrap()
    );
    assert!(v["threads"].as_u64().unwrap() >= 1);
}
