//! The camera measurement model of a tag off the plate centre (`CameraModel::with_tag`)
//! against the renderer's analytic truth of that tag, over attitudes, relative headings and
//! offsets; and a centred tag of the main size through `with_tag` is the plain model.

use nalgebra::Vector3;
use tagloop::camera::{CameraParams, PlateTag, QuadPose, Renderer, TargetParams, TargetPose};
use tagloop::chain;
use tagloop::estimate::{CameraModel, CameraModelForm};

fn target_with(extra: PlateTag) -> TargetParams {
    TargetParams {
        extra_tags: vec![extra],
        ..TargetParams::default()
    }
}

#[test]
fn offset_tag_prediction_matches_the_renderer() {
    let mut cam: CameraParams = CameraParams::default();
    // Mount tilt and offset and lens distortion, so nothing cancels by symmetry.
    cam.mount.tilt_deg = [2.0, -3.0, 1.0];
    cam.distortion.k1 = -0.05;
    // 0.1 m tags: cells of 0.0125 m = main cell / 4, on the grid at these offsets.
    for offset in [[0.2, -0.15], [-0.1875, 0.125], [0.0, 0.2375]] {
        let tag = PlateTag {
            id: 7,
            size_m: 0.1,
            offset_m: offset,
        };
        let r = Renderer::new(&cam, &target_with(tag), 1).unwrap();
        let model = CameraModel::new(r.camera(), 0.4, CameraModelForm::Exact)
            .with_tag(tag.size_m, tag.offset_m);
        let mut worst = [0.0f64; 3];
        for (i, (h, yaw, roll, pitch, heading)) in [
            (2.0, 0.3, 0.0, 0.0, 0.0),
            (1.5, -1.2, 0.05, -0.08, 0.7),
            (0.9, 2.8, -0.1, 0.04, -2.0),
            (2.7, 0.0, 0.12, 0.1, 3.0),
        ]
        .into_iter()
        .enumerate()
        {
            let q = QuadPose::at(
                Vector3::new(0.05 * i as f64, -0.04, -(0.3 + h)),
                [roll, pitch, yaw],
            );
            let tp = TargetPose::at(0.01, 0.02, heading);
            let x = chain::relative_truth(
                q.position_ned_m,
                Vector3::zeros(),
                q.euler_rad,
                Vector3::new(tp.north_m, tp.east_m, -0.3),
                0.0,
                tp.heading_rad,
            );
            let tt = r.tag_truths(&q, &tp)[1].truth;
            let z = model.predict(&x).expect("in front of the camera");
            let du = (z[0] - tt.center[0]).hypot(z[1] - tt.center[1]);
            let dh = tagloop::frames::wrap_angle(z[2] - tt.heading_rad).abs();
            let ds = (z[3] - tt.size_px).abs();
            worst = [worst[0].max(du), worst[1].max(dh), worst[2].max(ds)];
            // The offset matters: the plate-centre model is tens of pixels away.
            let centred = CameraModel::new(r.camera(), 0.1, CameraModelForm::Exact)
                .predict(&x)
                .unwrap();
            assert!((centred[0] - tt.center[0]).hypot(centred[1] - tt.center[1]) > 5.0);
        }
        // Both are the same exact projection (f64): agreement to rounding, far below the
        // detectors' ~0.1 px noise.
        assert!(
            worst[0] < 1e-6,
            "offset {offset:?}: centre off by {} px",
            worst[0]
        );
        assert!(
            worst[1] < 1e-8,
            "offset {offset:?}: heading off by {} rad",
            worst[1]
        );
        assert!(
            worst[2] < 1e-6,
            "offset {offset:?}: size off by {} px",
            worst[2]
        );
    }
}

#[test]
fn centred_tag_is_the_plain_model_bit_for_bit() {
    let cam: CameraParams = CameraParams::default();
    let r = Renderer::new(&cam, &TargetParams::default(), 1).unwrap();
    for form in [CameraModelForm::Exact, CameraModelForm::SmallAngle] {
        let plain = CameraModel::new(r.camera(), 0.4, form);
        let tagged = plain.with_tag(0.4, [0.0, 0.0]);
        let mut x = tagloop::estimate::State::zeros();
        x[tagloop::estimate::PX] = 0.2;
        x[tagloop::estimate::PY] = -0.1;
        x[tagloop::estimate::PZ] = -1.7;
        x[tagloop::estimate::PHI] = 0.03;
        x[tagloop::estimate::PSI] = 0.4;
        let (a, ja) = plain.predict_with_jacobian(&x, 1e-4, 1e-5).unwrap();
        let (b, jb) = tagged.predict_with_jacobian(&x, 1e-4, 1e-5).unwrap();
        assert_eq!(a, b);
        assert_eq!(ja, jb);
        // The main tag's truth agrees with the plain model too.
        let q = QuadPose::at(Vector3::new(0.2, -0.1, -2.0), [0.03, 0.0, 0.4]);
        let tp = TargetPose::at(0.0, 0.0, 0.0);
        let xt = chain::relative_truth(
            q.position_ned_m,
            Vector3::zeros(),
            q.euler_rad,
            Vector3::new(0.0, 0.0, -0.3),
            0.0,
            0.0,
        );
        if form == CameraModelForm::Exact {
            let z = plain.predict(&xt).unwrap();
            let t = r.truth(&q, &tp);
            assert!((z[0] - t.center[0]).hypot(z[1] - t.center[1]) < 1e-6);
        }
    }
}
