//! What a run shows while it runs: the [`SimObserver`] trait (sensor samples, frames, truth,
//! log rows), the frame descriptions observers render from, and the observers that do
//! nothing ([`NoObserver`]) or pass everything to two others ([`Tee`]).

use super::{LogRow, Sim};
use crate::camera::{QuadPose, TargetPose};
use crate::chain::FrameReport;
use crate::detect;
use crate::dynamics::{QuadState, Robot};
use image::GrayImage;

/// Receives what the simulation produces, for recording (`tagloop record`). Every method
/// has an empty default; the observer cannot change the run (it sees shared references
/// only), so an observed run is bit-identical to an unobserved one. Errors are the
/// observer's to keep (e.g. store the first and check it after each step).
pub trait SimObserver {
    /// Called once before the first step (by [`Sim::run_observed`] and `record`).
    fn start(&mut self, _sim: &Sim) {}
    /// An IMU sample, as the EKF receives it.
    fn imu(&mut self, _sample: &crate::sensors::ImuSample) {}
    /// An altimeter sample (`range_m` is `None` without an echo).
    fn altimeter(&mut self, _sample: &crate::sensors::AltimeterSample) {}
    /// A rendered camera frame at its capture time `t_s`: the image the detector saw
    /// (after any blackout) and the renderer's truth. Not called for the `truth` detector,
    /// which renders nothing.
    fn frame(&mut self, _t_s: f64, _image: &GrayImage, _truth: &crate::camera::FrameTruth) {}
    /// The truth state at `t_s` (called at every IMU sample, before the sample's control
    /// update changes the command): quadrotor and robot.
    fn truth(&mut self, _t_s: f64, _quad: &QuadState, _robot: &Robot) {}
    /// The IMU's true biases and gains at `t_s` (called just before [`SimObserver::truth`]).
    fn imu_errors(&mut self, _t_s: f64, _errors: &crate::sensors::ImuErrors) {}
    /// Whether [`SimObserver::frame`] wants whole frames. When it does not, a frame whose
    /// tag the tracker's ROI predicts is rendered inside the ROI only (the frame callback is
    /// then skipped); the run's figures are the same either way.
    fn wants_frames(&self) -> bool {
        true
    }
    /// Whether the observer uses the frame callbacks ([`SimObserver::scene`],
    /// [`SimObserver::frame`], [`SimObserver::detector_view`], [`SimObserver::detection`]).
    /// When it does not (nor [`SimObserver::wants_frames`]), and no GIF or stage executor
    /// needs the frames, [`Sim::run_observed`] renders and tracks each frame on a worker
    /// thread while it integrates the frame's latency window, and skips those four
    /// callbacks; the run's figures are bit-identical either way.
    fn observes_frames(&self) -> bool {
        true
    }
    /// The scene of every frame the detector is given (not for the `truth` detector), before
    /// it is rendered. With [`Sim::renderer`] an observer can render the whole frame itself,
    /// bit-identical to the sim's (the renderer is deterministic), e.g. on another thread
    /// while the sim renders the ROI only (`wants_frames` false).
    fn scene(&mut self, _scene: &FrameScene) {}
    /// The pixels the detector was given for the frame captured at `t_s` (after `scene` and
    /// `frame`, before `detection`; not for the `truth` detector): the ROI window when only
    /// that was rendered, else the whole frame (which also covers a window search that
    /// missed and fell back to it).
    fn detector_view(&mut self, _t_s: f64, _view: &DetectorView<'_>) {}
    /// What the detector made of the frame captured at `t_s` (called after `frame`, and
    /// also for the `truth` detector).
    fn detection(&mut self, _report: &FrameReport<'_>) {}
    /// A log row, at every control update (the IMU rate), as it is appended to the log.
    fn log(&mut self, _row: &LogRow) {}
}

/// What a frame shows, for observers that render it themselves ([`SimObserver::scene`]):
/// [`crate::camera::Renderer::render_into`] with these poses and `frame_index` gives the frame the
/// detector saw; during a blackout that frame is black.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameScene {
    /// Capture time, s.
    pub t_s: f64,
    /// The frame's index (selects its noise field).
    pub frame_index: u64,
    /// The quadrotor's true pose and motion at the capture time.
    pub quad: QuadPose,
    /// The robot's true pose and motion at the capture time.
    pub target: TargetPose,
    /// The frame falls in a camera blackout (it is black).
    pub blackout: bool,
}

/// The pixels one frame's detector read ([`SimObserver::detector_view`]).
#[derive(Debug, Clone, Copy)]
pub enum DetectorView<'a> {
    /// The whole frame (black during a blackout).
    Full(&'a GrayImage),
    /// Only the window `roi` (inside the frame) was rendered: its pixels, row-major,
    /// `roi.width` bytes a row; the same values as those pixels of the full frame.
    Window {
        /// The rendered window, px.
        roi: detect::Roi,
        /// The window's pixels, row-major.
        pixels: &'a [u8],
    },
}

/// The observer that ignores everything ([`Sim::step`]).
pub struct NoObserver;
impl SimObserver for NoObserver {
    fn wants_frames(&self) -> bool {
        false
    }
    fn observes_frames(&self) -> bool {
        false
    }
}

/// Forwards everything to two observers (e.g. `record --mcap`).
pub struct Tee<'a>(pub &'a mut dyn SimObserver, pub &'a mut dyn SimObserver);
impl SimObserver for Tee<'_> {
    fn start(&mut self, sim: &Sim) {
        self.0.start(sim);
        self.1.start(sim);
    }
    fn imu(&mut self, s: &crate::sensors::ImuSample) {
        self.0.imu(s);
        self.1.imu(s);
    }
    fn altimeter(&mut self, s: &crate::sensors::AltimeterSample) {
        self.0.altimeter(s);
        self.1.altimeter(s);
    }
    fn frame(&mut self, t_s: f64, image: &GrayImage, truth: &crate::camera::FrameTruth) {
        self.0.frame(t_s, image, truth);
        self.1.frame(t_s, image, truth);
    }
    fn truth(&mut self, t_s: f64, quad: &QuadState, robot: &Robot) {
        self.0.truth(t_s, quad, robot);
        self.1.truth(t_s, quad, robot);
    }
    fn scene(&mut self, s: &FrameScene) {
        self.0.scene(s);
        self.1.scene(s);
    }
    fn detector_view(&mut self, t_s: f64, v: &DetectorView<'_>) {
        self.0.detector_view(t_s, v);
        self.1.detector_view(t_s, v);
    }
    fn detection(&mut self, r: &FrameReport<'_>) {
        self.0.detection(r);
        self.1.detection(r);
    }
    fn log(&mut self, row: &LogRow) {
        self.0.log(row);
        self.1.log(row);
    }
    fn imu_errors(&mut self, t_s: f64, e: &crate::sensors::ImuErrors) {
        self.0.imu_errors(t_s, e);
        self.1.imu_errors(t_s, e);
    }
    fn wants_frames(&self) -> bool {
        self.0.wants_frames() || self.1.wants_frames()
    }
    fn observes_frames(&self) -> bool {
        self.0.observes_frames() || self.1.observes_frames()
    }
}
