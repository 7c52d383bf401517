//! Optional independent checkers (the Python readers in the `.venv` that `.ci/setup.sh` makes).
//! A test that cannot find one prints why and skips that check on a developer's machine; under
//! `CI=true` it fails instead, so CI never passes a check it did not run.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Whether the suite runs in CI: the environment variable `CI` is `true` (or `1`), as CI
/// services set it.
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v.eq_ignore_ascii_case("true") || v == "1")
}

/// `what` is unavailable (`fix`: how to provide it): panics under `CI=true`, otherwise prints
/// `SKIPPED: ...` so that the skip shows in `cargo test -- --nocapture` output.
pub fn unavailable(what: &str, fix: &str) {
    assert!(
        !in_ci(),
        "{what} is unavailable and CI=true, where no check may be skipped ({fix})"
    );
    println!("SKIPPED: {what} is unavailable ({fix})");
}

/// The Python interpreter of the repository's `.venv` if it exists and imports every module of
/// `modules`; otherwise `None` after [`unavailable`] (which panics under `CI=true`).
pub fn venv_python(modules: &[&str]) -> Option<PathBuf> {
    let py = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    let what = if modules.is_empty() {
        format!("{}", py.display())
    } else {
        format!("{} with {}", py.display(), modules.join(", "))
    };
    let fix = "run .ci/setup.sh to create the .venv";
    if !py.exists() {
        unavailable(&what, fix);
        return None;
    }
    if !modules.is_empty() {
        let imports = format!("import {}", modules.join(", "));
        let ok = Command::new(&py)
            .args(["-c", &imports])
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            unavailable(&what, fix);
            return None;
        }
    }
    Some(py)
}
