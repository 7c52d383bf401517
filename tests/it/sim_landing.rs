//! Landing across the stages: the supervisor in the command stage, the nested tags of the
//! landing pad, the contact check that ends the run. The `truth` detector keeps these cheap
//! (no rendering); the AprilTag path of the same scenarios is covered by the goldens and the
//! Monte Carlo batches of docs/landing.md.

use tagloop::control::landing::Phase;
use tagloop::sim::{self, Scenario, Sim, SimOptions};

fn land(name: &str) -> Scenario {
    let mut s = Scenario::resolve(name).expect("embedded landing scenario");
    s.detector.name = "truth".parse().expect("detector");
    s
}

fn landing_of(res: &sim::SimResult) -> &sim::landing::LandingMetrics {
    res.metrics.landing.as_ref().expect("landing metrics")
}

#[test]
fn land_touches_down_on_the_plate_centre() {
    let res = sim::run(land("land"), SimOptions::default()).expect("sim");
    let l = landing_of(&res);
    assert!(l.landed, "outcome: {}", l.outcome);
    assert_eq!((l.attempts, l.ekf_reinits), (1, 0));
    // The landing target is 3 cm at p95 with the rendered tags; the truth detector's 0.1 px
    // corner noise leaves well under that.
    assert!(
        l.touchdown_error_m < 0.03,
        "error {} m",
        l.touchdown_error_m
    );
    // Drag-free, the touchdown is the final segment's 0.2 m/s, give or take the rate loop's
    // error. In the shipped air, ground effect adds thrust in the last rotor radius over the
    // plate: it can only slow the touchdown, never reverse it.
    let mut still = land("land");
    still.models.airframe = Some(crate::support::golden::reference_airframe());
    still.models.estimator = Some(crate::support::golden::reference_estimator());
    let r = sim::run(still, SimOptions::default()).expect("drag-free sim");
    let vz_ref = landing_of(&r).touchdown_vz_mps;
    assert!((vz_ref - 0.2).abs() < 0.05, "drag-free vz {vz_ref}");
    assert!(
        l.touchdown_vz_mps > 0.0 && l.touchdown_vz_mps < vz_ref,
        "vz {} m/s in ground effect, {vz_ref} m/s drag-free",
        l.touchdown_vz_mps
    );
    assert!(l.touchdown_vh_mps < 0.1, "vh {}", l.touchdown_vh_mps);
    // The run ended at contact: the log stops within one IMU period of the touchdown.
    let last = res.log.last().expect("log").t_s;
    assert!(
        l.time_to_land_s < res.scenario.duration_s && (l.time_to_land_s - last).abs() < 0.02,
        "touchdown {} s, last row {last} s",
        l.time_to_land_s
    );
    // Vision to the end: the tracker was still fusing the nested tag below 0.3 m.
    let low_fix = res
        .log
        .iter()
        .any(|r| -r.truth_x[2] < 0.3 && r.center_nis.is_finite());
    assert!(low_fix, "no camera update below 0.3 m");
}

#[test]
fn contact_ends_a_stepped_run_with_the_touchdown_state() {
    let mut sim = Sim::new(
        land("land-moving"),
        sim::Models::for_scenario(&land("land-moving")).expect("models"),
        SimOptions::default(),
    )
    .expect("sim");
    while !sim.finished() {
        sim.step().expect("step");
    }
    assert!(sim.touched_down(), "finished without touchdown");
    let l = sim.landing().expect("landing run");
    let td = l.touchdown().expect("touchdown");
    // The touchdown is the state after the step that reached the plate.
    assert!((td.t_s - sim.time_s()).abs() < 1e-9);
    assert!(td.t_s < sim.scenario.duration_s - 1.0);
    assert!(td.all_feet_on_plate, "{td:?}");
    // On the moving plate the relative horizontal speed is small, not the robot's 1 m/s.
    assert!(td.vh_rel_mps < 0.2, "{td:?}");
    assert_eq!(l.phases().last().map(|p| p.1), Some(Phase::Final));
}

#[test]
fn a_tag_lost_during_the_descent_aborts_climbs_and_lands_on_the_second_attempt() {
    let mut s = land("land");
    // The descent starts near 1.8 s; at 3 s the quadrotor is still ~2 m up, far above the
    // commit height, and the 1 s blackout is twice the supervisor's lost timeout.
    let sup = s.landing.expect("landing").supervisor;
    assert!(1.0 > 1.5 * sup.lost_timeout_s);
    s.camera.blackout_s = vec![[3.0, 4.0]];
    let res = sim::run(s, SimOptions::default()).expect("sim");
    let l = landing_of(&res);
    let phases: Vec<Phase> = res
        .landing
        .as_ref()
        .expect("record")
        .phases()
        .iter()
        .map(|p| p.1)
        .collect();
    assert_eq!(
        phases,
        [
            Phase::Settle,
            Phase::Descend,
            Phase::Climb,
            Phase::Settle,
            Phase::Descend,
            Phase::Final
        ],
        "phases"
    );
    assert_eq!(l.attempts, 2);
    assert!(l.landed, "outcome: {}", l.outcome);
    // The climb went back up towards climb_height_m before the second descent.
    let t_abort = res
        .landing
        .as_ref()
        .and_then(|r| r.phases().iter().find(|p| p.1 == Phase::Climb).map(|p| p.0))
        .expect("abort time");
    let h_after = res
        .log
        .iter()
        .filter(|r| r.t_s > t_abort)
        .map(|r| -r.truth_x[2])
        .fold(f64::MIN, f64::max);
    assert!(h_after > sup.climb_height_m - 0.3, "climbed to {h_after} m");
}

#[test]
fn a_run_that_never_touches_down_says_why() {
    let mut s = land("land");
    s.duration_s = 5.0;
    let res = sim::run(s, SimOptions::default()).expect("sim");
    let l = landing_of(&res);
    assert!(!l.landed && l.touchdown_error_m.is_nan());
    assert!(
        l.outcome.starts_with("no touchdown by 5.0 s"),
        "{}",
        l.outcome
    );
    let json = serde_json::to_value(&res.metrics).expect("json");
    for key in [
        "landed",
        "attempts",
        "touchdown_error_m",
        "touchdown_vz_mps",
        "touchdown_vh_mps",
        "time_to_land_s",
    ] {
        assert!(json.get(key).is_some(), "--json key {key}");
    }
}
