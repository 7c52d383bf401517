//! Small independent tag renderer for the detectors' own tests and benches: paints the C
//! library's canonical tag image ([`super::apriltag::tag_image`]) through a homography onto a
//! textured background with area-sampled (supersampled) pixels, and returns the exact corners.
//!
//! It is deliberately separate from the camera renderer (`camera` module): it knows nothing
//! of poses, only image-plane quads, so it pins the detectors' pixel convention and corner
//! order independently. Pixel `(x, y)` covers `[x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]` in
//! OpenCV's convention.

use super::apriltag;
use nalgebra::{SMatrix, SVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A 3x3 homography, row-major, mapping `(x, y, 1)` to homogeneous `(x', y', w')`.
pub type Homography = SMatrix<f64, 3, 3>;

/// The homography that maps `src[i]` to `dst[i]` (four point pairs, no three collinear).
pub(crate) fn homography(src: &[[f64; 2]; 4], dst: &[[f64; 2]; 4]) -> Option<Homography> {
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    let mut b = SVector::<f64, 8>::zeros();
    for i in 0..4 {
        let ([x, y], [u, v]) = (src[i], dst[i]);
        let r = 2 * i;
        a.set_row(
            r,
            &SMatrix::<f64, 1, 8>::from_row_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]),
        );
        a.set_row(
            r + 1,
            &SMatrix::<f64, 1, 8>::from_row_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]),
        );
        b[r] = u;
        b[r + 1] = v;
    }
    let h = a.lu().solve(&b)?;
    Some(Homography::new(
        h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0,
    ))
}

/// Applies a homography to a point; `None` at infinity.
pub fn apply(h: &Homography, p: [f64; 2]) -> Option<[f64; 2]> {
    let w = h[(2, 0)] * p[0] + h[(2, 1)] * p[1] + h[(2, 2)];
    if w.abs() < 1e-12 {
        return None;
    }
    Some([
        (h[(0, 0)] * p[0] + h[(0, 1)] * p[1] + h[(0, 2)]) / w,
        (h[(1, 0)] * p[0] + h[(1, 1)] * p[1] + h[(1, 2)]) / w,
    ])
}

/// Tag coordinates of the black border's corners in the AprilTag library's order
/// (tag y grows down the printed tag): bottom-left, bottom-right, top-right, top-left.
pub const TAG_CORNERS: [[f64; 2]; 4] = [[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]];

/// Background painted behind the tag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Background {
    /// One grey level everywhere.
    Flat(u8),
    /// Smooth value-noise texture around `mean` with amplitude `amp` and feature size `scale_px`.
    Texture {
        /// Mean grey level.
        mean: f64,
        /// Amplitude around the mean, grey levels.
        amp: f64,
        /// Feature size of the noise, px.
        scale_px: f64,
    },
}

/// A frame to paint: one tag (or none) and the photometric settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthFrame {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Tag family, e.g. `tag36h11`.
    pub family: String,
    /// Tag id.
    pub id: u32,
    /// Image positions (OpenCV convention) of the black border's corners in AprilTag order;
    /// `None` paints background only.
    pub corners: Option<[[f64; 2]; 4]>,
    /// Background painted behind the tag.
    pub background: Background,
    /// Grey levels of the tag's black and white cells.
    pub black: f64,
    /// Grey level of the white cells.
    pub white: f64,
    /// Edge of the white plate around the tag relative to the black border's edge (at least
    /// the family's quiet ring, `total_width / width_at_border`; larger values widen it).
    pub plate_scale: f64,
    /// Supersampling per axis (area sampling of each pixel): a straight edge's coverage is
    /// exact to `1 / (2 samples)` px.
    pub samples: u32,
    /// Gaussian pixel noise, grey levels (0 = off).
    pub noise_sigma: f64,
    /// Seed of the pixel noise and the background texture.
    pub seed: u64,
}

impl SynthFrame {
    /// An upright-or-rotated square tag: centre, border edge `size_px`, rotation `heading_rad`
    /// (crate heading convention: top edge towards image -y at 0, towards +x at +pi/2).
    pub fn square(
        width: u32,
        height: u32,
        center: [f64; 2],
        size_px: f64,
        heading_rad: f64,
    ) -> Self {
        let (s, c) = heading_rad.sin_cos();
        let half = 0.5 * size_px;
        // Tag (x right, y down) rotated clockwise as displayed by the heading.
        let corners = TAG_CORNERS.map(|[x, y]| {
            let (x, y) = (x * half, y * half);
            [center[0] + x * c - y * s, center[1] + x * s + y * c]
        });
        Self {
            width,
            height,
            family: "tag36h11".into(),
            id: 0,
            corners: Some(corners),
            background: Background::Texture {
                mean: 128.0,
                amp: 40.0,
                scale_px: 24.0,
            },
            black: 20.0,
            white: 235.0,
            plate_scale: 1.25,
            samples: 16,
            noise_sigma: 0.0,
            seed: 1,
        }
    }
}

/// Smooth value noise in [-1, 1] from a seeded lattice (bilinear with smoothstep).
struct ValueNoise {
    lattice: Vec<f64>,
    nx: usize,
    ny: usize,
    scale: f64,
}

impl ValueNoise {
    fn new(width: u32, height: u32, scale: f64, rng: &mut ChaCha8Rng) -> Self {
        let scale = scale.max(1.0);
        let nx = (width as f64 / scale).ceil() as usize + 2;
        let ny = (height as f64 / scale).ceil() as usize + 2;
        let lattice = (0..nx * ny).map(|_| rng.gen_range(-1.0..1.0)).collect();
        Self {
            lattice,
            nx,
            ny,
            scale,
        }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        let (fx, fy) = ((x + 0.5) / self.scale, (y + 0.5) / self.scale);
        let (ix, iy) = (fx.floor().max(0.0) as usize, fy.floor().max(0.0) as usize);
        let (ix, iy) = (ix.min(self.nx - 2), iy.min(self.ny - 2));
        let (tx, ty) = (fx - ix as f64, fy - iy as f64);
        let s = |t: f64| t * t * (3.0 - 2.0 * t);
        let (sx, sy) = (s(tx.clamp(0.0, 1.0)), s(ty.clamp(0.0, 1.0)));
        let g = |i: usize, j: usize| self.lattice[j * self.nx + i];
        let top = g(ix, iy) * (1.0 - sx) + g(ix + 1, iy) * sx;
        let bot = g(ix, iy + 1) * (1.0 - sx) + g(ix + 1, iy + 1) * sx;
        top * (1.0 - sy) + bot * sy
    }
}

/// Paints the frame. `None` for an unknown family/id or a degenerate quad.
pub fn render(frame: &SynthFrame) -> Option<image::GrayImage> {
    let (w, h) = (frame.width, frame.height);
    let mut rng = ChaCha8Rng::seed_from_u64(frame.seed);
    let noise_tex = match frame.background {
        Background::Texture { scale_px, .. } => Some(ValueNoise::new(w, h, scale_px, &mut rng)),
        Background::Flat(_) => None,
    };
    let bg = |x: f64, y: f64| -> f64 {
        match (frame.background, &noise_tex) {
            (Background::Texture { mean, amp, .. }, Some(n)) => mean + amp * n.at(x, y),
            (Background::Flat(v), _) => v as f64,
            _ => 128.0,
        }
    };
    let mut img = image::GrayImage::new(w, h);
    let mut tag = None;
    if let Some(corners) = frame.corners {
        let cells = apriltag::tag_image(&frame.family, frame.id)?;
        let (wb, tw) = apriltag::family_widths(&frame.family)?;
        let inv = homography(&corners, &TAG_CORNERS)?;
        // Bounding box of the plate (quiet ring included) in pixels.
        let ext = (tw as f64 / wb as f64).max(frame.plate_scale);
        let fwd = homography(&TAG_CORNERS, &corners)?;
        let outer = TAG_CORNERS.map(|[x, y]| apply(&fwd, [x * ext, y * ext]));
        let mut bb = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for p in outer.iter() {
            let p = (*p)?;
            bb = [
                bb[0].min(p[0]),
                bb[1].min(p[1]),
                bb[2].max(p[0]),
                bb[3].max(p[1]),
            ];
        }
        tag = Some((cells, wb as f64, tw as f64, inv, bb, ext));
    }
    let n = frame.samples.max(1);
    let inv_n = 1.0 / n as f64;
    for y in 0..h {
        for x in 0..w {
            let (xf, yf) = (x as f64, y as f64);
            let mut v = 0.0;
            let inside_bb = tag.as_ref().is_some_and(|(_, _, _, _, bb, _)| {
                xf + 1.0 >= bb[0] && xf - 1.0 <= bb[2] && yf + 1.0 >= bb[1] && yf - 1.0 <= bb[3]
            });
            if let (true, Some((cells, wb, tw, inv, _, ext))) = (inside_bb, tag.as_ref()) {
                for j in 0..n {
                    for i in 0..n {
                        let sx = xf - 0.5 + (i as f64 + 0.5) * inv_n;
                        let sy = yf - 0.5 + (j as f64 + 0.5) * inv_n;
                        let val = apply(inv, [sx, sy])
                            .and_then(|t| {
                                // Tag coords [-1, 1] span the black border square (wb cells).
                                let cx = ((t[0] + 1.0) * 0.5 * wb + (tw - wb) * 0.5).floor();
                                let cy = ((t[1] + 1.0) * 0.5 * wb + (tw - wb) * 0.5).floor();
                                if cx >= 0.0 && cy >= 0.0 && cx < *tw && cy < *tw {
                                    Some(cells.get_pixel(cx as u32, cy as u32)[0])
                                } else {
                                    (t[0].abs() <= *ext && t[1].abs() <= *ext).then_some(255)
                                }
                            })
                            .map(|c| if c > 127 { frame.white } else { frame.black })
                            .unwrap_or_else(|| bg(sx, sy));
                        v += val;
                    }
                }
                v *= inv_n * inv_n;
            } else {
                v = bg(xf, yf);
            }
            img.put_pixel(x, y, image::Luma([v.round().clamp(0.0, 255.0) as u8]));
        }
    }
    if frame.noise_sigma > 0.0 {
        add_noise(&mut img, frame.noise_sigma, &mut rng);
    }
    Some(img)
}

/// Adds seeded Gaussian noise (Box-Muller), rounding and clamping to 0..255.
pub fn add_noise(img: &mut image::GrayImage, sigma: f64, rng: &mut ChaCha8Rng) {
    for p in img.pixels_mut() {
        let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
        let u2: f64 = rng.gen_range(0.0..1.0);
        let g = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
        p[0] = (p[0] as f64 + sigma * g).round().clamp(0.0, 255.0) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn homography_maps_corners() {
        let dst = [[10.0, 50.0], [60.0, 55.0], [58.0, 5.0], [12.0, 8.0]];
        let h = homography(&TAG_CORNERS, &dst).unwrap();
        for i in 0..4 {
            let p = apply(&h, TAG_CORNERS[i]).unwrap();
            assert!((p[0] - dst[i][0]).abs() < 1e-9 && (p[1] - dst[i][1]).abs() < 1e-9);
        }
    }

    #[test]
    fn upright_tag_top_left_is_black_border() {
        let f = SynthFrame {
            background: Background::Flat(128),
            ..SynthFrame::square(100, 100, [49.5, 49.5], 40.0, 0.0)
        };
        let img = render(&f).unwrap();
        // Border square spans x, y in [29.5, 69.5]; the quiet ring extends 5 px beyond.
        assert_eq!(img.get_pixel(31, 31)[0], 20);
        assert_eq!(img.get_pixel(27, 27)[0], 235);
        assert_eq!(img.get_pixel(5, 5)[0], 128);
    }
}
