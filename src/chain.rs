//! The stage layer: what joins the stages into the one chain that the closed-loop sim, the
//! threaded pipeline and `eval` all run (render -> track -> fuse -> command).
//!
//! The stages themselves are [`crate::detect::Tracker`] (track),
//! [`crate::estimate::Ekf`] (fuse; with [`crate::estimate::Ekf::predicted_roi`] for the
//! tracker's next window) and [`crate::control::VisionController`] (command). [`Chain`] is
//! the one driver of the fusion side: each caller turns its own source (the sim's plant, a
//! recording, the pipeline's threads) into events — an IMU sample, an altimeter range, a
//! tracked frame — and the chain applies them to the filter in the same way for all of them:
//! every tag of the plate fused as one set, a frame fused once its latency has passed, at its
//! capture time (delayed fusion) or at its arrival. [`tracker_for_target`] builds the tracker
//! every caller uses for a target model, and [`frame_roi`] its search window. This module
//! also holds the conversions between the stages that belong to neither side — a detection
//! as the filter's camera measurement, the truth relative state the filter is scored
//! against — and the per-frame report observers see. It imports the stage modules; none of
//! them imports it.

use crate::detect::{Detection, Detector, Roi, TagSwitch, Tracker};
use crate::dynamics::{QuadState, RobotState};
use crate::estimate::{self, CameraMeasurement, Ekf, FuseOutcome, TargetFeedforward, NX, NX_MAX};
use crate::frames;
use nalgebra::{SVector, Vector3};
use std::collections::VecDeque;

/// Errors building or running the chain's stage objects: the closed-loop sim's and the
/// pipeline's stages'.
#[derive(Debug, thiserror::Error)]
pub enum ChainError {
    /// A model or parameter file fails to load or validate.
    #[error(transparent)]
    Params(#[from] crate::params::ParamError),
    /// The camera cannot be built from its parameters or cannot render a frame.
    #[error("camera: {0}")]
    Render(#[from] crate::camera::RenderError),
    /// The tag detector cannot be built (unknown backend, not compiled in, unsupported family).
    #[error("detector: {0}")]
    Detect(#[from] crate::detect::DetectError),
    /// The estimator's parameters or tag geometry are invalid.
    #[error("estimator: {0}")]
    Estimate(#[from] crate::estimate::EstimateError),
    /// The scenario or the run cannot go on (truth out of bounds, bad option for it).
    #[error("scenario: {0}")]
    Scenario(String),
    /// A bad stage configuration (the message names the setting).
    #[error("{0}")]
    Config(String),
}

/// A detection as the filter's camera measurement. A tag touching the image border has
/// unreliable corners, so its size and heading are dropped and only the centre is used.
pub fn camera_measurement(d: &Detection) -> CameraMeasurement {
    CameraMeasurement {
        center_px: d.center,
        heading_rad: (!d.border).then_some(d.heading_rad),
        size_px: (!d.border).then_some(d.size_px),
    }
}

/// Fuses a detection of the frame captured at `t_capture_s` (one of the plate's tags, when
/// it names one, with that tag's size and offset).
pub fn fuse_detection(ekf: &mut Ekf, t_capture_s: f64, d: &Detection) -> FuseOutcome {
    fuse_detections(ekf, t_capture_s, d, &[])
}

/// A plate tag's geometry for the filter's measurement model.
pub fn tag_geometry(t: &crate::camera::PlateTag) -> estimate::TagGeometry {
    estimate::TagGeometry {
        size_m: t.size_m,
        offset_m: t.offset_m,
    }
}

/// Fuses the tracked tag `d` and the plate's other tags seen in the same frame as one
/// measurement set ([`Ekf::fuse_camera_set`]), `d` first, each with its tag's size and offset;
/// a detection without a [`crate::camera::PlateTag`] is the filter's own (main) tag. The main
/// tag seen alone takes the single-tag update ([`Ekf::fuse_camera`]).
pub fn fuse_detections(
    ekf: &mut Ekf,
    t_capture_s: f64,
    d: &Detection,
    others: &[Detection],
) -> FuseOutcome {
    if d.tag.is_none() && others.is_empty() {
        return ekf.fuse_camera(t_capture_s, &camera_measurement(d));
    }
    let main = estimate::TagGeometry {
        size_m: ekf.camera_model().tag_size_m,
        offset_m: [0.0, 0.0],
    };
    let items: Vec<_> = std::iter::once(d)
        .chain(others.iter())
        .map(|x| {
            (
                camera_measurement(x),
                x.tag.as_ref().map_or(main, tag_geometry),
            )
        })
        .collect();
    ekf.fuse_camera_set(t_capture_s, &estimate::CameraSet::new(&items))
}

/// The tracker for a target model: the main tag alone, or, when the target defines more tags
/// (a landing pad with a nested tag), every tag of the plate with the switch between them of
/// [`TagSwitch::LANDING`].
pub fn tracker_for_target(
    detector: Box<dyn Detector>,
    tags: &[crate::camera::PlateTag],
    tag_id: u32,
    use_roi: bool,
) -> Tracker {
    let t = Tracker::new(detector, tag_id, use_roi);
    if tags.len() > 1 {
        t.with_plate(tags, TagSwitch::LANDING)
    } else {
        t
    }
}

/// The filter's predicted window around a tag: the main tag's (`None`), or a plate tag's
/// with its size and offset.
fn predicted_roi(ekf: &Ekf, tag: Option<&crate::camera::PlateTag>) -> Option<Roi> {
    match tag {
        None => ekf.predicted_roi(),
        Some(t) => ekf.predicted_roi_for(&tag_geometry(t)),
    }
}

/// The search window of the tracker's next frame: the filter's predicted window around the
/// tag the tracker follows (the plate's active tag, with its size and offset).
pub fn frame_roi(tracker: &Tracker, ekf: &Ekf) -> Option<Roi> {
    tracker.plate_roi(|tag| predicted_roi(ekf, tag))
}

/// The filter's predicted windows of every plate tag, taken when the filter and the tracker
/// are on different threads (the pipeline): the estimate stage writes them, the detect
/// stage reads [`PredictedRois::frame_roi`] for its next frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PredictedRois {
    main: Option<Roi>,
    tags: Vec<(crate::camera::PlateTag, Option<Roi>)>,
}

impl PredictedRois {
    /// The windows `ekf` predicts for the main tag and, on a plate of several tags, for each
    /// of `tags`.
    pub fn of(ekf: &Ekf, tags: &[crate::camera::PlateTag]) -> Self {
        let tags = if tags.len() > 1 {
            tags.iter()
                .map(|t| (*t, predicted_roi(ekf, Some(t))))
                .collect()
        } else {
            Vec::new()
        };
        Self {
            main: predicted_roi(ekf, None),
            tags,
        }
    }

    /// [`frame_roi`] from the windows taken.
    pub fn frame_roi(&self, tracker: &Tracker) -> Option<Roi> {
        tracker.plate_roi(|tag| match tag {
            None => self.main,
            Some(t) => self.tags.iter().find(|(p, _)| p == t).and_then(|(_, r)| *r),
        })
    }
}

/// What the tracker found in one frame, on its way to the filter.
#[derive(Debug, Clone)]
pub struct FrameResult {
    /// Capture time, s.
    pub capture_s: f64,
    /// Time the result reaches the filter (capture plus the camera's latency), s.
    pub arrival_s: f64,
    /// The tracked tag, if detected.
    pub detection: Option<Detection>,
    /// The plate's other tags seen in the same frame (fused with `detection` as one set).
    pub companions: Vec<Detection>,
}

impl FrameResult {
    /// The tracker's result for the frame captured at `capture_s`, due at `arrival_s`.
    pub fn of_tracker(
        tracker: &Tracker,
        capture_s: f64,
        arrival_s: f64,
        detection: Option<Detection>,
    ) -> Self {
        Self {
            capture_s,
            arrival_s,
            detection,
            companions: tracker.companions().to_vec(),
        }
    }
}

/// Event times within this of each other are simultaneous: the sim's clock is a float
/// multiple of its step, so a frame due at a step can compare a rounding error late.
pub const SAME_TIME_S: f64 = 1e-12;

/// The fusion side of the chain: the filter and the tracked frames in flight to it.
///
/// A caller feeds it events in time order; at one instant the order is: the frames that have
/// arrived ([`Chain::next_arrived`] and [`Chain::fuse_frame`]), the altimeter
/// ([`Chain::on_altimeter`]), a frame captured now ([`frame_roi`], the tracker, then
/// [`Chain::on_frame`]), and last the IMU sample ([`Chain::on_imu`]), after which the
/// controller reads the estimate.
pub struct Chain {
    ekf: Ekf,
    in_flight: VecDeque<FrameResult>,
    delayed_fusion: bool,
}

impl Chain {
    /// The chain around `ekf`. With `delayed_fusion` a frame is fused at its capture time
    /// (the filter's history replays the IMU since), else at its arrival.
    pub fn new(ekf: Ekf, delayed_fusion: bool) -> Self {
        Self {
            ekf,
            in_flight: VecDeque::new(),
            delayed_fusion,
        }
    }

    /// The filter.
    pub fn ekf(&self) -> &Ekf {
        &self.ekf
    }

    /// An IMU sample at `t_s`: the filter's prediction.
    pub fn on_imu(
        &mut self,
        t_s: f64,
        gyro_radps: Vector3<f64>,
        accel_mps2: Vector3<f64>,
        feedforward: Option<TargetFeedforward>,
    ) -> Result<(), estimate::Rejection> {
        self.ekf
            .predict_imu(t_s, gyro_radps, accel_mps2, feedforward)
    }

    /// An altimeter range measured at `t_s`.
    pub fn on_altimeter(&mut self, t_s: f64, range_m: f64) -> FuseOutcome {
        self.ekf.fuse_altimeter(t_s, range_m)
    }

    /// A tracked frame starts its way to the filter (fused once [`Chain::next_arrived`] hands
    /// it back at its arrival).
    pub fn on_frame(&mut self, f: FrameResult) {
        self.in_flight.push_back(f);
    }

    /// The oldest frame in flight whose result has arrived by `t_s`.
    pub fn next_arrived(&mut self, t_s: f64) -> Option<FrameResult> {
        if self
            .in_flight
            .front()
            .is_some_and(|p| p.arrival_s <= t_s + SAME_TIME_S)
        {
            self.in_flight.pop_front()
        } else {
            None
        }
    }

    /// The time a frame is fused at: its capture time with delayed-measurement fusion, else
    /// its arrival (the filter then takes an old frame for a current one).
    pub fn fusion_stamp_s(&self, f: &FrameResult) -> f64 {
        if self.delayed_fusion {
            f.capture_s
        } else {
            f.arrival_s
        }
    }

    /// Fuses an arrived frame's detections (every plate tag seen, as one set) at
    /// [`Chain::fusion_stamp_s`]; `None` when the frame holds no detection.
    pub fn fuse_frame(&mut self, f: &FrameResult) -> Option<FuseOutcome> {
        let stamp_s = self.fusion_stamp_s(f);
        let d = f.detection.as_ref()?;
        Some(fuse_detections(&mut self.ekf, stamp_s, d, &f.companions))
    }

    /// [`Chain::fuse_frame`] for a frame whose detections reach the filter with the frame
    /// itself (the pipeline's estimate stage, where the latency is real): fused at its
    /// capture time `capture_s`, without the frame passing through the in-flight queue.
    pub fn fuse_arrived(
        &mut self,
        capture_s: f64,
        detection: Option<&Detection>,
        companions: &[Detection],
    ) -> Option<FuseOutcome> {
        let d = detection?;
        Some(fuse_detections(&mut self.ekf, capture_s, d, companions))
    }
}

/// One frame's detection result, for observers (viewers, `eval --mcap`, `record`).
#[derive(Debug, Clone, Copy)]
pub struct FrameReport<'a> {
    /// Capture time, s.
    pub t_s: f64,
    /// The tracked tag, if detected.
    pub detection: Option<&'a Detection>,
    /// The search window the detector was given (`None`: the full frame).
    pub roi: Option<Roi>,
    /// The EKF's predicted measurement before this frame was fused (`(u, v, heading,
    /// size)`, see [`Ekf::predicted_measurement`]); `None` while the estimate is not valid.
    pub predicted: Option<[f64; 4]>,
    /// The true tag centre, px (NaN when not visible or unknown).
    pub truth_center_px: [f64; 2],
}

/// The truth relative state in the filter's layout (crate convention: quadrotor relative to
/// the tag in the vehicle-1 frame, relative velocity, roll, pitch, `psi - psi_t`), from the
/// quadrotor's NED position and velocity and Euler angles and the tag's NED position, speed
/// and heading.
pub fn relative_truth(
    pos_ned_m: Vector3<f64>,
    vel_ned_mps: Vector3<f64>,
    [phi, theta, psi]: [f64; 3],
    tag_ned_m: Vector3<f64>,
    tag_speed_mps: f64,
    tag_heading_rad: f64,
) -> SVector<f64, NX> {
    let rz = frames::vehicle1_from_vehicle(psi);
    let p = rz * (pos_ned_m - tag_ned_m);
    let (sh, ch) = tag_heading_rad.sin_cos();
    let v_tag = Vector3::new(tag_speed_mps * ch, tag_speed_mps * sh, 0.0);
    let v = rz * (vel_ned_mps - v_tag);
    let mut x = SVector::<f64, NX>::zeros();
    x.fixed_rows_mut::<3>(estimate::PX).copy_from(&p);
    x.fixed_rows_mut::<3>(estimate::VX).copy_from(&v);
    x[estimate::PHI] = phi;
    x[estimate::THETA] = theta;
    x[estimate::PSI] = frames::wrap_angle(psi - tag_heading_rad);
    x
}

/// The simulator's truth relative state: the quadrotor against the robot's tag, whose plane
/// is `plate_height_m` above the ground.
pub fn sim_truth(q: &QuadState, r: &RobotState, plate_height_m: f64) -> SVector<f64, NX> {
    relative_truth(
        q.position_ned(),
        q.velocity_ned(),
        [
            q.x[crate::dynamics::PHI],
            q.x[crate::dynamics::THETA],
            q.x[crate::dynamics::PSI],
        ],
        Vector3::new(r.north_m, r.east_m, -plate_height_m),
        r.speed_mps,
        r.heading_rad,
    )
}

/// The truth of every state of a filter (the nine relative states, the IMU's gyro and
/// accelerometer biases, then the z scale factors `gain - 1` of [`crate::estimate::imu_scale`],
/// whose filter takes the gain as 1), in the layout of [`crate::estimate::FullState`].
pub fn truth_full(rel: &SVector<f64, NX>, e: &crate::sensors::ImuErrors) -> SVector<f64, NX_MAX> {
    let mut t = SVector::<f64, NX_MAX>::zeros();
    t.fixed_rows_mut::<NX>(0).copy_from(rel);
    t.fixed_rows_mut::<3>(estimate::BGX)
        .copy_from(&e.gyro_bias_radps);
    t.fixed_rows_mut::<3>(estimate::BAX)
        .copy_from(&e.accel_bias_mps2);
    t[estimate::imu_scale::SGZ] = e.gyro_gain.z - 1.0;
    t[estimate::imu_scale::SAZ] = e.accel_gain.z - 1.0;
    t
}
