//! Validation of the staggered-grid Navier-Stokes solver: the lid-driven cavity against
//! Ghia, Ghia & Shin (1982), the decaying Taylor-Green vortex (Taylor & Green 1937) and
//! plane Poiseuille flow.

use super::{Check, Curve, Plot, Validation};
use crate::config::parse_case;
use crate::fluid_run::{self, GHIA_X, GHIA_Y};
use crate::run::{Quiet, RunOptions, Status, run_case};
use granflow_core::{Error, Result};
use std::f64::consts::PI;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// The cavity case of examples/cavity.toml.
pub const CAVITY: &str = include_str!("../../../../examples/cavity.toml");

pub const SRC_GHIA: &str = "Ghia, Ghia & Shin (1982), J. Comput. Phys. 48:387, Tables I and II";

/// Ghia et al. (1982) Table I: u on the vertical centreline at [`GHIA_Y`], Re = 100 and 400.
pub const GHIA_U: [[f64; 17]; 2] = [
    [
        1.0, 0.84123, 0.78871, 0.73722, 0.68717, 0.23151, 0.00332, -0.13641, -0.20581, -0.2109,
        -0.15662, -0.1015, -0.06434, -0.04775, -0.04192, -0.03717, 0.0,
    ],
    [
        1.0, 0.75837, 0.68439, 0.61756, 0.55892, 0.29093, 0.16256, 0.02135, -0.11477, -0.17119,
        -0.32726, -0.24299, -0.14612, -0.10338, -0.09266, -0.08186, 0.0,
    ],
];

/// Ghia et al. (1982) Table II: v on the horizontal centreline at [`GHIA_X`], Re = 100 and 400.
pub const GHIA_V: [[f64; 17]; 2] = [
    [
        0.0, -0.05906, -0.07391, -0.08864, -0.10313, -0.16914, -0.22445, -0.24533, 0.05454,
        0.17527, 0.17507, 0.16077, 0.12317, 0.1089, 0.10091, 0.09233, 0.0,
    ],
    [
        0.0, -0.12146, -0.15663, -0.19254, -0.22847, -0.23827, -0.44993, -0.38598, 0.05186,
        0.30174, 0.30203, 0.28124, 0.22965, 0.2092, 0.19713, 0.1836, 0.0,
    ],
];

/// Index into [`GHIA_V`]`[1]` of the value treated as a misprint: Table II, Re = 400,
/// x = 0.9063, v = -0.23827, which contradicts its neighbours (-0.22847 at x = 0.9453 and
/// -0.44993 at x = 0.8594): a smooth profile passes between -0.33 and -0.39 there.
pub const GHIA_V400_SUSPECT: usize = 5;

/// Runs case text with overrides into a scratch folder and returns summary.json.
pub fn run_text(text: &str, set: &[String], name: &str) -> Result<serde_json::Value> {
    let case = parse_case(text, set)?;
    let out = std::env::temp_dir().join(format!("granflow-validate-{name}"));
    let _ = std::fs::remove_dir_all(&out);
    let opts = RunOptions {
        out,
        restart: None,
        stop: Arc::new(AtomicBool::new(false)),
    };
    let o = run_case(&case, std::path::Path::new("."), &opts, &mut Quiet)?;
    if o.status != Status::Completed {
        return Err(o
            .error
            .unwrap_or_else(|| Error::unstable("run", "did not complete")));
    }
    Ok(o.summary)
}

/// The steady cavity at Reynolds number `re` on `n x n` cells: (u at GHIA_Y, v at GHIA_X,
/// steady reached, summary).
pub fn cavity(re: f64, n: usize) -> Result<(Vec<f64>, Vec<f64>, bool, serde_json::Value)> {
    cavity_with(re, n, &[])
}

/// [`cavity`] with more `--set` overrides (e.g. `fluid.solver=lbm`).
pub fn cavity_with(
    re: f64,
    n: usize,
    extra: &[String],
) -> Result<(Vec<f64>, Vec<f64>, bool, serde_json::Value)> {
    let mut set = vec![
        format!("fluid.viscosity={}", 1.0 / re),
        format!("grid.cells=[{n},{n}]"),
    ];
    set.extend(extra.iter().cloned());
    let tag: String = extra
        .join("-")
        .chars()
        .filter(|c| c.is_alphanumeric())
        .collect();
    let s = run_text(CAVITY, &set, &format!("cavity-{re}-{n}{tag}"))?;
    let r = &s["results"];
    let get = |k: &str| -> Vec<f64> { serde_json::from_value(r[k].clone()).unwrap_or_default() };
    let (u, v) = (get("u_vertical_centreline"), get("v_horizontal_centreline"));
    let steady = r["steady"].as_bool().unwrap_or(false);
    Ok((u, v, steady, s))
}

pub fn validate_cavity() -> Result<Validation> {
    cavity_validation(
        "cavity",
        "Lid-driven cavity at Re = 100 and 400 on 128 x 128 against Ghia et al. (1982)",
        &[],
    )
}

/// The cavity checks for the solver that `extra` selects; plots are prefixed by `name`.
pub fn cavity_validation(name: &str, title: &str, extra: &[String]) -> Result<Validation> {
    let mut val = Validation {
        name: name.into(),
        title: title.into(),
        ..Default::default()
    };
    for (col, re, bound) in [(0, 100.0, 0.01), (1, 400.0, 0.02)] {
        let (u, v, steady, s) = cavity_with(re, 128, extra)?;
        val.checks.push(Check::absolute(
            format!("Re = {re}: reached steady state (1 = yes)"),
            steady as u8 as f64,
            1.0,
            0.0,
            "run.steady_tolerance = 1e-4 m/s^2 reached within run.duration",
        ));
        let du = (0..17)
            .map(|k| (u[k] - GHIA_U[col][k]).abs())
            .fold(0.0, f64::max);
        let mut dv = 0.0f64;
        for k in 0..17 {
            if col == 1 && k == GHIA_V400_SUSPECT {
                val.notes.push(format!(
                    "Re = 400, x = {}: v = {:.5} against Ghia's {:.5} (deviation {:.4}); this tabulated value contradicts its neighbours and is left out of the bound",
                    GHIA_X[k],
                    v[k],
                    GHIA_V[col][k],
                    (v[k] - GHIA_V[col][k]).abs()
                ));
                continue;
            }
            dv = dv.max((v[k] - GHIA_V[col][k]).abs());
        }
        val.checks.push(Check::absolute(
            format!("Re = {re}: max abs(u - u_Ghia) / U_lid, vertical centreline"),
            du,
            0.0,
            bound,
            SRC_GHIA,
        ));
        val.checks.push(Check::absolute(
            format!("Re = {re}: max abs(v - v_Ghia) / U_lid, horizontal centreline"),
            dv,
            0.0,
            bound,
            SRC_GHIA,
        ));
        let per_step = match s["results"]["poisson_iterations_per_step"].as_f64() {
            Some(it) => format!(", {it:.2} Poisson iterations per step"),
            None => format!(
                ", tau = {:.4}, lattice Mach {:.3}",
                s["derived"]["tau"].as_f64().unwrap_or(0.0),
                s["derived"]["lattice_mach"].as_f64().unwrap_or(0.0)
            ),
        };
        val.notes.push(format!(
            "Re = {re}: {} steps to t = {:.2} s, {:.1} s wall{per_step}",
            s["steps"],
            s["sim_time"].as_f64().unwrap_or(0.0),
            s["wall_time_s"].as_f64().unwrap_or(0.0),
        ));
        let tag = re as u32;
        val.plots.push(Plot {
            file: format!("{name}_u_re{tag}.png"),
            title: format!("Cavity Re = {re}: u on the vertical centreline"),
            x_label: "y / L".into(),
            y_label: "u / U_lid".into(),
            curves: vec![
                Curve {
                    label: "Ghia et al. 1982".into(),
                    points: GHIA_Y.iter().copied().zip(GHIA_U[col]).rev().collect(),
                    markers: false,
                },
                Curve {
                    label: "granflow 128^2".into(),
                    points: GHIA_Y.iter().copied().zip(u.iter().copied()).collect(),
                    markers: true,
                },
            ],
            log_y: false,
        });
        val.plots.push(Plot {
            file: format!("{name}_v_re{tag}.png"),
            title: format!("Cavity Re = {re}: v on the horizontal centreline"),
            x_label: "x / L".into(),
            y_label: "v / U_lid".into(),
            curves: vec![
                Curve {
                    label: "Ghia et al. 1982".into(),
                    points: GHIA_X.iter().copied().zip(GHIA_V[col]).rev().collect(),
                    markers: false,
                },
                Curve {
                    label: "granflow 128^2".into(),
                    points: GHIA_X.iter().copied().zip(v.iter().copied()).collect(),
                    markers: true,
                },
            ],
            log_y: false,
        });
    }
    Ok(val)
}

/// 2-D periodic Taylor-Green vortex on [0, 1]^2, nu = 0.01 m^2/s, U = 1 m/s, RK3 in time.
pub const TAYLOR_GREEN: &str = r#"
[run]
name = "taylor-green"
duration = 0.25
dt_safety = 0.5
[output]
every = 1
vtk = false
[domain]
lo = [0.0, 0.0, 0.0]
hi = [1.0, 1.0, 0.01]
periodic = [true, true, false]
[grid]
cells = [64, 64]
[fluid]
solver = "cfd"
density = 1.0
viscosity = 0.01
time_scheme = "rk3"
[fluid.poisson]
solver = "fft"
[fluid.initial]
kind = "taylor-green"
velocity = [1.0, 0.0, 0.0]
"#;

/// Exact energy decay rate of the Taylor-Green vortex above: 2 nu (kx^2 + ky^2), 1/s.
pub fn taylor_green_exact_rate() -> f64 {
    4.0 * 0.01 * (2.0 * PI).powi(2)
}

/// Energy decay rate (least-squares slope of -ln E against t) on n x n cells, 1/s.
pub fn taylor_green_rate(n: usize) -> Result<f64> {
    let case = parse_case(TAYLOR_GREEN, &[format!("grid.cells=[{n},{n}]")])?;
    let mut sc = fluid_run::build(&case)?;
    let steps = (0.25 / sc.dt).ceil() as usize;
    let dt = 0.25 / steps as f64;
    let mut rows = vec![(0.0, sc.cfd.kinetic_energy())];
    for _ in 0..steps {
        sc.cfd.step(dt)?;
        rows.push((sc.cfd.time, sc.cfd.kinetic_energy()));
    }
    let m = rows.len() as f64;
    let (mt, ml) = rows
        .iter()
        .fold((0.0, 0.0), |a, &(t, e)| (a.0 + t / m, a.1 + e.ln() / m));
    let (num, den) = rows.iter().fold((0.0, 0.0), |a, &(t, e)| {
        (a.0 + (t - mt) * (e.ln() - ml), a.1 + (t - mt) * (t - mt))
    });
    Ok(-num / den)
}

/// Largest |u - exact| over the x faces at t_end on n x n cells, m/s.
pub fn taylor_green_error(n: usize, t_end: f64) -> Result<f64> {
    taylor_green_error_with(n, t_end, "central")
}

/// [`taylor_green_error`] with the given `fluid.convection` scheme.
pub fn taylor_green_error_with(n: usize, t_end: f64, convection: &str) -> Result<f64> {
    let case = parse_case(
        TAYLOR_GREEN,
        &[
            format!("grid.cells=[{n},{n}]"),
            format!("fluid.convection={convection}"),
        ],
    )?;
    let mut sc = fluid_run::build(&case)?;
    let steps = (t_end / sc.dt).ceil() as usize;
    let dt = t_end / steps as f64;
    for _ in 0..steps {
        sc.cfd.step(dt)?;
    }
    let k = 2.0 * PI;
    let decay = (-2.0 * 0.01 * k * k * t_end).exp();
    let h = 1.0 / n as f64;
    let mut err = 0.0f64;
    for j in 0..n {
        for i in 0..n {
            let (x, y) = (i as f64 * h, (j as f64 + 0.5) * h);
            let u = sc.cfd.velocity_at([x, y, 0.005])[0];
            err = err.max((u - (k * x).sin() * (k * y).cos() * decay).abs());
        }
    }
    Ok(err)
}

pub fn validate_taylor_green() -> Result<Validation> {
    let mut v = Validation {
        name: "taylor-green".into(),
        title: "Decaying Taylor-Green vortex (2-D, periodic): decay rate and order of accuracy"
            .into(),
        ..Default::default()
    };
    let src = "Taylor & Green (1937): E(t) = E0 exp(-2 nu (kx^2 + ky^2) t)";
    let exact = taylor_green_exact_rate();
    v.checks.push(Check::relative(
        "kinetic-energy decay rate at 64^2 [1/s]",
        taylor_green_rate(64)?,
        exact,
        1e-3,
        src,
    ));
    let grids = [16usize, 32, 64];
    let mut errors = Vec::new();
    for n in grids {
        errors.push(taylor_green_error(n, 0.1)?);
    }
    for k in 0..2 {
        let order = (errors[k] / errors[k + 1]).log2();
        v.checks.push(Check::absolute(
            format!(
                "order of the velocity error, {} -> {} cells",
                grids[k],
                grids[k + 1]
            ),
            order.min(2.0),
            2.0,
            0.1,
            "second-order central differences on the MAC grid: measured order >= 1.9",
        ));
        v.notes.push(format!(
            "measured order {order:.3} between {}^2 and {}^2",
            grids[k],
            grids[k + 1]
        ));
    }
    v.plots.push(Plot {
        file: "taylor_green_error.png".into(),
        title: "Taylor-Green vortex: max velocity error at t = 0.1 s".into(),
        x_label: "cells per side".into(),
        y_label: "max |u - u_exact| [m/s]".into(),
        curves: vec![
            Curve {
                label: "slope 2".into(),
                points: grids
                    .iter()
                    .map(|&n| (n as f64, errors[0] * (16.0 / n as f64).powi(2)))
                    .collect(),
                markers: false,
            },
            Curve {
                label: "granflow".into(),
                points: grids
                    .iter()
                    .zip(&errors)
                    .map(|(&n, &e)| (n as f64, e))
                    .collect(),
                markers: true,
            },
        ],
        log_y: true,
    });
    Ok(v)
}

/// Plane Poiseuille flow: a channel of height 1 m (32 cells), periodic in x, driven by
/// dp/dx = -3 Pa/m, rho = 2 kg/m^3, nu = 1 m^2/s; 2.5 s is 25 e-folding times of the slowest mode.
pub const POISEUILLE: &str = r#"
[run]
name = "poiseuille"
duration = 2.5
dt_safety = 0.9
[output]
every = 1000
vtk = false
[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.1, 1.0, 0.01]
periodic = [true, false, false]
[grid]
cells = [4, 32]
[fluid]
solver = "cfd"
density = 2.0
viscosity = 1.0
pressure_gradient = [-3.0, 0.0, 0.0]
"#;

/// Largest |u - G y (H - y) / (2 mu)| / u_max over the x faces after 2.5 s, and the largest |v|.
pub fn poiseuille_deviation() -> Result<(f64, f64)> {
    let case = parse_case(POISEUILLE, &[])?;
    let mut sc = fluid_run::build(&case)?;
    let steps = (2.5 / sc.dt).ceil() as usize;
    for _ in 0..steps {
        sc.cfd.step(sc.dt)?;
    }
    let (g, mu) = (3.0, 2.0 * 1.0);
    let umax = g / (2.0 * mu) * 0.25;
    let (mut worst, mut vmax) = (0.0f64, 0.0f64);
    for j in 0..32 {
        let y = (j as f64 + 0.5) / 32.0;
        for i in 0..4 {
            let u = sc.cfd.velocity_at([i as f64 * 0.025, y, 0.005]);
            worst = worst.max((u[0] - g / (2.0 * mu) * y * (1.0 - y)).abs() / umax);
            vmax = vmax.max(u[1].abs());
        }
    }
    Ok((worst, vmax))
}

pub fn validate_poiseuille() -> Result<Validation> {
    let (dev, vmax) = poiseuille_deviation()?;
    Ok(Validation {
        name: "poiseuille".into(),
        title: "Plane Poiseuille flow driven by a pressure gradient".into(),
        checks: vec![
            Check::absolute(
                "max abs(u - u_exact) / u_max",
                dev,
                0.0,
                1e-8,
                "u(y) = G y (H - y) / (2 mu), e.g. White, Viscous Fluid Flow, sec. 3-2",
            ),
            Check::absolute(
                "max abs(v) [m/s]",
                vmax,
                0.0,
                1e-12,
                "no cross-flow in a fully developed channel",
            ),
        ],
        ..Default::default()
    })
}

/// A reproducible right-hand side with every mode present (a linear congruential sequence).
fn noise(n: usize, seed: u64) -> Vec<f64> {
    let mut x = seed;
    (0..n)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        })
        .collect()
}

/// Iterations of `kind` to a relative residual 1e-8 (max norm) from a zero guess on an n^3
/// unit box with homogeneous Neumann walls, and the solution.
pub fn poisson_iterations(
    kind: granflow_fluid::poisson::SolverKind,
    n: usize,
    bc: granflow_fluid::poisson::PoissonBc,
    relative: f64,
) -> Result<(usize, Vec<f64>)> {
    use granflow_fluid::poisson::{MultigridOptions, PoissonProblem, Tolerance, new_solver};
    let grid = granflow_fluid::Grid::new(&[n, n, n], [0.0; 3], [1.0; 3])?;
    let problem = PoissonProblem {
        grid,
        bc: [[bc; 2]; 3],
    };
    let mut solver = new_solver(kind, &problem, &MultigridOptions::default())?;
    let rhs = noise(grid.len(), 7);
    let mut phi = vec![0.0; grid.len()];
    let rep = solver.solve(
        &rhs,
        &mut phi,
        &Tolerance {
            relative,
            absolute: 0.0,
            max_iterations: 100,
        },
    )?;
    if !rep.converged {
        return Err(Error::unstable(
            "Poisson solve",
            format!("{} did not converge at {n}^3", solver.name()),
        ));
    }
    Ok((rep.iterations, phi))
}

pub fn validate_poisson() -> Result<Validation> {
    use granflow_fluid::poisson::{PoissonBc, SolverKind};
    let mut v = Validation {
        name: "poisson".into(),
        title: "Pressure Poisson solvers: grid-independent multigrid convergence, FFT agreement"
            .into(),
        ..Default::default()
    };
    let src = "multigrid convergence is independent of the grid size (Brandt 1977; Trottenberg, Oosterlee & Schuller 2001): iterations constant within 2 from 32^3 to 128^3";
    for kind in [SolverKind::Multigrid, SolverKind::MgPcg] {
        let mut its = Vec::new();
        for n in [32, 64, 128] {
            its.push(poisson_iterations(kind, n, PoissonBc::Neumann, 1e-8)?.0);
        }
        let spread = its.iter().max().unwrap() - its.iter().min().unwrap();
        v.checks.push(Check::absolute(
            format!(
                "{}: spread of iterations to 1e-8 over 32^3, 64^3, 128^3",
                kind.name()
            ),
            spread as f64,
            0.0,
            2.0,
            src,
        ));
        v.notes.push(format!(
            "{}: {its:?} iterations at 32^3, 64^3, 128^3 (Neumann walls, relative residual 1e-8 from zero)",
            kind.name()
        ));
    }
    for bc in [PoissonBc::Periodic, PoissonBc::Neumann] {
        let (_, mg) = poisson_iterations(SolverKind::Multigrid, 48, bc, 1e-10)?;
        let (_, fft) = poisson_iterations(SolverKind::Fft, 48, bc, 1e-10)?;
        let scale = fft.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let diff = mg
            .iter()
            .zip(&fft)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        v.checks.push(Check::absolute(
            format!("{bc:?} 48^3: max abs(phi_multigrid - phi_fft) / max abs(phi)"),
            diff / scale,
            0.0,
            1e-8,
            "both solve the same discrete Laplacian: they agree to the solver tolerance (1e-10 residual)",
        ));
    }
    Ok(v)
}
