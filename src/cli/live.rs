//! `tagloop live`: a real camera in, `LANDING_TARGET` out to the autopilot over MAVLink.

use anyhow::Context;
use clap::Args;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use tagloop::live::{LiveOptions, LiveSummary, Percentiles};

#[derive(Args, Debug)]
#[command(after_help = "Sources (--camera):
  /dev/videoN        a V4L2 device (OpenCV videoio; driver timestamps when on CLOCK_MONOTONIC,
                     reopened up to 10 times, 0.5 s apart, when it stops delivering)
  FILE               a video file OpenCV decodes (released at its frame times, or --rate)
  gst:PIPELINE       a GStreamer pipeline ending in appsink (host clock at grab)
  DIR                a directory of images (.png, .jpg, .pgm), in timestamp order when every
                     name is a number (EuRoC's <t_ns>.png), else by name, released at --rate

MAVLink (--mavlink), MAVLink 2, common message set:
  udpin:HOST:PORT    listen for the autopilot (answers go to the last sender)
  udpout:HOST:PORT   send to the autopilot
  tcpin:HOST:PORT    wait for the autopilot to connect
  tcpout:HOST:PORT   connect to the autopilot
  serial:DEV:BAUD    a serial port, e.g. serial:/dev/ttyAMA0:921600
Received: HIGHRES_IMU (or SCALED_IMU / RAW_IMU), ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
DISTANCE_SENSOR (downward), TIMESYNC replies. Sent: HEARTBEAT, TIMESYNC requests,
MAV_CMD_SET_MESSAGE_INTERVAL, and one LANDING_TARGET per frame with the tag detected.
See docs/live.md for PX4 and ArduPilot set-up.")]
pub struct LiveArgs {
    /// Camera: /dev/videoN, a video file, gst:PIPELINE, or an image directory (see below).
    #[arg(long, value_name = "SRC")]
    pub camera: String,
    /// Calibration: EuRoC sensor.yaml, Kalibr camchain.yaml, ROS camera_info YAML or OpenCV
    /// FileStorage YAML; its size must match the frames.
    #[arg(long, value_name = "FILE")]
    pub calib: PathBuf,
    /// Release rate of image directories (default 30) and video files (default: the file's
    /// frame times), Hz, in [0.1, 1000].
    #[arg(long, value_name = "HZ")]
    pub rate: Option<f64>,
    /// Stop after N frames (default: until the camera ends or SIGINT / SIGTERM).
    #[arg(long, value_name = "N")]
    pub frames: Option<u64>,
    /// The autopilot's MAVLink address (see below). Without it the run detects and
    /// estimates from the camera alone (a camera-only latency benchmark).
    #[arg(long, value_name = "ADDR")]
    pub mavlink: Option<String>,
    /// apriltag | opencv.
    #[arg(long, value_enum, default_value_t = tagloop::detect::DetectorKind::Apriltag)]
    pub detector: tagloop::detect::DetectorKind,
    /// AprilTag family (default models/target.toml's).
    #[arg(long)]
    pub tag_family: Option<String>,
    /// Id of the tracked tag (default models/target.toml's).
    #[arg(long)]
    pub tag_id: Option<u32>,
    /// Tag edge (black border), m, in [0.005, 10] (default models/target.toml's).
    #[arg(long)]
    pub tag_size: Option<f64>,
    /// Height of the tag plane above the ground the range finder sees, m, in [0, 10]
    /// (default models/target.toml's).
    #[arg(long)]
    pub plate_height: Option<f64>,
    /// Estimator parameters (default the shipped models/estimator.toml).
    #[arg(long, value_name = "FILE")]
    pub estimator: Option<PathBuf>,
    /// Search the full frame every time instead of the EKF's predicted region first.
    #[arg(long)]
    pub no_roi: bool,
    /// Write the run as a EuRoC sequence (frames, the autopilot's IMU, the range finder)
    /// that `tagloop eval` reads; DIR must not exist. Written under a hidden name and
    /// renamed into place when the run ends (also on SIGINT / SIGTERM).
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// The LANDING_TARGET form: px4 (absolute position in MAV_FRAME_LOCAL_NED) or ardupilot
    /// (position relative to the vehicle in MAV_FRAME_BODY_FRD); default from the
    /// autopilot's HEARTBEAT.
    #[arg(long, value_enum)]
    pub autopilot: Option<tagloop::live::landing_target::AutopilotForm>,
    /// The tag's motion: moving (unknown, a ground robot) or stationary (a pad on the
    /// ground, a parked robot: the filter then holds the tilt, and the horizontal position,
    /// far tighter).
    #[arg(long, value_enum, default_value = "moving")]
    pub target_motion: tagloop::live::TargetMotion,
    /// Also write the run as one MCAP file as `sim --mcap` writes it (opens in Foxglove and
    /// Rerun): frames in full on /camera/image (at --mcap-image-rate) with
    /// /camera/calibration, the detections of every frame
    /// on /camera/detections, /estimate/state, /landing_target and /latency, each stamped
    /// with its frame's capture time (host CLOCK_MONOTONIC). Written under a hidden name and
    /// renamed into place when the run ends (also on SIGINT / SIGTERM).
    #[arg(long, value_name = "FILE.mcap")]
    pub mcap: Option<PathBuf>,
    /// Rate of the frames on --mcap's `/camera/image`, Hz of capture time, in [0.001, 1000]
    /// (default 10; at or above the camera's rate: every frame).
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    pub mcap_image_rate: Option<f64>,
    /// Overwrite an existing --mcap file.
    #[arg(long)]
    pub force: bool,
    /// One JSON object per frame (detection, estimate, LANDING_TARGET, latency per stage),
    /// then a summary object with `"summary": true`.
    #[arg(long)]
    pub json: bool,
}

fn pct(p: &Option<Percentiles>) -> String {
    match p {
        Some(p) => format!("{:>8.2} {:>8.2} {:>8.2}", p.p50, p.p99, p.max),
        None => format!("{:>8} {:>8} {:>8}", "n/a", "n/a", "n/a"),
    }
}

fn print_human(s: &LiveSummary) {
    println!("camera: {}", s.camera);
    println!("calibration: {}", s.calibration);
    println!(
        "frames {}  detections {}  LANDING_TARGET sent {}  stale {}  end: {}",
        s.frames, s.detections, s.landing_targets_sent, s.stale_frames, s.end
    );
    if let Some(l) = &s.link {
        println!(
            "link: received {} (imu {}, attitude {}, local position {}, range {}), frames lost \
             {}, parse errors {}, ignored {}, stamped at receipt {}",
            l.received,
            l.imu,
            l.attitude,
            l.local_position,
            l.range,
            l.frames_lost,
            l.parse_errors,
            l.ignored,
            l.stamped_at_receipt
        );
    }
    if let Some(t) = &s.timesync {
        match (t.offset_ns, t.rtt_ns) {
            (Some(o), Some(r)) => println!(
                "timesync: offset {:.3} ms, round trip {:.3} ms ({} replies)",
                o as f64 * 1e-6,
                r as f64 * 1e-6,
                t.accepted
            ),
            _ => println!("timesync: no reply (time_usec on the host clock)"),
        }
    }
    println!(
        "{:<10} {:>8} {:>8} {:>8}  (ms)",
        "stage", "p50", "p99", "max"
    );
    let l = &s.latency_ms;
    for (name, p) in [
        ("capture", &l.capture),
        ("detect", &l.detect),
        ("estimate", &l.estimate),
        ("send", &l.send),
        ("total", &l.total),
    ] {
        println!("{name:<10} {}", pct(p));
    }
    for n in &s.notes {
        println!("note: {n}");
    }
    if let Some(r) = &s.recorded {
        println!("recorded: {}", r.display());
    }
}

pub fn run(a: LiveArgs) -> anyhow::Result<ExitCode> {
    let target = tagloop::params::load_embedded::<tagloop::camera::TargetParams>("target.toml")?;
    let tag_size_m = a.tag_size.unwrap_or(target.tag_size_m);
    tagloop::limits::flag_in_range("--tag-size", tag_size_m, 0.005, 10.0)?;
    let plate_height_m = a.plate_height.unwrap_or(target.plate_height_m);
    tagloop::limits::flag_in_range("--plate-height", plate_height_m, 0.0, 10.0)?;
    if let Some(n) = a.frames {
        anyhow::ensure!(n >= 1, "--frames must be at least 1");
    }
    let estimator = match &a.estimator {
        Some(p) => Some(tagloop::estimate::estimator_file::load(p).context("--estimator")?),
        None => None,
    };
    let family = a.tag_family.clone().unwrap_or_else(|| {
        serde_json::to_value(target.tag_family)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_else(|| "tag36h11".into())
    });
    let opts = LiveOptions {
        camera: a.camera.clone(),
        calib: a.calib.clone(),
        rate_hz: a.rate,
        frames: a.frames,
        mavlink: a.mavlink.clone(),
        detector: a.detector,
        tag_family: family,
        tag_id: a.tag_id.unwrap_or(target.tag_id),
        tag_size_m,
        plate_height_m,
        estimator,
        roi: !a.no_roi,
        record: a.record.clone(),
        autopilot: a.autopilot,
        target_motion: a.target_motion,
    };
    // Opened (and an existing file refused) before the camera and the link.
    let mcap_args = super::mcap::McapArgs {
        mcap: a.mcap.clone(),
        force: a.force,
    };
    let image_rate_hz = super::mcap::image_rate_hz(a.mcap_image_rate, a.mcap.is_some(), "--mcap")?;
    let mut mcap = open_mcap(&mcap_args, &opts, image_rate_hz)?;
    let stop = tagloop::interrupt::StopFlag::on_signals()
        .context("installing the SIGINT / SIGTERM handler")?;
    let json = a.json;
    let mut out = std::io::stdout().lock();
    let mut on_frame = |f: &tagloop::live::LiveFrame<'_>| {
        if json {
            if let Ok(s) = serde_json::to_string(f.line) {
                let _ = writeln!(out, "{s}");
                let _ = out.flush();
            }
        }
        write_mcap_frame(&mut mcap, f);
    };
    let summary = tagloop::live::run(&opts, &stop, &mut on_frame)?;
    // The summary below prints through its own handle.
    drop(out);
    let mcap_path = finish_mcap(mcap)?;
    if json {
        let mut v = serde_json::to_value(&summary)?;
        v["mcap"] = serde_json::to_value(&mcap_path)?;
        println!("{v}");
    } else {
        print_human(&summary);
        if let Some(p) = &mcap_path {
            println!("wrote {}", p.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(feature = "mcap")]
type LiveMcap = tagloop::viz::LiveMcap;
#[cfg(not(feature = "mcap"))]
type LiveMcap = std::convert::Infallible;

/// The `--mcap` writer with the run's configuration, if `--mcap` was given.
#[cfg(feature = "mcap")]
fn open_mcap(
    args: &super::mcap::McapArgs,
    o: &LiveOptions,
    image_rate_hz: Option<f64>,
) -> anyhow::Result<Option<LiveMcap>> {
    let Some(run) = args.open()? else {
        return Ok(None);
    };
    let meta = std::collections::BTreeMap::from([
        ("command".to_string(), "live".to_string()),
        ("camera".into(), o.camera.clone()),
        ("calib".into(), o.calib.display().to_string()),
        (
            "mavlink".into(),
            o.mavlink.clone().unwrap_or_else(|| "none".into()),
        ),
        ("detector".into(), o.detector.to_string()),
        ("tag_family".into(), o.tag_family.clone()),
        ("tag_id".into(), o.tag_id.to_string()),
        ("tag_size_m".into(), format!("{:?}", o.tag_size_m)),
        ("plate_height_m".into(), format!("{:?}", o.plate_height_m)),
        ("roi".into(), o.roi.to_string()),
        (
            "target_motion".into(),
            serde_json::to_value(o.target_motion)?
                .as_str()
                .unwrap_or_default()
                .to_string(),
        ),
    ]);
    Ok(Some(tagloop::viz::LiveMcap::new(run, meta, image_rate_hz)))
}

#[cfg(not(feature = "mcap"))]
fn open_mcap(
    args: &super::mcap::McapArgs,
    _: &LiveOptions,
    _: Option<f64>,
) -> anyhow::Result<Option<LiveMcap>> {
    args.open()
}

#[cfg(feature = "mcap")]
fn write_mcap_frame(m: &mut Option<LiveMcap>, f: &tagloop::live::LiveFrame<'_>) {
    if let Some(m) = m.as_mut() {
        m.frame(f);
    }
}

#[cfg(not(feature = "mcap"))]
fn write_mcap_frame(_: &mut Option<LiveMcap>, _: &tagloop::live::LiveFrame<'_>) {}

#[cfg(feature = "mcap")]
fn finish_mcap(m: Option<LiveMcap>) -> anyhow::Result<Option<PathBuf>> {
    Ok(m.map(LiveMcap::finish).transpose()?)
}

#[cfg(not(feature = "mcap"))]
fn finish_mcap(m: Option<LiveMcap>) -> anyhow::Result<Option<PathBuf>> {
    Ok(m.map(|n| match n {}))
}
