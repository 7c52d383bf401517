//! [`McapRun`], the run file: a channel and its schema registered with a topic's first
//! message, messages encoded on the caller's thread and written by a writer thread behind a
//! bounded queue, and camera frames encoded in place.

use super::json::{json_message_into, json_schema};
use super::messages::{annotations, overlay_points, ts, OVERLAY_TOPIC};
use super::{Compression, Field, VizError};
use crate::camera::Camera;
use crate::sim::FrameReport;
use foxglove::messages as fg;
use foxglove::Encode;
use image::GrayImage;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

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

/// Batches the writer thread may be behind by. A run has ~10 messages per IMU sample (120
/// Hz) and ~5 per camera frame: 64 batches of [`BATCH_JOBS`] are a few seconds of run time,
/// so the encoding side rides out a slow chunk (compression, a disk flush) without waiting.
const WRITE_QUEUE: usize = 64;

/// Jobs handed to the writer thread at a time. One hand-off per message woke the writer for
/// each of them (a run's tens of thousands of messages cost more in context switches than
/// in writing); a batch wakes it once.
const BATCH_JOBS: usize = 64;

/// Message bytes that send a batch early (camera frames are hundreds of kB each), so the
/// queue holds at most [`WRITE_QUEUE`] times this much.
const BATCH_BYTES: usize = 1 << 20;

/// Message buffers handed back by the writer thread for reuse, at most.
const RECYCLED_BUFFERS: usize = 1024;

/// Largest buffer worth handing back, bytes: the JSON, series, `/tf` and overlay messages
/// (a few kB); whole images (hundreds of kB) are left to the allocator, so the pool stays
/// small.
const RECYCLE_MAX_BYTES: usize = 64 << 10;

/// A JSON topic's channels: the JSON messages and their series ([`series_topic`]).
struct JsonTopic {
    json: u16,
    series: u16,
}

/// The MCAP file of one run. Messages are encoded on the caller's thread and written (and
/// flushed to disk) by a writer thread behind a bounded queue, so the run pays for the
/// encoding only; a slow disk blocks the run rather than filling memory. The writer thread
/// hands the small message buffers back, so the steady state allocates none.
pub struct McapRun {
    tx: Option<crossbeam_channel::Sender<Vec<Job>>>,
    recycled: crossbeam_channel::Receiver<Vec<u8>>,
    /// Emptied batches handed back by the writer thread.
    recycled_batches: crossbeam_channel::Receiver<Vec<Job>>,
    /// The jobs not yet handed to the writer thread, and their message bytes.
    batch: Vec<Job>,
    batch_bytes: usize,
    thread: Option<std::thread::JoinHandle<Result<(), VizError>>>,
    path: PathBuf,
    /// The file being written, renamed to `path` by a successful [`McapRun::finish`].
    tmp: PathBuf,
    channels: HashMap<String, u16>,
    next_id: u16,
    seq: HashMap<u16, u32>,
    /// Channel metadata of topics not yet written ([`McapRun::topic_metadata`]).
    topic_meta: HashMap<String, BTreeMap<String, String>>,
    /// The channels of each JSON topic.
    json: HashMap<String, JsonTopic>,
    /// The camera whose calibration was written last (it goes out again on a change).
    calibrated: Option<Camera>,
    /// The first error on this side; the run goes on and [`McapRun::finish`] reports it.
    error: Option<VizError>,
}

/// The writer thread: applies the jobs in order; after an error it drains the queue (so the
/// run never blocks on it) and reports that error.
fn writer_loop(
    mut w: ::mcap::Writer<BufWriter<File>>,
    rx: crossbeam_channel::Receiver<Vec<Job>>,
    recycle: crossbeam_channel::Sender<Vec<u8>>,
    recycle_batch: crossbeam_channel::Sender<Vec<Job>>,
    path: PathBuf,
) -> Result<(), VizError> {
    let e = |source| VizError::Mcap {
        path: path.clone(),
        source,
    };
    let mut first: Option<VizError> = None;
    for mut batch in rx {
        for job in batch.drain(..) {
            if first.is_none() {
                if let Err(err) = write_job(&mut w, job, &recycle) {
                    first = Some(e(err));
                }
            }
        }
        // A full pool (the encoding side is not asking) frees the batch.
        let _ = recycle_batch.try_send(batch);
    }
    if let Some(err) = first {
        return Err(err);
    }
    w.finish().map(|_| ()).map_err(e)
}

/// One job of [`writer_loop`]; a message's buffer goes back to the encoding side.
fn write_job(
    w: &mut ::mcap::Writer<BufWriter<File>>,
    job: Job,
    recycle: &crossbeam_channel::Sender<Vec<u8>>,
) -> Result<(), ::mcap::McapError> {
    match job {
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
        } => {
            let r = w.write_to_known_channel(
                &::mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence,
                    log_time: t_ns,
                    publish_time: t_ns,
                },
                &data,
            );
            if data.capacity() <= RECYCLE_MAX_BYTES {
                // A full pool (the encoding side is not asking) frees the buffer.
                let _ = recycle.try_send(data);
            }
            r
        }
        Job::Metadata(m) => w.write_metadata(&m),
    }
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
        // Written under a hidden temporary name and renamed by `finish`: a killed run never
        // leaves a file without its footer under the final name.
        let tmp = crate::limits::temp_sibling(path);
        let file = File::create(&tmp).map_err(|source| VizError::Io {
            path: tmp.clone(),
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
        let (tx, rx) = crossbeam_channel::bounded(WRITE_QUEUE);
        let (recycle, recycled) = crossbeam_channel::bounded(RECYCLED_BUFFERS);
        let (recycle_batch, recycled_batches) = crossbeam_channel::bounded(WRITE_QUEUE + 1);
        let p = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || writer_loop(w, rx, recycle, recycle_batch, p))
            .map_err(|source| VizError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self {
            tx: Some(tx),
            recycled,
            recycled_batches,
            batch: Vec::with_capacity(BATCH_JOBS),
            batch_bytes: 0,
            thread: Some(thread),
            path: path.to_path_buf(),
            tmp,
            channels: HashMap::new(),
            next_id: 1,
            seq: HashMap::new(),
            topic_meta: HashMap::new(),
            json: HashMap::new(),
            calibrated: None,
            error: None,
        })
    }

    /// An empty buffer for a message: one the writer thread is done with, else a new one.
    fn buffer(&mut self) -> Vec<u8> {
        let mut b = self.recycled.try_recv().unwrap_or_default();
        b.clear();
        b
    }

    fn keep(&mut self, r: Result<(), VizError>) {
        if let (Err(e), None) = (r, &self.error) {
            self.error = Some(e);
        }
    }

    /// Queues `job` for the writer thread; the batch goes when it is full.
    fn send(&mut self, job: Job) -> Result<(), VizError> {
        if let Job::Message { data, .. } = &job {
            self.batch_bytes += data.len();
        }
        self.batch.push(job);
        if self.batch.len() >= BATCH_JOBS || self.batch_bytes >= BATCH_BYTES {
            self.flush()
        } else {
            Ok(())
        }
    }

    /// Hands the queued jobs to the writer thread.
    fn flush(&mut self) -> Result<(), VizError> {
        if self.batch.is_empty() {
            return Ok(());
        }
        let batch = super::take_batch(&mut self.batch, &self.recycled_batches, BATCH_JOBS);
        self.batch_bytes = 0;
        let gone = || VizError::Io {
            path: self.path.clone(),
            source: std::io::Error::other("the MCAP writer thread stopped"),
        };
        match &self.tx {
            Some(tx) => tx.send(batch).map_err(|_| gone()),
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
            let mut buf = self.buffer();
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
    /// Its fields also go out as one `sensor_msgs/JointState` on [`series_topic`] (names =
    /// the field names, positions = the values): the schema Rerun's MCAP loader turns into
    /// named scalar series (it keeps JSON as opaque bytes). A boolean is 0 or 1; `NaN`
    /// stays `NaN` (a gap in a plot). A topic keeps the fields of its first message.
    pub(crate) fn write_json(
        &mut self,
        topic: &str,
        title: &str,
        t_ns: u64,
        fields: &[(&str, Field)],
    ) {
        let r = (|| {
            let ch = match self.json.get(topic) {
                Some(c) => (c.json, c.series),
                None => {
                    use crate::rosbag::msgs::{definition, JOINT_STATE};
                    let schema = json_schema(title, fields);
                    let json =
                        self.channel(topic, (title, "jsonschema", schema.as_bytes()), "json")?;
                    let def = definition(JOINT_STATE).unwrap_or_default();
                    let series = self.channel(
                        &series_topic(topic),
                        (JOINT_STATE, "ros2msg", def.as_bytes()),
                        "cdr",
                    )?;
                    self.json
                        .insert(topic.to_string(), JsonTopic { json, series });
                    (json, series)
                }
            };
            let mut buf = self.buffer();
            json_message_into(&mut buf, fields);
            self.put(ch.0, t_ns, buf)?;
            let mut buf = self.buffer();
            crate::rosbag::msgs::JointState::encode_into(
                &mut buf,
                &crate::rosbag::msgs::Header {
                    stamp_ns: t_ns,
                    frame_id: String::new(),
                },
                fields.iter().map(|(name, _)| *name),
                fields.iter().map(|(_, v)| match *v {
                    Field::Num(x) => x,
                    Field::Bool(b) => f64::from(u8::from(b)),
                }),
            );
            self.put(ch.1, t_ns, buf)
        })();
        self.keep(r);
    }

    /// Channel metadata for `topic` (e.g. what its images show), written with the channel:
    /// call it before the topic's first message.
    pub(crate) fn topic_metadata(&mut self, topic: &str, entries: BTreeMap<String, String>) {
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

    /// A gray frame on `/camera/image` and, with the first frame and whenever `camera`
    /// changes, the calibration on `/camera/calibration`.
    pub(crate) fn camera_frame(&mut self, t_ns: u64, image: &GrayImage, camera: &Camera) {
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
    pub(crate) fn camera_frame_with(
        &mut self,
        t_ns: u64,
        size: (u32, u32),
        camera: &Camera,
        fill: impl FnOnce(&mut [u8]) -> Result<(), String>,
    ) {
        self.image_with("/camera/image", t_ns, size, fill);
        if self.calibrated != Some(*camera) {
            self.calibration(t_ns, camera);
            self.calibrated = Some(*camera);
        }
    }

    /// A mono8 `foxglove.RawImage` on `topic` (frame `camera`) that `fill` writes as in
    /// [`McapRun::camera_frame_with`], without the calibration.
    pub(crate) fn image_with(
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

    /// The detection overlay on `/camera/detections`, and the same overlay as points on
    /// [`OVERLAY_TOPIC`] ([`overlay_points`], through `camera`'s intrinsics).
    pub fn detections(&mut self, t_ns: u64, r: &FrameReport<'_>, camera: &Camera) {
        let a = annotations(t_ns, r);
        self.write(OVERLAY_TOPIC, t_ns, &overlay_points(&a, camera));
        self.write("/camera/detections", t_ns, &a);
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the index and closes the file; reports the first error of the run.
    pub fn finish(mut self) -> Result<PathBuf, VizError> {
        let flushed = self.flush();
        self.keep(flushed);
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
        std::fs::rename(&self.tmp, &self.path).map_err(|source| VizError::Io {
            path: self.path.clone(),
            source,
        })?;
        Ok(self.path.clone())
    }
}

impl Drop for McapRun {
    /// A run that is not finished (an error) leaves nothing: the temporary file goes.
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = std::fs::remove_file(&self.tmp);
    }
}

/// The topic of JSON topic `topic`'s fields as named scalar series: `/series/estimate/state`
/// for `/estimate/state` (Rerun shows them under `/series/estimate/state/position`, one
/// series per field name).
pub fn series_topic(topic: &str) -> String {
    format!("/series{topic}")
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

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn the_final_name_appears_only_when_finished() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("run.mcap");
        let tmp = crate::limits::temp_sibling(&p);
        let run = McapRun::create(&p, false).unwrap();
        assert!(!p.exists() && tmp.exists());
        run.finish().unwrap();
        assert!(p.exists() && !tmp.exists());
        // Dropped unfinished (an error in the run): nothing is left.
        let q = dir.path().join("dropped.mcap");
        drop(McapRun::create(&q, false).unwrap());
        assert!(!q.exists() && !crate::limits::temp_sibling(&q).exists());
    }
}
