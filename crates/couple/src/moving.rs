//! Rigid spheres moving freely through the lattice Boltzmann fluid (D3Q19, lattice units:
//! dx = dt = 1, fluid density 1).
//!
//! - No-slip at the surface by Ladd's (1994, J. Fluid Mech. 271:285) moving bounce-back,
//!   f_qbar(x, t + 1) = f*_q(x) - 6 w_q c_q . u_b, placed where each link crosses the sphere
//!   by the interpolation of Bouzidi, Firdaouss & Lallemand (2001), with u_b = V + Omega x r_b
//!   the surface velocity at the crossing point r_b (relative to the centre).
//! - The force and torque of each link by the Galilean-invariant momentum exchange of Wen,
//!   Zhang, Tu, Wang & Fang (2014), J. Comput. Phys. 266:161:
//!   F = (f*_q + f_qbar) c_q - (f*_q - f_qbar) u_b, T = r_b x F, with the background
//!   2 w_q rho_0 c_q (rho_0 = 1) taken out as for the resting arrays of [`crate::bounce`].
//! - The particles hold no fluid (Aidun, Lu & Ding 1998, J. Fluid Mech. 373:287): a cell
//!   whose centre enters a sphere leaves the fluid and its momentum rho u goes to the
//!   sphere; a cell the sphere leaves is filled with the equilibrium at its neighbours' mean
//!   density and the surface velocity there, and that momentum is taken from the sphere.
//! - Rigid-body motion, explicit: m dV/dt = F + F_ext, I dOmega/dt = T with I = m d^2 / 10,
//!   V by forward Euler and the centre by the trapezoidal rule (as Aidun et al.; measured
//!   stable down to the density ratio 1.16 of ten Cate et al.'s 2002 experiment).
//!
//! Each step: sweep with the links (their bounce-back and momentum exchange in one pass,
//! [`Lbm::step_with_moving_links`]), rigid-body update, new geometry. The geometry update
//! scans, per sphere, only the thin shells where a cell can change; a cell inside two
//! overlapping spheres stays solid and stays with the sphere that held it (the lower index
//! when both cover it at once). The links are kept between updates: only those at cells
//! whose owner changed are dropped or found anew.

use crate::ibm::{cross, rigid_velocity};
use granflow_core::{Error, Result};
use granflow_fluid::lbm::kernel::Isa;
use granflow_fluid::lbm::lattice::{D3Q19, Lattice};
use granflow_fluid::lbm::moving::{CellChange, LINK_BLOCK, LinkBlock, MovingLinks};
use granflow_fluid::lbm::{Lbm, LbmBoundary, LbmSettings};
use rayon::prelude::*;
use std::collections::HashMap;

/// No owner: a fluid cell.
const NONE: u32 = u32::MAX;

/// Spheres that move through a D3Q19 lattice.
pub struct MovingSpheres {
    pub lbm: Lbm<D3Q19, f64>,
    n: [usize; 3],
    periodic: [bool; 3],
    /// centres, lattice units (cell (i, j, k) spans [i, i + 1) along x); wrapped into the
    /// box along periodic axes
    pub centre: Vec<[f64; 3]>,
    /// velocity of the centre, lattice units
    pub velocity: Vec<[f64; 3]>,
    /// angular velocity, 1 / lattice time
    pub omega: Vec<[f64; 3]>,
    /// radius on the lattice (the input radius of the calibration), cells
    pub radius: Vec<f64>,
    /// the centres the current geometry was built for
    placed: Vec<[f64; 3]>,
    /// no geometry yet: the first update scans every sphere's whole box
    fresh: bool,
    /// which sphere owns each interior cell, i + nx (j + ny k)
    owner: Vec<u32>,
    /// per sphere, its obstacle links in the order the lattice holds them
    records: Vec<Vec<LinkRecord>>,
    /// per sphere, the cell its links' offsets count from (unwrapped: the centre's cell
    /// when its links were last scanned)
    anchor: Vec<[i64; 3]>,
    /// per sphere, how far (cells, per axis) the centre may move from the anchor before
    /// the links are scanned afresh; below one cell every offset is wrapped instead
    drift_limit: Vec<f64>,
    /// scratch mark per interior cell: its owner changed in this update
    changed: Vec<bool>,
    /// momentum and angular momentum the cell changes of the last update gave each sphere
    transfer: Vec<[f64; 3]>,
    transfer_torque: Vec<[f64; 3]>,
    /// the hydrodynamic force and torque of the last exchange
    pub force: Vec<[f64; 3]>,
    pub torque: Vec<[f64; 3]>,
    /// fluid cells created and destroyed so far
    pub created: u64,
    pub destroyed: u64,
    /// wall seconds spent in geometry updates, and in the steps outside their sweep (the
    /// fill or unfill, the links cut into slabs, the sums merged, and in place the links'
    /// bounce-back and momentum exchange: [`Lbm::seconds_moving_links`]; between two
    /// lattices those run inside the sweep)
    pub seconds_geometry: f64,
    pub seconds_exchange: f64,
    /// the geometry update's wall seconds by part: finding the cells that change, the
    /// links, the lattice's cells
    pub seconds_parts: [f64; 3],
}

/// The cells of one sphere's box, looked up per axis: for the unwrapped coordinate c in
/// lo - 1 ..= hi + 1 of axis a, the wrapped coordinate and its part of the linear index
/// i + nx (j + ny k) (`usize::MAX` beyond a wall), so that no cell needs a division.
struct BoxMap {
    lo: [isize; 3],
    coord: [Vec<usize>; 3],
    part: [Vec<usize>; 3],
}

impl BoxMap {
    fn new(n: [usize; 3], periodic: [bool; 3], lo: [isize; 3], hi: [isize; 3]) -> BoxMap {
        let stride = [1, n[0], n[0] * n[1]];
        let coord: [Vec<usize>; 3] = std::array::from_fn(|a| {
            (lo[a] - 1..=hi[a] + 1)
                .map(|c| {
                    let m = n[a] as isize;
                    if periodic[a] {
                        c.rem_euclid(m) as usize
                    } else if (0..m).contains(&c) {
                        c as usize
                    } else {
                        usize::MAX
                    }
                })
                .collect()
        });
        let part = std::array::from_fn(|a| {
            coord[a]
                .iter()
                .map(|&w| if w == usize::MAX { w } else { w * stride[a] })
                .collect()
        });
        BoxMap { lo, coord, part }
    }

    /// Linear index of the unwrapped cell `c` (within one cell of the box), `None` beyond a
    /// wall.
    #[inline]
    fn index(&self, c: [isize; 3]) -> Option<usize> {
        let mut i = 0;
        for ((part, &x), &lo) in self.part.iter().zip(&c).zip(&self.lo) {
            let v = part[(x - lo + 1) as usize];
            if v == usize::MAX {
                return None;
            }
            i += v;
        }
        Some(i)
    }

    #[inline]
    fn coords(&self, c: [isize; 3]) -> [usize; 3] {
        std::array::from_fn(|a| self.coord[a][(c[a] - self.lo[a] + 1) as usize])
    }
}

/// The integer cells of the box around a sphere at `x` of radius `r` with `margin` cells to
/// spare, unwrapped (lo, hi inclusive).
fn bounds(x: [f64; 3], r: f64, margin: f64) -> ([isize; 3], [isize; 3]) {
    (
        std::array::from_fn(|a| (x[a] - r - margin).floor() as isize),
        std::array::from_fn(|a| (x[a] + r + margin).ceil() as isize),
    )
}

/// Calls `f(unwrapped cell, offset d of the cell centre from x)` for every cell with
/// `r_in2 <= |d|^2 < r_out2`, in order of k, j, i (each row's range from the circle it cuts,
/// widened by a cell and then tested exactly).
fn for_shell(x: [f64; 3], r_in2: f64, r_out2: f64, mut f: impl FnMut([isize; 3], [f64; 3])) {
    let r_out = r_out2.sqrt();
    let span = |a: usize, half: f64| {
        (
            (x[a] - 0.5 - half).floor() as isize - 1,
            (x[a] - 0.5 + half).ceil() as isize + 1,
        )
    };
    let (k0, k1) = span(2, r_out);
    for k in k0..=k1 {
        let dz = k as f64 + 0.5 - x[2];
        let ez = dz * dz;
        if ez >= r_out2 {
            continue;
        }
        let (j0, j1) = span(1, (r_out2 - ez).sqrt());
        for j in j0..=j1 {
            let dy = j as f64 + 0.5 - x[1];
            let e = ez + dy * dy;
            if e >= r_out2 {
                continue;
            }
            let (i0, i1) = span(0, (r_out2 - e).sqrt());
            // the hole of the inner sphere in this row
            let (h0, h1) = if e < r_in2 {
                let hw = (r_in2 - e).sqrt();
                (
                    (x[0] - 0.5 - hw).ceil() as isize + 1,
                    (x[0] - 0.5 + hw).floor() as isize - 1,
                )
            } else {
                (1, 0)
            };
            let mut visit = |i: isize| {
                let dx = i as f64 + 0.5 - x[0];
                let dd = e + dx * dx;
                if dd >= r_in2 && dd < r_out2 {
                    f([i, j, k], [dx, dy, dz]);
                }
            };
            if h0 <= h1 {
                (i0..h0).for_each(&mut visit);
                (h1 + 1..=i1).for_each(&mut visit);
            } else {
                (i0..=i1).for_each(&mut visit);
            }
        }
    }
}

/// The nearest periodic image of an offset on a lattice of `n` cells.
fn nearest_image(mut d: [f64; 3], n: [usize; 3], periodic: [bool; 3]) -> [f64; 3] {
    for (a, x) in d.iter_mut().enumerate() {
        if periodic[a] {
            let l = n[a] as f64;
            *x -= l * (*x / l).round();
        }
    }
    d
}

/// One obstacle link of a sphere, as kept between geometry updates: its fluid cell, the
/// cell it points into, and the fluid cell's offset from the sphere's anchor, from which
/// the crossing point and the surface velocity follow for any later centre.
#[derive(Debug, Clone, Copy)]
struct LinkRecord {
    /// interior indices i + nx (j + ny k) of the fluid cell and of the solid cell
    fluid: u32,
    solid: u32,
    /// padded lattice index of the fluid cell
    padded: u32,
    /// the unwrapped fluid cell less the sphere's anchor, cells
    offset: [i16; 3],
    /// the velocity index from the fluid cell into the sphere
    q: u8,
}

impl LinkRecord {
    /// The order a sphere's links are kept in: by the lattice index of the fluid cell, then
    /// by direction (the lattice handles them slab by slab, [`MovingLinks`]).
    #[inline(always)]
    fn order(&self) -> u64 {
        ((self.padded as u64) << 8) | self.q as u64
    }
}

/// Merges the links `new` (any order) into `list` (in [`LinkRecord::order`]), from the
/// back: the links before the first new one stay where they are.
fn merge_sorted(list: &mut Vec<LinkRecord>, mut new: Vec<LinkRecord>) {
    let Some(&first) = new.first() else {
        return;
    };
    new.sort_unstable_by_key(LinkRecord::order);
    let (mut i, mut j) = (list.len(), new.len());
    list.resize(i + j, first);
    while j > 0 {
        let k = i + j - 1;
        if i > 0 && list[i - 1].order() > new[j - 1].order() {
            list[k] = list[i - 1];
            i -= 1;
        } else {
            list[k] = new[j - 1];
            j -= 1;
        }
    }
}

/// A sphere's state as its links see it.
struct LinkFrame {
    /// anchor less centre (nearest image)
    shift: [f64; 3],
    r2: f64,
    velocity: [f64; 3],
    omega: [f64; 3],
    /// the lattice, where the box is too small for offsets to stay clear of the images
    wrap: Option<([usize; 3], [bool; 3])>,
}

impl LinkFrame {
    /// The centre of the link's fluid cell relative to the sphere's centre.
    #[inline(always)]
    fn offset(&self, rec: &LinkRecord) -> [f64; 3] {
        let d = std::array::from_fn(|a| rec.offset[a] as f64 + 0.5 + self.shift[a]);
        match self.wrap {
            Some((n, periodic)) => nearest_image(d, n, periodic),
            None => d,
        }
    }

    /// Where the link crosses the sphere: the fraction t of c_q from the fluid cell's centre,
    /// the smaller root of |d + t c_q| = r, kept in [1e-6, 1].
    #[cfg(test)]
    fn fraction(&self, rec: &LinkRecord) -> f64 {
        self.crossing(self.offset(rec), direction(rec.q))
    }

    /// [`LinkFrame::fraction`] of the link from `d` (the fluid cell's centre relative to
    /// the sphere's) along `c`.
    #[inline(always)]
    fn crossing(&self, d: [f64; 3], c: [f64; 3]) -> f64 {
        // |c_q|^2 is 1 or 2: the division by it is exact as a product, by 1.5 - cc / 2
        // (exactly 1 or 1/2; no branch on the link's direction)
        let cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
        let inv_cc = 1.5 - 0.5 * cc;
        let dc = d[0] * c[0] + d[1] * c[1] + d[2] * c[2];
        let disc = (dc * dc - cc * (norm2(d) - self.r2)).max(0.0);
        ((-dc - disc.sqrt()) * inv_cc).clamp(1e-6, 1.0)
    }

    /// The crossing point d + t c_q of the link at fraction `t`, relative to the centre.
    #[cfg(test)]
    fn point(&self, rec: &LinkRecord, t: f64) -> [f64; 3] {
        let d = self.offset(rec);
        let c = direction(rec.q);
        std::array::from_fn(|a| d[a] + t * c[a])
    }

    /// The surface velocity V + Omega x r at `r` from the centre.
    #[inline(always)]
    fn surface_velocity(&self, r: [f64; 3]) -> [f64; 3] {
        rigid_velocity(self.velocity, self.omega, r)
    }

    /// Crossing fractions, points (the levers) and surface velocities of a whole block of
    /// links from `d` along `c` (one array per component; entries past the block's length
    /// hold finite leftovers that nothing reads): the arithmetic of [`LinkFrame::fraction`],
    /// [`LinkFrame::point`] and [`LinkFrame::surface_velocity`], one link per lane.
    #[inline(always)]
    fn crossings(
        &self,
        d: &[[f64; LINK_BLOCK]; 3],
        c: &[[f64; LINK_BLOCK]; 3],
        block: &mut LinkBlock,
    ) {
        for k in 0..LINK_BLOCK {
            let dk = [d[0][k], d[1][k], d[2][k]];
            let ck = [c[0][k], c[1][k], c[2][k]];
            let t = self.crossing(dk, ck);
            let rb: [f64; 3] = std::array::from_fn(|a| dk[a] + t * ck[a]);
            let u = self.surface_velocity(rb);
            block.fraction[k] = t;
            for a in 0..3 {
                block.lever[a][k] = rb[a];
                block.velocity[a][k] = u[a];
            }
        }
    }

    /// [`LinkFrame::crossings`] compiled for AVX2 (the same operations per lane, the same
    /// bits).
    ///
    /// # Safety
    /// The CPU must have AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn crossings_avx2(
        &self,
        d: &[[f64; LINK_BLOCK]; 3],
        c: &[[f64; LINK_BLOCK]; 3],
        block: &mut LinkBlock,
    ) {
        self.crossings(d, c, block)
    }
}

/// c_q of D3Q19 as reals.
#[inline(always)]
fn direction(q: u8) -> [f64; 3] {
    let c = D3Q19::C[q as usize];
    [c[0] as f64, c[1] as f64, c[2] as f64]
}

/// The spheres' links as the lattice's moving links: one group per sphere, each summing the
/// momentum exchange of Wen et al. (2014) into the sphere's force and torque.
struct SphereLinks<'a> {
    records: &'a [Vec<LinkRecord>],
    frames: &'a [LinkFrame],
    /// the block arithmetic as AVX2 code (where the lattice's sweep uses AVX2 or wider)
    avx2: bool,
}

impl MovingLinks for SphereLinks<'_> {
    type Sum = ([f64; 3], [f64; 3]);

    fn groups(&self) -> usize {
        self.records.len()
    }

    fn group_len(&self, g: usize) -> usize {
        self.records[g].len()
    }

    fn cell(&self, g: usize, k: usize) -> usize {
        self.records[g][k].padded as usize
    }

    #[inline(always)]
    fn fill(&self, g: usize, first: usize, block: &mut LinkBlock) {
        let (records, frame) = (&self.records[g][first..first + block.len], &self.frames[g]);
        // gathered per link, then the arithmetic for the whole block at once
        let mut d = [[0.0; LINK_BLOCK]; 3];
        let mut c = [[0.0; LINK_BLOCK]; 3];
        for (k, rec) in records.iter().enumerate() {
            let (dk, ck) = (frame.offset(rec), direction(rec.q));
            for a in 0..3 {
                d[a][k] = dk[a];
                c[a][k] = ck[a];
            }
            block.cell[k] = rec.padded as usize;
            block.q[k] = rec.q;
        }
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set only where the CPU has AVX2
            unsafe { frame.crossings_avx2(&d, &c, block) };
            return;
        }
        frame.crossings(&d, &c, block);
    }

    #[inline(always)]
    fn exchange(&self, block: &LinkBlock, sum: &mut Self::Sum) {
        for k in 0..block.len {
            // F = (f*_q + f_qbar) c_q - (f*_q - f_qbar) u_b, less the background 2 w_q c_q
            let q = block.q[k];
            let c = direction(q);
            let (out, back) = (block.out[k], block.back[k]);
            let m = out + back - 2.0 * D3Q19::W[q as usize];
            let dm = out - back;
            let f: [f64; 3] = std::array::from_fn(|a| m * c[a] - dm * block.velocity[a][k]);
            let t = cross(std::array::from_fn(|a| block.lever[a][k]), f);
            for a in 0..3 {
                sum.0[a] += f[a];
                sum.1[a] += t[a];
            }
        }
    }

    fn merge(&self, sum: &mut Self::Sum, part: Self::Sum) {
        for a in 0..3 {
            sum.0[a] += part.0[a];
            sum.1[a] += part.1[a];
        }
    }
}

fn norm2(d: [f64; 3]) -> f64 {
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// The sphere centres binned on a coarse grid (bins at least one largest diameter plus two
/// cells wide), to find which sphere holds a cell.
struct Bins {
    /// bins per axis and their width, cells
    count: [usize; 3],
    width: [f64; 3],
    members: HashMap<[usize; 3], Vec<u32>>,
}

impl Bins {
    fn new(s: &MovingSpheres) -> Bins {
        let rmax = s.radius.iter().fold(0.0f64, |m, &r| m.max(r));
        let count: [usize; 3] =
            std::array::from_fn(|a| ((s.n[a] as f64 / (2.0 * rmax + 2.0)).floor() as usize).max(1));
        let width: [f64; 3] = std::array::from_fn(|a| s.n[a] as f64 / count[a] as f64);
        let mut members: HashMap<[usize; 3], Vec<u32>> = HashMap::new();
        for (p, x) in s.centre.iter().enumerate() {
            members
                .entry(Bins::bin(count, width, *x))
                .or_default()
                .push(p as u32);
        }
        Bins {
            count,
            width,
            members,
        }
    }

    fn bin(count: [usize; 3], width: [f64; 3], x: [f64; 3]) -> [usize; 3] {
        std::array::from_fn(|a| ((x[a] / width[a]).floor().max(0.0) as usize).min(count[a] - 1))
    }

    /// The lowest-index sphere other than `except` whose radius holds the centre of cell `c`.
    fn containing(&self, s: &MovingSpheres, c: [usize; 3], except: usize) -> Option<usize> {
        let x = [c[0] as f64 + 0.5, c[1] as f64 + 0.5, c[2] as f64 + 0.5];
        let b = Bins::bin(self.count, self.width, x);
        let mut best: Option<usize> = None;
        let range = |a: usize| -> Vec<usize> {
            let m = self.count[a];
            if m < 3 {
                return (0..m).collect();
            }
            let (lo, hi) = (b[a] as isize - 1, b[a] as isize + 1);
            (lo..=hi)
                .filter_map(|v| {
                    if s.periodic[a] {
                        Some(v.rem_euclid(m as isize) as usize)
                    } else {
                        (0..m as isize).contains(&v).then_some(v as usize)
                    }
                })
                .collect()
        };
        for k in range(2) {
            for j in range(1) {
                for i in range(0) {
                    let Some(list) = self.members.get(&[i, j, k]) else {
                        continue;
                    };
                    for &p in list {
                        let p = p as usize;
                        if p == except || best.is_some_and(|b| b < p) {
                            continue;
                        }
                        let d = s.offset(p, c);
                        if norm2(d) < s.radius[p] * s.radius[p] {
                            best = Some(p);
                        }
                    }
                }
            }
        }
        best
    }
}

impl MovingSpheres {
    /// A lattice of `settings` (3-D; periodic faces or resting walls) holding spheres at
    /// `centres` with `radii` (lattice units), moving with `velocities`, not rotating.
    pub fn new(
        settings: LbmSettings,
        centres: &[[f64; 3]],
        radii: &[f64],
        velocities: &[[f64; 3]],
    ) -> Result<MovingSpheres> {
        let n = settings.cells;
        let periodic: [bool; 3] =
            std::array::from_fn(|a| settings.boundaries[a][0] == LbmBoundary::Periodic);
        if centres.len() != radii.len() || centres.len() != velocities.len() {
            return Err(Error::input(
                "particles",
                centres.len(),
                "every sphere needs a centre, a radius and a velocity",
            ));
        }
        for (p, &r) in radii.iter().enumerate() {
            if !(r >= 1.0 && r.is_finite()) {
                return Err(Error::input(
                    "particles.radius",
                    r,
                    format!("sphere {p}: a moving sphere needs a radius of at least one cell"),
                ));
            }
            if (0..3).any(|a| periodic[a] && 2.0 * r + 4.0 > n[a] as f64) {
                return Err(Error::input(
                    "particles.radius",
                    r,
                    format!("sphere {p} does not fit its periodic box of {n:?} cells"),
                ));
            }
        }
        // links keep their cells as 32-bit indices and their offsets as 16-bit integers
        if n.iter().any(|&m| m > 16384) || n.iter().product::<usize>() >= 1 << 31 {
            return Err(Error::input(
                "grid.cells",
                format!("{n:?}"),
                "moving spheres need fewer than 2^31 cells and at most 16384 per axis",
            ));
        }
        let lbm = Lbm::<D3Q19, f64>::new(settings)?;
        let count = centres.len();
        let mut s = MovingSpheres {
            lbm,
            n,
            periodic,
            centre: centres.to_vec(),
            velocity: velocities.to_vec(),
            omega: vec![[0.0; 3]; count],
            radius: radii.to_vec(),
            placed: centres.to_vec(),
            fresh: true,
            owner: vec![NONE; n[0] * n[1] * n[2]],
            records: vec![Vec::new(); count],
            anchor: vec![[0; 3]; count],
            drift_limit: radii
                .iter()
                .map(|&r| {
                    // a link's fluid cell lies within r + 1.75 of the centre; its offset
                    // from an anchor within `limit` of the centre stays inside half the box
                    (0..3)
                        .filter(|&a| periodic[a])
                        .map(|a| 0.5 * n[a] as f64 - r - 2.25)
                        .fold(8.0f64, f64::min)
                })
                .collect(),
            changed: vec![false; n[0] * n[1] * n[2]],
            transfer: vec![[0.0; 3]; count],
            transfer_torque: vec![[0.0; 3]; count],
            force: vec![[0.0; 3]; count],
            torque: vec![[0.0; 3]; count],
            created: 0,
            destroyed: 0,
            seconds_geometry: 0.0,
            seconds_exchange: 0.0,
            seconds_parts: [0.0; 3],
        };
        s.wrap_centres();
        s.placed = s.centre.clone();
        // the first geometry: every covered cell leaves the resting fluid
        s.update_geometry()?;
        s.clear_transfer();
        s.created = 0;
        s.destroyed = 0;
        Ok(s)
    }

    fn wrap_centres(&mut self) {
        for c in &mut self.centre {
            for (a, x) in c.iter_mut().enumerate() {
                if self.periodic[a] {
                    *x = x.rem_euclid(self.n[a] as f64);
                }
            }
        }
    }

    /// The surface velocity of sphere `p` at `r` from its centre.
    fn surface_velocity(&self, p: usize, r: [f64; 3]) -> [f64; 3] {
        rigid_velocity(self.velocity[p], self.omega[p], r)
    }

    /// Fluid cells in the lattice interior.
    pub fn fluid_cells(&self) -> usize {
        self.lbm.fluid_cells()
    }

    /// Obstacle links (fluid-solid links of all spheres).
    pub fn links(&self) -> usize {
        self.records.iter().map(Vec::len).sum()
    }

    /// Rebuilds the solid cells and links for the current centres and velocities, after a
    /// move from the centres of the last update; the momentum of the cells that change goes
    /// into the transfer of the next [`MovingSpheres::exchange`].
    pub fn update_geometry(&mut self) -> Result<()> {
        let t0 = std::time::Instant::now();
        let r = self.rebuild_geometry();
        self.seconds_geometry += t0.elapsed().as_secs_f64();
        r
    }

    fn rebuild_geometry(&mut self) -> Result<()> {
        let t0 = std::time::Instant::now();
        let (n, periodic) = (self.n, self.periodic);
        for (p, c) in self.centre.iter().enumerate() {
            let r = self.radius[p];
            for a in 0..3 {
                if !periodic[a] && (c[a] - r < 1.0 || c[a] + r > n[a] as f64 - 1.0) {
                    return Err(Error::unstable(
                        "a sphere reached a wall of the lattice",
                        format!(
                            "sphere {p} at {c:?} (radius {r} cells) within one cell of a wall of axis {a}"
                        ),
                    ));
                }
                if !c[a].is_finite() {
                    return Err(Error::unstable(
                        "particle position not finite",
                        format!("sphere {p}"),
                    ));
                }
            }
        }
        let owner = &self.owner;
        let count = self.centre.len();
        // how far each sphere moved since the last update: a cell can only change between
        // fluid and solid within that distance of the surface (a full scan after a jump)
        let moved: Vec<f64> = (0..count)
            .map(|p| {
                let d: [f64; 3] = std::array::from_fn(|a| self.centre[p][a] - self.placed[p][a]);
                let m = norm2(self.nearest(d)).sqrt();
                if self.fresh || m >= 1.0 {
                    f64::INFINITY
                } else {
                    m + 1e-9
                }
            })
            .collect();
        // A: cells a sphere owned that its new position no longer covers (only the shell
        // within `moved` of its old surface can hold them)
        let released: Vec<Vec<usize>> = (0..count)
            .into_par_iter()
            .map(|p| {
                let r2 = self.radius[p] * self.radius[p];
                self.shell_cells(p, self.placed[p], 1.0, moved[p], |i, c| {
                    let d: [f64; 3] =
                        std::array::from_fn(|a| c[a] as f64 + 0.5 - self.centre[p][a]);
                    // the unwrapped cell near the old centre: its offset from the new one,
                    // by the nearest image
                    owner[i] == p as u32 && norm2(self.nearest(d)) >= r2
                })
            })
            .collect();
        // B: cells the new positions cover (with the owner they had)
        let covered: Vec<Vec<usize>> = (0..count)
            .into_par_iter()
            .map(|p| {
                self.shell_cells(p, self.centre[p], 0.0, moved[p], |i, _| {
                    owner[i] != p as u32
                })
            })
            .collect();
        let mut changes: Vec<CellChange> = Vec::new();
        // every cell whose owner changed (covered, uncovered, or handed to an overlapping
        // sphere), in a fixed order: the links that start or end there are new
        let mut changed_cells: Vec<usize> = Vec::new();
        let mut change_owner: Vec<u32> = Vec::new();
        let coords = |i: usize| [i % n[0], (i / n[0]) % n[1], i / (n[0] * n[1])];
        for (p, cells) in covered.iter().enumerate() {
            for &i in cells {
                // a cell already another sphere's stays with it (overlap)
                if self.owner[i] == NONE {
                    self.owner[i] = p as u32;
                    changed_cells.push(i);
                    changes.push(CellChange::Cover { cell: coords(i) });
                    change_owner.push(p as u32);
                }
            }
        }
        let bins = Bins::new(self);
        for (p, cells) in released.iter().enumerate() {
            for &i in cells {
                if self.owner[i] != p as u32 {
                    continue;
                }
                let c = coords(i);
                changed_cells.push(i);
                match bins.containing(self, c, p) {
                    // inside an overlapping sphere: it stays solid, that sphere's now
                    Some(other) => self.owner[i] = other as u32,
                    None => {
                        self.owner[i] = NONE;
                        let r = self.offset(p, c);
                        let velocity = self.surface_velocity(p, r);
                        changes.push(CellChange::Uncover { cell: c, velocity });
                        change_owner.push(p as u32);
                    }
                }
            }
        }
        let t1 = std::time::Instant::now();
        self.rebuild_links(&changed_cells, &moved);
        let t2 = std::time::Instant::now();
        let exchanged = self.lbm.move_obstacle_cells(&changes)?;
        let t3 = std::time::Instant::now();
        for (part, (a, b)) in self
            .seconds_parts
            .iter_mut()
            .zip([(t0, t1), (t1, t2), (t2, t3)])
        {
            *part += (b - a).as_secs_f64();
        }
        for ((ch, &p), (rho, u)) in changes.iter().zip(&change_owner).zip(exchanged) {
            let p = p as usize;
            let (cell, sign) = match *ch {
                CellChange::Cover { cell } => {
                    self.destroyed += 1;
                    (cell, 1.0)
                }
                CellChange::Uncover { cell, .. } => {
                    self.created += 1;
                    (cell, -1.0)
                }
            };
            let m: [f64; 3] = std::array::from_fn(|a| sign * rho * u[a]);
            let r = self.offset(p, cell);
            let t = cross(r, m);
            for a in 0..3 {
                self.transfer[p][a] += m[a];
                self.transfer_torque[p][a] += t[a];
            }
        }
        self.placed.clone_from(&self.centre);
        self.fresh = false;
        Ok(())
    }

    /// Brings every sphere's links up to date with the owners after a cell update.
    ///
    /// A link joins a fluid cell f to a cell f + c_q that sphere p owns. Only links that
    /// start or end in a cell whose owner changed can appear or vanish: the others are
    /// kept (their crossing point and surface velocity follow from the new centre when
    /// the lattice gets them), those that vanished are dropped, and the new ones are found
    /// from the changed cells alone. A sphere that jumped (a cell or more), or drifted too
    /// far from the anchor its offsets count from, is scanned afresh instead (in a box too
    /// small for that limit every offset is wrapped to the nearest image, and drift does
    /// not matter).
    fn rebuild_links(&mut self, changed_cells: &[usize], moved: &[f64]) {
        let count = self.centre.len();
        let rescan: Vec<bool> = (0..count)
            .map(|p| {
                let shift = self.anchor_shift(p);
                self.fresh
                    || !moved[p].is_finite()
                    || self.records[p].is_empty()
                    || (self.drift_limit[p] >= 1.0
                        && shift.iter().any(|s| s.abs() > self.drift_limit[p]))
            })
            .collect();
        // the new links of the changed cells, per sphere, in the order of the changes
        let mut added: Vec<Vec<LinkRecord>> = vec![Vec::new(); count];
        let mut mark = std::mem::take(&mut self.changed);
        for &i in changed_cells {
            mark[i] = true;
        }
        for &s in changed_cells {
            let b = self.owner[s];
            for q in 1..D3Q19::Q {
                let c = D3Q19::C[q];
                if b != NONE {
                    // solid now: the links into it from its fluid neighbours s - c_q
                    let back = [-c[0], -c[1], -c[2]];
                    let Some(f) = self.step_cell(s, back) else {
                        continue;
                    };
                    if self.owner[f] == NONE && !rescan[b as usize] {
                        added[b as usize].push(self.record(b as usize, f, s, q));
                    }
                } else {
                    // fluid now: the links from it into its solid neighbours, unless that
                    // neighbour changed too (its own links, found above, include this one)
                    let Some(t) = self.step_cell(s, c) else {
                        continue;
                    };
                    let bt = self.owner[t];
                    if bt != NONE && !mark[t] && !rescan[bt as usize] {
                        added[bt as usize].push(self.record(bt as usize, s, t, q));
                    }
                }
            }
        }
        for &i in changed_cells {
            mark[i] = false;
        }
        self.changed = mark;
        for ((anchor, centre), _) in self
            .anchor
            .iter_mut()
            .zip(&self.centre)
            .zip(&rescan)
            .filter(|(_, r)| **r)
        {
            *anchor = std::array::from_fn(|a| centre[a].floor() as i64);
        }
        let mut records = std::mem::take(&mut self.records);
        let this = &*self;
        records
            .par_iter_mut()
            .zip(added)
            .enumerate()
            .for_each(|(p, (list, new))| {
                if rescan[p] {
                    *list = this.scan_links(p);
                    list.sort_unstable_by_key(LinkRecord::order);
                } else {
                    let owner = &this.owner;
                    list.retain(|r| {
                        owner[r.fluid as usize] == NONE && owner[r.solid as usize] == p as u32
                    });
                    merge_sorted(list, new);
                }
            });
        self.records = records;
    }

    /// What the links of each sphere need of it at the current state.
    fn link_frames(&self) -> Vec<LinkFrame> {
        (0..self.centre.len())
            .map(|p| LinkFrame {
                shift: self.anchor_shift(p),
                r2: self.radius[p] * self.radius[p],
                velocity: self.velocity[p],
                omega: self.omega[p],
                wrap: (self.drift_limit[p] < 1.0).then_some((self.n, self.periodic)),
            })
            .collect()
    }

    /// The links of sphere `p` found by scanning the fluid cells within reach of its
    /// surface, with offsets from the anchor at its centre's cell (cell, then velocity
    /// order).
    fn scan_links(&self, p: usize) -> Vec<LinkRecord> {
        let (n, periodic) = (self.n, self.periodic);
        let owner = &self.owner;
        let r = self.radius[p];
        let r2 = r * r;
        let centre = self.centre[p];
        let anchor: [isize; 3] = std::array::from_fn(|a| centre[a].floor() as isize);
        let (lo, hi) = bounds(centre, r, 2.0);
        let map = BoxMap::new(n, periodic, lo, hi);
        // per velocity c_q (as f64), |c_q|^2 and the step of the linear index
        let steps: [([f64; 3], f64, isize); 19] = std::array::from_fn(|q| {
            let c = D3Q19::C[q];
            let cf = [c[0] as f64, c[1] as f64, c[2] as f64];
            let off =
                c[0] as isize + n[0] as isize * (c[1] as isize + n[1] as isize * c[2] as isize);
            (cf, norm2(cf), off)
        });
        // a fluid cell with a neighbour inside lies within r + sqrt(2) of the centre,
        // and a cell within r - sqrt(2) has all its neighbours inside (solid)
        let reach2 = (r + 1.75) * (r + 1.75);
        // about 64 r^2 links per sphere (measured at r = 4 to 6)
        let mut links = Vec::with_capacity((70.0 * r2) as usize + 64);
        // a box clear of the lattice edge needs no wrapping for its neighbours
        let inside = (0..3).all(|a| lo[a] >= 1 && hi[a] + 1 < n[a] as isize);
        for_shell(centre, r2, reach2, |c, d| {
            let dd = norm2(d);
            let Some(i) = map.index(c) else {
                return;
            };
            if owner[i] != NONE {
                return;
            }
            let w = map.coords(c);
            let padded = self.lbm.cell(w[0], w[1], w[2]) as u32;
            let offset: [i16; 3] = std::array::from_fn(|a| (c[a] - anchor[a]) as i16);
            for (q, &(cf, cc, off)) in steps.iter().enumerate().skip(1) {
                let dc = d[0] * cf[0] + d[1] * cf[1] + d[2] * cf[2];
                // the neighbour's centre d + c inside the sphere?
                if dd + 2.0 * dc + cc >= r2 {
                    continue;
                }
                let si = if inside {
                    (i as isize + off) as usize
                } else {
                    let cq = D3Q19::C[q];
                    let s = [
                        c[0] + cq[0] as isize,
                        c[1] + cq[1] as isize,
                        c[2] + cq[2] as isize,
                    ];
                    let Some(si) = map.index(s) else {
                        continue;
                    };
                    si
                };
                if owner[si] != p as u32 {
                    continue;
                }
                links.push(LinkRecord {
                    fluid: i as u32,
                    solid: si as u32,
                    padded,
                    offset,
                    q: q as u8,
                });
            }
        });
        links
    }

    /// The record of a link from fluid cell `f` into cell `s` of sphere `p` along c_q.
    fn record(&self, p: usize, f: usize, s: usize, q: usize) -> LinkRecord {
        let n = self.n;
        let c = [f % n[0], (f / n[0]) % n[1], f / (n[0] * n[1])];
        let d = self.offset(p, c);
        let shift = self.anchor_shift(p);
        LinkRecord {
            fluid: f as u32,
            solid: s as u32,
            padded: self.lbm.cell(c[0], c[1], c[2]) as u32,
            offset: std::array::from_fn(|a| (d[a] - 0.5 - shift[a]).round() as i16),
            q: q as u8,
        }
    }

    /// The interior index of the cell one step `c` from interior cell `i` (wrapped along
    /// periodic axes), `None` beyond a wall.
    fn step_cell(&self, i: usize, c: [i32; 3]) -> Option<usize> {
        let n = self.n;
        let x = [i % n[0], (i / n[0]) % n[1], i / (n[0] * n[1])];
        let mut out = 0;
        let stride = [1, n[0], n[0] * n[1]];
        for a in 0..3 {
            let m = n[a] as i64;
            let mut v = x[a] as i64 + c[a] as i64;
            if self.periodic[a] {
                v = v.rem_euclid(m);
            } else if !(0..m).contains(&v) {
                return None;
            }
            out += v as usize * stride[a];
        }
        Some(out)
    }

    /// Sphere `p`'s anchor less its centre, by the nearest image: the centre of the fluid
    /// cell of a link lies at offset + 1/2 + this from the sphere's centre.
    fn anchor_shift(&self, p: usize) -> [f64; 3] {
        self.nearest(std::array::from_fn(|a| {
            self.anchor[p][a] as f64 - self.centre[p][a]
        }))
    }

    /// The cells (linear indices) of sphere `p`'s radius around `x` that lie within `moved`
    /// of its surface, `r - moved <= |d| < r`, and that `keep(index, unwrapped cell)`
    /// accepts; the box is looked up with `margin` cells to spare.
    fn shell_cells(
        &self,
        p: usize,
        x: [f64; 3],
        margin: f64,
        moved: f64,
        keep: impl Fn(usize, [isize; 3]) -> bool,
    ) -> Vec<usize> {
        let r = self.radius[p];
        let (lo, hi) = bounds(x, r, margin);
        let map = BoxMap::new(self.n, self.periodic, lo, hi);
        let inner = (r - moved).max(0.0).powi(2);
        let mut out = Vec::new();
        for_shell(x, inner, r * r, |c, _| {
            if let Some(i) = map.index(c)
                && keep(i, c)
            {
                out.push(i);
            }
        });
        out
    }

    /// The nearest periodic image of an offset.
    fn nearest(&self, d: [f64; 3]) -> [f64; 3] {
        nearest_image(d, self.n, self.periodic)
    }

    /// Offset of the centre of cell `c` from the centre of sphere `p` (nearest image).
    fn offset(&self, p: usize, c: [usize; 3]) -> [f64; 3] {
        let d: [f64; 3] = std::array::from_fn(|a| c[a] as f64 + 0.5 - self.centre[p][a]);
        self.nearest(d)
    }

    /// One lattice step with the spheres' links, and the hydrodynamic force and torque on
    /// each sphere over it: the momentum exchange of its links (summed in the same pass as
    /// their bounce-back) plus what the geometry update before it gave the sphere through
    /// created and destroyed cells (lattice units), into `force` and `torque`.
    pub fn sweep(&mut self) -> Result<()> {
        let frames = self.link_frames();
        let links = SphereLinks {
            records: &self.records,
            frames: &frames,
            avx2: self.lbm.instruction_set() != Isa::Baseline,
        };
        let before = self.lbm.seconds_moving_links;
        let sums = self.lbm.step_with_moving_links(&links)?;
        self.seconds_exchange += self.lbm.seconds_moving_links - before;
        for (p, (f, t)) in sums.into_iter().enumerate() {
            for a in 0..3 {
                self.force[p][a] = f[a] + self.transfer[p][a];
                self.torque[p][a] = t[a] + self.transfer_torque[p][a];
            }
        }
        self.clear_transfer();
        Ok(())
    }

    /// Forgets the momentum the last geometry update handed over (e.g. after placing
    /// spheres into a fluid that already moves with them).
    pub fn clear_transfer(&mut self) {
        self.transfer.iter_mut().for_each(|t| *t = [0.0; 3]);
        self.transfer_torque.iter_mut().for_each(|t| *t = [0.0; 3]);
    }

    /// One coupled step of free spheres of `mass` (lattice units, fluid density 1) under
    /// the external forces `external` (lattice units): sweep, exchange, rigid-body update,
    /// new geometry.
    pub fn step_free(&mut self, mass: &[f64], external: &[[f64; 3]]) -> Result<()> {
        self.sweep()?;
        for p in 0..self.centre.len() {
            let m = mass[p];
            let d = 2.0 * self.radius[p];
            let inertia = m * d * d / 10.0;
            let v_old = self.velocity[p];
            for a in 0..3 {
                self.velocity[p][a] += (self.force[p][a] + external[p][a]) / m;
                self.omega[p][a] += self.torque[p][a] / inertia;
                self.centre[p][a] += 0.5 * (v_old[a] + self.velocity[p][a]);
            }
            if !self.velocity[p].iter().all(|v| v.is_finite()) {
                return Err(Error::unstable(
                    "particle velocity not finite",
                    format!("sphere {p}, lattice step {}", self.lbm.steps),
                ));
            }
        }
        self.wrap_centres();
        self.update_geometry()
    }

    /// One step of spheres moving with their given velocities (prescribed motion): the
    /// force is measured, the motion is not changed by it.
    pub fn step_prescribed(&mut self) -> Result<()> {
        self.sweep()?;
        for p in 0..self.centre.len() {
            for a in 0..3 {
                self.centre[p][a] += self.velocity[p][a];
            }
        }
        self.wrap_centres();
        self.update_geometry()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use granflow_fluid::lbm::Collision;

    fn periodic(n: usize, tau: f64) -> LbmSettings {
        LbmSettings {
            cells: [n; 3],
            dim: 3,
            tau,
            collision: Collision::Trt { magic: 3.0 / 16.0 },
            force: [0.0; 3],
            boundaries: [[LbmBoundary::Periodic; 2]; 3],
        }
    }

    #[test]
    fn a_sphere_moving_with_the_fluid_feels_no_force() {
        // Galilean invariance: a sphere carried along by a uniform flow at the flow's own
        // velocity disturbs nothing, however many cells it covers and uncovers on the way
        // (here 8 cells along x). The force stays at the level of the lattice's O(Ma^2)
        // errors; the reference scale is the Stokes drag 6 pi nu R |V| of the same slip.
        // Each step's force jumps by V times the change in the number of solid cells (the
        // momentum of the cells covered less that of the cells uncovered), up to 0.9 of
        // that scale here; averaged over the run those jumps cancel. Measured: mean 1.9e-3
        // of the scale; filling uncovered cells at rest instead of at the surface velocity
        // gives 534 x V / 400 steps, 0.16 of it.
        let v = [0.02, -0.01, 0.005];
        let (n, tau, r) = (24, 0.8, 4.3);
        let mut s =
            MovingSpheres::new(periodic(n, tau), &[[12.3, 11.7, 12.1]], &[r], &[v]).unwrap();
        s.lbm.set_equilibrium(&|_| (1.0, v));
        // the cells the sphere covers hold fluid moving at v: the first update handed their
        // momentum to the sphere; start the force record from the moving state
        s.clear_transfer();
        let nu = (tau - 0.5) / 3.0;
        let vv = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let stokes = 6.0 * std::f64::consts::PI * nu * r * vv;
        let mut sum = [0.0f64; 3];
        let steps = 400;
        for _ in 0..steps {
            s.step_prescribed().unwrap();
            let f = s.force[0];
            for a in 0..3 {
                sum[a] += f[a];
            }
        }
        let mean = norm2(sum).sqrt() / steps as f64;
        println!(
            "co-moving sphere: mean |F| {mean:.3e} = {:.2e} of the Stokes drag at the same slip; created {} destroyed {}",
            mean / stokes,
            s.created,
            s.destroyed
        );
        assert!(s.created > 50 && s.destroyed > 50);
        assert!(mean < 5e-3 * stokes, "{mean} vs {stokes}");
    }

    /// Every link of the lattice as (fluid cell, q, fraction, surface velocity), sorted.
    fn link_table(s: &MovingSpheres) -> Vec<(u32, u8, f64, [f64; 3])> {
        let frames = s.link_frames();
        let mut t: Vec<(u32, u8, f64, [f64; 3])> = s
            .records
            .iter()
            .enumerate()
            .flat_map(|(p, list)| {
                let f = &frames[p];
                list.iter().map(move |r| {
                    let t = f.fraction(r);
                    (r.fluid, r.q, t, f.surface_velocity(f.point(r, t)))
                })
            })
            .collect();
        t.sort_by_key(|l| (l.0, l.1));
        t
    }

    fn incremental_matches_a_fresh_build(
        settings: LbmSettings,
        centres: &[[f64; 3]],
        radii: &[f64],
        velocities: &[[f64; 3]],
        steps: usize,
    ) -> (u64, u64) {
        let mut s = MovingSpheres::new(settings.clone(), centres, radii, velocities).unwrap();
        s.omega[0] = [0.0, 0.003, -0.002];
        for _ in 0..steps {
            s.step_prescribed().unwrap();
        }
        let mut fresh = MovingSpheres::new(settings, &s.centre, radii, velocities).unwrap();
        fresh.omega.clone_from(&s.omega);
        assert!(s.owner == fresh.owner, "solid cells differ");
        let (a, b) = (link_table(&s), link_table(&fresh));
        assert_eq!(a.len(), b.len(), "link counts differ");
        for (x, y) in a.iter().zip(&b) {
            assert_eq!((x.0, x.1), (y.0, y.1), "links differ");
            // the same crossing up to round-off (the offsets are taken from different
            // anchors)
            assert!((x.2 - y.2).abs() < 1e-12, "fraction {} vs {}", x.2, y.2);
            assert!((0..3).all(|k| (x.3[k] - y.3[k]).abs() < 1e-14));
        }
        assert_eq!(s.lbm.fluid_cells(), fresh.lbm.fluid_cells());
        (s.created, s.destroyed)
    }

    #[test]
    fn links_kept_between_updates_equal_a_fresh_build() {
        // spheres moving across the periodic faces and beside a wall (z), far enough to
        // re-anchor (more than 8 cells), one of them rotating, never overlapping (where
        // they overlap, a cell's owner depends on the history): after every step only the
        // links at changed cells were rebuilt; the result must be exactly the links and
        // solid cells a scan from scratch finds at the final positions
        let mut settings = periodic(40, 0.8);
        settings.cells = [40, 36, 30];
        settings.boundaries[2] = [LbmBoundary::Wall { velocity: [0.0; 3] }; 2];
        let (created, destroyed) = incremental_matches_a_fresh_build(
            settings,
            &[[3.2, 30.1, 15.3], [20.6, 12.2, 8.9], [30.1, 25.7, 21.4]],
            &[4.3, 5.1, 3.6],
            &[
                [0.024, -0.022, 0.004],
                [0.026, 0.001, 0.002],
                [-0.027, 0.026, 0.0],
            ],
            400,
        );
        assert!(created > 500 && destroyed > 500, "{created} {destroyed}");
        // two spheres in tandem two cells apart, closing in: the front one uncovers cells
        // next to those the back one covers in the same update (12 times in this run)
        incremental_matches_a_fresh_build(
            periodic(32, 0.8),
            &[[8.3, 16.2, 15.9], [18.6, 16.5, 16.1]],
            &[4.0, 4.1],
            &[[0.041, 0.002, 0.0], [0.037, 0.002, 0.0]],
            400,
        );
        // a periodic box barely larger than the sphere: every offset is wrapped
        let (created, _) = incremental_matches_a_fresh_build(
            periodic(14, 0.8),
            &[[7.1, 6.8, 7.4]],
            &[4.5],
            &[[0.021, -0.013, 0.017]],
            300,
        );
        assert!(created > 100, "{created}");
    }

    #[test]
    fn moving_spheres_in_place_give_the_bits_of_two_lattices() {
        // the in-place (AA) step with moving links defers the streamed step's unfill until
        // the geometry has moved, and changes cells in state S. Free spheres falling across
        // the periodic faces (x, y) in a box with walls (z), and spheres moved along the
        // walls as close as they may come, must
        // give exactly the positions, velocities, spins, forces and fluid of the step
        // between two lattices, after an odd count of steps (state S) and an even one
        // (state C)
        let mut settings = periodic(30, 0.7);
        settings.cells = [30, 26, 24];
        settings.boundaries[2] = [LbmBoundary::Wall { velocity: [0.0; 3] }; 2];
        let run = |in_place: bool, free: bool, steps: usize| {
            let (centres, radii, velocities) = if free {
                (
                    vec![[1.4, 24.9, 6.5], [15.2, 12.1, 16.0], [24.3, 5.7, 11.2]],
                    vec![3.2, 4.1, 2.9],
                    vec![
                        [-0.02, 0.015, -0.01],
                        [0.01, 0.0, 0.012],
                        [0.025, -0.02, 0.0],
                    ],
                )
            } else {
                // surfaces 1.2 and 1.1 cells from the walls (the closest a sphere may come)
                (
                    vec![[2.1, 3.3, 4.7], [17.5, 20.2, 19.4]],
                    vec![3.5, 3.5],
                    vec![[-0.031, 0.017, 0.0], [0.023, 0.029, 0.0]],
                )
            };
            let mut s =
                MovingSpheres::new(settings.clone(), &centres, &radii, &velocities).unwrap();
            s.lbm.set_in_place(in_place);
            s.omega[1] = [0.0, 0.003, -0.002];
            let mass = [8.0 * 137.0, 8.0 * 290.0, 8.0 * 102.0];
            let gravity = [[0.0, 0.0, -0.04], [0.01, 0.0, 0.03], [0.0, -0.02, -0.02]];
            for _ in 0..steps {
                if free {
                    s.step_free(&mass, &gravity).unwrap();
                } else {
                    s.step_prescribed().unwrap();
                }
            }
            assert_eq!(s.lbm.pattern(), if in_place { "aa" } else { "two-lattice" });
            let (rho, u) = s.lbm.fields();
            let bits =
                |v: &[[f64; 3]]| -> Vec<u64> { v.iter().flatten().map(|x| x.to_bits()).collect() };
            let mut all = bits(&s.centre);
            all.extend(bits(&s.velocity));
            all.extend(bits(&s.omega));
            all.extend(bits(&s.force));
            all.extend(rho.iter().map(|x| x.to_bits()));
            all.extend(bits(&u));
            (all, s.created, s.destroyed)
        };
        for free in [true, false] {
            for steps in [121, 160] {
                let (a, b) = (run(false, free, steps), run(true, free, steps));
                assert!(a.1 > 50 && a.2 > 50, "created {} destroyed {}", a.1, a.2);
                assert_eq!((a.1, a.2), (b.1, b.2));
                assert!(
                    a.0 == b.0,
                    "in place differs from two lattices after {steps} steps (free: {free})"
                );
            }
        }
    }

    #[test]
    fn moving_spheres_do_not_depend_on_the_thread_count() {
        // two free spheres falling through a periodic box, one of them rotating: the same
        // bits on one thread and on two (per-sphere work runs in parallel, and is applied
        // in sphere order)
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut s = MovingSpheres::new(
                    periodic(20, 0.7),
                    &[[5.2, 6.1, 7.3], [14.6, 13.2, 12.9]],
                    &[3.2, 2.7],
                    &[[0.0; 3], [0.001, 0.0, 0.0]],
                )
                .unwrap();
                s.omega[0] = [0.0, 0.002, 0.0];
                let mass = [8.0 * 137.0, 8.0 * 82.0];
                for _ in 0..150 {
                    s.step_free(&mass, &[[0.0, 0.0, -0.05], [0.0, 0.0, -0.03]])
                        .unwrap();
                }
                (
                    s.centre.clone(),
                    s.velocity.clone(),
                    s.omega.clone(),
                    s.created,
                )
            })
        };
        let (a, b) = (run(1), run(2));
        assert!(a.3 > 0, "no cell was uncovered");
        let bits =
            |v: &Vec<[f64; 3]>| -> Vec<u64> { v.iter().flatten().map(|x| x.to_bits()).collect() };
        assert_eq!(bits(&a.0), bits(&b.0));
        assert_eq!(bits(&a.1), bits(&b.1));
        assert_eq!(bits(&a.2), bits(&b.2));
    }
}
