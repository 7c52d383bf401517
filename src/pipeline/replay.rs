//! Recorded frames as pipeline sources: a recorded EuRoC sequence ([`SequenceSource`]) or a
//! plain directory of PNG images ([`ImageDirSource`]), and the builders that pair each with
//! detect, estimate and control stages set up for its camera and tag
//! ([`build_sequence_stages`], [`build_image_dir_stages`]).
//!
//! Both sources decode their images **before the run**, into memory: PNG decoding is the
//! recording's cost, not the pipeline's, and a source that decoded while the stages run
//! would share the cores with the stages being measured. The cost is one `W x H` byte
//! buffer per frame kept (`frames * W * H` bytes: 105 frames of 320x240 = 8 MB; 300 frames
//! of 752x480 = 108 MB), bounded by [`ReplayConfig::max_frames`] (the CLI passes
//! `--frames`), so only the frames the run will use are decoded. Each requested frame is
//! copied into a pooled buffer ([`super::stages::ImagePool`]) in the source's time, before
//! the frame's release, so the copy is not part of the end-to-end latency either.
//!
//! Frames the reader skips (missing, truncated or wrong-size PNGs, found at open) and
//! frames that fail to decode are left out of the frame list and reported
//! (`SequenceSource::skipped`, `ImageDirSource::skipped`); nothing here panics on bad
//! input. At the end of the recording the source returns `Ok(None)`: the run ends there
//! (there is no looping), whatever `max_frames` the pipeline was given.
//!
//! Timing: frame `k`'s `t_s` is its recorded timestamp relative to the first good frame's
//! (sequence) or `k / rate_hz` (image directory). IMU samples use the same origin. The
//! pipeline still releases frames at its own mode's rate (paced `--rate`, lockstep period,
//! flat-out); the EKF and the controller work in recorded time, so the estimate is the same
//! whatever the release rate.

use super::stages::{
    camera_frame_source, processing_stages, CameraFrame, ControlStage, DetectStage, EstimateStage,
    ImagePool, ImuSample, ProcessingStages, SharedRoi, TagGeometry,
};
use crate::camera::{Camera, FrameTruth};
use crate::chain::ChainError;
use crate::clock::RunClock;
use crate::dataset::format::paths;
use crate::dataset::{for_each_frame_in_order, DatasetError, Problem, Sequence};
use crate::detect::DetectorKind;
use crate::estimate::TargetFeedforward;
use crate::models::Models;
use crate::scenario::Scenario;
use image::GrayImage;
use nalgebra::Vector3;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// IMU history handed to the first frame, s (as [`super::stages::RenderSource`] does).
pub const FIRST_FRAME_IMU_S: f64 = 0.1;
/// Frames decoded ahead in parallel while preloading a sequence.
const DECODE_WINDOW: usize = 8;
/// Image-directory files decoded per parallel batch while preloading.
const DIR_BATCH: usize = 32;

/// Errors opening a replay source or building its stages. Every variant names the path.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The source path does not exist.
    #[error(
        "{path}: no such file or directory (a source is `render`, a recorded sequence \
         directory, a rosbag2 folder, an MCAP or sqlite3 bag file, a directory of images, a \
         video file, /dev/videoN or gst:PIPELINE)"
    )]
    NotFound {
        /// The path given.
        path: PathBuf,
    },
    /// The source path is neither a directory nor a file (e.g. a socket).
    #[error("{path}: neither a directory nor a file (a source is `render`, a recorded sequence directory, a rosbag2 folder, an MCAP or sqlite3 bag file, a directory of images, a video file, /dev/videoN or gst:PIPELINE)")]
    NotADirectory {
        /// The path given.
        path: PathBuf,
    },
    /// Listing the image directory `path` fails.
    #[error("{path}: {source}")]
    Io {
        /// The directory being listed.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The image directory holds no `*.png` file.
    #[error("{path}: no *.png images in the directory")]
    NoImages {
        /// The image directory.
        path: PathBuf,
    },
    /// The directory has PNG images but none of them decodes.
    #[error("{path}: none of the {count} images is usable; first: {first}")]
    NoUsableImages {
        /// The image directory.
        path: PathBuf,
        /// PNG files found.
        count: usize,
        /// The first image's problem.
        first: String,
    },
    /// None of the sequence's listed camera frames is present and decodes.
    #[error("{path}: none of the {count} frames decodes; first: {first}")]
    NoUsableFrames {
        /// The sequence's camera list (`mav0/cam0/data.csv`).
        path: PathBuf,
        /// Camera frames listed.
        count: usize,
        /// The first frame's problem.
        first: String,
    },
    /// The recorded sequence or the calibration file cannot be read (see [`DatasetError`]).
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A live camera source cannot be opened or read.
    #[error(transparent)]
    Camera(#[from] crate::live::camera::CameraError),
    /// The scenario, its models or the stages cannot be built.
    #[error(transparent)]
    Stages(#[from] ChainError),
    /// A setting the recording cannot be run with (frame rate, image size, camera model at the
    /// images' size, frames the detector cannot search); the message names it.
    #[error("{0}")]
    Config(String),
}

impl From<crate::params::ParamError> for ReplayError {
    fn from(e: crate::params::ParamError) -> Self {
        ReplayError::Stages(ChainError::Params(e))
    }
}

/// What a `--source` argument names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceKind {
    /// `render`: the software camera.
    Render,
    /// A directory with `mav0/cam0/data.csv`: a recorded EuRoC sequence.
    Sequence(PathBuf),
    /// Any other directory: its images (`bench latency` reads it as a live camera,
    /// [`CameraSource`]).
    ImageDir(PathBuf),
    /// A ROS 2 bag (a rosbag2 folder, a bare MCAP or sqlite3 file; told by content):
    /// imported into a temporary sequence, then replayed as one.
    Bag(PathBuf),
    /// A live camera other than a directory ([`CameraSource`]): `/dev/videoN`,
    /// `gst:PIPELINE`, or a file that is no bag (a video file, as OpenCV decodes it).
    Camera(String),
}

/// Classifies a `--source` argument: `render`, `gst:PIPELINE` and `/dev/...` (cameras), a
/// ROS 2 bag (a rosbag2 folder, an MCAP or sqlite3 file, by content), any other file (a
/// video file), an existing directory holding `mav0/cam0/data.csv` (a sequence), any other
/// existing directory (images); a path that does not exist is an error naming it and what
/// was looked for.
pub fn classify_source(arg: &str) -> Result<SourceKind, ReplayError> {
    if arg == "render" {
        return Ok(SourceKind::Render);
    }
    if arg.starts_with("gst:") || arg.starts_with("/dev/") {
        return Ok(SourceKind::Camera(arg.to_string()));
    }
    let path = PathBuf::from(arg);
    if !path.exists() {
        return Err(ReplayError::NotFound { path });
    }
    if path.is_file() || path.join(crate::dataset::read::ROSBAG2_METADATA).is_file() {
        match crate::dataset::detect_input(&path) {
            Ok(kind) if kind.is_bag() => return Ok(SourceKind::Bag(path)),
            Ok(_) => {}
            // A file that is no bag: a video file, for OpenCV to decode.
            Err(crate::dataset::DatasetError::Unrecognized { .. }) if path.is_file() => {
                return Ok(SourceKind::Camera(arg.to_string()))
            }
            Err(e) => return Err(e.into()),
        }
    }
    if !path.is_dir() {
        return Err(ReplayError::NotADirectory { path });
    }
    if path.join(paths::CAM0_CSV).is_file() {
        Ok(SourceKind::Sequence(path))
    } else {
        Ok(SourceKind::ImageDir(path))
    }
}

/// A frame held in memory until the pipeline asks for it.
#[derive(Debug, Clone)]
struct PreloadedFrame {
    t_s: f64,
    image: GrayImage,
    imu: Vec<ImuSample>,
    feedforward: TargetFeedforward,
    truth: FrameTruth,
}

/// Decoded frames plus the pool their copies travel in, and what preloading them skipped:
/// the part a recorded sequence and an image directory share (both sources deref to it).
#[derive(Debug)]
pub struct Preloaded {
    frames: Vec<PreloadedFrame>,
    pool: ImagePool,
    root: PathBuf,
    skipped: Vec<Problem>,
    truncated: bool,
}

impl Preloaded {
    fn new(
        frames: Vec<PreloadedFrame>,
        (width, height): (u32, u32),
        root: PathBuf,
        skipped: Vec<Problem>,
        truncated: bool,
    ) -> Self {
        Self {
            frames,
            pool: ImagePool::new(width, height),
            root,
            skipped,
            truncated,
        }
    }

    /// Good frames preloaded (the most the run can use).
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether no good frame was preloaded.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Frames skipped (missing, truncated, of another size, undecodable), each naming its
    /// image and why. Only frames up to the preload limit were decoded, so decode failures
    /// after it are not listed.
    pub fn skipped(&self) -> &[Problem] {
        &self.skipped
    }

    /// Whether preloading stopped at the frame limit with good frames left unread.
    pub fn truncated(&self) -> bool {
        self.truncated
    }

    /// The sequence or image directory the frames came from.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Frame `seq` as a [`CameraFrame`] (its image copied into a pooled buffer), `None`
    /// past the end.
    pub fn frame(&self, seq: u64) -> Option<CameraFrame> {
        let f = self.frames.get(usize::try_from(seq).ok()?)?;
        let mut image = self.pool.take();
        image.copy_from_slice(f.image.as_raw());
        Some(CameraFrame {
            t_s: f.t_s,
            image,
            imu: f.imu.clone(),
            feedforward: f.feedforward,
            truth: f.truth,
        })
    }
}

/// A source over [`Preloaded`] frames: derefs to them (`len`, `skipped`, `frame`, ...) and
/// hands them out as a [`Source`].
macro_rules! preloaded_source {
    ($ty:ty, $name:literal) => {
        impl std::ops::Deref for $ty {
            type Target = Preloaded;
            fn deref(&self) -> &Preloaded {
                &self.store
            }
        }
        camera_frame_source!($ty, $name, |s, seq| Ok(s.store.frame(seq)));
    };
}

/// Truth for a frame without any: not visible, NaN geometry (as the renderer reports a tag
/// it cannot see).
pub(crate) fn no_truth() -> FrameTruth {
    FrameTruth {
        corners: [[f64::NAN; 2]; 4],
        center: [f64::NAN; 2],
        size_px: f64::NAN,
        heading_rad: f64::NAN,
        visible: false,
    }
}

fn zero_feedforward() -> TargetFeedforward {
    TargetFeedforward {
        speed_mps: 0.0,
        accel_mps2: 0.0,
        yaw_rate_radps: 0.0,
    }
}

// ---------------------------------------------------------------------------------------
// Recorded sequence.

/// A recorded EuRoC / ASL sequence as a frame source (`datasets/README.md`).
///
/// Frame `k` is the `k`-th good camera frame (listed, probed and decoded). Its `imu` holds
/// the recorded IMU samples in `(t_{k-1}, t_k]` (frame 0: the [`FIRST_FRAME_IMU_S`] before
/// it), so a skipped frame's samples go to the next good one and none is lost; its
/// feedforward is `target0`'s speed, `u1` and `u2` at `t_k` (zero without `target0`); its
/// truth is the `tags.csv` row of the tracked tag (not visible without one). Times are
/// seconds on the sequence's clock ([`Sequence::clock`]). The altimeter stream is not replayed (the pipeline's
/// frames carry no altimeter).
///
/// Memory: every frame the run may use is decoded up front, `W * H` bytes each (see the
/// module documentation).
#[derive(Debug)]
pub struct SequenceSource {
    store: Preloaded,
    clock: RunClock,
    frames_listed: usize,
    problems: Vec<Problem>,
}

impl SequenceSource {
    /// Opens the sequence at `dir` and preloads up to `max_frames` good frames (all when
    /// `None`); `tag_id` selects the truth rows.
    pub fn open(
        dir: impl AsRef<Path>,
        tag_id: u32,
        max_frames: Option<usize>,
    ) -> Result<Self, ReplayError> {
        let seq = Sequence::open(dir)?;
        Self::from_sequence(&seq, tag_id, max_frames)
    }

    /// Preloads from an opened sequence (see [`SequenceSource::open`]).
    pub(crate) fn from_sequence(
        seq: &Sequence,
        tag_id: u32,
        max_frames: Option<usize>,
    ) -> Result<Self, ReplayError> {
        let limit = max_frames.unwrap_or(usize::MAX);
        let mut skipped: Vec<Problem> = seq
            .skipped_frames
            .iter()
            .map(|s| s.problem.clone())
            .collect();
        let mut good: Vec<(u64, GrayImage)> = Vec::new();
        // Decode in order, a bounded window ahead on all cores; stop once `limit` good
        // frames are in.
        struct Enough;
        let mut truncated = false;
        let _ = for_each_frame_in_order::<Enough, _>(seq, DECODE_WINDOW, |i, img| {
            if good.len() >= limit {
                truncated = true;
                return Err(Enough);
            }
            match img {
                Ok(img) => good.push((seq.frames[i].t_ns, img)),
                Err(p) => skipped.push(p),
            }
            Ok(())
        });
        if good.is_empty() {
            let first = skipped
                .first()
                .map(Problem::to_string)
                .unwrap_or_else(|| "no frames".into());
            return Err(ReplayError::NoUsableFrames {
                path: seq.root.join(paths::CAM0_CSV),
                count: seq.frames_listed(),
                first,
            });
        }
        let clock = seq.clock();
        let [w, h] = seq.camera.resolution;
        let mut imu_i = 0usize;
        let mut prev_ns: Option<u64> = None;
        let mut frames = Vec::with_capacity(good.len());
        for (t_ns, image) in good {
            // Samples in (lower, t_ns]: the previous good frame, or the first-frame history.
            let lower = match prev_ns {
                Some(p) => i128::from(p),
                None => i128::from(t_ns) - (FIRST_FRAME_IMU_S * 1e9).round() as i128,
            };
            while imu_i < seq.imu.len() && i128::from(seq.imu[imu_i].t_ns) <= lower {
                imu_i += 1;
            }
            let mut imu = Vec::new();
            while imu_i < seq.imu.len() && seq.imu[imu_i].t_ns <= t_ns {
                let r = &seq.imu[imu_i];
                imu.push(ImuSample {
                    t_s: clock.s(r.t_ns),
                    gyro_radps: Vector3::from(r.gyro_radps),
                    accel_mps2: Vector3::from(r.accel_mps2),
                });
                imu_i += 1;
            }
            prev_ns = Some(t_ns);
            let feedforward = seq
                .target_at(t_ns)
                .map(|t| TargetFeedforward {
                    speed_mps: t.speed_mps,
                    accel_mps2: t.u1_mps2,
                    yaw_rate_radps: t.u2_radps,
                })
                .unwrap_or_else(zero_feedforward);
            let truth = seq
                .tags_at(t_ns)
                .iter()
                .find(|r| r.id == tag_id)
                .map(|r| FrameTruth {
                    corners: r.corners_px,
                    center: r.center_px,
                    size_px: r.size_px,
                    heading_rad: r.heading_rad,
                    visible: r.visible,
                })
                .unwrap_or_else(no_truth);
            frames.push(PreloadedFrame {
                t_s: clock.s(t_ns),
                image,
                imu,
                feedforward,
                truth,
            });
        }
        Ok(Self {
            store: Preloaded::new(frames, (w, h), seq.root.clone(), skipped, truncated),
            clock,
            frames_listed: seq.frames_listed(),
            problems: seq.problems.clone(),
        })
    }

    /// Frames listed in `cam0/data.csv`, readable or not.
    pub fn frames_listed(&self) -> usize {
        self.frames_listed
    }

    /// Every problem the reader reported at open (bad CSV rows, IMU gaps, skipped frames).
    pub fn problems(&self) -> &[Problem] {
        &self.problems
    }

    /// The stamp `t_s` counts from (the sequence's epoch, [`Sequence::clock`]), ns.
    pub fn origin_ns(&self) -> u64 {
        self.clock.epoch_ns()
    }
}

preloaded_source!(SequenceSource, "sequence");

// ---------------------------------------------------------------------------------------
// Image directory.

/// The IMU an image directory's frames carry (it has none of its own).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DirImu {
    /// No samples. The EKF has no time base without an IMU sample, so it rejects every
    /// camera update (`Rejection::NoImu`) and never initialises: the estimate stage does
    /// almost no work and no ROI is ever predicted.
    Empty,
    /// One synthetic sample at each frame's time: the reading of a level body at rest
    /// (gyro 0, specific force `(0, 0, -g)`, section 1's NED body axes). Not a measurement:
    /// it gives the EKF a clock and a neutral input to predict with, so the camera updates
    /// are fused and the ROI tracker runs as on a real flight.
    LevelAtRest {
        /// Gravity, m/s^2: the sample's specific force is `(0, 0, -gravity_mps2)`.
        gravity_mps2: f64,
    },
}

impl DirImu {
    fn samples(self, t_s: f64) -> Vec<ImuSample> {
        match self {
            DirImu::Empty => Vec::new(),
            DirImu::LevelAtRest { gravity_mps2 } => vec![ImuSample {
                t_s,
                gyro_radps: Vector3::zeros(),
                accel_mps2: Vector3::new(0.0, 0.0, -gravity_mps2),
            }],
        }
    }
}

/// A directory of images (no EuRoC layout) as a preloaded frame source.
///
/// Frames are the images [`crate::live::camera::list_images`] lists (PNG, JPEG, PGM; in
/// timestamp order when every name is a number, else by name), converted to 8-bit gray; frame `k` has `t_s = k / rate_hz`, the IMU samples [`DirImu`] says (none
/// recorded), zero feedforward and no truth. Every image must have the size of the
/// first usable one; an image of another size, or one that does not decode, is skipped
/// and reported (as a sequence's frames are).
///
/// Memory: every frame the run may use is decoded up front, `W * H` bytes each (see the
/// module documentation).
#[derive(Debug)]
pub struct ImageDirSource {
    store: Preloaded,
    width: u32,
    height: u32,
    files: usize,
}

impl ImageDirSource {
    /// Lists and preloads up to `max_frames` usable images of `dir` (all when `None`); each
    /// frame carries the IMU samples `imu` gives.
    pub fn open(
        dir: impl AsRef<Path>,
        rate_hz: f64,
        max_frames: Option<usize>,
        imu: DirImu,
    ) -> Result<Self, ReplayError> {
        let root = dir.as_ref().to_path_buf();
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(ReplayError::Config(format!(
                "{}: frame rate {rate_hz} Hz must be positive",
                root.display()
            )));
        }
        if !root.exists() {
            return Err(ReplayError::NotFound { path: root });
        }
        if !root.is_dir() {
            return Err(ReplayError::NotADirectory { path: root });
        }
        let io = |source| ReplayError::Io {
            path: root.clone(),
            source,
        };
        // One listing and order for every image-directory reader (`live --camera`, `bench
        // latency --source`): timestamp order when every name is a number, else by name.
        let names: Vec<std::ffi::OsString> = crate::live::camera::list_images(&root)
            .map_err(io)?
            .into_iter()
            .filter_map(|p| p.file_name().map(|n| n.to_os_string()))
            .collect();
        if names.is_empty() {
            return Err(ReplayError::NoImages { path: root });
        }
        let limit = max_frames.unwrap_or(usize::MAX);
        let mut size: Option<(u32, u32)> = None;
        let mut images: Vec<GrayImage> = Vec::new();
        let mut skipped = Vec::new();
        let mut truncated = false;
        'batches: for batch in names.chunks(DIR_BATCH) {
            let decoded: Vec<Result<GrayImage, String>> = batch
                .par_iter()
                .map(|n| crate::live::camera::decode_image_file(&root.join(n)))
                .collect();
            for (name, r) in batch.iter().zip(decoded) {
                if images.len() >= limit {
                    truncated = true;
                    break 'batches;
                }
                let file = name.to_string_lossy().into_owned();
                let skip = |reason: String| Problem {
                    file: file.clone(),
                    line: None,
                    reason: format!("{reason}; image skipped"),
                };
                match r {
                    Err(reason) => skipped.push(skip(reason)),
                    Ok(img) => {
                        let dims = img.dimensions();
                        match size {
                            None => size = Some(dims),
                            Some(s) if s != dims => {
                                skipped.push(skip(format!(
                                    "image is {}x{} but the first image is {}x{}",
                                    dims.0, dims.1, s.0, s.1
                                )));
                                continue;
                            }
                            Some(_) => {}
                        }
                        images.push(img);
                    }
                }
            }
        }
        let Some((width, height)) = size else {
            return Err(ReplayError::NoUsableImages {
                path: root,
                count: names.len(),
                first: skipped
                    .first()
                    .map(Problem::to_string)
                    .unwrap_or_else(|| "no images".into()),
            });
        };
        let frames = images
            .into_iter()
            .enumerate()
            .map(|(k, image)| PreloadedFrame {
                t_s: k as f64 / rate_hz,
                image,
                imu: imu.samples(k as f64 / rate_hz),
                feedforward: zero_feedforward(),
                truth: no_truth(),
            })
            .collect();
        Ok(Self {
            store: Preloaded::new(frames, (width, height), root, skipped, truncated),
            width,
            height,
            files: names.len(),
        })
    }

    /// Image files in the directory.
    pub fn files(&self) -> usize {
        self.files
    }

    /// The images' size (the first usable image's), px.
    pub fn resolution(&self) -> (u32, u32) {
        (self.width, self.height)
    }
}

preloaded_source!(ImageDirSource, "image-dir");

// ---------------------------------------------------------------------------------------
// Live camera.

/// A live camera ([`crate::live::camera`]: an image directory, a video file, a V4L2 device
/// or a GStreamer pipeline, the sources `tagloop live --camera` takes) as a frame source.
///
/// Unlike the recorded sources it decodes as it goes and paces itself (an image directory
/// at its rate, a video file at its frame times or its rate, a device at the device's):
/// `next_frame` blocks until the camera delivers, so the pipeline runs unpaced behind it.
/// Frame `k`'s `t_s` is its capture stamp ([`crate::live::camera::Grabbed::t_ns`], host
/// `CLOCK_MONOTONIC`) relative to the first frame's; each frame carries the IMU samples
/// [`DirImu`] says, zero feedforward and no truth. A frame of another size than the first
/// is skipped. The run ends where the camera does (the end of a file or directory, a device
/// lost after its reconnects).
pub struct CameraSource {
    camera: Box<dyn crate::live::camera::FrameSource>,
    /// The first frame's capture stamp, ns.
    origin_ns: Option<u64>,
    width: u32,
    height: u32,
    pool: ImagePool,
    imu: DirImu,
    stop: crate::interrupt::StopFlag,
    description: String,
}

impl CameraSource {
    /// Opens the camera `arg` (`--camera`'s forms) released at `rate_hz` (image directories:
    /// default 30 Hz; video files: default their frame times). Its first frame is read to
    /// learn the frame size, then the camera is opened again for the run.
    pub fn open(arg: &str, rate_hz: Option<f64>, imu: DirImu) -> Result<Self, ReplayError> {
        use crate::live::camera;
        let spec = camera::CameraSpec::parse(arg)?;
        let mut cam = camera::open(&spec, arg, rate_hz)?;
        let stop = crate::interrupt::StopFlag::never();
        let first = cam.next_frame(&stop)?.ok_or_else(|| {
            ReplayError::Config(format!(
                "--source {arg}: the camera delivered no frame{}",
                match cam.skipped().first() {
                    Some(s) => format!(" ({s})"),
                    None => String::new(),
                }
            ))
        })?;
        let (width, height) = first.image.dimensions();
        // Opened again, so that a file's or directory's release schedule starts with the
        // run, not with this probe (its slots would have passed while the stages are built,
        // and the first frames would arrive in a burst).
        drop(cam);
        let cam = camera::open(&spec, arg, rate_hz)?;
        Ok(Self {
            description: cam.describe(),
            camera: cam,
            origin_ns: None,
            width,
            height,
            pool: ImagePool::new(width, height),
            imu,
            stop,
        })
    }

    /// The frame size (the first frame's), px.
    pub fn resolution(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The camera, and how its frames are released and stamped.
    pub fn describe(&self) -> &str {
        &self.description
    }

    /// The next frame of the first frame's size, `None` at the camera's end.
    fn next(&mut self) -> Result<Option<CameraFrame>, crate::pipeline::StageError> {
        loop {
            let g = match self.camera.next_frame(&self.stop) {
                Ok(Some(g)) => g,
                Ok(None) => return Ok(None),
                Err(e) => return Err(crate::pipeline::StageError::new(e)),
            };
            if g.image.dimensions() != (self.width, self.height) {
                continue;
            }
            let origin = *self.origin_ns.get_or_insert(g.t_ns);
            let t_s = g.t_ns.saturating_sub(origin) as f64 * 1e-9;
            let mut image = self.pool.take();
            image.copy_from_slice(g.image.as_raw());
            return Ok(Some(CameraFrame {
                t_s,
                image,
                imu: self.imu.samples(t_s),
                feedforward: zero_feedforward(),
                truth: no_truth(),
            }));
        }
    }
}

camera_frame_source!(CameraSource, "camera", |s, _seq| s.next());

// ---------------------------------------------------------------------------------------
// Building.

/// What to build around a replay source.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayConfig {
    /// Scenario for the models that do not come from the recording (airframe, gains,
    /// estimator, detector; the camera model for image directories; the tag when a
    /// sequence has no `dataset.yaml`) and the height setpoint: `hover`, `circle` or a file.
    pub scenario: String,
    /// A detector that reads pixels (`apriltag` or `opencv`; `truth` is refused).
    pub detector: DetectorKind,
    /// ROI tracking: the detector searches the region the EKF predicts for the next frame.
    pub roi: bool,
    /// Image directories: frame rate that sets `t_s = k / rate_hz` and the controller's
    /// step. Sequences use their recorded timestamps and `sensor.yaml` `rate_hz`.
    pub rate_hz: f64,
    /// Frames to preload (the run's `--frames`); `None` = all.
    pub max_frames: Option<usize>,
    /// Image directories: give each frame a synthetic level-at-rest IMU sample
    /// ([`DirImu::LevelAtRest`], with the scenario airframe's gravity) so the EKF runs;
    /// `false` = no samples ([`DirImu::Empty`]: the EKF never starts).
    pub synthetic_imu: bool,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            scenario: "hover".into(),
            detector: DetectorKind::Apriltag,
            roi: false,
            rate_hz: 30.0,
            max_frames: None,
            synthetic_imu: true,
        }
    }
}

/// A replay source with detect, estimate and control stages built for its camera and tag.
pub struct ReplayStages<S> {
    /// The frame source (a recorded sequence or an image directory).
    pub source: S,
    /// The tag detector stage.
    pub detect: DetectStage,
    /// The EKF stage.
    pub estimate: EstimateStage,
    /// The controller and mixer stage.
    pub control: ControlStage,
    /// The ROI cell the detect and estimate stages share.
    pub roi: SharedRoi,
    /// The camera the EKF, pixel model and controller use.
    pub camera: Camera,
    /// The tracked tag's id.
    pub tag_id: u32,
    /// How the stages were set up where the recording did not say (e.g. the tag taken from
    /// the scenario because the sequence has no `dataset.yaml`).
    pub notes: Vec<String>,
}

impl<S> ReplayStages<S> {
    fn new(
        source: S,
        p: ProcessingStages,
        camera: Camera,
        tag_id: u32,
        notes: Vec<String>,
    ) -> Self {
        Self {
            source,
            detect: p.detect,
            estimate: p.estimate,
            control: p.control,
            roi: p.roi,
            camera,
            tag_id,
            notes,
        }
    }
}

/// Refuses a recording whose frames the detector cannot search (too small after decimation,
/// too large), before any frame reaches it.
fn check_frames(detect: &DetectStage, root: &Path, w: u32, h: u32) -> Result<(), ReplayError> {
    detect
        .check_frame_size(w, h)
        .map_err(|e| ReplayError::Config(format!("{}: frames are {w}x{h}: {e}", root.display())))
}

/// The scenario, its models and the controller's height setpoint.
fn scenario_models(name: &str) -> Result<(Models, f64), ReplayError> {
    let scenario = Scenario::resolve(name)?;
    let models = Models::for_scenario(&scenario)?;
    Ok((models, scenario.quad.height_m))
}

/// The sequence at `dir` as the source; the EKF, pixel model and controller on its
/// `sensor.yaml` camera (intrinsics, distortion, mounting), the detector and EKF on its
/// `dataset.yaml` tag (id, size, plate height). A sequence without `dataset.yaml` takes the
/// tag from the scenario's target model (said in [`ReplayStages::notes`]). The controller's
/// step is `1 / rate_hz` of `sensor.yaml`.
pub fn build_sequence_stages(
    dir: impl AsRef<Path>,
    cfg: &ReplayConfig,
) -> Result<ReplayStages<SequenceSource>, ReplayError> {
    let (models, height_m) = scenario_models(&cfg.scenario)?;
    let seq = Sequence::open(dir)?;
    let mut notes = Vec::new();
    let tag = match &seq.meta {
        Some(m) => TagGeometry {
            id: m.tag_id,
            size_m: m.tag_size_m,
            plate_height_m: m.plate_height_m,
            plate: m.plate_tags(),
        },
        None => {
            notes.push(format!(
                "{}: no {}; tag id {}, size {} m, plate height {} m from the scenario's \
                 target model",
                seq.root.display(),
                paths::DATASET_YAML,
                models.target.tag_id,
                models.target.tag_size_m,
                models.target.plate_height_m
            ));
            TagGeometry::of_target(&models.target)
        }
    };
    let camera = seq.camera.camera();
    let source = SequenceSource::from_sequence(&seq, tag.id, cfg.max_frames)?;
    let dt_s = 1.0 / seq.camera.rate_hz;
    let p = processing_stages(
        &models,
        &camera,
        &tag,
        cfg.detector,
        cfg.roi,
        height_m,
        dt_s,
    )?;
    let [w, h] = seq.camera.resolution;
    check_frames(&p.detect, &seq.root, w, h)?;
    Ok(ReplayStages::new(source, p, camera, tag.id, notes))
}

/// The IMU of a source without one ([`ReplayConfig::synthetic_imu`]), and the note saying so.
fn synthetic_imu(cfg: &ReplayConfig, g: f64, what: &str) -> (DirImu, String) {
    if cfg.synthetic_imu {
        (
            DirImu::LevelAtRest { gravity_mps2: g },
            format!(
                "{what} carry no IMU: each frame gets one synthetic level-at-rest sample \
                 (gyro 0, accel (0, 0, -{g}) m/s^2) so that the EKF runs"
            ),
        )
    } else {
        (
            DirImu::Empty,
            format!("{what} carry no IMU and none is synthesised: the EKF never starts (no ROI)"),
        )
    }
}

/// The stages around a source of `w x h` frames without a recording's camera or tag: the
/// camera is `camera` (a calibration) or the scenario's `camera.toml` at the frames' size,
/// the tag the scenario's target model, the controller's step `1 / rate_hz`.
fn stages_without_recording<S>(
    source: S,
    (models, height_m): &(Models, f64),
    (w, h): (u32, u32),
    root: &Path,
    camera: Option<Camera>,
    cfg: &ReplayConfig,
    notes: Vec<String>,
) -> Result<ReplayStages<S>, ReplayError> {
    if w < 16 || h < 16 {
        return Err(ReplayError::Config(format!(
            "{}: images are {w}x{h}, too small (at least 16x16)",
            root.display()
        )));
    }
    let camera = match camera {
        Some(c) => c,
        None => models.camera.with_resolution(w, h).camera().map_err(|e| {
            ReplayError::Config(format!(
                "camera model (camera.toml) at {w}x{h}: field `{}`: {}",
                e.field, e.reason
            ))
        })?,
    };
    let tag = TagGeometry::of_target(&models.target);
    let dt_s = 1.0 / cfg.rate_hz;
    let p = processing_stages(
        models,
        &camera,
        &tag,
        cfg.detector,
        cfg.roi,
        *height_m,
        dt_s,
    )?;
    check_frames(&p.detect, root, w, h)?;
    Ok(ReplayStages::new(source, p, camera, tag.id, notes))
}

/// The PNG images of `dir` as the source; the camera is the scenario's `camera.toml` at the
/// images' size, the tag the scenario's target model, the controller's step `1 / rate_hz`.
/// The IMU is [`ReplayConfig::synthetic_imu`]'s choice (said in [`ReplayStages::notes`]).
pub fn build_image_dir_stages(
    dir: impl AsRef<Path>,
    cfg: &ReplayConfig,
) -> Result<ReplayStages<ImageDirSource>, ReplayError> {
    let scenario = scenario_models(&cfg.scenario)?;
    let (imu, note) = synthetic_imu(cfg, scenario.0.airframe.gravity_mps2, "images");
    let source = ImageDirSource::open(dir, cfg.rate_hz, cfg.max_frames, imu)?;
    let size = source.resolution();
    let root = source.root().to_path_buf();
    stages_without_recording(source, &scenario, size, &root, None, cfg, vec![note])
}

/// A live camera ([`CameraSource`], `--camera`'s forms) as the source, released at
/// `rate_hz` (see [`CameraSource::open`]). The camera is the calibration file `calib`
/// (the formats `tagloop live --calib` reads; its size must be the frames') or else the
/// scenario's `camera.toml` at the frames' size; the tag the scenario's target model; the
/// controller's step `1 / cfg.rate_hz`; the IMU [`ReplayConfig::synthetic_imu`]'s choice.
pub fn build_camera_stages(
    arg: &str,
    rate_hz: Option<f64>,
    calib: Option<&Path>,
    cfg: &ReplayConfig,
) -> Result<ReplayStages<CameraSource>, ReplayError> {
    let scenario = scenario_models(&cfg.scenario)?;
    let (imu, note) = synthetic_imu(cfg, scenario.0.airframe.gravity_mps2, "camera frames");
    let source = CameraSource::open(arg, rate_hz, imu)?;
    let (w, h) = source.resolution();
    let mut notes = vec![source.describe().to_string(), note];
    let camera = match calib {
        Some(path) => {
            let c = crate::live::calib::read_calibration(path, rate_hz.unwrap_or(cfg.rate_hz))?;
            c.check_frame_size(path, w, h)?;
            notes.extend(c.notes.iter().map(|n| format!("calibration: {n}")));
            Some(c.camera())
        }
        None => {
            notes.push(format!(
                "no --calib: the scenario's camera model (camera.toml) at {w}x{h}"
            ));
            None
        }
    };
    let root = PathBuf::from(arg);
    stages_without_recording(source, &scenario, (w, h), &root, camera, cfg, notes)
}
