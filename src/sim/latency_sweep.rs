//! The latency budget (`tagloop sim --latency-sweep 0,10,20,50`): how much detector-to-
//! controller latency the closed loop takes before its tracking degrades.
//!
//! Consumes a scenario, its models, a list of added latencies (ms, on top of the scenario's
//! own `camera.latency_s`) and a number of seeds; produces one [`LatencyPoint`] per latency
//! and fusion mode: with the EKF's delayed-measurement fusion (frames fused at their capture
//! time through the filter's history) and without it (frames fused as if captured on
//! arrival, [`super::scenario::CameraSetup::delayed_fusion`] off).
//!
//! Every point runs the same seeds (`seed`, `seed + 1`, ...), so the curves differ by the
//! latency and the fusion only, not by the noise draws. Runs go over rayon's pool; each run
//! is deterministic, and the points are assembled in input order, so the result does not
//! depend on the thread count.

use super::{ChainError, LogRow, Models, Scenario, Sim, SimOptions};
use crate::estimate as est_idx;
use crate::plot::{self, Panel, PanelStyle, Series, COLORS};
use crate::stats;
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;

/// Longest total capture-to-delivery latency a sweep may ask for, s (the scenario files'
/// `camera.latency_s` limit).
pub const MAX_TOTAL_LATENCY_S: f64 = 1.0;

/// How a point's frames are fused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Fusion {
    /// At the capture time, through the EKF's history (the default).
    Delayed,
    /// At the arrival time, as if the frame were current.
    AtArrival,
}

impl Fusion {
    /// Both modes, delayed first.
    pub const BOTH: [Fusion; 2] = [Fusion::Delayed, Fusion::AtArrival];

    /// The mode's name in reports (`delayed`, `at_arrival`).
    pub fn name(self) -> &'static str {
        match self {
            Fusion::Delayed => "delayed",
            Fusion::AtArrival => "at_arrival",
        }
    }
}

/// What to sweep.
#[derive(Debug, Clone)]
pub struct LatencySweep {
    /// Added detector-to-controller latencies, ms.
    pub latencies_ms: Vec<f64>,
    /// Seeds per latency and fusion mode.
    pub runs: usize,
    /// Fusion modes to run at each latency.
    pub fusion: Vec<Fusion>,
}

/// One latency and fusion mode over all seeds. The error figures pool the settled samples
/// (after the scenario's `settle_s`) of every run that finished.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LatencyPoint {
    /// Added latency, ms.
    pub latency_ms: f64,
    /// Scenario latency plus the added one, ms.
    pub total_latency_ms: f64,
    /// How the frames were fused.
    pub fusion: Fusion,
    /// Runs at this point (seeds).
    pub runs: usize,
    /// Horizontal quadrotor-to-tag distance (truth): RMS and 95th percentile, m.
    pub tracking_rms_m: Option<f64>,
    /// 95th percentile (nearest rank) of the horizontal quadrotor-to-tag distance, m.
    pub tracking_p95_m: Option<f64>,
    /// EKF relative position error (3-D), RMS, m.
    pub est_pos_rms_m: Option<f64>,
    /// Runs that failed (truth out of bounds, non-finite state) or lost the tag: a settled
    /// tracking error beyond the camera's half footprint at the set height.
    pub diverged: usize,
    /// Camera frames the estimator refused as too old, summed over the runs (its
    /// `timing.max_delay_s`).
    pub stale_frames: u64,
    /// Why a figure is missing (every run failed), else `None`.
    pub note: Option<String>,
    /// Median over the runs that held (did not diverge) of each run's own tracking RMS, m;
    /// `None` when every run diverged.
    pub held_median_tracking_rms_m: Option<f64>,
    /// Median over the runs that held of each run's own tracking p95, m; `None` when every
    /// run diverged.
    pub held_median_tracking_p95_m: Option<f64>,
    /// Median over the runs that held of each run's own estimate position RMS, m; `None`
    /// when every run diverged (or no held run's estimate initialised).
    pub held_median_est_pos_rms_m: Option<f64>,
}

/// One run's contribution to its point.
#[derive(Debug, Clone, Default)]
struct RunFigures {
    tracking_m: Vec<f64>,
    est_pos_err_m: Vec<f64>,
    diverged: bool,
    stale_frames: u64,
    failure: Option<String>,
}

/// Parses `0,10,20` (ms): finite, non-negative and, with the scenario's own latency
/// `base_latency_s`, at most [`MAX_TOTAL_LATENCY_S`]. Errors name `flag`.
pub fn parse_latencies_ms(text: &str, base_latency_s: f64, flag: &str) -> Result<Vec<f64>, String> {
    let max_ms = (MAX_TOTAL_LATENCY_S - base_latency_s) * 1e3;
    let mut out = Vec::new();
    for item in text.split(',') {
        let item = item.trim();
        let v: f64 = item
            .parse()
            .map_err(|e| format!("{flag}: `{item}` is not a number of ms ({e})"))?;
        if !(v.is_finite() && v >= 0.0 && v <= max_ms) {
            return Err(format!(
                "{flag}: {item} ms is outside [0, {max_ms:.0}] ms (the scenario's {:.0} ms plus \
                 the added latency must stay within {:.0} ms)",
                base_latency_s * 1e3,
                MAX_TOTAL_LATENCY_S * 1e3
            ));
        }
        out.push(v);
    }
    if out.is_empty() {
        return Err(format!("{flag}: give at least one latency, e.g. 0,10,20"));
    }
    Ok(out)
}

/// Half the camera footprint's smaller side at `height_m`: a horizontal error beyond it puts
/// the tag outside the image of a level camera.
fn half_footprint_m(models: &Models, height_m: f64) -> Result<f64, ChainError> {
    let k = models
        .camera
        .camera()
        .map_err(|e| ChainError::Scenario(format!("camera model: {}: {}", e.field, e.reason)))?
        .k;
    Ok(height_m * 0.5 * (k.width as f64 / k.fx).min(k.height as f64 / k.fy))
}

/// The scenario of one run: the added latency, the fusion mode and the seed.
pub(crate) fn run_scenario(
    base: &Scenario,
    latency_ms: f64,
    fusion: Fusion,
    seed: u64,
) -> Scenario {
    let mut s = base.clone();
    s.camera.latency_s = base.camera.latency_s + latency_ms * 1e-3;
    s.camera.delayed_fusion = fusion == Fusion::Delayed;
    s.seed = seed;
    s
}

fn figures(s: &Scenario, log: &[LogRow], stale: u64, lost_beyond_m: f64) -> RunFigures {
    let settled = log.iter().filter(|r| r.t_s >= s.settle_s);
    let mut f = RunFigures {
        stale_frames: stale,
        ..Default::default()
    };
    for r in settled {
        f.tracking_m
            .push(r.truth_x[est_idx::PX].hypot(r.truth_x[est_idx::PY]));
        if r.est_initialized {
            f.est_pos_err_m.push(
                (0..3)
                    .map(|i| (r.est_x[i] - r.truth_x[i]).powi(2))
                    .sum::<f64>()
                    .sqrt(),
            );
        }
    }
    f.diverged = f
        .tracking_m
        .iter()
        .any(|e| e.is_nan() || e.abs() > lost_beyond_m);
    f
}

fn one_run(s: Scenario, models: &Models, lost_beyond_m: f64) -> RunFigures {
    let result = Sim::new(s.clone(), models.clone(), SimOptions::default()).and_then(Sim::run);
    match result {
        Ok(res) => {
            let stale = res
                .rejections
                .iter()
                .filter(|(src, reason, _)| src == "camera" && reason == "stale")
                .map(|(_, _, n)| n)
                .sum();
            let mut f = figures(&s, &res.log, stale, lost_beyond_m);
            f.diverged |= res.metrics.nan > 0;
            f
        }
        Err(e) => RunFigures {
            diverged: true,
            failure: Some(format!("seed {}: {e}", s.seed)),
            ..Default::default()
        },
    }
}

fn point(base: &Scenario, latency_ms: f64, fusion: Fusion, runs: &[RunFigures]) -> LatencyPoint {
    let tracking: Vec<f64> = runs.iter().flat_map(|r| r.tracking_m.clone()).collect();
    let est: Vec<f64> = runs.iter().flat_map(|r| r.est_pos_err_m.clone()).collect();
    let failures: Vec<&str> = runs.iter().filter_map(|r| r.failure.as_deref()).collect();
    let note = (tracking.is_empty()).then(|| {
        if failures.is_empty() {
            "no settled samples: the duration is not longer than settle_s".to_string()
        } else {
            format!("every run failed: {}", failures.join("; "))
        }
    });
    // A diverged run's error is a lost tag, not an error level: the held medians leave it
    // out, so one lost run does not stand for the point (the pooled figures keep it).
    let held: Vec<&RunFigures> = runs.iter().filter(|r| !r.diverged).collect();
    let held_median = |per_run: fn(&RunFigures) -> Option<f64>| {
        stats::Sorted::finite(held.iter().filter_map(|r| per_run(r))).median()
    };
    LatencyPoint {
        latency_ms,
        total_latency_ms: base.camera.latency_s * 1e3 + latency_ms,
        fusion,
        runs: runs.len(),
        tracking_rms_m: stats::rms(tracking.iter().copied()),
        // Over the finite samples: a run with a NaN distance counts as diverged.
        tracking_p95_m: stats::Sorted::finite(tracking.iter().copied()).percentile(0.95),
        est_pos_rms_m: stats::rms(est),
        diverged: runs.iter().filter(|r| r.diverged).count(),
        stale_frames: runs.iter().map(|r| r.stale_frames).sum(),
        note,
        held_median_tracking_rms_m: held_median(|r| stats::rms(r.tracking_m.iter().copied())),
        held_median_tracking_p95_m: held_median(|r| {
            stats::Sorted::finite(r.tracking_m.iter().copied()).percentile(0.95)
        }),
        held_median_est_pos_rms_m: held_median(|r| stats::rms(r.est_pos_err_m.iter().copied())),
    }
}

/// Runs the sweep: every latency, fusion mode and seed (in parallel), then one point per
/// latency and fusion mode, latency-major in the order given. `on_done` is called once per
/// finished run (from worker threads), e.g. for a progress bar.
pub fn run(
    base: &Scenario,
    models: &Models,
    sweep: &LatencySweep,
    on_done: &(dyn Fn() + Sync),
) -> Result<Vec<LatencyPoint>, ChainError> {
    if sweep.runs == 0 || sweep.latencies_ms.is_empty() || sweep.fusion.is_empty() {
        return Err(ChainError::Scenario(
            "latency sweep: needs at least one latency, one fusion mode and one run".into(),
        ));
    }
    let seed_end = base.seed.checked_add(sweep.runs as u64 - 1);
    if seed_end.is_none() {
        return Err(ChainError::Scenario(format!(
            "latency sweep: seeds {}..+{} overflow a 64-bit integer",
            base.seed, sweep.runs
        )));
    }
    let lost_beyond_m = half_footprint_m(models, base.quad.height_m)?;
    let mut jobs = Vec::new();
    for &ms in &sweep.latencies_ms {
        for &fusion in &sweep.fusion {
            for i in 0..sweep.runs as u64 {
                jobs.push(run_scenario(base, ms, fusion, base.seed + i));
            }
        }
    }
    let figures: Vec<RunFigures> = jobs
        .into_par_iter()
        .map(|s| {
            let f = one_run(s, models, lost_beyond_m);
            on_done();
            f
        })
        .collect();
    let mut out = Vec::new();
    let mut chunks = figures.chunks(sweep.runs);
    for &ms in &sweep.latencies_ms {
        for &fusion in &sweep.fusion {
            let runs = chunks.next().unwrap_or(&[]);
            out.push(point(base, ms, fusion, runs));
        }
    }
    Ok(out)
}

/// The 0 ms (else smallest-latency) delayed-fusion tracking RMS, the reference of the
/// "x baseline" column.
pub(crate) fn baseline_rms_m(points: &[LatencyPoint]) -> Option<f64> {
    points
        .iter()
        .filter(|p| p.fusion == Fusion::Delayed)
        .min_by(|a, b| a.latency_ms.total_cmp(&b.latency_ms))
        .and_then(|p| p.tracking_rms_m)
}

/// The terminal table.
pub fn table(points: &[LatencyPoint]) -> String {
    let base = baseline_rms_m(points);
    let cell = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
    let mut s = format!(
        "{:>10} {:>10} {:>11} {:>5} {:>15} {:>15} {:>14} {:>11} {:>9} {:>6}\n",
        "added_ms",
        "total_ms",
        "fusion",
        "runs",
        "tracking_rms_m",
        "tracking_p95_m",
        "est_pos_rms_m",
        "x_baseline",
        "diverged",
        "stale"
    );
    for p in points {
        let ratio = match (p.tracking_rms_m, base) {
            (Some(a), Some(b)) if b > 0.0 => format!("{:.2}", a / b),
            _ => "-".into(),
        };
        s.push_str(&format!(
            "{:>10.0} {:>10.0} {:>11} {:>5} {:>15} {:>15} {:>14} {:>11} {:>9} {:>6}\n",
            p.latency_ms,
            p.total_latency_ms,
            p.fusion.name(),
            p.runs,
            cell(p.tracking_rms_m),
            cell(p.tracking_p95_m),
            cell(p.est_pos_rms_m),
            ratio,
            p.diverged,
            p.stale_frames
        ));
        if let Some(n) = &p.note {
            s.push_str(&format!("    note: {n}\n"));
        }
    }
    s
}

/// `latency_budget.png`, against the added latency, one line per fusion mode: the medians
/// over the runs that held of the tracking RMS and p95 and of the estimate's RMS (log axes;
/// a point where every run diverged is left out), and the fraction of runs that diverged
/// (0..1).
pub fn write_plot(
    path: &Path,
    scenario: &str,
    points: &[LatencyPoint],
) -> Result<(), plot::PlotError> {
    let line = |fusion: Fusion, get: fn(&LatencyPoint) -> Option<f64>| -> Vec<(f64, f64)> {
        points
            .iter()
            .filter(|p| p.fusion == fusion)
            .map(|p| (p.latency_ms, get(p).unwrap_or(f64::NAN)))
            .collect()
    };
    let color = |f: Fusion, i: usize| COLORS[(f as usize) * 2 + i];
    let mut tracking = Vec::new();
    let mut estimate = Vec::new();
    let mut diverged = Vec::new();
    for f in Fusion::BOTH {
        if !points.iter().any(|p| p.fusion == f) {
            continue;
        }
        // Series names must outlive the figure: fixed labels per mode.
        let (rms_label, p95_label, est_label, diverged_label) = match f {
            Fusion::Delayed => (
                "tracking RMS, delayed fusion",
                "tracking p95, delayed fusion",
                "estimate RMS, delayed fusion",
                "diverged, delayed fusion",
            ),
            Fusion::AtArrival => (
                "tracking RMS, fused at arrival",
                "tracking p95, fused at arrival",
                "estimate RMS, fused at arrival",
                "diverged, fused at arrival",
            ),
        };
        tracking.push(Series {
            name: rms_label,
            points: line(f, |p| p.held_median_tracking_rms_m),
            color: color(f, 0),
        });
        tracking.push(Series {
            name: p95_label,
            points: line(f, |p| p.held_median_tracking_p95_m),
            color: color(f, 1),
        });
        estimate.push(Series {
            name: est_label,
            points: line(f, |p| p.held_median_est_pos_rms_m),
            color: color(f, 0),
        });
        diverged.push(Series {
            name: diverged_label,
            points: line(f, |p| {
                (p.runs > 0).then(|| p.diverged as f64 / p.runs as f64)
            }),
            color: color(f, 0),
        });
    }
    let runs = points.first().map_or(0, |p| p.runs);
    let (lo_ms, hi_ms) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |r, p| {
            (r.0.min(p.latency_ms), r.1.max(p.latency_ms))
        });
    let x_range = Some(if hi_ms > lo_ms {
        (lo_ms, hi_ms)
    } else {
        (lo_ms - 1.0, lo_ms + 1.0)
    });
    // The at-arrival errors are decades above the delayed ones: a log axis keeps both read.
    let errors = PanelStyle {
        x_range,
        y_range: None,
        log_y: true,
        markers: true,
    };
    plot::styled_panels(
        path,
        &format!(
            "{scenario}: latency budget ({runs} seeds per point; errors: median over the runs \
             that held)"
        ),
        "added detector-to-controller latency, ms",
        &[
            Panel {
                y_label: "tracking error, m",
                series: tracking,
                bands: Vec::new(),
            },
            Panel {
                y_label: "relative position estimate error, m",
                series: estimate,
                bands: Vec::new(),
            },
            Panel {
                y_label: "fraction of runs diverged",
                series: diverged,
                bands: Vec::new(),
            },
        ],
        &[
            errors,
            errors,
            PanelStyle {
                x_range,
                y_range: Some((-0.05, 1.05)),
                log_y: false,
                markers: true,
            },
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_list_is_checked_and_names_the_flag() {
        assert_eq!(
            parse_latencies_ms("0, 10,20", 0.03, "--latency-sweep").unwrap(),
            [0.0, 10.0, 20.0]
        );
        for bad in ["", "a", "-1", "nan", "971", "10,,20"] {
            let e = parse_latencies_ms(bad, 0.03, "--latency-sweep").unwrap_err();
            assert!(e.contains("--latency-sweep"), "{bad}: {e}");
        }
        // 970 ms + the scenario's 30 ms is the limit itself.
        assert!(parse_latencies_ms("970", 0.03, "--latency-sweep").is_ok());
    }
}
