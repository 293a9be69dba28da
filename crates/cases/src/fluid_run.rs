//! The CFD run driver: builds the staggered-grid solver from the `[grid]` and `[fluid]`
//! sections, chooses and checks the time step, steps to the end (or to steady state), and
//! writes the outputs of the run contract:
//! - `summary.json`: derived numbers (dt, Reynolds, Courant, diffusion number, limits),
//!   results (kinetic energy, divergence, steady state, centreline samples), timing
//!   {loop_s, cell_steps_per_s, poisson_s}
//! - `series.csv`: step, time, dt, kinetic energy, max velocity, change rate, divergence,
//!   Poisson iterations and residual
//! - `fluid_<step>.vti` and `fluid.pvd`: pressure and cell-centred velocity for ParaView
//! - `checkpoint_<step>.gfc`: restart files (face velocities and pressure, bit for bit)

use crate::checkpoint::{self, Header};
use crate::config::Case;
use crate::fluid_config::{FluidBoundaryConfig, FluidConfig};
use crate::output::vtk::{CellField, Pvd, write_image_vti};
use crate::run::{
    Ending, Observer, Outcome, Progress, RunOptions, Status, finish, io_err, rows_up_to,
};
use granflow_core::{Error, Face, Result};
use granflow_fluid::Grid;
use granflow_fluid::cfd::boundary::Boundary;
use granflow_fluid::cfd::{Cfd, CfdSettings, Convection, TimeScheme};
use granflow_fluid::poisson::{MultigridOptions, SolverKind};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;

/// Sample positions of Ghia, Ghia & Shin (1982), J. Comput. Phys. 48:387, Table I (y along the
/// vertical centreline) and Table II (x along the horizontal one), in units of the cavity side.
pub const GHIA_Y: [f64; 17] = [
    1.0, 0.9766, 0.9688, 0.9609, 0.9531, 0.8516, 0.7344, 0.6172, 0.5, 0.4531, 0.2813, 0.1719,
    0.1016, 0.0703, 0.0625, 0.0547, 0.0,
];
pub const GHIA_X: [f64; 17] = [
    1.0, 0.9688, 0.9609, 0.9531, 0.9453, 0.9063, 0.8594, 0.8047, 0.5, 0.2344, 0.2266, 0.1563,
    0.0938, 0.0781, 0.0703, 0.0625, 0.0,
];

/// A CFD case, built and ready to step.
pub struct FluidScenario {
    pub cfd: Cfd,
    /// the fixed time step, s (the first one when adaptive)
    pub dt: f64,
    /// velocity scale U, m/s
    pub velocity_scale: f64,
    /// length scale L, m
    pub length_scale: f64,
    pub derived: Vec<(String, f64)>,
    pub notes: Vec<String>,
}

fn boundary_of(case: &Case, face: Face, cfg: Option<&FluidBoundaryConfig>) -> Boundary {
    match cfg {
        None if case.domain.periodic[face.axis()] => Boundary::Periodic,
        None => Boundary::NoSlip { velocity: [0.0; 3] },
        Some(b) => match b.kind.as_str() {
            "free-slip" => Boundary::FreeSlip,
            "inflow" => Boundary::Inflow {
                velocity: b.velocity,
            },
            "outflow" => Boundary::Outflow {
                pressure: b.pressure,
            },
            "periodic" => Boundary::Periodic,
            _ => Boundary::NoSlip {
                velocity: b.velocity,
            },
        },
    }
}

/// The solver settings of a validated case.
pub fn settings(case: &Case) -> Result<CfdSettings> {
    let fluid = fluid_of(case)?;
    let cells = &case.grid.as_ref().expect("validated").cells;
    let grid = Grid::new(cells, case.domain.lo, case.domain.hi)?;
    let boundaries = std::array::from_fn(|a| {
        std::array::from_fn(|side| {
            let face = Face::ALL[2 * a + side];
            if a >= grid.dim {
                Boundary::Periodic
            } else {
                boundary_of(case, face, fluid.boundary.get(face.name()))
            }
        })
    });
    let mut body: [f64; 3] = std::array::from_fn(|a| -fluid.pressure_gradient[a] / fluid.density);
    if fluid.gravity {
        for (b, g) in body.iter_mut().zip(case.domain.gravity) {
            *b += g;
        }
    }
    let scale = velocity_scale(case, fluid, &grid);
    let h_min = grid.min_spacing();
    Ok(CfdSettings {
        grid,
        boundaries,
        density: fluid.density,
        viscosity: fluid.viscosity,
        bulk_viscosity: fluid.bulk_viscosity,
        body_acceleration: body,
        convection: Convection::from_name(&fluid.convection).expect("validated"),
        time_scheme: TimeScheme::from_name(&fluid.time_scheme).expect("validated"),
        poisson: SolverKind::from_name(&fluid.poisson.solver)?,
        multigrid: MultigridOptions {
            pre_smooth: fluid.poisson.pre_smooth,
            post_smooth: fluid.poisson.post_smooth,
            ..MultigridOptions::default()
        },
        divergence_tolerance: fluid.poisson.tolerance.unwrap_or(1e-8 * scale / h_min),
        poisson_max_iterations: fluid.poisson.max_iterations,
    })
}

pub(crate) fn fluid_of(case: &Case) -> Result<&FluidConfig> {
    case.fluid
        .as_ref()
        .ok_or_else(|| Error::input("fluid", "(missing)", "not a fluid case"))
}

pub(crate) fn length_scale(case: &Case, fluid: &FluidConfig, grid: &Grid) -> f64 {
    fluid.reference_length.unwrap_or_else(|| {
        (0..grid.dim)
            .map(|a| case.domain.hi[a] - case.domain.lo[a])
            .fold(f64::INFINITY, f64::min)
    })
}

/// U: the reference velocity, else the largest boundary or initial speed, else the
/// centreline speed G L^2 / (8 rho nu) of a flow driven by the pressure gradient G, else 1 m/s.
pub(crate) fn velocity_scale(case: &Case, fluid: &FluidConfig, grid: &Grid) -> f64 {
    if let Some(u) = fluid.reference_velocity {
        return u;
    }
    let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let mut u = norm(fluid.initial.velocity);
    for b in fluid.boundary.values() {
        if b.kind != "outflow" && b.kind != "periodic" {
            u = u.max(norm(b.velocity));
        }
    }
    if u == 0.0 {
        let g = norm(fluid.pressure_gradient);
        let l = length_scale(case, fluid, grid);
        u = g * l * l / (8.0 * fluid.density * fluid.viscosity);
    }
    if u > 0.0 { u } else { 1.0 }
}

/// Builds the solver, sets the initial field and chooses the time step.
pub fn build(case: &Case) -> Result<FluidScenario> {
    let fluid = fluid_of(case)?;
    let settings = settings(case)?;
    let grid = settings.grid;
    let u_ref = velocity_scale(case, fluid, &grid);
    let l_ref = length_scale(case, fluid, &grid);
    let mut cfd = Cfd::new(settings)?;
    let init = fluid.initial.clone();
    let lo = case.domain.lo;
    let hi = case.domain.hi;
    match init.kind.as_str() {
        "taylor-green" => {
            let amp = init.velocity[0];
            let k: [f64; 3] = std::array::from_fn(|a| 2.0 * std::f64::consts::PI / (hi[a] - lo[a]));
            let three_d = grid.dim == 3;
            cfd.set_velocity(|x| {
                let (sx, cx) = (k[0] * (x[0] - lo[0])).sin_cos();
                let (sy, cy) = (k[1] * (x[1] - lo[1])).sin_cos();
                let cz = if three_d {
                    (k[2] * (x[2] - lo[2])).cos()
                } else {
                    1.0
                };
                [amp * sx * cy * cz, -amp * cx * sy * cz, 0.0]
            })?;
        }
        _ => {
            cfd.set_velocity(|_| init.velocity)?;
        }
    }

    let mut notes = Vec::new();
    // limits of the start field, with the velocity scale as a floor (it may be at rest)
    let field = cfd.limits_with_floor(u_ref);
    let dim = grid.dim;
    let h = grid.spacing;
    let limit = field.min();
    let dt = match case.run.dt {
        None => case.run.dt_safety * limit,
        Some(dt) if dt <= limit => dt,
        Some(dt) => {
            let (name, factor) = field.worst(dt);
            if case.run.adaptive_dt {
                notes.push(format!(
                    "run.dt = {dt:e} s breaks the {name} limit by {factor:.3}x: reduced to {:e} s",
                    case.run.dt_safety * limit
                ));
                case.run.dt_safety * limit
            } else {
                return Err(Error::input(
                    "run.dt",
                    dt,
                    format!(
                        "breaks the {name} limit by a factor {factor:.3} (stable up to {limit:e} s); lower it, leave it out, or set run.adaptive_dt = true"
                    ),
                ));
            }
        }
    };
    let nu = fluid.viscosity;
    let h_min = grid.min_spacing();
    if fluid.poisson.tolerance.is_none()
        && let Some(steady) = case.run.steady_tolerance
    {
        // the divergence a solve leaves moves the velocity by about tol * h per step: keep
        // that well below the steady-state threshold steady * dt
        let tol = &mut cfd.settings.divergence_tolerance;
        *tol = tol.min(0.01 * steady * dt / h_min);
    }
    let derived = vec![
        ("dt".to_string(), dt),
        ("reynolds".to_string(), u_ref * l_ref / nu),
        ("cell_reynolds".to_string(), u_ref * h_min / nu),
        (
            "courant".to_string(),
            dt * (0..dim).map(|a| u_ref / h[a]).sum::<f64>(),
        ),
        (
            "diffusion_number".to_string(),
            2.0 * nu * dt * (0..dim).map(|a| 1.0 / (h[a] * h[a])).sum::<f64>(),
        ),
        ("dt_courant_limit".to_string(), field.courant),
        ("dt_diffusion_limit".to_string(), field.diffusion),
        ("dt_cell_peclet_limit".to_string(), field.cell_peclet),
        ("velocity_scale".to_string(), u_ref),
        ("length_scale".to_string(), l_ref),
        (
            "divergence_tolerance".to_string(),
            cfd.settings.divergence_tolerance,
        ),
        ("cells".to_string(), grid.len() as f64),
    ];
    Ok(FluidScenario {
        cfd,
        dt,
        velocity_scale: u_ref,
        length_scale: l_ref,
        derived,
        notes,
    })
}

/// Driver state carried by a checkpoint.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct FluidDriver {
    pvd: Vec<(f64, String)>,
    loop_s: f64,
    poisson_s: f64,
    momentum_s: f64,
    cell_steps: f64,
    poisson_iterations: u64,
}

fn vtk_frame(cfd: &Cfd, out: &Path, pvd: &mut Vec<(f64, String)>) -> Result<()> {
    let velocity: Vec<f64> = cfd.cell_velocity().into_iter().flatten().collect();
    let pressure = cfd.cell_pressure();
    write_fluid_frame(
        out,
        pvd,
        (cfd.steps, cfd.time),
        cfd.grid(),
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
        ],
    )
}

/// Writes `fluid_<step>.vti` with `fields` on the cells of `grid` and adds it to
/// `fluid.pvd` (both fluid drivers).
pub(crate) fn write_fluid_frame(
    out: &Path,
    pvd: &mut Vec<(f64, String)>,
    (step, time): (u64, f64),
    grid: &Grid,
    fields: &[CellField],
) -> Result<()> {
    let name = format!("fluid_{step:010}.vti");
    let path = out.join(&name);
    write_image_vti(&path, grid.origin, grid.spacing, grid.cells, fields).map_err(io_err(&path))?;
    pvd.retain(|(_, f)| *f != name);
    pvd.push((time, name));
    let index = out.join("fluid.pvd");
    Pvd::from_entries(pvd.clone())
        .write(&index)
        .map_err(io_err(&index))
}

/// Adds the velocity on the two centrelines of a 2-D box at Ghia et al.'s points, in units
/// of `velocity_scale`, to `results`; `velocity_at` takes a position in m (both drivers).
pub(crate) fn insert_centrelines(
    results: &mut Map<String, Value>,
    case: &Case,
    velocity_scale: f64,
    velocity_at: impl Fn([f64; 3]) -> [f64; 3],
) {
    let (lo, hi) = (case.domain.lo, case.domain.hi);
    let at = |fx: f64, fy: f64| {
        velocity_at([
            lo[0] + fx * (hi[0] - lo[0]),
            lo[1] + fy * (hi[1] - lo[1]),
            0.5 * (lo[2] + hi[2]),
        ])
    };
    let u: Vec<f64> = GHIA_Y
        .iter()
        .map(|&y| at(0.5, y)[0] / velocity_scale)
        .collect();
    let v: Vec<f64> = GHIA_X
        .iter()
        .map(|&x| at(x, 0.5)[1] / velocity_scale)
        .collect();
    results.insert("y_samples".into(), json!(GHIA_Y));
    results.insert("u_vertical_centreline".into(), json!(u));
    results.insert("x_samples".into(), json!(GHIA_X));
    results.insert("v_horizontal_centreline".into(), json!(v));
}

const SERIES_HEADER: &str = "step,time,dt,kinetic_energy,max_velocity,change_rate,divergence_max,poisson_iterations,poisson_residual";

fn series_row(
    w: &mut impl Write,
    cfd: &Cfd,
    dt: f64,
    rep: &granflow_fluid::cfd::StepReport,
) -> std::io::Result<()> {
    writeln!(
        w,
        "{},{:.10e},{:.6e},{:.10e},{:.6e},{:.6e},{:.6e},{},{:.6e}",
        cfd.steps,
        cfd.time,
        dt,
        cfd.kinetic_energy(),
        rep.max_velocity,
        rep.change_rate,
        cfd.divergence_max(),
        rep.poisson_iterations,
        rep.poisson_residual
    )
}

/// Runs a CFD case to its end, to steady state, to a signal or to an instability.
pub fn run_fluid_case(
    case: &Case,
    opts: &RunOptions,
    observer: &mut dyn Observer,
) -> Result<Outcome> {
    if fluid_of(case)?.solver == "lbm" {
        return crate::lbm_run::run_lbm_case(case, opts, observer);
    }
    let wall_start = Instant::now();
    std::fs::create_dir_all(&opts.out).map_err(io_err(&opts.out))?;
    let case_text = toml::to_string(case).map_err(|e| Error::io("case", e))?;
    let fluid = fluid_of(case)?;
    let FluidScenario {
        mut cfd,
        dt,
        velocity_scale,
        derived,
        notes,
        ..
    } = build(case)?;
    for n in &notes {
        observer.message(&format!("note: {n}"));
    }
    let adaptive = case.run.adaptive_dt;
    let (max_steps, end_time) = match (case.run.steps, case.run.duration) {
        (Some(s), _) => (s, s as f64 * dt),
        (None, Some(d)) => (u64::MAX, d),
        (None, None) => {
            return Err(Error::input(
                "run.steps",
                "(missing)",
                "give run.steps or run.duration (s); with run.steady_tolerance they cap the run",
            ));
        }
    };

    let mut state = FluidDriver::default();
    let restarted_from = opts.restart.clone();
    if let Some(path) = &opts.restart {
        let (header, body) = checkpoint::read(path)?;
        if !adaptive && header.dt.to_bits() != dt.to_bits() {
            return Err(Error::input(
                "--restart",
                path.display(),
                format!(
                    "the checkpoint ran with dt = {:e} s but this case gives dt = {dt:e} s",
                    header.dt
                ),
            ));
        }
        let mut arrays = checkpoint::read_arrays(path, &body)?;
        let p = arrays
            .pop()
            .ok_or_else(|| Error::input("--restart", path.display(), "no fluid arrays"))?;
        cfd.restore(header.time, header.steps, arrays, p)?;
        state = serde_json::from_value(header.driver.clone())
            .map_err(|e| Error::input("--restart", path.display(), format!("driver state: {e}")))?;
        observer.message(&format!(
            "restarted from {} at step {} (t = {:e} s)",
            path.display(),
            cfd.steps,
            cfd.time
        ));
    }

    let grid = *cfd.grid();
    observer.message(&format!(
        "case `{}`: CFD on {:?} cells ({}-D), {} convection, {} time stepping, {} Poisson solver",
        case.run.name,
        &grid.cells[..grid.dim],
        grid.dim,
        fluid.convection,
        fluid.time_scheme,
        fluid.poisson.solver
    ));
    for (k, v) in &derived {
        observer.message(&format!("  {k:<34} {v:.6e}"));
    }

    let series_path = opts.out.join("series.csv");
    let kept = rows_up_to(&series_path, restarted_from.as_ref().map(|_| cfd.steps));
    let mut series =
        std::io::BufWriter::new(std::fs::File::create(&series_path).map_err(io_err(&series_path))?);
    writeln!(series, "{SERIES_HEADER}").map_err(io_err(&series_path))?;
    series
        .write_all(kept.as_bytes())
        .map_err(io_err(&series_path))?;
    let mut last = granflow_fluid::cfd::StepReport::default();
    if restarted_from.is_none() {
        series_row(&mut series, &cfd, dt, &last).map_err(io_err(&series_path))?;
        if case.output.vtk {
            vtk_frame(&cfd, &opts.out, &mut state.pvd)?;
        }
    }

    let write_checkpoint = |cfd: &Cfd, state: &FluidDriver, dt: f64, name: String| {
        let path = opts.out.join(name);
        let header = Header {
            granflow_version: env!("CARGO_PKG_VERSION").into(),
            case: case_text.clone(),
            steps: cfd.steps,
            time: cfd.time,
            dt,
            collisions: 0,
            list_builds: 0,
            driver: serde_json::to_value(state).unwrap(),
        };
        let (_, _, u, p) = cfd.state();
        let mut arrays: Vec<&[f64]> = u.iter().map(|c| c.as_slice()).collect();
        arrays.push(p);
        checkpoint::write_arrays(&path, &header, &arrays).map(|_| path)
    };

    let every = case.output.every;
    let mut status = Status::Completed;
    let mut error = None;
    let mut steady = false;
    let mut last_checkpoint: Option<PathBuf> = None;
    let mut last_progress = Instant::now();
    let mut dt_now = dt;
    let cells = grid.len() as f64;
    while cfd.steps < max_steps && cfd.time < end_time * (1.0 - 1e-12) {
        if opts.stop.load(Ordering::Relaxed) {
            status = Status::Interrupted;
            break;
        }
        let limits = cfd.limits();
        dt_now = dt;
        if adaptive {
            dt_now = case.run.dt_safety * limits.min();
            if !dt_now.is_finite() {
                dt_now = dt;
            }
        } else {
            let (name, factor) = limits.worst(dt);
            if factor > 1.0 {
                let (comp, at, v) = cfd.fastest_face();
                let e = Error::unstable(
                    format!("{name} limit"),
                    format!(
                        "step {}, t = {:.6e} s: dt = {dt:e} s is {factor:.3}x the stable step; fastest face: u_{} = {v:.4e} m/s at face {:?} (set run.adaptive_dt = true or lower run.dt)",
                        cfd.steps + 1,
                        cfd.time,
                        ["x", "y", "z"][comp],
                        &at[..grid.dim]
                    ),
                );
                observer.message(&format!("error: {e}"));
                status = Status::Unstable;
                error = Some(e);
                break;
            }
        }
        // the last step of a run given by its duration ends exactly at that time
        if case.run.steps.is_none() {
            dt_now = dt_now.min(end_time - cfd.time);
        }
        let t0 = Instant::now();
        let p0 = cfd.poisson_seconds;
        let m0 = cfd.momentum_seconds;
        let stepped = cfd.step(dt_now);
        state.loop_s += t0.elapsed().as_secs_f64();
        state.poisson_s += cfd.poisson_seconds - p0;
        state.momentum_s += cfd.momentum_seconds - m0;
        state.cell_steps += cells;
        match stepped {
            Ok(rep) => {
                state.poisson_iterations += rep.poisson_iterations as u64;
                last = rep;
            }
            Err(e) => {
                observer.message(&format!("error: {e}"));
                status = Status::Unstable;
                let _ = write_checkpoint(
                    &cfd,
                    &state,
                    dt_now,
                    format!("checkpoint_unstable_{:010}.gfc", cfd.steps),
                );
                error = Some(e);
                break;
            }
        }
        let s = cfd.steps;
        if s % every == 0 {
            series_row(&mut series, &cfd, dt_now, &last).map_err(io_err(&series_path))?;
        }
        if case.output.vtk && case.output.vtk_every > 0 && s % case.output.vtk_every == 0 {
            vtk_frame(&cfd, &opts.out, &mut state.pvd)?;
        }
        if case.output.checkpoint_every > 0 && s % case.output.checkpoint_every == 0 {
            last_checkpoint = Some(write_checkpoint(
                &cfd,
                &state,
                dt_now,
                format!("checkpoint_{s:010}.gfc"),
            )?);
        }
        if let Some(tol) = case.run.steady_tolerance
            && last.change_rate < tol
        {
            steady = true;
            observer.message(&format!(
                "steady state at step {s} (t = {:.6e} s): max |du/dt| = {:.3e} m/s^2 < run.steady_tolerance",
                cfd.time, last.change_rate
            ));
            break;
        }
        if last_progress.elapsed().as_secs_f64() > 0.25 {
            last_progress = Instant::now();
            observer.progress(&Progress {
                step: s,
                total_steps: if max_steps == u64::MAX {
                    (end_time / dt).ceil() as u64
                } else {
                    max_steps
                },
                sim_time: cfd.time,
                end_time,
                particles: 0,
                particle_steps_per_s: state.cell_steps / state.loop_s.max(1e-12),
            });
        }
    }
    observer.finish();

    if status != Status::Unstable {
        if cfd.steps % every != 0 {
            series_row(&mut series, &cfd, dt_now, &last).map_err(io_err(&series_path))?;
        }
        if case.output.vtk
            && state.pvd.last().map(|(_, f)| f.clone())
                != Some(format!("fluid_{:010}.vti", cfd.steps))
        {
            vtk_frame(&cfd, &opts.out, &mut state.pvd)?;
        }
        let name = format!("checkpoint_{:010}.gfc", cfd.steps);
        if last_checkpoint
            .as_ref()
            .and_then(|p| p.file_name())
            .map(|f| f.to_string_lossy().to_string())
            != Some(name.clone())
        {
            last_checkpoint = Some(write_checkpoint(&cfd, &state, dt_now, name)?);
        }
    }
    series.flush().map_err(io_err(&series_path))?;

    let mut results = Map::new();
    results.insert("kinetic_energy".into(), json!(cfd.kinetic_energy()));
    results.insert("max_velocity".into(), json!(last.max_velocity));
    results.insert("max_divergence".into(), json!(cfd.divergence_max()));
    results.insert("change_rate".into(), json!(last.change_rate));
    results.insert("steady".into(), json!(steady));
    results.insert(
        "poisson_iterations_per_step".into(),
        json!(state.poisson_iterations as f64 / cfd.steps.max(1) as f64),
    );
    if fluid.centrelines && grid.dim == 2 {
        insert_centrelines(&mut results, case, velocity_scale, |x| cfd.velocity_at(x));
    }
    let timing = json!({
        "loop_s": state.loop_s,
        "cell_steps_per_s": state.cell_steps / state.loop_s.max(1e-12),
        "poisson_s": state.poisson_s,
        "momentum_s": state.momentum_s,
    });
    finish(
        &opts.out,
        Ending {
            case,
            steps: cfd.steps,
            sim_time: cfd.time,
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
