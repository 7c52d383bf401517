//! Detector accuracy against the camera renderer's analytic ground truth. The full table comes
//! from `cargo bench --bench detect_accuracy`; this test runs a smaller seeded sweep of the same
//! kind and holds the apriltag backend to the accuracy bounds of its target class.

use tagloop::camera::{CameraParams, TargetParams};
use tagloop::detect::accuracy::{self, FrameScore, Stats, SweepSpec};
use tagloop::detect::{self, Detector, DetectorConfig};

fn models() -> (CameraParams, TargetParams, DetectorConfig) {
    (
        CameraParams::default(),
        TargetParams::default(),
        DetectorConfig::embedded().unwrap(),
    )
}

fn backends(cfg: &DetectorConfig) -> (Vec<&'static str>, Vec<Box<dyn Detector>>) {
    let names: Vec<&'static str> = detect::DETECTORS
        .iter()
        .copied()
        .filter(|n| detect::is_available(n))
        .collect();
    let dets = names
        .iter()
        .map(|n| detect::create(n, cfg).unwrap())
        .collect();
    (names, dets)
}

#[test]
fn apriltag_meets_the_accuracy_bounds_and_backends_agree_within_half_a_pixel() {
    let (camera, target, cfg) = models();
    let (names, mut dets) = backends(&cfg);
    let spec = SweepSpec {
        frames_per_condition: 24,
        seed: 42,
        ..SweepSpec::default()
    };
    let scores = accuracy::run_sweep(&spec, &camera, &target, &mut dets).unwrap();
    println!("{}", accuracy::table_header());
    for (name, s) in names.iter().zip(&scores) {
        let class: Vec<&FrameScore> = s.iter().filter(|f| f.in_class).collect();
        println!(
            "{}",
            accuracy::table_row(name, "class", &Stats::of(class.iter().copied()))
        );
        for c in &spec.conditions {
            let st = Stats::of(class.iter().copied().filter(|f| f.condition == *c));
            println!("{}", accuracy::table_row(name, c.label(), &st));
        }
    }

    let at: Vec<&FrameScore> = scores[0].iter().filter(|f| f.in_class).collect();
    // The sweep must exercise the class under every condition.
    for c in &spec.conditions {
        let n = at.iter().filter(|f| f.condition == *c).count();
        assert!(n >= 5, "only {n} class frames for {}", c.label());
    }
    let s = Stats::of(at.iter().copied());
    // The accuracy bounds for apriltag, tag >= 30 px and fully in view.
    assert_eq!(
        s.detected, s.frames,
        "apriltag detection rate {}",
        s.detection_rate
    );
    assert!(s.center_rms_px <= 0.1, "centre RMS {} px", s.center_rms_px);
    assert!(
        s.size_rel_max <= 0.005,
        "eps_s error up to {}",
        s.size_rel_max
    );
    assert!(
        s.heading_rms_deg <= 0.3,
        "heading RMS {} deg",
        s.heading_rms_deg
    );
    // After the -0.5 px correction no convention shift is left: the mean corner offset over
    // ~100 corners is noise-limited (corner RMS ~0.05 px).
    assert!(
        s.corner_mean_px[0].abs() < 0.03 && s.corner_mean_px[1].abs() < 0.03,
        "residual offset {:?}",
        s.corner_mean_px
    );
    assert_eq!(s.false_positives, 0);

    // The other backend after its correction agrees with apriltag within 0.5 px (one
    // convention for both backends): the mean offset between them
    // vanishes, and per frame the centres differ by less than 0.5 px on at least 95 % of the
    // class frames (opencv's subpix corners scatter ~0.3 px RMS, the rest are its outliers).
    for (name, sc) in names.iter().zip(&scores).skip(1) {
        let (mut both, mut close) = (0, 0);
        for (a, b) in scores[0].iter().zip(sc) {
            if let (true, Some(ca), Some(cb)) = (a.in_class, a.center_err_px, b.center_err_px) {
                both += 1;
                close += usize::from((ca[0] - cb[0]).hypot(ca[1] - cb[1]) < 0.5);
            }
        }
        assert!(
            both * 10 >= s.frames * 9,
            "{name} detects only {both} of {} class frames",
            s.frames
        );
        assert!(
            close * 100 >= both * 95,
            "{name}: only {close} of {both} centres within 0.5 px of apriltag's"
        );
        let st = Stats::of(sc.iter().filter(|f| f.in_class));
        let d = [
            st.corner_mean_px[0] - s.corner_mean_px[0],
            st.corner_mean_px[1] - s.corner_mean_px[1],
        ];
        // Mean over ~100 frames of a ~0.3 px scatter: 0.1 px would show a convention slip.
        assert!(
            d[0].abs() < 0.1 && d[1].abs() < 0.1,
            "{name}: mean corner offset vs apriltag {d:?}"
        );
    }
}

#[test]
fn no_detection_on_bare_ground() {
    let (camera, target, cfg) = models();
    // 1000 frames: random poses over the seeded ground texture, robot out of view;
    // two halves on two threads (own renderer and detectors each, different seeds).
    let halves: Vec<(Vec<&'static str>, Vec<usize>)> = std::thread::scope(|s| {
        let jobs: Vec<_> = [7u64, 8]
            .into_iter()
            .map(|seed| {
                let (camera, target, cfg) = (&camera, &target, &cfg);
                s.spawn(move || {
                    let (names, mut dets) = backends(cfg);
                    let c = accuracy::bare_ground_detections(500, seed, camera, target, &mut dets)
                        .unwrap();
                    (names, c)
                })
            })
            .collect();
        jobs.into_iter().map(|j| j.join().unwrap()).collect()
    });
    let names = &halves[0].0;
    for (i, n) in names.iter().enumerate() {
        let c: usize = halves.iter().map(|h| h.1[i]).sum();
        println!("{n}: {c} detections on 1000 bare-ground frames");
        assert_eq!(c, 0, "{n}: false positives on bare ground");
    }
}
