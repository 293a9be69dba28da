//! granflow-core: the pieces every module shares.
//!
//! - [`Vec3`]: the 3-vector of all kinematics (glam `DVec3`, f64), SI units throughout.
//! - [`Domain`]: the simulation box, its periodic directions and minimum-image geometry.
//! - [`Error`]: the one error type for user input and for runs that have to stop.

pub mod domain;
pub mod error;

pub use domain::{Axis, Domain, Face};
pub use error::{Error, Result};
pub use glam::DVec3 as Vec3;

/// Standard gravity, m/s^2 (CGPM 1901), used to turn a vibration amplitude into Gamma.
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// Vacuum permittivity epsilon_0, F/m (CODATA 2018).
pub const VACUUM_PERMITTIVITY: f64 = 8.854_187_812_8e-12;
