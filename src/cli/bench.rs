//! `tagloop bench dynamics`: RK4 steps per second of the truth model with mixer.

use clap::Args;
use nalgebra::{Vector3, Vector4};
use std::process::ExitCode;
use std::time::Instant;
use tagloop::dynamics::{Airframe, QuadModel, QuadState};
use tagloop::stats::Sorted;

#[derive(Args, Debug)]
pub struct DynamicsBenchArgs {
    /// RK4 steps per repetition.
    #[arg(long, default_value_t = 2_000_000)]
    pub steps: usize,
    /// Repetitions, in [1, 1000]; the median is reported.
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    #[arg(long)]
    pub json: bool,
}

pub fn run_dynamics(a: DynamicsBenchArgs) -> anyhow::Result<ExitCode> {
    tagloop::limits::count_in_range("--steps", a.steps as u64, 1, 1_000_000_000)?;
    tagloop::limits::count_in_range("--repeats", a.repeats as u64, 1, 1000)?;
    let af = Airframe::default_model()?;
    let m = QuadModel::new(&af);
    let wrench = Vector4::new(af.mass_kg * af.gravity_mps2, 0.001, -0.001, 0.0001);
    let mut rates = Vec::with_capacity(a.repeats);
    let mut checksum = 0.0;
    for _ in 0..a.repeats {
        let mut s = QuadState::at_rest(Vector3::new(0.0, 0.0, -3.0), 0.0, af.hover_pwm());
        let t0 = Instant::now();
        for _ in 0..a.steps {
            s = m.step_wrench(&s, &wrench, Vector3::zeros(), 1e-4).0;
        }
        let dt = t0.elapsed().as_secs_f64();
        checksum += s.x.sum();
        rates.push(a.steps as f64 / dt);
    }
    let rates = Sorted::finite(rates);
    let (Some(median), Some(min), Some(max)) = (rates.median(), rates.min(), rates.max()) else {
        anyhow::bail!("no repetition gave a finite rate");
    };
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "steps": a.steps, "repeats": rates.len(), "steps_per_s_median": median,
                "ns_per_step_median": 1e9 / median, "steps_per_s_min": min,
                "steps_per_s_max": max, "checksum": checksum,
            })
        );
    } else {
        println!(
            "RK4 step with mixer: median {:.2} M steps/s ({:.0} ns/step) over {} repeats of {} steps",
            median / 1e6,
            1e9 / median,
            rates.len(),
            a.steps
        );
    }
    Ok(ExitCode::SUCCESS)
}
