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
    run_with: SimRunner<'_>,
) -> anyhow::Result<(tagloop::sim::SimResult, Option<Written>)> {
    let models = tagloop::sim::Models::for_scenario(&scenario)?;
    #[cfg(feature = "mcap")]
    if let Some(mut run) = args.open()? {
        run.metadata(
            "command",
            std::collections::BTreeMap::from([("command".to_string(), command.to_string())]),
        );
        let mut obs = tagloop::viz::SimMcap::new(run)?;
        let res = run_with(scenario, models, options, &mut obs)?;
        return Ok((res, Some(obs.finish()?)));
    }
    #[cfg(not(feature = "mcap"))]
    {
        let _ = (args.open()?, command);
    }
    let res = run_with(scenario, models, options, &mut tagloop::sim::NoObserver)?;
    Ok((res, None))
}

/// How [`run_sim`] runs the observed simulation: [`inline_sim`], or the threaded loop.
pub type SimRunner<'a> =
    &'a mut dyn FnMut(
        tagloop::sim::Scenario,
        tagloop::sim::Models,
        tagloop::sim::SimOptions,
        &mut dyn tagloop::sim::SimObserver,
    ) -> Result<tagloop::sim::SimResult, tagloop::sim::SimError>;

/// The single-threaded [`tagloop::sim::Sim`], for [`run_sim`].
pub fn inline_sim(
    scenario: tagloop::sim::Scenario,
    models: tagloop::sim::Models,
    options: tagloop::sim::SimOptions,
    obs: &mut dyn tagloop::sim::SimObserver,
) -> Result<tagloop::sim::SimResult, tagloop::sim::SimError> {
    tagloop::sim::Sim::new(scenario, models, options)?.run_observed(obs)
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

/// `tagloop bench mcap`: what `--mcap` costs a sim run.
#[derive(clap::Args, Debug)]
pub struct McapBenchArgs {
    #[command(flatten)]
    pub scenario: super::ScenarioArgs,
    /// Pairs of runs (without, then with the MCAP writer), in [1, 100]; medians are reported.
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Directory for the MCAP files (each is deleted after its run; default: the system's
    /// temporary directory). A 30 s 640x480 run writes ~290 MB.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

/// The budget of issue 14: writing may slow `sim --no-video` by at most 20 %.
#[cfg(feature = "mcap")]
pub const MCAP_BUDGET_RATIO: f64 = 1.2;

#[cfg(feature = "mcap")]
fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

/// The 1-minute load average (Linux), to read the figures against.
#[cfg(feature = "mcap")]
fn load_1m() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[cfg(not(feature = "mcap"))]
pub fn run_bench(_a: McapBenchArgs) -> anyhow::Result<std::process::ExitCode> {
    anyhow::bail!("`bench mcap` needs tagloop built with the `mcap` feature")
}

/// Runs the scenario `--runs` times without and with the MCAP writer, interleaved (so a
/// change in the machine's load hits both), in this process, and reports the median wall
/// times, their ratio against [`MCAP_BUDGET_RATIO`] and how long the sim waited.
#[cfg(feature = "mcap")]
pub fn run_bench(a: McapBenchArgs) -> anyhow::Result<std::process::ExitCode> {
    use std::time::Instant;
    use tagloop::sim::{Models, Sim, SimOptions};
    tagloop::limits::count_in_range("--runs", a.runs as u64, 1, 100)?;
    let scenario = a.scenario.resolve(&["apriltag", "opencv"])?;
    let dir = match &a.dir {
        Some(d) => tempfile::tempdir_in(d),
        None => tempfile::tempdir(),
    }
    .map_err(|e| anyhow::anyhow!("--dir: cannot make a temporary directory: {e}"))?;
    let file = dir.path().join("bench.mcap");
    let load_start = load_1m();
    let (mut plain, mut with) = (Vec::new(), Vec::new());
    let (mut wait, mut drain) = (Vec::new(), Vec::new());
    let (mut bytes, mut frames) = (0u64, 0u64);
    for i in 0..a.runs {
        let t0 = Instant::now();
        let res = tagloop::sim::run(scenario.clone(), SimOptions::default())?;
        plain.push(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        let models = Models::for_scenario(&scenario)?;
        let sim = Sim::new(scenario.clone(), models, SimOptions::default())?;
        let mut obs = tagloop::viz::SimMcap::new(tagloop::viz::McapRun::create(&file, true)?)?;
        let res_mcap = sim.run_observed(&mut obs)?;
        let w = obs.finish()?;
        with.push(t0.elapsed().as_secs_f64());
        anyhow::ensure!(
            res.metrics.frames == res_mcap.metrics.frames && w.frames == res.metrics.frames,
            "run {i}: the observed run differs from the plain one"
        );
        wait.push(w.queue_wait_s);
        drain.push(w.drain_s);
        frames = w.frames;
        bytes = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
        std::fs::remove_file(&file).ok();
        if !a.json {
            eprintln!(
                "run {}: {:.2} s without, {:.2} s with --mcap (waited {:.2} s + {:.2} s)",
                i + 1,
                plain[i],
                with[i],
                w.queue_wait_s,
                w.drain_s
            );
        }
    }
    let (p, m) = (median(&plain), median(&with));
    let ratio = m / p;
    let v = serde_json::json!({
        "scenario": scenario.name, "duration_s": scenario.duration_s, "runs": a.runs,
        "frames": frames, "mcap_bytes": bytes,
        "plain_median_s": p, "mcap_median_s": m, "ratio": ratio,
        "budget_ratio": MCAP_BUDGET_RATIO, "met": ratio <= MCAP_BUDGET_RATIO,
        "queue_wait_median_s": median(&wait), "drain_median_s": median(&drain),
        "plain_s": plain, "mcap_s": with,
        "load_1m_start": load_start, "load_1m_end": load_1m(),
        "cores": std::thread::available_parallelism().map_or(1, |n| n.get()),
    });
    if a.json {
        println!("{v}");
    } else {
        println!(
            "{} ({} s, {} frames, {:.0} MB): median {:.2} s without, {:.2} s with --mcap: {:.2}x \
             (budget {:.1}x: {}); the sim waited {:.2} s on the queue and {:.2} s at the end \
             (medians of {}; load {} -> {})",
            scenario.name,
            scenario.duration_s,
            frames,
            bytes as f64 / 1e6,
            p,
            m,
            ratio,
            MCAP_BUDGET_RATIO,
            if ratio <= MCAP_BUDGET_RATIO {
                "met"
            } else {
                "NOT met"
            },
            median(&wait),
            median(&drain),
            a.runs,
            load_start.map_or("?".into(), |l| format!("{l:.1}")),
            load_1m().map_or("?".into(), |l| format!("{l:.1}")),
        );
    }
    Ok(std::process::ExitCode::SUCCESS)
}
