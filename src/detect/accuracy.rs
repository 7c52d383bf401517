//! Detector accuracy against the camera renderer's analytic ground truth.
//!
//! A seeded sweep of rendered frames: altitude, roll and pitch, yaw, the robot's heading, the
//! tag's position across the image, with sensor noise and motion blur on and off. Each frame is
//! given to every detector; the matched detection (right id, nearest centre) is scored against
//! [`FrameTruth`]: centre error, relative `eps_s` error, heading error, and the signed mean
//! corner offset (which measures a backend's pixel-convention shift). Frames where the tag is
//! at least `min_size_px` wide and fully in view (every corner at least `edge_margin_px`
//! inside the image) form the "target class", the frames the accuracy bounds apply to.

use super::{Detection, Detector, GrayView};
use crate::camera::TargetPose;
use crate::camera::{CameraParams, FrameTruth, QuadPose, RenderError, Renderer, TargetParams};
use crate::frames;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::f64::consts::PI;

/// Sensor conditions of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Condition {
    /// Read and shot noise on.
    pub noise: bool,
    /// The quadrotor and the robot move during the exposure.
    pub blur: bool,
}

impl Condition {
    /// The four combinations of noise and blur, clean first.
    pub const ALL: [Condition; 4] = [
        Condition {
            noise: false,
            blur: false,
        },
        Condition {
            noise: true,
            blur: false,
        },
        Condition {
            noise: false,
            blur: true,
        },
        Condition {
            noise: true,
            blur: true,
        },
    ];

    /// Short name of the condition: `clean`, `noise`, `blur` or `noise+blur`.
    pub fn label(&self) -> &'static str {
        match (self.noise, self.blur) {
            (false, false) => "clean",
            (true, false) => "noise",
            (false, true) => "blur",
            (true, true) => "noise+blur",
        }
    }
}

/// What to sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepSpec {
    /// Frames per condition.
    pub frames_per_condition: usize,
    /// Seed of the pose draws and the sensor noise.
    pub seed: u64,
    /// Altitude above the ground, m.
    pub altitude_m: (f64, f64),
    /// Draw the altitude log-uniformly (about as many frames per tag-size octave) instead of
    /// uniformly.
    pub altitude_log_uniform: bool,
    /// Largest |roll| and |pitch|, rad.
    pub max_tilt_rad: f64,
    /// Horizontal speed (m/s) and body rate (rad/s) bounds for the blurred frames.
    pub max_speed_mps: f64,
    /// Largest body rate for the blurred frames, rad/s.
    pub max_rate_rad_s: f64,
    /// The target class: tag at least this wide...
    pub min_size_px: f64,
    /// ...and every corner at least this far inside the image area.
    pub edge_margin_px: f64,
    /// Sensor conditions to sweep, each with `frames_per_condition` frames.
    pub conditions: Vec<Condition>,
}

impl Default for SweepSpec {
    fn default() -> Self {
        Self {
            frames_per_condition: 100,
            seed: 8,
            altitude_m: (1.0, 10.0),
            altitude_log_uniform: false,
            max_tilt_rad: 20f64.to_radians(),
            max_speed_mps: 3.0,
            max_rate_rad_s: 1.0,
            min_size_px: 30.0,
            edge_margin_px: 3.0,
            conditions: Condition::ALL.to_vec(),
        }
    }
}

/// One scored frame for one detector.
#[derive(Debug, Clone, Serialize)]
pub struct FrameScore {
    /// The frame's sensor conditions.
    pub condition: Condition,
    /// True tag size (square root of the corner quad's area), px.
    pub truth_size_px: f64,
    /// In the target class.
    pub in_class: bool,
    /// The tag is fully in view (any size).
    pub in_view: bool,
    /// `None` when missed.
    pub center_err_px: Option<[f64; 2]>,
    /// `size_px / truth - 1`; `None` when missed.
    pub size_rel_err: Option<f64>,
    /// Image-heading error, wrapped to (-pi, pi], rad; `None` when missed.
    pub heading_err_rad: Option<f64>,
    /// Mean signed corner error `(dx, dy)` of this frame.
    pub corner_mean_err_px: Option<[f64; 2]>,
    /// RMS corner error of this frame, px; `None` when missed.
    pub corner_rms_px: Option<f64>,
    /// Detections not matched to the tag.
    pub false_positives: usize,
}

/// Aggregates over a set of frame scores.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Stats {
    /// Frames scored.
    pub frames: usize,
    /// Frames in which the tag is detected.
    pub detected: usize,
    /// `detected / frames`.
    pub detection_rate: f64,
    /// RMS of the centre error over the detected frames, px.
    pub center_rms_px: f64,
    /// RMS and largest |.| of `size_px / truth - 1`.
    pub size_rel_rms: f64,
    /// Largest |`size_px / truth - 1`|.
    pub size_rel_max: f64,
    /// RMS of the heading error, deg.
    pub heading_rms_deg: f64,
    /// Largest |heading error|, deg.
    pub heading_max_deg: f64,
    /// RMS corner error over all matched corners, px.
    pub corner_rms_px: f64,
    /// Mean signed corner offset over all matched corners, px.
    pub corner_mean_px: [f64; 2],
    /// Detections not matched to the tag, summed over the frames.
    pub false_positives: usize,
}

impl Stats {
    /// Aggregates `scores` (error statistics over the frames where the tag is detected).
    pub fn of<'a>(scores: impl IntoIterator<Item = &'a FrameScore>) -> Stats {
        let mut s = Stats::default();
        let (mut c2, mut s2, mut h2, mut k2, mut m) = (0.0, 0.0, 0.0, 0.0, [0.0; 2]);
        for f in scores {
            s.frames += 1;
            s.false_positives += f.false_positives;
            let (Some(c), Some(e), Some(h), Some(cm), Some(cr)) = (
                f.center_err_px,
                f.size_rel_err,
                f.heading_err_rad,
                f.corner_mean_err_px,
                f.corner_rms_px,
            ) else {
                continue;
            };
            s.detected += 1;
            c2 += c[0] * c[0] + c[1] * c[1];
            s2 += e * e;
            s.size_rel_max = s.size_rel_max.max(e.abs());
            h2 += h * h;
            s.heading_max_deg = s.heading_max_deg.max(h.abs().to_degrees());
            k2 += cr * cr;
            m[0] += cm[0];
            m[1] += cm[1];
        }
        if s.frames > 0 {
            s.detection_rate = s.detected as f64 / s.frames as f64;
        }
        if s.detected > 0 {
            let n = s.detected as f64;
            s.center_rms_px = (c2 / n).sqrt();
            s.size_rel_rms = (s2 / n).sqrt();
            s.heading_rms_deg = (h2 / n).sqrt().to_degrees();
            s.corner_rms_px = (k2 / n).sqrt();
            s.corner_mean_px = [m[0] / n, m[1] / n];
        }
        s
    }
}

/// Scores a frame's detections against its truth.
pub(crate) fn score(
    condition: Condition,
    truth: &FrameTruth,
    tag_id: u32,
    dets: &[Detection],
    (w, h): (u32, u32),
    spec: &SweepSpec,
) -> FrameScore {
    let m = spec.edge_margin_px;
    let in_view = truth.visible
        && truth
            .corners
            .iter()
            .all(|c| crate::pixels::in_image(*c, (w, h), m));
    let in_class = in_view && truth.size_px >= spec.min_size_px;
    // The detection of our tag: right id, centre within half the tag's size.
    let gate = (0.5 * truth.size_px).max(3.0);
    let best = dets
        .iter()
        .enumerate()
        .filter(|(_, d)| d.id == tag_id && truth.visible)
        .map(|(i, d)| {
            (
                i,
                (d.center[0] - truth.center[0]).hypot(d.center[1] - truth.center[1]),
            )
        })
        .filter(|(_, e)| *e <= gate)
        .min_by(|a, b| a.1.total_cmp(&b.1));
    let mut fs = FrameScore {
        condition,
        truth_size_px: truth.size_px,
        in_class,
        in_view,
        center_err_px: None,
        size_rel_err: None,
        heading_err_rad: None,
        corner_mean_err_px: None,
        corner_rms_px: None,
        false_positives: dets.len() - usize::from(best.is_some()),
    };
    if let Some((i, _)) = best {
        let d = &dets[i];
        fs.center_err_px = Some([d.center[0] - truth.center[0], d.center[1] - truth.center[1]]);
        fs.size_rel_err = Some(d.size_px / truth.size_px - 1.0);
        fs.heading_err_rad = Some(frames::wrap_angle(d.heading_rad - truth.heading_rad));
        let (mut mx, mut my, mut r2) = (0.0, 0.0, 0.0);
        for (p, q) in d.corners.iter().zip(&truth.corners) {
            let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
            mx += 0.25 * dx;
            my += 0.25 * dy;
            r2 += 0.25 * (dx * dx + dy * dy);
        }
        fs.corner_mean_err_px = Some([mx, my]);
        fs.corner_rms_px = Some(r2.sqrt());
    }
    fs
}

/// A pose for the sweep: the tag's centre lands near a uniformly drawn pixel.
fn draw_pose(
    rng: &mut ChaCha8Rng,
    r: &Renderer,
    spec: &SweepSpec,
    blur: bool,
) -> Option<(QuadPose, TargetPose)> {
    let k = r.camera().k;
    let alt = if spec.altitude_log_uniform {
        rng.gen_range(spec.altitude_m.0.ln()..=spec.altitude_m.1.ln())
            .exp()
    } else {
        rng.gen_range(spec.altitude_m.0..=spec.altitude_m.1)
    };
    let t = spec.max_tilt_rad;
    let (phi, theta) = (rng.gen_range(-t..=t), rng.gen_range(-t..=t));
    let psi = rng.gen_range(-PI..PI);
    let u = rng.gen_range(0.0..k.width as f64 - 1.0);
    let v = rng.gen_range(0.0..k.height as f64 - 1.0);
    let mut quad = QuadPose::level(0.0, 0.0, alt, psi);
    quad.euler_rad = [phi, theta, psi];
    // The ray through (u, v), in NED, cut with the plate plane.
    let b_from_v = frames::body_from_vehicle(phi, theta, psi);
    let cam = r.camera();
    let ray = b_from_v.transpose() * cam.camera_from_body.transpose() * cam.ray_camera(u, v);
    let origin = quad.position_ned_m + b_from_v.transpose() * cam.offset_b;
    let plate_d = -r.target().plate_height_m;
    if ray.z <= 1e-6 || origin.z >= plate_d {
        return None;
    }
    let s = (plate_d - origin.z) / ray.z;
    let hit = origin + ray * s;
    let mut target = TargetPose::at(hit.x, hit.y, rng.gen_range(-PI..PI));
    if blur {
        let (vs, vd) = (
            rng.gen_range(0.0..=spec.max_speed_mps),
            rng.gen_range(-PI..PI),
        );
        let rr = spec.max_rate_rad_s;
        quad = quad.moving(
            Vector3::new(vs * vd.cos(), vs * vd.sin(), rng.gen_range(-0.5..=0.5)),
            [
                rng.gen_range(-rr..=rr),
                rng.gen_range(-rr..=rr),
                rng.gen_range(-rr..=rr),
            ],
        );
        target.speed_mps = rng.gen_range(0.0..=1.0);
        target.turn_rate_rad_s = rng.gen_range(-0.5..=0.5);
    }
    Some((quad, target))
}

/// Renders the sweep and runs every detector on every frame; returns each detector's scores
/// (in the order given).
pub fn run_sweep(
    spec: &SweepSpec,
    camera: &CameraParams,
    target: &TargetParams,
    detectors: &mut [Box<dyn Detector>],
) -> Result<Vec<Vec<FrameScore>>, RenderError> {
    let mut out = vec![Vec::new(); detectors.len()];
    let mut dets = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let mut frame_no = 0u64;
    for &cond in &spec.conditions {
        let mut p = if cond.noise {
            camera.clone()
        } else {
            camera.without_noise()
        };
        p.sensor.motion_blur.enabled = cond.blur;
        let r = Renderer::new(&p, target, spec.seed ^ 0x5EED)?;
        let mut img = r.new_image();
        let size = (r.width(), r.height());
        let mut n = 0;
        while n < spec.frames_per_condition {
            let Some((quad, tpose)) = draw_pose(&mut rng, &r, spec, cond.blur) else {
                continue;
            };
            frame_no += 1;
            let truth = r.render_into(&quad, &tpose, frame_no, &mut img)?;
            let view = GrayView::from_gray(&img);
            for (d, scores) in detectors.iter_mut().zip(out.iter_mut()) {
                // A detector error on one frame counts as a miss.
                if d.detect_into(&view, None, &mut dets).is_err() {
                    dets.clear();
                }
                scores.push(score(cond, &truth, target.tag_id, &dets, size, spec));
            }
            n += 1;
        }
    }
    Ok(out)
}

/// Frames of bare ground (the robot far outside the view) for the false-positive check:
/// returns the number of detections each detector reports over `frames` frames.
pub fn bare_ground_detections(
    frames: usize,
    seed: u64,
    camera: &CameraParams,
    target: &TargetParams,
    detectors: &mut [Box<dyn Detector>],
) -> Result<Vec<usize>, RenderError> {
    let r = Renderer::new(camera, target, seed)?;
    let mut img = r.new_image();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut counts = vec![0; detectors.len()];
    let mut dets = Vec::new();
    let far = TargetPose::at(1.0e5, 1.0e5, 0.0);
    for i in 0..frames {
        let t = 20f64.to_radians();
        let mut quad = QuadPose::level(
            rng.gen_range(-500.0..500.0),
            rng.gen_range(-500.0..500.0),
            rng.gen_range(1.0..=10.0),
            rng.gen_range(-PI..PI),
        );
        quad.euler_rad[0] = rng.gen_range(-t..=t);
        quad.euler_rad[1] = rng.gen_range(-t..=t);
        r.render_into(&quad, &far, i as u64, &mut img)?;
        let view = GrayView::from_gray(&img);
        for (d, c) in detectors.iter_mut().zip(counts.iter_mut()) {
            if d.detect_into(&view, None, &mut dets).is_ok() {
                *c += dets.len();
            }
        }
    }
    Ok(counts)
}

/// Tag-size classes (truth `eps_s`, px; lower bound inclusive) the extended bench reports.
pub const SIZE_CLASSES_PX: [(f64, f64); 6] = [
    (15.0, 20.0),
    (20.0, 30.0),
    (30.0, 50.0),
    (50.0, 100.0),
    (100.0, 200.0),
    (200.0, f64::INFINITY),
];

/// Label of a size class, e.g. `20-30 px`.
pub fn size_class_label((lo, hi): (f64, f64)) -> String {
    if hi.is_finite() {
        format!("{lo:.0}-{hi:.0} px")
    } else {
        format!(">= {lo:.0} px")
    }
}

/// Frames fully in view whose tag size falls in `class`.
pub fn in_size_class(
    scores: &[FrameScore],
    (lo, hi): (f64, f64),
) -> impl Iterator<Item = &FrameScore> {
    scores
        .iter()
        .filter(move |f| f.in_view && f.truth_size_px >= lo && f.truth_size_px < hi)
}

/// One line of the accuracy table.
pub fn table_row(name: &str, group: &str, s: &Stats) -> String {
    format!(
        "{name:<18} {group:<22} {:>6} {:>7.1}% {:>9.3} {:>9.3}% {:>9.3}% {:>8.3} {:>8.3} {:>8.3} {:>+7.3} {:>+7.3}",
        s.frames,
        100.0 * s.detection_rate,
        s.center_rms_px,
        100.0 * s.size_rel_rms,
        100.0 * s.size_rel_max,
        s.heading_rms_deg,
        s.heading_max_deg,
        s.corner_rms_px,
        s.corner_mean_px[0],
        s.corner_mean_px[1],
    )
}

/// The table's header line.
pub fn table_header() -> String {
    format!(
        "{:<18} {:<22} {:>6} {:>8} {:>9} {:>10} {:>10} {:>8} {:>8} {:>8} {:>7} {:>7}",
        "detector",
        "frames",
        "n",
        "detect",
        "ctr_rms",
        "eps_rms",
        "eps_max",
        "hdg_rms",
        "hdg_max",
        "crn_rms",
        "crn_dx",
        "crn_dy"
    )
}
