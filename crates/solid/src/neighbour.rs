//! Neighbour search: linked cells build a Verlet list with a skin (Allen & Tildesley,
//! Computer Simulation of Liquids, 2nd ed., sec. 5.3).
//!
//! The list is a half list in compressed-row form: particle i stores the j > i whose centre
//! distance is below cut_ij + skin, where cut_ij = R_i + R_j + the reach of the long-range
//! forces. Each entry carries the contact history (tangential spring, touching flag), carried
//! over at every rebuild by merging the sorted old and new rows. The list is rebuilt when any
//! particle has moved more than skin/2 since the last build, so no pair within reach is ever
//! missed. Building is O(N) and parallel over fixed chunks of particles: the result does not
//! depend on the thread count.

use crate::long_range::LongRange;
use granflow_core::{Domain, Vec3};
use rayon::prelude::*;

/// Particles handled by one task when building; fixed so that the build is deterministic.
const BUILD_CHUNK: usize = 2048;

/// Uniform grid of cells at least as wide as the largest interaction range.
#[derive(Debug, Clone, Default)]
pub struct CellGrid {
    pub lo: Vec3,
    pub cell: Vec3,
    pub dims: [usize; 3],
    /// start of each cell's particles in `particles` (len = cells + 1)
    pub start: Vec<u32>,
    pub particles: Vec<u32>,
}

impl CellGrid {
    #[inline(always)]
    fn coord(&self, p: Vec3, k: usize) -> usize {
        let c = ((p[k] - self.lo[k]) / self.cell[k]).floor();
        if c <= 0.0 {
            0
        } else {
            (c as usize).min(self.dims[k] - 1)
        }
    }

    #[inline(always)]
    fn index(&self, c: [usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    /// Bins positions into cells of at least `min_cell` (m) edge, with a counting sort.
    fn rebuild(&mut self, domain: &Domain, positions: &[Vec3], min_cell: f64) {
        // Non-periodic axes get a margin so that particles slightly outside (walls moving,
        // overlap) are still binned; they are clamped into the edge cells anyway.
        let mut lo = domain.lo;
        let mut hi = domain.hi;
        for k in 0..3 {
            if !domain.periodic[k] {
                lo[k] -= min_cell;
                hi[k] += min_cell;
            }
        }
        // no more than about 8 cells per particle: sparse systems get wider cells
        let volume = (0..3).map(|k| hi[k] - lo[k]).product::<f64>();
        let max_cells = (8 * positions.len()).max(1000) as f64;
        let min_cell = min_cell.max((volume / max_cells).cbrt());
        for k in 0..3 {
            let len = hi[k] - lo[k];
            let n = ((len / min_cell).floor() as usize).clamp(1, 1 << 10);
            self.dims[k] = n;
            self.cell[k] = len / n as f64;
        }
        self.lo = lo;
        let ncell = self.dims.iter().product::<usize>();
        self.start.clear();
        self.start.resize(ncell + 1, 0);
        let cell_of: Vec<u32> = positions
            .par_iter()
            .with_min_len(BUILD_CHUNK)
            .map(|&p| self.index([self.coord(p, 0), self.coord(p, 1), self.coord(p, 2)]) as u32)
            .collect();
        for &c in &cell_of {
            self.start[c as usize + 1] += 1;
        }
        for c in 0..ncell {
            self.start[c + 1] += self.start[c];
        }
        let mut fill = self.start.clone();
        self.particles.clear();
        self.particles.resize(positions.len(), 0);
        for (i, &c) in cell_of.iter().enumerate() {
            let slot = &mut fill[c as usize];
            self.particles[*slot as usize] = i as u32;
            *slot += 1;
        }
    }

    /// The distinct cells around cell `c` (27, fewer on small periodic grids or at edges).
    fn stencil(&self, domain: &Domain, c: [usize; 3], out: &mut Vec<usize>) {
        out.clear();
        for dz in -1i64..=1 {
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let mut n = [0usize; 3];
                    let mut ok = true;
                    for (k, d) in [dx, dy, dz].into_iter().enumerate() {
                        let dim = self.dims[k] as i64;
                        let mut v = c[k] as i64 + d;
                        if v < 0 || v >= dim {
                            if domain.periodic[k] {
                                v = v.rem_euclid(dim);
                            } else {
                                ok = false;
                            }
                        }
                        n[k] = v as usize;
                    }
                    if ok {
                        let idx = self.index(n);
                        if !out.contains(&idx) {
                            out.push(idx);
                        }
                    }
                }
            }
        }
    }
}

/// The Verlet list with per-pair contact history.
#[derive(Debug, Clone, Default)]
pub struct NeighbourList {
    /// m
    pub skin: f64,
    /// row starts, len = N + 1
    pub offsets: Vec<u32>,
    /// j of each entry (j > i), ascending within a row
    pub neighbours: Vec<u32>,
    /// i of each entry (the row it belongs to)
    pub owner: Vec<u32>,
    /// tangential spring of each entry, m
    pub shear: Vec<Vec3>,
    /// whether the pair was in contact after the last force evaluation
    pub touching: Vec<bool>,
    /// positions at the last build, m
    pub reference: Vec<Vec3>,
    pub grid: CellGrid,
    /// number of builds so far
    pub builds: u64,
    /// particles at the last build: every neighbour index is below it
    pub slots: usize,
}

impl NeighbourList {
    pub fn new(skin: f64) -> Self {
        NeighbourList {
            skin,
            ..Default::default()
        }
    }

    pub fn len(&self) -> usize {
        self.neighbours.len()
    }

    pub fn is_empty(&self) -> bool {
        self.neighbours.is_empty()
    }

    /// The row of particle i: (first entry, neighbour indices).
    #[inline(always)]
    pub fn row(&self, i: usize) -> std::ops::Range<usize> {
        self.offsets[i] as usize..self.offsets[i + 1] as usize
    }

    /// The row of each entry from the row starts.
    fn fill_owners(&mut self) {
        self.owner.clear();
        self.owner.reserve(self.neighbours.len());
        for (i, w) in self.offsets.windows(2).enumerate() {
            self.owner
                .extend(std::iter::repeat_n(i as u32, (w[1] - w[0]) as usize));
        }
    }

    /// After `offsets`, `neighbours`, `shear` and `touching` were set from outside (a
    /// checkpoint) for `particles` particles: checks that they form a half list of those
    /// particles (rows ascending, every j a slot above its row) and derives what the list
    /// keeps besides; false if they do not.
    pub fn rows_restored(&mut self, particles: usize) -> bool {
        let n = self.neighbours.len();
        let rows_ok = self.offsets.len() == particles + 1
            && self.offsets.first() == Some(&0)
            && self.offsets.last().map(|&o| o as usize) == Some(n)
            && self.offsets.windows(2).all(|w| w[0] <= w[1])
            && self.shear.len() == n
            && self.touching.len() == n;
        if !rows_ok {
            return false;
        }
        for i in 0..particles {
            if self.neighbours[self.row(i)]
                .iter()
                .any(|&j| j as usize <= i || j as usize >= particles)
            {
                return false;
            }
        }
        self.fill_owners();
        self.slots = particles;
        true
    }

    /// Largest cell edge needed for these radii, m.
    pub fn interaction_range(radius: &[f64], charge: &[f64], long_range: &LongRange) -> f64 {
        let rmax = radius.iter().copied().fold(0.0, f64::max);
        let mut range = 2.0 * rmax + long_range.reach(2.0 * rmax);
        if let Some(c) = long_range.coulomb
            && charge.iter().any(|&q| q != 0.0)
        {
            range = range.max(c.cutoff);
        }
        range
    }

    /// Rebuilds the list for the current positions and carries the contact history over.
    pub fn build(
        &mut self,
        domain: &Domain,
        positions: &[Vec3],
        radius: &[f64],
        charge: &[f64],
        long_range: &LongRange,
    ) {
        let n = positions.len();
        let range = Self::interaction_range(radius, charge, long_range) + self.skin;
        self.grid.rebuild(domain, positions, range);
        let grid = &self.grid;
        let skin = self.skin;
        let vdw_reach = long_range.van_der_waals.map_or(0.0, |v| v.cutoff);
        let coulomb_cut = long_range.coulomb.map(|c| c.cutoff);

        // Each chunk lists its rows; chunks are concatenated in order.
        let chunks: Vec<(Vec<u32>, Vec<u32>)> = (0..n.div_ceil(BUILD_CHUNK))
            .into_par_iter()
            .map(|chunk| {
                let lo = chunk * BUILD_CHUNK;
                let hi = (lo + BUILD_CHUNK).min(n);
                let mut counts = Vec::with_capacity(hi - lo);
                let mut list = Vec::with_capacity((hi - lo) * 8);
                let mut stencil = Vec::with_capacity(27);
                for i in lo..hi {
                    let p = positions[i];
                    let c = [grid.coord(p, 0), grid.coord(p, 1), grid.coord(p, 2)];
                    grid.stencil(domain, c, &mut stencil);
                    let row_start = list.len();
                    for &cell in &stencil {
                        let a = grid.start[cell] as usize;
                        let b = grid.start[cell + 1] as usize;
                        for &j in &grid.particles[a..b] {
                            let j = j as usize;
                            if j <= i {
                                continue;
                            }
                            let rsum = radius[i] + radius[j];
                            let mut cut = rsum + vdw_reach;
                            if let Some(rc) = coulomb_cut
                                && charge[i] != 0.0
                                && charge[j] != 0.0
                            {
                                cut = cut.max(rc);
                            }
                            cut += skin;
                            if domain.separation(p, positions[j]).length_squared() < cut * cut {
                                list.push(j as u32);
                            }
                        }
                    }
                    list[row_start..].sort_unstable();
                    counts.push((list.len() - row_start) as u32);
                }
                (counts, list)
            })
            .collect();

        let total: usize = chunks.iter().map(|c| c.1.len()).sum();
        let mut offsets = Vec::with_capacity(n + 1);
        let mut neighbours = Vec::with_capacity(total);
        offsets.push(0u32);
        for (counts, list) in &chunks {
            for &c in counts {
                offsets.push(offsets.last().unwrap() + c);
            }
            neighbours.extend_from_slice(list);
        }

        // Carry the history of pairs present in both lists.
        let mut shear = vec![Vec3::ZERO; total];
        let mut touching = vec![false; total];
        if self.offsets.len() == n + 1 {
            let old = &*self;
            let row_chunks = split_rows(&offsets, &mut shear, &mut touching, BUILD_CHUNK);
            row_chunks
                .into_par_iter()
                .for_each(|(lo, hi, sh, to, base)| {
                    for i in lo..hi {
                        let new_row = offsets[i] as usize..offsets[i + 1] as usize;
                        let old_row = old.row(i);
                        let mut k = old_row.start;
                        for e in new_row {
                            let j = neighbours[e];
                            while k < old_row.end && old.neighbours[k] < j {
                                k += 1;
                            }
                            if k < old_row.end && old.neighbours[k] == j {
                                sh[e - base] = old.shear[k];
                                to[e - base] = old.touching[k];
                            }
                        }
                    }
                });
        }
        self.offsets = offsets;
        self.neighbours = neighbours;
        self.fill_owners();
        self.shear = shear;
        self.touching = touching;
        self.reference.clear();
        self.reference.extend_from_slice(positions);
        self.builds += 1;
        self.slots = n;
    }
}

/// A row-aligned piece of the per-entry arrays: first row, end row, the two pieces, first entry.
pub(crate) type RowPiece<'a, A, B> = (usize, usize, &'a mut [A], &'a mut [B], usize);

/// Splits per-entry arrays into row-aligned pieces of `rows` particles.
pub(crate) fn split_rows<'a, A, B>(
    offsets: &[u32],
    mut a: &'a mut [A],
    mut b: &'a mut [B],
    rows: usize,
) -> Vec<RowPiece<'a, A, B>> {
    let n = offsets.len() - 1;
    let mut out = Vec::with_capacity(n.div_ceil(rows.max(1)));
    let mut lo = 0;
    while lo < n {
        let hi = (lo + rows).min(n);
        let len = (offsets[hi] - offsets[lo]) as usize;
        let (ha, ta) = std::mem::take(&mut a).split_at_mut(len);
        let (hb, tb) = std::mem::take(&mut b).split_at_mut(len);
        out.push((lo, hi, ha, hb, offsets[lo] as usize));
        a = ta;
        b = tb;
        lo = hi;
    }
    out
}
