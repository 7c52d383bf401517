//! # tagloop
//!
//! A vision-in-the-loop perception pipeline for a quadrotor hovering over, and tracking, an
//! AprilTag carried by a ground robot. It implements R. Beard, "Quadrotor Dynamics and Control"
//! (BYU, 2008); doc comments cite its equation numbers, and `docs/beard-errata.md`
//! lists where the printed text is wrong.
//!
//! Data flow, one module per stage:
//! [`dynamics`] (truth, eqs 16-19, mixer, ground robot) -> [`sensors`] (IMU, altimeter) and
//! [`camera`] (software downward camera) -> [`detect`] (AprilTag / OpenCV) -> [`estimate`]
//! (LPF + continuous-discrete EKF) -> [`control`] (section 7 PID loops) -> back to
//! [`dynamics`]. [`sim`] closes the loop; [`pipeline`] runs the stages on threads;
//! [`dataset`] records and replays image sequences; [`viz`] writes a run as MCAP (Foxglove
//! schemas) and [`rosbag`] reads and writes ROS 2 bags (frames converted by [`rep103`]);
//! [`live`] runs the chain on a real camera with the autopilot on MAVLink.
//!
//! ## Where a library user starts
//! - A closed-loop run: [`sim::run`] on a [`sim::Scenario`] (`Scenario::resolve("land-moving")`
//!   or a file), or [`sim::Sim::new`] and [`sim::Sim::step_observed`] with a
//!   [`sim::SimObserver`] to see every sample, frame and log row.
//! - A recorded sequence: [`dataset::Sequence::open`] (EuRoC layout), then
//!   [`dataset::eval::evaluate`]; a ROS 2 bag through [`rosbag::import::evaluate_bag`];
//!   [`dataset::record::record`] writes a sequence from a scenario.
//! - Latency: [`pipeline::stages::build_render_stages`] or
//!   [`pipeline::replay::build_sequence_stages`], run by [`pipeline::Pipeline`].
//! - The stages alone: [`detect::create`] and [`detect::Tracker`] (track),
//!   [`estimate::Ekf`] (fuse), [`control::VisionController`] (command), joined by
//!   [`chain::Chain`], the fusion driver every caller above shares; time from sensor stamps
//!   through [`clock::RunClock`].
//!
//! ## Conventions (stated once; tests pin them against the renderer)
//! - **Inertial frame**: NED, ground plane at `p_d = 0`, gravity `+g` along `d`.
//! - **Truth state** (12): `p_n, p_e, p_d` (NED position, so altitude `h = -p_d`), body velocity
//!   `u, v, w`, Euler angles `phi, theta, psi` (3-2-1), body rates `p, q, r`. Eq. (16) is
//!   printed for `h`; we integrate `p_d = -h`.
//! - **Rotations**: coordinate transforms `p^b = R_v^b p^v` (see [`frames`]).
//! - **Relative position** (estimator, controller): `p = R_v^v1(psi) (p_quad - p_tag)`, the
//!   quadrotor relative to the tag centre, in the vehicle-1 frame. So `p_z < 0` above the tag,
//!   the height above the tag is `-p_z` (Fig. 18, eq. 54), and the tag as seen from the
//!   camera is at `-p`.
//! - **Pixels**: OpenCV's convention, `(0, 0)` = centre of the top-left pixel; `eps_x = u - cx`,
//!   `eps_y = v - cy` (see [`camera::model`]).
//! - **Pixel size** `eps_s`: the square root of the area of the tag's projected quad (its black
//!   border, AprilTag's size convention), which equals `f S / h` looking straight down.
//! - **Image heading**: the angle of the tag's forward direction (centre to the middle of its
//!   top edge, which faces the robot's heading `psi_t`) measured from image `-y` (body forward)
//!   towards image `+x` (body right), wrapped to `(-pi, pi]`. A level quadrotor with yaw `psi`
//!   over a robot with heading `psi_t` sees `psi_t - psi`. (Beard's eq. (57) carries `pi/2`
//!   because it measures from the image x axis; this convention removes it.)
//! - **Relative heading** state: `psi_rel = psi - psi_t` (section 7.5's `psi_tilde`), so the
//!   image heading is `-psi_rel` for a level quadrotor.
//! - **Motors**: front, right, back, left (`delta_f, delta_r, delta_b, delta_l`), PWM in
//!   `[0, 1]`, thrust linear in PWM (`F = k1 delta`, section 3's simplification).

pub mod camera;
pub mod chain;
pub mod clock;
pub mod control;
pub mod dataset;
pub mod detect;
pub mod dynamics;
pub mod estimate;
pub mod frames;
pub mod interrupt;
pub mod limits;
pub mod live;
pub mod models;
pub mod params;
pub mod pipeline;
pub mod pixels;
pub mod plot;
pub mod rep103;
#[cfg(feature = "mcap")]
pub mod rosbag;
pub mod scenario;
pub mod sensors;
pub mod sim;
/// Sample statistics: nearest-rank percentiles, median, mean and RMS.
pub mod stats;
pub mod tune;
#[cfg(feature = "mcap")]
pub mod viz;
