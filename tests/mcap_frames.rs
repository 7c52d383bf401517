//! `sim --mcap` renders `/camera/image` on its encoder thread from each frame's scene while
//! the sim renders only the ROI. The written frames must be the frames the sim renders: a
//! run whose sim renders every full frame (an observer that wants them, tee'd with the MCAP
//! writer) hands those frames over, and every `/camera/image` message of both files equals
//! the plain Foxglove encoding of the sim's frame, byte for byte (through ROI hits, a
//! blackout and the reacquisition after it).
#![cfg(feature = "mcap")]

use foxglove::messages as fg;
use foxglove::Encode;
use std::path::Path;
use tagloop::camera::FrameTruth;
use tagloop::sim::{Models, Scenario, Sim, SimObserver, SimOptions, SimResult, Tee};
use tagloop::viz::{McapRun, SimMcap};

/// Keeps every full frame the sim renders (it wants them, so none is ROI-only).
#[derive(Default)]
struct Frames(Vec<(f64, Vec<u8>)>);
impl SimObserver for Frames {
    fn frame(&mut self, t_s: f64, image: &image::GrayImage, _truth: &FrameTruth) {
        self.0.push((t_s, image.as_raw().clone()));
    }
}

fn scenario() -> Scenario {
    let mut s = Scenario::resolve("circle").unwrap();
    s.duration_s = 2.5;
    s.settle_s = 0.5;
    s.camera.resolution = Some([320, 240]);
    s.camera.blackout_s = vec![[1.2, 1.5]];
    s
}

fn run(path: &Path, frames: Option<&mut Frames>) -> SimResult {
    let s = scenario();
    let models = Models::for_scenario(&s).unwrap();
    let sim = Sim::new(s, models, SimOptions::default()).unwrap();
    let mut mcap = SimMcap::new(McapRun::create(path, false).unwrap()).unwrap();
    let res = match frames {
        Some(f) => sim.run_observed(&mut Tee(f, &mut mcap)).unwrap(),
        None => sim.run_observed(&mut mcap).unwrap(),
    };
    let w = mcap.finish().unwrap();
    assert_eq!(w.frames, res.metrics.frames);
    res
}

/// `(log time, message bytes)` of every `/camera/image` message.
fn images(path: &Path) -> Vec<(u64, Vec<u8>)> {
    let buf = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let s = tagloop::rosbag::read::scan(&buf, "run.mcap", |m| {
        if m.channel.topic == "/camera/image" {
            assert_eq!(m.channel.schema_name, "foxglove.RawImage");
            out.push((m.log_time_ns, m.data.to_vec()));
        }
    });
    assert!(s.problems.is_empty(), "{:?}", s.problems);
    out
}

#[test]
fn written_frames_are_the_frames_the_sim_renders() {
    let dir = tempfile::tempdir().unwrap();
    let (roi_only, full) = (dir.path().join("roi.mcap"), dir.path().join("full.mcap"));
    let mut frames = Frames::default();
    let a = run(&roi_only, None);
    let b = run(&full, Some(&mut frames));
    // The sim itself rendered ROI windows in run `a` (the encoder, not the sim, made its
    // full frames), and its log is the same as the full-frame run's.
    let hit = a.metrics.roi_hit_rate.expect("ROI tracking is on");
    assert!(hit > 0.5, "ROI hit rate {hit}");
    assert_eq!(format!("{:?}", a.log), format!("{:?}", b.log));
    let (ia, ib) = (images(&roi_only), images(&full));
    assert_eq!(frames.0.len() as u64, b.metrics.frames);
    assert_eq!(ia.len(), frames.0.len());
    assert_eq!(ib.len(), frames.0.len());
    let (mut black, mut lit) = (0, 0);
    for (((t_s, px), (ta, ma)), (tb, mb)) in frames.0.iter().zip(&ia).zip(&ib) {
        let t_ns = tagloop::viz::ns(*t_s);
        assert_eq!((*ta, *tb), (t_ns, t_ns));
        let want = fg::RawImage {
            timestamp: Some(fg::Timestamp::new(
                (t_ns / 1_000_000_000) as u32,
                (t_ns % 1_000_000_000) as u32,
            )),
            frame_id: "camera".into(),
            width: 320,
            height: 240,
            encoding: "mono8".into(),
            step: 320,
            data: px.clone().into(),
        };
        let mut enc = Vec::new();
        want.encode(&mut enc).unwrap();
        assert!(
            *ma == enc,
            "ROI-only run: frame at {t_s} s differs from the sim's"
        );
        assert!(
            *mb == enc,
            "full-frame run: frame at {t_s} s differs from the sim's"
        );
        if px.iter().all(|&v| v == 0) {
            black += 1;
        } else {
            lit += 1;
        }
    }
    // The blackout's frames (0.3 s at 30 Hz) are black, the others are not.
    assert!((8..=10).contains(&black), "{black} black frames");
    assert!(lit > 50, "{lit} rendered frames");
}
