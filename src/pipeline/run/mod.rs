//! Running a pipeline: the threaded runner (lockstep, paced, flat-out) and the inline
//! single-threaded reference runner, one file each: [`config`] (modes, failure policies,
//! [`PipelineConfig`]), `inline` ([`Pipeline::run_inline`]), `threaded` ([`Pipeline::run`]
//! and its workers) and `wake` (the wake-ahead waits). This file has the errors, the run's
//! output and the step logic both runners share.

use super::clock::{Clock, MonotonicClock, PipelineClock, SimClock};
use super::queue::{frame_queue, FrameSender, Overflow, SendOutcome};
use super::stage::{
    FrameMeta, FrameRequest, Role, Sink, Source, Stage, StageSummary, Stamped, NUM_STAGES,
};
use super::stats::{Counters, Fate, FrameRecord, LatencyHistograms, LatencyReport};
use crossbeam_channel::{bounded, select, unbounded, Receiver, Sender};
use serde::{Deserialize, Serialize};
use std::any::Any;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

pub mod config;
mod inline;
mod threaded;
mod wake;

pub use config::{FailurePolicies, FailurePolicy, Mode, PipelineConfig, DEFAULT_WAKE_AHEAD};
pub use threaded::thread_cpus;
use threaded::WorkerCtx;
use wake::{duration_ns, wait_input, Ewma, Prime, Waited, MAX_EXTRA_SPIN_NS};

/// A stage's failure that ended a run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "pipeline stage `{role}` ({name}) {what}{}: {message}{}",
    frame_note(.seq),
    stuck_note(.stuck),
    what = if *.panicked { "panicked" } else { "failed" }
)]
pub struct StageFailure {
    /// The stage that failed.
    pub role: Role,
    /// The stage's own name ([`Stage::name`]).
    pub name: &'static str,
    /// The frame it failed on, when known.
    pub seq: Option<u64>,
    /// The error's text, or the panic's message.
    pub message: String,
    /// Whether the stage panicked (rather than returning an error).
    pub panicked: bool,
    /// Threads still running when the shutdown grace expired (left detached).
    pub stuck: Vec<Role>,
    /// Accounting up to the failure (frames in flight at the abort are not counted).
    pub counters: Counters,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A stage (or the source or sink) failed or panicked under an abort policy.
    #[error(transparent)]
    Stage(Box<StageFailure>),
    /// The configuration is invalid (non-positive period or rate, `run_inline` without lockstep).
    #[error("invalid pipeline configuration: {0}")]
    Config(String),
    /// A pipeline thread could not be started.
    #[error("could not start pipeline thread: {0}")]
    Spawn(#[from] std::io::Error),
}

pub(super) fn frame_note(seq: &Option<u64>) -> String {
    seq.map(|s| format!(" on frame {s}")).unwrap_or_default()
}

pub(super) fn stuck_note(stuck: &[Role]) -> String {
    if stuck.is_empty() {
        String::new()
    } else {
        let names: Vec<_> = stuck.iter().map(|r| r.as_str()).collect();
        format!(
            " (threads still busy at shutdown, detached: {})",
            names.join(", ")
        )
    }
}

impl PipelineError {
    /// The failing stage's role, for stage failures.
    pub fn role(&self) -> Option<Role> {
        self.stage_failure().map(|f| f.role)
    }

    /// The failure's details, for stage failures.
    pub fn stage_failure(&self) -> Option<&StageFailure> {
        match self {
            PipelineError::Stage(f) => Some(f),
            _ => None,
        }
    }
}

/// Everything a successful run measured.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// The latency report (the `bench latency --json` format).
    pub report: LatencyReport,
    /// Frame accounting over the whole run, warm-up included.
    pub counters: Counters,
    /// One record per produced frame, sorted by `seq`.
    pub records: Vec<FrameRecord>,
    /// Latency histograms of the completed frames after the warm-up.
    pub histograms: LatencyHistograms,
    /// End-of-run summaries of detect, estimate, control.
    pub stage_summaries: [StageSummary; NUM_STAGES],
}

/// A finished run: the sink (with whatever it collected) and the measurements.
#[derive(Debug)]
pub struct RunOutput<K> {
    /// The sink, with whatever it collected.
    pub sink: K,
    /// What the run measured.
    pub summary: RunSummary,
}

/// source -> detect -> estimate -> control -> sink.
pub struct Pipeline<Src, D, E, C, K> {
    /// Makes the frames.
    pub source: Src,
    /// The detection stage.
    pub detect: D,
    /// The estimation stage.
    pub estimate: E,
    /// The control stage.
    pub control: C,
    /// Takes the commands.
    pub sink: K,
    /// How the pipeline runs.
    pub config: PipelineConfig,
}

// ---------------------------------------------------------------------------------------
// Shared step logic (threaded workers and the inline runner use the same code).

pub(super) enum Failure {
    Error(String),
    Panic(String),
}

impl Failure {
    fn message(&self) -> &str {
        match self {
            Failure::Error(m) | Failure::Panic(m) => m,
        }
    }
    fn panicked(&self) -> bool {
        matches!(self, Failure::Panic(_))
    }
}

pub(super) fn panic_message(p: Box<dyn Any + Send>) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_string()
    }
}

pub(super) enum StepOut<T> {
    Out(Stamped<T>),
    Filtered(FrameMeta),
    Failed(FrameMeta, Failure),
}

/// Run one stage on one frame: stamp enter, process (panics caught), charge the simulated
/// cost, stamp leave.
pub(super) fn step<S: Stage>(
    stage: &mut S,
    idx: usize,
    mut frame: Stamped<S::In>,
    clock: &PipelineClock,
) -> StepOut<S::Out> {
    frame.stages[idx].enter_ns = clock.now_ns();
    let mut meta = frame.meta();
    let result = catch_unwind(AssertUnwindSafe(|| stage.process(frame)));
    clock.charge_sim_cost(stage.sim_cost_ns());
    meta.stages[idx].leave_ns = clock.now_ns();
    match result {
        Ok(Ok(Some(out))) => StepOut::Out(Stamped::<()>::with_payload(meta, out)),
        Ok(Ok(None)) => StepOut::Filtered(meta),
        Ok(Err(e)) => StepOut::Failed(meta, Failure::Error(e.message)),
        Err(p) => StepOut::Failed(meta, Failure::Panic(panic_message(p))),
    }
}

pub(super) fn source_next<Src: Source>(
    src: &mut Src,
    req: FrameRequest,
) -> Result<Option<Src::Out>, Failure> {
    match catch_unwind(AssertUnwindSafe(|| src.next_frame(req))) {
        Ok(Ok(x)) => Ok(x),
        Ok(Err(e)) => Err(Failure::Error(e.message)),
        Err(p) => Err(Failure::Panic(panic_message(p))),
    }
}

pub(super) fn sink_consume<K: Sink>(sink: &mut K, cmd: Stamped<K::In>) -> Result<(), Failure> {
    match catch_unwind(AssertUnwindSafe(|| sink.consume(cmd))) {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(Failure::Error(e.message)),
        Err(p) => Err(Failure::Panic(panic_message(p))),
    }
}

/// Builds the summary from per-frame records.
pub(super) struct Accounting {
    counters: Counters,
    records: Vec<FrameRecord>,
    warmup_frames: u64,
}

impl Accounting {
    fn new(warmup_frames: u64) -> Self {
        Self {
            counters: Counters::default(),
            records: Vec::new(),
            warmup_frames,
        }
    }

    fn record(&mut self, meta: FrameMeta, sink_ns: Option<u64>, fate: Fate) {
        self.counters.count(fate);
        self.records.push(FrameRecord {
            meta,
            sink_ns,
            fate,
        });
    }

    fn finish(mut self, summaries: [StageSummary; NUM_STAGES]) -> RunSummary {
        self.records.sort_by_key(|r| r.meta.seq);
        // Records are sorted by seq, one per frame: the warm-up is a prefix.
        let first = self
            .records
            .partition_point(|r| r.meta.seq < self.warmup_frames);
        let measured = &self.records[first..];
        let histograms = LatencyHistograms::from_records(measured);
        let roi = summaries.iter().find_map(|s| s.roi_hit_rate);
        let mut report = LatencyReport::new(&self.counters, &histograms, measured, roi);
        report.warmup_frames = first as u64;
        RunSummary {
            report,
            counters: self.counters,
            records: self.records,
            histograms,
            stage_summaries: summaries,
        }
    }
}

pub(super) fn stage_error(
    role: Role,
    name: &'static str,
    seq: Option<u64>,
    f: &Failure,
    counters: Counters,
) -> PipelineError {
    PipelineError::Stage(Box::new(StageFailure {
        role,
        name,
        seq,
        message: f.message().to_string(),
        panicked: f.panicked(),
        stuck: Vec::new(),
        counters,
    }))
}

/// `impl Pipeline` with the chain's bounds (source -> detect -> estimate -> control ->
/// sink, commands fed back to the source), written once for every file of the runner.
macro_rules! impl_pipeline {
    ($($item:item)*) => {
        impl<Src, D, E, C, K> Pipeline<Src, D, E, C, K>
        where
            Src: Source<Feedback = <C as Stage>::Out>,
            D: Stage<In = <Src as Source>::Out>,
            E: Stage<In = <D as Stage>::Out>,
            C: Stage<In = <E as Stage>::Out>,
            <C as Stage>::Out: Clone,
            K: Sink<In = <C as Stage>::Out>,
        {
            $($item)*
        }
    };
}
use impl_pipeline;

impl_pipeline! {
    /// The pipeline from its source, three stages and sink; run it with [`Pipeline::run`] or
    /// [`Pipeline::run_inline`].
    pub fn new(
        source: Src,
        detect: D,
        estimate: E,
        control: C,
        sink: K,
        config: PipelineConfig,
    ) -> Self {
        Self {
            source,
            detect,
            estimate,
            control,
            sink,
            config,
        }
    }
}

/// Lockstep capture time of frame `seq`: `seq * period`, or now if the simulated stage costs
/// already ran past it. Sets the simulated clock.
pub(super) fn lockstep_time(clock: &PipelineClock, seq: u64, period_ns: u64) -> u64 {
    if let PipelineClock::Sim(c) = clock {
        c.advance_to(seq.saturating_mul(period_ns));
    }
    clock.now_ns()
}
