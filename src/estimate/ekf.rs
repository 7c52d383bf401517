//! The estimator callers hold: [`Ekf`], one [`Filter`] of the layout `model` in the
//! parameters selects, with the API of the module docs of [`crate::estimate`]. The
//! measurements' entry points ([`Ekf::fuse_altimeter`], [`Ekf::fuse_camera`],
//! [`Ekf::fuse_camera_set`]) live beside their updates, in [`super::fuse_altimeter`] and
//! [`super::fuse_camera`].

use nalgebra::Vector3;

use super::beard9::{Model, TargetFeedforward};
use super::camera_model::CameraModel;
use super::filter::{Filter, Plate};
use super::imu_bias::NXB;
use super::imu_scale;
use super::layout::{Beard9, ImuBias15, ImuScale17};
use super::params::{EstimatorParams, FilterModel};
use super::report::{Estimate, EstimateError, Rejection, Status};
use super::state::{Cov, State, NX};
use crate::camera::Camera;

/// The estimator: Beard's 9-state filter or the bias-aware 15-state filter (17 states with
/// the scale factors), as `model` in the parameters selects; each is [`Filter`] over its
/// [`super::Layout`].
// One filter per estimator, created once and moved rarely: the 15-state variant's inline
// size (its covariance) is not worth a heap indirection on every call.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Ekf {
    /// Beard's 9-state filter (section 6.6).
    Beard9(Filter<NX, Beard9>),
    /// The 15-state filter with gyro and accelerometer biases.
    ImuBias(Filter<NXB, ImuBias15>),
    /// `imu_bias` with `[imu_scale] enabled = true` ([`super::imu_scale`], 17 states).
    ImuScale(Filter<{ imu_scale::NXS }, ImuScale17>),
}

macro_rules! each {
    ($self:expr, $f:ident => $body:expr) => {
        match $self {
            Ekf::Beard9($f) => $body,
            Ekf::ImuBias($f) => $body,
            Ekf::ImuScale($f) => $body,
        }
    };
}
// The measurement entry points (`Ekf::fuse_*`, beside their updates) dispatch with it too.
pub(super) use each;

impl Ekf {
    /// A filter for `camera` and a tag of border edge `tag_size_m` on a plate
    /// `plate_height_m` above the ground (see [`Filter::new`]); `params.model` chooses the
    /// state layout.
    pub fn new(
        params: &EstimatorParams,
        camera: &Camera,
        tag_size_m: f64,
        plate_height_m: f64,
    ) -> Result<Self, EstimateError> {
        Ok(match params.model {
            FilterModel::Beard9 => {
                Ekf::Beard9(Filter::new(params, camera, tag_size_m, plate_height_m)?)
            }
            FilterModel::ImuBias if params.imu_scale.enabled => {
                Ekf::ImuScale(Filter::new(params, camera, tag_size_m, plate_height_m)?)
            }
            FilterModel::ImuBias => {
                Ekf::ImuBias(Filter::new(params, camera, tag_size_m, plate_height_m)?)
            }
        })
    }

    /// The robot's top plate (square, edge `plate_size_m`, centred on the tag) for the
    /// two-surface altimeter model (`altimeter.plate_echo`).
    pub fn with_plate(mut self, plate_size_m: f64) -> Result<Self, EstimateError> {
        if !(plate_size_m.is_finite() && plate_size_m > 0.0) {
            return Err(EstimateError::Geometry("plate_size_m", plate_size_m));
        }
        let plate = Plate {
            size_m: plate_size_m,
        };
        each!(&mut self, f => f.ctx.plate = Some(plate));
        Ok(self)
    }

    /// Which filter runs.
    pub fn filter_model(&self) -> FilterModel {
        match self {
            Ekf::Beard9(_) => FilterModel::Beard9,
            Ekf::ImuBias(_) | Ekf::ImuScale(_) => FilterModel::ImuBias,
        }
    }

    /// State dimension (9, 15, or 17 with the scale factors).
    pub fn state_dim(&self) -> usize {
        match self {
            Ekf::Beard9(_) => NX,
            Ekf::ImuBias(_) => NXB,
            Ekf::ImuScale(_) => imu_scale::NXS,
        }
    }

    /// See [`Filter::predict_imu`].
    pub fn predict_imu(
        &mut self,
        t_s: f64,
        gyro_radps: Vector3<f64>,
        accel_mps2: Vector3<f64>,
        target_ff: Option<TargetFeedforward>,
    ) -> Result<(), Rejection> {
        each!(self, f => f.predict_imu(t_s, gyro_radps, accel_mps2, target_ff))
    }

    /// See [`Filter::warm_up`].
    pub fn warm_up(&self) {
        each!(self, f => f.warm_up())
    }

    /// See [`Filter::estimate`].
    pub fn estimate(&self) -> Estimate {
        each!(self, f => f.estimate())
    }

    /// See [`Filter::status`].
    pub fn status(&self) -> Status {
        each!(self, f => f.status())
    }

    /// See [`Filter::filtered_rates_radps`].
    pub fn filtered_rates_radps(&self) -> Option<Vector3<f64>> {
        each!(self, f => f.filtered_rates_radps())
    }

    /// See [`Filter::external_accel_v1_mps2`].
    pub fn external_accel_v1_mps2(&self) -> Option<nalgebra::Vector2<f64>> {
        each!(self, f => f.external_accel_v1_mps2())
    }

    /// See [`Filter::camera_model`].
    pub fn camera_model(&self) -> &CameraModel {
        each!(self, f => f.camera_model())
    }

    /// See [`Filter::model`].
    pub fn model(&self) -> &Model {
        each!(self, f => f.model())
    }

    /// See [`Filter::params`].
    pub fn params(&self) -> &EstimatorParams {
        each!(self, f => f.params())
    }

    /// See [`Filter::reset_to`] (the bias states, if any, restart at zero with their prior).
    pub fn reset_to(&mut self, t_s: f64, x: &State, p: &Cov) {
        each!(self, f => f.reset_to(t_s, x, p))
    }
}
