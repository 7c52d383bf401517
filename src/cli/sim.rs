//! `tagloop sim`: the closed-loop vision simulation.

use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use tagloop::sim::{self, batch, metrics, output, Scenario, SimOptions};

mod latency_sweep;

#[derive(Args, Debug)]
pub struct SimArgs {
    #[command(flatten)]
    pub scenario: super::ScenarioArgs,
    /// Disable the section 7.6 feedforward (controller and estimator).
    #[arg(long)]
    pub no_feedforward: bool,
    /// Monte Carlo: run N seeds (seed, seed+1, ...) in parallel.
    #[arg(long, default_value_t = 1)]
    pub runs: usize,
    /// Output directory (default out/<scenario>, overwritten on each run). A given directory
    /// must be new or empty unless --force.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Do not write the camera GIF.
    #[arg(long)]
    pub no_video: bool,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
    /// Write into a non-empty --out directory and over an existing --mcap file.
    #[arg(long)]
    pub force: bool,
    #[command(flatten)]
    pub mcap: super::mcap::McapArgs,
    #[command(flatten)]
    pub mcap_frames: super::mcap::McapFramesArgs,
    /// Fuse camera frames at their arrival time instead of their capture time (turns the
    /// EKF's delayed-measurement fusion off; scenario `camera.delayed_fusion = false`).
    #[arg(long)]
    pub no_delayed_fusion: bool,
    /// Latency budget: added detector-to-controller latencies in ms (e.g.
    /// 0,10,20,50,100,150,200), each run over --sweep-runs seeds with and without delayed
    /// fusion; prints a table (one JSON object per latency and fusion with --json) and
    /// writes latency_budget.png and latency_sweep.csv into --out.
    #[arg(long, value_name = "MS,MS,...")]
    pub latency_sweep: Option<String>,
    /// Seeds (seed, seed+1, ...) per latency and fusion mode of --latency-sweep.
    #[arg(long, default_value_t = 4, requires = "latency_sweep")]
    pub sweep_runs: usize,
    /// Close the loop through the detect, estimate and control threads: each stage's
    /// measured wall-clock time becomes sim time before its result (and the command) moves
    /// on; --json adds `latency_us` of the frames that closed the loop.
    #[arg(long)]
    pub threaded: bool,
    /// With --threaded: the stages take zero sim time (the single-threaded run, bit for bit).
    #[arg(long, requires = "threaded")]
    pub lockstep: bool,
}

fn scenario_from(a: &SimArgs) -> anyhow::Result<Scenario> {
    let mut s = a.scenario.resolve(&["apriltag", "opencv", "truth"])?;
    if a.no_feedforward {
        s.control.feedforward = false;
    }
    if a.no_delayed_fusion {
        s.camera.delayed_fusion = false;
    }
    Ok(s)
}

pub fn run(mut a: SimArgs) -> anyhow::Result<ExitCode> {
    a.mcap.force = a.force;
    let scenario = scenario_from(&a)?;
    let frames = a.mcap_frames.resolve(a.mcap.mcap.is_some(), "--mcap")?;
    let runs =
        tagloop::limits::count_in_range("--runs", a.runs as u64, 1, tagloop::limits::MAX_RUNS)?;
    anyhow::ensure!(
        scenario.seed.checked_add(runs - 1).is_some(),
        "--seed {} with --runs {runs}: the seeds seed..seed+{} overflow a 64-bit integer; \
         use a seed of at most {}",
        scenario.seed,
        runs - 1,
        u64::MAX - (runs - 1)
    );
    let out_dir = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&scenario.name));
    // The default directory is the tool's own and is reused; a given one is the user's.
    // Claimed for the whole run: a second run on the same directory at once is refused.
    let _claim = tagloop::limits::claim_output_dir(&out_dir, a.force || a.out.is_none(), "--out")?;
    if let Some(list) = &a.latency_sweep {
        return latency_sweep::run(&a, list, &scenario, &out_dir);
    }
    let interrupt = super::Interrupt::install()?;

    let timing = a.threaded.then_some(if a.lockstep {
        sim::threaded::Timing::Lockstep
    } else {
        sim::threaded::Timing::Measured
    });
    if a.runs > 1 {
        anyhow::ensure!(
            a.mcap.mcap.is_none(),
            "--mcap writes one run: not with --runs"
        );
        // Seeds seed, seed+1, ... (`tagloop mc` hashes them instead, for sharding).
        let models = sim::Models::for_scenario(&scenario)?;
        let specs = (0..a.runs as u64)
            .map(|i| {
                let mut s = scenario.clone();
                s.seed = scenario.seed + i;
                batch::RunSpec {
                    index: i,
                    scenario: s,
                    models: models.clone(),
                    values: Vec::new(),
                }
            })
            .collect();
        let bar = super::mc::batch_bar(a.runs as u64);
        let tick = || {
            if let Some(b) = &bar {
                b.inc(1);
            }
        };
        // --threaded: one run at a time, so that no run's measured stage times carry another's
        // load.
        let mut threaded = Vec::new();
        let tables = tagloop::detect::apriltag::FamilyTables::new();
        let outcomes = match timing {
            None => batch::run_batch_until(specs, &tick, &interrupt.stop)?,
            Some(t) => batch::run_batch_serial(specs, &tick, &mut |s, m| {
                let options = SimOptions {
                    stop: interrupt.stop.clone(),
                    detector_tables: tables.clone(),
                    ..SimOptions::default()
                };
                let (res, report) = sim::threaded::run(s, m, options, t)?;
                threaded.push(report);
                Ok(res)
            })?,
        };
        if interrupt.is_set() {
            return Ok(interrupt.exit(&format!(
                "{} of {} runs had finished; nothing written to {}",
                outcomes.len(),
                a.runs,
                out_dir.display()
            )));
        }
        let times: Vec<f64> = outcomes
            .first()
            .map(|o| o.settled_nees.iter().map(|p| p.0).collect())
            .unwrap_or_default();
        let (runs, nees): (Vec<metrics::Metrics>, Vec<Vec<f64>>) = outcomes
            .into_iter()
            .map(|o| (o.metrics, o.settled_nees.into_iter().map(|p| p.1).collect()))
            .unzip();
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        let (mean, p95) = metrics::summarize(&runs);
        // Monte Carlo consistency: the run-averaged NEES at every step against the N-run
        // chi-square bounds.
        let dof = runs.first().map_or(0, |m| m.state_dim);
        let mc = metrics::nees_over_runs(&nees, dof);
        let avg = tagloop::estimate::consistency::average_over_runs(&nees);
        if let Some(c) = &mc {
            let pts: Vec<(f64, f64)> = times.iter().copied().zip(avg.iter().copied()).collect();
            output::write_consistency_plot(
                &out_dir.join("nees_mc.png"),
                &format!(
                    "{}: NEES averaged over {} runs ({dof} states)",
                    scenario.name,
                    runs.len()
                ),
                &pts,
                c.bounds,
                &[],
            )?;
        }
        let mut w = csv::Writer::from_path(out_dir.join("runs.csv"))?;
        for (i, m) in runs.iter().enumerate() {
            let row = metrics::flat_row(m);
            if i == 0 {
                w.write_record(row.iter().map(|(k, _)| k))?;
            }
            w.write_record(row.iter().map(|(_, v)| v))?;
        }
        w.flush()?;
        let landing = landing_envelope(&scenario, &runs, &out_dir)?;
        if a.json {
            let mut v = serde_json::json!({"runs": runs, "mean": mean, "p95": p95, "consistency": mc.map(|c| serde_json::json!({
                "nees_mean": c.mean, "nees_bounds": c.bounds, "nees_fraction_inside": c.fraction_inside,
                "nees_mean_inside": c.mean_inside, "dof": c.dof, "runs": c.runs,
                "nis_camera_mean": mean.get("nis_camera_mean"), "nis_altimeter_mean": mean.get("nis_altimeter_mean"),
            }))});
            if timing.is_some() {
                // Per run, in seed order (`latency_us` as a single `--threaded` run has it).
                v["threaded"] = serde_json::to_value(&threaded)?;
            }
            if let Some(l) = &landing {
                // The envelope's keys at the top level (landed_rate, touchdown_error_p95_m...).
                if let (Some(obj), serde_json::Value::Object(l)) =
                    (v.as_object_mut(), serde_json::to_value(l)?)
                {
                    obj.extend(l.into_iter().filter(|(k, _)| k != "runs"));
                }
            }
            println!("{v}");
        } else {
            println!(
                "{} runs of {} (seeds {}..{}):",
                runs.len(),
                scenario.name,
                scenario.seed,
                scenario.seed + a.runs as u64 - 1
            );
            for key in [
                "tracking_rms_m",
                "altitude_rms_m",
                "est_pos_rms_m",
                "est_att_rms_rad",
                "nees_mean",
                "detection_rate",
                "saturation_fraction",
                "real_time_factor",
            ] {
                println!(
                    "  {key:<22} mean {:>10.4}   p95 {:>10.4}",
                    mean[key].as_f64().unwrap_or(f64::NAN),
                    p95[key].as_f64().unwrap_or(f64::NAN)
                );
            }
            if let Some(l) = &landing {
                print!("{}", l.text());
            }
            if let Some(c) = &mc {
                println!(
                    "  NEES ({} states) averaged over {} runs: time mean {:.2}, 95 % bounds [{:.2}, {:.2}] ({}), {:.0} % of steps inside",
                    c.dof,
                    c.runs,
                    c.mean,
                    c.bounds[0],
                    c.bounds[1],
                    if c.mean_inside { "inside" } else { "OUTSIDE" },
                    100.0 * c.fraction_inside
                );
            }
            for (i, t) in threaded.iter().enumerate() {
                println!("  run {i}: {}", threaded_line(t));
            }
            println!("per-run metrics: {}", out_dir.join("runs.csv").display());
        }
        return Ok(ExitCode::SUCCESS);
    }

    let video = !a.no_video && scenario.detector.name != tagloop::detect::DetectorKind::Truth;
    let gif_every = (scenario.camera.rate_hz / 10.0).round().max(1.0) as usize;
    let options = SimOptions {
        gif_every: video.then_some(gif_every),
        gif_max_frames: 200,
        progress: !a.json,
        stop: interrupt.stop.clone(),
        ..SimOptions::default()
    };
    let mut threaded = None;
    let (res, mcap) = super::mcap::run_sim(
        scenario,
        options,
        &a.mcap,
        frames,
        "sim",
        &mut |s, m, o, obs| {
            let Some(t) = timing else {
                return super::mcap::inline_sim(s, m, o, obs);
            };
            let (res, report) = sim::threaded::run_observed(s, m, o, t, obs)?;
            threaded = Some(report);
            Ok(res)
        },
    )?;
    if interrupt.is_set() {
        let mut what = format!(
            "stopped at t = {:.3} s of {} s; nothing written to {}",
            res.log.last().map_or(0.0, |r| r.t_s),
            res.scenario.duration_s,
            out_dir.display()
        );
        if let Some(w) = &mcap {
            what.push_str(&format!(
                "; finalised up to that time (complete, with its index): {}",
                super::mcap::describe(w)
            ));
        }
        return Ok(interrupt.exit(&what));
    }
    if !a.json {
        eprintln!(
            "gains (successive loop closure, section 7.2):\n{}",
            res.gains.table()
        );
    }
    output::write_csv(&out_dir.join("log.csv"), &res.log)?;
    let plots = output::write_plots(&out_dir, &res)?;
    let gif_path = out_dir.join("camera.gif");
    if video && !res.gif.is_empty() {
        let delay = (1000.0 / (res.scenario.camera.rate_hz / gif_every as f64)).round() as u32;
        tagloop::plot::write_gif(&gif_path, &res.gif, delay)?;
    }
    if a.json {
        let mut v = serde_json::to_value(&res.metrics)?;
        v["out"] = serde_json::json!(out_dir.display().to_string());
        super::mcap::add_json(&mut v, mcap.as_ref());
        v["rejections"] = serde_json::json!(res
            .rejections
            .iter()
            .map(|(s, r, n)| serde_json::json!({"source": s, "reason": r, "count": n}))
            .collect::<Vec<_>>());
        if let Some(t) = &threaded {
            v["latency_us"] = serde_json::to_value(t.latency_us)?;
            v["threaded"] = serde_json::to_value(t)?;
        }
        println!("{v}");
    } else {
        print!("{}", output::summary(&res));
        if let Some(t) = &threaded {
            println!("  {}", threaded_line(t));
        }
        println!(
            "  wrote {} (log.csv, {} plots{})",
            out_dir.display(),
            plots.len(),
            if video { ", camera.gif" } else { "" }
        );
        if let Some(w) = &mcap {
            println!(
                "  wrote {} (open it in Foxglove, or `rerun` it)",
                super::mcap::describe(w)
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// One line of a threaded run's measured latency, for the summary.
fn threaded_line(t: &sim::threaded::ThreadedReport) -> String {
    format!(
        "threaded ({:?}): {} frames closed the loop; detect -> estimate -> control p50 {:.0} us, \
         p99 {:.0} us, max {:.0} us; capture to command p50 {:.1} ms (sensor latency {:.0} ms)",
        t.timing,
        t.frames_closed,
        t.latency_us.p50,
        t.latency_us.p99,
        t.latency_us.max,
        t.capture_to_command_ms.p50,
        t.sensor_latency_ms
    )
}

/// The landing envelope of a landing scenario's runs, and `touchdown.png` of every run's
/// touchdown point on the plate.
fn landing_envelope(
    scenario: &Scenario,
    runs: &[metrics::Metrics],
    out_dir: &std::path::Path,
) -> anyhow::Result<Option<sim::landing::LandingSummary>> {
    let (Some(setup), Some(summary)) = (
        scenario.landing,
        sim::landing::LandingSummary::of(runs.iter().filter_map(|m| m.landing.as_ref())),
    ) else {
        return Ok(None);
    };
    let models = sim::Models::for_scenario(scenario)?;
    let points: Vec<_> = runs.iter().filter_map(|m| m.landing.as_ref()).collect();
    sim::landing::write_touchdown_plot(
        &out_dir.join("touchdown.png"),
        &format!(
            "{}: {} touchdowns, {:.0} % landed (robot frame)",
            scenario.name,
            summary.touchdowns,
            100.0 * summary.landed_rate
        ),
        &tagloop::dynamics::contact::Plate {
            height_m: models.target.plate_height_m,
            size_m: models.target.plate_size_m,
        },
        setup.gear.feet_half_span_m,
        &points,
    )?;
    Ok(Some(summary))
}
