//! `tagloop sim --latency-sweep 0,10,20,...`: the latency budget table, JSON lines and plot.

use super::SimArgs;
use std::path::Path;
use std::process::ExitCode;
use tagloop::sim::latency_sweep::{self, Fusion, LatencySweep};
use tagloop::sim::{Models, Scenario};

pub fn run(
    a: &SimArgs,
    list: &str,
    scenario: &Scenario,
    out_dir: &Path,
) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        a.runs == 1,
        "--latency-sweep runs --sweep-runs seeds per point: not with --runs"
    );
    anyhow::ensure!(
        a.mcap.mcap.is_none(),
        "--mcap writes one run: not with --latency-sweep"
    );
    let runs = tagloop::limits::count_in_range(
        "--sweep-runs",
        a.sweep_runs as u64,
        1,
        tagloop::limits::MAX_RUNS,
    )? as usize;
    let latencies_ms =
        latency_sweep::parse_latencies_ms(list, scenario.camera.latency_s, "--latency-sweep")
            .map_err(anyhow::Error::msg)?;
    // --no-delayed-fusion keeps only the "without" curve.
    let fusion = if a.no_delayed_fusion {
        vec![Fusion::AtArrival]
    } else {
        Fusion::BOTH.to_vec()
    };
    let sweep = LatencySweep {
        latencies_ms,
        runs,
        fusion,
    };
    let models = Models::for_scenario(scenario)?;
    let total = (sweep.latencies_ms.len() * sweep.fusion.len() * runs) as u64;
    let bar = crate::cli::mc::batch_bar(total);
    let wall = std::time::Instant::now();
    let points = latency_sweep::run(scenario, &models, &sweep, &|| {
        if let Some(b) = &bar {
            b.inc(1);
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let png = out_dir.join("latency_budget.png");
    latency_sweep::write_plot(&png, &scenario.name, &points)?;
    let csv_path = out_dir.join("latency_sweep.csv");
    let mut w = csv::Writer::from_path(&csv_path)?;
    for p in &points {
        w.serialize(p)?;
    }
    w.flush()?;
    if a.json {
        for p in &points {
            let mut v = serde_json::to_value(p)?;
            v["scenario"] = serde_json::json!(scenario.name);
            v["seeds"] = serde_json::json!([scenario.seed, scenario.seed + runs as u64 - 1]);
            v["plot"] = serde_json::json!(png.display().to_string());
            println!("{v}");
        }
    } else {
        println!(
            "latency budget of {} ({} s, seeds {}..{}, scenario latency {:.0} ms; {:.0} s wall):",
            scenario.name,
            scenario.duration_s,
            scenario.seed,
            scenario.seed + runs as u64 - 1,
            scenario.camera.latency_s * 1e3,
            wall.elapsed().as_secs_f64()
        );
        print!("{}", latency_sweep::table(&points));
        println!(
            "  x_baseline: tracking RMS over the delayed-fusion RMS at the smallest latency; \
             diverged: runs that failed or lost the tag; stale: frames the EKF refused as too old"
        );
        println!("  wrote {} and {}", png.display(), csv_path.display());
    }
    Ok(ExitCode::SUCCESS)
}
