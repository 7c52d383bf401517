//! Tag detectors (AprilTag C library, OpenCV aruco): image in, tag measurements out.

use serde::{Deserialize, Serialize};

/// One detected tag, in OpenCV's pixel convention (see [`crate::camera::model`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    pub id: u32,
    /// Corners in the AprilTag library's order.
    pub corners: [[f64; 2]; 4],
    pub center: [f64; 2],
    /// `eps_s`: square root of the corner quad's area, pixels.
    pub size_px: f64,
    /// Image heading (crate-level convention), radians in (-pi, pi].
    pub heading_rad: f64,
    /// Decision margin (AprilTag) or equivalent.
    pub margin: f64,
    /// The tag touches the image border: corners and size are unreliable.
    pub border: bool,
}
