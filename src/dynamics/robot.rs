//! The ground robot: the unicycle of section 7.6, driven by a trajectory profile.
//!
//! `m_n' = V_t cos psi_t`, `m_e' = V_t sin psi_t`, `V_t' = u1`, `psi_t' = u2`. Profiles choose
//! `u1` (m/s^2) and `u2` (rad/s) as functions of time and state; the same `u1, u2` are what a
//! feedforward controller would be told over the radio.

use crate::params::{self, FieldError, Validate};
use serde::{Deserialize, Serialize};

/// Robot state in the inertial frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RobotState {
    /// North position, NED, m.
    pub north_m: f64,
    /// East position, NED, m.
    pub east_m: f64,
    /// Forward speed `V_t`, m/s.
    pub speed_mps: f64,
    /// Heading `psi_t`, rad.
    pub heading_rad: f64,
}

/// The robot's control signals at an instant.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RobotInput {
    /// `u1 = dV_t/dt`, m/s^2.
    pub u1: f64,
    /// `u2 = dpsi_t/dt`, rad/s.
    pub u2: f64,
}

/// Trajectory profiles for scenario files (`[robot] profile = "circle"`, ...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "profile", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Profile {
    /// Stands still.
    Stationary,
    /// Constant speed, constant heading.
    Line {
        /// Speed, m/s.
        speed_mps: f64,
    },
    /// Constant speed on a circle of `radius_m`, counter-clockwise seen from above when
    /// `clockwise` is false (NED: a left turn is negative `u2`).
    Circle {
        /// Radius, m.
        radius_m: f64,
        /// Speed, m/s.
        speed_mps: f64,
        /// Turn right (clockwise seen from above, positive `u2`).
        #[serde(default)]
        clockwise: bool,
    },
    /// Alternating full circles left and right (a figure eight).
    Figure8 {
        /// Radius of each circle, m.
        radius_m: f64,
        /// Speed, m/s.
        speed_mps: f64,
    },
    /// Drives at `speed_mps` for `go_s`, brakes at `accel_mps2`, stands for `stop_s`, repeats.
    StopAndGo {
        /// Cruise speed, m/s.
        speed_mps: f64,
        /// Magnitude of the acceleration and braking, m/s^2.
        accel_mps2: f64,
        /// Length of the driving phase (acceleration included), s.
        go_s: f64,
        /// Length of the stopping phase (braking included), s.
        stop_s: f64,
    },
    /// Piecewise-constant `(t_s, u1, u2)` rows; each row holds until the next row's time.
    Scripted {
        /// Speed at t = 0, m/s.
        #[serde(default)]
        initial_speed_mps: f64,
        /// Rows `[t_s, u1 (m/s^2), u2 (rad/s)]`, in increasing time; zero input before the first.
        table: Vec<[f64; 3]>,
    },
}

impl Profile {
    /// Speed at t = 0.
    pub fn initial_speed(&self) -> f64 {
        match self {
            Profile::Stationary | Profile::StopAndGo { .. } => 0.0,
            Profile::Line { speed_mps }
            | Profile::Circle { speed_mps, .. }
            | Profile::Figure8 { speed_mps, .. } => *speed_mps,
            Profile::Scripted {
                initial_speed_mps, ..
            } => *initial_speed_mps,
        }
    }

    /// `u1, u2` at time `t_s` for the robot in state `s`.
    pub fn input(&self, t_s: f64, s: &RobotState) -> RobotInput {
        match self {
            Profile::Stationary | Profile::Line { .. } => RobotInput::default(),
            Profile::Circle {
                radius_m,
                speed_mps,
                clockwise,
            } => {
                // NED with z down: a positive yaw rate turns right (clockwise from above).
                let sign = if *clockwise { 1.0 } else { -1.0 };
                RobotInput {
                    u1: 0.0,
                    u2: sign * speed_mps / radius_m,
                }
            }
            Profile::Figure8 {
                radius_m,
                speed_mps,
            } => {
                let loop_s = 2.0 * std::f64::consts::PI * radius_m / speed_mps;
                let sign = if ((t_s / loop_s).floor() as i64) % 2 == 0 {
                    -1.0
                } else {
                    1.0
                };
                RobotInput {
                    u1: 0.0,
                    u2: sign * speed_mps / radius_m,
                }
            }
            Profile::StopAndGo {
                speed_mps,
                accel_mps2,
                go_s,
                stop_s,
            } => {
                let phase = t_s % (go_s + stop_s);
                let target = if phase < *go_s { *speed_mps } else { 0.0 };
                // Bang-bang toward the phase's target speed, exact to within one step.
                let err = target - s.speed_mps;
                let u1 = if err.abs() < 1e-9 {
                    0.0
                } else {
                    accel_mps2.copysign(err)
                };
                RobotInput { u1, u2: 0.0 }
            }
            Profile::Scripted { table, .. } => {
                let row = table.iter().rev().find(|r| r[0] <= t_s);
                row.map(|r| RobotInput { u1: r[1], u2: r[2] })
                    .unwrap_or_default()
            }
        }
    }
}

impl Profile {
    /// The speed the profile cruises at: its `speed_mps`, a scripted table's settled speed
    /// (0 for a table that never settles), 0 standing still.
    pub fn cruise_speed(&self) -> f64 {
        match self {
            Profile::Stationary => 0.0,
            Profile::Line { speed_mps }
            | Profile::Circle { speed_mps, .. }
            | Profile::Figure8 { speed_mps, .. }
            | Profile::StopAndGo { speed_mps, .. } => *speed_mps,
            Profile::Scripted {
                initial_speed_mps,
                table,
            } => {
                if table.last().is_some_and(|r| r[1] != 0.0) {
                    return 0.0;
                }
                *initial_speed_mps
                    + table
                        .windows(2)
                        .map(|w| w[0][1] * (w[1][0] - w[0][0]))
                        .sum::<f64>()
            }
        }
    }

    /// The same profile driven at cruise speed `v_mps` (a sweep's `robot_speed_mps`): the
    /// speed of `line`, `circle`, `figure8` and `stop_and_go` is replaced (the circle keeps its
    /// radius, so the yaw rate scales with the speed); a `scripted` table keeps its times and
    /// has every row's `u1` and its initial speed scaled so that the speed it settles at is
    /// `v_mps`. A robot that stands still, or a table that never settles (its last row
    /// accelerates) or settles at rest, has no cruise speed to scale.
    pub fn with_cruise_speed(&self, v_mps: f64) -> Result<Profile, FieldError> {
        const FIELD: &str = "robot_speed_mps";
        if !v_mps.is_finite() {
            return Err(FieldError::new(
                FIELD,
                format!("must be finite, got {v_mps}"),
            ));
        }
        let mut p = self.clone();
        match &mut p {
            Profile::Stationary => {
                return Err(FieldError::new(
                    FIELD,
                    "the scenario's robot is stationary: it has no speed to set",
                ))
            }
            Profile::Line { speed_mps }
            | Profile::Circle { speed_mps, .. }
            | Profile::Figure8 { speed_mps, .. }
            | Profile::StopAndGo { speed_mps, .. } => *speed_mps = v_mps,
            Profile::Scripted {
                initial_speed_mps,
                table,
            } => {
                if table.last().is_some_and(|r| r[1] != 0.0) {
                    return Err(FieldError::new(
                        FIELD,
                        "the scripted table's last row accelerates (u1 != 0): the robot never \
                         settles at a speed that could be scaled",
                    ));
                }
                let cruise = *initial_speed_mps
                    + table
                        .windows(2)
                        .map(|w| w[0][1] * (w[1][0] - w[0][0]))
                        .sum::<f64>();
                if cruise.is_nan() || cruise.abs() <= 1e-9 {
                    return Err(FieldError::new(
                        FIELD,
                        format!(
                            "the scripted table settles at {cruise} m/s: there is no cruise \
                             speed to scale"
                        ),
                    ));
                }
                let k = v_mps / cruise;
                *initial_speed_mps *= k;
                for r in table.iter_mut() {
                    r[1] *= k;
                }
            }
        }
        p.validate()?;
        Ok(p)
    }
}

impl Validate for Profile {
    fn validate(&self) -> Result<(), FieldError> {
        match self {
            Profile::Stationary => Ok(()),
            Profile::Line { speed_mps } => params::in_range("speed_mps", *speed_mps, -20.0, 20.0),
            Profile::Circle {
                radius_m,
                speed_mps,
                ..
            }
            | Profile::Figure8 {
                radius_m,
                speed_mps,
            } => {
                params::positive("radius_m", *radius_m)?;
                params::positive("speed_mps", *speed_mps)?;
                params::in_range("speed_mps", *speed_mps, 0.0, 20.0)
            }
            Profile::StopAndGo {
                speed_mps,
                accel_mps2,
                go_s,
                stop_s,
            } => {
                params::in_range("speed_mps", *speed_mps, 0.0, 20.0)?;
                params::positive("accel_mps2", *accel_mps2)?;
                params::in_range(
                    "accel_mps2",
                    *accel_mps2,
                    0.0,
                    crate::limits::MAX_ROBOT_ACCEL_MPS2,
                )?;
                params::positive("go_s", *go_s)?;
                params::non_negative("stop_s", *stop_s)
            }
            Profile::Scripted {
                initial_speed_mps,
                table,
            } => {
                use crate::limits::{
                    MAX_ROBOT_ACCEL_MPS2, MAX_ROBOT_SPEED_MPS, MAX_ROBOT_YAW_RATE_RADPS,
                };
                params::in_range(
                    "initial_speed_mps",
                    *initial_speed_mps,
                    -MAX_ROBOT_SPEED_MPS,
                    MAX_ROBOT_SPEED_MPS,
                )?;
                let mut last = f64::NEG_INFINITY;
                for (i, row) in table.iter().enumerate() {
                    params::all_finite(&format!("table[{i}]"), row)?;
                    params::in_range(
                        &format!("table[{i}][1] (u1, m/s^2)"),
                        row[1],
                        -MAX_ROBOT_ACCEL_MPS2,
                        MAX_ROBOT_ACCEL_MPS2,
                    )?;
                    params::in_range(
                        &format!("table[{i}][2] (u2, rad/s)"),
                        row[2],
                        -MAX_ROBOT_YAW_RATE_RADPS,
                        MAX_ROBOT_YAW_RATE_RADPS,
                    )?;
                    if row[0] <= last {
                        return Err(FieldError::new(
                            format!("table[{i}]"),
                            "times must be strictly increasing",
                        ));
                    }
                    last = row[0];
                }
                Ok(())
            }
        }
    }
}

/// The unicycle, section 7.6.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    /// Current state.
    pub state: RobotState,
    /// The trajectory profile that chooses `u1, u2`.
    pub profile: Profile,
    /// The input in force over the current step (what feedforward is told).
    pub input: RobotInput,
}

impl Robot {
    /// A robot at `start` driving `profile` (the start speed is the profile's initial speed).
    pub fn new(profile: Profile, start: RobotState) -> Self {
        let mut state = start;
        state.speed_mps = profile.initial_speed();
        let input = profile.input(0.0, &state);
        Self {
            state,
            profile,
            input,
        }
    }

    /// Section 7.6 unicycle right-hand side.
    fn derivative(s: &RobotState, u: &RobotInput) -> [f64; 4] {
        let (sh, ch) = s.heading_rad.sin_cos();
        [s.speed_mps * ch, s.speed_mps * sh, u.u1, u.u2]
    }

    /// Advances from `t_s` to `t_s + dt_s` with RK4, inputs held over the step. A stop-and-go
    /// brake never overshoots zero speed.
    pub fn step(&mut self, t_s: f64, dt_s: f64) {
        let mut u = self.profile.input(t_s, &self.state);
        if let Profile::StopAndGo {
            speed_mps,
            go_s,
            stop_s,
            ..
        } = &self.profile
        {
            let phase = t_s % (go_s + stop_s);
            let target = if phase < *go_s { *speed_mps } else { 0.0 };
            let err = target - self.state.speed_mps;
            if (u.u1 * dt_s).abs() > err.abs() {
                u.u1 = err / dt_s;
            }
        }
        self.input = u;
        let s = self.state;
        let add = |s: &RobotState, k: &[f64; 4], h: f64| RobotState {
            north_m: s.north_m + k[0] * h,
            east_m: s.east_m + k[1] * h,
            speed_mps: s.speed_mps + k[2] * h,
            heading_rad: s.heading_rad + k[3] * h,
        };
        let k1 = Self::derivative(&s, &u);
        let k2 = Self::derivative(&add(&s, &k1, dt_s / 2.0), &u);
        let k3 = Self::derivative(&add(&s, &k2, dt_s / 2.0), &u);
        let k4 = Self::derivative(&add(&s, &k3, dt_s), &u);
        let k: [f64; 4] =
            std::array::from_fn(|i| (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) / 6.0);
        self.state = add(&s, &k, dt_s);
        self.state.heading_rad = crate::frames::wrap_angle(self.state.heading_rad);
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn cruise_speed_scales_every_profile_or_says_why_not() {
        let line = Profile::Line { speed_mps: 1.0 };
        assert_eq!(
            line.with_cruise_speed(2.5).unwrap(),
            Profile::Line { speed_mps: 2.5 }
        );
        // land-moving's table: 0.5 m/s^2 for 2 s, then hold: settles at 1 m/s.
        let ramp = Profile::Scripted {
            initial_speed_mps: 0.0,
            table: vec![[0.0, 0.5, 0.0], [2.0, 0.0, 0.0]],
        };
        let fast = ramp.with_cruise_speed(2.0).unwrap();
        let mut s = RobotState::default();
        let dt = 1e-3;
        for k in 0..5000 {
            let u = fast.input(k as f64 * dt, &s);
            s.speed_mps += u.u1 * dt;
        }
        // Euler over piecewise-constant rows is exact up to the row edge's one step (0.5 mm/s
        // per m/s^2 of u1 at dt = 1 ms).
        assert!((s.speed_mps - 2.0).abs() < 2e-3, "{}", s.speed_mps);
        assert!(Profile::Stationary.with_cruise_speed(1.0).is_err());
        let never = Profile::Scripted {
            initial_speed_mps: 0.0,
            table: vec![[0.0, 0.5, 0.0]],
        };
        let e = never.with_cruise_speed(1.0).unwrap_err();
        assert_eq!(e.field, "robot_speed_mps");
        assert!(line.with_cruise_speed(f64::NAN).is_err());
    }
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn circle_closes_on_itself_with_the_right_radius() {
        let (r, v) = (3.0, 1.0);
        let mut robot = Robot::new(
            Profile::Circle {
                radius_m: r,
                speed_mps: v,
                clockwise: false,
            },
            RobotState::default(),
        );
        let period = 2.0 * PI * r / v;
        let dt = 0.001;
        let n = (period / dt).round() as usize;
        let mut max_dist: f64 = 0.0;
        for i in 0..n {
            robot.step(i as f64 * dt, dt);
            max_dist = max_dist.max(robot.state.north_m.hypot(robot.state.east_m));
        }
        // RK4 at 1 kHz: global error far below 1e-6 m; the period rounding to whole steps
        // leaves at most v * dt / 2 = 0.5 mm of arc.
        let end = robot.state.north_m.hypot(robot.state.east_m);
        assert!(end < 1e-3, "did not close: {end}");
        assert!((max_dist - 2.0 * r).abs() < 1e-3, "diameter {max_dist}");
        // Counter-clockwise seen from above (north up, east right) = heading decreasing.
        assert!(robot.input.u2 < 0.0);
    }

    #[test]
    fn stop_and_go_stops_exactly() {
        let mut robot = Robot::new(
            Profile::StopAndGo {
                speed_mps: 1.0,
                accel_mps2: 2.0,
                go_s: 2.0,
                stop_s: 1.0,
            },
            RobotState::default(),
        );
        let dt = 0.001;
        let mut min_speed: f64 = 0.0;
        for i in 0..3000 {
            robot.step(i as f64 * dt, dt);
            min_speed = min_speed.min(robot.state.speed_mps);
            if (1000..2000).contains(&i) {
                assert!((robot.state.speed_mps - 1.0).abs() < 1e-9);
            }
        }
        assert!(min_speed >= -1e-12, "brake overshot: {min_speed}");
        assert!(robot.state.speed_mps.abs() < 1e-9);
    }

    #[test]
    fn scripted_holds_rows() {
        let p = Profile::Scripted {
            initial_speed_mps: 0.0,
            table: vec![[0.0, 1.0, 0.0], [2.0, 0.0, 0.5]],
        };
        assert!(p.validate().is_ok());
        let s = RobotState::default();
        assert_eq!(p.input(1.0, &s), RobotInput { u1: 1.0, u2: 0.0 });
        assert_eq!(p.input(2.5, &s), RobotInput { u1: 0.0, u2: 0.5 });
        let bad = Profile::Scripted {
            initial_speed_mps: 0.0,
            table: vec![[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
        };
        assert_eq!(bad.validate().unwrap_err().field, "table[1]");
    }

    #[test]
    fn figure8_returns_to_start() {
        let (r, v) = (2.0, 1.0);
        let mut robot = Robot::new(
            Profile::Figure8 {
                radius_m: r,
                speed_mps: v,
            },
            RobotState::default(),
        );
        let dt = 0.0005;
        let n = (2.0 * 2.0 * PI * r / v / dt).round() as usize;
        let mut max_east: f64 = 0.0;
        let mut min_east: f64 = 0.0;
        for i in 0..n {
            robot.step(i as f64 * dt, dt);
            max_east = max_east.max(robot.state.east_m);
            min_east = min_east.min(robot.state.east_m);
        }
        assert!(robot.state.north_m.hypot(robot.state.east_m) < 5e-3);
        // The two loops lie on opposite sides of the start.
        assert!(max_east > 1.9 * r && min_east < -1.9 * r);
    }
}
