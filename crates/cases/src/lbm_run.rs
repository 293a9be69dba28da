//! The lattice Boltzmann run driver: the same `[grid]` and `[fluid]` sections and outputs as
//! the CFD driver, with `fluid.solver = "lbm"`.
//!
//! SI to lattice units: the lattice spacing dx is the cell size; the time step follows from
//! exactly one of `fluid.mach` (lattice Mach number Ma = U dt / (dx c_s), default 0.05),
//! `fluid.tau` (dt = (tau - 1/2) dx^2 / (3 nu)) or `run.dt`. The relaxation time is then
//! tau = 1/2 + 3 nu dt / dx^2. Runs with Ma > 0.1, where the compressibility error
//! O(Ma^2) grows past a percent, or with tau too close to 1/2 for the collision operator
//! (BGK: tau < 0.51, TRT: tau < 0.5005), are refused unless
//! `fluid.check_lattice_limits = false` (Krueger et al. 2017, "The Lattice Boltzmann
//! Method", sections 4.4 and 7.2). During the run a cell whose lattice Mach number passes
//! 0.4, or whose density is no longer positive and finite, stops it.
//!
//! Outputs: summary.json (derived: dt, dx, tau, tau_minus, lattice_mach, lattice_viscosity,
//! reynolds, ...; results as the CFD driver's plus mass_drift and max_lattice_mach; timing:
//! loop_s, mlups), series.csv, fluid_<step>.vti + fluid.pvd, checkpoint_<step>.gfc.

use crate::checkpoint::{self, Header};
use crate::config::Case;
use crate::fluid_config::{FluidBoundaryConfig, FluidConfig};
use crate::fluid_run::{
    fluid_of, insert_centrelines, length_scale, velocity_scale, write_fluid_frame,
};
use crate::output::vtk::CellField;
use crate::run::{
    Ending, Observer, Outcome, Progress, RunOptions, Status, finish, io_err, rows_up_to,
};
use granflow_core::{Error, Face, Result};
use granflow_fluid::Grid;
use granflow_fluid::lbm::units::LatticeUnits;
use granflow_fluid::lbm::{Collision, LatticeFluid, LbmBoundary, LbmSettings, new_lattice_fluid};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;

/// Lattice Mach number used when neither fluid.mach, fluid.tau nor run.dt fixes dt.
pub const DEFAULT_MACH: f64 = 0.05;
/// Largest lattice Mach number accepted at the start (unless checks are off).
pub const MACH_LIMIT: f64 = 0.1;
/// Lattice Mach number of any cell that stops a run.
pub const RUN_MACH_LIMIT: f64 = 0.4;
/// Smallest relaxation times accepted (unless checks are off): BGK, TRT.
pub const TAU_MIN_BGK: f64 = 0.51;
pub const TAU_MIN_TRT: f64 = 0.5005;

const CS: f64 = 0.577_350_269_189_625_8; // 1 / sqrt(3)

/// A lattice Boltzmann case, built and ready to step.
pub struct LbmScenario {
    pub fluid: Box<dyn LatticeFluid>,
    pub units: LatticeUnits,
    pub grid: Grid,
    /// U and L, m/s and m
    pub velocity_scale: f64,
    pub length_scale: f64,
    pub derived: Vec<(String, f64)>,
    pub collision: String,
}

fn boundary_of(
    case: &Case,
    face: Face,
    cfg: Option<&FluidBoundaryConfig>,
    units: &LatticeUnits,
) -> LbmBoundary {
    let lattice = |v: [f64; 3]| v.map(|x| x / units.velocity());
    match cfg {
        None if case.domain.periodic[face.axis()] => LbmBoundary::Periodic,
        None => LbmBoundary::Wall { velocity: [0.0; 3] },
        Some(b) => match b.kind.as_str() {
            "inflow" => LbmBoundary::Inflow {
                velocity: lattice(b.velocity),
            },
            "outflow" => LbmBoundary::Outflow {
                density: units.density_of_pressure(b.pressure),
            },
            "periodic" => LbmBoundary::Periodic,
            _ => LbmBoundary::Wall {
                velocity: lattice(b.velocity),
            },
        },
    }
}

/// Builds the lattice, converts the case to lattice units and checks the lattice limits.
pub fn build(case: &Case) -> Result<LbmScenario> {
    let fluid: &FluidConfig = fluid_of(case)?;
    let cells = &case.grid.as_ref().expect("validated").cells;
    let grid = Grid::new(cells, case.domain.lo, case.domain.hi)?;
    let dim = grid.dim;
    let dx = grid.spacing[0];
    if grid.spacing[..dim]
        .iter()
        .any(|&h| ((h - dx) / dx).abs() > 1e-9)
    {
        return Err(Error::input(
            "grid.cells",
            format!("{cells:?}"),
            format!(
                "the lattice Boltzmann solver needs cubic cells, these are {:?} m",
                &grid.spacing[..dim]
            ),
        ));
    }
    let lattice = fluid
        .lattice
        .clone()
        .unwrap_or_else(|| if dim == 2 { "d2q9" } else { "d3q19" }.into());
    let lattice_dim = if lattice == "d2q9" { 2 } else { 3 };
    if lattice_dim != dim {
        return Err(Error::input(
            "fluid.lattice",
            format!("\"{lattice}\""),
            format!("a {lattice_dim}-D velocity set on a {dim}-D grid (grid.cells)"),
        ));
    }
    let collision_name = fluid.collision.clone().unwrap_or_else(|| "trt".into());
    let magic = fluid.magic.unwrap_or(3.0 / 16.0);
    let collision = match collision_name.as_str() {
        "bgk" => Collision::Bgk,
        "regularized" => Collision::Regularized,
        _ => Collision::Trt { magic },
    };
    let precision = fluid.precision.clone().unwrap_or_else(|| "f64".into());
    let u_ref = velocity_scale(case, fluid, &grid);
    let l_ref = length_scale(case, fluid, &grid);
    let nu = fluid.viscosity;

    let (dt, key, value) = if let Some(dt) = case.run.dt {
        (dt, "run.dt", dt)
    } else if let Some(tau) = fluid.tau {
        ((tau - 0.5) / 3.0 * dx * dx / nu, "fluid.tau", tau)
    } else {
        let mach = fluid.mach.unwrap_or(DEFAULT_MACH);
        (mach * CS * dx / u_ref, "fluid.mach", mach)
    };
    let units = LatticeUnits {
        dx,
        dt,
        density: fluid.density,
    };
    let tau = units.tau(nu);
    let mach = u_ref / units.velocity() / CS;
    if fluid.check_lattice_limits.unwrap_or(true) {
        if mach > MACH_LIMIT {
            return Err(Error::input(
                key,
                value,
                format!(
                    "gives a lattice Mach number U dt / (dx c_s) = {mach:.4} above {MACH_LIMIT} (U = {u_ref} m/s): the compressibility error grows as Ma^2; lower it, or set fluid.check_lattice_limits = false"
                ),
            ));
        }
        let tau_min = match collision {
            Collision::Bgk => TAU_MIN_BGK,
            Collision::Trt { .. } | Collision::Regularized => TAU_MIN_TRT,
        };
        if tau < tau_min {
            return Err(Error::input(
                key,
                value,
                format!(
                    "gives tau = 1/2 + 3 nu dt / dx^2 = {tau:.6}, below {tau_min} for {collision_name}: the run would be unstable; raise the time step, refine the grid, use fluid.collision = \"trt\", or set fluid.check_lattice_limits = false"
                ),
            ));
        }
    }
    let mut body: [f64; 3] = std::array::from_fn(|a| -fluid.pressure_gradient[a] / fluid.density);
    if fluid.gravity {
        for (b, g) in body.iter_mut().zip(case.domain.gravity) {
            *b += g;
        }
    }
    let force = body.map(|a| a / units.acceleration());
    let boundaries = std::array::from_fn(|a| {
        std::array::from_fn(|side| {
            if a >= dim {
                LbmBoundary::Periodic
            } else {
                let face = Face::ALL[2 * a + side];
                boundary_of(case, face, fluid.boundary.get(face.name()), &units)
            }
        })
    });
    let settings = LbmSettings {
        cells: grid.cells,
        dim,
        tau,
        collision,
        force,
        boundaries,
    };
    let mut lf = new_lattice_fluid(&lattice, &precision, settings)?;
    if !fluid.obstacles.is_empty() {
        let g = grid;
        let obstacles = fluid.obstacles.clone();
        lf.set_obstacles(&|c| {
            let x = g.centre(c[0], c[1], c[2]);
            obstacles.iter().any(|o| o.contains(x))
        });
    }
    let init = fluid.initial.clone();
    let (lo, hi) = (case.domain.lo, case.domain.hi);
    let uv = units.velocity();
    match init.kind.as_str() {
        "taylor-green" => {
            // Taylor & Green (1937): the start velocity with its pressure (lattice units),
            // p = rho U^2 / 4 (cos 2kx + cos 2ky) in 2-D, and the (cos 2kz + 2) / 4 factor in 3-D
            let amp = init.velocity[0] / uv;
            let k: [f64; 3] = std::array::from_fn(|a| 2.0 * std::f64::consts::PI / (hi[a] - lo[a]));
            let g = grid;
            lf.set_equilibrium(&|c| {
                let x = g.centre(c[0], c[1], c[2]);
                let (sx, cx) = (k[0] * (x[0] - lo[0])).sin_cos();
                let (sy, cy) = (k[1] * (x[1] - lo[1])).sin_cos();
                let (c2x, c2y) = (
                    (2.0 * k[0] * (x[0] - lo[0])).cos(),
                    (2.0 * k[1] * (x[1] - lo[1])).cos(),
                );
                let (cz, p) = if dim == 3 {
                    let z = k[2] * (x[2] - lo[2]);
                    (
                        z.cos(),
                        amp * amp / 16.0 * (c2x + c2y) * ((2.0 * z).cos() + 2.0),
                    )
                } else {
                    (1.0, amp * amp / 4.0 * (c2x + c2y))
                };
                (
                    1.0 + 3.0 * p,
                    [amp * sx * cy * cz, -amp * cx * sy * cz, 0.0],
                )
            });
        }
        _ => {
            let u0 = init.velocity.map(|v| v / uv);
            lf.set_equilibrium(&|_| (1.0, u0));
        }
    }
    let s = lf.settings();
    let derived = vec![
        ("dt".to_string(), dt),
        ("dx".to_string(), dx),
        ("tau".to_string(), tau),
        ("tau_minus".to_string(), s.collision.tau_minus(tau)),
        (
            "magic".to_string(),
            (tau - 0.5) * (s.collision.tau_minus(tau) - 0.5),
        ),
        ("lattice_mach".to_string(), mach),
        ("lattice_velocity".to_string(), u_ref / uv),
        ("lattice_viscosity".to_string(), s.viscosity()),
        ("reynolds".to_string(), u_ref * l_ref / nu),
        ("cell_reynolds".to_string(), u_ref * dx / nu),
        ("velocity_scale".to_string(), u_ref),
        ("length_scale".to_string(), l_ref),
        ("sound_speed".to_string(), CS * uv),
        ("cells".to_string(), grid.len() as f64),
    ];
    Ok(LbmScenario {
        fluid: lf,
        units,
        grid,
        velocity_scale: u_ref,
        length_scale: l_ref,
        derived,
        collision: collision_name,
    })
}

/// Driver state carried by a checkpoint.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct LbmDriver {
    pvd: Vec<(f64, String)>,
    loop_s: f64,
    cell_steps: f64,
    mass0: f64,
    /// step of the last change-rate sample
    sampled_at: u64,
}

/// SI fields of the lattice: density (kg/m^3), gauge pressure (Pa), velocity (m/s).
fn si_fields(lf: &dyn LatticeFluid, units: &LatticeUnits) -> (Vec<f64>, Vec<f64>, Vec<[f64; 3]>) {
    let (rho, u) = lf.fields();
    let uv = units.velocity();
    let density = rho.iter().map(|r| r * units.density).collect();
    let pressure = rho.iter().map(|&r| units.pressure_of_density(r)).collect();
    let velocity = u.iter().map(|v| v.map(|x| x * uv)).collect();
    (density, pressure, velocity)
}

fn vtk_frame(
    lf: &dyn LatticeFluid,
    sc: (&LatticeUnits, &Grid),
    time: f64,
    out: &Path,
    pvd: &mut Vec<(f64, String)>,
) -> Result<()> {
    let (units, grid) = sc;
    let (density, pressure, velocity) = si_fields(lf, units);
    let velocity: Vec<f64> = velocity.into_iter().flatten().collect();
    write_fluid_frame(
        out,
        pvd,
        (lf.steps(), time),
        grid,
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
                name: "density",
                components: 1,
                values: &density,
            },
        ],
    )
}

const SERIES_HEADER: &str =
    "step,time,dt,kinetic_energy,max_velocity,change_rate,mass_drift,max_lattice_mach";

/// One sample of the flow: kinetic energy (J), max speed (m/s), max lattice Mach.
struct Sample {
    kinetic_energy: f64,
    max_velocity: f64,
    max_mach: f64,
    /// every density positive and finite, every lattice Mach number within the run limit
    within_limits: bool,
    velocity: Vec<[f64; 3]>,
}

fn sample(lf: &dyn LatticeFluid, units: &LatticeUnits, grid: &Grid) -> Sample {
    let (density, _, velocity) = si_fields(lf, units);
    let mut e = 0.0;
    let mut vmax = 0.0f64;
    let mut finite = density.iter().all(|&r| r.is_finite() && r > 0.0);
    for v in &velocity {
        let s = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
        finite &= s.is_finite();
        e += s;
        vmax = vmax.max(s.sqrt());
    }
    let max_mach = vmax / units.velocity() / CS;
    Sample {
        kinetic_energy: 0.5 * units.density * e * grid.cell_volume(),
        max_velocity: vmax,
        max_mach,
        within_limits: finite && max_mach <= RUN_MACH_LIMIT,
        velocity,
    }
}

/// Runs a lattice Boltzmann case to its end, to steady state, to a signal or to a
/// broken lattice limit.
pub fn run_lbm_case(
    case: &Case,
    opts: &RunOptions,
    observer: &mut dyn Observer,
) -> Result<Outcome> {
    let wall_start = Instant::now();
    std::fs::create_dir_all(&opts.out).map_err(io_err(&opts.out))?;
    let case_text = toml::to_string(case).map_err(|e| Error::io("case", e))?;
    let fluid = fluid_of(case)?;
    let LbmScenario {
        fluid: mut lf,
        units,
        grid,
        velocity_scale,
        derived,
        collision,
        ..
    } = build(case)?;
    let dt = units.dt;
    let total_steps = match (case.run.steps, case.run.duration) {
        (Some(s), _) => s,
        (None, Some(d)) => (d / dt * (1.0 - 1e-12)).ceil() as u64,
        (None, None) => {
            return Err(Error::input(
                "run.steps",
                "(missing)",
                "give run.steps or run.duration (s); with run.steady_tolerance they cap the run",
            ));
        }
    };
    let mut state = LbmDriver {
        mass0: lf.mass(),
        ..Default::default()
    };
    let mut previous: Option<Vec<[f64; 3]>> = None;
    let restarted_from = opts.restart.clone();
    if let Some(path) = &opts.restart {
        let (header, body) = checkpoint::read(path)?;
        if header.dt.to_bits() != dt.to_bits() {
            return Err(Error::input(
                "--restart",
                path.display(),
                format!(
                    "the checkpoint ran with dt = {:e} s but this case gives dt = {dt:e} s",
                    header.dt
                ),
            ));
        }
        let arrays = checkpoint::read_arrays(path, &body)?;
        let [f, prev] = <[Vec<f64>; 2]>::try_from(arrays).map_err(|_| {
            Error::input(
                "--restart",
                path.display(),
                "not a lattice Boltzmann checkpoint",
            )
        })?;
        lf.restore(&f)?;
        lf.set_steps(header.steps);
        if !prev.is_empty() {
            previous = Some(prev.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect());
        }
        state = serde_json::from_value(header.driver.clone())
            .map_err(|e| Error::input("--restart", path.display(), format!("driver state: {e}")))?;
        observer.message(&format!(
            "restarted from {} at step {} (t = {:e} s)",
            path.display(),
            header.steps,
            header.time
        ));
    }
    let time = |lf: &dyn LatticeFluid| lf.steps() as f64 * dt;

    observer.message(&format!(
        "case `{}`: lattice Boltzmann {} on {:?} cells, {} collision, {} ({} kernel, {} pattern)",
        case.run.name,
        lf.lattice(),
        &grid.cells[..grid.dim],
        collision,
        lf.precision(),
        lf.isa(),
        lf.pattern()
    ));
    for (k, v) in &derived {
        observer.message(&format!("  {k:<34} {v:.6e}"));
    }

    let series_path = opts.out.join("series.csv");
    let kept = rows_up_to(&series_path, restarted_from.as_ref().map(|_| lf.steps()));
    let mut series =
        std::io::BufWriter::new(std::fs::File::create(&series_path).map_err(io_err(&series_path))?);
    writeln!(series, "{SERIES_HEADER}").map_err(io_err(&series_path))?;
    series
        .write_all(kept.as_bytes())
        .map_err(io_err(&series_path))?;
    let row = |w: &mut dyn Write, lf: &dyn LatticeFluid, s: &Sample, rate: f64, mass0: f64| {
        writeln!(
            w,
            "{},{:.10e},{:.6e},{:.10e},{:.6e},{:.6e},{:.6e},{:.6e}",
            lf.steps(),
            lf.steps() as f64 * dt,
            dt,
            s.kinetic_energy,
            s.max_velocity,
            rate,
            (lf.mass() - mass0) / mass0,
            s.max_mach
        )
    };
    let mut last = sample(lf.as_ref(), &units, &grid);
    let mut rate = f64::INFINITY;
    if restarted_from.is_none() {
        row(&mut series, lf.as_ref(), &last, rate, state.mass0).map_err(io_err(&series_path))?;
        if case.output.vtk {
            vtk_frame(lf.as_ref(), (&units, &grid), 0.0, &opts.out, &mut state.pvd)?;
        }
        previous = Some(last.velocity.clone());
        state.sampled_at = 0;
    }

    let write_checkpoint =
        |lf: &dyn LatticeFluid, state: &LbmDriver, prev: &Option<Vec<[f64; 3]>>, name: String| {
            let path = opts.out.join(name);
            let header = Header {
                granflow_version: env!("CARGO_PKG_VERSION").into(),
                case: case_text.clone(),
                steps: lf.steps(),
                time: lf.steps() as f64 * dt,
                dt,
                collisions: 0,
                list_builds: 0,
                driver: serde_json::to_value(state).unwrap(),
            };
            let f = lf.populations();
            let p: Vec<f64> = prev.iter().flatten().flatten().copied().collect();
            checkpoint::write_arrays(&path, &header, &[&f, &p]).map(|_| path)
        };

    let every = case.output.every;
    let mut status = Status::Completed;
    let mut error = None;
    let mut steady = false;
    let mut last_checkpoint: Option<PathBuf> = None;
    let mut last_progress = Instant::now();
    let cells = grid.len() as f64;
    while lf.steps() < total_steps {
        if opts.stop.load(Ordering::Relaxed) {
            status = Status::Interrupted;
            break;
        }
        let t0 = Instant::now();
        lf.step();
        state.loop_s += t0.elapsed().as_secs_f64();
        state.cell_steps += cells;
        let s = lf.steps();
        if s % every == 0 || s == total_steps {
            last = sample(lf.as_ref(), &units, &grid);
            // the sample has read every cell: only a broken limit needs the search for it
            if let Some((at, rho, mach)) = (!last.within_limits)
                .then(|| lf.first_unphysical(RUN_MACH_LIMIT))
                .flatten()
            {
                let e = Error::unstable(
                    if rho.is_finite() && rho > 0.0 {
                        "lattice Mach limit"
                    } else {
                        "lattice density"
                    },
                    format!(
                        "step {s}, t = {:.6e} s: cell {:?} has lattice density {rho:.4e} and lattice Mach number {mach:.4} (limit {RUN_MACH_LIMIT}); lower fluid.mach or run.dt, or refine the grid",
                        time(lf.as_ref()),
                        &at[..grid.dim]
                    ),
                );
                observer.message(&format!("error: {e}"));
                status = Status::Unstable;
                let _ = write_checkpoint(
                    lf.as_ref(),
                    &state,
                    &previous,
                    format!("checkpoint_unstable_{s:010}.gfc"),
                );
                error = Some(e);
                break;
            }
            if let Some(prev) = &previous {
                let change = prev
                    .iter()
                    .zip(&last.velocity)
                    .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max))
                    .fold(0.0, f64::max);
                rate = change / ((s - state.sampled_at) as f64 * dt);
            }
            previous = Some(std::mem::take(&mut last.velocity));
            state.sampled_at = s;
            row(&mut series, lf.as_ref(), &last, rate, state.mass0)
                .map_err(io_err(&series_path))?;
        }
        if case.output.vtk && case.output.vtk_every > 0 && s % case.output.vtk_every == 0 {
            vtk_frame(
                lf.as_ref(),
                (&units, &grid),
                time(lf.as_ref()),
                &opts.out,
                &mut state.pvd,
            )?;
        }
        if case.output.checkpoint_every > 0 && s % case.output.checkpoint_every == 0 {
            last_checkpoint = Some(write_checkpoint(
                lf.as_ref(),
                &state,
                &previous,
                format!("checkpoint_{s:010}.gfc"),
            )?);
        }
        if let Some(tol) = case.run.steady_tolerance
            && rate < tol
        {
            steady = true;
            observer.message(&format!(
                "steady state at step {s} (t = {:.6e} s): max |du/dt| = {rate:.3e} m/s^2 < run.steady_tolerance",
                time(lf.as_ref())
            ));
            break;
        }
        if last_progress.elapsed().as_secs_f64() > 0.25 {
            last_progress = Instant::now();
            observer.progress(&Progress {
                step: s,
                total_steps,
                sim_time: time(lf.as_ref()),
                end_time: total_steps as f64 * dt,
                particles: 0,
                particle_steps_per_s: state.cell_steps / state.loop_s.max(1e-12),
            });
        }
    }
    observer.finish();

    if status != Status::Unstable {
        if case.output.vtk
            && state.pvd.last().map(|(_, f)| f.clone())
                != Some(format!("fluid_{:010}.vti", lf.steps()))
        {
            vtk_frame(
                lf.as_ref(),
                (&units, &grid),
                time(lf.as_ref()),
                &opts.out,
                &mut state.pvd,
            )?;
        }
        let name = format!("checkpoint_{:010}.gfc", lf.steps());
        if last_checkpoint
            .as_ref()
            .and_then(|p| p.file_name())
            .map(|f| f.to_string_lossy().to_string())
            != Some(name.clone())
        {
            last_checkpoint = Some(write_checkpoint(lf.as_ref(), &state, &previous, name)?);
        }
    }
    series.flush().map_err(io_err(&series_path))?;

    let mut results = Map::new();
    results.insert("kinetic_energy".into(), json!(last.kinetic_energy));
    results.insert("max_velocity".into(), json!(last.max_velocity));
    results.insert("change_rate".into(), json!(rate));
    results.insert("steady".into(), json!(steady));
    results.insert(
        "mass_drift".into(),
        json!((lf.mass() - state.mass0) / state.mass0),
    );
    results.insert("max_lattice_mach".into(), json!(last.max_mach));
    results.insert("lattice".into(), json!(lf.lattice()));
    results.insert("collision".into(), json!(collision));
    results.insert("precision".into(), json!(lf.precision()));
    if fluid.centrelines && grid.dim == 2 {
        let lo = case.domain.lo;
        let uv = units.velocity();
        insert_centrelines(&mut results, case, velocity_scale, |x| {
            let xi = [(x[0] - lo[0]) / units.dx, (x[1] - lo[1]) / units.dx, 0.5];
            lf.velocity_at(xi).map(|v| v * uv)
        });
    }
    let timing = json!({
        "loop_s": state.loop_s,
        "mlups": state.cell_steps / state.loop_s.max(1e-12) / 1e6,
        "cell_steps_per_s": state.cell_steps / state.loop_s.max(1e-12),
        "isa": lf.isa(),
        "pattern": lf.pattern(),
        "threads": rayon::current_num_threads(),
    });
    finish(
        &opts.out,
        Ending {
            case,
            steps: lf.steps(),
            sim_time: time(lf.as_ref()),
            wall_start,
            status,
            error,
            restarted_from,
            derived,
            checkpoint: last_checkpoint,
        },
        Value::Object(results),
        timing,
        ("fields", case.output.vtk.then_some("fluid.pvd")),
    )
}
