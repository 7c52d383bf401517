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

/// Pixels per chunk of the vectorised row loops.
pub const CHUNK: usize = 64;

pub struct GroundTexture {
    /// `TILE x TILE`, row = east index, column = north index; 0..255 spans the albedo range.
    texels: Box<[u8]>,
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
    pub fn new(
        seed: u64,
        texel_m: f64,
        feature_m: f64,
        albedo_min: f64,
        albedo_max: f64,
    ) -> Self {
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
        let texels: Box<[u8]> = field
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

    /// [`GroundTexture::sample`] for a chunk of points, added to `acc` where `ok`, `fallback`
    /// added elsewhere. Same arithmetic as `sample`, split into loops the compiler vectorises
    /// (index and weight arithmetic, blending) around the scalar texel loads.
    #[inline(always)]
    pub fn sample_chunk(
        &self,
        xs: &[f32; CHUNK],
        ys: &[f32; CHUNK],
        ok: &[bool; CHUNK],
        fallback: f32,
        acc: &mut [f32; CHUNK],
    ) {
        let mut i00 = [0u32; CHUNK];
        let mut dx = [0u32; CHUNK];
        let mut dy = [0u32; CHUNK];
        let mut fx = [0.0f32; CHUNK];
        let mut fy = [0.0f32; CHUNK];
        for i in 0..CHUNK {
            let ix = floor_i32(xs[i]);
            let iy = floor_i32(ys[i]);
            fx[i] = xs[i] - ix as f32;
            fy[i] = ys[i] - iy as f32;
            let x0 = ix & MASK;
            let y0 = iy & MASK;
            i00[i] = (y0 * TILE as i32 + x0) as u32;
            // Offsets to the right and lower neighbours, wrapping at the tile's edge.
            dx[i] = (((ix + 1) & MASK) - x0) as u32;
            dy[i] = ((((iy + 1) & MASK) - y0) * TILE as i32) as u32;
        }
        let t = &self.texels[..TILE * TILE];
        let mut v = [[0.0f32; 4]; CHUNK];
        for i in 0..CHUNK {
            let a = i00[i] as usize;
            let (x1, y1) = (dx[i].wrapping_add(i00[i]), dy[i].wrapping_add(i00[i]));
            let xy1 = dx[i].wrapping_add(y1);
            let m = TILE * TILE - 1;
            v[i] = [
                t[a & m] as f32,
                t[x1 as usize & m] as f32,
                t[y1 as usize & m] as f32,
                t[xy1 as usize & m] as f32,
            ];
        }
        for i in 0..CHUNK {
            let [t00, t10, t01, t11] = v[i];
            let a = t00 + fx[i] * (t10 - t00);
            let b = t01 + fx[i] * (t11 - t01);
            let s = self.albedo_min + self.albedo_per_code * (a + fy[i] * (b - a));
            acc[i] += if ok[i] { s } else { fallback };
        }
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
        // The chunked sampler is the scalar one.
        let xs: [f32; CHUNK] = std::array::from_fn(|i| i as f32 * 37.3 - 900.0);
        let ys: [f32; CHUNK] = std::array::from_fn(|i| 5000.0 - i as f32 * 91.7);
        let ok: [bool; CHUNK] = std::array::from_fn(|i| i % 7 != 3);
        let mut acc = [1.0f32; CHUNK];
        a.sample_chunk(&xs, &ys, &ok, 0.5, &mut acc);
        for i in 0..CHUNK {
            let want = 1.0 + if ok[i] { a.sample(xs[i], ys[i]) } else { 0.5 };
            assert_eq!(acc[i], want, "{i}");
        }
        let lo = (0..TILE)
            .map(|i| a.sample(i as f32, (i * 7 % TILE) as f32))
            .fold(1.0, f32::min);
        assert!(lo >= 0.2 - 1e-6);
        // Wrapping: one tile over is the same texel.
        assert_eq!(a.sample(3.25, 9.5), a.sample(3.25 + TILE as f32, 9.5 - TILE as f32));
    }
}
