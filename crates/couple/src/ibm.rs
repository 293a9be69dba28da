//! The immersed boundary method of Uhlmann (2005) on the staggered CFD grid, direct forcing
//! as in the lecture (../shared/lecture.md, "Immersed Boundary Method"):
//!
//!   u~_m = sum_ijk D(x_ijk - X_m) u~_ijk                      Euler -> Lagrange
//!   F_m  = C dl^3 rho / dt (w_m - u~_m),  C dl^3 = 4 pi R^2 dl / N = dV_m
//!   f_ijk = sum_m D(x_ijk - X_m) F_m / dl^3                    Lagrange -> Euler
//!   u^_ijk = u~_ijk + dt / rho f_ijk,   then the projection
//!
//! per velocity component on its own staggered faces, with D a product of 1-D discrete delta
//! functions ([`crate::kernel`]); w_m = V + Omega x (X_m - X) the surface velocity of the
//! rigid particle. The force and torque of the fluid on particle a are minus the sums over its
//! markers, F_a = -sum F_m, T_a = -sum (X_m - X_a) x F_m. Optional repeated forcing
//! (Breugem 2012, "multi-direct forcing"): interpolation, force and spreading N_f times per
//! stage, the forces added up, which sharpens the no-slip condition. Markers: N = round(pi/3
//! (12 (R/dl)^2 + 1)) points (Breugem 2012, spacing close to dl) on a Fibonacci spiral (even
//! area per point, Gonzalez 2010), optionally retracted into the sphere by r_d dl.
//!
//! Interpolation reads each component's padded array (its ghosts hold the boundary values;
//! periodic axes wrap instead), spreading writes the faces the solver updates, with the same
//! weights, so the two are exact adjoints: sum_m u~_m . F_m = sum_ijk u~_ijk . f_ijk dl^3.
//!
//! The forcing passes: the markers are kept in the order of the grid cells that hold them,
//! each with six 1-D stencils (face and centre per axis) that serve its three components.
//! Interpolation runs in parallel over markers; spreading in parallel over z-slabs of the
//! grid, each slab taking the markers that reach it in that order, so every face receives
//! its terms in the same order for any number of threads (bit-identical results).

use crate::kernel::{DeltaKernel, floor_index};
use granflow_core::{Error, Result};
use granflow_fluid::cfd::Cfd;
use granflow_fluid::cfd::StageForcing;
use granflow_fluid::cfd::boundary::Boundary;
use granflow_fluid::cfd::layout::Layout;
use granflow_fluid::cfd::momentum::FaceRange;
use granflow_fluid::lbm::kernel::Isa;
use rayon::prelude::*;

/// The CFD settings of a resolved-particle run: forward Euler (one forcing per step, so the
/// IBM force of the step is the step's force), the Stokes equations or central convection,
/// the FFT pressure solve (periodic or walled boxes), `tolerance` on the divergence (1/s).
pub fn resolved_cfd_settings(
    grid: granflow_fluid::Grid,
    boundary: Boundary,
    density: f64,
    viscosity: f64,
    body_acceleration: [f64; 3],
    stokes: bool,
    tolerance: f64,
) -> granflow_fluid::cfd::CfdSettings {
    use granflow_fluid::cfd::{CfdSettings, Convection, TimeScheme};
    use granflow_fluid::poisson::{MultigridOptions, SolverKind};
    CfdSettings {
        grid,
        boundaries: [[boundary; 2]; 3],
        density,
        viscosity,
        bulk_viscosity: 0.0,
        body_acceleration,
        convection: if stokes {
            Convection::Stokes
        } else {
            Convection::Central
        },
        time_scheme: TimeScheme::Euler,
        poisson: SolverKind::Fft,
        multigrid: MultigridOptions::default(),
        divergence_tolerance: tolerance,
        poisson_max_iterations: 200,
    }
}

/// The geometry of a MAC grid that the mapping needs.
#[derive(Debug, Clone, Copy)]
pub struct MacGrid {
    pub lay: Layout,
    /// cell size per axis, m
    pub h: [f64; 3],
    /// low corner of the domain, m
    pub origin: [f64; 3],
    pub periodic: [bool; 3],
    /// the unknown faces of each component
    pub unknown: [FaceRange; 3],
}

impl MacGrid {
    pub fn of(cfd: &Cfd) -> MacGrid {
        let g = cfd.grid();
        MacGrid {
            lay: cfd.lay,
            h: g.spacing,
            origin: g.origin,
            periodic: std::array::from_fn(|a| {
                a < g.dim && cfd.settings.boundaries[a][0] == Boundary::Periodic
            }),
            unknown: std::array::from_fn(|a| {
                if a < g.dim {
                    cfd.unknown_faces(a)
                } else {
                    [[0, 0]; 3]
                }
            }),
        }
    }

    /// Per axis, the stencil of component `a` at `x` (m): first index and weights.
    #[inline]
    fn stencils<K: DeltaKernel>(&self, a: usize, x: [f64; 3]) -> [(isize, [f64; 4]); 3] {
        std::array::from_fn(|b| {
            let shift = if b == a { 0.0 } else { 0.5 };
            K::stencil((x[b] - self.origin[b]) / self.h[b] - shift)
        })
    }

    /// Index along axis `b` of stencil point `i`: wrapped on periodic axes; `None` where
    /// spreading must skip it (outside the unknown faces of component `a`).
    #[inline]
    fn spread_index(&self, a: usize, b: usize, i: isize) -> Option<isize> {
        let n = self.lay.n[b] as isize;
        if self.periodic[b] {
            Some(wrap(i, n))
        } else {
            let r = self.unknown[a][b];
            (i >= r[0] && i < r[1]).then_some(i)
        }
    }

    #[inline]
    fn read_index(&self, b: usize, i: isize) -> isize {
        if self.periodic[b] {
            wrap(i, self.lay.n[b] as isize)
        } else {
            let g = self.lay.g[b] as isize;
            i.clamp(-g, self.lay.n[b] as isize + g - 1)
        }
    }

    /// The stencil of component `a` at `x` (m), with its padded-array offsets per axis.
    #[inline]
    pub fn stencil<K: DeltaKernel>(&self, a: usize, x: [f64; 3]) -> Stencil {
        let st = self.stencils::<K>(a, x);
        let mut out = Stencil {
            points: K::POINTS,
            off: [[0; 4]; 3],
            w: [[0.0; 4]; 3],
            spread: [[0.0; 4]; 3],
        };
        for (b, (first, w)) in st.iter().enumerate() {
            let stride = self.lay.stride[b];
            let g = self.lay.g[b] as isize;
            for (p, &wp) in w.iter().enumerate().take(K::POINTS) {
                let i = first + p as isize;
                out.off[b][p] = (stride as isize * (self.read_index(b, i) + g)) as usize;
                out.w[b][p] = wp;
                out.spread[b][p] = match self.spread_index(a, b, i) {
                    Some(_) => wp,
                    None => 0.0,
                };
            }
        }
        out
    }

    /// Component `a` of the padded field `u` interpolated to `x` (m).
    pub fn interpolate<K: DeltaKernel>(&self, a: usize, u: &[f64], x: [f64; 3]) -> f64 {
        self.stencil::<K>(a, x).interpolate(u)
    }

    /// Adds `value D(x_ijk - x)` to every unknown face of component `a` in reach of `x`.
    pub fn spread<K: DeltaKernel>(&self, a: usize, u: &mut [f64], x: [f64; 3], value: f64) {
        self.stencil::<K>(a, x).spread(u, value)
    }

    /// The stencil points of component `a` at `x` with their weights and positions (m),
    /// unwrapped (for tests of the moment conditions).
    pub fn points<K: DeltaKernel>(&self, a: usize, x: [f64; 3]) -> Vec<(usize, f64, [f64; 3])> {
        let st = self.stencils::<K>(a, x);
        let mut out = Vec::new();
        for pk in 0..K::POINTS {
            for pj in 0..K::POINTS {
                for pi in 0..K::POINTS {
                    let p = [pi, pj, pk];
                    let idx: [isize; 3] = std::array::from_fn(|b| st[b].0 + p[b] as isize);
                    let Some(w) = (0..3).try_fold(1.0, |w, b| {
                        self.spread_index(a, b, idx[b]).map(|_| w * st[b].1[p[b]])
                    }) else {
                        continue;
                    };
                    let wrapped: [isize; 3] =
                        std::array::from_fn(|b| self.spread_index(a, b, idx[b]).unwrap());
                    let pos = std::array::from_fn(|b| {
                        let shift = if b == a { 0.0 } else { 0.5 };
                        self.origin[b] + (idx[b] as f64 + shift) * self.h[b]
                    });
                    out.push((self.lay.at(wrapped[0], wrapped[1], wrapped[2]), w, pos));
                }
            }
        }
        out
    }
}

/// `i` wrapped into [0, n): a stencil reaches at most a few cells past either end.
#[inline]
fn wrap(i: isize, n: isize) -> isize {
    if i < 0 {
        if i + n >= 0 { i + n } else { i.rem_euclid(n) }
    } else if i >= n {
        if i - n < n { i - n } else { i.rem_euclid(n) }
    } else {
        i
    }
}

/// One marker's stencil for one velocity component: per axis the padded-array offsets
/// (stride times padded coordinate, periodic axes wrapped) and weights, and the weights that
/// spreading uses (zero where a point is not an unknown face).
#[derive(Debug, Clone, Copy)]
pub struct Stencil {
    points: usize,
    off: [[usize; 4]; 3],
    w: [[f64; 4]; 3],
    spread: [[f64; 4]; 3],
}

impl Stencil {
    /// sum D u over the stencil
    #[inline]
    pub fn interpolate(&self, u: &[f64]) -> f64 {
        // per x-point i and plane k, the rows j weighted and summed; then the planes; then
        // the x weights: the order in which [`MarkerStencils`] reads rows of adjacent faces
        // as vectors, with short chains of dependent additions
        let p = self.points;
        let mut lane = [0.0; 4];
        for k in 0..p {
            let mut part = [0.0; 4];
            for j in 0..p {
                let wjk = self.w[1][j] * self.w[2][k];
                let base = self.off[1][j] + self.off[2][k];
                for i in 0..p {
                    let term = wjk * u[base + self.off[0][i]];
                    part[i] = if j == 0 { term } else { part[i] + term };
                }
            }
            for i in 0..p {
                lane[i] = if k == 0 { part[i] } else { lane[i] + part[i] };
            }
        }
        let mut sum = self.w[0][0] * lane[0];
        for (wi, li) in self.w[0][1..p].iter().zip(&lane[1..p]) {
            sum += wi * li;
        }
        sum
    }

    /// u += value D on the unknown faces of the stencil
    #[inline]
    pub fn spread(&self, u: &mut [f64], value: f64) {
        let p = self.points;
        for k in 0..p {
            for j in 0..p {
                let wjk = self.spread[1][j] * self.spread[2][k] * value;
                if wjk == 0.0 {
                    continue;
                }
                let base = self.off[1][j] + self.off[2][k];
                for i in 0..p {
                    u[base + self.off[0][i]] += self.spread[0][i] * wjk;
                }
            }
        }
    }
}

/// z-planes per slab of the parallel spreading: each slab is one task (all three components).
const SLAB_PLANES: usize = 8;

/// [`grid_order_into`] with no earlier order.
#[cfg(test)]
fn grid_order(mac: &MacGrid, positions: &[[f64; 3]]) -> Vec<u32> {
    let mut order = Vec::new();
    grid_order_into(mac, positions, &mut Vec::new(), &mut order);
    order
}

/// The markers in the order of the grid cells that hold them (z, then y, then x; periodic
/// axes wrapped, others clamped to the padded grid; ties in marker order), into `order`: a
/// pass over the markers in this order runs through the grid plane by plane, and the
/// markers that reach a z-slab lie close together. Each marker's key (padded cell index,
/// marker index) is made once and the keys sorted in parallel. `order` holds on entry the
/// order of an earlier call for the same markers (or nothing): the keys are made in that
/// order, so that after a small motion they are sorted already or nearly, which an adaptive
/// merge sort takes in about one pass. The keys are unique, so the result depends neither
/// on the order on entry nor on the number of threads. `keys`: a buffer kept between calls.
fn grid_order_into(
    mac: &MacGrid,
    positions: &[[f64; 3]],
    keys: &mut Vec<u64>,
    order: &mut Vec<u32>,
) {
    let lay = &mac.lay;
    let cell = |x: [f64; 3]| -> u64 {
        let mut index = 0u64;
        for b in (0..3).rev() {
            let n = lay.n[b] as i64;
            let g = lay.g[b] as i64;
            let i = floor_index((x[b] - mac.origin[b]) / mac.h[b]);
            let i = if mac.periodic[b] {
                wrap(i, n as isize) as i64
            } else {
                (i as i64).clamp(-g, n + g - 1)
            };
            index = index * (n + 2 * g) as u64 + (i + g) as u64;
        }
        index
    };
    keys.clear();
    if order.len() == positions.len() {
        keys.par_extend(
            order
                .par_iter()
                .with_min_len(1024)
                .map(|&m| cell(positions[m as usize]) << 32 | m as u64),
        );
        if !keys.is_sorted() {
            keys.par_sort();
        }
    } else {
        keys.par_extend(
            positions
                .par_iter()
                .enumerate()
                .with_min_len(1024)
                .map(|(m, &x)| cell(x) << 32 | m as u64),
        );
        keys.par_sort_unstable();
    }
    order.clear();
    order.extend(keys.iter().map(|&k| k as u32));
}

/// The stencils of all markers, in grid order ([`grid_order`]), as 1-D stencils per axis:
/// on each axis a velocity component's faces sit either at the grid lines (the axis of the
/// component, "face") or half a cell off (the other two, "centre"), so six 1-D stencils of P
/// points serve the three components (P = 3: 216 bytes per marker, against 888 for three
/// full [`Stencil`]s, which both passes stream through). Per marker, place r:
/// `off` and `w` hold [axis][face, centre][point] (padded-array offsets, stride times the
/// wrapped padded index, and weights), `unknown` one bit per component, axis and point: the
/// point is an unknown face of that component (spreading adds there, with the same weights).
/// The arithmetic is [`Stencil::interpolate`] and [`Stencil::spread`]'s, term for term.
#[derive(Default)]
struct MarkerStencils {
    points: usize,
    /// the passes run compiled for AVX2 (the CPU has it)
    avx2: bool,
    off: Vec<u32>,
    w: Vec<f64>,
    unknown: Vec<u64>,
    /// per place the z-slabs of [`SLAB_PLANES`] planes that its stencils reach, each once,
    /// in the order of the z-points (face, then centre); `u32::MAX` fills the rest
    reach: Vec<[u32; 8]>,
}

impl MarkerStencils {
    /// The stencils of the markers at `positions` (m), in `order`, in the buffers of
    /// `reuse` (a cache made every step would otherwise map fresh pages every step).
    fn new<K: DeltaKernel>(
        mac: &MacGrid,
        positions: &[[f64; 3]],
        order: &[u32],
        reuse: MarkerStencils,
    ) -> MarkerStencils {
        let p = K::POINTS;
        let per = 6 * p;
        let m = order.len();
        let MarkerStencils {
            mut off,
            mut w,
            mut unknown,
            mut reach,
            ..
        } = reuse;
        // every entry is written below
        off.resize(m * per, 0);
        w.resize(m * per, 0.0);
        unknown.resize(m, 0);
        reach.resize(m, [u32::MAX; 8]);
        let avx2 = Isa::detect() != Isa::Baseline;
        off.par_chunks_mut(per * LANES)
            .zip(w.par_chunks_mut(per * LANES))
            .zip(unknown.par_chunks_mut(LANES))
            .zip(reach.par_chunks_mut(LANES))
            .zip(order.par_chunks(LANES))
            .with_min_len(32)
            .for_each(|((((off, w), unknown), reach), order)| {
                let out = Block {
                    off,
                    w,
                    unknown,
                    reach,
                };
                #[cfg(target_arch = "x86_64")]
                if avx2 {
                    // SAFETY: `avx2` is set only where the CPU has AVX2
                    unsafe { stencil_block_avx2::<K>(mac, positions, order, out) };
                    return;
                }
                stencil_block::<K, false>(mac, positions, order, out);
            });
        MarkerStencils {
            points: p,
            avx2,
            off,
            w,
            unknown,
            reach,
        }
    }

    /// the z-offsets of the planes of component `a`'s stencil at place `r`
    #[cfg(test)]
    fn planes(&self, r: usize, a: usize) -> &[u32] {
        let p = self.points;
        let at = r * 6 * p + (4 + usize::from(a != 2)) * p;
        &self.off[at..at + p]
    }

    /// The three components interpolated at the places `first..first + out.len()`, with
    /// AVX2 where the CPU has it (the same operations in the same order: the same bits).
    fn interpolate_range(&self, first: usize, u: [&[f64]; 3], out: &mut [[f64; 3]]) {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set only where the CPU has AVX2
            return unsafe { self.interpolate_range_avx2(first, u, out) };
        }
        self.interpolate_range_with::<false>(first, u, out)
    }

    /// [`MarkerStencils::interpolate_range`] compiled for AVX2.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn interpolate_range_avx2(&self, first: usize, u: [&[f64]; 3], out: &mut [[f64; 3]]) {
        self.interpolate_range_with::<true>(first, u, out)
    }

    /// `AVX`: the rows are read with AVX2 instructions (only where the caller runs with
    /// AVX2 enabled).
    #[inline(always)]
    fn interpolate_range_with<const AVX: bool>(
        &self,
        first: usize,
        u: [&[f64]; 3],
        out: &mut [[f64; 3]],
    ) {
        #[inline(always)]
        fn each<const P: usize, const AVX: bool>(
            s: &MarkerStencils,
            first: usize,
            u: [&[f64]; 3],
            out: &mut [[f64; 3]],
        ) {
            for (i, o) in out.iter_mut().enumerate() {
                *o = s.interpolate_n::<P, AVX>(first + i, u);
            }
        }
        match self.points {
            2 => each::<2, false>(self, first, u, out),
            3 => each::<3, AVX>(self, first, u, out),
            _ => each::<4, AVX>(self, first, u, out),
        }
    }

    /// Per component, sum D u over its stencil at place `r`, in [`Stencil::interpolate`]'s
    /// order. With `AVX` each row of P <= 4 adjacent faces is read as one vector of four
    /// (the lanes past P are read and not used); a row that wraps on a periodic x axis, or
    /// that would read past the array's end, is read face by face, with the same
    /// operations, as is every row without `AVX`.
    #[inline(always)]
    fn interpolate_n<const P: usize, const AVX: bool>(&self, r: usize, u: [&[f64]; 3]) -> [f64; 3] {
        let off = self.axes::<u32, P>(&self.off, r);
        let w = self.axes::<f64, P>(&self.w, r);
        let mut out = [0.0; 3];
        for (a, (out, ua)) in out.iter_mut().zip(u).enumerate() {
            // the 1-D stencils of component a: face on its own axis, centre on the others
            let v = |b: usize| usize::from(a != b);
            let (ox, oy, oz) = (&off[0][v(0)], &off[1][v(1)], &off[2][v(2)]);
            let (wx, wy, wz) = (&w[0][v(0)], &w[1][v(1)], &w[2][v(2)]);
            let wjk: [[f64; P]; P] =
                std::array::from_fn(|k| std::array::from_fn(|j| wy[j] * wz[k]));
            let mut lane = [0.0; 4];
            #[cfg(target_arch = "x86_64")]
            let vector = AVX && P <= 4 && {
                let adjacent = (1..P).all(|i| ox[i] == ox[0] + i as u32);
                let reach = oy.iter().max().copied().unwrap_or(0) as usize
                    + oz.iter().max().copied().unwrap_or(0) as usize
                    + ox[0] as usize
                    + 4;
                adjacent && reach <= ua.len()
            };
            #[cfg(not(target_arch = "x86_64"))]
            let vector = false;
            if vector {
                #[cfg(target_arch = "x86_64")]
                {
                    let start: [[usize; P]; P] = std::array::from_fn(|k| {
                        std::array::from_fn(|j| (oy[j] + oz[k] + ox[0]) as usize)
                    });
                    // SAFETY: AVX is set only where the caller runs with AVX2, and every
                    // row start + 4 lies within `ua` (`reach`)
                    lane = unsafe { rows_avx2::<P>(ua.as_ptr(), &start, &wjk) };
                }
            } else {
                for k in 0..P {
                    let mut part = [0.0; 4];
                    for j in 0..P {
                        let base = (oy[j] + oz[k]) as usize;
                        for i in 0..P {
                            let term = wjk[k][j] * ua[base + ox[i] as usize];
                            part[i] = if j == 0 { term } else { part[i] + term };
                        }
                    }
                    for i in 0..P {
                        lane[i] = if k == 0 { part[i] } else { lane[i] + part[i] };
                    }
                }
            }
            let mut sum = wx[0] * lane[0];
            for (wi, li) in wx[1..].iter().zip(&lane[1..P]) {
                sum += wi * li;
            }
            *out = sum;
        }
        out
    }

    /// The six 1-D stencils' entries of place `r` in `data` ([axis][face, centre][point]).
    #[inline(always)]
    fn axes<'a, T: Copy, const P: usize>(&self, data: &'a [T], r: usize) -> &'a [[[T; P]; 2]; 3] {
        let d = &data[r * 6 * P..(r + 1) * 6 * P];
        // SAFETY: `d` holds exactly 6 P entries of T, laid out as [[[T; P]; 2]; 3] is
        unsafe { &*(d.as_ptr() as *const [[[T; P]; 2]; 3]) }
    }

    /// Spreads the markers at `places` (in this order) into `slab` (the padded array's
    /// entries from `lo` on, whole z-planes), `value` indexed by place, with AVX2 where the
    /// CPU has it (the same operations in the same order: the same bits).
    fn spread_places(
        &self,
        places: &[u32],
        slab: &mut [&mut [f64]; 3],
        lo: usize,
        value: &[[f64; 3]],
    ) {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set only where the CPU has AVX2
            return unsafe { self.spread_places_avx2(places, slab, lo, value) };
        }
        self.spread_places_with::<false>(places, slab, lo, value)
    }

    /// [`MarkerStencils::spread_places`] compiled for AVX2.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn spread_places_avx2(
        &self,
        places: &[u32],
        slab: &mut [&mut [f64]; 3],
        lo: usize,
        value: &[[f64; 3]],
    ) {
        self.spread_places_with::<true>(places, slab, lo, value)
    }

    /// `AVX`: rows written with AVX2 instructions (only where the caller runs with AVX2
    /// enabled).
    #[inline(always)]
    fn spread_places_with<const AVX: bool>(
        &self,
        places: &[u32],
        slab: &mut [&mut [f64]; 3],
        lo: usize,
        value: &[[f64; 3]],
    ) {
        #[inline(always)]
        fn each<const P: usize, const AVX: bool>(
            s: &MarkerStencils,
            places: &[u32],
            slab: &mut [&mut [f64]; 3],
            lo: usize,
            value: &[[f64; 3]],
        ) {
            for &r in places {
                s.spread_within_n::<P, AVX>(r as usize, slab, lo, value[r as usize]);
            }
        }
        match self.points {
            2 => each::<2, false>(self, places, slab, lo, value),
            3 => each::<3, AVX>(self, places, slab, lo, value),
            _ => each::<4, AVX>(self, places, slab, lo, value),
        }
    }

    #[inline(always)]
    fn spread_within_n<const P: usize, const AVX: bool>(
        &self,
        r: usize,
        slab: &mut [&mut [f64]; 3],
        lo: usize,
        value: [f64; 3],
    ) {
        let off = self.axes::<u32, P>(&self.off, r);
        let w = self.axes::<f64, P>(&self.w, r);
        let unknown = self.unknown[r];
        for (a, ua) in slab.iter_mut().enumerate() {
            let hi = lo + ua.len();
            let v = |b: usize| usize::from(a != b);
            let (ox, oy, oz) = (&off[0][v(0)], &off[1][v(1)], &off[2][v(2)]);
            // the weights where the point is an unknown face of component a, else zero
            // (read in place where every point is one: a copy assembled in pieces and read
            // back whole would stall on store forwarding)
            let all = (1u64 << (3 * P)) - 1;
            let masked: [[f64; P]; 3];
            let spread: [&[f64; P]; 3] = if unknown >> (a * 3 * P) & all == all {
                [&w[0][v(0)], &w[1][v(1)], &w[2][v(2)]]
            } else {
                masked = std::array::from_fn(|b| {
                    std::array::from_fn(|q| {
                        if unknown >> ((a * 3 + b) * P + q) & 1 == 1 {
                            w[b][v(b)][q]
                        } else {
                            0.0
                        }
                    })
                });
                [&masked[0], &masked[1], &masked[2]]
            };
            let adjacent = (1..P).all(|i| ox[i] == ox[0] + i as u32);
            for k in 0..P {
                let plane = oz[k] as usize;
                if plane < lo || plane >= hi {
                    continue;
                }
                for j in 0..P {
                    let wjk = spread[1][j] * spread[2][k] * value[a];
                    if wjk == 0.0 {
                        continue;
                    }
                    let base = oy[j] as usize + plane - lo;
                    let start = base + ox[0] as usize;
                    #[cfg(target_arch = "x86_64")]
                    if AVX && P <= 4 && adjacent && start + 4 <= ua.len() {
                        // SAFETY: AVX is set only where the caller runs with AVX2; the four
                        // faces from `start` lie in the slab
                        unsafe { add_row_avx2::<P>(ua.as_mut_ptr().add(start), spread[0], wjk) };
                        continue;
                    }
                    if adjacent {
                        let line: &mut [f64; P] =
                            (&mut ua[start..start + P]).try_into().expect("P faces");
                        add_row(line, spread[0], wjk);
                    } else {
                        for i in 0..P {
                            ua[base + ox[i] as usize] += spread[0][i] * wjk;
                        }
                    }
                }
            }
        }
    }
}

/// Markers per block of [`stencil_block`]: the lanes of its vector loops.
const LANES: usize = 8;

/// A block's entries of [`MarkerStencils`]' arrays.
struct Block<'a> {
    off: &'a mut [u32],
    w: &'a mut [f64],
    unknown: &'a mut [u64],
    reach: &'a mut [[u32; 8]],
}

/// The stencils of the markers `order` (at most [`LANES`]) into their places' entries of
/// [`MarkerStencils`] (`out`): first the weights of all of them, lane by lane as vector
/// loops ([`DeltaKernel::stencil_lanes`], one division per axis as [`MacGrid::stencils`]
/// divides), then the offsets, bits and slabs, lane by lane as well.
#[inline(always)]
fn stencil_block<K: DeltaKernel, const ROUND: bool>(
    mac: &MacGrid,
    positions: &[[f64; 3]],
    order: &[u32],
    out: Block,
) {
    let p = K::POINTS;
    let per = 6 * p;
    let n = order.len();
    // per axis and stencil (face, centre) the first index and the weights, by lane
    let mut first = [[[0.0; LANES]; 2]; 3];
    let mut weight = [[[[0.0; LANES]; 4]; 2]; 3];
    for b in 0..3 {
        let mut at_grid = [0.0; LANES];
        for (l, g) in at_grid.iter_mut().enumerate().take(n) {
            *g = positions[order[l] as usize][b];
        }
        for g in &mut at_grid {
            *g = (*g - mac.origin[b]) / mac.h[b];
        }
        for (v, shift) in [0.0, 0.5].into_iter().enumerate() {
            let mut s = at_grid;
            for sl in &mut s {
                *sl -= shift;
            }
            (first[b][v], weight[b][v]) = K::stencil_lanes::<LANES, ROUND>(&s);
        }
    }
    // then per axis and stencil the points' padded indices, offsets and unknown-face bits,
    // and the z-planes, all lane by lane (integer vector loops; the branches of the
    // marker-by-marker version as selects)
    let mut bits = [0u64; LANES];
    // the padded z-indices of the z-points, face then centre, by lane
    let mut planes = [[0u32; LANES]; 8];
    let all = (1u64 << p) - 1;
    for b in 0..3 {
        let stride = mac.lay.stride[b] as u32;
        let g = mac.lay.g[b] as i32;
        let nb = mac.lay.n[b] as i32;
        for v in 0..2 {
            let mut start = [0i32; LANES];
            for (s, &f) in start.iter_mut().zip(&first[b][v]) {
                *s = f as i32;
            }
            let at = (b * 2 + v) * p;
            for q in 0..p {
                let mut index = [0u32; LANES];
                let mut far = false;
                for (x, &s) in index.iter_mut().zip(&start) {
                    let i = s + q as i32;
                    let i = if mac.periodic[b] {
                        // wrapped once (a stencil reaches a few cells past either end)
                        far |= i < -nb || i >= 2 * nb;
                        let i = if i < 0 { i + nb } else { i };
                        if i >= nb { i - nb } else { i }
                    } else {
                        i.clamp(-g, nb + g - 1)
                    };
                    *x = (i + g) as u32;
                }
                if far {
                    // a point more than a period out: as [`MacGrid::read_index`] wraps it
                    for (x, &s) in index.iter_mut().zip(&start) {
                        *x = (mac.read_index(b, (s + q as i32) as isize) + g as isize) as u32;
                    }
                }
                for l in 0..n {
                    out.off[l * per + at + q] = stride.wrapping_mul(index[l]);
                    out.w[l * per + at + q] = weight[b][v][q][l];
                }
                if b == 2 {
                    planes[v * p + q] = index;
                }
            }
            // the points that are unknown faces of the components with this stencil (face
            // on their own axis, centre on the others): every point on a periodic axis,
            // else those in the component's range of unknown faces
            for a in 0..3 {
                if (a == b) != (v == 0) {
                    continue;
                }
                let shift = (a * 3 + b) * p;
                if mac.periodic[b] {
                    for x in &mut bits {
                        *x |= all << shift;
                    }
                    continue;
                }
                let r = mac.unknown[a][b];
                for (x, &s) in bits.iter_mut().zip(&start) {
                    let lo = (r[0] as i64 - s as i64).clamp(0, p as i64) as u64;
                    let hi = (r[1] as i64 - s as i64).clamp(0, p as i64) as u64;
                    *x |= (((1u64 << hi) - 1) & !((1u64 << lo) - 1)) << shift;
                }
            }
        }
    }
    out.unknown[..n].copy_from_slice(&bits[..n]);
    // the slabs of the z-planes, each once, in the planes' order
    let slabs = planes.map(|z| z.map(|z| z / SLAB_PLANES as u32));
    let mut seen = [[u32::MAX; LANES]; 8];
    for q in 0..2 * p {
        for l in 0..LANES {
            let again = slabs[..q].iter().any(|earlier| earlier[l] == slabs[q][l]);
            seen[q][l] = if again { u32::MAX } else { slabs[q][l] };
        }
    }
    for (l, reach) in out.reach.iter_mut().enumerate().take(n) {
        *reach = std::array::from_fn(|q| seen[q][l]);
    }
}

/// [`stencil_block`] compiled for AVX2 (`f64::ceil` one instruction).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn stencil_block_avx2<K: DeltaKernel>(
    mac: &MacGrid,
    positions: &[[f64; 3]],
    order: &[u32],
    out: Block,
) {
    stencil_block::<K, true>(mac, positions, order, out)
}

/// line[i] += s[i] wjk for a row of P adjacent faces, two faces per 16-byte vector where
/// the target has them (the same operations per face: the same bits).
#[inline(always)]
fn add_row<const P: usize>(line: &mut [f64; P], s: &[f64; P], wjk: f64) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY (the unsafe blocks): SSE2 is part of x86_64
        let w = unsafe { _mm_set1_pd(wjk) };
        let mut i = 0;
        while i + 2 <= P {
            // SAFETY: faces i and i + 1 lie within `line` and `s`
            unsafe {
                let at = line.as_mut_ptr().add(i);
                let sum = _mm_add_pd(
                    _mm_loadu_pd(at),
                    _mm_mul_pd(_mm_loadu_pd(s.as_ptr().add(i)), w),
                );
                _mm_storeu_pd(at, sum);
            }
            i += 2;
        }
        if i < P {
            line[i] += s[i] * wjk;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    for i in 0..P {
        line[i] += s[i] * wjk;
    }
}

/// [`add_row`] as one 32-byte vector of four faces: lanes past P get -0.0 added, which
/// leaves every value as it was (x + -0.0 = x, also for x = -0.0), so the store rewrites
/// them unchanged.
///
/// # Safety
/// The CPU must support AVX2, `at..at + 4` must be valid for writes and no other thread may
/// touch them meanwhile.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn add_row_avx2<const P: usize>(at: *mut f64, s: &[f64; P], wjk: f64) {
    use std::arch::x86_64::*;
    let weight: [f64; 4] = std::array::from_fn(|i| if i < P { s[i] } else { 0.0 });
    let term = _mm256_mul_pd(
        unsafe { _mm256_loadu_pd(weight.as_ptr()) },
        _mm256_set1_pd(wjk),
    );
    // lanes i >= P: -0.0 (the blend mask has bit i set for them)
    let term = match P {
        4 => term,
        3 => _mm256_blend_pd::<0b1000>(term, _mm256_set1_pd(-0.0)),
        2 => _mm256_blend_pd::<0b1100>(term, _mm256_set1_pd(-0.0)),
        _ => _mm256_blend_pd::<0b1110>(term, _mm256_set1_pd(-0.0)),
    };
    unsafe { _mm256_storeu_pd(at, _mm256_add_pd(_mm256_loadu_pd(at), term)) };
}

/// Per x-lane i of P rows per plane and P planes (P <= 4) of four adjacent faces from
/// `u + start[k][j]`: sum over k of (sum over j of wjk[k][j] u), each sum in index order, as
/// [`Stencil::interpolate`] adds them (vector multiplies and adds, no fused multiply-add:
/// the same bits as the scalar order).
///
/// # Safety
/// The CPU must support AVX2, and `u + start[k][j] + 4` must lie within one allocation.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn rows_avx2<const P: usize>(
    u: *const f64,
    start: &[[usize; P]; P],
    wjk: &[[f64; P]; P],
) -> [f64; 4] {
    use std::arch::x86_64::*;
    let row = |k: usize, j: usize| unsafe {
        _mm256_mul_pd(
            _mm256_set1_pd(wjk[k][j]),
            _mm256_loadu_pd(u.add(start[k][j])),
        )
    };
    let plane = |k: usize| {
        let mut part = row(k, 0);
        for j in 1..P {
            part = _mm256_add_pd(part, row(k, j));
        }
        part
    };
    let mut lane = plane(0);
    for k in 1..P {
        lane = _mm256_add_pd(lane, plane(k));
    }
    let mut out = [0.0; 4];
    unsafe { _mm256_storeu_pd(out.as_mut_ptr(), lane) };
    out
}

/// The markers' stencils in grid order, the positions they were made for, and per z-slab
/// the places whose stencil (of any component) reaches into the slab, in grid order.
/// Spreading slab by slab adds to each face the same terms in the same order as spreading
/// marker by marker in grid order: the same bits for any number of threads.
#[derive(Default)]
struct StencilCache {
    /// the sphere centres the markers sat at, m
    centres: Vec<[f64; 3]>,
    /// place in grid order of each marker
    rank: Vec<u32>,
    /// marker volume dV_m in grid order, m^3
    volume: Vec<f64>,
    /// in grid order, the sphere of each marker and its offset from the centre, m
    owner: Vec<u32>,
    offset: Vec<[f64; 3]>,
    stencils: MarkerStencils,
    /// per slab, places in grid order
    slabs: Vec<Vec<u32>>,
    /// entries of the padded array per slab
    slab_len: usize,
    /// the grid order (marker of each place) and buffers kept for the next cache
    order: Vec<u32>,
    keys: Vec<u64>,
    positions: Vec<[f64; 3]>,
}

impl StencilCache {
    /// For markers at `offset` (m) from the centre of their sphere `owner`, of volume
    /// `volume` (m^3), the spheres at `centres` (m).
    fn new<K: DeltaKernel>(
        mac: &MacGrid,
        centres: &[[f64; 3]],
        owner: &[u32],
        offset: &[[f64; 3]],
        volume: &[f64],
        reuse: Option<StencilCache>,
    ) -> StencilCache {
        // the buffers of the cache this one replaces (spheres that move get a new cache
        // every step)
        let mut cache = reuse.unwrap_or_default();
        let mut positions = std::mem::take(&mut cache.positions);
        positions.clear();
        positions.par_extend(
            owner
                .par_iter()
                .zip(offset)
                .with_min_len(1024)
                .map(|(&p, o)| {
                    let c = centres[p as usize];
                    [c[0] + o[0], c[1] + o[1], c[2] + o[2]]
                }),
        );
        let mut order = std::mem::take(&mut cache.order);
        grid_order_into(mac, &positions, &mut cache.keys, &mut order);
        let old = std::mem::take(&mut cache.stencils);
        cache.stencils = MarkerStencils::new::<K>(mac, &positions, &order, old);
        cache.slab_len = SLAB_PLANES * mac.lay.stride[2];
        let slab_count = mac.lay.len().div_ceil(cache.slab_len);
        cache.slabs.resize_with(slab_count, Vec::new);
        cache.slabs.truncate(slab_count);
        for list in &mut cache.slabs {
            list.clear();
        }
        // the lists of the slabs each place reaches
        for (r, slabs) in cache.stencils.reach.iter().enumerate() {
            for &s in slabs.iter().filter(|&&s| s != u32::MAX) {
                cache.slabs[s as usize].push(r as u32);
            }
        }
        cache.centres.clear();
        cache.centres.extend_from_slice(centres);
        // the markers' volumes, spheres and offsets in grid order, in one pass
        let m = order.len();
        cache.volume.resize(m, 0.0);
        cache.owner.resize(m, 0);
        cache.offset.resize(m, [0.0; 3]);
        const GATHER: usize = 4096;
        cache
            .volume
            .par_chunks_mut(GATHER)
            .zip(cache.owner.par_chunks_mut(GATHER))
            .zip(cache.offset.par_chunks_mut(GATHER))
            .zip(order.par_chunks(GATHER))
            .for_each(|(((v, p), o), order)| {
                for (((v, p), o), &mk) in v.iter_mut().zip(p).zip(o).zip(order) {
                    let mk = mk as usize;
                    (*v, *p, *o) = (volume[mk], owner[mk], offset[mk]);
                }
            });
        cache.rank.clear();
        cache.rank.resize(order.len(), 0);
        for (r, &mk) in order.iter().enumerate() {
            cache.rank[mk as usize] = r as u32;
        }
        (cache.order, cache.positions) = (order, positions);
        cache
    }
}

/// Rigid spheres seen by the fluid, SI units.
#[derive(Debug, Clone, Default)]
pub struct Bodies {
    /// centre, m
    pub centre: Vec<[f64; 3]>,
    /// velocity, m/s
    pub velocity: Vec<[f64; 3]>,
    /// angular velocity, rad/s
    pub omega: Vec<[f64; 3]>,
    /// radius, m
    pub radius: Vec<f64>,
}

impl Bodies {
    pub fn at_rest(centre: Vec<[f64; 3]>, radius: Vec<f64>) -> Bodies {
        let n = centre.len();
        Bodies {
            centre,
            velocity: vec![[0.0; 3]; n],
            omega: vec![[0.0; 3]; n],
            radius,
        }
    }

    pub fn len(&self) -> usize {
        self.centre.len()
    }

    pub fn is_empty(&self) -> bool {
        self.centre.is_empty()
    }
}

/// Marker count on a sphere of radius `r` at grid spacing `dl` (Breugem 2012).
pub fn marker_count(r: f64, dl: f64) -> usize {
    let q = r / dl;
    ((std::f64::consts::PI / 3.0 * (12.0 * q * q + 1.0)).round() as usize).max(4)
}

/// `n` nearly evenly spread unit vectors: the Fibonacci spiral (equal area per point).
pub fn fibonacci_sphere(n: usize) -> Vec<[f64; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|k| {
            let z = 1.0 - (2.0 * k as f64 + 1.0) / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let t = golden * k as f64;
            [r * t.cos(), r * t.sin(), z]
        })
        .collect()
}

pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The velocity V + Omega x r of a rigid body's point at `r` from its centre (w_m of a
/// marker at r = X_m - X).
#[inline(always)]
pub(crate) fn rigid_velocity(v: [f64; 3], omega: [f64; 3], r: [f64; 3]) -> [f64; 3] {
    let w = cross(omega, r);
    std::array::from_fn(|a| v[a] + w[a])
}

/// Per-marker buffers of the forcing, kept between stages: in grid order, the force summed
/// over the iterations, and the value spreading adds.
#[derive(Default)]
struct Scratch {
    force: Vec<[f64; 3]>,
    value: Vec<[f64; 3]>,
}

/// Uhlmann's direct forcing for a set of rigid spheres, applied in every stage of the CFD
/// step ([`StageForcing`]).
pub struct Ibm<K: DeltaKernel> {
    pub bodies: Bodies,
    /// marker offset from its sphere's centre, m
    offset: Vec<[f64; 3]>,
    /// marker volume dV_m = (area per marker) dl, m^3
    volume: Vec<f64>,
    owner: Vec<u32>,
    /// the markers of sphere p are first_marker[p]..first_marker[p + 1]
    first_marker: Vec<usize>,
    /// forcing iterations per stage (1: Uhlmann 2005; more: Breugem 2012)
    pub iterations: usize,
    /// force of the markers on the fluid in the last stage, N
    marker_force: Vec<[f64; 3]>,
    /// force and torque of the fluid on each body in the last stage, N and N m
    pub force: Vec<[f64; 3]>,
    pub torque: Vec<[f64; 3]>,
    /// fluid density, kg/m^3
    density: f64,
    /// grid cell volume, m^3
    cell_volume: f64,
    /// wall time in the coupling, s
    pub seconds: f64,
    /// of which in interpolation (with the forces), in spreading, and in making the
    /// stencils (once for spheres at rest, every step for moving ones), s
    pub seconds_parts: [f64; 3],
    /// the stencils of every marker, and the sphere centres they were made for
    cache: Option<StencilCache>,
    scratch: Scratch,
    _kernel: std::marker::PhantomData<K>,
}

impl<K: DeltaKernel> Ibm<K> {
    /// Markers on every sphere of `bodies` for the CFD grid of `cfd`; `retraction` moves
    /// them into the sphere by that many grid spacings.
    pub fn new(cfd: &Cfd, bodies: Bodies, iterations: usize, retraction: f64) -> Result<Ibm<K>> {
        let g = cfd.grid();
        if g.dim != 3 {
            return Err(Error::input(
                "grid.cells",
                format!("{:?}", &g.cells[..g.dim]),
                "the immersed boundary method needs a 3-D grid",
            ));
        }
        let dl = g.spacing[0];
        if g.spacing.iter().any(|&h| ((h - dl) / dl).abs() > 1e-9) {
            return Err(Error::input(
                "grid.cells",
                format!("{:?}", g.spacing),
                "the immersed boundary method needs cubic cells (equal spacing on every axis)",
            ));
        }
        if cfd.lay.len() > u32::MAX as usize {
            return Err(Error::input(
                "grid.cells",
                format!("{:?}", &g.cells[..g.dim]),
                "the immersed boundary's stencils address the padded grid with 32-bit offsets: at most 4.29e9 entries",
            ));
        }
        if iterations == 0 {
            return Err(Error::input(
                "coupling.forcing_iterations",
                iterations,
                "at least one forcing iteration per stage",
            ));
        }
        let (mut offset, mut volume, mut owner) = (Vec::new(), Vec::new(), Vec::new());
        for (p, &r) in bodies.radius.iter().enumerate() {
            let rm = r - retraction * dl;
            if rm <= 0.0 {
                return Err(Error::input(
                    "coupling.retraction",
                    retraction,
                    format!(
                        "the markers of a sphere of radius {r:e} m would sit at radius {rm:e} m"
                    ),
                ));
            }
            let n = marker_count(rm, dl);
            let dv = 4.0 * std::f64::consts::PI * rm * rm / n as f64 * dl;
            for e in fibonacci_sphere(n) {
                offset.push([rm * e[0], rm * e[1], rm * e[2]]);
                volume.push(dv);
                owner.push(p as u32);
            }
        }
        let nb = bodies.len();
        let m = offset.len();
        let mut first_marker = vec![0; nb + 1];
        for &p in &owner {
            first_marker[p as usize + 1] += 1;
        }
        for p in 0..nb {
            first_marker[p + 1] += first_marker[p];
        }
        Ok(Ibm {
            bodies,
            offset,
            volume,
            owner,
            first_marker,
            iterations,
            marker_force: vec![[0.0; 3]; m],
            force: vec![[0.0; 3]; nb],
            torque: vec![[0.0; 3]; nb],
            density: cfd.settings.density,
            cell_volume: g.cell_volume(),
            seconds: 0.0,
            seconds_parts: [0.0; 3],
            cache: None,
            scratch: Scratch::default(),
            _kernel: std::marker::PhantomData,
        })
    }

    /// markers in all
    pub fn markers(&self) -> usize {
        self.offset.len()
    }

    #[cfg(test)]
    fn position(&self, m: usize) -> [f64; 3] {
        let c = self.bodies.centre[self.owner[m] as usize];
        let o = self.offset[m];
        [c[0] + o[0], c[1] + o[1], c[2] + o[2]]
    }

    #[cfg(test)]
    fn surface_velocity(&self, m: usize) -> [f64; 3] {
        let p = self.owner[m] as usize;
        rigid_velocity(
            self.bodies.velocity[p],
            self.bodies.omega[p],
            self.offset[m],
        )
    }

    /// Sum of the marker forces on the fluid in the last stage, N.
    pub fn total_marker_force(&self) -> [f64; 3] {
        let mut s = [0.0; 3];
        for f in &self.marker_force {
            for a in 0..3 {
                s[a] += f[a];
            }
        }
        s
    }
}

impl<K: DeltaKernel> StageForcing for Ibm<K> {
    /// Interpolation wraps its indices on periodic axes ([`MacGrid::read_index`]).
    fn reads_periodic_ghosts(&self) -> bool {
        false
    }

    fn apply(&mut self, cfd: &Cfd, u: &mut [Vec<f64>], dt_stage: f64) -> Result<()> {
        let t0 = std::time::Instant::now();
        let mac = MacGrid::of(cfd);
        let m = self.offset.len();
        let rho_over_dt = self.density / dt_stage;
        // the stencils, kept while the spheres stay where they are (fixed arrays)
        if self
            .cache
            .as_ref()
            .is_none_or(|c| c.centres != self.bodies.centre)
        {
            let t = std::time::Instant::now();
            self.cache = Some(StencilCache::new::<K>(
                &mac,
                &self.bodies.centre,
                &self.owner,
                &self.offset,
                &self.volume,
                self.cache.take(),
            ));
            self.seconds_parts[2] += t.elapsed().as_secs_f64();
        }
        let cache = self.cache.as_ref().expect("made above");
        let cell_volume = self.cell_volume;
        // in grid order: the force F_m and the value that spreading adds
        let Scratch { force, value } = &mut self.scratch;
        force.resize(m, [0.0; 3]);
        value.resize(m, [0.0; 3]);
        let (bodies, offset) = (&self.bodies, &self.offset);
        for iteration in 0..self.iterations {
            // Euler -> Lagrange, in parallel over markers:
            // u += dt / rho * D F_m / dl^3 = D dV_m / dl^3 (w_m - u~_m)
            let t = std::time::Instant::now();
            let fields = [&u[0][..], &u[1][..], &u[2][..]];
            const CHUNK: usize = 256;
            force
                .par_chunks_mut(CHUNK)
                .zip(value.par_chunks_mut(CHUNK))
                .enumerate()
                .for_each(|(c, (f, v))| {
                    let first = c * CHUNK;
                    let mut interpolated = [[0.0; 3]; CHUNK];
                    let interpolated = &mut interpolated[..f.len()];
                    cache
                        .stencils
                        .interpolate_range(first, fields, interpolated);
                    for (i, ((f, v), u_m)) in f.iter_mut().zip(v).zip(&*interpolated).enumerate() {
                        let r = first + i;
                        let p = cache.owner[r] as usize;
                        let wall =
                            rigid_velocity(bodies.velocity[p], bodies.omega[p], cache.offset[r]);
                        if iteration == 0 {
                            *f = [0.0; 3];
                        }
                        for a in 0..3 {
                            let slip = wall[a] - u_m[a];
                            f[a] += rho_over_dt * cache.volume[r] * slip;
                            v[a] = cache.volume[r] / cell_volume * slip;
                        }
                    }
                });
            self.seconds_parts[0] += t.elapsed().as_secs_f64();
            // Lagrange -> Euler, in parallel over z-slabs
            let t = std::time::Instant::now();
            let [u0, u1, u2] = u else {
                unreachable!("three velocity components")
            };
            let slabs: Vec<(usize, [&mut [f64]; 3])> = u0
                .chunks_mut(cache.slab_len)
                .zip(u1.chunks_mut(cache.slab_len))
                .zip(u2.chunks_mut(cache.slab_len))
                .map(|((a, b), c)| [a, b, c])
                .enumerate()
                .collect();
            slabs.into_par_iter().for_each(|(s, mut slab)| {
                let lo = s * cache.slab_len;
                cache
                    .stencils
                    .spread_places(&cache.slabs[s], &mut slab, lo, value);
            });
            self.seconds_parts[1] += t.elapsed().as_secs_f64();
        }
        self.marker_force
            .par_iter_mut()
            .zip(&cache.rank)
            .with_min_len(1024)
            .for_each(|(mf, &r)| *mf = force[r as usize]);
        // F_a = -sum F_m, T_a = -sum (X_m - X_a) x F_m over the markers of each sphere (a
        // range of markers), in marker order
        let (marker_force, first) = (&self.marker_force, &self.first_marker);
        self.force
            .par_iter_mut()
            .zip(self.torque.par_iter_mut())
            .enumerate()
            .for_each(|(p, (fp, tp))| {
                *fp = [0.0; 3];
                *tp = [0.0; 3];
                for i in first[p]..first[p + 1] {
                    let f = marker_force[i];
                    let t = cross(offset[i], f);
                    for a in 0..3 {
                        fp[a] -= f[a];
                        tp[a] -= t[a];
                    }
                }
            });
        self.seconds += t0.elapsed().as_secs_f64();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::{Peskin4, Roma3, Trilinear};
    use rand::{Rng, SeedableRng};
    use rand_xoshiro::Xoshiro256PlusPlus;

    fn grid(periodic: [bool; 3]) -> MacGrid {
        let n = [10, 12, 11];
        let lay = Layout::new(n, 3);
        let unknown = std::array::from_fn(|a| {
            std::array::from_fn(|b| {
                let nb = n[b] as isize;
                if b == a && !periodic[b] {
                    [1, nb]
                } else {
                    [0, nb]
                }
            })
        });
        MacGrid {
            lay,
            h: [0.1; 3],
            origin: [-0.3, 0.2, 0.0],
            periodic,
            unknown,
        }
    }

    /// Three face fields of uniform random values in [-1, 1).
    fn random_field(mac: &MacGrid, rng: &mut Xoshiro256PlusPlus) -> Vec<Vec<f64>> {
        (0..3)
            .map(|_| {
                (0..mac.lay.len())
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect()
            })
            .collect()
    }

    /// <I u, F> = <u, S F> over the markers and the faces (Peskin 2002: the interpolation and
    /// spreading operators are adjoint when they share the weights), and S conserves the total
    /// force and the torque (first-moment condition).
    fn adjoint<K: DeltaKernel>(periodic: [bool; 3]) {
        let mac = grid(periodic);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        for a in 0..3 {
            // a field on the unknown faces only, zero elsewhere (ghosts included)
            let mut u = vec![0.0; mac.lay.len()];
            let r = mac.unknown[a];
            for k in r[2][0]..r[2][1] {
                for j in r[1][0]..r[1][1] {
                    for i in r[0][0]..r[0][1] {
                        u[mac.lay.at(i, j, k)] = rng.random_range(-1.0..1.0);
                    }
                }
            }
            let mut f = vec![0.0; mac.lay.len()];
            let (mut lhs, mut total) = (0.0, 0.0);
            for _ in 0..50 {
                // markers anywhere in the box on periodic axes, away from walls otherwise
                let x: [f64; 3] = std::array::from_fn(|b| {
                    let len = mac.lay.n[b] as f64 * mac.h[b];
                    let margin = if periodic[b] { 0.0 } else { 0.3 };
                    mac.origin[b] + rng.random_range(margin..len - margin)
                });
                let force = rng.random_range(-1.0..1.0);
                lhs += force * mac.interpolate::<K>(a, &u, x);
                mac.spread::<K>(a, &mut f, x, force);
                total += force;
                // first moment about the marker, over the unwrapped stencil
                let pts = mac.points::<K>(a, x);
                let wsum: f64 = pts.iter().map(|p| p.1).sum();
                assert!((wsum - 1.0).abs() < 1e-13, "{} weights {wsum}", K::NAME);
                for (b, xb) in x.iter().enumerate() {
                    let m1: f64 = pts.iter().map(|p| p.1 * (p.2[b] - xb)).sum();
                    assert!(m1.abs() < 1e-14, "{} first moment {m1}", K::NAME);
                }
            }
            let rhs: f64 = u.iter().zip(&f).map(|(a, b)| a * b).sum();
            assert!(
                (lhs - rhs).abs() < 1e-12 * lhs.abs().max(1.0),
                "{} component {a}: <Iu,F> = {lhs} but <u,SF> = {rhs}",
                K::NAME
            );
            let spread_total: f64 = f.iter().sum();
            assert!(
                (spread_total - total).abs() < 1e-12,
                "{} force on the grid {spread_total} vs markers {total}",
                K::NAME
            );
        }
    }

    /// Torque: the grid forces of every component, at their faces' positions, have the
    /// markers' torque sum x_m x F_m (the first-moment condition, Peskin 2002), and
    /// `points` lists exactly what `spread` adds.
    fn torque<K: DeltaKernel>() {
        let mac = grid([true; 3]);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let (mut grid_torque, mut marker_torque) = ([0.0; 3], [0.0; 3]);
        for _ in 0..20 {
            let x: [f64; 3] = std::array::from_fn(|b| {
                mac.origin[b] + rng.random_range(0.3..mac.lay.n[b] as f64 * mac.h[b] - 0.3)
            });
            let f: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let t = cross(x, f);
            for b in 0..3 {
                marker_torque[b] += t[b];
            }
            for (a, fa) in f.iter().enumerate() {
                let mut spread = vec![0.0; mac.lay.len()];
                mac.spread::<K>(a, &mut spread, x, *fa);
                let mut listed = vec![0.0; mac.lay.len()];
                for (c, w, pos) in mac.points::<K>(a, x) {
                    listed[c] += w * fa;
                    let mut e = [0.0; 3];
                    e[a] = w * fa;
                    let t = cross(pos, e);
                    for b in 0..3 {
                        grid_torque[b] += t[b];
                    }
                }
                assert!(
                    spread
                        .iter()
                        .zip(&listed)
                        .all(|(p, q)| (p - q).abs() < 1e-15)
                );
            }
        }
        for b in 0..3 {
            assert!(
                (grid_torque[b] - marker_torque[b]).abs() < 1e-12,
                "{} torque {grid_torque:?} vs {marker_torque:?}",
                K::NAME
            );
        }
    }

    /// `count` points spread at random over the grid's interior, m.
    fn random_positions(
        mac: &MacGrid,
        rng: &mut Xoshiro256PlusPlus,
        count: usize,
    ) -> Vec<[f64; 3]> {
        let n = mac.lay.n;
        (0..count)
            .map(|_| std::array::from_fn(|b| rng.random_range(0.0..n[b] as f64 * mac.h[b])))
            .collect()
    }

    /// The stencils made in blocks, portable against AVX2 (entry for entry), with each
    /// place's slabs against those of its z-planes; and the grid order from any start.
    fn blocks_match<K: DeltaKernel>(periodic: [bool; 3], seed: u64) {
        let mac = grid(periodic);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let positions = random_positions(&mac, &mut rng, 601);
        let order = grid_order(&mac, &positions);
        // the grid order does not depend on the order it starts from
        let mut again: Vec<u32> = order.iter().rev().copied().collect();
        grid_order_into(&mac, &positions, &mut Vec::new(), &mut again);
        assert_eq!(again, order);
        let stencils =
            MarkerStencils::new::<K>(&mac, &positions, &order, MarkerStencils::default());
        // the portable blocks give the entries of the vector ones (made above where the CPU
        // has AVX2)
        let (m, per) = (order.len(), 6 * K::POINTS);
        let mut off = vec![0; m * per];
        let mut w = vec![0.0; m * per];
        let mut unknown = vec![0; m];
        let mut reach = vec![[u32::MAX; 8]; m];
        for ((((off, w), unknown), reach), order) in off
            .chunks_mut(per * LANES)
            .zip(w.chunks_mut(per * LANES))
            .zip(unknown.chunks_mut(LANES))
            .zip(reach.chunks_mut(LANES))
            .zip(order.chunks(LANES))
        {
            let out = Block {
                off,
                w,
                unknown,
                reach,
            };
            stencil_block::<K, false>(&mac, &positions, order, out);
        }
        assert_eq!(off, stencils.off);
        assert!(
            w.iter()
                .zip(&stencils.w)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        assert_eq!(unknown, stencils.unknown);
        assert_eq!(reach, stencils.reach);
        // each place's slabs: those of its z-planes, in their order, each once
        let slab_len = (SLAB_PLANES * mac.lay.stride[2]) as u32;
        for (r, got) in stencils.reach.iter().enumerate() {
            let mut seen = [u32::MAX; 8];
            let planes = stencils.planes(r, 2).iter().chain(stencils.planes(r, 0));
            for (q, &z) in planes.enumerate() {
                if !seen[..q].contains(&(z / slab_len)) {
                    seen[q] = z / slab_len;
                }
            }
            assert_eq!(&seen, got, "place {r}");
        }
    }

    #[test]
    fn stencil_blocks_portable_and_vector_and_their_slabs_agree() {
        for (s, periodic) in [[true; 3], [false; 3], [true, false, true]]
            .into_iter()
            .enumerate()
        {
            blocks_match::<Roma3>(periodic, 40 + s as u64);
            blocks_match::<Peskin4>(periodic, 50 + s as u64);
            blocks_match::<Trilinear>(periodic, 60 + s as u64);
        }
    }

    /// The AVX2 passes against the portable ones, bit for bit, for every kernel width, on a
    /// periodic and a walled grid (rows that wrap or end at the array's end take the face-
    /// by-face path in both).
    fn vector_passes_match<K: DeltaKernel>(periodic: [bool; 3], seed: u64) {
        #[cfg(target_arch = "x86_64")]
        {
            if !is_x86_feature_detected!("avx2") {
                return;
            }
            let mac = grid(periodic);
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
            let positions = random_positions(&mac, &mut rng, 600);
            let order = grid_order(&mac, &positions);
            let stencils =
                MarkerStencils::new::<K>(&mac, &positions, &order, MarkerStencils::default());
            let field = random_field(&mac, &mut rng);
            let fields = [&field[0][..], &field[1][..], &field[2][..]];
            let m = positions.len();
            let mut plain = vec![[0.0; 3]; m];
            let mut vector = vec![[0.0; 3]; m];
            stencils.interpolate_range_with::<false>(0, fields, &mut plain);
            // SAFETY: the CPU has AVX2 (checked above)
            unsafe { stencils.interpolate_range_avx2(0, fields, &mut vector) };
            for r in 0..m {
                for a in 0..3 {
                    assert_eq!(
                        plain[r][a].to_bits(),
                        vector[r][a].to_bits(),
                        "{} interpolation, place {r}",
                        K::NAME
                    );
                }
            }
            let value: Vec<[f64; 3]> = (0..m)
                .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
                .collect();
            let places: Vec<u32> = (0..m as u32).collect();
            let (mut u_plain, mut u_vector) = (field.clone(), field.clone());
            {
                let [a, b, c] = &mut u_plain[..] else {
                    unreachable!()
                };
                stencils.spread_places_with::<false>(
                    &places,
                    &mut [&mut a[..], &mut b[..], &mut c[..]],
                    0,
                    &value,
                );
            }
            {
                let [a, b, c] = &mut u_vector[..] else {
                    unreachable!()
                };
                // SAFETY: the CPU has AVX2 (checked above)
                unsafe {
                    stencils.spread_places_avx2(
                        &places,
                        &mut [&mut a[..], &mut b[..], &mut c[..]],
                        0,
                        &value,
                    )
                };
            }
            for a in 0..3 {
                assert_ne!(u_plain[a], field[a], "spreading changed nothing");
                let same = u_plain[a]
                    .iter()
                    .zip(&u_vector[a])
                    .all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same, "{} spreading, component {a}", K::NAME);
            }
        }
    }

    #[test]
    fn vector_and_portable_passes_give_the_same_bits() {
        for (s, periodic) in [[true; 3], [false; 3], [true, false, true]]
            .into_iter()
            .enumerate()
        {
            vector_passes_match::<Roma3>(periodic, s as u64);
            vector_passes_match::<Peskin4>(periodic, 10 + s as u64);
            vector_passes_match::<Trilinear>(periodic, 20 + s as u64);
        }
    }

    #[test]
    fn mapping_conserves_torque() {
        torque::<Trilinear>();
        torque::<Roma3>();
        torque::<Peskin4>();
    }

    #[test]
    fn mapping_is_adjoint_and_conserves_force() {
        for p in [[true; 3], [true, false, true], [false; 3]] {
            adjoint::<Trilinear>(p);
            adjoint::<Roma3>(p);
            adjoint::<Peskin4>(p);
        }
    }

    #[test]
    fn interpolation_is_exact_for_linear_fields() {
        let mac = grid([false; 3]);
        for a in 0..3 {
            let mut u = vec![0.0; mac.lay.len()];
            for (c, uc) in u.iter_mut().enumerate() {
                let x = mac.lay.coords(c);
                let pos: [f64; 3] = std::array::from_fn(|b| {
                    let shift = if b == a { 0.0 } else { 0.5 };
                    mac.origin[b] + (x[b] as f64 + shift) * mac.h[b]
                });
                *uc = 1.0 + 2.0 * pos[0] - 3.0 * pos[1] + 0.5 * pos[2];
            }
            let x = [0.13, 0.71, 0.52];
            let exact = 1.0 + 2.0 * x[0] - 3.0 * x[1] + 0.5 * x[2];
            for v in [
                mac.interpolate::<Trilinear>(a, &u, x),
                mac.interpolate::<Roma3>(a, &u, x),
                mac.interpolate::<Peskin4>(a, &u, x),
            ] {
                assert!((v - exact).abs() < 1e-12, "{v} vs {exact}");
            }
        }
    }

    #[test]
    fn fibonacci_markers_cover_the_sphere_evenly() {
        let n = marker_count(4.0, 1.0);
        assert_eq!(n, 202); // pi/3 (12 * 16 + 1) = 202.1
        let e = fibonacci_sphere(n);
        // the centroid of evenly spread points is the centre (to O(1/N))
        let mut c = [0.0; 3];
        for p in &e {
            for a in 0..3 {
                c[a] += p[a] / n as f64;
            }
        }
        assert!(c.iter().all(|x| x.abs() < 1e-2), "{c:?}");
        // nearest-neighbour spacing close to sqrt(4 pi / N) everywhere
        let mean = (4.0 * std::f64::consts::PI / n as f64).sqrt();
        for p in &e {
            let d = e
                .iter()
                .filter(|q| *q != p)
                .map(|q| {
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(d > 0.5 * mean && d < 1.3 * mean, "spacing {d} vs {mean}");
        }
    }

    /// The forcing spreads slab by slab in parallel: for any thread count it must give the
    /// bits of interpolating and spreading marker by marker (in grid order) in one thread
    /// (the order of the additions at each face is that order either way), in a periodic
    /// box and in a walled one (where spreading skips the faces on the walls).
    /// The ghost fill before the forcing skips the periodic axes, which the IBM reads by
    /// wrapping: steps (central convection, moving spheres) give the bits of steps with a
    /// full fill before it, with walls on the first or the last axis (either order of the
    /// fills).
    #[test]
    fn skipping_periodic_ghosts_before_the_forcing_keeps_the_bits() {
        use granflow_fluid::Grid;
        /// The IBM with the full fill before it.
        struct FullFill<'a>(&'a mut Ibm<Roma3>);
        impl StageForcing for FullFill<'_> {
            fn apply(&mut self, cfd: &Cfd, u: &mut [Vec<f64>], dt: f64) -> Result<()> {
                self.0.apply(cfd, u, dt)
            }
        }
        for walls in [0, 2] {
            let n = [18, 15, 21];
            let h = 0.01;
            let grid = Grid::new(&n, [0.0; 3], [h * 18.0, h * 15.0, h * 21.0]).unwrap();
            let mut settings = resolved_cfd_settings(
                grid,
                Boundary::Periodic,
                1000.0,
                1e-3,
                [0.5, 0.2, 0.0],
                false,
                1e-9,
            );
            settings.boundaries[walls] = [Boundary::NoSlip { velocity: [0.0; 3] }; 2];
            // spheres across periodic faces and near the walls
            let centre = vec![[0.02, 0.07, 0.10], [0.13, 0.01, 0.19], [0.09, 0.10, 0.03]];
            let mut bodies = Bodies::at_rest(centre, vec![0.025, 0.02, 0.03]);
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
            for p in 0..3 {
                bodies.velocity[p] = std::array::from_fn(|_| rng.random_range(-0.1..0.1));
                bodies.omega[p] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            }
            let run = |full: bool| -> Vec<Vec<f64>> {
                let mut cfd = Cfd::new(settings.clone()).unwrap();
                cfd.set_velocity(|x| {
                    [
                        0.05 * (40.0 * x[1]).sin(),
                        0.03 * (30.0 * x[2]).cos(),
                        0.02 * (50.0 * x[0]).sin(),
                    ]
                })
                .unwrap();
                let mut ibm = Ibm::<Roma3>::new(&cfd, bodies.clone(), 2, 0.3).unwrap();
                assert!(!ibm.reads_periodic_ghosts());
                for _ in 0..3 {
                    if full {
                        cfd.step_forced(1e-3, &mut FullFill(&mut ibm)).unwrap();
                    } else {
                        cfd.step_forced(1e-3, &mut ibm).unwrap();
                    }
                }
                cfd.state().2.to_vec()
            };
            let (skipped, full) = (run(false), run(true));
            for a in 0..3 {
                assert!(
                    skipped[a]
                        .iter()
                        .zip(&full[a])
                        .all(|(x, y)| x.to_bits() == y.to_bits()),
                    "walls on axis {walls}, component {a}: faces differ"
                );
            }
        }
    }

    #[test]
    fn forcing_in_slabs_gives_the_bits_of_marker_by_marker_forcing_for_any_thread_count() {
        use granflow_fluid::Grid;
        for boundary in [Boundary::Periodic, Boundary::NoSlip { velocity: [0.0; 3] }] {
            let n = [18, 15, 21];
            let h = 0.01;
            let grid = Grid::new(&n, [0.0; 3], [h * 18.0, h * 15.0, h * 21.0]).unwrap();
            let settings =
                resolved_cfd_settings(grid, boundary, 1000.0, 1e-3, [0.0; 3], true, 1e-9);
            let cfd = Cfd::new(settings.clone()).unwrap();
            let mac = MacGrid::of(&cfd);
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
            // three spheres, one across a periodic face (or touching the walls' reach)
            let centre = vec![[0.04, 0.07, 0.10], [0.13, 0.02, 0.19], [0.09, 0.10, 0.05]];
            let mut bodies = Bodies::at_rest(centre, vec![0.025, 0.02, 0.03]);
            for p in 0..3 {
                bodies.velocity[p] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                bodies.omega[p] = std::array::from_fn(|_| rng.random_range(-10.0..10.0));
            }
            let field = random_field(&mac, &mut rng);
            let iterations = 3;
            let dt = 1e-3;
            // the reference: marker by marker, component by component, one thread
            let ibm = Ibm::<Roma3>::new(&cfd, bodies.clone(), iterations, 0.3).unwrap();
            let mut reference = field.clone();
            let mut reference_force = vec![[0.0; 3]; ibm.markers()];
            let positions: Vec<[f64; 3]> = (0..ibm.markers()).map(|m| ibm.position(m)).collect();
            let order = grid_order(&mac, &positions);
            for (a, ua) in reference.iter_mut().enumerate() {
                for _ in 0..iterations {
                    let slips: Vec<(usize, f64)> = order
                        .iter()
                        .map(|&m| {
                            let m = m as usize;
                            let st = mac.stencil::<Roma3>(a, ibm.position(m));
                            (m, ibm.surface_velocity(m)[a] - st.interpolate(ua))
                        })
                        .collect();
                    for (m, slip) in slips {
                        reference_force[m][a] += ibm.density / dt * ibm.volume[m] * slip;
                        mac.stencil::<Roma3>(a, ibm.position(m))
                            .spread(ua, ibm.volume[m] / ibm.cell_volume * slip);
                    }
                }
            }
            for threads in [1, 2, 3] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let (ibm, u) = pool.install(|| {
                    let cfd = Cfd::new(settings.clone()).unwrap();
                    let mut ibm = Ibm::<Roma3>::new(&cfd, bodies.clone(), iterations, 0.3).unwrap();
                    let mut u = field.clone();
                    ibm.apply(&cfd, &mut u, dt).unwrap();
                    (ibm, u)
                });
                for a in 0..3 {
                    let same = u[a]
                        .iter()
                        .zip(&reference[a])
                        .all(|(x, y)| x.to_bits() == y.to_bits());
                    assert!(
                        same,
                        "{boundary:?}, {threads} threads, component {a}: faces differ"
                    );
                    assert_ne!(u[a], field[a], "the forcing changed nothing");
                }
                for (m, f) in ibm.marker_force.iter().enumerate() {
                    for a in 0..3 {
                        assert_eq!(
                            f[a].to_bits(),
                            reference_force[m][a].to_bits(),
                            "marker {m}"
                        );
                    }
                }
            }
        }
    }
}
