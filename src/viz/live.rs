//! [`LiveMcap`], `live --mcap`: every frame of a live run as it is processed, on the host's
//! `CLOCK_MONOTONIC` (each message's log time is its frame's capture time).
//!
//! The topics are the sim's where the live run has the same thing (`/camera/image`: frames in
//! full, as grabbed, at the image rate; `/camera/calibration` with the first and on a change;
//! `/camera/detections` of every frame; `/estimate/state` with `valid`, `initialized` and
//! `stale`); the live run's output is `/landing_target` (the
//! `LANDING_TARGET` composed for each frame with the tag detected) and its per-stage latency
//! `/latency`. No `/tf` or `/truth/state`: a live run has no truth.

use super::json::{write_estimate, Field};
use super::sim::Cadence;
use super::{McapRun, VizError};
use crate::live::LiveFrame;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// What `/camera/image` shows in a live run (its channel's `tagloop.view`).
const LIVE_VIEW: &str = "full: camera frames as grabbed, in gray";

/// Writes a live run into an MCAP file; [`LiveMcap::finish`] closes it (renamed into place).
pub struct LiveMcap {
    run: McapRun,
    frames: u64,
    images: u64,
    /// When a frame goes to `/camera/image`.
    cadence: Cadence,
}

impl LiveMcap {
    /// A live run's writer into `run`, with the run's configuration `meta` as the `tagloop`
    /// metadata record; frames go to `/camera/image` at `image_rate_hz` of capture time
    /// (`None`: every frame; [`super::sim::FrameOptions::image_rate_hz`]).
    pub fn new(
        mut run: McapRun,
        mut meta: BTreeMap<String, String>,
        image_rate_hz: Option<f64>,
    ) -> Self {
        run.topic_metadata(
            "/camera/image",
            BTreeMap::from([("tagloop.view".to_string(), LIVE_VIEW.to_string())]),
        );
        meta.insert("mcap_frames".into(), "full".into());
        meta.insert(
            "mcap_image_rate_hz".into(),
            image_rate_hz.map_or("every frame".into(), |r| format!("{r:?}")),
        );
        run.metadata("tagloop", meta);
        Self {
            run,
            frames: 0,
            images: 0,
            cadence: Cadence::rate(image_rate_hz),
        }
    }

    /// One frame's messages, stamped with its capture time.
    pub fn frame(&mut self, f: &LiveFrame<'_>) {
        let line = f.line;
        let t = line.t_capture_ns;
        let run = &mut self.run;
        if self.cadence.due(t as f64 * 1e-9) {
            run.camera_frame(t, f.image, f.camera);
            self.images += 1;
        }
        run.detections(t, &f.report, f.camera);
        write_estimate(
            run,
            t,
            &f.est_x,
            &f.est_sigma,
            &[
                ("valid", Field::Bool(line.estimate.is_some_and(|e| e.valid))),
                ("initialized", Field::Bool(f.initialized)),
                ("stale", Field::Bool(line.estimate.is_some_and(|e| e.stale))),
            ],
        );
        if let Some(m) = &line.landing_target {
            run.write_json(
                "/landing_target",
                "tagloop.LandingTarget",
                t,
                &[
                    ("time_usec", Field::Num(m.time_usec as f64)),
                    ("target_num", Field::Num(f64::from(m.target_num))),
                    ("frame", Field::Num(f64::from(m.frame))),
                    ("angle_x_rad", Field::Num(f64::from(m.angle_x))),
                    ("angle_y_rad", Field::Num(f64::from(m.angle_y))),
                    ("distance_m", Field::Num(f64::from(m.distance))),
                    ("size_x_rad", Field::Num(f64::from(m.size_x))),
                    ("size_y_rad", Field::Num(f64::from(m.size_y))),
                    ("x_m", Field::Num(f64::from(m.x))),
                    ("y_m", Field::Num(f64::from(m.y))),
                    ("z_m", Field::Num(f64::from(m.z))),
                    ("position_valid", Field::Bool(m.position_valid)),
                    ("sent", Field::Bool(line.sent)),
                ],
            );
        }
        let l = &line.latency_ms;
        run.write_json(
            "/latency",
            "tagloop.LiveLatency",
            t,
            &[
                ("frame", Field::Num(line.frame as f64)),
                ("capture_ms", Field::Num(l.capture)),
                ("detect_ms", Field::Num(l.detect)),
                ("estimate_ms", Field::Num(l.estimate)),
                ("send_ms", Field::Num(l.send)),
                ("total_ms", Field::Num(l.total)),
            ],
        );
        self.frames += 1;
    }

    /// Frames written so far (each with its overlay and estimate).
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Frames written on `/camera/image` so far.
    pub fn images(&self) -> u64 {
        self.images
    }

    /// Writes the index and renames the file into place; reports the first error of the run.
    pub fn finish(self) -> Result<PathBuf, VizError> {
        self.run.finish()
    }
}
