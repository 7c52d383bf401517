//! `tagloop sim`.
pub type SimArgs = super::NotYet;

pub fn run(a: SimArgs) -> anyhow::Result<std::process::ExitCode> {
    a.run("sim")
}
