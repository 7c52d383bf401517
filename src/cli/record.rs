//! `tagloop record`.
pub type RecordArgs = super::NotYet;

pub fn run(a: RecordArgs) -> anyhow::Result<std::process::ExitCode> {
    a.run("record")
}
