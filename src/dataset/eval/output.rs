//! What `eval` writes beside its report: the estimated and true relative trajectories in TUM
//! format (for evo and other trajectory tools) and the estimate and innovation plots.

use super::{EvalError, EvalResult, Sample};
use crate::dataset::format::s_from_ns;
use crate::dataset::tum::{write_tum, RelativePose, TumPose};
use crate::dataset::DatasetError;
use crate::estimate::{PHI, PSI, PX, PY, PZ, THETA};
use crate::plot::{self, Band, Panel, Series, COLORS};
use serde::Serialize;
use std::path::{Path, PathBuf};

fn pose(t_ns: u64, x: &[f64; 9]) -> TumPose {
    RelativePose {
        t_ns,
        p_m: [x[PX], x[PY], x[PZ]],
        phi_rad: x[PHI],
        theta_rad: x[THETA],
        psi_rel_rad: x[PSI],
    }
    .to_tum()
}

/// Files written by [`write_outputs`].
#[derive(Debug, Clone, Serialize)]
pub struct OutputFiles {
    /// The estimated relative trajectory (TUM format).
    pub est_tum: PathBuf,
    /// Absent without ground truth.
    pub gt_tum: Option<PathBuf>,
    /// The plots written (`estimate.png`, `nis.png`).
    pub plots: Vec<PathBuf>,
}

/// Writes `est.tum`, `gt.tum` (the scored samples; with no ground truth, `est.tum` holds
/// every estimate and no `gt.tum` is written), `estimate.png` (estimate with 3-sigma band
/// vs truth) and `innovations.png` (camera NIS) into `dir`.
pub fn write_outputs(r: &EvalResult, dir: &Path) -> Result<OutputFiles, EvalError> {
    std::fs::create_dir_all(dir).map_err(|source| DatasetError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let with_truth: Vec<&Sample> = r.samples.iter().filter(|s| s.truth_x.is_some()).collect();
    let est_tum = dir.join("est.tum");
    let mut gt_tum = None;
    if with_truth.is_empty() {
        let est: Vec<TumPose> = r.samples.iter().map(|s| pose(s.t_ns, &s.est_x)).collect();
        write_tum(&est_tum, &est)?;
    } else {
        let est: Vec<TumPose> = with_truth.iter().map(|s| pose(s.t_ns, &s.est_x)).collect();
        let gt: Vec<TumPose> = with_truth
            .iter()
            .filter_map(|s| s.truth_x.map(|t| pose(s.t_ns, &t)))
            .collect();
        write_tum(&est_tum, &est)?;
        let p = dir.join("gt.tum");
        write_tum(&p, &gt)?;
        gt_tum = Some(p);
    }

    let t0 = r.samples.first().map(|s| s.t_ns).unwrap_or(0);
    let ts = |t_ns: u64| s_from_ns(t_ns.saturating_sub(t0));
    const LABELS: [&str; 9] = [
        "p_x [m]",
        "p_y [m]",
        "p_z [m]",
        "v_x [m/s]",
        "v_y [m/s]",
        "v_z [m/s]",
        "phi [rad]",
        "theta [rad]",
        "psi_rel [rad]",
    ];
    let panels: Vec<Panel> = [0usize, 1, 2, 6, 7, 8]
        .iter()
        .map(|&k| Panel {
            y_label: LABELS[k],
            series: vec![
                Series {
                    name: "estimate",
                    points: r.samples.iter().map(|s| (ts(s.t_ns), s.est_x[k])).collect(),
                    color: COLORS[0],
                },
                Series {
                    name: "truth",
                    points: r
                        .samples
                        .iter()
                        .filter_map(|s| s.truth_x.map(|t| (ts(s.t_ns), t[k])))
                        .collect(),
                    color: COLORS[1],
                },
            ],
            bands: vec![Band {
                points: r
                    .samples
                    .iter()
                    .map(|s| {
                        let (x, sd) = (s.est_x[k], 3.0 * s.est_sigma[k]);
                        (ts(s.t_ns), x - sd, x + sd)
                    })
                    .collect(),
                color: COLORS[0],
            }],
        })
        .collect();
    let est_png = dir.join("estimate.png");
    plot::panels(
        &est_png,
        "EKF estimate (+-3 sigma) vs truth, relative to the tag",
        "t [s]",
        &panels,
    )?;
    let nis_png = dir.join("innovations.png");
    let center: Vec<(f64, f64)> = r
        .innovations
        .iter()
        .filter_map(|i| i.center_nis.map(|n| (ts(i.t_ns), n)))
        .collect();
    let joint: Vec<(f64, f64)> = r
        .innovations
        .iter()
        .filter_map(|i| i.camera_nis.map(|(n, _)| (ts(i.t_ns), n)))
        .collect();
    let nees: Vec<(f64, f64)> = r
        .samples
        .iter()
        .filter_map(|s| s.nees.map(|n| (ts(s.t_ns), n)))
        .collect();
    plot::panels(
        &nis_png,
        "Camera innovations (NIS) and NEES",
        "t [s]",
        &[
            Panel {
                y_label: "centre NIS (2 dof)",
                series: vec![Series {
                    name: "centre NIS",
                    points: center,
                    color: COLORS[0],
                }],
                bands: vec![],
            },
            Panel {
                y_label: "camera NIS (all parts)",
                series: vec![Series {
                    name: "camera NIS",
                    points: joint,
                    color: COLORS[2],
                }],
                bands: vec![],
            },
            Panel {
                y_label: "NEES (9 dof)",
                series: vec![Series {
                    name: "NEES",
                    points: nees,
                    color: COLORS[3],
                }],
                bands: vec![],
            },
        ],
    )?;
    Ok(OutputFiles {
        est_tum,
        gt_tum,
        plots: vec![est_png, nis_png],
    })
}
