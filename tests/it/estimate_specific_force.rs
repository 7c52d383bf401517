//! The horizontal specific force as an accelerometer-bias observation
//! (`src/estimate/fuse_accel.rs`) and the external-acceleration estimate built on it.
//!
//! A hovering, level quadrotor's accelerometer reads its bias on x/y (the thrust acts along
//! body z), so the x/y bias is learnt from the IMU alone; a gust's force fails the gate and is
//! neither learnt as bias nor lost from the external-acceleration estimate.

use crate::support::estimate::*;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tagloop::estimate::*;

const G: f64 = 9.81;
const BIAS_XY: [f64; 2] = [0.15, -0.1];

/// Feeds `seconds` of level-hover IMU samples at `IMU_HZ` starting at `t0` (white noise of the
/// shipped ADIS16448 density) with an extra horizontal specific force `force(t)`.
fn feed(
    ekf: &mut Ekf,
    rng: &mut ChaCha8Rng,
    t0: f64,
    seconds: f64,
    force: impl Fn(f64) -> [f64; 2],
) -> f64 {
    let sigma = 4.0e-3 * IMU_HZ.sqrt();
    let n = (seconds * IMU_HZ).round() as usize;
    let mut t = t0;
    for k in 0..n {
        t = t0 + k as f64 / IMU_HZ;
        let f = force(t);
        let a = Vector3::new(
            BIAS_XY[0] + f[0] + sigma * gauss(rng),
            BIAS_XY[1] + f[1] + sigma * gauss(rng),
            -G + sigma * gauss(rng),
        );
        ekf.predict_imu(t, Vector3::zeros(), a, None).unwrap();
    }
    t
}

fn filter(p: &EstimatorParams) -> Ekf {
    Ekf::new(p, &camera(), TAG_SIZE_M, PLATE_HEIGHT_M).unwrap()
}

fn bias_xy(ekf: &Ekf) -> ([f64; 2], [f64; 2]) {
    let b = ekf.estimate().imu_bias.expect("bias-aware filter");
    (
        [b.accel_mps2.x, b.accel_mps2.y],
        [b.accel_sigma_mps2.x, b.accel_sigma_mps2.y],
    )
}

/// 3 s of hover: 30 windows of 0.1 s, each with variance `R = (4e-3)^2 / 0.1 + 0.005^2 =
/// 1.85e-4` (m/s^2)^2. Against the bias walk (PSD `q = (6e-3)^2`) the variance settles at
/// `sqrt(q R T) = 2.6e-5`, sigma 0.0051 m/s^2 (reached after ~1 s), so sigma falls from the
/// 0.196 prior to below 0.006 and the estimate is within 4 sigma of the truth.
#[test]
fn hover_learns_the_horizontal_accelerometer_bias() {
    let p = EstimatorParams::load_default().unwrap();
    assert!(p.specific_force.enabled, "shipped default");
    let mut ekf = filter(&p);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    feed(&mut ekf, &mut rng, 0.0, 3.0, |_| [0.0, 0.0]);
    let (b, s) = bias_xy(&ekf);
    for k in 0..2 {
        assert!(s[k] < 0.006, "axis {k}: sigma {} not below 0.006", s[k]);
        assert!(
            (b[k] - BIAS_XY[k]).abs() < 4.0 * s[k],
            "axis {k}: estimate {} vs truth {} (sigma {})",
            b[k],
            BIAS_XY[k],
            s[k]
        );
    }
    let c = ekf.status().counters;
    assert!(c.accepted(Source::SpecificForce) >= 29);
    assert_eq!(c.rejected(Source::SpecificForce, Rejection::Gate), 0);

    // Switched off, the same samples leave the bias at its prior.
    let mut off = p.clone();
    off.specific_force.enabled = false;
    let mut ekf = filter(&off);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    feed(&mut ekf, &mut rng, 0.0, 3.0, |_| [0.0, 0.0]);
    let (_, s) = bias_xy(&ekf);
    assert!(s[0] > 0.19 && s[1] > 0.19, "prior kept: {s:?}");
}

/// A 2 m/s^2 gust on x for 1 s after the bias is learnt: every window with the gust in it
/// fails the gate (NIS ~ 2^2 / 0.013^2), the bias moves by less than its 4-sigma band, and
/// the external-acceleration estimate shows the gust (its 5 Hz low-pass has settled to < 1 %
/// within 0.2 s) and nothing before it.
#[test]
fn a_gust_is_gated_and_measured_not_learnt_as_bias() {
    let p = EstimatorParams::load_default().unwrap();
    let mut ekf = filter(&p);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let t = feed(&mut ekf, &mut rng, 0.0, 3.0, |_| [0.0, 0.0]);
    let (b0, s0) = bias_xy(&ekf);
    let a0 = ekf.external_accel_v1_mps2().expect("bias-aware filter");
    assert!(a0.norm() < 0.03, "no gust yet: {a0:?}");
    let gust = |t: f64| if t >= 3.2 { [2.0, 0.0] } else { [0.0, 0.0] };
    let t = feed(&mut ekf, &mut rng, t + 1.0 / IMU_HZ, 0.6, gust);
    let a = ekf.external_accel_v1_mps2().unwrap();
    assert!(
        (a.x - 2.0).abs() < 0.05 && a.y.abs() < 0.05,
        "gust seen: {a:?}"
    );
    feed(&mut ekf, &mut rng, t + 1.0 / IMU_HZ, 0.6, gust);
    let (b1, _) = bias_xy(&ekf);
    for k in 0..2 {
        assert!(
            (b1[k] - b0[k]).abs() < 4.0 * s0[k],
            "axis {k}: bias moved {} -> {}",
            b0[k],
            b1[k]
        );
    }
    let c = ekf.status().counters;
    assert!(c.rejected(Source::SpecificForce, Rejection::Gate) >= 9);
}

/// Beard's 9-state filter has no accelerometer bias: no such update and no external
/// acceleration estimate.
#[test]
fn beard9_has_no_specific_force_update() {
    let mut p = EstimatorParams::load_default().unwrap();
    p.model = FilterModel::Beard9;
    let mut ekf = filter(&p);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    feed(&mut ekf, &mut rng, 0.0, 1.0, |_| [0.0, 0.0]);
    assert_eq!(ekf.status().counters.accepted(Source::SpecificForce), 0);
    assert!(ekf.external_accel_v1_mps2().is_none());
}

/// Rotor drag is a real force, not a bias: following the robot along a line at 1 m/s, the
/// shipped airframe's accelerometer x reads `-0.185 m/s^2` of drag on top of its bias. The
/// shipped filter predicts it from the velocity: its windows pass the 99.9 % gate as a
/// consistent update's do (all but a few of the 150) and the bias ends within 4 sigma of the
/// truth. The drag-free update (`models/estimator-reference.toml`) sees a residual of ~0.185
/// against a window sigma of ~0.014 (NIS ~170): it gates most windows of the steady flight.
#[test]
fn rotor_drag_is_predicted_not_learnt_as_bias() {
    use tagloop::scenario::Scenario;
    use tagloop::sim::{self, SimOptions};
    let run = |estimator: Option<&str>| {
        let mut s = Scenario::resolve("line").unwrap();
        s.duration_s = 15.0;
        s.settle_s = s.settle_s.min(7.0);
        s.seed = 10;
        s.models.estimator =
            estimator.map(|f| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(f));
        let r = sim::run(s, SimOptions::default()).unwrap();
        let b = *r.consistency.bias.last().expect("bias rows");
        let gated = r
            .rejections
            .iter()
            .filter(|(src, why, _)| src == "specific_force" && why == "gate")
            .map(|r| r.2)
            .sum::<u64>();
        (
            b.accel_est_mps2[0] - b.accel_true_mps2[0],
            b.accel_sigma_mps2[0],
            gated,
        )
    };
    // 15 s of 0.1 s windows.
    let windows = 150;
    let (err, sigma, gated) = run(None);
    assert!(
        err.abs() < 4.0 * sigma,
        "drag modelled: error {err} sigma {sigma}"
    );
    assert!(
        gated * 10 < windows,
        "drag modelled: {gated} of {windows} windows gated"
    );
    let (err_free, sigma_free, gated_free) = run(Some("models/estimator-reference.toml"));
    assert!(
        gated_free * 2 > windows,
        "drag-free update: {gated_free} of {windows} windows gated (error {err_free}, sigma \
         {sigma_free})"
    );
}
