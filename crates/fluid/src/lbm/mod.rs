//! Lattice Boltzmann: the discrete-velocity Boltzmann equation on a cubic lattice,
//!
//!   f_q(x + c_q, t + 1) = f_q(x, t) + Omega_q(f) + S_q        (lattice units, dx = dt = 1)
//!
//! with the velocity sets D2Q9, D3Q19 and D3Q27 ([`lattice`]), BGK (Bhatnagar, Gross & Krook
//! 1954; Qian et al. 1992), two-relaxation-time (Ginzburg et al. 2008) or regularised (Latt
//! & Chopard 2006) collision with Guo forcing, in a fused pull stream-collide kernel
//! ([`kernel`]), in place by the AA pattern (Bailey et al. 2009) where the boundaries allow,
//! else between two lattices, with the same bits. The kinematic viscosity is
//! nu = c_s^2 (tau - 1/2) with c_s^2 = 1/3; TRT sets tau- from the "magic" parameter
//! Lambda = (tau+ - 1/2)(tau- - 1/2): 3/16 puts the bounce-back wall exactly halfway for
//! Poiseuille flow, 1/4 gives the widest linear stability (Ginzburg 2008; Krueger et al.
//! 2017, "The Lattice Boltzmann Method", sections 10.6-10.7). The regularised operator relaxes every kinetic mode fully each step, which
//! keeps under-resolved flows at tau near 1/2 stable where TRT grows a local mode; its odd
//! moments then act as TRT with tau- = 1, Lambda = (tau - 1/2) / 2, so near tau = 1/2 the
//! bounce-back wall no longer sits where TRT's 3/16 puts it (docs/validation.md, drag-random).
//!
//! Boundaries act on the links that cross them, before each sweep ([`boundary`]):
//! - halfway bounce-back on solid cells (faces and obstacle masks), with Ladd's (1994),
//!   J. Fluid Mech. 271:285, momentum term 2 w_q rho_w (c_q . u_w) / c_s^2 for moving walls;
//! - velocity inflow: the same moving-wall bounce-back with the inflow velocity;
//! - pressure outflow (or pressure inlet): the prescribed density on the face by
//!   non-equilibrium extrapolation (Guo, Zheng & Shi 2002, Chinese Phys. 11:366) to the
//!   ghost layer, anti-bounce-back (Krueger et al. 2017, eq. 5.53) beside obstacles;
//! - periodic faces through a ghost layer copied before the sweep.
//!
//! Physical units stay outside: [`units::LatticeUnits`] converts to and from SI.

pub mod analytic;
pub mod boundary;
pub mod buffer;
pub mod kernel;
pub mod lattice;
pub mod moving;
pub mod units;

use buffer::AlignedBuf;
use granflow_core::{Error, Result};
use kernel::{Coefficients, Dst, Isa, Run, local_offsets, pull_offsets};
use lattice::{D2Q9, D3Q19, D3Q27, Lattice, Real};
use rayon::prelude::*;

/// The collision operator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Collision {
    /// single relaxation time tau
    Bgk,
    /// two relaxation times with the magic parameter Lambda = (tau+ - 1/2)(tau- - 1/2)
    Trt { magic: f64 },
    /// regularised single relaxation time (Latt & Chopard 2006): the non-equilibrium
    /// projected on its viscous stress, every other moment relaxed fully each step
    Regularized,
}

impl Collision {
    /// The antisymmetric relaxation time tau- for the symmetric one `tau`.
    pub fn tau_minus(self, tau: f64) -> f64 {
        match self {
            Collision::Bgk => tau,
            // the odd kinetic moments relax fully
            Collision::Regularized => 1.0,
            Collision::Trt { magic } => 0.5 + magic / (tau - 0.5),
        }
    }
}

/// A face of the lattice domain, in lattice units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LbmBoundary {
    Periodic,
    /// halfway bounce-back; a moving wall when `velocity` is not zero (lattice units)
    Wall {
        velocity: [f64; 3],
    },
    /// bounce-back with the momentum term of the prescribed velocity (lattice units)
    Inflow {
        velocity: [f64; 3],
    },
    /// the prescribed density on the face (lattice units, 1 = reference), see [`boundary`]
    Outflow {
        density: f64,
    },
}

/// Everything that fixes a lattice Boltzmann run, in lattice units.
#[derive(Debug, Clone, PartialEq)]
pub struct LbmSettings {
    /// cells per axis; a 2-D lattice has `cells[2] == 1`
    pub cells: [usize; 3],
    pub dim: usize,
    /// symmetric relaxation time tau (tau+ for TRT): nu = (tau - 1/2) / 3
    pub tau: f64,
    pub collision: Collision,
    /// body force density F (lattice units), uniform
    pub force: [f64; 3],
    /// `boundaries[axis][0 = lo, 1 = hi]`
    pub boundaries: [[LbmBoundary; 2]; 3],
}

impl LbmSettings {
    /// The lattice kinematic viscosity (tau - 1/2) / 3.
    pub fn viscosity(&self) -> f64 {
        (self.tau - 0.5) / 3.0
    }
}

/// Cell kind tags of the padded lattice.
pub(crate) const FLUID: u8 = 0;
pub(crate) const GHOST: u8 = 1;
/// first boundary tag: `BOUNDARY + 2 * axis + side` for the faces, `OBSTACLE` for masks
pub(crate) const BOUNDARY: u8 = 2;
pub(crate) const OBSTACLE: u8 = BOUNDARY + 6;

/// A lattice Boltzmann fluid on velocity set `L` in precision `T`.
pub struct Lbm<L: Lattice, T: Real> {
    pub settings: LbmSettings,
    /// padded size per axis: one ghost layer on each side of every active axis. Rows are not
    /// padded to whole cache lines: a lead of one line before each row (so that rows start
    /// aligned) made D3Q19 f32 lattices of 64^3 and 128^3 cells 1.4-1.5x slower to sweep in
    /// a stand-alone copy of the kernel (rows of 96 and 160 values instead of 66 and 130;
    /// docs/performance.md)
    pub(crate) padded: [usize; 3],
    /// padded coordinate of the first interior cell per axis
    pub(crate) first: [usize; 3],
    pub(crate) strides: [usize; 3],
    /// values per population: the padded cells rounded up to whole cache lines and skewed
    /// off the 4 KiB aliasing ([`skewed_plane`])
    pub(crate) plane: usize,
    /// the populations: post-collision `f[q * plane + cell]` in state C, streamed and
    /// swapped in state S ([`Lbm::post`] reads either)
    pub(crate) f: AlignedBuf<T>,
    /// the second lattice, allocated when a step between two lattices or a gather into
    /// state C first needs it (empty until then: in-place runs never do)
    scratch: AlignedBuf<T>,
    pub(crate) tag: Vec<u8>,
    /// interior obstacle cells (i + nx (j + ny k))
    obstacle: Vec<bool>,
    runs: Vec<Run>,
    /// per row j + ny k of the interior, the index of its first run (and the run count last)
    row_first: Vec<usize>,
    /// what the sweep updates: the runs widened to whole chunks ([`Lbm::rebuild_sweep_runs`])
    sweep_runs: Vec<Run>,
    /// per slab (padded index along the outermost axis, z in 3-D, y in 2-D), its first
    /// sweep run (and the run count last)
    slab_first: Vec<usize>,
    interior_fluid_cells: usize,
    pub(crate) links: boundary::Links<T>,
    /// where a cell reads its populations: pulled (the two-lattice step and the streamed
    /// in-place step), or locally swapped (the local in-place step), see [`kernel`]
    pull: [usize; 27],
    local: [usize; 27],
    /// whether steps go in place (the AA pattern) where the boundaries allow it
    /// ([`Lbm::in_place_possible`])
    in_place: bool,
    /// state S of the AA pattern: the last step was in place and streamed, so that
    /// f*_q(x) = P_qbar(x + c_q) ([`kernel`]); else state C, f*_q(x) = P_q(x)
    swapped: bool,
    /// in state S, the unfill of the streamed step not yet run: a step with moving links
    /// ([`Lbm::step_with_moving_links`]) leaves it to the next step, which runs it with the
    /// links of the geometry moved in between
    pub(crate) unfill_pending: bool,
    isa: Isa,
    /// non-temporal stores: on for lattices too large for the caches, where the timing
    /// trial of the first sweeps confirms them ([`StoreTrial`])
    stream_stores: bool,
    store_trial: Option<StoreTrial>,
    /// wall seconds [`Lbm::step_with_moving_links`] spends outside the sweep: the boundary
    /// fill or unfill, the links cut into slabs, the slabs' sums merged, and in place the
    /// links' pass (between two lattices the links are handled inside the sweep)
    pub seconds_moving_links: f64,
    pub steps: u64,
    _lattice: std::marker::PhantomData<L>,
}

impl<L: Lattice, T: Real> Lbm<L, T> {
    pub fn new(settings: LbmSettings) -> Result<Self> {
        if settings.dim != L::D {
            return Err(Error::input(
                "fluid.lattice",
                format!("\"{}\"", L::NAME),
                format!("a {}-D velocity set on a {}-D grid", L::D, settings.dim),
            ));
        }
        if !(settings.tau > 0.5 && settings.tau.is_finite()) {
            return Err(Error::input(
                "fluid.tau",
                settings.tau,
                "the relaxation time must exceed 1/2 (nu = (tau - 1/2) / 3 > 0)",
            ));
        }
        if let Collision::Trt { magic } = settings.collision
            && !(magic > 0.0 && magic.is_finite())
        {
            return Err(Error::input(
                "fluid.magic",
                magic,
                "the TRT magic parameter must be positive",
            ));
        }
        for a in 0..settings.dim {
            for side in 0..2 {
                let periodic = settings.boundaries[a][side] == LbmBoundary::Periodic;
                let other = settings.boundaries[a][1 - side] == LbmBoundary::Periodic;
                if periodic != other {
                    return Err(Error::input(
                        "fluid.boundary",
                        format!("axis {a}"),
                        "a periodic face needs a periodic opposite face",
                    ));
                }
            }
        }
        let n = settings.cells;
        let mut padded = [1usize; 3];
        let mut first = [0usize; 3];
        for a in 0..settings.dim {
            first[a] = 1;
            padded[a] = n[a] + 2;
        }
        let strides = [1, padded[0], padded[0] * padded[1]];
        let cells = padded[0] * padded[1] * padded[2];
        let plane = skewed_plane(cells, std::mem::size_of::<T>());
        let total = plane
            .checked_mul(L::Q)
            .filter(|&t| t < isize::MAX as usize / 16);
        let Some(total) = total else {
            return Err(Error::input(
                "grid.cells",
                format!("{:?}", &settings.cells[..settings.dim]),
                "too many cells for one lattice",
            ));
        };
        let n_int = settings.cells.iter().product();
        let streamed = stream_by_default(2 * total * std::mem::size_of::<T>());
        let mut lbm = Lbm {
            pull: pull_offsets::<L>(plane, strides),
            local: local_offsets::<L>(plane),
            in_place: pattern_override().unwrap_or(true),
            swapped: false,
            unfill_pending: false,
            settings,
            padded,
            first,
            strides,
            plane,
            f: AlignedBuf::zeroed(total),
            scratch: AlignedBuf::zeroed(0),
            tag: vec![FLUID; cells],
            obstacle: vec![false; n_int],
            runs: Vec::new(),
            row_first: Vec::new(),
            sweep_runs: Vec::new(),
            slab_first: Vec::new(),
            interior_fluid_cells: 0,
            links: boundary::Links::default(),
            isa: Isa::detect(),
            stream_stores: streamed,
            // lattices streamed by default (not by GRANFLOW_LBM_STREAM) are tried both ways
            store_trial: (stream_override().is_none() && streamed).then(StoreTrial::default),
            seconds_moving_links: 0.0,
            steps: 0,
            _lattice: std::marker::PhantomData,
        };
        lbm.build_topology();
        lbm.set_equilibrium(&|_| (1.0, [0.0; 3]));
        Ok(lbm)
    }

    /// Runs the sweep compiled for `isa` (by default the widest this CPU has); an
    /// instruction set the CPU lacks is refused.
    pub fn set_isa(&mut self, isa: Isa) -> Result<()> {
        if !isa.available() {
            return Err(Error::input(
                "GRANFLOW_ISA",
                isa.name(),
                "this CPU does not have that instruction set",
            ));
        }
        self.isa = isa;
        self.rebuild_sweep_runs();
        Ok(())
    }

    /// The instruction set the sweep is compiled for.
    pub fn instruction_set(&self) -> Isa {
        self.isa
    }

    /// Padded index of interior cell (i, j, k).
    #[inline]
    pub fn cell(&self, i: usize, j: usize, k: usize) -> usize {
        let g = self.first;
        (i + g[0]) + self.strides[1] * (j + g[1]) + self.strides[2] * (k + g[2])
    }

    fn interior_coords(&self) -> impl Iterator<Item = [usize; 3]> + use<L, T> {
        let n = self.settings.cells;
        (0..n[2]).flat_map(move |k| (0..n[1]).flat_map(move |j| (0..n[0]).map(move |i| [i, j, k])))
    }

    /// Marks interior cells as solid obstacles (resting, halfway bounce-back) where
    /// `solid([i, j, k])` holds, and rebuilds the runs and boundary links.
    pub fn set_obstacles(&mut self, solid: &dyn Fn([usize; 3]) -> bool) {
        self.canonical();
        let coords: Vec<[usize; 3]> = self.interior_coords().collect();
        for (o, c) in self.obstacle.iter_mut().zip(coords) {
            *o = solid(c);
        }
        self.build_topology();
    }

    fn build_topology(&mut self) {
        let s = &self.settings;
        let (dim, n, p) = (s.dim, s.cells, self.padded);
        // tags
        for z in 0..p[2] {
            for y in 0..p[1] {
                for x in 0..p[0] {
                    let pc = [x, y, z];
                    let g = self.first;
                    let mut outside: Vec<(usize, usize)> = Vec::new();
                    for a in 0..dim {
                        if pc[a] + 1 == g[a] {
                            outside.push((a, 0));
                        } else if pc[a] == g[a] + n[a] {
                            outside.push((a, 1));
                        }
                    }
                    let idx = x + self.strides[1] * y + self.strides[2] * z;
                    // the cell itself inside, its periodic image in the ghost layer
                    let c = self.interior_of(self.periodic_image(idx));
                    let obstacle = self.obstacle[c[0] + n[0] * (c[1] + n[1] * c[2])];
                    self.tag[idx] = if outside.is_empty() {
                        if obstacle { OBSTACLE } else { FLUID }
                    } else {
                        // a periodic ghost is solid where its periodic image is an obstacle
                        let t = boundary::ghost_tag(&s.boundaries, &outside);
                        if t == GHOST && obstacle { OBSTACLE } else { t }
                    };
                }
            }
        }
        self.rebuild_runs();
        self.links = boundary::Links::build::<L>(self);
        self.index_obstacle_slabs();
    }

    /// The runs of fluid cells along x, from the tags.
    fn rebuild_runs(&mut self) {
        let n = self.settings.cells;
        let mut runs = std::mem::take(&mut self.runs);
        runs.clear();
        self.row_first.clear();
        for r in 0..n[1] * n[2] {
            self.row_first.push(runs.len());
            self.scan_row(r, &mut runs);
        }
        self.row_first.push(runs.len());
        self.runs = runs;
        self.interior_fluid_cells = self.runs.iter().map(|r| r.len).sum();
        self.rebuild_sweep_runs();
    }

    /// The runs of the rows `rows` (j + ny k, any order) rebuilt from the tags, the others
    /// kept: after a few cells changed.
    fn rebuild_rows(&mut self, rows: &mut Vec<usize>) {
        rows.sort_unstable();
        rows.dedup();
        let mut runs = Vec::with_capacity(self.runs.len() + rows.len());
        let mut first = Vec::with_capacity(self.row_first.len());
        let mut next = 0;
        for &r in rows.iter() {
            // the rows before r as they were, their starts shifted
            let shift = runs.len() as isize - self.row_first[next] as isize;
            first.extend(
                self.row_first[next..r]
                    .iter()
                    .map(|&f| (f as isize + shift) as usize),
            );
            runs.extend_from_slice(&self.runs[self.row_first[next]..self.row_first[r]]);
            first.push(runs.len());
            self.scan_row(r, &mut runs);
            next = r + 1;
        }
        let shift = runs.len() as isize - self.row_first[next] as isize;
        first.extend(
            self.row_first[next..]
                .iter()
                .map(|&f| (f as isize + shift) as usize),
        );
        runs.extend_from_slice(&self.runs[self.row_first[next]..]);
        self.runs = runs;
        self.row_first = first;
        self.interior_fluid_cells = self.runs.iter().map(|r| r.len).sum();
        self.rebuild_sweep_runs();
    }

    /// Appends the fluid runs of row `r` = j + ny k to `out`.
    fn scan_row(&self, r: usize, out: &mut Vec<Run>) {
        let n = self.settings.cells;
        let row = self.cell(0, r % n[1], r / n[1]);
        let tags = &self.tag[row..row + n[0]];
        let mut i = 0;
        while i < n[0] {
            if tags[i] != FLUID {
                i += 1;
                continue;
            }
            let start = i;
            while i < n[0] && tags[i] == FLUID {
                i += 1;
            }
            out.push(Run {
                start: row + start,
                len: i - start,
            });
        }
    }

    /// The runs the sweep updates: the fluid runs widened to whole vector chunks (within
    /// the row's interior) and merged where they then touch, so that runs broken by
    /// obstacles cost no single-cell updates at their ends. The obstacle cells a chunk then
    /// covers get populations that nothing reads: a fluid cell pulls from an obstacle only
    /// the populations the boundary links write before each sweep, and diagnostics and
    /// cell changes read fluid cells only.
    fn rebuild_sweep_runs(&mut self) {
        let w = kernel::chunk_width(self.isa, std::mem::size_of::<T>());
        let n0 = self.settings.cells[0];
        self.sweep_runs.clear();
        let mut row_end = 0;
        for r in &self.runs {
            // chunks counted from the row's first interior cell
            let row = r.start - r.start % self.strides[1] + self.first[0];
            let (start, end) = (r.start - (r.start - row) % w, r.start + r.len);
            let end = row + ((end - row).div_ceil(w) * w).min(n0);
            match self.sweep_runs.last_mut() {
                Some(last) if row_end == row + n0 && start <= last.start + last.len => {
                    last.len = end - last.start;
                }
                _ => self.sweep_runs.push(Run {
                    start,
                    len: end - start,
                }),
            }
            row_end = row + n0;
        }
        let slab = self.strides[self.settings.dim - 1];
        let slabs = self.padded[self.settings.dim - 1];
        self.slab_first.clear();
        let mut r = 0;
        for z in 0..=slabs {
            while r < self.sweep_runs.len() && self.sweep_runs[r].start / slab < z {
                r += 1;
            }
            self.slab_first.push(r);
        }
    }

    /// Sets every fluid cell to the equilibrium of `init([i, j, k]) = (density, velocity)`
    /// (lattice units), shifted by F / (2 rho) so that the velocity read back is `velocity`.
    pub fn set_equilibrium(&mut self, init: &dyn Fn([usize; 3]) -> (f64, [f64; 3])) {
        self.canonical();
        let force = self.settings.force;
        for c in self.interior_coords().collect::<Vec<_>>() {
            let (rho, u) = init(c);
            let u: [f64; 3] = std::array::from_fn(|a| u[a] + 0.5 * force[a] / rho);
            let cell = self.cell(c[0], c[1], c[2]);
            for q in 0..L::Q {
                self.f[q * self.plane + cell] = T::of(equilibrium::<L>(q, rho, u));
            }
        }
    }

    /// One time step: boundary links, then the fused stream-collide sweep, in place (the AA
    /// pattern, [`Lbm::step_in_place`]) where the boundaries allow it, else between two
    /// lattices; the populations are the same either way, bit for bit. Obstacle links
    /// in slab order (as built from a mask) are applied slab by slab inside the sweep, in
    /// the slab's own task right before its cells are updated: their populations then lie
    /// around the cells the sweep reads there anyway, where a separate pass over all links
    /// before the sweep found most of them in memory (particle arrays: about one link per
    /// fluid cell). The same arithmetic either way, the same bits.
    pub fn step(&mut self) {
        if self.goes_in_place() {
            self.step_in_place();
            return;
        }
        self.canonical();
        if self.links.obstacle_slabs.is_empty() {
            boundary::fill(self);
            self.sweep();
            return;
        }
        boundary::fill_with(self, false);
        let dst = self.sweep_destination();
        let f = Dst(self.f.as_mut_ptr());
        let this = &*self;
        let (bounce, first) = (&this.links.bounce, &this.links.obstacle_slabs);
        let links = |z: usize| -> Result<()> {
            let f = &f;
            for b in &bounce[first[z]..first[z + 1]] {
                // SAFETY: all indices lie inside the population buffer; the target is an
                // obstacle population that only the link's own fluid cell (in slab z) reads,
                // written by this link alone; source and second are fluid or periodic
                // ghost populations, which no link writes
                unsafe { b.apply(f.0) };
            }
            Ok(())
        };
        let done = this.sweep_slabs(dst, links);
        debug_assert!(done.is_ok());
        self.finish_sweep();
    }

    /// One in-place step of the AA pattern ([`kernel`]). From state C: the boundary
    /// fill as for the two-lattice pull, the streamed in-place sweep, and then
    /// [`boundary::unfill`], which moves what the sweep wrote into the ghost layer and the
    /// solid cells to the fluid slots that the next step reads (state S). From state S: the
    /// local in-place sweep, back to state C. Each cell reads the same values and does the
    /// same arithmetic as in the two-lattice step, so the populations are the same bits.
    fn step_in_place(&mut self) {
        if self.swapped {
            self.finish_pending_unfill();
            let local = self.local;
            self.sweep_in_place(&local);
            self.swapped = false;
        } else {
            boundary::fill(self);
            let pull = self.pull;
            self.sweep_in_place(&pull);
            boundary::unfill(self);
            self.swapped = true;
        }
        self.steps += 1;
    }

    /// Runs the unfill that a streamed step with moving links left undone
    /// ([`Lbm::unfill_pending`]), before the local step reads state S.
    pub(crate) fn finish_pending_unfill(&mut self) {
        if self.unfill_pending {
            boundary::unfill(self);
            self.unfill_pending = false;
        }
    }

    /// Whether the boundaries allow in-place steps: no pressure face (its extrapolation
    /// reads the moments of the state before the sweep). Bounce-back links, halfway or
    /// interpolated, run backwards after a streamed sweep ([`boundary::unfill`]).
    pub fn in_place_possible(&self) -> bool {
        self.links.anti.is_empty()
    }

    /// In-place (AA pattern) steps where the boundaries allow them (`true`, the default
    /// unless `GRANFLOW_LBM_PATTERN=two-lattice`), or two lattices always; the populations
    /// are the same either way.
    pub fn set_in_place(&mut self, on: bool) {
        self.canonical();
        self.in_place = on;
    }

    /// Whether the next step goes in place: asked for and possible.
    fn goes_in_place(&self) -> bool {
        self.in_place && self.in_place_possible()
    }

    /// "aa" or "two-lattice": the pattern of the next step.
    pub fn pattern(&self) -> &'static str {
        if self.goes_in_place() {
            "aa"
        } else {
            "two-lattice"
        }
    }

    /// One in-place sweep over the fluid cells (the widened runs: obstacle cells they cover
    /// read and write only their own slots, which no fluid cell reads that a link does not
    /// write first).
    fn sweep_in_place(&mut self, offsets: &[usize; 27]) {
        let f = self.f.as_mut_ptr();
        let src = kernel::Src::new(f as *const T, self.f.len());
        self.sweep_with(false, true, src, Dst(f), offsets);
    }

    /// The sweep of the fluid cells from `src` (read at `offsets`) to `dst` (`src` itself
    /// `in_place`), in parallel above 2^15 cells.
    fn sweep_with(
        &self,
        stream: bool,
        in_place: bool,
        src: kernel::Src<T>,
        dst: Dst<T>,
        offsets: &[usize; 27],
    ) {
        let k = self.coefficients();
        let (plane, isa) = (self.plane, self.isa);
        let sweep = |runs: &[Run]| {
            // SAFETY: the runs are disjoint sets of interior cells, each updated by one
            // task; the slots that cells read and write are disjoint between cells (in
            // place too, see kernel); interior cells reach only inside the padded lattice.
            unsafe {
                kernel::sweep::<L, T>(isa, stream, in_place, runs, src, dst, plane, offsets, &k)
            }
        };
        // small lattices are not worth the threads' start-up
        if self.interior_fluid_cells < 1 << 15 {
            sweep(&self.sweep_runs);
        } else {
            let per_task = (self.sweep_runs.len() / (8 * rayon::current_num_threads())).max(1);
            self.sweep_runs.par_chunks(per_task).for_each(sweep);
        }
    }

    /// Back to state C (f*_q(x) = P_q(x)) after a streamed in-place step, for the methods
    /// that change populations or links and for a two-lattice step: the fluid cells'
    /// post-collision populations gathered into the second lattice, which then becomes the
    /// first (ghost and solid populations are refilled before the next step reads them).
    pub(crate) fn canonical(&mut self) {
        if !self.swapped {
            return;
        }
        // the gather reads only the fluid cells' post-collision slots, which the unfill
        // does not write: a pending one is simply dropped
        self.unfill_pending = false;
        let dst = self.second_lattice();
        let (plane, pull) = (self.plane, self.pull);
        let src = &self.f;
        self.runs.par_iter().for_each(|r| {
            let dst = &dst;
            for q in 0..L::Q {
                for c in r.start..r.start + r.len {
                    // SAFETY: the runs are disjoint sets of cells, each written by one task
                    let at = c + pull[L::opposite(q)] - plane;
                    unsafe { *dst.0.add(q * plane + c) = src[at] };
                }
            }
        });
        std::mem::swap(&mut self.f, &mut self.scratch);
        self.swapped = false;
    }

    /// The post-collision population f*_q of padded fluid cell `cell` in either state.
    #[inline(always)]
    pub(crate) fn post(&self, q: usize, cell: usize) -> T {
        self.f[self.post_index(q, cell)]
    }

    /// Where [`Lbm::post`] finds f*_q of padded cell `cell`: P_q(x) in state C, and in
    /// state S P_qbar(x + c_q), the slot x pulled its f_qbar from (before the unfill of a
    /// periodic ghost there too, which the unfill only copies from).
    #[inline(always)]
    pub(crate) fn post_index(&self, q: usize, cell: usize) -> usize {
        if self.swapped {
            cell + self.pull[L::opposite(q)] - self.plane
        } else {
            q * self.plane + cell
        }
    }

    /// Indexes the obstacle links by slab for [`Lbm::step`] (none when they are not in
    /// slab order: they are then applied before the sweep).
    pub(crate) fn index_obstacle_slabs(&mut self) {
        let slabs = self.slab_first.len().saturating_sub(1);
        let links = &self.links;
        let mut index = Vec::with_capacity(slabs + 1);
        if let Some(&start) = links.obstacle.first() {
            // z: the next slab whose first entry is not yet known
            let mut z = 0;
            for (l, b) in links.bounce.iter().enumerate().skip(start) {
                let zl = self.slab_of(b.source % self.plane);
                if zl + 1 < z || zl >= slabs {
                    index.clear();
                    break;
                }
                while z <= zl {
                    index.push(l);
                    z += 1;
                }
            }
            if !index.is_empty() {
                index.resize(slabs + 1, links.bounce.len());
            }
        }
        self.links.obstacle_slabs = index;
    }

    /// The collision's coefficients for the sweep kernel.
    fn coefficients(&self) -> Coefficients<T> {
        let s = &self.settings;
        let tau_m = s.collision.tau_minus(s.tau);
        let (wp, wm) = (1.0 / s.tau, 1.0 / tau_m);
        let force: [T; 3] = std::array::from_fn(|a| T::of(s.force[a]));
        Coefficients {
            omega_plus: T::of(wp),
            omega_minus: T::of(wm),
            force,
            half_force: std::array::from_fn(|a| T::of(0.5 * s.force[a])),
            source_plus: T::of(1.0 - 0.5 * wp),
            source_minus: T::of(1.0 - 0.5 * wm),
            regularized: s.collision == Collision::Regularized,
            forced: force.iter().any(|&f| f != T::ZERO),
        }
    }

    /// Non-temporal stores on (`true`) or off for the sweeps from now on, ending any timing
    /// trial; they change no bits.
    pub fn set_stream_stores(&mut self, on: bool) {
        self.stream_stores = on;
        self.store_trial = None;
    }

    /// Whether the sweeps use non-temporal stores (after the trial: its verdict).
    pub fn stream_stores(&self) -> bool {
        self.stream_stores
    }

    /// The fused stream-collide sweep over the fluid cells, after the boundary fill.
    fn sweep(&mut self) {
        let trial = self.store_trial.map(|t| t.sweeps);
        let started = std::time::Instant::now();
        let dst = self.second_lattice();
        let src = kernel::Src::new(self.f.as_ptr(), self.f.len());
        // in the trial: a first sweep with plain stores (untimed: it faults in the second
        // lattice's pages), then streaming and plain stores in turn
        let stream = trial.map_or(self.stream_stores, |n| n % 2 == 1);
        self.sweep_with(stream, false, src, dst, &self.pull);
        if let Some(t) = &mut self.store_trial {
            if t.sweeps > 0 {
                let s = &mut t.seconds[stream as usize];
                *s = s.min(started.elapsed().as_secs_f64());
            }
            t.sweeps += 1;
            if t.sweeps > 2 * StoreTrial::SWEEPS {
                self.stream_stores = t.seconds[1] < StoreTrial::MARGIN * t.seconds[0];
                self.store_trial = None;
            }
        }
        std::mem::swap(&mut self.f, &mut self.scratch);
        self.steps += 1;
    }

    /// Padded index of the slab (the layer along the outermost axis: z in 3-D, y in 2-D)
    /// that holds padded cell `cell`.
    #[inline(always)]
    pub(crate) fn slab_of(&self, cell: usize) -> usize {
        cell / self.strides[self.settings.dim - 1]
    }

    /// The sweep slab by slab, calling `before(z)` right before the fluid cells of slab z
    /// are updated (its results in slab order), in the same task (so that work `before` does on the populations around
    /// slab z finds them in cache, or brings them in for the sweep). `before` must write
    /// only populations that nothing but slab z's update reads. The first error (in slab
    /// order) is returned.
    ///
    /// The caller swaps the lattices and counts the step ([`Lbm::finish_sweep`]) once this
    /// returns without error.
    pub(crate) fn sweep_slabs<R, F>(&self, dst: Dst<T>, before: F) -> Result<Vec<R>>
    where
        R: Send,
        F: Fn(usize) -> Result<R> + Sync,
    {
        let k = self.coefficients();
        let src = kernel::Src::new(self.f.as_ptr(), self.f.len());
        let (plane, offsets, isa) = (self.plane, &self.pull, self.isa);
        let stream = self.stream_stores;
        let (runs, first) = (&self.sweep_runs, &self.slab_first);
        let slabs = first.len() - 1;
        let task = |zs: std::ops::Range<usize>| -> Result<Vec<R>> {
            let mut out = Vec::with_capacity(zs.len());
            for z in zs {
                out.push(before(z)?);
                let runs = &runs[first[z]..first[z + 1]];
                // SAFETY: the runs are disjoint sets of interior cells, each written by one
                // task; interior cells pull only from inside the padded lattice.
                unsafe {
                    kernel::sweep::<L, T>(isa, stream, false, runs, src, dst, plane, offsets, &k)
                }
            }
            Ok(out)
        };
        if self.interior_fluid_cells < 1 << 15 {
            return task(0..slabs);
        }
        let per_task = (slabs / (8 * rayon::current_num_threads())).max(1);
        let tasks: Vec<Result<Vec<R>>> = (0..slabs.div_ceil(per_task))
            .into_par_iter()
            .map(|t| task(t * per_task..((t + 1) * per_task).min(slabs)))
            .collect();
        let mut out = Vec::with_capacity(slabs);
        for t in tasks {
            out.extend(t?);
        }
        Ok(out)
    }

    /// The destination of the next sweep, for [`Lbm::sweep_slabs`].
    pub(crate) fn sweep_destination(&mut self) -> Dst<T> {
        self.second_lattice()
    }

    /// The second lattice (allocated on first use, skewed by half a 4 KiB page against
    /// the first, see [`SCRATCH_SKEW`]), as a destination.
    fn second_lattice(&mut self) -> Dst<T> {
        if self.scratch.len() != self.f.len() {
            self.scratch =
                AlignedBuf::zeroed_skewed(self.f.len(), SCRATCH_SKEW / std::mem::size_of::<T>());
        }
        Dst(self.scratch.as_mut_ptr())
    }

    /// Swaps the lattices after [`Lbm::sweep_slabs`] and counts the step.
    pub(crate) fn finish_sweep(&mut self) {
        std::mem::swap(&mut self.f, &mut self.scratch);
        self.steps += 1;
    }

    /// Padded coordinates of padded cell `cell`.
    fn padded_coords(&self, cell: usize) -> [usize; 3] {
        let st = self.strides;
        [cell % st[1], (cell / st[1]) % self.padded[1], cell / st[2]]
    }

    /// The interior cell (padded index) whose populations periodic ghost cell `cell` copies
    /// (ghost layers wrapped along every axis; an interior cell is its own image).
    fn periodic_image(&self, cell: usize) -> usize {
        let st = self.strides;
        let mut p = self.padded_coords(cell);
        for (a, pa) in p.iter_mut().enumerate() {
            let (g, n) = (self.first[a], self.padded[a] - 2 * self.first[a]);
            if *pa < g {
                *pa += n;
            } else if *pa >= g + n {
                *pa -= n;
            }
        }
        p[0] + st[1] * p[1] + st[2] * p[2]
    }

    /// Interior coordinates of padded cell `cell`.
    fn interior_of(&self, cell: usize) -> [usize; 3] {
        let p = self.padded_coords(cell);
        std::array::from_fn(|a| p[a] - self.first[a])
    }

    /// The links from fluid cells into obstacle cells, for the momentum exchange of Ladd
    /// (1994): calls `sink(x, q, m)` for each, with `x` the interior coordinates of the fluid
    /// cell, `q` the velocity pointing from it into the obstacle, and `m` the momentum along
    /// c_q that the link hands to the obstacle in the coming step (lattice units): the
    /// outgoing post-collision population plus the one that returns,
    /// m = f*_q(x) + f_qbar(x, t + 1) (2 f*_q(x) + 6 w_q rho_w c_qbar . u_w halfway).
    pub fn obstacle_exchange(&self, sink: &mut dyn FnMut([usize; 3], usize, f64)) {
        for &l in &self.links.obstacle {
            let b = &self.links.bounce[l];
            let (q, cell) = (b.source / self.plane, b.source % self.plane);
            let f = self.post(q, cell);
            // the second population as the next fill reads it: a periodic ghost's from its
            // image (the ghost still holds the copy the last fill made)
            let second = if b.second == b.source {
                f
            } else {
                let (p, y) = (b.second / self.plane, b.second % self.plane);
                let y = if self.tag[y] == GHOST {
                    self.periodic_image(y)
                } else {
                    y
                };
                self.post(p, y)
            };
            let back = b.w1 * f + b.w2 * second + b.add;
            sink(self.interior_of(cell), q, (f + back).f64());
        }
    }

    /// Places the wall along every obstacle link: `distance(x, q)` is the fraction (0, 1]
    /// of the link from fluid cell `x` along c_q at which the solid surface lies. The links
    /// then bounce back by the linear interpolation of Bouzidi, Firdaouss & Lallemand (2001):
    /// with q the fraction and c_q into the wall,
    ///   q < 1/2:  f_qbar(x, t + 1) = 2q f*_q(x) + (1 - 2q) f*_q(x - c_q)
    ///   q >= 1/2: f_qbar(x, t + 1) = f*_q(x) / (2q) + (2q - 1) / (2q) f*_qbar(x)
    /// (the first falls back to halfway bounce-back where x - c_q is not fluid).
    pub fn set_obstacle_wall_distance(&mut self, distance: &dyn Fn([usize; 3], usize) -> f64) {
        self.canonical();
        let mut links = std::mem::take(&mut self.links);
        for &l in &links.obstacle {
            let b = &mut links.bounce[l];
            let (q, cell) = (b.source / self.plane, b.source % self.plane);
            let frac = distance(self.interior_of(cell), q);
            let old_scale = b.add_scale;
            let (second, w1, w2, scale) = self.interpolated_bounce(cell, q, frac);
            b.second = second;
            b.w1 = T::of(w1);
            b.w2 = T::of(w2);
            b.add_scale = scale;
            b.add = T::of(b.add.f64() / old_scale * b.add_scale);
        }
        self.links = links;
    }

    /// Bouzidi's interpolated bounce-back for the link from fluid cell `cell` (padded) along
    /// c_q into a wall at `frac` (clamped to (0, 1]) of the link: the second population's
    /// index, its weights w1 (on f*_q(cell)) and w2, and the factor of the moving-wall term
    /// (see [`Lbm::set_obstacle_wall_distance`]).
    #[inline(always)]
    pub(crate) fn interpolated_bounce(
        &self,
        cell: usize,
        q: usize,
        frac: f64,
    ) -> (usize, f64, f64, f64) {
        let (second, open) = self.bounce_seconds(cell, q);
        let (w1, w2, scale) = bouzidi_weights(frac, open);
        (second[beyond_half(frac) as usize], w1, w2, scale)
    }

    /// The two candidates for the second population of a bounce-back link from fluid cell
    /// `cell` (padded) along c_q: [nearer than half way: f*_q(x - c_q), or f*_q(x) itself
    /// where x - c_q is not fluid; farther: f*_qbar(x)], and whether x - c_q is fluid (or a
    /// periodic ghost). `x - c_q` lies in the lattice, as every neighbour of a fluid cell.
    #[inline(always)]
    pub(crate) fn bounce_seconds(&self, cell: usize, q: usize) -> ([usize; 2], bool) {
        let qb = L::opposite(q);
        let source = q * self.plane + cell;
        let behind = self.neighbour(cell, qb);
        let tag = self.tag[behind];
        let open = tag == FLUID || tag == GHOST;
        let near = if open {
            q * self.plane + behind
        } else {
            source
        };
        ([near, qb * self.plane + cell], open)
    }

    /// Ladd's moving-wall term of a link along c_q into a wall moving at `u` (lattice
    /// units), times the interpolation's factor `scale`: 6 w_q (c_qbar . u) scale, the
    /// returning population moving along c_qbar = -c_q.
    #[inline(always)]
    pub(crate) fn wall_term(q: usize, u: [f64; 3], scale: f64) -> f64 {
        let c = L::C[q];
        wall_term([c[0] as f64, c[1] as f64, c[2] as f64], L::W[q], u, scale)
    }

    /// The padded cell one step along c_q from padded cell `p`.
    #[inline(always)]
    pub(crate) fn neighbour(&self, p: usize, q: usize) -> usize {
        let c = L::C[q];
        let st = self.strides;
        (p as isize
            + (0..3)
                .map(|a| c[a] as isize * st[a] as isize)
                .sum::<isize>()) as usize
    }

    /// Sets the surface velocity (lattice units) of every obstacle link:
    /// `velocity(x, q)` for the link from fluid cell `x` along c_q into the obstacle (the
    /// velocity where the link meets the surface). Moving bounce-back (Ladd 1994).
    pub fn set_obstacle_velocity(&mut self, velocity: &dyn Fn([usize; 3], usize) -> [f64; 3]) {
        // in state S the coming step has its links' values already
        self.canonical();
        let mut links = std::mem::take(&mut self.links);
        for &l in &links.obstacle {
            let b = &mut links.bounce[l];
            let (q, cell) = (b.source / self.plane, b.source % self.plane);
            let u = velocity(self.interior_of(cell), q);
            b.add = T::of(Self::wall_term(q, u, b.add_scale));
        }
        self.links = links;
    }

    /// Density and velocity (lattice units) of the padded cell `cell`, from its
    /// post-collision populations: rho = sum f*, u = (sum c f* - F/2) / rho.
    #[inline]
    pub(crate) fn moments(&self, cell: usize) -> (f64, [f64; 3]) {
        let mut rho = 0.0;
        let mut j = [0.0; 3];
        for q in 0..L::Q {
            let v = self.post(q, cell).f64();
            rho += v;
            for (a, ja) in j.iter_mut().enumerate() {
                *ja += L::C[q][a] as f64 * v;
            }
        }
        let u = std::array::from_fn(|a| (j[a] - 0.5 * self.settings.force[a]) / rho);
        (rho, u)
    }

    /// Density and velocity of every interior cell, index i + nx (j + ny k); obstacle
    /// cells read (1, 0).
    pub fn fields(&self) -> (Vec<f64>, Vec<[f64; 3]>) {
        let n = self.settings.cells;
        let rows: Vec<(Vec<f64>, Vec<[f64; 3]>)> = (0..n[1] * n[2])
            .into_par_iter()
            .map(|r| {
                let (j, k) = (r % n[1], r / n[1]);
                let mut rho = Vec::with_capacity(n[0]);
                let mut u = Vec::with_capacity(n[0]);
                for i in 0..n[0] {
                    let c = self.cell(i, j, k);
                    let (d, v) = if self.tag[c] == FLUID {
                        self.moments(c)
                    } else {
                        (1.0, [0.0; 3])
                    };
                    rho.push(d);
                    u.push(v);
                }
                (rho, u)
            })
            .collect();
        let mut rho = Vec::with_capacity(n.iter().product());
        let mut u = Vec::with_capacity(n.iter().product());
        for (r, v) in rows {
            rho.extend(r);
            u.extend(v);
        }
        (rho, u)
    }

    /// Total mass and momentum over the fluid cells (lattice units): (sum rho, sum rho u)
    /// with u the physical velocity (half the body force included), summed per run and then
    /// in run order (the same bits for any thread count).
    pub fn totals(&self) -> (f64, [f64; 3]) {
        let per_run: Vec<(f64, [f64; 3])> = self
            .runs
            .par_iter()
            .map(|r| {
                let (mut m, mut j) = (0.0, [0.0; 3]);
                for c in r.start..r.start + r.len {
                    for q in 0..L::Q {
                        let v = self.post(q, c).f64();
                        m += v;
                        for (a, ja) in j.iter_mut().enumerate() {
                            *ja += L::C[q][a] as f64 * v;
                        }
                    }
                }
                (m, j)
            })
            .collect();
        let (mut m, mut j) = (0.0, [0.0; 3]);
        for (rm, rj) in per_run {
            m += rm;
            for a in 0..3 {
                j[a] += rj[a];
            }
        }
        let cells = self.interior_fluid_cells as f64;
        for (a, ja) in j.iter_mut().enumerate() {
            *ja -= 0.5 * self.settings.force[a] * cells;
        }
        (m, j)
    }

    /// Adds the velocity `du` (lattice units) to every fluid cell: f_q += 3 w_q rho c_q . du,
    /// which adds rho du to the momentum and changes neither the density nor (the odd
    /// moments of the weights vanish) the momentum flux.
    pub fn add_uniform_velocity(&mut self, du: [f64; 3]) {
        self.canonical();
        let plane = self.plane;
        let shift: Vec<f64> = (0..L::Q)
            .map(|q| 3.0 * L::W[q] * (0..3).map(|a| L::C[q][a] as f64 * du[a]).sum::<f64>())
            .collect();
        let f = Dst(self.f.as_mut_ptr());
        self.runs.par_iter().for_each(|r| {
            let f = &f;
            for c in r.start..r.start + r.len {
                // SAFETY: the runs are disjoint sets of cells; each task writes only its own
                let mut rho = 0.0;
                for q in 0..L::Q {
                    rho += unsafe { (*f.0.add(q * plane + c)).f64() };
                }
                for (q, sq) in shift.iter().enumerate() {
                    unsafe {
                        let p = f.0.add(q * plane + c);
                        *p = T::of((*p).f64() + rho * sq);
                    }
                }
            }
        });
    }

    /// Multiplies every fluid population by `factor`: density, momentum and stress scale
    /// together and sum c f / sum f stays as it is (with a body force F the velocity read
    /// back, (sum c f + F/2) / rho, moves by F (1 / factor - 1) / (2 rho)). Restores the mass that interpolated
    /// bounce-back does not conserve (Bouzidi et al. 2001 move a little mass through each
    /// curved link, a net loss of order u^2 per link and step in a steady flow; Bao, Yuan &
    /// Schaefer 2008, J. Comput. Phys. 227:8472).
    pub fn scale_populations(&mut self, factor: f64) {
        self.canonical();
        let plane = self.plane;
        let factor = T::of(factor);
        let f = Dst(self.f.as_mut_ptr());
        self.runs.par_iter().for_each(|r| {
            let f = &f;
            for q in 0..L::Q {
                for c in r.start..r.start + r.len {
                    // SAFETY: the runs are disjoint sets of cells; each task writes only its own
                    unsafe {
                        let p = f.0.add(q * plane + c);
                        *p = *p * factor;
                    }
                }
            }
        });
    }

    /// Total mass sum rho over the fluid cells (lattice units), summed in a fixed order.
    pub fn mass(&self) -> f64 {
        self.totals().0
    }

    /// The velocity (lattice units) at lattice position `xi` (cell (i, j, k) spans
    /// [i, i + 1) along x, its node sits at i + 1/2): multilinear between nodes, and between
    /// the last node and the wall velocity on the halfway wall.
    pub fn velocity_at(&self, xi: [f64; 3]) -> [f64; 3] {
        let s = &self.settings;
        // per axis: two (node index or wall side, weight) pairs
        let mut picks = [[(Pick::Node(0), 1.0), (Pick::Node(0), 0.0)]; 3];
        for a in 0..s.dim {
            let n = s.cells[a];
            let x = xi[a] - 0.5;
            let periodic = s.boundaries[a][0] == LbmBoundary::Periodic;
            picks[a] = if periodic {
                let xw = x.rem_euclid(n as f64);
                let i0 = (xw.floor() as usize).min(n - 1);
                let t = xw - i0 as f64;
                [(Pick::Node(i0), 1.0 - t), (Pick::Node((i0 + 1) % n), t)]
            } else if x < 0.0 {
                let t = ((x + 0.5) / 0.5).clamp(0.0, 1.0);
                [(Pick::Wall(a, 0), 1.0 - t), (Pick::Node(0), t)]
            } else if x > (n - 1) as f64 {
                let t = ((x - (n - 1) as f64) / 0.5).clamp(0.0, 1.0);
                [(Pick::Node(n - 1), 1.0 - t), (Pick::Wall(a, 1), t)]
            } else {
                let i0 = (x.floor() as usize).min(n.saturating_sub(2));
                let t = x - i0 as f64;
                [
                    (Pick::Node(i0), 1.0 - t),
                    (Pick::Node((i0 + 1).min(n - 1)), t),
                ]
            };
        }
        let mut out = [0.0; 3];
        for corner in 0..(1 << s.dim) {
            let mut w = 1.0;
            let mut idx = [0usize; 3];
            let mut wall = None;
            for a in 0..s.dim {
                let (p, wa) = picks[a][(corner >> a) & 1];
                w *= wa;
                match p {
                    Pick::Node(i) => idx[a] = i,
                    Pick::Wall(ax, side) => wall = Some((ax, side)),
                }
            }
            if w == 0.0 {
                continue;
            }
            let v = match wall {
                Some((ax, side)) => match s.boundaries[ax][side] {
                    LbmBoundary::Wall { velocity } | LbmBoundary::Inflow { velocity } => velocity,
                    _ => {
                        let c = self.cell(idx[0], idx[1], idx[2]);
                        self.moments(c).1
                    }
                },
                None => {
                    let c = self.cell(idx[0], idx[1], idx[2]);
                    if self.tag[c] == FLUID {
                        self.moments(c).1
                    } else {
                        [0.0; 3]
                    }
                }
            };
            for a in 0..3 {
                out[a] += w * v[a];
            }
        }
        out
    }

    /// The first fluid cell whose state breaks a lattice limit: a non-finite or
    /// non-positive density, or a lattice Mach number |u| / c_s above `mach_limit`.
    /// Returns (i, j, k), density, Mach number.
    pub fn first_unphysical(&self, mach_limit: f64) -> Option<([usize; 3], f64, f64)> {
        let n = self.settings.cells;
        let cs = (1.0f64 / 3.0).sqrt();
        (0..n[1] * n[2]).into_par_iter().find_map_first(|r| {
            let (j, k) = (r % n[1], r / n[1]);
            (0..n[0]).find_map(|i| {
                let c = self.cell(i, j, k);
                if self.tag[c] != FLUID {
                    return None;
                }
                let (rho, u) = self.moments(c);
                let mach = u.iter().map(|x| x * x).sum::<f64>().sqrt() / cs;
                (!(rho.is_finite() && rho > 0.0 && mach.is_finite() && mach <= mach_limit))
                    .then_some(([i, j, k], rho, mach))
            })
        })
    }
}

/// The values per population plane for `cells` padded cells of `size` bytes: whole cache
/// lines, and a plane stride of an odd number of lines modulo 4 KiB (11 lines, 704 bytes),
/// so that the same cell of two planes never sits at addresses equal modulo 4 KiB. Loads
/// that follow a store at such an address wait for it (4K aliasing: the core compares
/// the low 12 address bits first): with planes of a multiple of 2048 bytes (200^3 f64
/// lattices) the in-place step that reads and writes every plane at one cell took 1.3x as
/// long as the one that shifts them (1.50 against 1.17 s for 5 steps, 200^3 f64, one thread),
/// and skewed planes made them equal (1.13 and 1.14 s; docs/performance.md).
fn skewed_plane(cells: usize, size: usize) -> usize {
    let line = 64 / size;
    let plane = cells.div_ceil(line) * line;
    let skew = (PLANE_SKEW_LINES * 64 + 4096 - (plane * size) % 4096) % 4096;
    plane + skew / size
}

/// The plane stride modulo 4 KiB in cache lines (odd: see [`skewed_plane`]).
const PLANE_SKEW_LINES: usize = 11;

/// Bytes by which the second lattice starts later modulo 4 KiB than the first, half a page:
/// with [`skewed_plane`]'s odd stride, plane q of one lattice and plane q' of the other sit
/// at equal addresses modulo 4 KiB only for (q - q') = 32 (mod 64), which no velocity set
/// here reaches (Q <= 27).
const SCRATCH_SKEW: usize = 2048;

/// Whether two lattices of `bytes` in all are worth non-temporal stores: beyond
/// [`STREAM_CACHES`] times the largest cache of the CPU (Linux sysfs), at most 256 MB (the
/// limit where the cache size is unknown, or is a virtual machine's report of a host's
/// cache); `GRANFLOW_LBM_STREAM=0|1` overrides. Streaming stores change no bits.
fn stream_by_default(bytes: usize) -> bool {
    match stream_override() {
        Some(on) => on,
        None => {
            static LIMIT: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
            bytes
                > *LIMIT.get_or_init(|| {
                    largest_cache_bytes().map_or(256 << 20, |c| (STREAM_CACHES * c).min(256 << 20))
                })
        }
    }
}

/// `GRANFLOW_LBM_PATTERN=aa|two-lattice`: in-place steps where possible, or two lattices.
fn pattern_override() -> Option<bool> {
    match std::env::var("GRANFLOW_LBM_PATTERN").as_deref() {
        Ok("aa") => Some(true),
        Ok("two-lattice") => Some(false),
        _ => None,
    }
}

/// `GRANFLOW_LBM_STREAM=0|1`: non-temporal stores off or on, without a timing trial.
fn stream_override() -> Option<bool> {
    match std::env::var("GRANFLOW_LBM_STREAM").as_deref() {
        Ok("0") => Some(false),
        Ok("1") => Some(true),
        _ => None,
    }
}

/// The timing trial of the store kinds on a lattice too large for the caches: whether
/// non-temporal stores pay depends on the machine more than on the lattice (measured: +50 %
/// on a Zen 2 guest, 200^3 f64; a half to a third of the plain stores' speed for D3Q19 on
/// a Zen 3 guest whose STREAM triad with non-temporal stores ran at 24 GB/s against 32 GB/s
/// with write-allocate, yet above the plain speed for D2Q9 there), so the first
/// sweeps of a run time both, [`StoreTrial::SWEEPS`] each, and the rest stream only if
/// their fastest streaming sweep beat the fastest plain one by [`StoreTrial::MARGIN`] (a
/// noisy machine should not tip a tie towards the kind that can lose half the speed).
/// The populations are the same either way; only the speed depends on the verdict.
#[derive(Debug, Clone, Copy)]
struct StoreTrial {
    /// sweeps done in the trial, the untimed first one included
    sweeps: u32,
    /// the shortest sweep with plain stores and with streaming stores, wall seconds
    seconds: [f64; 2],
}

impl Default for StoreTrial {
    fn default() -> Self {
        StoreTrial {
            sweeps: 0,
            seconds: [f64::INFINITY; 2],
        }
    }
}

impl StoreTrial {
    const SWEEPS: u32 = 2;
    /// streaming must take at most this fraction of the plain sweep's time
    const MARGIN: f64 = 0.95;
}

/// Lattices this many times the largest cache are streamed: beyond it the next sweep finds
/// almost nothing of them in the cache.
const STREAM_CACHES: usize = 2;

/// The size of the largest cache of CPU 0 from /sys/devices/system/cpu/cpu0/cache, bytes.
fn largest_cache_bytes() -> Option<usize> {
    (0..8)
        .map_while(|k| {
            std::fs::read_to_string(format!("/sys/devices/system/cpu/cpu0/cache/index{k}/size"))
                .ok()
        })
        .filter_map(|size| {
            let size = size.trim();
            let (digits, unit) = size.split_at(size.find(|c: char| !c.is_ascii_digit())?);
            let scale = match unit {
                "K" => 1 << 10,
                "M" => 1 << 20,
                _ => return None,
            };
            digits.parse::<usize>().ok().map(|d| d * scale)
        })
        .max()
}

#[derive(Debug, Clone, Copy)]
enum Pick {
    Node(usize),
    Wall(usize, usize),
}

/// Smallest wall fraction of an interpolated bounce-back link (a wall at the fluid cell's
/// centre would divide by zero).
pub(crate) const BOUZIDI_MIN: f64 = 1e-6;

/// The weights of Bouzidi, Firdaouss & Lallemand's (2001) linear interpolated bounce-back
/// for a wall at `frac` of the link (clamped to [1e-6, 1]): (w1 on f*_q(x), w2 on the second
/// population, the factor of the moving-wall term), with `open` whether x - c_q is fluid
/// (see [`Lbm::set_obstacle_wall_distance`]). Both cases are computed, then one is chosen:
/// whether a wall lies nearer than half way follows no pattern from one link to the next
/// (the links of moving spheres are made afresh every step), so a branch on it would often
/// be mispredicted; and the block pass of moving links runs this as vector code.
#[inline(always)]
pub(crate) fn bouzidi_weights(frac: f64, open: bool) -> (f64, f64, f64) {
    let far = beyond_half(frac);
    let frac = frac.clamp(BOUZIDI_MIN, 1.0);
    let near = if open {
        (2.0 * frac, 1.0 - 2.0 * frac, 1.0)
    } else {
        (1.0, 0.0, 1.0)
    };
    let beyond = (0.5 / frac, (2.0 * frac - 1.0) / (2.0 * frac), 0.5 / frac);
    if far { beyond } else { near }
}

/// Whether a wall at `frac` of the link (clamped as in [`bouzidi_weights`]) lies half way or
/// farther: Bouzidi's second population is then f*_qbar(x), else the one behind x.
#[inline(always)]
pub(crate) fn beyond_half(frac: f64) -> bool {
    frac.clamp(BOUZIDI_MIN, 1.0) >= 0.5
}

/// Ladd's moving-wall term 6 w_q (c_qbar . u) scale of a link along `c` (= c_q, weight `w`)
/// into a wall moving at `u`, lattice units.
#[inline(always)]
pub(crate) fn wall_term(c: [f64; 3], w: f64, u: [f64; 3], scale: f64) -> f64 {
    let cu = -(c[0] * u[0]) - c[1] * u[1] - c[2] * u[2];
    6.0 * w * cu * scale
}

/// The second-order equilibrium w_q rho (1 + 3 c.u + 9/2 (c.u)^2 - 3/2 u^2).
pub fn equilibrium<L: Lattice>(q: usize, rho: f64, u: [f64; 3]) -> f64 {
    let c = L::C[q];
    let cu: f64 = (0..3).map(|a| c[a] as f64 * u[a]).sum();
    let usq: f64 = u.iter().map(|x| x * x).sum();
    L::W[q] * rho * (1.0 + 3.0 * cu + 4.5 * cu * cu - 1.5 * usq)
}

/// A lattice Boltzmann fluid of any velocity set and precision, for drivers that choose
/// them at run time (one virtual call per step, none per cell).
pub trait LatticeFluid: Send + Sync {
    fn settings(&self) -> &LbmSettings;
    /// "d2q9", "d3q19" or "d3q27"
    fn lattice(&self) -> &'static str;
    /// "f32" or "f64"
    fn precision(&self) -> &'static str;
    /// the instruction set of the kernel
    fn isa(&self) -> &'static str;
    /// "aa" (in place) or "two-lattice": the streaming pattern of the next step
    fn pattern(&self) -> &'static str;
    fn step(&mut self);
    fn steps(&self) -> u64;
    fn set_steps(&mut self, steps: u64);
    fn mass(&self) -> f64;
    fn fields(&self) -> (Vec<f64>, Vec<[f64; 3]>);
    fn velocity_at(&self, xi: [f64; 3]) -> [f64; 3];
    fn set_equilibrium(&mut self, init: &dyn Fn([usize; 3]) -> (f64, [f64; 3]));
    fn set_obstacles(&mut self, solid: &dyn Fn([usize; 3]) -> bool);
    fn first_unphysical(&self, mach_limit: f64) -> Option<([usize; 3], f64, f64)>;
    /// the populations (padded lattice) as f64, exact for both precisions
    fn populations(&self) -> Vec<f64>;
    fn restore(&mut self, f: &[f64]) -> Result<()>;
}

impl<L: Lattice, T: Real> LatticeFluid for Lbm<L, T> {
    fn settings(&self) -> &LbmSettings {
        &self.settings
    }
    fn lattice(&self) -> &'static str {
        L::NAME
    }
    fn precision(&self) -> &'static str {
        T::NAME
    }
    fn isa(&self) -> &'static str {
        self.isa.name()
    }
    fn pattern(&self) -> &'static str {
        Lbm::pattern(self)
    }
    fn step(&mut self) {
        Lbm::step(self)
    }
    fn steps(&self) -> u64 {
        self.steps
    }
    fn set_steps(&mut self, steps: u64) {
        self.steps = steps;
    }
    fn mass(&self) -> f64 {
        Lbm::mass(self)
    }
    fn fields(&self) -> (Vec<f64>, Vec<[f64; 3]>) {
        Lbm::fields(self)
    }
    fn velocity_at(&self, xi: [f64; 3]) -> [f64; 3] {
        Lbm::velocity_at(self, xi)
    }
    fn set_equilibrium(&mut self, init: &dyn Fn([usize; 3]) -> (f64, [f64; 3])) {
        Lbm::set_equilibrium(self, init)
    }
    fn set_obstacles(&mut self, solid: &dyn Fn([usize; 3]) -> bool) {
        Lbm::set_obstacles(self, solid)
    }
    fn first_unphysical(&self, mach_limit: f64) -> Option<([usize; 3], f64, f64)> {
        Lbm::first_unphysical(self, mach_limit)
    }
    /// in state C (post-collision populations in place) whatever the pattern
    fn populations(&self) -> Vec<f64> {
        let mut f: Vec<f64> = self.f.iter().map(|v| v.f64()).collect();
        if self.swapped {
            for r in &self.runs {
                for c in r.start..r.start + r.len {
                    for q in 0..L::Q {
                        f[q * self.plane + c] = self.post(q, c).f64();
                    }
                }
            }
        }
        f
    }
    fn restore(&mut self, f: &[f64]) -> Result<()> {
        if f.len() != self.f.len() {
            return Err(Error::input(
                "--restart",
                f.len(),
                format!(
                    "the checkpoint holds {} populations, this lattice {}",
                    f.len(),
                    self.f.len()
                ),
            ));
        }
        for (d, s) in self.f.iter_mut().zip(f) {
            *d = T::of(*s);
        }
        self.swapped = false;
        self.unfill_pending = false;
        Ok(())
    }
}

/// Builds a lattice fluid for the velocity set `lattice` ("d2q9", "d3q19", "d3q27") and
/// precision ("f64", "f32").
pub fn new_lattice_fluid(
    lattice: &str,
    precision: &str,
    settings: LbmSettings,
) -> Result<Box<dyn LatticeFluid>> {
    fn make<L: Lattice>(precision: &str, s: LbmSettings) -> Result<Box<dyn LatticeFluid>> {
        match precision {
            "f64" => Ok(Box::new(Lbm::<L, f64>::new(s)?)),
            "f32" => Ok(Box::new(Lbm::<L, f32>::new(s)?)),
            p => Err(Error::input(
                "fluid.precision",
                format!("\"{p}\""),
                "expected f64 or f32",
            )),
        }
    }
    match lattice {
        "d2q9" => make::<D2Q9>(precision, settings),
        "d3q19" => make::<D3Q19>(precision, settings),
        "d3q27" => make::<D3Q27>(precision, settings),
        l => Err(Error::input(
            "fluid.lattice",
            format!("\"{l}\""),
            "expected d2q9, d3q19 or d3q27",
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_store_trial_picks_a_kind_and_changes_no_bits() {
        // a lattice made to run the trial (normally only those beyond twice the largest
        // cache do): after its 1 + 2 * SWEEPS sweeps the trial is over, one store kind is
        // kept, and the populations are those of a run with plain stores throughout
        let settings = LbmSettings {
            cells: [37, 21, 19],
            dim: 3,
            tau: 0.6,
            collision: Collision::Trt { magic: 0.25 },
            force: [1e-6, 0.0, 0.0],
            boundaries: [[LbmBoundary::Periodic; 2]; 3],
        };
        let run = |trial: bool| {
            let mut lbm = Lbm::<D3Q19, f64>::new(settings.clone()).unwrap();
            // the trial times the two-lattice sweep's stores
            lbm.set_in_place(false);
            lbm.set_stream_stores(trial);
            if trial {
                lbm.store_trial = Some(StoreTrial::default());
            }
            lbm.set_equilibrium(&|c| (1.0, [0.02 * (c[1] as f64 * 0.3).sin(), 0.0, 0.0]));
            for n in 0..2 * StoreTrial::SWEEPS + 3 {
                assert_eq!(
                    lbm.store_trial.is_some(),
                    trial && n <= 2 * StoreTrial::SWEEPS
                );
                lbm.step();
            }
            assert!(lbm.store_trial.is_none());
            lbm.f.iter().map(|x| x.to_bits()).collect::<Vec<u64>>()
        };
        assert!(run(true) == run(false));
    }
}
