//! Golden closed-loop logs of every embedded scenario (`models/scenarios/*.toml`), so that a
//! refactor proves itself bit for bit.
//!
//! Each scenario runs with its own detector (AprilTag, shortened to keep the debug-profile
//! test cheap) and with the `truth` detector (no rendering, the scenario's full duration, so
//! its events — set-point step, blackout, gusts — are covered), plus one OpenCV run when that
//! backend is built. The golden `tests/golden/sim/<scenario>-<detector>.csv` holds the FNV-1a
//! hash (see `support::golden`) of every value of every log row, the run's counters and its
//! consistency record, and one row per simulated second with the running hash up to that
//! row, so a mismatch names the second in which the runs part.
//!
//! Every run flies the reference's drag-free airframe (`models/airframe-reference.toml`).
//!
//! `TAGLOOP_BLESS=1 cargo test --test it golden_scenarios` rewrites them.

use crate::support::golden::{check, csv_line, reference_airframe, reference_estimator, Fnv};
use tagloop::sim::{self, LogRow, Scenario, SimOptions, SimResult, EMBEDDED_SCENARIOS};

/// Every value of a log row, in `output::csv_header`'s order plus the flags the CSV leaves out.
fn row_values(r: &LogRow) -> Vec<f64> {
    let b = |x: bool| f64::from(u8::from(x));
    let mut v = vec![r.t_s];
    v.extend(r.quad_ned_m);
    v.extend(r.quad_euler_rad);
    v.extend(r.robot_ne_m);
    v.push(r.robot_heading_rad);
    v.extend(r.truth_x);
    v.extend(r.est_x);
    v.extend(r.est_sigma);
    v.push(b(r.est_valid));
    v.push(b(r.est_initialized));
    v.push(r.nees);
    v.extend(r.meas);
    v.extend(r.meas_truth_center);
    v.push(r.center_nis);
    v.extend(r.control.wrench);
    v.extend(r.control.u_xyz);
    v.push(r.control.phi_c_rad);
    v.push(r.control.theta_c_rad);
    v.push(b(r.control.held));
    v.extend(r.pwm);
    v.push(b(r.saturated));
    v.push(r.height_setpoint_m);
    v
}

/// The golden text of one run.
fn golden_text(label: &str, res: &SimResult) -> String {
    let m = &res.metrics;
    let mut out = format!(
        "# tagloop closed-loop golden: {label}, duration {:?} s, seed {}\n\
         # hashes: FNV-1a 64 over the f64 bit patterns (tests/it/support/golden.rs)\n",
        res.scenario.duration_s, res.scenario.seed
    );
    out += &format!(
        "# counters: frames {} detections {} nan {} roi_hit_rate {:?} state_dim {}\n",
        m.frames, m.detections, m.nan, m.roi_hit_rate, res.consistency.state_dim
    );
    let mut rej = String::new();
    for (s, r, n) in &res.rejections {
        rej += &format!(" {s}/{r}={n}");
    }
    out += &format!("# rejections:{rej}\n");
    let c = &res.consistency;
    let mut h = Fnv::default();
    h.f64s(&c.nis_camera);
    h.f64s(&c.altimeter.nis);
    for b in &c.bias {
        h.f64s(&[b.t_s]);
        for v in [
            b.gyro_est_radps,
            b.gyro_sigma_radps,
            b.gyro_true_radps,
            b.accel_est_mps2,
            b.accel_sigma_mps2,
            b.accel_true_mps2,
        ] {
            h.f64s(&v);
        }
    }
    out += &format!(
        "# consistency: {} camera NIS, {} altimeter NIS, {} bias rows, hash {:#018x}\n",
        c.nis_camera.len(),
        c.altimeter.nis.len(),
        c.bias.len(),
        h.0
    );
    let mut log = Fnv::default();
    let mut sampled = String::new();
    let mut next_t = 0.0;
    for (i, r) in res.log.iter().enumerate() {
        log.f64s(&row_values(r));
        if r.t_s >= next_t - 1e-9 || i + 1 == res.log.len() {
            next_t += 1.0;
            let mut v = vec![r.t_s];
            v.extend(r.quad_ned_m);
            v.extend(&r.est_x[..3]);
            v.extend(r.meas);
            v.extend(r.pwm);
            sampled += &format!("{i},{:#018x},{}\n", log.0, csv_line(&v));
        }
    }
    out += &format!("# log: {} rows, hash {:#018x}\n", res.log.len(), log.0);
    out += "row,hash_to_row,t_s,quad_n_m,quad_e_m,quad_d_m,est_px_m,est_py_m,est_pz_m,\
            meas_u_px,meas_v_px,meas_size_px,meas_heading_rad,pwm_front,pwm_right,pwm_back,\
            pwm_left\n";
    out + &sampled
}

fn scenario(name: &str, detector: Option<&str>, duration_s: Option<f64>) -> Scenario {
    let mut s = Scenario::resolve(name).expect("embedded scenario");
    s.models.airframe = Some(reference_airframe());
    s.models.estimator = Some(reference_estimator());
    if let Some(d) = detector {
        s.detector.name = d.parse().expect("detector name");
    }
    if let Some(d) = duration_s {
        s.duration_s = d;
        s.settle_s = s.settle_s.min(d / 2.0);
    }
    s
}

fn golden(name: &str, detector: Option<&str>, duration_s: Option<f64>) {
    let s = scenario(name, detector, duration_s);
    let label = format!("scenario {name}, detector {}", s.detector.name);
    let file = format!("sim/{name}-{}.csv", s.detector.name);
    let res = sim::run(s, SimOptions::default()).expect("sim");
    check(&file, &golden_text(&label, &res));
}

/// Simulated seconds of each AprilTag run (the debug profile renders and detects at a few
/// times real time; 4 s covers acquisition, the first fix and the ROI tracking).
const APRILTAG_S: f64 = 4.0;

#[test]
fn every_scenario_with_its_detector() {
    for (name, _) in EMBEDDED_SCENARIOS {
        golden(name, None, Some(APRILTAG_S));
    }
}

#[test]
fn every_scenario_with_the_truth_detector_full_length() {
    for (name, _) in EMBEDDED_SCENARIOS {
        golden(name, Some("truth"), None);
    }
}

#[cfg(feature = "opencv")]
#[test]
fn circle_with_opencv() {
    golden("circle", Some("opencv"), Some(APRILTAG_S));
}
