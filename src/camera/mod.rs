//! Software downward camera (section 5.3): renders the tag on the ground robot from the
//! simulated pose and reports the analytic ground truth of every frame.
//!
//! - [`model`]: pinhole geometry (intrinsics, distortion, mount), shared with the EKF.
//! - [`params`]: `models/camera.toml` (camera, image formation, sensor effects).
//! - [`scene`]: `models/target.toml`, the tag bitmap from the AprilTag code table, poses.
//! - [`render`]: the renderer and the per-frame ground truth ([`FrameTruth`]).

mod coverage;
pub mod model;
mod noise;
pub mod params;
pub mod render;
pub mod scene;
mod texture;

pub use model::{Camera, Distortion, Intrinsics, IntrinsicsSpec, Mount};
pub use params::{Antialias, CameraParams};
pub use render::{FrameTruth, RenderError, Renderer, TagTruth, Window};
pub use scene::{PlateTag, QuadPose, TagBitmap, TagFamily, TagGrid, TargetParams, TargetPose};
