//! Delayed fusion and time-stamp handling: a frame delivered late is fused at its capture
//! time with the same result as on time; out-of-order, stale, future and pre-IMU stamps are
//! rejected with their reason and counted.

use crate::support::estimate::*;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tagloop::estimate::*;

fn acc(u: &Input) -> Vector3<f64> {
    Vector3::new(0.0, 0.0, u.accel_z_mps2)
}

/// Runs 4 s of the own-model scenario and returns the filter and the per-step estimates.
/// Camera frames are captured 3 ms after every 4th IMU sample (between IMU samples) and
/// delivered `delay_of(frame)` seconds later (`None`: dropped); the altimeter is on time at
/// 20 Hz. The last entry is the estimate after delivering the frames still in flight.
fn run(delay_of: impl Fn(usize) -> Option<f64>) -> (Ekf, Vec<Estimate>) {
    let p = params();
    let h = 1.0 / IMU_HZ;
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let (x0, p0) = nominal_start();
    let mut truth = OwnModelTruth::new(&p, x0 + sample_cov(&mut rng, &p0));
    let mut ekf = Ekf::new(&p, &camera(), TAG_SIZE_M, PLATE_HEIGHT_M).unwrap();
    let mut u = truth.control(None);
    ekf.predict_imu(0.0, u.gyro_radps, acc(&u), None).unwrap();
    ekf.reset_to(0.0, &x0, &p0);
    let mut pending: Vec<(f64, f64, CameraMeasurement)> = Vec::new();
    let mut frame = 0;
    let mut out = Vec::new();
    for k in 1..=480 {
        truth.step(&mut rng, &u, h);
        let t = k as f64 * h;
        u = truth.control(None);
        ekf.predict_imu(t, u.gyro_radps, acc(&u), None).unwrap();
        if k % 6 == 0 {
            let r = truth.altimeter(&mut rng, &p);
            assert!(ekf.fuse_altimeter(t, r).fused());
        }
        if k % 4 == 0 {
            // The frame's noise is drawn here so both runs see identical measurements; its
            // capture time is 3 ms after this IMU sample.
            let m = truth.camera(&mut rng, &p);
            let tc = t + 0.003;
            if let Some(d) = delay_of(frame) {
                pending.push((tc + d, tc, m));
            }
            frame += 1;
        }
        // Deliver whatever is due before the next IMU sample.
        let next = t + h;
        pending.sort_by(|a, b| a.0.total_cmp(&b.0));
        while pending
            .first()
            .is_some_and(|(due, _, _)| *due < next - 1e-9)
        {
            let (_, tc, m) = pending.remove(0);
            let o = ekf.fuse_camera(tc, &m);
            assert!(o.fused(), "{o:?}");
        }
        out.push(ekf.estimate());
    }
    // Deliver the frames still in flight and record the final estimate.
    for (_, tc, m) in pending {
        assert!(ekf.fuse_camera(tc, &m).fused());
    }
    out.push(ekf.estimate());
    (ekf, out)
}

fn max_diff(a: &[Estimate], b: &[Estimate], from: usize) -> (f64, f64) {
    let mut dx: f64 = 0.0;
    let mut dp: f64 = 0.0;
    for (ea, eb) in a.iter().zip(b).skip(from) {
        dx = dx.max((ea.x - eb.x).abs().max());
        dp = dp.max((ea.p - eb.p).abs().max());
    }
    (dx, dp)
}

#[test]
fn frame_delivered_100ms_late_equals_on_time() {
    // Frames of one camera arrive in order (an older frame after a newer one is rejected as
    // OutOfOrder), so while frame 30 is in flight frames 31-33 are lost in both runs.
    let lost = |f: usize| (31..=33).contains(&f);
    // On time: each frame fused right at its capture time (between two IMU samples).
    let (ekf_on, on) = run(|f| (!lost(f)).then_some(0.0));
    // Frame 30 (captured 3 ms after IMU sample k = 124, t = 1.0363 s) arrives 100 ms late: fused at its capture time
    // through the history, 12 IMU samples and 2 altimeter readings replayed.
    let (ekf_one, one) = run(|f| (!lost(f)).then_some(if f == 30 { 0.1 } else { 0.0 }));
    // Every frame arrives 100 ms late (in order), compared with every frame on time.
    let (_, all_on) = run(|_| Some(0.0));
    let (ekf_all, all) = run(|_| Some(0.1));
    // Once the late frame has been delivered (after IMU sample k = 136, index 135) the
    // estimates must
    // agree; the same arithmetic runs in the same order, so the difference is round-off
    // free, far inside the 1e-6 bound.
    let (dx, dp) = max_diff(&on, &one, 135);
    assert!(dx < 1e-6 && dp < 1e-6, "one late frame: dx {dx} dp {dp}");
    // After the last frames in flight are delivered (the extra final entry).
    let (dx, dp) = max_diff(&all_on, &all, 480);
    assert!(dx < 1e-6 && dp < 1e-6, "all frames late: dx {dx} dp {dp}");
    // While the frame is in flight the estimates differ (the test can fail).
    let (dx, _) = max_diff(&on[124..135], &one[124..135], 0);
    assert!(
        dx > 1e-6,
        "the delayed frame should matter before it arrives ({dx})"
    );
    assert_eq!(ekf_on.status().counters.delayed_events, 0);
    assert_eq!(ekf_one.status().counters.delayed_events, 1);
    assert!(ekf_all.status().counters.delayed_events >= 118);
    assert!(ekf_one.status().counters.replayed_events >= 12);
}

#[test]
fn time_stamp_rejections_are_named_and_counted() {
    let p = params();
    let mut ekf = Ekf::new(&p, &camera(), TAG_SIZE_M, PLATE_HEIGHT_M).unwrap();
    let m = CameraMeasurement {
        center_px: [319.5, 239.5],
        heading_rad: Some(0.0),
        size_px: Some(50.0),
    };
    let g = Vector3::zeros();
    let a = Vector3::new(0.0, 0.0, -9.81);
    // Nothing can be fused before the first IMU sample.
    assert_eq!(
        ekf.fuse_camera(0.0, &m),
        FuseOutcome::Rejected(Rejection::NoImu)
    );
    assert_eq!(
        ekf.fuse_altimeter(0.0, 3.0),
        FuseOutcome::Rejected(Rejection::NoImu)
    );
    for k in 0..=60 {
        ekf.predict_imu(k as f64 / 120.0, g, a, None).unwrap();
    }
    let now = 0.5;
    // The altimeter before the first fix is kept for the initial height only.
    assert_eq!(
        ekf.fuse_altimeter(now - 0.05, 3.3),
        FuseOutcome::Rejected(Rejection::NoFix)
    );
    assert_eq!(
        ekf.fuse_altimeter(now, 9.0),
        FuseOutcome::Rejected(Rejection::OutOfRange)
    );
    // First frame initialises.
    assert_eq!(
        ekf.fuse_camera(now - 0.03, &m),
        FuseOutcome::Initialized(InitKind::First)
    );
    assert_eq!(
        ekf.fuse_camera(now - 0.03, &m),
        FuseOutcome::Rejected(Rejection::OutOfOrder)
    );
    assert_eq!(
        ekf.fuse_camera(now - 0.04, &m),
        FuseOutcome::Rejected(Rejection::OutOfOrder)
    );
    assert_eq!(
        ekf.fuse_camera(now + 0.5, &m),
        FuseOutcome::Rejected(Rejection::Future)
    );
    assert_eq!(
        ekf.fuse_altimeter(now - 0.3, 3.3),
        FuseOutcome::Rejected(Rejection::Stale)
    );
    assert_eq!(ekf.fuse_altimeter(now - 0.02, 3.3).rejection(), None);
    assert_eq!(
        ekf.fuse_altimeter(now - 0.03, 3.3),
        FuseOutcome::Rejected(Rejection::OutOfOrder)
    );
    // IMU samples must increase in time.
    assert_eq!(ekf.predict_imu(now, g, a, None), Err(Rejection::OutOfOrder));
    assert_eq!(ekf.predict_imu(0.1, g, a, None), Err(Rejection::OutOfOrder));
    let c = ekf.status().counters;
    assert_eq!(c.rejected(Source::Camera, Rejection::NoImu), 1);
    assert_eq!(c.rejected(Source::Altimeter, Rejection::NoImu), 1);
    assert_eq!(c.rejected(Source::Altimeter, Rejection::NoFix), 1);
    assert_eq!(c.rejected(Source::Altimeter, Rejection::OutOfRange), 1);
    assert_eq!(c.rejected(Source::Camera, Rejection::OutOfOrder), 2);
    assert_eq!(c.rejected(Source::Camera, Rejection::Future), 1);
    assert_eq!(c.rejected(Source::Altimeter, Rejection::Stale), 1);
    assert_eq!(c.rejected(Source::Altimeter, Rejection::OutOfOrder), 1);
    assert_eq!(c.rejected(Source::Imu, Rejection::OutOfOrder), 2);
    assert_eq!(c.initializations, 1);
    assert_eq!(c.total_rejected(Rejection::OutOfOrder), 5);
    // Stale frames: older than max_delay_s (0.25 s) behind the newest IMU sample.
    for k in 61..=120 {
        ekf.predict_imu(k as f64 / 120.0, g, a, None).unwrap();
    }
    assert_eq!(
        ekf.fuse_camera(0.74, &m),
        FuseOutcome::Rejected(Rejection::Stale)
    );
    assert!(ekf.fuse_camera(0.76, &m).fused());
    assert_eq!(
        ekf.status()
            .counters
            .rejected(Source::Camera, Rejection::Stale),
        1
    );
}

#[test]
fn frames_between_imu_samples_use_their_own_time() {
    // A frame stamped between IMU samples is fused at that time: fusing it late or on time
    // leaves the filter's clock at the newest IMU sample either way.
    let p = params();
    let mut ekf = Ekf::new(&p, &camera(), TAG_SIZE_M, PLATE_HEIGHT_M).unwrap();
    let g = Vector3::zeros();
    let a = Vector3::new(0.0, 0.0, -9.81);
    for k in 0..=12 {
        ekf.predict_imu(k as f64 / 120.0, g, a, None).unwrap();
    }
    let m = CameraMeasurement {
        center_px: [330.0, 230.0],
        heading_rad: Some(0.1),
        size_px: Some(48.0),
    };
    let t_now = 12.0 / 120.0;
    assert!(ekf.fuse_camera(t_now - 0.0371, &m).fused());
    assert_eq!(ekf.estimate().t_s, t_now);
}
