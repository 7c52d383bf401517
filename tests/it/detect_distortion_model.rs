//! The camera measurement model against the detector under strong lens distortion: render the
//! tag through `datasets/imperfect/camera.toml` (EuRoC-like barrel distortion, k1 = -0.28)
//! at poses spread over the image, detect it with each backend (shipped settings), and
//! compare the detector's size, centre and heading with the filter's prediction from the true
//! state, with the projected corners and with the line-fit corners (`corner_model`).
//!
//! The detector fits straight lines to edges that the lens bows outward, so its quad is larger
//! than the projected corners; the line-fit model predicts that. The same poses through the
//! undistorted camera give the detector's own bias (edge refinement, anti-aliasing), which
//! no corner model can explain and which the distorted residual is compared against.

use std::path::Path;

use nalgebra::Vector3;
use tagloop::camera::{CameraParams, QuadPose, Renderer, TargetParams, TargetPose};
use tagloop::chain;
use tagloop::detect::{self, DetectorConfig, GrayView};
use tagloop::estimate::camera_model::{CameraModel, ZHEADING, ZSIZE, ZU, ZV};
use tagloop::estimate::{CameraModelForm, CenterModel, CornerModel, EstimatorParams, State};
use tagloop::frames::wrap_angle;
use tagloop::params;

/// Signed errors (detected - predicted) of one pose: centre u, v (px), heading (rad), size (px).
type Errors = [f64; 4];

struct Rig {
    r: Renderer,
    det: Box<dyn detect::Detector>,
    target: TargetParams,
    projected: CameraModel,
    line_fit: CameraModel,
}

impl Rig {
    fn new(detector: &str, distorted: bool) -> Self {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/imperfect/camera.toml");
        let mut camera: CameraParams = params::load(&path).unwrap();
        if !distorted {
            camera.distortion = Default::default();
        }
        // Noise-free frames: the comparison is of the geometry, not of the sensor noise.
        let camera = camera.without_noise();
        let target: TargetParams = TargetParams::default();
        let cam = camera.camera().unwrap();
        let model = CameraModel::new(&cam, target.tag_size_m, CameraModelForm::Exact)
            .with_center_model(CenterModel::Diagonals);
        Self {
            r: Renderer::new(&camera, &target, 3).unwrap(),
            det: detect::create(detector, &DetectorConfig::embedded().unwrap()).unwrap(),
            projected: model.with_corner_model(CornerModel::Projected),
            line_fit: model.with_corner_model(CornerModel::LineFit),
            target,
        }
    }

    /// Detected minus predicted for both corner models, or `None` if the tag is not detected
    /// whole.
    fn errors(&mut self, quad: &QuadPose, tag: &TargetPose) -> Option<(Errors, Errors)> {
        let (img, truth) = self.r.render(quad, tag, 0).unwrap();
        if !truth.visible {
            return None;
        }
        let d = self.det.detect(&GrayView::from_gray(&img), None).unwrap();
        let d = d.first().filter(|d| !d.border)?;
        let tag_ned = Vector3::new(tag.north_m, tag.east_m, -self.target.plate_height_m);
        let x: State = chain::relative_truth(
            quad.position_ned_m,
            quad.velocity_ned_mps,
            quad.euler_rad,
            tag_ned,
            tag.speed_mps,
            tag.heading_rad,
        );
        let err = |m: &CameraModel| -> Errors {
            let z = m.predict(&x).unwrap();
            [
                d.center[0] - z[ZU],
                d.center[1] - z[ZV],
                wrap_angle(d.heading_rad - z[ZHEADING]),
                d.size_px - z[ZSIZE],
            ]
        };
        Some((err(&self.projected), err(&self.line_fit)))
    }
}

/// Poses that put the tag at the image centre and out towards its edges and corners (where
/// the distortion bows edges most), at 2-3.5 m, turned and slightly tilted.
fn poses() -> Vec<(QuadPose, TargetPose)> {
    let mut out = Vec::new();
    for (i, &alt) in [2.0, 2.6, 3.4].iter().enumerate() {
        for (j, &(n, e)) in [
            (0.0, 0.0),
            (0.9, 0.0),
            (0.0, 1.2),
            (-0.8, -1.1),
            (0.7, -1.3),
            (-0.5, 0.6),
        ]
        .iter()
        .enumerate()
        {
            let scale = alt / 3.0;
            let k = (i * 6 + j) as f64;
            let quad = QuadPose::at(
                Vector3::new(n * scale, e * scale, -alt),
                [0.03 * (k * 0.7).sin(), 0.03 * (k * 1.3).cos(), 0.2 * k],
            );
            out.push((quad, TargetPose::at(0.0, 0.0, 0.45 * k)));
        }
    }
    out
}

struct Stats {
    mean: Errors,
    rms: Errors,
    n: usize,
}

fn stats(errs: &[Errors]) -> Stats {
    let n = errs.len() as f64;
    let mut mean = [0.0; 4];
    let mut rms = [0.0; 4];
    for e in errs {
        for i in 0..4 {
            mean[i] += e[i] / n;
            rms[i] += e[i] * e[i] / n;
        }
    }
    Stats {
        mean,
        rms: rms.map(f64::sqrt),
        n: errs.len(),
    }
}

/// Errors of both models on both cameras, over the poses whose tag both cameras detect whole
/// (barrel distortion pulls the image in, so a tag near the edge can be whole in one only).
fn run(detector: &str) -> [Stats; 4] {
    let (mut plain, mut dist) = (Rig::new(detector, false), Rig::new(detector, true));
    let mut e: [Vec<Errors>; 4] = Default::default();
    for (q, t) in poses() {
        if let (Some((a, b)), Some((c, d))) = (plain.errors(&q, &t), dist.errors(&q, &t)) {
            for (v, x) in e.iter_mut().zip([a, b, c, d]) {
                v.push(x);
            }
        }
    }
    e.map(|v| stats(&v))
}

fn centre_rms(s: &Stats) -> f64 {
    s.rms[0].hypot(s.rms[1])
}

#[test]
fn line_fit_corners_predict_apriltags_quad_under_distortion() {
    check("apriltag");
}

/// OpenCV's shipped `corner_refinement = "edges"` (CORNER_REFINE_CONTOUR) also fits lines to
/// the contour's edge points.
#[cfg(feature = "opencv")]
#[test]
fn line_fit_corners_predict_opencvs_quad_under_distortion() {
    check("opencv");
}

fn check(detector: &str) {
    let [plain, plain_fit, proj, fit] = run(detector);
    for (name, s) in [
        ("undistorted, projected", &plain),
        ("undistorted, line fit", &plain_fit),
        ("distorted, projected", &proj),
        ("distorted, line fit", &fit),
    ] {
        eprintln!(
            "{detector} {name:24} n {:2}  mean u {:+.4} v {:+.4} px, heading {:+.5} rad, size {:+.4} px; \
             rms {:.4} {:.4} {:.5} {:.4}",
            s.n, s.mean[0], s.mean[1], s.mean[2], s.mean[3], s.rms[0], s.rms[1], s.rms[2], s.rms[3]
        );
    }
    assert!(
        plain.n >= 15,
        "only {} of {} poses detected in both",
        plain.n,
        poses().len()
    );
    // Without distortion the two models are the same function.
    for i in 0..4 {
        assert_eq!(plain.mean[i], plain_fit.mean[i]);
        assert_eq!(plain.rms[i], plain_fit.rms[i]);
    }
    // Size: the detector's own bias (undistorted) is what remains for any model; the
    // distortion adds the bow to the projected model's error.
    let bias = plain.mean[3];
    let proj_excess = proj.mean[3] - bias;
    let fit_excess = fit.mean[3] - bias;
    // The bow is a deterministic ~+0.1-0.2 % of the 40-80 px sizes here; a test that cannot
    // see it cannot test its removal.
    assert!(proj_excess > 0.03, "projected excess {proj_excess:+.4} px");
    // The line fit must remove at least three quarters of it (what may remain: sampling the
    // 3-D edge uniformly instead of the image chord, and the renderer's anti-aliasing of a
    // curved edge).
    assert!(
        fit_excess.abs() < 0.25 * proj_excess,
        "line-fit excess {fit_excess:+.4} px against projected {proj_excess:+.4} px"
    );
    // Centre: the edges bow by different amounts across the image, which moves the fitted
    // quad's diagonals; the projected corners miss that by far more than the detector's noise
    // (undistorted: 0.003 px opencv, 0.03 px apriltag). The fitted ones must stay within 1.5x
    // of that noise, or below half the centre noise floor the shipped filter assumes (a model
    // residual there is negligible against R).
    let floor = EstimatorParams::load_default()
        .unwrap()
        .camera
        .noise_by_size
        .map(|n| n.center_floor_px)
        .unwrap();
    let (c_plain, c_proj, c_fit) = (centre_rms(&plain), centre_rms(&proj), centre_rms(&fit));
    assert!(
        c_proj > 3.0 * c_plain.max(0.5 * floor),
        "projected centre rms {c_proj:.4} px"
    );
    assert!(
        c_fit < (1.5 * c_plain).max(0.5 * floor),
        "line-fit centre rms {c_fit:.4} px vs {c_plain:.4} (floor {floor} px)"
    );
}
