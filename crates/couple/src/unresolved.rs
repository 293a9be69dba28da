//! Unresolved CFD-DEM (the lecture's "DEM models for granular two-phase flow"; Tsuji, Kawaguchi
//! & Tanaka 1993; Hoomans, Kuipers, Briels & van Swaaij 1996; the "model A" equations of
//! Gidaspow 1994 / Zhou et al. 2010): the gas on a grid coarser than the particles
//! ([`granflow_fluid::cfd::averaged::AveragedGas`]), each particle driven by a drag closure
//! on its local solid fraction,
//!
//!   F_a = gamma_a (u(x_a) - v_a) - V_a grad P(x_a),   gamma_a = 3 pi mu d eps_a F(phi_a, Re_a),
//!   Re_a = rho d eps_a |u(x_a) - v_a| / mu,
//!
//! with F in the convention of van der Hoef, Beetstra & Kuipers (2005) (normalised by the
//! Stokes drag at the superficial slip eps |u - v|, [`crate::closure`]), and the reaction fed
//! back to the gas through the same mapping weights ([`crate::mapping`]): on each face of the
//! staggered grid beta_f = sum_a w_af gamma_a / V_f and s_f = sum_a w_af gamma_a v_a / V_f.
//!
//! One gas step of dt = n dt_DEM:
//! 1. map the particles at x^n: weights on the cells and on each velocity component's faces,
//!    phi and eps = 1 - phi there (eps on a fixed boundary face, such as the distributor, is 1;
//!    weights that fall on a fixed face go to the first solved face inside);
//! 2. gamma_a from u^n interpolated to the particle and v^n, with phi_a the solid fraction of
//!    the cells around the particle or, with `individual_radius`, its individual phi_i
//!    ([`crate::individual`], the lecture's proposal); beta_f and s_f;
//! 3. the gas step with the drag implicit in u (stable for dense beds of fine powders);
//! 4. each particle's fluid force from u^n+1 and grad P^n+1, held fixed over the n DEM
//!    sub-steps (drag and pressure force -V grad P with the weights of step 2, those on
//!    fixed faces moved inside: no gradient is solved on a fixed face, and the particles
//!    beside a distributor need the pressure support of the face above them; the pressure
//!    force on that moved volume is the part of the bed's pressure drop that lies below the
//!    first cell centre, [`CfdDem::folded_pressure_force`]); the drag impulse the particles
//!    receive is exactly the one the gas lost, so gas plus particles conserve momentum to
//!    round-off (tested).

use crate::closure::{
    Beetstra2007, DragClosure, ErgunWenYu, KochHill, Tenneti2011, VanDerHoef2005,
};
use crate::mapping::{Location, Mapping, Weights};
use granflow_core::{Error, Result, Vec3};
use granflow_fluid::cfd::StepReport;
use granflow_fluid::cfd::averaged::AveragedGas;
use granflow_fluid::cfd::boundary::Boundary;
use granflow_solid::dem::Dem;
use rayon::prelude::*;
use std::time::Instant;

/// The drag closures CFD-DEM can use, dispatched by a match (no virtual call per particle).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Closure {
    VanDerHoef2005,
    Beetstra2007,
    ErgunWenYu,
    KochHill,
    Tenneti2011,
}

impl Closure {
    pub const NAMES: &'static [&'static str] = &[
        "beetstra-2007",
        "van-der-hoef-2005",
        "gidaspow",
        "koch-hill",
        "tenneti-2011",
    ];

    pub fn from_name(name: &str) -> Option<Closure> {
        Some(match name {
            "beetstra-2007" | "beetstra" => Closure::Beetstra2007,
            "van-der-hoef-2005" | "vdh2005" => Closure::VanDerHoef2005,
            "gidaspow" | "ergun-wen-yu" => Closure::ErgunWenYu,
            "koch-hill" => Closure::KochHill,
            "tenneti-2011" | "tenneti" => Closure::Tenneti2011,
            _ => return None,
        })
    }

    /// F(phi, Re) in the van der Hoef convention.
    #[inline]
    pub fn drag(&self, phi: f64, re: f64) -> f64 {
        match self {
            Closure::VanDerHoef2005 => VanDerHoef2005.drag(phi, re),
            Closure::Beetstra2007 => Beetstra2007.drag(phi, re),
            Closure::ErgunWenYu => ErgunWenYu.drag(phi, re),
            Closure::KochHill => KochHill.drag(phi, re),
            Closure::Tenneti2011 => Tenneti2011.drag(phi, re),
        }
    }

    pub fn as_dyn(&self) -> &'static dyn DragClosure {
        match self {
            Closure::VanDerHoef2005 => &VanDerHoef2005,
            Closure::Beetstra2007 => &Beetstra2007,
            Closure::ErgunWenYu => &ErgunWenYu,
            Closure::KochHill => &KochHill,
            Closure::Tenneti2011 => &Tenneti2011,
        }
    }
}

/// Wall time of each part of the coupled step, s.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CouplingTimers {
    /// the gas step (momentum and pressure)
    pub gas: f64,
    /// weights, solid fractions, spreading and gathering
    pub mapping: f64,
    /// the closure per particle
    pub drag: f64,
    /// the DEM sub-steps
    pub dem: f64,
}

/// What the last mapping found.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MappingStats {
    /// largest solid fraction of a cell (before clamping)
    pub max_phi: f64,
    /// cells and faces whose void fraction was raised to the floor
    pub clamped: usize,
}

/// Gas and particles, coupled.
pub struct CfdDem {
    pub gas: AveragedGas,
    pub dem: Dem,
    pub mapping: Mapping,
    pub closure: Closure,
    /// DEM steps per gas step
    pub substeps: usize,
    /// particles held in place (a fixed bed): no DEM step, v = 0
    pub fixed: bool,
    /// smallest void fraction the gas sees (denser cells are clamped and counted)
    pub eps_min: f64,
    /// the closure's solid fraction per particle: None, that of the cells around it (by the
    /// mapping's weights); Some(R), the individual phi_i in a sphere of radius R (m) about
    /// it ([`crate::individual`])
    pub individual_radius: Option<f64>,
    pub timers: CouplingTimers,
    pub stats: MappingStats,
    /// what the last gas step did
    pub last_gas: StepReport,
    cell_weights: Weights,
    /// face weights for the drag and the pressure force: those on fixed faces moved to the
    /// first solved face
    face_weights: Vec<Weights>,
    /// per axis and side (low, high), on each first solved face, the particle volume whose
    /// weights were moved there from the fixed face beside it, m^3
    folded_volume: Vec<[Vec<f64>; 2]>,
    volume: Vec<f64>,
    diameter: Vec<f64>,
    gamma: Vec<f64>,
    phi_particle: Vec<f64>,
    spread_value: Vec<f64>,
    field: Vec<f64>,
    previous_force: Vec<Vec3>,
}

impl CfdDem {
    pub fn new(
        gas: AveragedGas,
        dem: Dem,
        mapping: Mapping,
        closure: Closure,
        substeps: usize,
    ) -> Result<CfdDem> {
        if substeps == 0 {
            return Err(Error::input(
                "gas.substeps",
                0,
                "at least one DEM step per gas step",
            ));
        }
        let n = dem.particles.len();
        let volume: Vec<f64> = dem
            .particles
            .radius
            .iter()
            .map(|r| 4.0 / 3.0 * std::f64::consts::PI * r * r * r)
            .collect();
        let diameter = dem.particles.radius.iter().map(|r| 2.0 * r).collect();
        let dim = gas.lay.dim;
        let len = gas.lay.len();
        Ok(CfdDem {
            gas,
            dem,
            mapping,
            closure,
            substeps,
            fixed: false,
            individual_radius: None,
            eps_min: 0.05,
            timers: CouplingTimers::default(),
            stats: MappingStats::default(),
            last_gas: StepReport::default(),
            cell_weights: Weights::default(),
            face_weights: (0..dim).map(|_| Weights::default()).collect(),
            folded_volume: (0..dim).map(|_| [vec![0.0; len], vec![0.0; len]]).collect(),
            volume,
            diameter,
            gamma: vec![0.0; n],
            phi_particle: vec![0.0; n],
            spread_value: vec![0.0; n],
            field: vec![0.0; len],
            previous_force: vec![Vec3::ZERO; n],
        })
    }

    /// The gas time step, s.
    pub fn dt(&self) -> f64 {
        self.dem.settings.dt * self.substeps as f64
    }

    /// Maps the particles and starts the gas's void fraction history; computes the first
    /// fluid forces. Call once before the first step.
    pub fn initialize(&mut self) -> Result<()> {
        if !self.dem.particles.is_empty() && !self.fixed {
            self.dem.initialize()?;
        }
        self.map()?;
        self.gas.settle_void_fraction();
        Ok(())
    }

    /// Weights and void fractions at the current particle positions.
    fn map(&mut self) -> Result<()> {
        let t0 = Instant::now();
        let dim = self.gas.lay.dim;
        let p = &self.dem.particles;
        self.mapping.weights(
            Location::Cell,
            &p.position,
            &p.radius,
            &mut self.cell_weights,
        );
        let eps_min = self.eps_min;
        let mut stats = MappingStats::default();
        // cells
        self.field.iter_mut().for_each(|x| *x = 0.0);
        self.mapping
            .spread(&self.cell_weights, &self.volume, &mut self.field);
        let cell_volume = self.gas.grid().cell_volume();
        let lay = self.gas.lay;
        let grid = *self.gas.grid();
        for k in 0..grid.cells[2] as isize {
            for j in 0..grid.cells[1] as isize {
                for i in 0..grid.cells[0] as isize {
                    let c = lay.at(i, j, k);
                    let phi = self.field[c] / cell_volume;
                    stats.max_phi = stats.max_phi.max(phi);
                    let mut e = 1.0 - phi;
                    if e < eps_min {
                        e = eps_min;
                        stats.clamped += 1;
                    }
                    self.gas.eps_cell[c] = e;
                }
            }
        }
        // phi at each particle from the cells (its own cell for centre mapping)
        for (c, f) in self.field.iter_mut().enumerate() {
            *f = 1.0 - self.gas.eps_cell[c];
        }
        self.mapping
            .gather(&self.cell_weights, &self.field, &mut self.phi_particle);
        if let Some(radius_s) = self.individual_radius {
            let p = &self.dem.particles;
            crate::individual::individual_solid_fraction(
                &self.dem.settings.domain,
                &p.position,
                &p.radius,
                radius_s,
                &mut self.phi_particle,
            );
            let phi_max = 1.0 - eps_min;
            self.phi_particle
                .iter_mut()
                .for_each(|phi| *phi = phi.min(phi_max));
        }
        // faces: the void fraction of each face's own control volume (half cells on the
        // boundary faces), then the weights on fixed faces move inside for the exchange
        for a in 0..dim {
            let p = &self.dem.particles;
            self.mapping.weights(
                Location::Face(a),
                &p.position,
                &p.radius,
                &mut self.face_weights[a],
            );
            self.field.iter_mut().for_each(|x| *x = 0.0);
            self.mapping
                .spread(&self.face_weights[a], &self.volume, &mut self.field);
            let r = self.gas.all_faces(a);
            let fixed_lo = self.gas.settings.boundaries[a][0].fixes_normal_velocity();
            let fixed_hi = self.gas.settings.boundaries[a][1].fixes_normal_velocity();
            let n = grid.cells[a] as isize;
            for k in r[2][0]..r[2][1] {
                for j in r[1][0]..r[1][1] {
                    for i in r[0][0]..r[0][1] {
                        let c = lay.at(i, j, k);
                        let ia = [i, j, k][a];
                        let boundary = (ia == 0 && fixed_lo) || (ia == n && fixed_hi);
                        self.gas.eps_face[a][c] = if boundary {
                            1.0
                        } else {
                            let v = self.mapping.control_volume(Location::Face(a), c);
                            let mut e = 1.0 - self.field[c] / v;
                            if e < eps_min {
                                e = eps_min;
                                stats.clamped += 1;
                            }
                            e
                        };
                    }
                }
            }
            fold_fixed_faces(
                &self.gas,
                a,
                &mut self.face_weights[a],
                &self.volume,
                &mut self.folded_volume[a],
            );
        }
        self.stats = stats;
        self.timers.mapping += t0.elapsed().as_secs_f64();
        if !stats.max_phi.is_finite() {
            return Err(Error::unstable(
                "solid fraction not finite",
                format!("gas step {}", self.gas.steps),
            ));
        }
        Ok(())
    }

    /// The fluid velocity at every particle, per component into `out[a]`, m/s.
    fn gather_velocity(&mut self) -> [Vec<f64>; 3] {
        let dim = self.gas.lay.dim;
        let n = self.dem.particles.len();
        let mut out = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
        for (a, o) in out.iter_mut().enumerate().take(dim) {
            self.mapping
                .gather(&self.face_weights[a], &self.gas.u[a], o);
        }
        out
    }

    /// gamma_a from the closure at the particles' slip.
    fn drag_coefficients(&mut self, u: &[Vec<f64>; 3]) {
        let t0 = Instant::now();
        let rho = self.gas.settings.density;
        let mu = rho * self.gas.settings.viscosity;
        let closure = self.closure;
        let v = &self.dem.particles.velocity;
        let (phi, d) = (&self.phi_particle, &self.diameter);
        let fixed = self.fixed;
        self.gamma
            .par_iter_mut()
            .enumerate()
            .with_min_len(1024)
            .for_each(|(i, g)| {
                let vi = if fixed { Vec3::ZERO } else { v[i] };
                let slip = Vec3::new(u[0][i], u[1][i], u[2][i]) - vi;
                let e = 1.0 - phi[i];
                let re = rho * d[i] * e * slip.length() / mu;
                *g = 3.0 * std::f64::consts::PI * mu * d[i] * e * closure.drag(phi[i], re);
            });
        self.timers.drag += t0.elapsed().as_secs_f64();
    }

    /// beta_f and s_f on every face.
    fn spread_drag(&mut self) {
        let t0 = Instant::now();
        let dim = self.gas.lay.dim;
        let cell_volume = self.gas.grid().cell_volume();
        let inv_v = 1.0 / cell_volume;
        for a in 0..dim {
            let beta = &mut self.gas.beta_face[a];
            beta.iter_mut().for_each(|x| *x = 0.0);
            self.mapping
                .spread(&self.face_weights[a], &self.gamma, beta);
            beta.iter_mut().for_each(|x| *x *= inv_v);
            let v = &self.dem.particles.velocity;
            let fixed = self.fixed;
            for (i, s) in self.spread_value.iter_mut().enumerate() {
                *s = if fixed { 0.0 } else { self.gamma[i] * v[i][a] };
            }
            let source = &mut self.gas.source_face[a];
            source.iter_mut().for_each(|x| *x = 0.0);
            self.mapping
                .spread(&self.face_weights[a], &self.spread_value, source);
            source.iter_mut().for_each(|x| *x *= inv_v);
        }
        self.timers.mapping += t0.elapsed().as_secs_f64();
    }

    /// The pressure force along axis `a` on the particle volume moved off the fixed face on
    /// side `side` (0 low, 1 high) to the first solved face beside it, N: with the pressure
    /// over the solved faces it makes up the force the gas pressure puts on the bed (the
    /// lowest half cell next to a distributor holds no gas momentum equation of its own).
    pub fn folded_pressure_force(&self, a: usize, side: usize) -> f64 {
        let mut grad = vec![0.0; self.field.len()];
        self.gas.pressure_gradient(a, &mut grad);
        self.folded_volume[a][side]
            .iter()
            .zip(&grad)
            .map(|(v, g)| -v * g)
            .sum()
    }

    /// The fluid force on every particle from the current gas: drag and -V grad P, N.
    pub fn fluid_forces(&mut self) -> Vec<Vec3> {
        let u = self.gather_velocity();
        let t0 = Instant::now();
        let dim = self.gas.lay.dim;
        let n = self.dem.particles.len();
        let mut grad = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
        for (a, g) in grad.iter_mut().enumerate().take(dim) {
            self.gas.pressure_gradient(a, &mut self.field);
            self.mapping.gather(&self.face_weights[a], &self.field, g);
        }
        self.timers.mapping += t0.elapsed().as_secs_f64();
        let v = &self.dem.particles.velocity;
        let fixed = self.fixed;
        (0..n)
            .map(|i| {
                let vi = if fixed { Vec3::ZERO } else { v[i] };
                let ui = Vec3::new(u[0][i], u[1][i], u[2][i]);
                let gp = Vec3::new(grad[0][i], grad[1][i], grad[2][i]);
                self.gamma[i] * (ui - vi) - self.volume[i] * gp
            })
            .collect()
    }

    /// One gas step with its DEM sub-steps.
    pub fn step(&mut self) -> Result<()> {
        let dt = self.dt();
        self.map()?;
        let u = self.gather_velocity();
        self.drag_coefficients(&u);
        self.spread_drag();
        // a vibrated container: the gas feels the same frame acceleration as the particles
        // (at the middle of its step)
        let g = self.dem.settings.gravity_at(self.gas.time + 0.5 * dt);
        self.gas.settings.gravity = g.to_array();
        let t0 = Instant::now();
        self.last_gas = self.gas.step(dt)?;
        self.timers.gas += t0.elapsed().as_secs_f64();
        let force = self.fluid_forces();
        if self.fixed || self.dem.particles.is_empty() {
            self.dem.external_force = force;
            return Ok(());
        }
        let t1 = Instant::now();
        // the opening half-kick of the first sub-step uses the stored force: give it the
        // new fluid force, so the impulse over the gas step is exactly n dt_DEM F
        {
            let p = &mut self.dem.particles;
            for ((f, new), old) in p
                .force
                .iter_mut()
                .zip(force.iter())
                .zip(self.previous_force.iter())
            {
                *f += *new - *old;
            }
        }
        self.previous_force.clone_from(&force);
        self.dem.external_force = force;
        for _ in 0..self.substeps {
            self.dem.step()?;
        }
        self.timers.dem += t1.elapsed().as_secs_f64();
        Ok(())
    }

    /// Total momentum of the gas and of the particles, kg m/s.
    pub fn momentum(&self) -> (Vec3, Vec3) {
        let g = self.gas.momentum();
        let p = &self.dem.particles;
        let mut m = Vec3::ZERO;
        for (v, mass) in p.velocity.iter().zip(p.mass.iter()) {
            m += *mass * *v;
        }
        (Vec3::new(g[0], g[1], g[2]), m)
    }

    /// The fluid force held over the last gas step's sub-steps (checkpoints carry it), N.
    pub fn held_force(&self) -> &[Vec3] {
        &self.previous_force
    }

    /// Continues from a checkpoint instead of [`CfdDem::initialize`]: the DEM state and the
    /// gas are restored by the caller; this restores the held fluid force.
    pub fn resume(&mut self, held_force: Vec<Vec3>) -> Result<()> {
        if held_force.len() != self.dem.particles.len() {
            return Err(Error::input(
                "--restart",
                held_force.len(),
                "the checkpoint's fluid forces do not match its particles",
            ));
        }
        if !self.fixed && !self.dem.particles.is_empty() {
            self.dem.external_force.clone_from(&held_force);
        }
        self.previous_force = held_force;
        Ok(())
    }

    /// Gas mass sum_cells rho eps V, kg.
    pub fn gas_mass(&self) -> f64 {
        let e = self.gas.compact(&self.gas.eps_cell);
        let r = self.gas.compact(&self.gas.rho_cell);
        e.iter().zip(&r).map(|(e, r)| e * r).sum::<f64>() * self.gas.grid().cell_volume()
    }
}

/// Moves the weights on a face whose normal velocity is fixed (a wall, the distributor) to
/// the first solved face inside, so all drag reaches the gas and the particles beside the
/// face feel its pressure gradient (on the fixed face itself no momentum equation is solved;
/// left there, the particles in the half cell next to a distributor lost most of their
/// pressure support and the floor carried 4-5 % of a fluidized bed). `folded` gets, per
/// first solved face, the particle volume (`volume` per particle) moved there.
fn fold_fixed_faces(
    gas: &AveragedGas,
    a: usize,
    w: &mut Weights,
    volume: &[f64],
    folded: &mut [Vec<f64>; 2],
) {
    for side in folded.iter_mut() {
        side.iter_mut().for_each(|x| *x = 0.0);
    }
    let [lo, hi] = gas.settings.boundaries[a];
    if lo == Boundary::Periodic {
        return;
    }
    let lay = gas.lay;
    let n = gas.grid().cells[a] as isize;
    let s = lay.stride[a];
    let fix_lo = lo.fixes_normal_velocity();
    let fix_hi = hi.fixes_normal_velocity();
    // serially in particle order, so the moved volumes sum deterministically
    for (p, v) in volume.iter().enumerate().take(w.len()) {
        for e in w.offsets[p] as usize..w.offsets[p + 1] as usize {
            let c = w.index[e] as usize;
            let x = lay.coords(c)[a];
            let (side, to) = if fix_lo && x <= 0 {
                (0, c + s)
            } else if fix_hi && x >= n {
                (1, c - s)
            } else {
                continue;
            };
            folded[side][to] += v * w.weight[e];
            w.index[e] = to as u32;
        }
    }
}
