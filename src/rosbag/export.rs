//! A EuRoC sequence -> a ROS 2 bag (`tagloop export SEQ --ros2 OUT`), with the messages and
//! frames [`super::import`] reads: images in the camera's optical frame, IMU in `base_link`
//! (FLU), odometry in an ENU `map`, the camera mount on `/tf_static`. Log time =
//! `header.stamp`; messages are written in stamp order. The tag geometry goes into a
//! `tagloop` metadata record (and, in a Jazzy folder, `custom_data`) so that `import` /
//! `eval` need no flags for tagloop's own bags.
//!
//! Layout ([`Layout::for_path`]): `OUT` is a rosbag2 folder as `ros2 bag record` writes it
//! (`metadata.yaml` and `OUT_0.mcap`: what `ros2 bag info`, `ros2 bag play` and rosbags'
//! `Reader` open), unless it ends in `.mcap`, which is one bare MCAP file. Either is written
//! under a temporary name beside it and renamed when complete, so an interrupted export
//! leaves nothing that looks like a bag. [`Distro`] picks the message definitions and the
//! metadata version (Humble: 5, Jazzy: 8).

use super::msgs::{self, CameraInfo, CompressedImage, Distro, Header, Image, Imu, Odometry, Range};
use super::{BagError, Topics, BODY_FRAME, CAMERA_FRAME, METADATA_NAME, TF_STATIC, WORLD_FRAME};
use crate::dataset::{Problem, Sequence};
use crate::frames;
use crate::rep103;
use nalgebra::Vector3;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// How the frames are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageEncoding {
    /// `sensor_msgs/Image`, `mono8`.
    Mono8,
    /// `sensor_msgs/Image`, `rgb8` (gray replicated).
    Rgb8,
    /// `sensor_msgs/Image`, `bgr8`.
    Bgr8,
    /// `sensor_msgs/CompressedImage`, `png`.
    Png,
    /// `sensor_msgs/CompressedImage`, `jpeg` (lossy: the round trip is not exact).
    Jpeg,
}

impl std::str::FromStr for ImageEncoding {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "mono8" => Self::Mono8,
            "rgb8" => Self::Rgb8,
            "bgr8" => Self::Bgr8,
            "png" => Self::Png,
            "jpeg" => Self::Jpeg,
            _ => {
                return Err(format!(
                    "image encoding `{s}`: expected mono8, rgb8, bgr8, png or jpeg"
                ))
            }
        })
    }
}

/// Export settings.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// The topics to write.
    pub topics: Topics,
    /// How the frames are written.
    pub image_encoding: ImageEncoding,
    /// Overwrite an existing output file (or rosbag2 folder).
    pub force: bool,
    /// The message definitions and metadata version to write.
    pub distro: Distro,
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self {
            topics: Topics::default(),
            image_encoding: ImageEncoding::Mono8,
            force: false,
            distro: Distro::default(),
        }
    }
}

/// How the bag lies on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// A rosbag2 folder: `metadata.yaml` and one MCAP storage file.
    Rosbag2Folder,
    /// One bare MCAP file.
    McapFile,
}

impl Layout {
    /// A path ending in `.mcap` is a bare MCAP file; any other a rosbag2 folder.
    pub fn for_path(out: &Path) -> Self {
        if out
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
        {
            Self::McapFile
        } else {
            Self::Rosbag2Folder
        }
    }
}

/// Message counts per topic, and what could not be exported.
#[derive(Debug, Clone, Serialize)]
pub struct ExportSummary {
    /// How the bag was written.
    pub layout: Layout,
    /// The distribution whose definitions the bag follows (`humble`, `jazzy`).
    pub distro: String,
    /// The storage files written (one), paths as given.
    pub files: Vec<String>,
    /// Messages written, by topic.
    pub messages: BTreeMap<String, u64>,
    /// What was left out: frames the sequence reader skipped (missing, truncated, wrong
    /// size) and frames that could not be decoded.
    pub problems: Vec<Problem>,
}

/// What [`write_mcap`] wrote, for `metadata.yaml`.
struct Written {
    /// `(type, messages, transient_local)` by topic, in channel order.
    topics: Vec<(String, &'static str, u64, bool)>,
    start_ns: u64,
    end_ns: u64,
    problems: Vec<Problem>,
}

/// QoS rosbag2 records for a topic (`offered_qos_profiles` channel metadata): reliable,
/// keep-last; `/tf_static` is transient-local so late joiners get the mount.
fn qos(transient_local: bool) -> String {
    format!(
        "- history: 3\n  depth: 0\n  reliability: 1\n  durability: {}\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false",
        if transient_local { 1 } else { 2 }
    )
}

/// The kinds of messages, in the order they are merged at equal stamps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    Imu,
    Range,
    Truth,
    Target,
    CameraInfo,
    Image,
}

/// Refuses to overwrite `path` without `force`, and with it anything but what the layout
/// writes: a bare file is replaced only by a file, a folder only if it is a rosbag2 folder
/// (it has `metadata.yaml`) or empty.
pub fn check_output(path: &Path, force: bool) -> Result<(), BagError> {
    let invalid = |reason: &str| BagError::Invalid {
        path: path.to_path_buf(),
        reason: reason.into(),
    };
    let Ok(meta) = std::fs::symlink_metadata(path) else {
        return Ok(());
    };
    if !force {
        return Err(BagError::Exists {
            path: path.to_path_buf(),
        });
    }
    match Layout::for_path(path) {
        Layout::McapFile if meta.is_dir() => Err(invalid("is a directory")),
        Layout::McapFile => Ok(()),
        Layout::Rosbag2Folder if !meta.is_dir() => Err(invalid(
            "exists and is not a directory (a path ending in .mcap writes a bare MCAP file)",
        )),
        Layout::Rosbag2Folder => {
            let empty = std::fs::read_dir(path)
                .map(|mut d| d.next().is_none())
                .unwrap_or(false);
            if empty || path.join(crate::dataset::read::ROSBAG2_METADATA).is_file() {
                Ok(())
            } else {
                Err(invalid(
                    "is a non-empty directory without metadata.yaml, not a rosbag2 folder; \
                     it is not replaced even with --force",
                ))
            }
        }
    }
}

/// A name beside `out` for writing before the rename.
fn temporary_beside(out: &Path) -> PathBuf {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "bag".into());
    out.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// Writes `seq` as a ROS 2 bag at `out` ([`Layout::for_path`]).
pub fn export(seq: &Sequence, out: &Path, opts: &ExportOptions) -> Result<ExportSummary, BagError> {
    opts.topics.check().map_err(|reason| BagError::Invalid {
        path: out.to_path_buf(),
        reason,
    })?;
    check_output(out, opts.force)?;
    let layout = Layout::for_path(out);
    let tmp = temporary_beside(out);
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| BagError::Io { path, source }
    };
    let result = (|| -> Result<(Written, PathBuf), BagError> {
        match layout {
            Layout::McapFile => {
                let w = write_mcap(seq, &tmp, opts)?;
                Ok((w, out.to_path_buf()))
            }
            Layout::Rosbag2Folder => {
                std::fs::create_dir(&tmp).map_err(io(&tmp))?;
                let stem = out
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "bag".into());
                let storage = format!("{stem}_0.mcap");
                let w = write_mcap(seq, &tmp.join(&storage), opts)?;
                let yaml = metadata_yaml(&w, &storage, seq, opts.distro);
                let meta = tmp.join(crate::dataset::read::ROSBAG2_METADATA);
                std::fs::write(&meta, yaml).map_err(io(&meta))?;
                Ok((w, out.join(storage)))
            }
        }
    })();
    let (written, storage) = match result {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp).or_else(|_| std::fs::remove_file(&tmp));
            return Err(e);
        }
    };
    if layout == Layout::Rosbag2Folder && out.is_dir() {
        // check_output allowed it: an empty folder or an earlier bag, replaced whole.
        std::fs::remove_dir_all(out).map_err(io(out))?;
    }
    std::fs::rename(&tmp, out).map_err(io(out))?;
    let mut problems = seq.problems.clone();
    problems.extend(written.problems);
    Ok(ExportSummary {
        layout,
        distro: opts.distro.name().into(),
        files: vec![storage.display().to_string()],
        messages: written
            .topics
            .iter()
            .filter(|t| t.2 > 0)
            .map(|t| (t.0.clone(), t.2))
            .collect(),
        problems,
    })
}

/// A YAML double-quoted scalar (JSON's string syntax is a subset of it).
fn quoted(s: &str) -> String {
    serde_json::to_string(s).unwrap_or_else(|_| "\"\"".into())
}

/// rosbag2's `metadata.yaml` for one storage file: version 5 (Humble) or 8 (Jazzy, with
/// `type_description_hash`, `custom_data` holding tagloop's geometry, and `ros_distro`).
fn metadata_yaml(w: &Written, storage: &str, seq: &Sequence, distro: Distro) -> String {
    use std::fmt::Write as _;
    let jazzy = distro == Distro::Jazzy;
    let count: u64 = w.topics.iter().map(|t| t.2).sum();
    let (start, duration) = if count == 0 {
        (0, 0)
    } else {
        (w.start_ns, w.end_ns - w.start_ns)
    };
    let mut y = String::new();
    let _ = writeln!(y, "rosbag2_bagfile_information:");
    let _ = writeln!(y, "  version: {}", if jazzy { 8 } else { 5 });
    let _ = writeln!(y, "  storage_identifier: mcap");
    let _ = writeln!(y, "  duration:\n    nanoseconds: {duration}");
    let _ = writeln!(y, "  starting_time:\n    nanoseconds_since_epoch: {start}");
    let _ = writeln!(y, "  message_count: {count}");
    let _ = writeln!(y, "  topics_with_message_count:");
    for (topic, ty, n, latched) in &w.topics {
        let _ = writeln!(y, "    - topic_metadata:");
        let _ = writeln!(y, "        name: {}", quoted(topic));
        let _ = writeln!(y, "        type: {ty}");
        let _ = writeln!(y, "        serialization_format: cdr");
        let _ = writeln!(
            y,
            "        offered_qos_profiles: {}",
            quoted(&qos(*latched))
        );
        if jazzy {
            let _ = writeln!(y, "        type_description_hash: \"\"");
        }
        let _ = writeln!(y, "      message_count: {n}");
    }
    let _ = writeln!(y, "  compression_format: \"\"");
    let _ = writeln!(y, "  compression_mode: \"\"");
    let _ = writeln!(y, "  relative_file_paths:\n    - {}", quoted(storage));
    let _ = writeln!(y, "  files:\n    - path: {}", quoted(storage));
    let _ = writeln!(
        y,
        "      starting_time:\n        nanoseconds_since_epoch: {start}"
    );
    let _ = writeln!(y, "      duration:\n        nanoseconds: {duration}");
    let _ = writeln!(y, "      message_count: {count}");
    if jazzy {
        let geometry = tag_geometry(seq);
        if geometry.is_empty() {
            let _ = writeln!(y, "  custom_data: ~");
        } else {
            let _ = writeln!(y, "  custom_data:");
            for (k, v) in geometry {
                let key = format!("{}{k}", super::read::CUSTOM_DATA_PREFIX);
                let _ = writeln!(y, "    {}: {}", quoted(&key), quoted(&v));
            }
        }
        let _ = writeln!(y, "  ros_distro: jazzy");
    }
    y
}

/// tagloop's tag geometry as text (the `tagloop` metadata record's entries); empty without
/// `dataset.yaml`.
fn tag_geometry(seq: &Sequence) -> BTreeMap<String, String> {
    let mut md = BTreeMap::new();
    if let Some(m) = &seq.meta {
        md.insert("tag_id".to_string(), m.tag_id.to_string());
        md.insert("tag_family".to_string(), m.tag_family.clone());
        md.insert("tag_size_m".to_string(), format!("{:?}", m.tag_size_m));
        md.insert(
            "plate_height_m".to_string(),
            format!("{:?}", m.plate_height_m),
        );
        md.insert("gravity_mps2".to_string(), format!("{:?}", m.gravity_mps2));
    }
    md
}

/// Writes the messages of `seq` as one MCAP file at `path`.
fn write_mcap(seq: &Sequence, path: &Path, opts: &ExportOptions) -> Result<Written, BagError> {
    let out = path;
    let io = |source| BagError::Io {
        path: out.to_path_buf(),
        source,
    };
    let file = std::fs::File::create(out).map_err(io)?;
    let mut w = ::mcap::WriteOptions::new()
        .profile("ros2")
        .library(concat!("tagloop ", env!("CARGO_PKG_VERSION")))
        .compression(Some(::mcap::Compression::Zstd))
        .create(BufWriter::new(file))?;
    let t = &opts.topics;
    let distro = opts.distro;
    let image_type = match opts.image_encoding {
        ImageEncoding::Png | ImageEncoding::Jpeg => msgs::COMPRESSED_IMAGE,
        _ => msgs::IMAGE,
    };
    let mut topic_list: Vec<(String, &'static str, bool)> = Vec::new();
    let mut channel = |w: &mut ::mcap::Writer<BufWriter<std::fs::File>>,
                       topic: &str,
                       ty: &'static str|
     -> Result<u16, BagError> {
        let def = msgs::definition_for(ty, distro).unwrap_or_default();
        let schema = w.add_schema(ty, "ros2msg", def.as_bytes())?;
        let latched = topic == TF_STATIC;
        let meta = BTreeMap::from([("offered_qos_profiles".to_string(), qos(latched))]);
        topic_list.push((topic.to_string(), ty, latched));
        Ok(w.add_channel(schema, topic, "cdr", &meta)?)
    };
    let c_tf = channel(&mut w, TF_STATIC, msgs::TF_MESSAGE)?;
    let c_img = channel(&mut w, &t.image, image_type)?;
    let c_info = channel(&mut w, &t.camera_info, msgs::CAMERA_INFO)?;
    let c_imu = channel(&mut w, &t.imu, msgs::IMU)?;
    let c_range = seq
        .altimeter
        .is_some()
        .then(|| channel(&mut w, &t.range, msgs::RANGE))
        .transpose()?;
    let c_truth = seq
        .ground_truth
        .is_some()
        .then(|| channel(&mut w, &t.truth, msgs::ODOMETRY))
        .transpose()?;
    let c_target = seq
        .target
        .is_some()
        .then(|| channel(&mut w, &t.target, msgs::ODOMETRY))
        .transpose()?;

    if seq.meta.is_some() {
        let mut md = tag_geometry(seq);
        md.insert("source".to_string(), seq.root.display().to_string());
        w.write_metadata(&::mcap::records::Metadata {
            name: METADATA_NAME.to_string(),
            metadata: md,
        })?;
    }

    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut seqno: BTreeMap<u16, u32> = BTreeMap::new();
    let (mut start_ns, mut end_ns) = (u64::MAX, 0u64);
    let mut put = |w: &mut ::mcap::Writer<BufWriter<std::fs::File>>,
                   ch: u16,
                   topic: &str,
                   t_ns: u64,
                   data: &[u8]|
     -> Result<(), BagError> {
        let n = seqno.entry(ch).or_default();
        *n += 1;
        w.write_to_known_channel(
            &::mcap::records::MessageHeader {
                channel_id: ch,
                sequence: *n,
                log_time: t_ns,
                publish_time: t_ns,
            },
            data,
        )?;
        *counts.entry(topic.to_string()).or_default() += 1;
        start_ns = start_ns.min(t_ns);
        end_ns = end_ns.max(t_ns);
        Ok(())
    };
    let header = |t_ns: u64, frame: &str| Header {
        stamp_ns: t_ns,
        frame_id: frame.to_string(),
    };

    // The camera (and altimeter) mount, once, at the first stamp.
    let cam = seq.camera.camera();
    let t0 = seq
        .frames
        .first()
        .map(|f| f.t_ns)
        .unwrap_or(0)
        .min(seq.imu.first().map(|r| r.t_ns).unwrap_or(u64::MAX));
    let r_flu_c = rep103::flu_from_camera(&cam.camera_from_body);
    let q = frames::quat_wxyz_from_matrix(&r_flu_c);
    let off = cam.offset_b;
    let mut transforms = vec![msgs::TransformStamped {
        header: header(t0, BODY_FRAME),
        child_frame_id: CAMERA_FRAME.into(),
        translation: rep103::flu_from_frd_vec([off.x, off.y, off.z]),
        rotation_xyzw: [q[1], q[2], q[3], q[0]],
    }];
    if c_range.is_some() {
        // sensor_msgs/Range measures along its frame's x axis: point it down (FLU -z), a
        // +90 deg rotation about y.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        transforms.push(msgs::TransformStamped {
            header: header(t0, BODY_FRAME),
            child_frame_id: "altimeter".into(),
            translation: [0.0; 3],
            rotation_xyzw: [0.0, h, 0.0, h],
        });
    }
    put(
        &mut w,
        c_tf,
        TF_STATIC,
        t0,
        &msgs::TfMessage { transforms }.encode(),
    )?;

    // Merge every stream by stamp.
    let mut events: Vec<(u64, Kind, usize)> = Vec::new();
    events.extend(
        seq.imu
            .iter()
            .enumerate()
            .map(|(i, r)| (r.t_ns, Kind::Imu, i)),
    );
    for (kind, v) in [
        (
            Kind::Range,
            seq.altimeter
                .as_ref()
                .map(|v| v.iter().map(|r| r.t_ns).collect::<Vec<_>>()),
        ),
        (
            Kind::Truth,
            seq.ground_truth
                .as_ref()
                .map(|v| v.iter().map(|r| r.t_ns).collect()),
        ),
        (
            Kind::Target,
            seq.target
                .as_ref()
                .map(|v| v.iter().map(|r| r.t_ns).collect()),
        ),
    ] {
        if let Some(ts) = v {
            events.extend(ts.into_iter().enumerate().map(|(i, t)| (t, kind, i)));
        }
    }
    for (i, f) in seq.frames.iter().enumerate() {
        events.push((f.t_ns, Kind::CameraInfo, i));
        events.push((f.t_ns, Kind::Image, i));
    }
    events.sort_unstable();

    let k = cam.k;
    let dist = cam.distortion;
    let mut problems = Vec::new();
    // The IMU's stated densities as per-sample covariances (density^2 times the rate), zero
    // (unknown) where imu0/sensor.yaml states none.
    let rate_cov = |d: Option<f64>| {
        let v = d.map_or(0.0, |d| d * d * seq.imu_sensor.rate_hz);
        [v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v]
    };
    let gyro_cov = rate_cov(seq.imu_sensor.gyroscope_noise_density);
    let accel_cov = rate_cov(seq.imu_sensor.accelerometer_noise_density);
    for (t_ns, kind, i) in events {
        match kind {
            Kind::Imu => {
                let r = &seq.imu[i];
                let m = Imu {
                    header: header(t_ns, BODY_FRAME),
                    orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
                    // -1: no orientation estimate (sensor_msgs/Imu's convention).
                    orientation_covariance: [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    angular_velocity: rep103::flu_from_frd_vec(r.gyro_radps),
                    angular_velocity_covariance: gyro_cov,
                    linear_acceleration: rep103::flu_from_frd_vec(r.accel_mps2),
                    linear_acceleration_covariance: accel_cov,
                };
                put(&mut w, c_imu, &t.imu, t_ns, &m.encode())?;
            }
            Kind::Range => {
                let (Some(ch), Some(v)) = (c_range, seq.altimeter.as_ref()) else {
                    continue;
                };
                let m = Range {
                    header: header(t_ns, "altimeter"),
                    radiation_type: 0,
                    field_of_view: 0.5,
                    min_range: 0.0,
                    max_range: f32::MAX,
                    range: v[i].range_m as f32,
                    variance: 0.0,
                };
                put(&mut w, ch, &t.range, t_ns, &m.encode_for(distro))?;
            }
            Kind::Truth => {
                let (Some(ch), Some(v)) = (c_truth, seq.ground_truth.as_ref()) else {
                    continue;
                };
                let g = &v[i];
                let q = rep103::q_enu_flu_from_q_ned_frd(g.q_wxyz);
                // Twist in the child (body) frame, REP-105.
                let v_b = frames::matrix_from_quat_wxyz(g.q_wxyz).transpose()
                    * Vector3::from(g.velocity_mps);
                let m = Odometry {
                    header: header(t_ns, WORLD_FRAME),
                    child_frame_id: BODY_FRAME.into(),
                    position: rep103::enu_from_ned_vec(g.position_m),
                    orientation_xyzw: [q[1], q[2], q[3], q[0]],
                    pose_covariance: [0.0; 36],
                    linear: rep103::flu_from_frd_vec([v_b.x, v_b.y, v_b.z]),
                    angular: [0.0; 3],
                    twist_covariance: [0.0; 36],
                };
                put(&mut w, ch, &t.truth, t_ns, &m.encode())?;
            }
            Kind::Target => {
                let (Some(ch), Some(v)) = (c_target, seq.target.as_ref()) else {
                    continue;
                };
                let r = &v[i];
                let q = rep103::q_enu_level_from_yaw_ned(r.psi_rad);
                let m = Odometry {
                    header: header(t_ns, WORLD_FRAME),
                    child_frame_id: "target".into(),
                    position: rep103::enu_from_ned_vec(r.position_ned_m),
                    orientation_xyzw: [q[1], q[2], q[3], q[0]],
                    pose_covariance: [0.0; 36],
                    linear: [r.speed_mps, 0.0, 0.0],
                    angular: [0.0, 0.0, -r.u2_radps],
                    twist_covariance: [0.0; 36],
                };
                put(&mut w, ch, &t.target, t_ns, &m.encode())?;
            }
            Kind::CameraInfo => {
                let m = CameraInfo {
                    header: header(t_ns, CAMERA_FRAME),
                    height: k.height,
                    width: k.width,
                    distortion_model: "plumb_bob".into(),
                    d: vec![dist.k1, dist.k2, dist.p1, dist.p2, 0.0],
                    k: [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                    r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    p: [
                        k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
                    ],
                    binning_x: 0,
                    binning_y: 0,
                };
                put(&mut w, c_info, &t.camera_info, t_ns, &m.encode())?;
            }
            Kind::Image => {
                let img = match seq.decode(i) {
                    Ok(img) => img,
                    Err(p) => {
                        problems.push(p);
                        continue;
                    }
                };
                let data = image_message(&img, header(t_ns, CAMERA_FRAME), opts.image_encoding)
                    .map_err(|reason| BagError::Invalid {
                        path: out.to_path_buf(),
                        reason,
                    })?;
                put(&mut w, c_img, &t.image, t_ns, &data)?;
            }
        }
    }
    w.finish()?;
    // `put` borrows `counts` and the stamps mutably; its last use ends that borrow.
    let topics = topic_list
        .into_iter()
        .map(|(topic, ty, latched)| {
            let n = counts.get(&topic).copied().unwrap_or(0);
            (topic, ty, n, latched)
        })
        .collect();
    Ok(Written {
        topics,
        start_ns,
        end_ns,
        problems,
    })
}

/// One gray frame as a CDR-encoded image message.
pub fn image_message(
    img: &image::GrayImage,
    header: Header,
    enc: ImageEncoding,
) -> Result<Vec<u8>, String> {
    let (w, h) = img.dimensions();
    let raw = |encoding: &str, ch: u32, data: Vec<u8>| {
        Image {
            header: header.clone(),
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: 0,
            step: w * ch,
            data,
        }
        .encode()
    };
    let compressed = |format: image::ImageFormat, name: &str| -> Result<Vec<u8>, String> {
        let mut buf = std::io::Cursor::new(Vec::new());
        img.write_to(&mut buf, format)
            .map_err(|e| format!("{name} encoding: {e}"))?;
        Ok(CompressedImage {
            header: header.clone(),
            format: name.into(),
            data: buf.into_inner(),
        }
        .encode())
    };
    Ok(match enc {
        ImageEncoding::Mono8 => raw("mono8", 1, img.as_raw().clone()),
        ImageEncoding::Rgb8 | ImageEncoding::Bgr8 => {
            let name = if enc == ImageEncoding::Rgb8 {
                "rgb8"
            } else {
                "bgr8"
            };
            raw(
                name,
                3,
                img.as_raw().iter().flat_map(|&v| [v, v, v]).collect(),
            )
        }
        ImageEncoding::Png => compressed(image::ImageFormat::Png, "png")?,
        ImageEncoding::Jpeg => compressed(image::ImageFormat::Jpeg, "jpeg")?,
    })
}
