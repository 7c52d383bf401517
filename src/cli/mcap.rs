//! `--mcap FILE.mcap`, shared by `sim`, `record`, `eval` and `bench latency`.

use std::path::PathBuf;

#[derive(clap::Args, Debug, Clone, Default)]
pub struct McapArgs {
    /// Also write the run as one MCAP file (camera, detections, poses, estimate, truth,
    /// commands on one timeline; opens in Foxglove and Rerun).
    #[arg(long, value_name = "FILE.mcap")]
    pub mcap: Option<PathBuf>,
    /// Overwrite an existing --mcap file: set from the command's own `--force`.
    #[arg(skip)]
    pub force: bool,
}

#[cfg(feature = "mcap")]
impl McapArgs {
    /// The opened file, if --mcap was given (checked before the run starts).
    pub fn open(&self) -> anyhow::Result<Option<tagloop::viz::McapRun>> {
        self.mcap
            .as_ref()
            .map(|p| tagloop::viz::McapRun::create(p, self.force).map_err(Into::into))
            .transpose()
    }
}

#[cfg(not(feature = "mcap"))]
impl McapArgs {
    pub fn open(&self) -> anyhow::Result<Option<std::convert::Infallible>> {
        anyhow::ensure!(
            self.mcap.is_none(),
            "--mcap needs tagloop built with the `mcap` feature"
        );
        Ok(None)
    }
}

/// Runs the simulation, writing it to --mcap when given; returns the file written.
pub fn run_sim(
    scenario: tagloop::sim::Scenario,
    options: tagloop::sim::SimOptions,
    args: &McapArgs,
    command: &str,
) -> anyhow::Result<(tagloop::sim::SimResult, Option<PathBuf>)> {
    #[cfg(feature = "mcap")]
    if let Some(mut run) = args.open()? {
        use tagloop::sim::{Models, Sim};
        run.metadata(
            "command",
            std::collections::BTreeMap::from([("command".to_string(), command.to_string())]),
        );
        let models = Models::for_scenario(&scenario)?;
        let sim = Sim::new(scenario, models, options)?;
        let mut obs = tagloop::viz::SimMcap::new(run);
        let res = sim.run_observed(&mut obs)?;
        let path = obs.run.finish()?;
        return Ok((res, Some(path)));
    }
    #[cfg(not(feature = "mcap"))]
    {
        let _ = (args.open()?, command);
    }
    Ok((tagloop::sim::run(scenario, options)?, None))
}

/// `record`, writing the run to --mcap as well when given.
pub fn run_record(
    scenario: tagloop::sim::Scenario,
    out: &std::path::Path,
    opts: &tagloop::dataset::record::RecordOptions,
    args: &McapArgs,
) -> anyhow::Result<(tagloop::dataset::record::RecordSummary, Option<PathBuf>)> {
    use tagloop::dataset::record::{record, record_observed};
    #[cfg(feature = "mcap")]
    if let Some(mut run) = args.open()? {
        run.metadata(
            "command",
            std::collections::BTreeMap::from([("command".to_string(), "record".to_string())]),
        );
        let mut obs = tagloop::viz::SimMcap::new(run);
        let s = record_observed(scenario, out, opts, &mut obs)?;
        return Ok((s, Some(obs.run.finish()?)));
    }
    #[cfg(not(feature = "mcap"))]
    {
        let _ = (args.open()?, record_observed);
    }
    Ok((record(scenario, out, opts)?, None))
}
