//! Per-pixel sensor noise that is cheap, seeded and independent of the thread count.
//!
//! Each pixel's standard normal draw is a pure function of `(key, frame, pixel index)`: a
//! 64-bit mixing hash of the three selects an entry of an inverse-CDF table. The key comes
//! from `ChaCha8Rng::seed_from_u64(seed)`, so the seed is the only source of randomness, and
//! no generator state is shared between threads.

use rand::RngCore;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// log2 of the inverse-CDF table size.
const TABLE_BITS: u32 = 12;
const TABLE_SIZE: usize = 1 << TABLE_BITS;

/// Standard normal draws by table lookup: entry `i` is the normal quantile at probability
/// `(i + 1/2) / 4096`, rescaled so the table has unit variance. Draws are therefore exactly
/// zero-mean and unit-variance, quantised to ~1e-3 sigma near zero and truncated at
/// +-3.4 sigma (the clipped tails hold 0.07 % of the probability).
pub struct GaussianTable {
    table: Box<[f32; TABLE_SIZE]>,
}

impl GaussianTable {
    pub fn new() -> Self {
        // The normal CDF by Simpson integration of the pdf on a fine grid, inverted by
        // walking it once in increasing order.
        const LO: f64 = -8.0;
        const STEPS: usize = 1 << 17;
        let h = -2.0 * LO / STEPS as f64;
        let pdf = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let mut quantiles = vec![0.0f64; TABLE_SIZE];
        let mut cdf = 0.0;
        let mut x = LO;
        let mut i = 0;
        // A step's right end is the next step's left end, the same `x + h` (`x` advances by
        // that very sum), so its density is computed once.
        let mut pdf_left = pdf(x);
        for _ in 0..STEPS {
            let pdf_right = pdf(x + h);
            let next = cdf + h / 6.0 * (pdf_left + 4.0 * pdf(x + h / 2.0) + pdf_right);
            pdf_left = pdf_right;
            while i < TABLE_SIZE {
                let p = (i as f64 + 0.5) / TABLE_SIZE as f64;
                if p > next {
                    break;
                }
                // Linear interpolation inside the step.
                quantiles[i] = x + h * (p - cdf) / (next - cdf);
                i += 1;
            }
            cdf = next;
            x += h;
        }
        // Symmetrise (removes integration round-off from the mean) and normalise the variance.
        let mut sym = vec![0.0f64; TABLE_SIZE];
        for k in 0..TABLE_SIZE {
            sym[k] = 0.5 * (quantiles[k] - quantiles[TABLE_SIZE - 1 - k]);
        }
        let var = sym.iter().map(|q| q * q).sum::<f64>() / TABLE_SIZE as f64;
        let scale = 1.0 / var.sqrt();
        let mut table = Box::new([0.0f32; TABLE_SIZE]);
        for (t, q) in table.iter_mut().zip(&sym) {
            *t = (q * scale) as f32;
        }
        Self { table }
    }

    /// The draw for a 32-bit hash (its top bits select the entry).
    #[inline(always)]
    pub fn draw(&self, hash: u32) -> f32 {
        self.table[(hash >> (32 - TABLE_BITS)) as usize]
    }
}

impl Default for GaussianTable {
    fn default() -> Self {
        Self::new()
    }
}

/// The noise key of a seed (the first output of `ChaCha8Rng::seed_from_u64(seed)`), kept
/// separate from the ground texture's stream.
pub(crate) fn noise_key(seed: u64) -> u64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(1);
    rng.next_u64()
}

/// Murmur3's 64-bit finaliser: a bijective mix with full avalanche.
#[inline(always)]
pub(crate) fn mix64(mut h: u64) -> u64 {
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
    h ^= h >> 33;
    h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    h ^= h >> 33;
    h
}

/// The per-frame key: every frame of a seed gets an unrelated noise field.
#[inline]
pub(crate) fn frame_key(key: u64, frame: u64) -> u64 {
    mix64(key ^ mix64(frame.wrapping_add(0x9e37_79b9_7f4a_7c15)))
}

/// A 32-bit bijective integer hash with low bias (multiply-xorshift, C. Wellons'
/// "lowbias32" constants). 32-bit so the per-pixel loop vectorises.
#[inline(always)]
pub(crate) fn hash32(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// The hash of pixel `index` in a frame: two keyed rounds of [`hash32`], a different
/// bijection of the pixel indices for every frame key.
#[inline(always)]
pub(crate) fn pixel_hash(frame_key: u64, index: u32) -> u32 {
    hash32(hash32(index ^ frame_key as u32) ^ (frame_key >> 32) as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The table with every density evaluated where the integration rule names it.
    fn reference_table() -> Vec<f32> {
        const LO: f64 = -8.0;
        const STEPS: usize = 1 << 17;
        let h = -2.0 * LO / STEPS as f64;
        let pdf = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let mut quantiles = vec![0.0f64; TABLE_SIZE];
        let (mut cdf, mut x, mut i) = (0.0, LO, 0);
        for _ in 0..STEPS {
            let next = cdf + h / 6.0 * (pdf(x) + 4.0 * pdf(x + h / 2.0) + pdf(x + h));
            while i < TABLE_SIZE {
                let p = (i as f64 + 0.5) / TABLE_SIZE as f64;
                if p > next {
                    break;
                }
                quantiles[i] = x + h * (p - cdf) / (next - cdf);
                i += 1;
            }
            cdf = next;
            x += h;
        }
        let sym: Vec<f64> = (0..TABLE_SIZE)
            .map(|k| 0.5 * (quantiles[k] - quantiles[TABLE_SIZE - 1 - k]))
            .collect();
        let var = sym.iter().map(|q| q * q).sum::<f64>() / TABLE_SIZE as f64;
        let scale = 1.0 / var.sqrt();
        sym.iter().map(|q| (q * scale) as f32).collect()
    }

    #[test]
    fn table_is_the_reference_bit_for_bit() {
        let t = GaussianTable::new();
        let r = reference_table();
        for (k, (a, b)) in t.table.iter().zip(&r).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "entry {k}");
        }
    }

    #[test]
    fn table_is_standard_normal() {
        let t = GaussianTable::new();
        let n = TABLE_SIZE as f64;
        let mean = t.table.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = t.table.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 1e-6, "mean {mean}");
        assert!((var - 1.0).abs() < 1e-5, "var {var}");
        // The median quantile pair straddles zero; the 84.13 % quantile is ~1 sigma (the
        // variance rescale moves it by ~0.1 %).
        let q84 = t.table[(0.8413 * n) as usize] as f64;
        assert!((q84 - 1.0).abs() < 0.01, "q84 {q84}");
        assert!(t.table.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn hashed_draws_have_unit_variance() {
        let t = GaussianTable::new();
        let k = frame_key(noise_key(7), 3);
        let n = 200_000u32;
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        for i in 0..n {
            let z = t.draw(pixel_hash(k, i)) as f64;
            s += z;
            s2 += z * z;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        // Standard errors: mean 1/sqrt(n) = 0.0022, variance sqrt(2/n) = 0.0032; 4 sigma.
        assert!(mean.abs() < 0.009, "mean {mean}");
        assert!((var - 1.0).abs() < 0.013, "var {var}");
        // Neighbours in a row, in a column (640 wide) and across frames are uncorrelated:
        // standard error of a correlation over 2e5 pairs is 0.0022; 4.5 sigma.
        let k2 = frame_key(noise_key(7), 4);
        for (lag, other) in [(1u32, k), (640, k), (0, k2)] {
            let c = (0..n)
                .map(|i| {
                    t.draw(pixel_hash(k, i)) as f64 * t.draw(pixel_hash(other, i + lag)) as f64
                })
                .sum::<f64>()
                / n as f64;
            assert!(c.abs() < 0.01, "lag {lag}: correlation {c}");
        }
    }
}
