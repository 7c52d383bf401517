//! The full nonlinear 6-DOF model, eqs. (16)-(19), integrated with fixed-step RK4.
//!
//! Consumes PWM commands (and an optional inertial disturbance force, e.g. a wind gust);
//! produces the 12-state truth. The simplified models of section 4 are never used here: the
//! estimator and controller use them, and the mismatch is part of what a user measures.

use super::airframe::{Airframe, Mixer, MotorCommand, TAU_PHI, TAU_PSI, TAU_THETA, THRUST};
use crate::frames;
use nalgebra::{SVector, Vector3, Vector4};

/// Number of truth states.
pub const N_X: usize = 12;
/// Inertial NED position, m.
pub const PN: usize = 0;
/// Index of the east position, NED, m.
pub const PE: usize = 1;
/// Index of the down position, NED, m.
pub const PD: usize = 2;
/// Body-frame velocity, m/s.
pub const U: usize = 3;
/// Index of the body-frame velocity `v` (along y_b), m/s.
pub const V: usize = 4;
/// Index of the body-frame velocity `w` (along z_b), m/s.
pub const W: usize = 5;
/// Euler angles (3-2-1), rad.
pub const PHI: usize = 6;
/// Index of the pitch `theta`, rad.
pub const THETA: usize = 7;
/// Index of the yaw `psi`, rad.
pub const PSI: usize = 8;
/// Body rates, rad/s.
pub const P: usize = 9;
/// Index of the pitch rate `q`, rad/s.
pub const Q: usize = 10;
/// Index of the yaw rate `r`, rad/s.
pub const R: usize = 11;

/// The 12-state truth `(p_n, p_e, p_d, u, v, w, phi, theta, psi, p, q, r)`.
pub type State = SVector<f64, N_X>;

/// Truth state plus the motors' actual PWM (which lags the command when the airframe has a
/// motor time constant).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadState {
    /// The 12-state truth.
    pub x: State,
    /// Actual PWM of the four motors, in `[0, 1]`.
    pub motors: Vector4<f64>,
}

impl QuadState {
    /// At rest at `position_ned_m` with yaw `psi_rad`, motors at `pwm`.
    pub fn at_rest(position_ned_m: Vector3<f64>, psi_rad: f64, pwm: f64) -> Self {
        let mut x = State::zeros();
        x[PN] = position_ned_m.x;
        x[PE] = position_ned_m.y;
        x[PD] = position_ned_m.z;
        x[PSI] = psi_rad;
        Self {
            x,
            motors: Vector4::repeat(pwm),
        }
    }

    /// Position `(p_n, p_e, p_d)`, NED, m.
    pub fn position_ned(&self) -> Vector3<f64> {
        Vector3::new(self.x[PN], self.x[PE], self.x[PD])
    }
    /// Velocity `(u, v, w)`, body frame, m/s.
    pub fn velocity_body(&self) -> Vector3<f64> {
        Vector3::new(self.x[U], self.x[V], self.x[W])
    }
    /// Euler angles `(phi, theta, psi)`, rad.
    pub fn euler(&self) -> Vector3<f64> {
        Vector3::new(self.x[PHI], self.x[THETA], self.x[PSI])
    }
    /// Body rates `(p, q, r)`, rad/s.
    pub fn rates(&self) -> Vector3<f64> {
        Vector3::new(self.x[P], self.x[Q], self.x[R])
    }
    /// Inertial (NED) velocity, eq. (16).
    pub fn velocity_ned(&self) -> Vector3<f64> {
        frames::vehicle_from_body(self.x[PHI], self.x[THETA], self.x[PSI]) * self.velocity_body()
    }
    /// Whether every state and motor value is finite.
    pub fn is_finite(&self) -> bool {
        self.x.iter().all(|v| v.is_finite()) && self.motors.iter().all(|v| v.is_finite())
    }
}

/// The truth model: airframe constants resolved once so the derivative does no lookups.
#[derive(Debug, Clone, Copy)]
pub struct QuadModel {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Gravity, m/s^2.
    pub gravity_mps2: f64,
    /// Principal moments of inertia `(J_x, J_y, J_z)`, kg m^2.
    pub inertia: Vector3<f64>,
    /// PWM-to-wrench map of the four motors.
    pub mixer: Mixer,
    /// First-order motor time constant, s (0: motors follow the command instantly).
    pub motor_time_constant_s: f64,
}

/// Inputs held constant over one integration step.
#[derive(Debug, Clone, Copy, Default)]
pub struct StepInput {
    /// Commanded PWM (already clamped to `[0, 1]`, see [`Mixer::pwm_for`]).
    pub pwm_cmd: Vector4<f64>,
    /// External force in the inertial NED frame, N (wind gust); zero by default.
    pub disturbance_ned_n: Vector3<f64>,
}

impl QuadModel {
    /// The model of airframe `a`.
    pub fn new(a: &Airframe) -> Self {
        Self {
            mass_kg: a.mass_kg,
            gravity_mps2: a.gravity_mps2,
            inertia: a.inertia(),
            mixer: a.mixer(),
            motor_time_constant_s: a.motor_time_constant_s,
        }
    }

    /// Eqs. (16)-(19) for the state `x` under the actual motor PWM `motors`.
    pub fn derivative(&self, x: &State, motors: &Vector4<f64>, dist_ned_n: &Vector3<f64>) -> State {
        let (sp, cp) = x[PHI].sin_cos();
        let (st, ct) = x[THETA].sin_cos();
        let (ss, cs) = x[PSI].sin_cos();
        let (u, v, w) = (x[U], x[V], x[W]);
        let (p, q, r) = (x[P], x[Q], x[R]);
        let wrench = self.mixer.wrench(motors);
        let g = self.gravity_mps2;

        // R_b^v, the matrix of eq. (16) (first two rows as printed; the third row is for
        // p_d = -h, i.e. the printed h-row negated).
        let r11 = ct * cs;
        let r12 = sp * st * cs - cp * ss;
        let r13 = cp * st * cs + sp * ss;
        let r21 = ct * ss;
        let r22 = sp * st * ss + cp * cs;
        let r23 = cp * st * ss - sp * cs;
        let r31 = -st;
        let r32 = sp * ct;
        let r33 = cp * ct;

        // Disturbance in body axes: R_v^b d = (R_b^v)^T d.
        let d = dist_ned_n / self.mass_kg;
        let db = Vector3::new(
            r11 * d.x + r21 * d.y + r31 * d.z,
            r12 * d.x + r22 * d.y + r32 * d.z,
            r13 * d.x + r23 * d.y + r33 * d.z,
        );

        let mut dx = State::zeros();
        // Eq. (16).
        dx[PN] = r11 * u + r12 * v + r13 * w;
        dx[PE] = r21 * u + r22 * v + r23 * w;
        dx[PD] = r31 * u + r32 * v + r33 * w;
        // Eq. (17): Coriolis + gravity in body axes + thrust along -z_b.
        dx[U] = r * v - q * w - g * st + db.x;
        dx[V] = p * w - r * u + g * ct * sp + db.y;
        dx[W] = q * u - p * v + g * ct * cp - wrench[THRUST] / self.mass_kg + db.z;
        // Eq. (18).
        let tt = st / ct;
        dx[PHI] = p + sp * tt * q + cp * tt * r;
        dx[THETA] = cp * q - sp * r;
        dx[PSI] = (sp * q + cp * r) / ct;
        // Eq. (19).
        let j = &self.inertia;
        dx[P] = (j.y - j.z) / j.x * q * r + wrench[TAU_PHI] / j.x;
        dx[Q] = (j.z - j.x) / j.y * p * r + wrench[TAU_THETA] / j.y;
        dx[R] = (j.x - j.y) / j.z * p * q + wrench[TAU_PSI] / j.z;
        dx
    }

    /// First-order motor lag `d delta / dt = (cmd - delta) / tau` (instantaneous if tau = 0).
    fn motor_rate(&self, motors: &Vector4<f64>, cmd: &Vector4<f64>) -> Vector4<f64> {
        (cmd - motors) / self.motor_time_constant_s
    }

    /// One classical RK4 step of length `dt_s`.
    pub fn rk4_step(&self, s: &QuadState, input: &StepInput, dt_s: f64) -> QuadState {
        let dist = &input.disturbance_ned_n;
        if self.motor_time_constant_s <= 0.0 {
            let m = input.pwm_cmd;
            let k1 = self.derivative(&s.x, &m, dist);
            let k2 = self.derivative(&(s.x + k1 * (0.5 * dt_s)), &m, dist);
            let k3 = self.derivative(&(s.x + k2 * (0.5 * dt_s)), &m, dist);
            let k4 = self.derivative(&(s.x + k3 * dt_s), &m, dist);
            return QuadState {
                x: s.x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt_s / 6.0),
                motors: m,
            };
        }
        let c = &input.pwm_cmd;
        let (x0, m0) = (s.x, s.motors);
        let k1 = self.derivative(&x0, &m0, dist);
        let l1 = self.motor_rate(&m0, c);
        let (x1, m1) = (x0 + k1 * (0.5 * dt_s), m0 + l1 * (0.5 * dt_s));
        let k2 = self.derivative(&x1, &m1, dist);
        let l2 = self.motor_rate(&m1, c);
        let (x2, m2) = (x0 + k2 * (0.5 * dt_s), m0 + l2 * (0.5 * dt_s));
        let k3 = self.derivative(&x2, &m2, dist);
        let l3 = self.motor_rate(&m2, c);
        let (x3, m3) = (x0 + k3 * dt_s, m0 + l3 * dt_s);
        let k4 = self.derivative(&x3, &m3, dist);
        let l4 = self.motor_rate(&m3, c);
        QuadState {
            x: x0 + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt_s / 6.0),
            motors: m0 + (l1 + l2 * 2.0 + l3 * 2.0 + l4) * (dt_s / 6.0),
        }
    }

    /// Mixer inverse then one RK4 step: the command path the controller uses.
    pub fn step_wrench(
        &self,
        s: &QuadState,
        wrench: &Vector4<f64>,
        disturbance_ned_n: Vector3<f64>,
        dt_s: f64,
    ) -> (QuadState, MotorCommand) {
        let cmd = self.mixer.pwm_for(wrench);
        let next = self.rk4_step(
            s,
            &StepInput {
                pwm_cmd: cmd.pwm,
                disturbance_ned_n,
            },
            dt_s,
        );
        (next, cmd)
    }

    /// Total thrust F of the actual motor PWM, N.
    pub fn thrust_n(&self, motors: &Vector4<f64>) -> f64 {
        self.mixer.wrench(motors)[THRUST]
    }

    /// Rotational kinetic energy `omega^T J omega / 2`, J.
    pub fn rotational_energy(&self, x: &State) -> f64 {
        let j = &self.inertia;
        0.5 * (j.x * x[P] * x[P] + j.y * x[Q] * x[Q] + j.z * x[R] * x[R])
    }

    /// Magnitude of the body angular momentum `|J omega|`, kg m^2/s.
    pub fn angular_momentum(&self, x: &State) -> f64 {
        let j = &self.inertia;
        Vector3::new(j.x * x[P], j.y * x[Q], j.z * x[R]).norm()
    }
}
