//! The command stage: section 7's controller, the mixer and the motors' saturation state,
//! one implementation that the closed-loop sim and the pipeline's control stage both run.
//!
//! Consumes a [`ControlInput`] (built from the filter's estimate by
//! [`ControlInput::from_estimate`], or from other sources by the sim) and the set point;
//! produces the controller's [`ControlOutput`] and the PWM [`MotorCommand`]. Before the first
//! fix it commands level hover thrust. With a [`Landing`] supervisor attached
//! ([`VisionController::with_landing`]) the supervisor chooses the altitude command at every
//! update ([`VisionController::update_landing`]): the one place a landing is commanded, for
//! the sim and any other caller of the command stage.

use super::landing::{AltitudeCommand, Landing, LandingInput};
use super::{ControlInput, ControlOutput, Controller, Feedforward, Setpoint};
use crate::dynamics::{MotorCommand, QuadModel};
use crate::estimate::{Estimate, TargetFeedforward};
use crate::pixels;
use nalgebra::{Vector3, Vector4};

/// The relative state a [`ControlInput`] is built from (crate convention, vehicle-1 frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativeFix {
    /// Relative position `p` (quadrotor relative to the tag), vehicle-1, m.
    pub pos_m: Vector3<f64>,
    /// Relative velocity, vehicle-1, m/s.
    pub vel_mps: Vector3<f64>,
    /// Roll `phi`, rad.
    pub phi_rad: f64,
    /// Pitch `theta`, rad.
    pub theta_rad: f64,
    /// Relative heading `psi - psi_t`, rad.
    pub psi_rel_rad: f64,
    /// `eps_s` and its rate, px and px/s.
    pub eps_s_px: f64,
    /// Rate of `eps_s`, px/s.
    pub eps_s_rate_pxps: f64,
    /// The position is a fix (else the horizontal error and the heading are held at zero).
    pub have_fix: bool,
    /// No estimate yet: the velocity is not known either (held at zero).
    pub no_velocity: bool,
}

impl ControlInput {
    /// The input from a relative state: without a fix the horizontal position error and the
    /// relative heading are zero (hold position, keep damping the velocity the estimator
    /// still predicts from the IMU); the section 7.6 feedforward is the target's motion
    /// rotated by the relative heading.
    pub fn from_fix(
        f: &RelativeFix,
        rates_radps: Vector3<f64>,
        target: Option<TargetFeedforward>,
    ) -> Self {
        let (mut pos, mut vel) = (f.pos_m, f.vel_mps);
        if !f.have_fix {
            pos.x = 0.0;
            pos.y = 0.0;
            if f.no_velocity {
                vel = Vector3::zeros();
            }
        }
        Self {
            rel_pos_m: pos,
            rel_vel_mps: vel,
            phi_rad: f.phi_rad,
            theta_rad: f.theta_rad,
            psi_rel_rad: if f.have_fix { f.psi_rel_rad } else { 0.0 },
            rates_radps,
            eps_s_px: f.eps_s_px,
            eps_s_rate_pxps: f.eps_s_rate_pxps,
            feedforward: target.map(|t| Feedforward::from_target(&t, f.psi_rel_rad)),
        }
    }

    /// Cancels an estimated external acceleration (vehicle-1 frame, m/s^2; a gust's force as
    /// the accelerometer measures it) the way a target acceleration is fed forward:
    /// `u = m'' - a_ext + PID`.
    pub fn cancel_external_accel(&mut self, a_v1_mps2: nalgebra::Vector2<f64>) {
        let mut ff = self.feedforward.unwrap_or_default();
        ff.accel_v1_mps2 -= a_v1_mps2;
        self.feedforward = Some(ff);
    }

    /// The names of the terms that are not finite (empty when all are): what a held
    /// controller output ([`ControlOutput::held`]) was given, for the run's report.
    pub fn non_finite_terms(&self) -> Vec<&'static str> {
        let ff = self.feedforward.unwrap_or_default();
        let terms: [(&'static str, bool); 9] = [
            ("rel_pos_m", self.rel_pos_m.iter().all(|v| v.is_finite())),
            (
                "rel_vel_mps",
                self.rel_vel_mps.iter().all(|v| v.is_finite()),
            ),
            ("phi_rad", self.phi_rad.is_finite()),
            ("theta_rad", self.theta_rad.is_finite()),
            ("psi_rel_rad", self.psi_rel_rad.is_finite()),
            (
                "rates_radps",
                self.rates_radps.iter().all(|v| v.is_finite()),
            ),
            ("eps_s_px", self.eps_s_px.is_finite()),
            ("eps_s_rate_pxps", self.eps_s_rate_pxps.is_finite()),
            (
                "feedforward",
                ff.accel_v1_mps2.iter().all(|v| v.is_finite()) && ff.turn_rate_radps.is_finite(),
            ),
        ];
        terms.iter().filter(|t| !t.1).map(|t| t.0).collect()
    }

    /// The filter's estimated external acceleration ([`crate::estimate::Ekf::external_accel_v1_mps2`])
    /// cancelled as [`Self::cancel_external_accel`] does, while the position is a fix: the one
    /// rule of the sim (with the EKF as position source) and the pipeline's control stage.
    /// `None` (`beard9`, no IMU sample yet) leaves the input as it is.
    pub fn cancel_estimated_external_accel(
        &mut self,
        have_fix: bool,
        a_v1_mps2: Option<nalgebra::Vector2<f64>>,
    ) {
        if let (true, Some(a)) = (have_fix, a_v1_mps2) {
            self.cancel_external_accel(a);
        }
    }

    /// The input from the filter's estimate: the Fig. 18 terms `eps_s = f S / -p_z` and its
    /// rate from the relative position and velocity, a fix while the estimate is valid.
    pub fn from_estimate(
        est: &Estimate,
        initialized: bool,
        rates_radps: Vector3<f64>,
        fs_pxm: f64,
        target: Option<TargetFeedforward>,
    ) -> Self {
        Self::from_fix(
            &RelativeFix::from_estimate(est, initialized, fs_pxm),
            rates_radps,
            target,
        )
    }
}

impl RelativeFix {
    /// Every term from the filter's estimate.
    pub fn from_estimate(est: &Estimate, initialized: bool, fs_pxm: f64) -> Self {
        let (pos, vel) = (est.position_m(), est.velocity_mps());
        Self {
            pos_m: pos,
            vel_mps: vel,
            phi_rad: est.roll_rad(),
            theta_rad: est.pitch_rad(),
            psi_rel_rad: est.psi_rel_rad(),
            eps_s_px: pixels::size_from_height(fs_pxm, -pos.z),
            eps_s_rate_pxps: pixels::size_rate(fs_pxm, pos.z, vel.z),
            have_fix: est.valid,
            no_velocity: !initialized,
        }
    }
}

/// The controller, the mixer and the saturation the next update sees.
#[derive(Debug, Clone)]
pub struct VisionController {
    controller: Controller,
    model: QuadModel,
    cmd: MotorCommand,
    landing: Option<Landing>,
}

impl VisionController {
    /// `controller` on `model`'s mixer, starting from the PWM `initial_pwm` on every motor.
    pub fn new(controller: Controller, model: &QuadModel, initial_pwm: f64) -> Self {
        Self {
            controller,
            model: *model,
            cmd: MotorCommand {
                pwm: Vector4::repeat(initial_pwm),
                saturated: [false; 4],
            },
            landing: None,
        }
    }

    /// Lands: every [`VisionController::update_landing`] asks `landing` for the altitude
    /// command.
    pub fn with_landing(mut self, landing: Landing) -> Self {
        self.landing = Some(landing);
        self
    }

    /// The landing supervisor, when landing.
    pub fn landing(&self) -> Option<&Landing> {
        self.landing.as_ref()
    }

    /// The section 7 controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// `f S` (focal length times tag edge), px m.
    pub fn fs_pxm(&self) -> f64 {
        self.controller.fs_pxm()
    }

    /// The last command.
    pub fn command(&self) -> &MotorCommand {
        &self.cmd
    }

    /// One update: the controller on `inp` (`None` before the first fix: level, hover
    /// thrust), then the mixer. No integrator winds while the previous command saturated.
    pub fn update(
        &mut self,
        inp: Option<&ControlInput>,
        sp: &Setpoint,
        dt_s: f64,
    ) -> (ControlOutput, MotorCommand) {
        let out = match inp {
            Some(inp) => self
                .controller
                .update(inp, sp, dt_s, self.cmd.any_saturated()),
            None => ControlOutput {
                wrench: [self.model.mass_kg * self.model.gravity_mps2, 0.0, 0.0, 0.0],
                ..Default::default()
            },
        };
        self.mix(out)
    }

    /// The mixer on the controller's wrench; the command is kept for the next update's
    /// saturation flag.
    fn mix(&mut self, out: ControlOutput) -> (ControlOutput, MotorCommand) {
        self.cmd = self.model.mixer.pwm_for(&Controller::wrench(&out));
        (out, self.cmd)
    }

    /// [`VisionController::update`] with the landing supervisor (if any) choosing the altitude
    /// command from the input's relative state and `last_fix_s` (capture time of the last
    /// fused tag fix) at time `t_s`. Without an input (no estimate yet) the supervisor waits
    /// and the command is level hover thrust. Returns the altitude command used as well.
    pub fn update_landing(
        &mut self,
        t_s: f64,
        last_fix_s: Option<f64>,
        inp: Option<&ControlInput>,
        sp: &Setpoint,
        dt_s: f64,
    ) -> (ControlOutput, MotorCommand, AltitudeCommand) {
        let hold = AltitudeCommand::Height(sp.height_m);
        let (Some(inp), Some(landing)) = (inp, self.landing.as_mut()) else {
            let (out, cmd) = self.update(inp, sp, dt_s);
            return (out, cmd, hold);
        };
        let alt = landing.update(
            &LandingInput {
                t_s,
                last_fix_s,
                rel_pos_m: inp.rel_pos_m,
                rel_vel_mps: inp.rel_vel_mps,
            },
            dt_s,
        );
        let out = self
            .controller
            .update_with(inp, sp, alt, dt_s, self.cmd.any_saturated());
        let (out, cmd) = self.mix(out);
        (out, cmd, alt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    fn input(have_fix: bool) -> (RelativeFix, ControlInput) {
        let fix = RelativeFix {
            pos_m: Vector3::new(0.2, -0.1, -3.0),
            vel_mps: Vector3::zeros(),
            phi_rad: 0.0,
            theta_rad: 0.0,
            psi_rel_rad: 0.0,
            eps_s_px: 50.0,
            eps_s_rate_pxps: 0.0,
            have_fix,
            no_velocity: false,
        };
        let target = TargetFeedforward {
            speed_mps: 1.0,
            accel_mps2: 0.5,
            yaw_rate_radps: 0.0,
        };
        (
            fix,
            ControlInput::from_fix(&fix, Vector3::zeros(), Some(target)),
        )
    }

    #[test]
    fn estimated_external_accel_is_cancelled_only_with_a_fix() {
        let a = Vector2::new(0.3, -0.2);
        let (fix, mut inp) = input(true);
        let before = inp.feedforward.unwrap().accel_v1_mps2;
        inp.cancel_estimated_external_accel(fix.have_fix, Some(a));
        assert_eq!(inp.feedforward.unwrap().accel_v1_mps2, before - a);
        // No fix, or no estimate (beard9): the input is left as it is.
        let (fix, mut inp) = input(false);
        let unchanged = inp;
        inp.cancel_estimated_external_accel(fix.have_fix, Some(a));
        assert_eq!(inp, unchanged);
        let (fix, mut inp) = input(true);
        let unchanged = inp;
        inp.cancel_estimated_external_accel(fix.have_fix, None);
        assert_eq!(inp, unchanged);
    }
}
