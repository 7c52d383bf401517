//! Exact pixel-area coverage of straight edges (the box filter of area sampling).
//!
//! A pixel is the unit square `[-1/2, 1/2]^2` in its own coordinates `(x, y)`; an edge is the
//! line `alpha x + beta y + gamma = 0`, and the covered side is where the expression is
//! negative. Over one pixel a projected straight edge is straight (a homography maps lines to
//! lines; lens distortion bends it by ~1e-6 px across a pixel), so these areas are the exact
//! box-filtered image.

/// Area of `{alpha x + beta y + gamma < 0}` inside the unit pixel.
///
/// `alpha x + beta y` with `x, y` uniform on `[-1/2, 1/2]` has a trapezoidal density (the
/// convolution of two boxes of widths `|alpha|`, `|beta|`); the area is its CDF at `-gamma`.
///
/// Written as selects rather than branches (every case is computed, then chosen in the
/// order of the cases), so that it vectorises; the chosen case's arithmetic is the same.
#[inline(always)]
pub(crate) fn half_plane(alpha: f32, beta: f32, gamma: f32) -> f32 {
    let (a, b) = (alpha.abs(), beta.abs());
    let (p, q) = if a >= b { (a, b) } else { (b, a) };
    let z = -gamma;
    let outer = 0.5 * (p + q);
    let inner = 0.5 * (p - q);
    // Axis-aligned edge: a linear ramp across the pixel.
    let ramp = (z / p + 0.5).clamp(0.0, 1.0);
    let d_lo = z + outer;
    let low = d_lo * d_lo / (2.0 * p * q);
    let mid = q / (2.0 * p) + (z + inner) / p;
    let d_hi = outer - z;
    let high = 1.0 - d_hi * d_hi / (2.0 * p * q);
    let v = if z <= inner { mid } else { high };
    let v = if z < -inner { low } else { v };
    let v = if q <= 1e-7 * p { ramp } else { v };
    let v = if z >= outer { 1.0 } else { v };
    if z <= -outer {
        0.0
    } else {
        v
    }
}

/// Area of the intersection of the unit pixel with both half-planes `l1 < 0` and `l2 < 0`
/// (each `[alpha, beta, gamma]`), by clipping the square (Sutherland-Hodgman) and the
/// shoelace formula.
pub(crate) fn quadrant(l1: [f32; 3], l2: [f32; 3]) -> f32 {
    let mut a = [[0.0f32; 2]; 8];
    let mut b = [[0.0f32; 2]; 8];
    a[..4].copy_from_slice(&[[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]);
    let n = clip(&a, 4, l1, &mut b);
    let n = clip(&b, n, l2, &mut a);
    polygon_area(&a[..n])
}

/// Clips polygon `src[..n]` to `{l < 0}` into `dst`; returns the new vertex count (<= n + 1).
fn clip(src: &[[f32; 2]; 8], n: usize, l: [f32; 3], dst: &mut [[f32; 2]; 8]) -> usize {
    let f = |p: [f32; 2]| l[0] * p[0] + l[1] * p[1] + l[2];
    let mut m = 0;
    for i in 0..n {
        let (p, q) = (src[i], src[(i + 1) % n]);
        let (fp, fq) = (f(p), f(q));
        if fp < 0.0 {
            dst[m] = p;
            m += 1;
        }
        if (fp < 0.0) != (fq < 0.0) && m < 8 {
            let t = fp / (fp - fq);
            dst[m] = [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])];
            m += 1;
        }
    }
    m
}

fn polygon_area(p: &[[f32; 2]]) -> f32 {
    let n = p.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (p[i], p[(i + 1) % n]);
        s += a[0] * b[1] - a[1] * b[0];
    }
    0.5 * s.abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute-force area by a 2000 x 2000 grid of point samples (error ~1/2000 per edge).
    fn brute(ls: &[[f32; 3]]) -> f32 {
        let n = 2000;
        let mut c = 0usize;
        for i in 0..n {
            for j in 0..n {
                let x = (i as f32 + 0.5) / n as f32 - 0.5;
                let y = (j as f32 + 0.5) / n as f32 - 0.5;
                if ls.iter().all(|l| l[0] * x + l[1] * y + l[2] < 0.0) {
                    c += 1;
                }
            }
        }
        c as f32 / (n * n) as f32
    }

    #[test]
    fn half_plane_matches_brute_force() {
        for &l in &[
            [1.0f32, 0.0, 0.25],
            [1.0, 0.0, -0.1],
            [0.3, 0.8, 0.1],
            [-0.7, 0.7, -0.3],
            [2.0, -0.5, 0.6],
            [0.0, -3.0, 0.2],
            [1.0, 1.0, 0.0],
        ] {
            let (a, b) = (half_plane(l[0], l[1], l[2]), brute(&[l]));
            assert!((a - b).abs() < 2e-3, "{l:?}: {a} vs {b}");
        }
    }

    #[test]
    fn quadrant_matches_brute_force() {
        for &(l1, l2) in &[
            ([1.0f32, 0.1, 0.05], [-0.1, 1.0, 0.2]),
            ([0.7, 0.7, 0.0], [0.7, -0.7, 0.1]),
            ([1.0, 0.0, -2.0], [0.0, 1.0, 0.1]),
            ([1.0, 0.0, 2.0], [0.0, 1.0, 0.1]),
        ] {
            let (a, b) = (quadrant(l1, l2), brute(&[l1, l2]));
            assert!((a - b).abs() < 2e-3, "{l1:?} {l2:?}: {a} vs {b}");
        }
    }
}
