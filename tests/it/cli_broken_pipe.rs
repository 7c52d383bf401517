//! A reader that stops early (`tagloop ... | head`): the command ends quietly with 141
//! (128 + SIGPIPE, as a shell reports it for other tools), without a panic message.

use std::io::Read;
use std::process::{Command, Stdio};

#[test]
fn a_closed_stdout_ends_the_command_quietly() {
    let photos: Vec<_> = std::fs::read_dir("tests/data/apriltag-nasa")
        .expect("the photos")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "jpg"))
        .collect();
    assert_eq!(photos.len(), 3);
    let mut child = Command::new(env!("CARGO_BIN_EXE_tagloop"))
        .arg("detect")
        .arg("--json")
        .args(&photos)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn tagloop");
    // Closed before the first line is written (decoding and detecting come first).
    drop(child.stdout.take());
    let mut stderr = String::new();
    child
        .stderr
        .take()
        .expect("stderr")
        .read_to_string(&mut stderr)
        .expect("read stderr");
    let status = child.wait().expect("wait");
    assert_eq!(status.code(), Some(141), "stderr: {stderr}");
    assert!(
        !stderr.contains("panicked") && !stderr.contains("Broken pipe"),
        "stderr: {stderr}"
    );
}
