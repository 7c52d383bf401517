//! `tagloop bench`.
pub type DynamicsBenchArgs = super::NotYet;

pub fn run_dynamics(a: DynamicsBenchArgs) -> anyhow::Result<std::process::ExitCode> {
    a.run("bench dynamics")
}
