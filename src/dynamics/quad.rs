//! The full nonlinear 6-DOF model, eqs. (16)-(19), integrated with fixed-step RK4.
//!
//! Consumes PWM commands (and an optional inertial disturbance force, e.g. a wind gust);
//! produces the 12-state truth. The simplified models of section 4 are never used here: the
//! estimator and controller use them, and the mismatch is part of what a user measures.

use super::airframe::{
    Aero, Airframe, Mixer, MotorCommand, BACK, FRONT, LEFT, RIGHT, TAU_PHI, TAU_PSI, TAU_THETA,
    THRUST,
};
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
    /// First-order motor time constant while the thrust rises, s (0: motors follow the
    /// command instantly).
    pub motor_time_constant_s: f64,
    /// First-order motor time constant while the thrust falls, s.
    pub motor_time_constant_down_s: f64,
    /// Drag and ground-effect terms ([`Aero`]); `model = none` is the reference's body.
    pub aero: Aero,
    /// Arm length `l`, m (where the rotors sit, for ground effect).
    pub arm_length_m: f64,
    /// Thrust per unit PWM `k1`, N (for each rotor's share of the rotor drag).
    pub k1_n: f64,
}

/// Rotor hubs in body axes (front, right, back, left), `l` along `x_b` / `y_b`.
pub fn rotor_hubs_body_m(arm_length_m: f64) -> [Vector3<f64>; 4] {
    let l = arm_length_m;
    let mut h = [Vector3::zeros(); 4];
    h[FRONT] = Vector3::new(l, 0.0, 0.0);
    h[RIGHT] = Vector3::new(0.0, l, 0.0);
    h[BACK] = Vector3::new(-l, 0.0, 0.0);
    h[LEFT] = Vector3::new(0.0, -l, 0.0);
    h
}

/// Cheeseman-Bennett (1955) ground effect: `T / T_inf = 1 / (1 - (R / 4 z)^2)` for a rotor of
/// radius `R` at height `z` over a surface, with `z` held at `min_radii R` below it.
pub fn ground_effect_ratio(height_m: f64, rotor_radius_m: f64, min_radii: f64) -> f64 {
    let z = height_m.max(min_radii * rotor_radius_m);
    let k = rotor_radius_m / (4.0 * z);
    1.0 / (1.0 - k * k)
}

/// Linear rotor drag plus quadratic frame drag on the air-relative body velocity `v_air_b`,
/// N, body axes: `F_i = -(D_i s + c_i |v_i|) v_i`, `s` the rotors' mean `sqrt(T_j / T_hover)`.
pub fn drag_body_n(aero: &Aero, v_air_b: &Vector3<f64>, rotor_speed_ratio: f64) -> Vector3<f64> {
    let d = &aero.rotor_drag_n_per_mps;
    let c = &aero.frame_drag_n_per_mps2;
    Vector3::from_fn(|i, _| {
        let v = v_air_b[i];
        -(d[i] * rotor_speed_ratio + c[i] * v.abs()) * v
    })
}

/// Inputs held constant over one integration step.
#[derive(Debug, Clone, Copy, Default)]
pub struct StepInput {
    /// Commanded PWM (already clamped to `[0, 1]`, see [`Mixer::pwm_for`]).
    pub pwm_cmd: Vector4<f64>,
    /// External force in the inertial NED frame, N (wind gust); zero by default.
    pub disturbance_ned_n: Vector3<f64>,
    /// Wind (the air's velocity), NED, m/s: what drag acts against with the full model.
    pub wind_ned_mps: Vector3<f64>,
    /// `p_d` of the surface under each rotor hub (front, right, back, left), m: the ground
    /// (0) or the robot's plate (`-h_plate`), for ground effect.
    pub surface_pd_m: [f64; 4],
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
            motor_time_constant_down_s: a.motor_time_constant_down_s,
            aero: a.aero,
            arm_length_m: a.arm_length_m,
            k1_n: a.k1_n,
        }
    }

    /// Each rotor's ground-effect thrust ratio over the surfaces under it (1 without ground
    /// effect); rotors at the hubs, in the centre of mass's plane.
    pub fn ground_effect(&self, x: &State, surface_pd_m: &[f64; 4]) -> Vector4<f64> {
        if !(self.aero.is_full() && self.aero.ground_effect) {
            return Vector4::repeat(1.0);
        }
        let r = frames::vehicle_from_body(x[PHI], x[THETA], x[PSI]);
        let hubs = rotor_hubs_body_m(self.arm_length_m);
        Vector4::from_fn(|i, _| {
            let hub_pd = x[PD] + (r * hubs[i]).z;
            ground_effect_ratio(
                surface_pd_m[i] - hub_pd,
                self.aero.rotor_radius_m,
                self.aero.ground_effect_min_height_radii,
            )
        })
    }

    /// The full model's thrust-per-PWM scaled motors (ground effect) and drag force in body
    /// axes, N, for state `x` under `motors` in the air of `input`.
    fn aero_terms(
        &self,
        x: &State,
        motors: &Vector4<f64>,
        input: &StepInput,
    ) -> (Vector4<f64>, Vector3<f64>) {
        let ge = self.ground_effect(x, &input.surface_pd_m);
        let r_bv = frames::vehicle_from_body(x[PHI], x[THETA], x[PSI]);
        let v_air_b = Vector3::new(x[U], x[V], x[W]) - r_bv.transpose() * input.wind_ned_mps;
        let hover_thrust = 0.25 * self.mass_kg * self.gravity_mps2;
        let speed_ratio = 0.25
            * motors
                .iter()
                .map(|d| (self.k1_n * d.max(0.0) / hover_thrust).sqrt())
                .sum::<f64>();
        (
            motors.component_mul(&ge),
            drag_body_n(&self.aero, &v_air_b, speed_ratio),
        )
    }

    /// Every force on the body but gravity and the motors' nominal thrust `k1 delta`, in NED,
    /// N: the disturbance, plus with the full model the drag and ground effect's extra
    /// thrust. What the accelerometer reads beyond `-F/m` ([`crate::sensors`]).
    pub fn external_force_ned(&self, s: &QuadState, input: &StepInput) -> Vector3<f64> {
        if !self.aero.is_full() {
            return input.disturbance_ned_n;
        }
        let (m_ge, drag_b) = self.aero_terms(&s.x, &s.motors, input);
        let extra_thrust = self.mixer.wrench(&m_ge)[THRUST] - self.mixer.wrench(&s.motors)[THRUST];
        let f_b = drag_b - Vector3::new(0.0, 0.0, extra_thrust);
        let r_bv = frames::vehicle_from_body(s.x[PHI], s.x[THETA], s.x[PSI]);
        input.disturbance_ned_n + r_bv * f_b
    }

    /// Eqs. (16)-(19) in the air of `input`: the reference's right-hand side with the full
    /// model's drag added to eq. (17) and its ground effect on each rotor's thrust.
    pub fn derivative_in(&self, x: &State, motors: &Vector4<f64>, input: &StepInput) -> State {
        if !self.aero.is_full() {
            return self.derivative(x, motors, &input.disturbance_ned_n);
        }
        let (m_ge, drag_b) = self.aero_terms(x, motors, input);
        let mut dx = self.derivative(x, &m_ge, &input.disturbance_ned_n);
        dx[U] += drag_b.x / self.mass_kg;
        dx[V] += drag_b.y / self.mass_kg;
        dx[W] += drag_b.z / self.mass_kg;
        dx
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

    /// First-order motor lag `d delta / dt = (cmd - delta) / tau`, `tau` the rising or the
    /// falling time constant by the sign of `cmd - delta`.
    fn motor_rate(&self, motors: &Vector4<f64>, cmd: &Vector4<f64>) -> Vector4<f64> {
        let (up, down) = (self.motor_time_constant_s, self.motor_time_constant_down_s);
        Vector4::from_fn(|i, _| {
            let e = cmd[i] - motors[i];
            e / if e >= 0.0 { up } else { down }
        })
    }

    /// One classical RK4 step of length `dt_s`.
    pub fn rk4_step(&self, s: &QuadState, input: &StepInput, dt_s: f64) -> QuadState {
        let dist = input;
        if self.motor_time_constant_s <= 0.0 {
            let m = input.pwm_cmd;
            let k1 = self.derivative_in(&s.x, &m, dist);
            let k2 = self.derivative_in(&(s.x + k1 * (0.5 * dt_s)), &m, dist);
            let k3 = self.derivative_in(&(s.x + k2 * (0.5 * dt_s)), &m, dist);
            let k4 = self.derivative_in(&(s.x + k3 * dt_s), &m, dist);
            return QuadState {
                x: s.x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt_s / 6.0),
                motors: m,
            };
        }
        let c = &input.pwm_cmd;
        let (x0, m0) = (s.x, s.motors);
        let k1 = self.derivative_in(&x0, &m0, dist);
        let l1 = self.motor_rate(&m0, c);
        let (x1, m1) = (x0 + k1 * (0.5 * dt_s), m0 + l1 * (0.5 * dt_s));
        let k2 = self.derivative_in(&x1, &m1, dist);
        let l2 = self.motor_rate(&m1, c);
        let (x2, m2) = (x0 + k2 * (0.5 * dt_s), m0 + l2 * (0.5 * dt_s));
        let k3 = self.derivative_in(&x2, &m2, dist);
        let l3 = self.motor_rate(&m2, c);
        let (x3, m3) = (x0 + k3 * dt_s, m0 + l3 * dt_s);
        let k4 = self.derivative_in(&x3, &m3, dist);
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
                ..Default::default()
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
