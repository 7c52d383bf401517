//! `sim --mcap` and `record --mcap`: the run's MCAP file, written off the simulation's thread.
//!
//! Consumes what the sim reports through [`SimObserver`] (each frame's scene, the pixels the
//! detector read, its result, the log rows); produces the topics of [`crate::viz`]. The sim
//! thread only copies those records into a bounded queue; an encoder thread encodes every
//! message and hands it to the file writer thread of [`McapRun`]. The sim keeps rendering
//! only the detector's ROI (`wants_frames` is false). `/camera/image` carries the frames due
//! at [`FrameOptions::image_rate_hz`] (the overlay, poses and series keep every frame and
//! sample); by [`FrameMode`] it is:
//!
//! - `detector` (default): the detector's view, the pixels the sim rendered for the detector
//!   (the ROI window, or the whole frame when it rendered one), 0 elsewhere; nothing is
//!   rendered for the file, and the mostly black frames compress well. With
//!   [`FrameOptions::full_every_s`] a full frame goes to `/camera/image_full` at that
//!   interval of sim time (the sim's own when it rendered one, else the encoder renders it);
//! - `full`: the frames rendered in full by the encoder from their [`FrameScene`] with the
//!   sim's own (shared, deterministic) renderer, so it is bit-identical to the frame the sim
//!   would render; about 5x the sim's own CPU time.
//!
//! Backpressure, never loss: when the queue (or the pool of pixel buffers) is full the sim
//! blocks until the encoder has caught up, and [`McapWritten`] reports how long it waited
//! (and how long the run's end waited for the file to be complete).

use super::{config_entries, ns, write_estimate, write_truth, Field, McapRun, Poses, VizError};
use crate::camera::{Camera, FrameTruth, Renderer};
use crate::detect::{Detection, Roi};
use crate::sim::{DetectorView, FrameReport, FrameScene, LogRow, SimObserver};
use crossbeam_channel::{Receiver, Sender, TrySendError};
use image::GrayImage;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Records the sim may be ahead of the encoder by (a record is at most a [`LogRow`], 488
/// bytes, so the queue holds 0.5 MB: about 5 s of sim time at the default rates).
pub const QUEUE_RECORDS: usize = 1024;

/// Records handed to the encoder at a time: one hand-off per log row woke the encoder
/// thread at the IMU rate; a batch wakes it once.
const EVENT_BATCH: usize = 32;

/// Pixel buffers (the detector's views) in flight to the encoder at most: 32 full 640x480
/// frames are 10 MB; ROI windows are a few kB each.
pub const PIXEL_BUFFERS: usize = 32;

/// The topic of the occasional full frames of the `detector` mode.
pub const FULL_FRAME_TOPIC: &str = "/camera/image_full";

/// Default interval of `/camera/image_full` in the `detector` mode, s of sim time: one full
/// frame a second keeps `sim --mcap` within the writing budget (`MCAP_BUDGET_RATIO`,
/// `src/cli/mcap.rs`; docs/viewing.md).
pub const DEFAULT_FULL_EVERY_S: Option<f64> = Some(1.0);

/// Default rate of the full-size `/camera/image` frames, Hz of sim time: every third frame
/// of the default 30 Hz camera, which keeps `sim --mcap` within the writing budget (a
/// 640x480 frame is 300 kB to encode and compress; the overlay, poses and series stay at
/// their full rates).
pub const DEFAULT_IMAGE_RATE_HZ: Option<f64> = Some(10.0);

/// When a periodic output is due on the sim's clock: at the first time, then at the first
/// time at or after each further `every_s`. Frame times are sums of `1 / rate`, so a time
/// within 1 ns of the due time counts as on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cadence {
    every_s: Option<f64>,
    next_s: f64,
}

impl Cadence {
    /// Due every `every_s` seconds (`None`, zero or not finite: every time).
    pub fn every(every_s: Option<f64>) -> Self {
        Self {
            every_s: every_s.filter(|s| *s > 0.0 && s.is_finite()),
            next_s: f64::NEG_INFINITY,
        }
    }

    /// Due `rate_hz` times a second (`None` or not positive and finite: every time).
    pub fn rate(rate_hz: Option<f64>) -> Self {
        Self::every(
            rate_hz
                .filter(|r| *r > 0.0 && r.is_finite())
                .map(|r| 1.0 / r),
        )
    }

    /// Whether an output at `t_s` is due (and if so, counts it).
    pub fn due(&mut self, t_s: f64) -> bool {
        let Some(every) = self.every_s else {
            return true;
        };
        if t_s + 1e-9 < self.next_s {
            return false;
        }
        self.next_s = if self.next_s.is_finite() {
            self.next_s
        } else {
            t_s
        };
        while self.next_s <= t_s + 1e-9 {
            self.next_s += every;
        }
        true
    }
}

/// What `/camera/image` carries (`--mcap-frames`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameMode {
    /// The detector's view: the pixels the sim rendered for the detector, 0 elsewhere.
    #[default]
    Detector,
    /// Every frame rendered in full (by the encoder thread).
    Full,
}

impl FrameMode {
    /// The mode's `--mcap-frames` name (`detector`, `full`).
    pub fn name(self) -> &'static str {
        match self {
            FrameMode::Detector => "detector",
            FrameMode::Full => "full",
        }
    }

    /// The chunk compression that suits the mode's frames (measured with `tagloop bench
    /// mcap`): the detector's mostly black frames shrink 24x with zstd level 1 (16x with LZ4) for no more
    /// CPU than writing them uncompressed; full frames carry sensor noise, which no fast codec
    /// compresses much.
    pub fn compression(self) -> Option<super::Compression> {
        match self {
            FrameMode::Detector => Some(super::Compression::Zstd),
            FrameMode::Full => None,
        }
    }
}

/// How a run writes its camera frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameOptions {
    /// What `/camera/image` carries.
    pub mode: FrameMode,
    /// `detector` mode: also a full frame on [`FULL_FRAME_TOPIC`] every this many seconds of
    /// sim time, from the first frame on (`None`: none; ignored by `full`).
    pub full_every_s: Option<f64>,
    /// Rate of the `/camera/image` frames, Hz of sim time, from the first frame on (`None`:
    /// every frame). A frame with a full frame on [`FULL_FRAME_TOPIC`] is always one of them.
    pub image_rate_hz: Option<f64>,
}

impl Default for FrameOptions {
    fn default() -> Self {
        Self {
            mode: FrameMode::Detector,
            full_every_s: DEFAULT_FULL_EVERY_S,
            image_rate_hz: DEFAULT_IMAGE_RATE_HZ,
        }
    }
}

impl FrameOptions {
    /// The detector's view of every frame alone (e.g. `record --mcap`, whose sim renders
    /// every frame in full already).
    pub fn detector_only() -> Self {
        Self {
            mode: FrameMode::Detector,
            full_every_s: None,
            image_rate_hz: None,
        }
    }

    /// The interval of full frames actually written (`detector` mode with a positive one).
    fn full_interval_s(&self) -> Option<f64> {
        match self.mode {
            FrameMode::Detector => self.full_every_s.filter(|s| *s > 0.0 && s.is_finite()),
            FrameMode::Full => None,
        }
    }
}

/// Writes the detector's view into a zeroed `frame` of `width` px a row: the window `roi`'s
/// `pixels` (row-major, `roi.width` a row) at its place, or with `roi` `None` the whole
/// frame's `pixels`.
pub(crate) fn paste_view(
    frame: &mut [u8],
    width: u32,
    roi: Option<Roi>,
    pixels: &[u8],
) -> Result<(), String> {
    let Some(r) = roi else {
        if pixels.len() != frame.len() {
            return Err(format!(
                "full view of {} px for a frame of {} px",
                pixels.len(),
                frame.len()
            ));
        }
        frame.copy_from_slice(pixels);
        return Ok(());
    };
    let (w, rw) = (width as usize, r.width as usize);
    let rows = frame.len() / w.max(1);
    let fits = r.x as usize + rw <= w && r.y as usize + r.height as usize <= rows;
    if !fits || pixels.len() != rw * r.height as usize {
        return Err(format!(
            "window {r:?} with {} px does not fit a {w}x{rows} frame",
            pixels.len()
        ));
    }
    if rw == 0 {
        return Ok(());
    }
    for (k, src) in pixels.chunks_exact(rw).enumerate() {
        let at = (r.y as usize + k) * w + r.x as usize;
        frame[at..at + rw].copy_from_slice(src);
    }
    Ok(())
}

/// A [`FrameReport`] that owns its detection, to cross threads.
struct Report {
    t_s: f64,
    detection: Option<Detection>,
    roi: Option<Roi>,
    predicted: Option<[f64; 4]>,
    truth_center_px: [f64; 2],
}

impl Report {
    fn of(r: &FrameReport<'_>) -> Self {
        Self {
            t_s: r.t_s,
            detection: r.detection.cloned(),
            roi: r.roi,
            predicted: r.predicted,
            truth_center_px: r.truth_center_px,
        }
    }

    fn view(&self) -> FrameReport<'_> {
        FrameReport {
            t_s: self.t_s,
            detection: self.detection.as_ref(),
            roi: self.roi,
            predicted: self.predicted,
            truth_center_px: self.truth_center_px,
        }
    }
}

/// What the sim thread sends the encoder. Log rows, the most frequent record (one per IMU
/// sample), stay inline: no allocation per row, and the queue is 1024 slots of ~0.5 kB.
#[allow(clippy::large_enum_variant)]
enum Event {
    Start {
        meta: BTreeMap<String, String>,
        camera: Camera,
        renderer: Arc<Renderer>,
        plate_height_m: f64,
    },
    /// A frame to render in full: on `/camera/image` (`full` mode) or [`FULL_FRAME_TOPIC`].
    Scene(FrameScene),
    /// The detector's view of a frame (`roi` `None`: the whole frame); with `also_full` it
    /// is the whole frame and also goes to [`FULL_FRAME_TOPIC`].
    View {
        t_s: f64,
        roi: Option<Roi>,
        pixels: Vec<u8>,
        also_full: bool,
    },
    Detection(Report),
    Log(LogRow),
}

/// What a finished `--mcap` run wrote, and what writing cost the sim.
#[derive(Debug, Clone, serde::Serialize)]
pub struct McapWritten {
    /// The MCAP file.
    pub path: PathBuf,
    /// `/camera/image` frames written ([`FrameOptions::image_rate_hz`]).
    pub frames: u64,
    /// Frames with their overlay on `/camera/detections`: every frame of the run.
    pub overlays: u64,
    /// What they show (`detector` or `full`).
    pub frame_mode: FrameMode,
    /// Full frames written on [`FULL_FRAME_TOPIC`] (`detector` mode).
    pub full_frames: u64,
    /// Time the sim spent blocked on a full queue (the encoder was behind), s.
    pub queue_wait_s: f64,
    /// Time the end of the run waited for the encoder and the file (the queue's backlog, the
    /// index, the close), s.
    pub drain_s: f64,
}

/// The encoder thread's state: the file and what it needs to render and encode.
struct Encoder {
    run: McapRun,
    camera: Option<Camera>,
    renderer: Option<Arc<Renderer>>,
    plate_height_m: f64,
    /// A pool of its own for the full-frame renders: the renderer splits a frame over rayon,
    /// and in the global pool those tasks would queue ahead of the sim's own ROI renders
    /// (here they only share the cores, as the OS schedules them).
    pool: Option<rayon::ThreadPool>,
    mode: FrameMode,
    frames: u64,
    full_frames: u64,
    overlays: u64,
    /// Hands the views' buffers back to the sim thread.
    recycle: Sender<Vec<u8>>,
}

impl Encoder {
    fn apply(&mut self, ev: Event) {
        match ev {
            Event::Start {
                meta,
                camera,
                renderer,
                plate_height_m,
            } => {
                self.run.metadata("tagloop", meta);
                self.camera = Some(camera);
                self.renderer = Some(renderer);
                self.plate_height_m = plate_height_m;
            }
            Event::Scene(s) => self.frame(&s),
            Event::View {
                t_s,
                roi,
                pixels,
                also_full,
            } => {
                self.view(t_s, roi, &pixels, also_full);
                // The sim thread may have gone (its pool is full): then the buffer is freed.
                let _ = self.recycle.send(pixels);
            }
            Event::Detection(r) => {
                if let Some(cam) = self.camera {
                    self.run.detections(ns(r.t_s), &r.view(), &cam);
                    self.overlays += 1;
                }
            }
            Event::Log(row) => self.log(&row),
        }
    }

    /// The detector's view on `/camera/image` (and the whole frame on [`FULL_FRAME_TOPIC`]).
    fn view(&mut self, t_s: f64, roi: Option<Roi>, pixels: &[u8], also_full: bool) {
        let (Some(cam), Some(renderer)) = (self.camera, self.renderer.as_ref()) else {
            return;
        };
        let size = (renderer.width(), renderer.height());
        let t_ns = ns(t_s);
        self.run
            .camera_frame_with(t_ns, size, &cam, |px| paste_view(px, size.0, roi, pixels));
        self.frames += 1;
        if also_full {
            self.run.image_with(FULL_FRAME_TOPIC, t_ns, size, |px| {
                paste_view(px, size.0, None, pixels)
            });
            self.full_frames += 1;
        }
    }

    /// Renders the frame straight into its message (no intermediate image): `/camera/image`
    /// in `full` mode, else [`FULL_FRAME_TOPIC`].
    fn frame(&mut self, s: &FrameScene) {
        let (Some(cam), Some(renderer)) = (self.camera, self.renderer.as_ref()) else {
            return;
        };
        let pool = self.pool.as_ref();
        let size = (renderer.width(), renderer.height());
        let fill = |px: &mut [u8]| {
            if s.blackout {
                px.fill(0);
                return Ok(());
            }
            let mut render =
                move || renderer.render_into_slice(&s.quad, &s.target, s.frame_index, px);
            match pool {
                Some(p) => p.install(render),
                None => render(),
            }
            .map(|_| ())
            .map_err(|e| e.to_string())
        };
        match self.mode {
            FrameMode::Full => {
                self.run.camera_frame_with(ns(s.t_s), size, &cam, fill);
                self.frames += 1;
            }
            FrameMode::Detector => {
                self.run.image_with(FULL_FRAME_TOPIC, ns(s.t_s), size, fill);
                self.full_frames += 1;
            }
        }
    }

    fn log(&mut self, row: &LogRow) {
        let Some(camera) = self.camera else {
            return;
        };
        let t_ns = ns(row.t_s);
        let [phi, theta, psi] = row.quad_euler_rad;
        let poses = Poses {
            quad_ned_m: row.quad_ned_m,
            quad_euler_rad: row.quad_euler_rad,
            tag_ned_m: [row.robot_ne_m[0], row.robot_ne_m[1], -self.plate_height_m],
            robot_heading_rad: row.robot_heading_rad,
            est_x: row.est_x,
            est_initialized: row.est_initialized,
        };
        let run = &mut self.run;
        run.write("/tf", t_ns, &poses.transforms(t_ns, &camera));
        write_estimate(
            run,
            t_ns,
            &row.est_x,
            &row.est_sigma,
            &[
                ("valid", Field::Bool(row.est_valid)),
                ("initialized", Field::Bool(row.est_initialized)),
            ],
        );
        write_truth(
            run,
            t_ns,
            &row.truth_x,
            &[
                ("quad_n_m", Field::Num(row.quad_ned_m[0])),
                ("quad_e_m", Field::Num(row.quad_ned_m[1])),
                ("quad_d_m", Field::Num(row.quad_ned_m[2])),
                ("quad_phi_rad", Field::Num(phi)),
                ("quad_theta_rad", Field::Num(theta)),
                ("quad_psi_rad", Field::Num(psi)),
                ("robot_n_m", Field::Num(row.robot_ne_m[0])),
                ("robot_e_m", Field::Num(row.robot_ne_m[1])),
                ("robot_heading_rad", Field::Num(row.robot_heading_rad)),
            ],
        );
        let c = &row.control;
        run.write_json(
            "/control/command",
            "tagloop.ControlCommand",
            t_ns,
            &[
                ("thrust_n", Field::Num(c.wrench[0])),
                ("tau_phi_nm", Field::Num(c.wrench[1])),
                ("tau_theta_nm", Field::Num(c.wrench[2])),
                ("tau_psi_nm", Field::Num(c.wrench[3])),
                ("u_x_mps2", Field::Num(c.u_xyz[0])),
                ("u_y_mps2", Field::Num(c.u_xyz[1])),
                ("u_z_mps2", Field::Num(c.u_xyz[2])),
                ("phi_c_rad", Field::Num(c.phi_c_rad)),
                ("theta_c_rad", Field::Num(c.theta_c_rad)),
                ("pwm_front", Field::Num(row.pwm[0])),
                ("pwm_right", Field::Num(row.pwm[1])),
                ("pwm_back", Field::Num(row.pwm[2])),
                ("pwm_left", Field::Num(row.pwm[3])),
                ("saturated", Field::Bool(row.saturated)),
                ("height_setpoint_m", Field::Num(row.height_setpoint_m)),
            ],
        );
        run.write_json(
            "/nis",
            "tagloop.Nis",
            t_ns,
            &[
                ("center_nis_2dof", Field::Num(row.center_nis)),
                ("nees_9dof", Field::Num(row.nees)),
            ],
        );
    }
}

/// What the encoder thread ends with: the closed file (or the run's first error), the
/// `/camera/image` frames, the full frames and the overlays written.
type EncoderEnd = (Result<PathBuf, VizError>, u64, u64, u64);

/// Writes a simulation as it runs ([`crate::sim::Sim::run_observed`]; `record --mcap` tees
/// it with the recorder). Call [`SimMcap::finish`] after the run.
pub struct SimMcap {
    tx: Option<Sender<Vec<Event>>>,
    /// The records not yet handed to the encoder.
    pending: Vec<Event>,
    /// Emptied batches handed back by the encoder.
    recycled_batches: Receiver<Vec<Event>>,
    thread: Option<std::thread::JoinHandle<EncoderEnd>>,
    path: PathBuf,
    frames: FrameOptions,
    /// The views' buffers the encoder is done with, and how many exist.
    recycled: Receiver<Vec<u8>>,
    buffers: usize,
    /// When a full frame is due ([`FrameOptions::full_every_s`]).
    full_cadence: Cadence,
    /// When a `/camera/image` frame is due ([`FrameOptions::image_rate_hz`]).
    image_cadence: Cadence,
    /// The current frame's scene, while its full frame is due and it is not known yet
    /// whether the sim rendered the whole frame itself.
    due: Option<FrameScene>,
    /// Whether the current frame goes to `/camera/image`.
    image_due: bool,
    queue_wait: Duration,
    /// Set when the encoder thread is gone (it panicked); reported by `finish`.
    lost: bool,
}

impl SimMcap {
    /// Starts the encoder thread on `run`, with the default [`FrameOptions`].
    pub fn new(run: McapRun) -> Result<Self, VizError> {
        Self::with_frames(run, FrameOptions::default())
    }

    /// Starts the encoder thread on `run`, writing the frames as `frames` says.
    pub fn with_frames(mut run: McapRun, frames: FrameOptions) -> Result<Self, VizError> {
        let path = run.path().to_path_buf();
        let (tx, rx) = crossbeam_channel::bounded::<Vec<Event>>(QUEUE_RECORDS / EVENT_BATCH);
        let (recycle, recycled) = crossbeam_channel::bounded(PIXEL_BUFFERS);
        let (recycle_batch, recycled_batches) =
            crossbeam_channel::bounded(QUEUE_RECORDS / EVENT_BATCH + 1);
        let view = match frames.mode {
            FrameMode::Detector => {
                "detector: the pixels the detector read (its ROI window, or the whole frame \
                 when the sim rendered one), 0 elsewhere"
            }
            FrameMode::Full => "full: the frames rendered in full",
        };
        run.topic_metadata(
            "/camera/image",
            BTreeMap::from([("tagloop.view".to_string(), view.to_string())]),
        );
        run.topic_metadata(
            FULL_FRAME_TOPIC,
            BTreeMap::from([(
                "tagloop.view".to_string(),
                format!(
                    "full: one full frame every {:?} s of sim time",
                    frames.full_interval_s().unwrap_or(0.0)
                ),
            )]),
        );
        // Full renders only: without a pool (it cannot be built) they use rayon's global one.
        // The `detector` mode's occasional full frame takes one thread, not every core at
        // once (a burst on every core would stall the sim's own renders meanwhile).
        let threads = match frames.mode {
            FrameMode::Full => std::thread::available_parallelism().map_or(1, |n| n.get()),
            FrameMode::Detector => 1,
        };
        let pool = (frames.mode == FrameMode::Full || frames.full_interval_s().is_some())
            .then(|| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .thread_name(|i| format!("mcap-render-{i}"))
                    .build()
                    .ok()
            })
            .flatten();
        let mut enc = Encoder {
            run,
            camera: None,
            renderer: None,
            plate_height_m: 0.0,
            pool,
            mode: frames.mode,
            frames: 0,
            full_frames: 0,
            overlays: 0,
            recycle,
        };
        let thread = std::thread::Builder::new()
            .name("mcap-encoder".into())
            .spawn(move || {
                for mut batch in rx {
                    for ev in batch.drain(..) {
                        enc.apply(ev);
                    }
                    // The sim may have gone (its pool is full): then the batch is freed.
                    let _ = recycle_batch.try_send(batch);
                }
                let (frames, full, overlays) = (enc.frames, enc.full_frames, enc.overlays);
                (enc.run.finish(), frames, full, overlays)
            })
            .map_err(|source| VizError::Io {
                path: path.clone(),
                source,
            })?;
        Ok(Self {
            tx: Some(tx),
            pending: Vec::with_capacity(EVENT_BATCH),
            recycled_batches,
            thread: Some(thread),
            path,
            frames,
            recycled,
            buffers: 0,
            full_cadence: Cadence::every(frames.full_interval_s()),
            image_cadence: Cadence::rate(frames.image_rate_hz),
            due: None,
            image_due: false,
            queue_wait: Duration::ZERO,
            lost: false,
        })
    }

    /// An empty pixel buffer: one the encoder is done with, a new one while fewer than
    /// [`PIXEL_BUFFERS`] exist, else (the encoder is behind) the next one it returns.
    fn buffer(&mut self) -> Option<Vec<u8>> {
        if let Ok(b) = self.recycled.try_recv() {
            return Some(b);
        }
        if self.buffers < PIXEL_BUFFERS {
            self.buffers += 1;
            return Some(Vec::new());
        }
        // Buffers queued here come back only once the encoder has them.
        self.flush();
        let t0 = Instant::now();
        let b = self.recycled.recv();
        self.queue_wait += t0.elapsed();
        if b.is_err() {
            self.lost = true;
        }
        b.ok()
    }

    /// Queues `ev`; the batch goes to the encoder when it is full.
    fn send(&mut self, ev: Event) {
        self.pending.push(ev);
        if self.pending.len() >= EVENT_BATCH {
            self.flush();
        }
    }

    /// Hands the queued records to the encoder; waits (and counts the wait) while its queue
    /// is full.
    fn flush(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let Some(tx) = &self.tx else {
            self.pending.clear();
            return;
        };
        let batch = super::take_batch(&mut self.pending, &self.recycled_batches, EVENT_BATCH);
        let batch = match tx.try_send(batch) {
            Ok(()) => return,
            Err(TrySendError::Full(b)) => b,
            Err(TrySendError::Disconnected(_)) => {
                self.lost = true;
                return;
            }
        };
        let t0 = Instant::now();
        if tx.send(batch).is_err() {
            self.lost = true;
        }
        self.queue_wait += t0.elapsed();
    }

    /// Waits for the encoder to write everything and close the file; reports the first error
    /// of the run.
    pub fn finish(mut self) -> Result<McapWritten, VizError> {
        self.flush();
        self.tx = None;
        let t0 = Instant::now();
        let joined = self.thread.take().map(|t| t.join());
        let drain_s = t0.elapsed().as_secs_f64();
        let gone = || VizError::Io {
            path: self.path.clone(),
            source: std::io::Error::other("the MCAP encoder thread panicked"),
        };
        let (written, frames, full_frames, overlays) = match joined {
            Some(Ok(r)) => r,
            _ => return Err(gone()),
        };
        if self.lost {
            return Err(gone());
        }
        Ok(McapWritten {
            path: written?,
            frames,
            overlays,
            frame_mode: self.frames.mode,
            full_frames,
            queue_wait_s: self.queue_wait.as_secs_f64(),
            drain_s,
        })
    }
}

impl Drop for SimMcap {
    fn drop(&mut self) {
        // Closing the queue lets the encoder finish the file; wait so it is complete.
        self.flush();
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl SimObserver for SimMcap {
    fn start(&mut self, sim: &crate::sim::Sim) {
        let target = &sim.models.target;
        let mut meta = config_entries(&sim.scenario);
        meta.insert(
            "plate_height_m".into(),
            format!("{:?}", target.plate_height_m),
        );
        meta.insert("tag_size_m".into(), format!("{:?}", target.tag_size_m));
        meta.insert("tag_id".into(), target.tag_id.to_string());
        meta.insert("mcap_frames".into(), self.frames.mode.name().into());
        meta.insert(
            "mcap_full_every_s".into(),
            self.frames
                .full_interval_s()
                .map_or("none".into(), |s| format!("{s:?}")),
        );
        meta.insert(
            "mcap_image_rate_hz".into(),
            self.frames
                .image_rate_hz
                .map_or("every frame".into(), |r| format!("{r:?}")),
        );
        self.send(Event::Start {
            meta,
            camera: *sim.camera(),
            renderer: Arc::clone(sim.renderer()),
            plate_height_m: target.plate_height_m,
        });
    }

    /// The sim renders the ROI only: the encoder renders what else it writes in full.
    fn wants_frames(&self) -> bool {
        false
    }

    fn frame(&mut self, _t_s: f64, _image: &GrayImage, _truth: &FrameTruth) {}

    fn scene(&mut self, scene: &FrameScene) {
        let image = self.image_cadence.due(scene.t_s);
        if self.frames.mode == FrameMode::Full {
            if image {
                self.send(Event::Scene(*scene));
            }
            return;
        }
        let full = self.frames.full_interval_s().is_some() && self.full_cadence.due(scene.t_s);
        self.due = full.then_some(*scene);
        // The full frames' detector views are on `/camera/image` too (to compare them).
        self.image_due = image || full;
    }

    fn detector_view(&mut self, t_s: f64, view: &DetectorView<'_>) {
        if self.frames.mode == FrameMode::Full {
            return;
        }
        let due = self.due.take();
        if !std::mem::take(&mut self.image_due) {
            return;
        }
        let (roi, src) = match *view {
            DetectorView::Full(image) => (None, image.as_raw().as_slice()),
            DetectorView::Window { roi, pixels } => (Some(roi), pixels),
        };
        // A due full frame the sim did not render is rendered by the encoder.
        if let (Some(s), Some(_)) = (due, roi) {
            self.send(Event::Scene(s));
        }
        let Some(mut pixels) = self.buffer() else {
            return;
        };
        pixels.clear();
        pixels.extend_from_slice(src);
        self.send(Event::View {
            t_s,
            roi,
            pixels,
            also_full: due.is_some() && roi.is_none(),
        });
    }

    fn detection(&mut self, r: &FrameReport<'_>) {
        self.send(Event::Detection(Report::of(r)));
    }

    fn log(&mut self, row: &LogRow) {
        self.send(Event::Log(*row));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paste_view_places_the_window_and_leaves_the_rest_black() {
        let mut frame = vec![0u8; 6 * 4];
        let roi = Roi {
            x: 2,
            y: 1,
            width: 3,
            height: 2,
        };
        paste_view(&mut frame, 6, Some(roi), &[1, 2, 3, 4, 5, 6]).unwrap();
        #[rustfmt::skip]
        let want = [
            0, 0, 0, 0, 0, 0,
            0, 0, 1, 2, 3, 0,
            0, 0, 4, 5, 6, 0,
            0, 0, 0, 0, 0, 0,
        ];
        assert_eq!(frame, want);
        let whole: Vec<u8> = (0..24).collect();
        paste_view(&mut frame, 6, None, &whole).unwrap();
        assert_eq!(frame, whole);
    }

    #[test]
    fn paste_view_refuses_a_window_that_does_not_fit() {
        let mut frame = vec![0u8; 6 * 4];
        let off = Roi {
            x: 4,
            y: 0,
            width: 3,
            height: 1,
        };
        assert!(paste_view(&mut frame, 6, Some(off), &[1, 2, 3]).is_err());
        let short = Roi {
            x: 0,
            y: 0,
            width: 3,
            height: 2,
        };
        assert!(paste_view(&mut frame, 6, Some(short), &[1, 2, 3]).is_err());
        assert!(paste_view(&mut frame, 6, None, &[0; 23]).is_err());
        assert!(frame.iter().all(|&v| v == 0), "nothing written on an error");
    }

    #[test]
    fn full_frames_only_in_the_detector_mode_with_a_positive_interval() {
        let every = |mode, s| {
            FrameOptions {
                mode,
                full_every_s: s,
                image_rate_hz: None,
            }
            .full_interval_s()
        };
        assert_eq!(every(FrameMode::Detector, Some(0.5)), Some(0.5));
        assert_eq!(every(FrameMode::Detector, Some(0.0)), None);
        assert_eq!(every(FrameMode::Detector, Some(f64::NAN)), None);
        assert_eq!(every(FrameMode::Detector, None), None);
        assert_eq!(every(FrameMode::Full, Some(1.0)), None);
    }

    #[test]
    fn cadence_is_due_at_the_first_time_and_once_per_interval() {
        // A 30 Hz camera's frame times (sums of 1 / 30) at 10 Hz: every third frame.
        let mut c = Cadence::rate(Some(10.0));
        let mut t = 0.0;
        let mut due = Vec::new();
        for k in 0..31 {
            if c.due(t) {
                due.push(k);
            }
            t += 1.0 / 30.0;
        }
        assert_eq!(due, [0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30]);
        // From a first time that is not 0; at a rate above the camera's, every frame.
        let mut c = Cadence::every(Some(0.5));
        let due: Vec<bool> = [2.0, 2.3, 2.5, 2.6, 3.2]
            .iter()
            .map(|&t| c.due(t))
            .collect();
        assert_eq!(due, [true, false, true, false, true]);
        let mut c = Cadence::rate(Some(1000.0));
        assert!((0..5).all(|k| c.due(f64::from(k) / 30.0)));
        // No rate: every time.
        for r in [None, Some(0.0), Some(f64::NAN), Some(-1.0)] {
            let mut c = Cadence::rate(r);
            assert!(c.due(0.0) && c.due(0.0) && c.due(1e-3), "{r:?}");
        }
    }
}
