//! Golden files shared by the refactor-proof tests (`golden_replay.rs`, `golden_scenarios.rs`).
//!
//! A golden is a text file under `tests/golden/`. Floats are written with `{:?}` (Rust's
//! shortest representation that parses back to the same `f64`), so equal text means equal
//! bits. Long logs are kept small by a hash: FNV-1a 64 (offset basis 0xcbf29ce484222325,
//! prime 0x100000001b3) over the little-endian bytes of each value's `f64::to_bits()`, the
//! values taken row by row in the order the golden's header lists.
//!
//! `TAGLOOP_BLESS=1 cargo test --test it NAME` rewrites the goldens (after a change that is
//! meant to change numbers); otherwise a mismatch writes the actual text under the target
//! directory and names the first differing line and column.

use std::path::{Path, PathBuf};

/// FNV-1a 64 over `f64` bit patterns (see the module docs).
#[derive(Debug, Clone, Copy)]
pub struct Fnv(pub u64);

impl Default for Fnv {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    pub fn bytes(&mut self, b: &[u8]) {
        for x in b {
            self.0 = (self.0 ^ u64::from(*x)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    pub fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.bytes(&x.to_bits().to_le_bytes());
        }
    }
}

/// A row of floats as CSV, each with `{:?}` (round-trips exactly).
pub fn csv_line(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:?}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// Compares `actual` with `tests/golden/<name>` (or rewrites it under `TAGLOOP_BLESS=1`).
pub fn check(name: &str, actual: &str) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden")
        .join(name);
    if std::env::var("TAGLOOP_BLESS").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(path.parent().expect("golden dir")).expect("create golden dir");
        std::fs::write(&path, actual).expect("write golden");
        eprintln!("blessed {}", path.display());
        return;
    }
    let expected = match std::fs::read_to_string(&path) {
        Ok(s) => s,
        Err(e) => panic!(
            "{}: {e}; run with TAGLOOP_BLESS=1 to create it",
            path.display()
        ),
    };
    if expected == actual {
        return;
    }
    let out: PathBuf = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("golden")
        .join(name);
    std::fs::create_dir_all(out.parent().expect("out dir")).expect("create out dir");
    std::fs::write(&out, actual).expect("write actual");
    let (line, col, exp, act) = first_difference(&expected, actual);
    panic!(
        "golden {name} differs from {} first at line {line}, column {col}\n  expected: {exp}\n  \
         actual:   {act}\nactual output written to {} (TAGLOOP_BLESS=1 rewrites the golden \
         if the change is intended)",
        path.display(),
        out.display()
    );
}

/// 1-based line and CSV column (field) of the first difference, and both lines.
fn first_difference(a: &str, b: &str) -> (usize, usize, String, String) {
    let (mut la, mut lb) = (a.lines(), b.lines());
    let mut n = 0;
    loop {
        n += 1;
        match (la.next(), lb.next()) {
            (Some(x), Some(y)) if x == y => continue,
            (x, y) => {
                let (x, y) = (x.unwrap_or("<end of file>"), y.unwrap_or("<end of file>"));
                let col = x
                    .split(',')
                    .zip(y.split(','))
                    .position(|(p, q)| p != q)
                    .unwrap_or_else(|| x.split(',').count().min(y.split(',').count()))
                    + 1;
                return (n, col, x.to_string(), y.to_string());
            }
        }
    }
}

/// The reference's drag-free airframe with instantaneous motors
/// (`models/airframe-reference.toml`): every golden run pins it, so that the goldens keep
/// proving Beard's model bit for bit whatever the shipped airframe's air.
pub fn reference_airframe() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/airframe-reference.toml")
}

/// The estimator of the drag-free airframe (`models/estimator-reference.toml`: no drag in
/// its specific-force model), pinned with [`reference_airframe`].
pub fn reference_estimator() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/estimator-reference.toml")
}
