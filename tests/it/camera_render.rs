//! Renderer geometry: truth against an independent pinhole computation, camera axes, the
//! heading convention, intensity centroids and sub-pixel edge placement, lens distortion,
//! motion blur, robustness.

use image::GrayImage;
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::PI;
use tagloop::camera::{
    Antialias, CameraParams, QuadPose, Renderer, TagFamily, TargetParams, TargetPose,
};
use tagloop::frames::{body_from_vehicle, rot_x, rot_y, rot_z, wrap_angle};

/// A black square of S = 0.4 m on a 0.8 m plate: at 2.7 m the square's half-diagonal is
/// 40 px and the plate's inscribed radius 56 px, so a 48 px disc holds the square on white at
/// any rotation.
fn square_target() -> TargetParams {
    TargetParams {
        tag_family: TagFamily::BlackSquare,
        plate_size_m: 0.8,
        ..TargetParams::default()
    }
}

/// Independent pinhole projection of a NED point: section 5.3's axes written out by hand,
/// `p^c = R_tilt (p^b_y, -p^b_x, p^b_z)` after removing the mount offset.
fn pinhole(cam: &CameraParams, quad: &QuadPose, p: Vector3<f64>) -> [f64; 2] {
    let k = cam.intrinsics.resolve().unwrap();
    let [phi, theta, psi] = quad.euler_rad;
    let p_b = body_from_vehicle(phi, theta, psi) * (p - quad.position_ned_m)
        - Vector3::from(cam.mount.offset_m);
    let axes = Vector3::new(p_b.y, -p_b.x, p_b.z);
    let t = cam.mount.tilt_deg.map(f64::to_radians);
    let tilt: Matrix3<f64> = rot_x(t[0]) * rot_y(t[1]) * rot_z(t[2]);
    let p_c = tilt * axes;
    [k.fx * p_c.x / p_c.z + k.cx, k.fy * p_c.y / p_c.z + k.cy]
}

/// Corners of the black border in NED, AprilTag order: bottom-left, bottom-right, top-right,
/// top-left; "top" faces the heading, "left" is the robot's left.
fn corners_ned(t: &TargetParams, tp: &TargetPose) -> [Vector3<f64>; 4] {
    let (s, c) = tp.heading_rad.sin_cos();
    let fwd = Vector3::new(c, s, 0.0);
    let right = Vector3::new(-s, c, 0.0);
    let centre = Vector3::new(tp.north_m, tp.east_m, -t.plate_height_m);
    let h = t.tag_size_m / 2.0;
    [
        centre - right * h - fwd * h,
        centre + right * h - fwd * h,
        centre + right * h + fwd * h,
        centre - right * h + fwd * h,
    ]
}

#[test]
fn truth_matches_independent_pinhole() {
    let mut tilted = CameraParams::default();
    tilted.mount.offset_m = [0.05, -0.02, 0.03];
    tilted.mount.tilt_deg = [2.0, -1.5, 3.0];
    let t = TargetParams::default();
    for cam in [CameraParams::default(), tilted] {
        let r = Renderer::new(&cam, &t, 1).unwrap();
        for (quad, tp) in [
            (
                QuadPose::level(0.0, 0.0, 3.0, 0.0),
                TargetPose::at(0.0, 0.0, 0.0),
            ),
            (
                QuadPose::at(Vector3::new(0.7, -0.4, -2.2), [0.1, -0.15, 1.2]),
                TargetPose::at(0.3, 0.1, -2.0),
            ),
            (
                QuadPose::at(Vector3::new(105.2, -33.9, -6.0), [-0.2, 0.05, -2.9]),
                TargetPose::at(104.0, -34.5, 2.5),
            ),
        ] {
            let truth = r.truth(&quad, &tp);
            let c = corners_ned(&t, &tp);
            for (i, &corner) in c.iter().enumerate() {
                let p = pinhole(&cam, &quad, corner);
                for a in 0..2 {
                    assert!(
                        (truth.corners[i][a] - p[a]).abs() < 1e-9,
                        "corner {i}: {:?} vs {p:?}",
                        truth.corners[i]
                    );
                }
            }
            let centre = pinhole(
                &cam,
                &quad,
                Vector3::new(tp.north_m, tp.east_m, -t.plate_height_m),
            );
            assert!((truth.center[0] - centre[0]).abs() < 1e-9);
            assert!((truth.center[1] - centre[1]).abs() < 1e-9);
        }
    }
}

/// Looking straight down, eps_s = f S / h exactly (Fig. 18), wherever the tag is in view.
#[test]
fn size_is_f_s_over_h_looking_down() {
    let (cam, t) = (CameraParams::default(), TargetParams::default());
    let r = Renderer::new(&cam, &t, 1).unwrap();
    let f = r.camera().k.fx;
    for (n, e, alt, psi) in [
        (0.0, 0.0, 3.0, 0.0),
        (0.8, -0.5, 5.0, 1.0),
        (-0.3, 0.2, 1.5, -2.0),
    ] {
        let truth = r.truth(
            &QuadPose::level(n, e, alt, psi),
            &TargetPose::at(0.0, 0.0, 0.4),
        );
        let expected = f * t.tag_size_m / (alt - t.plate_height_m);
        assert!(
            (truth.size_px - expected).abs() < 1e-9,
            "{} vs {expected}",
            truth.size_px
        );
    }
}

/// Section 5.3 axes: the quadrotor moving north moves the tag down the image (+y), east
/// moves it left (-x); checked on the truth and on the rendered pixels.
#[test]
fn camera_axes_in_truth_and_image() {
    let cam = CameraParams::default().ideal_sensor();
    let r = Renderer::new(&cam, &square_target(), 1).unwrap();
    let tp = TargetPose::at(0.0, 0.0, 0.0);
    let base = QuadPose::level(0.0, 0.0, 3.0, 0.0);
    let north = QuadPose::level(0.2, 0.0, 3.0, 0.0);
    let east = QuadPose::level(0.0, 0.2, 3.0, 0.0);
    let c0 = r.truth(&base, &tp).center;
    let cn = r.truth(&north, &tp).center;
    let ce = r.truth(&east, &tp).center;
    // 0.2 m at 2.7 m with f = 381 px is 28 px.
    assert!(cn[1] - c0[1] > 20.0 && (cn[0] - c0[0]).abs() < 1e-9);
    assert!(ce[0] - c0[0] < -20.0 && (ce[1] - c0[1]).abs() < 1e-9);
    let m0 = dark_centroid(&r.render(&base, &tp, 0).unwrap().0, c0, 48);
    let mn = dark_centroid(&r.render(&north, &tp, 0).unwrap().0, cn, 48);
    let me = dark_centroid(&r.render(&east, &tp, 0).unwrap().0, ce, 48);
    assert!(mn[1] - m0[1] > 20.0 && me[0] - m0[0] < -20.0);
}

/// A level quadrotor with yaw psi over a robot with heading psi_t sees heading psi_t - psi,
/// wrapped to (-pi, pi].
#[test]
fn heading_is_target_heading_minus_yaw() {
    let r = Renderer::new(&CameraParams::default(), &TargetParams::default(), 1).unwrap();
    for &psi in &[0.0, 0.5, -1.3, 2.9, PI] {
        for &psi_t in &[0.0, 1.0, -2.5, 3.0, -PI / 2.0] {
            let quad = QuadPose::level(0.1, -0.1, 3.0, psi);
            let truth = r.truth(&quad, &TargetPose::at(0.0, 0.0, psi_t));
            let want = wrap_angle(psi_t - psi);
            let err = wrap_angle(truth.heading_rad - want);
            assert!(
                err.abs() < 1e-9,
                "psi {psi} psi_t {psi_t}: {}",
                truth.heading_rad
            );
            assert!(truth.heading_rad > -PI && truth.heading_rad <= PI);
        }
    }
    // Robot facing east, quad facing north: the tag's top points to image +x (+90 deg).
    let t = r.truth(
        &QuadPose::level(0.0, 0.0, 3.0, 0.0),
        &TargetPose::at(0.0, 0.0, PI / 2.0),
    );
    assert!((t.heading_rad - PI / 2.0).abs() < 1e-9);
    let top_mid_x = 0.5 * (t.corners[2][0] + t.corners[3][0]);
    assert!(top_mid_x > t.center[0] + 20.0);
}

/// Darkness-weighted centroid `(white - I)` over the pixels whose centres lie within
/// `radius` of `c` (white read at the disc's edge).
fn dark_centroid(img: &GrayImage, c: [f64; 2], radius: i64) -> [f64; 2] {
    let white = img.get_pixel((c[0] as i64 + radius) as u32, c[1] as u32).0[0] as f64;
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    let (cx, cy) = (c[0].round() as i64, c[1].round() as i64);
    for y in (cy - radius)..=(cy + radius) {
        for x in (cx - radius)..=(cx + radius) {
            if ((x - cx).pow(2) + (y - cy).pow(2)) > radius * radius {
                continue;
            }
            let w = white - img.get_pixel(x as u32, y as u32).0[0] as f64;
            sw += w;
            sx += w * x as f64;
            sy += w * y as f64;
        }
    }
    [sx / sw, sy / sw]
}

/// The intensity centroid of a rendered black square matches its analytic centre at
/// sub-pixel offsets and rotations (level camera, so the projection is a similarity and the
/// area centroid is the projected centre).
#[test]
fn centroid_matches_centre_at_subpixel_offsets() {
    let cam = CameraParams::default().ideal_sensor();
    let r = Renderer::new(&cam, &square_target(), 1).unwrap();
    let f = r.camera().k.fx;
    let z = 3.0 - 0.3;
    for &(ox, oy, yaw_deg) in &[
        (0.0, 0.0, 0.0f64),
        (0.25, 0.0, 0.0),
        (0.5, 0.75, 0.0),
        (0.13, 0.61, 17.0),
        (0.9, 0.33, 45.0),
    ] {
        // Image +x = east, +y = south for yaw 0; shift the tag (not the camera) so the offset
        // is in image axes whatever the yaw.
        let (n, e) = (-oy * z / f, ox * z / f);
        let tp = TargetPose::at(n, e, yaw_deg.to_radians());
        let quad = QuadPose::level(0.0, 0.0, 3.0, 0.0);
        let (img, truth) = r.render(&quad, &tp, 0).unwrap();
        let m = dark_centroid(&img, truth.center, 48);
        let err = (m[0] - truth.center[0]).hypot(m[1] - truth.center[1]);
        eprintln!("centroid offset ({ox}, {oy}) yaw {yaw_deg}: error {err:.4} px");
        // 8-bit quantisation of ~230 edge pixels moves the centroid by ~1e-3 px; the
        // bound is 0.05 px.
        assert!(
            err < 0.05,
            "offset ({ox}, {oy}) yaw {yaw_deg}: {m:?} vs {:?}",
            truth.center
        );
    }
}

/// Edge position along one row: centroid of |dI/dx| over `x0..x1`.
fn edge_centroid_x(img: &GrayImage, y: u32, x0: u32, x1: u32) -> f64 {
    let (mut sw, mut sx) = (0.0, 0.0);
    for x in x0..x1 {
        let g = (img.get_pixel(x + 1, y).0[0] as f64 - img.get_pixel(x, y).0[0] as f64).abs();
        sw += g;
        sx += g * (x as f64 + 0.5);
    }
    sx / sw
}

/// Mean edge position of the square's left edge over rows through its middle.
fn left_edge(r: &Renderer, dx_px: f64) -> f64 {
    let f = r.camera().k.fx;
    let z = 2.7;
    let tp = TargetPose::at(0.0, dx_px * z / f, 0.0);
    let (img, truth) = r
        .render(&QuadPose::level(0.0, 0.0, 3.0, 0.0), &tp, 0)
        .unwrap();
    let left = truth.corners[0][0];
    let yc = truth.center[1].round() as u32;
    let x0 = (left - 6.0).round() as u32;
    let rows: Vec<u32> = (yc - 10..=yc + 10).collect();
    rows.iter()
        .map(|&y| edge_centroid_x(&img, y, x0, x0 + 12))
        .sum::<f64>()
        / rows.len() as f64
}

/// Anti-aliasing places edges with sub-pixel accuracy: shifting the scene by 0.25 px moves
/// the edge profile's centroid by 0.25 +- 0.02 px, from several starting phases.
#[test]
fn area_antialiasing_shifts_edges_by_quarter_pixels() {
    let cam = CameraParams::default().ideal_sensor();
    let r = Renderer::new(&cam, &square_target(), 1).unwrap();
    for &base in &[0.0, 0.1, 0.37, 0.62, 0.85] {
        let a = left_edge(&r, base);
        let b = left_edge(&r, base + 0.25);
        eprintln!("edge base {base}: shift {:.4} px", b - a);
        assert!(
            ((b - a) - 0.25).abs() < 0.02,
            "base {base}: shift {} px",
            b - a
        );
    }
    // Without anti-aliasing the same measurement fails (edges snap to pixel centres), so
    // the check above has teeth.
    let mut aliased = cam.clone();
    aliased.render.antialias = Antialias::None;
    let r = Renderer::new(&aliased, &square_target(), 1).unwrap();
    let worst = [0.0, 0.1, 0.37, 0.62, 0.85]
        .iter()
        .map(|&b| ((left_edge(&r, b + 0.25) - left_edge(&r, b)) - 0.25).abs())
        .fold(0.0, f64::max);
    assert!(worst > 0.2, "aliased worst error {worst}");
}

/// The edge profile sits where the truth puts the (distorted) edge: k1 = -0.25 bends it by
/// several pixels near the image border.
#[test]
fn distortion_moves_edges_where_truth_says() {
    let mut cam = CameraParams::default().ideal_sensor();
    cam.distortion.k1 = -0.25;
    cam.distortion.k2 = 0.05;
    let r = Renderer::new(&cam, &square_target(), 1).unwrap();
    let ideal =
        Renderer::new(&CameraParams::default().ideal_sensor(), &square_target(), 1).unwrap();
    let quad = QuadPose::level(0.0, 0.0, 3.0, 0.0);
    let tp = TargetPose::at(-0.5, 1.3, 0.0);
    let (img, truth) = r.render(&quad, &tp, 0).unwrap();
    assert!(truth.visible);
    let undistorted = ideal.truth(&quad, &tp);
    assert!((truth.center[0] - undistorted.center[0]).abs() > 5.0);
    // The left edge runs from corner 3 (top-left) to corner 0 (bottom-left) in 3D; find
    // where its (curved) image crosses row y by bisection along the 3D segment.
    let t = square_target();
    let c = corners_ned(&t, &tp);
    let project = |p: Vector3<f64>| {
        let p_b = body_from_vehicle(0.0, 0.0, 0.0) * (p - quad.position_ned_m);
        r.camera().project_body(&p_b).unwrap()
    };
    let yc = truth.center[1].round() as u32;
    for y in [yc - 8, yc, yc + 8] {
        let (mut lo, mut hi) = (0.0f64, 1.0f64); // 0 = top-left (smaller v), 1 = bottom-left
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if project(c[3] + (c[0] - c[3]) * mid)[1] < y as f64 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let want = project(c[3] + (c[0] - c[3]) * lo)[0];
        let x0 = (want - 6.0).round() as u32;
        let got = edge_centroid_x(&img, y, x0, x0 + 12);
        eprintln!("distorted edge row {y}: {got:.4} vs {want:.4}");
        // The box filter of a nearly vertical edge has its gradient centroid on the edge to
        // ~0.01 px; quantisation adds ~0.005 px per row.
        assert!((got - want).abs() < 0.05, "row {y}: {got} vs {want}");
    }
}

/// Motion blur integrates the pose over the exposure: a quadrotor flying east at 5 m/s
/// smears the edge over 5 * 0.004 * f / z = 2.8 px, symmetric about the mid-exposure edge.
#[test]
fn motion_blur_widens_edges_symmetrically() {
    let mut cam = CameraParams::default().ideal_sensor();
    cam.sensor.motion_blur.enabled = true;
    let r = Renderer::new(&cam, &square_target(), 1).unwrap();
    let tp = TargetPose::at(0.0, 0.0, 0.0);
    let still = QuadPose::level(0.0, 0.0, 3.0, 0.0);
    let moving = still.moving(Vector3::new(0.0, 5.0, 0.0), [0.0; 3]);
    assert_eq!(r.exposure_samples(&still, &tp), 1);
    let k = r.exposure_samples(&moving, &tp);
    let f = r.camera().k.fx;
    let motion_px = 5.0 * cam.sensor.exposure_time_s * f / 2.7;
    // ceil(2.83 / 0.5) = 6 instants.
    assert_eq!(
        k,
        (motion_px / cam.sensor.motion_blur.px_per_sample).ceil() as u32
    );
    let profile = |q: &QuadPose| {
        let (img, truth) = r.render(q, &tp, 0).unwrap();
        let y = truth.center[1].round() as u32;
        let x0 = (truth.corners[0][0] - 8.0).round() as u32;
        let (mut sw, mut s1, mut s2) = (0.0, 0.0, 0.0);
        for x in x0..x0 + 16 {
            let g = (img.get_pixel(x + 1, y).0[0] as f64 - img.get_pixel(x, y).0[0] as f64).abs();
            let xc = x as f64 + 0.5;
            sw += g;
            s1 += g * xc;
            s2 += g * xc * xc;
        }
        let m = s1 / sw;
        (m, s2 / sw - m * m, truth.corners[0][0])
    };
    let (m_still, v_still, edge) = profile(&still);
    let (m_move, v_move, edge_move) = profile(&moving);
    assert_eq!(edge, edge_move, "truth is at mid-exposure");
    // A box-filtered step at x = e has gradient weights (1 - phi) and phi at the two pixel
    // boundaries around it, phi = e - round(e) + 1/2: mean e, variance phi (1 - phi). The
    // blurred edge is the mean of k such steps at the instants' positions e_i, so its
    // gradient has mean mean(e_i) and variance mean(phi_i (1 - phi_i)) + var(e_i).
    let phi = |e: f64| e - e.round() + 0.5;
    assert!(
        (m_still - edge).abs() < 0.02,
        "still edge {m_still} vs {edge}"
    );
    assert!(
        (v_still - phi(edge) * (1.0 - phi(edge))).abs() < 0.01,
        "still var {v_still}"
    );
    let e: Vec<f64> = (0..k)
        .map(|i| edge - motion_px * ((i as f64 + 0.5) / k as f64 - 0.5))
        .collect();
    let mean = e.iter().sum::<f64>() / k as f64;
    let want = e
        .iter()
        .map(|&x| phi(x) * (1.0 - phi(x)) + (x - mean).powi(2))
        .sum::<f64>()
        / k as f64;
    eprintln!("blur k {k}: var {v_still:.4} -> {v_move:.4} (want {want:.4}), centroid {m_move:.4} vs {edge:.4}");
    // 8-bit rounding of the ramp (~200 DN tall) perturbs the moments by < 0.01 px^2.
    assert!(
        (v_move - want).abs() < 0.02,
        "blurred var {v_move} vs {want}"
    );
    assert!(
        want > v_still + 0.4,
        "the blur is visible: {want} vs {v_still}"
    );
    assert!(
        (m_move - edge).abs() < 0.02,
        "blurred centroid {m_move} vs {edge}"
    );
}

/// Extreme poses render without panicking and report the tag as not visible.
#[test]
fn degenerate_poses_are_handled() {
    let r = Renderer::new(&CameraParams::default(), &TargetParams::default(), 1).unwrap();
    let tp = TargetPose::at(0.0, 0.0, 0.0);
    let mut img = r.new_image();
    for quad in [
        // Below the plate, beside the robot.
        QuadPose::level(0.0, 1.0, 0.2, 0.0),
        // Underground.
        QuadPose::level(0.0, 0.0, -1.0, 0.0),
        // Straight above, almost touching.
        QuadPose::level(0.0, 0.0, 0.31, 0.0),
        // Upside down.
        QuadPose::at(Vector3::new(0.0, 0.0, -3.0), [PI, 0.0, 0.0]),
    ] {
        let truth = r.render_into(&quad, &tp, 0, &mut img).unwrap();
        assert!(!truth.visible, "{quad:?}");
    }
    // Nose pitched up 69 deg, 3 m south of the robot: the camera looks north, 21 deg below
    // the horizon, so the top rows (11 deg above it) see sky and the tag is in view.
    let ideal = Renderer::new(
        &CameraParams::default().ideal_sensor(),
        &TargetParams::default(),
        1,
    )
    .unwrap();
    let quad = QuadPose::at(Vector3::new(-3.0, 0.0, -2.0), [0.0, 1.2, 0.0]);
    let truth = ideal.render_into(&quad, &tp, 0, &mut img).unwrap();
    assert!(truth.visible);
    // Sky: 255 * 0.9 = 229.5 DN.
    assert_eq!(img.get_pixel(320, 0).0[0], 230);
    let bad = QuadPose::level(f64::NAN, 0.0, 3.0, 0.0);
    assert!(r.render_into(&bad, &tp, 0, &mut img).is_err());
    let mut wrong = GrayImage::new(10, 10);
    assert!(r
        .render_into(&QuadPose::level(0.0, 0.0, 3.0, 0.0), &tp, 0, &mut wrong)
        .is_err());
}

/// Area coverage agrees with the renderer's own 16 x 16 supersampling mode.
#[test]
fn area_and_supersample_modes_agree() {
    let mut fast = CameraParams::default().ideal_sensor();
    fast.render.antialias = Antialias::Area;
    let mut brute = fast.clone();
    brute.render.antialias = Antialias::Supersample;
    brute.render.supersample = 16;
    let (rf, rb) = (
        Renderer::new(&fast, &TargetParams::default(), 3).unwrap(),
        Renderer::new(&brute, &TargetParams::default(), 3).unwrap(),
    );
    for (quad, tp) in [
        (
            QuadPose::at(Vector3::new(-0.6, 0.5, -1.2), [0.05, -0.1, 0.4]),
            TargetPose::at(0.0, 0.0, 0.7),
        ),
        (
            QuadPose::level(0.2, -0.1, 4.0, 2.0),
            TargetPose::at(0.0, 0.0, -1.0),
        ),
    ] {
        let a = rf.render(&quad, &tp, 0).unwrap().0;
        let b = rb.render(&quad, &tp, 0).unwrap().0;
        let n = a.as_raw().len() as f64;
        let diffs: Vec<f64> = a
            .as_raw()
            .iter()
            .zip(b.as_raw())
            .map(|(&x, &y)| (x as f64 - y as f64).abs())
            .collect();
        let mean = diffs.iter().sum::<f64>() / n;
        let big = diffs.iter().filter(|&&d| d > 10.0).count() as f64 / n;
        // Edge pixels differ by the 1/16 quantisation of the brute force (up to ~6 DN at
        // axis-aligned cell edges) and by 4 x 4 versus 16 x 16 on the outline (~12 DN): a
        // fraction of the ~1 % of pixels on edges. A misclassified region would be tens of
        // DN over thousands of pixels.
        assert!(mean < 0.2, "mean |diff| {mean} DN");
        assert!(
            big < 0.002,
            "{:.4} % of pixels differ by > 10 DN",
            big * 100.0
        );
        eprintln!("mean |diff| {mean:.4} DN, {:.4} % > 10 DN", big * 100.0);
    }
}

/// An independent ray caster (f64, written from the scene's definition) with 16 x 16 samples
/// per pixel, on a uniform ground without shadow, against the renderer's fast paths (vector
/// plate lanes, analytic cell edges, side-face and ground shortcuts, linearised outline
/// samples) on oblique low views where the robot's sides fill a large area.
#[test]
fn renderer_matches_independent_ray_caster() {
    let mut cam = CameraParams::default()
        .ideal_sensor()
        .with_resolution(160, 120);
    cam.scene.ground_albedo_min = 0.4;
    cam.scene.ground_albedo_max = 0.4;
    cam.scene.shadow_strength = 0.0;
    let t = TargetParams::default();
    let r = Renderer::new(&cam, &t, 3).unwrap();
    let k = r.camera().k;
    let sc = &cam.scene;
    let bm = r.bitmap().clone();
    let cell = t.tag_size_m / bm.width_at_border as f64;
    let c0 = bm.total_width as f64 / 2.0;
    let half = t.plate_size_m / 2.0;
    for (quad, tp) in [
        // Tilted towards the robot from the south-east: two sides in view, large.
        (
            QuadPose::at(Vector3::new(-0.3, 0.25, -1.0), [0.35, 0.4, 0.0]),
            TargetPose::at(0.0, 0.0, 0.7),
        ),
        (
            QuadPose::at(Vector3::new(0.25, -0.4, -1.8), [-0.14, 0.07, -1.0]),
            TargetPose::at(0.1, 0.0, 2.0),
        ),
    ] {
        let img = r.render(&quad, &tp, 0).unwrap().0;
        let [phi, theta, psi] = quad.euler_rad;
        // Camera axes (section 5.3) to NED.
        let r_vc = (Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
            * body_from_vehicle(phi, theta, psi))
        .transpose();
        let c = quad.position_ned_m;
        let (sn, cs) = tp.heading_rad.sin_cos();
        let (fwd, right) = (Vector3::new(cs, sn, 0.0), Vector3::new(-sn, cs, 0.0));
        let centre = Vector3::new(tp.north_m, tp.east_m, 0.0);
        // Robot-frame (right, forward) coordinates of a NED point.
        let local = |p: Vector3<f64>| ((p - centre).dot(&right), (p - centre).dot(&fwd));
        let on_plate = |(x, y): (f64, f64)| x.abs() <= half && y.abs() <= half;
        let trace = |u: f64, v: f64| -> f64 {
            let d = r_vc * Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
            if d.z <= 0.0 {
                return sc.sky_albedo;
            }
            let top = c + d * ((-t.plate_height_m - c.z) / d.z);
            let ground = c + d * (-c.z / d.z);
            let (lt, lg) = (local(top), local(ground));
            if on_plate(lt) {
                let s = (c0 + lt.0 / cell).floor() as usize;
                let tt = (c0 - lt.1 / cell).floor() as usize;
                let white = s >= bm.total_width || tt >= bm.total_width || bm.is_white(s, tt);
                return if white {
                    sc.white_albedo
                } else {
                    sc.black_albedo
                };
            }
            // The ray between the two planes crosses the footprint square (clip the segment
            // to the square's slabs, Liang-Barsky): a side.
            let (mut t0, mut t1) = (0.0f64, 1.0f64);
            for (p0, p1) in [(lt.0, lg.0), (lt.1, lg.1)] {
                let dp = p1 - p0;
                if dp.abs() < 1e-15 {
                    if p0.abs() > half {
                        t1 = -1.0;
                    }
                    continue;
                }
                let (a, b) = ((-half - p0) / dp, (half - p0) / dp);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
            if t0 <= t1 {
                sc.side_albedo
            } else {
                sc.ground_albedo_min
            }
        };
        let n = 16;
        let (mut sum, mut big, mut count) = (0.0, 0, 0);
        for y in 0..k.height {
            for x in 0..k.width {
                let mut acc = 0.0;
                for j in 0..n {
                    for i in 0..n {
                        let ox = (i as f64 + 0.5) / n as f64 - 0.5;
                        let oy = (j as f64 + 0.5) / n as f64 - 0.5;
                        acc += trace(x as f64 + ox, y as f64 + oy);
                    }
                }
                let want = 255.0 * acc / (n * n) as f64;
                let d = (img.get_pixel(x, y).0[0] as f64 - want).abs();
                sum += d;
                count += 1;
                if d > 10.0 {
                    big += 1;
                }
            }
        }
        let mean = sum / count as f64;
        let frac = big as f64 / count as f64;
        eprintln!("mean |diff| {mean:.4} DN, {:.3} % > 10 DN", frac * 100.0);
        // Rounding (<= 0.5 DN) plus, on edge pixels only, the caster's 1/16 quantisation and
        // the renderer's 4 x 4 outline samples (up to ~1/8 of the white-side contrast, 22 DN).
        // Measured: mean 0.16 / 0.06 DN; the 22 / 1 pixels above 10 DN (<= 17 DN) all lie on the
        // plate's outline, the 4 x 4 quantisation. A misclassified region (a
        // side drawn as ground, cells shifted) would be tens of DN over many pixels.
        assert!(mean < 0.3, "mean |diff| {mean} DN");
        assert!(
            frac < 0.005,
            "{:.3} % of pixels differ by > 10 DN",
            frac * 100.0
        );
    }
}
