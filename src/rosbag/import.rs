//! A ROS 2 bag -> a EuRoC sequence (`tagloop import`), and `tagloop eval BAG.mcap`.
//!
//! Messages used (topics from [`Topics`]): `sensor_msgs/Image` (`mono8`, `rgb8`, `bgr8`) or
//! `sensor_msgs/CompressedImage` (`png`, `jpeg`) on the image topic, `sensor_msgs/CameraInfo`
//! (`plumb_bob`, required), `sensor_msgs/Imu` (required), `sensor_msgs/Range` (altimeter),
//! `nav_msgs/Odometry` for the quadrotor's ground truth and the ground robot (its pose is the
//! tag centre; its twist gives the speed and the yaw rate; the speed's rate of change is the
//! feedforward acceleration), `tf2_msgs/TFMessage` on `/tf_static` for the camera (and IMU)
//! mount. Every stream is stamped with `header.stamp` (the measurement time, not the log
//! time) and sorted; a repeated stamp is named and dropped. Other topics are listed and
//! ignored. Frames: [`crate::rep103`].
//!
//! Images are read in a second pass over the file and written as soon as every earlier
//! frame is written, so memory holds only the frames that arrived out of order.

use super::msgs::{self, CameraInfo, CompressedImage, Image, Imu, Odometry, Range, TfMessage};
use super::read::{Bag, RawMessage};
use super::{BagError, Topics, BODY_FRAME, METADATA_NAME, TF_STATIC};
use crate::dataset::eval::{evaluate_observed, EvalObserver, EvalOptions, EvalResult};
use crate::dataset::format::{CameraSensor, DatasetMeta, ImuSensor, FORMAT_VERSION, IDENTITY4};
use crate::dataset::{
    AltimeterRecord, GroundTruthRecord, ImuRecord, Problem, Sequence, SequenceWriter, TargetRecord,
    WriteSummary,
};
use crate::frames;
use crate::rep103;
use crate::stats::Sorted;
use image::GrayImage;
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Gravity written to `dataset.yaml` when the bag does not carry tagloop's metadata (the
/// value of `models/airframe.toml`; eval does not use it).
const DEFAULT_GRAVITY_MPS2: f64 = 9.81;

/// Import settings.
#[derive(Debug, Clone, Default)]
pub struct ImportOptions {
    /// The topics to read.
    pub topics: Topics,
    /// Tag geometry; default: the bag's `tagloop` metadata record (written by `export`).
    pub tag_id: Option<u32>,
    /// Edge of the tag's black border, m; default: the bag's `tagloop` metadata.
    pub tag_size_m: Option<f64>,
    /// Height of the tag plane above the ground, m; default: the bag's `tagloop` metadata.
    pub plate_height_m: Option<f64>,
}

/// A topic in the bag that the import did not use.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct UnknownTopic {
    /// The topic name.
    pub topic: String,
    /// Its schema name.
    pub schema: String,
    /// Messages on it.
    pub messages: usize,
}

/// What an import read and wrote.
#[derive(Debug, Clone, Serialize)]
pub struct ImportSummary {
    /// What the sequence writer wrote.
    pub written: WriteSummary,
    /// Topics in the bag that were not used.
    pub unknown_topics: Vec<UnknownTopic>,
    /// `tf_static` (with the frame names) or `nominal` (no transform found).
    pub camera_mount: String,
    /// MCAP chunks in the bag.
    pub chunks: usize,
    /// Damaged chunks skipped whole.
    pub chunks_skipped: usize,
    /// What was skipped (damaged chunks, undecodable or repeated messages, bad frames).
    pub problems: Vec<Problem>,
}

/// One stamped item of a stream, with where it came from (for messages).
struct Stamped<T> {
    t_ns: u64,
    log_ns: u64,
    v: T,
}

#[derive(Default)]
struct Streams {
    frames: Vec<Stamped<()>>,
    image_type: Option<String>,
    camera_info: Option<CameraInfo>,
    imu: Vec<Stamped<Imu>>,
    range: Vec<Stamped<Range>>,
    truth: Vec<Stamped<Odometry>>,
    target: Vec<Stamped<Odometry>>,
    tf_static: Vec<msgs::TransformStamped>,
    counts: BTreeMap<String, TopicSeen>,
    /// The first reason a message of a used topic was skipped, by topic.
    first_bad: HashMap<String, String>,
}

/// What a topic holds: its schema names and message encodings (two or more when several
/// channels share the topic) and its message count.
#[derive(Default)]
struct TopicSeen {
    schemas: Vec<String>,
    encodings: Vec<String>,
    messages: usize,
}

impl TopicSeen {
    fn schema(&self) -> String {
        self.schemas.join(" + ")
    }
}

impl Streams {
    /// What the bag holds on `topic`, for an error: its schemas, encodings, count and why
    /// its messages were not read; or, if it is absent, every topic of the bag.
    fn describe(&self, topic: &str) -> String {
        let list = |v: &[String]| {
            v.iter()
                .map(|x| format!("`{x}`"))
                .collect::<Vec<_>>()
                .join(" and ")
        };
        match self.counts.get(topic) {
            Some(t) => {
                let mut d = format!(
                    "`{topic}` has {} messages of type {} in message encoding {}",
                    t.messages,
                    list(&t.schemas),
                    list(&t.encodings)
                );
                if let Some(first) = self.first_bad.get(topic) {
                    d.push_str(&format!("; first skipped at {first}"));
                }
                d
            }
            None if self.counts.is_empty() => {
                format!("`{topic}` is absent: the bag has no message")
            }
            None => format!(
                "`{topic}` is absent; the bag has {}",
                self.counts
                    .iter()
                    .map(|(k, t)| format!(
                        "`{k}` ({} messages of `{}`, {})",
                        t.messages,
                        t.schema(),
                        t.encodings.join(" + ")
                    ))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }
    }
}

fn problem(file: &str, reason: String) -> Problem {
    Problem {
        file: file.to_string(),
        line: None,
        reason,
    }
}

/// The static transform `parent <- child` (`p_parent = R p_child + t`), composed along the
/// `/tf_static` tree from `child` up to `parent`; `None` if they are not connected.
fn static_transform(
    tfs: &[msgs::TransformStamped],
    parent: &str,
    child: &str,
) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let mut r = Matrix3::identity();
    let mut t = Vector3::zeros();
    let mut frame = child.to_string();
    for _ in 0..=tfs.len() {
        if frame == parent {
            return Some((r, t));
        }
        let tf = tfs.iter().find(|tf| tf.child_frame_id == frame)?;
        let [x, y, z, w] = tf.rotation_xyzw;
        let rp = frames::matrix_from_quat_wxyz([w, x, y, z]);
        // p_up = Rp p_frame + tp, and p_frame = r p_child + t.
        t = rp * t + Vector3::from(tf.translation);
        r = rp * r;
        frame = tf.header.frame_id.clone();
    }
    None
}

fn sort_stream<T>(v: &mut Vec<Stamped<T>>, topic: &str, problems: &mut Vec<Problem>) {
    let out_of_order = v.windows(2).filter(|w| w[1].t_ns < w[0].t_ns).count();
    if out_of_order > 0 {
        // Not a problem (bags are in receive order), but worth a line in the report.
        problems.push(problem(
            topic,
            format!("{out_of_order} messages out of header.stamp order; sorted"),
        ));
    }
    v.sort_by_key(|s| (s.t_ns, s.log_ns));
    let before = v.len();
    v.dedup_by_key(|s| s.t_ns);
    if v.len() < before {
        problems.push(problem(
            topic,
            format!(
                "{} messages repeat an earlier header.stamp; the later ones are dropped",
                before - v.len()
            ),
        ));
    }
}

/// The rate of a stream from the [`Sorted::median`] interval between its stamps; `None`
/// with fewer than two messages or a zero median interval.
fn median_rate_hz<T>(v: &[Stamped<T>]) -> Option<f64> {
    let m = Sorted::finite(v.windows(2).map(|w| (w[1].t_ns - w[0].t_ns) as f64)).median()?;
    (m > 0.0).then(|| 1e9 / m)
}

/// An image message (raw or compressed) as 8-bit gray.
pub(crate) fn gray_from_message(schema: &str, data: &[u8]) -> Result<(u64, GrayImage), String> {
    if schema == msgs::IMAGE {
        let m = Image::decode(data).map_err(|e| e.to_string())?;
        let ch = match m.encoding.as_str() {
            "mono8" | "8UC1" => 1usize,
            "rgb8" | "bgr8" => 3,
            other => {
                return Err(format!(
                    "image encoding `{other}` is not supported (mono8, rgb8, bgr8)"
                ))
            }
        };
        let (w, h, step) = (m.width as usize, m.height as usize, m.step as usize);
        if w == 0 || h == 0 || step < w * ch || m.data.len() < step * (h - 1) + w * ch {
            return Err(format!(
                "{}x{} {} image with step {} has {} data bytes",
                m.width,
                m.height,
                m.encoding,
                m.step,
                m.data.len()
            ));
        }
        let mut gray = Vec::with_capacity(w * h);
        for row in 0..h {
            let r = &m.data[row * step..row * step + w * ch];
            match m.encoding.as_str() {
                "rgb8" => gray.extend(r.chunks_exact(3).map(|p| luma(p[0], p[1], p[2]))),
                "bgr8" => gray.extend(r.chunks_exact(3).map(|p| luma(p[2], p[1], p[0]))),
                _ => gray.extend_from_slice(r),
            }
        }
        let img = GrayImage::from_raw(m.width, m.height, gray)
            .ok_or_else(|| "image buffer has the wrong size".to_string())?;
        Ok((m.header.stamp_ns, img))
    } else if schema == msgs::COMPRESSED_IMAGE {
        let m = CompressedImage::decode(data).map_err(|e| e.to_string())?;
        let f = m.format.to_ascii_lowercase();
        let fmt = if f.contains("png") {
            image::ImageFormat::Png
        } else if f.contains("jpeg") || f.contains("jpg") {
            image::ImageFormat::Jpeg
        } else {
            return Err(format!(
                "compressed format `{}` is not supported (png, jpeg)",
                m.format
            ));
        };
        let img = image::load_from_memory_with_format(&m.data, fmt)
            .map_err(|e| format!("cannot decode {}: {e}", m.format))?;
        Ok((m.header.stamp_ns, img.into_luma8()))
    } else {
        Err(format!("`{schema}` is not an image type"))
    }
}

/// Rec. 601 luma (integer weights summing to 1000, rounded): a gray pixel stays itself.
fn luma(r: u8, g: u8, b: u8) -> u8 {
    ((299 * r as u32 + 587 * g as u32 + 114 * b as u32 + 500) / 1000) as u8
}

/// The first pass: every non-image stream, and the stamps of the images.
fn collect(
    bag: &Bag,
    topics: &Topics,
    problems: &mut Vec<Problem>,
) -> Result<(Streams, super::read::ScanSummary), BagError> {
    let mut s = Streams::default();
    let mut bad: HashMap<String, usize> = HashMap::new();
    let mut first_bad: HashMap<String, String> = HashMap::new();
    let summary = bag.scan(|m: RawMessage| {
        let c = m.channel;
        let e = s.counts.entry(c.topic.clone()).or_default();
        e.messages += 1;
        if !e.schemas.contains(&c.schema_name) {
            e.schemas.push(c.schema_name.clone());
        }
        if !e.encodings.contains(&c.message_encoding) {
            e.encodings.push(c.message_encoding.clone());
        }
        let topic = c.topic.as_str();
        let used = [
            topics.image.as_str(),
            topics.camera_info.as_str(),
            topics.imu.as_str(),
            topics.range.as_str(),
            topics.truth.as_str(),
            topics.target.as_str(),
            TF_STATIC,
        ];
        if !used.contains(&topic) {
            return;
        }
        let mut fail = |reason: String| {
            *bad.entry(topic.to_string()).or_default() += 1;
            first_bad
                .entry(topic.to_string())
                .or_insert(format!("log time {} ns: {reason}", m.log_time_ns));
        };
        if c.message_encoding != "cdr" {
            fail(format!(
                "message encoding `{}` is not cdr",
                c.message_encoding
            ));
            return;
        }
        let ty = c.schema_name.as_str();
        let want: &[&str] = if topic == topics.image {
            &[msgs::IMAGE, msgs::COMPRESSED_IMAGE]
        } else if topic == topics.camera_info {
            &[msgs::CAMERA_INFO]
        } else if topic == topics.imu {
            &[msgs::IMU]
        } else if topic == topics.range {
            &[msgs::RANGE]
        } else if topic == topics.truth || topic == topics.target {
            &[msgs::ODOMETRY]
        } else {
            &[msgs::TF_MESSAGE]
        };
        if !want.contains(&ty) {
            fail(format!("type `{ty}` is not {}", want.join(" or ")));
            return;
        }
        let log_ns = m.log_time_ns;
        let res: Result<(), String> = (|| {
            if topic == topics.image {
                // Image and CompressedImage both start with the header.
                let mut r = super::cdr::CdrReader::new(m.data).map_err(|e| e.to_string())?;
                let sec = r.i32("header.stamp.sec").map_err(|e| e.to_string())?;
                let ns = r.u32("header.stamp.nanosec").map_err(|e| e.to_string())?;
                if sec < 0 || ns >= 1_000_000_000 {
                    return Err(format!("invalid header.stamp {sec} s {ns} ns"));
                }
                s.image_type.get_or_insert_with(|| ty.to_string());
                s.frames.push(Stamped {
                    t_ns: sec as u64 * 1_000_000_000 + ns as u64,
                    log_ns,
                    v: (),
                });
            } else if topic == topics.camera_info {
                let ci = CameraInfo::decode(m.data).map_err(|e| e.to_string())?;
                s.camera_info.get_or_insert(ci);
            } else if topic == topics.imu {
                let v = Imu::decode(m.data).map_err(|e| e.to_string())?;
                s.imu.push(Stamped {
                    t_ns: v.header.stamp_ns,
                    log_ns,
                    v,
                });
            } else if topic == topics.range {
                let v = Range::decode(m.data).map_err(|e| e.to_string())?;
                s.range.push(Stamped {
                    t_ns: v.header.stamp_ns,
                    log_ns,
                    v,
                });
            } else if topic == topics.truth {
                let v = Odometry::decode(m.data).map_err(|e| e.to_string())?;
                s.truth.push(Stamped {
                    t_ns: v.header.stamp_ns,
                    log_ns,
                    v,
                });
            } else if topic == topics.target {
                let v = Odometry::decode(m.data).map_err(|e| e.to_string())?;
                s.target.push(Stamped {
                    t_ns: v.header.stamp_ns,
                    log_ns,
                    v,
                });
            } else {
                let v = TfMessage::decode(m.data).map_err(|e| e.to_string())?;
                s.tf_static.extend(v.transforms);
            }
            Ok(())
        })();
        if let Err(e) = res {
            fail(e);
        }
    })?;
    let mut bad: Vec<_> = bad.into_iter().collect();
    bad.sort();
    for (topic, n) in bad {
        let first = first_bad.get(&topic).cloned().unwrap_or_default();
        problems.push(problem(
            &topic,
            format!("{n} messages skipped; first at {first}"),
        ));
    }
    s.first_bad = first_bad;
    Ok((s, summary))
}

/// Where tagloop's geometry comes from in a bag (an MCAP metadata record or `custom_data`).
const META_SOURCE: &str = "the bag's tagloop metadata (MCAP metadata record `tagloop`, or metadata.yaml custom_data `tagloop.*`)";

/// A geometry value: the flag's when given, else the bag's metadata entry `key`; either must
/// be a finite number in `[lo, hi]` (the error names the flag or the bag's field).
fn geometry_value(
    flag_value: Option<f64>,
    flag: &str,
    meta: &BTreeMap<String, String>,
    key: &str,
    (lo, hi): (f64, f64),
) -> Result<Option<f64>, String> {
    let in_range = |v: f64| v.is_finite() && (lo..=hi).contains(&v);
    if let Some(v) = flag_value {
        return if in_range(v) {
            Ok(Some(v))
        } else {
            Err(format!("{flag} {v} is outside [{lo}, {hi}]"))
        };
    }
    let Some(text) = meta.get(key) else {
        return Ok(None);
    };
    match text.trim().parse::<f64>() {
        Ok(v) if in_range(v) => Ok(Some(v)),
        Ok(v) => Err(format!(
            "{META_SOURCE}: field `{key}` is {v}, outside [{lo}, {hi}] (override it with {})",
            if flag.is_empty() {
                "nothing: fix the bag"
            } else {
                flag
            }
        )),
        Err(_) => Err(format!(
            "{META_SOURCE}: field `{key}` is `{text}`, not a number"
        )),
    }
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Imports `bag` into the new sequence directory `out` (which must not exist or be empty).
pub fn import(bag: &Path, out: &Path, opts: &ImportOptions) -> Result<ImportSummary, BagError> {
    opts.topics.check().map_err(|reason| BagError::Invalid {
        path: bag.to_path_buf(),
        reason,
    })?;
    let bag_files = Bag::open(bag)?;
    let invalid = |reason: String| BagError::Invalid {
        path: bag.to_path_buf(),
        reason,
    };
    let mut problems = Vec::new();
    let t = &opts.topics;
    let (mut s, scan_summary) = collect(&bag_files, t, &mut problems)?;
    problems.extend(scan_summary.problems.iter().cloned());
    if scan_summary.messages == 0 && !scan_summary.problems.is_empty() {
        return Err(BagError::NotMcap {
            path: bag.to_path_buf(),
            reason: scan_summary.problems[0].reason.clone(),
        });
    }
    let used = [
        &t.image,
        &t.camera_info,
        &t.imu,
        &t.range,
        &t.truth,
        &t.target,
    ];
    let unknown_topics: Vec<UnknownTopic> = s
        .counts
        .iter()
        .filter(|(k, _)| !used.contains(k) && k.as_str() != TF_STATIC)
        .map(|(k, seen)| UnknownTopic {
            topic: k.clone(),
            schema: seen.schema(),
            messages: seen.messages,
        })
        .collect();
    sort_stream(&mut s.frames, &t.image, &mut problems);
    sort_stream(&mut s.imu, &t.imu, &mut problems);
    sort_stream(&mut s.range, &t.range, &mut problems);
    sort_stream(&mut s.truth, &t.truth, &mut problems);
    sort_stream(&mut s.target, &t.target, &mut problems);
    if s.frames.is_empty() {
        return Err(invalid(format!(
            "no readable image ({} or {}, cdr) on `{}`: {}",
            msgs::IMAGE,
            msgs::COMPRESSED_IMAGE,
            t.image,
            s.describe(&t.image)
        )));
    }
    if s.imu.is_empty() {
        return Err(invalid(format!(
            "no readable {} (cdr) on `{}`: {}",
            msgs::IMU,
            t.imu,
            s.describe(&t.imu)
        )));
    }

    // Tag geometry: flags, else tagloop's metadata record.
    let meta_rec: BTreeMap<String, String> = scan_summary
        .metadata
        .iter()
        .find(|(n, _)| n == METADATA_NAME)
        .map(|(_, m)| m.clone())
        .unwrap_or_default();
    let geometry = |flag_value: Option<f64>, flag: &str, key: &str, lo: f64, hi: f64| {
        geometry_value(flag_value, flag, &meta_rec, key, (lo, hi)).map_err(invalid)
    };
    use crate::dataset::eval::{MAX_PLATE_HEIGHT_M, MAX_TAG_SIZE_M, MIN_TAG_SIZE_M};
    let tag_size_m = geometry(
        opts.tag_size_m,
        "--tag-size",
        "tag_size_m",
        MIN_TAG_SIZE_M,
        MAX_TAG_SIZE_M,
    )?
    .ok_or_else(|| {
        invalid("no tag size: pass --tag-size (the tag's black-border edge, m)".into())
    })?;
    let plate_height_m = geometry(
        opts.plate_height_m,
        "--plate-height",
        "plate_height_m",
        0.0,
        MAX_PLATE_HEIGHT_M,
    )?
    .ok_or_else(|| {
        invalid("no plate height: pass --plate-height (tag plane above the ground, m)".into())
    })?;
    // Gravity only documents the recording (eval does not use it): a plausible range.
    let gravity_mps2 = geometry(None, "", "gravity_mps2", 1.0, 30.0)?;
    let tag_id = match (opts.tag_id, meta_rec.get("tag_id")) {
        (Some(id), _) => id,
        (None, Some(v)) => v.trim().parse().map_err(|_| {
            invalid(format!(
                "{}: field `tag_id` is `{v}`, not a tag id (an integer >= 0)",
                META_SOURCE
            ))
        })?,
        (None, None) => return Err(invalid("no tag id: pass --tag-id".into())),
    };
    let tag_family = match meta_rec.get("tag_family") {
        Some(f) if !crate::detect::FAMILIES.contains(&f.as_str()) => {
            return Err(invalid(format!(
                "{META_SOURCE}: field `tag_family` is `{f}`, not one the detectors know ({})",
                crate::detect::FAMILIES.join(", ")
            )))
        }
        Some(f) => f.clone(),
        None => "tag36h11".into(),
    };
    let meta = DatasetMeta {
        format_version: FORMAT_VERSION,
        world_frame: "NED".into(),
        tag_family,
        tag_id,
        tag_size_m,
        plate_height_m,
        gravity_mps2: gravity_mps2.unwrap_or(DEFAULT_GRAVITY_MPS2),
        extra_tags: Vec::new(),
        comment: format!("tagloop import of {}", bag.display()),
    };

    // Camera: CameraInfo + the mount from /tf_static (else nominal).
    let ci = s.camera_info.clone().ok_or_else(|| {
        invalid(format!(
            "no readable {} (cdr) on `{}`: {}",
            msgs::CAMERA_INFO,
            t.camera_info,
            s.describe(&t.camera_info)
        ))
    })?;
    if ci.distortion_model != "plumb_bob" && !(ci.distortion_model.is_empty() && ci.d.is_empty()) {
        return Err(invalid(format!(
            "{}: distortion model `{}` is not supported (plumb_bob)",
            t.camera_info, ci.distortion_model
        )));
    }
    let mut d = ci.d.clone();
    d.resize(5, 0.0);
    if d[4] != 0.0 || d.len() > 5 {
        return Err(invalid(format!(
            "{}: k3 = {} (tagloop's camera model has k1, k2, p1, p2 only)",
            t.camera_info, d[4]
        )));
    }
    let cam_frame = ci.header.frame_id.clone();
    let (mount, r_cb, offset_b) = match static_transform(&s.tf_static, BODY_FRAME, &cam_frame) {
        Some((r_flu_c, t_flu)) => (
            format!("tf_static {BODY_FRAME} <- {cam_frame}"),
            rep103::camera_from_body_frd(&r_flu_c),
            rep103::frd_from_flu_vec([t_flu.x, t_flu.y, t_flu.z]),
        ),
        None => {
            problems.push(problem(
                TF_STATIC,
                format!(
                    "no static transform {BODY_FRAME} <- `{cam_frame}`; the nominal downward mount is used"
                ),
            ));
            (
                "nominal".to_string(),
                crate::frames::camera_from_body(),
                [0.0; 3],
            )
        }
    };
    let r_bs = r_cb.transpose();
    let mut t_bs = IDENTITY4;
    for i in 0..3 {
        for j in 0..3 {
            t_bs[i][j] = r_bs[(i, j)];
        }
        t_bs[i][3] = offset_b[i];
    }
    let camera = CameraSensor {
        comment: format!("imported from {} ({})", t.camera_info, mount),
        t_bs,
        rate_hz: median_rate_hz(&s.frames).unwrap_or(30.0),
        resolution: [ci.width, ci.height],
        intrinsics: [ci.k[0], ci.k[4], ci.k[2], ci.k[5]],
        distortion_coefficients: [d[0], d[1], d[2], d[3]],
    };
    // The first message's covariances, as densities (the bag's calibration, which eval uses).
    let imu_rate_hz = median_rate_hz(&s.imu).unwrap_or(100.0);
    let first = s.imu.first().map(|m| &m.v);
    let density =
        |c: fn(&Imu) -> &[f64; 9]| first.and_then(|m| Imu::noise_density(c(m), imu_rate_hz));
    let imu_sensor = ImuSensor {
        comment: format!("imported from {}", t.imu),
        t_bs: IDENTITY4,
        rate_hz: imu_rate_hz,
        gyroscope_noise_density: density(|m| &m.angular_velocity_covariance),
        gyroscope_random_walk: None,
        accelerometer_noise_density: density(|m| &m.linear_acceleration_covariance),
        accelerometer_random_walk: None,
    };
    let mut w = SequenceWriter::create(out, &meta, &camera, &imu_sensor)?;

    // IMU: rotated into base_link when it is in another (static) frame, then FLU -> FRD.
    let mut imu_rot: HashMap<String, Option<Matrix3<f64>>> = HashMap::new();
    let mut skipped_imu = 0usize;
    for m in &s.imu {
        let f = &m.v.header.frame_id;
        let rot = imu_rot
            .entry(f.clone())
            .or_insert_with(|| {
                if f == BODY_FRAME || f.is_empty() {
                    Some(Matrix3::identity())
                } else {
                    static_transform(&s.tf_static, BODY_FRAME, f).map(|(r, _)| r)
                }
            })
            .as_ref();
        let Some(r) = rot else {
            skipped_imu += 1;
            continue;
        };
        let g = r * Vector3::from(m.v.angular_velocity);
        let a = r * Vector3::from(m.v.linear_acceleration);
        let rec = ImuRecord {
            t_ns: m.t_ns,
            gyro_radps: rep103::frd_from_flu_vec([g.x, g.y, g.z]),
            accel_mps2: rep103::frd_from_flu_vec([a.x, a.y, a.z]),
        };
        if !(finite(&rec.gyro_radps) && finite(&rec.accel_mps2)) {
            skipped_imu += 1;
            continue;
        }
        w.write_imu(&rec)?;
    }
    if skipped_imu > 0 {
        problems.push(problem(
            &t.imu,
            format!("{skipped_imu} samples skipped (non-finite, or in a frame with no static transform to {BODY_FRAME})"),
        ));
    }
    // Altimeter: readings outside [min_range, max_range] are "no echo" (sensor_msgs/Range).
    for m in &s.range {
        let r = &m.v;
        if r.range.is_finite() && r.range >= r.min_range && r.range <= r.max_range {
            w.write_altimeter_record(&AltimeterRecord {
                t_ns: m.t_ns,
                range_m: r.range as f64,
            })?;
        }
    }
    for m in &s.truth {
        let o = &m.v;
        let [x, y, z, qw] = o.orientation_xyzw;
        let q = rep103::q_ned_frd_from_q_enu_flu([qw, x, y, z]);
        // REP-105: the twist is in the child (body) frame.
        let v_b = rep103::frd_from_flu_vec(o.linear);
        let v_n = frames::matrix_from_quat_wxyz(q) * Vector3::from(v_b);
        let rec = GroundTruthRecord {
            t_ns: m.t_ns,
            position_m: rep103::ned_from_enu_vec(o.position),
            q_wxyz: q,
            velocity_mps: [v_n.x, v_n.y, v_n.z],
            gyro_bias_radps: [0.0; 3],
            accel_bias_mps2: [0.0; 3],
        };
        if finite(&rec.position_m) && finite(&rec.q_wxyz) && finite(&rec.velocity_mps) {
            w.write_ground_truth(&rec)?;
        }
    }
    for (i, m) in s.target.iter().enumerate() {
        let o = &m.v;
        let [x, y, z, qw] = o.orientation_xyzw;
        // The acceleration input is the speed's rate of change (forward difference, the last
        // sample holds the previous one): Odometry carries no acceleration.
        let next = s
            .target
            .get(i + 1)
            .or(i.checked_sub(1).and_then(|k| s.target.get(k)));
        let u1 = match next {
            Some(n) if n.t_ns != m.t_ns => {
                let (a, b) = if n.t_ns > m.t_ns { (m, n) } else { (n, m) };
                (b.v.linear[0] - a.v.linear[0]) / ((b.t_ns - a.t_ns) as f64 * 1e-9)
            }
            _ => 0.0,
        };
        let rec = TargetRecord {
            t_ns: m.t_ns,
            position_ned_m: rep103::ned_from_enu_vec(o.position),
            psi_rad: rep103::yaw_ned_from_q_enu([qw, x, y, z]),
            speed_mps: o.linear[0],
            u1_mps2: u1,
            // FLU yaw rate is about up; NED's about down.
            u2_radps: -o.angular[2],
        };
        if finite(&rec.position_ned_m)
            && finite(&[rec.psi_rad, rec.speed_mps, rec.u1_mps2, rec.u2_radps])
        {
            w.write_target(&rec)?;
        }
    }

    // Second pass: images, written in stamp order.
    let order: Vec<u64> = s.frames.iter().map(|f| f.t_ns).collect();
    let mut next = 0usize;
    let mut pending: BTreeMap<u64, Option<GrayImage>> = BTreeMap::new();
    let mut written_stamps = std::collections::HashSet::new();
    let mut frame_problems: Vec<Problem> = Vec::new();
    let mut write_err: Option<BagError> = None;
    let image_topic = t.image.clone();
    let [rw, rh] = camera.resolution;
    let flush = |pending: &mut BTreeMap<u64, Option<GrayImage>>,
                 next: &mut usize,
                 w: &mut SequenceWriter,
                 err: &mut Option<BagError>| {
        while let Some(&t_ns) = order.get(*next) {
            let Some(img) = pending.remove(&t_ns) else {
                return;
            };
            *next += 1;
            if let (Some(img), None) = (img, err.as_ref()) {
                if let Err(e) = w.write_frame(t_ns, img.width(), img.height(), img.as_raw()) {
                    *err = Some(e.into());
                }
            }
        }
    };
    bag_files.scan(|m: RawMessage| {
        if m.channel.topic != image_topic || write_err.is_some() {
            return;
        }
        let r = gray_from_message(&m.channel.schema_name, m.data);
        let (t_ns, img) = match r {
            Ok((t, img)) => (t, Some(img)),
            Err(reason) => {
                // The stamp may still be readable (pass 1 listed it): mark it done.
                let t = super::cdr::CdrReader::new(m.data)
                    .and_then(|mut r| {
                        let s = r.i32("sec")?;
                        let n = r.u32("nanosec")?;
                        Ok(s.max(0) as u64 * 1_000_000_000 + n as u64)
                    })
                    .ok();
                frame_problems.push(problem(
                    &image_topic,
                    format!(
                        "frame at log time {} ns: {reason}; frame skipped",
                        m.log_time_ns
                    ),
                ));
                match t {
                    Some(t) => (t, None),
                    None => return,
                }
            }
        };
        let img = img.and_then(|img| {
            if (img.width(), img.height()) != (rw, rh) {
                frame_problems.push(problem(
                    &image_topic,
                    format!(
                        "frame {t_ns} ns is {}x{} but CameraInfo says {rw}x{rh}; frame skipped",
                        img.width(),
                        img.height()
                    ),
                ));
                None
            } else {
                Some(img)
            }
        });
        // Only the first message of a repeated stamp is a frame (as in pass 1).
        if order.binary_search(&t_ns).is_ok() && written_stamps.insert(t_ns) {
            pending.insert(t_ns, img);
            flush(&mut pending, &mut next, &mut w, &mut write_err);
        }
    })?;
    if let Some(e) = write_err {
        return Err(e);
    }
    let first_frame_problem = frame_problems.first().map(|p| p.reason.clone());
    problems.extend(frame_problems);
    let written = w.finish()?;
    if written.frames == 0 {
        return Err(invalid(format!(
            "no image on `{}` could be decoded (first: {})",
            t.image,
            first_frame_problem.unwrap_or_default()
        )));
    }
    Ok(ImportSummary {
        written,
        unknown_topics,
        camera_mount: mount,
        chunks: scan_summary.chunks,
        chunks_skipped: scan_summary.chunks_skipped,
        problems,
    })
}

/// `tagloop eval BAG.mcap`: the bag imported into a temporary sequence, evaluated by the
/// one [`crate::dataset::eval::evaluate`] (observed by `obs`); the import's problems lead
/// the report's `errors`.
pub fn evaluate_bag(
    bag: &Path,
    import_opts: &ImportOptions,
    eval_opts: &EvalOptions,
    obs: &mut dyn EvalObserver,
) -> Result<(EvalResult, ImportSummary), BagError> {
    let dir = tempfile::Builder::new()
        .prefix("tagloop-bag-")
        .tempdir()
        .map_err(|source| BagError::Io {
            path: std::env::temp_dir(),
            source,
        })?;
    let seq_dir = dir.path().join("seq");
    let summary = import(bag, &seq_dir, import_opts)?;
    let seq = Sequence::open(&seq_dir)?;
    let mut result = evaluate_observed(&seq, eval_opts, obs)?;
    let mut errors = summary.problems.clone();
    errors.append(&mut result.report.errors);
    result.report.errors = errors;
    Ok((result, summary))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(parent: &str, child: &str, t: [f64; 3], q_wxyz: [f64; 4]) -> msgs::TransformStamped {
        msgs::TransformStamped {
            header: msgs::Header {
                stamp_ns: 0,
                frame_id: parent.into(),
            },
            child_frame_id: child.into(),
            translation: t,
            rotation_xyzw: [q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]],
        }
    }

    #[test]
    fn static_transforms_compose_along_the_tree() {
        let s = std::f64::consts::FRAC_1_SQRT_2;
        // base_link -> camera_link: 10 cm forward; camera_link -> optical: 90 deg about z.
        let tfs = [
            tf(
                "base_link",
                "camera_link",
                [0.1, 0.0, 0.0],
                [1.0, 0.0, 0.0, 0.0],
            ),
            tf("camera_link", "optical", [0.0, 0.0, 0.0], [s, 0.0, 0.0, s]),
        ];
        let (r, t) = static_transform(&tfs, "base_link", "optical").unwrap();
        let x = r * Vector3::x();
        assert!((x - Vector3::y()).norm() < 1e-12, "{x}");
        assert!((t - Vector3::new(0.1, 0.0, 0.0)).norm() < 1e-12);
        assert!(static_transform(&tfs, "base_link", "lidar").is_none());
        let (r, _) = static_transform(&tfs, "base_link", "base_link").unwrap();
        assert_eq!(r, Matrix3::identity());
    }

    #[test]
    fn gray_pixels_survive_rgb_and_bgr() {
        for v in [0u8, 1, 77, 128, 254, 255] {
            assert_eq!(luma(v, v, v), v);
        }
        let img = Image {
            header: msgs::Header::default(),
            height: 1,
            width: 2,
            encoding: "bgr8".into(),
            is_bigendian: 0,
            step: 8, // padded rows are allowed
            data: vec![255, 0, 0, 0, 0, 255, 0, 0],
        };
        let (_, g) = gray_from_message(msgs::IMAGE, &img.encode()).unwrap();
        // Blue then red.
        assert_eq!(g.as_raw(), &vec![luma(0, 0, 255), luma(255, 0, 0)]);
        let mut bad = img.clone();
        bad.encoding = "16UC1".into();
        let e = gray_from_message(msgs::IMAGE, &bad.encode()).unwrap_err();
        assert!(e.contains("16UC1"), "{e}");
        let mut short = img;
        short.data.truncate(5);
        assert!(gray_from_message(msgs::IMAGE, &short.encode()).is_err());
    }
}
