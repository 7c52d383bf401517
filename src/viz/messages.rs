//! The Foxglove messages a run's topics carry beside the images: stamps, the detection
//! overlay of `/camera/detections` and the `/tf` poses in the viewers' frames.

use crate::camera::Camera;
use crate::estimate::camera_model::{ZHEADING, ZSIZE, ZU, ZV};
use crate::estimate::{PHI, PSI, PX, PY, PZ, THETA};
use crate::frames;
use crate::rep103;
use crate::sim::FrameReport;
use foxglove::messages as fg;

pub(super) fn ts(t_ns: u64) -> fg::Timestamp {
    fg::Timestamp::new((t_ns / 1_000_000_000) as u32, (t_ns % 1_000_000_000) as u32)
}

/// Seconds of run time to a stamp; negative or non-finite times stamp 0.
pub fn ns(t_s: f64) -> u64 {
    crate::dataset::format::ns_from_s(t_s).unwrap_or(0)
}

fn color(r: f64, g: f64, b: f64) -> Option<fg::Color> {
    Some(fg::Color { r, g, b, a: 1.0 })
}

/// Foxglove pixel coordinates of a tagloop (OpenCV-convention) pixel.
fn px(p: [f64; 2]) -> fg::Point2 {
    fg::Point2 {
        x: p[0] + 0.5,
        y: p[1] + 0.5,
    }
}

fn polyline(
    t_ns: u64,
    kind: fg::points_annotation::Type,
    pts: Vec<fg::Point2>,
    c: Option<fg::Color>,
    thickness: f64,
) -> fg::PointsAnnotation {
    fg::PointsAnnotation {
        timestamp: Some(ts(t_ns)),
        r#type: kind as i32,
        points: pts,
        outline_color: c,
        outline_colors: vec![],
        fill_color: None,
        thickness,
        metadata: vec![],
    }
}

fn circle(t_ns: u64, p: [f64; 2], diameter: f64, c: Option<fg::Color>) -> fg::CircleAnnotation {
    fg::CircleAnnotation {
        timestamp: Some(ts(t_ns)),
        position: Some(px(p)),
        diameter,
        thickness: 2.0,
        fill_color: None,
        outline_color: c,
        metadata: vec![],
    }
}

/// The tip of a heading arrow of length `len` from `c` (crate heading convention: from image
/// -y towards +x).
fn heading_tip(c: [f64; 2], heading_rad: f64, len: f64) -> [f64; 2] {
    let (s, co) = heading_rad.sin_cos();
    [c[0] + len * s, c[1] - len * co]
}

/// The overlay of one frame.
pub fn annotations(t_ns: u64, r: &FrameReport<'_>) -> fg::ImageAnnotations {
    use fg::points_annotation::Type;
    let mut points = Vec::new();
    let mut circles = Vec::new();
    let mut texts = Vec::new();
    if let Some(d) = r.detection {
        points.push(polyline(
            t_ns,
            Type::LineLoop,
            d.corners.iter().map(|&c| px(c)).collect(),
            color(0.0, 0.86, 0.0),
            2.0,
        ));
        circles.push(circle(t_ns, d.center, 6.0, color(0.9, 0.0, 0.0)));
        let tip = heading_tip(d.center, d.heading_rad, 0.5 * d.size_px);
        let back = 0.15 * d.size_px;
        let l = heading_tip(tip, d.heading_rad + 2.6, back);
        let rr = heading_tip(tip, d.heading_rad - 2.6, back);
        points.push(polyline(
            t_ns,
            Type::LineList,
            vec![px(d.center), px(tip), px(tip), px(l), px(tip), px(rr)],
            color(1.0, 0.78, 0.0),
            2.0,
        ));
        texts.push(fg::TextAnnotation {
            timestamp: Some(ts(t_ns)),
            position: Some(px([d.corners[0][0], d.corners[0][1] + 14.0])),
            text: format!("id {} size {:.1} px", d.id, d.size_px),
            font_size: 12.0,
            text_color: color(0.0, 0.86, 0.0),
            background_color: Some(fg::Color {
                r: 0.0,
                g: 0.0,
                b: 0.0,
                a: 0.5,
            }),
            metadata: vec![],
        });
    }
    if let Some(roi) = r.roi {
        let (x0, y0) = (roi.x as f64, roi.y as f64);
        let (x1, y1) = (x0 + roi.width as f64, y0 + roi.height as f64);
        // ROI bounds are pixel edges already: no half-pixel shift.
        let p = |x: f64, y: f64| fg::Point2 { x, y };
        points.push(polyline(
            t_ns,
            Type::LineLoop,
            vec![p(x0, y0), p(x1, y0), p(x1, y1), p(x0, y1)],
            color(0.2, 0.4, 1.0),
            1.0,
        ));
    }
    if let Some(z) = r.predicted {
        let c = [z[ZU], z[ZV]];
        if c.iter().all(|v| v.is_finite()) && z[ZSIZE].is_finite() {
            // The predicted tag: a square of the predicted size turned by the predicted heading.
            let half = 0.5 * z[ZSIZE];
            let (s, co) = z[ZHEADING].sin_cos();
            let corner = |a: f64, b: f64| px([c[0] + a * co - b * s, c[1] + a * s + b * co]);
            points.push(polyline(
                t_ns,
                Type::LineLoop,
                vec![
                    corner(-half, -half),
                    corner(half, -half),
                    corner(half, half),
                    corner(-half, half),
                ],
                color(0.9, 0.0, 0.9),
                1.0,
            ));
            circles.push(circle(t_ns, c, 4.0, color(0.9, 0.0, 0.9)));
        }
    }
    if r.truth_center_px.iter().all(|v| v.is_finite()) {
        circles.push(circle(t_ns, r.truth_center_px, 3.0, color(0.0, 0.9, 0.9)));
    }
    fg::ImageAnnotations {
        timestamp: Some(ts(t_ns)),
        circles,
        points,
        texts,
        metadata: vec![],
    }
}

/// Spacing of the points that trace an overlay line on [`OVERLAY_TOPIC`], px: close
/// enough that the dots read as a line at a viewer's default point size.
pub const OVERLAY_SPACING_PX: f64 = 2.0;

/// Depth of the overlay points in the camera's optical frame, m. Any positive depth
/// projects to the same pixels; 1 m keeps the points inside a 3D view's camera frustum.
pub const OVERLAY_DEPTH_M: f64 = 1.0;

/// The topic of the overlay as points ([`overlay_points`]), under the image's topic so that
/// Rerun draws it in the image's view.
pub const OVERLAY_TOPIC: &str = "/camera/image/detections";

/// Number of points that trace a segment of `len_px`: both ends and one point every
/// [`OVERLAY_SPACING_PX`] between them.
fn segment_points(len_px: f64) -> usize {
    (len_px / OVERLAY_SPACING_PX).ceil().max(1.0) as usize + 1
}

/// Number of points on a circle of `diameter_px`: one every [`OVERLAY_SPACING_PX`] of the
/// circumference, at least 8.
fn circle_points(diameter_px: f64) -> usize {
    ((std::f64::consts::PI * diameter_px / OVERLAY_SPACING_PX).ceil() as usize).max(8)
}

/// The segments a points annotation draws, by its type.
fn segments(a: &fg::PointsAnnotation) -> Vec<(fg::Point2, fg::Point2)> {
    use fg::points_annotation::Type;
    let p = &a.points;
    let pair = |i: usize, j: usize| (p[i], p[j]);
    match Type::try_from(a.r#type) {
        Ok(Type::LineLoop) if p.len() > 1 => {
            (0..p.len()).map(|i| pair(i, (i + 1) % p.len())).collect()
        }
        Ok(Type::LineStrip) => (1..p.len()).map(|i| pair(i - 1, i)).collect(),
        Ok(Type::LineList) => (1..p.len()).step_by(2).map(|i| pair(i - 1, i)).collect(),
        // Points (and a one-point loop): each a zero-length segment, drawn as two points.
        _ => (0..p.len()).map(|i| pair(i, i)).collect(),
    }
}

/// `foxglove.Color` to RGBA bytes (white without a colour).
fn rgba(c: Option<&fg::Color>) -> [u8; 4] {
    let b = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    c.map_or([255; 4], |c| [b(c.r), b(c.g), b(c.b), b(c.a)])
}

/// The overlay `a` (lines and circles; the label text is left out) as a `foxglove.PointCloud`
/// in the `camera` frame: the lines traced by points [`OVERLAY_SPACING_PX`] apart, each
/// circle by a ring, every point at depth [`OVERLAY_DEPTH_M`] on the ray of its pixel
/// (`x = (u - cx) / fx * z`, `y = (v - cy) / fy * z`, with the `K` of
/// `/camera/calibration`), so that the camera's pinhole projects it onto the annotation's
/// pixel. Rerun's MCAP loader decodes this schema (it does not decode ImageAnnotations) and
/// projects the points into the image's 2D view. Points are `x, y, z` float32 then
/// `red, green, blue, alpha` uint8: 16 bytes each.
pub fn overlay_points(a: &fg::ImageAnnotations, camera: &Camera) -> fg::PointCloud {
    use fg::packed_element_field::NumericType;
    let k = &camera.k;
    let mut data = Vec::new();
    let mut push = |u: f64, v: f64, c: [u8; 4]| {
        let z = OVERLAY_DEPTH_M;
        for x in [(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z] {
            data.extend_from_slice(&(x as f32).to_le_bytes());
        }
        data.extend_from_slice(&c);
    };
    for pa in &a.points {
        let c = rgba(pa.outline_color.as_ref());
        for (p, q) in segments(pa) {
            let len = (q.x - p.x).hypot(q.y - p.y);
            let n = segment_points(len) - 1;
            for i in 0..=n {
                let f = i as f64 / n as f64;
                push(p.x + f * (q.x - p.x), p.y + f * (q.y - p.y), c);
            }
        }
    }
    for ci in &a.circles {
        let Some(o) = ci.position.as_ref() else {
            continue;
        };
        let c = rgba(ci.outline_color.as_ref());
        let n = circle_points(ci.diameter);
        for i in 0..n {
            let (s, co) = (std::f64::consts::TAU * i as f64 / n as f64).sin_cos();
            push(o.x + 0.5 * ci.diameter * co, o.y + 0.5 * ci.diameter * s, c);
        }
    }
    let field = |name: &str, offset: u32, ty: NumericType| fg::PackedElementField {
        name: name.into(),
        offset,
        r#type: ty as i32,
    };
    fg::PointCloud {
        timestamp: a.timestamp,
        frame_id: "camera".into(),
        pose: None,
        point_stride: 16,
        fields: vec![
            field("x", 0, NumericType::Float32),
            field("y", 4, NumericType::Float32),
            field("z", 8, NumericType::Float32),
            field("red", 12, NumericType::Uint8),
            field("green", 13, NumericType::Uint8),
            field("blue", 14, NumericType::Uint8),
            field("alpha", 15, NumericType::Uint8),
        ],
        data: data.into(),
    }
}

/// A pose in the viewers' frames: ENU position, FLU-to-ENU rotation.
fn transform(
    t_ns: u64,
    parent: &str,
    child: &str,
    p_enu: [f64; 3],
    q_wxyz: [f64; 4],
) -> fg::FrameTransform {
    fg::FrameTransform {
        timestamp: Some(ts(t_ns)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(fg::Vector3 {
            x: p_enu[0],
            y: p_enu[1],
            z: p_enu[2],
        }),
        rotation: Some(fg::Quaternion {
            x: q_wxyz[1],
            y: q_wxyz[2],
            z: q_wxyz[3],
            w: q_wxyz[0],
        }),
    }
}

/// The poses `/tf` shows (tagloop conventions in, viewer frames out).
pub(super) struct Poses {
    pub(super) quad_ned_m: [f64; 3],
    pub(super) quad_euler_rad: [f64; 3],
    /// The tag centre, NED.
    pub(super) tag_ned_m: [f64; 3],
    pub(super) robot_heading_rad: f64,
    /// The relative estimate (crate convention).
    pub(super) est_x: [f64; 9],
    pub(super) est_initialized: bool,
}

impl Poses {
    /// `world` (ENU) -> `quad` (truth, FLU), `robot` (tag centre), `quad_estimate` (the
    /// estimate placed on the true tag: `p_quad = p_tag + R_v^v1(psi_est)^T p`, with
    /// `psi_est = psi_rel + psi_t`); `quad` -> `camera` (optical frame).
    pub(super) fn transforms(&self, t_ns: u64, camera: &Camera) -> fg::FrameTransforms {
        let [phi, theta, psi] = self.quad_euler_rad;
        let q_quad =
            rep103::q_enu_flu_from_q_ned_frd(frames::quat_wxyz_from_euler(phi, theta, psi));
        let x = &self.est_x;
        let psi_est = x[PSI] + self.robot_heading_rad;
        let p_rel = nalgebra::Vector3::new(x[PX], x[PY], x[PZ]);
        let p_est = nalgebra::Vector3::from(self.tag_ned_m)
            + crate::frames::vehicle1_from_vehicle(psi_est).transpose() * p_rel;
        let q_est = rep103::q_enu_flu_from_q_ned_frd(frames::quat_wxyz_from_euler(
            x[PHI], x[THETA], psi_est,
        ));
        let r_flu_c = rep103::flu_from_camera(&camera.camera_from_body);
        let off = camera.offset_b;
        let mut transforms = vec![
            transform(
                t_ns,
                "world",
                "quad",
                rep103::enu_from_ned_vec(self.quad_ned_m),
                q_quad,
            ),
            transform(
                t_ns,
                "world",
                "robot",
                rep103::enu_from_ned_vec(self.tag_ned_m),
                rep103::q_enu_level_from_yaw_ned(self.robot_heading_rad),
            ),
            transform(
                t_ns,
                "quad",
                "camera",
                rep103::flu_from_frd_vec([off.x, off.y, off.z]),
                frames::quat_wxyz_from_matrix(&r_flu_c),
            ),
        ];
        if self.est_initialized && p_est.iter().all(|v| v.is_finite()) {
            transforms.push(transform(
                t_ns,
                "world",
                "quad_estimate",
                rep103::enu_from_ned_vec([p_est.x, p_est.y, p_est.z]),
                q_est,
            ));
        }
        fg::FrameTransforms { transforms }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The points of a cloud: `([x, y, z], [r, g, b, a])`.
    fn cloud_points(c: &fg::PointCloud) -> Vec<([f32; 3], [u8; 4])> {
        let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        c.data
            .chunks_exact(c.point_stride as usize)
            .map(|p| {
                (
                    [f(&p[0..4]), f(&p[4..8]), f(&p[8..12])],
                    [p[12], p[13], p[14], p[15]],
                )
            })
            .collect()
    }

    #[test]
    fn overlay_points_project_onto_the_annotation() {
        use fg::points_annotation::Type;
        let cam = Camera::ideal(crate::camera::Intrinsics {
            width: 640,
            height: 480,
            fx: 400.0,
            fy: 410.0,
            cx: 319.5,
            cy: 239.5,
        });
        let p = |x: f64, y: f64| fg::Point2 { x, y };
        let a = fg::ImageAnnotations {
            timestamp: Some(ts(5)),
            // A 10 px loop side, then a 3 px list segment: 6 + 6 + 6 + 6 and 3 points.
            points: vec![
                polyline(
                    5,
                    Type::LineLoop,
                    vec![
                        p(100.0, 50.0),
                        p(110.0, 50.0),
                        p(110.0, 60.0),
                        p(100.0, 60.0),
                    ],
                    color(0.0, 1.0, 0.0),
                    1.0,
                ),
                polyline(
                    5,
                    Type::LineList,
                    vec![p(0.0, 0.0), p(3.0, 0.0)],
                    color(1.0, 0.0, 0.0),
                    1.0,
                ),
            ],
            // pi * 4 / 2 rounds up to 7, below the minimum of 8.
            circles: vec![circle(5, [200.0, 100.0], 4.0, color(0.0, 0.0, 1.0))],
            texts: vec![],
            metadata: vec![],
        };
        let c = overlay_points(&a, &cam);
        assert_eq!(c.frame_id, "camera");
        let pts = cloud_points(&c);
        assert_eq!(pts.len(), 4 * 6 + 3 + 8);
        let k = &cam.k;
        // Pinhole projection of each point, as a viewer does with the calibration's K.
        let uv: Vec<[f64; 2]> = pts
            .iter()
            .map(|(x, _)| {
                let [x, y, z] = x.map(f64::from);
                assert!((z - OVERLAY_DEPTH_M).abs() < 1e-12);
                [k.fx * x / z + k.cx, k.fy * y / z + k.cy]
            })
            .collect();
        // float32 at 1 m: ~1e-7 relative, 1e-4 px at fx = 400.
        let near = |q: [f64; 2], w: [f64; 2]| (q[0] - w[0]).hypot(q[1] - w[1]) < 1e-3;
        assert!(near(uv[0], [100.0, 50.0]) && near(uv[1], [102.0, 50.0]));
        assert!(near(uv[5], [110.0, 50.0]) && near(uv[23], [100.0, 50.0]));
        assert!(near(uv[24], [0.0, 0.0]) && near(uv[26], [3.0, 0.0]));
        assert!(uv[27..]
            .iter()
            .all(|q| ((q[0] - 200.5).hypot(q[1] - 100.5) - 2.0).abs() < 1e-3));
        assert_eq!(pts[0].1, [0, 255, 0, 255]);
        assert_eq!(pts[24].1, [255, 0, 0, 255]);
        assert_eq!(pts[27].1, [0, 0, 255, 255]);
        // Nothing annotated: an empty cloud (which clears the previous frame's points).
        let empty = fg::ImageAnnotations::default();
        assert!(overlay_points(&empty, &cam).data.is_empty());
    }

    #[test]
    fn heading_arrow_points_up_the_image_at_zero() {
        let tip = heading_tip([10.0, 10.0], 0.0, 5.0);
        assert!((tip[0] - 10.0).abs() < 1e-12 && (tip[1] - 5.0).abs() < 1e-12);
        let tip = heading_tip([10.0, 10.0], std::f64::consts::FRAC_PI_2, 5.0);
        assert!((tip[0] - 15.0).abs() < 1e-12 && (tip[1] - 10.0).abs() < 1e-12);
    }
}
