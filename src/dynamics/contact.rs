//! Touchdown: first contact between the quadrotor's feet and the robot's top plate or the ground.
//!
//! Consumes the truth state of both vehicles and the geometry of the landing gear and the plate;
//! produces, at the first integration step where a foot reaches a surface, a [`Touchdown`] with
//! the quantities a landing is judged by (horizontal error to the landing point, speeds relative
//! to the surface, attitude). A landing run ends at first contact, so no contact force enters the
//! RK4 step: a stiff spring-damper would only add a time scale the integrator must resolve, and
//! what happens after the feet touch (bounce, tip-over) is outside what the run reports.

use crate::dynamics::{QuadState, RobotState, PHI, THETA};
use crate::frames;
use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Landing gear: four feet at the corners of a square below the centre of mass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandingGear {
    /// Depth of the feet plane below the centre of mass along body `z`, m.
    pub feet_below_cg_m: f64,
    /// The feet stand at `(+-s, +-s)` in body `x, y`; this is `s`, m.
    pub feet_half_span_m: f64,
}

impl LandingGear {
    /// Feet in the body frame (front-right, back-right, back-left, front-left).
    pub fn feet_body_m(&self) -> [Vector3<f64>; 4] {
        let (s, d) = (self.feet_half_span_m, self.feet_below_cg_m);
        [
            Vector3::new(s, s, d),
            Vector3::new(-s, s, d),
            Vector3::new(-s, -s, d),
            Vector3::new(s, -s, d),
        ]
    }

    /// Feet in NED for the quadrotor's pose: `p + R_b^v f_b` (the transpose of eq. 14's `R_v^b`).
    pub fn feet_ned_m(&self, q: &QuadState) -> [Vector3<f64>; 4] {
        let e = q.euler();
        let r = frames::vehicle_from_body(e.x, e.y, e.z);
        let p = q.position_ned();
        self.feet_body_m().map(|f| p + r * f)
    }
}

/// The robot's top plate: a square of edge `size_m` centred on the tag, its edges along and
/// across the robot's heading, `height_m` above the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plate {
    /// Height of the plate's top above the ground, m.
    pub height_m: f64,
    /// Edge of the square plate, m.
    pub size_m: f64,
}

/// What a foot touched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Surface {
    /// The robot's top plate.
    Plate,
    /// The ground.
    Ground,
}

/// A point's horizontal offset from the plate centre in the robot's frame (forward, right), m.
pub fn offset_in_robot_frame(north_m: f64, east_m: f64, robot: &RobotState) -> Vector2<f64> {
    let d = Vector2::new(north_m - robot.north_m, east_m - robot.east_m);
    let (s, c) = robot.heading_rad.sin_cos();
    // R_v^v1(psi_t): the same yaw rotation the relative-position convention uses.
    Vector2::new(c * d.x + s * d.y, -s * d.x + c * d.y)
}

/// The surface below a horizontal point and its `p_d` coordinate (ground at 0, plate at `-h`).
pub fn surface_below(
    north_m: f64,
    east_m: f64,
    robot: &RobotState,
    plate: &Plate,
) -> (Surface, f64) {
    let o = offset_in_robot_frame(north_m, east_m, robot);
    let half = 0.5 * plate.size_m;
    if o.x.abs() <= half && o.y.abs() <= half {
        (Surface::Plate, -plate.height_m)
    } else {
        (Surface::Ground, 0.0)
    }
}

/// Limits a touchdown must respect to count as landed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TouchdownLimits {
    /// Largest descent speed relative to the plate at contact, m/s.
    pub max_vz_mps: f64,
    /// Largest horizontal speed relative to the plate at contact, m/s.
    pub max_vh_mps: f64,
    /// Largest roll or pitch at contact, rad.
    pub max_tilt_rad: f64,
}

/// The state at first contact.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Touchdown {
    /// Time of first contact, s.
    pub t_s: f64,
    /// What the first foot touched.
    pub surface: Surface,
    /// Horizontal distance from the centre of mass to the landing point (the plate centre), m.
    pub error_m: f64,
    /// The same offset in the robot's frame (forward, right), m.
    pub offset_robot_m: [f64; 2],
    /// Descent speed relative to the touched surface (positive downwards), m/s.
    pub vz_rel_mps: f64,
    /// Horizontal speed relative to the touched surface, m/s.
    pub vh_rel_mps: f64,
    /// Roll at contact, rad.
    pub roll_rad: f64,
    /// Pitch at contact, rad.
    pub pitch_rad: f64,
    /// Every foot is above the plate's footprint at contact.
    pub all_feet_on_plate: bool,
}

impl Touchdown {
    /// Landed: on the plate with all four feet, slowly enough and level enough.
    pub fn landed(&self, lim: &TouchdownLimits) -> bool {
        self.surface == Surface::Plate
            && self.all_feet_on_plate
            && self.vz_rel_mps <= lim.max_vz_mps
            && self.vh_rel_mps <= lim.max_vh_mps
            && self.roll_rad.abs() <= lim.max_tilt_rad
            && self.pitch_rad.abs() <= lim.max_tilt_rad
    }
}

/// The robot's NED velocity (unicycle: speed along its heading), m/s.
fn robot_velocity_ned(robot: &RobotState) -> Vector3<f64> {
    let (s, c) = robot.heading_rad.sin_cos();
    Vector3::new(robot.speed_mps * c, robot.speed_mps * s, 0.0)
}

/// First contact: `Some` when any foot is at or below the surface under it. Call once per
/// integration step after the truth has advanced; the step's penetration depth is at most
/// `|w| dt` (0.3 mm at 0.3 m/s and 1 kHz), below anything the report resolves.
pub fn contact(
    t_s: f64,
    q: &QuadState,
    robot: &RobotState,
    gear: &LandingGear,
    plate: &Plate,
) -> Option<Touchdown> {
    let feet = gear.feet_ned_m(q);
    let (mut on_plate, mut plate_hit, mut ground_hit) = (0, false, false);
    for f in &feet {
        let (surface, d) = surface_below(f.x, f.y, robot, plate);
        let reached = f.z >= d;
        match surface {
            Surface::Plate => {
                on_plate += 1;
                plate_hit |= reached;
            }
            Surface::Ground => ground_hit |= reached,
        }
    }
    // A plate contact wins over a ground contact in the same step: the plate is higher.
    let surface = match (plate_hit, ground_hit) {
        (true, _) => Surface::Plate,
        (false, true) => Surface::Ground,
        (false, false) => return None,
    };
    let p = q.position_ned();
    let o = offset_in_robot_frame(p.x, p.y, robot);
    // The plate moves with the robot; the ground does not.
    let v_surface = match surface {
        Surface::Plate => robot_velocity_ned(robot),
        Surface::Ground => Vector3::zeros(),
    };
    let v_rel = q.velocity_ned() - v_surface;
    Some(Touchdown {
        t_s,
        surface,
        error_m: o.norm(),
        offset_robot_m: [o.x, o.y],
        vz_rel_mps: v_rel.z,
        vh_rel_mps: v_rel.xy().norm(),
        roll_rad: q.x[PHI],
        pitch_rad: q.x[THETA],
        all_feet_on_plate: on_plate == feet.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{U, W};

    const GEAR: LandingGear = LandingGear {
        feet_below_cg_m: 0.1,
        feet_half_span_m: 0.12,
    };
    const PLATE: Plate = Plate {
        height_m: 0.3,
        size_m: 0.6,
    };
    const LIMITS: TouchdownLimits = TouchdownLimits {
        max_vz_mps: 0.5,
        max_vh_mps: 0.5,
        max_tilt_rad: 0.3,
    };

    fn robot(heading_rad: f64, speed_mps: f64) -> RobotState {
        RobotState {
            north_m: 2.0,
            east_m: -1.0,
            speed_mps,
            heading_rad,
        }
    }

    fn quad_at(n: f64, e: f64, d: f64) -> QuadState {
        QuadState::at_rest(Vector3::new(n, e, d), 0.0, 0.5)
    }

    #[test]
    fn feet_hang_below_the_centre_of_mass_when_level() {
        let q = quad_at(0.0, 0.0, -1.0);
        for f in GEAR.feet_ned_m(&q) {
            assert!((f.z - (-0.9)).abs() < 1e-15);
            assert!((f.x.abs() - 0.12).abs() < 1e-15 && (f.y.abs() - 0.12).abs() < 1e-15);
        }
    }

    #[test]
    fn plate_footprint_turns_with_the_robot() {
        let r = robot(std::f64::consts::FRAC_PI_4, 0.0);
        // 0.35 m ahead of the centre along the robot's heading: outside the 0.3 m half edge.
        let (n, e) = (2.0 + 0.35 / 2f64.sqrt(), -1.0 + 0.35 / 2f64.sqrt());
        assert_eq!(surface_below(n, e, &r, &PLATE).0, Surface::Ground);
        // 0.35 m north is 0.247 m ahead and 0.247 m left: inside the rotated square.
        assert_eq!(
            surface_below(2.35, -1.0, &r, &PLATE),
            (Surface::Plate, -0.3)
        );
    }

    #[test]
    fn no_contact_above_the_plate_and_contact_at_its_height() {
        let r = robot(0.0, 0.0);
        // Feet 1 mm above the plate top; the contacts below use 0.5 mm of penetration, as one
        // integration step leaves it.
        assert!(contact(0.0, &quad_at(2.0, -1.0, -0.401), &r, &GEAR, &PLATE).is_none());
        let td = contact(1.5, &quad_at(2.05, -1.0, -0.3995), &r, &GEAR, &PLATE).expect("contact");
        assert_eq!(td.surface, Surface::Plate);
        assert!(td.all_feet_on_plate && td.landed(&LIMITS));
        assert!((td.error_m - 0.05).abs() < 1e-12 && (td.offset_robot_m[0] - 0.05).abs() < 1e-12);
    }

    #[test]
    fn beside_the_plate_the_feet_reach_the_ground() {
        let r = robot(0.0, 0.0);
        // Centre 1 m east of the plate: passes the plate height without contact.
        assert!(contact(0.0, &quad_at(2.0, 0.0, -0.4), &r, &GEAR, &PLATE).is_none());
        let td = contact(0.0, &quad_at(2.0, 0.0, -0.1), &r, &GEAR, &PLATE).expect("ground");
        assert_eq!(td.surface, Surface::Ground);
        assert!(!td.landed(&LIMITS));
    }

    #[test]
    fn a_foot_over_the_edge_is_not_a_landing() {
        let r = robot(0.0, 0.0);
        // Centre 0.25 m right of the plate centre: two feet at 0.37 m, beyond the 0.3 m edge.
        let td = contact(0.0, &quad_at(2.0, -0.75, -0.3995), &r, &GEAR, &PLATE).expect("contact");
        assert_eq!(td.surface, Surface::Plate);
        assert!(!td.all_feet_on_plate && !td.landed(&LIMITS));
    }

    #[test]
    fn speeds_are_relative_to_the_moving_plate() {
        // Robot heading east at 1 m/s; quadrotor matching it and descending at 0.2 m/s.
        let r = robot(std::f64::consts::FRAC_PI_2, 1.0);
        let mut q = quad_at(2.0, -1.0, -0.3995);
        q.x[crate::dynamics::PSI] = std::f64::consts::FRAC_PI_2;
        q.x[U] = 1.0; // body forward = east
        q.x[W] = 0.2;
        let td = contact(0.0, &q, &r, &GEAR, &PLATE).expect("contact");
        assert!(td.vh_rel_mps < 1e-12, "vh {}", td.vh_rel_mps);
        assert!((td.vz_rel_mps - 0.2).abs() < 1e-12);
        // Hovering still over the moving plate: 1 m/s horizontal slip, not landed.
        let td = contact(0.0, &quad_at(2.0, -1.0, -0.3995), &r, &GEAR, &PLATE).expect("contact");
        assert!((td.vh_rel_mps - 1.0).abs() < 1e-12 && !td.landed(&LIMITS));
    }
}
