//! SIGINT, SIGTERM and SIGKILL at a random (seeded) moment of `sim --mcap`, `record --mcap`
//! and `mc`: afterwards no output under its final name fails to open with the standard
//! readers (PyPI `mcap`'s `make_reader`, pyarrow); the two clean signals exit with 130 / 143
//! and say what they left. And two runs at once on one output: one succeeds, one is refused
//! by name.

use crate::support::checkers::venv_python;
use crate::support::hostile::scratch;
use rand::{Rng, SeedableRng};
use std::io::Read;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Generous bound for a run of a few seconds on a loaded 2-core machine.
const TIMEOUT: Duration = Duration::from_secs(120);

fn spawn(args: &[&str], cwd: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_tagloop"))
        .args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn tagloop")
}

/// Waits for `child` (killing it after [`TIMEOUT`]); returns its status and stderr.
fn finish(mut child: Child) -> (std::process::ExitStatus, String) {
    let mut err = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > TIMEOUT {
            let _ = child.kill();
            panic!("tagloop did not end within {TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    (status, reader.join().unwrap())
}

/// Every `*.mcap` and `*.parquet` under `dir` (final names only: hidden temporaries are not
/// outputs).
fn outputs(dir: &Path, found: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        if p.is_dir() {
            outputs(&p, found);
        } else if !name.starts_with('.') && (name.ends_with(".mcap") || name.ends_with(".parquet"))
        {
            found.push(p);
        }
    }
}

/// Opens every file with the standard reader of its format; panics naming the first that fails.
fn check_open(py: &Path, files: &[PathBuf], context: &str) {
    if files.is_empty() {
        return;
    }
    let script = r#"
import sys
from mcap.reader import make_reader
import pyarrow.parquet as pq
for f in sys.argv[1:]:
    if f.endswith(".mcap"):
        with open(f, "rb") as fh:
            r = make_reader(fh)
            r.get_summary()
            n = sum(1 for _ in r.iter_messages())
    else:
        n = pq.read_table(f).num_rows
    print(f, n)
"#;
    let o = Command::new(py)
        .arg("-c")
        .arg(script)
        .args(files)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{context}: an output under its final name does not open: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Runs `args` in a fresh directory three times, sending SIGINT, SIGTERM, SIGKILL at a
/// seeded random moment after `started` (relative to the directory) appears.
fn signal_at_random_moment(name: &str, args: &[&str], started: &str, seed: u64) {
    let Some(py) = venv_python(&["mcap", "pyarrow"]) else {
        return;
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for (sig, sig_name, code) in [
        (libc::SIGINT, "SIGINT", 130),
        (libc::SIGTERM, "SIGTERM", 143),
        (libc::SIGKILL, "SIGKILL", 0),
    ] {
        let d = scratch("regress_signals", &format!("{name}-{sig_name}"));
        let child = spawn(args, &d);
        let t0 = Instant::now();
        while !d.join(started).exists() && t0.elapsed() < TIMEOUT {
            std::thread::sleep(Duration::from_millis(2));
        }
        let delay_ms = rng.gen_range(0..400);
        std::thread::sleep(Duration::from_millis(delay_ms));
        // SAFETY: kill(2) on the pid of a child this test spawned and has not yet waited for.
        unsafe {
            libc::kill(child.id() as libc::pid_t, sig);
        }
        let (status, stderr) = finish(child);
        let context = format!("{name} with {sig_name} after {delay_ms} ms: {status:?} {stderr}");
        if sig == libc::SIGKILL {
            assert!(
                status.signal() == Some(libc::SIGKILL) || status.code() == Some(0),
                "{context}"
            );
        } else if status.code() != Some(0) {
            // Unless the run had already finished, it stops cleanly and says so.
            assert_eq!(status.code(), Some(code), "{context}");
            assert!(
                stderr.contains(&format!("interrupted by {sig_name}")),
                "{context}"
            );
        }
        let mut found = Vec::new();
        outputs(&d, &mut found);
        check_open(&py, &found, &context);
    }
}

#[test]
fn sim_mcap_survives_signals() {
    signal_at_random_moment(
        "sim",
        &[
            "sim",
            "--scenario",
            "hover",
            "--duration",
            "4",
            "--no-video",
            "--mcap",
            "run.mcap",
            "--out",
            "o",
        ],
        ".run.mcap.tmp",
        1,
    );
}

#[test]
fn record_mcap_survives_signals() {
    signal_at_random_moment(
        "record",
        &[
            "record",
            "--scenario",
            "hover",
            "--duration",
            "3",
            "--resolution",
            "160x120",
            "--no-noise",
            "--out",
            "seq",
            "--mcap",
            "rec.mcap",
        ],
        ".rec.mcap.tmp",
        2,
    );
}

#[test]
fn mc_part_survives_signals() {
    signal_at_random_moment(
        "mc",
        &[
            "mc",
            "hover",
            "--runs",
            "6",
            "--detector",
            "truth",
            "--duration",
            "3",
            "--out",
            "parts",
        ],
        "parts/.part-00000-of-00001.parquet.lock",
        3,
    );
}

/// Starts both runs at once; exactly one succeeds and the other is refused naming `needle`.
fn one_wins(args: &[&str], cwd: &Path, needle: &str) {
    let a = spawn(args, cwd);
    let b = spawn(args, cwd);
    let (ra, ea) = finish(a);
    let (rb, eb) = finish(b);
    let ok = [ra.success(), rb.success()];
    assert_eq!(
        ok.iter().filter(|&&x| x).count(),
        1,
        "exactly one of two concurrent runs succeeds: {ra:?} {ea}\n{rb:?} {eb}"
    );
    let refused = if ok[0] { &eb } else { &ea };
    assert!(
        refused.contains(needle)
            && (refused.contains("in use by another run")
                || refused.contains("already being run")
                || refused.contains("not empty")
                || refused.contains("exists")),
        "the refusal names the output: {refused}"
    );
}

#[test]
fn two_sims_on_one_out_dir_one_is_refused() {
    let d = scratch("regress_signals", "conc-sim");
    let args = [
        "sim",
        "--scenario",
        "hover",
        "--duration",
        "1",
        "--detector",
        "truth",
        "--out",
        "conc",
        "--json",
    ];
    one_wins(&args, &d, "conc");
    // The winner's files are whole and the lock is gone.
    assert!(d.join("conc/log.csv").exists());
    assert!(!d
        .join("conc")
        .join(tagloop::limits::OUTPUT_LOCK_NAME)
        .exists());
}

#[test]
fn two_runs_of_one_mc_shard_one_is_refused() {
    let d = scratch("regress_signals", "conc-mc");
    let args = [
        "mc",
        "hover",
        "--runs",
        "3",
        "--detector",
        "truth",
        "--duration",
        "1",
        "--out",
        "parts",
        "--json",
    ];
    one_wins(&args, &d, "part-00000-of-00001");
}
