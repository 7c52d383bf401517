//! One RK4 step of the 12-state truth model including the mixer inverse (target: >= 2 M
//! steps/s on one core, i.e. <= 500 ns per step).
// criterion_group! defines public functions without doc comments.
#![allow(missing_docs)]

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::{Vector3, Vector4};
use tagloop::dynamics::{Airframe, QuadModel, QuadState};

fn rk4_step(c: &mut Criterion) {
    let a = Airframe::default_model().expect("embedded airframe");
    let m = QuadModel::new(&a);
    let mut s = QuadState::at_rest(Vector3::new(0.0, 0.0, -3.0), 0.1, a.hover_pwm());
    s.x[tagloop::dynamics::P] = 0.2;
    let wrench = Vector4::new(a.mass_kg * a.gravity_mps2, 0.01, -0.02, 0.001);
    c.bench_function("rk4_step_with_mixer", |b| {
        b.iter(|| {
            let (next, cmd) =
                m.step_wrench(black_box(&s), black_box(&wrench), Vector3::zeros(), 1e-3);
            black_box((next, cmd))
        })
    });
}

criterion_group!(benches, rk4_step);
criterion_main!(benches);
