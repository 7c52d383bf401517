//! Write -> read round trip of a synthetic sequence, crash safety, parallel decode, TUM.

use crate::support::dataset::*;
use std::fs;
use tagloop::dataset::format::{headers, paths};
use tagloop::dataset::tum::{parse_tum, seconds_str};
use tagloop::dataset::*;

/// NaN-tolerant equality for tag rows (invisible rows carry NaN geometry by design).
fn same_tag(a: &TagTruthRecord, b: &TagTruthRecord) -> bool {
    let bits = |r: &TagTruthRecord| {
        let mut v: Vec<u64> = r.corners_px.iter().flatten().map(|x| x.to_bits()).collect();
        v.extend(r.center_px.iter().map(|x| x.to_bits()));
        v.push(r.size_px.to_bits());
        v.push(r.heading_rad.to_bits());
        v
    };
    a.t_ns == b.t_ns && a.id == b.id && a.visible == b.visible && bits(a) == bits(b)
}

#[test]
fn round_trip_is_exact() {
    let dir = fresh_dir("round_trip");
    let w = write_sequence(&dir, 12);
    let seq = Sequence::open(&dir).unwrap();
    assert!(seq.problems.is_empty(), "{:?}", seq.problems);
    assert_eq!(seq.meta.as_ref(), Some(&meta()));
    assert_eq!(
        seq.camera,
        CameraSensor::from_camera(&camera(), 30.0, "synthetic downward camera")
    );
    assert_eq!(seq.imu_sensor, imu_sensor());
    // The camera comes back as the same geometry (T_BS is written with round-trip digits).
    let cam = seq.camera.camera();
    assert_eq!(cam.camera_from_body, camera().camera_from_body);
    assert_eq!(cam.k, camera().k);
    assert_eq!(cam.distortion, camera().distortion);

    let t: Vec<u64> = seq.frames.iter().map(|f| f.t_ns).collect();
    assert_eq!(t, w.frames);
    // Floats are written in shortest round-trip form, so the comparison is bit-exact.
    assert_eq!(seq.imu, w.imu);
    assert_eq!(seq.altimeter.as_ref().unwrap(), &w.altimeter);
    assert_eq!(seq.target.as_ref().unwrap(), &w.target);
    assert_eq!(
        seq.ground_truth.as_ref().unwrap().len(),
        w.ground_truth.len()
    );
    for (a, b) in seq
        .ground_truth
        .as_ref()
        .unwrap()
        .iter()
        .zip(&w.ground_truth)
    {
        // The reader renormalises q; a unit q changes by at most an ulp or two.
        let mut a2 = *a;
        a2.q_wxyz = b.q_wxyz;
        assert_eq!(&a2, b);
        for k in 0..4 {
            assert!((a.q_wxyz[k] - b.q_wxyz[k]).abs() < 1e-15);
        }
    }
    let tags = seq.tags.as_ref().unwrap();
    assert_eq!(tags.len(), w.tags.len());
    assert!(tags.iter().zip(&w.tags).all(|(a, b)| same_tag(a, b)));
    assert_eq!(seq.tags_at(w.frames[4]).len(), 1);
    assert!(seq.tags_at(w.frames[4] + 1).is_empty());

    for (k, _) in seq.frames.iter().enumerate() {
        let img = seq.decode(k).unwrap();
        assert_eq!(img, image(k), "frame {k}");
    }
    assert!(seq.decode(seq.frames.len()).is_err());
}

#[test]
fn files_follow_the_euroc_layout() {
    let dir = fresh_dir("layout");
    let w = write_sequence(&dir, 2);
    let first_line = |rel: &str| {
        fs::read_to_string(dir.join(rel))
            .unwrap()
            .lines()
            .next()
            .unwrap()
            .to_string()
    };
    assert_eq!(first_line(paths::CAM0_CSV), "#timestamp [ns],filename");
    assert_eq!(first_line(paths::IMU0_CSV), headers::IMU0);
    assert_eq!(
        first_line(paths::ALTIMETER0_CSV),
        "#timestamp [ns],range [m]"
    );
    // EuRoC's ground-truth header: spaces after the commas, 17 columns.
    let gt = first_line(paths::GROUND_TRUTH_CSV);
    assert!(gt.starts_with("#timestamp, p_RS_R_x [m], p_RS_R_y [m]"));
    assert_eq!(gt.split(',').count(), 17);
    assert_eq!(first_line(paths::TARGET0_CSV), headers::TARGET0);
    assert_eq!(first_line(paths::CAM0_TAGS), headers::TAGS);
    let cam = fs::read_to_string(dir.join(paths::CAM0_CSV)).unwrap();
    let row = cam.lines().nth(1).unwrap();
    assert_eq!(row, format!("{0},{0}.png", w.frames[0]));
    assert!(dir
        .join(paths::CAM0_DATA)
        .join(format!("{}.png", w.frames[1]))
        .is_file());
    // No temporary files are left behind.
    for d in [
        dir.join(paths::CAM0_DATA),
        dir.clone(),
        dir.join("mav0/cam0"),
    ] {
        for e in fs::read_dir(d).unwrap() {
            let n = e.unwrap().file_name().to_string_lossy().into_owned();
            assert!(!n.ends_with(".tmp"), "{n}");
        }
    }
    let yaml = fs::read_to_string(dir.join(paths::CAM0_SENSOR)).unwrap();
    for key in [
        "sensor_type: camera",
        "T_BS:",
        "rate_hz: 30",
        "resolution: [64, 48]",
        "camera_model: pinhole",
        "intrinsics: [",
        "distortion_model: radial-tangential",
        "distortion_coefficients: [",
    ] {
        assert!(yaml.contains(key), "sensor.yaml lacks `{key}`:\n{yaml}");
    }
    // Every CSV ends on a line boundary.
    for rel in [
        paths::CAM0_CSV,
        paths::IMU0_CSV,
        paths::GROUND_TRUTH_CSV,
        paths::CAM0_TAGS,
    ] {
        assert!(fs::read_to_string(dir.join(rel)).unwrap().ends_with('\n'));
    }
}

#[test]
fn interrupted_recording_leaves_a_readable_prefix() {
    let dir = fresh_dir("interrupted");
    let cam = camera();
    let mut w = SequenceWriter::create(
        &dir,
        &meta(),
        &CameraSensor::from_camera(&cam, 30.0, "x"),
        &imu_sensor(),
    )
    .unwrap();
    for k in 0..3u64 {
        let t = T0_NS + k * FRAME_DT_NS;
        for j in 0..4 {
            w.write_imu(&ImuRecord {
                t_ns: t + j * IMU_DT_NS,
                gyro_radps: [0.0; 3],
                accel_mps2: [0.0, 0.0, -9.81],
            })
            .unwrap();
        }
        w.write_frame(t, W, H, image(k as usize).as_raw()).unwrap();
    }
    // Rows after the last checkpoint, then the process "dies" without running destructors.
    w.write_imu(&ImuRecord {
        t_ns: T0_NS + 3 * FRAME_DT_NS,
        gyro_radps: [0.0; 3],
        accel_mps2: [0.0; 3],
    })
    .unwrap();
    std::mem::forget(w);
    // A PNG temp file caught mid-write is ignored (it is not listed).
    fs::write(dir.join(paths::CAM0_DATA).join(".999.png.tmp"), b"\x89PNG").unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert!(seq.problems.is_empty(), "{:?}", seq.problems);
    assert_eq!(seq.frames.len(), 3);
    assert_eq!(seq.imu.len(), 12, "exactly the checkpointed rows");
    assert!(seq.ground_truth.is_none() && seq.tags.is_none() && seq.altimeter.is_none());

    // A row torn by a short write is named and skipped, the rest kept.
    let imu = dir.join(paths::IMU0_CSV);
    let mut text = fs::read_to_string(&imu).unwrap();
    text.push_str("1403636579900000000,0.1,0.2");
    fs::write(&imu, text).unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(seq.imu.len(), 12);
    assert_eq!(seq.problems.len(), 1, "{:?}", seq.problems);
    let p = &seq.problems[0];
    assert_eq!(p.file, paths::IMU0_CSV);
    assert_eq!(p.line, Some(14));
    assert!(p.reason.contains("truncated last row"), "{}", p.reason);
}

#[test]
fn writer_refuses_bad_input() {
    let dir = fresh_dir("writer_refuses");
    let cam = CameraSensor::from_camera(&camera(), 30.0, "x");
    let mut w = SequenceWriter::create(&dir, &meta(), &cam, &imu_sensor()).unwrap();
    let imu = |t_ns, a: f64| ImuRecord {
        t_ns,
        gyro_radps: [0.0; 3],
        accel_mps2: [a, 0.0, 0.0],
    };
    w.write_imu(&imu(10, 0.0)).unwrap();
    assert!(w.write_imu(&imu(10, 0.0)).is_err(), "duplicate timestamp");
    assert!(w.write_imu(&imu(5, 0.0)).is_err(), "time going back");
    assert!(w.write_imu(&imu(20, f64::NAN)).is_err(), "NaN");
    assert!(w
        .write_frame(0, W + 1, H, &vec![0; ((W + 1) * H) as usize])
        .is_err());
    assert!(w.write_frame(0, W, H, &[0; 10]).is_err(), "short buffer");
    let tag = TagTruthRecord {
        t_ns: 0,
        id: 3,
        corners_px: [[f64::NAN, 0.0]; 4],
        center_px: [0.0; 2],
        size_px: 1.0,
        heading_rad: 0.0,
        visible: true,
    };
    assert!(
        w.write_tag_truth(&tag).is_err(),
        "visible tag with NaN corner"
    );
    let ok = TagTruthRecord {
        corners_px: [[1.0, 2.0]; 4],
        ..tag
    };
    w.write_tag_truth(&ok).unwrap();
    w.write_tag_truth(&TagTruthRecord { id: 4, ..ok }).unwrap();
    assert!(w.write_tag_truth(&ok).is_err(), "same tag twice in a frame");
    let mut gt = GroundTruthRecord::from_euler(0, [0.0; 3], [0.0; 3], [0.0; 3]);
    gt.q_wxyz = [1.0, 0.1, 0.0, 0.0];
    assert!(w.write_ground_truth(&gt).is_err(), "non-unit quaternion");
    w.finish().unwrap();
    // Never over an existing sequence.
    let err = SequenceWriter::create(&dir, &meta(), &cam, &imu_sensor())
        .err()
        .unwrap();
    assert!(matches!(err, DatasetError::Exists { .. }), "{err}");
}

#[test]
fn parallel_decode_is_in_order_and_stops_early() {
    let dir = fresh_dir("parallel_decode");
    write_sequence(&dir, 9);
    let seq = Sequence::open(&dir).unwrap();
    for chunk in [1, 4, 100] {
        let mut seen = Vec::new();
        for_each_frame_in_order(&seq, chunk, |i, img| -> Result<(), ()> {
            assert_eq!(img.unwrap(), image(i));
            seen.push(i);
            Ok(())
        })
        .unwrap();
        assert_eq!(seen, (0..9).collect::<Vec<_>>(), "chunk {chunk}");
    }
    let mut n = 0;
    let r = for_each_frame_in_order(&seq, 2, |i, _| {
        n += 1;
        if i == 4 {
            Err("stop")
        } else {
            Ok(())
        }
    });
    assert_eq!(r, Err("stop"));
    assert_eq!(n, 5);
}

#[test]
fn interpolated_truth_and_tum_files() {
    let dir = fresh_dir("tum");
    let w = write_sequence(&dir, 6);
    let seq = Sequence::open(&dir).unwrap();
    // Midway between two 120 Hz samples: position is linear in time in write_sequence, so
    // linear interpolation is exact up to round-off.
    let (a, b) = (&w.ground_truth[3], &w.ground_truth[4]);
    let mid = (a.t_ns + b.t_ns) / 2;
    let g = seq.ground_truth_at(mid).unwrap();
    let s = (mid - T0_NS) as f64 * 1e-9;
    assert!((g.position_m[0] - s).abs() < 1e-12);
    assert!((g.position_m[2] - (-3.0 - 0.1 * s)).abs() < 1e-12);
    // The yaw is linear too (0.4 s - 1); slerp between attitudes 3.3 mrad apart matches
    // the linear yaw to far below 1e-6 rad.
    assert!((g.euler_rad()[2] - (0.4 * s - 1.0)).abs() < 1e-6);
    assert!(seq.ground_truth_at(T0_NS - 1).is_none());
    assert!(seq.ground_truth_at(u64::MAX).is_none());

    let poses: Vec<TumPose> = seq
        .frames
        .iter()
        .map(|f| {
            let gt = seq.ground_truth_at(f.t_ns).unwrap();
            let tg = seq.target_at(f.t_ns).unwrap();
            RelativePose::from_truth(&gt, &tg).to_tum()
        })
        .collect();
    let path = dir.join("gt.tum");
    write_tum(&path, &poses).unwrap();
    let text = fs::read_to_string(&path).unwrap();
    let second = text.lines().nth(1).unwrap();
    assert!(second.starts_with(&format!("{} ", seconds_str(w.frames[0]))));
    assert_eq!(second.split(' ').count(), 8);
    assert_eq!(parse_tum(&text).unwrap(), poses);
    let mut bad = poses.clone();
    bad[1].position_m[0] = f64::NAN;
    assert!(write_tum(&path, &bad).is_err());
}
