//! Truth-model checks against closed-form physics.

use nalgebra::{Vector3, Vector4};
use tagloop::dynamics::*;
use tagloop::params;

/// The reference's drag-free airframe: these checks are of eqs. (16)-(19) as printed.
fn model() -> (Airframe, QuadModel) {
    let a = Airframe::reference_model().expect("embedded reference airframe");
    let m = QuadModel::new(&a);
    (a, m)
}

fn run(model: &QuadModel, s0: QuadState, pwm: Vector4<f64>, dt: f64, t_end: f64) -> QuadState {
    let n = (t_end / dt).round() as usize;
    let input = StepInput {
        pwm_cmd: pwm,
        ..Default::default()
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
    a.motor_time_constant_down_s = 0.05;
    let m = QuadModel::new(&a);
    let s0 = QuadState::at_rest(Vector3::new(0.0, 0.0, -10.0), 0.0, 0.0);
    let s = run(&m, s0, Vector4::repeat(1.0), 1e-3, 0.05);
    // After one time constant a first-order lag reaches 1 - 1/e.
    let expected = 1.0 - (-1.0f64).exp();
    assert!((s.motors - Vector4::repeat(expected)).abs().max() < 1e-9);
}

/// The shipped airframe's motors, stepped up and down: the thrust reaches `1 - 1/e` of the
/// step after the rising and the falling time constant respectively.
#[test]
fn shipped_motor_lag_step_response_has_its_time_constants() {
    let a = Airframe::default_model().expect("airframe");
    let m = QuadModel::new(&a);
    let dt = 1e-4;
    for (from, to, tau) in [
        (0.2, 0.8, a.motor_time_constant_s),
        (0.8, 0.2, a.motor_time_constant_down_s),
    ] {
        assert!(tau > 0.0);
        let s0 = QuadState::at_rest(Vector3::new(0.0, 0.0, -50.0), 0.0, from);
        let s = run(&m, s0, Vector4::repeat(to), dt, tau);
        let reached = (s.motors[0] - from) / (to - from);
        // RK4 on a linear ODE: relative error ~ (dt / tau)^4 / 120, far below 1e-9.
        let expected = 1.0 - (-1.0f64).exp();
        assert!(
            (reached - expected).abs() < 1e-9,
            "tau {tau}: reached {reached}, expected {expected}"
        );
        // And the settled thrust is the commanded one (no steady-state error).
        let s = run(&m, s0, Vector4::repeat(to), dt, 20.0 * tau);
        assert!((s.motors[0] - to).abs() < 1e-8);
    }
}

/// Terminal velocity from the drag law `F = D s v + c v^2` (body axes, level, rotors at hover
/// speed): a constant horizontal push `F` settles at `v = (-D + sqrt(D^2 + 4 c F)) / (2 c)`;
/// a free fall with the motors off (no rotor drag) at `v = sqrt(m g / c_z)`.
#[test]
fn drag_gives_the_terminal_velocity_of_its_formula() {
    let a = Airframe::default_model().expect("airframe");
    let mut a_no_ge = a.clone();
    a_no_ge.aero.ground_effect = false;
    let m = QuadModel::new(&a_no_ge);
    let hover = a.hover_pwm();
    let push_n = 2.0;
    let input = StepInput {
        pwm_cmd: Vector4::repeat(hover),
        disturbance_ned_n: Vector3::new(push_n, 0.0, 0.0),
        ..Default::default()
    };
    let mut s = QuadState::at_rest(Vector3::new(0.0, 0.0, -10.0), 0.0, hover);
    for _ in 0..60_000 {
        s = m.rk4_step(&s, &input, 1e-3);
    }
    let (d, c) = (
        a.aero.rotor_drag_n_per_mps[0],
        a.aero.frame_drag_n_per_mps2[0],
    );
    let v_t = (-d + (d * d + 4.0 * c * push_n).sqrt()) / (2.0 * c);
    // 60 s is > 20 time constants m / (D + 2 c v) of the approach: the residual is below 1e-6.
    assert!(
        (s.x[U] - v_t).abs() < 1e-6,
        "u {} vs terminal {v_t} m/s",
        s.x[U]
    );
    assert!(s.x[W].abs() < 1e-9 && s.x[THETA].abs() < 1e-12);

    // Motors off, falling: only the frame's quadratic drag acts along z.
    let input = StepInput::default();
    let mut s = QuadState::at_rest(Vector3::new(0.0, 0.0, -1e4), 0.0, 0.0);
    for _ in 0..60_000 {
        s = m.rk4_step(&s, &input, 1e-3);
    }
    let v_t = (a.mass_kg * a.gravity_mps2 / a.aero.frame_drag_n_per_mps2[2]).sqrt();
    assert!(
        (s.x[W] - v_t).abs() < 1e-6,
        "w {} vs terminal {v_t} m/s",
        s.x[W]
    );
    // A wind the vehicle drifts with exerts no drag: hovering in a steady 3 m/s wind, the
    // body's air-relative speed tends to zero, so its ground speed tends to the wind's.
    let input = StepInput {
        pwm_cmd: Vector4::repeat(hover),
        wind_ned_mps: Vector3::new(0.0, 3.0, 0.0),
        ..Default::default()
    };
    let mut s = QuadState::at_rest(Vector3::new(0.0, 0.0, -10.0), 0.0, hover);
    // The approach's time constant is m / D = 5.8 s near the end: 150 s leaves e^-26 of it.
    for _ in 0..150_000 {
        s = m.rk4_step(&s, &input, 1e-3);
    }
    let e = (s.velocity_ned() - input.wind_ned_mps).norm();
    assert!(e < 1e-6, "drifts {e} m/s off the wind");
}

/// Cheeseman-Bennett: `T / T_inf = 1 / (1 - (R / 4 z)^2)` for each rotor, at three heights
/// over the ground and three over the robot's plate, read back from the truth's vertical
/// acceleration of a level airframe with its motors at hover PWM.
#[test]
fn ground_effect_matches_cheeseman_bennett_over_ground_and_plate() {
    let a = Airframe::default_model().expect("airframe");
    assert!(a.aero.ground_effect);
    let m = QuadModel::new(&a);
    let r = a.aero.rotor_radius_m;
    let hover = a.hover_pwm();
    let plate_pd = -0.3;
    for (surface_pd, label) in [(0.0, "ground"), (plate_pd, "plate")] {
        for z_over_r in [0.75, 1.5, 3.0] {
            let z = z_over_r * r;
            let s = QuadState::at_rest(Vector3::new(0.0, 0.0, surface_pd - z), 0.0, hover);
            let input = StepInput {
                pwm_cmd: Vector4::repeat(hover),
                surface_pd_m: [surface_pd; 4],
                ..Default::default()
            };
            let expected = 1.0 / (1.0 - (r / (4.0 * z)).powi(2));
            let ge = m.ground_effect(&s.x, &input.surface_pd_m);
            assert!(
                (ge - Vector4::repeat(expected)).abs().max() < 1e-15,
                "{label}"
            );
            // w' = g - k1 sum(delta) ratio / m: at hover PWM, w' = g (1 - ratio).
            let dx = m.derivative_in(&s.x, &s.motors, &input);
            let ratio = 1.0 - dx[W] / a.gravity_mps2;
            assert!(
                (ratio - expected).abs() < 1e-12,
                "{label} z = {z_over_r} R: {ratio} vs {expected}"
            );
        }
    }
    // A rotor over the plate and the others over the ground: a roll or pitch torque.
    let z = 0.2;
    let s = QuadState::at_rest(Vector3::new(0.0, 0.0, plate_pd - z), 0.0, hover);
    let input = StepInput {
        pwm_cmd: Vector4::repeat(hover),
        surface_pd_m: [plate_pd, 0.0, 0.0, 0.0],
        ..Default::default()
    };
    let dx = m.derivative_in(&s.x, &s.motors, &input);
    // The front rotor lifts more: nose up, positive pitch acceleration.
    assert!(dx[Q] > 0.0 && dx[P].abs() < 1e-12);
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
