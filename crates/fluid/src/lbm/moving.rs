//! Obstacles that move while the lattice runs: cells change between fluid and solid, as under
//! rigid particles travelling through the fluid (Ladd 1994, J. Fluid Mech. 271:285 and
//! 271:311; Aidun, Lu & Ding 1998, J. Fluid Mech. 373:287, whose particles hold no fluid).
//!
//! - A cell the solid covers ("destroyed" fluid node) leaves the fluid; its density and
//!   velocity are returned, so that the caller hands its momentum rho u to the particle.
//! - A cell the solid uncovers ("created" fluid node) is filled with the equilibrium at the
//!   mean density of its fluid neighbours and the velocity of the solid there (Aidun, Lu &
//!   Ding 1998, section 2.3); the caller takes that momentum from the particle.
//! - The bounce-back links into the obstacles are the caller's: each names the fluid cell,
//!   the direction into the solid, where along the link the surface lies (interpolated
//!   bounce-back of Bouzidi, Firdaouss & Lallemand 2001, as for resting obstacles) and the
//!   surface velocity there (Ladd's moving-wall term). Either they replace the lattice's
//!   obstacle links ([`Lbm::move_obstacles`]), or, for particles that move every step, the
//!   caller hands them over afresh in each step ([`Lbm::step_with_moving_links`]), which
//!   bounces them back and sums their momentum exchange in the same pass, in place (the AA
//!   pattern of [`super::kernel`], the geometry moved in state S between a streamed and a
//!   local step) or between two lattices, the same bits either way.
//!
//! Tags, the periodic ghost images of the changed cells and the runs of fluid cells are
//! updated in place; the face links are kept.

use super::boundary::Bounce;
use super::kernel::Isa;
use super::lattice::{Lattice, Real};
use super::{FLUID, GHOST, Lbm, LbmBoundary, OBSTACLE, boundary, equilibrium};
use granflow_core::{Error, Result};
use rayon::prelude::*;

/// A bounce-back link from a fluid cell into a moving obstacle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleLink {
    /// interior coordinates of the fluid cell
    pub cell: [usize; 3],
    /// the velocity index pointing from the fluid cell into the obstacle
    pub q: usize,
    /// where along the link the surface lies, as a fraction (0, 1] of c_q
    pub fraction: f64,
    /// the surface velocity there, lattice units
    pub velocity: [f64; 3],
}

/// A bounce-back link given by the padded index of its fluid cell ([`Lbm::cell`]): the form
/// for links refreshed every step, which skips the conversion from coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaddedLink {
    /// padded index of the fluid cell
    pub cell: usize,
    /// the velocity index pointing from the fluid cell into the obstacle
    pub q: usize,
    /// where along the link the surface lies, as a fraction (0, 1] of c_q
    pub fraction: f64,
    /// the surface velocity there, lattice units
    pub velocity: [f64; 3],
}

/// Links per block of [`Lbm::step_with_moving_links`].
pub const LINK_BLOCK: usize = 64;

/// A block of moving links, one array per quantity, so that the arithmetic of a whole block
/// runs as vector code: the caller fills the links ([`MovingLinks::fill`]), the pass adds
/// what they exchanged (`out`, `back`).
#[derive(Debug, Clone)]
pub struct LinkBlock {
    /// links in use, from the first entry on (set by the pass before the caller fills them)
    pub len: usize,
    /// padded index of each link's fluid cell ([`Lbm::cell`])
    pub cell: [usize; LINK_BLOCK],
    /// the velocity index pointing from the fluid cell into the obstacle
    pub q: [u8; LINK_BLOCK],
    /// where along the link the surface lies, as a fraction (0, 1] of c_q
    pub fraction: [f64; LINK_BLOCK],
    /// the surface velocity there, lattice units, per component
    pub velocity: [[f64; LINK_BLOCK]; 3],
    /// the caller's own per-link point (e.g. where the link meets a particle, relative to
    /// its centre, for the torque); the pass does not read it
    pub lever: [[f64; LINK_BLOCK]; 3],
    /// f*_q(x) leaving the fluid cell in this sweep, lattice units (set by the pass)
    pub out: [f64; LINK_BLOCK],
    /// f_qbar(x, t + 1) returning to it, lattice units (set by the pass)
    pub back: [f64; LINK_BLOCK],
}

impl Default for LinkBlock {
    fn default() -> Self {
        LinkBlock {
            len: 0,
            cell: [0; LINK_BLOCK],
            q: [0; LINK_BLOCK],
            fraction: [0.0; LINK_BLOCK],
            velocity: [[0.0; LINK_BLOCK]; 3],
            lever: [[0.0; LINK_BLOCK]; 3],
            out: [0.0; LINK_BLOCK],
            back: [0.0; LINK_BLOCK],
        }
    }
}

/// Obstacle links that the caller supplies afresh at every step, bounced back and exchanged
/// in one pass ([`Lbm::step_with_moving_links`]): the surfaces of moving particles, whose
/// crossing points and surface velocities change every step. The links come in groups (one
/// per particle), each summed into one `Sum` (its force and torque): in the group's order
/// within each slab, then the slabs' parts in slab order.
pub trait MovingLinks: Sync {
    /// what the exchange of one group adds up to
    type Sum: Send + Default;
    fn groups(&self) -> usize;
    fn group_len(&self, g: usize) -> usize;
    /// The padded index of link k's fluid cell in group g. Within a group the links must
    /// come slab by slab (non-decreasing [`Lbm::slab_of`] of this cell; ascending cells do).
    fn cell(&self, g: usize, k: usize) -> usize;
    /// Fills the first `block.len` entries of `block` (cell, q, fraction, velocity, and the
    /// caller's lever) with links `first..first + block.len` of group g, at this step. No
    /// link may appear twice.
    fn fill(&self, g: usize, first: usize, block: &mut LinkBlock);
    /// Adds what the links of `block` exchanged in this sweep (its `out` and `back`), in
    /// their order.
    fn exchange(&self, block: &LinkBlock, sum: &mut Self::Sum);
    /// Adds the sum of a later part of a group to the sum of the parts before it.
    fn merge(&self, sum: &mut Self::Sum, part: Self::Sum);
}

/// The lattice's part of a block of moving links: population indices, the direction's
/// constants, and the bounce-back weights.
struct BlockBounce {
    source: [usize; LINK_BLOCK],
    target: [usize; LINK_BLOCK],
    second: [usize; LINK_BLOCK],
    open: [bool; LINK_BLOCK],
    c: [[f64; LINK_BLOCK]; 3],
    w: [f64; LINK_BLOCK],
    w1: [f64; LINK_BLOCK],
    w2: [f64; LINK_BLOCK],
    add: [f64; LINK_BLOCK],
}

impl Default for BlockBounce {
    fn default() -> Self {
        BlockBounce {
            source: [0; LINK_BLOCK],
            target: [0; LINK_BLOCK],
            second: [0; LINK_BLOCK],
            open: [false; LINK_BLOCK],
            c: [[0.0; LINK_BLOCK]; 3],
            w: [0.0; LINK_BLOCK],
            w1: [0.0; LINK_BLOCK],
            w2: [0.0; LINK_BLOCK],
            add: [0.0; LINK_BLOCK],
        }
    }
}

/// The weights and wall terms of a whole block (every entry: the ones past the block's
/// length hold finite leftovers that nothing reads), the arithmetic of
/// [`Lbm::padded_bounce`] one link per lane.
#[inline(always)]
fn block_weights(links: &LinkBlock, b: &mut BlockBounce) {
    for k in 0..LINK_BLOCK {
        let (w1, w2, scale) = super::bouzidi_weights(links.fraction[k], b.open[k]);
        let c = [b.c[0][k], b.c[1][k], b.c[2][k]];
        let u = [
            links.velocity[0][k],
            links.velocity[1][k],
            links.velocity[2][k],
        ];
        b.w1[k] = w1;
        b.w2[k] = w2;
        b.add[k] = super::wall_term(c, b.w[k], u, scale);
    }
}

/// [`block_weights`] compiled for AVX2 (the same operations per lane, the same bits).
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn block_weights_avx2(links: &LinkBlock, b: &mut BlockBounce) {
    block_weights(links, b)
}

/// One cell that changes kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CellChange {
    /// a fluid cell becomes solid
    Cover { cell: [usize; 3] },
    /// a solid cell becomes fluid, at rest relative to the solid velocity `velocity` there
    /// (lattice units)
    Uncover {
        cell: [usize; 3],
        velocity: [f64; 3],
    },
}

impl<L: Lattice, T: Real> Lbm<L, T> {
    /// Applies `changes` and replaces the obstacle links by `links`. Returns for each change
    /// the density and velocity of the fluid that left (Cover: the cell's own moments) or
    /// came (Uncover: the neighbours' mean density and the given velocity), lattice units.
    ///
    /// Every cell of `changes` must be interior and of the kind it leaves; every link must
    /// start in a fluid cell and end in an obstacle cell once the changes are applied.
    pub fn move_obstacles(
        &mut self,
        changes: &[CellChange],
        links: &[ObstacleLink],
    ) -> Result<Vec<(f64, [f64; 3])>> {
        let exchanged = self.move_obstacle_cells(changes)?;
        self.set_obstacle_links(links).map(|()| exchanged)
    }

    /// Applies `changes` as [`Lbm::move_obstacles`] does, leaving the obstacle links to the
    /// caller (which must set them before the next step: a link into a cell uncovered here
    /// would write into the fluid).
    pub fn move_obstacle_cells(&mut self, changes: &[CellChange]) -> Result<Vec<(f64, [f64; 3])>> {
        // after an in-place step with moving links (state S, its unfill left to the next
        // step) the cells change where state S holds them ([`Lbm::post_index`]); the
        // deferred unfill then runs with the links of the new geometry
        if !self.unfill_pending {
            self.canonical();
        }
        let n = self.settings.cells;
        let inside = |c: &[usize; 3]| (0..3).all(|a| c[a] < n[a]);
        let mut exchanged = Vec::with_capacity(changes.len());
        // every change checked before any is made
        for ch in changes {
            let cell = match ch {
                CellChange::Cover { cell } | CellChange::Uncover { cell, .. } => cell,
            };
            if !inside(cell) {
                return Err(Error::unstable(
                    "an obstacle cell outside the lattice",
                    format!("cell {cell:?} of a lattice of {n:?} cells"),
                ));
            }
            let p = self.cell(cell[0], cell[1], cell[2]);
            let covering = matches!(ch, CellChange::Cover { .. });
            if (self.tag[p] == FLUID) != covering {
                return Err(Error::unstable(
                    "an obstacle change that does not change the cell",
                    format!(
                        "cell {cell:?} is already {}",
                        if covering { "solid" } else { "fluid" }
                    ),
                ));
            }
        }
        // the moments of covered cells and the density of uncovered ones are read from the
        // fluid as it was, before any cell changes
        let force = self.settings.force;
        let mut fills: Vec<(usize, f64, [f64; 3])> = Vec::new();
        for ch in changes {
            match *ch {
                CellChange::Cover { cell } => {
                    let p = self.cell(cell[0], cell[1], cell[2]);
                    exchanged.push(self.moments(p));
                }
                CellChange::Uncover { cell, velocity } => {
                    let p = self.cell(cell[0], cell[1], cell[2]);
                    let (mut sum, mut count) = (0.0, 0usize);
                    for q in 1..L::Q {
                        let nb = self.neighbour(p, q);
                        if self.tag[nb] == FLUID {
                            sum += self.moments(nb).0;
                            count += 1;
                        }
                    }
                    let rho = if count > 0 { sum / count as f64 } else { 1.0 };
                    exchanged.push((rho, velocity));
                    fills.push((p, rho, velocity));
                }
            }
        }
        for &(p, rho, u) in &fills {
            // shifted by F / (2 rho), as in set_equilibrium, so that u reads back
            let u: [f64; 3] = std::array::from_fn(|a| u[a] + 0.5 * force[a] / rho);
            for q in 0..L::Q {
                let at = self.post_index(q, p);
                self.f[at] = T::of(equilibrium::<L>(q, rho, u));
            }
        }
        for ch in changes {
            let (cell, solid) = match *ch {
                CellChange::Cover { cell } => (cell, true),
                CellChange::Uncover { cell, .. } => (cell, false),
            };
            self.obstacle[cell[0] + n[0] * (cell[1] + n[1] * cell[2])] = solid;
            self.retag(cell, solid);
        }
        let mut rows: Vec<usize> = changes
            .iter()
            .map(|ch| match *ch {
                CellChange::Cover { cell } | CellChange::Uncover { cell, .. } => {
                    cell[1] + n[1] * cell[2]
                }
            })
            .collect();
        if !rows.is_empty() {
            self.rebuild_rows(&mut rows);
        }
        Ok(exchanged)
    }

    /// Sets the tag of interior cell `cell` and of its images in the periodic ghost layers.
    fn retag(&mut self, cell: [usize; 3], solid: bool) {
        let (n, g, dim) = (self.settings.cells, self.first, self.settings.dim);
        // per axis, the padded positions that show this cell: itself, and the ghost beyond
        // the opposite face of a periodic axis where the cell is on the edge
        let mut options: [Vec<usize>; 3] = std::array::from_fn(|a| vec![g[a] + cell[a]]);
        for (a, opts) in options.iter_mut().enumerate().take(dim) {
            if self.settings.boundaries[a][0] != LbmBoundary::Periodic {
                continue;
            }
            if cell[a] + 1 == n[a] {
                opts.push(g[a] - 1);
            }
            if cell[a] == 0 {
                opts.push(g[a] + n[a]);
            }
        }
        let st = self.strides;
        for (ix, &x) in options[0].iter().enumerate() {
            for (iy, &y) in options[1].iter().enumerate() {
                for (iz, &z) in options[2].iter().enumerate() {
                    let p = x + st[1] * y + st[2] * z;
                    self.tag[p] = match (solid, ix + iy + iz == 0) {
                        (true, _) => OBSTACLE,
                        (false, true) => FLUID,
                        (false, false) => GHOST,
                    };
                }
            }
        }
    }

    /// Replaces the obstacle links by `links` (the face links stay).
    pub fn set_obstacle_links(&mut self, links: &[ObstacleLink]) -> Result<()> {
        self.canonical();
        // built in parallel straight into place, in the given order
        let mut all = std::mem::take(&mut self.links);
        let first = all.obstacle.first().copied().unwrap_or(all.bounce.len());
        all.bounce.truncate(first);
        all.obstacle.clear();
        let failed = std::sync::atomic::AtomicBool::new(false);
        let this = &*self;
        let build = |l: &ObstacleLink| {
            this.obstacle_bounce(l).unwrap_or_else(|_| {
                failed.store(true, std::sync::atomic::Ordering::Relaxed);
                Bounce::placeholder()
            })
        };
        if links.len() < 4096 {
            all.bounce.extend(links.iter().map(build));
        } else {
            all.bounce.par_extend(links.par_iter().map(build));
        }
        let result = if failed.into_inner() {
            all.bounce.truncate(first);
            links
                .iter()
                .map(|l| self.obstacle_bounce(l).map(|_| ()))
                .find(|r| r.is_err())
                .unwrap_or(Ok(()))
        } else {
            Ok(())
        };
        all.obstacle = (first..all.bounce.len()).collect();
        self.links = all;
        self.index_obstacle_slabs();
        result
    }

    /// The bounce-back entry of one obstacle link (halfway when the fraction is 1/2, else
    /// Bouzidi's interpolation, with the moving-wall term scaled as in
    /// [`Lbm::set_obstacle_wall_distance`]).
    fn obstacle_bounce(&self, l: &ObstacleLink) -> Result<Bounce<T>> {
        let n = self.settings.cells;
        if l.q == 0 || l.q >= L::Q || !(0..3).all(|a| l.cell[a] < n[a]) {
            return Err(Error::unstable(
                "an obstacle link outside the lattice",
                format!("cell {:?}, direction {}", l.cell, l.q),
            ));
        }
        self.padded_bounce(&PaddedLink {
            cell: self.cell(l.cell[0], l.cell[1], l.cell[2]),
            q: l.q,
            fraction: l.fraction,
            velocity: l.velocity,
        })
    }

    /// [`Lbm::obstacle_bounce`] of a link given by its padded cell.
    #[inline(always)]
    fn padded_bounce(&self, l: &PaddedLink) -> Result<Bounce<T>> {
        let (cell, q) = (l.cell, l.q);
        let solid = self.check_link(cell, q).ok_or_else(|| self.link_error(l))?;
        let (second, w1, w2, scale) = self.interpolated_bounce(cell, q, l.fraction);
        Ok(Bounce {
            target: L::opposite(q) * self.plane + solid,
            source: q * self.plane + cell,
            second,
            w1: T::of(w1),
            w2: T::of(w2),
            add: T::of(Self::wall_term(q, l.velocity, scale)),
            add_scale: scale,
        })
    }

    /// The obstacle cell a link from padded cell `cell` along c_q points into, if the link
    /// joins a fluid cell to an obstacle.
    #[inline(always)]
    fn check_link(&self, cell: usize, q: usize) -> Option<usize> {
        // a fluid tag lies only on interior cells, whose neighbours are all in the lattice
        if q == 0 || q >= L::Q || self.tag.get(cell) != Some(&FLUID) {
            return None;
        }
        let solid = self.neighbour(cell, q);
        (self.tag[solid] == OBSTACLE).then_some(solid)
    }

    /// The lattice's part of a block of moving links: indices, directions, weights.
    fn block_bounce(&self, links: &LinkBlock, b: &mut BlockBounce) -> Result<()> {
        for k in 0..links.len {
            let (cell, q) = (links.cell[k], links.q[k] as usize);
            let Some(solid) = self.check_link(cell, q) else {
                return Err(self.link_error(&PaddedLink {
                    cell,
                    q,
                    fraction: links.fraction[k],
                    velocity: [0.0; 3],
                }));
            };
            let (second, open) = self.bounce_seconds(cell, q);
            let far = super::beyond_half(links.fraction[k]);
            b.source[k] = q * self.plane + cell;
            b.target[k] = L::opposite(q) * self.plane + solid;
            b.second[k] = second[far as usize];
            b.open[k] = open;
            for a in 0..3 {
                b.c[a][k] = L::C[q][a] as f64;
            }
            b.w[k] = L::W[q];
        }
        #[cfg(target_arch = "x86_64")]
        if self.isa != Isa::Baseline {
            // SAFETY: the ISA was checked against the CPU when chosen
            unsafe { block_weights_avx2(links, b) };
            return Ok(());
        }
        block_weights(links, b);
        Ok(())
    }

    #[cold]
    fn link_error(&self, l: &PaddedLink) -> Error {
        let fluid = self.tag.get(l.cell) == Some(&FLUID);
        let place = if fluid {
            format!("cell {:?}", self.interior_of(l.cell))
        } else {
            format!("padded cell {}", l.cell)
        };
        Error::unstable(
            "an obstacle link that does not join a fluid cell to an obstacle",
            format!("{place}, direction {}", l.q),
        )
    }

    /// One time step with moving obstacle links: the links bounced back (Bouzidi's
    /// interpolation with Ladd's moving-wall term, as [`Lbm::set_obstacle_links`] builds
    /// them) and their momentum exchanged in the same pass, groups summed afterwards.
    /// Returns each group's sum.
    ///
    /// In place (the AA pattern, where [`Lbm::in_place_possible`]), steps alternate:
    /// - from state C: the boundary fill, the links into the solid slots (as in the
    ///   two-lattice step), the streamed sweep to state S; the unfill is left to the next
    ///   step, since the geometry moves in between ([`Lbm::move_obstacle_cells`] changes
    ///   cells in state S);
    /// - from state S: the unfill (periodic images, face links) and the links run
    ///   backwards, the returning f_qbar(x) = w1 f*_q(x) + w2 second + add into the slot
    ///   x reads it from ([`boundary::unfill`]), f*_q(x) read from the solid slot the
    ///   streamed sweep pushed it into; then the local sweep, back to state C.
    ///
    /// Either pass reads and writes slots that the other links do not touch (as the fill
    /// and the unfill), so it runs over all links before the sweep, slab by slab in
    /// parallel. (Inside the in-place sweep a link's second population beyond half way,
    /// f*_qbar(x), sits in a slot of the cell x - c_q, which the sweep of a neighbouring
    /// slab may already have overwritten.) Each link computes what the two-lattice step
    /// computes from the same values, and the sums go in the same order: the same bits.
    ///
    /// Between two lattices (pressure faces, or `GRANFLOW_LBM_PATTERN=two-lattice`): the
    /// boundary fill, then the stream-collide sweep slab by slab, each slab's links bounced
    /// back right before the slab's cells are updated, in the slab's own task: a link's
    /// three populations then lie around the cells the sweep reads there anyway (a separate
    /// pass over all links before the sweep spent most of its time waiting on those loads
    /// in a lattice twice the cache, measured in docs/performance.md).
    ///
    /// An invalid link (not from a fluid cell into an obstacle cell, or out of slab order)
    /// stops the step with an error that names it; the step is then not taken (the fluid
    /// stays in the state it was, which any later step or reading accepts).
    pub fn step_with_moving_links<M: MovingLinks>(&mut self, links: &M) -> Result<Vec<M::Sum>> {
        let in_place = self.goes_in_place();
        if !in_place {
            self.canonical();
        }
        let t0 = std::time::Instant::now();
        // from state C the fill before a pulled (or streamed) sweep; from state S what the
        // last streamed step left undone
        let streamed = !self.swapped;
        if streamed {
            boundary::fill(self);
        } else {
            self.finish_pending_unfill();
        }
        let groups = links.groups();
        let total: usize = (0..groups).map(|g| links.group_len(g)).sum();
        // each group's links cut into runs of one slab: (group, first, end) per slab (one
        // division per run: the slab's end bounds the walk)
        let slabs = self.slab_first.len() - 1;
        let stride = self.strides[self.settings.dim - 1];
        let cut = |g: usize| -> Result<Vec<(usize, usize, usize)>> {
            let mut parts: Vec<(usize, usize, usize)> = Vec::new();
            let (len, mut start) = (links.group_len(g), 0);
            while start < len {
                let z = self.slab_of(links.cell(g, start));
                if z >= slabs || parts.last().is_some_and(|&(pz, _, _)| pz >= z) {
                    return Err(Error::unstable(
                        "moving obstacle links out of slab order",
                        format!(
                            "group {g}, link {start}: padded cell {}",
                            links.cell(g, start)
                        ),
                    ));
                }
                let cells = z * stride..(z + 1) * stride;
                let mut k = start + 1;
                while k < len && cells.contains(&links.cell(g, k)) {
                    k += 1;
                }
                parts.push((z, start, k));
                start = k;
            }
            Ok(parts)
        };
        let parts: Vec<Vec<(usize, usize, usize)>> = if total < 4096 {
            (0..groups).map(cut).collect::<Result<_>>()?
        } else {
            (0..groups)
                .into_par_iter()
                .map(cut)
                .collect::<Result<_>>()?
        };
        let mut per_slab: Vec<Vec<(usize, usize, usize)>> = vec![Vec::new(); slabs];
        for (g, list) in parts.iter().enumerate() {
            for &(z, first, end) in list {
                per_slab[z].push((g, first, end));
            }
        }
        let f = super::kernel::Dst(self.f.as_mut_ptr());
        // the second lattice, for a step between two lattices only
        let dst = (!in_place).then(|| self.sweep_destination());
        // where a link finds f*_q(x) and writes the returning population: state C (source,
        // target) or state S (target, source)
        let state_s = !streamed;
        let plane = self.plane;
        let this = &*self;
        // per slab: each of its runs of links bounced back and summed
        let slab_links = |z: usize| -> Result<Vec<(usize, M::Sum)>> {
            let f = &f;
            let mut block = LinkBlock::default();
            let mut bounce = BlockBounce::default();
            let mut sums = Vec::with_capacity(per_slab[z].len());
            for &(g, start, end) in &per_slab[z] {
                let mut sum = M::Sum::default();
                for first in (start..end).step_by(LINK_BLOCK) {
                    block.len = (end - first).min(LINK_BLOCK);
                    links.fill(g, first, &mut block);
                    this.block_bounce(&block, &mut bounce)?;
                    for k in 0..block.len {
                        let (source, target) = (bounce.source[k], bounce.target[k]);
                        let (from, to, second) = if state_s {
                            let second = boundary::second_in_state_s(
                                source,
                                target,
                                bounce.second[k],
                                plane,
                            );
                            (target, source, second)
                        } else {
                            (source, target, bounce.second[k])
                        };
                        // SAFETY: a valid link's indices lie in the population buffer. In
                        // state C (either pattern) its source and second are fluid or
                        // periodic ghost populations, which no link writes, and its target
                        // an obstacle population, which only its own fluid cell (in this
                        // slab) reads in this sweep; in state S the roles are those of
                        // `boundary::unfill` (the written source read by nothing else).
                        // Written only by links, with shared stores, so that even a link
                        // given twice does not race.
                        unsafe {
                            let out = *f.0.add(from);
                            let back = T::of(bounce.w1[k]) * out
                                + T::of(bounce.w2[k]) * *f.0.add(second)
                                + T::of(bounce.add[k]);
                            T::store_shared(f.0.add(to), back);
                            block.out[k] = out.f64();
                            block.back[k] = back.f64();
                        }
                    }
                    links.exchange(&block, &mut sum);
                }
                sums.push((g, sum));
            }
            Ok(sums)
        };
        let per_slab_sums = if in_place {
            let sums: Vec<Vec<(usize, M::Sum)>> = if total < 4096 {
                (0..slabs).map(slab_links).collect::<Result<_>>()?
            } else {
                (0..slabs)
                    .into_par_iter()
                    .map(slab_links)
                    .collect::<Result<_>>()?
            };
            let seconds = t0.elapsed().as_secs_f64();
            let offsets = if streamed { self.pull } else { self.local };
            self.sweep_in_place(&offsets);
            self.swapped = streamed;
            self.unfill_pending = streamed;
            self.steps += 1;
            self.seconds_moving_links += seconds;
            sums
        } else {
            let seconds = t0.elapsed().as_secs_f64();
            // the hook writes obstacle populations, each read only by the update of its
            // link's fluid cell, which lies in slab z
            let dst = dst.expect("the second lattice of a two-lattice step");
            let sums = this.sweep_slabs(dst, slab_links)?;
            self.finish_sweep();
            self.seconds_moving_links += seconds;
            sums
        };
        let t1 = std::time::Instant::now();
        let mut sums: Vec<M::Sum> = (0..groups).map(|_| M::Sum::default()).collect();
        for (g, part) in per_slab_sums.into_iter().flatten() {
            links.merge(&mut sums[g], part);
        }
        self.seconds_moving_links += t1.elapsed().as_secs_f64();
        Ok(sums)
    }

    /// Number of fluid cells in the interior.
    pub fn fluid_cells(&self) -> usize {
        self.interior_fluid_cells
    }
}

#[cfg(test)]
mod tests {
    use super::super::lattice::{D3Q19, Lattice};
    use super::super::{Collision, LbmSettings};
    use super::*;

    fn lattice(n: usize) -> Lbm<D3Q19, f64> {
        Lbm::new(LbmSettings {
            cells: [n, n, n],
            dim: 3,
            tau: 0.8,
            collision: Collision::Trt { magic: 3.0 / 16.0 },
            force: [0.0; 3],
            boundaries: [[LbmBoundary::Periodic; 2]; 3],
        })
        .unwrap()
    }

    #[test]
    fn covering_and_uncovering_moves_exactly_the_cells_mass() {
        // a cell that is covered takes its own mass out; one uncovered brings in the
        // equilibrium at the neighbours' mean density (Aidun, Lu & Ding 1998), whose sum of
        // populations is that density: the lattice mass changes by exactly these amounts
        let mut l = lattice(6);
        l.set_equilibrium(&|c| (1.0 + 0.01 * c[0] as f64, [0.01, 0.0, -0.02]));
        let m0 = l.mass();
        let ch = [CellChange::Cover { cell: [0, 2, 5] }];
        let out = l.move_obstacles(&ch, &[]).unwrap();
        let m1 = l.mass();
        assert!((m0 - m1 - out[0].0).abs() < 1e-13, "{m0} {m1} {:?}", out[0]);
        assert!((out[0].0 - 1.0).abs() < 1e-12 && (out[0].1[0] - 0.01).abs() < 1e-12);
        assert_eq!(l.fluid_cells(), 215);
        let u = [0.003, -0.001, 0.002];
        let out = l
            .move_obstacles(
                &[CellChange::Uncover {
                    cell: [0, 2, 5],
                    velocity: u,
                }],
                &[],
            )
            .unwrap();
        let m2 = l.mass();
        assert!((m2 - m1 - out[0].0).abs() < 1e-13, "{m1} {m2} {:?}", out[0]);
        // neighbours at x = 5 (periodic), 0 and 1 with densities 1.05, 1.00, 1.01
        let (rho, v) = l.moments(l.cell(0, 2, 5));
        assert!((rho - out[0].0).abs() < 1e-14);
        assert!((0..3).all(|a| (v[a] - u[a]).abs() < 1e-14), "{v:?}");
        assert_eq!(l.fluid_cells(), 216);
    }

    /// Links handed over per step: one group of the given links, summing out + back.
    struct Given(Vec<PaddedLink>);

    impl MovingLinks for Given {
        type Sum = f64;
        fn groups(&self) -> usize {
            1
        }
        fn group_len(&self, _: usize) -> usize {
            self.0.len()
        }
        fn cell(&self, _: usize, k: usize) -> usize {
            self.0[k].cell
        }
        fn fill(&self, _: usize, first: usize, block: &mut LinkBlock) {
            for (k, l) in self.0[first..first + block.len].iter().enumerate() {
                block.cell[k] = l.cell;
                block.q[k] = l.q as u8;
                block.fraction[k] = l.fraction;
                for a in 0..3 {
                    block.velocity[a][k] = l.velocity[a];
                }
            }
        }
        fn exchange(&self, block: &LinkBlock, sum: &mut f64) {
            for k in 0..block.len {
                *sum += block.out[k] + block.back[k];
            }
        }
        fn merge(&self, sum: &mut f64, part: f64) {
            *sum += part;
        }
    }

    #[test]
    fn obstacle_links_in_the_sweep_give_the_bits_of_a_pass_before_it() {
        // a sheared fluid around two blocks of solid cells (one across the periodic faces),
        // interpolated and moving-wall links: stepping with the links applied slab by slab
        // in the sweep (the default for links in slab order) and with them applied before
        // the sweep (the index cleared) gives the same populations, bit for bit
        let run = |in_sweep: bool| {
            let mut l = lattice(40);
            l.set_obstacles(&|c| {
                let block = |o: [usize; 3]| (0..3).all(|a| (o[a]..o[a] + 6).contains(&c[a]));
                block([10, 12, 8]) || block([30, 34, 36]) || c[2] == 0 && c[0] < 4
            });
            l.set_equilibrium(&|c| {
                (
                    1.0 + 0.001 * c[0] as f64,
                    [0.01 * c[2] as f64 / 40.0, 0.002, 0.0],
                )
            });
            l.set_obstacle_wall_distance(&|x, q| {
                0.2 + 0.6 * (((x[0] + 3 * x[1] + 7 * x[2] + q) % 5) as f64) / 4.0
            });
            l.set_obstacle_velocity(&|x, _| [0.001 * (x[0] % 3) as f64, -0.0005, 0.0002]);
            assert!(
                !l.links.obstacle_slabs.is_empty(),
                "links from a mask come in slab order"
            );
            if !in_sweep {
                l.links.obstacle_slabs.clear();
            }
            for _ in 0..20 {
                l.step();
            }
            l.f.iter().map(|x| x.to_bits()).collect::<Vec<u64>>()
        };
        assert_eq!(run(true), run(false));
    }

    #[test]
    fn links_given_per_step_bounce_back_as_stored_links_do() {
        // a 2 x 2 x 2 block of solid cells in a sheared fluid, every link into it with its
        // own fraction (both sides of 1/2) and wall velocity: stepping with the links handed
        // over per step gives the same bits as storing them in the lattice, and the summed
        // exchange equals f*_q(x) + f_qbar(x, t + 1) over the stored links
        let setup = || {
            let mut l = lattice(8);
            l.set_equilibrium(&|c| (1.0 + 0.002 * c[2] as f64, [0.01 * c[1] as f64, 0.0, 0.003]));
            l.step();
            l
        };
        let block: Vec<[usize; 3]> = (0..8)
            .map(|i| [3 + i % 2, 3 + (i / 2) % 2, 3 + i / 4])
            .collect();
        let changes: Vec<CellChange> = block
            .iter()
            .map(|&cell| CellChange::Cover { cell })
            .collect();
        let inside = |c: [isize; 3]| (0..3).all(|a| (3..5).contains(&c[a]));
        let mut links = Vec::new();
        for k in 2..6 {
            for j in 2..6 {
                for i in 2..6 {
                    let x = [i as isize, j as isize, k as isize];
                    if inside(x) {
                        continue;
                    }
                    for q in 1..19 {
                        let c = D3Q19::C[q];
                        if inside([
                            x[0] + c[0] as isize,
                            x[1] + c[1] as isize,
                            x[2] + c[2] as isize,
                        ]) {
                            let n = links.len() as f64;
                            links.push(ObstacleLink {
                                cell: [i, j, k],
                                q,
                                fraction: 0.1 + 0.8 * ((0.37 * n) % 1.0),
                                velocity: [0.002 * (n % 3.0), -0.001, 0.0005 * (n % 5.0)],
                            });
                        }
                    }
                }
            }
        }
        assert!(
            links.len() > 50 && links.iter().any(|l| l.fraction < 0.5),
            "{}",
            links.len()
        );
        let mut stored = setup();
        stored.move_obstacles(&changes, &links).unwrap();
        // the pass sums each slab's links in order, then the slabs in order
        let mut per_slab = [0.0f64; 8];
        stored.obstacle_exchange(&mut |x, _, m| per_slab[x[2]] += m);
        let expected = per_slab.iter().fold(0.0, |s, &p| s + p);
        stored.step();
        let mut given = setup();
        given.move_obstacle_cells(&changes).unwrap();
        let padded = Given(
            links
                .iter()
                .map(|l| PaddedLink {
                    cell: given.cell(l.cell[0], l.cell[1], l.cell[2]),
                    q: l.q,
                    fraction: l.fraction,
                    velocity: l.velocity,
                })
                .collect(),
        );
        let sums = given.step_with_moving_links(&padded).unwrap();
        assert_eq!(
            sums[0].to_bits(),
            expected.to_bits(),
            "{} vs {expected}",
            sums[0]
        );
        let (a, b) = (stored.fields(), given.fields());
        let bits =
            |v: &Vec<[f64; 3]>| -> Vec<u64> { v.iter().flatten().map(|x| x.to_bits()).collect() };
        assert_eq!(bits(&a.1), bits(&b.1));
        // a link out of a solid cell is refused, naming it
        let bad = Given(vec![PaddedLink {
            cell: given.cell(3, 3, 3),
            ..padded.0[0]
        }]);
        let err = given.step_with_moving_links(&bad).unwrap_err().to_string();
        assert!(
            err.contains("[3, 3, 3]") || err.contains("padded cell"),
            "{err}"
        );
        // links that do not come slab by slab are refused (the pass handles each slab's
        // links right before the slab's sweep), and the step is not taken
        let steps = given.steps;
        let reversed = Given(padded.0.iter().rev().copied().collect());
        let err = given
            .step_with_moving_links(&reversed)
            .unwrap_err()
            .to_string();
        assert!(err.contains("slab order"), "{err}");
        assert_eq!(given.steps, steps);
    }

    #[test]
    fn widened_runs_cover_each_fluid_cell_once_in_whole_chunks() {
        // the sweep's runs: every fluid cell in exactly one, none outside the interior of
        // its row, none overlapping, each starting on a chunk boundary of its row, for every
        // instruction set this CPU has, in f64 and f32, after cells change (and the rows
        // rebuilt alone after a change equal a rebuild of all rows)
        fn check<T: Real>(l: &mut Lbm<D3Q19, T>) {
            for isa in [
                super::super::kernel::Isa::Baseline,
                super::super::kernel::Isa::Avx2,
                super::super::kernel::Isa::Avx512,
            ] {
                if l.set_isa(isa).is_err() {
                    continue;
                }
                let w = super::super::kernel::chunk_width(isa, std::mem::size_of::<T>());
                let mut count = vec![0u8; l.tag.len()];
                for r in &l.sweep_runs {
                    let row = r.start - r.start % l.strides[1] + l.first[0];
                    assert_eq!((r.start - row) % w, 0, "{isa:?}: run at {}", r.start);
                    for c in &mut count[r.start..r.start + r.len] {
                        *c += 1;
                    }
                }
                let n = l.settings.cells;
                for k in 0..n[2] {
                    for j in 0..n[1] {
                        for i in 0..n[0] {
                            let c = l.cell(i, j, k);
                            assert!(count[c] <= 1, "{isa:?}: cell {c} swept twice");
                            if l.tag[c] == FLUID {
                                assert_eq!(count[c], 1, "{isa:?}: fluid cell {c} not swept");
                            }
                            count[c] = 0;
                        }
                    }
                }
                assert!(
                    count.iter().all(|&x| x == 0),
                    "{isa:?}: a cell outside the interior swept"
                );
            }
        }
        let mut l = lattice(21);
        let holes: Vec<CellChange> = (0..60)
            .map(|i| CellChange::Cover {
                cell: [(7 * i) % 21, (3 * i) % 21, (5 * i + i / 7) % 21],
            })
            .collect::<Vec<_>>();
        let mut seen = std::collections::HashSet::new();
        let holes: Vec<CellChange> = holes
            .into_iter()
            .filter(|h| matches!(h, CellChange::Cover { cell } if seen.insert(*cell)))
            .collect();
        l.move_obstacle_cells(&holes).unwrap();
        // the rows rebuilt alone give the runs of a rebuild of every row
        let (runs, first) = (l.runs.clone(), l.row_first.clone());
        l.rebuild_runs();
        assert_eq!(runs, l.runs);
        assert_eq!(first, l.row_first);
        let uncover: Vec<CellChange> = holes
            .iter()
            .step_by(3)
            .map(|h| match *h {
                CellChange::Cover { cell } => CellChange::Uncover {
                    cell,
                    velocity: [0.0; 3],
                },
                other => other,
            })
            .collect();
        l.move_obstacle_cells(&uncover).unwrap();
        let (runs, first, fluid) = (l.runs.clone(), l.row_first.clone(), l.fluid_cells());
        l.rebuild_runs();
        assert_eq!(runs, l.runs);
        assert_eq!(first, l.row_first);
        assert_eq!(fluid, l.fluid_cells());
        check(&mut l);
        let mut single = Lbm::<D3Q19, f32>::new(l.settings.clone()).unwrap();
        single.move_obstacle_cells(&holes).unwrap();
        check(&mut single);
    }

    #[test]
    fn periodic_images_follow_the_cell() {
        // a corner cell covered: its seven ghost images turn solid, and a link across the
        // periodic corner into it is accepted; uncovered, they are ghosts again
        let mut l = lattice(4);
        l.move_obstacles(&[CellChange::Cover { cell: [0, 0, 0] }], &[])
            .unwrap();
        let g = l.first;
        let hi = [g[0] + 4, g[1] + 4, g[2] + 4];
        let st = l.strides;
        let at =
            |l: &Lbm<D3Q19, f64>, x: usize, y: usize, z: usize| l.tag[x + st[1] * y + st[2] * z];
        assert_eq!(at(&l, hi[0], hi[1], hi[2]), OBSTACLE);
        assert_eq!(at(&l, hi[0], g[1], g[2]), OBSTACLE);
        assert_eq!(at(&l, g[0] - 1, g[1], g[2]), GHOST);
        // from cell (3, 3, 3) along (+1, +1, 0) lies the ghost image of (0, 0, 3), fluid;
        // along (+1, 0, 0) from (3, 0, 0) the image of (0, 0, 0)
        let q = (1..19)
            .find(|&q| D3Q19::C[q] == [1, 0, 0])
            .expect("a +x velocity");
        let link = ObstacleLink {
            cell: [3, 0, 0],
            q,
            fraction: 0.5,
            velocity: [0.0; 3],
        };
        l.set_obstacle_links(&[link]).unwrap();
        let bad = ObstacleLink {
            cell: [2, 0, 0],
            ..link
        };
        assert!(l.set_obstacle_links(&[bad]).is_err());
        l.move_obstacles(
            &[CellChange::Uncover {
                cell: [0, 0, 0],
                velocity: [0.0; 3],
            }],
            &[],
        )
        .unwrap();
        assert_eq!(l.tag[l.cell(0, 0, 0)], FLUID);
        assert_eq!(at(&l, hi[0], hi[1], hi[2]), GHOST);
        assert_eq!(l.fluid_cells(), 64);
    }
}
