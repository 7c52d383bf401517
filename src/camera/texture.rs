//! The procedural ground: seeded, tileable value noise (fractional Brownian motion of smooth
//! lattice noise), sampled bilinearly. Smooth blobs at several scales, no straight edges and
//! no corners, so nothing in it looks like a tag's square.

use rand::Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Texels per side of the (wrapping) tile.
pub const TILE: usize = 1024;
const MASK: i32 = TILE as i32 - 1;
/// Smallest octave period, texels (keeps the finest detail above the bilinear filter's
/// resolution).
const MIN_PERIOD: usize = 4;
/// Amplitude ratio between successive octaves.
const PERSISTENCE: f64 = 0.72;

pub struct GroundTexture {
    /// `TILE x TILE`, row = east index, column = north index; 0..255 spans the albedo range.
    texels: Vec<u8>,
    albedo_min: f32,
    albedo_per_code: f32,
    /// Texel size, m.
    pub texel_m: f64,
}

/// Floor of an `f32` as `i32` without a libm call (the baseline x86-64 target has no
/// `roundss`). Saturates for huge or NaN input like `as` does.
#[inline(always)]
pub fn floor_i32(x: f32) -> i32 {
    let i = x as i32;
    i - ((x < i as f32) as i32)
}

impl GroundTexture {
    /// `feature_m` is the largest period (rounded to a power of two of texels).
    pub fn new(seed: u64, texel_m: f64, feature_m: f64, albedo_min: f64, albedo_max: f64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let want = (feature_m / texel_m).clamp(MIN_PERIOD as f64, TILE as f64);
        let mut period = 1usize << want.log2().round() as u32;
        period = period.clamp(MIN_PERIOD, TILE);
        let mut field = vec![0.0f64; TILE * TILE];
        let mut amplitude = 1.0;
        while period >= MIN_PERIOD {
            let n = TILE / period;
            let lattice: Vec<f64> = (0..n * n).map(|_| rng.gen::<f64>()).collect();
            // Smoothstep-weighted interpolation; separable weights per texel coordinate.
            let weights: Vec<(usize, usize, f64)> = (0..TILE)
                .map(|x| {
                    let cell = x / period;
                    let f = (x % period) as f64 / period as f64;
                    let w = f * f * f * (f * (f * 6.0 - 15.0) + 10.0);
                    (cell, (cell + 1) % n, w)
                })
                .collect();
            for y in 0..TILE {
                let (y0, y1, wy) = weights[y];
                for x in 0..TILE {
                    let (x0, x1, wx) = weights[x];
                    let a = lattice[y0 * n + x0] * (1.0 - wx) + lattice[y0 * n + x1] * wx;
                    let b = lattice[y1 * n + x0] * (1.0 - wx) + lattice[y1 * n + x1] * wx;
                    field[y * TILE + x] += amplitude * (a * (1.0 - wy) + b * wy);
                }
            }
            amplitude *= PERSISTENCE;
            period /= 2;
        }
        let lo = field.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = field.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let span = (hi - lo).max(1e-12);
        let texels = field
            .iter()
            .map(|v| ((v - lo) / span * 255.0).round() as u8)
            .collect();
        Self {
            texels,
            albedo_min: albedo_min as f32,
            albedo_per_code: ((albedo_max - albedo_min) / 255.0) as f32,
            texel_m,
        }
    }

    /// The tile's edge, m.
    pub fn tile_m(&self) -> f64 {
        self.texel_m * TILE as f64
    }

    /// Bilinear albedo at texel coordinates `(x, y)` (texel centres at integers; wraps).
    #[inline(always)]
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let ix = floor_i32(x);
        let iy = floor_i32(y);
        let fx = x - ix as f32;
        let fy = y - iy as f32;
        let x0 = (ix & MASK) as usize;
        let x1 = ((ix + 1) & MASK) as usize;
        let r0 = ((iy & MASK) as usize) * TILE;
        let r1 = (((iy + 1) & MASK) as usize) * TILE;
        let t = &self.texels;
        let a = t[r0 + x0] as f32 + fx * (t[r0 + x1] as f32 - t[r0 + x0] as f32);
        let b = t[r1 + x0] as f32 + fx * (t[r1 + x1] as f32 - t[r1 + x0] as f32);
        self.albedo_min + self.albedo_per_code * (a + fy * (b - a))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_matches_std() {
        for &x in &[-2.5f32, -2.0, -0.1, 0.0, 0.1, 0.999, 1.0, 7.5, -1e-7] {
            assert_eq!(floor_i32(x), x.floor() as i32, "{x}");
        }
    }

    #[test]
    fn texture_is_seeded_and_spans_range() {
        let a = GroundTexture::new(3, 0.05, 6.4, 0.2, 0.6);
        let b = GroundTexture::new(3, 0.05, 6.4, 0.2, 0.6);
        let c = GroundTexture::new(4, 0.05, 6.4, 0.2, 0.6);
        assert!(a.texels == b.texels);
        assert!(a.texels != c.texels);
        let lo = (0..TILE)
            .map(|i| a.sample(i as f32, (i * 7 % TILE) as f32))
            .fold(1.0, f32::min);
        assert!(lo >= 0.2 - 1e-6);
        // Wrapping: one tile over is the same texel.
        assert_eq!(
            a.sample(3.25, 9.5),
            a.sample(3.25 + TILE as f32, 9.5 - TILE as f32)
        );
    }
}
