//! Incompressible Navier-Stokes on a staggered (MAC) grid by the projection method
//! (Harlow & Welch 1965; Chorin 1968), in the incremental pressure-correction form of the
//! lecture (../shared/lecture.md, "Solution procedure"):
//!
//!   u^   = u^n - dt/rho grad P^n - dt A^n          tentative velocity, explicit A
//!   lap Phi = rho/dt div u^                         pressure correction (Poisson)
//!   u^n+1 = u^ - dt/rho grad Phi,   P^n+1 = P^n + Phi
//!
//! with A = div(u u) - div(tau)/rho - f the explicit convection, stress and body terms
//! ([`momentum`]). Cell-centred pressure, face-centred velocities ([`layout`]), boundary
//! conditions through ghost values ([`boundary`]). Time integration: forward Euler (as in the
//! lecture) or the three-stage strong-stability-preserving Runge-Kutta scheme of Shu & Osher
//! (1988) with a projection after every stage. The step is bounded by the Courant limit
//! dt sum_a |u_a|/h_a <= C and the diffusion limit 2 nu dt sum_a 1/h_a^2 <= D
//! (6 nu dt / h^2 <= 1 on a cubic 3-D grid), and for forward Euler with central convection
//! also dt sum_a u_a^2 <= 2 nu (the FTCS bound).

pub mod averaged;
pub mod boundary;
pub mod layout;
pub mod momentum;

use crate::grid::Grid;
use crate::poisson::{
    MultigridOptions, PoissonProblem, PoissonSolver, SolverKind, Tolerance, new_solver,
};
use boundary::{Boundary, fill_scalar_ghosts, fill_velocity_ghosts};
use granflow_core::{Error, Result};
use layout::Layout;
use momentum::{
    Central, FaceRange, Minmod, MonotonizedCentral, NoConvection, Stage, Superbee, Tvd, Upwind,
    VanLeer,
};
use rayon::prelude::*;

/// Interpolation of the transported momentum to control-volume faces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Convection {
    /// none: the Stokes equations
    Stokes,
    Central,
    Upwind,
    Minmod,
    VanLeer,
    Superbee,
    MonotonizedCentral,
}

impl Convection {
    pub const NAMES: &'static [&'static str] = &[
        "central", "upwind", "minmod", "van-leer", "superbee", "mc", "none",
    ];

    pub fn from_name(name: &str) -> Option<Convection> {
        Some(match name {
            "central" => Convection::Central,
            "upwind" => Convection::Upwind,
            "minmod" => Convection::Minmod,
            "van-leer" => Convection::VanLeer,
            "superbee" => Convection::Superbee,
            "mc" => Convection::MonotonizedCentral,
            "none" | "stokes" => Convection::Stokes,
            _ => return None,
        })
    }
}

/// Time integration of the explicit terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeScheme {
    /// forward Euler, one projection per step
    Euler,
    /// SSP Runge-Kutta 3 (Shu & Osher 1988), a projection after each of the three stages
    Rk3,
}

impl TimeScheme {
    pub const NAMES: &'static [&'static str] = &["euler", "rk3"];

    pub fn from_name(name: &str) -> Option<TimeScheme> {
        match name {
            "euler" => Some(TimeScheme::Euler),
            "rk3" => Some(TimeScheme::Rk3),
            _ => None,
        }
    }

    /// (weight of u^n, weight of the stage) per stage.
    fn stages(&self) -> &'static [(f64, f64)] {
        match self {
            TimeScheme::Euler => &[(0.0, 1.0)],
            TimeScheme::Rk3 => &[(0.0, 1.0), (0.75, 0.25), (1.0 / 3.0, 2.0 / 3.0)],
        }
    }

    /// Largest stable Courant number and diffusion number of the scheme
    /// (imaginary- and real-axis extent of the stability region).
    pub fn stability(&self) -> (f64, f64) {
        match self {
            TimeScheme::Euler => (1.0, 1.0),
            TimeScheme::Rk3 => (3f64.sqrt(), 1.25),
        }
    }
}

/// Everything that defines a CFD problem, in SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct CfdSettings {
    pub grid: Grid,
    /// `boundaries[axis][side]`, side 0 the low face
    pub boundaries: [[Boundary; 2]; 3],
    /// kg/m^3
    pub density: f64,
    /// kinematic viscosity, m^2/s
    pub viscosity: f64,
    /// kinematic bulk viscosity, m^2/s
    pub bulk_viscosity: f64,
    /// body acceleration (gravity and a driving pressure gradient -G/rho), m/s^2
    pub body_acceleration: [f64; 3],
    pub convection: Convection,
    pub time_scheme: TimeScheme,
    pub poisson: SolverKind,
    pub multigrid: MultigridOptions,
    /// largest |div u| left after a projection, 1/s
    pub divergence_tolerance: f64,
    pub poisson_max_iterations: usize,
}

/// The stable time steps of the current state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeStepLimits {
    /// Courant: dt sum_a max|u_a| / h_a = C_max, s
    pub courant: f64,
    /// diffusion: 2 nu dt sum_a 1/h_a^2 = D_max, s
    pub diffusion: f64,
    /// forward Euler with central convection: dt sum_a max u_a^2 = 2 nu, s (infinite otherwise)
    pub cell_peclet: f64,
}

impl TimeStepLimits {
    pub fn min(&self) -> f64 {
        self.courant.min(self.diffusion).min(self.cell_peclet)
    }

    /// Name of the limit that binds at `dt` and by what factor it is exceeded (> 1 = broken).
    pub fn worst(&self, dt: f64) -> (&'static str, f64) {
        let all = [
            ("Courant", dt / self.courant),
            ("diffusion (6 nu dt / dx^2 < 1)", dt / self.diffusion),
            ("cell Peclet (dt sum u^2 < 2 nu)", dt / self.cell_peclet),
        ];
        all.into_iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .expect("three limits")
    }
}

/// What one time step did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// Poisson iterations summed over the stages
    pub poisson_iterations: usize,
    /// largest final Poisson residual of the stages, in units of rho/dt * (1/s)
    pub poisson_residual: f64,
    /// max |u^n+1 - u^n| / dt over all faces, m/s^2 (zero at steady state)
    pub change_rate: f64,
    /// largest |u_a| on any face, m/s
    pub max_velocity: f64,
}

/// The staggered-grid incompressible flow solver.
pub struct Cfd {
    pub settings: CfdSettings,
    pub lay: Layout,
    /// face velocities, one padded array per active component, m/s
    pub u: Vec<Vec<f64>>,
    /// cell pressure (padded), Pa
    pub p: Vec<f64>,
    u_old: Vec<Vec<f64>>,
    u_next: Vec<Vec<f64>>,
    ranges: Vec<FaceRange>,
    rhs: Vec<f64>,
    phi: Vec<f64>,
    phi_padded: Vec<f64>,
    poisson: Box<dyn PoissonSolver>,
    /// simulated time, s
    pub time: f64,
    pub steps: u64,
    /// largest |u_a| over the faces of each component after the last step, m/s
    face_speed: [f64; 3],
    /// wall time spent in the Poisson solves, s
    pub poisson_seconds: f64,
    /// wall time spent in the tentative-velocity (momentum) evaluation, s
    pub momentum_seconds: f64,
}

impl Cfd {
    pub fn new(settings: CfdSettings) -> Result<Cfd> {
        let grid = settings.grid;
        let dim = grid.dim;
        check_boundaries(&grid, &settings.boundaries, "fluid.boundary", "grid.cells")?;
        let lay = Layout::new(grid.cells, dim);
        let ranges = unknown_face_ranges(&grid, &settings.boundaries);
        let problem = poisson_problem(&grid, &settings.boundaries);
        let poisson = new_solver(settings.poisson, &problem, &settings.multigrid)?;
        let zeros = || vec![0.0; lay.len()];
        let mut cfd = Cfd {
            u: (0..dim).map(|_| zeros()).collect(),
            u_old: (0..dim).map(|_| zeros()).collect(),
            u_next: (0..dim).map(|_| zeros()).collect(),
            p: zeros(),
            ranges,
            rhs: vec![0.0; grid.len()],
            phi: vec![0.0; grid.len()],
            phi_padded: zeros(),
            poisson,
            lay,
            settings,
            time: 0.0,
            steps: 0,
            face_speed: [0.0; 3],
            poisson_seconds: 0.0,
            momentum_seconds: 0.0,
        };
        cfd.fill_ghosts_all();
        Ok(cfd)
    }

    pub fn grid(&self) -> &Grid {
        &self.settings.grid
    }

    /// Set the velocity from a function of position (m -> m/s), sampled on each face; then
    /// project it so the initial field is divergence-free.
    pub fn set_velocity(&mut self, f: impl Fn([f64; 3]) -> [f64; 3]) -> Result<StepReport> {
        let grid = self.settings.grid;
        let dim = grid.dim;
        for a in 0..dim {
            let r = self.ranges[a];
            for k in r[2][0]..r[2][1] {
                for j in r[1][0]..r[1][1] {
                    for i in r[0][0]..r[0][1] {
                        let c = [i, j, k];
                        let x: [f64; 3] = std::array::from_fn(|b| {
                            let shift = if b == a { 0.0 } else { 0.5 };
                            grid.origin[b] + (c[b] as f64 + shift) * grid.spacing[b]
                        });
                        self.u[a][self.lay.at(i, j, k)] = f(x)[a];
                    }
                }
            }
        }
        self.fill_ghosts_all();
        // a projection with unit weight: removes any divergent part of the given field
        let mut u = std::mem::take(&mut self.u);
        let report = self.project(&mut u, 1.0, 1.0)?;
        self.u = u;
        self.fill_ghosts_all();
        self.refresh_face_speed();
        Ok(StepReport {
            poisson_iterations: report.0,
            poisson_residual: report.1,
            ..Default::default()
        })
    }

    fn fill_velocity(&self, u: &mut [Vec<f64>]) {
        self.fill_velocity_axes(u, true);
    }

    /// The velocity ghosts of every axis, or with `periodic` false of the axes that are not
    /// periodic only: each axis's ghosts come from the lines along it, so a full fill after
    /// the partial one gives the bits of two full fills, whatever the periodic ghosts held
    /// in between.
    fn fill_velocity_axes(&self, u: &mut [Vec<f64>], periodic: bool) {
        for a in 0..self.lay.dim {
            if !periodic && self.settings.boundaries[a][0] == Boundary::Periodic {
                continue;
            }
            for (comp, uc) in u.iter_mut().enumerate() {
                fill_velocity_ghosts(&self.lay, a, comp, &self.settings.boundaries[a], uc);
            }
        }
    }

    fn fill_ghosts_all(&mut self) {
        let mut u = std::mem::take(&mut self.u);
        self.fill_velocity(&mut u);
        self.u = u;
        for a in 0..self.lay.dim {
            fill_scalar_ghosts(
                &self.lay,
                a,
                &self.settings.boundaries[a],
                false,
                &mut self.p,
            );
        }
    }

    /// Recompute the largest |u_a| per component (after the field was set from outside).
    fn refresh_face_speed(&mut self) {
        for a in 0..self.lay.dim {
            let u = &self.u[a];
            self.face_speed[a] = self.face_max(a, |c| (u[c].abs(), 0.0)).0;
        }
    }

    /// The stable time steps of the current field (boundary velocities included).
    pub fn limits(&self) -> TimeStepLimits {
        self.limits_with_floor(0.0)
    }

    /// The stable time steps when every component moves at least at `floor` (m/s): a
    /// velocity scale for a field that is still at rest.
    pub fn limits_with_floor(&self, floor: f64) -> TimeStepLimits {
        let grid = &self.settings.grid;
        let dim = grid.dim;
        let h = grid.spacing;
        let mut speed = [0.0f64; 3];
        for (a, s) in speed.iter_mut().enumerate().take(dim) {
            *s = self.face_speed[a].max(floor);
            for side in self.settings.boundaries.iter().take(dim) {
                for b in side {
                    *s = s.max(b.face_velocity()[a].abs());
                }
            }
        }
        let (c_max, d_max) = self.settings.time_scheme.stability();
        let nu = self.settings.viscosity;
        let courant_rate: f64 = (0..dim).map(|a| speed[a] / h[a]).sum();
        let diffusion_rate: f64 = (0..dim).map(|a| 2.0 * nu / (h[a] * h[a])).sum();
        let speed_sq: f64 = (0..dim).map(|a| speed[a] * speed[a]).sum();
        let cell_peclet = if self.settings.time_scheme == TimeScheme::Euler
            && self.settings.convection == Convection::Central
            && speed_sq > 0.0
        {
            2.0 * nu / speed_sq
        } else {
            f64::INFINITY
        };
        TimeStepLimits {
            courant: if courant_rate > 0.0 {
                c_max / courant_rate
            } else {
                f64::INFINITY
            },
            diffusion: if diffusion_rate > 0.0 {
                d_max / diffusion_rate
            } else {
                f64::INFINITY
            },
            cell_peclet,
        }
    }

    /// Advance by `dt` (s).
    pub fn step(&mut self, dt: f64) -> Result<StepReport> {
        self.step_forced(dt, &mut NoForcing)
    }

    /// Advance by `dt` (s) with `forcing` applied to the tentative velocity of every stage
    /// before its projection (the lecture's solution procedure with the IBM force).
    pub fn step_forced(&mut self, dt: f64, forcing: &mut dyn StageForcing) -> Result<StepReport> {
        let dim = self.lay.dim;
        for a in 0..dim {
            self.u_old[a].copy_from_slice(&self.u[a]);
        }
        let s = &self.settings;
        let base = Stage {
            w_old: 0.0,
            w_stage: 1.0,
            dt,
            inv_rho: 1.0 / s.density,
            nu: s.viscosity,
            lambda: s.bulk_viscosity - 2.0 / 3.0 * s.viscosity,
            body: s.body_acceleration,
        };
        let mut report = StepReport::default();
        for &(w_old, w_stage) in s.time_scheme.stages() {
            let stage = Stage {
                w_old,
                w_stage,
                ..base
            };
            let mut next = std::mem::take(&mut self.u_next);
            let t0 = std::time::Instant::now();
            {
                let u: Vec<&[f64]> = self.u.iter().map(|v| v.as_slice()).collect();
                for (a, out) in next.iter_mut().enumerate() {
                    self.predict_component(a, &u, &stage, out);
                }
            }
            self.momentum_seconds += t0.elapsed().as_secs_f64();
            if forcing.active() {
                // the ghosts the forcing reads (on periodic axes it may wrap instead), then
                // all of them again from what it left
                self.fill_velocity_axes(&mut next, forcing.reads_periodic_ghosts());
                forcing.apply(self, &mut next, w_stage * dt)?;
            }
            self.fill_velocity(&mut next);
            let (iters, resid) = self.project(&mut next, w_stage, dt)?;
            self.fill_velocity(&mut next);
            self.u_next = std::mem::replace(&mut self.u, next);
            report.poisson_iterations += iters;
            report.poisson_residual = report.poisson_residual.max(resid);
        }
        for a in 0..dim {
            fill_scalar_ghosts(
                &self.lay,
                a,
                &self.settings.boundaries[a],
                false,
                &mut self.p,
            );
        }
        let mut change = 0.0f64;
        let mut vmax = 0.0f64;
        for a in 0..dim {
            let (u, old) = (&self.u[a], &self.u_old[a]);
            let (c, v) = self.face_max(a, |c| ((u[c] - old[c]).abs(), u[c].abs()));
            change = nan_max(change, c);
            vmax = nan_max(vmax, v);
            self.face_speed[a] = v;
        }
        if !(change.is_finite() && vmax.is_finite()) {
            return Err(Error::unstable(
                "velocity not finite",
                format!("step {}, t = {:.6e} s", self.steps + 1, self.time + dt),
            ));
        }
        report.change_rate = change / dt;
        report.max_velocity = vmax;
        self.time += dt;
        self.steps += 1;
        Ok(report)
    }

    /// Max over every face of component `a` (ghosts excluded) of the pair `f(index)`.
    fn face_max(&self, a: usize, f: impl Fn(usize) -> (f64, f64) + Sync) -> (f64, f64) {
        let r = self.ranges_all_faces(a);
        let lay = self.lay;
        let rows: Vec<(isize, isize)> = (r[2][0]..r[2][1])
            .flat_map(|k| (r[1][0]..r[1][1]).map(move |j| (j, k)))
            .collect();
        rows.par_iter()
            .with_min_len(8)
            .map(|&(j, k)| {
                let base = lay.at(0, j, k) as isize;
                let mut m = (0.0f64, 0.0f64);
                for i in r[0][0]..r[0][1] {
                    let q = f((base + i) as usize);
                    m = (nan_max(m.0, q.0), nan_max(m.1, q.1));
                }
                m
            })
            .reduce(|| (0.0, 0.0), |p, q| (nan_max(p.0, q.0), nan_max(p.1, q.1)))
    }

    fn predict_component(&self, a: usize, u: &[&[f64]], stage: &Stage, out: &mut [f64]) {
        let lay = &self.lay;
        let h = self.settings.grid.spacing;
        let r = &self.ranges[a];
        let old = &self.u_old[a];
        let p = &self.p;
        macro_rules! go {
            ($c:ty) => {
                match (lay.dim, a) {
                    (3, 0) => momentum::predict::<$c, 3, 0>(lay, h, u, old, p, stage, r, out),
                    (3, 1) => momentum::predict::<$c, 3, 1>(lay, h, u, old, p, stage, r, out),
                    (3, _) => momentum::predict::<$c, 3, 2>(lay, h, u, old, p, stage, r, out),
                    (_, 0) => momentum::predict::<$c, 2, 0>(lay, h, u, old, p, stage, r, out),
                    _ => momentum::predict::<$c, 2, 1>(lay, h, u, old, p, stage, r, out),
                }
            };
        }
        match self.settings.convection {
            Convection::Stokes => go!(NoConvection),
            Convection::Central => go!(Central),
            Convection::Upwind => go!(Tvd<Upwind>),
            Convection::Minmod => go!(Tvd<Minmod>),
            Convection::VanLeer => go!(Tvd<VanLeer>),
            Convection::Superbee => go!(Tvd<Superbee>),
            Convection::MonotonizedCentral => go!(Tvd<MonotonizedCentral>),
        }
    }

    /// Make `u` divergence-free: lap Phi = rho / (w dt) div u, u -= w dt / rho grad Phi,
    /// P += Phi. Returns (iterations, final residual).
    fn project(&mut self, u: &mut [Vec<f64>], w: f64, dt: f64) -> Result<(usize, f64)> {
        let lay = self.lay;
        let grid = self.settings.grid;
        let rho = self.settings.density;
        let scale = rho / (w * dt);
        divergence_compact(&lay, &grid, u, &mut self.rhs);
        self.rhs.par_iter_mut().for_each(|r| *r *= scale);
        self.phi.iter_mut().for_each(|x| *x = 0.0);
        let tol = Tolerance {
            relative: 0.0,
            absolute: self.settings.divergence_tolerance * scale,
            max_iterations: self.settings.poisson_max_iterations,
        };
        let t0 = std::time::Instant::now();
        let rep = self.poisson.solve(&self.rhs, &mut self.phi, &tol)?;
        self.poisson_seconds += t0.elapsed().as_secs_f64();
        if !rep.converged {
            return Err(Error::unstable(
                "pressure Poisson solve did not converge",
                format!(
                    "step {}: {} iterations of {}, residual {:.3e} > tolerance {:.3e} (raise fluid.poisson.max_iterations or the tolerance)",
                    self.steps + 1,
                    rep.iterations,
                    self.poisson.name(),
                    rep.final_residual,
                    tol.absolute
                ),
            ));
        }
        lay.scatter_cells(&self.phi, &mut self.phi_padded);
        for a in 0..lay.dim {
            fill_scalar_ghosts(
                &lay,
                a,
                &self.settings.boundaries[a],
                true,
                &mut self.phi_padded,
            );
        }
        let phi = &self.phi_padded;
        let factor = w * dt / rho;
        for (a, ua) in u.iter_mut().enumerate() {
            let r = self.ranges[a];
            let sa = lay.stride[a];
            let inv_h = 1.0 / grid.spacing[a];
            ua.par_chunks_mut(lay.ext[0])
                .enumerate()
                .for_each(|(row, urow)| {
                    let (j, k) = lay.row_coords(row);
                    if j < r[1][0] || j >= r[1][1] || k < r[2][0] || k >= r[2][1] {
                        return;
                    }
                    let base = lay.at(0, j, k);
                    for i in r[0][0]..r[0][1] {
                        let c = (base as isize + i) as usize;
                        let local = (i + lay.g[0] as isize) as usize;
                        urow[local] -= factor * (phi[c] - phi[c - sa]) * inv_h;
                    }
                });
        }
        let p = &mut self.p;
        p.par_iter_mut()
            .zip(phi.par_iter())
            .with_min_len(4096)
            .for_each(|(p, f)| *p += f);
        Ok((rep.iterations, rep.final_residual / scale))
    }

    /// Largest |div u| over the cells, 1/s.
    pub fn divergence_max(&self) -> f64 {
        let mut d = vec![0.0; self.settings.grid.len()];
        divergence_compact(&self.lay, &self.settings.grid, &self.u, &mut d);
        max_abs(&d)
    }

    /// Kinetic energy 1/2 rho sum u_a^2 V over the faces of each component, J.
    pub fn kinetic_energy(&self) -> f64 {
        let grid = &self.settings.grid;
        let mut sum = 0.0;
        for a in 0..grid.dim {
            let r = self.ranges_all_faces(a);
            for k in r[2][0]..r[2][1] {
                for j in r[1][0]..r[1][1] {
                    let base = self.lay.at(0, j, k);
                    for i in r[0][0]..r[0][1] {
                        let v = self.u[a][(base as isize + i) as usize];
                        sum += v * v;
                    }
                }
            }
        }
        0.5 * self.settings.density * sum * grid.cell_volume()
    }

    /// The faces of component `a` that the solver updates (interior index ranges per axis,
    /// half-open; boundary faces with a fixed normal velocity excluded).
    pub fn unknown_faces(&self, a: usize) -> FaceRange {
        self.ranges[a]
    }

    /// Adds `du` (m/s) to every face of component `a` (ghosts included): a uniform shift,
    /// which keeps the field divergence-free; for fully periodic axes only.
    pub fn shift_velocity(&mut self, a: usize, du: f64) {
        self.u[a].iter_mut().for_each(|v| *v += du);
        self.refresh_face_speed();
    }

    /// Mean of component `a` over its faces (each face once), m/s: the superficial velocity
    /// of a periodic box.
    pub fn mean_velocity(&self, a: usize) -> f64 {
        let r = self.ranges_all_faces(a);
        let u = &self.u[a];
        let mut sum = 0.0;
        let mut count = 0usize;
        for k in r[2][0]..r[2][1] {
            for j in r[1][0]..r[1][1] {
                let base = self.lay.at(0, j, k) as isize;
                let mut row = 0.0;
                for i in r[0][0]..r[0][1] {
                    row += u[(base + i) as usize];
                }
                sum += row;
                count += (r[0][1] - r[0][0]) as usize;
            }
        }
        sum / count as f64
    }

    /// Every face of component `a` once (boundary faces at half weight are counted whole:
    /// they carry the wall velocity, usually zero).
    fn ranges_all_faces(&self, a: usize) -> FaceRange {
        all_faces(
            &self.settings.grid,
            &self.settings.boundaries,
            self.ranges[a],
            a,
        )
    }

    /// Velocity at point `x` (m), each component interpolated (bi/trilinear) from its faces, m/s.
    pub fn velocity_at(&self, x: [f64; 3]) -> [f64; 3] {
        let grid = &self.settings.grid;
        let mut out = [0.0; 3];
        for (a, o) in out.iter_mut().enumerate().take(grid.dim) {
            // position in index space of component a's storage
            let mut base = [0isize; 3];
            let mut frac = [0.0; 3];
            for b in 0..grid.dim {
                let shift = if b == a { 0.0 } else { 0.5 };
                let s = (x[b] - grid.origin[b]) / grid.spacing[b] - shift;
                let f = s.floor();
                base[b] = f as isize;
                frac[b] = s - f;
            }
            let corners = if grid.dim == 3 { 8 } else { 4 };
            let mut v = 0.0;
            for m in 0..corners {
                let mut w = 1.0;
                let mut idx = [0isize; 3];
                for b in 0..grid.dim {
                    let bit = (m >> b) & 1;
                    idx[b] = base[b] + bit as isize;
                    w *= if bit == 1 { frac[b] } else { 1.0 - frac[b] };
                }
                v += w * self.sample(a, idx);
            }
            *o = v;
        }
        out
    }

    /// Stored value of component `a` at index `idx`, except that a tangential ghost behind a
    /// wall or inflow face is replaced by the linear one (2 w - u_0), so that interpolation
    /// between the first interior value and the ghost meets the wall velocity on the face.
    fn sample(&self, a: usize, idx: [isize; 3]) -> f64 {
        let n = self.settings.grid.cells;
        for b in 0..self.lay.dim {
            if b == a {
                continue;
            }
            let side = if idx[b] < 0 {
                0
            } else if idx[b] >= n[b] as isize {
                1
            } else {
                continue;
            };
            if let Boundary::NoSlip { velocity } | Boundary::Inflow { velocity } =
                self.settings.boundaries[b][side]
            {
                let mut m = idx;
                m[b] = if side == 0 {
                    -1 - idx[b]
                } else {
                    2 * n[b] as isize - 1 - idx[b]
                };
                return 2.0 * velocity[a] - self.u[a][self.lay.at(m[0], m[1], m[2])];
            }
        }
        self.u[a][self.lay.at(idx[0], idx[1], idx[2])]
    }

    /// The face with the largest |u_a|: (component, interior coordinates, value in m/s).
    pub fn fastest_face(&self) -> (usize, [isize; 3], f64) {
        let mut best = (0, [0; 3], 0.0f64);
        for a in 0..self.lay.dim {
            for (c, v) in self.u[a].iter().enumerate() {
                let x = self.lay.coords(c);
                let inside = (0..self.lay.dim).all(|b| {
                    let last = self.lay.n[b] as isize - if b == a { 0 } else { 1 };
                    x[b] >= 0 && x[b] <= last
                });
                if inside && (v.abs() > best.2.abs() || v.is_nan()) {
                    best = (a, x, *v);
                    if v.is_nan() {
                        return best;
                    }
                }
            }
        }
        best
    }

    /// Cell-centred velocity (mean of the two faces per component), compact, m/s.
    pub fn cell_velocity(&self) -> Vec<[f64; 3]> {
        let grid = &self.settings.grid;
        let [nx, ny, nz] = grid.cells;
        let mut out = Vec::with_capacity(grid.len());
        for k in 0..nz as isize {
            for j in 0..ny as isize {
                for i in 0..nx as isize {
                    let c = self.lay.at(i, j, k);
                    let mut v = [0.0; 3];
                    for (a, va) in v.iter_mut().enumerate().take(grid.dim) {
                        *va = 0.5 * (self.u[a][c] + self.u[a][c + self.lay.stride[a]]);
                    }
                    out.push(v);
                }
            }
        }
        out
    }

    /// Cell pressure, compact (i fastest), Pa.
    pub fn cell_pressure(&self) -> Vec<f64> {
        let mut out = vec![0.0; self.settings.grid.len()];
        self.lay.gather_cells(&self.p, &mut out);
        out
    }

    /// The solver state for a checkpoint: (time, steps, u components, p), padded arrays.
    pub fn state(&self) -> (f64, u64, &[Vec<f64>], &[f64]) {
        (self.time, self.steps, &self.u, &self.p)
    }

    /// Restore a state written by [`Cfd::state`].
    pub fn restore(&mut self, time: f64, steps: u64, u: Vec<Vec<f64>>, p: Vec<f64>) -> Result<()> {
        if u.len() != self.u.len()
            || u.iter().any(|c| c.len() != self.lay.len())
            || p.len() != self.lay.len()
        {
            return Err(Error::input(
                "restart",
                "checkpoint",
                "the checkpoint's grid differs from the case's grid",
            ));
        }
        self.time = time;
        self.steps = steps;
        self.u = u;
        self.p = p;
        self.refresh_face_speed();
        Ok(())
    }
}

/// Checks a set of boundary faces: periodic faces in pairs, walls moving only tangentially,
/// at least two cells on a bounded axis; errors name `key` (the faces) and `cells_key`.
pub(crate) fn check_boundaries(
    grid: &Grid,
    boundaries: &[[Boundary; 2]; 3],
    key: &str,
    cells_key: &str,
) -> Result<()> {
    for a in 0..grid.dim {
        let [lo, hi] = boundaries[a];
        if (lo == Boundary::Periodic) != (hi == Boundary::Periodic) {
            return Err(Error::input(
                key,
                format!("{lo:?} / {hi:?}"),
                format!("axis {a}: a periodic face needs a periodic opposite face"),
            ));
        }
        for b in [lo, hi] {
            if let Boundary::NoSlip { velocity } = b
                && velocity[a] != 0.0
            {
                return Err(Error::input(
                    format!("{key}.velocity"),
                    format!("{velocity:?}"),
                    format!(
                        "a wall normal to axis {a} may only move tangentially (component {a} must be 0)"
                    ),
                ));
            }
        }
        if lo != Boundary::Periodic && grid.cells[a] < 2 {
            return Err(Error::input(
                cells_key,
                format!("{:?}", &grid.cells[..grid.dim]),
                format!("axis {a} is bounded by walls and needs at least 2 cells"),
            ));
        }
    }
    Ok(())
}

/// The faces each velocity component solves for: every face, less those whose normal
/// velocity a boundary fixes, plus the face of an outflow (interior index ranges, half-open).
pub(crate) fn unknown_face_ranges(grid: &Grid, boundaries: &[[Boundary; 2]; 3]) -> Vec<FaceRange> {
    let dim = grid.dim;
    (0..dim)
        .map(|a| {
            let mut r: FaceRange = [[0, 1]; 3];
            for (b, rb) in r.iter_mut().enumerate().take(dim) {
                let n = grid.cells[b] as isize;
                *rb = [0, n];
                if b == a {
                    let [lo, hi] = boundaries[a];
                    if lo.fixes_normal_velocity() {
                        rb[0] = 1;
                    }
                    if matches!(hi, Boundary::Outflow { .. }) {
                        rb[1] = n + 1;
                    }
                }
            }
            r
        })
        .collect()
}

/// Every face of component `a` once, boundary faces included, from its unknown faces.
pub(crate) fn all_faces(
    grid: &Grid,
    boundaries: &[[Boundary; 2]; 3],
    unknown: FaceRange,
    a: usize,
) -> FaceRange {
    let mut r = unknown;
    let n = grid.cells[a] as isize;
    r[a] = if boundaries[a][0] == Boundary::Periodic {
        [0, n]
    } else {
        [0, n + 1]
    };
    r
}

/// The pressure-correction problem of a set of boundary faces.
pub(crate) fn poisson_problem(grid: &Grid, boundaries: &[[Boundary; 2]; 3]) -> PoissonProblem {
    let bc = std::array::from_fn(|a| {
        if a < grid.dim {
            [boundaries[a][0].poisson_bc(), boundaries[a][1].poisson_bc()]
        } else {
            [crate::poisson::PoissonBc::Neumann; 2]
        }
    });
    PoissonProblem { grid: *grid, bc }
}

/// A forcing of the tentative velocity, applied in every Runge-Kutta stage after the
/// momentum prediction and before the projection (direct forcing, Uhlmann 2005).
pub trait StageForcing {
    /// Whether [`StageForcing::apply`] does anything (skips the extra ghost fill if not).
    fn active(&self) -> bool {
        true
    }
    /// Whether [`StageForcing::apply`] reads the ghost layers of periodic axes. A forcing
    /// that wraps its indices into the interior there says `false`, and the ghost fill
    /// before it skips those axes (on a 55^3 periodic grid a full fill costs 4-5 % of a
    /// Stokes step, docs/performance.md).
    fn reads_periodic_ghosts(&self) -> bool {
        true
    }
    /// `u` holds the tentative face velocities of this stage with their ghost values
    /// filled (on periodic axes only if [`StageForcing::reads_periodic_ghosts`]); add the
    /// forcing's increment dt_stage f / rho to the unknown faces ([`Cfd::unknown_faces`]).
    /// `dt_stage` is the stage's weight times the step, s.
    fn apply(&mut self, cfd: &Cfd, u: &mut [Vec<f64>], dt_stage: f64) -> Result<()>;
}

/// No forcing: the plain step.
pub struct NoForcing;

impl StageForcing for NoForcing {
    fn active(&self) -> bool {
        false
    }
    fn apply(&mut self, _: &Cfd, _: &mut [Vec<f64>], _: f64) -> Result<()> {
        Ok(())
    }
}

/// Cell divergence sum_a (u_a[c + e_a] - u_a[c]) / h_a into a compact array, 1/s.
fn divergence_compact(lay: &Layout, grid: &Grid, u: &[Vec<f64>], out: &mut [f64]) {
    let [nx, ny, _] = grid.cells;
    let inv_h: [f64; 3] = std::array::from_fn(|a| 1.0 / grid.spacing[a]);
    out.par_chunks_mut(nx).enumerate().for_each(|(row, o)| {
        let j = (row % ny) as isize;
        let k = (row / ny) as isize;
        let base = lay.at(0, j, k);
        for (i, oi) in o.iter_mut().enumerate() {
            let c = base + i;
            let mut d = 0.0;
            for (a, ua) in u.iter().enumerate() {
                d += (ua[c + lay.stride[a]] - ua[c]) * inv_h[a];
            }
            *oi = d;
        }
    });
}

fn max_abs(v: &[f64]) -> f64 {
    v.par_iter()
        .with_min_len(4096)
        .map(|x| x.abs())
        .reduce(|| 0.0, nan_max)
}

/// max that propagates NaN (f64::max drops it), so a blown-up field is seen.
fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}
