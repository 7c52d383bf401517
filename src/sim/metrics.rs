//! Run metrics, with the JSON keys `tagloop sim --json` promises.

use super::{LogRow, Scenario};
use crate::estimate as est_idx;
use crate::stats;
use serde::Serialize;

/// Figures of one run. Tracking = horizontal distance between quadrotor and tag (truth);
/// altitude = height above the tag minus its set point; heading = relative heading
/// `psi - psi_t`; est = EKF relative position (3-D) and roll/pitch (RMS over both angles)
/// against truth. All RMS figures skip the scenario's first `settle_s` seconds.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Metrics {
    /// The scenario's name.
    pub scenario: String,
    /// The scenario's random seed.
    pub seed: u64,
    /// Simulated time, s (a landing's ends at touchdown).
    pub duration_s: f64,
    /// Camera frames captured.
    pub frames: u64,
    /// Frames in which the tracker found the tag.
    pub detections: u64,
    /// `detections / frames` (0 without frames).
    pub detection_rate: f64,
    /// RMS horizontal distance between quadrotor and tag, m.
    pub tracking_rms_m: f64,
    /// Largest horizontal distance between quadrotor and tag after the settling time, m.
    pub tracking_max_m: f64,
    /// Tracking RMS over the last `tail_s` seconds (the scenario's, else 5 s).
    pub tracking_tail_rms_m: f64,
    /// RMS of the height above the tag minus its set point, m.
    pub altitude_rms_m: f64,
    /// RMS relative heading `psi - psi_t`, rad.
    pub heading_rms_rad: f64,
    /// RMS 3-D error of the EKF's relative position, m.
    pub est_pos_rms_m: f64,
    /// RMS horizontal error of the EKF's relative position, m.
    pub est_pos_rms_xy_m: f64,
    /// RMS vertical error of the EKF's relative position, m.
    pub est_pos_rms_z_m: f64,
    /// RMS roll and pitch error of the EKF (over both angles), rad.
    pub est_att_rms_rad: f64,
    /// Mean NEES over the settled samples (NaN without any).
    pub nees_mean: f64,
    /// State dimension of the filter (the NEES's degrees of freedom).
    pub state_dim: usize,
    /// Two-sided 95 % chi-square bounds of one NEES sample, and the fraction of the settled
    /// samples inside them.
    pub nees_bounds: [f64; 2],
    /// Fraction of the settled NEES samples inside `nees_bounds`.
    pub nees_fraction_inside: f64,
    /// Mean centre NIS (2 dof) and altimeter NIS (1 dof) over all updates.
    pub nis_camera_mean: f64,
    /// Mean altimeter NIS (1 dof) over the fused readings.
    pub nis_altimeter_mean: f64,
    /// Altimeter readings the gate rejected (outliers, the wrong surface): not in
    /// `nis_altimeter_mean`, which averages the fused ones, as `eval` does.
    pub altimeter_gated: usize,
    /// Mean NIS (1 dof each) of the camera's heading and size parts.
    pub nis_heading_mean: f64,
    /// Mean NIS (1 dof) of the camera's size part.
    pub nis_size_mean: f64,
    /// Time mean of `e_i^2 / P_ii` per state after the settling time (1 for a consistent
    /// state; empty before a fix).
    pub nees_by_state: Vec<f64>,
    /// Final bias estimates and the true biases at the end (None for `beard9`).
    pub gyro_bias_est: Option<[f64; 3]>,
    /// True gyro bias at the end, body frame, rad/s.
    pub gyro_bias_true: Option<[f64; 3]>,
    /// Final accelerometer bias estimate, body frame, m/s^2.
    pub accel_bias_est: Option<[f64; 3]>,
    /// True accelerometer bias at the end, body frame, m/s^2.
    pub accel_bias_true: Option<[f64; 3]>,
    /// Non-finite events counted ([`NanCauses::total`]).
    pub nan: u64,
    /// [`Self::nan`] by cause, and the first event.
    #[serde(flatten)]
    pub nan_causes: NanCauses,
    /// Fraction of control updates with a motor command clamped.
    pub saturation_fraction: f64,
    /// Fraction of ROI searches that found the tag inside the ROI (None without ROI).
    pub roi_hit_rate: Option<f64>,
    /// Wall-clock time of the run, s.
    pub wall_s: f64,
    /// Simulated time over wall-clock time.
    pub real_time_factor: f64,
    /// A landing scenario's figures (its keys flattened into this object).
    #[serde(flatten)]
    pub landing: Option<super::landing::LandingMetrics>,
}

/// Where a run met non-finite values, by cause ([`Metrics::nan`] is their total), and the
/// first one's time and what it was: no NaN goes uncounted or unexplained.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct NanCauses {
    /// IMU samples with a non-finite reading (the filter refused them).
    pub nan_imu: u64,
    /// Non-finite truth state (the run ends with an error).
    pub nan_truth: u64,
    /// Controller updates that held the previous output on a non-finite input.
    pub nan_control_input: u64,
    /// Control updates at which the filter's state was non-finite after its first fix.
    pub nan_estimate: u64,
    /// Sim time of the first event, s.
    pub nan_first_t_s: Option<f64>,
    /// The first event: its cause and, where known, the terms that were not finite.
    pub nan_first_cause: Option<String>,
}

/// The kinds of [`NanCauses`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NanCause {
    /// A non-finite IMU sample ([`NanCauses::nan_imu`]).
    Imu,
    /// A non-finite truth state ([`NanCauses::nan_truth`]).
    Truth,
    /// A non-finite controller input ([`NanCauses::nan_control_input`]).
    ControlInput,
    /// A non-finite filter state ([`NanCauses::nan_estimate`]).
    Estimate,
}

impl NanCauses {
    /// Counts one event at `t_s`; `detail` (the non-finite terms) is kept for the first.
    pub fn record(&mut self, cause: NanCause, t_s: f64, detail: impl FnOnce() -> String) {
        let (n, name) = match cause {
            NanCause::Imu => (&mut self.nan_imu, "IMU sample"),
            NanCause::Truth => (&mut self.nan_truth, "truth state"),
            NanCause::ControlInput => (&mut self.nan_control_input, "controller input"),
            NanCause::Estimate => (&mut self.nan_estimate, "estimator state"),
        };
        *n += 1;
        if self.nan_first_t_s.is_none() {
            self.nan_first_t_s = Some(t_s);
            let d = detail();
            self.nan_first_cause = Some(if d.is_empty() {
                name.to_string()
            } else {
                format!("{name}: {d}")
            });
        }
    }

    /// Events of every cause.
    pub fn total(&self) -> u64 {
        self.nan_imu + self.nan_truth + self.nan_control_input + self.nan_estimate
    }
}

/// The names of the non-finite entries of a filter state (`p_x`, ..., `b_az`).
pub(crate) fn non_finite_states(x: &[f64]) -> String {
    x.iter()
        .zip(crate::estimate::imu_bias::STATE_NAMES)
        .filter(|(v, _)| !v.is_finite())
        .map(|(_, n)| n)
        .collect::<Vec<_>>()
        .join(", ")
}

/// [`stats::rms`], NaN for no samples: a metric without data is NaN (stored as null).
fn rms(v: impl Iterator<Item = f64>) -> f64 {
    stats::rms(v).unwrap_or(f64::NAN)
}

/// The metrics of a run from its scenario, log, camera frame count, detections, NaN total
/// and wall time. The consistency figures come from [`add_consistency`]; the ROI, NaN-cause
/// and landing figures are left for the caller.
pub fn compute(
    s: &Scenario,
    log: &[LogRow],
    frames: u64,
    detections: u64,
    nan: u64,
    wall_s: f64,
) -> Metrics {
    let settled: Vec<&LogRow> = log.iter().filter(|r| r.t_s >= s.settle_s).collect();
    let tail = s.tail_s.unwrap_or(5.0);
    let horiz = |r: &LogRow| r.truth_x[est_idx::PX].hypot(r.truth_x[est_idx::PY]);
    let est: Vec<&&LogRow> = settled.iter().filter(|r| r.est_initialized).collect();
    let nees: Vec<f64> = settled
        .iter()
        .map(|r| r.nees)
        .filter(|v| v.is_finite())
        .collect();
    let sat = if log.is_empty() {
        0.0
    } else {
        log.iter().filter(|r| r.saturated).count() as f64 / log.len() as f64
    };
    Metrics {
        scenario: s.name.clone(),
        seed: s.seed,
        duration_s: s.duration_s,
        frames,
        detections,
        detection_rate: if frames == 0 {
            0.0
        } else {
            detections as f64 / frames as f64
        },
        tracking_rms_m: rms(settled.iter().map(|r| horiz(r))),
        tracking_max_m: settled.iter().map(|r| horiz(r)).fold(f64::NAN, f64::max),
        tracking_tail_rms_m: rms(log
            .iter()
            .filter(|r| r.t_s >= s.duration_s - tail)
            .map(horiz)),
        // No height set point during a landing's constant-rate segment (NaN): skipped.
        altitude_rms_m: rms(settled
            .iter()
            .map(|r| -r.truth_x[est_idx::PZ] - r.height_setpoint_m)
            .filter(|e| e.is_finite())),
        heading_rms_rad: rms(settled
            .iter()
            .map(|r| crate::frames::wrap_angle(r.truth_x[est_idx::PSI]))),
        est_pos_rms_m: rms(est.iter().map(|r| {
            (est_idx::PX..=est_idx::PZ)
                .map(|i| (r.est_x[i] - r.truth_x[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        })),
        est_pos_rms_xy_m: rms(est.iter().map(|r| {
            (r.est_x[est_idx::PX] - r.truth_x[est_idx::PX])
                .hypot(r.est_x[est_idx::PY] - r.truth_x[est_idx::PY])
        })),
        est_pos_rms_z_m: rms(est
            .iter()
            .map(|r| r.est_x[est_idx::PZ] - r.truth_x[est_idx::PZ])),
        est_att_rms_rad: rms(est.iter().flat_map(|r| {
            [
                r.est_x[est_idx::PHI] - r.truth_x[est_idx::PHI],
                r.est_x[est_idx::THETA] - r.truth_x[est_idx::THETA],
            ]
        })),
        nees_mean: stats::mean(nees).unwrap_or(f64::NAN),
        state_dim: 0,
        nees_bounds: [f64::NAN; 2],
        nees_fraction_inside: f64::NAN,
        nis_camera_mean: f64::NAN,
        nis_altimeter_mean: f64::NAN,
        altimeter_gated: 0,
        nis_heading_mean: f64::NAN,
        nis_size_mean: f64::NAN,
        nees_by_state: Vec::new(),
        gyro_bias_est: None,
        gyro_bias_true: None,
        accel_bias_est: None,
        accel_bias_true: None,
        nan,
        nan_causes: NanCauses::default(),
        saturation_fraction: sat,
        roi_hit_rate: None,
        wall_s,
        real_time_factor: s.duration_s / wall_s.max(1e-9),
        landing: s
            .landing
            .as_ref()
            .map(|_| super::landing::LandingMetrics::not_run()),
    }
}

/// Fills the consistency figures of `m` from a run's log and consistency record.
pub fn add_consistency(m: &mut Metrics, s: &Scenario, log: &[LogRow], c: &super::Consistency) {
    use crate::estimate::consistency::{finite_mean, BoundCheck};
    m.state_dim = c.state_dim;
    let nees: Vec<f64> = log
        .iter()
        .filter(|r| r.t_s >= s.settle_s)
        .map(|r| r.nees)
        .collect();
    if let Some(b) = BoundCheck::of(&nees, c.state_dim, 1) {
        m.nees_bounds = b.bounds;
        m.nees_fraction_inside = b.fraction_inside;
    }
    m.nis_camera_mean = finite_mean(&c.nis_camera);
    m.nis_altimeter_mean = finite_mean(&c.altimeter.nis);
    m.altimeter_gated = c.altimeter.gated;
    m.nis_heading_mean = finite_mean(&c.nis_heading);
    m.nis_size_mean = finite_mean(&c.nis_size);
    if c.nees_by_state_n > 0 {
        let n = c.nees_by_state_n as f64;
        m.nees_by_state = c.nees_by_state_sum.iter().map(|s| s / n).collect();
    }
    if let Some(b) = c.bias.last() {
        m.gyro_bias_est = Some(b.gyro_est_radps);
        m.gyro_bias_true = Some(b.gyro_true_radps);
        m.accel_bias_est = Some(b.accel_est_mps2);
        m.accel_bias_true = Some(b.accel_true_mps2);
    }
}

/// Monte Carlo NEES: the per-step average over runs of the settled NEES series (runs aligned
/// by step), checked against the `runs`-run bounds.
pub fn nees_over_runs(
    logs: &[Vec<f64>],
    dof: usize,
) -> Option<crate::estimate::consistency::BoundCheck> {
    let avg = crate::estimate::consistency::average_over_runs(logs);
    crate::estimate::consistency::BoundCheck::of(&avg, dof, logs.len())
}

/// The settled NEES series of a run, `(t_s, nees)` for every log row after `settle_s`.
pub fn settled_nees(s: &Scenario, log: &[LogRow]) -> Vec<(f64, f64)> {
    log.iter()
        .filter(|r| r.t_s >= s.settle_s)
        .map(|r| (r.t_s, r.nees))
        .collect()
}

/// The metrics as flat `(column, value)` pairs for a CSV row: arrays become `key_0`,
/// `key_1`, ...; a missing value is empty.
pub fn flat_row(m: &Metrics) -> Vec<(String, String)> {
    let mut out = Vec::new();
    if let Ok(serde_json::Value::Object(map)) = serde_json::to_value(m) {
        for (k, v) in map {
            match v {
                serde_json::Value::Array(a) => {
                    for (i, x) in a.iter().enumerate() {
                        out.push((format!("{k}_{i}"), x.to_string()));
                    }
                }
                serde_json::Value::Null => out.push((k, String::new())),
                serde_json::Value::String(s) => out.push((k, s)),
                other => out.push((k, other.to_string())),
            }
        }
    }
    out
}

/// Mean and 95th percentile (nearest rank) of each numeric metric over Monte Carlo runs.
pub fn summarize(runs: &[Metrics]) -> (serde_json::Value, serde_json::Value) {
    let values: Vec<serde_json::Value> = runs
        .iter()
        .filter_map(|m| serde_json::to_value(m).ok())
        .collect();
    let mut mean = serde_json::Map::new();
    let mut p95 = serde_json::Map::new();
    if let Some(serde_json::Value::Object(first)) = values.first() {
        for key in first.keys() {
            let xs: Vec<f64> = values
                .iter()
                .filter_map(|v| v.get(key).and_then(|x| x.as_f64()))
                .collect();
            if xs.len() != values.len() || key == "seed" {
                continue;
            }
            // JSON numbers are finite (a NaN metric is null, and skipped the key above).
            let xs = stats::Sorted::finite(xs);
            if let (Some(m), Some(p)) = (xs.mean(), xs.percentile(0.95)) {
                mean.insert(key.clone(), serde_json::json!(m));
                p95.insert(key.clone(), serde_json::json!(p));
            }
        }
    }
    (
        serde_json::Value::Object(mean),
        serde_json::Value::Object(p95),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nan_events_are_counted_by_cause_and_the_first_is_named() {
        let mut c = NanCauses::default();
        c.record(NanCause::ControlInput, 2.5, || "eps_s_px".into());
        c.record(NanCause::Estimate, 3.0, || {
            unreachable!("only the first event's detail is built")
        });
        c.record(NanCause::ControlInput, 3.1, String::new);
        assert_eq!((c.nan_control_input, c.nan_estimate, c.total()), (2, 1, 3));
        assert_eq!(c.nan_first_t_s, Some(2.5));
        assert_eq!(
            c.nan_first_cause.as_deref(),
            Some("controller input: eps_s_px")
        );
        assert_eq!(
            non_finite_states(&[0.0, f64::NAN, 1.0, f64::INFINITY]),
            "p_y, v_x"
        );
        // `runs.csv` has one header for every run: the same columns with and without events.
        let s = Scenario::resolve("hover").expect("embedded scenario");
        let mut m = compute(&s, &[], 0, 0, 0, 1.0);
        let keys = |m: &Metrics| flat_row(m).into_iter().map(|(k, _)| k).collect::<Vec<_>>();
        let without = keys(&m);
        m.nan = c.total();
        m.nan_causes = c;
        assert_eq!(keys(&m), without);
        assert!(
            without.iter().any(|k| k == "nan_first_cause"),
            "{without:?}"
        );
    }
}
