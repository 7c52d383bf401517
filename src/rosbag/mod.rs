//! ROS 2 bags in MCAP storage (as `ros2 bag record` writes them on Jazzy: profile `ros2`,
//! schema encoding `ros2msg`, message encoding `cdr`), to and from tagloop's EuRoC
//! sequences.
//!
//! - [`read`]: every message of an MCAP file, a damaged chunk or record named and skipped.
//! - [`import`]: a bag -> a EuRoC sequence ([`import::import`]), and `eval` on a bag
//!   ([`import::evaluate_bag`]: the bag imported into a temporary sequence, then the one
//!   [`crate::dataset::eval::evaluate`]).
//! - [`export`]: a EuRoC sequence -> a bag with the same messages and frames.
//! - [`msgs`] and [`cdr`]: the message types and their serialization.
//!
//! Frames follow REP-103 / REP-105 (world ENU, body FLU `base_link`, camera optical frame);
//! [`crate::rep103`] converts them to tagloop's NED / FRD, once.
//!
//! Consumes: a bag file (or a sequence). Produces: a sequence (or a bag) and a list of
//! [`crate::dataset::Problem`]s for what was skipped.

pub mod cdr;
pub mod export;
pub mod import;
pub mod msgs;
pub mod read;

use crate::dataset::DatasetError;
use std::path::PathBuf;
use thiserror::Error;

/// Default topic names (the `--*-topic` flags).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    pub image: String,
    pub camera_info: String,
    pub imu: String,
    pub range: String,
    pub truth: String,
    pub target: String,
}

impl Default for Topics {
    fn default() -> Self {
        Self {
            image: "/camera/image_raw".into(),
            camera_info: "/camera/camera_info".into(),
            imu: "/imu/data".into(),
            range: "/altimeter/range".into(),
            truth: "/ground_truth/odom".into(),
            target: "/target/odom".into(),
        }
    }
}

/// The static transforms topic.
pub const TF_STATIC: &str = "/tf_static";
/// REP-105 body frame.
pub const BODY_FRAME: &str = "base_link";
/// The world frame tagloop writes (ENU).
pub const WORLD_FRAME: &str = "map";
/// The camera frame tagloop writes (an optical frame).
pub const CAMERA_FRAME: &str = "camera_optical_frame";
/// Name of the MCAP metadata record holding tagloop's tag geometry.
pub const METADATA_NAME: &str = "tagloop";

#[derive(Debug, Error)]
pub enum BagError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file: {reason}")]
    NotMcap { path: PathBuf, reason: String },
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error("{path}: exists; pass --force to overwrite it")]
    Exists { path: PathBuf },
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Eval(#[from] crate::dataset::eval::EvalError),
    #[error("MCAP: {0}")]
    Mcap(#[from] ::mcap::McapError),
}
