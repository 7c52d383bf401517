//! IMU scale-factor states: the bias-aware filter ([`super::imu_bias`], 15 states) with the
//! scale-factor errors of the gyro's and the accelerometer's z axes appended (17 states),
//! selected by `[imu_scale] enabled = true` in the estimator file (absent: off, and the
//! 15-state filter runs unchanged).
//!
//! State (17): the 15 of [`super::imu_bias`] (same indices), then [`SGZ`] (gyro z scale
//! factor `s_gz`, fraction) and [`SAZ`] (accelerometer z scale factor `s_az`).
//!
//! **Model.** The sensors are `y = (1 + s) x + b + eta` per axis (`src/sensors.rs` with the
//! calibrated gain `k = 1` the filter assumes), so the filter's inputs are
//! `w_z = (w_m,z - b_gz) / (1 + s_gz)` and `a_z = (a_m,z - b_az) / (1 + s_az)`; the x/y axes
//! are corrected for their bias only, as in [`super::imu_bias`]. The scale factors are random
//! walks (`s_dot = eta_s`, PSD from the file; 0, a constant scale factor, unless the user's
//! IMU drifts with temperature). The white noise is taken through `1 / (1 + s)` at `s = 0` (a
//! relative change of `2 s` = 0.4 % of a variance at `s = 0.002`, neglected).
//!
//! **Why states, and why only the z axes.** Without them the filter estimates the effective
//! bias `b + s x` and claims the turn-on spread's certainty about it, while the truth is `b`:
//! measured on the imperfect recording (`datasets/imperfect`, 0.2 % scale factors), `b_gz` has
//! a NEES of 3.5 (0.2 % of the circle's 0.33 rad/s yaw rate) and `b_az` 5.1 (0.2 % of g).
//! Two formulations fix the covariance: scale-factor states, or Schmidt-Kalman "consider"
//! states (in the covariance, never updated). States are used because (1) they need no
//! change to any measurement update: every fusion is written once over the state layout
//! (`Filter<N, L>`, zero Jacobian columns for the extra states), while a consider state needs
//! the shared Joseph update to zero its rows of the gain; (2) a user's scale factor becomes
//! observable whenever the yaw rate or the thrust changes (turns of a figure eight, climbs),
//! and only a state learns it then; where it is not observable (a constant-rate circle, hover
//! at `a_z = -g`) the estimate stays at its prior along the unobservable combination
//! `b + s x`, and the covariance keeps the prior's share of it, which is what a consider
//! state gives too. Only z: the x/y gyro axes read the roll and pitch rates, zero-mean
//! oscillations below ~0.3 rad/s, so a 0.2 % error is below 0.6 mrad/s while it lasts and
//! integrates to `s delta_phi` ~ 0.2 mrad of attitude (under the attitude's sigma); the x/y
//! accelerometer axes read ~0 (the thrust acts along body z, [`super::fuse_accel`]), so
//! their scale factor multiplies nothing and is neither observable nor needed.
//!
//! **Cost.** The 15-state sub-step is reused ([`super::imu_bias`]'s linearisation point and
//! blocks at the scale-corrected input); the two scale columns of `A` are the bias columns
//! times the corrected rate / specific force, and the covariance step uses the same sparse
//! block products with eight bias-like columns instead of six.

use nalgebra::{SMatrix, SVector, Vector3};

use super::beard9::{ImuInput, Input, Model};
use super::imu_bias::{self, BAX, BAZ, BGX, BGZ, NB, NXB};
use super::kalman::{mul_sparse_t, symmetrize};
use super::params::{EstimatorParams, ImuBiasParams, ImuScaleParams, ProcessNoise};
use super::state::{NX, PSI};
use crate::frames::wrap_angle;

/// Number of states of the scale-factor filter.
pub const NXS: usize = 17;
/// Gyro z scale-factor error (fraction: the gyro reads `(1 + s_gz)` times the rate).
pub const SGZ: usize = 15;
/// Accelerometer z scale-factor error (fraction).
pub const SAZ: usize = 16;

/// The 17-state vector: the 15 of the bias-aware filter, then `s_gz`, `s_az`.
pub type StateS = SVector<f64, NXS>;
/// Covariance of the 17-state vector.
pub type CovS = SMatrix<f64, NXS, NXS>;

/// The states after the navigation block: six biases, then the two scale factors.
const NE: usize = NXS - NX;

/// The 15 bias-aware states of a scale-factor state.
fn head(x: &StateS) -> imu_bias::StateB {
    x.fixed_rows::<NXB>(0).into_owned()
}

/// Gyro and accelerometer corrected for bias and (on z) scale factor, as the 9-state model's
/// input, and the corrected horizontal specific force.
fn corrected(x: &StateS, u: &ImuInput) -> (Input, [f64; 2]) {
    let mut w = u.gyro_radps - Vector3::new(x[BGX], x[BGX + 1], x[BGZ]);
    let mut a = u.accel_mps2 - Vector3::new(x[BAX], x[BAX + 1], x[BAZ]);
    w.z /= 1.0 + x[SGZ];
    a.z /= 1.0 + x[SAZ];
    (
        Input {
            gyro_radps: w,
            accel_z_mps2: a.z,
            target: u.target,
        },
        [a.x, a.y],
    )
}

fn lin(m: &Model, x: &StateS, u: &ImuInput) -> imu_bias::Lin {
    let (u9, axy) = corrected(x, u);
    imu_bias::lin_with(m, &head(x), u9, axy)
}

/// `f(x, u)`: [`imu_bias::f`] at the scale-corrected input; the bias and scale rows are zero.
pub fn f(m: &Model, x: &StateS, u: &ImuInput) -> StateS {
    f_lin(&lin(m, x, u))
}

fn f_lin(l: &imu_bias::Lin) -> StateS {
    let mut d = StateS::zeros();
    d.fixed_rows_mut::<NXB>(0).copy_from(&imu_bias::f_lin(l));
    d
}

/// Columns of `A_ne` (navigation rows; 0-5 the biases as in [`imu_bias`], 6 `s_gz`, 7
/// `s_az`) that can be non-zero: [`imu_bias`]'s bias pattern, with `s_gz` wherever `b_gz`
/// acts and `s_az` wherever `b_az` does (each scale column is its bias column times the
/// corrected input). `analytic_structure_is_the_declared_one` checks it.
const A_NE_NZ: [&[usize]; NX] = [
    &[1, 2, 6],
    &[1, 2, 6],
    &[],
    &[1, 2, 3, 4, 5, 6, 7],
    &[1, 2, 4, 5, 6, 7],
    &[3, 4, 5, 7],
    &[0, 1, 2, 6],
    &[1, 2, 6],
    &[1, 2, 6],
];

/// The non-zero blocks of `A` and `Q` (the bias and scale rows of `A` are zero, their block of
/// `Q` the constant random-walk diagonal).
struct Blocks {
    a_nn: SMatrix<f64, NX, NX>,
    a_ne: SMatrix<f64, NX, NE>,
    q_nn: SMatrix<f64, NX, NX>,
}

/// [`imu_bias`]'s blocks at the corrected input, with the scale chain rule: `dw_z/db_gz =
/// -1 / (1 + s_gz)` and `dw_z/ds_gz = -w_z / (1 + s_gz)` (likewise for `a_z`), so the `b_gz`
/// column is divided by `1 + s_gz` and the `s_gz` column is that times `w_z`.
fn blocks(n: &ProcessNoise, b: &ImuBiasParams, x: &StateS, l: &imu_bias::Lin) -> Blocks {
    let bl = imu_bias::blocks(n, b, l);
    let mut a_ne = SMatrix::<f64, NX, NE>::zeros();
    a_ne.fixed_columns_mut::<NB>(0).copy_from(&bl.a_nb);
    let (kg, ka) = (1.0 / (1.0 + x[SGZ]), 1.0 / (1.0 + x[SAZ]));
    let (wz, az) = (l.u9.gyro_radps.z, l.u9.accel_z_mps2);
    for i in 0..NX {
        a_ne[(i, BGZ - NX)] *= kg;
        a_ne[(i, BAZ - NX)] *= ka;
        a_ne[(i, SGZ - NX)] = a_ne[(i, BGZ - NX)] * wz;
        a_ne[(i, SAZ - NX)] = a_ne[(i, BAZ - NX)] * az;
    }
    Blocks {
        a_nn: bl.a_nn,
        a_ne,
        q_nn: bl.q_nn,
    }
}

/// The random-walk PSDs of the six biases and the two scale factors (the diagonal of `Q`'s
/// extra block).
fn q_extra(b: &ImuBiasParams, s: &ImuScaleParams) -> [f64; NE] {
    let (g, a) = (
        b.gyro_bias_rw_psd_rad2_per_s3,
        b.accel_bias_rw_psd_m2_per_s5,
    );
    [
        g,
        g,
        g,
        a,
        a,
        a,
        s.gyro_z_rw_psd_per_s,
        s.accel_z_rw_psd_per_s,
    ]
}

/// Analytic `A = df/dx` (17 x 17), checked against [`jacobian_a_numerical`].
pub fn jacobian_a(m: &Model, prm: &EstimatorParams, x: &StateS, u: &ImuInput) -> CovS {
    let bl = blocks(&prm.process_noise, &prm.imu_bias, x, &lin(m, x, u));
    let mut a = CovS::zeros();
    a.fixed_view_mut::<NX, NX>(0, 0).copy_from(&bl.a_nn);
    a.fixed_view_mut::<NX, NE>(0, NX).copy_from(&bl.a_ne);
    a
}

/// Central-difference `df/dx` with step `h` (the heading difference wrapped).
pub fn jacobian_a_numerical(m: &Model, x: &StateS, u: &ImuInput, h: f64) -> CovS {
    let mut a = CovS::zeros();
    for j in 0..NXS {
        let (mut xp, mut xm) = (*x, *x);
        xp[j] += h;
        xm[j] -= h;
        let d = (f(m, &xp, u) - f(m, &xm, u)) / (2.0 * h);
        a.set_column(j, &d);
    }
    a
}

/// Continuous process noise `Q` (17 x 17): [`imu_bias`]'s navigation block and the bias and
/// scale random walks on the diagonal.
pub fn process_noise(m: &Model, prm: &EstimatorParams, x: &StateS, u: &ImuInput) -> CovS {
    let bl = blocks(&prm.process_noise, &prm.imu_bias, x, &lin(m, x, u));
    let mut q = CovS::zeros();
    q.fixed_view_mut::<NX, NX>(0, 0).copy_from(&bl.q_nn);
    for (k, v) in q_extra(&prm.imu_bias, &prm.imu_scale)
        .into_iter()
        .enumerate()
    {
        q[(NX + k, NX + k)] = v;
    }
    q
}

/// One sub-step, `P = Phi P Phi^T + Q h` with `Phi = [[F, B], [0, I]]` (`F = I + A_nn h`,
/// `B = A_ne h`), formed from the 9 x 9 and 9 x 8 blocks with the sparse products of
/// [`imu_bias::propagate`] (see there for the block formula); the mean is advanced by the
/// estimator file's `[prediction] integration` (Euler or midpoint, as in
/// [`imu_bias::propagate_with`]: the 17-state filter must predict exactly as the 15-state one
/// it extends, or its noise floors, measured on the 15-state filter, claim too much).
pub fn propagate(
    m: &Model,
    prm: &EstimatorParams,
    x: &mut StateS,
    p: &mut CovS,
    u: &ImuInput,
    h: f64,
) {
    let l = lin(m, x, u);
    let bl = blocks(&prm.process_noise, &prm.imu_bias, x, &l);
    let dx = prm
        .prediction
        .integration
        .rate(x, f_lin(&l), h, |xm| f(m, xm, u));
    let fm = SMatrix::<f64, NX, NX>::identity() + bl.a_nn * h;
    let bm = bl.a_ne * h;
    let pnn = p.fixed_view::<NX, NX>(0, 0).into_owned();
    let pne = p.fixed_view::<NX, NE>(0, NX).into_owned();
    let pee = p.fixed_view::<NE, NE>(NX, NX).into_owned();
    let nn = &imu_bias::A_NN_NZ;
    // F P_ne + B P_ee and F P_nn + B P_en, as transposes of the right products.
    let m2 = (mul_sparse_t(&pne.transpose(), &fm, nn)
        + mul_sparse_t(&pee.transpose(), &bm, &A_NE_NZ))
    .transpose();
    let m1 =
        (mul_sparse_t(&pnn.transpose(), &fm, nn) + mul_sparse_t(&pne, &bm, &A_NE_NZ)).transpose();
    let mut new_nn = mul_sparse_t(&m1, &fm, nn) + mul_sparse_t(&m2, &bm, &A_NE_NZ) + bl.q_nn * h;
    symmetrize(&mut new_nn);
    p.fixed_view_mut::<NX, NX>(0, 0).copy_from(&new_nn);
    p.fixed_view_mut::<NX, NE>(0, NX).copy_from(&m2);
    p.fixed_view_mut::<NE, NX>(NX, 0).copy_from(&m2.transpose());
    for (k, v) in q_extra(&prm.imu_bias, &prm.imu_scale)
        .into_iter()
        .enumerate()
    {
        p[(NX + k, NX + k)] += v * h;
    }
    *x += dx * h;
    x[PSI] = wrap_angle(x[PSI]);
}

/// Index names of the 17 states, for logs and reports (the first 15 are
/// [`imu_bias::STATE_NAMES`]).
pub const STATE_NAMES: [&str; NXS] = [
    "p_x", "p_y", "p_z", "v_x", "v_y", "v_z", "phi", "theta", "psi_rel", "b_gx", "b_gy", "b_gz",
    "b_ax", "b_ay", "b_az", "s_gz", "s_az",
];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::beard9::TargetFeedforward;
    use crate::estimate::imu_bias::tests::{model, uniform};
    use crate::estimate::params::MeanIntegration;
    use crate::estimate::state::{PHI, PZ, THETA};

    fn params() -> EstimatorParams {
        EstimatorParams {
            imu_scale: ImuScaleParams {
                enabled: true,
                gyro_z_sigma: 0.002,
                accel_z_sigma: 0.002,
                gyro_z_rw_psd_per_s: 1e-9,
                accel_z_rw_psd_per_s: 2e-9,
            },
            ..EstimatorParams::default()
        }
    }

    /// A random state (tilts within 0.5 rad, scale factors within 5 %), SPD covariance and
    /// input (rates within 0.7 rad/s, specific force around hover).
    fn random_point(seed: &mut u64, ff: bool) -> (StateS, CovS, ImuInput) {
        let mut x = StateS::from_fn(|_, _| uniform(seed));
        x[PHI] *= 0.5;
        x[THETA] *= 0.5;
        x[PSI] *= 3.0;
        x[PZ] = -3.0 + uniform(seed);
        for i in BGX..NXB {
            x[i] *= 0.05;
        }
        x[SGZ] *= 0.05;
        x[SAZ] *= 0.05;
        let l = CovS::from_fn(|i, j| if j <= i { 0.03 * uniform(seed) } else { 0.0 });
        let p = l * l.transpose() + CovS::identity() * 1e-6;
        let u = ImuInput {
            gyro_radps: Vector3::from_fn(|_, _| 0.7 * uniform(seed)),
            accel_mps2: Vector3::new(uniform(seed), uniform(seed), -9.81 + 2.0 * uniform(seed)),
            target: ff.then(|| TargetFeedforward {
                speed_mps: 1.0,
                accel_mps2: uniform(seed),
                yaw_rate_radps: uniform(seed),
            }),
        };
        (x, p, u)
    }

    /// The analytic Jacobian (scale columns included) equals the central difference to its
    /// truncation error: step 1e-6 on O(1) second derivatives leaves ~1e-12, round-off
    /// ~1e-16 / 1e-6 = 1e-10; 1e-7 leaves margin. Every configuration, 50 random points each.
    #[test]
    fn analytic_jacobian_matches_numerical() {
        let prm = params();
        let mut seed = 17u64;
        let mut largest = [0.0f64; 2];
        for fr in [false, true] {
            for ff in [false, true] {
                for _ in 0..50 {
                    let (x, _, u) = random_point(&mut seed, ff);
                    let m = model(fr);
                    let a = jacobian_a(&m, &prm, &x, &u);
                    let an = jacobian_a_numerical(&m, &x, &u, 1e-6);
                    let err = (a - an).abs().max();
                    assert!(err < 1e-7, "frame_rotation {fr} ff {ff}: max error {err:e}");
                    largest[0] = largest[0].max(a.column(SGZ).amax());
                    largest[1] = largest[1].max(a.column(SAZ).amax());
                }
            }
        }
        // The scale columns are exercised, not trivially zero (|w_z| up to 0.7 rad/s,
        // |a_z| ~ g at these points).
        assert!(largest[0] > 0.1 && largest[1] > 1.0, "{largest:?}");
    }

    /// With zero scale factors the model is the 15-state one exactly, and its `A` the
    /// 15-state `A` in the first 15 columns.
    #[test]
    fn zero_scale_reduces_to_the_bias_model() {
        let mut seed = 5u64;
        for _ in 0..50 {
            let (mut x, _, u) = random_point(&mut seed, true);
            x[SGZ] = 0.0;
            x[SAZ] = 0.0;
            let m = model(true);
            let d = f(&m, &x, &u);
            let d15 = imu_bias::f(&m, &head(&x), &u);
            assert_eq!(d.fixed_rows::<NXB>(0).into_owned(), d15);
            assert_eq!(d[SGZ], 0.0);
            assert_eq!(d[SAZ], 0.0);
            let a = jacobian_a(&m, &EstimatorParams::default(), &x, &u);
            let a15 = imu_bias::jacobian_a(&m, &head(&x), &u);
            assert_eq!(a.fixed_view::<NXB, NXB>(0, 0).into_owned(), a15);
        }
    }

    /// With zero scale factors one sub-step advances the navigation and bias states exactly
    /// as the 15-state filter's, with either integration rule (the 17-state filter once
    /// ignored `[prediction] integration` and integrated by Euler while the 15-state one used
    /// the midpoint rule).
    #[test]
    fn zero_scale_propagates_as_the_bias_model() {
        let mut seed = 13u64;
        for integration in [MeanIntegration::Euler, MeanIntegration::Midpoint] {
            let mut prm = params();
            prm.prediction.integration = integration;
            for _ in 0..20 {
                let m = model(true);
                let (mut x, p0, u) = random_point(&mut seed, true);
                x[SGZ] = 0.0;
                x[SAZ] = 0.0;
                let mut p = p0;
                let (mut x15, mut p15) = (head(&x), p0.fixed_view::<NXB, NXB>(0, 0).into_owned());
                let h = 1.0 / 120.0;
                propagate(&m, &prm, &mut x, &mut p, &u, h);
                imu_bias::propagate_with(
                    &m,
                    &prm.process_noise,
                    &prm.imu_bias,
                    &mut x15,
                    &mut p15,
                    &u,
                    h,
                    integration,
                );
                assert_eq!(head(&x), x15, "{integration:?}");
                // The covariance differs by the scale states' coupling (their columns of
                // Phi act on the prior's cross terms), so only the mean is compared here.
            }
        }
    }

    /// The block-structured sub-step equals the dense `Phi P Phi^T + Q h` (`Phi = I + A h`)
    /// to round-off (entries ~1e-3, sums of ~40 terms: 1e-16 absolute), with the Euler mean.
    #[test]
    fn block_propagation_equals_dense() {
        let mut prm = params();
        prm.prediction.integration = MeanIntegration::Euler;
        let mut seed = 9u64;
        for fr in [false, true] {
            for ff in [false, true] {
                for _ in 0..20 {
                    let m = model(fr);
                    let (x0, p0, u) = random_point(&mut seed, ff);
                    let h = 1.0 / 120.0;
                    let phi = CovS::identity() + jacobian_a(&m, &prm, &x0, &u) * h;
                    let dense = phi * p0 * phi.transpose() + process_noise(&m, &prm, &x0, &u) * h;
                    let x_dense = x0 + f(&m, &x0, &u) * h;
                    let (mut x, mut p) = (x0, p0);
                    propagate(&m, &prm, &mut x, &mut p, &u, h);
                    let err = (p - dense).abs().max();
                    assert!(err < 1e-16, "covariance: max difference {err:e}");
                    let mut dx = x - x_dense;
                    dx[PSI] = wrap_angle(dx[PSI]);
                    assert!(dx.amax() < 1e-15, "state: {:e}", dx.amax());
                }
            }
        }
    }

    /// Every entry of `A_ne` outside [`A_NE_NZ`] is exactly zero at random points in every
    /// configuration: the sparse products skip only true zeros.
    #[test]
    fn analytic_structure_is_the_declared_one() {
        let prm = params();
        let mut seed = 23u64;
        for fr in [false, true] {
            for ff in [false, true] {
                for _ in 0..50 {
                    let (x, _, u) = random_point(&mut seed, ff);
                    let bl = blocks(
                        &prm.process_noise,
                        &prm.imu_bias,
                        &x,
                        &lin(&model(fr), &x, &u),
                    );
                    for (i, nz) in A_NE_NZ.iter().enumerate() {
                        for j in 0..NE {
                            if !nz.contains(&j) {
                                assert_eq!(bl.a_ne[(i, j)], 0.0, "A_ne ({i}, {j})");
                            }
                        }
                    }
                }
            }
        }
    }
}
