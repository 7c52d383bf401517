//! Initialisation: the filter's state before the first fix (level, no position, the priors
//! of the bias states), and the (re)initialisation of the relative position and heading from
//! one camera frame (first fix, reacquisition after the target was lost, forced after a run
//! of gross centre errors).

use nalgebra::{SMatrix, SVector};

use super::beard9::ImuInput;
use super::camera_model::{CameraMeasurement, CameraModel};
use super::filter::{Core, Ctx, RUN_CENTER, RUN_HEADING, RUN_SIZE};
use super::layout::Layout;
use super::report::{FuseOutcome, InitKind, Rejection};
use super::state::{nav, PHI, PSI, PX, PY, PZ, THETA, VX, VY, VZ};

impl<const N: usize, L: Layout<N>> Ctx<N, L> {
    pub(super) fn initial_core(&self) -> Core<N> {
        let prm = &self.params;
        let ceil = &prm.covariance.variance_ceiling;
        let (init, _, _) = L::extra_variances(prm);
        let mut p = SMatrix::<f64, N, N>::from_diagonal(&SVector::from(init));
        for i in [PX, PY, PZ, VX, VY, VZ] {
            p[(i, i)] = ceil[i];
        }
        p[(PHI, PHI)] = prm.init.attitude_sigma_rad.powi(2);
        p[(THETA, THETA)] = prm.init.attitude_sigma_rad.powi(2);
        p[(PSI, PSI)] = (std::f64::consts::PI.powi(2)).min(ceil[PSI]);
        Core {
            t_s: f64::NEG_INFINITY,
            x: SVector::zeros(),
            p,
            held: ImuInput::hover(prm.prediction.gravity_mps2),
            held_t_s: f64::NEG_INFINITY,
            initialized: false,
            last_fix_s: f64::NEG_INFINITY,
            frames_since_init: 0,
            gate_runs: [0; 4],
            last_alt: None,
            numerical_faults: 0,
            sf_sum: [0.0; 2],
            sf_window_s: 0.0,
            sf_drag_sum: [0.0; 2],
            sf_drag_known: true,
            sf_pre_fix: false,
            sf_drag_var_sum: nalgebra::Matrix2::zeros(),
        }
    }

    /// (Re)initialises the relative position from a frame: the range along the centre ray
    /// from the pixel size, else from a recent altimeter reading, else (reacquisition) from
    /// the current height estimate; the heading from the image heading.
    /// The frame is of the tag `cam` models (its size; an offset tag's position is moved to
    /// the plate centre with the initialised relative heading).
    pub(super) fn initialize_with(
        &self,
        c: &mut Core<N>,
        t_s: f64,
        m: &CameraMeasurement,
        kind: InitKind,
        cam: &CameraModel,
    ) -> FuseOutcome {
        let prm = &self.params;
        let (phi, theta) = (c.x[PHI], c.x[THETA]);
        let recent_alt = c
            .last_alt
            .filter(|(ta, _)| (t_s - ta).abs() <= prm.init.altimeter_max_age_s);
        let p = if let Some(s) = m.size_px.filter(|_| prm.camera.size_enabled) {
            cam.position_from_size(phi, theta, m.center_px, s)
        } else if let Some((_, r)) = recent_alt {
            let h = r * phi.cos() * theta.cos() - self.plate_height_m;
            cam.position_from_height(phi, theta, m.center_px, h)
        } else if c.initialized {
            cam.position_from_height(phi, theta, m.center_px, -c.x[PZ])
        } else {
            return FuseOutcome::Rejected(Rejection::NoRange);
        };
        let Some(p) = p.filter(|p| p.iter().all(|v| v.is_finite())) else {
            return FuseOutcome::Rejected(Rejection::Geometry);
        };
        c.x[PX] = p.x;
        c.x[PY] = p.y;
        c.x[PZ] = p.z;
        let sp = prm.init.position_sigma_m.powi(2);
        let sz = (prm.init.range_sigma_frac * p.z.abs()).powi(2);
        Self::reset_block(&mut c.p, &[PX, PY, PZ], &[sp, sp, sz]);
        if kind == InitKind::First {
            let sv = prm.init.velocity_sigma_mps.powi(2);
            c.x[VX] = 0.0;
            c.x[VY] = 0.0;
            c.x[VZ] = 0.0;
            Self::reset_block(&mut c.p, &[VX, VY, VZ], &[sv, sv, sv]);
        }
        let sh = prm.init.heading_sigma_rad.powi(2);
        if let Some(h) = m.heading_rad.filter(|_| prm.camera.heading_enabled) {
            if kind == InitKind::First || c.p[(PSI, PSI)] > sh {
                c.x[PSI] = cam.psi_rel_from_heading(&nav(&c.x), h);
                Self::reset_block(&mut c.p, &[PSI], &[sh]);
            }
        }
        if cam.tag_offset_m != [0.0, 0.0] {
            // p was found relative to the tag centre; the state is relative to the plate's.
            let [of, or] = cam.tag_offset_m;
            let (sn, cs) = c.x[PSI].sin_cos();
            c.x[PX] += of * cs + or * sn;
            c.x[PY] += -of * sn + or * cs;
        }
        self.limit(&mut c.p);
        c.initialized = true;
        c.last_fix_s = t_s;
        c.frames_since_init = 1;
        c.gate_runs[RUN_CENTER] = 0;
        c.gate_runs[RUN_HEADING] = 0;
        c.gate_runs[RUN_SIZE] = 0;
        FuseOutcome::Initialized(kind)
    }
}
