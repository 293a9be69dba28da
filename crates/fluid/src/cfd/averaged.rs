//! The volume-averaged gas of unresolved CFD-DEM ("model A" of Gidaspow 1994, the set II of
//! Zhou, Kuang, Chu & Yu 2010; Kuipers et al. 1992; Hoomans et al. 1996), on the staggered grid
//! and by the projection method of [`super::Cfd`]:
//!
//!   d(eps rho)/dt + div(eps rho u) = 0
//!   d(eps rho u)/dt + div(eps rho u u) = -eps grad P + div(eps tau) + eps rho g - S
//!
//! with u the interstitial gas velocity (m/s), eps the void fraction, tau the Newtonian
//! stress and S = beta (u - v) the drag of the particles per unit volume; the particles feel
//! the drag and -V_p grad P (buoyancy), so that the total pressure force is -grad P.
//!
//! Discretisation (one forward-Euler step of dt, the gas at level n+1 paired with the
//! particles at level n, whose mapping the coupler supplies):
//! - momentum on the faces in conservative flux form: the flux of u_a through each side of its
//!   control volume is the void fraction there (a cell centre, or an edge: the mean of its four
//!   cells) times the advective flux (central or TVD, as the single-phase solver) minus the
//!   viscous stress;
//! - the drag implicit in the gas velocity (semi-implicit, as Kuipers et al. 1992):
//!   (eps_f rho / dt + beta_f) u* = eps_f' rho u^n / dt - div F - eps_f d_a P^n + eps_f rho g_a + s_f,
//!   where eps_f' is the previous step's face void fraction and s_f = sum_p w_pf gamma_p v_p / V_f;
//! - projection: u^n+1 = u* - eps_f / (eps_f rho / dt + beta_f) d_a Phi, P^n+1 = P^n + Phi,
//!   with Phi from continuity, div(eps_f u^n+1) = -(eps^n - eps^n-1) / dt:
//!   div(A grad Phi) = div(eps_f u*) + (eps^n - eps^n-1) / dt,  A = eps_f^2 dt / (eps_f rho + beta_f dt),
//!   a variable-coefficient Poisson equation ([`crate::poisson::variable`]).
//!
//! An isothermal ideal gas (rho = P M / (R T)) keeps the same steps with the density in
//! every flux and face, and the continuity equation gains the compressibility of each cell,
//! eps_c M / (R T) Phi / dt, as the diagonal of the pressure equation (the density in the
//! mass fluxes lagged one step).
//!
//! Because the gas pressure force is -eps_f d_a P^n+1 on every face and the coupler gives the
//! particles -V_p d_a P^n+1 with the same weights (phi_f = 1 - eps_f), and the drag impulse the
//! gas loses is the one the particles gain, gas plus particles conserve momentum to round-off
//! in a periodic box (tested in granflow-couple).

use super::boundary::{Boundary, fill_scalar_ghosts, fill_velocity_ghosts};
use super::layout::Layout;
use super::momentum::{
    Central, FaceRange, FaceValue, Minmod, MonotonizedCentral, NoConvection, Superbee, Tvd, Upwind,
    VanLeer,
};
use super::{
    Convection, StepReport, all_faces, check_boundaries, poisson_problem, unknown_face_ranges,
};
use crate::grid::Grid;
use crate::poisson::{Tolerance, VariablePoisson};
use granflow_core::{Error, Result};
use rayon::prelude::*;

/// What defines the gas.
#[derive(Debug, Clone, PartialEq)]
pub struct GasSettings {
    pub grid: Grid,
    /// `boundaries[axis][side]`
    pub boundaries: [[Boundary; 2]; 3],
    /// kg/m^3 (the reference density of an ideal gas: at the reference pressure)
    pub density: f64,
    /// kinematic viscosity at the reference density, m^2/s (the dynamic viscosity
    /// mu = density * viscosity is what an ideal gas keeps)
    pub viscosity: f64,
    /// isothermal ideal gas: M / (R T), s^2/m^2, so that rho = P M / (R T); None for an
    /// incompressible gas
    pub compressibility: Option<f64>,
    /// m/s^2
    pub gravity: [f64; 3],
    pub convection: Convection,
    /// largest |div(eps u) + d eps/dt| left after a projection, 1/s
    pub divergence_tolerance: f64,
    pub poisson_max_iterations: usize,
}

/// The volume-averaged gas on the MAC grid.
pub struct AveragedGas {
    pub settings: GasSettings,
    pub lay: Layout,
    /// interstitial face velocities per component (padded), m/s
    pub u: Vec<Vec<f64>>,
    /// cell pressure (padded), Pa
    pub p: Vec<f64>,
    /// void fraction per cell (padded; ghosts mirror the interior, or wrap), set by the coupler
    pub eps_cell: Vec<f64>,
    /// the previous step's `eps_cell`
    pub eps_cell_old: Vec<f64>,
    /// void fraction per face of each component (padded), set by the coupler
    pub eps_face: Vec<Vec<f64>>,
    /// the previous step's `eps_face`
    pub eps_face_old: Vec<Vec<f64>>,
    /// drag coefficient per face, kg/(m^3 s): sum_p w_pf gamma_p / V_f
    pub beta_face: Vec<Vec<f64>>,
    /// particle-velocity part of the drag per face, N/m^3: sum_p w_pf gamma_p v_p,a / V_f
    pub source_face: Vec<Vec<f64>>,
    /// gas density per cell (padded), kg/m^3: constant, or P M / (R T)
    pub rho_cell: Vec<f64>,
    diagonal: Vec<f64>,
    u_next: Vec<Vec<f64>>,
    coefficient: Vec<Vec<f64>>,
    ranges: Vec<FaceRange>,
    rhs: Vec<f64>,
    phi: Vec<f64>,
    phi_padded: Vec<f64>,
    poisson: VariablePoisson,
    /// s
    pub time: f64,
    pub steps: u64,
    face_speed: [f64; 3],
    /// wall time in the pressure solves, s
    pub poisson_seconds: f64,
    /// wall time in the momentum prediction, s
    pub momentum_seconds: f64,
    /// a normal velocity per face of one inflow boundary (a jet through part of a
    /// distributor) in place of that boundary's uniform one
    pub inflow_profile: Option<InflowProfile>,
}

/// The normal velocity on each face of an inflow boundary, m/s (positive along the axis).
#[derive(Debug, Clone, PartialEq)]
pub struct InflowProfile {
    pub axis: usize,
    /// 0: the low side, 1: the high side
    pub side: usize,
    /// per boundary face, over the other two axes' cells (the lower-numbered axis fastest)
    pub velocity: Vec<f64>,
}

impl AveragedGas {
    pub fn new(settings: GasSettings) -> Result<AveragedGas> {
        let grid = settings.grid;
        let dim = grid.dim;
        check_boundaries(&grid, &settings.boundaries, "gas.boundary", "gas.cells")?;
        if settings
            .compressibility
            .is_some_and(|k| !(k.is_finite() && k > 0.0))
        {
            return Err(Error::input(
                "gas.temperature",
                format!("{:?}", settings.compressibility),
                "an ideal gas needs a positive M / (R T)",
            ));
        }
        if !(settings.density > 0.0 && settings.viscosity >= 0.0) {
            return Err(Error::input(
                "gas.density",
                settings.density,
                "the gas needs a positive density and a non-negative viscosity",
            ));
        }
        let lay = Layout::new(grid.cells, dim);
        let ranges = unknown_face_ranges(&grid, &settings.boundaries);
        let poisson = VariablePoisson::new(&poisson_problem(&grid, &settings.boundaries))?;
        let len = lay.len();
        let field = |v: f64| vec![v; len];
        let faces = |v: f64| (0..dim).map(|_| vec![v; len]).collect::<Vec<_>>();
        let mut gas = AveragedGas {
            u: faces(0.0),
            p: field(0.0),
            eps_cell: field(1.0),
            eps_cell_old: field(1.0),
            eps_face: faces(1.0),
            eps_face_old: faces(1.0),
            beta_face: faces(0.0),
            source_face: faces(0.0),
            rho_cell: field(settings.density),
            diagonal: Vec::new(),
            u_next: faces(0.0),
            coefficient: faces(0.0),
            ranges,
            rhs: vec![0.0; grid.len()],
            phi: vec![0.0; grid.len()],
            phi_padded: field(0.0),
            poisson,
            lay,
            settings,
            time: 0.0,
            steps: 0,
            face_speed: [0.0; 3],
            inflow_profile: None,
            poisson_seconds: 0.0,
            momentum_seconds: 0.0,
        };
        let mut u = std::mem::take(&mut gas.u);
        gas.fill_velocity(&mut u);
        gas.u = u;
        gas.fill_pressure();
        Ok(gas)
    }

    pub fn grid(&self) -> &Grid {
        &self.settings.grid
    }

    /// The faces of component `a` the solver updates.
    pub fn unknown_faces(&self, a: usize) -> FaceRange {
        self.ranges[a]
    }

    /// Every face of component `a` once, boundary faces included.
    pub fn all_faces(&self, a: usize) -> FaceRange {
        all_faces(
            &self.settings.grid,
            &self.settings.boundaries,
            self.ranges[a],
            a,
        )
    }

    /// Starts the gas from rest with the hydrostatic pressure of the gas alone above the
    /// reference pressure `p_ref` (Pa) at the top of the domain, and uniform fields.
    pub fn set_hydrostatic(&mut self, p_ref: f64) {
        let grid = self.settings.grid;
        let g = self.settings.gravity;
        let rho = self.settings.density;
        let top: [f64; 3] =
            std::array::from_fn(|a| grid.origin[a] + grid.spacing[a] * grid.cells[a] as f64);
        for k in 0..grid.cells[2] as isize {
            for j in 0..grid.cells[1] as isize {
                for i in 0..grid.cells[0] as isize {
                    let c = [i, j, k];
                    let mut p = p_ref;
                    for a in 0..grid.dim {
                        if self.settings.boundaries[a][0] == Boundary::Periodic {
                            continue;
                        }
                        let x = grid.origin[a] + (c[a] as f64 + 0.5) * grid.spacing[a];
                        p += rho * g[a] * (x - top[a]);
                    }
                    self.p[self.lay.at(i, j, k)] = p;
                }
            }
        }
        self.fill_pressure();
        self.update_density();
    }

    /// rho = P M / (R T) on every cell and ghost of an ideal gas.
    fn update_density(&mut self) {
        if let Some(k) = self.settings.compressibility {
            self.rho_cell
                .par_iter_mut()
                .zip(self.p.par_iter())
                .with_min_len(4096)
                .for_each(|(r, p)| *r = k * p);
        }
    }

    /// Copies the current void fractions into the "previous step" fields (call once after the
    /// first mapping, so the first step sees no spurious d eps/dt).
    pub fn settle_void_fraction(&mut self) {
        self.fill_void_ghosts();
        self.eps_cell_old.copy_from_slice(&self.eps_cell);
        for a in 0..self.lay.dim {
            self.eps_face_old[a].copy_from_slice(&self.eps_face[a]);
        }
    }

    fn fill_velocity(&self, u: &mut [Vec<f64>]) {
        for a in 0..self.lay.dim {
            for (comp, uc) in u.iter_mut().enumerate() {
                fill_velocity_ghosts(&self.lay, a, comp, &self.settings.boundaries[a], uc);
            }
        }
        if let Some(profile) = &self.inflow_profile {
            let a = profile.axis;
            let n = self.settings.grid.cells;
            let face = if profile.side == 0 { 0 } else { n[a] as isize };
            let others: Vec<usize> = (0..3).filter(|&b| b != a).collect();
            for j in 0..n[others[1]] {
                for i in 0..n[others[0]] {
                    let mut idx = [0isize; 3];
                    idx[a] = face;
                    idx[others[0]] = i as isize;
                    idx[others[1]] = j as isize;
                    u[a][self.lay.at(idx[0], idx[1], idx[2])] =
                        profile.velocity[i + n[others[0]] * j];
                }
            }
        }
    }

    fn fill_pressure(&mut self) {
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

    /// Ghosts of the cell void fraction: periodic wrap, else mirror (zero gradient); the
    /// face fields of the coupler wrap on periodic axes (the last face is the first).
    fn fill_void_ghosts(&mut self) {
        for a in 0..self.lay.dim {
            let sides = self.settings.boundaries[a];
            if sides[0] != Boundary::Periodic {
                continue;
            }
            for comp in 0..self.lay.dim {
                for field in [
                    &mut self.eps_face[comp],
                    &mut self.beta_face[comp],
                    &mut self.source_face[comp],
                ] {
                    fill_velocity_ghosts(&self.lay, a, comp, &sides, field);
                }
            }
        }
        for a in 0..self.lay.dim {
            let b = self.settings.boundaries[a];
            let sides = b.map(|s| {
                if s == Boundary::Periodic {
                    s
                } else {
                    Boundary::FreeSlip
                }
            });
            fill_scalar_ghosts(&self.lay, a, &sides, false, &mut self.eps_cell);
        }
    }

    /// The stable time step of the current field: Courant number `courant` on the
    /// interstitial velocity (at least `floor`, m/s) and the viscous limit, s.
    pub fn stable_dt(&self, courant: f64, floor: f64) -> f64 {
        let grid = &self.settings.grid;
        let mut rate = 0.0;
        let mut diffusion = 0.0;
        for a in 0..grid.dim {
            let mut s = self.face_speed[a].max(floor);
            for side in &self.settings.boundaries[..grid.dim] {
                for b in side {
                    s = s.max(b.face_velocity()[a].abs());
                }
            }
            if let Some(p) = self.inflow_profile.as_ref().filter(|p| p.axis == a) {
                s = p.velocity.iter().fold(s, |m, v| m.max(v.abs()));
            }
            rate += s / grid.spacing[a];
            diffusion += 2.0 * self.settings.viscosity / (grid.spacing[a] * grid.spacing[a]);
        }
        let c = if rate > 0.0 {
            courant / rate
        } else {
            f64::INFINITY
        };
        let d = if diffusion > 0.0 {
            1.0 / diffusion
        } else {
            f64::INFINITY
        };
        c.min(d)
    }

    /// The state a checkpoint needs: (time, steps, velocity components, pressure, the
    /// previous step's cell and face void fractions), padded arrays.
    #[allow(clippy::type_complexity)]
    pub fn state(&self) -> (f64, u64, &[Vec<f64>], &[f64], &[f64], &[Vec<f64>]) {
        (
            self.time,
            self.steps,
            &self.u,
            &self.p,
            &self.eps_cell_old,
            &self.eps_face_old,
        )
    }

    /// Restores a state written from [`AveragedGas::state`].
    pub fn restore(
        &mut self,
        (time, steps): (f64, u64),
        u: Vec<Vec<f64>>,
        p: Vec<f64>,
        eps_cell_old: Vec<f64>,
        eps_face_old: Vec<Vec<f64>>,
    ) -> Result<()> {
        let len = self.lay.len();
        let dim = self.lay.dim;
        if u.len() != dim
            || eps_face_old.len() != dim
            || u.iter().chain(eps_face_old.iter()).any(|c| c.len() != len)
            || p.len() != len
            || eps_cell_old.len() != len
        {
            return Err(Error::input(
                "--restart",
                "checkpoint",
                "the checkpoint's gas grid differs from the case's grid",
            ));
        }
        self.time = time;
        self.steps = steps;
        self.u = u;
        self.p = p;
        self.eps_cell_old = eps_cell_old;
        self.eps_face_old = eps_face_old;
        self.update_density();
        for a in 0..dim {
            let r = self.all_faces(a);
            let mut m = 0.0f64;
            for (j, k) in rows(&r) {
                let base = self.lay.at(0, j, k) as isize;
                for i in r[0][0]..r[0][1] {
                    m = nan_max(m, self.u[a][(base + i) as usize].abs());
                }
            }
            self.face_speed[a] = m;
        }
        Ok(())
    }

    /// One step of `dt` (s) with the void fractions, drag coefficients and drag sources the
    /// coupler set.
    pub fn step(&mut self, dt: f64) -> Result<StepReport> {
        let dim = self.lay.dim;
        self.fill_void_ghosts();
        let t0 = std::time::Instant::now();
        let mut next = std::mem::take(&mut self.u_next);
        for (a, out) in next.iter_mut().enumerate() {
            self.predict(a, dt, out);
        }
        self.momentum_seconds += t0.elapsed().as_secs_f64();
        self.fill_velocity(&mut next);
        let (iterations, residual) = self.project(&mut next, dt)?;
        self.fill_velocity(&mut next);
        self.u_next = std::mem::replace(&mut self.u, next);
        self.fill_pressure();
        self.update_density();
        let mut change = 0.0f64;
        let mut vmax = 0.0f64;
        for a in 0..dim {
            let r = self.all_faces(a);
            let (u, old) = (&self.u[a], &self.u_next[a]);
            let lay = self.lay;
            let (c, v) = rows(&r)
                .par_iter()
                .map(|&(j, k)| {
                    let base = lay.at(0, j, k) as isize;
                    let mut m = (0.0f64, 0.0f64);
                    for i in r[0][0]..r[0][1] {
                        let q = (base + i) as usize;
                        m = (
                            nan_max(m.0, (u[q] - old[q]).abs()),
                            nan_max(m.1, u[q].abs()),
                        );
                    }
                    m
                })
                .reduce(|| (0.0, 0.0), |p, q| (nan_max(p.0, q.0), nan_max(p.1, q.1)));
            change = nan_max(change, c);
            vmax = nan_max(vmax, v);
            self.face_speed[a] = v;
        }
        if !(change.is_finite() && vmax.is_finite()) {
            return Err(Error::unstable(
                "gas velocity not finite",
                format!("step {}, t = {:.6e} s", self.steps + 1, self.time + dt),
            ));
        }
        for a in 0..dim {
            self.eps_face_old[a].copy_from_slice(&self.eps_face[a]);
        }
        self.eps_cell_old.copy_from_slice(&self.eps_cell);
        self.time += dt;
        self.steps += 1;
        Ok(StepReport {
            poisson_iterations: iterations,
            poisson_residual: residual,
            change_rate: change / dt,
            max_velocity: vmax,
        })
    }

    fn predict(&self, a: usize, dt: f64, out: &mut [f64]) {
        macro_rules! go {
            ($c:ty) => {
                match (self.lay.dim, a) {
                    (3, 0) => self.predict_with::<$c, 3, 0>(dt, out),
                    (3, 1) => self.predict_with::<$c, 3, 1>(dt, out),
                    (3, _) => self.predict_with::<$c, 3, 2>(dt, out),
                    (_, 0) => self.predict_with::<$c, 2, 0>(dt, out),
                    _ => self.predict_with::<$c, 2, 1>(dt, out),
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

    /// Tentative velocity of component `A` with the implicit drag (see the module comment).
    fn predict_with<C: FaceValue, const D: usize, const A: usize>(&self, dt: f64, out: &mut [f64]) {
        let lay = self.lay;
        let s = lay.stride;
        let sa = s[A];
        let h = self.settings.grid.spacing;
        let inv_h: [f64; 3] = std::array::from_fn(|b| 1.0 / h[b]);
        let mu = self.settings.viscosity * self.settings.density;
        let lambda = -2.0 / 3.0 * mu;
        let rho = &self.rho_cell;
        let g = self.settings.gravity[A];
        let range = self.ranges[A];
        let u: Vec<&[f64]> = self.u.iter().map(|v| v.as_slice()).collect();
        let ua = u[A];
        let eps = &self.eps_cell;
        let (eps_f, eps_old, beta, source, p) = (
            &self.eps_face[A],
            &self.eps_face_old[A],
            &self.beta_face[A],
            &self.source_face[A],
            &self.p,
        );
        for (b, rb) in range.iter().enumerate().take(D) {
            assert!(rb[0] >= -1 && rb[1] <= lay.n[b] as isize + 1 && lay.g[b] >= 3);
        }
        // momentum flux of u_A through the low-b side of the control volume of face m
        let flux = |b: usize, m: usize| -> f64 {
            let sb = s[b];
            let (qm2, qm1, q0, qp1) = (ua[m - 2 * sb], ua[m - sb], ua[m], ua[m + sb]);
            if b == A {
                let c = m - sa;
                let mut div = 0.0;
                for e in 0..D {
                    div += (u[e][c + s[e]] - u[e][c]) * inv_h[e];
                }
                let v = 0.5 * (qm1 + q0);
                let stress = 2.0 * mu * (q0 - qm1) * inv_h[A] + lambda * div;
                eps[c] * (rho[c] * v * C::value(qm2, qm1, q0, qp1, v) - stress)
            } else {
                let ub = u[b];
                let (w_m, w_0) = (ub[m - sa], ub[m]);
                let w = 0.5 * (w_m + w_0);
                let stress = mu * ((q0 - qm1) * inv_h[b] + (w_0 - w_m) * inv_h[A]);
                let e = 0.25 * (eps[m] + eps[m - sa] + eps[m - sb] + eps[m - sa - sb]);
                let r = 0.25 * (rho[m] + rho[m - sa] + rho[m - sb] + rho[m - sa - sb]);
                e * (r * w * C::value(qm2, qm1, q0, qp1, w) - stress)
            }
        };
        let inv_dt = 1.0 / dt;
        out.par_chunks_mut(lay.ext[0])
            .enumerate()
            .with_min_len(4)
            .for_each(|(row, out_row)| {
                let (j, k) = lay.row_coords(row);
                if j < range[1][0] || j >= range[1][1] || k < range[2][0] || k >= range[2][1] {
                    return;
                }
                let base = lay.at(0, j, k);
                let [i0, i1] = range[0];
                let mut x_lo = flux(0, (base as isize + i0) as usize);
                for i in i0..i1 {
                    let c = (base as isize + i) as usize;
                    let x_hi = flux(0, c + 1);
                    let mut div_flux = (x_hi - x_lo) * inv_h[0];
                    x_lo = x_hi;
                    for b in 1..D {
                        div_flux += (flux(b, c + s[b]) - flux(b, c)) * inv_h[b];
                    }
                    let grad_p = (p[c] - p[c - sa]) * inv_h[A];
                    let e = eps_f[c];
                    let rf = 0.5 * (rho[c] + rho[c - sa]);
                    let rhs = rf * (eps_old[c] * ua[c] * inv_dt + e * g) - div_flux - e * grad_p
                        + source[c];
                    let local = (i + lay.g[0] as isize) as usize;
                    out_row[local] = rhs / (e * rf * inv_dt + beta[c]);
                }
            });
    }

    /// The pressure correction: div(A grad Phi) = div(eps_f u*) + d eps/dt, then
    /// u -= eps_f / (eps_f rho / dt + beta) grad Phi, P += Phi.
    fn project(&mut self, u: &mut [Vec<f64>], dt: f64) -> Result<(usize, f64)> {
        let lay = self.lay;
        let grid = self.settings.grid;
        let rho_ref = self.settings.density;
        let inv_ref = 1.0 / rho_ref;
        let dim = lay.dim;
        let rho = &self.rho_cell;
        // face coefficients (rho_f / rho_ref) A, A = eps_f^2 dt / (eps_f rho_f + beta dt)
        // (the whole equation is divided by the reference density, so its residual is a
        // volume rate, 1/s); boundary faces of a Dirichlet (outflow) side use the face's own
        // void fraction
        for a in 0..dim {
            let (e, b) = (&self.eps_face[a], &self.beta_face[a]);
            let sa = lay.stride[a];
            self.coefficient[a]
                .par_iter_mut()
                .enumerate()
                .with_min_len(4096)
                .for_each(|(c, coef)| {
                    if c < sa {
                        *coef = 0.0;
                        return;
                    }
                    let ef = e[c];
                    let rf = 0.5 * (rho[c] + rho[c - sa]);
                    *coef = rf * inv_ref * ef * ef * dt / (ef * rf + b[c] * dt);
                });
        }
        // an ideal gas: the cell's mass grows with the pressure, eps_c M/(R T) Phi / dt
        if let Some(k) = self.settings.compressibility {
            let [nx, ny, _] = grid.cells;
            self.diagonal.resize(grid.len(), 0.0);
            let eps = &self.eps_cell;
            self.diagonal
                .par_chunks_mut(nx)
                .enumerate()
                .for_each(|(row, o)| {
                    let j = (row % ny) as isize;
                    let k_ = (row / ny) as isize;
                    let base = lay.at(0, j, k_);
                    for (i, oi) in o.iter_mut().enumerate() {
                        *oi = eps[base + i] * k * inv_ref / dt;
                    }
                });
        }
        self.poisson
            .set_coefficients(&self.coefficient, &self.diagonal)?;
        // rhs = [div(eps_f rho_f u*) + (eps - eps_old) rho / dt] / rho_ref, compact
        let [nx, ny, _] = grid.cells;
        let inv_h: [f64; 3] = std::array::from_fn(|a| 1.0 / grid.spacing[a]);
        let inv_dt = 1.0 / dt;
        {
            let (eps, old, ef) = (&self.eps_cell, &self.eps_cell_old, &self.eps_face);
            let uu: &[Vec<f64>] = u;
            self.rhs
                .par_chunks_mut(nx)
                .enumerate()
                .for_each(|(row, o)| {
                    let j = (row % ny) as isize;
                    let k = (row / ny) as isize;
                    let base = lay.at(0, j, k);
                    for (i, oi) in o.iter_mut().enumerate() {
                        let c = base + i;
                        let mut d = (eps[c] - old[c]) * rho[c] * inv_dt;
                        for a in 0..dim {
                            let sa = lay.stride[a];
                            let hi = c + sa;
                            let (r_lo, r_hi) =
                                (0.5 * (rho[c] + rho[c - sa]), 0.5 * (rho[hi] + rho[c]));
                            d += (r_hi * ef[a][hi] * uu[a][hi] - r_lo * ef[a][c] * uu[a][c])
                                * inv_h[a];
                        }
                        *oi = d * inv_ref;
                    }
                });
        }
        self.phi.iter_mut().for_each(|x| *x = 0.0);
        let tol = Tolerance {
            relative: 0.0,
            absolute: self.settings.divergence_tolerance,
            max_iterations: self.settings.poisson_max_iterations,
        };
        let t0 = std::time::Instant::now();
        let rep = self.poisson.solve(&self.rhs, &mut self.phi, &tol)?;
        self.poisson_seconds += t0.elapsed().as_secs_f64();
        if !rep.converged {
            return Err(Error::unstable(
                "gas pressure solve did not converge",
                format!(
                    "step {}: {} iterations, residual {:.3e} 1/s > tolerance {:.3e} (raise gas.poisson_max_iterations or gas.divergence_tolerance)",
                    self.steps + 1,
                    rep.iterations,
                    rep.final_residual,
                    tol.absolute
                ),
            ));
        }
        lay.scatter_cells(&self.phi, &mut self.phi_padded);
        for a in 0..dim {
            fill_scalar_ghosts(
                &lay,
                a,
                &self.settings.boundaries[a],
                true,
                &mut self.phi_padded,
            );
        }
        let phi = &self.phi_padded;
        for (a, ua) in u.iter_mut().enumerate() {
            let r = self.ranges[a];
            let sa = lay.stride[a];
            let (e, b) = (&self.eps_face[a], &self.beta_face[a]);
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
                        let ef = e[c];
                        let rf = 0.5 * (rho[c] + rho[c - sa]);
                        urow[local] -=
                            ef / (ef * rf * inv_dt + b[c]) * (phi[c] - phi[c - sa]) * inv_h[a];
                    }
                });
        }
        self.p
            .par_iter_mut()
            .zip(phi.par_iter())
            .with_min_len(4096)
            .for_each(|(p, f)| *p += f);
        Ok((rep.iterations, rep.final_residual))
    }

    /// d_a P on every face of component `a` (padded; zero off the faces), Pa/m.
    pub fn pressure_gradient(&self, a: usize, out: &mut [f64]) {
        let r = self.all_faces(a);
        let lay = self.lay;
        let sa = lay.stride[a];
        let inv_h = 1.0 / self.settings.grid.spacing[a];
        let p = &self.p;
        out.iter_mut().for_each(|x| *x = 0.0);
        for (j, k) in rows(&r) {
            let base = lay.at(0, j, k) as isize;
            for i in r[0][0]..r[0][1] {
                let c = (base + i) as usize;
                out[c] = (p[c] - p[c - sa]) * inv_h;
            }
        }
    }

    /// Largest |div(eps_f u) + (eps - eps_old)/dt| is what the projection bounds; this gives
    /// the largest |div(eps_f u)| of the current field, 1/s.
    pub fn flux_divergence_max(&self) -> f64 {
        let lay = self.lay;
        let grid = self.settings.grid;
        let mut m = 0.0f64;
        for k in 0..grid.cells[2] as isize {
            for j in 0..grid.cells[1] as isize {
                for i in 0..grid.cells[0] as isize {
                    let c = lay.at(i, j, k);
                    let mut d = 0.0;
                    for a in 0..lay.dim {
                        let hi = c + lay.stride[a];
                        d += (self.eps_face[a][hi] * self.u[a][hi]
                            - self.eps_face[a][c] * self.u[a][c])
                            / grid.spacing[a];
                    }
                    m = nan_max(m, d.abs());
                }
            }
        }
        m
    }

    /// Gas momentum sum_f rho_f eps_f u_f V_f per component over every face once (boundary
    /// faces at half volume), kg m/s.
    pub fn momentum(&self) -> [f64; 3] {
        let grid = self.settings.grid;
        let mut out = [0.0; 3];
        for (a, o) in out.iter_mut().enumerate().take(grid.dim) {
            let r = self.all_faces(a);
            let n = grid.cells[a] as isize;
            let sa = self.lay.stride[a];
            let periodic = self.settings.boundaries[a][0] == Boundary::Periodic;
            let mut sum = 0.0;
            for (j, k) in rows(&r) {
                for i in r[0][0]..r[0][1] {
                    let c = self.lay.at(i, j, k);
                    let ia = [i, j, k][a];
                    let w = if !periodic && (ia == 0 || ia == n) {
                        0.5
                    } else {
                        1.0
                    };
                    let rf = 0.5 * (self.rho_cell[c] + self.rho_cell[c - sa]);
                    sum += w * rf * self.eps_face[a][c] * self.u[a][c];
                }
            }
            *o = sum * grid.cell_volume();
        }
        out
    }

    /// Cell-centred interstitial velocity (mean of the two faces per component), compact, m/s.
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

    /// A compact copy of a padded cell field (pressure, void fraction).
    pub fn compact(&self, padded: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.settings.grid.len()];
        self.lay.gather_cells(padded, &mut out);
        out
    }
}

/// (j, k) of every row of a face range.
fn rows(r: &FaceRange) -> Vec<(isize, isize)> {
    (r[2][0]..r[2][1])
        .flat_map(|k| (r[1][0]..r[1][1]).map(move |j| (j, k)))
        .collect()
}

/// max that propagates NaN.
fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}
