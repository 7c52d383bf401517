//! No frame is lost silently: produced = completed + dropped + skipped + filtered.

use crate::support::pipeline::{assert_each_frame_once, pass, sleepy};
use std::time::Duration;
use tagloop::pipeline::{
    source_fn, stage_fn, CollectSink, FailurePolicies, FailurePolicy, Fate, FrameRequest, Mode,
    Overflow, Pipeline, PipelineConfig, Role, StageError, Stamped, DETECT,
};

const N: u64 = 400;

fn counting_source() -> impl tagloop::pipeline::Source<Out = u64, Feedback = u64> {
    source_fn("counter", |r: FrameRequest| Ok(Some(r.seq)))
}

#[test]
fn slow_detector_drops_but_conserves_frames() {
    // With and without wake-ahead hints (they change how stages wait, never the accounting).
    for wake in [Some(tagloop::pipeline::DEFAULT_WAKE_AHEAD), None] {
        slow_detector_case(wake);
    }
}

fn slow_detector_case(wake: Option<Duration>) {
    // Source at 2 kHz, detector takes 2 ms: about three of four frames must be evicted.
    let mut config = PipelineConfig::new(Mode::Paced { rate_hz: 2000.0 }).with_max_frames(N);
    config.wake_ahead = wake;
    let out = Pipeline::new(
        counting_source(),
        sleepy::<u64>("slow-detect", Duration::from_millis(2)),
        pass::<u64>("estimate"),
        pass::<u64>("control"),
        CollectSink::default(),
        config,
    )
    .run()
    .expect("run succeeds");
    let c = out.summary.counters;
    assert_eq!(c.produced, N);
    assert!(c.is_conserved(), "{c:?}");
    assert_eq!(c.completed + c.dropped_total(), N, "{c:?}");
    assert!(
        c.dropped[0] > 0,
        "the slow detector must fall behind: {c:?}"
    );
    assert!(c.completed > 0, "{c:?}");
    assert_each_frame_once(&out.summary.records, N);
    // Every completed record reached the sink, in order (latest-wins never reorders).
    let seqs: Vec<u64> = out.sink.items.iter().map(|s| s.seq).collect();
    assert_eq!(seqs.len() as u64, c.completed);
    assert!(seqs.windows(2).all(|w| w[0] < w[1]));
    assert!(out.sink.items.iter().all(|s| s.payload == s.seq));
    // Report: frames - dropped = commands out.
    assert_eq!(out.summary.report.frames, N);
    assert_eq!(out.summary.report.dropped, N - c.completed);
}

#[test]
fn conservation_with_skips_filters_and_drops_flat_out() {
    // Flat-out source; the estimator filters every 7th frame, the controller fails on every
    // 5th (skip policy), the detector is slow enough to force drops.
    let mut config = PipelineConfig::new(Mode::FlatOut).with_max_frames(N);
    config.on_failure.control = FailurePolicy::Skip;
    let out = Pipeline::new(
        counting_source(),
        sleepy::<u64>("slow-detect", Duration::from_micros(300)),
        stage_fn("filter7", |f: Stamped<u64>| {
            Ok((!f.payload.is_multiple_of(7)).then_some(f.payload))
        }),
        stage_fn("fail5", |f: Stamped<u64>| {
            if f.payload.is_multiple_of(5) {
                Err(StageError::new("synthetic failure"))
            } else {
                Ok(Some(f.payload))
            }
        }),
        CollectSink::default(),
        config,
    )
    .run()
    .expect("run succeeds");
    let c = out.summary.counters;
    assert_eq!(c.produced, N);
    assert!(c.is_conserved(), "{c:?}");
    assert!(c.dropped_total() > 0, "{c:?}");
    assert_each_frame_once(&out.summary.records, N);
    for r in &out.summary.records {
        match r.fate {
            Fate::Filtered(role) => {
                assert_eq!(role, Role::Estimate);
                assert!(r.meta.seq.is_multiple_of(7));
            }
            Fate::Skipped(role) => {
                assert_eq!(role, Role::Control);
                assert!(r.meta.seq.is_multiple_of(5));
            }
            Fate::Completed => {
                assert!(!r.meta.seq.is_multiple_of(5) && !r.meta.seq.is_multiple_of(7))
            }
            Fate::Dropped(_) => {}
        }
    }
    let count = |f: &dyn Fn(&Fate) -> bool| {
        out.summary.records.iter().filter(|r| f(&r.fate)).count() as u64
    };
    assert_eq!(count(&|f| matches!(f, Fate::Completed)), c.completed);
    assert_eq!(count(&|f| matches!(f, Fate::Skipped(_))), c.skipped_total());
    assert_eq!(
        count(&|f| matches!(f, Fate::Filtered(_))),
        c.filtered_total()
    );
    assert_eq!(count(&|f| matches!(f, Fate::Dropped(_))), c.dropped_total());
    assert_eq!(out.sink.items.len() as u64, c.completed);
}

#[test]
fn blocking_overflow_never_drops() {
    let mut config = PipelineConfig::new(Mode::FlatOut).with_max_frames(200);
    config.overflow = Overflow::Block;
    let out = Pipeline::new(
        counting_source(),
        sleepy::<u64>("slow-detect", Duration::from_micros(200)),
        pass::<u64>("estimate"),
        pass::<u64>("control"),
        CollectSink::default(),
        config,
    )
    .run()
    .expect("run succeeds");
    let c = out.summary.counters;
    assert_eq!(c.produced, 200);
    assert_eq!(c.completed, 200, "{c:?}");
    assert_eq!(c.dropped_total(), 0);
    assert_each_frame_once(&out.summary.records, 200);
}

#[test]
fn stamps_are_ordered_for_completed_frames() {
    let config = PipelineConfig::new(Mode::Paced { rate_hz: 1000.0 }).with_max_frames(100);
    let out = Pipeline::new(
        counting_source(),
        sleepy::<u64>("detect", Duration::from_micros(100)),
        pass::<u64>("estimate"),
        pass::<u64>("control"),
        CollectSink::default(),
        config,
    )
    .run()
    .expect("run succeeds");
    for r in out
        .summary
        .records
        .iter()
        .filter(|r| r.fate == Fate::Completed)
    {
        let mut t = r.meta.capture_ns;
        for s in &r.meta.stages {
            assert!(s.enter_ns >= t && s.leave_ns >= s.enter_ns, "{r:?}");
            t = s.leave_ns;
        }
        assert!(r.sink_ns.is_some_and(|k| k >= t));
        // The sleeping detector's busy time is at least its sleep.
        assert!(r.meta.stages[DETECT].busy_ns() >= 100_000);
        let e2e = r.e2e_ns().unwrap_or(0);
        let busy: u64 = r.meta.stages.iter().map(|s| s.busy_ns()).sum();
        assert_eq!(e2e, busy + r.queue_ns().unwrap_or(0), "e2e = busy + queue");
    }
}

#[test]
fn invalid_configs_are_rejected() {
    let bad = [
        PipelineConfig::new(Mode::Paced { rate_hz: 0.0 }),
        PipelineConfig::new(Mode::Paced { rate_hz: f64::NAN }),
        PipelineConfig::new(Mode::Lockstep { period_ns: 0 }),
    ];
    for config in bad {
        let r = Pipeline::new(
            counting_source(),
            pass::<u64>("d"),
            pass::<u64>("e"),
            pass::<u64>("c"),
            CollectSink::default(),
            config,
        )
        .run();
        assert!(
            matches!(r, Err(tagloop::pipeline::PipelineError::Config(_))),
            "{config:?}"
        );
    }
    // Inline needs lockstep.
    let r = Pipeline::new(
        counting_source(),
        pass::<u64>("d"),
        pass::<u64>("e"),
        pass::<u64>("c"),
        CollectSink::default(),
        PipelineConfig::new(Mode::FlatOut),
    )
    .run_inline();
    assert!(r.is_err());
    let _ = FailurePolicies::all(FailurePolicy::Skip);
}
