//! The autopilot's clock from MAVLink `TIMESYNC` round trips.
//!
//! Method: tagloop sends a request `tc1 = 0, ts1 = t_host` (ns, host `CLOCK_MONOTONIC`);
//! the autopilot answers with `tc1 = t_fc` (its clock, ns) and `ts1` mirrored. With the
//! reply received at `t_host'`, the round trip is `rtt = t_host' - ts1` and, taking the
//! autopilot's stamp at the middle of the round trip, one offset sample is
//! `offset = tc1 - (ts1 + rtt / 2)` (autopilot clock minus host clock). An asymmetric path
//! makes a sample wrong by at most `rtt / 2`, and queueing delay only adds to the round
//! trip, so the filter keeps the last [`WINDOW`] samples and uses the one with the
//! smallest round trip (the minimum-delay filter of NTP's clock filter); its `rtt / 2` is
//! the stated error bound. Replies with a round trip over [`MAX_RTT_NS`] are discarded.

use std::collections::VecDeque;

/// Samples the filter keeps.
pub const WINDOW: usize = 16;
/// Longest round trip a sample may have, ns (a reply that slow says nothing about the
/// clock to the precision a frame stamp needs).
pub const MAX_RTT_NS: u64 = 100_000_000;

/// One round trip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncSample {
    /// Round trip, ns.
    pub rtt_ns: u64,
    /// Autopilot clock minus host clock, ns.
    pub offset_ns: i64,
}

/// The filtered offset between the host's clock and the autopilot's.
#[derive(Debug, Clone, Default)]
pub struct TimeSync {
    samples: VecDeque<SyncSample>,
    /// Replies discarded (round trip too long, or not one of ours).
    pub rejected: u64,
    /// Replies accepted.
    pub accepted: u64,
}

impl TimeSync {
    /// A reply `(tc1, ts1)` received at host time `now_ns`; `false` when discarded.
    pub fn on_reply(&mut self, tc1_ns: i64, ts1_ns: i64, now_ns: u64) -> bool {
        let Ok(ts1) = u64::try_from(ts1_ns) else {
            self.rejected += 1;
            return false;
        };
        if tc1_ns <= 0 || ts1 > now_ns || now_ns - ts1 > MAX_RTT_NS {
            self.rejected += 1;
            return false;
        }
        let rtt_ns = now_ns - ts1;
        let mid = ts1 as i128 + rtt_ns as i128 / 2;
        let offset_ns = (tc1_ns as i128 - mid) as i64;
        if self.samples.len() == WINDOW {
            self.samples.pop_front();
        }
        self.samples.push_back(SyncSample { rtt_ns, offset_ns });
        self.accepted += 1;
        true
    }

    /// The sample in use (smallest round trip of the window), if any.
    pub fn best(&self) -> Option<SyncSample> {
        self.samples.iter().copied().min_by_key(|s| s.rtt_ns)
    }

    /// Host time `t_ns` in the autopilot's clock, ns.
    pub fn to_autopilot_ns(&self, host_ns: u64) -> Option<i64> {
        self.best().map(|s| host_ns as i64 + s.offset_ns)
    }

    /// Autopilot time `fc_ns` on the host's clock, ns (`None` before the first reply or for
    /// a time before the host clock's zero).
    pub fn to_host_ns(&self, fc_ns: i64) -> Option<u64> {
        self.best()
            .and_then(|s| u64::try_from(fc_ns - s.offset_ns).ok())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_from_the_fastest_round_trip() {
        let mut ts = TimeSync::default();
        let offset = 5_000_000_000i64;
        // Symmetric 2 ms round trip: the autopilot stamps at the middle.
        assert!(ts.on_reply(1_001_000 + offset, 1_000_000, 1_002_000));
        // A slow reply queued 40 ms on the way back: its offset is wrong by 20 ms.
        assert!(ts.on_reply(10_001_000 + offset, 10_000_000, 10_042_000));
        let best = ts.best().unwrap();
        assert_eq!(best.rtt_ns, 2_000);
        assert_eq!(best.offset_ns, offset);
        assert_eq!(ts.to_autopilot_ns(7), Some(7 + offset));
        assert_eq!(ts.to_host_ns(7 + offset), Some(7));
    }

    #[test]
    fn discards_slow_and_foreign_replies() {
        let mut ts = TimeSync::default();
        assert!(!ts.on_reply(5, 1_000, 1_000 + MAX_RTT_NS + 1));
        assert!(!ts.on_reply(5, 2_000, 1_000)); // ts1 in the future: not ours
        assert!(!ts.on_reply(0, 1_000, 2_000)); // a request, not a reply
        assert_eq!(ts.rejected, 3);
        assert!(ts.best().is_none());
    }

    #[test]
    fn window_forgets_old_samples() {
        let mut ts = TimeSync::default();
        ts.on_reply(1_000_500, 1_000_000, 1_001_000); // rtt 1 us, offset 0
        for k in 0..WINDOW as u64 {
            let t = 2_000_000 + k * 1_000_000;
            ts.on_reply((t + 5_000 + 777) as i64, t as i64, t + 10_000);
        }
        // The 1-us sample has left the window; the 10-us ones say offset 777.
        assert_eq!(ts.best().unwrap().offset_ns, 777);
    }
}
