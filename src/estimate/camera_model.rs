//! Camera measurement model: the tag centre pixel (eqs. 55-56), the image heading (57) and the
//! pixel size `eps_s`, through the **exact** projection of [`crate::camera::Camera`] (section
//! 5.3 mounting, tilt, offset, distortion), with numerical central-difference Jacobians, or
//! the small-angle model of section 6.6 for comparison. The filter's camera update is in
//! [`super::fuse_camera`]; the (re)initialisation from a frame uses the inverse models here
//! ([`CameraModel::position_from_size`], [`CameraModel::psi_rel_from_heading`]).
//!
//! Geometry: the tag centre is the origin of the relative frame, so seen from the quadrotor it
//! is at `-p` in vehicle-1 and at `p^b = R_v1^b(phi, theta) (-p)` in body coordinates
//! (`R_v1^b = R_phi R_theta`, errata item 4); [`Camera::point_in_camera`]'s transform (offset
//! and tilt) and [`Camera::project_camera`] give the pixel. The tag's border corners are
//! `-p + (S/2)(+-fwd +- right)` with `fwd = (cos psi_rel, -sin psi_rel, 0)` and
//! `right = (sin psi_rel, cos psi_rel, 0)` in vehicle-1 (see **Heading** below).
//!
//! A tag need not sit at the plate centre (the relative frame's origin): a tag of edge
//! `size_m` with centre offset `(o_f, o_r)` in the plate frame (forward along the robot's
//! heading, right) has its centre at `-p + o_f fwd + o_r right` (the offset turns with the
//! relative heading) and its corners at that point `+- (size_m/2)(fwd, right)`
//! ([`CameraModel::with_tag`]); a zero offset takes exactly the centred path.
//!
//! Measurement vector `z = (u, v, heading, eps_s)`: OpenCV pixels of the centre (so
//! `eps_x = u - cx`, `eps_y = v - cy`), radians, pixels.
//!
//! **Heading** (eq. 57 in the crate convention): the angle of the tag's forward direction
//! (centre to the middle of its top edge) measured in the image from `-y` (body forward)
//! towards `+x` (body right), wrapped to (-pi, pi]. In vehicle-1 the tag's forward axis is
//! `R_v^v1(psi) (cos psi_t, sin psi_t, 0) = (cos(-psi_rel), sin(-psi_rel), 0)` and its right
//! axis `(sin psi_rel, cos psi_rel, 0)`. The exact model projects the tag centre and its
//! top-edge corners and measures the angle between them in the image; a level quadrotor sees
//! `-psi_rel` (Beard's `pi/2 + psi` with the `pi/2` removed by measuring from the image `-y`
//! axis, and the sign fixed by `psi_rel = psi - psi_t`).
//!
//! **Size** `eps_s` (section 7.1, Fig. 18): the square root of the area of the tag's projected
//! quad (its black border), AprilTag's size convention. The exact model projects the four
//! border corners and takes the square root of the shoelace area, so it accounts for tilt,
//! perspective and the camera mounting; looking straight down it equals `f S / h` with
//! `h = -p_z` the height above the tag, the small-angle model.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::params::{CameraModelForm, CenterModel, CornerModel};
use super::state::{State, NX, PHI, PSI, PX, PY, PZ, THETA};
use crate::camera::Camera;
use crate::frames::{self, wrap_angle};

/// Dimension of the full camera measurement.
pub const NZ: usize = 4;
/// Indices into the camera measurement vector.
pub const ZU: usize = 0;
/// Index of the centre's pixel `v` (row).
pub const ZV: usize = 1;
/// Index of the image heading, rad.
pub const ZHEADING: usize = 2;
/// Index of the size `eps_s`, px.
pub const ZSIZE: usize = 3;

/// A full camera measurement `(u, v, heading, eps_s)`.
pub type CameraVector = SVector<f64, NZ>;
/// Jacobian of the camera measurement with respect to the nine navigation states.
pub type CameraJacobian = SMatrix<f64, NZ, NX>;

/// One camera frame's tag measurement, stamped with its exposure time by the caller (a
/// detection becomes one in the stage layer, [`crate::chain::camera_measurement`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraMeasurement {
    /// Tag centre, OpenCV pixel convention.
    pub center_px: [f64; 2],
    /// Image heading (crate convention), rad; `None` to skip the heading update.
    pub heading_rad: Option<f64>,
    /// `eps_s`, px; `None` to skip the size update.
    pub size_px: Option<f64>,
}

impl CameraMeasurement {
    /// Every provided number is finite.
    pub fn is_finite(&self) -> bool {
        self.center_px.iter().all(|v| v.is_finite())
            && self.heading_rad.is_none_or(f64::is_finite)
            && self.size_px.is_none_or(f64::is_finite)
    }
}

/// The geometry of the tag a measurement is of: its border edge and its centre's offset
/// from the plate centre (`[forward, right]`, plate frame), m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagGeometry {
    /// Edge of the tag's black border, m.
    pub size_m: f64,
    /// Centre offset from the plate centre, `[forward, right]`, plate frame, m.
    pub offset_m: [f64; 2],
}

/// Most tags one frame's measurement set holds (it is stored by value in the filter's
/// history of events, so it is kept small).
pub const MAX_SET: usize = 3;

/// One frame's measurements of several tags of the plate (fused by
/// [`crate::estimate::Ekf::fuse_camera_set`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraSet {
    n: usize,
    items: [(CameraMeasurement, TagGeometry); MAX_SET],
}

impl CameraSet {
    /// The first [`MAX_SET`] of `items` (the first is fused first and may initialise).
    pub fn new(items: &[(CameraMeasurement, TagGeometry)]) -> Self {
        let empty = CameraMeasurement {
            center_px: [f64::NAN; 2],
            heading_rad: None,
            size_px: None,
        };
        let mut out = [(
            empty,
            TagGeometry {
                size_m: f64::NAN,
                offset_m: [0.0; 2],
            },
        ); MAX_SET];
        let n = items.len().min(MAX_SET);
        out[..n].copy_from_slice(&items[..n]);
        Self { n, items: out }
    }

    /// The measurements with their tags' geometry, in fusion order.
    pub fn items(&self) -> &[(CameraMeasurement, TagGeometry)] {
        &self.items[..self.n]
    }

    /// Whether every measurement and geometry value is finite.
    pub fn is_finite(&self) -> bool {
        self.items().iter().all(|(m, g)| {
            m.is_finite() && g.size_m.is_finite() && g.offset_m.iter().all(|v| v.is_finite())
        })
    }
}

/// Rotation and tag axes for one attitude / relative heading.
struct Pose {
    /// `R_b^c R_v1^b`: vehicle-1 to camera.
    camera_from_v1: Matrix3<f64>,
    /// `(S/2) fwd` and `(S/2) right` in camera coordinates.
    half_fwd_c: Vector3<f64>,
    half_right_c: Vector3<f64>,
    /// The tag centre's offset from the plate centre, camera coordinates (`None`: centred).
    offset_c: Option<Vector3<f64>>,
}

/// The projected tag at one state: centre pixel, the image vector from the centre to the
/// middle of the top edge, and `eps_s`; with the line-fit corners, the samples each edge was
/// fitted with (kept for the Jacobian's perturbed evaluations, so that a count changing
/// between `+h` and `-h` cannot put a step into a difference).
struct Projected {
    center: [f64; 2],
    forward: [f64; 2],
    size: f64,
    edge_samples: [u16; 4],
}

impl Projected {
    fn heading(&self) -> f64 {
        heading_from_points([0.0, 0.0], self.forward)
    }

    fn to_vector(&self) -> CameraVector {
        CameraVector::new(self.center[0], self.center[1], self.heading(), self.size)
    }

    /// Central difference `(plus - minus) / (2 h)`; the heading difference is the signed
    /// angle between the two forward vectors (no wrapping needed).
    fn central_difference(plus: &Projected, minus: &Projected, h: f64) -> CameraVector {
        let (a, b) = (minus.forward, plus.forward);
        // Angle from a to b measured like the heading (from image -y towards +x): the
        // heading of b minus the heading of a. In the basis (-y, +x) a vector d has
        // coordinates (-d_y, d_x), so the 2-D cross product is a_x b_y - a_y b_x.
        let cross = a[0] * b[1] - a[1] * b[0];
        let dot = a[0] * b[0] + a[1] * b[1];
        let inv = 0.5 / h;
        CameraVector::new(
            (plus.center[0] - minus.center[0]) * inv,
            (plus.center[1] - minus.center[1]) * inv,
            cross.atan2(dot) * inv,
            (plus.size - minus.size) * inv,
        )
    }
}

/// AprilTag's sample count for refining one edge, `max(16, length / 8)` (apriltag.c,
/// `refine_edges`), from the chord between the projected corners, px.
fn detector_edge_samples(corners: &[[f64; 2]; 4]) -> [u16; 4] {
    std::array::from_fn(|e| {
        let (a, b) = (corners[e], corners[(e + 1) % 4]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        // Truncated like the library's integer division; capped so a huge quad stays cheap
        // (and within the Gauss rule's table).
        let range = crate::pixels::EDGE_RULE_SAMPLES;
        ((len / 8.0) as u16).clamp(*range.start(), *range.end())
    })
}

/// How a line-fit edge's sample sums are taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum EdgeSums {
    /// [`crate::pixels::edge_sample_rule`]'s Gauss rule (the model's).
    Quadrature,
    /// Every one of the detector's samples projected (the reference the rule is tested on).
    #[cfg_attr(not(test), allow(dead_code))]
    EverySample,
}

/// The camera measurement function `c(x)` for one camera and tag.
#[derive(Debug, Clone, Copy)]
pub struct CameraModel {
    /// The camera (intrinsics, distortion, mounting).
    pub camera: Camera,
    /// Edge of the tag's black border, m.
    pub tag_size_m: f64,
    /// The tag centre's offset from the plate centre, plate frame `[forward, right]`, m.
    pub tag_offset_m: [f64; 2],
    /// Exact or small-angle model.
    pub form: CameraModelForm,
    /// Which image point is predicted as the centre (exact model only).
    pub center_model: CenterModel,
    /// Which quad is predicted as the detector's corners (exact model only).
    pub corner_model: CornerModel,
    /// How the line-fit corners' edge sums are taken (the Gauss rule; every sample in tests).
    edge_sums: EdgeSums,
    /// Camera optical centre offset in camera coordinates, `R_b^c offset_b`.
    offset_c: Vector3<f64>,
}

impl CameraModel {
    /// The model of a centred tag of edge `tag_size_m` (m), predicting the projected centre and
    /// corners.
    pub fn new(camera: &Camera, tag_size_m: f64, form: CameraModelForm) -> Self {
        Self {
            camera: *camera,
            tag_size_m,
            tag_offset_m: [0.0, 0.0],
            form,
            center_model: CenterModel::Projected,
            corner_model: CornerModel::Projected,
            edge_sums: EdgeSums::Quadrature,
            offset_c: camera.camera_from_body * camera.offset_b,
        }
    }

    /// The same model predicting the centre as `c` says.
    pub fn with_center_model(mut self, c: CenterModel) -> Self {
        self.center_model = c;
        self
    }

    /// The reference for the Gauss rule: every detector sample projected.
    #[cfg(test)]
    fn with_every_edge_sample(mut self) -> Self {
        self.edge_sums = EdgeSums::EverySample;
        self
    }

    /// The same model predicting the detector's corners as `c` says.
    pub fn with_corner_model(mut self, c: CornerModel) -> Self {
        self.corner_model = c;
        self
    }

    /// The same model for a tag of edge `size_m` whose centre sits `offset_m` (`[forward,
    /// right]`, plate frame) from the plate centre.
    pub fn with_tag(mut self, size_m: f64, offset_m: [f64; 2]) -> Self {
        self.tag_size_m = size_m;
        self.tag_offset_m = offset_m;
        self
    }

    /// Mean focal length `sqrt(fx fy)`, px.
    pub fn focal_px(&self) -> f64 {
        (self.camera.k.fx * self.camera.k.fy).sqrt()
    }

    fn pose(&self, phi: f64, theta: f64, psi_rel: f64) -> Pose {
        let c = self.camera.camera_from_body * frames::body_from_vehicle1(phi, theta);
        self.pose_with_rotation(c, psi_rel)
    }

    fn pose_with_rotation(&self, c: Matrix3<f64>, psi_rel: f64) -> Pose {
        let (s, co) = psi_rel.sin_cos();
        let h = 0.5 * self.tag_size_m;
        let [of, or] = self.tag_offset_m;
        let offset_c = (self.tag_offset_m != [0.0, 0.0])
            .then(|| c * Vector3::new(of * co + or * s, -of * s + or * co, 0.0));
        Pose {
            camera_from_v1: c,
            half_fwd_c: c * Vector3::new(h * co, -h * s, 0.0),
            half_right_c: c * Vector3::new(h * s, h * co, 0.0),
            offset_c,
        }
    }

    /// Exact model at one pose: project the centre and the four border corners (or the
    /// detector's line-fit corners, [`CameraModel::line_fit_corners`], fitting each edge with
    /// `edge_samples` points, or with the detector's own count when `None`).
    fn eval_exact(
        &self,
        pose: &Pose,
        p: &Vector3<f64>,
        edge_samples: Option<[u16; 4]>,
    ) -> Option<Projected> {
        let cam = &self.camera;
        // Tag centre relative to the optical centre, camera coordinates:
        // R_b^c (R_v1^b (-p) - offset_b), as in Camera::point_in_camera.
        let mut t0 = -(pose.camera_from_v1 * p) - self.offset_c;
        if let Some(o) = pose.offset_c {
            t0 += o;
        }
        let (a, b) = (pose.half_fwd_c, pose.half_right_c);
        let center = cam.project_camera(&t0)?;
        let corners_c = [t0 + a - b, t0 + a + b, t0 - a + b, t0 - a - b];
        let projected = [
            cam.project_camera(&corners_c[0])?,
            cam.project_camera(&corners_c[1])?,
            cam.project_camera(&corners_c[2])?,
            cam.project_camera(&corners_c[3])?,
        ];
        // Straight edges stay straight without distortion: the fit would return the projected
        // corners, so they are used as they are.
        let (quad, edge_samples) =
            if self.corner_model == CornerModel::LineFit && !cam.distortion.is_zero() {
                let n = edge_samples.unwrap_or_else(|| detector_edge_samples(&projected));
                (self.line_fit_corners(&corners_c, &projected, n)?, n)
            } else {
                (projected, [0; 4])
            };
        let [fl, fr, br, bl] = quad;
        // The detectors report the homography's image of the centre, the intersection of the
        // diagonals of the (distorted) corners.
        let center = match self.center_model {
            CenterModel::Projected => center,
            CenterModel::Diagonals => crate::pixels::diagonal_intersection(&quad)?,
        };
        // The shared convention's top-edge midpoint, on the quad in AprilTag order.
        let mid = crate::pixels::top_edge_midpoint(&[bl, br, fr, fl]);
        Some(Projected {
            center,
            forward: [mid[0] - center[0], mid[1] - center[1]],
            size: size_from_corners(&quad),
            edge_samples,
        })
    }

    /// The corners AprilTag's edge refinement reports for the tag whose border corners are
    /// `corners_c` (camera coordinates, cyclic): each edge is sampled at `n` interior points
    /// `alpha = (1 + s) / (n + 1)` (the library skips the corners), the points are projected
    /// through the lens (so they lie on the bowed image of the straight edge), a line is fitted
    /// to them by total least squares, and adjacent lines are intersected. Sampling uniformly
    /// along the 3-D edge rather than along the image chord differs by the perspective's
    /// second order over one edge, far below the detector's noise. `projected` are the
    /// corners' pixels (each edge's moments are taken about its first corner).
    ///
    /// The fit needs only the samples' sums of `u, v, u^2, u v, v^2`, smooth functions of
    /// `alpha`, so they are taken by [`crate::pixels::edge_sample_rule`]'s 5-node Gauss rule
    /// for those `n` points: 20 lens evaluations instead of 64 or more. Through the shipped
    /// k1 = -0.28 lens the prediction moves by at most 3.4e-6 px (4 nodes: 4.3e-4 px; 6
    /// nodes: 1.8e-8 px), measured by the test `quadrature_matches_every_sample`.
    fn line_fit_corners(
        &self,
        corners_c: &[Vector3<f64>; 4],
        projected: &[[f64; 2]; 4],
        edge_samples: [u16; 4],
    ) -> Option<[[f64; 2]; 4]> {
        let mut lines = [crate::pixels::Line {
            point: [0.0; 2],
            dir: [0.0; 2],
        }; 4];
        for (e, line) in lines.iter_mut().enumerate() {
            let (a, b) = (corners_c[e], corners_c[(e + 1) % 4]);
            let n = edge_samples[e].max(2);
            let mut fit = crate::pixels::LineFit::new(projected[e]);
            match crate::pixels::edge_sample_rule(n)
                .filter(|_| self.edge_sums == EdgeSums::Quadrature)
            {
                Some(rule) => {
                    for &[alpha, w] in rule {
                        fit.add_weighted(self.camera.project_camera(&(a + (b - a) * alpha))?, w);
                    }
                }
                None => {
                    let inv = 1.0 / f64::from(n + 1);
                    for s in 0..n {
                        let alpha = f64::from(1 + s) * inv;
                        fit.add(self.camera.project_camera(&(a + (b - a) * alpha))?);
                    }
                }
            }
            *line = fit.line()?;
        }
        // Corner k joins edge k - 1 (ending at it) and edge k (starting at it).
        let mut quad = [[0.0; 2]; 4];
        for (k, corner) in quad.iter_mut().enumerate() {
            *corner = crate::pixels::intersect_lines(&lines[(k + 3) % 4], &lines[k])?;
        }
        Some(quad)
    }

    /// Section 6.6's small-angle pixel model. Written for the target relative to the
    /// quadrotor, it is a ratio of two linear forms in `p`, so it holds unchanged for this
    /// crate's `p` (quadrotor relative to target): `eps_x = f (phi theta p_x + p_y + phi p_z) /
    /// (theta p_x - phi p_y + p_z)`, `eps_y = f (-p_x + theta p_z) / (theta p_x - phi p_y +
    /// p_z)`; heading `-psi_rel`; size `f S / (-p_z)`. Ignores mounting, tilt and distortion.
    fn eval_small_angle(&self, x: &State) -> Option<CameraVector> {
        let k = &self.camera.k;
        // An offset tag: the quadrotor relative to the tag centre.
        let [of, or] = self.tag_offset_m;
        let (sn, cs) = x[PSI].sin_cos();
        let (px, py, pz) = if self.tag_offset_m == [0.0, 0.0] {
            (x[PX], x[PY], x[PZ])
        } else {
            (
                x[PX] - (of * cs + or * sn),
                x[PY] - (-of * sn + or * cs),
                x[PZ],
            )
        };
        let (phi, theta) = (x[PHI], x[THETA]);
        let den = theta * px - phi * py + pz;
        if den > -1e-9 {
            return None;
        }
        let ex = k.fx * (phi * theta * px + py + phi * pz) / den;
        let ey = k.fy * (-px + theta * pz) / den;
        Some(CameraVector::new(
            ex + k.cx,
            ey + k.cy,
            heading_small_angle(x),
            size_small_angle(x, self.focal_px(), self.tag_size_m)?,
        ))
    }

    /// Predicted measurement `c(x) = (u, v, heading, eps_s)`; `None` if the tag centre or a
    /// corner is behind the camera.
    pub fn predict(&self, x: &State) -> Option<CameraVector> {
        match self.form {
            CameraModelForm::Exact => {
                let pose = self.pose(x[PHI], x[THETA], x[PSI]);
                self.eval_exact(&pose, &Vector3::new(x[PX], x[PY], x[PZ]), None)
                    .map(|pr| pr.to_vector())
            }
            CameraModelForm::SmallAngle => self.eval_small_angle(x),
        }
    }

    /// Predicted measurement and its central-difference Jacobian, with step `step_m` on the
    /// position states and `step_rad` on the angles (the velocity columns are exactly zero;
    /// heading differences are wrapped). For the exact model the rotation is computed once for
    /// the three position columns.
    pub fn predict_with_jacobian(
        &self,
        x: &State,
        step_m: f64,
        step_rad: f64,
    ) -> Option<(CameraVector, CameraJacobian)> {
        let mut jac = CameraJacobian::zeros();
        match self.form {
            CameraModelForm::Exact => {
                let pose = self.pose(x[PHI], x[THETA], x[PSI]);
                let p = Vector3::new(x[PX], x[PY], x[PZ]);
                let nominal = self.eval_exact(&pose, &p, None)?;
                let z = nominal.to_vector();
                let n = Some(nominal.edge_samples);
                for (k, col) in [PX, PY, PZ].into_iter().enumerate() {
                    let mut dp = Vector3::zeros();
                    dp[k] = step_m;
                    let zp = self.eval_exact(&pose, &(p + dp), n)?;
                    let zm = self.eval_exact(&pose, &(p - dp), n)?;
                    jac.set_column(col, &Projected::central_difference(&zp, &zm, step_m));
                }
                for (k, col) in [PHI, THETA].into_iter().enumerate() {
                    let mut a = [x[PHI], x[THETA], x[PSI]];
                    a[k] += step_rad;
                    let zp = self.eval_exact(&self.pose(a[0], a[1], a[2]), &p, n)?;
                    a[k] -= 2.0 * step_rad;
                    let zm = self.eval_exact(&self.pose(a[0], a[1], a[2]), &p, n)?;
                    jac.set_column(col, &Projected::central_difference(&zp, &zm, step_rad));
                }
                // The relative heading only turns the tag: the rotation is unchanged.
                let rot = pose.camera_from_v1;
                let pp = self.pose_with_rotation(rot, x[PSI] + step_rad);
                let pm = self.pose_with_rotation(rot, x[PSI] - step_rad);
                let zp = self.eval_exact(&pp, &p, n)?;
                let zm = self.eval_exact(&pm, &p, n)?;
                jac.set_column(PSI, &Projected::central_difference(&zp, &zm, step_rad));
                Some((z, jac))
            }
            CameraModelForm::SmallAngle => {
                let z = self.eval_small_angle(x)?;
                for (col, h) in [
                    (PX, step_m),
                    (PY, step_m),
                    (PZ, step_m),
                    (PHI, step_rad),
                    (THETA, step_rad),
                    (PSI, step_rad),
                ] {
                    let mut xp = *x;
                    let mut xm = *x;
                    xp[col] += h;
                    xm[col] -= h;
                    let zp = self.eval_small_angle(&xp)?;
                    let zm = self.eval_small_angle(&xm)?;
                    let mut d = (zp - zm) / (2.0 * h);
                    d[ZHEADING] = wrap_angle(zp[ZHEADING] - zm[ZHEADING]) / (2.0 * h);
                    jac.set_column(col, &d);
                }
                Some((z, jac))
            }
        }
    }

    /// Unit ray towards pixel `(u, v)` in vehicle-1 coordinates, and the camera offset in
    /// vehicle-1, at attitude `(phi, theta)`.
    fn ray_v1(&self, phi: f64, theta: f64, center_px: [f64; 2]) -> (Vector3<f64>, Vector3<f64>) {
        let v1_from_body = frames::body_from_vehicle1(phi, theta).transpose();
        let body_from_camera = self.camera.camera_from_body.transpose();
        let ray_c = self.camera.ray_camera(center_px[0], center_px[1]);
        (
            v1_from_body * body_from_camera * ray_c,
            v1_from_body * self.camera.offset_b,
        )
    }

    /// Relative position `p` that puts the tag centre on the ray of `center_px`, at attitude
    /// `(phi, theta)`, given the height `h_m = -p_z` of the quadrotor above the tag. `None` if
    /// the ray does not point down (within ~3 deg of the horizon or above it).
    pub fn position_from_height(
        &self,
        phi: f64,
        theta: f64,
        center_px: [f64; 2],
        h_m: f64,
    ) -> Option<Vector3<f64>> {
        let (ray, off) = self.ray_v1(phi, theta, center_px);
        if ray.z < 0.05 || h_m.is_nan() || h_m <= 0.0 {
            return None;
        }
        // Tag relative to the quadrotor: off + lambda ray, with z component h.
        let lambda = (h_m - off.z) / ray.z;
        (lambda > 0.0).then(|| -(off + ray * lambda))
    }

    /// Relative position from the centre pixel and the pixel size: the range along the ray
    /// follows from the small-patch projected area `eps_s^2 = f^2 S^2 |n . P| / Z^3` (`P` the
    /// tag centre in camera coordinates, `Z` its depth, `n` the tag normal), i.e.
    /// `lambda = f S sqrt(|n . r| / r_z^3) / eps_s` for the unit ray `r`; exact for a small tag
    /// seen head-on, second order in `S / range` otherwise (the update refines it). Lens
    /// distortion's local area scale is divided out.
    pub fn position_from_size(
        &self,
        phi: f64,
        theta: f64,
        center_px: [f64; 2],
        size_px: f64,
    ) -> Option<Vector3<f64>> {
        if size_px.is_nan() || size_px <= 0.0 {
            return None;
        }
        let ray_c = self.camera.ray_camera(center_px[0], center_px[1]);
        let camera_from_v1 = self.camera.camera_from_body * frames::body_from_vehicle1(phi, theta);
        let n_c = camera_from_v1 * Vector3::z();
        let cos_n = n_c.dot(&ray_c).abs();
        if ray_c.z < 0.05 || cos_n < 0.05 {
            return None;
        }
        // Lens distortion scales small areas by det(d distorted / d undistorted).
        let d = &self.camera.distortion;
        let (xn, yn) = (ray_c.x / ray_c.z, ray_c.y / ray_c.z);
        let e = 1e-6;
        let (ax, ay) = d.apply(xn + e, yn);
        let (bx, by) = d.apply(xn - e, yn);
        let (cx, cy) = d.apply(xn, yn + e);
        let (dx, dy) = d.apply(xn, yn - e);
        let det = ((ax - bx) * (cy - dy) - (cx - dx) * (ay - by)) / (4.0 * e * e);
        if det.is_nan() || det <= 0.05 {
            return None;
        }
        let size_undistorted = size_px / det.sqrt();
        let lambda =
            self.focal_px() * self.tag_size_m * (cos_n / ray_c.z.powi(3)).sqrt() / size_undistorted;
        let (ray, off) = self.ray_v1(phi, theta, center_px);
        Some(-(off + ray * lambda))
    }

    /// Relative heading consistent with an image heading at the given position and attitude:
    /// `-heading` (exact for a level camera) refined by Newton steps on the exact model.
    pub fn psi_rel_from_heading(&self, x: &State, heading_rad: f64) -> f64 {
        let mut xs = *x;
        xs[PSI] = wrap_angle(-heading_rad);
        let h = 1e-6;
        for _ in 0..4 {
            let (mut xp, mut xm) = (xs, xs);
            xp[PSI] += h;
            xm[PSI] -= h;
            let (Some(z), Some(zp), Some(zm)) =
                (self.predict(&xs), self.predict(&xp), self.predict(&xm))
            else {
                break;
            };
            let slope = wrap_angle(zp[ZHEADING] - zm[ZHEADING]) / (2.0 * h);
            // d(heading)/d(psi_rel) = -1 for a level camera; keep that if the slope degenerates.
            let slope = if slope.abs() > 0.1 { slope } else { -1.0 };
            let step = heading_innovation(heading_rad, z[ZHEADING]) / slope;
            xs[PSI] = wrap_angle(xs[PSI] + step);
            if step.abs() < 1e-12 {
                break;
            }
        }
        xs[PSI]
    }
}

/// Heading of the image vector from `center` to `top_mid`, rad in (-pi, pi] (the crate's
/// convention, written once in [`crate::pixels`]).
pub use crate::pixels::heading_from_points;

/// Small-angle heading model (level camera): `-psi_rel`.
fn heading_small_angle(x: &State) -> f64 {
    wrap_angle(-x[PSI])
}

/// Heading innovation `y - h`, wrapped to (-pi, pi].
pub fn heading_innovation(measured_rad: f64, predicted_rad: f64) -> f64 {
    wrap_angle(measured_rad - predicted_rad)
}

/// Square root of the area of a quad given by its corners in cyclic order, px (the crate's
/// `eps_s`, written once in [`crate::pixels`]).
pub fn size_from_corners(c: &[[f64; 2]; 4]) -> f64 {
    crate::pixels::size_px(c)
}

/// Small-angle size model `eps_s = f S / (-p_z)`; `None` unless the quadrotor is above the tag.
fn size_small_angle(x: &State, focal_px: f64, tag_size_m: f64) -> Option<f64> {
    let h = -x[PZ];
    if h <= 1e-6 {
        return None;
    }
    Some(focal_px * tag_size_m / h)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Gauss rule against every detector sample, through the shipped EuRoC-like lens
    /// (k1 = -0.28, the strongest distortion tagloop ships), over relative positions that put
    /// the tag from the image centre to its corners, at 0.6-3 m, tilted up to 0.3 rad, and at
    /// four headings. The bound, 1e-4 px on the centre and size, is a hundredth of the line-fit
    /// model's measured residual against AprilTag (0.009-0.013 px centre RMS,
    /// tests/it/detect_distortion_model.rs), so the rule cannot be seen in any fit.
    #[test]
    fn quadrature_matches_every_sample() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/imperfect/camera.toml");
        let params: crate::camera::CameraParams = crate::params::load(&path).unwrap();
        let cam = params.camera().unwrap();
        assert!(!cam.distortion.is_zero());
        let model = CameraModel::new(&cam, 0.16, CameraModelForm::Exact)
            .with_center_model(CenterModel::Diagonals)
            .with_corner_model(CornerModel::LineFit);
        let reference = model.with_every_edge_sample();
        let (mut worst, mut checked) = ([0.0f64; 4], 0);
        for &h in &[0.6, 1.0, 1.8, 3.0] {
            for &(fx, fy) in &[(0.0, 0.0), (0.5, 0.0), (0.0, 0.5), (0.6, 0.45), (-0.6, 0.4)] {
                for &(phi, theta) in &[(0.0, 0.0), (0.3, -0.2), (-0.1, 0.3)] {
                    for &psi in &[0.0, 0.7, 2.0, -2.6] {
                        let mut x = State::zeros();
                        // Offsets as a fraction of the height (0.5 h is ~half the field).
                        x[PX] = -fy * h;
                        x[PY] = -fx * h;
                        x[PZ] = -h;
                        x[PHI] = phi;
                        x[THETA] = theta;
                        x[PSI] = psi;
                        let (Some(q), Some(r)) = (model.predict(&x), reference.predict(&x)) else {
                            continue;
                        };
                        let d = q - r;
                        let d_heading = crate::frames::wrap_angle(d[ZHEADING]);
                        for (w, v) in worst.iter_mut().zip([d[ZU], d[ZV], d_heading, d[ZSIZE]]) {
                            *w = w.max(v.abs());
                        }
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 150, "only {checked} poses in view");
        let [u, v, heading, size] = worst;
        assert!(u < 1e-4 && v < 1e-4 && size < 1e-4, "worst {worst:?} px");
        // A heading from corners 50+ px apart: 1e-4 px of corner is ~2e-6 rad.
        assert!(heading < 1e-5, "worst heading {heading} rad");
    }
}
