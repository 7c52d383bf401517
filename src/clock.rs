//! Time from sensors to estimator. A stamp is integer nanoseconds on its source's clock: a
//! recording's (often the Unix epoch, ~1.7e18 ns, where an `f64` of seconds resolves only
//! ~0.2 us), a pipeline's monotonic clock, the simulator's step count. A run subtracts its
//! epoch once, here, and the filter works in `f64` seconds since it: exact to the nanosecond
//! for runs up to 2^53 ns (104 days), and the same numbers whenever the flight happened.

/// A run's clock: the epoch its stamps are measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RunClock {
    epoch_ns: u64,
}

impl RunClock {
    /// The clock whose zero is the stamp `epoch_ns`.
    pub fn starting_at(epoch_ns: u64) -> Self {
        Self { epoch_ns }
    }

    /// The stamp of the run's zero, ns on the source's clock.
    pub fn epoch_ns(&self) -> u64 {
        self.epoch_ns
    }

    /// Seconds from the epoch to the stamp `t_ns` (negative before it).
    pub fn s(&self, t_ns: u64) -> f64 {
        (i128::from(t_ns) - i128::from(self.epoch_ns)) as f64 * 1e-9
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_since_the_epoch_do_not_depend_on_it() {
        let shift_ns = 1_766_390_000_000_000_000u64;
        let (a, b) = (
            RunClock::starting_at(5),
            RunClock::starting_at(5 + shift_ns),
        );
        for t in [5u64, 9_000_005, 123_456_789_012] {
            assert_eq!(a.s(t).to_bits(), b.s(t + shift_ns).to_bits());
        }
        // Before the epoch: negative, not wrapped.
        assert_eq!(a.s(0), -5e-9);
        // An epoch at zero is the plain conversion.
        assert_eq!(RunClock::default().s(34_000_000), 34_000_000f64 * 1e-9);
    }
}
