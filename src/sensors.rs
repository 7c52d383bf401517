//! Onboard sensors (section 5): rate gyros, accelerometers and an ultrasonic altimeter.
//!
//! Consumes the truth state (and the actual thrust); produces timestamped noisy samples at each
//! sensor's own rate. Every sensor output follows `y = k x + beta + eta` per axis with gain `k`,
//! constant bias `beta` and white Gaussian noise `eta`, drawn from the RNG the caller hands in.

use crate::dynamics::{QuadModel, QuadState, PD, PHI, THETA};
use crate::frames;
use crate::params::{self, FieldError, ParamError, Validate};
use nalgebra::Vector3;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GyroParams {
    pub rate_hz: f64,
    pub gain: [f64; 3],
    pub bias_radps: [f64; 3],
    pub noise_radps: [f64; 3],
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AccelParams {
    pub rate_hz: f64,
    pub gain: [f64; 3],
    pub bias_mps2: [f64; 3],
    pub noise_mps2: [f64; 3],
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AltimeterParams {
    pub rate_hz: f64,
    pub noise_m: f64,
    pub max_range_m: f64,
    pub min_range_m: f64,
}

/// `models/sensors.toml`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SensorParams {
    pub gyro: GyroParams,
    pub accel: AccelParams,
    pub altimeter: AltimeterParams,
}

impl SensorParams {
    pub fn default_model() -> Result<Self, ParamError> {
        params::load_embedded("sensors.toml")
    }

    /// A copy with every noise sigma and bias set to zero (for truth-input debugging).
    pub fn noiseless(&self) -> Self {
        let mut s = self.clone();
        s.gyro.noise_radps = [0.0; 3];
        s.gyro.bias_radps = [0.0; 3];
        s.accel.noise_mps2 = [0.0; 3];
        s.accel.bias_mps2 = [0.0; 3];
        s.altimeter.noise_m = 0.0;
        s
    }
}

fn check_axes(
    prefix: &str,
    gain: &[f64; 3],
    bias: &[f64; 3],
    noise: &[f64; 3],
) -> Result<(), FieldError> {
    for i in 0..3 {
        params::in_range(&format!("{prefix}.gain[{i}]"), gain[i], 0.5, 2.0)?;
        params::finite(&format!("{prefix}.bias[{i}]"), bias[i])?;
        params::non_negative(&format!("{prefix}.noise[{i}]"), noise[i])?;
    }
    Ok(())
}

impl Validate for SensorParams {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("gyro.rate_hz", self.gyro.rate_hz, 1.0, 10_000.0)?;
        check_axes(
            "gyro",
            &self.gyro.gain,
            &self.gyro.bias_radps,
            &self.gyro.noise_radps,
        )?;
        params::in_range("accel.rate_hz", self.accel.rate_hz, 1.0, 10_000.0)?;
        check_axes(
            "accel",
            &self.accel.gain,
            &self.accel.bias_mps2,
            &self.accel.noise_mps2,
        )?;
        let a = &self.altimeter;
        params::in_range("altimeter.rate_hz", a.rate_hz, 0.1, 1_000.0)?;
        params::non_negative("altimeter.noise_m", a.noise_m)?;
        params::non_negative("altimeter.min_range_m", a.min_range_m)?;
        params::positive("altimeter.max_range_m", a.max_range_m)?;
        if a.max_range_m <= a.min_range_m {
            return Err(FieldError::new(
                "altimeter.max_range_m",
                "must exceed min_range_m",
            ));
        }
        Ok(())
    }
}

/// One IMU sample. Gyro and accelerometer share the gyro's clock (one IMU chip).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuSample {
    pub t_s: f64,
    pub gyro_radps: Vector3<f64>,
    pub accel_mps2: Vector3<f64>,
}

/// One altimeter sample; `range_m` is `None` when out of range (no echo).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AltimeterSample {
    pub t_s: f64,
    pub range_m: Option<f64>,
}

/// Section 5.2: specific force in body axes, `(thrust + aerodynamic) / m`. For this drag-free
/// model with no disturbance it is `(0, 0, -F/m)` whatever the attitude.
pub fn specific_force_body(
    model: &QuadModel,
    s: &QuadState,
    disturbance_ned_n: &Vector3<f64>,
) -> Vector3<f64> {
    let f = model.thrust_n(&s.motors);
    let r = frames::body_from_vehicle(s.x[PHI], s.x[THETA], s.x[crate::dynamics::PSI]);
    Vector3::new(0.0, 0.0, -f / model.mass_kg) + r * (disturbance_ned_n / model.mass_kg)
}

/// Range along body z to the ground plane `p_d = 0`: `h / (cos phi cos theta)`. The robot's
/// plate is not modelled as a reflector (a simplification: the sonar sees the ground).
pub fn true_range_m(s: &QuadState) -> f64 {
    let h = -s.x[PD];
    h / (s.x[PHI].cos() * s.x[THETA].cos())
}

fn noisy<R: Rng>(rng: &mut R, sigma: f64) -> f64 {
    if sigma == 0.0 {
        0.0
    } else {
        sigma * rng.sample::<f64, _>(StandardNormal)
    }
}

/// The IMU's reading `k x + beta + eta` (section 5.1) of the true body rates `omega` and
/// specific force `f` (body frame), with `eta` drawn from `rng`.
pub fn measure_imu<R: Rng>(
    params: &SensorParams,
    t_s: f64,
    omega_radps: &Vector3<f64>,
    f_mps2: &Vector3<f64>,
    rng: &mut R,
) -> ImuSample {
    let (g, a) = (&params.gyro, &params.accel);
    let gyro = Vector3::from_fn(|i, _| {
        g.gain[i] * omega_radps[i] + g.bias_radps[i] + noisy(rng, g.noise_radps[i])
    });
    let accel = Vector3::from_fn(|i, _| {
        a.gain[i] * f_mps2[i] + a.bias_mps2[i] + noisy(rng, a.noise_mps2[i])
    });
    ImuSample {
        t_s,
        gyro_radps: gyro,
        accel_mps2: accel,
    }
}

/// Samples the sensors on their own schedules.
#[derive(Debug, Clone)]
pub struct Sensors {
    pub params: SensorParams,
    next_imu_s: f64,
    next_alt_s: f64,
}

impl Sensors {
    pub fn new(params: SensorParams) -> Self {
        Self {
            params,
            next_imu_s: 0.0,
            next_alt_s: 0.0,
        }
    }

    /// The IMU sample due at time `t_s`, if one is (call once per truth step).
    pub fn imu<R: Rng>(
        &mut self,
        t_s: f64,
        model: &QuadModel,
        s: &QuadState,
        disturbance_ned_n: &Vector3<f64>,
        rng: &mut R,
    ) -> Option<ImuSample> {
        if t_s + 1e-12 < self.next_imu_s {
            return None;
        }
        self.next_imu_s += 1.0 / self.params.gyro.rate_hz;
        Some(self.imu_now(t_s, model, s, disturbance_ned_n, rng))
    }

    /// An IMU sample of state `s` regardless of schedule.
    pub fn imu_now<R: Rng>(
        &self,
        t_s: f64,
        model: &QuadModel,
        s: &QuadState,
        disturbance_ned_n: &Vector3<f64>,
        rng: &mut R,
    ) -> ImuSample {
        let f = specific_force_body(model, s, disturbance_ned_n);
        measure_imu(&self.params, t_s, &s.rates(), &f, rng)
    }

    /// The altimeter sample due at `t_s`, if one is.
    pub fn altimeter<R: Rng>(
        &mut self,
        t_s: f64,
        s: &QuadState,
        rng: &mut R,
    ) -> Option<AltimeterSample> {
        if t_s + 1e-12 < self.next_alt_s {
            return None;
        }
        let p = &self.params.altimeter;
        self.next_alt_s += 1.0 / p.rate_hz;
        let r = true_range_m(s);
        let range_m = (r.is_finite() && r >= p.min_range_m && r <= p.max_range_m)
            .then(|| r + noisy(rng, p.noise_m));
        Some(AltimeterSample { t_s, range_m })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{Airframe, QuadModel, QuadState};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn setup() -> (QuadModel, SensorParams) {
        let a = Airframe::default_model().unwrap();
        (QuadModel::new(&a), SensorParams::default_model().unwrap())
    }

    #[test]
    fn accelerometer_reads_minus_f_over_m_at_any_attitude() {
        let (model, sp) = setup();
        let sensors = Sensors::new(sp.noiseless());
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for &(phi, theta, psi) in &[(0.0, 0.0, 0.0), (0.4, -0.3, 1.0), (-0.8, 0.6, -2.5)] {
            let mut s = QuadState::at_rest(Vector3::new(0.0, 0.0, -3.0), psi, 0.55);
            s.x[PHI] = phi;
            s.x[THETA] = theta;
            s.x[crate::dynamics::P] = 0.3;
            let y = sensors.imu_now(0.0, &model, &s, &Vector3::zeros(), &mut rng);
            let f = model.thrust_n(&s.motors);
            assert!(y.accel_mps2.x.abs() < 1e-15 && y.accel_mps2.y.abs() < 1e-15);
            assert!((y.accel_mps2.z + f / model.mass_kg).abs() < 1e-12);
            assert!((y.gyro_radps.x - 0.3).abs() < 1e-15);
        }
    }

    #[test]
    fn gyro_bias_appears_and_noise_has_its_sigma() {
        let (model, mut sp) = setup();
        sp.gyro.bias_radps = [0.02, -0.01, 0.005];
        sp.gyro.noise_radps = [0.01, 0.01, 0.01];
        let mut sensors = Sensors::new(sp);
        let s = QuadState::at_rest(Vector3::new(0.0, 0.0, -3.0), 0.0, 0.5);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 20_000;
        let mut sum = Vector3::zeros();
        let mut sq = 0.0;
        let mut k = 0;
        for i in 0..n * 10 {
            let t = i as f64 * 0.001;
            if let Some(y) = sensors.imu(t, &model, &s, &Vector3::zeros(), &mut rng) {
                sum += y.gyro_radps;
                sq += (y.gyro_radps.x - 0.02).powi(2);
                k += 1;
            }
        }
        // 120 Hz over 200 s.
        assert!((k as i64 - 24_000).abs() <= 1, "samples {k}");
        let mean = sum / k as f64;
        // Standard error of the mean: 0.01 / sqrt(24000) = 6.5e-5; 5 sigma.
        assert!((mean - Vector3::new(0.02, -0.01, 0.005)).abs().max() < 3.3e-4);
        let sigma = (sq / k as f64).sqrt();
        // Relative standard error of a sample sigma: 1/sqrt(2k) = 0.46%; allow 5 sigma.
        assert!((sigma / 0.01 - 1.0).abs() < 0.023, "sigma {sigma}");
    }

    #[test]
    fn altimeter_range_along_body_z_and_limits() {
        let (_, sp) = setup();
        let mut sensors = Sensors::new(sp.noiseless());
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut s = QuadState::at_rest(Vector3::new(0.0, 0.0, -3.0), 0.0, 0.5);
        s.x[PHI] = 0.2;
        let y = sensors.altimeter(0.0, &s, &mut rng).unwrap();
        assert!((y.range_m.unwrap() - 3.0 / 0.2f64.cos()).abs() < 1e-12);
        assert!(
            sensors.altimeter(0.01, &s, &mut rng).is_none(),
            "20 Hz: next sample at 0.05 s"
        );
        let high = QuadState::at_rest(Vector3::new(0.0, 0.0, -30.0), 0.0, 0.5);
        assert_eq!(
            sensors.altimeter(0.05, &high, &mut rng).unwrap().range_m,
            None
        );
    }
}
