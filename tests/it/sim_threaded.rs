//! `sim --threaded`: the closed loop through the detect, estimate and control threads.
//! Lockstep reproduces the inline run bit for bit; a stage's sim-time cost delays exactly
//! what it should; the measured mode reports the latency of the frames that closed the loop.
//!
//! Short apriltag runs (1.5 s, 45 rendered frames each) keep the file to a few seconds.

use tagloop::sim::threaded::{self, StageExec, StageJob, Timing};
use tagloop::sim::{Models, Scenario, Sim, SimOptions, SimResult};

fn circle(duration_s: f64) -> Scenario {
    let mut s = Scenario::resolve("circle").expect("embedded scenario");
    s.duration_s = duration_s;
    s.settle_s = 0.5;
    s
}

fn inline(s: &Scenario) -> SimResult {
    let models = Models::for_scenario(s).expect("models");
    Sim::new(s.clone(), models, SimOptions::default())
        .and_then(Sim::run)
        .expect("inline run")
}

/// `Debug` prints every float in its shortest round-trip form, so equal strings are equal
/// bits (NaN included, which `PartialEq` would call unequal).
fn same_bits(a: &SimResult, b: &SimResult) -> bool {
    format!("{:?}", a.log) == format!("{:?}", b.log)
}

#[test]
fn lockstep_threads_reproduce_the_inline_run_bit_for_bit() {
    let s = circle(1.5);
    let reference = inline(&s);
    let models = Models::for_scenario(&s).expect("models");
    let (res, report) =
        threaded::run(s, models, SimOptions::default(), Timing::Lockstep).expect("threaded run");
    assert!(
        same_bits(&reference, &res),
        "lockstep log differs from the inline log"
    );
    assert_eq!(res.metrics.detections, reference.metrics.detections);
    // The frames did go through the threads: every detected frame but those still in
    // flight at the end (30 ms latency) closed the loop.
    let detected = reference.metrics.detections as usize;
    assert!(
        report.frames_closed + 2 >= detected && report.frames_closed <= detected,
        "{} frames closed of {detected} detected",
        report.frames_closed
    );
}

/// Inline timing except a fixed detector cost per frame (charged on its first detector
/// call; a full-frame fallback after an ROI miss starts when that one is done).
struct SlowDetector {
    detect_s: f64,
    last_capture_s: Option<f64>,
}

impl StageExec for SlowDetector {
    fn run(&mut self, what: StageJob, ready_s: f64, job: &mut (dyn FnMut() + Send)) -> f64 {
        job();
        match what {
            StageJob::Detect { capture_s } if self.last_capture_s != Some(capture_s) => {
                self.last_capture_s = Some(capture_s);
                ready_s + self.detect_s
            }
            _ => ready_s,
        }
    }
}

#[test]
fn detection_time_delays_the_fusion_like_sensor_latency() {
    // 40 ms of detector time on top of 30 ms sensor latency is, for the loop, a 70 ms
    // capture-to-delivery latency: same fusion steps, same log.
    let s = circle(1.5);
    let models = Models::for_scenario(&s).expect("models");
    let slow = Sim::new(s.clone(), models, SimOptions::default())
        .expect("sim")
        .with_stage_exec(Box::new(SlowDetector {
            detect_s: 0.040,
            last_capture_s: None,
        }))
        .run()
        .expect("run");
    let mut later = s.clone();
    later.camera.latency_s += 0.040;
    let reference = inline(&later);
    assert!(
        same_bits(&reference, &slow),
        "a 40 ms detector is not a 40 ms longer sensor latency"
    );
    assert!(!same_bits(&inline(&s), &slow), "the delay changed nothing");
}

#[test]
fn measured_run_reports_the_latency_of_the_frames_that_closed_the_loop() {
    let s = circle(1.5);
    let models = Models::for_scenario(&s).expect("models");
    let (res, r) =
        threaded::run(s.clone(), models, SimOptions::default(), Timing::Measured).expect("run");
    // Of 45 frames: the first full-frame searches can take longer than a frame period on a
    // loaded machine (later frames then wait for the detect thread), and the last ones are
    // still in flight at the end; most close the loop all the same.
    assert!(
        r.frames_closed >= 15 && r.frames_closed as u64 <= res.metrics.detections,
        "{} frames closed the loop of {} detected",
        r.frames_closed,
        res.metrics.detections
    );
    let l = r.latency_us;
    // A detector call on a 640x480 frame takes well over 10 us and (on any machine this
    // suite runs on) well under a second; the percentiles are ordered.
    assert!(l.p50 > 10.0 && l.max < 1e6, "{l:?}");
    assert!(l.min <= l.p50 && l.p50 <= l.p99 && l.p99 <= l.max, "{l:?}");
    assert!(r.detect_us.p50 > 0.0 && r.fuse_us.p50 > 0.0 && r.control_us.p50 > 0.0);
    // Capture to command: at least the sensor latency plus the processing.
    assert!(
        r.capture_to_command_ms.min >= s.camera.latency_s * 1e3 + l.min * 1e-3 - 1e-6,
        "{:?}",
        r.capture_to_command_ms
    );
}

fn tagloop_json(args: &[&str]) -> serde_json::Value {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tagloop"))
        .args(args)
        .output()
        .expect("run tagloop");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "tagloop {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.lines().last().expect("a JSON line")).expect("JSON")
}

fn out_dir(name: &str) -> String {
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("sim_threaded")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    d.display().to_string()
}

/// `sim --threaded --runs N` goes through the same aggregation as `sim --runs N`: in lockstep
/// every run is the inline run, so the per-run metrics agree with the parallel batch's, and
/// each run carries its own latency report.
#[test]
fn threaded_runs_aggregate_like_the_inline_batch() {
    let common = [
        "sim",
        "--scenario",
        "circle",
        "--duration",
        "1.0",
        "--runs",
        "2",
    ];
    let inline_dir = out_dir("runs-inline");
    let mut a: Vec<&str> = common.to_vec();
    a.extend(["--no-video", "--json", "--out", &inline_dir]);
    let inline = tagloop_json(&a);
    let threaded_dir = out_dir("runs-threaded");
    let mut b: Vec<&str> = common.to_vec();
    b.extend([
        "--threaded",
        "--lockstep",
        "--no-video",
        "--json",
        "--out",
        &threaded_dir,
    ]);
    let threaded = tagloop_json(&b);
    let runs = |v: &serde_json::Value| v["runs"].as_array().expect("runs").clone();
    assert_eq!(runs(&threaded).len(), 2);
    for (i, (x, y)) in runs(&inline).iter().zip(runs(&threaded).iter()).enumerate() {
        for key in [
            "tracking_rms_m",
            "est_pos_rms_m",
            "nees_mean",
            "detection_rate",
        ] {
            assert_eq!(x[key], y[key], "run {i}: {key}");
        }
    }
    let reports = threaded["threaded"].as_array().expect("threaded reports");
    assert_eq!(reports.len(), 2);
    for r in reports {
        assert!(r["frames_closed"].as_u64().unwrap() > 0, "{r}");
        assert!(r["latency_us"]["p50"].as_f64().unwrap() > 0.0, "{r}");
    }
    assert!(inline.get("threaded").is_none());
}

/// `sim --threaded --mcap` records the threaded run with the single-threaded run's observer.
#[cfg(feature = "mcap")]
#[test]
fn threaded_run_writes_the_mcap() {
    let dir = out_dir("mcap");
    std::fs::create_dir_all(&dir).unwrap();
    let file = format!("{dir}/run.mcap");
    let out = format!("{dir}/out");
    let v = tagloop_json(&[
        "sim",
        "--scenario",
        "circle",
        "--duration",
        "1.0",
        "--threaded",
        "--no-video",
        "--json",
        "--out",
        &out,
        "--mcap",
        &file,
    ]);
    assert_eq!(v["mcap"].as_str(), Some(file.as_str()), "{v}");
    assert!(v["mcap_frames"].as_u64().unwrap() > 0, "{v}");
    assert!(v["latency_us"]["p50"].as_f64().unwrap() > 0.0, "{v}");
    assert!(std::fs::metadata(&file).unwrap().len() > 0);
}
