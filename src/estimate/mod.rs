//! State estimation (Beard 2008, section 6): low-pass filters for the body rates and the
//! continuous-discrete EKF of section 6.6 with the camera's pixel measurement model.
//!
//! Consumes IMU samples (gyro, accelerometer `a_z = -F/m`), altimeter ranges, camera tag
//! measurements (centre pixel, image heading, pixel size, stamped with the exposure time)
//! and, optionally, the target robot's communicated `V_t, u1, u2`; produces the 9-state
//! relative estimate `x = (p, v, phi, theta, psi_rel)` with its covariance (see [`ekf`] for
//! the state definition and the model).
//!
//! Use:
//! ```no_run
//! # use tagloop::estimate::*;
//! # use nalgebra::Vector3;
//! # fn demo(camera: &tagloop::camera::Camera) -> Result<(), Box<dyn std::error::Error>> {
//! let params = EstimatorParams::load_default()?;
//! let mut ekf = Ekf::new(&params, camera, 0.4, 0.3)?;
//! ekf.predict_imu(0.0, Vector3::zeros(), Vector3::new(0.0, 0.0, -9.81), None).ok();
//! let m = CameraMeasurement { center_px: [320.0, 240.0], heading_rad: Some(0.0), size_px: Some(50.0) };
//! let outcome = ekf.fuse_camera(-0.03, &m); // captured 30 ms before the newest IMU sample
//! let est = ekf.estimate();
//! # let _ = (outcome, est); Ok(()) }
//! ```
//!
//! Robustness (the practice of PX4 ekf2's landing-target estimator and robot_localization):
//! Joseph-form updates and symmetrisation, variance floors and ceilings, a chi-square gate per
//! measurement part with re-admission after a run of rejections, non-finite inputs rejected
//! before they touch the state, delayed measurements fused at their capture time through the
//! [`history`], out-of-order / stale / future stamps rejected, coasting with growing
//! covariance when the tag is lost, an invalid flag after a timeout and re-initialisation on
//! reacquisition. Every rejection is returned as a [`Rejection`] and counted in
//! [`Status::counters`].

pub mod ekf;
pub mod filter;
pub mod fuse_altimeter;
pub mod fuse_camera;
pub mod fuse_heading;
pub mod fuse_size;
pub mod history;
pub mod lpf;
pub mod params;

pub use ekf::{
    Cov, Estimate, Input, Model, State, TargetFeedforward, NX, PHI, PSI, PX, PY, PZ, THETA, VX, VY,
    VZ,
};
pub use filter::{
    Counters, Ekf, EstimateError, FuseOutcome, GateDecision, InitKind, PartReport, Rejection,
    Source, Status, UpdateReport,
};
pub use fuse_camera::{CameraMeasurement, CameraModel};
pub use lpf::{Lpf, Lpf3};
pub use params::{CameraModelForm, EstimatorParams, ModelForm, SensorNoise};
