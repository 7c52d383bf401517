//! What drives the propagation inside one IMU interval (`[prediction]` `integration`,
//! `accel_z_input`, `target_accel_input`, `measurement_lookahead`): each test feeds noise-free
//! samples of a motion whose truth is known in closed form and compares the simpler rule's
//! error with its first-order prediction and the other rule's with a small fraction of it.

use crate::support::estimate::*;
use nalgebra::Vector3;
use tagloop::estimate::*;

const G: f64 = 9.81;
const H_S: f64 = 1.0 / IMU_HZ;

fn filter(prm: &EstimatorParams) -> Ekf {
    Ekf::new(prm, &camera(), TAG_SIZE_M, PLATE_HEIGHT_M).unwrap()
}

fn shipped() -> EstimatorParams {
    EstimatorParams::load_default().expect("shipped estimator.toml")
}

/// Pitching at a constant rate `q` from level under `a = (0, 0, -g)`: `v_x(T) = g (cos(qT) -
/// 1) / q`. Euler rotates the specific force with the attitude at each step's start, a
/// first-order error `+g sin(q T) h / 2`; the midpoint rule's is second order.
#[test]
fn midpoint_rule_removes_the_rotation_lag_of_the_velocity() {
    let (q, t_end) = (1.0, 0.25);
    let vx_error = |integration: MeanIntegration| {
        let mut prm = shipped();
        prm.prediction.integration = integration;
        let mut ekf = filter(&prm);
        let n = (t_end * IMU_HZ).round() as usize;
        for k in 0..=n {
            let t = k as f64 * H_S;
            ekf.predict_imu(
                t,
                Vector3::new(0.0, q, 0.0),
                Vector3::new(0.0, 0.0, -G),
                None,
            )
            .unwrap();
        }
        let e = ekf.estimate();
        assert!(
            (e.x[THETA] - q * t_end).abs() < 1e-9,
            "theta {}",
            e.x[THETA]
        );
        e.x[VX] - G * ((q * t_end).cos() - 1.0) / q
    };
    let first_order = G * (q * t_end).sin() * H_S / 2.0;
    let euler = vx_error(MeanIntegration::Euler);
    assert!(
        (euler / first_order - 1.0).abs() < 0.05,
        "euler {euler:e} vs {first_order:e}"
    );
    let midpoint = vx_error(MeanIntegration::Midpoint);
    assert!(
        midpoint.abs() < 0.01 * first_order.abs(),
        "midpoint {midpoint:e}"
    );
}

/// The thrust steps by `D` right after the sample at `t_k` (the command it triggers), so the
/// sample at `t_k` reads the old value and the one at `t_{k+1}` the new one, which held over
/// the whole interval: interpolating loses `D h / 2` of vertical velocity, the next sample's
/// value loses nothing.
#[test]
fn thrust_from_the_sample_closing_the_interval() {
    let d = -1.5;
    let vz_error = |input: AccelZInput| {
        let mut prm = shipped();
        prm.prediction.accel_z_input = input;
        let mut ekf = filter(&prm);
        for k in 0..=12 {
            // Steps after the sample at k = 6: samples 7.. read the new thrust.
            let az = if k <= 6 { -G } else { -G + d };
            ekf.predict_imu(
                k as f64 * H_S,
                Vector3::zeros(),
                Vector3::new(0.0, 0.0, az),
                None,
            )
            .unwrap();
        }
        // Truth: v_z_dot = g + a_z = D for 6 intervals.
        ekf.estimate().x[VZ] - d * 6.0 * H_S
    };
    let lag = -d * H_S / 2.0;
    let interpolated = vz_error(AccelZInput::Interpolated);
    assert!(
        (interpolated / lag - 1.0).abs() < 0.01,
        "interpolated {interpolated:e} vs {lag:e}"
    );
    let next = vz_error(AccelZInput::NextSample);
    assert!(next.abs() < 1e-9, "next sample {next:e}");
}

/// The robot's `u1` steps by `D` at a sample instant and is communicated as the input over
/// the step before each sample (as the sim does), with its speed: the interpolated `u1` loses
/// `D h / 2` of relative velocity, the speed difference nothing.
#[test]
fn target_acceleration_from_the_speed_change() {
    let d = 1.5;
    let vx_error = |input: TargetAccelInput| {
        let mut prm = shipped();
        prm.prediction.target_accel_input = input;
        let mut ekf = filter(&prm);
        for k in 0..=12 {
            let steps_after = (k as f64 - 6.0).max(0.0);
            let ff = TargetFeedforward {
                speed_mps: d * steps_after * H_S,
                accel_mps2: if k <= 6 { 0.0 } else { d },
                yaw_rate_radps: 0.0,
            };
            ekf.predict_imu(
                k as f64 * H_S,
                Vector3::zeros(),
                Vector3::new(0.0, 0.0, -G),
                Some(ff),
            )
            .unwrap();
        }
        // Relative velocity: minus the target's, which gained D over 6 intervals.
        ekf.estimate().x[VX] - (-d * 6.0 * H_S)
    };
    let lag = d * H_S / 2.0;
    let interpolated = vx_error(TargetAccelInput::Interpolated);
    assert!(
        (interpolated / lag - 1.0).abs() < 0.01,
        "interpolated {interpolated:e} vs {lag:e}"
    );
    let mean = vx_error(TargetAccelInput::SpeedDifference);
    assert!(mean.abs() < 1e-9, "speed difference {mean:e}");
}

/// An altimeter sample due at an IMU instant but delivered before that IMU sample: without
/// the lookahead its interval is propagated with the previous sample held (under `q = alpha
/// t` the pitch falls `alpha h^2 / 2` behind per such interval, for good); with it the
/// interval is re-propagated once the sample arrives, as if the altimeter had come after it.
#[test]
fn measurement_inside_an_interval_is_repropagated_with_the_closing_sample() {
    let alpha = 14.0;
    let n = 36;
    let theta_error = |lookahead: bool, altimeter_first: bool| {
        let mut prm = shipped();
        prm.prediction.measurement_lookahead = lookahead;
        let mut ekf = filter(&prm);
        let mut held = 0;
        for k in 0..=n {
            let t = k as f64 * H_S;
            let alt_due = k > 0 && k % 6 == 0;
            let imu = |ekf: &mut Ekf| {
                ekf.predict_imu(
                    t,
                    Vector3::new(0.0, alpha * t, 0.0),
                    Vector3::new(0.0, 0.0, -G),
                    None,
                )
                .unwrap()
            };
            if alt_due && altimeter_first {
                let _ = ekf.fuse_altimeter(t, 3.0);
                held += 1;
            }
            imu(&mut ekf);
            if alt_due && !altimeter_first {
                let _ = ekf.fuse_altimeter(t, 3.0);
            }
        }
        let t = n as f64 * H_S;
        (ekf.estimate().x[THETA] - 0.5 * alpha * t * t, held)
    };
    let (after, _) = theta_error(true, false);
    let (held_err, k) = theta_error(false, true);
    let lag = -(k as f64) * alpha * H_S * H_S / 2.0;
    assert!(
        ((held_err - after) / lag - 1.0).abs() < 0.05,
        "held {held_err:e} after {after:e} vs {lag:e}"
    );
    let (ahead, _) = theta_error(true, true);
    assert!(
        (ahead - after).abs() < 0.01 * lag.abs(),
        "lookahead {ahead:e} vs after {after:e}"
    );
}
