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
use super::{
    output, quad_pose, target_pose, ChainError, DetectorView, FrameScene, NoObserver, SimObserver,
    VisionSlot,
};
use crate::camera::{FrameTruth, QuadPose, Renderer, TargetPose};
use crate::chain::{self, FrameReport, FrameResult};
use crate::detect::{self, Detection, GrayView, Tracker, WindowOutcome};
use crossbeam_channel::{Receiver, Sender};
use image::GrayImage;
use std::sync::Arc;
use std::time::{Duration, Instant};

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
) -> Result<(FrameTruth, f64), ChainError> {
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
/// ready at `*detect_done_s`, which they advance). `rendered` is called once the pixels the
/// detector reads first are rendered.
pub(super) fn render_and_detect(
    renderer: &Renderer,
    v: &mut Vision,
    f: &FrameInput,
    exec: &mut Option<Box<dyn StageExec>>,
    detect_done_s: &mut f64,
    obs: &mut dyn SimObserver,
    rendered: &mut dyn FnMut(),
) -> Result<FrameOutput, ChainError> {
    let t = f.t_s;
    let full_size = (renderer.width(), renderer.height());
    let window = f
        .roi
        .and_then(|r| r.clamp(full_size.0, full_size.1))
        .filter(|_| !f.whole);
    let Some(win) = window else {
        let (truth, render_us) = render_full(renderer, &mut v.image, f)?;
        rendered();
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
    rendered();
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

/// A frame handed to the worker.
type Job = (Box<Vision>, FrameInput);
/// A frame handed back: the tracker, and the result or the worker's panic.
type Done = (
    Box<Vision>,
    std::thread::Result<Result<FrameOutput, ChainError>>,
);

/// How long the worker spins for the next frame before it sleeps: the sim sends it a few
/// steps after taking the last result back (tens of us), and waking a sleeping thread
/// takes about as long again.
const WORKER_SPIN: Duration = Duration::from_micros(50);
/// How long the sim thread spins for a result whose render has finished (the detector's
/// time, ~0.1 ms on the circle's ROI, less the sim's own steps) before it sleeps.
const JOIN_SPIN: Duration = Duration::from_micros(200);

/// Receives from `rx`, spinning up to `spin` first (on a core that would otherwise idle,
/// so the hand-off skips a blocking receive's sleep and wake-up).
fn recv_spinning<T>(rx: &Receiver<T>, spin: Duration) -> Result<T, crossbeam_channel::RecvError> {
    let t0 = Instant::now();
    loop {
        for _ in 0..64 {
            match rx.try_recv() {
                Ok(v) => return Ok(v),
                Err(crossbeam_channel::TryRecvError::Disconnected) => {
                    return Err(crossbeam_channel::RecvError)
                }
                Err(crossbeam_channel::TryRecvError::Empty) => std::hint::spin_loop(),
            }
        }
        if t0.elapsed() >= spin {
            return rx.recv();
        }
    }
}

/// Runs [`render_and_detect`] on one frame at a time, inline (no stage executor, no
/// observer), while the sim thread integrates on. The worker is one long job on a rayon
/// pool of its own (as many threads as rayon's global pool would have, so
/// `RAYON_NUM_THREADS` applies): it renders its share of each frame itself, the pool's
/// other threads help, and other users of the global pool cannot delay it. The hand-offs
/// are moves through one-slot channels: nothing is allocated per frame.
pub(super) struct FrameWorker {
    jobs: Option<Sender<Job>>,
    done: Receiver<Done>,
    /// One token per frame once its render is done (the detector runs on after it).
    rendered: Receiver<()>,
    /// Whether the frame in flight's render is known to be done.
    rendered_seen: bool,
    /// The pool's threads.
    threads: usize,
    /// A frame the worker could not take, run on the sim thread instead.
    ran_here: Option<Done>,
    renderer: Arc<Renderer>,
    /// Frames submitted.
    pub frames: u64,
    /// Kept for the worker's lifetime (dropped after the job channel closes).
    _pool: rayon::ThreadPool,
}

/// Runs one frame inline, catching a panic (for [`FrameWorker::join`] to resume).
fn run_frame(
    renderer: &Renderer,
    v: &mut Vision,
    f: &FrameInput,
    rendered: &mut dyn FnMut(),
) -> std::thread::Result<Result<FrameOutput, ChainError>> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let (mut exec, mut done_s) = (None, 0.0);
        render_and_detect(
            renderer,
            v,
            f,
            &mut exec,
            &mut done_s,
            &mut NoObserver,
            rendered,
        )
    }))
}

impl FrameWorker {
    /// Starts the worker; `None` when its pool cannot be built (the sim then runs serially).
    pub fn start(renderer: Arc<Renderer>) -> Option<Self> {
        let pool = rayon::ThreadPoolBuilder::new()
            .thread_name(|i| format!("tagloop-frame-{i}"))
            .build()
            .ok()?;
        let (jobs, job_rx) = crossbeam_channel::bounded::<Job>(1);
        let (done_tx, done) = crossbeam_channel::bounded::<Done>(1);
        let (rendered_tx, rendered) = crossbeam_channel::bounded::<()>(1);
        let r = Arc::clone(&renderer);
        // One job for the whole run (one allocation), until the job channel closes.
        pool.spawn(move || {
            while let Ok((mut v, f)) = recv_spinning(&job_rx, WORKER_SPIN) {
                // The slot is empty: the sim takes each token before the next frame.
                let out = run_frame(&r, &mut v, &f, &mut || {
                    let _ = rendered_tx.try_send(());
                });
                if done_tx.send((v, out)).is_err() {
                    break;
                }
            }
        });
        Some(Self {
            jobs: Some(jobs),
            done,
            rendered,
            rendered_seen: false,
            threads: pool.current_num_threads(),
            ran_here: None,
            renderer,
            frames: 0,
            _pool: pool,
        })
    }

    /// Hands the frame to the worker (or, if it is gone, runs it here); its result is
    /// [`FrameWorker::join`]'s.
    pub(crate) fn submit(&mut self, vision: Box<Vision>, f: FrameInput) {
        self.frames += 1;
        self.rendered_seen = false;
        let (mut v, f) = match &self.jobs {
            Some(jobs) => match jobs.send((vision, f)) {
                Ok(()) => return,
                Err(e) => e.into_inner(),
            },
            None => (vision, f),
        };
        let out = run_frame(&self.renderer, &mut v, &f, &mut || {});
        self.rendered_seen = true;
        self.ran_here = Some((v, out));
    }

    /// Waits until the frame in flight is rendered, when the render has more than one
    /// thread: the sim's own steps then run beside the detector, on the core the render
    /// leaves when it ends, instead of taking one from the render.
    pub(crate) fn wait_rendered(&mut self) {
        if self.rendered_seen || self.threads < 2 {
            return;
        }
        self.rendered_seen = true;
        // A closed channel means the worker has stopped; `join` reports it.
        let _ = self.rendered.recv();
    }

    /// Waits for the submitted frame. A panic on the worker is resumed here, as if the frame
    /// had been run on this thread.
    pub fn join(&mut self) -> (Box<Vision>, Result<FrameOutput, ChainError>) {
        let done = match self.ran_here.take() {
            Some(d) => Some(d),
            None => {
                // Spin only once the render is done: until then the render wants the cores.
                let spin = if self.rendered_seen {
                    JOIN_SPIN
                } else {
                    Duration::ZERO
                };
                recv_spinning(&self.done, spin).ok()
            }
        };
        // Unless it was waited for, the frame's token is still in the slot.
        let _ = self.rendered.try_recv();
        match done {
            Some((v, Ok(out))) => (v, out),
            Some((_, Err(panic))) => std::panic::resume_unwind(panic),
            None => unreachable!("the frame worker stops only when its job channel closes"),
        }
    }
}

impl Drop for FrameWorker {
    fn drop(&mut self) {
        // Closing the job channel ends the worker's job; the pool's threads then exit.
        self.jobs = None;
    }
}

/// The camera phase of a step: a frame's inputs, its render and track on this thread or
/// the worker, and its result handed to the chain.
impl super::Sim {
    /// The frame captured at `t`: poses, index, blackout and the tracker's predicted ROI
    /// (read before anything of the frame is tracked).
    pub(super) fn frame_input(&self, t: f64, obs: &dyn SimObserver) -> FrameInput {
        let gif_due = self.options.gif_every.is_some_and(|every| {
            (self.camera.frame_index as usize).is_multiple_of(every.max(1))
                && self.camera.gif.len() < self.options.gif_max_frames
        });
        let roi = chain::frame_roi(&self.vision().tracker, self.fusion.chain.ekf());
        FrameInput {
            t_s: t,
            quad: quad_pose(&self.plant.quad),
            target: target_pose(&self.plant.robot),
            frame_index: self.camera.frame_index,
            blackout: self.scenario.in_blackout(t),
            roi,
            gif: gif_due,
            whole: gif_due || obs.wants_frames(),
        }
    }

    /// Hands the frame `f` to the worker; the sim thread keeps what the steps until its
    /// arrival read (the frame count and index, the truth centre of the log).
    pub(super) fn launch_frame(&mut self, w: &mut FrameWorker, f: FrameInput) {
        self.camera.frames += 1;
        self.camera.last_truth_center = self.camera.renderer.truth(&f.quad, &f.target).center;
        self.camera.frame_index += 1;
        let away = VisionSlot::Away {
            capture_s: f.t_s,
            arrival_s: self.detect_done_s,
        };
        match std::mem::replace(&mut self.vision, away) {
            VisionSlot::Home(v) => w.submit(v, f),
            VisionSlot::Away { .. } => unreachable!("a frame is joined before the next capture"),
        }
    }

    /// Takes back the tracker from the worker with its frame's result (nothing when no frame
    /// is in flight), as the serial step would have left them at the frame's capture.
    pub(super) fn join_frame(&mut self, w: &mut FrameWorker) -> Result<(), ChainError> {
        let VisionSlot::Away {
            capture_s,
            arrival_s,
        } = self.vision
        else {
            return Ok(());
        };
        let (v, out) = w.join();
        self.vision = VisionSlot::Home(v);
        let out = out?;
        self.camera.render_us.push(out.render_us);
        self.detect_us.push(out.detect_us);
        let r = FrameResult::of_tracker(&self.vision().tracker, capture_s, arrival_s, out.found);
        self.fusion.chain.on_frame(r);
        Ok(())
    }

    /// Renders (or, for the `truth` detector, projects) the frame `f` and tracks the tag in
    /// it; the result is delivered `latency_s` later.
    pub(super) fn render_and_track(
        &mut self,
        f: FrameInput,
        obs: &mut dyn SimObserver,
    ) -> Result<Option<Detection>, ChainError> {
        self.camera.frames += 1;
        let (t, qp, tp, blackout, roi) = (f.t_s, f.quad, f.target, f.blackout, f.roi);
        let (truth, found) = if self.vision().tracker.needs_image() {
            obs.scene(&FrameScene {
                t_s: t,
                frame_index: f.frame_index,
                quad: qp,
                target: tp,
                blackout,
            });
            let Self {
                camera,
                vision,
                exec,
                detect_done_s,
                ..
            } = self;
            let VisionSlot::Home(v) = vision else {
                unreachable!("the serial path keeps the tracker home");
            };
            let out = render_and_detect(
                &camera.renderer,
                v,
                &f,
                exec,
                detect_done_s,
                obs,
                &mut || {},
            )?;
            self.camera.render_us.push(out.render_us);
            self.detect_us.push(out.detect_us);
            (out.truth, out.found)
        } else {
            let truth = self.camera.renderer.truth(&qp, &tp);
            let Self {
                camera,
                vision,
                plant,
                ..
            } = self;
            let VisionSlot::Home(v) = vision else {
                unreachable!("the serial path keeps the tracker home");
            };
            if v.tracker.active_tag().is_some() {
                let shown: Vec<_> = camera
                    .renderer
                    .tag_truths(&qp, &tp)
                    .into_iter()
                    .filter(|t| t.truth.visible && !blackout)
                    .map(|t| (t.tag.id, t.truth.corners))
                    .collect();
                v.tracker.observe_truth_tags(&shown, &mut plant.rng);
            } else {
                let shown = (truth.visible && !blackout).then_some(&truth.corners);
                v.tracker.observe_truth(shown, &mut plant.rng);
            }
            let found = v.tracker.track(&GrayView::from_gray(&v.image), None)?;
            (truth, found)
        };
        self.camera.last_truth_center = truth.center;
        obs.detection(&FrameReport {
            t_s: t,
            detection: found.as_ref(),
            roi,
            predicted: self.fusion.chain.ekf().predicted_measurement(),
            truth_center_px: truth.center,
        });
        let v = self.vision();
        if f.gif && v.tracker.needs_image() {
            let frame =
                output::overlay_tags(&v.image, found.as_ref(), v.tracker.companions(), &truth, t);
            self.camera.gif.push(frame);
        }
        self.camera.frame_index += 1;
        Ok(found)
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
