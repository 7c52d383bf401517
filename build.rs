//! Embeds the git revision (`TAGLOOP_GIT_REV`) for the metadata of Monte Carlo results:
//! the environment's `TAGLOOP_GIT_REV` if set, else `git rev-parse HEAD`, else "unknown"
//! (a source tarball, or no git).
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
}

fn main() {
    let rev = std::env::var("TAGLOOP_GIT_REV")
        .ok()
        .or_else(|| git(&["rev-parse", "--short=12", "HEAD"]))
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=TAGLOOP_GIT_REV={rev}");
    println!("cargo:rerun-if-env-changed=TAGLOOP_GIT_REV");
    println!("cargo:rerun-if-changed=build.rs");
    // Rebuild when HEAD moves: HEAD itself, the branch it names, packed refs (paths resolved by
    // git, so a worktree works too).
    let mut watch = vec!["HEAD".to_string(), "packed-refs".to_string()];
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watch.push(r);
    }
    for w in watch {
        if let Some(p) = git(&["rev-parse", "--git-path", &w]) {
            println!("cargo:rerun-if-changed={p}");
        }
    }
}
