//! Landing runs: the touchdown check after every integration step, and the landing report.
//!
//! Consumes the scenario's [`LandingSetup`], the truth after each integration step, the
//! supervisor's phase and attempts and the estimator's re-initialisation count; produces the
//! touchdown (which ends the run, [`LandingRun::check`]), the per-run [`LandingMetrics`]
//! (`sim --json` keys, Parquet columns of `mc`), their aggregate over runs
//! ([`LandingSummary`]) and the landing figures (`touchdown.png`, `descent.png`). The
//! supervisor itself runs in the command stage ([`crate::control::VisionController`]).

use super::LogRow;
use crate::control::landing::Phase;
use crate::dynamics::contact::{self, Plate, Surface, Touchdown};
use crate::dynamics::{QuadState, RobotState};
use crate::plot::{self, Panel, Series, COLORS};
use crate::scenario::LandingSetup;
use crate::stats::Sorted;
use serde::Serialize;
use std::path::Path;

/// The landing side of a run: geometry, the touchdown once it happened, the phase history.
#[derive(Debug, Clone)]
pub struct LandingRun {
    setup: LandingSetup,
    plate: Plate,
    touchdown: Option<Touchdown>,
    /// `(t_s, phase)` at the start and at every change.
    phases: Vec<(f64, Phase)>,
}

impl LandingRun {
    /// A landing on `plate` with the scenario's gear and touchdown limits, before contact.
    pub fn new(setup: LandingSetup, plate: Plate) -> Self {
        Self {
            setup,
            plate,
            touchdown: None,
            phases: Vec::new(),
        }
    }

    /// Checks for first contact at `t_s` (after the integration step that reached it);
    /// returns true once the feet have touched (the run ends there).
    pub fn check(&mut self, t_s: f64, quad: &QuadState, robot: &RobotState) -> bool {
        if self.touchdown.is_none() {
            self.touchdown = contact::contact(t_s, quad, robot, &self.setup.gear, &self.plate);
        }
        self.touchdown.is_some()
    }

    /// The first contact, once it happened.
    pub fn touchdown(&self) -> Option<&Touchdown> {
        self.touchdown.as_ref()
    }

    /// Records the supervisor's phase at `t_s` (kept only when it changes).
    pub(crate) fn note_phase(&mut self, t_s: f64, phase: Phase) {
        if self.phases.last().is_none_or(|p| p.1 != phase) {
            self.phases.push((t_s, phase));
        }
    }

    /// The supervisor's phases, `(t_s, phase)` at the start and at every change.
    pub fn phases(&self) -> &[(f64, Phase)] {
        &self.phases
    }

    /// The plate the run lands on.
    pub fn plate(&self) -> Plate {
        self.plate
    }

    /// The run's landing figures; `end_s` is the simulated time the run stopped at.
    pub fn report(&self, attempts: u32, ekf_reinits: u64, end_s: f64) -> LandingMetrics {
        let phase = self.phases.last().map(|p| p.1).unwrap_or(Phase::Settle);
        let Some(td) = &self.touchdown else {
            return LandingMetrics {
                outcome: format!(
                    "no touchdown by {end_s:.1} s (supervisor {}, {attempts} attempts)",
                    phase_name(phase)
                ),
                attempts: attempts as u64,
                ekf_reinits,
                landing_phase: phase_name(phase).into(),
                ..LandingMetrics::not_run()
            };
        };
        let lim = &self.setup.touchdown;
        let landed = td.landed(lim);
        let outcome = if landed {
            "landed".to_string()
        } else if td.surface == Surface::Ground {
            "touched the ground beside the plate".to_string()
        } else if !td.all_feet_on_plate {
            "a foot over the plate's edge".to_string()
        } else if td.vz_rel_mps > lim.max_vz_mps {
            format!(
                "descent speed {:.3} m/s above the limit {} m/s",
                td.vz_rel_mps, lim.max_vz_mps
            )
        } else if td.vh_rel_mps > lim.max_vh_mps {
            format!(
                "horizontal speed {:.3} m/s above the limit {} m/s",
                td.vh_rel_mps, lim.max_vh_mps
            )
        } else {
            format!(
                "tilt (roll {:.3}, pitch {:.3} rad) above the limit {} rad",
                td.roll_rad, td.pitch_rad, lim.max_tilt_rad
            )
        };
        LandingMetrics {
            landed,
            outcome,
            attempts: attempts as u64,
            touchdown_surface: match td.surface {
                Surface::Plate => "plate",
                Surface::Ground => "ground",
            }
            .into(),
            touchdown_error_m: td.error_m,
            touchdown_forward_m: td.offset_robot_m[0],
            touchdown_right_m: td.offset_robot_m[1],
            touchdown_vz_mps: td.vz_rel_mps,
            touchdown_vh_mps: td.vh_rel_mps,
            touchdown_roll_rad: td.roll_rad,
            touchdown_pitch_rad: td.pitch_rad,
            time_to_land_s: td.t_s,
            descent_time_s: self
                .phases
                .iter()
                .rev()
                .find(|p| p.1 == Phase::Descend)
                .map_or(f64::NAN, |p| td.t_s - p.0),
            ekf_reinits,
            landing_phase: phase_name(phase).into(),
        }
    }
}

fn phase_name(p: Phase) -> &'static str {
    match p {
        Phase::Settle => "settle",
        Phase::Descend => "descend",
        Phase::Final => "final",
        Phase::Climb => "climb",
        Phase::GaveUp => "gave_up",
    }
}

/// A landing run's figures (flattened into [`super::Metrics`], so `sim --json` and the
/// Parquet rows of `mc` carry them). Touchdown figures are NaN (JSON null) without a
/// touchdown; `outcome` says why a run did not land.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LandingMetrics {
    /// Touched the plate with every foot, within the `[landing.touchdown]` limits.
    pub landed: bool,
    /// `landed`, or why not.
    pub outcome: String,
    /// Descents started (aborted ones included).
    pub attempts: u64,
    /// `plate`, `ground`, or `none`.
    pub touchdown_surface: String,
    /// Horizontal distance of the centre of mass from the plate centre at contact, m.
    pub touchdown_error_m: f64,
    /// The same offset in the robot's frame, m.
    pub touchdown_forward_m: f64,
    /// Offset to the robot's right at contact, m.
    pub touchdown_right_m: f64,
    /// Descent and horizontal speed relative to the touched surface, m/s.
    pub touchdown_vz_mps: f64,
    /// Horizontal speed relative to the touched surface at contact, m/s.
    pub touchdown_vh_mps: f64,
    /// Roll at contact, rad.
    pub touchdown_roll_rad: f64,
    /// Pitch at contact, rad.
    pub touchdown_pitch_rad: f64,
    /// Time of contact from the start of the run, s.
    pub time_to_land_s: f64,
    /// Time of contact from the start of the last descent, s.
    pub descent_time_s: f64,
    /// Re-initialisations of the filter (reacquisitions and forced re-initialisations).
    pub ekf_reinits: u64,
    /// The supervisor's phase at the end of the run.
    pub landing_phase: String,
}

impl LandingMetrics {
    /// Before a run (also the typed template of the Parquet schema).
    pub(crate) fn not_run() -> Self {
        Self {
            landed: false,
            outcome: "not run".into(),
            attempts: 0,
            touchdown_surface: "none".into(),
            touchdown_error_m: f64::NAN,
            touchdown_forward_m: f64::NAN,
            touchdown_right_m: f64::NAN,
            touchdown_vz_mps: f64::NAN,
            touchdown_vh_mps: f64::NAN,
            touchdown_roll_rad: f64::NAN,
            touchdown_pitch_rad: f64::NAN,
            time_to_land_s: f64::NAN,
            descent_time_s: f64::NAN,
            ekf_reinits: 0,
            landing_phase: "settle".into(),
        }
    }
}

/// The landing envelope over runs (`sim --runs N` on a landing scenario). Percentiles are
/// nearest-rank over the runs that touched down (`touchdowns` of them); a run that never
/// touched down counts as not landed.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LandingSummary {
    /// Landing runs summarised.
    pub runs: usize,
    /// Runs that landed.
    pub landed: usize,
    /// `landed / runs`.
    pub landed_rate: f64,
    /// Runs that touched down (landed or not).
    pub touchdowns: usize,
    /// Median touchdown error (centre of mass from the plate centre), m.
    pub touchdown_error_p50_m: f64,
    /// 95th percentile touchdown error, m.
    pub touchdown_error_p95_m: f64,
    /// Largest touchdown error, m.
    pub touchdown_error_max_m: f64,
    /// 95th percentile descent speed at contact, m/s.
    pub touchdown_vz_p95_mps: f64,
    /// Largest descent speed at contact, m/s.
    pub touchdown_vz_max_mps: f64,
    /// 95th percentile horizontal speed at contact, m/s.
    pub touchdown_vh_p95_mps: f64,
    /// Median time of contact from the start of the run, s.
    pub time_to_land_p50_s: f64,
    /// Most descents any run started.
    pub attempts_max: u64,
    /// Runs with at least one filter re-initialisation.
    pub runs_with_reinit: usize,
    /// Distinct outcomes of the runs that did not land, with their counts.
    pub failures: Vec<(String, usize)>,
}

impl LandingSummary {
    /// `None` when no run is a landing run.
    pub fn of<'a>(runs: impl IntoIterator<Item = &'a LandingMetrics>) -> Option<Self> {
        let runs: Vec<&LandingMetrics> = runs.into_iter().collect();
        if runs.is_empty() {
            return None;
        }
        // A run without touchdown has NaN touchdown figures: left out of the percentiles.
        let col = |f: fn(&LandingMetrics) -> f64| Sorted::finite(runs.iter().map(|m| f(m)));
        // NaN when no run touched down (the summary's `touchdowns` is 0 then).
        let pct = |s: &Sorted, q: f64| s.percentile(q).unwrap_or(f64::NAN);
        let err = col(|m| m.touchdown_error_m);
        let vz = col(|m| m.touchdown_vz_mps);
        let landed = runs.iter().filter(|m| m.landed).count();
        let mut failures: Vec<(String, usize)> = Vec::new();
        for m in runs.iter().filter(|m| !m.landed) {
            // Speeds and tilts differ run by run: group by the outcome's words before numbers.
            let key: String = m
                .outcome
                .split(|c: char| c.is_ascii_digit())
                .next()
                .unwrap_or("")
                .trim()
                .to_string();
            match failures.iter_mut().find(|f| f.0 == key) {
                Some(f) => f.1 += 1,
                None => failures.push((key, 1)),
            }
        }
        Some(Self {
            runs: runs.len(),
            landed,
            landed_rate: landed as f64 / runs.len() as f64,
            touchdowns: err.len(),
            touchdown_error_p50_m: pct(&err, 0.5),
            touchdown_error_p95_m: pct(&err, 0.95),
            touchdown_error_max_m: pct(&err, 1.0),
            touchdown_vz_p95_mps: pct(&vz, 0.95),
            touchdown_vz_max_mps: pct(&vz, 1.0),
            touchdown_vh_p95_mps: pct(&col(|m| m.touchdown_vh_mps), 0.95),
            time_to_land_p50_s: pct(&col(|m| m.time_to_land_s), 0.5),
            attempts_max: runs.iter().map(|m| m.attempts).max().unwrap_or(0),
            runs_with_reinit: runs.iter().filter(|m| m.ekf_reinits > 0).count(),
            failures,
        })
    }

    /// Two lines for a person.
    pub fn text(&self) -> String {
        let mut s = format!(
            "  landing: {}/{} landed ({:.0} %); touchdown error p50 {:.3} m, p95 {:.3} m, max \
             {:.3} m; descent speed at contact p95 {:.3} m/s (max {:.3}); horizontal p95 {:.3} \
             m/s\n",
            self.landed,
            self.runs,
            100.0 * self.landed_rate,
            self.touchdown_error_p50_m,
            self.touchdown_error_p95_m,
            self.touchdown_error_max_m,
            self.touchdown_vz_p95_mps,
            self.touchdown_vz_max_mps,
            self.touchdown_vh_p95_mps,
        );
        s += &format!(
            "           time to land p50 {:.1} s, at most {} attempts, {} runs with a filter \
             re-initialisation\n",
            self.time_to_land_p50_s, self.attempts_max, self.runs_with_reinit
        );
        for (why, n) in &self.failures {
            s += &format!("           not landed: {n} x {why}\n");
        }
        s
    }
}

/// One run's landing outcome as a summary line.
pub(crate) fn summary_line(m: &LandingMetrics) -> String {
    if m.touchdown_error_m.is_finite() {
        format!(
            "  landing: {} after {:.2} s, {} attempt(s): on the {}, error {:.3} m (forward \
             {:+.3}, right {:+.3}), vz {:.3} m/s, vh {:.3} m/s, roll {:+.2} deg, pitch {:+.2} \
             deg; {} filter re-initialisations\n",
            m.outcome,
            m.time_to_land_s,
            m.attempts,
            m.touchdown_surface,
            m.touchdown_error_m,
            m.touchdown_forward_m,
            m.touchdown_right_m,
            m.touchdown_vz_mps,
            m.touchdown_vh_mps,
            m.touchdown_roll_rad.to_degrees(),
            m.touchdown_pitch_rad.to_degrees(),
            m.ekf_reinits
        )
    } else {
        format!(
            "  landing: not landed: {}; {} filter re-initialisations\n",
            m.outcome, m.ekf_reinits
        )
    }
}

/// `touchdown.png`: touchdown points in the robot's frame (forward up, right right) on the
/// plate outline, with the landing gear's footprint around the plate centre.
pub fn write_touchdown_plot(
    path: &Path,
    title: &str,
    plate: &Plate,
    gear_half_span_m: f64,
    runs: &[&LandingMetrics],
) -> Result<(), plot::PlotError> {
    let square = |h: f64| vec![(-h, -h), (-h, h), (h, h), (h, -h), (-h, -h)];
    let lines = [
        Series {
            name: "plate",
            points: square(0.5 * plate.size_m),
            color: COLORS[1],
        },
        Series {
            name: "feet at zero error",
            points: square(gear_half_span_m),
            color: COLORS[2],
        },
    ];
    let (landed, not): (Vec<&&LandingMetrics>, Vec<&&LandingMetrics>) =
        runs.iter().partition(|m| m.landed);
    let pts = |v: &[&&LandingMetrics]| -> Vec<(f64, f64)> {
        v.iter()
            .filter(|m| m.touchdown_error_m.is_finite())
            .map(|m| (m.touchdown_right_m, m.touchdown_forward_m))
            .collect()
    };
    let points = [
        Series {
            name: "landed",
            points: pts(&landed),
            color: COLORS[0],
        },
        Series {
            name: "not landed",
            points: pts(&not),
            color: COLORS[3],
        },
    ];
    plot::xy_points(
        path,
        title,
        "right of the plate centre [m]",
        "forward of the plate centre [m]",
        &lines,
        &points,
    )
}

/// `descent.png`: height above the tag (truth, estimate, set point) and the tag's size in
/// pixels against time, the supervisor's phases in the title.
pub(crate) fn write_descent_plot(
    path: &Path,
    name: &str,
    log: &[LogRow],
    phases: &[(f64, Phase)],
) -> Result<(), plot::PlotError> {
    let s = |n: &'static str, c: usize, f: fn(&LogRow) -> f64| Series {
        name: n,
        points: log.iter().map(|r| (r.t_s, f(r))).collect(),
        color: COLORS[c],
    };
    let phase_text: Vec<String> = phases
        .iter()
        .map(|(t, p)| format!("{} from {t:.1} s", phase_name(*p)))
        .collect();
    plot::panels(
        path,
        &format!("{name}: descent (phases: {})", phase_text.join(", ")),
        "t [s]",
        &[
            Panel {
                y_label: "height above the tag [m]",
                series: vec![
                    s("truth", 1, |r| -r.truth_x[2]),
                    s("estimate", 0, |r| {
                        if r.est_initialized {
                            -r.est_x[2]
                        } else {
                            f64::NAN
                        }
                    }),
                    s("set point", 2, |r| r.height_setpoint_m),
                ],
                bands: vec![],
            },
            Panel {
                y_label: "tag size [px]",
                series: vec![s("eps_s measured", 0, |r| r.meas[2])],
                bands: vec![],
            },
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(landed: bool, err: f64, vz: f64) -> LandingMetrics {
        LandingMetrics {
            landed,
            outcome: if landed {
                "landed".into()
            } else {
                format!("descent speed {vz} m/s above the limit 0.5 m/s")
            },
            touchdown_error_m: err,
            touchdown_vz_mps: vz,
            touchdown_vh_mps: 0.0,
            time_to_land_s: 10.0,
            attempts: 1,
            ..LandingMetrics::not_run()
        }
    }

    #[test]
    fn summary_rates_and_percentiles() {
        let mut runs: Vec<LandingMetrics> =
            (1..=19).map(|i| run(true, 0.001 * i as f64, 0.2)).collect();
        runs.push(run(false, 0.1, 0.7));
        let s = LandingSummary::of(&runs).expect("landing runs");
        assert_eq!((s.runs, s.landed, s.touchdowns), (20, 19, 20));
        assert!((s.landed_rate - 0.95).abs() < 1e-12);
        // Nearest rank of 20: p50 is the 10th smallest, p95 the 19th.
        assert!((s.touchdown_error_p50_m - 0.010).abs() < 1e-12);
        assert!((s.touchdown_error_p95_m - 0.019).abs() < 1e-12);
        assert!((s.touchdown_error_max_m - 0.1).abs() < 1e-12);
        assert_eq!(s.failures, vec![("descent speed".to_string(), 1)]);
        // A run without touchdown: not landed, and not in the percentiles.
        let none = LandingMetrics::not_run();
        let s = LandingSummary::of([&runs[0], &none]).expect("landing runs");
        assert_eq!((s.landed, s.touchdowns), (1, 1));
        assert!((s.touchdown_error_p95_m - 0.001).abs() < 1e-12);
        assert!(LandingSummary::of(std::iter::empty()).is_none());
    }
}
