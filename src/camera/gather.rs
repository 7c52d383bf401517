//! Lookups of a block of lanes in a small table (tag cells, the noise's inverse CDF):
//! `out[i] = table[idx[i] & (len - 1)]` over a power-of-two table. With AVX2 a vector of
//! eight lanes is one gather instruction; the compiler's own vectorisation of the plain loop
//! extracts, loads and inserts lane by lane (its cost model for the baseline AVX2 target
//! treats gathers as slow). Either way every lane reads the same entry, so the values are
//! the same. The ground texture's tile (megabytes, read with cache misses) keeps its plain
//! loop: there a gather was no faster.

/// `out[i] = table[idx[i] & (table.len() - 1)]`; AVX2 gathers when `avx2` (which the
/// caller sets only on a CPU that has AVX2). `table.len()` is a power of two, at most
/// `2^31`; `N` is a multiple of 8.
#[inline(always)]
pub(crate) fn gather_f32<const N: usize>(
    avx2: bool,
    table: &[f32],
    idx: &[u32; N],
    out: &mut [f32; N],
) {
    debug_assert!(table.len().is_power_of_two() && table.len() <= 1 << 31 && N % 8 == 0);
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: the caller has checked the CPU for AVX2; the masked indices lie inside
        // `table` (a power-of-two length).
        unsafe { gather_f32_avx2(table, idx, out) };
        return;
    }
    let _ = avx2;
    let mask = table.len() - 1;
    for i in 0..N {
        out[i] = table[idx[i] as usize & mask];
    }
}

/// Whether this CPU runs the AVX2 paths.
pub(crate) fn cpu_has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn gather_f32_avx2<const N: usize>(table: &[f32], idx: &[u32; N], out: &mut [f32; N]) {
    use std::arch::x86_64::*;
    let mask = _mm256_set1_epi32((table.len() - 1) as i32);
    for k in (0..N).step_by(8) {
        // SAFETY: lanes `k..k + 8` lie inside `idx` and `out` (N is a multiple of 8); every
        // masked index is below `table.len()`.
        unsafe {
            let v = _mm256_loadu_si256(idx.as_ptr().add(k) as *const __m256i);
            let g = _mm256_i32gather_ps::<4>(table.as_ptr(), _mm256_and_si256(v, mask));
            _mm256_storeu_ps(out.as_mut_ptr().add(k), g);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both builds against plain indexing, indices past the table included (masked).
    #[test]
    fn gathers_read_the_masked_entries() {
        let table: Vec<f32> = (0..64).map(|i| i as f32 * 0.5 - 3.0).collect();
        let idx: [u32; 16] = std::array::from_fn(|i| (i as u32 * 37 + 5) % 200);
        for avx2 in [false, cpu_has_avx2()] {
            let mut f = [0.0f32; 16];
            gather_f32(avx2, &table, &idx, &mut f);
            for i in 0..16 {
                assert_eq!(f[i].to_bits(), table[idx[i] as usize % 64].to_bits());
            }
        }
    }
}
