//! The closed loop in a steady mean wind: the position loops' integrators carry the drag.
//!
//! The claim is the controller's, so its loops take the truth (position, attitude, heading,
//! altitude) and the `truth` detector (analytic corners plus 0.1 px noise) stands in for the
//! rendered camera; the air and the airframe are the shipped ones (rotor and frame drag).
//! What the estimator makes of a steady wind is in docs/aerodynamics.md.

use tagloop::dynamics::wind::{Turbulence, WindSetup};
use tagloop::dynamics::Airframe;
use tagloop::sim::{self, InputSource, Scenario, SimOptions};

/// Hovering over the parked robot in a 3 m/s wind from the east, without turbulence.
///
/// Still over the ground, the vehicle's air-relative velocity is the wind reversed, so the
/// airframe's drag (`-(D + c |v_a|) v_a` per unit mass) pushes it downwind with
/// `a = (D/m + 3 c/m) 3` = 0.63 m/s^2. A PD loop would hold it `a / k_p` = 14 cm downwind
/// (`k_p` = 4.6 s^-2); the integrator (root at 0.1 omega_n = 0.21 s^-1, a 4.7 s time
/// constant) takes that offset out: 30 s after the start the PD part's 14 cm has decayed by
/// e^-6, and the loop's mean output equals the drag it carries.
#[test]
fn the_position_integrators_carry_a_steady_wind() {
    let mut s = Scenario::resolve("hover").expect("embedded scenario");
    s.duration_s = 40.0;
    s.detector.name = tagloop::detect::DetectorKind::Truth;
    s.control.position_source = InputSource::Truth;
    s.control.attitude_source = InputSource::Truth;
    s.control.altitude_source = InputSource::Truth;
    s.control.heading_source = InputSource::Truth;
    s.wind = WindSetup {
        speed_mps: 3.0,
        from_deg: 90.0,
        turbulence: Turbulence::None,
    };
    let res = sim::run(s, SimOptions::default()).expect("run");
    assert_eq!(res.metrics.nan, 0);

    let af = Airframe::default_model().expect("shipped airframe");
    let w = 3.0;
    // Along body y (the wind is across the nose: the hover holds the robot's heading, north).
    let drag_mps2 =
        (af.aero.rotor_drag_n_per_mps[1] + af.aero.frame_drag_n_per_mps2[1] * w) * w / af.mass_kg;
    let kp = res.gains.y.gains.kp;
    let pd_offset_m = drag_mps2 / kp;
    assert!(pd_offset_m > 0.1, "a PD loop's offset {pd_offset_m} m");

    let tail: Vec<_> = res.log.iter().filter(|r| r.t_s >= 30.0).collect();
    assert!(tail.len() > 100, "{} rows in the last 10 s", tail.len());
    let n = tail.len() as f64;
    let mean =
        |f: &dyn Fn(&tagloop::sim::LogRow) -> f64| tail.iter().map(|r| f(r)).sum::<f64>() / n;
    let ex = mean(&|r| r.truth_x[0]);
    let ey = mean(&|r| r.truth_x[1]);
    // With truth inputs nothing but the integrator's decay is left (0.14 m e^-6 = 0.3 mm);
    // 5 mm is a thirtieth of the PD loop's offset.
    assert!(
        ex.hypot(ey) < 0.005,
        "mean offset ({ex:.4}, {ey:.4}) m in the wind; a PD loop would hold {pd_offset_m:.3} m"
    );
    // The wind blows west (-east = -y in vehicle-1 at heading north), so the loop pushes
    // east: the mean commanded u_y equals the drag. The tilt into the wind (0.064 rad, cos =
    // 0.998) and the rotors' thrust share (drag ~ sqrt(T / T_hover), T up by 0.2 %) move it
    // by well under 1 %; 3 % bounds it.
    let uy = mean(&|r| r.control.u_xyz[1]);
    let ux = mean(&|r| r.control.u_xyz[0]);
    assert!(
        (uy - drag_mps2).abs() < 0.03 * drag_mps2,
        "mean u_y {uy:.3} m/s^2 against the drag {drag_mps2:.3}"
    );
    assert!(
        ux.abs() < 0.03 * drag_mps2,
        "mean u_x {ux:.3} m/s^2 across the wind"
    );
}
