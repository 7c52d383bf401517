//! Rendering throughput: one frame at 320x240, 640x480 and 1280x960 with the
//! default camera model (area anti-aliasing, read + shot noise, vignetting, exposure), the
//! quadrotor hovering 3 m up, slightly off the robot and tilted. Also: a moving quadrotor
//! (motion blur integrates several instants) and anti-aliasing/noise off at 640x480; and a
//! 128x128 window around the tag (`render_window_into`, what the sim renders with an ROI).
//! The `shade` group isolates the per-pixel path near the robot (`Renderer::shade`: exact-area
//! cell edges, the supersampled outline and sides, the contact shadow): a window that holds
//! only the plate, its outline and sides, seen from the circle scenario's 3 m, at rest and moving
//! (motion blur multiplies the instants each pixel is shaded at).
// criterion_group! defines public functions without doc comments.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;
use tagloop::camera::{Antialias, CameraParams, QuadPose, Renderer, TargetParams, TargetPose};
use tagloop::params;

fn setup(cam: &CameraParams) -> Renderer {
    let target: TargetParams = params::load_embedded("target.toml").unwrap();
    Renderer::new(cam, &target, 1).unwrap()
}

fn bench(c: &mut Criterion) {
    let base: CameraParams = params::load_embedded("camera.toml").unwrap();
    let quad = QuadPose::at(nalgebra::Vector3::new(0.3, -0.2, -3.0), [0.03, -0.02, 0.4]);
    let target = TargetPose::at(0.0, 0.0, 1.0);
    let mut g = c.benchmark_group("render");
    for (w, h) in [(320u32, 240u32), (640, 480), (1280, 960)] {
        let r = setup(&base.with_resolution(w, h));
        let mut img = r.new_image();
        let mut frame = 0u64;
        g.throughput(Throughput::Elements(1));
        g.bench_function(format!("{w}x{h}"), |b| {
            b.iter(|| {
                frame += 1;
                black_box(r.render_into(&quad, &target, frame, &mut img).unwrap())
            })
        });
    }
    let variants: [(&str, CameraParams, QuadPose); 3] = [
        (
            "640x480_moving",
            base.clone(),
            quad.moving(nalgebra::Vector3::new(1.0, 0.5, 0.0), [0.5, -0.3, 0.4]),
        ),
        (
            "640x480_no_aa",
            {
                let mut p = base.clone();
                p.render.antialias = Antialias::None;
                p
            },
            quad,
        ),
        ("640x480_no_noise", base.without_noise(), quad),
    ];
    for (name, p, q) in variants {
        let r = setup(&p);
        let mut img = r.new_image();
        let mut frame = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                frame += 1;
                black_box(r.render_into(&q, &target, frame, &mut img).unwrap())
            })
        });
    }
    // The sim's ROI path: only a 128x128 window around the tag (the detector's search box).
    let r = setup(&base);
    let truth = r.truth(&quad, &target);
    let win = tagloop::camera::Window {
        x: (truth.center[0] - 64.0).max(0.0) as u32,
        y: (truth.center[1] - 64.0).max(0.0) as u32,
        width: 128,
        height: 128,
    };
    bench_window(&mut g, "640x480_window_128", &r, &quad, &target, win);
    g.finish();
}

/// One benchmark of `render_window_into` (a new noise field every frame).
fn bench_window(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    r: &Renderer,
    quad: &QuadPose,
    target: &TargetPose,
    win: tagloop::camera::Window,
) {
    let mut buf = vec![0u8; (win.width * win.height) as usize];
    let mut frame = 0u64;
    g.bench_function(name, |b| {
        b.iter(|| {
            frame += 1;
            black_box(
                r.render_window_into(quad, target, frame, win, &mut buf)
                    .unwrap(),
            )
        })
    });
}

/// The window around the plate (its outline plus a 2 px rim), so nearly every pixel takes
/// the per-pixel shading path.
fn plate_window(r: &Renderer, quad: &QuadPose, target: &TargetPose) -> tagloop::camera::Window {
    let t = r.truth(quad, target);
    // The plate (0.6 m) is 1.5 tag sizes (0.4 m) wide; the tag's eps_s gives the scale.
    let half = (0.75 * t.size_px + 3.0).ceil();
    let x0 = (t.center[0] - half).max(0.0) as u32;
    let y0 = (t.center[1] - half).max(0.0) as u32;
    let side = (2.0 * half) as u32;
    tagloop::camera::Window {
        x: x0,
        y: y0,
        width: side.min(r.width() - x0),
        height: side.min(r.height() - y0),
    }
}

fn bench_shade(c: &mut Criterion) {
    let base: CameraParams = params::load_embedded("camera.toml").unwrap();
    let r = setup(&base);
    // The circle scenario's view: 3 m up, a little off the robot, slightly tilted.
    let still = QuadPose::at(nalgebra::Vector3::new(0.3, -0.2, -3.0), [0.03, -0.02, 0.4]);
    let moving = still.moving(nalgebra::Vector3::new(1.0, 0.5, 0.0), [0.5, -0.3, 0.4]);
    let target = TargetPose::at(0.0, 0.0, 1.0);
    let mut g = c.benchmark_group("shade");
    for (name, quad) in [("plate_window", still), ("plate_window_moving", moving)] {
        let win = plate_window(&r, &quad, &target);
        g.throughput(Throughput::Elements((win.width * win.height) as u64));
        bench_window(&mut g, name, &r, &quad, &target, win);
    }
    g.finish();
}

criterion_group!(benches, bench, bench_shade);
criterion_main!(benches);
