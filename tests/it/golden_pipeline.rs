//! Golden run of the pipeline's own stages (render source -> detect -> estimate -> control),
//! called in order on one thread: the detection, the estimate and the PWM command of every
//! frame, bit for bit against `tests/golden/pipeline/circle-roi.csv` (the stage objects the
//! pipeline shares with the sim must not change what it computes).
//! `TAGLOOP_BLESS=1 cargo test --test it golden_pipeline` rewrites it.

use crate::support::golden::{check, csv_line};
use tagloop::pipeline::stages::{build_render_stages, StagesConfig};

#[test]
fn circle_with_roi_frame_by_frame() {
    let cfg = StagesConfig {
        scenario: "circle".into(),
        roi: true,
        ..Default::default()
    };
    let mut s = build_render_stages(&cfg).expect("stages");
    let mut out = String::from(
        "# tagloop pipeline golden: scenario circle, apriltag, ROI on, 30 Hz, 45 frames\n\
         seq,t_s,roi_x,roi_y,roi_w,roi_h,det_u_px,det_v_px,det_size_px,det_heading_rad,\
         fused,initialized,est_px_m,est_py_m,est_pz_m,est_psi_rel_rad,pwm_front,pwm_right,\
         pwm_back,pwm_left,saturated,held\n",
    );
    let nan = f64::NAN;
    let b = |x: bool| f64::from(u8::from(x));
    for seq in 0..45 {
        let frame = s.source.frame(seq).expect("frame");
        let (det, roi) = s.detect.detect(&frame.image).expect("detect");
        let detected = tagloop::pipeline::stages::DetectedFrame {
            t_s: frame.t_s,
            detection: det,
            companions: Vec::new(),
            imu: frame.imu.clone(),
            feedforward: frame.feedforward,
            truth: frame.truth,
            roi,
        };
        drop(frame);
        let e = s.estimate.estimate(&detected).expect("estimate");
        let c = s.control.control(&e);
        let mut v = vec![e.t_s];
        match roi {
            Some(r) => v.extend([r.x, r.y, r.width, r.height].map(f64::from)),
            None => v.extend([nan; 4]),
        }
        match &detected.detection {
            Some(d) => v.extend([d.center[0], d.center[1], d.size_px, d.heading_rad]),
            None => v.extend([nan; 4]),
        }
        v.extend([b(e.fused), b(e.initialized)]);
        v.extend(e.estimate.position_m().iter());
        v.push(e.estimate.psi_rel_rad());
        v.extend(c.pwm);
        v.extend([b(c.saturated), b(c.held)]);
        out += &format!("{seq},{}\n", csv_line(&v));
    }
    check("pipeline/circle-roi.csv", &out);
}
