//! Unresolved CFD-DEM cases: soft-sphere particles in the volume-averaged gas
//! ([`granflow_couple::unresolved`]), for gas-fluidized beds and fixed (packed) beds.
//!
//! ```toml
//! [gas]
//! density = 1.2                 # kg/m^3
//! dynamic_viscosity = 1.8e-5    # Pa s
//! cells = [4, 4, 16]            # the gas grid over [domain.lo, domain.hi]
//! closure = "beetstra-2007"     # "van-der-hoef-2005", "gidaspow", "koch-hill", "tenneti-2011"
//! mapping = "centre"            # "volume" (exact sphere-cell volumes), "kernel" (+ kernel_width, m)
//! substeps = 20                 # DEM steps per gas step
//! inflow_velocity = 1.0         # superficial gas velocity through the distributor, m/s
//! ramp = [[0.0, 0.0], [1.0, 2.0], [2.0, 0.0]]   # or (time s, velocity m/s), piecewise linear
//! ```
//! A `[gas.jet]` (lo, hi, velocity) blows a jet through the distributor faces in its box.
//! The distributor is the face gravity points at, the pressure outlet (`gas.pressure`, Pa)
//! the opposite one (`gas.outlet = false` closes the box); the other faces are periodic where
//! the domain is and walls (`gas.side_walls`, "no-slip" or "free-slip") elsewhere.
//! `gas.enabled = false` runs the same particles without gas.
//!
//! Outputs besides the DEM ones: `series.csv` gets the superficial velocity, the bed pressure
//! drop (mean pressure of the cell layer next to the distributor minus that next to the
//! outlet, less the gas's own hydrostatic part, plus the drop below the first cell centre:
//! the pressure force per area on the particles there, see
//! [`granflow_couple::unresolved::CfdDem::folded_pressure_force`]), the bed height (twice the mean height of the
//! particles above the distributor), gas and particle momentum; `fluid_N.vti` the gas
//! pressure, velocity and void fraction; with `gas.average_from` (s) the time-averaged void
//! fraction and particle velocity per cell (`average.vti`) and their profiles across the bed
//! per cell layer (`profiles.csv`); summary.json "results" `pressure_drop`,
//! `bed_height`, `bed_weight_per_area` and for a ramp `u_mf`, `dp_plateau`, with the
//! Wen-Yu and Ergun estimates `u_mf_wen_yu` and `u_mf_ergun` for the same particles (Ergun,
//! 1952, at the void fraction of the bed's interior on the falling fixed-bed branch).

use crate::bubbles::{Bubble, BubbleTracker};
use crate::build::{self, Scenario};
use crate::checkpoint::{self, Header};
use crate::config::{Case, non_negative, positive};
use crate::fluid_config::one_of;
use crate::fluid_run::write_fluid_frame;
use crate::output::vtk::CellField;
use crate::run::{Ending, Observer, Outcome, Progress, RunOptions, Status, finish, io_err};
use granflow_core::{Error, Result};
use granflow_couple::closure;
use granflow_couple::mapping::Mapping;
use granflow_couple::mapping::MappingKind;
use granflow_couple::unresolved::{CfdDem, Closure};
use granflow_fluid::Grid;
use granflow_fluid::cfd::Convection;
use granflow_fluid::cfd::averaged::{AveragedGas, GasSettings, InflowProfile};
use granflow_fluid::cfd::boundary::Boundary;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GasConfig {
    /// false: the particles run without gas (vacuum)
    #[serde(default = "yes")]
    pub enabled: bool,
    /// "incompressible" or "ideal-gas" (isothermal: rho = P M / (R T))
    #[serde(default = "default_model")]
    pub model: String,
    /// kg/m^3 (an ideal gas takes its density from gas.pressure, gas.temperature and
    /// gas.molar_mass instead)
    #[serde(default = "default_density")]
    pub density: f64,
    /// ideal gas: K
    #[serde(default = "default_temperature")]
    pub temperature: f64,
    /// ideal gas: kg/mol (air 0.028965)
    #[serde(default = "default_molar_mass")]
    pub molar_mass: f64,
    /// Pa s
    #[serde(default = "default_viscosity")]
    pub dynamic_viscosity: f64,
    /// gas cells per axis (three numbers)
    pub cells: Vec<usize>,
    #[serde(default = "default_closure")]
    pub closure: String,
    /// "centre", "volume" or "kernel"
    #[serde(default = "default_mapping")]
    pub mapping: String,
    /// standard deviation of the Gaussian smoothing kernel, m (mapping = "kernel")
    pub kernel_width: Option<f64>,
    /// the closure's solid fraction per particle: "cell" (of the cells around it, by the
    /// mapping's weights) or "individual" (phi_i in a sphere about it, the lecture's
    /// proposal; `granflow_couple::individual`)
    #[serde(default = "default_solid_fraction")]
    pub solid_fraction: String,
    /// radius of the averaging sphere of `solid_fraction = "individual"`, m (default: three
    /// mean particle radii)
    pub individual_radius: Option<f64>,
    /// DEM steps per gas step (default: the gas step closest to 1e-4 s)
    pub substeps: Option<usize>,
    /// "upwind", "minmod" (default), "van-leer", "superbee", "mc", "central", "none"
    #[serde(default = "default_convection")]
    pub convection: String,
    /// superficial velocity through the distributor, m/s
    #[serde(default)]
    pub inflow_velocity: f64,
    /// (time s, superficial velocity m/s) points, linear between them, constant after
    #[serde(default)]
    pub ramp: Vec<[f64; 2]>,
    /// pressure outlet on the face opposite the distributor
    #[serde(default = "yes")]
    pub outlet: bool,
    /// outlet pressure, Pa
    #[serde(default = "default_pressure")]
    pub pressure: f64,
    /// "no-slip" or "free-slip"
    #[serde(default = "default_side_walls")]
    pub side_walls: String,
    /// hold the particles in place (a fixed bed)
    #[serde(default)]
    pub fixed_particles: bool,
    /// largest |div(eps u) + d eps/dt| left by the pressure solve, 1/s
    #[serde(default = "default_divergence")]
    pub divergence_tolerance: f64,
    #[serde(default = "default_iterations")]
    pub max_iterations: usize,
    /// smallest void fraction the gas sees (denser cells are clamped, with a warning)
    #[serde(default = "default_eps_min")]
    pub min_void_fraction: f64,
    /// largest Courant number of the gas step before the run stops
    #[serde(default = "default_courant")]
    pub max_courant: f64,
    /// from this time on (s), average the void fraction and the particle velocity per cell
    /// over every gas step: `average.vti` and `profiles.csv` at the end; in a bed with a
    /// distributor also the bubble statistics (`bubbles.csv`)
    pub average_from: Option<f64>,
    /// a jet through part of the distributor: its box (the flow axis's coordinates ignored)
    /// and superficial velocity; the rest of the distributor blows `inflow_velocity` / `ramp`
    pub jet: Option<JetConfig>,
    /// void fraction above which a gas cell belongs to a bubble (see [`crate::bubbles`])
    #[serde(default = "default_bubble_threshold")]
    pub bubble_threshold: f64,
}

/// `[gas.jet]`: the distributor faces whose centres lie in [lo, hi] (along the two axes
/// across the flow) blow `velocity` (m/s, superficial, into the bed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JetConfig {
    /// m
    pub lo: [f64; 3],
    /// m
    pub hi: [f64; 3],
    /// m/s
    pub velocity: f64,
}

/// The distributor's normal velocity per face with a jet: `jet.velocity` on the faces whose
/// centres lie in the jet's box, the background `u` (m/s) elsewhere, signed into the bed.
/// None without a jet or a distributor; an error where the box holds no face.
fn jet_profile(
    gas_cfg: &GasConfig,
    grid: &Grid,
    flow_axis: Option<(usize, usize)>,
    u: f64,
) -> Result<Option<InflowProfile>> {
    let (Some(jet), Some((a, bottom))) = (&gas_cfg.jet, flow_axis) else {
        return Ok(None);
    };
    let sign = if bottom == 0 { 1.0 } else { -1.0 };
    let others: Vec<usize> = (0..3).filter(|&b| b != a).collect();
    let n = grid.cells;
    let centre = |b: usize, i: usize| grid.origin[b] + (i as f64 + 0.5) * grid.spacing[b];
    let mut inside = 0;
    let mut velocity = Vec::with_capacity(n[others[0]] * n[others[1]]);
    for j in 0..n[others[1]] {
        for i in 0..n[others[0]] {
            let hit = [(others[0], i), (others[1], j)]
                .iter()
                .all(|&(b, k)| (jet.lo[b]..=jet.hi[b]).contains(&centre(b, k)));
            inside += usize::from(hit);
            velocity.push(sign * if hit { jet.velocity } else { u });
        }
    }
    if inside == 0 {
        return Err(Error::input(
            "gas.jet",
            format!("lo = {:?}, hi = {:?}", jet.lo, jet.hi),
            "the jet's box holds no distributor face centre (widen it to at least one gas cell)",
        ));
    }
    Ok(Some(InflowProfile {
        axis: a,
        side: bottom,
        velocity,
    }))
}

fn default_solid_fraction() -> String {
    "cell".into()
}

fn default_bubble_threshold() -> f64 {
    0.8
}

fn yes() -> bool {
    true
}
fn default_model() -> String {
    "incompressible".into()
}
fn default_density() -> f64 {
    1.2
}
fn default_temperature() -> f64 {
    293.15
}
fn default_molar_mass() -> f64 {
    0.028965
}

/// Molar gas constant, J/(mol K) (CODATA 2018, exact).
pub const GAS_CONSTANT: f64 = 8.314_462_618;
fn default_viscosity() -> f64 {
    1.8e-5
}
fn default_closure() -> String {
    "beetstra-2007".into()
}
fn default_mapping() -> String {
    "centre".into()
}
fn default_convection() -> String {
    "minmod".into()
}
fn default_pressure() -> f64 {
    101_325.0
}
fn default_side_walls() -> String {
    "no-slip".into()
}
fn default_divergence() -> f64 {
    1e-4
}
fn default_iterations() -> usize {
    200
}
fn default_eps_min() -> f64 {
    0.1
}
fn default_courant() -> f64 {
    0.5
}

impl GasConfig {
    pub fn validate(&self, case: &Case) -> Result<()> {
        one_of("gas.model", &self.model, &["incompressible", "ideal-gas"])?;
        positive("gas.density", self.density)?;
        positive("gas.temperature", self.temperature)?;
        positive("gas.molar_mass", self.molar_mass)?;
        if self.model == "ideal-gas" {
            positive("gas.pressure", self.pressure)?;
        }
        positive("gas.dynamic_viscosity", self.dynamic_viscosity)?;
        if self.cells.len() != 3 || self.cells.contains(&0) {
            return Err(Error::input(
                "gas.cells",
                format!("{:?}", self.cells),
                "give three positive cell counts (x, y, z)",
            ));
        }
        if Closure::from_name(&self.closure).is_none() {
            return Err(Error::input(
                "gas.closure",
                &self.closure,
                format!("expected one of {}", Closure::NAMES.join(", ")),
            ));
        }
        MappingKind::from_name(&self.mapping, self.kernel_width)?;
        if self.mapping != "kernel" && self.kernel_width.is_some() {
            return Err(Error::input(
                "gas.kernel_width",
                self.kernel_width.unwrap_or_default(),
                "only mapping = \"kernel\" has a width",
            ));
        }
        if Convection::from_name(&self.convection).is_none() {
            return Err(Error::input(
                "gas.convection",
                &self.convection,
                format!("expected one of {}", Convection::NAMES.join(", ")),
            ));
        }
        if self.substeps == Some(0) {
            return Err(Error::input(
                "gas.substeps",
                0,
                "at least one DEM step per gas step",
            ));
        }
        non_negative("gas.inflow_velocity", self.inflow_velocity)?;
        for (k, w) in self.ramp.windows(2).enumerate() {
            if w[1][0] <= w[0][0] || w[1][0].is_nan() {
                return Err(Error::input(
                    "gas.ramp",
                    format!("{:?}", self.ramp),
                    format!("times must increase (point {})", k + 1),
                ));
            }
        }
        if self
            .ramp
            .iter()
            .any(|p| !(p[0] >= 0.0 && p[1] >= 0.0 && p[1].is_finite()))
        {
            return Err(Error::input(
                "gas.ramp",
                format!("{:?}", self.ramp),
                "times and velocities must be non-negative",
            ));
        }
        one_of(
            "gas.side_walls",
            &self.side_walls,
            &["no-slip", "free-slip"],
        )?;
        positive("gas.divergence_tolerance", self.divergence_tolerance)?;
        if !(self.min_void_fraction > 0.0 && self.min_void_fraction < 1.0) {
            return Err(Error::input(
                "gas.min_void_fraction",
                self.min_void_fraction,
                "must lie in (0, 1)",
            ));
        }
        positive("gas.max_courant", self.max_courant)?;
        if let Some(t) = self.average_from {
            non_negative("gas.average_from", t)?;
        }
        one_of(
            "gas.solid_fraction",
            &self.solid_fraction,
            &["cell", "individual"],
        )?;
        if let Some(jet) = &self.jet {
            non_negative("gas.jet.velocity", jet.velocity)?;
            if (0..3)
                .any(|a| jet.lo[a] > jet.hi[a] || !jet.lo[a].is_finite() || !jet.hi[a].is_finite())
            {
                return Err(Error::input(
                    "gas.jet",
                    format!("lo = {:?}, hi = {:?}", jet.lo, jet.hi),
                    "finite corners with lo not above hi on any axis",
                ));
            }
        }
        if let Some(r) = self.individual_radius {
            positive("gas.individual_radius", r)?;
        }
        if !(self.bubble_threshold > 0.0 && self.bubble_threshold < 1.0) {
            return Err(Error::input(
                "gas.bubble_threshold",
                self.bubble_threshold,
                "a void fraction between 0 and 1 (exclusive)",
            ));
        }
        if case.solid.hard() {
            return Err(Error::input(
                "solid.model",
                &case.solid.model,
                "CFD-DEM runs soft spheres (hard spheres with gas are not built yet)",
            ));
        }
        let g = case.domain.gravity;
        if self.inflow_velocity > 0.0 || !self.ramp.is_empty() || self.outlet {
            gravity_axis(g).ok_or_else(|| {
                Error::input(
                    "domain.gravity",
                    format!("{g:?}"),
                    "a distributor and outlet need gravity along one axis",
                )
            })?;
        }
        Ok(())
    }

    /// M / (R T) of an ideal gas, s^2/m^2.
    pub fn compressibility(&self) -> Option<f64> {
        (self.model == "ideal-gas").then(|| self.molar_mass / (GAS_CONSTANT * self.temperature))
    }

    /// The gas density at the reference (outlet) pressure, kg/m^3.
    pub fn reference_density(&self) -> f64 {
        self.compressibility()
            .map_or(self.density, |k| k * self.pressure)
    }

    /// Superficial inflow velocity at time `t`, m/s.
    pub fn inflow_at(&self, t: f64) -> f64 {
        if self.ramp.is_empty() {
            return self.inflow_velocity;
        }
        let r = &self.ramp;
        if t <= r[0][0] {
            return r[0][1];
        }
        for w in r.windows(2) {
            if t <= w[1][0] {
                let s = (t - w[0][0]) / (w[1][0] - w[0][0]);
                return w[0][1] + s * (w[1][1] - w[0][1]);
            }
        }
        r[r.len() - 1][1]
    }
}

/// The axis gravity acts along and whether it points to the low side.
pub(crate) fn gravity_axis(g: [f64; 3]) -> Option<(usize, bool)> {
    let nonzero: Vec<usize> = (0..3).filter(|&a| g[a] != 0.0).collect();
    (nonzero.len() == 1).then(|| (nonzero[0], g[nonzero[0]] < 0.0))
}

/// The coupled system of a case, ready to step.
pub struct CfdDemScenario {
    pub coupled: CfdDem,
    pub derived: crate::build::Derived,
    pub notes: Vec<String>,
    /// (axis, distributor side) of the flow
    pub flow_axis: Option<(usize, usize)>,
}

/// Builds the gas, the particles and their coupling.
pub fn build(case: &Case, case_dir: &std::path::Path) -> Result<CfdDemScenario> {
    let gas_cfg = case
        .gas
        .as_ref()
        .ok_or_else(|| Error::input("gas", "(missing)", "a CFD-DEM case needs a [gas] section"))?;
    gas_cfg.validate(case)?;
    let Scenario {
        dem,
        mut derived,
        notes,
        ..
    } = build::build(case, case_dir)?;
    let grid = Grid::new(&gas_cfg.cells, case.domain.lo, case.domain.hi)?;
    let side_wall = if gas_cfg.side_walls == "free-slip" {
        Boundary::FreeSlip
    } else {
        Boundary::NoSlip { velocity: [0.0; 3] }
    };
    let mut boundaries = [[side_wall; 2]; 3];
    for (a, b) in boundaries.iter_mut().enumerate() {
        if case.domain.periodic[a] {
            *b = [Boundary::Periodic; 2];
        }
    }
    let axis = gravity_axis(case.domain.gravity);
    let mut flow_axis = None;
    if let Some((a, down_is_low)) = axis
        && !case.domain.periodic[a]
    {
        let (bottom, top) = if down_is_low { (0, 1) } else { (1, 0) };
        let u0 = gas_cfg.inflow_at(0.0);
        let mut v = [0.0; 3];
        v[a] = if bottom == 0 { u0 } else { -u0 };
        boundaries[a][bottom] = Boundary::Inflow { velocity: v };
        boundaries[a][top] = if gas_cfg.outlet {
            Boundary::Outflow {
                pressure: gas_cfg.pressure,
            }
        } else {
            side_wall
        };
        flow_axis = Some((a, bottom));
    }
    let rho_g = gas_cfg.reference_density();
    let settings = GasSettings {
        grid,
        boundaries,
        density: rho_g,
        viscosity: gas_cfg.dynamic_viscosity / rho_g,
        compressibility: gas_cfg.compressibility(),
        gravity: case.domain.gravity,
        convection: Convection::from_name(&gas_cfg.convection).expect("validated"),
        divergence_tolerance: gas_cfg.divergence_tolerance,
        poisson_max_iterations: gas_cfg.max_iterations,
    };
    let mut gas = AveragedGas::new(settings)?;
    gas.set_hydrostatic(gas_cfg.pressure);
    if gas_cfg.jet.is_some() && flow_axis.is_none() {
        return Err(Error::input(
            "gas.jet",
            "(set)",
            "a jet needs a distributor: gravity along a non-periodic axis",
        ));
    }
    gas.inflow_profile = jet_profile(gas_cfg, &grid, flow_axis, gas_cfg.inflow_at(0.0))?;
    let kind = MappingKind::from_name(&gas_cfg.mapping, gas_cfg.kernel_width)?;
    let mapping = Mapping::new(grid, case.domain.periodic, kind)?;
    let dt_dem = dem.settings.dt;
    let substeps = gas_cfg
        .substeps
        .unwrap_or_else(|| ((1e-4 / dt_dem).round() as usize).max(1));
    let closure = Closure::from_name(&gas_cfg.closure).expect("validated");
    // consistency of grid and particles
    let d_max = 2.0 * dem.particles.max_radius();
    let h_min = grid.spacing.iter().cloned().fold(f64::INFINITY, f64::min);
    if gas_cfg.mapping == "centre" && h_min < d_max {
        return Err(Error::input(
            "gas.cells",
            format!("{:?}", gas_cfg.cells),
            format!(
                "a gas cell ({h_min:.3e} m) is smaller than the largest particle ({d_max:.3e} m): centre-based mapping needs cells of at least one diameter (use gas.mapping = \"volume\" or \"kernel\", or fewer cells)"
            ),
        ));
    }
    let mut coupled = CfdDem::new(gas, dem, mapping, closure, substeps)?;
    coupled.fixed = gas_cfg.fixed_particles;
    coupled.eps_min = gas_cfg.min_void_fraction;
    if gas_cfg.solid_fraction == "individual" && !coupled.dem.particles.is_empty() {
        let p = &coupled.dem.particles;
        let r_mean = p.radius.iter().sum::<f64>() / p.len() as f64;
        let r_s = gas_cfg.individual_radius.unwrap_or(3.0 * r_mean);
        let r_max = p.max_radius();
        if r_s <= r_max {
            return Err(Error::input(
                "gas.individual_radius",
                r_s,
                format!(
                    "the averaging sphere must be larger than the largest particle (radius {r_max:.3e} m)"
                ),
            ));
        }
        let length = coupled.dem.settings.domain.length();
        for a in 0..3 {
            if case.domain.periodic[a] && length[a] < 2.0 * (r_s + r_max) {
                return Err(Error::input(
                    "gas.individual_radius",
                    r_s,
                    format!(
                        "the periodic length along {} ({:.3e} m) is under twice the averaging sphere's reach ({:.3e} m): its images would overlap",
                        ["x", "y", "z"][a],
                        length[a],
                        r_s + r_max
                    ),
                ));
            }
        }
        coupled.individual_radius = Some(r_s);
    }
    let mu = gas_cfg.dynamic_viscosity;
    let p = &coupled.dem.particles;
    let mut notes = notes;
    if !p.is_empty() {
        let d = 2.0 * p.radius.iter().sum::<f64>() / p.len() as f64;
        let rho_p = p.mass.iter().sum::<f64>() / p.volume();
        let g = case
            .domain
            .gravity
            .iter()
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt();
        let ar = rho_g * (rho_p - rho_g) * g * d.powi(3) / (mu * mu);
        let v_t =
            closure::single_particle_terminal_velocity(closure.as_dyn(), d, rho_p, rho_g, mu, g);
        derived.insert("gas_dt".into(), dt_dem * substeps as f64);
        derived.insert("gas_density".into(), rho_g);
        derived.insert("gas_substeps".into(), substeps as f64);
        derived.insert("archimedes_number".into(), ar);
        derived.insert("density_ratio".into(), rho_p / rho_g);
        derived.insert("cell_over_diameter".into(), h_min / d);
        if let Some(r_s) = coupled.individual_radius {
            derived.insert("individual_radius_over_diameter".into(), r_s / d);
        }
        derived.insert("terminal_velocity".into(), v_t);
        derived.insert("terminal_reynolds_number".into(), rho_g * d * v_t / mu);
        derived.insert("stokes_relaxation_time".into(), rho_p * d * d / (18.0 * mu));
        derived.insert(
            "u_mf_wen_yu".into(),
            closure::wen_yu_minimum_fluidization(d, rho_p, rho_g, mu, g, 0.4),
        );
        let u = gas_cfg
            .ramp
            .iter()
            .map(|r| r[1])
            .fold(gas_cfg.inflow_velocity, f64::max);
        if u > 0.0 {
            derived.insert("superficial_velocity_max".into(), u);
            derived.insert("particle_reynolds_number".into(), rho_g * d * u / mu);
        }
    }
    coupled.initialize()?;
    if coupled.stats.max_phi > 1.0 {
        notes.push(format!(
            "a gas cell holds a solid fraction of {:.3} > 1 at the start (cells smaller than the particles, or overlapping particles): its void fraction is raised to gas.min_void_fraction = {}",
            coupled.stats.max_phi, gas_cfg.min_void_fraction
        ));
    }
    Ok(CfdDemScenario {
        coupled,
        derived,
        notes,
        flow_axis,
    })
}

/// Bed diagnostics of the current state.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct BedState {
    /// s
    pub time: f64,
    /// superficial velocity at the distributor, m/s
    pub inflow: f64,
    /// Pa
    pub pressure_drop: f64,
    /// m
    pub bed_height: f64,
    /// the particles' force on the walls towards the distributor per cross-section, Pa
    #[serde(default)]
    pub wall_load: f64,
    /// void fraction of the bed's interior, from two mean diameters above the distributor to
    /// two below the bed height (exact sphere-slab volumes); the bed height's mean void
    /// fraction where the bed is thinner than six diameters
    #[serde(default)]
    pub interior_void_fraction: f64,
}

/// Pressure drop across the bed and bed height (see the module comment).
pub fn bed_state(c: &CfdDem, flow_axis: Option<(usize, usize)>, inflow: f64) -> BedState {
    let Some((a, bottom)) = flow_axis else {
        return BedState {
            time: c.gas.time,
            inflow,
            ..Default::default()
        };
    };
    let grid = *c.gas.grid();
    let n = grid.cells[a];
    let p = c.gas.compact(&c.gas.p);
    let layer_mean = |layer: usize| -> f64 {
        let mut sum = 0.0;
        let mut count = 0;
        for k in 0..grid.cells[2] {
            for j in 0..grid.cells[1] {
                for i in 0..grid.cells[0] {
                    if [i, j, k][a] == layer {
                        sum += p[i + grid.cells[0] * (j + grid.cells[1] * k)];
                        count += 1;
                    }
                }
            }
        }
        sum / count as f64
    };
    let (lo_layer, hi_layer) = if bottom == 0 { (0, n - 1) } else { (n - 1, 0) };
    let g = c.gas.settings.gravity[a].abs();
    let dz = (n - 1) as f64 * grid.spacing[a];
    let area = cross_section(&grid, a);
    // the drop below the first cell centre: the pressure force on the particles there
    // (those whose weights moved off the distributor face), per area
    let below = c.folded_pressure_force(a, bottom) / area;
    let dp = layer_mean(lo_layer) - layer_mean(hi_layer) - c.gas.settings.density * g * dz + below;
    let floor = if bottom == 0 {
        grid.origin[a]
    } else {
        grid.origin[a] + n as f64 * grid.spacing[a]
    };
    let particles = &c.dem.particles;
    let x = &particles.position;
    let mean = if x.is_empty() {
        0.0
    } else {
        x.iter().map(|x| (x[a] - floor).abs()).sum::<f64>() / x.len() as f64
    };
    BedState {
        time: c.gas.time,
        inflow,
        pressure_drop: dp,
        bed_height: 2.0 * mean,
        wall_load: wall_load(c, flow_axis) / area,
        interior_void_fraction: interior_void_fraction(
            x,
            &particles.radius,
            a,
            floor,
            2.0 * mean,
            area,
        ),
    }
}

/// Void fraction of a bed's interior: the slab from two mean diameters above the floor to two
/// below the bed height `height` (m), along axis `a`, over the cross-section `area` (m^2),
/// from each sphere's exact volume inside the slab. The loose layers at the distributor and
/// at the free surface (a sphere's first layer against a plane leaves a void fraction near
/// 0.5) are left out: they carry little of a fixed bed's pressure drop, so the Ergun
/// estimate takes this voidage. The whole bed's mean where the bed is thinner than six
/// diameters.
fn interior_void_fraction(
    x: &[granflow_core::Vec3],
    radius: &[f64],
    a: usize,
    floor: f64,
    height: f64,
    area: f64,
) -> f64 {
    if x.is_empty() || height <= 0.0 {
        return 1.0;
    }
    let d = 2.0 * radius.iter().sum::<f64>() / radius.len() as f64;
    let (z0, z1) = if height > 6.0 * d {
        (2.0 * d, height - 2.0 * d)
    } else {
        (0.0, height)
    };
    let solid: f64 = x
        .iter()
        .zip(radius)
        .map(|(x, &r)| {
            let zc = (x[a] - floor).abs();
            // a sphere's volume between two planes at heights lo, hi from its centre
            let (lo, hi) = ((z0 - zc).max(-r), (z1 - zc).min(r));
            if hi > lo {
                std::f64::consts::PI * (r * r * (hi - lo) - (hi.powi(3) - lo.powi(3)) / 3.0)
            } else {
                0.0
            }
        })
        .sum();
    1.0 - solid / (area * (z1 - z0))
}

/// u_mf and the plateau from a ramp's samples: the plateau is the mean pressure drop at the
/// ramp's largest velocity (within 2 %: the hold at the top of the ramp), over every gas
/// step of the hold where it was recorded, else over the rows; u_mf is where the fixed-bed branch of the
/// decreasing part (dp = a U + b U^2, least squares over the last samples, all below 85 % of
/// the plateau, back to the last one above it) meets the plateau (the usual reading of a
/// defluidization curve, Kunii & Levenspiel 1991, ch. 3); the third figure is the interior
/// void fraction of the bed over those fixed-bed samples. None without such samples.
fn minimum_fluidization(samples: &[BedState], hold: &HoldAverage) -> Option<(f64, f64, f64)> {
    let u_max = samples.iter().map(|s| s.inflow).fold(0.0, f64::max);
    if u_max <= 0.0 {
        return None;
    }
    let plateau = if hold.steps > 0 {
        hold.pressure_drop / hold.steps as f64
    } else {
        let top: Vec<f64> = samples
            .iter()
            .filter(|s| s.inflow >= 0.98 * u_max)
            .map(|s| s.pressure_drop)
            .collect();
        if top.is_empty() {
            return None;
        }
        top.iter().sum::<f64>() / top.len() as f64
    };
    let peak = samples
        .iter()
        .position(|s| s.inflow >= u_max)
        .unwrap_or(samples.len() - 1);
    // normal equations of dp = a U + b U^2
    let (mut s11, mut s12, mut s22, mut r1, mut r2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut count = 0;
    let mut interior = 0.0;
    let last_high = samples
        .iter()
        .rposition(|s| s.pressure_drop >= 0.85 * plateau)
        .unwrap_or(peak)
        .max(peak);
    for s in &samples[last_high + 1..] {
        if s.inflow > 0.0 && s.pressure_drop > 0.0 {
            let u = s.inflow;
            s11 += u * u;
            s12 += u * u * u;
            s22 += u * u * u * u;
            r1 += u * s.pressure_drop;
            r2 += u * u * s.pressure_drop;
            interior += s.interior_void_fraction;
            count += 1;
        }
    }
    if count < 3 {
        return None;
    }
    let det = s11 * s22 - s12 * s12;
    let (a, b) = if det.abs() > 1e-300 {
        ((r1 * s22 - r2 * s12) / det, (s11 * r2 - s12 * r1) / det)
    } else {
        (r1 / s11, 0.0)
    };
    // a U + b U^2 = plateau
    let u = if b.abs() < 1e-12 * a.abs().max(1e-300) {
        plateau / a
    } else {
        let disc = a * a + 4.0 * b * plateau;
        if disc < 0.0 {
            return None;
        }
        (-a + disc.sqrt()) / (2.0 * b)
    };
    (u.is_finite() && u > 0.0).then_some((u, plateau, interior / count as f64))
}

const BUBBLES_HEADER: &str =
    "step,time,bubbles,mean_diameter,total_volume,mean_height,formed,burst,collapsed";

/// Appends a row to `bubbles.csv` (the header first): gas step, time, this sample's bubbles
/// (number, mean equivalent diameter, total volume, mean centroid height) and the running
/// counts.
fn bubble_row(
    out: &Path,
    step: u64,
    t: f64,
    bubbles: &[Bubble],
    tracker: &BubbleTracker,
) -> Result<()> {
    let path = out.join("bubbles.csv");
    let fresh = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(io_err(&path))?;
    if fresh {
        writeln!(f, "{BUBBLES_HEADER}").map_err(io_err(&path))?;
    }
    let n = bubbles.len().max(1) as f64;
    // an empty sum is -0.0: start from +0.0
    let sum = |f: fn(&Bubble) -> f64| bubbles.iter().fold(0.0, |s, b| s + f(b));
    writeln!(
        f,
        "{step},{t:.6e},{},{:.6e},{:.6e},{:.6e},{},{},{}",
        bubbles.len(),
        sum(|b| b.diameter) / n,
        sum(|b| b.volume),
        sum(|b| b.height) / n,
        tracker.formed,
        tracker.burst,
        tracker.collapsed
    )
    .map_err(io_err(&path))
}

/// The force the particles put on the walls along the flow axis, towards the distributor
/// positive (a bed at rest: its weight), N.
fn wall_load(c: &CfdDem, flow_axis: Option<(usize, usize)>) -> f64 {
    let Some((a, bottom)) = flow_axis else {
        return 0.0;
    };
    let sign = if bottom == 0 { -1.0 } else { 1.0 };
    c.dem.wall_force.iter().map(|f| sign * f[a]).sum()
}

/// Time averages per gas cell: void fraction, particle mass and momentum.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Averages {
    samples: u64,
    void_fraction: Vec<f64>,
    /// sum over samples of the particle mass whose centre lies in the cell, kg
    mass: Vec<f64>,
    /// the same for the momentum per component, kg m/s
    momentum: [Vec<f64>; 3],
}

impl Averages {
    /// One sample: `eps` the compact void fraction per cell.
    fn add(&mut self, c: &CfdDem, eps: &[f64]) {
        let grid = *c.gas.grid();
        let n = grid.len();
        if self.void_fraction.len() != n {
            self.void_fraction = vec![0.0; n];
            self.mass = vec![0.0; n];
            self.momentum = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
        }
        for (a, e) in self.void_fraction.iter_mut().zip(eps) {
            *a += e;
        }
        let p = &c.dem.particles;
        for i in 0..p.len() {
            let x = p.position[i];
            let mut idx = [0usize; 3];
            for (a, ia) in idx.iter_mut().enumerate() {
                let s = ((x[a] - grid.origin[a]) / grid.spacing[a]).floor();
                *ia = (s.max(0.0) as usize).min(grid.cells[a] - 1);
            }
            let cell = idx[0] + grid.cells[0] * (idx[1] + grid.cells[1] * idx[2]);
            self.mass[cell] += p.mass[i];
            for a in 0..3 {
                self.momentum[a][cell] += p.mass[i] * p.velocity[i][a];
            }
        }
        self.samples += 1;
    }

    /// (void fraction, particle velocity per component) per cell, compact.
    fn fields(&self) -> (Vec<f64>, [Vec<f64>; 3]) {
        let k = 1.0 / self.samples.max(1) as f64;
        let eps = self.void_fraction.iter().map(|e| e * k).collect();
        let vel = std::array::from_fn(|a| {
            self.momentum[a]
                .iter()
                .zip(&self.mass)
                .map(|(p, m)| if *m > 0.0 { p / m } else { 0.0 })
                .collect()
        });
        (eps, vel)
    }

    /// `average.vti` and `profiles.csv` (per cell layer along the flow axis, the profile across
    /// the widest other axis, averaged over the third).
    fn write(&self, c: &CfdDem, flow: Option<(usize, usize)>, out: &Path) -> Result<()> {
        let grid = *c.gas.grid();
        let (eps, vel) = self.fields();
        let velocity: Vec<f64> = (0..grid.len())
            .flat_map(|i| [vel[0][i], vel[1][i], vel[2][i]])
            .collect();
        let path = out.join("average.vti");
        crate::output::vtk::write_image_vti(
            &path,
            grid.origin,
            grid.spacing,
            grid.cells,
            &[
                CellField {
                    name: "void_fraction",
                    components: 1,
                    values: &eps,
                },
                CellField {
                    name: "particle_velocity",
                    components: 3,
                    values: &velocity,
                },
            ],
        )
        .map_err(io_err(&path))?;
        let up = flow.map_or(2, |f| f.0);
        let others: Vec<usize> = (0..3).filter(|&a| a != up).collect();
        let (across, depth) = if grid.cells[others[0]] >= grid.cells[others[1]] {
            (others[0], others[1])
        } else {
            (others[1], others[0])
        };
        let path = out.join("profiles.csv");
        let mut f = std::io::BufWriter::new(std::fs::File::create(&path).map_err(io_err(&path))?);
        let names = ["x", "y", "z"];
        writeln!(
            f,
            "{},{},void_fraction,particle_velocity_{},samples",
            names[up], names[across], names[up]
        )
        .map_err(io_err(&path))?;
        for l in 0..grid.cells[up] {
            for w in 0..grid.cells[across] {
                let (mut e, mut m, mut p) = (0.0, 0.0, 0.0);
                for d in 0..grid.cells[depth] {
                    let mut idx = [0usize; 3];
                    idx[up] = l;
                    idx[across] = w;
                    idx[depth] = d;
                    let cell = idx[0] + grid.cells[0] * (idx[1] + grid.cells[1] * idx[2]);
                    e += eps[cell];
                    m += self.mass[cell];
                    p += self.momentum[up][cell];
                }
                let z = grid.origin[up] + (l as f64 + 0.5) * grid.spacing[up];
                let y = grid.origin[across] + (w as f64 + 0.5) * grid.spacing[across];
                writeln!(
                    f,
                    "{z:.6e},{y:.6e},{:.6e},{:.6e},{}",
                    e / grid.cells[depth] as f64,
                    if m > 0.0 { p / m } else { 0.0 },
                    self.samples
                )
                .map_err(io_err(&path))?;
            }
        }
        f.flush().map_err(io_err(&path))
    }
}

/// What a CFD-DEM checkpoint carries besides the particles and the gas.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct DriverState {
    samples: Vec<BedState>,
    #[serde(default)]
    averages: Averages,
    pvd_gas: Vec<(f64, String)>,
    pvd_particles: Vec<(f64, String)>,
    loop_s: f64,
    particle_steps: f64,
    #[serde(default)]
    vibrated: Option<crate::vibrated::VibratedLog>,
    #[serde(default)]
    hold: HoldAverage,
    #[serde(default)]
    bubbles: Option<crate::bubbles::BubbleTracker>,
    /// the same average as `hold` over every gas step from `gas.average_from` on
    #[serde(default)]
    window: HoldAverage,
}

/// Time averages over the hold at the top of a ramp (every gas step whose superficial
/// velocity is within 2 % of the ramp's largest): a slugging bed's pressure drop swings by
/// half its mean within a slug period, so sampled rows are too coarse for the plateau.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct HoldAverage {
    steps: u64,
    /// sum over the steps of the bed pressure drop, Pa
    pressure_drop: f64,
    /// sum over the steps of the floor's load per area, Pa
    wall_load: f64,
    /// the particles' momentum along the flow axis (towards the outlet) at the first and the
    /// last step of the hold, kg m/s, and the times, s
    start: Option<(f64, f64)>,
    end: Option<(f64, f64)>,
}

impl HoldAverage {
    fn add(&mut self, s: &BedState, time: f64, momentum: f64) {
        self.steps += 1;
        self.pressure_drop += s.pressure_drop;
        self.wall_load += s.wall_load;
        if self.start.is_none() {
            self.start = Some((time, momentum));
        }
        self.end = Some((time, momentum));
    }

    /// The particles' momentum change along the flow per cross-section `area` (m^2) and
    /// time, Pa, and the time it spans, s; None before two distinct times.
    fn momentum_rate(&self, area: f64) -> Option<(f64, f64)> {
        let ((t0, p0), (t1, p1)) = (self.start?, self.end?);
        (t1 > t0).then(|| ((p1 - p0) / (t1 - t0) / area, t1 - t0))
    }
}

/// The grid's cross-section across axis `a`, m^2.
fn cross_section(grid: &Grid, a: usize) -> f64 {
    (0..3)
        .filter(|&b| b != a)
        .map(|b| grid.spacing[b] * grid.cells[b] as f64)
        .product()
}

/// The gas file beside a checkpoint: `checkpoint_N.gfc` -> `checkpoint_N.gas.gfc`.
fn gas_checkpoint(path: &Path) -> PathBuf {
    path.with_extension("gas.gfc")
}

/// Loads a checkpoint (particles, gas, held fluid forces) into a freshly built system.
fn resume(path: &Path, c: &mut CfdDem) -> Result<DriverState> {
    let (header, body) = checkpoint::read(path)?;
    if header.dt.to_bits() != c.dem.settings.dt.to_bits() {
        return Err(Error::input(
            "--restart",
            path.display(),
            format!(
                "the checkpoint ran with dt = {:e} s but this case gives dt = {:e} s",
                header.dt, c.dem.settings.dt
            ),
        ));
    }
    checkpoint::load_state(path, &body, &header, &mut c.dem)?;
    let gas_path = gas_checkpoint(path);
    let (_, gas_body) = checkpoint::read(&gas_path)?;
    let mut arrays = checkpoint::read_arrays(&gas_path, &gas_body)?.into_iter();
    let dim = c.gas.lay.dim;
    let bad = || {
        Error::input(
            "--restart",
            gas_path.display(),
            "not a CFD-DEM gas checkpoint",
        )
    };
    let mut next = || arrays.next().ok_or_else(bad);
    let clock = next()?;
    let p = next()?;
    let eps_old = next()?;
    let (hx, hy, hz) = (next()?, next()?, next()?);
    let u: Vec<Vec<f64>> = (0..dim).map(|_| next()).collect::<Result<_>>()?;
    let eps_face_old: Vec<Vec<f64>> = (0..dim).map(|_| next()).collect::<Result<_>>()?;
    if clock.len() != 2 {
        return Err(bad());
    }
    c.gas
        .restore((clock[0], clock[1] as u64), u, p, eps_old, eps_face_old)?;
    let held = hx
        .iter()
        .zip(&hy)
        .zip(&hz)
        .map(|((x, y), z)| granflow_core::Vec3::new(*x, *y, *z))
        .collect();
    c.resume(held)?;
    serde_json::from_value(header.driver.clone())
        .map_err(|e| Error::input("--restart", path.display(), format!("driver state: {e}")))
}

fn series_header() -> &'static str {
    "step,time,inflow_velocity,pressure_drop,bed_height,kinetic_energy,gas_momentum_x,gas_momentum_y,gas_momentum_z,particle_momentum_x,particle_momentum_y,particle_momentum_z,max_solid_fraction,poisson_iterations,max_gas_velocity,loop_s,wall_load"
}

fn gas_frame(c: &CfdDem, out: &std::path::Path, pvd: &mut Vec<(f64, String)>) -> Result<()> {
    let velocity: Vec<f64> = c.gas.cell_velocity().into_iter().flatten().collect();
    let pressure = c.gas.compact(&c.gas.p);
    let eps = c.gas.compact(&c.gas.eps_cell);
    write_fluid_frame(
        out,
        pvd,
        (c.gas.steps, c.gas.time),
        c.gas.grid(),
        &[
            CellField {
                name: "pressure",
                components: 1,
                values: &pressure,
            },
            CellField {
                name: "velocity",
                components: 3,
                values: &velocity,
            },
            CellField {
                name: "void_fraction",
                components: 1,
                values: &eps,
            },
        ],
    )
}

/// Runs a CFD-DEM case.
pub fn run_cfdem_case(
    case: &Case,
    case_dir: &std::path::Path,
    opts: &RunOptions,
    observer: &mut dyn Observer,
) -> Result<Outcome> {
    let wall_start = Instant::now();
    std::fs::create_dir_all(&opts.out).map_err(io_err(&opts.out))?;
    let gas_cfg = case.gas.clone().expect("a gas case");
    let CfdDemScenario {
        mut coupled,
        derived,
        notes,
        flow_axis,
    } = build(case, case_dir)?;
    for n in &notes {
        observer.message(&format!("note: {n}"));
    }
    observer.message(&format!(
        "case `{}`: CFD-DEM, {} particles, gas grid {:?}, closure {}, mapping {}",
        case.run.name,
        coupled.dem.particles.len(),
        gas_cfg.cells,
        gas_cfg.closure,
        gas_cfg.mapping
    ));
    for (k, v) in &derived {
        observer.message(&format!("  {k:<34} {v:.6e}"));
    }
    let dt = coupled.dt();
    // run.steps (DEM steps) takes precedence over run.duration, as in every driver
    let duration = match (case.run.steps, case.run.duration) {
        (Some(s), _) => s as f64 * coupled.dem.settings.dt,
        (None, Some(d)) => d,
        _ => {
            return Err(Error::input(
                "run.duration",
                "(missing)",
                "give run.duration (s) or run.steps (DEM steps)",
            ));
        }
    };
    let total = (duration / dt).round() as u64;
    let every = case.output.every.max(1);
    let case_text = toml::to_string(case).map_err(|e| Error::io("case", e))?;
    let mut state = DriverState::default();
    let restarted_from = opts.restart.clone();
    if let Some(path) = &opts.restart {
        state = resume(path, &mut coupled)?;
        observer.message(&format!(
            "restarted from {} at gas step {} (t = {:e} s)",
            path.display(),
            coupled.gas.steps,
            coupled.gas.time
        ));
    }
    let series_path = opts.out.join("series.csv");
    let kept = crate::run::rows_up_to(
        &series_path,
        restarted_from.as_ref().map(|_| coupled.gas.steps),
    );
    // bubbles.csv likewise keeps only the rows up to the checkpoint (a fresh run none)
    let bubbles_path = opts.out.join("bubbles.csv");
    let kept_bubbles = crate::run::rows_up_to(
        &bubbles_path,
        restarted_from.as_ref().map(|_| coupled.gas.steps),
    );
    if kept_bubbles.is_empty() {
        if bubbles_path.exists() {
            std::fs::remove_file(&bubbles_path).map_err(io_err(&bubbles_path))?;
        }
    } else {
        std::fs::write(&bubbles_path, format!("{BUBBLES_HEADER}\n{kept_bubbles}"))
            .map_err(io_err(&bubbles_path))?;
    }
    let file = std::fs::File::create(&series_path).map_err(io_err(&series_path))?;
    let mut series = std::io::BufWriter::new(file);
    writeln!(series, "{}", series_header()).map_err(io_err(&series_path))?;
    series
        .write_all(kept.as_bytes())
        .map_err(io_err(&series_path))?;
    let write_checkpoint = |c: &CfdDem, state: &DriverState, name: String| -> Result<PathBuf> {
        let path = opts.out.join(&name);
        let header = Header {
            granflow_version: env!("CARGO_PKG_VERSION").into(),
            case: case_text.clone(),
            steps: c.dem.steps,
            time: c.dem.time,
            dt: c.dem.settings.dt,
            collisions: c.dem.stats.collisions,
            list_builds: c.dem.list.builds,
            driver: serde_json::to_value(state).map_err(|e| Error::io("checkpoint", e))?,
        };
        checkpoint::write(&path, &header, &c.dem)?;
        let (time, steps, u, p, eps_old, eps_face_old) = c.gas.state();
        let held = c.held_force();
        let hx: Vec<f64> = held.iter().map(|f| f.x).collect();
        let hy: Vec<f64> = held.iter().map(|f| f.y).collect();
        let hz: Vec<f64> = held.iter().map(|f| f.z).collect();
        let mut arrays: Vec<&[f64]> = vec![&[], p, eps_old, &hx, &hy, &hz];
        let clock = [time, steps as f64];
        arrays[0] = &clock;
        arrays.extend(u.iter().map(|v| v.as_slice()));
        arrays.extend(eps_face_old.iter().map(|v| v.as_slice()));
        checkpoint::write_arrays(&gas_checkpoint(&path), &header, &arrays)?;
        Ok(path)
    };
    let mut last_checkpoint = restarted_from.clone();
    let mut write_row = |c: &CfdDem, s: &BedState, iters: usize, loop_s: f64| -> Result<()> {
        let load = wall_load(c, flow_axis);
        let (mg, mp) = c.momentum();
        let ke: f64 = c
            .dem
            .particles
            .velocity
            .iter()
            .zip(&c.dem.particles.mass)
            .map(|(v, m)| 0.5 * m * v.length_squared())
            .sum();
        writeln!(
            series,
            "{},{:.10e},{:.6e},{:.10e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.4},{},{:.6e},{:.4},{:.6e}",
            c.gas.steps,
            c.gas.time,
            s.inflow,
            s.pressure_drop,
            s.bed_height,
            ke,
            mg.x,
            mg.y,
            mg.z,
            mp.x,
            mp.y,
            mp.z,
            c.stats.max_phi,
            iters,
            c.gas.cell_velocity().iter().map(|v| v[0].abs().max(v[1].abs()).max(v[2].abs())).fold(0.0, f64::max),
            loop_s,
            load,
        )
        .map_err(io_err(&series_path))
    };
    let end_time = total as f64 * dt;
    if restarted_from.is_none() {
        let first = bed_state(&coupled, flow_axis, gas_cfg.inflow_at(0.0));
        state.samples.push(first);
        write_row(&coupled, &first, 0, 0.0)?;
        if case.output.vtk {
            gas_frame(&coupled, &opts.out, &mut state.pvd_gas)?;
            crate::run::vtk_frame(&coupled.dem, &opts.out, &mut state.pvd_particles)?;
        }
        if case.vibration.is_some() {
            let mut log = crate::vibrated::VibratedLog::new(case, &coupled.dem);
            log.observe(case, &coupled.dem, end_time, &opts.out, observer);
            state.vibrated = Some(log);
        }
    }
    let mut status = Status::Completed;
    let mut error = None;
    let mut last_report = Instant::now();
    let ramp_top = gas_cfg.ramp.iter().map(|r| r[1]).fold(0.0, f64::max);
    let h_min = coupled
        .gas
        .grid()
        .spacing
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    while coupled.gas.steps < total {
        let step = coupled.gas.steps + 1;
        if opts.stop.load(Ordering::Relaxed) {
            status = Status::Interrupted;
            break;
        }
        let t0 = Instant::now();
        let t = coupled.gas.time + dt;
        if let Some((a, bottom)) = flow_axis {
            let u = gas_cfg.inflow_at(t);
            let mut v = [0.0; 3];
            v[a] = if bottom == 0 { u } else { -u };
            coupled.gas.settings.boundaries[a][bottom] = Boundary::Inflow { velocity: v };
            let grid = *coupled.gas.grid();
            coupled.gas.inflow_profile = jet_profile(&gas_cfg, &grid, flow_axis, u)?;
        }
        let stepped = coupled.step();
        state.loop_s += t0.elapsed().as_secs_f64();
        state.particle_steps += (coupled.dem.particles.len() * coupled.substeps) as f64;
        if let Err(e) = stepped {
            observer.message(&format!("error: {e}"));
            status = Status::Unstable;
            // the state is broken: keep it apart, never over the last good checkpoint
            let _ = write_checkpoint(
                &coupled,
                &state,
                format!("checkpoint_unstable_{:010}.gfc", coupled.gas.steps),
            );
            error = Some(e);
            break;
        }
        let stable = coupled.gas.stable_dt(gas_cfg.max_courant, 0.0);
        if dt > stable {
            let e = Error::unstable(
                "gas Courant limit",
                format!(
                    "at t = {:.6e} s the gas step {:.3e} s exceeds the limit {:.3e} s (Courant {} on cells of {:.3e} m): lower run.dt or gas.substeps",
                    coupled.gas.time, dt, stable, gas_cfg.max_courant, h_min
                ),
            );
            observer.message(&format!("error: {e}"));
            status = Status::Unstable;
            let _ = write_checkpoint(
                &coupled,
                &state,
                format!("checkpoint_unstable_{:010}.gfc", coupled.gas.steps),
            );
            error = Some(e);
            break;
        }
        if gas_cfg
            .average_from
            .is_some_and(|t| coupled.gas.time >= t - 0.5 * dt)
        {
            let eps = coupled.gas.compact(&coupled.gas.eps_cell);
            state.averages.add(&coupled, &eps);
            if let Some((up, bottom)) = flow_axis {
                let tracker = state
                    .bubbles
                    .get_or_insert_with(|| BubbleTracker::new(gas_cfg.bubble_threshold));
                let periodic = std::array::from_fn(|a| {
                    coupled.gas.settings.boundaries[a][0] == Boundary::Periodic
                });
                tracker.sample(
                    &eps,
                    coupled.gas.grid(),
                    periodic,
                    up,
                    bottom,
                    coupled.gas.time,
                );
                if step % every == 0 || step == total {
                    let (t, steps) = (coupled.gas.time, coupled.gas.steps);
                    bubble_row(&opts.out, steps, t, tracker.current(), tracker)?;
                }
            }
        }
        if let Some(log) = state.vibrated.as_mut()
            && log.observe(case, &coupled.dem, end_time, &opts.out, observer)
            && case.output.vtk
            && case.output.vtk_every == 0
            && step < total
        {
            gas_frame(&coupled, &opts.out, &mut state.pvd_gas)?;
            crate::run::vtk_frame(&coupled.dem, &opts.out, &mut state.pvd_particles)?;
        }
        let last_poisson = coupled.last_gas.poisson_iterations;
        let inflow = gas_cfg.inflow_at(coupled.gas.time);
        let in_hold = ramp_top > 0.0 && inflow >= 0.98 * ramp_top;
        let row = step % every == 0 || step == total;
        let in_window = flow_axis.is_some()
            && gas_cfg
                .average_from
                .is_some_and(|t| coupled.gas.time >= t - 0.5 * dt);
        if in_hold || in_window || row {
            let s = bed_state(&coupled, flow_axis, inflow);
            if let Some((a, bottom)) = flow_axis
                && (in_hold || in_window)
            {
                let sign = if bottom == 0 { 1.0 } else { -1.0 };
                let (_, mp) = coupled.momentum();
                if in_hold {
                    state.hold.add(&s, coupled.gas.time, sign * mp[a]);
                }
                if in_window {
                    state.window.add(&s, coupled.gas.time, sign * mp[a]);
                }
            }
            if row {
                state.samples.push(s);
                write_row(&coupled, &s, last_poisson, state.loop_s)?;
            }
        }
        if case.output.vtk && case.output.vtk_every > 0 && step % case.output.vtk_every == 0 {
            gas_frame(&coupled, &opts.out, &mut state.pvd_gas)?;
            crate::run::vtk_frame(&coupled.dem, &opts.out, &mut state.pvd_particles)?;
        }
        if case.output.checkpoint_every > 0 && step % case.output.checkpoint_every == 0 {
            last_checkpoint = Some(write_checkpoint(
                &coupled,
                &state,
                format!("checkpoint_{step:010}.gfc"),
            )?);
        }
        if last_report.elapsed().as_secs_f64() > 0.25 || step == total {
            last_report = Instant::now();
            observer.progress(&Progress {
                step,
                total_steps: total,
                sim_time: coupled.gas.time,
                end_time,
                particles: coupled.dem.particles.len(),
                particle_steps_per_s: state.particle_steps / state.loop_s.max(1e-12),
            });
        }
    }
    observer.finish();
    if status != Status::Unstable {
        if case.output.vtk {
            gas_frame(&coupled, &opts.out, &mut state.pvd_gas)?;
            crate::run::vtk_frame(&coupled.dem, &opts.out, &mut state.pvd_particles)?;
        }
        let name = format!("checkpoint_{:010}.gfc", coupled.gas.steps);
        if last_checkpoint
            .as_ref()
            .and_then(|p| p.file_name())
            .map(|f| f.to_string_lossy().to_string())
            != Some(name.clone())
        {
            last_checkpoint = Some(write_checkpoint(&coupled, &state, name)?);
        }
    }
    series.flush().map_err(io_err(&series_path))?;
    if state.averages.samples > 0 {
        state.averages.write(&coupled, flow_axis, &opts.out)?;
    }
    let samples = &state.samples;
    let (loop_s, particle_steps) = (state.loop_s, state.particle_steps);

    let mut r = Map::new();
    let last = bed_state(&coupled, flow_axis, gas_cfg.inflow_at(coupled.gas.time));
    r.insert("pressure_drop".into(), json!(last.pressure_drop));
    r.insert("bed_height".into(), json!(last.bed_height));
    let p = &coupled.dem.particles;
    let g = case
        .domain
        .gravity
        .iter()
        .map(|x| x * x)
        .sum::<f64>()
        .sqrt();
    if let Some((a, _)) = flow_axis {
        let area = cross_section(coupled.gas.grid(), a);
        let weight = (p.mass.iter().sum::<f64>() - gas_cfg.reference_density() * p.volume()) * g;
        r.insert("bed_weight_per_area".into(), json!(weight / area));
        if !p.is_empty() && !gas_cfg.ramp.is_empty() {
            let hold = &state.hold;
            let fit = minimum_fluidization(samples, hold);
            if let Some((u_mf, plateau, _)) = fit {
                r.insert("u_mf".into(), json!(u_mf));
                r.insert("dp_plateau".into(), json!(plateau));
                let n = hold.steps.max(1) as f64;
                r.insert("wall_load_plateau".into(), json!(hold.wall_load / n));
                // the rest of the bed's momentum balance over the hold: the change of the
                // particles' momentum per area and time, Pa (dp + load - this = weight)
                if let Some((rate, duration)) = hold.momentum_rate(area) {
                    r.insert("momentum_rate_plateau".into(), json!(rate));
                    r.insert("hold_duration".into(), json!(duration));
                }
            } else {
                r.insert("u_mf".into(), Value::Null);
                r.insert("dp_plateau".into(), Value::Null);
            }
            let d = 2.0 * p.radius.iter().sum::<f64>() / p.len() as f64;
            let rho_p = p.mass.iter().sum::<f64>() / p.volume();
            let mu = gas_cfg.dynamic_viscosity;
            // Ergun needs the packing's void fraction. The bed is only some ten diameters
            // deep, and its loose layers at the distributor and the surface would bias the
            // whole-bed mean: the estimate takes the interior's void fraction over the
            // fixed-bed branch the u_mf is read from (the bed re-settled on the falling
            // branch). For information: the whole settled bed's void fraction from its
            // height just before the gas starts, its interior's, Ergun at the former, and the
            // bed's void fraction on the falling branch where the velocity passes u_mf.
            let start = samples.iter().position(|s| s.inflow > 0.0).unwrap_or(1);
            let settled = &samples[start.saturating_sub(1)];
            let eps_0 = 1.0 - p.volume() / (area * settled.bed_height);
            r.insert("void_fraction_initial".into(), json!(eps_0));
            r.insert(
                "void_fraction_interior_initial".into(),
                json!(settled.interior_void_fraction),
            );
            let peak = samples
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.inflow.total_cmp(&b.1.inflow))
                .map_or(0, |(i, _)| i);
            let u_mf = r["u_mf"].as_f64();
            let eps_mf = u_mf
                .and_then(|u| {
                    samples[peak..]
                        .iter()
                        .min_by(|a, b| (a.inflow - u).abs().total_cmp(&(b.inflow - u).abs()))
                })
                .map_or(eps_0, |s| 1.0 - p.volume() / (area * s.bed_height));
            r.insert("void_fraction_mf".into(), json!(eps_mf));
            let eps_fixed = fit
                .map(|f| f.2)
                .filter(|&e| e > 0.0 && e < 1.0)
                .unwrap_or(settled.interior_void_fraction);
            r.insert("void_fraction_fixed_branch".into(), json!(eps_fixed));
            let rho_g = gas_cfg.reference_density();
            r.insert(
                "u_mf_wen_yu".into(),
                json!(closure::wen_yu_minimum_fluidization(
                    d, rho_p, rho_g, mu, g, eps_fixed
                )),
            );
            for (key, eps) in [("u_mf_ergun", eps_fixed), ("u_mf_ergun_initial", eps_0)] {
                r.insert(
                    key.into(),
                    json!(closure::ergun_minimum_fluidization(
                        d, rho_p, rho_g, mu, g, eps
                    )),
                );
            }
        }
    }
    r.insert("particles".into(), json!(p.len()));
    r.insert("gas_steps".into(), json!(coupled.gas.steps));
    if let Some(log) = &state.vibrated {
        log.finish(case, &opts.out, &mut r)?;
    }
    if state.averages.samples > 0 {
        let (eps, _) = state.averages.fields();
        r.insert("average_samples".into(), json!(state.averages.samples));
        r.insert(
            "average_void_fraction".into(),
            json!(eps.iter().sum::<f64>() / eps.len() as f64),
        );
    }
    if state.window.steps > 0
        && let Some((a, _)) = flow_axis
    {
        // the bed's momentum balance over the averaging window, every gas step: Pa
        let w = &state.window;
        let n = w.steps as f64;
        r.insert("pressure_drop_average".into(), json!(w.pressure_drop / n));
        r.insert("wall_load_average".into(), json!(w.wall_load / n));
        if let Some((rate, _)) = w.momentum_rate(cross_section(coupled.gas.grid(), a)) {
            r.insert("momentum_rate_average".into(), json!(rate));
        }
    }
    if let Some(b) = &state.bubbles {
        r.insert("bubble_samples".into(), json!(b.samples));
        r.insert("bubble_count_mean".into(), json!(b.mean_count()));
        r.insert("bubble_diameter_mean".into(), json!(b.mean_diameter()));
        r.insert(
            "bubble_rise_velocity_mean".into(),
            json!(b.mean_rise_velocity()),
        );
        r.insert("bubbles_formed".into(), json!(b.formed));
        r.insert("bubbles_burst".into(), json!(b.burst));
        r.insert("bubbles_collapsed".into(), json!(b.collapsed));
    }
    let (mg, mp) = coupled.momentum();
    r.insert("gas_momentum".into(), json!(mg.to_array()));
    r.insert("particle_momentum".into(), json!(mp.to_array()));
    let tm = coupled.timers;
    let timing = json!({
        "loop_s": loop_s,
        "particle_steps_per_s": particle_steps / loop_s.max(1e-12),
        "gas_s": tm.gas,
        "mapping_s": tm.mapping,
        "drag_s": tm.drag,
        "dem_s": tm.dem,
        "poisson_s": coupled.gas.poisson_seconds,
    });
    let vtk = case.output.vtk.then_some("particles.pvd");
    finish(
        &opts.out,
        Ending {
            case,
            steps: coupled.dem.steps,
            sim_time: coupled.gas.time,
            wall_start,
            status,
            error,
            restarted_from,
            derived: derived.into_iter().collect(),
            checkpoint: last_checkpoint,
        },
        Value::Object(r),
        timing,
        ("particles", vtk),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use granflow_core::Vec3;

    /// Simple cubic packing of spheres of diameter `d` at spacing `d`: `n` x `n` columns of
    /// `layers` layers on a floor at z = 0.
    fn simple_cubic(n: usize, layers: usize, d: f64) -> Vec<Vec3> {
        (0..layers)
            .flat_map(|k| {
                (0..n * n).map(move |c| {
                    let (i, j) = (c % n, c / n);
                    Vec3::new(
                        (i as f64 + 0.5) * d,
                        (j as f64 + 0.5) * d,
                        (k as f64 + 0.5) * d,
                    )
                })
            })
            .collect()
    }

    #[test]
    fn the_interior_void_fraction_of_a_lattice_bed_is_the_lattice_s() {
        // 12 layers: bed height 2 x mean = 12 d, the interior slab [2 d, 10 d] holds whole
        // lattice cells, each one sphere: 1 - pi / 6 (simple cubic), to round-off
        let d = 1e-3;
        let x = simple_cubic(4, 12, d);
        let radius = vec![0.5 * d; x.len()];
        let area = 16.0 * d * d;
        let eps = interior_void_fraction(&x, &radius, 2, 0.0, 12.0 * d, area);
        assert!(
            (eps - (1.0 - std::f64::consts::PI / 6.0)).abs() < 1e-12,
            "{eps}"
        );
        // a bed of 4 layers is thinner than six diameters: the whole bed's mean, which for
        // a whole number of lattice layers is the same
        let x = simple_cubic(4, 4, d);
        let eps = interior_void_fraction(&x, &radius[..x.len()], 2, 0.0, 4.0 * d, area);
        assert!(
            (eps - (1.0 - std::f64::consts::PI / 6.0)).abs() < 1e-12,
            "{eps}"
        );
        // the interior leaves out what lies outside it: spheres added 1 d above the top
        // layer's surface do not change it (the slab ends 2 d below the bed height)
        let mut x = simple_cubic(4, 12, d);
        x.push(Vec3::new(2.0 * d, 2.0 * d, 12.5 * d));
        let radius = vec![0.5 * d; x.len()];
        let eps = interior_void_fraction(&x, &radius, 2, 0.0, 12.0 * d, area);
        assert!(
            (eps - (1.0 - std::f64::consts::PI / 6.0)).abs() < 1e-12,
            "{eps}"
        );
    }
}
