//! The `[grid]` and `[fluid]` sections of a case: the gas phase in SI units.
//!
//! ```toml
//! [grid]
//! cells = [128, 128]            # 2-D (or [nx, ny, nz] for 3-D), filling domain.lo..domain.hi
//!
//! [fluid]
//! solver = "cfd"
//! density = 1.0                 # kg/m^3
//! viscosity = 0.01              # kinematic, m^2/s
//! convection = "central"        # or "upwind", "minmod", "van-leer", "superbee", "mc"
//! time_scheme = "euler"         # or "rk3"
//!
//! [fluid.boundary.yhi]          # xlo, xhi, ylo, yhi, zlo, zhi
//! kind = "no-slip"              # "free-slip", "inflow", "outflow", "periodic"
//! velocity = [1.0, 0.0, 0.0]    # m/s (moving wall, inflow)
//! ```
//! Faces not listed are periodic where `domain.periodic` says so and resting no-slip walls
//! elsewhere.

use crate::config::{Case, finite3, non_negative, positive};
use granflow_core::{Error, Face, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// cells per axis: two numbers for a 2-D grid (x, y), three for 3-D
    #[serde(default)]
    pub cells: Vec<usize>,
    /// cell size per axis, m: optional, checked against (domain.hi - domain.lo) / cells
    pub spacing: Option<Vec<f64>>,
    /// drag arrays: resolution, particle diameters per cell (instead of cells)
    pub d_over_dx: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidConfig {
    /// "cfd" (staggered-grid Navier-Stokes, projection method)
    pub solver: String,
    /// kg/m^3
    pub density: f64,
    /// kinematic viscosity nu, m^2/s
    pub viscosity: f64,
    /// kinematic bulk viscosity, m^2/s
    #[serde(default)]
    pub bulk_viscosity: f64,
    /// convection scheme: "central", "upwind", "minmod", "van-leer", "superbee", "mc"
    #[serde(default = "default_convection")]
    pub convection: String,
    /// "euler" or "rk3"
    #[serde(default = "default_time_scheme")]
    pub time_scheme: String,
    /// mean pressure gradient G driving a periodic flow (body force -G), Pa/m
    #[serde(default)]
    pub pressure_gradient: [f64; 3],
    /// include domain.gravity as a body force
    #[serde(default)]
    pub gravity: bool,
    /// velocity scale of the Reynolds and Courant numbers, m/s (default: the largest
    /// boundary or initial speed)
    pub reference_velocity: Option<f64>,
    /// length scale of the Reynolds number, m (default: the shortest side of the domain)
    pub reference_length: Option<f64>,
    #[serde(default)]
    pub poisson: PoissonConfig,
    #[serde(default)]
    pub initial: InitialConfig,
    /// per-face boundary conditions, keyed xlo, xhi, ylo, yhi, zlo, zhi
    #[serde(default)]
    pub boundary: BTreeMap<String, FluidBoundaryConfig>,
    /// write the velocity on the two centrelines at Ghia, Ghia & Shin's (1982) 17 points
    #[serde(default)]
    pub centrelines: bool,
    /// lattice Boltzmann only: "d2q9" (2-D default), "d3q19" (3-D default) or "d3q27"
    pub lattice: Option<String>,
    /// lattice Boltzmann only: "trt" (default), "bgk" or "regularized" (Latt & Chopard 2006)
    pub collision: Option<String>,
    /// lattice Boltzmann only: TRT magic parameter Lambda, 3/16 (default) or 1/4 or any > 0
    pub magic: Option<f64>,
    /// lattice Boltzmann only: "f64" (default) or "f32"
    pub precision: Option<String>,
    /// lattice Boltzmann only: lattice Mach number U dt / (dx c_s) that sets the time step
    /// (default 0.05 when neither fluid.tau nor run.dt is given)
    pub mach: Option<f64>,
    /// lattice Boltzmann only: relaxation time tau that sets the time step
    pub tau: Option<f64>,
    /// lattice Boltzmann only: refuse a Mach number above 0.1 or tau too close to 1/2
    /// (default true)
    pub check_lattice_limits: Option<bool>,
    /// lattice Boltzmann only: solid obstacles (cells whose centre lies inside are solid,
    /// halfway bounce-back on their faces)
    #[serde(default)]
    pub obstacles: Vec<ObstacleConfig>,
}

/// A solid obstacle of a lattice Boltzmann case, SI units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleConfig {
    /// "box" (lo, hi), "sphere" (centre, radius) or "cylinder" (centre, radius; axis along z)
    pub shape: String,
    /// m
    pub lo: Option<[f64; 3]>,
    /// m
    pub hi: Option<[f64; 3]>,
    /// m
    pub centre: Option<[f64; 3]>,
    /// m
    pub radius: Option<f64>,
}

impl ObstacleConfig {
    /// Whether the point `x` (m) lies inside.
    pub fn contains(&self, x: [f64; 3]) -> bool {
        match self.shape.as_str() {
            "box" => {
                let (lo, hi) = (self.lo.unwrap_or_default(), self.hi.unwrap_or_default());
                (0..3).all(|a| x[a] >= lo[a] && x[a] <= hi[a])
            }
            shape => {
                let c = self.centre.unwrap_or_default();
                let r = self.radius.unwrap_or_default();
                let axes = if shape == "sphere" { 3 } else { 2 };
                (0..axes).map(|a| (x[a] - c[a]).powi(2)).sum::<f64>() <= r * r
            }
        }
    }
}

pub const LBM_KEYS: &[&str] = &[
    "lattice",
    "collision",
    "magic",
    "precision",
    "mach",
    "tau",
    "check_lattice_limits",
];
pub const LATTICES: &[&str] = &["d2q9", "d3q19", "d3q27"];
pub const COLLISIONS: &[&str] = &["trt", "bgk", "regularized"];
pub const PRECISIONS: &[&str] = &["f64", "f32"];

fn default_convection() -> String {
    "central".into()
}
fn default_time_scheme() -> String {
    "euler".into()
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoissonConfig {
    /// "multigrid", "mgpcg" or "fft"
    #[serde(default = "default_poisson_solver")]
    pub solver: String,
    /// largest |div u| left after a projection, 1/s (default 1e-6 U/h)
    pub tolerance: Option<f64>,
    #[serde(default = "default_poisson_iterations")]
    pub max_iterations: usize,
    /// smoothing sweeps before and after the coarse-grid correction
    #[serde(default = "default_smooth")]
    pub pre_smooth: usize,
    #[serde(default = "default_smooth")]
    pub post_smooth: usize,
}

fn default_poisson_solver() -> String {
    "multigrid".into()
}
fn default_poisson_iterations() -> usize {
    200
}
fn default_smooth() -> usize {
    1
}

impl Default for PoissonConfig {
    fn default() -> Self {
        PoissonConfig {
            solver: default_poisson_solver(),
            tolerance: None,
            max_iterations: default_poisson_iterations(),
            pre_smooth: default_smooth(),
            post_smooth: default_smooth(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialConfig {
    /// "uniform" (the velocity below) or "taylor-green" (amplitude velocity[0], one
    /// wavelength across the domain in x and y)
    #[serde(default = "default_initial")]
    pub kind: String,
    /// m/s
    #[serde(default)]
    pub velocity: [f64; 3],
}

fn default_initial() -> String {
    "uniform".into()
}

impl Default for InitialConfig {
    fn default() -> Self {
        InitialConfig {
            kind: default_initial(),
            velocity: [0.0; 3],
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidBoundaryConfig {
    /// "no-slip", "free-slip", "inflow", "outflow" or "periodic"
    pub kind: String,
    /// wall velocity (tangential) or inflow velocity, m/s
    #[serde(default)]
    pub velocity: [f64; 3],
    /// outflow pressure, Pa
    #[serde(default)]
    pub pressure: f64,
}

pub const BOUNDARY_KINDS: &[&str] = &["no-slip", "free-slip", "inflow", "outflow", "periodic"];
pub const POISSON_SOLVERS: &[&str] = &["multigrid", "mgpcg", "fft"];
pub const CONVECTION: &[&str] = &["central", "upwind", "minmod", "van-leer", "superbee", "mc"];
pub const TIME_SCHEMES: &[&str] = &["euler", "rk3"];
pub const INITIAL_KINDS: &[&str] = &["uniform", "taylor-green"];

pub(crate) fn one_of(key: &str, value: &str, allowed: &[&str]) -> Result<()> {
    if allowed.contains(&value) {
        Ok(())
    } else {
        Err(Error::input(
            key,
            format!("\"{value}\""),
            format!("expected one of {}", allowed.join(", ")),
        ))
    }
}

impl FluidConfig {
    pub fn validate(&self, case: &Case) -> Result<()> {
        one_of("fluid.solver", &self.solver, &["cfd", "lbm"])?;
        let lbm = self.solver == "lbm";
        let lbm_set = [
            self.lattice.is_some(),
            self.collision.is_some(),
            self.magic.is_some(),
            self.precision.is_some(),
            self.mach.is_some(),
            self.tau.is_some(),
            self.check_lattice_limits.is_some(),
        ];
        if !lbm && !self.obstacles.is_empty() {
            return Err(Error::input(
                "fluid.obstacles",
                "(set)",
                "obstacles need fluid.solver = \"lbm\"",
            ));
        }
        for (k, o) in self.obstacles.iter().enumerate() {
            let key = format!("fluid.obstacles[{k}]");
            one_of(
                &format!("{key}.shape"),
                &o.shape,
                &["box", "sphere", "cylinder"],
            )?;
            if o.shape == "box" {
                let (Some(lo), Some(hi)) = (o.lo, o.hi) else {
                    return Err(Error::input(
                        format!("{key}.lo"),
                        "(missing)",
                        "a box needs lo and hi (m)",
                    ));
                };
                finite3(&format!("{key}.lo"), lo)?;
                finite3(&format!("{key}.hi"), hi)?;
            } else {
                let (Some(c), Some(r)) = (o.centre, o.radius) else {
                    return Err(Error::input(
                        format!("{key}.centre"),
                        "(missing)",
                        format!("a {} needs centre (m) and radius (m)", o.shape),
                    ));
                };
                finite3(&format!("{key}.centre"), c)?;
                positive(&format!("{key}.radius"), r)?;
            }
        }
        if !lbm && let Some(i) = lbm_set.iter().position(|&b| b) {
            return Err(Error::input(
                format!("fluid.{}", LBM_KEYS[i]),
                "(set)",
                "a lattice Boltzmann key: it needs fluid.solver = \"lbm\"",
            ));
        }
        if let Some(l) = &self.lattice {
            one_of("fluid.lattice", l, LATTICES)?;
        }
        if let Some(c) = &self.collision {
            one_of("fluid.collision", c, COLLISIONS)?;
        }
        if let Some(p) = &self.precision {
            one_of("fluid.precision", p, PRECISIONS)?;
        }
        if let Some(m) = self.magic {
            positive("fluid.magic", m)?;
            if let Some(c) = self.collision.as_deref().filter(|c| *c != "trt") {
                return Err(Error::input(
                    "fluid.magic",
                    m,
                    format!("the magic parameter belongs to collision = \"trt\", not \"{c}\""),
                ));
            }
        }
        if let Some(m) = self.mach {
            positive("fluid.mach", m)?;
        }
        if let Some(t) = self.tau
            && !(t > 0.5 && t.is_finite())
        {
            return Err(Error::input(
                "fluid.tau",
                t,
                "the relaxation time must exceed 1/2 (viscosity (tau - 1/2) / 3 > 0)",
            ));
        }
        let given = [
            ("run.dt", case.run.dt.is_some()),
            ("fluid.mach", self.mach.is_some()),
            ("fluid.tau", self.tau.is_some()),
        ];
        let set: Vec<&str> = given.iter().filter(|g| g.1).map(|g| g.0).collect();
        if lbm && set.len() > 1 {
            return Err(Error::input(
                set[1],
                "(set)",
                format!(
                    "{} already fixes the lattice time step: give one of run.dt, fluid.mach, fluid.tau",
                    set[0]
                ),
            ));
        }
        positive("fluid.density", self.density)?;
        positive("fluid.viscosity", self.viscosity)?;
        non_negative("fluid.bulk_viscosity", self.bulk_viscosity)?;
        one_of("fluid.convection", &self.convection, CONVECTION)?;
        one_of("fluid.time_scheme", &self.time_scheme, TIME_SCHEMES)?;
        finite3("fluid.pressure_gradient", self.pressure_gradient)?;
        if let Some(u) = self.reference_velocity {
            positive("fluid.reference_velocity", u)?;
        }
        if let Some(l) = self.reference_length {
            positive("fluid.reference_length", l)?;
        }
        one_of(
            "fluid.poisson.solver",
            &self.poisson.solver,
            POISSON_SOLVERS,
        )?;
        if let Some(t) = self.poisson.tolerance {
            positive("fluid.poisson.tolerance", t)?;
        }
        if self.poisson.max_iterations == 0 {
            return Err(Error::input(
                "fluid.poisson.max_iterations",
                0,
                "must be at least 1",
            ));
        }
        if self.poisson.pre_smooth + self.poisson.post_smooth == 0 {
            return Err(Error::input(
                "fluid.poisson.pre_smooth",
                0,
                "pre_smooth + post_smooth must be at least 1",
            ));
        }
        one_of("fluid.initial.kind", &self.initial.kind, INITIAL_KINDS)?;
        finite3("fluid.initial.velocity", self.initial.velocity)?;
        let grid = case.grid.as_ref().ok_or_else(|| {
            Error::input(
                "grid",
                "(missing)",
                "a fluid case needs [grid] cells = [nx, ny] or [nx, ny, nz]",
            )
        })?;
        let cells = &grid.cells;
        if cells.len() != 2 && cells.len() != 3 {
            return Err(Error::input(
                "grid.cells",
                format!("{cells:?}"),
                "give 2 (2-D) or 3 (3-D) cell counts",
            ));
        }
        if let Some(n) = cells.iter().find(|&&n| n == 0) {
            return Err(Error::input(
                "grid.cells",
                format!("{cells:?}"),
                format!("every cell count must be at least 1 (found {n})"),
            ));
        }
        let total: usize = cells.iter().product();
        if total > 2_000_000_000 {
            return Err(Error::input(
                "grid.cells",
                format!("{cells:?}"),
                "more than 2e9 cells",
            ));
        }
        if let Some(h) = &grid.spacing {
            if h.len() != cells.len() {
                return Err(Error::input(
                    "grid.spacing",
                    format!("{h:?}"),
                    format!("give one spacing per axis of grid.cells ({})", cells.len()),
                ));
            }
            for (a, (&h, &n)) in h.iter().zip(cells).enumerate() {
                let len = case.domain.hi[a] - case.domain.lo[a];
                if !(h > 0.0 && ((n as f64 * h - len) / len).abs() < 1e-9) {
                    return Err(Error::input(
                        "grid.spacing",
                        format!("{:?}", grid.spacing.as_ref().unwrap()),
                        format!(
                            "the grid does not fit the domain: {n} cells x {h} m != {len} m along axis {a}"
                        ),
                    ));
                }
            }
        }
        for (name, b) in &self.boundary {
            let key = format!("fluid.boundary.{name}");
            let Some(face) = Face::from_name(name) else {
                return Err(Error::input(
                    key,
                    name,
                    "unknown face: use xlo, xhi, ylo, yhi, zlo or zhi",
                ));
            };
            if face.axis() >= cells.len() {
                return Err(Error::input(key, name, "a 2-D grid has no z faces"));
            }
            one_of(&format!("{key}.kind"), &b.kind, BOUNDARY_KINDS)?;
            if lbm && b.kind == "free-slip" {
                return Err(Error::input(
                    format!("{key}.kind"),
                    "\"free-slip\"",
                    "the lattice Boltzmann solver has no free-slip wall: use no-slip, inflow, outflow or periodic",
                ));
            }
            finite3(&format!("{key}.velocity"), b.velocity)?;
            if !b.pressure.is_finite() {
                return Err(Error::input(
                    format!("{key}.pressure"),
                    b.pressure,
                    "must be finite",
                ));
            }
            let periodic = case.domain.periodic[face.axis()];
            if (b.kind == "periodic") != periodic {
                return Err(Error::input(
                    format!("{key}.kind"),
                    format!("\"{}\"", b.kind),
                    if periodic {
                        "domain.periodic makes this axis periodic: its faces must be periodic"
                    } else {
                        "a periodic face needs domain.periodic set for its axis"
                    },
                ));
            }
            if b.kind == "no-slip" && b.velocity[face.axis()] != 0.0 {
                return Err(Error::input(
                    format!("{key}.velocity"),
                    format!("{:?}", b.velocity),
                    "a wall may only move tangentially: its normal component must be 0",
                ));
            }
        }
        Ok(())
    }
}
