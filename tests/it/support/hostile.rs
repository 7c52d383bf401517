//! Running the built `tagloop` binary with a timeout, and small input files, for the
//! hostile-input regression and fuzz tests. A crash in the C libraries kills the process
//! it happens in, so these run the binary, never the library in-process.

use std::io::Read;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// What one run of the binary did.
#[derive(Debug)]
pub struct Run {
    pub args: Vec<String>,
    /// Exit code; `None` when killed by a signal or by the timeout.
    pub code: Option<i32>,
    pub signal: Option<i32>,
    pub timed_out: bool,
    pub stdout: String,
    pub stderr: String,
}

impl Run {
    /// Exited normally (no signal, no timeout).
    pub fn exited(&self) -> bool {
        self.code.is_some() && !self.timed_out
    }

    /// Failed with rc 1 and `needle` in stderr.
    pub fn assert_error(&self, needle: &str) {
        let cmd = self.args.join(" ");
        assert_eq!(self.code, Some(1), "tagloop {cmd}: {self:#?}");
        assert!(
            self.stderr.contains(needle),
            "tagloop {cmd}: stderr lacks `{needle}`: {self:#?}"
        );
    }

    /// Every stdout line is one JSON object (the `--json` contract).
    pub fn json_lines(&self) -> Vec<serde_json::Value> {
        self.stdout
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l)
                    .unwrap_or_else(|e| panic!("stdout line is not JSON ({e}): {l:?}\n{self:#?}"));
                assert!(v.is_object(), "not an object: {l}");
                v
            })
            .collect()
    }
}

/// Runs `tagloop args` in `cwd`, killing it after `timeout`.
pub fn tagloop(args: &[&str], cwd: &Path, timeout: Duration) -> Run {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tagloop"))
        .args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn tagloop");
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let t_out = std::thread::spawn(move || {
        let mut s = Vec::new();
        let _ = out.read_to_end(&mut s);
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = Vec::new();
        let _ = err.read_to_end(&mut s);
        s
    });
    let start = Instant::now();
    let mut timed_out = false;
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if start.elapsed() > timeout {
            timed_out = true;
            let _ = child.kill();
            break child.wait().expect("wait after kill");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let text = |v: Vec<u8>| String::from_utf8_lossy(&v).into_owned();
    Run {
        args: args.iter().map(|s| s.to_string()).collect(),
        code: if timed_out { None } else { status.code() },
        signal: status.signal(),
        timed_out,
        stdout: text(t_out.join().unwrap()),
        stderr: text(t_err.join().unwrap()),
    }
}

/// A fresh scratch directory under the target's test temp dir.
pub fn scratch(group: &str, name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(group)
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// An all-black 8-bit grey PNG of `w x h`, written to `path`.
pub fn png(w: u32, h: u32, path: &Path) {
    image::GrayImage::new(w, h).save(path).unwrap();
}

/// A baseline JPEG of a grey gradient with a dark square (so its scan data is not trivial).
pub fn jpeg_bytes(w: u32, h: u32) -> Vec<u8> {
    let img = image::GrayImage::from_fn(w, h, |x, y| {
        let inside = (w / 4..3 * w / 4).contains(&x) && (h / 4..3 * h / 4).contains(&y);
        image::Luma([if inside {
            20
        } else {
            ((x * 7 + y * 3) % 200 + 40) as u8
        }])
    });
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(&img)
        .unwrap();
    out
}

/// The shipped sample sequence.
pub fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/sample")
}

/// Replaces the line of `path` that starts with `prefix` by `line`.
pub fn set_line(path: &Path, prefix: &str, line: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    let old = text
        .lines()
        .find(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("{}: no line `{prefix}`", path.display()));
    std::fs::write(path, text.replacen(old, line, 1)).unwrap();
}

/// A shipped scenario file's text.
pub fn scenario_text(name: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("models/scenarios/{name}.toml")),
    )
    .unwrap()
}
