//! What the filter expects the camera to see next: the predicted tag measurement and the
//! detector's search window around it (the ROI tracking every caller — sim, pipeline, eval —
//! asks the filter for, instead of keeping a second camera model beside it).
//!
//! Consumes the filter's estimate and its camera; produces `(u, v, heading, size)` and a
//! [`crate::detect::Roi`] by [`crate::detect::roi::roi_from_prediction`]'s 3-sigma policy.

use super::camera_model::{CameraModel, TagGeometry, ZSIZE, ZU, ZV};
use super::ekf::Ekf;
use super::params::CameraModelForm;

impl Ekf {
    /// The exact pixel model of the filter's camera and tag (projected centre), whatever
    /// model form the filter itself fuses with: the ROI must follow the real image.
    pub fn exact_pixel_model(&self) -> CameraModel {
        let m = self.camera_model();
        CameraModel::new(&m.camera, m.tag_size_m, CameraModelForm::Exact)
    }

    /// The predicted camera measurement `(u, v, heading, size)` (indices [`ZU`], [`ZV`],
    /// [`super::camera_model::ZHEADING`], [`ZSIZE`]) while the estimate is valid.
    pub fn predicted_measurement(&self) -> Option<[f64; 4]> {
        self.predicted_measurement_of(self.exact_pixel_model())
    }

    /// [`Ekf::predicted_measurement`] of one of the plate's tags (its size and offset).
    pub fn predicted_measurement_for(&self, tag: &TagGeometry) -> Option<[f64; 4]> {
        self.predicted_measurement_of(self.exact_pixel_model().with_tag(tag.size_m, tag.offset_m))
    }

    fn predicted_measurement_of(&self, model: CameraModel) -> Option<[f64; 4]> {
        let est = self.estimate();
        if !est.valid {
            return None;
        }
        model.predict(&est.x).map(|z| std::array::from_fn(|i| z[i]))
    }

    /// The detector's search window for the next frame: the predicted tag centre with its
    /// covariance `C P C^T` (C = the exact pixel model's Jacobian), a 3-sigma box grown by the
    /// predicted tag size. `None` (search the full frame) while the estimate is not valid.
    pub fn predicted_roi(&self) -> Option<crate::detect::Roi> {
        self.predicted_roi_of(self.exact_pixel_model())
    }

    /// [`Ekf::predicted_roi`] around one of the plate's tags (its size and offset).
    pub fn predicted_roi_for(&self, tag: &TagGeometry) -> Option<crate::detect::Roi> {
        self.predicted_roi_of(self.exact_pixel_model().with_tag(tag.size_m, tag.offset_m))
    }

    fn predicted_roi_of(&self, model: CameraModel) -> Option<crate::detect::Roi> {
        let est = self.estimate();
        if !est.valid {
            return None;
        }
        let (z, c) = model.predict_with_jacobian(&est.x, 1e-4, 1e-5)?;
        let cuv = c.fixed_rows::<2>(ZU).into_owned();
        let cov = cuv * est.p * cuv.transpose();
        let k = &model.camera.k;
        const { assert!(ZV == ZU + 1) };
        crate::detect::roi::roi_from_prediction(
            [z[ZU], z[ZV]],
            [[cov[(0, 0)], cov[(0, 1)]], [cov[(1, 0)], cov[(1, 1)]]],
            z[ZSIZE],
            k.width,
            k.height,
        )
        .ok()
    }
}
