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

/// The point of one seed alone: the same run as seed `seed` of a multi-seed sweep.
fn single_run(s: &Scenario, models: &Models, ms: f64, fusion: Fusion, seed: u64) -> LatencyPoint {
    let mut one = s.clone();
    one.seed = seed;
    let sweep = LatencySweep {
        latencies_ms: vec![ms],
        runs: 1,
        fusion: vec![fusion],
    };
    let mut points = latency_sweep::run(&one, models, &sweep, &|| {}).expect("single run");
    assert_eq!(points.len(), 1);
    points.remove(0)
}

#[test]
fn held_medians_lie_within_the_runs_that_held() {
    let s = scenario();
    let models = Models::for_scenario(&s).expect("models");
    let runs = 3;
    let sweep = LatencySweep {
        latencies_ms: vec![0.0, 150.0],
        runs,
        fusion: Fusion::BOTH.to_vec(),
    };
    let points = latency_sweep::run(&s, &models, &sweep, &|| {}).expect("sweep");
    assert_eq!(points.len(), 4);
    type Get = fn(&LatencyPoint) -> Option<f64>;
    let figures: [(&str, Get); 3] = [
        ("held_median_tracking_rms_m", |p| {
            p.held_median_tracking_rms_m
        }),
        ("held_median_tracking_p95_m", |p| {
            p.held_median_tracking_p95_m
        }),
        ("held_median_est_pos_rms_m", |p| p.held_median_est_pos_rms_m),
    ];
    let mut all_diverged_points = 0;
    for p in &points {
        assert_eq!(p.runs, runs, "{p:?}");
        assert!(p.diverged <= p.runs, "{p:?}");
        let singles: Vec<LatencyPoint> = (0..runs as u64)
            .map(|i| single_run(&s, &models, p.latency_ms, p.fusion, s.seed + i))
            .collect();
        assert_eq!(
            singles.iter().map(|q| q.diverged).sum::<usize>(),
            p.diverged,
            "{p:?}"
        );
        let all_diverged = p.diverged == p.runs;
        all_diverged_points += usize::from(all_diverged);
        let json = serde_json::to_value(p).expect("json");
        for (key, get) in figures {
            assert_eq!(json[key].is_null(), get(p).is_none(), "{key}: {json}");
            // A seed alone holds or not: its held median is its own figure, or none.
            let held: Vec<f64> = singles
                .iter()
                .filter(|q| q.diverged == 0)
                .filter_map(get)
                .collect();
            match get(p) {
                None => assert!(held.is_empty(), "{key}: {p:?} vs {held:?}"),
                Some(m) => {
                    let lo = held.iter().copied().fold(f64::INFINITY, f64::min);
                    let hi = held.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    assert!(lo <= m && m <= hi, "{key} {m} outside [{lo}, {hi}]: {p:?}");
                }
            }
        }
        assert_eq!(
            p.held_median_tracking_rms_m.is_none(),
            all_diverged,
            "held tracking median vs {} of {} diverged",
            p.diverged,
            p.runs
        );
        assert_eq!(p.held_median_tracking_p95_m.is_none(), all_diverged);
    }
    // Both sides of the null: delayed fusion holds every seed (see above), and fused on
    // arrival a 180 ms old frame loses the tag on every seed.
    assert!(all_diverged_points < points.len(), "{points:?}");
    assert!(all_diverged_points > 0, "{points:?}");
    let mut csv = csv::Writer::from_writer(Vec::new());
    for p in &points {
        csv.serialize(p).expect("csv row");
    }
    let text = String::from_utf8(csv.into_inner().expect("csv")).expect("utf-8");
    let header = text.lines().next().expect("header");
    for (key, _) in figures {
        assert!(header.split(',').any(|c| c == key), "{key} not in {header}");
    }
    for c in ["runs", "diverged"] {
        assert!(header.split(',').any(|h| h == c), "{c} not in {header}");
    }
}
