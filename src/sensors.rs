//! Onboard sensors (section 5): rate gyros, accelerometers and an ultrasonic altimeter.
//!
//! Consumes the truth state (and the actual thrust, the robot's pose for the sonar); produces
//! timestamped noisy samples at each sensor's own rate. Every inertial output follows
//! `y = k (1 + s) x + beta + eta` per axis: gain `k` with a seeded scale-factor error `s`, bias
//! `beta` = the configured fixed bias + a seeded turn-on bias + a random walk (first-order
//! Gauss-Markov when a correlation time is given, as RotorS / PX4 SITL model it), and white
//! Gaussian noise `eta` of the datasheet noise density (per-sample sigma `density sqrt(rate)`).
//! The white noise is drawn from the RNG the caller hands in; the turn-on values, the bias
//! walk and the sonar's outliers and dropouts come from the sensors' own RNG seeded by
//! [`Sensors::seeded`], so switching those features off leaves the caller's stream untouched.
//!
//! The sonar returns the nearest surface along body z inside its beam: the robot's top plate
//! while the plate lies under the beam, else the ground ([`true_range_m`]).

use crate::dynamics::{QuadModel, QuadState, PD, PHI, THETA};
use crate::frames;
use crate::params::{self, FieldError, ParamError, Validate};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// `[gyro]`: rate-gyro model (section 5.1).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GyroParams {
    /// Sample rate of the IMU (gyro and accelerometer share this clock), Hz.
    pub rate_hz: f64,
    /// Gain `k` per axis (1: output calibrated in rad/s).
    pub gain: [f64; 3],
    /// Fixed bias (a known offset, e.g. a scenario's), rad/s.
    pub bias_radps: [f64; 3],
    /// White-noise density, rad/s/sqrt(Hz).
    pub noise_density_radps_per_sqrt_hz: [f64; 3],
    /// Standard deviation of the seeded turn-on bias, rad/s.
    pub turn_on_bias_sigma_radps: [f64; 3],
    /// Bias random-walk density, rad/s^2/sqrt(Hz).
    pub bias_random_walk_radps2_per_sqrt_hz: [f64; 3],
    /// Correlation time of the bias walk, s (0: a pure random walk).
    pub bias_correlation_time_s: f64,
    /// Standard deviation of the seeded scale-factor error (fraction).
    pub scale_factor_sigma: [f64; 3],
}

/// `[accel]`: accelerometer model (section 5.2).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AccelParams {
    /// Accelerometer rate, Hz: sets its per-sample noise sigma (samples follow the gyro's clock).
    pub rate_hz: f64,
    /// Gain `k` per axis (1: output calibrated in m/s^2).
    pub gain: [f64; 3],
    /// Fixed bias, m/s^2.
    pub bias_mps2: [f64; 3],
    /// White-noise density, m/s^2/sqrt(Hz).
    pub noise_density_mps2_per_sqrt_hz: [f64; 3],
    /// Standard deviation of the seeded turn-on bias, m/s^2.
    pub turn_on_bias_sigma_mps2: [f64; 3],
    /// Bias random-walk density, m/s^3/sqrt(Hz).
    pub bias_random_walk_mps3_per_sqrt_hz: [f64; 3],
    /// Correlation time of the bias walk, s (0: a pure random walk).
    pub bias_correlation_time_s: f64,
    /// Standard deviation of the seeded scale-factor error (fraction).
    pub scale_factor_sigma: [f64; 3],
}

impl GyroParams {
    /// Per-sample white-noise sigma of axis `i`, rad/s: `sqrt(density^2 rate)` (white noise of
    /// PSD `density^2` sampled at `rate`).
    pub fn noise_sigma_radps(&self, i: usize) -> f64 {
        let d = self.noise_density_radps_per_sqrt_hz[i];
        (d * d * self.rate_hz).sqrt()
    }
}

impl AccelParams {
    /// Per-sample white-noise sigma of axis `i`, m/s^2 (as [`GyroParams::noise_sigma_radps`]).
    pub fn noise_sigma_mps2(&self, i: usize) -> f64 {
        let d = self.noise_density_mps2_per_sqrt_hz[i];
        (d * d * self.rate_hz).sqrt()
    }
}

/// `[altimeter]`: ultrasonic altimeter (sonar) model.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AltimeterParams {
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// White noise, 1 sigma, m.
    pub noise_m: f64,
    /// Farthest surface that gives a reading, m.
    pub max_range_m: f64,
    /// Nearest surface that gives a reading (dead zone), m.
    pub min_range_m: f64,
    /// The beam also returns the robot's top plate (off: the ground only).
    pub sees_plate: bool,
    /// Beam half-angle, deg.
    pub beam_half_angle_deg: f64,
    /// Probability that a reading is an outlier, uniform over the range window.
    pub outlier_probability: f64,
    /// Probability that a reading is missing (no echo).
    pub dropout_probability: f64,
}

/// `models/sensors.toml`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SensorParams {
    /// Rate-gyro model.
    pub gyro: GyroParams,
    /// Accelerometer model.
    pub accel: AccelParams,
    /// Ultrasonic altimeter model.
    pub altimeter: AltimeterParams,
}

impl params::Shipped for SensorParams {
    const FILE: &'static str = "sensors.toml";
}

impl Default for SensorParams {
    /// The shipped `models/sensors.toml`.
    fn default() -> Self {
        <Self as params::Shipped>::shipped()
    }
}

impl SensorParams {
    /// The shipped `models/sensors.toml`.
    pub fn default_model() -> Result<Self, ParamError> {
        params::load_embedded("sensors.toml")
    }

    /// A copy with every noise sigma and bias set to zero (for truth-input debugging).
    pub fn noiseless(&self) -> Self {
        let mut s = self.clone();
        for g in [
            &mut s.gyro.noise_density_radps_per_sqrt_hz,
            &mut s.gyro.bias_radps,
        ] {
            *g = [0.0; 3];
        }
        s.gyro.turn_on_bias_sigma_radps = [0.0; 3];
        s.gyro.bias_random_walk_radps2_per_sqrt_hz = [0.0; 3];
        s.gyro.scale_factor_sigma = [0.0; 3];
        s.accel.noise_density_mps2_per_sqrt_hz = [0.0; 3];
        s.accel.bias_mps2 = [0.0; 3];
        s.accel.turn_on_bias_sigma_mps2 = [0.0; 3];
        s.accel.bias_random_walk_mps3_per_sqrt_hz = [0.0; 3];
        s.accel.scale_factor_sigma = [0.0; 3];
        s.altimeter.noise_m = 0.0;
        s.altimeter.outlier_probability = 0.0;
        s.altimeter.dropout_probability = 0.0;
        s
    }
}

/// Per-axis checks: gain, fixed bias, then the non-negative noise figures `(name, values)`.
fn check_axes(
    prefix: &str,
    gain: &[f64; 3],
    bias: &[f64; 3],
    noise: &[(&str, &[f64; 3])],
) -> Result<(), FieldError> {
    for i in 0..3 {
        params::in_range(&format!("{prefix}.gain[{i}]"), gain[i], 0.5, 2.0)?;
        params::finite(&format!("{prefix}.bias[{i}]"), bias[i])?;
        for (name, v) in noise {
            params::non_negative(&format!("{prefix}.{name}[{i}]"), v[i])?;
        }
    }
    Ok(())
}

impl Validate for SensorParams {
    fn validate(&self) -> Result<(), FieldError> {
        params::in_range("gyro.rate_hz", self.gyro.rate_hz, 1.0, 10_000.0)?;
        let g = &self.gyro;
        check_axes(
            "gyro",
            &g.gain,
            &g.bias_radps,
            &[
                (
                    "noise_density_radps_per_sqrt_hz",
                    &g.noise_density_radps_per_sqrt_hz,
                ),
                ("turn_on_bias_sigma_radps", &g.turn_on_bias_sigma_radps),
                (
                    "bias_random_walk_radps2_per_sqrt_hz",
                    &g.bias_random_walk_radps2_per_sqrt_hz,
                ),
                ("scale_factor_sigma", &g.scale_factor_sigma),
            ],
        )?;
        params::non_negative("gyro.bias_correlation_time_s", g.bias_correlation_time_s)?;
        params::in_range("accel.rate_hz", self.accel.rate_hz, 1.0, 10_000.0)?;
        let a = &self.accel;
        check_axes(
            "accel",
            &a.gain,
            &a.bias_mps2,
            &[
                (
                    "noise_density_mps2_per_sqrt_hz",
                    &a.noise_density_mps2_per_sqrt_hz,
                ),
                ("turn_on_bias_sigma_mps2", &a.turn_on_bias_sigma_mps2),
                (
                    "bias_random_walk_mps3_per_sqrt_hz",
                    &a.bias_random_walk_mps3_per_sqrt_hz,
                ),
                ("scale_factor_sigma", &a.scale_factor_sigma),
            ],
        )?;
        params::non_negative("accel.bias_correlation_time_s", a.bias_correlation_time_s)?;
        let a = &self.altimeter;
        params::in_range("altimeter.rate_hz", a.rate_hz, 0.1, 1_000.0)?;
        params::non_negative("altimeter.noise_m", a.noise_m)?;
        params::non_negative("altimeter.min_range_m", a.min_range_m)?;
        params::positive("altimeter.max_range_m", a.max_range_m)?;
        params::in_range(
            "altimeter.beam_half_angle_deg",
            a.beam_half_angle_deg,
            0.0,
            60.0,
        )?;
        params::in_range(
            "altimeter.outlier_probability",
            a.outlier_probability,
            0.0,
            1.0,
        )?;
        params::in_range(
            "altimeter.dropout_probability",
            a.dropout_probability,
            0.0,
            1.0,
        )?;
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
    /// Sample time, s.
    pub t_s: f64,
    /// Measured body rates `(p, q, r)`, body frame, rad/s.
    pub gyro_radps: Vector3<f64>,
    /// Measured specific force, body frame, m/s^2.
    pub accel_mps2: Vector3<f64>,
}

/// One altimeter sample; `range_m` is `None` when out of range (no echo).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AltimeterSample {
    /// Sample time, s.
    pub t_s: f64,
    /// Measured range along body z, m.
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

/// The robot's top plate as the sonar sees it: a square of edge `size_m` centred at
/// `(north_m, east_m)`, turned by `heading_rad`, its top `height_m` above the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlateGeometry {
    /// Plate centre north, m.
    pub north_m: f64,
    /// Plate centre east, m.
    pub east_m: f64,
    /// Plate heading, rad.
    pub heading_rad: f64,
    /// Height of the plate's top above the ground, m.
    pub height_m: f64,
    /// Edge of the square plate, m.
    pub size_m: f64,
}

/// Signed clearance between a beam footprint (a disc of `radius_m` centred at `local`, in the
/// plate's axes relative to its centre) and a square plate of edge `size_m`: negative when the
/// disc touches the plate (the plate is under the beam).
pub fn beam_margin_m(local: [f64; 2], size_m: f64, radius_m: f64) -> f64 {
    let half = 0.5 * size_m;
    let (dx, dy) = (local[0].abs() - half, local[1].abs() - half);
    let dist = if dx <= 0.0 && dy <= 0.0 {
        dx.max(dy)
    } else {
        dx.max(0.0).hypot(dy.max(0.0))
    };
    dist - radius_m
}

/// Range along body z to the nearest surface in the beam: the plate (if given and under a
/// beam of `half_angle_rad`), else the ground plane `p_d = 0`. A tilted beam meets a
/// horizontal surface `d` below at `d / (cos phi cos theta)`; the footprint is the disc of
/// radius `range tan(half_angle)` around the axis' hit point (the range to the plate is taken
/// along the axis: the nearest point of a flat plate inside a narrow cone differs by
/// `1 - cos(half_angle)`, 1.5 % at 10 deg, well inside a sonar's resolution at these heights).
pub fn true_range_m(s: &QuadState, plate: Option<&PlateGeometry>, half_angle_rad: f64) -> f64 {
    let h = -s.x[PD];
    let c = s.x[PHI].cos() * s.x[THETA].cos();
    let ground = h / c;
    let Some(pl) = plate else {
        return ground;
    };
    let r =
        frames::vehicle_from_body(s.x[PHI], s.x[THETA], s.x[crate::dynamics::PSI]) * Vector3::z();
    let depth = h - pl.height_m;
    if depth <= 0.0 || r.z < 0.1 {
        return ground;
    }
    let t = depth / r.z;
    let p = s.position_ned();
    let (dn, de) = (p.x + t * r.x - pl.north_m, p.y + t * r.y - pl.east_m);
    let (sh, ch) = pl.heading_rad.sin_cos();
    let local = [dn * ch + de * sh, -dn * sh + de * ch];
    if beam_margin_m(local, pl.size_m, t * half_angle_rad.tan()) < 0.0 {
        t
    } else {
        ground
    }
}

fn noisy<R: Rng>(rng: &mut R, sigma: f64) -> f64 {
    if sigma == 0.0 {
        0.0
    } else {
        sigma * rng.sample::<f64, _>(StandardNormal)
    }
}

/// The IMU's current systematic errors: total bias (fixed + turn-on + walk) and gain per axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuErrors {
    /// Total gyro bias, body frame, rad/s.
    pub gyro_bias_radps: Vector3<f64>,
    /// Total accelerometer bias, body frame, m/s^2.
    pub accel_bias_mps2: Vector3<f64>,
    /// Gyro gain per axis, scale-factor error included.
    pub gyro_gain: Vector3<f64>,
    /// Accelerometer gain per axis, scale-factor error included.
    pub accel_gain: Vector3<f64>,
}

impl ImuErrors {
    /// The configured gains and fixed biases only (no seeded parts).
    pub fn fixed(p: &SensorParams) -> Self {
        Self {
            gyro_bias_radps: Vector3::from(p.gyro.bias_radps),
            accel_bias_mps2: Vector3::from(p.accel.bias_mps2),
            gyro_gain: Vector3::from(p.gyro.gain),
            accel_gain: Vector3::from(p.accel.gain),
        }
    }
}

/// The IMU's reading `k x + beta + eta` (section 5.1) of the true body rates `omega` and
/// specific force `f` (body frame) with the configured gains and fixed biases, `eta` drawn
/// from `rng`.
pub fn measure_imu<R: Rng>(
    params: &SensorParams,
    t_s: f64,
    omega_radps: &Vector3<f64>,
    f_mps2: &Vector3<f64>,
    rng: &mut R,
) -> ImuSample {
    measure_imu_with(
        params,
        &ImuErrors::fixed(params),
        t_s,
        omega_radps,
        f_mps2,
        rng,
    )
}

/// [`measure_imu`] with explicit gains and biases.
pub fn measure_imu_with<R: Rng>(
    params: &SensorParams,
    e: &ImuErrors,
    t_s: f64,
    omega_radps: &Vector3<f64>,
    f_mps2: &Vector3<f64>,
    rng: &mut R,
) -> ImuSample {
    let (g, a) = (&params.gyro, &params.accel);
    let gyro = Vector3::from_fn(|i, _| {
        e.gyro_gain[i] * omega_radps[i] + e.gyro_bias_radps[i] + noisy(rng, g.noise_sigma_radps(i))
    });
    let accel = Vector3::from_fn(|i, _| {
        e.accel_gain[i] * f_mps2[i] + e.accel_bias_mps2[i] + noisy(rng, a.noise_sigma_mps2(i))
    });
    ImuSample {
        t_s,
        gyro_radps: gyro,
        accel_mps2: accel,
    }
}

/// One step of a bias walk over `dt`: random walk of density `q`, or first-order Gauss-Markov
/// with correlation time `tau` (exact discretisation; the stationary spread is
/// `q sqrt(tau / 2)`).
fn walk<R: Rng>(rng: &mut R, b: f64, q: f64, tau: f64, dt: f64) -> f64 {
    if q == 0.0 || dt <= 0.0 {
        return b;
    }
    if tau > 0.0 {
        let phi = (-dt / tau).exp();
        b * phi + q * (0.5 * tau * (1.0 - phi * phi)).sqrt() * rng.sample::<f64, _>(StandardNormal)
    } else {
        b + q * dt.sqrt() * rng.sample::<f64, _>(StandardNormal)
    }
}

/// Samples the sensors on their own schedules.
#[derive(Debug, Clone)]
pub struct Sensors {
    /// The sensor models sampled.
    pub params: SensorParams,
    next_imu_s: f64,
    next_alt_s: f64,
    /// Seeded turn-on parts, bias walks, sonar outliers and dropouts.
    own_rng: ChaCha8Rng,
    /// The seeded turn-on biases plus the walks (without the fixed bias).
    gyro_drift_radps: Vector3<f64>,
    accel_drift_mps2: Vector3<f64>,
    gyro_gain: Vector3<f64>,
    accel_gain: Vector3<f64>,
    last_imu_s: Option<f64>,
}

impl Sensors {
    /// Sensors with seed 0 for their own random parts.
    pub fn new(params: SensorParams) -> Self {
        Self::seeded(params, 0)
    }

    /// Sensors whose turn-on biases, scale factors, bias walks and sonar faults are drawn from
    /// an RNG seeded with `seed` (the white noise comes from the caller's RNG).
    pub fn seeded(params: SensorParams, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5e45_0b1a_5000_0001);
        let (g, a) = (&params.gyro, &params.accel);
        let mut draw = |sigma: f64| noisy(&mut rng, sigma);
        let gyro_drift = Vector3::from_fn(|i, _| draw(g.turn_on_bias_sigma_radps[i]));
        let accel_drift = Vector3::from_fn(|i, _| draw(a.turn_on_bias_sigma_mps2[i]));
        let gyro_gain = Vector3::from_fn(|i, _| g.gain[i] * (1.0 + draw(g.scale_factor_sigma[i])));
        let accel_gain = Vector3::from_fn(|i, _| a.gain[i] * (1.0 + draw(a.scale_factor_sigma[i])));
        Self {
            next_imu_s: 0.0,
            next_alt_s: 0.0,
            own_rng: rng,
            gyro_drift_radps: gyro_drift,
            accel_drift_mps2: accel_drift,
            gyro_gain,
            accel_gain,
            last_imu_s: None,
            params,
        }
    }

    /// The IMU's true systematic errors now (what a recording's `b_w` / `b_a` columns carry).
    pub fn imu_errors(&self) -> ImuErrors {
        ImuErrors {
            gyro_bias_radps: Vector3::from(self.params.gyro.bias_radps) + self.gyro_drift_radps,
            accel_bias_mps2: Vector3::from(self.params.accel.bias_mps2) + self.accel_drift_mps2,
            gyro_gain: self.gyro_gain,
            accel_gain: self.accel_gain,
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
        let dt = self.last_imu_s.map_or(0.0, |t0| t_s - t0);
        self.last_imu_s = Some(t_s);
        let (g, a) = (&self.params.gyro, &self.params.accel);
        for i in 0..3 {
            self.gyro_drift_radps[i] = walk(
                &mut self.own_rng,
                self.gyro_drift_radps[i],
                g.bias_random_walk_radps2_per_sqrt_hz[i],
                g.bias_correlation_time_s,
                dt,
            );
            self.accel_drift_mps2[i] = walk(
                &mut self.own_rng,
                self.accel_drift_mps2[i],
                a.bias_random_walk_mps3_per_sqrt_hz[i],
                a.bias_correlation_time_s,
                dt,
            );
        }
        Some(self.imu_now(t_s, model, s, disturbance_ned_n, rng))
    }

    /// An IMU sample of state `s` regardless of schedule (the biases as they are now).
    pub fn imu_now<R: Rng>(
        &self,
        t_s: f64,
        model: &QuadModel,
        s: &QuadState,
        disturbance_ned_n: &Vector3<f64>,
        rng: &mut R,
    ) -> ImuSample {
        let f = specific_force_body(model, s, disturbance_ned_n);
        measure_imu_with(&self.params, &self.imu_errors(), t_s, &s.rates(), &f, rng)
    }

    /// The altimeter sample due at `t_s`, if one is. `plate` is the robot's top plate, seen
    /// when `sees_plate` is on and it is under the beam.
    pub fn altimeter<R: Rng>(
        &mut self,
        t_s: f64,
        s: &QuadState,
        plate: Option<&PlateGeometry>,
        rng: &mut R,
    ) -> Option<AltimeterSample> {
        if t_s + 1e-12 < self.next_alt_s {
            return None;
        }
        let p = &self.params.altimeter;
        self.next_alt_s += 1.0 / p.rate_hz;
        let r = true_range_m(
            s,
            plate.filter(|_| p.sees_plate),
            p.beam_half_angle_deg.to_radians(),
        );
        let mut range_m = (r.is_finite() && r >= p.min_range_m && r <= p.max_range_m)
            .then(|| r + noisy(rng, p.noise_m));
        if p.outlier_probability > 0.0 && self.own_rng.gen::<f64>() < p.outlier_probability {
            range_m = Some(self.own_rng.gen_range(p.min_range_m..p.max_range_m));
        }
        if p.dropout_probability > 0.0 && self.own_rng.gen::<f64>() < p.dropout_probability {
            range_m = None;
        }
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
        sp.gyro.turn_on_bias_sigma_radps = [0.0; 3];
        sp.gyro.bias_random_walk_radps2_per_sqrt_hz = [0.0; 3];
        sp.gyro.scale_factor_sigma = [0.0; 3];
        // 0.01 rad/s per sample at 120 Hz.
        sp.gyro.noise_density_radps_per_sqrt_hz = [0.01 / 120f64.sqrt(); 3];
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
        let y = sensors.altimeter(0.0, &s, None, &mut rng).unwrap();
        assert!((y.range_m.unwrap() - 3.0 / 0.2f64.cos()).abs() < 1e-12);
        assert!(
            sensors.altimeter(0.01, &s, None, &mut rng).is_none(),
            "20 Hz: next sample at 0.05 s"
        );
        let high = QuadState::at_rest(Vector3::new(0.0, 0.0, -30.0), 0.0, 0.5);
        assert_eq!(
            sensors
                .altimeter(0.05, &high, None, &mut rng)
                .unwrap()
                .range_m,
            None
        );
    }
}
