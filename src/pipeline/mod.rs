//! Threaded perception pipeline: source -> detect -> estimate -> control -> sink.
//!
//! Each stage runs on its own thread; stages are joined by bounded crossbeam channels with a
//! latest-wins policy ([`Overflow::LatestWins`]): when a stage falls behind, the oldest queued
//! frame is dropped and counted, so queues never grow and latency never creeps. Every message
//! is a [`Stamped`] payload carrying its frame number, capture time and per-stage enter/leave
//! times, all from one monotonic [`Clock`]. Accounting is exact: `produced = completed +
//! dropped + skipped + filtered` ([`Counters::is_conserved`]).
//!
//! Failures (an `Err` from a stage, or a panic, caught per frame) are reported with the
//! stage's role and name; per stage the [`FailurePolicy`] either aborts the run (all threads
//! are told to stop; `run` returns within the shutdown grace, 500 ms by default) or skips the
//! frame (counted).
//!
//! Modes ([`Mode`]): lockstep (one frame in flight, simulated clock, deterministic; the
//! single-threaded [`Pipeline::run_inline`] gives identical results), paced (frames released
//! at a camera rate in wall-clock time, spin-sleep), flat-out (throughput).
//!
//! Paced mode is where latency is measured, and three things keep the pipeline's own cost
//! off the critical path (each measured on a 2-core machine, see docs/latency.md):
//! - Wake-ahead ([`PipelineConfig::wake_ahead`]): handing a frame to a thread blocked on its
//!   queue costs 20-130 us here; a stage that is already spinning takes it in ~2 us. So the
//!   stages are woken in a chain that never keeps more than two threads busy: the detector
//!   shortly before each release, the estimator at the release (it spins while the detector
//!   works), the controller when the detector leaves.
//! - Warming ([`Stage::warm`]): when woken ahead, a stage first runs its hot path on scratch
//!   data. After 33 ms asleep the EKF update took ~10x its warm time (caches lost to the
//!   host); warmed, it runs at close to its benchmark speed.
//! - The source makes (renders) the next frame only once the previous ones are through, and
//!   the threads are pinned to CPUs ([`PipelineConfig::pin_threads`], [`thread_cpus`]):
//!   otherwise the scheduler often places a woken stage on its waker's CPU.
//!
//! Results: per-frame [`FrameRecord`]s, HDR histograms ([`LatencyHistograms`]) and the
//! [`LatencyReport`] (serde; the `bench latency --json` format), a per-frame CSV
//! ([`write_frames_csv`]) and a histogram PNG ([`plot_latency_histograms`]). [`roi`] turns a
//! predicted tag position and covariance into the detector's next search region.
//!
//! [`stages`] holds the concrete stages (software-camera source, tag detector with ROI
//! tracking, EKF, controller + mixer) that `tagloop bench latency` runs.
//!
//! ```
//! use tagloop::pipeline::*;
//!
//! // Frames are numbers; "detect" doubles, "estimate" adds one, "control" negates.
//! let source = source_fn::<u64, i64, _>("counter", |r: FrameRequest| Ok(Some(r.seq)));
//! let detect = stage_fn("double", |f: Stamped<u64>| Ok(Some(2 * f.payload)));
//! let estimate = stage_fn("plus-one", |f: Stamped<u64>| Ok(Some(f.payload + 1)));
//! let control = stage_fn("negate", |f: Stamped<u64>| Ok(Some(-(f.payload as i64))));
//! let config = PipelineConfig::new(Mode::Lockstep { period_ns: 33_333_333 }).with_max_frames(5);
//! let out = Pipeline::new(source, detect, estimate, control, CollectSink::default(), config)
//!     .run()?;
//! let cmds: Vec<i64> = out.sink.items.iter().map(|c| c.payload).collect();
//! assert_eq!(cmds, [-1, -3, -5, -7, -9]);
//! assert!(out.summary.counters.is_conserved());
//! println!("{}", serde_json::to_string(&out.summary.report).unwrap());
//! # Ok::<(), PipelineError>(())
//! ```

pub mod clock;
pub mod output;
pub mod queue;
pub mod replay;
/// ROI tracking lives with the detector ([`crate::detect::roi`]); re-exported here.
pub use crate::detect::roi;
pub mod run;
pub mod stage;
pub mod stages;
pub mod stats;

pub use clock::{sleep_until, Clock, MonotonicClock, PipelineClock, SimClock};
pub use output::{
    plot_font, plot_latency_histograms, plot_latency_histograms_unlabelled, write_frames_csv,
    write_frames_csv_to, OutputError, PlotInfo,
};
pub use queue::{frame_queue, FrameSender, Overflow, SendOutcome};
pub use roi::{roi_from_prediction, roi_from_prediction_with, Roi, RoiError, RoiStats};
pub use run::{
    thread_cpus, FailurePolicies, FailurePolicy, Mode, Pipeline, PipelineConfig, PipelineError,
    RunOutput, RunSummary, StageFailure, DEFAULT_WAKE_AHEAD,
};
pub use stage::{
    sink_fn, source_fn, stage_fn, CollectSink, FnSink, FnSource, FnStage, FrameMeta, FrameRequest,
    NullSink, Role, Sink, Source, Stage, StageError, StageStamp, StageSummary, Stamped, CONTROL,
    DETECT, ESTIMATE, NUM_STAGES,
};
pub use stats::{
    throughput_fps, Counters, Fate, FrameRecord, LatencyHistograms, LatencyReport, Percentiles,
    StageLatencies,
};
