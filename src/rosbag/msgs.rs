//! The ROS 2 (Jazzy) messages tagloop reads and writes, their CDR encoding and their
//! `ros2msg` schema text.
//!
//! Field order and types are those of the `.msg` files in `common_interfaces`,
//! `rcl_interfaces` (`builtin_interfaces/Time`) and `geometry2` (`tf2_msgs/TFMessage`)
//! for Jazzy; [`definition`] concatenates a type's definition with its dependencies the way
//! `rosbag2` does (the top-level text, then for every dependency not yet written, in sorted
//! order of the name as spelled in the field, a line of 80 `=`, `MSG: <name>`, and its text,
//! recursively). The texts here carry the fields and constants without the comments.

use super::cdr::{CdrError, CdrReader, CdrWriter};

/// `.msg` texts (fields and constants; comments left out), by `package/msg/Type`.
const DEFINITIONS: &[(&str, &str)] = &[
    ("builtin_interfaces/msg/Time", "int32 sec\nuint32 nanosec\n"),
    (
        "std_msgs/msg/Header",
        "builtin_interfaces/Time stamp\nstring frame_id\n",
    ),
    (
        "sensor_msgs/msg/Image",
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
    ),
    (
        "sensor_msgs/msg/CompressedImage",
        "std_msgs/Header header\nstring format\nuint8[] data\n",
    ),
    (
        "sensor_msgs/msg/RegionOfInterest",
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
    ),
    (
        "sensor_msgs/msg/CameraInfo",
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9]  k\nfloat64[9]  r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nRegionOfInterest roi\n",
    ),
    (
        "sensor_msgs/msg/Imu",
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n",
    ),
    (
        "sensor_msgs/msg/Range",
        "std_msgs/Header header\nuint8 ULTRASOUND=0\nuint8 INFRARED=1\nuint8 radiation_type\nfloat32 field_of_view\nfloat32 min_range\nfloat32 max_range\nfloat32 range\nfloat32 variance\n",
    ),
    ("geometry_msgs/msg/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/msg/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
    (
        "geometry_msgs/msg/Quaternion",
        "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    ),
    (
        "geometry_msgs/msg/Pose",
        "Point position\nQuaternion orientation\n",
    ),
    (
        "geometry_msgs/msg/PoseWithCovariance",
        "Pose pose\nfloat64[36] covariance\n",
    ),
    ("geometry_msgs/msg/Twist", "Vector3  linear\nVector3  angular\n"),
    (
        "geometry_msgs/msg/TwistWithCovariance",
        "Twist twist\nfloat64[36] covariance\n",
    ),
    (
        "geometry_msgs/msg/Transform",
        "Vector3 translation\nQuaternion rotation\n",
    ),
    (
        "geometry_msgs/msg/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
    ),
    (
        "nav_msgs/msg/Odometry",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
    ),
    (
        "tf2_msgs/msg/TFMessage",
        "geometry_msgs/TransformStamped[] transforms\n",
    ),
    (
        "sensor_msgs/msg/JointState",
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
    ),
];

const PRIMITIVES: &[&str] = &[
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
];

/// `pkg/Type` or `pkg/msg/Type` -> `pkg/msg/Type`.
fn full_name(name: &str) -> String {
    match name.split('/').collect::<Vec<_>>()[..] {
        [pkg, ty] => format!("{pkg}/msg/{ty}"),
        _ => name.to_string(),
    }
}

fn text_of(name: &str) -> Option<&'static str> {
    let full = full_name(name);
    DEFINITIONS
        .iter()
        .find(|(n, _)| *n == full)
        .map(|(_, t)| *t)
}

/// The non-primitive field types of a `.msg` text, as spelled (a bare `Type` gets the
/// package prefix), sorted and unique.
fn dependencies(text: &str, package: &str) -> Vec<String> {
    let mut deps: Vec<String> = text
        .lines()
        .filter_map(|l| {
            let l = l.split('#').next().unwrap_or("").trim();
            let ty = l.split_whitespace().next()?;
            let ty = ty.split('[').next().unwrap_or(ty);
            // Constants are primitive (`uint8 X=1`); bounded strings are `string<=N`.
            let ty = ty.split("<=").next().unwrap_or(ty);
            if PRIMITIVES.contains(&ty) {
                None
            } else if ty.contains('/') {
                Some(ty.to_string())
            } else {
                Some(format!("{package}/{ty}"))
            }
        })
        .collect();
    deps.sort();
    deps.dedup();
    deps
}

/// The complete `ros2msg` definition of `type_name` (`pkg/msg/Type`), as `rosbag2` stores
/// it in an MCAP schema record; `None` for a type not in this module.
pub fn definition(type_name: &str) -> Option<String> {
    fn append(name: &str, seen: &mut Vec<String>, out: &mut String) -> Option<()> {
        let text = text_of(name)?;
        out.push_str(text);
        let package = name.split('/').next().unwrap_or("");
        for dep in dependencies(text, package) {
            let key = full_name(&dep);
            if seen.contains(&key) {
                continue;
            }
            seen.push(key);
            out.push('\n');
            out.push_str(&"=".repeat(80));
            out.push_str("\nMSG: ");
            out.push_str(&dep);
            out.push('\n');
            append(&dep, seen, out)?;
        }
        Some(())
    }
    let mut out = String::new();
    let mut seen = Vec::new();
    append(type_name, &mut seen, &mut out)?;
    Some(out)
}

/// The ROS 2 distribution whose message definitions a bag follows. They differ, for the
/// types here, in `sensor_msgs/Range` only: Jazzy appends `float32 variance`, Humble (and
/// Iron) have no such field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Distro {
    /// ROS 2 Humble Hawksbill (rosbag2 metadata version 5).
    Humble,
    /// ROS 2 Jazzy Jalisco (rosbag2 metadata version 8).
    #[default]
    Jazzy,
}

impl Distro {
    /// The lowercase name (`humble`, `jazzy`), as `ros_distro` spells it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Humble => "humble",
            Self::Jazzy => "jazzy",
        }
    }
}

impl std::str::FromStr for Distro {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "humble" => Ok(Self::Humble),
            "jazzy" => Ok(Self::Jazzy),
            _ => Err(format!("distro `{s}`: expected humble or jazzy")),
        }
    }
}

/// [`definition`] as `distro` defines the type (Humble's `Range` has no `variance`).
pub fn definition_for(type_name: &str, distro: Distro) -> Option<String> {
    let d = definition(type_name)?;
    Some(match distro {
        Distro::Humble if full_name(type_name) == RANGE => {
            d.replace("float32 range\nfloat32 variance\n", "float32 range\n")
        }
        _ => d,
    })
}

/// Schema name of [`JointState`].
pub const JOINT_STATE: &str = "sensor_msgs/msg/JointState";
/// Schema name of [`Image`].
pub const IMAGE: &str = "sensor_msgs/msg/Image";
/// Schema name of [`CompressedImage`].
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
/// Schema name of [`CameraInfo`].
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";
/// Schema name of [`Imu`].
pub const IMU: &str = "sensor_msgs/msg/Imu";
/// Schema name of [`Range`].
pub const RANGE: &str = "sensor_msgs/msg/Range";
/// Schema name of [`Odometry`].
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
/// Schema name of [`TfMessage`].
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";

/// `std_msgs/Header`, with the stamp as nanoseconds since the epoch (`sec` >= 0).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// `stamp`: the measurement time, ns since the epoch.
    pub stamp_ns: u64,
    /// The frame the data is in.
    pub frame_id: String,
}

fn write_header(w: &mut CdrWriter, h: &Header) {
    let sec = h.stamp_ns / 1_000_000_000;
    w.i32(i32::try_from(sec).unwrap_or(i32::MAX));
    w.u32((h.stamp_ns % 1_000_000_000) as u32);
    w.string(&h.frame_id);
}

fn read_header(r: &mut CdrReader) -> Result<Header, CdrError> {
    let sec = r.i32("header.stamp.sec")?;
    let nanosec = r.u32("header.stamp.nanosec")?;
    let frame_id = r.string("header.frame_id")?;
    let bad = |reason: String| CdrError {
        field: "header.stamp".into(),
        offset: 4,
        reason,
    };
    if sec < 0 {
        return Err(bad(format!("negative time {sec} s")));
    }
    if nanosec >= 1_000_000_000 {
        return Err(bad(format!("nanosec {nanosec} is not below 1e9")));
    }
    Ok(Header {
        stamp_ns: sec as u64 * 1_000_000_000 + nanosec as u64,
        frame_id,
    })
}

/// `sensor_msgs/Image`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Capture time and the camera's (optical) frame.
    pub header: Header,
    /// Rows, px.
    pub height: u32,
    /// Columns, px.
    pub width: u32,
    /// Pixel encoding (`mono8`, `rgb8`, `bgr8`, ...).
    pub encoding: String,
    /// Whether multi-byte pixels are big endian (0 or 1).
    pub is_bigendian: u8,
    /// Row length, bytes.
    pub step: u32,
    /// The pixels, `step * height` bytes, row by row.
    pub data: Vec<u8>,
}

impl Image {
    /// The message as CDR (encapsulation header included).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(self.data.len() + 64);
        write_header(&mut w, &self.header);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding);
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.bytes(&self.data);
        w.finish()
    }
    /// The message from CDR; a [`CdrError`] names the field that does not decode.
    pub fn decode(b: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(b)?;
        Ok(Self {
            header: read_header(&mut r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")?,
            step: r.u32("step")?,
            data: r.bytes("data")?.to_vec(),
        })
    }
}

/// `sensor_msgs/JointState` with names and positions only (`velocity` and `effort` empty):
/// a set of named numbers on one stamp, which viewers (Rerun) plot as named scalar series.
#[derive(Debug, Clone, PartialEq)]
pub struct JointState {
    /// Stamp and frame.
    pub header: Header,
    /// One name per position.
    pub name: Vec<String>,
    /// The values.
    pub position: Vec<f64>,
}

impl JointState {
    /// The message as CDR (encapsulation header included).
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::new();
        JointState::encode_into(
            &mut out,
            &self.header,
            self.name.iter().map(String::as_str),
            self.position.iter().copied(),
        );
        out
    }

    /// Encodes a message of `names` and `positions` (as many) into `out` (cleared first;
    /// its allocation is kept), without building a [`JointState`].
    pub fn encode_into<'a>(
        out: &mut Vec<u8>,
        header: &Header,
        names: impl ExactSizeIterator<Item = &'a str>,
        positions: impl ExactSizeIterator<Item = f64>,
    ) {
        let mut w = CdrWriter::reusing(std::mem::take(out));
        write_header(&mut w, header);
        w.u32(u32::try_from(names.len()).unwrap_or(u32::MAX));
        for n in names {
            w.string(n);
        }
        w.u32(u32::try_from(positions.len()).unwrap_or(u32::MAX));
        for x in positions {
            w.f64(x);
        }
        w.u32(0); // velocity: none
        w.u32(0); // effort: none
        *out = w.finish();
    }

    /// The message from CDR; a [`CdrError`] names the field that does not decode (the
    /// velocities and efforts are read and dropped).
    pub fn decode(b: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(b)?;
        let header = read_header(&mut r)?;
        // Collected through `Result` (no capacity taken from the claimed count): a bad
        // count fails on the first missing name.
        let n = r.u32("name")?;
        let name = (0..n).map(|_| r.string("name")).collect::<Result<_, _>>()?;
        let position = r.f64_seq("position")?;
        r.f64_seq("velocity")?;
        r.f64_seq("effort")?;
        Ok(Self {
            header,
            name,
            position,
        })
    }
}

/// `sensor_msgs/CompressedImage`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CompressedImage {
    /// Capture time and the camera's (optical) frame.
    pub header: Header,
    /// The compression (`png`, `jpeg`; may carry the pixel format, e.g. `mono8; png compressed`).
    pub format: String,
    /// The compressed image file's bytes.
    pub data: Vec<u8>,
}

impl CompressedImage {
    /// The message as CDR (encapsulation header included).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(self.data.len() + 64);
        write_header(&mut w, &self.header);
        w.string(&self.format);
        w.bytes(&self.data);
        w.finish()
    }
    /// The message from CDR; a [`CdrError`] names the field that does not decode.
    pub fn decode(b: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(b)?;
        Ok(Self {
            header: read_header(&mut r)?,
            format: r.string("format")?,
            data: r.bytes("data")?.to_vec(),
        })
    }
}

/// `sensor_msgs/CameraInfo` (the ROI is written as all zeros and not read back).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    /// Stamp and the camera's optical frame.
    pub header: Header,
    /// Image rows, px.
    pub height: u32,
    /// Image columns, px.
    pub width: u32,
    /// Lens distortion model (`plumb_bob`: `d = [k1, k2, p1, p2, k3]`).
    pub distortion_model: String,
    /// Distortion coefficients of `distortion_model`.
    pub d: Vec<f64>,
    /// Intrinsic matrix `K` (`fx, 0, cx; 0, fy, cy; 0, 0, 1`, px), row-major.
    pub k: [f64; 9],
    /// Rectification rotation, row-major (identity for a monocular camera).
    pub r: [f64; 9],
    /// Projection matrix `P` (3x4, px), row-major.
    pub p: [f64; 12],
    /// Horizontal binning (0 or 1: none).
    pub binning_x: u32,
    /// Vertical binning (0 or 1: none).
    pub binning_y: u32,
}

impl CameraInfo {
    /// The message as CDR (encapsulation header included; the ROI all zeros).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(512);
        write_header(&mut w, &self.header);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model);
        w.f64_seq(&self.d);
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        for _ in 0..4 {
            w.u32(0);
        }
        w.bool(false);
        w.finish()
    }
    /// The message from CDR (the ROI is not read); a [`CdrError`] names the field that does
    /// not decode.
    pub fn decode(b: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(b)?;
        Ok(Self {
            header: read_header(&mut r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            distortion_model: r.string("distortion_model")?,
            d: r.f64_seq("d")?,
            k: r.f64_array("k")?,
            r: r.f64_array("r")?,
            p: r.f64_array("p")?,
            binning_x: r.u32("binning_x")?,
            binning_y: r.u32("binning_y")?,
        })
    }
}

/// `sensor_msgs/Imu`, in the header's frame (FLU for `base_link`).
#[derive(Debug, Clone, PartialEq)]
pub struct Imu {
    /// Measurement time and the IMU's frame.
    pub header: Header,
    /// `[x, y, z, w]` as on the wire.
    pub orientation_xyzw: [f64; 4],
    /// Orientation covariance, rad^2, row-major (`[0] = -1`: no orientation).
    pub orientation_covariance: [f64; 9],
    /// Body rates about x, y, z, rad/s.
    pub angular_velocity: [f64; 3],
    /// Angular velocity covariance, (rad/s)^2, row-major.
    pub angular_velocity_covariance: [f64; 9],
    /// Linear acceleration (specific force, gravity included) along x, y, z, m/s^2.
    pub linear_acceleration: [f64; 3],
    /// Linear acceleration covariance, (m/s^2)^2, row-major.
    pub linear_acceleration_covariance: [f64; 9],
}

impl Imu {
    /// The message as CDR (encapsulation header included).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(400);
        write_header(&mut w, &self.header);
        w.f64_array(&self.orientation_xyzw);
        w.f64_array(&self.orientation_covariance);
        w.f64_array(&self.angular_velocity);
        w.f64_array(&self.angular_velocity_covariance);
        w.f64_array(&self.linear_acceleration);
        w.f64_array(&self.linear_acceleration_covariance);
        w.finish()
    }
    /// The white-noise density of a rate covariance `cov` of samples at `rate_hz`,
    /// `sqrt(var / rate_hz)` (a sample's variance is the density squared over the sample
    /// interval) of the largest diagonal variance; `None` where the message states none
    /// (all zero: unknown, REP-145; `[0] = -1`: not provided) or states a non-finite or
    /// negative one.
    pub fn noise_density(cov: &[f64; 9], rate_hz: f64) -> Option<f64> {
        let diag = [cov[0], cov[4], cov[8]];
        if cov.iter().all(|v| *v == 0.0) || cov[0] == -1.0 {
            return None;
        }
        if !(rate_hz.is_finite() && rate_hz > 0.0)
            || diag.iter().any(|v| !(v.is_finite() && *v >= 0.0))
        {
            return None;
        }
        Some((diag.iter().copied().fold(0.0, f64::max) / rate_hz).sqrt())
    }

    /// The message from CDR; a [`CdrError`] names the field that does not decode.
    pub fn decode(b: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(b)?;
        Ok(Self {
            header: read_header(&mut r)?,
            orientation_xyzw: r.f64_array("orientation")?,
            orientation_covariance: r.f64_array("orientation_covariance")?,
            angular_velocity: r.f64_array("angular_velocity")?,
            angular_velocity_covariance: r.f64_array("angular_velocity_covariance")?,
            linear_acceleration: r.f64_array("linear_acceleration")?,
            linear_acceleration_covariance: r.f64_array("linear_acceleration_covariance")?,
        })
    }
}

/// `sensor_msgs/Range`.
#[derive(Debug, Clone, PartialEq)]
pub struct Range {
    /// Measurement time and the sensor's frame.
    pub header: Header,
    /// `ULTRASOUND` (0) or `INFRARED` (1).
    pub radiation_type: u8,
    /// Cone angle of the measurement, rad.
    pub field_of_view: f32,
    /// Shortest measurable range, m.
    pub min_range: f32,
    /// Longest measurable range, m.
    pub max_range: f32,
    /// The measured range, m (outside `[min_range, max_range]`: no echo).
    pub range: f32,
    /// Variance of `range`, m^2 (0: unknown).
    pub variance: f32,
}

impl Range {
    /// The message as Jazzy's CDR (encapsulation header included).
    pub fn encode(&self) -> Vec<u8> {
        self.encode_for(Distro::Jazzy)
    }
    /// The message as `distro`'s CDR: Humble's has no `variance`.
    pub fn encode_for(&self, distro: Distro) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(64);
        write_header(&mut w, &self.header);
        w.u8(self.radiation_type);
        w.f32(self.field_of_view);
        w.f32(self.min_range);
        w.f32(self.max_range);
        w.f32(self.range);
        if distro == Distro::Jazzy {
            w.f32(self.variance);
        }
        w.finish()
    }
    /// The message from Humble's or Jazzy's CDR (a message that ends after `range` is
    /// Humble's: `variance` reads as 0, unknown); a [`CdrError`] names the field that does
    /// not decode.
    pub fn decode(b: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(b)?;
        let header = read_header(&mut r)?;
        let radiation_type = r.u8("radiation_type")?;
        let field_of_view = r.f32("field_of_view")?;
        let min_range = r.f32("min_range")?;
        let max_range = r.f32("max_range")?;
        let range = r.f32("range")?;
        // `range` ends 4-aligned, so any bytes left are Jazzy's `variance` (or damage that
        // its read reports).
        let variance = if r.remaining() == 0 {
            0.0
        } else {
            r.f32("variance")?
        };
        Ok(Self {
            header,
            radiation_type,
            field_of_view,
            min_range,
            max_range,
            range,
            variance,
        })
    }
}

/// `nav_msgs/Odometry`: pose in `header.frame_id`, twist in `child_frame_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    /// Stamp and the frame the pose is in (`map`, ENU, for tagloop's bags).
    pub header: Header,
    /// The body frame the twist is in.
    pub child_frame_id: String,
    /// Position in `header.frame_id`, m.
    pub position: [f64; 3],
    /// Orientation of `child_frame_id` in `header.frame_id`, `[x, y, z, w]` as on the wire.
    pub orientation_xyzw: [f64; 4],
    /// Pose covariance over `(x, y, z, rot x, rot y, rot z)`, row-major.
    pub pose_covariance: [f64; 36],
    /// Linear velocity in `child_frame_id`, m/s.
    pub linear: [f64; 3],
    /// Angular velocity in `child_frame_id`, rad/s.
    pub angular: [f64; 3],
    /// Twist covariance over `(vx, vy, vz, wx, wy, wz)`, row-major.
    pub twist_covariance: [f64; 36],
}

impl Odometry {
    /// The message as CDR (encapsulation header included).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(800);
        write_header(&mut w, &self.header);
        w.string(&self.child_frame_id);
        w.f64_array(&self.position);
        w.f64_array(&self.orientation_xyzw);
        w.f64_array(&self.pose_covariance);
        w.f64_array(&self.linear);
        w.f64_array(&self.angular);
        w.f64_array(&self.twist_covariance);
        w.finish()
    }
    /// The message from CDR; a [`CdrError`] names the field that does not decode.
    pub fn decode(b: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(b)?;
        Ok(Self {
            header: read_header(&mut r)?,
            child_frame_id: r.string("child_frame_id")?,
            position: r.f64_array("pose.pose.position")?,
            orientation_xyzw: r.f64_array("pose.pose.orientation")?,
            pose_covariance: r.f64_array("pose.covariance")?,
            linear: r.f64_array("twist.twist.linear")?,
            angular: r.f64_array("twist.twist.angular")?,
            twist_covariance: r.f64_array("twist.covariance")?,
        })
    }
}

/// `geometry_msgs/TransformStamped`: `p_parent = R p_child + t`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStamped {
    /// Stamp and the parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// `t`: the child's origin in the parent frame, m.
    pub translation: [f64; 3],
    /// `R` as a unit quaternion, `[x, y, z, w]` as on the wire.
    pub rotation_xyzw: [f64; 4],
}

/// `tf2_msgs/TFMessage`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    /// The transforms, in message order.
    pub transforms: Vec<TransformStamped>,
}

impl TfMessage {
    /// The message as CDR (encapsulation header included).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(128 * self.transforms.len() + 8);
        w.u32(self.transforms.len() as u32);
        for t in &self.transforms {
            write_header(&mut w, &t.header);
            w.string(&t.child_frame_id);
            w.f64_array(&t.translation);
            w.f64_array(&t.rotation_xyzw);
        }
        w.finish()
    }
    /// The message from CDR; a [`CdrError`] names the field that does not decode.
    pub fn decode(b: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(b)?;
        // Each transform is at least 60 bytes (stamp, two empty strings, seven f64).
        let n = r.u32("transforms")? as usize;
        if n > b.len() / 60 {
            return Err(CdrError {
                field: "transforms".into(),
                offset: 4,
                reason: format!("{n} transforms cannot fit in {} bytes", b.len()),
            });
        }
        let mut transforms = Vec::with_capacity(n);
        for _ in 0..n {
            transforms.push(TransformStamped {
                header: read_header(&mut r)?,
                child_frame_id: r.string("child_frame_id")?,
                translation: r.f64_array("transform.translation")?,
                rotation_xyzw: r.f64_array("transform.rotation")?,
            });
        }
        Ok(Self { transforms })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_concatenate_dependencies_like_rosbag2() {
        let d = definition(ODOMETRY).unwrap();
        let sep = "=".repeat(80);
        // Top level first, then sorted dependencies, each exactly once.
        assert!(d.starts_with("std_msgs/Header header\n"));
        let order: Vec<&str> = d.lines().filter_map(|l| l.strip_prefix("MSG: ")).collect();
        assert_eq!(
            order,
            [
                "geometry_msgs/PoseWithCovariance",
                "geometry_msgs/Pose",
                "geometry_msgs/Point",
                "geometry_msgs/Quaternion",
                "geometry_msgs/TwistWithCovariance",
                "geometry_msgs/Twist",
                "geometry_msgs/Vector3",
                "std_msgs/Header",
                "builtin_interfaces/Time",
            ]
        );
        assert_eq!(d.matches(&sep).count(), order.len());
        assert!(d.contains(&format!(
            "\n{sep}\nMSG: std_msgs/Header\nbuiltin_interfaces"
        )));
        // Every type this module encodes has a complete definition.
        for t in [IMAGE, COMPRESSED_IMAGE, CAMERA_INFO, IMU, RANGE, TF_MESSAGE] {
            let d = definition(t).unwrap();
            assert!(d.contains("MSG: builtin_interfaces/Time"), "{t}");
        }
        assert!(definition("foo_msgs/msg/Bar").is_none());
    }

    #[test]
    fn joint_state_round_trips_and_reuses_the_buffer() {
        let m = JointState {
            header: Header {
                stamp_ns: 1_500_000_000,
                frame_id: String::new(),
            },
            name: vec!["p_x_m".into(), "ok".into()],
            position: vec![1.5, f64::NAN],
        };
        let b = m.encode();
        let d = JointState::decode(&b).unwrap();
        assert_eq!((&d.header, &d.name), (&m.header, &m.name));
        assert_eq!(d.position[0], 1.5);
        assert!(d.position[1].is_nan(), "NaN stays NaN");
        // Into a used buffer: the same bytes, the old content gone.
        let mut out = vec![7u8; 300];
        JointState::encode_into(
            &mut out,
            &m.header,
            ["p_x_m", "ok"].into_iter(),
            [1.5, f64::NAN].into_iter(),
        );
        assert_eq!(out, b);
        assert!(out.capacity() >= 300, "the allocation is kept");
        let d = definition(JOINT_STATE).unwrap();
        let deps: Vec<&str> = d.lines().filter_map(|l| l.strip_prefix("MSG: ")).collect();
        assert_eq!(deps, ["std_msgs/Header", "builtin_interfaces/Time"]);
    }

    #[test]
    fn messages_round_trip() {
        let h = Header {
            stamp_ns: 1_700_000_000_123_456_789,
            frame_id: "base_link".into(),
        };
        let imu = Imu {
            header: h.clone(),
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            orientation_covariance: [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            angular_velocity: [0.1, -0.2, 0.3],
            angular_velocity_covariance: [0.0; 9],
            linear_acceleration: [0.0, 0.0, 9.81],
            linear_acceleration_covariance: [0.0; 9],
        };
        assert_eq!(Imu::decode(&imu.encode()).unwrap(), imu);
        let img = Image {
            header: h.clone(),
            height: 2,
            width: 3,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 3,
            data: vec![1, 2, 3, 4, 5, 6],
        };
        assert_eq!(Image::decode(&img.encode()).unwrap(), img);
        let r = Range {
            header: h.clone(),
            radiation_type: 0,
            field_of_view: 0.5,
            min_range: 0.2,
            max_range: 7.0,
            range: 3.25,
            variance: 0.0,
        };
        assert_eq!(Range::decode(&r.encode()).unwrap(), r);
        let ci = CameraInfo {
            header: h.clone(),
            height: 480,
            width: 640,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.01, 0.0, 0.0, 0.0],
            k: [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [0.0; 12],
            binning_x: 0,
            binning_y: 0,
        };
        assert_eq!(CameraInfo::decode(&ci.encode()).unwrap(), ci);
        let tf = TfMessage {
            transforms: vec![TransformStamped {
                header: h.clone(),
                child_frame_id: "camera_optical_frame".into(),
                translation: [0.0, 0.0, -0.05],
                rotation_xyzw: [0.5, -0.5, 0.5, 0.5],
            }],
        };
        assert_eq!(TfMessage::decode(&tf.encode()).unwrap(), tf);
        let o = Odometry {
            header: h,
            child_frame_id: "base_link".into(),
            position: [1.0, 2.0, 3.0],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            pose_covariance: [0.0; 36],
            linear: [0.5, 0.0, 0.0],
            angular: [0.0, 0.0, 0.2],
            twist_covariance: [0.0; 36],
        };
        assert_eq!(Odometry::decode(&o.encode()).unwrap(), o);
        // A truncated message is an error, not a panic.
        let b = o.encode();
        assert!(Odometry::decode(&b[..b.len() - 3]).is_err());
    }
}
