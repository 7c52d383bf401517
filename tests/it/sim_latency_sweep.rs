//! `sim --latency-sweep`: the latency budget is deterministic whatever the thread count, and
//! the EKF's delayed-measurement fusion is what keeps a late frame from biasing the estimate.
//!
//! The `truth` detector (analytic corners plus noise, no rendering) keeps the runs cheap.

use tagloop::sim::latency_sweep::{self, Fusion, LatencyPoint, LatencySweep};
use tagloop::sim::{Models, Scenario};

fn scenario() -> Scenario {
    let mut s = Scenario::resolve("circle").expect("embedded scenario");
    s.duration_s = 6.0;
    s.settle_s = 3.0;
    s.detector.name = tagloop::detect::DetectorKind::Truth;
    s
}

fn sweep(threads: usize) -> Vec<LatencyPoint> {
    let s = scenario();
    let models = Models::for_scenario(&s).expect("models");
    let sweep = LatencySweep {
        latencies_ms: vec![0.0, 150.0],
        runs: 2,
        fusion: Fusion::BOTH.to_vec(),
    };
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool")
        .install(|| latency_sweep::run(&s, &models, &sweep, &|| {}))
        .expect("sweep")
}

#[test]
fn sweep_is_deterministic_and_delayed_fusion_beats_fusing_on_arrival() {
    let one = sweep(1);
    let two = sweep(2);
    assert_eq!(
        format!("{one:?}"),
        format!("{two:?}"),
        "depends on the thread count"
    );
    assert_eq!(one.len(), 4, "2 latencies x 2 fusion modes");
    let at = |ms: f64, f: Fusion| {
        one.iter()
            .find(|p| p.latency_ms == ms && p.fusion == f)
            .expect("point")
    };
    for p in &one {
        assert_eq!(p.runs, 2);
        assert!(
            p.tracking_rms_m.is_some() && p.est_pos_rms_m.is_some(),
            "{p:?}"
        );
    }
    // Delayed fusion holds the tag at 180 ms in total; fused on arrival, the loop may lose
    // it (it does here: that is what the latency budget shows), so only these must not.
    for p in one.iter().filter(|p| p.fusion == Fusion::Delayed) {
        assert_eq!(p.diverged, 0, "{p:?}");
    }
    let est = |ms, f| at(ms, f).est_pos_rms_m.unwrap_or(f64::NAN);
    // With delayed fusion the frame is fused where it was taken; fused on arrival, a
    // 180 ms old frame is read as current and the estimate lags the relative motion.
    assert!(
        est(150.0, Fusion::AtArrival) > 1.5 * est(150.0, Fusion::Delayed),
        "at arrival {} vs delayed {}",
        est(150.0, Fusion::AtArrival),
        est(150.0, Fusion::Delayed)
    );
}
