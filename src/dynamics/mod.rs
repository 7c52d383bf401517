//! Truth dynamics: the 6-DOF rigid body of eqs. (16)-(19), the motor mixer of section 3 and
//! the ground robot of section 7.6.
//!
//! Consumes PWM commands (from the controller through [`Mixer::pwm_for`]) and the robot's
//! trajectory profile; produces the truth state of both vehicles at the integration rate.

pub mod airframe;
pub mod contact;
pub mod quad;
pub mod robot;
pub mod wind;

pub use airframe::{Aero, AeroModel, Airframe, Mixer, MotorCommand, BACK, FRONT, LEFT, RIGHT};
pub use quad::{
    QuadModel, QuadState, State, StepInput, N_X, P, PD, PE, PHI, PN, PSI, Q, R, THETA, U, V, W,
};
pub use robot::{Profile, Robot, RobotInput, RobotState};
