//! The threaded runner: one thread per source and stage joined by bounded channels, the
//! sink on the calling thread, events and shutdown.

use super::*;

impl_pipeline! {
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
            // detect -> estimate -> control -> sink; detect also primes control (wake-ahead).
            let io = StageIo::new(detect_rx, prime_detect_rx, to_estimate, Role::Estimate);
            let io = io.priming(prime_control);
            handles.push(spawn_stage(Role::Detect, cpu(1), detect, ctx(Role::Detect), io)?);
            let io = StageIo::new(estimate_rx, prime_estimate_rx, to_control, Role::Control);
            handles.push(spawn_stage(Role::Estimate, cpu(2), estimate, ctx(Role::Estimate), io)?);
            let io = StageIo::new(control_rx, prime_control_rx, to_sink, Role::Sink);
            handles.push(spawn_stage(Role::Control, cpu(3), control, ctx(Role::Control), io)?);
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

pub(super) struct Shared {
    pub(super) clock: PipelineClock,
    pub(super) stop: AtomicBool,
    pub(super) produced: AtomicU64,
    pub(super) late: AtomicU64,
    /// Running mean busy time of detect, estimate, control (for wake-ahead), ns.
    pub(super) busy_ewma_ns: [AtomicU64; NUM_STAGES],
}

pub(super) enum Event {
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

pub(super) struct WorkerCtx {
    pub(super) role: Role,
    pub(super) shared: Arc<Shared>,
    pub(super) events: Sender<Event>,
    pub(super) shutdown: Receiver<()>,
    pub(super) exit: Sender<Role>,
    pub(super) policy: FailurePolicy,
    pub(super) wake: Option<Duration>,
}

impl WorkerCtx {
    pub(super) fn stopped(&self) -> bool {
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
    pub(super) fn send_prime(&self, p: &FrameSender<Prime>, upstream: usize) -> bool {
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

    pub(super) fn fail(&self, name: &'static str, seq: Option<u64>, failure: Failure) {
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
pub(super) struct ExitGuard<'a> {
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

/// Spawn one stage's worker thread (see [`stage_worker`]), named and pinned as [`spawn`].
fn spawn_stage<S: Stage>(
    role: Role,
    cpu: Option<core_affinity::CoreId>,
    stage: S,
    ctx: WorkerCtx,
    io: StageIo<Stamped<S::In>, Stamped<S::Out>>,
) -> std::io::Result<(Role, thread::JoinHandle<()>)> {
    Ok((
        role,
        spawn(role, cpu, move || stage_worker(stage, io, ctx))?,
    ))
}

pub(super) fn spawn<F: FnOnce() + Send + 'static>(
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

pub(super) struct StageIo<I, O> {
    pub(super) rx: Receiver<I>,
    pub(super) prime_rx: Receiver<Prime>,
    pub(super) tx: FrameSender<O>,
    pub(super) next: Role,
    /// Wake-ahead hint sender of the stage after the next one (detect -> control).
    pub(super) prime_after_next: Option<FrameSender<Prime>>,
}

impl<I, O> StageIo<I, O> {
    pub(super) fn new(
        rx: Receiver<I>,
        prime_rx: Receiver<Prime>,
        tx: FrameSender<O>,
        next: Role,
    ) -> Self {
        Self {
            rx,
            prime_rx,
            tx,
            next,
            prime_after_next: None,
        }
    }

    /// Also forward wake-ahead hints to the stage after the next one.
    pub(super) fn priming(self, prime_after_next: FrameSender<Prime>) -> Self {
        Self {
            prime_after_next: Some(prime_after_next),
            ..self
        }
    }
}

pub(super) struct SourceIo<O, Fb> {
    pub(super) tx: FrameSender<O>,
    /// Wake-ahead hints to detect (ahead of the release) and estimate (at the release).
    pub(super) prime_detect: FrameSender<Prime>,
    pub(super) prime_estimate: FrameSender<Prime>,
    pub(super) fb_rx: Receiver<Fb>,
    /// One token per frame whose fate is known (lockstep and paced runs).
    pub(super) token_rx: Receiver<()>,
}

pub(super) fn stage_worker<S: Stage>(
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

pub(super) fn source_worker<Src: Source>(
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
        let _ = ctx.send_prime(&prime_estimate, crate::pipeline::stage::DETECT);
    }
}

/// Paced mode: slack added to twice the source's mean frame-making time when deciding how
/// late the next frame may be started (covers the release spin-sleep window).
pub(super) const PREPARE_MARGIN_NS: u64 = 2_000_000;

/// Release offset of frame `seq` at `rate_hz`, ns (computed from `seq`, so no drift
/// accumulates).
pub(super) fn paced_offset_ns(seq: u64, rate_hz: f64) -> u64 {
    (seq as f64 * 1e9 / rate_hz).round() as u64
}
