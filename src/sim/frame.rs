//! One camera frame's render and track, and the worker thread that runs it while the sim
//! integrates the frame's latency window.
//!
//! Consumes the frame's poses, index and predicted ROI ([`FrameInput`]) and the tracker with
//! the buffers it reads ([`Vision`]); produces the detection with the render and detect
//! wall times ([`FrameOutput`]). [`render_and_detect`] is the one implementation: the sim
//! calls it inline, and [`FrameWorker`] calls it on its own thread.
//!
//! Why the overlap is exact: a frame captured at `t` is fused at `t + latency` at the
//! earliest, and between the two nothing of the sim reads the tracker or the frame buffers
//! (the truth, the IMU prediction, the altimeter, the controller and the log depend on the
//! plant and the filter only; the frame's truth centre, which the log does read, is
//! projected on the sim thread at capture). The render consumes no random numbers (the
//! sensor noise is a hash of the frame index and the pixel). So the sim hands the tracker
//! to the worker at capture, integrates on, and takes it back (with the detection) when the
//! frame arrives or the next frame is captured, whichever is first; every value the run
//! computes is the same, in the same order.

use super::threaded::{self, StageExec, StageJob};
use super::{DetectorView, NoObserver, SimError, SimObserver};
use crate::camera::{FrameTruth, QuadPose, Renderer, TargetPose};
use crate::detect::{self, Detection, GrayView, Tracker, WindowOutcome};
use crossbeam_channel::{Receiver, Sender};
use image::GrayImage;
use std::sync::Arc;
use std::time::Instant;

/// The tracker and the frame buffers it reads: on the sim thread between frames, on the
/// worker while a frame is in flight.
pub(super) struct Vision {
    pub tracker: Tracker,
    /// The whole frame (rendered when nothing narrower will do).
    pub image: GrayImage,
    /// The ROI's pixels when only the ROI is rendered.
    pub window: Vec<u8>,
}

/// What one frame's render and track needs besides the [`Vision`] (plain values).
#[derive(Debug, Clone, Copy)]
pub(super) struct FrameInput {
    /// Capture time, s.
    pub t_s: f64,
    pub quad: QuadPose,
    pub target: TargetPose,
    /// Selects the frame's noise field.
    pub frame_index: u64,
    pub blackout: bool,
    /// The tracker's predicted search window.
    pub roi: Option<detect::Roi>,
    /// The frame goes into the GIF (with the detection drawn on it).
    pub gif: bool,
    /// Render the whole frame even when the ROI would do (an observer or the GIF wants it).
    pub whole: bool,
}

/// What [`render_and_detect`] made of a frame.
#[derive(Debug, Clone)]
pub(super) struct FrameOutput {
    pub truth: FrameTruth,
    pub found: Option<Detection>,
    /// Wall time of the frame's renders (window and any full-frame fallback), us.
    pub render_us: f64,
    /// Wall time of its detector calls, us.
    pub detect_us: f64,
}

/// Renders the frame into `image`, or a black one during a blackout (the tag's truth either
/// way); returns the truth and the wall time, us.
fn render_full(
    renderer: &Renderer,
    image: &mut GrayImage,
    f: &FrameInput,
) -> Result<(FrameTruth, f64), SimError> {
    let (qp, tp) = (&f.quad, &f.target);
    let t0 = Instant::now();
    let truth = if f.blackout {
        if !qp.is_finite() || !tp.is_finite() {
            return Err(crate::camera::RenderError::NonFinitePose.into());
        }
        image.fill(0);
        renderer.truth(qp, tp)
    } else {
        renderer.render_into(qp, tp, f.frame_index, image)?
    };
    Ok((truth, t0.elapsed().as_secs_f64() * 1e6))
}

/// The tracker's view of the frame `f`. With an ROI and nobody asking for the whole frame,
/// only the ROI is rendered (bit-identical to the same pixels of the full frame) and
/// searched; the full frame is rendered when that search misses, for the tracker's
/// full-frame fallback. The detector calls go through `exec` ([`threaded::exec_stage`],
/// ready at `*detect_done_s`, which they advance).
pub(super) fn render_and_detect(
    renderer: &Renderer,
    v: &mut Vision,
    f: &FrameInput,
    exec: &mut Option<Box<dyn StageExec>>,
    detect_done_s: &mut f64,
    obs: &mut dyn SimObserver,
) -> Result<FrameOutput, SimError> {
    let t = f.t_s;
    let full_size = (renderer.width(), renderer.height());
    let window = f
        .roi
        .and_then(|r| r.clamp(full_size.0, full_size.1))
        .filter(|_| !f.whole);
    let Some(win) = window else {
        let (truth, render_us) = render_full(renderer, &mut v.image, f)?;
        obs.frame(t, &v.image, &truth);
        obs.detector_view(t, &DetectorView::Full(&v.image));
        let t0 = Instant::now();
        let (tracker, image) = (&mut v.tracker, &v.image);
        let (found, done_s) = threaded::exec_stage(
            exec,
            StageJob::Detect { capture_s: t },
            *detect_done_s,
            || tracker.track(&GrayView::from_gray(image), f.roi),
        );
        *detect_done_s = done_s;
        let found = found?;
        let detect_us = t0.elapsed().as_secs_f64() * 1e6;
        return Ok(FrameOutput {
            truth,
            found,
            render_us,
            detect_us,
        });
    };
    let t0 = Instant::now();
    v.window.resize(win.width as usize * win.height as usize, 0);
    let truth = if f.blackout {
        v.window.fill(0);
        renderer.truth(&f.quad, &f.target)
    } else {
        let w = crate::camera::Window {
            x: win.x,
            y: win.y,
            width: win.width,
            height: win.height,
        };
        renderer.render_window_into(&f.quad, &f.target, f.frame_index, w, &mut v.window)?
    };
    let mut render_us = t0.elapsed().as_secs_f64() * 1e6;
    let t0 = Instant::now();
    let view = GrayView::new(&v.window, win.width, win.height, win.width)?;
    let window_view = detect::WindowView::new(view, win, full_size)?;
    let tracker = &mut v.tracker;
    let (outcome, done_s) = threaded::exec_stage(
        exec,
        StageJob::Detect { capture_s: t },
        *detect_done_s,
        || tracker.track_window(&window_view),
    );
    *detect_done_s = done_s;
    let outcome = outcome?;
    let mut detect_us = t0.elapsed().as_secs_f64() * 1e6;
    let found = match outcome {
        WindowOutcome::Done(found) => {
            let pixels = &v.window;
            obs.detector_view(t, &DetectorView::Window { roi: win, pixels });
            found
        }
        WindowOutcome::NeedFullFrame => {
            render_us += render_full(renderer, &mut v.image, f)?.1;
            obs.detector_view(t, &DetectorView::Full(&v.image));
            let t1 = Instant::now();
            let (tracker, image) = (&mut v.tracker, &v.image);
            let (found, done_s) = threaded::exec_stage(
                exec,
                StageJob::Detect { capture_s: t },
                *detect_done_s,
                || tracker.track_fallback(&GrayView::from_gray(image)),
            );
            *detect_done_s = done_s;
            let found = found?;
            detect_us += t1.elapsed().as_secs_f64() * 1e6;
            found
        }
    };
    Ok(FrameOutput {
        truth,
        found,
        render_us,
        detect_us,
    })
}

/// A frame handed to the worker, or handed back.
type Job = (Box<Vision>, FrameInput);
type Done = (Box<Vision>, Result<FrameOutput, SimError>);

/// A thread that runs [`render_and_detect`] on one frame at a time, inline (no stage
/// executor, no observer), while the sim thread integrates on. The hand-offs are moves
/// through one-slot channels: nothing is allocated per frame.
pub(super) struct FrameWorker {
    jobs: Option<Sender<Job>>,
    done: Receiver<Done>,
    /// A frame the worker could not take, run on the sim thread instead.
    ran_here: Option<Done>,
    renderer: Arc<Renderer>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// Frames submitted.
    pub frames: u64,
}

impl FrameWorker {
    /// Starts the worker; `None` when no thread can be started (the sim then runs serially).
    pub fn start(renderer: Arc<Renderer>) -> Option<Self> {
        let (jobs, job_rx) = crossbeam_channel::bounded::<Job>(1);
        let (done_tx, done) = crossbeam_channel::bounded::<Done>(1);
        let r = Arc::clone(&renderer);
        let thread = std::thread::Builder::new()
            .name("tagloop-frame".into())
            .spawn(move || {
                let (mut exec, mut done_s) = (None, 0.0);
                for (mut v, f) in job_rx.iter() {
                    let out =
                        render_and_detect(&r, &mut v, &f, &mut exec, &mut done_s, &mut NoObserver);
                    if done_tx.send((v, out)).is_err() {
                        break;
                    }
                }
            })
            .ok()?;
        Some(Self {
            jobs: Some(jobs),
            done,
            ran_here: None,
            renderer,
            thread: Some(thread),
            frames: 0,
        })
    }

    /// Hands the frame to the worker (or, if it is gone, runs it here); its result is
    /// [`FrameWorker::join`]'s.
    pub fn submit(&mut self, vision: Box<Vision>, f: FrameInput) {
        self.frames += 1;
        let Some(Err(e)) = self.jobs.as_ref().map(|j| j.send((vision, f))) else {
            return;
        };
        let (mut v, f) = e.into_inner();
        let (mut exec, mut done_s) = (None, 0.0);
        let out = render_and_detect(
            &self.renderer,
            &mut v,
            &f,
            &mut exec,
            &mut done_s,
            &mut NoObserver,
        );
        self.ran_here = Some((v, out));
    }

    /// Waits for the submitted frame. A panic on the worker is resumed here, as if the frame
    /// had been run on this thread.
    pub fn join(&mut self) -> Done {
        if let Some(d) = self.ran_here.take() {
            return d;
        }
        if let Ok(d) = self.done.recv() {
            return d;
        }
        self.jobs = None;
        if let Some(Err(panic)) = self.thread.take().map(|t| t.join()) {
            std::panic::resume_unwind(panic);
        }
        unreachable!("the frame worker exits only when its job channel closes or it panics")
    }
}

impl Drop for FrameWorker {
    fn drop(&mut self) {
        // Closing the job channel ends the worker's loop.
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Models, NoObserver, Scenario, Sim, SimObserver, SimOptions, SimResult};

    fn sim(name: &str, duration_s: f64, latency_s: f64) -> Sim {
        let mut s = Scenario::resolve(name).unwrap();
        s.duration_s = duration_s;
        s.settle_s = 0.5;
        s.camera.latency_s = latency_s;
        let models = Models::for_scenario(&s).unwrap();
        Sim::new(s, models, SimOptions::default()).unwrap()
    }

    /// `run_observed`'s loop with the frame worker, returning the frames it took.
    fn run_overlapped(mut sim: Sim) -> (SimResult, u64) {
        let mut w = sim.frame_worker(&NoObserver).expect("the overlap applies");
        while !sim.finished() {
            sim.step_with(&mut NoObserver, Some(&mut w)).unwrap();
        }
        sim.join_frame(&mut w).unwrap();
        let frames = w.frames;
        drop(w);
        (sim.run().unwrap(), frames)
    }

    fn run_serial(mut sim: Sim) -> SimResult {
        while !sim.finished() {
            sim.step().unwrap();
        }
        sim.run().unwrap()
    }

    /// Tracking each frame on the worker during its latency window changes nothing of the
    /// run, bit for bit: through ROI hits, a blackout and its full-frame searches (lost), the
    /// plate's companion tags and the landing supervisor (land), a latency longer than the
    /// frame period (the next capture joins the frame) and one shorter than a truth step.
    #[test]
    fn overlapped_frames_leave_the_run_unchanged() {
        for (name, duration_s, latency_s) in [
            ("lost", 4.0, 0.030),
            ("land", 4.0, 0.030),
            ("circle", 2.0, 0.050),
            ("circle", 2.0, 0.0005),
        ] {
            let mut with_blackout = sim(name, duration_s, latency_s);
            if name == "lost" {
                with_blackout.scenario.camera.blackout_s = vec![[1.5, 2.2]];
            }
            let mut serial = sim(name, duration_s, latency_s);
            serial.scenario.camera.blackout_s = with_blackout.scenario.camera.blackout_s.clone();
            let (a, on_worker) = run_overlapped(with_blackout);
            let b = run_serial(serial);
            let what = format!("{name}, latency {latency_s} s");
            assert_eq!(
                on_worker, a.metrics.frames,
                "{what}: every frame on the worker"
            );
            assert!(on_worker > 0, "{what}");
            // Debug formatting of f64 round-trips exactly and prints NaN: bitwise.
            assert_eq!(format!("{:?}", a.log), format!("{:?}", b.log), "{what}");
            let (m, n) = (&a.metrics, &b.metrics);
            assert_eq!((m.frames, m.detections), (n.frames, n.detections), "{what}");
            assert_eq!(m.roi_hit_rate, n.roi_hit_rate, "{what}");
            assert_eq!(a.render_us.len(), b.render_us.len(), "{what}");
            assert_eq!(a.detect_us.len(), b.detect_us.len(), "{what}");
            assert_eq!(
                format!("{:?}", a.consistency),
                format!("{:?}", b.consistency),
                "{what}"
            );
            assert_eq!(a.rejections, b.rejections, "{what}");
        }
    }

    /// Observes frames: the sim must run serially for it.
    struct Frames;
    impl SimObserver for Frames {
        fn wants_frames(&self) -> bool {
            false
        }
    }

    #[test]
    fn the_overlap_applies_only_where_it_is_exact() {
        assert!(sim("circle", 1.0, 0.03).frame_worker(&NoObserver).is_some());
        // Frame callbacks, a zero latency, the GIF, the truth detector: serial.
        assert!(sim("circle", 1.0, 0.03).frame_worker(&Frames).is_none());
        assert!(sim("circle", 1.0, 0.0).frame_worker(&NoObserver).is_none());
        let mut gif = sim("circle", 1.0, 0.03);
        gif.options.gif_every = Some(3);
        assert!(gif.frame_worker(&NoObserver).is_none());
        let mut s = Scenario::resolve("circle").unwrap();
        s.detector.name = crate::detect::DetectorKind::Truth;
        let models = Models::for_scenario(&s).unwrap();
        let truth = Sim::new(s, models, SimOptions::default()).unwrap();
        assert!(truth.frame_worker(&NoObserver).is_none());
        // Inside a rayon pool (mc, sweeps) the runs already share the cores.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let inside = pool.install(|| sim("circle", 1.0, 0.03).frame_worker(&NoObserver).is_none());
        assert!(inside);
    }
}
