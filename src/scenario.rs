//! Scenario files (`models/scenarios/*.toml`): what a closed-loop run simulates.
//!
//! A scenario names the robot's trajectory, the quadrotor's start and set point, the camera's
//! rate, latency and noise, the detector, where each control loop takes its input from, and
//! optional disturbances (wind gusts, sensor biases, camera blackouts). Model files default to
//! the embedded `models/*.toml`; a scenario can point at others (paths relative to itself).

use crate::control::landing::LandingParams;
use crate::dynamics::contact::{LandingGear, TouchdownLimits};
use crate::dynamics::Profile;
use crate::params::{self, FieldError, ParamError, Validate};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The scenarios compiled into the binary.
pub const EMBEDDED_SCENARIOS: &[(&str, &str)] = &[
    ("circle", include_str!("../models/scenarios/circle.toml")),
    ("hover", include_str!("../models/scenarios/hover.toml")),
    ("line", include_str!("../models/scenarios/line.toml")),
    ("figure8", include_str!("../models/scenarios/figure8.toml")),
    (
        "stop-and-go",
        include_str!("../models/scenarios/stop-and-go.toml"),
    ),
    (
        "altitude-step",
        include_str!("../models/scenarios/altitude-step.toml"),
    ),
    ("lost", include_str!("../models/scenarios/lost.toml")),
    ("land", include_str!("../models/scenarios/land.toml")),
    (
        "land-moving",
        include_str!("../models/scenarios/land-moving.toml"),
    ),
    ("gust", include_str!("../models/scenarios/gust.toml")),
    (
        "gyro-bias",
        include_str!("../models/scenarios/gyro-bias.toml"),
    ),
];

/// The default scenario of `tagloop sim`.
pub const DEFAULT_SCENARIO: &str = "circle";

/// `[quad]`: the quadrotor's start and height set point.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct QuadSetup {
    /// Initial position, NED, m.
    pub start_ned_m: [f64; 3],
    /// Initial yaw, deg.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Height above the tag to hold, m (eps_s^d = f S / height).
    pub height_m: f64,
    /// Optional set-point step: `[t_s, new_height_m]`.
    #[serde(default)]
    pub height_step: Option<[f64; 2]>,
}

/// `[robot]`: the ground robot's start and trajectory.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RobotSetup {
    /// Initial position `[north, east]`, m.
    #[serde(default)]
    pub start_ne_m: [f64; 2],
    /// Initial heading, deg.
    #[serde(default)]
    pub heading_deg: f64,
    /// The trajectory profile the robot drives.
    pub trajectory: Profile,
}

/// `[camera]`: frame rate, latency, resolution, noise and blackouts of the simulated camera.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraSetup {
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Capture-to-delivery latency seen by the estimator, s (simulated time).
    pub latency_s: f64,
    /// Override of the camera model's resolution `[W, H]` (the field of view is kept).
    #[serde(default)]
    pub resolution: Option<[u32; 2]>,
    /// Sensor noise on (read/shot noise as configured in the camera model).
    #[serde(default = "yes")]
    pub noise: bool,
    /// Time windows `[start_s, end_s]` in which the camera sees nothing (a black frame).
    #[serde(default)]
    pub blackout_s: Vec<[f64; 2]>,
    /// Delayed-measurement fusion (default): each frame is stamped with its capture time, so
    /// the EKF fuses it in the past through its history and replays the later IMU samples.
    /// `false` stamps a frame with its arrival time, as a pipeline that ignores its latency
    /// does (the latency sweep's "without" case).
    #[serde(default = "yes")]
    pub delayed_fusion: bool,
}

/// `[detector]`: which detector runs and how it searches.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DetectorSetup {
    /// `apriltag`, `opencv`, or `truth` (analytic corners plus Gaussian noise, no rendering).
    pub name: crate::detect::DetectorKind,
    /// Corner noise of the `truth` detector, px.
    #[serde(default = "truth_noise")]
    pub truth_noise_px: f64,
    /// Search a region of interest around the EKF's predicted tag (3-sigma box plus the
    /// tag's size) first, the full frame on a miss.
    #[serde(default = "yes")]
    pub roi: bool,
}

/// Where a control loop takes its input from.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum InputSource {
    /// The EKF's estimate (default).
    Ekf,
    /// The raw detector measurement (eqs. 42, 43 and Fig. 18 of the reference).
    Raw,
    /// Ground truth (debugging).
    Truth,
}

/// `[control]`: where each control loop takes its input from, and the feedforward.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ControlSetup {
    /// Input of the horizontal position loop (relative position and velocity).
    #[serde(default = "ekf")]
    pub position_source: InputSource,
    /// Input of the altitude loop (the tag's image size `eps_s` and its rate).
    #[serde(default = "ekf")]
    pub altitude_source: InputSource,
    /// Input of the roll and pitch feedback (`raw` has no attitude and uses the EKF's).
    #[serde(default = "ekf")]
    pub attitude_source: InputSource,
    /// Input of the heading loop (relative yaw `psi_rel`).
    #[serde(default = "ekf")]
    pub heading_source: InputSource,
    /// Section 7.6 feedforward of the robot's communicated `V_t, u1, u2` (controller and
    /// estimator).
    #[serde(default = "yes")]
    pub feedforward: bool,
}

impl Default for ControlSetup {
    fn default() -> Self {
        Self {
            position_source: InputSource::Ekf,
            altitude_source: InputSource::Ekf,
            attitude_source: InputSource::Ekf,
            heading_source: InputSource::Ekf,
            feedforward: true,
        }
    }
}

/// A constant force for a while (a wind gust), inertial NED.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Gust {
    /// Start time, s.
    pub start_s: f64,
    /// How long the force acts, s.
    pub duration_s: f64,
    /// Force, NED, N.
    pub force_ned_n: [f64; 3],
}

/// `[disturbances]`: wind gusts and sensor biases forced on the run.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Disturbances {
    /// Wind gusts; their forces add where they overlap.
    #[serde(default)]
    pub gusts: Vec<Gust>,
    /// Replaces the sensor model's gyro bias, rad/s.
    #[serde(default)]
    pub gyro_bias_radps: Option<[f64; 3]>,
    /// Replaces the sensor model's accelerometer bias, m/s^2.
    #[serde(default)]
    pub accel_bias_mps2: Option<[f64; 3]>,
}

/// `[landing]`: land on the robot's plate instead of holding the set point. The run starts at
/// `quad.height_m`, settles, descends under the supervisor and ends at first contact.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LandingSetup {
    /// `[landing.supervisor]`: when to descend, how fast, when to abort.
    pub supervisor: LandingParams,
    /// `[landing.touchdown]`: the limits a touchdown must respect to count as landed.
    pub touchdown: TouchdownLimits,
    /// `[landing.gear]`: where the feet are.
    pub gear: LandingGear,
}

impl Validate for LandingSetup {
    fn validate(&self) -> Result<(), FieldError> {
        let p = &self.supervisor;
        let f = |n: &str| format!("landing.supervisor.{n}");
        params::non_negative(&f("settle_radius_m"), p.settle_radius_m)?;
        params::non_negative(&f("settle_speed_mps"), p.settle_speed_mps)?;
        params::non_negative(&f("settle_time_s"), p.settle_time_s)?;
        params::positive(&f("descent_time_constant_s"), p.descent_time_constant_s)?;
        params::in_range(
            &f("max_descent_rate_mps"),
            p.max_descent_rate_mps,
            1e-3,
            5.0,
        )?;
        params::in_range(&f("final_height_m"), p.final_height_m, 0.0, 50.0)?;
        params::in_range(
            &f("final_descent_rate_mps"),
            p.final_descent_rate_mps,
            1e-3,
            5.0,
        )?;
        params::in_range(&f("commit_height_m"), p.commit_height_m, 0.0, 50.0)?;
        params::positive(&f("abort_radius_m"), p.abort_radius_m)?;
        params::positive(&f("lost_timeout_s"), p.lost_timeout_s)?;
        params::in_range(&f("max_attempts"), p.max_attempts as f64, 1.0, 100.0)?;
        params::in_range(&f("climb_height_m"), p.climb_height_m, 0.3, 50.0)?;
        params::in_range(&f("climb_rate_mps"), p.climb_rate_mps, 1e-3, 5.0)?;
        let t = &self.touchdown;
        params::non_negative("landing.touchdown.max_vz_mps", t.max_vz_mps)?;
        params::non_negative("landing.touchdown.max_vh_mps", t.max_vh_mps)?;
        params::in_range("landing.touchdown.max_tilt_rad", t.max_tilt_rad, 0.0, 1.5)?;
        let g = &self.gear;
        params::in_range("landing.gear.feet_below_cg_m", g.feet_below_cg_m, 0.0, 2.0)?;
        params::in_range(
            "landing.gear.feet_half_span_m",
            g.feet_half_span_m,
            0.0,
            2.0,
        )?;
        if p.final_height_m <= g.feet_below_cg_m {
            return Err(FieldError::new(
                "landing.supervisor.final_height_m",
                format!(
                    "must be above the feet's depth below the centre of mass \
                     (landing.gear.feet_below_cg_m = {} m), or the descent never reaches the \
                     plate",
                    g.feet_below_cg_m
                ),
            ));
        }
        Ok(())
    }
}

/// Optional model files (paths relative to the scenario file).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelFiles {
    /// Airframe parameters (default the embedded `models/airframe.toml`).
    pub airframe: Option<PathBuf>,
    /// Sensor models (default the embedded `models/sensors.toml`).
    pub sensors: Option<PathBuf>,
    /// Camera model (default the embedded `models/camera.toml`).
    pub camera: Option<PathBuf>,
    /// Ground robot and tag plate (default the embedded `models/target.toml`).
    pub target: Option<PathBuf>,
    /// Controller gains (default the embedded `models/gains.toml`).
    pub gains: Option<PathBuf>,
    /// Estimator parameters (default the embedded `models/estimator.toml`).
    pub estimator: Option<PathBuf>,
    /// Detector settings (default the embedded `models/detector.toml`).
    pub detector: Option<PathBuf>,
}

/// A closed-loop run: one `models/scenarios/*.toml` file.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Scenario name, non-empty.
    pub name: String,
    /// Free text describing the scenario.
    #[serde(default)]
    pub description: String,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Seed of every random stream of the run (same scenario and seed, same run).
    #[serde(default)]
    pub seed: u64,
    /// Truth integration step, s (1 kHz default).
    #[serde(default = "dt")]
    pub dt_s: f64,
    /// Metrics skip the first `settle_s` seconds.
    #[serde(default = "settle")]
    pub settle_s: f64,
    /// Extra window for "the last N seconds" metrics (e.g. after reacquisition), s.
    #[serde(default)]
    pub tail_s: Option<f64>,
    /// `[quad]` table.
    pub quad: QuadSetup,
    /// `[robot]` table.
    pub robot: RobotSetup,
    /// `[camera]` table.
    pub camera: CameraSetup,
    /// `[detector]` table.
    pub detector: DetectorSetup,
    /// `[control]` table (default: every loop on the EKF, feedforward on).
    #[serde(default)]
    pub control: ControlSetup,
    /// `[disturbances]` table (default: none).
    #[serde(default)]
    pub disturbances: Disturbances,
    /// `[wind]` table: mean wind and Dryden turbulence (default: calm). Only an airframe with
    /// `[aero] model = "full"` feels it.
    #[serde(default)]
    pub wind: crate::dynamics::wind::WindSetup,
    /// `[models]` table: model files replacing the embedded defaults.
    #[serde(default)]
    pub models: ModelFiles,
    /// Land on the robot ([`LandingSetup`]); absent: hold the set point for `duration_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub landing: Option<LandingSetup>,
    /// Directory model paths are relative to (set on load, not read from the file).
    #[serde(skip)]
    pub base_dir: Option<PathBuf>,
}

fn yes() -> bool {
    true
}
fn ekf() -> InputSource {
    InputSource::Ekf
}
fn dt() -> f64 {
    1e-3
}
fn settle() -> f64 {
    5.0
}
fn truth_noise() -> f64 {
    0.1
}

impl Validate for Scenario {
    fn validate(&self) -> Result<(), FieldError> {
        if self.name.trim().is_empty() {
            return Err(FieldError::new("name", "must not be empty"));
        }
        params::in_range("duration_s", self.duration_s, 0.01, 86_400.0)?;
        params::in_range("dt_s", self.dt_s, 1e-5, 0.01)?;
        params::non_negative("settle_s", self.settle_s)?;
        if let Some(t) = self.tail_s {
            params::positive("tail_s", t)?;
        }
        for (i, x) in self.quad.start_ned_m.iter().enumerate() {
            let m = crate::limits::MAX_START_POSITION_M;
            params::in_range(&format!("quad.start_ned_m[{i}]"), *x, -m, m)?;
        }
        params::finite("quad.yaw_deg", self.quad.yaw_deg)?;
        params::in_range("quad.height_m", self.quad.height_m, 0.3, 50.0)?;
        if let Some([t, h]) = self.quad.height_step {
            params::non_negative("quad.height_step[0]", t)?;
            params::in_range("quad.height_step[1]", h, 0.3, 50.0)?;
        }
        for (i, x) in self.robot.start_ne_m.iter().enumerate() {
            let m = crate::limits::MAX_START_POSITION_M;
            params::in_range(&format!("robot.start_ne_m[{i}]"), *x, -m, m)?;
        }
        params::finite("robot.heading_deg", self.robot.heading_deg)?;
        params::nested("robot.trajectory", self.robot.trajectory.validate())?;
        params::in_range("camera.rate_hz", self.camera.rate_hz, 0.1, 1000.0)?;
        params::in_range("camera.latency_s", self.camera.latency_s, 0.0, 1.0)?;
        if let Some(r) = self.camera.resolution {
            // The CLI's `--resolution` range (`parse_resolution`).
            for (i, side) in r.iter().enumerate() {
                params::in_range(
                    &format!("camera.resolution[{i}]"),
                    *side as f64,
                    16.0,
                    8192.0,
                )?;
            }
        }
        for (i, w) in self.camera.blackout_s.iter().enumerate() {
            params::all_finite(&format!("camera.blackout_s[{i}]"), w)?;
            if w[1] <= w[0] {
                return Err(FieldError::new(
                    format!("camera.blackout_s[{i}]"),
                    "end must follow start",
                ));
            }
        }
        params::non_negative("detector.truth_noise_px", self.detector.truth_noise_px)?;
        for (i, g) in self.disturbances.gusts.iter().enumerate() {
            params::non_negative(&format!("disturbances.gusts[{i}].start_s"), g.start_s)?;
            params::positive(&format!("disturbances.gusts[{i}].duration_s"), g.duration_s)?;
            for (k, f) in g.force_ned_n.iter().enumerate() {
                params::in_range(
                    &format!("disturbances.gusts[{i}].force_ned_n[{k}]"),
                    *f,
                    -crate::limits::MAX_GUST_FORCE_N,
                    crate::limits::MAX_GUST_FORCE_N,
                )?;
            }
        }
        if let Some(b) = &self.disturbances.gyro_bias_radps {
            params::all_finite("disturbances.gyro_bias_radps", b)?;
        }
        if let Some(b) = &self.disturbances.accel_bias_mps2 {
            params::all_finite("disturbances.accel_bias_mps2", b)?;
        }
        self.wind.validate()?;
        if let Some(l) = &self.landing {
            l.validate()?;
        }
        Ok(())
    }
}

impl Scenario {
    /// An embedded scenario by name, or a scenario file by path.
    pub fn resolve(name_or_path: &str) -> Result<Self, ParamError> {
        let path = Path::new(name_or_path);
        // A name with a path separator or a `.toml` ending is a file, never an embedded name.
        let looks_like_file =
            name_or_path.contains(std::path::MAIN_SEPARATOR) || name_or_path.ends_with(".toml");
        if path.exists() || looks_like_file {
            let mut s: Scenario = params::load_plain(path)?;
            s.base_dir = path.parent().map(Path::to_path_buf);
            return Ok(s);
        }
        let text = EMBEDDED_SCENARIOS
            .iter()
            .find(|(n, _)| *n == name_or_path)
            .map(|(_, t)| *t)
            .ok_or_else(|| {
                ParamError::UnknownEmbedded(
                    name_or_path.to_string(),
                    EMBEDDED_SCENARIOS
                        .iter()
                        .map(|(n, _)| *n)
                        .collect::<Vec<_>>()
                        .join(", "),
                )
            })?;
        params::parse_plain(
            text,
            &Path::new("<embedded>/models/scenarios").join(format!("{name_or_path}.toml")),
        )
    }

    /// Path of an optional model file, relative to the scenario's directory.
    pub(crate) fn model_path(&self, p: &Option<PathBuf>) -> Option<PathBuf> {
        p.as_ref().map(|p| match &self.base_dir {
            Some(d) if p.is_relative() => d.join(p),
            _ => p.clone(),
        })
    }

    /// The height set point at time `t_s`.
    pub(crate) fn height_setpoint(&self, t_s: f64) -> f64 {
        match self.quad.height_step {
            Some([t, h]) if t_s >= t => h,
            _ => self.quad.height_m,
        }
    }

    /// The gust force in force at `t_s`.
    pub(crate) fn disturbance_at(&self, t_s: f64) -> nalgebra::Vector3<f64> {
        self.disturbances
            .gusts
            .iter()
            .filter(|g| t_s >= g.start_s && t_s < g.start_s + g.duration_s)
            .fold(nalgebra::Vector3::zeros(), |acc, g| {
                acc + nalgebra::Vector3::from(g.force_ned_n)
            })
    }

    /// Whether `t_s` falls in one of the camera's blackout windows.
    pub(crate) fn in_blackout(&self, t_s: f64) -> bool {
        self.camera
            .blackout_s
            .iter()
            .any(|w| t_s >= w[0] && t_s < w[1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_embedded_scenario_parses() {
        for (name, _) in EMBEDDED_SCENARIOS {
            let s = Scenario::resolve(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(&s.name, name);
        }
    }

    #[test]
    fn landing_table_is_checked_field_by_field() {
        let land = Scenario::resolve("land").expect("land");
        assert!(land.landing.is_some());
        assert!(Scenario::resolve("hover").expect("hover").landing.is_none());
        let text = EMBEDDED_SCENARIOS
            .iter()
            .find(|(n, _)| *n == "land")
            .map(|(_, t)| *t)
            .expect("land");
        let bad = text.replace("final_height_m = 0.25", "final_height_m = 0.1");
        let err = params::parse_plain::<Scenario>(&bad, Path::new("land.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("landing.supervisor.final_height_m") && err.contains("feet_below_cg_m"),
            "{err}"
        );
        let bad = text.replace("max_attempts = 3", "max_attempts = 0");
        let err = params::parse_plain::<Scenario>(&bad, Path::new("land.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("landing.supervisor.max_attempts"), "{err}");
    }

    #[test]
    fn bad_scenario_names_the_field() {
        let text = EMBEDDED_SCENARIOS[0]
            .1
            .replace("rate_hz = 30.0", "rate_hz = -30.0");
        let err = params::parse_plain::<Scenario>(&text, Path::new("bad.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("bad.toml") && err.contains("camera.rate_hz"),
            "{err}"
        );
        let err = Scenario::resolve("no-such-scenario")
            .unwrap_err()
            .to_string();
        assert!(err.contains("circle"), "lists the known scenarios: {err}");
    }
}
