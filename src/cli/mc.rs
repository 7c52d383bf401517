//! `tagloop mc`: sharded Monte Carlo batches with Parquet results, and `tagloop mc merge`.

#[cfg(feature = "parquet")]
use anyhow::Context;
use clap::{Args, Subcommand};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
#[cfg(feature = "parquet")]
use tagloop::sim::{
    batch::{self, RunSpec, Shard},
    sweep::Sweep,
    Models,
};

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct McArgs {
    #[command(subcommand)]
    pub command: Option<McCommand>,
    /// Embedded scenario name or scenario file.
    #[arg(required = true)]
    pub scenario: Option<String>,
    /// Runs in the whole batch (all shards together); run j has seed hash(scenario seed, j).
    #[arg(long, required = true)]
    pub runs: Option<u64>,
    /// Parameter sweep file (grid or seeded random sampling, see docs/mc.md).
    #[arg(long)]
    pub sweep: Option<PathBuf>,
    /// Directory for the Parquet part (`part-IIIII-of-KKKKK.parquet`).
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// This process's shard `I/K` (0-based). Without it: SLURM_ARRAY_TASK_ID /
    /// SLURM_ARRAY_TASK_COUNT, JOB_COMPLETION_INDEX or HQ_TASK_ID (with --shard-count or
    /// TAGLOOP_SHARD_COUNT), else the whole batch.
    #[arg(long)]
    pub shard: Option<String>,
    /// Shard count for Kubernetes Indexed Jobs and HyperQueue arrays.
    #[arg(long)]
    pub shard_count: Option<u32>,
    #[command(flatten)]
    pub overrides: super::ScenarioOverrides,
    /// Replace an existing part file of this shard.
    #[arg(long)]
    pub force: bool,
    /// Print one JSON object for the shard instead of the summary.
    #[arg(long)]
    pub json: bool,
}

#[derive(Subcommand, Debug)]
pub enum McCommand {
    /// Concatenate a directory of parts; report missing and duplicate runs; summarize.
    Merge(MergeArgs),
}

#[derive(Args, Debug)]
pub struct MergeArgs {
    /// Directory holding `part-*.parquet`.
    pub dir: PathBuf,
    /// Merged file (default DIR/merged.parquet).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an existing merged file (and landing_envelope.png).
    #[arg(long)]
    pub force: bool,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
    /// The two swept parameters the landing envelope is drawn over, `X,Y` (default: the
    /// first two swept parameters of a landing batch; docs/landing.md).
    #[arg(long, value_name = "X,Y")]
    pub envelope: Option<String>,
}

/// Progress of a batch on stderr, also under `--json` (stdout stays JSON): a bar on a
/// terminal; in batch jobs and pipes one line at each tenth of the batch and at most every
/// [`PROGRESS_LINE_S`] seconds between.
pub struct BatchProgress {
    bar: Option<indicatif::ProgressBar>,
    len: u64,
    done: std::sync::atomic::AtomicU64,
    start: std::time::Instant,
    last_line: std::sync::Mutex<std::time::Instant>,
}

/// Longest gap between two progress lines when stderr is not a terminal, s.
pub const PROGRESS_LINE_S: f64 = 30.0;

impl BatchProgress {
    /// One finished run (called from the batch's threads).
    pub fn inc(&self, n: u64) {
        use std::sync::atomic::Ordering;
        if let Some(b) = &self.bar {
            b.inc(n);
            return;
        }
        let done = self.done.fetch_add(n, Ordering::Relaxed) + n;
        let tenth = |k: u64| k * 10 / self.len.max(1);
        let now = std::time::Instant::now();
        let mut last = self.last_line.lock().unwrap_or_else(|e| e.into_inner());
        let decile = tenth(done) != tenth(done - n);
        if decile || now.duration_since(*last).as_secs_f64() >= PROGRESS_LINE_S {
            *last = now;
            let el = now.duration_since(self.start).as_secs_f64();
            let eta = el / done.max(1) as f64 * self.len.saturating_sub(done) as f64;
            eprintln!(
                "runs {done}/{} ({:.0} %), {el:.0} s elapsed, eta {eta:.0} s",
                self.len,
                100.0 * done as f64 / self.len.max(1) as f64
            );
        }
    }

    /// Clears the bar (the lines stay).
    pub fn finish_and_clear(self) {
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
    }
}

/// The progress of a batch of `len` runs ([`BatchProgress`]).
pub fn batch_bar(len: u64) -> Option<BatchProgress> {
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(len);
        b.set_style(
            indicatif::ProgressStyle::with_template("runs [{bar:40}] {pos}/{len} eta {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        b
    });
    let now = std::time::Instant::now();
    Some(BatchProgress {
        bar,
        len,
        done: std::sync::atomic::AtomicU64::new(0),
        start: now,
        last_line: std::sync::Mutex::new(now),
    })
}

#[cfg(not(feature = "parquet"))]
pub fn run(_: McArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`tagloop mc` needs the `parquet` cargo feature (this build has it off)")
}

#[cfg(feature = "parquet")]
pub fn run(a: McArgs) -> anyhow::Result<ExitCode> {
    if let Some(McCommand::Merge(m)) = a.command {
        return merge(m);
    }
    let (Some(name), Some(runs), Some(out)) = (a.scenario.clone(), a.runs, a.out.clone()) else {
        anyhow::bail!("mc needs SCENARIO, --runs and --out");
    };
    anyhow::ensure!(
        (1..=10_000_000).contains(&runs),
        "--runs must be in [1, 10000000], not {runs}"
    );
    let scenario = a.overrides.apply(&name, &["apriltag", "opencv", "truth"])?;
    let models = Models::for_scenario(&scenario)?;
    let sweep = a.sweep.as_deref().map(Sweep::load).transpose()?;
    let shard = Shard::resolve(a.shard.as_deref(), a.shard_count, &|k| {
        std::env::var(k).ok()
    })?;
    let range = shard.range(runs);
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let part = out.join(results::part_name(shard.index, shard.count));
    // Before the claim, so that a signal from the moment the shard is claimed is handled.
    let interrupt = super::Interrupt::install()?;
    // One process per shard: a second run of the same shard at once is refused by name.
    let lock_name = format!(".{}.lock", results::part_name(shard.index, shard.count));
    let _claim = tagloop::limits::claim_lock(&out, &lock_name, "--out").with_context(|| {
        format!(
            "shard {}/{} is already being run into {}",
            shard.index,
            shard.count,
            out.display()
        )
    })?;
    anyhow::ensure!(
        a.force || !part.exists(),
        "{} exists (pass --force to replace it)",
        part.display()
    );
    let mut specs = Vec::with_capacity((range.end - range.start) as usize);
    for j in range.clone() {
        let mut s = scenario.clone();
        s.seed = batch::run_seed(scenario.seed, j);
        let mut m = models.clone();
        let values = match &sweep {
            Some(sw) => {
                let v = sw.point(j);
                sw.apply(j, &v, &mut s, &mut m)?;
                v
            }
            None => Vec::new(),
        };
        specs.push(RunSpec {
            index: j,
            scenario: s,
            models: m,
            values,
        });
    }
    let bar = batch_bar(specs.len() as u64);
    let wall = std::time::Instant::now();
    let total = specs.len();
    let outcomes = batch::run_batch_until(
        specs,
        &|| {
            if let Some(b) = &bar {
                b.inc(1);
            }
        },
        &interrupt.stop,
    )?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if interrupt.is_set() {
        return Ok(interrupt.exit(&format!(
            "{} of {total} runs of shard {}/{} had finished; {} not written (run the shard again)",
            outcomes.len(),
            shard.index,
            shard.count,
            part.display()
        )));
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let names = sweep.as_ref().map(Sweep::names).unwrap_or_default();
    let config_hash = results::fnv1a_hex(&[
        &format!("{scenario:?}"),
        &format!("{models:?}"),
        sweep.as_ref().map_or("", |s| s.text()),
    ]);
    results::write(
        &part,
        &scenario,
        &names,
        &outcomes,
        results::PartMeta {
            scenario: scenario.name.clone(),
            config_hash: config_hash.clone(),
            runs_total: runs,
            shard_index: shard.index,
            shard_count: shard.count,
            run_start: range.start,
            run_end: range.end,
            version: env!("CARGO_PKG_VERSION").to_string(),
            git_rev: env!("TAGLOOP_GIT_REV").to_string(),
        },
    )?;
    let n = outcomes.len();
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "scenario": scenario.name,
                "shard": format!("{}/{}", shard.index, shard.count),
                "run_start": range.start,
                "run_end": range.end,
                "runs": n,
                "runs_total": runs,
                "part": part.display().to_string(),
                "config_hash": config_hash,
                "wall_s": wall_s,
                "runs_per_s": n as f64 / wall_s.max(1e-9),
            })
        );
    } else {
        println!(
            "mc {}: shard {}/{} ran runs {}..{} of {runs} in {wall_s:.1} s -> {}",
            scenario.name,
            shard.index,
            shard.count,
            range.start,
            range.end,
            part.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(feature = "parquet")]
fn merge(a: MergeArgs) -> anyhow::Result<ExitCode> {
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| a.dir.join("merged.parquet"));
    anyhow::ensure!(
        a.force || !out.exists(),
        "{} exists (pass --force to replace it)",
        out.display()
    );
    let png = out
        .parent()
        .unwrap_or(std::path::Path::new("."))
        .join("landing_envelope.png");
    let m = results::merge(&a.dir, &out)?;
    let complete = m.missing.is_empty() && m.duplicates.is_empty();
    let envelope = landing_envelope(&m, a.envelope.as_deref(), &png, a.force)?;
    if a.json {
        let mut v = results::merge_json(&m, &out);
        if let Some(e) = &envelope {
            v["landing_envelope"] = envelope_json(e, &png);
        }
        println!("{v}");
    } else {
        print!("{}", results::merge_text(&m, &out, &a.dir));
        if let Some(e) = &envelope {
            print!("{}", envelope_text(e, &png));
        }
    }
    // Incomplete or duplicated batches are written but reported with a failing status.
    Ok(if complete {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

/// The landing envelope of a merged landing batch over `axes` (`X,Y`), drawn to `png`;
/// `None` for a batch that is not a swept landing batch and names no axes.
#[cfg(feature = "parquet")]
fn landing_envelope(
    m: &results::Merged,
    axes: Option<&str>,
    png: &std::path::Path,
    force: bool,
) -> anyhow::Result<Option<tagloop::sim::envelope::Envelope>> {
    use tagloop::sim::results::PARAM_PREFIX;
    let params: Vec<String> = m
        .table
        .column_names()
        .iter()
        .filter_map(|n| n.strip_prefix(PARAM_PREFIX).map(str::to_string))
        .collect();
    let (x, y) = match axes {
        Some(s) => {
            let (x, y) = s.split_once(',').ok_or_else(|| {
                anyhow::anyhow!("--envelope {s}: give two swept parameters as X,Y")
            })?;
            for p in [x, y] {
                anyhow::ensure!(
                    params.iter().any(|q| q == p),
                    "--envelope {s}: `{p}` is not a swept parameter of this batch (swept: {})",
                    params.join(", ")
                );
            }
            (x.to_string(), y.to_string())
        }
        None if m.table.column("landed").is_some() && !params.is_empty() => {
            let x = params[0].clone();
            let y = params.get(1).cloned().unwrap_or_else(|| x.clone());
            (x, y)
        }
        None => return Ok(None),
    };
    anyhow::ensure!(
        force || !png.exists(),
        "{} exists (pass --force to replace it)",
        png.display()
    );
    let e = tagloop::sim::envelope::Envelope::of(&m.table, &x, &y)
        .map_err(|why| anyhow::anyhow!("landing envelope over {x}, {y}: {why}"))?;
    // Drawn to a temporary name, then renamed: a killed merge leaves no complete-looking
    // figure.
    let tmp = tagloop::limits::temp_sibling_keeping_extension(png);
    e.draw(
        &tmp,
        &format!("{}: landing envelope", m.parts[0].1.scenario),
    )?;
    std::fs::rename(&tmp, png).with_context(|| format!("{}", png.display()))?;
    Ok(Some(e))
}

#[cfg(feature = "parquet")]
fn envelope_json(e: &tagloop::sim::envelope::Envelope, png: &std::path::Path) -> serde_json::Value {
    let edge: Vec<serde_json::Value> = e
        .edge_along_x()
        .into_iter()
        .map(|(y, edge)| {
            serde_json::json!({
                e.y_param.as_str(): y,
                "edge": edge.map(|(x, c)| serde_json::json!({
                    e.x_param.as_str(): x,
                    "cause": c.map(|c| c.name()),
                })),
            })
        })
        .collect();
    serde_json::json!({
        "png": png.display().to_string(),
        "x": e.x_param,
        "y": e.y_param,
        "cells": e.cells,
        "edge_landed_rate": tagloop::sim::envelope::EDGE_LANDED_RATE,
        "edge_along_x": edge,
    })
}

#[cfg(feature = "parquet")]
fn envelope_text(e: &tagloop::sim::envelope::Envelope, png: &std::path::Path) -> String {
    use std::fmt::Write;
    let mut s = format!(
        "  landing envelope over {} x {} ({} cells) -> {}\n",
        e.x_param,
        e.y_param,
        e.cells.len(),
        png.display()
    );
    for c in &e.cells {
        let f: Vec<String> = c
            .failures
            .iter()
            .map(|(k, n)| format!("{n} {}", k.name()))
            .collect();
        let _ = writeln!(
            s,
            "    {} {:<8} {} {:<8} runs {:>4} landed {:>6.1} % err p95 {:>6.2} cm vz p95 {:.3} m/s {}",
            e.x_param,
            c.x,
            e.y_param,
            c.y,
            c.runs,
            100.0 * c.landed_rate,
            100.0 * c.touchdown_error_p95_m,
            c.touchdown_vz_p95_mps,
            f.join(", ")
        );
    }
    for (y, edge) in e.edge_along_x() {
        let _ = match edge {
            Some((x, c)) => writeln!(
                s,
                "    edge at {} = {y}: landed < 90 % from {} = {x} ({})",
                e.y_param,
                e.x_param,
                c.map_or("no failure cause", |c| c.name())
            ),
            None => writeln!(
                s,
                "    edge at {} = {y}: none (>= 90 % everywhere)",
                e.y_param
            ),
        };
    }
    s
}

#[cfg(feature = "parquet")]
mod results {
    use tagloop::sim::batch::RunOutcome;
    pub use tagloop::sim::results::*;
    use tagloop::sim::Scenario;

    pub fn write(
        path: &std::path::Path,
        scenario: &Scenario,
        names: &[String],
        outcomes: &[RunOutcome],
        meta: PartMeta,
    ) -> anyhow::Result<()> {
        let t = Table::from_outcomes(scenario, names, outcomes);
        Ok(write_table(path, &t, &meta)?)
    }

    /// Merges `dir` into `out` (written even when runs are missing, so that what exists can
    /// be studied; the report says what is missing).
    pub fn merge(dir: &std::path::Path, out: &std::path::Path) -> anyhow::Result<Merged> {
        let m = merge_dir(dir)?;
        let first = &m.parts[0].1;
        let meta = PartMeta {
            shard_index: 0,
            shard_count: 1,
            run_start: 0,
            run_end: m.runs_total,
            ..first.clone()
        };
        write_table(out, &m.table, &meta)?;
        Ok(m)
    }

    pub fn merge_json(m: &Merged, out: &std::path::Path) -> serde_json::Value {
        serde_json::json!({
            "out": out.display().to_string(),
            "scenario": m.parts[0].1.scenario,
            "config_hash": m.parts[0].1.config_hash,
            "parts": m.parts.len(),
            "runs_total": m.runs_total,
            "runs": m.table.rows(),
            "missing": m.missing,
            "duplicates": m.duplicates,
            "missing_shards": m.missing_shards,
            "summary": summarize(&m.table),
            "nees": nees_stats(&m.table),
        })
    }

    pub fn merge_text(m: &Merged, out: &std::path::Path, dir: &std::path::Path) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let p0 = &m.parts[0].1;
        let _ = writeln!(
            s,
            "{}: {} parts of {} ({} runs of {}; config {}, tagloop {} {})",
            dir.display(),
            m.parts.len(),
            p0.shard_count,
            m.table.rows(),
            m.runs_total,
            p0.config_hash,
            p0.version,
            p0.git_rev
        );
        let list = |v: &[u64]| {
            let shown: Vec<String> = v.iter().take(20).map(u64::to_string).collect();
            let more = if v.len() > 20 {
                format!(" ... ({} in all)", v.len())
            } else {
                String::new()
            };
            format!("{}{more}", shown.join(", "))
        };
        if !m.missing.is_empty() {
            let _ = writeln!(s, "  MISSING runs: {}", list(&m.missing));
            let shards: Vec<String> = m.missing_shards.iter().map(|i| i.to_string()).collect();
            if !shards.is_empty() {
                let _ = writeln!(
                    s,
                    "  missing shards (of {}): {}",
                    p0.shard_count,
                    shards.join(", ")
                );
            }
        }
        if !m.duplicates.is_empty() {
            let _ = writeln!(s, "  DUPLICATE runs: {}", list(&m.duplicates));
        }
        let _ = writeln!(
            s,
            "  {:<24} {:>11} {:>11} {:>11} {:>11} {:>6}",
            "metric", "mean", "p50", "p95", "max", "n"
        );
        for (k, st) in summarize(&m.table) {
            let _ = writeln!(
                s,
                "  {k:<24} {:>11.5} {:>11.5} {:>11.5} {:>11.5} {:>6}",
                st.mean, st.p50, st.p95, st.max, st.n
            );
        }
        if let Some(n) = nees_stats(&m.table) {
            let _ = writeln!(
                s,
                "  NEES ({} states, per-run time mean): mean {:.2} ({:.2} x dof), p50 {:.2}, p95 {:.2}, max {:.2}; {} of {} runs above 2 x dof",
                n.dof, n.mean, n.mean_over_dof, n.p50, n.p95, n.max, n.runs_above_2x_dof, n.runs
            );
        }
        let _ = writeln!(s, "  wrote {}", out.display());
        s
    }
}
