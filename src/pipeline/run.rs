//! Running a pipeline: the threaded runner (lockstep, paced, flat-out) and the inline
//! single-threaded reference runner.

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

/// How frames are released.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// One frame in flight at a time on a simulated clock: frame `k` is captured at
    /// `k * period_ns` (or later, if the stages' simulated costs ran past it) and the next
    /// frame is requested only after frame `k`'s command (or its skip) reached the sink.
    /// Deterministic: same inputs, same outputs and stamps.
    Lockstep { period_ns: u64 },
    /// The source releases frame `k` at `t0 + k / rate_hz` wall-clock time (spin-sleep),
    /// like a camera: a latency measurement as a robot sees it.
    Paced { rate_hz: f64 },
    /// Frames as fast as the source makes them (throughput).
    FlatOut,
}

/// What a stage's failure (error or panic) does to the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailurePolicy {
    /// Shut the pipeline down and return an error naming the stage.
    #[default]
    Abort,
    /// Drop the frame (counted as skipped) and go on.
    Skip,
}

/// Per-stage failure policies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct FailurePolicies {
    pub detect: FailurePolicy,
    pub estimate: FailurePolicy,
    pub control: FailurePolicy,
}

impl FailurePolicies {
    pub fn all(p: FailurePolicy) -> Self {
        Self {
            detect: p,
            estimate: p,
            control: p,
        }
    }

    pub fn get(&self, role: Role) -> FailurePolicy {
        match role {
            Role::Detect => self.detect,
            Role::Estimate => self.estimate,
            Role::Control => self.control,
            Role::Source | Role::Sink => FailurePolicy::Abort,
        }
    }
}

/// Default [`PipelineConfig::wake_ahead`]: covers a thread wake-up (timer slack 50 us plus
/// scheduling) with margin; costs at most 0.5 ms of spinning per frame and stage.
pub const DEFAULT_WAKE_AHEAD: Duration = Duration::from_micros(250);

/// Pipeline settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PipelineConfig {
    pub mode: Mode,
    /// Capacity of each inter-stage queue (at least 1).
    pub queue_capacity: usize,
    pub overflow: Overflow,
    /// Stop after this many frames (the source may end earlier).
    pub max_frames: Option<u64>,
    pub on_failure: FailurePolicies,
    /// After an abort, how long to wait for threads to exit before leaving the stragglers
    /// detached (a stage stuck inside `process` cannot be interrupted).
    pub shutdown_grace: Duration,
    /// Wake-ahead (paced mode only). Handing a frame to a thread blocked on its queue costs
    /// the sender a wake-up system call and the receiver its scheduling latency (together
    /// 10-40 us per hop on this VM). With wake-ahead, the source, this long before each
    /// release time, tells every stage when its frame should arrive (release time plus the
    /// running mean busy time of the stages before it); each stage then sleeps until this
    /// long before its predicted arrival and spins (yielding now and then) until the frame
    /// arrives or until `lead` plus a quarter of the upstream busy time (at most 2 ms) after
    /// the prediction, then blocks as usual. The wake-ups happen off the critical path; the
    /// price is the spinning, about twice that window per frame and stage. `None` = always
    /// block.
    pub wake_ahead: Option<Duration>,
    /// Paced mode: pin the threads to CPUs (see [`thread_cpus`]). Without it the
    /// scheduler's wake-affine placement often puts a woken stage on its waker's CPU, where
    /// the two spin in turn (a 47 us median source -> detect hand-off measured here instead
    /// of 3 us pinned). Off by default: a pinned thread cannot move away from other work on
    /// its CPU (other processes, the renderer's thread pool), so pin only on a machine given
    /// to the pipeline, as `tagloop bench latency` assumes.
    pub pin_threads: bool,
    /// The first this many frames (by sequence number) are left out of the latency
    /// histograms and the throughput (they are still counted as produced, completed or
    /// dropped): a tracker's first frames search the full image and caches are cold, which
    /// is start-up, not the steady state a latency budget is about.
    pub warmup_frames: u64,
}

impl PipelineConfig {
    pub fn new(mode: Mode) -> Self {
        Self {
            mode,
            queue_capacity: 1,
            overflow: Overflow::LatestWins,
            max_frames: None,
            on_failure: FailurePolicies::default(),
            shutdown_grace: Duration::from_millis(500),
            wake_ahead: Some(DEFAULT_WAKE_AHEAD),
            pin_threads: false,
            warmup_frames: 0,
        }
    }

    pub fn with_max_frames(mut self, n: u64) -> Self {
        self.max_frames = Some(n);
        self
    }

    fn validate(&self) -> Result<(), PipelineError> {
        match self.mode {
            Mode::Lockstep { period_ns: 0 } => Err(PipelineError::Config(
                "lockstep period_ns must be positive".into(),
            )),
            Mode::Paced { rate_hz } if !(rate_hz.is_finite() && rate_hz > 0.0) => Err(
                PipelineError::Config(format!("paced rate_hz must be positive, got {rate_hz}")),
            ),
            _ => Ok(()),
        }
    }
}

/// A stage's failure that ended a run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "pipeline stage `{role}` ({name}) {what}{}: {message}{}",
    frame_note(.seq),
    stuck_note(.stuck),
    what = if *.panicked { "panicked" } else { "failed" }
)]
pub struct StageFailure {
    pub role: Role,
    /// The stage's own name ([`Stage::name`]).
    pub name: &'static str,
    /// The frame it failed on, when known.
    pub seq: Option<u64>,
    pub message: String,
    pub panicked: bool,
    /// Threads still running when the shutdown grace expired (left detached).
    pub stuck: Vec<Role>,
    /// Accounting up to the failure (frames in flight at the abort are not counted).
    pub counters: Counters,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Stage(Box<StageFailure>),
    #[error("invalid pipeline configuration: {0}")]
    Config(String),
    #[error("could not start pipeline thread: {0}")]
    Spawn(#[from] std::io::Error),
}

fn frame_note(seq: &Option<u64>) -> String {
    seq.map(|s| format!(" on frame {s}")).unwrap_or_default()
}

fn stuck_note(stuck: &[Role]) -> String {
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
    pub report: LatencyReport,
    pub counters: Counters,
    /// One record per produced frame, sorted by `seq`.
    pub records: Vec<FrameRecord>,
    pub histograms: LatencyHistograms,
    /// End-of-run summaries of detect, estimate, control.
    pub stage_summaries: [StageSummary; NUM_STAGES],
}

/// A finished run: the sink (with whatever it collected) and the measurements.
#[derive(Debug)]
pub struct RunOutput<K> {
    pub sink: K,
    pub summary: RunSummary,
}

/// source -> detect -> estimate -> control -> sink.
pub struct Pipeline<Src, D, E, C, K> {
    pub source: Src,
    pub detect: D,
    pub estimate: E,
    pub control: C,
    pub sink: K,
    pub config: PipelineConfig,
}

// ---------------------------------------------------------------------------------------
// Shared step logic (threaded workers and the inline runner use the same code).

enum Failure {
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

fn panic_message(p: Box<dyn Any + Send>) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_string()
    }
}

enum StepOut<T> {
    Out(Stamped<T>),
    Filtered(FrameMeta),
    Failed(FrameMeta, Failure),
}

/// Run one stage on one frame: stamp enter, process (panics caught), charge the simulated
/// cost, stamp leave.
fn step<S: Stage>(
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

fn source_next<Src: Source>(src: &mut Src, req: FrameRequest) -> Result<Option<Src::Out>, Failure> {
    match catch_unwind(AssertUnwindSafe(|| src.next_frame(req))) {
        Ok(Ok(x)) => Ok(x),
        Ok(Err(e)) => Err(Failure::Error(e.message)),
        Err(p) => Err(Failure::Panic(panic_message(p))),
    }
}

fn sink_consume<K: Sink>(sink: &mut K, cmd: Stamped<K::In>) -> Result<(), Failure> {
    match catch_unwind(AssertUnwindSafe(|| sink.consume(cmd))) {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(Failure::Error(e.message)),
        Err(p) => Err(Failure::Panic(panic_message(p))),
    }
}

/// Builds the summary from per-frame records.
struct Accounting {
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

fn stage_error(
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

impl<Src, D, E, C, K> Pipeline<Src, D, E, C, K>
where
    Src: Source<Feedback = <C as Stage>::Out>,
    D: Stage<In = <Src as Source>::Out>,
    E: Stage<In = <D as Stage>::Out>,
    C: Stage<In = <E as Stage>::Out>,
    <C as Stage>::Out: Clone,
    K: Sink<In = <C as Stage>::Out>,
{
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

    /// Single-threaded reference: the lockstep semantics (simulated clock, one frame at a
    /// time, feedback before the next frame) on the calling thread. The threaded lockstep
    /// run gives identical outputs and stamps. Requires [`Mode::Lockstep`].
    pub fn run_inline(self) -> Result<RunOutput<K>, PipelineError> {
        self.config.validate()?;
        let Mode::Lockstep { period_ns } = self.config.mode else {
            return Err(PipelineError::Config(
                "run_inline needs Mode::Lockstep".into(),
            ));
        };
        let Pipeline {
            mut source,
            mut detect,
            mut estimate,
            mut control,
            mut sink,
            config,
        } = self;
        let clock = PipelineClock::Sim(SimClock::new());
        let mut acc = Accounting::new(config.warmup_frames);
        let policies = config.on_failure;
        let mut seq = 0u64;
        let fail = |role: Role, name, seq, f: &Failure, acc: &Accounting| {
            Err(stage_error(role, name, seq, f, acc.counters))
        };
        while config.max_frames.is_none_or(|m| seq < m) {
            let t_ns = lockstep_time(&clock, seq, period_ns);
            let payload = match source_next(&mut source, FrameRequest { seq, t_ns }) {
                Ok(Some(p)) => p,
                Ok(None) => break,
                Err(f) => return fail(Role::Source, source.name(), Some(seq), &f, &acc),
            };
            acc.counters.produced += 1;
            let frame = Stamped {
                seq,
                capture_ns: clock.now_ns(),
                stages: Default::default(),
                payload,
            };
            seq += 1;
            macro_rules! stage {
                ($stage:expr, $role:expr, $frame:expr) => {
                    match step(
                        &mut $stage,
                        $role.stage_index().unwrap_or(0),
                        $frame,
                        &clock,
                    ) {
                        StepOut::Out(x) => x,
                        StepOut::Filtered(meta) => {
                            acc.record(meta, None, Fate::Filtered($role));
                            continue;
                        }
                        StepOut::Failed(meta, f) => match policies.get($role) {
                            FailurePolicy::Skip => {
                                acc.record(meta, None, Fate::Skipped($role));
                                continue;
                            }
                            FailurePolicy::Abort => {
                                return fail($role, $stage.name(), Some(meta.seq), &f, &acc)
                            }
                        },
                    }
                };
            }
            let d = stage!(detect, Role::Detect, frame);
            let e = stage!(estimate, Role::Estimate, d);
            let c = stage!(control, Role::Control, e);
            let meta = c.meta();
            let sink_ns = clock.now_ns();
            let fb = c.clone();
            if let Err(f) = sink_consume(&mut sink, c) {
                return fail(Role::Sink, sink.name(), Some(meta.seq), &f, &acc);
            }
            acc.record(meta, Some(sink_ns), Fate::Completed);
            source.feedback(fb);
        }
        let summaries = [detect.summary(), estimate.summary(), control.summary()];
        Ok(RunOutput {
            sink,
            summary: acc.finish(summaries),
        })
    }

    /// Run on threads (one per source and stage; the sink runs on the calling thread) in
    /// the configured [`Mode`]. Returns when the source ends (or `max_frames` is reached)
    /// and every frame has reached its fate, or, after a failure under
    /// [`FailurePolicy::Abort`], within `shutdown_grace` of the failure, with an error naming
    /// the stage.
    pub fn run(self) -> Result<RunOutput<K>, PipelineError> {
        self.config.validate()?;
        let Pipeline {
            source,
            detect,
            estimate,
            control,
            mut sink,
            config,
        } = self;
        let lockstep = matches!(config.mode, Mode::Lockstep { .. });
        // The source waits for frames' fates in lockstep (one in flight) and paced runs
        // (it makes the next frame once the pipeline is idle).
        let tokens = !matches!(config.mode, Mode::FlatOut);
        let shared = Arc::new(Shared {
            clock: if lockstep {
                PipelineClock::Sim(SimClock::new())
            } else {
                PipelineClock::Wall(MonotonicClock::new())
            },
            stop: AtomicBool::new(false),
            produced: AtomicU64::new(0),
            late: AtomicU64::new(0),
            busy_ewma_ns: Default::default(),
        });
        let (shutdown_tx, shutdown_rx) = bounded::<()>(0);
        let (event_tx, event_rx) = unbounded::<Event>();
        let (exit_tx, exit_rx) = unbounded::<Role>();
        let (fb_tx, fb_rx) = unbounded::<Stamped<C::Out>>();
        let (token_tx, token_rx) = unbounded::<()>();
        let cap = config.queue_capacity;
        let (to_detect, detect_rx) = frame_queue(cap, config.overflow, shutdown_rx.clone());
        let (to_estimate, estimate_rx) = frame_queue(cap, config.overflow, shutdown_rx.clone());
        let (to_control, control_rx) = frame_queue(cap, config.overflow, shutdown_rx.clone());
        let (to_sink, sink_rx) = frame_queue(cap, config.overflow, shutdown_rx.clone());

        // Wake-ahead hints from the source to each stage: (predicted arrival, late slack),
        // pipeline clock ns; latest-wins.
        // Only paced runs idle between frames; flat-out stages are never idle for long, and
        // on a 2-core machine spinning there only steals CPU from the working stages.
        let wake = match config.mode {
            Mode::Paced { .. } => config.wake_ahead,
            Mode::Lockstep { .. } | Mode::FlatOut => None,
        };
        let (prime_detect, prime_detect_rx) =
            frame_queue::<Prime>(1, Overflow::LatestWins, shutdown_rx.clone());
        let (prime_estimate, prime_estimate_rx) =
            frame_queue::<Prime>(1, Overflow::LatestWins, shutdown_rx.clone());
        let (prime_control, prime_control_rx) =
            frame_queue::<Prime>(1, Overflow::LatestWins, shutdown_rx.clone());

        let ctx = |role: Role| WorkerCtx {
            role,
            shared: shared.clone(),
            events: event_tx.clone(),
            shutdown: shutdown_rx.clone(),
            exit: exit_tx.clone(),
            policy: config.on_failure.get(role),
            wake,
        };
        let cpus = match config.mode {
            Mode::Paced { .. } if config.pin_threads => thread_cpus(),
            _ => None,
        };
        let cpu = |i: usize| cpus.map(|c| c[i]);
        let mut handles: Vec<(Role, thread::JoinHandle<()>)> = Vec::with_capacity(4);
        let spawned = (|| -> std::io::Result<()> {
            let c = ctx(Role::Source);
            let (mode, max) = (config.mode, config.max_frames);
            handles.push((
                Role::Source,
                spawn(Role::Source, cpu(0), move || {
                    let io = SourceIo {
                        tx: to_detect,
                        prime_detect,
                        prime_estimate,
                        fb_rx,
                        token_rx,
                    };
                    source_worker(source, io, c, mode, max)
                })?,
            ));
            let c = ctx(Role::Detect);
            handles.push((
                Role::Detect,
                spawn(Role::Detect, cpu(1), move || {
                    let io = StageIo {
                        rx: detect_rx,
                        prime_rx: prime_detect_rx,
                        tx: to_estimate,
                        next: Role::Estimate,
                        prime_after_next: Some(prime_control),
                    };
                    stage_worker(detect, io, c)
                })?,
            ));
            let c = ctx(Role::Estimate);
            handles.push((
                Role::Estimate,
                spawn(Role::Estimate, cpu(2), move || {
                    let io = StageIo {
                        rx: estimate_rx,
                        prime_rx: prime_estimate_rx,
                        tx: to_control,
                        next: Role::Control,
                        prime_after_next: None,
                    };
                    stage_worker(estimate, io, c)
                })?,
            ));
            let c = ctx(Role::Control);
            handles.push((
                Role::Control,
                spawn(Role::Control, cpu(3), move || {
                    let io = StageIo {
                        rx: control_rx,
                        prime_rx: prime_control_rx,
                        tx: to_sink,
                        next: Role::Sink,
                        prime_after_next: None,
                    };
                    stage_worker(control, io, c)
                })?,
            ));
            Ok(())
        })();
        drop(event_tx);
        drop(exit_tx);
        if let Err(e) = spawned {
            shared.stop.store(true, Ordering::SeqCst);
            drop(shutdown_tx);
            return Err(PipelineError::Spawn(e));
        }

        let mut acc = Accounting::new(config.warmup_frames);
        let mut summaries = [StageSummary::default(); NUM_STAGES];
        let mut failure: Option<(Role, &'static str, Option<u64>, Failure)> = None;
        let mut out = sink_rx;
        let mut events = event_rx;
        let (mut out_open, mut events_open) = (true, true);
        while out_open || events_open {
            select! {
                recv(out) -> m => match m {
                    Ok(cmd) => {
                        let sink_ns = shared.clock.now_ns();
                        let meta = cmd.meta();
                        let fb = cmd.clone();
                        if let Err(f) = sink_consume(&mut sink, cmd) {
                            failure = Some((Role::Sink, sink.name(), Some(meta.seq), f));
                            break;
                        }
                        acc.record(meta, Some(sink_ns), Fate::Completed);
                        let _ = fb_tx.send(fb);
                        if tokens {
                            let _ = token_tx.send(());
                        }
                    }
                    Err(_) => {
                        out_open = false;
                        out = crossbeam_channel::never();
                    }
                },
                recv(events) -> ev => match ev {
                    Ok(Event::Fate { meta, fate }) => {
                        acc.record(meta, None, fate);
                        if tokens {
                            let _ = token_tx.send(());
                        }
                    }
                    Ok(Event::Summary { role, summary }) => {
                        if let Some(i) = role.stage_index() {
                            summaries[i] = summary;
                        }
                    }
                    Ok(Event::Failed { role, name, seq, failure: f }) => {
                        failure = Some((role, name, seq, f));
                        break;
                    }
                    Err(_) => {
                        events_open = false;
                        events = crossbeam_channel::never();
                    }
                },
            }
        }
        acc.counters.produced = shared.produced.load(Ordering::SeqCst);
        acc.counters.source_late = shared.late.load(Ordering::SeqCst);

        if let Some((role, name, seq, f)) = failure {
            // Abort: raise the flag, wake every blocked thread, wait up to the grace period.
            shared.stop.store(true, Ordering::SeqCst);
            drop(shutdown_tx);
            let deadline = Instant::now() + config.shutdown_grace;
            let mut exited: Vec<Role> = Vec::new();
            while exited.len() < handles.len() {
                match exit_rx.recv_deadline(deadline) {
                    Ok(r) => exited.push(r),
                    Err(_) => break,
                }
            }
            let mut stuck = Vec::new();
            for (r, h) in handles {
                if exited.contains(&r) {
                    let _ = h.join();
                } else {
                    stuck.push(r); // detached: it exits on its own once `process` returns
                }
            }
            let mut err = stage_error(role, name, seq, &f, acc.counters);
            if let PipelineError::Stage(sf) = &mut err {
                sf.stuck = stuck;
            }
            return Err(err);
        }

        drop(shutdown_tx);
        for (_, h) in handles {
            let _ = h.join();
        }
        Ok(RunOutput {
            sink,
            summary: acc.finish(summaries),
        })
    }
}

// ---------------------------------------------------------------------------------------
// Threads.

struct Shared {
    clock: PipelineClock,
    stop: AtomicBool,
    produced: AtomicU64,
    late: AtomicU64,
    /// Running mean busy time of detect, estimate, control (for wake-ahead), ns.
    busy_ewma_ns: [AtomicU64; NUM_STAGES],
}

enum Event {
    /// A frame that will produce no command (dropped, skipped, filtered).
    Fate {
        meta: FrameMeta,
        fate: Fate,
    },
    Failed {
        role: Role,
        name: &'static str,
        seq: Option<u64>,
        failure: Failure,
    },
    Summary {
        role: Role,
        summary: StageSummary,
    },
}

struct WorkerCtx {
    role: Role,
    shared: Arc<Shared>,
    events: Sender<Event>,
    shutdown: Receiver<()>,
    exit: Sender<Role>,
    policy: FailurePolicy,
    wake: Option<Duration>,
}

impl WorkerCtx {
    fn stopped(&self) -> bool {
        self.shared.stop.load(Ordering::Relaxed)
    }

    fn report_drops<T>(&self, dropped: Vec<Stamped<T>>, at: Role) {
        for d in dropped {
            let _ = self.events.send(Event::Fate {
                meta: d.meta(),
                fate: Fate::Dropped(at),
            });
        }
    }

    /// Wake-ahead hint: the frame leaving stage `upstream` now should reach the stage
    /// behind `p` after `upstream`'s running mean busy time.
    /// Whether a hint was sent (paced runs with wake-ahead).
    fn send_prime(&self, p: &FrameSender<Prime>, upstream: usize) -> bool {
        let (Some(lead), PipelineClock::Wall(wall)) = (self.wake, &self.shared.clock) else {
            return false;
        };
        let busy = self.shared.busy_ewma_ns[upstream].load(Ordering::Relaxed);
        let _ = p.send(Prime {
            t_pred_ns: wall.now_ns().saturating_add(busy),
            late_ns: duration_ns(lead).saturating_add((busy / 4).min(MAX_EXTRA_SPIN_NS)),
        });
        true
    }

    fn fail(&self, name: &'static str, seq: Option<u64>, failure: Failure) {
        let _ = self.events.send(Event::Failed {
            role: self.role,
            name,
            seq,
            failure,
        });
    }
}

/// Tells the coordinator a thread has exited, and reports a panic that escaped the
/// per-frame `catch_unwind` (a bug in the runner itself) as a failure of that role.
struct ExitGuard<'a> {
    ctx: &'a WorkerCtx,
    name: &'static str,
}

impl Drop for ExitGuard<'_> {
    fn drop(&mut self) {
        if thread::panicking() {
            self.ctx.fail(
                self.name,
                None,
                Failure::Panic("pipeline worker thread panicked".into()),
            );
        }
        let _ = self.ctx.exit.send(self.ctx.role);
    }
}

fn spawn<F: FnOnce() + Send + 'static>(
    role: Role,
    cpu: Option<core_affinity::CoreId>,
    f: F,
) -> std::io::Result<thread::JoinHandle<()>> {
    thread::Builder::new()
        .name(format!("tagloop-{role}"))
        .spawn(move || {
            if let Some(c) = cpu {
                // Best effort: an unpinned thread still works, only with noisier hand-offs.
                core_affinity::set_for_current(c);
            }
            f()
        })
}

/// CPUs for the source, detect, estimate and control threads when pinning, or `None` with
/// fewer than two CPUs. With four or more each gets its own. With two, the wake-ahead
/// chain never has more than two threads busy at once, and this layout keeps each pair on
/// different CPUs: at a release the source (pacing) and the detector (spinning); during
/// detection the detector and the estimator (spinning); during estimation the estimator
/// and the controller (woken when the detector finished).
pub fn thread_cpus() -> Option<[core_affinity::CoreId; 4]> {
    let ids = core_affinity::get_core_ids()?;
    match ids.len() {
        0 | 1 => None,
        2 | 3 => Some([ids[0], ids[1], ids[0], ids[1]]),
        _ => Some([ids[0], ids[1], ids[2], ids[3]]),
    }
}

struct StageIo<I, O> {
    rx: Receiver<I>,
    prime_rx: Receiver<Prime>,
    tx: FrameSender<O>,
    next: Role,
    /// Wake-ahead hint sender of the stage after the next one (detect -> control).
    prime_after_next: Option<FrameSender<Prime>>,
}

struct SourceIo<O, Fb> {
    tx: FrameSender<O>,
    /// Wake-ahead hints to detect (ahead of the release) and estimate (at the release).
    prime_detect: FrameSender<Prime>,
    prime_estimate: FrameSender<Prime>,
    fb_rx: Receiver<Fb>,
    /// One token per frame whose fate is known (lockstep and paced runs).
    token_rx: Receiver<()>,
}

/// Running mean of a duration, ns (exponential, weight 1/8 on the newest sample).
#[derive(Default)]
struct Ewma(Option<f64>);

impl Ewma {
    fn add(&mut self, ns: u64) {
        let x = ns as f64;
        self.0 = Some(match self.0 {
            None => x,
            Some(m) => m + (x - m) / 8.0,
        });
    }
    fn ns(&self) -> u64 {
        self.0.unwrap_or(0.0) as u64
    }
}

enum Waited<T> {
    Frame(T),
    /// Input closed or shutdown.
    Closed,
}

/// Wait for the next input frame, using wake-ahead hints when enabled.
/// Wake-ahead hint: predicted arrival time of the next frame and how long after it to keep
/// spinning, pipeline clock ns.
#[derive(Debug, Clone, Copy)]
struct Prime {
    t_pred_ns: u64,
    late_ns: u64,
}

fn wait_input<T>(
    rx: &Receiver<T>,
    prime_rx: &mut Receiver<Prime>,
    ctx: &WorkerCtx,
    warm: &mut dyn FnMut(),
) -> Waited<T> {
    loop {
        select! {
            recv(rx) -> m => return match m {
                Ok(f) => Waited::Frame(f),
                Err(_) => Waited::Closed,
            },
            recv(*prime_rx) -> p => match p {
                Ok(p) => {
                    if let (Some(lead), PipelineClock::Wall(wall)) = (ctx.wake, &ctx.shared.clock) {
                        if let Some(w) = spin_for(rx, wall, p, lead, &ctx.shared.stop, warm) {
                            return w;
                        }
                    }
                }
                Err(_) => *prime_rx = crossbeam_channel::never(),
            },
            recv(ctx.shutdown) -> _ => return Waited::Closed,
        }
    }
}

/// Block on `rx` until `lead` before the predicted arrival, then spin until the frame
/// arrives or `late_ns` after the prediction. `None` = not arrived in the window.
fn spin_for<T>(
    rx: &Receiver<T>,
    wall: &MonotonicClock,
    prime: Prime,
    lead: Duration,
    stop: &AtomicBool,
    warm: &mut dyn FnMut(),
) -> Option<Waited<T>> {
    let lead_ns = duration_ns(lead);
    let t_pred_ns = prime.t_pred_ns;
    let wake_at = t_pred_ns.saturating_sub(lead_ns);
    // Warm up at once (the hint comes well before the frame), unless the frame is already
    // here: then it must not wait.
    if rx.is_empty() {
        warm();
    }
    // Blocking part, in chunks so that a shutdown is seen.
    const CHUNK_NS: u64 = 20_000_000;
    loop {
        let now = wall.now_ns();
        if now >= wake_at || stop.load(Ordering::Relaxed) {
            break;
        }
        match rx.recv_timeout(Duration::from_nanos((wake_at - now).min(CHUNK_NS))) {
            Ok(f) => return Some(Waited::Frame(f)),
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => return Some(Waited::Closed),
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
        }
    }
    let give_up = t_pred_ns.max(wall.now_ns()).saturating_add(prime.late_ns);
    let mut spins = 0u32;
    loop {
        match rx.try_recv() {
            Ok(f) => return Some(Waited::Frame(f)),
            Err(crossbeam_channel::TryRecvError::Disconnected) => return Some(Waited::Closed),
            Err(crossbeam_channel::TryRecvError::Empty) => {}
        }
        if wall.now_ns() >= give_up || stop.load(Ordering::Relaxed) {
            return None;
        }
        spins = spins.wrapping_add(1);
        if spins.is_multiple_of(SPINS_PER_YIELD) {
            thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Cap on the upstream-dependent part of the wake-ahead spin window: a slow or erratic
/// upstream stage must not make the next stage spin for long.
const MAX_EXTRA_SPIN_NS: u64 = 2_000_000;

/// Spin iterations between `yield_now` calls while waiting for a predicted frame.
const SPINS_PER_YIELD: u32 = 32;

fn duration_ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

fn stage_worker<S: Stage>(
    mut stage: S,
    io: StageIo<Stamped<S::In>, Stamped<S::Out>>,
    ctx: WorkerCtx,
) {
    let _guard = ExitGuard {
        ctx: &ctx,
        name: stage.name(),
    };
    let StageIo {
        rx,
        mut prime_rx,
        tx,
        next,
        prime_after_next,
    } = io;
    let role = ctx.role;
    let idx = role.stage_index().unwrap_or(0);
    let mut busy = Ewma::default();
    loop {
        let frame = match wait_input(&rx, &mut prime_rx, &ctx, &mut || stage.warm()) {
            Waited::Frame(f) => f,
            Waited::Closed => break,
        };
        if ctx.stopped() {
            break;
        }
        let out = step(&mut stage, idx, frame, &ctx.shared.clock);
        match out {
            StepOut::Out(out) => {
                busy.add(out.stages[idx].busy_ns());
                ctx.shared.busy_ewma_ns[idx].store(busy.ns(), Ordering::Relaxed);
                match tx.send(out) {
                    SendOutcome::Sent { dropped } => ctx.report_drops(dropped, next),
                    SendOutcome::Closed(_) => break,
                }
                // The stage after next can start warming now: this thread's core is free
                // and the next stage is already spinning on the other one.
                if let Some(p) = &prime_after_next {
                    if ctx.send_prime(p, idx + 1) {
                        // Pinned, the woken stage shares this CPU: let it run now rather
                        // than after this thread has gone back to waiting.
                        thread::yield_now();
                    }
                }
            }
            StepOut::Filtered(meta) => {
                let _ = ctx.events.send(Event::Fate {
                    meta,
                    fate: Fate::Filtered(role),
                });
            }
            StepOut::Failed(meta, f) => match ctx.policy {
                FailurePolicy::Skip => {
                    let _ = ctx.events.send(Event::Fate {
                        meta,
                        fate: Fate::Skipped(role),
                    });
                }
                FailurePolicy::Abort => {
                    ctx.fail(stage.name(), Some(meta.seq), f);
                    break;
                }
            },
        }
    }
    let _ = ctx.events.send(Event::Summary {
        role,
        summary: stage.summary(),
    });
}

fn source_worker<Src: Source>(
    mut src: Src,
    io: SourceIo<Stamped<Src::Out>, Stamped<Src::Feedback>>,
    ctx: WorkerCtx,
    mode: Mode,
    max_frames: Option<u64>,
) {
    let _guard = ExitGuard {
        ctx: &ctx,
        name: src.name(),
    };
    let SourceIo {
        tx,
        prime_detect,
        prime_estimate,
        fb_rx,
        token_rx,
    } = io;
    let clock = &ctx.shared.clock;
    let t0 = clock.now_ns();
    let mut seq = 0u64;
    // Frames whose fate the coordinator has confirmed (tokens), and the source's own
    // running mean time to make a frame.
    let mut resolved = 0u64;
    let mut make = Ewma::default();
    while max_frames.is_none_or(|m| seq < m) && !ctx.stopped() {
        match (mode, clock) {
            (Mode::Lockstep { .. }, _) if seq > 0 => {
                // Wait until the previous frame's fate is known.
                select! {
                    recv(token_rx) -> t => if t.is_err() { break },
                    recv(ctx.shutdown) -> _ => break,
                }
            }
            (Mode::Paced { rate_hz }, PipelineClock::Wall(wall)) if seq > 0 => {
                // Make the next frame only once the previous ones are through (or when it
                // must be started to be ready in time): a software camera's CPU time is not
                // a robot's cost, and rendering on the 2 cores while a frame is processed
                // would slow the stages being measured.
                let release = t0.saturating_add(paced_offset_ns(seq, rate_hz));
                let budget = make
                    .ns()
                    .saturating_mul(2)
                    .saturating_add(PREPARE_MARGIN_NS);
                let latest_start = release.saturating_sub(budget);
                while resolved < seq {
                    let now = wall.now_ns();
                    if now >= latest_start {
                        break;
                    }
                    select! {
                        recv(token_rx) -> t => match t {
                            Ok(()) => resolved += 1,
                            Err(_) => break,
                        },
                        recv(ctx.shutdown) -> _ => break,
                        default(Duration::from_nanos(latest_start - now)) => break,
                    }
                }
            }
            _ => {}
        }
        while let Ok(fb) = fb_rx.try_recv() {
            src.feedback(fb);
        }
        let t_ns = match mode {
            Mode::Lockstep { period_ns } => lockstep_time(clock, seq, period_ns),
            Mode::Paced { rate_hz } => t0.saturating_add(paced_offset_ns(seq, rate_hz)),
            Mode::FlatOut => clock.now_ns(),
        };
        let t_make = clock.now_ns();
        let payload = match source_next(&mut src, FrameRequest { seq, t_ns }) {
            Ok(Some(p)) => p,
            Ok(None) => break,
            Err(f) => {
                ctx.fail(src.name(), Some(seq), f);
                break;
            }
        };
        make.add(clock.now_ns().saturating_sub(t_make));
        if let (Mode::Paced { .. }, PipelineClock::Wall(wall)) = (mode, clock) {
            // A late frame goes out at once (sleeping until a past time returns at once).
            if wall.now_ns() > t_ns {
                ctx.shared.late.fetch_add(1, Ordering::Relaxed);
            }
            if let Some(lead_ns) = ctx.wake.map(duration_ns) {
                if !wall.sleep_until_ns(t_ns.saturating_sub(lead_ns), &ctx.shared.stop) {
                    break;
                }
                let _ = prime_detect.send(Prime {
                    t_pred_ns: t_ns.max(wall.now_ns()),
                    late_ns: lead_ns,
                });
            }
            if !wall.sleep_until_ns(t_ns, &ctx.shared.stop) {
                break;
            }
        }
        let frame = Stamped {
            seq,
            capture_ns: clock.now_ns(),
            stages: Default::default(),
            payload,
        };
        ctx.shared.produced.fetch_add(1, Ordering::SeqCst);
        seq += 1;
        match tx.send(frame) {
            SendOutcome::Sent { dropped } => ctx.report_drops(dropped, Role::Detect),
            SendOutcome::Closed(_) => break,
        }
        // The estimator warms up while the detector works on this frame.
        let _ = ctx.send_prime(&prime_estimate, super::stage::DETECT);
    }
}

/// Paced mode: slack added to twice the source's mean frame-making time when deciding how
/// late the next frame may be started (covers the release spin-sleep window).
const PREPARE_MARGIN_NS: u64 = 2_000_000;

/// Release offset of frame `seq` at `rate_hz`, ns (computed from `seq`, so no drift
/// accumulates).
fn paced_offset_ns(seq: u64, rate_hz: f64) -> u64 {
    (seq as f64 * 1e9 / rate_hz).round() as u64
}

/// Lockstep capture time of frame `seq`: `seq * period`, or now if the simulated stage costs
/// already ran past it. Sets the simulated clock.
fn lockstep_time(clock: &PipelineClock, seq: u64, period_ns: u64) -> u64 {
    if let PipelineClock::Sim(c) = clock {
        c.advance_to(seq.saturating_mul(period_ns));
    }
    clock.now_ns()
}
