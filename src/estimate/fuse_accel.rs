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
//! A window whose mean fails the chi-square gate (a gust, steady wind) is not fused and never
//! re-admitted: a persistent external force is real, the propagation already uses it, and the
//! bias keeps what it had learnt. The samples' noise enters both the propagation and this
//! update; over a 0.1 s window its effect on the velocity (`sigma T`, ~1 mm/s) is negligible
//! against the other terms, so the correlation is not modelled.

use nalgebra::{SMatrix, SVector};

use super::beard9::ImuInput;
use super::filter::{Core, Ctx, SpecificForceUpdate};
use super::imu_bias::{BAX, BAY, NXB};
use super::kalman;
use super::layout::Layout;
use super::report::{GateDecision, PartReport};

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
    }

    /// Fuses the window's mean once it spans `window_s`, and starts the next window.
    fn fuse_specific_force(&self, c: &mut Core<N>) -> Option<PartReport> {
        let prm = &self.params.specific_force;
        let t = c.sf_window_s;
        if t < prm.window_s - 1e-9 {
            return None;
        }
        let z = [c.sf_sum[0] / t, c.sf_sum[1] / t];
        c.sf_sum = [0.0; 2];
        c.sf_window_s = 0.0;
        let var = self.params.imu_bias.accel_xy_psd_m2_per_s3 / t + prm.external_sigma_mps2.powi(2);
        let nu = SVector::<f64, 2>::new(z[0] - c.x[BAX], z[1] - c.x[BAY]);
        let s = SMatrix::<f64, 2, 2>::new(
            c.p[(BAX, BAX)] + var,
            c.p[(BAX, BAY)],
            c.p[(BAY, BAX)],
            c.p[(BAY, BAY)] + var,
        );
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
            let r = SMatrix::<f64, 2, 2>::identity() * var;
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
