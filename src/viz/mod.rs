//! A run as one MCAP file that Foxglove and Rerun open (`--mcap FILE.mcap` on `sim`,
//! `record`, `eval`, `live` and `bench latency`).
//!
//! Consumes what a run produces (camera frames, detections, the EKF, truth, commands; the
//! sim reports them through `SimObserver`); produces, stamped on the run's clock (sim time,
//! or the recording's stamps):
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/camera/image` | `foxglove.RawImage` (protobuf), `mono8` | frames at their own rate ([`sim::FrameOptions::image_rate_hz`]): in a sim the detector's view by default ([`sim::FrameMode`]) |
//! | `/camera/image_full` | `foxglove.RawImage`, `mono8` | a sim's occasional whole frame ([`sim::FrameOptions`]) |
//! | `/camera/calibration` | `foxglove.CameraCalibration`, `plumb_bob` | with the first frame and on a change |
//! | `/camera/detections` | `foxglove.ImageAnnotations` | every frame: tag quad (green), centre (red), heading arrow (yellow), ROI box (blue), EKF-predicted tag (magenta), true centre (cyan) |
//! | `/tf` | `foxglove.FrameTransforms` | `world` (ENU) -> `quad` (truth, FLU), `quad_estimate`, `robot` (tag centre); `quad` -> `camera` (optical) |
//! | `/estimate/state`, `/truth/state`, `/control/command`, `/nis`, `/latency` | JSON schema | named fields with units in the names |
//! | `/landing_target` | JSON schema | `live`: the `LANDING_TARGET` of each frame with the tag ([`LiveMcap`]) |
//! | `/camera/image/detections` | `foxglove.PointCloud` | the overlay as points in the camera frame ([`overlay_points`]), for Rerun |
//! | `/series/<topic>` | `sensor_msgs/msg/JointState` (CDR) | each JSON message's fields as named numbers ([`series_topic`]), for Rerun |
//!
//! The viewers work in REP-103 frames, so `/tf` is ENU / FLU (converted by
//! [`crate::rep103`]); the JSON topics keep tagloop's conventions (NED, FRD, the relative
//! state of `src/lib.rs`). Annotation pixels are shifted by half a pixel: Foxglove's origin
//! is the top-left corner of the top-left pixel, tagloop's (OpenCV's) its centre. The
//! run's configuration is an MCAP metadata record named `tagloop`. Rerun's MCAP loader
//! decodes neither `foxglove.ImageAnnotations` nor JSON, so the overlay and the JSON fields
//! are written a second time in schemas it does decode.

mod eval;
mod json;
mod live;
mod messages;
pub mod sim;
mod writer;

pub use eval::EvalMcap;
pub use json::{config_entries, state_fields, write_estimate, write_latency, write_truth, Field};
pub use live::LiveMcap;
pub use messages::{
    annotations, ns, overlay_points, OVERLAY_DEPTH_M, OVERLAY_SPACING_PX, OVERLAY_TOPIC,
};
pub use sim::{FrameMode, FrameOptions, McapWritten, SimMcap};
pub use writer::{series_topic, McapRun};

// The sim's writer places the same poses on `/tf` as eval's.
use messages::Poses;

/// The items queued in `pending`, to hand to another thread as one batch; `pending` is left
/// with an emptied batch that thread handed back through `recycled` (or a new one of
/// `capacity`), so the steady state allocates none.
pub(crate) fn take_batch<T>(
    pending: &mut Vec<T>,
    recycled: &crossbeam_channel::Receiver<Vec<T>>,
    capacity: usize,
) -> Vec<T> {
    let empty = recycled
        .try_recv()
        .unwrap_or_else(|_| Vec::with_capacity(capacity));
    std::mem::replace(pending, empty)
}
use std::path::PathBuf;
use thiserror::Error;

/// The chunk compression of a run file ([`McapRun::create_with`]).
pub use ::mcap::Compression;

/// Errors writing a run's MCAP file.
#[derive(Debug, Error)]
pub enum VizError {
    /// The output exists and `--force` was not given.
    #[error("{path}: exists; pass --force to overwrite it")]
    Exists {
        /// The output file.
        path: PathBuf,
    },
    /// Creating or writing the file fails, or its writer thread stopped.
    #[error("{path}: {source}")]
    Io {
        /// The MCAP file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer fails.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The MCAP file.
        path: PathBuf,
        /// The writer's error.
        #[source]
        source: ::mcap::McapError,
    },
    /// A message cannot be encoded (protobuf error, bad image, no schema, channel ids
    /// exhausted).
    #[error("encoding {topic}: {reason}")]
    Encode {
        /// The topic of the message.
        topic: String,
        /// Why it cannot be encoded.
        reason: String,
    },
}
