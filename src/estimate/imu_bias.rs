//! The bias-aware propagation model: Beard's nine navigation states of section 6.6 augmented
//! with the gyro bias (3) and the accelerometer bias (3), driven by the full specific force.
//!
//! State (15): `x = (p, v, phi, theta, psi_rel, b_g, b_a)`, the first nine exactly as in
//! [`super::ekf`] (same indices), then [`BGX`]..[`BGZ`] (gyro bias, rad/s) and
//! [`BAX`]..[`BAZ`] (accelerometer bias, m/s^2), both in body axes.
//!
//! **Formulation: augmented state, Euler angles.** The filter keeps section 6.6's total-state
//! continuous-discrete EKF and appends the six bias states instead of switching to an
//! error-state (multiplicative quaternion) filter. Reasons: (1) the camera, altimeter, heading
//! and size models, their numerical Jacobians and every gate stay exactly as they are — the
//! bias columns of their Jacobians are zero — so there is one fusion implementation for both
//! layouts; (2) Beard's 9-state filter is the first nine rows of this one, which is what keeps
//! `model = "beard9"` a selectable subset rather than a second code path; (3) the Euler
//! singularity at `theta = +-90 deg` that motivates error-state filters is far outside this
//! vehicle's envelope (`|phi|, |theta| < 0.5 rad`; the controller saturates its commanded
//! tilt well below that), so the additive Euler error is as good as a rotation-vector error
//! here.
//!
//! Model: with `w = w_m - b_g` and `a = a_m - b_a` (measured minus bias),
//! - `p_dot = v` (plus the frame-rotation transport terms of [`super::ekf`]);
//! - `v_dot = R_b^v1(phi, theta) a + g e_3 - m_ddot^v1`: eqs. (35)-(37) generalised from
//!   `(0, 0, a_z)` to the full specific force, so a gust's horizontal force, which the
//!   accelerometer measures in `a_x, a_y`, moves the velocity estimate directly;
//! - Euler kinematics eq. (18) with `w`; `psi_rel_dot = psi_dot - u2`;
//! - `b_g_dot = eta_bg`, `b_a_dot = eta_ba`: random walks whose PSDs are the sensor's
//!   datasheet random-walk densities squared.
//!
//! Observability: `b_g` is observed through the attitude the camera and the dynamics pin down
//! (roll/pitch through the pixel motion, yaw through the tag heading); `b_a,z` through the
//! altimeter and the tag size. At a constant height `b_a,x` trades one for one against a
//! tilt error (`g delta_theta = delta b_a,x`) that the camera cannot tell from a lateral
//! offset; the filter keeps the prior (the turn-on spread) on that direction, which is what
//! makes its covariance honest rather than falsely certain.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::ekf::{self, ImuInput, Input, Model, State, NX, PHI, PSI, THETA, VX, VY, VZ};
use super::params::{ImuBiasParams, ProcessNoise};
use crate::frames::{self, wrap_angle};

/// Number of states of the bias-aware filter.
pub const NXB: usize = 15;
/// Gyro bias, body x/y/z, rad/s.
pub const BGX: usize = 9;
pub const BGY: usize = 10;
pub const BGZ: usize = 11;
/// Accelerometer bias, body x/y/z, m/s^2.
pub const BAX: usize = 12;
pub const BAY: usize = 13;
pub const BAZ: usize = 14;

pub type StateB = SVector<f64, NXB>;
pub type CovB = SMatrix<f64, NXB, NXB>;

/// The navigation part of a bias-aware state.
pub fn nav(x: &StateB) -> State {
    x.fixed_rows::<NX>(0).into_owned()
}

/// Bias-corrected gyro and accelerometer as the 9-state model's input, and the corrected
/// horizontal specific force `(a_x, a_y)`.
fn corrected(x: &StateB, u: &ImuInput) -> (Input, [f64; 2]) {
    let w = u.gyro_radps - Vector3::new(x[BGX], x[BGY], x[BGZ]);
    let a = u.accel_mps2 - Vector3::new(x[BAX], x[BAY], x[BAZ]);
    (
        Input {
            gyro_radps: w,
            accel_z_mps2: a.z,
            target: u.target,
        },
        [a.x, a.y],
    )
}

/// `R_b^v1(phi, theta)`, body to vehicle-1 (errata item 4: `R_v1^b = R_phi R_theta`).
fn v1_from_body(phi: f64, theta: f64) -> Matrix3<f64> {
    frames::body_from_vehicle1(phi, theta).transpose()
}

/// `f(x, u)`: section 6.6's model (frame rotation and feedforward as configured) with the
/// bias-corrected inputs, plus the horizontal specific force `R_b^v1 (a_x, a_y, 0)`.
pub fn f(m: &Model, x: &StateB, u: &ImuInput) -> StateB {
    let (u9, axy) = corrected(x, u);
    let d9 = ekf::f(&full_form(m), &nav(x), &u9);
    let mut d = StateB::zeros();
    d.fixed_rows_mut::<NX>(0).copy_from(&d9);
    let (sp, cp) = x[PHI].sin_cos();
    let (st, ct) = x[THETA].sin_cos();
    // R_b^v1 (a_x, a_y, 0) = (ct a_x + st sp a_y, cp a_y, -st a_x + ct sp a_y).
    d[VX] += ct * axy[0] + st * sp * axy[1];
    d[VY] += cp * axy[1];
    d[VZ] += -st * axy[0] + ct * sp * axy[1];
    d
}

/// The bias-aware model always uses the full kinematics (the small-angle form drops the
/// terms the gyro bias acts through).
fn full_form(m: &Model) -> Model {
    Model {
        form: super::params::ModelForm::Full,
        ..*m
    }
}

const NB: usize = NXB - NX;

/// The non-zero blocks of `A` and `Q`: `A_nn` (navigation rows and columns), `A_nb`
/// (navigation rows, bias columns) and the navigation block of `Q` (the bias rows of `A` are
/// zero and the bias block of `Q` is the constant random-walk diagonal).
struct Blocks {
    a_nn: SMatrix<f64, NX, NX>,
    a_nb: SMatrix<f64, NX, NB>,
    q_nn: SMatrix<f64, NX, NX>,
}

fn blocks(m: &Model, n: &ProcessNoise, b: &ImuBiasParams, x: &StateB, u: &ImuInput) -> Blocks {
    let m = full_form(m);
    let (u9, axy) = corrected(x, u);
    let x9 = nav(x);
    let mut a_nn = ekf::jacobian_a(&m, &x9, &u9);
    let g9 = ekf::jacobian_g(&m, &x9, &u9);
    let (sp, cp) = x[PHI].sin_cos();
    let (st, ct) = x[THETA].sin_cos();
    let (ax, ay) = (axy[0], axy[1]);
    // Derivatives of R_b^v1 (a_x, a_y, 0) with respect to phi and theta.
    a_nn[(VX, PHI)] += st * cp * ay;
    a_nn[(VX, THETA)] += -st * ax + ct * sp * ay;
    a_nn[(VY, PHI)] += -sp * ay;
    a_nn[(VZ, PHI)] += ct * cp * ay;
    a_nn[(VZ, THETA)] += -ct * ax - st * sp * ay;
    let mut a_nb = SMatrix::<f64, NX, NB>::zeros();
    for k in 0..3 {
        for i in 0..NX {
            a_nb[(i, k)] = -g9[(i, k)];
        }
    }
    let r = v1_from_body(x[PHI], x[THETA]);
    for i in 0..3 {
        for k in 0..3 {
            a_nb[(VX + i, 3 + k)] = -r[(i, k)];
        }
    }
    let mut q_nn = match b.unmodelled_accel_psd_m2_per_s3 {
        Some(q) => ekf::process_noise(
            &m,
            &ProcessNoise {
                accel_xy_psd_m2_per_s3: q,
                accel_vz_psd_m2_per_s3: b.unmodelled_accel_vz_psd_m2_per_s3.unwrap_or(q),
                ..n.clone()
            },
            &x9,
            &u9,
        ),
        None => ekf::process_noise(&m, n, &x9, &u9),
    };
    for i in 0..3 {
        for j in 0..3 {
            q_nn[(VX + i, VX + j)] +=
                b.accel_xy_psd_m2_per_s3 * (r[(i, 0)] * r[(j, 0)] + r[(i, 1)] * r[(j, 1)]);
        }
    }
    Blocks { a_nn, a_nb, q_nn }
}

/// Analytic `A = df/dx` (15 x 15). The navigation block is [`ekf::jacobian_a`] at the
/// corrected input plus the derivatives of the horizontal specific-force terms; the bias
/// columns are `-G` of the gyro columns ([`ekf::jacobian_g`]) and `-R_b^v1` on the velocity
/// rows; the bias rows are zero.
pub fn jacobian_a(m: &Model, x: &StateB, u: &ImuInput) -> CovB {
    let n = crate::estimate::EstimatorParams::default();
    let bl = blocks(m, &n.process_noise, &n.imu_bias, x, u);
    let mut a = CovB::zeros();
    a.fixed_view_mut::<NX, NX>(0, 0).copy_from(&bl.a_nn);
    a.fixed_view_mut::<NX, NB>(0, NX).copy_from(&bl.a_nb);
    a
}

/// Central-difference `df/dx`, the check of [`jacobian_a`].
pub fn jacobian_a_numerical(m: &Model, x: &StateB, u: &ImuInput, h: f64) -> CovB {
    let mut a = CovB::zeros();
    for j in 0..NXB {
        let mut xp = *x;
        let mut xm = *x;
        xp[j] += h;
        xm[j] -= h;
        a.set_column(j, &((f(m, &xp, u) - f(m, &xm, u)) / (2.0 * h)));
    }
    a
}

/// Continuous-time process noise: [`ekf::process_noise`] (gyro and `a_z` white noise through
/// `G`, unmodelled acceleration, target random walks) on the navigation block, the white noise
/// of `a_x, a_y` through `R_b^v1`, and the bias random walks on the bias block.
pub fn process_noise(
    m: &Model,
    n: &ProcessNoise,
    b: &ImuBiasParams,
    x: &StateB,
    u: &ImuInput,
) -> CovB {
    let bl = blocks(m, n, b, x, u);
    let mut q = CovB::zeros();
    q.fixed_view_mut::<NX, NX>(0, 0).copy_from(&bl.q_nn);
    for k in 0..3 {
        q[(BGX + k, BGX + k)] = b.gyro_bias_rw_psd_rad2_per_s3;
        q[(BAX + k, BAX + k)] = b.accel_bias_rw_psd_m2_per_s5;
    }
    q
}

/// One Euler sub-step (Algorithm 2, lines 5-7) exploiting the block structure: the bias rows
/// of `A` are zero, so with `Phi = [[F, B], [0, I]]` (`F = I + A_nn h`, `B = A_nb h`)
/// `Phi P Phi^T + Q h` is formed from 9 x 9 and 9 x 6 products only:
/// `P_nn' = (F P_nn + B P_bn) F^T + (F P_nb + B P_bb) B^T + Q_nn h`,
/// `P_nb' = F P_nb + B P_bb`, `P_bb' = P_bb + Q_bb h`.
pub fn propagate(
    m: &Model,
    n: &ProcessNoise,
    b: &ImuBiasParams,
    x: &mut StateB,
    p: &mut CovB,
    u: &ImuInput,
    h: f64,
) {
    let bl = blocks(m, n, b, x, u);
    let dx = f(m, x, u);
    let fm = SMatrix::<f64, NX, NX>::identity() + bl.a_nn * h;
    let bm = bl.a_nb * h;
    let pnn = p.fixed_view::<NX, NX>(0, 0).into_owned();
    let pnb = p.fixed_view::<NX, NB>(0, NX).into_owned();
    let pbb = p.fixed_view::<NB, NB>(NX, NX).into_owned();
    let m2 = fm * pnb + bm * pbb;
    let m1 = fm * pnn + bm * pnb.transpose();
    let mut new_nn = m1 * fm.transpose() + m2 * bm.transpose() + bl.q_nn * h;
    ekf::symmetrize(&mut new_nn);
    p.fixed_view_mut::<NX, NX>(0, 0).copy_from(&new_nn);
    p.fixed_view_mut::<NX, NB>(0, NX).copy_from(&m2);
    p.fixed_view_mut::<NB, NX>(NX, 0).copy_from(&m2.transpose());
    for k in 0..3 {
        p[(BGX + k, BGX + k)] += b.gyro_bias_rw_psd_rad2_per_s3 * h;
        p[(BAX + k, BAX + k)] += b.accel_bias_rw_psd_m2_per_s5 * h;
    }
    *x += dx * h;
    x[PSI] = wrap_angle(x[PSI]);
}

/// The gyro and accelerometer bias of a state.
pub fn biases(x: &StateB) -> (Vector3<f64>, Vector3<f64>) {
    (
        Vector3::new(x[BGX], x[BGY], x[BGZ]),
        Vector3::new(x[BAX], x[BAY], x[BAZ]),
    )
}

/// Index names for logs and plots.
pub const STATE_NAMES: [&str; NXB] = [
    "p_x", "p_y", "p_z", "v_x", "v_y", "v_z", "phi", "theta", "psi_rel", "b_gx", "b_gy", "b_gz",
    "b_ax", "b_ay", "b_az",
];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::ekf::TargetFeedforward;
    use crate::estimate::params::ModelForm;

    fn model(frame_rotation: bool) -> Model {
        Model {
            form: ModelForm::Full,
            frame_rotation,
            gravity_mps2: 9.81,
        }
    }

    fn state() -> StateB {
        StateB::from_column_slice(&[
            0.3, -0.2, -3.0, 0.4, -0.1, 0.05, 0.12, -0.09, 0.7, 0.01, -0.02, 0.005, 0.1, -0.05, 0.2,
        ])
    }

    fn input(target: bool) -> ImuInput {
        ImuInput {
            gyro_radps: Vector3::new(0.2, -0.3, 0.4),
            accel_mps2: Vector3::new(0.8, -0.6, -9.5),
            target: target.then_some(TargetFeedforward {
                speed_mps: 1.0,
                accel_mps2: 0.2,
                yaw_rate_radps: 0.3,
            }),
        }
    }

    /// The analytic Jacobian equals the central difference to the difference's truncation
    /// error: step 1e-6 on O(1) second derivatives gives ~1e-12, round-off ~1e-16/1e-6 =
    /// 1e-10; 1e-7 leaves margin.
    #[test]
    fn analytic_jacobian_matches_numerical() {
        for fr in [false, true] {
            for ff in [false, true] {
                let (m, x, u) = (model(fr), state(), input(ff));
                let a = jacobian_a(&m, &x, &u);
                let an = jacobian_a_numerical(&m, &x, &u, 1e-6);
                let err = (a - an).abs().max();
                assert!(err < 1e-7, "frame_rotation {fr} ff {ff}: max error {err:e}");
            }
        }
    }

    /// With zero biases and `a_x = a_y = 0` the model is section 6.6's (full form) exactly.
    #[test]
    fn reduces_to_beard9_without_bias_and_horizontal_force() {
        let m = model(true);
        let mut x = state();
        for i in BGX..NXB {
            x[i] = 0.0;
        }
        let mut u = input(true);
        u.accel_mps2.x = 0.0;
        u.accel_mps2.y = 0.0;
        let d = f(&m, &x, &u);
        let d9 = ekf::f(&m, &nav(&x), &u.beard9());
        assert_eq!(d.fixed_rows::<NX>(0).into_owned(), d9);
        assert!(d.fixed_rows::<6>(NX).iter().all(|v| *v == 0.0));
    }

    /// The block-structured covariance step equals the dense `Phi P Phi^T + Q h`.
    #[test]
    fn block_propagation_equals_dense() {
        let (m, u) = (model(true), input(true));
        let n = crate::estimate::EstimatorParams::default().process_noise;
        let b = ImuBiasParams::default();
        let mut x = state();
        let mut p = CovB::identity() * 1e-3;
        for i in 0..NXB {
            for j in 0..NXB {
                if i != j {
                    p[(i, j)] = 1e-5 * ((i * 7 + j * 7) % 5) as f64;
                }
            }
        }
        let h = 0.008;
        let phi = CovB::identity() + jacobian_a(&m, &x, &u) * h;
        let dense = phi * p * phi.transpose() + process_noise(&m, &n, &b, &x, &u) * h;
        propagate(&m, &n, &b, &mut x, &mut p, &u, h);
        // The same sums in a different order: equal to round-off (entries are ~1e-3).
        let err = (p - dense).abs().max();
        assert!(err < 1e-16, "max difference {err:e}");
    }
}
