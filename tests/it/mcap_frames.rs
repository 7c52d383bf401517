//! What `sim --mcap` writes on `/camera/image` is what the sim rendered, byte for byte, in
//! both frame modes:
//!
//! - `detector` (default): each frame is the detector's view: the ROI window's pixels at their
//!   place and 0 elsewhere when the sim rendered only the window, the whole frame when it
//!   rendered one (acquisition, an ROI miss, the reacquisition after a blackout); the full
//!   frames on `/camera/image_full` (one per second of sim time) are the sim's full frames;
//! - `full`: the encoder renders every frame in full from its scene, and each one equals the
//!   frame the sim renders when it renders every frame in full (an observer that wants them,
//!   tee'd with the MCAP writer);
//! - at the default image rate (10 Hz of a 30 Hz camera) `/camera/image` holds every third
//!   of those frames, from the first, while `/camera/detections` keeps every frame.
//!
//! The expected messages are built here from the sim's own pixels with the plain Foxglove
//! encoding, independently of the writer's in-place encoding.
#![cfg(feature = "mcap")]

use foxglove::messages as fg;
use foxglove::Encode;
use std::collections::BTreeMap;
use std::path::Path;
use tagloop::camera::FrameTruth;
use tagloop::detect::Roi;
use tagloop::sim::{DetectorView, Models, Scenario, Sim, SimObserver, SimOptions, SimResult, Tee};
use tagloop::viz::sim::Cadence;
use tagloop::viz::{FrameMode, FrameOptions, McapRun, SimMcap};

const W: u32 = 320;
const H: u32 = 240;

/// Keeps every full frame the sim renders (it wants them, so none is ROI-only).
#[derive(Default)]
struct Frames(Vec<(f64, Vec<u8>)>);
impl SimObserver for Frames {
    fn frame(&mut self, t_s: f64, image: &image::GrayImage, _truth: &FrameTruth) {
        self.0.push((t_s, image.as_raw().clone()));
    }
}

/// Keeps every view the detector was given, without asking for full frames.
#[derive(Default)]
struct Views(Vec<(f64, Option<Roi>, Vec<u8>)>);
impl SimObserver for Views {
    fn wants_frames(&self) -> bool {
        false
    }
    fn detector_view(&mut self, t_s: f64, v: &DetectorView<'_>) {
        self.0.push(match *v {
            DetectorView::Full(img) => (t_s, None, img.as_raw().clone()),
            DetectorView::Window { roi, pixels } => (t_s, Some(roi), pixels.to_vec()),
        });
    }
}

fn scenario() -> Scenario {
    let mut s = Scenario::resolve("circle").unwrap();
    s.duration_s = 2.5;
    s.settle_s = 0.5;
    s.camera.resolution = Some([W, H]);
    s.camera.blackout_s = vec![[1.2, 1.5]];
    s
}

fn run(
    path: &Path,
    frames: FrameOptions,
    other: Option<&mut dyn SimObserver>,
) -> (SimResult, tagloop::viz::McapWritten) {
    let s = scenario();
    let models = Models::for_scenario(&s).unwrap();
    let sim = Sim::new(s, models, SimOptions::default()).unwrap();
    let file = McapRun::create_with(path, false, frames.mode.compression()).unwrap();
    let mut mcap = SimMcap::with_frames(file, frames).unwrap();
    let res = match other {
        Some(o) => sim.run_observed(&mut Tee(o, &mut mcap)).unwrap(),
        None => sim.run_observed(&mut mcap).unwrap(),
    };
    let w = mcap.finish().unwrap();
    assert_eq!(w.overlays, res.metrics.frames);
    (res, w)
}

/// `(log time, message bytes)` of every message on `topic`.
fn images(path: &Path, topic: &str) -> Vec<(u64, Vec<u8>)> {
    let buf = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let s = tagloop::rosbag::read::scan(&buf, "run.mcap", |m| {
        if m.channel.topic == topic {
            assert_eq!(m.channel.schema_name, "foxglove.RawImage");
            out.push((m.log_time_ns, m.data.to_vec()));
        }
    });
    assert!(s.problems.is_empty(), "{:?}", s.problems);
    out
}

/// Log times of the messages on `topic`.
fn stamps(path: &Path, topic: &str) -> Vec<u64> {
    let buf = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let s = tagloop::rosbag::read::scan(&buf, "run.mcap", |m| {
        if m.channel.topic == topic {
            out.push(m.log_time_ns);
        }
    });
    assert!(s.problems.is_empty(), "{:?}", s.problems);
    out
}

/// Every frame on `/camera/image` (and a full frame a second).
fn every_frame() -> FrameOptions {
    FrameOptions {
        image_rate_hz: None,
        ..FrameOptions::default()
    }
}

/// The plain Foxglove encoding of a `W x H` mono8 frame stamped `t_ns`.
fn encoded(t_ns: u64, px: &[u8]) -> Vec<u8> {
    let msg = fg::RawImage {
        timestamp: Some(fg::Timestamp::new(
            (t_ns / 1_000_000_000) as u32,
            (t_ns % 1_000_000_000) as u32,
        )),
        frame_id: "camera".into(),
        width: W,
        height: H,
        encoding: "mono8".into(),
        step: W,
        data: px.to_vec().into(),
    };
    let mut enc = Vec::new();
    msg.encode(&mut enc).unwrap();
    enc
}

/// The full frame with everything outside `roi` set to 0.
fn masked(full: &[u8], roi: Roi) -> Vec<u8> {
    let mut out = vec![0u8; full.len()];
    for y in roi.y..roi.y + roi.height {
        let a = (y * W + roi.x) as usize;
        let b = a + roi.width as usize;
        out[a..b].copy_from_slice(&full[a..b]);
    }
    out
}

/// The channel metadata of every topic.
fn channel_metadata(path: &Path) -> BTreeMap<String, BTreeMap<String, String>> {
    let buf = std::fs::read(path).unwrap();
    let mut out = BTreeMap::new();
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let c = m.unwrap().channel;
        out.insert(c.topic.clone(), c.metadata.clone());
    }
    out
}

#[test]
fn detector_view_frames_are_the_pixels_the_sim_rendered() {
    let dir = tempfile::tempdir().unwrap();
    let (roi_only, full) = (dir.path().join("roi.mcap"), dir.path().join("full.mcap"));
    let mut views = Views::default();
    let mut frames = Frames::default();
    let (a, wa) = run(&roi_only, every_frame(), Some(&mut views));
    // The same run with every frame rendered in full by the sim: the reference pixels; its
    // file at the default image rate.
    let (b, wb) = run(&full, FrameOptions::default(), Some(&mut frames));
    assert_eq!(format!("{:?}", a.log), format!("{:?}", b.log));
    let hit = a.metrics.roi_hit_rate.expect("ROI tracking is on");
    assert!(hit > 0.5, "ROI hit rate {hit}");
    let written = images(&roi_only, "/camera/image");
    assert_eq!(written.len(), views.0.len());
    assert_eq!(frames.0.len(), views.0.len());
    let (mut windows, mut wholes, mut black) = (0, 0, 0);
    for (((t_s, roi, px), (t_ns, msg)), (tf, reference)) in
        views.0.iter().zip(&written).zip(&frames.0)
    {
        assert_eq!((*t_ns, *tf), (tagloop::viz::ns(*t_s), *t_s));
        let want = match roi {
            Some(r) => {
                windows += 1;
                // The window's pixels are the full frame's, bit for bit.
                let rw = r.width as usize;
                for (k, row) in px.chunks_exact(rw).enumerate() {
                    let at = ((r.y as usize + k) * W as usize) + r.x as usize;
                    assert!(row == &reference[at..at + rw], "window row {k} at {t_s} s");
                }
                masked(reference, *r)
            }
            None => {
                wholes += 1;
                assert!(px == reference, "full view at {t_s} s");
                reference.clone()
            }
        };
        assert!(
            *msg == encoded(*t_ns, &want),
            "frame at {t_s} s is not the detector's view"
        );
        black += usize::from(want.iter().all(|&v| v == 0));
    }
    // Window frames while tracking; whole frames to acquire and to reacquire.
    assert!(windows > 40, "{windows} window frames");
    assert!(wholes >= 2, "{wholes} whole frames");
    // The blackout's frames (0.3 s at 30 Hz) are black.
    assert!((8..=10).contains(&black), "{black} black frames");
    // One full frame per second of sim time (t = 0, 1, 2 s): the sim's full frames, rendered
    // by the encoder (a window frame) or handed over (a whole one).
    let fulls = images(&roi_only, tagloop::viz::sim::FULL_FRAME_TOPIC);
    assert_eq!(fulls.len() as u64, wa.full_frames);
    assert_eq!(fulls.len(), 3);
    for (k, (t_ns, msg)) in fulls.iter().enumerate() {
        let (t_s, reference) = frames
            .0
            .iter()
            .find(|(t, _)| tagloop::viz::ns(*t) == *t_ns)
            .expect("a full frame at a frame's time");
        assert!(
            (t_s - k as f64).abs() < 1.0 / 30.0 + 1e-9,
            "full frame {k} at {t_s} s"
        );
        assert!(*msg == encoded(*t_ns, reference), "full frame at {t_s} s");
    }
    // At the default rate: every third frame (10 of 30 Hz), from the first, each the sim's
    // whole frame (its detector's view in that run); the overlay of every frame.
    let mut cadence = Cadence::rate(tagloop::viz::sim::DEFAULT_IMAGE_RATE_HZ);
    let picked: Vec<_> = frames.0.iter().filter(|(t, _)| cadence.due(*t)).collect();
    let sampled = images(&full, "/camera/image");
    assert_eq!(sampled.len(), picked.len());
    assert_eq!(wb.frames as usize, picked.len());
    assert_eq!(picked.len(), frames.0.len().div_ceil(3));
    for ((t_s, px), (t_ns, msg)) in picked.iter().zip(&sampled) {
        assert_eq!(*t_ns, tagloop::viz::ns(*t_s));
        assert!(*msg == encoded(*t_ns, px), "sampled frame at {t_s} s");
    }
    let overlays = stamps(&full, "/camera/detections");
    assert_eq!(overlays.len(), frames.0.len());
    assert_eq!(
        stamps(&full, "/camera/calibration").len(),
        1,
        "once: it never changes"
    );
    let meta = channel_metadata(&roi_only);
    assert!(meta["/camera/image"]["tagloop.view"].starts_with("detector"));
    assert!(meta[tagloop::viz::sim::FULL_FRAME_TOPIC]["tagloop.view"].starts_with("full"));
}

#[test]
fn full_mode_frames_are_the_frames_the_sim_renders() {
    let dir = tempfile::tempdir().unwrap();
    let (roi_only, full) = (dir.path().join("roi.mcap"), dir.path().join("full.mcap"));
    let opts = FrameOptions {
        mode: FrameMode::Full,
        full_every_s: None,
        image_rate_hz: None,
    };
    let mut frames = Frames::default();
    let (a, wa) = run(&roi_only, opts, None);
    let (b, _) = run(&full, opts, Some(&mut frames));
    assert_eq!(wa.full_frames, 0);
    // The sim itself rendered ROI windows in run `a` (the encoder, not the sim, made its
    // full frames), and its log is the same as the full-frame run's.
    let hit = a.metrics.roi_hit_rate.expect("ROI tracking is on");
    assert!(hit > 0.5, "ROI hit rate {hit}");
    assert_eq!(format!("{:?}", a.log), format!("{:?}", b.log));
    let (ia, ib) = (
        images(&roi_only, "/camera/image"),
        images(&full, "/camera/image"),
    );
    assert_eq!(frames.0.len() as u64, b.metrics.frames);
    assert_eq!(ia.len(), frames.0.len());
    assert_eq!(ib.len(), frames.0.len());
    let (mut black, mut lit) = (0, 0);
    for (((t_s, px), (ta, ma)), (tb, mb)) in frames.0.iter().zip(&ia).zip(&ib) {
        let t_ns = tagloop::viz::ns(*t_s);
        assert_eq!((*ta, *tb), (t_ns, t_ns));
        let enc = encoded(t_ns, px);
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
    assert!(images(&roi_only, tagloop::viz::sim::FULL_FRAME_TOPIC).is_empty());
    assert!(channel_metadata(&roi_only)["/camera/image"]["tagloop.view"].starts_with("full"));
}
