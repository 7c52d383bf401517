//! Wind: a mean wind plus Dryden turbulence (MIL-F-8785C, section 3.7.3; MIL-HDBK-1797,
//! low-altitude model), seeded.
//!
//! Consumes the scenario's `[wind]` table, the vehicle's height above the ground and a seed;
//! produces the air's velocity in NED at each integration step, which the truth model's drag
//! acts against ([`crate::dynamics::StepInput::wind_ned_mps`]).
//!
//! The turbulence is a frozen field carried past the vehicle by the mean wind (Taylor's
//! hypothesis), so the spatial spectra become temporal ones at the speed `V` of the air over
//! the vehicle. With the one-sided temporal PSDs (rad/s, `int_0^inf Phi = sigma^2`):
//!
//! - `Phi_u(w) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u w / V)^2)`
//! - `Phi_v(w) = sigma_v^2 (L_v / (pi V)) (1 + 3 (L_v w / V)^2) / (1 + (L_v w / V)^2)^2`
//!   (and `w` with `sigma_w`, `L_w`),
//!
//! shaped from white noise by `H_u = sigma_u sqrt(2 L_u / (pi V)) / (1 + T_u s)` and
//! `H_v = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) T_v s) / (1 + T_v s)^2`, `T = L / V`, each
//! discretized exactly (zero-order-hold-free: the filters' own transition and noise
//! covariance over the step). Low-altitude scales and intensities, `h` in feet, held to the
//! model's range `[10, 1000]` ft: `L_w = h`, `L_u = L_v = h / (0.177 + 0.000823 h)^1.2`,
//! `sigma_w = 0.1 W_20`, `sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4`, with the
//! wind speed at 20 ft `W_20` of light / moderate / severe turbulence 15 / 30 / 45 kt.

use crate::params::{self, FieldError, Validate};
use nalgebra::{Matrix2, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Metres per foot.
const M_PER_FT: f64 = 0.3048;
/// Metres per second per knot.
const MPS_PER_KT: f64 = 1852.0 / 3600.0;
/// Lowest speed of the air over the vehicle that carries the frozen field, m/s: a vehicle
/// hovering in still air still sees the turbulence evolve (the field is not frozen at V = 0).
pub const MIN_CARRY_SPEED_MPS: f64 = 1.0;

/// Turbulence severity (MIL-F-8785C low altitude: `W_20` = 15 / 30 / 45 kt).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum Turbulence {
    /// No turbulence: the mean wind alone.
    #[default]
    None,
    /// `W_20` = 15 kt.
    Light,
    /// `W_20` = 30 kt.
    Moderate,
    /// `W_20` = 45 kt.
    Severe,
}

impl Turbulence {
    /// The wind speed at 20 ft that sets the intensity, m/s.
    pub fn w20_mps(self) -> f64 {
        MPS_PER_KT
            * match self {
                Turbulence::None => 0.0,
                Turbulence::Light => 15.0,
                Turbulence::Moderate => 30.0,
                Turbulence::Severe => 45.0,
            }
    }

    /// The level of a sweep's `turbulence` code (0 none, 1 light, 2 moderate, 3 severe).
    pub fn from_code(code: f64) -> Option<Self> {
        [
            Turbulence::None,
            Turbulence::Light,
            Turbulence::Moderate,
            Turbulence::Severe,
        ]
        .into_iter()
        .zip([0.0, 1.0, 2.0, 3.0])
        .find_map(|(level, c)| (code == c).then_some(level))
    }
}

/// `[wind]` of a scenario: a mean wind and its turbulence.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct WindSetup {
    /// Mean wind speed, m/s (horizontal).
    #[serde(default)]
    pub speed_mps: f64,
    /// Direction the wind blows from, deg clockwise from north (meteorological).
    #[serde(default)]
    pub from_deg: f64,
    /// Dryden turbulence severity.
    #[serde(default)]
    pub turbulence: Turbulence,
}

impl Validate for WindSetup {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("wind.speed_mps", self.speed_mps, 0.0, 30.0)?;
        params::finite("wind.from_deg", self.from_deg)
    }
}

impl WindSetup {
    /// The mean wind's velocity (where the air goes), NED, m/s.
    pub fn mean_ned_mps(&self) -> Vector3<f64> {
        let (s, c) = self.from_deg.to_radians().sin_cos();
        Vector3::new(-self.speed_mps * c, -self.speed_mps * s, 0.0)
    }
}

/// Dryden scales and intensities at one height: `(L_u, L_v, L_w)` m and
/// `(sigma_u, sigma_v, sigma_w)` m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrydenScales {
    /// Length scales `(L_u, L_v, L_w)`, m.
    pub length_m: [f64; 3],
    /// Intensities `(sigma_u, sigma_v, sigma_w)`, m/s.
    pub sigma_mps: [f64; 3],
}

impl DrydenScales {
    /// MIL-F-8785C low-altitude scales and intensities at height `h_m` over the ground for a
    /// wind at 20 ft of `w20_mps` (`h` held to 10-1000 ft).
    pub fn low_altitude(h_m: f64, w20_mps: f64) -> Self {
        let h_ft = (h_m / M_PER_FT).clamp(10.0, 1000.0);
        let k = 0.177 + 0.000823 * h_ft;
        let l_uv = h_ft / k.powf(1.2) * M_PER_FT;
        let l_w = h_ft * M_PER_FT;
        let s_w = 0.1 * w20_mps;
        let s_uv = s_w / k.powf(0.4);
        Self {
            length_m: [l_uv, l_uv, l_w],
            sigma_mps: [s_uv, s_uv, s_w],
        }
    }

    /// The one-sided target PSD of component `axis` at `omega_radps`, (m/s)^2 / (rad/s), for
    /// a carry speed `v_mps`.
    pub fn psd(&self, axis: usize, omega_radps: f64, v_mps: f64) -> f64 {
        let (l, s) = (self.length_m[axis], self.sigma_mps[axis]);
        let x = l * omega_radps / v_mps;
        if axis == 0 {
            s * s * 2.0 * l / (std::f64::consts::PI * v_mps) / (1.0 + x * x)
        } else {
            s * s * l / (std::f64::consts::PI * v_mps) * (1.0 + 3.0 * x * x) / (1.0 + x * x).powi(2)
        }
    }
}

/// The Dryden generator: three shaping filters in the mean wind's axes (longitudinal along
/// it, lateral to its right, vertical down), its own seeded random stream.
#[derive(Debug, Clone)]
pub struct Dryden {
    w20_mps: f64,
    /// Unit vectors of the mean wind's axes in NED.
    axes_ned: [Vector3<f64>; 3],
    u: f64,
    v: Vector2<f64>,
    w: Vector2<f64>,
    rng: ChaCha8Rng,
}

/// Exact discretization of the second-order Dryden filter in Jordan form,
/// `x1' = -a x1 + x2`, `x2' = -a x2 + n`, `n` white of intensity `pi`: transition and the
/// Cholesky factor of the step's noise covariance.
fn second_order_step(a: f64, dt_s: f64) -> (Matrix2<f64>, Matrix2<f64>) {
    let e = (-a * dt_s).exp();
    let phi = Matrix2::new(e, dt_s * e, 0.0, e);
    // Q = pi int_0^dt e^{-2 a s} [[s^2, s], [s, 1]] ds.
    let e2 = e * e;
    let ad = a * dt_s;
    let i0 = (1.0 - e2) / (2.0 * a);
    let i1 = (1.0 - e2 * (1.0 + 2.0 * ad)) / (4.0 * a * a);
    let i2 = (2.0 - e2 * (2.0 + 4.0 * ad + 4.0 * ad * ad)) / (8.0 * a * a * a);
    let pi = std::f64::consts::PI;
    let q = Matrix2::new(i2, i1, i1, i0) * pi;
    // Cholesky of a 2x2 SPD matrix, guarded against round-off at tiny steps.
    let l11 = q[(0, 0)].max(0.0).sqrt();
    let l21 = if l11 > 0.0 { q[(1, 0)] / l11 } else { 0.0 };
    let l22 = (q[(1, 1)] - l21 * l21).max(0.0).sqrt();
    (phi, Matrix2::new(l11, 0.0, l21, l22))
}

impl Dryden {
    /// A generator for the turbulence of `wind`, seeded by `seed`; starts from the filters'
    /// stationary distribution at height `h0_m` so the run has no warm-up transient.
    pub fn new(wind: &WindSetup, seed: u64, h0_m: f64) -> Self {
        let (s, c) = wind.from_deg.to_radians().sin_cos();
        // Longitudinal: where the air goes; lateral: 90 deg to its right; vertical: down.
        let lon = Vector3::new(-c, -s, 0.0);
        let lat = Vector3::new(s, -c, 0.0);
        let mut d = Self {
            w20_mps: wind.turbulence.w20_mps(),
            axes_ned: [lon, lat, Vector3::z()],
            u: 0.0,
            v: Vector2::zeros(),
            w: Vector2::zeros(),
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        if d.w20_mps > 0.0 {
            let v = Self::carry_speed(wind.speed_mps);
            let sc = DrydenScales::low_altitude(h0_m, d.w20_mps);
            d.u = sc.sigma_mps[0] * d.normal();
            d.v = d.stationary(sc.length_m[1] / v);
            d.w = d.stationary(sc.length_m[2] / v);
        }
        d
    }

    /// The speed that carries the frozen field past the vehicle, m/s.
    pub fn carry_speed(mean_mps: f64) -> f64 {
        mean_mps.max(MIN_CARRY_SPEED_MPS)
    }

    fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    /// A draw from the stationary state distribution of the second-order filter of time
    /// constant `t_s` (the step covariance over an infinite step).
    fn stationary(&mut self, t_s: f64) -> Vector2<f64> {
        let (_, l) = second_order_step(1.0 / t_s, 50.0 * t_s);
        l * Vector2::new(self.normal(), self.normal())
    }

    /// Output gains `(c1, c2)` of the second-order filter: `y = c1 x1 + c2 x2` realizes
    /// `K (1 + sqrt(3) T s) / (1 + T s)^2`, `K = sigma sqrt(L / (pi V))`.
    fn output_gains(sigma: f64, l: f64, v: f64) -> (f64, f64) {
        let t = l / v;
        let k = sigma * (l / (std::f64::consts::PI * v)).sqrt();
        let r3 = 3f64.sqrt();
        (k * (1.0 - r3) / (t * t), k * r3 / t)
    }

    /// Advances the filters by `dt_s` at height `h_m` with the mean wind `mean_mps` carrying
    /// the field; returns the turbulence velocity, NED, m/s (zero without turbulence, and
    /// then it draws no random numbers).
    pub fn step(&mut self, dt_s: f64, h_m: f64, mean_mps: f64) -> Vector3<f64> {
        if self.w20_mps <= 0.0 {
            return Vector3::zeros();
        }
        let v = Self::carry_speed(mean_mps);
        let sc = DrydenScales::low_altitude(h_m, self.w20_mps);
        let a_u = (-dt_s * v / sc.length_m[0]).exp();
        let n_u = self.normal();
        self.u = a_u * self.u + sc.sigma_mps[0] * (1.0 - a_u * a_u).sqrt() * n_u;
        let mut out = [self.u, 0.0, 0.0];
        #[allow(clippy::needless_range_loop)] // `axis` also picks the filter state and scales.
        for axis in 1..3 {
            let l = sc.length_m[axis];
            let (phi, chol) = second_order_step(v / l, dt_s);
            let n = Vector2::new(self.normal(), self.normal());
            let x = if axis == 1 { &mut self.v } else { &mut self.w };
            *x = phi * *x + chol * n;
            let (c1, c2) = Self::output_gains(sc.sigma_mps[axis], l, v);
            out[axis] = c1 * x.x + c2 * x.y;
        }
        self.axes_ned[0] * out[0] + self.axes_ned[1] * out[1] + self.axes_ned[2] * out[2]
    }
}

/// The air over the vehicle through a run: the mean wind plus the Dryden turbulence.
#[derive(Debug, Clone)]
pub struct Wind {
    setup: WindSetup,
    mean_ned_mps: Vector3<f64>,
    dryden: Dryden,
}

impl Wind {
    /// The wind of `setup` with its turbulence seeded by `seed`, starting at height `h0_m`.
    pub fn new(setup: WindSetup, seed: u64, h0_m: f64) -> Self {
        Self {
            mean_ned_mps: setup.mean_ned_mps(),
            dryden: Dryden::new(&setup, seed, h0_m),
            setup,
        }
    }

    /// Whether there is any wind at all.
    pub fn is_calm(&self) -> bool {
        self.setup.speed_mps == 0.0 && self.setup.turbulence == Turbulence::None
    }

    /// The air's velocity over the next step of `dt_s` at height `h_m`, NED, m/s.
    pub fn step(&mut self, dt_s: f64, h_m: f64) -> Vector3<f64> {
        self.mean_ned_mps + self.dryden.step(dt_s, h_m, self.setup.speed_mps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The low-altitude formulas at their 10 ft floor and at 1000 ft.
    #[test]
    fn scales_follow_the_low_altitude_model() {
        let w20 = Turbulence::Moderate.w20_mps();
        assert!((w20 - 15.433).abs() < 1e-3);
        let s = DrydenScales::low_altitude(1.0, w20);
        let k: f64 = 0.177 + 0.000823 * 10.0;
        assert!((s.length_m[2] - 3.048).abs() < 1e-12);
        assert!((s.length_m[0] - 3.048 / k.powf(1.2)).abs() < 1e-12);
        assert!((s.sigma_mps[2] - 0.1 * w20).abs() < 1e-12);
        assert!((s.sigma_mps[0] / s.sigma_mps[2] - 1.0 / k.powf(0.4)).abs() < 1e-12);
        // At 1000 ft, 0.177 + 0.823 = 1: the horizontal and vertical scales meet.
        let s = DrydenScales::low_altitude(304.8, w20);
        assert!((s.length_m[0] - s.length_m[2]).abs() < 1e-9);
        assert!((s.sigma_mps[0] - s.sigma_mps[2]).abs() < 1e-12);
    }

    #[test]
    fn mean_wind_blows_from_its_direction() {
        let w = WindSetup {
            speed_mps: 3.0,
            from_deg: 90.0,
            turbulence: Turbulence::None,
        };
        // From the east: the air moves west.
        let v = w.mean_ned_mps();
        assert!((v - Vector3::new(0.0, -3.0, 0.0)).norm() < 1e-12);
        let mut wind = Wind::new(w, 1, 3.0);
        assert_eq!(wind.step(1e-3, 3.0), v);
    }

    /// One-sided Welch estimate (Hann window, non-overlapping segments) of `x` sampled at
    /// `dt_s`, at the segment's DFT bins `k` of `bins`, (units^2) / (rad/s).
    fn welch(x: &[f64], dt_s: f64, seg: usize, bins: &[usize]) -> Vec<f64> {
        let w: Vec<f64> = (0..seg)
            .map(|n| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * n as f64 / seg as f64).cos())
            .collect();
        let u: f64 = w.iter().map(|v| v * v).sum::<f64>();
        let segments = x.len() / seg;
        let mut out = vec![0.0; bins.len()];
        for s in 0..segments {
            let chunk = &x[s * seg..(s + 1) * seg];
            for (o, &k) in out.iter_mut().zip(bins) {
                let dth = 2.0 * std::f64::consts::PI * k as f64 / seg as f64;
                let (sd, cd) = dth.sin_cos();
                let (mut c, mut sn) = (1.0, 0.0);
                let (mut re, mut im) = (0.0, 0.0);
                for n in 0..seg {
                    let v = chunk[n] * w[n];
                    re += v * c;
                    im -= v * sn;
                    let c2 = c * cd - sn * sd;
                    sn = sn * cd + c * sd;
                    c = c2;
                }
                // Two-sided density per Hz is dt |X|^2 / U; one-sided per rad/s is that
                // times 2 / (2 pi).
                *o += dt_s * (re * re + im * im) / u / std::f64::consts::PI;
            }
        }
        out.iter().map(|v| v / segments as f64).collect()
    }

    /// The generator's spectrum matches the MIL-F-8785C Dryden PSD of each component.
    ///
    /// Welch over `K` = 64 Hann segments, each estimate averaged over a band of `M` = 8
    /// adjacent bins: a Hann-windowed bin is a chi-square of 2 degrees of freedom per
    /// segment, and adjacent Hann bins are correlated, so a band of `M` carries about
    /// `M / 1.5` independent ones: the relative standard deviation of a band estimate is
    /// `sqrt(1.5 / (K M))` = 5.4 %. Every band must lie within 4 of those (21.7 %) of the
    /// target, and the mean over all bands within 4 / sqrt(bands) of it.
    #[test]
    fn dryden_spectrum_matches_the_target_psd() {
        let wind = WindSetup {
            speed_mps: 3.0,
            from_deg: 0.0,
            turbulence: Turbulence::Moderate,
        };
        let h = 3.0;
        let dt = 0.05;
        let seg = 2048;
        let k_seg = 64;
        let n = seg * k_seg;
        let mut d = Dryden::new(&wind, 7, h);
        let mut series = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
        for i in 0..n {
            let g = d.step(dt, h, wind.speed_mps);
            // Wind from the north: longitudinal is south (-n), lateral is west (-e).
            for (s, v) in series.iter_mut().zip([-g.x, -g.y, g.z]) {
                s[i] = v;
            }
        }
        let sc = DrydenScales::low_altitude(h, wind.turbulence.w20_mps());
        // Bands from 2x the bin spacing (clear of the window's leakage at DC) to a fifth of
        // Nyquist (where aliasing of the 1/w^2 tail stays under 1 %).
        let m = 8;
        let mut bands: Vec<Vec<usize>> = Vec::new();
        let mut k0 = 4;
        while k0 + m <= seg / 10 {
            bands.push((k0..k0 + m).collect());
            // Disjoint bands, spaced by half an octave or more.
            k0 = (k0 + m).max(k0 * 3 / 2);
        }
        let rel_sd = (1.5 / (k_seg * m) as f64).sqrt();
        for (axis, x) in series.iter().enumerate() {
            let mut ratios = Vec::new();
            for ks in &bands {
                let est = welch(x, dt, seg, ks);
                let (mut e, mut t) = (0.0, 0.0);
                for (k, v) in ks.iter().zip(&est) {
                    let omega = 2.0 * std::f64::consts::PI * *k as f64 / (seg as f64 * dt);
                    e += v;
                    t += sc.psd(axis, omega, wind.speed_mps);
                }
                let r = e / t;
                assert!(
                    (r - 1.0).abs() < 4.0 * rel_sd,
                    "axis {axis} band at bin {}: estimate / target = {r}",
                    ks[0]
                );
                ratios.push(r);
            }
            let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
            assert!(
                (mean - 1.0).abs() < 4.0 * rel_sd / (ratios.len() as f64).sqrt() + 0.01,
                "axis {axis}: mean ratio {mean}"
            );
            // The variance is the model's sigma^2 (the whole spectrum integrates to it);
            // the record spans ~850 correlation times T_u = L_u / V, so its standard error
            // is ~sqrt(2 / 850) = 4.9 % of sigma^2, and 25 % is five of those.
            let var = series[axis].iter().map(|v| v * v).sum::<f64>() / n as f64;
            let s2 = sc.sigma_mps[axis].powi(2);
            assert!(
                (var / s2 - 1.0).abs() < 0.25,
                "axis {axis}: var {var} vs {s2}"
            );
        }
    }

    #[test]
    fn same_seed_same_wind_and_calm_draws_nothing() {
        let w = WindSetup {
            speed_mps: 2.0,
            from_deg: 30.0,
            turbulence: Turbulence::Light,
        };
        let mut a = Wind::new(w, 5, 2.0);
        let mut b = Wind::new(w, 5, 2.0);
        for _ in 0..100 {
            assert_eq!(a.step(1e-3, 2.0), b.step(1e-3, 2.0));
        }
        let calm = Wind::new(WindSetup::default(), 5, 2.0);
        assert!(calm.is_calm());
    }
}
