//! Faults: outliers, dropped frames, the tag out of view for 2 s, NaN and infinite inputs.
//! The truth is the filter's own model with matched noise (see `support::estimate`), so the
//! clean errors are the filter's own accuracy and the faults are the only change.

use crate::support::estimate::*;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use tagloop::estimate::*;

fn acc(u: &Input) -> Vector3<f64> {
    Vector3::new(0.0, 0.0, u.accel_z_mps2)
}

const STEPS: usize = 1200; // 10 s
const RUNS: u64 = 10;

/// What the fault injector does with a frame.
enum Frame {
    Deliver(CameraMeasurement),
    Drop,
}

struct RunResult {
    /// Horizontal position error per step after 2 s, m.
    pos_err: Vec<f64>,
    ekf: Ekf,
}

/// One run: truth and measurement noise come from `seed` alone; `fault(k, frame, rng)`
/// decides what reaches the filter using its own random stream, so clean and faulty runs
/// see the same truth and the same clean measurements. `each(k, ekf)` observes every step.
fn run(
    seed: u64,
    mut fault: impl FnMut(usize, CameraMeasurement, &mut ChaCha8Rng) -> Frame,
    mut each: impl FnMut(usize, &Ekf, &OwnModelTruth),
) -> RunResult {
    let p = params();
    let h = 1.0 / IMU_HZ;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut fault_rng = ChaCha8Rng::seed_from_u64(seed + 1_000_000);
    let (x0, p0) = nominal_start();
    let mut truth = OwnModelTruth::new(&p, x0 + sample_cov(&mut rng, &p0));
    let mut ekf = Ekf::new(&p, &camera(), TAG_SIZE_M, PLATE_HEIGHT_M).unwrap();
    let mut u = truth.control(None);
    ekf.predict_imu(0.0, u.gyro_radps, acc(&u), None).unwrap();
    ekf.reset_to(0.0, &x0, &p0);
    let mut pos_err = Vec::new();
    for k in 1..=STEPS {
        truth.step(&mut rng, &u, h);
        let t = k as f64 * h;
        u = truth.control(None);
        ekf.predict_imu(t, u.gyro_radps, acc(&u), None).unwrap();
        if k % 6 == 0 {
            ekf.fuse_altimeter(t, truth.altimeter(&mut rng, &p));
        }
        if k % 4 == 0 {
            let m = truth.camera(&mut rng, &p);
            if let Frame::Deliver(m) = fault(k, m, &mut fault_rng) {
                ekf.fuse_camera(t, &m);
            }
        }
        each(k, &ekf, &truth);
        if t >= 2.0 {
            let e = ekf.estimate();
            pos_err.push((e.x[PX] - truth.x[PX]).hypot(e.x[PY] - truth.x[PY]));
        }
    }
    RunResult { pos_err, ekf }
}

fn clean(_: usize, m: CameraMeasurement, _: &mut ChaCha8Rng) -> Frame {
    Frame::Deliver(m)
}

#[test]
fn outliers_are_rejected() {
    // 5 % of the frames: centre moved 50 px in a random direction, heading off by up to
    // 180 deg, size scaled by 0.7-1.3 (a wrong detection in every part).
    let (mut clean_err, mut out_err) = (Vec::new(), Vec::new());
    let (mut injected, mut gated) = (0u64, 0u64);
    for seed in 0..RUNS {
        clean_err.extend(run(seed, clean, |_, _, _| {}).pos_err);
        let mut n = 0;
        let r = run(
            seed,
            |_, mut m, rng| {
                if rng.gen_bool(0.05) {
                    n += 1;
                    let a = rng.gen_range(-PI..PI);
                    m.center_px[0] += 50.0 * a.cos();
                    m.center_px[1] += 50.0 * a.sin();
                    m.heading_rad = m.heading_rad.map(|h| h + rng.gen_range(-PI..PI));
                    m.size_px = m.size_px.map(|s| s * rng.gen_range(0.7..1.3));
                }
                Frame::Deliver(m)
            },
            |_, _, _| {},
        );
        injected += n;
        gated += r
            .ekf
            .status()
            .counters
            .rejected(Source::Camera, Rejection::Gate);
        out_err.extend(r.pos_err);
    }
    let (c, o) = (rms(&clean_err), rms(&out_err));
    println!("outliers: {injected} injected, {gated} centres gated; horizontal RMSE clean {c:.4} m, with outliers {o:.4} m");
    // Every 50 px outlier (100 sigma) must be gated; a few clean frames fail the 99.9 %
    // gate too (about 1 per 1000 frames).
    assert!(gated >= injected, "{gated} gated < {injected} injected");
    assert!(
        gated <= injected + 10,
        "{gated} gated for {injected} outliers"
    );
    assert!(o <= 2.0 * c, "RMSE with outliers {o} > 2 x clean {c}");
}

#[test]
fn dropped_frames_keep_the_error_bounded() {
    let (mut clean_err, mut drop_err) = (Vec::new(), Vec::new());
    for seed in 0..RUNS {
        clean_err.extend(run(seed, clean, |_, _, _| {}).pos_err);
        let r = run(
            seed,
            |_, m, rng| {
                if rng.gen_bool(0.3) {
                    Frame::Drop
                } else {
                    Frame::Deliver(m)
                }
            },
            |_, _, _| {},
        );
        drop_err.extend(r.pos_err);
    }
    let (c, d) = (rms(&clean_err), rms(&drop_err));
    println!("30% frames dropped: horizontal RMSE clean {c:.4} m, dropped {d:.4} m");
    assert!(d <= 1.5 * c, "RMSE with drops {d} > 1.5 x clean {c}");
}

#[test]
fn two_seconds_without_the_tag() {
    // Frames stop from t = 4 s to t = 6 s (IMU and altimeter continue), then resume.
    let gap = |k: usize| (480..720).contains(&k);
    let mut prev_var = 0.0;
    let mut grew = true;
    let mut invalid_at = None;
    let mut first_frame_after: Option<usize> = None;
    let mut valid_again_at = None;
    let mut err_after = 0.0;
    let mut frames_after = 0;
    let r = run(
        3,
        |k, m, _| {
            if gap(k) {
                Frame::Drop
            } else {
                Frame::Deliver(m)
            }
        },
        |k, ekf, truth| {
            let e = ekf.estimate();
            if gap(k) || k == 720 - 1 {
                // Horizontal position variance must grow at every prediction.
                let v = e.p[(PX, PX)] + e.p[(PY, PY)];
                if k > 480 && v < prev_var {
                    grew = false;
                }
                prev_var = v;
                if !e.valid && invalid_at.is_none() {
                    invalid_at = Some(k);
                }
            }
            if k >= 720 && k % 4 == 0 {
                first_frame_after.get_or_insert(k);
                frames_after += 1;
                if e.valid && valid_again_at.is_none() {
                    valid_again_at = Some(frames_after);
                    err_after = (e.x[PX] - truth.x[PX]).hypot(e.x[PY] - truth.x[PY]);
                }
            }
        },
    );
    let c = r.ekf.status().counters;
    println!(
        "tag lost 2 s: invalid after {:?} s, valid again after {:?} frames, error then {err_after:.3} m, reacquisitions {}",
        invalid_at.map(|k| k as f64 / IMU_HZ - 4.0),
        valid_again_at,
        c.reacquisitions
    );
    assert!(
        grew,
        "position covariance must grow monotonically while coasting"
    );
    // Invalid once lost_timeout_s (1 s) has passed without a fused frame.
    let t_inv = invalid_at.expect("invalid flag must rise") as f64 / IMU_HZ;
    assert!((4.9..=5.1).contains(&t_inv), "invalid at {t_inv}");
    let n = valid_again_at.expect("must reacquire");
    assert!(n <= 3, "valid again after {n} frames");
    assert_eq!(c.reacquisitions, 1);
    // Reacquisition re-initialises the position from the ray: within a few cm.
    assert!(err_after < 0.1, "error after reacquisition {err_after}");
    assert!(r.ekf.estimate().valid);
}

#[test]
fn nan_and_infinite_inputs_never_reach_the_state() {
    // Two filters see the same clean inputs; one also gets a barrage of non-finite and
    // invalid inputs interleaved. The states must stay identical (bit for bit).
    let p = params();
    let h = 1.0 / IMU_HZ;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (x0, p0) = nominal_start();
    let mut truth = OwnModelTruth::new(&p, x0);
    let mut good = Ekf::new(&p, &camera(), TAG_SIZE_M, PLATE_HEIGHT_M).unwrap();
    let mut bad = good.clone();
    let mut u = truth.control(None);
    for f in [&mut good, &mut bad] {
        f.predict_imu(0.0, u.gyro_radps, acc(&u), None).unwrap();
        f.reset_to(0.0, &x0, &p0);
    }
    let (nan, inf) = (f64::NAN, f64::INFINITY);
    let mut expected_nonfinite = 0;
    for k in 1..=360 {
        truth.step(&mut rng, &u, h);
        let t = k as f64 * h;
        u = truth.control(None);
        // Bad IMU samples, stamped slightly before the good one so they are not out of order.
        let tb = t - 1e-4;
        let junk_ff = Some(TargetFeedforward {
            speed_mps: nan,
            accel_mps2: 0.0,
            yaw_rate_radps: 0.0,
        });
        for r in [
            bad.predict_imu(tb, Vector3::new(nan, 0.0, 0.0), acc(&u), None),
            bad.predict_imu(tb, u.gyro_radps, Vector3::new(0.0, 0.0, inf), None),
            bad.predict_imu(nan, u.gyro_radps, acc(&u), None),
            bad.predict_imu(inf, u.gyro_radps, acc(&u), None),
            bad.predict_imu(tb, u.gyro_radps, acc(&u), junk_ff),
        ] {
            assert_eq!(r, Err(Rejection::NonFinite));
            expected_nonfinite += 1;
        }
        for f in [&mut good, &mut bad] {
            f.predict_imu(t, u.gyro_radps, acc(&u), None).unwrap();
        }
        if k % 4 == 0 {
            let m = truth.camera(&mut rng, &p);
            let mut junk = [m; 5];
            junk[0].center_px[0] = nan;
            junk[1].center_px[1] = inf;
            junk[2].heading_rad = Some(nan);
            junk[3].size_px = Some(-inf);
            junk[4].size_px = Some(inf);
            for j in &junk {
                assert_eq!(
                    bad.fuse_camera(t - 0.001, j),
                    FuseOutcome::Rejected(Rejection::NonFinite)
                );
                expected_nonfinite += 1;
            }
            assert_eq!(
                bad.fuse_camera(nan, &m),
                FuseOutcome::Rejected(Rejection::NonFinite)
            );
            expected_nonfinite += 1;
            let mut zero = m;
            zero.size_px = Some(0.0);
            assert_eq!(
                bad.fuse_camera(t - 0.001, &zero),
                FuseOutcome::Rejected(Rejection::Invalid)
            );
            good.fuse_camera(t, &m);
            bad.fuse_camera(t, &m);
        }
        if k % 6 == 0 {
            let r = truth.altimeter(&mut rng, &p);
            for bad_r in [nan, inf, -inf] {
                assert_eq!(
                    bad.fuse_altimeter(t - 0.001, bad_r),
                    FuseOutcome::Rejected(Rejection::NonFinite)
                );
                expected_nonfinite += 1;
            }
            good.fuse_altimeter(t, r);
            bad.fuse_altimeter(t, r);
        }
        let (eg, eb) = (good.estimate(), bad.estimate());
        assert!(eb.x.iter().all(|v| v.is_finite()) && eb.p.iter().all(|v| v.is_finite()));
        assert_eq!(eg.x, eb.x, "step {k}");
        assert_eq!(eg.p, eb.p, "step {k}");
    }
    let c = bad.status().counters;
    assert_eq!(c.total_rejected(Rejection::NonFinite), expected_nonfinite);
    assert_eq!(c.rejected(Source::Camera, Rejection::Invalid), 90);
    assert_eq!(bad.status().numerical_faults, 0);
    assert!(bad
        .filtered_rates_radps()
        .unwrap()
        .iter()
        .all(|v| v.is_finite()));
}

#[test]
fn persistent_offsets_are_readmitted() {
    // From t = 3 s every frame is 4 px off in u (a camera knock: NIS ~ (4 / 0.5)^2 / 2 >> 13.8),
    // from t = 6 s 80 px off (a gross, persistent error). The gate must not lock the
    // filter out: after 5 gated frames the next is re-admitted (fused ungated for the small
    // offset, re-initialising for the gross one) and the filter follows the new data.
    let shift = |k: usize| {
        if k >= 720 {
            80.0
        } else if k >= 360 {
            4.0
        } else {
            0.0
        }
    };
    let mut final_u_error = f64::NAN;
    let r = run(
        5,
        |k, mut m, _| {
            m.center_px[0] += shift(k);
            Frame::Deliver(m)
        },
        |k, ekf, truth| {
            if k == STEPS {
                // Predicted centre of the filter vs the (shifted) truth centre.
                let zf = ekf.camera_model().predict(&ekf.estimate().x).unwrap();
                let zt = truth.cam.predict(&truth.x).unwrap();
                final_u_error = zf[0] - (zt[0] + shift(k));
            }
        },
    );
    let c = r.ekf.status().counters;
    println!(
        "persistent offsets: gated {}, forced re-admissions {}",
        c.rejected(Source::Camera, Rejection::Gate),
        c.forced_readmissions
    );
    assert!(c.forced_readmissions >= 2, "{c:?}");
    // Two offsets, each rejected for at most a few runs of 5 frames, out of 300 frames.
    assert!(c.rejected(Source::Camera, Rejection::Gate) <= 40, "{c:?}");
    assert!(r.ekf.estimate().valid);
    // The filter now explains the shifted frames: its predicted centre is within a few
    // pixel sigmas of them.
    assert!(
        final_u_error.abs() < 2.0,
        "predicted u off by {final_u_error} px"
    );
}

#[test]
fn altimeter_offset_is_readmitted() {
    // From t = 4 s the sonar reads 0.3 m short (it now sees the robot's plate). With the
    // camera size disabled nothing else pins the height, so the filter must accept the new
    // level after a run of gate rejections instead of rejecting the altimeter forever.
    let mut p = params();
    p.camera.size_enabled = false;
    let h = 1.0 / IMU_HZ;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (x0, p0) = nominal_start();
    let mut truth = OwnModelTruth::new(&p, x0);
    let mut ekf = Ekf::new(&p, &camera(), TAG_SIZE_M, PLATE_HEIGHT_M).unwrap();
    let mut u = truth.control(None);
    ekf.predict_imu(0.0, u.gyro_radps, acc(&u), None).unwrap();
    ekf.reset_to(0.0, &x0, &p0);
    let mut late_gated = 0;
    for k in 1..=1200 {
        truth.step(&mut rng, &u, h);
        let t = k as f64 * h;
        u = truth.control(None);
        ekf.predict_imu(t, u.gyro_radps, acc(&u), None).unwrap();
        if k % 4 == 0 {
            let m = truth.camera(&mut rng, &p);
            ekf.fuse_camera(t, &m);
        }
        if k % 6 == 0 {
            let offset = if t >= 4.0 { -0.3 } else { 0.0 };
            let o = ekf.fuse_altimeter(t, truth.altimeter(&mut rng, &p) + offset);
            if t >= 6.0 && !o.fused() {
                late_gated += 1;
            }
        }
    }
    let c = ekf.status().counters;
    println!(
        "altimeter offset: gated {}, forced {}, gated after 2 s {late_gated}",
        c.rejected(Source::Altimeter, Rejection::Gate),
        c.forced_readmissions
    );
    assert!(c.forced_readmissions >= 1);
    // 10 rejections before the re-admission, then the new level is accepted.
    assert!(
        late_gated <= 2,
        "{late_gated} readings gated after the new level settled"
    );
    // The estimate follows the altimeter: 0.3 m lower (p_z 0.3 m less negative) than the
    // truth; 5 cm allows for the camera's weak pull on the height.
    let e = ekf.estimate();
    assert!(
        ((e.x[PZ] - truth.x[PZ]) - 0.3).abs() < 0.05,
        "{} vs {}",
        e.x[PZ],
        truth.x[PZ]
    );
}
