//! Software downward camera (section 5.3): renders the tag on the ground robot from the
//! simulated pose and reports the analytic ground truth of every frame.

pub mod model;

pub use model::{Camera, Distortion, Intrinsics, IntrinsicsSpec, Mount};
