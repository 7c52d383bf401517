//! The sensor model: exposure and gain, vignetting (cos^4), shot and read noise (hashed per
//! pixel, so a window repeats the full frame), 8-bit quantisation.

use super::Renderer;
use crate::camera::noise;
use crate::camera::texture::CHUNK;

/// Sensor constants of a frame.
#[derive(Clone, Copy)]
pub(super) struct SensorFrame {
    /// DN per unit albedo.
    pub(super) scale: f32,
    pub(super) vignetting: f32,
    pub(super) noise: bool,
    pub(super) read_var: f32,
    /// Shot-noise variance per DN of signal.
    pub(super) shot_per_dn: f32,
    pub(super) key: u64,
}

impl Renderer {
    /// The sensor constants of frame `frame` (which selects the noise field).
    pub(super) fn sensor_frame(&self, frame: u64) -> SensorFrame {
        let s = &self.params.sensor;
        let scale = if s.exposure.enabled {
            255.0 * s.exposure.gain * s.exposure_time_s / s.exposure.full_scale_exposure_s
        } else {
            255.0
        };
        let read_var = if s.read_noise.enabled {
            s.read_noise.sigma_dn.powi(2)
        } else {
            0.0
        };
        let shot_per_dn = if s.shot_noise.enabled {
            let gain = if s.exposure.enabled {
                s.exposure.gain
            } else {
                1.0
            };
            gain * 255.0 / s.shot_noise.full_well_e
        } else {
            0.0
        };
        SensorFrame {
            scale: scale as f32,
            vignetting: if s.vignetting.enabled {
                s.vignetting.strength as f32
            } else {
                0.0
            },
            noise: read_var > 0.0 || shot_per_dn > 0.0,
            read_var: read_var as f32,
            shot_per_dn: shot_per_dn as f32,
            key: noise::frame_key(self.noise_key, frame),
        }
    }

    /// Exposure, vignetting, noise and quantisation for up to `CHUNK` pixels from `(x0, y)`.
    #[inline(always)]
    pub(super) fn sensor_chunk(
        &self,
        s: &SensorFrame,
        x0: usize,
        y: usize,
        albedo: &[f32; CHUNK],
        out: &mut [u8],
    ) {
        let k = &self.cam.k;
        let mut m = [0.0f32; CHUNK];
        if s.vignetting > 0.0 {
            let (ifx, cx) = (1.0 / k.fx as f32, k.cx as f32);
            let yn = (y as f32 - k.cy as f32) / k.fy as f32;
            let yn2 = yn * yn;
            // `(chunk start - cx) + offset in the chunk`, with the full frame's chunks, so that
            // a window rounds as the full render does.
            // In `i32` (image columns are far below 2^24, so every conversion is exact and the
            // same value as from `usize`): AVX2 converts 32-bit integers to floats natively.
            let mut xf = [0.0f32; CHUNK];
            let x0i = x0 as i32;
            for (i, v) in xf.iter_mut().enumerate() {
                let x = x0i + i as i32;
                *v = (x & !(CHUNK as i32 - 1)) as f32 - cx + (x & (CHUNK as i32 - 1)) as f32;
            }
            for i in 0..CHUNK {
                let xn = xf[i] * ifx;
                let c2 = 1.0 / (1.0 + xn * xn + yn2);
                m[i] = albedo[i] * s.scale * (1.0 - s.vignetting * (1.0 - c2 * c2));
            }
        } else {
            for i in 0..CHUNK {
                m[i] = albedo[i] * s.scale;
            }
        }
        if s.noise {
            let base = (y * self.width() as usize + x0) as u32;
            let mut hash = [0u32; CHUNK];
            for (i, h) in hash.iter_mut().enumerate() {
                *h = noise::pixel_hash(s.key, base.wrapping_add(i as u32));
            }
            let mut z = [0.0f32; CHUNK];
            for i in 0..CHUNK {
                z[i] = self.gauss.draw(hash[i]);
            }
            for i in 0..CHUNK {
                let var = s.read_var + s.shot_per_dn * m[i].max(0.0);
                m[i] += z[i] * var.sqrt();
            }
        }
        // Round half up, clamped to 0..=255 (NaN to 0).
        let mut q = [0u8; CHUNK];
        for i in 0..CHUNK {
            // max/min rather than clamp: clamp would keep NaN.
            #[allow(clippy::manual_clamp)]
            let c = (m[i] + 0.5).max(0.0).min(255.0);
            // SAFETY: `c` is finite and in [0, 255].
            q[i] = unsafe { c.to_int_unchecked::<i32>() } as u8;
        }
        out.copy_from_slice(&q[..out.len()]);
    }
}
