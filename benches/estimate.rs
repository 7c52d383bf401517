//! EKF timings: one prediction sub-step, one camera update including the numerical
//! Jacobian, and the re-propagation of 100 ms of 120 Hz IMU after a delayed frame.
//!
//! `cargo bench --no-default-features --bench estimate`
//!
//! Each benchmark runs twice: `wall/...` with criterion's wall clock, and `cpu/...` timed with
//! the thread's CPU clock (`CLOCK_THREAD_CPUTIME_ID`), which is what to read on a shared
//! machine where the wall clock includes time the benchmark thread spent descheduled.
// criterion_group! defines public functions without doc comments.
#![allow(missing_docs)]

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use std::time::{Duration, Instant};
use tagloop::camera::{Camera, CameraParams};
use tagloop::estimate::beard9;
use tagloop::estimate::imu_bias;
use tagloop::estimate::imu_scale;
use tagloop::estimate::*;

/// The shipped camera (`models/camera.toml`).
fn camera() -> Camera {
    CameraParams::default()
        .camera()
        .expect("the shipped camera")
}

fn state() -> (State, Cov) {
    let x = State::from_column_slice(&[0.1, -0.2, -3.0, 0.05, 0.02, 0.0, 0.03, -0.02, 0.4]);
    let mut p = Cov::identity() * 1e-3;
    p[(PX, VX)] = 2e-4;
    p[(VX, PX)] = 2e-4;
    (x, p)
}

fn input(t: f64) -> Input {
    Input {
        gyro_radps: Vector3::new(0.01 * t.sin(), 0.01 * t.cos(), 0.05 * (0.5 * t).sin()),
        accel_z_mps2: -9.81,
        target: None,
    }
}

/// A filter (`model`) with a fix and 0.5 s of history at 120 Hz, ending at `t_end`.
fn warm_filter(t_end: f64, model: FilterModel) -> Ekf {
    let mut p = EstimatorParams::load_default().unwrap();
    p.model = model;
    let mut f = Ekf::new(&p, &camera(), 0.4, 0.3).unwrap();
    let (x, cov) = state();
    let t0 = t_end - 0.5;
    let u = input(t0);
    f.predict_imu(
        t0,
        u.gyro_radps,
        Vector3::new(0.0, 0.0, u.accel_z_mps2),
        None,
    )
    .unwrap();
    f.reset_to(t0, &x, &cov);
    for k in 1..=60 {
        imu_step(&mut f, t0 + k as f64 / 120.0);
    }
    f
}

/// One 120 Hz IMU sample of [`input`] at `t`.
fn imu_step(f: &mut Ekf, t: f64) {
    let u = input(t);
    f.predict_imu(
        t,
        u.gyro_radps,
        Vector3::new(0.0, 0.0, u.accel_z_mps2),
        None,
    )
    .unwrap();
}

/// A frame of a quadrotor holding the state of [`state`], with +-0.3 px of alternating noise.
fn measurement(f: &Ekf, k: u64) -> CameraMeasurement {
    let z = f.camera_model().predict(&state().0).unwrap();
    let n = if k.is_multiple_of(2) { 0.3 } else { -0.3 };
    CameraMeasurement {
        center_px: [z[0] + n, z[1] - n],
        heading_rad: Some(z[2] + 0.01 * n),
        size_px: Some(z[3] + n),
    }
}

/// CPU time consumed by the calling thread.
fn thread_cpu() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

/// Which clock times a benchmark.
#[derive(Clone, Copy)]
enum Clock {
    Wall,
    Cpu,
}

impl Clock {
    fn now(self) -> Duration {
        match self {
            Clock::Wall => WALL_ORIGIN.with(|o| o.elapsed()),
            Clock::Cpu => thread_cpu(),
        }
    }
    fn name(self) -> &'static str {
        match self {
            Clock::Wall => "wall",
            Clock::Cpu => "cpu",
        }
    }
    /// Cost of one `now()` pair, subtracted from per-call timings.
    fn overhead(self) -> Duration {
        let n = 2000;
        let t0 = self.now();
        for _ in 0..n {
            black_box(self.now());
        }
        (self.now() - t0) / n
    }
}

thread_local! {
    static WALL_ORIGIN: Instant = Instant::now();
}

fn benches(c: &mut Criterion) {
    let params = EstimatorParams::load_default().unwrap();
    let model = Model {
        form: params.prediction.model,
        frame_rotation: params.prediction.frame_rotation,
        gravity_mps2: params.prediction.gravity_mps2,
    };
    let (x0, p0) = state();
    let u = input(0.0);
    let cam = CameraModel::new(&camera(), 0.4, CameraModelForm::Exact);

    for clock in [Clock::Wall, Clock::Cpu] {
        let name = |s: &str| format!("{}/{s}", clock.name());
        c.bench_function(&name("predict_substep (f, A, Q, Phi P Phi^T + Q h)"), |b| {
            b.iter_custom(|iters| {
                let (mut x, mut p) = (x0, p0);
                let t0 = clock.now();
                for _ in 0..iters {
                    beard9::propagate(
                        &model,
                        &params.process_noise,
                        &mut x,
                        &mut p,
                        &u,
                        1.0 / 120.0,
                    );
                    black_box(&x);
                }
                clock.now() - t0
            })
        });

        let xb = {
            let mut x = imu_bias::StateB::zeros();
            x.fixed_rows_mut::<9>(0).copy_from(&x0);
            x
        };
        let pb = {
            let mut p = imu_bias::CovB::identity() * 1e-4;
            p.fixed_view_mut::<9, 9>(0, 0).copy_from(&p0);
            p
        };
        let ub = ImuInput {
            gyro_radps: u.gyro_radps,
            accel_mps2: Vector3::new(0.1, -0.05, u.accel_z_mps2),
            target: None,
        };
        // Euler (the name kept from before) and the shipped `integration = "midpoint"` (one
        // more evaluation of f for the mean).
        for (label, integration) in [
            (
                "predict_substep imu_bias (15 states)",
                MeanIntegration::Euler,
            ),
            (
                "predict_substep imu_bias midpoint (15 states, shipped)",
                MeanIntegration::Midpoint,
            ),
        ] {
            c.bench_function(&name(label), |b| {
                b.iter_custom(|iters| {
                    let (mut x, mut p) = (xb, pb);
                    let t0 = clock.now();
                    for _ in 0..iters {
                        imu_bias::propagate_with(
                            &model,
                            &params.process_noise,
                            &params.imu_bias,
                            &mut x,
                            &mut p,
                            &ub,
                            1.0 / 120.0,
                            integration,
                        );
                        black_box(&x);
                    }
                    clock.now() - t0
                })
            });
        }

        // The scale-factor option ([imu_scale], 17 states).
        let scale_params = {
            let mut p = params.clone();
            p.imu_scale.enabled = true;
            p.imu_scale.gyro_z_sigma = 0.002;
            p.imu_scale.accel_z_sigma = 0.002;
            p
        };
        let xs = {
            let mut x = imu_scale::StateS::zeros();
            x.fixed_rows_mut::<15>(0).copy_from(&xb);
            x[imu_scale::SGZ] = 0.001;
            x[imu_scale::SAZ] = -0.001;
            x
        };
        let ps = {
            let mut p = imu_scale::CovS::identity() * 4e-6;
            p.fixed_view_mut::<15, 15>(0, 0).copy_from(&pb);
            p
        };
        c.bench_function(&name("predict_substep imu_scale (17 states)"), |b| {
            b.iter_custom(|iters| {
                let (mut x, mut p) = (xs, ps);
                let t0 = clock.now();
                for _ in 0..iters {
                    imu_scale::propagate(&model, &scale_params, &mut x, &mut p, &ub, 1.0 / 120.0);
                    black_box(&x);
                }
                clock.now() - t0
            })
        });

        for fm in [FilterModel::Beard9, FilterModel::ImuBias] {
            let name = |s: &str| format!("{}/{:?}/{s}", clock.name(), fm);
            c.bench_function(
                &name("predict_imu (one 120 Hz sample, with history)"),
                |b| {
                    b.iter_custom(|iters| {
                        let mut f = warm_filter(1.0, fm);
                        let mut t = 1.0;
                        let t0 = clock.now();
                        for _ in 0..iters {
                            t += 1.0 / 120.0;
                            imu_step(&mut f, t);
                        }
                        clock.now() - t0
                    })
                },
            );

            // The filter runs on: before each timed call an IMU sample advances it by 1/120 s
            // and a fresh frame is made (untimed), so the history is in its steady state (no
            // reallocation, warm caches) as in the closed loop.
            let timed_frames = |delay_s: f64| {
                move |iters: u64| {
                    let overhead = clock.overhead();
                    let mut f = warm_filter(1.0, fm);
                    let mut t = 1.0;
                    let mut total = Duration::ZERO;
                    for k in 0..iters {
                        t += 1.0 / 120.0;
                        imu_step(&mut f, t);
                        let m = measurement(&f, k);
                        let start = clock.now();
                        let o = f.fuse_camera(t - delay_s, &m);
                        total += (clock.now() - start).saturating_sub(overhead);
                        assert!(o.fused(), "{o:?}");
                    }
                    total
                }
            };
            c.bench_function(
                &name("camera update on time (Jacobian, gates, Joseph)"),
                |b| b.iter_custom(timed_frames(0.0)),
            );
            c.bench_function(
                &name("camera update 100 ms late (+ re-propagation of 12 IMU samples)"),
                |b| b.iter_custom(timed_frames(0.1)),
            );
        }
        // The same through a lens with the imperfect recording's barrel distortion: the
        // projected corners, and the detector's line-fit corners (16 samples per edge at the
        // ~55 px tag here, 4 x 16 more projections per evaluation, 13 evaluations).
        let mut lens = camera();
        lens.distortion.k1 = -0.28;
        lens.distortion.k2 = 0.074;
        let lens_model = CameraModel::new(&lens, 0.4, CameraModelForm::Exact)
            .with_center_model(CenterModel::Diagonals);
        for (label, m) in [
            ("camera model + numerical Jacobian (exact)", cam),
            (
                "camera model + numerical Jacobian (exact, distorted, projected corners)",
                lens_model,
            ),
            (
                "camera model + numerical Jacobian (exact, distorted, line-fit corners)",
                lens_model.with_corner_model(CornerModel::LineFit),
            ),
        ] {
            c.bench_function(&name(label), |b| {
                b.iter_custom(|iters| {
                    let t0 = clock.now();
                    for _ in 0..iters {
                        black_box(m.predict_with_jacobian(black_box(&x0), 1e-4, 1e-5));
                    }
                    clock.now() - t0
                })
            });
        }
    }
}

criterion_group!(estimate, benches);
criterion_main!(estimate);
