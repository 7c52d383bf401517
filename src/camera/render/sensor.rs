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

    /// `1 + xn^2` per image column `x` (`xn = (x - cx) / fx`, written as the full frame's
    /// `(chunk start - cx) + offset in the chunk`, so that a window rounds as the full render
    /// does), padded by a chunk of columns past the image so that any chunk's slice exists.
    pub(super) fn vignetting_columns(cam: &crate::camera::Camera) -> Vec<f32> {
        let (ifx, cx) = (1.0 / cam.k.fx as f32, cam.k.cx as f32);
        // In `i32` (image columns are far below 2^24, so every conversion is exact).
        (0..(cam.k.width as usize + CHUNK) as i32)
            .map(|x| {
                let xf = (x & !(CHUNK as i32 - 1)) as f32 - cx + (x & (CHUNK as i32 - 1)) as f32;
                let xn = xf * ifx;
                1.0 + xn * xn
            })
            .collect()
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
            let yn = (y as f32 - k.cy as f32) / k.fy as f32;
            let yn2 = yn * yn;
            // `1 + xn^2` of the chunk's columns (`vignetting_columns`): the sum
            // `1 + xn^2 + yn^2` is evaluated left to right, so its first addition does not
            // depend on the row.
            let col: &[f32; CHUNK] = self.vignette_cols[x0..x0 + CHUNK]
                .try_into()
                .expect("the column table is padded by a chunk");
            for i in 0..CHUNK {
                let c2 = 1.0 / (col[i] + yn2);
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
