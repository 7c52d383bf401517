//! `tagloop live`: the chain on a real camera, with the autopilot on MAVLink.
//!
//! A camera ([`camera`]) delivers frames stamped on the host's `CLOCK_MONOTONIC`; the
//! MAVLink link ([`link`]) delivers the autopilot's IMU, attitude, local position and range
//! finder, and [`timesync`] maps its clock to the host's. Each frame goes through the same
//! stages as `sim` and `eval` ([`crate::chain`]): [`crate::chain::frame_roi`] predicts the
//! search window from the filter, the tracker of [`crate::chain::tracker_for_target`]
//! detects, and [`crate::chain::Chain`] fuses the detections at the frame's capture time
//! (delayed fusion over the IMU received since). The result goes back to the autopilot as
//! `LANDING_TARGET` ([`landing_target`]).
//!
//! ## Event order per frame
//! Grab the frame; apply every MAVLink message received since the last frame (IMU samples
//! as predictions, ranges as altimeter updates, in arrival order, each at its autopilot
//! stamp mapped to the host clock, or at its receipt when the stamp does not map within
//! [`STAMP_TOLERANCE_NS`] of it); detect; fuse at the capture time; send.
//!
//! ## Without an IMU
//! Without `--mavlink` each frame gets one synthetic level-at-rest IMU sample (gyro 0,
//! specific force `(0, 0, -g)`) as `bench latency` gives image directories: the filter then
//! has a clock and a neutral input, the tracker its window, and the run measures the
//! camera-only latency. With `--mavlink`, an IMU silent for [`STALE_AFTER_NS`] before a
//! frame marks the estimate stale: detection goes on and `LANDING_TARGET` carries the
//! angles without `position_valid`.
//!
//! ## Latency stages (per frame, ms)
//! `capture` (capture stamp to the frame in memory), `detect` (the tracker), `estimate`
//! (applying the link's messages and fusing the frame), `send` (composing and sending
//! `LANDING_TARGET`) and `total` (capture stamp to the message handed to the transport).

pub mod calib;
pub mod camera;
pub mod landing_target;
pub mod link;
pub mod timesync;

use crate::chain::{self, Chain};
use crate::clock::RunClock;
use crate::dataset::format::{AltimeterRecord, ImuRecord};
use crate::dataset::{CameraSensor, DatasetMeta, ImuSensor, SequenceWriter};
use crate::detect::{self, DetectorConfig, DetectorKind, GrayView};
use crate::estimate::{Ekf, EstimatorParams, TargetFeedforward, PSI};
use crate::interrupt::StopFlag;
use camera::{host_monotonic_ns, CameraSpec, FrameSource, Grabbed, StampSource};
use landing_target::{AutopilotForm, LandingTarget, RelativeEstimate, VehiclePose};
use link::{Link, LinkStats};
use mavlink::dialects::common::MavMessage;
use nalgebra::Vector3;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;
use timesync::TimeSync;

/// An autopilot stamp mapped to the host clock is used when within this of the message's
/// receipt, ns; else the receipt time is (no time sync yet, or a clock on another base).
pub const STAMP_TOLERANCE_NS: u64 = 500_000_000;
/// An IMU silent this long before a frame makes the estimate stale, ns.
pub const STALE_AFTER_NS: u64 = 500_000_000;
/// `DISTANCE_SENSOR` orientation `MAV_SENSOR_ROTATION_PITCH_270` (facing down).
const DOWNWARD: u8 = 25;

/// Errors that stop a live run.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The camera cannot be opened, or a device was lost for good.
    #[error(transparent)]
    Camera(#[from] camera::CameraError),
    /// The MAVLink link cannot be opened.
    #[error(transparent)]
    Link(#[from] link::LinkError),
    /// The calibration file, or the recording, has a problem.
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    /// The detector cannot be built or fails.
    #[error("detector: {0}")]
    Detect(#[from] detect::DetectError),
    /// The estimator cannot be built.
    #[error("estimator: {0}")]
    Estimate(#[from] crate::estimate::EstimateError),
    /// Shipped parameters do not load.
    #[error(transparent)]
    Params(#[from] crate::params::ParamError),
    /// A bad option (the message names the flag).
    #[error("{0}")]
    Invalid(String),
}

/// Settings of a live run.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// `--camera`: `/dev/videoN`, a video file, `gst:PIPELINE` or an image directory.
    pub camera: String,
    /// `--calib`: the camera's calibration file.
    pub calib: PathBuf,
    /// `--rate`: release rate of image directories (default 30 Hz) and video files
    /// (default: the file's frame times), Hz.
    pub rate_hz: Option<f64>,
    /// `--frames`: stop after this many frames.
    pub frames: Option<u64>,
    /// `--mavlink`: the autopilot's address.
    pub mavlink: Option<String>,
    /// Detector (apriltag or opencv).
    pub detector: DetectorKind,
    /// AprilTag family.
    pub tag_family: String,
    /// Id of the tracked tag.
    pub tag_id: u32,
    /// Tag edge, m.
    pub tag_size_m: f64,
    /// Height of the tag plane above the ground (the range finder's second surface), m.
    pub plate_height_m: f64,
    /// Estimator parameters (default the shipped ones).
    pub estimator: Option<EstimatorParams>,
    /// Search the filter's predicted window first.
    pub roi: bool,
    /// `--record`: write the run as a EuRoC sequence here (must not exist).
    pub record: Option<PathBuf>,
    /// `--autopilot`: the `LANDING_TARGET` form; `None` = from the autopilot's `HEARTBEAT`
    /// (ArduPilot's for `MAV_AUTOPILOT_ARDUPILOTMEGA`, else PX4's).
    pub autopilot: Option<AutopilotForm>,
    /// `--target-motion`: what the filter assumes of the tag's motion.
    pub target_motion: TargetMotion,
}

/// What the filter knows of the tag's motion (`--target-motion`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TargetMotion {
    /// Unknown: the tag's acceleration and turn rate are process noise
    /// (`target_accel_psd_m2_per_s3`, `target_yaw_rate_psd_rad2_per_s`), as for a ground
    /// robot that does not report its motion. A tilt error and a tag acceleration then look
    /// alike, so the horizontal position is looser.
    #[default]
    Moving,
    /// At rest (a pad on the ground, a parked robot): every IMU sample carries the tag's
    /// motion as zero speed, acceleration and turn rate (the section 7.6 feedforward, with
    /// its `_ff` process noise), which keeps the tilt, and with it the horizontal position,
    /// observable.
    Stationary,
}

impl TargetMotion {
    /// The feedforward each IMU sample carries.
    pub fn feedforward(self) -> Option<TargetFeedforward> {
        match self {
            Self::Moving => None,
            Self::Stationary => Some(TargetFeedforward {
                speed_mps: 0.0,
                accel_mps2: 0.0,
                yaw_rate_radps: 0.0,
            }),
        }
    }
}

/// The filter's estimate as reported per frame.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct EstimateLine {
    /// Quadrotor relative to the tag, vehicle-1 frame, m.
    pub p_m: [f64; 3],
    /// Standard deviations of `p_m`, m.
    pub sigma_m: [f64; 3],
    /// `psi - psi_t`, rad.
    pub psi_rel_rad: f64,
    /// The filter has a current fix.
    pub valid: bool,
    /// No IMU within [`STALE_AFTER_NS`] of the frame (the filter coasts or waits).
    pub stale: bool,
}

/// Per-stage latency of one frame, ms.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct StageLatency {
    /// Capture stamp to the frame in memory.
    pub capture: f64,
    /// The tracker.
    pub detect: f64,
    /// Applying the link's messages and fusing the frame.
    pub estimate: f64,
    /// Composing and sending `LANDING_TARGET`.
    pub send: f64,
    /// Capture stamp to the message handed to the transport.
    pub total: f64,
}

/// One `--json` line per frame.
#[derive(Debug, Clone, Serialize)]
pub struct FrameLine {
    /// 0-based frame index.
    pub frame: u64,
    /// The image's file name (image directories).
    pub file: Option<String>,
    /// Capture time, host `CLOCK_MONOTONIC`, ns.
    pub t_capture_ns: u64,
    /// Where the capture time came from.
    pub stamp: StampSource,
    /// Whether the tracked tag was detected.
    pub detected: bool,
    /// Id of the detected tag.
    pub tag_id: Option<u32>,
    /// Detected tag centre, px.
    pub center_px: Option<[f64; 2]>,
    /// The filter's estimate after this frame (absent before the first fix).
    pub estimate: Option<EstimateLine>,
    /// The `LANDING_TARGET` composed for this frame (absent when no tag was detected).
    pub landing_target: Option<LandingTarget>,
    /// Whether it went out on the link.
    pub sent: bool,
    /// Round trip of the time-sync sample that stamped `time_usec`, ns (half of it bounds
    /// the stamp's error); absent before the first reply (`time_usec` is then on the host
    /// clock).
    pub timesync_rtt_ns: Option<u64>,
    /// Per-stage latency.
    pub latency_ms: StageLatency,
}

/// p50, p99 and max of one stage, ms.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

impl Percentiles {
    fn of(v: impl IntoIterator<Item = f64>) -> Option<Self> {
        let s = crate::stats::Sorted::finite(v);
        Some(Self {
            p50: s.percentile(0.5)?,
            p99: s.percentile(0.99)?,
            max: s.max()?,
        })
    }
}

/// Latency percentiles per stage (ms); `None` for a run without frames.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LatencySummary {
    /// Capture stamp to the frame in memory.
    pub capture: Option<Percentiles>,
    /// The tracker.
    pub detect: Option<Percentiles>,
    /// Applying the link's messages and fusing the frame.
    pub estimate: Option<Percentiles>,
    /// Composing and sending `LANDING_TARGET` (frames with a detection).
    pub send: Option<Percentiles>,
    /// Capture stamp to the message handed to the transport (frames with a detection).
    pub total: Option<Percentiles>,
}

/// The time alignment at the end of the run.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TimesyncLine {
    /// Autopilot clock minus host clock, ns.
    pub offset_ns: Option<i64>,
    /// Round trip of the sample in use, ns (half of it bounds the offset's error).
    pub rtt_ns: Option<u64>,
    /// Replies accepted and discarded.
    pub accepted: u64,
    /// Replies discarded (too slow, not ours).
    pub rejected: u64,
}

/// The end-of-run line.
#[derive(Debug, Clone, Serialize)]
pub struct LiveSummary {
    /// Always true (tells the summary from the frame lines).
    pub summary: bool,
    /// The camera, and how its frames are stamped.
    pub camera: String,
    /// The calibration's format.
    pub calibration: String,
    /// What the filter assumed of the tag's motion (`--target-motion`).
    pub target_motion: TargetMotion,
    /// Frames processed.
    pub frames: u64,
    /// Frames with the tag detected.
    pub detections: u64,
    /// `LANDING_TARGET` messages sent.
    pub landing_targets_sent: u64,
    /// Frames whose estimate was stale.
    pub stale_frames: u64,
    /// Why the run ended: `frames` (--frames reached), `camera-ended`, `interrupted`.
    pub end: String,
    /// The link's counters (absent without --mavlink).
    pub link: Option<LinkStats>,
    /// The time alignment (absent without --mavlink).
    pub timesync: Option<TimesyncLine>,
    /// Latency percentiles per stage, ms.
    pub latency_ms: LatencySummary,
    /// Frames the camera skipped, and other notes (assumptions, the IMU source).
    pub notes: Vec<String>,
    /// The recording, when `--record` was given and it was closed.
    pub recorded: Option<PathBuf>,
}

/// One frame as the run leaves it, for what writes the run (the CLI's `--json` lines and
/// `--mcap` file): its line, the pixels, and what the chain knew of it.
pub struct LiveFrame<'a> {
    /// The frame's `--json` line.
    pub line: &'a FrameLine,
    /// The frame as grabbed, gray.
    pub image: &'a image::GrayImage,
    /// The calibration's camera.
    pub camera: &'a crate::camera::Camera,
    /// The tracker's result, its search window and the filter's predicted tag (times on the
    /// run clock; no truth: `truth_center_px` is NaN).
    pub report: crate::chain::FrameReport<'a>,
    /// The filter's nine states after the frame (crate convention, indexed by
    /// [`crate::estimate::PX`] ...).
    pub est_x: [f64; 9],
    /// Their standard deviations.
    pub est_sigma: [f64; 9],
    /// Whether the filter has started.
    pub initialized: bool,
}

/// The autopilot state the loop keeps between frames.
#[derive(Default)]
struct Autopilot {
    timesync: TimeSync,
    yaw_rad: Option<f64>,
    position_ned_m: Option<Vector3<f64>>,
    last_imu_ns: Option<u64>,
    last_alt_ns: Option<u64>,
    /// The form the autopilot's heartbeat says it reads.
    form: Option<AutopilotForm>,
    stats: LinkStats,
}

/// `--record`: the sequence being written to a hidden directory beside its final name, and
/// renamed into place when closed, so a killed run never leaves a directory that looks
/// complete.
struct Recording {
    writer: SequenceWriter,
    tmp: PathBuf,
    dest: PathBuf,
}

impl Recording {
    fn create(dest: &Path, sensor: &CameraSensor, meta: &DatasetMeta) -> Result<Self, LiveError> {
        if dest.exists() {
            return Err(LiveError::Invalid(format!(
                "--record {}: already exists (a recording is never written over another)",
                dest.display()
            )));
        }
        let name = dest
            .file_name()
            .ok_or_else(|| {
                LiveError::Invalid(format!("--record {}: not a directory name", dest.display()))
            })?
            .to_string_lossy()
            .into_owned();
        let tmp = dest.with_file_name(format!(".{name}.partial"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(|source| crate::dataset::DatasetError::Io {
                path: tmp.clone(),
                source,
            })?;
        }
        let imu = ImuSensor {
            comment: "the autopilot's IMU over MAVLink".into(),
            t_bs: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            rate_hz: 1e6 / link::REQUESTED_INTERVALS_US[0].1 as f64,
            gyroscope_noise_density: None,
            gyroscope_random_walk: None,
            accelerometer_noise_density: None,
            accelerometer_random_walk: None,
        };
        let writer = SequenceWriter::create(&tmp, meta, sensor, &imu)?;
        Ok(Self {
            writer,
            tmp,
            dest: dest.to_path_buf(),
        })
    }

    fn close(self) -> Result<PathBuf, LiveError> {
        self.writer.finish()?;
        std::fs::rename(&self.tmp, &self.dest).map_err(|source| {
            crate::dataset::DatasetError::Io {
                path: self.dest.clone(),
                source,
            }
        })?;
        Ok(self.dest)
    }
}

fn ms(ns: u64) -> f64 {
    ns as f64 * 1e-6
}

/// Runs live until `--frames`, the end of the camera, or `stop`; `on_frame` sees every
/// frame (the CLI prints its line and writes it to `--mcap`).
pub fn run(
    opts: &LiveOptions,
    stop: &StopFlag,
    on_frame: &mut dyn FnMut(&LiveFrame<'_>),
) -> Result<LiveSummary, LiveError> {
    if let Some(a) = &opts.mavlink {
        link::check_address(a)?;
    }
    let spec = CameraSpec::parse(&opts.camera)?;
    let rate_for_calib = opts.rate_hz.unwrap_or(30.0);
    let calib = calib::read_calibration(&opts.calib, rate_for_calib)?;
    let cam_model = calib.camera();
    let mut notes: Vec<String> = calib
        .notes
        .iter()
        .map(|n| format!("calibration: {n}"))
        .collect();

    // The stages, built as eval builds them.
    let mut config = DetectorConfig::embedded()?;
    if !detect::FAMILIES.contains(&opts.tag_family.as_str()) {
        return Err(LiveError::Invalid(format!(
            "--tag-family {}: not one the detectors know ({})",
            opts.tag_family,
            detect::FAMILIES.join(", ")
        )));
    }
    config.family = opts.tag_family.clone();
    if !opts.detector.reads_pixels() {
        return Err(LiveError::Invalid(format!(
            "--detector {}: live frames need a detector that reads pixels (apriltag or opencv)",
            opts.detector
        )));
    }
    let detector = detect::create(opts.detector.name(), &config)?;
    let [w, h] = calib.sensor.resolution;
    detector.check_input(w, h).map_err(|e| {
        LiveError::Invalid(format!("{}: resolution {w}x{h}: {e}", opts.calib.display()))
    })?;
    let params = match &opts.estimator {
        Some(p) => p.clone(),
        None => EstimatorParams::load_default()?,
    };
    let target = crate::params::load_embedded::<crate::camera::TargetParams>("target.toml")?;
    let ekf = Ekf::new(&params, &cam_model, opts.tag_size_m, opts.plate_height_m)?
        .with_plate(target.plate_size_m)?;
    let plate = [crate::camera::PlateTag {
        id: opts.tag_id,
        size_m: opts.tag_size_m,
        offset_m: [0.0, 0.0],
    }];
    let mut tracker = chain::tracker_for_target(detector, &plate, opts.tag_id, opts.roi);
    let mut chain = Chain::new(ekf, true);
    let gravity = params.prediction.gravity_mps2;

    let mut cam: Box<dyn FrameSource> = camera::open(&spec, &opts.camera, opts.rate_hz)?;
    let mut link = match &opts.mavlink {
        Some(a) => Some(Link::open(a)?),
        None => {
            notes.push(format!(
                "no --mavlink: each frame gets one synthetic level-at-rest IMU sample (gyro 0, \
                 accel (0, 0, -{gravity}) m/s^2) so that the filter runs"
            ));
            None
        }
    };
    let mut recording = match &opts.record {
        Some(dir) => {
            let meta = DatasetMeta {
                format_version: crate::dataset::FORMAT_VERSION,
                world_frame: "NED".into(),
                tag_family: opts.tag_family.clone(),
                tag_id: opts.tag_id,
                tag_size_m: opts.tag_size_m,
                plate_height_m: opts.plate_height_m,
                gravity_mps2: gravity,
                extra_tags: Vec::new(),
                comment: format!("tagloop live, camera {}", opts.camera),
            };
            Some(Recording::create(dir, &calib.sensor, &meta)?)
        }
        None => None,
    };

    let start_ns = host_monotonic_ns();
    let clock = RunClock::starting_at(start_ns);
    let mut ap = Autopilot::default();
    let mut next_timesync_ns = start_ns;
    let mut timesyncs_sent = 0u32;
    let mut next_heartbeat_ns = start_ns;
    let mut next_request_ns = start_ns;
    let mut lines: Vec<StageLatency> = Vec::new();
    let (mut frames, mut detections, mut stale_frames) = (0u64, 0u64, 0u64);
    let mut checked_size = false;
    let end;

    loop {
        if stop.is_set() {
            end = "interrupted";
            break;
        }
        if opts.frames.is_some_and(|n| frames >= n) {
            end = "frames";
            break;
        }
        if let Some(l) = link.as_mut() {
            housekeeping(
                l,
                &ap,
                &mut next_timesync_ns,
                &mut timesyncs_sent,
                &mut next_heartbeat_ns,
                &mut next_request_ns,
            );
        }
        let g: Grabbed = match cam.next_frame(stop)? {
            Some(g) => g,
            None => {
                end = if stop.is_set() {
                    "interrupted"
                } else {
                    "camera-ended"
                };
                break;
            }
        };
        if !checked_size {
            calib.check_frame_size(&opts.calib, g.image.width(), g.image.height())?;
            checked_size = true;
        }
        if g.image.dimensions() != (w, h) {
            notes.push(format!(
                "frame {}: {}x{} px, not the calibration's; skipped",
                g.index,
                g.image.width(),
                g.image.height()
            ));
            continue;
        }
        let capture_s = clock.s(g.t_ns);

        // The link's messages since the last frame, then the frame.
        let t_est0 = Instant::now();
        if let Some(l) = link.as_mut() {
            apply_link(
                l,
                &mut ap,
                &mut chain,
                &clock,
                opts.target_motion.feedforward(),
                recording.as_mut().map(|r| &mut r.writer),
            )?;
        } else {
            let _ = chain.on_imu(
                capture_s,
                Vector3::zeros(),
                Vector3::new(0.0, 0.0, -gravity),
                opts.target_motion.feedforward(),
            );
        }
        let est_link_ns = t_est0.elapsed().as_nanos() as u64;
        let stale = link.is_some() && ap.last_imu_ns.is_none_or(|t| g.t_ns > t + STALE_AFTER_NS);

        let predicted = chain.ekf().predicted_measurement();
        let t_det0 = Instant::now();
        let roi = chain::frame_roi(&tracker, chain.ekf());
        let found = tracker.track(&GrayView::from_gray(&g.image), roi)?;
        let detect_ns = t_det0.elapsed().as_nanos() as u64;

        let t_fuse0 = Instant::now();
        if !stale {
            let _ = chain.fuse_arrived(capture_s, found.as_ref(), tracker.companions());
        }
        let est = chain.ekf().estimate();
        let initialized = chain.ekf().status().initialized;
        let estimate_ns = est_link_ns + t_fuse0.elapsed().as_nanos() as u64;
        let estimate = initialized.then(|| EstimateLine {
            p_m: [
                est.x[crate::estimate::PX],
                est.x[crate::estimate::PY],
                est.x[crate::estimate::PZ],
            ],
            sigma_m: [
                est.sigma(crate::estimate::PX),
                est.sigma(crate::estimate::PY),
                est.sigma(crate::estimate::PZ),
            ],
            psi_rel_rad: est.x[PSI],
            valid: est.valid,
            stale,
        });

        let t_send0 = Instant::now();
        let mut sent = false;
        let mut lt = None;
        if let Some(d) = &found {
            detections += 1;
            let rel = estimate
                .filter(|e| e.valid && !e.stale)
                .map(|e| RelativeEstimate {
                    p_v1_m: Vector3::from(e.p_m),
                    psi_rel_rad: e.psi_rel_rad,
                    roll_pitch_rad: (est.roll_rad(), est.pitch_rad()),
                });
            let vehicle = ap.position_ned_m.zip(ap.yaw_rad).map(|(p, y)| VehiclePose {
                position_ned_m: p,
                yaw_rad: y,
            });
            // The capture time in the autopilot's clock; the host's before a time sync.
            let t_fc_ns = ap
                .timesync
                .to_autopilot_ns(g.t_ns)
                .unwrap_or(g.t_ns as i64)
                .max(0);
            let form = opts.autopilot.or(ap.form).unwrap_or(AutopilotForm::Px4);
            let m = landing_target::compose(
                form,
                (t_fc_ns / 1000) as u64,
                d,
                &cam_model,
                opts.tag_size_m,
                rel,
                vehicle,
            );
            if let Some(l) = link.as_mut() {
                sent = l.send_landing_target(&m);
            }
            lt = Some(m);
        }
        let done_ns = host_monotonic_ns();
        let send_ns = t_send0.elapsed().as_nanos() as u64;
        stale_frames += u64::from(stale);
        let lat = StageLatency {
            capture: ms(g.grabbed_ns.saturating_sub(g.t_ns)),
            detect: ms(detect_ns),
            estimate: ms(estimate_ns),
            send: if lt.is_some() { ms(send_ns) } else { f64::NAN },
            total: if lt.is_some() {
                ms(done_ns.saturating_sub(g.t_ns))
            } else {
                f64::NAN
            },
        };
        lines.push(lat);
        let line = FrameLine {
            frame: g.index,
            file: g.name.clone(),
            t_capture_ns: g.t_ns,
            stamp: g.stamp,
            detected: found.is_some(),
            tag_id: found.as_ref().map(|d| d.id),
            center_px: found.as_ref().map(|d| d.center),
            estimate,
            landing_target: lt,
            sent,
            timesync_rtt_ns: ap.timesync.best().map(|b| b.rtt_ns),
            latency_ms: lat,
        };
        on_frame(&LiveFrame {
            line: &line,
            image: &g.image,
            camera: &cam_model,
            report: crate::chain::FrameReport {
                t_s: capture_s,
                detection: found.as_ref(),
                roi,
                predicted,
                truth_center_px: [f64::NAN; 2],
            },
            est_x: std::array::from_fn(|i| est.x[i]),
            est_sigma: std::array::from_fn(|i| est.sigma(i)),
            initialized,
        });
        if let Some(r) = recording.as_mut() {
            r.writer
                .write_frame(g.t_ns, g.image.width(), g.image.height(), g.image.as_raw())?;
        }
        frames += 1;
    }

    notes.extend(cam.skipped().iter().cloned());
    let (link_stats, ts) = match &link {
        Some(l) => {
            let c = l.counters();
            let mut s = ap.stats;
            s.received = c.received.load(Ordering::Relaxed);
            s.frames_lost = c.frames_lost.load(Ordering::Relaxed);
            s.parse_errors = c.parse_errors.load(Ordering::Relaxed);
            s.read_errors = c.read_errors.load(Ordering::Relaxed);
            s.landing_targets_sent = l.landing_targets_sent;
            s.send_errors = l.send_errors;
            let best = ap.timesync.best();
            (
                Some(s),
                Some(TimesyncLine {
                    offset_ns: best.map(|b| b.offset_ns),
                    rtt_ns: best.map(|b| b.rtt_ns),
                    accepted: ap.timesync.accepted,
                    rejected: ap.timesync.rejected,
                }),
            )
        }
        None => (None, None),
    };
    let recorded = match recording {
        Some(r) => Some(r.close()?),
        None => None,
    };
    let pick = |f: fn(&StageLatency) -> f64| Percentiles::of(lines.iter().map(f));
    Ok(LiveSummary {
        summary: true,
        camera: cam.describe(),
        calibration: calib.format.name().into(),
        target_motion: opts.target_motion,
        frames,
        detections,
        landing_targets_sent: link.as_ref().map_or(0, |l| l.landing_targets_sent),
        stale_frames,
        end: end.into(),
        link: link_stats,
        timesync: ts,
        latency_ms: LatencySummary {
            capture: pick(|l| l.capture),
            detect: pick(|l| l.detect),
            estimate: pick(|l| l.estimate),
            send: pick(|l| l.send),
            total: pick(|l| l.total),
        },
        notes,
        recorded,
    })
}

/// Heartbeat (1 Hz), time-sync requests (10 Hz for the first ten, then 1 Hz) and the rate
/// requests (every 5 s until the IMU streams).
fn housekeeping(
    l: &mut Link,
    ap: &Autopilot,
    next_timesync_ns: &mut u64,
    timesyncs_sent: &mut u32,
    next_heartbeat_ns: &mut u64,
    next_request_ns: &mut u64,
) {
    let now = host_monotonic_ns();
    // A send that fails (udpin before the autopilot's first message) is retried next frame.
    if now >= *next_heartbeat_ns && l.send_heartbeat() {
        *next_heartbeat_ns = now + 1_000_000_000;
    }
    if now >= *next_timesync_ns && l.send_timesync_request(host_monotonic_ns()) {
        *timesyncs_sent += 1;
        *next_timesync_ns = now
            + if *timesyncs_sent < 10 {
                100_000_000
            } else {
                1_000_000_000
            };
    }
    if now >= *next_request_ns && ap.stats.imu == 0 && l.request_rates() {
        *next_request_ns = now + 5_000_000_000;
    }
}

/// The host time of an autopilot stamp `fc_ns` of a message received at `recv_ns`.
fn host_stamp(ap: &mut Autopilot, fc_ns: i64, recv_ns: u64) -> u64 {
    match ap.timesync.to_host_ns(fc_ns) {
        Some(t) if t.abs_diff(recv_ns) <= STAMP_TOLERANCE_NS => t,
        _ => {
            ap.stats.stamped_at_receipt += 1;
            recv_ns
        }
    }
}

/// An IMU sample of a message: `(stamp ns on the autopilot's clock, gyro rad/s, accel
/// m/s^2)`, body FRD. `SCALED_IMU` is in mG and mrad/s (common.xml); `RAW_IMU`'s units are
/// the sensor's, taken at ArduPilot's scaling, which is `SCALED_IMU`'s.
fn imu_of(msg: &MavMessage) -> Option<(i64, Vector3<f64>, Vector3<f64>)> {
    const MG: f64 = 9.80665e-3;
    match msg {
        MavMessage::HIGHRES_IMU(m) => Some((
            m.time_usec as i64 * 1000,
            Vector3::new(m.xgyro as f64, m.ygyro as f64, m.zgyro as f64),
            Vector3::new(m.xacc as f64, m.yacc as f64, m.zacc as f64),
        )),
        MavMessage::SCALED_IMU(m) => Some((
            m.time_boot_ms as i64 * 1_000_000,
            Vector3::new(m.xgyro as f64, m.ygyro as f64, m.zgyro as f64) * 1e-3,
            Vector3::new(m.xacc as f64, m.yacc as f64, m.zacc as f64) * MG,
        )),
        MavMessage::RAW_IMU(m) => Some((
            m.time_usec as i64 * 1000,
            Vector3::new(m.xgyro as f64, m.ygyro as f64, m.zgyro as f64) * 1e-3,
            Vector3::new(m.xacc as f64, m.yacc as f64, m.zacc as f64) * MG,
        )),
        _ => None,
    }
}

/// Applies every message received since the last call: IMU (with the tag's motion `ff`) and
/// range to the chain (and the recording), the rest to the autopilot state.
fn apply_link(
    l: &mut Link,
    ap: &mut Autopilot,
    chain: &mut Chain,
    clock: &RunClock,
    ff: Option<TargetFeedforward>,
    mut rec: Option<&mut SequenceWriter>,
) -> Result<(), LiveError> {
    let msgs: Vec<_> = l.drain().collect();
    for r in msgs {
        if let Some((fc_ns, gyro, accel)) = imu_of(&r.msg) {
            // HIGHRES_IMU from several IMUs: the first (id 0) only.
            if let MavMessage::HIGHRES_IMU(m) = &r.msg {
                if m.id != 0 {
                    ap.stats.ignored += 1;
                    continue;
                }
            }
            ap.stats.imu += 1;
            let t = host_stamp(ap, fc_ns, r.t_host_ns);
            if ap.last_imu_ns.is_some_and(|last| t <= last) || t < clock.epoch_ns() {
                continue;
            }
            ap.last_imu_ns = Some(t);
            let _ = chain.on_imu(clock.s(t), gyro, accel, ff);
            if let Some(w) = rec.as_deref_mut() {
                w.write_imu(&ImuRecord {
                    t_ns: t,
                    gyro_radps: gyro.into(),
                    accel_mps2: accel.into(),
                })?;
            }
            continue;
        }
        match &r.msg {
            MavMessage::HEARTBEAT(m) => {
                use mavlink::dialects::common::{MavAutopilot, MavType};
                let other = matches!(
                    m.mavtype,
                    MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
                ) || m.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID;
                if let (false, Ok(sysid)) = (other, u8::try_from(r.header.system_id)) {
                    l.autopilot_sysid = sysid;
                    ap.form = Some(
                        if m.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA {
                            AutopilotForm::Ardupilot
                        } else {
                            AutopilotForm::Px4
                        },
                    );
                }
                ap.stats.ignored += 1;
            }
            MavMessage::TIMESYNC(m) if m.tc1 != 0 => {
                if ap.timesync.on_reply(m.tc1, m.ts1, r.t_host_ns) {
                    ap.stats.timesync_replies += 1;
                }
            }
            MavMessage::ATTITUDE_QUATERNION(m) => {
                ap.stats.attitude += 1;
                let q = [m.q1 as f64, m.q2 as f64, m.q3 as f64, m.q4 as f64];
                if q.iter().all(|v| v.is_finite()) && q.iter().any(|v| *v != 0.0) {
                    ap.yaw_rad = Some(crate::frames::euler_from_quat_wxyz(q)[2]);
                }
            }
            MavMessage::LOCAL_POSITION_NED(m) => {
                ap.stats.local_position += 1;
                let p = Vector3::new(m.x as f64, m.y as f64, m.z as f64);
                if p.iter().all(|v| v.is_finite()) {
                    ap.position_ned_m = Some(p);
                }
            }
            MavMessage::DISTANCE_SENSOR(m) if m.orientation as u8 == DOWNWARD => {
                ap.stats.range += 1;
                let t = host_stamp(ap, m.time_boot_ms as i64 * 1_000_000, r.t_host_ns);
                let range_m = m.current_distance as f64 / 100.0;
                let in_range =
                    m.current_distance >= m.min_distance && m.current_distance <= m.max_distance;
                if !in_range || ap.last_alt_ns.is_some_and(|last| t <= last) || t < clock.epoch_ns()
                {
                    continue;
                }
                ap.last_alt_ns = Some(t);
                let _ = chain.on_altimeter(clock.s(t), range_m);
                if let Some(w) = rec.as_deref_mut() {
                    w.write_altimeter_record(&AltimeterRecord { t_ns: t, range_m })?;
                }
            }
            _ => ap.stats.ignored += 1,
        }
    }
    Ok(())
}
