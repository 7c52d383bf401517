//! Landing supervisor: when to descend, how fast, and when to give up and climb back.
//!
//! Consumes, at the control rate, the time, the time of the tracker's last fix and the estimated
//! relative state; produces the altitude command for the section 7 loops and the phase. While the
//! tag is trusted the height set point is held by the vision altitude loop of eq. (72)
//! (`eps_s^d = f S / h_d`); the descent ramps `eps_s^d` geometrically (`d eps_s^d / dt =
//! eps_s^d / tau`, a constant time to contact), capped by a descent-rate limit. Below
//! `final_height_m` the tag's size stops being a good height sensor (it overflows the image), so
//! the last part is a constant descent rate on the estimated height, centred on the tag, as PX4
//! and ArduPilot precision landing do.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Tuning of the landing supervisor (`[landing]` in a landing scenario).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandingParams {
    /// Horizontal error below which the quadrotor counts as centred over the tag, m.
    pub settle_radius_m: f64,
    /// Relative horizontal speed below which it counts as settled, m/s.
    pub settle_speed_mps: f64,
    /// Time it must stay centred and slow before the descent starts, s.
    pub settle_time_s: f64,
    /// Time constant of the geometric `eps_s` ramp, s.
    pub descent_time_constant_s: f64,
    /// Largest descent rate of the set point, m/s.
    pub max_descent_rate_mps: f64,
    /// Height above the plate where the constant-rate final descent takes over, m.
    pub final_height_m: f64,
    /// Descent rate of the final segment, m/s (what the feet meet the plate with).
    pub final_descent_rate_mps: f64,
    /// Below this height the landing is committed: a lost tag no longer aborts it, m.
    pub commit_height_m: f64,
    /// Abort when the horizontal error exceeds this during the descent, m.
    pub abort_radius_m: f64,
    /// Abort when no fix arrived for this long during the descent, s.
    pub lost_timeout_s: f64,
    /// Attempts before giving up (the first descent counts as one).
    pub max_attempts: u32,
    /// Height to climb back to after an abort, m; also the rate the climb uses, m/s.
    pub climb_height_m: f64,
    /// Climb rate after an abort, m/s.
    pub climb_rate_mps: f64,
}

/// Where the landing is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Tracking at the start height until centred and slow for `settle_time_s`.
    Settle,
    /// Vision descent on the `eps_s` ramp.
    Descend,
    /// Constant-rate descent on the estimated height to contact.
    Final,
    /// Aborted: climbing back to `climb_height_m`.
    Climb,
    /// Out of attempts: holding `climb_height_m`.
    GaveUp,
}

/// What the altitude loop should do.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum AltitudeCommand {
    /// Hold this height above the tag, m (the eq. (72) loop on `eps_s^d = f S / h`).
    Height(f64),
    /// Descend at this rate relative to the tag, m/s (positive down).
    DescentRate(f64),
}

/// The estimate the supervisor reads at one control update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LandingInput {
    /// Time of the update, s.
    pub t_s: f64,
    /// Time of the tracker's most recent fix, if any.
    pub last_fix_s: Option<f64>,
    /// Estimated relative position and velocity (vehicle-1 frame, `p_z < 0` above the tag).
    pub rel_pos_m: Vector3<f64>,
    /// Estimated relative velocity, vehicle-1, m/s.
    pub rel_vel_mps: Vector3<f64>,
}

/// The landing state machine.
#[derive(Debug, Clone)]
pub struct Landing {
    params: LandingParams,
    phase: Phase,
    attempts: u32,
    height_sp_m: f64,
    centred_since_s: Option<f64>,
}

impl Landing {
    /// Start settling at `start_height_m` above the tag.
    pub fn new(params: LandingParams, start_height_m: f64) -> Self {
        Self {
            params,
            phase: Phase::Settle,
            attempts: 0,
            height_sp_m: start_height_m,
            centred_since_s: None,
        }
    }

    /// The supervisor's current phase.
    pub(crate) fn phase(&self) -> Phase {
        self.phase
    }

    /// Descents started so far (aborted ones included).
    pub fn attempts(&self) -> u32 {
        self.attempts
    }

    fn lost(&self, inp: &LandingInput) -> bool {
        inp.last_fix_s
            .is_none_or(|t| inp.t_s - t > self.params.lost_timeout_s)
    }

    fn abort(&mut self) {
        self.phase = if self.attempts >= self.params.max_attempts {
            Phase::GaveUp
        } else {
            Phase::Climb
        };
        self.centred_since_s = None;
    }

    /// One update at the control rate.
    pub fn update(&mut self, inp: &LandingInput, dt_s: f64) -> AltitudeCommand {
        let p = self.params;
        let height_m = -inp.rel_pos_m.z;
        let err_m = inp.rel_pos_m.xy().norm();
        let speed_mps = inp.rel_vel_mps.xy().norm();
        let lost = self.lost(inp);
        match self.phase {
            Phase::Settle => {
                let centred =
                    !lost && err_m <= p.settle_radius_m && speed_mps <= p.settle_speed_mps;
                self.centred_since_s = match (centred, self.centred_since_s) {
                    (false, _) => None,
                    (true, None) => Some(inp.t_s),
                    (true, since) => since,
                };
                if self
                    .centred_since_s
                    .is_some_and(|t0| inp.t_s - t0 >= p.settle_time_s)
                {
                    self.phase = Phase::Descend;
                    self.attempts += 1;
                }
            }
            Phase::Descend | Phase::Final => {
                let committed = height_m <= p.commit_height_m;
                if !committed && (lost || err_m > p.abort_radius_m) {
                    self.abort();
                } else if self.phase == Phase::Descend {
                    // d(eps_d)/dt = eps_d / tau  <=>  dh_d/dt = -h_d / tau, capped.
                    let rate =
                        (self.height_sp_m / p.descent_time_constant_s).min(p.max_descent_rate_mps);
                    self.height_sp_m = (self.height_sp_m - rate * dt_s).max(p.final_height_m);
                    if self.height_sp_m <= p.final_height_m && height_m <= p.final_height_m {
                        self.phase = Phase::Final;
                    }
                }
            }
            Phase::Climb => {
                self.height_sp_m =
                    (self.height_sp_m + p.climb_rate_mps * dt_s).min(p.climb_height_m);
                if self.height_sp_m >= p.climb_height_m {
                    self.phase = Phase::Settle;
                }
            }
            Phase::GaveUp => {
                self.height_sp_m =
                    (self.height_sp_m + p.climb_rate_mps * dt_s).min(p.climb_height_m);
            }
        }
        match self.phase {
            Phase::Final => AltitudeCommand::DescentRate(p.final_descent_rate_mps),
            _ => AltitudeCommand::Height(self.height_sp_m),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: LandingParams = LandingParams {
        settle_radius_m: 0.05,
        settle_speed_mps: 0.05,
        settle_time_s: 1.0,
        descent_time_constant_s: 2.0,
        max_descent_rate_mps: 0.5,
        final_height_m: 0.4,
        final_descent_rate_mps: 0.2,
        commit_height_m: 0.25,
        abort_radius_m: 0.2,
        lost_timeout_s: 0.3,
        max_attempts: 2,
        climb_height_m: 3.0,
        climb_rate_mps: 1.0,
    };
    const DT: f64 = 0.01;

    fn input(t_s: f64, h: f64, x: f64, fix: bool) -> LandingInput {
        LandingInput {
            t_s,
            last_fix_s: fix.then_some(t_s),
            rel_pos_m: Vector3::new(x, 0.0, -h),
            rel_vel_mps: Vector3::zeros(),
        }
    }

    /// A plant that follows the height set point exactly (and the final rate when told),
    /// with a tracker whose last fix time is remembered across calls.
    struct Harness {
        l: Landing,
        t: f64,
        h: f64,
        last_fix: Option<f64>,
    }

    impl Harness {
        fn new() -> Self {
            Self {
                l: Landing::new(P, 3.0),
                t: 0.0,
                h: 3.0,
                last_fix: None,
            }
        }

        fn fly(&mut self, until_s: f64, x: f64, fix: bool) {
            while self.t < until_s - 1e-9 {
                self.t += DT;
                if fix {
                    self.last_fix = Some(self.t);
                }
                let inp = LandingInput {
                    t_s: self.t,
                    last_fix_s: self.last_fix,
                    rel_pos_m: Vector3::new(x, 0.0, -self.h),
                    rel_vel_mps: Vector3::zeros(),
                };
                self.h = match self.l.update(&inp, DT) {
                    AltitudeCommand::Height(hd) => hd,
                    AltitudeCommand::DescentRate(v) => self.h - v * DT,
                };
            }
        }

        /// Step (centred, with or without fixes) while `keep` holds, and for the catch-all
        /// predicate until the height passes below the commit height; at most 30 s.
        fn fly_while(&mut self, keep: impl Fn(&Landing) -> bool, fix: bool) {
            let end = self.t + 30.0;
            while keep(&self.l) && self.h >= P.commit_height_m && self.t < end {
                let t = self.t + DT;
                self.fly(t, 0.0, fix);
            }
        }
    }

    #[test]
    fn descends_only_after_settling() {
        let mut f = Harness::new();
        // Off-centre: never starts.
        f.fly(5.0, 0.1, true);
        assert_eq!((f.l.phase(), f.l.attempts()), (Phase::Settle, 0));
        // Centred: starts once it has been centred for settle_time_s.
        f.fly(5.9, 0.0, true);
        assert_eq!(f.l.phase(), Phase::Settle);
        f.fly(6.2, 0.0, true);
        assert_eq!((f.l.phase(), f.l.attempts()), (Phase::Descend, 1));
    }

    #[test]
    fn descent_rate_is_capped_then_geometric_then_constant() {
        let mut f = Harness::new();
        f.fly(1.5, 0.0, true);
        assert_eq!(f.l.phase(), Phase::Descend);
        // Near 3 m, h/tau = 1.5 m/s exceeds the 0.5 m/s cap.
        let h0 = f.h;
        f.fly(1.6, 0.0, true);
        assert!(((h0 - f.h) / 0.1 - 0.5).abs() < 1e-6, "{h0} -> {}", f.h);
        // Below 1 m the geometric ramp is slower than the cap: h/tau.
        f.fly(5.5, 0.0, true);
        assert!(f.h < 1.0 && f.h > P.final_height_m, "h {}", f.h);
        let h0 = f.h;
        f.fly(5.51, 0.0, true);
        let rate = (h0 - f.h) / DT;
        assert!(
            (rate - h0 / P.descent_time_constant_s).abs() < 1e-9,
            "rate {rate}"
        );
        // Then the final segment at the constant rate until contact.
        f.fly(12.0, 0.0, true);
        assert_eq!(f.l.phase(), Phase::Final);
        assert!(f.h < 0.0, "kept descending to contact, h = {}", f.h);
    }

    #[test]
    fn lost_tag_aborts_after_the_timeout_climbs_and_retries_then_gives_up() {
        let mut f = Harness::new();
        f.fly(1.5, 0.0, true);
        assert_eq!(f.l.phase(), Phase::Descend);
        // Tag lost above the commit height: still descending within the timeout...
        f.fly(1.5 + 0.8 * P.lost_timeout_s, 0.0, false);
        assert_eq!(f.l.phase(), Phase::Descend);
        // ...then abort and climb back.
        f.fly(2.0, 0.0, false);
        assert_eq!(f.l.phase(), Phase::Climb);
        f.fly_while(|l| l.phase() == Phase::Climb, true);
        assert_eq!(f.l.phase(), Phase::Settle);
        assert!((f.h - P.climb_height_m).abs() < 1e-9);
        // Second attempt after settling again, lost again: out of attempts, holds the climb
        // height.
        f.fly_while(|l| l.phase() == Phase::Settle, true);
        assert_eq!((f.l.phase(), f.l.attempts()), (Phase::Descend, 2));
        let t = f.t;
        f.fly(t + 0.5, 0.0, true);
        f.fly(t + 1.0, 0.0, false);
        assert_eq!(f.l.phase(), Phase::GaveUp);
        f.fly(t + 5.0, 0.0, false);
        assert!((f.h - P.climb_height_m).abs() < 1e-9);
    }

    #[test]
    fn below_the_commit_height_a_lost_tag_does_not_abort() {
        let mut f = Harness::new();
        f.fly_while(|_| true, true);
        assert_eq!(f.l.phase(), Phase::Final);
        assert!(
            f.h > P.commit_height_m - 0.01 && f.h < P.commit_height_m,
            "h {}",
            f.h
        );
        let t = f.t;
        f.fly(t + 1.0, 0.0, false);
        assert_eq!(f.l.phase(), Phase::Final);
    }

    #[test]
    fn drifting_off_the_tag_aborts() {
        let mut f = Harness::new();
        f.fly(1.5, 0.0, true);
        f.l.update(&input(1.6, 2.0, 0.3, true), DT);
        assert_eq!(f.l.phase(), Phase::Climb);
    }
}
