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
    /// Camera images (`sensor_msgs/Image` or `sensor_msgs/CompressedImage`).
    pub image: String,
    /// Camera calibration (`sensor_msgs/CameraInfo`).
    pub camera_info: String,
    /// IMU readings (`sensor_msgs/Imu`).
    pub imu: String,
    /// Altimeter readings (`sensor_msgs/Range`).
    pub range: String,
    /// The quadrotor's ground truth (`nav_msgs/Odometry`).
    pub truth: String,
    /// The ground robot's odometry (`nav_msgs/Odometry`; its pose is the tag centre).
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

impl Topics {
    /// Every topic with the flag that sets it, in a fixed order.
    pub fn named(&self) -> [(&'static str, &str); 6] {
        [
            ("--image-topic", &self.image),
            ("--camera-info-topic", &self.camera_info),
            ("--imu-topic", &self.imu),
            ("--range-topic", &self.range),
            ("--truth-topic", &self.truth),
            ("--target-topic", &self.target),
        ]
    }

    /// Refuses an empty topic name, one with white space, and two streams (or a stream and
    /// `/tf_static`) on one topic: a topic carries one message type.
    pub fn check(&self) -> Result<(), String> {
        let named = self.named();
        for (i, (flag, topic)) in named.iter().enumerate() {
            if topic.is_empty() {
                return Err(format!("{flag} is empty: a topic needs a name"));
            }
            if topic.chars().any(char::is_whitespace) {
                return Err(format!("{flag} `{topic}` contains white space"));
            }
            if *topic == TF_STATIC {
                return Err(format!("{flag} `{topic}` is the static transforms' topic"));
            }
            if let Some((other, _)) = named[..i].iter().find(|(_, t)| t == topic) {
                return Err(format!(
                    "{flag} and {other} are both `{topic}`: a topic carries one message type"
                ));
            }
        }
        Ok(())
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

/// Errors importing, exporting or evaluating a bag; they name the file.
#[derive(Debug, Error)]
pub enum BagError {
    /// Reading or writing `path` fails (the bag, the output, the temporary directory).
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// No message of the bag could be read (its storage files are damaged or not bags).
    #[error("{path}: no message could be read: {reason}")]
    NotMcap {
        /// The bag.
        path: PathBuf,
        /// Why it cannot be read.
        reason: String,
    },
    /// The bag or the output cannot be used: a required stream or tag setting is missing,
    /// the camera model is unsupported, the output is a directory, a frame cannot be encoded.
    #[error("{path}: {reason}")]
    Invalid {
        /// The bag (import) or the output (export).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The output exists and `--force` was not given.
    #[error("{path}: exists; pass --force to overwrite it")]
    Exists {
        /// The output file.
        path: PathBuf,
    },
    /// Reading or writing the EuRoC sequence fails.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// Evaluating the imported sequence fails.
    #[error(transparent)]
    Eval(#[from] crate::dataset::eval::EvalError),
    /// The MCAP writer fails.
    #[error("MCAP: {0}")]
    Mcap(#[from] ::mcap::McapError),
}
