//! Pure pipeline overhead with trivial stages.
//!
//! `cargo bench --no-default-features --bench pipeline` first prints an overhead report
//! (e2e p50 minus the sum of the stages' p50 processing times, paced at 30 Hz and flat-out,
//! several runs each; JSON, CSV and PNG go to `$CARGO_TARGET_DIR/pipeline-overhead/`), then
//! runs the criterion benchmarks (cost per frame through the threaded pipeline).
//! `PIPELINE_WAKE_US` overrides the paced case's wake-ahead; `PIPELINE_OVERHEAD_RUNS` (default 3) and `PIPELINE_PACED_FRAMES` (default 150) size the
//! report; `PIPELINE_SKIP_OVERHEAD=1` skips it.

use criterion::{black_box, Criterion};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tagloop::pipeline::{
    plot_latency_histograms, source_fn, stage_fn, write_frames_csv, FnSource, FnStage,
    FrameRequest, LatencyReport, Mode, NullSink, Overflow, Pipeline, PipelineConfig, RunSummary,
    StageError, Stamped,
};

type Trivial = FnStage<u64, u64, fn(Stamped<u64>) -> Result<Option<u64>, StageError>>;
type Counter = FnSource<u64, u64, fn(FrameRequest) -> Result<Option<u64>, StageError>>;

fn trivial_fn(f: Stamped<u64>) -> Result<Option<u64>, StageError> {
    Ok(Some(black_box(f.payload).wrapping_mul(31).wrapping_add(7)))
}

fn trivial(name: &'static str) -> Trivial {
    stage_fn(name, trivial_fn as fn(_) -> _)
}

fn counter() -> Counter {
    fn next(r: FrameRequest) -> Result<Option<u64>, StageError> {
        Ok(Some(r.seq))
    }
    source_fn("counter", next as fn(_) -> _)
}

fn busy_2ms_fn(f: Stamped<u64>) -> Result<Option<u64>, StageError> {
    // Stands in for a detector: 2 ms of CPU work (spinning, not sleeping).
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(2) {
        std::hint::spin_loop();
    }
    trivial_fn(f)
}

fn run(config: PipelineConfig, busy_detect: bool) -> RunSummary {
    let detect = if busy_detect {
        stage_fn("busy-2ms", busy_2ms_fn as fn(_) -> _)
    } else {
        trivial("detect")
    };
    let p = Pipeline::new(
        counter(),
        detect,
        trivial("estimate"),
        trivial("control"),
        NullSink::default(),
        config,
    );
    match p.run() {
        Ok(o) => o.summary,
        Err(e) => panic!("pipeline run failed: {e}"),
    }
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn median(v: Vec<f64>) -> f64 {
    tagloop::stats::Sorted::finite(v)
        .median()
        .unwrap_or(f64::NAN)
}

fn overhead_report() {
    let runs = env_u64("PIPELINE_OVERHEAD_RUNS", 3).max(1);
    let paced_frames = env_u64("PIPELINE_PACED_FRAMES", 150);
    let out_dir = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("target"))
        .join("pipeline-overhead");
    let _ = std::fs::create_dir_all(&out_dir);

    let mut paced =
        PipelineConfig::new(Mode::Paced { rate_hz: 30.0 }).with_max_frames(paced_frames);
    if let Some(us) = std::env::var("PIPELINE_WAKE_US")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        paced.wake_ahead = Some(Duration::from_micros(us));
    }
    let mut paced_block = paced;
    paced_block.wake_ahead = None;
    // Flat-out uses blocking queues: with latest-wins, a trivial source floods the detector
    // queue and nearly every frame is evicted (that case measures eviction, not overhead).
    let mut flat_block = PipelineConfig::new(Mode::FlatOut).with_max_frames(20_000);
    flat_block.overflow = Overflow::Block;
    let cases: [(&str, PipelineConfig, bool); 5] = [
        ("paced_30hz", paced, false),
        ("paced_30hz_no_wake", paced_block, false),
        ("paced_30hz_det2ms", paced, true),
        ("paced_30hz_det2ms_no_wake", paced_block, true),
        ("flat_out_block", flat_block, false),
    ];
    println!(
        "pipeline overhead, trivial stages (det2ms: a 2 ms busy detector), {runs} runs per \
         case (medians across runs)"
    );
    println!(
        "{:<26} {:>7} {:>7} {:>10} {:>10} {:>10} {:>10} {:>8} {:>9}",
        "case",
        "frames",
        "dropped",
        "e2e_p50us",
        "stg_p50us",
        "ovh_p50us",
        "e2e_p99us",
        "p99/p50",
        "fps"
    );
    for (name, config, busy_detect) in cases {
        let mut reports: Vec<LatencyReport> = Vec::new();
        let mut last = None;
        for _ in 0..runs {
            let s = run(config, busy_detect);
            reports.push(s.report);
            last = Some(s);
        }
        let m = |f: &dyn Fn(&LatencyReport) -> f64| median(reports.iter().map(f).collect());
        let stage_sum = |r: &LatencyReport| {
            r.stages.detect_us.p50 + r.stages.estimate_us.p50 + r.stages.control_us.p50
        };
        println!(
            "{:<26} {:>7.0} {:>7.0} {:>10.2} {:>10.2} {:>10.2} {:>10.2} {:>8.2} {:>9.0}",
            name,
            m(&|r| r.frames as f64),
            m(&|r| r.dropped as f64),
            m(&|r| r.e2e_us.p50),
            m(&stage_sum),
            m(&|r| r.overhead_p50_us()),
            m(&|r| r.e2e_us.p99),
            m(&|r| r.e2e_us.p99 / r.e2e_us.p50.max(1e-9)),
            m(&|r| r.throughput_fps),
        );
        if let Some(s) = last {
            let json = serde_json::to_string_pretty(&s.report).unwrap_or_default();
            let _ = std::fs::write(out_dir.join(format!("{name}.json")), json);
            let _ = write_frames_csv(&out_dir.join(format!("{name}.csv")), &s.records);
            if let Err(e) = plot_latency_histograms(
                &out_dir.join(format!("{name}.png")),
                &s.histograms,
                (900, 1000),
            ) {
                eprintln!("plot failed: {e}");
            }
        }
    }
    println!("(files in {})", out_dir.display());
}

/// Time `iters` frames through a fresh pipeline (thread start-up amortised over the frames).
fn time_frames(config: PipelineConfig, iters: u64, inline: bool) -> Duration {
    let config = config.with_max_frames(iters);
    let p = Pipeline::new(
        counter(),
        trivial("detect"),
        trivial("estimate"),
        trivial("control"),
        NullSink::default(),
        config,
    );
    let t0 = Instant::now();
    let r = if inline { p.run_inline() } else { p.run() };
    let dt = t0.elapsed();
    if let Err(e) = r {
        panic!("pipeline run failed: {e}");
    }
    dt
}

fn benches(c: &mut Criterion) {
    let mut g = c.benchmark_group("pipeline_per_frame");
    let lockstep = PipelineConfig::new(Mode::Lockstep {
        period_ns: 1_000_000,
    });
    let mut block = PipelineConfig::new(Mode::FlatOut);
    block.overflow = Overflow::Block;
    g.bench_function("lockstep_threaded", |b| {
        b.iter_custom(|iters| time_frames(lockstep, iters, false))
    });
    g.bench_function("lockstep_inline", |b| {
        b.iter_custom(|iters| time_frames(lockstep, iters, true))
    });
    g.bench_function("flat_out_block", |b| {
        b.iter_custom(|iters| time_frames(block, iters, false))
    });
    g.finish();
}

fn main() {
    let bench_mode = std::env::args().any(|a| a == "--bench");
    if bench_mode && std::env::var_os("PIPELINE_SKIP_OVERHEAD").is_none() {
        overhead_report();
    }
    let mut c = Criterion::default().configure_from_args();
    benches(&mut c);
    c.final_summary();
}
