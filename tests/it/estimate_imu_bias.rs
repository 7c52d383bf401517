//! The bias-aware filter (`model = "imu_bias"`) against a kinematic truth: the quadrotor
//! sweeps back and forth across the edge of the robot's plate at constant height, with a
//! biased gyro and accelerometer, exact camera projections plus noise, and a sonar that sees
//! the plate while it is under its beam (the sensor model's own geometry).
//!
//! Checks: the gyro bias converges; the two-surface altimeter model keeps the height estimate
//! free of the plate/ground square wave that the ground-only model shows on the same data.

use crate::support::estimate::*;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tagloop::dynamics::{QuadState, PHI, THETA};
use tagloop::estimate::camera_model::{CameraModel, ZHEADING, ZSIZE, ZU, ZV};
use tagloop::estimate::*;
use tagloop::sensors::{true_range_m, PlateGeometry};

const PLATE_SIZE_M: f64 = 0.6;
const HEIGHT_M: f64 = 2.5;
const G: f64 = 9.81;
/// Sweep: `p_x = A sin(w t)`; the beam (2 deg half-angle, ~9 cm footprint) crosses the plate
/// edge (0.3 m from the centre) four times per period.
const AMPLITUDE_M: f64 = 0.6;
const PERIOD_S: f64 = 5.0;
const BEAM_DEG: f64 = 2.0;
const GYRO_BIAS: [f64; 3] = [0.012, -0.009, 0.006];
const ACCEL_BIAS_Z: f64 = 0.15;

struct Run {
    /// `(t, z error, z estimate)` at every IMU sample after the first fix.
    z: Vec<(f64, f64, f64)>,
    gyro_bias: Vector3<f64>,
    gyro_sigma: Vector3<f64>,
    /// Time from the first fix after which the roll/pitch gyro-bias error stayed within 20 %
    /// of their magnitude.
    settle_s: Option<f64>,
}

fn run(plate_echo: bool, seed: u64, duration_s: f64) -> Run {
    let mut p = EstimatorParams::load_default().expect("shipped estimator.toml");
    // The 15-state filter: this truth's IMU has no scale-factor error.
    p.imu_scale.enabled = false;
    p.altimeter.plate_echo = plate_echo;
    p.altimeter.beam_half_angle_deg = BEAM_DEG;
    // R for this test's camera (below: 0.1 px centre and size, 2 mrad heading noise), not the
    // apriltag table's 0.03 px, so the 4-sigma checks test the filter, not an R mismatch.
    if let Some(n) = p.camera.noise_by_size.as_mut() {
        n.center_floor_px = 0.1;
        n.size_floor_px = 0.1;
        n.heading_floor_rad = 0.002;
    }
    let cam = camera();
    let ekf = Ekf::new(&p, &cam, TAG_SIZE_M, PLATE_HEIGHT_M).unwrap();
    let mut ekf = ekf.with_plate(PLATE_SIZE_M).unwrap();
    assert_eq!(ekf.state_dim(), 15);
    let model = CameraModel::new(&cam, TAG_SIZE_M, CameraModelForm::Exact)
        .with_center_model(CenterModel::Diagonals);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let w = 2.0 * std::f64::consts::PI / PERIOD_S;
    let plate = PlateGeometry {
        north_m: 0.0,
        east_m: 0.0,
        heading_rad: 0.0,
        height_m: PLATE_HEIGHT_M,
        size_m: PLATE_SIZE_M,
    };
    // Truth at t: relative state (the tag at the origin, psi = psi_t = 0), body rate q and
    // the specific force.
    let truth = |t: f64| {
        let px = AMPLITUDE_M * (w * t).sin();
        let vx = AMPLITUDE_M * w * (w * t).cos();
        let ax = -AMPLITUDE_M * w * w * (w * t).sin();
        let jx = -AMPLITUDE_M * w * w * w * (w * t).cos();
        // Level flight: v_dot_x = -g tan(theta) (eq. 35 with a_z = -g / cos(theta)).
        let theta = (-ax / G).atan();
        let q = -jx / G / (1.0 + (ax / G).powi(2));
        let x = State::from_column_slice(&[px, 0.0, -HEIGHT_M, vx, 0.0, 0.0, 0.0, theta, 0.0]);
        (x, q, -G / theta.cos())
    };
    let (mut z, mut settle_s) = (Vec::new(), None);
    let imu_dt = 1.0 / IMU_HZ;
    let n = (duration_s * IMU_HZ) as usize;
    let mut first_fix = None;
    for k in 0..n {
        let t = k as f64 * imu_dt;
        let (x, q, az) = truth(t);
        let gyro = Vector3::new(0.0, q, 0.0)
            + Vector3::from(GYRO_BIAS)
            + Vector3::from_fn(|_, _| 3.7e-3 * gauss(&mut rng));
        let accel = Vector3::new(0.0, 0.0, az + ACCEL_BIAS_Z)
            + Vector3::from_fn(|_, _| 0.044 * gauss(&mut rng));
        ekf.predict_imu(t, gyro, accel, None).unwrap();
        // Camera at 30 Hz: exact projection plus 0.1 px / 0.2 px / 2 mrad noise.
        if k % 4 == 0 {
            let c = model.predict(&x).unwrap();
            let m = CameraMeasurement {
                center_px: [c[ZU] + 0.1 * gauss(&mut rng), c[ZV] + 0.1 * gauss(&mut rng)],
                heading_rad: Some(c[ZHEADING] + 0.002 * gauss(&mut rng)),
                size_px: Some(c[ZSIZE] + 0.1 * gauss(&mut rng)),
            };
            ekf.fuse_camera(t, &m);
        }
        // Sonar at 20 Hz: the sensor model's range (plate under the beam or ground).
        if k % 6 == 0 {
            let mut s =
                QuadState::at_rest(Vector3::new(x[PX], x[PY], x[PZ] - PLATE_HEIGHT_M), 0.0, 0.5);
            s.x[PHI] = x[6];
            s.x[THETA] = x[7];
            let r = true_range_m(&s, Some(&plate), BEAM_DEG.to_radians());
            ekf.fuse_altimeter(t, r + 0.01 * gauss(&mut rng));
        }
        let e = ekf.estimate();
        if ekf.status().initialized {
            first_fix.get_or_insert(t);
            z.push((t, e.x[PZ] - x[PZ], e.x[PZ]));
            let b = e.imu_bias.unwrap();
            let (est, tru) = (b.gyro_radps.xy(), Vector3::from(GYRO_BIAS).xy());
            let ok = (est - tru).norm() < 0.2 * tru.norm();
            match (ok, settle_s) {
                (true, None) => settle_s = Some(t - first_fix.unwrap_or(t)),
                (false, Some(_)) => settle_s = None,
                _ => {}
            }
        }
    }
    let b = ekf.estimate().imu_bias.unwrap();
    Run {
        z,
        gyro_bias: b.gyro_radps,
        gyro_sigma: b.gyro_sigma_radps,
        settle_s,
    }
}

/// Largest change of the height estimate between consecutive IMU samples after `t0`, and the
/// RMS height error.
fn z_stats(r: &Run, t0: f64) -> (f64, f64) {
    let after: Vec<&(f64, f64, f64)> = r.z.iter().filter(|s| s.0 >= t0).collect();
    let jump = after
        .windows(2)
        .map(|w| (w[1].2 - w[0].2).abs())
        .fold(0.0, f64::max);
    let rms = (after.iter().map(|s| s.1 * s.1).sum::<f64>() / after.len() as f64).sqrt();
    (jump, rms)
}

#[test]
fn plate_edge_crossings_give_no_square_wave() {
    let two = run(true, 3, 20.0);
    let ground_only = run(false, 3, 20.0);
    let (jump2, rms2) = z_stats(&two, 3.0);
    let (jump1, rms1) = z_stats(&ground_only, 3.0);
    println!(
        "two surfaces: z RMS {:.2} cm, largest step {:.2} cm; ground only: {:.2} cm, {:.2} cm",
        rms2 * 100.0,
        jump2 * 100.0,
        rms1 * 100.0,
        jump1 * 100.0
    );
    // With the right surface the height error is the sonar's and camera's: 1 cm sonar noise
    // and a few mm from the tag size, so well under 2 cm. The true height is constant, so a
    // step between two IMU samples is one sonar update's correction K nu <= nu: beyond 2 cm
    // (2 sigma of the sonar, taken with gain 1) it would be a jump, not noise.
    assert!(rms2 < 0.02, "two-surface z RMS {rms2}");
    assert!(jump2 < 0.02, "two-surface largest z step {jump2}");
    // The same data with the ground-only model: the plate's 0.3 m offset either pulls the
    // estimate (square wave) or is gated and re-admitted (jumps) — the test can see both.
    assert!(
        rms1 > 2.0 * rms2 || jump1 > 3.0 * jump2,
        "ground-only model should show the square wave: rms {rms1} vs {rms2}, jump {jump1} vs {jump2}"
    );
}

#[test]
fn gyro_bias_converges() {
    let r = run(true, 5, 20.0);
    let truth = Vector3::from(GYRO_BIAS);
    println!(
        "gyro bias est {:?} sigma {:?} truth {:?}, within 20 % after {:?} s",
        r.gyro_bias, r.gyro_sigma, truth, r.settle_s
    );
    // Every axis within 4 sigma of its own uncertainty (consistency). Roll and pitch biases
    // are observed through the attitude the camera pins down: within 20 % of their magnitude
    // within 15 s of the first fix. The yaw bias trades against the target's own turning
    // (a heading random walk of 0.22 rad/sqrt(s) without feedforward), so it stays near its
    // prior here; only its consistency is checked.
    for i in 0..3 {
        let e = (r.gyro_bias[i] - truth[i]).abs();
        assert!(
            e < 4.0 * r.gyro_sigma[i],
            "axis {i}: error {e} sigma {}",
            r.gyro_sigma[i]
        );
    }
    assert!((r.gyro_bias.xy() - truth.xy()).norm() < 0.2 * truth.xy().norm());
    assert!(
        r.settle_s.is_some_and(|s| s < 15.0),
        "settle {:?}",
        r.settle_s
    );
}
