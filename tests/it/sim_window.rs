//! The sim renders only the ROI when nothing needs whole frames: a run that does so (plain
//! `step`) gives the same log, bit for bit, as the same run rendering every frame in full (an
//! observer that wants frames), through ROI hits, misses (full-frame fallback), a blackout and
//! the reacquisition after it.

use tagloop::camera::FrameTruth;
use tagloop::sim::{Models, Scenario, Sim, SimObserver, SimOptions, SimResult};

/// Wants (and counts) whole frames, so every frame is rendered in full.
struct FullFrames(u64);
impl SimObserver for FullFrames {
    fn frame(&mut self, _t_s: f64, image: &image::GrayImage, _truth: &FrameTruth) {
        assert_eq!(image.dimensions(), (640, 480));
        self.0 += 1;
    }
}

fn scenario() -> Scenario {
    let mut s = Scenario::resolve("lost").unwrap();
    s.duration_s = 5.0;
    s.settle_s = 1.0;
    s.camera.blackout_s = vec![[2.0, 2.7]];
    s
}

fn run(full: bool) -> (SimResult, u64) {
    let s = scenario();
    let models = Models::for_scenario(&s).unwrap();
    let mut sim = Sim::new(s, models, SimOptions::default()).unwrap();
    let mut obs = FullFrames(0);
    if full {
        while !sim.finished() {
            sim.step_observed(&mut obs).unwrap();
        }
    }
    (sim.run().unwrap(), obs.0)
}

#[test]
fn roi_rendering_leaves_the_run_unchanged() {
    let (window, _) = run(false);
    let (full, frames) = run(true);
    assert_eq!(
        frames, full.metrics.frames,
        "every frame went to the observer"
    );
    // Debug formatting of f64 round-trips exactly and prints NaN, so this is bitwise.
    assert_eq!(format!("{:?}", window.log), format!("{:?}", full.log));
    let (w, f) = (&window.metrics, &full.metrics);
    assert_eq!((w.frames, w.detections), (f.frames, f.detections));
    assert_eq!(w.roi_hit_rate, f.roi_hit_rate);
    // The run exercised both paths: ROI hits and, after the blackout, ROI misses.
    let hit = w.roi_hit_rate.expect("ROI tracking is on");
    assert!(hit > 0.5 && hit < 1.0, "ROI hit rate {hit}");
    assert!(w.detections < w.frames, "the blackout hides the tag");
}
