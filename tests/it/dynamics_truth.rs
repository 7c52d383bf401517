//! Truth-model checks against closed-form physics.

use nalgebra::{Vector3, Vector4};
use tagloop::dynamics::*;
use tagloop::params;

fn model() -> (Airframe, QuadModel) {
    let a = Airframe::default_model().expect("embedded airframe");
    let m = QuadModel::new(&a);
    (a, m)
}

fn run(model: &QuadModel, s0: QuadState, pwm: Vector4<f64>, dt: f64, t_end: f64) -> QuadState {
    let n = (t_end / dt).round() as usize;
    let input = StepInput {
        pwm_cmd: pwm,
        disturbance_ned_n: Vector3::zeros(),
    };
    (0..n).fold(s0, |s, _| model.rk4_step(&s, &input, dt))
}

#[test]
fn hover_pwm_holds_the_state() {
    let (a, m) = model();
    let pwm = a.hover_pwm();
    let s0 = QuadState::at_rest(Vector3::new(1.0, -2.0, -3.0), 0.7, pwm);
    let s = run(&m, s0, Vector4::repeat(pwm), 1e-3, 10.0);
    // Thrust exactly cancels gravity in exact arithmetic; what is left is round-off
    // (~1e-16 per step x 1e4 steps, growing at most quadratically in position).
    let e = (s.x - s0.x).abs().max();
    assert!(e < 1e-9, "state drifted by {e}");
}

#[test]
fn free_fall_is_g_t_squared_over_two() {
    let (a, m) = model();
    let s0 = QuadState::at_rest(Vector3::new(0.0, 0.0, -100.0), 0.3, 0.0);
    let t = 3.0;
    let s = run(&m, s0, Vector4::zeros(), 1e-3, t);
    // RK4 integrates a quadratic exactly; only round-off remains.
    let expected = -100.0 + a.gravity_mps2 * t * t / 2.0;
    assert!(
        (s.x[PD] - expected).abs() < 1e-9,
        "p_d {} vs {expected}",
        s.x[PD]
    );
    assert!(s.x[PN].abs() < 1e-12 && s.x[PE].abs() < 1e-12);
}

#[test]
fn torque_free_body_conserves_energy_and_momentum() {
    let (mut a, _) = model();
    a.inertia_kgm2 = Some([0.010, 0.016, 0.022]);
    let m = QuadModel::new(&a);
    let mut s0 = QuadState::at_rest(Vector3::zeros(), 0.0, 0.0);
    s0.x[P] = 1.5;
    s0.x[Q] = -0.8;
    s0.x[R] = 0.6;
    let (e0, h0) = (m.rotational_energy(&s0.x), m.angular_momentum(&s0.x));
    let s = run(&m, s0, Vector4::zeros(), 1e-3, 10.0);
    let (e1, h1) = (m.rotational_energy(&s.x), m.angular_momentum(&s.x));
    // RK4's local error is O((|omega| dt)^5) ~ 1e-14 per step, so 1e4 steps stay below 1e-8.
    assert!(((e1 - e0) / e0).abs() < 1e-8, "energy {e0} -> {e1}");
    assert!(((h1 - h0) / h0).abs() < 1e-8, "momentum {h0} -> {h1}");
    // The motion is genuinely non-trivial: the rates have changed.
    assert!((s.x[Q] - s0.x[Q]).abs() > 0.1);
}

#[test]
fn rk4_is_fourth_order() {
    let (a, m) = model();
    let h = a.hover_pwm();
    // A non-trivial manoeuvre: uneven motors give thrust plus roll, pitch and yaw torques.
    let pwm = Vector4::new(h + 0.04, h - 0.03, h - 0.02, h + 0.05);
    let mut s0 = QuadState::at_rest(Vector3::new(0.0, 0.0, -5.0), 0.2, h);
    s0.x[U] = 1.0;
    s0.x[P] = 0.5;
    let t = 1.0;
    let reference = run(&m, s0, pwm, 1e-4, t);
    let coarse = run(&m, s0, pwm, 0.02, t);
    let fine = run(&m, s0, pwm, 0.01, t);
    let e1 = (coarse.x - reference.x).norm();
    let e2 = (fine.x - reference.x).norm();
    let ratio = e1 / e2;
    assert!(
        (12.0..20.0).contains(&ratio),
        "error ratio {ratio} (e1 {e1}, e2 {e2})"
    );
}

#[test]
fn motor_lag_is_first_order() {
    let (mut a, _) = model();
    a.motor_time_constant_s = 0.05;
    let m = QuadModel::new(&a);
    let s0 = QuadState::at_rest(Vector3::new(0.0, 0.0, -10.0), 0.0, 0.0);
    let s = run(&m, s0, Vector4::repeat(1.0), 1e-3, 0.05);
    // After one time constant a first-order lag reaches 1 - 1/e.
    let expected = 1.0 - (-1.0f64).exp();
    assert!((s.motors - Vector4::repeat(expected)).abs().max() < 1e-9);
}

#[test]
fn bad_parameter_files_name_file_and_field() {
    let dir = std::env::temp_dir().join(format!("tagloop-params-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = params::embedded("airframe.toml").unwrap();
    let cases = [
        (
            "string.toml",
            good.replace("mass_kg = 1.0", "mass_kg = \"one\""),
            "mass_kg",
        ),
        (
            "negative.toml",
            good.replace("mass_kg = 1.0", "mass_kg = -1.0"),
            "mass_kg",
        ),
        (
            "nan.toml",
            good.replace("k1_n = 4.905", "k1_n = nan"),
            "k1_n",
        ),
        (
            "weak.toml",
            good.replace("k1_n = 4.905", "k1_n = 2.0"),
            "k1_n",
        ),
        (
            "unknown.toml",
            format!("{good}\nmass_lb = 2.2\n"),
            "mass_lb",
        ),
    ];
    for (name, text, field) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let err = params::load::<Airframe>(&path).expect_err(name).to_string();
        assert!(
            err.contains(name),
            "{name}: error does not name the file: {err}"
        );
        assert!(
            err.contains(field),
            "{name}: error does not name `{field}`: {err}"
        );
    }
    // A key left out takes the shipped value (the file is read over models/airframe.toml).
    let partial = dir.join("partial.toml");
    std::fs::write(&partial, good.replace("mass_kg = 1.0\n", "")).unwrap();
    assert_eq!(
        params::load::<Airframe>(&partial).expect("a partial file"),
        Airframe::default()
    );
    let missing = params::load::<Airframe>(&dir.join("absent.toml"))
        .unwrap_err()
        .to_string();
    assert!(missing.contains("absent.toml"));
    std::fs::remove_dir_all(&dir).ok();
}
