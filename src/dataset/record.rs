//! `tagloop record`: runs the closed-loop simulation and writes every camera frame (the image
//! the detector saw, with its tag truth), every IMU and altimeter sample, the ground truth
//! and the target at the IMU rate with a [`SequenceWriter`] (see [`super`]'s design note).
//! The simulation is observed through [`SimObserver`], so the recorded run is bit-identical
//! to an unrecorded one.

use super::format::{ns_from_s, CameraSensor, DatasetMeta, ImuSensor, FORMAT_VERSION};
use super::{
    DatasetError, GroundTruthRecord, ImuRecord, SequenceWriter, TagTruthRecord, TargetRecord,
    WriteSummary,
};
use crate::camera::FrameTruth;
use crate::chain::ChainError;
use crate::dynamics::{QuadState, Robot};
use crate::sensors::{AltimeterSample, ImuSample};
use crate::sim::{Models, Scenario, Sim, SimObserver, SimOptions};
use image::GrayImage;
use std::path::Path;
use thiserror::Error;

/// Why a recording cannot run or finish.
#[derive(Debug, Error)]
pub enum RecordError {
    /// The simulation cannot be built or fails.
    #[error(transparent)]
    Sim(#[from] ChainError),
    /// The sequence cannot be written.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The settings cannot make a sequence (the `truth` detector, too few frames).
    #[error("record: {0}")]
    Invalid(String),
}

/// Fewest camera frames a recording may hold (`eval` needs frames to fuse and IMU samples
/// between them; a shorter run would write a sequence nothing can use).
pub const MIN_RECORD_FRAMES: u32 = 10;

/// Recording settings beyond the scenario.
#[derive(Debug, Clone, Default)]
pub struct RecordOptions {
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Ends the recording at the next step once set (SIGINT, SIGTERM); what was written is a
    /// readable, shorter sequence.
    pub stop: crate::interrupt::StopFlag,
}

/// What a recording wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecordSummary {
    /// Scenario name.
    pub scenario: String,
    /// Seed of the run.
    pub seed: u64,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Image size `[W, H]`, px.
    pub resolution: [u32; 2],
    /// Rows and frames written per stream.
    pub written: WriteSummary,
    /// Whether a stop request ended the recording early (`duration_s` is then the simulated
    /// time recorded).
    pub interrupted: bool,
}

/// Writes each observed item; keeps the first error (the run stops at the next step).
struct Recorder {
    w: SequenceWriter,
    error: Option<DatasetError>,
    tag_id: u32,
    plate_height_m: f64,
    gyro_bias_radps: [f64; 3],
    accel_bias_mps2: [f64; 3],
}

impl Recorder {
    fn keep(&mut self, r: Result<(), DatasetError>) {
        if let (Err(e), None) = (r, &self.error) {
            self.error = Some(e);
        }
    }

    fn time(&mut self, t_s: f64, what: &str) -> Option<u64> {
        let t = ns_from_s(t_s);
        if t.is_none() {
            self.keep(Err(DatasetError::Invalid {
                file: what.into(),
                reason: format!("time {t_s} s is not a valid timestamp"),
            }));
        }
        t
    }
}

impl SimObserver for Recorder {
    fn imu(&mut self, s: &ImuSample) {
        if self.error.is_some() {
            return;
        }
        match ImuRecord::from_sample(s) {
            Some(r) => {
                let res = self.w.write_imu(&r);
                self.keep(res)
            }
            None => {
                self.time(s.t_s, "imu0");
            }
        }
    }

    fn altimeter(&mut self, s: &AltimeterSample) {
        if self.error.is_some() {
            return;
        }
        if let Some(t) = self.time(s.t_s, "altimeter0") {
            let res = self.w.write_altimeter(t, s.range_m);
            self.keep(res);
        }
    }

    fn frame(&mut self, t_s: f64, image: &GrayImage, truth: &FrameTruth) {
        if self.error.is_some() {
            return;
        }
        let Some(t_ns) = self.time(t_s, "cam0") else {
            return;
        };
        let tag = TagTruthRecord {
            t_ns,
            id: self.tag_id,
            corners_px: truth.corners,
            center_px: truth.center,
            size_px: truth.size_px,
            heading_rad: truth.heading_rad,
            visible: truth.visible,
        };
        let res = self.w.write_tag_truth(&tag);
        self.keep(res);
        if self.error.is_none() {
            let res = self
                .w
                .write_frame(t_ns, image.width(), image.height(), image.as_raw());
            self.keep(res);
        }
    }

    fn imu_errors(&mut self, _t_s: f64, e: &crate::sensors::ImuErrors) {
        self.gyro_bias_radps = e.gyro_bias_radps.into();
        self.accel_bias_mps2 = e.accel_bias_mps2.into();
    }

    fn truth(&mut self, t_s: f64, quad: &QuadState, robot: &Robot) {
        if self.error.is_some() {
            return;
        }
        let Some(t_ns) = self.time(t_s, "state_groundtruth_estimate0") else {
            return;
        };
        let gt = GroundTruthRecord::from_quad_state(
            t_ns,
            quad,
            self.gyro_bias_radps,
            self.accel_bias_mps2,
        );
        let res = self.w.write_ground_truth(&gt);
        self.keep(res);
        let tg = TargetRecord::from_robot(t_ns, &robot.state, &robot.input, self.plate_height_m);
        let res = self.w.write_target(&tg);
        self.keep(res);
    }
}

/// Runs `scenario` and records it into `out` (which must not exist or be empty).
pub fn record(
    scenario: Scenario,
    out: &Path,
    opts: &RecordOptions,
) -> Result<RecordSummary, RecordError> {
    record_observed(scenario, out, opts, &mut crate::sim::NoObserver)
}

/// [`record`], also showing the run to `extra` (e.g. `record --mcap`).
pub fn record_observed(
    scenario: Scenario,
    out: &Path,
    opts: &RecordOptions,
    extra: &mut dyn SimObserver,
) -> Result<RecordSummary, RecordError> {
    if scenario.detector.name == crate::detect::DetectorKind::Truth {
        return Err(RecordError::Invalid(
            "the `truth` detector renders no images; record with apriltag or opencv".into(),
        ));
    }
    let frames = scenario.duration_s * scenario.camera.rate_hz;
    // Written so that a NaN count is refused too.
    if frames.is_nan() || frames < MIN_RECORD_FRAMES as f64 {
        return Err(RecordError::Invalid(format!(
            "duration {} s (--duration or the scenario's duration_s) holds {frames:.2} frames at \
             camera.rate_hz {} Hz; a sequence needs at least {MIN_RECORD_FRAMES} frames, so at \
             least {:.3} s",
            scenario.duration_s,
            scenario.camera.rate_hz,
            MIN_RECORD_FRAMES as f64 / scenario.camera.rate_hz
        )));
    }
    let models = Models::for_scenario(&scenario).map_err(ChainError::from)?;
    let mut sim = Sim::new(scenario, models, SimOptions::default())?;
    let s = &sim.scenario;
    let m = &sim.models;
    let comment = format!(
        "tagloop record: scenario {}, seed {}, detector {}, duration {} s, feedforward {}",
        s.name, s.seed, s.detector.name, s.duration_s, s.control.feedforward
    );
    let meta = DatasetMeta {
        format_version: FORMAT_VERSION,
        world_frame: "NED".into(),
        tag_family: match m.target.tag_family {
            crate::camera::TagFamily::Tag36h11 => "tag36h11",
            crate::camera::TagFamily::BlackSquare => "black_square",
        }
        .into(),
        tag_id: m.target.tag_id,
        tag_size_m: m.target.tag_size_m,
        plate_height_m: m.target.plate_height_m,
        gravity_mps2: m.airframe.gravity_mps2,
        extra_tags: m.target.extra_tags.clone(),
        comment: comment.clone(),
    };
    let cam = CameraSensor::from_camera(sim.camera(), s.camera.rate_hz, "tagloop software camera");
    let imu = ImuSensor::from_params(&m.sensors, "tagloop simulated IMU");
    let writer = SequenceWriter::create(out, &meta, &cam, &imu)?;
    let mut rec = Recorder {
        w: writer,
        error: None,
        tag_id: m.target.tag_id,
        plate_height_m: m.target.plate_height_m,
        gyro_bias_radps: m.sensors.gyro.bias_radps,
        accel_bias_mps2: m.sensors.accel.bias_mps2,
    };
    let total = sim.total_steps();
    let bar = opts.progress.then(|| {
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{prefix} [{bar:40}] {percent:>3}% record {msg} eta {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        b.set_prefix(sim.scenario.name.clone());
        b
    });
    let mut step = 0u64;
    extra.start(&sim);
    while !sim.finished() && !opts.stop.is_set() {
        sim.step_observed(&mut crate::sim::Tee(&mut rec, extra))?;
        if let Some(e) = rec.error.take() {
            return Err(e.into());
        }
        step += 1;
        if let Some(b) = &bar {
            if step.is_multiple_of(250) {
                b.set_position(step);
                b.set_message(format!("{:.1} s", sim.time_s()));
            }
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let written = rec.w.finish()?;
    let interrupted = !sim.finished();
    let s = &sim.scenario;
    Ok(RecordSummary {
        scenario: s.name.clone(),
        seed: s.seed,
        duration_s: if interrupted {
            sim.time_s()
        } else {
            s.duration_s
        },
        resolution: cam.resolution,
        written,
        interrupted,
    })
}
