//! A sim's MCAP file through Rerun's own MCAP loader (rerun-sdk in the `.venv` of
//! `.ci/setup.sh`, run by `tests/rerun_check.py`): the detection overlay arrives as points
//! under the image's entity (the right count per frame, on the annotations once projected
//! through Rerun's pinhole), the estimate, truth, command and NIS as named scalar series
//! (one `sensor_msgs/JointState` topic each) equal to the JSON values, on a duration timeline that starts at the run's time zero. Skipped with
//! a message without rerun-sdk; a failure under `CI=true`.
#![cfg(feature = "mcap")]

use std::path::Path;
use std::process::Command;

#[test]
fn rerun_loads_the_overlay_and_the_series() {
    let Some(py) = crate::support::checkers::venv_python(&["rerun", "mcap_protobuf"]) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.mcap");
    let o = Command::new(env!("CARGO_BIN_EXE_tagloop"))
        .args(["sim", "--duration", "1", "--no-video", "--json", "--out"])
        .arg(dir.path().join("out"))
        .arg("--mcap")
        .arg(&file)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = Command::new(py)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/rerun_check.py"))
        .arg(&file)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    println!("{v}");
    // One second at 30 frames/s, every frame with its overlay (the images at 10 Hz).
    assert!(v["overlay_frames"].as_u64().unwrap() >= 29, "{v}");
    assert!(v["overlay_points"].as_u64().unwrap() > 0, "{v}");
    assert_eq!(v["timeline_start_ns"], 0, "{v}");
    // One JointState series per JSON topic, each row with every field of its message.
    let series = v["series"].as_object().unwrap();
    assert_eq!(series.len(), 4, "{v}");
    assert_eq!(
        series["/series/estimate/state/position"]["fields"], 21,
        "{v}"
    );
    assert_eq!(series["/series/nis/position"]["fields"], 2, "{v}");
}
