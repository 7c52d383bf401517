//! The row loops' fast paths (plate interior in vector loops, chunks resolved without the
//! per-lane fallback, cell-edge lanes in blocks) against the reference path, which resolves
//! every pixel near the robot with the scalar per-pixel shading: bit for bit, on the landing
//! pad (both nested tags) from 3 m down to a few centimetres above the plate, tilted, yawed,
//! moving (motion blur), with and without noise, lens distortion and each antialiasing mode.

use tagloop::camera::{Antialias, CameraParams, QuadPose, Renderer, TargetParams, TargetPose};
use tagloop::params;

const PLATE_M: f64 = 0.3;

fn landing() -> TargetParams {
    params::load_embedded("target-landing.toml").unwrap()
}

/// Asserts that the fast and the reference renderers give the same bytes for `q`, `p`.
fn same(
    fast: &Renderer,
    reference: &Renderer,
    q: &QuadPose,
    p: &TargetPose,
    frame: u64,
    what: &str,
) {
    let (a, _) = fast.render(q, p, frame).unwrap();
    let (b, _) = reference.render(q, p, frame).unwrap();
    if let Some(i) = a.as_raw().iter().zip(b.as_raw()).position(|(x, y)| x != y) {
        let w = a.width() as usize;
        panic!(
            "{what}: pixel ({}, {}) is {} on the fast path, {} on the reference path",
            i % w,
            i / w,
            a.as_raw()[i],
            b.as_raw()[i]
        );
    }
}

fn camera(w: u32, h: u32, aa: Antialias, distort: bool, noise: bool) -> CameraParams {
    let mut cam = CameraParams::default();
    cam.intrinsics.width = w;
    cam.intrinsics.height = h;
    cam.render.antialias = aa;
    if !noise {
        cam = cam.without_noise();
    }
    if distort {
        cam.distortion.k1 = -0.12;
        cam.distortion.k2 = 0.03;
    }
    cam
}

/// Heights above the plate, m: far (tag small, outline in view), near (tag fills the
/// frame), very low (cells of tens of pixels, plate sides at the image edges).
const HEIGHTS_M: [f64; 7] = [2.7, 1.1, 0.5, 0.25, 0.1, 0.06, 0.03];

#[test]
fn landing_pad_fast_paths_equal_the_reference() {
    let t = landing();
    for (aa, distort, noise) in [
        (Antialias::Area, false, true),
        (Antialias::Area, true, false),
        (Antialias::Supersample, false, false),
        (Antialias::None, false, true),
    ] {
        let cam = camera(320, 240, aa, distort, noise);
        let fast = Renderer::new(&cam, &t, 4).unwrap();
        let reference = Renderer::new(&cam, &t, 4).unwrap().reference();
        for (k, &h) in HEIGHTS_M.iter().enumerate() {
            let k = k as f64;
            let q = QuadPose::at(
                nalgebra::Vector3::new(0.013 * k - 0.02, 0.007 - 0.011 * k, -(PLATE_M + h)),
                [0.04 * (k - 3.0), -0.03 * k + 0.05, 0.37 * k + 0.1],
            );
            let p = TargetPose::at(0.002 * k, -0.003, 0.21 * k);
            let what = format!("{aa:?} distort {distort} noise {noise} h {h}");
            same(&fast, &reference, &q, &p, k as u64, &what);
            // Motion blur: several instants, each with its own homographies.
            let q = q.moving(nalgebra::Vector3::new(0.8, -0.5, 0.3), [0.4, -0.3, 0.6]);
            let p = TargetPose {
                speed_mps: 1.0,
                turn_rate_rad_s: 0.2,
                ..p
            };
            same(
                &fast,
                &reference,
                &q,
                &p,
                k as u64 + 100,
                &format!("{what} moving"),
            );
        }
    }
}

/// The single-tag plate and the portable (non-AVX2) build of the fast paths, full size.
#[test]
fn single_tag_and_portable_fast_paths_equal_the_reference() {
    let t = TargetParams::default();
    let cam = CameraParams::default();
    let reference = Renderer::new(&cam, &t, 8).unwrap().reference();
    let fast = Renderer::new(&cam, &t, 8).unwrap();
    let portable = Renderer::new(&cam, &t, 8).unwrap().portable();
    for (k, h) in [3.0, 0.6, 0.08].into_iter().enumerate() {
        let q = QuadPose::level(0.03, -0.01, PLATE_M + h, 0.4 + k as f64);
        let p = TargetPose::at(0.0, 0.0, 0.1);
        same(&fast, &reference, &q, &p, k as u64, &format!("avx2 h {h}"));
        same(
            &portable,
            &reference,
            &q,
            &p,
            k as u64,
            &format!("portable h {h}"),
        );
    }
}

/// A robot whose box and shadow lie entirely behind the camera plane (the quadrotor tilted
/// away from a robot far beyond the horizon) is culled: the frame is the ground alone, the
/// same bytes as with the robot out of view in front of the camera (where its pixel box is
/// empty and every pixel takes the ground path on both renderers).
#[test]
fn robot_behind_the_camera_is_culled_to_the_ground_alone() {
    let t = TargetParams::default();
    for distort in [false, true] {
        let cam = camera(320, 240, Antialias::Area, distort, true);
        let fast = Renderer::new(&cam, &t, 5).unwrap();
        let reference = Renderer::new(&cam, &t, 5).unwrap().reference();
        let tilt = 20f64.to_radians();
        for (k, (n, e)) in [(1.0e5f64, 1.0e5f64), (-1.0e5, 3.0e4), (50.0, -80.0)]
            .into_iter()
            .enumerate()
        {
            // Pitch and roll away from the robot: its direction is behind the camera. Nose up
            // (theta > 0) points the downward camera north, right wing down (phi > 0) west.
            let (dn, de) = (n - 10.0, e + 20.0);
            let mut q = QuadPose::level(10.0, -20.0, 2.0 + k as f64, 0.0);
            q.euler_rad[1] = -tilt * dn.signum();
            q.euler_rad[0] = tilt * de.signum();
            let behind = TargetPose::at(n, e, 0.3);
            // The mirror image of that direction: in front of the camera, 70 degrees or more
            // off its axis, outside the field of view.
            let out_of_view =
                TargetPose::at(10.0 - 1.0e5 * dn.signum(), -20.0 - 1.0e5 * de.signum(), 0.3);
            let what = format!("robot at ({n}, {e}) distort {distort}");
            same(
                &fast,
                &reference,
                &q,
                &out_of_view,
                k as u64,
                &format!("{what}, out of view"),
            );
            let (a, _) = fast.render(&q, &behind, k as u64).unwrap();
            let (b, _) = fast.render(&q, &out_of_view, k as u64).unwrap();
            assert!(
                a.as_raw() == b.as_raw(),
                "{what}: the culled frame is not the ground alone"
            );
        }
    }
}

/// Beside the plate and low (the box's sides, the contact shadow and the plate's outline
/// fill the frame) and high over it (footprints wider than the nested tag's cells, whose
/// supersampled pixels are resolved a vector of pixels at a time): each antialiasing mode,
/// with and without distortion, at rest and moving.
#[test]
fn sides_shadow_and_wide_footprints_equal_the_reference() {
    let t = landing();
    for (aa, distort) in [
        (Antialias::Area, false),
        (Antialias::Area, true),
        (Antialias::Supersample, false),
        (Antialias::None, false),
    ] {
        let cam = camera(320, 240, aa, distort, false);
        let fast = Renderer::new(&cam, &t, 6).unwrap();
        let reference = Renderer::new(&cam, &t, 6).unwrap().reference();
        // (offset from the plate centre, m; height above the plate, m; yaw, rad)
        for (k, (off, h, yaw)) in [
            (0.5, 0.1, 0.3),
            (0.36, 0.05, 1.2),
            (0.28, 0.2, -0.7),
            (0.2, 1.6, 0.5),
            (0.05, 3.2, 2.0),
        ]
        .into_iter()
        .enumerate()
        {
            let kf = k as f64;
            let q = QuadPose::at(
                nalgebra::Vector3::new(
                    off * (0.9 * kf).cos(),
                    off * (0.9 * kf).sin(),
                    -(PLATE_M + h),
                ),
                [0.05 * (kf - 2.0), 0.04 - 0.02 * kf, yaw],
            );
            let p = TargetPose::at(0.01 * kf, -0.02, 0.4 * kf);
            let what = format!("{aa:?} distort {distort} offset {off} h {h}");
            same(&fast, &reference, &q, &p, k as u64, &what);
            let q = q.moving(nalgebra::Vector3::new(-0.6, 0.9, 0.2), [0.3, 0.5, -0.4]);
            same(
                &fast,
                &reference,
                &q,
                &p,
                k as u64 + 50,
                &format!("{what} moving"),
            );
        }
    }
}
