//! granflow-cases: from case files to results.
//!
//! - [`config`]: the TOML case schema, `--set` overrides and input checks
//! - [`fluid_config`]: the `[grid]` and `[fluid]` sections of CFD cases
//! - [`fluid_run`]: the CFD run driver (fields as VTK image data, centreline samples)
//! - [`lbm_run`]: the lattice Boltzmann run driver (SI to lattice units, limits, outputs)
//! - [`hard_run`]: the hard-sphere event-driven run driver (packing, outputs at fixed times)
//! - [`cfdem_run`]: unresolved CFD-DEM (fluidized and fixed beds: pressure drop, bed height, u_mf)
//! - [`drag_run`]: resolved drag in periodic arrays of spheres (IBM or LBM bounce-back)
//! - [`build`]: scenario builders (walls, placement, pouring) and derived quantities
//! - [`lammps`]: LAMMPS `atom_style sphere` data files as start states
//! - [`run`]: the run driver and its outputs (summary.json, series.csv, VTK, checkpoints)
//! - [`checkpoint`]: bit-exact restart files
//! - [`probes`]: measurements reported as named results
//! - [`output`]: VTK XML writers
//! - [`vibrated`]: the vibrated container and the diagnostics of vibrated beds
//! - [`validation`]: validation cases with references, tolerances and sources

pub mod bubbles;
pub mod build;
pub mod cfdem_run;
pub mod checkpoint;
pub mod config;
pub mod drag_run;
pub mod fluid_config;
pub mod fluid_run;
pub mod hard_run;
pub mod lammps;
pub mod lbm_run;
pub mod output;
pub mod probes;
pub mod run;
pub mod validation;
pub mod vibrated;

pub use config::{Case, parse_case};
pub use run::{Observer, Outcome, Progress, Quiet, RunOptions, Status, run_case};
