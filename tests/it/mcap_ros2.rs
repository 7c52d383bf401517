//! MCAP output and ROS 2 bags: the EuRoC -> bag -> eval round trip, a bag in ROS frames
//! (IMU in its own FLU frame, camera behind a `/tf_static` chain, PNG images, out-of-order
//! messages, an unknown topic) against its EuRoC twin, a damaged chunk, `sim --mcap`, and the
//! independent PyPI reader (skipped with a message when `.venv` is missing, a failure under
//! `CI=true`).
#![cfg(feature = "mcap")]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tagloop::dataset::eval::{evaluate, EvalOptions, EvalReport, NoEvalObserver};
use tagloop::dataset::Sequence;
use tagloop::rosbag::export::{export, ExportOptions, ImageEncoding};
use tagloop::rosbag::import::{evaluate_bag, import, ImportOptions};
use tagloop::rosbag::{msgs, read::scan};

fn sample_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/sample")
}

/// A bag written by someone else has no tagloop metadata: the geometry comes from flags.
fn flags() -> ImportOptions {
    let m = Sequence::open(sample_dir()).unwrap().meta.unwrap();
    ImportOptions {
        tag_id: Some(m.tag_id),
        tag_size_m: Some(m.tag_size_m),
        plate_height_m: Some(m.plate_height_m),
        ..Default::default()
    }
}

fn euroc_report() -> EvalReport {
    let seq = Sequence::open(sample_dir()).unwrap();
    evaluate(&seq, &EvalOptions::default()).unwrap().report
}

fn export_sample(dir: &Path, enc: ImageEncoding) -> PathBuf {
    let seq = Sequence::open(sample_dir()).unwrap();
    let out = dir.join("sample.mcap");
    let opts = ExportOptions {
        image_encoding: enc,
        ..Default::default()
    };
    export(&seq, &out, &opts).unwrap();
    out
}

/// Position metrics agree to 1e-6 m. Not bit-exact: sensor_msgs/Range carries the altimeter
/// as float32 (rounding ~2e-7 m at 3 m) and Odometry has no acceleration, so the target's
/// feedforward acceleration is the speed's finite difference; measured: 3e-8 m.
fn assert_same_metrics(a: &EvalReport, b: &EvalReport) {
    assert_eq!(a.frames, b.frames);
    assert_eq!(a.frames_read, b.frames_read);
    assert_eq!(a.detections, b.detections);
    for (name, x, y) in [
        ("pos_rmse_m", a.pos_rmse_m, b.pos_rmse_m),
        ("pos_rmse_xy_m", a.pos_rmse_xy_m, b.pos_rmse_xy_m),
        ("pos_rmse_z_m", a.pos_rmse_z_m, b.pos_rmse_z_m),
    ] {
        let (x, y) = (x.unwrap(), y.unwrap());
        assert!((x - y).abs() < 1e-6, "{name}: EuRoC {x} vs bag {y}");
    }
    let (x, y) = (a.att_rmse_rad.unwrap(), b.att_rmse_rad.unwrap());
    assert!((x - y).abs() < 1e-6, "att_rmse_rad: {x} vs {y}");
}

#[test]
fn euroc_to_bag_to_eval_matches_eval_on_the_folder() {
    let dir = tempfile::tempdir().unwrap();
    let bag = export_sample(dir.path(), ImageEncoding::Mono8);
    // The same parameters on both sides: a bag carries the IMU's noise densities but not
    // its bias random walks, which the sample's sensor.yaml states (0).
    let same = crate::support::dataset::same_filter();
    let (res, summary) =
        evaluate_bag(&bag, &ImportOptions::default(), &same, &mut NoEvalObserver).unwrap();
    let seq = Sequence::open(sample_dir()).unwrap();
    assert_same_metrics(&evaluate(&seq, &same).unwrap().report, &res.report);
    let euroc = euroc_report();
    let (res, _) = evaluate_bag(
        &bag,
        &ImportOptions::default(),
        &EvalOptions::default(),
        &mut NoEvalObserver,
    )
    .unwrap();
    // The IMU densities travel as the messages' covariances (density^2 times the stated
    // 120 Hz) and come back as densities with the stamps' median rate: the sample's stamps
    // are whole milliseconds (8 and 9 ms steps), a median of 125 Hz, so sqrt(125 / 120) =
    // 2.1 % apart; 3 % bounds that, a unit error (a factor of 120) is far outside.
    use tagloop::dataset::eval::NoiseSource;
    assert_eq!(euroc.noise_source.imu, NoiseSource::Recording);
    assert_eq!(res.report.noise_source.imu, NoiseSource::Recording);
    let (a, b) = (euroc.noise.imu, res.report.noise.imu);
    for (x, y) in [
        (a.gyroscope_noise_density, b.gyroscope_noise_density),
        (a.accelerometer_noise_density, b.accelerometer_noise_density),
    ] {
        assert!((x - y).abs() <= 0.03 * x, "EuRoC {x} vs bag {y}");
    }
    // The sample's truth has no bias (all zero), nor has a bag: the same 9 states are scored.
    assert_eq!((euroc.nees_dof, res.report.nees_dof), (9, 9));
    assert!(
        summary.camera_mount.starts_with("tf_static"),
        "{}",
        summary.camera_mount
    );
    assert!(
        summary.unknown_topics.is_empty(),
        "{:?}",
        summary.unknown_topics
    );
    // tags.csv has no ROS message: the pixel error cannot be computed from a bag.
    assert!(euroc.pixel_rms_px.is_some() && res.report.pixel_rms_px.is_none());
    // Import keeps every stream (the sample: 105 frames, 420 IMU, 70 altimeter samples).
    let seq = Sequence::open(sample_dir()).unwrap();
    assert_eq!(summary.written.frames as usize, seq.frames.len());
    assert_eq!(summary.written.imu as usize, seq.imu.len());
    assert_eq!(
        summary.written.altimeter as usize,
        seq.altimeter.as_ref().unwrap().len()
    );
    // Exporting onto an existing file needs --force.
    let e = export(&seq, &bag, &ExportOptions::default()).unwrap_err();
    assert!(e.to_string().contains("--force"), "{e}");
}

/// Writes `msgs` (topic, type, log time, CDR) as a ROS 2 bag in the given order.
fn write_bag(path: &Path, msgs_in: &[(String, String, u64, Vec<u8>)], chunk_size: Option<u64>) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .chunk_size(chunk_size)
        .create(f)
        .unwrap();
    let mut channels: BTreeMap<String, u16> = BTreeMap::new();
    for (topic, ty, t, data) in msgs_in {
        let c = match channels.get(topic) {
            Some(&c) => c,
            None => {
                let def = msgs::definition(ty).unwrap_or_default();
                let s = w.add_schema(ty, "ros2msg", def.as_bytes()).unwrap();
                let c = w.add_channel(s, topic, "cdr", &BTreeMap::new()).unwrap();
                channels.insert(topic.clone(), c);
                c
            }
        };
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: c,
                sequence: 0,
                log_time: *t,
                publish_time: *t,
            },
            data,
        )
        .unwrap();
    }
    w.finish().unwrap();
}

fn read_all(path: &Path) -> Vec<(String, String, u64, Vec<u8>)> {
    let buf = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let s = scan(&buf, "bag", |m| {
        out.push((
            m.channel.topic.clone(),
            m.channel.schema_name.clone(),
            m.log_time_ns,
            m.data.to_vec(),
        ))
    });
    assert!(s.problems.is_empty(), "{:?}", s.problems);
    out
}

fn quat_z(angle: f64) -> [f64; 4] {
    // [x, y, z, w] of a rotation about z.
    [0.0, 0.0, (angle / 2.0).sin(), (angle / 2.0).cos()]
}

#[test]
fn bag_in_ros_frames_evaluates_like_its_euroc_twin() {
    let dir = tempfile::tempdir().unwrap();
    let plain = export_sample(dir.path(), ImageEncoding::Mono8);
    let a = std::f64::consts::FRAC_PI_2;
    let mut out = Vec::new();
    for (topic, ty, t, data) in read_all(&plain) {
        match topic.as_str() {
            "/imu/data" => {
                // The IMU in its own FLU frame, turned 90 deg about z from base_link:
                // p_base = Rz(90) p_imu, so p_imu = Rz(-90) p_base = (y, -x, z).
                let mut m = msgs::Imu::decode(&data).unwrap();
                m.header.frame_id = "imu_link".into();
                let r = |v: [f64; 3]| [v[1], -v[0], v[2]];
                m.angular_velocity = r(m.angular_velocity);
                m.linear_acceleration = r(m.linear_acceleration);
                out.push((topic, ty, t, m.encode()));
            }
            "/tf_static" => {
                // base_link -> camera_link (the translation, and a yaw of 90 deg) ->
                // camera_optical_frame (the rest of the rotation), plus the IMU's frame.
                let m = msgs::TfMessage::decode(&data).unwrap();
                let cam = m
                    .transforms
                    .iter()
                    .find(|t| t.child_frame_id == "camera_optical_frame")
                    .unwrap()
                    .clone();
                let [x, y, z, w] = cam.rotation_xyzw;
                let r_bc = tagloop::frames::matrix_from_quat_wxyz([w, x, y, z]);
                let r1 = tagloop::frames::matrix_from_quat_wxyz([
                    (a / 2.0).cos(),
                    0.0,
                    0.0,
                    (a / 2.0).sin(),
                ]);
                let q2 = tagloop::frames::quat_wxyz_from_matrix(&(r1.transpose() * r_bc));
                let mut link = cam.clone();
                link.child_frame_id = "camera_link".into();
                link.rotation_xyzw = quat_z(a);
                let mut optical = cam.clone();
                optical.header.frame_id = "camera_link".into();
                optical.translation = [0.0; 3];
                optical.rotation_xyzw = [q2[1], q2[2], q2[3], q2[0]];
                let mut imu = cam.clone();
                imu.child_frame_id = "imu_link".into();
                imu.translation = [0.0, 0.0, 0.02];
                imu.rotation_xyzw = quat_z(a);
                let tf = msgs::TfMessage {
                    transforms: vec![optical, imu, link],
                };
                out.push((topic, ty, t, tf.encode()));
            }
            "/camera/image_raw" => {
                let m = msgs::Image::decode(&data).unwrap();
                let img = image::GrayImage::from_raw(m.width, m.height, m.data).unwrap();
                let enc =
                    tagloop::rosbag::export::image_message(&img, m.header, ImageEncoding::Png)
                        .unwrap();
                out.push((topic, msgs::COMPRESSED_IMAGE.to_string(), t, enc));
            }
            _ => out.push((topic, ty, t, data)),
        }
    }
    // Not in file order: the tf_static at the end, and blocks of 7 messages reversed.
    let tf_pos = out.iter().position(|m| m.0 == "/tf_static").unwrap();
    let tf = out.remove(tf_pos);
    for block in out.chunks_mut(7) {
        block.reverse();
    }
    out.push(tf);
    out.insert(
        3,
        (
            "/diagnostics".into(),
            "diagnostic_msgs/msg/DiagnosticArray".into(),
            5,
            vec![0, 1, 0, 0],
        ),
    );
    let bag = dir.path().join("ros_frames.mcap");
    write_bag(&bag, &out, None);

    // The same filter on both sides: the bag's IMU covariances come back as densities at the
    // stamps' median rate, 2.1 % from the sample's sensor.yaml (see the export round trip).
    let same = crate::support::dataset::same_filter();
    let (res, summary) = evaluate_bag(&bag, &flags(), &same, &mut NoEvalObserver).unwrap();
    let seq = Sequence::open(sample_dir()).unwrap();
    assert_same_metrics(&evaluate(&seq, &same).unwrap().report, &res.report);
    assert_eq!(
        summary.camera_mount,
        "tf_static base_link <- camera_optical_frame"
    );
    assert_eq!(summary.unknown_topics.len(), 1);
    assert_eq!(summary.unknown_topics[0].topic, "/diagnostics");
    assert!(
        summary
            .problems
            .iter()
            .any(|p| p.file == "/imu/data" && p.reason.contains("sorted")),
        "{:?}",
        summary.problems
    );
}

#[test]
fn damaged_chunk_is_named_and_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let plain = export_sample(dir.path(), ImageEncoding::Mono8);
    let all = read_all(&plain);
    let bag = dir.path().join("small_chunks.mcap");
    // Small chunks: one frame per chunk or so.
    write_bag(&bag, &all, Some(64 * 1024));
    let mut buf = std::fs::read(&bag).unwrap();
    let summary = mcap::Summary::read(&buf).unwrap().unwrap();
    assert!(summary.chunk_indexes.len() > 10);
    let c = &summary.chunk_indexes[summary.chunk_indexes.len() / 2];
    // Flip bytes inside the chunk's payload (past its header): the CRC no longer matches.
    let mid = (c.chunk_start_offset + c.chunk_length - 200) as usize;
    for b in &mut buf[mid..mid + 16] {
        *b ^= 0x5a;
    }
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &buf).unwrap();
    let seq_dir = dir.path().join("seq");
    let s = import(&damaged, &seq_dir, &flags()).unwrap();
    assert_eq!(s.chunks_skipped, 1, "{:?}", s.problems);
    assert!(
        s.problems
            .iter()
            .any(|p| p.reason.contains("chunk") && p.reason.contains("skipped")),
        "{:?}",
        s.problems
    );
    let n = Sequence::open(sample_dir()).unwrap().frames.len() as u64;
    assert!(
        s.written.frames < n && s.written.frames > n / 2,
        "{}",
        s.written.frames
    );
    // The imported sequence is a valid EuRoC sequence the reader accepts.
    let seq = Sequence::open(&seq_dir).unwrap();
    assert_eq!(seq.frames.len() as u64, s.written.frames);
    // A truncated file: read up to where it stops.
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &buf[..buf.len() / 2]).unwrap();
    let s = import(&cut, &dir.path().join("seq_cut"), &flags()).unwrap();
    assert!(s.written.frames > 0 && s.written.frames < n);
    // Not an MCAP file at all: an error naming it.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not a bag").unwrap();
    let e = import(
        &junk,
        &dir.path().join("seq_junk"),
        &ImportOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("junk.mcap"), "{e}");
}

#[test]
fn unsupported_image_encoding_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let plain = export_sample(dir.path(), ImageEncoding::Mono8);
    let mut all = read_all(&plain);
    for m in all.iter_mut().filter(|m| m.0 == "/camera/image_raw") {
        let mut img = msgs::Image::decode(&m.3).unwrap();
        img.encoding = "yuv422".into();
        m.3 = img.encode();
    }
    let bag = dir.path().join("yuv.mcap");
    write_bag(&bag, &all, None);
    let e = import(&bag, &dir.path().join("seq"), &flags()).unwrap_err();
    assert!(e.to_string().contains("`yuv422` is not supported"), "{e}");
    // Without the metadata record and without flags, the missing geometry is named.
    let e = import(&bag, &dir.path().join("seq2"), &ImportOptions::default()).unwrap_err();
    assert!(e.to_string().contains("--tag-size"), "{e}");
    // rgb8 and bgr8 frames give back the gray image.
    for enc in [ImageEncoding::Rgb8, ImageEncoding::Bgr8] {
        let d = tempfile::tempdir().unwrap();
        let bag = export_sample(d.path(), enc);
        let s = import(&bag, &d.path().join("seq"), &ImportOptions::default()).unwrap();
        let a = Sequence::open(d.path().join("seq")).unwrap();
        let b = Sequence::open(sample_dir()).unwrap();
        assert_eq!(s.written.frames as usize, b.frames.len());
        assert_eq!(a.decode(7).unwrap(), b.decode(7).unwrap(), "{enc:?}");
    }
}

fn short_scenario() -> tagloop::sim::Scenario {
    let mut s = tagloop::sim::Scenario::resolve("circle").unwrap();
    s.duration_s = 1.0;
    s.settle_s = 0.5;
    s.camera.resolution = Some([320, 240]);
    s
}

/// A short sim written as `sim --mcap` writes it (the detector's view at 10 Hz, zstd
/// chunks), with a full frame every 0.25 s (4 in the run: the first one acquires, the others
/// are windows).
fn sim_mcap(path: &Path) -> tagloop::sim::SimResult {
    use tagloop::sim::{Models, Sim, SimOptions};
    use tagloop::viz::{FrameMode, FrameOptions};
    let s = short_scenario();
    let models = Models::for_scenario(&s).unwrap();
    let run =
        tagloop::viz::McapRun::create_with(path, false, FrameMode::Detector.compression()).unwrap();
    let sim = Sim::new(s, models, SimOptions::default()).unwrap();
    let frames = FrameOptions {
        mode: FrameMode::Detector,
        full_every_s: Some(0.25),
        image_rate_hz: Some(10.0),
    };
    let mut obs = tagloop::viz::SimMcap::with_frames(run, frames).unwrap();
    let res = sim.run_observed(&mut obs).unwrap();
    obs.finish().unwrap();
    res
}

#[test]
fn sim_mcap_is_complete_and_does_not_change_the_run() {
    use tagloop::viz::sim::Cadence;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("run.mcap");
    let observed = sim_mcap(&p);
    let plain = tagloop::sim::run(short_scenario(), Default::default()).unwrap();
    // Bit for bit (Debug prints the shortest round-trip form; NaN rows compare too).
    assert!(
        format!("{:?}", observed.log) == format!("{:?}", plain.log),
        "an observed run differs from an unobserved one"
    );
    let buf = std::fs::read(&p).unwrap();
    let mut counts: BTreeMap<String, (String, usize)> = BTreeMap::new();
    let mut last: BTreeMap<String, u64> = BTreeMap::new();
    let mut overlay_stamps = Vec::new();
    let s = scan(&buf, "run.mcap", |m| {
        let e = counts
            .entry(m.channel.topic.clone())
            .or_insert((m.channel.schema_name.clone(), 0));
        e.1 += 1;
        if m.channel.topic == "/camera/detections" {
            overlay_stamps.push(m.log_time_ns);
        }
        let l = last.entry(m.channel.topic.clone()).or_insert(0);
        assert!(m.log_time_ns >= *l, "{} goes back in time", m.channel.topic);
        *l = m.log_time_ns;
    });
    assert!(s.problems.is_empty(), "{:?}", s.problems);
    assert!(s
        .metadata
        .iter()
        .any(|(n, m)| n == "tagloop" && m.contains_key("seed")));
    let n = |t: &str| counts.get(t).map(|c| c.1).unwrap_or(0);
    let frames = plain.metrics.frames as usize;
    assert_eq!(n("/camera/detections"), frames);
    assert_eq!(n("/camera/image/detections"), frames);
    // Images at 10 Hz of the 30 Hz frames, and at each full frame's stamp.
    let (mut image, mut full) = (Cadence::rate(Some(10.0)), Cadence::every(Some(0.25)));
    let want = overlay_stamps
        .iter()
        .filter(|&&t| {
            let t_s = t as f64 * 1e-9;
            let i = image.due(t_s);
            full.due(t_s) || i
        })
        .count();
    assert!(want > frames / 3 && want < frames / 2, "{want} of {frames}");
    assert_eq!(n("/camera/image"), want);
    assert_eq!(n("/camera/calibration"), 1);
    assert_eq!(n("/camera/image_full"), 4);
    for t in [
        "/tf",
        "/estimate/state",
        "/truth/state",
        "/control/command",
        "/nis",
        "/series/estimate/state",
        "/series/truth/state",
        "/series/control/command",
        "/series/nis",
    ] {
        assert_eq!(n(t), plain.log.len(), "{t}");
    }
    assert_eq!(counts["/series/nis"].0, "sensor_msgs/msg/JointState");
    // One series topic per JSON topic, none per field.
    assert_eq!(
        counts.keys().filter(|t| t.starts_with("/series/")).count(),
        4
    );
    assert_eq!(counts["/camera/image"].0, "foxglove.RawImage");
    assert_eq!(counts["/tf"].0, "foxglove.FrameTransforms");
    assert_eq!(counts["/camera/detections"].0, "foxglove.ImageAnnotations");
    // No overwrite without force.
    assert!(tagloop::viz::McapRun::create(&p, false).is_err());
}

/// The PyPI `mcap` readers (protobuf and ROS 2 decoders) on a sim run and an exported bag.
#[test]
fn independent_python_reader_accepts_the_files() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // Skipped with a message on a machine without the `.venv`; a failure under `CI=true`.
    let Some(py) = crate::support::checkers::venv_python(&[]) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run.mcap");
    sim_mcap(&run);
    let bag = export_sample(dir.path(), ImageEncoding::Mono8);
    for (kind, file) in [("run", &run), ("ros2", &bag)] {
        let out = std::process::Command::new(&py)
            .arg(root.join("tests/mcap_check.py"))
            .arg(kind)
            .arg(file)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{kind}: {stdout}\n{stderr}");
        let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        println!("{kind}: {v}");
        if kind == "ros2" {
            assert_eq!(v["topics"]["/imu/data"], 420);
            assert_eq!(v["topics"]["/camera/image_raw"], 105);
        } else {
            // 1 s of 30 Hz frames: images at 10 Hz and at the full frames (0.25 s apart),
            // the overlay of all 30.
            let images = v["frames"].as_u64().unwrap();
            assert!((10..=14).contains(&images), "{v}");
            assert_eq!(v["topics"]["/camera/detections"], 30, "{v}");
            // A JointState series per JSON topic (checked value by value against it).
            assert_eq!(v["series"], 4, "{v}");
            // The detector's view checked against the full frames: the acquisition's whole
            // frame and the tracking windows.
            assert_eq!(v["mode"], "detector");
            assert_eq!(v["views_checked"]["whole"], 1, "{v}");
            assert_eq!(v["views_checked"]["window"], 3, "{v}");
        }
    }
}

/// A recording with bias truth (the gyro-bias scenario) scores 15 of the shipped filter's 17
/// states from its folder (no recording carries the IMU's scale factors); through a bag,
/// which has no bias truth either, the NEES covers the 9 navigation states, says which it
/// left out and why, and its NEES per dof is the folder's.
#[test]
fn bag_without_bias_truth_scores_the_states_it_has() {
    let dir = tempfile::tempdir().unwrap();
    let seq_dir = dir.path().join("seq");
    let mut s = tagloop::sim::Scenario::resolve("gyro-bias").unwrap();
    s.duration_s = 3.0;
    s.camera.resolution = Some([320, 240]);
    tagloop::dataset::record::record(s, &seq_dir, &Default::default()).unwrap();
    let seq = Sequence::open(&seq_dir).unwrap();
    let folder = evaluate(&seq, &EvalOptions::default()).unwrap().report;
    let bag = dir.path().join("b.mcap");
    export(&seq, &bag, &ExportOptions::default()).unwrap();
    let (res, _) = evaluate_bag(
        &bag,
        &ImportOptions::default(),
        &EvalOptions::default(),
        &mut NoEvalObserver,
    )
    .unwrap();
    let b = &res.report;
    assert_eq!(folder.nees_dof, 15, "{folder:?}");
    let left: Vec<&str> = folder.nees_left_out.keys().map(|k| k.as_str()).collect();
    assert_eq!(left, ["s_az", "s_gz"], "{:?}", folder.nees_left_out);
    assert!(folder.nees_left_out["s_gz"].contains("no scale-factor truth"));
    assert_eq!(b.nees_dof, 9);
    assert_eq!(b.nees_states.len(), 9);
    assert_eq!(b.nees_left_out.len(), 8, "{:?}", b.nees_left_out);
    assert!(b.nees_left_out["b_gz"].contains("no bias truth"));
    assert!(b.nees_left_out["s_az"].contains("no scale-factor truth"));
    // The same consistency per dof as the folder's: compared against zero biases the bag's
    // mean was hundreds of times the folder's; over the states with a truth the two NEES per
    // dof agree within 50 % (the 9 states are a subset of the 15, with their marginal
    // covariance).
    let per_dof = |r: &EvalReport| r.nees_mean.unwrap() / r.nees_dof as f64;
    let ratio = per_dof(b) / per_dof(&folder);
    assert!(
        (1.0 / 1.5..=1.5).contains(&ratio),
        "bag NEES {:?} (9 dof) vs folder {:?} (15 dof)",
        b.nees_mean,
        folder.nees_mean
    );
    assert!(b.nees_bounds.unwrap()[1] < folder.nees_bounds.unwrap()[1]);
}
