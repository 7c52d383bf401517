//! How a pipeline runs: the release [`Mode`], what a stage failure does
//! ([`FailurePolicy`]), and the whole [`PipelineConfig`] with its validation.

use super::*;

/// How frames are released.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// One frame in flight at a time on a simulated clock: frame `k` is captured at
    /// `k * period_ns` (or later, if the stages' simulated costs ran past it) and the next
    /// frame is requested only after frame `k`'s command (or its skip) reached the sink.
    /// Deterministic: same inputs, same outputs and stamps.
    Lockstep {
        /// Frame period on the simulated clock, ns (> 0).
        period_ns: u64,
    },
    /// The source releases frame `k` at `t0 + k / rate_hz` wall-clock time (spin-sleep),
    /// like a camera: a latency measurement as a robot sees it.
    Paced {
        /// Release rate, Hz (> 0).
        rate_hz: f64,
    },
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
    /// What a detector failure does.
    pub detect: FailurePolicy,
    /// What an estimator failure does.
    pub estimate: FailurePolicy,
    /// What a controller failure does.
    pub control: FailurePolicy,
}

impl FailurePolicies {
    /// The same policy `p` for every stage.
    pub fn all(p: FailurePolicy) -> Self {
        Self {
            detect: p,
            estimate: p,
            control: p,
        }
    }

    /// The policy of `role`'s stage (`Abort` for the source and the sink, which cannot skip).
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
    /// How frames are released.
    pub mode: Mode,
    /// Capacity of each inter-stage queue (at least 1).
    pub queue_capacity: usize,
    /// What a full queue does.
    pub overflow: Overflow,
    /// Stop after this many frames (the source may end earlier).
    pub max_frames: Option<u64>,
    /// What each stage's failure does to the run.
    pub on_failure: FailurePolicies,
    /// After an abort, how long to wait for threads to exit before leaving the stragglers
    /// detached (a stage stuck inside `process` cannot be interrupted).
    pub shutdown_grace: Duration,
    /// Wake-ahead (paced mode only). Handing a frame to a thread blocked on its queue costs
    /// the sender a wake-up system call and the receiver its scheduling latency (together
    /// 10-40 us per hop on a 2-core VM). With wake-ahead, the source, this long before each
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
    /// `mode` with the defaults: queues of 1, latest-wins, no frame limit, abort on failure,
    /// 500 ms shutdown grace, [`DEFAULT_WAKE_AHEAD`], no pinning, no warm-up frames.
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

    /// Stop after `n` frames.
    pub fn with_max_frames(mut self, n: u64) -> Self {
        self.max_frames = Some(n);
        self
    }

    pub(super) fn validate(&self) -> Result<(), PipelineError> {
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
