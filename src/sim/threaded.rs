//! `tagloop sim --threaded`: the closed loop with its detect, estimate and control work on
//! three threads of their own, and the measured processing time in the loop.
//!
//! Consumes a [`Sim`] and a [`Timing`]; produces the run's [`SimResult`] and a
//! [`ThreadedReport`] (per-frame latency of the frames that closed the loop, per-stage
//! times, the loop's effective delay).
//!
//! The plant (truth dynamics, sensors, camera rendering) stays on the calling thread and
//! owns the sim clock. [`Sim`] hands each piece of stage work to a [`StageExec`]:
//! - detect thread: the detector on each frame (ROI search and full-frame fallback), ready
//!   at capture time plus the scenario's `camera.latency_s` (exposure and transfer);
//! - estimate thread: IMU prediction at the IMU rate, altimeter and camera fusion;
//! - control thread: the section 7 controller at the IMU rate, split from the frame path: it
//!   runs on every IMU sample on the latest estimate, so a fused frame reaches it at its
//!   next tick and the loop keeps flying between frames.
//!
//! Each stage is one thread (a one-thread rayon pool, `install` blocks until the job is
//! done) running the same [`Sim`] code as the inline run, so there is one implementation of
//! every stage. Under [`Timing::Measured`] the wall-clock time of each job (hand-off to the
//! thread included) becomes sim time: a stage starts when its input is ready and its thread
//! is free (a busy estimator delays the next IMU prediction), its result is available that
//! long after, and the command reaches the plant when the control job has finished. The
//! plant waits while a stage works, so the jobs do not compete for the CPU with the plant;
//! the threads' own hand-offs and cache effects are in the measurement. Under
//! [`Timing::Lockstep`] every job takes zero sim time and the run is bit for bit the inline
//! [`Sim`] (`tests/it/sim_threaded.rs`).

use super::{ChainError, Models, NoObserver, Scenario, Sim, SimObserver, SimOptions, SimResult};
use crate::pipeline::Percentiles;
use crate::stats::Sorted;
use serde::Serialize;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// One piece of stage work, as [`Sim`] hands it out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StageJob {
    /// A detector call on the frame captured at `capture_s` (a frame may take two: the ROI
    /// search and the full-frame fallback).
    Detect {
        /// Capture time of the frame, s.
        capture_s: f64,
    },
    /// EKF prediction with an IMU sample.
    Predict,
    /// EKF altimeter update.
    FuseAltimeter,
    /// EKF update with the detection of the frame captured at `capture_s`.
    FuseCamera {
        /// Capture time of the frame, s.
        capture_s: f64,
    },
    /// Controller update on the latest estimate.
    Control,
}

/// The three processing threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageThread {
    /// The detector's thread.
    Detect = 0,
    /// The estimator's thread (prediction, altimeter and camera fusion).
    Estimate = 1,
    /// The controller's thread.
    Control = 2,
}

impl StageJob {
    /// The thread the job runs on.
    pub fn thread(&self) -> StageThread {
        match self {
            StageJob::Detect { .. } => StageThread::Detect,
            StageJob::Predict | StageJob::FuseAltimeter | StageJob::FuseCamera { .. } => {
                StageThread::Estimate
            }
            StageJob::Control => StageThread::Control,
        }
    }
}

/// Where a [`Sim`]'s stage work runs and how much sim time it takes.
pub trait StageExec {
    /// Runs `job` (whose input is ready at sim time `ready_s`) and returns the sim time its
    /// result is available.
    fn run(&mut self, what: StageJob, ready_s: f64, job: &mut (dyn FnMut() + Send)) -> f64;
}

/// Runs `f` through `exec` (inline, in zero sim time, without one); returns its result and
/// the sim time it is available.
pub(crate) fn exec_stage<R: Send>(
    exec: &mut Option<Box<dyn StageExec>>,
    what: StageJob,
    ready_s: f64,
    f: impl FnOnce() -> R + Send,
) -> (R, f64) {
    let Some(exec) = exec.as_mut() else {
        return (f(), ready_s);
    };
    let mut f = Some(f);
    let mut out = None;
    let done_s = exec.run(what, ready_s, &mut || {
        if let Some(f) = f.take() {
            out = Some(f());
        }
    });
    // `out` is set exactly when `f` was taken; an executor that skipped the job leaves `f`,
    // which then runs here rather than lose the stage's work.
    match (out, f) {
        (Some(r), _) => (r, done_s),
        (None, Some(f)) => (f(), done_s),
        (None, None) => unreachable!("a taken job always leaves its result"),
    }
}

/// How the threads' processing time maps onto sim time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Timing {
    /// Every job takes zero sim time: the inline run, bit for bit.
    Lockstep,
    /// Each job takes its measured wall-clock time.
    Measured,
}

/// Wall-clock time of one frame through the three threads.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameLatency {
    /// Sim time the frame was captured, s.
    pub capture_s: f64,
    /// Detector calls on the frame, us.
    pub detect_us: f64,
    /// Its EKF update, us.
    pub fuse_us: f64,
    /// The first controller update after it, us.
    pub control_us: f64,
    /// Sim time from capture to the plant flying the first command computed after the
    /// frame's fusion (sensor latency, processing, wait for the control tick), s.
    pub capture_to_command_s: f64,
}

impl FrameLatency {
    /// Detect, fuse and control time together, us.
    pub(crate) fn total_us(&self) -> f64 {
        self.detect_us + self.fuse_us + self.control_us
    }
}

/// What the threads did in a run.
#[derive(Debug, Clone, Default)]
pub struct ThreadRecord {
    /// The frames whose detection went through detect -> estimate -> control, in order.
    pub frames: Vec<FrameLatency>,
    /// Every job's wall time per thread, us (detect, estimate, control).
    pub jobs_us: [Vec<f64>; 3],
    /// Detected frames not yet fused: capture time and detect time, us.
    detecting: Vec<(f64, f64)>,
    /// Fused frames waiting for their control tick: capture time, detect and fuse times.
    fused: Vec<(f64, f64, f64)>,
}

/// [`StageExec`] on three dedicated threads.
pub struct ThreadedExec {
    pools: [rayon::ThreadPool; 3],
    timing: Timing,
    /// Sim time each thread is busy until.
    busy_until_s: [f64; 3],
    record: Arc<Mutex<ThreadRecord>>,
}

impl ThreadedExec {
    /// Starts the three threads; returns the executor and the record it fills.
    pub fn new(timing: Timing) -> Result<(Self, Arc<Mutex<ThreadRecord>>), ChainError> {
        let pool = |name: &'static str| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .thread_name(move |_| format!("tagloop-{name}"))
                .build()
                .map_err(|e| ChainError::Scenario(format!("cannot start the {name} thread: {e}")))
        };
        let record = Arc::new(Mutex::new(ThreadRecord::default()));
        Ok((
            Self {
                pools: [pool("detect")?, pool("estimate")?, pool("control")?],
                timing,
                busy_until_s: [f64::NEG_INFINITY; 3],
                record: Arc::clone(&record),
            },
            record,
        ))
    }
}

impl StageExec for ThreadedExec {
    fn run(&mut self, what: StageJob, ready_s: f64, job: &mut (dyn FnMut() + Send)) -> f64 {
        let th = what.thread() as usize;
        let t0 = Instant::now();
        self.pools[th].install(job);
        let wall_s = t0.elapsed().as_secs_f64();
        let done_s = match self.timing {
            Timing::Lockstep => ready_s,
            Timing::Measured => {
                let start = ready_s.max(self.busy_until_s[th]);
                self.busy_until_s[th] = start + wall_s;
                start + wall_s
            }
        };
        let us = wall_s * 1e6;
        // A poisoned lock only means another holder panicked; the record is still usable.
        let mut r = self.record.lock().unwrap_or_else(|e| e.into_inner());
        r.jobs_us[th].push(us);
        match what {
            StageJob::Detect { capture_s } => match r.detecting.last_mut() {
                Some(last) if last.0 == capture_s => last.1 += us,
                _ => r.detecting.push((capture_s, us)),
            },
            StageJob::FuseCamera { capture_s } => {
                if let Some(i) = r.detecting.iter().position(|d| d.0 == capture_s) {
                    let (c, d) = r.detecting.remove(i);
                    // Frames detected before this one and never fused had no detection.
                    r.detecting.drain(..i);
                    r.fused.push((c, d, us));
                }
            }
            StageJob::Control => {
                let fused = std::mem::take(&mut r.fused);
                for (capture_s, detect_us, fuse_us) in fused {
                    r.frames.push(FrameLatency {
                        capture_s,
                        detect_us,
                        fuse_us,
                        control_us: us,
                        // The command reaches the plant at the first step at or after
                        // `done_s`; the step rounding is the plant's, not the frame's.
                        capture_to_command_s: done_s - capture_s,
                    });
                }
            }
            StageJob::Predict | StageJob::FuseAltimeter => {}
        }
        done_s
    }
}

/// Exact nearest-rank percentiles of the finite values of a list of microseconds (all zeros
/// when there are none; the counts say so).
pub(crate) fn percentiles_us(values_us: &[f64]) -> Percentiles {
    Percentiles::from_sorted_us(&Sorted::finite(values_us.iter().copied()))
}

/// The measured figures of a threaded run (`sim --threaded --json` adds them).
#[derive(Debug, Clone, Serialize)]
pub struct ThreadedReport {
    /// How the processing time mapped onto sim time.
    pub timing: Timing,
    /// Frames whose detection went through detect -> estimate -> control.
    pub frames_closed: usize,
    /// Their processing time (detect + fuse + the first control update after it; each
    /// measured from the hand-off to the thread until its result is back), us.
    pub latency_us: Percentiles,
    /// Detector time of those frames, us.
    pub detect_us: Percentiles,
    /// EKF update time of those frames, us.
    pub fuse_us: Percentiles,
    /// Time of the first control update after each of those frames, us.
    pub control_us: Percentiles,
    /// Every job per thread, us (the estimate thread's include the IMU predictions).
    pub estimate_thread_us: Percentiles,
    /// Every job of the control thread, us.
    pub control_thread_us: Percentiles,
    /// Sim time from capture to the first command computed after the frame's fusion, ms.
    pub capture_to_command_ms: Percentiles,
    /// The scenario's sensor latency (exposure and transfer), ms.
    pub sensor_latency_ms: f64,
}

impl ThreadedReport {
    /// The report of a run's thread record (`scenario` gives the sensor latency).
    pub(crate) fn from_record(r: &ThreadRecord, timing: Timing, scenario: &Scenario) -> Self {
        let of = |f: fn(&FrameLatency) -> f64| -> Vec<f64> { r.frames.iter().map(f).collect() };
        let mut to_cmd = percentiles_us(&of(|f| f.capture_to_command_s * 1e6));
        for v in [
            &mut to_cmd.min,
            &mut to_cmd.p50,
            &mut to_cmd.p90,
            &mut to_cmd.p99,
            &mut to_cmd.p999,
            &mut to_cmd.max,
        ] {
            *v /= 1e3;
        }
        Self {
            timing,
            frames_closed: r.frames.len(),
            latency_us: percentiles_us(&of(FrameLatency::total_us)),
            detect_us: percentiles_us(&of(|f| f.detect_us)),
            fuse_us: percentiles_us(&of(|f| f.fuse_us)),
            control_us: percentiles_us(&of(|f| f.control_us)),
            estimate_thread_us: percentiles_us(&r.jobs_us[StageThread::Estimate as usize]),
            control_thread_us: percentiles_us(&r.jobs_us[StageThread::Control as usize]),
            capture_to_command_ms: to_cmd,
            sensor_latency_ms: scenario.camera.latency_s * 1e3,
        }
    }
}

/// Runs `scenario` with its stages on their threads.
pub fn run(
    scenario: Scenario,
    models: Models,
    options: SimOptions,
    timing: Timing,
) -> Result<(SimResult, ThreadedReport), ChainError> {
    run_observed(scenario, models, options, timing, &mut NoObserver)
}

/// [`run`] with an observer (`sim --threaded --mcap`). The observer is called on the plant's
/// thread, as in [`Sim::run_observed`], and sees the same run.
pub fn run_observed(
    scenario: Scenario,
    models: Models,
    options: SimOptions,
    timing: Timing,
    obs: &mut dyn SimObserver,
) -> Result<(SimResult, ThreadedReport), ChainError> {
    let (exec, record) = ThreadedExec::new(timing)?;
    let res = Sim::new(scenario, models, options)?
        .with_stage_exec(Box::new(exec))
        .run_observed(obs)?;
    let r = record.lock().unwrap_or_else(|e| e.into_inner());
    let report = ThreadedReport::from_record(&r, timing, &res.scenario);
    Ok((res, report))
}
