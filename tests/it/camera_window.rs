//! Window rendering (`Renderer::render_window_into`): a window is bit-identical to the same
//! pixels of the full frame, over random poses, motion blur, lens distortion, mount tilt,
//! an off-centre principal point (vignetting's rounding), sensor noise, both antialiasing
//! modes, and windows starting at any column (the AVX2 row loop works in 64-pixel chunks,
//! so an unaligned start exercises the lane bookkeeping), for the AVX2 and portable paths.

use nalgebra::Vector3;
use proptest::prelude::*;
use tagloop::camera::{
    Antialias, CameraParams, QuadPose, RenderError, Renderer, TargetParams, TargetPose, Window,
};

fn base_camera() -> CameraParams {
    CameraParams::default()
}

/// The camera of one case: 320x240 (cheap), principal point off the half-pixel grid.
fn camera(distort: bool, tilt: [f64; 3], blur: bool, noise: bool, area: bool) -> CameraParams {
    let mut c = base_camera();
    c.intrinsics.width = 320;
    c.intrinsics.height = 240;
    c.intrinsics.hfov_deg = None;
    c.intrinsics.fx = Some(190.7);
    c.intrinsics.fy = Some(191.3);
    c.intrinsics.cx = Some(161.37);
    c.intrinsics.cy = Some(118.91);
    if distort {
        c.distortion.k1 = -0.21;
        c.distortion.k2 = 0.05;
        c.distortion.p1 = 0.001;
        c.distortion.p2 = -0.0007;
    }
    c.mount.tilt_deg = tilt;
    c.sensor.motion_blur.enabled = blur;
    if !noise {
        c = c.without_noise();
    }
    if !area {
        c.render.antialias = Antialias::Supersample;
    }
    c
}

fn crop(full: &[u8], width: u32, w: Window) -> Vec<u8> {
    let mut out = Vec::with_capacity((w.width * w.height) as usize);
    for y in w.y..w.y + w.height {
        let row = (y * width) as usize;
        out.extend_from_slice(&full[row + w.x as usize..row + (w.x + w.width) as usize]);
    }
    out
}

/// Windows of a case: around the tag's truth centre (where the sim renders) and a random one.
fn windows(r: &Renderer, center: [f64; 2], rnd: [u32; 4]) -> Vec<Window> {
    let (w, h) = (r.width(), r.height());
    let mut out = vec![Window {
        x: rnd[0] % w,
        y: rnd[1] % h,
        width: 0,
        height: 0,
    }];
    out[0].width = 1 + rnd[2] % (w - out[0].x);
    out[0].height = 1 + rnd[3] % (h - out[0].y);
    if center.iter().all(|v| v.is_finite()) {
        let half = 20.0 + (rnd[2] % 60) as f64;
        let x0 = (center[0] - half).floor().clamp(0.0, w as f64 - 1.0) as u32;
        let y0 = (center[1] - half).floor().clamp(0.0, h as f64 - 1.0) as u32;
        let x1 = ((center[0] + half).ceil() as u32).clamp(x0 + 1, w);
        let y1 = ((center[1] + half).ceil() as u32).clamp(y0 + 1, h);
        out.push(Window {
            x: x0,
            y: y0,
            width: x1 - x0,
            height: y1 - y0,
        });
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn window_equals_crop_of_full_frame(
        north in -0.8f64..0.8, east in -0.8f64..0.8, alt in 1.2f64..6.0,
        phi in -0.3f64..0.3, theta in -0.3f64..0.3, psi in -3.1f64..3.1,
        vel in prop::array::uniform3(-3.0f64..3.0), rates in prop::array::uniform3(-3.0f64..3.0),
        t_heading in -3.1f64..3.1, t_speed in 0.0f64..2.0, t_turn in -1.0f64..1.0,
        tilt in prop::array::uniform3(-4.0f64..4.0),
        distort: bool, blur: bool, noise: bool, area: bool,
        frame in 0u64..1000, seed in 0u64..100,
        rnd in prop::array::uniform4(0u32..10_000),
    ) {
        let cam = camera(distort, tilt, blur, noise, area);
        let quad = QuadPose::at(Vector3::new(north, east, -alt), [phi, theta, psi])
            .moving(Vector3::from(vel), rates);
        let mut tp = TargetPose::at(0.0, 0.0, t_heading);
        tp.speed_mps = t_speed;
        tp.turn_rate_rad_s = t_turn;
        let r = Renderer::new(&cam, &TargetParams::default(), seed).unwrap();
        let portable = Renderer::new(&cam, &TargetParams::default(), seed).unwrap().portable();
        let (full, truth) = r.render(&quad, &tp, frame).unwrap();
        for win in windows(&r, truth.center, rnd) {
            let want = crop(full.as_raw(), r.width(), win);
            for rr in [&r, &portable] {
                let mut got = vec![0u8; (win.width * win.height) as usize];
                let t = rr.render_window_into(&quad, &tp, frame, win, &mut got).unwrap();
                prop_assert_eq!(t.center.map(f64::to_bits), truth.center.map(f64::to_bits));
                if let Some(i) = got.iter().zip(&want).position(|(a, b)| a != b) {
                    let (x, y) = (win.x + i as u32 % win.width, win.y + i as u32 / win.width);
                    prop_assert!(false, "window {:?}: pixel ({}, {}) = {} in the window, {} in the full frame", win, x, y, got[i], want[i]);
                }
            }
        }
    }
}

/// Chunk boundaries: every start column of a one-row window across two 64-pixel chunks, and
/// the full-width row, on a frame with the tag, its shadow and distortion in view.
#[test]
fn every_start_column_matches() {
    let cam = camera(true, [1.0, -2.0, 0.5], true, true, true);
    let r = Renderer::new(&cam, &TargetParams::default(), 7).unwrap();
    let quad = QuadPose::at(Vector3::new(0.1, -0.05, -2.0), [0.05, -0.04, 0.3])
        .moving(Vector3::new(0.5, -0.3, 0.1), [0.4, -0.2, 0.8]);
    let tp = TargetPose::at(0.0, 0.0, 0.7);
    let (full, truth) = r.render(&quad, &tp, 3).unwrap();
    let y = truth.center[1].round() as u32;
    for x in 0..r.width() - 1 {
        for width in [1, 7, 64, 65, 130.min(r.width() - x)] {
            if x + width > r.width() {
                continue;
            }
            let win = Window {
                x,
                y,
                width,
                height: 1,
            };
            let mut got = vec![0u8; width as usize];
            r.render_window_into(&quad, &tp, 3, win, &mut got).unwrap();
            assert_eq!(got, crop(full.as_raw(), r.width(), win), "{win:?}");
        }
    }
}

#[test]
fn window_outside_the_image_is_an_error() {
    let r = Renderer::new(
        &camera(false, [0.0; 3], false, false, true),
        &TargetParams::default(),
        1,
    )
    .unwrap();
    let quad = QuadPose::level(0.0, 0.0, 3.0, 0.0);
    let tp = TargetPose::at(0.0, 0.0, 0.0);
    let mut buf = vec![0u8; 100];
    for win in [
        Window {
            x: 315,
            y: 0,
            width: 10,
            height: 10,
        },
        Window {
            x: 0,
            y: 235,
            width: 10,
            height: 10,
        },
        Window {
            x: 0,
            y: 0,
            width: 0,
            height: 10,
        },
    ] {
        let e = r.render_window_into(&quad, &tp, 0, win, &mut buf);
        assert!(
            matches!(e, Err(RenderError::Window { .. })),
            "{win:?}: {e:?}"
        );
    }
    let e = r.render_window_into(
        &quad,
        &tp,
        0,
        Window {
            x: 0,
            y: 0,
            width: 9,
            height: 10,
        },
        &mut buf,
    );
    assert!(matches!(e, Err(RenderError::ImageSize { .. })), "{e:?}");
}
