//! Golden replay of the shipped sample sequence (`datasets/sample`): the per-frame record of
//! `tagloop eval` — the detector's search window and detection, the filter's predicted
//! measurement before the frame, its NIS, and the estimate with 1-sigma at the frame's
//! capture time — compared bit for bit with `tests/golden/replay/*.csv` (a refactor proves
//! itself by unchanged output). The header also carries the FNV-1a hash (see
//! `support::golden`) of every scored IMU-rate sample and the report's figures.
//!
//! Two filters: the shipped default (`models/estimator.toml`) and the reference's `beard9`
//! (`tests/golden/estimator_beard9.toml`, the filter that matches the sample's sensors).
//! `TAGLOOP_BLESS=1 cargo test --test it golden_replay` rewrites them.

use crate::support::golden::{check, csv_line, Fnv};
use std::path::Path;
use tagloop::dataset::eval::{evaluate_observed, EvalObserver, EvalOptions};
use tagloop::dataset::Sequence;
use tagloop::sim::FrameReport;

/// Per-frame values seen by the evaluation's observer.
#[derive(Default)]
struct Frames {
    rows: Vec<(u64, Vec<f64>)>,
}

impl EvalObserver for Frames {
    fn frame(&mut self, t_ns: u64, _image: &image::GrayImage, r: &FrameReport<'_>) {
        let nan = f64::NAN;
        let mut v = Vec::with_capacity(16);
        match r.roi {
            Some(roi) => v.extend([roi.x, roi.y, roi.width, roi.height].map(f64::from)),
            None => v.extend([nan; 4]),
        }
        match r.detection {
            Some(d) => v.extend([d.center[0], d.center[1], d.size_px, d.heading_rad]),
            None => v.extend([nan; 4]),
        }
        v.extend(r.predicted.unwrap_or([nan; 4]));
        v.extend(r.truth_center_px);
        self.rows.push((t_ns, v));
    }
}

fn replay(name: &str, opts: EvalOptions) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/sample");
    let seq = Sequence::open(&root).expect("sample sequence");
    let mut frames = Frames::default();
    let res = evaluate_observed(&seq, &opts, &mut frames).expect("eval");

    let mut all = Fnv::default();
    for s in &res.samples {
        all.f64s(&[s.t_ns as f64]);
        all.f64s(&s.est_x);
        all.f64s(&s.est_sigma);
        all.f64s(&s.truth_x.unwrap_or([f64::NAN; 9]));
        all.f64s(&[s.nees.unwrap_or(f64::NAN)]);
        for b in [s.gyro_bias, s.accel_bias] {
            let (e, t) = b.unwrap_or(([f64::NAN; 3], [f64::NAN; 3]));
            all.f64s(&e);
            all.f64s(&t);
        }
    }
    let r = &res.report;
    let o = |x: Option<f64>| x.unwrap_or(f64::NAN);
    let figures = [
        o(r.detection_rate),
        o(r.pixel_rms_px),
        o(r.pos_rmse_m),
        o(r.pos_rmse_xy_m),
        o(r.pos_rmse_z_m),
        o(r.att_rmse_rad),
        o(r.nees_mean),
        o(r.nees_fraction_inside),
        o(r.nis_camera_mean),
        o(r.nis_altimeter_mean),
        o(r.gyro_bias_10pct_s),
    ];
    let mut out = format!(
        "# tagloop eval golden: datasets/sample, filter {name}\n\
         # frames {} read {} skipped {} detections {} state_dim {} errors {}\n\
         # detection_rate,pixel_rms_px,pos_rmse_m,pos_rmse_xy_m,pos_rmse_z_m,att_rmse_rad,\
         nees_mean,nees_fraction_inside,nis_camera_mean,nis_altimeter_mean,gyro_bias_10pct_s\n\
         # {}\n\
         # samples: {}, hash {:#018x} (FNV-1a 64 over f64 bits, tests/it/support/golden.rs)\n",
        r.frames,
        r.frames_read,
        r.frames_skipped,
        r.detections,
        r.state_dim,
        r.errors.len(),
        csv_line(&figures),
        res.samples.len(),
        all.0
    );
    let mut names = vec![
        "t_ns",
        "roi_x",
        "roi_y",
        "roi_w",
        "roi_h",
        "det_u_px",
        "det_v_px",
        "det_size_px",
        "det_heading_rad",
        "pred_u_px",
        "pred_v_px",
        "pred_heading_rad",
        "pred_size_px",
        "truth_u_px",
        "truth_v_px",
        "center_nis",
        "camera_nis",
        "camera_nis_dim",
    ]
    .into_iter()
    .map(String::from)
    .collect::<Vec<_>>();
    for pre in ["est", "sigma"] {
        names.extend((0..9).map(|i| format!("{pre}_x{i}")));
    }
    out += &names.join(",");
    out.push('\n');
    for (t_ns, v) in &frames.rows {
        let mut row = v.clone();
        let inn = res.innovations.iter().find(|i| i.t_ns == *t_ns);
        row.push(o(inn.and_then(|i| i.center_nis)));
        let (nis, dim) = inn
            .and_then(|i| i.camera_nis)
            .map_or((f64::NAN, f64::NAN), |(n, d)| (n, d as f64));
        row.extend([nis, dim]);
        // The estimate at the last IMU sample at or before the capture (NaN before the fix).
        let s = res.samples.iter().take_while(|s| s.t_ns <= *t_ns).last();
        row.extend(s.map_or([f64::NAN; 9], |s| s.est_x));
        row.extend(s.map_or([f64::NAN; 9], |s| s.est_sigma));
        out += &format!("{t_ns},{}\n", csv_line(&row));
    }
    check(&format!("replay/sample-{name}.csv"), &out);
}

#[test]
fn sample_replay_default_filter() {
    replay("default", EvalOptions::default());
}

#[test]
fn sample_replay_beard9_filter() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/estimator_beard9.toml");
    replay(
        "beard9",
        EvalOptions {
            estimator: Some(tagloop::params::load(&path).expect("golden estimator")),
            ..Default::default()
        },
    );
}
