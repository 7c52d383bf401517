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

/// What --mcap wrote (the file, and how long the run waited for the writer).
#[cfg(feature = "mcap")]
pub type Written = tagloop::viz::McapWritten;
#[cfg(not(feature = "mcap"))]
pub type Written = std::convert::Infallible;

/// Runs the simulation, writing it to --mcap when given; returns what was written.
pub fn run_sim(
    scenario: tagloop::sim::Scenario,
    options: tagloop::sim::SimOptions,
    args: &McapArgs,
    command: &str,
) -> anyhow::Result<(tagloop::sim::SimResult, Option<Written>)> {
    #[cfg(feature = "mcap")]
    if let Some(mut run) = args.open()? {
        use tagloop::sim::{Models, Sim};
        run.metadata(
            "command",
            std::collections::BTreeMap::from([("command".to_string(), command.to_string())]),
        );
        let models = Models::for_scenario(&scenario)?;
        let sim = Sim::new(scenario, models, options)?;
        let mut obs = tagloop::viz::SimMcap::new(run)?;
        let res = sim.run_observed(&mut obs)?;
        return Ok((res, Some(obs.finish()?)));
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
) -> anyhow::Result<(tagloop::dataset::record::RecordSummary, Option<Written>)> {
    use tagloop::dataset::record::{record, record_observed};
    #[cfg(feature = "mcap")]
    if let Some(mut run) = args.open()? {
        run.metadata(
            "command",
            std::collections::BTreeMap::from([("command".to_string(), "record".to_string())]),
        );
        let mut obs = tagloop::viz::SimMcap::new(run)?;
        let s = record_observed(scenario, out, opts, &mut obs)?;
        return Ok((s, Some(obs.finish()?)));
    }
    #[cfg(not(feature = "mcap"))]
    {
        let _ = (args.open()?, record_observed);
    }
    Ok((record(scenario, out, opts)?, None))
}

/// The `--json` keys of what --mcap wrote: `mcap` (the file, or null), and with a file
/// `mcap_frames`, `mcap_queue_wait_s` (the run blocked on the writer's full queue) and
/// `mcap_drain_s` (the run's end waited for the file).
pub fn add_json(v: &mut serde_json::Value, written: Option<&Written>) {
    v["mcap"] = serde_json::Value::Null;
    #[cfg(feature = "mcap")]
    if let Some(w) = written {
        v["mcap"] = serde_json::json!(w.path.display().to_string());
        v["mcap_frames"] = serde_json::json!(w.frames);
        v["mcap_queue_wait_s"] = serde_json::json!(w.queue_wait_s);
        v["mcap_drain_s"] = serde_json::json!(w.drain_s);
    }
    #[cfg(not(feature = "mcap"))]
    let _ = written;
}

/// One line on what --mcap wrote and what it cost the run.
pub fn describe(written: &Written) -> String {
    #[cfg(feature = "mcap")]
    {
        let w = written;
        format!(
            "{} ({} frames; waited {:.2} s on the writer's full queue, {:.2} s for the file at the end)",
            w.path.display(),
            w.frames,
            w.queue_wait_s,
            w.drain_s
        )
    }
    #[cfg(not(feature = "mcap"))]
    match *written {}
}
