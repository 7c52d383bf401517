//! Image-side conventions, written once (see the crate docs): the tag quad's corner order,
//! its pixel size `eps_s` (shoelace area), the image heading, the image area, rescaling pixel
//! coordinates, and Fig. 18's similar triangles between pixel size and height.
//!
//! Consumes pixel coordinates in OpenCV's convention (`(0, 0)` = centre of the top-left
//! pixel); produces the derived quantities every stage (renderer, detectors, estimator,
//! controller, sim, eval) uses. Nothing here depends on another module of the crate but
//! [`crate::frames`].

/// Index of the bottom-left corner (tag coordinates (-1, +1)) in a tag quad (the AprilTag
/// library's order: bottom-left, bottom-right, top-right, top-left for an upright tag).
pub const CORNER_BOTTOM_LEFT: usize = 0;
/// Index of the bottom-right corner (tag coordinates (+1, +1)).
pub const CORNER_BOTTOM_RIGHT: usize = 1;
/// Index of the top-right corner (tag coordinates (+1, -1)).
pub const CORNER_TOP_RIGHT: usize = 2;
/// Index of the top-left corner (tag coordinates (-1, -1)).
pub const CORNER_TOP_LEFT: usize = 3;

/// A tag quad: four corners, pixels.
pub type Quad = [[f64; 2]; 4];

/// Signed shoelace area of a quad, px^2 (its sign depends on the corner winding).
pub fn quad_area(c: &Quad) -> f64 {
    let mut a = 0.0;
    for i in 0..4 {
        let j = (i + 1) % 4;
        a += c[i][0] * c[j][1] - c[j][0] * c[i][1];
    }
    0.5 * a
}

/// Pixel size `eps_s`: the square root of the quad's area (AprilTag's size convention; the
/// crate docs), px.
pub fn size_px(c: &Quad) -> f64 {
    quad_area(c).abs().sqrt()
}

/// Mean of the four corners.
pub fn quad_mean(c: &Quad) -> [f64; 2] {
    let mut m = [0.0; 2];
    for p in c {
        m[0] += 0.25 * p[0];
        m[1] += 0.25 * p[1];
    }
    m
}

/// Intersection of the quad's diagonals (0-2 and 1-3): the image of the tag centre under any
/// homography. `None` for a degenerate quad.
pub fn diagonal_intersection(c: &Quad) -> Option<[f64; 2]> {
    let (p, r) = (c[0], [c[2][0] - c[0][0], c[2][1] - c[0][1]]);
    let (q, s) = (c[1], [c[3][0] - c[1][0], c[3][1] - c[1][1]]);
    let denom = r[0] * s[1] - r[1] * s[0];
    if denom.abs() < 1e-12 {
        return None;
    }
    let t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / denom;
    let x = [p[0] + t * r[0], p[1] + t * r[1]];
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Midpoint of the tag's top edge (`corners[TOP_RIGHT]`-`corners[TOP_LEFT]`), which faces
/// the robot's heading.
pub fn top_edge_midpoint(c: &Quad) -> [f64; 2] {
    [
        0.5 * (c[CORNER_TOP_RIGHT][0] + c[CORNER_TOP_LEFT][0]),
        0.5 * (c[CORNER_TOP_RIGHT][1] + c[CORNER_TOP_LEFT][1]),
    ]
}

/// Image heading of the vector from `center` to `toward`: the angle from image `-y` (body
/// forward) towards image `+x` (body right), in (-pi, pi].
pub fn heading_from_points(center: [f64; 2], toward: [f64; 2]) -> f64 {
    let du = toward[0] - center[0];
    let dv = toward[1] - center[1];
    crate::frames::wrap_angle(du.atan2(-dv))
}

/// Image heading of a tag quad: centre to the middle of its top edge.
pub fn heading_from_corners(c: &Quad, center: [f64; 2]) -> f64 {
    heading_from_points(center, top_edge_midpoint(c))
}

/// Whether `p` lies inside the area of a `width x height` image, shrunk by `margin_px` on
/// every side. The area spans half a pixel beyond the outer pixel centres: `[-0.5, W - 0.5]
/// x [-0.5, H - 0.5]`.
pub fn in_image(p: [f64; 2], (width, height): (u32, u32), margin_px: f64) -> bool {
    p[0] >= -0.5 + margin_px
        && p[1] >= -0.5 + margin_px
        && p[0] <= width as f64 - 0.5 - margin_px
        && p[1] <= height as f64 - 0.5 - margin_px
}

/// A pixel coordinate in an image scaled by `scale` (pixel edges, not centres, scale: the
/// top-left corner of the area stays at `-0.5`).
pub fn rescale_px(p: [f64; 2], scale: f64) -> [f64; 2] {
    [(p[0] + 0.5) * scale - 0.5, (p[1] + 0.5) * scale - 0.5]
}

/// Fig. 18, similar triangles: the height above the tag `h = f S / eps_s` (looking straight
/// down) for `fs_pxm = f S` (focal length, px, times tag edge, m).
pub fn height_from_size(fs_pxm: f64, eps_s_px: f64) -> f64 {
    fs_pxm / eps_s_px
}

/// Fig. 18 the other way: the pixel size `eps_s = f S / h` at height `h` above the tag.
pub fn size_from_height(fs_pxm: f64, height_m: f64) -> f64 {
    fs_pxm / height_m
}

/// The rate of Fig. 18's `eps_s = f S / (-p_z)`: `d eps_s / dt = f S p_z' / p_z^2`, px/s.
pub fn size_rate(fs_pxm: f64, p_z_m: f64, p_z_rate_mps: f64) -> f64 {
    fs_pxm * p_z_rate_mps / (p_z_m * p_z_m)
}

/// A straight line in the image: a point on it and its unit direction, px.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    /// A point on the line, px.
    pub point: [f64; 2],
    /// Unit direction of the line.
    pub dir: [f64; 2],
}

/// Total-least-squares line fit, accumulated point by point (no allocation): the line
/// through the points' centroid along the principal axis of their scatter, as AprilTag's
/// edge refinement fits each tag edge. Moments are taken about `origin` (a point near the
/// data) so that a sub-pixel bow of a long edge is not lost to cancellation.
#[derive(Debug, Clone, Copy)]
pub struct LineFit {
    origin: [f64; 2],
    n: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
    syy: f64,
}

impl LineFit {
    /// An empty fit with moments taken about `origin` (a point near the data), px.
    pub fn new(origin: [f64; 2]) -> Self {
        Self {
            origin,
            n: 0.0,
            sx: 0.0,
            sy: 0.0,
            sxx: 0.0,
            sxy: 0.0,
            syy: 0.0,
        }
    }

    /// Adds point `p` with weight 1.
    pub fn add(&mut self, p: [f64; 2]) {
        self.add_weighted(p, 1.0);
    }

    /// A point standing for `w` points (a quadrature node, [`edge_sample_rule`]).
    pub fn add_weighted(&mut self, p: [f64; 2], w: f64) {
        let (x, y) = (p[0] - self.origin[0], p[1] - self.origin[1]);
        self.n += w;
        self.sx += w * x;
        self.sy += w * y;
        self.sxx += w * x * x;
        self.sxy += w * x * y;
        self.syy += w * y * y;
    }

    /// The fitted line; `None` with fewer than two points or no spread (or non-finite data).
    pub fn line(&self) -> Option<Line> {
        if self.n < 2.0 {
            return None;
        }
        let (ex, ey) = (self.sx / self.n, self.sy / self.n);
        let cxx = self.sxx / self.n - ex * ex;
        let cxy = self.sxy / self.n - ex * ey;
        let cyy = self.syy / self.n - ey * ey;
        let spread = cxx + cyy;
        if !spread.is_finite() || spread <= 0.0 {
            return None;
        }
        // Principal axis of [[cxx, cxy], [cxy, cyy]].
        let theta = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
        let (s, c) = theta.sin_cos();
        let point = [self.origin[0] + ex, self.origin[1] + ey];
        point
            .iter()
            .all(|v| v.is_finite())
            .then_some(Line { point, dir: [c, s] })
    }
}

/// Nodes of [`edge_sample_rule`]: exact for the sum of any polynomial of degree
/// `2 EDGE_RULE_NODES - 1` in `alpha` over the samples.
pub const EDGE_RULE_NODES: usize = 5;
/// Sample counts [`edge_sample_rule`] tabulates (AprilTag's `max(16, len / 8)` up to a
/// 2048 px edge).
pub const EDGE_RULE_SAMPLES: std::ops::RangeInclusive<u16> = 16..=256;

/// Gauss quadrature for a sum over an edge's `n` uniform interior samples, `alpha_s = (1 +
/// s) / (n + 1)`, `s = 0..n`: nodes `alpha_j` and weights `w_j` (summing to `n`) with
/// `sum_s f(alpha_s) = sum_j w_j f(alpha_j)` for every polynomial `f` of degree below `2
/// EDGE_RULE_NODES`. A smooth `f` (a lens-bowed edge's image and its second moments) is
/// matched to a few millionths of a pixel with 5 lens evaluations instead of 16 or more.
/// Golub-Welsch on the monic discrete Chebyshev (Gram) recurrence of `{0, ..., n - 1}`:
/// `a_k = (n - 1) / 2`, `b_k = k^2 (n^2 - k^2) / (4 (4 k^2 - 1))`. `None` outside
/// [`EDGE_RULE_SAMPLES`]; the table is built once, on first use.
pub fn edge_sample_rule(n: u16) -> Option<&'static [[f64; 2]; EDGE_RULE_NODES]> {
    use std::sync::OnceLock;
    static TABLE: OnceLock<Vec<[[f64; 2]; EDGE_RULE_NODES]>> = OnceLock::new();
    let first = *EDGE_RULE_SAMPLES.start();
    if !EDGE_RULE_SAMPLES.contains(&n) {
        return None;
    }
    let table = TABLE.get_or_init(|| EDGE_RULE_SAMPLES.map(gram_gauss_rule).collect());
    table.get(usize::from(n - first))
}

fn gram_gauss_rule(n: u16) -> [[f64; 2]; EDGE_RULE_NODES] {
    type Jacobi = nalgebra::SMatrix<f64, EDGE_RULE_NODES, EDGE_RULE_NODES>;
    let nf = f64::from(n);
    let mut j = Jacobi::from_diagonal_element(0.5 * (nf - 1.0));
    for k in 1..EDGE_RULE_NODES {
        let kf = k as f64;
        let b = kf * kf * (nf * nf - kf * kf) / (4.0 * (4.0 * kf * kf - 1.0));
        j[(k, k - 1)] = b.sqrt();
        j[(k - 1, k)] = b.sqrt();
    }
    let eig = j.symmetric_eigen();
    let mut rule = [[0.0; 2]; EDGE_RULE_NODES];
    for (i, node) in rule.iter_mut().enumerate() {
        let v0 = eig.eigenvectors[(0, i)];
        *node = [(eig.eigenvalues[i] + 1.0) / (nf + 1.0), nf * v0 * v0];
    }
    rule.sort_by(|a, b| a[0].total_cmp(&b[0]));
    rule
}

/// Intersection of two lines; `None` if they are (nearly) parallel.
pub fn intersect_lines(a: &Line, b: &Line) -> Option<[f64; 2]> {
    let denom = a.dir[0] * b.dir[1] - a.dir[1] * b.dir[0];
    if denom.abs() < 1e-9 {
        return None;
    }
    let d = [b.point[0] - a.point[0], b.point[1] - a.point[1]];
    let t = (d[0] * b.dir[1] - d[1] * b.dir[0]) / denom;
    let x = [a.point[0] + t * a.dir[0], a.point[1] + t * a.dir[1]];
    x.iter().all(|v| v.is_finite()).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(cx: f64, cy: f64, half: f64) -> Quad {
        [
            [cx - half, cy + half],
            [cx + half, cy + half],
            [cx + half, cy - half],
            [cx - half, cy - half],
        ]
    }

    #[test]
    fn edge_sample_rule_sums_polynomials_exactly() {
        // Degree 2 EDGE_RULE_NODES - 1 is the Gauss rule's exactness; degree 2 EDGE_RULE_NODES
        // must not be exact (else the rule would not be the one claimed). 1e-12 relative is
        // the table's eigen-solve round-off over sums of order n.
        for n in [16u16, 17, 37, 128, 256] {
            let rule = edge_sample_rule(n).expect("tabulated");
            let alphas: Vec<f64> = (0..n)
                .map(|s| f64::from(1 + s) / f64::from(n + 1))
                .collect();
            for degree in 0..=2 * EDGE_RULE_NODES {
                let f = |a: f64| (a - 0.3).powi(degree as i32);
                let exact: f64 = alphas.iter().map(|&a| f(a)).sum();
                let quad: f64 = rule.iter().map(|[a, w]| w * f(*a)).sum();
                let err = (quad - exact).abs() / exact.abs().max(1.0);
                if degree < 2 * EDGE_RULE_NODES {
                    assert!(err < 1e-12, "n {n} degree {degree}: {quad} vs {exact}");
                } else {
                    assert!(err > 1e-9, "n {n} degree {degree} exact: rule too strong?");
                }
            }
            assert!(rule.iter().all(|[a, w]| *a > 0.0 && *a < 1.0 && *w > 0.0));
        }
        assert!(edge_sample_rule(15).is_none());
        assert!(edge_sample_rule(257).is_none());
    }

    #[test]
    fn upright_square() {
        let q = square(10.0, 20.0, 4.0);
        assert_eq!(size_px(&q), 8.0);
        assert_eq!(diagonal_intersection(&q), Some([10.0, 20.0]));
        assert_eq!(top_edge_midpoint(&q), [10.0, 16.0]);
        // The top edge faces image -y: heading 0.
        assert_eq!(heading_from_corners(&q, [10.0, 20.0]), 0.0);
        // Facing image +x (body right): +pi/2; facing +y: pi, never -pi.
        assert_eq!(
            heading_from_points([0.0, 0.0], [1.0, 0.0]),
            std::f64::consts::FRAC_PI_2
        );
        assert_eq!(
            heading_from_points([0.0, 0.0], [0.0, 1.0]),
            std::f64::consts::PI
        );
        assert_eq!(
            heading_from_points([0.0, 0.0], [-0.0, 1.0]),
            std::f64::consts::PI
        );
    }

    #[test]
    fn image_area_and_rescale() {
        assert!(in_image([-0.5, -0.5], (4, 3), 0.0));
        assert!(in_image([3.5, 2.5], (4, 3), 0.0));
        assert!(!in_image([3.51, 1.0], (4, 3), 0.0));
        assert!(!in_image([0.0, 0.0], (4, 3), 1.0));
        // Half size: the area's corner stays, pixel 1's centre goes to 0.25.
        assert_eq!(rescale_px([-0.5, 1.0], 0.5), [-0.5, 0.25]);
    }

    #[test]
    fn fig18_round_trip() {
        let fs = 381.4 * 0.4;
        assert_eq!(height_from_size(fs, size_from_height(fs, 2.0)), 2.0);
        // Climbing (p_z' < 0 above the tag) shrinks the tag.
        assert!(size_rate(fs, -3.0, -1.0) < 0.0);
    }

    #[test]
    fn line_fit_recovers_a_line_and_a_bow_shifts_it() {
        // Points on y = 2 + 0.5 x: the fit is that line.
        let mut f = LineFit::new([0.0, 0.0]);
        for i in 0..10 {
            let x = i as f64;
            f.add([x, 2.0 + 0.5 * x]);
        }
        let l = f.line().unwrap();
        let slope = l.dir[1] / l.dir[0];
        assert!((slope - 0.5).abs() < 1e-12, "slope {slope}");
        assert!((l.point[1] - (2.0 + 0.5 * l.point[0])).abs() < 1e-12);
        // A symmetric bow b (1 - 4 u^2) on a horizontal edge moves the line by the bow's mean
        // and keeps its direction (17 points on [-1/2, 1/2]: mean(u^2) = 0.09375).
        let b = 0.05;
        let mut f = LineFit::new([300.0, 200.0]);
        let n = 17;
        let mut mean_bow = 0.0;
        for s in 0..n {
            let u = s as f64 / (n - 1) as f64 - 0.5;
            let bow = b * (1.0 - 4.0 * u * u);
            mean_bow += bow / n as f64;
            f.add([300.0 + 100.0 * u, 200.0 + bow]);
        }
        let l = f.line().unwrap();
        assert!(
            l.dir[1].abs() < 1e-12,
            "a symmetric bow keeps the direction"
        );
        assert!(
            (l.point[1] - 200.0 - mean_bow).abs() < 1e-12,
            "{:?}",
            l.point
        );
        let x = intersect_lines(
            &l,
            &Line {
                point: [310.0, 0.0],
                dir: [0.0, 1.0],
            },
        )
        .unwrap();
        assert!((x[0] - 310.0).abs() < 1e-12 && (x[1] - 200.0 - mean_bow).abs() < 1e-12);
        assert!(intersect_lines(&l, &l).is_none());
        assert!(LineFit::new([0.0, 0.0]).line().is_none());
    }
}
