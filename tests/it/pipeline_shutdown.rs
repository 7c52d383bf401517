//! A failing stage (error or panic) ends the run with an error naming the stage, without
//! waiting for a stuck stage; under the skip policy the run goes on and the frames are counted.
//!
//! How fast the run returns is a benchmark's business (`tagloop bench latency`), not a test's:
//! here every run that can only end through its failure runs under [`watchdog`], which turns
//! a hang into a failure, and the stuck-stage case checks the order of events (the run
//! returns while the stuck stage still sleeps), not a time.

use crate::support::pipeline::{assert_each_frame_once, pass, sleepy, watchdog};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tagloop::pipeline::{
    sink_fn, source_fn, stage_fn, CollectSink, FailurePolicies, FailurePolicy, FnStage,
    FrameRequest, Mode, NullSink, Pipeline, PipelineConfig, PipelineError, Role, Source,
    StageError, Stamped,
};

const FAIL_AT: u64 = 5;

#[derive(Clone, Copy, Debug)]
enum How {
    Error,
    Panic,
}

type Fs = FnStage<u64, u64, Box<dyn FnMut(Stamped<u64>) -> Result<Option<u64>, StageError> + Send>>;

fn failing(name: &'static str, how: How) -> Fs {
    stage_fn(
        name,
        Box::new(move |f: Stamped<u64>| {
            if f.seq >= FAIL_AT {
                match how {
                    How::Error => return Err(StageError::new("synthetic failure")),
                    How::Panic => panic!("synthetic panic"),
                }
            }
            Ok(Some(f.payload))
        }),
    )
}

fn ok(name: &'static str) -> Fs {
    stage_fn(name, Box::new(|f: Stamped<u64>| Ok(Some(f.payload))))
}

/// An endless source at 200 Hz (the run can only end through the failure).
fn endless() -> impl Source<Out = u64, Feedback = u64> {
    source_fn("endless", |r: FrameRequest| Ok(Some(r.seq)))
}

/// Panics print their message but no backtrace (a symbolised backtrace per synthetic panic
/// only fills the test log).
fn panics_without_backtraces() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| std::panic::set_hook(Box::new(|info| eprintln!("{info}"))));
}

fn run_failing(role: Role, how: How, mode: Mode) -> PipelineError {
    panics_without_backtraces();
    let pick = |r: Role, name| {
        if r == role {
            failing(name, how)
        } else {
            ok(name)
        }
    };
    let p = Pipeline::new(
        endless(),
        pick(Role::Detect, "det"),
        pick(Role::Estimate, "est"),
        pick(Role::Control, "ctl"),
        NullSink::default(),
        PipelineConfig::new(mode),
    );
    watchdog(move || p.run()).expect_err("the run must fail")
}

#[test]
fn error_or_panic_in_any_stage_aborts_naming_it() {
    let names = [
        (Role::Detect, "det"),
        (Role::Estimate, "est"),
        (Role::Control, "ctl"),
    ];
    for (role, name) in names {
        for how in [How::Error, How::Panic] {
            for mode in [
                Mode::Paced { rate_hz: 200.0 },
                Mode::FlatOut,
                Mode::Lockstep {
                    period_ns: 1_000_000,
                },
            ] {
                let err = run_failing(role, how, mode);
                assert_eq!(err.role(), Some(role), "{err}");
                let msg = err.to_string();
                assert!(msg.contains(role.as_str()) && msg.contains(name), "{msg}");
                let f = err.stage_failure().expect("a stage failure");
                assert_eq!(f.name, name);
                assert_eq!(f.panicked, matches!(how, How::Panic), "{msg}");
                let expect = match how {
                    How::Error => "synthetic failure",
                    How::Panic => "synthetic panic",
                };
                assert_eq!(f.message, expect);
                assert!(f.seq.is_some_and(|s| s >= FAIL_AT), "{msg}");
                assert!(f.stuck.is_empty(), "{msg}");
            }
        }
    }
}

#[test]
fn abort_returns_in_time_even_with_a_stuck_stage() {
    // The controller sleeps on the first frame it gets far longer than the run needs to fail
    // (30 s); the detector fails on frame 5 or the first frame after the controller has gone
    // to sleep, whichever is later, so the order of events does not depend on the machine's
    // load. The run returns while the controller still sleeps: the stuck thread is detached
    // and reported, never joined.
    let asleep = Arc::new(AtomicBool::new(false));
    let woke = Arc::new(AtomicBool::new(false));
    let (a, w) = (asleep.clone(), woke.clone());
    let det = stage_fn("det", move |f: Stamped<u64>| {
        if f.seq >= FAIL_AT && asleep.load(Ordering::SeqCst) {
            return Err(StageError::new("synthetic failure"));
        }
        Ok(Some(f.payload))
    });
    let mut first = true;
    let p = Pipeline::new(
        endless(),
        det,
        ok("est"),
        stage_fn("stuck-ctl", move |f: Stamped<u64>| {
            if std::mem::take(&mut first) {
                a.store(true, Ordering::SeqCst);
                std::thread::sleep(Duration::from_secs(30));
                w.store(true, Ordering::SeqCst);
            }
            Ok(Some(f.payload))
        }),
        NullSink::default(),
        PipelineConfig::new(Mode::Paced { rate_hz: 200.0 }),
    );
    let err = watchdog(move || p.run()).expect_err("must fail");
    assert!(
        !woke.load(Ordering::SeqCst),
        "the run waited for the stuck stage"
    );
    assert_eq!(err.role(), Some(Role::Detect));
    let f = err.stage_failure().expect("a stage failure");
    assert_eq!(f.stuck, vec![Role::Control], "{err}");
    assert!(err.to_string().contains("control"), "{err}");
}

#[test]
fn source_and_sink_failures_are_named() {
    let src = source_fn::<u64, u64, _>("bad-camera", |r: FrameRequest| {
        if r.seq == 3 {
            Err(StageError::new("sensor unplugged"))
        } else {
            Ok(Some(r.seq))
        }
    });
    let err = watchdog(move || {
        Pipeline::new(
            src,
            pass::<u64>("d"),
            pass::<u64>("e"),
            pass::<u64>("c"),
            NullSink::default(),
            PipelineConfig::new(Mode::Paced { rate_hz: 500.0 }),
        )
        .run()
    })
    .expect_err("must fail");
    assert_eq!(err.role(), Some(Role::Source));
    assert!(err.to_string().contains("bad-camera"), "{err}");

    let sink = sink_fn("bad-motor", |c: Stamped<u64>| {
        if c.seq >= 2 {
            Err(StageError::new("serial port closed"))
        } else {
            Ok(())
        }
    });
    let err = watchdog(move || {
        Pipeline::new(
            endless(),
            pass::<u64>("d"),
            pass::<u64>("e"),
            pass::<u64>("c"),
            sink,
            PipelineConfig::new(Mode::Paced { rate_hz: 500.0 }),
        )
        .run()
    })
    .expect_err("must fail");
    assert_eq!(err.role(), Some(Role::Sink));
    assert!(err.to_string().contains("bad-motor"), "{err}");
}

#[test]
fn skip_policy_counts_failed_frames_and_goes_on() {
    // Lockstep: no queue drops, so the counts are exact. Frames with seq % 3 == 0 fail.
    for how in [How::Error, How::Panic] {
        let flaky = stage_fn("flaky-det", move |f: Stamped<u64>| {
            if f.seq.is_multiple_of(3) {
                match how {
                    How::Error => return Err(StageError::new("no tag")),
                    How::Panic => panic!("detector bug"),
                }
            }
            Ok(Some(f.payload))
        });
        let mut config = PipelineConfig::new(Mode::Lockstep {
            period_ns: 1_000_000,
        })
        .with_max_frames(30);
        config.on_failure = FailurePolicies {
            detect: FailurePolicy::Skip,
            ..FailurePolicies::default()
        };
        let out = Pipeline::new(
            source_fn::<u64, u64, _>("counter", |r: FrameRequest| Ok(Some(r.seq))),
            flaky,
            sleepy::<u64>("e", Duration::ZERO),
            pass::<u64>("c"),
            CollectSink::default(),
            config,
        )
        .run()
        .expect("skip policy keeps the run going");
        let c = out.summary.counters;
        assert_eq!(c.produced, 30);
        assert_eq!(c.skipped, [10, 0, 0], "{how:?}");
        assert_eq!(c.completed, 20);
        assert!(c.is_conserved());
        assert_each_frame_once(&out.summary.records, 30);
        assert!(out.sink.items.iter().all(|s| !s.seq.is_multiple_of(3)));
    }
}
