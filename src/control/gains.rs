//! Gain design by successive loop closure (section 7.2) from the airframe and camera, with
//! per-loop overrides from `models/gains.toml`.
//!
//! Every loop is a double integrator `x'' = u / J` (eqs. 38-40 with `J` the inertia, eqs.
//! 63-65 with `J = 1`). Section 7.2's recipe: `k_p = M / A` so that a step of size `A` just
//! saturates the actuator limit `M`; `k_d` from `J s^2 + k_d s + k_p` for damping ratio
//! `zeta` (`k_d = 2 zeta sqrt(k_p J)`); `k_i` small enough that the closed-loop pair keeps its
//! damping: the integrator's real root sits at `ki_ratio * omega_n`, i.e.
//! `k_i = ki_ratio * omega_n * k_p`.

use super::pid::PidGains;
use crate::dynamics::Airframe;
use crate::params::{self, FieldError, ParamError, Validate};
use serde::{Deserialize, Serialize};

/// Design inputs (`[design]` in `models/gains.toml`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DesignParams {
    /// Damping ratio of every loop (section 7.2 uses 0.9).
    pub zeta: f64,
    /// Integrator root as a fraction of the loop's natural frequency.
    pub ki_ratio: f64,
    /// Fraction of the motors' differential authority (about hover) given to each torque
    /// loop, leaving the rest for the other axes and for thrust.
    pub torque_fraction: f64,
    /// Step sizes `A` that just saturate each loop.
    pub attitude_step_deg: f64,
    /// Yaw step `A`, deg.
    pub yaw_step_deg: f64,
    /// Horizontal position step `A`, m.
    pub position_step_m: f64,
    /// Height step `A`, m.
    pub altitude_step_m: f64,
    /// Largest commanded tilt; sets the horizontal acceleration limit `g tan(tilt)`.
    pub max_tilt_deg: f64,
    /// Fraction of the thrust margin about hover given to the altitude loop.
    pub thrust_fraction: f64,
    /// Required ratio of the attitude loop's natural frequency to the position loop's;
    /// the position loop is slowed when the step-size rule would violate it.
    pub bandwidth_separation: f64,
}

/// Optional explicit gains that replace the designed ones (`[override.<loop>]`).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GainOverrides {
    /// Roll attitude loop.
    pub roll: Option<PidGains>,
    /// Pitch attitude loop.
    pub pitch: Option<PidGains>,
    /// Heading loop.
    pub yaw: Option<PidGains>,
    /// x position loop (vehicle-1).
    pub x: Option<PidGains>,
    /// y position loop (vehicle-1).
    pub y: Option<PidGains>,
    /// In eps_s space (eq. 72 with the gains *not* multiplied by fS).
    pub altitude: Option<PidGains>,
}

/// `models/gains.toml`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GainsFile {
    /// `[design]`: the inputs of the section 7.2 design.
    pub design: DesignParams,
    /// `[override.<loop>]`: explicit gains replacing the designed ones.
    #[serde(default, rename = "override")]
    pub overrides: GainOverrides,
}

impl params::Shipped for GainsFile {
    const FILE: &'static str = "gains.toml";
}

impl Default for GainsFile {
    /// The shipped `models/gains.toml`.
    fn default() -> Self {
        <Self as params::Shipped>::shipped()
    }
}

impl GainsFile {
    /// The shipped `models/gains.toml`.
    pub fn default_model() -> Result<Self, ParamError> {
        params::load_embedded("gains.toml")
    }
}

impl Validate for GainsFile {
    fn validate(&self) -> Result<(), FieldError> {
        let d = &self.design;
        params::in_range("design.zeta", d.zeta, 0.1, 2.0)?;
        params::in_range("design.ki_ratio", d.ki_ratio, 0.0, 0.5)?;
        params::in_range("design.torque_fraction", d.torque_fraction, 0.01, 1.0)?;
        params::in_range("design.attitude_step_deg", d.attitude_step_deg, 0.5, 60.0)?;
        params::in_range("design.yaw_step_deg", d.yaw_step_deg, 0.5, 180.0)?;
        params::positive("design.position_step_m", d.position_step_m)?;
        params::positive("design.altitude_step_m", d.altitude_step_m)?;
        params::in_range("design.max_tilt_deg", d.max_tilt_deg, 1.0, 60.0)?;
        params::in_range("design.thrust_fraction", d.thrust_fraction, 0.01, 1.0)?;
        params::in_range(
            "design.bandwidth_separation",
            d.bandwidth_separation,
            1.0,
            50.0,
        )?;
        let o = &self.overrides;
        for (name, g) in [
            ("roll", o.roll),
            ("pitch", o.pitch),
            ("yaw", o.yaw),
            ("x", o.x),
            ("y", o.y),
            ("altitude", o.altitude),
        ] {
            if let Some(g) = g {
                let f = |k: &str| format!("override.{name}.{k}");
                params::non_negative(&f("kp"), g.kp)?;
                params::non_negative(&f("ki"), g.ki)?;
                params::non_negative(&f("kd"), g.kd)?;
                params::positive(&f("limit"), g.limit)?;
            }
        }
        Ok(())
    }
}

/// One designed loop, with what it was designed from (for printing).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopDesign {
    /// The gains in use (designed, or the override).
    pub gains: PidGains,
    /// Natural frequency of the PD loop, rad/s.
    pub omega_n: f64,
    /// Actuator limit M and step A used by `k_p = M / A`.
    pub limit_m: f64,
    /// The step `A`: rad for the attitude and heading loops, m for position and altitude.
    pub step_a: f64,
    /// The gains come from `[override]` rather than the design.
    pub overridden: bool,
}

/// All gains of section 7.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Gains {
    /// Roll attitude loop (section 7.2), torque in N m.
    pub roll: LoopDesign,
    /// Pitch attitude loop (section 7.2), torque in N m.
    pub pitch: LoopDesign,
    /// Heading loop (section 7.5), torque in N m.
    pub yaw: LoopDesign,
    /// x position loop (section 7.4), acceleration in m/s^2.
    pub x: LoopDesign,
    /// y position loop (section 7.4), acceleration in m/s^2.
    pub y: LoopDesign,
    /// eps_s-space gains (k_ps, k_is, k_ds); eq. (72)'s hatted gains are these times fS.
    pub altitude: LoopDesign,
    /// Horizontal acceleration limit g tan(max_tilt), m/s^2.
    pub accel_limit_mps2: f64,
    /// Largest commanded roll and pitch, rad.
    pub max_tilt_rad: f64,
    /// Vertical acceleration limit |u_z|, m/s^2.
    pub uz_limit_mps2: f64,
}

/// Section 7.2's design of a loop `J x'' = u`, limit `m`, step `a`.
pub(crate) fn design_loop(j: f64, m: f64, a: f64, zeta: f64, ki_ratio: f64) -> LoopDesign {
    let kp = m / a;
    let omega_n = (kp / j).sqrt();
    let kd = 2.0 * zeta * omega_n * j;
    let ki = ki_ratio * omega_n * kp;
    LoopDesign {
        gains: PidGains {
            kp,
            ki,
            kd,
            limit: m,
        },
        omega_n,
        limit_m: m,
        step_a: a,
        overridden: false,
    }
}

fn apply(d: LoopDesign, o: Option<PidGains>) -> LoopDesign {
    match o {
        Some(g) => LoopDesign {
            gains: g,
            overridden: true,
            ..d
        },
        None => d,
    }
}

impl Gains {
    /// Designs every loop from the airframe (inertia, mixer authority about hover).
    pub fn design(af: &Airframe, file: &GainsFile) -> Self {
        let d = &file.design;
        let j = af.inertia();
        let hover = af.hover_pwm();
        // Largest symmetric PWM excursion about hover before a motor hits 0 or 1.
        let excursion = hover.min(1.0 - hover);
        let tau_rp = 2.0 * af.arm_length_m * af.k1_n * excursion * d.torque_fraction;
        let tau_yaw = 4.0 * af.k2_nm * excursion * d.torque_fraction;
        let att_a = d.attitude_step_deg.to_radians();
        let roll = design_loop(j.x, tau_rp, att_a, d.zeta, d.ki_ratio);
        let pitch = design_loop(j.y, tau_rp, att_a, d.zeta, d.ki_ratio);
        let yaw = design_loop(
            j.z,
            tau_yaw,
            d.yaw_step_deg.to_radians(),
            d.zeta,
            d.ki_ratio,
        );

        let max_tilt = d.max_tilt_deg.to_radians();
        let a_max = af.gravity_mps2 * max_tilt.tan();
        let mut pos = design_loop(1.0, a_max, d.position_step_m, d.zeta, d.ki_ratio);
        let omega_att = roll.omega_n.min(pitch.omega_n);
        if pos.omega_n * d.bandwidth_separation > omega_att {
            // Keep the outer loop slower than the inner one: choose omega_n, then k_p.
            let w = omega_att / d.bandwidth_separation;
            pos = design_loop(
                1.0,
                w * w * d.position_step_m,
                d.position_step_m,
                d.zeta,
                d.ki_ratio,
            );
            pos.limit_m = a_max;
            pos.gains.limit = a_max;
        }
        let f_max = 4.0 * af.k1_n;
        let g = af.gravity_mps2;
        let uz_max = (f_max / af.mass_kg - g).min(g) * d.thrust_fraction;
        let alt = design_loop(1.0, uz_max, d.altitude_step_m, d.zeta, d.ki_ratio);
        let o = &file.overrides;
        Self {
            roll: apply(roll, o.roll),
            pitch: apply(pitch, o.pitch),
            yaw: apply(yaw, o.yaw),
            x: apply(pos, o.x),
            y: apply(pos, o.y),
            altitude: apply(alt, o.altitude),
            accel_limit_mps2: a_max,
            max_tilt_rad: max_tilt,
            uz_limit_mps2: uz_max,
        }
    }

    /// A human-readable table of the designed gains.
    pub fn table(&self) -> String {
        let mut s = String::from("loop      kp         ki         kd         limit      omega_n\n");
        for (name, l) in [
            ("roll", self.roll),
            ("pitch", self.pitch),
            ("yaw", self.yaw),
            ("x", self.x),
            ("y", self.y),
            ("altitude", self.altitude),
        ] {
            s += &format!(
                "{name:<9} {:<10.4} {:<10.4} {:<10.4} {:<10.4} {:<8.3}{}\n",
                l.gains.kp,
                l.gains.ki,
                l.gains.kd,
                l.gains.limit,
                l.omega_n,
                if l.overridden { " (override)" } else { "" }
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    /// Roots of `J s^3 + kd s^2 + kp s + ki` (closed loop of `J x'' = u` under PID).
    fn closed_loop_roots(j: f64, g: &PidGains) -> Vec<nalgebra::Complex<f64>> {
        let companion = Matrix3::new(
            -g.kd / j,
            -g.kp / j,
            -g.ki / j,
            1.0,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
        );
        companion.complex_eigenvalues().iter().copied().collect()
    }

    #[test]
    fn designed_loops_have_the_requested_damping() {
        let af = Airframe::default_model().unwrap();
        let file = GainsFile::default_model().unwrap();
        let gains = Gains::design(&af, &file);
        let j = af.inertia();
        for (name, jj, l) in [
            ("roll", j.x, gains.roll),
            ("pitch", j.y, gains.pitch),
            ("yaw", j.z, gains.yaw),
            ("x", 1.0, gains.x),
            ("altitude", 1.0, gains.altitude),
        ] {
            // PD only: damping exactly zeta.
            let pd = PidGains { ki: 0.0, ..l.gains };
            let roots = closed_loop_roots(jj, &pd);
            let pair = roots
                .iter()
                .find(|r| r.im.abs() > 1e-9)
                .expect("complex pair");
            let zeta = -pair.re / pair.norm();
            assert!(
                (zeta - file.design.zeta).abs() < 1e-6,
                "{name}: zeta {zeta}"
            );
            // With the integrator the pair stays well damped (ki "not significantly" changing
            // the damping, section 7.2: within 0.1 of the design).
            let roots = closed_loop_roots(jj, &l.gains);
            assert!(roots.iter().all(|r| r.re < 0.0), "{name}: unstable");
            if let Some(pair) = roots.iter().find(|r| r.im.abs() > 1e-9) {
                let z = -pair.re / pair.norm();
                assert!(
                    (z - file.design.zeta).abs() < 0.1,
                    "{name}: zeta with ki {z}"
                );
            }
        }
        // k_p = M / A for the attitude loops.
        assert!(
            (gains.roll.gains.kp * file.design.attitude_step_deg.to_radians() - gains.roll.limit_m)
                .abs()
                < 1e-12
        );
        // Inner/outer separation holds.
        assert!(gains.roll.omega_n >= file.design.bandwidth_separation * gains.x.omega_n - 1e-9);
    }

    #[test]
    fn overrides_replace_designed_gains() {
        let af = Airframe::default_model().unwrap();
        let mut file = GainsFile::default_model().unwrap();
        let g = PidGains {
            kp: 1.0,
            ki: 0.0,
            kd: 0.5,
            limit: 2.0,
        };
        file.overrides.x = Some(g);
        let gains = Gains::design(&af, &file);
        assert_eq!(gains.x.gains, g);
        assert!(gains.x.overridden && !gains.y.overridden);
    }
}
