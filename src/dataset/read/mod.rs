//! [`Sequence::open`]: reads and validates a sequence without decoding its images.
//!
//! Fatal (an `Err`): the root or a required file missing (`cam0/data.csv`, `cam0/sensor.yaml`,
//! `imu0/data.csv`, `imu0/sensor.yaml`), a `sensor.yaml` / `dataset.yaml` syntax error or
//! missing / invalid field (named), no readable frame, no IMU sample.
//!
//! Non-fatal ([`Problem`] records, the affected row or frame skipped, everything else kept):
//! malformed CSV rows (file and line), header spelling that does not match, duplicate or
//! non-monotonic timestamps, missing / truncated / wrong-size PNGs, tag rows without a frame,
//! IMU gaps over [`ReadOptions::max_imu_gap_s`]. Images are only probed here (PNG header and
//! trailing `IEND` chunk); [`Sequence::decode`] decodes one frame on demand.
//!
//! Nothing here panics on bad input: every index is checked, every number parsed with its
//! error handled (the proptest fuzz tests in `tests/it/dataset_fuzz.rs` hold it to that).

use super::format::{
    header_names, headers, paths, s_from_ns, AltimeterRecord, CameraSensor, DatasetMeta,
    GroundTruthRecord, ImuRecord, ImuSensor, TagTruthRecord, TargetRecord, FORMAT_VERSION,
};
use super::yaml::{self, Entry, Yaml};
use super::DatasetError;
use crate::frames::wrap_angle;
use crate::limits;
use image::codecs::png::PngDecoder;
use image::{ColorType, DynamicImage, GrayImage, ImageDecoder};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fs;
use std::io::{Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

mod csv;
mod open;
mod sensor;
mod streams;

pub use csv::parse_csv_rows;
use csv::{clip, keep_increasing, labels, nums, parse_num, parse_ts};
pub use open::{detect_input, probe_png, InputKind, MCAP_MAGIC, ROSBAG2_METADATA, SQLITE_MAGIC};
use sensor::read_text;
pub use sensor::{parse_camera_sensor, parse_dataset_meta, parse_imu_sensor};
pub use streams::{
    parse_altimeter_csv, parse_cam0_csv, parse_ground_truth_csv, parse_imu_csv, parse_tags_csv,
    parse_target_csv, MAX_IMU_ACCEL_MPS2, MAX_IMU_GYRO_RADPS,
};

/// A non-fatal problem: the file (relative to the sequence root), the 1-based line when the
/// file is a CSV, and what was wrong and done about it. The `errors` list of
/// `tagloop eval --json`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Problem {
    /// File relative to the sequence root.
    pub file: String,
    /// 1-based line of a CSV file; `None` for the whole file.
    pub line: Option<usize>,
    /// What is wrong and what the reader does about it.
    pub reason: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            Some(l) => write!(f, "{}:{}: {}", self.file, l, self.reason),
            None => write!(f, "{}: {}", self.file, self.reason),
        }
    }
}

/// Reader settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadOptions {
    /// IMU gaps longer than this are reported (and listed in [`Sequence::imu_gaps`]), s.
    pub max_imu_gap_s: f64,
    /// IMU gaps longer than this many nominal periods (the median sample interval) are
    /// reported too: at 200 Hz a 100 ms hole already doubles the position error. The
    /// smaller of the two thresholds applies (`f64::INFINITY` leaves only the absolute one).
    pub imu_gap_periods: f64,
    /// Check each PNG's header and end on open (two small reads per frame) so missing,
    /// truncated and wrong-size images are skipped up front rather than at decode time.
    pub probe_images: bool,
    /// Problems listed per CSV file before the rest are only counted (one summary record).
    pub max_problems_per_file: usize,
    /// Ground truth and target are interpolated only between samples this close, s.
    pub max_interp_span_s: f64,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            max_imu_gap_s: 0.5,
            imu_gap_periods: 5.0,
            probe_images: true,
            max_problems_per_file: 100,
            max_interp_span_s: 0.1,
        }
    }
}

/// One listed, probed frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Frame {
    /// Timestamp, ns.
    pub t_ns: u64,
    /// Image path relative to the sequence root (`mav0/cam0/data/<name>`).
    pub file: String,
    /// Line of `cam0/data.csv` that lists it.
    pub line: usize,
}

/// A listed frame skipped at open: its timestamp and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SkippedFrame {
    /// Timestamp, ns.
    pub t_ns: u64,
    /// Why the frame is skipped.
    pub problem: Problem,
}

/// An interval without IMU samples longer than [`ReadOptions::max_imu_gap_s`] (including
/// frames before the first or after the last IMU sample).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImuGap {
    /// Start of the gap: the last IMU sample before it (or the first frame), ns.
    pub start_ns: u64,
    /// End of the gap: the next IMU sample (or the last frame), ns.
    pub end_ns: u64,
}

/// An opened sequence. Every vector is sorted by strictly increasing timestamp (`tags` by
/// `(t_ns, id)`); optional streams are `None` when their file is absent.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// The sequence's root directory, as given.
    pub root: PathBuf,
    /// `dataset.yaml`, absent from third-party (EuRoC) sequences.
    pub meta: Option<DatasetMeta>,
    /// `mav0/cam0/sensor.yaml`.
    pub camera: CameraSensor,
    /// `mav0/imu0/sensor.yaml`.
    pub imu_sensor: ImuSensor,
    /// Frames that passed the open-time checks, in time order.
    pub frames: Vec<Frame>,
    /// Listed frames skipped at open (their problems are also in `problems`).
    pub skipped_frames: Vec<SkippedFrame>,
    /// IMU samples (`imu0`, required, never empty).
    pub imu: Vec<ImuRecord>,
    /// IMU gaps longer than the read options allow, in time order.
    pub imu_gaps: Vec<ImuGap>,
    /// Altimeter readings (`altimeter0`).
    pub altimeter: Option<Vec<AltimeterRecord>>,
    /// Ground-truth body states (`state_groundtruth_estimate0`).
    pub ground_truth: Option<Vec<GroundTruthRecord>>,
    /// Ground-robot states (`target0`).
    pub target: Option<Vec<TargetRecord>>,
    /// Renderer's tag truth per frame (`cam0/tags.csv`).
    pub tags: Option<Vec<TagTruthRecord>>,
    /// Every non-fatal problem, in the order found.
    pub problems: Vec<Problem>,
    options: ReadOptions,
}

impl Sequence {
    /// The run's clock: its epoch is the earliest sensor stamp (IMU, camera, altimeter), so
    /// that the filter's seconds, and every result, are the same whenever it was recorded.
    pub fn clock(&self) -> crate::clock::RunClock {
        let firsts = [
            self.imu.first().map(|r| r.t_ns),
            self.frames.first().map(|f| f.t_ns),
            self.altimeter
                .as_deref()
                .and_then(|a| a.first())
                .map(|r| r.t_ns),
        ];
        crate::clock::RunClock::starting_at(firsts.into_iter().flatten().min().unwrap_or(0))
    }
}

/// Collects a file's problems up to a cap, then counts.
pub struct ProblemSink {
    file: String,
    cap: usize,
    list: Vec<Problem>,
    suppressed: usize,
}

impl ProblemSink {
    /// A sink for the problems of `file` that lists at most `cap`.
    pub fn new(file: &str, cap: usize) -> Self {
        Self {
            file: file.to_string(),
            cap,
            list: Vec::new(),
            suppressed: 0,
        }
    }

    /// Records a problem at `line` (counted only, once the cap is reached).
    pub fn push(&mut self, line: Option<usize>, reason: impl Into<String>) {
        if self.list.len() < self.cap {
            self.list.push(Problem {
                file: self.file.clone(),
                line,
                reason: reason.into(),
            });
        } else {
            self.suppressed += 1;
        }
    }

    /// The listed problems, plus one summary problem counting the unlisted ones.
    pub fn finish(mut self) -> Vec<Problem> {
        if self.suppressed > 0 {
            self.list.push(Problem {
                file: self.file,
                line: None,
                reason: format!(
                    "{} further problems in this file not listed",
                    self.suppressed
                ),
            });
        }
        self.list
    }
}
