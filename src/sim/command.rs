//! The command phase of a step: the controller's input from each loop's configured source
//! (the EKF, the raw detector path of Fig. 18, or the truth), the controller and mixer, and
//! the log row of the step.

use super::*;

/// The raw-measurement path (eqs. 42, 43 and Fig. 18 of the reference): relative position from the
/// latest tag centre and size through the exact camera model, rates by finite differences.
#[derive(Debug, Clone, Default)]
pub(super) struct RawState {
    pub(super) last: Option<(f64, Vector3<f64>, f64)>,
    pub(super) pos: Option<Vector3<f64>>,
    pub(super) vel: Vector3<f64>,
    pub(super) eps: Option<f64>,
    pub(super) eps_rate: f64,
    pub(super) heading: f64,
}

impl Sim {
    /// Raw relative position from one detection: the ray through the centre, rotated to the
    /// vehicle-1 frame with the current attitude estimate, scaled by Fig. 18's height
    /// `f S / eps_s`.
    pub(super) fn update_raw(&mut self, t: f64, d: &Detection) {
        let cam = self.camera.renderer.camera();
        let est = self.fusion.chain.ekf().estimate();
        let (phi, theta) = (est.roll_rad(), est.pitch_rad());
        // Another plate tag's size as the main tag's at the same height (Fig. 18's f S).
        let eps = d.tag.map_or(d.size_px, |tag| {
            d.size_px * self.models.target.tag_size_m / tag.size_m
        });
        if !(eps > 0.0 && eps.is_finite()) {
            return;
        }
        // Fig. 18 gives the camera's height; the ray starts at the camera (mount offset).
        let h = pixels::height_from_size(self.command.fs_pxm(), eps);
        let Some(p) =
            detect::geometry::relative_position_from_camera_height(cam, d.center, phi, theta, h)
        else {
            return;
        };
        let raw = &mut self.fusion.raw;
        // First-order low-pass on the finite differences (20 rad/s) keeps the derivative usable.
        if let Some((t0, p0, e0)) = raw.last {
            let dt = (t - t0).max(1e-3);
            let a = 1.0 - (-20.0 * dt).exp();
            raw.vel += ((p - p0) / dt - raw.vel) * a;
            raw.eps_rate += ((eps - e0) / dt - raw.eps_rate) * a;
        }
        raw.last = Some((t, p, eps));
        raw.pos = Some(p);
        raw.eps = Some(eps);
        raw.heading = d.heading_rad;
    }

    /// The control input from each loop's configured source (EKF, raw detector, truth).
    pub(super) fn control_input(
        &self,
        truth: &nalgebra::SVector<f64, { est_idx::NX }>,
    ) -> (ControlInput, bool) {
        let c = &self.scenario.control;
        let est = self.fusion.chain.ekf().estimate();
        let initialized = self.fusion.chain.ekf().status().initialized;
        let fs = self.command.fs_pxm();
        let ekf = RelativeFix::from_estimate(&est, initialized, fs);
        let pz = truth[est_idx::PZ];
        let from_truth = RelativeFix {
            pos_m: truth.fixed_rows::<3>(est_idx::PX).into_owned(),
            vel_mps: truth.fixed_rows::<3>(est_idx::VX).into_owned(),
            phi_rad: truth[est_idx::PHI],
            theta_rad: truth[est_idx::THETA],
            psi_rel_rad: truth[est_idx::PSI],
            eps_s_px: pixels::size_from_height(fs, -pz),
            eps_s_rate_pxps: pixels::size_rate(fs, pz, truth[est_idx::VZ]),
            have_fix: true,
            no_velocity: false,
        };
        let r = &self.fusion.raw;
        let raw = RelativeFix {
            pos_m: r.pos.unwrap_or_default(),
            vel_mps: r.vel,
            psi_rel_rad: -r.heading,
            eps_s_px: r.eps.unwrap_or(f64::NAN),
            eps_s_rate_pxps: r.eps_rate,
            have_fix: r.pos.is_some(),
            no_velocity: false,
            ..ekf
        };
        let pick = |src: InputSource| match src {
            InputSource::Truth => &from_truth,
            InputSource::Raw => &raw,
            InputSource::Ekf => &ekf,
        };
        let (att, pos, alt, head) = (
            // The raw path has no attitude of its own: the EKF's.
            match c.attitude_source {
                InputSource::Truth => &from_truth,
                _ => &ekf,
            },
            pick(c.position_source),
            pick(c.altitude_source),
            pick(c.heading_source),
        );
        let fix = RelativeFix {
            pos_m: pos.pos_m,
            vel_mps: pos.vel_mps,
            phi_rad: att.phi_rad,
            theta_rad: att.theta_rad,
            psi_rel_rad: head.psi_rel_rad,
            eps_s_px: alt.eps_s_px,
            eps_s_rate_pxps: alt.eps_s_rate_pxps,
            have_fix: pos.have_fix,
            no_velocity: pos.no_velocity,
        };
        let mut inp =
            ControlInput::from_fix(&fix, self.fusion.last_rates, self.target_feedforward());
        // The estimated external acceleration (a gust's force, measured by the accelerometer)
        // is cancelled like a target acceleration: u = m'' - a_ext + PID.
        if c.position_source == InputSource::Ekf {
            let a = self.fusion.chain.ekf().external_accel_v1_mps2();
            inp.cancel_estimated_external_accel(fix.have_fix, a);
        }
        (inp, initialized || c.position_source != InputSource::Ekf)
    }

    /// The controller and mixer at an IMU sample, and the log row.
    pub(super) fn command(&mut self, t: f64, dt: f64) {
        let plate = self.models.target.plate_height_m;
        let truth = chain::sim_truth(&self.plant.quad, &self.plant.robot.state, plate);
        let (inp, ready) = self.control_input(&truth);
        let sp = Setpoint {
            height_m: self.scenario.height_setpoint(t),
            offset_m: [0.0, 0.0],
        };
        let last_fix_s = match self.landing {
            Some(_) => self.fusion.chain.ekf().status().last_fix_s,
            None => None,
        };
        // Before the first fix: level, hover thrust. A landing's supervisor chooses the
        // altitude command.
        let vision = &mut self.command;
        let ((out, cmd, alt), done_s): ((ControlOutput, _, _), _) = threaded::exec_stage(
            &mut self.exec,
            StageJob::Control,
            self.imu_path_done_s,
            || vision.update_landing(t, last_fix_s, ready.then_some(&inp), &sp, dt),
        );
        if let (Some(l), Some(s)) = (&mut self.landing, self.command.landing()) {
            l.note_phase(t, s.phase());
        }
        // The plant flies the command once its computation has finished (at once inline).
        if done_s <= t {
            self.plant_cmd = cmd;
        } else {
            self.cmd_queue.push_back((done_s, cmd));
        }
        if out.held {
            let what = || inp.non_finite_terms().join(", ");
            self.nan.record(metrics::NanCause::ControlInput, t, what);
        }
        let est = self.fusion.chain.ekf().estimate();
        let initialized = self.fusion.chain.ekf().status().initialized;
        let est_x: [f64; 9] = std::array::from_fn(|i| est.x[i]);
        let est_sigma: [f64; 9] = std::array::from_fn(|i| est.sigma(i));
        let errors = self.plant.sensors.imu_errors();
        let nees = if initialized {
            est.full
                .nees(&truth_full(&truth, &errors))
                .unwrap_or(f64::NAN)
        } else {
            f64::NAN
        };
        if nees.is_finite() && t >= self.scenario.settle_s {
            let by_state = est.full.normalized_errors_sq(&truth_full(&truth, &errors));
            let c = &mut self.fusion.consistency;
            c.nees_by_state_sum.resize(c.state_dim, 0.0);
            for (sum, v) in c.nees_by_state_sum.iter_mut().zip(by_state) {
                *sum += v;
            }
            c.nees_by_state_n += 1;
        }
        if let (true, Some(b)) = (initialized, est.imu_bias) {
            self.fusion.consistency.bias.push(BiasRow {
                t_s: t,
                gyro_est_radps: b.gyro_radps.into(),
                gyro_sigma_radps: b.gyro_sigma_radps.into(),
                gyro_true_radps: errors.gyro_bias_radps.into(),
                accel_est_mps2: b.accel_mps2.into(),
                accel_sigma_mps2: b.accel_sigma_mps2.into(),
                accel_true_mps2: errors.accel_bias_mps2.into(),
            });
        }
        if initialized && !est_x.iter().all(|v| v.is_finite()) {
            let what = || metrics::non_finite_states(&est_x);
            self.nan.record(metrics::NanCause::Estimate, t, what);
        }
        let (q, r) = (&self.plant.quad, &self.plant.robot.state);
        let e = q.euler();
        self.log.push(LogRow {
            t_s: t,
            quad_ned_m: q.position_ned().into(),
            quad_euler_rad: [e.x, e.y, e.z],
            robot_ne_m: [r.north_m, r.east_m],
            robot_heading_rad: r.heading_rad,
            truth_x: std::array::from_fn(|i| truth[i]),
            est_x,
            est_sigma,
            est_valid: est.valid,
            est_initialized: initialized,
            nees,
            meas: self.fusion.last_meas,
            meas_truth_center: self.camera.last_truth_center,
            center_nis: self.fusion.last_center_nis,
            control: out,
            pwm: cmd.pwm.into(),
            saturated: cmd.any_saturated(),
            height_setpoint_m: match alt {
                AltitudeCommand::Height(h) => h,
                AltitudeCommand::DescentRate(_) => f64::NAN,
            },
        });
        self.fusion.last_center_nis = f64::NAN;
    }
}
