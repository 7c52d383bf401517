//! What a run records step by step: the log row of every control update and the estimator's
//! consistency record (NEES and NIS, bias estimates against the true biases).

use crate::control::ControlOutput;
use serde::Serialize;

/// One log row, written at every control update (the IMU rate).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct LogRow {
    /// Sim time of the control update, s.
    pub t_s: f64,
    /// Quadrotor's true position, NED, m.
    pub quad_ned_m: [f64; 3],
    /// Quadrotor's true attitude `[phi, theta, psi]`, rad.
    pub quad_euler_rad: [f64; 3],
    /// Robot's true position `[north, east]`, m.
    pub robot_ne_m: [f64; 2],
    /// Robot's true heading, rad.
    pub robot_heading_rad: f64,
    /// Truth relative state (crate convention): p (v1), p_dot (v1), phi, theta, psi_rel.
    pub truth_x: [f64; 9],
    /// EKF state and 1-sigma.
    pub est_x: [f64; 9],
    /// 1-sigma of each state of `est_x`.
    pub est_sigma: [f64; 9],
    /// The filter has a fix on the tag not older than the lost timeout
    /// ([`crate::estimate::Estimate::valid`]).
    pub est_valid: bool,
    /// A camera frame has initialised the filter's relative position at least once.
    pub est_initialized: bool,
    /// NEES of the filter's whole state (9 or 15) against truth (NaN before the first fix).
    pub nees: f64,
    /// Latest camera measurement (NaN when none): centre u, v (px), size (px), heading (rad).
    pub meas: [f64; 4],
    /// Latest camera frame's truth centre, px.
    pub meas_truth_center: [f64; 2],
    /// NIS of the latest tag-centre update (2 dof), NaN if none.
    pub center_nis: f64,
    /// The controller's output at this update.
    pub control: ControlOutput,
    /// PWM command of each motor, clamped to `[0, 1]`.
    pub pwm: [f64; 4],
    /// Whether any motor's command was clamped.
    pub saturated: bool,
    /// The altitude loop's height setpoint, m (NaN while a landing commands a descent rate).
    pub height_setpoint_m: f64,
}

/// Per-sample consistency data of a run, beside the log (one entry per IMU sample after the
/// first fix for the bias rows; one per update for the NIS lists).
#[derive(Debug, Clone, Default)]
pub struct Consistency {
    /// State dimension of the filter (9 or 15).
    pub state_dim: usize,
    /// `(t_s, bias)` rows: estimated gyro / accelerometer bias and their sigma, and the truth.
    pub bias: Vec<BiasRow>,
    /// Centre NIS (2 dof) of every camera update.
    pub nis_camera: Vec<f64>,
    /// Altimeter NIS of the fused readings, and the gated count.
    pub altimeter: crate::estimate::consistency::AltimeterNis,
    /// NIS (1 dof each) of the heading and size parts of every camera update.
    pub nis_heading: Vec<f64>,
    /// NIS (1 dof) of the size part of every camera update.
    pub nis_size: Vec<f64>,
    /// Per-state `e_i^2 / P_ii` summed over the settled steps, and their count (the NEES's
    /// diagnosis by state, [`crate::estimate::FullState::normalized_errors_sq`]).
    pub nees_by_state_sum: Vec<f64>,
    /// Settled steps summed in `nees_by_state_sum`.
    pub nees_by_state_n: u64,
}

/// Estimated and true IMU biases at one time.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct BiasRow {
    /// Sim time, s.
    pub t_s: f64,
    /// Estimated gyro bias, body frame, rad/s.
    pub gyro_est_radps: [f64; 3],
    /// 1-sigma of the estimated gyro bias, rad/s.
    pub gyro_sigma_radps: [f64; 3],
    /// True gyro bias, body frame, rad/s.
    pub gyro_true_radps: [f64; 3],
    /// Estimated accelerometer bias, body frame, m/s^2.
    pub accel_est_mps2: [f64; 3],
    /// 1-sigma of the estimated accelerometer bias, m/s^2.
    pub accel_sigma_mps2: [f64; 3],
    /// True accelerometer bias, body frame, m/s^2.
    pub accel_true_mps2: [f64; 3],
}
