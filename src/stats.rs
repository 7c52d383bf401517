//! Sample statistics with one definition each: percentiles, median, mean and RMS.
//!
//! - **Percentiles** of a sample are nearest-rank ([`Sorted::percentile`]): the `q`
//!   percentile of `n` sorted values is the `ceil(q n)`-th smallest (the first for `q = 0`).
//!   It is always one of the samples, so a p95 of run outcomes is an outcome some run had.
//!   Every report that prints a percentile of samples held in memory (Monte Carlo summaries,
//!   the landing envelope, the latency sweep, `bench detect`, `bench render`, the threaded
//!   sim's stage times) computes it here.
//! - **Streaming latency percentiles** of the threaded pipeline ([`LatencyHistograms`],
//!   [`Percentiles::from_ns_histogram`]) come from HDR histograms at 3 significant digits
//!   instead: bounded memory however many frames run. The rank is the same (`ceil(q n)`);
//!   the value is the highest value of that sample's bucket, so it exceeds the exact
//!   nearest-rank value by at most 0.1 %.
//! - **Median** ([`Sorted::median`]) is the textbook one (the mean of the two middle values
//!   of an even count), for aggregating repeated measurements: run-to-run medians of
//!   benchmark reports, the nominal period of a stream of timestamps. A report's `p50` is the
//!   nearest-rank percentile, which for an even count is the lower middle value.
//! - **Mean** and **RMS** ([`mean`], [`rms`]) take the values in the caller's order.
//!
//! Empty input gives `None` everywhere. The order statistics work on [`Sorted`], which holds
//! finite values only (it counts the ones it leaves out), so they never return NaN. [`mean`]
//! and [`rms`] keep a non-finite value in the result instead of dropping it: an RMS error
//! over a diverged estimate is not finite, and the caller reports it as such.
//!
//! [`Sorted`]: crate::stats::Sorted
//! [`Sorted::percentile`]: crate::stats::Sorted::percentile
//! [`Sorted::median`]: crate::stats::Sorted::median
//! [`mean`]: crate::stats::mean
//! [`rms`]: crate::stats::rms
//! [`LatencyHistograms`]: crate::pipeline::LatencyHistograms
//! [`Percentiles::from_ns_histogram`]: crate::pipeline::Percentiles::from_ns_histogram

/// Finite values in ascending order: the input of the order statistics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Sorted {
    values: Vec<f64>,
    dropped: usize,
}

impl Sorted {
    /// The finite values of `values`, sorted ascending ([`f64::total_cmp`], so `-0.0` before
    /// `0.0`). NaN and infinities are left out and counted in [`Sorted::dropped`].
    pub fn finite(values: impl IntoIterator<Item = f64>) -> Self {
        let mut dropped = 0;
        let mut values: Vec<f64> = values
            .into_iter()
            .filter(|v| {
                let keep = v.is_finite();
                dropped += usize::from(!keep);
                keep
            })
            .collect();
        values.sort_by(f64::total_cmp);
        Self { values, dropped }
    }

    /// The values, ascending.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Number of (finite) values.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// No finite values.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Non-finite values [`Sorted::finite`] left out.
    pub fn dropped(&self) -> usize {
        self.dropped
    }

    /// Smallest value; `None` when empty.
    pub fn min(&self) -> Option<f64> {
        self.values.first().copied()
    }

    /// Largest value; `None` when empty.
    pub fn max(&self) -> Option<f64> {
        self.values.last().copied()
    }

    /// Nearest-rank percentile, `q` in `[0, 1]`: the `k`-th smallest value with
    /// `k = ceil(q n)` clamped to `[1, n]` (so `q = 0` is the minimum, `q = 1` the maximum;
    /// of 1..=20, p50 is 10 and p95 is 19). `None` when empty or when `q` is outside
    /// `[0, 1]` or NaN.
    pub fn percentile(&self, q: f64) -> Option<f64> {
        let n = self.values.len();
        if n == 0 || !(0.0..=1.0).contains(&q) {
            return None;
        }
        let k = ((q * n as f64).ceil() as usize).clamp(1, n);
        Some(self.values[k - 1])
    }

    /// Median: the middle value of an odd count, the mean of the two middle values of an
    /// even count (`0.5 (a + b)`, halved before adding when the sum would overflow).
    /// `None` when empty.
    pub fn median(&self) -> Option<f64> {
        let v = &self.values;
        let n = v.len();
        match n {
            0 => None,
            _ if n % 2 == 1 => Some(v[n / 2]),
            _ => {
                let (lo, hi) = (v[n / 2 - 1], v[n / 2]);
                let m = 0.5 * (lo + hi);
                Some(if m.is_finite() {
                    m
                } else {
                    0.5 * lo + 0.5 * hi
                })
            }
        }
    }

    /// Mean of the values, summed in ascending order ([`mean`]); `None` when empty.
    pub fn mean(&self) -> Option<f64> {
        mean(self.values.iter().copied())
    }
}

/// Arithmetic mean: the sum in iteration order (`Iterator::sum`) divided by the count.
/// `None` when empty. A NaN value makes the mean NaN and an infinite one makes it infinite
/// (or NaN with both signs); finite values whose sum exceeds `f64::MAX` give an infinite
/// mean, never NaN.
pub fn mean(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let mut n = 0usize;
    let sum: f64 = values.into_iter().inspect(|_| n += 1).sum();
    (n > 0).then(|| sum / n as f64)
}

/// Root mean square, `sqrt(sum x^2 / n)`, squares summed in iteration order. `None` when
/// empty. A NaN value makes the result NaN and an infinite one makes it `+inf`; finite values
/// beyond about `1.3e154` in magnitude overflow the sum of squares to `+inf`, never NaN.
pub fn rms(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (mut sum_sq, mut n) = (0.0, 0usize);
    for x in values {
        sum_sq += x * x;
        n += 1;
    }
    (n > 0).then(|| (sum_sq / n as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn one_to(n: u32) -> Sorted {
        Sorted::finite((1..=n).rev().map(f64::from))
    }

    #[test]
    fn nearest_rank_percentiles_of_known_samples() {
        let s = one_to(20);
        // ceil(0.5 * 20) = 10th, ceil(0.95 * 20) = 19th, ceil(0.99 * 20) = 20th smallest.
        assert_eq!(s.percentile(0.5), Some(10.0));
        assert_eq!(s.percentile(0.95), Some(19.0));
        assert_eq!(s.percentile(0.99), Some(20.0));
        assert_eq!(s.percentile(0.0), Some(1.0));
        assert_eq!(s.percentile(1.0), Some(20.0));
        // Just above a rank boundary: ceil(0.51 * 20) = 11th.
        assert_eq!(s.percentile(0.51), Some(11.0));
        assert_eq!(one_to(100).percentile(0.95), Some(95.0));
        assert_eq!(one_to(1).percentile(0.95), Some(1.0));
        assert_eq!((s.min(), s.max(), s.len()), (Some(1.0), Some(20.0), 20));
    }

    #[test]
    fn percentile_outside_unit_interval_is_none() {
        let s = one_to(5);
        for q in [-0.1, 1.5, f64::NAN, f64::INFINITY] {
            assert_eq!(s.percentile(q), None, "q = {q}");
        }
    }

    #[test]
    fn median_averages_the_middle_two_of_an_even_count() {
        assert_eq!(one_to(5).median(), Some(3.0));
        assert_eq!(one_to(4).median(), Some(2.5));
        // The report's p50 of an even count is the lower middle value instead.
        assert_eq!(one_to(4).percentile(0.5), Some(2.0));
        let big = Sorted::finite([f64::MAX, f64::MAX]);
        assert_eq!(big.median(), Some(f64::MAX));
    }

    #[test]
    fn rms_and_mean_of_known_vectors() {
        assert_eq!(rms([3.0, 4.0, 0.0, 0.0]), Some(2.5));
        assert_eq!(rms([-2.0, 2.0]), Some(2.0));
        assert_eq!(mean([1.0, 2.0, 6.0]), Some(3.0));
        assert_eq!(one_to(4).mean(), Some(2.5));
    }

    #[test]
    fn empty_input_is_none() {
        let s = Sorted::finite(std::iter::empty());
        assert!(s.is_empty());
        assert_eq!(s.percentile(0.5), None);
        assert_eq!(s.median(), None);
        assert_eq!(s.mean(), None);
        assert_eq!((s.min(), s.max()), (None, None));
        assert_eq!(rms(std::iter::empty()), None);
        assert_eq!(mean(std::iter::empty()), None);
    }

    #[test]
    fn non_finite_input_is_dropped_by_sorted_and_kept_by_mean_and_rms() {
        let s = Sorted::finite([2.0, f64::NAN, 1.0, f64::INFINITY, -f64::INFINITY, 3.0]);
        assert_eq!(s.values(), &[1.0, 2.0, 3.0]);
        assert_eq!(s.dropped(), 3);
        assert_eq!(s.percentile(1.0), Some(3.0));
        let none = Sorted::finite([f64::NAN]);
        assert_eq!((none.len(), none.dropped(), none.median()), (0, 1, None));
        assert!(rms([1.0, f64::NAN]).is_some_and(f64::is_nan));
        assert!(mean([1.0, f64::NAN]).is_some_and(f64::is_nan));
        assert_eq!(rms([1.0, f64::NEG_INFINITY]), Some(f64::INFINITY));
        assert_eq!(rms([1e200, 1.0]), Some(f64::INFINITY));
    }

    proptest! {
        #[test]
        fn percentile_is_monotone_in_q_and_within_the_range(
            xs in prop::collection::vec(prop::num::f64::ANY, 1..64),
            q1 in 0.0f64..=1.0,
            q2 in 0.0f64..=1.0,
        ) {
            let s = Sorted::finite(xs.iter().copied());
            let finite: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
            prop_assert_eq!(s.len() + s.dropped(), xs.len());
            prop_assert_eq!(s.len(), finite.len());
            let (lo, hi) = (q1.min(q2), q1.max(q2));
            match (s.percentile(lo), s.percentile(hi), s.min(), s.max()) {
                (Some(a), Some(b), Some(min), Some(max)) => {
                    prop_assert!(a <= b, "p({lo}) = {a} > p({hi}) = {b}");
                    prop_assert!(min <= a && b <= max);
                    prop_assert!(finite.contains(&a) && finite.contains(&b));
                }
                other => prop_assert!(finite.is_empty(), "{other:?} of {finite:?}"),
            }
        }
    }
}
