//! [`EvalMcap`], `eval --mcap`: the frames and detections as they are decoded, then the
//! estimate, the truth, the NIS and `/tf` of the result on the recording's clock.

use super::json::{write_estimate, write_truth, Field};
use super::messages::Poses;
use super::{McapRun, VizError};
use crate::camera::Camera;
use crate::sim::FrameReport;
use image::GrayImage;
use std::path::PathBuf;

/// Writes an evaluation (`eval --mcap`; nothing when `run` is `None`): the frames and
/// detections as they are decoded, then [`EvalMcap::finish`] adds the estimate, the truth,
/// the NIS and `/tf` on the recording's clock.
pub struct EvalMcap {
    /// The run file (`None`: no `--mcap`, nothing is written).
    pub run: Option<McapRun>,
    /// The sequence under evaluation (its camera, ground truth and target), from `start`.
    seq: Option<crate::dataset::Sequence>,
    camera: Option<Camera>,
}

impl EvalMcap {
    /// An evaluation writer into `run` (nothing when `None`).
    pub fn new(run: Option<McapRun>) -> Self {
        Self {
            run,
            seq: None,
            camera: None,
        }
    }

    /// Writes the result's streams and closes the file; `None` without `--mcap`.
    pub fn finish(
        mut self,
        r: &crate::dataset::eval::EvalResult,
    ) -> Result<Option<PathBuf>, VizError> {
        let Some(mut run) = self.run.take() else {
            return Ok(None);
        };
        for s in &r.samples {
            write_estimate(&mut run, s.t_ns, &s.est_x, &s.est_sigma, &[]);
            if let Some(t) = &s.truth_x {
                write_truth(&mut run, s.t_ns, t, &[]);
            }
            run.write_json(
                "/nis",
                "tagloop.Nis",
                s.t_ns,
                &[("nees_9dof", Field::Num(s.nees.unwrap_or(f64::NAN)))],
            );
            if let (Some(seq), Some(cam)) = (&self.seq, &self.camera) {
                let gt = seq.ground_truth_at(s.t_ns);
                let tg = seq.target_at(s.t_ns);
                if let (Some(gt), Some(tg)) = (gt, tg) {
                    let e = gt.euler_rad();
                    let pose = Poses {
                        quad_ned_m: gt.position_m,
                        quad_euler_rad: e,
                        tag_ned_m: tg.position_ned_m,
                        robot_heading_rad: tg.psi_rad,
                        est_x: s.est_x,
                        est_initialized: true,
                    };
                    run.write("/tf", s.t_ns, &pose.transforms(s.t_ns, cam));
                }
            }
        }
        for i in &r.innovations {
            run.write_json(
                "/camera/nis",
                "tagloop.CameraNis",
                i.t_ns,
                &[
                    (
                        "center_nis_2dof",
                        Field::Num(i.center_nis.unwrap_or(f64::NAN)),
                    ),
                    (
                        "camera_nis",
                        Field::Num(i.camera_nis.map(|c| c.0).unwrap_or(f64::NAN)),
                    ),
                    (
                        "camera_nis_dof",
                        Field::Num(i.camera_nis.map(|c| c.1 as f64).unwrap_or(f64::NAN)),
                    ),
                ],
            );
        }
        run.finish().map(Some)
    }
}

impl crate::dataset::eval::EvalObserver for EvalMcap {
    fn start(&mut self, seq: &crate::dataset::Sequence) {
        if self.run.is_some() {
            self.camera = Some(seq.camera.camera());
            self.seq = Some(seq.clone());
        }
    }
    fn frame(&mut self, t_ns: u64, image: &GrayImage, r: &FrameReport<'_>) {
        if let (Some(run), Some(cam)) = (self.run.as_mut(), self.camera.as_ref()) {
            run.camera_frame(t_ns, image, cam);
            run.detections(t_ns, r, cam);
        }
    }
}
