//! granflow-fluid: the gas phase.
//!
//! - [`grid`]: the uniform Cartesian cell grid (2-D or 3-D) every fluid solver stands on.
//! - [`cfd`]: incompressible Navier-Stokes on a staggered grid by the projection method.
//! - [`lbm`]: lattice Boltzmann (D2Q9, D3Q19, D3Q27; BGK and TRT) with bounce-back walls.
//! - [`poisson`]: solvers of the pressure-correction Poisson equation lap(Phi) = rhs behind
//!   one trait: geometric multigrid (red-black Gauss-Seidel V-cycles), multigrid-preconditioned
//!   conjugate gradients, and a direct FFT/DCT solver.

pub mod cfd;
pub mod grid;
pub mod lbm;
pub mod poisson;

pub use grid::Grid;
