//! Paced-mode scheduling: stages are warmed when woken ahead (and never otherwise), warming
//! does not change what the real stages compute, and the source makes the next frame only
//! once the previous one is through.

use crate::support::pipeline::pass;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tagloop::pipeline::stages::{build_render_stages, DetectedFrame, StagesConfig};
use tagloop::pipeline::{
    sink_fn, source_fn, stage_fn, FrameRequest, Mode, NullSink, Pipeline, PipelineConfig, Stage,
    StageError, Stamped,
};

/// A pass-through stage that counts its `warm` calls; with `hold`, it holds each frame until
/// that counter (the next stage's warm-ups) has moved, or [`HINT_WAIT`] has passed.
struct Counting {
    name: &'static str,
    warms: Arc<AtomicU64>,
    hold: Option<Hold>,
}

/// A counter to wait on, and its value when the last frame was let through.
struct Hold {
    warms: Arc<AtomicU64>,
    last: u64,
}

impl Hold {
    fn new(warms: &Arc<AtomicU64>) -> Self {
        Self {
            warms: warms.clone(),
            last: 0,
        }
    }

    /// Waits until the counter moves (or [`HINT_WAIT`] passes for a frame without a hint).
    fn wait(&mut self) {
        let t0 = std::time::Instant::now();
        while self.warms.load(Ordering::SeqCst) == self.last && t0.elapsed() < HINT_WAIT {
            std::thread::sleep(Duration::from_micros(50));
        }
        self.last = self.warms.load(Ordering::SeqCst);
    }
}

/// How long a held frame waits for a hint that may not come: far longer than a hint takes to
/// be read, short enough that 40 frames without hints finish in seconds.
const HINT_WAIT: Duration = Duration::from_millis(200);

impl Stage for Counting {
    type In = u64;
    type Out = u64;
    fn name(&self) -> &'static str {
        self.name
    }
    fn process(&mut self, f: Stamped<u64>) -> Result<Option<u64>, StageError> {
        if let Some(h) = &mut self.hold {
            h.wait();
        }
        Ok(Some(f.payload))
    }
    fn warm(&mut self) {
        self.warms.fetch_add(1, Ordering::SeqCst);
    }
}

/// Runs 40 frames at 200 Hz (or as `mode` says) with counting estimate and control stages;
/// returns their warm counts.
fn warm_counts(mode: Mode, wake_ahead: bool) -> (u64, u64) {
    let (we, wc) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
    let mut config = PipelineConfig::new(mode).with_max_frames(40);
    if !wake_ahead {
        config.wake_ahead = None;
    }
    // Where hints are expected, each stage holds its frame until the next stage has read its
    // hint and warmed (or `HINT_WAIT` has passed, for a frame without a hint), so a stage
    // never finds its frame already queued because it was descheduled between hint and
    // frame: the counts depend on what the scheduler decides, not on how fast it is.
    let hints_expected = wake_ahead && matches!(mode, Mode::Paced { .. });
    let mut hold_detect = hints_expected.then(|| Hold::new(&we));
    let out = Pipeline::new(
        source_fn::<u64, u64, _>("counter", |r: FrameRequest| Ok(Some(r.seq))),
        stage_fn("detect", move |f: Stamped<u64>| {
            match &mut hold_detect {
                Some(h) => h.wait(),
                None => std::thread::sleep(Duration::from_micros(300)),
            }
            Ok(Some(f.payload))
        }),
        Counting {
            name: "estimate",
            warms: we.clone(),
            hold: hints_expected.then(|| Hold::new(&wc)),
        },
        Counting {
            name: "control",
            warms: wc.clone(),
            hold: None,
        },
        NullSink::default(),
        config,
    )
    .run()
    .expect("run");
    assert!(out.summary.counters.is_conserved());
    (we.load(Ordering::SeqCst), wc.load(Ordering::SeqCst))
}

#[test]
fn stages_are_warmed_only_when_woken_ahead() {
    let (e, c) = warm_counts(Mode::Paced { rate_hz: 200.0 }, true);
    // At most one hint per frame for each. A stage whose frame is already queued when the
    // hint is read skips warming (the frame must not wait); the detector here holds each
    // frame until the hints are read, so only a hint the source does not send (a frame
    // released late) goes without a warm-up, and a quarter is the least required.
    assert!(
        (10..=40).contains(&e),
        "estimate warmed {e} times for 40 frames"
    );
    assert!(
        (10..=40).contains(&c),
        "control warmed {c} times for 40 frames"
    );
    assert_eq!(warm_counts(Mode::Paced { rate_hz: 200.0 }, false), (0, 0));
    assert_eq!(warm_counts(Mode::FlatOut, true), (0, 0));
    assert_eq!(
        warm_counts(
            Mode::Lockstep {
                period_ns: 5_000_000
            },
            true
        ),
        (0, 0)
    );
}

#[test]
fn warming_the_real_stages_does_not_change_their_output() {
    let cfg = StagesConfig {
        roi: true,
        ..Default::default()
    };
    let mut a = build_render_stages(&cfg).expect("stages");
    let mut b = build_render_stages(&cfg).expect("stages");
    for k in 0..20u64 {
        let frame = a.source.frame(k).expect("render");
        let (detection, roi) = a.detect.detect(&frame.image).expect("detect");
        let d = DetectedFrame {
            t_s: frame.t_s,
            detection,
            companions: Vec::new(),
            imu: frame.imu.clone(),
            feedforward: frame.feedforward,
            truth: frame.truth,
            roi,
        };
        b.estimate.warm();
        b.control.warm();
        let (ea, eb) = (
            a.estimate.estimate(&d).expect("a"),
            b.estimate.estimate(&d).expect("b"),
        );
        // Bitwise: warming works on scratch copies.
        assert_eq!(ea.estimate.x, eb.estimate.x, "frame {k}");
        assert_eq!(ea.estimate.p, eb.estimate.p, "frame {k}");
        assert_eq!(a.control.control(&ea), b.control.control(&eb), "frame {k}");
    }
    assert!(a.estimate.ekf().status().initialized);
}

#[test]
fn paced_source_makes_the_next_frame_once_the_previous_is_through() {
    // The detector takes 2 ms of a 50 ms period. A source that rendered right after each
    // release would request frame k while k-1 is still in the detector; this one waits for
    // k-1's command (or until it must start to be ready in time). The period leaves ~46 ms
    // of slack after the detector, so only a scheduling stall of that length on a loaded
    // machine makes the source give up waiting for a frame; at a 10 ms period, with ~6 ms
    // of slack, a compile on both cores was enough to make half the requests give up.
    let done = Arc::new(AtomicU64::new(0));
    let seen = Arc::new(std::sync::Mutex::new(Vec::new()));
    let (d1, d2, s1) = (done.clone(), done.clone(), seen.clone());
    let source = source_fn::<u64, u64, _>("counter", move |r: FrameRequest| {
        let completed = d1.load(Ordering::SeqCst);
        s1.lock()
            .map_err(|_| StageError::new("poisoned"))?
            .push((r.seq, completed));
        Ok(Some(r.seq))
    });
    let sink = sink_fn("count", move |_: Stamped<u64>| {
        d2.fetch_add(1, Ordering::SeqCst);
        Ok(())
    });
    let config = PipelineConfig::new(Mode::Paced { rate_hz: 20.0 }).with_max_frames(40);
    let out = Pipeline::new(
        source,
        stage_fn("slow-detect", |f: Stamped<u64>| {
            std::thread::sleep(Duration::from_millis(2));
            Ok(Some(f.payload))
        }),
        pass::<u64>("estimate"),
        pass::<u64>("control"),
        sink,
        config,
    )
    .run()
    .expect("run");
    // A stall of a whole period on a shared machine can drop a frame (latest-wins); the
    // accounting must still be exact.
    assert!(out.summary.counters.is_conserved());
    let seen = seen.lock().expect("not poisoned").clone();
    // For the request of frame k: how many of frames 0..k completed in the end (a frame
    // evicted by a stall never completes, and then the source stops waiting for it).
    let completed: Vec<bool> = out
        .summary
        .records
        .iter()
        .map(|r| r.fate == tagloop::pipeline::Fate::Completed)
        .collect();
    let waited = seen
        .iter()
        .filter(|(seq, at_request)| {
            let before = completed[..*seq as usize].iter().filter(|&&c| c).count();
            *seq > 0 && *at_request as usize == before
        })
        .count();
    // Scheduling stalls longer than the slack can make the source give up waiting; most
    // requests still see every earlier frame through.
    assert!(waited >= 32, "{waited} of 39 requests waited: {seen:?}");
}

/// Makes the first 6 frames through an [`ImuTap`] connected to the estimator (`tap`) or to
/// nothing, detects and estimates those in `process` (the others are "dropped" before the
/// estimator); returns the number of IMU samples the EKF accepted.
fn imu_accepted(tap: bool, process: &[u64]) -> u64 {
    use tagloop::pipeline::stages::ImuTap;
    use tagloop::pipeline::Source;
    let st = build_render_stages(&StagesConfig::default()).expect("stages");
    let (mut detect, mut estimate) = (st.detect, st.estimate);
    let mut unconnected = build_render_stages(&StagesConfig::default())
        .expect("stages")
        .estimate;
    let mut source = ImuTap::new(
        st.source,
        if tap { &mut estimate } else { &mut unconnected },
    );
    for seq in 0..6u64 {
        let f = source
            .next_frame(FrameRequest { seq, t_ns: 0 })
            .expect("frame")
            .expect("not the end");
        if !process.contains(&seq) {
            continue;
        }
        let (detection, roi) = detect.detect(&f.image).expect("detect");
        let d = DetectedFrame {
            t_s: f.t_s,
            detection,
            companions: Vec::new(),
            imu: f.imu.clone(),
            feedforward: f.feedforward,
            truth: f.truth,
            roi,
        };
        let stamped = Stamped {
            seq,
            capture_ns: 0,
            stages: Default::default(),
            payload: d,
        };
        estimate.process(stamped).expect("estimate");
    }
    estimate
        .ekf()
        .status()
        .counters
        .accepted(tagloop::estimate::Source::Imu)
}

#[test]
fn imu_tap_delivers_the_samples_of_frames_dropped_before_the_estimator() {
    let all = imu_accepted(false, &[0, 1, 2, 3, 4, 5]);
    let untapped_drop = imu_accepted(false, &[0, 1, 3, 4, 5]);
    let tapped_drop = imu_accepted(true, &[0, 1, 3, 4, 5]);
    // 120 Hz IMU, 30 Hz camera: 4 samples per frame interval.
    assert!(
        untapped_drop + 4 <= all,
        "a dropped frame takes its samples with it: {untapped_drop} vs {all}"
    );
    assert_eq!(tapped_drop, all, "the tap delivers them anyway");
}

#[test]
fn render_source_reads_the_imu_through_the_sensor_model() {
    use tagloop::sensors::SensorParams;
    let sensors = SensorParams::default_model().expect("sensors");
    let sigma = sensors.gyro.noise_sigma_radps(0);
    assert!(sigma > 0.0, "the default gyro is noisy");
    let imu = |noise: bool| {
        let cfg = StagesConfig {
            noise,
            ..Default::default()
        };
        let mut st = build_render_stages(&cfg).expect("stages");
        let mut v = Vec::new();
        for k in 0..60u64 {
            v.extend(st.source.frame(k).expect("render").imu);
        }
        v
    };
    let (exact, noisy) = (imu(false), imu(true));
    assert_eq!(exact.len(), noisy.len());
    assert_eq!(imu(true), noisy, "seeded: the same noise every time");
    // Gyro x error: the default model has no bias, so it is white noise of the model's
    // sigma; over ~250 samples the sample std is within 20 % of it (chi-square, 4 sigma).
    let err: Vec<f64> = exact
        .iter()
        .zip(&noisy)
        .map(|(a, b)| b.gyro_radps.x - a.gyro_radps.x - sensors.gyro.bias_radps[0])
        .collect();
    let n = err.len() as f64;
    let mean = err.iter().sum::<f64>() / n;
    let std = (err.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    assert!(
        (std / sigma - 1.0).abs() < 0.2,
        "std {std} vs sigma {sigma}"
    );
}
