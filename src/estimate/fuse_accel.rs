//! The horizontal specific force as an observation of the accelerometer bias (bias-aware
//! filter only).
//!
//! The rotors' thrust acts along body z: the accelerometer of Beard's drag-free airframe
//! reads `(0, 0, -F/m)` at any attitude (section 5.2), so its x/y axes read
//! `a_m,xy = b_a,xy + f_ext,xy + eta`: the bias, any external force per unit mass (a gust,
//! wind, rotor drag on a real airframe) and white noise. The propagation takes `a_m` as its
//! input whatever it contains (so a gust is measured, [`super::imu_bias`]); this update adds
//! the knowledge that the external part is usually absent: `z = mean(a_m,xy)` over a window
//! of `T` seconds, `h(x) = (b_a,x, b_a,y)`, `R = (q_a / T + sigma_ext^2) I` with `q_a` the
//! accelerometer's white-noise PSD (the variance of a zero-order-hold time average of white
//! samples is `PSD / T`).
//!
//! Why it is needed: at a constant height a tilt error `delta` and an x/y bias `g delta`
//! produce the same acceleration and, with a position error `h delta`, the same pixels, so
//! without this observation the camera cannot tell them apart (6 cm at 3 m for the
//! ADIS16448's 20 mg turn-on spread) and the estimate keeps that error for the whole flight.
//!
//! A window whose mean fails the chi-square gate (a gust) is not fused: the force is real, the
//! propagation already uses it, and the bias keeps what it had learnt. A steady wind's drag is
//! indistinguishable from the bias at a constant heading (both a constant body-frame force):
//! the update takes it as bias when it arrives within the bias prior's gate
//! (docs/aerodynamics.md). The samples' noise enters both the propagation and this update; over a
//! 0.1 s window its effect on the velocity (`sigma T`, ~1 mm/s) is negligible against the
//! other terms, so the correlation is not modelled.
//!
//! Drag: a real airframe's rotors (blade flapping, induced drag) and frame push back against
//! its velocity through the air, and the accelerometer's x/y axes read that force too,
//! `d_i = -(D_i + c_i |v_i|) v_i` per unit mass along body axis `i` (the truth model's
//! `dynamics::quad::drag_body_n`). Taken as bias, a steady 1 m/s flight's 0.17 m/s^2 would
//! move the bias estimate by as much and, through the tilt it is confused with, the attitude
//! and position. With `drag_linear_per_s` / `drag_quadratic_per_m` set the update predicts
//! `h(x) = b_a,xy + mean(d_xy)` with `v = R_v1^b (v_rel + m_dot^v1)` the body velocity over the
//! ground (the relative velocity plus the target's communicated velocity; the wind is not
//! estimated). Only the bias is
//! updated: the velocity's uncertainty through the drag's Jacobian `J` adds `J P_vv J^T`
//! (averaged over the window's samples) to the noise, and the velocity is left to the camera (a drag model's error of 1 % of the
//! rotors' speed would otherwise move it by centimetres per second in every window). A window
//! with any sample from before the first fix, when the velocity is not estimated, is not fused:
//! one such window (the robot driving off under a quadrotor still at rest) would set the bias
//! wrong by a tenth of a m/s^2 with a small sigma, and the gate would then keep out every
//! correct window after it. Without the
//! target's motion (no feedforward) a window predicts no drag.

use nalgebra::{SMatrix, SVector};

use super::beard9::{ImuInput, TargetFeedforward};
use super::filter::{Core, Ctx, SpecificForceUpdate};
use super::imu_bias::{BAX, BAY, NXB};
use super::kalman;
use super::layout::Layout;
use super::params::SpecificForceFusion;
use super::report::{GateDecision, PartReport};
use super::state::{PHI, THETA, VX, VY, VZ};

impl<const N: usize, L: Layout<N>> SpecificForceUpdate<N> for Ctx<N, L> {
    /// Whether this filter fuses the specific force (a layout with accelerometer-bias states,
    /// and the observation enabled).
    fn fuses_specific_force(&self) -> bool {
        N >= NXB && self.params.specific_force.enabled
    }

    /// Adds the held sample's horizontal specific force over `dt_s` to the window.
    fn accumulate_specific_force(&self, c: &mut Core<N>, held: &ImuInput, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        c.sf_sum[0] += held.accel_mps2.x * dt_s;
        c.sf_sum[1] += held.accel_mps2.y * dt_s;
        c.sf_window_s += dt_s;
        let prm = &self.params.specific_force;
        if prm.models_drag() {
            match held.target {
                // Before the first fix the velocity is not estimated, so neither is the drag.
                Some(_) if !c.initialized => c.sf_pre_fix = true,
                Some(ff) => {
                    let (d, jac) = drag_xy(prm, &c.x, &ff);
                    c.sf_drag_sum[0] += d[0] * dt_s;
                    c.sf_drag_sum[1] += d[1] * dt_s;
                    let pvv = c.p.fixed_view::<3, 3>(VX, VX).into_owned();
                    c.sf_drag_var_sum += jac * pvv * jac.transpose() * dt_s;
                }
                None => c.sf_drag_known = false,
            }
        }
    }

    /// Fuses the window's mean once it spans `window_s`, and starts the next window.
    fn fuse_specific_force(&self, c: &mut Core<N>) -> Option<PartReport> {
        let prm = &self.params.specific_force;
        let t = c.sf_window_s;
        if t < prm.window_s - 1e-9 {
            return None;
        }
        let z = [c.sf_sum[0] / t, c.sf_sum[1] / t];
        let predicts_drag = prm.models_drag() && c.sf_drag_known && c.held.target.is_some();
        if c.sf_pre_fix {
            // A window flown (in part) before the first fix, at a speed not estimated: its
            // drag is unknown, so it says nothing about the bias.
            start_window(c);
            return None;
        }
        // The window's mean drag, and the variance of its error from the velocity's at each
        // sample, `J P_vv J^T`, averaged over the window (the errors within one window are
        // nearly equal, and the variance of a mean of equal errors is their mean variance): a
        // velocity still converging after a fix weighs its window down.
        let drag = predicts_drag.then(|| {
            (
                [c.sf_drag_sum[0] / t, c.sf_drag_sum[1] / t],
                c.sf_drag_var_sum / t,
            )
        });
        start_window(c);
        let var = self.params.imu_bias.accel_xy_psd_m2_per_s3 / t + prm.external_sigma_mps2.powi(2);
        let (nu, s, jv) = match drag {
            None => (
                SVector::<f64, 2>::new(z[0] - c.x[BAX], z[1] - c.x[BAY]),
                SMatrix::<f64, 2, 2>::new(
                    c.p[(BAX, BAX)] + var,
                    c.p[(BAX, BAY)],
                    c.p[(BAY, BAX)],
                    c.p[(BAY, BAY)] + var,
                ),
                None,
            ),
            Some((d, jv)) => {
                // The bias alone is updated: the drag model's own error (the rotors' speed,
                // the wind) is larger than what it would tell the velocity. The velocity's
                // uncertainty enters the innovation's covariance.
                let nu = SVector::<f64, 2>::new(z[0] - c.x[BAX] - d[0], z[1] - c.x[BAY] - d[1]);
                let s = SMatrix::<f64, 2, 2>::new(
                    c.p[(BAX, BAX)] + var + jv[(0, 0)],
                    c.p[(BAX, BAY)] + jv[(0, 1)],
                    c.p[(BAY, BAX)] + jv[(1, 0)],
                    c.p[(BAY, BAY)] + var + jv[(1, 1)],
                );
                (nu, s, Some(jv))
            }
        };
        let nis = s.cholesky().map(|ch| nu.dot(&ch.solve(&nu)))?;
        if !nis.is_finite() {
            return None;
        }
        let decision = if nis <= prm.gate_chi2 {
            GateDecision::Accepted
        } else {
            GateDecision::Gated
        };
        if decision == GateDecision::Accepted {
            let mut h = SMatrix::<f64, 2, N>::zeros();
            h[(0, BAX)] = 1.0;
            h[(1, BAY)] = 1.0;
            let r = SMatrix::<f64, 2, 2>::identity() * var + jv.unwrap_or_default();
            if kalman::joseph_update(&mut c.x, &mut c.p, &h, &nu, &r).is_err() {
                c.numerical_faults += 1;
                return None;
            }
            self.limit(&mut c.p);
        }
        Some(PartReport {
            nis,
            dof: 2,
            decision,
        })
    }
}

/// Empties the specific-force window for the next one.
fn start_window<const N: usize>(c: &mut Core<N>) {
    c.sf_sum = [0.0; 2];
    c.sf_window_s = 0.0;
    c.sf_drag_sum = [0.0; 2];
    c.sf_drag_var_sum = SMatrix::zeros();
    c.sf_drag_known = true;
    c.sf_pre_fix = false;
}

/// The drag per unit mass along body x and y, m/s^2, at the state `x` with the target moving
/// as `ff`, and its Jacobian in `(v_x, v_y, v_z)`: `d_i = -(D_i + c_i |v_i|) v_i` of the body
/// velocity over the ground `v = R_v1^b(phi, theta) (v_rel + m_dot^v1)`.
pub(crate) fn drag_xy<const N: usize>(
    prm: &SpecificForceFusion,
    x: &SVector<f64, N>,
    ff: &TargetFeedforward,
) -> ([f64; 2], SMatrix<f64, 2, 3>) {
    let m = ff.velocity_v1(x[super::state::PSI]);
    let v1 = nalgebra::Vector3::new(x[VX] + m[0], x[VY] + m[1], x[VZ]);
    let r = crate::frames::body_from_vehicle1(x[PHI], x[THETA]);
    let vb = r * v1;
    let mut d = [0.0; 2];
    let mut jac = SMatrix::<f64, 2, 3>::zeros();
    for i in 0..2 {
        let (lin, quad) = (prm.drag_linear_per_s[i], prm.drag_quadratic_per_m[i]);
        d[i] = -(lin + quad * vb[i].abs()) * vb[i];
        let slope = -(lin + 2.0 * quad * vb[i].abs());
        for j in 0..3 {
            jac[(i, j)] = slope * r[(i, j)];
        }
    }
    (d, jac)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::imu_bias::StateB;
    use crate::estimate::state::PSI;

    fn prm() -> SpecificForceFusion {
        crate::estimate::EstimatorParams::default().specific_force
    }

    /// Level, facing the target's direction of travel, the relative velocity zero: the body
    /// flies the target's 1 m/s along x, so `d_x = -(0.173 + 0.012) 1` and `d_y = 0`.
    #[test]
    fn drag_of_a_level_follow_is_the_airframes_drag_at_the_targets_speed() {
        let ff = TargetFeedforward {
            speed_mps: 1.0,
            accel_mps2: 0.0,
            yaw_rate_radps: 0.0,
        };
        let (d, _) = drag_xy(&prm(), &StateB::zeros(), &ff);
        assert!((d[0] + 0.185).abs() < 1e-12, "{d:?}");
        assert!(d[1].abs() < 1e-12, "{d:?}");
    }

    /// The Jacobian is the derivative of the drag in `(v_x, v_y, v_z)`, by central differences
    /// at a tilted, turning state (the quadratic term's `|v|` is smooth away from `v_i = 0`).
    #[test]
    fn drag_jacobian_matches_central_differences() {
        let mut x = StateB::zeros();
        x[VX] = 0.4;
        x[VY] = -0.7;
        x[VZ] = 0.2;
        x[PHI] = 0.15;
        x[THETA] = -0.2;
        x[PSI] = 0.6;
        let ff = TargetFeedforward {
            speed_mps: 1.3,
            accel_mps2: 0.0,
            yaw_rate_radps: 0.3,
        };
        let (_, jac) = drag_xy(&prm(), &x, &ff);
        let h = 1e-6;
        for (j, col) in [VX, VY, VZ].into_iter().enumerate() {
            let (mut a, mut b) = (x, x);
            a[col] += h;
            b[col] -= h;
            let (da, _) = drag_xy(&prm(), &a, &ff);
            let (db, _) = drag_xy(&prm(), &b, &ff);
            for i in 0..2 {
                let num = (da[i] - db[i]) / (2.0 * h);
                // Central differences of a smooth function: O(h^2) truncation, ~1e-10 round-off.
                assert!(
                    (num - jac[(i, j)]).abs() < 1e-7,
                    "d{i}/dv{j}: {num} vs {}",
                    jac[(i, j)]
                );
            }
        }
    }
}
