//! `tagloop render` (one frame to a PNG) and `tagloop bench render` (throughput).

use anyhow::{bail, Context};
use clap::Args;
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use tagloop::camera::{CameraParams, QuadPose, Renderer, TargetParams, TargetPose};
use tagloop::params;
use tagloop::stats::Sorted;

/// Parses `a,b,c` into three numbers.
fn triple(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("`{s}`: {e}"))?;
    match v.as_slice() {
        [a, b, c] if v.iter().all(|x| x.is_finite()) => Ok([*a, *b, *c]),
        _ => Err(format!("`{s}`: expected three finite numbers a,b,c")),
    }
}

/// Model files shared by both commands.
#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// Scenario (embedded name or file): its camera and target models replace the defaults
    /// (explicit --camera / --target-model still win).
    #[arg(long, value_name = "NAME|FILE")]
    pub scenario: Option<String>,
    /// Camera model file (default: the embedded models/camera.toml).
    #[arg(long, value_name = "FILE")]
    pub camera: Option<PathBuf>,
    /// Target model file (default: the embedded models/target.toml).
    #[arg(long, value_name = "FILE")]
    pub target_model: Option<PathBuf>,
    /// Image size, overriding the camera file (the field of view is kept).
    #[arg(long, value_name = "WxH", value_parser = super::parse_resolution)]
    pub resolution: Option<(u32, u32)>,
    /// Switch off read and shot noise.
    #[arg(long)]
    pub no_noise: bool,
    /// Seed of the ground texture and the noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

impl ModelArgs {
    fn load(&self) -> anyhow::Result<(CameraParams, TargetParams)> {
        let mut cam: CameraParams = match &self.camera {
            Some(p) => params::load(p)?,
            None => params::load_embedded("camera.toml")?,
        };
        let mut tgt: TargetParams = match &self.target_model {
            Some(p) => params::load(p)?,
            None => params::load_embedded("target.toml")?,
        };
        if let Some(s) = &self.scenario {
            // The scenario's camera and target models (its `[models]` files, else the
            // embedded defaults), with its resolution and noise switches.
            let scenario = tagloop::sim::Scenario::resolve(s)?;
            let models = tagloop::sim::Models::for_scenario(&scenario)?;
            if self.camera.is_none() {
                cam = models.camera;
            }
            if self.target_model.is_none() {
                tgt = models.target;
            }
        }
        if let Some((w, h)) = self.resolution {
            cam = cam.with_resolution(w, h);
        }
        if self.no_noise {
            cam = cam.without_noise();
        }
        Ok((cam, tgt))
    }
}

/// Render one camera frame from a pose.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Quadrotor position: north, east (m) and altitude above the ground (m).
    #[arg(long, value_name = "N,E,ALT", value_parser = triple, allow_hyphen_values = true)]
    pub quad: [f64; 3],
    /// Roll, pitch, yaw, degrees.
    #[arg(long, value_name = "ROLL,PITCH,YAW", value_parser = triple, allow_hyphen_values = true,
          default_value = "0,0,0")]
    pub attitude: [f64; 3],
    /// Robot position north, east (m) and heading (degrees).
    #[arg(long, value_name = "N,E,HEADING", value_parser = triple, allow_hyphen_values = true,
          default_value = "0,0,0")]
    pub target: [f64; 3],
    /// Quadrotor velocity north, east, down (m/s), for motion blur over the exposure.
    #[arg(long, value_name = "VN,VE,VD", value_parser = triple, allow_hyphen_values = true,
          default_value = "0,0,0")]
    pub velocity: [f64; 3],
    /// Body rates p, q, r (degrees/s), for motion blur over the exposure.
    #[arg(long, value_name = "P,Q,R", value_parser = triple, allow_hyphen_values = true,
          default_value = "0,0,0")]
    pub rates: [f64; 3],
    #[command(flatten)]
    pub models: ModelArgs,
    /// Frame index (selects the noise field).
    #[arg(long, default_value_t = 0)]
    pub frame: u64,
    /// Output PNG.
    #[arg(long, value_name = "FRAME.png")]
    pub out: PathBuf,
    /// Overwrite `--out` when it exists.
    #[arg(long)]
    pub force: bool,
    /// Print the camera and the frame's ground truth as one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: RenderArgs) -> anyhow::Result<ExitCode> {
    let (cam, tgt) = a.models.load()?;
    let is_png = a
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if a.out.is_dir() || !is_png {
        bail!(
            "--out {}: expected a file name ending in .png{}",
            a.out.display(),
            if a.out.is_dir() {
                " (this is a directory)"
            } else {
                ""
            }
        );
    }
    tagloop::limits::prepare_output_file(&a.out, a.force, "--out")?;
    let renderer = Renderer::new(&cam, &tgt, a.models.seed)?;
    let [n, e, alt] = a.quad;
    let att = a.attitude.map(f64::to_radians);
    let quad = QuadPose::at(nalgebra::Vector3::new(n, e, -alt), att).moving(
        nalgebra::Vector3::from(a.velocity),
        a.rates.map(f64::to_radians),
    );
    let target = TargetPose::at(a.target[0], a.target[1], a.target[2].to_radians());
    let (img, truth) = renderer.render(&quad, &target, a.frame)?;
    img.save(&a.out)
        .with_context(|| format!("writing {}", a.out.display()))?;
    let k = renderer.camera().k;
    if a.json {
        let v = json!({
            "width": k.width,
            "height": k.height,
            "fx": k.fx,
            "fy": k.fy,
            "cx": k.cx,
            "cy": k.cy,
            "tag_id": tgt.tag_id,
            "tag_size_m": tgt.tag_size_m,
            "tag_height_m": tgt.plate_height_m,
            "truth": truth,
            "out": a.out,
        });
        println!("{v}");
    } else {
        println!(
            "{}: {}x{}, tag {} centre ({:.3}, {:.3}) px, size {:.3} px, heading {:.2} deg, {}",
            a.out.display(),
            k.width,
            k.height,
            tgt.tag_id,
            truth.center[0],
            truth.center[1],
            truth.size_px,
            truth.heading_rad.to_degrees(),
            if truth.visible {
                "fully in view"
            } else {
                "not fully in view"
            }
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Rendering throughput: frames of a hovering quadrotor over a turning robot.
#[derive(Args, Debug)]
pub struct RenderBenchArgs {
    #[command(flatten)]
    pub models: ModelArgs,
    /// Frames to time (after 10 % warm-up frames).
    #[arg(long, default_value_t = 500)]
    pub frames: u32,
    /// Altitude above the ground, m, in [0.1, 1000].
    #[arg(long, default_value_t = 3.0)]
    pub altitude: f64,
    /// Give the quadrotor a velocity and body rates so motion blur integrates several
    /// instants (default: at rest, one instant).
    #[arg(long)]
    pub moving: bool,
    /// Anti-aliasing off (point samples).
    #[arg(long)]
    pub no_aa: bool,
    /// Rayon threads (default: rayon's default, one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run_bench(a: RenderBenchArgs) -> anyhow::Result<ExitCode> {
    use tagloop::limits::{count_in_range, flag_in_range};
    count_in_range(
        "--frames",
        a.frames as u64,
        1,
        tagloop::limits::MAX_BENCH_FRAMES,
    )?;
    flag_in_range("--altitude", a.altitude, 0.1, 1000.0)?;
    if let Some(t) = a.threads {
        count_in_range("--threads", t as u64, 1, 1024)?;
    }
    let (mut cam, tgt) = a.models.load()?;
    if a.no_aa {
        cam.render.antialias = tagloop::camera::Antialias::None;
    }
    let renderer = Renderer::new(&cam, &tgt, a.models.seed)?;
    let pool = {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(t) = a.threads {
            b = b.num_threads(t);
        }
        b.build()?
    };
    let mut img = renderer.new_image();
    let warmup = (a.frames / 10).max(1);
    let mut ms = Vec::with_capacity(a.frames as usize);
    let mut samples = 0u64;
    let pose = |i: u32| {
        // A slow 0.5 m circle around the robot, yawing, robot turning.
        let t = i as f64 * 0.01;
        let (s, c) = (0.5 * t).sin_cos();
        let mut q = QuadPose::at(
            nalgebra::Vector3::new(0.5 * c, 0.5 * s, -a.altitude),
            [0.03 * s, -0.03 * c, 0.2 * t],
        );
        if a.moving {
            q = q.moving(nalgebra::Vector3::new(1.0, 0.5, 0.0), [0.5, -0.3, 0.4]);
        }
        (q, TargetPose::at(0.0, 0.0, 0.1 * t))
    };
    let threads = pool.current_num_threads();
    pool.install(|| -> anyhow::Result<()> {
        for i in 0..warmup + a.frames {
            let (q, t) = pose(i);
            let start = Instant::now();
            renderer.render_into(&q, &t, i as u64, &mut img)?;
            let dt = start.elapsed().as_secs_f64() * 1e3;
            if i >= warmup {
                ms.push(dt);
                samples += renderer.exposure_samples(&q, &t) as u64;
            }
        }
        Ok(())
    })?;
    let total_ms: f64 = ms.iter().sum();
    // Nearest rank, as the sim's reports.
    let ms = Sorted::finite(ms);
    let (Some(p50), Some(p99)) = (ms.percentile(0.5), ms.percentile(0.99)) else {
        bail!("no frame was timed");
    };
    let fps = ms.len() as f64 / (total_ms / 1e3);
    if a.json {
        let v = json!({
            "frames": ms.len(),
            "fps": fps,
            "ms_per_frame": {"p50": p50, "p99": p99},
            "threads": threads,
            "width": renderer.width(),
            "height": renderer.height(),
            "antialias": cam.render.antialias,
            "noise": cam.sensor.read_noise.enabled || cam.sensor.shot_noise.enabled,
            "mean_exposure_samples": samples as f64 / ms.len() as f64,
        });
        println!("{v}");
    } else {
        println!(
            "render {}x{}: {} frames, {:.0} fps, p50 {:.3} ms, p99 {:.3} ms, {} threads, {:.1} exposure samples/frame",
            renderer.width(),
            renderer.height(),
            ms.len(),
            fps,
            p50,
            p99,
            threads,
            samples as f64 / ms.len() as f64
        );
    }
    Ok(ExitCode::SUCCESS)
}
