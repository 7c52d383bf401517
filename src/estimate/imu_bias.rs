//! The bias-aware propagation model: Beard's nine navigation states of section 6.6 augmented
//! with the gyro bias (3) and the accelerometer bias (3), driven by the full specific force.
//!
//! State (15): `x = (p, v, phi, theta, psi_rel, b_g, b_a)`, the first nine exactly as in
//! [`super::beard9`] (same indices), then [`BGX`]..[`BGZ`] (gyro bias, rad/s) and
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
//! - `p_dot = v` (plus the frame-rotation transport terms of [`super::beard9`]);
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

use super::beard9::{self, ImuInput, Input, Model};
use super::kalman::{mul_sparse_t, symmetrize};
use super::params::{ImuBiasParams, MeanIntegration, ProcessNoise};
use super::state::{State, NX, PHI, PSI, PX, PY, PZ, THETA, VX, VY, VZ};
use crate::frames::{self, wrap_angle};

/// Number of states of the bias-aware filter.
pub const NXB: usize = 15;
/// Gyro bias, body x/y/z, rad/s.
pub const BGX: usize = 9;
/// Index of the gyro bias on body y, rad/s.
pub const BGY: usize = 10;
/// Index of the gyro bias on body z, rad/s.
pub const BGZ: usize = 11;
/// Accelerometer bias, body x/y/z, m/s^2.
pub const BAX: usize = 12;
/// Index of the accelerometer bias on body y, m/s^2.
pub const BAY: usize = 13;
/// Index of the accelerometer bias on body z, m/s^2.
pub const BAZ: usize = 14;

/// The 15-state vector: the nine navigation states, then the gyro and accelerometer biases.
pub type StateB = SVector<f64, NXB>;
/// Covariance of the 15-state vector.
pub type CovB = SMatrix<f64, NXB, NXB>;

/// The navigation part of a bias-aware state.
pub(crate) fn nav(x: &StateB) -> State {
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

/// The linearisation point of the bias-aware model, shared by `f`, `A` and `Q` of one
/// sub-step: the full-form model, the bias-corrected inputs, the navigation state, the
/// trigonometry ([`beard9::Point`]) and `R_b^v1`.
pub(super) struct Lin {
    m: Model,
    pub(super) u9: Input,
    pub(super) axy: [f64; 2],
    x9: State,
    pt: beard9::Point,
    pub(super) r: Matrix3<f64>,
}

fn lin(m: &Model, x: &StateB, u: &ImuInput) -> Lin {
    let (u9, axy) = corrected(x, u);
    lin_with(m, x, u9, axy)
}

/// [`lin`] at already corrected inputs (the scale-factor layout, [`super::imu_scale`],
/// corrects them itself).
pub(super) fn lin_with(m: &Model, x: &StateB, u9: Input, axy: [f64; 2]) -> Lin {
    let m = full_form(m);
    let x9 = nav(x);
    let pt = beard9::Point::new(&m, &x9, &u9);
    // R_b^v1 (errata item 4: R_v1^b = R_phi R_theta) from the shared sines and cosines.
    let r = frames::vehicle1_from_body_sin_cos(pt.sp, pt.cp, pt.st, pt.ct);
    Lin {
        m,
        u9,
        axy,
        x9,
        pt,
        r,
    }
}

/// `f(x, u)`: section 6.6's model (frame rotation and feedforward as configured) with the
/// bias-corrected inputs, plus the horizontal specific force `R_b^v1 (a_x, a_y, 0)`.
pub fn f(m: &Model, x: &StateB, u: &ImuInput) -> StateB {
    f_lin(&lin(m, x, u))
}

pub(super) fn f_lin(l: &Lin) -> StateB {
    let d9 = beard9::f_at(&l.m, &l.x9, &l.u9, &l.pt);
    let mut d = StateB::zeros();
    d.fixed_rows_mut::<NX>(0).copy_from(&d9);
    let (sp, cp, st, ct) = (l.pt.sp, l.pt.cp, l.pt.st, l.pt.ct);
    let axy = l.axy;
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

pub(super) const NB: usize = NXB - NX;

/// The non-zero blocks of `A` and `Q`: `A_nn` (navigation rows and columns), `A_nb`
/// (navigation rows, bias columns) and the navigation block of `Q` (the bias rows of `A` are
/// zero and the bias block of `Q` is the constant random-walk diagonal).
pub(super) struct Blocks {
    pub(super) a_nn: SMatrix<f64, NX, NX>,
    pub(super) a_nb: SMatrix<f64, NX, NB>,
    pub(super) q_nn: SMatrix<f64, NX, NX>,
}

/// Columns of `A_nn` (and `Phi_nn = I + A_nn h`) that can be non-zero, row by row, ascending:
/// [`beard9::jacobian_a`]'s entries for the full form with frame rotation and feedforward, the
/// diagonal, and the specific-force terms of [`blocks`]. Every other entry is exactly zero
/// (`analytic_structure_is_the_declared_one` checks it).
pub(super) const A_NN_NZ: [&[usize]; NX] = [
    &[PX, PY, VX, PHI, THETA],
    &[PX, PY, VY, PHI, THETA],
    &[PZ, VZ],
    &[VX, VY, PHI, THETA, PSI],
    &[VX, VY, PHI, THETA, PSI],
    &[VZ, PHI, THETA],
    &[PHI, THETA],
    &[PHI, THETA],
    &[PHI, THETA, PSI],
];

/// Columns of `A_nb` that can be non-zero (0-2 gyro bias, 3-5 accelerometer bias): `-G`'s
/// gyro columns (attitude rows, and the frame-rotation terms on `p_x, p_y, v_x, v_y`) and
/// `-R_b^v1` on the velocity rows (`R_b^v1`'s (1, 0) entry is zero).
const A_NB_NZ: [&[usize]; NX] = [
    &[1, 2],
    &[1, 2],
    &[],
    &[1, 2, 3, 4, 5],
    &[1, 2, 4, 5],
    &[3, 4, 5],
    &[0, 1, 2],
    &[1, 2],
    &[1, 2],
];

pub(super) fn blocks(n: &ProcessNoise, b: &ImuBiasParams, l: &Lin) -> Blocks {
    let (m, x9, u9) = (&l.m, &l.x9, &l.u9);
    let mut a_nn = beard9::jacobian_a_at(m, x9, u9, &l.pt);
    let g9 = beard9::jacobian_g_at(m, x9, &l.pt);
    let (sp, cp, st, ct) = (l.pt.sp, l.pt.cp, l.pt.st, l.pt.ct);
    let (ax, ay) = (l.axy[0], l.axy[1]);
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
    let r = &l.r;
    for i in 0..3 {
        for k in 0..3 {
            a_nb[(VX + i, 3 + k)] = -r[(i, k)];
        }
    }
    // The bias-aware filter's own unmodelled acceleration replaces the 9-state allowance.
    let (acc_xy, acc_vz) = match b.unmodelled_accel_psd_m2_per_s3 {
        Some(q) => (q, b.unmodelled_accel_vz_psd_m2_per_s3.unwrap_or(q)),
        None => (n.accel_xy_psd_m2_per_s3, n.accel_vz_psd_m2_per_s3),
    };
    let mut q_nn = beard9::process_noise_from_g(n, &g9, u9.target.is_some(), acc_xy, acc_vz);
    for i in 0..3 {
        for j in 0..3 {
            q_nn[(VX + i, VX + j)] +=
                b.accel_xy_psd_m2_per_s3 * (r[(i, 0)] * r[(j, 0)] + r[(i, 1)] * r[(j, 1)]);
        }
    }
    Blocks { a_nn, a_nb, q_nn }
}

/// Analytic `A = df/dx` (15 x 15). The navigation block is [`beard9::jacobian_a`] at the
/// corrected input plus the derivatives of the horizontal specific-force terms; the bias
/// columns are `-G` of the gyro columns ([`beard9::jacobian_g`]) and `-R_b^v1` on the velocity
/// rows; the bias rows are zero.
pub fn jacobian_a(m: &Model, x: &StateB, u: &ImuInput) -> CovB {
    let n = crate::estimate::EstimatorParams::default();
    let bl = blocks(&n.process_noise, &n.imu_bias, &lin(m, x, u));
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

/// Continuous-time process noise: [`beard9::process_noise`] (gyro and `a_z` white noise through
/// `G`, unmodelled acceleration, target random walks) on the navigation block, the white noise
/// of `a_x, a_y` through `R_b^v1`, and the bias random walks on the bias block.
pub fn process_noise(
    m: &Model,
    n: &ProcessNoise,
    b: &ImuBiasParams,
    x: &StateB,
    u: &ImuInput,
) -> CovB {
    let bl = blocks(n, b, &lin(m, x, u));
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
/// `F` and `B` are sparse (32 of 81 and 23 of 54 entries can be non-zero: `A_NN_NZ`,
/// `A_NB_NZ`); the products skip their zeros and sum the rest in the dense order. The
/// trigonometry, `G` and `R_b^v1` are computed once (`Lin`) for `f`, `A` and `Q`.
pub fn propagate(
    m: &Model,
    n: &ProcessNoise,
    b: &ImuBiasParams,
    x: &mut StateB,
    p: &mut CovB,
    u: &ImuInput,
    h: f64,
) {
    propagate_with(m, n, b, x, p, u, h, MeanIntegration::Euler);
}

/// [`propagate`] with the mean advanced by `integration`: Euler (`x += h f(x, u)`) or the
/// explicit midpoint rule (`x += h f(x + (h/2) f(x, u), u)`, one more evaluation of `f`).
/// The covariance step is the same in both (`Phi` and `Q` at the start of the sub-step).
#[allow(clippy::too_many_arguments)]
pub fn propagate_with(
    m: &Model,
    n: &ProcessNoise,
    b: &ImuBiasParams,
    x: &mut StateB,
    p: &mut CovB,
    u: &ImuInput,
    h: f64,
    integration: MeanIntegration,
) {
    let l = lin(m, x, u);
    let bl = blocks(n, b, &l);
    let dx = integration.rate(x, f_lin(&l), h, |xm| f(m, xm, u));
    let fm = SMatrix::<f64, NX, NX>::identity() + bl.a_nn * h;
    let bm = bl.a_nb * h;
    let pnn = p.fixed_view::<NX, NX>(0, 0).into_owned();
    let pnb = p.fixed_view::<NX, NB>(0, NX).into_owned();
    let pbb = p.fixed_view::<NB, NB>(NX, NX).into_owned();
    // F P_nb + B P_bb and F P_nn + B P_bn as transposes of P^T F^T + ... (P_nn and P_bb
    // are symmetric in value, but their stored transposes are used so nothing relies on it).
    let m2 = (mul_sparse_t(&pnb.transpose(), &fm, &A_NN_NZ)
        + mul_sparse_t(&pbb.transpose(), &bm, &A_NB_NZ))
    .transpose();
    let m1 = (mul_sparse_t(&pnn.transpose(), &fm, &A_NN_NZ) + mul_sparse_t(&pnb, &bm, &A_NB_NZ))
        .transpose();
    let mut new_nn =
        mul_sparse_t(&m1, &fm, &A_NN_NZ) + mul_sparse_t(&m2, &bm, &A_NB_NZ) + bl.q_nn * h;
    symmetrize(&mut new_nn);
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
pub(super) mod tests {
    use super::*;
    use crate::estimate::beard9::TargetFeedforward;
    use crate::estimate::params::ModelForm;

    pub(in crate::estimate) fn model(frame_rotation: bool) -> Model {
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
        let d9 = beard9::f(&m, &nav(&x), &u.beard9());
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
    /// The sub-step written plainly, without the shared linearisation point and the sparse
    /// products (dense `Phi P Phi^T` blocks, `G` and the trigonometry recomputed per use):
    /// the reference the optimised [`propagate`] must reproduce bit for bit.
    fn reference_propagate(
        m: &Model,
        n: &ProcessNoise,
        b: &ImuBiasParams,
        x: &mut StateB,
        p: &mut CovB,
        u: &ImuInput,
        h: f64,
    ) {
        let m = full_form(m);
        let (u9, axy) = corrected(x, u);
        let x9 = nav(x);
        let mut a_nn = beard9::jacobian_a(&m, &x9, &u9);
        let g9 = beard9::jacobian_g(&m, &x9, &u9);
        let (sp, cp) = x[PHI].sin_cos();
        let (st, ct) = x[THETA].sin_cos();
        let (ax, ay) = (axy[0], axy[1]);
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
        let r = crate::frames::body_from_vehicle1(x[PHI], x[THETA]).transpose();
        for i in 0..3 {
            for k in 0..3 {
                a_nb[(VX + i, 3 + k)] = -r[(i, k)];
            }
        }
        // The dense G Q_u G^T of beard9::process_noise before the sparse product.
        let (acc_xy, acc_vz) = match b.unmodelled_accel_psd_m2_per_s3 {
            Some(q) => (q, b.unmodelled_accel_vz_psd_m2_per_s3.unwrap_or(q)),
            None => (n.accel_xy_psd_m2_per_s3, n.accel_vz_psd_m2_per_s3),
        };
        let qu = SVector::<f64, { beard9::NU }>::new(
            n.gyro_psd_rad2_per_s,
            n.gyro_psd_rad2_per_s,
            n.gyro_psd_rad2_per_s,
            n.accel_z_psd_m2_per_s3,
        );
        let mut q_nn = g9
            * SMatrix::<f64, { beard9::NU }, { beard9::NU }>::from_diagonal(&qu)
            * g9.transpose();
        let (acc, yaw) = if u9.target.is_some() {
            (
                n.target_accel_psd_ff_m2_per_s3,
                n.target_yaw_rate_psd_ff_rad2_per_s,
            )
        } else {
            (
                n.target_accel_psd_m2_per_s3,
                n.target_yaw_rate_psd_rad2_per_s,
            )
        };
        q_nn[(VX, VX)] += acc_xy + acc;
        q_nn[(VY, VY)] += acc_xy + acc;
        q_nn[(VZ, VZ)] += acc_vz;
        q_nn[(PSI, PSI)] += yaw;
        for i in 0..3 {
            for j in 0..3 {
                q_nn[(VX + i, VX + j)] +=
                    b.accel_xy_psd_m2_per_s3 * (r[(i, 0)] * r[(j, 0)] + r[(i, 1)] * r[(j, 1)]);
            }
        }
        let d9 = beard9::f(&m, &x9, &u9);
        let mut dx = StateB::zeros();
        dx.fixed_rows_mut::<NX>(0).copy_from(&d9);
        dx[VX] += ct * axy[0] + st * sp * axy[1];
        dx[VY] += cp * axy[1];
        dx[VZ] += -st * axy[0] + ct * sp * axy[1];
        let fm = SMatrix::<f64, NX, NX>::identity() + a_nn * h;
        let bm = a_nb * h;
        let pnn = p.fixed_view::<NX, NX>(0, 0).into_owned();
        let pnb = p.fixed_view::<NX, NB>(0, NX).into_owned();
        let pbb = p.fixed_view::<NB, NB>(NX, NX).into_owned();
        let m2 = fm * pnb + bm * pbb;
        let m1 = fm * pnn + bm * pnb.transpose();
        let mut new_nn = m1 * fm.transpose() + m2 * bm.transpose() + q_nn * h;
        symmetrize(&mut new_nn);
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

    /// A deterministic pseudo-random sequence in [-1, 1) (splitmix64), for varied test points.
    pub(in crate::estimate) fn uniform(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = *seed;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    /// A random state, input and SPD covariance (`L L^T` with a random lower `L`).
    fn random_point(seed: &mut u64, ff: bool) -> (StateB, CovB, ImuInput) {
        let mut x = StateB::from_fn(|_, _| uniform(seed));
        x[PHI] *= 0.5;
        x[THETA] *= 0.5;
        x[PSI] *= 3.0;
        x[PZ] = -3.0 + uniform(seed);
        let l = CovB::from_fn(|i, j| if j <= i { 0.03 * uniform(seed) } else { 0.0 });
        let p = l * l.transpose() + CovB::identity() * 1e-6;
        let mut u = input(ff);
        u.gyro_radps += Vector3::from_fn(|_, _| 0.5 * uniform(seed));
        u.accel_mps2 += Vector3::from_fn(|_, _| 0.5 * uniform(seed));
        if let Some(t) = u.target.as_mut() {
            t.accel_mps2 = uniform(seed);
            t.yaw_rate_radps = uniform(seed);
        }
        (x, p, u)
    }

    /// The optimised sub-step (shared trigonometry, one `G`, sparse `Phi` products) equals
    /// the dense reference bit for bit over 200 random points in every configuration, and
    /// over 100 chained steps (so round-off cannot accumulate differently either). `==` on
    /// f64 is exact (it only identifies +0 and -0).
    #[test]
    fn propagate_equals_the_dense_reference_bit_for_bit() {
        let mut seed = 12u64;
        let n = crate::estimate::EstimatorParams::default().process_noise;
        for fr in [false, true] {
            for ff in [false, true] {
                for unmodelled in [None, Some(1e-5)] {
                    let m = model(fr);
                    let b = ImuBiasParams {
                        unmodelled_accel_psd_m2_per_s3: unmodelled,
                        ..ImuBiasParams::default()
                    };
                    for _ in 0..50 {
                        let (x0, p0, u) = random_point(&mut seed, ff);
                        let (mut xa, mut pa, mut xb, mut pb) = (x0, p0, x0, p0);
                        propagate(&m, &n, &b, &mut xa, &mut pa, &u, 1.0 / 120.0);
                        reference_propagate(&m, &n, &b, &mut xb, &mut pb, &u, 1.0 / 120.0);
                        assert_eq!(xa, xb, "state, fr {fr} ff {ff}");
                        assert_eq!(pa, pb, "covariance, fr {fr} ff {ff}");
                    }
                    let (mut xa, mut pa, u) = random_point(&mut seed, ff);
                    let (mut xb, mut pb) = (xa, pa);
                    for _ in 0..100 {
                        propagate(&m, &n, &b, &mut xa, &mut pa, &u, 0.004);
                        reference_propagate(&m, &n, &b, &mut xb, &mut pb, &u, 0.004);
                    }
                    assert_eq!(pa, pb, "100 steps, fr {fr} ff {ff}");
                    assert_eq!(xa, xb, "100 steps, fr {fr} ff {ff}");
                }
            }
        }
    }

    /// Every entry of `A_nn` and `A_nb` outside [`A_NN_NZ`] / [`A_NB_NZ`] is exactly zero at
    /// random points in every configuration: the sparse products skip only true zeros.
    #[test]
    fn analytic_structure_is_the_declared_one() {
        let mut seed = 7u64;
        let n = crate::estimate::EstimatorParams::default();
        for fr in [false, true] {
            for ff in [false, true] {
                for _ in 0..50 {
                    let (x, _, u) = random_point(&mut seed, ff);
                    let bl = blocks(&n.process_noise, &n.imu_bias, &lin(&model(fr), &x, &u));
                    for i in 0..NX {
                        for j in 0..NX {
                            if !A_NN_NZ[i].contains(&j) {
                                assert_eq!(bl.a_nn[(i, j)], 0.0, "A_nn ({i}, {j})");
                            }
                        }
                        for j in 0..NB {
                            if !A_NB_NZ[i].contains(&j) {
                                assert_eq!(bl.a_nb[(i, j)], 0.0, "A_nb ({i}, {j})");
                            }
                        }
                    }
                }
            }
        }
    }

    /// `R_b^v1` from the shared sines and cosines equals the product of the frame rotations.
    #[test]
    fn v1_from_body_equals_the_rotation_product() {
        let mut seed = 3u64;
        for _ in 0..200 {
            let (x, _, u) = random_point(&mut seed, false);
            let l = lin(&model(true), &x, &u);
            let r = crate::frames::body_from_vehicle1(x[PHI], x[THETA]).transpose();
            assert_eq!(l.r, r);
        }
    }
}
