//! Closed-loop integration: render -> detect -> estimate -> control -> dynamics.
//!
//! Short runs; the `truth` detector (analytic corners + 0.1 px noise) stands in for rendering
//! where a test is about control rather than vision, so the suite stays fast.

use tagloop::sim::{self, output, Scenario, SimOptions};

/// An embedded scenario on the reference's bias-free sensors with Beard's 9-state filter
/// (`tests/golden/`): these tests are about the control and vision loop, and their bounds
/// are derived for it. The default ADIS16448 model's 20 mg accelerometer turn-on bias alone
/// is a 6 cm tilt/offset ambiguity at 3 m (docs/estimator.md), which the bias-aware filter's
/// tests cover (`tests/it/estimate_imu_bias.rs`).
fn scenario(name: &str, duration_s: f64) -> Scenario {
    let mut s = Scenario::resolve(name).expect("embedded scenario");
    s.duration_s = duration_s;
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    s.models.sensors = Some(dir.join("sensors_seed.toml"));
    s.models.estimator = Some(dir.join("estimator_beard9.toml"));
    s
}

#[test]
fn hover_converges_through_the_rendered_apriltag_loop() {
    let mut s = scenario("hover", 8.0);
    s.settle_s = 5.0;
    let res = sim::run(s, SimOptions::default()).expect("run");
    let m = &res.metrics;
    assert_eq!(m.nan, 0);
    assert!(
        m.detection_rate > 0.95,
        "detection rate {}",
        m.detection_rate
    );
    // Started 0.36 m off; after 5 s the loop (position omega_n ~ 2 rad/s, zeta 0.9) has
    // settled, leaving estimator noise: well under 5 cm.
    assert!(m.tracking_rms_m < 0.05, "tracking RMS {}", m.tracking_rms_m);
    assert!(m.altitude_rms_m < 0.05, "altitude RMS {}", m.altitude_rms_m);
    assert!(m.est_pos_rms_m < 0.05, "estimate RMS {}", m.est_pos_rms_m);
}

#[test]
fn feedforward_beats_no_feedforward() {
    fn pair(name: &str, duration_s: f64) -> (f64, f64) {
        let mut with = scenario(name, duration_s);
        with.detector.name = tagloop::detect::DetectorKind::Truth;
        let mut without = with.clone();
        without.control.feedforward = false;
        let a = sim::run(with, SimOptions::default()).expect("run with feedforward");
        let b = sim::run(without, SimOptions::default()).expect("run without feedforward");
        assert_eq!(a.metrics.nan + b.metrics.nan, 0);
        (a.metrics.tracking_rms_m, b.metrics.tracking_rms_m)
    }
    // Circle: the robot's centripetal acceleration is constant in the vehicle-1 frame once the
    // heading loop aligns the quadrotor with the robot, so the position integrators cancel
    // most of it even without feedforward; feedforward must still win and stay under 10 cm.
    let (ff, no_ff) = pair("circle", 20.0);
    assert!(ff < no_ff, "circle: feedforward {ff} vs without {no_ff}");
    assert!(ff < 0.10, "circle: feedforward tracking {ff}");
    // Figure eight: the turn flips every loop, which an integrator cannot follow; the PD lag
    // is about a / omega_n^2 = (V^2/R) / kp ~ 0.4 / 4.6 ~ 9 cm, which feedforward removes.
    let (ff, no_ff) = pair("figure8", 25.0);
    assert!(
        ff * 3.0 < no_ff,
        "figure8: feedforward {ff} vs without {no_ff}"
    );
}

fn csv_bytes(res: &sim::SimResult) -> Vec<u8> {
    let dir = std::env::temp_dir().join(format!(
        "tagloop-det-{}-{}",
        std::process::id(),
        res.scenario.seed
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("log.csv");
    output::write_csv(&p, &res.log).unwrap();
    let b = std::fs::read(&p).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    b
}

#[test]
fn same_seed_gives_identical_logs() {
    let s = scenario("circle", 2.0);
    let a = sim::run(s.clone(), SimOptions::default()).expect("run a");
    let b = sim::run(s.clone(), SimOptions::default()).expect("run b");
    assert!(!a.log.is_empty());
    assert_eq!(csv_bytes(&a), csv_bytes(&b), "same seed, different log");
    let mut other = s;
    other.seed += 1;
    let c = sim::run(other, SimOptions::default()).expect("run c");
    assert_ne!(
        csv_bytes(&a),
        csv_bytes(&c),
        "a different seed should change the noise"
    );
}

#[test]
fn camera_blackout_coasts_without_diverging() {
    let mut s = scenario("hover", 9.0);
    s.detector.name = tagloop::detect::DetectorKind::Truth;
    s.camera.blackout_s = vec![[4.0, 6.0]];
    let res = sim::run(s, SimOptions::default()).expect("run");
    assert_eq!(res.metrics.nan, 0);
    let during: Vec<_> = res
        .log
        .iter()
        .filter(|r| r.t_s > 4.0 && r.t_s < 6.0)
        .collect();
    // Coasting on the IMU for 2 s over a stationary robot: the quadrotor stays within 0.5 m
    // of the tag (noise-driven drift of a few cm/s at most) and the estimate stays finite.
    let worst = during
        .iter()
        .map(|r| r.truth_x[0].hypot(r.truth_x[1]))
        .fold(0.0, f64::max);
    assert!(worst < 0.5, "drifted {worst} m while blind");
    assert!(during.iter().all(|r| r.est_x.iter().all(|v| v.is_finite())));
    // The covariance of the horizontal position grows while blind.
    let first = during.first().unwrap().est_sigma[0];
    let last = during.last().unwrap().est_sigma[0];
    assert!(last > first, "sigma_x {first} -> {last}");
    // And the loop recovers once the tag is back.
    assert!(
        res.metrics.tracking_tail_rms_m < 0.05,
        "after reacquisition {}",
        res.metrics.tracking_tail_rms_m
    );
}
