//! Recorded image sequences in the EuRoC / ASL layout (`datasets/README.md` is the
//! field-by-field specification).
//!
//! - [`format`](mod@format): paths, CSV headers, the record types and frame conventions.
//! - [`write`](mod@write): [`SequenceWriter`], atomic per file.
//! - [`read`]: [`Sequence::open`], validating, never panicking; non-fatal problems become
//!   [`Problem`] records (`{file, line, reason}`).
//! - [`decode`]: [`for_each_frame_in_order`], parallel bounded-memory PNG decoding.
//! - [`tum`]: TUM trajectory files of the relative pose for `evo_ape`.
//! - [`yaml`]: the small YAML subset of `sensor.yaml` / `dataset.yaml`.
//!
//! ## How `tagloop record` and `tagloop eval` use this (design note for the CLI)
//! **record**: build [`DatasetMeta`] from `models/target.toml` + airframe gravity,
//! [`CameraSensor::from_camera`] from the resolved camera and the frame rate,
//! [`ImuSensor::from_params`] from `models/sensors.toml`; [`SequenceWriter::create`]. In the
//! sim loop: every IMU sample -> [`SequenceWriter::write_imu`] (timestamps via
//! [`format::ns_from_s`]), every altimeter sample -> [`SequenceWriter::write_altimeter`],
//! ground truth at the truth or IMU rate -> [`SequenceWriter::write_ground_truth`]
//! ([`GroundTruthRecord::from_euler`] with the NED velocity), the robot ->
//! [`SequenceWriter::write_target`] (tag centre on the plate), and per rendered frame the tag
//! truth rows -> [`SequenceWriter::write_tag_truth`] then the image ->
//! [`SequenceWriter::write_frame`] (which checkpoints every CSV). Finish with
//! [`SequenceWriter::finish`]; an interrupted run leaves a readable prefix.
//!
//! **eval**: [`Sequence::open`] (fatal errors exit non-zero with the message; `problems`
//! seeds the JSON `errors` list). Merge `seq.imu`, `seq.altimeter` and `seq.frames` by
//! timestamp; drive the EKF propagation with the IMU, coasting over `seq.imu_gaps`; consume
//! images with [`for_each_frame_in_order`] (a decode `Err` is a skipped frame: push its
//! `Problem`), run the detector and the EKF update. Pixel errors: [`Sequence::tags_at`].
//! Truth: [`Sequence::ground_truth_at`] + [`Sequence::target_at`] ->
//! [`RelativePose::from_truth`]; write `gt.tum` / `est.tum` with [`write_tum`]. `frames` =
//! [`Sequence::frames_listed`], `frames_skipped` = `seq.skipped_frames.len()` + decode
//! failures.

pub mod decode;
pub mod eval;
pub mod format;
pub mod read;
pub mod record;
pub mod tum;
pub mod write;
pub mod yaml;

pub use decode::for_each_frame_in_order;
pub use format::{
    AltimeterRecord, CameraSensor, DatasetMeta, GroundTruthRecord, ImuRecord, ImuSensor,
    TagTruthRecord, TargetRecord, FORMAT_VERSION,
};
pub use read::{
    detect_input, Frame, ImuGap, InputKind, Problem, ReadOptions, Sequence, SkippedFrame,
};
pub use tum::{write_tum, RelativePose, TumPose};
pub use write::{SequenceWriter, WriteSummary};

use std::path::PathBuf;
use thiserror::Error;

/// A fatal sequence error (reading or writing). Paths are as given by the caller.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// A file or directory cannot be read, created or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A required file or directory (the sequence root, a CSV) does not exist.
    #[error("{path}: required file or directory missing")]
    Missing {
        /// The missing path.
        path: PathBuf,
    },
    /// A YAML file is malformed (or not UTF-8).
    #[error("{path}: line {line}: {message}")]
    Yaml {
        /// The file.
        path: PathBuf,
        /// Line of the problem, 1-based (0: the whole file).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A YAML file lacks a required field.
    #[error("{path}: missing field `{field}`")]
    MissingField {
        /// The file.
        path: PathBuf,
        /// The missing field.
        field: String,
    },
    /// A YAML field has a wrong type or an implausible value.
    #[error("{path}: field `{field}`: {reason}")]
    Field {
        /// The file.
        path: PathBuf,
        /// The offending field.
        field: String,
        /// Why it is refused.
        reason: String,
    },
    /// A required stream has no usable rows (no frames listed or readable, no IMU samples).
    #[error("{path}: empty sequence: {reason}")]
    Empty {
        /// The stream's file.
        path: PathBuf,
        /// What is missing.
        reason: String,
    },
    /// An input is none of the kinds tagloop reads ([`read::InputKind`]): what was looked
    /// for and what was found.
    #[error("{path}: {reason}")]
    Unrecognized {
        /// The input.
        path: PathBuf,
        /// What was looked for and what the input holds instead.
        reason: String,
    },
    /// The writer's output directory exists and is not empty.
    #[error("{path}: exists and is not empty; a sequence is never written over another")]
    Exists {
        /// The directory.
        path: PathBuf,
    },
    /// Invalid writer input (or TUM poses); `file` names the stream.
    #[error("{file}: {reason}")]
    Invalid {
        /// The stream or file the input is for.
        file: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Not a regular file, or over its size limit (see [`crate::limits`]).
    #[error(transparent)]
    Input(crate::limits::InputError),
}

impl From<crate::limits::InputError> for DatasetError {
    fn from(e: crate::limits::InputError) -> Self {
        match e {
            crate::limits::InputError::NotFound { path } => Self::Missing { path },
            other => Self::Input(other),
        }
    }
}
