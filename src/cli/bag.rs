//! `tagloop export SEQ --ros2 OUT` and `tagloop import BAG --out SEQ`: EuRoC sequences to
//! and from ROS 2 bags (rosbag2 folders, bare MCAP or sqlite3 files; CDR).

use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

/// The bag's topic names (defaults: the usual ROS 2 driver names).
#[derive(Args, Debug, Clone)]
pub struct TopicArgs {
    /// sensor_msgs/Image (mono8, rgb8, bgr8) or CompressedImage (png, jpeg).
    #[arg(long, default_value = "/camera/image_raw")]
    pub image_topic: String,
    /// sensor_msgs/CameraInfo (plumb_bob).
    #[arg(long, default_value = "/camera/camera_info")]
    pub camera_info_topic: String,
    /// sensor_msgs/Imu.
    #[arg(long, default_value = "/imu/data")]
    pub imu_topic: String,
    /// sensor_msgs/Range (the altimeter).
    #[arg(long, default_value = "/altimeter/range")]
    pub range_topic: String,
    /// nav_msgs/Odometry of the quadrotor (ground truth).
    #[arg(long, default_value = "/ground_truth/odom")]
    pub truth_topic: String,
    /// nav_msgs/Odometry of the ground robot (pose = the tag centre; twist = speed, yaw rate).
    #[arg(long, default_value = "/target/odom")]
    pub target_topic: String,
}

#[cfg(feature = "mcap")]
impl TopicArgs {
    pub fn topics(&self) -> tagloop::rosbag::Topics {
        tagloop::rosbag::Topics {
            image: self.image_topic.clone(),
            camera_info: self.camera_info_topic.clone(),
            imu: self.imu_topic.clone(),
            range: self.range_topic.clone(),
            truth: self.truth_topic.clone(),
            target: self.target_topic.clone(),
        }
    }
}

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// Sequence directory (EuRoC layout).
    pub seq: PathBuf,
    /// Write a ROS 2 bag here: a rosbag2 folder (metadata.yaml + MCAP storage, as `ros2 bag
    /// record` writes it), or one bare MCAP file if the path ends in `.mcap`.
    #[arg(long, value_name = "OUT")]
    pub ros2: PathBuf,
    /// Message definitions and metadata version: humble (Range without `variance`, metadata
    /// version 5) or jazzy (version 8).
    #[arg(long, default_value = "jazzy", value_parser = ["humble", "jazzy"])]
    pub distro: String,
    /// Image message: mono8, rgb8, bgr8 (sensor_msgs/Image) or png, jpeg (CompressedImage).
    #[arg(long, default_value = "mono8")]
    pub image_encoding: String,
    #[command(flatten)]
    pub topics: TopicArgs,
    /// Overwrite an existing output file.
    #[arg(long)]
    pub force: bool,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct ImportArgs {
    /// ROS 2 bag: a rosbag2 folder (metadata.yaml; split bags read in order), or a bare MCAP
    /// or sqlite3 (.db3) file; told by content.
    pub bag: PathBuf,
    /// New sequence directory (must not exist or be empty).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub topics: TopicArgs,
    #[command(flatten)]
    pub tag: TagArgs,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    pub json: bool,
}

/// Tag geometry for bags without tagloop's metadata record.
#[derive(Args, Debug, Clone)]
pub struct TagArgs {
    /// Id of the tracked tag (default: the bag's tagloop metadata).
    #[arg(long)]
    pub tag_id: Option<u32>,
    /// Tag edge (black border), m.
    #[arg(long)]
    pub tag_size: Option<f64>,
    /// Tag plane height above the ground, m.
    #[arg(long)]
    pub plate_height: Option<f64>,
}

#[cfg(not(feature = "mcap"))]
pub fn run_export(_: ExportArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`export` needs tagloop built with the `mcap` feature")
}

#[cfg(not(feature = "mcap"))]
pub fn run_import(_: ImportArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`import` needs tagloop built with the `mcap` feature")
}

#[cfg(feature = "mcap")]
pub fn run_export(a: ExportArgs) -> anyhow::Result<ExitCode> {
    use anyhow::Context;
    use tagloop::rosbag::export::{export, ExportOptions};
    let enc = a
        .image_encoding
        .parse()
        .map_err(|e: String| anyhow::anyhow!("--image-encoding: {e}"))?;
    tagloop::rosbag::export::check_output(&a.ros2, a.force)?;
    let seq = tagloop::dataset::Sequence::open(&a.seq)
        .with_context(|| format!("opening {}", a.seq.display()))?;
    let opts = ExportOptions {
        topics: a.topics.topics(),
        image_encoding: enc,
        force: a.force,
        distro: a
            .distro
            .parse()
            .map_err(|e: String| anyhow::anyhow!("--distro: {e}"))?,
    };
    opts.topics.check().map_err(|e| anyhow::anyhow!("{e}"))?;
    let s = export(&seq, &a.ros2, &opts)?;
    if a.json {
        let mut v = serde_json::to_value(&s)?;
        v["out"] = a.ros2.display().to_string().into();
        println!("{v}");
    } else {
        let layout = match s.layout {
            tagloop::rosbag::export::Layout::Rosbag2Folder => "rosbag2 folder",
            tagloop::rosbag::export::Layout::McapFile => "MCAP file",
        };
        println!("wrote {} ({layout}, {}):", a.ros2.display(), s.distro);
        for (t, n) in &s.messages {
            println!("  {t:<24} {n} messages");
        }
        for p in &s.problems {
            println!("  problem: {p}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(feature = "mcap")]
pub fn import_options(topics: &TopicArgs, tag: &TagArgs) -> tagloop::rosbag::import::ImportOptions {
    tagloop::rosbag::import::ImportOptions {
        topics: topics.topics(),
        tag_id: tag.tag_id,
        tag_size_m: tag.tag_size,
        plate_height_m: tag.plate_height,
    }
}

#[cfg(feature = "mcap")]
pub fn print_import_notes(s: &tagloop::rosbag::import::ImportSummary) {
    println!("  camera mount: {}", s.camera_mount);
    for u in &s.unknown_topics {
        println!(
            "  ignored topic {} ({}, {} messages)",
            u.topic, u.schema, u.messages
        );
    }
}

#[cfg(feature = "mcap")]
pub fn run_import(a: ImportArgs) -> anyhow::Result<ExitCode> {
    let s = tagloop::rosbag::import::import(&a.bag, &a.out, &import_options(&a.topics, &a.tag))?;
    if a.json {
        let mut v = serde_json::to_value(&s)?;
        v["out"] = a.out.display().to_string().into();
        println!("{v}");
    } else {
        let w = &s.written;
        println!(
            "imported {} into {}: {} frames, {} IMU, {} altimeter, {} ground truth, {} target",
            a.bag.display(),
            a.out.display(),
            w.frames,
            w.imu,
            w.altimeter,
            w.ground_truth,
            w.target
        );
        print_import_notes(&s);
        for p in &s.problems {
            println!("  problem: {p}");
        }
    }
    Ok(ExitCode::SUCCESS)
}
