//! The state layouts: each filter's dimension, propagation model and the priors and limits
//! of its states beyond the nine navigation states ([`super::state`]). [`super::Filter`] is
//! generic over its [`Layout`], so every measurement update is written once.

use nalgebra::{SMatrix, SVector};

use super::beard9::{self, ImuInput, Model};
use super::imu_bias::{self, BAX, BGX, NXB};
use super::imu_scale::{self, CovS, StateS, NXS, SAZ, SGZ};
use super::params::{EstimatorParams, FilterModel};
use super::state::{Cov, State, NX};

/// The state layout of a filter: its propagation model, initial covariance and variance
/// limits. The measurement updates are written once, generic over the layout: the navigation
/// states are the first nine of every layout ([`NX`], same indices), and the measurement
/// Jacobians get zero columns for the rest.
pub trait Layout<const N: usize>: std::fmt::Debug + Clone + Copy + Send + Sync + 'static {
    /// Which filter this is.
    const MODEL: FilterModel;
    /// One sub-step of the state and covariance with the held input.
    fn propagate(
        model: &Model,
        prm: &EstimatorParams,
        x: &mut SVector<f64, N>,
        p: &mut SMatrix<f64, N, N>,
        u: &ImuInput,
        h: f64,
    );
    /// Variances of the non-navigation states at start-up, and their floor and ceiling.
    fn extra_variances(prm: &EstimatorParams) -> ([f64; N], [f64; N], [f64; N]);
}

/// Beard's 9-state filter (section 6.6): [`beard9::propagate`] with `a_z` only.
#[derive(Debug, Clone, Copy)]
pub struct Beard9;

impl Layout<NX> for Beard9 {
    const MODEL: FilterModel = FilterModel::Beard9;
    fn propagate(
        model: &Model,
        prm: &EstimatorParams,
        x: &mut State,
        p: &mut Cov,
        u: &ImuInput,
        h: f64,
    ) {
        beard9::propagate_with(
            model,
            &prm.process_noise,
            x,
            p,
            &u.beard9(),
            h,
            prm.prediction.integration,
        );
    }
    fn extra_variances(_: &EstimatorParams) -> ([f64; NX], [f64; NX], [f64; NX]) {
        ([0.0; NX], [0.0; NX], [0.0; NX])
    }
}

/// The bias-aware 15-state filter ([`imu_bias`]).
#[derive(Debug, Clone, Copy)]
pub struct ImuBias15;

impl Layout<NXB> for ImuBias15 {
    const MODEL: FilterModel = FilterModel::ImuBias;
    fn propagate(
        model: &Model,
        prm: &EstimatorParams,
        x: &mut imu_bias::StateB,
        p: &mut imu_bias::CovB,
        u: &ImuInput,
        h: f64,
    ) {
        imu_bias::propagate_with(
            model,
            &prm.process_noise,
            &prm.imu_bias,
            x,
            p,
            u,
            h,
            prm.prediction.integration,
        );
    }
    fn extra_variances(prm: &EstimatorParams) -> ([f64; NXB], [f64; NXB], [f64; NXB]) {
        let b = &prm.imu_bias;
        let (mut init, mut floor, mut ceil) = ([0.0; NXB], [0.0; NXB], [0.0; NXB]);
        for k in 0..3 {
            init[BGX + k] = b.gyro_bias_sigma_radps.powi(2);
            init[BAX + k] = b.accel_bias_sigma_mps2.powi(2);
            // Floors far below any reachable variance (they only guard round-off); ceilings at
            // 10x the turn-on spread, so a long coast cannot inflate the bias beyond belief.
            floor[BGX + k] = 1e-14;
            floor[BAX + k] = 1e-12;
            ceil[BGX + k] = 100.0 * init[BGX + k];
            ceil[BAX + k] = 100.0 * init[BAX + k];
        }
        (init, floor, ceil)
    }
}

/// The 17-state filter: [`ImuBias15`] with the z scale factors ([`imu_scale::propagate`]).
#[derive(Debug, Clone, Copy)]
pub struct ImuScale17;

impl Layout<NXS> for ImuScale17 {
    const MODEL: FilterModel = FilterModel::ImuBias;
    fn propagate(
        model: &Model,
        prm: &EstimatorParams,
        x: &mut StateS,
        p: &mut CovS,
        u: &ImuInput,
        h: f64,
    ) {
        imu_scale::propagate(model, prm, x, p, u, h);
    }
    fn extra_variances(prm: &EstimatorParams) -> ([f64; NXS], [f64; NXS], [f64; NXS]) {
        let (i15, f15, c15) = ImuBias15::extra_variances(prm);
        let (mut init, mut floor, mut ceil) = ([0.0; NXS], [0.0; NXS], [0.0; NXS]);
        init[..NXB].copy_from_slice(&i15);
        floor[..NXB].copy_from_slice(&f15);
        ceil[..NXB].copy_from_slice(&c15);
        let s = &prm.imu_scale;
        for (i, sigma) in [(SGZ, s.gyro_z_sigma), (SAZ, s.accel_z_sigma)] {
            init[i] = sigma * sigma;
            // Round-off guard only (a 1e-6 scale factor is far below any IMU's calibration).
            floor[i] = 1e-14;
            // The prior at most 10x wider after a long coast (as the biases).
            ceil[i] = 100.0 * init[i];
        }
        (init, floor, ceil)
    }
}
