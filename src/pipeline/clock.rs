//! Clocks: one monotonic time base in nanoseconds since the pipeline started.
//!
//! Every stamp in a run comes from one [`Clock`]. The wall clock ([`MonotonicClock`]) is used in
//! paced and flat-out runs; the simulated clock ([`SimClock`]) in lockstep runs, where the
//! source sets it to each frame's capture time and stages advance it by their simulated cost,
//! so stamps (and everything derived from them) are identical from run to run.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A monotonic time base, nanoseconds since the pipeline started.
pub trait Clock: Send + Sync {
    /// Nanoseconds since the clock's origin; never decreases.
    fn now_ns(&self) -> u64;
}

/// Wall clock based on [`Instant`]: nanoseconds since [`MonotonicClock::new`].
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    /// A wall clock whose origin (`now_ns() == 0`) is this call.
    pub fn new() -> Self {
        Self {
            origin: Instant::now(),
        }
    }

    /// The [`Instant`] at which `now_ns() == t_ns`.
    pub(crate) fn instant_at(&self, t_ns: u64) -> Instant {
        self.origin + Duration::from_nanos(t_ns)
    }

    /// Sleep until `now_ns() >= t_ns` (see [`sleep_until`]). Returns `false` if `stop` was
    /// raised before the deadline.
    pub(crate) fn sleep_until_ns(&self, t_ns: u64, stop: &AtomicBool) -> bool {
        sleep_until(self.instant_at(t_ns), stop)
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        // u64 nanoseconds cover 584 years.
        u64::try_from(self.origin.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }
}

/// Simulated clock: time moves only when told to. Shared between threads (atomic).
#[derive(Debug, Default)]
pub struct SimClock {
    ns: AtomicU64,
}

impl SimClock {
    /// A simulated clock at 0 ns.
    pub fn new() -> Self {
        Self::default()
    }

    /// Move the clock forward to `t_ns` (no effect if it is already later: the clock is
    /// monotonic).
    pub(crate) fn advance_to(&self, t_ns: u64) {
        self.ns.fetch_max(t_ns, Ordering::AcqRel);
    }

    /// Move the clock forward by `dt_ns`.
    pub(crate) fn advance_by(&self, dt_ns: u64) {
        // Saturating add on an atomic: a single writer at a time in lockstep, but stay safe.
        let _ = self
            .ns
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |t| {
                Some(t.saturating_add(dt_ns))
            });
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.ns.load(Ordering::Acquire)
    }
}

/// The clock a pipeline run uses: wall or simulated.
#[derive(Debug)]
pub enum PipelineClock {
    /// The wall clock (paced and flat-out runs).
    Wall(MonotonicClock),
    /// The simulated clock (lockstep runs): deterministic stamps.
    Sim(SimClock),
}

impl PipelineClock {
    /// Advance a simulated clock by a stage's simulated cost; no effect on the wall clock.
    pub(crate) fn charge_sim_cost(&self, dt_ns: u64) {
        if let PipelineClock::Sim(c) = self {
            c.advance_by(dt_ns);
        }
    }
}

impl Clock for PipelineClock {
    fn now_ns(&self) -> u64 {
        match self {
            PipelineClock::Wall(c) => c.now_ns(),
            PipelineClock::Sim(c) => c.now_ns(),
        }
    }
}

/// Below this remaining time [`sleep_until`] stops calling `thread::sleep` and spins: Linux
/// timer slack plus scheduler wake-up is typically 50-100 us, occasionally more on a loaded
/// machine, so a 1 ms spin window gives sub-100 us release accuracy at the cost of at most 1 ms
/// of spinning per frame (3 % of a core at 30 Hz).
pub const SPIN_WINDOW: Duration = Duration::from_millis(1);

/// Longest single `thread::sleep`, so that a raised `stop` flag is seen within this time.
const SLEEP_CHUNK: Duration = Duration::from_millis(20);

/// Spin-sleep hybrid: `thread::sleep` until [`SPIN_WINDOW`] before `deadline`, then spin
/// (with `yield_now`, so a busy 2-core machine still schedules the other threads). Returns
/// `false` as soon as `stop` is raised, `true` once the deadline has passed.
pub fn sleep_until(deadline: Instant, stop: &AtomicBool) -> bool {
    loop {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        let now = Instant::now();
        if now >= deadline {
            return true;
        }
        let remaining = deadline - now;
        if remaining > SPIN_WINDOW {
            std::thread::sleep((remaining - SPIN_WINDOW).min(SLEEP_CHUNK));
        } else {
            std::hint::spin_loop();
            std::thread::yield_now();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_is_monotonic() {
        let c = SimClock::new();
        c.advance_to(100);
        c.advance_to(50); // earlier: ignored
        assert_eq!(c.now_ns(), 100);
        c.advance_by(7);
        assert_eq!(c.now_ns(), 107);
        c.advance_by(u64::MAX);
        assert_eq!(c.now_ns(), u64::MAX);
    }

    #[test]
    fn wall_clock_never_decreases() {
        let c = MonotonicClock::new();
        let mut last = 0;
        for _ in 0..1000 {
            let t = c.now_ns();
            assert!(t >= last);
            last = t;
        }
    }

    #[test]
    fn sleep_until_reaches_deadline_or_stops() {
        let stop = AtomicBool::new(false);
        let deadline = Instant::now() + Duration::from_millis(3);
        assert!(sleep_until(deadline, &stop));
        assert!(Instant::now() >= deadline);
        stop.store(true, Ordering::Relaxed);
        assert!(!sleep_until(
            Instant::now() + Duration::from_secs(60),
            &stop
        ));
    }
}
