//! A PID controller as section 7 uses it: derivative on the measurement (or a measured rate),
//! clamping anti-windup, output limits, and an external "actuator saturated" signal that stops
//! the integrator.

use serde::{Deserialize, Serialize};

/// PID gains and limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain.
    pub ki: f64,
    /// Derivative gain, on the measured rate.
    pub kd: f64,
    /// Symmetric output limit (|u| <= limit).
    pub limit: f64,
}

/// `u = kp e - kd y_dot + ki int(e)`, with `e = r - y`. The derivative acts on the measurement
/// so a step in the reference does not kick the output (section 7.2's `-k_d p` form).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pid {
    /// Gains and output limit.
    pub gains: PidGains,
    integral: f64,
}

impl Pid {
    /// A PID with an empty integrator.
    pub fn new(gains: PidGains) -> Self {
        Self {
            gains,
            integral: 0.0,
        }
    }

    /// Empties the integrator.
    pub fn reset(&mut self) {
        self.integral = 0.0;
    }

    /// The integrator state `int(e)`.
    pub(crate) fn integral(&self) -> f64 {
        self.integral
    }

    /// One update. `error = r - y`, `rate = dy/dt` (measured or estimated), `dt_s` the step,
    /// `hold` true while a downstream actuator is saturated. Non-finite inputs leave the
    /// integrator untouched and return `None`, so NaN never enters the loop state.
    pub fn update(&mut self, error: f64, rate: f64, dt_s: f64, hold: bool) -> Option<f64> {
        if !(error.is_finite() && rate.is_finite() && dt_s.is_finite()) {
            return None;
        }
        let g = self.gains;
        let unsat = g.kp * error - g.kd * rate + g.ki * self.integral;
        let saturated = unsat.abs() >= g.limit;
        // Clamping anti-windup: integrate only when neither this output nor the actuator is
        // saturated, or when integrating would pull the output back inside its limit.
        let pulls_back = unsat.signum() != (g.ki * error).signum();
        if g.ki != 0.0 && ((!saturated && !hold) || pulls_back) {
            self.integral += error * dt_s;
        }
        let u = g.kp * error - g.kd * rate + g.ki * self.integral;
        Some(u.clamp(-g.limit, g.limit))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pi_removes_a_constant_disturbance_on_a_double_integrator() {
        // y'' = u + d: the integral must cancel d exactly in steady state.
        let mut pid = Pid::new(PidGains {
            kp: 4.0,
            ki: 2.0,
            kd: 3.0,
            limit: 100.0,
        });
        let (mut y, mut v, d, dt) = (1.0, 0.0, -0.5, 0.001);
        for _ in 0..40_000 {
            let u = pid.update(0.0 - y, v, dt, false).unwrap();
            v += (u + d) * dt;
            y += v * dt;
        }
        assert!(y.abs() < 1e-6, "steady-state error {y}");
        assert!((pid.integral() * 2.0 + d).abs() < 1e-5);
    }

    #[test]
    fn integrator_stops_while_saturated() {
        let mut pid = Pid::new(PidGains {
            kp: 1.0,
            ki: 1.0,
            kd: 0.0,
            limit: 0.5,
        });
        for _ in 0..1000 {
            assert_eq!(pid.update(10.0, 0.0, 0.01, false), Some(0.5));
        }
        assert_eq!(pid.integral(), 0.0, "wound up while the output was clamped");
        let mut pid = Pid::new(PidGains {
            kp: 0.01,
            ki: 1.0,
            kd: 0.0,
            limit: 100.0,
        });
        pid.update(1.0, 0.0, 0.1, true);
        assert_eq!(
            pid.integral(),
            0.0,
            "wound up while the actuator was saturated"
        );
    }

    #[test]
    fn nan_is_refused() {
        let mut pid = Pid::new(PidGains {
            kp: 1.0,
            ki: 1.0,
            kd: 1.0,
            limit: 1.0,
        });
        assert_eq!(pid.update(f64::NAN, 0.0, 0.01, false), None);
        assert_eq!(pid.update(0.0, f64::INFINITY, 0.01, false), None);
        assert_eq!(pid.integral(), 0.0);
    }
}
