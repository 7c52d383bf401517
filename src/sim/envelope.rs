//! The landing envelope of a swept landing batch (`mc land-moving --sweep FILE`, then
//! `mc merge`): landed rate, touchdown error p95 and the failures by cause, per cell of two
//! swept parameters (every other swept parameter pooled in the cell).
//!
//! Consumes the merged [`Table`]; produces an [`Envelope`] and `landing_envelope.png`.

use super::results::{Column, Table, PARAM_PREFIX};
use crate::stats;
use std::collections::BTreeMap;

/// Why a landing run did not land, in the envelope's four classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureCause {
    /// No touchdown: every descent was aborted (the tag lost, or the vehicle drifted past
    /// the abort radius) and the supervisor gave up.
    TagLost,
    /// No touchdown by the end of the run while still trying (settling, descending or
    /// climbing back).
    Timeout,
    /// On the plate, but too fast (descent or horizontal) or too tilted.
    HardTouchdown,
    /// Touched the ground beside the plate, or a foot over its edge.
    MissedPlate,
}

impl FailureCause {
    /// The cause of a run with `outcome` (the `outcome` column) that ended in supervisor
    /// phase `phase` (`landing_phase`); `None` for a landed run.
    pub fn of(outcome: &str, phase: &str) -> Option<Self> {
        if outcome == "landed" {
            None
        } else if outcome.starts_with("no touchdown") {
            Some(if phase == "gave_up" {
                FailureCause::TagLost
            } else {
                FailureCause::Timeout
            })
        } else if outcome.starts_with("touched the ground") || outcome.starts_with("a foot") {
            Some(FailureCause::MissedPlate)
        } else {
            Some(FailureCause::HardTouchdown)
        }
    }

    /// A one-letter mark for the figure.
    pub fn letter(self) -> char {
        match self {
            FailureCause::TagLost => 'L',
            FailureCause::Timeout => 'T',
            FailureCause::HardTouchdown => 'H',
            FailureCause::MissedPlate => 'M',
        }
    }

    /// The name used in JSON and the legend.
    pub fn name(self) -> &'static str {
        match self {
            FailureCause::TagLost => "tag lost",
            FailureCause::Timeout => "timeout",
            FailureCause::HardTouchdown => "hard touchdown",
            FailureCause::MissedPlate => "missed the plate",
        }
    }
}

/// One cell of the envelope.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Cell {
    /// The x parameter's value.
    pub x: f64,
    /// The y parameter's value.
    pub y: f64,
    /// Runs in the cell.
    pub runs: usize,
    /// Runs that landed.
    pub landed: usize,
    /// `landed / runs`.
    pub landed_rate: f64,
    /// Touchdown error p95 over the runs that touched down, m (NaN without one).
    pub touchdown_error_p95_m: f64,
    /// Vertical touchdown speed p95 over the runs that touched down, m/s.
    pub touchdown_vz_p95_mps: f64,
    /// Failures by cause.
    pub failures: BTreeMap<FailureCause, usize>,
}

/// One point of the envelope's edge: a y value and, where the landed rate drops under
/// [`EDGE_LANDED_RATE`] along x, the first such x with that cell's most frequent failure.
pub type EdgePoint = (f64, Option<(f64, Option<FailureCause>)>);

/// The envelope over two swept parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Envelope {
    /// The x parameter.
    pub x_param: String,
    /// The y parameter.
    pub y_param: String,
    /// The x values, ascending.
    pub xs: Vec<f64>,
    /// The y values, ascending.
    pub ys: Vec<f64>,
    /// Cells in `(y, x)` row-major order; a cell without runs has `runs == 0`.
    pub cells: Vec<Cell>,
}

/// Landed rate under which a cell is outside the envelope.
pub const EDGE_LANDED_RATE: f64 = 0.9;

fn f64_col<'a>(t: &'a Table, name: &str) -> Result<&'a Column, String> {
    t.column(name)
        .ok_or_else(|| format!("the table has no `{name}` column"))
}

fn str_at(c: &Column, i: usize) -> &str {
    match c {
        Column::Str(v) => v[i].as_deref().unwrap_or(""),
        _ => "",
    }
}

impl Envelope {
    /// The envelope of a landing table over parameters `x` and `y` (names without the
    /// `param.` prefix); fails, saying why, when the table is not a swept landing batch.
    pub fn of(t: &Table, x: &str, y: &str) -> Result<Self, String> {
        let xc = f64_col(t, &format!("{PARAM_PREFIX}{x}"))?;
        let yc = f64_col(t, &format!("{PARAM_PREFIX}{y}"))?;
        let landed = f64_col(t, "landed")?;
        let outcome = f64_col(t, "outcome")?;
        let phase = f64_col(t, "landing_phase")?;
        let err = f64_col(t, "touchdown_error_m")?;
        let vz = f64_col(t, "touchdown_vz_mps")?;
        let uniq = |c: &Column| {
            let mut v: Vec<f64> = (0..t.rows()).filter_map(|i| c.f64_at(i)).collect();
            v.sort_by(f64::total_cmp);
            v.dedup();
            v
        };
        let (xs, ys) = (uniq(xc), uniq(yc));
        if xs.is_empty() || ys.is_empty() {
            return Err(format!("no run has values of both `{x}` and `{y}`"));
        }
        let mut cells: Vec<Cell> = ys
            .iter()
            .flat_map(|&yv| {
                xs.iter().map(move |&xv| Cell {
                    x: xv,
                    y: yv,
                    runs: 0,
                    landed: 0,
                    landed_rate: f64::NAN,
                    touchdown_error_p95_m: f64::NAN,
                    touchdown_vz_p95_mps: f64::NAN,
                    failures: BTreeMap::new(),
                })
            })
            .collect();
        let mut samples: Vec<(Vec<f64>, Vec<f64>)> = vec![(vec![], vec![]); cells.len()];
        for i in 0..t.rows() {
            let (Some(xv), Some(yv)) = (xc.f64_at(i), yc.f64_at(i)) else {
                continue;
            };
            let (Ok(ix), Ok(iy)) = (
                xs.binary_search_by(|v| v.total_cmp(&xv)),
                ys.binary_search_by(|v| v.total_cmp(&yv)),
            ) else {
                continue;
            };
            let k = iy * xs.len() + ix;
            let c = &mut cells[k];
            c.runs += 1;
            let ok = matches!(landed, Column::Bool(v) if v[i] == Some(true));
            c.landed += usize::from(ok);
            if let Some(cause) = FailureCause::of(str_at(outcome, i), str_at(phase, i)) {
                *c.failures.entry(cause).or_default() += 1;
            }
            samples[k].0.extend(err.f64_at(i).filter(|v| v.is_finite()));
            samples[k].1.extend(vz.f64_at(i).filter(|v| v.is_finite()));
        }
        for (c, (e, v)) in cells.iter_mut().zip(samples) {
            if c.runs > 0 {
                c.landed_rate = c.landed as f64 / c.runs as f64;
            }
            let p95 = |s: Vec<f64>| {
                stats::Sorted::finite(s)
                    .percentile(0.95)
                    .unwrap_or(f64::NAN)
            };
            c.touchdown_error_p95_m = p95(e);
            c.touchdown_vz_p95_mps = p95(v);
        }
        Ok(Self {
            x_param: x.into(),
            y_param: y.into(),
            xs,
            ys,
            cells,
        })
    }

    /// For each y value, the smallest x whose landed rate is under [`EDGE_LANDED_RATE`],
    /// with that cell's most frequent failure cause.
    pub fn edge_along_x(&self) -> Vec<EdgePoint> {
        self.ys
            .iter()
            .enumerate()
            .map(|(iy, &y)| {
                let row = &self.cells[iy * self.xs.len()..(iy + 1) * self.xs.len()];
                let edge = row
                    .iter()
                    .find(|c| c.runs > 0 && c.landed_rate < EDGE_LANDED_RATE)
                    .map(|c| {
                        let cause = c.failures.iter().max_by_key(|(_, n)| **n).map(|(k, _)| *k);
                        (c.x, cause)
                    });
                (y, edge)
            })
            .collect()
    }

    /// Draws the two heat maps (landed rate; touchdown error p95) to `path`.
    pub fn draw(&self, path: &std::path::Path, title: &str) -> Result<(), crate::plot::PlotError> {
        let cells: Vec<crate::plot::HeatCell> = self
            .cells
            .iter()
            .map(|c| {
                let marks: String = c
                    .failures
                    .iter()
                    .map(|(k, n)| format!("{}{n}", k.letter()))
                    .collect::<Vec<_>>()
                    .join(" ");
                crate::plot::HeatCell {
                    values: [c.landed_rate, c.touchdown_error_p95_m * 100.0],
                    label: marks,
                }
            })
            .collect();
        let legend = [
            FailureCause::TagLost,
            FailureCause::Timeout,
            FailureCause::HardTouchdown,
            FailureCause::MissedPlate,
        ]
        .iter()
        .map(|c| format!("{} {}", c.letter(), c.name()))
        .collect::<Vec<_>>()
        .join(", ");
        crate::plot::heat_maps(
            path,
            &format!("{title} (failures: {legend})"),
            (&self.x_param, &self.xs),
            (&self.y_param, &self.ys),
            &cells,
            [
                ("landed rate", 0.0, 1.0),
                ("touchdown error p95, cm", 0.0, 10.0),
            ],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outcomes_map_to_the_four_causes() {
        assert_eq!(FailureCause::of("landed", "final"), None);
        assert_eq!(
            FailureCause::of(
                "no touchdown by 40.0 s (supervisor gave_up, 3 attempts)",
                "gave_up"
            ),
            Some(FailureCause::TagLost)
        );
        assert_eq!(
            FailureCause::of(
                "no touchdown by 40.0 s (supervisor settle, 0 attempts)",
                "settle"
            ),
            Some(FailureCause::Timeout)
        );
        assert_eq!(
            FailureCause::of("a foot over the plate's edge", "final"),
            Some(FailureCause::MissedPlate)
        );
        assert_eq!(
            FailureCause::of("touched the ground beside the plate", "final"),
            Some(FailureCause::MissedPlate)
        );
        assert_eq!(
            FailureCause::of("descent speed 0.600 m/s above the limit 0.5 m/s", "final"),
            Some(FailureCause::HardTouchdown)
        );
    }
}
