//! `tagloop live` against a fake flight controller written with PyPI `pymavlink`
//! (`tests/fake_fc.py`) on 127.0.0.1: the camera is an image directory that `tagloop record`
//! rendered from a hover's truth, and the fake autopilot streams the same truth's IMU,
//! attitude, local position and range finder. Checked: `LANDING_TARGET` answers per frame,
//! its angles and local position against the truth, `time_usec` monotonic and on the fake
//! autopilot's clock, the rate requests, and the faults (corrupt frames, a silent link,
//! SIGINT with `--record`, the camera ending, a calibration of another size), and the run's
//! `--mcap` file read back with PyPI `mcap`.
#![cfg(any(feature = "mcap", feature = "parquet"))]

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tagloop::dataset::Sequence;

/// The fake autopilot's clock runs this far ahead of the host's `CLOCK_MONOTONIC`, ns.
const FC_OFFSET_NS: i64 = 5_000_000_000_000;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_tagloop")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tagloop-live-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A 3 s hover straight above the parked robot's tag (the shipped hover without its
/// approach), recorded at 320x240 without sensor noise.
fn record_hover(dir: &Path) -> PathBuf {
    let hover = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/scenarios/hover.toml"),
    )
    .unwrap();
    let start = hover
        .lines()
        .find(|l| l.starts_with("start_ned_m"))
        .expect("hover.toml states start_ned_m");
    let scenario = dir.join("hover-above.toml");
    std::fs::write(
        &scenario,
        hover.replace(start, "start_ned_m = [0.0, 0.0, -3.3]"),
    )
    .unwrap();
    let seq = dir.join("seq");
    let out = Command::new(bin())
        .arg("record")
        .arg("--scenario")
        .arg(&scenario)
        .args(["--duration", "3", "--resolution", "320x240"])
        .args(["--no-noise", "--json", "--out"])
        .arg(&seq)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    seq
}

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct FakeFc {
    child: Child,
    lines: std::sync::mpsc::Receiver<Value>,
}

impl FakeFc {
    /// With `--start-on-stdin` in `extra` the replay waits for [`FakeFc::start_replay`].
    fn start(py: &Path, seq: &Path, port: u16, extra: &[&str]) -> Self {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fake_fc.py");
        let mut child = Command::new(py)
            .arg(script)
            .arg("--seq")
            .arg(seq)
            .args(["--connect", &format!("udpout:127.0.0.1:{port}")])
            .args(["--offset-ns", &FC_OFFSET_NS.to_string(), "--duration", "12"])
            .args(extra)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&l) {
                    let _ = tx.send(v);
                }
            }
        });
        let ready = rx
            .recv_timeout(Duration::from_secs(30))
            .expect("fake FC did not start");
        assert_eq!(ready["ready"], true);
        Self { child, lines: rx }
    }

    /// Maps the recording's first frame instant to host time `host_ns` (`--start-on-stdin`).
    fn start_replay(&mut self, host_ns: u64) {
        use std::io::Write;
        let stdin = self
            .child
            .stdin
            .as_mut()
            .expect("the fake FC's stdin is piped");
        writeln!(stdin, "{{\"start_host_ns\": {host_ns}}}").unwrap();
        stdin.flush().unwrap();
    }

    /// Everything it logged so far (after `settle` for the last messages to arrive).
    fn collect(&mut self, settle: Duration) -> Vec<Value> {
        std::thread::sleep(settle);
        let _ = self.child.kill();
        let _ = self.child.wait();
        self.lines.try_iter().collect()
    }
}

struct LiveRun {
    frames: Vec<Value>,
    summary: Value,
}

/// The frames of a recorded sequence, in time order (their names are 19-digit stamps).
fn recorded_frames(seq_dir: &Path) -> Vec<PathBuf> {
    let mut names: Vec<_> = std::fs::read_dir(seq_dir.join("mav0/cam0/data"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    names.sort();
    names
}

fn parse_live(stdout: &[u8]) -> LiveRun {
    let text = String::from_utf8_lossy(stdout);
    let mut frames = Vec::new();
    let mut summary = Value::Null;
    for l in text.lines() {
        let v: Value = serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"));
        if v["summary"] == true {
            summary = v;
        } else {
            frames.push(v);
        }
    }
    assert!(summary.is_object(), "no summary line:\n{text}");
    LiveRun { frames, summary }
}

fn live_args(seq: &Path, port: u16) -> Vec<String> {
    vec![
        "live".into(),
        "--camera".into(),
        seq.join("mav0/cam0/data").display().to_string(),
        "--calib".into(),
        seq.join("mav0/cam0/sensor.yaml").display().to_string(),
        "--rate".into(),
        "30".into(),
        "--mavlink".into(),
        format!("udpin:127.0.0.1:{port}"),
        "--json".into(),
    ]
}

/// The truth line-of-sight angles of the tag centre at `t_ns`, about the body axes from the
/// camera's optical centre (independent of the pixel path: truth poses and the mount only).
fn truth_angles(seq: &Sequence, t_ns: u64) -> (f64, f64) {
    let gt = seq.ground_truth_at(t_ns).unwrap();
    let tg = seq.target_at(t_ns).unwrap();
    let r_vb = tagloop::frames::matrix_from_quat_wxyz(gt.q_wxyz);
    let d_v = nalgebra::Vector3::from(tg.position_ned_m) - nalgebra::Vector3::from(gt.position_m);
    let cam = seq.camera.camera();
    let p_b = r_vb.transpose() * d_v - cam.offset_b;
    (p_b.y.atan2(p_b.z), (-p_b.x).atan2(p_b.z))
}

fn frame_t_ns(f: &Value) -> u64 {
    let name = f["file"].as_str().unwrap();
    name.trim_end_matches(".png").parse().unwrap()
}

#[test]
fn live_answers_every_frame_on_the_autopilot_clock() {
    let Some(py) = crate::support::checkers::venv_python(&["pymavlink", "mcap", "mcap_protobuf"])
    else {
        return;
    };
    let dir = tmp("main");
    let seq_dir = record_hover(&dir);
    let seq = Sequence::open(&seq_dir).unwrap();
    let port = free_udp_port();
    // Corrupt frames: 5 HIGHRES_IMU with a broken CRC and 5 of an id outside the common set.
    // The replay starts from live's first frame: the image directory releases the
    // recording's frame k at its start plus k / rate, so the replayed IMU shows the same
    // recording instant at the same host time only if its start is that frame's release.
    let mut fc = FakeFc::start(&py, &seq_dir, port, &["--corrupt", "5", "--start-on-stdin"]);
    // The hover's robot is parked: the filter is told so.
    let mut child = Command::new(bin())
        .args(live_args(&seq_dir, port))
        .args(["--frames", "60", "--target-motion", "stationary", "--mcap"])
        .arg(dir.join("live.mcap"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = Vec::new();
    for l in BufReader::new(child.stdout.take().unwrap())
        .lines()
        .map_while(Result::ok)
    {
        if stdout.is_empty() {
            let first: Value = serde_json::from_str(&l).unwrap_or_else(|e| panic!("{e}: {l}"));
            assert_eq!(first["frame"], 0, "{first}");
            fc.start_replay(first["t_capture_ns"].as_u64().unwrap());
        }
        stdout.extend_from_slice(l.as_bytes());
        stdout.push(b'\n');
    }
    let status = child.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(status.success(), "{stderr}");
    let run = parse_live(&stdout);
    let fc_log = fc.collect(Duration::from_millis(300));
    let s = &run.summary;
    assert_eq!(s["frames"], 60, "{s}");
    assert_eq!(s["end"], "frames");

    // At least 29 of every 30 frames answered (the tag is in view in every frame).
    let received: Vec<&Value> = fc_log
        .iter()
        .filter_map(|v| v.get("landing_target"))
        .collect();
    assert!(
        received.len() >= 58,
        "{} LANDING_TARGET for 60 frames; {s}",
        received.len()
    );

    // time_usec strictly increasing, and (once TIMESYNC has a reply) the capture time on the
    // fake autopilot's clock. Error bound: half the round trip of the sample in use (the
    // autopilot's stamp may sit anywhere in it), plus 1 us of time_usec's truncation.
    let t: Vec<u64> = received
        .iter()
        .map(|m| m["time_usec"].as_u64().unwrap())
        .collect();
    assert!(
        t.windows(2).all(|w| w[1] > w[0]),
        "time_usec not increasing: {t:?}"
    );
    let mut aligned = 0;
    for f in &run.frames {
        let (Some(lt), Some(rtt)) = (
            f.get("landing_target").filter(|v| !v.is_null()),
            f["timesync_rtt_ns"].as_u64(),
        ) else {
            continue;
        };
        let want_ns = f["t_capture_ns"].as_u64().unwrap() as i64 + FC_OFFSET_NS;
        let got_ns = lt["time_usec"].as_u64().unwrap() as i64 * 1000;
        let bound = rtt as i64 / 2 + 1000;
        assert!(
            (got_ns - want_ns).abs() <= bound,
            "frame {}: time_usec off by {} ns (bound {bound})",
            f["frame"],
            got_ns - want_ns
        );
        aligned += 1;
    }
    assert!(
        aligned >= 50,
        "only {aligned} frames stamped after a TIMESYNC reply"
    );
    // What went out is what arrived: every received time_usec was sent by a frame.
    let sent: std::collections::BTreeSet<u64> = run
        .frames
        .iter()
        .filter_map(|f| f["landing_target"]["time_usec"].as_u64())
        .collect();
    assert!(t.iter().all(|x| sent.contains(x)));

    // Angles against the truth. The detector's tag centre on noise-free renders is within a
    // pixel of the projection; 1.5 px / f bounds it with the renderer's anti-aliasing margin.
    let f_px = seq.camera.intrinsics[0];
    let angle_bound = 1.5 / f_px;
    let mut worst_angle: f64 = 0.0;
    let mut worst_pos: f64 = 0.0;
    let mut with_pos = 0;
    for f in &run.frames {
        let Some(lt) = f.get("landing_target").filter(|v| !v.is_null()) else {
            continue;
        };
        let t_ns = frame_t_ns(f);
        let (ax, ay) = truth_angles(&seq, t_ns);
        let e = (lt["angle_x"].as_f64().unwrap() - ax)
            .abs()
            .max((lt["angle_y"].as_f64().unwrap() - ay).abs());
        worst_angle = worst_angle.max(e);
        // Position after the filter's start-up transient (its first 0.5 s, 15 frames).
        if lt["position_valid"] == true && f["frame"].as_u64().unwrap() >= 15 {
            with_pos += 1;
            let tg = seq.target_at(t_ns).unwrap().position_ned_m;
            let d = ((lt["x"].as_f64().unwrap() - tg[0]).powi(2)
                + (lt["y"].as_f64().unwrap() - tg[1]).powi(2))
            .sqrt();
            worst_pos = worst_pos.max(d);
            assert_eq!(lt["frame"], 1, "MAV_FRAME_LOCAL_NED");
        }
    }
    println!("worst angle error {worst_angle:.5} rad (bound {angle_bound:.5}), worst horizontal position error {worst_pos:.3} m over {with_pos} frames");
    assert!(
        worst_angle <= angle_bound,
        "angle error {worst_angle} rad > {angle_bound}"
    );
    assert!(with_pos >= 30, "only {with_pos} frames with a position");
    // The horizontal tag position against the truth. The filter's horizontal sigma is 4 to
    // 9 mm per axis over these frames (1.2 cm radial at most) and `eval` of the same
    // recording is at 1.1 cm RMS; 5 cm is 4 of those radial sigmas, and what the host adds
    // (IMU stamps mapped within half a TIMESYNC round trip, frames released within a
    // millisecond of their recording instant, the vehicle position one 120 Hz sample old at
    // under 0.1 m/s) is below a millimetre. A filter that takes the parked tag for a moving
    // one is 0.15 to 0.3 m off, and a replay 70 ms off the camera 0.5 m.
    let pos_bound_m = 0.05;
    assert!(
        worst_pos <= pos_bound_m,
        "horizontal tag position {worst_pos} m off > {pos_bound_m} m"
    );

    // The rate requests reached the autopilot, and the corrupt frames were counted.
    let requested: Vec<i64> = fc_log
        .iter()
        .filter(|v| v["command"] == 511)
        .map(|v| v["param1"].as_f64().unwrap() as i64)
        .collect();
    for id in [105, 31, 32, 132] {
        assert!(
            requested.contains(&id),
            "no SET_MESSAGE_INTERVAL for {id}: {requested:?}"
        );
    }
    let link = &s["link"];
    assert!(link["frames_lost"].as_u64().unwrap() >= 10, "{link}");
    assert!(
        // Two seconds of the recording's IMU (over 50 Hz) and range finder reached the filter.
        link["imu"].as_u64().unwrap() > 100 && link["range"].as_u64().unwrap() > 0,
        "{link}"
    );
    for stage in ["capture", "detect", "estimate", "send", "total"] {
        assert!(s["latency_ms"][stage]["p50"].is_number(), "{stage}: {s}");
    }
    check_mcap(&py, &dir.join("live.mcap"), &run);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The run's `--mcap` file through the PyPI `mcap` reader (`tests/mcap_check.py live`):
/// images at 10 Hz of the capture times, the calibration once, one overlay, estimate and
/// latency message per frame answered, one
/// `/landing_target` per frame with a `LANDING_TARGET`, each at its frame's capture time.
fn check_mcap(py: &Path, file: &Path, run: &LiveRun) {
    assert_eq!(
        run.summary["mcap"].as_str(),
        Some(file.to_str().unwrap()),
        "{}",
        run.summary
    );
    let out = Command::new(py)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mcap_check.py"))
        .arg("live")
        .arg(file)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_str(stdout.trim()).unwrap();
    let frames = run.frames.len() as u64;
    let answered = run
        .frames
        .iter()
        .filter(|f| !f["landing_target"].is_null())
        .count() as u64;
    let topics = &v["topics"];
    // Images at the default 10 Hz of the capture times; the calibration once (it does not
    // change); every frame's overlay, estimate and latency.
    let mut cadence = tagloop::viz::sim::Cadence::rate(tagloop::viz::sim::DEFAULT_IMAGE_RATE_HZ);
    let images = run
        .frames
        .iter()
        .filter(|f| cadence.due(f["t_capture_ns"].as_u64().unwrap() as f64 * 1e-9))
        .count() as u64;
    assert!(images > 0 && images < frames, "{images} of {frames}");
    assert_eq!(topics["/camera/image"].as_u64(), Some(images), "{v}");
    assert_eq!(topics["/camera/calibration"].as_u64(), Some(1), "{v}");
    for t in [
        "/camera/detections",
        "/camera/image/detections",
        "/estimate/state",
        "/latency",
    ] {
        assert_eq!(topics[t].as_u64(), Some(frames), "{t}: {v}");
    }
    assert_eq!(topics["/landing_target"].as_u64(), Some(answered), "{v}");
    assert_eq!(topics.as_object().unwrap().len(), 7, "{v}");
    // The checker matched every series' samples to its JSON topic's messages.
    assert!(v["series"].as_u64().is_some_and(|n| n > 0), "{v}");
    // Log times are the frames' capture times (one image per capture time).
    assert_eq!(v["frames"].as_u64(), Some(images), "{v}");
}

#[test]
fn live_silent_link_keeps_detecting_without_position() {
    let Some(py) = crate::support::checkers::venv_python(&["pymavlink"]) else {
        return;
    };
    let dir = tmp("silent");
    let seq_dir = record_hover(&dir);
    let port = free_udp_port();
    let mut fc = FakeFc::start(&py, &seq_dir, port, &["--silent-after", "0.5"]);
    let out = Command::new(bin())
        .args(live_args(&seq_dir, port))
        .args(["--frames", "60"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = parse_live(&out.stdout);
    let fc_log = fc.collect(Duration::from_millis(300));
    // The IMU stops 0.5 s in; from 0.5 s + STALE_AFTER later every frame is stale, still
    // detected and answered, without position_valid.
    let late: Vec<&Value> = run
        .frames
        .iter()
        .filter(|f| f["frame"].as_u64().unwrap() >= 45)
        .collect();
    assert!(!late.is_empty());
    for f in &late {
        assert_eq!(f["detected"], true, "{f}");
        assert_eq!(f["estimate"]["stale"], true, "{f}");
        assert_eq!(f["landing_target"]["position_valid"], false, "{f}");
        assert_eq!(f["sent"], true, "{f}");
    }
    assert!(run.summary["stale_frames"].as_u64().unwrap() >= late.len() as u64);
    let last: Vec<&Value> = fc_log
        .iter()
        .filter_map(|v| v.get("landing_target"))
        .collect();
    assert!(last.len() >= 58, "{} answers", last.len());
    assert_eq!(last.last().unwrap()["position_valid"], 0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn live_sigint_closes_a_recording_that_evaluates() {
    let Some(py) = crate::support::checkers::venv_python(&["pymavlink", "mcap", "mcap_protobuf"])
    else {
        return;
    };
    let dir = tmp("sigint");
    let seq_dir = record_hover(&dir);
    let port = free_udp_port();
    let mut fc = FakeFc::start(&py, &seq_dir, port, &[]);
    let rec = dir.join("flight");
    let mut child = Command::new(bin())
        .args(live_args(&seq_dir, port))
        .arg("--record")
        .arg(&rec)
        .arg("--mcap")
        .arg(dir.join("live.mcap"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The signal goes after 20 frame lines: the handler is installed by then.
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        for l in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    let mut lines = Vec::new();
    while lines.len() < 20 {
        lines.push(
            rx.recv_timeout(Duration::from_secs(30))
                .expect("no frame lines from live"),
        );
    }
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "live did not stop on SIGINT"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    reader.join().unwrap();
    lines.extend(rx.try_iter());
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    let out = std::process::Output {
        status,
        stdout: lines.join("\n").into_bytes(),
        stderr: stderr.into_bytes(),
    };
    let _ = fc.collect(Duration::ZERO);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = parse_live(&out.stdout);
    assert_eq!(run.summary["end"], "interrupted");
    assert!(
        rec.join("dataset.yaml").exists(),
        "the recording was not renamed into place"
    );
    let ev = Command::new(bin())
        .arg("eval")
        .arg(&rec)
        .args(["--json", "--out"])
        .arg(dir.join("eval"))
        .output()
        .unwrap();
    assert!(
        ev.status.success(),
        "{}",
        String::from_utf8_lossy(&ev.stderr)
    );
    let r: Value = serde_json::from_slice(&ev.stdout).unwrap();
    let frames = run.summary["frames"].as_u64().unwrap();
    assert_eq!(r["frames_read"].as_u64().unwrap(), frames, "{r}");
    assert!(r["detections"].as_u64().unwrap() >= frames - 1, "{r}");
    // The MCAP file too is complete, with every frame up to the signal.
    check_mcap(&py, &dir.join("live.mcap"), &run);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn live_camera_only_ends_with_the_directory_and_checks_the_calibration() {
    let dir = tmp("camonly");
    let seq_dir = record_hover(&dir);
    // Five frames: the run ends with the directory, camera-only (synthetic level IMU).
    let imgs = dir.join("five");
    std::fs::create_dir_all(&imgs).unwrap();
    let names = recorded_frames(&seq_dir);
    for p in names.iter().take(5) {
        std::fs::copy(p, imgs.join(p.file_name().unwrap())).unwrap();
    }
    let calib = seq_dir.join("mav0/cam0/sensor.yaml");
    let out = Command::new(bin())
        .args(["live", "--camera"])
        .arg(&imgs)
        .arg("--calib")
        .arg(&calib)
        .args(["--rate", "100", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = parse_live(&out.stdout);
    assert_eq!(run.summary["end"], "camera-ended");
    assert_eq!(run.summary["frames"], 5);
    assert!(run.summary["link"].is_null());
    assert!(run
        .frames
        .iter()
        .all(|f| f["detected"] == true && f["sent"] == false));
    // A ROS camera_info for 640x480 against 320x240 frames: the error names the field.
    let ros = dir.join("camera_info.yaml");
    std::fs::write(&ros, "image_width: 640\nimage_height: 480\ncamera_name: cam\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [400, 0, 319.5, 0, 400, 239.5, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0, 0, 0, 0, 0]\n").unwrap();
    let out = Command::new(bin())
        .args(["live", "--camera"])
        .arg(&imgs)
        .arg("--calib")
        .arg(&ros)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("image_width") && err.contains("320x240"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A video file as the camera: the hover's frames written as MJPG in an AVI by OpenCV's
/// built-in MJPEG writer (no FFmpeg needed), then read by `live --camera FILE.avi`
/// (camera-only) and `bench latency --source FILE.avi` through the same camera source.
#[cfg(feature = "opencv")]
#[test]
fn live_and_bench_latency_read_a_video_file() {
    use opencv::core::{Mat, Size};
    use opencv::prelude::*;
    use opencv::{imgcodecs, imgproc, videoio};
    const FRAMES: usize = 20;
    let dir = tmp("video");
    let seq_dir = record_hover(&dir);
    let writers = videoio::get_writer_backends().unwrap();
    assert!(
        writers
            .iter()
            .any(|b| b as i32 == videoio::CAP_OPENCV_MJPEG),
        "OpenCV has no built-in MJPEG writer: {:?}",
        writers.to_vec()
    );
    let names = recorded_frames(&seq_dir);
    assert!(names.len() >= FRAMES);
    let avi = dir.join("hover.avi");
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut w = videoio::VideoWriter::new_with_backend(
        avi.to_str().unwrap(),
        videoio::CAP_OPENCV_MJPEG,
        fourcc,
        30.0,
        Size::new(320, 240),
        true,
    )
    .unwrap();
    assert!(
        w.is_opened().unwrap(),
        "the MJPEG writer did not open {avi:?}"
    );
    for p in names.iter().take(FRAMES) {
        let gray = imgcodecs::imread(p.to_str().unwrap(), imgcodecs::IMREAD_GRAYSCALE).unwrap();
        let mut bgr = Mat::default();
        imgproc::cvt_color_def(&gray, &mut bgr, imgproc::COLOR_GRAY2BGR).unwrap();
        w.write(&bgr).unwrap();
    }
    w.release().unwrap();
    let calib = seq_dir.join("mav0/cam0/sensor.yaml");

    // live: every frame read at the file's frame times, the tag detected in each, and the
    // file's end ends the run.
    let out = Command::new(bin())
        .args(["live", "--camera"])
        .arg(&avi)
        .arg("--calib")
        .arg(&calib)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = parse_live(&out.stdout);
    let s = &run.summary;
    assert_eq!(s["end"], "camera-ended", "{s}");
    assert_eq!(s["frames"], FRAMES as u64, "{s}");
    assert_eq!(s["detections"], FRAMES as u64, "{s}");
    assert!(
        s["camera"].as_str().unwrap().starts_with("video file"),
        "{s}"
    );
    assert!(run
        .frames
        .iter()
        .all(|f| f["detected"] == true && f["stamp"] == "file-position"));
    // Released at the file's 30 fps: the capture stamps 1/30 s apart (to the ns rounding).
    let t: Vec<u64> = run
        .frames
        .iter()
        .map(|f| f["t_capture_ns"].as_u64().unwrap())
        .collect();
    assert!(
        t.windows(2)
            .all(|w| (w[1] - w[0]).abs_diff(33_333_333) <= 1_000),
        "{t:?}"
    );

    // bench latency: the same frames through the pipeline (none dropped: the camera paces
    // them at 30 fps), the run ending with the file.
    let out = Command::new(bin())
        .args(["bench", "latency", "--source"])
        .arg(&avi)
        .arg("--calib")
        .arg(&calib)
        .args(["--frames", "100", "--warmup", "5", "--json", "--out"])
        .arg(dir.join("bench"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["frames"], FRAMES as u64, "{r}");
    println!("{r}\n{stderr}");
    assert_eq!(r["dropped"], 0, "{r}");
    for stage in ["detect_us", "estimate_us", "control_us"] {
        assert!(
            r["stages"][stage]["p50"].as_f64().unwrap() > 0.0,
            "{stage}: {r}"
        );
    }
    assert!(
        stderr.contains(&format!("ended after {FRAMES} frames")),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
