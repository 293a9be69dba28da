//! The fused stream-collide kernel (pull pattern, two lattices, structure of arrays).
//!
//! One update of a fluid cell x reads the post-collision populations of its neighbours,
//! f_q(x, t) = f*_q(x - c_q, t - 1) (streaming as a pull), and relaxes them with the
//! two-relaxation-time operator of Ginzburg, Verhaeghe & d'Humieres (2008), Commun. Comput.
//! Phys. 3:427:
//!
//!   f*_q = f_q - w+ (f+_q - f+eq_q) - w- (f-_q - f-eq_q) + S+_q + S-_q
//!
//! with f+-_q = (f_q +- f_qbar) / 2 the symmetric and antisymmetric parts, the second-order
//! compressible equilibrium f_eq = w_q rho (1 + 3 c.u + 9/2 (c.u)^2 - 3/2 u^2) split the same
//! way, and Guo, Zheng & Shi's (2002), Phys. Rev. E 65:046308 forcing: u = (sum c f + F/2) /
//! rho, S_q = (1 - w/2) w_q [3 (c - u) + 9 (c.u) c].F, whose even part relaxes with w+ and odd
//! part with w-. BGK is the case w+ = w-.
//!
//! The regularised operator of Latt & Chopard (2006), Math. Comput. Simul. 72:165, keeps
//! of the non-equilibrium only its second-order Hermite part, the viscous stress:
//!
//!   f*_q = f_eq_q + S_q / 2 + (1 - w) (9/2) w_q Q_q : Pi,   Q_q = c_q c_q - I / 3,
//!   Pi = sum_q c_q c_q f_q - rho u u - rho I / 3 + (u F + F u) / 2
//!
//! (the non-equilibrium stress with the forcing's half step, so that the operator is BGK
//! with Guo forcing wherever the higher moments are at equilibrium). Every kinetic (ghost)
//! mode relaxes fully in each step, which damps the modes that grow in under-resolved flow
//! at tau near 1/2.
//!
//! The x-loop is split into chunks of `W` cells held in local arrays, so that every
//! arithmetic line is a loop over lanes that the compiler turns into vector instructions;
//! no modulo or neighbour test stays in the loop (the ghost layers and the boundary links of
//! [`super::boundary`] are filled before the sweep). Between two lattices a run's last
//! chunk overlaps the one before it where the run is not a whole number of chunks; in place
//! that rest goes cell by cell, as do runs shorter than a chunk; every lane computes exactly
//! the same operations in the same order, so results do not depend on the vector width or
//! the thread count.
//!
//! The same chunk serves the two patterns of memory access (`IP`). With P_q(x) the value
//! at `q * plane + x`, the lattice between steps holds the post-collision populations in
//! place, P_q(x) = f*_q(x) ("state C"):
//! - two lattices (`IP = false`): f_q(x) = P_q(x - c_q) pulled from one lattice, f*_q(x)
//!   written to the same place in the other;
//! - in place (`IP = true`), the AA pattern of Bailey, Myre, Walsh, Lilja & Saar (2009),
//!   Proc. 38th Int. Conf. Parallel Processing (ICPP), 550, in the labels of state C: each
//!   f*_q goes to the slot that f_qbar was read from. With the pull offsets ([`pull_offsets`])
//!   a step reads f_q(x) = P_q(x - c_q) and writes f*_q(x) to P_qbar(x + c_q) ("state S",
//!   streamed and swapped); with the local offsets ([`local_offsets`]) the next step reads
//!   f_q(x) = P_qbar(x) and writes f*_q(x) to P_q(x), state C again. A cell reads and writes
//!   the same slots, those of different cells are disjoint, so one lattice suffices, the
//!   cells of a step may go in any order and threads, and no line is read for ownership
//!   before it is written: 2 Q values of memory traffic a cell where two lattices with
//!   ordinary stores move 3 Q. A cell must not be updated twice in one step.

use super::lattice::{Lattice, Real};

/// A contiguous run of fluid cells along x: `len` cells from padded index `start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Run {
    pub start: usize,
    pub len: usize,
}

/// The constants of one sweep, in the kernel's precision.
#[derive(Debug, Clone, Copy)]
pub struct Coefficients<T> {
    /// symmetric (viscous) relaxation rate 1 / tau+
    pub omega_plus: T,
    /// antisymmetric relaxation rate 1 / tau-
    pub omega_minus: T,
    /// body force density F (lattice units), and F / 2
    pub force: [T; 3],
    pub half_force: [T; 3],
    /// (1 - w+/2) and (1 - w-/2): the Guo source factors
    pub source_plus: T,
    pub source_minus: T,
    /// the regularised operator of Latt & Chopard (2006) with rate `omega_plus` instead of TRT
    pub regularized: bool,
    /// whether `force` is non-zero: an unforced TRT/BGK sweep runs a variant without the
    /// Guo terms (a fifth of its arithmetic), which gives the forced kernel's bits at zero
    /// force
    pub forced: bool,
}

/// Pointer to the destination lattice, shared by the threads of one sweep: every cell is
/// written by exactly one task (the runs are disjoint), which makes the writes race free.
#[derive(Clone, Copy)]
pub struct Dst<T>(pub *mut T);
unsafe impl<T> Send for Dst<T> {}
unsafe impl<T> Sync for Dst<T> {}

/// The source lattice of a sweep, read through a raw pointer: each read makes a short
/// slice of the values it pulls, so that the lattice is never behind a reference that
/// spans it while other tasks write obstacle populations of their own slabs into it
/// ([`crate::lbm::Lbm::step_with_moving_links`]).
#[derive(Clone, Copy)]
pub struct Src<T> {
    ptr: *const T,
    len: usize,
}
unsafe impl<T> Send for Src<T> {}
unsafe impl<T> Sync for Src<T> {}

impl<T> Src<T> {
    /// The lattice at `ptr`, `len` values.
    pub fn new(ptr: *const T, len: usize) -> Self {
        Src { ptr, len }
    }

    /// The `n` values from index `s` on.
    ///
    /// # Safety
    /// `s + n <= len`, and no other thread writes them while the slice lives.
    #[inline(always)]
    pub unsafe fn values(&self, s: usize, n: usize) -> &[T] {
        debug_assert!(s + n <= self.len);
        // SAFETY: in bounds and not written meanwhile (caller)
        unsafe { std::slice::from_raw_parts(self.ptr.add(s), n) }
    }
}

/// Largest velocity count of the supported sets (D3Q27).
const QMAX: usize = 27;

/// Updates the runs of `runs`: reads from `src` at `offsets`, collides, writes to `dst`
/// (in place, `IP`: back into `src`, see the module comment).
///
/// # Safety
/// `dst` must point to a lattice of the same size as `src` (be `src` itself for `IP`), and
/// no other thread may touch the slots the cells of `runs` read and write concurrently.
/// `offsets[q]` must keep every index inside `src` (true for interior cells of a lattice
/// with one ghost layer).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub unsafe fn sweep_runs<
    L: Lattice,
    T: Real,
    const W: usize,
    const NT: Store,
    const REG: bool,
    const FORCE: bool,
    const IP: bool,
>(
    stream: bool,
    runs: &[Run],
    src: Src<T>,
    dst: Dst<T>,
    plane: usize,
    offsets: &[usize; QMAX],
    k: &Coefficients<T>,
) {
    // the cells `cells` of a run one by one
    let singles = |cells: std::ops::Range<usize>| {
        for cell in cells {
            // SAFETY: cells of the runs (caller's contract)
            unsafe {
                chunk::<L, T, 1, NT, REG, FORCE, IP>(false, src, dst, plane, offsets, cell, k)
            };
        }
    };
    for run in runs {
        if run.len < W {
            singles(run.start..run.start + run.len);
            continue;
        }
        // Chunks run from the run's first cell, and between two lattices a run whose length
        // is not a multiple of W ends with one chunk over its last W cells, overlapping the
        // one before: a cell computed twice gets the same bits twice (it reads only the
        // other lattice), and costs less than single cells (a row of 200 f32 in chunks of
        // 16 left 8 single cells: a fifth of the sweep). In place a cell must be updated
        // once: the rest goes cell by cell. Non-temporal stores need line-aligned chunks: with
        // them a run off the chunk grid starts with one unaligned chunk (ordinary stores)
        // over its first W cells, overlapping the aligned ones.
        let head = if stream { (W - run.start % W) % W } else { 0 };
        if head > 0 {
            unsafe {
                chunk::<L, T, W, NT, REG, FORCE, IP>(false, src, dst, plane, offsets, run.start, k)
            };
        }
        let mut x = head;
        while x + W <= run.len {
            unsafe {
                chunk::<L, T, W, NT, REG, FORCE, IP>(
                    stream,
                    src,
                    dst,
                    plane,
                    offsets,
                    run.start + x,
                    k,
                )
            };
            x += W;
        }
        if IP {
            singles(run.start + x..run.start + run.len);
        } else if x < run.len {
            let last = run.start + run.len - W;
            unsafe {
                chunk::<L, T, W, NT, REG, FORCE, IP>(false, src, dst, plane, offsets, last, k)
            };
        }
    }
}

/// [`sweep_runs`] compiled for the collision operator of `k` (TRT/BGK with or without a body
/// force, or regularised).
///
/// # Safety
/// As [`sweep_runs`].
#[inline(always)]
unsafe fn sweep_operator<L: Lattice, T: Real, const W: usize, const NT: Store, const IP: bool>(
    stream: bool,
    runs: &[Run],
    src: Src<T>,
    dst: Dst<T>,
    plane: usize,
    offsets: &[usize; QMAX],
    k: &Coefficients<T>,
) {
    unsafe {
        if k.regularized {
            sweep_runs::<L, T, W, NT, true, true, IP>(stream, runs, src, dst, plane, offsets, k);
        } else if k.forced {
            sweep_runs::<L, T, W, NT, false, true, IP>(stream, runs, src, dst, plane, offsets, k);
        } else {
            sweep_runs::<L, T, W, NT, false, false, IP>(stream, runs, src, dst, plane, offsets, k);
        }
    }
}

/// How a chunk writes its populations: ordinary stores, or non-temporal full-line stores
/// that skip the read-for-ownership of the destination line (a third of the memory traffic
/// of a two-lattice update).
pub type Store = u8;
pub const PLAIN: Store = 0;
pub const STREAM_AVX512: Store = 1;
/// Full-line non-temporal stores as two 32-byte halves, issued back to back so that the
/// write-combining buffer of the line fills at once (AVX2; no fused multiply-add, so the
/// bits stay those of the portable kernel).
pub const STREAM_AVX2: Store = 2;

/// Writes one chunk of `W` values (64 bytes for the streaming variants, line aligned).
#[inline(always)]
unsafe fn store<T: Real, const W: usize, const NT: Store>(nt: bool, dst: *mut T, v: &[T; W]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        if nt && NT == STREAM_AVX512 && W * std::mem::size_of::<T>() == 64 {
            // SAFETY: dst is 64-byte aligned (caller), the CPU has AVX-512F (dispatch)
            unsafe {
                let x = _mm512_loadu_si512(v.as_ptr() as *const __m512i);
                _mm512_stream_si512(dst as *mut __m512i, x);
            }
            return;
        }
        if nt && NT == STREAM_AVX2 && W * std::mem::size_of::<T>() == 64 {
            // SAFETY: dst is 64-byte aligned (caller), the CPU has AVX2 (dispatch)
            unsafe {
                let (from, to) = (v.as_ptr() as *const __m256i, dst as *mut __m256i);
                _mm256_stream_si256(to, _mm256_loadu_si256(from));
                _mm256_stream_si256(to.add(1), _mm256_loadu_si256(from.add(1)));
            }
            return;
        }
    }
    // SAFETY: dst is valid for W values (caller)
    unsafe { std::ptr::copy_nonoverlapping(v.as_ptr(), dst, W) };
}

/// Repeats `$body` with `$q` bound to 0, 1, ..., 26 while `$q < $n`: a loop over the
/// velocities unrolled by construction, so that every lattice constant folds into the code.
macro_rules! unroll {
    ($q:ident in $from:literal .. $n:expr => $body:block) => {
        unroll!(@ $q, $from, $n, $body; 0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23 24 25 26)
    };
    (@ $q:ident, $from:literal, $n:expr, $body:block; $($i:literal)*) => {
        $(
            #[allow(clippy::reversed_empty_ranges, unused_comparisons)]
            if $i >= $from && $i < $n {
                let $q: usize = $i;
                $body
            }
        )*
    };
}

/// One chunk of `W` cells from padded index `cell`; see [`pull_offsets`] and [`local_offsets`] for `offsets`.
/// Without `FORCE` the Guo terms are left out (`k.force` must be zero): the same operations
/// otherwise, so the same bits as with them at zero force, up to the sign of a zero.
#[inline(always)]
unsafe fn chunk<
    L: Lattice,
    T: Real,
    const W: usize,
    const NT: Store,
    const REG: bool,
    const FORCE: bool,
    const IP: bool,
>(
    nt: bool,
    src: Src<T>,
    dst: Dst<T>,
    plane: usize,
    offsets: &[usize; QMAX],
    cell: usize,
    k: &Coefficients<T>,
) {
    let h = (L::Q - 1) / 2;
    // pulled index: q * plane + cell - c_q . strides = cell + offsets[q] - plane
    let pulled = |q: usize| -> [T; W] {
        let mut v = [T::ZERO; W];
        // SAFETY: interior cells pull from inside the padded lattice (caller's contract)
        v.copy_from_slice(unsafe { src.values(cell + offsets[q] - plane, W) });
        v
    };
    // where f*_q goes: in place the slot f_qbar was read from, else its own slot
    let put = |q: usize| {
        if IP {
            cell + offsets[L::opposite(q)] - plane
        } else {
            q * plane + cell
        }
    };
    // The TRT/BGK update loads each population twice, for the moments and again (from
    // the first level of cache) for its relaxation, so that only the moments stay live
    // between the two: holding all Q populations of a chunk spilled about 60 vector
    // registers a chunk on AVX2 (16 registers). The regularised operator keeps them.
    let mut f = [[T::ZERO; W]; QMAX];
    // moments: density and momentum; the density in two independent partial sums, so
    // that its additions form no chain of Q dependent steps (a profile showed the 19-step
    // chain and the division behind it as a quarter of the in-cache sweep). The sums
    // start from -0, which the compiler drops (-0 + x = x exactly).
    let neg_zero = T::of(-0.0);
    let mut rho2 = [[neg_zero; W]; 2];
    let mut j = [[neg_zero; W]; 3];
    unroll!(q in 0..L::Q => {
        let fq = pulled(q);
        if REG {
            f[q] = fq;
        }
        for l in 0..W {
            rho2[q % 2][l] += fq[l];
        }
        for (a, ja) in j.iter_mut().enumerate().take(L::D) {
            match L::C[q][a] {
                1 => {
                    for l in 0..W {
                        ja[l] += fq[l];
                    }
                }
                -1 => {
                    for l in 0..W {
                        ja[l] = ja[l] - fq[l];
                    }
                }
                _ => {}
            }
        }
    });
    let mut rho = [T::ZERO; W];
    for l in 0..W {
        rho[l] = rho2[0][l] + rho2[1][l];
    }
    let one = T::of(1.0);
    let three = T::of(3.0);
    let three_half = T::of(1.5);
    // a * b + c: fused on the AVX-512 path (one rounding), separate elsewhere
    let fma = |a: T, b: T, c: T| {
        if NT == STREAM_AVX512 {
            a.mul_add(b, c)
        } else {
            a * b + c
        }
    };
    // per cell: u, 1 - 3/2 u^2, u.F, w+ rho, 3 w- rho, and the Guo term (1 - w+/2) 3 u.F
    let mut u = [[T::ZERO; W]; 3];
    let mut omu = [T::ZERO; W];
    let mut uf = [T::ZERO; W];
    let mut r_plus = [T::ZERO; W];
    let mut r_minus = [T::ZERO; W];
    let mut suf = [T::ZERO; W];
    // each line a loop over the lanes (a loop over cells with one over axes inside stayed
    // scalar: measured 22 % of the sweep in scalar arithmetic); per lane the same
    // operations in the same order as one cell at a time
    let mut inv = [T::ZERO; W];
    for l in 0..W {
        inv[l] = one / rho[l];
    }
    for a in 0..L::D {
        for l in 0..W {
            u[a][l] = if FORCE {
                (j[a][l] + k.half_force[a]) * inv[l]
            } else {
                j[a][l] * inv[l]
            };
        }
    }
    let mut s = [T::ZERO; W];
    for l in 0..W {
        s[l] = u[0][l] * u[0][l];
    }
    for ua in u.iter().take(L::D).skip(1) {
        for l in 0..W {
            s[l] = fma(ua[l], ua[l], s[l]);
        }
    }
    if FORCE {
        for l in 0..W {
            uf[l] = u[0][l] * k.force[0];
        }
        for (ua, fa) in u.iter().zip(k.force).take(L::D).skip(1) {
            for l in 0..W {
                uf[l] = fma(ua[l], fa, uf[l]);
            }
        }
    }
    for l in 0..W {
        omu[l] = fma(-three_half, s[l], one);
        r_plus[l] = k.omega_plus * rho[l];
        r_minus[l] = three * k.omega_minus * rho[l];
        suf[l] = k.source_plus * three * uf[l];
    }
    let out = dst.0;
    if REG {
        unsafe { regularized::<L, T, W, NT>(nt, &f, &rho, &u, &omu, &uf, out, &put, k) };
        return;
    }
    let half_plus = T::of(0.5) * k.omega_plus;
    let half_minus = T::of(0.5) * k.omega_minus;
    // rest population: purely symmetric, f*0 = f0 - w+ (f0 - w0 rho (1 - 3/2 u^2)) + S0
    {
        let w0 = T::of(L::W[0]);
        let f0 = pulled(0);
        let mut o = [T::ZERO; W];
        for l in 0..W {
            let relax = fma(w0 * r_plus[l], omu[l], -(k.omega_plus * f0[l]));
            o[l] = if FORCE {
                fma(-w0, suf[l], f0[l] + relax)
            } else {
                f0[l] + relax
            };
        }
        unsafe { store::<T, W, NT>(nt, out.add(put(0)), &o) };
    }
    let nine_half = T::of(4.5);
    unroll!(q in 1..h + 1 => {
        let qb = q + h;
        let w = T::of(L::W[q]);
        let c = L::C[q];
        let mut cu = [T::ZERO; W];
        let mut cf = T::ZERO;
        let mut first = true;
        for a in 0..L::D {
            match c[a] {
                1 => {
                    for l in 0..W {
                        cu[l] = if first { u[a][l] } else { cu[l] + u[a][l] };
                    }
                    cf = if first { k.force[a] } else { cf + k.force[a] };
                    first = false;
                }
                -1 => {
                    for l in 0..W {
                        cu[l] = if first { -u[a][l] } else { cu[l] - u[a][l] };
                    }
                    cf = if first { -k.force[a] } else { cf - k.force[a] };
                    first = false;
                }
                _ => {}
            }
        }
        // Guo source: even part (1 - w+/2) w (9 (c.u)(c.F) - 3 u.F), odd part (1 - w-/2) 3 w c.F
        let even_f = k.source_plus * T::of(9.0 * L::W[q]) * cf;
        let odd_f = k.source_minus * T::of(3.0 * L::W[q]) * cf;
        let (fq, fb) = (pulled(q), pulled(qb));
        let mut oq = [T::ZERO; W];
        let mut ob = [T::ZERO; W];
        for l in 0..W {
            let sum = fq[l] + fb[l];
            let diff = fq[l] - fb[l];
            // w+ (f+eq - f+) and w- (f-eq - f-), with f+- = (f_q +- f_qb) / 2
            let t = fma(nine_half * cu[l], cu[l], omu[l]);
            let even = fma(w * r_plus[l], t, -(half_plus * sum));
            let odd = fma(w * r_minus[l], cu[l], -(half_minus * diff));
            let (a, b) = if FORCE {
                (even + fma(even_f, cu[l], -(w * suf[l])), odd + odd_f)
            } else {
                (even, odd)
            };
            oq[l] = fq[l] + (a + b);
            ob[l] = fb[l] + (a - b);
        }
        // SAFETY: the chunk's cells belong to this task (caller's contract)
        unsafe {
            store::<T, W, NT>(nt, out.add(put(q)), &oq);
            store::<T, W, NT>(nt, out.add(put(qb)), &ob);
        }
    });
}

/// The regularised collision of one chunk (Latt & Chopard 2006; module comment), writing
/// the post-collision populations of the `W` cells from padded index `cell`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn regularized<L: Lattice, T: Real, const W: usize, const NT: Store>(
    nt: bool,
    f: &[[T; W]; QMAX],
    rho: &[T; W],
    u: &[[T; W]; 3],
    omu: &[T; W],
    uf: &[T; W],
    out: *mut T,
    put: &impl Fn(usize) -> usize,
    k: &Coefficients<T>,
) {
    let h = (L::Q - 1) / 2;
    // the second moment sum c_a c_b f, pairs (a, b) in the order xx yy zz xy xz yz
    const PAIRS: [(usize, usize); 6] = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)];
    let mut pi = [[T::ZERO; W]; 6];
    unroll!(q in 1..L::Q => {
        let c = L::C[q];
        for (m, &(a, b)) in PAIRS.iter().enumerate() {
            if a >= L::D || b >= L::D {
                continue;
            }
            match c[a] * c[b] {
                1 => {
                    for l in 0..W {
                        pi[m][l] += f[q][l];
                    }
                }
                -1 => {
                    for l in 0..W {
                        pi[m][l] = pi[m][l] - f[q][l];
                    }
                }
                _ => {}
            }
        }
    });
    let third = T::of(1.0 / 3.0);
    let half = T::of(0.5);
    // the non-equilibrium stress, and its trace
    let mut trace = [T::ZERO; W];
    for l in 0..W {
        for (m, &(a, b)) in PAIRS.iter().enumerate() {
            if a >= L::D || b >= L::D {
                continue;
            }
            let mut neq = pi[m][l] - rho[l] * u[a][l] * u[b][l]
                + half * (u[a][l] * k.force[b] + u[b][l] * k.force[a]);
            if a == b {
                neq = neq - rho[l] * third;
                trace[l] += neq;
            }
            pi[m][l] = neq;
        }
    }
    // (1 - w) 9/2 Q_q : Pi = (1 - w) 9/2 (sum_ab c_a c_b Pi_ab - tr Pi / 3)
    let relax = T::of(4.5) * (T::of(1.0) - k.omega_plus);
    let three = T::of(3.0);
    {
        let w0 = T::of(L::W[0]);
        let mut o = [T::ZERO; W];
        for l in 0..W {
            let eq = rho[l] * omu[l] - T::of(1.5) * uf[l];
            o[l] = w0 * (eq - relax * trace[l] * third);
        }
        unsafe { store::<T, W, NT>(nt, out.add(put(0)), &o) };
    }
    unroll!(q in 1..h + 1 => {
        let qb = q + h;
        let w = T::of(L::W[q]);
        let c = L::C[q];
        let mut cu = [T::ZERO; W];
        let mut qpi = [T::ZERO; W];
        let mut cf = T::ZERO;
        for l in 0..W {
            qpi[l] = -(trace[l] * third);
        }
        for a in 0..L::D {
            if c[a] == 0 {
                continue;
            }
            let s = T::of(c[a] as f64);
            for l in 0..W {
                cu[l] += s * u[a][l];
            }
            cf += s * k.force[a];
        }
        for (m, &(a, b)) in PAIRS.iter().enumerate() {
            if a >= L::D || b >= L::D || c[a] * c[b] == 0 {
                continue;
            }
            let s = T::of(if a == b { 1.0 } else { 2.0 * (c[a] * c[b]) as f64 });
            for l in 0..W {
                qpi[l] += s * pi[m][l];
            }
        }
        let mut oq = [T::ZERO; W];
        let mut ob = [T::ZERO; W];
        for l in 0..W {
            // even: w rho (1 - 3/2 u^2 + 9/2 (c.u)^2) + w (9 (c.u)(c.F) - 3 u.F) / 2 + regularised
            // stress; odd: 3 w rho c.u + 3 w c.F / 2
            let even = w * (rho[l] * (omu[l] + T::of(4.5) * cu[l] * cu[l])
                + T::of(4.5) * cu[l] * cf
                - T::of(1.5) * uf[l]
                + relax * qpi[l]);
            let odd = w * (three * rho[l] * cu[l] + T::of(1.5) * cf);
            oq[l] = even + odd;
            ob[l] = even - odd;
        }
        // SAFETY: the chunk's cells belong to this task (caller's contract)
        unsafe {
            store::<T, W, NT>(nt, out.add(put(q)), &oq);
            store::<T, W, NT>(nt, out.add(put(qb)), &ob);
        }
    });
}

/// Pull offsets biased by one plane so they stay unsigned: the population q pulled into cell
/// x sits at `x + offsets[q] - plane = q * plane + x - c_q . strides`.
pub fn pull_offsets<L: Lattice>(plane: usize, strides: [usize; 3]) -> [usize; QMAX] {
    let mut o = [0usize; QMAX];
    for (q, oq) in o.iter_mut().enumerate().take(L::Q) {
        let c = L::C[q];
        let shift: isize = (0..3).map(|a| c[a] as isize * strides[a] as isize).sum();
        *oq = ((q + 1) as isize * plane as isize - shift) as usize;
    }
    o
}

/// Offsets for the local in-place step (state S to C, module comment): population q of
/// cell x read at `x + offsets[q] - plane = qbar * plane + x`.
pub fn local_offsets<L: Lattice>(plane: usize) -> [usize; QMAX] {
    let mut o = [0usize; QMAX];
    for (q, oq) in o.iter_mut().enumerate().take(L::Q) {
        *oq = (L::opposite(q) + 1) * plane;
    }
    o
}

/// The sweep compiled for AVX-512; `stream` selects non-temporal stores.
///
/// # Safety
/// As [`sweep_runs`], and the CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
pub unsafe fn sweep_avx512<L: Lattice, T: Real, const W: usize, const IP: bool>(
    stream: bool,
    runs: &[Run],
    src: Src<T>,
    dst: Dst<T>,
    plane: usize,
    offsets: &[usize; QMAX],
    k: &Coefficients<T>,
) {
    unsafe {
        sweep_operator::<L, T, W, STREAM_AVX512, IP>(stream, runs, src, dst, plane, offsets, k);
        // order the weakly ordered streaming stores before the tasks join
        std::arch::x86_64::_mm_sfence();
    }
}

/// The sweep compiled for AVX2, without fused multiply-adds (`a * b + c` stays two
/// roundings), so that it gives the portable kernel's bits: chunks of one 32-byte vector
/// with plain stores (`NT = PLAIN`), or, for lattices too large for the caches
/// (`NT = STREAM_AVX2`), chunks of one cache line (two vectors) whose non-temporal stores
/// fill whole lines.
///
/// # Safety
/// As [`sweep_runs`], and the CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub unsafe fn sweep_avx2<L: Lattice, T: Real, const W: usize, const NT: Store, const IP: bool>(
    runs: &[Run],
    src: Src<T>,
    dst: Dst<T>,
    plane: usize,
    offsets: &[usize; QMAX],
    k: &Coefficients<T>,
) {
    let stream = NT == STREAM_AVX2;
    unsafe {
        sweep_operator::<L, T, W, NT, IP>(stream, runs, src, dst, plane, offsets, k);
        if stream {
            // order the weakly ordered streaming stores before the tasks join
            std::arch::x86_64::_mm_sfence();
        }
    }
}

/// The widest instruction set this CPU offers for the kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    Avx512,
    Avx2,
    Baseline,
}

impl Isa {
    /// AVX-512 where the CPU has it, else AVX2 (`GRANFLOW_ISA=baseline` or `avx2` caps it).
    pub fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            let cap = std::env::var("GRANFLOW_ISA");
            let cap = cap.as_deref();
            if cap != Ok("baseline") && cap != Ok("avx2") && is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if cap != Ok("baseline") && is_x86_feature_detected!("avx2") {
                return Isa::Avx2;
            }
        }
        Isa::Baseline
    }

    /// Whether this CPU can run the kernel compiled for `self`.
    pub fn available(self) -> bool {
        match self {
            Isa::Baseline => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2 => "avx2",
            Isa::Baseline => "baseline",
        }
    }
}

/// Cells per chunk of the sweep for `isa` and values of `size` bytes: the widths [`sweep`]
/// compiles its variants with, and the alignment of the widened runs.
pub const fn chunk_width(isa: Isa, size: usize) -> usize {
    let single = size == 4;
    match (isa, single) {
        (Isa::Avx512, false) => 8,
        (Isa::Avx512, true) => 16,
        (Isa::Avx2, false) => 4,
        (Isa::Avx2, true) => 8,
        (_, false) => 2,
        (_, true) => 4,
    }
}

/// Sweeps `runs` with the chosen instruction set: chunks of one cache line (8 f64 or
/// 16 f32) on AVX-512, of one 32-byte vector on AVX2 (two, a cache line, with streaming
/// stores), of one 16-byte vector on the portable path.
///
/// # Safety
/// As [`sweep_runs`]; `isa` must come from [`Isa::detect`].
#[inline]
#[allow(clippy::too_many_arguments)]
pub unsafe fn sweep<L: Lattice, T: Real>(
    isa: Isa,
    stream: bool,
    in_place: bool,
    runs: &[Run],
    src: Src<T>,
    dst: Dst<T>,
    plane: usize,
    offsets: &[usize; QMAX],
    k: &Coefficients<T>,
) {
    debug_assert!(
        !(stream && in_place),
        "streaming stores are for two lattices"
    );
    unsafe {
        if in_place {
            sweep_isa::<L, T, true>(isa, false, runs, src, dst, plane, offsets, k)
        } else {
            sweep_isa::<L, T, false>(isa, stream, runs, src, dst, plane, offsets, k)
        }
    }
}

/// [`sweep`] for one pattern; streaming stores only between two lattices.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn sweep_isa<L: Lattice, T: Real, const IP: bool>(
    isa: Isa,
    stream: bool,
    runs: &[Run],
    src: Src<T>,
    dst: Dst<T>,
    plane: usize,
    offsets: &[usize; QMAX],
    k: &Coefficients<T>,
) {
    let single = std::mem::size_of::<T>() == 4;
    unsafe {
        match (isa, single) {
            #[cfg(target_arch = "x86_64")]
            (Isa::Avx512, false) => sweep_avx512::<L, T, { chunk_width(Isa::Avx512, 8) }, IP>(
                stream, runs, src, dst, plane, offsets, k,
            ),
            #[cfg(target_arch = "x86_64")]
            (Isa::Avx512, true) => sweep_avx512::<L, T, { chunk_width(Isa::Avx512, 4) }, IP>(
                stream, runs, src, dst, plane, offsets, k,
            ),
            #[cfg(target_arch = "x86_64")]
            (Isa::Avx2, false) if stream => {
                sweep_avx2::<L, T, 8, STREAM_AVX2, false>(runs, src, dst, plane, offsets, k)
            }
            #[cfg(target_arch = "x86_64")]
            (Isa::Avx2, true) if stream => {
                sweep_avx2::<L, T, 16, STREAM_AVX2, false>(runs, src, dst, plane, offsets, k)
            }
            #[cfg(target_arch = "x86_64")]
            (Isa::Avx2, false) => sweep_avx2::<L, T, { chunk_width(Isa::Avx2, 8) }, PLAIN, IP>(
                runs, src, dst, plane, offsets, k,
            ),
            #[cfg(target_arch = "x86_64")]
            (Isa::Avx2, true) => sweep_avx2::<L, T, { chunk_width(Isa::Avx2, 4) }, PLAIN, IP>(
                runs, src, dst, plane, offsets, k,
            ),
            (_, false) => sweep_operator::<L, T, { chunk_width(Isa::Baseline, 8) }, PLAIN, IP>(
                false, runs, src, dst, plane, offsets, k,
            ),
            (_, true) => sweep_operator::<L, T, { chunk_width(Isa::Baseline, 4) }, PLAIN, IP>(
                false, runs, src, dst, plane, offsets, k,
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lbm::lattice::{D2Q9, D3Q19, D3Q27};

    /// One sweep of an `n^3` box (one ghost layer) of positive pseudo-random populations,
    /// returning the destination lattice's bits.
    fn sweep_box<L: Lattice, T: Real>(isa: Isa, k: &Coefficients<T>) -> Vec<u64> {
        let n = 13;
        let p = n + 2;
        let pz = if L::D == 3 { p } else { 1 };
        let strides = [1, p, p * p];
        let plane = p * p * pz;
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
        let src: Vec<T> = (0..L::Q * plane)
            .map(|_| {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                T::of(0.02 + 0.05 * (seed >> 11) as f64 / (1u64 << 53) as f64)
            })
            .collect();
        let mut dst = vec![T::ZERO; src.len()];
        let zs = if L::D == 3 { 1..n + 1 } else { 0..1 };
        let runs: Vec<Run> = zs
            .flat_map(|z| {
                (1..n + 1).map(move |y| Run {
                    start: 1 + y * p + z * p * p,
                    len: n,
                })
            })
            .collect();
        let offsets = pull_offsets::<L>(plane, strides);
        let s = Src::new(src.as_ptr(), src.len());
        // SAFETY: interior runs of a lattice with one ghost layer, one thread
        unsafe {
            sweep::<L, T>(
                isa,
                false,
                false,
                &runs,
                s,
                Dst(dst.as_mut_ptr()),
                plane,
                &offsets,
                k,
            )
        };
        dst.iter().map(|x| x.f64().to_bits()).collect()
    }

    fn coefficients<T: Real>(omega_minus: f64, forced: bool) -> Coefficients<T> {
        let wp = 1.0 / 0.58;
        Coefficients {
            omega_plus: T::of(wp),
            omega_minus: T::of(omega_minus),
            force: [T::ZERO; 3],
            half_force: [T::ZERO; 3],
            source_plus: T::of(1.0 - 0.5 * wp),
            source_minus: T::of(1.0 - 0.5 * omega_minus),
            regularized: false,
            forced,
        }
    }

    fn unforced_equals_forced<L: Lattice, T: Real>() {
        // BGK (w- = w+) and TRT with magic 1/4: the variant without the Guo terms must give
        // the forced kernel's bits at zero force, on every instruction set this CPU has
        for omega_minus in [1.0 / 0.58, 1.0 / (0.5 + 0.25 / 0.08)] {
            for isa in [Isa::Baseline, Isa::Avx2, Isa::Avx512] {
                if !isa.available() {
                    continue;
                }
                let forced = sweep_box::<L, T>(isa, &coefficients(omega_minus, true));
                let unforced = sweep_box::<L, T>(isa, &coefficients(omega_minus, false));
                assert!(forced.iter().any(|&b| b != 0), "{isa:?}: nothing swept");
                assert!(forced == unforced, "{isa:?}, omega- {omega_minus}");
            }
        }
    }

    #[test]
    fn the_unforced_sweep_gives_the_forced_sweeps_bits_at_zero_force() {
        unforced_equals_forced::<D2Q9, f64>();
        unforced_equals_forced::<D3Q19, f64>();
        unforced_equals_forced::<D3Q19, f32>();
        unforced_equals_forced::<D3Q27, f32>();
    }
}
