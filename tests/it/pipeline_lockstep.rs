//! Lockstep: deterministic on the simulated clock, and identical to the single-threaded loop
//! (same seed, same closed-loop commands, same stamps).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tagloop::pipeline::{
    stage_fn, CollectSink, FnStage, FrameRequest, Mode, Pipeline, PipelineConfig, RunOutput,
    Source, StageError, Stamped, CONTROL, DETECT, ESTIMATE,
};

const PERIOD_NS: u64 = 33_333_333; // 30 Hz
const DETECT_COST_NS: u64 = 3_000_000;
const ESTIMATE_COST_NS: u64 = 200_000;
const CONTROL_COST_NS: u64 = 100_000;
const FRAMES: u64 = 120;
const DT_S: f64 = 1.0 / 30.0;

/// A 1-D plant `x' = u + noise`; the frame is its true state.
struct Plant {
    x: f64,
    u: f64,
    rng: ChaCha8Rng,
}

impl Source for Plant {
    type Out = f64;
    type Feedback = f64;
    fn name(&self) -> &'static str {
        "plant"
    }
    fn next_frame(&mut self, _r: FrameRequest) -> Result<Option<f64>, StageError> {
        self.x += self.u * DT_S + 0.01 * self.rng.gen_range(-1.0..1.0);
        Ok(Some(self.x))
    }
    fn feedback(&mut self, cmd: Stamped<f64>) {
        self.u = cmd.payload;
    }
}

type S = FnStage<f64, f64, Box<dyn FnMut(Stamped<f64>) -> Result<Option<f64>, StageError> + Send>>;

fn stages(seed: u64) -> (Plant, S, S, S) {
    let plant = Plant {
        x: 1.0,
        u: 0.0,
        rng: ChaCha8Rng::seed_from_u64(seed),
    };
    let mut det_rng = ChaCha8Rng::seed_from_u64(seed + 1);
    let detect = stage_fn(
        "noisy-detect",
        Box::new(move |f: Stamped<f64>| Ok(Some(f.payload + 0.05 * det_rng.gen_range(-1.0..1.0))))
            as Box<dyn FnMut(Stamped<f64>) -> Result<Option<f64>, StageError> + Send>,
    )
    .with_sim_cost_ns(DETECT_COST_NS);
    let mut xhat = 0.0;
    let estimate = stage_fn(
        "alpha-filter",
        Box::new(move |f: Stamped<f64>| {
            xhat += 0.4 * (f.payload - xhat);
            Ok(Some(xhat))
        }) as Box<dyn FnMut(Stamped<f64>) -> Result<Option<f64>, StageError> + Send>,
    )
    .with_sim_cost_ns(ESTIMATE_COST_NS);
    let control = stage_fn(
        "p-control",
        Box::new(|f: Stamped<f64>| Ok(Some(-2.0 * f.payload)))
            as Box<dyn FnMut(Stamped<f64>) -> Result<Option<f64>, StageError> + Send>,
    )
    .with_sim_cost_ns(CONTROL_COST_NS);
    (plant, detect, estimate, control)
}

fn pipeline(seed: u64) -> Pipeline<Plant, S, S, S, CollectSink<f64>> {
    let (p, d, e, c) = stages(seed);
    let config = PipelineConfig::new(Mode::Lockstep {
        period_ns: PERIOD_NS,
    })
    .with_max_frames(FRAMES);
    Pipeline::new(p, d, e, c, CollectSink::default(), config)
}

fn threaded(seed: u64) -> RunOutput<CollectSink<f64>> {
    pipeline(seed).run().expect("threaded lockstep run")
}

#[test]
fn lockstep_is_deterministic() {
    let a = threaded(7);
    let b = threaded(7);
    assert_eq!(a.sink.items.len() as u64, FRAMES);
    assert_eq!(
        a.sink.items, b.sink.items,
        "same seed, same commands and stamps"
    );
    assert_eq!(a.summary.records, b.summary.records);
    assert_eq!(a.summary.report, b.summary.report);
    let c = threaded(8);
    assert_ne!(
        a.sink.items, c.sink.items,
        "a different seed changes the run"
    );
}

#[test]
fn lockstep_matches_inline_and_a_hand_written_loop() {
    let threaded = threaded(42);
    let inline = pipeline(42).run_inline().expect("inline run");
    assert_eq!(threaded.sink.items, inline.sink.items);
    assert_eq!(threaded.summary.records, inline.summary.records);
    assert_eq!(threaded.summary.report, inline.summary.report);

    // The closed loop written out by hand with the same seeds.
    let (mut plant, mut det, mut est, mut ctl) = stages(42);
    use tagloop::pipeline::Stage;
    let mut cmds = Vec::new();
    for seq in 0..FRAMES {
        let x = plant
            .next_frame(FrameRequest { seq, t_ns: 0 })
            .expect("ok")
            .expect("frame");
        let wrap = |v: f64| Stamped {
            seq,
            capture_ns: 0,
            stages: Default::default(),
            payload: v,
        };
        let z = det.process(wrap(x)).expect("ok").expect("out");
        let xh = est.process(wrap(z)).expect("ok").expect("out");
        let u = ctl.process(wrap(xh)).expect("ok").expect("out");
        plant.feedback(wrap(u));
        cmds.push(u);
    }
    let got: Vec<f64> = threaded.sink.items.iter().map(|s| s.payload).collect();
    assert_eq!(got, cmds, "bit-identical closed-loop commands");
    // The loop is closed: the controller drives x towards 0 from x0 = 1.
    assert!(plant.x.abs() < 0.2, "x = {}", plant.x);
}

#[test]
fn lockstep_stamps_follow_the_simulated_costs() {
    let out = threaded(1);
    for s in &out.sink.items {
        // Frame k is captured at k * period: the stages' 3.3 ms fit inside the period.
        assert_eq!(s.capture_ns, s.seq * PERIOD_NS);
        assert_eq!(s.stages[DETECT].enter_ns, s.capture_ns);
        assert_eq!(s.stages[DETECT].busy_ns(), DETECT_COST_NS);
        assert_eq!(s.stages[ESTIMATE].enter_ns, s.stages[DETECT].leave_ns);
        assert_eq!(s.stages[ESTIMATE].busy_ns(), ESTIMATE_COST_NS);
        assert_eq!(s.stages[CONTROL].busy_ns(), CONTROL_COST_NS);
    }
    let r = out.summary.report;
    let e2e_us = (DETECT_COST_NS + ESTIMATE_COST_NS + CONTROL_COST_NS) as f64 / 1e3;
    // HDR histogram with 3 significant digits: values are exact to 0.1 %.
    assert!((r.e2e_us.p50 - e2e_us).abs() <= 1e-3 * e2e_us, "{r:?}");
    assert!((r.e2e_us.max - e2e_us).abs() <= 1e-3 * e2e_us, "{r:?}");
    assert!(
        r.stages.queue_us.max.abs() < 1e-9,
        "no queueing in lockstep"
    );
    assert_eq!(r.frames, FRAMES);
    assert_eq!(r.dropped, 0);
    // 30 commands per simulated second.
    assert!(
        (r.throughput_fps - 30.0).abs() < 1e-6,
        "{}",
        r.throughput_fps
    );
}

#[test]
fn lockstep_time_never_runs_backwards_when_stages_overrun_the_period() {
    // A detector costing 50 ms at 30 Hz: frame k+1 cannot be captured before frame k's
    // command is out, so capture times are spaced by 50 ms, not 33 ms.
    let plant = Plant {
        x: 0.0,
        u: 0.0,
        rng: ChaCha8Rng::seed_from_u64(3),
    };
    let slow = stage_fn("slow", |f: Stamped<f64>| Ok(Some(f.payload))).with_sim_cost_ns(50_000_000);
    let out = Pipeline::new(
        plant,
        slow,
        stage_fn("e", |f: Stamped<f64>| Ok(Some(f.payload))),
        stage_fn("c", |f: Stamped<f64>| Ok(Some(f.payload))),
        CollectSink::default(),
        PipelineConfig::new(Mode::Lockstep {
            period_ns: PERIOD_NS,
        })
        .with_max_frames(10),
    )
    .run()
    .expect("run");
    let caps: Vec<u64> = out.sink.items.iter().map(|s| s.capture_ns).collect();
    for w in caps.windows(2) {
        assert_eq!(w[1] - w[0], 50_000_000);
    }
}
