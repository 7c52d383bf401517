//! Altimeter measurement model, eq. (54) generalised to a tilted sonar over the ground, its
//! update in the filter and the entry point [`Ekf::fuse_altimeter`].
//!
//! The ultrasonic range finder looks along body z and reports the range to the surface
//! below. The relative state is referred to the tag plate, whose top is `plate_height_m` above
//! the ground; with the sonar seeing the ground the reading is
//! `y = (-p_z + plate_height_m) / (cos(phi) cos(theta))`,
//! which reduces to eq. (54), `y = -p_z`, for a level quadrotor with the plate at ground
//! level. Pass `plate_height_m = 0` for a sonar that sees the plate itself.
//!
//! **Two surfaces.** A sonar over a ground robot also sees the robot: its beam returns the
//! nearest surface inside its cone, the plate (top at the tag, offset 0) while the plate is
//! under the beam, the ground (offset `plate_height_m`) otherwise. [`coverage`] decides from
//! the predicted beam footprint and its uncertainty; where it cannot, the filter tries both
//! and keeps the one with the smaller NIS inside its gate.

use nalgebra::{SMatrix, SVector};

use super::ekf::{each, Ekf};
use super::filter::{AltimeterUpdate, Core, Ctx, Event, Filter, Plate, RUN_ALT};
use super::kalman;
use super::layout::Layout;
use super::report::{FuseOutcome, GateDecision, PartReport, Rejection, Source, UpdateReport};
use super::state::{embed, nav, State, NX, PHI, PSI, PX, PY, PZ, THETA};

/// The surface a sonar reading comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    /// The ground.
    Ground,
    /// The robot's top plate.
    Plate,
}

/// Which surface the beam sees at state `x`: `Some(Plate)` if the plate is under the beam even
/// with the footprint's edge moved out by `margin_m` (its uncertainty), `Some(Ground)` if it is
/// clear of the plate by more than `margin_m`, `None` if ambiguous. The beam axis meets the
/// plate plane at `p + t r` (`r = R_b^v1 e_3` the body z axis in vehicle-1, `t = -p_z / r_z`);
/// the plate is under the beam when the cone's footprint (radius `t tan(half_angle)`) touches
/// the square ([`crate::sensors::beam_margin_m`], shared with the simulated sonar).
pub fn coverage(x: &State, plate: &Plate, half_angle_rad: f64, margin_m: f64) -> Option<Surface> {
    let (sp, cp) = x[PHI].sin_cos();
    let (st, ct) = x[THETA].sin_cos();
    let r = [st * cp, -sp, ct * cp];
    if r[2] < 0.1 || x[PZ] >= 0.0 {
        return Some(Surface::Ground);
    }
    let t = -x[PZ] / r[2];
    let hit = [x[PX] + t * r[0], x[PY] + t * r[1]];
    // Hit point in the tag's axes: fwd = (cos psi_rel, -sin psi_rel), right = (sin, cos).
    let (s, c) = x[PSI].sin_cos();
    let local = [hit[0] * c - hit[1] * s, hit[0] * s + hit[1] * c];
    let m = crate::sensors::beam_margin_m(local, plate.size_m, t * half_angle_rad.tan());
    if m + margin_m < 0.0 {
        Some(Surface::Plate)
    } else if m - margin_m > 0.0 {
        Some(Surface::Ground)
    } else {
        None
    }
}

/// Predicted range, m; `None` if the quadrotor is inverted or on edge (`c_phi c_theta` below
/// 0.1, beyond ~84 deg of tilt, where a sonar return is meaningless).
pub fn predict(x: &State, plate_height_m: f64) -> Option<f64> {
    let c = x[PHI].cos() * x[THETA].cos();
    if c < 0.1 {
        return None;
    }
    Some((-x[PZ] + plate_height_m) / c)
}

/// Analytic `C_alt = dy/dx` (the corrected eq. (58) for the tilted model): `dy/dp_z =
/// -1/(c_phi c_theta)`, `dy/dphi = y tan(phi)`, `dy/dtheta = y tan(theta)`.
pub fn jacobian(x: &State, plate_height_m: f64) -> Option<SMatrix<f64, 1, NX>> {
    let y = predict(x, plate_height_m)?;
    let c = x[PHI].cos() * x[THETA].cos();
    let mut h = SMatrix::<f64, 1, NX>::zeros();
    h[PZ] = -1.0 / c;
    h[PHI] = y * x[PHI].tan();
    h[THETA] = y * x[THETA].tan();
    Some(h)
}

impl Ekf {
    /// See [`Filter::fuse_altimeter`].
    pub fn fuse_altimeter(&mut self, t_capture_s: f64, range_m: f64) -> FuseOutcome {
        each!(self, f => f.fuse_altimeter(t_capture_s, range_m))
    }
}

impl<const N: usize, L: Layout<N>> Filter<N, L> {
    /// Altimeter range (m) sampled at `t_capture_s`: eq. (54) for a tilted sonar over the
    /// ground (see the module docs). Before the first camera fix the reading is
    /// only kept for the initial height (`NoFix`).
    pub fn fuse_altimeter(&mut self, t_capture_s: f64, range_m: f64) -> FuseOutcome {
        let out = self.fuse_altimeter_inner(t_capture_s, range_m);
        self.count(Source::Altimeter, &out);
        out
    }

    fn fuse_altimeter_inner(&mut self, t_s: f64, range_m: f64) -> FuseOutcome {
        let a = &self.ctx.params.altimeter;
        if !t_s.is_finite() || !range_m.is_finite() {
            return FuseOutcome::Rejected(Rejection::NonFinite);
        }
        if !a.enabled {
            return FuseOutcome::Rejected(Rejection::Disabled);
        }
        if range_m < a.min_range_m || range_m > a.max_range_m {
            return FuseOutcome::Rejected(Rejection::OutOfRange);
        }
        if let Err(r) = self.check_time(t_s, self.last_alt_s) {
            return FuseOutcome::Rejected(r);
        }
        self.last_alt_s = Some(t_s);
        self.insert(t_s, Event::Altimeter(range_m))
    }
}

impl<const N: usize, L: Layout<N>> Ctx<N, L> {
    /// The surfaces the sonar may see at the state `x` (see the module docs), and whether
    /// the first is certain from the geometry (the beam footprint, with its uncertainty, is
    /// wholly on or wholly off the plate). With the plate echo on, the other surface is
    /// always the second candidate: a reading that fails the expected surface's gate but fits
    /// the other one is taken as the other (a plate that does not echo, or a recording whose
    /// sonar sees only the ground).
    fn surfaces(&self, c: &Core<N>) -> ([Option<Surface>; 2], bool) {
        let a = &self.params.altimeter;
        let Some(plate) = self.plate.filter(|_| a.plate_echo) else {
            return ([Some(Surface::Ground), None], true);
        };
        let p = &c.p;
        let h = (-c.x[PZ]).max(0.0);
        // Uncertainty of the beam's hit point: position and tilt (a tilt error delta moves it
        // by h delta).
        let sigma = (p[(PX, PX)].max(p[(PY, PY)]) + h * h * p[(PHI, PHI)].max(p[(THETA, THETA)]))
            .max(0.0)
            .sqrt();
        match coverage(
            &nav(&c.x),
            &plate,
            a.beam_half_angle_deg.to_radians(),
            a.footprint_sigmas * sigma,
        ) {
            Some(Surface::Plate) => ([Some(Surface::Plate), Some(Surface::Ground)], true),
            Some(Surface::Ground) => ([Some(Surface::Ground), Some(Surface::Plate)], true),
            None => ([Some(Surface::Plate), Some(Surface::Ground)], false),
        }
    }
}

impl<const N: usize, L: Layout<N>> AltimeterUpdate<N> for Ctx<N, L> {
    fn fuse_altimeter(&self, c: &mut Core<N>, t_s: f64, range_m: f64) -> FuseOutcome {
        c.last_alt = Some((t_s, range_m));
        if !c.initialized {
            return FuseOutcome::Rejected(Rejection::NoFix);
        }
        let a = &self.params.altimeter;
        let r = SMatrix::<f64, 1, 1>::new(a.sigma_m * a.sigma_m);
        let x9 = nav(&c.x);
        // Each candidate surface: its innovation, Jacobian and NIS. Where the geometry is
        // certain the expected surface wins unless only the other one is inside its gate;
        // where it is ambiguous the smallest NIS inside its gate wins. With no candidate in
        // its gate, the expected (certain) or smallest-NIS (ambiguous) one goes to the gate,
        // which rejects or re-admits it.
        let (candidates, certain) = self.surfaces(c);
        let mut best: Option<(f64, SVector<f64, 1>, SMatrix<f64, 1, N>)> = None;
        let mut best_in_gate = false;
        for surface in candidates.into_iter().flatten() {
            let offset = match surface {
                Surface::Ground => self.plate_height_m,
                Surface::Plate => 0.0,
            };
            let (Some(y), Some(h9)) = (predict(&x9, offset), jacobian(&x9, offset)) else {
                return FuseOutcome::Rejected(Rejection::Geometry);
            };
            let h: SMatrix<f64, 1, N> = embed(&h9);
            let nu = SVector::<f64, 1>::new(range_m - y);
            let s = (h * c.p * h.transpose())[(0, 0)] + r[(0, 0)];
            if s.is_nan() || s <= 0.0 {
                return FuseOutcome::Rejected(Rejection::Numerical);
            }
            let nis = nu[0] * nu[0] / s;
            let in_gate = nis <= a.gate_chi2;
            let better = match &best {
                None => true,
                Some((b, _, _)) => {
                    (in_gate && !best_in_gate) || (!certain && in_gate == best_in_gate && nis < *b)
                }
            };
            if better {
                best = Some((nis, nu, h));
                best_in_gate = in_gate;
            }
        }
        let Some((nis, nu, h)) = best else {
            return FuseOutcome::Rejected(Rejection::Geometry);
        };
        let decision = self.gate(
            nis,
            a.gate_chi2,
            &mut c.gate_runs[RUN_ALT],
            a.max_consecutive_rejections,
        );
        let report = UpdateReport {
            altimeter: Some(PartReport {
                nis,
                dof: 1,
                decision,
            }),
            ..Default::default()
        };
        match decision {
            GateDecision::Gated => return FuseOutcome::Updated(report),
            GateDecision::Forced => {
                let var = (self.params.init.range_sigma_frac * (-c.x[PZ]).abs().max(0.1)).powi(2);
                Self::reset_block(&mut c.p, &[PZ], &[var]);
            }
            GateDecision::Accepted => {}
        }
        if kalman::joseph_update(&mut c.x, &mut c.p, &h, &nu, &r).is_err() {
            c.numerical_faults += 1;
            return FuseOutcome::Rejected(Rejection::Numerical);
        }
        self.limit(&mut c.p);
        FuseOutcome::Updated(report)
    }
}
