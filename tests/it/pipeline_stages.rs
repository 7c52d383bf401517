//! The pipeline with the real stages (software camera, apriltag, EKF, controller) at 320x240:
//! conservation, ROI-vs-full-frame agreement, lockstep = inline = plain loop, failure naming.

use tagloop::pipeline::stages::{
    build_render_stages, CameraFrame, Command, DetectStage, DetectedFrame, RenderStages,
    StagesConfig,
};
use tagloop::pipeline::{
    CollectSink, Mode, NullSink, Pipeline, PipelineConfig, Role, Stage, StageError, StageSummary,
    Stamped,
};

const RATE_HZ: f64 = 30.0;

fn config(roi: bool) -> StagesConfig {
    StagesConfig {
        scenario: "hover".into(),
        detector: tagloop::detect::DetectorKind::Apriltag,
        resolution: Some((320, 240)),
        rate_hz: RATE_HZ,
        roi,
        noise: true,
    }
}

fn stages(roi: bool) -> RenderStages {
    build_render_stages(&config(roi)).expect("stages build")
}

fn lockstep(frames: u64) -> PipelineConfig {
    PipelineConfig::new(Mode::Lockstep {
        period_ns: (1e9 / RATE_HZ) as u64,
    })
    .with_max_frames(frames)
}

#[test]
fn conservation_holds_with_real_stages() {
    // Flat-out (as fast as frames can be made) and paced faster than the detector can keep
    // up with: frames are dropped, but every produced frame is accounted for.
    for mode in [Mode::FlatOut, Mode::Paced { rate_hz: 2000.0 }] {
        let s = stages(true);
        let n = 40;
        let out = Pipeline::new(
            s.source,
            s.detect,
            s.estimate,
            s.control,
            NullSink::<Command>::default(),
            PipelineConfig::new(mode).with_max_frames(n),
        )
        .run()
        .expect("run");
        let c = out.summary.counters;
        assert_eq!(c.produced, n, "{mode:?}");
        assert!(c.is_conserved(), "{mode:?}: {c:?}");
        assert_eq!(out.summary.records.len() as u64, n, "{mode:?}");
        assert_eq!(
            out.summary.report.frames - out.summary.report.dropped,
            c.completed,
            "{mode:?}"
        );
    }
}

#[test]
fn roi_gives_the_same_detections_as_the_full_frame() {
    // Same seed, same trajectory: the two sources render identical images. The ROI run's
    // detector searches the crop, the other one the full frame; where both find the tag, the
    // corners come from the same pixels, so the centres agree to well under 0.1 px (only the
    // quad fit's floating-point path differs with the crop offset).
    let mut full = stages(false);
    let mut roi = stages(true);
    let (mut both, mut with_roi) = (0, 0);
    for k in 0..60u64 {
        let fa = full.source.frame(k).expect("frame");
        let fb = roi.source.frame(k).expect("frame");
        assert_eq!(fa.image.as_raw(), fb.image.as_raw(), "frame {k} differs");
        let da = run_frame(&mut full, fa);
        let db = run_frame(&mut roi, fb);
        with_roi += usize::from(db.roi.is_some());
        if let (Some(a), Some(b)) = (&da.detection, &db.detection) {
            both += 1;
            let d =
                ((a.center[0] - b.center[0]).powi(2) + (a.center[1] - b.center[1]).powi(2)).sqrt();
            assert!(d < 0.1, "frame {k}: centres differ by {d} px");
        }
    }
    assert!(both >= 50, "tag found in both on only {both} of 60 frames");
    assert!(with_roi >= 50, "ROI used on only {with_roi} of 60 frames");
    let hit = roi.detect.roi_stats().hit_rate().expect("ROI searches");
    assert!(hit > 0.9, "ROI hit rate {hit}");
}

/// detect -> estimate -> control for one frame, outside any pipeline.
fn run_frame(s: &mut RenderStages, f: CameraFrame) -> DetectedFrame {
    let (detection, roi) = s.detect.detect(&f.image).expect("detect");
    let d = DetectedFrame {
        t_s: f.t_s,
        detection,
        companions: s.detect.companions().to_vec(),
        imu: f.imu,
        feedforward: f.feedforward,
        truth: f.truth,
        roi,
    };
    let e = s.estimate.estimate(&d).expect("estimate");
    let _ = s.control.control(&e);
    d
}

#[test]
fn lockstep_matches_inline_and_a_plain_loop() {
    let n = 45;
    let run = |threaded: bool| {
        let s = stages(true);
        let p = Pipeline::new(
            s.source,
            s.detect,
            s.estimate,
            s.control,
            CollectSink::<Command>::default(),
            lockstep(n),
        );
        let out = if threaded { p.run() } else { p.run_inline() }.expect("run");
        out.sink.items
    };
    let threaded = run(true);
    let inline = run(false);
    assert_eq!(threaded.len(), n as usize);
    // Bit-identical commands and identical (simulated) stamps.
    assert_eq!(threaded, inline);

    // The same stages called by hand.
    let mut s = stages(true);
    let mut plain = Vec::new();
    for k in 0..n {
        let f = s.source.frame(k).expect("frame");
        let (detection, roi) = s.detect.detect(&f.image).expect("detect");
        let d = DetectedFrame {
            t_s: f.t_s,
            detection,
            companions: Vec::new(),
            imu: f.imu,
            feedforward: f.feedforward,
            truth: f.truth,
            roi,
        };
        let e = s.estimate.estimate(&d).expect("estimate");
        plain.push(s.control.control(&e));
    }
    let piped: Vec<Command> = threaded.iter().map(|c| c.payload).collect();
    assert_eq!(piped, plain);
    // The commands are not trivially constant: the controller reacts to the sway.
    assert!(plain.windows(2).any(|w| w[0].pwm != w[1].pwm));
    assert!(plain.iter().all(|c| c.pwm.iter().all(|v| v.is_finite())));
}

/// The real detector, failing from frame `fail_at` on.
struct Faulty {
    inner: DetectStage,
    fail_at: u64,
}

impl Stage for Faulty {
    type In = CameraFrame;
    type Out = DetectedFrame;
    fn name(&self) -> &'static str {
        "faulty-apriltag"
    }
    fn process(&mut self, f: Stamped<CameraFrame>) -> Result<Option<DetectedFrame>, StageError> {
        if f.seq >= self.fail_at {
            return Err(StageError::new("injected detector failure"));
        }
        self.inner.process(f)
    }
    fn summary(&self) -> StageSummary {
        self.inner.summary()
    }
}

#[test]
fn failing_detector_ends_the_run_naming_the_stage() {
    for mode in [
        Mode::Paced { rate_hz: RATE_HZ },
        Mode::Lockstep {
            period_ns: 33_333_333,
        },
    ] {
        let s = stages(false);
        let err = Pipeline::new(
            s.source,
            Faulty {
                inner: s.detect,
                fail_at: 3,
            },
            s.estimate,
            s.control,
            NullSink::<Command>::default(),
            PipelineConfig::new(mode).with_max_frames(1000),
        )
        .run()
        .expect_err("the detector fails");
        assert_eq!(err.role(), Some(Role::Detect), "{mode:?}: {err}");
        let f = err.stage_failure().expect("stage failure");
        assert_eq!(f.name, "faulty-apriltag");
        assert_eq!(f.seq, Some(3));
        let msg = err.to_string();
        assert!(
            msg.contains("detect") && msg.contains("faulty-apriltag"),
            "{msg}"
        );
        assert!(msg.contains("injected detector failure"), "{msg}");
    }
}

/// `bench latency --scenario land-moving` runs the sim's landing chain: the source descends
/// over the moving robot to the supervisor's final height, and the detect stage hands over
/// to the landing pad's nested tag (the big tag overflows the image below ~0.8 m), whose
/// detections the estimate stage fuses with the big tag's while both are seen.
#[test]
fn the_landing_scenario_switches_to_the_nested_tag() {
    let cfg = StagesConfig {
        scenario: "land-moving".into(),
        resolution: None,
        ..config(true)
    };
    let mut s = build_render_stages(&cfg).expect("stages build");
    let big = s.detect.active_tag().expect("a plate of several tags");
    // The descent, pi/2 * (3 - 0.3 - 0.25) m / 0.3 m/s = 12.8 s, passes the hand-over
    // (~0.76 m) at ~9 s and ends 1 s into the hold.
    let mut with_companions = 0;
    for seq in 0..415 {
        let f = s.source.frame(seq).expect("frame");
        let d = run_frame(&mut s, f);
        with_companions += usize::from(!d.companions.is_empty());
    }
    let small = s.detect.active_tag().expect("plate tag");
    assert!(s.detect.tag_switches() >= 1, "no hand-over");
    assert!(
        small.size_m < big.size_m,
        "ends on the {} m tag",
        small.size_m
    );
    assert!(with_companions > 0, "no frame saw two plate tags");
    let est = s.estimate.ekf().estimate();
    assert!(est.valid, "the estimate holds through the switch");
    // 0.25 m above the tag at the end: the filter's height within 2 cm (pixel noise at
    // ~200 px tags gives millimetres).
    let h = -est.x[tagloop::estimate::PZ];
    assert!((h - 0.25).abs() < 0.02, "height {h} m");
}
