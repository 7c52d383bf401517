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
    /// `TILE x TILE` texels, row = east index, column = north index; 0..255 spans the albedo
    /// range. Each entry packs the texel's 2 x 2 bilinear neighbourhood (wrapping) as bytes
    /// `t00 | t10 << 8 | t01 << 16 | t11 << 24`, so a bilinear sample is one 32-bit load
    /// (one gather lane in the vector loop).
    quads: Box<[u32]>,
    albedo_min: f32,
    albedo_per_code: f32,
    /// Texel size, m.
    pub texel_m: f64,
}

/// Floor of an `f32` as `i32` without a libm call (the baseline x86-64 target has no
/// `roundss`). Saturates for huge or NaN input like `as` does.
#[inline(always)]
pub(crate) fn floor_i32(x: f32) -> i32 {
    let i = x as i32;
    i - ((x < i as f32) as i32)
}

/// Clamps to `[-2^24, 2^24]` (NaN to the lower bound): beyond it every `f32` is an integer
/// and the texture's phase is meaningless anyway (rays grazing the horizon).
#[inline(always)]
#[allow(clippy::manual_clamp)] // clamp would keep NaN
pub(crate) fn clamp_coord(x: f32) -> f32 {
    x.max(-16_777_216.0).min(16_777_216.0)
}

/// Floor of a value already passed through [`clamp_coord`]; unlike `as`, the conversion
/// vectorises (no saturation fix-up).
#[inline(always)]
pub(crate) fn floor_i32_finite(x: f32) -> i32 {
    let c = clamp_coord(x);
    // SAFETY: `c` is finite and within +-2^24, well inside i32.
    let i = unsafe { c.to_int_unchecked::<i32>() };
    i - ((c < i as f32) as i32)
}

/// Interpolation of one texel coordinate: the two lattice cells and the second's weight.
type Weight = (usize, usize, f64);

/// The smallest and largest value of a NaN-free `field`. Minimum and maximum are exact, so
/// eight interleaved running extremes (which vectorise) give the sequential fold's result.
fn field_range(field: &[f64]) -> (f64, f64) {
    let mut lo = [f64::INFINITY; 8];
    let mut hi = [f64::NEG_INFINITY; 8];
    let mut chunks = field.chunks_exact(8);
    for c in &mut chunks {
        for k in 0..8 {
            lo[k] = lo[k].min(c[k]);
            hi[k] = hi[k].max(c[k]);
        }
    }
    let rest = chunks.remainder().iter();
    let lo = lo
        .iter()
        .chain(rest.clone())
        .copied()
        .fold(f64::INFINITY, f64::min);
    let hi = hi
        .iter()
        .chain(rest)
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    (lo, hi)
}

/// `x.round()` (half away from zero) for `x` in [0, 255]: the integer part by truncation,
/// plus one when the remainder `x - t` is at least a half. The remainder is exact (`t = 0`,
/// or `t <= x < 2t`: Sterbenz), so this is what `f64::round` computes, with a compare where
/// that is a library call on x86-64 without SSE4.1.
#[inline(always)]
fn round_code(x: f64) -> u8 {
    // i32 rather than u32: SSE2 converts packed doubles to i32 (the loop vectorises).
    let t = x as i32;
    (t + ((x - t as f64) >= 0.5) as i32) as u8
}

/// The field scaled to its range and quantised to 0-255.
fn texel_codes(field: &[f64]) -> Vec<u8> {
    let (lo, hi) = field_range(field);
    let span = (hi - lo).max(1e-12);
    field
        .iter()
        .map(|v| round_code((v - lo) / span * 255.0))
        .collect()
}

impl GroundTexture {
    /// `feature_m` is the largest period (rounded to a power of two of texels).
    pub fn new(seed: u64, texel_m: f64, feature_m: f64, albedo_min: f64, albedo_max: f64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let want = (feature_m / texel_m).clamp(MIN_PERIOD as f64, TILE as f64);
        let mut period = 1usize << want.log2().round() as u32;
        period = period.clamp(MIN_PERIOD, TILE);
        // Per octave: the smoothstep weights of each texel coordinate (separable), the x
        // interpolation of every lattice row (it does not depend on y), and the amplitude.
        let mut octaves: Vec<(Vec<Weight>, Vec<f64>, f64)> = Vec::new();
        let mut amplitude = 1.0;
        while period >= MIN_PERIOD {
            let n = TILE / period;
            let lattice: Vec<f64> = (0..n * n).map(|_| rng.gen::<f64>()).collect();
            let weights: Vec<Weight> = (0..TILE)
                .map(|x| {
                    let cell = x / period;
                    let f = (x % period) as f64 / period as f64;
                    let w = f * f * f * (f * (f * 6.0 - 15.0) + 10.0);
                    (cell, (cell + 1) % n, w)
                })
                .collect();
            let mut along_x = vec![0.0f64; n * TILE];
            for (yl, out) in along_x.chunks_exact_mut(TILE).enumerate() {
                for (x, v) in out.iter_mut().enumerate() {
                    let (x0, x1, wx) = weights[x];
                    *v = lattice[yl * n + x0] * (1.0 - wx) + lattice[yl * n + x1] * wx;
                }
            }
            octaves.push((weights, along_x, amplitude));
            amplitude *= PERSISTENCE;
            period /= 2;
        }
        // Row by row, every octave in turn (the sums in the same order as octave by octave
        // over the whole field, with the row in cache).
        let mut field = vec![0.0f64; TILE * TILE];
        for (y, out) in field.chunks_exact_mut(TILE).enumerate() {
            for (weights, along_x, amplitude) in &octaves {
                let (y0, y1, wy) = weights[y];
                let (ra, rb) = (
                    &along_x[y0 * TILE..(y0 + 1) * TILE],
                    &along_x[y1 * TILE..(y1 + 1) * TILE],
                );
                for x in 0..TILE {
                    out[x] += amplitude * (ra[x] * (1.0 - wy) + rb[x] * wy);
                }
            }
        }
        let texels = texel_codes(&field);
        let quads = (0..TILE * TILE)
            .map(|i| {
                let (x, y) = (i % TILE, i / TILE);
                let (x1, y1) = ((x + 1) % TILE, (y + 1) % TILE);
                texels[i] as u32
                    | (texels[y * TILE + x1] as u32) << 8
                    | (texels[y1 * TILE + x] as u32) << 16
                    | (texels[y1 * TILE + x1] as u32) << 24
            })
            .collect();
        Self {
            quads,
            albedo_min: albedo_min as f32,
            albedo_per_code: ((albedo_max - albedo_min) / 255.0) as f32,
            texel_m,
        }
    }

    /// The tile's edge, m.
    pub(crate) fn tile_m(&self) -> f64 {
        self.texel_m * TILE as f64
    }

    /// Bilinear albedo at texel coordinates `(x, y)` (texel centres at integers; wraps).
    /// Coordinates beyond +-2^24 texels, or NaN, are clamped (rays grazing the horizon).
    #[inline(always)]
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let (x, y) = (clamp_coord(x), clamp_coord(y));
        let ix = floor_i32_finite(x);
        let iy = floor_i32_finite(y);
        let q = self.quads[((iy & MASK) * TILE as i32 + (ix & MASK)) as usize];
        self.bilinear(q, x - ix as f32, y - iy as f32)
    }

    #[inline(always)]
    fn bilinear(&self, q: u32, fx: f32, fy: f32) -> f32 {
        let t00 = (q & 0xff) as i32 as f32;
        let t10 = ((q >> 8) & 0xff) as i32 as f32;
        let t01 = ((q >> 16) & 0xff) as i32 as f32;
        let t11 = (q >> 24) as i32 as f32;
        let a = t00 + fx * (t10 - t00);
        let b = t01 + fx * (t11 - t01);
        self.albedo_min + self.albedo_per_code * (a + fy * (b - a))
    }

    /// [`GroundTexture::sample`] for a chunk of points: the same arithmetic, split into loops
    /// the compiler vectorises (index and weight arithmetic, one gathered load per point,
    /// blending).
    #[inline(always)]
    pub(crate) fn sample_chunk(
        &self,
        xs: &[f32; CHUNK],
        ys: &[f32; CHUNK],
        out: &mut [f32; CHUNK],
    ) {
        let mut idx = [0u32; CHUNK];
        let mut fx = [0.0f32; CHUNK];
        let mut fy = [0.0f32; CHUNK];
        for i in 0..CHUNK {
            let (x, y) = (clamp_coord(xs[i]), clamp_coord(ys[i]));
            let ix = floor_i32_finite(x);
            let iy = floor_i32_finite(y);
            fx[i] = x - ix as f32;
            fy[i] = y - iy as f32;
            idx[i] = ((iy & MASK) * TILE as i32 + (ix & MASK)) as u32;
        }
        let quads = &self.quads[..TILE * TILE];
        let mut q = [0u32; CHUNK];
        for i in 0..CHUNK {
            q[i] = quads[idx[i] as usize & (TILE * TILE - 1)];
        }
        for i in 0..CHUNK {
            out[i] = self.bilinear(q[i], fx[i], fy[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_matches_std() {
        for &x in &[
            -2.5f32, -2.0, -0.1, 0.0, 0.1, 0.999, 1.0, 7.5, -1e-7, 3e7, -1e9,
        ] {
            assert_eq!(floor_i32(x), x.floor() as i32, "{x}");
            assert_eq!(floor_i32_finite(x), clamp_coord(x).floor() as i32, "{x}");
        }
        assert_eq!(floor_i32_finite(f32::NAN), -16_777_216);
    }

    /// The reference quantisation: a fold for the range, `f64::round` per texel.
    fn texel_codes_reference(field: &[f64]) -> Vec<u8> {
        let lo = field.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = field.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let span = (hi - lo).max(1e-12);
        field
            .iter()
            .map(|v| ((v - lo) / span * 255.0).round() as u8)
            .collect()
    }

    #[test]
    fn quantisation_is_the_reference_bit_for_bit() {
        // Every half-way point and its neighbours one ulp either side, the ends, and a
        // pseudo-random field with a remainder that does not fill a chunk of eight.
        let mut xs = vec![0.0f64, 255.0, 0.49999999999999994, 254.99999999999997];
        for k in 0..=255 {
            let h = k as f64 + 0.5;
            xs.extend([
                h,
                h.next_down(),
                h.next_up(),
                k as f64,
                (k as f64).next_up(),
            ]);
        }
        xs.retain(|x| (0.0..=255.0).contains(x));
        for &x in &xs {
            assert_eq!(round_code(x), x.round() as u8, "{x:e}");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let field: Vec<f64> = (0..100_003).map(|_| rng.gen::<f64>() * 3.0 - 1.0).collect();
        assert_eq!(
            field_range(&field).0,
            field.iter().cloned().fold(f64::INFINITY, f64::min)
        );
        assert!(texel_codes(&field) == texel_codes_reference(&field));
        assert!(texel_codes(&xs) == texel_codes_reference(&xs));
    }

    #[test]
    fn texture_is_seeded_and_spans_range() {
        let a = GroundTexture::new(3, 0.05, 6.4, 0.2, 0.6);
        let b = GroundTexture::new(3, 0.05, 6.4, 0.2, 0.6);
        let c = GroundTexture::new(4, 0.05, 6.4, 0.2, 0.6);
        assert!(a.quads == b.quads);
        assert!(a.quads != c.quads);
        // The chunked sampler is the scalar one.
        let xs: [f32; CHUNK] = std::array::from_fn(|i| i as f32 * 37.3 - 900.0);
        let ys: [f32; CHUNK] = std::array::from_fn(|i| 5000.0 - i as f32 * 91.7);
        let mut out = [0.0f32; CHUNK];
        a.sample_chunk(&xs, &ys, &mut out);
        for i in 0..CHUNK {
            assert_eq!(out[i], a.sample(xs[i], ys[i]), "{i}");
        }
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
