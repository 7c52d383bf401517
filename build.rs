//! Embeds the source revision (`TAGLOOP_GIT_REV`) that `tagloop mc` writes into the metadata
//! of its Parquet parts: the environment's `TAGLOOP_GIT_REV` if set, else the commit the build
//! started from (`git rev-parse HEAD`), with `+modified` when the build inputs differ from that
//! commit, else "unknown" (a source tarball, or no git).
//!
//! The script re-runs only when a build input changes (`src/`, `models/`, the manifest, the
//! lock file), which recompiles the crate anyway; a commit that changes no input costs no
//! rebuild. A commit of modified inputs therefore keeps the `+modified` label of its parent
//! until the next change: the label names the commit the binary was built from, never a later
//! one.
use std::process::Command;

/// What the binary is built from; each also recompiles the crate when it changes.
const INPUTS: &[&str] = &["src", "models", "Cargo.toml", "Cargo.lock", "build.rs"];

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    println!("cargo:rerun-if-env-changed=TAGLOOP_GIT_REV");
    for p in INPUTS {
        println!("cargo:rerun-if-changed={p}");
    }
    let rev = std::env::var("TAGLOOP_GIT_REV").ok().or_else(|| {
        let head = git(&["rev-parse", "--short=12", "HEAD"]).filter(|s| !s.is_empty())?;
        let mut args = vec!["status", "--porcelain", "--"];
        args.extend_from_slice(INPUTS);
        let modified = git(&args).is_none_or(|s| !s.is_empty());
        Some(if modified {
            format!("{head}+modified")
        } else {
            head
        })
    });
    println!(
        "cargo:rustc-env=TAGLOOP_GIT_REV={}",
        rev.unwrap_or_else(|| "unknown".into())
    );
}
