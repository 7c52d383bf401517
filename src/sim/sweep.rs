//! Parameter sweeps for Monte Carlo batches (`tagloop mc --sweep SWEEP.toml`).
//!
//! Consumes a sweep file, the scenario and its loaded models; produces, for run `j` of a
//! batch, the swept values and the scenario/models with those values applied. The values of
//! run `j` are a function of `j` alone (grid: the `j mod G`-th grid point; random: draws from
//! a generator seeded by `(sweep seed, j)`), so they do not depend on sharding.
//!
//! ```toml
//! sampling = "grid"        # or "random"
//! seed = 1                 # random sampling only
//! [params.latency_s]
//! values = [0.0, 0.03, 0.06]
//! [params.wind_north_n]
//! min = 0.0
//! max = 2.0
//! steps = 3                # grid: evenly spaced, ends included; random: uniform in [min, max]
//! ```

use super::batch::run_seed;
use super::{Models, Scenario};
use crate::dynamics::wind::Turbulence;
use crate::dynamics::Profile;
use crate::params::{FieldError, ParamError, Validate};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Parameters a sweep can vary, with what they set.
pub const PARAMETERS: &[(&str, &str)] = &[
    (
        "latency_s",
        "scenario camera.latency_s (capture-to-delivery latency), s",
    ),
    ("camera_rate_hz", "scenario camera.rate_hz"),
    (
        "resolution_width_px",
        "camera resolution width (height keeps the aspect, FOV kept), px",
    ),
    ("tag_size_m", "target tag_size_m (black border side), m"),
    (
        "robot_speed_mps",
        "robot cruise speed: the trajectory's speed_mps, or a scripted table's u1 rows scaled to settle at it, m/s",
    ),
    (
        "wind_north_n",
        "constant wind force along north over the whole run, N",
    ),
    (
        "wind_east_n",
        "constant wind force along east over the whole run, N",
    ),
    (
        "wind_down_n",
        "constant wind force along down over the whole run, N",
    ),
    (
        "wind_speed_mps",
        "scenario wind.speed_mps: mean wind, m/s (felt with airframe [aero] model = \"full\")",
    ),
    (
        "wind_from_deg",
        "scenario wind.from_deg: where the mean wind blows from, deg clockwise from north",
    ),
    (
        "turbulence",
        "scenario wind.turbulence, Dryden (MIL-F-8785C): 0 none, 1 light, 2 moderate, 3 severe",
    ),
    (
        "robot_path",
        "robot path at the trajectory's cruise speed, from rest at 0.5 m/s^2: 0 straight, \
         1 turning at 0.3 rad/s, 2 braking stop-and-go (go 3 s, stop 2 s, 1.5 m/s^2)",
    ),
    (
        "sensor_set",
        "0 the shipped sensors and camera, 1 datasets/imperfect's sensors.toml and camera.toml",
    ),
    (
        "read_noise_dn",
        "camera sensor.read_noise.sigma_dn (switched on), DN",
    ),
    (
        "gyro_noise_density_radps_per_sqrt_hz",
        "sensors gyro.noise_radps, all three axes, rad/s",
    ),
    (
        "accel_noise_density_mps2_per_sqrt_hz",
        "sensors accel.noise_mps2, all three axes, m/s^2",
    ),
    (
        "gains.zeta",
        "gains design.zeta (damping ratio of every loop)",
    ),
    (
        "gains.bandwidth_separation",
        "gains design.bandwidth_separation",
    ),
    ("gains.ki_ratio", "gains design.ki_ratio"),
    ("gains.max_tilt_deg", "gains design.max_tilt_deg"),
];

/// What is wrong with a sweep: the file itself (a [`ParamError`] naming the file and field),
/// or a value that the models refuse for a run.
#[derive(Debug, Error)]
pub enum SweepError {
    /// The sweep file cannot be read, parsed or validated.
    #[error(transparent)]
    File(#[from] ParamError),
    /// A run's swept value makes the scenario or models invalid.
    #[error(
        "{path}: run {run}: `{param}` = {} is rejected by the models: field `{field}`: {reason}",
        crate::limits::readable(*.value)
    )]
    Invalid {
        /// The sweep file.
        path: PathBuf,
        /// The run whose values are refused.
        run: u64,
        /// The swept parameter.
        param: String,
        /// Its value in that run.
        value: f64,
        /// The model or scenario field that refuses it.
        field: String,
        /// Why.
        reason: String,
    },
}

/// How a sweep picks each run's values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sampling {
    /// Run `j` takes the `j mod G`-th point of the grid of every parameter's values.
    Grid,
    /// Each parameter is drawn per run (uniform in `[min, max]`, or one of its `values`).
    Random,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ParamSpec {
    values: Option<Vec<f64>>,
    min: Option<f64>,
    max: Option<f64>,
    steps: Option<u32>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    sampling: Sampling,
    #[serde(default)]
    seed: u64,
    params: BTreeMap<String, ParamSpec>,
}

/// One swept parameter: a list of values, or a range.
#[derive(Debug, Clone, PartialEq)]
enum Axis {
    Values(Vec<f64>),
    Range { min: f64, max: f64 },
}

/// A validated sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    path: PathBuf,
    sampling: Sampling,
    seed: u64,
    /// In name order (the file's table order does not matter).
    axes: Vec<(String, Axis)>,
    text: String,
}

impl Sweep {
    /// Reads and validates the sweep file at `path`.
    pub fn load(path: &Path) -> Result<Self, SweepError> {
        let text = std::fs::read_to_string(path).map_err(|source| ParamError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates sweep text (`path` names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self, SweepError> {
        let file: SweepFile = toml::from_str(text).map_err(|e| ParamError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let field = |field: String, reason: String| {
            SweepError::File(ParamError::Field {
                path: path.to_path_buf(),
                field,
                reason,
            })
        };
        if file.params.is_empty() {
            return Err(field("params".into(), "names no parameter".into()));
        }
        let mut axes = Vec::new();
        for (name, p) in &file.params {
            let at = |f: &str| format!("params.{name}{f}");
            if !PARAMETERS.iter().any(|(n, _)| n == name) {
                let known: Vec<&str> = PARAMETERS.iter().map(|(n, _)| *n).collect();
                return Err(field(
                    at(""),
                    format!("unknown parameter (known: {})", known.join(", ")),
                ));
            }
            let axis = match (&p.values, p.min, p.max) {
                (Some(v), None, None) => {
                    if p.steps.is_some() {
                        return Err(field(at(".steps"), "only with min/max".into()));
                    }
                    if v.is_empty() {
                        return Err(field(at(".values"), "is empty".into()));
                    }
                    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                        return Err(field(
                            format!("{}[{i}]", at(".values")),
                            "not finite".into(),
                        ));
                    }
                    Axis::Values(v.clone())
                }
                (None, Some(min), Some(max)) => {
                    if !(min.is_finite() && max.is_finite() && min <= max) {
                        return Err(field(
                            at(".min"),
                            format!("min {min} and max {max} must be finite with min <= max"),
                        ));
                    }
                    match (file.sampling, p.steps) {
                        (Sampling::Grid, None) => {
                            return Err(field(at(".steps"), "a grid range needs steps".into()))
                        }
                        (Sampling::Grid, Some(n)) if !(1..=10_000).contains(&n) => {
                            return Err(field(at(".steps"), format!("{n} not in [1, 10000]")))
                        }
                        (Sampling::Grid, Some(n)) => Axis::Values(
                            (0..n)
                                .map(|i| {
                                    if n == 1 {
                                        min
                                    } else {
                                        min + (max - min) * i as f64 / (n - 1) as f64
                                    }
                                })
                                .collect(),
                        ),
                        (Sampling::Random, Some(_)) => {
                            return Err(field(
                                at(".steps"),
                                "random sampling takes no steps".into(),
                            ))
                        }
                        (Sampling::Random, None) => Axis::Range { min, max },
                    }
                }
                _ => {
                    return Err(field(
                        at(""),
                        "give either `values` or both `min` and `max`".into(),
                    ))
                }
            };
            axes.push((name.clone(), axis));
        }
        Ok(Self {
            path: path.to_path_buf(),
            sampling: file.sampling,
            seed: file.seed,
            axes,
            text: text.to_string(),
        })
    }

    /// The swept parameters' names, in column order.
    pub fn names(&self) -> Vec<String> {
        self.axes.iter().map(|(n, _)| n.clone()).collect()
    }

    /// The sweep file's text (part of the batch's configuration hash).
    pub fn text(&self) -> &str {
        &self.text
    }

    /// Number of grid points (`None` for random sampling).
    pub(crate) fn grid_points(&self) -> Option<u64> {
        (self.sampling == Sampling::Grid).then(|| {
            self.axes
                .iter()
                .map(|(_, a)| match a {
                    Axis::Values(v) => v.len() as u64,
                    Axis::Range { .. } => 1,
                })
                .product()
        })
    }

    /// The values of run `run`: grid point `run mod G` (the last-named parameter varies
    /// fastest), or independent draws seeded by `(seed, run)`.
    pub fn point(&self, run: u64) -> Vec<(String, f64)> {
        match self.sampling {
            Sampling::Grid => {
                let mut k = run % self.grid_points().unwrap_or(1).max(1);
                let mut out = vec![(String::new(), 0.0); self.axes.len()];
                for (i, (name, axis)) in self.axes.iter().enumerate().rev() {
                    let v = match axis {
                        Axis::Values(v) => {
                            let n = v.len() as u64;
                            let x = v[(k % n) as usize];
                            k /= n;
                            x
                        }
                        Axis::Range { min, .. } => *min,
                    };
                    out[i] = (name.clone(), v);
                }
                out
            }
            Sampling::Random => {
                let mut rng = ChaCha8Rng::seed_from_u64(run_seed(self.seed, run));
                self.axes
                    .iter()
                    .map(|(name, axis)| {
                        let v = match axis {
                            Axis::Values(v) => v[rng.gen_range(0..v.len())],
                            Axis::Range { min, max } => min + (max - min) * rng.gen::<f64>(),
                        };
                        (name.clone(), v)
                    })
                    .collect()
            }
        }
    }

    /// Applies run `run`'s values to the scenario and models, and validates the result (an
    /// error names the sweep file, the run, the parameter and the model field that refused).
    pub fn apply(
        &self,
        run: u64,
        values: &[(String, f64)],
        scenario: &mut Scenario,
        models: &mut Models,
    ) -> Result<(), SweepError> {
        // The path is laid at the cruise speed the other parameters (robot_speed_mps) leave.
        let (path, rest): (Vec<_>, Vec<_>) = values.iter().partition(|(n, _)| n == "robot_path");
        for (name, v) in rest.into_iter().chain(path) {
            let refuse = |e: FieldError| SweepError::Invalid {
                path: self.path.clone(),
                run,
                param: name.clone(),
                value: *v,
                field: e.field,
                reason: e.reason,
            };
            apply_one(name, *v, scenario, models).map_err(refuse)?;
            let check = scenario
                .validate()
                .and_then(|_| models.camera.validate())
                .and_then(|_| models.target.validate())
                .and_then(|_| models.sensors.validate())
                .and_then(|_| models.gains.validate());
            check.map_err(refuse)?;
        }
        Ok(())
    }
}

/// `datasets/imperfect`'s IMU and sonar (every imperfection on), for `sensor_set = 1`.
const IMPERFECT_SENSORS: &str = include_str!("../../datasets/imperfect/sensors.toml");
/// `datasets/imperfect`'s lens (EuRoC-like distortion), for `sensor_set = 1`.
const IMPERFECT_CAMERA: &str = include_str!("../../datasets/imperfect/camera.toml");

/// Yaw rate of the turning path, rad/s.
pub const TURN_RATE_RADPS: f64 = 0.3;
/// Acceleration of the paths' start from rest, m/s^2 (as `land-moving`).
const PATH_ACCEL_MPS2: f64 = 0.5;

/// The sweep's robot paths at cruise speed `v_mps`: 0 straight, 1 turning at
/// [`TURN_RATE_RADPS`], 2 stop-and-go; the first two from rest at 0.5 m/s^2.
fn robot_path(code: u32, v_mps: f64) -> Result<Profile, FieldError> {
    let ramp_s = v_mps.abs() / PATH_ACCEL_MPS2;
    let accel = PATH_ACCEL_MPS2.copysign(v_mps);
    let scripted = |u2: f64| {
        let table = if ramp_s > 0.0 {
            vec![[0.0, accel, u2], [ramp_s, 0.0, u2]]
        } else {
            vec![[0.0, 0.0, u2]]
        };
        Profile::Scripted {
            initial_speed_mps: 0.0,
            table,
        }
    };
    let p = match code {
        0 => scripted(0.0),
        1 => scripted(TURN_RATE_RADPS),
        _ => Profile::StopAndGo {
            speed_mps: v_mps.max(0.0),
            accel_mps2: 1.5,
            go_s: 3.0,
            stop_s: 2.0,
        },
    };
    p.validate()?;
    Ok(p)
}

fn whole(name: &str, v: f64, lo: f64, hi: f64) -> Result<u32, FieldError> {
    if v.fract() != 0.0 || !(lo..=hi).contains(&v) {
        return Err(FieldError::new(
            name,
            format!("{v} is not a whole number in [{lo}, {hi}]"),
        ));
    }
    Ok(v as u32)
}

/// Sets one parameter; range checks beyond these are the models' own validation.
fn apply_one(name: &str, v: f64, s: &mut Scenario, m: &mut Models) -> Result<(), FieldError> {
    let wind = |s: &mut Scenario, axis: usize| {
        let mut f = [0.0; 3];
        f[axis] = v;
        s.disturbances.gusts.push(super::scenario::Gust {
            start_s: 0.0,
            duration_s: s.duration_s + 1.0,
            force_ned_n: f,
        });
    };
    match name {
        "latency_s" => s.camera.latency_s = v,
        "camera_rate_hz" => s.camera.rate_hz = v,
        "resolution_width_px" => {
            let w = whole("resolution_width_px", v, 16.0, 8192.0)?;
            let k = &m.camera.intrinsics;
            let h = (w as f64 * k.height as f64 / k.width as f64)
                .round()
                .max(16.0) as u32;
            m.camera = m.camera.with_resolution(w, h);
            s.camera.resolution = Some([w, h]);
        }
        "tag_size_m" => m.target.tag_size_m = v,
        "robot_speed_mps" => s.robot.trajectory = s.robot.trajectory.with_cruise_speed(v)?,
        "wind_north_n" => wind(s, 0),
        "wind_east_n" => wind(s, 1),
        "wind_down_n" => wind(s, 2),
        "wind_speed_mps" => s.wind.speed_mps = v,
        "wind_from_deg" => s.wind.from_deg = v,
        "turbulence" => {
            s.wind.turbulence = Turbulence::from_code(v).ok_or_else(|| {
                FieldError::new(
                    "wind.turbulence",
                    format!("{v} is not a level code (0 none, 1 light, 2 moderate, 3 severe)"),
                )
            })?
        }
        "robot_path" => {
            let code = whole("robot_path", v, 0.0, 2.0)?;
            s.robot.trajectory = robot_path(code, s.robot.trajectory.cruise_speed())?;
        }
        "sensor_set" => match whole("sensor_set", v, 0.0, 1.0)? {
            0 => {}
            _ => {
                let sensors = Path::new("<embedded>/datasets/imperfect/sensors.toml");
                m.sensors = crate::params::parse(IMPERFECT_SENSORS, sensors)
                    .map_err(|e| FieldError::new("sensor_set", e.to_string()))?;
                let camera = Path::new("<embedded>/datasets/imperfect/camera.toml");
                let c: crate::camera::CameraParams = crate::params::parse(IMPERFECT_CAMERA, camera)
                    .map_err(|e| FieldError::new("sensor_set", e.to_string()))?;
                let c = match s.camera.resolution {
                    Some([w, h]) => c.with_resolution(w, h),
                    None => c,
                };
                m.camera = if s.camera.noise { c } else { c.without_noise() };
            }
        },
        "read_noise_dn" => {
            m.camera.sensor.read_noise.enabled = true;
            m.camera.sensor.read_noise.sigma_dn = v;
        }
        "gyro_noise_density_radps_per_sqrt_hz" => {
            m.sensors.gyro.noise_density_radps_per_sqrt_hz = [v; 3]
        }
        "accel_noise_density_mps2_per_sqrt_hz" => {
            m.sensors.accel.noise_density_mps2_per_sqrt_hz = [v; 3]
        }
        "gains.zeta" => m.gains.design.zeta = v,
        "gains.bandwidth_separation" => m.gains.design.bandwidth_separation = v,
        "gains.ki_ratio" => m.gains.design.ki_ratio = v,
        "gains.max_tilt_deg" => m.gains.design.max_tilt_deg = v,
        other => return Err(FieldError::new(other, "unknown parameter")),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Sweep, SweepError> {
        Sweep::parse(text, Path::new("sweep.toml"))
    }

    #[test]
    fn grid_enumerates_every_combination() {
        let s = parse(
            "sampling = \"grid\"\n[params.latency_s]\nvalues = [0.0, 0.05]\n\
             [params.wind_north_n]\nmin = 0.0\nmax = 2.0\nsteps = 3\n",
        )
        .unwrap();
        assert_eq!(s.grid_points(), Some(6));
        let pts: Vec<Vec<f64>> = (0..6)
            .map(|j| s.point(j).iter().map(|(_, v)| *v).collect())
            .collect();
        assert_eq!(pts[0], vec![0.0, 0.0]);
        assert_eq!(pts[1], vec![0.0, 1.0]);
        assert_eq!(pts[5], vec![0.05, 2.0]);
        // Wraps: run 6 repeats point 0 (with another seed).
        assert_eq!(s.point(6), s.point(0));
    }

    #[test]
    fn random_draws_are_per_run_and_in_range() {
        let s =
            parse("sampling = \"random\"\nseed = 3\n[params.tag_size_m]\nmin = 0.2\nmax = 0.3\n")
                .unwrap();
        let a = s.point(17);
        assert_eq!(a, s.point(17));
        assert_ne!(a, s.point(18));
        for j in 0..200 {
            let v = s.point(j)[0].1;
            assert!((0.2..=0.3).contains(&v), "{v}");
        }
    }

    #[test]
    fn errors_name_the_field() {
        let e = parse("sampling = \"grid\"\n[params.latency]\nvalues = [1.0]\n").unwrap_err();
        assert!(
            e.to_string().contains("params.latency") && e.to_string().contains("known"),
            "{e}"
        );
        let e =
            parse("sampling = \"grid\"\n[params.latency_s]\nmin = 0.0\nmax = 1.0\n").unwrap_err();
        assert!(e.to_string().contains("params.latency_s.steps"), "{e}");
        let e =
            parse("sampling = \"random\"\n[params.latency_s]\nmin = 2.0\nmax = 1.0\n").unwrap_err();
        assert!(e.to_string().contains("min <= max"), "{e}");
        let e = parse("sampling = \"grid\"\n[params]\n").unwrap_err();
        assert!(e.to_string().contains("names no parameter"), "{e}");
        let e = parse("sampling = \"sobol\"\n[params.latency_s]\nvalues = [1.0]\n").unwrap_err();
        assert!(e.to_string().starts_with("sweep.toml:"), "{e}");
    }

    #[test]
    fn model_validation_refuses_bad_values() {
        let s = parse("sampling = \"grid\"\n[params.latency_s]\nvalues = [5.0]\n").unwrap();
        let mut sc = Scenario::resolve("hover").unwrap();
        let mut m = Models::for_scenario(&sc).unwrap();
        let vals = s.point(0);
        let e = s.apply(0, &vals, &mut sc, &mut m).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("latency_s") && msg.contains("camera.latency_s"),
            "{msg}"
        );
        let s =
            parse("sampling = \"grid\"\n[params.resolution_width_px]\nvalues = [320.5]\n").unwrap();
        let e = s.apply(0, &s.point(0), &mut sc, &mut m).unwrap_err();
        assert!(e.to_string().contains("whole number"), "{e}");
    }

    #[test]
    fn every_parameter_applies() {
        for (name, _) in PARAMETERS {
            // Hover's robot stands still, which `robot_speed_mps` refuses (its own test).
            let base = if matches!(*name, "robot_speed_mps" | "robot_path") {
                "land-moving"
            } else {
                "hover"
            };
            let mut sc = Scenario::resolve(base).unwrap();
            let mut m = Models::for_scenario(&sc).unwrap();
            let before = (format!("{sc:?}"), format!("{m:?}"));
            let v = match *name {
                "resolution_width_px" => 320.0,
                "camera_rate_hz" => 20.0,
                "latency_s" => 0.05,
                "tag_size_m" => 0.2,
                "robot_speed_mps" => 1.5,
                "wind_speed_mps" => 3.0,
                "turbulence" | "sensor_set" => 1.0,
                "robot_path" => 1.0,
                "gains.zeta" => 0.8,
                "gains.bandwidth_separation" => 6.0,
                "gains.ki_ratio" => 0.05,
                "gains.max_tilt_deg" => 20.0,
                _ => 0.01,
            };
            let s = parse(&format!(
                "sampling = \"grid\"\n[params.\"{name}\"]\nvalues = [{v:?}]\n"
            ))
            .unwrap();
            s.apply(0, &s.point(0), &mut sc, &mut m)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_ne!(
                before,
                (format!("{sc:?}"), format!("{m:?}")),
                "{name} changed nothing"
            );
        }
    }
}
