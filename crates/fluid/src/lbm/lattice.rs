//! Velocity sets DdQq and the floating-point types the lattice Boltzmann kernel runs in.
//!
//! Velocities, weights and the speed of sound c_s^2 = 1/3 follow Qian, d'Humieres &
//! Lallemand (1992), Europhys. Lett. 17:479, and Krueger et al. (2017), "The Lattice
//! Boltzmann Method", Springer, Table 3.3. Every set is stored rest velocity first, then
//! `(Q - 1) / 2` velocities, then their opposites in the same order, so that
//! `opposite(q) = q +- (Q - 1) / 2`.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

/// A velocity set: `Q` lattice velocities `C[q]` (in lattice units) with weights `W[q]`.
pub trait Lattice: Copy + Send + Sync + Debug + 'static {
    /// spatial dimension (2 or 3)
    const D: usize;
    /// number of velocities
    const Q: usize;
    /// lattice velocities, rest first, then one of each opposite pair, then the opposites
    const C: &'static [[i32; 3]];
    /// weights, summing to 1
    const W: &'static [f64];
    const NAME: &'static str;

    /// Index of the velocity opposite to `q`.
    #[inline(always)]
    fn opposite(q: usize) -> usize {
        let h = (Self::Q - 1) / 2;
        if q == 0 {
            0
        } else if q <= h {
            q + h
        } else {
            q - h
        }
    }
}

/// D2Q9: the rest velocity, 4 axis and 4 diagonal velocities.
#[derive(Debug, Clone, Copy)]
pub struct D2Q9;

impl Lattice for D2Q9 {
    const D: usize = 2;
    const Q: usize = 9;
    const C: &'static [[i32; 3]] = &[
        [0, 0, 0],
        [1, 0, 0],
        [0, 1, 0],
        [1, 1, 0],
        [-1, 1, 0],
        [-1, 0, 0],
        [0, -1, 0],
        [-1, -1, 0],
        [1, -1, 0],
    ];
    const W: &'static [f64] = &[
        4.0 / 9.0,
        1.0 / 9.0,
        1.0 / 9.0,
        1.0 / 36.0,
        1.0 / 36.0,
        1.0 / 9.0,
        1.0 / 9.0,
        1.0 / 36.0,
        1.0 / 36.0,
    ];
    const NAME: &'static str = "d2q9";
}

/// D3Q19: the rest velocity, 6 axis and 12 edge velocities.
#[derive(Debug, Clone, Copy)]
pub struct D3Q19;

const A18: f64 = 1.0 / 18.0;
const A36: f64 = 1.0 / 36.0;

impl Lattice for D3Q19 {
    const D: usize = 3;
    const Q: usize = 19;
    const C: &'static [[i32; 3]] = &[
        [0, 0, 0],
        [1, 0, 0],
        [0, 1, 0],
        [0, 0, 1],
        [1, 1, 0],
        [1, -1, 0],
        [1, 0, 1],
        [1, 0, -1],
        [0, 1, 1],
        [0, 1, -1],
        [-1, 0, 0],
        [0, -1, 0],
        [0, 0, -1],
        [-1, -1, 0],
        [-1, 1, 0],
        [-1, 0, -1],
        [-1, 0, 1],
        [0, -1, -1],
        [0, -1, 1],
    ];
    const W: &'static [f64] = &[
        1.0 / 3.0,
        A18,
        A18,
        A18,
        A36,
        A36,
        A36,
        A36,
        A36,
        A36,
        A18,
        A18,
        A18,
        A36,
        A36,
        A36,
        A36,
        A36,
        A36,
    ];
    const NAME: &'static str = "d3q19";
}

/// D3Q27: the rest velocity, 6 axis, 12 edge and 8 corner velocities.
#[derive(Debug, Clone, Copy)]
pub struct D3Q27;

const B27: f64 = 2.0 / 27.0;
const B54: f64 = 1.0 / 54.0;
const B216: f64 = 1.0 / 216.0;

impl Lattice for D3Q27 {
    const D: usize = 3;
    const Q: usize = 27;
    const C: &'static [[i32; 3]] = &[
        [0, 0, 0],
        [1, 0, 0],
        [0, 1, 0],
        [0, 0, 1],
        [1, 1, 0],
        [1, -1, 0],
        [1, 0, 1],
        [1, 0, -1],
        [0, 1, 1],
        [0, 1, -1],
        [1, 1, 1],
        [1, 1, -1],
        [1, -1, 1],
        [1, -1, -1],
        [-1, 0, 0],
        [0, -1, 0],
        [0, 0, -1],
        [-1, -1, 0],
        [-1, 1, 0],
        [-1, 0, -1],
        [-1, 0, 1],
        [0, -1, -1],
        [0, -1, 1],
        [-1, -1, -1],
        [-1, -1, 1],
        [-1, 1, -1],
        [-1, 1, 1],
    ];
    const W: &'static [f64] = &[
        8.0 / 27.0,
        B27,
        B27,
        B27,
        B54,
        B54,
        B54,
        B54,
        B54,
        B54,
        B216,
        B216,
        B216,
        B216,
        B27,
        B27,
        B27,
        B54,
        B54,
        B54,
        B54,
        B54,
        B54,
        B216,
        B216,
        B216,
        B216,
    ];
    const NAME: &'static str = "d3q27";
}

/// The floating-point type of the distributions: `f32` or `f64`. Macroscopic output and all
/// SI conversion stay in f64.
pub trait Real:
    Copy
    + Send
    + Sync
    + Debug
    + Default
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + 'static
{
    const ZERO: Self;
    const NAME: &'static str;
    fn of(x: f64) -> Self;
    fn f64(self) -> f64;
    /// self * a + b, rounded once (a hardware FMA where the caller's target has one)
    fn mul_add(self, a: Self, b: Self) -> Self;
    /// Stores `v` at `ptr` as a relaxed atomic store (a plain store on x86-64 and AArch64):
    /// threads that might write the same value concurrently do not race.
    ///
    /// # Safety
    /// `ptr` must be valid for writes and aligned to the size of `Self`.
    unsafe fn store_shared(ptr: *mut Self, v: Self);
}

impl Real for f64 {
    const ZERO: f64 = 0.0;
    const NAME: &'static str = "f64";
    #[inline(always)]
    unsafe fn store_shared(ptr: *mut f64, v: f64) {
        // SAFETY: valid and aligned (caller)
        unsafe { std::sync::atomic::AtomicU64::from_ptr(ptr as *mut u64) }
            .store(v.to_bits(), std::sync::atomic::Ordering::Relaxed);
    }
    #[inline(always)]
    fn of(x: f64) -> f64 {
        x
    }
    #[inline(always)]
    fn f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn mul_add(self, a: f64, b: f64) -> f64 {
        f64::mul_add(self, a, b)
    }
}

impl Real for f32 {
    const ZERO: f32 = 0.0;
    const NAME: &'static str = "f32";
    #[inline(always)]
    unsafe fn store_shared(ptr: *mut f32, v: f32) {
        // SAFETY: valid and aligned (caller)
        unsafe { std::sync::atomic::AtomicU32::from_ptr(ptr as *mut u32) }
            .store(v.to_bits(), std::sync::atomic::Ordering::Relaxed);
    }
    #[inline(always)]
    fn of(x: f64) -> f32 {
        x as f32
    }
    #[inline(always)]
    fn f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn mul_add(self, a: f32, b: f32) -> f32 {
        f32::mul_add(self, a, b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The isotropy conditions of a velocity set with c_s^2 = 1/3 (Krueger et al. 2017,
    /// eqs. 3.60): sum w = 1, sum w c_a = 0, sum w c_a c_b = delta_ab / 3,
    /// sum w c_a c_b c_c = 0, and sum w c_a^2 c_b^2 = 1/9 (a != b), sum w c_a^4 = 1/3.
    fn check<L: Lattice>() {
        assert_eq!(L::C.len(), L::Q);
        assert_eq!(L::W.len(), L::Q);
        let sum: f64 = L::W.iter().sum();
        assert!((sum - 1.0).abs() < 1e-15, "{}: sum w = {sum}", L::NAME);
        for q in 0..L::Q {
            let o = L::opposite(q);
            assert_eq!(L::opposite(o), q);
            for a in 0..3 {
                assert_eq!(L::C[o][a], -L::C[q][a], "{} q={q}", L::NAME);
            }
            assert_eq!(L::W[o], L::W[q]);
        }
        for a in 0..L::D {
            for b in 0..L::D {
                let m1: f64 = (0..L::Q).map(|q| L::W[q] * L::C[q][a] as f64).sum();
                assert!(m1.abs() < 1e-15);
                let m2: f64 = (0..L::Q)
                    .map(|q| L::W[q] * (L::C[q][a] * L::C[q][b]) as f64)
                    .sum();
                let want = if a == b { 1.0 / 3.0 } else { 0.0 };
                assert!((m2 - want).abs() < 1e-15, "{} m2[{a}{b}] = {m2}", L::NAME);
                let m4: f64 = (0..L::Q)
                    .map(|q| L::W[q] * (L::C[q][a].pow(2) * L::C[q][b].pow(2)) as f64)
                    .sum();
                let want = if a == b { 1.0 / 3.0 } else { 1.0 / 9.0 };
                assert!((m4 - want).abs() < 1e-15, "{} m4[{a}{b}] = {m4}", L::NAME);
            }
        }
        for q in 0..L::Q {
            for a in L::D..3 {
                assert_eq!(L::C[q][a], 0);
            }
        }
    }

    #[test]
    fn velocity_sets_are_isotropic() {
        check::<D2Q9>();
        check::<D3Q19>();
        check::<D3Q27>();
    }
}
