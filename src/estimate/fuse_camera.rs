//! The camera update: one frame's tag measurement (centre, heading, size; the model is
//! [`super::camera_model`]) gated part by part with chi-square tests on its NIS and fused in
//! one Joseph-form update, a frame's measurements of several tags fused in turn, and the entry
//! points [`Ekf::fuse_camera`] / [`Ekf::fuse_camera_set`] that admit a frame into the event
//! machinery ([`super::filter`]). A frame without a fix initialises the filter instead
//! (`init.rs`).

use nalgebra::{SMatrix, SVector};

use super::camera_model::{
    heading_innovation, CameraMeasurement, CameraModel, CameraSet, NZ, ZHEADING, ZSIZE, ZU, ZV,
};
use super::ekf::{each, Ekf};
use super::filter::{CameraUpdate, Core, Ctx, Event, Filter, RUN_CENTER, RUN_HEADING, RUN_SIZE};
use super::kalman;
use super::layout::Layout;
use super::report::{
    FuseOutcome, GateDecision, InitKind, PartReport, Rejection, Source, UpdateReport,
};
use super::state::{embed, nav, PSI, PZ};

impl Ekf {
    /// See [`Filter::fuse_camera`].
    pub fn fuse_camera(&mut self, t_capture_s: f64, m: &CameraMeasurement) -> FuseOutcome {
        each!(self, f => f.fuse_camera(t_capture_s, m))
    }

    /// See [`Filter::fuse_camera_set`].
    pub fn fuse_camera_set(&mut self, t_capture_s: f64, set: &CameraSet) -> FuseOutcome {
        each!(self, f => f.fuse_camera_set(t_capture_s, set))
    }
}

impl<const N: usize, L: Layout<N>> Filter<N, L> {
    /// A camera frame's tag measurement, captured (exposure time) at `t_capture_s`. A frame
    /// older than the newest IMU sample is fused at its capture time and the later samples
    /// are re-propagated (delayed fusion). The centre, heading and size parts are gated
    /// separately with chi-square tests on their NIS and fused together in one Joseph-form
    /// update. Without a fix (start-up, or no fused frame for `lost_timeout_s`) the frame
    /// initialises the relative position instead. A part failing its gate
    /// `max_consecutive_rejections` times in a row is re-admitted, so the filter cannot lock
    /// itself out: the centre is fused ungated, or re-initialises the position if its NIS
    /// exceeds `forced_reinit_nis` (a persistent gross error); the heading and size are fused
    /// after resetting the variance of the state they observe.
    pub fn fuse_camera(&mut self, t_capture_s: f64, m: &CameraMeasurement) -> FuseOutcome {
        let out = self.fuse_camera_inner(t_capture_s, m);
        self.count(Source::Camera, &out);
        out
    }

    /// One frame's measurements of several of the plate's tags, each with its tag's size and
    /// offset ([`CameraSet`]), fused in turn at `t_capture_s` as [`Filter::fuse_camera`] does
    /// (delayed fusion included); counted as one camera frame.
    pub fn fuse_camera_set(&mut self, t_capture_s: f64, set: &CameraSet) -> FuseOutcome {
        let items = set.items();
        let out = if items.is_empty() {
            FuseOutcome::Rejected(Rejection::Invalid)
        } else if !t_capture_s.is_finite() || !set.is_finite() {
            FuseOutcome::Rejected(Rejection::NonFinite)
        } else if items
            .iter()
            .any(|(m, g)| m.size_px.is_some_and(|s| s <= 0.0) || g.size_m <= 0.0)
        {
            FuseOutcome::Rejected(Rejection::Invalid)
        } else if !self.ctx.params.camera.enabled {
            FuseOutcome::Rejected(Rejection::Disabled)
        } else if let Err(r) = self.check_time(t_capture_s, self.last_cam_s) {
            FuseOutcome::Rejected(r)
        } else {
            self.last_cam_s = Some(t_capture_s);
            self.insert(t_capture_s, Event::CameraSet(*set))
        };
        self.count(Source::Camera, &out);
        out
    }

    fn fuse_camera_inner(&mut self, t_s: f64, m: &CameraMeasurement) -> FuseOutcome {
        if !t_s.is_finite() || !m.is_finite() {
            return FuseOutcome::Rejected(Rejection::NonFinite);
        }
        if m.size_px.is_some_and(|s| s <= 0.0) {
            return FuseOutcome::Rejected(Rejection::Invalid);
        }
        if !self.ctx.params.camera.enabled {
            return FuseOutcome::Rejected(Rejection::Disabled);
        }
        if let Err(r) = self.check_time(t_s, self.last_cam_s) {
            return FuseOutcome::Rejected(r);
        }
        self.last_cam_s = Some(t_s);
        self.insert(t_s, Event::Camera(*m))
    }
}

impl<const N: usize, L: Layout<N>> CameraUpdate<N> for Ctx<N, L> {
    fn fuse_camera(&self, c: &mut Core<N>, t_s: f64, m: &CameraMeasurement) -> FuseOutcome {
        self.fuse_camera_with(c, t_s, m, &self.camera)
    }

    /// A frame's measurement set: each tag's measurement fused in turn with its own geometry
    /// (sequential updates; the tags' pixel errors are independent, so this equals one
    /// stacked update of the linearised model, and it keeps each tag's chi-square gates).
    /// Only the first may initialise or reacquire (a later one can still force a re-admission
    /// like any frame); the outcome reported is the first's.
    fn fuse_camera_set(&self, c: &mut Core<N>, t_s: f64, set: &CameraSet) -> FuseOutcome {
        let mut first = None;
        for (m, tag) in set.items() {
            let model = self.camera.with_tag(tag.size_m, tag.offset_m);
            if first.is_some() && !c.initialized {
                break;
            }
            // A further tag updates only: whether the frame reacquires is the first's call.
            if first.is_some() && t_s - c.last_fix_s > self.params.timing.lost_timeout_s {
                break;
            }
            let out = self.fuse_camera_with(c, t_s, m, &model);
            first.get_or_insert(out);
        }
        first.unwrap_or(FuseOutcome::Rejected(Rejection::Invalid))
    }
}

impl<const N: usize, L: Layout<N>> Ctx<N, L> {
    /// One tag's measurement `m` of the tag `model` describes: initialises without a fix (or
    /// after the lost timeout), else gates the centre, heading and size parts and fuses the
    /// accepted ones in one Joseph-form update.
    fn fuse_camera_with(
        &self,
        c: &mut Core<N>,
        t_s: f64,
        m: &CameraMeasurement,
        model: &CameraModel,
    ) -> FuseOutcome {
        let prm = &self.params.camera;
        if !c.initialized {
            return self.initialize_with(c, t_s, m, InitKind::First, model);
        }
        if t_s - c.last_fix_s > self.params.timing.lost_timeout_s {
            return self.initialize_with(c, t_s, m, InitKind::Reacquired, model);
        }
        let Some((z, jac9)) =
            model.predict_with_jacobian(&nav(&c.x), prm.jacobian_step_m, prm.jacobian_step_rad)
        else {
            return FuseOutcome::Rejected(Rejection::Geometry);
        };
        let jac: SMatrix<f64, NZ, N> = embed(&jac9);
        let use_heading = prm.heading_enabled && m.heading_rad.is_some();
        let use_size = prm.size_enabled && m.size_px.is_some();
        let present = [true, true, use_heading, use_size];
        let mut nu = SVector::<f64, NZ>::zeros();
        nu[ZU] = m.center_px[0] - z[ZU];
        nu[ZV] = m.center_px[1] - z[ZV];
        if let Some(h) = m.heading_rad.filter(|_| use_heading) {
            nu[ZHEADING] = heading_innovation(h, z[ZHEADING]);
        }
        if let Some(s) = m.size_px.filter(|_| use_size) {
            nu[ZSIZE] = s - z[ZSIZE];
        }
        let sig = match &prm.noise_by_size {
            Some(law) => {
                let [c, h, s] = law.sigmas(m.size_px.unwrap_or(z[ZSIZE]));
                [c, c, h, s]
            }
            None => [
                prm.pixel_sigma_px,
                prm.pixel_sigma_px,
                prm.heading_sigma_rad,
                prm.size_sigma_px,
            ],
        };
        let pht = c.p * jac.transpose();
        let s_full = jac * pht;
        // NIS of the centre (2 dof), heading and size (1 dof each), and all present parts.
        let mut s_c = s_full.fixed_view::<2, 2>(0, 0).into_owned();
        s_c[(0, 0)] += sig[0] * sig[0];
        s_c[(1, 1)] += sig[1] * sig[1];
        let nu_c = nu.fixed_rows::<2>(0).into_owned();
        let Some(nis_c) = s_c.cholesky().map(|ch| nu_c.dot(&ch.solve(&nu_c))) else {
            return FuseOutcome::Rejected(Rejection::Numerical);
        };
        let nis_1 = |i: usize| nu[i] * nu[i] / (s_full[(i, i)] + sig[i] * sig[i]);
        let mut s_all = s_full;
        for i in 0..NZ {
            s_all[(i, i)] += sig[i] * sig[i];
        }
        let (mut s_mask, mut nu_mask) = (s_all, nu);
        for i in 0..NZ {
            if !present[i] {
                for j in 0..NZ {
                    s_mask[(i, j)] = 0.0;
                    s_mask[(j, i)] = 0.0;
                }
                s_mask[(i, i)] = 1.0;
                nu_mask[i] = 0.0;
            }
        }
        let dof = present.iter().filter(|p| **p).count();
        let camera_nis = s_mask
            .cholesky()
            .map(|ch| (nu_mask.dot(&ch.solve(&nu_mask)), dof));

        let max_run = prm.max_consecutive_rejections;
        let center = PartReport {
            nis: nis_c,
            dof: 2,
            decision: self.gate(
                nis_c,
                prm.center_gate_chi2,
                &mut c.gate_runs[RUN_CENTER],
                max_run,
            ),
        };
        if center.decision == GateDecision::Forced && nis_c > prm.forced_reinit_nis {
            return self.initialize_with(c, t_s, m, InitKind::Forced, model);
        }
        let part = |i: usize, gate: f64, run: &mut u32| {
            let nis = nis_1(i);
            PartReport {
                nis,
                dof: 1,
                decision: self.gate(nis, gate, run, max_run),
            }
        };
        let heading = use_heading.then(|| {
            part(
                ZHEADING,
                prm.heading_gate_chi2,
                &mut c.gate_runs[RUN_HEADING],
            )
        });
        let size = use_size.then(|| part(ZSIZE, prm.size_gate_chi2, &mut c.gate_runs[RUN_SIZE]));
        let report = UpdateReport {
            center: Some(center),
            heading,
            size,
            camera_nis,
            ..Default::default()
        };
        let heading_forced = heading.is_some_and(|h| h.decision == GateDecision::Forced);
        let size_forced = size.is_some_and(|s| s.decision == GateDecision::Forced);
        if heading_forced {
            Self::reset_block(
                &mut c.p,
                &[PSI],
                &[self.params.init.heading_sigma_rad.powi(2)],
            );
        }
        if size_forced {
            let var = (self.params.init.range_sigma_frac * (-c.x[PZ]).abs().max(0.1)).powi(2);
            Self::reset_block(&mut c.p, &[PZ], &[var]);
        }
        let fused = [
            center.fused(),
            center.fused(),
            heading.is_some_and(|h| h.fused()),
            size.is_some_and(|s| s.fused()),
        ];
        if !fused.iter().any(|f| *f) {
            return FuseOutcome::Updated(report);
        }
        // One update with the fused rows; the others get zero rows (no effect on K or P).
        let mut h = jac;
        let (mut pht, mut s) = (pht, s_all);
        let mut r = SMatrix::<f64, NZ, NZ>::identity();
        for i in 0..NZ {
            if fused[i] {
                r[(i, i)] = sig[i] * sig[i];
            } else {
                h.row_mut(i).fill(0.0);
                pht.column_mut(i).fill(0.0);
                s.row_mut(i).fill(0.0);
                s.column_mut(i).fill(0.0);
                s[(i, i)] = 1.0;
                nu[i] = 0.0;
            }
        }
        let result = if heading_forced || size_forced {
            // P was reset above: recompute P H^T and S.
            kalman::joseph_update(&mut c.x, &mut c.p, &h, &nu, &r)
        } else {
            kalman::joseph_update_with(&mut c.x, &mut c.p, &h, &pht, &s, &nu, &r)
        };
        if result.is_err() {
            c.numerical_faults += 1;
            return FuseOutcome::Rejected(Rejection::Numerical);
        }
        self.limit(&mut c.p);
        if center.fused() {
            c.last_fix_s = t_s;
            c.frames_since_init = c.frames_since_init.saturating_add(1);
        }
        FuseOutcome::Updated(report)
    }
}
