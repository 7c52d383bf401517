//! What a run writes: the CSV log, PNG plots, the camera GIF and a short summary.

use super::{LogRow, SimResult};
use crate::camera::FrameTruth;
use crate::detect::Detection;
use crate::estimate as est_idx;
use crate::plot::{self, Band, Panel, Series, COLORS};
use crate::stats::Sorted;
use image::{imageops, GrayImage, Rgb, RgbImage};
use std::path::{Path, PathBuf};

/// Draws the detection (green quad, red centre) and the truth centre (blue cross) on a
/// half-size copy of the frame for the GIF.
pub fn overlay(img: &GrayImage, det: Option<&Detection>, truth: &FrameTruth, t_s: f64) -> RgbImage {
    overlay_tags(img, det, &[], truth, t_s)
}

/// [`overlay`] with the plate's other detected tags (`others`) outlined in grey, so that the
/// tracked (green) tag shows which one is active when the plate carries several.
pub(crate) fn overlay_tags(
    img: &GrayImage,
    det: Option<&Detection>,
    others: &[Detection],
    truth: &FrameTruth,
    _t_s: f64,
) -> RgbImage {
    let scale = if img.width() > 400 { 0.5 } else { 1.0 };
    let small = if scale < 1.0 {
        imageops::resize(
            img,
            img.width() / 2,
            img.height() / 2,
            imageops::FilterType::Triangle,
        )
    } else {
        img.clone()
    };
    let mut rgb = plot::to_rgb(&small);
    let s = |p: [f64; 2]| crate::pixels::rescale_px(p, scale);
    for d in others {
        let grey = Rgb([150, 150, 150]);
        for i in 0..4 {
            plot::draw_line(&mut rgb, s(d.corners[i]), s(d.corners[(i + 1) % 4]), grey);
        }
    }
    if let Some(d) = det {
        let green = Rgb([0, 220, 0]);
        for i in 0..4 {
            plot::draw_line(&mut rgb, s(d.corners[i]), s(d.corners[(i + 1) % 4]), green);
        }
        // Heading: centre to the middle of the top edge.
        let c = s(d.center);
        let (sh, ch) = d.heading_rad.sin_cos();
        let len = d.size_px * scale * 0.5;
        plot::draw_line(
            &mut rgb,
            c,
            [c[0] + len * sh, c[1] - len * ch],
            Rgb([255, 200, 0]),
        );
        let red = Rgb([230, 0, 0]);
        plot::draw_line(&mut rgb, [c[0] - 3.0, c[1]], [c[0] + 3.0, c[1]], red);
        plot::draw_line(&mut rgb, [c[0], c[1] - 3.0], [c[0], c[1] + 3.0], red);
    }
    if truth.center.iter().all(|v| v.is_finite()) {
        let c = s(truth.center);
        let blue = Rgb([40, 80, 255]);
        plot::draw_line(
            &mut rgb,
            [c[0] - 3.0, c[1] - 3.0],
            [c[0] + 3.0, c[1] + 3.0],
            blue,
        );
        plot::draw_line(
            &mut rgb,
            [c[0] - 3.0, c[1] + 3.0],
            [c[0] + 3.0, c[1] - 3.0],
            blue,
        );
    }
    rgb
}

/// The CSV log's columns, in order.
pub fn csv_header() -> Vec<String> {
    let mut h: Vec<String> = [
        "t_s",
        "quad_n_m",
        "quad_e_m",
        "quad_d_m",
        "phi_rad",
        "theta_rad",
        "psi_rad",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    h.extend(["robot_n_m", "robot_e_m", "robot_heading_rad"].map(String::from));
    let names = [
        "px_m",
        "py_m",
        "pz_m",
        "vx_mps",
        "vy_mps",
        "vz_mps",
        "phi_rad",
        "theta_rad",
        "psi_rel_rad",
    ];
    for pre in ["truth", "est", "sigma"] {
        h.extend(names.iter().map(|n| format!("{pre}_{n}")));
    }
    h.extend(
        [
            "est_valid",
            "nees",
            "meas_u_px",
            "meas_v_px",
            "meas_size_px",
            "meas_heading_rad",
            "truth_u_px",
            "truth_v_px",
            "center_nis",
            "thrust_n",
            "tau_phi_nm",
            "tau_theta_nm",
            "tau_psi_nm",
            "u_x",
            "u_y",
            "u_z",
            "phi_c_rad",
            "theta_c_rad",
            "pwm_front",
            "pwm_right",
            "pwm_back",
            "pwm_left",
            "saturated",
            "height_setpoint_m",
        ]
        .map(String::from),
    );
    h
}

fn csv_row(r: &LogRow) -> Vec<String> {
    let mut v: Vec<f64> = vec![r.t_s];
    v.extend(r.quad_ned_m);
    v.extend(r.quad_euler_rad);
    v.extend(r.robot_ne_m);
    v.push(r.robot_heading_rad);
    v.extend(r.truth_x);
    v.extend(r.est_x);
    v.extend(r.est_sigma);
    v.push(f64::from(u8::from(r.est_valid)));
    v.push(r.nees);
    v.extend(r.meas);
    v.extend(r.meas_truth_center);
    v.push(r.center_nis);
    v.extend(r.control.wrench);
    v.extend(r.control.u_xyz);
    v.push(r.control.phi_c_rad);
    v.push(r.control.theta_c_rad);
    v.extend(r.pwm);
    v.push(f64::from(u8::from(r.saturated)));
    v.push(r.height_setpoint_m);
    v.iter().map(|x| format!("{x}")).collect()
}

/// Writes the log as CSV (one row per control update).
pub fn write_csv(path: &Path, log: &[LogRow]) -> anyhow::Result<()> {
    let mut w =
        csv::Writer::from_path(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    w.write_record(csv_header())?;
    for r in log {
        w.write_record(csv_row(r))?;
    }
    w.flush()?;
    Ok(())
}

fn series<'a>(
    name: &'a str,
    log: &[LogRow],
    color: usize,
    f: impl Fn(&LogRow) -> f64,
) -> Series<'a> {
    Series {
        name,
        points: log.iter().map(|r| (r.t_s, f(r))).collect(),
        color: COLORS[color % COLORS.len()],
    }
}

/// Writes the run's figures into `dir`; returns their paths.
pub fn write_plots(dir: &Path, res: &SimResult) -> anyhow::Result<Vec<PathBuf>> {
    let log = &res.log;
    let name = &res.scenario.name;
    let mut out = Vec::new();

    let p = dir.join("tracks.png");
    plot::xy(
        &p,
        &format!("{name}: top view (north up, east right)"),
        "east [m]",
        "north [m]",
        &[
            Series {
                name: "robot (tag)",
                points: log
                    .iter()
                    .map(|r| (r.robot_ne_m[1], r.robot_ne_m[0]))
                    .collect(),
                color: COLORS[1],
            },
            Series {
                name: "quadrotor",
                points: log
                    .iter()
                    .map(|r| (r.quad_ned_m[1], r.quad_ned_m[0]))
                    .collect(),
                color: COLORS[0],
            },
        ],
    )?;
    out.push(p);

    let p = dir.join("tracking_error.png");
    plot::panels(
        &p,
        &format!("{name}: relative position (quadrotor - tag, vehicle-1 frame)"),
        "t [s]",
        &[
            Panel {
                y_label: "horizontal [m]",
                series: vec![series("|p_xy| truth", log, 0, |r| {
                    r.truth_x[est_idx::PX].hypot(r.truth_x[est_idx::PY])
                })],
                bands: vec![],
            },
            Panel {
                y_label: "height error [m]",
                series: vec![series("-p_z - h_d", log, 2, |r| {
                    -r.truth_x[est_idx::PZ] - r.height_setpoint_m
                })],
                bands: vec![],
            },
        ],
    )?;
    out.push(p);

    let labels = [
        "p_x [m]",
        "p_y [m]",
        "p_z [m]",
        "phi [rad]",
        "theta [rad]",
        "psi_rel [rad]",
    ];
    let idx = [0usize, 1, 2, 6, 7, 8];
    let panels: Vec<Panel> = idx
        .iter()
        .zip(labels)
        .map(|(&i, lab)| Panel {
            y_label: lab,
            series: vec![
                series("truth", log, 1, move |r| r.truth_x[i]),
                series("estimate", log, 0, move |r| {
                    if r.est_initialized {
                        r.est_x[i]
                    } else {
                        f64::NAN
                    }
                }),
            ],
            bands: vec![Band {
                points: log
                    .iter()
                    .filter(|r| r.est_initialized && r.est_sigma[i].is_finite())
                    .map(|r| {
                        (
                            r.t_s,
                            r.est_x[i] - 3.0 * r.est_sigma[i],
                            r.est_x[i] + 3.0 * r.est_sigma[i],
                        )
                    })
                    .collect(),
                color: COLORS[0],
            }],
        })
        .collect();
    let p = dir.join("estimate.png");
    plot::panels(
        &p,
        &format!("{name}: EKF estimate vs truth (band: +-3 sigma)"),
        "t [s]",
        &panels,
    )?;
    out.push(p);

    let p = dir.join("pixels.png");
    plot::panels(
        &p,
        &format!("{name}: camera measurements"),
        "t [s]",
        &[
            Panel {
                y_label: "detected - true centre [px]",
                series: vec![
                    series("u", log, 0, |r| r.meas[0] - r.meas_truth_center[0]),
                    series("v", log, 1, |r| r.meas[1] - r.meas_truth_center[1]),
                ],
                bands: vec![],
            },
            Panel {
                y_label: "centre NIS (2 dof)",
                series: vec![Series {
                    name: "NIS",
                    points: log
                        .iter()
                        .filter(|r| r.center_nis.is_finite())
                        .map(|r| (r.t_s, r.center_nis))
                        .collect(),
                    color: COLORS[3],
                }],
                bands: vec![],
            },
        ],
    )?;
    out.push(p);

    let p = dir.join("motors.png");
    plot::panels(
        &p,
        &format!("{name}: motor commands"),
        "t [s]",
        &[
            Panel {
                y_label: "PWM",
                series: vec![
                    series("front", log, 0, |r| r.pwm[0]),
                    series("right", log, 1, |r| r.pwm[1]),
                    series("back", log, 2, |r| r.pwm[2]),
                    series("left", log, 3, |r| r.pwm[3]),
                ],
                bands: vec![],
            },
            Panel {
                y_label: "commanded angle [rad]",
                series: vec![
                    series("phi_c", log, 0, |r| r.control.phi_c_rad),
                    series("theta_c", log, 1, |r| r.control.theta_c_rad),
                ],
                bands: vec![],
            },
        ],
    )?;
    out.push(p);
    let p = dir.join("nees.png");
    let bounds = res.metrics.nees_bounds;
    let nees: Vec<(f64, f64)> = log
        .iter()
        .filter(|r| r.nees.is_finite())
        .map(|r| (r.t_s, r.nees))
        .collect();
    write_consistency_plot(
        &p,
        &format!("{name}: NEES ({} states), one run", res.metrics.state_dim),
        &nees,
        bounds,
        &res.consistency.bias,
    )?;
    out.push(p);
    if let (Some(l), Some(m)) = (&res.landing, &res.metrics.landing) {
        let p = dir.join("descent.png");
        super::landing::write_descent_plot(&p, name, log, l.phases())?;
        out.push(p);
        let p = dir.join("touchdown.png");
        super::landing::write_touchdown_plot(
            &p,
            &format!("{name}: touchdown on the plate (robot frame)"),
            &l.plate(),
            res.scenario
                .landing
                .map_or(0.0, |s| s.gear.feet_half_span_m),
            &[m],
        )?;
        out.push(p);
    }
    Ok(out)
}

/// A few lines for a person.
pub fn summary(res: &SimResult) -> String {
    let m = &res.metrics;
    let mut s = format!(
        "scenario {} (seed {}): {:.1} s simulated in {:.1} s wall ({:.1}x real time)\n",
        m.scenario, m.seed, m.duration_s, m.wall_s, m.real_time_factor
    );
    s += &format!(
        "  camera: {} frames, {} detections ({:.1}%)\n",
        m.frames,
        m.detections,
        100.0 * m.detection_rate
    );
    s += &format!(
        "  tracking: RMS {:.3} m, max {:.3} m, last {:.0} s RMS {:.3} m; altitude RMS {:.3} m; heading RMS {:.2} deg\n",
        m.tracking_rms_m,
        m.tracking_max_m,
        res.scenario.tail_s.unwrap_or(5.0),
        m.tracking_tail_rms_m,
        m.altitude_rms_m,
        m.heading_rms_rad.to_degrees()
    );
    s += &format!(
        "  estimate: position RMS {:.3} m ({:.3} horizontal, {:.3} vertical), roll/pitch RMS {:.2} deg, mean NEES {:.1} ({} states)\n",
        m.est_pos_rms_m,
        m.est_pos_rms_xy_m,
        m.est_pos_rms_z_m,
        m.est_att_rms_rad.to_degrees(),
        m.nees_mean,
        m.state_dim
    );
    s += &format!(
        "  saturation {:.2}% of control updates, NaN events {}\n",
        100.0 * m.saturation_fraction,
        m.nan
    );
    if let (Some(t), Some(cause)) = (m.nan_causes.nan_first_t_s, &m.nan_causes.nan_first_cause) {
        let c = &m.nan_causes;
        s += &format!(
            "  NaN: {} IMU, {} truth, {} controller input, {} estimator; first at t = {t:.3} s: \
             {cause}\n",
            c.nan_imu, c.nan_truth, c.nan_control_input, c.nan_estimate
        );
    }
    if let Some(l) = &m.landing {
        s += &super::landing::summary_line(l);
    }
    let p50 = |v: &[f64]| Sorted::finite(v.iter().copied()).percentile(0.5);
    if let Some(d) = p50(&res.detect_us) {
        s += &format!(
            "  time per frame: render p50 {:.0} us, detect p50 {d:.0} us\n",
            p50(&res.render_us).unwrap_or(f64::NAN),
        );
    }
    s
}

/// NEES against time with its two-sided 95 % chi-square bounds (values clipped at 5x the upper
/// bound so the bounds stay readable), and, for a bias-aware filter, the gyro and accelerometer
/// bias estimates (+-3 sigma) against the true biases.
pub fn write_consistency_plot(
    path: &Path,
    title: &str,
    nees: &[(f64, f64)],
    bounds: [f64; 2],
    bias: &[super::BiasRow],
) -> anyhow::Result<()> {
    let (t0, t1) = (
        nees.first().map_or(0.0, |p| p.0),
        nees.last().map_or(1.0, |p| p.0),
    );
    let clip = if bounds[1].is_finite() {
        5.0 * bounds[1]
    } else {
        f64::INFINITY
    };
    let mut panels = vec![Panel {
        y_label: "NEES",
        series: vec![
            Series {
                name: "NEES",
                points: nees.iter().map(|&(t, v)| (t, v.min(clip))).collect(),
                color: COLORS[0],
            },
            Series {
                name: "95 % lower bound",
                points: vec![(t0, bounds[0]), (t1, bounds[0])],
                color: COLORS[1],
            },
            Series {
                name: "95 % upper bound",
                points: vec![(t0, bounds[1]), (t1, bounds[1])],
                color: COLORS[1],
            },
        ],
        bands: vec![],
    }];
    let labels_g = ["b_gx [rad/s]", "b_gy [rad/s]", "b_gz [rad/s]"];
    let labels_a = ["b_ax [m/s^2]", "b_ay [m/s^2]", "b_az [m/s^2]"];
    if !bias.is_empty() {
        for (k, label) in labels_g.iter().enumerate() {
            panels.push(Panel {
                y_label: label,
                series: vec![
                    Series {
                        name: "true",
                        points: bias.iter().map(|b| (b.t_s, b.gyro_true_radps[k])).collect(),
                        color: COLORS[1],
                    },
                    Series {
                        name: "estimate",
                        points: bias.iter().map(|b| (b.t_s, b.gyro_est_radps[k])).collect(),
                        color: COLORS[0],
                    },
                ],
                bands: vec![Band {
                    points: bias
                        .iter()
                        .map(|b| {
                            let (m, s) = (b.gyro_est_radps[k], 3.0 * b.gyro_sigma_radps[k]);
                            (b.t_s, m - s, m + s)
                        })
                        .collect(),
                    color: COLORS[0],
                }],
            });
        }
        panels.push(Panel {
            y_label: labels_a[2],
            series: vec![
                Series {
                    name: "true",
                    points: bias.iter().map(|b| (b.t_s, b.accel_true_mps2[2])).collect(),
                    color: COLORS[1],
                },
                Series {
                    name: "estimate",
                    points: bias.iter().map(|b| (b.t_s, b.accel_est_mps2[2])).collect(),
                    color: COLORS[0],
                },
            ],
            bands: vec![Band {
                points: bias
                    .iter()
                    .map(|b| {
                        let (m, s) = (b.accel_est_mps2[2], 3.0 * b.accel_sigma_mps2[2]);
                        (b.t_s, m - s, m + s)
                    })
                    .collect(),
                color: COLORS[0],
            }],
        });
        let _ = (labels_a[0], labels_a[1]);
    }
    plot::panels(path, title, "t [s]", &panels)?;
    Ok(())
}
