//! The estimator's accuracy scenario on simulated pixel measurements (the closed loop with
//! rendered frames is `sim_closed_loop.rs`): a quadrotor hovering 3 m over a ground robot that
//! drives a 3 m circle at 1 m/s; 640x480 camera at 30 Hz with 30 ms latency; IMU at 120 Hz;
//! altimeter at 20 Hz. The truth here is this test's own generator, independent of the filter's model:
//! inertial NED point-mass dynamics with thrust along body -z (eqs. 16-17 without drag),
//! first-order attitude tracking of a position controller, body rates from eq. (7), the
//! sensors of `models/sensors.toml`, and the tag's four corners projected through the camera
//! with 0.3 px detector noise per coordinate (centre = intersection of the diagonals, size =
//! sqrt of the quad area, heading = centre to the middle of the top edge, as a detector
//! computes them).
//!
//! Run with `--nocapture` to see the RMSE table.

use crate::support::estimate::*;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tagloop::estimate::camera_model::{heading_from_points, size_from_corners};
use tagloop::estimate::*;
use tagloop::frames::{self, wrap_angle};

const TRUTH_HZ: f64 = 1200.0;
const IMU_EVERY: usize = 10; // 120 Hz
const CAMERA_EVERY: usize = 40; // 30 Hz
const CAMERA_PHASE: usize = 3; // captures 2.5 ms after an IMU sample
const ALT_EVERY: usize = 60; // 20 Hz
const LATENCY_S: f64 = 0.030;
const CORNER_NOISE_PX: f64 = 0.3;
const DURATION_S: f64 = 60.0;
const SCORE_FROM_S: f64 = 5.0;

/// Ground robot on a circle of radius 3 m, accelerating to 1 m/s over the first 2 s.
struct Robot {
    pos: [f64; 2],
    heading: f64,
    speed: f64,
}

impl Robot {
    const RADIUS_M: f64 = 3.0;
    fn controls(&self, t: f64) -> (f64, f64) {
        let u1 = if t < 2.0 { 0.5 } else { 0.0 };
        (u1, self.speed / Self::RADIUS_M)
    }
    fn step(&mut self, t: f64, dt: f64) {
        let (u1, u2) = self.controls(t);
        self.pos[0] += self.speed * self.heading.cos() * dt;
        self.pos[1] += self.speed * self.heading.sin() * dt;
        self.heading = wrap_angle(self.heading + u2 * dt);
        self.speed = (self.speed + u1 * dt).min(1.0);
    }
    fn accel(&self, t: f64) -> [f64; 2] {
        let (u1, u2) = self.controls(t);
        let (s, c) = self.heading.sin_cos();
        [u1 * c - self.speed * u2 * s, u1 * s + self.speed * u2 * c]
    }
}

/// Quadrotor truth in NED.
struct Quad {
    pos: Vector3<f64>,
    vel: Vector3<f64>,
    att: Vector3<f64>,
    rates: Vector3<f64>,
    specific_force_z: f64,
}

#[derive(Default)]
struct Errors {
    horiz: Vec<f64>,
    vert: Vec<f64>,
    roll: Vec<f64>,
    pitch: Vec<f64>,
    heading: Vec<f64>,
    vel: Vec<f64>,
}

fn run(seed: u64, with_ff: bool, params: &EstimatorParams) -> (Errors, Status) {
    let g = 9.81;
    let plate = PLATE_HEIGHT_M;
    let cam = camera();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut ekf = Ekf::new(params, &cam, TAG_SIZE_M, plate).unwrap();
    let mut robot = Robot {
        pos: [Robot::RADIUS_M, 0.0],
        heading: std::f64::consts::FRAC_PI_2,
        speed: 0.0,
    };
    let mut quad = Quad {
        pos: Vector3::new(Robot::RADIUS_M, 0.0, -(plate + 3.0)),
        vel: Vector3::zeros(),
        att: Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        rates: Vector3::zeros(),
        specific_force_z: -g,
    };
    let dt = 1.0 / TRUTH_HZ;
    let steps = (DURATION_S * TRUTH_HZ) as usize;
    let mut pending: Vec<(f64, f64, CameraMeasurement)> = Vec::new();
    let mut err = Errors::default();
    let (tau_att, tau_yaw) = (0.08, 0.4);
    for k in 0..steps {
        let t = k as f64 * dt;
        // --- controller of the truth (knows the truth; the filter only sees sensors) ---
        let am = robot.accel(t);
        let (sm, cm) = robot.heading.sin_cos();
        let mdot = [robot.speed * cm, robot.speed * sm];
        let (kp, kd) = (2.0, 2.5);
        let a_des = Vector3::new(
            am[0] + kp * (robot.pos[0] - quad.pos.x) + kd * (mdot[0] - quad.vel.x),
            am[1] + kp * (robot.pos[1] - quad.pos.y) + kd * (mdot[1] - quad.vel.y),
            kp * (-(plate + 3.0) - quad.pos.z) - kd * quad.vel.z,
        );
        // Thrust direction from eq. (34): R_v^v1 (a - g e3) = F/m (-c_phi s_theta, s_phi, -c_phi c_theta).
        let thrust = a_des - Vector3::new(0.0, 0.0, g);
        let f_m = thrust.norm();
        let a1 = frames::vehicle1_from_vehicle(quad.att.z) * thrust;
        let phi_d = (a1.y / f_m).asin();
        let theta_d = (-a1.x).atan2(-a1.z);
        let psi_d = robot.heading + 0.15 * (0.4 * t).sin();
        let (_, u2) = robot.controls(t);
        let euler_rate = Vector3::new(
            (phi_d - quad.att.x) / tau_att,
            (theta_d - quad.att.y) / tau_att,
            u2 + 0.06 * (0.4 * t).cos() + wrap_angle(psi_d - quad.att.z) / tau_yaw,
        );
        quad.rates = frames::body_rates_from_euler_rates(quad.att.x, quad.att.y) * euler_rate;
        quad.specific_force_z = -f_m;

        // --- sensors at this instant ---
        if k % IMU_EVERY == 0 {
            let gyro = quad.rates + Vector3::from_fn(|_, _| 0.005 * gauss(&mut rng));
            let accel = Vector3::new(0.0, 0.0, quad.specific_force_z)
                + Vector3::from_fn(|_, _| 0.03 * gauss(&mut rng));
            let (u1, u2) = robot.controls(t);
            let ff = with_ff.then_some(TargetFeedforward {
                speed_mps: robot.speed,
                accel_mps2: if robot.speed < 1.0 { u1 } else { 0.0 },
                yaw_rate_radps: u2,
            });
            ekf.predict_imu(t, gyro, accel, ff).unwrap();
            // Deliver frames whose latency has elapsed.
            pending.sort_by(|a, b| a.0.total_cmp(&b.0));
            while pending.first().is_some_and(|(due, _, _)| *due <= t + 1e-9) {
                let (_, tc, m) = pending.remove(0);
                ekf.fuse_camera(tc, &m);
            }
            // Score against the truth relative state.
            let e = ekf.estimate();
            if t >= SCORE_FROM_S {
                let tag = Vector3::new(robot.pos[0], robot.pos[1], -plate);
                let p = frames::vehicle1_from_vehicle(quad.att.z) * (quad.pos - tag);
                let v = frames::vehicle1_from_vehicle(quad.att.z)
                    * (quad.vel - Vector3::new(mdot[0], mdot[1], 0.0));
                err.horiz.push((e.x[PX] - p.x).hypot(e.x[PY] - p.y));
                err.vert.push(e.x[PZ] - p.z);
                err.roll.push(e.x[PHI] - quad.att.x);
                err.pitch.push(e.x[THETA] - quad.att.y);
                err.heading
                    .push(wrap_angle(e.x[PSI] - (quad.att.z - robot.heading)));
                err.vel.push((e.velocity_mps() - v).norm());
            }
        }
        if k % ALT_EVERY == 0 {
            let range =
                -quad.pos.z / (quad.att.x.cos() * quad.att.y.cos()) + 0.01 * gauss(&mut rng);
            ekf.fuse_altimeter(t, range);
        }
        if k % CAMERA_EVERY == CAMERA_PHASE {
            if let Some(m) = detect(&cam, &quad, &robot, plate, &mut rng) {
                pending.push((t + LATENCY_S, t, m));
            }
        }

        // --- integrate the truth over dt (semi-implicit Euler at 1.2 kHz) ---
        let r_vb = frames::vehicle_from_body(quad.att.x, quad.att.y, quad.att.z);
        let acc = Vector3::new(0.0, 0.0, g) + r_vb * Vector3::new(0.0, 0.0, quad.specific_force_z);
        quad.vel += acc * dt;
        quad.pos += quad.vel * dt;
        quad.att += euler_rate * dt;
        quad.att.z = wrap_angle(quad.att.z);
        robot.step(t, dt);
    }
    (err, ekf.status())
}

/// Simulated detector: the true corners projected through the camera, plus noise.
fn detect(
    cam: &tagloop::camera::Camera,
    quad: &Quad,
    robot: &Robot,
    plate: f64,
    rng: &mut ChaCha8Rng,
) -> Option<CameraMeasurement> {
    let r = frames::body_from_vehicle(quad.att.x, quad.att.y, quad.att.z);
    let tag = Vector3::new(robot.pos[0], robot.pos[1], -plate);
    let (s, c) = robot.heading.sin_cos();
    let half = TAG_SIZE_M / 2.0;
    let fwd = Vector3::new(c, s, 0.0) * half;
    let right = Vector3::new(-s, c, 0.0) * half;
    let mut px = |pt: Vector3<f64>| -> Option<[f64; 2]> {
        let q = cam.project_body(&(r * (pt - quad.pos)))?;
        cam.in_image(q).then_some([
            q[0] + CORNER_NOISE_PX * gauss(rng),
            q[1] + CORNER_NOISE_PX * gauss(rng),
        ])
    };
    let fl = px(tag + fwd - right)?;
    let fr = px(tag + fwd + right)?;
    let br = px(tag - fwd + right)?;
    let bl = px(tag - fwd - right)?;
    // Centre: intersection of the diagonals fl-br and fr-bl.
    let (d1, d2) = (
        [br[0] - fl[0], br[1] - fl[1]],
        [bl[0] - fr[0], bl[1] - fr[1]],
    );
    let den = d1[0] * d2[1] - d1[1] * d2[0];
    let w = [fr[0] - fl[0], fr[1] - fl[1]];
    let a = (w[0] * d2[1] - w[1] * d2[0]) / den;
    let center = [fl[0] + a * d1[0], fl[1] + a * d1[1]];
    let top = [(fl[0] + fr[0]) / 2.0, (fl[1] + fr[1]) / 2.0];
    Some(CameraMeasurement {
        center_px: center,
        heading_rad: Some(heading_from_points(center, top)),
        size_px: Some(size_from_corners(&[fl, fr, br, bl])),
    })
}

/// Prints the RMSEs (and the last run's counters) and returns horizontal and vertical
/// position (m), roll and pitch (deg) RMSE.
fn report(name: &str, e: &Errors, s: &Status) -> [f64; 4] {
    let deg = 180.0 / std::f64::consts::PI;
    let (h, v, r, p) = (
        rms(&e.horiz),
        rms(&e.vert),
        rms(&e.roll) * deg,
        rms(&e.pitch) * deg,
    );
    println!(
        "{name}: RMSE horizontal {:.2} cm, vertical {:.2} cm, roll {r:.3} deg, pitch {p:.3} deg, heading {:.3} deg, velocity {:.3} m/s; camera fused {}, gated {}, init {} reacq {}",
        h * 100.0,
        v * 100.0,
        rms(&e.heading) * deg,
        rms(&e.vel),
        s.counters.accepted(Source::Camera),
        s.counters.rejected(Source::Camera, Rejection::Gate),
        s.counters.initializations,
        s.counters.reacquisitions,
    );
    [h, v, r, p]
}

#[test]
fn circle_scenario_meets_the_accuracy_target() {
    let p = params();
    for with_ff in [false, true] {
        let mut all = Errors::default();
        let mut last = None;
        for seed in 0..3 {
            let (e, s) = run(100 + seed, with_ff, &p);
            assert!(s.valid, "estimate must be valid at the end");
            assert_eq!(s.counters.initializations, 1);
            assert_eq!(s.counters.reacquisitions, 0);
            all.horiz.extend(e.horiz);
            all.vert.extend(e.vert);
            all.roll.extend(e.roll);
            all.pitch.extend(e.pitch);
            all.heading.extend(e.heading);
            all.vel.extend(e.vel);
            last = Some(s);
        }
        let name = if with_ff {
            "feedforward"
        } else {
            "no feedforward"
        };
        let [h, v, r, pt] = report(name, &all, &last.unwrap());
        // The accuracy targets: < 3 cm horizontal, < 2 cm vertical, roll/pitch < 0.5 deg.
        assert!(h < 0.03, "{name}: horizontal RMSE {h}");
        assert!(v < 0.02, "{name}: vertical RMSE {v}");
        assert!(r < 0.5 && pt < 0.5, "{name}: roll {r} pitch {pt} deg");
    }
}

#[test]
fn model_variants_on_the_circle() {
    // The same scenario (no feedforward) with the comparison models of section 6.6.
    let base = params();
    let mut variants: Vec<(&str, EstimatorParams)> = vec![("default (full, exact)", base.clone())];
    let mut p = base.clone();
    p.prediction.frame_rotation = false;
    variants.push(("no frame rotation", p));
    let mut p = base.clone();
    p.prediction.model = ModelForm::SmallAngle;
    variants.push(("small-angle prediction", p));
    let mut p = base.clone();
    p.camera.model = CameraModelForm::SmallAngle;
    variants.push(("small-angle camera", p));
    let mut p = base.clone();
    p.camera.heading_enabled = false;
    p.camera.size_enabled = false;
    variants.push(("centre + altimeter only", p));
    let mut results = Vec::new();
    for (name, p) in &variants {
        let (e, s) = run(100, false, p);
        results.push((name, report(name, &e, &s)));
    }
    let default = results[0].1;
    assert!(default[0] < 0.03 && default[1] < 0.02);
    // The exact pixel model is worth having: the small-angle one (which neglects the
    // second-order tilt terms of the projection) is less accurate horizontally.
    let small_camera = results[3].1;
    assert!(
        default[0] < small_camera[0],
        "exact {} vs small-angle camera {}",
        default[0],
        small_camera[0]
    );
}
