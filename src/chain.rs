//! The stage layer: what joins the stages into the one chain that the closed-loop sim, the
//! threaded pipeline and `eval` all run (render -> track -> fuse -> command).
//!
//! The stages themselves are [`crate::detect::Tracker`] (track),
//! [`crate::estimate::Ekf`] (fuse; with [`crate::estimate::Ekf::predicted_roi`] for the
//! tracker's next window) and [`crate::control::VisionController`] (command). This module
//! holds the conversions between them that belong to neither side — a detection as the
//! filter's camera measurement, the truth relative state the filter is scored against — and
//! the per-frame report observers see. It imports the stage modules; none of them imports it.

use crate::detect::{Detection, Roi};
use crate::dynamics::{QuadState, RobotState};
use crate::estimate::{self, CameraMeasurement, Ekf, FuseOutcome, NX, NX_MAX};
use crate::frames;
use nalgebra::{SVector, Vector3};

/// Errors building or running the chain's stage objects: shared by the closed-loop sim
/// (re-exported as `sim::SimError`) and the pipeline's stages (`pipeline::StagesError`).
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
