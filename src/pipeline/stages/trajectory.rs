//! The kinematic truth the render source flies: hover with a sway, a circle over the robot,
//! or a landing descent, with the IMU samples that go with it.

use crate::camera::{QuadPose, TargetPose};
use crate::scenario::Scenario;
use crate::sensors::ImuSample;
use nalgebra::Vector3;

/// The kinematic truth the source renders.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trajectory {
    /// Robot at rest; the quadrotor sways `sway_m` around the point `height_m` above it with
    /// angular frequency `omega_radps` (a circle of radius `sway_m`).
    Hover {
        /// Height above the robot, m.
        height_m: f64,
        /// Radius of the sway circle, m.
        sway_m: f64,
        /// Angular frequency of the sway, rad/s.
        omega_radps: f64,
    },
    /// Robot on a circle of radius `radius_m` at `speed_mps` (turning left); the quadrotor
    /// holds `height_m` above it, yaw fixed, so the tag turns in the image.
    Circle {
        /// Height held above the robot, m.
        height_m: f64,
        /// Radius of the robot's circle, m.
        radius_m: f64,
        /// The robot's speed along the circle, m/s.
        speed_mps: f64,
    },
    /// A landing approach: the robot drives a straight line north at `speed_mps`; the
    /// quadrotor, over the tag, descends from `start_height_m` to `final_height_m` (above
    /// the ground, as the other trajectories' heights) in
    /// `descent_s` on a half-cosine (at rest in height at both ends), then holds. Low down
    /// the tracker hands over to the landing pad's nested tag, as in the sim.
    Descent {
        /// Start height above the tag, m.
        start_height_m: f64,
        /// Height held after the descent, m.
        final_height_m: f64,
        /// Duration of the descent, s.
        descent_s: f64,
        /// The robot's speed, m/s.
        speed_mps: f64,
    },
}

/// The truth at one instant.
#[derive(Debug, Clone, Copy)]
pub struct TruthSample {
    /// The quadrotor's pose and body rates.
    pub quad: QuadPose,
    /// The robot's pose, speed and turn rate.
    pub target: TargetPose,
    /// Specific force along body z (the accelerometer's `a_z = -F/m`), m/s^2.
    pub accel_z_mps2: f64,
    /// Robot's acceleration along its heading (`u1`) and turn rate (`u2`).
    pub robot_u1_mps2: f64,
    /// Robot's turn rate (`u2`), rad/s.
    pub robot_u2_radps: f64,
}

impl Trajectory {
    /// For a scenario: a landing scenario's descent (from its start height to the
    /// supervisor's final height above the tag plane, `plate_height_m` up, at 60 % of its
    /// descent-rate cap, over the robot at the speed its profile reaches), `hover` (0.15 m
    /// sway at 0.5 rad/s), anything else a circle of 2 m at 0.5 m/s; all from the scenario's
    /// start height.
    pub fn for_scenario(scenario: &Scenario, plate_height_m: f64) -> Self {
        let height_m = scenario.quad.height_m;
        if let Some(l) = &scenario.landing {
            let sup = &l.supervisor;
            let final_height_m = (sup.final_height_m + plate_height_m).min(height_m);
            // Half-cosine: the mean rate is 2/pi of the peak; the peak is 60 % of the cap.
            let peak_mps = 0.6 * sup.max_descent_rate_mps;
            let descent_s = std::f64::consts::FRAC_PI_2 * (height_m - final_height_m) / peak_mps;
            return Trajectory::Descent {
                start_height_m: height_m,
                final_height_m,
                descent_s: descent_s.max(1e-3),
                speed_mps: cruise_speed_mps(scenario),
            };
        }
        match scenario.name.as_str() {
            "hover" => Trajectory::Hover {
                height_m,
                sway_m: 0.15,
                omega_radps: 0.5,
            },
            _ => Trajectory::Circle {
                height_m,
                radius_m: 2.0,
                speed_mps: 0.5,
            },
        }
    }

    /// Positions, velocities and accelerations (NED, m) of the quadrotor and the robot, the
    /// robot's heading, speed and turn rate.
    fn kinematics(&self, t: f64) -> ([Vector3<f64>; 3], [Vector3<f64>; 3], f64, f64, f64) {
        match *self {
            Trajectory::Hover {
                height_m,
                sway_m: a,
                omega_radps: w,
            } => {
                let (s, c) = (w * t).sin_cos();
                let quad = [
                    Vector3::new(a * s, a * (c - 1.0), -height_m),
                    Vector3::new(a * w * c, -a * w * s, 0.0),
                    Vector3::new(-a * w * w * s, -a * w * w * c, 0.0),
                ];
                let robot = [Vector3::zeros(); 3];
                (quad, robot, 0.0, 0.0, 0.0)
            }
            Trajectory::Circle {
                height_m,
                radius_m: r,
                speed_mps: v,
            } => {
                let w = v / r;
                let (s, c) = (w * t).sin_cos();
                let robot = [
                    Vector3::new(r * s, r * (1.0 - c), 0.0),
                    Vector3::new(v * c, v * s, 0.0),
                    Vector3::new(-v * w * s, v * w * c, 0.0),
                ];
                let mut quad = robot;
                quad[0].z = -height_m;
                (quad, robot, w * t, v, w)
            }
            Trajectory::Descent {
                start_height_m: h0,
                final_height_m: h1,
                descent_s: big_t,
                speed_mps: v,
            } => {
                let robot = [
                    Vector3::new(v * t, 0.0, 0.0),
                    Vector3::new(v, 0.0, 0.0),
                    Vector3::zeros(),
                ];
                let mut quad = robot;
                let (h, h_dot, h_ddot) = if t < big_t {
                    let w = std::f64::consts::PI / big_t;
                    let (s, c) = (w * t).sin_cos();
                    let a = 0.5 * (h0 - h1);
                    (h1 + a * (1.0 + c), -a * w * s, -a * w * w * c)
                } else {
                    (h1, 0.0, 0.0)
                };
                // NED: down is minus the height.
                quad[0].z = -h;
                quad[1].z = -h_dot;
                quad[2].z = -h_ddot;
                (quad, robot, 0.0, v, 0.0)
            }
        }
    }

    /// Attitude (yaw 0) that produces the horizontal acceleration `a` (NED) with thrust
    /// only: eq. (16)'s translational part with `psi = 0`: `a_n = -g tan(theta)`,
    /// `a_e = g tan(phi) / cos(theta)`.
    fn attitude(a: &Vector3<f64>, g: f64) -> (f64, f64) {
        // Thrust also carries the vertical acceleration: the tilt balances `g - a_d`.
        let g = g - a.z;
        let theta = (-a.x / g).atan();
        let phi = (a.y * theta.cos() / g).atan();
        (phi, theta)
    }

    /// The truth at `t_s`.
    pub fn sample(&self, t_s: f64, g: f64) -> TruthSample {
        let (q, r, heading, speed, turn) = self.kinematics(t_s);
        let (phi, theta) = Self::attitude(&q[2], g);
        // Body rates from the Euler-angle rates (eq. 3 inverted, psi_dot = 0), by central
        // differences of the attitude.
        let h = 1e-4;
        let (p1, t1) = Self::attitude(&self.kinematics(t_s + h).0[2], g);
        let (p0, t0) = Self::attitude(&self.kinematics(t_s - h).0[2], g);
        let (phi_dot, theta_dot) = ((p1 - p0) / (2.0 * h), (t1 - t0) / (2.0 * h));
        let rates = [phi_dot, phi.cos() * theta_dot, -phi.sin() * theta_dot];
        let quad = QuadPose::at(q[0], [phi, theta, 0.0]).moving(q[1], rates);
        let mut target = TargetPose::at(r[0].x, r[0].y, heading);
        target.speed_mps = speed;
        target.turn_rate_rad_s = turn;
        TruthSample {
            quad,
            target,
            accel_z_mps2: -(g - q[2].z) / (phi.cos() * theta.cos()),
            robot_u1_mps2: 0.0,
            robot_u2_radps: turn,
        }
    }

    /// The IMU sample at `t_s` (noise-free: gyro = body rates, accel = `(0, 0, -F/m)`).
    pub fn imu(&self, t_s: f64, g: f64) -> ImuSample {
        let s = self.sample(t_s, g);
        ImuSample {
            t_s,
            gyro_radps: Vector3::from(s.quad.body_rates_rad_s),
            accel_mps2: Vector3::new(0.0, 0.0, s.accel_z_mps2),
        }
    }
}

/// The speed a scenario's robot settles at: its profile run for 20 s from rest.
fn cruise_speed_mps(scenario: &Scenario) -> f64 {
    let mut robot = crate::dynamics::Robot::new(
        scenario.robot.trajectory.clone(),
        crate::dynamics::RobotState {
            north_m: 0.0,
            east_m: 0.0,
            speed_mps: 0.0,
            heading_rad: 0.0,
        },
    );
    let dt_s = 0.01;
    for k in 0..2000 {
        robot.step(f64::from(k) * dt_s, dt_s);
    }
    let v = robot.state.speed_mps;
    if v.is_finite() {
        v
    } else {
        0.0
    }
}
