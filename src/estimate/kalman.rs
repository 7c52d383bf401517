//! The covariance algebra every state layout shares (Beard 2008, section 6.6, Algorithm 2):
//! the sparse products of the covariance prediction, symmetrisation, the variance floor and
//! ceiling, the Joseph-form measurement update and the NEES.

use nalgebra::{SMatrix, SVector};

use super::state::{NX, PSI};
use crate::frames::wrap_angle;

/// `M S^T` for a sparse `S` (`NX x K`) whose row `j` is non-zero in the columns `nz[j]`
/// only: column `j` of the result is the sum of `M`'s columns `k in nz[j]` weighted by
/// `S_jk`, added in ascending `k` as the dense product adds every `k`, so the result equals
/// the dense one to the bit (the skipped terms are exact zeros; only the sign of an entry
/// that is exactly zero could differ). `S M' = (M'^T S^T)^T` gives the left products.
#[inline(always)]
pub fn mul_sparse_t<const R: usize, const K: usize>(
    m: &SMatrix<f64, R, K>,
    s: &SMatrix<f64, NX, K>,
    nz: &[&[usize]; NX],
) -> SMatrix<f64, R, NX> {
    let mut out = SMatrix::<f64, R, NX>::zeros();
    for (j, cols) in nz.iter().enumerate() {
        for &k in cols.iter() {
            let w = s[(j, k)];
            for i in 0..R {
                out[(i, j)] += m[(i, k)] * w;
            }
        }
    }
    out
}

/// `P = (P + P^T) / 2` (any state dimension).
pub(crate) fn symmetrize<const N: usize>(p: &mut SMatrix<f64, N, N>) {
    for i in 0..N {
        for j in (i + 1)..N {
            let v = 0.5 * (p[(i, j)] + p[(j, i)]);
            p[(i, j)] = v;
            p[(j, i)] = v;
        }
    }
}

/// Variance floor and ceiling: a diagonal below the floor is raised to it; one above the
/// ceiling is brought down by scaling its row and column (a congruence, so `P` stays PSD).
pub(crate) fn limit_variances<const N: usize>(
    p: &mut SMatrix<f64, N, N>,
    floor: &[f64; N],
    ceiling: &[f64; N],
) {
    for i in 0..N {
        let d = p[(i, i)];
        if d > ceiling[i] {
            let s = (ceiling[i] / d).sqrt();
            for j in 0..N {
                p[(i, j)] *= s;
                p[(j, i)] *= s;
            }
        } else if d < floor[i] || d.is_nan() {
            p[(i, i)] = floor[i];
        }
    }
}

/// Why an update could not be computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateError {
    /// The innovation covariance is not positive definite.
    SingularInnovation,
    /// The result contains NaN or infinity.
    NonFinite,
}

/// Kalman update in Joseph form, eq. (53) `P = (I - K H) P (I - K H)^T + K R K^T` (valid
/// for any gain), symmetrised; Algorithm 2, lines 10-13, with `K = P H^T (R + H P H^T)^-1`.
/// Unlike line 12's `(I - K H) P` it stays PSD under round-off and suboptimal gains. Leaves
/// `x` and `P` untouched on error.
pub(crate) fn joseph_update<const N: usize, const M: usize>(
    x: &mut SVector<f64, N>,
    p: &mut SMatrix<f64, N, N>,
    h: &SMatrix<f64, M, N>,
    innovation: &SVector<f64, M>,
    r: &SMatrix<f64, M, M>,
) -> Result<(), UpdateError> {
    let pht = *p * h.transpose();
    let s = h * pht + r;
    joseph_update_with(x, p, h, &pht, &s, innovation, r)
}

/// [`joseph_update`] with `P H^T` and `S = H P H^T + R` already computed. The product form is
/// evaluated by associativity without forming `I - K H`: with `A = (I - K H) P = P - K (P
/// H^T)^T`, `P+ = A (I - K H)^T + K R K^T = A - (A H^T - K R) K^T` (exactly the Joseph
/// product, at a third of the cost).
pub(crate) fn joseph_update_with<const N: usize, const M: usize>(
    x: &mut SVector<f64, N>,
    p: &mut SMatrix<f64, N, N>,
    h: &SMatrix<f64, M, N>,
    pht: &SMatrix<f64, N, M>,
    s: &SMatrix<f64, M, M>,
    innovation: &SVector<f64, M>,
    r: &SMatrix<f64, M, M>,
) -> Result<(), UpdateError> {
    let chol = s.cholesky().ok_or(UpdateError::SingularInnovation)?;
    // K = P H^T S^-1  <=>  S K^T = H P (S symmetric).
    let k = chol.solve(&pht.transpose()).transpose();
    let a = *p - k * pht.transpose();
    let mut p_new = a - (a * h.transpose() - k * r) * k.transpose();
    symmetrize(&mut p_new);
    let x_new = *x + k * innovation;
    if !x_new.iter().all(|v| v.is_finite()) || !p_new.iter().all(|v| v.is_finite()) {
        return Err(UpdateError::NonFinite);
    }
    *x = x_new;
    x[PSI] = wrap_angle(x[PSI]);
    *p = p_new;
    Ok(())
}

/// Normalised estimation error squared `e^T P^-1 e`, `e = x_true - x_hat` with the heading
/// error wrapped; `None` if `P` is not positive definite. Any state layout whose first nine
/// entries are the navigation states of [`super::State`].
pub fn nees<const N: usize>(
    x_true: &SVector<f64, N>,
    est: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
) -> Option<f64> {
    let mut e = x_true - est;
    e[PSI] = wrap_angle(e[PSI]);
    let chol = p.cholesky()?;
    Some(e.dot(&chol.solve(&e)))
}
