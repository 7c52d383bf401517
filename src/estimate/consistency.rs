//! Filter consistency statistics (Bar-Shalom, Li and Kirubarajan, *Estimation with
//! Applications to Tracking and Navigation*, section 5.4): chi-square quantiles and the
//! two-sided probability bounds of the NEES and NIS.
//!
//! Consumes NEES / NIS samples (per run, or per time step averaged over Monte Carlo runs);
//! produces their means, the bounds a consistent filter's statistic falls in with the stated
//! probability, and the fraction of samples inside.
//!
//! Quantiles: the chi-square CDF is the regularised lower incomplete gamma function
//! `P(k/2, x/2)`, summed by its power series (`ln Gamma` of the integer or half-integer
//! argument as an exact sum of logarithms), and inverted by bisection to a relative 1e-12; the
//! unit tests pin the results to 1e-6 against independently computed values. (The
//! Wilson-Hilferty cube-root approximation is 16 % off at the 2.5 % point for 3 degrees of
//! freedom, too coarse for the small dimensions here.)

use serde::Serialize;

/// `ln Gamma(n / 2)` for `n >= 1`: a sum of logarithms from `Gamma(1) = 1` or
/// `Gamma(1/2) = sqrt(pi)`.
fn ln_gamma_half(n: usize) -> f64 {
    let (mut v, mut a) = if n.is_multiple_of(2) {
        (0.0, 1.0)
    } else {
        (0.5 * std::f64::consts::PI.ln(), 0.5)
    };
    while 2.0 * a + 0.5 < n as f64 {
        v += a.ln();
        a += 1.0;
    }
    v
}

/// Chi-square CDF with `k` degrees of freedom: `P(k/2, x/2) = e^-y y^a sum_n y^n /
/// Gamma(a + n + 1)` with `a = k/2`, `y = x/2`.
pub fn chi2_cdf(k: usize, x: f64) -> f64 {
    if x.is_nan() || k == 0 {
        return f64::NAN;
    }
    if x <= 0.0 {
        return 0.0;
    }
    let (a, y) = (0.5 * k as f64, 0.5 * x);
    // Gamma(a + 1) = Gamma((k + 2) / 2).
    let mut term = (a * y.ln() - y - ln_gamma_half(k + 2)).exp();
    let mut sum = term;
    let mut n = 1.0;
    while n < 100_000.0 {
        term *= y / (a + n);
        sum += term;
        if term < 1e-17 * sum && n > y - a {
            break;
        }
        n += 1.0;
    }
    sum.min(1.0)
}

/// The `p` quantile of the chi-square distribution with `k` degrees of freedom (bisection on
/// [`chi2_cdf`]); NaN for `k = 0` or `p` outside `(0, 1)`.
pub fn chi2_quantile(k: usize, p: f64) -> f64 {
    if k == 0 || !(p > 0.0 && p < 1.0) {
        return f64::NAN;
    }
    let (mut lo, mut hi) = (0.0, k as f64 + 10.0);
    while chi2_cdf(k, hi) < p {
        lo = hi;
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if chi2_cdf(k, mid) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-12 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// Two-sided `prob` bounds of the average of `runs` independent chi-square(`dof`) variables:
/// `[chi2_{runs dof}((1 - prob)/2), chi2_{runs dof}((1 + prob)/2)] / runs` (the NEES of a
/// consistent `dof`-state filter averaged over `runs` Monte Carlo runs at one time).
pub fn nees_bounds(dof: usize, runs: usize, prob: f64) -> [f64; 2] {
    let k = dof * runs.max(1);
    let n = runs.max(1) as f64;
    [
        chi2_quantile(k, 0.5 * (1.0 - prob)) / n,
        chi2_quantile(k, 0.5 * (1.0 + prob)) / n,
    ]
}

/// Mean of a statistic and how often it falls inside its bounds.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct BoundCheck {
    /// Degrees of freedom of one sample.
    pub dof: usize,
    /// Number of Monte Carlo runs averaged per sample (1 for a single run).
    pub runs: usize,
    /// Finite samples checked.
    pub samples: usize,
    /// Mean of the finite samples.
    pub mean: f64,
    /// Two-sided 95 % bounds of one (run-averaged) sample.
    pub bounds: [f64; 2],
    /// Fraction of samples inside the bounds (about 0.95 for a consistent filter).
    pub fraction_inside: f64,
    /// The mean lies inside the bounds (a necessary condition: the time mean varies much
    /// less than one sample).
    pub mean_inside: bool,
}

impl BoundCheck {
    /// Checks run-averaged samples `values` (each the mean of `runs` chi-square(`dof`)
    /// draws) against their 95 % bounds; non-finite samples are skipped. `None` without any
    /// finite sample.
    pub fn of(values: &[f64], dof: usize, runs: usize) -> Option<BoundCheck> {
        let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() || dof == 0 {
            return None;
        }
        let bounds = nees_bounds(dof, runs, 0.95);
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let inside = v
            .iter()
            .filter(|x| **x >= bounds[0] && **x <= bounds[1])
            .count();
        Some(BoundCheck {
            dof,
            runs,
            samples: v.len(),
            mean,
            bounds,
            fraction_inside: inside as f64 / v.len() as f64,
            mean_inside: mean >= bounds[0] && mean <= bounds[1],
        })
    }
}

/// The altimeter's share of a run's consistency record, for the sim and eval alike: the NIS
/// (1 dof) of every reading the filter fused, and a count of those its gate rejected (a
/// gated outlier's NIS is its distance, not a sample of the filter's consistency: a 1 %
/// outlier rate made the mean 300).
#[derive(Debug, Clone, Default)]
pub struct AltimeterNis {
    /// NIS of every reading the filter fused.
    pub nis: Vec<f64>,
    /// Readings the gate rejected.
    pub gated: usize,
}

impl AltimeterNis {
    /// Records one altimeter part: its NIS when fused, a gated count otherwise.
    pub fn record(&mut self, part: &super::report::PartReport) {
        if part.fused() {
            self.nis.push(part.nis);
        } else {
            self.gated += 1;
        }
    }

    /// Fraction of the readings seen that the gate rejected; `None` before the first.
    pub fn gated_fraction(&self) -> Option<f64> {
        let seen = self.nis.len() + self.gated;
        (seen > 0).then(|| self.gated as f64 / seen as f64)
    }
}

/// Mean of the finite values, NaN if there are none.
pub fn finite_mean(values: &[f64]) -> f64 {
    let (s, n) = values
        .iter()
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

/// Element-wise average over runs of equally sampled series (the shortest length is used),
/// NaN where any run has no finite value.
pub fn average_over_runs(series: &[Vec<f64>]) -> Vec<f64> {
    let n = series.iter().map(Vec::len).min().unwrap_or(0);
    (0..n)
        .map(|i| series.iter().map(|s| s[i]).sum::<f64>() / series.len() as f64)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Chi-square quantiles (the incomplete-gamma inverse to 1e-9, as R's `qchisq` gives
    /// them), and the accuracy the module docs claim for each.
    #[test]
    fn chi2_quantiles_match_tables() {
        let table = [
            // (k, p, value, relative tolerance)
            (1, 0.025, 0.000982069, 1e-6),
            (1, 0.975, 5.023886, 1e-6),
            (2, 0.025, 0.0506356, 1e-6),
            (2, 0.975, 7.377759, 1e-6),
            (3, 0.025, 0.2157953, 1e-6),
            (3, 0.975, 9.348404, 1e-6),
            (9, 0.025, 2.700389, 1e-6),
            (9, 0.975, 19.022768, 1e-6),
            (15, 0.025, 6.262138, 1e-6),
            (15, 0.975, 27.488393, 1e-6),
            (450, 0.025, 393.117688, 1e-6),
            (450, 0.975, 510.669711, 1e-6),
            (750, 0.025, 676.002614, 1e-6),
            (750, 0.975, 827.785270, 1e-6),
        ];
        for (k, p, v, tol) in table {
            let q = chi2_quantile(k, p);
            assert!(((q - v) / v).abs() < tol, "chi2({k}, {p}) = {q}, table {v}");
        }
        // CDF: exact forms for 2 dof (1 - e^-x/2) and the median of 1 dof (0.454936).
        assert!((chi2_cdf(2, 3.0) - (1.0 - (-1.5f64).exp())).abs() < 1e-14);
        assert!((chi2_cdf(1, 0.454936423) - 0.5).abs() < 1e-8);
        assert!(chi2_quantile(0, 0.5).is_nan());
        assert!(chi2_quantile(3, 1.0).is_nan());
    }

    /// The 50-run, 15-state bounds, and a sample mean check.
    #[test]
    fn bounds_and_check() {
        let [lo, hi] = nees_bounds(15, 50, 0.95);
        // chi2_750(0.025, 0.975) / 50 from the table above.
        assert!(
            (lo - 13.52005).abs() < 2e-3 && (hi - 16.55571).abs() < 2e-3,
            "{lo} {hi}"
        );
        let c = BoundCheck::of(&[15.0, 14.0, 16.0, 30.0, f64::NAN], 15, 50).unwrap();
        assert_eq!(c.samples, 4);
        assert!((c.fraction_inside - 0.75).abs() < 1e-12);
        assert!(!c.mean_inside, "mean 18.75 is above {hi}");
        assert!(BoundCheck::of(&[f64::NAN], 15, 1).is_none());
    }
}
