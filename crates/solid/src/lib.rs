//! granflow-solid: how the particles are modelled.
//!
//! Soft-sphere DEM (time driven), after the lecture's section 1A: Newton's equations of
//! motion for spheres, integrated with velocity Verlet, with contact forces from a
//! spring-dashpot (linear or Hertzian) and Coulomb-limited tangential springs
//! (Cundall & Strack 1979), electrostatic and van der Waals pair forces, gravity and plane
//! walls that may vibrate.
//!
//! - [`particles`]: struct-of-arrays particle state
//! - [`contact`]: normal and tangential contact laws
//! - [`long_range`]: Coulomb and van der Waals pair forces with cutoffs
//! - [`walls`]: plane walls and their prescribed motion
//! - [`neighbour`]: linked cells and the Verlet list with contact history
//! - [`dem`]: the stepper
//! - [`lanes`]: the contact pairs four at a time (the stepper's pair loop)
//! - [`diagnostics`]: energies and momenta
//!
//! Hard-sphere event-driven dynamics, after the lecture's section 1B: [`hard`].

pub mod contact;
pub mod dem;
pub mod diagnostics;
pub mod hard;
pub mod lanes;
pub mod long_range;
pub mod neighbour;
pub mod particles;
pub mod walls;

pub use contact::{ContactModel, Hertz, LinearDamping, LinearSpringDashpot};
pub use dem::{ContactStats, Dem, DemSettings};
pub use long_range::{Coulomb, LongRange, VanDerWaals};
pub use particles::Particles;
pub use walls::{PlaneWall, WallMotion};
