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
