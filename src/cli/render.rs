//! `tagloop render`.
pub type RenderArgs = super::NotYet;

pub fn run(a: RenderArgs) -> anyhow::Result<std::process::ExitCode> {
    a.run("render")
}
pub type RenderBenchArgs = super::NotYet;

pub fn run_bench(a: RenderBenchArgs) -> anyhow::Result<std::process::ExitCode> {
    a.run("bench render")
}
