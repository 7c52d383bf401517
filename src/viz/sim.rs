//! `sim --mcap` and `record --mcap`: the run's MCAP file, written off the simulation's thread.
//!
//! Consumes what the sim reports through [`SimObserver`] (each frame's scene, the detector's
//! result, the log rows); produces the topics of [`crate::viz`]. The sim thread only copies
//! those small records into a bounded queue; an encoder thread renders each full
//! `/camera/image` frame from its [`FrameScene`] with the sim's own (shared, deterministic)
//! renderer, so the frame is bit-identical to the one the sim would render, encodes every
//! message and hands it to the file writer thread of [`McapRun`]. The sim therefore keeps
//! rendering only the detector's ROI (`wants_frames` is false).
//!
//! Backpressure, never loss: when the queue is full the sim blocks until the encoder has
//! caught up, and [`McapWritten`] reports how long it waited (and how long the run's end
//! waited for the file to be complete).

use super::{config_entries, ns, write_estimate, write_truth, Field, McapRun, Poses, VizError};
use crate::camera::{Camera, FrameTruth, Renderer};
use crate::detect::{Detection, Roi};
use crate::sim::{FrameReport, FrameScene, LogRow, SimObserver};
use crossbeam_channel::{Sender, TrySendError};
use image::GrayImage;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Records the sim may be ahead of the encoder by (a record is at most a [`LogRow`], 488
/// bytes, so the queue holds 0.5 MB: about 5 s of sim time at the default rates).
pub const QUEUE_RECORDS: usize = 1024;

/// A [`FrameReport`] that owns its detection, to cross threads.
struct Report {
    t_s: f64,
    detection: Option<Detection>,
    roi: Option<Roi>,
    predicted: Option<[f64; 4]>,
    truth_center_px: [f64; 2],
}

impl Report {
    fn of(r: &FrameReport<'_>) -> Self {
        Self {
            t_s: r.t_s,
            detection: r.detection.cloned(),
            roi: r.roi,
            predicted: r.predicted,
            truth_center_px: r.truth_center_px,
        }
    }

    fn view(&self) -> FrameReport<'_> {
        FrameReport {
            t_s: self.t_s,
            detection: self.detection.as_ref(),
            roi: self.roi,
            predicted: self.predicted,
            truth_center_px: self.truth_center_px,
        }
    }
}

/// What the sim thread sends the encoder. Log rows, the most frequent record (one per IMU
/// sample), stay inline: no allocation per row, and the queue is 1024 slots of ~0.5 kB.
#[allow(clippy::large_enum_variant)]
enum Event {
    Start {
        meta: BTreeMap<String, String>,
        camera: Camera,
        renderer: Arc<Renderer>,
        plate_height_m: f64,
    },
    Scene(FrameScene),
    Detection(Report),
    Log(LogRow),
}

/// What a finished `--mcap` run wrote, and what writing cost the sim.
#[derive(Debug, Clone, serde::Serialize)]
pub struct McapWritten {
    pub path: PathBuf,
    /// `/camera/image` frames written.
    pub frames: u64,
    /// Time the sim spent blocked on a full queue (the encoder was behind), s.
    pub queue_wait_s: f64,
    /// Time the end of the run waited for the encoder and the file (the queue's backlog, the
    /// index, the close), s.
    pub drain_s: f64,
}

/// The encoder thread's state: the file and what it needs to render and encode.
struct Encoder {
    run: McapRun,
    camera: Option<Camera>,
    renderer: Option<Arc<Renderer>>,
    plate_height_m: f64,
    /// A pool of its own for the full-frame renders: the renderer splits a frame over rayon,
    /// and in the global pool those tasks would queue ahead of the sim's own ROI renders
    /// (here they only share the cores, as the OS schedules them).
    pool: Option<rayon::ThreadPool>,
    frames: u64,
}

impl Encoder {
    fn apply(&mut self, ev: Event) {
        match ev {
            Event::Start {
                meta,
                camera,
                renderer,
                plate_height_m,
            } => {
                self.run.metadata("tagloop", meta);
                self.camera = Some(camera);
                self.renderer = Some(renderer);
                self.plate_height_m = plate_height_m;
            }
            Event::Scene(s) => self.frame(&s),
            Event::Detection(r) => self.run.detections(ns(r.t_s), &r.view()),
            Event::Log(row) => self.log(&row),
        }
    }

    /// Renders the frame straight into its `/camera/image` message (no intermediate image).
    fn frame(&mut self, s: &FrameScene) {
        let (Some(cam), Some(renderer)) = (self.camera, self.renderer.as_ref()) else {
            return;
        };
        let pool = self.pool.as_ref();
        let size = (renderer.width(), renderer.height());
        self.run.camera_frame_with(ns(s.t_s), size, &cam, |px| {
            if s.blackout {
                px.fill(0);
                return Ok(());
            }
            let mut render =
                move || renderer.render_into_slice(&s.quad, &s.target, s.frame_index, px);
            match pool {
                Some(p) => p.install(render),
                None => render(),
            }
            .map(|_| ())
            .map_err(|e| e.to_string())
        });
        self.frames += 1;
    }

    fn log(&mut self, row: &LogRow) {
        let Some(camera) = self.camera else {
            return;
        };
        let t_ns = ns(row.t_s);
        let [phi, theta, psi] = row.quad_euler_rad;
        let poses = Poses {
            quad_ned_m: row.quad_ned_m,
            quad_euler_rad: row.quad_euler_rad,
            tag_ned_m: [row.robot_ne_m[0], row.robot_ne_m[1], -self.plate_height_m],
            robot_heading_rad: row.robot_heading_rad,
            est_x: row.est_x,
            est_initialized: row.est_initialized,
        };
        let run = &mut self.run;
        run.write("/tf", t_ns, &poses.transforms(t_ns, &camera));
        write_estimate(
            run,
            t_ns,
            &row.est_x,
            &row.est_sigma,
            &[
                ("valid", Field::Bool(row.est_valid)),
                ("initialized", Field::Bool(row.est_initialized)),
            ],
        );
        write_truth(
            run,
            t_ns,
            &row.truth_x,
            &[
                ("quad_n_m", Field::Num(row.quad_ned_m[0])),
                ("quad_e_m", Field::Num(row.quad_ned_m[1])),
                ("quad_d_m", Field::Num(row.quad_ned_m[2])),
                ("quad_phi_rad", Field::Num(phi)),
                ("quad_theta_rad", Field::Num(theta)),
                ("quad_psi_rad", Field::Num(psi)),
                ("robot_n_m", Field::Num(row.robot_ne_m[0])),
                ("robot_e_m", Field::Num(row.robot_ne_m[1])),
                ("robot_heading_rad", Field::Num(row.robot_heading_rad)),
            ],
        );
        let c = &row.control;
        run.write_json(
            "/control/command",
            "tagloop.ControlCommand",
            t_ns,
            &[
                ("thrust_n", Field::Num(c.wrench[0])),
                ("tau_phi_nm", Field::Num(c.wrench[1])),
                ("tau_theta_nm", Field::Num(c.wrench[2])),
                ("tau_psi_nm", Field::Num(c.wrench[3])),
                ("u_x_mps2", Field::Num(c.u_xyz[0])),
                ("u_y_mps2", Field::Num(c.u_xyz[1])),
                ("u_z_mps2", Field::Num(c.u_xyz[2])),
                ("phi_c_rad", Field::Num(c.phi_c_rad)),
                ("theta_c_rad", Field::Num(c.theta_c_rad)),
                ("pwm_front", Field::Num(row.pwm[0])),
                ("pwm_right", Field::Num(row.pwm[1])),
                ("pwm_back", Field::Num(row.pwm[2])),
                ("pwm_left", Field::Num(row.pwm[3])),
                ("saturated", Field::Bool(row.saturated)),
                ("height_setpoint_m", Field::Num(row.height_setpoint_m)),
            ],
        );
        run.write_json(
            "/nis",
            "tagloop.Nis",
            t_ns,
            &[
                ("center_nis_2dof", Field::Num(row.center_nis)),
                ("nees_9dof", Field::Num(row.nees)),
            ],
        );
    }
}

/// Writes a simulation as it runs ([`crate::sim::Sim::run_observed`]; `record --mcap` tees
/// it with the recorder). Call [`SimMcap::finish`] after the run.
pub struct SimMcap {
    tx: Option<Sender<Event>>,
    thread: Option<std::thread::JoinHandle<(Result<PathBuf, VizError>, u64)>>,
    path: PathBuf,
    queue_wait: Duration,
    /// Set when the encoder thread is gone (it panicked); reported by `finish`.
    lost: bool,
}

impl SimMcap {
    /// Starts the encoder thread on `run`.
    pub fn new(run: McapRun) -> Result<Self, VizError> {
        let path = run.path().to_path_buf();
        let (tx, rx) = crossbeam_channel::bounded::<Event>(QUEUE_RECORDS);
        // Without a pool (it cannot be built) the renders use rayon's global pool instead.
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("mcap-render-{i}"))
            .build()
            .ok();
        let mut enc = Encoder {
            run,
            camera: None,
            renderer: None,
            plate_height_m: 0.0,
            pool,
            frames: 0,
        };
        let thread = std::thread::Builder::new()
            .name("mcap-encoder".into())
            .spawn(move || {
                for ev in rx {
                    enc.apply(ev);
                }
                let frames = enc.frames;
                (enc.run.finish(), frames)
            })
            .map_err(|source| VizError::Io {
                path: path.clone(),
                source,
            })?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            path,
            queue_wait: Duration::ZERO,
            lost: false,
        })
    }

    /// Queues `ev`; waits (and counts the wait) while the queue is full.
    fn send(&mut self, ev: Event) {
        let Some(tx) = &self.tx else {
            return;
        };
        let ev = match tx.try_send(ev) {
            Ok(()) => return,
            Err(TrySendError::Full(ev)) => ev,
            Err(TrySendError::Disconnected(_)) => {
                self.lost = true;
                return;
            }
        };
        let t0 = Instant::now();
        if tx.send(ev).is_err() {
            self.lost = true;
        }
        self.queue_wait += t0.elapsed();
    }

    /// Waits for the encoder to write everything and close the file; reports the first error
    /// of the run.
    pub fn finish(mut self) -> Result<McapWritten, VizError> {
        self.tx = None;
        let t0 = Instant::now();
        let joined = self.thread.take().map(|t| t.join());
        let drain_s = t0.elapsed().as_secs_f64();
        let gone = || VizError::Io {
            path: self.path.clone(),
            source: std::io::Error::other("the MCAP encoder thread panicked"),
        };
        let (written, frames) = match joined {
            Some(Ok(r)) => r,
            _ => return Err(gone()),
        };
        if self.lost {
            return Err(gone());
        }
        Ok(McapWritten {
            path: written?,
            frames,
            queue_wait_s: self.queue_wait.as_secs_f64(),
            drain_s,
        })
    }
}

impl Drop for SimMcap {
    fn drop(&mut self) {
        // Closing the queue lets the encoder finish the file; wait so it is complete.
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl SimObserver for SimMcap {
    fn start(&mut self, sim: &crate::sim::Sim) {
        let target = &sim.models.target;
        let mut meta = config_entries(&sim.scenario);
        meta.insert(
            "plate_height_m".into(),
            format!("{:?}", target.plate_height_m),
        );
        meta.insert("tag_size_m".into(), format!("{:?}", target.tag_size_m));
        meta.insert("tag_id".into(), target.tag_id.to_string());
        self.send(Event::Start {
            meta,
            camera: *sim.camera(),
            renderer: Arc::clone(sim.renderer()),
            plate_height_m: target.plate_height_m,
        });
    }

    /// The encoder renders whole frames itself, from [`SimObserver::scene`].
    fn wants_frames(&self) -> bool {
        false
    }

    fn frame(&mut self, _t_s: f64, _image: &GrayImage, _truth: &FrameTruth) {}

    fn scene(&mut self, scene: &FrameScene) {
        self.send(Event::Scene(*scene));
    }

    fn detection(&mut self, r: &FrameReport<'_>) {
        self.send(Event::Detection(Report::of(r)));
    }

    fn log(&mut self, row: &LogRow) {
        self.send(Event::Log(*row));
    }
}
