//! The last metre across stages: a scripted slow descent (truth pose, constant 0.25 m/s down
//! from 1.8 m to 0.15 m above the landing pad of `models/target-landing.toml`) through the
//! real chain: render -> `Tracker::with_plate` (AprilTag, ROI from the filter for the active
//! tag) -> `chain::fuse_detections` (both tags as one measurement set) -> `Ekf`. The tracker
//! hands over from the big tag to the nested one once, the estimate does not jump at the
//! switch frame, the filter is never re-initialised, and detections continue to 0.15 m.

use nalgebra::Vector3;
use tagloop::camera::{CameraParams, QuadPose, Renderer, TargetParams, TargetPose};
use tagloop::chain;
use tagloop::detect::{self, DetectorConfig, GrayView, TagSwitch, Tracker};
use tagloop::estimate::{Ekf, EstimatorParams, PX, PZ};
use tagloop::params;

const PLATE_M: f64 = 0.3;
const H0_M: f64 = 1.8;
const H_END_M: f64 = 0.15;
const VZ_MPS: f64 = 0.25;
const IMU_HZ: f64 = 200.0;
const CAM_HZ: f64 = 30.0;

#[test]
fn descent_switches_tags_without_a_jump() {
    let target: TargetParams = params::load_embedded("target-landing.toml").unwrap();
    let cam: CameraParams = CameraParams::default();
    let r = Renderer::new(&cam, &target, 3).unwrap();
    let camera = *r.camera();
    let est_params = EstimatorParams::load_default().unwrap();
    let g = est_params.prediction.gravity_mps2;
    let mut ekf = Ekf::new(&est_params, &camera, target.tag_size_m, PLATE_M)
        .unwrap()
        .with_plate(target.plate_size_m)
        .unwrap();
    let det = detect::create("apriltag", &DetectorConfig::embedded().unwrap()).unwrap();
    let mut tracker =
        Tracker::new(det, target.tag_id, true).with_plate(&target.tags(), TagSwitch::LANDING);
    assert_eq!(
        tracker.active_tag().unwrap().id,
        target.tag_id,
        "starts on the big tag"
    );

    let (yaw, heading) = (0.3, 0.0);
    let (n0, e0) = (0.02, -0.015);
    let t_end = (H0_M - H_END_M) / VZ_MPS;
    let truth_at = |t: f64| {
        let h = H0_M - VZ_MPS * t;
        let q = QuadPose::level(n0, e0, PLATE_M + h, yaw)
            .moving(Vector3::new(0.0, 0.0, VZ_MPS), [0.0; 3]);
        let rel = chain::relative_truth(
            q.position_ned_m,
            q.velocity_ned_mps,
            q.euler_rad,
            Vector3::new(0.0, 0.0, -PLATE_M),
            0.0,
            heading,
        );
        (q, rel, h)
    };
    let robot = TargetPose::at(0.0, 0.0, heading);
    let mut img = r.new_image();
    let (mut frames, mut found_frames, mut with_both) = (0u32, 0u32, 0u32);
    let mut last_found_h = f64::NAN;
    let mut prev: Option<Vector3<f64>> = None;
    let mut switch_checked = false;
    let mut active = tracker.active_tag().unwrap().id;
    let n_imu = (t_end * IMU_HZ).floor() as usize;
    let every = (IMU_HZ / CAM_HZ).round() as usize;
    for k in 0..=n_imu {
        let t = k as f64 / IMU_HZ;
        ekf.predict_imu(t, Vector3::zeros(), Vector3::new(0.0, 0.0, -g), None)
            .unwrap();
        if k % every != 0 {
            continue;
        }
        let (q, rel, h) = truth_at(t);
        frames += 1;
        let roi = tracker.plate_roi(|tag| {
            let tag = tag.expect("the pad tracker asks for plate tags only");
            ekf.predicted_roi_for(&chain::tag_geometry(tag))
        });
        r.render_into(&q, &robot, frames as u64, &mut img).unwrap();
        let before = ekf.estimate();
        let Some(d) = tracker.track(&GrayView::from_gray(&img), roi).unwrap() else {
            continue;
        };
        found_frames += 1;
        last_found_h = h;
        with_both += u32::from(!tracker.companions().is_empty());
        assert!(d.tag.is_some(), "a plate tracker names the tag");
        chain::fuse_detections(&mut ekf, t, &d, tracker.companions());
        let after = ekf.estimate();
        let p_true = Vector3::new(rel[PX], rel[PX + 1], rel[PZ]);
        if d.id != active {
            // The switch frame: the update moves the estimate by no more than its prior
            // uncertainty allows (4 sigma of the largest position eigenvalue, plus the
            // truth's motion since the last frame, which the prediction already holds).
            let pp = before.p.fixed_view::<3, 3>(PX, PX).into_owned();
            let sigma = pp.symmetric_eigenvalues().max().sqrt();
            let jump = (after.position_m() - before.position_m()).norm();
            println!(
                "switch at h {h:.3} m: {} -> {}, estimate moved {:.4} m (4 sigma {:.4} m)",
                active,
                d.id,
                jump,
                4.0 * sigma
            );
            assert!(
                jump < 4.0 * sigma,
                "jump {jump} m vs 4 sigma {} m",
                4.0 * sigma
            );
            // And the estimate stays on the truth across it: the error after the switch
            // frame is within the same bound of the error before it.
            if let Some(e_prev) = prev {
                let e_now = after.position_m() - p_true;
                assert!(
                    (e_now - e_prev).norm() < 4.0 * sigma + VZ_MPS / CAM_HZ,
                    "error moved from {e_prev:?} to {e_now:?}"
                );
            }
            active = d.id;
            switch_checked = true;
        }
        prev = Some(after.position_m() - p_true);
    }
    let st = ekf.status();
    println!(
        "frames {frames}, detected {found_frames}, with both tags {with_both}, switches {}, last detection at {last_found_h:.3} m, counters {:?}",
        tracker.tag_switches(),
        st.counters
    );
    assert!(switch_checked, "the tracker switched to the small tag");
    assert_eq!(tracker.tag_switches(), 1, "one hand-over, no chatter");
    assert_eq!(tracker.active_tag().unwrap().id, target.extra_tags[0].id);
    assert_eq!(st.counters.initializations, 1, "initialised once");
    assert_eq!(st.counters.reacquisitions, 0, "never re-initialised");
    assert_eq!(st.counters.forced_readmissions, 0, "never forced");
    assert!(
        with_both > 10,
        "both tags fused together on {with_both} frames"
    );
    // Detections continue to the bottom: every frame but a few (<= 2 %) and the last.
    assert!(
        found_frames as f64 >= 0.98 * frames as f64,
        "{found_frames} of {frames}"
    );
    assert!(
        last_found_h < H_END_M + VZ_MPS / CAM_HZ + 1e-9,
        "last at {last_found_h}"
    );
    // At the bottom the estimate is on the truth: the small tag at 0.15 m is ~144 px, so
    // its centre (~0.3 px noise) pins the horizontal position to < 1 mm and its size (~1 px)
    // the height to ~1 mm; 1 cm / 2 cm leave room for the filter's lag in a 0.25 m/s descent.
    let e = prev.unwrap();
    assert!(e.x.hypot(e.y) < 0.01, "horizontal error {e:?}");
    assert!(e.z.abs() < 0.02, "vertical error {e:?}");
}

fn hover_low(target: &str, height_m: f64) -> tagloop::sim::Sim {
    use tagloop::sim::{Models, Scenario, Sim, SimOptions};
    let mut s = Scenario::resolve("hover").unwrap();
    s.duration_s = 3.0;
    s.settle_s = 1.0;
    s.quad.start_ned_m = [0.03, -0.02, -(0.3 + height_m)];
    s.quad.height_m = height_m;
    s.models.target = Some(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(target));
    let models = Models::for_scenario(&s).unwrap();
    Sim::new(s, models, SimOptions::default()).unwrap()
}

/// The sim's render -> track -> fuse path with the landing pad: hovering 0.7 m above the
/// plate (big tag ~216 px, above the 200 px hand-over), the sim tracks the nested tag (its
/// ROI holds only the nested tag, so most frames fuse it alone with its own size), sees
/// both, never re-initialises, and the estimate stays on the truth.
#[test]
fn sim_tracks_the_nested_tag_on_the_landing_pad() {
    let mut sim = hover_low("models/target-landing.toml", 0.7);
    while !sim.finished() {
        sim.step().unwrap();
    }
    let tr = sim.tracker();
    assert_eq!(tr.active_tag().map(|t| t.id), Some(1), "on the nested tag");
    assert_eq!(tr.tag_switches(), 1, "one hand-over");
    assert_eq!(tr.stats().ids_seen, vec![1, 48], "both tags seen");
    let st = sim.ekf().status();
    assert_eq!(st.counters.initializations, 1);
    assert_eq!(st.counters.reacquisitions, 0);
    let r = sim.run().unwrap();
    let m = &r.metrics;
    println!(
        "frames {} detections {} est_pos_rms {:.4} m roi_hit {:?}",
        m.frames, m.detections, m.est_pos_rms_m, m.roi_hit_rate
    );
    assert!(
        m.detection_rate > 0.95,
        "detection rate {}",
        m.detection_rate
    );
    // Measured 1.3 cm: the filter's settling after initialisation dominates this short run
    // (3 s, 1 s settle; the nested tag's centre noise is ~0.3 px = 0.6 mm at 0.7 m); a tag
    // fused with the wrong size would put the height off by a factor 7, metres.
    assert!(m.est_pos_rms_m < 0.02, "estimate rms {} m", m.est_pos_rms_m);
}
