//! Control (section 7): vision altitude hold (72), roll/pitch attitude hold (7.2, 7.3),
//! vision position tracking (7.4), relative heading hold (7.5) and target feedforward (7.6);
//! eqs. (60)-(68) turn `u_x, u_y, u_z` into thrust and commanded roll and pitch, and the mixer
//! inverse turns thrust and torques into PWM.
//!
//! Consumes a [`ControlInput`] (relative position/velocity in the vehicle-1 frame, attitude,
//! filtered body rates, the tag's pixel size and its rate) from whichever source the scenario
//! chooses (EKF, raw detector, truth); produces the wrench `(F, tau_phi, tau_theta, tau_psi)`.

pub mod gains;
pub mod landing;
pub mod pid;
pub mod vision;

pub use landing::AltitudeCommand;
pub use vision::{RelativeFix, VisionController};

pub use gains::{DesignParams, GainOverrides, Gains, GainsFile, LoopDesign};
pub use pid::{Pid, PidGains};

use crate::dynamics::Airframe;
use crate::estimate::TargetFeedforward;
use nalgebra::{Vector2, Vector3, Vector4};
use serde::Serialize;

/// What the controller needs at one update. Positions follow the crate convention
/// (quadrotor relative to the tag, vehicle-1 frame, `p_z < 0` above).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlInput {
    /// Relative position `p` (quadrotor relative to the tag), vehicle-1, m.
    pub rel_pos_m: Vector3<f64>,
    /// Relative velocity, vehicle-1, m/s.
    pub rel_vel_mps: Vector3<f64>,
    /// Roll `phi`, rad.
    pub phi_rad: f64,
    /// Pitch `theta`, rad.
    pub theta_rad: f64,
    /// Relative heading `psi - psi_t` (section 7.5's `psi_tilde`).
    pub psi_rel_rad: f64,
    /// Body rates `(p, q, r)`, low-pass filtered gyros (eqs. 46-48).
    pub rates_radps: Vector3<f64>,
    /// `eps_s` and its rate (px, px/s) for the vision altitude loop (72).
    pub eps_s_px: f64,
    /// Rate of `eps_s`, px/s.
    pub eps_s_rate_pxps: f64,
    /// Target acceleration in the vehicle-1 frame and turn rate, when communicated (7.6).
    pub feedforward: Option<Feedforward>,
}

/// Section 7.6 feedforward terms.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Feedforward {
    /// `(m_x'', m_y'')`, target acceleration in the vehicle-1 frame, m/s^2.
    pub accel_v1_mps2: Vector2<f64>,
    /// Target turn rate `u2`, rad/s (the relative heading moves at `r - u2`).
    pub turn_rate_radps: f64,
}

impl Feedforward {
    /// From the robot's `V_t, u1, u2` and the relative heading `psi_rel = psi - psi_t`:
    /// the target's inertial acceleration `u1` along its heading plus `V_t u2` across it,
    /// rotated into the vehicle-1 frame by `R(psi - psi_t)` (the frame's own rotation is
    /// neglected, as in eqs. 35-37).
    pub fn from_robot(speed_mps: f64, u1: f64, u2: f64, psi_rel_rad: f64) -> Self {
        Self::from_target(
            &TargetFeedforward {
                speed_mps,
                accel_mps2: u1,
                yaw_rate_radps: u2,
            },
            psi_rel_rad,
        )
    }

    /// From the target's communicated motion (the one feedforward type, shared with the
    /// filter): its acceleration rotated into the vehicle-1 frame by
    /// [`TargetFeedforward::accel_v1`], and its turn rate.
    pub fn from_target(t: &TargetFeedforward, psi_rel_rad: f64) -> Self {
        Self {
            accel_v1_mps2: Vector2::from(t.accel_v1(psi_rel_rad).0),
            turn_rate_radps: t.yaw_rate_radps,
        }
    }
}

/// Set points.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Setpoint {
    /// Desired height above the tag, m (eps_s^d = fS / h_d).
    pub height_m: f64,
    /// Desired horizontal offset of the quadrotor from the tag (vehicle-1 frame), m.
    pub offset_m: [f64; 2],
}

/// What one update produced (logged by the sim).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct ControlOutput {
    /// `(F, tau_phi, tau_theta, tau_psi)`.
    pub wrench: [f64; 4],
    /// Commanded accelerations `(u_x, u_y, u_z)` of the position and altitude loops, m/s^2.
    pub u_xyz: [f64; 3],
    /// Commanded roll (eq. 67), rad.
    pub phi_c_rad: f64,
    /// Commanded pitch (eq. 68), rad.
    pub theta_c_rad: f64,
    /// Some input was non-finite: the previous output was held.
    pub held: bool,
}

/// The section 7 controller.
#[derive(Debug, Clone)]
pub struct Controller {
    /// The loop gains.
    pub gains: Gains,
    mass_kg: f64,
    g: f64,
    f_max_n: f64,
    /// `f S`: focal length (px) times tag size (m), eq. (72)'s gain factor.
    fs_pxm: f64,
    roll: Pid,
    pitch: Pid,
    yaw: Pid,
    x: Pid,
    y: Pid,
    alt: Pid,
    last: ControlOutput,
}

impl Controller {
    /// A controller for airframe `af` with `gains`, for a camera of focal length `focal_px` (px)
    /// and a tag of edge `tag_size_m` (m).
    pub fn new(af: &Airframe, gains: Gains, focal_px: f64, tag_size_m: f64) -> Self {
        let hover = af.mass_kg * af.gravity_mps2;
        Self {
            roll: Pid::new(gains.roll.gains),
            pitch: Pid::new(gains.pitch.gains),
            yaw: Pid::new(gains.yaw.gains),
            x: Pid::new(gains.x.gains),
            y: Pid::new(gains.y.gains),
            // The eps_s loop works in px/s^2; its output is limited after the fS/eps^2 map.
            alt: Pid::new(PidGains {
                limit: f64::MAX,
                ..gains.altitude.gains
            }),
            gains,
            mass_kg: af.mass_kg,
            g: af.gravity_mps2,
            f_max_n: 4.0 * af.k1_n,
            fs_pxm: focal_px * tag_size_m,
            last: ControlOutput {
                wrench: [hover, 0.0, 0.0, 0.0],
                ..Default::default()
            },
        }
    }

    /// `f S`: focal length times tag size, px m (eq. 72's gain factor).
    pub fn fs_pxm(&self) -> f64 {
        self.fs_pxm
    }

    /// The vertical acceleration `u_z` for the altitude command: a height hold on the eq. (72)
    /// loop, or a descent rate.
    fn altitude(
        &mut self,
        inp: &ControlInput,
        cmd: AltitudeCommand,
        dt: f64,
        hold: bool,
    ) -> Option<f64> {
        match cmd {
            AltitudeCommand::Height(h_m) => self.altitude_hold(inp, h_m, dt, hold),
            AltitudeCommand::DescentRate(v_mps) => self.descent_rate(inp, v_mps),
        }
    }

    /// Eq. (72): vision altitude hold on `eps_s`, gains absorbed into `fS`. The PID acts in
    /// `eps_s` space (`u_s`, eq. 70); `u_z = (fS/eps^2) u_s - 2 w eps_dot / eps` with
    /// `w = fS eps_dot / eps^2` (eq. 69), clamped to the vertical acceleration limit.
    fn altitude_hold(
        &mut self,
        inp: &ControlInput,
        height_m: f64,
        dt: f64,
        hold: bool,
    ) -> Option<f64> {
        let eps = inp.eps_s_px;
        if !(eps.is_finite() && eps > 0.0) {
            return None;
        }
        let eps_d = self.fs_pxm / height_m;
        let eps_dot = inp.eps_s_rate_pxps;
        let k = self.fs_pxm / (eps * eps);
        let w = k * eps_dot;
        let lim = self.gains.uz_limit_mps2;
        // Anti-windup on the physical output: hold the eps_s integrator once u_z saturates.
        let probe = k
            * (self.alt.gains.kp * (eps_d - eps) - self.alt.gains.kd * eps_dot
                + self.alt.gains.ki * self.alt.integral())
            - 2.0 * w * eps_dot / eps;
        let u_s = self
            .alt
            .update(eps_d - eps, eps_dot, dt, hold || probe.abs() >= lim)?;
        Some((k * u_s - 2.0 * w * eps_dot / eps).clamp(-lim, lim))
    }

    /// Descent at `v_mps` (positive down) in the same `eps_s` loop: the set point is the
    /// size rate `eps_dot_d = eps^2 v / (fS)` (eq. 69 solved for `eps_dot`) and its derivative
    /// `eps_ddot_d = 2 eps_dot_d eps_dot / eps` (eq. 69 differentiated at constant `v`); the
    /// loop is the eq. (72) PID's derivative part on the rate error, `u_s = eps_ddot_d +
    /// k_ds (eps_dot_d - eps_dot) + k_is int` (the integral held, so the hover trim it learnt
    /// stays), and eq. (70) turns `u_s` into `u_z`. In metres this is
    /// `u_z = (k_ds + 2 eps_dot / eps) (v - w) + (fS/eps^2) k_is int`.
    fn descent_rate(&mut self, inp: &ControlInput, v_mps: f64) -> Option<f64> {
        let eps = inp.eps_s_px;
        let eps_dot = inp.eps_s_rate_pxps;
        if !(eps.is_finite() && eps > 0.0 && eps_dot.is_finite() && v_mps.is_finite()) {
            return None;
        }
        let k = self.fs_pxm / (eps * eps);
        let eps_dot_d = v_mps / k;
        let eps_ddot_d = 2.0 * eps_dot_d * eps_dot / eps;
        let g = self.alt.gains;
        let u_s = eps_ddot_d + g.kd * (eps_dot_d - eps_dot) + g.ki * self.alt.integral();
        let w = k * eps_dot;
        let lim = self.gains.uz_limit_mps2;
        Some((k * u_s - 2.0 * w * eps_dot / eps).clamp(-lim, lim))
    }

    /// One update of every loop. `motors_saturated` is the mixer's report from the previous
    /// command: while it is set, no integrator winds.
    pub fn update(
        &mut self,
        inp: &ControlInput,
        sp: &Setpoint,
        dt_s: f64,
        motors_saturated: bool,
    ) -> ControlOutput {
        self.update_with(
            inp,
            sp,
            AltitudeCommand::Height(sp.height_m),
            dt_s,
            motors_saturated,
        )
    }

    /// [`Controller::update`] with the altitude loop on `alt` instead of the set point's
    /// height (the landing supervisor's command; `sp.offset_m` still sets the horizontal
    /// loops).
    pub fn update_with(
        &mut self,
        inp: &ControlInput,
        sp: &Setpoint,
        alt: AltitudeCommand,
        dt_s: f64,
        motors_saturated: bool,
    ) -> ControlOutput {
        match self.update_inner(inp, sp, alt, dt_s, motors_saturated) {
            Some(out) => {
                self.last = out;
                out
            }
            None => ControlOutput {
                held: true,
                ..self.last
            },
        }
    }

    fn update_inner(
        &mut self,
        inp: &ControlInput,
        sp: &Setpoint,
        alt: AltitudeCommand,
        dt: f64,
        hold: bool,
    ) -> Option<ControlOutput> {
        let ff = inp.feedforward.unwrap_or_default();
        // Section 7.4 (+ 7.6 feedforward): u = m'' + PID(0 - p).
        let ex = sp.offset_m[0] - inp.rel_pos_m.x;
        let ey = sp.offset_m[1] - inp.rel_pos_m.y;
        let a_lim = self.gains.accel_limit_mps2;
        let u_x = (self.x.update(ex, inp.rel_vel_mps.x, dt, hold)? + ff.accel_v1_mps2.x)
            .clamp(-a_lim, a_lim);
        let u_y = (self.y.update(ey, inp.rel_vel_mps.y, dt, hold)? + ff.accel_v1_mps2.y)
            .clamp(-a_lim, a_lim);
        let u_z = self.altitude(inp, alt, dt, hold)?;
        let (phi, theta) = (inp.phi_rad, inp.theta_rad);
        if !(phi.is_finite() && theta.is_finite()) {
            return None;
        }
        // Eq. (66): F/m = (g - u_z) / (cos phi cos theta).
        let f =
            (self.mass_kg * (self.g - u_z) / (phi.cos() * theta.cos())).clamp(0.0, self.f_max_n);
        let tilt = self.gains.max_tilt_rad;
        // Eqs. (67), (68).
        let phi_c = (u_y * theta.cos() / (self.g - u_z))
            .atan()
            .clamp(-tilt, tilt);
        let theta_c = (u_x / (u_z - self.g)).atan().clamp(-tilt, tilt);
        // Sections 7.2, 7.3: tau = kp (cmd - angle) - kd rate + ki int.
        let tau_phi = self.roll.update(phi_c - phi, inp.rates_radps.x, dt, hold)?;
        let tau_theta = self
            .pitch
            .update(theta_c - theta, inp.rates_radps.y, dt, hold)?;
        // Section 7.5: drive psi_rel to zero; its rate is r - u2 when the turn rate is known.
        let tau_psi = self.yaw.update(
            -crate::frames::wrap_angle(inp.psi_rel_rad),
            inp.rates_radps.z - ff.turn_rate_radps,
            dt,
            hold,
        )?;
        Some(ControlOutput {
            wrench: [f, tau_phi, tau_theta, tau_psi],
            u_xyz: [u_x, u_y, u_z],
            phi_c_rad: phi_c,
            theta_c_rad: theta_c,
            held: false,
        })
    }

    /// The output's wrench `(F, tau_phi, tau_theta, tau_psi)` as a vector.
    pub fn wrench(out: &ControlOutput) -> Vector4<f64> {
        Vector4::from(out.wrench)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctl() -> (Airframe, Controller) {
        let af = Airframe::default_model().unwrap();
        let gains = Gains::design(&af, &GainsFile::default_model().unwrap());
        let c = Controller::new(&af, gains, 381.4, 0.4);
        (af, c)
    }

    fn hover_input(c: &Controller, h: f64) -> ControlInput {
        ControlInput {
            rel_pos_m: Vector3::new(0.0, 0.0, -h),
            rel_vel_mps: Vector3::zeros(),
            phi_rad: 0.0,
            theta_rad: 0.0,
            psi_rel_rad: 0.0,
            rates_radps: Vector3::zeros(),
            eps_s_px: c.fs_pxm() / h,
            eps_s_rate_pxps: 0.0,
            feedforward: None,
        }
    }

    #[test]
    fn at_the_setpoint_the_command_is_hover() {
        let (af, mut c) = ctl();
        let inp = hover_input(&c, 3.0);
        let out = c.update(
            &inp,
            &Setpoint {
                height_m: 3.0,
                offset_m: [0.0; 2],
            },
            0.01,
            false,
        );
        assert!((out.wrench[0] - af.mass_kg * af.gravity_mps2).abs() < 1e-9);
        assert!(out.wrench[1..].iter().all(|t| t.abs() < 1e-12));
    }

    #[test]
    fn signs_follow_the_model() {
        let (af, mut c) = ctl();
        let sp = Setpoint {
            height_m: 3.0,
            offset_m: [0.0; 2],
        };
        // Quadrotor ahead of the tag (p_x > 0): accelerate backwards, i.e. pitch up (eq. 35:
        // p_x'' = -cos(phi) sin(theta) F/m).
        let mut inp = hover_input(&c, 3.0);
        inp.rel_pos_m.x = 0.5;
        let out = c.update(&inp, &sp, 0.01, false);
        assert!(out.u_xyz[0] < 0.0 && out.theta_c_rad > 0.0 && out.wrench[2] > 0.0);
        // Right of the tag (p_y > 0): roll left (eq. 36: p_y'' = sin(phi) F/m).
        let mut inp = hover_input(&c, 3.0);
        inp.rel_pos_m.y = 0.5;
        let out = c.update(&inp, &sp, 0.01, false);
        assert!(out.u_xyz[1] < 0.0 && out.phi_c_rad < 0.0 && out.wrench[1] < 0.0);
        // Too low (tag looks big): climb, thrust above hover.
        let inp = hover_input(&c, 2.0);
        let out = c.update(&inp, &sp, 0.01, false);
        assert!(out.u_xyz[2] < 0.0 && out.wrench[0] > af.mass_kg * af.gravity_mps2);
        // Yawed right of the target heading: yaw torque to the left.
        let mut inp = hover_input(&c, 3.0);
        inp.psi_rel_rad = 0.3;
        assert!(c.update(&inp, &sp, 0.01, false).wrench[3] < 0.0);
    }

    #[test]
    fn nan_input_holds_the_last_command() {
        let (_, mut c) = ctl();
        let sp = Setpoint {
            height_m: 3.0,
            offset_m: [0.0; 2],
        };
        let good = c.update(&hover_input(&c, 3.0), &sp, 0.01, false);
        let mut bad = hover_input(&c, 3.0);
        bad.rel_pos_m.x = f64::NAN;
        let out = c.update(&bad, &sp, 0.01, false);
        assert!(out.held && out.wrench == good.wrench);
    }

    #[test]
    fn descent_rate_mode_tracks_the_rate_in_eps_space() {
        let (af, mut c) = ctl();
        let sp = Setpoint {
            height_m: 3.0,
            offset_m: [0.0; 2],
        };
        let hover = af.mass_kg * af.gravity_mps2;
        // Descending at 0.2 m/s at 1 m: eps grows at eps^2 v / fS (eq. 69).
        let mut inp = hover_input(&c, 1.0);
        let fs = c.fs_pxm();
        let at_rate = |inp: &mut ControlInput, w: f64| {
            inp.eps_s_rate_pxps = inp.eps_s_px * inp.eps_s_px * w / fs;
        };
        at_rate(&mut inp, 0.2);
        let cmd = AltitudeCommand::DescentRate(0.2);
        let out = c.update_with(&inp, &sp, cmd, 0.01, false);
        assert!(
            out.u_xyz[2].abs() < 1e-9,
            "on the rate: u_z {}",
            out.u_xyz[2]
        );
        assert!((out.wrench[0] - hover).abs() < 1e-6);
        // Too slow (hovering): accelerate down, thrust below hover; too fast: brake.
        at_rate(&mut inp, 0.0);
        let out = c.update_with(&inp, &sp, cmd, 0.01, false);
        assert!(out.u_xyz[2] > 0.0 && out.wrench[0] < hover);
        let kd = c.gains.altitude.gains.kd;
        assert!(
            (out.u_xyz[2] - kd * 0.2).abs() < 1e-9,
            "u_z = k_d (v - w) at w = 0"
        );
        at_rate(&mut inp, 0.5);
        let out = c.update_with(&inp, &sp, cmd, 0.01, false);
        assert!(out.u_xyz[2] < 0.0 && out.wrench[0] > hover);
    }

    #[test]
    fn feedforward_rotates_with_relative_heading() {
        // Robot driving straight at 1 m/s^2 with the quadrotor aligned: pure +x.
        let f = Feedforward::from_robot(0.0, 1.0, 0.0, 0.0);
        assert!((f.accel_v1_mps2 - Vector2::new(1.0, 0.0)).norm() < 1e-15);
        // Quadrotor yawed +90 deg relative to the robot: the robot's forward is the quad's -y.
        let f = Feedforward::from_robot(0.0, 1.0, 0.0, std::f64::consts::FRAC_PI_2);
        assert!((f.accel_v1_mps2 - Vector2::new(0.0, -1.0)).norm() < 1e-12);
        // Turning right (u2 > 0) at speed V: centripetal V u2 to the robot's right (+y).
        let f = Feedforward::from_robot(2.0, 0.0, 0.5, 0.0);
        assert!((f.accel_v1_mps2 - Vector2::new(0.0, 1.0)).norm() < 1e-15);
    }
}
