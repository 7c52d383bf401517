//! `tagloop detect`.
pub type DetectArgs = super::NotYet;

pub fn run(a: DetectArgs) -> anyhow::Result<std::process::ExitCode> {
    a.run("detect")
}
pub type DetectBenchArgs = super::NotYet;

pub fn run_bench(a: DetectBenchArgs) -> anyhow::Result<std::process::ExitCode> {
    a.run("bench detect")
}
