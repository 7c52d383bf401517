//! Beard's 9-state filter (Beard 2008, section 6.6, Algorithm 2, `model = "beard9"`): the
//! propagation model of the navigation state ([`super::state`]), its Jacobians and process
//! noise, and the Euler sub-step that advances the state and its covariance.
//!
//! Input `u`: gyro `(p, q, r)`, accelerometer `a_z = -F/m` (specific force, section 5.2), and
//! optionally the target's communicated `V_t, u1, u2` (section 7.6 feedforward).
//!
//! **Feedforward.** The printed feedforward `f` subtracts the target velocity from the
//! position rows *and* the target acceleration from the velocity rows, which counts the
//! target motion twice for any one choice of velocity state. Here the velocity state is the
//! relative velocity, so the position rows are `p_dot = v` and only the target acceleration
//! enters: `v_dot = a_quad^v1 - m_ddot^v1` with
//! `m_dot^v1 = V_t (cos(-psi_rel), sin(-psi_rel))` and
//! `m_ddot^v1 = R_v^v1 m_ddot^i = u1 (cos psi_rel, -sin psi_rel) + V_t u2 (sin psi_rel, cos psi_rel)`
//! (the inertial target acceleration resolved in v1, consistent with `a_quad^v1` of eq. (34);
//! the printed `m_ddot` mixes in the frame rotation and drops `V_t`). The relative heading
//! obeys `psi_rel_dot = psi_dot - u2`.
//!
//! **Frame rotation** (optional, [`Model::frame_rotation`]): the vehicle-1 frame turns with
//! the quadrotor yaw rate `psi_dot = (q s_phi + r c_phi) / c_theta` (eq. 18), which adds the
//! transport terms `p_dot += psi_dot (p_y, -p_x, 0)` and `v_dot += psi_dot (v_y, -v_x, 0)`
//! (`d/dt R_v^v1(psi) = psi_dot [[0, 1, 0], [-1, 0, 0], [0, 0, 0]] R_v^v1`).

use nalgebra::{SMatrix, Vector3};

use super::kalman::{mul_sparse_t, symmetrize};
use super::params::{MeanIntegration, ModelForm, ProcessNoise};
use super::state::{Cov, State, NX, PHI, PSI, PX, PY, PZ, THETA, VX, VY, VZ};
use crate::frames::wrap_angle;

/// Number of noisy inputs in `G` (gyro p, q, r and accelerometer a_z).
pub const NU: usize = 4;

/// The target robot's communicated motion (section 7.6): `V_t`, `u1 = V_t_dot`,
/// `u2 = psi_t_dot`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetFeedforward {
    /// `V_t`: the target's forward speed, m/s.
    pub speed_mps: f64,
    /// `u1`, m/s^2.
    pub accel_mps2: f64,
    /// `u2`, rad/s.
    pub yaw_rate_radps: f64,
}

impl TargetFeedforward {
    /// Whether all three values are finite.
    pub fn is_finite(&self) -> bool {
        self.speed_mps.is_finite() && self.accel_mps2.is_finite() && self.yaw_rate_radps.is_finite()
    }

    /// `m_dot^v1 = V_t (cos(-psi_rel), sin(-psi_rel))`: target velocity in vehicle-1.
    pub fn velocity_v1(&self, psi_rel: f64) -> [f64; 2] {
        let (s, c) = psi_rel.sin_cos();
        [self.speed_mps * c, -self.speed_mps * s]
    }

    /// `m_ddot^v1` (see the module docs) and its derivative with respect to `psi_rel`.
    pub fn accel_v1(&self, psi_rel: f64) -> ([f64; 2], [f64; 2]) {
        let (s, c) = psi_rel.sin_cos();
        let (u1, w) = (self.accel_mps2, self.speed_mps * self.yaw_rate_radps);
        (
            [u1 * c + w * s, -u1 * s + w * c],
            [-u1 * s + w * c, -u1 * c - w * s],
        )
    }
}

/// `E[k^2]` for the error `D k` that a step `D` of an input between two samples `h` apart
/// leaves, when the step falls at an instant `tau` uniform in the interval (a robot's input,
/// a thrust command or a gust changes on its own clock, not the IMU's).
///
/// Derivation: the truth integrates the old input for `tau` and the new one for `h - tau`.
/// With the zero-order hold the filter integrates the old one for `h`: `k = h - tau` and
/// `E[(h - tau)^2] = (1/h) int_0^h (h - tau)^2 dtau = h^2 / 3` (mean `h / 2`). With the
/// linear input it integrates the interval's midpoint value `(a + b) / 2`: `k = h / 2 - tau`,
/// zero-mean, `E[k^2] = h^2 / 12`. A smooth input changes by `u_dot h` per sample, which makes
/// the added variance `O(h^4)`: negligible, so the model only acts on steps.
pub fn step_second_moment(h: f64, linear: bool) -> f64 {
    if linear {
        h * h / 12.0
    } else {
        h * h / 3.0
    }
}

/// One input sample, held constant until the next one (zero-order hold).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Input {
    /// Gyro `(p, q, r)`, rad/s.
    pub gyro_radps: Vector3<f64>,
    /// Accelerometer z, `a_z = -F/m`, m/s^2.
    pub accel_z_mps2: f64,
    /// The target's communicated motion (section 7.6 feedforward), when known.
    pub target: Option<TargetFeedforward>,
}

impl Input {
    /// Hover: zero rates, `a_z = -g`.
    pub fn hover(g: f64) -> Self {
        Self {
            gyro_radps: Vector3::zeros(),
            accel_z_mps2: -g,
            target: None,
        }
    }
}

/// One IMU sample as the filter holds it: the full gyro and accelerometer vectors (the 9-state
/// model of section 6.6 reads only `a_z`, the bias-aware model all three axes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuInput {
    /// Gyro `(p, q, r)` as measured (bias included), rad/s.
    pub gyro_radps: Vector3<f64>,
    /// Accelerometer specific force, body axes, as measured, m/s^2.
    pub accel_mps2: Vector3<f64>,
    /// The target's communicated motion (section 7.6 feedforward), when known.
    pub target: Option<TargetFeedforward>,
}

impl ImuInput {
    /// Hover: zero rates, specific force `(0, 0, -g)`.
    pub fn hover(g: f64) -> Self {
        Self {
            gyro_radps: Vector3::zeros(),
            accel_mps2: Vector3::new(0.0, 0.0, -g),
            target: None,
        }
    }

    /// The 9-state model's input (section 6.6): gyro and `a_z` only.
    pub fn beard9(&self) -> Input {
        Input {
            gyro_radps: self.gyro_radps,
            accel_z_mps2: self.accel_mps2.z,
            target: self.target,
        }
    }
}

/// The propagation model's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Model {
    /// Full or small-angle form of `f(x, u)`.
    pub form: ModelForm,
    /// Add the transport terms of the turning vehicle-1 frame (module docs).
    pub frame_rotation: bool,
    /// Gravity in the `v_z` row, m/s^2.
    pub gravity_mps2: f64,
}

/// What `f`, `A` and `G` share at one linearisation point `(x, u)`, computed once per
/// sub-step: the Euler angles' sines and cosines, the vehicle-1 yaw rate of eq. (18) with its
/// partials, and the target's acceleration in vehicle-1 with its `psi_rel` derivative.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// `sin phi, cos phi, sin theta, cos theta`.
    pub sp: f64,
    /// `cos phi`.
    pub cp: f64,
    /// `sin theta`.
    pub st: f64,
    /// `cos theta`.
    pub ct: f64,
    /// `psi_dot` and its partials with respect to `(phi, theta)` and the gyro `(q, r)`.
    pub psi_dot: f64,
    /// `d psi_dot / d(phi, theta)`.
    pub dpsi: [f64; 2],
    /// `d psi_dot / d(q, r)`.
    pub dpsi_dqr: [f64; 2],
    /// `m_ddot^v1` and its `psi_rel` derivative ([`TargetFeedforward::accel_v1`]).
    pub target_accel: Option<([f64; 2], [f64; 2])>,
}

impl Point {
    /// The shared terms at `(x, u)`.
    pub fn new(m: &Model, x: &State, u: &Input) -> Self {
        let (sp, cp) = x[PHI].sin_cos();
        let (st, ct) = x[THETA].sin_cos();
        let (q, r) = (u.gyro_radps.y, u.gyro_radps.z);
        let (psi_dot, dpsi, dpsi_dqr) = yaw_rate(m, sp, cp, st, ct, q, r);
        Self {
            sp,
            cp,
            st,
            ct,
            psi_dot,
            dpsi,
            dpsi_dqr,
            target_accel: u.target.map(|t| t.accel_v1(x[PSI])),
        }
    }
}

/// Yaw rate of the vehicle-1 frame and its partials with respect to `(phi, theta)` and the
/// gyro `(q, r)`: eq. (18), last row (small-angle form: `r`).
fn yaw_rate(
    m: &Model,
    sp: f64,
    cp: f64,
    st: f64,
    ct: f64,
    q: f64,
    r: f64,
) -> (f64, [f64; 2], [f64; 2]) {
    match m.form {
        ModelForm::Full => {
            let a = q * sp + r * cp;
            (
                a / ct,
                [(q * cp - r * sp) / ct, a * st / (ct * ct)],
                [sp / ct, cp / ct],
            )
        }
        ModelForm::SmallAngle => (r, [0.0, 0.0], [0.0, 1.0]),
    }
}

/// `f(x, u)` of section 6.6 (full or small-angle), with the feedforward and frame-rotation
/// terms described in the module docs.
pub fn f(m: &Model, x: &State, u: &Input) -> State {
    f_at(m, x, u, &Point::new(m, x, u))
}

/// [`f`] with the shared trigonometry of `pt` (`Point::new(m, x, u)`).
pub fn f_at(m: &Model, x: &State, u: &Input, pt: &Point) -> State {
    let (phi, theta) = (x[PHI], x[THETA]);
    let p = u.gyro_radps.x;
    let (q, r) = (u.gyro_radps.y, u.gyro_radps.z);
    let az = u.accel_z_mps2;
    let mut d = State::zeros();
    d[PX] = x[VX];
    d[PY] = x[VY];
    d[PZ] = x[VZ];
    let psi_dot = pt.psi_dot;
    match m.form {
        ModelForm::Full => {
            let (sp, cp, st, ct) = (pt.sp, pt.cp, pt.st, pt.ct);
            let tt = st / ct;
            // Eqs. (35)-(37) with a_z = -F/m.
            d[VX] = cp * st * az;
            d[VY] = -sp * az;
            d[VZ] = m.gravity_mps2 + cp * ct * az;
            // Eq. (18).
            d[PHI] = p + q * sp * tt + r * cp * tt;
            d[THETA] = q * cp - r * sp;
        }
        ModelForm::SmallAngle => {
            d[VX] = theta * az;
            d[VY] = -phi * az;
            d[VZ] = m.gravity_mps2 + az;
            d[PHI] = p;
            d[THETA] = q;
        }
    }
    d[PSI] = psi_dot;
    if m.frame_rotation {
        d[PX] += psi_dot * x[PY];
        d[PY] -= psi_dot * x[PX];
        d[VX] += psi_dot * x[VY];
        d[VY] -= psi_dot * x[VX];
    }
    if let (Some(t), Some((acc, _))) = (&u.target, &pt.target_accel) {
        d[VX] -= acc[0];
        d[VY] -= acc[1];
        d[PSI] -= t.yaw_rate_radps;
    }
    d
}

/// Analytic `A = df/dx` (section 6.6, with errata items 2 and 3: the psi column is present
/// and the last row's theta entry is `+(q s_phi + r c_phi) s_theta / c_theta^2`).
pub fn jacobian_a(m: &Model, x: &State, u: &Input) -> Cov {
    jacobian_a_at(m, x, u, &Point::new(m, x, u))
}

/// [`jacobian_a`] with the shared trigonometry of `pt`.
pub fn jacobian_a_at(m: &Model, x: &State, u: &Input, pt: &Point) -> Cov {
    let (q, r) = (u.gyro_radps.y, u.gyro_radps.z);
    let az = u.accel_z_mps2;
    let mut a = Cov::zeros();
    a[(PX, VX)] = 1.0;
    a[(PY, VY)] = 1.0;
    a[(PZ, VZ)] = 1.0;
    let (psi_dot, dpsi) = (pt.psi_dot, pt.dpsi);
    match m.form {
        ModelForm::Full => {
            let (sp, cp, st, ct) = (pt.sp, pt.cp, pt.st, pt.ct);
            let tt = st / ct;
            a[(VX, PHI)] = -sp * st * az;
            a[(VX, THETA)] = cp * ct * az;
            a[(VY, PHI)] = -cp * az;
            a[(VZ, PHI)] = -sp * ct * az;
            a[(VZ, THETA)] = -cp * st * az;
            a[(PHI, PHI)] = q * cp * tt - r * sp * tt;
            a[(PHI, THETA)] = (q * sp + r * cp) / (ct * ct);
            a[(THETA, PHI)] = -q * sp - r * cp;
        }
        ModelForm::SmallAngle => {
            a[(VX, THETA)] = az;
            a[(VY, PHI)] = -az;
        }
    }
    a[(PSI, PHI)] = dpsi[0];
    a[(PSI, THETA)] = dpsi[1];
    if m.frame_rotation {
        a[(PX, PY)] += psi_dot;
        a[(PY, PX)] -= psi_dot;
        a[(VX, VY)] += psi_dot;
        a[(VY, VX)] -= psi_dot;
        for (k, col) in [(0, PHI), (1, THETA)] {
            a[(PX, col)] += x[PY] * dpsi[k];
            a[(PY, col)] -= x[PX] * dpsi[k];
            a[(VX, col)] += x[VY] * dpsi[k];
            a[(VY, col)] -= x[VX] * dpsi[k];
        }
    }
    if let (Some(_), Some((_, dacc))) = (&u.target, &pt.target_accel) {
        a[(VX, PSI)] -= dacc[0];
        a[(VY, PSI)] -= dacc[1];
    }
    a
}

/// Central-difference `df/dx` (step `h` on every state), the check of [`jacobian_a`].
pub fn jacobian_a_numerical(m: &Model, x: &State, u: &Input, h: f64) -> Cov {
    let mut a = Cov::zeros();
    for j in 0..NX {
        let mut xp = *x;
        let mut xm = *x;
        xp[j] += h;
        xm[j] -= h;
        let col = (f(m, &xp, u) - f(m, &xm, u)) / (2.0 * h);
        a.set_column(j, &col);
    }
    a
}

/// `G = df/du` for the noisy inputs `(p, q, r, a_z)`.
pub fn jacobian_g(m: &Model, x: &State, u: &Input) -> SMatrix<f64, NX, NU> {
    jacobian_g_at(m, x, &Point::new(m, x, u))
}

/// [`jacobian_g`] with the shared trigonometry of `pt`.
pub fn jacobian_g_at(m: &Model, x: &State, pt: &Point) -> SMatrix<f64, NX, NU> {
    let (phi, theta) = (x[PHI], x[THETA]);
    let mut g = SMatrix::<f64, NX, NU>::zeros();
    let dpsi_dqr = pt.dpsi_dqr;
    match m.form {
        ModelForm::Full => {
            let (sp, cp, st, ct) = (pt.sp, pt.cp, pt.st, pt.ct);
            let tt = st / ct;
            g[(PHI, 0)] = 1.0;
            g[(PHI, 1)] = sp * tt;
            g[(PHI, 2)] = cp * tt;
            g[(THETA, 1)] = cp;
            g[(THETA, 2)] = -sp;
            g[(VX, 3)] = cp * st;
            g[(VY, 3)] = -sp;
            g[(VZ, 3)] = cp * ct;
        }
        ModelForm::SmallAngle => {
            g[(PHI, 0)] = 1.0;
            g[(THETA, 1)] = 1.0;
            g[(VX, 3)] = theta;
            g[(VY, 3)] = -phi;
            g[(VZ, 3)] = 1.0;
        }
    }
    g[(PSI, 1)] = dpsi_dqr[0];
    g[(PSI, 2)] = dpsi_dqr[1];
    if m.frame_rotation {
        for (k, col) in [(0, 1), (1, 2)] {
            g[(PX, col)] += x[PY] * dpsi_dqr[k];
            g[(PY, col)] -= x[PX] * dpsi_dqr[k];
            g[(VX, col)] += x[VY] * dpsi_dqr[k];
            g[(VY, col)] -= x[VX] * dpsi_dqr[k];
        }
    }
    g
}

/// Columns of `G` that can be non-zero, row by row (either form, with frame rotation): the
/// gyro through the Euler kinematics and the frame-rotation terms, `a_z` on the velocity rows.
const G_NZ: [&[usize]; NX] = [
    &[1, 2],
    &[1, 2],
    &[],
    &[1, 2, 3],
    &[1, 2, 3],
    &[3],
    &[0, 1, 2],
    &[1, 2],
    &[1, 2],
];

/// Continuous-time process noise `Q = G Q_u G^T + Q_add` (section 6.5.1's `G Q G^T`): gyro
/// and accelerometer noise through `G`, plus the unmodelled specific force and the target's
/// random walk (smaller when feedforward is communicated) added on the velocity and heading.
pub fn process_noise(m: &Model, n: &ProcessNoise, x: &State, u: &Input) -> Cov {
    let g = jacobian_g(m, x, u);
    process_noise_from_g(
        n,
        &g,
        u.target.is_some(),
        n.accel_xy_psd_m2_per_s3,
        n.accel_vz_psd_m2_per_s3,
    )
}

/// [`process_noise`] from `G` already computed, with the unmodelled-acceleration PSDs
/// (horizontal, vertical) given separately (the bias-aware filter has its own).
/// `G Q_u G^T` with diagonal `Q_u` is `sum_k G_ik q_k G_jk`, summed over `k` in the order a
/// dense `G Q_u G^T` sums it and skipping `G`'s zeros ([`mul_sparse_t`]), so the result is
/// the same to the bit.
pub fn process_noise_from_g(
    n: &ProcessNoise,
    g: &SMatrix<f64, NX, NU>,
    target: bool,
    accel_xy_psd_m2_per_s3: f64,
    accel_vz_psd_m2_per_s3: f64,
) -> Cov {
    let qu = [
        n.gyro_psd_rad2_per_s,
        n.gyro_psd_rad2_per_s,
        n.gyro_psd_rad2_per_s,
        n.accel_z_psd_m2_per_s3,
    ];
    let gq = SMatrix::<f64, NX, NU>::from_fn(|i, k| g[(i, k)] * qu[k]);
    let mut q = mul_sparse_t(&gq, g, &G_NZ);
    let (acc, yaw) = if target {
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
    q[(VX, VX)] += accel_xy_psd_m2_per_s3 + acc;
    q[(VY, VY)] += accel_xy_psd_m2_per_s3 + acc;
    q[(VZ, VZ)] += accel_vz_psd_m2_per_s3;
    q[(PSI, PSI)] += yaw;
    q
}

/// One Euler sub-step of Algorithm 2 (lines 5-7): `x += h f(x, u)`, and
/// `P = Phi P Phi^T + Q h` with `Phi = I + A h`, i.e. line 7's `P + h (A P + P A^T + Q)` plus
/// the `h^2 A P A^T` term that keeps `P` positive semi-definite (and makes `P` the exact
/// covariance of the Euler-discretised error dynamics). `psi_rel` is wrapped to (-pi, pi].
pub fn propagate(m: &Model, n: &ProcessNoise, x: &mut State, p: &mut Cov, u: &Input, h: f64) {
    propagate_with(m, n, x, p, u, h, MeanIntegration::Euler);
}

/// [`propagate`] with the mean advanced by `integration` (see [`MeanIntegration`]); the
/// covariance step is the same in both.
pub fn propagate_with(
    m: &Model,
    n: &ProcessNoise,
    x: &mut State,
    p: &mut Cov,
    u: &Input,
    h: f64,
    integration: MeanIntegration,
) {
    let pt = Point::new(m, x, u);
    let a = jacobian_a_at(m, x, u, &pt);
    let g = jacobian_g_at(m, x, &pt);
    let q = process_noise_from_g(
        n,
        &g,
        u.target.is_some(),
        n.accel_xy_psd_m2_per_s3,
        n.accel_vz_psd_m2_per_s3,
    );
    let dx = integration.rate(x, f_at(m, x, u, &pt), h, |xm| f(m, xm, u));
    let phi = Cov::identity() + a * h;
    *p = phi * *p * phi.transpose() + q * h;
    symmetrize(p);
    *x += dx * h;
    x[PSI] = wrap_angle(x[PSI]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SVector;

    fn models() -> Vec<Model> {
        let mut out = Vec::new();
        for form in [ModelForm::Full, ModelForm::SmallAngle] {
            for frame_rotation in [false, true] {
                out.push(Model {
                    form,
                    frame_rotation,
                    gravity_mps2: 9.81,
                });
            }
        }
        out
    }

    /// Points spread over the envelope (a fixed lattice of angles, rates and positions).
    fn points() -> Vec<(State, Input)> {
        let mut out = Vec::new();
        for k in 0..40 {
            let s = |a: f64| (a * (k as f64 + 1.0)).sin();
            let x = State::from_column_slice(&[
                s(1.1),
                s(1.7),
                -3.0 + s(0.3),
                s(2.3),
                s(0.7),
                0.2 * s(1.3),
                0.4 * s(0.9),
                0.4 * s(1.9),
                3.0 * s(0.5),
            ]);
            let u = Input {
                gyro_radps: Vector3::new(s(2.9), s(3.1), s(0.4)),
                accel_z_mps2: -9.81 + s(1.5),
                target: (k % 2 == 0).then_some(TargetFeedforward {
                    speed_mps: 1.0 + s(0.2),
                    accel_mps2: s(2.1),
                    yaw_rate_radps: s(1.2),
                }),
            };
            out.push((x, u));
        }
        out
    }

    /// Every entry of `G` outside [`G_NZ`] is exactly zero, and the sparse `G Q_u G^T`
    /// equals the dense product bit for bit (`==` only identifies +0 and -0).
    #[test]
    fn process_noise_equals_the_dense_product() {
        let n = crate::estimate::EstimatorParams::default().process_noise;
        for m in models() {
            for (x, u) in points() {
                let g = jacobian_g(&m, &x, &u);
                for (i, cols) in G_NZ.iter().enumerate() {
                    for j in 0..NU {
                        if !cols.contains(&j) {
                            assert_eq!(g[(i, j)], 0.0, "G ({i}, {j}) {m:?}");
                        }
                    }
                }
                let qu = SVector::<f64, NU>::new(
                    n.gyro_psd_rad2_per_s,
                    n.gyro_psd_rad2_per_s,
                    n.gyro_psd_rad2_per_s,
                    n.accel_z_psd_m2_per_s3,
                );
                let dense = g * SMatrix::<f64, NU, NU>::from_diagonal(&qu) * g.transpose();
                let sparse = process_noise(&m, &n, &x, &u);
                let (acc, yaw) = if u.target.is_some() {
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
                let mut d = dense;
                d[(VX, VX)] += n.accel_xy_psd_m2_per_s3 + acc;
                d[(VY, VY)] += n.accel_xy_psd_m2_per_s3 + acc;
                d[(VZ, VZ)] += n.accel_vz_psd_m2_per_s3;
                d[(PSI, PSI)] += yaw;
                assert_eq!(sparse, d, "{m:?}");
            }
        }
    }
    /// The derivation of [`step_second_moment`] checked by simulation: a step `D` at a
    /// uniform instant in `[0, h)`, integrated exactly (the truth) and by the filter's rule
    /// (hold: the old value for `h`; linear: the interval's midpoint value). Over 20 000
    /// evenly spaced instants the mean squared error is `D^2 h^2 / 3` and `/ 12` to 0.1 %
    /// (the midpoint sum of a quadratic converges as `1/n^2`).
    #[test]
    fn step_second_moment_matches_the_integrated_error() {
        let (h, d, n) = (1.0 / 120.0, 1.5, 20_000);
        let (old, new) = (0.3, 0.3 + d);
        for linear in [false, true] {
            let mut sum = 0.0;
            for k in 0..n {
                let tau = (k as f64 + 0.5) / n as f64 * h;
                let truth = old * tau + new * (h - tau);
                let filter = if linear {
                    0.5 * (old + new) * h
                } else {
                    old * h
                };
                sum += (truth - filter).powi(2);
            }
            let measured = sum / n as f64;
            let model = d * d * step_second_moment(h, linear);
            assert!(
                (measured / model - 1.0).abs() < 1e-3,
                "linear {linear}: {measured:e} vs {model:e}"
            );
        }
    }
}
