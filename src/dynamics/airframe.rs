//! Airframe parameters (`models/airframe.toml`) and the motor mixer of section 3.

use crate::params::{self, FieldError, Validate};
use nalgebra::{Matrix4, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// Physical parameters of the quadrotor. Units in the names; see `models/airframe.toml` for
/// where each default comes from.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Airframe {
    /// Total mass `M + 4 m`, kg.
    pub mass_kg: f64,
    /// Arm length `l` (centre to motor axis), m.
    pub arm_length_m: f64,
    /// Mass `M` of the central body, modelled as a dense sphere (section 2.3), kg.
    pub sphere_mass_kg: f64,
    /// Radius `R` of the central sphere, m.
    pub sphere_radius_m: f64,
    /// Point mass `m` of each motor, kg.
    pub motor_mass_kg: f64,
    /// Thrust per unit PWM `k1` (`F = k1 delta`), N.
    pub k1_n: f64,
    /// Yaw torque per unit PWM `k2` (`tau = k2 delta`), N m.
    pub k2_nm: f64,
    /// First-order motor lag while the thrust rises, s (0: instantaneous motors, the
    /// reference's model).
    pub motor_time_constant_s: f64,
    /// First-order motor lag while the thrust falls, s (rotors spin down on drag alone, so
    /// more slowly than the ESC spins them up).
    pub motor_time_constant_down_s: f64,
    /// Gravity, m/s^2.
    pub gravity_mps2: f64,
    /// Explicit principal inertia `[Jx, Jy, Jz]`, kg m^2; computed from section 2.3 if absent.
    #[serde(default)]
    pub inertia_kgm2: Option<[f64; 3]>,
    /// `[aero]`: the air around the airframe (drag, ground effect); see `docs/aerodynamics.md`.
    pub aero: Aero,
}

/// Which aerodynamic terms the truth model carries.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum AeroModel {
    /// The reference's drag-free rigid body (section 3): thrust along `-z_b`, no drag, no
    /// ground effect, and wind has nothing to push on.
    None,
    /// Rotor drag, frame drag and ground effect, with the air's velocity from the wind.
    Full,
}

/// `[aero]` of `models/airframe.toml`: drag and ground-effect coefficients.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Aero {
    /// `none` (the reference's drag-free body) or `full`.
    pub model: AeroModel,
    /// Lumped rotor drag of the four rotors at hover thrust, body `(x, y, z)`, N/(m/s):
    /// `F = -D v_air` per axis, each rotor's share scaling with its rotor speed
    /// (`sqrt(T_i / T_hover)`).
    pub rotor_drag_n_per_mps: [f64; 3],
    /// Frame (parasitic) drag `rho C_D A / 2` per body axis, N/(m/s)^2: `F = -c |v| v`.
    pub frame_drag_n_per_mps2: [f64; 3],
    /// Rotor radius `R` (Cheeseman-Bennett ground effect), m.
    pub rotor_radius_m: f64,
    /// Ground effect on thrust (`T / T_inf = 1 / (1 - (R / 4 z)^2)`) on or off.
    pub ground_effect: bool,
    /// Smallest rotor height over a surface the ground-effect formula is evaluated at, in
    /// rotor radii (the formula diverges at `z = R / 4`; measurements flatten near `z = R / 2`).
    pub ground_effect_min_height_radii: f64,
}

impl Aero {
    /// Whether the full model is on.
    pub fn is_full(&self) -> bool {
        self.model == AeroModel::Full
    }
}

impl params::Shipped for Airframe {
    const FILE: &'static str = "airframe.toml";
}

impl Default for Airframe {
    /// The shipped `models/airframe.toml`.
    fn default() -> Self {
        <Self as params::Shipped>::shipped()
    }
}

impl Airframe {
    /// The embedded default airframe.
    pub fn default_model() -> Result<Self, params::ParamError> {
        params::load_embedded("airframe.toml")
    }

    /// The reference's airframe (`models/airframe-reference.toml`): the shipped one with a
    /// drag-free body and instantaneous motors.
    pub fn reference_model() -> Result<Self, params::ParamError> {
        params::load_embedded("airframe-reference.toml")
    }

    /// Section 2.3: a dense sphere (M, R) plus four motor point masses m at distance l,
    /// `J_x = J_y = 2MR^2/5 + 2 l^2 m`, `J_z = 2MR^2/5 + 4 l^2 m`; or the explicit values.
    pub fn inertia(&self) -> Vector3<f64> {
        if let Some(j) = self.inertia_kgm2 {
            return Vector3::from(j);
        }
        let sphere = 2.0 * self.sphere_mass_kg * self.sphere_radius_m.powi(2) / 5.0;
        let arms = self.arm_length_m.powi(2) * self.motor_mass_kg;
        Vector3::new(
            sphere + 2.0 * arms,
            sphere + 2.0 * arms,
            sphere + 4.0 * arms,
        )
    }

    /// PWM on each motor that holds hover: `m g / (4 k1)`.
    pub fn hover_pwm(&self) -> f64 {
        self.mass_kg * self.gravity_mps2 / (4.0 * self.k1_n)
    }

    /// The section 3 mixer of this airframe.
    pub fn mixer(&self) -> Mixer {
        Mixer::new(self.k1_n, self.k2_nm, self.arm_length_m)
    }
}

impl Validate for Airframe {
    fn validate(&self) -> Result<(), FieldError> {
        params::positive("mass_kg", self.mass_kg)?;
        params::positive("arm_length_m", self.arm_length_m)?;
        params::non_negative("sphere_mass_kg", self.sphere_mass_kg)?;
        params::non_negative("sphere_radius_m", self.sphere_radius_m)?;
        params::non_negative("motor_mass_kg", self.motor_mass_kg)?;
        params::positive("k1_n", self.k1_n)?;
        params::positive("k2_nm", self.k2_nm)?;
        params::in_range(
            "motor_time_constant_s",
            self.motor_time_constant_s,
            0.0,
            1.0,
        )?;
        params::in_range(
            "motor_time_constant_down_s",
            self.motor_time_constant_down_s,
            0.0,
            1.0,
        )?;
        if (self.motor_time_constant_s == 0.0) != (self.motor_time_constant_down_s == 0.0) {
            return Err(FieldError::new(
                "motor_time_constant_down_s",
                "must be 0 exactly when motor_time_constant_s is (instantaneous motors both ways)",
            ));
        }
        let a = &self.aero;
        for i in 0..3 {
            params::in_range(
                &format!("aero.rotor_drag_n_per_mps[{i}]"),
                a.rotor_drag_n_per_mps[i],
                0.0,
                100.0,
            )?;
            params::in_range(
                &format!("aero.frame_drag_n_per_mps2[{i}]"),
                a.frame_drag_n_per_mps2[i],
                0.0,
                100.0,
            )?;
        }
        params::in_range("aero.rotor_radius_m", a.rotor_radius_m, 1e-3, 2.0)?;
        params::in_range(
            "aero.ground_effect_min_height_radii",
            a.ground_effect_min_height_radii,
            0.3,
            10.0,
        )?;
        params::in_range("gravity_mps2", self.gravity_mps2, 0.0, 100.0)?;
        let parts = self.sphere_mass_kg + 4.0 * self.motor_mass_kg;
        if parts > self.mass_kg * (1.0 + 1e-9) {
            return Err(FieldError::new(
                "mass_kg",
                format!(
                    "total mass {} kg is less than sphere + 4 motors = {parts} kg",
                    self.mass_kg
                ),
            ));
        }
        if let Some(j) = self.inertia_kgm2 {
            for (i, v) in j.iter().enumerate() {
                params::positive(&format!("inertia_kgm2[{i}]"), *v)?;
            }
            // Triangle inequality of principal moments: any physical body satisfies it.
            if j[0] + j[1] < j[2] || j[1] + j[2] < j[0] || j[0] + j[2] < j[1] {
                return Err(FieldError::new(
                    "inertia_kgm2",
                    "principal moments violate the triangle inequality (not a physical body)",
                ));
            }
        } else if self.sphere_mass_kg * self.sphere_radius_m == 0.0 && self.motor_mass_kg == 0.0 {
            return Err(FieldError::new(
                "inertia_kgm2",
                "sphere and motor masses give zero inertia; give inertia_kgm2",
            ));
        }
        if 4.0 * self.k1_n <= self.mass_kg * self.gravity_mps2 {
            return Err(FieldError::new(
                "k1_n",
                format!(
                    "4 k1 = {} N cannot lift m g = {} N",
                    4.0 * self.k1_n,
                    self.mass_kg * self.gravity_mps2
                ),
            ));
        }
        Ok(())
    }
}

/// Motor order used everywhere: front, right, back, left.
pub const FRONT: usize = 0;
/// Index of the right motor.
pub const RIGHT: usize = 1;
/// Index of the back motor.
pub const BACK: usize = 2;
/// Index of the left motor.
pub const LEFT: usize = 3;

/// Index constants of the wrench vector `(F, tau_phi, tau_theta, tau_psi)`.
pub const THRUST: usize = 0;
/// Index of the roll torque `tau_phi`.
pub const TAU_PHI: usize = 1;
/// Index of the pitch torque `tau_theta`.
pub const TAU_THETA: usize = 2;
/// Index of the yaw torque `tau_psi`.
pub const TAU_PSI: usize = 3;

/// The mixer `M` of section 3 **as corrected by errata item 1** and its inverse.
///
/// `F = k1 sum(delta)`, `tau_phi = l k1 (delta_l - delta_r)`, `tau_theta = l k1 (delta_f -
/// delta_b)` (the printed pitch row `(l k1, 0, l k1, 0)` makes M singular), `tau_psi = k2
/// (-delta_f + delta_r - delta_b + delta_l)` (front/back spin clockwise, Fig. 12).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mixer {
    /// `M`: PWM `(delta_f, delta_r, delta_b, delta_l)` to the wrench
    /// `(F, tau_phi, tau_theta, tau_psi)`.
    pub m: Matrix4<f64>,
    /// `M^-1`: wrench to PWM (closed form; the rows of `M` are orthogonal).
    pub m_inv: Matrix4<f64>,
}

/// PWM commands after clamping to `[0, 1]`, with which motors saturated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorCommand {
    /// PWM per motor (front, right, back, left), clamped to `[0, 1]`.
    pub pwm: Vector4<f64>,
    /// Per motor: the requested PWM was outside `[0, 1]`.
    pub saturated: [bool; 4],
}

impl MotorCommand {
    /// Whether any motor saturated.
    pub fn any_saturated(&self) -> bool {
        self.saturated.iter().any(|s| *s)
    }
}

impl Mixer {
    /// The mixer of thrust and torque constants `k1` (N), `k2` (N m) and arm length `l` (m).
    pub fn new(k1: f64, k2: f64, l: f64) -> Self {
        #[rustfmt::skip]
        let m = Matrix4::new(
            k1,      k1,      k1,      k1,
            0.0,     -l * k1, 0.0,     l * k1,
            l * k1,  0.0,     -l * k1, 0.0,
            -k2,     k2,      -k2,     k2,
        );
        // Closed-form inverse: rows of M are orthogonal, so M^-1 = M^T diag(1/|row|^2).
        #[rustfmt::skip]
        let m_inv = Matrix4::new(
            1.0 / (4.0 * k1), 0.0,                1.0 / (2.0 * l * k1),  -1.0 / (4.0 * k2),
            1.0 / (4.0 * k1), -1.0 / (2.0 * l * k1), 0.0,                1.0 / (4.0 * k2),
            1.0 / (4.0 * k1), 0.0,                -1.0 / (2.0 * l * k1), -1.0 / (4.0 * k2),
            1.0 / (4.0 * k1), 1.0 / (2.0 * l * k1),  0.0,                1.0 / (4.0 * k2),
        );
        Self { m, m_inv }
    }

    /// Section 3: `(F, tau_phi, tau_theta, tau_psi) = M delta`.
    pub fn wrench(&self, pwm: &Vector4<f64>) -> Vector4<f64> {
        self.m * pwm
    }

    /// Section 3: `delta = M^-1 (F, tau)`, clamped to `[0, 1]`; a NaN request yields zero
    /// thrust on that motor and is reported as saturated rather than propagated.
    pub fn pwm_for(&self, wrench: &Vector4<f64>) -> MotorCommand {
        let raw = self.m_inv * wrench;
        let mut pwm = Vector4::zeros();
        let mut saturated = [false; 4];
        for i in 0..4 {
            let d = raw[i];
            saturated[i] = !(0.0..=1.0).contains(&d);
            pwm[i] = if d.is_nan() { 0.0 } else { d.clamp(0.0, 1.0) };
        }
        MotorCommand { pwm, saturated }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn af() -> Airframe {
        Airframe::default_model().unwrap()
    }

    #[test]
    fn inverse_is_inverse() {
        let mx = af().mixer();
        let e = (mx.m_inv * mx.m - Matrix4::identity()).abs().max();
        assert!(e < 1e-12, "M^-1 M - I = {e}");
        let numeric = mx.m.try_inverse().unwrap();
        assert!((numeric - mx.m_inv).abs().max() < 1e-9);
    }

    #[test]
    fn printed_mixer_is_singular() {
        // Errata item 1: the printed pitch row (l k1, 0, l k1, 0) gives a singular M.
        let a = af();
        let (k1, k2, l) = (a.k1_n, a.k2_nm, a.arm_length_m);
        #[rustfmt::skip]
        let printed = Matrix4::new(k1, k1, k1, k1, 0.0, -l * k1, 0.0, l * k1, l * k1, 0.0, l * k1, 0.0, -k2, k2, -k2, k2);
        assert!(printed.determinant().abs() < 1e-12);
        assert!(a.mixer().m.determinant().abs() > 1e-3);
    }

    #[test]
    fn pure_roll_changes_right_and_left_only() {
        let a = af();
        let mx = a.mixer();
        let hover = mx.pwm_for(&Vector4::new(a.mass_kg * a.gravity_mps2, 0.0, 0.0, 0.0));
        let roll = mx.pwm_for(&Vector4::new(a.mass_kg * a.gravity_mps2, 0.1, 0.0, 0.0));
        let d = roll.pwm - hover.pwm;
        assert!(d[FRONT].abs() < 1e-15 && d[BACK].abs() < 1e-15);
        // Section 3: tau_phi = l (F_l - F_r): positive roll torque raises the left motor.
        assert!(d[LEFT] > 0.0 && d[RIGHT] < 0.0);
        assert!((d[LEFT] + d[RIGHT]).abs() < 1e-15);
        // And a pure pitch torque changes front/back only, front up.
        let pitch = mx.pwm_for(&Vector4::new(a.mass_kg * a.gravity_mps2, 0.0, 0.1, 0.0));
        let d = pitch.pwm - hover.pwm;
        assert!(d[RIGHT].abs() < 1e-15 && d[LEFT].abs() < 1e-15 && d[FRONT] > 0.0 && d[BACK] < 0.0);
    }

    #[test]
    fn saturation_is_reported_and_clamped() {
        let mx = af().mixer();
        let c = mx.pwm_for(&Vector4::new(100.0, 0.0, 0.0, 0.0));
        assert!(c.saturated.iter().all(|s| *s));
        assert!(c.pwm.iter().all(|p| *p == 1.0));
        let c = mx.pwm_for(&Vector4::new(f64::NAN, 0.0, 0.0, 0.0));
        assert!(c.any_saturated() && c.pwm.iter().all(|p| *p == 0.0));
    }

    #[test]
    fn inertia_formula() {
        let a = af();
        let j = a.inertia();
        let sphere = 2.0 * 0.6 * 0.08f64.powi(2) / 5.0;
        assert!((j.x - (sphere + 2.0 * 0.225f64.powi(2) * 0.1)).abs() < 1e-15);
        assert!((j.z - (sphere + 4.0 * 0.225f64.powi(2) * 0.1)).abs() < 1e-15);
    }
}
