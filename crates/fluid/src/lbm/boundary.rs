//! Boundary links, applied before each stream-collide sweep.
//!
//! In the pull pattern a fluid cell x reads population q from x - c_q. When that cell is not
//! fluid, the value it should read is written there beforehand:
//! - halfway bounce-back (solid faces, obstacles, moving walls, velocity inflow):
//!   f_q(x - c_q) = f*_qbar(x) + 2 w_q rho_w (c_q . u_w) / c_s^2 with rho_w = 1
//!   (Ladd 1994; Krueger et al. 2017, eq. 5.27): the wall sits halfway along the link;
//! - pressure outflow at a prescribed density rho_w on the face: non-equilibrium
//!   extrapolation (Guo, Zheng & Shi 2002) to the ghost cell g, whose neighbour along the
//!   inward normal is the fluid cell n:
//!   f*_q(g) = f^eq_q(2 rho_w - rho(n), u(n)) + f*_q(n) - f^eq_q(rho(n), u(n)),
//!   i.e. the density extrapolated linearly so that the face (halfway between g and n) holds
//!   rho_w, the velocity with zero normal gradient, and the non-equilibrium part (the
//!   stress) copied from n. Anti-bounce-back (Krueger et al. 2017, eq. 5.53), used before
//!   and still used where n is not a fluid cell (an obstacle, or the periodic ghost layer
//!   on the edge where a pressure face meets a periodic one), sets the even non-equilibrium part on the
//!   face to zero: on the diagonal links of a sheared flow that part carries the shear
//!   stress, so it put a pressure jump of order H / L of the drop at each end of a
//!   pressure-driven channel, independent of the resolution (7-8 % too much flow at
//!   L = 2 H, with cross-flow in the first cells). Extrapolating the velocity linearly
//!   instead of with zero gradient was unstable at Re = 100 and tau = 0.53, and so was a
//!   regularised (Hermite-projected) non-equilibrium part;
//! - periodic faces: the ghost layer receives the populations that move inwards from the
//!   opposite side (axes in turn, each over the ghost layers of the axes before it, so that
//!   edges and corners are filled too).
//!
//! Each ghost or solid population is read by exactly one fluid cell, so the links never
//! conflict.

use super::lattice::{Lattice, Real};
use super::{BOUNDARY, FLUID, GHOST, Lbm, LbmBoundary, OBSTACLE, equilibrium};

/// One bounce-back link: `f[target] = w1 f[source] + w2 f[second] + add`. Halfway
/// bounce-back has w1 = 1, w2 = 0; the interpolated bounce-back of Bouzidi, Firdaouss &
/// Lallemand (2001) weighs in a second population by the wall's place along the link.
#[derive(Debug, Clone, Copy)]
pub struct Bounce<T> {
    pub(crate) target: usize,
    pub(crate) source: usize,
    pub(crate) second: usize,
    pub(crate) w1: T,
    pub(crate) w2: T,
    pub(crate) add: T,
    /// factor of the moving-wall term (1 halfway; 1 / (2 q) for a wall beyond midway)
    pub(crate) add_scale: f64,
}

impl<T: Real> Bounce<T> {
    /// Writes the link's value, `f[target] = w1 f[source] + w2 f[second] + add`.
    ///
    /// # Safety
    /// All three indices lie in the population buffer at `f`, and no other thread touches
    /// the target or writes the source and second meanwhile.
    #[inline(always)]
    pub(crate) unsafe fn apply(&self, f: *mut T) {
        // SAFETY: in bounds, not raced (caller)
        unsafe {
            *f.add(self.target) =
                self.w1 * *f.add(self.source) + self.w2 * *f.add(self.second) + self.add;
        }
    }

    /// Where the second population lies after a streamed in-place sweep (state S of the
    /// AA pattern, [`unfill`]), which puts f*_p(y) into P_pbar(y + c_p). With the link
    /// from fluid cell x along c_q (source P_q(x), target P_qbar(x + c_q)) the second is
    /// one of three, told apart by its distance d from the source, without a division:
    /// - the source itself (halfway; d = 0): in S at the target;
    /// - f*_q(x - c_q) (Bouzidi, wall nearer than half way; d = -offset of c_q, less than
    ///   a plane): in S at P_qbar(x) = target + d;
    /// - f*_qbar(x) (wall half way or farther; d a multiple of the plane): in S at
    ///   P_q(x - c_q) = source - (target - second).
    #[inline(always)]
    pub(crate) fn second_in_state_s(&self, plane: usize) -> usize {
        second_in_state_s(self.source, self.target, self.second, plane)
    }

    /// An entry that is overwritten before use.
    pub(crate) fn placeholder() -> Bounce<T> {
        Bounce {
            target: 0,
            source: 0,
            second: 0,
            w1: T::of(0.0),
            w2: T::of(0.0),
            add: T::of(0.0),
            add_scale: 1.0,
        }
    }
}

/// [`Bounce::second_in_state_s`] of a link given by its three population indices (state C).
#[inline(always)]
pub(crate) fn second_in_state_s(
    source: usize,
    target: usize,
    second: usize,
    plane: usize,
) -> usize {
    let d = second as isize - source as isize;
    if d == 0 {
        target
    } else if d.unsigned_abs() < plane {
        (target as isize + d) as usize
    } else {
        (source as isize - (target as isize - second as isize)) as usize
    }
}

#[derive(Debug, Clone, Copy)]
pub struct Anti {
    target: usize,
    source: usize,
    cell: usize,
    inner: usize,
    /// the fluid cell next to the ghost cell along the normal (none: an obstacle or a
    /// periodic ghost there)
    normal: Option<usize>,
    q: usize,
    density: f64,
}

/// The boundary links of a lattice.
#[derive(Debug, Clone, Default)]
pub struct Links<T> {
    pub bounce: Vec<Bounce<T>>,
    pub anti: Vec<Anti>,
    /// the entries of `bounce` that end in an obstacle cell (the particles' links): always
    /// the last ones, in order
    pub obstacle: Vec<usize>,
    /// per slab ([`Lbm::slab_of`]), the first entry of `bounce` whose obstacle link starts in
    /// it or a later slab (and the end last): the obstacle links then go slab by slab inside
    /// the sweep ([`Lbm::step`]); empty when there are none or they are not in slab order
    pub obstacle_slabs: Vec<usize>,
}

/// The tag of a ghost cell outside the domain across the faces `outside` (axis, side):
/// periodic ghost when every face is periodic, else, in this order, a velocity inflow (so
/// that the diagonal links of the cells beside a wall carry the inflow's momentum too and a
/// plug inflow U brings in exactly rho U per face area: as a resting-wall corner these links
/// lost 2 of the 6 parts of U in the two rows beside the walls, 2 % of the flux over 16
/// rows), a resting wall, a moving wall, an outflow; lower axis first.
pub(crate) fn ghost_tag(boundaries: &[[LbmBoundary; 2]; 3], outside: &[(usize, usize)]) -> u8 {
    let rank = |b: &LbmBoundary| match b {
        LbmBoundary::Periodic => 9,
        LbmBoundary::Inflow { .. } => 0,
        LbmBoundary::Wall { velocity } if velocity.iter().all(|&v| v == 0.0) => 1,
        LbmBoundary::Wall { .. } => 2,
        LbmBoundary::Outflow { .. } => 3,
    };
    let best = outside
        .iter()
        .min_by_key(|&&(a, s)| (rank(&boundaries[a][s]), a))
        .expect("a ghost cell lies outside at least one face");
    if rank(&boundaries[best.0][best.1]) == 9 {
        GHOST
    } else {
        BOUNDARY + (2 * best.0 + best.1) as u8
    }
}

impl<T: Real> Links<T> {
    pub(crate) fn build<L: Lattice>(lbm: &Lbm<L, T>) -> Links<T> {
        let mut links = Links {
            bounce: Vec::new(),
            anti: Vec::new(),
            obstacle: Vec::new(),
            obstacle_slabs: Vec::new(),
        };
        // the obstacle links go after the face links, so that moving obstacles can replace
        // them without touching the rest (each target is written by one link: the order of
        // the links does not change the result)
        let mut obstacle_links: Vec<Bounce<T>> = Vec::new();
        let st = lbm.strides;
        let plane = lbm.plane;
        for run in &lbm.runs {
            for cell in run.start..run.start + run.len {
                for q in 1..L::Q {
                    let c = L::C[q];
                    let shift: isize = (0..3).map(|a| c[a] as isize * st[a] as isize).sum();
                    let s = (cell as isize - shift) as usize;
                    let tag = lbm.tag[s];
                    if tag == FLUID || tag == GHOST {
                        continue;
                    }
                    let qb = L::opposite(q);
                    let target = q * plane + s;
                    let source = qb * plane + cell;
                    let b = if tag == OBSTACLE {
                        LbmBoundary::Wall { velocity: [0.0; 3] }
                    } else {
                        let f = (tag - BOUNDARY) as usize;
                        lbm.settings.boundaries[f / 2][f % 2]
                    };
                    match b {
                        LbmBoundary::Wall { velocity } | LbmBoundary::Inflow { velocity } => {
                            let cu: f64 = (0..3).map(|a| c[a] as f64 * velocity[a]).sum();
                            let b = Bounce {
                                target,
                                source,
                                second: source,
                                w1: T::of(1.0),
                                w2: T::of(0.0),
                                add: T::of(6.0 * L::W[q] * cu),
                                add_scale: 1.0,
                            };
                            if tag == OBSTACLE {
                                obstacle_links.push(b);
                            } else {
                                links.bounce.push(b);
                            }
                        }
                        LbmBoundary::Outflow { density } => {
                            let f = (tag - BOUNDARY) as usize;
                            let (a, side) = (f / 2, f % 2);
                            let inward = |x: usize, k: usize| {
                                if side == 0 {
                                    x + k * st[a]
                                } else {
                                    x - k * st[a]
                                }
                            };
                            // one cell further from the face, inwards
                            let inner = inward(cell, 1);
                            let inner = if lbm.tag[inner] == FLUID { inner } else { cell };
                            // the ghost's own neighbour along the normal
                            let n1 = inward(s, 1);
                            let normal = (lbm.tag[n1] == FLUID).then_some(n1);
                            links.anti.push(Anti {
                                target,
                                source,
                                cell,
                                inner,
                                normal,
                                q,
                                density,
                            });
                        }
                        LbmBoundary::Periodic => {}
                    }
                }
            }
        }
        let first = links.bounce.len();
        links.obstacle = (first..first + obstacle_links.len()).collect();
        links.bounce.extend(obstacle_links);
        links
    }
}

/// Fills the ghost layer and the solid cells' populations that the next sweep reads.
pub(crate) fn fill<L: Lattice, T: Real>(lbm: &mut Lbm<L, T>) {
    fill_with(lbm, true)
}

/// [`fill`], with the obstacle links or without them (the caller then applies them slab by
/// slab in the sweep, after this).
pub(crate) fn fill_with<L: Lattice, T: Real>(lbm: &mut Lbm<L, T>, obstacles: bool) {
    periodic_copy(lbm);
    let links = std::mem::take(&mut lbm.links);
    let end = if obstacles {
        links.bounce.len()
    } else {
        links
            .obstacle
            .first()
            .copied()
            .unwrap_or(links.bounce.len())
    };
    let bounce = &links.bounce[..end];
    // SAFETY: the links' indices lie inside the population buffer. Targets lie in solid or
    // boundary cells, each written by one link; sources and seconds in fluid or periodic
    // ghost cells, which no link writes, so the order does not matter.
    each_link(bounce, &mut lbm.f, |b, f| unsafe { b.apply(f) });
    for a in &links.anti {
        if let Some(n1) = a.normal {
            // non-equilibrium extrapolation to the ghost cell (see the module comment)
            let (rho1, u1) = lbm.moments(n1);
            let rho_g = 2.0 * a.density - rho1;
            let neq = lbm.f[a.q * lbm.plane + n1].f64() - equilibrium::<L>(a.q, rho1, u1);
            lbm.f[a.target] = T::of(equilibrium::<L>(a.q, rho_g, u1) + neq);
            continue;
        }
        let (_, u0) = lbm.moments(a.cell);
        let uw: [f64; 3] = if a.inner == a.cell {
            u0
        } else {
            let (_, u1) = lbm.moments(a.inner);
            std::array::from_fn(|k| 1.5 * u0[k] - 0.5 * u1[k])
        };
        // twice the even part of the equilibrium at rho_w, u_w
        let minus_uw = uw.map(|x| -x);
        let eq = equilibrium::<L>(a.q, a.density, uw) + equilibrium::<L>(a.q, a.density, minus_uw);
        lbm.f[a.target] = T::of(eq) - lbm.f[a.source];
    }
    lbm.links = links;
}

/// After a streamed in-place sweep (the AA pattern, [`super::kernel`]): the values
/// the sweep wrote into the ghost layer and the solid cells go to the fluid slots that the
/// next (local) sweep reads. A fluid cell x pushed f*_qbar(x) to P_q(x - c_q), the slot it
/// read its f_q from; where x - c_q is a periodic ghost, [`periodic_copy`] backwards moves
/// it to the periodic image, and where it is solid the link of [`fill`] runs backwards,
/// P_qbar(x) = P_q(x - c_q) + 2 w_q rho_w (c_q . u_w) / c_s^2: the value the two-lattice
/// step's fill writes, computed the same way, in the slot the next sweep reads for f_q(x).
/// Bouzidi's links read their second population where state S holds it
/// ([`Bounce::second_in_state_s`]), after the periodic copy has brought the values pushed
/// across a periodic face to their images.
///
/// No link reads a slot that another writes: a link of fluid cell x along c_q writes
/// P_q(x) (x + c_q solid); it reads the target P_qbar(x + c_q) (a solid cell's slot), and
/// P_qbar(x') with x' - c_q' fluid or P_q'(x' - c_q') with x' fluid, neither of which is a
/// written slot (that would need x' - c_q', or x', to be solid).
pub(crate) fn unfill<L: Lattice, T: Real>(lbm: &mut Lbm<L, T>) {
    periodic_copy_with(lbm, true);
    let links = std::mem::take(&mut lbm.links);
    let plane = lbm.plane;
    each_link(&links.bounce, &mut lbm.f, |b, f| {
        // SAFETY: the links' indices (and the second's place in state S, a fluid or
        // ghost slot) lie inside the population buffer; each source is written by its
        // link alone, and no link reads a written slot (above)
        unsafe {
            let v = *f.add(b.target);
            let second = *f.add(b.second_in_state_s(plane));
            *f.add(b.source) = b.w1 * v + b.w2 * second + b.add;
        }
    });
    lbm.links = links;
}

/// Runs `apply(link, populations)` for every link of `bounce`, in parallel from 2^14 links
/// on (particles); `apply` must write slots that no other link reads or writes.
fn each_link<T: Real>(
    bounce: &[Bounce<T>],
    f: &mut [T],
    apply: impl Fn(&Bounce<T>, *mut T) + Sync,
) {
    if bounce.len() < 1 << 14 {
        let f = f.as_mut_ptr();
        for b in bounce {
            apply(b, f);
        }
    } else {
        use rayon::prelude::*;
        let f = super::kernel::Dst(f.as_mut_ptr());
        bounce.par_chunks(4096).for_each(|chunk| {
            let f = &f;
            for b in chunk {
                apply(b, f.0);
            }
        });
    }
}

/// The periodic ghost layers: every population moving inward across a periodic side gets
/// the value leaving through the opposite side. Each population's plane is copied within
/// itself, axis after axis (ghost layers included on the axes done before, so that edges
/// and corners wrap too), so the planes go to the threads independently.
fn periodic_copy<L: Lattice, T: Real>(lbm: &mut Lbm<L, T>) {
    periodic_copy_with(lbm, false)
}

/// [`periodic_copy`], or with `back` the same copies reversed (image from ghost, axes in
/// the opposite order): after a streamed in-place sweep the ghost slots of the inward
/// movers hold what the cells beside them pushed out, and their images are the slots
/// that should receive it.
fn periodic_copy_with<L: Lattice, T: Real>(lbm: &mut Lbm<L, T>, back: bool) {
    let s = &lbm.settings;
    let (dim, n, g, st, plane) = (s.dim, s.cells, lbm.first, lbm.strides, lbm.plane);
    let periodic: [bool; 3] =
        std::array::from_fn(|a| a < dim && s.boundaries[a][0] == LbmBoundary::Periodic);
    if !periodic.iter().any(|&p| p) {
        return;
    }
    let copy_plane = |q: usize, f: &mut [T]| {
        for i in 0..dim {
            let a = if back { dim - 1 - i } else { i };
            if !periodic[a] {
                continue;
            }
            let c = L::C[q][a];
            if c == 0 {
                continue;
            }
            // ghost layers included on the axes below a, interior only on those above (done
            // before a forwards, after it backwards)
            let range = |b: usize| {
                if b == a || b >= dim {
                    0..1
                } else if b < a {
                    g[b] - 1..g[b] + n[b] + 1
                } else {
                    g[b]..g[b] + n[b]
                }
            };
            // inward movers: lo ghost from the last interior layer, hi ghost from the first
            let (to, from) = if c == 1 {
                (g[a] - 1, g[a] + n[a] - 1)
            } else {
                (g[a] + n[a], g[a])
            };
            let (to, from) = if back { (from, to) } else { (to, from) };
            if a == 0 {
                for z in range(2) {
                    for y in range(1) {
                        let row = st[1] * y + st[2] * z;
                        f[row + to] = f[row + from];
                    }
                }
            } else {
                let o = 3 - a; // the other non-x axis (2 for a = 1, 1 for a = 2)
                let xr = range(0);
                for other in range(o) {
                    let d = st[a] * to + st[o] * other;
                    let sr = st[a] * from + st[o] * other;
                    f.copy_within(sr + xr.start..sr + xr.end, d + xr.start);
                }
            }
        }
    };
    // small lattices are not worth the threads' start-up (as the sweep)
    if lbm.interior_fluid_cells < 1 << 15 {
        for (q, f) in lbm.f[..L::Q * plane].chunks_mut(plane).enumerate() {
            copy_plane(q, f);
        }
    } else {
        use rayon::prelude::*;
        lbm.f[..L::Q * plane]
            .par_chunks_mut(plane)
            .enumerate()
            .for_each(|(q, f)| copy_plane(q, f));
    }
}
