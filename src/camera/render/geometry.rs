//! Scene geometry of a frame: the exposure instants (motion blur) and, per instant, the
//! homographies from ray coordinates to the plate top and the ground, the box's projected
//! outline and the pixel box outside which only plain ground is seen.

use super::sensor::SensorFrame;
use super::Renderer;
use crate::camera::params::MAX_MOTION_SAMPLES;
use crate::camera::scene::{QuadPose, TargetPose};
use crate::frames;
use nalgebra::{Matrix3, Vector3};

/// Maximum vertices of the box's projected outline (8 corners).
pub(super) const MAX_HULL: usize = 8;

/// Per-pixel rays when the lens distorts: undistorted normalised coordinates and their
/// Jacobian with respect to the pixel.
pub(super) struct RayMap {
    pub(super) xy: Vec<[f32; 2]>,
    pub(super) jac: Vec<[f32; 4]>,
}

/// The geometry of one instant of the exposure, in `f32` for the pixel loops. "Ray
/// coordinates" are the pixel itself without distortion, the undistorted normalised image
/// coordinates with it.
#[derive(Clone, Copy)]
pub(super) struct PoseGeom {
    /// Ray -> plate-top cell coordinates `(s den, t den, den)`; valid where `den > 0`.
    pub(super) top: [f32; 9],
    /// Ray -> ground `(texel_x den, texel_y den, s den, t den, den)`; valid where `den > 0`.
    pub(super) ground: [f32; 15],
    pub(super) top_visible: bool,
    pub(super) underground: bool,
    /// The camera's horizontal position in cell coordinates.
    pub(super) cam_cell: [f32; 2],
    /// Outline of the projected box in ray coordinates: `n . (a, b) + c`, outward positive,
    /// unit normals.
    pub(super) hull: [[f32; 3]; MAX_HULL],
    pub(super) n_hull: usize,
    /// A box corner is behind the camera: no outline, every pixel near the robot is
    /// evaluated in full.
    pub(super) whole: bool,
    /// Pixel box (x0, x1, y0, y1, inclusive) outside which only ground without shadow is seen.
    pub(super) bbox: [i32; 4],
}

impl PoseGeom {
    const EMPTY: Self = Self {
        top: [0.0; 9],
        ground: [0.0; 15],
        top_visible: false,
        underground: false,
        cam_cell: [0.0; 2],
        hull: [[0.0; 3]; MAX_HULL],
        n_hull: 0,
        whole: false,
        bbox: [0, -1, 0, -1],
    };

    #[inline(always)]
    pub(super) fn in_bbox(&self, x: i32, y: i32) -> bool {
        x >= self.bbox[0] && x <= self.bbox[1] && y >= self.bbox[2] && y <= self.bbox[3]
    }
}

pub(super) struct FrameSetup {
    pub(super) n: usize,
    pub(super) inv_n: f32,
    pub(super) geoms: [PoseGeom; MAX_MOTION_SAMPLES as usize],
    /// Union of the instants' pixel boxes.
    pub(super) bbox: [i32; 4],
    pub(super) sensor: SensorFrame,
}

#[inline(always)]
pub(super) fn hom3(h: &[f32], a: f32, b: f32) -> (f32, f32, f32) {
    (
        h[0] * a + h[1] * b + h[2],
        h[3] * a + h[4] * b + h[5],
        h[6] * a + h[7] * b + h[8],
    )
}

#[inline(always)]
pub(super) fn row(h: &[f32], i: usize, a: f32, b: f32) -> f32 {
    h[3 * i] * a + h[3 * i + 1] * b + h[3 * i + 2]
}

/// Jacobian in the pixel `(a, b)`, row-major, of the plane point `(s, t) = (row_k / row_w,
/// row_{k+1} / row_w)` with `w = k + 2`, at that point and `inv = 1 / row_w`: the plate top's
/// homography has `k = 0`, the ground map's plane coordinates `k = 2`.
#[inline(always)]
pub(super) fn plane_jacobian(h: &[f32], k: usize, s: f32, t: f32, inv: f32) -> [f32; 4] {
    let (u, v, w) = (3 * k, 3 * k + 3, 3 * k + 6);
    [
        (h[u] - s * h[w]) * inv,
        (h[u + 1] - s * h[w + 1]) * inv,
        (h[v] - t * h[w]) * inv,
        (h[v + 1] - t * h[w + 1]) * inv,
    ]
}

/// 2x2 product `j1 * j2`, row-major.
#[inline(always)]
pub(super) fn mul2(j1: [f32; 4], j2: [f32; 4]) -> [f32; 4] {
    [
        j1[0] * j2[0] + j1[1] * j2[2],
        j1[0] * j2[1] + j1[1] * j2[3],
        j1[2] * j2[0] + j1[3] * j2[2],
        j1[2] * j2[1] + j1[3] * j2[3],
    ]
}

/// Does the segment `p0 -> p1` meet the square `[lo, hi]^2`? Separating axes: the square's
/// two axes (bounding boxes) and the segment's normal (all four corners on one side).
#[inline]
pub(super) fn segment_hits_square(p0: [f32; 2], p1: [f32; 2], lo: f32, hi: f32) -> bool {
    if p0[0].max(p1[0]) < lo
        || p0[0].min(p1[0]) > hi
        || p0[1].max(p1[1]) < lo
        || p0[1].min(p1[1]) > hi
    {
        return false;
    }
    let (dx, dy) = (p1[0] - p0[0], p1[1] - p0[1]);
    let side = |x: f32, y: f32| dx * (y - p0[1]) - dy * (x - p0[0]);
    let c = [side(lo, lo), side(hi, lo), side(hi, hi), side(lo, hi)];
    !(c.iter().all(|&v| v > 0.0) || c.iter().all(|&v| v < 0.0))
}

/// [`segment_hits_square`] without short-circuit logic (the same comparisons, combined
/// with `&` and `|`), for vectorised loops.
#[inline(always)]
pub(super) fn segment_hits_square_lane(p0: [f32; 2], p1: [f32; 2], lo: f32, hi: f32) -> bool {
    let apart = (p0[0].max(p1[0]) < lo)
        | (p0[0].min(p1[0]) > hi)
        | (p0[1].max(p1[1]) < lo)
        | (p0[1].min(p1[1]) > hi);
    let (dx, dy) = (p1[0] - p0[0], p1[1] - p0[1]);
    let side = |x: f32, y: f32| dx * (y - p0[1]) - dy * (x - p0[0]);
    let c = [side(lo, lo), side(hi, lo), side(hi, hi), side(lo, hi)];
    let above = (c[0] > 0.0) & (c[1] > 0.0) & (c[2] > 0.0) & (c[3] > 0.0);
    let below = (c[0] < 0.0) & (c[1] < 0.0) & (c[2] < 0.0) & (c[3] < 0.0);
    !apart & !(above | below)
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in a y-up sense; returns the count.
pub(super) fn convex_hull(pts: &mut [[f64; 2]], out: &mut [[f64; 2]; 2 * MAX_HULL]) -> usize {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut k = 0;
    for &p in pts.iter() {
        while k >= 2 && cross(out[k - 2], out[k - 1], p) <= 0.0 {
            k -= 1;
        }
        out[k] = p;
        k += 1;
    }
    let lower = k + 1;
    for &p in pts.iter().rev().skip(1) {
        while k >= lower && cross(out[k - 2], out[k - 1], p) <= 0.0 {
            k -= 1;
        }
        out[k] = p;
        k += 1;
    }
    k.saturating_sub(1)
}

impl Renderer {
    /// A point of the plate top at cell coordinates `(s, t)`, NED.
    pub(super) fn plate_point(
        &self,
        target: &TargetPose,
        s: f64,
        t: f64,
        down_m: f64,
    ) -> Vector3<f64> {
        let c0 = self.total as f64 / 2.0;
        let (sn, cs) = target.heading_rad.sin_cos();
        let (right, fwd) = ([-sn, cs], [cs, sn]);
        let (ds, dt) = ((s - c0) * self.cell_m, (t - c0) * self.cell_m);
        Vector3::new(
            target.north_m + ds * right[0] - dt * fwd[0],
            target.east_m + ds * right[1] - dt * fwd[1],
            down_m,
        )
    }

    /// Pixel of a NED point seen from `quad` (with distortion).
    pub(super) fn project_ned(&self, quad: &QuadPose, p: &Vector3<f64>) -> Option<[f64; 2]> {
        let [phi, theta, psi] = quad.euler_rad;
        let p_b = frames::body_from_vehicle(phi, theta, psi) * (p - quad.position_ned_m);
        self.cam.project_body(&p_b)
    }

    /// Number of exposure instants the renderer integrates for this motion.
    pub fn exposure_samples(&self, quad: &QuadPose, target: &TargetPose) -> u32 {
        let mb = &self.params.sensor.motion_blur;
        let t_exp = self.params.sensor.exposure_time_s;
        if !mb.enabled || t_exp <= 0.0 {
            return 1;
        }
        let (q0, q1) = (quad.advanced(-0.5 * t_exp), quad.advanced(0.5 * t_exp));
        let (g0, g1) = (target.advanced(-0.5 * t_exp), target.advanced(0.5 * t_exp));
        let mut motion: f64 = 0.0;
        for (a, b) in self
            .tag_corners_ned(&g0)
            .iter()
            .zip(self.tag_corners_ned(&g1).iter())
        {
            if let (Some(p), Some(q)) = (self.project_ned(&q0, a), self.project_ned(&q1, b)) {
                motion = motion.max((p[0] - q[0]).hypot(p[1] - q[1]));
            }
        }
        // The ground under five image points, seen at the start and at the end.
        let k = &self.cam.k;
        let (w, h) = (k.width as f64 - 1.0, k.height as f64 - 1.0);
        let [phi, theta, psi] = q0.euler_rad;
        let r_cv = self.cam.camera_from_body * frames::body_from_vehicle(phi, theta, psi);
        let c = q0.position_ned_m
            + frames::body_from_vehicle(phi, theta, psi).transpose() * self.cam.offset_b;
        for (u, v) in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h), (k.cx, k.cy)] {
            let d = r_cv.transpose() * self.cam.ray_camera(u, v);
            if d.z > 1e-9 && c.z < 0.0 {
                let p = c + d * (-c.z / d.z);
                if let Some(q) = self.project_ned(&q1, &p) {
                    motion = motion.max((q[0] - u).hypot(q[1] - v));
                }
            }
        }
        let n = (motion / mb.px_per_sample).ceil();
        if n.is_finite() {
            (n as u32).clamp(1, mb.max_samples)
        } else {
            mb.max_samples
        }
    }

    pub(super) fn setup(&self, quad: &QuadPose, target: &TargetPose, frame: u64) -> FrameSetup {
        let n = self.exposure_samples(quad, target) as usize;
        let t_exp = self.params.sensor.exposure_time_s;
        let mut geoms = [PoseGeom::EMPTY; MAX_MOTION_SAMPLES as usize];
        let mut bbox = [i32::MAX, i32::MIN, i32::MAX, i32::MIN];
        for (k, g) in geoms.iter_mut().enumerate().take(n) {
            let dt = if n == 1 {
                0.0
            } else {
                t_exp * ((k as f64 + 0.5) / n as f64 - 0.5)
            };
            *g = self.geometry(&quad.advanced(dt), &target.advanced(dt));
            if g.bbox[0] <= g.bbox[1] && g.bbox[2] <= g.bbox[3] {
                bbox[0] = bbox[0].min(g.bbox[0]);
                bbox[1] = bbox[1].max(g.bbox[1]);
                bbox[2] = bbox[2].min(g.bbox[2]);
                bbox[3] = bbox[3].max(g.bbox[3]);
            }
        }
        if bbox[0] > bbox[1] {
            bbox = [0, -1, 0, -1];
        }
        FrameSetup {
            n,
            inv_n: 1.0 / n as f32,
            geoms,
            bbox,
            sensor: self.sensor_frame(frame),
        }
    }

    /// The homographies, outline and pixel box of one instant.
    pub(super) fn geometry(&self, quad: &QuadPose, target: &TargetPose) -> PoseGeom {
        let mut g = PoseGeom::EMPTY;
        let [phi, theta, psi] = quad.euler_rad;
        let r_bv = frames::body_from_vehicle(phi, theta, psi);
        let r_cv = self.cam.camera_from_body * r_bv;
        let c = quad.position_ned_m + r_bv.transpose() * self.cam.offset_b;
        let (w, h) = (self.width() as i32, self.height() as i32);
        if c.z >= -1e-6 {
            g.underground = true;
            return g;
        }
        let k = &self.cam.k;
        let kinv = Matrix3::new(
            1.0 / k.fx,
            0.0,
            -k.cx / k.fx,
            0.0,
            1.0 / k.fy,
            -k.cy / k.fy,
            0.0,
            0.0,
            1.0,
        );
        // NED direction of the ray through ray coordinates (a, b): m (a, b, 1).
        let m = if self.rays.is_some() {
            r_cv.transpose()
        } else {
            r_cv.transpose() * kinv
        };
        let (m0, m1, m2) = (m.row(0), m.row(1), m.row(2));
        let c0 = self.total as f64 / 2.0;
        let (sn, cs) = target.heading_rad.sin_cos();
        let (right, fwd) = ([-sn, cs], [cs, sn]);
        // Rows of (n', e', den) for the plane `p_d = z0`, where n', e' are the intersection's
        // north/east offsets from `origin` times den; den > 0 exactly where the ray meets the
        // plane in front of the camera.
        let plane = |z0: f64, origin: [f64; 2]| {
            let kz = z0 - c.z;
            let sg = kz.signum();
            let rn = ((c.x - origin[0]) * m2 + kz * m0) * sg;
            let re = ((c.y - origin[1]) * m2 + kz * m1) * sg;
            (rn, re, m2 * sg)
        };
        let to_cells = |rn: &nalgebra::RowVector3<f64>,
                        re: &nalgebra::RowVector3<f64>,
                        rd: &nalgebra::RowVector3<f64>| {
            let s = c0 * rd + (right[0] * rn + right[1] * re) / self.cell_m;
            let t = c0 * rd - (fwd[0] * rn + fwd[1] * re) / self.cell_m;
            (s, t)
        };
        let put = |dst: &mut [f32], r: &nalgebra::RowVector3<f64>| {
            for i in 0..3 {
                dst[i] = r[i] as f32;
            }
        };
        let tgt = [target.north_m, target.east_m];
        let z_top = -self.target.plate_height_m;
        g.top_visible = c.z < z_top - 1e-9;
        if g.top_visible {
            let (rn, re, rd) = plane(z_top, tgt);
            let (s, t) = to_cells(&rn, &re, &rd);
            put(&mut g.top[0..3], &s);
            put(&mut g.top[3..6], &t);
            put(&mut g.top[6..9], &rd);
        }
        {
            let tile = self.texture.tile_m();
            let origin = [(c.x / tile).floor() * tile, (c.y / tile).floor() * tile];
            let (rn, re, rd) = plane(0.0, origin);
            let texel = self.texture.texel_m;
            put(&mut g.ground[0..3], &(rn / texel));
            put(&mut g.ground[3..6], &(re / texel));
            let (rn, re, rd2) = plane(0.0, tgt);
            let (s, t) = to_cells(&rn, &re, &rd2);
            put(&mut g.ground[6..9], &s);
            put(&mut g.ground[9..12], &t);
            put(&mut g.ground[12..15], &rd);
        }
        let (dn, de) = (c.x - tgt[0], c.y - tgt[1]);
        g.cam_cell = [
            (c0 + (right[0] * dn + right[1] * de) / self.cell_m) as f32,
            (c0 - (fwd[0] * dn + fwd[1] * de) / self.cell_m) as f32,
        ];

        // Outline of the box and pixel box of box + shadow.
        let (lo, hi) = (self.plate_lo as f64, self.plate_hi as f64);
        let sq = [(lo, lo), (hi, lo), (hi, hi), (lo, hi)];
        let r_sh = self.shadow_radius_cells as f64;
        let to_cam = |p: Vector3<f64>| r_cv * (p - c);
        let ray_coords = |p: &Vector3<f64>| -> [f64; 2] {
            if self.rays.is_some() {
                [p.x / p.z, p.y / p.z]
            } else {
                [k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy]
            }
        };
        let mut box_pts = [[0.0f64; 2]; 8];
        let mut bbox_pts = [[0.0f64; 2]; 8];
        let mut behind = false;
        let mut shadow_behind = false;
        // Every point of box and shadow strictly behind the camera plane: the convex hull of
        // box and shadow lies behind it and no pixel's ray (always z > 0) can meet it.
        let mut all_behind = true;
        for (i, &(s, t)) in sq.iter().enumerate() {
            let top = to_cam(self.plate_point(target, s, t, z_top));
            let bottom = to_cam(self.plate_point(target, s, t, 0.0));
            let (es, et) = (
                if s < c0 { s - r_sh } else { s + r_sh },
                if t < c0 { t - r_sh } else { t + r_sh },
            );
            let shadow = to_cam(self.plate_point(target, es, et, 0.0));
            all_behind &= top.z <= 0.0 && bottom.z <= 0.0 && shadow.z <= 0.0;
            behind |= top.z <= 1e-6 || bottom.z <= 1e-6;
            shadow_behind |= shadow.z <= 1e-6 || top.z <= 1e-6;
            if !behind {
                box_pts[i] = ray_coords(&top);
                box_pts[i + 4] = ray_coords(&bottom);
            }
            if !shadow_behind {
                bbox_pts[i] = ray_coords(&top);
                bbox_pts[i + 4] = ray_coords(&shadow);
            }
        }
        if all_behind && self.fast {
            // Nothing to draw: the default bbox is empty and no pixel takes the robot's path
            // (the reference path still shades the whole frame per pixel, which pins this).
            return g;
        }
        if behind {
            g.whole = true;
        } else {
            let mut hull = [[0.0f64; 2]; 2 * MAX_HULL];
            let n = convex_hull(&mut box_pts, &mut hull).min(MAX_HULL);
            let centroid = hull[..n].iter().fold([0.0, 0.0], |a, p| {
                [a[0] + p[0] / n as f64, a[1] + p[1] / n as f64]
            });
            let mut m_h = 0;
            for i in 0..n {
                let (p, q) = (hull[i], hull[(i + 1) % n]);
                let nrm = [q[1] - p[1], p[0] - q[0]];
                let len = nrm[0].hypot(nrm[1]);
                if len < 1e-12 {
                    continue;
                }
                let mut l = [nrm[0] / len, nrm[1] / len, 0.0];
                l[2] = -(l[0] * p[0] + l[1] * p[1]);
                if l[0] * centroid[0] + l[1] * centroid[1] + l[2] > 0.0 {
                    l = [-l[0], -l[1], -l[2]];
                }
                g.hull[m_h] = [l[0] as f32, l[1] as f32, l[2] as f32];
                m_h += 1;
            }
            g.n_hull = m_h;
            if m_h < 3 {
                g.whole = true;
            }
        }
        g.bbox = if behind || shadow_behind {
            [0, w - 1, 0, h - 1]
        } else {
            let mut hull = [[0.0f64; 2]; 2 * MAX_HULL];
            let n = convex_hull(&mut bbox_pts, &mut hull);
            let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            let mut extend = |p: [f64; 2]| {
                x0 = x0.min(p[0]);
                x1 = x1.max(p[0]);
                y0 = y0.min(p[1]);
                y1 = y1.max(p[1]);
            };
            if self.rays.is_some() {
                // Distortion bends the outline: sample its edges.
                const STEPS: usize = 16;
                for i in 0..n {
                    let (p, q) = (hull[i], hull[(i + 1) % n]);
                    for j in 0..STEPS {
                        let f = j as f64 / STEPS as f64;
                        let (xd, yd) = self
                            .cam
                            .distortion
                            .apply(p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1]));
                        extend([k.fx * xd + k.cx, k.fy * yd + k.cy]);
                    }
                }
            } else {
                for p in &hull[..n] {
                    extend(*p);
                }
            }
            let clamp = |v: f64, hi: i32| v.clamp(-1.0, hi as f64 + 1.0) as i32;
            let b = [
                clamp((x0 - 2.0).floor(), w).max(0),
                clamp((x1 + 2.0).ceil(), w).min(w - 1),
                clamp((y0 - 2.0).floor(), h).max(0),
                clamp((y1 + 2.0).ceil(), h).min(h - 1),
            ];
            if !(x0.is_finite() && x1.is_finite() && y0.is_finite() && y1.is_finite()) {
                [0, w - 1, 0, h - 1]
            } else {
                b
            }
        };
        g
    }
}
