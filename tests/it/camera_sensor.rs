//! Sensor effects and seeding: reproducibility (seed, frame, thread count), noise statistics,
//! exposure and gain, vignetting; parameter files.

use image::GrayImage;
use tagloop::camera::{CameraParams, QuadPose, Renderer, TargetParams, TargetPose};
use tagloop::params;

fn pose() -> (QuadPose, TargetPose) {
    (
        QuadPose::at(nalgebra::Vector3::new(0.3, -0.2, -3.0), [0.05, -0.03, 0.4]),
        TargetPose::at(0.0, 0.0, 1.0),
    )
}

fn render(r: &Renderer, frame: u64) -> GrayImage {
    let (q, t) = pose();
    r.render(&q, &t, frame).unwrap().0
}

#[test]
fn same_seed_same_image_bit_for_bit() {
    let cam = CameraParams::default();
    let a = Renderer::new(&cam, &TargetParams::default(), 42).unwrap();
    let b = Renderer::new(&cam, &TargetParams::default(), 42).unwrap();
    let c = Renderer::new(&cam, &TargetParams::default(), 43).unwrap();
    assert_eq!(render(&a, 5).as_raw(), render(&b, 5).as_raw());
    assert_ne!(render(&a, 5).as_raw(), render(&c, 5).as_raw());
    // Another frame index draws another noise field over the same scene.
    let (f5, f6) = (render(&a, 5), render(&a, 6));
    assert_ne!(f5.as_raw(), f6.as_raw());
    let clean = Renderer::new(&cam.without_noise(), &TargetParams::default(), 42).unwrap();
    assert_eq!(render(&clean, 5).as_raw(), render(&clean, 6).as_raw());
}

/// The image does not depend on the number of rayon threads.
#[test]
fn image_is_independent_of_thread_count() {
    let mut cam = CameraParams::default();
    cam.sensor.motion_blur.enabled = true;
    let r = Renderer::new(&cam, &TargetParams::default(), 9).unwrap();
    let (q, t) = pose();
    let q = q.moving(nalgebra::Vector3::new(1.0, -2.0, 0.3), [0.4, 0.2, -0.5]);
    assert!(r.exposure_samples(&q, &t) > 1);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| r.render(&q, &t, 3).unwrap().0)
    };
    let one = run(1);
    assert_eq!(one.as_raw(), run(2).as_raw());
    assert_eq!(one.as_raw(), run(3).as_raw());
}

/// The AVX2 row loop (used when the CPU has it) and the portable one give the same bits,
/// with distortion and motion blur exercising every path.
#[test]
fn simd_and_portable_paths_agree() {
    let mut cam = CameraParams::default();
    cam.distortion.k1 = -0.1;
    cam.distortion.p1 = 0.002;
    let (q, t) = pose();
    let moving = q.moving(nalgebra::Vector3::new(1.0, -2.0, 0.3), [0.4, 0.2, -0.5]);
    for c in [CameraParams::default(), cam] {
        let fast = Renderer::new(&c, &TargetParams::default(), 9).unwrap();
        let portable = Renderer::new(&c, &TargetParams::default(), 9)
            .unwrap()
            .portable();
        for quad in [q, moving] {
            let a = fast.render(&quad, &t, 2).unwrap().0;
            let b = portable.render(&quad, &t, 2).unwrap().0;
            assert_eq!(a.as_raw(), b.as_raw());
        }
    }
}

/// Measured noise against the configured model. Two frames of the same scene differ only by
/// noise: `var(I1 - I2) = 2 (sigma^2 + 1/12)`, the 1/12 from 8-bit rounding of each frame
/// (the noise dithers the rounding, sigma >= 1 DN). The expected variance is
/// `read^2 + shot_per_dn * mean DN`, the mean taken from a noise-free render.
fn measured_and_expected_sigma(cam: &CameraParams) -> (f64, f64) {
    let r = Renderer::new(cam, &TargetParams::default(), 5).unwrap();
    let clean = Renderer::new(&cam.without_noise(), &TargetParams::default(), 5).unwrap();
    let (a, b, m) = (render(&r, 0), render(&r, 1), render(&clean, 0));
    // Skip pixels that could clip at 0 or 255 (none with these scenes, checked).
    let (mut n, mut s2, mut sm) = (0.0, 0.0, 0.0);
    for ((&x, &y), &c) in a.as_raw().iter().zip(b.as_raw()).zip(m.as_raw()) {
        if !(20..=235).contains(&c) {
            continue;
        }
        let d = x as f64 - y as f64;
        n += 1.0;
        s2 += d * d;
        sm += c as f64;
    }
    let measured = (s2 / n / 2.0 - 1.0 / 12.0).sqrt();
    let s = &cam.sensor;
    let read = if s.read_noise.enabled {
        s.read_noise.sigma_dn
    } else {
        0.0
    };
    let shot = if s.shot_noise.enabled {
        s.exposure.gain * 255.0 / s.shot_noise.full_well_e
    } else {
        0.0
    };
    let expected = (read * read + shot * sm / n).sqrt();
    (measured, expected)
}

/// Noise statistics match the configured sigma within 5 % (with ~3e5 pixels the estimate's
/// own standard error is ~0.2 %).
#[test]
fn noise_sigma_matches_configuration() {
    let mut read_only = CameraParams::default();
    read_only.sensor.read_noise.sigma_dn = 3.0;
    read_only.sensor.shot_noise.enabled = false;
    let mut shot_only = CameraParams::default();
    shot_only.sensor.read_noise.enabled = false;
    shot_only.sensor.shot_noise.full_well_e = 2000.0;
    let mut both = CameraParams::default();
    both.sensor.read_noise.sigma_dn = 2.0;
    both.sensor.shot_noise.full_well_e = 5000.0;
    both.sensor.exposure.gain = 1.3;
    for (name, cam) in [("read", read_only), ("shot", shot_only), ("both", both)] {
        let (m, e) = measured_and_expected_sigma(&cam);
        eprintln!("{name}: measured sigma {m:.4} DN, expected {e:.4} DN");
        assert!(
            (m / e - 1.0).abs() < 0.05,
            "{name}: measured {m}, expected {e}"
        );
    }
}

/// Noise is zero-mean: the mean of a noisy frame equals the noise-free frame's to 0.05 DN
/// (sigma ~2.5 DN over 3e5 pixels gives a standard error of 0.005 DN).
#[test]
fn noise_is_zero_mean() {
    let cam = CameraParams::default();
    let r = Renderer::new(&cam, &TargetParams::default(), 5).unwrap();
    let clean = Renderer::new(&cam.without_noise(), &TargetParams::default(), 5).unwrap();
    let mean = |img: &GrayImage| {
        img.as_raw().iter().map(|&v| v as f64).sum::<f64>() / img.as_raw().len() as f64
    };
    let d = mean(&render(&r, 0)) - mean(&render(&clean, 0));
    assert!(d.abs() < 0.05, "mean shift {d}");
}

/// A uniform ground and no tag in view isolate the brightness chain.
fn flat_scene(cam: &mut CameraParams) {
    cam.scene.ground_albedo_min = 0.4;
    cam.scene.ground_albedo_max = 0.4;
}

fn far_pose() -> (QuadPose, TargetPose) {
    (
        QuadPose::level(0.0, 0.0, 3.0, 0.0),
        TargetPose::at(100.0, 100.0, 0.0),
    )
}

/// Exposure and gain scale the digital numbers linearly: DN = 255 albedo g t / t_full.
#[test]
fn exposure_and_gain_scale_brightness() {
    let mut cam = CameraParams::default().ideal_sensor();
    flat_scene(&mut cam);
    cam.sensor.exposure.enabled = true;
    let (q, t) = far_pose();
    for (gain, t_exp, want) in [(1.0, 0.004, 102u8), (0.5, 0.004, 51), (2.0, 0.003, 153)] {
        let mut c = cam.clone();
        c.sensor.exposure.gain = gain;
        c.sensor.exposure_time_s = t_exp;
        let r = Renderer::new(&c, &TargetParams::default(), 1).unwrap();
        let img = r.render(&q, &t, 0).unwrap().0;
        // 255 * 0.4 = 102 DN at gain 1 and full-scale exposure.
        assert!(
            img.as_raw().iter().all(|&v| v == want),
            "gain {gain} t {t_exp}"
        );
    }
    // Saturation clips at 255.
    let mut c = cam.clone();
    c.sensor.exposure.gain = 4.0;
    let img = Renderer::new(&c, &TargetParams::default(), 1)
        .unwrap()
        .render(&q, &t, 0)
        .unwrap()
        .0;
    assert!(img.as_raw().iter().all(|&v| v == 255));
}

/// Vignetting follows the cos^4 law: a pixel whose ray is theta off axis keeps
/// `1 - strength (1 - cos^4 theta)` of the centre's brightness.
#[test]
fn vignetting_follows_cos4() {
    let mut cam = CameraParams::default().ideal_sensor();
    flat_scene(&mut cam);
    cam.scene.ground_albedo_min = 0.9;
    cam.scene.ground_albedo_max = 0.9;
    cam.sensor.vignetting.enabled = true;
    cam.sensor.vignetting.strength = 1.0;
    let r = Renderer::new(&cam, &TargetParams::default(), 1).unwrap();
    let (q, t) = far_pose();
    let img = r.render(&q, &t, 0).unwrap().0;
    let k = r.camera().k;
    for (x, y) in [(320u32, 240u32), (0, 0), (639, 479), (100, 300), (639, 240)] {
        let (xn, yn) = ((x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy);
        let cos2 = 1.0 / (1.0 + xn * xn + yn * yn);
        // The ground's distance also grows off axis, but radiance does not depend on
        // distance; only the cos^4 factor applies. Rounding: +-0.5 DN.
        let want = 255.0 * 0.9 * cos2 * cos2;
        let got = img.get_pixel(x, y).0[0] as f64;
        assert!(
            (got - want).abs() <= 0.5 + 1e-3,
            "({x}, {y}): {got} vs {want}"
        );
    }
}

/// Parameter files load, and bad values are reported with the file and the field.
#[test]
fn parameter_files_validate_with_field_names() {
    let cam = CameraParams::default();
    assert_eq!(cam.intrinsics.width, 640);
    assert_eq!(TargetParams::default().tag_id, 0);
    let dir = std::env::temp_dir().join(format!("tagloop-camera-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = params::embedded("camera.toml").unwrap();
    let cases = [
        ("supersample = 4", "supersample = 0", "render.supersample"),
        (
            "sigma_dn = 2.0",
            "sigma_dn = -1.0",
            "sensor.read_noise.sigma_dn",
        ),
        ("hfov_deg = 80.0", "hfov_deg = 200.0", "intrinsics.hfov_deg"),
        ("k1 = 0.0", "k1 = nan", "distortion.k1"),
        (
            "max_samples = 16",
            "max_samples = 99",
            "sensor.motion_blur.max_samples",
        ),
    ];
    for (i, (from, to, field)) in cases.iter().enumerate() {
        assert!(text.contains(from), "{from}");
        let path = dir.join(format!("camera{i}.toml"));
        std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
        let err = params::load::<CameraParams>(&path).unwrap_err().to_string();
        assert!(err.contains(field), "{err}");
        assert!(err.contains(&path.display().to_string()), "{err}");
    }
    let path = dir.join("unknown.toml");
    std::fs::write(&path, text.replacen("[render]", "[render]\nwobble = 1", 1)).unwrap();
    let err = params::load::<CameraParams>(&path).unwrap_err().to_string();
    assert!(err.contains("wobble"), "{err}");

    let ttext = params::embedded("target.toml").unwrap();
    for (from, to, field) in [
        ("tag_id = 0", "tag_id = 587", "tag_id"),
        ("plate_size_m = 0.6", "plate_size_m = 0.45", "plate_size_m"),
        ("tag_size_m = 0.4", "tag_size_m = -0.4", "tag_size_m"),
    ] {
        assert!(ttext.contains(from), "{from}");
        let path = dir.join("target.toml");
        std::fs::write(&path, ttext.replacen(from, to, 1)).unwrap();
        let err = params::load::<TargetParams>(&path).unwrap_err().to_string();
        assert!(err.contains(field), "{err}");
    }
    let path = dir.join("family.toml");
    std::fs::write(&path, ttext.replacen("\"tag36h11\"", "\"tag99h1\"", 1)).unwrap();
    assert!(params::load::<TargetParams>(&path).is_err());
    std::fs::remove_dir_all(&dir).ok();
}

/// A field-of-view camera keeps its field of view at another resolution; explicit
/// intrinsics scale with it.
#[test]
fn resolution_override() {
    let cam = CameraParams::default();
    let k = cam.camera().unwrap().k;
    let k2 = cam.with_resolution(1280, 960).camera().unwrap().k;
    assert!((k2.fx - 2.0 * k.fx).abs() < 1e-9);
    assert_eq!((k2.cx, k2.cy), (639.5, 479.5));
    let mut explicit = cam.clone();
    explicit.intrinsics.fx = Some(400.0);
    explicit.intrinsics.cx = Some(300.0);
    let k3 = explicit.with_resolution(320, 240).camera().unwrap().k;
    assert!((k3.fx - 200.0).abs() < 1e-12 && (k3.cx - 149.75).abs() < 1e-12);
}
