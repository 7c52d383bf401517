//! The EKF's model pieces: analytic vs numerical `A` and `G`, the numerical camera Jacobian
//! against an analytic chain rule and Richardson-extrapolated differences, the exact camera
//! model against an independent NED projection (heading and size conventions), the
//! small-angle models, the altimeter model, initialisation inverses, the LPF and the
//! parameter file.

use crate::support::estimate::*;
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use std::path::Path;
use tagloop::camera::{Camera, Distortion, Mount};
use tagloop::estimate::beard9;
use tagloop::estimate::camera_model::{
    heading_from_points, heading_innovation, size_from_corners, CameraModel, ZHEADING, ZSIZE, ZU,
    ZV,
};
use tagloop::estimate::{fuse_altimeter, *};
use tagloop::frames;

fn random_state(rng: &mut ChaCha8Rng) -> State {
    let mut x = State::zeros();
    x[PX] = rng.gen_range(-1.0..1.0);
    x[PY] = rng.gen_range(-1.0..1.0);
    x[PZ] = rng.gen_range(-5.0..-1.5);
    for i in [VX, VY, VZ] {
        x[i] = rng.gen_range(-2.0..2.0);
    }
    x[PHI] = rng.gen_range(-0.4..0.4);
    x[THETA] = rng.gen_range(-0.4..0.4);
    x[PSI] = rng.gen_range(-PI..PI);
    x
}

fn random_input(rng: &mut ChaCha8Rng, ff: bool) -> Input {
    Input {
        gyro_radps: Vector3::new(
            rng.gen_range(-2.0..2.0),
            rng.gen_range(-2.0..2.0),
            rng.gen_range(-2.0..2.0),
        ),
        accel_z_mps2: rng.gen_range(-15.0..-5.0),
        target: ff.then(|| TargetFeedforward {
            speed_mps: rng.gen_range(0.0..2.0),
            accel_mps2: rng.gen_range(-1.0..1.0),
            yaw_rate_radps: rng.gen_range(-1.0..1.0),
        }),
    }
}

fn models() -> Vec<Model> {
    let mut v = Vec::new();
    for form in [ModelForm::Full, ModelForm::SmallAngle] {
        for frame_rotation in [false, true] {
            v.push(Model {
                form,
                frame_rotation,
                gravity_mps2: 9.81,
            });
        }
    }
    v
}

#[test]
fn analytic_a_matches_numerical() {
    // Central differences with h = 1e-6 have truncation error ~h^2 |f'''| ~ 1e-11 and
    // round-off ~1e-16 |f| / h ~ 1e-9 for |f| ~ 10, far inside the 1e-6 bound.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for m in models() {
        for ff in [false, true] {
            for _ in 0..200 {
                let x = random_state(&mut rng);
                let u = random_input(&mut rng, ff);
                let a = beard9::jacobian_a(&m, &x, &u);
                let an = beard9::jacobian_a_numerical(&m, &x, &u, 1e-6);
                let err = (a - an).abs().max();
                assert!(err < 1e-6, "{m:?} ff={ff}: |A - A_num| = {err}\n{a}\n{an}");
            }
        }
    }
}

#[test]
fn errata_sign_of_last_row_theta_entry() {
    // Errata item 2: d/dtheta of (q s_phi + r c_phi)/c_theta is +(q s_phi + r c_phi) s_theta /
    // c_theta^2; the printed -(...) t_theta / c_theta has the opposite sign.
    let m = Model {
        form: ModelForm::Full,
        frame_rotation: false,
        gravity_mps2: 9.81,
    };
    let mut x = State::zeros();
    x[PHI] = 0.2;
    x[THETA] = 0.3;
    let u = Input {
        gyro_radps: Vector3::new(0.0, 0.5, 0.7),
        accel_z_mps2: -9.81,
        target: None,
    };
    let a = beard9::jacobian_a(&m, &x, &u);
    let (sp, cp) = 0.2f64.sin_cos();
    let (st, ct) = 0.3f64.sin_cos();
    let corrected = (0.5 * sp + 0.7 * cp) * st / (ct * ct);
    assert!((a[(PSI, THETA)] - corrected).abs() < 1e-15);
    assert!(a[(PSI, THETA)] > 0.0, "printed sign would be negative");
}

#[test]
fn input_jacobian_matches_numerical() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for m in models() {
        for _ in 0..100 {
            let x = random_state(&mut rng);
            let u = random_input(&mut rng, false);
            let g = beard9::jacobian_g(&m, &x, &u);
            let h = 1e-6;
            for j in 0..4 {
                let (mut up, mut um) = (u, u);
                if j < 3 {
                    up.gyro_radps[j] += h;
                    um.gyro_radps[j] -= h;
                } else {
                    up.accel_z_mps2 += h;
                    um.accel_z_mps2 -= h;
                }
                let col = (beard9::f(&m, &x, &up) - beard9::f(&m, &x, &um)) / (2.0 * h);
                let err = (col - g.column(j)).abs().max();
                assert!(err < 1e-6, "{m:?} input {j}: {err}");
            }
        }
    }
}

#[test]
fn feedforward_is_the_target_motion_in_vehicle_1() {
    // m_dot^v1 = R_v^v1(psi) V_t (cos psi_t, sin psi_t) and m_ddot^v1 = R_v^v1(psi) m_ddot^i
    // for psi_rel = psi - psi_t.
    let t = TargetFeedforward {
        speed_mps: 1.3,
        accel_mps2: 0.4,
        yaw_rate_radps: 0.6,
    };
    for &(psi, psi_t) in &[(0.3, 1.2), (-2.0, 2.5), (3.0, -3.0)] {
        let r = frames::vehicle1_from_vehicle(psi);
        let (s, c) = f64::sin_cos(psi_t);
        let vel_i = Vector3::new(t.speed_mps * c, t.speed_mps * s, 0.0);
        let acc_i = Vector3::new(
            t.accel_mps2 * c - t.speed_mps * t.yaw_rate_radps * s,
            t.accel_mps2 * s + t.speed_mps * t.yaw_rate_radps * c,
            0.0,
        );
        let psi_rel = psi - psi_t;
        let v = t.velocity_v1(psi_rel);
        let (a, _) = t.accel_v1(psi_rel);
        let (v1, a1) = (r * vel_i, r * acc_i);
        assert!((v[0] - v1.x).abs() < 1e-12 && (v[1] - v1.y).abs() < 1e-12);
        assert!((a[0] - a1.x).abs() < 1e-12 && (a[1] - a1.y).abs() < 1e-12);
    }
}

/// A camera with a mounting offset and tilt (and optionally distortion) to exercise the
/// full projection.
fn mounted_camera(distorted: bool) -> Camera {
    let k = camera().k;
    let d = if distorted {
        Distortion {
            k1: -0.15,
            k2: 0.03,
            p1: 0.001,
            p2: -0.0005,
        }
    } else {
        Distortion::default()
    };
    Camera::new(
        k,
        d,
        &Mount {
            offset_m: [0.05, -0.02, 0.08],
            tilt_deg: [2.0, -3.0, 1.5],
        },
    )
}

fn d_rot_x(phi: f64) -> Matrix3<f64> {
    let (s, c) = phi.sin_cos();
    Matrix3::new(0.0, 0.0, 0.0, 0.0, -s, c, 0.0, -c, -s)
}

fn d_rot_y(theta: f64) -> Matrix3<f64> {
    let (s, c) = theta.sin_cos();
    Matrix3::new(-s, 0.0, -c, 0.0, 0.0, 0.0, c, 0.0, -s)
}

#[test]
fn numerical_pixel_jacobian_matches_analytic_chain_rule() {
    // Centre pixel of an undistorted camera: u = fx X/Z + cx, v = fy Y/Z + cy with
    // (X, Y, Z) = R_b^c (R_phi R_theta (-p) - offset). Agreement to 1e-6 relative: the
    // central-difference truncation error at 1e-4 m / 1e-5 rad steps is ~1e-8 relative.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let cam = mounted_camera(false);
    let model = CameraModel::new(&cam, TAG_SIZE_M, CameraModelForm::Exact);
    for _ in 0..200 {
        let mut x = random_state(&mut rng);
        x[PX] *= 0.5;
        x[PY] *= 0.5;
        let (_, jac) = model.predict_with_jacobian(&x, 1e-4, 1e-5).unwrap();
        let (phi, theta) = (x[PHI], x[THETA]);
        let p = Vector3::new(x[PX], x[PY], x[PZ]);
        let rbc = cam.camera_from_body;
        let pc = rbc * (frames::body_from_vehicle1(phi, theta) * (-p) - cam.offset_b);
        let (xx, yy, zz) = (pc.x, pc.y, pc.z);
        let du = Vector3::new(cam.k.fx / zz, 0.0, -cam.k.fx * xx / (zz * zz));
        let dv = Vector3::new(0.0, cam.k.fy / zz, -cam.k.fy * yy / (zz * zz));
        let dpc_dp = -(rbc * frames::body_from_vehicle1(phi, theta));
        let dpc_dphi = rbc * d_rot_x(phi) * frames::rot_y(theta) * (-p);
        let dpc_dtheta = rbc * frames::rot_x(phi) * d_rot_y(theta) * (-p);
        for (col, dpc) in [
            (PX, dpc_dp.column(0).into_owned()),
            (PY, dpc_dp.column(1).into_owned()),
            (PZ, dpc_dp.column(2).into_owned()),
            (PHI, dpc_dphi),
            (THETA, dpc_dtheta),
        ] {
            for (row, dpix) in [(ZU, du), (ZV, dv)] {
                let a = dpix.dot(&dpc);
                let n = jac[(row, col)];
                assert!(
                    (a - n).abs() <= 1e-6 * a.abs().max(1.0),
                    "row {row} col {col}: analytic {a} numerical {n}"
                );
            }
        }
        // The centre does not depend on the relative heading or the velocity.
        for col in [VX, VY, VZ, PSI] {
            assert!(jac[(ZU, col)].abs() < 1e-6 && jac[(ZV, col)].abs() < 1e-6);
        }
    }
}

#[test]
fn numerical_jacobian_matches_richardson_differences() {
    // Heading and size rows (and the distorted camera) against Richardson-extrapolated
    // central differences of the projection with 10x larger steps (error O(h^4)).
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for distorted in [false, true] {
        let model = CameraModel::new(
            &mounted_camera(distorted),
            TAG_SIZE_M,
            CameraModelForm::Exact,
        );
        for _ in 0..100 {
            let mut x = random_state(&mut rng);
            x[PX] *= 0.5;
            x[PY] *= 0.5;
            let (_, jac) = model.predict_with_jacobian(&x, 1e-4, 1e-5).unwrap();
            for (col, h) in [
                (PX, 1e-3),
                (PY, 1e-3),
                (PZ, 1e-3),
                (PHI, 1e-4),
                (THETA, 1e-4),
                (PSI, 1e-4),
            ] {
                let cd = |h: f64| {
                    let (mut xp, mut xm) = (x, x);
                    xp[col] += h;
                    xm[col] -= h;
                    let (zp, zm) = (model.predict(&xp).unwrap(), model.predict(&xm).unwrap());
                    let mut d = (zp - zm) / (2.0 * h);
                    d[ZHEADING] = frames::wrap_angle(zp[ZHEADING] - zm[ZHEADING]) / (2.0 * h);
                    d
                };
                let rich = (cd(h / 2.0) * 4.0 - cd(h)) / 3.0;
                for row in 0..4 {
                    let (a, n) = (rich[row], jac[(row, col)]);
                    assert!(
                        (a - n).abs() <= 1e-6 * a.abs().max(1.0),
                        "distorted={distorted} row {row} col {col}: {a} vs {n}"
                    );
                }
            }
        }
    }
}

/// Independent projection of the tag from NED poses (not through the vehicle-1 derivation):
/// returns (centre, heading, size) from the four projected corners, the heading measured
/// from the centre to the middle of the top (forward) edge.
fn project_from_ned(
    cam: &Camera,
    quad_ned: Vector3<f64>,
    phi: f64,
    theta: f64,
    psi: f64,
    tag_ned: Vector3<f64>,
    psi_t: f64,
) -> ([f64; 2], f64, f64) {
    let r = frames::body_from_vehicle(phi, theta, psi);
    let fwd = Vector3::new(psi_t.cos(), psi_t.sin(), 0.0) * (TAG_SIZE_M / 2.0);
    let right = Vector3::new(-psi_t.sin(), psi_t.cos(), 0.0) * (TAG_SIZE_M / 2.0);
    let proj = |pt: Vector3<f64>| cam.project_body(&(r * (pt - quad_ned))).unwrap();
    let center = proj(tag_ned);
    let fl = proj(tag_ned + fwd - right);
    let fr = proj(tag_ned + fwd + right);
    let br = proj(tag_ned - fwd + right);
    let bl = proj(tag_ned - fwd - right);
    let top = [(fl[0] + fr[0]) / 2.0, (fl[1] + fr[1]) / 2.0];
    (
        center,
        heading_from_points(center, top),
        size_from_corners(&[fl, fr, br, bl]),
    )
}

#[test]
fn exact_model_matches_independent_ned_projection() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for distorted in [false, true] {
        let cam = mounted_camera(distorted);
        let model = CameraModel::new(&cam, TAG_SIZE_M, CameraModelForm::Exact);
        for _ in 0..200 {
            let tag = Vector3::new(rng.gen_range(-5.0..5.0), rng.gen_range(-5.0..5.0), -0.3);
            let psi_t = rng.gen_range(-PI..PI);
            let (phi, theta, psi) = (
                rng.gen_range(-0.3..0.3),
                rng.gen_range(-0.3..0.3),
                rng.gen_range(-PI..PI),
            );
            let quad = tag
                + Vector3::new(
                    rng.gen_range(-0.8..0.8),
                    rng.gen_range(-0.8..0.8),
                    rng.gen_range(-5.0..-2.0),
                );
            let p = frames::vehicle1_from_vehicle(psi) * (quad - tag);
            let x = State::from_column_slice(&[
                p.x,
                p.y,
                p.z,
                0.0,
                0.0,
                0.0,
                phi,
                theta,
                frames::wrap_angle(psi - psi_t),
            ]);
            let z = model.predict(&x).unwrap();
            let (c, h, s) = project_from_ned(&cam, quad, phi, theta, psi, tag, psi_t);
            assert!((z[ZU] - c[0]).abs() < 1e-9 && (z[ZV] - c[1]).abs() < 1e-9);
            assert!(heading_innovation(z[ZHEADING], h).abs() < 1e-9);
            assert!((z[ZSIZE] - s).abs() < 1e-9);
        }
    }
}

#[test]
fn heading_convention_level_quadrotor() {
    // A level quadrotor with yaw psi over a robot with heading psi_t sees psi_t - psi
    // (wrapped), i.e. -psi_rel; the tag's forward direction pointing along body x appears
    // along image -y (heading 0), along body y (right) as image +x (heading +pi/2).
    let model = CameraModel::new(&camera(), TAG_SIZE_M, CameraModelForm::Exact);
    for &(psi, psi_t) in &[
        (0.0, 0.0),
        (0.0, PI / 2.0),
        (0.3, -0.4),
        (3.0, -3.0),
        (-2.5, 2.9),
        (1.0, 1.0 + PI - 1e-6),
    ] {
        let x = State::from_column_slice(&[
            0.1,
            -0.2,
            -3.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            frames::wrap_angle(psi - psi_t),
        ]);
        let z = model.predict(&x).unwrap();
        let expected = frames::wrap_angle(psi_t - psi);
        assert!(
            heading_innovation(z[ZHEADING], expected).abs() < 1e-9,
            "psi {psi} psi_t {psi_t}: {} vs {expected}",
            z[ZHEADING]
        );
        assert!(z[ZHEADING] > -PI && z[ZHEADING] <= PI);
    }
    let x = State::from_column_slice(&[0.0, 0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, -PI / 2.0]);
    let z = model.predict(&x).unwrap();
    assert!((z[ZHEADING] - PI / 2.0).abs() < 1e-9);
}

#[test]
fn size_looking_straight_down_is_f_s_over_h() {
    // A plane parallel to the image plane projects with scale f / Z, so the quad's area is
    // exactly (f S / h)^2.
    let model = CameraModel::new(&camera(), TAG_SIZE_M, CameraModelForm::Exact);
    for &(h, psi) in &[(1.0, 0.0), (3.0, 0.7), (6.5, -2.0)] {
        let x = State::from_column_slice(&[0.0, 0.0, -h, 0.0, 0.0, 0.0, 0.0, 0.0, psi]);
        let z = model.predict(&x).unwrap();
        let expect = camera().k.fx * TAG_SIZE_M / h;
        assert!((z[ZSIZE] - expect).abs() < 1e-9, "{} vs {expect}", z[ZSIZE]);
    }
}

#[test]
fn small_angle_model_agrees_to_first_order() {
    // Level quadrotor: the small-angle and exact models coincide, and so do their first
    // derivatives (the small-angle model is the first-order expansion in phi, theta).
    let exact = CameraModel::new(&camera(), TAG_SIZE_M, CameraModelForm::Exact);
    let small = CameraModel::new(&camera(), TAG_SIZE_M, CameraModelForm::SmallAngle);
    let x = State::from_column_slice(&[0.3, -0.4, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5]);
    let (ze, je) = exact.predict_with_jacobian(&x, 1e-4, 1e-5).unwrap();
    let (zs, js) = small.predict_with_jacobian(&x, 1e-4, 1e-5).unwrap();
    assert!((ze[ZU] - zs[ZU]).abs() < 1e-9 && (ze[ZV] - zs[ZV]).abs() < 1e-9);
    assert!((ze[ZHEADING] - zs[ZHEADING]).abs() < 1e-9);
    for col in [PX, PY, PZ, PHI, THETA] {
        for row in [ZU, ZV] {
            let (a, b) = (je[(row, col)], js[(row, col)]);
            assert!(
                (a - b).abs() < 1e-5 * a.abs().max(1.0),
                "{row},{col}: {a} {b}"
            );
        }
    }
    // Tilted by 5 deg the models differ (second order): about 0.5 px at 3 m.
    let mut xt = x;
    xt[PHI] = 0.087;
    xt[THETA] = -0.087;
    let (a, b) = (exact.predict(&xt).unwrap(), small.predict(&xt).unwrap());
    let d = ((a[ZU] - b[ZU]).powi(2) + (a[ZV] - b[ZV]).powi(2)).sqrt();
    assert!(d > 0.05 && d < 20.0, "small-angle error {d} px");
}

#[test]
fn altimeter_model_and_jacobian() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for _ in 0..100 {
        let x = random_state(&mut rng);
        let y = fuse_altimeter::predict(&x, 0.3).unwrap();
        let expect = (-x[PZ] + 0.3) / (x[PHI].cos() * x[THETA].cos());
        assert!((y - expect).abs() < 1e-12);
        let hj = fuse_altimeter::jacobian(&x, 0.3).unwrap();
        for j in 0..9 {
            let (mut xp, mut xm) = (x, x);
            xp[j] += 1e-6;
            xm[j] -= 1e-6;
            let n = (fuse_altimeter::predict(&xp, 0.3).unwrap()
                - fuse_altimeter::predict(&xm, 0.3).unwrap())
                / 2e-6;
            assert!((n - hj[j]).abs() < 1e-6, "col {j}: {n} vs {}", hj[j]);
        }
    }
    // Level over a plate at ground level it is eq. (54), y = -p_z.
    let x = State::from_column_slice(&[0.0, 0.0, -2.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(fuse_altimeter::predict(&x, 0.0), Some(2.5));
}

#[test]
fn initialisation_inverts_the_projection() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let model = CameraModel::new(&mounted_camera(true), TAG_SIZE_M, CameraModelForm::Exact);
    for _ in 0..100 {
        let mut x = random_state(&mut rng);
        x[PX] *= 0.5;
        x[PY] *= 0.5;
        let z = model.predict(&x).unwrap();
        let p = model
            .position_from_height(x[PHI], x[THETA], [z[ZU], z[ZV]], -x[PZ])
            .unwrap();
        let err = (p - Vector3::new(x[PX], x[PY], x[PZ])).norm();
        // The distortion inverse is iterative (~1e-12 in normalised coordinates).
        assert!(err < 1e-8, "from height: {err}");
        let ps = model
            .position_from_size(x[PHI], x[THETA], [z[ZU], z[ZV]], z[ZSIZE])
            .unwrap();
        // The small-patch area formula is second order in S / range (0.4 m at >= 1.5 m,
        // (S / range)^2 < 7 %), plus the variation of the distortion across the tag.
        let range = x.fixed_rows::<3>(0).norm();
        let rel = (ps - Vector3::new(x[PX], x[PY], x[PZ])).norm() / range;
        assert!(rel < 0.03, "from size: {rel}");
        let psi = model.psi_rel_from_heading(&x, z[ZHEADING]);
        assert!(
            heading_innovation(psi, x[PSI]).abs() < 1e-9,
            "{psi} vs {}",
            x[PSI]
        );
    }
    // Undistorted, level, directly above: the size gives the exact range.
    let ideal = CameraModel::new(&camera(), TAG_SIZE_M, CameraModelForm::Exact);
    let x = State::from_column_slice(&[0.0, 0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2]);
    let z = ideal.predict(&x).unwrap();
    let p = ideal
        .position_from_size(0.0, 0.0, [z[ZU], z[ZV]], z[ZSIZE])
        .unwrap();
    assert!((p - Vector3::new(0.0, 0.0, -3.0)).norm() < 1e-9);
}

#[test]
fn lpf_exact_for_variable_periods() {
    // Step input: y(t) = 1 - e^{-a t} at every sample, whatever the sample spacing.
    let mut f = Lpf::new(2.0);
    let a = 2.0 * PI * 2.0;
    f.update(0.0, 0.0);
    let mut t = 0.0;
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..200 {
        t += rng.gen_range(0.001..0.03);
        let y = f.update(t, 1.0);
        assert!((y - (1.0 - (-a * t).exp())).abs() < 1e-12, "t {t}");
    }
    // Non-finite samples and repeated times do not change the output.
    let y0 = f.output().unwrap();
    assert_eq!(f.update(t + 0.01, f64::NAN), y0);
    assert_eq!(f.update(f64::INFINITY, 1.0), y0);
    assert_eq!(f.update(t, 5.0), y0);
    let mut f3 = Lpf3::new(20.0);
    f3.update(0.0, &Vector3::new(1.0, 2.0, 3.0));
    f3.update(0.01, &Vector3::new(f64::NAN, 0.0, 0.0));
    assert_eq!(f3.output(), Some(Vector3::new(1.0, 2.0, 3.0)));
}

/// Numbers of two JSON trees equal to a relative 1e-12.
fn json_close(a: &serde_json::Value, b: &serde_json::Value, path: &str) {
    use serde_json::Value as V;
    match (a, b) {
        (V::Number(x), V::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                (x - y).abs() <= 1e-12 * x.abs().max(y.abs()),
                "{path}: {x} vs {y}"
            );
        }
        (V::Array(x), V::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}");
            for (i, (u, v)) in x.iter().zip(y).enumerate() {
                json_close(u, v, &format!("{path}[{i}]"));
            }
        }
        (V::Object(x), V::Object(y)) => {
            assert_eq!(x.len(), y.len(), "{path}");
            for (k, u) in x {
                json_close(u, &y[k], &format!("{path}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}

#[test]
fn shipped_parameters_are_derived_from_sensors_toml() {
    // Read the sensor noise from models/sensors.toml itself, derive the defaults, compare
    // with the shipped estimator.toml.
    let text = tagloop::params::embedded("sensors.toml").unwrap();
    let v: toml::Value = toml::from_str(text).unwrap();
    let f = |t: &str, k: &str| -> f64 {
        let x = &v[t][k];
        x.as_array()
            .map(|a| a[0].as_float().unwrap())
            .or_else(|| x.as_float())
            .unwrap()
    };
    let s = SensorNoise {
        gyro_noise_density: f("gyro", "noise_density_radps_per_sqrt_hz"),
        gyro_bias_random_walk: f("gyro", "bias_random_walk_radps2_per_sqrt_hz"),
        gyro_turn_on_bias_sigma: f("gyro", "turn_on_bias_sigma_radps"),
        accel_noise_density: f("accel", "noise_density_mps2_per_sqrt_hz"),
        accel_bias_random_walk: f("accel", "bias_random_walk_mps3_per_sqrt_hz"),
        accel_turn_on_bias_sigma: f("accel", "turn_on_bias_sigma_mps2"),
        altimeter_noise_m: f("altimeter", "noise_m"),
        altimeter_min_range_m: f("altimeter", "min_range_m"),
        altimeter_max_range_m: f("altimeter", "max_range_m"),
    };
    assert_eq!(s, SensorNoise::SHIPPED);
    let derived = serde_json::to_value(EstimatorParams::from_sensor_noise(&s)).unwrap();
    let shipped = serde_json::to_value(EstimatorParams::load_default().unwrap()).unwrap();
    json_close(&derived, &shipped, "estimator");
    let also = serde_json::to_value(EstimatorParams::default()).unwrap();
    json_close(&also, &shipped, "default");
}

/// The specific-force update's drag per unit mass is the shipped airframe's rotor and frame
/// drag divided by its mass (body x and y): the estimator predicts what the truth applies.
#[test]
fn shipped_drag_model_is_the_airframes() {
    let a = tagloop::dynamics::Airframe::default_model().unwrap();
    let sf = EstimatorParams::default().specific_force;
    for i in 0..2 {
        let lin = a.aero.rotor_drag_n_per_mps[i] / a.mass_kg;
        let quad = a.aero.frame_drag_n_per_mps2[i] / a.mass_kg;
        assert!(
            (sf.drag_linear_per_s[i] - lin).abs() < 1e-12,
            "axis {i}: {lin}"
        );
        assert!(
            (sf.drag_quadratic_per_m[i] - quad).abs() < 1e-12,
            "axis {i}: {quad}"
        );
    }
    // The reference airframe's estimator file predicts none.
    let text = tagloop::params::embedded("estimator-reference.toml").unwrap();
    let r: EstimatorParams =
        tagloop::params::parse(text, Path::new("estimator-reference.toml")).unwrap();
    assert!(!r.specific_force.models_drag());
}

#[test]
fn parameter_errors_name_the_field() {
    let text = tagloop::params::embedded("estimator.toml")
        .unwrap()
        .replace("pixel_sigma_px = 0.5", "pixel_sigma_px = -0.5");
    let err = tagloop::params::parse::<EstimatorParams>(&text, Path::new("estimator.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("camera.pixel_sigma_px"), "{err}");
    let text = tagloop::params::embedded("estimator.toml")
        .unwrap()
        .replace("max_delay_s = 0.25", "max_delay_s = 0.5");
    let err = tagloop::params::parse::<EstimatorParams>(&text, Path::new("estimator.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("timing.max_delay_s"), "{err}");
}
