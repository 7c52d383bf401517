//! Messages ([`Stamped`]), stage roles, the stage traits and closure adapters.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::marker::PhantomData;

/// Number of processing stages between source and sink (detect, estimate, control).
pub const NUM_STAGES: usize = 3;
/// Index of the detector's stamp in [`Stamped::stages`].
pub const DETECT: usize = 0;
/// Index of the estimator's stamp in [`Stamped::stages`].
pub const ESTIMATE: usize = 1;
/// Index of the controller's stamp in [`Stamped::stages`].
pub const CONTROL: usize = 2;

/// Where a stage sits in the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// The frame source (camera, recording).
    Source,
    /// The tag detector.
    Detect,
    /// The state estimator.
    Estimate,
    /// The controller.
    Control,
    /// The command sink at the end of the pipeline.
    Sink,
}

impl Role {
    /// The three processing stages, in stamp-index order.
    pub const STAGES: [Role; NUM_STAGES] = [Role::Detect, Role::Estimate, Role::Control];

    /// Lower-case name (`"detect"`, ...), as in reports and the serde form.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Source => "source",
            Role::Detect => "detect",
            Role::Estimate => "estimate",
            Role::Control => "control",
            Role::Sink => "sink",
        }
    }

    /// Index into [`Stamped::stages`] for the processing stages.
    pub(crate) fn stage_index(self) -> Option<usize> {
        match self {
            Role::Detect => Some(DETECT),
            Role::Estimate => Some(ESTIMATE),
            Role::Control => Some(CONTROL),
            Role::Source | Role::Sink => None,
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// When a stage touched a frame, on the pipeline clock (ns). Zero = not reached.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageStamp {
    /// When the stage started processing the frame, pipeline clock, ns.
    pub enter_ns: u64,
    /// When the stage finished it (simulated cost included), pipeline clock, ns.
    pub leave_ns: u64,
}

impl StageStamp {
    /// Processing time, ns.
    pub fn busy_ns(&self) -> u64 {
        self.leave_ns.saturating_sub(self.enter_ns)
    }
}

/// The timing header of a frame, without its payload.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameMeta {
    /// Frame number from the source, 0, 1, 2, ...
    pub seq: u64,
    /// When the frame became available (released by the source), pipeline clock, ns.
    pub capture_ns: u64,
    /// Enter/leave times of detect, estimate, control (indices [`DETECT`], [`ESTIMATE`],
    /// [`CONTROL`]).
    pub stages: [StageStamp; NUM_STAGES],
}

/// A message between stages: a payload with its frame number and timestamps, all from the
/// one pipeline clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Stamped<T> {
    /// Frame number from the source, 0, 1, 2, ...
    pub seq: u64,
    /// When the frame became available (released by the source), pipeline clock, ns.
    pub capture_ns: u64,
    /// Enter/leave times of detect, estimate, control (indices [`DETECT`], [`ESTIMATE`],
    /// [`CONTROL`]).
    pub stages: [StageStamp; NUM_STAGES],
    /// The message itself (image, detection, estimate, command).
    pub payload: T,
}

impl<T> Stamped<T> {
    /// The timing header, without the payload.
    pub fn meta(&self) -> FrameMeta {
        FrameMeta {
            seq: self.seq,
            capture_ns: self.capture_ns,
            stages: self.stages,
        }
    }

    /// Same header, new payload.
    pub(crate) fn with_payload<U>(meta: FrameMeta, payload: U) -> Stamped<U> {
        Stamped {
            seq: meta.seq,
            capture_ns: meta.capture_ns,
            stages: meta.stages,
            payload,
        }
    }
}

/// A stage's failure on one frame (a detector error, a singular matrix, ...).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct StageError {
    /// What went wrong.
    pub message: String,
}

impl StageError {
    /// An error with `message` as its text.
    pub fn new(message: impl fmt::Display) -> Self {
        Self {
            message: message.to_string(),
        }
    }
}

impl From<anyhow::Error> for StageError {
    fn from(e: anyhow::Error) -> Self {
        Self::new(format!("{e:#}"))
    }
}

/// What a stage reports once the run ends (pulled into the [`super::LatencyReport`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageSummary {
    /// Fraction of ROI searches that found the tag (a detector using ROI tracking fills it).
    pub roi_hit_rate: Option<f64>,
}

/// A processing stage (detector, estimator, controller): runs on its own thread.
pub trait Stage: Send + 'static {
    /// What the stage takes.
    type In: Send + 'static;
    /// What the stage hands on.
    type Out: Send + 'static;

    /// Short name used in error messages and reports (e.g. `"apriltag"`).
    fn name(&self) -> &'static str;

    /// Process one frame. `Ok(None)` consumes the frame without output (counted as
    /// `filtered`); `Err` is handled by the stage's [`super::FailurePolicy`].
    fn process(&mut self, frame: Stamped<Self::In>) -> Result<Option<Self::Out>, StageError>;

    /// Called in paced runs when a wake-ahead hint says this stage's next frame is due,
    /// before the stage spins for it: a place to bring the hot path's code and data back
    /// into the caches (on the 2-core VM here a stage that slept 33 ms ran its first frame
    /// ~10x slower than warm). Must not change what `process` will compute. Default: nothing.
    fn warm(&mut self) {}

    /// Simulated processing time charged to the simulated clock in lockstep runs (ignored on
    /// the wall clock). Called right after `process`.
    fn sim_cost_ns(&self) -> u64 {
        0
    }

    /// End-of-run summary (e.g. ROI hit rate).
    fn summary(&self) -> StageSummary {
        StageSummary::default()
    }
}

/// A frame request handed to the source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRequest {
    /// Number of the frame requested, 0, 1, 2, ...
    pub seq: u64,
    /// Intended capture time on the pipeline clock: the simulated time in lockstep, the
    /// scheduled release time when paced, the current time when flat-out.
    pub t_ns: u64,
}

/// The camera end of the pipeline (renderer, recorded sequence, image directory).
pub trait Source: Send + 'static {
    /// What the source produces.
    type Out: Send + 'static;
    /// The command type coming back from the controller (closed loop); commands are handed
    /// to [`Source::feedback`] before the next frame is requested.
    type Feedback: Send + 'static;

    /// Short name used in error messages and reports (e.g. `"render"`).
    fn name(&self) -> &'static str;

    /// Produce the next frame, or `Ok(None)` at the end of the stream. Errors and panics end
    /// the run (the source has no skip policy).
    fn next_frame(&mut self, req: FrameRequest) -> Result<Option<Self::Out>, StageError>;

    /// A control command that left the pipeline. In lockstep mode the command for frame `k`
    /// arrives before frame `k + 1` is requested; otherwise whenever it arrives.
    fn feedback(&mut self, _cmd: Stamped<Self::Feedback>) {}
}

/// The command end of the pipeline: runs on the thread that called `run`.
pub trait Sink {
    /// The command type taken.
    type In;
    /// Short name used in error messages and reports.
    fn name(&self) -> &'static str;
    /// Take one control command. An error ends the run.
    fn consume(&mut self, cmd: Stamped<Self::In>) -> Result<(), StageError>;
}

/// A [`Stage`] from a closure.
pub struct FnStage<I, O, F> {
    name: &'static str,
    f: F,
    sim_cost_ns: u64,
    _types: PhantomData<fn(I) -> O>,
}

/// Wrap a closure `FnMut(Stamped<I>) -> Result<Option<O>, StageError>` as a [`Stage`].
pub fn stage_fn<I, O, F>(name: &'static str, f: F) -> FnStage<I, O, F>
where
    F: FnMut(Stamped<I>) -> Result<Option<O>, StageError> + Send + 'static,
{
    FnStage {
        name,
        f,
        sim_cost_ns: 0,
        _types: PhantomData,
    }
}

impl<I, O, F> FnStage<I, O, F> {
    /// Charge a fixed simulated cost per frame in lockstep runs.
    pub fn with_sim_cost_ns(mut self, ns: u64) -> Self {
        self.sim_cost_ns = ns;
        self
    }
}

impl<I, O, F> Stage for FnStage<I, O, F>
where
    I: Send + 'static,
    O: Send + 'static,
    F: FnMut(Stamped<I>) -> Result<Option<O>, StageError> + Send + 'static,
{
    type In = I;
    type Out = O;
    fn name(&self) -> &'static str {
        self.name
    }
    fn process(&mut self, frame: Stamped<I>) -> Result<Option<O>, StageError> {
        (self.f)(frame)
    }
    fn sim_cost_ns(&self) -> u64 {
        self.sim_cost_ns
    }
}

/// A [`Source`] from a closure `FnMut(FrameRequest) -> Result<Option<T>, StageError>`; it
/// ignores feedback of type `Fb`.
pub struct FnSource<T, Fb, F> {
    name: &'static str,
    f: F,
    _types: PhantomData<fn(Fb) -> T>,
}

/// Wrap a closure `FnMut(FrameRequest) -> Result<Option<T>, StageError>` as a [`Source`].
pub fn source_fn<T, Fb, F>(name: &'static str, f: F) -> FnSource<T, Fb, F>
where
    F: FnMut(FrameRequest) -> Result<Option<T>, StageError> + Send + 'static,
{
    FnSource {
        name,
        f,
        _types: PhantomData,
    }
}

impl<T, Fb, F> Source for FnSource<T, Fb, F>
where
    T: Send + 'static,
    Fb: Send + 'static,
    F: FnMut(FrameRequest) -> Result<Option<T>, StageError> + Send + 'static,
{
    type Out = T;
    type Feedback = Fb;
    fn name(&self) -> &'static str {
        self.name
    }
    fn next_frame(&mut self, req: FrameRequest) -> Result<Option<T>, StageError> {
        (self.f)(req)
    }
}

/// A [`Sink`] from a closure.
pub struct FnSink<T, F> {
    name: &'static str,
    f: F,
    _types: PhantomData<fn(T)>,
}

/// Wrap a closure `FnMut(Stamped<T>) -> Result<(), StageError>` as a [`Sink`].
pub fn sink_fn<T, F>(name: &'static str, f: F) -> FnSink<T, F>
where
    F: FnMut(Stamped<T>) -> Result<(), StageError>,
{
    FnSink {
        name,
        f,
        _types: PhantomData,
    }
}

impl<T, F> Sink for FnSink<T, F>
where
    F: FnMut(Stamped<T>) -> Result<(), StageError>,
{
    type In = T;
    fn name(&self) -> &'static str {
        self.name
    }
    fn consume(&mut self, cmd: Stamped<T>) -> Result<(), StageError> {
        (self.f)(cmd)
    }
}

/// A sink that keeps every command (tests, lockstep replays).
#[derive(Debug)]
pub struct CollectSink<T> {
    /// The commands consumed, in arrival order.
    pub items: Vec<Stamped<T>>,
}

impl<T> Default for CollectSink<T> {
    fn default() -> Self {
        Self { items: Vec::new() }
    }
}

impl<T> Sink for CollectSink<T> {
    type In = T;
    fn name(&self) -> &'static str {
        "collect"
    }
    fn consume(&mut self, cmd: Stamped<T>) -> Result<(), StageError> {
        self.items.push(cmd);
        Ok(())
    }
}

/// A sink that discards commands (benchmarks).
#[derive(Debug)]
pub struct NullSink<T>(PhantomData<fn(T)>);

impl<T> Default for NullSink<T> {
    fn default() -> Self {
        Self(PhantomData)
    }
}

impl<T> Sink for NullSink<T> {
    type In = T;
    fn name(&self) -> &'static str {
        "null"
    }
    fn consume(&mut self, _cmd: Stamped<T>) -> Result<(), StageError> {
        Ok(())
    }
}

impl<I, O, F> fmt::Debug for FnStage<I, O, F> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FnStage").field("name", &self.name).finish()
    }
}

impl<T, Fb, F> fmt::Debug for FnSource<T, Fb, F> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FnSource")
            .field("name", &self.name)
            .finish()
    }
}

impl<T, F> fmt::Debug for FnSink<T, F> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FnSink").field("name", &self.name).finish()
    }
}
