//! `tagloop latency`.
pub type LatencyArgs = super::NotYet;

pub fn run(a: LatencyArgs) -> anyhow::Result<std::process::ExitCode> {
    a.run("bench latency")
}
