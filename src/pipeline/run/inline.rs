//! The single-threaded reference runner: lockstep semantics on the calling thread.

use super::*;

impl_pipeline! {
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
}
