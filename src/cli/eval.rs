//! `tagloop eval`.
pub type EvalArgs = super::NotYet;

pub fn run(a: EvalArgs) -> anyhow::Result<std::process::ExitCode> {
    a.run("eval")
}
