//! Per-frame records, counters, HDR latency histograms and the [`LatencyReport`].

use super::stage::{FrameMeta, Role, StageStamp, CONTROL, DETECT, ESTIMATE, NUM_STAGES};
use crate::stats::Sorted;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// What became of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "fate", content = "at")]
pub enum Fate {
    /// A control command came out.
    Completed,
    /// Evicted from the input queue of this stage (latest-wins).
    Dropped(Role),
    /// The stage failed on it and its policy is skip.
    Skipped(Role),
    /// The stage returned `Ok(None)`.
    Filtered(Role),
}

impl Fate {
    /// Short text for CSV files: `completed`, `dropped@detect`, ...
    pub fn label(&self) -> String {
        match self {
            Fate::Completed => "completed".into(),
            Fate::Dropped(r) => format!("dropped@{r}"),
            Fate::Skipped(r) => format!("skipped@{r}"),
            Fate::Filtered(r) => format!("filtered@{r}"),
        }
    }
}

/// One frame's timing and fate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRecord {
    /// The frame's number, capture time and stage stamps (a stamp is valid only for the stages
    /// reached, see [`FrameRecord::stages_reached`]).
    pub meta: FrameMeta,
    /// When the sink received the command (completed frames), ns.
    pub sink_ns: Option<u64>,
    /// What became of the frame.
    pub fate: Fate,
}

impl FrameRecord {
    /// End to end, frame available -> control command out, ns (completed frames).
    pub fn e2e_ns(&self) -> Option<u64> {
        (self.fate == Fate::Completed).then(|| {
            self.meta.stages[CONTROL]
                .leave_ns
                .saturating_sub(self.meta.capture_ns)
        })
    }

    /// Time spent waiting in queues before detect, estimate and control, ns (completed
    /// frames): e2e minus the three processing times.
    pub fn queue_ns(&self) -> Option<u64> {
        (self.fate == Fate::Completed).then(|| {
            let mut prev_leave = self.meta.capture_ns;
            let mut total = 0u64;
            for s in &self.meta.stages {
                total = total.saturating_add(s.enter_ns.saturating_sub(prev_leave));
                prev_leave = s.leave_ns;
            }
            total
        })
    }
}

/// Frame accounting. Invariant (checked by [`Counters::is_conserved`]):
/// `produced = completed + dropped + skipped + filtered`, every count summed over stages.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Frames the source produced.
    pub produced: u64,
    /// Frames that gave a control command.
    pub completed: u64,
    /// Evictions from the input queue of detect, estimate, control, sink.
    pub dropped: [u64; 4],
    /// Failures skipped by detect, estimate, control.
    pub skipped: [u64; NUM_STAGES],
    /// `Ok(None)` from detect, estimate, control.
    pub filtered: [u64; NUM_STAGES],
    /// Paced mode: frames the source finished after their release time.
    pub source_late: u64,
}

/// Index into [`Counters::dropped`] for the queue in front of `role` (detect, estimate,
/// control, sink).
pub(crate) fn queue_index(role: Role) -> Option<usize> {
    match role {
        Role::Detect => Some(0),
        Role::Estimate => Some(1),
        Role::Control => Some(2),
        Role::Sink => Some(3),
        Role::Source => None,
    }
}

impl Counters {
    /// Queue evictions, all queues.
    pub fn dropped_total(&self) -> u64 {
        self.dropped.iter().sum()
    }
    /// Failures skipped, all stages.
    pub fn skipped_total(&self) -> u64 {
        self.skipped.iter().sum()
    }
    /// `Ok(None)` results, all stages.
    pub fn filtered_total(&self) -> u64 {
        self.filtered.iter().sum()
    }
    /// Frames that produced no command, for whatever reason.
    pub(crate) fn lost_total(&self) -> u64 {
        self.dropped_total() + self.skipped_total() + self.filtered_total()
    }
    /// No frame lost silently: `produced = completed + dropped + skipped + filtered`.
    pub fn is_conserved(&self) -> bool {
        self.produced == self.completed + self.lost_total()
    }

    pub(crate) fn count(&mut self, fate: Fate) {
        match fate {
            Fate::Completed => self.completed += 1,
            Fate::Dropped(r) => {
                if let Some(i) = queue_index(r) {
                    self.dropped[i] += 1;
                }
            }
            Fate::Skipped(r) => {
                if let Some(i) = r.stage_index() {
                    self.skipped[i] += 1;
                }
            }
            Fate::Filtered(r) => {
                if let Some(i) = r.stage_index() {
                    self.filtered[i] += 1;
                }
            }
        }
    }
}

/// min, p50, p90, p99, p99.9, max in microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Smallest value, us.
    pub min: f64,
    /// Median, us.
    pub p50: f64,
    /// 90th percentile, us.
    pub p90: f64,
    /// 99th percentile, us.
    pub p99: f64,
    /// 99.9th percentile, us.
    pub p999: f64,
    /// Largest value, us.
    pub max: f64,
}

impl Percentiles {
    /// Exact nearest-rank percentiles ([`Sorted::percentile`]) of samples in microseconds.
    /// No samples give all zeros, as an empty histogram does.
    pub(crate) fn from_sorted_us(s: &Sorted) -> Self {
        let p = |q: f64| s.percentile(q).unwrap_or(0.0);
        Self {
            min: s.min().unwrap_or(0.0),
            p50: p(0.50),
            p90: p(0.90),
            p99: p(0.99),
            p999: p(0.999),
            max: s.max().unwrap_or(0.0),
        }
    }

    /// From a histogram of nanoseconds (3 significant digits: the nearest-rank sample's
    /// bucket, see [`crate::stats`]). An empty histogram gives all zeros (the report's frame
    /// counts say there was nothing to measure).
    pub fn from_ns_histogram(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        let us = |ns: u64| ns as f64 / 1e3;
        Self {
            min: us(h.min()),
            p50: us(h.value_at_quantile(0.50)),
            p90: us(h.value_at_quantile(0.90)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
        }
    }
}

/// Per-stage latency distributions in the report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageLatencies {
    /// Detector processing time per frame.
    pub detect_us: Percentiles,
    /// Estimator processing time per frame.
    pub estimate_us: Percentiles,
    /// Controller processing time per frame.
    pub control_us: Percentiles,
    /// Total time in queues per frame (e2e minus the three processing times).
    pub queue_us: Percentiles,
}

/// The latency benchmark's result; serialises to exactly
/// `frames, dropped, throughput_fps, e2e_us, stages, roi_hit_rate, warmup_frames`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencyReport {
    /// Frames produced by the source.
    pub frames: u64,
    /// Frames that produced no command (queue evictions + skipped + filtered); so
    /// `frames - dropped` commands came out.
    pub dropped: u64,
    /// Commands out per second of pipeline clock.
    pub throughput_fps: f64,
    /// Frame available -> control command out.
    pub e2e_us: Percentiles,
    /// Per-stage processing and queueing times.
    pub stages: StageLatencies,
    /// Filled by a detector with ROI tracking; `null` otherwise.
    pub roi_hit_rate: Option<f64>,
    /// Leading frames left out of the percentiles and the throughput
    /// ([`super::PipelineConfig::warmup_frames`]); `frames` and `dropped` include them.
    #[serde(default)]
    pub warmup_frames: u64,
}

/// HDR histograms (nanoseconds, 3 significant digits) over completed frames.
#[derive(Debug, Clone)]
pub struct LatencyHistograms {
    /// End to end, frame available -> control command out.
    pub e2e: Histogram<u64>,
    /// Processing time of detect, estimate, control.
    pub stages: [Histogram<u64>; NUM_STAGES],
    /// Total time in queues per frame (e2e minus the three processing times).
    pub queue: Histogram<u64>,
}

/// Highest latency tracked exactly: 1 hour. Larger values saturate (recorded as this).
const HIST_MAX_NS: u64 = 3_600_000_000_000;

fn new_hist() -> Histogram<u64> {
    // Bounds 1 ns .. 1 h with 3 significant digits are valid constants.
    Histogram::new_with_bounds(1, HIST_MAX_NS, 3).expect("valid histogram bounds")
}

impl Default for LatencyHistograms {
    fn default() -> Self {
        Self {
            e2e: new_hist(),
            stages: [new_hist(), new_hist(), new_hist()],
            queue: new_hist(),
        }
    }
}

impl LatencyHistograms {
    /// The histograms of the completed frames among `records`.
    pub(crate) fn from_records(records: &[FrameRecord]) -> Self {
        let mut h = Self::default();
        for r in records {
            if let (Some(e2e), Some(q)) = (r.e2e_ns(), r.queue_ns()) {
                h.e2e.saturating_record(e2e);
                h.queue.saturating_record(q);
                for (hist, s) in h.stages.iter_mut().zip(r.meta.stages.iter()) {
                    hist.saturating_record(StageStamp::busy_ns(s));
                }
            }
        }
        h
    }

    /// Named distributions for plots: e2e, detect, estimate, control, queue.
    pub fn named(&self) -> [(&'static str, &Histogram<u64>); 5] {
        [
            ("e2e", &self.e2e),
            ("detect", &self.stages[DETECT]),
            ("estimate", &self.stages[ESTIMATE]),
            ("control", &self.stages[CONTROL]),
            ("queue", &self.queue),
        ]
    }
}

/// Commands per second from the completion times (control leave) of completed frames:
/// `(n - 1) / (last - first)`, 0 with fewer than two commands.
pub fn throughput_fps(records: &[FrameRecord]) -> f64 {
    let mut first = u64::MAX;
    let mut last = 0u64;
    let mut n = 0u64;
    for r in records.iter().filter(|r| r.fate == Fate::Completed) {
        let t = r.meta.stages[CONTROL].leave_ns;
        first = first.min(t);
        last = last.max(t);
        n += 1;
    }
    if n < 2 || last <= first {
        return 0.0;
    }
    (n - 1) as f64 / ((last - first) as f64 * 1e-9)
}

impl LatencyReport {
    /// The report from a run's counters and the histograms and records of its measured frames;
    /// `warmup_frames` is 0, for the caller to set.
    pub fn new(
        counters: &Counters,
        hist: &LatencyHistograms,
        records: &[FrameRecord],
        roi_hit_rate: Option<f64>,
    ) -> Self {
        Self {
            frames: counters.produced,
            dropped: counters.lost_total(),
            throughput_fps: throughput_fps(records),
            e2e_us: Percentiles::from_ns_histogram(&hist.e2e),
            stages: StageLatencies {
                detect_us: Percentiles::from_ns_histogram(&hist.stages[DETECT]),
                estimate_us: Percentiles::from_ns_histogram(&hist.stages[ESTIMATE]),
                control_us: Percentiles::from_ns_histogram(&hist.stages[CONTROL]),
                queue_us: Percentiles::from_ns_histogram(&hist.queue),
            },
            roi_hit_rate,
            warmup_frames: 0,
        }
    }

    /// Field-by-field median of several runs' reports (each percentile, count and rate is
    /// the median of that field; even counts take the mean of the middle two; the ROI hit
    /// rate over the runs that have one). `None` for
    /// no reports. The way to compare configurations on a noisy machine.
    pub fn median_of(reports: &[LatencyReport]) -> Option<LatencyReport> {
        if reports.is_empty() {
            return None;
        }
        fn median(v: impl IntoIterator<Item = f64>) -> Option<f64> {
            Sorted::finite(v).median()
        }
        let med = |f: &dyn Fn(&LatencyReport) -> f64| -> f64 {
            median(reports.iter().map(f)).unwrap_or(0.0)
        };
        let pct = |get: &dyn Fn(&LatencyReport) -> Percentiles| Percentiles {
            min: med(&|r| get(r).min),
            p50: med(&|r| get(r).p50),
            p90: med(&|r| get(r).p90),
            p99: med(&|r| get(r).p99),
            p999: med(&|r| get(r).p999),
            max: med(&|r| get(r).max),
        };
        let roi_hit_rate = median(reports.iter().filter_map(|r| r.roi_hit_rate));
        Some(LatencyReport {
            frames: med(&|r| r.frames as f64).round() as u64,
            dropped: med(&|r| r.dropped as f64).round() as u64,
            throughput_fps: med(&|r| r.throughput_fps),
            e2e_us: pct(&|r| r.e2e_us),
            stages: StageLatencies {
                detect_us: pct(&|r| r.stages.detect_us),
                estimate_us: pct(&|r| r.stages.estimate_us),
                control_us: pct(&|r| r.stages.control_us),
                queue_us: pct(&|r| r.stages.queue_us),
            },
            roi_hit_rate,
            warmup_frames: med(&|r| r.warmup_frames as f64).round() as u64,
        })
    }

    /// Pipeline overhead estimate: e2e p50 minus the sum of the stages' p50 processing
    /// times, microseconds.
    pub fn overhead_p50_us(&self) -> f64 {
        self.e2e_us.p50
            - (self.stages.detect_us.p50 + self.stages.estimate_us.p50 + self.stages.control_us.p50)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_reports_is_fieldwise() {
        let mk = |p50: f64, dropped: u64| {
            let mut r = LatencyReport {
                frames: 100,
                dropped,
                ..Default::default()
            };
            r.e2e_us.p50 = p50;
            r.stages.detect_us.p99 = 10.0 * p50;
            r
        };
        assert_eq!(LatencyReport::median_of(&[]), None);
        let m = LatencyReport::median_of(&[mk(3.0, 0), mk(1.0, 5), mk(2.0, 1)]).expect("median");
        assert_eq!(
            (m.e2e_us.p50, m.stages.detect_us.p99, m.dropped),
            (2.0, 20.0, 1)
        );
        assert_eq!(m.frames, 100);
        let m = LatencyReport::median_of(&[mk(1.0, 0), mk(4.0, 2)]).expect("median");
        assert_eq!((m.e2e_us.p50, m.dropped), (2.5, 1));
        assert_eq!(m.roi_hit_rate, None);
    }
}
