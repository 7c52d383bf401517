//! The IMU input between samples (`[prediction] imu_input`): under a constant angular
//! acceleration the zero-order hold lags the attitude by half a sample period, the linear
//! (trapezoidal) input does not.

use crate::support::estimate::*;
use nalgebra::Vector3;
use tagloop::estimate::*;

const RATE_HZ: f64 = 120.0;
/// Roll acceleration, rad/s^2 (the altitude-step oscillation's is ~ (2 pi 2 Hz)^2 0.3 rad).
const ALPHA_RADPS2: f64 = 2.0;
const DURATION_S: f64 = 0.5;

/// Roll error after `DURATION_S` of `p = alpha t` from level, noise-free samples.
fn roll_error(form: ImuInputForm) -> f64 {
    let mut prm = EstimatorParams::load_default().expect("shipped estimator.toml");
    prm.prediction.imu_input = form;
    let mut ekf = Ekf::new(&prm, &camera(), TAG_SIZE_M, PLATE_HEIGHT_M).unwrap();
    let n = (DURATION_S * RATE_HZ).round() as usize;
    for k in 0..=n {
        let t = k as f64 / RATE_HZ;
        ekf.predict_imu(
            t,
            Vector3::new(ALPHA_RADPS2 * t, 0.0, 0.0),
            Vector3::new(0.0, 0.0, -9.81),
            None,
        )
        .unwrap();
    }
    let truth = 0.5 * ALPHA_RADPS2 * DURATION_S * DURATION_S;
    ekf.estimate().x[PHI] - truth
}

#[test]
fn linear_input_removes_the_half_sample_lag() {
    // Hold: each interval integrates the rate at its start, alpha h / 2 per unit time behind:
    // -alpha h T / 2 = -4.17 mrad.
    let lag = -ALPHA_RADPS2 * DURATION_S / (2.0 * RATE_HZ);
    let hold = roll_error(ImuInputForm::Hold);
    assert!(
        (hold - lag).abs() < 0.05 * lag.abs(),
        "hold {hold:e} vs {lag:e}"
    );
    // Linear: the midpoint of a linear rate is exact; what is left is the Euler sub-step's
    // coupling through the (zero) pitch and the bias states, far below 1 % of the hold's lag.
    let linear = roll_error(ImuInputForm::Linear);
    assert!(linear.abs() < 0.01 * lag.abs(), "linear {linear:e}");
}
