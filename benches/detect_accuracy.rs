//! The detectors' accuracy table against the renderer's ground truth, plus the measured
//! pixel-convention offsets of each backend.
//!
//! `cargo bench --bench detect_accuracy -- [FRAMES_PER_CONDITION] [SEED] [BARE_FRAMES] [SWEEP]`
//!
//! `SWEEP` is `wide` (default: tags 15-200+ px from altitudes 0.9-13 m drawn log-uniformly,
//! roll and pitch up to 60 deg, with a table per tag-size class) or `narrow` (altitude
//! 1-10 m, tilt up to 20 deg).

use tagloop::camera::{CameraParams, TargetParams};
use tagloop::detect::accuracy::{self, FrameScore, Stats, SweepSpec};
use tagloop::detect::{self, CornerRefinement, DetectorConfig};
use tagloop::params;

fn main() -> anyhow::Result<()> {
    // `cargo bench --bench detect_accuracy -- FRAMES SEED BARE` (cargo adds `--bench`: skip flags).
    let mut args = std::env::args().skip(1).filter(|a| !a.starts_with("--"));
    let frames: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(250);
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(8);
    let bare_frames: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(1000);
    let wide = match args.next().as_deref() {
        None | Some("wide") => true,
        Some("narrow") => false,
        Some(other) => anyhow::bail!("SWEEP `{other}`: expected `wide` or `narrow`"),
    };
    let camera: CameraParams = params::load_embedded("camera.toml")?;
    let target: TargetParams = params::load_embedded("target.toml")?;
    let base = DetectorConfig::embedded()?;
    let spec = if wide {
        SweepSpec {
            frames_per_condition: frames,
            seed,
            altitude_m: (0.9, 13.0),
            altitude_log_uniform: true,
            max_tilt_rad: 60f64.to_radians(),
            min_size_px: 20.0,
            ..SweepSpec::default()
        }
    } else {
        SweepSpec {
            frames_per_condition: frames,
            seed,
            ..SweepSpec::default()
        }
    };

    // Shipped settings, plus each backend with its offset correction zeroed (what the
    // libraries report raw), to measure the convention offsets.
    let mut names: Vec<String> = vec!["apriltag".into(), "apriltag raw".into()];
    let mut dets = vec![detect::create("apriltag", &base)?, {
        let mut c = base.clone();
        c.apriltag.offset_px = 0.0;
        detect::create("apriltag", &c)?
    }];
    if detect::is_available("opencv") {
        for refine in [
            CornerRefinement::None,
            CornerRefinement::Subpix,
            CornerRefinement::Apriltag,
            CornerRefinement::Edges,
        ] {
            let tag = format!("{refine:?}").to_lowercase();
            let mut c = base.clone();
            c.opencv.corner_refinement = refine;
            names.push(format!("opencv {tag}"));
            dets.push(detect::create("opencv", &c)?);
            if c.opencv.offset_px() != 0.0 {
                // The raw variant only where a correction is configured (else identical).
                c.opencv.offset_apriltag_px = 0.0;
                names.push(format!("opencv {tag} raw"));
                dets.push(detect::create("opencv", &c)?);
            }
        }
    }
    let t0 = std::time::Instant::now();
    let scores = accuracy::run_sweep(&spec, &camera, &target, &mut dets)?;
    eprintln!(
        "{} frames x {} detectors in {:.1} s",
        scores[0].len(),
        dets.len(),
        t0.elapsed().as_secs_f64()
    );
    println!(
        "640x480, altitude {}-{} m{}, |roll|,|pitch| <= {:.0} deg, yaw and robot heading 0-360 deg, tag anywhere in the image; {frames} frames per condition, seed {seed}",
        spec.altitude_m.0,
        spec.altitude_m.1,
        if spec.altitude_log_uniform { " (log-uniform)" } else { "" },
        spec.max_tilt_rad.to_degrees()
    );
    println!(
        "class = tag >= {:.0} px and every corner >= {:.0} px inside the image",
        spec.min_size_px, spec.edge_margin_px
    );
    println!("{}", accuracy::table_header());
    for (name, s) in names.iter().zip(&scores) {
        let class: Vec<&FrameScore> = s.iter().filter(|f| f.in_class).collect();
        println!(
            "{}",
            accuracy::table_row(name, "class, all", &Stats::of(class.iter().copied()))
        );
        for c in &spec.conditions {
            let st = Stats::of(class.iter().copied().filter(|f| f.condition == *c));
            println!(
                "{}",
                accuracy::table_row(name, &format!("class, {}", c.label()), &st)
            );
        }
        let small = Stats::of(s.iter().filter(|f| f.in_view && !f.in_class));
        println!(
            "{}",
            accuracy::table_row(
                name,
                &format!("in view, < {:.0} px", spec.min_size_px),
                &small
            )
        );
        let cut = Stats::of(
            s.iter()
                .filter(|f| !f.in_view && f.truth_size_px.is_finite()),
        );
        println!("{}", accuracy::table_row(name, "not fully in view", &cut));
    }
    // Per tag-size class (fully in view, every condition).
    println!("\nper tag-size class (tag fully in view, all conditions):");
    println!("{}", accuracy::table_header());
    for (name, s) in names.iter().zip(&scores) {
        if name.ends_with("raw") {
            continue;
        }
        for class in accuracy::SIZE_CLASSES_PX {
            let st = Stats::of(accuracy::in_size_class(s, class));
            if st.frames > 0 {
                println!(
                    "{}",
                    accuracy::table_row(name, &accuracy::size_class_label(class), &st)
                );
            }
        }
    }
    // The estimator's noise table (models/estimator.toml, [camera.noise_by_size]): accuracy of
    // the shipped backends by tag size, all conditions pooled. Centre sigma per axis = centre
    // RMS / sqrt(2) (the RMS is of the 2-D error).
    println!("by tag size (class frames; for [camera.noise_by_size]):");
    println!("| detector | size px | frames | centre sigma/axis px | size sigma frac | heading sigma rad |");
    println!("|---|---|---|---|---|---|");
    for (name, s) in names.iter().zip(&scores) {
        if name.ends_with("raw") {
            continue;
        }
        for (lo, hi) in [(30.0, 45.0), (45.0, 75.0), (75.0, 150.0), (150.0, 1e9)] {
            let st = Stats::of(
                s.iter()
                    .filter(|f| f.in_class && f.truth_size_px >= lo && f.truth_size_px < hi),
            );
            println!(
                "| {name} | {lo:.0}-{} | {} | {:.4} | {:.5} | {:.5} |",
                if hi > 1e8 {
                    "".to_string()
                } else {
                    format!("{hi:.0}")
                },
                st.detected,
                st.center_rms_px / std::f64::consts::SQRT_2,
                st.size_rel_rms,
                st.heading_rms_deg.to_radians()
            );
        }
    }
    // Cross-backend agreement after correction: per-frame centre difference vs apriltag.
    for (i, name) in names.iter().enumerate().skip(1) {
        if name.ends_with("raw") {
            continue;
        }
        let (mut n, mut s2, mut max) = (0, 0.0, 0.0f64);
        for (a, b) in scores[0].iter().zip(&scores[i]) {
            if let (true, Some(ca), Some(cb)) =
                (a.in_class, a.corner_mean_err_px, b.corner_mean_err_px)
            {
                let d = (ca[0] - cb[0]).hypot(ca[1] - cb[1]);
                n += 1;
                s2 += d * d;
                max = max.max(d);
            }
        }
        println!(
            "{name} vs apriltag (class frames both detect: {n}): mean-corner offset difference RMS {:.3} px, max {:.3} px",
            (s2 / n.max(1) as f64).sqrt(),
            max
        );
    }
    // Bare ground: the shipped settings of each backend (raw variants differ only by offset).
    let mut shipped: Vec<(String, Box<dyn detect::Detector>)> = names
        .iter()
        .cloned()
        .zip(dets)
        .filter(|(n, _)| !n.ends_with("raw"))
        .collect();
    let mut ds: Vec<Box<dyn detect::Detector>> = Vec::new();
    let mut ns = Vec::new();
    for (n, d) in shipped.drain(..) {
        ns.push(n);
        ds.push(d);
    }
    let t0 = std::time::Instant::now();
    let bare = accuracy::bare_ground_detections(bare_frames, seed + 1, &camera, &target, &mut ds)?;
    eprintln!("bare ground in {:.1} s", t0.elapsed().as_secs_f64());
    for (name, c) in ns.iter().zip(&bare) {
        println!("{name}: {c} detections on {bare_frames} frames of bare ground");
    }
    Ok(())
}
