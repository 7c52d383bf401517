//! The scale-factor filter (`[imu_scale] enabled = true`, 17 states) against a kinematic
//! truth whose IMU has known z scale factors: a level quadrotor over a resting tag, yawing
//! with a sinusoidal rate (so `s_gz r` differs from a constant bias) and bobbing vertically
//! (so `s_az a_z` differs from one), with exact camera projections, a ground sonar and white
//! noise at exactly the filter's figures (every random source seeded).
//!
//! Checks: with a known scale factor the estimate converges (the scale sigmas fall well below
//! their prior and the estimates are within 3 sigma of the truth); in a 20-run Monte Carlo
//! with the truth drawn from the filter's own priors, the NEES of the four affected states
//! (`b_gz`, `b_az`, `s_gz`, `s_az`) at the end of the runs is inside its chi-square bounds.
//! The option off is covered by the goldens (`tests/golden_*`: unchanged bit for bit).

use crate::support::estimate::*;
use nalgebra::{SMatrix, SVector, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tagloop::estimate::camera_model::{CameraModel, ZHEADING, ZSIZE, ZU, ZV};
use tagloop::estimate::imu_scale::{NXS, SAZ, SGZ};
use tagloop::estimate::params::ImuScaleParams;
use tagloop::estimate::*;

const G: f64 = 9.81;
const HEIGHT_M: f64 = 3.0;
/// Yaw rate `R sin(w t)`: 0.6 rad/s, 8 s period (0.76 rad of yaw swing).
const YAW_RATE_RADPS: f64 = 0.6;
const YAW_PERIOD_S: f64 = 8.0;
/// Vertical bob `A sin(w t)`: 0.5 m, 3 s period (2.2 m/s^2 of specific-force swing).
const BOB_M: f64 = 0.5;
const BOB_PERIOD_S: f64 = 3.0;
/// The filter's and the truth's noise: camera sigmas (constant, no table), sonar sigma and the
/// IMU's densities (per-sample sigma = density sqrt(rate)).
const PIXEL_SIGMA_PX: f64 = 0.1;
const SIZE_SIGMA_PX: f64 = 0.1;
const HEADING_SIGMA_RAD: f64 = 0.002;
const SONAR_SIGMA_M: f64 = 0.01;
const GYRO_DENSITY: f64 = 3.3936957677667e-4;
const ACCEL_DENSITY: f64 = 4.0e-3;

fn params(scale_sigma: f64) -> EstimatorParams {
    let mut p = EstimatorParams::load_default().expect("shipped estimator.toml");
    p.camera.noise_by_size = None;
    p.camera.pixel_sigma_px = PIXEL_SIGMA_PX;
    p.camera.size_sigma_px = SIZE_SIGMA_PX;
    p.camera.heading_sigma_rad = HEADING_SIGMA_RAD;
    p.altimeter.sigma_m = SONAR_SIGMA_M;
    p.altimeter.plate_echo = false;
    // The truth has constant biases, a robot exactly at rest and no force but thrust and
    // gravity: the shipped allowances for bias walks, the communicated target's residuals
    // and unmodelled acceleration would make the filter pessimistic here (measured: the
    // four states' NEES 1.2 for 4 dof with them), so they are set to round-off size and the
    // model matches the truth.
    p.imu_bias.gyro_bias_rw_psd_rad2_per_s3 = 1e-16;
    p.imu_bias.accel_bias_rw_psd_m2_per_s5 = 1e-16;
    p.process_noise.target_accel_psd_ff_m2_per_s3 = 1e-10;
    p.process_noise.target_yaw_rate_psd_ff_rad2_per_s = 1e-12;
    p.imu_bias.unmodelled_accel_psd_m2_per_s3 = Some(1e-10);
    p.imu_bias.unmodelled_accel_vz_psd_m2_per_s3 = Some(1e-10);
    // The truth's specific force is smooth between samples (a bob, not the sim's
    // instantaneous motors, for which the shipped file takes the thrust from the closing
    // sample): interpolate it, as for an airframe with motor lag. With "next_sample" the
    // half-sample lead made these four states' NEES 2.46 for 4 dof, below the bounds.
    p.prediction.accel_z_input = AccelZInput::Interpolated;
    // No input steps either: that model adds the second moment of each sample-to-sample
    // change of the specific force to the velocity covariance, for the sim's motors that
    // jump between samples; this truth is smooth, so every change is sensor noise the white
    // noise already covers (measured over 100 runs: the four states' NEES 3.36 with it,
    // 3.59 without, for 4 dof).
    p.process_noise.input_steps = false;
    p.imu_scale = ImuScaleParams {
        enabled: true,
        gyro_z_sigma: scale_sigma,
        accel_z_sigma: scale_sigma,
        ..Default::default()
    };
    p
}

struct Truth {
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    /// `(s_gz, s_az)`.
    scale: [f64; 2],
}

struct Run {
    x: SVector<f64, NX_MAX>,
    p: SMatrix<f64, NX_MAX, NX_MAX>,
    /// The filter's truth vector at the end (navigation, biases, scale factors).
    truth: SVector<f64, NX_MAX>,
}

fn run(prm: &EstimatorParams, truth: &Truth, seed: u64, duration_s: f64) -> Run {
    let cam = camera();
    let mut ekf = Ekf::new(prm, &cam, TAG_SIZE_M, PLATE_HEIGHT_M).unwrap();
    assert_eq!(ekf.state_dim(), NXS);
    let model = CameraModel::new(&cam, TAG_SIZE_M, prm.camera.model)
        .with_center_model(prm.camera.center_model);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (wy, wb) = (
        2.0 * std::f64::consts::PI / YAW_PERIOD_S,
        2.0 * std::f64::consts::PI / BOB_PERIOD_S,
    );
    // Level, over the tag (relative x, y = 0), tag heading 0: psi_rel = psi.
    let state_at = |t: f64| {
        let psi = YAW_RATE_RADPS / wy * (1.0 - (wy * t).cos());
        let pz = -HEIGHT_M + BOB_M * (wb * t).sin();
        let vz = BOB_M * wb * (wb * t).cos();
        let mut x = State::zeros();
        x[PZ] = pz;
        x[VZ] = vz;
        x[PSI] = psi;
        // Rate about body z, and the specific force along it (NED down acceleration minus g).
        let r = YAW_RATE_RADPS * (wy * t).sin();
        let az = -BOB_M * wb * wb * (wb * t).sin() - G;
        (x, r, az)
    };
    let gyro_sigma = GYRO_DENSITY * IMU_HZ.sqrt();
    let accel_sigma = ACCEL_DENSITY * IMU_HZ.sqrt();
    let n = (duration_s * IMU_HZ) as usize;
    let mut last = State::zeros();
    for k in 0..n {
        let t = k as f64 / IMU_HZ;
        let (x, r, az) = state_at(t);
        last = x;
        let w = Vector3::new(0.0, 0.0, (1.0 + truth.scale[0]) * r);
        let f = Vector3::new(0.0, 0.0, (1.0 + truth.scale[1]) * az);
        let gyro = w + truth.gyro_bias + Vector3::from_fn(|_, _| gyro_sigma * gauss(&mut rng));
        let accel = f + truth.accel_bias + Vector3::from_fn(|_, _| accel_sigma * gauss(&mut rng));
        // The resting robot communicates its (zero) motion, as the sim's robot does: without
        // it the filter lets the target's heading and velocity random-walk, and the heading
        // and height would not tell the gyro's scale from the target's turning.
        let ff = TargetFeedforward {
            speed_mps: 0.0,
            accel_mps2: 0.0,
            yaw_rate_radps: 0.0,
        };
        ekf.predict_imu(t, gyro, accel, Some(ff)).unwrap();
        if k % 4 == 0 {
            let c = model.predict(&x).unwrap();
            let m = CameraMeasurement {
                center_px: [
                    c[ZU] + PIXEL_SIGMA_PX * gauss(&mut rng),
                    c[ZV] + PIXEL_SIGMA_PX * gauss(&mut rng),
                ],
                heading_rad: Some(c[ZHEADING] + HEADING_SIGMA_RAD * gauss(&mut rng)),
                size_px: Some(c[ZSIZE] + SIZE_SIGMA_PX * gauss(&mut rng)),
            };
            ekf.fuse_camera(t, &m);
        }
        if k % 6 == 0 {
            // Level over flat ground: the range is the height above the ground.
            let range = -x[PZ] + PLATE_HEIGHT_M + SONAR_SIGMA_M * gauss(&mut rng);
            ekf.fuse_altimeter(t, range);
        }
    }
    let est = ekf.estimate();
    let mut t = SVector::<f64, NX_MAX>::zeros();
    t.fixed_rows_mut::<NX>(0).copy_from(&last);
    t.fixed_rows_mut::<3>(BGX).copy_from(&truth.gyro_bias);
    t.fixed_rows_mut::<3>(BAX).copy_from(&truth.accel_bias);
    t[SGZ] = truth.scale[0];
    t[SAZ] = truth.scale[1];
    Run {
        x: est.full.x,
        p: est.full.p,
        truth: t,
    }
}

/// NEES of the states `idx` with their marginal covariance.
fn nees_of(r: &Run, idx: &[usize; 4]) -> f64 {
    let e = SVector::<f64, 4>::from_fn(|i, _| r.truth[idx[i]] - r.x[idx[i]]);
    let p = SMatrix::<f64, 4, 4>::from_fn(|i, j| r.p[(idx[i], idx[j])]);
    e.dot(&p.cholesky().expect("positive definite").solve(&e))
}

/// A 1 % gyro and -1 % accelerometer z scale factor (1 sigma of a 1 % prior) are learned in
/// 20 s of yawing and bobbing: the sigmas fall to under a third of the prior and the
/// estimates are within 3 sigma of the truth.
#[test]
fn known_scale_factors_are_estimated() {
    let sigma = 0.01;
    let truth = Truth {
        gyro_bias: Vector3::new(0.004, -0.006, 0.005),
        accel_bias: Vector3::new(0.0, 0.0, 0.1),
        scale: [0.01, -0.01],
    };
    let r = run(&params(sigma), &truth, 11, 20.0);
    for (i, name) in [(SGZ, "s_gz"), (SAZ, "s_az")] {
        let sd = r.p[(i, i)].sqrt();
        let err = r.x[i] - r.truth[i];
        assert!(
            sd < sigma / 3.0,
            "{name}: sigma {sd:.2e} not below a third of the prior {sigma}"
        );
        assert!(
            err.abs() < 3.0 * sd,
            "{name}: estimate {:.5} vs truth {:.5} (sigma {sd:.2e})",
            r.x[i],
            r.truth[i]
        );
    }
    // The biases are then estimated as biases, not as bias plus scale times the input.
    for (i, name) in [(BGZ, "b_gz"), (BAZ, "b_az")] {
        let sd = r.p[(i, i)].sqrt();
        let err = r.x[i] - r.truth[i];
        assert!(
            err.abs() < 3.0 * sd,
            "{name}: error {err:.2e}, sigma {sd:.2e}"
        );
    }
}

/// 60 runs with the truth drawn from the filter's priors (biases from the turn-on spreads,
/// scale factors from 0.5 %): the mean 4-dof NEES of `b_gz, b_az, s_gz, s_az` at the end of
/// the runs lies inside the two-sided 99 % bounds of the average of 60 chi-square(4)
/// variables (99 % rather than 95 % so that the test fails for a real inconsistency, not one
/// time in twenty). 60 runs, not 20: the mean of 20 has a standard deviation of 0.63 for 4
/// dof, and this test's first 20 noise seeds sat 1.7 of those below their 100-run mean
/// (2.43 against 3.59), so 20 runs tested the seeds more than the filter.
#[test]
fn affected_states_are_consistent_over_runs() {
    let sigma = 0.005;
    let prm = params(sigma);
    let runs = 60;
    let idx = [BGZ, BAZ, SGZ, SAZ];
    let mut draw = ChaCha8Rng::seed_from_u64(2024);
    let mut sum = 0.0;
    for k in 0..runs {
        let bg = prm.imu_bias.gyro_bias_sigma_radps;
        let ba = prm.imu_bias.accel_bias_sigma_mps2;
        let truth = Truth {
            gyro_bias: Vector3::from_fn(|_, _| bg * gauss(&mut draw)),
            accel_bias: Vector3::from_fn(|_, _| ba * gauss(&mut draw)),
            scale: [sigma * gauss(&mut draw), sigma * gauss(&mut draw)],
        };
        let r = run(&prm, &truth, 100 + k, 12.0);
        sum += nees_of(&r, &idx);
    }
    let mean = sum / runs as f64;
    let [lo, hi] = consistency::nees_bounds(4, runs as usize, 0.99);
    assert!(
        (lo..=hi).contains(&mean),
        "mean NEES {mean:.2} of b_gz, b_az, s_gz, s_az outside [{lo:.2}, {hi:.2}]"
    );
}
