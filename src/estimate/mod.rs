//! State estimation (Beard 2008, section 6): low-pass filters for the body rates and the
//! continuous-discrete EKF of section 6.6 with the camera's pixel measurement model.
//!
//! Consumes IMU samples (gyro, accelerometer), altimeter ranges, camera tag measurements
//! (centre pixel, image heading, pixel size, stamped with the exposure time) and, optionally,
//! the target robot's communicated `V_t, u1, u2`; produces the relative estimate
//! `x = (p, v, phi, theta, psi_rel)` with its covariance (see [`state`] for the state definition
//! and [`beard9`] for the model) and, with the default `model = "imu_bias"`, the gyro and accelerometer
//! biases ([`imu_bias`]: 15 states, full specific force; the formulation and why are in its
//! module docs). `model = "beard9"` runs the 9-state filter of section 6.6 of the reference,
//! its output pinned bit for bit by `tests/it/estimate_beard9_golden.rs`. Both are one
//! [`Filter`] generic over its [`Layout`]: every measurement update exists once. [`consistency`] has the chi-square bounds of the
//! NEES / NIS reports.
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
//! API (all times in seconds on the IMU's clock):
//! - [`Ekf::new`]`(&params, &camera, tag_size_m, plate_height_m)`;
//! - [`Ekf::predict_imu`]`(t, gyro, accel, target_ff)` at the IMU rate: propagates with the
//!   previous sample (zero-order hold, `N = ceil(dt / max_substep_s)` Euler sub-steps) and
//!   holds this one;
//! - [`Ekf::fuse_altimeter`]`(t_capture, range)` and [`Ekf::fuse_camera`]`(t_capture, &m)`
//!   whenever a measurement arrives, stamped with its capture (exposure) time; each returns a
//!   [`FuseOutcome`] (initialised / updated with per-part NIS and gate decisions / rejected
//!   with a [`Rejection`]);
//! - [`Ekf::estimate`] (state, covariance, time, valid flag), [`Ekf::status`] (validity,
//!   counters of every acceptance and rejection reason), [`Ekf::filtered_rates_radps`]
//!   (eqs. 46-48).
//!
//! Modelling choices (documented where they are made): the velocity state is the relative
//! velocity, so the section 7.6 feedforward enters only as the target acceleration
//! ([`beard9`]); the altimeter measures range along body z to the plate while it is under the
//! beam and to the ground otherwise ([`fuse_altimeter`]); the centre is predicted as the
//! detectors compute it, the diagonals' intersection of the projected corners, and its noise
//! follows the detector's measured accuracy by tag size ([`params::NoiseBySize`]); `eps_s` is
//! the square root of the exact projected quad area and the heading is measured between
//! projected points ([`camera_model`]); the bias-aware filter also fuses the horizontal specific force as an observation of the
//! accelerometer's x/y bias (the thrust acts along body z, [`fuse_accel`]) and reports the
//! external acceleration (a gust's force per unit mass, [`Ekf::external_accel_v1_mps2`]).
//!
//! Files, in dependency order (each uses only files above it, so the measurement updates
//! depend on the filter and never the other way round):
//! - [`state`] the navigation state every layout starts with, [`params`] the parameters,
//!   [`kalman`] the covariance algebra (Joseph update, variance limits, NEES), [`history`],
//!   [`lpf`];
//! - the propagation models [`beard9`] (Beard's 9 states), [`imu_bias`] (15) and
//!   [`imu_scale`] (17), and [`layout`], which makes each a [`Layout`] of the filter;
//! - [`camera_model`] the camera measurement model (centre, heading, size), [`report`] the
//!   estimate and the outcome types, [`consistency`] their chi-square bounds;
//! - [`filter`] the filter over one layout and its event machinery, which applies the
//!   measurement updates through traits it declares; the initialisation in `init.rs`;
//! - [`ekf`] the estimator callers hold, [`Ekf`];
//! - one fusion per measurement, as PX4's ekf2 splits its filter, each with its `Ekf` entry
//!   point: [`fuse_altimeter`] (with the altimeter's model), [`fuse_camera`], [`fuse_accel`];
//!   the predicted measurement and search window in `predict_pixels.rs`.
//!
//! Robustness (the practice of PX4 ekf2's landing-target estimator and robot_localization):
//! Joseph-form updates and symmetrisation, variance floors and ceilings, a chi-square gate per
//! measurement part with re-admission after a run of rejections, non-finite inputs rejected
//! before they touch the state, delayed measurements fused at their capture time through the
//! [`history`], out-of-order / stale / future stamps rejected, coasting with growing
//! covariance when the tag is lost, an invalid flag after a timeout and re-initialisation on
//! reacquisition. Every rejection is returned as a [`Rejection`] and counted in
//! [`Status::counters`].

pub mod beard9;
pub mod camera_model;
pub mod consistency;
pub mod ekf;
pub mod estimator_file;
pub mod filter;
pub mod fuse_accel;
pub mod fuse_altimeter;
pub mod fuse_camera;
pub mod history;
pub mod imu_bias;
pub mod imu_scale;
mod init;
pub mod kalman;
pub mod layout;
pub mod lpf;
pub mod params;
mod predict_pixels;
pub mod report;
pub mod state;

pub use beard9::{ImuInput, Input, Model, TargetFeedforward};
pub use camera_model::{CameraMeasurement, CameraModel, CameraSet, TagGeometry};
pub use ekf::Ekf;
pub use filter::Filter;
pub use imu_bias::{BAX, BAY, BAZ, BGX, BGY, BGZ, NXB};
pub use layout::{Beard9, ImuBias15, ImuScale17, Layout};
pub use lpf::{Lpf, Lpf3};
pub use params::{
    AccelZInput, CameraModelForm, CenterModel, CornerModel, EstimatorParams, FilterModel,
    ImuInputForm, MeanIntegration, ModelForm, NoiseBySize, SensorNoise, TargetAccelInput,
};
pub use report::{
    Counters, Estimate, EstimateError, FullState, FuseOutcome, GateDecision, ImuBiasEstimate,
    InitKind, PartReport, Rejection, Source, Status, UpdateReport, NX_MAX,
};
pub use state::{Cov, State, NX, PHI, PSI, PX, PY, PZ, THETA, VX, VY, VZ};
