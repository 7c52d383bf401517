//! A run as one MCAP file that Foxglove and Rerun open (`--mcap FILE.mcap` on `sim`,
//! `record`, `eval` and `bench latency`).
//!
//! Consumes what a run produces (camera frames, detections, the EKF, truth, commands; the
//! sim reports them through `SimObserver`); produces, stamped on the run's clock (sim time,
//! or the recording's stamps):
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/camera/image` | `foxglove.RawImage` (protobuf), `mono8` | every frame: in a sim the detector's view by default ([`sim::FrameMode`]) |
//! | `/camera/image_full` | `foxglove.RawImage`, `mono8` | a sim's occasional whole frame ([`sim::FrameOptions`]) |
//! | `/camera/calibration` | `foxglove.CameraCalibration`, `plumb_bob` | with every frame |
//! | `/camera/detections` | `foxglove.ImageAnnotations` | tag quad (green), centre (red), heading arrow (yellow), ROI box (blue), EKF-predicted tag (magenta), true centre (cyan) |
//! | `/tf` | `foxglove.FrameTransforms` | `world` (ENU) -> `quad` (truth, FLU), `quad_estimate`, `robot` (tag centre); `quad` -> `camera` (optical) |
//! | `/estimate/state`, `/truth/state`, `/control/command`, `/nis`, `/latency` | JSON schema | named fields with units in the names |
//!
//! The viewers work in REP-103 frames, so `/tf` is ENU / FLU (converted by
//! [`crate::rep103`]); the JSON topics keep tagloop's conventions (NED, FRD, the relative
//! state of `src/lib.rs`). Annotation pixels are shifted by half a pixel: Foxglove's origin
//! is the top-left corner of the top-left pixel, tagloop's (OpenCV's) its centre. The
//! run's configuration is an MCAP metadata record named `tagloop`.

use crate::camera::Camera;
use crate::estimate::camera_model::{ZHEADING, ZSIZE, ZU, ZV};
use crate::estimate::{PHI, PSI, PX, PY, PZ, THETA, VX, VY, VZ};
use crate::frames;
use crate::rep103;
use crate::sim::FrameReport;
use foxglove::messages as fg;
use foxglove::Encode;
use image::GrayImage;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use thiserror::Error;

pub mod sim;
pub use sim::{FrameMode, FrameOptions, McapWritten, SimMcap};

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

/// A JSON field value (`NaN` is written as `null`).
#[derive(Debug, Clone, Copy)]
pub enum Field {
    /// A number (`null` when not finite).
    Num(f64),
    /// A boolean.
    Bool(bool),
}

/// What the writer thread is asked to do (ids are assigned by the sending side).
enum Job {
    Schema {
        id: u16,
        name: String,
        encoding: String,
        data: Vec<u8>,
    },
    Channel {
        id: u16,
        schema_id: u16,
        topic: String,
        encoding: String,
        metadata: BTreeMap<String, String>,
    },
    Message {
        channel: u16,
        sequence: u32,
        t_ns: u64,
        data: Vec<u8>,
    },
    Metadata(::mcap::records::Metadata),
}

/// The MCAP file of one run. Messages are encoded on the caller's thread and written (and
/// flushed to disk) by a writer thread behind a bounded queue, so the run pays for the
/// encoding only; a slow disk blocks the run rather than filling memory.
pub struct McapRun {
    tx: Option<crossbeam_channel::Sender<Job>>,
    thread: Option<std::thread::JoinHandle<Result<(), VizError>>>,
    path: PathBuf,
    channels: HashMap<String, u16>,
    next_id: u16,
    seq: HashMap<u16, u32>,
    /// Channel metadata of topics not yet written ([`McapRun::topic_metadata`]).
    topic_meta: HashMap<String, BTreeMap<String, String>>,
    /// The first error on this side; the run goes on and [`McapRun::finish`] reports it.
    error: Option<VizError>,
}

fn ts(t_ns: u64) -> fg::Timestamp {
    fg::Timestamp::new((t_ns / 1_000_000_000) as u32, (t_ns % 1_000_000_000) as u32)
}

/// Seconds of run time to a stamp; negative or non-finite times stamp 0.
pub fn ns(t_s: f64) -> u64 {
    crate::dataset::format::ns_from_s(t_s).unwrap_or(0)
}

fn json_schema(title: &str, fields: &[(&str, Field)]) -> String {
    let props: Vec<String> = fields
        .iter()
        .map(|(k, v)| {
            let ty = match v {
                Field::Num(_) => "[\"number\", \"null\"]",
                Field::Bool(_) => "\"boolean\"",
            };
            format!("\"{k}\": {{\"type\": {ty}}}")
        })
        .collect();
    format!(
        "{{\"title\": \"{title}\", \"type\": \"object\", \"properties\": {{{}}}}}",
        props.join(", ")
    )
}

fn json_message(fields: &[(&str, Field)]) -> String {
    let parts: Vec<String> = fields
        .iter()
        .map(|(k, v)| match v {
            Field::Num(x) if x.is_finite() => format!("\"{k}\":{x:?}"),
            Field::Num(_) => format!("\"{k}\":null"),
            Field::Bool(b) => format!("\"{k}\":{b}"),
        })
        .collect();
    format!("{{{}}}", parts.join(","))
}

/// The writer thread: applies the jobs in order; after an error it drains the queue (so the
/// run never blocks on it) and reports that error.
fn writer_loop(
    mut w: ::mcap::Writer<BufWriter<File>>,
    rx: crossbeam_channel::Receiver<Job>,
    path: PathBuf,
) -> Result<(), VizError> {
    let e = |source| VizError::Mcap {
        path: path.clone(),
        source,
    };
    let mut first: Option<VizError> = None;
    for job in rx {
        if first.is_some() {
            continue;
        }
        let r = match job {
            Job::Schema {
                id,
                name,
                encoding,
                data,
            } => w
                .add_schema_with_id(id, &name, &encoding, &data)
                .map(|_| ()),
            Job::Channel {
                id,
                schema_id,
                topic,
                encoding,
                metadata,
            } => w
                .add_channel_with_id(id, schema_id, &topic, &encoding, &metadata)
                .map(|_| ()),
            Job::Message {
                channel,
                sequence,
                t_ns,
                data,
            } => w.write_to_known_channel(
                &::mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence,
                    log_time: t_ns,
                    publish_time: t_ns,
                },
                &data,
            ),
            Job::Metadata(m) => w.write_metadata(&m),
        };
        if let Err(err) = r {
            first = Some(e(err));
        }
    }
    if let Some(err) = first {
        return Err(err);
    }
    w.finish().map(|_| ()).map_err(e)
}

impl McapRun {
    /// Creates `path` with uncompressed chunks; an existing file is only replaced with
    /// `force`.
    pub fn create(path: &Path, force: bool) -> Result<Self, VizError> {
        Self::create_with(path, force, None)
    }

    /// [`McapRun::create`] with chunks compressed by `compression` at its fastest level
    /// (zstd level 1, one thread: the writer thread is one of the run's threads; LZ4's
    /// default fast mode).
    pub fn create_with(
        path: &Path,
        force: bool,
        compression: Option<Compression>,
    ) -> Result<Self, VizError> {
        if path.exists() && !force {
            return Err(VizError::Exists {
                path: path.to_path_buf(),
            });
        }
        let file = File::create(path).map_err(|source| VizError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let level = match compression {
            Some(Compression::Zstd) => 1,
            _ => 0,
        };
        let w = ::mcap::WriteOptions::new()
            .profile("")
            .library(concat!("tagloop ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .compression_level(level)
            .compression_threads(0)
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|source| VizError::Mcap {
                path: path.to_path_buf(),
                source,
            })?;
        let (tx, rx) = crossbeam_channel::bounded(256);
        let p = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || writer_loop(w, rx, p))
            .map_err(|source| VizError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            path: path.to_path_buf(),
            channels: HashMap::new(),
            next_id: 1,
            seq: HashMap::new(),
            topic_meta: HashMap::new(),
            error: None,
        })
    }

    fn keep(&mut self, r: Result<(), VizError>) {
        if let (Err(e), None) = (r, &self.error) {
            self.error = Some(e);
        }
    }

    fn send(&mut self, job: Job) -> Result<(), VizError> {
        let gone = || VizError::Io {
            path: self.path.clone(),
            source: std::io::Error::other("the MCAP writer thread stopped"),
        };
        match &self.tx {
            Some(tx) => tx.send(job).map_err(|_| gone()),
            None => Err(gone()),
        }
    }

    fn channel(
        &mut self,
        topic: &str,
        schema: (&str, &str, &[u8]),
        message_encoding: &str,
    ) -> Result<u16, VizError> {
        if let Some(&c) = self.channels.get(topic) {
            return Ok(c);
        }
        // One schema per channel: ids are shared.
        let id = self.next_id;
        self.next_id = self
            .next_id
            .checked_add(1)
            .ok_or_else(|| VizError::Encode {
                topic: topic.into(),
                reason: "too many channels".into(),
            })?;
        self.send(Job::Schema {
            id,
            name: schema.0.into(),
            encoding: schema.1.into(),
            data: schema.2.to_vec(),
        })?;
        let metadata = self.topic_meta.remove(topic).unwrap_or_default();
        self.send(Job::Channel {
            id,
            schema_id: id,
            topic: topic.into(),
            encoding: message_encoding.into(),
            metadata,
        })?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    fn put(&mut self, channel: u16, t_ns: u64, data: Vec<u8>) -> Result<(), VizError> {
        let n = self.seq.entry(channel).or_default();
        *n += 1;
        let sequence = *n;
        self.send(Job::Message {
            channel,
            sequence,
            t_ns,
            data,
        })
    }

    /// One Foxglove well-known message (protobuf).
    pub fn write<T: Encode>(&mut self, topic: &str, t_ns: u64, msg: &T) {
        let r = (|| {
            let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
            msg.encode(&mut buf).map_err(|e| VizError::Encode {
                topic: topic.into(),
                reason: e.to_string(),
            })?;
            self.put_encoded::<T>(topic, t_ns, buf)
        })();
        self.keep(r);
    }

    /// An already encoded message of type `T` on `topic`.
    fn put_encoded<T: Encode>(
        &mut self,
        topic: &str,
        t_ns: u64,
        data: Vec<u8>,
    ) -> Result<(), VizError> {
        let c = match self.channels.get(topic) {
            Some(&c) => c,
            None => {
                let schema = T::get_schema().ok_or_else(|| VizError::Encode {
                    topic: topic.into(),
                    reason: "no schema".into(),
                })?;
                self.channel(
                    topic,
                    (&schema.name, &schema.encoding, &schema.data),
                    &T::get_message_encoding(),
                )?
            }
        };
        self.put(c, t_ns, data)
    }

    /// One JSON message; the schema (written with the first message) lists the same fields.
    pub fn write_json(&mut self, topic: &str, title: &str, t_ns: u64, fields: &[(&str, Field)]) {
        let r = (|| {
            let c = match self.channels.get(topic) {
                Some(&c) => c,
                None => {
                    let schema = json_schema(title, fields);
                    self.channel(topic, (title, "jsonschema", schema.as_bytes()), "json")?
                }
            };
            self.put(c, t_ns, json_message(fields).into_bytes())
        })();
        self.keep(r);
    }

    /// Channel metadata for `topic` (e.g. what its images show), written with the channel:
    /// call it before the topic's first message.
    pub fn topic_metadata(&mut self, topic: &str, entries: BTreeMap<String, String>) {
        self.topic_meta.insert(topic.to_string(), entries);
    }

    /// The run's configuration (an MCAP metadata record).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) {
        let r = self.send(Job::Metadata(::mcap::records::Metadata {
            name: name.to_string(),
            metadata: entries,
        }));
        self.keep(r);
    }

    /// A gray frame on `/camera/image` and the calibration on `/camera/calibration`.
    pub fn camera_frame(&mut self, t_ns: u64, image: &GrayImage, camera: &Camera) {
        self.camera_frame_with(t_ns, image.dimensions(), camera, |px| {
            let src = image
                .as_raw()
                .get(..px.len())
                .ok_or("image buffer too short")?;
            px.copy_from_slice(src);
            Ok(())
        });
    }

    /// [`McapRun::camera_frame`] for a `width x height` frame that `fill` writes (row-major,
    /// one byte per pixel, the slice zeroed before) straight into the message; a `fill`
    /// error skips the frame and is reported by [`McapRun::finish`].
    pub fn camera_frame_with(
        &mut self,
        t_ns: u64,
        size: (u32, u32),
        camera: &Camera,
        fill: impl FnOnce(&mut [u8]) -> Result<(), String>,
    ) {
        self.image_with("/camera/image", t_ns, size, fill);
        self.calibration(t_ns, camera);
    }

    /// A mono8 `foxglove.RawImage` on `topic` (frame `camera`) that `fill` writes as in
    /// [`McapRun::camera_frame_with`], without the calibration.
    pub fn image_with(
        &mut self,
        topic: &str,
        t_ns: u64,
        (w, h): (u32, u32),
        fill: impl FnOnce(&mut [u8]) -> Result<(), String>,
    ) {
        let r = raw_image_message(topic, t_ns, w, h, fill)
            .and_then(|buf| self.put_encoded::<fg::RawImage>(topic, t_ns, buf));
        self.keep(r);
    }

    /// The camera's calibration on `/camera/calibration`.
    fn calibration(&mut self, t_ns: u64, camera: &Camera) {
        let k = &camera.k;
        let d = &camera.distortion;
        self.write(
            "/camera/calibration",
            t_ns,
            &fg::CameraCalibration {
                timestamp: Some(ts(t_ns)),
                frame_id: "camera".into(),
                width: k.width,
                height: k.height,
                distortion_model: "plumb_bob".into(),
                d: vec![d.k1, d.k2, d.p1, d.p2, 0.0],
                k: vec![k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                p: vec![
                    k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
                ],
            },
        );
    }

    /// The detection overlay on `/camera/detections`.
    pub fn detections(&mut self, t_ns: u64, r: &FrameReport<'_>) {
        self.write("/camera/detections", t_ns, &annotations(t_ns, r));
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the index and closes the file; reports the first error of the run.
    pub fn finish(mut self) -> Result<PathBuf, VizError> {
        self.tx = None;
        let written = match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(VizError::Io {
                path: self.path.clone(),
                source: std::io::Error::other("the MCAP writer thread panicked"),
            }),
            None => Ok(()),
        };
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        written?;
        Ok(self.path.clone())
    }
}

impl Drop for McapRun {
    fn drop(&mut self) {
        // Closing the queue lets the writer finish the file; wait so it is complete.
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// `RawImage.data`: field 6, length-delimited.
const RAW_IMAGE_DATA_KEY: u8 = (6 << 3) | 2;

/// An encoded `foxglove.RawImage` (mono8) whose pixels `fill` writes in place: the fields
/// before `data` (tags 1-5), `data`, then `frame_id` (tag 7), i.e. prost's tag order, so
/// the bytes equal the plain encoding of the same message without a copy of the pixels.
fn raw_image_message(
    topic: &str,
    t_ns: u64,
    w: u32,
    h: u32,
    fill: impl FnOnce(&mut [u8]) -> Result<(), String>,
) -> Result<Vec<u8>, VizError> {
    let err = |reason: String| VizError::Encode {
        topic: topic.into(),
        reason,
    };
    let n = w as usize * h as usize;
    let head = fg::RawImage {
        timestamp: Some(ts(t_ns)),
        frame_id: String::new(),
        width: w,
        height: h,
        encoding: "mono8".into(),
        step: w,
        data: Default::default(),
    };
    let tail = fg::RawImage {
        timestamp: None,
        frame_id: "camera".into(),
        width: 0,
        height: 0,
        encoding: String::new(),
        step: 0,
        data: Default::default(),
    };
    let mut buf = Vec::with_capacity(n + 64);
    head.encode(&mut buf).map_err(|e| err(e.to_string()))?;
    buf.push(RAW_IMAGE_DATA_KEY);
    let mut len = n as u64;
    while len >= 0x80 {
        buf.push((len as u8) | 0x80);
        len >>= 7;
    }
    buf.push(len as u8);
    let start = buf.len();
    buf.resize(start + n, 0);
    fill(&mut buf[start..]).map_err(|e| err(format!("frame at {t_ns} ns not written: {e}")))?;
    tail.encode(&mut buf).map_err(|e| err(e.to_string()))?;
    Ok(buf)
}

fn color(r: f64, g: f64, b: f64) -> Option<fg::Color> {
    Some(fg::Color { r, g, b, a: 1.0 })
}

/// Foxglove pixel coordinates of a tagloop (OpenCV-convention) pixel.
fn px(p: [f64; 2]) -> fg::Point2 {
    fg::Point2 {
        x: p[0] + 0.5,
        y: p[1] + 0.5,
    }
}

fn polyline(
    t_ns: u64,
    kind: fg::points_annotation::Type,
    pts: Vec<fg::Point2>,
    c: Option<fg::Color>,
    thickness: f64,
) -> fg::PointsAnnotation {
    fg::PointsAnnotation {
        timestamp: Some(ts(t_ns)),
        r#type: kind as i32,
        points: pts,
        outline_color: c,
        outline_colors: vec![],
        fill_color: None,
        thickness,
        metadata: vec![],
    }
}

fn circle(t_ns: u64, p: [f64; 2], diameter: f64, c: Option<fg::Color>) -> fg::CircleAnnotation {
    fg::CircleAnnotation {
        timestamp: Some(ts(t_ns)),
        position: Some(px(p)),
        diameter,
        thickness: 2.0,
        fill_color: None,
        outline_color: c,
        metadata: vec![],
    }
}

/// The tip of a heading arrow of length `len` from `c` (crate heading convention: from image
/// -y towards +x).
fn heading_tip(c: [f64; 2], heading_rad: f64, len: f64) -> [f64; 2] {
    let (s, co) = heading_rad.sin_cos();
    [c[0] + len * s, c[1] - len * co]
}

/// The overlay of one frame.
pub fn annotations(t_ns: u64, r: &FrameReport<'_>) -> fg::ImageAnnotations {
    use fg::points_annotation::Type;
    let mut points = Vec::new();
    let mut circles = Vec::new();
    let mut texts = Vec::new();
    if let Some(d) = r.detection {
        points.push(polyline(
            t_ns,
            Type::LineLoop,
            d.corners.iter().map(|&c| px(c)).collect(),
            color(0.0, 0.86, 0.0),
            2.0,
        ));
        circles.push(circle(t_ns, d.center, 6.0, color(0.9, 0.0, 0.0)));
        let tip = heading_tip(d.center, d.heading_rad, 0.5 * d.size_px);
        let back = 0.15 * d.size_px;
        let l = heading_tip(tip, d.heading_rad + 2.6, back);
        let rr = heading_tip(tip, d.heading_rad - 2.6, back);
        points.push(polyline(
            t_ns,
            Type::LineList,
            vec![px(d.center), px(tip), px(tip), px(l), px(tip), px(rr)],
            color(1.0, 0.78, 0.0),
            2.0,
        ));
        texts.push(fg::TextAnnotation {
            timestamp: Some(ts(t_ns)),
            position: Some(px([d.corners[0][0], d.corners[0][1] + 14.0])),
            text: format!("id {} size {:.1} px", d.id, d.size_px),
            font_size: 12.0,
            text_color: color(0.0, 0.86, 0.0),
            background_color: Some(fg::Color {
                r: 0.0,
                g: 0.0,
                b: 0.0,
                a: 0.5,
            }),
            metadata: vec![],
        });
    }
    if let Some(roi) = r.roi {
        let (x0, y0) = (roi.x as f64, roi.y as f64);
        let (x1, y1) = (x0 + roi.width as f64, y0 + roi.height as f64);
        // ROI bounds are pixel edges already: no half-pixel shift.
        let p = |x: f64, y: f64| fg::Point2 { x, y };
        points.push(polyline(
            t_ns,
            Type::LineLoop,
            vec![p(x0, y0), p(x1, y0), p(x1, y1), p(x0, y1)],
            color(0.2, 0.4, 1.0),
            1.0,
        ));
    }
    if let Some(z) = r.predicted {
        let c = [z[ZU], z[ZV]];
        if c.iter().all(|v| v.is_finite()) && z[ZSIZE].is_finite() {
            // The predicted tag: a square of the predicted size turned by the predicted heading.
            let half = 0.5 * z[ZSIZE];
            let (s, co) = z[ZHEADING].sin_cos();
            let corner = |a: f64, b: f64| px([c[0] + a * co - b * s, c[1] + a * s + b * co]);
            points.push(polyline(
                t_ns,
                Type::LineLoop,
                vec![
                    corner(-half, -half),
                    corner(half, -half),
                    corner(half, half),
                    corner(-half, half),
                ],
                color(0.9, 0.0, 0.9),
                1.0,
            ));
            circles.push(circle(t_ns, c, 4.0, color(0.9, 0.0, 0.9)));
        }
    }
    if r.truth_center_px.iter().all(|v| v.is_finite()) {
        circles.push(circle(t_ns, r.truth_center_px, 3.0, color(0.0, 0.9, 0.9)));
    }
    fg::ImageAnnotations {
        timestamp: Some(ts(t_ns)),
        circles,
        points,
        texts,
        metadata: vec![],
    }
}

/// A pose in the viewers' frames: ENU position, FLU-to-ENU rotation.
fn transform(
    t_ns: u64,
    parent: &str,
    child: &str,
    p_enu: [f64; 3],
    q_wxyz: [f64; 4],
) -> fg::FrameTransform {
    fg::FrameTransform {
        timestamp: Some(ts(t_ns)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(fg::Vector3 {
            x: p_enu[0],
            y: p_enu[1],
            z: p_enu[2],
        }),
        rotation: Some(fg::Quaternion {
            x: q_wxyz[1],
            y: q_wxyz[2],
            z: q_wxyz[3],
            w: q_wxyz[0],
        }),
    }
}

/// The JSON fields of the 9-state relative estimate, through the estimator's index constants.
pub fn state_fields(
    x: &[f64; 9],
    prefix: &'static [&'static str; 9],
) -> [(&'static str, Field); 9] {
    let idx = [PX, PY, PZ, VX, VY, VZ, PHI, THETA, PSI];
    std::array::from_fn(|k| (prefix[k], Field::Num(x[idx[k]])))
}

const STATE_NAMES: [&str; 9] = [
    "p_x_m",
    "p_y_m",
    "p_z_m",
    "v_x_mps",
    "v_y_mps",
    "v_z_mps",
    "phi_rad",
    "theta_rad",
    "psi_rel_rad",
];
const SIGMA_NAMES: [&str; 9] = [
    "sigma_p_x_m",
    "sigma_p_y_m",
    "sigma_p_z_m",
    "sigma_v_x_mps",
    "sigma_v_y_mps",
    "sigma_v_z_mps",
    "sigma_phi_rad",
    "sigma_theta_rad",
    "sigma_psi_rel_rad",
];

/// `/estimate/state` and `/nis` of one estimate (shared by the sim and eval).
pub fn write_estimate(
    run: &mut McapRun,
    t_ns: u64,
    est_x: &[f64; 9],
    est_sigma: &[f64; 9],
    flags: &[(&'static str, Field)],
) {
    let mut f: Vec<(&str, Field)> = state_fields(est_x, &STATE_NAMES).to_vec();
    f.extend(state_fields(est_sigma, &SIGMA_NAMES));
    f.push(("height_above_tag_m", Field::Num(-est_x[PZ])));
    f.extend_from_slice(flags);
    run.write_json("/estimate/state", "tagloop.EstimateState", t_ns, &f);
}

/// `/truth/state` (relative state, plus any absolute fields).
pub fn write_truth(
    run: &mut McapRun,
    t_ns: u64,
    truth_x: &[f64; 9],
    extra: &[(&'static str, Field)],
) {
    let mut f: Vec<(&str, Field)> = state_fields(truth_x, &STATE_NAMES).to_vec();
    f.push(("height_above_tag_m", Field::Num(-truth_x[PZ])));
    f.extend_from_slice(extra);
    run.write_json("/truth/state", "tagloop.TruthState", t_ns, &f);
}

/// The run's configuration as metadata entries: every top-level key of `config`'s JSON.
pub fn config_entries(config: &impl serde::Serialize) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    match serde_json::to_value(config) {
        Ok(serde_json::Value::Object(m)) => {
            for (k, v) in m {
                let s = match v {
                    serde_json::Value::String(s) => s,
                    v => v.to_string(),
                };
                out.insert(k, s);
            }
        }
        Ok(v) => {
            out.insert("config".into(), v.to_string());
        }
        Err(e) => {
            out.insert("config_error".into(), e.to_string());
        }
    }
    out
}

/// The poses `/tf` shows (tagloop conventions in, viewer frames out).
struct Poses {
    quad_ned_m: [f64; 3],
    quad_euler_rad: [f64; 3],
    /// The tag centre, NED.
    tag_ned_m: [f64; 3],
    robot_heading_rad: f64,
    /// The relative estimate (crate convention).
    est_x: [f64; 9],
    est_initialized: bool,
}

impl Poses {
    /// `world` (ENU) -> `quad` (truth, FLU), `robot` (tag centre), `quad_estimate` (the
    /// estimate placed on the true tag: `p_quad = p_tag + R_v^v1(psi_est)^T p`, with
    /// `psi_est = psi_rel + psi_t`); `quad` -> `camera` (optical frame).
    fn transforms(&self, t_ns: u64, camera: &Camera) -> fg::FrameTransforms {
        let [phi, theta, psi] = self.quad_euler_rad;
        let q_quad =
            rep103::q_enu_flu_from_q_ned_frd(frames::quat_wxyz_from_euler(phi, theta, psi));
        let x = &self.est_x;
        let psi_est = x[PSI] + self.robot_heading_rad;
        let p_rel = nalgebra::Vector3::new(x[PX], x[PY], x[PZ]);
        let p_est = nalgebra::Vector3::from(self.tag_ned_m)
            + crate::frames::vehicle1_from_vehicle(psi_est).transpose() * p_rel;
        let q_est = rep103::q_enu_flu_from_q_ned_frd(frames::quat_wxyz_from_euler(
            x[PHI], x[THETA], psi_est,
        ));
        let r_flu_c = rep103::flu_from_camera(&camera.camera_from_body);
        let off = camera.offset_b;
        let mut transforms = vec![
            transform(
                t_ns,
                "world",
                "quad",
                rep103::enu_from_ned_vec(self.quad_ned_m),
                q_quad,
            ),
            transform(
                t_ns,
                "world",
                "robot",
                rep103::enu_from_ned_vec(self.tag_ned_m),
                rep103::q_enu_level_from_yaw_ned(self.robot_heading_rad),
            ),
            transform(
                t_ns,
                "quad",
                "camera",
                rep103::flu_from_frd_vec([off.x, off.y, off.z]),
                frames::quat_wxyz_from_matrix(&r_flu_c),
            ),
        ];
        if self.est_initialized && p_est.iter().all(|v| v.is_finite()) {
            transforms.push(transform(
                t_ns,
                "world",
                "quad_estimate",
                rep103::enu_from_ned_vec([p_est.x, p_est.y, p_est.z]),
                q_est,
            ));
        }
        fg::FrameTransforms { transforms }
    }
}

/// Writes an evaluation (`eval --mcap`; nothing when `run` is `None`): the frames and
/// detections as they are decoded, then [`EvalMcap::finish`] adds the estimate, the truth,
/// the NIS and `/tf` on the recording's clock.
pub struct EvalMcap {
    /// The run file (`None`: no `--mcap`, nothing is written).
    pub run: Option<McapRun>,
    /// The sequence under evaluation (its camera, ground truth and target), from `start`.
    seq: Option<crate::dataset::Sequence>,
    camera: Option<Camera>,
}

impl EvalMcap {
    /// An evaluation writer into `run` (nothing when `None`).
    pub fn new(run: Option<McapRun>) -> Self {
        Self {
            run,
            seq: None,
            camera: None,
        }
    }

    /// Writes the result's streams and closes the file; `None` without `--mcap`.
    pub fn finish(
        mut self,
        r: &crate::dataset::eval::EvalResult,
    ) -> Result<Option<PathBuf>, VizError> {
        let Some(mut run) = self.run.take() else {
            return Ok(None);
        };
        for s in &r.samples {
            write_estimate(&mut run, s.t_ns, &s.est_x, &s.est_sigma, &[]);
            if let Some(t) = &s.truth_x {
                write_truth(&mut run, s.t_ns, t, &[]);
            }
            run.write_json(
                "/nis",
                "tagloop.Nis",
                s.t_ns,
                &[("nees_9dof", Field::Num(s.nees.unwrap_or(f64::NAN)))],
            );
            if let (Some(seq), Some(cam)) = (&self.seq, &self.camera) {
                let gt = seq.ground_truth_at(s.t_ns);
                let tg = seq.target_at(s.t_ns);
                if let (Some(gt), Some(tg)) = (gt, tg) {
                    let e = gt.euler_rad();
                    let pose = Poses {
                        quad_ned_m: gt.position_m,
                        quad_euler_rad: e,
                        tag_ned_m: tg.position_ned_m,
                        robot_heading_rad: tg.psi_rad,
                        est_x: s.est_x,
                        est_initialized: true,
                    };
                    run.write("/tf", s.t_ns, &pose.transforms(s.t_ns, cam));
                }
            }
        }
        for i in &r.innovations {
            run.write_json(
                "/camera/nis",
                "tagloop.CameraNis",
                i.t_ns,
                &[
                    (
                        "center_nis_2dof",
                        Field::Num(i.center_nis.unwrap_or(f64::NAN)),
                    ),
                    (
                        "camera_nis",
                        Field::Num(i.camera_nis.map(|c| c.0).unwrap_or(f64::NAN)),
                    ),
                    (
                        "camera_nis_dof",
                        Field::Num(i.camera_nis.map(|c| c.1 as f64).unwrap_or(f64::NAN)),
                    ),
                ],
            );
        }
        run.finish().map(Some)
    }
}

impl crate::dataset::eval::EvalObserver for EvalMcap {
    fn start(&mut self, seq: &crate::dataset::Sequence) {
        if self.run.is_some() {
            self.camera = Some(seq.camera.camera());
            self.seq = Some(seq.clone());
        }
    }
    fn frame(&mut self, t_ns: u64, image: &GrayImage, r: &FrameReport<'_>) {
        if let (Some(run), Some(cam)) = (self.run.as_mut(), self.camera.as_ref()) {
            run.camera_frame(t_ns, image, cam);
            run.detections(t_ns, r);
        }
    }
}

/// `bench latency --mcap`: one `/latency` message per frame, stamped with its capture time
/// on the pipeline clock (stage busy times, queueing and end to end, us; `null` where the
/// frame never got).
pub fn write_latency(run: &mut McapRun, records: &[crate::pipeline::stats::FrameRecord]) {
    use crate::pipeline::stage::{CONTROL, DETECT, ESTIMATE};
    for r in records {
        let n = r.stages_reached();
        let busy = |i: usize| {
            Field::Num(if i < n {
                r.meta.stages[i].busy_ns() as f64 / 1e3
            } else {
                f64::NAN
            })
        };
        let us = |v: Option<u64>| Field::Num(v.map(|x| x as f64 / 1e3).unwrap_or(f64::NAN));
        run.write_json(
            "/latency",
            "tagloop.FrameLatency",
            r.meta.capture_ns,
            &[
                ("seq", Field::Num(r.meta.seq as f64)),
                ("completed", Field::Bool(r.e2e_ns().is_some())),
                ("detect_us", busy(DETECT)),
                ("estimate_us", busy(ESTIMATE)),
                ("control_us", busy(CONTROL)),
                ("queue_us", us(r.queue_ns())),
                ("e2e_us", us(r.e2e_ns())),
            ],
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_schema_and_message_name_the_same_fields() {
        let f = [
            ("p_x_m", Field::Num(1.5)),
            ("nan_m", Field::Num(f64::NAN)),
            ("ok", Field::Bool(true)),
        ];
        let m: serde_json::Value = serde_json::from_str(&json_message(&f)).unwrap();
        assert_eq!(m["p_x_m"], 1.5);
        assert!(m["nan_m"].is_null(), "NaN is null, not an invalid token");
        assert_eq!(m["ok"], true);
        let s: serde_json::Value = serde_json::from_str(&json_schema("T", &f)).unwrap();
        let props = s["properties"].as_object().unwrap();
        assert_eq!(props.len(), 3);
        assert_eq!(s["properties"]["ok"]["type"], "boolean");
    }

    #[test]
    fn heading_arrow_points_up_the_image_at_zero() {
        let tip = heading_tip([10.0, 10.0], 0.0, 5.0);
        assert!((tip[0] - 10.0).abs() < 1e-12 && (tip[1] - 5.0).abs() < 1e-12);
        let tip = heading_tip([10.0, 10.0], std::f64::consts::FRAC_PI_2, 5.0);
        assert!((tip[0] - 15.0).abs() < 1e-12 && (tip[1] - 10.0).abs() < 1e-12);
    }

    #[test]
    fn refuses_to_overwrite_without_force() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("run.mcap");
        std::fs::write(&p, b"keep me").unwrap();
        assert!(matches!(
            McapRun::create(&p, false),
            Err(VizError::Exists { .. })
        ));
        assert_eq!(std::fs::read(&p).unwrap(), b"keep me");
        let run = McapRun::create(&p, true).unwrap();
        run.finish().unwrap();
        assert_ne!(std::fs::read(&p).unwrap(), b"keep me");
    }
}
